//! Stress: the light-volume renderers (`raster`, `march`) over random extreme scenes. Grids of
//! sampled sizes 1..130 per axis, σ_t per cell from 1e−6 to 1e6, albedo in [0, 1], HG g in
//! (−1, 1), sun from the zenith to below the horizon, cameras inside the box, on a face, and very
//! far away. Every pixel finite, alpha in [0, 1], and no energy created:
//!
//!   L ≤ L_sky + α·a·E_sun·(p_max·max(sun) + max(ms)) + α·L_sky·max(sky)·a   (per channel)
//!
//! since the eye pass composites Σ T_k (1 − e^{−σ_t Δ}) = α of per-voxel sources
//! a·(E·(p·sun + ms) + L_sky·sky) over the background L_sky·T.

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Camera, Catalog, Dims, Params, PluginKind, Value};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::{LightVolume, Medium, PhaseFunction, Sky, Sun, VolumeScene};
use nimbus_render::{RenderInput, Renderer};
use std::sync::Arc;

fn long() -> bool {
    std::env::var("NIMBUS_STRESS_LONG").is_ok_and(|v| v == "1")
}

fn axis(rng: &mut SplitMix64, max: usize) -> usize {
    const EDGES: [usize; 7] = [1, 2, 3, 63, 64, 65, 130];
    let n = if rng.next_f32() < 0.4 {
        EDGES[(rng.next_u64() % EDGES.len() as u64) as usize]
    } else {
        1 + (rng.next_u64() % 130) as usize
    };
    n.min(max)
}

fn log_uniform(rng: &mut SplitMix64, lo: f32, hi: f32) -> f32 {
    (lo.ln() + rng.next_f32() * (hi.ln() - lo.ln())).exp()
}

struct Case {
    scene: VolumeScene,
    light: LightVolume,
    camera: Camera,
    what: String,
}

fn random_case(rng: &mut SplitMix64, n: usize) -> Case {
    // Volume bounded so one case stays cheap: one long axis at most.
    let nx = axis(rng, 130);
    let ny = axis(rng, if nx > 32 { 16 } else { 130 });
    let nz = axis(rng, if nx * ny > 1024 { 8 } else { 64 });
    let dims = Dims::new(nx, ny, nz, 16.0).unwrap();
    let size = Vec3::new(nx as f32, ny as f32, nz as f32) * log_uniform(rng, 0.01, 10.0);
    let bbox = Bbox::new(-0.5 * size, 0.5 * size).unwrap();
    // σ_t per cell = density (sigma_t = 1): log-uniform over 1e−6..1e6, a third of the cases one
    // uniform value (a slab of a single decade), with empty cells.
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
    let albedo = match n % 5 {
        0 => 0.0,
        1 => 1.0,
        _ => rng.next_f32(),
    };
    let g = (rng.next_f32() * 2.0 - 1.0) * 0.999;
    let phase: Arc<dyn PhaseFunction> = nimbus_registry::Registry::builtin()
        .phases
        .create("henyey-greenstein", &Params::new().with("g", Value::Float(g as f64)))
        .unwrap();
    // Sun elevation from the zenith (90°) to 30° below the horizon.
    let elev = (90.0 - rng.next_f32() * 120.0).to_radians();
    let az = rng.next_f32() * std::f32::consts::TAU;
    let sun_dir = Vec3::new(elev.cos() * az.cos(), elev.cos() * az.sin(), elev.sin());
    let scene = VolumeScene {
        density: Arc::new(density),
        occupancy: Arc::new(occupancy),
        medium: Medium::new(1.0, albedo).unwrap(),
        phase,
        sun: Sun::new(sun_dir, log_uniform(rng, 0.01, 100.0)).unwrap(),
        sky: Sky::new(rng.next_f32()).unwrap(),
    };
    let cells = dims.cells();
    let rand_vec =
        |rng: &mut SplitMix64, hi: f32| (0..cells).map(|_| rng.next_f32() * hi).collect::<Vec<f32>>();
    let light = LightVolume {
        dims,
        bbox,
        sun: rand_vec(rng, 1.0),
        ms: if n % 2 == 0 { Vec::new() } else { rand_vec(rng, 0.1) },
        sky: rand_vec(rng, 1.0),
        sky_dir: Default::default(),
        coarse_sky: Default::default(),
        coarse_light: Default::default(),
    };
    let dir =
        Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.5, rng.next_f32() - 0.5).normalize_or(Vec3::X);
    let (origin, target, fov, place) = match n % 4 {
        0 => {
            let o = bbox.min + Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * size;
            (o, o + dir, 60.0, "inside")
        }
        1 => {
            let o = Vec3::new(bbox.min.x, 0.0, 0.0);
            (o, o + Vec3::new(1.0, 0.1, 0.05), 50.0, "on the -x face")
        }
        2 => {
            let o = -dir * size.length() * 1e4;
            (o, Vec3::ZERO, 0.01, "very far, narrow fov")
        }
        _ => {
            let o = -dir * size.length() * 2.0;
            (o, Vec3::ZERO, 40.0, "outside")
        }
    };
    let camera = Camera { origin, target, up: Vec3::new(0.0, 0.3, 1.0), fov, width: 20, height: 16 };
    let what = format!(
        "case {n}: {dims} uniform {uniform:?} a={albedo} g={g:.3} sun elev {:.0}° camera {place}",
        elev.to_degrees()
    );
    Case { scene, light, camera, what }
}

fn max_of(v: &[f32]) -> f32 {
    v.iter().copied().fold(0.0, f32::max)
}

/// Checks one image; returns the number of pixels the cloud covers (alpha > 0.5).
fn check_image(img: &nimbus_core::Image, c: &Case) -> usize {
    let s = &c.scene;
    let p = &s.phase;
    let p_max = (0..=200).map(|i| p.eval(-1.0 + i as f32 / 100.0)).fold(0.0f32, f32::max).max(p.eval(1.0));
    let e = s.sun.irradiance;
    let l_sky = s.sky.radiance;
    let a = s.medium.albedo;
    let src = a * (e * (p_max * max_of(&c.light.sun) + max_of(&c.light.ms)) + l_sky * max_of(&c.light.sky));
    for (i, px) in img.data.iter().enumerate() {
        assert!(px.iter().all(|v| v.is_finite()), "{}: pixel {i} = {px:?}", c.what);
        let alpha = px[3];
        assert!((0.0..=1.0).contains(&alpha), "{}: pixel {i} alpha {alpha}", c.what);
        let bound = (l_sky * (1.0 - alpha) + alpha * src) * 1.001 + 1e-6;
        for ch in 0..3 {
            assert!(
                px[ch] >= -1e-6 && px[ch] <= bound,
                "{}: pixel {i} = {} above the bound {bound}",
                c.what,
                px[ch]
            );
        }
    }
    img.data.iter().filter(|p| p[3] > 0.5).count()
}

#[test]
fn light_volume_renderers_stay_finite_bounded_and_energy_conserving() {
    let renderers = Catalog::new(PluginKind::Renderer, nimbus_render::renderer_entries());
    let mut rng = SplitMix64::new(0xbad5eed);
    let cases = if long() { 400 } else { 40 };
    let mut covered = 0;
    for n in 0..cases {
        let c = random_case(&mut rng, n);
        for name in ["raster", "march"] {
            let preset = ["preview", "default", "final"][n % 3];
            let r: Arc<dyn Renderer> =
                renderers.create(name, &nimbus_render::preset(name, preset).unwrap()).unwrap();
            let input = RenderInput::new(&c.scene, Some(&c.light), &c.camera);
            let img = r.render(&input).unwrap_or_else(|e| panic!("{name} {}: {e}", c.what));
            covered += check_image(&img, &c);
        }
    }
    // The sweep must actually see cloud, or it checks nothing.
    assert!(covered > 20 * 16 * cases / 10, "only {covered} covered pixels over {cases} cases");
}
