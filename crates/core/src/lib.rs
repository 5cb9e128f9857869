//! Shared vocabulary of nimbus: errors with locations, checked plug-in parameters, grid
//! dimensions and bounding boxes, packed bit planes, the counter-based RNG, the pinhole camera
//! of the conventions, the linear image, `.npy` files and atomic writes.
//!
//! Nothing here depends on a script engine or a command-line parser (ARCHITECTURE.md, invariant 1).

pub mod bitgrid;
pub mod camera;
pub mod cputime;
pub mod error;
pub mod fsio;
pub mod geom;
pub mod image;
pub mod npy;
pub mod params;
pub mod rng;

pub use bitgrid::BitGrid;
pub use camera::Camera;
pub use error::{Error, Location, Result};
pub use geom::{Bbox, Dims};
pub use image::Image;
pub use params::{Catalog, Entry, ParamKind, ParamSpec, Params, PluginInfo, PluginKind, Resolved, Value};

pub use glam::{Vec2, Vec3};
