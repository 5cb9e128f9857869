//! After the script has run: fill defaults, check what could only be checked with the whole
//! scene known, and sample every function of time — forcing once per automaton step, sun and
//! camera once per frame — into the plain [`SceneSpec`].

use crate::api::{self, Builder, CameraDecl, Ctx, SunDir};
use crate::errors;
use crate::values::TimeVal;
use nimbus_core::{Bbox, Camera, Dims, Error, Location, Result, Vec3};
use nimbus_scene::spec::*;
use rhai::{Dynamic, Engine, AST};
use std::sync::Arc;

/// Sample a time value at `t`: `n` finite numbers.
fn sample(
    tv: &TimeVal,
    engine: &Engine,
    asts: &[Arc<AST>],
    file: &str,
    t: f64,
    n: usize,
    what: &str,
    loc: &Location,
) -> Result<Vec<f64>> {
    match tv {
        TimeVal::Const(v) => Ok(v.clone()),
        TimeVal::Keys(k) => Ok(k.at(t)),
        TimeVal::Func(f) => {
            // The wind profile is a function of height, every other one of time.
            let var = if what == "wind profile" { "height z" } else { "t" };
            // The AST (script or imported module) that defines the function.
            let arity = f.curry().len() + 1;
            let ast = asts
                .iter()
                .find(|a| a.iter_functions().any(|d| d.name == f.fn_name() && d.params.len() == arity))
                .unwrap_or(&asts[0]);
            let r: Dynamic = f.call(engine, ast, (t,)).map_err(|e| {
                let e = errors::from_eval(file, &e);
                // A limit hit inside the function (operations, call depth) has no position of
                // its own: point at the declaration that gave the function.
                let e =
                    if e.location.as_ref().is_none_or(|l| l.line.is_none()) { e.at(loc.clone()) } else { e };
                e.context(format!("{what} at {var} = {t}"))
            })?;
            crate::values::numbers(&r, &format!("{what} at {var} = {t}"), n).map_err(|e| e.at(loc.clone()))
        }
    }
}

fn v3(a: &[f64]) -> Vec3 {
    Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32)
}

/// Build the spec. `name` is the script's display name.
pub fn finish(b: Builder, engine: &Engine, asts: &[Arc<AST>], c: &Ctx) -> Result<SceneSpec> {
    let ast = asts;
    let file = &*c.file;
    let here = Location { file: file.to_string(), line: None, column: None };
    let at = |e: Error, loc: &Location| if e.location.is_none() { e.at(loc.clone()) } else { e };

    for k in c.sets.keys() {
        if !b.params.contains_key(k) {
            let known: Vec<&str> = b.params.keys().map(|s| s.as_str()).collect();
            return Err(Error::new(format!("--set {k}: the script declares no parameter '{k}'"))
                .at(here.clone())
                .with_help(if known.is_empty() {
                    "this script declares no parameters".to_string()
                } else {
                    format!("its parameters are: {}", known.join(", "))
                }));
        }
    }

    let fps = b.fps.unwrap_or(24.0);
    let frame_count = match (&b.frames, &b.duration) {
        (Some(f), _) => f.value,
        (None, Some(d)) => ((d.value * fps).round() as u32).max(1),
        (None, None) => 1,
    };

    // Density source.
    if let (Some(v), Some(_)) = (&b.volume, &b.state) {
        return Err(Error::new("the scene loads both a volume and an automaton state")
            .at(v.loc.clone())
            .with_help("use load_volume or load_state, not both"));
    }
    let grid = b.grid.clone();
    let [nx, ny, nz] = grid.as_ref().map(|g| g.value).unwrap_or([64, 64, 32]);
    let grid_loc = grid.as_ref().map(|g| g.loc.clone()).unwrap_or(here.clone());
    let mut inputs = Vec::new();
    let (source, dims) = if let Some(v) = &b.volume {
        inputs.push(v.value.clone());
        (DensitySource::Volume { path: v.value.clone(), bbox: b.bbox.as_ref().map(|x| x.value) }, None)
    } else if let Some(s) = &b.state {
        inputs.push(s.value.clone());
        (DensitySource::State { dir: s.value.clone() }, None)
    } else {
        let dims = Dims::new(nx, ny, nz, nimbus_scene::BYTES_PER_CELL).map_err(|e| at(e, &grid_loc))?;
        (DensitySource::Simulate(Box::new(placeholder_sim(dims))), Some(dims))
    };
    // The box the density will span: given, else the loaded input's own (a .vol header's box,
    // a .npy or saved state's cells), so the default camera and the plan frame what is
    // rendered (they used the default 64×64×32 box, and a loaded cloud covered a pixel).
    let bbox = match (&b.bbox, dims) {
        (Some(bb), _) => bb.value,
        (None, Some(d)) => Bbox::unit_cells(d),
        (None, None) => match (&b.volume, &b.state) {
            (Some(v), _) => input_box(&v.value, false).map_err(|e| at(e, &v.loc))?,
            (None, Some(s)) => input_box(&s.value, true).map_err(|e| at(e, &s.loc))?,
            (None, None) => Bbox::unit_cells(Dims { nx, ny, nz }),
        },
    };

    let (sigma_t, albedo) = b.medium.unwrap_or((api::DEFAULT_SIGMA_T, api::DEFAULT_ALBEDO));
    let (ambient, ambient_color) = b.ambient.unwrap_or((api::DEFAULT_AMBIENT, [1.0; 3]));
    let (width, height) = b.resolution.as_ref().map(|r| r.value).unwrap_or((480, 270));

    let out = b.output.as_ref().map(|o| o.value.clone());
    let stem = std::path::Path::new(file)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "frame".into());
    let output = OutputSpec {
        dir: out.as_ref().and_then(|o| o.dir.clone()).unwrap_or_else(|| "out".into()),
        pattern: out.as_ref().and_then(|o| o.pattern.clone()).unwrap_or_else(|| {
            if frame_count > 1 {
                format!("{stem}_####")
            } else {
                stem.clone()
            }
        }),
        format: match out.as_ref().and_then(|o| o.format.clone()) {
            Some(f) => Format::parse(&f)?,
            None => Format::Png,
        },
        exposure: out.as_ref().and_then(|o| o.exposure).or(b.exposure).unwrap_or(1.0),
    };
    if frame_count > 1 && !output.pattern.contains('#') {
        let loc = b.output.as_ref().map(|o| o.loc.clone()).unwrap_or(here.clone());
        return Err(Error::new(format!(
            "output '{}' names one file but the scene has {frame_count} frames",
            output.pattern
        ))
        .at(loc)
        .with_help("put a run of # in the name for the frame number, e.g. frame_####.png"));
    }

    let mut spec = SceneSpec {
        name: file.to_string(),
        seed: b.seed.unwrap_or(1),
        bbox,
        source,
        fps,
        frame_count,
        kernel: b.kernel.clone().unwrap_or_else(|| PluginRef::new(nimbus_scene::DEFAULT_KERNEL)),
        blend: b.blend.unwrap_or(true),
        fade: b.fade.unwrap_or(true),
        relight: b.relight.unwrap_or_default(),
        phase: b
            .phase
            .clone()
            .unwrap_or_else(|| PhaseSpec::Named(PluginRef::new(nimbus_scene::DEFAULT_PHASE))),
        light: b.light.clone().unwrap_or_else(|| PluginRef::new(nimbus_scene::DEFAULT_LIGHT)),
        sigma_t,
        albedo,
        sun: Vec::new(),
        ambient,
        ambient_color,
        background: b.background.unwrap_or_default(),
        camera: CameraSpec::PerFrame(Vec::new()),
        renderer: b.renderer.clone().unwrap_or_else(|| PluginRef::new(nimbus_scene::DEFAULT_RENDERER)),
        preset: b.preset.as_ref().map(|p| p.value.clone()).unwrap_or_else(|| "default".into()),
        width,
        height,
        overlays: b.overlays.clone().unwrap_or_default(),
        output,
        inputs,
        label: String::new(),
        panels: Vec::new(),
    };

    // The automaton and its forcing, sampled per step.
    if let Some(dims) = dims {
        let rate = b.rate.unwrap_or(12.0);
        let warmup = b.warmup.unwrap_or(0);
        spec.source = DensitySource::Simulate(Box::new(SimSpec {
            dims,
            rule: b
                .rule
                .clone()
                .unwrap_or_else(|| RuleSpec::Named(PluginRef::new(nimbus_scene::DEFAULT_RULE))),
            init: b.init.map(|(p_hum, p_act)| InitSpec { p_hum, p_act }).unwrap_or_default(),
            rate,
            warmup,
            forcing: ForcingSchedule::default(),
            periodic: b.periodic,
        }));
        // At least one step, so every function of time is sampled (and checked) once.
        let steps = spec.steps_needed(frame_count - 1).max(1);
        if steps > MAX_STEPS {
            return Err(Error::new(format!(
                "the sequence needs {steps} automaton steps; at most {MAX_STEPS} are allowed"
            ))
            .at(b
                .frames
                .as_ref()
                .map(|f| f.loc.clone())
                .or(b.duration.as_ref().map(|d| d.loc.clone()))
                .unwrap_or(here.clone()))
            .with_help("use fewer frames, a lower automaton_rate or a shorter warmup"));
        }
        let mut sched = ForcingSchedule {
            steps: Vec::with_capacity(steps as usize),
            wind_profile: Vec::new(),
            ext_mode: b.ext_mode.clone().unwrap_or_else(|| "seed".into()),
            supply_interval: b.supply_interval.unwrap_or(1),
        };
        if b.sources.len() * steps as usize > 50_000_000 {
            return Err(Error::new(format!(
                "{} sources over {steps} steps is too much forcing to sample",
                b.sources.len()
            ))
            .at(here.clone()));
        }
        let tv_const = |t: &TimeVal| t.is_const();
        let time_varying =
            b.sources.iter().any(|s| {
                !(tv_const(&s.center)
                    && tv_const(&s.radii)
                    && tv_const(&s.p_hum)
                    && tv_const(&s.p_act)
                    && tv_const(&s.p_ext))
            }) || b.wind.as_ref().is_some_and(|w| !(w.direction.is_const() && w.speed.is_const()))
                || b.background_ext.as_ref().is_some_and(|x| !x.value.is_const());
        let mut last: Option<StepForcing> = None;
        for s in 0..steps {
            if !time_varying {
                if let Some(l) = &last {
                    sched.steps.push(l.clone());
                    continue;
                }
            }
            let t = (s as f64 - warmup as f64).max(0.0) / rate;
            let mut f = StepForcing::default();
            for d in &b.sources {
                let what = d.what;
                let center = sample(&d.center, engine, ast, file, t, 3, &format!("{what} center"), &d.loc)?;
                let radii = sample(&d.radii, engine, ast, file, t, 3, &format!("{what} radii"), &d.loc)?;
                if radii.iter().any(|r| *r <= 0.0) {
                    return Err(Error::new(format!("{what} radii {radii:?} at t = {t} must all be above 0"))
                        .at(d.loc.clone()));
                }
                let mut p = [0.0; 3];
                for (slot, (tv, name)) in p.iter_mut().zip([
                    (&d.p_hum, "humidity"),
                    (&d.p_act, "activation"),
                    (&d.p_ext, "extinction"),
                ]) {
                    let v = sample(tv, engine, ast, file, t, 1, &format!("{what} {name}"), &d.loc)?[0];
                    if !(0.0..=1.0).contains(&v) {
                        return Err(Error::new(format!(
                            "{what} {name} = {v} at t = {t} is out of range; allowed: 0 to 1"
                        ))
                        .at(d.loc.clone()));
                    }
                    *slot = v;
                }
                f.sources.push(SourceSample {
                    center: [center[0], center[1], center[2]],
                    radii: [radii[0], radii[1], radii[2]],
                    p_hum: p[0],
                    p_act: p[1],
                    p_ext: p[2],
                    falloff: d.falloff.clone(),
                    reach: d.reach,
                });
            }
            if let Some(x) = &b.background_ext {
                let v = sample(&x.value, engine, ast, file, t, 1, "background_extinction", &x.loc)?[0];
                if !(0.0..=1.0).contains(&v) {
                    return Err(Error::new(format!(
                        "background_extinction = {v} at t = {t} is out of range; allowed: 0 to 1"
                    ))
                    .at(x.loc.clone()));
                }
                f.background_ext = v;
            }
            if let Some(w) = &b.wind {
                let dir = sample(&w.direction, engine, ast, file, t, 2, "wind direction", &w.loc)?;
                // hypot: the squares of a direction like [1e308, 1e308] overflow.
                let l = dir[0].hypot(dir[1]);
                if l == 0.0 || !l.is_finite() {
                    return Err(Error::new(format!("wind direction at t = {t} is {dir:?}"))
                        .at(w.loc.clone())
                        .with_help("give a finite, non-zero horizontal direction, e.g. [1, 0]"));
                }
                f.wind_dir = [dir[0] / l, dir[1] / l];
                f.wind_speed = sample(&w.speed, engine, ast, file, t, 1, "wind speed", &w.loc)?[0];
            }
            last = Some(f.clone());
            sched.steps.push(f);
        }
        if let Some(w) = &b.wind {
            let hz = bbox.size().z as f64 / dims.nz as f64;
            for k in 0..dims.nz {
                let z = bbox.min.z as f64 + (k as f64 + 0.5) * hz;
                let v = sample(&w.profile, engine, ast, file, z, 1, "wind profile", &w.loc)?[0];
                sched.wind_profile.push(v);
            }
        }
        if let DensitySource::Simulate(sim) = &mut spec.source {
            sim.forcing = sched;
            check_forcing(sim, bbox, &b, &here)?;
        }
    }

    // Sun per frame.
    let sun_decl = b.sun.clone();
    let sun_static = sun_decl.as_ref().is_none_or(|s| {
        let d = match &s.dir {
            SunDir::Dir(d) => d.is_const(),
            SunDir::ElevAz(e, a) => e.is_const() && a.is_const(),
        };
        d && s.irradiance.is_const() && s.color.is_const()
    });
    let sun_frames = if sun_static { 1 } else { frame_count };
    for f in 0..sun_frames {
        let t = spec.frame_time(f);
        let s = match &sun_decl {
            None => SunSample {
                dir: normalize3(api::DEFAULT_SUN_DIR),
                irradiance: api::DEFAULT_SUN_IRRADIANCE,
                color: [1.0; 3],
            },
            Some(d) => {
                let dir = match &d.dir {
                    SunDir::Dir(v) => {
                        let v = sample(v, engine, ast, file, t, 3, "sun dir", &d.loc)?;
                        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                        if l == 0.0 {
                            return Err(
                                Error::new(format!("sun dir at t = {t} is [0, 0, 0]")).at(d.loc.clone())
                            );
                        }
                        [v[0] / l, v[1] / l, v[2] / l]
                    }
                    SunDir::ElevAz(e, a) => {
                        let e = sample(e, engine, ast, file, t, 1, "sun elevation", &d.loc)?[0].to_radians();
                        let a = sample(a, engine, ast, file, t, 1, "sun azimuth", &d.loc)?[0].to_radians();
                        [e.cos() * a.cos(), e.cos() * a.sin(), e.sin()]
                    }
                };
                let irradiance = sample(&d.irradiance, engine, ast, file, t, 1, "sun irradiance", &d.loc)?[0];
                if irradiance < 0.0 {
                    return Err(Error::new(format!(
                        "sun irradiance = {irradiance} at t = {t} must be 0 or more"
                    ))
                    .at(d.loc.clone()));
                }
                let color = sample(&d.color, engine, ast, file, t, 3, "sun color", &d.loc)?;
                if color.iter().any(|x| *x < 0.0) {
                    return Err(Error::new(format!(
                        "sun color {color:?} at t = {t} has a negative component"
                    ))
                    .at(d.loc.clone()));
                }
                // Each finite alone, their product can overflow f32 (∞ and NaN pixels).
                let peak = irradiance * color.iter().fold(0.0f64, |m, c| m.max(*c));
                if peak > MAX_SUN {
                    return Err(Error::new(format!(
                        "sun irradiance × color = {} at t = {t} is above {}",
                        crate::values::show_num(peak),
                        crate::values::show_num(MAX_SUN)
                    ))
                    .at(d.loc.clone())
                    .with_help(
                        "give the sun an irradiance of about 1 to 10 and a colour of weights near 1",
                    ));
                }
                SunSample { dir, irradiance, color: [color[0], color[1], color[2]] }
            }
        };
        spec.sun.push(s);
    }

    // Camera per frame.
    let cam_loc = b.camera.as_ref().map(|c| c.loc.clone()).unwrap_or(here.clone());
    let check = |cam: Camera, t: f64| -> Result<Camera> {
        cam.basis().map_err(|e| e.context(format!("camera at t = {t}")).at(cam_loc.clone()))?;
        Ok(cam)
    };
    let mk = |o: &[f64], t: &[f64], u: &[f64], fov: f64| Camera {
        origin: v3(o),
        target: v3(t),
        up: v3(u),
        fov: fov as f32,
        width,
        height,
    };
    spec.camera = match b.camera.as_ref().map(|c| &c.value) {
        None => CameraSpec::Fixed(check(default_camera(&spec, width, height), 0.0)?),
        Some(CameraDecl::Fields(fl)) => {
            let all_const =
                fl.origin.is_const() && fl.target.is_const() && fl.up.is_const() && fl.fov.is_const();
            let n = if all_const { 1 } else { frame_count };
            let mut cams = Vec::with_capacity(n as usize);
            for f in 0..n {
                let t = spec.frame_time(f);
                let o = sample(&fl.origin, engine, ast, file, t, 3, "camera origin", &cam_loc)?;
                let g = sample(&fl.target, engine, ast, file, t, 3, "camera target", &cam_loc)?;
                let u = sample(&fl.up, engine, ast, file, t, 3, "camera up", &cam_loc)?;
                let fov = sample(&fl.fov, engine, ast, file, t, 1, "camera fov", &cam_loc)?[0];
                cams.push(check(mk(&o, &g, &u, fov), t)?);
            }
            if all_const {
                CameraSpec::Fixed(cams[0])
            } else {
                CameraSpec::PerFrame(cams)
            }
        }
        Some(CameraDecl::Path(keys)) => {
            let mut out = Vec::new();
            for (t, o, g, u, fov) in keys {
                out.push((*t, check(mk(o, g, u, *fov), *t)?));
            }
            if out.len() == 1 {
                CameraSpec::Fixed(out[0].1)
            } else {
                CameraSpec::Keys(out)
            }
        }
        Some(CameraDecl::Orbit { center, radius, height: h, period, start, fov, up }) => {
            let mut cams = Vec::new();
            for f in 0..frame_count {
                let t = spec.frame_time(f);
                let a = (start + 360.0 * t / period).to_radians();
                let o = [center[0] + radius * a.cos(), center[1] + radius * a.sin(), center[2] + h];
                cams.push(check(mk(&o, center, up, *fov), t)?);
            }
            if cams.len() == 1 {
                CameraSpec::Fixed(cams[0])
            } else {
                CameraSpec::PerFrame(cams)
            }
        }
    };
    Ok(spec)
}

/// Most automaton steps a scene may need (its forcing is sampled per step).
pub const MAX_STEPS: u64 = 1_000_000;

/// Largest sun irradiance × colour component: the bound of `ambient` and the background's sun
/// radiance, far inside f32 once multiplied by the light and the phase function.
pub const MAX_SUN: f64 = 1e9;

/// The box a loaded volume (`state` false) or saved state spans when the script gives none:
/// what the pipeline will read it with.
fn input_box(path: &std::path::Path, state: bool) -> Result<Bbox> {
    if state {
        return Ok(Bbox::unit_cells(nimbus_scene::engines::state_dims(path)?));
    }
    match nimbus_density::volume::Format::from_path(path)? {
        nimbus_density::volume::Format::Vol => Ok(nimbus_density::volume::vol_info(path)?.1),
        nimbus_density::volume::Format::Npy => {
            Ok(Bbox::unit_cells(nimbus_scene::engines::volume_dims(path)?))
        }
    }
}

/// Every sampled step's forcing converted to cells as the pipeline will convert it, and checked
/// as the automaton checks it — here, so `nimbus check` reports it with the line of the
/// declaration (in cells a value can fail that was fine in world units: a source far from a
/// tiny box, a wind of 1e30 units per second).
fn check_forcing(sim: &SimSpec, bbox: Bbox, b: &Builder, here: &Location) -> Result<()> {
    let mut last: Option<&StepForcing> = None;
    for (s, f) in sim.forcing.steps.iter().enumerate() {
        if last == Some(f) {
            continue;
        }
        last = Some(f);
        let native = nimbus_scene::sim::step_forcing(f, sim, bbox)?;
        let at_step = |e: Error| e.context(format!("at automaton step {s}"));
        for (n, e) in native.sources.iter().enumerate() {
            let loc = b.sources.get(n).map_or(here.clone(), |d| d.loc.clone());
            e.validate().map_err(|e| at_step(e.context(format!("forcing source {n}"))).at(loc))?;
        }
        if let Some(w) = &native.wind {
            let loc = b.wind.as_ref().map_or(here.clone(), |w| w.loc.clone());
            w.validate(sim.dims.nz).map_err(|e| at_step(e).at(loc))?;
        }
    }
    Ok(())
}

fn normalize3(v: [f64; 3]) -> [f64; 3] {
    let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / l, v[1] / l, v[2] / l]
}

fn placeholder_sim(dims: Dims) -> SimSpec {
    SimSpec {
        dims,
        rule: RuleSpec::Named(PluginRef::new(nimbus_scene::DEFAULT_RULE)),
        init: InitSpec::default(),
        rate: 12.0,
        warmup: 0,
        forcing: ForcingSchedule::default(),
        periodic: false,
    }
}

/// Looking at the box centre from the −y side, slightly above, far enough to see the whole box.
fn default_camera(spec: &SceneSpec, width: u32, height: u32) -> Camera {
    let b = spec.bbox;
    let c = (b.min + b.max) * 0.5;
    let s = b.size();
    let r = 0.5 * s.length();
    let fov: f32 = 40.0;
    let dist = r / (fov.to_radians() * 0.5).tan() * 1.1;
    let dir = Vec3::new(0.25, -1.0, 0.35).normalize();
    Camera { origin: c + dir * dist, target: c, up: Vec3::Z, fov, width, height }
}
