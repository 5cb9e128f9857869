//! Path-tracer properties: determinism across thread counts, mode equivalences, refusal of bad
//! input, and stress cases that must stay finite (σ_t from 1e−6 to 1e6 per cell, g → ±0.999,
//! albedo 0 and 1, grazing and zenith sun).

use glam::Vec3;
use nimbus_core::{Bbox, Camera, Dims, Params, Value};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::{Medium, PathMode, PathTracer, PhaseFunction, Sky, Sun, VolumeScene};
use nimbus_registry::Registry;
use std::sync::Arc;

fn phase(name: &str, g: Option<f64>) -> Arc<dyn PhaseFunction> {
    let mut p = Params::new();
    if let Some(g) = g {
        p.insert("g", Value::Float(g));
    }
    Registry::builtin().phases.create(name, &p).unwrap()
}

fn scene(
    grid: DensityGrid,
    sigma_t: f32,
    albedo: f32,
    ph: Arc<dyn PhaseFunction>,
    sun_dir: Vec3,
) -> VolumeScene {
    let occ = Occupancy::build(&grid, 4);
    VolumeScene {
        density: Arc::new(grid),
        occupancy: Arc::new(occ),
        medium: Medium::new(sigma_t, albedo).unwrap(),
        phase: ph,
        sun: Sun::new(sun_dir, 2.0).unwrap(),
        sky: Sky::new(0.3).unwrap(),
    }
}

fn cloud(n: usize) -> DensityGrid {
    nimbus_illumination::path::bench::bench_cloud(n, n, n).unwrap()
}

fn camera(w: u32) -> Camera {
    Camera {
        origin: Vec3::new(2.3, -2.1, 1.2),
        target: Vec3::new(0.0, 0.0, 0.5),
        up: Vec3::Z,
        fov: 40.0,
        width: w,
        height: w,
    }
}

#[test]
fn identical_for_every_thread_count() {
    let s = scene(cloud(16), 15.0, 0.95, phase("cornette-shanks", Some(0.6)), Vec3::new(-0.4, 0.5, 0.77));
    let pt = PathTracer { spp: 6, seed: 42, mode: PathMode::Full, max_depth: None };
    let cam = camera(19); // not a multiple of the tile size
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| pt.render(&s, &cam).unwrap())
    };
    let a = run(1);
    assert_eq!(a, run(2));
    assert_eq!(a, run(3));
    assert!(a.image.is_valid() && a.stats.paths == 19 * 19 * 6);
    // Another seed gives another (equally valid) image.
    let b = PathTracer { seed: 43, ..pt }.render(&s, &cam).unwrap();
    assert_ne!(a.image, b.image);
}

#[test]
fn single_scatter_mode_is_full_with_one_bounce() {
    let s = scene(cloud(16), 10.0, 0.9, phase("henyey-greenstein", Some(0.5)), Vec3::new(0.2, 0.1, 1.0));
    let cam = camera(9);
    let single = PathTracer { spp: 4, seed: 1, mode: PathMode::SingleScatter, max_depth: None }
        .render(&s, &cam)
        .unwrap();
    let one =
        PathTracer { spp: 4, seed: 1, mode: PathMode::Full, max_depth: Some(1) }.render(&s, &cam).unwrap();
    assert_eq!(single.image, one.image);
    // Depth 0: only the attenuated background, background·(1 − alpha).
    let zero =
        PathTracer { spp: 4, seed: 1, mode: PathMode::Full, max_depth: Some(0) }.render(&s, &cam).unwrap();
    for p in &zero.image.data {
        assert!((p[0] - 0.3 * (1.0 - p[3])).abs() < 1e-5);
    }
    assert_eq!(zero.stats.scatter_events, 0);
}

#[test]
fn degenerate_grids_render() {
    let bbox = Bbox::new(Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 1.4)).unwrap();
    for (n, brick) in [([1, 1, 1], 1), ([1, 5, 1], 4), ([3, 1, 2], 8)] {
        let dims = Dims::new(n[0], n[1], n[2], 4.0).unwrap();
        let g = DensityGrid::from_data(dims, bbox, vec![2.0; dims.cells()]).unwrap();
        for sigma_t in [1.0f32, 1e4, 1e37] {
            let mut s = scene(g.clone(), sigma_t, 0.9, phase("rayleigh", None), Vec3::new(0.1, 0.3, 0.9));
            s.occupancy = Arc::new(Occupancy::build(&g, brick));
            let img = PathTracer { spp: 4, seed: 1, mode: PathMode::Full, max_depth: None }
                .render(&s, &camera(6))
                .unwrap();
            assert!(img.image.is_valid(), "{n:?} sigma_t {sigma_t}");
            // Even a box this dense (σ_t up to 1e37, majorants overflowing to ∞) renders finite; it
            // blocks the background where it covers the image.
            assert!(img.image.data.iter().any(|p| p[3] > 0.5));
        }
    }
}

#[test]
fn sun_and_sky_colours_stay_separate() {
    let mut s = scene(cloud(12), 10.0, 0.9, phase("henyey-greenstein", Some(0.4)), Vec3::new(0.3, 0.2, 0.9));
    s.sun.color = Vec3::new(1.0, 0.5, 0.0);
    s.sky.color = Vec3::new(0.0, 0.0, 1.0);
    let img =
        PathTracer { spp: 8, seed: 4, mode: PathMode::Full, max_depth: None }.render(&s, &camera(8)).unwrap();
    let mut lit = 0;
    for p in &img.image.data {
        // Sunlight only in R and G (2 : 1), sky light only in B.
        assert!((p[0] - 2.0 * p[1]).abs() <= 1e-5 * p[0].max(1e-3), "{p:?}");
        assert!(p[2] > 0.0);
        lit += (p[0] > 0.0) as usize;
    }
    assert!(lit > 10);
}

#[test]
fn bad_input_is_refused() {
    let s = scene(cloud(8), 10.0, 0.9, phase("isotropic", None), Vec3::Z);
    let pt = PathTracer { spp: 0, seed: 1, mode: PathMode::Full, max_depth: None };
    assert!(pt.render(&s, &camera(4)).is_err());
    let pt = PathTracer { spp: 1, ..pt };
    assert!(pt.render(&s, &Camera { fov: 0.0, ..camera(4) }).is_err());
    assert!(pt.render(&s, &Camera { width: 0, ..camera(4) }).is_err());
    // An occupancy built from another grid.
    let mut bad = s.clone();
    bad.occupancy = Arc::new(Occupancy::build(&cloud(9), 4));
    let e = pt.render(&bad, &camera(4)).unwrap_err();
    assert!(e.message.contains("occupancy"), "{e}");
    // Fields set directly, around the checked constructors.
    let mut bad = s.clone();
    bad.medium.albedo = 1.5;
    assert!(pt.render(&bad, &camera(4)).is_err());
    let mut bad = s.clone();
    bad.sun.dir = Vec3::new(0.0, 0.0, 2.0);
    assert!(pt.render(&bad, &camera(4)).is_err());
    let mut bad = s.clone();
    bad.sky.radiance = f32::NAN;
    assert!(pt.render(&bad, &camera(4)).is_err());
    let mut bad = s.clone();
    bad.medium.sigma_t = f32::INFINITY;
    assert!(pt.render(&bad, &camera(4)).is_err());
}

#[test]
fn stress_cases_stay_finite_and_bounded() {
    // Uniform and lumpy media whose optical depth per cell spans 1e-6 .. 1e6.
    let dims = Dims::new(8, 8, 8, 4.0).unwrap();
    let bbox = Bbox::new(Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 1.4)).unwrap();
    let uniform = DensityGrid::from_data(dims, bbox, vec![1.0; 512]).unwrap();
    let h = 0.25f32; // cell size along x
    let suns = [Vec3::Z, Vec3::new(1.0, 0.2, 1e-4), Vec3::new(0.0, 1.0, -0.3), Vec3::new(-0.4, 0.5, 0.77)];
    let phases = [
        phase("henyey-greenstein", Some(0.999)),
        phase("henyey-greenstein", Some(-0.999)),
        phase("cornette-shanks", Some(0.999)),
        phase("fan2014", Some(0.3)),
    ];
    let mut case = 0;
    for tau_cell in [1e-6f32, 1e-2, 1.0, 1e2, 1e6] {
        for albedo in [0.0f32, 1.0] {
            for grid in [&uniform, &cloud(8)] {
                let sigma_t = tau_cell / h;
                let ph = phases[case % phases.len()].clone();
                let sun = suns[case % suns.len()];
                case += 1;
                let s = scene(grid.clone(), sigma_t, albedo, ph.clone(), sun);
                // Camera outside, and inside the medium; a zenith view needs another up vector.
                let w = 4;
                for cam in [
                    camera(w),
                    Camera {
                        origin: Vec3::new(0.1, 0.0, 0.6),
                        target: Vec3::new(0.1, 0.0, 0.0),
                        up: Vec3::Y,
                        ..camera(w)
                    },
                ] {
                    for mode in [PathMode::Full, PathMode::SingleScatter] {
                        let spp = if w == 2 { 1 } else { 2 };
                        let img =
                            PathTracer { spp, seed: 7, mode, max_depth: None }.render(&s, &cam).unwrap();
                        let label =
                            format!("tau/cell {tau_cell} albedo {albedo} {} sun {sun} {mode:?}", ph.name());
                        assert!(img.image.is_valid(), "{label}: {:?}", img.image.data);
                        assert!(img.stderr.iter().all(|e| e.is_finite() && *e >= 0.0), "{label}");
                        // Sky-and-sun bound for single scattering; the sky alone bounds albedo 0.
                        for p in &img.image.data {
                            let v = p[0] as f64;
                            if albedo == 0.0 {
                                assert!(v <= 0.3 + 1e-5, "{label}: {v}");
                            } else if mode == PathMode::SingleScatter {
                                // Per sample: background T ≤ 1, sky NEE a·w·T ≤ 1.05 (sampler
                                // weights), sun NEE a·E·p·T ≤ E·max p = E·p(1).
                                assert!(
                                    v <= (0.3 * 2.05 + 2.0 * ph.eval(1.0) as f64) * 1.001,
                                    "{label}: {v}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn bench_rows_are_measured() {
    let rows =
        nimbus_illumination::path::path_bench_rows(phase("henyey-greenstein", Some(0.5)), 8, 1, 1).unwrap();
    assert_eq!(rows.len(), 2);
    for r in &rows {
        assert!(r.seconds > 0.0 && r.paths_per_s > 0.0 && r.bounces.is_finite(), "{r:?}");
    }
    // Full multiple scattering bounces more than single scattering.
    assert!(rows[1].bounces > rows[0].bounces);
    let t = nimbus_phase::phase_bench_rows(0.8, 64, 1).unwrap();
    assert!(t.iter().any(|r| r.name.contains("clamped")) && t.iter().all(|r| r.rms_vs_cs.is_finite()));
}

/// `cargo test --release -p nimbus-tests --test pathtracer_stress -- --ignored --nocapture`
#[test]
#[ignore = "benchmark: prints tables"]
fn print_benchmarks() {
    nimbus_phase::run_phase_bench().unwrap();
    nimbus_illumination::path::run_path_bench(phase("henyey-greenstein", Some(0.5))).unwrap();
}
