//! The SIMD builds of the light kernels give the same bits: the plane sweeps (the sun sweep of
//! `mfs` and `single integrator=sweep`, the 14-direction sky's plane sweeps) and `escape`'s
//! per-cell pass in AVX-512, AVX2 and SSE2, the six-direction axis sky and `escape`'s lattice
//! rows in AVX2 and SSE2 — the sweeps with one worker and with split planes — the coarse sky's
//! row and block interpolation, and `escape`'s vector logarithm. One test in its own process: the build switches are process-wide.

use glam::Vec3;
use nimbus_core::{Catalog, Params, PluginKind, Value};
use nimbus_illumination::light::{self, bench::blob_scene, sky::SkyRowScratch, LightVolume};
use nimbus_illumination::VolumeScene;

fn bits(v: &LightVolume) -> Vec<u32> {
    v.sun.iter().chain(&v.ms).chain(&v.sky).chain(v.sky_dir.iter().flatten()).map(|x| x.to_bits()).collect()
}

fn model(name: &str, kv: &[(&str, &str)]) -> std::sync::Arc<dyn light::LightModel> {
    let mut p = Params::new();
    for (k, v) in kv {
        p.insert(k, Value::Text(v.to_string()));
    }
    Catalog::new(PluginKind::LightModel, light::light_entries()).create(name, &p).unwrap()
}

/// A blob scene of `n`³ cells lit from `sun`, with `brick`³ occupancy bricks.
fn scene(n: usize, sun: Vec3, brick: usize) -> VolumeScene {
    let mut s = blob_scene(n, 6, 0.15, 7, sun).unwrap();
    s.occupancy = std::sync::Arc::new(nimbus_density::Occupancy::build(&s.density, brick));
    s
}

/// Light `s` with each model of `models` in every build, for each minimum split area of
/// `splits`, and require the same bits (and a light volume that is not empty).
fn assert_builds_agree(s: &VolumeScene, n: usize, models: &[(&str, Vec<(&str, &str)>)], splits: &[usize]) {
    for (name, kv) in models {
        let m = model(name, kv);
        for &split in splits {
            light::sweep::set_min_split_area(split);
            let run = |no512: bool, portable: bool| {
                light::sweep::force_no_avx512(no512);
                light::sweep::force_portable(portable);
                let b = bits(&m.compute(s).unwrap());
                light::sweep::force_no_avx512(false);
                light::sweep::force_portable(false);
                b
            };
            let best = run(false, false);
            assert!(best.iter().any(|&b| b != 0), "{name} {kv:?} {n}: an empty light volume");
            assert!(
                best == run(true, false),
                "{name} {kv:?} {n} split {split}: AVX-512 and AVX2 builds differ"
            );
            assert!(best == run(false, true), "{name} {kv:?} {n} split {split}: SIMD and SSE2 builds differ");
        }
        light::sweep::set_min_split_area(light::sweep::MIN_SPLIT_AREA);
    }
}

#[test]
fn simd_builds_are_bit_identical() {
    // The sweeps: z-dominant, x-dominant (strided output rows) and downward suns; 8³ and 4³
    // bricks; odd sizes (rows that are not whole vectors); one worker and split planes.
    let sweeps = [
        ("mfs", vec![("sky", "none")]),
        ("mfs", vec![("sky", "none"), ("form", "harris")]),
        ("mfs", vec![]),
        ("mfs", vec![("sky_dirs", "14")]),
        ("single", vec![("integrator", "sweep"), ("sky", "none")]),
    ];
    for (n, sun, brick) in [
        (40, Vec3::new(-0.4, 0.5, 0.77), 8),
        (37, Vec3::new(0.9, -0.3, 0.2), 4),
        (45, Vec3::new(0.2, -0.1, -0.97), 8),
    ] {
        assert_builds_agree(&scene(n, sun, brick), n, &sweeps, &[usize::MAX, 0]);
    }
    // `escape`: z-dominant and x-dominant suns (contiguous and strided lattice output), 8³ and
    // 4³ bricks, odd sizes (runs that are not whole vectors).
    let escapes = [
        ("escape", vec![]),
        ("escape", vec![("coarse", "1"), ("h", "0")]),
        ("escape", vec![("p", "1.5"), ("sky", "none")]),
        ("single", vec![("integrator", "lattice")]),
    ];
    for (n, sun, brick) in [(40, Vec3::new(-0.4, 0.5, 0.77), 8), (37, Vec3::new(0.9, -0.3, 0.2), 4)] {
        assert_builds_agree(&scene(n, sun, brick), n, &escapes, &[light::sweep::MIN_SPLIT_AREA]);
    }
    // The coarse sky kept coarse (`defer_fine_sky`): its block interpolation and the
    // materialised channels in every build, on 8³ and 4³ bricks and odd sizes.
    for (n, sun, brick) in [(40, Vec3::new(-0.4, 0.5, 0.77), 8), (37, Vec3::new(0.9, -0.3, 0.2), 4)] {
        let s = scene(n, sun, brick);
        let m = model("mfs", &[("sky_res", "2")]);
        let mut v = LightVolume::new(s.density.dims, s.density.bbox, vec![], vec![], vec![]);
        v.defer_fine_sky(true);
        m.compute_into(&s, &mut v, None).unwrap();
        assert!(v.coarse_sky.is_active());
        let d = s.density.dims;
        let run = |no512: bool, portable: bool| {
            light::sweep::force_no_avx512(no512);
            light::sweep::force_portable(portable);
            let c = &v.coarse_sky;
            let mut scratch = SkyRowScratch::default();
            let mut out = Vec::new();
            for z in (0..d.nz).step_by(4) {
                for y in (0..d.ny).step_by(4) {
                    for (x0, len) in [(0, 17), (3, 9), (d.nx - 5, 5)] {
                        let js: [usize; 5] = std::array::from_fn(|l| (y + l).min(d.ny - 1));
                        let ks: [usize; 5] = std::array::from_fn(|l| (z + l).min(d.nz - 1));
                        let mut o = vec![0.0f32; 4 * 25 * len];
                        c.block(x0, len, &js, &ks, &mut o, &mut scratch);
                        out.extend(o);
                    }
                }
            }
            let mut mat = v.clone();
            mat.materialise_sky().unwrap();
            out.extend(bits(&mat).into_iter().map(f32::from_bits));
            light::sweep::force_no_avx512(false);
            light::sweep::force_portable(false);
            out.into_iter().map(f32::to_bits).collect::<Vec<u32>>()
        };
        let best = run(false, false);
        assert!(best.iter().any(|&b| b != 0), "coarse sky {n}: all zero");
        assert!(best == run(true, false), "coarse sky {n}: AVX-512 and AVX2 builds differ");
        assert!(best == run(false, true), "coarse sky {n}: SIMD and SSE2 builds differ");
    }
    // `escape`'s −ln of the sun transmittance: the AVX-512, FMA and portable builds agree bit
    // for bit and are within an ulp of the exact logarithm, over the transmittances' range
    // (every 997th float in [1e−30, 1]), beyond it, special values, and lengths that are not
    // whole vectors.
    let mut xs: Vec<f32> = (1e-30f32.to_bits()..=1f32.to_bits()).step_by(997).map(f32::from_bits).collect();
    xs.extend([0.0, -0.0, 1.0, 1.5, 2.0, 1e30, f32::MAX, f32::MIN_POSITIVE, 1e-40, -1.0, f32::INFINITY]);
    xs.extend([f32::NEG_INFINITY, f32::NAN, 0.999_999_94, 1.000_000_1, 0.7, 1.4]);
    let neg_ln = |xs: &[f32], no512: bool, portable: bool| {
        light::sweep::force_no_avx512(no512);
        light::sweep::force_portable(portable);
        let mut out = vec![0.0f32; xs.len()];
        light::escape::neg_ln(xs, &mut out);
        light::sweep::force_no_avx512(false);
        light::sweep::force_portable(false);
        out.iter().map(|v| v.to_bits()).collect::<Vec<u32>>()
    };
    for len in [xs.len(), 1, 15, 16, 17, 33] {
        let xs = &xs[xs.len() - len..];
        let best = neg_ln(xs, false, false);
        assert!(best == neg_ln(xs, true, false), "ln: AVX-512 and AVX2 builds differ (len {len})");
        assert!(best == neg_ln(xs, false, true), "ln: SIMD and SSE2 builds differ (len {len})");
    }
    for (&x, &b) in xs.iter().zip(&neg_ln(&xs, false, false)) {
        let got = f32::from_bits(b);
        let want = -(x.max(1e-30) as f64).ln();
        let ulp = (want as f32).abs().max(f32::MIN_POSITIVE) * f32::EPSILON;
        assert!(
            (got as f64 - want).abs() <= ulp as f64
                || (want == 0.0 && got == 0.0)
                || want.is_infinite() && got == want as f32,
            "-ln(max({x:e}, 1e-30)) = {got:e}, exact {want:e}"
        );
    }
}

/// `escape`'s logarithm equals the C library's `logf` (glibc 2.28+ on a CPU with FMA, which
/// picks its FMA build: the bits the per-cell pass used to get from it) for every positive
/// normal float. Platform-dependent, hence ignored: `cargo test --release -p
/// nimbus-illumination --test light_simd_builds -- --ignored`.
#[test]
#[ignore]
fn escape_log_equals_glibc_logf() {
    let (lo, hi) = (f32::MIN_POSITIVE.to_bits(), f32::MAX.to_bits());
    let mut xs = vec![0.0f32; 1 << 20];
    let mut out = vec![0.0f32; 1 << 20];
    let mut first = lo;
    while first <= hi {
        let n = ((hi - first) as usize + 1).min(xs.len());
        for (t, x) in xs[..n].iter_mut().enumerate() {
            *x = f32::from_bits(first + t as u32);
        }
        light::escape::neg_ln(&xs[..n], &mut out[..n]);
        for (x, o) in xs[..n].iter().zip(&out[..n]) {
            let want = -x.max(1e-30).ln();
            assert_eq!(o.to_bits(), want.to_bits(), "ln {x:e}: {o:e} against logf {want:e}");
        }
        first += n as u32;
    }
}
