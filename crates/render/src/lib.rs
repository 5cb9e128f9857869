//! The eye pass (paper §3–4): renderers that turn a lit density into a linear HDR image.
//!
//! Every renderer composites the same recurrence E_k = S_k + T_k·E_{k−1} (front to back here:
//! L += T·S_k, T *= T_k), integrating each segment exactly for piecewise-constant σ_t:
//! S_k = (1 − e^{−σ_t Δ})·a·L_s, T_k = e^{−σ_t Δ}. Renderers are plug-ins by name:
//! - `raster` (default): view-aligned slices binned into screen tiles ([`raster`]);
//! - `march`: a ray marcher with brick DDA skipping ([`march`]);
//! - `path`: the reference path tracer of the illumination crate ([`path`]).

pub mod background;
pub mod bench;
pub mod camera_path;
pub mod lit;
pub mod march;
pub mod path;
pub mod raster;

pub use background::{Background, Ground, Sky};
pub use camera_path::{CameraKey, CameraPath, CameraPose};
pub use lit::LitVolume;

use glam::{Vec3, Vec4};
use nimbus_core::camera::CameraBasis;
use nimbus_core::{Camera, Entry, Error, Image, Params, Result, Value};
use nimbus_illumination::{LightVolume, VolumeScene};
use std::borrow::Cow;
use std::sync::Arc;

/// Everything one frame needs.
#[derive(Debug, Clone, Copy)]
pub struct RenderInput<'a> {
    pub scene: &'a VolumeScene,
    /// Precomputed light (required by `raster` and `march`; `path` computes its own).
    pub light: Option<&'a LightVolume>,
    /// The packed lit volume of (scene, light), when the caller keeps one across frames
    /// (it only changes with the density, medium or light); built per frame otherwise.
    pub lit: Option<&'a LitVolume>,
    pub camera: &'a Camera,
    pub background: Background,
    /// Keys the deterministic jitter (and the path tracer's samples).
    pub seed: u64,
    pub frame: u64,
}

impl<'a> RenderInput<'a> {
    pub fn new(scene: &'a VolumeScene, light: Option<&'a LightVolume>, camera: &'a Camera) -> Self {
        RenderInput { scene, light, lit: None, camera, background: Background::ambient(), seed: 0, frame: 0 }
    }
}

/// A renderer plug-in.
pub trait Renderer: Send + Sync + std::fmt::Debug {
    fn name(&self) -> &str;
    fn render(&self, input: &RenderInput) -> Result<Image>;

    /// [`Renderer::render`] into `out`, reusing its pixel buffer when it already has the camera's
    /// size (resized otherwise): the same image, without a fresh framebuffer per frame (its
    /// allocation, zeroing and page faults, ≈ 4 MB at 512²). `out` is unspecified on error.
    fn render_into(&self, input: &RenderInput, out: &mut Image) -> Result<()> {
        *out = self.render(input)?;
        Ok(())
    }
}

/// Make `out` a `w × h` image, keeping its buffer when the size matches (pixels unspecified:
/// callers write every one).
pub(crate) fn fit_image(out: &mut Image, w: u32, h: u32) {
    if out.width != w || out.height != h || out.data.len() != w as usize * h as usize {
        *out = Image::new(w, h);
    }
}

/// The registry entries of every renderer, the default (`raster`) first.
pub fn renderer_entries() -> Vec<Entry<Arc<dyn Renderer>>> {
    vec![raster::entry(), march::entry(), path::entry()]
}

/// Quality preset names, fastest first.
pub const PRESETS: [&str; 3] = ["preview", "default", "final"];

/// The parameters of quality preset `name` for `renderer`.
pub fn preset(renderer: &str, name: &str) -> Result<Params> {
    let q = PRESETS.iter().position(|p| *p == name).ok_or_else(|| {
        Error::new(format!("unknown quality preset '{name}'"))
            .with_help(format!("presets: {}", PRESETS.join(", ")))
    })?;
    let f = |k: &str, v: [f64; 3]| (k.to_string(), Value::Float(v[q]));
    let i = |k: &str, v: [i64; 3]| (k.to_string(), Value::Int(v[q]));
    let kv = match renderer {
        "raster" => vec![
            f("step", [3.0, 0.0, 0.5]),
            f("exit", [0.01, 0.002, 1e-4]),
            i("scale", [0, 0, 1]),
            i("samples", [1, 1, 2]),
            f("refine", [0.2, 0.1, 0.0]),
        ],
        "march" => vec![f("step", [2.0, 1.0, 0.25]), f("exit", [0.01, 0.002, 1e-4]), i("samples", [1, 1, 2])],
        "path" => vec![i("spp", [16, 64, 1024])],
        _ => {
            return Err(Error::new(format!("no quality presets for renderer '{renderer}'"))
                .with_help("renderers with presets: raster, march, path"))
        }
    };
    Ok(Params(kv.into_iter().collect()))
}

/// Deterministic per-pixel jitter in [0, 1): interleaved gradient noise (Jimenez 2014, a cheap
/// blue-noise-like pattern) rotated per frame by the golden ratio and per seed by a hash.
pub fn jitter(seed: u64, frame: u64, x: u32, y: u32) -> f32 {
    jitter_with(jitter_offset(seed), frame, x, y)
}

/// The per-seed rotation of [`jitter`], computed once per frame.
pub fn jitter_offset(seed: u64) -> f32 {
    (nimbus_core::rng::hash4(seed, 0x6a17, 0, 0) >> 40) as f32 / (1u64 << 24) as f32
}

/// [`jitter`] with its seed offset precomputed.
#[inline]
pub fn jitter_with(seed_offset: f32, frame: u64, x: u32, y: u32) -> f32 {
    // Fractional parts of non-negative values by truncating casts (floor is a libm call on SSE2).
    let fr = |v: f32| v - (v as u32) as f32;
    let ign = fr(52.982_918 * fr(0.067_110_56 * x as f32 + 0.005_837_15 * y as f32));
    fr(ign + seed_offset + (frame % 1_000_003) as f32 * 0.618_034)
}

/// Box-filter each pixel with n×n stratified sub-pixel passes (`n` = 1: one pass at pixel
/// centres) into `out` (already `w × h`). `pass(offset, frame, img)` renders with rays at
/// sub-pixel `offset` into every pixel of `img`; each pass gets its own jitter frame so the
/// passes do not repeat one pattern.
pub(crate) fn supersample(
    n: usize,
    w: usize,
    h: usize,
    frame: u64,
    out: &mut Image,
    pass: impl Fn((f32, f32), u64, &mut Image),
) {
    let n = n.max(1);
    if n == 1 {
        pass((0.5, 0.5), frame, out);
        return;
    }
    let mut sum = vec![[0.0f32; 4]; w * h];
    let mut img = Image::new(w as u32, h as u32);
    for sy in 0..n {
        for sx in 0..n {
            let off = ((sx as f32 + 0.5) / n as f32, (sy as f32 + 0.5) / n as f32);
            pass(off, frame.wrapping_mul((n * n) as u64).wrapping_add((sy * n + sx) as u64), &mut img);
            for (a, b) in sum.iter_mut().zip(&img.data) {
                for c in 0..4 {
                    a[c] += b[c];
                }
            }
        }
    }
    let k = 1.0 / (n * n) as f32;
    for (o, p) in out.data.iter_mut().zip(sum) {
        *o = p.map(|v| v * k);
    }
}

/// Per-frame state shared by the light-volume renderers: the lit volume, camera basis, and the
/// final shading of each pixel's accumulated (a·sun, a·ms, a·sky, T).
pub(crate) struct EyePass<'a> {
    pub input: &'a RenderInput<'a>,
    pub lit: Cow<'a, LitVolume>,
    pub basis: CameraBasis,
    pub bg: background::BackgroundEval<'a>,
    sun_rgb: Vec3,
    sky_rgb: Vec3,
    /// ḡ of the scene's phase function (weights the directional sky).
    mean_cos: f32,
    /// The background is the constant ambient sky (no per-pixel direction needed).
    constant_bg: bool,
}

impl<'a> EyePass<'a> {
    pub fn new(input: &'a RenderInput<'a>, renderer: &str) -> Result<EyePass<'a>> {
        let basis = input.camera.basis()?;
        let light = input.light.ok_or_else(|| {
            Error::new(format!("renderer '{renderer}' needs a light volume"))
                .with_help("compute one with a light model first, or use the `path` renderer")
        })?;
        let lit = match input.lit {
            Some(l) if l.dims == input.scene.density.dims && l.bbox == input.scene.density.bbox => {
                Cow::Borrowed(l)
            }
            Some(_) => {
                return Err(Error::new("the prepared lit volume does not match the scene's density grid")
                    .with_help("rebuild it with LitVolume::build after changing the grid"))
            }
            None => Cow::Owned(LitVolume::build(input.scene, light)?),
        };
        let s = input.scene;
        Ok(EyePass {
            input,
            lit,
            basis,
            bg: background::BackgroundEval::new(input.background, s, Some(light))?,
            sun_rgb: s.sun.irradiance * s.sun.color,
            sky_rgb: s.sky.radiance * s.sky.color,
            mean_cos: s.phase.mean_cosine(),
            constant_bg: input.background.is_ambient(),
        })
    }

    /// Final pixel from accumulated (e^{−τ_sun}, a·ms, a·sky) integrals and transmittance `acc.w`,
    /// and the a·sky_dir integrals `acc_dir`, along unit direction `dir()` (evaluated only when
    /// needed): E_sun·c_sun·(p·s·A + B) + L_sky·c_sky·(C + ḡ·D·dir) + T·background, s = a·sun_max.
    /// The sky term needs no clamp: every voxel has sky ≥ |ḡ|·|sky_dir|, so every trilinear
    /// sample and every integral of them does too (as [`LightVolume::sample_sky`] clamps).
    #[inline]
    pub fn shade(&self, acc: Vec4, acc_dir: Vec4, dir: impl Fn() -> Vec3) -> [f32; 4] {
        if acc.w >= 1.0 && self.constant_bg {
            return [self.sky_rgb.x, self.sky_rgb.y, self.sky_rgb.z, 0.0];
        }
        let dir = dir();
        self.over_background(self.cloud(acc, acc_dir, dir), dir)
    }

    /// The cloud's own radiance E_sun·c_sun·(p·s·A + B) + L_sky·c_sky·(C + ḡ·D·dir) along unit
    /// direction `dir`, and its transmittance T: everything of [`EyePass::shade`] but the
    /// background (zero radiance where T = 1, as `shade` adds none there).
    #[inline]
    pub fn cloud(&self, acc: Vec4, acc_dir: Vec4, dir: Vec3) -> Vec4 {
        let t = acc.w;
        if t >= 1.0 {
            return Vec4::new(0.0, 0.0, 0.0, t);
        }
        // cos θ between the light's propagation (−sun_dir) and the scattered direction (−dir).
        let p = self.input.scene.phase.eval(self.input.scene.sun.dir.dot(dir));
        let sky = acc.z + self.mean_cos * acc_dir.truncate().dot(dir);
        (self.sun_rgb * (p * self.lit.sun_scale * acc.x + acc.y) + self.sky_rgb * sky).extend(t)
    }

    /// The pixel of a [`EyePass::cloud`] value (radiance, T) in front of the background along
    /// unit direction `dir`: radiance + T·background, alpha 1 − T.
    #[inline]
    pub fn over_background(&self, cloud: Vec4, dir: Vec3) -> [f32; 4] {
        let t = cloud.w;
        let bg = if self.constant_bg { self.sky_rgb } else { self.bg.radiance(self.basis.origin, dir) };
        let rgb = t * bg + cloud.truncate();
        [rgb.x, rgb.y, rgb.z, (1.0 - t).clamp(0.0, 1.0)]
    }

    /// [`EyePass::over_background`] of an interpolated pixel: `dir` (its own direction) is only
    /// computed when the background varies.
    #[inline]
    pub fn over_background_at(&self, cloud: Vec4, dir: impl FnOnce() -> Vec3) -> [f32; 4] {
        self.over_background(cloud, if self.constant_bg { Vec3::Z } else { dir() })
    }

    /// The pixel value of a ray that met no cloud, when it is the same for every pixel.
    pub fn constant_background(&self) -> Option<[f32; 4]> {
        self.constant_bg.then_some([self.sky_rgb.x, self.sky_rgb.y, self.sky_rgb.z, 0.0])
    }

    /// Depth (along the camera forward axis) at which the ground stops the ray of unnormalised
    /// direction `d` (forward component 1).
    #[inline]
    pub fn ground_depth(&self, d: Vec3) -> f32 {
        if self.input.background.ground.is_none() {
            return f32::INFINITY;
        }
        let len = d.length();
        self.bg.ground_t(self.basis.origin, d / len).map_or(f32::INFINITY, |t| t / len)
    }
}
