//! Light models: per-voxel light precomputed once per change of density, sun or medium, and
//! read by the renderers' eye pass.

use crate::VolumeScene;
use nimbus_core::{Bbox, Dims, Result};

/// Per-voxel light on the density grid's cell centres, normalised to unit sun irradiance and
/// unit sky radiance so colour and intensity changes need no relighting.
///
/// In-scattered radiance toward direction ω at x (per unit σ_s):
///   L_s(x, ω) = E_sun·( p(cos θ)·sun(x) + ms(x) ) + L_sky·sky(x)
/// where cos θ is between −sun_dir (propagation) and ω.
#[derive(Debug, Clone, PartialEq)]
pub struct LightVolume {
    pub dims: Dims,
    pub bbox: Bbox,
    /// Fraction of the sun's beam arriving at the voxel (transmittance, plus Harris's forward gain).
    pub sun: Vec<f32>,
    /// Isotropic multiply-scattered sunlight per unit irradiance (empty when the model has none).
    pub ms: Vec<f32>,
    /// Isotropic in-scattered sky light per unit sky radiance, in [0, 1] (empty: none).
    pub sky: Vec<f32>,
}

/// A light-model plug-in.
pub trait LightModel: Send + Sync + std::fmt::Debug {
    fn name(&self) -> &str;
    /// Compute the light volume for a scene.
    fn compute(&self, scene: &VolumeScene) -> Result<LightVolume>;
}
