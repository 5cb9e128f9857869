//! Light models: per-voxel light precomputed once per change of density, sun or medium, and
//! read by the renderers' eye pass.
//!
//! Models (plug-ins by name, see [`light_entries`]): `single` (sun transmittance, exact
//! optical depth), `mfs` (Harris's multiple forward scattering), `octaves` (Wrenninge-style
//! multiple-scattering octaves plus a diffusive, self-occluded sky). [`LightCache`] recomputes
//! only when what the light depends on changes.

mod cache;
pub mod coarse;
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
///
/// **The coarse sky.** A consumer that reads the sky only through a trilinear lookup of its own
/// (the renderers' [lit volume](../../nimbus_render/struct.LitVolume.html)) may ask for it in
/// coarse form with [`LightVolume::defer_fine_sky`] before `compute_into`: when the model's
/// occluded sky runs on the 2× coarser grid (`sky_res` auto or 2), the pass then leaves `sky`
/// and `sky_dir` empty and keeps the coarse field in [`LightVolume::coarse_sky`] instead
/// (no fine sky written: the Table 2 light pass −29–44 %, session 9). Its values are exactly the
/// fine channels' ([`LightVolume::materialise_sky`] fills them); [`LightVolume::sample_sky`]
/// reads either form. With the flag off (the default) nothing changes.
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
    /// The sky in coarse form when the consumer deferred the fine sky
    /// ([`LightVolume::defer_fine_sky`]) and the model computed it coarse (then `sky` and
    /// `sky_dir` are empty); inactive otherwise. Kept between passes (no allocation per pass).
    pub coarse_sky: sky::CoarseSkyField,
    /// The light computed on the 2× coarser grid (a model's `res`, [`coarse`]): with the fine
    /// sky deferred, `sun` and `ms` are held here in coarse form (the fine channels empty).
    pub coarse_light: coarse::CoarseLight,
}

impl LightVolume {
    /// A volume without a directional sky term.
    pub fn new(dims: Dims, bbox: Bbox, sun: Vec<f32>, ms: Vec<f32>, sky: Vec<f32>) -> LightVolume {
        LightVolume {
            dims,
            bbox,
            sun,
            ms,
            sky,
            sky_dir: Default::default(),
            coarse_sky: Default::default(),
            coarse_light: Default::default(),
        }
    }

    /// Opt in (or out) of the coarse sky for the following passes: with `on`, a model whose
    /// occluded sky runs on the coarse grid leaves the fine `sky`/`sky_dir` empty and fills
    /// [`LightVolume::coarse_sky`]; a full-resolution sky (and every other sky term) is written
    /// as before. Only for consumers that read the sky through [`LightVolume::sample_sky`],
    /// the lit volume, or after [`LightVolume::materialise_sky`]. Off by default.
    pub fn defer_fine_sky(&mut self, on: bool) {
        self.coarse_sky.set_defer(on);
    }

    /// Whether the volume has a sky term (fine or coarse).
    pub fn has_sky(&self) -> bool {
        !self.sky.is_empty() || self.coarse_sky.is_active()
    }

    /// Whether the volume has the directional sky term (fine or coarse).
    pub fn has_sky_dir(&self) -> bool {
        !self.sky_dir[0].is_empty() || self.coarse_sky.has_dir()
    }

    /// Whether `sun` (and `ms`) are held in coarse form ([`LightVolume::coarse_light`]).
    pub fn coarse_sun(&self) -> Option<&sky::CoarseSkyField> {
        let f = &self.coarse_light.field;
        f.is_active().then_some(f)
    }

    /// An upper bound (at least 1) of every finite `sun` value, when the model knows one (the
    /// coarse light: the largest coarse value); the lit volume then offsets τ by it instead of
    /// finding the largest value it reads first.
    pub fn sun_bound(&self) -> Option<f32> {
        self.coarse_light.sun_bound()
    }

    /// Whether the volume has the multiply-scattered channel `ms` (fine or coarse).
    pub fn has_ms(&self) -> bool {
        !self.ms.is_empty() || self.coarse_sun().is_some_and(|f| f.channels() == 2)
    }

    /// `sun` at fine cell (i, j, k), from either form (0 for a cell outside the grid).
    pub fn sun_at(&self, i: usize, j: usize, k: usize) -> f32 {
        let d = self.dims;
        if i >= d.nx || j >= d.ny || k >= d.nz {
            return 0.0;
        }
        match self.coarse_sun() {
            Some(f) if f.check(d).is_ok() => f.value(0, i, j, k),
            Some(_) => 0.0,
            None => self.sun.get(d.index(i, j, k)).copied().unwrap_or(0.0),
        }
    }

    /// Fill every fine channel held in coarse form: [`LightVolume::materialise_sky`], and
    /// `sun` and `ms` from [`LightVolume::coarse_light`] (the values a pass with the flag off
    /// writes, bit for bit).
    pub fn materialise(&mut self) -> Result<()> {
        self.materialise_sky()?;
        if let Some(f) = self.coarse_sun() {
            f.check(self.dims)?;
            let (sun, [ms, _, _]) = f.materialise()?;
            self.sun = sun;
            self.ms = ms;
            self.coarse_light.field.deactivate();
        }
        Ok(())
    }

    /// Fill the fine `sky` and `sky_dir` channels from the coarse field, if the sky is held
    /// there (exactly the values the model writes with the flag off, bit for bit), and leave
    /// the field inactive (its buffers are kept for the next pass). Nothing to do otherwise.
    pub fn materialise_sky(&mut self) -> Result<()> {
        if !self.coarse_sky.is_active() {
            return Ok(());
        }
        self.coarse_sky.check(self.dims)?;
        let (sky, dir) = self.coarse_sky.materialise()?;
        self.sky = sky;
        self.sky_dir = dir;
        self.coarse_sky.deactivate();
        Ok(())
    }

    /// Sun term at p, interpolating the optical depth −ln sun between cell centres (exact
    /// along a ray through uniform cloud, where the transmittance itself is convex).
    pub fn sample_sun(&self, p: glam::Vec3) -> f32 {
        if let Some(f) = self.coarse_sun() {
            if f.check(self.dims).is_err() {
                return 0.0;
            }
            let at = |i, j, k| f.value(0, i, j, k);
            return self.sample_cells(p, |s| -(s.max(1e-30)).ln(), |t| (-t).exp(), at);
        }
        self.sample_with(&self.sun, p, |s| -(s.max(1e-30)).ln(), |t| (-t).exp())
    }

    /// Sky term at p for a view ray travelling along `d` (from the eye into the scene, so the
    /// scattered light propagates along −d), with the phase function's mean cosine `g`.
    /// Reads the coarse field when the sky is held there (the same value as from the
    /// materialised channels).
    pub fn sample_sky(&self, p: glam::Vec3, d: glam::Vec3, g: f32) -> f32 {
        let c = &self.coarse_sky;
        if c.is_active() {
            if c.check(self.dims).is_err() {
                return 0.0;
            }
            let at = |ch: usize| self.sample_cells(p, |x| x, |x| x, |i, j, k| c.value(ch, i, j, k));
            let iso = at(0);
            if !c.has_dir() {
                return iso;
            }
            let a = glam::Vec3::new(at(1), at(2), at(3));
            return (iso + g * a.dot(d)).max(0.0);
        }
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
        if channel.len() != self.dims.cells() {
            return 0.0;
        }
        let d = self.dims;
        self.sample_cells(p, to, from, |i, j, k| channel[d.index(i, j, k)])
    }

    /// Trilinear sample at a world point of the field `at` gives per cell (see
    /// [`LightVolume::sample`]), interpolating `to` of it and returning `from` of the result.
    fn sample_cells(
        &self,
        p: glam::Vec3,
        to: impl Fn(f32) -> f32,
        from: impl Fn(f32) -> f32,
        at: impl Fn(usize, usize, usize) -> f32,
    ) -> f32 {
        let d = self.dims;
        if !self.bbox.contains(p) {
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
        let v = |i, j, k| to(at(i, j, k));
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
