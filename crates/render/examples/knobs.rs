//! Knob study: `cargo run --release -p nimbus-render --example knobs -- N KIND`: CPU ms and error
//! of raster variants against the converged march reference (512², bench scene).
use nimbus_render::bench::{bench_camera, bench_scene, rel_rmse, SceneKind};
use nimbus_render::march::March;
use nimbus_render::raster::{Jitter, Raster};
use nimbus_render::{LitVolume, RenderInput, Renderer};

fn cpu_ns() -> u64 {
    nimbus_core::cputime::process_cpu_seconds().map_or(0, |s| (s * 1e9) as u64)
}

fn main() -> nimbus_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(256);
    let kind = SceneKind::from_arg(args.get(2).map(|s| s.as_str()));
    let (scene, light) = bench_scene(kind, n)?;
    let lit = LitVolume::build(&scene, &light)?;
    let cam = bench_camera(512);
    let input = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), &cam) };
    let reference = March { step: 0.1, exit: 0.0, jitter: false, samples: 1 }.render(&input)?;
    let d = Raster::default();
    let variants: Vec<(&str, Raster)> = vec![
        ("default", d),
        ("step 3", Raster { step: 3.0, ..d }),
        ("step 4", Raster { step: 4.0, ..d }),
        ("scale 1", Raster { scale: 1, ..d }),
        ("scale 2", Raster { scale: 2, ..d }),
        ("scale 2 step 3", Raster { scale: 2, step: 3.0, ..d }),
        ("exit 0.01", Raster { exit: 0.01, ..d }),
        ("refine 0.2", Raster { refine: 0.2, ..d }),
        ("refine 0.3", Raster { refine: 0.3, ..d }),
        ("refine off", Raster { refine: 0.0, ..d }),
        ("no jitter", Raster { jitter: Jitter::Off, ..d }),
        ("jitter on", Raster { jitter: Jitter::On, ..d }),
    ];
    // KNOBS="default,refine 0.2": only the variants named.
    let only = std::env::var("KNOBS").ok();
    for (name, r) in variants {
        if only.as_deref().is_some_and(|o| !o.split(',').any(|v| v == name)) {
            continue;
        }
        r.render(&input)?;
        let c0 = cpu_ns();
        let reps = 5;
        let mut img = None;
        for _ in 0..reps {
            img = Some(r.render(&input)?);
        }
        let cpu = (cpu_ns() - c0) as f64 / 1e6 / reps as f64;
        let err = rel_rmse(img.as_ref().unwrap(), &reference);
        println!("{n}³ {name:>16}: cpu {cpu:6.2} ms, err {:.3} %", err * 100.0);
    }
    Ok(())
}
