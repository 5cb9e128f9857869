//! Procedural benchmark clouds: clusters of noisy ellipsoid blobs written into a
//! [`DensityGrid`]. They stand in for simulated clouds where an engine is not wanted (or not yet
//! available) and give every grid size the same cloud layout, so timings compare across sizes.

use glam::Vec3;
use nimbus_core::rng::{hash4, SplitMix64};
use nimbus_core::{Bbox, Dims, Result};
use nimbus_density::DensityGrid;
use rayon::prelude::*;

/// The paper's three scene types of Table 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SceneKind {
    /// One cumulus in the middle of the domain.
    Single,
    /// A handful of clouds of different sizes.
    Common,
    /// Many clouds over the whole domain (Fig. 11).
    Large,
}

impl SceneKind {
    pub const ALL: [SceneKind; 3] = [SceneKind::Single, SceneKind::Common, SceneKind::Large];

    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Single => "single",
            SceneKind::Common => "common",
            SceneKind::Large => "large",
        }
    }

    /// Clouds in the scene.
    pub fn clouds(self) -> usize {
        match self {
            SceneKind::Single => 1,
            SceneKind::Common => 5,
            SceneKind::Large => 24,
        }
    }
}

/// An ellipsoid in box-normalised coordinates ([0, 1]³ spans the bounding box).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    pub center: Vec3,
    pub radii: Vec3,
}

/// The blobs of a scene: each cloud is a cluster of 4–7 overlapping ellipsoids with a flat base,
/// placed at random (keyed by `seed`) within the lower two thirds of the box.
pub fn scene_blobs(kind: SceneKind, seed: u64) -> Vec<Blob> {
    let mut rng = SplitMix64::stream(seed, 0x5ce9e, kind as u64, 0);
    let n = kind.clouds();
    // Cloud footprint radius (normalised) shrinks as the count grows so the scene stays in the box.
    let size = match kind {
        SceneKind::Single => 0.22,
        SceneKind::Common => 0.15,
        SceneKind::Large => 0.10,
    };
    let mut blobs = Vec::new();
    for c in 0..n {
        let s = size * (0.75 + 0.5 * rng.next_f32());
        let margin = s * 1.1;
        let centre = if n == 1 {
            Vec3::new(0.5, 0.5, 0.0)
        } else {
            // Stratified over a √n × √n layout so clouds rarely pile up.
            let side = (n as f32).sqrt().ceil() as usize;
            let (cx, cy) = (c % side, c / side);
            let jitter = |r: &mut SplitMix64| 0.15 + 0.7 * r.next_f32();
            Vec3::new(
                (cx as f32 + jitter(&mut rng)) / side as f32,
                (cy as f32 + jitter(&mut rng)) / side as f32,
                0.0,
            )
            .clamp(Vec3::splat(margin), Vec3::splat(1.0 - margin))
        };
        let base = 0.25 + 0.1 * rng.next_f32();
        let parts = 4 + (rng.next_u64() % 4) as usize;
        for p in 0..parts {
            let a = std::f32::consts::TAU * (p as f32 / parts as f32 + 0.3 * rng.next_f32());
            let d = if p == 0 { 0.0 } else { s * (0.35 + 0.35 * rng.next_f32()) };
            let r = s * (0.45 + 0.35 * rng.next_f32());
            let rz = r * (0.7 + 0.5 * rng.next_f32());
            blobs.push(Blob {
                center: Vec3::new(centre.x + d * a.cos(), centre.y + d * a.sin(), base + rz * 0.5),
                radii: Vec3::new(r, r, rz),
            });
        }
    }
    blobs
}

/// Value noise in [0, 1] on an integer lattice, trilinear, keyed by `seed`.
fn value_noise(seed: u64, p: Vec3) -> f32 {
    let f = p.floor();
    let t = p - f;
    let t = t * t * (Vec3::splat(3.0) - 2.0 * t);
    let (x, y, z) = (f.x as i64, f.y as i64, f.z as i64);
    let h = |i: i64, j: i64, k: i64| {
        (hash4(seed, i as u64, j as u64, k as u64) >> 40) as f32 / (1u64 << 24) as f32
    };
    let l = |a: f32, b: f32, s: f32| a + s * (b - a);
    let x00 = l(h(x, y, z), h(x + 1, y, z), t.x);
    let x10 = l(h(x, y + 1, z), h(x + 1, y + 1, z), t.x);
    let x01 = l(h(x, y, z + 1), h(x + 1, y, z + 1), t.x);
    let x11 = l(h(x, y + 1, z + 1), h(x + 1, y + 1, z + 1), t.x);
    l(l(x00, x10, t.y), l(x01, x11, t.y), t.z)
}

/// Two octaves of value noise at normalised position `q`, in [0, 1].
fn fbm(seed: u64, q: Vec3) -> f32 {
    (2.0 * value_noise(seed, q * 9.0) + value_noise(seed ^ 1, q * 23.0)) / 3.0
}

/// World box of a benchmark grid: cubic cells of size 2/ny, x and y centred on 0, z from 0.
pub fn bench_bbox(dims: Dims) -> Bbox {
    let h = 2.0 / dims.ny as f32;
    let size = Vec3::new(dims.nx as f32, dims.ny as f32, dims.nz as f32) * h;
    let min = Vec3::new(-size.x / 2.0, -size.y / 2.0, 0.0);
    Bbox { min, max: min + size }
}

/// Density of a procedural scene: inside each blob the field 1 − d² (d the normalised ellipsoid
/// distance), eroded at the rim by noise and sharpened, then the maximum over blobs. Values in
/// [0, 1], exactly 0 outside every blob. Deterministic for any thread count (pure per cell).
pub fn procedural_density(dims: Dims, kind: SceneKind, seed: u64) -> Result<DensityGrid> {
    let blobs = scene_blobs(kind, seed);
    let mut grid = DensityGrid::zeros(dims, bench_bbox(dims))?;
    let (nx, ny, nz) = (dims.nx, dims.ny, dims.nz);
    let inv = Vec3::new(1.0 / nx as f32, 1.0 / ny as f32, 1.0 / nz as f32);
    grid.data.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slab)| {
        let qz = (k as f32 + 0.5) * inv.z;
        for b in blobs.iter().filter(|b| (qz - b.center.z).abs() < b.radii.z) {
            let lo = |c: f32, r: f32, n: usize| (((c - r) * n as f32).floor().max(0.0) as usize).min(n);
            let hi = |c: f32, r: f32, n: usize| (((c + r) * n as f32).ceil().max(0.0) as usize).min(n);
            for j in lo(b.center.y, b.radii.y, ny)..hi(b.center.y, b.radii.y, ny) {
                for i in lo(b.center.x, b.radii.x, nx)..hi(b.center.x, b.radii.x, nx) {
                    let q = Vec3::new((i as f32 + 0.5) * inv.x, (j as f32 + 0.5) * inv.y, qz);
                    let d = (q - b.center) / b.radii;
                    let d2 = d.length_squared();
                    if d2 >= 1.0 {
                        continue;
                    }
                    let v = ((1.0 - d2) * 2.2 - 0.9 * fbm(seed, q)).clamp(0.0, 1.0);
                    let cell = &mut slab[j * nx + i];
                    *cell = cell.max(v);
                }
            }
        }
    });
    Ok(grid)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn density_in_range_and_deterministic() {
        let dims = Dims::new(40, 32, 24, 4.0).unwrap();
        for kind in SceneKind::ALL {
            let a = procedural_density(dims, kind, 3).unwrap();
            let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
            let b = pool.install(|| procedural_density(dims, kind, 3).unwrap());
            assert_eq!(a, b);
            assert!(a.data.iter().all(|v| (0.0..=1.0).contains(v)));
            let filled = a.data.iter().filter(|&&v| v > 0.0).count() as f64 / dims.cells() as f64;
            assert!(filled > 0.005 && filled < 0.6, "{kind:?}: {filled}");
            assert!(a.max_value() > 0.5, "{kind:?} has a dense core");
            assert_ne!(a, procedural_density(dims, kind, 4).unwrap());
        }
    }

    /// Naive reference: every cell against every blob, no bounding-box pruning.
    #[test]
    fn pruned_loop_equals_naive_evaluation() {
        let dims = Dims::new(17, 23, 11, 4.0).unwrap();
        for kind in SceneKind::ALL {
            let g = procedural_density(dims, kind, 9).unwrap();
            let blobs = scene_blobs(kind, 9);
            for k in 0..dims.nz {
                for j in 0..dims.ny {
                    for i in 0..dims.nx {
                        // Same rounding as the kernel: (i + ½)·(1/n).
                        let q = Vec3::new(
                            (i as f32 + 0.5) * (1.0 / dims.nx as f32),
                            (j as f32 + 0.5) * (1.0 / dims.ny as f32),
                            (k as f32 + 0.5) * (1.0 / dims.nz as f32),
                        );
                        let mut v = 0.0f32;
                        for b in &blobs {
                            let d2 = ((q - b.center) / b.radii).length_squared();
                            if d2 < 1.0 {
                                v = v.max(((1.0 - d2) * 2.2 - 0.9 * fbm(9, q)).clamp(0.0, 1.0));
                            }
                        }
                        assert_eq!(g.at(i, j, k), v, "{kind:?} at ({i},{j},{k})");
                    }
                }
            }
        }
    }

    #[test]
    fn bench_box_has_cubic_cells() {
        let d = Dims::new(256, 128, 128, 4.0).unwrap();
        let b = bench_bbox(d);
        let h = b.cell_size(d);
        assert!((h.x - h.y).abs() < 1e-6 && (h.y - h.z).abs() < 1e-6);
        assert_eq!(b.min.z, 0.0);
        assert!((b.size().y - 2.0).abs() < 1e-6);
    }
}
