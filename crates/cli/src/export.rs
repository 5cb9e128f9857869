//! `nimbus export`: the density of chosen automaton steps as `.vol` / `.npy` volumes, for
//! rendering nimbus clouds in Mitsuba, Blender or other tools.
//!
//! It takes `nimbus simulate`'s options for the simulation part, then smooths each selected
//! step with a kernel plug-in (updating the density incrementally between steps) and writes it.

use nimbus_core::{npy, Bbox, BitGrid, Dims, Error, Params, Result};
use nimbus_density::volume::{write_volume, Format};
use nimbus_density::{DensityBuilder, Source};
use nimbus_registry::Registry;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Grid size of a new simulation, NXxNYxNZ (or N for a cube).
    #[arg(long, default_value = "128x128x64")]
    grid: String,
    /// Seed of the simulation's randomness.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Automaton rule plug-in.
    #[arg(long)]
    rule: Option<String>,
    /// Rule parameter KEY=VALUE (repeatable).
    #[arg(long = "rule-param", value_name = "KEY=VALUE")]
    rule_param: Vec<String>,
    /// Turn off the stochastic vapour supply and extinction.
    #[arg(long)]
    no_forcing: bool,
    /// Start from a saved state folder (cld.npy, optional timer.npy) instead of a new grid.
    #[arg(long, value_name = "DIR")]
    load_state: Option<PathBuf>,
    /// Automaton steps to run.
    #[arg(long, default_value_t = 0)]
    steps: u64,
    /// Save the final automaton state to this folder.
    #[arg(long, value_name = "DIR")]
    save_state: Option<PathBuf>,
    /// Smoothing kernel plug-in (see `nimbus plugins --kind kernel`).
    #[arg(long, default_value = "box3")]
    kernel: String,
    /// Kernel parameter KEY=VALUE (repeatable), e.g. radius=3.
    #[arg(long = "kernel-param", value_name = "KEY=VALUE")]
    kernel_param: Vec<String>,
    /// World box of the grid, xmin,ymin,zmin,xmax,ymax,zmax (default: one unit per cell).
    #[arg(long, allow_hyphen_values = true)]
    bbox: Option<String>,
    /// Output file, .vol or .npy; with several steps a pattern such as density_####.vol.
    #[arg(long)]
    out: PathBuf,
    /// Export every Nth step (0, N, 2N, … up to --steps).
    #[arg(long, value_name = "N")]
    every: Option<u64>,
    /// Steps to export, e.g. 0,10,20-25 (ranges inclusive).
    #[arg(long, value_name = "LIST")]
    frames: Option<String>,
    /// Fade cells in their extinction countdown linearly by remaining/T_ext (give T_ext).
    #[arg(long, value_name = "T_EXT")]
    fade: Option<u32>,
}

/// The planes export needs from one automaton step.
struct Planes {
    cld: BitGrid,
    timer: Vec<BitGrid>,
}

/// The simulation part: where the steps come from. This is the one place to re-point at the
/// automaton engine (`nimbus simulate`'s semantics); until it lands, a saved state is loaded and
/// `--steps 0` exports it.
struct Simulation {
    planes: Planes,
}

impl Simulation {
    fn start(a: &Args) -> Result<Simulation> {
        let Some(dir) = &a.load_state else {
            return Err(Error::new("this build of nimbus export cannot run a new simulation yet")
                .with_help("export a saved state with --load-state DIR --steps 0"));
        };
        if a.rule.is_some() || !a.rule_param.is_empty() || a.no_forcing {
            return Err(Error::new(
                "--rule, --rule-param and --no-forcing need the automaton engine, not in this build",
            )
            .with_help("export a saved state with --load-state DIR --steps 0"));
        }
        Ok(Simulation { planes: load_state(dir)? })
    }

    fn advance(&mut self) -> Result<()> {
        Err(Error::new("this build of nimbus export cannot step the automaton yet")
            .with_help("use --steps 0 to export the loaded state"))
    }

    fn save(&self, _dir: &Path) -> Result<()> {
        Err(Error::new("--save-state needs the automaton engine, not in this build"))
    }
}

/// A saved state: `cld.npy` (uint8 0/1, shape (nz, ny, nx)) and, if present, `timer.npy`
/// (uint8 countdown per cell), bit-sliced into planes.
fn load_state(dir: &Path) -> Result<Planes> {
    let cld_path = dir.join("cld.npy");
    let (shape, bytes) = npy::read_u8_3d(&cld_path, None)?;
    let dims = Dims::new(shape[2], shape[1], shape[0], 1.0).map_err(|e| e.in_file(&cld_path))?;
    let cld = BitGrid::from_bytes(dims, &bytes).map_err(|e| e.in_file(&cld_path))?;
    let timer_path = dir.join("timer.npy");
    let mut timer = Vec::new();
    if timer_path.exists() {
        let (_, counts) = npy::read_u8_3d(&timer_path, Some(&shape))?;
        let top = counts.iter().copied().max().unwrap_or(0);
        let bits = 8 - top.leading_zeros() as usize;
        for b in 0..bits {
            let plane: Vec<u8> = counts.iter().map(|c| (c >> b) & 1).collect();
            timer.push(BitGrid::from_bytes(dims, &plane)?);
        }
    }
    Ok(Planes { cld, timer })
}

/// The steps to export, ascending, all within 0..=steps.
fn selected_steps(a: &Args) -> Result<Vec<u64>> {
    let s = a.steps;
    match (&a.frames, a.every) {
        (Some(_), Some(_)) => Err(Error::new("give --frames or --every, not both")),
        (None, None) => Ok(vec![s]),
        (None, Some(0)) => {
            Err(Error::new("--every 0 selects nothing").with_help("give a step interval of 1 or more"))
        }
        (None, Some(n)) => Ok((0..=s).step_by(n as usize).collect()),
        (Some(list), None) => {
            let bad = || {
                Error::new(format!("'{list}' is not a list of steps"))
                    .with_help("write steps and inclusive ranges separated by commas, e.g. 0,10,20-25")
            };
            let mut v = Vec::new();
            for part in list.split(',').map(str::trim).filter(|p| !p.is_empty()) {
                let (lo, hi) = match part.split_once('-') {
                    Some((a, b)) => (
                        a.trim().parse::<u64>().map_err(|_| bad())?,
                        b.trim().parse::<u64>().map_err(|_| bad())?,
                    ),
                    None => {
                        let n = part.parse::<u64>().map_err(|_| bad())?;
                        (n, n)
                    }
                };
                if lo > hi {
                    return Err(bad());
                }
                if hi > s {
                    return Err(Error::new(format!("step {hi} is past the last step {s}"))
                        .with_help("raise --steps or choose earlier frames"));
                }
                v.extend(lo..=hi);
            }
            v.sort_unstable();
            v.dedup();
            if v.is_empty() {
                return Err(bad());
            }
            Ok(v)
        }
    }
}

/// The output path of one step: the first run of `#` replaced by the zero-padded step.
fn frame_path(pattern: &Path, step: u64, several: bool) -> Result<PathBuf> {
    let s = pattern.to_string_lossy();
    let Some(start) = s.find('#') else {
        if several {
            return Err(Error::new(format!(
                "'{s}' has no #### for the step number, but several steps are exported"
            ))
            .with_help("use a pattern such as density_####.vol"));
        }
        return Ok(pattern.to_path_buf());
    };
    let width = s[start..].chars().take_while(|&c| c == '#').count();
    Ok(PathBuf::from(format!("{}{:0width$}{}", &s[..start], step, &s[start + width..])))
}

pub fn run(a: Args) -> Result<()> {
    Format::from_path(&a.out)?;
    let steps = selected_steps(&a)?;
    let reg = Registry::builtin();
    let mut params = Params::new();
    for kv in &a.kernel_param {
        params.parse_kv(kv).map_err(|e| e.context("--kernel-param"))?;
    }
    let kernel = reg.kernels.create(&a.kernel, &params)?;
    let bbox_arg = a.bbox.as_deref().map(Bbox::parse).transpose().map_err(|e| e.context("--bbox"))?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        nimbus_core::fsio::check_writable_dir(dir)?;
    }
    // A new simulation's grid size is checked even though this build only loads states.
    if a.load_state.is_none() {
        Dims::parse(&a.grid, 1.0).map_err(|e| e.context("--grid"))?;
    }
    let mut sim = Simulation::start(&a)?;
    let dims = sim.planes.cld.dims();
    let bbox = bbox_arg.unwrap_or_else(|| Bbox::unit_cells(dims));
    let mut builder = DensityBuilder::new(kernel, dims, bbox, 8)?;
    let several = steps.len() > 1;
    let mut next = steps.iter().copied().peekable();
    for step in 0..=a.steps {
        if step > 0 {
            sim.advance()?;
        }
        if next.peek() != Some(&step) {
            continue;
        }
        next.next();
        let p = &sim.planes;
        let src = match a.fade {
            Some(t_ext) => Source::with_fade(&p.cld, &p.timer, t_ext),
            None => Source::new(&p.cld),
        };
        builder.update(&src)?;
        let path = frame_path(&a.out, step, several)?;
        write_volume(&path, builder.grid())?;
        eprintln!(
            "step {step}: wrote {} ({}, max density {:.3})",
            path.display(),
            dims,
            builder.grid().max_value()
        );
    }
    if let Some(dir) = &a.save_state {
        sim.save(dir)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct T {
        #[command(flatten)]
        a: Args,
    }

    fn args(s: &[&str]) -> Args {
        let mut v = vec!["export"];
        v.extend_from_slice(s);
        T::try_parse_from(v).unwrap().a
    }

    #[test]
    fn selects_steps_and_names_frames() {
        assert_eq!(selected_steps(&args(&["--out", "a.vol", "--steps", "7"])).unwrap(), vec![7]);
        assert_eq!(
            selected_steps(&args(&["--out", "a.vol", "--steps", "7", "--every", "3"])).unwrap(),
            vec![0, 3, 6]
        );
        assert_eq!(
            selected_steps(&args(&["--out", "a.vol", "--steps", "9", "--frames", "5,0-2,2"])).unwrap(),
            vec![0, 1, 2, 5]
        );
        assert!(selected_steps(&args(&["--out", "a.vol", "--steps", "3", "--frames", "5"])).is_err());
        assert!(selected_steps(&args(&["--out", "a.vol", "--frames", "x"])).is_err());
        assert!(selected_steps(&args(&["--out", "a.vol", "--every", "0"])).is_err());
        assert_eq!(
            frame_path(Path::new("d/density_####.vol"), 42, true).unwrap(),
            PathBuf::from("d/density_0042.vol")
        );
        assert_eq!(frame_path(Path::new("one.npy"), 3, false).unwrap(), PathBuf::from("one.npy"));
        assert!(frame_path(Path::new("one.npy"), 3, true).is_err());
    }

    #[test]
    fn exports_a_saved_state() {
        let dir = std::env::temp_dir().join(format!("nimbus-export-{}", std::process::id()));
        let state = dir.join("state");
        let (nx, ny, nz) = (10, 6, 4);
        let mut cld = vec![0u8; nx * ny * nz];
        for k in 1..3 {
            for j in 1..5 {
                for i in 2..8 {
                    cld[(k * ny + j) * nx + i] = 1;
                }
            }
        }
        npy::write_u8(&state.join("cld.npy"), &[nz, ny, nx], &cld).unwrap();
        let out = dir.join("d.vol");
        let a = args(&[
            "--load-state",
            state.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--bbox",
            "-1,-1,0,1,1,0.8",
        ]);
        run(a).unwrap();
        let g = nimbus_density::volume::read_vol(&out).unwrap();
        assert_eq!(g.dims, Dims { nx, ny, nz });
        assert_eq!(g.bbox, Bbox::parse("-1,-1,0,1,1,0.8").unwrap());
        assert_eq!(g.at(0, 0, 0), 0.0);
        assert!(g.at(4, 2, 1) > 0.5);
        // Same density as smoothing the planes directly.
        let k = nimbus_density::KernelSpec::boxed(1, nimbus_density::Boundary::Zero).unwrap();
        let planes = load_state(&state).unwrap();
        let want = nimbus_density::smooth(&k, &Source::new(&planes.cld), g.bbox).unwrap();
        assert_eq!(g, want);
        // Several frames without a pattern, a bad kernel, or a new simulation are errors.
        let st = state.to_str().unwrap();
        assert!(run(args(&["--load-state", st, "--out", "x.vol", "--kernel", "nope"])).is_err());
        assert!(run(args(&["--load-state", st, "--out", "x.txt"])).is_err());
        assert!(run(args(&["--out", out.to_str().unwrap(), "--steps", "3"])).is_err());
        assert!(
            run(args(&["--load-state", dir.join("missing").to_str().unwrap(), "--out", "x.vol"])).is_err()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
