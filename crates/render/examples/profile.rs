//! Profiling driver: `cargo run --release -p nimbus-render --example profile -- WHAT N REPS`
//! `[KIND [REFINE]]` with WHAT one of build, rebuild, blend, raster, KIND single|common|many
//! (default single, at N³, 512×512) and REFINE the raster's refinement threshold.
use nimbus_render::bench::{bench_camera, bench_scene, bench_scene_seeded, SceneKind};
use nimbus_render::raster::Raster;
use nimbus_render::{LitVolume, RenderInput, Renderer};
use std::time::Instant;

fn main() -> nimbus_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let what = args.get(1).map_or("raster", |s| s.as_str());
    let n: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(128);
    let reps: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(20);
    let kind = match args.get(4).map(|s| s.as_str()) {
        Some("common") => SceneKind::Common,
        Some("many") => SceneKind::Many,
        _ => SceneKind::Single,
    };
    let (scene, mut light) = bench_scene(kind, n)?;
    if std::env::var_os("SKY_DIR").is_some() {
        // A directional sky (|sky_dir| = 0.3·sky), as the default light models produce.
        light.sky_dir = [0.3, -0.2, 0.1].map(|c| light.sky.iter().map(|s| c * s).collect());
    }
    let mut lit = LitVolume::build(&scene, &light)?;
    let (scene_b, light_b) = bench_scene_seeded(kind, n, 8)?;
    let lit_b = LitVolume::build(&scene_b, &light_b)?;
    let cam = bench_camera(512);
    let mut out = LitVolume::blend(&lit, &lit_b, 0.5)?;
    let refine = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(Raster::default().refine);
    let tile = args.get(6).and_then(|s| s.parse().ok()).unwrap_or(Raster::default().tile);
    let scale = args.get(7).and_then(|s| s.parse().ok()).unwrap_or(0);
    let r = Raster { refine, tile, scale, ..Raster::default() };
    if what == "err" {
        // Relative RMSE of the raster against the fine march, as `nimbus bench render` reports.
        let input = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), &cam) };
        let reference =
            nimbus_render::march::March { step: 0.1, exit: 0.0, jitter: false, samples: 1 }.render(&input)?;
        for refine in [0.0, 0.05, 0.1, 0.2] {
            let img = Raster { refine, ..r }.render(&input)?;
            println!(
                "refine {refine}: rel. error {:.3} %",
                100.0 * nimbus_render::bench::rel_rmse(&img, &reference)
            );
        }
        return Ok(());
    }
    let mut t = Vec::new();
    let c0 = cpu_ns();
    for i in 0..reps {
        let s = Instant::now();
        match what {
            "build" => lit = LitVolume::build(&scene, &light)?,
            "rebuild" => lit.rebuild(&scene, &light)?,
            "blend" => LitVolume::blend_into(&lit, &lit_b, (i as f32 * 0.37) % 1.0, &mut out)?,
            _ => {
                let input = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), &cam) };
                r.render(&input)?;
            }
        }
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = (cpu_ns() - c0) as f64 / 1e6 / reps as f64;
    t.sort_by(|a, b| a.total_cmp(b));
    println!("{what} {n}³: median {:.2} ms, min {:.2} ms, cpu {cpu:.2} ms over {reps}", t[reps / 2], t[0]);
    Ok(())
}

/// CPU time of the process in ns, summed over threads.
fn cpu_ns() -> u64 {
    nimbus_core::cputime::process_cpu_seconds().map_or(0, |s| (s * 1e9) as u64)
}
