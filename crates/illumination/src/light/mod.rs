//! Light models: per-voxel light precomputed once per change of density, sun or medium, and
//! read by the renderers' eye pass.
//!
//! Models (plug-ins by name, see [`light_entries`]): `single` (sun transmittance, exact
//! optical depth), `mfs` (Harris's multiple forward scattering), `octaves` (Wrenninge-style
//! multiple-scattering octaves plus a diffusive, self-occluded sky). [`LightCache`] recomputes
//! only when what the light depends on changes.

mod cache;
pub mod escape;
pub mod lattice;
pub mod march;
pub mod mc;
mod models;
pub mod sky;
pub mod skyaxis;
pub mod sweep;

pub mod bench;

pub use bench::run_bench;
pub use cache::{density_fingerprint, LightCache};
pub use escape::Escape;
pub use models::{light_entries, Integrator, Mfs, MfsForm, Octaves, Single, SkyTerm};

use crate::VolumeScene;
use nimbus_core::{Bbox, Dims, Result};
use nimbus_density::Occupancy;

/// Per-voxel light on the density grid's cell centres, normalised to unit sun irradiance and
/// unit sky radiance so colour and intensity changes need no relighting.
///
/// In-scattered radiance toward direction ω at x (per unit σ_s):
///   L_s(x, ω) = E_sun·( p(cos θ)·sun(x) + ms(x) ) + L_sky·( sky(x) − ḡ·sky_dir(x)·ω )
/// where cos θ is between −sun_dir (propagation) and ω, and ḡ is the phase function's mean
/// cosine (the sky term is exact to first order in the directions the sky is seen from: with
/// V(ω_s) ≈ sky + sky_dir·ω_s, ∫ p(−ω_s·ω) V(ω_s) dω_s = sky − ḡ·sky_dir·ω for any phase).
/// `sky_dir` is empty when the model has no directional sky; then the term is sky(x) alone.
///
/// Measured on the Mitsuba check (`tests/light_calibrate.rs`): the directional term takes the
/// single-scattering image error from 8 % to 2 %, and interpolating the optical depth
/// −ln sun(x) (then exponentiating) instead of sun(x) itself removes another 4 % of bias at
/// sharp lit edges — see [`LightVolume::sample_sun`].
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
    /// First-order (directional) part of the sky visibility, x, y, z components (all three
    /// empty: none). Scaled so sky − |ḡ|·|sky_dir| ≥ 0: the sky term is never negative.
    pub sky_dir: [Vec<f32>; 3],
}

impl LightVolume {
    /// A volume without a directional sky term.
    pub fn new(dims: Dims, bbox: Bbox, sun: Vec<f32>, ms: Vec<f32>, sky: Vec<f32>) -> LightVolume {
        LightVolume { dims, bbox, sun, ms, sky, sky_dir: Default::default() }
    }

    /// Sun term at p, interpolating the optical depth −ln sun between cell centres (exact
    /// along a ray through uniform cloud, where the transmittance itself is convex).
    pub fn sample_sun(&self, p: glam::Vec3) -> f32 {
        self.sample_with(&self.sun, p, |s| -(s.max(1e-30)).ln(), |t| (-t).exp())
    }

    /// Sky term at p for a view ray travelling along `d` (from the eye into the scene, so the
    /// scattered light propagates along −d), with the phase function's mean cosine `g`.
    pub fn sample_sky(&self, p: glam::Vec3, d: glam::Vec3, g: f32) -> f32 {
        let iso = self.sample(&self.sky, p);
        if self.sky_dir[0].is_empty() {
            return iso;
        }
        let a = glam::Vec3::new(
            self.sample(&self.sky_dir[0], p),
            self.sample(&self.sky_dir[1], p),
            self.sample(&self.sky_dir[2], p),
        );
        (iso + g * a.dot(d)).max(0.0)
    }

    fn sample_with(
        &self,
        channel: &[f32],
        p: glam::Vec3,
        to: impl Fn(f32) -> f32,
        from: impl Fn(f32) -> f32,
    ) -> f32 {
        let d = self.dims;
        if channel.len() != d.cells() || !self.bbox.contains(p) {
            return 0.0;
        }
        let c = (p - self.bbox.min) / self.bbox.cell_size(d) - glam::Vec3::splat(0.5);
        let max = glam::Vec3::new((d.nx - 1) as f32, (d.ny - 1) as f32, (d.nz - 1) as f32);
        let c = c.clamp(glam::Vec3::ZERO, max);
        let i0 = (c.x as usize).min(d.nx.saturating_sub(2));
        let j0 = (c.y as usize).min(d.ny.saturating_sub(2));
        let k0 = (c.z as usize).min(d.nz.saturating_sub(2));
        let (fx, fy, fz) = (c.x - i0 as f32, c.y - j0 as f32, c.z - k0 as f32);
        let (i1, j1, k1) = ((i0 + 1).min(d.nx - 1), (j0 + 1).min(d.ny - 1), (k0 + 1).min(d.nz - 1));
        let v = |i, j, k| to(channel[d.index(i, j, k)]);
        let lerp = |a: f32, b: f32, t: f32| a + t * (b - a);
        let y0 = lerp(lerp(v(i0, j0, k0), v(i1, j0, k0), fx), lerp(v(i0, j1, k0), v(i1, j1, k0), fx), fy);
        let y1 = lerp(lerp(v(i0, j0, k1), v(i1, j0, k1), fx), lerp(v(i0, j1, k1), v(i1, j1, k1), fx), fy);
        from(lerp(y0, y1, fz))
    }

    /// Trilinear sample of one of this volume's channels at a world point, by the density
    /// conventions: cell-centred, clamped in the outer half cell, zero outside the box (and
    /// zero for an empty channel).
    pub fn sample(&self, channel: &[f32], p: glam::Vec3) -> f32 {
        self.sample_with(channel, p, |x| x, |x| x)
    }
}

/// A light-model plug-in.
pub trait LightModel: Send + Sync + std::fmt::Debug {
    fn name(&self) -> &str;
    /// Compute into `out`, reusing its buffers (no allocation, no page faults). `out` holds
    /// an earlier result of this model, or anything if `stale` is None; `stale` is the
    /// occupancy of that earlier scene (cells of bricks it marks empty are known to be zero).
    fn compute_into(
        &self,
        scene: &VolumeScene,
        out: &mut LightVolume,
        stale: Option<&Occupancy>,
    ) -> Result<()>;

    /// Compute the light volume for a scene into fresh buffers (equals [`Self::compute_into`]).
    fn compute(&self, scene: &VolumeScene) -> Result<LightVolume> {
        let d = &scene.density;
        let mut v = LightVolume::new(d.dims, d.bbox, Vec::new(), Vec::new(), Vec::new());
        self.compute_into(scene, &mut v, None)?;
        Ok(v)
    }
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
