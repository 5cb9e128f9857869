//! Camera: a voxel at a known world point lands on the predicted pixel, the image is not
//! mirrored and up is up, for every light-volume renderer; camera paths drive valid cameras.

#[path = "render_util.rs"]
mod util;

use glam::Vec3;
use nimbus_core::{Bbox, Camera, Dims, Image};
use nimbus_density::DensityGrid;
use nimbus_illumination::LightVolume;
use nimbus_render::march::March;
use nimbus_render::raster::{Jitter, Raster};
use nimbus_render::{CameraPath, RenderInput, Renderer};
use util::*;

/// A 16³ grid over [−1, 1]³ with one dense cell, lit by the sky only.
fn one_voxel(i: usize, j: usize, k: usize) -> (nimbus_illumination::VolumeScene, LightVolume, Vec3) {
    let bbox = Bbox::new(Vec3::splat(-1.0), Vec3::splat(1.0)).unwrap();
    let dims = Dims::new(16, 16, 16, 4.0).unwrap();
    let mut data = vec![0.0; dims.cells()];
    data[dims.index(i, j, k)] = 1.0;
    let g = DensityGrid::from_data(dims, bbox, data).unwrap();
    let centre = bbox.min + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * bbox.cell_size(dims);
    let s = scene_from(g, 40.0, Vec3::Z);
    let n = dims.cells();
    let l = LightVolume {
        dims,
        bbox,
        sun: vec![1.0; n],
        ms: vec![],
        sky: vec![1.0; n],
        sky_dir: Default::default(),
        coarse_sky: Default::default(),
        coarse_light: Default::default(),
    };
    (s, l, centre)
}

fn argmax_alpha(img: &Image) -> (u32, u32) {
    let mut best = (0, 0, -1.0f32);
    for y in 0..img.height {
        for x in 0..img.width {
            let a = img.get(x, y)[3];
            if a > best.2 {
                best = (x, y, a);
            }
        }
    }
    (best.0, best.1)
}

fn renderers() -> Vec<Box<dyn Renderer>> {
    vec![
        Box::new(Raster { step: 0.1, jitter: Jitter::Off, scale: 1, ..Raster::default() }),
        Box::new(March { step: 0.1, exit: 0.002, jitter: false, samples: 1 }),
    ]
}

#[test]
fn a_voxel_lands_on_its_predicted_pixel() {
    // A generic camera (off-axis, non-square image) and three voxels in turn.
    let cam = Camera {
        origin: Vec3::new(2.6, -3.1, 1.4),
        target: Vec3::new(0.1, 0.2, -0.1),
        up: Vec3::Z,
        fov: 35.0,
        width: 64,
        height: 48,
    };
    let b = cam.basis().unwrap();
    for (i, j, k) in [(12, 5, 9), (3, 10, 2), (8, 8, 13)] {
        let (s, l, centre) = one_voxel(i, j, k);
        let (px, py, _) = b.project(centre).unwrap();
        for r in renderers() {
            let img = r.render(&RenderInput::new(&s, Some(&l), &cam)).unwrap();
            let (x, y) = argmax_alpha(&img);
            assert!(
                (x as f32 + 0.5 - px).abs() <= 1.0 && (y as f32 + 0.5 - py).abs() <= 1.0,
                "{}: voxel ({i},{j},{k}) at {centre} shows at pixel ({x},{y}), predicted ({px},{py})",
                r.name()
            );
        }
    }
}

#[test]
fn image_is_not_mirrored_and_up_is_up() {
    // Looking along +y with z up: world +x is image right, world +z is image top.
    let cam = Camera {
        origin: Vec3::new(0.0, -4.0, 0.0),
        target: Vec3::ZERO,
        up: Vec3::Z,
        fov: 40.0,
        width: 32,
        height: 32,
    };
    // Cell 13 along x sits at x = +0.69; cell 13 along z at z = +0.69.
    let (s, l, _) = one_voxel(13, 8, 8);
    let (s2, l2, _) = one_voxel(8, 8, 13);
    for r in renderers() {
        let (x, y) = argmax_alpha(&r.render(&RenderInput::new(&s, Some(&l), &cam)).unwrap());
        assert!(x > 16 && (y as i32 - 16).abs() <= 2, "{}: +x voxel at ({x},{y})", r.name());
        let (x, y) = argmax_alpha(&r.render(&RenderInput::new(&s2, Some(&l2), &cam)).unwrap());
        assert!(y < 16 && (x as i32 - 16).abs() <= 2, "{}: +z voxel at ({x},{y})", r.name());
    }
}

#[test]
fn camera_paths_drive_renderable_cameras() {
    let s = small_scene(12);
    let l = naive_light(&s);
    let orbit = CameraPath::orbit(Vec3::splat(0.5), 1.5, 0.4, 8.0, 40.0).unwrap();
    let fly = CameraPath::fly_through(
        &[Vec3::new(0.5, -1.0, 0.5), Vec3::new(0.5, 0.3, 0.5), Vec3::new(1.5, 1.5, 0.6)],
        1.0,
        60.0,
        0.3,
    )
    .unwrap();
    for path in [orbit, fly] {
        for n in 0..4 {
            let cam = path.camera(path.duration() * n as f32 / 4.0, 16, 12);
            let img = Raster::default().render(&RenderInput::new(&s, Some(&l), &cam)).unwrap();
            assert!(img.is_valid());
        }
    }
}
