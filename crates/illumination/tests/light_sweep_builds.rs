//! The SIMD builds of the plane sweeps (the sun sweep of `mfs` and `single integrator=sweep`,
//! the 14-direction sky's plane sweeps) — AVX-512, AVX2 and SSE2 — and of the six-direction
//! axis sky (AVX2, SSE2) give the same bits, with one worker and with split planes. Its own
//! process: the build switches are process-wide.

use glam::Vec3;
use nimbus_core::{Catalog, Params, PluginKind, Value};
use nimbus_illumination::light::{self, bench::blob_scene, LightVolume};

fn bits(v: &LightVolume) -> Vec<u32> {
    v.sun.iter().chain(&v.ms).chain(&v.sky).chain(v.sky_dir.iter().flatten()).map(|x| x.to_bits()).collect()
}

#[test]
fn sweep_simd_builds_are_bit_identical() {
    let model = |name: &str, kv: &[(&str, &str)]| {
        let mut p = Params::new();
        for (k, v) in kv {
            p.insert(k, Value::Text(v.to_string()));
        }
        Catalog::new(PluginKind::LightModel, light::light_entries()).create(name, &p).unwrap()
    };
    // z-dominant, x-dominant (strided output rows) and downward suns; 8³ and 4³ bricks; odd
    // sizes (rows that are not whole vectors).
    for (n, sun, brick) in [
        (40, Vec3::new(-0.4, 0.5, 0.77), 8),
        (37, Vec3::new(0.9, -0.3, 0.2), 4),
        (45, Vec3::new(0.2, -0.1, -0.97), 8),
    ] {
        let mut s = blob_scene(n, 6, 0.15, 7, sun).unwrap();
        s.occupancy = std::sync::Arc::new(nimbus_density::Occupancy::build(&s.density, brick));
        for (name, kv) in [
            ("mfs", vec![("sky", "none")]),
            ("mfs", vec![("sky", "none"), ("form", "harris")]),
            ("mfs", vec![]),
            ("mfs", vec![("sky_dirs", "14")]),
            ("single", vec![("integrator", "sweep"), ("sky", "none")]),
        ] {
            let m = model(name, &kv);
            for split in [usize::MAX, 0] {
                light::sweep::set_min_split_area(split);
                let run = |no512: bool, portable: bool| {
                    light::sweep::force_no_avx512(no512);
                    light::sweep::force_portable(portable);
                    let b = bits(&m.compute(&s).unwrap());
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
                assert!(
                    best == run(false, true),
                    "{name} {kv:?} {n} split {split}: SIMD and SSE2 builds differ"
                );
            }
            light::sweep::set_min_split_area(light::sweep::MIN_SPLIT_AREA);
        }
    }
}
