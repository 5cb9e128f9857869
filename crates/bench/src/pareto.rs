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
use nimbus_illumination::{LightModel, LightVolume, VolumeScene};
use crate::plugins::Plugins as Registry;
use nimbus_render::{RenderInput, Renderer};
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
}

impl Config {
    /// `raster/mfs/default` plus the phase override and knob, e.g. `raster/mfs/default fan2014(g=0.3)`.
    pub fn label(&self) -> String {
        let mut s = format!("{}/{}/{}", self.renderer, self.light.as_deref().unwrap_or("-"), self.preset);
        if let Some((name, p)) = &self.phase {
            let args: Vec<String> = p.0.iter().map(|(k, v)| format!("{k}={v}")).collect();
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
    for renderer in reg.renderers.names() {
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
                };
                if light == "mfs" {
                    // The paper's method: eq. 12 at the paper's g = 0.3, and at the scene's g.
                    for g in [0.3, 0.5] {
                        out.push(Config {
                            phase: Some(("fan2014".into(), Params::new().with("g", float(g)))),
                            ..base.clone()
                        });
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
                for light in ["mfs", "octaves"] {
                    if lights.iter().any(|l| l == light) {
                        out.push(Config {
                            renderer: renderer.into(),
                            preset: "default".into(),
                            render_params: p.clone(),
                            light: Some(light.into()),
                            light_params: Params::new(),
                            phase: None,
                            knob: format!("step={step}"),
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
            });
        }
        for (knob, params) in [
            ("gamma=0.03", Params::new().with("gamma", float(0.03))),
            ("gamma=0.3", Params::new().with("gamma", float(0.3))),
            ("form=harris", Params::new().with("form", Value::Text("harris".into()))),
            ("sky_dirs=26", Params::new().with("sky_dirs", Value::Text("26".into()))),
            ("integrator=sweep", Params::new().with("integrator", Value::Text("sweep".into()))),
        ] {
            for light in ["mfs", "single", "octaves"] {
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
                    });
                }
            }
        }
    }
    Ok(out)
}

/// The scenes of a run: quick — a simulated common scene front-lit and the imported volume
/// (dense) back-lit; full — single/common/large front- and back-lit, and the imported volume
/// thin and dense, both sides.
pub fn scenes(opts: &BenchOptions, width: u32) -> Result<Vec<BenchScene>> {
    let dims = Dims::new(128, 128, 64, 8.0)?;
    let vol = crate::scenes::load_reference_volume()?;
    let mut out = Vec::new();
    if opts.full {
        for kind in SceneKind::ALL {
            for l in [Lighting::Front, Lighting::Back] {
                out.push(BenchScene::procedural(kind, dims, l, opts.seed, width)?);
            }
        }
        for (name, sigma_t) in [("cloudvol-thin", 4.0), ("cloudvol-dense", 18.0)] {
            for l in [Lighting::Front, Lighting::Back] {
                out.push(BenchScene::imported(name, vol.clone(), sigma_t, l, width));
            }
        }
    } else {
        out.push(BenchScene::procedural(SceneKind::Common, dims, Lighting::Front, opts.seed, width)?);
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

/// Mean and per-pixel standard error (of the luminance) of independent passes.
pub fn combine_passes(passes: &[Image]) -> Result<(Image, Vec<f32>)> {
    let first = passes.first().ok_or_else(|| Error::new("no reference passes"))?;
    let n = passes.len() as f64;
    let mut mean = Image::new(first.width, first.height);
    let mut stderr = vec![0.0f32; mean.data.len()];
    for i in 0..mean.data.len() {
        let mut s = [0.0f64; 4];
        let (mut l1, mut l2) = (0.0f64, 0.0f64);
        for p in passes {
            let v = p.data[i];
            for c in 0..4 {
                s[c] += v[c] as f64;
            }
            let l = (v[0] + v[1] + v[2]) as f64 / 3.0;
            l1 += l;
            l2 += l * l;
        }
        mean.data[i] = s.map(|v| (v / n) as f32);
        if passes.len() > 1 {
            let var = ((l2 - l1 * l1 / n) / (n - 1.0)).max(0.0);
            stderr[i] = (var / n).sqrt() as f32;
        }
    }
    Ok((mean, stderr))
}

/// Settings of the reference renders.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefSettings {
    pub width: u32,
    pub spp_per_pass: u32,
    pub passes: u32,
}

fn reference(
    reg: &Registry,
    scene: &BenchScene,
    vs: &VolumeScene,
    s: RefSettings,
    cache: &Path,
) -> Result<Reference> {
    let cam = scene.at_resolution(s.width, s.width).camera;
    let settings = format!("path full {}x{} spp={}x{}", s.width, s.width, s.spp_per_pass, s.passes);
    let key = refcache::key(scene.at_resolution(s.width, s.width).content_hash(), &settings);
    refcache::load_or_compute(cache, &key, &scene.name, || {
        let path = reg.renderers.create("path", &Params::new().with("spp", Value::Int(s.spp_per_pass as i64)))?;
        let passes: Vec<Image> = (0..s.passes as u64)
            .map(|seed| {
                let mut input = RenderInput::new(vs, None, &cam);
                input.seed = 0x7ef0 + seed;
                path.render(&input)
            })
            .collect::<Result<_>>()?;
        let (img, se) = combine_passes(&passes)?;
        Ok((img, se, s.spp_per_pass * s.passes))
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
    /// A frame of a dynamic scene pays the light pass and the eye pass.
    pub fn frame_ms(&self) -> f64 {
        self.light_ms + self.render_ms
    }
}

fn scene_with_phase(reg: &Registry, vs: &VolumeScene, phase: &Option<(String, Params)>) -> Result<VolumeScene> {
    let mut v = vs.clone();
    if let Some((name, params)) = phase {
        v.phase = reg.phases.create(name, params)?;
    }
    Ok(v)
}

fn evaluate(
    reg: &Registry,
    cfg: &Config,
    scene: &BenchScene,
    vs: &VolumeScene,
    reference: &Reference,
    plan: TimingPlan,
    tm: &nimbus_output::ToneMap,
) -> Result<Outcome> {
    let vs = scene_with_phase(reg, vs, &cfg.phase)?;
    let renderer: Arc<dyn Renderer> = reg.renderers.create(&cfg.renderer, &cfg.render_params)?;
    let (light, light_ms): (Option<LightVolume>, f64) = match &cfg.light {
        Some(name) => {
            let model: Arc<dyn LightModel> = reg.light(name, &cfg.light_params)?;
            let mut err = None;
            let st = measure(plan, || match model.compute(&vs) {
                Ok(l) => Some(l),
                Err(e) => {
                    err = Some(e);
                    None
                }
            });
            if let Some(e) = err {
                return Err(e);
            }
            (Some(model.compute(&vs)?), st.median_ms())
        }
        None => (None, 0.0),
    };
    let cam: Camera = scene.camera;
    let input = RenderInput::new(&vs, light.as_ref(), &cam);
    let img = renderer.render(&input)?;
    let st = measure(plan, || renderer.render(&input));
    let factor = cam.width / reference.image.width;
    let small = downsample(&img, factor)?;
    let m = nimbus_output::compare(&small, &reference.image, 0.02, 8, tm)?;
    Ok(Outcome {
        scene: scene.name.clone(),
        config: cfg.clone(),
        light_ms,
        render_ms: st.median_ms(),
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
                reference: RefSettings { width: 128, spp_per_pass: 256, passes: 8 },
                timing: TimingPlan::standard(),
            }
        } else {
            ParetoPlan {
                width: 512,
                reference: RefSettings { width: 64, spp_per_pass: 128, passes: 6 },
                timing: TimingPlan { warmup: 1, min_reps: 3, max_reps: 9, min_time: std::time::Duration::from_millis(60) },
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

fn columns() -> Vec<String> {
    ["config", "light ms", "render ms", "frame ms", "rel RMSE %", "bias %", "SSIM", "front", "paper dominated by"]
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
    for scene in &scenes {
        let vs = scene.volume_scene(&reg.phases)?;
        let (reference, t) = crate::timing::time_once(|| reference(&reg, scene, &vs, plan.reference, &cache));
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
        for cfg in &cfgs {
            match evaluate(&reg, cfg, scene, &vs, &reference, plan.timing, &tm) {
                Ok(o) => outcomes.push(o),
                Err(e) => println!("  {}: skipped: {}", cfg.label(), e.message),
            }
        }
        let pts: Vec<(f64, f64)> = outcomes.iter().map(|o| (o.frame_ms(), o.rel_rmse)).collect();
        let front = nimbus_output::pareto_front(&pts);
        let verdict = paper_verdict(&outcomes);
        let mut table = Table::new(
            &scene.name.replace(['/', ' '], "_"),
            &format!("Pareto: {} ({}x{}, reference noise {:.2} %)", scene.name, plan.width, plan.width, noise * 100.0),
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
        table.note("frame ms = light pass + eye pass (a dynamic scene relights every frame); * = on the Pareto front of (frame ms, rel RMSE)");
        // The plot: one series per renderer/light family.
        let mut series: Vec<nimbus_output::Series> = Vec::new();
        for o in &outcomes {
            let fam = o.config.family();
            let pt = (o.frame_ms(), o.rel_rmse * 100.0, o.config.label());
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
    }
    report.extra.insert("paper_method_verdicts".into(), serde_json::Value::Array(verdicts));
    for p in report.write(&opts.out)? {
        println!("wrote {}", p.display());
    }
    Ok(())
}
