//! `nimbus bench`: run time against error, the paper's tables, machine facts.
//!
//! The harness ([`machine`], [`timing`], [`table`], [`report`]) is shared by every benchmark;
//! the engines' own benchmarks are dispatched by [`run`], and the cross-engine ones (the paper's
//! Table 2, the Pareto study) live here.

pub mod engines;
pub mod front;
pub mod machine;
pub mod pareto;
pub mod procedural;
pub mod refcache;
pub mod render_truth;
pub mod report;
pub mod scenes;
pub mod sim;
pub mod table;
pub mod table2;
pub mod timing;

pub use machine::Machine;
pub use report::Report;
pub use table::{Cell, Goal, Table};
pub use timing::{measure, Stats, TimingPlan};

use nimbus_core::{Error, Result};
use std::path::PathBuf;

/// The benchmarks `nimbus bench` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Area {
    Automaton,
    Density,
    Phase,
    Light,
    Render,
    Path,
    Scenes,
    Pareto,
}

impl Area {
    pub const ALL: [Area; 8] = [
        Area::Automaton,
        Area::Density,
        Area::Phase,
        Area::Light,
        Area::Render,
        Area::Path,
        Area::Scenes,
        Area::Pareto,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Area::Automaton => "automaton",
            Area::Density => "density",
            Area::Phase => "phase",
            Area::Light => "light",
            Area::Render => "render",
            Area::Path => "path",
            Area::Scenes => "scenes",
            Area::Pareto => "pareto",
        }
    }

    pub fn doc(self) -> &'static str {
        match self {
            Area::Automaton => "cells/s and ms per step of the packed automaton vs the byte reference",
            Area::Density => "full and incremental density rebuilds",
            Area::Phase => "the paper's Table 1: ns per phase evaluation beside its error",
            Area::Light => "light pass per update of every light model",
            Area::Render => "per-frame render time of every renderer at 512x512",
            Area::Path => "path-tracer samples per second",
            Area::Scenes => "the paper's Table 2: whole-frame fps per scene and grid, per stage",
            Area::Pareto => "every renderer x light model x preset: ms per frame against error",
        }
    }

    pub fn parse(s: &str) -> Result<Area> {
        Area::ALL.into_iter().find(|a| a.name() == s).ok_or_else(|| {
            let names: Vec<&str> = Area::ALL.iter().map(|a| a.name()).collect();
            Error::new(format!("unknown benchmark '{s}'"))
                .with_help(format!("choose one of: {}", names.join(", ")))
        })
    }
}

/// Options shared by every benchmark.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchOptions {
    /// Short run (default for the slow benchmarks): fewer configurations and repetitions.
    pub quick: bool,
    /// Longer run with every configuration and knob.
    pub full: bool,
    /// Threads for the rayon pool (None: all cores).
    pub threads: Option<usize>,
    /// Where CSV/JSON/PNG results go.
    pub out: PathBuf,
    /// Benchmark a debug build anyway.
    pub allow_debug: bool,
    /// Seed of the benchmark scenes.
    pub seed: u64,
    /// Grid sizes for `scenes` (None: Table 2's five).
    pub grids: Option<Vec<nimbus_core::Dims>>,
    /// Light model for `scenes` (None: the scene default) and its parameters.
    pub light: Option<String>,
    pub light_params: nimbus_core::Params,
    /// The command line, recorded in the report.
    pub command: String,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            quick: false,
            full: false,
            threads: None,
            out: PathBuf::from("bench-out"),
            allow_debug: false,
            seed: 1,
            grids: None,
            light: None,
            light_params: nimbus_core::Params::new(),
            command: "nimbus bench".into(),
        }
    }
}

impl BenchOptions {
    /// The timing plan these options ask for.
    pub fn plan(&self) -> TimingPlan {
        if self.full {
            TimingPlan::thorough()
        } else if self.quick {
            TimingPlan::quick()
        } else {
            TimingPlan::standard()
        }
    }
}

/// Run one benchmark inside a pool of the requested size, after refusing debug builds.
pub fn run(area: Area, opts: &BenchOptions) -> Result<()> {
    machine::require_release(opts.allow_debug)?;
    if opts.quick && opts.full {
        return Err(Error::new("--quick and --full exclude each other").with_help("pass only one of them"));
    }
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = opts.threads {
        if n == 0 || n > 1024 {
            return Err(Error::new(format!("--threads {n} is outside 1..=1024")));
        }
        builder = builder.num_threads(n);
    }
    let pool = builder.build().map_err(|e| Error::new(format!("cannot start the thread pool: {e}")))?;
    pool.install(|| dispatch(area, opts))
}

fn dispatch(area: Area, opts: &BenchOptions) -> Result<()> {
    match area {
        Area::Automaton => engines::automaton(opts),
        Area::Density => engines::density(opts),
        Area::Phase => engines::phase(opts),
        Area::Render => engines::render(opts),
        Area::Light => engines::light(opts),
        Area::Path => engines::path(opts),
        Area::Scenes => table2::run(opts),
        Area::Pareto => pareto::run(opts),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn areas_parse_by_name() {
        for a in Area::ALL {
            assert_eq!(Area::parse(a.name()).unwrap(), a);
        }
        let e = Area::parse("nope").unwrap_err();
        assert!(e.help.unwrap().contains("pareto"));
    }

    #[test]
    fn bad_options_are_errors() {
        let o = BenchOptions { quick: true, full: true, allow_debug: true, ..Default::default() };
        assert!(run(Area::Phase, &o).unwrap_err().message.contains("exclude"));
        let o = BenchOptions { threads: Some(0), allow_debug: true, ..Default::default() };
        assert!(run(Area::Phase, &o).unwrap_err().message.contains("threads"));
    }
}
