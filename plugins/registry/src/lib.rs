//! The plug-in registry: an explicit list per kind (the way ripgrep lists its searchers), which
//! `nimbus plugins` prints and tests iterate. Script plug-ins are added at run time by the
//! script crate through [`Registry::rules`] etc.

use nimbus_automaton::RuleSpec;
use nimbus_core::{Catalog, PluginInfo, PluginKind};
use nimbus_density::KernelSpec;
use nimbus_illumination::{LightModel, PhaseFunction};
use nimbus_render::Renderer;
use std::sync::Arc;

/// Every plug-in kind's catalog.
#[derive(Clone)]
pub struct Registry {
    pub rules: Catalog<RuleSpec>,
    pub kernels: Catalog<KernelSpec>,
    pub phases: Catalog<Arc<dyn PhaseFunction>>,
    pub lights: Catalog<Arc<dyn LightModel>>,
    pub renderers: Catalog<Arc<dyn Renderer>>,
}

impl Registry {
    /// The native plug-ins.
    pub fn builtin() -> Registry {
        Registry {
            rules: Catalog::new(PluginKind::Rule, nimbus_rules::entries()),
            kernels: Catalog::new(PluginKind::Kernel, nimbus_density::kernel_entries()),
            phases: Catalog::new(PluginKind::Phase, nimbus_phase::entries()),
            lights: Catalog::new(PluginKind::LightModel, nimbus_illumination::light::light_entries()),
            renderers: Catalog::new(PluginKind::Renderer, nimbus_render::renderer_entries()),
        }
    }

    /// Every registered plug-in, grouped by kind in a fixed order.
    pub fn all(&self) -> Vec<&PluginInfo> {
        let mut v: Vec<&PluginInfo> = Vec::new();
        v.extend(self.rules.infos());
        v.extend(self.kernels.infos());
        v.extend(self.phases.infos());
        v.extend(self.lights.infos());
        v.extend(self.renderers.infos());
        v
    }
}
