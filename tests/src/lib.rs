//! Helpers shared by the cross-crate tests.

/// The independent check of `../shared/reference/mitsuba-check/` (override the folder with
/// `NIMBUS_MITSUBA_CHECK`): its scene as nimbus types.
pub mod mitsuba {
    use glam::Vec3;
    use nimbus_core::{Camera, Params, Value};
    use nimbus_density::{DensityGrid, Occupancy};
    use nimbus_illumination::{Medium, Sky, Sun, VolumeScene};
    use nimbus_registry::Registry;
    use std::path::PathBuf;
    use std::sync::Arc;

    /// The reference folder (`scene.json`, `cloud.vol`, the EXR renders).
    pub fn dir() -> PathBuf {
        let d = std::env::var("NIMBUS_MITSUBA_CHECK")
            .unwrap_or_else(|_| "/work/shared/reference/mitsuba-check".into());
        PathBuf::from(d)
    }

    /// `scene.json`, parsed.
    pub fn settings() -> serde_json::Value {
        let p = dir().join("scene.json");
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| {
            panic!("the Mitsuba check needs {} (set NIMBUS_MITSUBA_CHECK): {e}", p.display())
        });
        serde_json::from_str(&text).expect("scene.json is JSON")
    }

    fn vec3(v: &serde_json::Value) -> Vec3 {
        let a: Vec<f32> = v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
        Vec3::new(a[0], a[1], a[2])
    }

    /// The density of the reference volume, read by nimbus's `.vol` reader.
    pub fn grid() -> DensityGrid {
        let j = settings();
        nimbus_density::volume::read_vol(&dir().join(j["volume"].as_str().unwrap())).unwrap()
    }

    /// The scene and camera of `scene.json`, rendered at `size`×`size` pixels (the references
    /// are 96×96).
    pub fn scene(reg: &Registry, size: u32) -> (VolumeScene, Camera) {
        let j = settings();
        let grid = grid();
        let occ = Occupancy::build(&grid, 4);
        let phase = reg
            .phases
            .create(
                j["phase"].as_str().unwrap(),
                &Params::new().with("g", Value::Float(j["g"].as_f64().unwrap())),
            )
            .unwrap();
        let f = |k: &str| j[k].as_f64().unwrap() as f32;
        let scene = VolumeScene {
            density: Arc::new(grid),
            occupancy: Arc::new(occ),
            medium: Medium::new(f("sigma_t"), f("albedo")).unwrap(),
            phase,
            sun: Sun::new(vec3(&j["sun_dir"]), f("sun_irradiance")).unwrap(),
            sky: Sky::new(f("ambient")).unwrap(),
        };
        let cam = Camera {
            origin: vec3(&j["camera_origin"]),
            target: vec3(&j["camera_target"]),
            up: vec3(&j["camera_up"]),
            fov: f("fov"),
            width: size,
            height: size,
        };
        (scene, cam)
    }
}
