//! The scene spec: plain data describing one render job, built by a script (or by code) and run
//! by the pipeline ([`crate::pipeline::run`]). Everything that varies over time is already sampled —
//! forcing once per automaton step, sun and camera once per frame — so no interpreter is ever
//! called while the engines run (invariant 2).

use nimbus_core::{Bbox, Camera, Dims, Error, Location, Params, Result};
use std::path::PathBuf;

/// A plug-in chosen by name, with the parameters the user gave and where they gave them.
#[derive(Debug, Clone, PartialEq)]
pub struct PluginRef {
    pub name: String,
    pub params: Params,
    /// Where the script chose it, for errors raised later.
    pub origin: Option<Location>,
}

impl PluginRef {
    pub fn new(name: &str) -> PluginRef {
        PluginRef { name: name.into(), params: Params::new(), origin: None }
    }
    pub fn with_params(name: &str, params: Params) -> PluginRef {
        PluginRef { name: name.into(), params, origin: None }
    }
    /// Attach the script location to an error raised while creating this plug-in.
    pub fn locate(&self, e: Error) -> Error {
        match (&self.origin, &e.location) {
            (Some(l), None) => e.at(l.clone()),
            _ => e,
        }
    }
}

/// One of the automaton's boolean variables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Var {
    Hum,
    Act,
    Cld,
    Ext,
}

impl Var {
    pub const ALL: [Var; 4] = [Var::Hum, Var::Act, Var::Cld, Var::Ext];
    pub fn name(self) -> &'static str {
        match self {
            Var::Hum => "hum",
            Var::Act => "act",
            Var::Cld => "cld",
            Var::Ext => "ext",
        }
    }
    pub fn bit(self) -> u8 {
        1 << (self as u8)
    }
}

/// A neighbour offset (di, dj, dk) in cells.
pub type Offset = [i32; 3];

/// A transition rule defined by a truth table: the next (hum, act, cld, ext) of a cell as a
/// function of its own four variables and of counts of set neighbours over offset sets.
///
/// The table is indexed by `vars + 16·(c_0 + (|S_0|+1)·(c_1 + (|S_1|+1)·…))` where `vars` packs the
/// cell's variables as [`Var::bit`] and `c_i` counts neighbours in `counts[i].offsets` whose
/// `counts[i].var` is 1; each entry packs the next variables the same way.
#[derive(Debug, Clone, PartialEq)]
pub struct TableRule {
    pub counts: Vec<NeighbourCount>,
    pub table: Vec<u8>,
}

/// One counted neighbourhood of a [`TableRule`].
#[derive(Debug, Clone, PartialEq)]
pub struct NeighbourCount {
    pub var: Var,
    pub offsets: Vec<Offset>,
}

/// Largest truth table a scripted rule may build (entries).
pub const MAX_TABLE_RULE_ENTRIES: usize = 1 << 16;

impl TableRule {
    /// Entries the table needs for these neighbourhoods (None if over the limit).
    pub fn entries_for(counts: &[NeighbourCount]) -> Option<usize> {
        let mut n = 16usize;
        for c in counts {
            n = n.checked_mul(c.offsets.len() + 1)?;
            if n > MAX_TABLE_RULE_ENTRIES {
                return None;
            }
        }
        Some(n)
    }

    /// Table index of a cell's variables and neighbour counts.
    pub fn index(&self, vars: u8, counts: &[usize]) -> usize {
        let mut idx = 0usize;
        let mut stride = 16usize;
        for (c, nc) in counts.iter().zip(&self.counts) {
            idx += c * stride;
            stride *= nc.offsets.len() + 1;
        }
        vars as usize + idx
    }

    /// Next variables of a cell (the reference semantics the compiled kernel must reproduce).
    pub fn next(&self, vars: u8, counts: &[usize]) -> u8 {
        self.table[self.index(vars, counts)]
    }
}

/// The transition rule of a simulated scene.
#[derive(Debug, Clone, PartialEq)]
pub enum RuleSpec {
    /// A registered rule plug-in (native or script) by name.
    Named(PluginRef),
    /// Data-defined rule: f_act and f_ext as ORs over offset lists, with the paper's rules 1–3, 7–8.
    Offsets { act: Vec<Offset>, ext: Vec<Offset>, params: Params, origin: Option<Location> },
    /// A scripted rule tabulated once per input combination.
    Table { rule: TableRule, origin: Option<Location> },
}

/// Initial automaton state (paper §2.3): random hum/act with these probabilities, act only
/// where hum, cld = 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitSpec {
    pub p_hum: f64,
    pub p_act: f64,
}

impl Default for InitSpec {
    fn default() -> Self {
        InitSpec { p_hum: 0.0, p_act: 0.0 }
    }
}

/// An ellipsoid source at one automaton step, in world units (Dobashi 2000): inside it supply is
/// `p_hum·s`, `p_act·s`, and extinction `p_ext·(1 − s)` out to `reach` × the radii, with s the
/// falloff of the normalised distance d = Σ(x−c)²/r².
#[derive(Debug, Clone, PartialEq)]
pub struct SourceSample {
    pub center: [f64; 3],
    pub radii: [f64; 3],
    pub p_hum: f64,
    pub p_act: f64,
    pub p_ext: f64,
    /// `exp` e^(−d), `constant`, `smooth` (1 − d)², or `wyvill` (the automaton's falloffs).
    pub falloff: String,
    pub reach: f64,
}

/// The forcing at one automaton step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepForcing {
    pub sources: Vec<SourceSample>,
    /// Uniform p_ext everywhere (erodes stray cloud; dissipates a scene when raised).
    pub background_ext: f64,
    /// Wind: horizontal unit direction and speed in world units per second of scene time.
    pub wind_dir: [f64; 2],
    pub wind_speed: f64,
}

/// Forcing sampled once per automaton step, plus the shape of the wind over height.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ForcingSchedule {
    /// `steps[s]` is the forcing applied by the step that produces state s + 1.
    pub steps: Vec<StepForcing>,
    /// Wind speed multiplier per grid layer k (`nz` values; empty = 1 everywhere).
    pub wind_profile: Vec<f64>,
    /// `seed`: p_ext seeds the ext wave (Dobashi 1998 / Fan 2014); `remove`: it removes cloud
    /// directly (Dobashi 2000).
    pub ext_mode: String,
    /// Supply hum/act every this many steps (extinction acts every step).
    pub supply_interval: u32,
}

impl ForcingSchedule {
    pub fn is_empty(&self) -> bool {
        self.steps.iter().all(|s| !s.is_stochastic() && s.wind_speed == 0.0)
    }
    pub fn has_extinction(&self) -> bool {
        self.steps.iter().any(|s| s.background_ext > 0.0 || s.sources.iter().any(|x| x.p_ext > 0.0))
    }
    pub fn has_wind(&self) -> bool {
        self.steps.iter().any(|s| s.wind_speed != 0.0)
    }
    pub fn is_stochastic(&self) -> bool {
        self.steps.iter().any(|s| s.is_stochastic())
    }
}

impl StepForcing {
    pub fn is_stochastic(&self) -> bool {
        self.background_ext > 0.0
            || self.sources.iter().any(|s| s.p_hum > 0.0 || s.p_act > 0.0 || s.p_ext > 0.0)
    }
}

/// A simulated scene: the automaton and its forcing.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSpec {
    pub dims: Dims,
    pub rule: RuleSpec,
    pub init: InitSpec,
    /// Automaton steps per second of scene time.
    pub rate: f64,
    /// Steps simulated before frame 0 (spin-up, so the first frame already shows cloud).
    pub warmup: u64,
    pub forcing: ForcingSchedule,
    /// Periodic instead of the paper's removed-term boundary.
    pub periodic: bool,
}

/// Where the density comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum DensitySource {
    Simulate(Box<SimSpec>),
    /// An imported `.vol` / `.npy` volume; `bbox` replaces the `.vol` header's box (the scene's
    /// box, or `[0, n]` per axis, for `.npy`).
    Volume {
        path: PathBuf,
        bbox: Option<Bbox>,
    },
    /// A saved automaton state folder (`nimbus simulate --save-state`), held static.
    State {
        dir: PathBuf,
    },
}

/// The phase function.
#[derive(Debug, Clone, PartialEq)]
pub enum PhaseSpec {
    Named(PluginRef),
    /// p(cos θ) sampled at `values.len()` evenly spaced cos θ from −1 to 1 (tabulated once).
    Table {
        values: Vec<f64>,
        origin: Option<Location>,
    },
}

/// The sun at one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SunSample {
    /// Unit vector toward the sun.
    pub dir: [f64; 3],
    pub irradiance: f64,
    pub color: [f64; 3],
}

/// Output image formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Png,
    Exr,
    Both,
}

impl Format {
    pub fn parse(s: &str) -> Result<Format> {
        match s {
            "png" => Ok(Format::Png),
            "exr" => Ok(Format::Exr),
            "both" => Ok(Format::Both),
            _ => Err(Error::new(format!("'{s}' is not an output format")).with_help("use png, exr or both")),
        }
    }
    pub fn extensions(self) -> &'static [&'static str] {
        match self {
            Format::Png => &["png"],
            Format::Exr => &["exr"],
            Format::Both => &["png", "exr"],
        }
    }
}

/// Where frames go: `dir/pattern.ext`, the run of `#` in the pattern replaced by the
/// zero-padded frame number. A pattern without `#` names a single file (one-frame scenes).
#[derive(Debug, Clone, PartialEq)]
pub struct OutputSpec {
    pub dir: PathBuf,
    pub pattern: String,
    pub format: Format,
    /// Exposure multiplier applied before the tone curve (PNG only).
    pub exposure: f64,
}

impl OutputSpec {
    /// Path of frame `f` in format extension `ext`.
    pub fn frame_path(&self, f: u32, ext: &str) -> PathBuf {
        let p = &self.pattern;
        let name = match (p.find('#'), p.rfind('#')) {
            (Some(a), Some(b)) => format!("{}{:0width$}{}", &p[..a], f, &p[b + 1..], width = b + 1 - a),
            _ => p.clone(),
        };
        self.dir.join(format!("{name}.{ext}"))
    }
    /// Every file frame `f` produces.
    pub fn frame_files(&self, f: u32) -> Vec<PathBuf> {
        self.format.extensions().iter().map(|e| self.frame_path(f, e)).collect()
    }
}

/// The camera of every frame.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraSpec {
    Fixed(Camera),
    /// Keyframes (scene time, camera) interpolated with Catmull-Rom.
    Keys(Vec<(f64, Camera)>),
    /// Sampled per frame already (orbits, script functions of time).
    PerFrame(Vec<Camera>),
}

/// What camera rays see behind the cloud: the conventions' constant ambient sky (default, the
/// only background the path tracer renders), or a display gradient with a sun disc, and an
/// optional ground plane that receives the cloud's shadow.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BackgroundSpec {
    /// (zenith RGB, horizon RGB, sun disc radius in degrees, sun disc radiance).
    pub gradient: Option<([f64; 3], [f64; 3], f64, f64)>,
    /// (height z, albedo RGB).
    pub ground: Option<(f64, [f64; 3])>,
}

/// When a simulated scene whose frames blend between automaton steps is relit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Relight {
    /// `step` when the sun is the same in every frame of the run, `frame` otherwise.
    #[default]
    Auto,
    /// Light each automaton step's density once and let frames blend the two lit volumes with α,
    /// as Harris (2001) amortises lighting: one light pass per step instead of one per frame.
    /// Light is not linear in density, so between steps this approximates `frame` (equal on steps).
    Step,
    /// Light the blended density of every frame: exact per frame, one light pass per frame.
    Frame,
}

impl Relight {
    pub fn parse(s: &str) -> Option<Relight> {
        match s {
            "auto" => Some(Relight::Auto),
            "step" => Some(Relight::Step),
            "frame" => Some(Relight::Frame),
            _ => None,
        }
    }
}

/// A complete render job.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSpec {
    /// Script file it came from (for messages).
    pub name: String,
    pub seed: u64,
    /// World box of the grid (imported `.vol` volumes carry their own).
    pub bbox: Bbox,
    pub source: DensitySource,
    /// Frames per second of scene time, and how many frames.
    pub fps: f64,
    pub frame_count: u32,
    pub kernel: PluginRef,
    /// Temporal blending between automaton steps (ρ = (1−α)·q_n + α·q_{n+1}).
    pub blend: bool,
    /// Cells in their extinction countdown fade linearly instead of vanishing at once.
    pub fade: bool,
    /// When the light is recomputed while frames blend between automaton steps.
    pub relight: Relight,
    pub phase: PhaseSpec,
    pub light: PluginRef,
    pub sigma_t: f64,
    pub albedo: f64,
    /// Sun per frame (one entry: static).
    pub sun: Vec<SunSample>,
    pub ambient: f64,
    pub ambient_color: [f64; 3],
    pub background: BackgroundSpec,
    pub camera: CameraSpec,
    pub renderer: PluginRef,
    pub preset: String,
    pub width: u32,
    pub height: u32,
    pub overlays: Vec<String>,
    pub output: OutputSpec,
    /// Files the scene reads (the sandbox allows these and only these).
    pub inputs: Vec<PathBuf>,
    /// Side-by-side comparison: `(label, scene)` of every panel after this one (which is the first,
    /// labelled `label`); frames are the panels' images placed left to right.
    pub label: String,
    pub panels: Vec<(String, SceneSpec)>,
}

/// Overlays the output stage can draw: `frame`, `time`, `step`, `timings` (text lines), `sun` and
/// `wind` gizmos, the grid's `bbox`, and a top view of the camera `path`.
pub const OVERLAYS: &[&str] = &["frame", "time", "step", "timings", "sun", "wind", "bbox", "path"];

/// Presets every renderer maps to its knobs.
pub const PRESETS: &[&str] = &["preview", "default", "final"];

impl SceneSpec {
    /// Apply `f` to this scene and every comparison panel.
    pub fn each_panel_mut(&mut self, f: &mut dyn FnMut(&mut SceneSpec)) {
        f(self);
        for (_, p) in &mut self.panels {
            f(p);
        }
    }

    /// Scene time of frame `f`, in seconds.
    pub fn frame_time(&self, f: u32) -> f64 {
        f as f64 / self.fps
    }

    /// The automaton step before frame `f` and the blend weight α toward the next one.
    pub fn frame_step(&self, f: u32) -> (u64, f64) {
        match &self.source {
            DensitySource::Simulate(s) => {
                // f·rate first, then one division: a frame that falls on a step gets exactly that
                // step (frame_time(f)·rate rounds twice and can land just below it).
                let x = f as f64 * s.rate / self.fps;
                let n = x.floor();
                (s.warmup + n as u64, if self.blend { x - n } else { 0.0 })
            }
            _ => (0, 0.0),
        }
    }

    /// Whether frames are lit per automaton step (lit volumes blended per frame) rather than per
    /// frame: a simulated, blending scene rendered from a light volume, with `relight` `step`, or
    /// `auto` and the same sun in every frame of the scene (a moving sun would relight both steps
    /// per frame). Decided over the whole scene, so a frame range renders as in a full run.
    pub fn lights_per_step(&self) -> bool {
        if self.sim().is_none() || !self.blend || self.renderer.name == "path" {
            return false;
        }
        match self.relight {
            Relight::Frame => false,
            Relight::Step => true,
            Relight::Auto => self.sun.windows(2).all(|w| w[0] == w[1]),
        }
    }

    /// Steps the automaton must reach to render frames up to `last` (inclusive).
    pub fn steps_needed(&self, last: u32) -> u64 {
        let (s, a) = self.frame_step(last);
        if a > 0.0 {
            s + 1
        } else {
            s
        }
    }

    /// Sun at frame `f` (the last entry holds for later frames).
    pub fn sun_at(&self, f: u32) -> SunSample {
        self.sun[(f as usize).min(self.sun.len() - 1)]
    }

    pub fn is_static_sun(&self) -> bool {
        self.sun.windows(2).all(|w| w[0] == w[1])
    }

    pub fn sim(&self) -> Option<&SimSpec> {
        match &self.source {
            DensitySource::Simulate(s) => Some(s),
            _ => None,
        }
    }

    /// Grid dimensions of the density (None for a `.vol` until its header is read).
    pub fn dims(&self) -> Option<Dims> {
        self.sim().map(|s| s.dims)
    }
}

impl From<PluginRef> for PhaseSpec {
    fn from(p: PluginRef) -> Self {
        PhaseSpec::Named(p)
    }
}

impl From<PluginRef> for RuleSpec {
    fn from(p: PluginRef) -> Self {
        RuleSpec::Named(p)
    }
}
