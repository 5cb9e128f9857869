//! Light models against naive references, analytic cases, stress and determinism.

mod common;

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Catalog, Dims, Params, PluginKind, Value};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::light::{self, march, LightCache, LightModel, LightVolume};
use nimbus_illumination::{Medium, PhaseFunction, Sky, Sun, VolumeScene};
use std::sync::Arc;

use nimbus_illumination::light::bench::BenchHg as Hg;

fn catalog() -> Catalog<Arc<dyn LightModel>> {
    Catalog::new(PluginKind::LightModel, light::light_entries())
}

fn model(name: &str, kv: &[(&str, &str)]) -> Arc<dyn LightModel> {
    let mut p = Params::new();
    for (k, v) in kv {
        p.insert(k, Value::Text(v.to_string()));
    }
    catalog().create(name, &p).unwrap()
}

/// Random blobby density on an anisotropic grid, with empty margins and empty bricks.
fn random_scene(seed: u64, dims: Dims, sigma_t: f32, sun: Vec3) -> VolumeScene {
    let bbox = Bbox::new(Vec3::new(-1.0, -0.5, 0.0), Vec3::new(1.2, 0.8, 1.5)).unwrap();
    let mut rng = SplitMix64::stream(seed, 1, 2, 3);
    let blobs: Vec<(Vec3, f32)> = (0..4)
        .map(|_| {
            let c = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 0.6 + 0.2;
            (c, 0.12 + 0.15 * rng.next_f32())
        })
        .collect();
    let data = common::blob_density(dims, &blobs, |d| (1.0 - d * d) * (0.5 + rng.next_f32()));
    scene_from(DensityGrid::from_data(dims, bbox, data).unwrap(), sigma_t, 0.9, sun, 0.5)
}

fn scene_from(grid: DensityGrid, sigma_t: f32, albedo: f32, sun: Vec3, g: f32) -> VolumeScene {
    let occupancy = Arc::new(Occupancy::build(&grid, 4));
    VolumeScene {
        density: Arc::new(grid),
        occupancy,
        medium: Medium::new(sigma_t, albedo).unwrap(),
        phase: Arc::new(Hg(g)),
        sun: Sun::new(sun, 1.0).unwrap(),
        sky: Sky::new(0.1).unwrap(),
    }
}

/// Naive optical depth: midpoint rule with steps of h_min/64 in f64, sampling per the
/// conventions (world points, zero outside the box).
fn naive_tau(scene: &VolumeScene, i: usize, j: usize, k: usize, dir: Vec3) -> f64 {
    let g = &scene.density;
    let h = g.bbox.cell_size(g.dims);
    let ds = (h.min_element() / 64.0) as f64;
    let p0 = g.bbox.min + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * h;
    let d = dir.normalize();
    let (_, t1) = g.bbox.intersect(p0, d).unwrap();
    let steps = (t1 as f64 / ds).ceil() as usize;
    let ds = t1 as f64 / steps as f64;
    let mut acc = 0.0;
    for s in 0..steps {
        let t = (s as f64 + 0.5) * ds;
        acc += g.sample(p0 + d * t as f32) as f64 * ds;
    }
    acc * scene.medium.sigma_t as f64
}

fn occupied(scene: &VolumeScene) -> Vec<usize> {
    let mut v = Vec::new();
    light::for_each_occupied(scene, |i| v.push(i));
    v
}

fn ijk(d: Dims, n: usize) -> (usize, usize, usize) {
    (n % d.nx, (n / d.nx) % d.ny, n / (d.nx * d.ny))
}

#[test]
fn single_exact_matches_naive_march() {
    // Midpoint rule on a piecewise-cubic integrand with kinks: error ≤ Lipschitz·step·length/4,
    // here ≤ 1e-3 in τ; we assert |ΔT| ≤ 2e-4 + 1e-3·τ.
    let dims = Dims::new(19, 13, 17, 4.0).unwrap();
    for (seed, sun) in
        [(1, Vec3::new(-0.4, 0.5, 0.77)), (2, Vec3::new(0.9, -0.2, 0.1)), (3, Vec3::new(0.0, 0.0, 1.0))]
    {
        let scene = random_scene(seed, dims, 6.0, sun);
        let v = model("single", &[("sky", "none")]).compute(&scene).unwrap();
        let cells = occupied(&scene);
        assert!(cells.len() > 100);
        let mut worst = 0.0f64;
        for (n, &c) in cells.iter().enumerate() {
            if n % 3 != 0 {
                continue;
            }
            let (i, j, k) = ijk(dims, c);
            let tau = naive_tau(&scene, i, j, k, scene.sun.dir);
            let err = (v.sun[c] as f64 - (-tau).exp()).abs();
            worst = worst.max(err);
            assert!(
                err <= 2e-4 + 1e-3 * tau,
                "seed {seed} cell ({i},{j},{k}) τ {tau}: T {} vs {}",
                v.sun[c],
                (-tau).exp()
            );
        }
        println!("seed {seed}: worst |ΔT| {worst:.2e}");
    }
}

#[test]
fn exact_integral_is_exact_for_trilinear_pieces() {
    // Along a grid axis through cell centres the field is piecewise linear: trapezoid exact.
    let dims = Dims::new(5, 1, 1, 4.0).unwrap();
    let bbox = Bbox::new(Vec3::ZERO, Vec3::new(5.0, 1.0, 1.0)).unwrap();
    let g = DensityGrid::from_data(dims, bbox, vec![1.0, 3.0, 0.0, 2.0, 5.0]).unwrap();
    let occ = Occupancy::build(&g, 2);
    // From centre 0 toward +x: ∫ = (1+3)/2 + (3+0)/2 + (0+2)/2 + (2+5)/2 + 5·0.5 = 10.5
    let t = march::density_integral(&g, &occ, Vec3::ZERO, Vec3::X);
    assert!((t - 10.5).abs() < 1e-9, "{t}");
    // Toward −x: half cell of the clamped edge value.
    let t = march::density_integral(&g, &occ, Vec3::ZERO, -Vec3::X);
    assert!((t - 0.5).abs() < 1e-9, "{t}");
}

#[test]
fn uniform_slab_transmittance_is_analytic() {
    // Density 1 everywhere; a cell at height z sees e^(−σ_t (z_max − z)/cos θ) when its sun
    // ray leaves through the top face.
    let dims = Dims::new(24, 24, 12, 4.0).unwrap();
    let bbox = Bbox::new(Vec3::ZERO, Vec3::new(2.0, 2.0, 1.0)).unwrap();
    let grid = DensityGrid::from_data(dims, bbox, vec![1.0; dims.cells()]).unwrap();
    for sun in [Vec3::Z, Vec3::new(0.3, 0.2, 0.9), Vec3::new(-0.5, 0.1, 0.6)] {
        let sun = sun.normalize();
        let scene = scene_from(grid.clone(), 2.5, 0.9, sun, 0.5);
        let exact = model("single", &[("sky", "none")]).compute(&scene).unwrap();
        let sweep = model("single", &[("integrator", "sweep"), ("sky", "none")]).compute(&scene).unwrap();
        let lattice = model("single", &[("integrator", "lattice"), ("sky", "none")]).compute(&scene).unwrap();
        let mfs = model("mfs", &[("sky", "none"), ("gamma", "0")]).compute(&scene).unwrap();
        let h = bbox.cell_size(dims);
        let mut checked = [0; 2];
        for k in 0..dims.nz {
            for j in 0..dims.ny {
                for i in 0..dims.nx {
                    let p = bbox.min + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * h;
                    let d = (bbox.max.z - p.z) / sun.z;
                    let want = (-2.5 * d).exp();
                    let c = dims.index(i, j, k);
                    // Exact: wherever the sun ray leaves through the top face.
                    let exit = p + sun * d;
                    if exit.x >= 0.0 && exit.x <= 2.0 && exit.y >= 0.0 && exit.y <= 2.0 {
                        assert!(
                            (exact.sun[c] - want).abs() < 2e-5,
                            "exact sun {sun} ({i},{j},{k}): {} vs {want}",
                            exact.sun[c]
                        );
                        checked[0] += 1;
                    }
                    // Lattice: rays outside the box see no density, so the four rays around the
                    // cell's own ray must stay inside: a margin of 1.5 cells along its path.
                    let away = |q: Vec3| {
                        q.x >= 1.5 * h.x
                            && q.x <= 2.0 - 1.5 * h.x
                            && q.y >= 1.5 * h.y
                            && q.y <= 2.0 - 1.5 * h.y
                    };
                    if away(p) && away(exit) {
                        assert!(
                            (lattice.sun[c] - want).abs() < 2e-5,
                            "lattice sun {sun} ({i},{j},{k}): {} vs {want}",
                            lattice.sun[c]
                        );
                    }
                    // Sweeps: wherever the resampling cone (one cell sideways per plane toward
                    // the sun) stays inside the box, since the sides are zero-padded.
                    let m = (dims.nz - k) as i64;
                    let inside = |x: usize, du: f32, n: usize| {
                        let x = x as i64
                            + if du > 0.0 {
                                m
                            } else if du < 0.0 {
                                -m
                            } else {
                                0
                            };
                        x >= 0 && x < n as i64
                    };
                    if inside(i, sun.x, dims.nx) && inside(j, sun.y, dims.ny) {
                        assert!(
                            (sweep.sun[c] - want).abs() < 2e-5,
                            "sweep sun {sun} ({i},{j},{k}): {} vs {want}",
                            sweep.sun[c]
                        );
                        // mfs with γ = 0 is plain transmittance.
                        assert!(
                            (mfs.sun[c] - want).abs() < 2e-5,
                            "mfs sun {sun} ({i},{j},{k}): {} vs {want}",
                            mfs.sun[c]
                        );
                        checked[1] += 1;
                    }
                }
            }
        }
        assert!(checked[0] > 1000 && checked[1] > 500, "{checked:?}");
    }
}

#[test]
fn sweep_and_lattice_against_exact() {
    let dims = Dims::new(20, 18, 22, 4.0).unwrap();
    // (sun, mean bound sweep, mean bound lattice, worst bound lattice). This density is white
    // noise per cell, the worst case for interpolating τ between rays.
    for (sun, b_sweep, b_lat, w_lat) in [
        (Vec3::Z, 1e-5, 1e-5, 1e-5),
        (-Vec3::X, 1e-5, 1e-5, 1e-5),
        (Vec3::new(-0.4, 0.5, 0.77), 0.03, 0.01, 0.12),
        (Vec3::new(0.9, 0.2, -0.3), 0.03, 0.01, 0.12),
    ] {
        let scene = random_scene(5, dims, 4.0, sun);
        let exact = model("single", &[("sky", "none")]).compute(&scene).unwrap();
        let cells = occupied(&scene);
        for (integrator, bound, worst_bound) in [("sweep", b_sweep, 1.0), ("lattice", b_lat, w_lat)] {
            let v = model("single", &[("sky", "none"), ("integrator", integrator)]).compute(&scene).unwrap();
            let mut sum = 0.0f64;
            let mut worst = 0.0f32;
            for &c in &cells {
                let e = (exact.sun[c] - v.sun[c]).abs();
                sum += e as f64;
                worst = worst.max(e);
            }
            let mean = sum / cells.len() as f64;
            println!("sun {sun}: {integrator} vs exact mean |ΔT| {mean:.2e}, worst {worst:.2e}");
            assert!(
                mean <= bound && worst <= worst_bound,
                "{integrator} sun {sun}: mean |ΔT| {mean}, worst {worst}"
            );
        }
    }
}

/// The mfs recurrence, naively: every cell of every plane in f64, no skipping, one thread.
/// Same discretisation as the sweep (stencil at the ray's crossing of the previous plane,
/// Simpson on the segment, zero density / unit light beyond the box sides).
fn naive_mfs(scene: &VolumeScene, c: f64, harris: bool) -> Vec<f64> {
    let g = &scene.density;
    let d = g.dims;
    let h = g.bbox.cell_size(d);
    let n = d.as_array();
    let dir = scene.sun.dir;
    let rate = [dir.x.abs() / h.x, dir.y.abs() / h.y, dir.z.abs() / h.z];
    let a = if rate[0] > rate[1] && rate[0] > rate[2] {
        0
    } else if rate[1] > rate[2] {
        1
    } else {
        2
    };
    let (u, v) = match a {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    };
    let dd = dir.to_array();
    let hh = h.to_array();
    let du = (dd[u] / dd[a].abs()) as f64 * (hh[a] / hh[u]) as f64;
    let dv = (dd[v] / dd[a].abs()) as f64 * (hh[a] / hh[v]) as f64;
    let ds = (hh[a] / dd[a].abs()) as f64;
    let sig = scene.medium.sigma_t as f64;
    let rho = |q: usize, iu: i64, iv: i64| -> f64 {
        if iu < 0 || iv < 0 || iu >= n[u] as i64 || iv >= n[v] as i64 {
            return 0.0;
        }
        let mut c = [0; 3];
        c[a] = q;
        c[u] = iu as usize;
        c[v] = iv as usize;
        g.at(c[0], c[1], c[2]) as f64
    };
    let bil = |f: &dyn Fn(i64, i64) -> f64, x: f64, y: f64| -> f64 {
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        (1.0 - fx) * (1.0 - fy) * f(x0, y0)
            + fx * (1.0 - fy) * f(x0 + 1, y0)
            + (1.0 - fx) * fy * f(x0, y0 + 1)
            + fx * fy * f(x0 + 1, y0 + 1)
    };
    // Harris: the light I is resampled and multiplied per step; exact: the effective optical
    // depth (1−c)τ is resampled and summed, I = e^(−τ_eff).
    let step = |prev: f64, tau: f64| {
        if harris {
            prev * ((-tau).exp() + c * tau).min(1.0)
        } else {
            prev + (1.0 - c) * tau
        }
    };
    let default = if harris { 1.0 } else { 0.0 };
    let to_light = |s: f64| if harris { s } else { (-s).exp() };
    let mut out = vec![0.0f64; d.cells()];
    let mut prev: Vec<f64> = vec![default; n[u] * n[v]];
    for p in 0..n[a] {
        let q = if dd[a] >= 0.0 { n[a] - 1 - p } else { p };
        let qp = if dd[a] >= 0.0 { q + 1 } else { q.wrapping_sub(1) };
        let mut cur = vec![0.0f64; n[u] * n[v]];
        for iv in 0..n[v] {
            for iu in 0..n[u] {
                let (x, y) = (iu as f64, iv as f64);
                let rc = rho(q, iu as i64, iv as i64);
                let rcur = |a2: i64, b2: i64| rho(q, a2, b2);
                let val = if p == 0 {
                    let rh = bil(&rcur, x + 0.5 * du, y + 0.5 * dv);
                    step(default, sig * 0.5 * ds * 0.5 * (rc + rh))
                } else {
                    let rprev = |a2: i64, b2: i64| rho(qp, a2, b2);
                    let lprev = |a2: i64, b2: i64| {
                        if a2 < 0 || b2 < 0 || a2 >= n[u] as i64 || b2 >= n[v] as i64 {
                            default
                        } else {
                            prev[b2 as usize * n[u] + a2 as usize]
                        }
                    };
                    let r_in = bil(&rprev, x + du, y + dv);
                    let r_mid = 0.5
                        * (bil(&rprev, x + 0.5 * du, y + 0.5 * dv) + bil(&rcur, x + 0.5 * du, y + 0.5 * dv));
                    let tau = sig * ds * (r_in + 4.0 * r_mid + rc) / 6.0;
                    step(bil(&lprev, x + du, y + dv), tau)
                };
                cur[iv * n[u] + iu] = val;
                let mut cc = [0; 3];
                cc[a] = q;
                cc[u] = iu;
                cc[v] = iv;
                out[d.index(cc[0], cc[1], cc[2])] = to_light(val);
            }
        }
        prev = cur;
    }
    out
}

#[test]
fn mfs_sweep_matches_naive_recurrence() {
    let dims = Dims::new(21, 16, 18, 4.0).unwrap();
    for (seed, sun) in
        [(11, Vec3::new(-0.4, 0.5, 0.77)), (12, Vec3::new(0.95, 0.3, -0.2)), (13, Vec3::new(0.1, -0.8, 0.3))]
    {
        let scene = random_scene(seed, dims, 5.0, sun);
        for form in ["exact", "harris"] {
            let m = model("mfs", &[("sky", "none"), ("form", form)]);
            let v = m.compute(&scene).unwrap();
            let c = (0.9 * Hg(0.5).eval(1.0) * 0.09).min(0.9) as f64;
            let naive = naive_mfs(&scene, c, form == "harris");
            let cells = occupied(&scene);
            for &i in &cells {
                let (want, got) = (naive[i], v.sun[i] as f64);
                assert!(
                    (want - got).abs() <= 2e-5 + 1e-4 * want,
                    "{form} sun {sun} cell {:?}: {got} vs {want}",
                    ijk(dims, i)
                );
            }
            // Outside occupied bricks the volume holds zero.
            let occ: std::collections::HashSet<usize> = cells.into_iter().collect();
            assert!((0..dims.cells()).filter(|i| !occ.contains(i)).all(|i| v.sun[i] == 0.0));
        }
    }
}

fn check_bounds(v: &LightVolume, g: f32, what: &str) {
    for (name, ch) in [("sun", &v.sun), ("ms", &v.ms), ("sky", &v.sky)] {
        for &x in ch.iter() {
            assert!(x.is_finite() && x >= 0.0, "{what}: {name} = {x}");
            assert!(x <= 1.0 + 1e-5, "{what}: {name} = {x} > 1 creates energy");
            assert!(x == 0.0 || x >= 1e-30, "{what}: {name} = {x} is denormal-small");
        }
    }
    // The directional sky never makes the sky term negative.
    for i in 0..v.sky_dir[0].len() {
        let a = Vec3::new(v.sky_dir[0][i], v.sky_dir[1][i], v.sky_dir[2][i]);
        assert!(
            a.is_finite() && v.sky[i] - g.abs() * a.length() >= -1e-6,
            "{what}: sky {} dir {a}",
            v.sky[i]
        );
    }
    // ms is a radiance per unit irradiance: bounded by that of a white Lambertian diffuser, 1/π.
    assert!(v.ms.iter().all(|m| *m <= std::f32::consts::FRAC_1_PI + 1e-6), "{what}: ms creates energy");
}

#[test]
fn stress_extremes_stay_finite_and_bounded() {
    let dims = Dims::new(12, 10, 11, 4.0).unwrap();
    let bbox = Bbox::new(Vec3::ZERO, Vec3::new(1.2, 1.0, 1.1)).unwrap();
    let h = 0.1; // cell size
    let suns = [Vec3::Z, Vec3::new(1.0, 0.0, 1e-4), Vec3::new(0.3, -0.2, -0.9), Vec3::new(-1.0, 1e-6, 0.0)];
    let configs: Vec<(&str, Vec<(&str, &str)>)> = vec![
        ("single", vec![]),
        ("single", vec![("integrator", "sweep"), ("sky_dirs", "26")]),
        ("single", vec![("integrator", "lattice"), ("sky", "unoccluded")]),
        ("mfs", vec![]),
        ("mfs", vec![("form", "harris")]),
        ("mfs", vec![("form", "harris"), ("gamma", "12.5")]),
        ("octaves", vec![("c", "0.8"), ("octaves", "16")]),
        ("octaves", vec![("integrator", "exact"), ("sky_dirs", "14")]),
    ];
    let base = random_scene(21, dims, 1.0, Vec3::Z);
    for per_cell in [1e-6f32, 1e-2, 1.0, 1e2, 1e6] {
        for albedo in [0.0, 1.0] {
            for g in [-0.999, 0.0, 0.999] {
                for sun in suns {
                    let grid = DensityGrid::from_data(dims, bbox, base.density.data.clone()).unwrap();
                    let scene = scene_from(grid, per_cell / h, albedo, sun, g);
                    for (name, kv) in &configs {
                        let v = model(name, kv).compute(&scene).unwrap();
                        check_bounds(
                            &v,
                            g,
                            &format!("{name} {kv:?} σ_t·h {per_cell} a {albedo} g {g} sun {sun}"),
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn white_furnace_sky_is_one() {
    // Albedo 1: the diffusive sky loses nothing, sky(x) = 1 however dense the cloud.
    let dims = Dims::new(16, 16, 16, 4.0).unwrap();
    let mut scene = random_scene(31, dims, 50.0, Vec3::new(0.2, 0.1, 0.9));
    scene.medium = Medium::new(50.0, 1.0).unwrap();
    let v = model("octaves", &[("sky_dirs", "26")]).compute(&scene).unwrap();
    for i in occupied(&scene) {
        assert!((v.sky[i] - 1.0).abs() < 1e-5, "sky {}", v.sky[i]);
    }
    // Single-scattered sky is darker inside.
    let s = model("single", &[]).compute(&scene).unwrap();
    assert!(occupied(&scene).iter().any(|&i| s.sky[i] < 0.5));
}

#[test]
fn results_do_not_depend_on_thread_count() {
    let dims = Dims::new(48, 40, 44, 4.0).unwrap();
    let scene = random_scene(41, dims, 8.0, Vec3::new(-0.4, 0.5, 0.77));
    // Split every sweep over the threads (by default only planes of 512² cells are).
    light::sweep::set_min_split_area(0);
    for (name, kv) in [
        ("single", vec![]),
        ("single", vec![("integrator", "sweep")]),
        ("mfs", vec![]),
        ("mfs", vec![("sky", "none")]),
        ("octaves", vec![]),
        ("single", vec![("integrator", "lattice"), ("sky", "none")]),
        ("escape", vec![]),
    ] {
        let m = model(name, &kv);
        let run = |t: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| m.compute(&scene).unwrap())
        };
        let (a, b, c) = (run(1), run(2), run(3));
        assert!(a == b && b == c, "{name} {kv:?} differs across thread counts");
    }
    light::sweep::set_min_split_area(light::sweep::MIN_SPLIT_AREA);
}

#[test]
fn cache_recomputes_only_on_relevant_changes() {
    let dims = Dims::new(16, 16, 16, 4.0).unwrap();
    let mut scene = random_scene(51, dims, 8.0, Vec3::new(-0.4, 0.5, 0.77));
    let mut cache = LightCache::new(model("mfs", &[]));
    let a = cache.update(&scene, 1).unwrap();
    cache.update(&scene, 1).unwrap();
    assert_eq!(cache.computes(), 1);
    // Intensities and colours are normalised out.
    scene.sun.irradiance = 7.0;
    scene.sky = Sky::new(3.0).unwrap();
    assert!(Arc::ptr_eq(&a, &cache.update(&scene, 1).unwrap()));
    assert_eq!(cache.computes(), 1);
    scene.sun = Sun::new(Vec3::new(0.1, 0.5, 0.77), 1.0).unwrap();
    cache.update(&scene, 1).unwrap();
    assert_eq!(cache.computes(), 2);
    scene.medium = Medium::new(8.0, 0.5).unwrap();
    cache.update(&scene, 1).unwrap();
    assert_eq!(cache.computes(), 3);
    scene.phase = Arc::new(Hg(0.7));
    cache.update(&scene, 1).unwrap();
    assert_eq!(cache.computes(), 4);
    cache.update(&scene, 2).unwrap();
    assert_eq!(cache.computes(), 5);
    // Hashed density: same values, no recompute; one changed value, recompute.
    let mut hashed = LightCache::new(model("single", &[]));
    hashed.update_hashed(&scene).unwrap();
    hashed.update_hashed(&scene).unwrap();
    assert_eq!(hashed.computes(), 1);
    let mut data = scene.density.data.clone();
    data[dims.index(8, 8, 8)] += 0.5;
    scene.density = Arc::new(DensityGrid::from_data(dims, scene.density.bbox, data).unwrap());
    scene.occupancy = Arc::new(Occupancy::build(&scene.density, 4));
    let fresh = model("single", &[]).compute(&scene).unwrap();
    assert_eq!(*hashed.update_hashed(&scene).unwrap(), fresh);
    assert_eq!(hashed.computes(), 2);
}

#[test]
fn reused_buffers_give_fresh_results() {
    // Recomputing into an earlier volume (other density, other occupied bricks) must equal a
    // fresh computation exactly, for every model.
    let dims = Dims::new(24, 20, 22, 4.0).unwrap();
    let a = random_scene(61, dims, 8.0, Vec3::new(-0.4, 0.5, 0.77));
    let b = random_scene(62, dims, 8.0, Vec3::new(0.3, 0.1, 0.8));
    for (name, kv) in [
        ("single", vec![]),
        ("single", vec![("integrator", "lattice"), ("sky", "unoccluded")]),
        ("mfs", vec![]),
        ("mfs", vec![("sky", "none")]),
        ("octaves", vec![]),
        ("octaves", vec![("octaves", "1"), ("sky", "none")]),
        ("escape", vec![]),
        ("escape", vec![("coarse", "1")]),
        ("escape", vec![("coarse", "3"), ("sky", "none")]),
    ] {
        let m = model(name, &kv);
        let mut cache = LightCache::new(m.clone());
        drop(cache.update(&a, 1).unwrap());
        let got = cache.update(&b, 2).unwrap();
        assert_eq!(*got, m.compute(&b).unwrap(), "{name} {kv:?}");
        drop(got);
        let got = cache.update(&a, 3).unwrap();
        assert_eq!(*got, m.compute(&a).unwrap(), "{name} {kv:?}");
    }
    // `escape` keeps its escape-depth and coarse-grid buffers between passes (zeroing only
    // what the last pass wrote and this one does not): a sequence of scenes with other
    // occupancies, other grids and an empty one equals fresh computations.
    let c = random_scene(63, Dims::new(17, 26, 19, 4.0).unwrap(), 8.0, Vec3::new(0.5, -0.2, 0.6));
    let mut empty = a.clone();
    empty.density = Arc::new(DensityGrid::from_data(dims, a.density.bbox, vec![0.0; dims.cells()]).unwrap());
    empty.occupancy = Arc::new(Occupancy::build(&empty.density, 4));
    for kv in [vec![], vec![("coarse", "1")], vec![("coarse", "2"), ("reach", "0")]] {
        let m = model("escape", &kv);
        for s in [&a, &b, &c, &a, &empty, &b, &a, &c] {
            assert_eq!(m.compute(s).unwrap(), model("escape", &kv).compute(s).unwrap(), "escape {kv:?}");
        }
    }
}

#[test]
fn parameters_are_checked() {
    let cat = catalog();
    assert_eq!(cat.names(), vec!["single", "mfs", "octaves", "escape"]);
    let bad = |name: &str, k: &str, v: &str| {
        cat.create(name, &Params::new().with(k, Value::Text(v.into()))).unwrap_err()
    };
    assert!(bad("mfs", "gamma", "-1").message.contains("gamma"));
    assert!(bad("single", "sky_dirs", "7").message.contains("sky_dirs"));
    assert!(bad("octaves", "b", "1").message.contains("'b'"));
    assert!(bad("single", "gamma", "0.1").message.contains("no parameter"));
}

#[test]
fn fast_transmittance_matches_exp() {
    let mut worst = 0.0f64;
    for i in 0..200_000 {
        let tau = i as f32 * 69.0 / 200_000.0;
        let want = (-(tau as f64)).exp();
        let got = light::sweep::transmittance(tau) as f64;
        worst = worst.max((got - want).abs() / want);
    }
    assert!(worst < 5e-7, "relative error {worst}");
    assert_eq!(light::sweep::transmittance(0.0), 1.0);
    assert_eq!(light::sweep::transmittance(69.5), 0.0);
    assert_eq!(light::sweep::transmittance(f32::INFINITY), 0.0);
}

#[test]
fn monte_carlo_reference_white_furnace_and_black_medium() {
    let dims = Dims::new(12, 12, 12, 4.0).unwrap();
    let mut scene = random_scene(71, dims, 30.0, Vec3::new(0.2, 0.3, 0.9));
    let x = Vec3::new(0.1, 0.15, 0.75);
    // Albedo 1: every path escapes with weight 1, so the sky term is exactly 1.
    scene.medium = Medium::new(30.0, 1.0).unwrap();
    let r = light::mc::inscatter(&scene, x, Vec3::X, 200, 1);
    assert!((r.sky - 1.0).abs() < 1e-9 && r.sky_se < 1e-9, "{r:?}");
    assert!(r.ms > 0.0);
    // Albedo 0: nothing scatters twice; the sky term is the phase-weighted transmittance.
    scene.medium = Medium::new(30.0, 0.0).unwrap();
    let r = light::mc::inscatter(&scene, x, Vec3::X, 200, 1);
    assert_eq!(r.ms, 0.0);
    assert!(r.sky > 0.0 && r.sky < 1.0, "{r:?}");
}

#[test]
fn degenerate_grids_bricks_and_empty_scenes() {
    let configs: Vec<(&str, Vec<(&str, &str)>)> = vec![
        ("single", vec![]),
        ("single", vec![("integrator", "lattice")]),
        ("single", vec![("integrator", "sweep"), ("sky", "unoccluded")]),
        ("mfs", vec![("form", "harris")]),
        ("mfs", vec![]),
        ("octaves", vec![("diffuse", "1"), ("sky", "none")]),
    ];
    let suns = [Vec3::Z, -Vec3::X, Vec3::new(0.3, -0.8, 0.2), Vec3::new(1.0, 1.0, 1.0)];
    let mut rng = SplitMix64::stream(81, 0, 0, 0);
    for (nx, ny, nz) in [(1, 1, 1), (1, 5, 1), (2, 1, 3), (7, 3, 1), (9, 9, 9)] {
        for brick in [1, 2, 8] {
            let dims = Dims::new(nx, ny, nz, 4.0).unwrap();
            let bbox = Bbox::new(Vec3::ZERO, Vec3::new(nx as f32, ny as f32 * 0.5, nz as f32 * 2.0)).unwrap();
            for empty in [false, true] {
                let data =
                    (0..dims.cells()).map(|_| if empty { 0.0 } else { rng.next_f32() * 3.0 }).collect();
                let grid = DensityGrid::from_data(dims, bbox, data).unwrap();
                for sun in suns {
                    let mut scene = scene_from(grid.clone(), 2.0, 0.9, sun, 0.5);
                    scene.occupancy = Arc::new(Occupancy::build(&scene.density, brick));
                    for (name, kv) in &configs {
                        let v = model(name, kv).compute(&scene).unwrap();
                        let what = format!("{name} {kv:?} {dims} brick {brick} empty {empty} sun {sun}");
                        check_bounds(&v, 0.5, &what);
                        assert_eq!(v.sun.len(), dims.cells(), "{what}");
                        if empty {
                            assert!(v.sun.iter().all(|x| *x == 0.0), "{what}: empty bricks hold 0");
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn mismatched_occupancy_is_an_error_not_a_panic() {
    let a = random_scene(91, Dims::new(16, 16, 16, 4.0).unwrap(), 4.0, Vec3::Z);
    let mut b = random_scene(92, Dims::new(24, 16, 16, 4.0).unwrap(), 4.0, Vec3::Z);
    b.occupancy = a.occupancy.clone();
    for name in ["single", "mfs", "octaves"] {
        let e = model(name, &[]).compute(&b).unwrap_err();
        assert!(e.message.contains("occupancy") && e.help.is_some(), "{e}");
    }
}
