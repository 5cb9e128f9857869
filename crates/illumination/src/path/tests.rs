//! Tracking kernels against naive references.

use super::tracking::Tracker;
use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Dims};
use nimbus_density::{DensityGrid, Occupancy};

fn random_grid(seed: u64, n: [usize; 3], sparse: bool) -> DensityGrid {
    let dims = Dims::new(n[0], n[1], n[2], 4.0).unwrap();
    let bbox = Bbox::new(Vec3::new(-1.0, -0.5, 0.0), Vec3::new(1.0, 1.5, 1.2)).unwrap();
    let mut r = SplitMix64::stream(seed, 0, 0, 0);
    let data = (0..dims.cells())
        .map(|_| {
            let v = r.next_f32();
            if sparse && v < 0.6 {
                0.0
            } else {
                v * 2.0
            }
        })
        .collect();
    DensityGrid::from_data(dims, bbox, data).unwrap()
}

/// Optical depth by a fine midpoint rule on the trilinear field (naive reference).
fn optical_depth(g: &DensityGrid, sigma_t: f32, o: Vec3, d: Vec3) -> f64 {
    let Some((t0, t1)) = g.bbox.intersect(o, d) else { return 0.0 };
    let n = 20000;
    let dt = (t1 - t0) as f64 / n as f64;
    (0..n).map(|i| g.sample(o + d * (t0 + ((i as f64 + 0.5) * dt) as f32)) as f64 * dt).sum::<f64>()
        * sigma_t as f64
}

fn random_ray(r: &mut SplitMix64) -> (Vec3, Vec3) {
    let o = Vec3::new(r.next_f32() * 6.0 - 3.0, r.next_f32() * 6.0 - 3.0, r.next_f32() * 4.0 - 1.5);
    let target = Vec3::new(r.next_f32() * 2.0 - 1.0, r.next_f32() * 2.0 - 0.5, r.next_f32() * 1.2);
    (o, (target - o).normalize())
}

#[test]
fn majorants_bound_every_sample() {
    for (seed, brick) in [(1, 1), (2, 3), (3, 4), (4, 8)] {
        let g = random_grid(seed, [9, 7, 5], true);
        let occ = Occupancy::build(&g, brick);
        let mut r = SplitMix64::stream(seed, 9, 0, 0);
        let h = g.bbox.cell_size(g.dims);
        for _ in 0..20000 {
            let p = g.bbox.min + Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * g.bbox.size();
            let c = ((p - g.bbox.min) / h).floor();
            let (i, j, k) = (
                (c.x as usize).min(g.dims.nx - 1),
                (c.y as usize).min(g.dims.ny - 1),
                (c.z as usize).min(g.dims.nz - 1),
            );
            assert!(g.sample(p) <= occ.cell_majorant(i, j, k) * (1.0 + 1e-6));
        }
    }
}

#[test]
fn dual_majorants_bound_every_sample() {
    for seed in 0..4 {
        let g = if seed % 2 == 0 { random_grid(seed, [7, 5, 6], true) } else { spiky_grid(seed) };
        let dual = super::tracking::dual_majorants(&g).unwrap();
        let (nx, ny, nz) = (g.dims.nx, g.dims.ny, g.dims.nz);
        let mut r = SplitMix64::stream(seed, 4, 0, 0);
        let h = g.bbox.cell_size(g.dims);
        for _ in 0..20000 {
            let p = g.bbox.min + Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * g.bbox.size();
            // Dual cell m spans cell coordinates [m − 0.5, m + 0.5).
            let m = ((p - g.bbox.min) / h + 0.5).floor();
            let (i, j, k) = ((m.x as usize).min(nx), (m.y as usize).min(ny), (m.z as usize).min(nz));
            let bound = dual[(k * (ny + 1) + j) * (nx + 1) + i];
            assert!(g.sample(p) <= bound * (1.0 + 1e-6), "{} > {bound}", g.sample(p));
        }
    }
}

#[test]
fn ratio_tracking_matches_quadrature_transmittance() {
    let mut r = SplitMix64::stream(5, 0, 0, 0);
    for case in 0..12u64 {
        let g = random_grid(case, [10, 8, 6], case % 2 == 0);
        let brick = [1, 2, 4, 16][case as usize % 4];
        let occ = Occupancy::build(&g, brick);
        let sigma_t = 1.5;
        let tr = Tracker::new(&g, &occ, sigma_t).unwrap();
        let (o, d) = random_ray(&mut r);
        let exact = (-optical_depth(&g, sigma_t, o, d)).exp();
        let n = 4000;
        let mut rng = SplitMix64::stream(77, case, 0, 0);
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        let mut hits = 0;
        for _ in 0..n {
            let t = tr.transmittance(o, d, &mut rng) as f64;
            s += t;
            s2 += t * t;
            // Delta tracking: the probability of no collision is the same transmittance.
            if tr.walk(o, d, false, true, &mut rng).collision.is_none() {
                hits += 1;
            }
        }
        let mean = s / n as f64;
        let se = ((s2 / n as f64 - mean * mean).max(0.0) / n as f64).sqrt() + 1e-4;
        assert!((mean - exact).abs() < 4.0 * se, "case {case}: ratio {mean} ± {se}, exact {exact}");
        let p = hits as f64 / n as f64;
        let se_p = (exact * (1.0 - exact) / n as f64).sqrt() + 1e-3;
        assert!((p - exact).abs() < 4.0 * se_p, "case {case}: delta escape {p}, exact {exact}");
    }
}

/// Sparse, high-contrast grid: mostly empty with isolated dense cells.
fn spiky_grid(seed: u64) -> DensityGrid {
    let dims = Dims::new(12, 10, 8, 4.0).unwrap();
    let bbox = Bbox::new(Vec3::new(-1.0, -0.5, 0.0), Vec3::new(1.0, 1.5, 1.2)).unwrap();
    let mut r = SplitMix64::stream(seed, 1, 0, 0);
    let data =
        (0..dims.cells()).map(|_| if r.next_f32() < 0.04 { 1.0 + r.next_f32() } else { 0.0 }).collect();
    DensityGrid::from_data(dims, bbox, data).unwrap()
}

#[test]
fn refined_tracking_matches_quadrature_and_bricks() {
    let mut r = SplitMix64::stream(8, 0, 0, 0);
    let mut tested = 0;
    for case in 0..40u64 {
        let g = spiky_grid(case);
        let occ = Occupancy::build(&g, 4);
        let sigma_t = 20.0; // τ up to 5 per cell: refined
        let tr = Tracker::new(&g, &occ, sigma_t).unwrap();
        assert!(tr.refined());
        let coarse = tr.clone().bricks_only();
        let (o, d) = random_ray(&mut r);
        let exact = (-optical_depth(&g, sigma_t, o, d)).exp();
        if !(0.02..0.98).contains(&exact) {
            continue;
        }
        tested += 1;
        let n = 4000;
        let mut rng = SplitMix64::stream(78, case, 0, 0);
        for t in [&tr, &coarse] {
            let (mut s, mut s2, mut esc) = (0.0f64, 0.0f64, 0);
            for _ in 0..n {
                let x = t.transmittance(o, d, &mut rng) as f64;
                s += x;
                s2 += x * x;
                esc += t.walk(o, d, false, true, &mut rng).collision.is_none() as usize;
            }
            let mean = s / n as f64;
            let se = ((s2 / n as f64 - mean * mean).max(0.0) / n as f64).sqrt() + 1e-4;
            assert!((mean - exact).abs() < 4.0 * se, "case {case}: ratio {mean} ± {se}, exact {exact}");
            let p = esc as f64 / n as f64;
            assert!(
                (p - exact).abs() < 4.0 * (exact * (1.0 - exact) / n as f64).sqrt() + 1e-3,
                "case {case}: escape {p} vs {exact}"
            );
        }
        // Tighter majorants mean fewer null collisions.
        let mut rng = SplitMix64::stream(79, case, 0, 0);
        let steps = |t: &Tracker, rng: &mut SplitMix64| {
            (0..200).map(|_| t.walk(o, d, true, false, rng).steps as u64).sum::<u64>()
        };
        assert!(steps(&tr, &mut rng) <= steps(&coarse, &mut rng));
    }
    assert!(tested >= 8, "only {tested} rays had a testable transmittance");
}

#[test]
fn delta_tracking_free_path_is_exponential_in_uniform_medium() {
    let dims = Dims::new(6, 6, 6, 4.0).unwrap();
    let bbox = Bbox::new(Vec3::ZERO, Vec3::splat(3.0)).unwrap();
    let g = DensityGrid::from_data(dims, bbox, vec![0.5; 216]).unwrap();
    let occ = Occupancy::build(&g, 4);
    let tr = Tracker::new(&g, &occ, 2.0).unwrap();
    // σ_t = 1; starting at the centre toward +x the box exit is at 1.5.
    let o = Vec3::splat(1.5);
    let mut rng = SplitMix64::stream(1, 2, 3, 4);
    let n = 20000;
    let mut sum = 0.0;
    let mut inside = 0;
    for _ in 0..n {
        let w = tr.walk(o, Vec3::X, true, true, &mut rng);
        // σ = σ̄ everywhere: ratio tracking degenerates to 0/1 at the first tentative collision,
        // which is also the real one.
        assert_eq!(w.transmittance == 1.0, w.collision.is_none());
        if let Some(t) = w.collision {
            sum += t as f64;
            inside += 1;
        }
    }
    // Truncated exponential on [0, 1.5]: mean = 1 − 1.5 e^{-1.5} / (1 − e^{-1.5}).
    let e = (-1.5f64).exp();
    let want_mean = 1.0 - 1.5 * e / (1.0 - e);
    let mean = sum / inside as f64;
    assert!((mean - want_mean).abs() < 0.01, "mean free path {mean}, want {want_mean}");
    assert!(((inside as f64 / n as f64) - (1.0 - e)).abs() < 0.015);
}

#[test]
fn mismatched_occupancy_is_an_error() {
    let g = random_grid(1, [8, 8, 8], false);
    let g2 = random_grid(1, [9, 8, 8], false);
    let occ = Occupancy::build(&g2, 4);
    let e = Tracker::new(&g, &occ, 1.0).unwrap_err();
    assert!(e.help.is_some());
}
