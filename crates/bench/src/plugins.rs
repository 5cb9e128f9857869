//! The plug-in catalogs the benchmarks create engines from, by name with checked parameters.

use nimbus_core::{Catalog, Error, PluginKind, Result};
use nimbus_density::KernelSpec;
use nimbus_illumination::{LightModel, PhaseFunction};
use nimbus_render::Renderer;
use std::sync::Arc;

#[derive(Clone)]
pub struct Plugins {
    pub phases: Catalog<Arc<dyn PhaseFunction>>,
    pub lights: Catalog<Arc<dyn LightModel>>,
    pub renderers: Catalog<Arc<dyn Renderer>>,
    pub kernels: Catalog<KernelSpec>,
}

impl Plugins {
    pub fn builtin() -> Plugins {
        Plugins {
            phases: nimbus_registry::Registry::builtin().phases,
            lights: Catalog::new(PluginKind::LightModel, Vec::new()),
            renderers: Catalog::new(PluginKind::Renderer, nimbus_render::renderer_entries()),
            kernels: Catalog::new(PluginKind::Kernel, nimbus_density::kernel_entries()),
        }
    }

    /// A light model by name, with a clear error while none are registered in this build.
    pub fn light(&self, name: &str, params: &nimbus_core::Params) -> Result<Arc<dyn LightModel>> {
        if self.lights.names().is_empty() {
            return Err(Error::new("no light models are registered in this build")
                .with_help("the light-model engine has not been merged; run `git merge main` and rebuild"));
        }
        self.lights.create(name, params)
    }
}
