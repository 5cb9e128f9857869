//! Caching light volumes: recompute only when what the light depends on changes.
//!
//! A light volume is normalised to unit sun irradiance and unit sky radiance, so it depends on
//! the density, the sun's direction, the medium (σ_t, albedo), the phase function and the
//! occupancy — not on the sun's or sky's intensity or colour. The density is identified by a
//! version counter the caller bumps on every change (O(1) per frame), or by
//! [`density_fingerprint`] (a hash of every value, ≈ memory speed) for callers without one.
//! A recompute visits only occupied bricks (every model skips empty space); cells of bricks
//! that became empty are zero in the new volume, exactly as in a fresh computation.

use super::{LightModel, LightVolume};
use crate::VolumeScene;
use nimbus_core::rng::mix64;
use nimbus_core::Result;
use nimbus_density::DensityGrid;
use std::sync::Arc;

/// Everything a light volume depends on besides the density values.
#[derive(Debug, Clone, PartialEq)]
struct Key {
    density: u64,
    grid: (nimbus_core::Dims, [u32; 6]),
    sun_dir: [u32; 3],
    medium: [u32; 2],
    phase: u64,
    occupancy: u64,
}

fn bits(v: glam::Vec3) -> [u32; 3] {
    [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()]
}

fn phase_fingerprint(scene: &VolumeScene) -> u64 {
    let p = &scene.phase;
    let mut h = mix64(p.name().len() as u64);
    for b in p.name().bytes() {
        h = mix64(h ^ b as u64);
    }
    for c in [-1.0f32, -0.5, 0.0, 0.5, 0.9, 0.99, 1.0] {
        h = mix64(h ^ p.eval(c).to_bits() as u64);
    }
    mix64(h ^ p.mean_cosine().to_bits() as u64 ^ ((p.forward().to_bits() as u64) << 32))
}

fn occupancy_fingerprint(scene: &VolumeScene) -> u64 {
    let o = &scene.occupancy;
    let mut h = mix64(o.brick as u64);
    for m in &o.max {
        h = mix64(h ^ m.to_bits() as u64);
    }
    h
}

/// A hash of a density grid's size, box and every value.
pub fn density_fingerprint(grid: &DensityGrid) -> u64 {
    let mut h = mix64(grid.dims.cells() as u64);
    // Four independent lanes keep the multiply chains short.
    let mut lanes = [h, h ^ 1, h ^ 2, h ^ 3];
    for chunk in grid.data.chunks(4) {
        for (l, v) in lanes.iter_mut().zip(chunk) {
            *l = mix64(*l ^ v.to_bits() as u64);
        }
    }
    for l in lanes {
        h = mix64(h ^ l);
    }
    h
}

/// A light model with its last result.
#[derive(Debug, Clone)]
pub struct LightCache {
    model: Arc<dyn LightModel>,
    key: Option<Key>,
    volume: Option<Arc<LightVolume>>,
    /// Occupancy of the scene `volume` was computed for.
    occupancy: Option<Arc<nimbus_density::Occupancy>>,
    computes: u64,
}

impl LightCache {
    pub fn new(model: Arc<dyn LightModel>) -> LightCache {
        LightCache { model, key: None, volume: None, occupancy: None, computes: 0 }
    }

    pub fn model(&self) -> &Arc<dyn LightModel> {
        &self.model
    }

    /// The light volume for `scene`, whose density is identified by `density_version` (bump it
    /// whenever the density changes). Recomputes only if something the light depends on changed,
    /// into the previous volume's buffers if the caller has dropped its handle to it.
    pub fn update(&mut self, scene: &VolumeScene, density_version: u64) -> Result<Arc<LightVolume>> {
        let b = scene.density.bbox;
        let key = Key {
            density: density_version,
            grid: (
                scene.density.dims,
                [b.min.x, b.min.y, b.min.z, b.max.x, b.max.y, b.max.z].map(f32::to_bits),
            ),
            sun_dir: bits(scene.sun.dir),
            medium: [scene.medium.sigma_t.to_bits(), scene.medium.albedo.to_bits()],
            phase: phase_fingerprint(scene),
            occupancy: scene.occupancy.max.len() as u64 ^ ((scene.occupancy.brick as u64) << 40),
        };
        if let (Some(k), Some(v)) = (&self.key, &self.volume) {
            if *k == key {
                return Ok(v.clone());
            }
        }
        // Reuse the previous buffers when nobody else holds them.
        self.key = None;
        let reused = match (self.volume.as_mut().and_then(Arc::get_mut), &self.occupancy) {
            (Some(vol), Some(occ)) => {
                self.model.compute_into(scene, vol, Some(occ))?;
                true
            }
            _ => false,
        };
        if !reused {
            self.volume = Some(Arc::new(self.model.compute(scene)?));
        }
        self.key = Some(key);
        self.occupancy = Some(scene.occupancy.clone());
        self.computes += 1;
        Ok(self.volume.clone().expect("just computed"))
    }

    /// [`Self::update`] identifying the density by a hash of its values and its occupancy.
    pub fn update_hashed(&mut self, scene: &VolumeScene) -> Result<Arc<LightVolume>> {
        let v = density_fingerprint(&scene.density) ^ occupancy_fingerprint(scene).rotate_left(17);
        self.update(scene, v)
    }

    /// Forget the cached volume.
    pub fn invalidate(&mut self) {
        self.key = None;
        self.volume = None;
        self.occupancy = None;
    }

    /// How many times the model has been run.
    pub fn computes(&self) -> u64 {
        self.computes
    }
}
