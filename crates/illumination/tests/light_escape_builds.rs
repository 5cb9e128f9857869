//! The SIMD builds of `escape`'s kernels (its per-cell pass in AVX-512 / AVX2 / SSE2, the
//! lattice rows in AVX2 / SSE2) give the same bits. Its own process: the build switches are
//! process-wide.

use glam::Vec3;
use nimbus_core::{Catalog, Params, PluginKind, Value};
use nimbus_illumination::light::{self, bench::blob_scene, LightVolume};

fn bits(v: &LightVolume) -> Vec<u32> {
    v.sun.iter().chain(&v.ms).chain(&v.sky).chain(v.sky_dir.iter().flatten()).map(|x| x.to_bits()).collect()
}

#[test]
fn escape_simd_builds_are_bit_identical() {
    let model = |name: &str, kv: &[(&str, &str)]| {
        let mut p = Params::new();
        for (k, v) in kv {
            p.insert(k, Value::Text(v.to_string()));
        }
        Catalog::new(PluginKind::LightModel, light::light_entries()).create(name, &p).unwrap()
    };
    // z-dominant and x-dominant suns (contiguous and strided lattice output), 8³ and 4³
    // bricks, odd sizes (runs that are not whole vectors).
    for (n, sun, brick) in [(40, Vec3::new(-0.4, 0.5, 0.77), 8), (37, Vec3::new(0.9, -0.3, 0.2), 4)] {
        let mut s = blob_scene(n, 6, 0.15, 7, sun).unwrap();
        s.occupancy = std::sync::Arc::new(nimbus_density::Occupancy::build(&s.density, brick));
        for (name, kv) in [
            ("escape", vec![]),
            ("escape", vec![("coarse", "1"), ("h", "0")]),
            ("escape", vec![("p", "1.5"), ("sky", "none")]),
            ("single", vec![("integrator", "lattice")]),
        ] {
            let m = model(name, &kv);
            let run = |no512: bool, portable: bool| {
                light::escape::force_no_avx512(no512);
                light::sweep::force_portable(portable);
                let b = bits(&m.compute(&s).unwrap());
                light::escape::force_no_avx512(false);
                light::sweep::force_portable(false);
                b
            };
            let best = run(false, false);
            assert!(best == run(true, false), "{name} {kv:?} {n}: AVX-512 and AVX2 builds differ");
            assert!(best == run(false, true), "{name} {kv:?} {n}: SIMD and SSE2 builds differ");
        }
    }
}
