//! Kernels against a direct reference convolution, fading, occupancy and incremental updates.

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, BitGrid, Catalog, Dims, Params, PluginKind, Value};
use nimbus_density::kernel::Shape;
use nimbus_density::{
    kernel_entries, smooth, Boundary, DensityBuilder, DensityGrid, KernelSpec, Occupancy, Source,
};

fn random_bits(d: Dims, p: f32, r: &mut SplitMix64) -> BitGrid {
    let mut g = BitGrid::zeros(d);
    for k in 0..d.nz {
        for j in 0..d.ny {
            for i in 0..d.nx {
                if r.next_f32() < p {
                    g.set(i, j, k, true);
                }
            }
        }
    }
    g
}

fn kernels() -> Vec<KernelSpec> {
    let mut v = Vec::new();
    for b in [Boundary::Zero, Boundary::Periodic] {
        v.push(KernelSpec::boxed(1, b).unwrap());
        v.push(KernelSpec::boxed(2, b).unwrap());
        v.push(KernelSpec::boxed(3, b).unwrap()); // counts above a byte: the 16-bit lanes
        v.push(KernelSpec::gaussian(2, 1.0, b).unwrap());
        v.push(KernelSpec::gaussian(3, 1.7, b).unwrap());
        v.push(KernelSpec::gaussian(5, 2.5, b).unwrap()); // beyond the x-pass table
        v.push(KernelSpec::metaball(2.0, b).unwrap());
        v.push(KernelSpec::metaball(3.5, b).unwrap());
    }
    v
}

fn wrap(c: i64, n: usize, periodic: bool) -> Option<usize> {
    if periodic {
        Some(c.rem_euclid(n as i64) as usize)
    } else {
        (c >= 0 && c < n as i64).then_some(c as usize)
    }
}

/// Direct convolution in f64: Σ w(d)·s(x + d) / Σ w(d). For box kernels also the exact count.
fn reference(k: &KernelSpec, src: &Source) -> (Vec<f64>, Vec<u32>) {
    let d = src.dims();
    let r = k.radius as i64;
    let periodic = k.boundary == Boundary::Periodic;
    let total: f64 = (-r..=r)
        .flat_map(|z| (-r..=r).flat_map(move |y| (-r..=r).map(move |x| (x, y, z))))
        .map(|(x, y, z)| k.weight(x, y, z) as f64)
        .sum();
    let taps: Vec<(i64, i64, i64, f64)> = (-r..=r)
        .flat_map(|z| (-r..=r).flat_map(move |y| (-r..=r).map(move |x| (x, y, z))))
        .map(|(x, y, z)| (x, y, z, k.weight(x, y, z) as f64))
        .collect();
    let mut out = vec![0.0; d.cells()];
    let mut counts = vec![0u32; d.cells()];
    for kk in 0..d.nz {
        for j in 0..d.ny {
            for i in 0..d.nx {
                let (mut s, mut c) = (0.0f64, 0u32);
                for &(dx, dy, dz, w) in &taps {
                    let (Some(x), Some(y), Some(z)) = (
                        wrap(i as i64 + dx, d.nx, periodic),
                        wrap(j as i64 + dy, d.ny, periodic),
                        wrap(kk as i64 + dz, d.nz, periodic),
                    ) else {
                        continue;
                    };
                    if src.cld.get(x, y, z) {
                        s += w * src.value(x, y, z) as f64;
                        c += 1;
                    }
                }
                out[d.index(i, j, kk)] = s / total;
                counts[d.index(i, j, kk)] = c;
            }
        }
    }
    (out, counts)
}

/// Float rounding bound: each of the sums adds at most `terms` products of values ≤ 1, each
/// step rounding by at most 2⁻²⁴ relative, plus the final division.
fn bound(k: &KernelSpec) -> f64 {
    let n = (2 * k.radius + 1) as f64;
    let terms = match k.shape {
        Shape::Separable(_) => 3.0 * n,
        Shape::Full(_) => n * n * n,
    };
    (terms + 2.0) * 2f64.powi(-24) * 2.0
}

fn bbox(d: Dims) -> Bbox {
    Bbox::unit_cells(d)
}

#[test]
fn kernels_match_direct_convolution() {
    let mut r = SplitMix64::new(1);
    let shapes = [(13, 9, 11), (70, 5, 6), (3, 4, 2), (129, 3, 9)];
    for k in kernels() {
        for (n, &(nx, ny, nz)) in shapes.iter().enumerate() {
            let d = Dims::new(nx, ny, nz, 4.0).unwrap();
            let p = [0.1, 0.5, 0.9, 0.3][n];
            let cld = random_bits(d, p, &mut r);
            let src = Source::new(&cld);
            let got = smooth(&k, &src, bbox(d)).unwrap();
            let (want, counts) = reference(&k, &src);
            let tol = bound(&k);
            for c in 0..d.cells() {
                let g = got.data[c];
                assert!((0.0..=1.0).contains(&g), "{} {:?}: {g} out of [0, 1]", k.name, k.boundary);
                assert!(
                    (g as f64 - want[c]).abs() <= tol,
                    "{} {:?} {d} cell {c}: {g} vs {}",
                    k.name,
                    k.boundary,
                    want[c]
                );
                if k.name.starts_with("box") {
                    let n3 = (2 * k.radius + 1).pow(3) as f32;
                    assert_eq!(g, counts[c] as f32 / n3, "{} must be exact", k.name);
                }
            }
        }
    }
}

#[test]
fn sparse_fields_wrap_across_partial_tiles() {
    // 33 cells: the last tile holds one cell, so a wrap of 2 cells reaches two tiles back.
    for (n, k) in kernels().into_iter().enumerate() {
        for c in [0, 32] {
            let axis = (n + c) % 3;
            let mut size = [12; 3];
            size[axis] = 33;
            let d = Dims::new(size[0], size[1], size[2], 4.0).unwrap();
            let mut at = [5; 3];
            at[axis] = c;
            let mut cld = BitGrid::zeros(d);
            cld.set(at[0], at[1], at[2], true);
            let src = Source::new(&cld);
            let got = smooth(&k, &src, bbox(d)).unwrap();
            let (want, _) = reference(&k, &src);
            for n in 0..d.cells() {
                assert!(
                    (got.data[n] as f64 - want[n]).abs() <= bound(&k),
                    "{} {:?} cloud at {c}, cell {n}",
                    k.name,
                    k.boundary
                );
            }
        }
    }
}

#[test]
fn fading_matches_reference_and_reduces_to_plain() {
    let mut r = SplitMix64::new(2);
    let d = Dims::new(21, 10, 9, 4.0).unwrap();
    for k in kernels() {
        let cld = random_bits(d, 0.5, &mut r);
        let timer = vec![random_bits(d, 0.4, &mut r), random_bits(d, 0.4, &mut r)];
        let src = Source::with_fade(&cld, &timer, 3);
        let got = smooth(&k, &src, bbox(d)).unwrap();
        let (want, _) = reference(&k, &src);
        for c in 0..d.cells() {
            assert!((got.data[c] as f64 - want[c]).abs() <= bound(&k), "{} fade cell {c}", k.name);
        }
        // No cell counting down: fading changes nothing, bit for bit.
        let zero = vec![BitGrid::zeros(d), BitGrid::zeros(d)];
        let plain = smooth(&k, &Source::new(&cld), bbox(d)).unwrap();
        assert_eq!(smooth(&k, &Source::with_fade(&cld, &zero, 3), bbox(d)).unwrap(), plain);
    }
    let cld = BitGrid::zeros(d);
    let bad = vec![BitGrid::zeros(Dims::new(4, 4, 4, 1.0).unwrap())];
    assert!(smooth(&kernels()[0], &Source::with_fade(&cld, &bad, 3), bbox(d)).is_err());
    assert!(smooth(&kernels()[0], &Source::with_fade(&cld, &[], 0), bbox(d)).is_err());
}

#[test]
fn solid_block_has_density_one_inside() {
    let d = Dims::new(40, 24, 24, 4.0).unwrap();
    let mut cld = BitGrid::zeros(d);
    for k in 2..22 {
        for j in 2..22 {
            for i in 3..37 {
                cld.set(i, j, k, true);
            }
        }
    }
    for k in kernels() {
        let g = smooth(&k, &Source::new(&cld), bbox(d)).unwrap();
        let r = k.radius;
        assert_eq!(g.at(20, 12, 12), 1.0, "{}", k.name);
        assert_eq!(g.at(3 + r, 2 + r, 2 + r), 1.0, "{}", k.name);
        assert!(g.at(3 + r - 1, 12, 12) < 1.0 || r == 0, "{}", k.name);
        assert!(g.max_value() <= 1.0);
    }
    // Fully solid grid: periodic stays 1 everywhere, zero boundary falls off at the edges.
    let mut full = BitGrid::zeros(d);
    full.words_mut().iter_mut().for_each(|w| *w = !0);
    full.clear_padding();
    let per =
        smooth(&KernelSpec::gaussian(2, 1.0, Boundary::Periodic).unwrap(), &Source::new(&full), bbox(d))
            .unwrap();
    assert!(per.data.iter().all(|&v| v == 1.0));
    let zero = smooth(&KernelSpec::boxed(1, Boundary::Zero).unwrap(), &Source::new(&full), bbox(d)).unwrap();
    assert_eq!(zero.at(0, 0, 0), 8.0 / 27.0);
}

/// Random world points; every trilinear sample must be ≤ its brick's majorant, and zero where
/// the brick is empty.
fn check_conservative(g: &DensityGrid, occ: &Occupancy, r: &mut SplitMix64, samples: usize) {
    let d = g.dims;
    let h = g.bbox.cell_size(d);
    for _ in 0..samples {
        // Mix uniform points with points at cell and brick boundaries.
        let mut p = g.bbox.min + g.bbox.size() * Vec3::new(r.next_f32(), r.next_f32(), r.next_f32());
        if r.next_u64() % 3 == 0 {
            let b = occ.brick as f32;
            let snap = |v: f32, hh: f32, m: f32| m + ((v - m) / (hh * b)).round() * hh * b;
            p = Vec3::new(
                snap(p.x, h.x, g.bbox.min.x),
                snap(p.y, h.y, g.bbox.min.y),
                snap(p.z, h.z, g.bbox.min.z),
            )
            .clamp(g.bbox.min, g.bbox.max);
        }
        let c = (p - g.bbox.min) / h;
        // The brick a tracer would look up: the cell holding p; a point exactly on a cell
        // boundary belongs to either side, so check both.
        let cells = |v: f32, n: usize| {
            let lo = (v.floor() as i64).clamp(0, n as i64 - 1) as usize;
            let hi = ((v.ceil() as i64) - 1).clamp(0, n as i64 - 1) as usize;
            [lo, hi]
        };
        let s = g.sample(p);
        for &i in &cells(c.x, d.nx) {
            for &j in &cells(c.y, d.ny) {
                for &k in &cells(c.z, d.nz) {
                    let m = occ.cell_majorant(i, j, k);
                    assert!(s <= m, "sample {s} at {p} above majorant {m} of cell ({i},{j},{k})");
                }
            }
        }
    }
}

#[test]
fn occupancy_is_conservative_and_matches_grid_build() {
    let mut r = SplitMix64::new(3);
    for (n, k) in kernels().into_iter().enumerate() {
        let d = Dims::new(20 + n % 5, 17, 12 + n % 3, 4.0).unwrap();
        let bb = Bbox::new(Vec3::new(-1.0, 0.5, 0.0), Vec3::new(2.0, 1.5, 0.7)).unwrap();
        // Sparse blobs so empty bricks exist next to dense ones.
        let mut cld = BitGrid::zeros(d);
        for _ in 0..3 {
            let (ci, cj, ck) = (
                (r.next_u64() % d.nx as u64) as usize,
                (r.next_u64() % d.ny as u64) as usize,
                (r.next_u64() % d.nz as u64) as usize,
            );
            for kk in ck.saturating_sub(2)..(ck + 2).min(d.nz) {
                for j in cj.saturating_sub(2)..(cj + 2).min(d.ny) {
                    for i in ci.saturating_sub(3)..(ci + 3).min(d.nx) {
                        if r.next_f32() < 0.8 {
                            cld.set(i, j, kk, true);
                        }
                    }
                }
            }
        }
        for brick in [2, 4, 8] {
            let mut b = DensityBuilder::new(k.clone(), d, bb, brick).unwrap();
            b.rebuild(&Source::new(&cld)).unwrap();
            check_conservative(b.grid(), b.occupancy(), &mut r, 3000);
            assert_eq!(&Occupancy::build(b.grid(), brick), b.occupancy());
            if k.boundary == Boundary::Zero && brick == 2 {
                assert!(b.occupancy().occupied() < b.occupancy().max.len(), "some bricks must be empty");
            }
        }
    }
}

#[test]
fn imported_grid_occupancy_is_conservative() {
    let mut r = SplitMix64::new(4);
    for _ in 0..10 {
        let d = Dims::new(9 + (r.next_u64() % 9) as usize, 7, 11, 4.0).unwrap();
        let data: Vec<f32> =
            (0..d.cells()).map(|_| if r.next_f32() < 0.8 { 0.0 } else { r.next_f32() * 10.0 }).collect();
        let g = DensityGrid::from_data(d, Bbox::unit_cells(d), data).unwrap();
        for brick in [1, 3, 4] {
            check_conservative(&g, &Occupancy::build(&g, brick), &mut r, 2000);
        }
    }
}

#[test]
fn incremental_updates_equal_full_rebuilds() {
    let mut r = SplitMix64::new(5);
    for (n, k) in kernels().into_iter().enumerate() {
        let d = Dims::new([33, 70, 16][n % 3], 19, 14, 4.0).unwrap();
        let bb = bbox(d);
        let fade = n % 2 == 0;
        let mut cld = random_bits(d, 0.2, &mut r);
        let mut timer = vec![random_bits(d, 0.3, &mut r), random_bits(d, 0.3, &mut r)];
        let mut inc = DensityBuilder::new(k.clone(), d, bb, [4, 8][n % 2]).unwrap();
        for step in 0..6 {
            // A few flips, sometimes at the grid edges, sometimes many.
            let flips = if step == 3 { 400 } else { 1 + (r.next_u64() % 6) as usize };
            for _ in 0..flips {
                let (i, j, kk) = if r.next_u64() % 2 == 0 {
                    (0, (r.next_u64() % d.ny as u64) as usize, d.nz - 1)
                } else {
                    (
                        (r.next_u64() % d.nx as u64) as usize,
                        (r.next_u64() % d.ny as u64) as usize,
                        (r.next_u64() % d.nz as u64) as usize,
                    )
                };
                if r.next_u64() % 3 == 0 && fade {
                    let v = timer[1].get(i, j, kk);
                    timer[1].set(i, j, kk, !v);
                } else {
                    let v = cld.get(i, j, kk);
                    cld.set(i, j, kk, !v);
                }
            }
            let src = if fade { Source::with_fade(&cld, &timer, 3) } else { Source::new(&cld) };
            let st = inc.update(&src).unwrap();
            let mut full = DensityBuilder::new(k.clone(), d, bb, inc.occupancy().brick).unwrap();
            full.rebuild(&src).unwrap();
            assert_eq!(inc.grid(), full.grid(), "{} step {step}", k.name);
            assert_eq!(inc.occupancy(), full.occupancy(), "{} step {step}", k.name);
            if step > 0 {
                assert!(!st.full, "{} step {step}: {st:?}", k.name);
            }
        }
        // No change: nothing recomputed.
        let src = if fade { Source::with_fade(&cld, &timer, 3) } else { Source::new(&cld) };
        assert_eq!(inc.update(&src).unwrap().tiles, 0);
        // Changing the fade setting rebuilds fully.
        assert!(inc.update(&Source::with_fade(&cld, &timer, 5)).unwrap().full);
    }
}

#[test]
fn one_changed_cell_recomputes_one_tile() {
    let d = Dims::new(64, 64, 64, 4.0).unwrap();
    let mut cld = random_bits(d, 0.3, &mut SplitMix64::new(7));
    let mut b = DensityBuilder::new(KernelSpec::boxed(1, Boundary::Zero).unwrap(), d, bbox(d), 4).unwrap();
    b.rebuild(&Source::new(&cld)).unwrap();
    let v = cld.get(20, 20, 20);
    cld.set(20, 20, 20, !v);
    let st = b.update(&Source::new(&cld)).unwrap();
    // Density changes in cells 19..=21, majorants one cell further: all in tile 2 on every axis.
    assert_eq!((st.tiles, st.full), (1, false));
    // At a tile corner the change reaches 8 tiles.
    let v = cld.get(16, 16, 16);
    cld.set(16, 16, 16, !v);
    assert_eq!(b.update(&Source::new(&cld)).unwrap().tiles, 8);
}

#[test]
fn kernels_from_the_catalog_smooth() {
    let c = Catalog::new(PluginKind::Kernel, kernel_entries());
    let d = Dims::new(10, 10, 10, 4.0).unwrap();
    let cld = random_bits(d, 0.5, &mut SplitMix64::new(6));
    for name in c.names() {
        let k = c.create(name, &Params::new().with("boundary", Value::Text("periodic".into()))).unwrap();
        let g = smooth(&k, &Source::new(&cld), bbox(d)).unwrap();
        assert!(g.max_value() > 0.0 && g.max_value() <= 1.0);
    }
    let wrong = DensityBuilder::new(
        KernelSpec::boxed(1, Boundary::Zero).unwrap(),
        Dims::new(5, 5, 5, 4.0).unwrap(),
        bbox(d),
        4,
    )
    .unwrap()
    .rebuild(&Source::new(&cld));
    assert!(wrong.is_err());
    assert!(DensityBuilder::new(KernelSpec::boxed(1, Boundary::Zero).unwrap(), d, bbox(d), 5).is_err());
}

#[test]
fn blended_occupancy_bounds_blended_samples() {
    let mut r = SplitMix64::new(8);
    let d = Dims::new(26, 18, 13, 4.0).unwrap();
    let bb = Bbox::new(Vec3::new(0.0, -1.0, 0.0), Vec3::new(2.6, 0.8, 1.3)).unwrap();
    let k = KernelSpec::gaussian(2, 1.3, Boundary::Zero).unwrap();
    for _ in 0..4 {
        let (a, b) = (random_bits(d, 0.05, &mut r), random_bits(d, 0.05, &mut r));
        let mut ba = DensityBuilder::new(k.clone(), d, bb, 4).unwrap();
        let mut bbld = DensityBuilder::new(k.clone(), d, bb, 4).unwrap();
        ba.rebuild(&Source::new(&a)).unwrap();
        bbld.rebuild(&Source::new(&b)).unwrap();
        for alpha in [0.0, 1.0, r.next_f32()] {
            let g = nimbus_density::blend(ba.grid(), bbld.grid(), alpha).unwrap();
            let o = Occupancy::blend(ba.occupancy(), bbld.occupancy(), alpha).unwrap();
            check_conservative(&g, &o, &mut r, 3000);
            if alpha == 0.0 {
                assert_eq!(&o, ba.occupancy());
            }
            assert!(Occupancy::blend(ba.occupancy(), bbld.occupancy(), f32::NAN).is_err());
        }
    }
}

#[test]
fn fading_follows_the_automaton_countdown() {
    use nimbus_automaton::{Automaton, ExtMode, RuleSpec, StepForcing};
    let d = Dims::new(40, 30, 16, 4.0).unwrap();
    let mut rule = RuleSpec::fan2014();
    rule.t_ext = 4;
    let mut auto = Automaton::new(&rule, d, 3).unwrap();
    // Extinction seeded into ext (Fan 2014), so cells run their countdown.
    auto.forcing = StepForcing::default_for(d);
    auto.forcing.ext_mode = ExtMode::Seed;
    let mut dying = 0;
    for _ in 0..12 {
        auto.step().unwrap();
        let st = &auto.state;
        let src = Source::with_fade(&st.cld, &st.timer, st.t_ext);
        for kk in 0..d.nz {
            for j in 0..d.ny {
                for i in 0..d.nx {
                    // The automaton's own account: remaining / T_ext for dying cells, else 1.
                    let rem = st.remaining(i, j, kk);
                    let want = match (st.cld.get(i, j, kk), rem) {
                        (false, _) => 0.0,
                        (true, 0) => 1.0,
                        (true, c) => c as f32 / st.t_ext as f32,
                    };
                    assert_eq!(src.value(i, j, kk), want, "cell ({i},{j},{kk})");
                    dying += (want > 0.0 && want < 1.0) as usize;
                }
            }
        }
    }
    assert!(dying > 0, "the run must have dying cells to test fading");
}

/// Rebuilds and incremental updates give the same bits on 1 and 3 threads (sparse fields, so
/// tile skipping and clearing are exercised, and a dense one).
#[test]
fn outputs_do_not_depend_on_thread_count() {
    let d = Dims::new(70, 37, 29, 4.0).unwrap();
    let mut r = SplitMix64::new(99);
    let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
    let (one, three) = (pool(1), pool(3));
    for p in [0.002, 0.3] {
        let a = random_bits(d, p, &mut r);
        let b = random_bits(d, p, &mut r);
        let ks = [
            KernelSpec::boxed(1, Boundary::Zero).unwrap(),
            KernelSpec::boxed(2, Boundary::Periodic).unwrap(),
            KernelSpec::gaussian(2, 1.0, Boundary::Zero).unwrap(),
            KernelSpec::metaball(2.0, Boundary::Periodic).unwrap(),
        ];
        for k in ks {
            for brick in [4, 8] {
                let run = || {
                    let mut bl = DensityBuilder::new(k.clone(), d, bbox(d), brick).unwrap();
                    bl.rebuild(&Source::new(&a)).unwrap();
                    let first = bl.clone().into_parts();
                    bl.update(&Source::new(&b)).unwrap();
                    (first, bl.into_parts())
                };
                assert_eq!(one.install(run), three.install(run), "{} p {p} brick {brick}", k.name);
            }
        }
    }
}

/// An update with thousands of changed words (marked in parallel chunks) equals a rebuild,
/// with both boundaries.
#[test]
fn large_incremental_updates_equal_full_rebuilds() {
    let mut r = SplitMix64::new(11);
    for (n, k) in kernels().into_iter().enumerate() {
        let d = Dims::new(150, 64, 40, 4.0).unwrap();
        let bb = bbox(d);
        let mut cld = random_bits(d, 0.05, &mut r);
        let mut inc = DensityBuilder::new(k.clone(), d, bb, 4).unwrap();
        inc.update(&Source::new(&cld)).unwrap();
        for _ in 0..20_000 {
            let (i, j, kk) = (
                (r.next_u64() % d.nx as u64) as usize,
                (r.next_u64() % d.ny as u64) as usize,
                (r.next_u64() % d.nz as u64) as usize,
            );
            let v = cld.get(i, j, kk);
            cld.set(i, j, kk, !v);
        }
        let st = inc.update(&Source::new(&cld)).unwrap();
        assert!(!st.full, "{} {st:?}", k.name);
        let mut full = DensityBuilder::new(k.clone(), d, bb, 4).unwrap();
        full.rebuild(&Source::new(&cld)).unwrap();
        assert_eq!(inc.grid(), full.grid(), "{} ({n})", k.name);
        assert_eq!(inc.occupancy(), full.occupancy(), "{} ({n})", k.name);
    }
}

/// Naive f32 reference of a separable kernel, in the order of operations every path uses (so
/// it is bit-exact, not within a bound): per cell, x sums Σ_dx w·s in ascending dx, then
/// Σ_dy w·(x sum), then Σ_dz w·(y sum), each from 0.0, divided by the total summed the same way.
fn separable_reference(w: &[f32], periodic: bool, src: &Source) -> Vec<f32> {
    let d = src.dims();
    let r = (w.len() / 2) as i64;
    let xsum = |f: &dyn Fn(usize) -> f32| w.iter().enumerate().fold(0.0f32, |a, (t, &wt)| a + wt * f(t));
    let wx_sum = xsum(&|_| 1.0);
    let total = w.iter().fold(0.0f32, |a, &wz| a + wz * w.iter().fold(0.0f32, |b, &wy| b + wy * wx_sum));
    let s = |i: i64, j: i64, k: i64| -> f32 {
        match (wrap(i, d.nx, periodic), wrap(j, d.ny, periodic), wrap(k, d.nz, periodic)) {
            (Some(i), Some(j), Some(k)) => src.value(i, j, k),
            _ => 0.0,
        }
    };
    let mut out = vec![0.0f32; d.cells()];
    for k in 0..d.nz as i64 {
        for j in 0..d.ny as i64 {
            for i in 0..d.nx as i64 {
                let z = xsum(&|dz| {
                    xsum(&|dy| xsum(&|dx| s(i + dx as i64 - r, j + dy as i64 - r, k + dz as i64 - r)))
                });
                out[d.index(i as usize, j as usize, k as usize)] = z / total;
            }
        }
    }
    out
}

/// Majorants from a grid by definition: the largest value over each brick dilated by one cell,
/// inflated (what `Occupancy::build` computes; compared bit for bit with the builder's).
fn majorants_reference(g: &DensityGrid, brick: usize) -> Vec<f32> {
    Occupancy::build(g, brick).max
}

/// The Gaussian (every radius with an x-pass table and one beyond) equals the naive f32
/// reference bit for bit, with and without fading, both boundaries, sizes not divisible by
/// the tile, random sparse and dense fields, and its majorants equal `Occupancy::build`'s;
/// updates from a random earlier state give the same bits on 1 to 4 threads.
#[test]
fn separable_kernels_are_bit_exact() {
    let mut r = SplitMix64::new(31);
    let shapes = [(13, 9, 11), (70, 5, 6), (3, 4, 2), (29, 17, 19)];
    let pools: Vec<_> =
        (1..=4).map(|n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap()).collect();
    let mut case = 0;
    for b in [Boundary::Zero, Boundary::Periodic] {
        for (radius, sigma) in [(1, 0.8), (2, 1.0), (3, 1.7), (2, 0.45), (4, 2.0)] {
            let k = KernelSpec::gaussian(radius, sigma, b).unwrap();
            let Shape::Separable(w) = &k.shape else { unreachable!() };
            for &(nx, ny, nz) in &shapes {
                case += 1;
                let d = Dims::new(nx, ny, nz, 4.0).unwrap();
                let p = [0.02, 0.15, 0.5, 0.9][case % 4];
                let (cld, old) = (random_bits(d, p, &mut r), random_bits(d, p, &mut r));
                let timer = [random_bits(d, 0.4, &mut r), random_bits(d, 0.4, &mut r)];
                for fade in [false, true] {
                    let src = if fade { Source::with_fade(&cld, &timer, 3) } else { Source::new(&cld) };
                    let want = separable_reference(w, b == Boundary::Periodic, &src);
                    let brick = [4, 8, 2][case % 3];
                    let pool = &pools[case % 4];
                    let got = pool.install(|| {
                        let mut bl = DensityBuilder::new(k.clone(), d, bbox(d), brick).unwrap();
                        let old_src =
                            if fade { Source::with_fade(&old, &timer, 3) } else { Source::new(&old) };
                        bl.rebuild(&old_src).unwrap();
                        bl.update(&src).unwrap();
                        bl
                    });
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    let what = format!("r {radius} σ {sigma} {b:?} {d} fade {fade} p {p}");
                    assert_eq!(bits(&got.grid().data), bits(&want), "{what}");
                    assert_eq!(
                        bits(&got.occupancy().max),
                        bits(&majorants_reference(got.grid(), brick)),
                        "{what}"
                    );
                }
            }
        }
    }
}
