//! The path tracer against closed forms: transmittance through a slab, single scattering of a
//! slab, the white furnace, and energy bounds. Tolerances come from the per-pixel standard
//! error the tracer reports (5σ per pixel — the estimators are skewed, so the sample σ of a few
//! hundred samples can be low — and 3σ for image means).

use glam::Vec3;
use nimbus_core::{Bbox, Camera, Dims, Params, Value};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::{Medium, PathImage, PathMode, PathTracer, PhaseFunction, Sky, Sun, VolumeScene};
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
    sun: Sun,
    sky: f32,
) -> VolumeScene {
    let occ = Occupancy::build(&grid, 4);
    VolumeScene {
        density: Arc::new(grid),
        occupancy: Arc::new(occ),
        medium: Medium::new(sigma_t, albedo).unwrap(),
        phase: ph,
        sun,
        sky: Sky::new(sky).unwrap(),
    }
}

/// A wide slab z ∈ [0, 1] over x, y ∈ [−50, 50] with density values `vz` at the cell centres in z.
fn slab(vz: &[f32]) -> DensityGrid {
    let dims = Dims::new(4, 4, vz.len(), 4.0).unwrap();
    let bbox = Bbox::new(Vec3::new(-50.0, -50.0, 0.0), Vec3::new(50.0, 50.0, 1.0)).unwrap();
    let data = (0..dims.cells()).map(|i| vz[i / 16]).collect();
    DensityGrid::from_data(dims, bbox, data).unwrap()
}

fn grey(p: [f32; 4]) -> f64 {
    ((p[0] + p[1] + p[2]) / 3.0) as f64
}

/// Expected pixel values: `f(dir)` averaged over a 12×12 grid of the pixel's footprint.
fn expected(cam: &Camera, f: &dyn Fn(Vec3) -> f64) -> Vec<f64> {
    let b = cam.basis().unwrap();
    let mut out = Vec::new();
    for y in 0..cam.height {
        for x in 0..cam.width {
            let mut s = 0.0;
            for j in 0..12 {
                for i in 0..12 {
                    s += f(b.dir(x as f32 + (i as f32 + 0.5) / 12.0, y as f32 + (j as f32 + 0.5) / 12.0));
                }
            }
            out.push(s / 144.0);
        }
    }
    out
}

/// Per-pixel agreement within 5σ (+ `floor`), and the image mean within 3σ.
fn assert_matches(label: &str, img: &PathImage, want: &[f64], floor: f64) {
    assert!(img.image.is_valid());
    let (mut d_sum, mut var_sum) = (0.0, 0.0);
    for (k, (p, w)) in img.image.data.iter().zip(want).enumerate() {
        let se = img.stderr[k] as f64;
        let d = grey(*p) - w;
        if std::env::var("NIMBUS_PIXELS").is_ok() {
            eprintln!("{label} {k}: {:.5} exact {w:.5} se {se:.5} ({:+.1}σ)", grey(*p), d / se);
        }
        assert!(d.abs() <= 5.0 * se + floor, "{label}: pixel {k}: {} vs exact {w} (se {se})", grey(*p));
        d_sum += d;
        var_sum += se * se;
    }
    let n = want.len() as f64;
    let mean_want = want.iter().sum::<f64>() / n;
    assert!(
        (d_sum / n).abs() <= 3.0 * var_sum.sqrt() / n + floor,
        "{label}: image mean off by {} (σ {}, exact mean {mean_want})",
        d_sum / n,
        var_sum.sqrt() / n
    );
}

fn down_camera(fov: f32) -> Camera {
    Camera {
        origin: Vec3::new(0.3, -0.2, 3.0),
        target: Vec3::new(0.5, 0.4, 0.0),
        up: Vec3::Y,
        fov,
        width: 8,
        height: 8,
    }
}

#[test]
fn transmittance_through_an_absorbing_slab() {
    // Density linear in z between cell centres, clamped in the outer half cells (conventions):
    // ∫ ρ dz = h/2·v0 + Σ h(v_k + v_{k+1})/2 + h/2·v_last.
    let vz = [0.2f32, 1.0, 3.0, 0.5, 0.0, 2.0];
    let h = 1.0 / vz.len() as f64;
    let column: f64 = h / 2.0 * (vz[0] + vz[vz.len() - 1]) as f64
        + vz.windows(2).map(|w| h * (w[0] + w[1]) as f64 / 2.0).sum::<f64>();
    for sigma_t in [0.5f32, 2.0] {
        let s =
            scene(slab(&vz), sigma_t, 0.0, phase("isotropic", None), Sun::new(Vec3::Z, 1.0).unwrap(), 1.5);
        let cam = down_camera(30.0);
        let img =
            PathTracer { spp: 256, seed: 3, mode: PathMode::Full, max_depth: None }.render(&s, &cam).unwrap();
        let want = expected(&cam, &|d| 1.5 * (-(sigma_t as f64) * column / (d.z.abs() as f64)).exp());
        assert_matches(&format!("slab sigma_t {sigma_t}"), &img, &want, 1e-5);
        // Alpha is 1 − transmittance of the primary rays; with albedo 0 the radiance is the
        // background times that same transmittance, sample by sample.
        for p in &img.image.data {
            assert!(
                (p[3] as f64 - (1.0 - grey(*p) / 1.5)).abs() < 1e-5,
                "alpha {} vs radiance {}",
                p[3],
                grey(*p)
            );
        }
    }
}

#[test]
fn single_scattering_of_a_uniform_slab() {
    // Closed forms for a slab of optical thickness τ, sun cosine μs, view cosine μv:
    // reflected  L = a·E·p(cos θ)·μs/(μs + μv)·(1 − e^{−τ(1/μs + 1/μv)}),
    // transmitted L = a·E·p(cos θ)·μs/(μv − μs)·(e^{−τ/μv} − e^{−τ/μs}).
    let sun_dir = Vec3::new(0.3, -0.4, 0.8).normalize();
    let (a, e) = (0.9f32, 2.0f32);
    for (tau, name, g) in [
        (0.05f32, "henyey-greenstein", Some(0.6)),
        (1.2, "cornette-shanks", Some(-0.3)),
        (0.3, "rayleigh", None),
    ] {
        let ph = phase(name, g);
        let s = scene(slab(&[1.0; 4]), tau, a, ph.clone(), Sun::new(sun_dir, e).unwrap(), 0.0);
        let mu_s = sun_dir.z as f64;
        let k = |d: Vec3| (a * e * ph.eval(d.dot(sun_dir))) as f64;
        let tau = tau as f64;
        let pt = PathTracer { spp: 256, seed: 5, mode: PathMode::SingleScatter, max_depth: None };
        let above = down_camera(20.0);
        let img = pt.render(&s, &above).unwrap();
        let want = expected(&above, &|d| {
            let mu_v = d.z.abs() as f64;
            k(d) * mu_s / (mu_s + mu_v) * (1.0 - (-tau * (1.0 / mu_s + 1.0 / mu_v)).exp())
        });
        assert_matches(&format!("reflected {name} tau {tau}"), &img, &want, 1e-6);
        let below = Camera { origin: Vec3::new(-0.2, 0.1, -2.0), target: Vec3::new(0.0, 0.5, 1.0), ..above };
        let img = pt.render(&s, &below).unwrap();
        let want = expected(&below, &|d| {
            let mu_v = d.z.abs() as f64;
            k(d) * mu_s / (mu_v - mu_s) * ((-tau / mu_v).exp() - (-tau / mu_s).exp())
        });
        assert_matches(&format!("transmitted {name} tau {tau}"), &img, &want, 1e-6);
    }
}

/// A lumpy cloud in [−1, 1]² × [0, 1.4].
fn cloud() -> DensityGrid {
    nimbus_illumination::path::bench::bench_cloud(24, 24, 20).unwrap()
}

fn cloud_camera() -> Camera {
    Camera {
        origin: Vec3::new(2.3, -2.1, 1.2),
        target: Vec3::new(0.0, 0.0, 0.5),
        up: Vec3::Z,
        fov: 40.0,
        width: 10,
        height: 10,
    }
}

#[test]
fn white_furnace_returns_the_sky() {
    // Albedo 1 under a uniform sky and no sun: radiance is exactly the sky everywhere, for any
    // phase function and any density, with unlimited bounces.
    for (name, g) in [
        ("henyey-greenstein", Some(0.8)),
        ("isotropic", None),
        ("cornette-shanks", Some(0.5)),
        ("fan2014", Some(0.3)),
    ] {
        let s = scene(cloud(), 12.0, 1.0, phase(name, g), Sun::new(Vec3::Z, 0.0).unwrap(), 0.7);
        for cam in [cloud_camera(), Camera { origin: Vec3::new(0.1, -0.1, 0.6), ..cloud_camera() }] {
            let img = PathTracer { spp: 48, seed: 9, mode: PathMode::Full, max_depth: None }
                .render(&s, &cam)
                .unwrap();
            assert_matches(&format!("furnace {name}"), &img, &vec![0.7; 100], 1e-4);
            assert_eq!(img.stats.truncated, 0);
        }
    }
}

#[test]
fn energy_is_never_created() {
    let ph = phase("henyey-greenstein", Some(0.7));
    // Sky only, absorbing medium: radiance at most the sky.
    let s = scene(cloud(), 12.0, 0.8, ph.clone(), Sun::new(Vec3::Z, 0.0).unwrap(), 1.0);
    let img = PathTracer { spp: 32, seed: 1, mode: PathMode::Full, max_depth: None }
        .render(&s, &cloud_camera())
        .unwrap();
    for (k, p) in img.image.data.iter().enumerate() {
        assert!(grey(*p) <= 1.0 + 4.0 * img.stderr[k] as f64, "pixel {k} = {} exceeds the sky", grey(*p));
    }
    // Single scattering of sun and sky: at most sky + E·max p (∫ σ_t T dt ≤ 1 along any ray).
    let sun = Sun::new(Vec3::new(-0.4, 0.5, 0.77), 3.0).unwrap();
    let s = scene(cloud(), 12.0, 1.0, ph.clone(), sun, 0.2);
    let img = PathTracer { spp: 32, seed: 1, mode: PathMode::SingleScatter, max_depth: None }
        .render(&s, &cloud_camera())
        .unwrap();
    let bound = 0.2 + 3.0 * ph.eval(1.0) as f64;
    for (k, p) in img.image.data.iter().enumerate() {
        assert!(grey(*p) <= bound + 4.0 * img.stderr[k] as f64);
    }
    // More bounces never lose light: full ≥ single scattering (image means, beyond noise).
    let full = PathTracer { spp: 32, seed: 2, mode: PathMode::Full, max_depth: None }
        .render(&s, &cloud_camera())
        .unwrap();
    let mean = |i: &PathImage| i.image.data.iter().map(|p| grey(*p)).sum::<f64>() / 100.0;
    let se = |i: &PathImage| i.stderr.iter().map(|e| (*e as f64).powi(2)).sum::<f64>().sqrt() / 100.0;
    assert!(mean(&full) > mean(&img) - 3.0 * (se(&full) + se(&img)));
}
