//! The scene API registered into the Rhai engine: each function checks its arguments at once
//! (errors at the call's line and column) and records them in the [`Builder`].

use crate::errors::{call_site, raise, RhaiResult};
use crate::values::{self, Keyframes, TimeVal};
use nimbus_core::{Bbox, Error, Location, Params, PluginInfo, PluginKind, Result};
use nimbus_scene::spec::{NeighbourCount, Offset, PhaseSpec, PluginRef, RuleSpec, TableRule, Var};
use rhai::{Array, Dynamic, Engine, FnPtr, Map, NativeCallContext};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};

/// The paper's neighbourhoods (algorithms.md §1): eq. 4, 5 and 6, as the automaton defines them.
pub fn paper_offsets(name: &str) -> Option<Vec<Offset>> {
    use nimbus_automaton::rule::{DOBASHI1998, FAN2014, NAGEL1992};
    Some(match name {
        "nagel1992" => NAGEL1992.to_vec(),
        "dobashi1998" => DOBASHI1998.to_vec(),
        "fan2014" => FAN2014.to_vec(),
        _ => return None,
    })
}

/// How each API function is called (for error help and docs).
pub const USAGE: &[(&str, &str)] = &[
    ("grid", "grid(nx, ny, nz)"),
    ("bbox", "bbox(xmin, ymin, zmin, xmax, ymax, zmax) or bbox([xmin, ymin, zmin], [xmax, ymax, zmax])"),
    ("seed", "seed(s) with s a whole number >= 0"),
    ("automaton_rate", "automaton_rate(steps_per_second)"),
    ("frame_rate", "frame_rate(frames_per_second)"),
    ("frames", "frames(count)"),
    ("duration", "duration(seconds)"),
    ("warmup", "warmup(steps)"),
    ("boundary", "boundary(\"removed\") or boundary(\"periodic\")"),
    ("initial", "initial(#{hum: p, act: p})"),
    ("rule", "rule(name) or rule(name, #{param: value})"),
    ("rule_offsets", "rule_offsets(act_offsets, ext_offsets) or rule_offsets(act, ext, #{t_ext: 3})"),
    ("offsets", "offsets(\"fan2014\") (also \"dobashi1998\", \"nagel1992\")"),
    ("rule_fn", "rule_fn(|hum, act, cld, ext, n| #{...}) or rule_fn(#{act: offsets, ext: offsets}, |hum, act, cld, ext, n| #{...})"),
    ("keys", "keys([[time, value], [time, value], ...])"),
    ("humidity_source", "humidity_source(#{center: [x, y, z], radii: [rx, ry, rz], strength: p})"),
    ("background_extinction", "background_extinction(p) (a probability per step, may vary over time)"),
    ("supply_interval", "supply_interval(steps)"),
    ("fade", "fade(true) or fade(false)"),
    ("activation_source", "activation_source(#{center: [x, y, z], radii: [rx, ry, rz], strength: p})"),
    ("extinction_source", "extinction_source(#{center: [x, y, z], radii: [rx, ry, rz], strength: p})"),
    ("cloud_source", "cloud_source(#{center, radii, humidity, activation, extinction, falloff, reach})"),
    ("wind", "wind(#{direction: [dx, dy], speed: v, profile: |z| ...})"),
    ("extinction_mode", "extinction_mode(\"seed\") or extinction_mode(\"remove\")"),
    ("kernel", "kernel(name) or kernel(name, #{param: value})"),
    ("blend", "blend(true) or blend(false)"),
    ("relight", "relight(\"auto\"), relight(\"step\") or relight(\"frame\")"),
    ("load_volume", "load_volume(\"cloud.vol\")"),
    ("load_state", "load_state(\"state_dir\")"),
    ("phase", "phase(name) or phase(name, #{g: 0.5})"),
    ("phase_fn", "phase_fn(|cos| ...) or phase_fn(|cos| ..., samples)"),
    ("light", "light(name) or light(name, #{param: value})"),
    ("medium", "medium(#{sigma_t: s, albedo: a})"),
    ("sun", "sun(#{dir: [x, y, z], irradiance: e, color: [r, g, b]}) or sun(#{elevation: deg, azimuth: deg, ...})"),
    ("ambient", "ambient(radiance) or ambient(#{radiance: l, color: [r, g, b]})"),
    ("background", "background(#{sky: \"gradient\", zenith: [r, g, b], horizon: [r, g, b], ground: height})"),
    ("exposure", "exposure(multiplier) (PNG only; applied before the tone curve)"),
    ("camera", "camera(#{origin: [x, y, z], target: [x, y, z], up: [0, 0, 1], fov: degrees})"),
    ("camera_path", "camera_path([#{t: seconds, origin, target, fov}, ...])"),
    ("orbit", "orbit(#{center, radius, height, period, fov})"),
    ("renderer", "renderer(name) or renderer(name, #{param: value})"),
    ("preset", "preset(\"preview\" | \"default\" | \"final\")"),
    ("resolution", "resolution(width, height)"),
    ("overlays", "overlays([\"frame\", \"sun\", ...])"),
    ("output", "output(\"out/frame_####.png\") or output(#{dir, pattern, format, exposure})"),
    ("param", "param(\"name\", default)"),
    ("compare", "compare(\"param_name\", [value, value, ...])"),
    ("lerp", "lerp(a, b, t) for numbers or arrays"),
    ("smoothstep", "smoothstep(edge0, edge1, x)"),
    ("normalize", "normalize([x, y, z])"),
];

pub fn usage(name: &str) -> Option<&'static str> {
    USAGE.iter().find(|(n, _)| *n == name).map(|(_, u)| *u)
}

/// A value set by the script, and where.
#[derive(Debug, Clone)]
pub struct At<T> {
    pub value: T,
    pub loc: Location,
}

/// A declared ellipsoid source with possibly time-varying fields.
#[derive(Debug, Clone)]
pub struct SourceDecl {
    pub what: &'static str,
    pub center: TimeVal,
    pub radii: TimeVal,
    pub p_hum: TimeVal,
    pub p_act: TimeVal,
    pub p_ext: TimeVal,
    pub falloff: String,
    pub reach: f64,
    pub loc: Location,
}

#[derive(Debug, Clone)]
pub struct WindDecl {
    /// Horizontal direction [dx, dy] (normalised when sampled).
    pub direction: TimeVal,
    /// World units per second.
    pub speed: TimeVal,
    /// Multiplier over height z (world units): a function, keyframes or a constant.
    pub profile: TimeVal,
    pub loc: Location,
}

#[derive(Debug, Clone)]
pub enum SunDir {
    Dir(TimeVal),
    ElevAz(TimeVal, TimeVal),
}

#[derive(Debug, Clone)]
pub struct SunDecl {
    pub dir: SunDir,
    pub irradiance: TimeVal,
    pub color: TimeVal,
    pub loc: Location,
}

#[derive(Debug, Clone)]
pub struct CamFields {
    pub origin: TimeVal,
    pub target: TimeVal,
    pub up: TimeVal,
    pub fov: TimeVal,
}

/// A camera keyframe: (time, origin, target, up, fov).
pub type PathKey = (f64, [f64; 3], [f64; 3], [f64; 3], f64);

#[derive(Debug, Clone)]
pub enum CameraDecl {
    Fields(CamFields),
    Path(Vec<PathKey>),
    Orbit { center: [f64; 3], radius: f64, height: f64, period: f64, start: f64, fov: f64, up: [f64; 3] },
}

#[derive(Debug, Clone)]
pub struct OutputDecl {
    pub dir: Option<PathBuf>,
    pub pattern: Option<String>,
    pub format: Option<String>,
    pub exposure: Option<f64>,
}

/// Everything a script has said so far.
#[derive(Debug, Default)]
pub struct Builder {
    pub grid: Option<At<[usize; 3]>>,
    pub bbox: Option<At<Bbox>>,
    pub seed: Option<u64>,
    pub rate: Option<f64>,
    pub fps: Option<f64>,
    pub frames: Option<At<u32>>,
    pub duration: Option<At<f64>>,
    pub warmup: Option<u64>,
    pub periodic: bool,
    pub init: Option<(f64, f64)>,
    pub rule: Option<RuleSpec>,
    pub sources: Vec<SourceDecl>,
    pub wind: Option<WindDecl>,
    pub ext_mode: Option<String>,
    pub background_ext: Option<At<TimeVal>>,
    pub supply_interval: Option<u32>,
    pub kernel: Option<PluginRef>,
    pub blend: Option<bool>,
    pub fade: Option<bool>,
    pub relight: Option<nimbus_scene::spec::Relight>,
    pub volume: Option<At<PathBuf>>,
    pub state: Option<At<PathBuf>>,
    pub phase: Option<PhaseSpec>,
    pub light: Option<PluginRef>,
    pub medium: Option<(f64, f64)>,
    pub sun: Option<SunDecl>,
    pub ambient: Option<(f64, [f64; 3])>,
    pub background: Option<nimbus_scene::spec::BackgroundSpec>,
    pub exposure: Option<f64>,
    pub camera: Option<At<CameraDecl>>,
    pub renderer: Option<PluginRef>,
    pub preset: Option<At<String>>,
    pub resolution: Option<At<(u32, u32)>>,
    pub overlays: Option<Vec<String>>,
    pub output: Option<At<OutputDecl>>,
    /// `param` declarations: name → (default, where).
    pub params: BTreeMap<String, (Dynamic, Location)>,
    /// `compare(param, values)`: render one panel per value side by side.
    pub compare: Option<At<(String, Vec<String>)>>,
}

/// Shared state of one compilation.
#[derive(Clone)]
pub struct Ctx {
    pub file: Arc<str>,
    pub dir: PathBuf,
    pub state: Arc<Mutex<Builder>>,
    pub plugins: Arc<Vec<PluginInfo>>,
    /// `--set KEY=VALUE` overrides, as text.
    pub sets: Arc<BTreeMap<String, String>>,
}

impl Ctx {
    fn lock(&self) -> MutexGuard<'_, Builder> {
        // A panic while holding the lock cannot happen in API code; recover the data anyway.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Check a plug-in choice against the registry: unknown names and bad parameters are errors
    /// naming what is allowed.
    pub fn plugin(
        &self,
        kind: PluginKind,
        name: &Dynamic,
        params: Option<&Dynamic>,
        loc: &Location,
    ) -> Result<PluginRef> {
        let name = values::text(name, &format!("the {kind} name"))?;
        let params = match params {
            Some(p) => values::params(p, &format!("{kind} '{name}' parameters"))?,
            None => Params::new(),
        };
        let Some(info) = self.plugins.iter().find(|i| i.kind == kind && i.name == name) else {
            let known: Vec<&str> =
                self.plugins.iter().filter(|i| i.kind == kind).map(|i| i.name.as_str()).collect();
            return Err(Error::new(format!("unknown {kind} '{name}'")).with_help(if known.is_empty() {
                format!("no {kind} plug-ins are registered")
            } else {
                format!("known {kind}s: {} (see `nimbus plugins`)", known.join(", "))
            }));
        };
        info.resolve(&params)?;
        Ok(PluginRef { name, params, origin: Some(loc.clone()) })
    }
}

fn wrap<T>(ctx: &NativeCallContext, c: &Ctx, r: Result<T>) -> RhaiResult<T> {
    r.map_err(|e| raise(ctx, &c.file, e))
}

/// Register every scene-API function on `engine`.
// Each API body runs in a closure so `?` and `return` leave the body, not the Rhai callback.
#[allow(clippy::redundant_closure_call)]
pub fn register(engine: &mut Engine, c: &Ctx) {
    engine.register_type_with_name::<Keyframes>("Keyframes");

    macro_rules! api {
        ($name:literal, |$b:ident, $loc:ident $(, $a:ident)*| $body:expr) => {{
            let c = c.clone();
            engine.register_fn($name, move |ctx: NativeCallContext $(, $a: Dynamic)*| -> RhaiResult<()> {
                let $loc = call_site(&ctx, &c.file);
                let r = (|| -> Result<()> {
                    let mut guard = c.lock();
                    let $b: &mut Builder = &mut guard;
                    $body
                })();
                wrap(&ctx, &c, r)
            });
        }};
    }
    macro_rules! plugin_api {
        ($name:literal, $kind:expr, $field:ident) => {{
            let c1 = c.clone();
            engine.register_fn($name, move |ctx: NativeCallContext, n: Dynamic| -> RhaiResult<()> {
                let loc = call_site(&ctx, &c1.file);
                let r = c1.plugin($kind, &n, None, &loc).map(|p| c1.lock().$field = Some(p.into()));
                wrap(&ctx, &c1, r)
            });
            let c2 = c.clone();
            engine.register_fn(
                $name,
                move |ctx: NativeCallContext, n: Dynamic, p: Dynamic| -> RhaiResult<()> {
                    let loc = call_site(&ctx, &c2.file);
                    let r = c2.plugin($kind, &n, Some(&p), &loc).map(|p| c2.lock().$field = Some(p.into()));
                    wrap(&ctx, &c2, r)
                },
            );
        }};
    }

    // --- grid and time -------------------------------------------------------------------
    api!("grid", |b, loc, nx, ny, nz| {
        let n = [
            values::int_in(&nx, "grid nx", 1, nimbus_core::geom::MAX_AXIS as i64)? as usize,
            values::int_in(&ny, "grid ny", 1, nimbus_core::geom::MAX_AXIS as i64)? as usize,
            values::int_in(&nz, "grid nz", 1, nimbus_core::geom::MAX_AXIS as i64)? as usize,
        ];
        b.grid = Some(At { value: n, loc });
        Ok(())
    });
    api!("bbox", |b, loc, lo, hi| {
        let (lo, hi) = (values::vec3(&lo, "bbox min")?, values::vec3(&hi, "bbox max")?);
        b.bbox = Some(At { value: make_bbox(lo, hi)?, loc });
        Ok(())
    });
    api!("bbox", |b, loc, x0, y0, z0, x1, y1, z1| {
        let f = |d: &Dynamic, w: &str| values::num(d, w);
        let lo = [f(&x0, "bbox xmin")?, f(&y0, "bbox ymin")?, f(&z0, "bbox zmin")?];
        let hi = [f(&x1, "bbox xmax")?, f(&y1, "bbox ymax")?, f(&z1, "bbox zmax")?];
        b.bbox = Some(At { value: make_bbox(lo, hi)?, loc });
        Ok(())
    });
    api!("seed", |b, _loc, s| {
        b.seed = Some(values::int_in(&s, "seed", 0, i64::MAX)? as u64);
        Ok(())
    });
    api!("automaton_rate", |b, _loc, r| {
        let r = values::num(&r, "automaton_rate")?;
        if !(r > 0.0 && r <= 10_000.0) {
            return Err(Error::new(format!(
                "automaton_rate = {r} steps per second is out of range; allowed: above 0 up to 10000"
            )));
        }
        b.rate = Some(r);
        Ok(())
    });
    api!("frame_rate", |b, _loc, r| {
        let r = values::num(&r, "frame_rate")?;
        if !(r > 0.0 && r <= 1000.0) {
            return Err(Error::new(format!(
                "frame_rate = {r} frames per second is out of range; allowed: above 0 up to 1000"
            )));
        }
        b.fps = Some(r);
        Ok(())
    });
    api!("frames", |b, loc, n| {
        b.frames = Some(At { value: values::int_in(&n, "frames", 1, 1_000_000)? as u32, loc });
        Ok(())
    });
    api!("duration", |b, loc, s| {
        let s = values::num(&s, "duration")?;
        if !(s > 0.0 && s <= 1e6) {
            return Err(Error::new(format!(
                "duration = {s} seconds is out of range; allowed: above 0 up to 1000000"
            )));
        }
        b.duration = Some(At { value: s, loc });
        Ok(())
    });
    api!("warmup", |b, _loc, n| {
        b.warmup = Some(values::int_in(&n, "warmup", 0, 10_000_000)? as u64);
        Ok(())
    });
    api!("boundary", |b, _loc, m| {
        b.periodic = match values::text(&m, "boundary")?.as_str() {
            "removed" => false,
            "periodic" => true,
            o => {
                return Err(Error::new(format!("unknown boundary '{o}'"))
                    .with_help("use \"removed\" (the paper's) or \"periodic\""))
            }
        };
        Ok(())
    });
    api!("initial", |b, _loc, m| {
        let m = values::map(&m, "initial")?;
        values::only_keys(&m, "initial", &["hum", "act"])?;
        let g = |k: &str| m.get(k).map(|v| values::num_in(v, &format!("initial {k}"), 0.0, 1.0)).transpose();
        b.init = Some((g("hum")?.unwrap_or(0.0), g("act")?.unwrap_or(0.0)));
        Ok(())
    });

    // --- rules -------------------------------------------------------------------------------
    plugin_api!("rule", PluginKind::Rule, rule);
    api!("rule_offsets", |b, loc, act, ext| {
        b.rule = Some(RuleSpec::Offsets {
            act: offsets(&act, "act offsets")?,
            ext: offsets(&ext, "ext offsets")?,
            params: Params::new(),
            origin: Some(loc),
        });
        Ok(())
    });
    api!("rule_offsets", |b, loc, act, ext, p| {
        let params = values::params(&p, "rule_offsets parameters")?;
        check_offset_rule_params(&params)?;
        b.rule = Some(RuleSpec::Offsets {
            act: offsets(&act, "act offsets")?,
            ext: offsets(&ext, "ext offsets")?,
            params,
            origin: Some(loc),
        });
        Ok(())
    });
    engine.register_fn("offsets", |ctx: NativeCallContext, n: Dynamic| -> RhaiResult<Array> {
        let r = values::text(&n, "offsets name").and_then(|n| {
            paper_offsets(&n).ok_or_else(|| {
                Error::new(format!("no neighbourhood named '{n}'"))
                    .with_help("known: nagel1992 (eq. 4), dobashi1998 (eq. 5), fan2014 (eq. 6)")
            })
        });
        match r {
            Ok(v) => Ok(v
                .into_iter()
                .map(|o| Dynamic::from(o.iter().map(|&x| Dynamic::from(x as i64)).collect::<Array>()))
                .collect()),
            Err(e) => Err(raise(&ctx, "", e)),
        }
    });
    {
        let c1 = c.clone();
        engine.register_fn("rule_fn", move |ctx: NativeCallContext, f: FnPtr| -> RhaiResult<()> {
            let fan = paper_offsets("fan2014").unwrap_or_default();
            let counts = vec![
                NeighbourCount { var: Var::Act, offsets: fan.clone() },
                NeighbourCount { var: Var::Ext, offsets: fan },
            ];
            rule_fn(&ctx, &c1, counts, &f)
        });
        let c2 = c.clone();
        engine.register_fn(
            "rule_fn",
            move |ctx: NativeCallContext, sets: Dynamic, f: FnPtr| -> RhaiResult<()> {
                let counts = wrap(&ctx, &c2, neighbour_counts(&sets))?;
                rule_fn(&ctx, &c2, counts, &f)
            },
        );
    }
    engine.register_fn("keys", |ctx: NativeCallContext, a: Array| -> RhaiResult<Keyframes> {
        Keyframes::from_array(&a).map_err(|e| raise(&ctx, "", e))
    });

    // --- forcing -------------------------------------------------------------------------------
    api!("humidity_source", |b, loc, m| source(b, "humidity_source", &m, loc));
    api!("activation_source", |b, loc, m| source(b, "activation_source", &m, loc));
    api!("extinction_source", |b, loc, m| source(b, "extinction_source", &m, loc));
    api!("cloud_source", |b, loc, m| source(b, "cloud_source", &m, loc));
    api!("background_extinction", |b, loc, p| {
        b.background_ext = Some(At { value: prob_tv(&p, "background_extinction")?, loc });
        Ok(())
    });
    api!("supply_interval", |b, _loc, n| {
        b.supply_interval = Some(values::int_in(&n, "supply_interval", 1, 1_000_000)? as u32);
        Ok(())
    });
    api!("wind", |b, loc, m| {
        let m = values::map(&m, "wind")?;
        values::only_keys(&m, "wind", &["direction", "speed", "profile"])?;
        let direction = match m.get("direction") {
            Some(d) => TimeVal::from_dynamic(d, "wind direction", 2)?,
            None => TimeVal::Const(vec![0.0, 1.0]),
        };
        if let TimeVal::Const(v) = &direction {
            if v[0] == 0.0 && v[1] == 0.0 {
                return Err(Error::new("wind direction [0, 0] has no direction")
                    .with_help("give a horizontal vector, e.g. [0, 1] for +y"));
            }
        }
        let speed = match m.get("speed") {
            Some(d) => TimeVal::from_dynamic(d, "wind speed", 1)?,
            None => TimeVal::Const(vec![1.0]),
        };
        let profile = match m.get("profile") {
            Some(d) => TimeVal::from_dynamic(d, "wind profile", 1)?,
            None => TimeVal::Const(vec![1.0]),
        };
        b.wind = Some(WindDecl { direction, speed, profile, loc });
        Ok(())
    });
    api!("extinction_mode", |b, _loc, m| {
        let m = values::text(&m, "extinction_mode")?;
        if !["remove", "seed"].contains(&m.as_str()) {
            return Err(Error::new(format!("unknown extinction_mode '{m}'"))
                .with_help("\"seed\": p_ext seeds the ext wave (Dobashi 1998, the default); \"remove\": it removes cloud directly (Dobashi 2000)"));
        }
        b.ext_mode = Some(m);
        Ok(())
    });

    // --- density -------------------------------------------------------------------------------
    plugin_api!("kernel", PluginKind::Kernel, kernel);
    api!("blend", |b, _loc, v| {
        b.blend = Some(values::boolean(&v, "blend")?);
        Ok(())
    });
    api!("relight", |b, _loc, v| {
        let m = values::text(&v, "relight")?;
        b.relight = Some(nimbus_scene::spec::Relight::parse(&m).ok_or_else(|| {
            Error::new(format!("unknown relight mode '{m}'")).with_help(
                "\"step\": light each automaton step once and blend the lit volumes per frame (fast); \"frame\": light every frame's blended density (exact); \"auto\" (default): step unless the sun moves",
            )
        })?);
        Ok(())
    });
    api!("fade", |b, _loc, v| {
        b.fade = Some(values::boolean(&v, "fade")?);
        Ok(())
    });
    {
        let c1 = c.clone();
        engine.register_fn("load_volume", move |ctx: NativeCallContext, p: Dynamic| -> RhaiResult<()> {
            let loc = call_site(&ctx, &c1.file);
            let r = input_path(&c1, &p, "load_volume", false).and_then(|path| {
                let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
                if ext != "vol" && ext != "npy" {
                    return Err(Error::new(format!("'{}' is not a .vol or .npy volume", path.display()))
                        .with_help(
                            "load_volume reads Mitsuba .vol or NumPy .npy float32 (nz, ny, nx) files",
                        ));
                }
                c1.lock().volume = Some(At { value: path, loc });
                Ok(())
            });
            wrap(&ctx, &c1, r)
        });
        let c2 = c.clone();
        engine.register_fn("load_state", move |ctx: NativeCallContext, p: Dynamic| -> RhaiResult<()> {
            let loc = call_site(&ctx, &c2.file);
            let r = input_path(&c2, &p, "load_state", true)
                .map(|path| c2.lock().state = Some(At { value: path, loc }));
            wrap(&ctx, &c2, r)
        });
    }

    // --- light -----------------------------------------------------------------------------------
    plugin_api!("phase", PluginKind::Phase, phase);
    {
        let c1 = c.clone();
        engine.register_fn("phase_fn", move |ctx: NativeCallContext, f: FnPtr| -> RhaiResult<()> {
            phase_fn(&ctx, &c1, &f, 1024)
        });
        let c2 = c.clone();
        engine.register_fn(
            "phase_fn",
            move |ctx: NativeCallContext, f: FnPtr, n: Dynamic| -> RhaiResult<()> {
                let n = wrap(&ctx, &c2, values::int_in(&n, "phase_fn samples", 16, 65536))?;
                phase_fn(&ctx, &c2, &f, n as usize)
            },
        );
    }
    plugin_api!("light", PluginKind::LightModel, light);
    api!("medium", |b, _loc, m| {
        let m = values::map(&m, "medium")?;
        values::only_keys(&m, "medium", &["sigma_t", "albedo"])?;
        let (s0, a0) = b.medium.unwrap_or((DEFAULT_SIGMA_T, DEFAULT_ALBEDO));
        let s = m
            .get("sigma_t")
            .map(|v| values::num_in(v, "medium sigma_t", 0.0, 1e9))
            .transpose()?
            .unwrap_or(s0);
        let a =
            m.get("albedo").map(|v| values::num_in(v, "medium albedo", 0.0, 1.0)).transpose()?.unwrap_or(a0);
        b.medium = Some((s, a));
        Ok(())
    });
    api!("sun", |b, loc, m| {
        let m = values::map(&m, "sun")?;
        values::only_keys(&m, "sun", &["dir", "elevation", "azimuth", "irradiance", "color"])?;
        let dir = match (m.get("dir"), m.get("elevation"), m.get("azimuth")) {
            (Some(d), None, None) => {
                let tv = TimeVal::from_dynamic(d, "sun dir", 3)?;
                if let TimeVal::Const(v) = &tv {
                    if v.iter().all(|x| *x == 0.0) {
                        return Err(Error::new("sun dir [0, 0, 0] has no direction").with_help(
                            "give the vector from the scene toward the sun, e.g. [-0.4, 0.5, 0.77]",
                        ));
                    }
                }
                SunDir::Dir(tv)
            }
            (None, Some(e), Some(a)) => SunDir::ElevAz(
                TimeVal::from_dynamic(e, "sun elevation", 1)?,
                TimeVal::from_dynamic(a, "sun azimuth", 1)?,
            ),
            (None, Some(e), None) => {
                SunDir::ElevAz(TimeVal::from_dynamic(e, "sun elevation", 1)?, TimeVal::Const(vec![0.0]))
            }
            (None, None, None) => SunDir::Dir(TimeVal::Const(DEFAULT_SUN_DIR.to_vec())),
            _ => return Err(Error::new("sun takes either dir or elevation (+ azimuth), not both")),
        };
        let irradiance = match m.get("irradiance") {
            Some(v) => nonneg_tv(v, "sun irradiance")?,
            None => TimeVal::Const(vec![DEFAULT_SUN_IRRADIANCE]),
        };
        let color = match m.get("color") {
            Some(v) => TimeVal::from_dynamic(v, "sun color", 3)?,
            None => TimeVal::Const(vec![1.0, 1.0, 1.0]),
        };
        b.sun = Some(SunDecl { dir, irradiance, color, loc });
        Ok(())
    });
    api!("ambient", |b, _loc, v| {
        if v.is_map() {
            let m = values::map(&v, "ambient")?;
            values::only_keys(&m, "ambient", &["radiance", "color"])?;
            let r = m
                .get("radiance")
                .map(|x| values::num_in(x, "ambient radiance", 0.0, 1e9))
                .transpose()?
                .unwrap_or(DEFAULT_AMBIENT);
            let c = m.get("color").map(|x| color(x, "ambient color")).transpose()?.unwrap_or([1.0; 3]);
            b.ambient = Some((r, c));
        } else {
            b.ambient = Some((values::num_in(&v, "ambient", 0.0, 1e9)?, [1.0; 3]));
        }
        Ok(())
    });

    api!("background", |b, _loc, m| {
        let m = values::map(&m, "background")?;
        values::only_keys(
            &m,
            "background",
            &["sky", "zenith", "horizon", "sun_radius", "sun_radiance", "ground", "ground_albedo"],
        )?;
        let mut bg = nimbus_scene::spec::BackgroundSpec::default();
        let sky = m
            .get("sky")
            .map(|v| values::text(v, "background sky"))
            .transpose()?
            .unwrap_or_else(|| "ambient".into());
        match sky.as_str() {
            "ambient" => {
                // The gradient's keys would be ignored (silently, before): say so.
                if let Some(k) =
                    ["zenith", "horizon", "sun_radius", "sun_radiance"].iter().find(|k| m.contains_key(**k))
                {
                    return Err(Error::new(format!(
                        "background {k} applies to sky: \"gradient\", not the ambient sky"
                    ))
                    .with_help("add sky: \"gradient\" to the map, or drop the key"));
                }
            }
            "gradient" => {
                let zenith = m
                    .get("zenith")
                    .map(|v| color(v, "background zenith"))
                    .transpose()?
                    .unwrap_or([0.25, 0.42, 0.8]);
                let horizon = m
                    .get("horizon")
                    .map(|v| color(v, "background horizon"))
                    .transpose()?
                    .unwrap_or([0.75, 0.82, 0.92]);
                let r = m
                    .get("sun_radius")
                    .map(|v| values::num_in(v, "background sun_radius", 0.0, 45.0))
                    .transpose()?
                    .unwrap_or(1.0);
                let l = m
                    .get("sun_radiance")
                    .map(|v| values::num_in(v, "background sun_radiance", 0.0, 1e9))
                    .transpose()?
                    .unwrap_or(30.0);
                bg.gradient = Some((zenith, horizon, r, l));
            }
            o => {
                return Err(Error::new(format!("unknown background sky '{o}'"))
                    .with_help("use \"ambient\" (the conventions' constant sky) or \"gradient\""))
            }
        }
        if let Some(h) = m.get("ground") {
            let h = values::num(h, "background ground height")?;
            let a = m
                .get("ground_albedo")
                .map(|v| values::vec3(v, "background ground_albedo"))
                .transpose()?
                .unwrap_or([0.3, 0.3, 0.3]);
            if a.iter().any(|x| !(0.0..=1.0).contains(x)) {
                return Err(Error::new(format!("background ground_albedo {a:?} must lie in [0, 1]")));
            }
            bg.ground = Some((h, a));
        }
        b.background = Some(bg);
        Ok(())
    });
    api!("exposure", |b, _loc, v| {
        b.exposure = Some(values::num_in(&v, "exposure", 1e-6, 1e6)?);
        Ok(())
    });

    // --- camera ----------------------------------------------------------------------------------
    api!("camera", |b, loc, m| {
        let m = values::map(&m, "camera")?;
        values::only_keys(&m, "camera", &["origin", "target", "up", "fov"])?;
        let g = |k: &str, n: usize, d: Vec<f64>| -> Result<TimeVal> {
            match m.get(k) {
                Some(v) => TimeVal::from_dynamic(v, &format!("camera {k}"), n),
                None => Ok(TimeVal::Const(d)),
            }
        };
        let fields = CamFields {
            origin: TimeVal::from_dynamic(req(&m, "origin", "camera")?, "camera origin", 3)?,
            target: TimeVal::from_dynamic(req(&m, "target", "camera")?, "camera target", 3)?,
            up: g("up", 3, vec![0.0, 0.0, 1.0])?,
            fov: g("fov", 1, vec![DEFAULT_FOV])?,
        };
        if let TimeVal::Const(f) = &fields.fov {
            check_fov(f[0])?;
        }
        b.camera = Some(At { value: CameraDecl::Fields(fields), loc });
        Ok(())
    });
    api!("camera_path", |b, loc, keys| {
        let a = keys.clone().try_cast::<Array>().ok_or_else(|| {
            Error::new(format!("camera_path takes an array of keyframe maps, got {}", values::show(&keys)))
        })?;
        if a.is_empty() {
            return Err(Error::new("camera_path needs at least one keyframe"));
        }
        let mut out: Vec<PathKey> = Vec::new();
        for (i, k) in a.iter().enumerate() {
            let w = format!("camera_path key {i}");
            let m = values::map(k, &w)?;
            values::only_keys(&m, &w, &["t", "origin", "target", "up", "fov"])?;
            let t = values::num(req(&m, "t", &w)?, &format!("{w} t"))?;
            if let Some(&(pt, ..)) = out.last() {
                if t <= pt {
                    return Err(Error::new(format!("{w} time {t} is not after the previous key ({pt})"))
                        .with_help("list camera keys in increasing time"));
                }
            }
            let origin = values::vec3(req(&m, "origin", &w)?, &format!("{w} origin"))?;
            let target = values::vec3(req(&m, "target", &w)?, &format!("{w} target"))?;
            let up = m
                .get("up")
                .map(|v| values::vec3(v, &format!("{w} up")))
                .transpose()?
                .unwrap_or([0.0, 0.0, 1.0]);
            let fov =
                m.get("fov").map(|v| values::num(v, &format!("{w} fov"))).transpose()?.unwrap_or(DEFAULT_FOV);
            check_fov(fov)?;
            out.push((t, origin, target, up, fov));
        }
        b.camera = Some(At { value: CameraDecl::Path(out), loc });
        Ok(())
    });
    api!("orbit", |b, loc, m| {
        let m = values::map(&m, "orbit")?;
        values::only_keys(&m, "orbit", &["center", "radius", "height", "period", "start", "fov", "up"])?;
        let center = values::vec3(req(&m, "center", "orbit")?, "orbit center")?;
        let radius = values::num(req(&m, "radius", "orbit")?, "orbit radius")?;
        if radius <= 0.0 {
            return Err(Error::new(format!("orbit radius = {radius} must be above 0")));
        }
        let height = m.get("height").map(|v| values::num(v, "orbit height")).transpose()?.unwrap_or(0.0);
        let period = m.get("period").map(|v| values::num(v, "orbit period")).transpose()?.unwrap_or(10.0);
        if period == 0.0 {
            return Err(Error::new(
                "orbit period = 0 seconds; use a non-zero period (negative turns clockwise)",
            ));
        }
        let start = m.get("start").map(|v| values::num(v, "orbit start")).transpose()?.unwrap_or(-90.0);
        let fov = m.get("fov").map(|v| values::num(v, "orbit fov")).transpose()?.unwrap_or(DEFAULT_FOV);
        check_fov(fov)?;
        let up = m.get("up").map(|v| values::vec3(v, "orbit up")).transpose()?.unwrap_or([0.0, 0.0, 1.0]);
        b.camera =
            Some(At { value: CameraDecl::Orbit { center, radius, height, period, start, fov, up }, loc });
        Ok(())
    });

    // --- render and output -----------------------------------------------------------------------
    plugin_api!("renderer", PluginKind::Renderer, renderer);
    api!("preset", |b, loc, p| {
        let p = values::text(&p, "preset")?;
        if !nimbus_scene::spec::PRESETS.contains(&p.as_str()) {
            return Err(Error::new(format!("unknown preset '{p}'"))
                .with_help(format!("presets: {}", nimbus_scene::spec::PRESETS.join(", "))));
        }
        b.preset = Some(At { value: p, loc });
        Ok(())
    });
    api!("resolution", |b, loc, w, h| {
        let max = nimbus_core::camera::MAX_IMAGE_SIDE as i64;
        let w = values::int_in(&w, "resolution width", 1, max)? as u32;
        let h = values::int_in(&h, "resolution height", 1, max)? as u32;
        b.resolution = Some(At { value: (w, h), loc });
        Ok(())
    });
    api!("overlays", |b, _loc, list| {
        let a = list.clone().try_cast::<Array>().ok_or_else(|| {
            Error::new(format!("overlays takes an array of names, got {}", values::show(&list)))
        })?;
        let mut out = Vec::new();
        for v in &a {
            let n = values::text(v, "overlay name")?;
            if !nimbus_scene::spec::OVERLAYS.contains(&n.as_str()) {
                return Err(Error::new(format!("unknown overlay '{n}'"))
                    .with_help(format!("overlays: {}", nimbus_scene::spec::OVERLAYS.join(", "))));
            }
            out.push(n);
        }
        b.overlays = Some(out);
        Ok(())
    });
    api!("output", |b, loc, v| {
        let decl = if v.is_string() {
            let p = PathBuf::from(v.to_string());
            let ext = p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
            let format = match ext.as_deref() {
                Some("png") => "png",
                Some("exr") => "exr",
                _ => {
                    return Err(Error::new(format!("output '{}' must end in .png or .exr", p.display()))
                        .with_help("the extension picks the format, e.g. output(\"out/frame_####.png\")"))
                }
            };
            let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            if stem.is_empty() {
                return Err(Error::new(format!("output '{}' has no file name", p.display())));
            }
            check_frame_name(&stem)?;
            let dir = p.parent().map(|d| d.to_path_buf()).filter(|d| !d.as_os_str().is_empty());
            OutputDecl { dir, pattern: Some(stem), format: Some(format.into()), exposure: None }
        } else {
            let m = values::map(&v, "output")?;
            values::only_keys(&m, "output", &["dir", "pattern", "format", "exposure"])?;
            let s = |k: &str| m.get(k).map(|x| values::text(x, &format!("output {k}"))).transpose();
            let format = s("format")?;
            if let Some(f) = &format {
                nimbus_scene::spec::Format::parse(f)?;
            }
            let pattern = s("pattern")?;
            if let Some(p) = &pattern {
                if p.is_empty() || p.contains('/') || p.contains('\\') {
                    return Err(Error::new(format!(
                        "output pattern '{p}' must be a plain file name like frame_####"
                    )));
                }
                let lower = p.to_ascii_lowercase();
                if lower.ends_with(".png") || lower.ends_with(".exr") {
                    return Err(Error::new(format!(
                        "output pattern '{p}' has an extension; `format` adds it"
                    ))
                    .with_help("write the name alone, e.g. #{pattern: \"frame_####\", format: \"png\"}"));
                }
                check_frame_name(p)?;
            }
            let exposure =
                m.get("exposure").map(|x| values::num_in(x, "output exposure", 1e-6, 1e6)).transpose()?;
            OutputDecl { dir: s("dir")?.map(PathBuf::from), pattern, format, exposure }
        };
        b.output = Some(At { value: decl, loc });
        Ok(())
    });

    // --- parameters -------------------------------------------------------------------------------
    {
        let c1 = c.clone();
        engine.register_fn(
            "param",
            move |ctx: NativeCallContext, name: Dynamic, default: Dynamic| -> RhaiResult<Dynamic> {
                let loc = call_site(&ctx, &c1.file);
                let r = crate::params::declare(&c1, &name, &default, loc);
                wrap(&ctx, &c1, r)
            },
        );
    }

    api!("compare", |b, loc, name, vals| {
        let name = values::text(&name, "compare parameter name")?;
        let a = vals.clone().try_cast::<Array>().ok_or_else(|| {
            Error::new(format!("compare takes an array of values, got {}", values::show(&vals)))
        })?;
        if a.len() < 2 || a.len() > 8 {
            return Err(Error::new(format!("compare needs 2 to 8 values, got {}", a.len())));
        }
        let texts: Vec<String> = a
            .iter()
            .map(|v| {
                if let Some(arr) = v.clone().try_cast::<Array>() {
                    arr.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(",")
                } else {
                    v.to_string()
                }
            })
            .collect();
        b.compare = Some(At { value: (name, texts), loc });
        Ok(())
    });

    // --- small maths helpers ------------------------------------------------------------------------
    engine.register_fn("lerp", |a: f64, b: f64, t: f64| a + (b - a) * t);
    engine.register_fn("lerp", |a: Dynamic, b: Dynamic, t: Dynamic| -> RhaiResult<Dynamic> {
        let t = values::num(&t, "lerp t").map_err(|e| e.message)?;
        if a.is_array() {
            let (x, y) = (
                values::vecn(&a, "lerp a", 0).map_err(|e| e.message)?,
                values::vecn(&b, "lerp b", 0).map_err(|e| e.message)?,
            );
            if x.len() != y.len() {
                return Err("lerp of arrays of different lengths".into());
            }
            Ok(Dynamic::from(
                x.iter().zip(&y).map(|(p, q)| Dynamic::from(p + (q - p) * t)).collect::<Array>(),
            ))
        } else {
            let (x, y) = (
                values::num(&a, "lerp a").map_err(|e| e.message)?,
                values::num(&b, "lerp b").map_err(|e| e.message)?,
            );
            Ok(Dynamic::from(x + (y - x) * t))
        }
    });
    engine.register_fn("smoothstep", |e0: Dynamic, e1: Dynamic, x: Dynamic| -> RhaiResult<f64> {
        let f = |d: &Dynamic| values::num(d, "smoothstep argument").map_err(|e| e.message);
        let (e0, e1, x) = (f(&e0)?, f(&e1)?, f(&x)?);
        let t = if e1 == e0 {
            if x < e0 {
                0.0
            } else {
                1.0
            }
        } else {
            ((x - e0) / (e1 - e0)).clamp(0.0, 1.0)
        };
        Ok(t * t * (3.0 - 2.0 * t))
    });
    engine.register_fn("normalize", |v: Dynamic| -> RhaiResult<Array> {
        let v = values::vecn(&v, "normalize argument", 0).map_err(|e| e.message)?;
        let l = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if l == 0.0 {
            return Err("normalize of a zero vector".into());
        }
        Ok(v.iter().map(|x| Dynamic::from(x / l)).collect())
    });
}

pub const DEFAULT_SIGMA_T: f64 = 1.0;
pub const DEFAULT_ALBEDO: f64 = 0.95;
pub const DEFAULT_SUN_DIR: [f64; 3] = [-0.4, 0.5, 0.77];
pub const DEFAULT_SUN_IRRADIANCE: f64 = 3.0;
pub const DEFAULT_AMBIENT: f64 = 0.15;
pub const DEFAULT_FOV: f64 = 40.0;

fn check_fov(f: f64) -> Result<()> {
    if !(f > 0.0 && f < 180.0) {
        return Err(Error::new(format!(
            "camera fov = {f} degrees is out of range; allowed: above 0, below 180 (vertical full angle)"
        )));
    }
    Ok(())
}

fn make_bbox(lo: [f64; 3], hi: [f64; 3]) -> Result<Bbox> {
    let v = |a: [f64; 3]| nimbus_core::Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32);
    Bbox::new(v(lo), v(hi))
}

fn req<'a>(m: &'a Map, k: &str, what: &str) -> Result<&'a Dynamic> {
    m.get(k).ok_or_else(|| Error::new(format!("{what} needs '{k}'")))
}

fn color(d: &Dynamic, what: &str) -> Result<[f64; 3]> {
    let c = values::vec3(d, what)?;
    if c.iter().any(|x| *x < 0.0) {
        return Err(Error::new(format!(
            "{what} {c:?} has a negative component; colours are linear RGB >= 0"
        )));
    }
    // Times a radiance or irradiance of up to 1e9 it must stay far inside f32 (an overflow to
    // +∞ renders as ∞ and NaN pixels).
    if let Some(x) = c.iter().find(|x| **x > MAX_COLOR) {
        return Err(Error::new(format!(
            "{what} component {} is above {}; colours are linear RGB weights",
            values::show_num(*x),
            values::show_num(MAX_COLOR)
        ))
        .with_help("scale the brightness with the irradiance or radiance instead"));
    }
    Ok(c)
}

/// A frame name holds at most one run of `#` (the zero-padded frame number): `f_##_##` was
/// read as one run from the first `#` to the last.
fn check_frame_name(name: &str) -> Result<()> {
    let runs = name.split(|c| c != '#').filter(|r| !r.is_empty()).count();
    if runs > 1 {
        return Err(Error::new(format!(
            "output name '{name}' has {runs} runs of #; the frame number takes one"
        ))
        .with_help("write one run of # for the zero-padded frame number, e.g. frame_####"));
    }
    Ok(())
}

/// Largest colour component (a weight of a light's brightness).
pub const MAX_COLOR: f64 = 1e6;

fn prob_tv(d: &Dynamic, what: &str) -> Result<TimeVal> {
    let tv = TimeVal::from_dynamic(d, what, 1)?;
    if let TimeVal::Const(v) = &tv {
        if !(0.0..=1.0).contains(&v[0]) {
            return Err(Error::new(format!(
                "{what} = {} is out of range; allowed: 0 to 1 (a probability per step)",
                v[0]
            )));
        }
    }
    Ok(tv)
}

fn nonneg_tv(d: &Dynamic, what: &str) -> Result<TimeVal> {
    let tv = TimeVal::from_dynamic(d, what, 1)?;
    if let TimeVal::Const(v) = &tv {
        if v[0] < 0.0 {
            return Err(Error::new(format!("{what} = {} is out of range; allowed: 0 or more", v[0])));
        }
    }
    Ok(tv)
}

fn source(b: &mut Builder, what: &'static str, m: &Dynamic, loc: Location) -> Result<()> {
    let m = values::map(m, what)?;
    let strengths: &[&str] = match what {
        "cloud_source" => &["humidity", "activation", "extinction"],
        _ => &["strength"],
    };
    let mut keys = vec!["center", "radii", "falloff", "reach"];
    keys.extend_from_slice(strengths);
    values::only_keys(&m, what, &keys)?;
    let center = TimeVal::from_dynamic(req(&m, "center", what)?, &format!("{what} center"), 3)?;
    let radii = TimeVal::from_dynamic(req(&m, "radii", what)?, &format!("{what} radii"), 3)?;
    if let TimeVal::Const(r) = &radii {
        if r.iter().any(|x| *x <= 0.0) {
            return Err(Error::new(format!("{what} radii {r:?} must all be above 0")));
        }
    }
    let strength = |k: &str, d: f64| -> Result<TimeVal> {
        match m.get(k) {
            Some(v) => prob_tv(v, &format!("{what} {k}")),
            None => Ok(TimeVal::Const(vec![d])),
        }
    };
    let zero = || TimeVal::Const(vec![0.0]);
    let (p_hum, p_act, p_ext) = match what {
        "humidity_source" => (strength("strength", 0.05)?, zero(), zero()),
        "activation_source" => (zero(), strength("strength", 0.001)?, zero()),
        "extinction_source" => (zero(), zero(), strength("strength", 0.1)?),
        _ => (strength("humidity", 0.05)?, strength("activation", 0.001)?, strength("extinction", 0.1)?),
    };
    let falloff = match m.get("falloff") {
        Some(v) => {
            let f = values::text(v, &format!("{what} falloff"))?;
            if !FALLOFFS.contains(&f.as_str()) {
                return Err(Error::new(format!("unknown falloff '{f}'"))
                    .with_help(format!("falloffs: {}", FALLOFFS.join(", "))));
            }
            f
        }
        None => "exp".into(),
    };
    let reach = m
        .get("reach")
        .map(|v| values::num_in(v, &format!("{what} reach"), 1.0, 100.0))
        .transpose()?
        .unwrap_or(1.25);
    b.sources.push(SourceDecl { what, center, radii, p_hum, p_act, p_ext, falloff, reach, loc });
    Ok(())
}

/// Source falloffs over the normalised ellipsoid distance d = Σ(x−c)²/r² (the automaton's):
/// `exp` e^(−d) (LuckyCloud), `constant` 1, `smooth` (1 − d)², `wyvill` (Dobashi's metaballs);
/// all 0 outside.
pub const FALLOFFS: &[&str] = &["exp", "constant", "smooth", "wyvill"];

fn check_offset_rule_params(p: &Params) -> Result<()> {
    for (k, v) in &p.0 {
        match k.as_str() {
            "t_ext" => {
                nimbus_core::ParamKind::Int { min: 1, max: 255 }
                    .check(v)
                    .map_err(|m| Error::new(format!("rule_offsets parameter 't_ext': {m}")))?;
            }
            "periodic" => {
                nimbus_core::ParamKind::Bool
                    .check(v)
                    .map_err(|m| Error::new(format!("rule_offsets parameter 'periodic': {m}")))?;
            }
            _ => {
                return Err(Error::new(format!("rule_offsets has no parameter '{k}'"))
                    .with_help("its parameters are: t_ext, periodic"))
            }
        }
    }
    Ok(())
}

fn offsets(d: &Dynamic, what: &str) -> Result<Vec<Offset>> {
    let a = d.clone().try_cast::<Array>().ok_or_else(|| {
        Error::new(format!("{what} must be an array of [di, dj, dk] offsets, got {}", values::show(d)))
    })?;
    if a.len() > 125 {
        return Err(Error::new(format!("{what} has {} offsets; at most 125 are allowed", a.len())));
    }
    let mut out: Vec<Offset> = Vec::with_capacity(a.len());
    for (i, o) in a.iter().enumerate() {
        let w = format!("{what}[{i}]");
        let v = o
            .clone()
            .try_cast::<Array>()
            .filter(|v| v.len() == 3)
            .ok_or_else(|| Error::new(format!("{w} must be [di, dj, dk], got {}", values::show(o))))?;
        let mut off = [0i32; 3];
        for (j, x) in v.iter().enumerate() {
            off[j] = values::int_in(x, &w, -8, 8)? as i32;
        }
        if off == [0, 0, 0] {
            return Err(Error::new(format!("{w} is [0, 0, 0]; a cell is not its own neighbour"))
                .with_help("offsets are [di, dj, dk] to a neighbour, each in -8..=8 and not all zero"));
        }
        if out.contains(&off) {
            return Err(Error::new(format!("{w} {off:?} is listed twice"))
                .with_help("list each neighbour offset once"));
        }
        out.push(off);
    }
    Ok(out)
}

fn neighbour_counts(d: &Dynamic) -> Result<Vec<NeighbourCount>> {
    let m = values::map(d, "rule_fn neighbourhoods")?;
    let mut out = Vec::new();
    for var in Var::ALL {
        if let Some(v) = m.get(var.name()) {
            out.push(NeighbourCount {
                var,
                offsets: offsets(v, &format!("rule_fn {} offsets", var.name()))?,
            });
        }
    }
    if out.len() != m.len() {
        let bad: Vec<String> = m
            .keys()
            .filter(|k| !Var::ALL.iter().any(|v| v.name() == k.as_str()))
            .map(|k| k.to_string())
            .collect();
        return Err(Error::new(format!(
            "rule_fn counts neighbours of unknown variable(s) {}",
            bad.join(", ")
        ))
        .with_help("count neighbours of hum, act, cld or ext"));
    }
    if TableRule::entries_for(&out).is_none() {
        return Err(Error::new("rule_fn neighbourhoods are too large to tabulate").with_help(format!(
            "16 × Π(|offsets| + 1) must be at most {}",
            nimbus_scene::spec::MAX_TABLE_RULE_ENTRIES
        )));
    }
    Ok(out)
}

/// Evaluate a scripted rule once per input combination into a truth table.
fn rule_fn(ctx: &NativeCallContext, c: &Ctx, counts: Vec<NeighbourCount>, f: &FnPtr) -> RhaiResult<()> {
    let loc = call_site(ctx, &c.file);
    let Some(n) = TableRule::entries_for(&counts) else {
        return Err(raise(ctx, &c.file, Error::new("rule_fn neighbourhoods are too large to tabulate")));
    };
    let mut table = vec![0u8; n];
    let radix: Vec<usize> = counts.iter().map(|c| c.offsets.len() + 1).collect();
    for (idx, slot) in table.iter_mut().enumerate() {
        let vars = (idx % 16) as u8;
        let mut rest = idx / 16;
        let mut nmap = Map::new();
        for (nc, r) in counts.iter().zip(&radix) {
            nmap.insert(nc.var.name().into(), Dynamic::from((rest % r) as i64));
            rest /= r;
        }
        let bit = |v: Var| vars & v.bit() != 0;
        let out: Dynamic = f.call_within_context(
            ctx,
            (bit(Var::Hum), bit(Var::Act), bit(Var::Cld), bit(Var::Ext), nmap.clone()),
        )?;
        let inputs = || {
            format!(
                "hum={}, act={}, cld={}, ext={}, n={}",
                bit(Var::Hum),
                bit(Var::Act),
                bit(Var::Cld),
                bit(Var::Ext),
                Dynamic::from(nmap.clone())
            )
        };
        let m = out.clone().try_cast::<Map>().ok_or_else(|| {
            raise(
                ctx,
                &c.file,
                Error::new(format!(
                    "rule_fn must return a map like #{{act: true, cld: false}}; for {} it returned {}",
                    inputs(),
                    values::show(&out)
                )),
            )
        })?;
        let mut next = vars;
        for (k, v) in &m {
            let Some(var) = Var::ALL.iter().find(|x| x.name() == k.as_str()) else {
                return Err(raise(
                    ctx,
                    &c.file,
                    Error::new(format!("rule_fn returned unknown variable '{k}'"))
                        .with_help("return hum, act, cld and/or ext"),
                ));
            };
            let b = v.clone().try_cast::<bool>().ok_or_else(|| {
                raise(
                    ctx,
                    &c.file,
                    Error::new(format!(
                        "rule_fn returned {k} = {} for {}; it must be true or false",
                        values::show(v),
                        inputs()
                    )),
                )
            })?;
            next = if b { next | var.bit() } else { next & !var.bit() };
        }
        *slot = next;
    }
    c.lock().rule = Some(RuleSpec::Table { rule: TableRule { counts, table }, origin: Some(loc) });
    Ok(())
}

/// Tabulate a scripted phase function once over cos θ ∈ [−1, 1].
fn phase_fn(ctx: &NativeCallContext, c: &Ctx, f: &FnPtr, n: usize) -> RhaiResult<()> {
    let loc = call_site(ctx, &c.file);
    let values = tabulate_phase(n, |mu| {
        let v: Dynamic = f.call_within_context(ctx, (mu,))?;
        values::num(&v, &format!("phase_fn({mu:.4})")).map_err(|e| raise(ctx, &c.file, e))
    })?;
    let values = values.map_err(|e| raise(ctx, &c.file, e))?;
    c.lock().phase = Some(PhaseSpec::Table { values, origin: Some(loc) });
    Ok(())
}

/// Sample p at n evenly spaced cos θ from −1 to 1, checking every value is finite and >= 0 and
/// the function is not zero everywhere.
pub fn tabulate_phase<E>(
    n: usize,
    mut p: impl FnMut(f64) -> std::result::Result<f64, E>,
) -> std::result::Result<Result<Vec<f64>>, E> {
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let mu = -1.0 + 2.0 * i as f64 / (n - 1) as f64;
        let v = p(mu)?;
        if !(v.is_finite() && v >= 0.0) {
            return Ok(Err(Error::new(format!(
                "the phase function is {v} at cos θ = {mu:.4}; it must be finite and >= 0 everywhere"
            ))));
        }
        // The table is single precision: 1e308 became ∞ and 1e-300 zero there.
        if v != 0.0 && !(1e-30..=1e30).contains(&v) {
            return Ok(Err(Error::new(format!(
                "the phase function is {} at cos θ = {mu:.4}, outside 1e-30 to 1e30 (single precision)",
                values::show_num(v)
            ))
            .with_help("it is normalised after tabulation, so any scale works: divide or multiply it into that range")));
        }
        out.push(v);
    }
    if out.iter().all(|v| *v == 0.0) {
        return Ok(Err(Error::new("the phase function is zero everywhere")));
    }
    Ok(Ok(out))
}

/// An input file or folder named by the script, resolved beside the script; it must exist.
fn input_path(c: &Ctx, p: &Dynamic, what: &str, dir: bool) -> Result<PathBuf> {
    let s = values::text(p, &format!("{what} path"))?;
    let path = PathBuf::from(&s);
    let path = if path.is_absolute() { path } else { c.dir.join(path) };
    let ok = if dir { path.is_dir() } else { path.is_file() };
    if !ok {
        let (want, is) = match std::fs::metadata(&path) {
            Err(_) => (if dir { "folder" } else { "file" }, "does not exist"),
            Ok(m) if m.is_dir() => ("file", "is a folder"),
            Ok(m) if m.is_file() => ("folder", "is a file"),
            Ok(_) => ("file", "is not a regular file (a device, pipe or socket)"),
        };
        return Err(Error::new(format!("{what}: {want} '{}' {is}", path.display()))
            .with_help("paths are relative to the script's folder; check the name"));
    }
    Ok(path)
}
