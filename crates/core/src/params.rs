//! Plug-in parameters, checked by name, type and range when a plug-in is created (the way
//! pbrt-v4 and Mitsuba 3 create plug-ins by name from a parameter set).

use crate::{Error, Result};
use std::collections::BTreeMap;
use std::fmt;

/// The kinds of plug-in the registry knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum PluginKind {
    Rule,
    Kernel,
    Phase,
    LightModel,
    Renderer,
}

impl PluginKind {
    pub fn name(self) -> &'static str {
        match self {
            PluginKind::Rule => "rule",
            PluginKind::Kernel => "kernel",
            PluginKind::Phase => "phase",
            PluginKind::LightModel => "light",
            PluginKind::Renderer => "renderer",
        }
    }
}

impl fmt::Display for PluginKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A parameter value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Float(f64),
    Int(i64),
    Bool(bool),
    Text(String),
    /// A list of numbers (offsets, table values, vectors).
    List(Vec<f64>),
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            // Defaults often come from f32 fields: print those as the f32 they are (0.002, not
            // 0.0020000000949949026); any other value with its full f64 digits.
            Value::Float(v) if (*v as f32) as f64 == *v => write!(f, "{}", *v as f32),
            Value::Float(v) => write!(f, "{v}"),
            Value::Int(v) => write!(f, "{v}"),
            Value::Bool(v) => write!(f, "{v}"),
            Value::Text(v) => write!(f, "{v:?}"),
            Value::List(v) => {
                write!(f, "[")?;
                for (i, x) in v.iter().enumerate() {
                    if i > 0 {
                        write!(f, ", ")?;
                    }
                    write!(f, "{x}")?;
                }
                write!(f, "]")
            }
        }
    }
}

/// Type and allowed range of a parameter.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamKind {
    /// A real in the interval from `min` to `max`; `open` ends exclude the bound.
    Float {
        min: f64,
        max: f64,
        min_open: bool,
        max_open: bool,
    },
    Int {
        min: i64,
        max: i64,
    },
    Bool,
    /// One of a fixed set of words.
    Choice(Vec<String>),
    /// A list of numbers with a length range.
    List {
        min_len: usize,
        max_len: usize,
    },
}

impl ParamKind {
    /// Closed interval [min, max].
    pub fn float(min: f64, max: f64) -> ParamKind {
        ParamKind::Float { min, max, min_open: false, max_open: false }
    }
    /// Open interval (min, max).
    pub fn float_open(min: f64, max: f64) -> ParamKind {
        ParamKind::Float { min, max, min_open: true, max_open: true }
    }
    pub fn choice(words: &[&str]) -> ParamKind {
        ParamKind::Choice(words.iter().map(|s| s.to_string()).collect())
    }

    /// [`ParamKind::describe`] after "is not" or "takes": with an article where English
    /// wants one ("a real in [0, 1]", "one of auto, 1, 2", "true or false").
    pub fn expected(&self) -> String {
        match self {
            ParamKind::Bool | ParamKind::Choice(_) => self.describe(),
            ParamKind::Int { .. } => format!("an {}", self.describe()),
            _ => format!("a {}", self.describe()),
        }
    }

    /// The allowed values, as shown in `nimbus plugins` and error messages.
    pub fn describe(&self) -> String {
        match self {
            ParamKind::Float { min, max, min_open, max_open } => format!(
                "real in {}{min}, {max}{}",
                if *min_open { "(" } else { "[" },
                if *max_open { ")" } else { "]" }
            ),
            ParamKind::Int { min, max } => format!("integer in [{min}, {max}]"),
            ParamKind::Bool => "true or false".into(),
            ParamKind::Choice(c) => format!("one of {}", c.join(", ")),
            ParamKind::List { min_len, max_len } => format!("list of {min_len} to {max_len} numbers"),
        }
    }

    /// Check and normalise a value (integers are accepted for reals; text is parsed).
    pub fn check(&self, v: &Value) -> std::result::Result<Value, String> {
        let v = match (self, v) {
            (_, Value::Text(s)) if !matches!(self, ParamKind::Choice(_)) => parse_text(self, s)?,
            _ => v.clone(),
        };
        match (self, &v) {
            (ParamKind::Float { min, max, min_open, max_open }, Value::Float(_) | Value::Int(_)) => {
                let x = match v {
                    Value::Float(x) => x,
                    Value::Int(i) => i as f64,
                    _ => unreachable!(),
                };
                let lo_ok = if *min_open { x > *min } else { x >= *min };
                let hi_ok = if *max_open { x < *max } else { x <= *max };
                if x.is_nan() || !lo_ok || !hi_ok {
                    return Err(format!("{x} is not {}", self.expected()));
                }
                Ok(Value::Float(x))
            }
            (ParamKind::Int { min, max }, Value::Int(i)) => {
                if i < min || i > max {
                    return Err(format!("{i} is not {}", self.expected()));
                }
                Ok(v)
            }
            (ParamKind::Int { .. }, Value::Float(x)) if x.fract() == 0.0 && x.abs() < 9e15 => {
                self.check(&Value::Int(*x as i64))
            }
            (ParamKind::Bool, Value::Bool(_)) => Ok(v),
            // A choice with "on" and "off" takes booleans for them (a switch that grew an "auto").
            (ParamKind::Choice(c), Value::Bool(b)) if switch(c) => {
                Ok(Value::Text(if *b { "on" } else { "off" }.into()))
            }
            // A choice of numbers (`res`, `sky_res`, `sky_dirs`) takes them as numbers too.
            (ParamKind::Choice(c), Value::Int(_) | Value::Float(_)) => {
                numeric_word(c, &v).map(Value::Text).ok_or_else(|| format!("{v} is not {}", self.expected()))
            }
            (ParamKind::Choice(c), Value::Text(s)) => {
                if c.iter().any(|w| w == s) {
                    Ok(v)
                } else if let (true, Ok(Value::Bool(b))) = (switch(c), parse_text(&ParamKind::Bool, s)) {
                    Ok(Value::Text(if b { "on" } else { "off" }.into()))
                } else {
                    Err(format!("'{s}' is not {}", self.describe()))
                }
            }
            (ParamKind::List { min_len, max_len }, Value::List(l)) => {
                if l.len() < *min_len || l.len() > *max_len {
                    return Err(format!("a list of {} numbers is not {}", l.len(), self.expected()));
                }
                if l.iter().any(|x| !x.is_finite()) {
                    return Err("the list holds a number that is not finite".into());
                }
                Ok(v)
            }
            (k, v) => Err(format!("{v} is not {}", k.expected())),
        }
    }
}

/// The word of choice `c` that the integer value `v` spells (`2` for "2"), if any.
fn numeric_word(c: &[String], v: &Value) -> Option<String> {
    let i = match *v {
        Value::Int(i) => i,
        Value::Float(x) if x.fract() == 0.0 && x.abs() < 9e15 => x as i64,
        _ => return None,
    };
    let w = i.to_string();
    c.contains(&w).then_some(w)
}

/// Whether a choice is a switch with more settings: it has "on" and "off".
fn switch(c: &[String]) -> bool {
    c.iter().any(|w| w == "on") && c.iter().any(|w| w == "off")
}

fn parse_text(kind: &ParamKind, s: &str) -> std::result::Result<Value, String> {
    let s = s.trim();
    let not = || format!("'{s}' is not {}", kind.expected());
    match kind {
        ParamKind::Float { .. } => s.parse::<f64>().map(Value::Float).map_err(|_| not()),
        ParamKind::Int { .. } => s.parse::<i64>().map(Value::Int).map_err(|_| not()),
        ParamKind::Bool => match s {
            "true" | "1" | "yes" | "on" => Ok(Value::Bool(true)),
            "false" | "0" | "no" | "off" => Ok(Value::Bool(false)),
            _ => Err(not()),
        },
        ParamKind::List { .. } => s
            .trim_matches(|c| c == '[' || c == ']')
            .split(',')
            .filter(|t| !t.trim().is_empty())
            .map(|t| t.trim().parse::<f64>().map_err(|_| not()))
            .collect::<std::result::Result<Vec<_>, _>>()
            .map(Value::List),
        ParamKind::Choice(_) => Ok(Value::Text(s.to_string())),
    }
}

/// One declared parameter of a plug-in.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    pub name: String,
    pub kind: ParamKind,
    pub default: Value,
    pub doc: String,
}

impl ParamSpec {
    pub fn new(name: &str, kind: ParamKind, default: Value, doc: &str) -> ParamSpec {
        ParamSpec { name: name.into(), kind, default, doc: doc.into() }
    }
    pub fn float(name: &str, default: f64, kind: ParamKind, doc: &str) -> ParamSpec {
        ParamSpec::new(name, kind, Value::Float(default), doc)
    }
    pub fn int(name: &str, default: i64, min: i64, max: i64, doc: &str) -> ParamSpec {
        ParamSpec::new(name, ParamKind::Int { min, max }, Value::Int(default), doc)
    }
    pub fn bool(name: &str, default: bool, doc: &str) -> ParamSpec {
        ParamSpec::new(name, ParamKind::Bool, Value::Bool(default), doc)
    }
    pub fn choice(name: &str, default: &str, words: &[&str], doc: &str) -> ParamSpec {
        ParamSpec::new(name, ParamKind::choice(words), Value::Text(default.into()), doc)
    }
}

/// What the registry knows of a plug-in: its kind, name, one line of doc and parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct PluginInfo {
    pub kind: PluginKind,
    pub name: String,
    pub doc: String,
    pub params: Vec<ParamSpec>,
}

impl PluginInfo {
    /// Check `given` against the declared parameters: unknown names, wrong types and
    /// out-of-range values are errors naming the plug-in and the parameter.
    pub fn resolve(&self, given: &Params) -> Result<Resolved> {
        let mut values = BTreeMap::new();
        for (k, v) in &given.0 {
            let Some(spec) = self.params.iter().find(|p| &p.name == k) else {
                let known: Vec<&str> = self.params.iter().map(|p| p.name.as_str()).collect();
                return Err(Error::new(format!("{} '{}' has no parameter '{k}'", self.kind, self.name))
                    .with_help(if known.is_empty() {
                        "it takes no parameters".to_string()
                    } else {
                        format!("its parameters are: {}", known.join(", "))
                    }));
            };
            let v =
                spec.kind.check(v).map_err(|m| {
                    Error::new(format!("{} '{}', parameter '{k}': {m}", self.kind, self.name))
                        .with_help(format!("'{k}' takes {}: {}", spec.kind.expected(), spec.doc))
                })?;
            values.insert(k.clone(), v);
        }
        for p in &self.params {
            values.entry(p.name.clone()).or_insert_with(|| p.default.clone());
        }
        Ok(Resolved { plugin: self.name.clone(), values })
    }
}

/// Parameters as the user gave them, not yet checked.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Params(pub BTreeMap<String, Value>);

impl Params {
    pub fn new() -> Params {
        Params::default()
    }
    pub fn with(mut self, key: &str, v: Value) -> Params {
        self.0.insert(key.into(), v);
        self
    }
    pub fn insert(&mut self, key: &str, v: Value) {
        self.0.insert(key.into(), v);
    }
    /// Parse `KEY=VALUE` (value kept as text, typed when checked against a spec).
    pub fn parse_kv(&mut self, kv: &str) -> Result<()> {
        let (k, v) = kv.split_once('=').ok_or_else(|| {
            Error::new(format!("'{kv}' is not KEY=VALUE"))
                .with_help("write parameters as name=value, e.g. t_ext=3")
        })?;
        let k = k.trim();
        if k.is_empty() {
            return Err(Error::new(format!("'{kv}' has an empty parameter name")));
        }
        self.0.insert(k.to_string(), Value::Text(v.trim().to_string()));
        Ok(())
    }
}

/// Checked parameters with every default filled in.
#[derive(Debug, Clone, PartialEq)]
pub struct Resolved {
    pub plugin: String,
    pub values: BTreeMap<String, Value>,
}

impl Resolved {
    fn get(&self, k: &str) -> &Value {
        // Only names declared by the plug-in reach here (resolve fills every default), so a miss
        // is a programming error in the plug-in itself.
        self.values
            .get(k)
            .unwrap_or_else(|| panic!("plug-in '{}' read undeclared parameter '{k}'", self.plugin))
    }
    pub fn f64(&self, k: &str) -> f64 {
        match self.get(k) {
            Value::Float(v) => *v,
            Value::Int(v) => *v as f64,
            v => panic!("parameter '{k}' of '{}' is {v}, not a number", self.plugin),
        }
    }
    pub fn f32(&self, k: &str) -> f32 {
        self.f64(k) as f32
    }
    pub fn i64(&self, k: &str) -> i64 {
        match self.get(k) {
            Value::Int(v) => *v,
            v => panic!("parameter '{k}' of '{}' is {v}, not an integer", self.plugin),
        }
    }
    pub fn bool(&self, k: &str) -> bool {
        match self.get(k) {
            Value::Bool(v) => *v,
            v => panic!("parameter '{k}' of '{}' is {v}, not a bool", self.plugin),
        }
    }
    pub fn text(&self, k: &str) -> &str {
        match self.get(k) {
            Value::Text(v) => v,
            v => panic!("parameter '{k}' of '{}' is {v}, not text", self.plugin),
        }
    }
    pub fn list(&self, k: &str) -> &[f64] {
        match self.get(k) {
            Value::List(v) => v,
            v => panic!("parameter '{k}' of '{}' is {v}, not a list", self.plugin),
        }
    }
}

/// A constructor registered under a name: the plug-in's declared parameters and a function
/// from checked parameters to the plug-in value.
pub struct Entry<T> {
    pub info: PluginInfo,
    pub create: Constructor<T>,
}

/// Builds a plug-in value from checked parameters.
pub type Constructor<T> = std::sync::Arc<dyn Fn(&Resolved) -> Result<T> + Send + Sync>;

impl<T> Clone for Entry<T> {
    fn clone(&self) -> Self {
        Entry { info: self.info.clone(), create: self.create.clone() }
    }
}

impl<T> Entry<T> {
    pub fn new(
        info: PluginInfo,
        create: impl Fn(&Resolved) -> Result<T> + Send + Sync + 'static,
    ) -> Entry<T> {
        Entry { info, create: std::sync::Arc::new(create) }
    }
}

/// An explicit, ordered list of the plug-ins of one kind.
pub struct Catalog<T> {
    pub kind: PluginKind,
    entries: Vec<Entry<T>>,
}

impl<T> Clone for Catalog<T> {
    fn clone(&self) -> Self {
        Catalog { kind: self.kind, entries: self.entries.clone() }
    }
}

impl<T> Catalog<T> {
    pub fn new(kind: PluginKind, entries: Vec<Entry<T>>) -> Catalog<T> {
        Catalog { kind, entries }
    }

    /// Add a plug-in; a name already taken is an error (script plug-ins cannot shadow natives).
    pub fn add(&mut self, e: Entry<T>) -> Result<()> {
        if self.find(&e.info.name).is_some() {
            return Err(Error::new(format!("a {} named '{}' is already registered", self.kind, e.info.name))
                .with_help("choose another name for the plug-in"));
        }
        self.entries.push(e);
        Ok(())
    }

    pub fn find(&self, name: &str) -> Option<&Entry<T>> {
        self.entries.iter().find(|e| e.info.name == name)
    }

    pub fn infos(&self) -> impl Iterator<Item = &PluginInfo> {
        self.entries.iter().map(|e| &e.info)
    }

    pub fn names(&self) -> Vec<&str> {
        self.entries.iter().map(|e| e.info.name.as_str()).collect()
    }

    /// Create a plug-in by name from unchecked parameters.
    pub fn create(&self, name: &str, params: &Params) -> Result<T> {
        let e = self.find(name).ok_or_else(|| {
            Error::new(format!("unknown {} '{name}'", self.kind)).with_help(format!(
                "known {}s: {} (see `nimbus plugins`)",
                self.kind,
                self.names().join(", ")
            ))
        })?;
        let r = e.info.resolve(params)?;
        (e.create)(&r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info() -> PluginInfo {
        PluginInfo {
            kind: PluginKind::Phase,
            name: "henyey-greenstein".into(),
            doc: "HG".into(),
            params: vec![ParamSpec::float("g", 0.0, ParamKind::float_open(-1.0, 1.0), "asymmetry")],
        }
    }

    #[test]
    fn floats_from_f32_defaults_print_short() {
        assert_eq!(Value::Float(0.002f32 as f64).to_string(), "0.002");
        assert_eq!(Value::Float(0.1f32 as f64).to_string(), "0.1");
        assert_eq!(Value::Float(2.0).to_string(), "2");
        // A value an f32 cannot hold keeps its f64 digits.
        assert_eq!(Value::Float(0.1).to_string(), "0.1");
        assert_eq!(Value::Float(1.0 / 3.0).to_string(), "0.3333333333333333");
    }

    #[test]
    fn resolve_checks_names_types_ranges() {
        let i = info();
        assert_eq!(i.resolve(&Params::new()).unwrap().f64("g"), 0.0);
        let r = i.resolve(&Params::new().with("g", Value::Text("0.5".into()))).unwrap();
        assert_eq!(r.f64("g"), 0.5);
        let e = i.resolve(&Params::new().with("g", Value::Float(1.0))).unwrap_err();
        assert!(e.message.contains("henyey-greenstein") && e.message.contains("'g'"), "{e}");
        let e = i.resolve(&Params::new().with("h", Value::Float(0.0))).unwrap_err();
        assert!(e.message.contains("no parameter 'h'"), "{e}");
        assert!(i.resolve(&Params::new().with("g", Value::Float(f64::NAN))).is_err());
        assert!(i.resolve(&Params::new().with("g", Value::Bool(true))).is_err());
    }

    #[test]
    fn switch_choices_take_booleans() {
        let sw = ParamKind::choice(&["auto", "on", "off"]);
        assert_eq!(sw.check(&Value::Bool(true)), Ok(Value::Text("on".into())));
        assert_eq!(sw.check(&Value::Bool(false)), Ok(Value::Text("off".into())));
        assert_eq!(sw.check(&Value::Text("false".into())), Ok(Value::Text("off".into())));
        assert_eq!(sw.check(&Value::Text("auto".into())), Ok(Value::Text("auto".into())));
        assert!(sw.check(&Value::Text("maybe".into())).is_err());
        // Other choices do not.
        let other = ParamKind::choice(&["exact", "harris"]);
        assert!(other.check(&Value::Bool(true)).is_err());
        assert!(other.check(&Value::Text("true".into())).is_err());
    }

    #[test]
    fn numeric_choices_take_numbers() {
        let res = ParamKind::choice(&["auto", "1", "2"]);
        assert_eq!(res.check(&Value::Int(2)), Ok(Value::Text("2".into())));
        assert_eq!(res.check(&Value::Float(1.0)), Ok(Value::Text("1".into())));
        assert_eq!(res.check(&Value::Text("2".into())), Ok(Value::Text("2".into())));
        assert!(res.check(&Value::Int(3)).is_err());
        assert!(res.check(&Value::Float(1.5)).is_err());
        assert!(res.check(&Value::Float(f64::NAN)).is_err());
        assert!(ParamKind::choice(&["exact", "harris"]).check(&Value::Int(1)).is_err());
    }
}
