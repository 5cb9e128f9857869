//! The renderers against a naive integrator, an analytic slab, each other, and themselves
//! (determinism across thread counts).

#[path = "render_util.rs"]
mod util;

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Catalog, Params, PluginKind, Value};
use nimbus_density::DensityGrid;
use nimbus_render::march::March;
use nimbus_render::raster::{Jitter, Raster};
use nimbus_render::{preset, renderer_entries, LitVolume, RenderInput, Renderer};
use util::*;

#[test]
fn lit_volume_samples_match_naive_trilinear() {
    let s = small_scene(13); // not a multiple of the brick size
    let l = naive_light(&s);
    let lit = LitVolume::build(&s, &l).unwrap();
    assert!(lit.has_sky_dir());
    let a = s.medium.albedo;
    let mut r = SplitMix64::stream(5, 0, 0, 0);
    for n in 0..20_000 {
        // Points inside, in the outer half cells and outside the box.
        let p = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 1.2 - Vec3::splat(0.1);
        let ls = lit.sample(lit.to_cell(p));
        if s.density.sample(p) == 0.0 && ls.v.w == 0.0 {
            continue; // empty bricks are skipped: light there is never used
        }
        // The sun as the renderers read it: a·sun_max·e^{−τ}, against the reference sampler.
        let v = [lit.sun_scale * nimbus_render::lit::exp_neg(ls.v.x), ls.v.y, ls.v.z, ls.v.w];
        let want = [
            a * l.sample_sun(p),
            a * l.sample(&l.ms, p),
            a * l.sample(&l.sky, p),
            s.medium.sigma_t * s.density.sample(p),
        ];
        // exp_neg's relative error is 6e-5; the pool holds half precision (one rounding per
        // stored corner, 2^-11 = 4.9e-4 of its magnitude; τ_sun's rounding is 2^-11 of τ in the
        // exponent).
        let tol = [1e-4 + 2.5e-4 * ls.v.x, 6e-4, 6e-4, 6e-4];
        for c in 0..4 {
            assert!(
                (v[c] - want[c]).abs() <= tol[c] * want[c].abs().max(1.0),
                "sample {n} at {p}: channel {c} {v:?} vs {want:?}"
            );
        }
        for c in 0..3 {
            let want = a * l.sample(&l.sky_dir[c], p);
            assert!(
                (ls.dir[c] - want).abs() <= 2e-5 + 6e-4 * want.abs().max(0.1),
                "sample {n} at {p}: sky_dir {c} {} vs {want}",
                ls.dir[c]
            );
        }
        assert_eq!(ls.dir.w, 0.0);
    }
    // Without sky_dir there are no directional channels; a partial sky_dir is refused.
    let mut l2 = l.clone();
    l2.sky_dir = Default::default();
    assert!(!LitVolume::build(&s, &l2).unwrap().has_sky_dir());
    l2.sky_dir[1] = l.sky_dir[1].clone();
    let e = LitVolume::build(&s, &l2).unwrap_err();
    assert!(e.message.contains("sky_dir") && e.help.is_some(), "{e}");
}

#[test]
fn sun_above_one_and_zero_sun_are_handled() {
    // Harris's forward gain can push sun above 1 and fully shadowed cells hold 0: the stored
    // optical depth is offset by ln sun_max and capped, and a·sun_max·e^{−τ} gives sun back.
    let s = small_scene(9);
    let mut l = naive_light(&s);
    for (i, v) in l.sun.iter_mut().enumerate() {
        *v = match i % 3 {
            0 => 0.0,
            1 => 3.5 * *v,
            _ => *v,
        };
    }
    let lit = LitVolume::build(&s, &l).unwrap();
    let sun_max = l.sun.iter().fold(0.0f32, |a, b| a.max(*b));
    assert!(sun_max > 1.0 && (lit.sun_scale - s.medium.albedo * sun_max).abs() < 1e-5);
    let mut r = SplitMix64::stream(6, 0, 0, 0);
    for _ in 0..2000 {
        let p = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32());
        let ls = lit.sample(lit.to_cell(p));
        if ls.v.w == 0.0 {
            continue;
        }
        let got = lit.sun_scale * nimbus_render::lit::exp_neg(ls.v.x);
        let want = s.medium.albedo * l.sample_sun(p);
        // τ is stored in half precision: 2^-11 of τ in the exponent.
        let tol = (2e-4 + 2.5e-4 * ls.v.x) * want.max(1.0);
        assert!(got.is_finite() && (got - want).abs() <= tol, "{p}: {got} vs {want}");
    }
}

fn input<'a>(
    s: &'a nimbus_illumination::VolumeScene,
    l: &'a nimbus_illumination::LightVolume,
    c: &'a nimbus_core::Camera,
) -> RenderInput<'a> {
    RenderInput::new(s, Some(l), c)
}

#[test]
fn raster_and_march_converge_to_the_naive_integral() {
    let s = small_scene(20);
    let l = naive_light(&s);
    let cam = front_camera(40, 32);
    let reference = naive_render(&s, &l, &cam, 1.0 / 20.0 / 8.0);
    let inp = input(&s, &l, &cam);
    let fine_r = Raster { step: 0.2, exit: 0.0, jitter: Jitter::Off, scale: 1, ..Raster::default() }
        .render(&inp)
        .unwrap();
    let fine_m = March { step: 0.2, exit: 0.0, jitter: false, samples: 1 }.render(&inp).unwrap();
    let (er, em) = (rel_rmse(&fine_r, &reference), rel_rmse(&fine_m, &reference));
    assert!(er < 0.002 && em < 0.002, "fine raster {er}, fine march {em}");
    assert!(max_abs_alpha(&fine_r, &reference) < 0.01 && max_abs_alpha(&fine_m, &reference) < 0.01);
    assert!(rel_rmse(&fine_r, &fine_m) < 0.002);
    // The shipped presets stay within a few per cent of the converged image.
    let cat = Catalog::new(PluginKind::Renderer, renderer_entries());
    for r in ["raster", "march"] {
        for (q, tol) in [("preview", 0.01), ("default", 0.006), ("final", 0.002)] {
            let img = cat.create(r, &preset(r, q).unwrap()).unwrap().render(&inp).unwrap();
            let e = rel_rmse(&img, &reference);
            assert!(e < tol, "{r}/{q}: relative RMS error {e} above {tol}");
            assert!(img.is_valid());
        }
    }
}

#[test]
fn homogeneous_box_matches_the_analytic_slab() {
    // Constant density and light: L = a·L_sky·sky·(1 − T) + T·L_sky with T = e^{−σ_t D}.
    let bbox = Bbox::new(Vec3::ZERO, Vec3::new(1.0, 2.0, 1.0)).unwrap();
    let dims = nimbus_core::Dims::new(8, 16, 8, 4.0).unwrap();
    let g = DensityGrid::from_data(dims, bbox, vec![1.0; dims.cells()]).unwrap();
    let s = scene_from(g, 0.8, Vec3::Z);
    let n = dims.cells();
    let l = nimbus_illumination::LightVolume {
        dims,
        bbox,
        sun: vec![0.0; n],
        ms: vec![],
        sky: vec![0.7; n],
        sky_dir: Default::default(),
        coarse_sky: Default::default(),
        coarse_light: Default::default(),
    };
    let cam = nimbus_core::Camera {
        origin: Vec3::new(0.5, -1.0, 0.5),
        target: Vec3::new(0.5, 1.0, 0.5),
        up: Vec3::Z,
        fov: 10.0,
        width: 9,
        height: 9,
    };
    let inp = input(&s, &l, &cam);
    let b = cam.basis().unwrap();
    for r in [
        Box::new(Raster { step: 0.1, exit: 0.0, scale: 1, ..Raster::default() }) as Box<dyn Renderer>,
        Box::new(March { step: 0.1, exit: 0.0, jitter: true, samples: 1 }),
    ] {
        let img = r.render(&inp).unwrap();
        for (x, y) in [(4, 4), (1, 2), (7, 6)] {
            let dir = b.dir(x as f32 + 0.5, y as f32 + 0.5);
            let (t0, t1) = bbox.intersect(b.origin, dir).unwrap();
            let t = (-0.8 * (t1 - t0)).exp();
            let want = 0.9 * 0.4 * 0.7 * (1.0 - t) + t * 0.4;
            let got = img.get(x, y);
            assert!(
                (got[0] - want).abs() < 0.005 * want,
                "{}: pixel ({x},{y}) {} vs {want}",
                r.name(),
                got[0]
            );
            assert!((got[3] - (1.0 - t)).abs() < 0.005, "{}: alpha {} vs {}", r.name(), got[3], 1.0 - t);
        }
    }
}

/// A 24×20 camera at (0.45, 0.45, 0.45), inside the small scene's first blob, 70° fov.
fn inside_camera() -> nimbus_core::Camera {
    nimbus_core::Camera {
        origin: Vec3::new(0.45, 0.45, 0.45),
        target: Vec3::new(0.9, 0.6, 0.5),
        up: Vec3::Z,
        fov: 70.0,
        width: 24,
        height: 20,
    }
}

#[test]
fn camera_inside_the_cloud_works() {
    let s = small_scene(16);
    let l = naive_light(&s);
    let cam = inside_camera();
    let reference = naive_render(&s, &l, &cam, 1.0 / 16.0 / 8.0);
    let inp = input(&s, &l, &cam);
    // Upsampling (scale 0 picks s > 1 here, the cells being large on screen) costs a few per cent.
    for (r, tol) in [
        (
            Box::new(Raster { step: 0.2, exit: 0.0, jitter: Jitter::Off, scale: 1, ..Raster::default() })
                as Box<dyn Renderer>,
            0.002,
        ),
        (Box::new(March { step: 0.2, exit: 0.0, jitter: false, samples: 1 }), 0.002),
        (Box::new(Raster { scale: 0, step: 1.0, ..Raster::default() }), 0.04),
        (Box::new(March::default()), 0.04),
        // The default preset's 2-cell slices show as jitter grain when cells are this large.
        (Box::new(Raster::default()), 0.1),
    ] {
        let img = r.render(&inp).unwrap();
        assert!(img.is_valid());
        assert!(img.data.iter().all(|p| p[3] > 0.05), "{}: every ray starts inside the cloud", r.name());
        let e = rel_rmse(&img, &reference);
        assert!(e < tol, "{}: {e}", r.name());
    }
}

#[test]
fn images_do_not_depend_on_thread_count() {
    let s = small_scene(20);
    let l = naive_light(&s);
    let cam = front_camera(37, 29);
    let inp = RenderInput { seed: 9, frame: 3, ..input(&s, &l, &cam) };
    for r in [
        Box::new(Raster::default()) as Box<dyn Renderer>,
        Box::new(Raster { scale: 2, tile: 8, ..Raster::default() }),
        Box::new(March::default()),
    ] {
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| r.render(&inp).unwrap());
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
            .install(|| r.render(&inp).unwrap());
        assert_eq!(one, two, "{}", r.name());
    }
}

#[test]
fn renderers_are_plugins_with_checked_parameters() {
    let cat = Catalog::new(PluginKind::Renderer, renderer_entries());
    assert_eq!(cat.names()[0], "raster");
    let r = cat.create("march", &Params::new().with("step", Value::Text("0.5".into()))).unwrap();
    assert_eq!(r.name(), "march");
    let e = cat.create("raster", &Params::new().with("step", Value::Float(0.01))).unwrap_err();
    assert!(e.message.contains("step"), "{e}");
    assert!(cat.create("raster", &Params::new().with("step", Value::Float(-1.0))).is_err());
    cat.create("raster", &Params::new().with("step", Value::Float(0.0))).unwrap();
    assert!(cat.create("raster", &Params::new().with("steps", Value::Float(1.0))).is_err());
    assert!(cat.create("nope", &Params::new()).is_err());
    let s = small_scene(12);
    let l = naive_light(&s);
    let cam = front_camera(12, 10);
    for name in cat.names() {
        for q in nimbus_render::PRESETS {
            cat.create(name, &preset(name, q).unwrap()).unwrap();
        }
        // Plug-in defaults are the `default` preset.
        let inp = input(&s, &l, &cam);
        let a = cat.create(name, &Params::new()).unwrap().render(&inp).unwrap();
        let b = cat.create(name, &preset(name, "default").unwrap()).unwrap().render(&inp).unwrap();
        assert_eq!(a, b, "{name}");
    }
    assert!(preset("raster", "ultra").is_err());
    // Without a light volume the light-volume renderers explain what to do.
    let s = small_scene(8);
    let cam = front_camera(8, 8);
    let e = Raster::default().render(&RenderInput::new(&s, None, &cam)).unwrap_err();
    assert!(e.help.is_some() && e.message.contains("light volume"), "{e}");
}

/// The default slice spacing (`step` = 0) follows the cell footprint and the optical depth per
/// cell: 3 cells for a thin cloud seen from afar, 2 for a camera inside it or for optically
/// thick cells — each bit for bit the image of that fixed spacing — and the far view stays
/// within the default preset's bound of the naive integral.
#[test]
fn auto_slice_spacing_follows_footprint_and_optical_depth() {
    let blobs = [(Vec3::new(0.45, 0.5, 0.45), 0.18, 1.0), (Vec3::new(0.65, 0.45, 0.6), 0.12, 0.8)];
    let grid = || blob_grid([32, 32, 32], Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap(), &blobs);
    let sun = Vec3::new(-0.5, 0.3, 1.0);
    let far = front_camera(64, 48); // a cell ≈ 1.2 px
    let inside = inside_camera();
    // σ_t·h: 4/32 (thin: the footprint decides) and 40/32 (above one optical depth per cell).
    for (sigma_t, cam, want) in [(4.0, &far, 3.0), (4.0, &inside, 2.0), (40.0, &far, 2.0)] {
        let s = scene_from(grid(), sigma_t, sun);
        let l = naive_light(&s);
        let inp = RenderInput { frame: 2, ..input(&s, &l, cam) };
        let auto = Raster::default().render(&inp).unwrap();
        let fixed = Raster { step: want, ..Raster::default() }.render(&inp).unwrap();
        assert_eq!(auto, fixed, "σ_t {sigma_t}, camera at {:?}: not the {want}-cell spacing", cam.origin);
        let other = Raster { step: 5.0 - want, ..Raster::default() }.render(&inp).unwrap();
        assert_ne!(auto, other, "σ_t {sigma_t}: the two spacings give the same image");
    }
    let s = scene_from(grid(), 4.0, sun);
    let l = naive_light(&s);
    let reference = naive_render(&s, &l, &far, 1.0 / 32.0 / 8.0);
    let e = rel_rmse(&Raster::default().render(&input(&s, &l, &far)).unwrap(), &reference);
    assert!(e < 0.006, "auto spacing, far view: {e}");
}

#[test]
fn tiny_images_and_wide_views_see_the_cloud_raster_as_march() {
    // A box full of cloud seen on images of 2 to 8 pixels and under a 160° fov. The raster's
    // slices used to stretch to the ray spacing, a pixel there spanning most of the cloud, and
    // stepped over it: alpha 0 where march gives 0.998.
    let grid =
        blob_grid([16, 16, 16], Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap(), &[(Vec3::splat(0.5), 2.0, 1.0)]);
    let s = scene_from(grid, 10.0, Vec3::new(-0.5, 0.3, 1.0));
    let l = naive_light(&s);
    let mean_alpha = |img: &nimbus_core::Image| {
        let n = (img.width * img.height) as f64;
        (0..img.height)
            .flat_map(|y| (0..img.width).map(move |x| (x, y)))
            .map(|(x, y)| img.get(x, y)[3] as f64)
            .sum::<f64>()
            / n
    };
    let mut cams: Vec<nimbus_core::Camera> = [2, 3, 4, 8].map(|n| front_camera(n, n)).to_vec();
    // Inside the box near its front face, looking through it.
    let wide = Vec3::new(0.5, 0.1, 0.5);
    cams.push(nimbus_core::Camera {
        origin: wide,
        target: wide + Vec3::Y,
        fov: 160.0,
        ..front_camera(48, 48)
    });
    for cam in &cams {
        let inp = input(&s, &l, cam);
        let r = Raster::default().render(&inp).unwrap();
        let m = March::default().render(&inp).unwrap();
        let (ar, am) = (mean_alpha(&r), mean_alpha(&m));
        assert!(am > 0.3, "{}x{} fov {}: march sees alpha {am}", cam.width, cam.height, cam.fov);
        assert!(
            (ar - am).abs() < 0.05,
            "{}x{} fov {}: raster alpha {ar}, march {am}",
            cam.width,
            cam.height,
            cam.fov
        );
        assert!(r.is_valid());
    }
}
