//! The plug-ins a scene is built from: the native registry plus script rule plug-ins, so every
//! plug-in is created by name through one place.

use crate::spec::TableRule;
use nimbus_automaton::RuleSpec;
use nimbus_core::{Error, Params, PluginInfo, PluginKind, Resolved, Result};
use nimbus_registry::Registry;
use std::sync::Arc;

/// Tabulates a script rule plug-in from its checked parameters.
pub type TableFn = Arc<dyn Fn(&Resolved) -> Result<TableRule> + Send + Sync>;

/// Every plug-in a scene may name.
#[derive(Clone)]
pub struct Plugins {
    pub registry: Registry,
    /// Script rule plug-ins: tabulated, then compiled like `rule_fn` (the registry's rule catalog
    /// holds the automaton's offset rules).
    pub script_rules: Vec<(PluginInfo, TableFn)>,
}

impl Plugins {
    pub fn new(registry: Registry) -> Plugins {
        Plugins { registry, script_rules: Vec::new() }
    }

    /// Every plug-in's description, grouped by kind.
    pub fn infos(&self) -> Vec<PluginInfo> {
        let mut v: Vec<PluginInfo> = self.registry.all().into_iter().cloned().collect();
        v.extend(self.script_rules.iter().map(|(i, _)| i.clone()));
        v.sort_by_key(|i| i.kind);
        v
    }

    /// Register a script rule plug-in.
    pub fn add_script_rule(&mut self, info: PluginInfo, tabulate: TableFn) -> Result<()> {
        if self.infos().iter().any(|i| i.kind == PluginKind::Rule && i.name == info.name) {
            return Err(Error::new(format!("a rule named '{}' is already registered", info.name))
                .with_help("choose another name for the plug-in"));
        }
        self.script_rules.push((info, tabulate));
        Ok(())
    }

    /// A rule by name: native rules directly, script rules through their table.
    pub fn create_rule(
        &self,
        name: &str,
        params: &Params,
        boundary: nimbus_automaton::Boundary,
    ) -> Result<RuleSpec> {
        if let Some((info, tab)) = self.script_rules.iter().find(|(i, _)| i.name == name) {
            let table = tab(&info.resolve(params)?)?;
            return crate::sim::table_to_offsets(&table, boundary).ok_or_else(|| {
                Error::new(format!("script rule '{name}' is not a rule of the paper's form"))
                    .with_help("the packed kernel runs tables of eqs. 1–3, 7–8 over any counted offsets")
            });
        }
        self.registry.rules.create(name, params)
    }
}
