//! Converting script values to numbers, vectors and plug-in parameters, with errors that show the
//! offending value and what is allowed; and time-varying values (constants, keyframes, or
//! functions of time sampled before the engines run).

use nimbus_core::{Error, Params, Result, Value};
use rhai::{Array, Dynamic, FnPtr, Map};

/// A short display of a script value with its type, for messages.
pub fn show(d: &Dynamic) -> String {
    let t = d.type_name();
    let t = match t {
        "i64" => "integer",
        "f64" => "number",
        "bool" => "bool",
        "alloc::string::String" | "string" | "ImmutableString" => "string",
        "array" => "array",
        "map" => "map",
        "Fn" => "function",
        "()" => "nothing",
        // A value of the scene API (keyframes, ...): its own name, not the Rust path.
        _ => t.rsplit("::").next().unwrap_or(t),
    };
    if t == "Keyframes" {
        return "keyframes (this setting takes a constant, not keys(...))".into();
    }
    let mut s = d.to_string();
    if t == "nothing" {
        // `()` printed as "" read as "got  (())": a function that returned no value.
        s = "no value".into();
    }
    if t.chars().next().is_some_and(|c| c.is_ascii_uppercase()) && s.contains("::") {
        s = t.to_string();
    }
    if d.is_string() {
        s = format!("\"{s}\"");
    }
    if s.len() > 60 {
        s.truncate(57);
        s.push_str("...");
    }
    format!("{s} ({t})")
}

pub fn num(d: &Dynamic, what: &str) -> Result<f64> {
    if let Some(f) = d.clone().try_cast::<f64>() {
        if !f.is_finite() {
            return Err(Error::new(format!("{what} is {f}; it must be a finite number")));
        }
        return Ok(f);
    }
    if let Some(i) = d.clone().try_cast::<i64>() {
        return Ok(i as f64);
    }
    Err(Error::new(format!("{what} must be a number, got {}", show(d))))
}

/// A number in [lo, hi].
pub fn num_in(d: &Dynamic, what: &str, lo: f64, hi: f64) -> Result<f64> {
    let v = num(d, what)?;
    if !(lo..=hi).contains(&v) {
        return Err(Error::new(format!(
            "{what} = {} is out of range; allowed: {} to {}",
            show_num(v),
            show_num(lo),
            show_num(hi)
        )));
    }
    Ok(v)
}

/// A number for a message: as written for ordinary magnitudes, in exponent form for huge or
/// tiny ones (1e300 printed in full is 301 digits).
pub fn show_num(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && a.is_finite() && !(1e-4..1e9).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

pub fn int(d: &Dynamic, what: &str) -> Result<i64> {
    if let Some(i) = d.clone().try_cast::<i64>() {
        return Ok(i);
    }
    if let Some(f) = d.clone().try_cast::<f64>() {
        if f.fract() == 0.0 && f.abs() < 9e15 {
            return Ok(f as i64);
        }
    }
    Err(Error::new(format!("{what} must be a whole number, got {}", show(d))))
}

pub fn int_in(d: &Dynamic, what: &str, lo: i64, hi: i64) -> Result<i64> {
    let v = int(d, what)?;
    if v < lo || v > hi {
        return Err(Error::new(format!("{what} = {v} is out of range; allowed: {lo} to {hi}")));
    }
    Ok(v)
}

pub fn boolean(d: &Dynamic, what: &str) -> Result<bool> {
    d.clone()
        .try_cast::<bool>()
        .ok_or_else(|| Error::new(format!("{what} must be true or false, got {}", show(d))))
}

pub fn text(d: &Dynamic, what: &str) -> Result<String> {
    if d.is_string() {
        return Ok(d.to_string());
    }
    Err(Error::new(format!("{what} must be a string, got {}", show(d))))
}

/// A list of `n` numbers (`n == 0`: any length).
pub fn vecn(d: &Dynamic, what: &str, n: usize) -> Result<Vec<f64>> {
    let Some(a) = d.clone().try_cast::<Array>() else {
        // An example of the length asked for.
        let example = match n {
            0 | 3 => "[1.0, 2.0, 3.0]".to_string(),
            n => format!("[{}]", (1..=n).map(|i| format!("{i}.0")).collect::<Vec<_>>().join(", ")),
        };
        let count = if n == 0 { String::new() } else { format!("{n} ") };
        return Err(Error::new(format!(
            "{what} must be an array of {count}numbers like {example}, got {}",
            show(d)
        )));
    };
    if n > 0 && a.len() != n {
        return Err(Error::new(format!("{what} must have {n} numbers, got {} ({})", a.len(), show(d))));
    }
    a.iter().enumerate().map(|(i, x)| num(x, &format!("{what}[{i}]"))).collect()
}

pub fn vec3(d: &Dynamic, what: &str) -> Result<[f64; 3]> {
    let v = vecn(d, what, 3)?;
    Ok([v[0], v[1], v[2]])
}

pub fn map(d: &Dynamic, what: &str) -> Result<Map> {
    d.clone()
        .try_cast::<Map>()
        .ok_or_else(|| Error::new(format!("{what} must be a map like #{{key: value}}, got {}", show(d))))
}

/// Refuse keys of `m` that are not in `known`.
pub fn only_keys(m: &Map, what: &str, known: &[&str]) -> Result<()> {
    for k in m.keys() {
        if !known.contains(&k.as_str()) {
            return Err(Error::new(format!("{what} has no setting '{k}'"))
                .with_help(format!("its settings are: {}", known.join(", "))));
        }
    }
    Ok(())
}

/// Script parameters of a plug-in (`#{g: 0.5}`) as unchecked [`Params`].
pub fn params(d: &Dynamic, what: &str) -> Result<Params> {
    let m = map(d, what)?;
    let mut p = Params::new();
    for (k, v) in m {
        p.insert(k.as_str(), value(&v, &format!("{what}.{k}"))?);
    }
    Ok(p)
}

/// A script value as a parameter [`Value`].
pub fn value(d: &Dynamic, what: &str) -> Result<Value> {
    if let Some(i) = d.clone().try_cast::<i64>() {
        return Ok(Value::Int(i));
    }
    if let Some(f) = d.clone().try_cast::<f64>() {
        return Ok(Value::Float(f));
    }
    if let Some(b) = d.clone().try_cast::<bool>() {
        return Ok(Value::Bool(b));
    }
    if d.is_string() {
        return Ok(Value::Text(d.to_string()));
    }
    if d.is_array() {
        return Ok(Value::List(vecn(d, what, 0)?));
    }
    Err(Error::new(format!(
        "{what} is {}; parameters are numbers, bools, strings or arrays of numbers",
        show(d)
    )))
}

/// Keyframes `(time, value)`, sorted by time, interpolated linearly and held outside.
#[derive(Debug, Clone)]
pub struct Keyframes(pub Vec<(f64, Vec<f64>)>);

impl Keyframes {
    /// Build from `[[t, v], ...]` where v is a number or an array of numbers.
    pub fn from_array(a: &Array) -> Result<Keyframes> {
        if a.is_empty() {
            return Err(Error::new("keys([...]) needs at least one [time, value] pair"));
        }
        let mut out: Vec<(f64, Vec<f64>)> = Vec::with_capacity(a.len());
        for (i, k) in a.iter().enumerate() {
            let pair =
                k.clone().try_cast::<Array>().filter(|p| p.len() == 2).ok_or_else(|| {
                    Error::new(format!("keyframe {i} must be [time, value], got {}", show(k)))
                })?;
            let t = num(&pair[0], &format!("keyframe {i} time"))?;
            let v = if pair[1].is_array() {
                vecn(&pair[1], &format!("keyframe {i} value"), 0)?
            } else {
                vec![num(&pair[1], &format!("keyframe {i} value"))?]
            };
            if let Some((pt, pv)) = out.last() {
                if t <= *pt {
                    return Err(Error::new(format!(
                        "keyframe {i} time {t} is not after the previous one ({pt})"
                    ))
                    .with_help("list keyframes in increasing time"));
                }
                if pv.len() != v.len() {
                    return Err(Error::new(format!(
                        "keyframe {i} has {} numbers, the previous one {}",
                        v.len(),
                        pv.len()
                    )));
                }
            }
            out.push((t, v));
        }
        Ok(Keyframes(out))
    }

    pub fn at(&self, t: f64) -> Vec<f64> {
        let k = &self.0;
        if t <= k[0].0 {
            return k[0].1.clone();
        }
        for w in k.windows(2) {
            let ((t0, v0), (t1, v1)) = (&w[0], &w[1]);
            if t <= *t1 {
                let a = (t - t0) / (t1 - t0);
                return v0.iter().zip(v1).map(|(x, y)| x + a * (y - x)).collect();
            }
        }
        k[k.len() - 1].1.clone()
    }
}

/// A value that may change over scene time.
#[derive(Debug, Clone)]
pub enum TimeVal {
    Const(Vec<f64>),
    Keys(Keyframes),
    Func(FnPtr),
}

impl TimeVal {
    /// Read a script value of `n` numbers (1 = a scalar) that may be a constant, `keys([...])` or
    /// a function of time `|t| ...`.
    pub fn from_dynamic(d: &Dynamic, what: &str, n: usize) -> Result<TimeVal> {
        if let Some(f) = d.clone().try_cast::<FnPtr>() {
            return Ok(TimeVal::Func(f));
        }
        if let Some(k) = d.clone().try_cast::<Keyframes>() {
            if k.0[0].1.len() != n {
                return Err(Error::new(format!(
                    "{what} keyframes hold {} numbers each; {what} needs {n}",
                    k.0[0].1.len()
                )));
            }
            return Ok(TimeVal::Keys(k));
        }
        Ok(TimeVal::Const(numbers(d, what, n)?))
    }

    pub fn is_const(&self) -> bool {
        matches!(self, TimeVal::Const(_))
    }
}

/// `n` numbers from a scalar (n = 1) or an array.
pub fn numbers(d: &Dynamic, what: &str, n: usize) -> Result<Vec<f64>> {
    if n == 1 {
        Ok(vec![num(d, what)?])
    } else {
        vecn(d, what, n)
    }
}

#[cfg(test)]
mod show_tests {
    #[test]
    fn numbers_in_messages_stay_short() {
        use super::show_num;
        assert_eq!(show_num(1e300), "1e300");
        assert_eq!(show_num(-2.5e-7), "-2.5e-7");
        assert_eq!(show_num(0.0), "0");
        assert_eq!(show_num(1e6), "1000000");
        assert_eq!(show_num(0.25), "0.25");
        assert_eq!(show_num(f64::NAN), "NaN");
        // What a function that returns nothing gives (it read "got  (())").
        assert_eq!(super::show(&rhai::Dynamic::UNIT), "no value (nothing)");
        assert_eq!(super::show(&rhai::Dynamic::from(2.5f64)), "2.5 (number)");
    }
}
