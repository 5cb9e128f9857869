//! `nimbus bench density`: full and incremental density rebuilds at 128³ and 256³ on 1 and 2
//! threads, printed beside the targets of issue 3. Medians over a few repetitions.
//!
//! The field is cloud-like rather than random: a handful of ellipsoids filling about a sixth of
//! the grid, each cell inside cloudy with probability 0.7 (the automaton's clouds are ragged
//! blobs, not solid). "Few bricks" flips 16 cells; "step" flips 0.1 % of the cloud cells near
//! cloud surfaces, about what one automaton step of growth and extinction changes.

use crate::{DensityBuilder, KernelSpec, Source};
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

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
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
    println!(
        "{:>6} {:>3} {:>10} {:>8} {:>10} {:>8} {:>10} {:>8} {:>9}",
        "grid", "thr", "full ms", "target", "few ms", "target", "step ms", "target", "occupied"
    );
    for &n in sizes {
        let d = Dims::new(n, n, n, 4.0)?;
        let base = cloud_field(d, 7);
        let cells = base.count_ones();
        let step_flips = ((cells as f64) * 0.001) as usize;
        for &t in threads {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .map_err(|e| Error::new(format!("cannot start {t} threads: {e}")))?;
            let (full, few, step, occ) = pool.install(|| -> Result<(f64, f64, f64, usize)> {
                let mut b = DensityBuilder::new(kernel.clone(), d, Bbox::unit_cells(d), brick)?;
                b.rebuild(&Source::new(&base))?;
                let mut full = Vec::new();
                for _ in 0..reps {
                    let t0 = Instant::now();
                    b.rebuild(&Source::new(&base))?;
                    full.push(t0.elapsed().as_secs_f64() * 1e3);
                }
                let occ = b.occupancy().occupied();
                let mut time_updates = |flips: usize, salt: u64| -> Result<f64> {
                    let mut v = Vec::new();
                    let mut g = base.clone();
                    for r in 0..reps {
                        perturb(&mut g, flips, salt * 1000 + r as u64);
                        let t0 = Instant::now();
                        b.update(&Source::new(&g))?;
                        v.push(t0.elapsed().as_secs_f64() * 1e3);
                    }
                    Ok(median(v))
                };
                let few = time_updates(16, 1)?;
                let step = time_updates(step_flips, 2)?;
                Ok((median(full), few, step, occ))
            })?;
            let target_full = if n >= 256 {
                "3"
            } else if n >= 128 {
                "0.5"
            } else {
                "-"
            };
            let target_inc = if n >= 256 { "1" } else { "-" };
            let nb = b_count(d, brick);
            println!(
                "{:>5}³ {:>3} {:>10.3} {:>8} {:>10.3} {:>8} {:>10.3} {:>8} {:>8.1}%",
                n,
                t,
                full,
                target_full,
                few,
                target_inc,
                step,
                target_inc,
                100.0 * occ as f64 / nb as f64
            );
        }
    }
    Ok(())
}

fn b_count(d: Dims, brick: usize) -> usize {
    d.nx.div_ceil(brick) * d.ny.div_ceil(brick) * d.nz.div_ceil(brick)
}
