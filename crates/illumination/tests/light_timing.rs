//! Timings of the light kernels (ignored: run with
//! `cargo test --release -p nimbus-illumination --test light_timing -- --ignored --nocapture`).
//! Minimum CPU time over repetitions: robust to other jobs on a shared machine.

use glam::Vec3;
use nimbus_core::{Params, Value};
use nimbus_illumination::light::bench::{blob_scene, process_cpu_ms};
use nimbus_illumination::light::{self, sky, LightModel, LightVolume};
use nimbus_illumination::VolumeScene;

fn min_cpu(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    let (mut cpu, mut wall) = (f64::MAX, f64::MAX);
    for _ in 0..reps {
        let (t, c) = (std::time::Instant::now(), process_cpu_ms());
        f();
        cpu = cpu.min(process_cpu_ms() - c);
        wall = wall.min(t.elapsed().as_secs_f64() * 1e3);
    }
    (cpu, wall)
}

fn scene(n: usize) -> VolumeScene {
    blob_scene(n, 6, 0.15, 7, Vec3::new(-0.4, 0.5, 0.77)).unwrap()
}

fn model(kv: &[(&str, &str)]) -> std::sync::Arc<dyn LightModel> {
    let mut p = Params::new();
    for (k, v) in kv {
        p.insert(k, Value::Text(v.to_string()));
    }
    sky_res_from_env(&mut p);
    nimbus_core::Catalog::new(nimbus_core::PluginKind::LightModel, light::light_entries())
        .create("mfs", &p)
        .unwrap()
}

#[test]
#[ignore]
fn time_light_kernels() {
    if let Ok(a) = std::env::var("NIMBUS_SPLIT") {
        light::sweep::set_min_split_area(a.parse().unwrap_or(0));
    }
    for n in [128, 256] {
        let s = scene(n);
        let c = s.density.dims.cells();
        let (mut a, mut x, mut y, mut z) = (vec![0.0; c], vec![0.0; c], vec![0.0; c], vec![0.0; c]);
        let reps = if n == 128 { 15 } else { 5 };
        let (cpu, wall) = min_cpu(reps, || {
            sky::occluded(&s, 6, 1.0, &mut a, Some([&mut x, &mut y, &mut z])).unwrap();
        });
        println!("{n}³ sky(6) brick kernel: min {cpu:.3} ms CPU, {wall:.3} ms wall");
        if n == 128 {
            let (cpu, wall) = min_cpu(2, || {
                sky::occluded_sweep(&s, 6, 1.0, &mut a, Some([&mut x, &mut y, &mut z])).unwrap();
            });
            println!("{n}³ sky(6) plane sweeps: min {cpu:.3} ms CPU, {wall:.3} ms wall");
        }
        for (label, kv) in [("mfs no sky", vec![("sky", "none")]), ("mfs default", vec![])] {
            let m = model(&kv);
            let mut v = m.compute(&s).unwrap();
            let occ = s.occupancy.clone();
            let (cpu, wall) = min_cpu(reps, || m.compute_into(&s, &mut v, Some(&occ)).unwrap());
            println!("{n}³ {label}: min {cpu:.3} ms CPU, {wall:.3} ms wall");
            let _: &LightVolume = &v;
        }
        let (cells, all) = light::sweep::sweep_work(&s.density, &s.occupancy, s.sun.dir);
        // The sweep's work plan alone (what `sweep_work` builds), a fixed cost per sweep.
        let (cpu, wall) = min_cpu(reps, || {
            std::hint::black_box(light::sweep::sweep_work(&s.density, &s.occupancy, s.sun.dir));
        });
        println!("{n}³ sun sweep plan: min {cpu:.3} ms CPU, {wall:.3} ms wall");
        println!(
            "{n}³ sun sweep computes {cells} of {all} cells ({:.1} %)",
            100.0 * cells as f64 / all as f64
        );
    }
}

/// `NIMBUS_SKY_RES=1` (or `2`, `auto`): the dump tests' models take that `sky_res` (with `1`
/// their values must equal a dump written before the coarse sky existed).
fn sky_res_from_env(p: &mut Params) {
    if let Ok(v) = std::env::var("NIMBUS_SKY_RES") {
        p.insert("sky_res", Value::Text(v));
    }
}

/// Dump (or with NIMBUS_COMPARE, compare bit for bit) the sun channels of a few sweeps, to check
/// that a change of the sweep's work plan leaves every emitted value unchanged.
/// Write the values' bits to `path`, or with `NIMBUS_COMPARE` set compare them with the file
/// written before (the bit-identity check of a kernel change).
fn dump_or_compare(path: &std::path::Path, all: &[u32]) {
    let bytes: Vec<u8> = all.iter().flat_map(|x| x.to_le_bytes()).collect();
    if std::env::var("NIMBUS_COMPARE").is_ok() {
        let old = std::fs::read(path).unwrap();
        assert_eq!(old.len(), bytes.len());
        let diff = old.iter().zip(&bytes).filter(|(a, b)| a != b).count();
        assert!(old == bytes, "{diff} bytes differ");
        println!("bit-identical: {} values", all.len());
    } else {
        std::fs::write(path, bytes).unwrap();
        println!("wrote {} values", all.len());
    }
}

#[test]
#[ignore]
fn sweep_results_dump_or_compare() {
    let path = std::env::var("NIMBUS_DUMP").unwrap_or_else(|_| "/tmp/nimbus-sweep-dump.bin".into());
    let path = std::path::Path::new(&path);
    if std::env::var("NIMBUS_SPLIT").is_ok() {
        light::sweep::set_min_split_area(0);
    }
    // NIMBUS_PORTABLE: the SSE2 build of the kernels (must equal the AVX2 one bit for bit);
    // NIMBUS_NO_AVX512: the AVX2 build where the CPU has AVX-512.
    light::sweep::force_portable(std::env::var("NIMBUS_PORTABLE").is_ok());
    light::sweep::force_no_avx512(std::env::var("NIMBUS_NO_AVX512").is_ok());
    let mut all = Vec::new();
    for (n, sun) in [
        (64, Vec3::new(-0.4, 0.5, 0.77)),
        (96, Vec3::new(0.9, -0.3, 0.2)),
        (80, Vec3::new(0.1, 0.95, -0.3)),
        (128, Vec3::new(-0.4, 0.5, 0.77)),
        (72, Vec3::new(0.2, -0.1, -0.97)),
        (200, Vec3::new(0.45, 0.3, -0.84)),
    ] {
        let s = blob_scene(n, 6, 0.15, 7, sun).unwrap();
        for kv in [
            vec![("sky", "none")],
            vec![("sky", "none"), ("form", "harris")],
            vec![("sky_dirs", "14")],
            vec![],
        ] {
            let v = model(&kv).compute(&s).unwrap();
            all.extend(v.sun.iter().chain(&v.sky).chain(v.sky_dir.iter().flatten()).map(|x| x.to_bits()));
        }
    }
    // 4³ occupancy bricks (the scene pipeline's), default `mfs`, its stale-buffer path too.
    for (n, sun) in [(96, Vec3::new(0.3, -0.6, 0.74)), (160, Vec3::new(-0.4, 0.5, 0.77))] {
        let [mut s, mut other] =
            [(6, 0.15, 7), (5, 0.12, 9)].map(|(k, f, seed)| blob_scene(n, k, f, seed, sun).unwrap());
        for x in [&mut s, &mut other] {
            x.occupancy = std::sync::Arc::new(nimbus_density::Occupancy::build(&x.density, 4));
        }
        let v = model(&[]).compute(&s).unwrap();
        all.extend(v.sun.iter().chain(&v.sky).chain(v.sky_dir.iter().flatten()).map(|x| x.to_bits()));
        let mut v = model(&[]).compute(&other).unwrap();
        model(&[]).compute_into(&s, &mut v, Some(&other.occupancy)).unwrap();
        all.extend(v.sun.iter().chain(&v.sky).chain(v.sky_dir.iter().flatten()).map(|x| x.to_bits()));
    }
    dump_or_compare(path, &all);
}

/// `escape`'s whole light volume (sun, ms, sky, sky_dir) on a few scenes and parameter sets,
/// dumped (`NIMBUS_DUMP`, default /tmp/nimbus-escape-dump.bin) or, with `NIMBUS_COMPARE`,
/// compared bit for bit with an earlier dump: optimisations of `escape` must not change a bit.
#[test]
#[ignore]
fn escape_results_dump_or_compare() {
    let path = std::env::var("NIMBUS_DUMP").unwrap_or_else(|_| "/tmp/nimbus-escape-dump.bin".into());
    let path = std::path::Path::new(&path);
    light::sweep::force_portable(std::env::var("NIMBUS_PORTABLE").is_ok());
    // NIMBUS_NO_AVX512: the AVX2 build of the per-cell pass (must equal the AVX-512 one).
    light::sweep::force_no_avx512(std::env::var("NIMBUS_NO_AVX512").is_ok());
    let escape = |kv: &[(&str, &str)]| {
        let mut p = Params::new();
        for (k, v) in kv {
            p.insert(k, Value::Text(v.to_string()));
        }
        sky_res_from_env(&mut p);
        nimbus_core::Catalog::new(nimbus_core::PluginKind::LightModel, light::light_entries())
            .create("escape", &p)
            .unwrap()
    };
    let mut all = Vec::new();
    let mut push = |v: &LightVolume| {
        all.extend(
            v.sun.iter().chain(&v.ms).chain(&v.sky).chain(v.sky_dir.iter().flatten()).map(|x| x.to_bits()),
        )
    };
    for (n, sun) in [
        (64, Vec3::new(-0.4, 0.5, 0.77)),
        (96, Vec3::new(0.9, -0.3, 0.2)),
        (80, Vec3::new(0.1, 0.95, -0.3)),
        (128, Vec3::new(-0.4, 0.5, 0.77)),
        (70, Vec3::new(0.2, -0.1, -0.97)),
    ] {
        let s = blob_scene(n, 6, 0.15, 7, sun).unwrap();
        for kv in [
            vec![],
            vec![("coarse", "1")],
            vec![("coarse", "3"), ("p", "1.5")],
            vec![("h", "0"), ("tail", "0")],
            vec![("octaves", "8"), ("reach", "0"), ("p", "3")],
            vec![("integrator", "sweep"), ("sky", "none")],
        ] {
            push(&escape(&kv).compute(&s).unwrap());
        }
    }
    // 4³ occupancy bricks (the scene pipeline's), defaults, and the stale-buffer path.
    for (n, sun) in [(96, Vec3::new(0.3, -0.6, 0.74)), (130, Vec3::new(-0.4, 0.5, 0.77))] {
        let [mut s, mut other] =
            [(6, 0.15, 7), (5, 0.12, 9)].map(|(k, f, seed)| blob_scene(n, k, f, seed, sun).unwrap());
        for x in [&mut s, &mut other] {
            x.occupancy = std::sync::Arc::new(nimbus_density::Occupancy::build(&x.density, 4));
        }
        push(&escape(&[]).compute(&s).unwrap());
        let m = escape(&[]);
        let mut v = m.compute(&other).unwrap();
        m.compute_into(&s, &mut v, Some(&other.occupancy)).unwrap();
        push(&v);
    }
    dump_or_compare(path, &all);
}
