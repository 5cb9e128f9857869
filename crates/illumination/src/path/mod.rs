//! The reference path tracer: unbiased volumetric path tracing of a [`VolumeScene`] seen by a
//! pinhole [`Camera`], the ground truth the real-time light models are measured against.
//!
//! Per sample of a pixel (random position in the pixel's footprint, so a pixel is its box
//! average):
//! - the camera ray is walked once with ratio tracking (transmittance T to the box exit, for
//!   the attenuated sky background L_sky·T and alpha 1 − T) and delta tracking (first real
//!   collision) at the same time — see [`tracking`];
//! - at every real collision x, travelling along ω: next-event estimation of the sun,
//!   a·E·p(ω·sun_dir)·T(x → sun) with ratio tracking, and of the sky: a direction ω' drawn
//!   from the phase function (weight p/pdf, exactly 1 for exact samplers) is walked with ratio
//!   and delta tracking together; a·w·L_sky·T(x, ω') is the sky term and the delta-tracking
//!   collision along ω' is the next vertex. Phase sampling is the ideal importance sampling of a
//!   constant sky, so no MIS is needed, and an escaping path never adds the sky a second time;
//! - the path continues with throughput β·a·w and Russian roulette of survival min(1, β·a·w),
//!   surviving paths continuing with β = 1 (variance-bounded roulette: β never exceeds 1 except
//!   through sampler weights w > 1, which stay within a few percent of 1 for the tabulated
//!   samplers; for exact samplers it is exactly analog absorption, β ≡ 1). No other termination — bounces are
//!   unlimited — except an optional `max_depth` and a safety cap of [`DEPTH_CAP`] scattering
//!   events (counted in [`PathStats::truncated`]; reached only in thick albedo-1 media).
//!
//! [`PathMode::SingleScatter`] stops after the first scattering event: exactly one scattering
//! of sunlight and of sky light, plus the attenuated background.
//!
//! Randomness: one SplitMix64 stream per (seed, pixel, sample), so images are identical for
//! every thread count; tiles of 8×8 pixels are rendered in parallel with rayon.

pub mod bench;
pub mod tracking;

#[cfg(test)]
mod tests;

pub use bench::{path_bench_rows, run_path_bench, PathBenchRow};
pub use tracking::{Tracker, Walk};

use crate::VolumeScene;
use glam::Vec3;
use nimbus_core::camera::CameraBasis;
use nimbus_core::geom::check_memory;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Camera, Error, Image, Result};
use rayon::prelude::*;

/// Safety cap on scattering events per path (see the module docs).
pub const DEPTH_CAP: u32 = 1 << 16;

/// Largest samples per pixel accepted.
pub const MAX_SPP: u32 = 1 << 20;

const TILE: u32 = 8;

/// Which light transport the tracer computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathMode {
    /// Full multiple scattering, unlimited bounces.
    Full,
    /// Exactly one scattering event (of sunlight and of sky light) plus the attenuated background.
    SingleScatter,
}

/// Settings of a render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathTracer {
    /// Samples per pixel.
    pub spp: u32,
    pub seed: u64,
    pub mode: PathMode,
    /// Most scattering events per path in `Full` mode (`None`: unlimited; `Some(1)` equals
    /// `SingleScatter`).
    pub max_depth: Option<u32>,
}

impl Default for PathTracer {
    fn default() -> Self {
        PathTracer { spp: 64, seed: 0, mode: PathMode::Full, max_depth: None }
    }
}

/// Counters of a render (sums over all paths; independent of scheduling).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PathStats {
    /// Camera paths traced (pixels × spp).
    pub paths: u64,
    /// Real scattering events over all paths.
    pub scatter_events: u64,
    /// Tentative collisions visited by all walks (the cost measure of tracking).
    pub tracking_steps: u64,
    /// Paths stopped by [`DEPTH_CAP`] (0 unless the medium is pathologically thick and white).
    pub truncated: u64,
}

/// A rendered image with its per-pixel standard error.
#[derive(Debug, Clone, PartialEq)]
pub struct PathImage {
    /// Linear RGB radiance, A = 1 − transmittance of the primary rays (box-filtered).
    pub image: Image,
    /// Standard error of each pixel's mean radiance (the average of R, G, B), row-major.
    pub stderr: Vec<f32>,
    pub stats: PathStats,
}

/// One sample: sun and sky path weights (per unit irradiance and radiance) and the primary
/// ray's transmittance.
#[derive(Debug, Clone, Copy, Default)]
struct Sample {
    sun: f32,
    sky: f32,
    transmittance: f32,
}

/// Orthonormal basis around unit n (Duff et al. 2017, branchless).
#[inline]
fn frame(n: Vec3) -> (Vec3, Vec3) {
    let s = 1.0f32.copysign(n.z);
    let a = -1.0 / (s + n.z);
    let b = n.x * n.y * a;
    (Vec3::new(1.0 + s * n.x * n.x * a, s * b, -s * n.x), Vec3::new(b, s + n.y * n.y * a, -n.y))
}

/// Direction at angle acos(μ) from unit `d`, azimuth from `u`.
#[inline]
fn scatter_dir(d: Vec3, mu: f32, u: f32) -> Vec3 {
    let (t, b) = frame(d);
    let sin = ((1.0 - mu) * (1.0 + mu)).max(0.0).sqrt();
    let (sp, cp) = (std::f32::consts::TAU * u).sin_cos();
    (d * mu + (t * cp + b * sp) * sin).normalize()
}

struct Ctx<'a> {
    scene: &'a VolumeScene,
    tracker: Tracker<'a>,
    max_depth: u32,
    want_sky: bool,
    want_sun: bool,
}

/// A finished pixel: RGBA and the standard error of its mean radiance.
type PixelOut = ([f32; 4], f32);

#[derive(Default)]
struct Counts {
    scatter: u64,
    steps: u64,
    truncated: u64,
}

impl Ctx<'_> {
    /// One camera path from `o` along unit `d`.
    fn trace(&self, o: Vec3, d: Vec3, rng: &mut SplitMix64, n: &mut Counts) -> Sample {
        let scene = self.scene;
        let albedo = scene.medium.albedo;
        let phase = scene.phase.as_ref();
        let w = self.tracker.walk(o, d, true, self.max_depth > 0, rng);
        n.steps += w.steps as u64;
        let mut s = Sample { sun: 0.0, sky: w.transmittance, transmittance: w.transmittance };
        let Some(t) = w.collision else {
            return s;
        };
        let mut x = o + d * t;
        let mut dir = d;
        let mut beta = 1.0f32;
        let mut depth = 0u32;
        loop {
            depth += 1;
            n.scatter += 1;
            if self.want_sun {
                let ts = self.tracker.walk(x, scene.sun.dir, true, false, rng);
                n.steps += ts.steps as u64;
                s.sun += beta * albedo * phase.eval(dir.dot(scene.sun.dir)) * ts.transmittance;
            }
            let (mu, pdf) = phase.sample_cos(rng.next_f32());
            let wph = if pdf > 0.0 { phase.eval(mu) / pdf } else { 0.0 };
            let nd = scatter_dir(dir, mu, rng.next_f32());
            let go_on = depth < self.max_depth;
            if !(self.want_sky || go_on) {
                break;
            }
            let walk = self.tracker.walk(x, nd, self.want_sky, go_on, rng);
            n.steps += walk.steps as u64;
            if self.want_sky {
                s.sky += beta * albedo * wph * walk.transmittance;
            }
            let Some(tn) = walk.collision.filter(|_| go_on) else {
                break;
            };
            // Variance-bounded Russian roulette: survive with min(1, β·a·w).
            let b = beta * albedo * wph;
            if b < 1.0 {
                if rng.next_f32() >= b {
                    break;
                }
                beta = 1.0;
            } else {
                beta = b;
            }
            if depth >= DEPTH_CAP {
                n.truncated += 1;
                break;
            }
            x += nd * tn;
            dir = nd;
        }
        s
    }
}

/// The scene's public fields can be set directly; refuse values the tracer cannot make sense of.
fn check_scene(scene: &VolumeScene) -> Result<()> {
    let m = scene.medium;
    if !(0.0..=1.0).contains(&m.albedo) {
        return Err(Error::new(format!("path tracer: albedo {} is outside [0, 1]", m.albedo)));
    }
    let s = scene.sun;
    if !s.dir.is_finite() || (s.dir.length() - 1.0).abs() > 1e-3 {
        return Err(Error::new(format!("path tracer: sun direction {} is not a unit vector", s.dir))
            .with_help("build the sun with Sun::new, which normalises the direction"));
    }
    let ok = |v: f32| v.is_finite() && v >= 0.0;
    let ok3 = |c: Vec3| ok(c.x) && ok(c.y) && ok(c.z);
    if !(ok(s.irradiance) && ok3(s.color) && ok(scene.sky.radiance) && ok3(scene.sky.color)) {
        return Err(Error::new(
            "path tracer: sun irradiance, sky radiance and their colours must be finite and >= 0",
        ));
    }
    Ok(())
}

impl PathTracer {
    /// Render `scene` through `cam`.
    pub fn render(&self, scene: &VolumeScene, cam: &Camera) -> Result<PathImage> {
        if self.spp == 0 || self.spp > MAX_SPP {
            return Err(Error::new(format!(
                "path tracer: {} samples per pixel is outside 1..={MAX_SPP}",
                self.spp
            ))
            .with_help("choose spp between 1 and a few thousand"));
        }
        check_scene(scene)?;
        let basis = cam.basis()?;
        let (w, h) = (basis.width, basis.height);
        check_memory(w as u64 * h as u64 * 20, &format!("a {w}x{h} path-traced image"))?;
        let tracker = Tracker::new(&scene.density, &scene.occupancy, scene.medium.sigma_t)?;
        let max_depth = match self.mode {
            PathMode::SingleScatter => 1,
            PathMode::Full => self.max_depth.unwrap_or(u32::MAX),
        };
        let ctx = Ctx {
            scene,
            tracker,
            max_depth,
            want_sky: scene.sky.radiance > 0.0 && scene.sky.color != Vec3::ZERO,
            want_sun: scene.sun.irradiance > 0.0 && scene.sun.color != Vec3::ZERO,
        };
        let tiles_x = w.div_ceil(TILE);
        let tiles_y = h.div_ceil(TILE);
        let tiles: Vec<(Vec<PixelOut>, Counts)> = (0..tiles_x * tiles_y)
            .into_par_iter()
            .map(|ti| self.render_tile(&ctx, &basis, ti % tiles_x, ti / tiles_x))
            .collect();
        let mut image = Image::new(w, h);
        let mut stderr = vec![0.0f32; w as usize * h as usize];
        let mut stats = PathStats { paths: w as u64 * h as u64 * self.spp as u64, ..PathStats::default() };
        for (ti, (px, c)) in tiles.into_iter().enumerate() {
            let (tx, ty) = (ti as u32 % tiles_x, ti as u32 / tiles_x);
            let mut it = px.into_iter();
            for y in ty * TILE..((ty + 1) * TILE).min(h) {
                for x in tx * TILE..((tx + 1) * TILE).min(w) {
                    let (v, e) = it.next().expect("tile pixel count");
                    image.set(x, y, v);
                    stderr[(y * w + x) as usize] = e;
                }
            }
            stats.scatter_events += c.scatter;
            stats.tracking_steps += c.steps;
            stats.truncated += c.truncated;
        }
        Ok(PathImage { image, stderr, stats })
    }

    fn render_tile(
        &self,
        ctx: &Ctx,
        basis: &CameraBasis,
        tx: u32,
        ty: u32,
    ) -> (Vec<([f32; 4], f32)>, Counts) {
        let scene = ctx.scene;
        let sun_rgb = scene.sun.color * scene.sun.irradiance;
        let sky_rgb = scene.sky.color * scene.sky.radiance;
        let (w, h) = (basis.width, basis.height);
        let mut counts = Counts::default();
        let mut out = Vec::with_capacity((TILE * TILE) as usize);
        let n = self.spp as f64;
        for y in ty * TILE..((ty + 1) * TILE).min(h) {
            for x in tx * TILE..((tx + 1) * TILE).min(w) {
                let pixel = y as u64 * w as u64 + x as u64;
                let (mut sum, mut sum_t, mut s1, mut s2) = (Vec3::ZERO.as_dvec3(), 0.0f64, 0.0f64, 0.0f64);
                for k in 0..self.spp {
                    let mut rng = SplitMix64::stream(self.seed, pixel, k as u64, 0x7061_7468);
                    let (jx, jy) = (rng.next_f32(), rng.next_f32());
                    let d = basis.dir(x as f32 + jx, y as f32 + jy);
                    let s = ctx.trace(basis.origin, d, &mut rng, &mut counts);
                    let rgb = sun_rgb * s.sun + sky_rgb * s.sky;
                    sum += rgb.as_dvec3();
                    sum_t += s.transmittance as f64;
                    let v = ((rgb.x + rgb.y + rgb.z) / 3.0) as f64;
                    s1 += v;
                    s2 += v * v;
                }
                let mean = sum / n;
                let var = if self.spp > 1 { ((s2 - s1 * s1 / n) / (n - 1.0)).max(0.0) } else { 0.0 };
                let alpha = (1.0 - sum_t / n).clamp(0.0, 1.0);
                out.push((
                    [mean.x as f32, mean.y as f32, mean.z as f32, alpha as f32],
                    (var / n).sqrt() as f32,
                ));
            }
        }
        (out, counts)
    }
}
