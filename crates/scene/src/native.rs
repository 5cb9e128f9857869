//! The plug-ins a scene is built from: the native registry plus script rule plug-ins, and the
//! catalogs of engines the registry does not list yet (kernels, renderers, rules), so every
//! plug-in is created by name through one place.

use crate::spec::TableRule;
use nimbus_automaton::RuleSpec;
use nimbus_core::{Catalog, Entry, Error, Params, PluginInfo, PluginKind, Resolved, Result};
use nimbus_density::KernelSpec;
use nimbus_registry::Registry;
use nimbus_render::Renderer;
use std::sync::Arc;

/// Tabulates a script rule plug-in from its checked parameters.
pub type TableFn = Arc<dyn Fn(&Resolved) -> Result<TableRule> + Send + Sync>;

/// Every plug-in a scene may name.
#[derive(Clone)]
pub struct Plugins {
    pub registry: Registry,
    pub kernels: Catalog<KernelSpec>,
    pub renderers: Catalog<Arc<dyn Renderer>>,
    pub rules: Catalog<RuleSpec>,
    /// Script rule plug-ins: tabulated, then compiled like `rule_fn`.
    pub script_rules: Vec<(PluginInfo, TableFn)>,
}

impl Plugins {
    pub fn new(registry: Registry) -> Plugins {
        Plugins {
            registry,
            kernels: Catalog::new(PluginKind::Kernel, nimbus_density::kernel_entries()),
            renderers: Catalog::new(PluginKind::Renderer, nimbus_render::renderer_entries()),
            rules: Catalog::new(PluginKind::Rule, paper_rules()),
            script_rules: Vec::new(),
        }
    }

    /// Every plug-in's description, grouped by kind, without duplicates.
    pub fn infos(&self) -> Vec<PluginInfo> {
        let mut v: Vec<PluginInfo> = Vec::new();
        let mut push = |i: &PluginInfo| {
            if !v.iter().any(|x| x.kind == i.kind && x.name == i.name) {
                v.push(i.clone());
            }
        };
        self.registry.all().into_iter().for_each(&mut push);
        self.rules.infos().for_each(&mut push);
        self.script_rules.iter().for_each(|(i, _)| push(i));
        self.kernels.infos().for_each(&mut push);
        self.renderers.infos().for_each(&mut push);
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
        self.rules.create(name, params)
    }
}

/// The paper's rules by name (eqs. 4–6), with `t_ext`, `boundary` and `extinction`.
fn paper_rules() -> Vec<Entry<RuleSpec>> {
    use nimbus_automaton::rule::{DOBASHI1998, FAN2014, MAX_T_EXT, NAGEL1992};
    use nimbus_automaton::Boundary;
    use nimbus_core::ParamSpec;
    let common = |ext: bool| {
        vec![
            ParamSpec::int("t_ext", 1, 1, MAX_T_EXT as i64, "disappearing time in steps (1 = eq. 8)"),
            ParamSpec::choice("boundary", "removed", &["removed", "periodic"], "out-of-grid neighbour terms"),
            ParamSpec::bool("extinction", ext, "run the ext wave (eq. 7) over the f_act offsets"),
        ]
    };
    let paper = |name: &'static str, doc: &str, offs: &'static [[i32; 3]], ext: bool| {
        let info =
            PluginInfo { kind: PluginKind::Rule, name: name.into(), doc: doc.into(), params: common(ext) };
        Entry::new(info, move |r: &Resolved| {
            let b = Boundary::parse(r.text("boundary"))?;
            let s = RuleSpec::from_offsets(name, offs, r.bool("extinction"), r.i64("t_ext") as u32, b);
            s.validate()?;
            Ok(s)
        })
    };
    vec![
        paper("nagel1992", "eq. 4: 11 neighbours; no extinction by default", &NAGEL1992, false),
        paper("dobashi1998", "eq. 5: ±x, ±z and the upwind cell (y−1): parallel wind", &DOBASHI1998, true),
        paper(
            "fan2014",
            "eq. 6 (default): ±x, below (z−1) and upwind (y−1): convection + wind",
            &FAN2014,
            true,
        ),
    ]
}
