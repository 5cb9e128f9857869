//! `nimbus bench pareto`: every renderer × light model × quality preset (and, in the full mode,
//! the knobs that matter) timed per frame and compared with a converged path-traced reference.
//!
//! Per scene: the reference is rendered by the `path` renderer at the reference resolution as
//! several independent passes (different seeds), whose mean is the reference and whose spread
//! gives the per-pixel standard error; it is cached on disk by scene hash. Each configuration is
//! timed at the benchmark resolution (median of several frames after warm-up), its image box-
//! filtered down to the reference resolution and compared: relative RMSE and bias over the cloud,
//! SSIM on the tonemapped images.

use crate::procedural::SceneKind;
use crate::refcache::{self, Reference};
use crate::scenes::{BenchScene, Lighting};
use crate::table::{Cell, Table};
use crate::timing::{measure, TimingPlan};
use crate::{BenchOptions, Report};
use nimbus_core::{Camera, Dims, Error, Image, Params, Result, Value};
use nimbus_density::DensityGrid;
use nimbus_illumination::path::{PathMode, PathTracer};
use nimbus_illumination::{LightModel, LightVolume, VolumeScene};
use nimbus_registry::Registry;
use nimbus_render::{RenderInput, Renderer};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// One point of the study: a renderer with its parameters, the light model feeding it, and an
/// optional phase-function override (the paper's eq. 12 in place of the scene's phase).
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub renderer: String,
    pub preset: String,
    /// The preset's parameters with any knob override applied.
    pub render_params: Params,
    /// `None` for the path tracer, which computes its own light.
    pub light: Option<String>,
    pub light_params: Params,
    /// Phase function used by the light model and the eye pass instead of the scene's.
    pub phase: Option<(String, Params)>,
    /// The knob this configuration varies, e.g. `step=0.5` (empty for a plain preset).
    pub knob: String,
    /// The density grid coarsened this many cells per axis into one (mean of each block) before
    /// lighting and rendering: the grid-size knob (1: the scene's grid).
    pub coarsen: usize,
}

impl Config {
    /// `raster/mfs/default` plus the phase override and knob, e.g. `raster/mfs/default fan2014(g=0.3)`.
    pub fn label(&self) -> String {
        let mut s = format!("{}/{}/{}", self.renderer, self.light.as_deref().unwrap_or("-"), self.preset);
        if let Some((name, p)) = &self.phase {
            let show = |v: &Value| match v {
                Value::Text(t) => t.clone(),
                v => v.to_string(),
            };
            let args: Vec<String> = p.0.iter().map(|(k, v)| format!("{k}={}", show(v))).collect();
            s.push_str(&format!(" {name}({})", args.join(",")));
        }
        if !self.knob.is_empty() {
            s.push_str(&format!(" {}", self.knob));
        }
        s
    }

    /// The series a point is drawn in: renderer and light model.
    pub fn family(&self) -> String {
        let mut s = format!("{}/{}", self.renderer, self.light.as_deref().unwrap_or("path"));
        if self.is_paper_method() {
            s = "paper: mfs + eq. 12".into();
        }
        s
    }

    /// The paper's own method: Harris's multiple forward scattering with the eq. 12 phase function.
    pub fn is_paper_method(&self) -> bool {
        self.light.as_deref() == Some("mfs") && self.phase.as_ref().is_some_and(|(n, _)| n == "fan2014")
    }
}

fn float(v: f64) -> Value {
    Value::Float(v)
}

/// The configurations of a run. Quick: every renderer × light × preset, plus the paper's method at
/// each preset. Full: also step-size and light knobs and the phase alternatives.
pub fn configs(reg: &Registry, full: bool) -> Result<Vec<Config>> {
    let mut out = Vec::new();
    let lights: Vec<String> = reg.lights.names().iter().map(|s| s.to_string()).collect();
    let mut renderers: Vec<&str> = reg.renderers.names();
    if !renderers.contains(&"path") {
        renderers.push("path");
    }
    for renderer in renderers {
        for preset in nimbus_render::PRESETS {
            let render_params = nimbus_render::preset(renderer, preset)?;
            if renderer == "path" {
                // The quick run keeps only the cheapest path-tracer preset as a point.
                if full || preset == "preview" {
                    out.push(Config {
                        renderer: renderer.into(),
                        preset: preset.into(),
                        render_params,
                        light: None,
                        light_params: Params::new(),
                        phase: None,
                        knob: String::new(),
                        coarsen: 1,
                    });
                }
                continue;
            }
            for light in &lights {
                let base = Config {
                    renderer: renderer.into(),
                    preset: preset.into(),
                    render_params: render_params.clone(),
                    light: Some(light.clone()),
                    light_params: Params::new(),
                    phase: None,
                    knob: String::new(),
                    coarsen: 1,
                };
                if light == "mfs" {
                    // The paper's method: eq. 12 at the paper's g = 0.3, and at the scene's g = 0.5
                    // (where eq. 12 goes negative backward, so clamped to 0 there).
                    for (g, negative) in [(0.3, "refuse"), (0.5, "clamp")] {
                        let p =
                            Params::new().with("g", float(g)).with("negative", Value::Text(negative.into()));
                        out.push(Config { phase: Some(("fan2014".into(), p)), ..base.clone() });
                    }
                }
                out.push(base);
            }
        }
    }
    if full {
        for renderer in ["raster", "march"] {
            for step in [0.25, 0.5, 2.0, 4.0] {
                let mut p = nimbus_render::preset(renderer, "default")?;
                p.insert("step", float(step));
                for light in ["mfs", "octaves", "escape"] {
                    if lights.iter().any(|l| l == light) {
                        out.push(Config {
                            renderer: renderer.into(),
                            preset: "default".into(),
                            render_params: p.clone(),
                            light: Some(light.into()),
                            light_params: Params::new(),
                            phase: None,
                            knob: format!("step={step}"),
                            coarsen: 1,
                        });
                    }
                }
            }
        }
        let raster_default = nimbus_render::preset("raster", "default")?;
        for (name, params) in [
            ("rayleigh", Params::new()),
            ("cornette-shanks", Params::new().with("g", float(0.5))),
            ("henyey-greenstein", Params::new().with("g", float(0.3))),
        ] {
            out.push(Config {
                renderer: "raster".into(),
                preset: "default".into(),
                render_params: raster_default.clone(),
                light: Some("mfs".into()),
                light_params: Params::new(),
                phase: Some((name.into(), params)),
                knob: String::new(),
                coarsen: 1,
            });
        }
        for (knob, params) in [
            ("gamma=0.03", Params::new().with("gamma", float(0.03))),
            ("gamma=0.3", Params::new().with("gamma", float(0.3))),
            ("form=harris", Params::new().with("form", Value::Text("harris".into()))),
            ("sky_dirs=26", Params::new().with("sky_dirs", Value::Text("26".into()))),
            ("integrator=sweep", Params::new().with("integrator", Value::Text("sweep".into()))),
            ("octaves=3", Params::new().with("octaves", Value::Int(3))),
            ("coarse=1", Params::new().with("coarse", Value::Int(1))),
            ("coarse=4", Params::new().with("coarse", Value::Int(4))),
            // The light-volume resolution: the whole light pass on the 2× coarser grid.
            ("res=2", Params::new().with("res", Value::Text("2".into()))),
        ] {
            for light in ["mfs", "single", "octaves", "escape"] {
                let Some(entry) = reg.lights.find(light) else { continue };
                if params.0.keys().all(|k| entry.info.params.iter().any(|p| &p.name == k)) {
                    out.push(Config {
                        renderer: "raster".into(),
                        preset: "default".into(),
                        render_params: raster_default.clone(),
                        light: Some(light.into()),
                        light_params: params.clone(),
                        phase: None,
                        knob: knob.into(),
                        coarsen: 1,
                    });
                }
            }
        }
        // Grid size: the same cloud on a grid 2× coarser per axis (8× fewer cells).
        for light in ["mfs", "escape"] {
            if lights.iter().any(|l| l == light) {
                out.push(Config {
                    renderer: "raster".into(),
                    preset: "default".into(),
                    render_params: raster_default.clone(),
                    light: Some(light.into()),
                    light_params: Params::new(),
                    phase: None,
                    knob: "grid=1/2".into(),
                    coarsen: 2,
                });
            }
        }
    }
    Ok(out)
}

/// `g` with each block of `f`³ cells replaced by one holding their mean (blocks at the far
/// faces may be partial), over the same box: what a coarser simulation grid would give.
pub fn coarsen(g: &DensityGrid, f: usize) -> Result<DensityGrid> {
    let d = g.dims;
    let c = Dims::new(d.nx.div_ceil(f), d.ny.div_ceil(f), d.nz.div_ceil(f), 4.0)?;
    let mut data = vec![0.0f32; c.cells()];
    for k in 0..c.nz {
        for j in 0..c.ny {
            for i in 0..c.nx {
                let (mut sum, mut n) = (0.0f64, 0usize);
                for z in k * f..((k + 1) * f).min(d.nz) {
                    for y in j * f..((j + 1) * f).min(d.ny) {
                        for x in i * f..((i + 1) * f).min(d.nx) {
                            sum += g.data[d.index(x, y, z)] as f64;
                            n += 1;
                        }
                    }
                }
                data[c.index(i, j, k)] = (sum / n as f64) as f32;
            }
        }
    }
    DensityGrid::from_data(c, g.bbox, data)
}

/// The scenes of a run: quick — a simulated common scene (64×64×32) front-lit and the imported
/// volume (dense) back-lit; full — simulated single/common/large (128×128×64) front- and
/// back-lit, and the imported volume thin and dense, both sides.
pub fn scenes(opts: &BenchOptions, width: u32) -> Result<Vec<BenchScene>> {
    let vol = crate::scenes::load_reference_volume()?;
    let mut out = Vec::new();
    if opts.full {
        let dims = Dims::new(128, 128, 64, 8.0)?;
        for kind in SceneKind::ALL {
            for l in [Lighting::Front, Lighting::Back] {
                out.push(BenchScene::simulated(kind, dims, l, opts.seed, width, 80)?);
            }
        }
        for (name, sigma_t) in [("cloudvol-thin", 4.0), ("cloudvol-dense", 18.0)] {
            for l in [Lighting::Front, Lighting::Back] {
                out.push(BenchScene::imported(name, vol.clone(), sigma_t, l, width));
            }
        }
    } else {
        let dims = Dims::new(64, 64, 32, 8.0)?;
        out.push(BenchScene::simulated(SceneKind::Common, dims, Lighting::Front, opts.seed, width, 60)?);
        out.push(BenchScene::imported("cloudvol-dense", vol, 18.0, Lighting::Back, width));
    }
    Ok(out)
}

/// Box-filter an image down by an integer factor (a pixel of the result is the mean of its
/// factor² sub-pixels, which is what a box-filtered pixel of the coarse camera sees).
pub fn downsample(img: &Image, factor: u32) -> Result<Image> {
    if factor == 0 || img.width % factor != 0 || img.height % factor != 0 {
        return Err(Error::new(format!("cannot shrink a {}x{} image by {factor}", img.width, img.height)));
    }
    let (w, h) = (img.width / factor, img.height / factor);
    let mut out = Image::new(w, h);
    let inv = 1.0 / (factor * factor) as f32;
    for y in 0..h {
        for x in 0..w {
            let mut s = [0.0f32; 4];
            for dy in 0..factor {
                for dx in 0..factor {
                    let p = img.get(x * factor + dx, y * factor + dy);
                    for c in 0..4 {
                        s[c] += p[c];
                    }
                }
            }
            out.set(x, y, s.map(|v| v * inv));
        }
    }
    Ok(out)
}

/// Settings of the reference renders.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefSettings {
    pub width: u32,
    pub spp: u32,
}

fn reference(scene: &BenchScene, vs: &VolumeScene, s: RefSettings, cache: &Path) -> Result<Reference> {
    reference_in_mode(scene, vs, s, cache, PathMode::Full)
}

/// The path-traced reference of `scene` in `mode` (full or single scattering), cached.
pub(crate) fn reference_in_mode(
    scene: &BenchScene,
    vs: &VolumeScene,
    s: RefSettings,
    cache: &Path,
    mode: PathMode,
) -> Result<Reference> {
    let small = scene.at_resolution(s.width, s.width);
    let name = match mode {
        PathMode::Full => "full",
        PathMode::SingleScatter => "single",
    };
    let settings = format!("path {name} {}x{} spp={} seed=7ef0", s.width, s.width, s.spp);
    let key = refcache::key(small.content_hash(), &settings);
    refcache::load_or_compute(cache, &key, &scene.name, || {
        let pt = PathTracer { spp: s.spp, seed: 0x7ef0, mode, max_depth: None };
        let r = pt.render(vs, &small.camera)?;
        Ok((r.image, r.stderr, s.spp))
    })
}

/// One configuration's result on one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub scene: String,
    pub config: Config,
    /// Median light pass (0 for the path tracer).
    pub light_ms: f64,
    /// Median eye pass at the benchmark resolution.
    pub render_ms: f64,
    pub rel_rmse: f64,
    pub bias: f64,
    pub ssim: f64,
}

impl Outcome {
    /// A frame of a dynamic scene pays the eye pass and its share of the light pass, which the
    /// pipeline runs once per automaton step (12 steps/s at 24 fps: half a pass per frame).
    pub fn frame_ms(&self) -> f64 {
        crate::sim::AUTOMATON_RATE / crate::sim::FRAME_RATE * self.light_ms + self.render_ms
    }
}

fn scene_with_phase(
    reg: &Registry,
    vs: &VolumeScene,
    phase: &Option<(String, Params)>,
) -> Result<VolumeScene> {
    let mut v = vs.clone();
    if let Some((name, params)) = phase {
        v.phase = reg.phases.create(name, params)?;
    }
    Ok(v)
}

/// Light volumes already computed for a scene, keyed by model, parameters and phase: the light
/// pass does not depend on the renderer, so each is computed (and timed) once.
pub(crate) type LightCache = HashMap<String, (Arc<LightVolume>, f64)>;

/// Median milliseconds of `f`, or the single run's time when one run already takes over half a
/// second (slow exact light passes, the path tracer), returning the last result.
fn timed<T>(plan: TimingPlan, mut f: impl FnMut() -> Result<T>) -> Result<(T, f64)> {
    let (first, t) = crate::timing::time_once(&mut f);
    let first = first?;
    if t > 0.5 {
        return Ok((first, t * 1e3));
    }
    let mut err = None;
    let st = measure(plan, || {
        if let Err(e) = f() {
            err.get_or_insert(e);
        }
    });
    match err {
        Some(e) => Err(e),
        None => Ok((first, st.median_ms())),
    }
}

pub(crate) fn evaluate(
    reg: &Registry,
    cfg: &Config,
    scene: &BenchScene,
    vs: &VolumeScene,
    reference: &Reference,
    plan: TimingPlan,
    tm: &nimbus_output::ToneMap,
    lights: &mut LightCache,
) -> Result<Outcome> {
    let vs = scene_with_phase(reg, vs, &cfg.phase)?;
    let cam: Camera = scene.camera;
    if cfg.renderer == "path" && reg.renderers.find("path").is_none() {
        // The path tracer as a configuration (not registered as a renderer in this build):
        // one timed render at the benchmark resolution.
        let spp = match cfg.render_params.0.get("spp") {
            Some(Value::Int(n)) => (*n).clamp(1, 1 << 20) as u32,
            _ => 16,
        };
        let pt = PathTracer { spp, seed: 0x51, mode: PathMode::Full, max_depth: None };
        let (img, t) = crate::timing::time_once(|| pt.render(&vs, &cam));
        return finish(cfg, scene, reference, tm, 0.0, t * 1e3, &img?.image);
    }
    let renderer: Arc<dyn Renderer> = reg.renderers.create(&cfg.renderer, &cfg.render_params)?;
    let (light, light_ms) = match &cfg.light {
        Some(name) => {
            let key = format!("{name} {:?} {:?}", cfg.light_params, cfg.phase);
            match lights.get(&key) {
                Some((l, ms)) => (Some(l.clone()), *ms),
                None => {
                    let model: Arc<dyn LightModel> = reg.lights.create(name, &cfg.light_params)?;
                    let (l, ms) = timed(plan, || model.compute(&vs))?;
                    let l = Arc::new(l);
                    lights.insert(key, (l.clone(), ms));
                    (Some(l), ms)
                }
            }
        }
        None => (None, 0.0),
    };
    let input = RenderInput::new(&vs, light.as_deref(), &cam);
    let (img, render_ms) = timed(plan, || renderer.render(&input))?;
    finish(cfg, scene, reference, tm, light_ms, render_ms, &img)
}

/// Every configuration on one scene, in order: light passes shared between renderers, and the
/// coarsened grids of the grid-size knob built once each. A configuration's own failure is its
/// entry's error; failing to build a coarsened scene fails the whole call.
pub(crate) fn evaluate_all(
    reg: &Registry,
    cfgs: &[Config],
    scene: &BenchScene,
    vs: &VolumeScene,
    reference: &Reference,
    plan: TimingPlan,
    tm: &nimbus_output::ToneMap,
) -> Result<Vec<Result<Outcome>>> {
    let mut lights = LightCache::new();
    let mut coarse: HashMap<usize, (BenchScene, VolumeScene, LightCache)> = HashMap::new();
    let mut out = Vec::with_capacity(cfgs.len());
    for cfg in cfgs {
        out.push(if cfg.coarsen > 1 {
            use std::collections::hash_map::Entry;
            let (cs, cvs, cl) = match coarse.entry(cfg.coarsen) {
                Entry::Occupied(e) => e.into_mut(),
                Entry::Vacant(e) => {
                    let cs = BenchScene {
                        density: Arc::new(coarsen(&scene.density, cfg.coarsen)?),
                        ..scene.clone()
                    };
                    let cvs = cs.volume_scene(&reg.phases)?;
                    e.insert((cs, cvs, LightCache::new()))
                }
            };
            evaluate(reg, cfg, cs, cvs, reference, plan, tm, cl)
        } else {
            evaluate(reg, cfg, scene, vs, reference, plan, tm, &mut lights)
        });
    }
    Ok(out)
}

fn finish(
    cfg: &Config,
    scene: &BenchScene,
    reference: &Reference,
    tm: &nimbus_output::ToneMap,
    light_ms: f64,
    render_ms: f64,
    img: &Image,
) -> Result<Outcome> {
    if !img.is_valid() {
        return Err(Error::new(format!(
            "{} rendered non-finite pixels or alpha outside [0, 1]",
            cfg.label()
        )));
    }
    let factor = img.width / reference.image.width;
    let small = downsample(img, factor)?;
    let m = nimbus_output::compare(&small, &reference.image, 0.02, 8, tm)?;
    Ok(Outcome {
        scene: scene.name.clone(),
        config: cfg.clone(),
        light_ms,
        render_ms,
        rel_rmse: m.rel_rmse,
        bias: m.bias,
        ssim: m.ssim,
    })
}

/// Knobs of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParetoPlan {
    /// Width (= height) the configurations are timed at.
    pub width: u32,
    pub reference: RefSettings,
    pub timing: TimingPlan,
}

impl ParetoPlan {
    pub fn for_options(opts: &BenchOptions) -> ParetoPlan {
        if opts.full {
            ParetoPlan {
                width: 512,
                reference: RefSettings { width: 128, spp: 2048 },
                timing: TimingPlan::standard(),
            }
        } else {
            ParetoPlan {
                width: 512,
                reference: RefSettings { width: 64, spp: 1024 },
                timing: TimingPlan {
                    warmup: 1,
                    min_reps: 3,
                    max_reps: 9,
                    min_time: std::time::Duration::from_millis(60),
                },
            }
        }
    }
}

/// The verdict on the paper's method for one scene: each paper configuration and the
/// configurations that beat it in both time and error.
pub fn paper_verdict(outcomes: &[Outcome]) -> Vec<(usize, Vec<usize>)> {
    let pts: Vec<(f64, f64)> = outcomes.iter().map(|o| (o.frame_ms(), o.rel_rmse)).collect();
    outcomes
        .iter()
        .enumerate()
        .filter(|(_, o)| o.config.is_paper_method())
        .map(|(i, _)| (i, crate::front::dominators(&pts, i)))
        .collect()
}

/// The relative RMSE against the noise-free truth estimated from the RMSE against a reference
/// with relative noise `noise`: the reference's noise is independent of the image's error, so
/// E(RMSE²) = RMSE_true² + noise², and RMSE_true ≈ √(max(RMSE² − noise², 0)).
pub fn beyond_noise(rel_rmse: f64, noise: f64) -> f64 {
    (rel_rmse * rel_rmse - noise * noise).max(0.0).sqrt()
}

fn summary_columns() -> Vec<String> {
    let mut c: Vec<String> = ["scene", "ref noise %", "default frame ms", "default RMSE %"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    c.extend(crate::table::check_columns("beyond noise %"));
    c.extend(
        ["most accurate real-time", "its RMSE %", "its frame ms", "paper dominated?"]
            .iter()
            .map(|s| s.to_string()),
    );
    c
}

/// One scene's line: the default configuration against the 10 % accuracy target, the most
/// accurate configuration that is not the path tracer, and whether every paper configuration is
/// dominated.
fn summary_row(
    scene: &BenchScene,
    noise: f64,
    outcomes: &[Outcome],
    verdict: &[(usize, Vec<usize>)],
) -> Vec<Cell> {
    let is_default = |o: &Outcome| {
        o.config.renderer == nimbus_scene::DEFAULT_RENDERER
            && o.config.preset == "default"
            && o.config.light.as_deref() == Some(nimbus_scene::DEFAULT_LIGHT)
            && o.config.knob.is_empty()
            && o.config.light_params.0.is_empty()
            && o.config.phase.is_none()
    };
    let mut r = vec![Cell::text(&scene.name), Cell::Num(noise * 100.0, 2)];
    match outcomes.iter().find(|o| is_default(o)) {
        Some(d) => {
            r.push(Cell::Num(d.frame_ms(), 2));
            r.push(Cell::Num(d.rel_rmse * 100.0, 2));
            r.extend(crate::table::check_cells(
                beyond_noise(d.rel_rmse, noise) * 100.0,
                Some(crate::Goal::AtMost(10.0)),
                None,
            ));
        }
        None => r.extend([Cell::Empty, Cell::Empty, Cell::Empty, Cell::Empty, Cell::Empty, Cell::Empty]),
    }
    let best = outcomes
        .iter()
        .filter(|o| o.config.renderer != "path")
        .min_by(|a, b| a.rel_rmse.total_cmp(&b.rel_rmse));
    match best {
        Some(b) => r.extend([
            Cell::text(b.config.label()),
            Cell::Num(b.rel_rmse * 100.0, 2),
            Cell::Num(b.frame_ms(), 2),
        ]),
        None => r.extend([Cell::Empty, Cell::Empty, Cell::Empty]),
    }
    let all_dominated = !verdict.is_empty() && verdict.iter().all(|(_, d)| !d.is_empty());
    r.push(Cell::text(if verdict.is_empty() {
        "-"
    } else if all_dominated {
        "yes"
    } else {
        "no"
    }));
    r
}

fn columns() -> Vec<String> {
    [
        "config",
        "light ms",
        "render ms",
        "frame ms",
        "rel RMSE %",
        "bias %",
        "SSIM",
        "front",
        "paper dominated by",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// `nimbus bench pareto`.
pub fn run(opts: &BenchOptions) -> Result<()> {
    let reg = Registry::builtin();
    let plan = ParetoPlan::for_options(opts);
    let mut report = Report::start("pareto", &opts.command);
    let cfgs = configs(&reg, opts.full)?;
    let scenes = scenes(opts, plan.width)?;
    let cache = opts.out.join("ref-cache");
    let tm = nimbus_output::ToneMap::default();
    let mut verdicts = Vec::new();
    let mut summary = Table::new(
        "summary",
        "Pareto summary: accuracy of the default and the paper's method",
        summary_columns(),
    );
    for scene in &scenes {
        let vs = scene.volume_scene(&reg.phases)?;
        let (reference, t) = crate::timing::time_once(|| reference(scene, &vs, plan.reference, &cache));
        let reference = reference?;
        let mask = nimbus_output::Mask::from_alpha(&reference.image, 0.02);
        let noise = reference.rel_noise(&mask.on);
        println!(
            "{}: reference {}x{} at {} spp ({}; relative noise {:.2} %)",
            scene.name,
            reference.image.width,
            reference.image.height,
            reference.spp,
            if reference.cached { "cached".to_string() } else { format!("{t:.1} s") },
            noise * 100.0
        );
        let mut outcomes = Vec::new();
        for (cfg, result) in
            cfgs.iter().zip(evaluate_all(&reg, &cfgs, scene, &vs, &reference, plan.timing, &tm)?)
        {
            match result {
                Ok(o) => outcomes.push(o),
                Err(e) => println!("  {}: skipped: {}", cfg.label(), e.message),
            }
        }
        let pts: Vec<(f64, f64)> = outcomes.iter().map(|o| (o.frame_ms(), o.rel_rmse)).collect();
        let front = nimbus_output::pareto_front(&pts);
        let verdict = paper_verdict(&outcomes);
        let mut table = Table::new(
            &scene.name.replace(['/', ' '], "_"),
            &format!(
                "Pareto: {} ({}x{}, reference noise {:.2} %)",
                scene.name,
                plan.width,
                plan.width,
                noise * 100.0
            ),
            columns(),
        );
        let mut order: Vec<usize> = (0..outcomes.len()).collect();
        order.sort_by(|&a, &b| pts[a].0.total_cmp(&pts[b].0));
        for i in order {
            let o = &outcomes[i];
            let dominated_by = verdict.iter().find(|(p, _)| *p == i).map(|(_, d)| {
                if d.is_empty() {
                    "none".to_string()
                } else {
                    let mut best: Vec<&usize> = d.iter().collect();
                    best.sort_by(|&&a, &&b| pts[a].1.total_cmp(&pts[b].1));
                    format!("{} (+{} more)", outcomes[*best[0]].config.label(), d.len() - 1)
                }
            });
            table.push(vec![
                Cell::text(o.config.label()),
                Cell::Num(o.light_ms, 3),
                Cell::Num(o.render_ms, 3),
                Cell::Num(o.frame_ms(), 3),
                Cell::Num(o.rel_rmse * 100.0, 2),
                Cell::Num(o.bias * 100.0, 2),
                Cell::Num(o.ssim, 4),
                Cell::text(if front.contains(&i) { "*" } else { "" }),
                dominated_by.map_or(Cell::Empty, Cell::text),
            ]);
        }
        table.note(format!(
            "reference: path tracer, full multiple scattering, {} spp at {}x{}; configurations timed at {}x{} and box-filtered down",
            reference.spp, reference.image.width, reference.image.height, plan.width, plan.width
        ));
        table.note(format!(
            "frame ms = {:.2} x light pass (lit once per automaton step, {} steps/s at {} fps) + eye pass; * = on the Pareto front of (frame ms, rel RMSE)",
            crate::sim::AUTOMATON_RATE / crate::sim::FRAME_RATE,
            crate::sim::AUTOMATON_RATE,
            crate::sim::FRAME_RATE
        ));
        // The plot: one series per renderer/light family.
        // Only front points and the paper's configurations are labelled, so labels stay legible.
        let mut series: Vec<nimbus_output::Series> = Vec::new();
        for (i, o) in outcomes.iter().enumerate() {
            let fam = o.config.family();
            let label = if front.contains(&i) || o.config.is_paper_method() && o.config.preset == "default" {
                o.config.label()
            } else {
                String::new()
            };
            let pt = (o.frame_ms(), o.rel_rmse * 100.0, label);
            match series.iter_mut().find(|s| s.name == fam) {
                Some(s) => s.points.push(pt),
                None => series.push(nimbus_output::Series { name: fam, points: vec![pt] }),
            }
        }
        let png = opts.out.join(format!("pareto_{}.png", table.name));
        let popts = nimbus_output::PlotOptions {
            title: format!("{}: ms per frame against error", scene.name),
            y_label: "relative RMSE % vs path tracer".into(),
            ..Default::default()
        };
        nimbus_output::plot_pareto_with(&png, &popts, &series, true)?;
        println!("wrote {}", png.display());
        for (p, d) in &verdict {
            verdicts.push(serde_json::json!({
                "scene": scene.name,
                "paper_config": outcomes[*p].config.label(),
                "rel_rmse": outcomes[*p].rel_rmse,
                "frame_ms": outcomes[*p].frame_ms(),
                "dominated_by": d.iter().map(|&j| outcomes[j].config.label()).collect::<Vec<_>>(),
            }));
        }
        report.add(table);
        summary.push(summary_row(scene, noise, &outcomes, &verdict));
    }
    summary.note(format!(
        "default = the defaults of a scene script: {} renderer, default preset, {} light model, with the scene's own medium (its phase function is part of the cloud, not of the preset); the paper's method (mfs + eq. 12) is listed apart",
        nimbus_scene::DEFAULT_RENDERER,
        nimbus_scene::DEFAULT_LIGHT
    ));
    summary.note(
        "noise = the reference's own relative standard error over the cloud: RMSE below it is not resolved",
    );
    summary.note(
        "beyond noise = sqrt(RMSE^2 - noise^2), the estimated RMSE against the noise-free full multiple scattering (the reference's noise is independent of the image's error and adds in quadrature); the 10 % target is judged on it",
    );
    summary.note("paper dominated = some configuration is at least as fast and as accurate as every paper configuration (mfs + eq. 12), and better in one");
    report.add(summary);
    report.extra.insert("paper_method_verdicts".into(), serde_json::Value::Array(verdicts));
    for p in report.write(&opts.out)? {
        println!("wrote {}", p.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The grid-size knob renders the coarsened cloud: against the fine image as reference it
    /// errs, a little, where the full-resolution configuration does not err at all.
    #[test]
    fn grid_knob_renders_the_coarsened_scene() {
        let reg = Registry::builtin();
        let dims = Dims::new(32, 32, 16, 4.0).unwrap();
        let scene = BenchScene::procedural(SceneKind::Single, dims, Lighting::Front, 3, 32).unwrap();
        let vs = scene.volume_scene(&reg.phases).unwrap();
        let base = Config {
            renderer: "raster".into(),
            preset: "default".into(),
            render_params: nimbus_render::preset("raster", "default").unwrap(),
            light: Some("mfs".into()),
            light_params: Params::new(),
            phase: None,
            knob: String::new(),
            coarsen: 1,
        };
        let light = reg.lights.create("mfs", &Params::new()).unwrap().compute(&vs).unwrap();
        let renderer = reg.renderers.create("raster", &base.render_params).unwrap();
        let image = renderer.render(&RenderInput::new(&vs, Some(&light), &scene.camera)).unwrap();
        let n = image.data.len();
        let reference = Reference { image, stderr: vec![0.0; n], spp: 1, seconds: 0.0, cached: false };
        let coarse = Config { knob: "grid=1/2".into(), coarsen: 2, ..base.clone() };
        let plan = TimingPlan { warmup: 0, min_reps: 1, max_reps: 1, min_time: std::time::Duration::ZERO };
        let tm = nimbus_output::ToneMap::default();
        let r = evaluate_all(&reg, &[base, coarse], &scene, &vs, &reference, plan, &tm).unwrap();
        let (fine, coarse) = (r[0].as_ref().unwrap(), r[1].as_ref().unwrap());
        assert_eq!(fine.rel_rmse, 0.0);
        assert!(coarse.rel_rmse > 0.001 && coarse.rel_rmse < 0.5, "{}", coarse.rel_rmse);
    }

    #[test]
    fn coarsen_takes_block_means_and_keeps_the_box() {
        let d = Dims::new(5, 4, 3, 4.0).unwrap();
        let data: Vec<f32> = (0..d.cells()).map(|i| i as f32).collect();
        let g = DensityGrid::from_data(d, nimbus_core::Bbox::unit_cells(d), data).unwrap();
        let c = coarsen(&g, 2).unwrap();
        assert_eq!((c.dims.nx, c.dims.ny, c.dims.nz), (3, 2, 2));
        assert_eq!(c.bbox, g.bbox);
        // Block (0,0,0): cells x 0-1, y 0-1, z 0-1; the last x block is one cell wide, the
        // last z block one layer deep.
        let mean = |xs: &[usize]| xs.iter().map(|&i| i as f32).sum::<f32>() / xs.len() as f32;
        assert_eq!(c.at(0, 0, 0), mean(&[0, 1, 5, 6, 20, 21, 25, 26]));
        assert_eq!(c.at(2, 1, 1), mean(&[54, 59]));
        assert_eq!(coarsen(&g, 1).unwrap().data, g.data);
    }

    #[test]
    fn beyond_noise_recovers_the_error_against_the_truth() {
        // A truth t, an approximation with 6 % relative error, a reference with 4 % relative
        // noise: the measured RMSE (≈ 7.2 %) overstates the error; beyond_noise recovers 6 %.
        let mut rng = nimbus_core::rng::SplitMix64::new(9);
        let mut gauss = || (0..12).map(|_| rng.next_f64()).sum::<f64>() - 6.0;
        let n = 200_000;
        let t: Vec<f64> = (0..n).map(|i| 1.0 + (i % 17) as f64 * 0.1).collect();
        let a: Vec<f64> = t.iter().map(|v| v * (1.0 + 0.06 * gauss())).collect();
        let r: Vec<f64> = t.iter().map(|v| v * (1.0 + 0.04 * gauss())).collect();
        let rel = |x: &[f64], y: &[f64]| {
            let e: f64 = x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum();
            (e / y.iter().map(|q| q * q).sum::<f64>()).sqrt()
        };
        let noise = (t.iter().map(|v| (0.04 * v) * (0.04 * v)).sum::<f64>()
            / r.iter().map(|q| q * q).sum::<f64>())
        .sqrt();
        let measured = rel(&a, &r);
        assert!((measured - 0.072).abs() < 0.003, "measured {measured}");
        let est = beyond_noise(measured, noise);
        assert!((est - rel(&a, &t)).abs() < 0.002, "estimate {est} against {}", rel(&a, &t));
        assert_eq!(beyond_noise(0.02, 0.03), 0.0);
    }

    #[test]
    fn downsample_is_the_box_mean() {
        let mut img = Image::new(4, 2);
        for (n, p) in img.data.iter_mut().enumerate() {
            *p = [n as f32, 2.0 * n as f32, 1.0, if n % 2 == 0 { 0.0 } else { 1.0 }];
        }
        let s = downsample(&img, 2).unwrap();
        assert_eq!((s.width, s.height), (2, 1));
        // Pixels 0, 1, 4, 5 and 2, 3, 6, 7.
        assert_eq!(s.get(0, 0), [2.5, 5.0, 1.0, 0.5]);
        assert_eq!(s.get(1, 0), [4.5, 9.0, 1.0, 0.5]);
        assert!(downsample(&img, 3).is_err() && downsample(&img, 0).is_err());
        assert_eq!(downsample(&img, 1).unwrap(), img);
    }

    #[test]
    fn configurations_cover_every_renderer_light_and_preset() {
        let reg = Registry::builtin();
        let quick = configs(&reg, false).unwrap();
        let full = configs(&reg, true).unwrap();
        assert!(full.len() > quick.len());
        for r in reg.renderers.names().into_iter().filter(|r| *r != "path") {
            for l in reg.lights.names() {
                for p in nimbus_render::PRESETS {
                    assert!(
                        quick
                            .iter()
                            .any(|c| c.renderer == r && c.light.as_deref() == Some(l) && c.preset == p),
                        "{r}/{l}/{p} missing"
                    );
                }
            }
        }
        let paper: Vec<&Config> = quick.iter().filter(|c| c.is_paper_method()).collect();
        assert!(paper.len() >= 3 && paper.iter().all(|c| c.family().starts_with("paper")));
        assert!(quick.iter().any(|c| c.renderer == "path"));
        // Labels are unique, so tables and plots can name every point.
        let mut labels: Vec<String> = full.iter().map(Config::label).collect();
        labels.sort();
        let n = labels.len();
        labels.dedup();
        assert_eq!(labels.len(), n);
        // Every knob names a parameter its plug-in has, so creation cannot fail on a typo.
        for c in &full {
            if let Some(l) = &c.light {
                reg.lights.create(l, &c.light_params).unwrap_or_else(|e| panic!("{}: {e}", c.label()));
            }
            if let Some((n, p)) = &c.phase {
                reg.phases.create(n, p).unwrap_or_else(|e| panic!("{}: {e}", c.label()));
            }
            if c.renderer != "path" {
                reg.renderers
                    .create(&c.renderer, &c.render_params)
                    .unwrap_or_else(|e| panic!("{}: {e}", c.label()));
            }
        }
    }

    fn outcome(cfg: Config, ms: f64, err: f64) -> Outcome {
        Outcome {
            scene: "s".into(),
            config: cfg,
            light_ms: 0.0,
            render_ms: ms,
            rel_rmse: err,
            bias: 0.0,
            ssim: 1.0,
        }
    }

    #[test]
    fn paper_verdict_names_the_dominating_configurations() {
        let reg = Registry::builtin();
        let cfgs = configs(&reg, false).unwrap();
        let paper = cfgs.iter().find(|c| c.is_paper_method()).unwrap().clone();
        let other = cfgs.iter().find(|c| !c.is_paper_method() && c.renderer != "path").unwrap().clone();
        let outs = vec![
            outcome(paper.clone(), 10.0, 0.5),
            outcome(other.clone(), 8.0, 0.3),
            outcome(other, 12.0, 0.1),
        ];
        assert_eq!(paper_verdict(&outs), vec![(0, vec![1])]);
        let outs = vec![outcome(paper, 10.0, 0.5), outcome(cfgs[0].clone(), 11.0, 0.3)];
        let v = paper_verdict(&outs);
        assert!(v.iter().all(|(_, d)| d.is_empty()));
    }
}
