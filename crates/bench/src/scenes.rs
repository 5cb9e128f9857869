//! Benchmark scenes: a density grid with its medium, sun, sky and camera, in the units of the
//! conventions. Built from the paper's three scene types at the grid sizes of Table 2, or from an
//! imported volume; each front-lit or back-lit.

use crate::procedural::{procedural_density, SceneKind};
use glam::Vec3;
use nimbus_core::rng::mix64;
use nimbus_core::{Bbox, Camera, Catalog, Dims, Error, Params, Result};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::{Medium, PhaseFunction, Sky, Sun, VolumeScene};
use std::sync::Arc;

/// The grid sizes of the paper's Table 2, smallest first.
pub const TABLE2_GRIDS: [(usize, usize, usize); 5] =
    [(64, 64, 64), (128, 128, 64), (128, 128, 128), (256, 128, 128), (256, 256, 256)];

/// Which side the sun is on, seen from the camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Lighting {
    /// Sun behind and above the camera: the lit side faces the viewer.
    Front,
    /// Sun behind the cloud: silver lining, strong forward scattering toward the camera.
    Back,
    /// Sun from the top left, as in the paper's Fig. 11.
    TopLeft,
}

impl Lighting {
    pub fn name(self) -> &'static str {
        match self {
            Lighting::Front => "front",
            Lighting::Back => "back",
            Lighting::TopLeft => "topleft",
        }
    }
}

/// Where a scene's camera looks from: the standard view direction (from the cloud toward the
/// camera), shared by every benchmark so the sun sides are meaningful.
pub const VIEW_DIR: Vec3 = Vec3::new(0.35, -1.0, 0.35);

/// Unit vector toward the sun for a lighting setup and view direction (both from the scene).
pub fn sun_dir(lighting: Lighting, view: Vec3) -> Vec3 {
    let v = Vec3::new(view.x, view.y, 0.0).normalize_or(Vec3::NEG_Y);
    let side = Vec3::Z.cross(v).normalize(); // camera's right, horizontal
    let d = match lighting {
        Lighting::Front => 0.8 * v + 0.25 * side + 0.6 * Vec3::Z,
        Lighting::Back => -0.85 * v - 0.2 * side + 0.45 * Vec3::Z,
        Lighting::TopLeft => -0.6 * side + 0.15 * v + 0.8 * Vec3::Z,
    };
    d.normalize()
}

/// A camera framing the whole box from `view` (direction from the box centre), fov 40°.
pub fn framing_camera(bbox: &Bbox, view: Vec3, width: u32, height: u32) -> Camera {
    let c = 0.5 * (bbox.min + bbox.max);
    let radius = 0.5 * bbox.size().length();
    let fov = 40.0f32;
    let dist = radius / (0.5 * fov.to_radians()).sin();
    Camera { origin: c + dist * view.normalize(), target: c, up: Vec3::Z, fov, width, height }
}

/// One benchmark scene.
#[derive(Debug, Clone)]
pub struct BenchScene {
    /// e.g. `single-128x128x128-front`.
    pub name: String,
    pub density: Arc<DensityGrid>,
    pub sigma_t: f32,
    pub albedo: f32,
    pub phase: String,
    pub phase_params: Params,
    pub sun_dir: Vec3,
    pub sun_irradiance: f32,
    pub ambient: f32,
    pub camera: Camera,
}

impl BenchScene {
    /// A scene around `density` with the benchmark medium (albedo 0.98, HG g = 0.5, as the
    /// Mitsuba check), sun 2.5, sky 0.08, framed from [`VIEW_DIR`] at `width`².
    pub fn with_density(
        name: String,
        density: DensityGrid,
        sigma_t: f32,
        lighting: Lighting,
        width: u32,
    ) -> BenchScene {
        let camera = framing_camera(&density.bbox, VIEW_DIR, width, width);
        BenchScene {
            name,
            density: Arc::new(density),
            sigma_t,
            albedo: 0.98,
            phase: "henyey-greenstein".into(),
            phase_params: Params::new().with("g", nimbus_core::Value::Float(0.5)),
            sun_dir: sun_dir(lighting, VIEW_DIR),
            sun_irradiance: 2.5,
            ambient: 0.08,
            camera,
        }
    }

    /// A procedural scene of the paper's kind at `dims`. σ_t = 16 per unit density: a cloud core
    /// is a few tens of optical depths across at any grid size (the box is 2 world units deep).
    pub fn procedural(
        kind: SceneKind,
        dims: Dims,
        lighting: Lighting,
        seed: u64,
        width: u32,
    ) -> Result<BenchScene> {
        let density = procedural_density(dims, kind, seed)?;
        Ok(BenchScene::with_density(
            format!("{}-{dims}-{}", kind.name(), lighting.name()),
            density,
            16.0,
            lighting,
            width,
        ))
    }

    /// A simulated scene: the automaton forced at the kind's cloud positions for `warmup` steps,
    /// smoothed with the scene crate's default kernel (see [`crate::sim`]); σ_t = 16.
    pub fn simulated(
        kind: SceneKind,
        dims: Dims,
        lighting: Lighting,
        seed: u64,
        width: u32,
        warmup: u64,
    ) -> Result<BenchScene> {
        let kernel = nimbus_registry::Registry::builtin()
            .kernels
            .create(nimbus_scene::DEFAULT_KERNEL, &Params::new())?;
        let sim = crate::sim::SimScene::new(kind, dims, seed, &kernel, warmup)?;
        let (density, _) = sim.blended(1.0)?;
        let name = format!("sim-{}-{dims}-{}", kind.name(), lighting.name());
        Ok(BenchScene::with_density(name, density, 16.0, lighting, width))
    }

    /// An imported volume with the given σ_t (thin or dense variant).
    pub fn imported(
        name: &str,
        density: DensityGrid,
        sigma_t: f32,
        lighting: Lighting,
        width: u32,
    ) -> BenchScene {
        BenchScene::with_density(format!("{name}-{}", lighting.name()), density, sigma_t, lighting, width)
    }

    /// The same scene seen through a camera of another size (same view).
    pub fn at_resolution(&self, width: u32, height: u32) -> BenchScene {
        BenchScene { camera: Camera { width, height, ..self.camera }, ..self.clone() }
    }

    /// The illumination crate's scene (phase created through the registry, occupancy built).
    pub fn volume_scene(&self, phases: &Catalog<Arc<dyn PhaseFunction>>) -> Result<VolumeScene> {
        let phase = phases.create(&self.phase, &self.phase_params).map_err(|e| e.context(&self.name))?;
        Ok(VolumeScene {
            occupancy: Arc::new(Occupancy::build(&self.density, 4)),
            density: self.density.clone(),
            medium: Medium::new(self.sigma_t, self.albedo)?,
            phase,
            sun: Sun::new(self.sun_dir, self.sun_irradiance)?,
            sky: Sky::new(self.ambient)?,
        })
    }

    /// A hash of everything that determines the converged image: density values, box, medium,
    /// phase, lights and camera. Keys the on-disk reference cache.
    pub fn content_hash(&self) -> u64 {
        let mut h = 0x6e696d627573u64;
        let mut eat = |v: u64| h = mix64(h ^ v).wrapping_add(0x9e37_79b9_7f4a_7c15);
        let d = &self.density;
        for n in d.dims.as_array() {
            eat(n as u64);
        }
        for v in d.bbox.min.to_array().iter().chain(&d.bbox.max.to_array()) {
            eat(v.to_bits() as u64);
        }
        for v in &d.data {
            eat(v.to_bits() as u64);
        }
        let c = &self.camera;
        let floats = [self.sigma_t, self.albedo, self.sun_irradiance, self.ambient, c.fov]
            .into_iter()
            .chain(self.sun_dir.to_array())
            .chain(c.origin.to_array())
            .chain(c.target.to_array())
            .chain(c.up.to_array());
        for v in floats {
            eat(v.to_bits() as u64);
        }
        eat(c.width as u64);
        eat(c.height as u64);
        for b in self.phase.bytes() {
            eat(b as u64);
        }
        for (k, v) in &self.phase_params.0 {
            for b in k.bytes().chain(v.to_string().into_bytes()) {
                eat(b as u64);
            }
        }
        h
    }
}

/// The imported benchmark volume: the Mitsuba check's `cloud.vol` (48×48×40 cells over
/// x, y ∈ [−1, 1], z ∈ [0, 1.4]). `NIMBUS_BENCH_VOLUME` points elsewhere.
pub fn load_reference_volume() -> Result<DensityGrid> {
    let path = std::env::var("NIMBUS_BENCH_VOLUME")
        .unwrap_or_else(|_| "/work/shared/reference/mitsuba-check/cloud.vol".to_string());
    nimbus_density::volume::read_volume(std::path::Path::new(&path), None).map_err(|e| {
        e.with_help("set NIMBUS_BENCH_VOLUME to a .vol or .npy density volume to benchmark imported clouds")
    })
}

/// Parse a grid list like `64,128x128x64` (`all` for Table 2's five sizes).
pub fn parse_grids(s: &str) -> Result<Vec<Dims>> {
    if s == "all" {
        return TABLE2_GRIDS.iter().map(|&(x, y, z)| Dims::new(x, y, z, 8.0)).collect();
    }
    let grids: Vec<Dims> = s.split(',').map(|g| Dims::parse(g, 8.0)).collect::<Result<_>>()?;
    if grids.is_empty() {
        return Err(Error::new("no grid sizes given").with_help("e.g. --grids 64,128x128x64 or --grids all"));
    }
    Ok(grids)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sun_sides_are_where_they_say() {
        let v = VIEW_DIR.normalize();
        assert!(sun_dir(Lighting::Front, VIEW_DIR).dot(v) > 0.5);
        assert!(sun_dir(Lighting::Back, VIEW_DIR).dot(v) < -0.5);
        for l in [Lighting::Front, Lighting::Back, Lighting::TopLeft] {
            let s = sun_dir(l, VIEW_DIR);
            assert!((s.length() - 1.0).abs() < 1e-5 && s.z > 0.3);
        }
        // Top-left: toward the camera's left in the image.
        let cam_right = v.cross(Vec3::Z).normalize() * -1.0; // f = −v, r = f × up
        assert!(sun_dir(Lighting::TopLeft, VIEW_DIR).dot(cam_right) < -0.3);
    }

    #[test]
    fn camera_sees_the_whole_box() {
        let dims = Dims::new(32, 16, 16, 4.0).unwrap();
        let s = BenchScene::procedural(SceneKind::Common, dims, Lighting::Front, 1, 64).unwrap();
        let b = s.camera.basis().unwrap();
        let (lo, hi) = (s.density.bbox.min, s.density.bbox.max);
        for corner in 0..8 {
            let p = Vec3::new(
                if corner & 1 == 0 { lo.x } else { hi.x },
                if corner & 2 == 0 { lo.y } else { hi.y },
                if corner & 4 == 0 { lo.z } else { hi.z },
            );
            let (x, y, _) = b.project(p).unwrap();
            assert!((0.0..=64.0).contains(&x) && (0.0..=64.0).contains(&y), "corner {corner}: {x} {y}");
        }
    }

    #[test]
    fn content_hash_tracks_every_input() {
        let dims = Dims::new(16, 16, 8, 4.0).unwrap();
        let a = BenchScene::procedural(SceneKind::Single, dims, Lighting::Front, 1, 32).unwrap();
        let h = a.content_hash();
        assert_eq!(
            h,
            BenchScene::procedural(SceneKind::Single, dims, Lighting::Front, 1, 32).unwrap().content_hash()
        );
        assert_ne!(
            h,
            BenchScene::procedural(SceneKind::Single, dims, Lighting::Back, 1, 32).unwrap().content_hash()
        );
        assert_ne!(h, BenchScene { sigma_t: 4.0, ..a.clone() }.content_hash());
        assert_ne!(h, a.at_resolution(32, 31).content_hash());
        let mut d = (*a.density).clone();
        d.data[5] += 0.25;
        assert_ne!(h, BenchScene { density: Arc::new(d), ..a.clone() }.content_hash());
    }

    #[test]
    fn volume_scene_creates_the_phase_and_bounds_density() {
        let dims = Dims::new(16, 16, 8, 4.0).unwrap();
        let s = BenchScene::procedural(SceneKind::Common, dims, Lighting::Back, 2, 32).unwrap();
        let vs = s.volume_scene(&nimbus_registry::Registry::builtin().phases).unwrap();
        assert_eq!(vs.phase.name(), "henyey-greenstein");
        assert!((vs.phase.mean_cosine() - 0.5).abs() < 1e-3);
        assert!(vs.occupancy.global_max() >= vs.density.max_value());
        let bad = BenchScene { phase: "nope".into(), ..s };
        assert!(bad.volume_scene(&nimbus_registry::Registry::builtin().phases).is_err());
    }

    #[test]
    fn simulated_scenes_hold_cloud() {
        let dims = Dims::new(32, 32, 16, 8.0).unwrap();
        let s = BenchScene::simulated(SceneKind::Single, dims, Lighting::Front, 3, 32, 40).unwrap();
        assert_eq!(s.density.dims, dims);
        assert!(s.density.max_value() > 0.5, "a cloud formed");
        assert!(s.name.starts_with("sim-single-32x32x16"));
    }

    #[test]
    fn grid_lists_parse() {
        assert_eq!(parse_grids("all").unwrap().len(), 5);
        let g = parse_grids("64,128x128x64").unwrap();
        assert_eq!(g[1], Dims { nx: 128, ny: 128, nz: 64 });
        assert!(parse_grids("64,,").is_err());
    }
}
