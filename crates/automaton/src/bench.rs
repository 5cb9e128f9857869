//! Speed of the packed step against the byte-per-cell reference (`nimbus bench automaton`).
//! Prints medians; targets from issue 2 are shown beside the figures, never asserted.

use crate::forcing::Fields;
use crate::reference::{self, RefForcing, RefState};
use crate::{Automaton, RuleSpec, StepForcing};
use nimbus_core::{Dims, Error, Result};
use std::io::Write;
use std::time::Instant;

/// What a benchmark row runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Rules 1–3 only (eq. 6, no extinction).
    Rules,
    /// Rules 1–3 + extinction (eqs. 6, 7, 8; T_ext = 1).
    RulesExt,
    /// Rules + extinction + Dobashi 2000 stochastic terms (the default forcing).
    Full,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Rules => "rules",
            Mode::RulesExt => "rules+ext",
            Mode::Full => "full",
        }
    }
    fn rule(self) -> RuleSpec {
        let mut r = RuleSpec::fan2014();
        if self == Mode::Rules {
            r.ext_offsets.clear();
        }
        r
    }
    fn forcing(self, d: Dims) -> StepForcing {
        if self == Mode::Full {
            StepForcing::default_for(d)
        } else {
            StepForcing::none()
        }
    }
}

fn target(n: usize, m: Mode) -> &'static str {
    match (n, m) {
        (256, Mode::RulesExt) => "<= 0.5 ms",
        (256, Mode::Full) => "<= 1 ms",
        (128, Mode::Full) => ">= 10000 steps/s",
        _ => "",
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Median seconds per packed step over `batches` batches of about `batch_s` seconds each.
fn time_packed(a: &mut Automaton, batch_s: f64, batches: usize) -> Result<f64> {
    // Warm-up, and steps per batch.
    let t = Instant::now();
    let mut n = 0u64;
    while n < 3 || t.elapsed().as_secs_f64() < batch_s * 0.5 {
        a.step()?;
        n += 1;
    }
    let per = t.elapsed().as_secs_f64() / n as f64;
    let m = ((batch_s / per) as u64).max(1);
    let mut v = Vec::new();
    for _ in 0..batches {
        let t = Instant::now();
        for _ in 0..m {
            a.step()?;
        }
        v.push(t.elapsed().as_secs_f64() / m as f64);
    }
    Ok(median(v))
}

/// Median seconds per reference step (a few steps only: it is slow).
fn time_reference(rule: &RuleSpec, a: &Automaton, f: &StepForcing, steps: usize) -> Result<f64> {
    let fields = if f.is_stochastic() {
        Some(Fields::build(a.state.dims, &f.sources, f.background_ext)?)
    } else {
        None
    };
    let mut s = RefState::from_state(&a.state);
    let mut v = Vec::new();
    for _ in 0..steps {
        let rf = fields.as_ref().map(|fl| RefForcing {
            fields: fl,
            ext_mode: f.ext_mode,
            supply: true,
            seed: a.seed,
        });
        let t = Instant::now();
        s = reference::step(rule, &s, rf.as_ref(), &[]);
        v.push(t.elapsed().as_secs_f64());
    }
    Ok(median(v))
}

/// Options of [`run_bench`].
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Cube edges, e.g. 64, 128, 256, 512.
    pub sizes: Vec<usize>,
    pub threads: Vec<usize>,
    /// Largest cube edge the reference runs at (its time per cell is size-independent).
    pub reference_max: usize,
    /// Seconds per timed batch (5 batches per row).
    pub batch_seconds: f64,
    /// Steps run before timing.
    pub warmup_steps: u32,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            sizes: vec![64, 128, 256, 512],
            threads: vec![1, 2],
            reference_max: 128,
            batch_seconds: 0.1,
            warmup_steps: 60,
        }
    }
}

/// Print a table of cells/s and ms/step, packed vs reference, with the targets beside.
pub fn run_bench(o: &BenchOptions, out: &mut dyn Write) -> Result<()> {
    let w = |out: &mut dyn Write, s: String| {
        writeln!(out, "{s}").map_err(|e| Error::new(format!("cannot write the benchmark table: {e}")))
    };
    w(out, "automaton step, packed (64 cells/word) vs byte-per-cell reference; medians".into())?;
    w(
        out,
        format!(
            "{:>5} {:>10} {:>3} {:>10} {:>12} {:>10} {:>12} {:>8} {:>8}  target",
            "grid", "mode", "thr", "ms/step", "cells/s", "steps/s", "ref ms/step", "speedup", "coverage"
        ),
    )?;
    let mut ref_cell: [Option<f64>; 3] = [None; 3];
    for &n in &o.sizes {
        let d = Dims::new(n, n, n, crate::bytes_per_cell(1))?;
        for (mi, mode) in [Mode::Rules, Mode::RulesExt, Mode::Full].into_iter().enumerate() {
            let rule = mode.rule();
            let forcing = mode.forcing(d);
            // Reference: 1 thread, at sizes up to reference_max; its cost per cell is used above it.
            for &t in &o.threads {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(t)
                    .build()
                    .map_err(|e| Error::new(format!("cannot start {t} threads: {e}")))?;
                let (sec, rsec, cov) = pool.install(|| -> Result<(f64, Option<f64>, f64)> {
                    let mut a = Automaton::new(&rule, d, 7)?;
                    a.forcing = forcing.clone();
                    // Let the state develop past the §2.3 start (half the cells humid) before timing.
                    for _ in 0..o.warmup_steps {
                        a.step()?;
                    }
                    let sec = time_packed(&mut a, o.batch_seconds, 5)?;
                    let rsec = if t == 1 && n <= o.reference_max {
                        Some(time_reference(&rule, &a, &forcing, if n <= 64 { 5 } else { 3 })?)
                    } else {
                        None
                    };
                    Ok((sec, rsec, a.state.coverage()))
                })?;
                if let Some(r) = rsec {
                    ref_cell[mi] = Some(r / d.cells() as f64);
                }
                let cells = d.cells() as f64;
                let (rs, sp) = match (rsec, ref_cell[mi]) {
                    (Some(r), _) => (format!("{:.2}", r * 1e3), format!("{:.0}x", r / sec)),
                    (None, Some(rc)) => {
                        (format!("~{:.1}", rc * cells * 1e3), format!("~{:.0}x", rc * cells / sec))
                    }
                    _ => ("-".into(), "-".into()),
                };
                w(
                    out,
                    format!(
                        "{:>5} {:>10} {:>3} {:>10.4} {:>12.3e} {:>10.0} {:>12} {:>8} {:>8.4}  {}",
                        format!("{n}^3"),
                        mode.name(),
                        t,
                        sec * 1e3,
                        cells / sec,
                        1.0 / sec,
                        rs,
                        sp,
                        cov,
                        target(n, mode)
                    ),
                )?;
            }
        }
    }
    w(
        out,
        "speedup target: >= 200x the reference; '~' = reference per-cell cost measured at a smaller grid"
            .into(),
    )?;
    Ok(())
}
