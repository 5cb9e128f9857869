//! `nimbus simulate`: parse the flags, then call `nimbus_automaton::sim::simulate`.

use nimbus_automaton::sim::{simulate, Forcing, SimOptions};
use nimbus_automaton::{RuleSpec, StepForcing};
use nimbus_core::{Dims, Error, Params, Result};
use nimbus_registry::Registry;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// A scene script: its grid, seed, rule and per-step forcing (the options below override
    /// --seed, --steps, --no-forcing; default steps: what the script's frames need).
    script: Option<PathBuf>,
    /// Override a script parameter (with SCRIPT).
    #[arg(long = "set", value_name = "KEY=VALUE", requires = "script")]
    set: Vec<String>,
    /// Grid size NXxNYxNZ for a seeded start (default 128x128x64).
    #[arg(long, value_name = "NXxNYxNZ")]
    grid: Option<String>,
    /// Seed of the initial state and of the stochastic terms (default 1, or the loaded state's).
    #[arg(long, value_name = "S")]
    seed: Option<u64>,
    /// Transition rule plug-in (see `nimbus plugins --kind rule`; default fan2014).
    #[arg(long, value_name = "NAME")]
    rule: Option<String>,
    /// A rule parameter, e.g. t_ext=3 or act_offsets=1,0,0,-1,0,0 (repeatable).
    #[arg(long = "rule-param", value_name = "KEY=VALUE")]
    rule_param: Vec<String>,
    /// A rule as JSON: {"name", "act_offsets": [[dx,dy,dz],..], "ext_offsets", "t_ext", "boundary"}.
    #[arg(long = "rule-file", value_name = "FILE.json", conflicts_with_all = ["rule", "rule_param"])]
    rule_file: Option<PathBuf>,
    /// Turn the stochastic supply/extinction (and wind) off: the deterministic rules alone.
    #[arg(long = "no-forcing")]
    no_forcing: bool,
    /// Forcing as JSON (sources, background_ext, ext_mode, supply_interval, wind) instead of the
    /// default two ellipsoid sources.
    #[arg(long = "forcing-file", value_name = "FILE.json", conflicts_with = "no_forcing")]
    forcing_file: Option<PathBuf>,
    /// Start from a saved state folder (hum.npy, act.npy, cld.npy, optional ext/timer/state.json).
    #[arg(long = "load-state", value_name = "DIR")]
    load_state: Option<PathBuf>,
    /// Steps to run (0 with --save-state writes the initial state; default 100, or the script's).
    #[arg(long, value_name = "N")]
    steps: Option<u64>,
    /// Save the final state into this folder.
    #[arg(long = "save-state", value_name = "DIR")]
    save_state: Option<PathBuf>,
    /// Write per-step coverage as CSV (step,coverage) instead of printing it.
    #[arg(long, value_name = "FILE.csv")]
    coverage: Option<PathBuf>,
}

fn rule(a: &Args) -> Result<Option<RuleSpec>> {
    if let Some(f) = &a.rule_file {
        let text = nimbus_core::fsio::read(f)?;
        let text =
            String::from_utf8(text).map_err(|_| Error::new("the rule file is not UTF-8 text").in_file(f))?;
        return RuleSpec::from_json(&text).map(Some).map_err(|e| e.in_file(f));
    }
    if a.rule.is_none() && a.rule_param.is_empty() {
        return Ok(None);
    }
    let mut p = Params::new();
    for kv in &a.rule_param {
        p.parse_kv(kv).map_err(|e| e.context("--rule-param"))?;
    }
    let name = a.rule.as_deref().unwrap_or(nimbus_rules::DEFAULT);
    Registry::builtin().rules.create(name, &p).map(Some)
}

pub fn run(a: Args) -> Result<()> {
    if let Some(script) = &a.script {
        let o = crate::render::ScriptSim {
            sets: a.set.clone(),
            seed: a.seed,
            steps: a.steps,
            no_forcing: a.no_forcing,
            save_state: a.save_state.clone(),
            coverage: a.coverage.clone(),
        };
        return crate::render::simulate_script(script, &o);
    }
    let rule = rule(&a)?;
    let t_ext = rule.as_ref().map_or(1, |r| r.t_ext);
    let grid =
        a.grid.as_deref().map(|g| Dims::parse(g, nimbus_automaton::bytes_per_cell(t_ext))).transpose()?;
    let forcing = if a.no_forcing {
        Forcing::Off
    } else if let Some(f) = &a.forcing_file {
        let text = nimbus_core::fsio::read(f)?;
        let sf: StepForcing = serde_json::from_slice(&text).map_err(|e| {
            Error::new(format!("not a forcing: {e}")).in_file(f).with_help(
                "write {\"sources\": [{\"center\": [x,y,z], \"radii\": [rx,ry,rz], \"p_hum\": 0.05, \
                 \"p_act\": 0.001, \"p_ext\": 0.1}], \"ext_mode\": \"seed\"}",
            )
        })?;
        Forcing::Custom(sf)
    } else {
        Forcing::Default
    };
    let opts = SimOptions {
        grid,
        seed: a.seed,
        rule,
        forcing,
        load_state: a.load_state,
        steps: a.steps.unwrap_or(100),
        save_state: a.save_state,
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
