//! `march` with the `single` light model (registry defaults: occluded, directional sky) against
//! Mitsuba 3's single-scattering render of `/work/shared/reference/mitsuba-check/` (see its
//! README): relative RMS of 8×8 block means over the cloud.

use glam::Vec3;
use nimbus_core::{Camera, Params, Value};
use nimbus_density::Occupancy;
use nimbus_illumination::{Medium, Sky, Sun, VolumeScene};
use nimbus_output::metrics::{block_rel_error, Mask};
use nimbus_registry::Registry;
use nimbus_render::RenderInput;
use std::path::PathBuf;
use std::sync::Arc;

fn dir() -> PathBuf {
    let d = std::env::var("NIMBUS_MITSUBA_CHECK")
        .unwrap_or_else(|_| "/work/shared/reference/mitsuba-check".into());
    PathBuf::from(d)
}

fn vec3(v: &serde_json::Value) -> Vec3 {
    let a: Vec<f32> = v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
    Vec3::new(a[0], a[1], a[2])
}

/// The scene and camera of `scene.json`.
fn scene(reg: &Registry) -> (VolumeScene, Camera) {
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir().join("scene.json")).unwrap()).unwrap();
    let grid = nimbus_density::volume::read_vol(&dir().join(j["volume"].as_str().unwrap())).unwrap();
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
        width: j["width"].as_u64().unwrap() as u32,
        height: j["height"].as_u64().unwrap() as u32,
    };
    (scene, cam)
}

#[test]
fn march_and_raster_single_agree_with_mitsuba_single_scattering() {
    if !dir().join("scene.json").is_file() {
        panic!("the Mitsuba check needs {} (set NIMBUS_MITSUBA_CHECK)", dir().display());
    }
    let reg = Registry::builtin();
    let (s, cam) = scene(&reg);
    let light = reg.lights.create("single", &Params::new()).unwrap().compute(&s).unwrap();
    assert!(!light.sky_dir[0].is_empty(), "the default single model has a directional sky");
    let reference = nimbus_output::read_exr(&dir().join("single.exr")).unwrap();
    assert_eq!((reference.width, reference.height), (cam.width, cam.height));
    // Fine steps and 2×2 rays per pixel (Mitsuba's pixels are box averages).
    let p = Params::new().with("step", Value::Float(0.5)).with("samples", Value::Int(2));
    let inp = RenderInput::new(&s, Some(&light), &cam);
    let img = reg.renderers.create("march", &p).unwrap().render(&inp).unwrap();
    let mask = Mask::from_alpha(&img, 0.05);
    assert!(mask.count() > 500, "the cloud covers {} pixels", mask.count());
    let e = block_rel_error(&img, &reference, 8, &mask).unwrap();
    eprintln!("march + single vs Mitsuba single scattering: 8×8 block relative RMS {e:.4}");
    // Measured: raster/default (2-cell slices, auto volume scale) 2.73 %, raster/final 2.08 %.
    for (q, tol) in [("default", 0.03), ("final", TOL)] {
        let r = reg.renderers.create("raster", &nimbus_render::preset("raster", q).unwrap()).unwrap();
        let er = block_rel_error(&r.render(&inp).unwrap(), &reference, 8, &mask).unwrap();
        eprintln!("raster/{q} + single: 8×8 block relative RMS {er:.4}");
        assert!(er < tol, "raster/{q}: block relative error {er} above {tol}");
    }
    assert!(e < TOL, "block relative error {e} above {TOL}");
}

/// Measured 8×8 block relative RMS: 2.08 % (9.6 % before the renderers read the directional sky
/// and interpolated the sun's optical depth; 6.7 % with the optical depth alone, i.e. the model
/// with `sky_directional=false`); the tolerance sits just above it.
const TOL: f64 = 0.025;
