//! The SIMD builds of the light kernels give the same bits: the plane sweeps (the sun sweep of
//! `mfs` and `single integrator=sweep`, the 14-direction sky's plane sweeps) and `escape`'s
//! per-cell pass in AVX-512, AVX2 and SSE2, the six-direction axis sky and `escape`'s lattice
//! rows in AVX2 and SSE2 — the sweeps with one worker and with split planes. One test in its own
//! process: the build switches are process-wide.

use glam::Vec3;
use nimbus_core::{Catalog, Params, PluginKind, Value};
use nimbus_illumination::light::{self, bench::blob_scene, LightVolume};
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
}
