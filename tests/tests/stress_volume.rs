//! Stress: density grids and ray/box clipping over extreme sizes and camera placements.
//! Every sample finite and within the grid's value range; clipping intervals finite, ordered and
//! inside the box, for cameras inside, on a face, and very far away.

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Dims};
use nimbus_density::DensityGrid;

fn long() -> bool {
    std::env::var("NIMBUS_STRESS_LONG").is_ok_and(|v| v == "1")
}

/// A size in 1..=130 biased toward the edge cases (1, 2, 63–65, 127–130).
fn axis(rng: &mut SplitMix64) -> usize {
    const EDGES: [usize; 9] = [1, 2, 3, 63, 64, 65, 127, 128, 130];
    if rng.next_f32() < 0.5 {
        EDGES[(rng.next_u64() % EDGES.len() as u64) as usize]
    } else {
        1 + (rng.next_u64() % 130) as usize
    }
}

fn random_grid(rng: &mut SplitMix64, dims: Dims) -> DensityGrid {
    let lo = Vec3::new(rng.next_f32() * 10.0 - 5.0, rng.next_f32() * 10.0 - 5.0, 0.0);
    let size =
        Vec3::new(0.01 + rng.next_f32() * 50.0, 0.01 + rng.next_f32() * 50.0, 0.01 + rng.next_f32() * 5.0);
    let bbox = Bbox::new(lo, lo + size).unwrap();
    // Densities from 0 to 1e6 on a log scale, with exact zeros.
    let data: Vec<f32> = (0..dims.cells())
        .map(|_| if rng.next_f32() < 0.3 { 0.0 } else { 10f32.powf(rng.next_f32() * 12.0 - 6.0) })
        .collect();
    DensityGrid::from_data(dims, bbox, data).unwrap()
}

#[test]
fn trilinear_samples_stay_finite_and_in_range() {
    let mut rng = SplitMix64::new(0x5eed);
    let cases = if long() { 400 } else { 40 };
    for _ in 0..cases {
        let dims = Dims::new(axis(&mut rng), axis(&mut rng), axis(&mut rng).min(40), 4.0).unwrap();
        let g = random_grid(&mut rng, dims);
        let max = g.max_value();
        let (lo, hi) = (g.bbox.min, g.bbox.max);
        for _ in 0..2000 {
            // Points inside, on faces, and well outside the box.
            let t = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 1.4 - Vec3::splat(0.2);
            let mut p = lo + t * (hi - lo);
            if rng.next_f32() < 0.1 {
                p.x = if rng.next_f32() < 0.5 { lo.x } else { hi.x };
            }
            let v = g.sample(p);
            assert!(v.is_finite() && v >= 0.0 && v <= max * (1.0 + 1e-6), "{dims} at {p}: {v} (max {max})");
            if !g.bbox.contains(p) {
                assert_eq!(v, 0.0);
            }
        }
    }
}

#[test]
fn ray_box_clipping_for_inside_face_and_far_cameras() {
    let mut rng = SplitMix64::new(77);
    let b = Bbox::new(Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 1.4)).unwrap();
    let cases = if long() { 200_000 } else { 20_000 };
    for n in 0..cases {
        let dir = Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.5, rng.next_f32() - 0.5);
        if dir.length_squared() < 1e-6 {
            continue;
        }
        let dir = dir.normalize();
        let origin = match n % 4 {
            // inside
            0 => b.min + Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * b.size(),
            // exactly on a face
            1 => Vec3::new(b.min.x, rng.next_f32() * 2.0 - 1.0, rng.next_f32() * 1.4),
            // very far, aimed at the box
            2 => Vec3::new(0.0, 0.0, 0.7) - dir * 1e6,
            // far and axis-aligned (zero direction components)
            _ => Vec3::new(0.3, -1e5, 0.5),
        };
        let dir = if n % 4 == 3 { Vec3::Y } else { dir };
        if let Some((t0, t1)) = b.intersect(origin, dir) {
            assert!(t0.is_finite() && t1.is_finite() && 0.0 <= t0 && t0 <= t1, "case {n}: {t0} {t1}");
            // Both ends lie on or in the box, up to float rounding at the far camera's scale.
            let tol = 1e-4 * (1.0 + t1);
            for t in [t0, t1] {
                let p = origin + t * dir;
                assert!(
                    p.cmpge(b.min - Vec3::splat(tol)).all() && p.cmple(b.max + Vec3::splat(tol)).all(),
                    "case {n}: {p}"
                );
            }
        } else {
            assert!(n % 4 != 0, "a camera inside the box must hit it (case {n})");
        }
    }
}
