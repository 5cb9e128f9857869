//! The Rhai front-end: a scene script builds a [`SceneSpec`] through the scene API (one reference
//! page: docs/script.md), in a sandboxed engine. Every value is checked as the script runs, and
//! errors carry the script's file, line and column. Time functions are sampled before the engines
//! run, and scripted rules and phase functions are tabulated once, so no script code ever runs in
//! a per-cell, per-voxel or per-pixel loop (invariant 2). This is the only crate that uses rhai.

pub mod api;
pub mod errors;
pub mod finish;
pub mod params;
pub mod plugins;
pub mod sandbox;
pub mod values;

use nimbus_core::{Error, PluginInfo, Result};
use nimbus_scene::native::Plugins;
use nimbus_scene::SceneSpec;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

pub use plugins::ScriptPlugin;

/// The embedded default scene (`nimbus` with no arguments).
pub const DEFAULT_SCENE: &str = include_str!("../../../scripts/default.rhai");
/// Display name of the embedded default scene.
pub const DEFAULT_SCENE_NAME: &str = "default.rhai";

/// How to compile a script.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// `--set KEY=VALUE` overrides of `param(...)` declarations.
    pub sets: BTreeMap<String, String>,
    /// Extra plug-in folders (`--plugin-path`).
    pub plugin_paths: Vec<PathBuf>,
}

impl Options {
    /// Add `KEY=VALUE`.
    pub fn set(&mut self, kv: &str) -> Result<()> {
        let (k, v) = kv.split_once('=').ok_or_else(|| {
            Error::new(format!("--set '{kv}' is not KEY=VALUE"))
                .with_help("write --set name=value, e.g. --set sigma_t=20")
        })?;
        let k = k.trim();
        if k.is_empty() {
            return Err(Error::new(format!("--set '{kv}' has an empty name")));
        }
        self.sets.insert(k.to_string(), v.to_string());
        Ok(())
    }
}

/// A declared script parameter and the value it took.
#[derive(Debug, Clone)]
pub struct ParamInfo {
    pub name: String,
    pub default: String,
    pub value: String,
}

/// A compiled scene: the spec, the plug-ins it was checked against (native plus script) and its
/// parameters.
pub struct Compiled {
    pub spec: SceneSpec,
    pub plugins: Plugins,
    pub params: Vec<ParamInfo>,
}

/// The native plug-ins extended with every script plug-in found in the plug-in folders.
pub fn registry(plugin_paths: &[PathBuf]) -> Result<(Plugins, Vec<ScriptPlugin>)> {
    let dirs = plugins::plugin_dirs(plugin_paths);
    let found = plugins::load_dirs(&dirs, plugin_paths)?;
    let mut reg = Plugins::new(nimbus_registry::Registry::builtin());
    for p in &found {
        add_script_plugin(&mut reg, p)?;
    }
    Ok((reg, found))
}

/// Register a script plug-in in the catalog of its kind; creating it tabulates the script
/// function into a native table.
pub fn add_script_plugin(reg: &mut Plugins, p: &ScriptPlugin) -> Result<()> {
    use nimbus_core::{Entry, PluginKind};
    let located = |e: Error| e.in_file(&p.file);
    match p.info.kind {
        PluginKind::Phase => {
            let tab = reg.registry.phases.find("tabulated").cloned();
            let sp = p.clone();
            let entry = Entry::new(p.info.clone(), move |r| {
                let values = sp.tabulate_phase(r)?;
                let tab = tab.as_ref().ok_or_else(|| {
                    Error::new(format!("script phase '{}' needs the native 'tabulated' phase plug-in, which is not registered", sp.info.name))
                })?;
                let params = nimbus_core::Params::new().with("values", nimbus_core::Value::List(values));
                let resolved = tab.info.resolve(&params)?;
                (tab.create)(&resolved)
            });
            reg.registry.phases.add(entry).map_err(located)
        }
        _ => {
            let sp = p.clone();
            reg.add_script_rule(
                p.info.clone(),
                Arc::new(move |r: &nimbus_core::Resolved| sp.tabulate_rule(r)),
            )
            .map_err(located)
        }
    }
}

/// Compile a scene script file.
pub fn compile_file(path: &Path, opts: &Options) -> Result<Compiled> {
    let src = nimbus_core::fsio::read_text(path, "script").map_err(|e| {
        if e.message.starts_with("cannot read") {
            e.with_help("give the path of a .rhai scene script, e.g. scripts/single_cloud.rhai")
        } else {
            e
        }
    })?;
    let dir = path.parent().map(|d| d.to_path_buf()).unwrap_or_default();
    compile_source(&path.display().to_string(), &src, &dir, opts)
}

/// Compile the embedded default scene.
pub fn compile_default(opts: &Options) -> Result<Compiled> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts");
    compile_source(DEFAULT_SCENE_NAME, DEFAULT_SCENE, &dir, opts)
}

/// Compile script text; `name` is shown in messages, `dir` anchors relative paths and imports.
pub fn compile_source(name: &str, src: &str, dir: &Path, opts: &Options) -> Result<Compiled> {
    let (plugins, _) = registry(&opts.plugin_paths)?;
    let infos: Vec<PluginInfo> = plugins.infos();
    let project_scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts");
    let mut roots = vec![dir.to_path_buf()];
    if project_scripts.is_dir() {
        roots.push(project_scripts);
    }
    let module_asts = sandbox::ModuleAsts::default();
    let mut engine = sandbox::engine_with_modules(roots, module_asts.clone());
    let ctx = api::Ctx {
        file: Arc::from(name),
        dir: dir.to_path_buf(),
        state: Arc::new(Mutex::new(api::Builder::default())),
        plugins: Arc::new(infos),
        sets: Arc::new(opts.sets.clone()),
    };
    api::register(&mut engine, &ctx);
    let mut ast = engine.compile(src).map_err(|e| errors::from_parse(name, &e))?;
    ast.set_source(name);
    engine.run_ast(&ast).map_err(|e| errors::from_eval(name, &e))?;
    let builder = std::mem::take(&mut *ctx.state.lock().unwrap_or_else(|p| p.into_inner()));
    let compare = builder.compare.clone();
    let params = builder
        .params
        .iter()
        .map(|(k, (d, _))| ParamInfo {
            name: k.clone(),
            default: d.to_string(),
            value: opts.sets.get(k).cloned().unwrap_or_else(|| d.to_string()),
        })
        .collect();
    let mut asts = vec![Arc::new(ast)];
    asts.extend(module_asts.lock().map(|a| a.clone()).unwrap_or_default());
    let mut spec = finish::finish(builder, &engine, &asts, &ctx)?;
    // compare(param, values): one panel per value, unless the user fixed the parameter.
    if let Some(cmp) = compare {
        let (pname, vals) = &cmp.value;
        if !opts.sets.contains_key(pname) {
            let mut panels = Vec::new();
            for v in vals {
                let mut o = opts.clone();
                o.sets.insert(pname.clone(), v.clone());
                let mut c = compile_source(name, src, dir, &o)
                    .map_err(|e| e.context(format!("compare {pname}={v}")))?;
                if c.spec.frame_count != spec.frame_count {
                    return Err(Error::new(format!(
                        "compare {pname}={v} gives {} frames, the first panel {}",
                        c.spec.frame_count, spec.frame_count
                    ))
                    .at(cmp.loc.clone()));
                }
                c.spec.label = format!("{pname}={v}");
                panels.push((c.spec.label.clone(), c.spec));
            }
            let (label, first) = panels.remove(0);
            let out = spec.output.clone();
            spec = first;
            spec.label = label;
            spec.panels = panels;
            spec.each_panel_mut(&mut |p| p.output = out.clone());
        }
    }
    Ok(Compiled { spec, plugins, params })
}
