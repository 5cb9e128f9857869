//! A/B timing of the default raster frame: `cargo run --release -p nimbus-render --example ab --
//! N REPS` prints the CPU ms per frame (summed over threads) on the single-cloud bench scene.
use nimbus_render::bench::{bench_camera, bench_scene, SceneKind};
use nimbus_render::raster::Raster;
use nimbus_render::{LitVolume, RenderInput, Renderer};

fn cpu_ns() -> u64 {
    nimbus_core::cputime::process_cpu_seconds().map_or(0, |s| (s * 1e9) as u64)
}

fn main() -> nimbus_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(128);
    let reps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    for kind in SceneKind::ALL {
        let (scene, light) = bench_scene(kind, n)?;
        let lit = LitVolume::build(&scene, &light)?;
        let cam = bench_camera(512);
        let input = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), &cam) };
        // NIMBUS_AB_TILE overrides the tile edge (for tile-size A/B runs).
        let tile = std::env::var("NIMBUS_AB_TILE").ok().and_then(|t| t.parse().ok()).unwrap_or(16);
        let r = Raster { tile, ..Raster::default() };
        r.render(&input)?;
        let c0 = cpu_ns();
        for _ in 0..reps {
            r.render(&input)?;
        }
        let cpu = (cpu_ns() - c0) as f64 / 1e6 / reps as f64;
        println!("{n}³ {}: raster default cpu {cpu:.2} ms/frame", kind.name());
    }
    Ok(())
}
