//! `nimbus bench light`: the light pass per update for every model on a typical cloud scene
//! (ellipsoidal blobs filling ≈ 15 % of the grid), 1 and 2 threads, medians beside targets.

use super::{light_entries, LightCache, LightModel};
use crate::{Medium, PhaseFunction, Sky, Sun, VolumeScene};
use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Dims, Error, Params, Result, Value};
use nimbus_density::{DensityGrid, Occupancy};
use std::sync::Arc;
use std::time::Instant;

/// Henyey-Greenstein, for the benchmark scene only (the plug-ins live in `plugins/phase`).
#[derive(Debug)]
pub struct BenchHg(pub f32);

impl PhaseFunction for BenchHg {
    fn name(&self) -> &str {
        "henyey-greenstein"
    }
    fn eval(&self, c: f32) -> f32 {
        let g = self.0;
        let d = 1.0 + g * g - 2.0 * g * c;
        (1.0 - g * g) / (4.0 * std::f32::consts::PI * d * d.sqrt())
    }
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        let g = self.0;
        let c = if g.abs() < 1e-3 {
            1.0 - 2.0 * u
        } else {
            let s = (1.0 - g * g) / (1.0 + g - 2.0 * g * u);
            ((1.0 + g * g - s * s) / (2.0 * g)).clamp(-1.0, 1.0)
        };
        (c, self.eval(c))
    }
    fn mean_cosine(&self) -> f32 {
        self.0
    }
}

/// A cloud scene of `n`³ cells over the unit cube: `blobs` ellipsoids with a smooth
/// (1 − d²)² profile, placed by `seed`, scaled so about `fill` of the cells hold cloud.
pub fn blob_scene(n: usize, blobs: usize, fill: f64, seed: u64, sun_dir: Vec3) -> Result<VolumeScene> {
    let dims = Dims::new(n, n, n, 8.0)?;
    let bbox = Bbox::new(Vec3::ZERO, Vec3::ONE)?;
    let mut rng = SplitMix64::stream(seed, 0x11647, 0, 0);
    let mut shapes = Vec::new();
    for _ in 0..blobs {
        let c =
            Vec3::new(0.2 + 0.6 * rng.next_f32(), 0.2 + 0.6 * rng.next_f32(), 0.3 + 0.35 * rng.next_f32());
        let r = Vec3::new(0.7 + 0.6 * rng.next_f32(), 0.7 + 0.6 * rng.next_f32(), 0.4 + 0.3 * rng.next_f32());
        shapes.push((c, r));
    }
    // Blob volume fraction of the unit cube for a common radius scale s: Σ 4/3 π r³ s³.
    let unit: f64 =
        shapes.iter().map(|(_, r)| 4.0 / 3.0 * std::f64::consts::PI * (r.x * r.y * r.z) as f64).sum();
    let s = (fill / unit).cbrt() as f32;
    let mut data = vec![0.0f32; dims.cells()];
    let h = 1.0 / n as f32;
    for (c, r) in &shapes {
        let r = *r * s;
        let lo = ((*c - r) / h).floor().max(Vec3::ZERO);
        let hi = ((*c + r) / h).ceil().min(Vec3::splat(n as f32));
        for k in lo.z as usize..hi.z as usize {
            for j in lo.y as usize..hi.y as usize {
                for i in lo.x as usize..hi.x as usize {
                    let p = (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * h;
                    let d2 = ((p - *c) / r).length_squared();
                    if d2 < 1.0 {
                        let v = &mut data[dims.index(i, j, k)];
                        *v = (*v + (1.0 - d2) * (1.0 - d2)).min(1.0);
                    }
                }
            }
        }
    }
    let density = Arc::new(DensityGrid::from_data(dims, bbox, data)?);
    let occupancy = Arc::new(Occupancy::build(&density, 8));
    Ok(VolumeScene {
        density,
        occupancy,
        medium: Medium::new(60.0, 0.95)?,
        phase: Arc::new(BenchHg(0.5)),
        sun: Sun::new(sun_dir, 1.0)?,
        sky: Sky::new(0.1)?,
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// CPU time of every thread of this process so far, in ms ([`nimbus_core::cputime`]; 0 where
/// unavailable). On a shared machine this, unlike wall time, does not count time the threads
/// spent descheduled.
pub fn process_cpu_ms() -> f64 {
    nimbus_core::cputime::process_cpu_seconds().map_or(0.0, |s| s * 1e3)
}

/// Median wall and CPU milliseconds of `f`, with fewer repetitions for slow work.
fn time_ms(mut f: impl FnMut() -> Result<()>) -> Result<(f64, f64)> {
    let t = Instant::now();
    let c = process_cpu_ms();
    f()?;
    let first = t.elapsed().as_secs_f64() * 1e3;
    if first > 1000.0 {
        return Ok((first, process_cpu_ms() - c));
    }
    let reps = if first > 300.0 {
        1
    } else if first > 30.0 {
        3
    } else {
        9
    };
    let (mut w, mut cpu) = (Vec::new(), Vec::new());
    for _ in 0..reps {
        let t = Instant::now();
        let c = process_cpu_ms();
        f()?;
        w.push(t.elapsed().as_secs_f64() * 1e3);
        cpu.push(process_cpu_ms() - c);
    }
    Ok((median(w), median(cpu)))
}

/// The models and configurations benchmarked: (label, plug-in, parameters).
type Config = (&'static str, &'static str, Vec<(&'static str, &'static str)>);

fn configs() -> Vec<Config> {
    vec![
        ("single exact, no sky", "single", vec![("sky", "none")]),
        ("single lattice, no sky", "single", vec![("integrator", "lattice"), ("sky", "none")]),
        ("single sweep, no sky", "single", vec![("integrator", "sweep"), ("sky", "none")]),
        ("mfs harris, no sky", "mfs", vec![("form", "harris"), ("sky", "none")]),
        ("single exact + sky(14)", "single", vec![]),
        ("mfs, no sky", "mfs", vec![("sky", "none")]),
        ("mfs (default: sky(6))", "mfs", vec![]),
        ("mfs + sky(14)", "mfs", vec![("sky_dirs", "14")]),
        ("octaves(4) + sky(14)", "octaves", vec![]),
    ]
}

fn target(label: &str, n: usize) -> &'static str {
    match (label, n) {
        ("mfs, no sky", 128) => "<= 1 ms",
        ("mfs, no sky", 256) => "<= 4 ms",
        _ => "-",
    }
}

/// Print the light benchmark table. `sizes` are grid edges (e.g. 128, 256).
pub fn run_bench_sizes(sizes: &[usize], threads: &[usize]) -> Result<()> {
    run_bench_filtered(sizes, threads, None)
}

/// [`run_bench_sizes`] for only the configurations whose label contains `filter`.
pub fn run_bench_filtered(sizes: &[usize], threads: &[usize], filter: Option<&str>) -> Result<()> {
    let entries = light_entries();
    let cat = nimbus_core::Catalog::new(nimbus_core::PluginKind::LightModel, entries);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("light pass per update, blob scene (~15 % cloud), sun (-0.4, 0.5, 0.77), median ms");
    println!("(machine load average at start: {})", load.split_whitespace().next().unwrap_or("?"));
    println!("(ms: wall-clock median; CPU ms: summed over all threads, median)");
    println!("{:<24} {:>5} {:>8} {:>10} {:>10} {:>10}", "model", "grid", "threads", "ms", "CPU ms", "target");
    // One pool per thread count for the whole run: a pool built per configuration starts with
    // cold workers while the last one's are still winding down.
    let pools = threads
        .iter()
        .map(|&t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .map_err(|e| Error::new(format!("cannot start {t} threads: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    for &n in sizes {
        let scene = blob_scene(n, 6, 0.15, 7, Vec3::new(-0.4, 0.5, 0.77))?;
        let occ = scene.occupancy.max.iter().filter(|m| **m > 0.0).count() as f64
            / scene.occupancy.max.len() as f64;
        let cloud =
            scene.density.data.iter().filter(|v| **v > 0.0).count() as f64 / scene.density.data.len() as f64;
        println!(
            "  {n}³: {:.1} % of cells hold cloud, {:.1} % of 8³ bricks occupied",
            100.0 * cloud,
            100.0 * occ
        );
        for (label, name, kv) in configs() {
            if filter.is_some_and(|f| !label.contains(f)) {
                continue;
            }
            let mut p = Params::new();
            for (k, v) in kv {
                p.insert(k, Value::Text(v.into()));
            }
            let model: Arc<dyn LightModel> = cat.create(name, &p)?;
            if n >= 256 && label.starts_with("single exact") {
                continue; // O(cells · path): seconds at 256³; keeps the run short
            }
            for (&t, pool) in threads.iter().zip(&pools) {
                // Per update: a new density version each time, the cache recomputing into the
                // previous buffers (as a frame loop would).
                let mut cache = LightCache::new(model.clone());
                let mut version = 0;
                let (ms, cpu) = pool.install(|| {
                    time_ms(|| {
                        version += 1;
                        cache.update(&scene, version).map(|_| ())
                    })
                })?;
                println!("{label:<24} {n:>5} {t:>8} {ms:>10.3} {cpu:>10.3} {:>10}", target(label, n));
            }
        }
        // A cached update with nothing changed.
        let mut cache = LightCache::new(cat.create("mfs", &Params::new())?);
        cache.update(&scene, 1)?;
        let reps = 100_000;
        let t = Instant::now();
        for _ in 0..reps {
            std::hint::black_box(cache.update(&scene, 1)?);
        }
        let ns = t.elapsed().as_secs_f64() * 1e9 / reps as f64;
        println!("{:<24} {n:>5} {:>8} {:>10.6} {:>10} {:>10}", "cached, no change", 1, ns * 1e-6, "", "~0");
        let t = Instant::now();
        std::hint::black_box(super::density_fingerprint(&scene.density));
        println!(
            "{:<24} {n:>5} {:>8} {:>10.3} {:>10} {:>10}",
            "density fingerprint",
            1,
            t.elapsed().as_secs_f64() * 1e3,
            "",
            "-"
        );
    }
    Ok(())
}

/// The light benchmark at 128³ and 256³, 1 and 2 threads.
pub fn run_bench() -> Result<()> {
    run_bench_sizes(&[128, 256], &[1, 2])
}
