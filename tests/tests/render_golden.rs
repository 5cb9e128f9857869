//! Golden images: tiny scenes rendered by each renderer, compared with references stored in
//! tests/golden/ (float32 .npy, shape (H, W, 4)). `NIMBUS_BLESS=1` rewrites the references; on a
//! mismatch a diff image (|difference| × 10, PNG) is written next to the test binary's temp dir.

#[path = "render_util.rs"]
mod util;

use glam::Vec3;
use nimbus_core::{npy, Camera, Catalog, Image, PluginKind};
use nimbus_render::{preset, renderer_entries, Background, Ground, RenderInput, Sky};
use std::path::PathBuf;
use util::*;

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden")
}

fn write_diff(name: &str, got: &Image, want: &Image) -> PathBuf {
    let mut png = image::RgbImage::new(got.width, got.height);
    for (n, px) in png.pixels_mut().enumerate() {
        let (a, b) = (got.data[n], want.data[n]);
        let d = |c: usize| (((a[c] - b[c]).abs() * 10.0).min(1.0) * 255.0) as u8;
        *px = image::Rgb([d(0), d(1), d(3)]);
    }
    let path = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-diff.png"));
    png.save(&path).unwrap();
    path
}

fn check_golden(name: &str, img: &Image) {
    let path = golden_dir().join(format!("{name}.npy"));
    let flat: Vec<f32> = img.data.iter().flatten().copied().collect();
    let shape = [img.height as usize, img.width as usize, 4];
    if std::env::var_os("NIMBUS_BLESS").is_some() {
        npy::write_f32(&path, &shape, &flat).unwrap();
        return;
    }
    let (_, want_flat) = npy::read_f32_3d(&path, Some(&shape))
        .unwrap_or_else(|e| panic!("{e}\n(run with NIMBUS_BLESS=1 to create or update the references)"));
    let want = Image {
        width: img.width,
        height: img.height,
        data: want_flat.chunks(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
    };
    let max = img
        .data
        .iter()
        .zip(&want.data)
        .flat_map(|(a, b)| (0..4).map(move |c| (a[c] - b[c]).abs()))
        .fold(0.0, f32::max);
    let e = rel_rmse(img, &want);
    if !(e < 2e-3 && max < 0.02) {
        let diff = write_diff(name, img, &want);
        panic!(
            "{name}: relative RMS {e}, max abs {max} against {}; diff image {}",
            path.display(),
            diff.display()
        );
    }
}

fn golden_camera() -> Camera {
    Camera {
        origin: Vec3::new(1.3, -0.9, 0.85),
        target: Vec3::new(0.5, 0.5, 0.45),
        up: Vec3::Z,
        fov: 45.0,
        width: 48,
        height: 40,
    }
}

#[test]
fn golden_images_per_renderer() {
    let s = small_scene(20);
    let l = naive_light(&s);
    let cam = golden_camera();
    let cat = Catalog::new(PluginKind::Renderer, renderer_entries());
    for name in ["raster", "march"] {
        let r = cat.create(name, &preset(name, "default").unwrap()).unwrap();
        let img = r.render(&RenderInput { seed: 1, ..RenderInput::new(&s, Some(&l), &cam) }).unwrap();
        check_golden(&format!("render_{name}_default"), &img);
    }
    let path =
        cat.create("path", &nimbus_core::Params::new().with("spp", nimbus_core::Value::Int(16))).unwrap();
    let img = path.render(&RenderInput { seed: 1, ..RenderInput::new(&s, None, &cam) }).unwrap();
    check_golden("render_path_16spp", &img);
    // The display background: sky gradient with sun disc and a ground plane with the cloud's shadow.
    let bg = Background {
        sky: Sky::Gradient {
            zenith: Vec3::new(0.2, 0.35, 0.8),
            horizon: Vec3::new(0.7, 0.75, 0.8),
            sun_radius: 2.0,
            sun_radiance: 50.0,
        },
        ground: Some(Ground { height: 0.0, albedo: Vec3::splat(0.3) }),
    };
    let r = cat.create("raster", &preset("raster", "default").unwrap()).unwrap();
    let img = r.render(&RenderInput { background: bg, ..RenderInput::new(&s, Some(&l), &cam) }).unwrap();
    check_golden("render_raster_background", &img);
}

#[test]
fn ground_receives_the_cloud_shadow() {
    // Sun from +x at 45°: the shadow of a cloud centred at (0.5, 0.5, 0.5) falls around (0, 0.5, 0).
    let g = blob_grid(
        [16, 16, 16],
        nimbus_core::Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap(),
        &[(Vec3::splat(0.5), 0.15, 2.0)],
    );
    let s = scene_from(g, 20.0, Vec3::new(1.0, 0.0, 1.0));
    let l = naive_light(&s);
    let cam = Camera {
        origin: Vec3::new(0.4, -1.5, 1.2),
        target: Vec3::new(0.4, 0.5, 0.0),
        up: Vec3::Z,
        fov: 60.0,
        width: 48,
        height: 48,
    };
    let bg = Background { sky: Sky::Ambient, ground: Some(Ground { height: 0.0, albedo: Vec3::splat(0.5) }) };
    let b = cam.basis().unwrap();
    for name in ["raster", "march"] {
        let r =
            Catalog::new(PluginKind::Renderer, renderer_entries()).create(name, &Default::default()).unwrap();
        let img = r.render(&RenderInput { background: bg, ..RenderInput::new(&s, Some(&l), &cam) }).unwrap();
        let at = |p: Vec3| {
            let (x, y, _) = b.project(p).unwrap();
            img.get(x as u32, y as u32)
        };
        let (shadow, lit) = (at(Vec3::new(0.0, 0.5, 0.0)), at(Vec3::new(0.85, 0.15, 0.0)));
        assert!(shadow[3] < 0.01 && lit[3] < 0.01, "{name}: ground points must be seen past the cloud");
        assert!(shadow[0] < 0.5 * lit[0], "{name}: shadowed ground {shadow:?} vs lit {lit:?}");
        // Lit ground: albedo·(E·cos 45°/π + L_sky).
        let want = 0.5 * (2.0 * std::f32::consts::FRAC_1_SQRT_2 / std::f32::consts::PI + 0.4);
        assert!((lit[0] - want).abs() < 0.01 * want, "{name}: lit ground {} vs {want}", lit[0]);
    }
}
