//! Continuous density from the automaton (paper §2.3, Dobashi 2000): smoothing kernels, temporal
//! blending, occupancy bricks for empty-space skipping, and volume files.

pub mod grid;
pub mod occupancy;

pub use grid::DensityGrid;
pub use occupancy::Occupancy;
