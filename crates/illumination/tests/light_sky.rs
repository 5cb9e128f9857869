//! The six-direction sky brick kernel against a naive per-cell reference and the plane sweeps.

mod common;

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::Dims;
use nimbus_illumination::light::{self, sky};
use nimbus_illumination::{Medium, VolumeScene};

/// Random sparse clumps (so many bricks are empty) on an anisotropic grid.
fn scene(seed: u64, dims: Dims, brick: usize, sigma_t: f32, g: f32) -> VolumeScene {
    let mut rng = SplitMix64::stream(seed, 9, 8, 7);
    let blobs: Vec<(Vec3, f32)> = (0..5)
        .map(|_| (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()), 0.08 + 0.2 * rng.next_f32()))
        .collect();
    let data = common::blob_density(dims, &blobs, |d| (1.0 - d * d) * (0.3 + rng.next_f32()));
    common::sky_scene(dims, data, brick, sigma_t, g)
}

/// Naive f64 optical depth along an axis from cell (i, j, k) to the box face: trapezoid between
/// cell centres over every cell of the line (no occupancy), half a cell of constant density at
/// the face.
fn naive_axis_tau(s: &VolumeScene, c: [usize; 3], axis: usize, high: bool) -> f64 {
    let g = &s.density;
    let d = g.dims;
    let h = g.bbox.cell_size(d).to_array()[axis] as f64;
    let n = d.as_array()[axis];
    let at = |l: usize| {
        let mut q = c;
        q[axis] = l;
        g.at(q[0], q[1], q[2]) as f64
    };
    let line: Vec<usize> = if high { (c[axis]..n).collect() } else { (0..=c[axis]).rev().collect() };
    let mut tau = 0.0;
    for w in line.windows(2) {
        tau += 0.5 * h * (at(w[0]) + at(w[1]));
    }
    tau += 0.5 * h * at(*line.last().unwrap());
    tau * s.medium.sigma_t as f64
}

fn run(s: &VolumeScene, f: impl Fn(&mut [f32], [&mut [f32]; 3])) -> [Vec<f32>; 4] {
    let n = s.density.dims.cells();
    let (mut a, mut x, mut y, mut z) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    f(&mut a, [&mut x, &mut y, &mut z]);
    [a, x, y, z]
}

#[test]
fn axis_sky_matches_naive_reference() {
    for (seed, dims, brick, sigma, kappa, g) in [
        (1, Dims::new(20, 17, 23, 4.0).unwrap(), 4, 6.0, 1.0, 0.5),
        (2, Dims::new(32, 24, 16, 4.0).unwrap(), 8, 20.0, 0.4, 0.8),
        (3, Dims::new(9, 13, 11, 4.0).unwrap(), 3, 2.0, 1.0, -0.3),
        (4, Dims::new(12, 12, 12, 4.0).unwrap(), 1, 9.0, 0.0, 0.5),
        // Dense: transmittances underflow inside (flushed to zero, never denormal).
        (5, Dims::new(16, 18, 16, 4.0).unwrap(), 8, 900.0, 1.0, 0.9),
        (6, Dims::new(24, 16, 20, 4.0).unwrap(), 16, 40.0, 0.7, 0.2),
        // Cubic cells (the unit cube): one exponential per cell for all three axes.
        (7, Dims::new(24, 24, 24, 4.0).unwrap(), 8, 30.0, 1.0, 0.5),
    ] {
        let s = if seed == 7 {
            let mut s = light::bench::blob_scene(24, 6, 0.15, 7, Vec3::new(0.2, 0.3, 0.9)).unwrap();
            s.medium = Medium::new(sigma, 0.9).unwrap();
            let h = s.density.bbox.cell_size(dims);
            assert!(h.x == h.y && h.y == h.z, "cubic cells");
            s
        } else {
            scene(seed, dims, brick, sigma, g)
        };
        let [sky_v, dx, dy, dz] = run(&s, |a, d| sky::occluded(&s, 6, kappa, a, Some(d)).unwrap());
        let mut checked = 0;
        light::for_each_occupied(&s, |i| {
            let c = [i % dims.nx, (i / dims.nx) % dims.ny, i / (dims.nx * dims.ny)];
            let mut sum = 0.0;
            let mut m = [0.0f64; 3];
            for axis in 0..3 {
                for high in [false, true] {
                    let t = (-(kappa as f64) * naive_axis_tau(&s, c, axis, high)).exp();
                    sum += t / 6.0;
                    m[axis] += if high { 0.5 * t } else { -0.5 * t };
                }
            }
            let len = (g.abs() as f64) * (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
            let sc = if len > sum { sum / len } else { 1.0 };
            assert!((sky_v[i] as f64 - sum).abs() < 2e-6, "seed {seed} cell {c:?}: {} vs {sum}", sky_v[i]);
            for (got, want) in [dx[i], dy[i], dz[i]].into_iter().zip(m) {
                assert!(
                    (got as f64 - want * sc).abs() < 2e-6,
                    "seed {seed} cell {c:?}: dir {got} vs {}",
                    want * sc
                );
            }
            checked += 1;
        });
        assert!(checked > 0);
        // Cells of empty bricks are left untouched (zero here).
        let occupied: std::collections::HashSet<usize> = {
            let mut v = std::collections::HashSet::new();
            light::for_each_occupied(&s, |i| {
                v.insert(i);
            });
            v
        };
        for i in 0..dims.cells() {
            if !occupied.contains(&i) {
                assert_eq!((sky_v[i], dx[i], dy[i], dz[i]), (0.0, 0.0, 0.0, 0.0));
            }
        }
    }
}

#[test]
fn axis_sky_matches_plane_sweeps() {
    // The brick kernel and the general plane sweeps compute the same sums in another order.
    let dims = Dims::new(40, 36, 30, 4.0).unwrap();
    // For 14 and 26 directions the six axis directions come from the brick kernel, the others
    // from sweeps.
    for (seed, kappa, dirs) in [(11, 1.0, 6), (12, 0.3, 6), (13, 1.0, 14), (14, 0.5, 26)] {
        let s = scene(seed, dims, 8, 12.0, 0.5);
        let a = run(&s, |a, d| sky::occluded(&s, dirs, kappa, a, Some(d)).unwrap());
        let b = run(&s, |a, d| sky::occluded_sweep(&s, dirs, kappa, a, Some(d)).unwrap());
        for (ca, cb) in a.iter().zip(&b) {
            for (x, y) in ca.iter().zip(cb) {
                assert!((x - y).abs() < 2e-6, "{dirs} directions: {x} vs {y}");
            }
        }
        // Without the directional part the isotropic sky is the same.
        let n = dims.cells();
        let mut iso = vec![0.0; n];
        sky::occluded(&s, dirs, kappa, &mut iso, None).unwrap();
        assert_eq!(iso, a[0]);
    }
}

#[test]
fn avx2_and_portable_builds_agree_bit_for_bit() {
    // The kernels dispatch to an AVX2 build at run time (no FMA): the same results as SSE2.
    let dims = Dims::new(37, 29, 33, 4.0).unwrap();
    let s = scene(21, dims, 8, 15.0, 0.5);
    let n = dims.cells();
    let run_all = || {
        let mut out = Vec::new();
        for dirs in [6, 14] {
            let (mut a, mut x, mut y, mut z) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            sky::occluded(&s, dirs, 0.8, &mut a, Some([&mut x, &mut y, &mut z])).unwrap();
            out.extend([a, x, y, z]);
        }
        out
    };
    let fast = run_all();
    light::sweep::force_portable(true);
    let portable = run_all();
    light::sweep::force_portable(false);
    assert!(fast == portable, "AVX2 and portable builds differ");
}
