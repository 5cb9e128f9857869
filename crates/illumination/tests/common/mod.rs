//! Test scenes shared by the light tests.
#![allow(dead_code)] // each test binary uses its own subset

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Dims};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::light::bench::BenchHg as Hg;
use nimbus_illumination::{Medium, Sky, Sun, VolumeScene};
use std::sync::Arc;

/// Density at the cell centres of `dims` over the unit cube: the sum over `blobs` (centre,
/// radius) of `bump(d)`, d = |p − c| / r, where d < 1 — called cell by cell (x fastest), blob
/// by blob, so a `bump` drawing random numbers gives the same field every time.
pub fn blob_density(dims: Dims, blobs: &[(Vec3, f32)], mut bump: impl FnMut(f32) -> f32) -> Vec<f32> {
    let mut data = vec![0.0f32; dims.cells()];
    for k in 0..dims.nz {
        for j in 0..dims.ny {
            for i in 0..dims.nx {
                let p = Vec3::new(
                    (i as f32 + 0.5) / dims.nx as f32,
                    (j as f32 + 0.5) / dims.ny as f32,
                    (k as f32 + 0.5) / dims.nz as f32,
                );
                let mut v = 0.0;
                for (c, r) in blobs {
                    let d = (p - *c).length() / r;
                    if d < 1.0 {
                        v += bump(d);
                    }
                }
                data[dims.index(i, j, k)] = v;
            }
        }
    }
    data
}

/// The sky tests' scene: `data` on an anisotropic box, occupancy bricks of `brick`, albedo 0.9,
/// HG(`g`), a unit sun from above and a sky of 0.1.
pub fn sky_scene(dims: Dims, data: Vec<f32>, brick: usize, sigma_t: f32, g: f32) -> VolumeScene {
    let bbox = Bbox::new(Vec3::new(-1.0, -0.5, 0.0), Vec3::new(1.3, 0.7, 1.6)).unwrap();
    let grid = DensityGrid::from_data(dims, bbox, data).unwrap();
    VolumeScene {
        occupancy: Arc::new(Occupancy::build(&grid, brick)),
        density: Arc::new(grid),
        medium: Medium::new(sigma_t, 0.9).unwrap(),
        phase: Arc::new(Hg(g)),
        sun: Sun::new(Vec3::new(0.2, 0.3, 0.9), 1.0).unwrap(),
        sky: Sky::new(0.1).unwrap(),
    }
}

/// Random clumps (many empty bricks) on a grid of any shape; `smooth` takes one wide soft blob.
pub fn clump_scene(seed: u64, dims: Dims, brick: usize, sigma_t: f32, g: f32, smooth: bool) -> VolumeScene {
    let mut rng = SplitMix64::stream(seed, 3, 1, 4);
    let blobs: Vec<(Vec3, f32)> = if smooth {
        vec![(Vec3::new(0.5, 0.5, 0.5), 0.45)]
    } else {
        (0..6)
            .map(|_| (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()), 0.06 + 0.2 * rng.next_f32()))
            .collect()
    };
    let data = blob_density(dims, &blobs, |d| {
        if smooth {
            (1.0 - d * d) * (1.0 - d * d)
        } else {
            (1.0 - d * d) * (0.3 + rng.next_f32())
        }
    });
    sky_scene(dims, data, brick, sigma_t, g)
}
