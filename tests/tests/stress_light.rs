//! Stress: every light model and the path tracer over random extreme media. Grids of sampled
//! sizes (1..130 on one axis), σ_t per cell from 1e−6 to 1e6, albedo 0..1, HG g in (−1, 1), sun
//! from the zenith to below the horizon, cameras inside, on a face and far away.
//!
//! Light volumes (every model at its defaults, and those with an occluded sky also with it on
//! the 2× coarser grid, `sky_res=2`): every buffer finite; the sun channel is a fraction of the beam (0..1, Harris's
//! forward gain must not create light); ms ≥ 0; sky in [0, 1]. Rendered with them, pixels obey
//! the energy bound of `stress_render`. The path tracer (both modes): finite, alpha in [0, 1];
//! under the sky alone every pixel is at most the sky radiance (albedo ≤ 1 creates no light);
//! single scattering obeys L ≤ L_sky + α·a·E·p_max.

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Camera, Dims, Params, Value};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::path::{PathMode, PathTracer};
use nimbus_illumination::{LightVolume, Medium, Sky, Sun, VolumeScene};
use nimbus_registry::Registry;
use nimbus_render::RenderInput;
use std::sync::Arc;

fn long() -> bool {
    std::env::var("NIMBUS_STRESS_LONG").is_ok_and(|v| v == "1")
}

fn log_uniform(rng: &mut SplitMix64, lo: f32, hi: f32) -> f32 {
    (lo.ln() + rng.next_f32() * (hi.ln() - lo.ln())).exp()
}

fn axis(rng: &mut SplitMix64) -> usize {
    const EDGES: [usize; 6] = [1, 2, 63, 64, 65, 130];
    if rng.next_f32() < 0.5 {
        EDGES[(rng.next_u64() % EDGES.len() as u64) as usize]
    } else {
        1 + (rng.next_u64() % 130) as usize
    }
}

fn random_scene(reg: &Registry, rng: &mut SplitMix64, n: usize) -> (VolumeScene, String) {
    // One long axis at most, the others small, so the exact light models stay cheap.
    let mut d = [axis(rng), 1 + (rng.next_u64() % 12) as usize, 1 + (rng.next_u64() % 10) as usize];
    d.rotate_left(n % 3);
    let dims = Dims::new(d[0], d[1], d[2], 16.0).unwrap();
    let h = log_uniform(rng, 0.01, 10.0);
    let size = Vec3::new(d[0] as f32, d[1] as f32, d[2] as f32) * h;
    let bbox = Bbox::new(
        Vec3::new(-0.5 * size.x, -0.5 * size.y, 0.0),
        Vec3::new(0.5 * size.x, 0.5 * size.y, size.z),
    )
    .unwrap();
    let uniform = (n % 3 == 0).then(|| log_uniform(rng, 1e-6, 1e6));
    let data: Vec<f32> = (0..dims.cells())
        .map(|_| match uniform {
            Some(v) => v,
            None if rng.next_f32() < 0.3 => 0.0,
            None => log_uniform(rng, 1e-6, 1e6),
        })
        .collect();
    let density = DensityGrid::from_data(dims, bbox, data).unwrap();
    let occupancy = Occupancy::build(&density, 4);
    let albedo = match n % 4 {
        0 => 0.0,
        1 => 1.0,
        _ => rng.next_f32(),
    };
    let g = (rng.next_f32() * 2.0 - 1.0) * 0.999;
    let phase =
        reg.phases.create("henyey-greenstein", &Params::new().with("g", Value::Float(g as f64))).unwrap();
    let elev = (90.0 - rng.next_f32() * 120.0).to_radians();
    let az = rng.next_f32() * std::f32::consts::TAU;
    let sun = Vec3::new(elev.cos() * az.cos(), elev.cos() * az.sin(), elev.sin());
    let scene = VolumeScene {
        density: Arc::new(density),
        occupancy: Arc::new(occupancy),
        medium: Medium::new(1.0, albedo).unwrap(),
        phase,
        sun: Sun::new(sun, log_uniform(rng, 0.1, 10.0)).unwrap(),
        sky: Sky::new(rng.next_f32()).unwrap(),
    };
    let what = format!(
        "case {n}: {dims} h={h:.3} uniform {uniform:?} a={albedo:.3} g={g:.3} sun elev {:.0}°",
        elev.to_degrees()
    );
    (scene, what)
}

fn camera(rng: &mut SplitMix64, s: &VolumeScene, n: usize) -> (Camera, &'static str) {
    let b = s.density.bbox;
    let c = 0.5 * (b.min + b.max);
    let r = 0.5 * b.size().length();
    let dir =
        Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.5, rng.next_f32() - 0.5).normalize_or(Vec3::X);
    let (origin, target, fov, place) = match n % 3 {
        0 => {
            let o = b.min + Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * b.size();
            (o, o + dir, 70.0, "inside")
        }
        1 => {
            let o = Vec3::new(b.min.x, c.y, c.z);
            (o, c, 60.0, "on a face")
        }
        _ => (c - dir * r * 1e4, c, 0.02, "far"),
    };
    (Camera { origin, target, up: Vec3::new(0.1, 0.2, 1.0), fov, width: 12, height: 10 }, place)
}

fn p_max(s: &VolumeScene) -> f32 {
    (0..=200).map(|i| s.phase.eval(-1.0 + i as f32 / 100.0)).fold(0.0f32, f32::max)
}

/// Largest value the `sun` channel of light model `name` (default parameters) may take: the
/// transmittance (≤ 1) for every model but `escape`, whose sun channel also carries the lobed
/// parts of its octaves and tail; its lobes are clipped to at most all of each term, so
/// sun ≤ T + Σ_{k<n}(a·c)^k + tail·Σ_{k≥n}(a·c)^k — every term's whole energy, reached only
/// where nothing attenuates and no light escapes.
fn sun_cap(reg: &Registry, name: &str, albedo: f32) -> f32 {
    if name != "escape" {
        return 1.0;
    }
    let r = reg.lights.find(name).unwrap().info.resolve(&Params::new()).unwrap();
    let (n, ac, tail) = (r.i64("octaves") as i32, albedo * r.f32("c"), r.f32("tail"));
    let mut cap = 1.0 + (1..n).map(|k| ac.powi(k)).sum::<f32>();
    if n > 1 && ac < 1.0 {
        cap += tail * ac.powi(n) / (1.0 - ac);
    }
    cap
}

fn check_light(l: &LightVolume, s: &VolumeScene, sun_cap: f32, what: &str) -> (f32, f32, f32) {
    let cells = s.density.dims.cells();
    assert_eq!(l.sun.len(), cells, "{what}: sun buffer");
    assert!(l.ms.is_empty() || l.ms.len() == cells, "{what}: ms buffer");
    assert!(l.sky.is_empty() || l.sky.len() == cells, "{what}: sky buffer");
    let mut m = (0.0f32, 0.0f32, 0.0f32);
    for (i, &v) in l.sun.iter().enumerate() {
        assert!(
            v.is_finite() && (0.0..=sun_cap * (1.0 + 1e-5)).contains(&v),
            "{what}: sun[{i}] = {v} > {sun_cap}"
        );
        m.0 = m.0.max(v);
    }
    for (i, &v) in l.ms.iter().enumerate() {
        assert!(v.is_finite() && v >= 0.0, "{what}: ms[{i}] = {v}");
        m.1 = m.1.max(v);
    }
    for (i, &v) in l.sky.iter().enumerate() {
        assert!(v.is_finite() && (0.0..=1.0 + 1e-5).contains(&v), "{what}: sky[{i}] = {v}");
        m.2 = m.2.max(v);
    }
    m
}

#[test]
fn light_models_and_path_tracer_stay_finite_and_create_no_energy() {
    let reg = Registry::builtin();
    let raster =
        reg.renderers.create("raster", &nimbus_render::preset("raster", "default").unwrap()).unwrap();
    let mut rng = SplitMix64::new(0x11647);
    let cases = if long() { 150 } else { 18 };
    for n in 0..cases {
        let (scene, what) = random_scene(&reg, &mut rng, n);
        let (cam, place) = camera(&mut rng, &scene, n);
        let what = format!("{what}, camera {place}");
        let (e, l_sky, a, pm) =
            (scene.sun.irradiance, scene.sky.radiance, scene.medium.albedo, p_max(&scene));
        // Every model at its defaults, and the models with an occluded sky also with the sky
        // forced onto the 2x coarser grid (`auto` keeps these small grids at full resolution).
        let runs = reg.lights.infos().flat_map(|info| {
            let coarse = info.params.iter().any(|p| p.name == "sky_res");
            let forced = Params::new().with("sky_res", Value::Text("2".into()));
            std::iter::once((info.name.as_str(), Params::new(), "")).chain(coarse.then_some((
                info.name.as_str(),
                forced,
                " sky_res=2",
            )))
        });
        let runs: Vec<_> = runs.collect();
        assert!(runs.iter().filter(|r| !r.2.is_empty()).count() >= 3, "the coarse-sky models went missing");
        for (name, params, variant) in runs {
            let model = reg.lights.create(name, &params).unwrap();
            let what = format!("{what}{variant}");
            let lv = model.compute(&scene).unwrap_or_else(|err| panic!("{name} {what}: {err}"));
            let (sun_max, ms_max, sky_max) =
                check_light(&lv, &scene, sun_cap(&reg, name, a), &format!("{name} {what}"));
            let img = raster.render(&RenderInput::new(&scene, Some(&lv), &cam)).unwrap();
            let src = a * (e * (pm * sun_max + ms_max) + l_sky * sky_max);
            for (i, p) in img.data.iter().enumerate() {
                assert!(
                    p.iter().all(|v| v.is_finite()) && (0.0..=1.0).contains(&p[3]),
                    "{name} {what}: {p:?}"
                );
                let bound = (l_sky * (1.0 - p[3]) + p[3] * src) * 1.001 + 1e-6;
                assert!(p[0] <= bound, "{name} {what}: pixel {i} = {} > {bound}", p[0]);
            }
        }
        // Full multiple scattering in white media a million optical depths thick walks for
        // minutes; CI caps the bounces (truncation only removes light, so the bounds still hold),
        // the long run does not.
        let depth = if long() { None } else { Some(24) };
        for mode in [PathMode::SingleScatter, PathMode::Full] {
            let pt = PathTracer { spp: 16, seed: n as u64, mode, max_depth: depth };
            let r = pt.render(&scene, &cam).unwrap_or_else(|err| panic!("path {mode:?} {what}: {err}"));
            for (p, se) in r.image.data.iter().zip(&r.stderr) {
                assert!(p.iter().all(|v| v.is_finite()) && se.is_finite(), "path {mode:?} {what}: {p:?}");
                assert!((0.0..=1.0).contains(&p[3]), "path {mode:?} {what}: alpha {}", p[3]);
                if mode == PathMode::SingleScatter {
                    // Alpha and radiance are estimated by different walks, so allow the noise.
                    let bound =
                        (l_sky * (1.0 - p[3]) + p[3] * a * (e * pm + l_sky)) * 1.001 + 6.0 * se + 1e-5;
                    assert!(p[0] <= bound, "path single {what}: {} > {bound} (stderr {se})", p[0]);
                }
            }
        }
        // Sky only: a white or grey medium under a uniform sky cannot outshine the sky. The
        // full-mode estimator is unbiased but not bounded per sample, so allow its noise.
        let sky_only = VolumeScene { sun: Sun::new(scene.sun.dir, 0.0).unwrap(), ..scene.clone() };
        let r = PathTracer { spp: 16, seed: 3, mode: PathMode::Full, max_depth: depth }
            .render(&sky_only, &cam)
            .unwrap();
        for (p, se) in r.image.data.iter().zip(&r.stderr) {
            let bound = l_sky * 1.0001 + 6.0 * se + 1e-6;
            assert!(p[0] <= bound, "path sky-only {what}: {} > sky {l_sky} + 6 x stderr {se}", p[0]);
        }
    }
}
