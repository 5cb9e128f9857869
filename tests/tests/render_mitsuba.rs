//! `march` with the `single` light model (registry defaults: occluded, directional sky) against
//! Mitsuba 3's single-scattering render of `/work/shared/reference/mitsuba-check/` (see its
//! README): relative RMS of 8×8 block means over the cloud.

use nimbus_core::{Camera, Params, Value};
use nimbus_illumination::VolumeScene;
use nimbus_output::metrics::{block_rel_error, Mask};
use nimbus_registry::Registry;
use nimbus_render::RenderInput;

use nimbus_tests::mitsuba::{dir, scene as mitsuba_scene};

/// The scene and camera of `scene.json` at the references' 96×96.
fn scene(reg: &Registry) -> (VolumeScene, Camera) {
    mitsuba_scene(reg, 96)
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
    // Measured: raster/default (auto spacing: 2-cell slices here, the cells being 0.75 optical
    // depths thick; 3.98 % with 3-cell slices), auto volume scale, 2.73 %; raster/final 2.08 %.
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
