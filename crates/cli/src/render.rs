//! `nimbus render [SCRIPT]`: compile a scene script (or the embedded default scene), plan it,
//! refuse bad input before any work, and render the frames with a progress bar and a summary of
//! time per stage.

use nimbus_core::{Error, Result};
use nimbus_scene::pipeline::{self, Progress, RunOptions};
use nimbus_scene::plan::{self, Plan};
use nimbus_scene::spec::Format;
use nimbus_script::{Compiled, Options};
use std::io::{IsTerminal, Write};
use std::path::PathBuf;

/// Options shared by `render` and `check`.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct SceneArgs {
    /// Scene script (.rhai); without one, the embedded default scene.
    pub script: Option<PathBuf>,
    /// Output folder (overrides the script's).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Frames to render: A..B (end exclusive), A..=B, A.. or N.
    #[arg(long)]
    pub frames: Option<String>,
    /// Image width in pixels.
    #[arg(long)]
    pub width: Option<u32>,
    /// Image height in pixels.
    #[arg(long)]
    pub height: Option<u32>,
    /// Quality preset: preview, default or final.
    #[arg(long)]
    pub preset: Option<String>,
    /// Override a script parameter declared with param("KEY", default).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Seed of the automaton and of every random choice.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output format: png, exr or both.
    #[arg(long)]
    pub format: Option<String>,
    /// Extra folder of script plug-ins (also NIMBUS_PLUGIN_PATH).
    #[arg(long = "plugin-path", value_name = "DIR")]
    pub plugin_path: Vec<PathBuf>,
}

#[derive(clap::Args, Debug, Default)]
pub struct Args {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Worker threads (default: all cores). Output is identical for any count.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Skip frames whose files are already complete.
    #[arg(long)]
    pub resume: bool,
    /// Do not keep automaton checkpoints in OUT/.checkpoints.
    #[arg(long)]
    pub no_checkpoints: bool,
}

/// Compile the scene and apply the command-line overrides.
pub fn compile(a: &SceneArgs) -> Result<Compiled> {
    let mut opts = Options { plugin_paths: a.plugin_path.clone(), ..Options::default() };
    for kv in &a.set {
        opts.set(kv)?;
    }
    let mut c = match &a.script {
        Some(p) => nimbus_script::compile_file(p, &opts)?,
        None => nimbus_script::compile_default(&opts)?,
    };
    let max = nimbus_core::camera::MAX_IMAGE_SIDE;
    for (v, what) in [(a.width, "--width"), (a.height, "--height")] {
        if let Some(v) = v {
            if v == 0 || v > max {
                return Err(Error::new(format!("{what} {v} is out of range; allowed: 1 to {max}")));
            }
        }
    }
    if let Some(p) = &a.preset {
        if !nimbus_scene::spec::PRESETS.contains(&p.as_str()) {
            return Err(Error::new(format!("unknown preset '{p}'"))
                .with_help(format!("presets: {}", nimbus_scene::spec::PRESETS.join(", "))));
        }
    }
    let format = a.format.as_deref().map(Format::parse).transpose()?;
    c.spec.each_panel_mut(&mut |s| {
        if let Some(o) = &a.out {
            s.output.dir = o.clone();
        }
        if let Some(w) = a.width {
            s.width = w;
        }
        if let Some(h) = a.height {
            s.height = h;
        }
        if let Some(p) = &a.preset {
            s.preset = p.clone();
        }
        if let Some(seed) = a.seed {
            s.seed = seed;
        }
        if let Some(f) = format {
            s.output.format = f;
        }
    });
    Ok(c)
}

/// Plan the compiled scene for the requested frames.
pub fn plan_for(c: &Compiled, a: &SceneArgs, resume: bool) -> Result<Plan> {
    let range = a.frames.as_deref().map(plan::parse_frames).transpose()?;
    plan::plan(&c.spec, &c.plugins, range, resume)
}

fn fmt_dur(d: std::time::Duration) -> String {
    let s = d.as_secs_f64();
    if s < 1.0 {
        format!("{:.0} ms", s * 1e3)
    } else if s < 120.0 {
        format!("{s:.1} s")
    } else {
        format!("{}m{:02}s", (s / 60.0) as u64, (s % 60.0) as u64)
    }
}

pub fn run(a: Args) -> Result<()> {
    if let Some(n) = a.threads {
        if n == 0 || n > 1024 {
            return Err(Error::new(format!("--threads {n} is out of range; allowed: 1 to 1024")));
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .map_err(|e| Error::new(format!("cannot start {n} threads: {e}")))?;
    }
    let c = compile(&a.scene)?;
    let plan = plan_for(&c, &a.scene, a.resume)?;
    let name = a
        .scene
        .script
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| "the default scene".into());
    let skipped = (plan.range.end - plan.range.start) as usize - plan.frames.len();
    eprintln!(
        "nimbus: rendering {} frame(s) of {name} to {}{}",
        plan.frames.len(),
        c.spec.output.dir.display(),
        if skipped > 0 { format!(" ({skipped} already complete)") } else { String::new() }
    );
    let tty = std::io::stderr().is_terminal();
    let mut last_len = 0usize;
    let mut bar = |p: &Progress| {
        let width = 24;
        let filled = (width * p.frames_done).checked_div(p.frames_total).unwrap_or(width).min(width);
        let eta = p.eta().map(|e| format!("ETA {}", fmt_dur(e))).unwrap_or_else(|| "ETA …".into());
        let line = format!(
            "[{}{}] frame {}/{}  step {}/{}  {}  {eta}",
            "#".repeat(filled),
            ".".repeat(width - filled),
            p.frames_done,
            p.frames_total,
            p.step,
            p.steps_total,
            fmt_dur(p.elapsed)
        );
        if tty {
            eprint!("\r{line}{}", " ".repeat(last_len.saturating_sub(line.len())));
            last_len = line.len();
            let _ = std::io::stderr().flush();
        } else if p.frame.is_some() {
            eprintln!("{line}");
        }
    };
    let report = pipeline::run(
        &c.spec,
        &c.plugins,
        &plan,
        RunOptions { checkpoints: !a.no_checkpoints, progress: Some(&mut bar) },
    )?;
    if tty {
        eprintln!();
    }
    let total: f64 = report.timings.stages.iter().map(|(_, d)| d.as_secs_f64()).sum::<f64>().max(1e-9);
    eprintln!(
        "done: {} frame(s), {} file(s) in {}; automaton steps {}..{}, {} relight(s)",
        report.frames.len(),
        report.written.len(),
        fmt_dur(report.elapsed),
        report.resumed_from,
        report.steps,
        report.relights
    );
    for (stage, d) in &report.timings.stages {
        let per =
            if report.frames.is_empty() { 0.0 } else { d.as_secs_f64() * 1e3 / report.frames.len() as f64 };
        eprintln!(
            "  {stage:<10} {:>9}  {:>5.1} %  {per:>8.1} ms/frame",
            fmt_dur(*d),
            100.0 * d.as_secs_f64() / total
        );
    }
    if let Some(p) = report.written.first() {
        eprintln!("first file: {}", p.display());
    }
    Ok(())
}

/// `nimbus simulate SCRIPT`: the script's automaton and per-step forcing, without rendering.
pub struct ScriptSim {
    pub sets: Vec<String>,
    pub seed: Option<u64>,
    pub steps: Option<u64>,
    pub no_forcing: bool,
    pub save_state: Option<PathBuf>,
    pub coverage: Option<PathBuf>,
}

pub fn simulate_script(script: &std::path::Path, o: &ScriptSim) -> Result<()> {
    let mut opts = Options::default();
    for kv in &o.sets {
        opts.set(kv)?;
    }
    let c = nimbus_script::compile_file(script, &opts)?;
    let mut spec = c.spec.clone();
    if let Some(s) = o.seed {
        spec.seed = s;
    }
    let Some(sim) = spec.sim() else {
        return Err(Error::new("this scene loads its density instead of simulating it").in_file(script));
    };
    let mut sim = sim.clone();
    if o.no_forcing {
        sim.forcing.steps.clear();
    }
    if let Some(d) = &o.save_state {
        nimbus_core::fsio::check_writable_dir(d)?;
    }
    if let Some(dir) = o.coverage.as_ref().and_then(|p| p.parent()).filter(|d| !d.as_os_str().is_empty()) {
        nimbus_core::fsio::check_writable_dir(dir)?;
    }
    let steps = o.steps.unwrap_or_else(|| spec.steps_needed(spec.frame_count - 1));
    let t = std::time::Instant::now();
    let mut s = nimbus_scene::sim::Sim::new(&sim, spec.bbox, spec.seed, &c.plugins, None, 0)?;
    let mut rows = vec![format!("0,{}", s.state().coverage())];
    for k in 1..=steps {
        s.advance_to(k, |_| {})?;
        rows.push(format!("{k},{}", s.state().coverage()));
    }
    match &o.coverage {
        Some(p) => {
            nimbus_core::fsio::write_atomic(p, format!("step,coverage\n{}\n", rows.join("\n")).as_bytes())?
        }
        None => rows.iter().for_each(|r| println!("{}", r.replace(',', " "))),
    }
    if let Some(d) = &o.save_state {
        nimbus_automaton::io::save(d, s.state(), spec.seed, s.rule())?;
    }
    eprintln!("{steps} steps in {:.3} s; coverage {:.6}", t.elapsed().as_secs_f64(), s.state().coverage());
    Ok(())
}

/// `nimbus export SCRIPT`: the density of the script's frames (or `frames`, a range A..B) as
/// volumes; `path(frame, several)` names each file.
pub fn export_script(
    script: &std::path::Path,
    sets: &[String],
    frames: Option<&str>,
    path: &dyn Fn(u32, bool) -> Result<PathBuf>,
) -> Result<()> {
    let mut opts = Options::default();
    for kv in sets {
        opts.set(kv)?;
    }
    let c = nimbus_script::compile_file(script, &opts)?;
    let n = c.spec.frame_count;
    let mut range = frames.map(plan::parse_frames).transpose()?.unwrap_or(0..n);
    if range.end == u32::MAX {
        range.end = n;
    }
    if range.start >= range.end || range.end > n {
        return Err(Error::new(format!(
            "frames {}..{} are outside the sequence, which has frames 0..{n}",
            range.start, range.end
        )));
    }
    let list: Vec<u32> = range.collect();
    let several = list.len() > 1;
    let mut paths = Vec::new();
    for &f in &list {
        let p = path(f, several)?;
        if let Some(d) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            nimbus_core::fsio::check_writable_dir(d)?;
        }
        paths.push(p);
    }
    let t = std::time::Instant::now();
    let mut k = 0;
    nimbus_scene::pipeline::frame_densities(&c.spec, &c.plugins, &list, |_, g| {
        nimbus_density::volume::write_volume(&paths[k], g)?;
        k += 1;
        Ok(())
    })?;
    eprintln!(
        "{} volume(s) in {:.2} s, first {}",
        paths.len(),
        t.elapsed().as_secs_f64(),
        paths[0].display()
    );
    Ok(())
}
