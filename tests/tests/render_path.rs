//! `raster` and `march` against the reference path tracer in single-scattering mode, on a small
//! scene whose light volume is computed naively and exactly for single scattering: sun = e^{−τ}
//! toward the sun, sky = (1/4π)∫ e^{−τ(ω')} dω' (isotropic phase, so the sky term is isotropic).

#[path = "render_util.rs"]
mod util;

use glam::Vec3;
use nimbus_core::{Catalog, Params, PluginKind, Value};
use nimbus_illumination::path::{PathMode, PathTracer};
use nimbus_illumination::{LightVolume, PhaseFunction, VolumeScene};
use nimbus_render::march::March;
use nimbus_render::raster::{Jitter, Raster};
use nimbus_render::{renderer_entries, Background, Ground, RenderInput, Renderer};
use std::sync::Arc;
use util::*;

#[derive(Debug)]
struct Iso;

impl PhaseFunction for Iso {
    fn name(&self) -> &str {
        "test-iso"
    }
    fn eval(&self, _: f32) -> f32 {
        1.0 / (4.0 * std::f32::consts::PI)
    }
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        (1.0 - 2.0 * u, self.eval(0.0))
    }
    fn mean_cosine(&self) -> f32 {
        0.0
    }
}

/// Optical depth from `p` along unit `d` to the box exit (midpoint rule, quarter-cell steps).
fn tau(s: &VolumeScene, p: Vec3, d: Vec3) -> f32 {
    let g = &s.density;
    let Some((_, t1)) = g.bbox.intersect(p, d) else { return 0.0 };
    let h = g.bbox.cell_size(g.dims).min_element() * 0.25;
    let m = ((t1 / h).ceil() as usize).max(1);
    let dt = t1 / m as f32;
    s.medium.sigma_t * (0..m).map(|q| g.sample(p + (q as f32 + 0.5) * dt * d)).sum::<f32>() * dt
}

fn single_scatter_light(s: &VolumeScene, with_sky: bool) -> LightVolume {
    let g = &s.density;
    let d = g.dims;
    let h = g.bbox.cell_size(d);
    // Fibonacci sphere directions for the sky integral.
    let n_dir = 96;
    let dirs: Vec<Vec3> = (0..n_dir)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f32 + 0.5) / n_dir as f32;
            let phi = i as f32 * 2.399_963;
            let r = (1.0 - z * z).sqrt();
            Vec3::new(r * phi.cos(), r * phi.sin(), z)
        })
        .collect();
    let (mut sun, mut sky) = (vec![0.0; d.cells()], vec![0.0; d.cells()]);
    let mut sky_dir: [Vec<f32>; 3] = Default::default();
    if with_sky {
        sky_dir = std::array::from_fn(|_| vec![0.0; d.cells()]);
    }
    let gm = s.phase.mean_cosine().abs();
    for k in 0..d.nz {
        for j in 0..d.ny {
            for i in 0..d.nx {
                let p = g.bbox.min + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * h;
                let n = d.index(i, j, k);
                sun[n] = (-tau(s, p, s.sun.dir)).exp();
                // Sky radiance per unit σ_s: L_sky·∫ p T dΩ = L_sky·(1/4π)·4π·mean(T).
                if !with_sky {
                    continue;
                }
                // Visibility V(ω) ≈ sky + sky_dir·ω toward the sky: sky_dir = 3·mean(T·ω), scaled
                // down where needed so sky − |ḡ|·|sky_dir| ≥ 0 (as the light models do).
                let t: Vec<f32> = dirs.iter().map(|&w| (-tau(s, p, w)).exp()).collect();
                sky[n] = t.iter().sum::<f32>() / n_dir as f32;
                let m1 = dirs.iter().zip(&t).map(|(w, t)| *w * *t).sum::<Vec3>() * (3.0 / n_dir as f32);
                let m = gm * m1.length();
                let m1 = if m > sky[n] { m1 * (sky[n] / m) } else { m1 };
                for c in 0..3 {
                    sky_dir[c][n] = m1[c];
                }
            }
        }
    }
    LightVolume {
        dims: d,
        bbox: g.bbox,
        sun,
        ms: vec![],
        sky: if with_sky { sky } else { vec![] },
        sky_dir,
        coarse_sky: Default::default(),
        coarse_light: Default::default(),
    }
}

/// Compare fine raster and march images with a single-scattering path-traced one.
fn check_against_path(s: &VolumeScene, l: &LightVolume, spp: u32, tol_total: f64, tol_rms: f64) {
    let cam = front_camera(20, 16);
    let max_bad = (cam.width * cam.height / 50) as usize;
    check_against_path_with(s, l, spp, tol_total, tol_rms, max_bad)
}

/// [`check_against_path`] allowing `max_bad` pixels beyond the per-pixel bound.
fn check_against_path_with(
    s: &VolumeScene,
    l: &LightVolume,
    spp: u32,
    tol_total: f64,
    tol_rms: f64,
    max_bad: usize,
) {
    let cam = front_camera(20, 16);
    let path =
        PathTracer { spp, seed: 3, mode: PathMode::SingleScatter, max_depth: None }.render(s, &cam).unwrap();
    let inp = RenderInput::new(s, Some(l), &cam);
    let total = |img: &nimbus_core::Image| img.data.iter().map(|p| p[0] as f64).sum::<f64>();
    let peak = path.image.data.iter().map(|p| p[0]).fold(0.0, f32::max);
    let se_total: f64 = path.stderr.iter().map(|e| (*e as f64).powi(2)).sum::<f64>().sqrt();
    for r in [
        // 4×4 rays per pixel: the path tracer's pixels are box averages (the conventions).
        Box::new(Raster {
            step: 0.25,
            exit: 0.0,
            jitter: Jitter::Off,
            scale: 1,
            samples: 4,
            ..Raster::default()
        }) as Box<dyn Renderer>,
        Box::new(March { step: 0.25, exit: 0.0, jitter: false, samples: 4 }),
    ] {
        let img = r.render(&inp).unwrap();
        // Per pixel within 4 standard errors plus 2 %, plus 0.2 % of the peak for rim pixels where
        // the tracer found no collision at all (its standard error is then 0).
        let mut bad = 0;
        for (n, (a, b)) in img.data.iter().zip(&path.image.data).enumerate() {
            if (a[0] - b[0]).abs() > 4.0 * path.stderr[n] + 0.02 * b[0] + 2e-3 * peak {
                bad += 1;
            }
            // Without sky the tracer estimates alpha by delta tracking: binomial noise.
            let noise = 4.0 * (b[3] * (1.0 - b[3]) / spp as f32).sqrt();
            assert!((a[3] - b[3]).abs() < 0.02 + noise, "{}: alpha {} vs path {}", r.name(), a[3], b[3]);
        }
        let (ta, tb) = (total(&img), total(&path.image));
        let e = rel_rmse(&img, &path.image);
        eprintln!("{}: total {ta} vs path {tb} ± {se_total}, relative RMS {e}, {bad} bad", r.name());
        assert!(bad <= max_bad, "{}: {bad} pixels outside the path tracer's error", r.name());
        assert!(
            (ta - tb).abs() < 4.0 * se_total + tol_total * tb,
            "{}: total {ta} vs path {tb} ± {se_total}",
            r.name()
        );
        assert!(e < tol_rms, "{}: relative RMS {e} against the path tracer", r.name());
    }
}

#[test]
fn light_volume_renderers_agree_with_single_scattering_path_tracing() {
    // Sun and sky, isotropic phase.
    let mut s = small_scene(12);
    s.phase = Arc::new(Iso);
    // Measured: image sums within 0.2 %, relative RMS 1.2 % (mostly the tracer's noise).
    let l = single_scatter_light(&s, true);
    check_against_path(&s, &l, 2048, 0.005, 0.02);
    // Sky only, forward HG: the directional sky term ḡ·sky_dir·d carries the anisotropy.
    let mut s = small_scene(12);
    s.phase = Arc::new(Hg(0.5));
    s.sun = nimbus_illumination::Sun::new(Vec3::new(0.0, 1.0, 0.4), 0.0).unwrap();
    // Measured at 12³: sums within 0.4 %, relative RMS 2.4 %, 11 of 320 pixels beyond 4σ + 2 %
    // (isotropic sky alone: 0.2 %, 1.0 %, 0; the sign flipped: 0.7 %, 3.8 %, 21). The renderers
    // follow `LightVolume::sample_sky` exactly (render_agree); what remains is the model's
    // first-order truncation of V(ω), poor for 12³ blobs whose visibility is a sharp step.
    let l = single_scatter_light(&s, true);
    check_against_path_with(&s, &l, 2048, 0.006, 0.03, 16);
    // Sun only, behind the cloud, strongly forward HG: checks the phase angle convention.
    let mut s = small_scene(24);
    s.phase = Arc::new(Hg(0.6));
    s.sun = nimbus_illumination::Sun::new(Vec3::new(0.0, 1.0, 0.4), 2.0).unwrap();
    s.sky = nimbus_illumination::Sky::new(0.0).unwrap();
    // Measured: sums within 1.6 % (3.6 % at 12³: trilinear interpolation of the light volume's
    // transmittance overestimates it between cell centres, O(h²)), relative RMS 4.5 % (the
    // tracer's per-pixel noise at 1024 spp is 3-5 %).
    let l = single_scatter_light(&s, false);
    check_against_path(&s, &l, 1024, 0.025, 0.06);
}

#[test]
fn path_plugin_wraps_the_path_tracer() {
    let s = small_scene(10);
    let cam = front_camera(10, 8);
    let cat = Catalog::new(PluginKind::Renderer, renderer_entries());
    let p = cat
        .create("path", &Params::new().with("spp", Value::Int(4)).with("mode", Value::Text("single".into())))
        .unwrap();
    let inp = RenderInput { seed: 2, frame: 1, ..RenderInput::new(&s, None, &cam) };
    let a = p.render(&inp).unwrap();
    assert!(a.is_valid());
    assert_eq!(a, p.render(&inp).unwrap(), "deterministic");
    assert_ne!(a, p.render(&RenderInput { frame: 2, ..inp }).unwrap(), "fresh noise per frame");
    let bg =
        Background { ground: Some(Ground { height: 0.0, albedo: Vec3::ONE * 0.3 }), ..Background::default() };
    let e = p.render(&RenderInput { background: bg, ..inp }).unwrap_err();
    assert!(e.help.is_some(), "{e}");
    assert!(cat.create("path", &Params::new().with("mode", Value::Text("double".into()))).is_err());
    // A medium so thick and white that every path reaches the event cap: an error, not a
    // silently dark image (σ_t 1e9, albedo 1; one path).
    let unit = nimbus_core::Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap();
    let mut thick = scene_from(blob_grid([8, 8, 8], unit, &[(Vec3::splat(0.5), 2.0, 1.0)]), 1e9, Vec3::Z);
    thick.medium = nimbus_illumination::Medium::new(1e9, 1.0).unwrap();
    let one = nimbus_core::Camera { fov: 5.0, ..front_camera(1, 1) };
    let p1 = cat.create("path", &Params::new().with("spp", Value::Int(8))).unwrap();
    let e = p1.render(&RenderInput::new(&thick, None, &one)).unwrap_err();
    assert!(e.message.contains("reached the cap"), "{e}");
}
