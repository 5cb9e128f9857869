//! Timing: warm-up, repetitions until a count and a time budget are met, then the median and its
//! spread. Medians, because a shared 2-core machine produces outliers in one direction only.

use std::time::{Duration, Instant};

/// How long and how often to measure one thing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimingPlan {
    /// Untimed runs first (caches, page faults, lazily built tables).
    pub warmup: usize,
    /// Timed runs at least.
    pub min_reps: usize,
    /// Timed runs at most.
    pub max_reps: usize,
    /// Keep repeating (up to `max_reps`) until this much time was measured.
    pub min_time: Duration,
}

impl TimingPlan {
    /// A few runs: for slow things (whole frames at 256³, path tracing).
    pub const fn quick() -> TimingPlan {
        TimingPlan { warmup: 1, min_reps: 3, max_reps: 15, min_time: Duration::from_millis(150) }
    }

    /// The default: enough runs for a stable median of millisecond-scale work.
    pub const fn standard() -> TimingPlan {
        TimingPlan { warmup: 2, min_reps: 7, max_reps: 200, min_time: Duration::from_millis(400) }
    }

    /// Longer, for the full modes.
    pub const fn thorough() -> TimingPlan {
        TimingPlan { warmup: 3, min_reps: 15, max_reps: 1000, min_time: Duration::from_millis(1500) }
    }
}

/// Summary of repeated timings, in seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    pub reps: usize,
    pub median: f64,
    pub min: f64,
    pub max: f64,
    /// Median absolute deviation from the median, a robust spread.
    pub mad: f64,
}

impl Stats {
    /// Statistics of a non-empty list of durations in seconds.
    pub fn from_seconds(times: &[f64]) -> Stats {
        assert!(!times.is_empty(), "Stats of no samples");
        let mut t = times.to_vec();
        t.sort_by(f64::total_cmp);
        let median = median_sorted(&t);
        let mut dev: Vec<f64> = t.iter().map(|x| (x - median).abs()).collect();
        dev.sort_by(f64::total_cmp);
        Stats { reps: t.len(), median, min: t[0], max: t[t.len() - 1], mad: median_sorted(&dev) }
    }

    pub fn median_ms(&self) -> f64 {
        self.median * 1e3
    }

    /// Frames (or calls) per second at the median.
    pub fn per_second(&self) -> f64 {
        if self.median > 0.0 {
            1.0 / self.median
        } else {
            f64::INFINITY
        }
    }

    /// Spread relative to the median, e.g. 0.03 for ±3 %.
    pub fn rel_spread(&self) -> f64 {
        if self.median > 0.0 {
            self.mad / self.median
        } else {
            0.0
        }
    }

    /// "12.34 ms ±2%".
    pub fn describe(&self) -> String {
        format!("{} ±{:.0}%", fmt_duration(self.median), 100.0 * self.rel_spread())
    }
}

fn median_sorted(t: &[f64]) -> f64 {
    let n = t.len();
    if n % 2 == 1 {
        t[n / 2]
    } else {
        0.5 * (t[n / 2 - 1] + t[n / 2])
    }
}

/// Time `f` under `plan`. The closure's result goes through `black_box` so the work is kept.
pub fn measure<R>(plan: TimingPlan, mut f: impl FnMut() -> R) -> Stats {
    for _ in 0..plan.warmup {
        std::hint::black_box(f());
    }
    let min_reps = plan.min_reps.max(1);
    let max_reps = plan.max_reps.max(min_reps);
    let mut times = Vec::with_capacity(min_reps);
    let mut total = 0.0;
    while times.len() < min_reps || (times.len() < max_reps && total < plan.min_time.as_secs_f64()) {
        let t0 = Instant::now();
        std::hint::black_box(f());
        let dt = t0.elapsed().as_secs_f64();
        total += dt;
        times.push(dt);
    }
    Stats::from_seconds(&times)
}

/// CPU time consumed so far by every thread of this process, in seconds
/// ([`nimbus_core::cputime`]). None where that is unavailable. On a shared machine this, not
/// the wall clock, shows what the code costs; rayon's idle spinning is included, so it is an
/// upper bound.
pub fn process_cpu_seconds() -> Option<f64> {
    nimbus_core::cputime::process_cpu_seconds()
}

/// Time one run of `f`: its result, the wall seconds, and the CPU seconds of all threads (0 when
/// the CPU clock is unavailable).
pub fn time_once_cpu<R>(f: impl FnOnce() -> R) -> (R, f64, f64) {
    let c0 = process_cpu_seconds();
    let t0 = Instant::now();
    let r = f();
    let wall = t0.elapsed().as_secs_f64();
    let cpu = match (c0, process_cpu_seconds()) {
        (Some(a), Some(b)) => (b - a).max(0.0),
        _ => 0.0,
    };
    (r, wall, cpu)
}

/// Time one run of `f`, returning its result and the seconds it took.
pub fn time_once<R>(f: impl FnOnce() -> R) -> (R, f64) {
    let t0 = Instant::now();
    let r = f();
    (r, t0.elapsed().as_secs_f64())
}

/// A duration in seconds with a unit that keeps 3–4 significant digits.
pub fn fmt_duration(s: f64) -> String {
    if !s.is_finite() {
        return format!("{s}");
    }
    let a = s.abs();
    if a >= 1.0 {
        format!("{s:.2} s")
    } else if a >= 1e-3 {
        format!("{:.3} ms", s * 1e3)
    } else if a >= 1e-6 {
        format!("{:.2} µs", s * 1e6)
    } else {
        format!("{:.1} ns", s * 1e9)
    }
}

/// Frames per second of a frame time in seconds.
pub fn fps(seconds: f64) -> f64 {
    if seconds > 0.0 {
        1.0 / seconds
    } else {
        f64::INFINITY
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_spread_are_robust() {
        let s = Stats::from_seconds(&[3.0, 1.0, 2.0, 100.0, 2.0]);
        assert_eq!((s.reps, s.median, s.min, s.max), (5, 2.0, 1.0, 100.0));
        // deviations 1, 1, 0, 98, 0 → sorted 0 0 1 1 98 → 1
        assert_eq!(s.mad, 1.0);
        let e = Stats::from_seconds(&[1.0, 3.0]);
        assert_eq!(e.median, 2.0);
        assert_eq!(e.per_second(), 0.5);
    }

    #[test]
    fn measure_respects_the_plan() {
        let mut calls = 0;
        let plan = TimingPlan { warmup: 2, min_reps: 5, max_reps: 5, min_time: Duration::from_secs(10) };
        let s = measure(plan, || calls += 1);
        assert_eq!(calls, 7);
        assert_eq!(s.reps, 5);
        // A time budget stops at max_reps; a zero budget stops at min_reps.
        let plan = TimingPlan { warmup: 0, min_reps: 3, max_reps: 50, min_time: Duration::ZERO };
        assert_eq!(measure(plan, || ()).reps, 3);
        // An unmet budget repeats up to max_reps (no timing assumptions on a loaded machine).
        let plan = TimingPlan { warmup: 0, min_reps: 2, max_reps: 4, min_time: Duration::from_secs(3600) };
        let s = measure(plan, || std::thread::sleep(Duration::from_millis(1)));
        assert_eq!(s.reps, 4);
        assert!(s.min >= 0.001 && s.median >= s.min && s.max >= s.median);
    }

    #[test]
    fn cpu_time_counts_busy_work_not_sleep() {
        if process_cpu_seconds().is_none() {
            return; // no /proc (not Linux): nothing to check
        }
        // Process CPU time includes the other tests running in this process, so a sleep's CPU
        // can only be bounded loosely; busy work must count at least its own time.
        let (_, wall, _) = time_once_cpu(|| std::thread::sleep(Duration::from_millis(30)));
        assert!(wall >= 0.03, "sleep: wall {wall}");
        // A fixed amount of work (a 30 M-step dependent chain, ≈ 40 ms of one core), not a fixed
        // wall time: its CPU time does not shrink when a loaded machine starves the thread.
        let (x, _, cpu) = time_once_cpu(|| {
            let mut x = 0u64;
            for _ in 0..30_000_000 {
                x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(7));
            }
            x
        });
        std::hint::black_box(x);
        assert!(cpu >= 0.01, "busy loop counted {cpu} s of CPU");
    }

    #[test]
    fn durations_print_with_units() {
        assert_eq!(fmt_duration(1.5), "1.50 s");
        assert_eq!(fmt_duration(0.012345), "12.345 ms");
        assert_eq!(fmt_duration(2.5e-6), "2.50 µs");
        assert_eq!(fmt_duration(3e-9), "3.0 ns");
        assert_eq!(fps(0.004), 250.0);
    }
}
