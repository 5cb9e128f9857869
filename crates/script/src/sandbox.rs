//! The sandboxed Rhai engine: limits on operations, call depth, data sizes and modules, no
//! `eval`, and imports only from the script's folder and the recipe library (`scripts/lib/`,
//! also embedded in the binary). Scripts have no other file access: inputs and outputs are
//! declared through the scene API and opened by the native pipeline.

use rhai::{Engine, EvalAltResult, Module, Position, Scope, Shared, AST};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Operations one script run (or one call of a script function of time) may take.
pub const MAX_OPERATIONS: u64 = 5_000_000;
pub const MAX_CALL_LEVELS: usize = 48;
pub const MAX_ARRAY: usize = 1 << 14;
pub const MAX_MAP: usize = 4096;
pub const MAX_STRING: usize = 1 << 16;
pub const MAX_MODULES: usize = 32;

/// The recipe library, embedded so the default scene and installed binaries find it.
pub const EMBEDDED_LIB: &[(&str, &str)] = &[
    ("lib/weather", include_str!("../../../scripts/lib/weather.rhai")),
    ("lib/cameras", include_str!("../../../scripts/lib/cameras.rhai")),
    ("lib/looks", include_str!("../../../scripts/lib/looks.rhai")),
];

/// Every module AST loaded by an engine's resolver: closures made inside a module live in its
/// AST, so sampling them later needs it.
pub type ModuleAsts = Arc<Mutex<Vec<Arc<AST>>>>;

/// An engine with every limit set and the module resolver rooted at `roots`.
pub fn engine(roots: Vec<PathBuf>) -> Engine {
    engine_with_modules(roots, ModuleAsts::default())
}

/// [`engine`], recording loaded module ASTs in `asts`.
pub fn engine_with_modules(roots: Vec<PathBuf>, asts: ModuleAsts) -> Engine {
    let mut e = Engine::new();
    e.set_max_operations(MAX_OPERATIONS)
        .set_max_call_levels(MAX_CALL_LEVELS)
        .set_max_array_size(MAX_ARRAY)
        .set_max_map_size(MAX_MAP)
        .set_max_string_size(MAX_STRING)
        .set_max_modules(MAX_MODULES)
        .set_max_expr_depths(64, 32)
        .set_max_variables(4096)
        .set_max_functions(1024);
    e.disable_symbol("eval");
    e.on_print(|s| eprintln!("[script] {s}"));
    e.on_debug(|s, src, pos| eprintln!("[script {}:{}] {s}", src.unwrap_or(""), pos.line().unwrap_or(0)));
    e.set_module_resolver(Resolver { roots, cache: Mutex::new(HashMap::new()), asts });
    e
}

/// Resolves `import "name"` to `<root>/name.rhai` for the first root that has it, or to the
/// embedded library. Names are relative and may not climb out of a root.
struct Resolver {
    roots: Vec<PathBuf>,
    cache: Mutex<HashMap<String, Shared<Module>>>,
    asts: ModuleAsts,
}

impl Resolver {
    fn find(&self, name: &str) -> Option<(String, String)> {
        for r in &self.roots {
            let p = r.join(format!("{name}.rhai"));
            if p.is_file() {
                if let Ok(src) = std::fs::read_to_string(&p) {
                    return Some((p.display().to_string(), src));
                }
            }
        }
        EMBEDDED_LIB
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, s)| (format!("<embedded scripts/{n}.rhai>"), s.to_string()))
    }
}

fn safe_module_name(name: &str) -> bool {
    let p = Path::new(name);
    !name.is_empty()
        && !p.is_absolute()
        && p.components().all(|c| matches!(c, std::path::Component::Normal(_)))
        && !name.ends_with(".rhai")
}

impl rhai::ModuleResolver for Resolver {
    fn resolve(
        &self,
        engine: &Engine,
        _source: Option<&str>,
        path: &str,
        pos: Position,
    ) -> Result<Shared<Module>, Box<EvalAltResult>> {
        if !safe_module_name(path) {
            let e = nimbus_core::Error::new(format!("cannot import '{path}'")).with_help(
                "import modules by a relative name without .rhai, e.g. import \"lib/weather\" as w; \
                 they are looked up beside the script and in scripts/",
            );
            return Err(Box::new(EvalAltResult::ErrorRuntime(
                rhai::Dynamic::from(crate::errors::ScriptError(e)),
                pos,
            )));
        }
        if let Some(m) = self.cache.lock().ok().and_then(|c| c.get(path).cloned()) {
            return Ok(m);
        }
        let Some((file, src)) = self.find(path) else {
            return Err(Box::new(EvalAltResult::ErrorModuleNotFound(path.to_string(), pos)));
        };
        let mut ast = engine
            .compile(&src)
            .map_err(|e| Box::new(EvalAltResult::ErrorInModule(file.clone(), Box::new(e.into()), pos)))?;
        ast.set_source(file.as_str());
        let m = Module::eval_ast_as_new(Scope::new(), &ast, engine)
            .map_err(|e| Box::new(EvalAltResult::ErrorInModule(file.clone(), e, pos)))?;
        if let Ok(mut a) = self.asts.lock() {
            a.push(Arc::new(ast));
        }
        let m: Shared<Module> = m.into();
        if let Ok(mut c) = self.cache.lock() {
            c.insert(path.to_string(), m.clone());
        }
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn module_names_cannot_escape() {
        assert!(safe_module_name("lib/weather"));
        assert!(safe_module_name("recipes"));
        assert!(!safe_module_name("../secret"));
        assert!(!safe_module_name("/etc/passwd"));
        assert!(!safe_module_name("lib/../../x"));
        assert!(!safe_module_name("x.rhai"));
    }
}
