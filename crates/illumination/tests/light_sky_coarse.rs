//! The half-resolution occluded sky (`sky_res`): against an independent reference (the density
//! averaged naively in f64, the sky on every coarse cell, sampled by `LightVolume::sample` at
//! the fine cell centres), against the full-resolution sky, and its invariants.

mod common;

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Catalog, Dims, Params, PluginKind, Value};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::light::bench::blob_scene;
use nimbus_illumination::light::sky::{self, SkyBuffers, SkyRes, SkyRowScratch};
use nimbus_illumination::light::{self, LightVolume};
use nimbus_illumination::{Medium, VolumeScene};
use std::sync::Arc;

use common::clump_scene as scene;

fn channels(s: &VolumeScene, f: impl FnOnce(&mut [f32], [&mut [f32]; 3])) -> [Vec<f32>; 4] {
    let n = s.density.dims.cells();
    let (mut a, mut x, mut y, mut z) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    f(&mut a, [&mut x, &mut y, &mut z]);
    [a, x, y, z]
}

fn at_res(s: &VolumeScene, dirs: usize, kappa: f32, res: SkyRes) -> [Vec<f32>; 4] {
    let buffers = SkyBuffers::default();
    channels(s, |a, d| sky::occluded_at(s, dirs, kappa, res, &buffers, a, Some(d)).unwrap())
}

/// The reference: the coarse density (f64 mean of the up to 2×2×2 fine cells of each coarse
/// cell, the box extended to whole coarse cells), the sky on every coarse cell (an occupancy
/// marking every brick), and each fine cell of an occupied brick sampled at its centre by the
/// light volume's own trilinear lookup (cell-centred, clamped in the outer half cell).
fn reference(s: &VolumeScene, dirs: usize, kappa: f32) -> [Vec<f32>; 4] {
    let (g, d) = (&s.density, s.density.dims);
    let dc = Dims { nx: d.nx.div_ceil(2), ny: d.ny.div_ceil(2), nz: d.nz.div_ceil(2) };
    let h = g.bbox.cell_size(d);
    let size = Vec3::new((2 * dc.nx) as f32, (2 * dc.ny) as f32, (2 * dc.nz) as f32) * h;
    let bbox = Bbox::new(g.bbox.min, g.bbox.min + size).unwrap();
    let mut data = vec![0.0f32; dc.cells()];
    for k in 0..dc.nz {
        for j in 0..dc.ny {
            for i in 0..dc.nx {
                let (mut sum, mut n) = (0.0f64, 0);
                for z in 2 * k..(2 * k + 2).min(d.nz) {
                    for y in 2 * j..(2 * j + 2).min(d.ny) {
                        for x in 2 * i..(2 * i + 2).min(d.nx) {
                            sum += g.at(x, y, z) as f64;
                            n += 1;
                        }
                    }
                }
                data[dc.index(i, j, k)] = (sum / n as f64) as f32;
            }
        }
    }
    let cg = DensityGrid::from_data(dc, bbox, data).unwrap();
    let b = s.occupancy.brick;
    let mut occ = Occupancy::build(&cg, b);
    occ.max.iter_mut().for_each(|m| *m = m.max(1.0));
    let cs = VolumeScene { density: Arc::new(cg), occupancy: Arc::new(occ), ..s.clone() };
    let [a, x, y, z] = channels(&cs, |a, d| sky::occluded(&cs, dirs, kappa, a, Some(d)).unwrap());
    let mut v = LightVolume::new(dc, bbox, Vec::new(), Vec::new(), a);
    v.sky_dir = [x, y, z];
    let n = d.cells();
    let mut out = [vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    light::for_each_occupied(s, |c| {
        let (i, j, k) = (c % d.nx, (c / d.nx) % d.ny, c / (d.nx * d.ny));
        let p = g.bbox.min + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * h;
        out[0][c] = v.sample(&v.sky, p);
        for a in 0..3 {
            out[a + 1][c] = v.sample(&v.sky_dir[a], p);
        }
    });
    out
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn coarse_sky_equals_the_reference() {
    for (seed, dims, brick, sigma, kappa, g, dirs) in [
        (1, Dims::new(24, 20, 16, 4.0).unwrap(), 4, 8.0, 1.0, 0.5, 6),
        // Odd edges: the last coarse cell of each axis holds one fine cell.
        (2, Dims::new(37, 20, 9, 4.0).unwrap(), 4, 12.0, 0.6, 0.8, 6),
        (3, Dims::new(21, 15, 11, 4.0).unwrap(), 3, 5.0, 1.0, -0.4, 14),
        (4, Dims::new(30, 18, 14, 4.0).unwrap(), 8, 20.0, 0.3, 0.6, 26),
        // One-cell axes.
        (5, Dims::new(9, 1, 7, 4.0).unwrap(), 4, 6.0, 1.0, 0.5, 6),
        (6, Dims::new(1, 1, 13, 4.0).unwrap(), 2, 6.0, 1.0, 0.5, 14),
        (7, Dims::new(16, 16, 16, 4.0).unwrap(), 1, 9.0, 1.0, 0.9, 6),
    ] {
        let s = scene(seed, dims, brick, sigma, g, false);
        let got = at_res(&s, dirs, kappa, SkyRes::Half);
        let want = reference(&s, dirs, kappa);
        let mut cells = 0;
        light::for_each_occupied(&s, |_| cells += 1);
        assert!(cells > 0, "seed {seed}: nothing occupied");
        for (c, (a, b)) in got.iter().zip(&want).enumerate() {
            assert!(a.iter().all(|v| v.is_finite()), "seed {seed} channel {c}: not finite");
            let e = max_diff(a, b);
            assert!(e < 2e-5, "seed {seed} channel {c}: {e} from the reference");
        }
        // Zero outside the occupied bricks, sky in [0, 1].
        let mut inside = vec![false; dims.cells()];
        light::for_each_occupied(&s, |c| inside[c] = true);
        for (c, &v) in got[0].iter().enumerate() {
            assert!((0.0..=1.0).contains(&v), "seed {seed}: sky {v}");
            assert!(inside[c] || v == 0.0, "seed {seed}: {v} outside the occupied bricks");
        }
    }
}

#[test]
fn coarse_sky_close_to_full_resolution() {
    // (scene, tolerance of the mean and the largest absolute difference of the sky).
    for (seed, n, sigma, smooth, mean_tol, max_tol) in [
        (11, 48, 8.0, true, 0.004, 0.03),
        // Clumps a few cells across: the coarse grid resolves them poorly.
        (12, 48, 8.0, false, 0.02, 0.2),
        (13, 64, 30.0, true, 0.01, 0.06),
    ] {
        let s = scene(seed, Dims::new(n, n, n, 4.0).unwrap(), 4, sigma, 0.6, smooth);
        let full = at_res(&s, 6, 1.0, SkyRes::Full);
        let half = at_res(&s, 6, 1.0, SkyRes::Half);
        let (mut sum, mut max, mut cells) = (0.0f64, 0.0f32, 0);
        light::for_each_occupied(&s, |c| {
            let e = (full[0][c] - half[0][c]).abs();
            sum += e as f64;
            max = max.max(e);
            cells += 1;
        });
        let mean = sum / cells as f64;
        println!("seed {seed} n {n} sigma {sigma} smooth {smooth}: mean |diff| {mean:.5}, max {max:.4}");
        assert!(mean < mean_tol && max < max_tol, "seed {seed}: mean {mean}, max {max}");
        // The coarse path ran: it differs from the full sky somewhere.
        assert!(full[0] != half[0], "seed {seed}: the coarse sky equals the full one");
    }
}

#[test]
fn white_furnace_both_paths() {
    for dims in [Dims::new(37, 20, 9, 4.0).unwrap(), Dims::new(1, 6, 5, 4.0).unwrap()] {
        let s = scene(21, dims, 4, 50.0, 0.7, false);
        for res in [SkyRes::Full, SkyRes::Half] {
            for dirs in [6, 14] {
                let [a, x, y, z] = at_res(&s, dirs, 0.0, res);
                // The 14 weights sum to 1 within an ulp in f32: the coarse path keeps the full
                // path's value exactly (interpolating equal values).
                let one = if dirs == 6 {
                    1.0
                } else {
                    at_res(&s, dirs, 0.0, SkyRes::Full)[0].iter().fold(0.0, |m: f32, &v| m.max(v))
                };
                assert!((one - 1.0).abs() < 1e-6);
                light::for_each_occupied(&s, |c| {
                    assert_eq!(a[c], one, "{res:?} {dirs}: sky {} at {c}", a[c]);
                    for m in [x[c], y[c], z[c]] {
                        assert!(m.abs() < 1e-6, "{res:?} {dirs}: moment {m}");
                    }
                });
            }
        }
    }
}

#[test]
fn moment_clamp_holds_after_interpolation() {
    for (seed, g, sigma) in [(31, 0.9, 40.0), (32, -0.8, 15.0), (33, 0.99, 80.0)] {
        let s = scene(seed, Dims::new(29, 22, 18, 4.0).unwrap(), 4, sigma, g, false);
        for dirs in [6, 14] {
            let [a, x, y, z] = at_res(&s, dirs, 0.8, SkyRes::Half);
            let mut worst = f32::MAX;
            light::for_each_occupied(&s, |c| {
                let m = g.abs() * Vec3::new(x[c], y[c], z[c]).length();
                worst = worst.min(a[c] - m);
            });
            assert!(worst >= -1e-6, "seed {seed} dirs {dirs}: sky - |g| |dir| = {worst}");
        }
    }
}

#[test]
fn coarse_sky_independent_of_thread_count() {
    let s = scene(41, Dims::new(45, 38, 30, 4.0).unwrap(), 4, 10.0, 0.5, false);
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| {
            let b = SkyBuffers::default();
            // Twice into the same buffers: the kept coarse buffers must not change a result.
            let first =
                channels(&s, |a, d| sky::occluded_at(&s, 14, 0.9, SkyRes::Half, &b, a, Some(d)).unwrap());
            let again =
                channels(&s, |a, d| sky::occluded_at(&s, 14, 0.9, SkyRes::Half, &b, a, Some(d)).unwrap());
            assert!(first
                .iter()
                .zip(&again)
                .all(|(p, q)| p.iter().zip(q).all(|(u, v)| u.to_bits() == v.to_bits())));
            first
        })
    };
    let one = run(1);
    for t in [2, 3, 5] {
        let other = run(t);
        for (a, b) in one.iter().zip(&other) {
            assert!(a.iter().zip(b).all(|(u, v)| u.to_bits() == v.to_bits()), "{t} threads differ from one");
        }
    }
}

#[test]
fn auto_rule_choices() {
    // Small grids keep the full sky whatever their optical depth.
    let small = scene(51, Dims::new(40, 40, 40, 4.0).unwrap(), 4, 1.0, 0.5, true);
    assert!(!SkyRes::Auto.coarse_for(&small, 1.0));
    assert!(SkyRes::Half.coarse_for(&small, 1.0) && !SkyRes::Full.coarse_for(&small, 1.0));
    // A 2 Mi-cell grid: coarse while κ·σ_t·max·2h ≤ the bound.
    let mut big = blob_scene(128, 3, 0.1, 5, Vec3::new(0.3, 0.2, 0.9)).unwrap();
    assert!(big.density.dims.cells() >= sky::AUTO_MIN_CELLS);
    let h = big.density.bbox.cell_size(big.density.dims).max_element();
    let max = big.occupancy.global_max();
    let sigma_at = |depth: f32| depth / (max * 2.0 * h);
    for (depth, coarse) in [(0.5 * sky::AUTO_MAX_DEPTH, true), (1.5 * sky::AUTO_MAX_DEPTH, false)] {
        big.medium = Medium::new(sigma_at(depth), 0.9).unwrap();
        assert_eq!(SkyRes::Auto.coarse_for(&big, 1.0), coarse, "depth {depth}");
        // What `auto` computes is the path it chose, bit for bit, and the two paths differ.
        let auto = at_res(&big, 6, 1.0, SkyRes::Auto);
        let (half, full) = (at_res(&big, 6, 1.0, SkyRes::Half), at_res(&big, 6, 1.0, SkyRes::Full));
        assert!(half[0] != full[0], "depth {depth}: the two paths agree");
        assert!(auto == if coarse { half } else { full }, "depth {depth}: auto took the other path");
    }
    // The diffusive κ counts: a thick medium with a small κ is thin for the sky.
    big.medium = Medium::new(sigma_at(4.0 * sky::AUTO_MAX_DEPTH), 0.9).unwrap();
    assert!(!SkyRes::Auto.coarse_for(&big, 1.0));
    assert!(SkyRes::Auto.coarse_for(&big, 0.2));
    // The Mitsuba check scene's cells (0.75 optical depths each, 1.5 per coarse cell).
    let mut thick = big.clone();
    thick.medium = Medium::new(0.75 / (max * h), 0.9).unwrap();
    assert!(!SkyRes::Auto.coarse_for(&thick, 1.0));
}

#[test]
fn light_models_take_sky_res() {
    let entries = || Catalog::new(PluginKind::LightModel, light::light_entries());
    let with = |name: &str, res: &str| {
        let p = Params::new().with("sky_res", Value::Text(res.into()));
        entries().create(name, &p)
    };
    let s = scene(61, Dims::new(33, 26, 20, 4.0).unwrap(), 4, 12.0, 0.5, false);
    for name in ["single", "mfs", "octaves", "escape"] {
        let has = entries().infos().any(|i| i.name == name && i.params.iter().any(|p| p.name == "sky_res"));
        assert!(has, "{name} has no sky_res");
        assert!(with(name, "3").is_err(), "{name}: sky_res = 3 accepted");
        let full = with(name, "1").unwrap().compute(&s).unwrap();
        let half = with(name, "2").unwrap().compute(&s).unwrap();
        // This grid is small: auto keeps the full sky, bit for bit.
        let auto = with(name, "auto").unwrap().compute(&s).unwrap();
        assert_eq!(auto, full, "{name}: auto on a small grid");
        assert_eq!(full.sun, half.sun, "{name}: the sun changed");
        assert_ne!(full.sky, half.sky, "{name}: sky_res = 2 did not change the sky");
        // The coarse path through the model equals the direct call (the model's κ).
        let kappa = if name == "single" || name == "mfs" {
            1.0
        } else {
            sky::diffusion_kappa(s.medium.albedo, s.phase.mean_cosine())
        };
        let direct =
            at_res(&s, if name == "single" || name == "octaves" { 14 } else { 6 }, kappa, SkyRes::Half);
        assert_eq!(half.sky, direct[0], "{name}: the model's coarse sky");
        // A second pass into the same volume and buffers gives the same values.
        let m = with(name, "2").unwrap();
        let mut v = m.compute(&s).unwrap();
        m.compute_into(&s, &mut v, Some(&s.occupancy)).unwrap();
        assert_eq!(v, half, "{name}: second pass");
    }
}

/// The coarse sky's error against the full-resolution sky as the optical depth of a coarse
/// cell grows (the measurements behind `sky::AUTO_MAX_DEPTH`; ignored: prints a table).
#[test]
#[ignore]
fn coarse_error_by_depth() {
    for n in [64, 128] {
        let mut s = blob_scene(n, 6, 0.15, 7, Vec3::new(-0.4, 0.5, 0.77)).unwrap();
        s.occupancy = Arc::new(Occupancy::build(&s.density, 4));
        let h = s.density.bbox.cell_size(s.density.dims).max_element();
        let max = s.occupancy.global_max();
        for depth in [0.125, 0.25, 0.5, 1.0, 2.0, 4.0] {
            s.medium = Medium::new(depth / (max * 2.0 * h), 0.9).unwrap();
            let full = at_res(&s, 6, 1.0, SkyRes::Full);
            let half = at_res(&s, 6, 1.0, SkyRes::Half);
            let (mut se, mut ss, mut ae, mut worst, mut cells) = (0.0f64, 0.0f64, 0.0f64, 0.0f32, 0usize);
            // Weighted by the density (what the eye pass integrates) and plain.
            let (mut we, mut ws) = (0.0f64, 0.0f64);
            light::for_each_occupied(&s, |c| {
                let e = (half[0][c] - full[0][c]) as f64;
                se += e * e;
                ss += (full[0][c] as f64).powi(2);
                ae += e.abs();
                worst = worst.max(e.abs() as f32);
                cells += 1;
                let w = s.density.data[c] as f64;
                we += w * e.abs();
                ws += w * full[0][c] as f64;
            });
            println!(
                "{n}³ coarse-cell depth {depth:5.3}: sky rel. RMSE {:6.3} %, mean |diff| {:.4}, max {:.3}, density-weighted rel. error {:6.3} %",
                100.0 * (se / ss).sqrt(),
                ae / cells as f64,
                worst,
                100.0 * we / ws
            );
        }
    }
}

/// The models' light volumes with the fine sky deferred (`LightVolume::defer_fine_sky`) and
/// without: `(name, params)` of each configuration the deferral tests run.
fn deferral_models() -> Vec<(&'static str, Params)> {
    let res2 = || Params::new().with("sky_res", Value::Text("2".into()));
    vec![
        ("mfs", res2()),
        ("mfs", res2().with("sky_directional", Value::Bool(false))),
        ("single", res2()),
        ("octaves", res2().with("sky_dirs", Value::Text("6".into()))),
        ("escape", res2()),
    ]
}

fn deferral_scenes() -> Vec<VolumeScene> {
    vec![
        scene(71, Dims::new(33, 26, 20, 4.0).unwrap(), 4, 12.0, 0.5, false),
        scene(72, Dims::new(21, 15, 11, 4.0).unwrap(), 3, 9.0, 0.3, false),
        scene(73, Dims::new(30, 18, 14, 4.0).unwrap(), 8, 14.0, 0.6, true),
        scene(74, Dims::new(9, 1, 7, 4.0).unwrap(), 2, 8.0, 0.2, false),
        scene(75, Dims::new(1, 1, 13, 4.0).unwrap(), 4, 8.0, 0.2, true),
        blob_scene(40, 4, 0.2, 3, Vec3::new(0.3, -0.2, 0.9)).unwrap(),
    ]
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// With the fine sky deferred and the coarse sky taken, a pass leaves `sky`/`sky_dir` empty
/// and the coarse field active; materialised, the volume equals the pass without deferral bit
/// for bit (every model with an occluded sky, with and without the directional sky), and so do
/// `CoarseSkyField::value`, `block` and `sample_sky` cell by cell and point by point.
#[test]
fn deferred_sky_materialises_to_the_fine_channels_bit_for_bit() {
    let entries = Catalog::new(PluginKind::LightModel, light::light_entries());
    for (si, s) in deferral_scenes().iter().enumerate() {
        let d = s.density.dims;
        for (name, params) in deferral_models() {
            let what = format!("scene {si} ({d}), {name} {params:?}");
            let m = entries.create(name, &params).unwrap();
            let fine = m.compute(s).unwrap();
            assert!(!fine.coarse_sky.is_active(), "{what}: not deferred");
            let mut v = LightVolume::new(d, s.density.bbox, vec![], vec![], vec![]);
            v.defer_fine_sky(true);
            m.compute_into(s, &mut v, None).unwrap();
            assert!(v.coarse_sky.is_active(), "{what}: the coarse sky was not kept");
            assert!(v.sky.is_empty() && v.sky_dir.iter().all(|c| c.is_empty()), "{what}: fine sky written");
            assert_eq!(bits(&v.sun), bits(&fine.sun), "{what}: sun");
            assert_eq!(bits(&v.ms), bits(&fine.ms), "{what}: ms");
            assert_eq!(v.has_sky_dir(), fine.has_sky_dir(), "{what}: directional");
            let c = &v.coarse_sky;
            let chans: Vec<&Vec<f32>> = [&fine.sky].into_iter().chain(fine.sky_dir.iter()).collect();
            let n = c.channels();
            assert_eq!(n, if fine.has_sky_dir() { 4 } else { 1 }, "{what}");
            // Cell by cell.
            let mut scratch = SkyRowScratch::default();
            let mut rng = SplitMix64::stream(si as u64, 9, 9, 9);
            for k in 0..d.nz {
                for j in 0..d.ny {
                    for i in 0..d.nx {
                        for (ch, f) in chans.iter().enumerate().take(n) {
                            let want = f[d.index(i, j, k)];
                            assert_eq!(
                                c.value(ch, i, j, k).to_bits(),
                                want.to_bits(),
                                "{what}: value {ch} at {i},{j},{k}"
                            );
                        }
                    }
                }
            }
            // Blocks of 5 × 5 rows (clamped at the edges) as the lit volume's fill reads them.
            for _ in 0..40 {
                let x0 = (rng.next_u64() % d.nx as u64) as usize;
                let len = 1 + (rng.next_u64() % (d.nx - x0).min(17) as u64) as usize;
                let (y0, z0) =
                    ((rng.next_u64() % d.ny as u64) as usize, (rng.next_u64() % d.nz as u64) as usize);
                let js: [usize; 5] = std::array::from_fn(|l| (y0 + l).min(d.ny - 1));
                let ks: [usize; 5] = std::array::from_fn(|l| (z0 + l).min(d.nz - 1));
                let mut out = vec![f32::NAN; 4 * 25 * len];
                c.block(x0, len, &js, &ks, &mut out, &mut scratch);
                for (lz, &k) in ks.iter().enumerate() {
                    for (ly, &j) in js.iter().enumerate() {
                        for x in 0..len {
                            for ch in 0..4 {
                                let want = if ch < n { chans[ch][d.index(x0 + x, j, k)] } else { 0.0 };
                                let got = out[4 * ((lz * 5 + ly) * len + x) + ch];
                                assert_eq!(
                                    got.to_bits(),
                                    want.to_bits(),
                                    "{what}: block {ch} at {},{j},{k}",
                                    x0 + x
                                );
                            }
                        }
                    }
                }
            }
            // The sky lookup reads the coarse field as the fine channels.
            let b = s.density.bbox;
            for _ in 0..200 {
                let t = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 1.1 - Vec3::splat(0.05);
                let p = b.min + t * b.size();
                let dir = Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.5, rng.next_f32() - 0.5)
                    .normalize_or(Vec3::Z);
                let (a, f) = (v.sample_sky(p, dir, 0.4), fine.sample_sky(p, dir, 0.4));
                assert_eq!(a.to_bits(), f.to_bits(), "{what}: sample_sky at {p:?}");
            }
            let mut mat = v.clone();
            mat.materialise_sky().unwrap();
            assert!(!mat.coarse_sky.is_active(), "{what}: still coarse after materialising");
            assert_eq!(bits(&mat.sky), bits(&fine.sky), "{what}: materialised sky");
            for a in 0..3 {
                assert_eq!(bits(&mat.sky_dir[a]), bits(&fine.sky_dir[a]), "{what}: materialised sky_dir {a}");
            }
        }
    }
}

/// The flag changes nothing where the sky is not coarse: off (the default), with the full sky
/// (`sky_res` 1, or `auto` on a small grid), with an unoccluded sky, and with `octaves`'
/// diffuse term (which reads the fine sky). Passes alternating the flag into one volume give
/// each pass's values; thread counts 1, 2 and 3 give the same coarse field.
#[test]
fn deferral_only_where_the_coarse_sky_is_taken() {
    let entries = Catalog::new(PluginKind::LightModel, light::light_entries());
    let s = scene(81, Dims::new(33, 26, 20, 4.0).unwrap(), 4, 12.0, 0.5, false);
    let d = s.density.dims;
    let t = |k: &str, v: &str| (k.to_string(), Value::Text(v.into()));
    let cases: Vec<(&str, Vec<(String, Value)>)> = vec![
        ("mfs", vec![t("sky_res", "1")]),
        ("mfs", vec![t("sky_res", "auto")]),
        ("single", vec![t("sky", "unoccluded")]),
        ("octaves", vec![t("sky_res", "2"), ("diffuse".into(), Value::Float(1.0))]),
    ];
    for (name, kv) in cases {
        let params = kv.into_iter().fold(Params::new(), |p, (k, v)| p.with(&k, v));
        let m = entries.create(name, &params).unwrap();
        let want = m.compute(&s).unwrap();
        let mut v = LightVolume::new(d, s.density.bbox, vec![], vec![], vec![]);
        v.defer_fine_sky(true);
        m.compute_into(&s, &mut v, None).unwrap();
        assert!(!v.coarse_sky.is_active(), "{name} {params:?}: deferred");
        v.defer_fine_sky(false);
        assert_eq!(v, want, "{name} {params:?}");
    }
    // Alternating passes into one volume and one model (its kept buffers).
    let m = entries.create("mfs", &Params::new().with("sky_res", Value::Text("2".into()))).unwrap();
    let fine = m.compute(&s).unwrap();
    let mut v = LightVolume::new(d, s.density.bbox, vec![], vec![], vec![]);
    let mut first = None;
    for on in [true, false, true, true, false] {
        v.defer_fine_sky(on);
        m.compute_into(&s, &mut v, Some(&s.occupancy)).unwrap();
        assert_eq!(v.coarse_sky.is_active(), on);
        let mut mat = v.clone();
        mat.materialise_sky().unwrap();
        mat.defer_fine_sky(false);
        let mut f = fine.clone();
        f.coarse_sky = mat.coarse_sky.clone();
        assert_eq!(mat, f, "pass with defer = {on}");
        if on {
            let c = v.coarse_sky.clone();
            assert!(first.get_or_insert_with(|| c.clone()) == &c, "a second deferred pass differs");
        }
    }
    for threads in [1, 2, 3] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let mut w = LightVolume::new(d, s.density.bbox, vec![], vec![], vec![]);
        w.defer_fine_sky(true);
        pool.install(|| m.compute_into(&s, &mut w, None)).unwrap();
        assert!(first.as_ref() == Some(&w.coarse_sky), "{threads} threads");
    }
    // A field that does not fit the volume's grid is an error, not a panic.
    let mut bad = LightVolume::new(d, s.density.bbox, vec![], vec![], vec![]);
    bad.defer_fine_sky(true);
    m.compute_into(&s, &mut bad, None).unwrap();
    bad.dims = Dims::new(d.nx + 1, d.ny, d.nz, 4.0).unwrap();
    assert!(bad.materialise_sky().is_err());
    assert_eq!(bad.sample_sky(0.5 * (s.density.bbox.min + s.density.bbox.max), Vec3::Z, 0.3), 0.0);
}
