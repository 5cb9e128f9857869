//! Scene specs (plain data built by scripts or code) and the native pipeline that runs them:
//! plan the passes, advance the automaton with checkpoints, build density, relight when needed,
//! render and write frames atomically. No script engine here (invariant 1).

pub mod engines;
pub mod native;
pub mod pipeline;
pub mod plan;
pub mod sim;
pub mod spec;

pub use spec::SceneSpec;

/// Memory per grid cell a simulated scene needs, for refusing absurd grids before allocating:
/// two automaton states (4 planes + countdown bits), two density steps and the blend, the light
/// volume's three channels and the occupancy (bytes).
pub const BYTES_PER_CELL: f64 = 42.0;

pub const DEFAULT_RULE: &str = "fan2014";
pub const DEFAULT_KERNEL: &str = "gaussian";
pub const DEFAULT_PHASE: &str = "fan2014";
/// `escape` (octaves weighted by the local escape probability): within about 10 % of full
/// multiple scattering on the benchmark scenes, where the paper's `mfs` is 23–69 % too dark.
pub const DEFAULT_LIGHT: &str = "escape";
pub const DEFAULT_RENDERER: &str = "raster";
