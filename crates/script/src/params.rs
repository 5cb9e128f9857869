//! `param("name", default)`: a typed script constant the user may override with
//! `--set name=value`. The default's type is the parameter's type; vectors are written `x,y,z`.

use crate::api::Ctx;
use crate::values;
use nimbus_core::{Error, Location, Result};
use rhai::{Array, Dynamic};

/// Declare a parameter and return its value (the `--set` override, parsed to the default's
/// type, or the default).
pub fn declare(c: &Ctx, name: &Dynamic, default: &Dynamic, loc: Location) -> Result<Dynamic> {
    let name = values::text(name, "param name")?;
    if name.is_empty() || !name.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '_') {
        return Err(Error::new(format!("param name '{name}' must be letters, digits and _")));
    }
    let kind = type_word(default).ok_or_else(|| {
        Error::new(format!(
            "param '{name}' default {} is not a number, bool, string or array of numbers",
            values::show(default)
        ))
    })?;
    if let Some(a) = default.clone().try_cast::<Array>() {
        for (i, x) in a.iter().enumerate() {
            values::num(x, &format!("param '{name}' default[{i}]"))?;
        }
    }
    {
        let mut b = c.state.lock().unwrap_or_else(|p| p.into_inner());
        // Declared again (a module and the script may share a name): the same kind, or a
        // `--set` value could not mean both.
        if let Some((first, at)) = b.params.get(&name) {
            let was = type_word(first).unwrap_or("value");
            let numeric = |k: &str| k == "number" || k == "whole number";
            if was != kind && !(numeric(was) && numeric(kind)) {
                return Err(Error::new(format!(
                    "param '{name}' is declared as a {kind} here but as a {was} at {at}"
                ))
                .with_help("give one name one kind of value, or rename one of them"));
            }
        }
        b.params.entry(name.clone()).or_insert_with(|| (default.clone(), loc));
    }
    match c.sets.get(&name) {
        None => Ok(default.clone()),
        Some(text) => parse_as(text, default).map_err(|allowed| {
            Error::new(format!("--set {name}={text}: '{text}' is not {allowed}"))
                .with_help(format!("param '{name}' is a {kind} (default {})", shown_default(default)))
        }),
    }
}

fn type_word(d: &Dynamic) -> Option<&'static str> {
    if d.is::<i64>() {
        Some("whole number")
    } else if d.is::<f64>() {
        Some("number")
    } else if d.is::<bool>() {
        Some("bool")
    } else if d.is_string() {
        Some("string")
    } else if d.is_array() {
        Some("list of numbers")
    } else {
        None
    }
}

fn shown_default(d: &Dynamic) -> String {
    if d.is_string() {
        format!("\"{d}\"")
    } else if let Some(a) = d.clone().try_cast::<Array>() {
        a.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(",")
    } else {
        d.to_string()
    }
}

/// Parse `text` to the type of `default`; on failure, say what was expected.
fn parse_as(text: &str, default: &Dynamic) -> std::result::Result<Dynamic, String> {
    let t = text.trim();
    if default.is::<i64>() {
        return t.parse::<i64>().map(Dynamic::from).map_err(|_| "a whole number".to_string());
    }
    if default.is::<f64>() {
        return t
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .map(Dynamic::from)
            .ok_or_else(|| "a finite number".to_string());
    }
    if default.is::<bool>() {
        return match t {
            "true" | "yes" | "on" | "1" => Ok(Dynamic::from(true)),
            "false" | "no" | "off" | "0" => Ok(Dynamic::from(false)),
            _ => Err("true or false".to_string()),
        };
    }
    if default.is_string() {
        return Ok(Dynamic::from(text.to_string()));
    }
    if let Some(a) = default.clone().try_cast::<Array>() {
        let want = a.len();
        let nums: std::result::Result<Vec<f64>, _> = t
            .trim_matches(|ch| ch == '[' || ch == ']')
            .split(',')
            .map(|p| p.trim().parse::<f64>().map_err(|_| ()))
            .collect();
        let expect = if want > 0 {
            format!("{want} numbers written x,y,z")
        } else {
            "numbers written a,b,c".to_string()
        };
        let nums = nums.map_err(|_| expect.clone())?;
        if (want > 0 && nums.len() != want) || nums.iter().any(|v| !v.is_finite()) {
            return Err(expect);
        }
        // Keep integer-ness of an all-integer default so scripts can index with the values.
        let ints = a.iter().all(|x| x.is::<i64>()) && nums.iter().all(|v| v.fract() == 0.0);
        return Ok(Dynamic::from(
            nums.into_iter()
                .map(|v| if ints { Dynamic::from(v as i64) } else { Dynamic::from(v) })
                .collect::<Array>(),
        ));
    }
    Err("a supported value".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_by_default_type() {
        assert_eq!(parse_as("3", &Dynamic::from(1i64)).unwrap().as_int().unwrap(), 3);
        assert!(parse_as("3.5", &Dynamic::from(1i64)).is_err());
        assert_eq!(parse_as("3.5", &Dynamic::from(1.0f64)).unwrap().as_float().unwrap(), 3.5);
        assert!(parse_as("abc", &Dynamic::from(1.0f64)).is_err());
        assert!(parse_as("nan", &Dynamic::from(1.0f64)).is_err());
        assert!(parse_as("yes", &Dynamic::from(false)).unwrap().as_bool().unwrap());
        let v = parse_as("1,2.5,-3", &Dynamic::from(vec![Dynamic::from(0.0f64); 3])).unwrap();
        assert_eq!(v.into_array().unwrap().len(), 3);
        assert!(parse_as("1,2", &Dynamic::from(vec![Dynamic::from(0.0f64); 3])).is_err());
    }
}
