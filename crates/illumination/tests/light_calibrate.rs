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
