//! Bridges from specs to the engines' native types.

use crate::spec::TableRule;
use nimbus_core::{Error, PluginInfo, Resolved, Result};
use nimbus_registry::Registry;
use std::sync::Arc;

/// Tabulates a script rule plug-in from its checked parameters.
pub type TableFn = Arc<dyn Fn(&Resolved) -> Result<TableRule> + Send + Sync>;

/// Register a script rule plug-in in the registry's rule catalog.
pub fn add_script_rule(_reg: &mut Registry, info: PluginInfo, _tabulate: TableFn) -> Result<()> {
    Err(Error::new(format!("rule plug-in '{}' cannot be registered: this build has no rule catalog", info.name)))
}
