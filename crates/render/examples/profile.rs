//! Profiling driver: `cargo run --release -p nimbus-render --example profile -- WHAT N REPS`
//! `[KIND [REFINE]]` with WHAT one of build, rebuild, blend, raster, KIND single|common|many
//! (default single, at N³, 512×512) and REFINE the raster's refinement threshold. `raster`
//! frames reuse one framebuffer (`FRESH=1`: a new one per frame).
use nimbus_render::bench::{bench_camera, bench_scene, bench_scene_seeded, SceneKind};
use nimbus_render::raster::Raster;
use nimbus_render::{LitVolume, RenderInput, Renderer};
use std::time::Instant;

fn main() -> nimbus_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let what = args.get(1).map_or("raster", |s| s.as_str());
    let n: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(128);
    let reps: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(20);
    let kind = SceneKind::from_arg(args.get(4).map(|s| s.as_str()));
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
    let step = std::env::var("STEP").ok().and_then(|s| s.parse().ok()).unwrap_or(Raster::default().step);
    let r = Raster { refine, tile, scale, step, ..Raster::default() };
    if what == "save" || what == "diff" {
        // `save`: write the raster default and fine-march frames as raw f32 RGBA to
        // $IMG_DIR/<kind>_<n>[_dir]_<renderer>.f32; `diff`: compare this build's frames with
        // those files (relative RMSE over the cloud), e.g. across a change of the lit volume.
        let dir = std::env::var("IMG_DIR").unwrap_or_else(|_| "/tmp/nimbus-img".into());
        std::fs::create_dir_all(&dir).map_err(|e| nimbus_core::Error::new(e.to_string()))?;
        let input = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), &cam) };
        let tag = format!(
            "{dir}/{}_{n}{}",
            args.get(4).map_or("single", |s| s.as_str()),
            if std::env::var_os("SKY_DIR").is_some() { "_dir" } else { "" }
        );
        let march = nimbus_render::march::March { step: 0.1, exit: 0.0, jitter: false, samples: 1 };
        let renderers: [(&str, &dyn Renderer); 2] = [("raster", &r), ("march", &march)];
        for (name, rr) in renderers {
            let img = rr.render(&input)?;
            let path = format!("{tag}_{name}.f32");
            if what == "save" {
                let bytes: Vec<u8> = img.data.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
                std::fs::write(&path, bytes).map_err(|e| nimbus_core::Error::new(e.to_string()))?;
            } else {
                let bytes =
                    std::fs::read(&path).map_err(|e| nimbus_core::Error::new(format!("{path}: {e}")))?;
                let mut old = nimbus_core::Image::new(img.width, img.height);
                for (p, c) in old.data.iter_mut().zip(bytes.chunks_exact(16)) {
                    *p = std::array::from_fn(|i| f32::from_le_bytes(c[4 * i..4 * i + 4].try_into().unwrap()));
                }
                println!(
                    "{path}: rel. RMSE against the saved frame {:.4} %",
                    100.0 * nimbus_render::bench::rel_rmse(&img, &old)
                );
            }
        }
        return Ok(());
    }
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
    // `raster`: one framebuffer reused across frames (`render_into`); FRESH=1 allocates one per
    // frame (`render`).
    let fresh = std::env::var_os("FRESH").is_some();
    let mut img = nimbus_core::Image::new(0, 0);
    let c0 = cpu_ns();
    for i in 0..reps {
        let s = Instant::now();
        match what {
            "build" => lit = LitVolume::build(&scene, &light)?,
            "rebuild" => lit.rebuild(&scene, &light)?,
            "blend" => LitVolume::blend_into(&lit, &lit_b, (i as f32 * 0.37) % 1.0, &mut out)?,
            _ => {
                let input = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), &cam) };
                if fresh {
                    img = r.render(&input)?;
                } else {
                    r.render_into(&input, &mut img)?;
                }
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
