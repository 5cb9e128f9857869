//! Script plug-ins: a `.rhai` file in a plug-in folder declares a named transition rule or phase
//! function with `plugin(#{kind, name, doc, params})` and defines `fn phase(cos, p)` or
//! `fn rule(hum, act, cld, ext, n, p)`. Once loaded it is listed by `nimbus plugins` and selected by
//! name like a native plug-in; creating it evaluates the function once per table entry, so the
//! engines only ever see a native table (invariant 2).

use crate::errors;
use crate::sandbox;
use crate::values;
use nimbus_core::{Error, Location, ParamKind, ParamSpec, PluginInfo, PluginKind, Resolved, Result, Value};
use nimbus_scene::spec::{NeighbourCount, TableRule, Var};
use rhai::{Array, Dynamic, Engine, Map, NativeCallContext, Scope, AST};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A loaded script plug-in.
#[derive(Clone)]
pub struct ScriptPlugin {
    pub info: PluginInfo,
    pub file: PathBuf,
    /// Neighbourhoods a rule counts (rules only).
    pub counts: Vec<NeighbourCount>,
    engine: Arc<Engine>,
    ast: Arc<AST>,
}

impl std::fmt::Debug for ScriptPlugin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ScriptPlugin({} '{}' from {})", self.info.kind, self.info.name, self.file.display())
    }
}

/// Samples used to tabulate a script phase function.
pub const PHASE_SAMPLES: usize = 1024;

fn to_dynamic(v: &Value) -> Dynamic {
    match v {
        Value::Float(x) => Dynamic::from(*x),
        Value::Int(x) => Dynamic::from(*x),
        Value::Bool(x) => Dynamic::from(*x),
        Value::Text(x) => Dynamic::from(x.clone()),
        Value::List(x) => Dynamic::from(x.iter().map(|v| Dynamic::from(*v)).collect::<Array>()),
    }
}

impl ScriptPlugin {
    fn params_map(&self, r: &Resolved) -> Map {
        r.values.iter().map(|(k, v)| (k.as_str().into(), to_dynamic(v))).collect()
    }

    fn err(&self, e: &rhai::EvalAltResult) -> Error {
        errors::from_eval(&self.file.display().to_string(), e)
            .context(format!("{} plug-in '{}'", self.info.kind, self.info.name))
    }

    /// p(cos θ) at `PHASE_SAMPLES` evenly spaced cos θ in [−1, 1].
    pub fn tabulate_phase(&self, r: &Resolved) -> Result<Vec<f64>> {
        let p = self.params_map(r);
        let out = crate::api::tabulate_phase(PHASE_SAMPLES, |mu| {
            let v: Dynamic = self
                .engine
                .call_fn(&mut Scope::new(), &self.ast, "phase", (mu, p.clone()))
                .map_err(|e| self.err(&e))?;
            values::num(&v, &format!("phase({mu:.4})"))
        })?;
        out.map_err(|e| e.context(format!("phase plug-in '{}'", self.info.name)).in_file(&self.file))
    }

    /// The rule's truth table over the declared neighbourhoods.
    pub fn tabulate_rule(&self, r: &Resolved) -> Result<TableRule> {
        let p = self.params_map(r);
        let n = TableRule::entries_for(&self.counts)
            .ok_or_else(|| Error::new("rule neighbourhoods too large"))?;
        let radix: Vec<usize> = self.counts.iter().map(|c| c.offsets.len() + 1).collect();
        let mut table = vec![0u8; n];
        for (idx, slot) in table.iter_mut().enumerate() {
            let vars = (idx % 16) as u8;
            let mut rest = idx / 16;
            let mut nmap = Map::new();
            for (nc, r) in self.counts.iter().zip(&radix) {
                nmap.insert(nc.var.name().into(), Dynamic::from((rest % r) as i64));
                rest /= r;
            }
            let bit = |v: Var| vars & v.bit() != 0;
            let args = (bit(Var::Hum), bit(Var::Act), bit(Var::Cld), bit(Var::Ext), nmap, p.clone());
            let out: Dynamic =
                self.engine.call_fn(&mut Scope::new(), &self.ast, "rule", args).map_err(|e| self.err(&e))?;
            let m = out.clone().try_cast::<Map>().ok_or_else(|| {
                Error::new(format!(
                    "rule plug-in '{}' must return a map like #{{act: true}}, got {}",
                    self.info.name,
                    values::show(&out)
                ))
                .in_file(&self.file)
            })?;
            let mut next = vars;
            for (k, v) in &m {
                let var = Var::ALL.iter().find(|x| x.name() == k.as_str()).ok_or_else(|| {
                    Error::new(format!("rule plug-in '{}' returned unknown variable '{k}'", self.info.name))
                        .in_file(&self.file)
                })?;
                let b = values::boolean(v, &format!("rule plug-in '{}' result {k}", self.info.name))
                    .map_err(|e| e.in_file(&self.file))?;
                next = if b { next | var.bit() } else { next & !var.bit() };
            }
            *slot = next;
        }
        Ok(TableRule { counts: self.counts.clone(), table })
    }
}

/// Folders searched for script plug-ins, in order: the project's `plugins/scripts`, every entry
/// of `NIMBUS_PLUGIN_PATH` (separated like PATH), then `extra` (`--plugin-path`).
pub fn plugin_dirs(extra: &[PathBuf]) -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    let project = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../plugins/scripts");
    if project.is_dir() {
        dirs.push(project);
    } else if Path::new("plugins/scripts").is_dir() {
        dirs.push(PathBuf::from("plugins/scripts"));
    }
    if let Some(p) = std::env::var_os("NIMBUS_PLUGIN_PATH") {
        dirs.extend(std::env::split_paths(&p).filter(|d| !d.as_os_str().is_empty()));
    }
    dirs.extend(extra.iter().cloned());
    dirs
}

/// Load every `*.rhai` in `dirs` (sorted by name within a folder). A folder that does not exist
/// is an error only when named explicitly in `required`.
pub fn load_dirs(dirs: &[PathBuf], required: &[PathBuf]) -> Result<Vec<ScriptPlugin>> {
    let mut out: Vec<ScriptPlugin> = Vec::new();
    for d in dirs {
        if !d.is_dir() {
            if required.contains(d) {
                let is = if d.exists() { "is not a folder" } else { "does not exist" };
                return Err(Error::new(format!("plug-in folder '{}' {is}", d.display()))
                    .with_help("--plugin-path takes a folder of .rhai plug-ins"));
            }
            continue;
        }
        let mut files: Vec<PathBuf> = std::fs::read_dir(d)
            .map_err(|e| Error::io("list plug-in folder", d, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "rhai"))
            .collect();
        files.sort();
        for f in files {
            let p = load_file(&f)?;
            if let Some(prev) = out.iter().find(|q| q.info.kind == p.info.kind && q.info.name == p.info.name)
            {
                return Err(Error::new(format!(
                    "{} '{}' is defined twice: in {} and {}",
                    p.info.kind,
                    p.info.name,
                    prev.file.display(),
                    f.display()
                ))
                .with_help("rename one of the plug-ins"));
            }
            out.push(p);
        }
    }
    Ok(out)
}

#[derive(Default)]
struct Decl {
    info: Option<(PluginInfo, Vec<NeighbourCount>)>,
}

/// Load one plug-in file.
pub fn load_file(path: &Path) -> Result<ScriptPlugin> {
    let file = path.display().to_string();
    let src = nimbus_core::fsio::read_text(path, "plug-in")?;
    let dir = path.parent().map(|p| p.to_path_buf()).unwrap_or_default();
    let mut engine = sandbox::engine(vec![dir]);
    let decl = Arc::new(Mutex::new(Decl::default()));
    {
        let d = decl.clone();
        let f = file.clone();
        engine.register_fn("plugin", move |ctx: NativeCallContext, m: Dynamic| -> errors::RhaiResult<()> {
            let r = declaration(&m);
            match r {
                Ok(x) => {
                    d.lock().unwrap_or_else(|p| p.into_inner()).info = Some(x);
                    Ok(())
                }
                Err(e) => Err(errors::raise(&ctx, &f, e)),
            }
        });
        engine.register_fn("offsets", |ctx: NativeCallContext, n: Dynamic| -> errors::RhaiResult<Array> {
            let r = values::text(&n, "offsets name").and_then(|n| {
                crate::api::paper_offsets(&n).ok_or_else(|| {
                    Error::new(format!("no neighbourhood named '{n}'"))
                        .with_help("known: nagel1992, dobashi1998, fan2014")
                })
            });
            match r {
                Ok(v) => Ok(v
                    .into_iter()
                    .map(|o| Dynamic::from(o.iter().map(|&x| Dynamic::from(x as i64)).collect::<Array>()))
                    .collect()),
                Err(e) => Err(errors::raise(&ctx, "", e)),
            }
        });
    }
    let mut ast = engine.compile(&src).map_err(|e| errors::from_parse(&file, &e))?;
    ast.set_source(file.as_str());
    engine.run_ast(&ast).map_err(|e| errors::from_eval(&file, &e))?;
    let here = Location { file: file.clone(), line: None, column: None };
    let Some((info, counts)) = decl.lock().unwrap_or_else(|p| p.into_inner()).info.take() else {
        return Err(Error::new("this file declares no plug-in").at(here).with_help(
            "call plugin(#{kind: \"phase\", name: \"...\", doc: \"...\", params: #{...}}) and define fn phase(cos, p) (or kind \"rule\" with fn rule(hum, act, cld, ext, n, p))",
        ));
    };
    let (fname, arity) = match info.kind {
        PluginKind::Phase => ("phase", 2),
        _ => ("rule", 6),
    };
    if !ast.iter_functions().any(|f| f.name == fname && f.params.len() == arity) {
        return Err(Error::new(format!(
            "{} plug-in '{}' defines no fn {fname} with {arity} parameters",
            info.kind, info.name
        ))
        .at(here));
    }
    Ok(ScriptPlugin { info, file: path.to_path_buf(), counts, engine: Arc::new(engine), ast: Arc::new(ast) })
}

fn declaration(m: &Dynamic) -> Result<(PluginInfo, Vec<NeighbourCount>)> {
    let m = values::map(m, "plugin")?;
    values::only_keys(&m, "plugin", &["kind", "name", "doc", "params", "counts"])?;
    let kind =
        match values::text(m.get("kind").ok_or_else(|| Error::new("plugin needs 'kind'"))?, "plugin kind")?
            .as_str()
        {
            "phase" => PluginKind::Phase,
            "rule" => PluginKind::Rule,
            k => {
                return Err(Error::new(format!("script plug-ins cannot be of kind '{k}'"))
                    .with_help("script plug-ins are \"rule\" or \"phase\""))
            }
        };
    let name = values::text(m.get("name").ok_or_else(|| Error::new("plugin needs 'name'"))?, "plugin name")?;
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return Err(Error::new(format!("plug-in name '{name}' must be letters, digits, - and _")));
    }
    let doc = m.get("doc").map(|d| values::text(d, "plugin doc")).transpose()?.unwrap_or_default();
    let mut params = Vec::new();
    if let Some(p) = m.get("params") {
        for (k, spec) in values::map(p, "plugin params")? {
            params.push(param_spec(k.as_str(), &spec)?);
        }
    }
    let counts = if kind == PluginKind::Rule {
        let fan = crate::api::paper_offsets("fan2014").unwrap_or_default();
        match m.get("counts") {
            Some(c) => {
                let cm = values::map(c, "plugin counts")?;
                let mut out = Vec::new();
                for var in Var::ALL {
                    if let Some(v) = cm.get(var.name()) {
                        let a = v
                            .clone()
                            .try_cast::<Array>()
                            .ok_or_else(|| Error::new("plugin counts are arrays of offsets"))?;
                        let mut offs = Vec::new();
                        for o in a {
                            let v = values::vecn(&o, "offset", 3)?;
                            offs.push([v[0] as i32, v[1] as i32, v[2] as i32]);
                        }
                        out.push(NeighbourCount { var, offsets: offs });
                    }
                }
                if TableRule::entries_for(&out).is_none() {
                    return Err(Error::new("rule plug-in neighbourhoods are too large to tabulate"));
                }
                out
            }
            None => vec![
                NeighbourCount { var: Var::Act, offsets: fan.clone() },
                NeighbourCount { var: Var::Ext, offsets: fan },
            ],
        }
    } else {
        Vec::new()
    };
    Ok((PluginInfo { kind, name, doc, params }, counts))
}

/// An error when a parameter's declared range is reversed (min above max).
fn ordered_range<T: PartialOrd + std::fmt::Display>(what: &str, min: T, max: T) -> Result<()> {
    if min > max {
        return Err(Error::new(format!("{what}: min {min} is above max {max}"))
            .with_help("give the range as min <= max, e.g. #{default: 0.5, min: 0.0, max: 1.0}"));
    }
    Ok(())
}

/// `#{default: 0.5, min: -1, max: 1, doc: "..."}` or `#{default: "a", choices: ["a", "b"]}`.
fn param_spec(name: &str, d: &Dynamic) -> Result<ParamSpec> {
    let what = format!("plug-in parameter '{name}'");
    let m = values::map(d, &what)?;
    values::only_keys(&m, &what, &["default", "min", "max", "doc", "choices"])?;
    let def = m.get("default").ok_or_else(|| Error::new(format!("{what} needs a default")))?;
    let doc = m.get("doc").map(|x| values::text(x, &format!("{what} doc"))).transpose()?.unwrap_or_default();
    let spec = if def.is::<f64>()
        || (def.is::<i64>()
            && (m.get("min").is_some_and(|x| x.is::<f64>()) || m.get("max").is_some_and(|x| x.is::<f64>())))
    {
        let min = m
            .get("min")
            .map(|x| values::num(x, &format!("{what} min")))
            .transpose()?
            .unwrap_or(f64::NEG_INFINITY);
        let max = m
            .get("max")
            .map(|x| values::num(x, &format!("{what} max")))
            .transpose()?
            .unwrap_or(f64::INFINITY);
        ordered_range(&what, min, max)?;
        ParamSpec::float(name, values::num(def, &what)?, ParamKind::float(min, max), &doc)
    } else if def.is::<i64>() {
        let min =
            m.get("min").map(|x| values::int(x, &format!("{what} min"))).transpose()?.unwrap_or(i64::MIN);
        let max =
            m.get("max").map(|x| values::int(x, &format!("{what} max"))).transpose()?.unwrap_or(i64::MAX);
        ordered_range(&what, min, max)?;
        ParamSpec::int(name, values::int(def, &what)?, min, max, &doc)
    } else if def.is::<bool>() {
        ParamSpec::bool(name, values::boolean(def, &what)?, &doc)
    } else if def.is_string() {
        let choices: Vec<String> = match m.get("choices") {
            Some(c) => c
                .clone()
                .try_cast::<Array>()
                .ok_or_else(|| Error::new(format!("{what} choices must be an array of strings")))?
                .iter()
                .map(|x| values::text(x, &format!("{what} choice")))
                .collect::<Result<_>>()?,
            None => {
                return Err(Error::new(format!("{what} is a string; list its allowed values in 'choices'")))
            }
        };
        let words: Vec<&str> = choices.iter().map(|s| s.as_str()).collect();
        ParamSpec::choice(name, &values::text(def, &what)?, &words, &doc)
    } else {
        return Err(Error::new(format!(
            "{what} default {} must be a number, bool or string",
            values::show(def)
        )));
    };
    spec.kind.check(&spec.default).map_err(|e| Error::new(format!("{what}: default {e}")))?;
    Ok(spec)
}
