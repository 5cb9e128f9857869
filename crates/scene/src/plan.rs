//! What a render will do, decided before any work: which passes run and why, which are skipped
//! because the scene does not need them, which frames are rendered, and the memory it needs.
//! Everything that can be refused (frame range, output folder, inputs, memory, plug-in
//! parameters) is refused here.

use crate::native::Plugins;
use crate::spec::{CameraSpec, DensitySource, Format, PhaseSpec, SceneSpec};
use nimbus_core::geom::{check_memory, fmt_bytes};
use nimbus_core::{Dims, Error, Result};
use std::ops::Range;

/// One pass of the pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct Pass {
    pub name: &'static str,
    pub runs: bool,
    pub why: String,
}

/// The plan of a render.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Frames requested.
    pub range: Range<u32>,
    /// Frames that will be rendered (requested minus complete ones under `--resume`).
    pub frames: Vec<u32>,
    /// Automaton steps needed to reach the last frame (0 without simulation).
    pub steps: u64,
    pub dims: Dims,
    pub passes: Vec<Pass>,
    /// Estimated peak memory in bytes.
    pub memory: u64,
    /// Light-model evaluations the frames need (relighting only when density or sun change).
    pub relights: u64,
}

/// Parse `A..B` (end exclusive), `A..=B`, `A..` or `N`.
pub fn parse_frames(s: &str) -> Result<Range<u32>> {
    let bad = || {
        Error::new(format!("'{s}' is not a frame range"))
            .with_help("write A..B (frames A to B-1), A..=B, A.. (to the end) or a single frame N")
    };
    let n = |t: &str| {
        let t = t.trim();
        t.parse::<u32>().map_err(|_| match t.parse::<u64>() {
            // A number, but beyond any sequence's frames.
            Ok(v) => {
                Error::new(format!("frame {v} in '{s}' is beyond the largest frame number, {}", u32::MAX - 1))
                    .with_help("sequences have at most 1 000 000 frames")
            }
            Err(_) => bad(),
        })
    };
    let ordered = |a: u32, b: u32| {
        if b <= a {
            return Err(Error::new(format!("frame range '{s}' is empty: its end is not after its start"))
                .with_help("write the first frame first, e.g. --frames 3..5 (frames 3 and 4)"));
        }
        Ok(a..b)
    };
    if let Some((a, b)) = s.split_once("..=") {
        let (a, b) = (n(a)?, n(b)?);
        return ordered(a, b.checked_add(1).ok_or_else(bad)?);
    }
    if let Some((a, b)) = s.split_once("..") {
        let a = if a.trim().is_empty() { 0 } else { n(a)? };
        if b.trim().is_empty() {
            return Ok(a..u32::MAX);
        }
        return ordered(a, n(b)?);
    }
    let f = n(s)?;
    Ok(f..f.checked_add(1).ok_or_else(bad)?)
}

/// Plan a render of `range` (clipped at the open end to the sequence).
pub fn plan(spec: &SceneSpec, plugins: &Plugins, range: Option<Range<u32>>, resume: bool) -> Result<Plan> {
    let n = spec.frame_count;
    let mut range = range.unwrap_or(0..n);
    if range.end == u32::MAX {
        range.end = n;
    }
    if range.start >= range.end || range.end > n {
        return Err(Error::new(format!(
            "frames {}..{} are outside the sequence, which has frames 0..{n}",
            range.start, range.end
        ))
        .with_help(format!("choose a range within 0..{n} (end exclusive), e.g. --frames 0..{n}")));
    }

    // Inputs must exist.
    for p in &spec.inputs {
        if !p.exists() {
            return Err(Error::new(format!("input '{}' does not exist", p.display()))
                .in_file(p)
                .with_help("check the path in the script (relative paths are beside the script)"));
        }
    }

    // Plug-ins must be creatable with their parameters (errors point at the script line).
    plugins
        .registry
        .kernels
        .create(&spec.kernel.name, &spec.kernel.params)
        .map_err(|e| spec.kernel.locate(e))?;
    plugins
        .registry
        .renderers
        .create(&spec.renderer.name, &renderer_params(spec)?)
        .map_err(|e| spec.renderer.locate(e))?;
    crate::engines::check_light(plugins, spec)?;
    crate::pipeline::background(spec).check()?;
    if spec.renderer.name == "path" && spec.background != Default::default() {
        return Err(spec
            .renderer
            .locate(Error::new("the path renderer renders only the constant ambient sky"))
            .with_help("leave out background(...) or choose the raster or march renderer"));
    }
    if let PhaseSpec::Named(p) = &spec.phase {
        plugins.registry.phases.create(&p.name, &p.params).map_err(|e| p.locate(e))?;
    }
    if let Some(sim) = spec.sim() {
        crate::sim::compile_rule(&sim.rule, sim.periodic, plugins)?;
    }

    // Grid dimensions (a .vol header is read; .npy shapes too).
    let dims = match &spec.source {
        DensitySource::Simulate(s) => s.dims,
        DensitySource::Volume { path, .. } => crate::engines::volume_dims(path)?,
        DensitySource::State { dir } => crate::engines::state_dims(dir)?,
    };
    let cells = dims.cells() as u64;
    let panels = 1 + spec.panels.len() as u64;
    let image = spec.width as u64 * spec.height as u64 * 16 * 3;
    let held = if panels > 1 {
        spec.width as u64 * spec.height as u64 * 16 * panels * (range.end - range.start) as u64
    } else {
        0
    };
    let memory = (cells as f64 * crate::BYTES_PER_CELL) as u64 + image + held;
    for (label, p) in &spec.panels {
        plan(p, plugins, Some(range.clone()), false).map_err(|e| e.context(format!("panel {label}")))?;
    }
    check_memory(memory, &format!("rendering a {dims} grid at {}x{}", spec.width, spec.height))?;

    // The output folder must be writable.
    nimbus_core::fsio::check_writable_dir(&spec.output.dir)?;

    let frames: Vec<u32> = range
        .clone()
        .filter(|&f| {
            !(resume && spec.output.frame_files(f).iter().all(|p| nimbus_output::frames::complete_frame(p)))
        })
        .collect();
    let steps = match spec.sim() {
        Some(_) => frames.iter().map(|&f| spec.steps_needed(f)).max().unwrap_or(0),
        None => 0,
    };

    let mut passes = Vec::new();
    let mut pass = |name: &'static str, runs: bool, why: String| passes.push(Pass { name, runs, why });
    match &spec.source {
        DensitySource::Simulate(sim) => {
            pass(
                "automaton",
                steps > 0 || !frames.is_empty(),
                format!(
                    "{} grid, steps 0..{steps} ({} of warm-up, then {} steps/s), checkpoints every {} steps",
                    sim.dims,
                    sim.warmup,
                    sim.rate,
                    crate::sim::CHECKPOINT_EVERY
                ),
            );
            let rule = crate::sim::compile_rule(&sim.rule, sim.periodic, plugins)?;
            let ext = rule.has_ext() || sim.forcing.has_extinction();
            pass(
                "extinction",
                ext,
                if rule.has_ext() {
                    format!("ext wave over {} offsets, T_ext = {}", rule.ext_offsets.len(), rule.t_ext)
                } else if ext {
                    format!("forcing extinction ({}) only; the rule has no ext wave", sim.forcing.ext_mode)
                } else {
                    "skipped: neither the rule nor the forcing has extinction, so no ext work".into()
                },
            );
            let st = sim.forcing.is_stochastic();
            pass(
                "forcing",
                st,
                if st {
                    format!(
                        "{} ellipsoid source(s), sampled per step",
                        sim.forcing.steps.first().map_or(0, |s| s.sources.len())
                    )
                } else {
                    "skipped: no sources and no background extinction".into()
                },
            );
            let w = sim.forcing.has_wind();
            pass("wind", w, if w { "advection every step".into() } else { "skipped: no wind".into() });
        }
        DensitySource::Volume { path, .. } => {
            pass("automaton", false, format!("skipped: the density is loaded from {}", path.display()))
        }
        DensitySource::State { dir } => {
            pass("automaton", false, format!("skipped: a saved state is loaded from {}", dir.display()))
        }
    }
    let sim_density = spec.sim().is_some();
    pass(
        "density",
        !frames.is_empty(),
        if sim_density || matches!(spec.source, DensitySource::State { .. }) {
            format!("kernel {} over the cloud bits, incremental per step", spec.kernel.name)
        } else {
            "read once from the volume file".into()
        },
    );
    let alphas: Vec<f64> = frames.iter().map(|&f| spec.frame_step(f).1).collect();
    let blends = sim_density && spec.blend && alphas.iter().any(|a| *a > 0.0);
    pass(
        "blend",
        blends,
        if blends {
            "frames fall between automaton steps: ρ = (1−α)·q_n + α·q_n+1".into()
        } else if !sim_density {
            "skipped: static density".into()
        } else {
            "skipped: every frame falls on an automaton step (or blending is off)".into()
        },
    );
    // Relighting happens when the lit density or the sun changes between consecutive frames;
    // lit per step, the densities are the automaton steps the frames blend between.
    let per_step = spec.lights_per_step();
    let mut relights = 0u64;
    let mut seen: Vec<((u64, u64), [u64; 3], u64)> = Vec::new();
    for &f in &frames {
        let (s, a) = spec.frame_step(f);
        let sun = spec.sun_at(f);
        let sk = (sun.dir.map(|x| x.to_bits()), sun.irradiance.to_bits());
        let dkeys: Vec<(u64, u64)> = match (sim_density, per_step) {
            (false, _) => vec![(0, 0)],
            (true, true) if a > 0.0 => vec![(s, 0), (s + 1, 0)],
            (true, true) => vec![(s, 0)],
            (true, false) => vec![(s, a.to_bits())],
        };
        for d in dkeys {
            let key = (d, sk.0, sk.1);
            // Per frame only the last light is kept; per step the last two steps' lights.
            let keep = if per_step { 2 } else { 1 };
            if !seen.iter().rev().take(keep).any(|k| *k == key) {
                relights += 1;
                seen.push(key);
            }
        }
    }
    let path_renderer = spec.renderer.name == "path";
    pass(
        "light",
        relights > 0 && !path_renderer,
        if path_renderer {
            "skipped: the path tracer computes its own light".into()
        } else if relights <= 1 {
            format!("light model {} computed once: static sun and density", spec.light.name)
        } else if per_step {
            format!(
                "light model {} computed once per automaton step ({relights} times), frames blend the lit volumes",
                spec.light.name
            )
        } else {
            format!("light model {} recomputed {relights} times (density or sun change)", spec.light.name)
        },
    );
    let cam = match &spec.camera {
        CameraSpec::Fixed(_) => "fixed camera".to_string(),
        CameraSpec::Keys(k) => format!("camera path of {} keys", k.len()),
        CameraSpec::PerFrame(_) => "camera sampled per frame".to_string(),
    };
    pass(
        "render",
        !frames.is_empty(),
        if frames.is_empty() {
            "skipped: every requested frame is already complete".into()
        } else {
            format!(
                "{} frame(s) with {} ({} preset) at {}x{}, {cam}",
                frames.len(),
                spec.renderer.name,
                spec.preset,
                spec.width,
                spec.height
            )
        },
    );
    let ov = !spec.overlays.is_empty() && spec.output.format != Format::Exr;
    pass(
        "overlays",
        ov,
        if ov {
            spec.overlays.join(", ")
        } else if spec.overlays.is_empty() {
            "skipped: no overlays requested".into()
        } else {
            "skipped: overlays are drawn only on PNG".into()
        },
    );
    let skipped = (range.end - range.start) as usize - frames.len();
    pass(
        "output",
        !frames.is_empty(),
        format!(
            "{} to {}{}{}",
            spec.output.format.extensions().join(" + "),
            spec.output.frame_path(range.start, spec.output.format.extensions()[0]).display(),
            if frames.len() > 1 { " …" } else { "" },
            if skipped > 0 { format!(" ({skipped} complete frame(s) skipped)") } else { String::new() }
        ),
    );
    if !spec.panels.is_empty() {
        passes.push(Pass {
            name: "panels",
            runs: true,
            why: format!(
                "{} panels side by side: {}{}",
                panels,
                spec.label,
                spec.panels.iter().map(|(l, _)| format!(", {l}")).collect::<String>()
            ),
        });
    }
    if range.start > 0 || range.end < n {
        passes.push(Pass {
            name: "range",
            runs: true,
            why: format!(
                "frames {}..{} of 0..{n}; frames outside the range are not rendered",
                range.start, range.end
            ),
        });
    }
    Ok(Plan { range, frames, steps, dims, passes, memory, relights })
}

/// The renderer's parameters: the preset's, overridden by the script's.
pub fn renderer_params(spec: &SceneSpec) -> Result<nimbus_core::Params> {
    let mut p = match nimbus_render::preset(&spec.renderer.name, &spec.preset) {
        Ok(p) => p,
        Err(_) => nimbus_core::Params::new(),
    };
    for (k, v) in &spec.renderer.params.0 {
        p.insert(k, v.clone());
    }
    Ok(p)
}

impl Plan {
    /// The plan as text (what `nimbus check` prints).
    pub fn describe(&self) -> String {
        let mut s = String::new();
        for p in &self.passes {
            s.push_str(&format!("  {} {:<11} {}\n", if p.runs { "run " } else { "skip" }, p.name, p.why));
        }
        s.push_str(&format!("  memory      about {}\n", fmt_bytes(self.memory)));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ranges() {
        assert_eq!(parse_frames("2..5").unwrap(), 2..5);
        assert_eq!(parse_frames("2..=5").unwrap(), 2..6);
        assert_eq!(parse_frames("7").unwrap(), 7..8);
        assert_eq!(parse_frames("3..").unwrap(), 3..u32::MAX);
        assert!(parse_frames("a..b").is_err());
        assert!(parse_frames("").is_err());
        for empty in ["5..3", "3..=2", "0..0"] {
            assert!(parse_frames(empty).unwrap_err().message.contains("is empty"), "{empty}");
        }
        assert!(parse_frames("4294967296").unwrap_err().message.contains("beyond the largest frame"));
        assert!(parse_frames("4294967295").is_err(), "no frame after the last u32");
        assert_eq!(parse_frames("0..=0").unwrap(), 0..1);
    }
}
