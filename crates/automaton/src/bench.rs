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

/// CPU time of this process so far, in seconds ([`nimbus_core::cputime`]); None off Linux. On a
/// shared machine wall time includes time the scheduler gave to other processes; CPU time does
/// not.
pub fn cpu_seconds() -> Option<f64> {
    nimbus_core::cputime::process_cpu_seconds()
}

/// Median (wall, CPU) seconds per packed step over `batches` batches of about `batch_s` s each.
fn time_packed(a: &mut Automaton, batch_s: f64, batches: usize) -> Result<(f64, Option<f64>)> {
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
    let c0 = cpu_seconds();
    for _ in 0..batches {
        let t = Instant::now();
        for _ in 0..m {
            a.step()?;
        }
        v.push(t.elapsed().as_secs_f64() / m as f64);
    }
    // CPU time over all batches.
    let cpu = match (c0, cpu_seconds()) {
        (Some(c0), Some(c1)) => Some((c1 - c0) / (batches as u64 * m) as f64),
        _ => None,
    };
    Ok((median(v), cpu))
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

/// (wall, CPU) seconds per packed step, reference seconds per step, coverage.
type Timed = ((f64, Option<f64>), Option<f64>, f64);

fn pool(t: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(t)
        .build()
        .map_err(|e| Error::new(format!("cannot start {t} threads: {e}")))
}

/// The fan2014 rules with extinction as a [`crate::TableRule`]: median seconds per step on
/// one thread, and the size of its BDD.
pub fn fan2014_table() -> Result<crate::TableRule> {
    use crate::rule::FAN2014;
    crate::TableRule::from_fn(
        "fan2014-table",
        vec![FAN2014.to_vec(), FAN2014.to_vec()],
        vec![crate::Var::Act, crate::Var::Ext],
        crate::Boundary::Removed,
        |own, c| {
            let (h, a, cl, e) = (own & 1, (own >> 1) & 1, (own >> 2) & 1, (own >> 3) & 1);
            let (fa, fe) = ((c[0] > 0) as u8, (c[1] > 0) as u8);
            (h & !a & 1) | ((!a & h & fa & 1) << 1) | (((cl | a) & !e & 1) << 2) | ((!e & cl & fe & 1) << 3)
        },
    )
}

fn time_table(d: Dims, batch_s: f64) -> Result<(f64, usize)> {
    let c = crate::table::CompiledTable::new(&fan2014_table()?)?;
    let mut s = crate::State::seeded(d, 1, 3)?;
    let mut t = crate::State::zeros(d, 1)?;
    let mut v = Vec::new();
    for _ in 0..5 {
        let t0 = Instant::now();
        let mut m = 0;
        while t0.elapsed().as_secs_f64() < batch_s || m < 2 {
            crate::table::step(&c, &s, &mut t, false);
            std::mem::swap(&mut s, &mut t);
            m += 1;
        }
        v.push(t0.elapsed().as_secs_f64() / m as f64);
    }
    Ok((median(v), c.node_count()))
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
    /// Steps run before timing rules-only rows (the §2.3 start burns out within a few dozen).
    pub warmup_steps: u32,
    /// Steps run before timing `full` rows, so the random start has eroded and the cloud is the
    /// sources' (a fifth of this above 256³).
    pub full_warmup_steps: u32,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            sizes: vec![64, 128, 256, 512],
            threads: vec![1, 2],
            reference_max: 128,
            batch_seconds: 0.25,
            warmup_steps: 60,
            full_warmup_steps: 1500,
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
            "{:>5} {:>10} {:>3} {:>10} {:>9} {:>12} {:>10} {:>12} {:>8} {:>8}  target",
            "grid",
            "mode",
            "thr",
            "ms/step",
            "cpu ms",
            "cells/s",
            "steps/s",
            "ref ms/step",
            "speedup",
            "coverage"
        ),
    )?;
    let mut ref_cell: [Option<f64>; 3] = [None; 3];
    // One pool per thread count for the whole run (as the light bench: a pool built per row
    // starts with cold workers).
    let mut pools = std::collections::BTreeMap::new();
    for &t in o.threads.iter().chain([o.threads.iter().copied().max().unwrap_or(1)].iter()) {
        if let std::collections::btree_map::Entry::Vacant(e) = pools.entry(t) {
            e.insert(pool(t)?);
        }
    }
    for &n in &o.sizes {
        let d = Dims::new(n, n, n, crate::bytes_per_cell(1))?;
        for (mi, mode) in [Mode::Rules, Mode::RulesExt, Mode::Full].into_iter().enumerate() {
            let rule = mode.rule();
            let forcing = mode.forcing(d);
            // Develop the state once (on the most threads), then time every thread count from it.
            let maxt = o.threads.iter().copied().max().unwrap_or(1);
            let warm = match mode {
                Mode::Full if n > 256 => o.full_warmup_steps / 5,
                Mode::Full => o.full_warmup_steps,
                _ => o.warmup_steps,
            };
            let start = pools[&maxt].install(|| -> Result<crate::State> {
                let mut a = Automaton::new(&rule, d, 7)?;
                a.forcing = forcing.clone();
                for _ in 0..warm {
                    a.step()?;
                }
                Ok(a.state)
            })?;
            // Reference: 1 thread, at sizes up to reference_max; its cost per cell is used above it.
            for &t in &o.threads {
                let ((sec, cpu), rsec, cov) = pools[&t].install(|| -> Result<Timed> {
                    let mut a = Automaton::from_state(&rule, start.clone(), 7)?;
                    a.forcing = forcing.clone();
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
                        "{:>5} {:>10} {:>3} {:>10.4} {:>9} {:>12.3e} {:>10.0} {:>12} {:>8} {:>8.4}  {}",
                        format!("{n}^3"),
                        mode.name(),
                        t,
                        sec * 1e3,
                        cpu.map_or("-".into(), |c| format!("{:.4}", c * 1e3)),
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
    // Table rules: eq. 6 + extinction written as a truth table, vs the native kernel.
    for &n in o.sizes.iter().filter(|&&n| n <= 256) {
        let d = Dims::new(n, n, n, crate::bytes_per_cell(1))?;
        let (tab, nodes) = time_table(d, o.batch_seconds)?;
        w(
            out,
            format!(
                "{:>5} {:>10} {:>3} {:>10.4}   (fan2014 as a 2-set truth table, {nodes} BDD nodes)",
                format!("{n}^3"),
                "table",
                1,
                tab * 1e3
            ),
        )?;
    }
    w(
        out,
        "ms/step is the median wall time; cpu ms = mean CPU time of all threads per step over all batches \
         (CLOCK_PROCESS_CPUTIME_ID, ns), which excludes time the scheduler gave other processes. speedup target: >= 200x the reference; '~' = reference \
         per-cell cost measured at a smaller grid"
            .into(),
    )?;
    Ok(())
}
