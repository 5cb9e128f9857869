//! Profiling driver for the eye pass of `nimbus bench scenes` (Table 2): builds the simulated
//! scene of one kind at N³ as `table2::measure_scene` does (100 warm-up steps, mfs light, lit
//! volume of the current step, framing camera, raster `default` at 512²; `LIGHT=escape` or any
//! light model's name instead of mfs) and renders it REPS times: `cargo run --release -p nimbus-bench --example table2_render -- N REPS [single|common|large] [TILE] [err|-] [REFINE]`.
//! `LIGHT_ONLY=1` times the light pass instead, `LIT_ONLY=1` the lit-volume rebuild, `PIPE_ONLY=1`
//! both as the pipeline runs them per step (`engines::light_scene`), `BLEND_ONLY=1`
//! the blend (alpha 0.5) of the previous and the current step's lit volumes, `REBUILD_RENDER=1`
//! a rebuild and then a render from its fresh pool (`SUN_GAIN=g` scales the light's sun channel
//! first, as a light with forward gain above 1 would give); the light volume defers its fine sky
//! as the pipeline does (`FINE_SKY=1`: the fine channels written); `DENSITY_ONLY=1` times REPS automaton steps with
//! their incremental density updates (what each recomputed), then an update against a full
//! rebuild of the same state and full rebuilds with the scene's kernel and with box3.
use nimbus_bench::procedural::SceneKind;
use nimbus_bench::scenes::{framing_camera, sun_dir, Lighting, VIEW_DIR};
use nimbus_core::{Dims, Params, Value};
use std::sync::Arc;
use std::time::Instant;

fn main() -> nimbus_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(128);
    let reps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20);
    let kind = match args.get(3).map(|s| s.as_str()) {
        Some("common") => SceneKind::Common,
        Some("large") => SceneKind::Large,
        _ => SceneKind::Single,
    };
    let dims = Dims::new(n, n, n, 1.0)?;
    let plugins = nimbus_registry::Registry::builtin();
    // LIGHT=escape (any light model's name): that model instead of the paper's `mfs`.
    let light_name = std::env::var("LIGHT").unwrap_or_else(|_| nimbus_bench::table2::PAPER_LIGHT.into());
    // LIGHT_SET="sky_res=1,sky_dirs=14,res=2": the light's parameters (as text; numbers parsed).
    let mut light_params = Params::new();
    for kv in std::env::var("LIGHT_SET").unwrap_or_default().split(',').filter(|s| !s.is_empty()) {
        let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
        let value = match v.parse::<f64>() {
            Ok(x) if !matches!(k, "sky_dirs" | "sky_res" | "res") => Value::Float(x),
            _ => Value::Text(v.to_string()),
        };
        light_params.insert(k, value);
    }
    let light = plugins.lights.create(&light_name, &light_params)?;
    let kernel = plugins.kernels.create(nimbus_bench::sim::KERNEL, &Params::new())?;
    let mut sim = nimbus_bench::sim::SimScene::new(kind, dims, 1, &kernel, 100)?;
    if std::env::var_os("DENSITY_ONLY").is_some() {
        return density_only(&mut sim, dims, &kernel, &plugins, reps);
    }
    let phase = plugins.phases.create("fan2014", &Params::new().with("g", Value::Float(0.3)))?;
    let mut params = nimbus_render::preset("raster", "default")?;
    if let Some(tile) = args.get(4).and_then(|s| s.parse::<i64>().ok()) {
        params = params.with("tile", Value::Int(tile));
    }
    if let Some(refine) = args.get(6).and_then(|s| s.parse::<f64>().ok()) {
        params = params.with("refine", Value::Float(refine));
    }
    // RASTER_SET="step=3,jitter=off": override raster parameters (integers for tile/scale/samples,
    // jitter auto|on|off or a boolean).
    for kv in std::env::var("RASTER_SET").unwrap_or_default().split(',').filter(|s| !s.is_empty()) {
        let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
        let value = match k {
            "tile" | "scale" | "samples" => Value::Int(v.parse().unwrap_or(0)),
            "jitter" => Value::Text(v.into()),
            _ => Value::Float(v.parse().unwrap_or(0.0)),
        };
        params = params.with(k, value);
    }
    let renderer = plugins.renderers.create("raster", &params)?;
    let bbox = nimbus_bench::procedural::bench_bbox(dims);
    let camera = framing_camera(&bbox, VIEW_DIR, 512, 512);
    let sun = nimbus_illumination::Sun::new(sun_dir(Lighting::TopLeft, VIEW_DIR), 2.5)?;
    let (g, o) = sim.step_density(true);
    let scene = nimbus_illumination::VolumeScene {
        density: Arc::new(g.clone()),
        occupancy: Arc::new(o.clone()),
        medium: nimbus_illumination::Medium::new(16.0, 0.98)?,
        phase,
        sun,
        sky: nimbus_illumination::Sky::new(0.08)?,
    };
    if std::env::var_os("DEPTH").is_some() {
        let h = scene.density.bbox.cell_size(scene.density.dims).max_element();
        println!(
            "max density {} -> coarse cell optical depth {}",
            scene.occupancy.global_max(),
            2.0 * h * scene.medium.sigma_t * scene.occupancy.global_max()
        );
    }
    // As the pipeline (`engines::light_scene`), the light volume defers its fine sky (a coarse
    // sky stays coarse; the lit volume interpolates it); FINE_SKY=1 keeps the fine channels.
    let mut lv =
        nimbus_illumination::LightVolume::new(scene.density.dims, scene.density.bbox, vec![], vec![], vec![]);
    lv.defer_fine_sky(std::env::var_os("FINE_SKY").is_none());
    light.compute_into(&scene, &mut lv, None)?;
    // SUN_GAIN=g scales the sun channel (a light with Harris's forward gain reads sun above 1).
    if let Some(g) = std::env::var("SUN_GAIN").ok().and_then(|v| v.parse::<f32>().ok()) {
        lv.sun.iter_mut().for_each(|s| *s *= g);
    }
    if std::env::var_os("LIGHT_ONLY").is_some() {
        // Time the light pass alone on this frame's scene, into reused buffers as the pipeline does.
        let mut out = lv.clone();
        let (mut t, mut cpu) = (Vec::new(), Vec::new());
        let cpu_ms = nimbus_illumination::light::bench::process_cpu_ms;
        for _ in 0..reps.max(1) {
            let (s, c) = (Instant::now(), cpu_ms());
            light.compute_into(&scene, &mut out, Some(&scene.occupancy))?;
            t.push(s.elapsed().as_secs_f64() * 1e3);
            cpu.push(cpu_ms() - c);
        }
        t.sort_by(|a, b| a.total_cmp(b));
        cpu.sort_by(|a, b| a.total_cmp(b));
        // CPU time (all threads) beside wall time: on a shared machine the steadier figure.
        // The hash covers every channel's bits (the sky materialised from a coarse field), to
        // compare builds bit for bit.
        let coarse = if out.coarse_sky.is_active() { ", coarse sky kept" } else { "" };
        out.materialise_sky()?;
        let hash = out
            .sun
            .iter()
            .chain(&out.ms)
            .chain(&out.sky)
            .chain(out.sky_dir.iter().flatten())
            .fold(0u64, |h, v| (h ^ v.to_bits() as u64).wrapping_mul(0x100000001b3));
        println!(
            "light {light_name} {n}³{coarse}: median {:.2} ms, min {:.2} ms; CPU median {:.2}, min {:.2} (light hash {hash:016x})",
            t[t.len() / 2],
            t[0],
            cpu[cpu.len() / 2],
            cpu[0]
        );
        return Ok(());
    }
    let lit = nimbus_render::LitVolume::build(&scene, &lv)?;
    if std::env::var_os("PIPE_ONLY").is_some() {
        // Time the pipeline's per-step light: the light pass and the lit-volume rebuild
        // together (`engines::light_scene` into reused buffers, as `nimbus bench scenes` does).
        let mut bufs = Some((lv.clone(), lit.clone()));
        let (t, cpu) = timed(reps, || {
            let (l, o) = bufs.take().expect("buffers");
            bufs = Some(nimbus_scene::engines::light_scene(
                light.as_ref(),
                &scene,
                Some((l, &scene.occupancy, o)),
            )?);
            Ok(())
        })?;
        let out = &bufs.as_ref().expect("buffers").1;
        println!(
            "light+rebuild {light_name} {n}³: median {:.2} ms, min {:.2} ms, cpu {cpu:.2} ms/call (pool hash {:016x})",
            t[t.len() / 2],
            t[0],
            pool_hash(out)
        );
        return Ok(());
    }
    if std::env::var_os("LIT_ONLY").is_some() {
        // Time the lit-volume rebuild alone (into reused buffers, as the pipeline does).
        let mut out = lit.clone();
        let (t, cpu) = timed(reps, || out.rebuild(&scene, &lv))?;
        println!(
            "lit rebuild {n}³ ({} bricks of {}, sun_scale {}): median {:.2} ms, min {:.2} ms, cpu {cpu:.2} ms/call (pool hash {:016x})",
            out.occupied_bricks(),
            out.nb[0] * out.nb[1] * out.nb[2],
            out.sun_scale,
            t[t.len() / 2],
            t[0],
            pool_hash(&out)
        );
        return Ok(());
    }
    if std::env::var_os("BLEND_ONLY").is_some() {
        // Time the blend of the previous and the current step's lit volumes at alpha 0.5, into a
        // reused output, as the frames between two steps do.
        let (gp, op) = sim.step_density(false);
        let prev_scene = nimbus_illumination::VolumeScene {
            density: Arc::new(gp.clone()),
            occupancy: Arc::new(op.clone()),
            ..scene.clone()
        };
        let prev = nimbus_render::LitVolume::build(&prev_scene, &light.compute(&prev_scene)?)?;
        let mut out = nimbus_render::LitVolume::blend(&prev, &lit, 0.5)?;
        let (t, cpu) = timed(reps, || nimbus_render::LitVolume::blend_into(&prev, &lit, 0.5, &mut out))?;
        println!(
            "lit blend {n}³ ({} + {} -> {} bricks): median {:.2} ms, min {:.2} ms, cpu {cpu:.2} ms/call (pool hash {:016x})",
            prev.occupied_bricks(),
            lit.occupied_bricks(),
            out.occupied_bricks(),
            t[t.len() / 2],
            t[0],
            pool_hash(&out)
        );
        return Ok(());
    }
    if std::env::var_os("REBUILD_RENDER").is_some() {
        // Rebuild, then render from the fresh pool (as the pipeline does once per step): the
        // render's time shows whether the rebuild's stores left the pool in cache or not.
        let mut fresh = lit.clone();
        let (mut tb, mut tr) = (Vec::new(), Vec::new());
        for _ in 0..reps.max(1) {
            let s = Instant::now();
            fresh.rebuild(&scene, &lv)?;
            tb.push(s.elapsed().as_secs_f64() * 1e3);
            let mut input = nimbus_render::RenderInput::new(&scene, Some(&lv), &camera);
            input.lit = Some(&fresh);
            let s = Instant::now();
            renderer.render(&input)?;
            tr.push(s.elapsed().as_secs_f64() * 1e3);
        }
        tb.sort_by(f64::total_cmp);
        tr.sort_by(f64::total_cmp);
        println!(
            "rebuild then render {n}³: rebuild median {:.2} ms, render median {:.2} ms (min {:.2} / {:.2})",
            tb[tb.len() / 2],
            tr[tr.len() / 2],
            tb[0],
            tr[0]
        );
        return Ok(());
    }
    let mut input = nimbus_render::RenderInput::new(&scene, Some(&lv), &camera);
    input.lit = Some(&lit);
    let mut t = Vec::new();
    let c0 = nimbus_core::cputime::process_cpu_seconds().unwrap_or(0.0);
    let mut img = None;
    for _ in 0..reps.max(1) {
        let s = Instant::now();
        img = Some(renderer.render(&input)?);
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }

    let cpu = (nimbus_core::cputime::process_cpu_seconds().unwrap_or(0.0) - c0) * 1e3 / t.len() as f64;
    t.sort_by(|a, b| a.total_cmp(b));
    // A checksum of the image, to compare builds bit for bit.
    let img = img.unwrap();
    let sum =
        img.data.iter().flatten().fold(0u64, |h, v| (h ^ v.to_bits() as u64).wrapping_mul(0x100000001b3));
    println!(
        "{} {n}³ cover {:.2} %: median {:.2} ms, min {:.2} ms, cpu {cpu:.2} ms/frame over {} (image hash {sum:016x})",
        kind.name(),
        100.0 * sim.coverage(),
        t[t.len() / 2],
        t[0],
        t.len()
    );
    // SAVE_IMAGE=path writes the frame's values (f32, little-endian); CMP_IMAGE=path prints the
    // relative RMSE of this frame against a saved one (e.g. coarse against full sky).
    let values: Vec<f32> = img.data.iter().flatten().copied().collect();
    if let Ok(path) = std::env::var("SAVE_IMAGE") {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&path, bytes).map_err(|e| nimbus_core::Error::new(format!("{path}: {e}")))?;
    }
    if let Ok(path) = std::env::var("CMP_IMAGE") {
        let old = std::fs::read(&path).map_err(|e| nimbus_core::Error::new(format!("{path}: {e}")))?;
        let old: Vec<f32> =
            old.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        if old.len() != values.len() {
            return Err(nimbus_core::Error::new(format!(
                "{path}: {} values, this frame {}",
                old.len(),
                values.len()
            )));
        }
        let (mut num, mut den, mut worst) = (0.0f64, 0.0f64, 0.0f64);
        for (a, b) in values.iter().zip(&old) {
            let (a, b) = (*a as f64, *b as f64);
            num += (a - b) * (a - b);
            den += b * b;
            worst = worst.max((a - b).abs());
        }
        // Over the cloud (the saved frame's alpha above 0.01), colour channels only.
        let mut reference = img.clone();
        reference.data = old.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
        let cloud = nimbus_render::bench::rel_rmse(&img, &reference);
        println!(
            "image vs {path}: relative RMSE {:.4} % (over the cloud {:.4} %), max abs difference {worst:.5} (all channels)",
            100.0 * (num / den.max(1e-30)).sqrt(),
            100.0 * cloud
        );
    }
    if args.get(5).map(|s| s.as_str()) == Some("err") {
        // Accuracy against a fine march, of this frame and of one ray per 2×2 pixels.
        use nimbus_render::Renderer;
        let reference =
            nimbus_render::march::March { step: 0.1, exit: 0.0, jitter: false, samples: 1 }.render(&input)?;
        let s2 = nimbus_render::raster::Raster { scale: 2, ..nimbus_render::raster::Raster::default() };
        let mut t2 = Vec::new();
        let mut img2 = None;
        for _ in 0..reps.max(1) {
            let s = Instant::now();
            img2 = Some(s2.render(&input)?);
            t2.push(s.elapsed().as_secs_f64() * 1e3);
        }
        t2.sort_by(|a, b| a.total_cmp(b));
        println!(
            "  rel. error vs march: default {:.3} %, scale 2 {:.3} % ({:.2} ms median)",
            100.0 * nimbus_render::bench::rel_rmse(&img, &reference),
            100.0 * nimbus_render::bench::rel_rmse(img2.as_ref().unwrap(), &reference),
            t2[t2.len() / 2]
        );
    }
    Ok(())
}

/// CPU time of the process so far, in ms.
fn cpu_ms() -> f64 {
    nimbus_core::cputime::process_cpu_seconds().unwrap_or(0.0) * 1e3
}

/// Wall ms of `reps` calls (sorted) and the CPU ms per call summed over threads.
fn timed(
    reps: usize,
    mut f: impl FnMut() -> nimbus_core::Result<()>,
) -> nimbus_core::Result<(Vec<f64>, f64)> {
    let mut t = Vec::new();
    let c0 = nimbus_core::cputime::process_cpu_seconds().unwrap_or(0.0);
    for _ in 0..reps.max(1) {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = (nimbus_core::cputime::process_cpu_seconds().unwrap_or(0.0) - c0) * 1e3 / t.len() as f64;
    t.sort_by(|a, b| a.total_cmp(b));
    Ok((t, cpu))
}

/// A hash of a lit volume's samples (every one, in order), to compare builds bit for bit.
fn pool_hash(v: &nimbus_render::LitVolume) -> u64 {
    let fold = |h: u64, x: f32| (h ^ x.to_bits() as u64).wrapping_mul(0x100000001b3);
    v.pool().iter().flat_map(|s| s.to_array()).fold(0xcbf29ce484222325, fold)
}

fn density_only(
    sim: &mut nimbus_bench::sim::SimScene,
    dims: Dims,
    kernel: &nimbus_density::KernelSpec,
    plugins: &nimbus_registry::Registry,
    steps: usize,
) -> nimbus_core::Result<()> {
    for _ in 0..steps {
        let t = Instant::now();
        sim.step()?;
        let ts = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let stats = sim.update_density()?;
        let td = t.elapsed().as_secs_f64() * 1e3;
        println!("step {ts:7.3} ms  density {td:7.3} ms  {stats:?}  cover {:.2} %", 100.0 * sim.coverage());
    }
    // Copy-on-write: an update while a handle on the grid is alive (as a light pass holding
    // its step's density would be) copies the grid first; without one it updates in place.
    // The builder updated next is the previous step's.
    for hold in [true, false] {
        let held = hold.then(|| sim.step_shared(false).0);
        sim.step()?;
        let t = Instant::now();
        let stats = sim.update_density()?;
        let td = t.elapsed().as_secs_f64() * 1e3;
        println!("  update with a handle held: {hold:5}  density {td:7.3} ms  {stats:?}");
        drop(held);
    }
    // Incremental update over two steps against a full rebuild of the same state.
    let old = sim.automaton.state.cld.clone();
    sim.step()?;
    sim.step()?;
    let new = sim.automaton.state.cld.clone();
    // DENSITY_DUMP=PREFIX: write the two planes as one byte per cell (PREFIX.old.u8, PREFIX.new.u8)
    // for the density crate's `prof_planes` example.
    if let Some(p) = std::env::var_os("DENSITY_DUMP") {
        let p = p.to_string_lossy();
        nimbus_core::fsio::write_atomic(std::path::Path::new(&format!("{p}.old.u8")), &old.to_bytes())?;
        nimbus_core::fsio::write_atomic(std::path::Path::new(&format!("{p}.new.u8")), &new.to_bytes())?;
    }
    {
        let bbox = nimbus_bench::procedural::bench_bbox(dims);
        let mut b = nimbus_density::DensityBuilder::new(kernel.clone(), dims, bbox, 4)?;
        let (mut tu, mut tr, mut cu, mut cr) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..7 {
            b.rebuild(&nimbus_density::Source::new(&old))?;
            let (s, c) = (Instant::now(), cpu_ms());
            let st = b.update(&nimbus_density::Source::new(&new))?;
            tu.push(s.elapsed().as_secs_f64() * 1e3);
            cu.push(cpu_ms() - c);
            let (s, c) = (Instant::now(), cpu_ms());
            let sr = b.rebuild(&nimbus_density::Source::new(&new))?;
            tr.push(s.elapsed().as_secs_f64() * 1e3);
            cr.push(cpu_ms() - c);
            println!("  update {st:?} {:.3} ms, rebuild {sr:?} {:.3} ms", tu[tu.len() - 1], tr[tr.len() - 1]);
        }
        // Medians and minima of wall time, medians of CPU time (all threads: the steadier
        // figure on a shared machine).
        for (what, t, c) in [("update", &mut tu, &mut cu), ("rebuild", &mut tr, &mut cr)] {
            t.sort_by(f64::total_cmp);
            c.sort_by(f64::total_cmp);
            println!("  {what:7}: median {:.3} ms, min {:.3} ms, cpu median {:.3} ms", t[3], t[0], c[3]);
        }
    }
    // The same state rebuilt in full, with the scene's kernel and with box3, for comparison.
    let bbox = nimbus_bench::procedural::bench_bbox(dims);
    let src = nimbus_density::Source::new(&sim.automaton.state.cld);
    for name in [nimbus_bench::sim::KERNEL, "box3"] {
        let k = plugins.kernels.create(name, &Params::new())?;
        let mut b = nimbus_density::DensityBuilder::new(k, dims, bbox, 4)?;
        b.rebuild(&src)?;
        let (mut t, mut c) = (Vec::new(), Vec::new());
        for _ in 0..7 {
            let (s, c0) = (Instant::now(), cpu_ms());
            b.rebuild(&src)?;
            t.push(s.elapsed().as_secs_f64() * 1e3);
            c.push(cpu_ms() - c0);
        }
        t.sort_by(f64::total_cmp);
        c.sort_by(f64::total_cmp);
        println!(
            "full rebuild, {name}: median {:.3} ms, min {:.3} ms, cpu median {:.3} ms",
            t[3], t[0], c[3]
        );
    }
    Ok(())
}
