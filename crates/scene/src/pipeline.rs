//! Running a scene: per frame, advance the automaton to the frame's step (from a checkpoint when
//! a late range starts), build density incrementally and blend between steps, relight only when
//! the density or sun changed, render, and write the frame atomically. Output depends only on
//! the spec and seed: every frame of a range is byte-identical to the same frame of a full run.

use crate::engines;
use crate::native::Plugins;
use crate::plan::{renderer_params, Plan};
use crate::sim::Sim;
use crate::spec::{CameraSpec, DensitySource, PhaseSpec, SceneSpec};
use nimbus_core::{Camera, Error, Result, Vec3};
use nimbus_density::{DensityBuilder, DensityGrid, KernelSpec, Occupancy, Source};
use nimbus_illumination::{LightVolume, Medium, PhaseFunction, Sky, Sun, VolumeScene};
use nimbus_render::{CameraKey, CameraPath, LitVolume, RenderInput};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Occupancy brick edge (4³ measured faster than 8³ for marching; performance.md).
pub const BRICK: usize = 4;

/// Progress of a running render.
#[derive(Debug, Clone)]
pub struct Progress {
    /// Frames finished so far, and in all.
    pub frames_done: usize,
    pub frames_total: usize,
    /// Automaton step reached, and the last one needed.
    pub step: u64,
    pub steps_total: u64,
    pub elapsed: Duration,
    /// The frame just finished (None while simulating).
    pub frame: Option<u32>,
}

impl Progress {
    /// Estimated time left, from the frames done so far.
    pub fn eta(&self) -> Option<Duration> {
        if self.frames_done == 0 {
            return None;
        }
        let per = self.elapsed.as_secs_f64() / self.frames_done as f64;
        Some(Duration::from_secs_f64(per * (self.frames_total - self.frames_done) as f64))
    }
}

/// Wall time per pipeline stage.
#[derive(Debug, Clone, Default)]
pub struct Timings {
    pub stages: Vec<(&'static str, Duration)>,
}

impl Timings {
    fn add(&mut self, stage: &'static str, d: Duration) {
        match self.stages.iter_mut().find(|(s, _)| *s == stage) {
            Some((_, t)) => *t += d,
            None => self.stages.push((stage, d)),
        }
    }
    fn time<T>(&mut self, stage: &'static str, f: impl FnOnce() -> T) -> T {
        let t = Instant::now();
        let r = f();
        self.add(stage, t.elapsed());
        r
    }
}

/// What a render did.
#[derive(Debug, Clone)]
pub struct Report {
    pub written: Vec<PathBuf>,
    pub frames: Vec<u32>,
    pub steps: u64,
    /// Step the automaton started from (a checkpoint's, or 0).
    pub resumed_from: u64,
    pub relights: u64,
    pub timings: Timings,
    pub elapsed: Duration,
}

/// Options of a run.
pub struct RunOptions<'a> {
    /// Keep automaton checkpoints in `<out>/.checkpoints/<scene hash>/`.
    pub checkpoints: bool,
    pub progress: Option<&'a mut dyn FnMut(&Progress)>,
}

impl Default for RunOptions<'_> {
    fn default() -> Self {
        RunOptions { checkpoints: true, progress: None }
    }
}

/// A fingerprint of everything the automaton's states depend on, naming its checkpoint folder
/// (the random stream's version included: checkpoints of an older stream are not reused).
pub fn sim_fingerprint(spec: &SceneSpec) -> u64 {
    let text = format!(
        "{:?}|{}|{:?}|stream {}",
        spec.sim(),
        spec.seed,
        spec.bbox,
        nimbus_automaton::forcing::RANDOM_STREAM
    );
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The camera of frame `f`.
pub fn camera_at(spec: &SceneSpec, f: u32) -> Result<Camera> {
    let cam = match &spec.camera {
        CameraSpec::Fixed(c) => *c,
        CameraSpec::PerFrame(v) => v[(f as usize).min(v.len() - 1)],
        CameraSpec::Keys(keys) => {
            let path = CameraPath::keys(
                keys.iter()
                    .map(|(t, c)| CameraKey {
                        time: *t as f32,
                        position: c.origin,
                        target: c.target,
                        fov: c.fov,
                    })
                    .collect(),
            )?;
            let mut c = path.camera(spec.frame_time(f) as f32, spec.width, spec.height);
            c.up = keys[0].1.up;
            c
        }
    };
    Ok(Camera { width: spec.width, height: spec.height, ..cam })
}

fn v3(a: [f64; 3]) -> Vec3 {
    Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32)
}

/// Keeps the density of one automaton step in sync with the automaton, incrementally.
struct StepDensity {
    builder: DensityBuilder,
    step: Option<u64>,
    /// The light of this step's density when scenes are lit per step (dropped when it changes).
    light: Option<StepLight>,
}

/// `src` copied into `dst`'s allocation when there is one.
fn copy_grid(dst: Option<DensityGrid>, src: &DensityGrid) -> DensityGrid {
    match dst {
        Some(mut g) => {
            g.dims = src.dims;
            g.bbox = src.bbox;
            g.data.clone_from(&src.data);
            g
        }
        None => src.clone(),
    }
}

/// A frame's light volume and, unless it is the blended one, its lit volume.
type FrameLight = (Arc<LightVolume>, Option<Arc<LitVolume>>);

/// The last frame's light (lit per frame): not its density, whose buffers the next frame's
/// blend reuses.
struct FrameLit {
    key: LightKey,
    occupancy: Arc<Occupancy>,
    light: Arc<LightVolume>,
    lit: Arc<LitVolume>,
}

/// One step's density as the light saw it, its light volume and its packed lit volume.
struct StepLight {
    key: LightKey,
    /// The builder's own grid (shared, copy-on-write); released before the builder moves on
    /// to another step, so the update does not have to copy it.
    density: Option<Arc<DensityGrid>>,
    occupancy: Arc<Occupancy>,
    light: Arc<LightVolume>,
    lit: Arc<LitVolume>,
}

/// The density a step was lit with (present from its light pass until its builder moves on).
fn step_grid(l: &StepLight) -> Result<Arc<DensityGrid>> {
    l.density.clone().ok_or_else(|| Error::new("internal: a lit step lost its density"))
}

/// Render the plan's frames and write them (side-by-side panels composed left to right).
pub fn run(spec: &SceneSpec, plugins: &Plugins, plan: &Plan, opts: RunOptions) -> Result<Report> {
    let start = Instant::now();
    let mut opts = opts;
    let mut t = Timings::default();
    let mut report = Report {
        written: Vec::new(),
        frames: Vec::new(),
        steps: 0,
        resumed_from: 0,
        relights: 0,
        timings: Timings::default(),
        elapsed: Duration::ZERO,
    };
    if plan.frames.is_empty() {
        report.elapsed = start.elapsed();
        return Ok(report);
    }
    // Temporary files of writes an earlier, interrupted run left behind.
    for ext in spec.output.format.extensions() {
        let pattern = spec.output.dir.join(format!("{}.{ext}", spec.output.pattern));
        if let Ok(fp) = nimbus_output::FramePattern::parse(&pattern.to_string_lossy()) {
            fp.remove_stale_temps()?;
        }
    }
    let panels = 1 + spec.panels.len();
    let total = plan.frames.len() * panels;
    let overlays = engines::overlay_spec(spec).any();
    let path_positions: Vec<Vec3> = match overlays {
        true => (0..spec.frame_count).filter_map(|f| camera_at(spec, f).ok()).map(|c| c.origin).collect(),
        false => Vec::new(),
    };
    let write = |f: u32, img: &nimbus_core::Image, t: &mut Timings, report: &mut Report| -> Result<()> {
        let info = match overlays {
            true => Some(overlay_info(spec, f, t, &path_positions)?),
            false => None,
        };
        for p in spec.output.frame_files(f) {
            t.time("output", || engines::write_image(&p, img, spec, info.as_ref()))?;
            report.written.push(p);
        }
        report.frames.push(f);
        Ok(())
    };
    if panels == 1 {
        let mut sink =
            |f: u32, img: &nimbus_core::Image, t: &mut Timings, report: &mut Report| write(f, img, t, report);
        render_frames(spec, plugins, plan, &mut opts, &mut t, &mut report, start, (0, total), &mut sink)?;
    } else {
        let mut images: Vec<Vec<nimbus_core::Image>> = vec![Vec::new(); plan.frames.len()];
        let specs: Vec<&SceneSpec> =
            std::iter::once(spec).chain(spec.panels.iter().map(|(_, p)| p)).collect();
        for (n, p) in specs.iter().enumerate() {
            let mut k = 0usize;
            let mut sink = |_f: u32, img: &nimbus_core::Image, _t: &mut Timings, _r: &mut Report| {
                images[k].push(img.clone());
                k += 1;
                Ok(())
            };
            let done0 = n * plan.frames.len();
            render_frames(
                p,
                plugins,
                plan,
                &mut opts,
                &mut t,
                &mut report,
                start,
                (done0, total),
                &mut sink,
            )?;
        }
        for (imgs, &f) in images.iter().zip(&plan.frames) {
            let img = side_by_side(imgs);
            write(f, &img, &mut t, &mut report)?;
        }
    }
    report.timings = t;
    report.elapsed = start.elapsed();
    Ok(report)
}

/// The render crate's background of a scene.
pub fn background(spec: &SceneSpec) -> nimbus_render::Background {
    let sky = match spec.background.gradient {
        None => nimbus_render::Sky::Ambient,
        Some((z, h, r, l)) => nimbus_render::Sky::Gradient {
            zenith: v3(z),
            horizon: v3(h),
            sun_radius: r as f32,
            sun_radiance: l as f32,
        },
    };
    let ground =
        spec.background.ground.map(|(h, a)| nimbus_render::Ground { height: h as f32, albedo: v3(a) });
    nimbus_render::Background { sky, ground }
}

/// What the overlays of frame `f` show.
fn overlay_info(spec: &SceneSpec, f: u32, t: &Timings, path: &[Vec3]) -> Result<nimbus_output::OverlayInfo> {
    let sun = spec.sun_at(f);
    let wind = spec.sim().and_then(|s| {
        let st = spec.frame_step(f).0 as usize;
        let w = s.forcing.steps.get(st).or(s.forcing.steps.last())?;
        (w.wind_speed != 0.0).then(|| {
            Vec3::new((w.wind_dir[0] * w.wind_speed) as f32, (w.wind_dir[1] * w.wind_speed) as f32, 0.0)
        })
    });
    Ok(nimbus_output::OverlayInfo {
        frame: f as u64,
        time: spec.frame_time(f),
        step: spec.frame_step(f).0,
        // Wall times differ from run to run: only drawn when asked for, and such frames are not
        // byte-reproducible.
        timings: match spec.overlays.iter().any(|o| o == "timings") {
            true => t.stages.iter().map(|(s, d)| (s.to_string(), d.as_secs_f64() * 1e3)).collect(),
            false => Vec::new(),
        },
        sun_dir: v3(sun.dir),
        wind,
        bbox: spec.bbox,
        camera: camera_at(spec, f)?,
        camera_path: path.to_vec(),
    })
}

/// Images placed left to right (all the same height).
pub fn side_by_side(imgs: &[nimbus_core::Image]) -> nimbus_core::Image {
    let h = imgs.iter().map(|i| i.height).max().unwrap_or(0);
    let w: u32 = imgs.iter().map(|i| i.width).sum();
    let mut out = nimbus_core::Image::new(w, h);
    let mut x0 = 0;
    for i in imgs {
        for y in 0..i.height {
            for x in 0..i.width {
                out.set(x0 + x, y, i.get(x, y));
            }
        }
        x0 += i.width;
    }
    out
}

type Sink<'s> = dyn FnMut(u32, &nimbus_core::Image, &mut Timings, &mut Report) -> Result<()> + 's;

/// Render the frames of one scene (one panel), handing each image to `sink`. Every frame is
/// rendered into the same framebuffer (no fresh 4 MB image, zeroing and page faults per frame).
fn render_frames(
    spec: &SceneSpec,
    plugins: &Plugins,
    plan: &Plan,
    opts: &mut RunOptions,
    t: &mut Timings,
    report: &mut Report,
    start: Instant,
    (done0, total): (usize, usize),
    sink: &mut Sink,
) -> Result<()> {
    // Plug-ins, created once.
    let kernel: KernelSpec = plugins
        .registry
        .kernels
        .create(&spec.kernel.name, &spec.kernel.params)
        .map_err(|e| spec.kernel.locate(e))?;
    let renderer = plugins
        .registry
        .renderers
        .create(&spec.renderer.name, &renderer_params(spec)?)
        .map_err(|e| spec.renderer.locate(e))?;
    let phase: Arc<dyn PhaseFunction> = match &spec.phase {
        PhaseSpec::Named(p) => plugins.registry.phases.create(&p.name, &p.params).map_err(|e| p.locate(e))?,
        PhaseSpec::Table { values, origin } => {
            let params = nimbus_core::Params::new().with("values", nimbus_core::Value::List(values.clone()));
            plugins.registry.phases.create("tabulated", &params).map_err(|e| match origin {
                Some(l) => e.at(l.clone()),
                None => e,
            })?
        }
    };
    let light_model =
        if spec.renderer.name == "path" { None } else { Some(engines::light_model(plugins, spec)?) };
    let medium = Medium::new(spec.sigma_t as f32, spec.albedo as f32)?;
    let mut sky = Sky::new(spec.ambient as f32)?;
    sky.color = v3(spec.ambient_color);

    // Density source.
    let last_step = plan.steps;
    let ck = opts
        .checkpoints
        .then(|| spec.output.dir.join(".checkpoints").join(format!("{:016x}", sim_fingerprint(spec))));
    let mut densities = FrameDensity::new(spec, plugins, &kernel, plan.frames[0], ck, t)?;
    report.resumed_from = densities.resumed_from();

    // Per-step lighting (lit volumes of steps n and n + 1 blended per frame) or per frame.
    let per_step = light_model.is_some() && spec.lights_per_step();
    let mut light_cache: Option<FrameLit> = None;
    let mut blended_lit: Option<LitVolume> = None;
    // The framebuffer every frame renders into (sized by the renderer on first use).
    let mut frame = nimbus_core::Image::new(0, 0);
    for (n, &f) in plan.frames.iter().enumerate() {
        let done = done0 + n;
        let (step, alpha) = spec.frame_step(f);
        let progress = &mut opts.progress;
        let el = start.elapsed();
        let mut tick = |now: u64| {
            if let Some(p) = progress.as_mut() {
                if now % 16 == 0 {
                    p(&Progress {
                        frames_done: done,
                        frames_total: total,
                        step: now,
                        steps_total: last_step,
                        elapsed: el,
                        frame: None,
                    });
                }
            }
        };
        let s = spec.sun_at(f);
        let mut sun = Sun::new(v3(s.dir), s.irradiance as f32)?;
        sun.color = v3(s.color);
        let sun_key = [s.dir.map(f64::to_bits), [s.irradiance.to_bits(); 3]];
        let camera = camera_at(spec, f)?;
        let scene_of = |density: Arc<DensityGrid>, occupancy: Arc<Occupancy>| VolumeScene {
            density,
            occupancy,
            medium,
            phase: phase.clone(),
            sun,
            sky,
        };

        let (scene, light): (VolumeScene, Option<FrameLight>) = if per_step {
            // Light each needed step once (kept with its density), then blend the lit volumes.
            densities.ensure_steps(spec, f, t, &mut tick)?;
            let slots = if alpha > 0.0 { 2 } else { 1 };
            for (slot, sd) in densities.dens.iter_mut().take(slots).enumerate() {
                let key = LightKey { density: (step + slot as u64, 0), sun: sun_key };
                if sd.light.as_ref().is_some_and(|l| l.key == key) {
                    continue;
                }
                let m = light_model.as_ref().ok_or_else(|| Error::new("internal: no light model"))?;
                // The previous light of this slot lends its buffers (no page faults per step).
                let reuse = sd.light.take().and_then(|o| {
                    let bufs = Arc::try_unwrap(o.light).ok().zip(Arc::try_unwrap(o.lit).ok());
                    bufs.map(|(l, lit)| (l, o.occupancy, lit))
                });
                let g = sd.builder.shared_grid();
                let o = Arc::new(sd.builder.occupancy().clone());
                let sc = scene_of(g.clone(), o.clone());
                let (lv, lit) = t.time("light", || match reuse {
                    Some((l, stale, lit)) => engines::light_scene(m.as_ref(), &sc, Some((l, &stale, lit))),
                    None => engines::light_scene(m.as_ref(), &sc, None),
                })?;
                sd.light = Some(StepLight {
                    key,
                    density: Some(g),
                    occupancy: o,
                    light: Arc::new(lv),
                    lit: Arc::new(lit),
                });
                report.relights += 1;
            }
            let l0 = densities.dens[0].light.as_ref().ok_or_else(|| Error::new("internal: step unlit"))?;
            if alpha > 0.0 {
                let l1 =
                    densities.dens[1].light.as_ref().ok_or_else(|| Error::new("internal: step unlit"))?;
                let out = blended_lit.get_or_insert_with(|| (*l0.lit).clone());
                t.time("blend", || LitVolume::blend_into(&l0.lit, &l1.lit, alpha as f32, out))?;
                let occ = t.time("blend", || Occupancy::blend(&l0.occupancy, &l1.occupancy, alpha as f32))?;
                // The renderers read the medium from the blended lit volume; the density grid
                // and light volume of the nearer step give the grid and the ground's shadow.
                let near = if alpha < 0.5 { l0 } else { l1 };
                (scene_of(step_grid(near)?, Arc::new(occ)), Some((near.light.clone(), None)))
            } else {
                (
                    scene_of(step_grid(l0)?, l0.occupancy.clone()),
                    Some((l0.light.clone(), Some(l0.lit.clone()))),
                )
            }
        } else {
            let (density, occupancy) = densities.at(spec, f, t, &mut tick)?;
            let scene = scene_of(density, occupancy);
            // Light, recomputed only when density, sun or medium changed.
            let dkey = if densities.sim.is_some() { (step, alpha.to_bits()) } else { (u64::MAX, 0) };
            let lkey = LightKey { density: dkey, sun: sun_key };
            let light = match &light_model {
                None => None,
                Some(m) => {
                    let fresh = !matches!(&light_cache, Some(c) if c.key == lkey);
                    if fresh {
                        // The last frame's light lends its buffers when nothing holds it any more.
                        let reuse = light_cache.take().and_then(|c| {
                            let bufs = Arc::try_unwrap(c.light).ok().zip(Arc::try_unwrap(c.lit).ok());
                            bufs.map(|(l, lit)| (l, c.occupancy, lit))
                        });
                        let (lv, lit) = t.time("light", || match reuse {
                            Some((l, stale, lit)) => {
                                engines::light_scene(m.as_ref(), &scene, Some((l, &stale, lit)))
                            }
                            None => engines::light_scene(m.as_ref(), &scene, None),
                        })?;
                        light_cache = Some(FrameLit {
                            key: lkey,
                            occupancy: scene.occupancy.clone(),
                            light: Arc::new(lv),
                            lit: Arc::new(lit),
                        });
                        report.relights += 1;
                    }
                    light_cache.as_ref().map(|c| (c.light.clone(), Some(c.lit.clone())))
                }
            };
            (scene, light)
        };
        let sim = &densities.sim;
        let lit_ref: Option<&LitVolume> = match &light {
            Some((_, Some(lit))) => Some(lit.as_ref()),
            Some((_, None)) => blended_lit.as_ref(),
            None => None,
        };
        let mut input = RenderInput::new(&scene, light.as_ref().map(|l| l.0.as_ref()), &camera);
        input.lit = lit_ref;
        input.background = background(spec);
        input.seed = spec.seed;
        input.frame = f as u64;
        t.time("render", || renderer.render_into(&input, &mut frame))?;
        sink(f, &frame, t, report)?;
        if let Some(p) = opts.progress.as_mut() {
            let step_now = sim.as_ref().map_or(0, |s| s.step());
            p(&Progress {
                frames_done: done + 1,
                frames_total: total,
                step: step_now,
                steps_total: last_step,
                elapsed: start.elapsed(),
                frame: Some(f),
            });
        }
    }
    report.steps = report.steps.max(densities.sim.as_ref().map_or(0, |s| s.step()));
    Ok(())
}

/// The density of the last frame, keyed by (step, α bits).
type DensityCache = ((u64, u64), Arc<DensityGrid>, Arc<Occupancy>);

/// The density of each frame: a static volume, or the automaton advanced to the frame's step
/// with two incrementally updated builds (steps n and n + 1) blended by α.
struct FrameDensity {
    sim: Option<Sim>,
    dens: Vec<StepDensity>,
    fixed: Option<(Arc<DensityGrid>, Arc<Occupancy>)>,
    cache: Option<DensityCache>,
}

impl FrameDensity {
    fn new(
        spec: &SceneSpec,
        plugins: &Plugins,
        kernel: &KernelSpec,
        first_frame: u32,
        checkpoints: Option<PathBuf>,
        t: &mut Timings,
    ) -> Result<FrameDensity> {
        let mut fd = FrameDensity { sim: None, dens: Vec::new(), fixed: None, cache: None };
        match &spec.source {
            DensitySource::Simulate(s) => {
                let first = spec.frame_step(first_frame).0;
                fd.sim =
                    Some(t.time("automaton", || {
                        Sim::new(s, spec.bbox, spec.seed, plugins, checkpoints, first)
                    })?);
                for _ in 0..2 {
                    fd.dens.push(StepDensity {
                        builder: DensityBuilder::new(kernel.clone(), s.dims, spec.bbox, BRICK)?,
                        step: None,
                        light: None,
                    });
                }
            }
            DensitySource::Volume { path, bbox } => {
                let g = t.time("density", || nimbus_density::volume::read_volume(path, *bbox))?;
                let occ = Occupancy::build(&g, BRICK);
                fd.fixed = Some((Arc::new(g), Arc::new(occ)));
            }
            DensitySource::State { dir } => {
                let st = nimbus_automaton::io::load(dir)?.state;
                let src = if spec.fade && !st.timer.is_empty() {
                    Source::with_fade(&st.cld, &st.timer, st.t_ext)
                } else {
                    Source::new(&st.cld)
                };
                let mut b = DensityBuilder::new(kernel.clone(), st.dims, spec.bbox, BRICK)?;
                t.time("density", || b.rebuild(&src))?;
                let (g, o) = b.into_parts();
                fd.fixed = Some((Arc::new(g), Arc::new(o)));
            }
        }
        Ok(fd)
    }

    fn resumed_from(&self) -> u64 {
        self.sim.as_ref().map_or(0, |s| s.resumed_from)
    }

    /// Bring slot 0 to frame `f`'s step and, when the frame blends, slot 1 to the next one
    /// (frames must come in increasing order).
    fn ensure_steps(
        &mut self,
        spec: &SceneSpec,
        f: u32,
        t: &mut Timings,
        tick: &mut dyn FnMut(u64),
    ) -> Result<()> {
        let (step, alpha) = spec.frame_step(f);
        let sm = self.sim.as_mut().ok_or_else(|| Error::new("internal: no density source"))?;
        let dens = &mut self.dens;
        let wanted: Vec<u64> = if alpha > 0.0 { vec![step, step + 1] } else { vec![step] };
        for (slot, &s) in wanted.iter().enumerate() {
            if dens[slot].step == Some(s) {
                continue;
            }
            // Reuse the other slot's build if it already holds this step.
            if slot == 0 && dens[1].step == Some(s) {
                dens.swap(0, 1);
                continue;
            }
            t.time("automaton", || sm.advance_to(s, &mut *tick))?;
            let st = sm.state();
            let src = if spec.fade && !st.timer.is_empty() {
                Source::with_fade(&st.cld, &st.timer, st.t_ext)
            } else {
                Source::new(&st.cld)
            };
            if let Some(l) = &mut dens[slot].light {
                l.density = None;
            }
            t.time("density", || dens[slot].builder.update(&src))?;
            dens[slot].step = Some(s);
        }
        Ok(())
    }

    /// Density and occupancy of frame `f` (frames must come in increasing order).
    fn at(
        &mut self,
        spec: &SceneSpec,
        f: u32,
        t: &mut Timings,
        tick: &mut dyn FnMut(u64),
    ) -> Result<(Arc<DensityGrid>, Arc<Occupancy>)> {
        if let Some((g, o)) = &self.fixed {
            return Ok((g.clone(), o.clone()));
        }
        let (step, alpha) = spec.frame_step(f);
        let key = (step, alpha.to_bits());
        if let Some((k, g, o)) = &self.cache {
            if *k == key {
                return Ok((g.clone(), o.clone()));
            }
        }
        self.ensure_steps(spec, f, t, tick)?;
        // The previous frame's grid lends its buffers when nothing else holds it any more (a
        // grid with its own occupancy is what `blend_into` may start from).
        let reuse =
            self.cache.take().and_then(|(_, g, o)| Arc::try_unwrap(g).ok().zip(Arc::try_unwrap(o).ok()));
        let dens = &self.dens;
        let (g, o) = t.time("density", || -> Result<(DensityGrid, Occupancy)> {
            let (a, b) = (&dens[0].builder, &dens[1].builder);
            if alpha > 0.0 {
                let (mut g, mut o) = match reuse {
                    Some(p) => p,
                    None => {
                        let ob = a.occupancy();
                        let empty =
                            Occupancy { brick: ob.brick, bdims: ob.bdims, max: vec![0.0; ob.max.len()] };
                        (DensityGrid::zeros(a.grid().dims, a.grid().bbox)?, empty)
                    }
                };
                nimbus_density::blend_into(
                    a.grid(),
                    b.grid(),
                    a.occupancy(),
                    b.occupancy(),
                    alpha as f32,
                    &mut g,
                    &mut o,
                )?;
                Ok((g, o))
            } else {
                Ok((copy_grid(reuse.map(|p| p.0), a.grid()), a.occupancy().clone()))
            }
        })?;
        let (g, o) = (Arc::new(g), Arc::new(o));
        self.cache = Some((key, g.clone(), o.clone()));
        Ok((g, o))
    }
}

/// The density of `frames` (increasing) exactly as a render sees it — simulated, smoothed and
/// blended — handed to `sink` (for `nimbus export SCRIPT`).
pub fn frame_densities(
    spec: &SceneSpec,
    plugins: &Plugins,
    frames: &[u32],
    mut sink: impl FnMut(u32, &DensityGrid) -> Result<()>,
) -> Result<()> {
    let Some(&first) = frames.first() else { return Ok(()) };
    let kernel: KernelSpec = plugins
        .registry
        .kernels
        .create(&spec.kernel.name, &spec.kernel.params)
        .map_err(|e| spec.kernel.locate(e))?;
    let mut t = Timings::default();
    let mut fd = FrameDensity::new(spec, plugins, &kernel, first, None, &mut t)?;
    for &f in frames {
        let (g, _) = fd.at(spec, f, &mut t, &mut |_| {})?;
        sink(f, &g)?;
    }
    Ok(())
}

#[derive(Debug, Clone, PartialEq)]
struct LightKey {
    /// (step, α bits) of the density the light was computed for.
    density: (u64, u64),
    sun: [[u64; 3]; 2],
}
