//! Illumination (paper §3, Harris 2001–2003): phase functions, the sun and sky, light models
//! that precompute per-voxel light for the renderers, and the reference path tracer.

pub mod light;
pub mod medium;
pub mod path;
pub mod phase;

pub use light::{LightModel, LightVolume};
pub use medium::{Medium, Sky, Sun, VolumeScene};
pub use path::{PathImage, PathMode, PathStats, PathTracer};
pub use phase::PhaseFunction;
