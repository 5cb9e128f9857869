//! Slice-spacing study against the cell footprint: `cargo run --release -p nimbus-render
//! --example footprint -- N KIND [STEPS]` renders the bench scene of KIND (single|common|many) at
//! N³ from cameras dollied along the bench camera's line of sight (and one inside the first
//! cloud), and prints per camera and slice spacing: pixels per cell at the cloud's median depth,
//! CPU ms per frame, the error against the converged march (relative RMSE over the cloud, mean
//! of 2 jitter frames) and the jitter grain (relative RMS of the difference of two frames' jitter
//! patterns over √2: the per-frame noise a viewer sees as grain). STEPS: comma-separated raster
//! `step` values (default 2,3; 0 = the auto spacing).
use glam::Vec3;
use nimbus_core::{Camera, Image};
use nimbus_render::bench::{bench_camera, bench_scene, rel_rmse, SceneKind};
use nimbus_render::march::March;
use nimbus_render::raster::Raster;
use nimbus_render::{LitVolume, RenderInput, Renderer};

fn cpu_ns() -> u64 {
    nimbus_core::cputime::process_cpu_seconds().map_or(0, |s| (s * 1e9) as u64)
}

/// Relative RMS of the difference of two frames over the reference's cloud, over √2.
fn grain(a: &Image, b: &Image, reference: &Image) -> f64 {
    let (mut e, mut r) = (0.0f64, 0.0f64);
    for ((x, y), z) in a.data.iter().zip(&b.data).zip(&reference.data) {
        if z[3] > 0.01 {
            for c in 0..3 {
                e += ((x[c] - y[c]) as f64).powi(2);
                r += (z[c] as f64).powi(2);
            }
        }
    }
    (e / r.max(1e-30) / 2.0).sqrt()
}

fn main() -> nimbus_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(128);
    let kind = SceneKind::from_arg(args.get(2).map(|s| s.as_str()));
    let steps: Vec<f32> =
        args.get(3).map_or("2,3", |s| s.as_str()).split(',').filter_map(|s| s.parse().ok()).collect();
    let (scene, light) = bench_scene(kind, n)?;
    let lit = LitVolume::build(&scene, &light)?;
    let base = bench_camera(512);
    let target = base.target;
    let dir = (base.origin - target).normalize();
    let d0 = (base.origin - target).length();
    // Dolly factors (1 = the bench camera), then a camera inside the cloud.
    let mut cams: Vec<(String, Camera)> = [2.0f32, 1.0, 0.7, 0.5, 0.35, 0.25]
        .iter()
        .map(|&f| (format!("dolly {f}"), Camera { origin: target + dir * d0 * f, ..base }))
        .collect();
    let inside = Camera { origin: Vec3::new(0.5, 0.42, 0.42), target: Vec3::new(0.5, 1.0, 0.42), ..base };
    cams.push(("inside".into(), inside));
    for (name, cam) in &cams {
        let input = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), cam) };
        let reference = March { step: 0.1, exit: 0.0, jitter: false, samples: 1 }.render(&input)?;
        // Pixels per cell at the distance of the box centre (a proxy for the raster's own
        // median-bin-depth rule).
        let depth = (target - cam.origin).dot((cam.target - cam.origin).normalize()).max(1e-3);
        let px = depth * 2.0 * (cam.fov.to_radians() * 0.5).tan() / cam.height as f32;
        let ppc = (1.0 / n as f32) / px;
        for &step in &steps {
            let r = Raster { step, ..Raster::default() };
            let frames: Vec<Image> = (0..2)
                .map(|f| r.render(&RenderInput { frame: f, ..RenderInput { ..input } }))
                .collect::<nimbus_core::Result<_>>()?;
            let reps = 4;
            let mut img = Image::new(0, 0);
            let c0 = cpu_ns();
            for _ in 0..reps {
                r.render_into(&input, &mut img)?;
            }
            let cpu = (cpu_ns() - c0) as f64 / 1e6 / reps as f64;
            let err = 0.5 * (rel_rmse(&frames[0], &reference) + rel_rmse(&frames[1], &reference));
            println!(
                "{n}³ {kind:?} {name:>10} ppc {ppc:5.2} step {step:4}: cpu {cpu:6.2} ms, err {:.3} %, grain {:.3} %",
                100.0 * err,
                100.0 * grain(&frames[0], &frames[1], &reference)
            );
        }
    }
    Ok(())
}
