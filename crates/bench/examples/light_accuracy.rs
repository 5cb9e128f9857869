//! Light-model accuracy against the path tracer through the default `raster` renderer, on a
//! training set (procedural clouds of several optical thicknesses, not the benchmark scenes)
//! and on the validation set (the `bench pareto` quick or full scenes, whose references it
//! shares with `bench pareto` through the same cache keys).
//!
//! cargo run --release -p nimbus-bench --example light_accuracy -- <train|quick|full> <out> <model> [k=v ...]
//! Prints one line per scene: relative RMSE and bias of the image (%), light-pass ms.
//! `only=a,b` keeps the scenes whose name contains one of the given parts (references are
//! path-traced only for those); `refs=true` only fills the reference cache. With
//! `ACCURACY_PNG=dir`, model | reference | error strips are written there; with
//! `ACCURACY_NPY=dir`, the linear model and reference images.

use nimbus_bench::pareto::{downsample, scenes, RefSettings};
use nimbus_bench::procedural::{procedural_density, SceneKind};
use nimbus_bench::refcache;
use nimbus_bench::scenes::{BenchScene, Lighting};
use nimbus_bench::BenchOptions;
use nimbus_core::{Dims, Params, Result, Value};
use nimbus_illumination::path::{PathMode, PathTracer};
use nimbus_illumination::LightModel;
use nimbus_registry::Registry;
use nimbus_render::RenderInput;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Training clouds: the procedural generator (not the simulated or imported benchmark clouds)
/// at another seed, thin to very dense, front- and back-lit.
fn training(width: u32) -> Result<Vec<BenchScene>> {
    let dims = Dims::new(64, 64, 32, 8.0)?;
    let mut out = Vec::new();
    for (kind, sigma, l) in [
        (SceneKind::Single, 4.0, Lighting::Front),
        (SceneKind::Single, 16.0, Lighting::Back),
        (SceneKind::Common, 16.0, Lighting::Front),
        (SceneKind::Common, 32.0, Lighting::Back),
        (SceneKind::Large, 4.0, Lighting::Back),
        (SceneKind::Large, 32.0, Lighting::Front),
        (SceneKind::Single, 32.0, Lighting::TopLeft),
    ] {
        let d = procedural_density(dims, kind, 0x7a1)?;
        let name = format!("train-{}-s{sigma}-{}", kind.name(), l.name());
        out.push(BenchScene::with_density(name, d, sigma, l, width));
    }
    // Added after the first validation run: the procedural clouds are all noise-eroded
    // clusters, so the set had no big smooth dense cloud. One ellipsoid, density 1 − d²,
    // filling most of the box, lit from each side.
    for l in [Lighting::Front, Lighting::Back] {
        let bbox = nimbus_bench::procedural::bench_bbox(dims);
        let mut data = vec![0.0f32; dims.cells()];
        for k in 0..dims.nz {
            for j in 0..dims.ny {
                for i in 0..dims.nx {
                    let q = glam::Vec3::new(
                        (i as f32 + 0.5) / dims.nx as f32 - 0.5,
                        (j as f32 + 0.5) / dims.ny as f32 - 0.5,
                        (k as f32 + 0.5) / dims.nz as f32 - 0.45,
                    ) / glam::Vec3::new(0.42, 0.36, 0.45);
                    data[dims.index(i, j, k)] = (1.0 - q.length_squared()).max(0.0);
                }
            }
        }
        let d = nimbus_density::DensityGrid::from_data(dims, bbox, data)?;
        out.push(BenchScene::with_density(format!("train-smooth-s16-{}", l.name()), d, 16.0, l, width));
    }
    Ok(out)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let set = args.first().map(String::as_str).unwrap_or("quick");
    let out = PathBuf::from(args.get(1).map(String::as_str).unwrap_or("bench-out"));
    let model = args.get(2).map(String::as_str).unwrap_or("octaves");
    let mut params = Params::new();
    let mut only: Vec<String> = Vec::new();
    let mut refs_only = false;
    for kv in args.iter().skip(3) {
        let (k, v) = kv.split_once('=').expect("k=v");
        if k == "only" {
            only = v.split(',').filter(|p| !p.is_empty()).map(String::from).collect();
            continue;
        }
        if k == "refs" {
            refs_only = v == "true";
            continue;
        }
        let val = match v.parse::<f64>() {
            Ok(f) if !matches!(k, "sky_dirs") && v.contains('.') => Value::Float(f),
            Ok(_) if matches!(k, "octaves" | "levels" | "iterations" | "coarse" | "ha") => {
                Value::Int(v.parse().unwrap())
            }
            _ if v == "true" || v == "false" => Value::Bool(v == "true"),
            _ => Value::Text(v.into()),
        };
        params.insert(k, val);
    }
    let reg = Registry::builtin();
    if set == "time" {
        return time_models(&reg, &params);
    }
    if set == "profile" {
        // Repeated escape updates at 128³ for a profiler.
        let scene =
            nimbus_illumination::light::bench::blob_scene(128, 6, 0.15, 7, glam::Vec3::new(-0.4, 0.5, 0.77))?;
        let mut cache = nimbus_illumination::light::LightCache::new(reg.lights.create(model, &params)?);
        for v in 0..40u64 {
            cache.update(&scene, v + 1)?;
        }
        use nimbus_illumination::light::escape;
        let t = std::time::Instant::now();
        let mut c = None;
        for _ in 0..10 {
            c = Some(escape::coarse_scene(&scene, 2)?);
        }
        println!("coarse_scene {:.2} ms", t.elapsed().as_secs_f64() * 100.0);
        let c = c.unwrap();
        let mut dv = Vec::new();
        let t = std::time::Instant::now();
        for _ in 0..10 {
            escape::axis_depths(&c, &mut dv)?;
        }
        println!("axis_depths coarse {:.2} ms", t.elapsed().as_secs_f64() * 100.0);
        return Ok(());
    }
    let (list, rs) = match set {
        "train" => (training(128)?, RefSettings { width: 64, spp: 512 }),
        "full" => {
            let o = BenchOptions { full: true, ..Default::default() };
            (scenes(&o, 256)?, RefSettings { width: 128, spp: 2048 })
        }
        _ => (scenes(&BenchOptions::default(), 128)?, RefSettings { width: 64, spp: 1024 }),
    };
    let list: Vec<BenchScene> = list
        .into_iter()
        .filter(|s| only.is_empty() || only.iter().any(|p| s.name.contains(p.as_str())))
        .collect();
    let light: Arc<dyn LightModel> = reg.lights.create(model, &params)?;
    let renderer = reg.renderers.create("raster", &nimbus_render::preset("raster", "default")?)?;
    let tm = nimbus_output::ToneMap::default();
    let (mut s2, mut n) = (0.0, 0.0);
    for scene in &list {
        let vs = scene.volume_scene(&reg.phases)?;
        let r = reference(scene, &vs, rs, &out.join("ref-cache"))?;
        if refs_only {
            println!("{:<34} reference cached", scene.name);
            continue;
        }
        let t0 = std::time::Instant::now();
        let lv = light.compute(&vs)?;
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let img = renderer.render(&RenderInput::new(&vs, Some(&lv), &scene.camera))?;
        let small = downsample(&img, img.width / r.image.width)?;
        let m = nimbus_output::compare(&small, &r.image, 0.02, 8, &tm)?;
        let mask = nimbus_output::Mask::from_alpha(&r.image, 0.02);
        println!(
            "{:<34} rmse {:6.2} %  bias {:+7.2} %  noise {:4.2} %  light {:7.1} ms",
            scene.name,
            m.rel_rmse * 100.0,
            m.bias * 100.0,
            r.rel_noise(&mask.on) * 100.0,
            ms
        );
        if let Ok(dir) = std::env::var("ACCURACY_NPY") {
            // Model and reference images, linear RGBA (H, W, 4), for offline analysis.
            for (tag, im) in [("model", &small), ("ref", &r.image)] {
                let flat: Vec<f32> = im.data.iter().flatten().copied().collect();
                let path = Path::new(&dir).join(format!("{}_{tag}.npy", scene.name));
                nimbus_core::npy::write_f32(&path, &[im.height as usize, im.width as usize, 4], &flat)?;
            }
        }
        if let Ok(dir) = std::env::var("ACCURACY_PNG") {
            // Model | reference | signed relative error (red: too bright, blue: too dark).
            let (w, h) = (small.width, small.height);
            let mut strip = nimbus_core::Image::new(3 * w, h);
            for y in 0..h {
                for x in 0..w {
                    let (a, b) = (small.get(x, y), r.image.get(x, y));
                    strip.set(x, y, a);
                    strip.set(x + w, y, b);
                    let (la, lb) = ((a[0] + a[1] + a[2]) / 3.0, (b[0] + b[1] + b[2]) / 3.0);
                    let e = if lb > 1e-3 { ((la - lb) / lb).clamp(-1.0, 1.0) } else { 0.0 };
                    strip.set(x + 2 * w, y, [e.max(0.0), 0.0, (-e).max(0.0), 1.0]);
                }
            }
            let path = Path::new(&dir).join(format!("{}.png", scene.name));
            nimbus_output::write_png(&path, &strip, &tm, false)?;
        }
        s2 += m.rel_rmse * m.rel_rmse;
        n += 1.0;
    }
    println!("{set} {model} {params:?}: rms of rmse {:.2} %", (s2 / n).sqrt() * 100.0);
    Ok(())
}

/// The path-traced reference, cached exactly as `bench pareto` caches it.
fn reference(
    scene: &BenchScene,
    vs: &nimbus_illumination::VolumeScene,
    s: RefSettings,
    cache: &Path,
) -> Result<refcache::Reference> {
    let small = scene.at_resolution(s.width, s.width);
    let settings = format!("path full {}x{} spp={} seed=7ef0", s.width, s.width, s.spp);
    let key = refcache::key(small.content_hash(), &settings);
    refcache::load_or_compute(cache, &key, &scene.name, || {
        eprintln!("{}: path tracing the reference ...", scene.name);
        let pt = PathTracer { spp: s.spp, seed: 0x7ef0, mode: PathMode::Full, max_depth: None };
        let r = pt.render(vs, &small.camera)?;
        Ok((r.image, r.stderr, s.spp))
    })
}

/// Median light-pass ms (recomputing into the previous buffers, as a frame loop does) of the
/// default `mfs`, `octaves` and `escape`, with and without their sky term, and `escape` with
/// the given parameters (if any), on the light benchmark's blob scene at 64³ and 128³, in one
/// run so the ratios compare.
fn time_models(reg: &Registry, given: &Params) -> Result<()> {
    use nimbus_illumination::light::bench::blob_scene;
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average {}", load.split_whitespace().next().unwrap_or("?"));
    for n in [64usize, 128] {
        let scene = blob_scene(n, 6, 0.15, 7, glam::Vec3::new(-0.4, 0.5, 0.77))?;
        for (name, kv) in [
            ("mfs", vec![("sky", "none")]),
            ("mfs", vec![]),
            ("octaves", vec![]),
            ("escape", vec![("sky", "none"), ("octaves", "1")]),
            ("escape", vec![("sky", "none"), ("octaves", "2")]),
            ("escape", vec![("sky", "none")]),
            ("escape", vec![]),
        ] {
            let mut p = Params::new();
            for (k, v) in &kv {
                p.insert(k, Value::Text(v.to_string()));
            }
            time_one(reg, n, &scene, name, &format!("{kv:?}"), &p)?;
        }
        if !given.0.is_empty() {
            time_one(reg, n, &scene, "escape", &format!("{given:?}"), given)?;
        }
    }
    Ok(())
}

/// One row of [`time_models`].
fn time_one(
    reg: &Registry,
    n: usize,
    scene: &nimbus_illumination::VolumeScene,
    name: &str,
    label: &str,
    p: &Params,
) -> Result<()> {
    use nimbus_illumination::light::LightCache;
    let mut cache = LightCache::new(reg.lights.create(name, p)?);
    let mut times = Vec::new();
    cache.update(scene, 1000)?;
    let cpu0 = cpu_seconds();
    for v in 0..9u64 {
        let t0 = std::time::Instant::now();
        cache.update(scene, v + 1)?;
        if v > 0 {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    let cpu = (cpu_seconds() - cpu0) * 1e3 / 9.0;
    times.sort_by(f64::total_cmp);
    println!(
        "{n:>4}³ {name:<8} {label:<34} median {:8.2} ms wall, {cpu:8.2} ms CPU (both threads)",
        times[times.len() / 2]
    );
    Ok(())
}

/// CPU seconds of this process ([`nimbus_core::cputime`]).
fn cpu_seconds() -> f64 {
    nimbus_core::cputime::process_cpu_seconds().unwrap_or(0.0)
}
