//! `nimbus bench density`: full and incremental density rebuilds at 128³ and 256³ on 1 and 2
//! threads, printed beside the targets of issue 3. Medians over a few repetitions.
//!
//! Two fields. "blobs": a handful of ellipsoids filling about a tenth of the grid, each cell
//! inside cloudy with probability 0.7; "few" flips 16 cells, "step" flips 0.1 % of the cloud
//! cells near cloud surfaces. "automaton": the real automaton (fan2014, default forcing) after
//! 30 steps from its seeded start; "step" is its next step.
//!
//! Then the per-frame temporal blend of two blob steps (the second with 1 % of its cloud cells
//! flipped): the allocating `blend` + `Occupancy::blend` beside `blend_into` reusing its output.

use crate::{blend, blend_into, DensityBuilder, DensityGrid, KernelSpec, Occupancy, Source};
use nimbus_automaton::{Automaton, RuleSpec, StepForcing};
use nimbus_core::rng::{hash4, SplitMix64};
use nimbus_core::{Bbox, BitGrid, Dims, Error, Result};
use std::time::Instant;

/// A cloud-like test field: `n_clouds` ellipsoids, cells inside set with probability 0.7.
pub fn cloud_field(d: Dims, seed: u64) -> BitGrid {
    let mut r = SplitMix64::stream(seed, 0, 0, 0);
    let n = 6;
    let blobs: Vec<([f32; 3], [f32; 3])> = (0..n)
        .map(|_| {
            let c = [r.next_f32() * 0.6 + 0.2, r.next_f32() * 0.6 + 0.2, r.next_f32() * 0.3 + 0.35];
            let s = [r.next_f32() * 0.12 + 0.12, r.next_f32() * 0.12 + 0.12, r.next_f32() * 0.06 + 0.08];
            (c, s)
        })
        .collect();
    let mut g = BitGrid::zeros(d);
    for k in 0..d.nz {
        for j in 0..d.ny {
            for i in 0..d.nx {
                let p = [
                    (i as f32 + 0.5) / d.nx as f32,
                    (j as f32 + 0.5) / d.ny as f32,
                    (k as f32 + 0.5) / d.nz as f32,
                ];
                let inside = blobs
                    .iter()
                    .any(|(c, s)| (0..3).map(|a| ((p[a] - c[a]) / s[a]).powi(2)).sum::<f32>() < 1.0);
                if inside && hash4(seed, i as u64, j as u64, k as u64) % 10 < 7 {
                    g.set(i, j, k, true);
                }
            }
        }
    }
    g
}

/// Flip `count` cells chosen among cloud cells and their neighbours (a surface-biased step).
pub fn perturb(g: &mut BitGrid, count: usize, seed: u64) {
    let d = g.dims();
    let mut r = SplitMix64::stream(seed, 1, 0, 0);
    let mut done = 0;
    let mut tries = 0;
    while done < count && tries < count * 1000 {
        tries += 1;
        let (i, j, k) = (
            (r.next_u64() % d.nx as u64) as usize,
            (r.next_u64() % d.ny as u64) as usize,
            (r.next_u64() % d.nz as u64) as usize,
        );
        let near = g.get(i, j, k) || (i + 1 < d.nx && g.get(i + 1, j, k)) || (i > 0 && g.get(i - 1, j, k));
        if near {
            let v = g.get(i, j, k);
            g.set(i, j, k, !v);
            done += 1;
        }
    }
}

/// CPU time of all threads of this process so far, in ms (Linux `/proc/self/task/*/schedstat`),
/// so figures on a shared, busy machine can be told apart from waiting for a core.
pub fn cpu_ms() -> Option<f64> {
    let mut ns = 0u64;
    for t in std::fs::read_dir("/proc/self/task").ok()? {
        let text = std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok()?;
        ns += text.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns as f64 * 1e-6)
}

/// (median, minimum) of timings; the minimum shows the cost without preemption on a busy machine.
fn median(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    (v[v.len() / 2], v[0])
}

/// Time full and incremental rebuilds; prints a table of medians (ms) against the targets.
pub fn run_bench(
    sizes: &[usize],
    threads: &[usize],
    kernel: &KernelSpec,
    brick: usize,
    reps: usize,
) -> Result<()> {
    let reps = reps.max(1);
    println!(
        "density bench: kernel {} (r = {}), {}³ bricks, median of {reps}",
        kernel.name, kernel.radius, brick
    );
    println!("(wall ms, median / min; target beside; cpu = CPU ms of a full rebuild, all threads)");
    println!(
        "{:>6} {:>9} {:>3} {:>18} {:>8} {:>6} {:>16} {:>18} {:>6} {:>9} {:>9}",
        "grid",
        "field",
        "thr",
        "full",
        "cpu",
        "target",
        "few bricks",
        "step",
        "target",
        "occupied",
        "coverage"
    );
    for &n in sizes {
        let d = Dims::new(n, n, n, 4.0)?;
        let blobs = cloud_field(d, 7);
        let mut auto = Automaton::new(&RuleSpec::fan2014(), d, 7)?;
        auto.forcing = StepForcing::default_for(d);
        for _ in 0..30 {
            auto.step()?;
        }
        let before = auto.state.cld.clone();
        auto.step()?;
        let after = auto.state.cld.clone();
        for (field, base, next) in [("blobs", &blobs, None), ("automaton", &before, Some(&after))] {
            for &t in threads {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(t)
                    .build()
                    .map_err(|e| Error::new(format!("cannot start {t} threads: {e}")))?;
                let r = pool.install(|| time_field(d, kernel, brick, reps, base, next))?;
                let target_full = if n >= 256 {
                    "3"
                } else if n >= 128 {
                    "0.5"
                } else {
                    "-"
                };
                let target_inc = if n >= 256 { "1" } else { "-" };
                let mm = |(a, b): (f64, f64)| format!("{a:.3} / {b:.3}");
                println!(
                    "{:>5}³ {:>9} {:>3} {:>18} {:>8} {:>6} {:>16} {:>18} {:>6} {:>8.1}% {:>8.1}%",
                    n,
                    field,
                    t,
                    mm(r.full),
                    // schedstat is updated at scheduler ticks: below ~1 ms it says little.
                    r.full_cpu.map_or("-".to_string(), |c| if c < 1.0 {
                        "<1".to_string()
                    } else {
                        format!("{c:.1}")
                    }),
                    target_full,
                    r.few.map_or("-".to_string(), mm),
                    mm(r.step),
                    target_inc,
                    100.0 * r.occupied,
                    100.0 * base.count_ones() as f64 / d.cells() as f64
                );
            }
        }
    }
    println!();
    println!(
        "per-frame blend of two blob steps, 4³ bricks, alpha 0.37 (wall ms, median / min; cpu = CPU ms)"
    );
    println!(
        "{:>6} {:>3} {:>26} {:>8} {:>18} {:>8} {:>9}",
        "grid", "thr", "blend + Occupancy::blend", "cpu", "blend_into", "cpu", "occupied"
    );
    for &n in sizes {
        let d = Dims::new(n, n, n, 4.0)?;
        let a = cloud_field(d, 7);
        let mut b = a.clone();
        perturb(&mut b, (a.count_ones() / 100) as usize, 11);
        let build = |g: &BitGrid| -> Result<DensityBuilder> {
            let mut bld = DensityBuilder::new(kernel.clone(), d, Bbox::unit_cells(d), 4)?;
            bld.rebuild(&Source::new(g))?;
            Ok(bld)
        };
        let (ba, bb) = (build(&a)?, build(&b)?);
        let (ga, gb, oa, ob) = (ba.grid(), bb.grid(), ba.occupancy(), bb.occupancy());
        for &t in threads {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .map_err(|e| Error::new(format!("cannot start {t} threads: {e}")))?;
            let (fresh, into) = pool.install(|| -> Result<_> {
                let fresh = time_reps(reps, || {
                    let g = blend(ga, gb, 0.37)?;
                    let o = Occupancy::blend(oa, ob, 0.37)?;
                    std::hint::black_box((g, o));
                    Ok(())
                })?;
                let mut out = DensityGrid::zeros(d, ga.bbox)?;
                let mut out_occ = Occupancy::build(&out, 4);
                // Alternate alphas so every call writes (the first call's setup is not timed).
                blend_into(ga, gb, oa, ob, 0.5, &mut out, &mut out_occ)?;
                let into = time_reps(reps, || blend_into(ga, gb, oa, ob, 0.37, &mut out, &mut out_occ))?;
                Ok((fresh, into))
            })?;
            let mm = |(a, b): (f64, f64)| format!("{a:.3} / {b:.3}");
            // schedstat is updated at scheduler ticks: below ~1 ms it says little.
            let cpu = |c: Option<f64>| {
                c.map_or("-".to_string(), |c| if c < 1.0 { "<1".to_string() } else { format!("{c:.1}") })
            };
            println!(
                "{:>5}³ {:>3} {:>26} {:>8} {:>18} {:>8} {:>8.1}%",
                n,
                t,
                mm(fresh.0),
                cpu(fresh.1),
                mm(into.0),
                cpu(into.1),
                100.0 * oa.occupied().max(ob.occupied()) as f64 / oa.max.len() as f64
            );
        }
    }
    Ok(())
}

/// (median, min) wall ms and median CPU ms of `reps` calls of `f`.
fn time_reps(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<((f64, f64), Option<f64>)> {
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    for _ in 0..reps {
        let c0 = cpu_ms();
        let t0 = Instant::now();
        f()?;
        wall.push(t0.elapsed().as_secs_f64() * 1e3);
        if let (Some(a), Some(z)) = (c0, cpu_ms()) {
            cpu.push(z - a);
        }
    }
    Ok((median(wall), (!cpu.is_empty()).then(|| median(cpu).0)))
}

struct Timing {
    full: (f64, f64),
    /// Median CPU time of a full rebuild, all threads together.
    full_cpu: Option<f64>,
    few: Option<(f64, f64)>,
    step: (f64, f64),
    occupied: f64,
}

fn time_field(
    d: Dims,
    kernel: &KernelSpec,
    brick: usize,
    reps: usize,
    base: &BitGrid,
    next: Option<&BitGrid>,
) -> Result<Timing> {
    let mut b = DensityBuilder::new(kernel.clone(), d, Bbox::unit_cells(d), brick)?;
    b.rebuild(&Source::new(base))?;
    let mut full = Vec::new();
    let mut cpu = Vec::new();
    for _ in 0..reps {
        let c0 = cpu_ms();
        let t0 = Instant::now();
        b.rebuild(&Source::new(base))?;
        full.push(t0.elapsed().as_secs_f64() * 1e3);
        if let (Some(a), Some(z)) = (c0, cpu_ms()) {
            cpu.push(z - a);
        }
    }
    let full_cpu = (!cpu.is_empty()).then(|| median(cpu).0);
    let occupied = b.occupancy().occupied() as f64 / b.occupancy().max.len() as f64;
    let time_update = |b: &mut DensityBuilder, g: &BitGrid| -> Result<f64> {
        b.rebuild(&Source::new(base))?;
        let t0 = Instant::now();
        b.update(&Source::new(g))?;
        Ok(t0.elapsed().as_secs_f64() * 1e3)
    };
    let (few, step) = match next {
        // A real automaton step.
        Some(g) => (None, median((0..reps).map(|_| time_update(&mut b, g)).collect::<Result<_>>()?)),
        None => {
            let flips = ((base.count_ones() as f64) * 0.001) as usize;
            let mut few = Vec::new();
            let mut step = Vec::new();
            for r in 0..reps as u64 {
                let mut g = base.clone();
                perturb(&mut g, 16, 1000 + r);
                few.push(time_update(&mut b, &g)?);
                let mut g = base.clone();
                perturb(&mut g, flips, 2000 + r);
                step.push(time_update(&mut b, &g)?);
            }
            (Some(median(few)), median(step))
        }
    };
    Ok(Timing { full: median(full), full_cpu, few, step, occupied })
}
