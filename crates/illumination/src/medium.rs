//! The medium, the sun and the ambient sky of the conventions, and the scene a light model or
//! renderer works on.

use crate::PhaseFunction;
use glam::Vec3;
use nimbus_core::{Error, Result};
use nimbus_density::{DensityGrid, Occupancy};
use std::sync::Arc;

/// σ_t(x) = sigma_t · density(x); σ_s = albedo · σ_t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Medium {
    /// Extinction per unit density, in world units⁻¹.
    pub sigma_t: f32,
    /// Single-scattering albedo in [0, 1].
    pub albedo: f32,
}

impl Medium {
    pub fn new(sigma_t: f32, albedo: f32) -> Result<Medium> {
        if !(sigma_t.is_finite() && sigma_t >= 0.0) {
            return Err(Error::new(format!("sigma_t = {sigma_t} must be finite and >= 0")));
        }
        if !(0.0..=1.0).contains(&albedo) {
            return Err(Error::new(format!("albedo = {albedo} must lie in [0, 1]")));
        }
        Ok(Medium { sigma_t, albedo })
    }
}

/// Directional sun: `dir` points from the scene toward the sun (light travels along −dir).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sun {
    pub dir: Vec3,
    /// Irradiance on a surface perpendicular to the beam.
    pub irradiance: f32,
    /// Linear RGB tint (1, 1, 1) for the grey conventions.
    pub color: Vec3,
}

impl Sun {
    pub fn new(dir: Vec3, irradiance: f32) -> Result<Sun> {
        if !dir.is_finite() || dir.length_squared() < 1e-12 {
            return Err(Error::new(format!("sun_dir {dir} must be a non-zero finite vector")));
        }
        if !(irradiance.is_finite() && irradiance >= 0.0) {
            return Err(Error::new(format!("sun_irradiance = {irradiance} must be finite and >= 0")));
        }
        Ok(Sun { dir: dir.normalize(), irradiance, color: Vec3::ONE })
    }
}

/// Constant ambient sky radiance arriving from every direction at infinity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sky {
    pub radiance: f32,
    pub color: Vec3,
}

impl Sky {
    pub fn new(radiance: f32) -> Result<Sky> {
        if !(radiance.is_finite() && radiance >= 0.0) {
            return Err(Error::new(format!("ambient = {radiance} must be finite and >= 0")));
        }
        Ok(Sky { radiance, color: Vec3::ONE })
    }
}

/// Everything a light model, renderer or the path tracer needs to know about a volume.
#[derive(Debug, Clone)]
pub struct VolumeScene {
    pub density: Arc<DensityGrid>,
    pub occupancy: Arc<Occupancy>,
    pub medium: Medium,
    pub phase: Arc<dyn PhaseFunction>,
    pub sun: Sun,
    pub sky: Sky,
}
