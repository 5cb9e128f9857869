//! Continuous density from the automaton (paper §2.3, Dobashi 2000): smoothing kernels, temporal
//! blending, occupancy bricks for empty-space skipping, and volume files.

pub mod bench;
pub mod blend;
pub mod blend_into;
pub mod builder;
pub mod grid;
pub mod kernel;
pub mod occupancy;
pub mod smooth;
pub mod volume;

pub use blend::{blend, blend_steps, tent_weights};
pub use blend_into::{blend_into, Blender};
pub use builder::{smooth, DensityBuilder, UpdateStats};
pub use grid::DensityGrid;
pub use kernel::{kernel_entries, Boundary, KernelSpec};
pub use occupancy::Occupancy;
pub use smooth::{Fade, Source};
