//! The simulation options `nimbus simulate` and `nimbus export` share, and their parsing.

use nimbus_automaton::{RuleSpec, StepForcing};
use nimbus_core::{Dims, Error, Params, Result};
use nimbus_registry::Registry;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// A scene script: its grid, seed, rule and per-step forcing (the options below override
    /// --seed, --steps, --no-forcing).
    pub script: Option<PathBuf>,
    /// Override a script parameter (with SCRIPT).
    #[arg(long = "set", value_name = "KEY=VALUE", requires = "script")]
    pub set: Vec<String>,
    /// Grid size NXxNYxNZ for a seeded start (default 128x128x64).
    #[arg(long, value_name = "NXxNYxNZ")]
    pub grid: Option<String>,
    /// Seed of the initial state and of the stochastic terms (default 1, or the loaded state's).
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Transition rule plug-in (see `nimbus plugins --kind rule`; default fan2014).
    #[arg(long, value_name = "NAME")]
    pub rule: Option<String>,
    /// A rule parameter, e.g. t_ext=3 or act_offsets=1,0,0,-1,0,0 (repeatable).
    #[arg(long = "rule-param", value_name = "KEY=VALUE")]
    pub rule_param: Vec<String>,
    /// A rule as a JSON object with the keys name, act_offsets (a list of offsets, each three integers dx, dy, dz), ext_offsets, t_ext and boundary.
    #[arg(long = "rule-file", value_name = "FILE.json", conflicts_with_all = ["rule", "rule_param"])]
    pub rule_file: Option<PathBuf>,
    /// Turn the stochastic supply/extinction (and wind) off: the deterministic rules alone.
    #[arg(long = "no-forcing")]
    pub no_forcing: bool,
    /// Forcing as JSON (sources, background_ext, ext_mode, supply_interval, wind) instead of the
    /// default two ellipsoid sources.
    #[arg(long = "forcing-file", value_name = "FILE.json", conflicts_with = "no_forcing")]
    pub forcing_file: Option<PathBuf>,
    /// Start from a saved state folder (hum.npy, act.npy, cld.npy, optional ext/timer/state.json).
    #[arg(long = "load-state", value_name = "DIR")]
    pub load_state: Option<PathBuf>,
    /// Save the final automaton state into this folder.
    #[arg(long = "save-state", value_name = "DIR")]
    pub save_state: Option<PathBuf>,
}

impl SimArgs {
    /// The rule the options name: a rule file, or a plug-in with parameters; `None` when neither
    /// is given (the loaded state's rule, else fan2014, applies).
    pub fn rule(&self) -> Result<Option<RuleSpec>> {
        if let Some(f) = &self.rule_file {
            let text = nimbus_core::fsio::read_text(f, "rule file")?;
            return RuleSpec::from_json(&text).map(Some).map_err(|e| e.in_file(f));
        }
        if self.rule.is_none() && self.rule_param.is_empty() {
            return Ok(None);
        }
        let mut p = Params::new();
        for kv in &self.rule_param {
            p.parse_kv(kv).map_err(|e| e.context("--rule-param"))?;
        }
        let name = self.rule.as_deref().unwrap_or(nimbus_rules::DEFAULT);
        Registry::builtin().rules.create(name, &p).map(Some).map_err(|e| {
            // `nimbus plugins` also lists script rule plug-ins, which run inside scene scripts.
            let scripted =
                nimbus_script::registry(&[]).is_ok_and(|(r, _)| r.infos().iter().any(|i| i.name == name));
            if scripted {
                Error::new(format!("'{name}' is a script rule plug-in; --rule takes the built-in rules"))
                    .with_help(format!(
                        "use it from a scene script, `rule(\"{name}\")`, and run `nimbus simulate SCRIPT`"
                    ))
            } else {
                e
            }
        })
    }

    /// `--grid`, checked against the memory a state with this countdown length needs.
    pub fn grid(&self, t_ext: u32) -> Result<Option<Dims>> {
        self.grid
            .as_deref()
            .map(|g| Dims::parse(g, nimbus_automaton::bytes_per_cell(t_ext)))
            .transpose()
            .map_err(|e| e.context("--grid"))
    }

    /// `--forcing-file`, parsed (not yet validated against a grid).
    pub fn forcing_file(&self) -> Result<Option<StepForcing>> {
        let Some(f) = &self.forcing_file else { return Ok(None) };
        let text = nimbus_core::fsio::read_text(f, "forcing file")?;
        serde_json::from_str(&text).map(Some).map_err(|e| {
            Error::new(format!("not a forcing: {e}")).in_file(f).with_help(
                "write {\"sources\": [{\"center\": [x,y,z], \"radii\": [rx,ry,rz], \"p_hum\": 0.05, \
                 \"p_act\": 0.001, \"p_ext\": 0.1}], \"ext_mode\": \"seed\"}",
            )
        })
    }
}
