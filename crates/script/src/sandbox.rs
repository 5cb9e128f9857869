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
/// Growth of the process's resident memory one script run may cause: a backstop for data the
/// size limits do not see (Rhai checks a map's size when it is read, so a loop of index
/// assignments `m[k] = v` could grow one without bound).
pub const MAX_SCRIPT_MEMORY: u64 = 512 << 20;
/// Operations between two readings of the resident memory.
const MEMORY_EVERY: u64 = 16384;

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
    e.on_progress(memory_guard);
    e.disable_symbol("eval");
    e.on_print(|s| eprintln!("[script] {s}"));
    e.on_debug(|s, src, pos| eprintln!("[script {}:{}] {s}", src.unwrap_or(""), pos.line().unwrap_or(0)));
    e.set_module_resolver(Resolver {
        roots,
        cache: Mutex::new(HashMap::new()),
        loading: Mutex::new(Vec::new()),
        asts,
    });
    e
}

/// The progress callback: every [`MEMORY_EVERY`] operations the resident memory, against the
/// run's first reading (a run's operation count restarts at 0; the baseline is per thread);
/// past [`MAX_SCRIPT_MEMORY`] of growth the run is terminated.
fn memory_guard(ops: u64) -> Option<rhai::Dynamic> {
    thread_local! {
        static BASE: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
    }
    if ops == 0 || ops % MEMORY_EVERY != 0 {
        return None;
    }
    let rss = resident_bytes()?;
    if ops == MEMORY_EVERY {
        BASE.with(|b| b.set(rss));
        return None;
    }
    let grown = rss.saturating_sub(BASE.with(|b| b.get()));
    (grown > MAX_SCRIPT_MEMORY).then(|| rhai::Dynamic::from(MemoryExceeded(grown)))
}

/// The token of a run the memory backstop stopped ([`MAX_SCRIPT_MEMORY`]): the bytes its memory
/// grew by.
#[derive(Debug, Clone, Copy)]
pub struct MemoryExceeded(pub u64);

/// The process's resident memory in bytes (Linux; `None` elsewhere, which turns the guard off).
fn resident_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Resolves `import "name"` to `<root>/name.rhai` for the first root that has it, or to the
/// embedded library. Names are relative and may not climb out of a root.
struct Resolver {
    roots: Vec<PathBuf>,
    cache: Mutex<HashMap<String, Shared<Module>>>,
    /// The modules being loaded, outermost first: an import of one of them is a cycle (which
    /// would otherwise recurse until the stack overflows).
    loading: Mutex<Vec<String>>,
    asts: ModuleAsts,
}

/// Modules loading inside one another at most: each level is a nested evaluation on the
/// stack, and 32 distinct modules (the module limit) nested would overflow it.
pub const MAX_IMPORT_DEPTH: usize = 8;

impl Resolver {
    /// The file and source of module `name`: the first root holding it (an unreadable file
    /// there is an error, not a reason to look further), else the embedded library.
    fn find(&self, name: &str) -> nimbus_core::Result<Option<(String, String)>> {
        for r in &self.roots {
            let p = r.join(format!("{name}.rhai"));
            if p.is_file() && inside(r, &p) {
                let src = nimbus_core::fsio::read_text(&p, "module")?;
                return Ok(Some((p.display().to_string(), src)));
            }
        }
        Ok(EMBEDDED_LIB
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, s)| (format!("<embedded scripts/{n}.rhai>"), s.to_string())))
    }
}

/// Whether `file` resolves (through symbolic links) to a place inside `root`.
fn inside(root: &Path, file: &Path) -> bool {
    // The folder of a script named without one (`nimbus check main.rhai`) is "".
    let root = if root.as_os_str().is_empty() { Path::new(".") } else { root };
    match (root.canonicalize(), file.canonicalize()) {
        (Ok(r), Ok(f)) => f.starts_with(r),
        _ => false,
    }
}

/// A script error at `pos`.
fn script_error(e: nimbus_core::Error, pos: Position) -> Box<EvalAltResult> {
    Box::new(EvalAltResult::ErrorRuntime(rhai::Dynamic::from(crate::errors::ScriptError(e)), pos))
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
            return Err(script_error(e, pos));
        }
        if let Some(m) = self.cache.lock().ok().and_then(|c| c.get(path).cloned()) {
            return Ok(m);
        }
        let chain = self.loading.lock().map(|l| l.clone()).unwrap_or_default();
        if chain.iter().any(|p| p == path) {
            let cycle: Vec<&str> =
                chain.iter().skip_while(|p| *p != path).map(|p| p.as_str()).chain([path]).collect();
            let e = nimbus_core::Error::new(format!("import cycle: {}", cycle.join(" -> ")))
                .with_help("a module cannot import itself, directly or through others; move what both need into a third module");
            return Err(script_error(e, pos));
        }
        if chain.len() >= MAX_IMPORT_DEPTH {
            let e = nimbus_core::Error::new(format!(
                "imports nested more than {MAX_IMPORT_DEPTH} deep: {} -> {path}",
                chain.join(" -> ")
            ))
            .with_help("import the modules side by side from the script instead of each from the last");
            return Err(script_error(e, pos));
        }
        let Some((file, src)) = self.find(path).map_err(|e| script_error(e, pos))? else {
            return Err(Box::new(EvalAltResult::ErrorModuleNotFound(path.to_string(), pos)));
        };
        let mut ast = engine
            .compile(&src)
            .map_err(|e| Box::new(EvalAltResult::ErrorInModule(file.clone(), Box::new(e.into()), pos)))?;
        ast.set_source(file.as_str());
        if let Ok(mut l) = self.loading.lock() {
            l.push(path.to_string());
        }
        let m = Module::eval_ast_as_new(Scope::new(), &ast, engine);
        if let Ok(mut l) = self.loading.lock() {
            l.pop();
        }
        let m = m.map_err(|e| Box::new(EvalAltResult::ErrorInModule(file.clone(), e, pos)))?;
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
