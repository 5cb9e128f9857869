//! Light models: per-voxel light precomputed once per change of density, sun or medium, and
//! read by the renderers' eye pass.
//!
//! Models (plug-ins by name, see [`light_entries`]): `single` (sun transmittance, exact
//! optical depth), `mfs` (Harris's multiple forward scattering), `octaves` (Wrenninge-style
//! multiple-scattering octaves plus a diffusive, self-occluded sky). [`LightCache`] recomputes
//! only when what the light depends on changes.

mod cache;
pub mod lattice;
pub mod march;
pub mod mc;
mod models;
pub mod sky;
pub mod sweep;

pub mod bench;

pub use bench::run_bench;
pub use cache::{density_fingerprint, LightCache};
pub use models::{light_entries, Integrator, Mfs, MfsForm, Octaves, Single, SkyTerm};

use crate::VolumeScene;
use nimbus_core::{Bbox, Dims, Result};

/// Per-voxel light on the density grid's cell centres, normalised to unit sun irradiance and
/// unit sky radiance so colour and intensity changes need no relighting.
///
/// In-scattered radiance toward direction ω at x (per unit σ_s):
///   L_s(x, ω) = E_sun·( p(cos θ)·sun(x) + ms(x) ) + L_sky·sky(x)
/// where cos θ is between −sun_dir (propagation) and ω.
///
/// Values are meaningful on the cells of occupied bricks (occupancy majorant > 0), which hold
/// every cell a trilinear lookup at a point of non-zero density touches (the occupancy is
/// dilated by one cell). Cells of empty bricks carry no scattering and hold 0 in every channel.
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

/// Visit the flat index of every cell of an occupied brick, in memory order.
pub fn for_each_occupied(scene: &VolumeScene, mut f: impl FnMut(usize)) {
    let d = scene.density.dims;
    let occ = &scene.occupancy;
    let b = occ.brick;
    for k in 0..d.nz {
        for j in 0..d.ny {
            for bi in 0..occ.bdims.nx {
                if occ.max[occ.bdims.index(bi, j / b, k / b)] > 0.0 {
                    let row = d.index(0, j, k);
                    for i in bi * b..((bi + 1) * b).min(d.nx) {
                        f(row + i);
                    }
                }
            }
        }
    }
}

/// Number of cells in occupied bricks.
pub fn occupied_cells(scene: &VolumeScene) -> usize {
    let mut n = 0;
    for_each_occupied(scene, |_| n += 1);
    n
}
