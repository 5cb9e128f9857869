//! Shared helpers of the render tests: small procedural scenes, a naive light volume and a naive,
//! obviously-correct eye-pass integrator to compare the renderers against.
#![allow(dead_code)]

use glam::Vec3;
use nimbus_core::{Bbox, Camera, Dims, Image};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::{LightVolume, Medium, PhaseFunction, Sky, Sun, VolumeScene};
use std::sync::Arc;

/// Henyey-Greenstein phase, local to the tests.
#[derive(Debug)]
pub struct Hg(pub f32);

impl PhaseFunction for Hg {
    fn name(&self) -> &str {
        "test-hg"
    }
    fn eval(&self, c: f32) -> f32 {
        let g = self.0;
        let d = 1.0 + g * g - 2.0 * g * c;
        (1.0 - g * g) / (4.0 * std::f32::consts::PI * d * d.sqrt())
    }
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        let c = 1.0 - 2.0 * u;
        (c, self.eval(c))
    }
    fn mean_cosine(&self) -> f32 {
        self.0
    }
}

/// A grid over `bbox` with density from Gaussian blobs (centre, radius, peak), cut below 1e-3.
pub fn blob_grid(n: [usize; 3], bbox: Bbox, blobs: &[(Vec3, f32, f32)]) -> DensityGrid {
    let dims = Dims::new(n[0], n[1], n[2], 4.0).unwrap();
    let h = bbox.cell_size(dims);
    let mut data = vec![0.0f32; dims.cells()];
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let p = bbox.min + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * h;
                let v: f32 =
                    blobs.iter().map(|(c, r, a)| a * (-(p - *c).length_squared() / (r * r)).exp()).sum();
                data[dims.index(i, j, k)] = if v > 1e-3 { v } else { 0.0 };
            }
        }
    }
    DensityGrid::from_data(dims, bbox, data).unwrap()
}

pub fn scene_from(grid: DensityGrid, sigma_t: f32, sun_dir: Vec3) -> VolumeScene {
    let occupancy = Arc::new(Occupancy::build(&grid, 4));
    VolumeScene {
        density: Arc::new(grid),
        occupancy,
        medium: Medium::new(sigma_t, 0.9).unwrap(),
        phase: Arc::new(Hg(0.4)),
        sun: Sun::new(sun_dir, 2.0).unwrap(),
        sky: Sky::new(0.4).unwrap(),
    }
}

/// Two blobs in the unit cube on an `n³` grid.
pub fn small_scene(n: usize) -> VolumeScene {
    let bbox = Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap();
    let g = blob_grid(
        [n, n, n],
        bbox,
        &[(Vec3::new(0.45, 0.5, 0.45), 0.18, 1.0), (Vec3::new(0.65, 0.45, 0.6), 0.12, 0.8)],
    );
    scene_from(g, 12.0, Vec3::new(-0.5, 0.3, 1.0))
}

/// Naive light volume: sun = e^{−τ} with τ marched from each cell centre toward the sun through
/// `DensityGrid::sample`; ms = 0.1·sun, sky = e^{−τ/3} and a directional sky of magnitude
/// 0.5·sky (so sky − |ḡ|·|sky_dir| ≥ 0) turning with position, so every channel is exercised.
pub fn naive_light(s: &VolumeScene) -> LightVolume {
    let g = &s.density;
    let d = g.dims;
    let h = g.bbox.cell_size(d);
    let step = h.min_element() * 0.25;
    let mut sun = vec![0.0; d.cells()];
    for k in 0..d.nz {
        for j in 0..d.ny {
            for i in 0..d.nx {
                let p = g.bbox.min + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * h;
                let (_, t1) = g.bbox.intersect(p, s.sun.dir).unwrap();
                let m = (t1 / step).ceil() as usize;
                let dt = t1 / m.max(1) as f32;
                let tau: f32 =
                    (0..m).map(|q| g.sample(p + (q as f32 + 0.5) * dt * s.sun.dir)).sum::<f32>() * dt;
                sun[d.index(i, j, k)] = (-s.medium.sigma_t * tau).exp();
            }
        }
    }
    let ms = sun.iter().map(|v| 0.1 * v).collect();
    let sky: Vec<f32> = sun.iter().map(|v: &f32| v.powf(1.0 / 3.0)).collect();
    let mut sky_dir: [Vec<f32>; 3] = Default::default();
    for (n, &v) in sky.iter().enumerate() {
        let a = 0.37 * n as f32;
        let u = Vec3::new(a.cos(), a.sin(), 0.6).normalize() * 0.5 * v;
        for c in 0..3 {
            sky_dir[c].push(u[c]);
        }
    }
    LightVolume {
        dims: d,
        bbox: g.bbox,
        sun,
        ms,
        sky,
        sky_dir,
        coarse_sky: Default::default(),
        coarse_light: Default::default(),
    }
}

/// Naive eye pass: per pixel centre, midpoint rule with step `dt` (world units), σ_t from
/// `DensityGrid::sample`, light from the light volume's reference samplers (`sample_sun`
/// interpolating optical depth, `sample_sky` with the directional term, `sample` for ms), exact
/// segment integrals, constant ambient background.
pub fn naive_render(s: &VolumeScene, l: &LightVolume, cam: &Camera, dt: f32) -> Image {
    let b = cam.basis().unwrap();
    let g = &s.density;
    let gm = s.phase.mean_cosine();
    let mut img = Image::new(cam.width, cam.height);
    for y in 0..cam.height {
        for x in 0..cam.width {
            let dir = b.dir(x as f32 + 0.5, y as f32 + 0.5);
            let (mut lr, mut t) = (Vec3::ZERO, 1.0f32);
            if let Some((t0, t1)) = g.bbox.intersect(b.origin, dir) {
                let m = ((t1 - t0) / dt).ceil().max(1.0) as usize;
                let ds = (t1 - t0) / m as f32;
                let p_phase = s.phase.eval(s.sun.dir.dot(dir));
                for q in 0..m {
                    let p = b.origin + (t0 + (q as f32 + 0.5) * ds) * dir;
                    let sig = s.medium.sigma_t * g.sample(p);
                    if sig <= 0.0 {
                        continue;
                    }
                    let ls =
                        s.sun.irradiance * s.sun.color * (p_phase * l.sample_sun(p) + l.sample(&l.ms, p))
                            + s.sky.radiance * s.sky.color * l.sample_sky(p, dir, gm);
                    let tr = (-sig * ds).exp();
                    lr += t * (1.0 - tr) * s.medium.albedo * ls;
                    t *= tr;
                }
            }
            let c = lr + t * s.sky.radiance * s.sky.color;
            img.set(x, y, [c.x, c.y, c.z, 1.0 - t]);
        }
    }
    img
}

/// Camera looking at the unit cube's centre from −y.
pub fn front_camera(w: u32, h: u32) -> Camera {
    Camera {
        origin: Vec3::new(0.5, -1.2, 0.5),
        target: Vec3::new(0.5, 0.5, 0.5),
        up: Vec3::Z,
        fov: 40.0,
        width: w,
        height: h,
    }
}

/// Relative RMS error of RGB over pixels where either image has alpha > 0.01.
pub fn rel_rmse(a: &Image, b: &Image) -> f64 {
    let (mut e, mut r) = (0.0f64, 0.0f64);
    for (p, q) in a.data.iter().zip(&b.data) {
        if p[3] > 0.01 || q[3] > 0.01 {
            for c in 0..3 {
                e += ((p[c] - q[c]) as f64).powi(2);
                r += (q[c] as f64).powi(2);
            }
        }
    }
    (e / r.max(1e-30)).sqrt()
}

pub fn max_abs_alpha(a: &Image, b: &Image) -> f32 {
    a.data.iter().zip(&b.data).map(|(p, q)| (p[3] - q[3]).abs()).fold(0.0, f32::max)
}
