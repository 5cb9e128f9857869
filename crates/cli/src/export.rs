//! `nimbus export`: the density of chosen automaton steps as `.vol` / `.npy` volumes, for
//! rendering nimbus clouds in Mitsuba, Blender or other tools.
//!
//! It takes `nimbus simulate`'s options for the simulation part, then smooths each selected
//! step with a kernel plug-in (updating the density incrementally between steps) and writes it.

use crate::sim_args::SimArgs;
use nimbus_automaton::sim::DEFAULT_GRID;
use nimbus_automaton::{bytes_per_cell, Automaton, RuleSpec, StepForcing};
use nimbus_core::{Bbox, Dims, Error, Params, Result};
use nimbus_density::volume::{write_volume, Format};
use nimbus_density::{DensityBuilder, Source};
use nimbus_registry::Registry;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    sim: SimArgs,
    /// Automaton steps to run (0 exports the initial or loaded state; at most 10^9).
    #[arg(long, value_name = "N", default_value_t = 100, value_parser = clap::value_parser!(u64).range(..=crate::MAX_CLI_STEPS))]
    steps: u64,
    /// Smoothing kernel plug-in (see `nimbus plugins --kind kernel`).
    #[arg(long, default_value = "box3", value_name = "NAME")]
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
    /// Steps to export, e.g. 0,10,20-25 (ranges inclusive; default: the last step).
    #[arg(long, value_name = "LIST")]
    frames: Option<String>,
    /// Fade cells in their extinction countdown linearly by remaining/T_ext instead of keeping
    /// them at full density until they vanish.
    #[arg(long)]
    fade: bool,
}

/// The simulation part, with `nimbus simulate`'s semantics (nimbus_automaton::sim): a seeded
/// or loaded state, the rule (given, else the state's, else fan2014), the forcing.
fn start(a: &Args) -> Result<Automaton> {
    let rule = a.sim.rule()?;
    let grid = a.sim.grid(rule.as_ref().map_or(1, |r| r.t_ext))?;
    let mut auto = match &a.sim.load_state {
        Some(dir) => {
            let loaded = nimbus_automaton::io::load(dir)?;
            if grid.is_some_and(|g| g != loaded.state.dims) {
                return Err(Error::new(format!(
                    "--grid does not match the loaded state's {}",
                    loaded.state.dims
                ))
                .in_file(dir)
                .with_help("leave out --grid when loading a state"));
            }
            let rule = rule
                .or_else(|| loaded.meta.as_ref().map(|m| m.rule.clone()))
                .unwrap_or_else(RuleSpec::fan2014);
            let seed = a.sim.seed.or(loaded.meta.as_ref().map(|m| m.seed)).unwrap_or(1);
            Automaton::from_state(&rule, loaded.state, seed).map_err(|e| e.in_file(dir))?
        }
        None => {
            let rule = rule.unwrap_or_else(RuleSpec::fan2014);
            let (x, y, z) = DEFAULT_GRID;
            let d = match grid {
                Some(d) => d,
                None => Dims::new(x, y, z, bytes_per_cell(rule.t_ext))?,
            };
            Automaton::new(&rule, d, a.sim.seed.unwrap_or(1))?
        }
    };
    auto.forcing = if a.sim.no_forcing {
        StepForcing::none()
    } else if let Some(sf) = a.sim.forcing_file()? {
        let f = a.sim.forcing_file.as_deref().unwrap_or(std::path::Path::new(""));
        sf.validate(auto.state.dims).map_err(|e| e.in_file(f))?;
        sf
    } else {
        StepForcing::default_for(auto.state.dims)
    };
    Ok(auto)
}

/// Most frames one export may write (each is a whole volume file).
const MAX_FRAMES: u64 = 100_000;

fn too_many(n: u64) -> Error {
    Error::new(format!("this selects {n} frames, more than {MAX_FRAMES} volume files"))
        .with_help("export fewer steps: a larger --every or a shorter --frames list")
}

/// The steps to export, ascending, all within 0..=steps.
fn selected_steps(a: &Args) -> Result<Vec<u64>> {
    let s = a.steps;
    if let Some(n) = a.every.filter(|&n| n > 0 && s / n >= MAX_FRAMES) {
        return Err(too_many(s / n + 1));
    }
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
                if (v.len() as u64).saturating_add(hi - lo + 1) > MAX_FRAMES {
                    return Err(too_many((v.len() as u64).saturating_add(hi - lo + 1)));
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
    if let Some(script) = &a.sim.script {
        return crate::render::export_script(script, &a.sim.set, a.frames.as_deref(), &|f, several| {
            frame_path(&a.out, f as u64, several)
        });
    }
    let steps = selected_steps(&a)?;
    let several = steps.len() > 1;
    // Check every choice and output before any work starts.
    for &s in &steps {
        frame_path(&a.out, s, several)?;
    }
    let mut params = Params::new();
    for kv in &a.kernel_param {
        params.parse_kv(kv).map_err(|e| e.context("--kernel-param"))?;
    }
    let kernel = Registry::builtin().kernels.create(&a.kernel, &params)?;
    let bbox_arg = a.bbox.as_deref().map(Bbox::parse).transpose().map_err(|e| e.context("--bbox"))?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        nimbus_core::fsio::check_writable_dir(dir)?;
    }
    if let Some(d) = &a.sim.save_state {
        nimbus_core::fsio::check_writable_dir(d)?;
    }
    let mut auto = start(&a)?;
    let dims = auto.state.dims;
    let bbox = bbox_arg.unwrap_or_else(|| Bbox::unit_cells(dims));
    let mut builder = DensityBuilder::new(kernel, dims, bbox, 8)?;
    let first = auto.state.step;
    let mut next = steps.iter().copied().peekable();
    for n in 0..=a.steps {
        if n > 0 {
            auto.step()?;
        }
        if next.peek() != Some(&n) {
            continue;
        }
        next.next();
        let st = &auto.state;
        let src = if a.fade { Source::with_fade(&st.cld, &st.timer, st.t_ext) } else { Source::new(&st.cld) };
        builder.update(&src)?;
        // Frames are numbered by the automaton's own step count (a loaded state continues it).
        let path = frame_path(&a.out, first + n, several)?;
        write_volume(&path, builder.grid())?;
        eprintln!(
            "step {}: wrote {} ({dims}, max density {:.3})",
            first + n,
            path.display(),
            builder.grid().max_value()
        );
    }
    if let Some(dir) = &a.sim.save_state {
        nimbus_automaton::io::save(dir, &auto.state, auto.seed, auto.rule())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use nimbus_core::npy;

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
        // Beyond 10^9 steps clap refuses the value; at 10^9, a frame per step is too many files.
        assert!(T::try_parse_from(["export", "--out", "a.vol", "--steps", "1000000001"]).is_err());
        let huge = ["--out", "a_#.vol", "--steps", "1000000000"];
        assert!(selected_steps(&args(&[&huge[..], &["--every", "1"]].concat())).is_err());
        assert!(selected_steps(&args(&[&huge[..], &["--frames", "0-999999999"]].concat())).is_err());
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
        let shape = [nz, ny, nx];
        npy::write_u8(&state.join("cld.npy"), &shape, &cld).unwrap();
        npy::write_u8(&state.join("hum.npy"), &shape, &vec![0; cld.len()]).unwrap();
        npy::write_u8(&state.join("act.npy"), &shape, &vec![0; cld.len()]).unwrap();
        let out = dir.join("d.vol");
        let st = state.to_str().unwrap();
        run(args(&[
            "--load-state",
            st,
            "--steps",
            "0",
            "--out",
            out.to_str().unwrap(),
            "--bbox",
            "-1,-1,0,1,1,0.8",
        ]))
        .unwrap();
        let g = nimbus_density::volume::read_vol(&out).unwrap();
        assert_eq!(g.dims, Dims { nx, ny, nz });
        assert_eq!(g.bbox, Bbox::parse("-1,-1,0,1,1,0.8").unwrap());
        assert_eq!(g.at(0, 0, 0), 0.0);
        assert!(g.at(4, 2, 1) > 0.5);
        // Same density as smoothing the loaded cloud plane directly.
        let k = nimbus_density::KernelSpec::boxed(1, nimbus_density::Boundary::Zero).unwrap();
        let loaded = nimbus_automaton::io::load(&state).unwrap().state;
        assert_eq!(g, nimbus_density::smooth(&k, &Source::new(&loaded.cld), g.bbox).unwrap());
        // Bad kernel, extension, missing state, several frames without a pattern: errors.
        assert!(
            run(args(&["--load-state", st, "--steps", "0", "--out", "x.vol", "--kernel", "nope"])).is_err()
        );
        assert!(run(args(&["--load-state", st, "--steps", "0", "--out", "x.txt"])).is_err());
        assert!(run(args(&["--load-state", "/nonexistent/state", "--steps", "0", "--out", "x.vol"])).is_err());
        assert!(run(args(&["--load-state", st, "--steps", "2", "--every", "1", "--out", "x.vol"])).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn exports_simulated_steps_like_simulate() {
        let dir = std::env::temp_dir().join(format!("nimbus-export-sim-{}", std::process::id()));
        let pat = dir.join("d_##.npy");
        let a = args(&[
            "--grid",
            "24x20x12",
            "--seed",
            "5",
            "--steps",
            "4",
            "--every",
            "2",
            "--fade",
            "--rule-param",
            "t_ext=3",
            "--out",
            pat.to_str().unwrap(),
            "--save-state",
            dir.join("st").to_str().unwrap(),
        ]);
        run(a).unwrap();
        // The same run by hand.
        let d = Dims::new(24, 20, 12, 1.0).unwrap();
        let rule = Registry::builtin()
            .rules
            .create("fan2014", &Params::new().with("t_ext", nimbus_core::Value::Int(3)))
            .unwrap();
        let mut auto = Automaton::new(&rule, d, 5).unwrap();
        auto.forcing = StepForcing::default_for(d);
        let k = nimbus_density::KernelSpec::boxed(1, nimbus_density::Boundary::Zero).unwrap();
        for n in 0..=4u64 {
            if n > 0 {
                auto.step().unwrap();
            }
            let p = dir.join(format!("d_{n:02}.npy"));
            if n % 2 == 1 {
                assert!(!p.exists());
                continue;
            }
            let got = nimbus_density::volume::read_npy(&p, None).unwrap();
            let st = &auto.state;
            let want = nimbus_density::smooth(&k, &Source::with_fade(&st.cld, &st.timer, st.t_ext), got.bbox)
                .unwrap();
            assert_eq!(got, want, "step {n}");
        }
        assert_eq!(nimbus_automaton::io::load(&dir.join("st")).unwrap().state, auto.state);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
