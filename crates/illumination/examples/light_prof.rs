//! Profile one light model: `light_prof MODEL N REPS [k=v...]`.
//!
//! Prints the mean over all updates, the minimum and median per update (wall and CPU) and the
//! first (cold) update on its own. `NIMBUS_NEW_PLAN=1` nudges the sun direction's x by a few ulps
//! every update, so every sweep misses the plan cache (as when the occupancy or the sun changes
//! every update, e.g. once per automaton step in the scene pipeline) with the same work.
//! `NIMBUS_NO_AVX512=1` / `NIMBUS_PORTABLE=1` run the kernels' AVX2 / SSE2 builds.
use nimbus_core::{Catalog, Params, PluginKind, Value};
fn main() {
    // NIMBUS_NO_AVX512=1 / NIMBUS_PORTABLE=1: the kernels' AVX2 / SSE2 builds (same results).
    nimbus_illumination::light::sweep::force_no_avx512(std::env::var_os("NIMBUS_NO_AVX512").is_some());
    nimbus_illumination::light::sweep::force_portable(std::env::var_os("NIMBUS_PORTABLE").is_some());
    let a: Vec<String> = std::env::args().collect();
    let n: usize = a[2].parse().unwrap();
    let reps: usize = a[3].parse().unwrap();
    let mut p = Params::new();
    for kv in &a[4..] {
        let (k, v) = kv.split_once('=').unwrap();
        p.insert(k, Value::Text(v.into()));
    }
    let m = Catalog::new(PluginKind::LightModel, nimbus_illumination::light::light_entries())
        .create(&a[1], &p)
        .unwrap();
    let mut s =
        nimbus_illumination::light::bench::blob_scene(n, 6, 0.15, 7, glam::Vec3::new(-0.4, 0.5, 0.77))
            .unwrap();
    // NIMBUS_BRICK=4: the scene pipeline's 4³ occupancy bricks instead of the bench scene's 8³.
    if let Some(b) = std::env::var("NIMBUS_BRICK").ok().and_then(|b| b.parse().ok()) {
        s.occupancy = std::sync::Arc::new(nimbus_density::Occupancy::build(&s.density, b));
    }
    let (w, all) = nimbus_illumination::light::sweep::sweep_work(&s.density, &s.occupancy, s.sun.dir);
    // The sun sweep's work plan alone (`sweep_work` plans afresh; the sweeps cache plans by
    // occupancy and direction): its CPU time, minimum of 5.
    let plan_ms = (0..5)
        .map(|_| {
            let c = nimbus_illumination::light::bench::process_cpu_ms();
            std::hint::black_box(nimbus_illumination::light::sweep::sweep_work(
                &s.density,
                &s.occupancy,
                s.sun.dir,
            ));
            nimbus_illumination::light::bench::process_cpu_ms() - c
        })
        .fold(f64::MAX, f64::min);
    eprintln!("sweep computes {w} of {all} cells; plan {plan_ms:.3} ms CPU");
    let t = std::time::Instant::now();
    let mut cache = nimbus_illumination::light::LightCache::new(m);
    let mut each = Vec::with_capacity(reps);
    let mut cpu = Vec::with_capacity(reps);
    let cpu_ms = nimbus_illumination::light::bench::process_cpu_ms;
    let new_plan = std::env::var_os("NIMBUS_NEW_PLAN").is_some();
    let sun0 = s.sun.dir;
    for r in 0..reps {
        if new_plan {
            // One component only: the sweep's plane offsets are ratios of the components.
            s.sun.dir = sun0 * glam::Vec3::new(1.0 + r as f32 * 4.0 * f32::EPSILON, 1.0, 1.0);
        }
        let (t, c) = (std::time::Instant::now(), cpu_ms());
        drop(std::hint::black_box(cache.update(&s, r as u64).unwrap()));
        each.push(t.elapsed().as_secs_f64() * 1e3);
        cpu.push(cpu_ms() - c);
    }
    let (first, first_cpu) = (each[0], cpu[0]);
    cpu.sort_by(|a, b| a.total_cmp(b));
    let mean = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
    each.sort_by(|a, b| a.total_cmp(b));
    // Mean, then the minimum and median per update (the minimum is the least disturbed figure
    // on a shared machine).
    println!(
        "{mean:.3} ms (min {:.3}, median {:.3}; CPU min {:.3}, median {:.3}; first {first:.3}, CPU {first_cpu:.3})",
        each[0],
        each[reps / 2],
        cpu[0],
        cpu[reps / 2]
    );
}
