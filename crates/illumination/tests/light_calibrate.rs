//! Measurements behind the light models' choices (run with `--ignored --nocapture`):
//! integrators against the exact optical depth on the Mitsuba check cloud and the bench scene.

use glam::Vec3;
use nimbus_core::{Catalog, Params, PluginKind, Value};
use nimbus_density::Occupancy;
use nimbus_illumination::light::{self, bench, LightModel};
use nimbus_illumination::{Medium, Sky, Sun, VolumeScene};
use std::sync::Arc;

const MITSUBA: &str = "/work/shared/reference/mitsuba-check/cloud.vol";

fn model(name: &str, kv: &[(&str, &str)]) -> Arc<dyn LightModel> {
    let mut p = Params::new();
    for (k, v) in kv {
        p.insert(k, Value::Text(v.to_string()));
    }
    Catalog::new(PluginKind::LightModel, light::light_entries()).create(name, &p).unwrap()
}

pub fn mitsuba_scene() -> Option<VolumeScene> {
    let g = nimbus_density::volume::read_vol(std::path::Path::new(MITSUBA)).ok()?;
    let occupancy = Arc::new(Occupancy::build(&g, 4));
    Some(VolumeScene {
        density: Arc::new(g),
        occupancy,
        medium: Medium::new(18.0, 0.98).unwrap(),
        phase: Arc::new(bench::BenchHg(0.5)),
        sun: Sun::new(Vec3::new(-0.4, 0.5, 0.77), 2.5).unwrap(),
        sky: Sky::new(0.08).unwrap(),
    })
}

fn compare(label: &str, scene: &VolumeScene) {
    let exact = model("single", &[("sky", "none")]).compute(scene).unwrap();
    let mut cells = Vec::new();
    light::for_each_occupied(scene, |i| {
        if scene.density.data[i] > 0.0 {
            cells.push(i)
        }
    });
    for integrator in ["sweep", "lattice"] {
        let v = model("single", &[("sky", "none"), ("integrator", integrator)]).compute(scene).unwrap();
        // Error weighted by density (what scatters), absolute and relative to the mean T.
        let (mut e, mut w, mut t, mut worst) = (0.0f64, 0.0f64, 0.0f64, 0.0f32);
        for &c in &cells {
            let d = scene.density.data[c] as f64;
            e += d * (v.sun[c] - exact.sun[c]).abs() as f64;
            t += d * exact.sun[c] as f64;
            w += d;
            worst = worst.max((v.sun[c] - exact.sun[c]).abs());
        }
        println!("{label}: {integrator:>8} vs exact: density-weighted mean |ΔT| {:.2e} ({:.2} % of mean T), worst {worst:.3}", e / w, 100.0 * e / t);
    }
}

#[test]
#[ignore]
fn integrators_on_real_clouds() {
    if let Some(s) = mitsuba_scene() {
        compare("mitsuba cloud 48x48x40", &s);
    }
    let s = bench::blob_scene(96, 6, 0.15, 7, Vec3::new(-0.4, 0.5, 0.77)).unwrap();
    compare("blob scene 96³", &s);
}

struct Probe {
    x: Vec3,
    omega: Vec3,
    weight: f64,
    t_exact: f64,
    r: light::mc::Inscatter,
}

/// Random points of non-zero density, seen from `eye`, with their Monte Carlo in-scatter.
fn probes(scene: &VolumeScene, eye: Vec3, count: usize, paths: usize) -> Vec<Probe> {
    use rayon::prelude::*;
    let g = &scene.density;
    let h = g.bbox.cell_size(g.dims);
    let max = g.max_value();
    let mut rng = nimbus_core::rng::SplitMix64::stream(99, 1, 2, 3);
    let mut pts = Vec::new();
    while pts.len() < count {
        let p = g.bbox.min + Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * g.bbox.size();
        let d = g.sample(p);
        if d > 0.05 * max {
            pts.push((p, d));
        }
    }
    let _ = h;
    pts.par_iter()
        .enumerate()
        .map(|(n, &(x, d))| {
            let c = g.to_cell_coords(x);
            let tau = scene.medium.sigma_t as f64
                * light::march::density_integral(g, &scene.occupancy, c, scene.sun.dir);
            Probe {
                x,
                omega: (eye - x).normalize(),
                weight: d as f64,
                t_exact: (-tau).exp(),
                r: light::mc::inscatter(scene, x, (eye - x).normalize(), paths, n as u64),
            }
        })
        .collect()
}

/// Density-weighted mean |error| of the in-scattered radiance, relative to the mean reference,
/// and the signed bias, for the full L_s and for the indirect part alone.
fn score(scene: &VolumeScene, probes: &[Probe], v: &light::LightVolume) -> (f64, f64, f64) {
    let e = scene.sun.irradiance as f64;
    let l = scene.sky.radiance as f64;
    let (mut err, mut bias, mut refsum, mut ind_err, mut ind_ref) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in probes {
        let cos = (-scene.sun.dir).dot(p.omega);
        let ph = scene.phase.eval(cos) as f64;
        let direct_ref = e * ph * p.t_exact;
        let ind = e * p.r.ms + l * p.r.sky;
        let sun = v.sample(&v.sun, p.x) as f64;
        let ms = v.sample(&v.ms, p.x) as f64;
        let sky = v.sample(&v.sky, p.x) as f64;
        let model_ind = e * ms + l * sky;
        let model = e * ph * sun + model_ind;
        let reference = direct_ref + ind;
        err += p.weight * (model - reference).abs();
        bias += p.weight * (model - reference);
        refsum += p.weight * reference;
        ind_err += p.weight * (model_ind - ind).abs();
        ind_ref += p.weight * ind;
    }
    (err / refsum, bias / refsum, ind_err / ind_ref)
}

fn calibrate(label: &str, scene: &VolumeScene, eye: Vec3, count: usize, paths: usize) {
    let t = std::time::Instant::now();
    let pr = probes(scene, eye, count, paths);
    let se: f64 = pr.iter().map(|p| p.r.ms_se / p.r.ms.max(1e-9)).sum::<f64>() / pr.len() as f64;
    let frac_ind: f64 = {
        let e = scene.sun.irradiance as f64;
        let l = scene.sky.radiance as f64;
        let (mut ind, mut all) = (0.0, 0.0);
        for p in &pr {
            let ph = scene.phase.eval((-scene.sun.dir).dot(p.omega)) as f64;
            let i = e * p.r.ms + l * p.r.sky;
            ind += p.weight * i;
            all += p.weight * (i + e * ph * p.t_exact);
        }
        ind / all
    };
    println!(
        "{label}: {} probes x {paths} paths in {:.1} s, mean relative s.e. of ms {:.1} %, indirect share of L_s {:.0} %",
        pr.len(),
        t.elapsed().as_secs_f64(),
        100.0 * se,
        100.0 * frac_ind
    );
    let mut rows: Vec<(String, f64, f64, f64)> = Vec::new();
    let mut run = |name: &str, kv: &[(&str, &str)]| {
        let v = model(name, kv).compute(scene).unwrap();
        let (e, b, ie) = score(scene, &pr, &v);
        rows.push((format!("{name} {kv:?}"), e, b, ie));
    };
    run("single", &[]);
    run("single", &[("sky", "unoccluded")]);
    run("single", &[("integrator", "lattice")]);
    run("mfs", &[]);
    run("mfs", &[("form", "harris")]);
    run("octaves", &[]);
    for c in ["0.5", "0.6", "0.7", "0.8"] {
        for b in ["0.2", "0.3", "0.4", "0.5"] {
            for n in ["4", "8"] {
                for d in ["0", "0.5", "1", "2"] {
                    run("octaves", &[("c", c), ("b", b), ("octaves", n), ("diffuse", d)]);
                }
            }
        }
    }
    run("octaves", &[("sky_diffusive", "false")]);
    run("octaves", &[("sky_dirs", "14")]);
    run("octaves", &[("integrator", "exact")]);
    rows.sort_by(|a, b| a.1.total_cmp(&b.1));
    println!("{:<60} {:>9} {:>9} {:>11}", "model", "|err| %", "bias %", "indirect %");
    for (name, e, b, ie) in
        rows.iter().take(12).chain(rows.iter().filter(|r| !r.0.starts_with("octaves [(\"c\"")))
    {
        println!("{name:<60} {:>9.1} {:>9.1} {:>11.1}", 100.0 * e, 100.0 * b, 100.0 * ie);
    }
}

#[test]
#[ignore]
fn calibrate_against_monte_carlo() {
    if let Some(s) = mitsuba_scene() {
        calibrate("mitsuba cloud", &s, Vec3::new(2.3, -2.1, 1.2), 96, 1000);
    }
    let s = bench::blob_scene(64, 6, 0.15, 7, Vec3::new(-0.4, 0.5, 0.77)).unwrap();
    calibrate("blob scene 64³ (σ_t·h 0.94, albedo 0.95)", &s, Vec3::new(2.0, -1.5, 0.8), 96, 1000);
}

/// Grey radiance (mean of R, G, B) of an EXR, row-major, with its width.
fn read_exr(path: &str) -> (usize, Vec<f32>) {
    let img = exr::prelude::read_first_rgba_layer_from_file(
        path,
        |res, _| (res.width(), vec![0.0f32; res.width() * res.height()]),
        |(w, px): &mut (usize, Vec<f32>), pos, (r, g, b, _a): (f32, f32, f32, f32)| {
            px[pos.y() * *w + pos.x()] = (r + g + b) / 3.0;
        },
    )
    .unwrap();
    img.layer_data.channel_data.pixels
}

/// A plain eye pass over a light volume (fine midpoint steps, exact per step for constant σ),
/// so the image error is the light model's, not a renderer's: per pixel (radiance, 1 − T).
/// First-order sky visibility per cell, V(ω_s) ≈ a0 + a1·ω_s, from a Lebedev quadrature.
fn sky_l1(scene: &VolumeScene, dirs: usize) -> [Vec<f32>; 4] {
    let n = scene.density.dims.cells();
    let mut a = [vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]];
    for (k, (d, w)) in light::sky::lebedev(dirs).unwrap().into_iter().enumerate() {
        let [a0, ax, ay, az] = &mut a;
        light::sweep::sweep(
            scene,
            light::sweep::SweepSpec {
                dir: d,
                default: 0.0,
                step: |p, t| p + t,
                emit: |tau| {
                    let t = w * light::sweep::transmittance(tau);
                    [t, 3.0 * t * d.x, 3.0 * t * d.y, 3.0 * t * d.z]
                },
                outs: [a0, ax, ay, az],
                accumulate: k > 0,
            },
        );
    }
    a
}

fn eye_pass(
    scene: &VolumeScene,
    v: &light::LightVolume,
    size: usize,
    sub: usize,
    log_sun: bool,
) -> Vec<(f64, f64)> {
    eye_pass_sky(scene, v, size, sub, log_sun, None)
}

fn eye_pass_sky(
    scene: &VolumeScene,
    v: &light::LightVolume,
    size: usize,
    sub: usize,
    log_sun: bool,
    l1: Option<&[Vec<f32>; 4]>,
) -> Vec<(f64, f64)> {
    use rayon::prelude::*;
    let cam = nimbus_core::Camera {
        origin: Vec3::new(2.3, -2.1, 1.2),
        target: Vec3::new(0.0, 0.0, 0.5),
        up: Vec3::Z,
        fov: 32.0,
        width: size as u32,
        height: size as u32,
    }
    .basis()
    .unwrap();
    let g = &scene.density;
    let ds = g.bbox.cell_size(g.dims).min_element() / 4.0;
    let (e, l) = (scene.sun.irradiance, scene.sky.radiance);
    let g_mean = scene.phase.mean_cosine();
    (0..size * size)
        .into_par_iter()
        .map(|px| {
            let (x, y) = (px % size, px / size);
            let (mut acc, mut alpha) = (0.0f64, 0.0f64);
            for s in 0..sub * sub {
                let fx = x as f32 + ((s % sub) as f32 + 0.5) / sub as f32;
                let fy = y as f32 + ((s / sub) as f32 + 0.5) / sub as f32;
                let d = cam.dir(fx, fy);
                let ph = scene.phase.eval(scene.sun.dir.dot(d));
                let (mut rad, mut t) = (0.0f32, 1.0f32);
                if let Some((t0, t1)) = g.bbox.intersect(cam.origin, d) {
                    let steps = ((t1 - t0) / ds).ceil() as usize;
                    let dt = (t1 - t0) / steps.max(1) as f32;
                    for k in 0..steps {
                        let p = cam.origin + d * (t0 + (k as f32 + 0.5) * dt);
                        let sigma = scene.medium.sigma_t * g.sample(p);
                        if sigma > 0.0 {
                            let sun = if log_sun { v.sample_sun(p) } else { v.sample(&v.sun, p) };
                            let sky = match l1 {
                                // ∫ p(−ω_s·ω) (a0 + a1·ω_s) dω_s = a0 − g·a1·ω, ω = −d.
                                Some(a) => {
                                    v.sample(&a[0], p)
                                        + g_mean
                                            * (v.sample(&a[1], p) * d.x
                                                + v.sample(&a[2], p) * d.y
                                                + v.sample(&a[3], p) * d.z)
                                }
                                None => v.sample_sky(p, d, g_mean),
                            };
                            let ls = e * (ph * sun + v.sample(&v.ms, p)) + l * sky;
                            let tr = (-sigma * dt).exp();
                            rad += t * (1.0 - tr) * scene.medium.albedo * ls;
                            t *= tr;
                        }
                    }
                }
                acc += (rad + t * l) as f64;
                alpha += (1.0 - t) as f64;
            }
            let n = (sub * sub) as f64;
            (acc / n, alpha / n)
        })
        .collect()
}

/// Block error against a Mitsuba image: (mean |rel diff|, bias, blocks), over 8×8 blocks where
/// at least 20 % of the light is blocked.
fn image_error(img: &[(f64, f64)], reference: &str) -> (f64, f64, usize) {
    let (w, r) = read_exr(reference);
    let b = w / 12;
    let (mut abs, mut bias, mut sum, mut n) = (0.0, 0.0, 0.0, 0);
    for by in 0..12 {
        for bx in 0..12 {
            let (rad, alpha) = img[by * 12 + bx];
            if alpha < 0.2 {
                continue;
            }
            let mut m = 0.0f64;
            for y in by * b..(by + 1) * b {
                for x in bx * b..(bx + 1) * b {
                    m += r[y * w + x] as f64;
                }
            }
            m /= (b * b) as f64;
            abs += (rad - m).abs();
            bias += rad - m;
            sum += m;
            n += 1;
        }
    }
    (abs / sum, bias / sum, n)
}

#[test]
#[ignore]
fn images_against_mitsuba() {
    let Some(scene) = mitsuba_scene() else { return };
    let dir = "/work/shared/reference/mitsuba-check";
    let mut rows = Vec::new();
    let mut run = |name: &str, kv: &[(&str, &str)], reference: &str| {
        let v = model(name, kv).compute(&scene).unwrap();
        for log_sun in [false, true] {
            let img = eye_pass(&scene, &v, 12, 8, log_sun);
            let (e, b, n) = image_error(&img, &format!("{dir}/{reference}.exr"));
            let how = if log_sun { "exp(-lerp tau)" } else { "lerp T" };
            rows.push((format!("{name} {kv:?} vs {reference}, {how}"), e, b, n));
        }
    };
    run("single", &[], "single");
    run("single", &[("integrator", "lattice")], "single");
    run("single", &[("integrator", "sweep")], "single");
    run("single", &[("sky_dirs", "26")], "single");
    run("single", &[("sky_dirs", "6")], "single");
    run("single", &[("sky_directional", "false")], "single");
    run("single", &[("sky", "unoccluded")], "single");
    run("single", &[], "full");
    run("mfs", &[], "full");
    run("mfs", &[("form", "harris")], "full");
    run("octaves", &[("c", "0.5"), ("b", "0.5"), ("octaves", "3"), ("sky_diffusive", "false")], "full");
    run("octaves", &[("integrator", "exact")], "full");
    if std::env::var("NIMBUS_GRID").is_ok() {
        for c in ["0.6", "0.7", "0.8"] {
            for b in ["0.2", "0.3", "0.4", "0.5"] {
                for n in ["4", "8"] {
                    run("octaves", &[("c", c), ("b", b), ("octaves", n)], "full");
                }
            }
        }
    }
    for dirs in [6, 14, 26] {
        let v = model("single", &[]).compute(&scene).unwrap();
        let a = sky_l1(&scene, dirs);
        for log_sun in [false, true] {
            let img = eye_pass_sky(&scene, &v, 12, 8, log_sun, Some(&a));
            let (e, b, n) = image_error(&img, &format!("{dir}/single.exr"));
            rows.push((
                format!("single, directional sky L1 ({dirs} dirs), log {log_sun} vs single"),
                e,
                b,
                n,
            ));
        }
    }
    println!("{:<78} {:>8} {:>8} {:>7}", "model vs Mitsuba", "|err| %", "bias %", "blocks");
    for (name, e, b, n) in &rows {
        println!("{name:<78} {:>8.1} {:>8.1} {n:>7}", 100.0 * e, 100.0 * b);
    }
}

/// `single` through the reference eye pass against the path tracer's single-scattering mode,
/// pixel by pixel (12×12 pixels = 8×8 blocks of the Mitsuba view), within noise.
#[test]
fn single_matches_path_tracer_single_mode() {
    let Some(scene) = mitsuba_scene() else { return };
    let cam = nimbus_core::Camera {
        origin: Vec3::new(2.3, -2.1, 1.2),
        target: Vec3::new(0.0, 0.0, 0.5),
        up: Vec3::Z,
        fov: 32.0,
        width: 12,
        height: 12,
    };
    let pt = nimbus_illumination::PathTracer {
        spp: 1024,
        seed: 5,
        mode: nimbus_illumination::PathMode::SingleScatter,
        max_depth: None,
    };
    let reference = pt.render(&scene, &cam).unwrap();
    for integrator in ["exact", "lattice", "sweep"] {
        let v = model("single", &[("integrator", integrator)]).compute(&scene).unwrap();
        let mine = eye_pass(&scene, &v, 12, 8, true);
        let (mut sum_d, mut sum_r, mut var, mut worst) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for (k, &(rad, alpha)) in mine.iter().enumerate() {
            let px = reference.image.data[k];
            let r = ((px[0] + px[1] + px[2]) / 3.0) as f64;
            let se = reference.stderr[k] as f64;
            if alpha < 0.2 {
                continue;
            }
            let excess = ((rad - r).abs() - 3.0 * se).max(0.0) / r;
            worst = worst.max(excess);
            sum_d += rad - r;
            sum_r += r;
            var += se * se;
        }
        let bias = sum_d / sum_r;
        let bias_se = var.sqrt() / sum_r;
        println!(
        "single ({integrator}) vs path tracer single mode: bias {:.2} % ± {:.2} %, worst pixel beyond 3σ {:.1} %",
        100.0 * bias,
        100.0 * bias_se,
        100.0 * worst
    );
        if integrator == "exact" {
            assert!(bias.abs() <= 0.02 + 3.0 * bias_se, "bias {bias}");
            assert!(worst <= 0.08, "a pixel is {worst} beyond noise");
        }
    }
}

/// Every model against the path tracer's full mode on the Mitsuba view (printed; the numbers
/// behind docs/light.md's choice of `octaves`).
#[test]
#[ignore]
fn models_against_path_tracer_full_mode() {
    let Some(scene) = mitsuba_scene() else { return };
    let cam = nimbus_core::Camera {
        origin: Vec3::new(2.3, -2.1, 1.2),
        target: Vec3::new(0.0, 0.0, 0.5),
        up: Vec3::Z,
        fov: 32.0,
        width: 12,
        height: 12,
    };
    let pt = nimbus_illumination::PathTracer {
        spp: 512,
        seed: 9,
        mode: nimbus_illumination::PathMode::Full,
        max_depth: None,
    };
    let t = std::time::Instant::now();
    let reference = pt.render(&scene, &cam).unwrap();
    println!("path tracer full, 12x12 at 512 spp: {:.1} s", t.elapsed().as_secs_f64());
    for (name, kv) in [
        ("single", vec![]),
        ("mfs", vec![]),
        ("octaves", vec![]),
        ("octaves", vec![("c", "0.8"), ("b", "0.5")]),
        ("octaves", vec![("c", "0.7"), ("b", "0.4")]),
    ] {
        let v = model(name, &kv).compute(&scene).unwrap();
        let mine = eye_pass(&scene, &v, 12, 8, true);
        let (mut abs, mut d, mut r_sum) = (0.0f64, 0.0f64, 0.0f64);
        for (k, &(rad, alpha)) in mine.iter().enumerate() {
            if alpha < 0.2 {
                continue;
            }
            let px = reference.image.data[k];
            let r = ((px[0] + px[1] + px[2]) / 3.0) as f64;
            abs += (rad - r).abs();
            d += rad - r;
            r_sum += r;
        }
        println!(
            "{name} {kv:?} vs path tracer full: |err| {:.1} %, bias {:.1} %",
            100.0 * abs / r_sum,
            100.0 * d / r_sum
        );
    }
}
