//! `nimbus simulate` as a library call: build or load a state, run N steps with or without
//! forcing, report per-step coverage, save the final state.

use crate::{io, Automaton, RuleSpec, StepForcing};
use nimbus_core::{Dims, Error, Result};
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Instant;

/// Options of a simulation run (the CLI's flags).
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Grid for a seeded start (default 128x128x64); must match a loaded state if both given.
    pub grid: Option<Dims>,
    /// Seed (default: the loaded state's, else 1).
    pub seed: Option<u64>,
    /// Rule (default: the loaded state's, else `fan2014`).
    pub rule: Option<RuleSpec>,
    /// Forcing applied at every step.
    pub forcing: Forcing,
    pub load_state: Option<PathBuf>,
    pub steps: u64,
    pub save_state: Option<PathBuf>,
    /// Write `step,coverage` rows here instead of printing every step.
    pub coverage_csv: Option<PathBuf>,
    /// Show a progress line on stderr for long runs.
    pub progress: bool,
}

/// Which forcing a run uses.
#[derive(Debug, Clone, PartialEq)]
pub enum Forcing {
    /// `--no-forcing`: the deterministic rules alone.
    Off,
    /// [`StepForcing::default_for`] the grid.
    Default,
    Custom(StepForcing),
}

/// Default grid of a seeded run.
pub const DEFAULT_GRID: (usize, usize, usize) = (128, 128, 64);

/// What a run did.
#[derive(Debug, Clone, PartialEq)]
pub struct SimReport {
    /// Coverage at the start and after every step (kept only when writing a CSV or for runs of
    /// at most [`KEEP_STEPS`] steps; otherwise just the first and last).
    pub coverage: Vec<f64>,
    pub final_step: u64,
    pub seconds: f64,
}

/// Longest run whose coverage series is kept in memory without a CSV.
pub const KEEP_STEPS: u64 = 1 << 20;

/// Run a simulation; per-step coverage lines go to `out` unless `coverage_csv` is set.
pub fn simulate(opts: &SimOptions, out: &mut dyn Write) -> Result<SimReport> {
    // Check outputs before any work starts.
    if let Some(d) = &opts.save_state {
        nimbus_core::fsio::check_writable_dir(d)?;
    }
    if let Some(p) = &opts.coverage_csv {
        if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            nimbus_core::fsio::check_writable_dir(dir)?;
        }
    }
    let mut auto = match &opts.load_state {
        Some(dir) => {
            let loaded = io::load(dir)?;
            if let Some(g) = opts.grid {
                if g != loaded.state.dims {
                    return Err(Error::new(format!(
                        "--grid {g} does not match the loaded state's {}",
                        loaded.state.dims
                    ))
                    .in_file(dir)
                    .with_help("leave out --grid when loading a state"));
                }
            }
            let rule = opts
                .rule
                .clone()
                .or_else(|| loaded.meta.as_ref().map(|m| m.rule.clone()))
                .unwrap_or_else(RuleSpec::fan2014);
            let seed = opts.seed.or(loaded.meta.as_ref().map(|m| m.seed)).unwrap_or(1);
            Automaton::from_state(&rule, loaded.state, seed).map_err(|e| e.in_file(dir))?
        }
        None => {
            let rule = opts.rule.clone().unwrap_or_else(RuleSpec::fan2014);
            let d = match opts.grid {
                Some(d) => d,
                None => Dims::new(
                    DEFAULT_GRID.0,
                    DEFAULT_GRID.1,
                    DEFAULT_GRID.2,
                    crate::bytes_per_cell(rule.t_ext),
                )?,
            };
            Automaton::new(&rule, d, opts.seed.unwrap_or(1))?
        }
    };
    auto.forcing = match &opts.forcing {
        Forcing::Off => StepForcing::none(),
        Forcing::Default => StepForcing::default_for(auto.state.dims),
        Forcing::Custom(f) => {
            f.validate(auto.state.dims)?;
            f.clone()
        }
    };
    let io_err = |e: std::io::Error| Error::new(format!("cannot write the coverage output: {e}"));
    let print = opts.coverage_csv.is_none();
    let keep = opts.coverage_csv.is_some() || opts.steps <= KEEP_STEPS;
    if opts.coverage_csv.is_some() {
        // The series is written at the end (atomically): about 24 bytes per step.
        nimbus_core::geom::check_memory(opts.steps.saturating_mul(24), "the coverage series")?;
    }
    let mut cov = vec![auto.state.coverage()];
    if print {
        writeln!(out, "step {:>8}  coverage {:.6}", auto.state.step, cov[0]).map_err(io_err)?;
    }
    let show = opts.progress && opts.steps >= 200 && std::io::stderr().is_terminal();
    let t0 = Instant::now();
    let mut last = t0;
    for n in 0..opts.steps {
        auto.step()?;
        let c = auto.state.coverage();
        if keep || n + 1 == opts.steps {
            cov.push(c);
        }
        if print {
            writeln!(out, "step {:>8}  coverage {c:.6}", auto.state.step).map_err(io_err)?;
        }
        if show && (last.elapsed().as_secs_f64() > 0.25 || n + 1 == opts.steps) {
            last = Instant::now();
            let frac = (n + 1) as f64 / opts.steps as f64;
            let bar = (frac * 30.0) as usize;
            let rate = (n + 1) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
            eprint!(
                "\r[{}{}] {}/{} steps  {rate:.0} steps/s  coverage {c:.4} ",
                "#".repeat(bar),
                " ".repeat(30 - bar),
                n + 1,
                opts.steps
            );
        }
    }
    if show {
        eprintln!();
    }
    let seconds = t0.elapsed().as_secs_f64();
    if let Some(p) = &opts.coverage_csv {
        let start = auto.state.step - opts.steps;
        let mut s = String::from("step,coverage\n");
        for (i, c) in cov.iter().enumerate() {
            s.push_str(&format!("{},{c:.8}\n", start + i as u64));
        }
        nimbus_core::fsio::write_atomic(p, s.as_bytes())?;
    }
    if let Some(d) = &opts.save_state {
        io::save(d, &auto.state, auto.seed, auto.rule())?;
    }
    Ok(SimReport { coverage: cov, final_step: auto.state.step, seconds })
}
