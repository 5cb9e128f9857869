//! `nimbus simulate`: parse the flags, then call `nimbus_automaton::sim::simulate`.

use crate::sim_args::SimArgs;
use nimbus_automaton::sim::{simulate, Forcing, SimOptions};
use nimbus_core::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    sim: SimArgs,
    /// Steps to run (0 with --save-state writes the initial state; default 100, or the script's;
    /// at most 10^9).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(..=crate::MAX_CLI_STEPS))]
    steps: Option<u64>,
    /// Write per-step coverage as CSV (step,coverage) instead of printing it.
    #[arg(long, value_name = "FILE.csv")]
    coverage: Option<PathBuf>,
}

pub fn run(a: Args) -> Result<()> {
    if let Some(script) = &a.sim.script {
        let o = crate::render::ScriptSim {
            sets: a.sim.set.clone(),
            seed: a.sim.seed,
            steps: a.steps,
            no_forcing: a.sim.no_forcing,
            save_state: a.sim.save_state.clone(),
            coverage: a.coverage.clone(),
        };
        return crate::render::simulate_script(script, &o);
    }
    let rule = a.sim.rule()?;
    let grid = a.sim.grid(rule.as_ref().map_or(1, |r| r.t_ext))?;
    let forcing = if a.sim.no_forcing {
        Forcing::Off
    } else if let Some(sf) = a.sim.forcing_file()? {
        Forcing::Custom(sf)
    } else {
        Forcing::Default
    };
    let opts = SimOptions {
        grid,
        seed: a.sim.seed,
        rule,
        forcing,
        load_state: a.sim.load_state,
        steps: a.steps.unwrap_or(100),
        save_state: a.sim.save_state,
        coverage_csv: a.coverage,
        progress: true,
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let rep = simulate(&opts, &mut out)?;
    drop(out);
    eprintln!(
        "{} steps in {:.3} s; final step {}, coverage {:.6}",
        opts.steps,
        rep.seconds,
        rep.final_step,
        rep.coverage.last().copied().unwrap_or(0.0)
    );
    Ok(())
}
