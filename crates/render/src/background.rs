//! What a camera ray sees after leaving the cloud: E_0 of the eye-pass recurrence.
//!
//! The default is the conventions' constant ambient sky (the only background physically compared).
//! For pretty output there is an analytic sky gradient with a sun disc, and an optional Lambertian
//! ground plane z = height that receives the cloud's shadow.

use glam::Vec3;
use nimbus_core::{Error, Result};
use nimbus_illumination::{LightVolume, VolumeScene};

/// The sky model behind the cloud.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Sky {
    /// The scene's constant ambient radiance L_sky·c_sky in every direction (the conventions).
    #[default]
    Ambient,
    /// A gradient from `horizon` to `zenith` radiance by elevation, plus a sun disc of angular
    /// radius `sun_radius` degrees and radiance `sun_radiance` (display only).
    Gradient { zenith: Vec3, horizon: Vec3, sun_radius: f32, sun_radiance: f32 },
}

/// A Lambertian ground plane at z = `height` with reflectance `albedo`, lit by the sun through the
/// cloud and by the ambient sky.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ground {
    pub height: f32,
    pub albedo: Vec3,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Background {
    pub sky: Sky,
    pub ground: Option<Ground>,
}

impl Background {
    /// The conventions' background: constant ambient sky, no ground.
    pub fn ambient() -> Background {
        Background::default()
    }

    pub fn check(&self) -> Result<()> {
        if let Sky::Gradient { zenith, horizon, sun_radius, sun_radiance } = self.sky {
            if !(zenith.is_finite()
                && horizon.is_finite()
                && zenith.min_element() >= 0.0
                && horizon.min_element() >= 0.0)
            {
                return Err(Error::new("sky gradient colours must be finite and >= 0"));
            }
            if !((0.0..=45.0).contains(&sun_radius) && sun_radiance.is_finite() && sun_radiance >= 0.0) {
                return Err(Error::new(
                    "sun disc radius must lie in [0, 45] degrees and its radiance be >= 0",
                ));
            }
        }
        if let Some(g) = self.ground {
            if !(g.height.is_finite()
                && g.albedo.is_finite()
                && g.albedo.min_element() >= 0.0
                && g.albedo.max_element() <= 1.0)
            {
                return Err(Error::new("ground height must be finite and its albedo in [0, 1]"));
            }
        }
        Ok(())
    }

    /// Whether this is the plain conventions' background.
    pub fn is_ambient(&self) -> bool {
        self.sky == Sky::Ambient && self.ground.is_none()
    }
}

/// A background bound to one scene and light volume, evaluated per pixel.
pub(crate) struct BackgroundEval<'a> {
    bg: Background,
    scene: &'a VolumeScene,
    light: Option<&'a LightVolume>,
    ambient: Vec3,
    sun: Vec3,
}

impl<'a> BackgroundEval<'a> {
    pub fn new(bg: Background, scene: &'a VolumeScene, light: Option<&'a LightVolume>) -> Result<Self> {
        bg.check()?;
        Ok(BackgroundEval {
            bg,
            scene,
            light,
            ambient: scene.sky.radiance * scene.sky.color,
            sun: scene.sun.irradiance * scene.sun.color,
        })
    }

    /// Distance along unit `dir` from `o` to the ground plane, if it is hit.
    #[inline]
    pub fn ground_t(&self, o: Vec3, dir: Vec3) -> Option<f32> {
        let g = self.bg.ground?;
        let t = (g.height - o.z) / dir.z;
        (t > 0.0 && t.is_finite()).then_some(t)
    }

    /// Radiance arriving along unit `dir` from beyond the cloud (ground if hit, else sky).
    pub fn radiance(&self, o: Vec3, dir: Vec3) -> Vec3 {
        if let (Some(g), Some(t)) = (self.bg.ground, self.ground_t(o, dir)) {
            let x = o + t * dir;
            let cos = self.scene.sun.dir.z.max(0.0);
            let shadow = if cos > 0.0 { self.sun_transmittance(x) } else { 0.0 };
            return g.albedo * (self.sun * (cos * shadow / std::f32::consts::PI) + self.ambient);
        }
        match self.bg.sky {
            Sky::Ambient => self.ambient,
            Sky::Gradient { zenith, horizon, sun_radius, sun_radiance } => {
                let e = dir.z.clamp(0.0, 1.0);
                let mut c = horizon.lerp(zenith, e.sqrt());
                if dir.dot(self.scene.sun.dir) >= sun_radius.to_radians().cos() {
                    c += sun_radiance * self.scene.sun.color;
                }
                c
            }
        }
    }

    /// Fraction of the sun reaching ground point `x`: the light volume's `sun` where the shadow ray
    /// leaves the cloud box (it already holds the whole path to the sun), else a march through the
    /// density.
    fn sun_transmittance(&self, x: Vec3) -> f32 {
        let s = self.scene.sun.dir;
        let g = &self.scene.density;
        let Some((t0, t1)) = g.bbox.intersect(x, s) else { return 1.0 };
        if let Some(l) = self.light {
            let c = g.to_cell_coords(x + t0 * s);
            return trilinear(|i, j, k| l.sun_at(i, j, k), l.dims, c).max(0.0);
        }
        let h = g.bbox.cell_size(g.dims).min_element() * 0.5;
        let steps = (((t1 - t0) / h).ceil() as usize).clamp(1, 1 << 16);
        let dt = (t1 - t0) / steps as f32;
        let tau: f32 = (0..steps).map(|i| g.sample(x + (t0 + (i as f32 + 0.5) * dt) * s)).sum::<f32>() * dt;
        (-self.scene.medium.sigma_t * tau).exp()
    }
}

/// Trilinear sample of a scalar cell-centred field (`at` per cell) at cell coordinates
/// (clamped to the grid).
fn trilinear(at: impl Fn(usize, usize, usize) -> f32, d: nimbus_core::Dims, c: Vec3) -> f32 {
    let c = c.clamp(Vec3::ZERO, Vec3::new((d.nx - 1) as f32, (d.ny - 1) as f32, (d.nz - 1) as f32));
    let (i, j, k) = (c.x as usize, c.y as usize, c.z as usize);
    let (i1, j1, k1) = ((i + 1).min(d.nx - 1), (j + 1).min(d.ny - 1), (k + 1).min(d.nz - 1));
    let f = c - Vec3::new(i as f32, j as f32, k as f32);
    let l = |a: f32, b: f32, t: f32| a + t * (b - a);
    let y0 = l(l(at(i, j, k), at(i1, j, k), f.x), l(at(i, j1, k), at(i1, j1, k), f.x), f.y);
    let y1 = l(l(at(i, j, k1), at(i1, j, k1), f.x), l(at(i, j1, k1), at(i1, j1, k1), f.x), f.y);
    l(y0, y1, f.z)
}
