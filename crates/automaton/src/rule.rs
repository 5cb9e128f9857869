//! Transition rules as plain data (paper eqs. 1–8): the neighbour offsets of f_act and f_ext,
//! the disappearing time T_ext and the boundary treatment. A [`RuleSpec`] is compiled once into
//! the word-parallel kernel ([`crate::kernel`]); the byte-per-cell [`crate::reference`] reads it
//! directly.
//!
//! # Extinction countdown (T_ext)
//!
//! The paper says only that "while ext is 1, cld will become 0 through time T_ext". nimbus defines:
//!
//! * `ext` fires by eq. 7, with one addition: a cell whose countdown is running cannot fire again
//!   (the countdown does **not** restart). `ext(t+1) = ¬ext ∧ cld ∧ ¬dying ∧ f_ext`.
//! * When `ext(t) = 1` the countdown starts: the cell's `cld` turns 0 at step `t + T_ext`, whatever
//!   `act` does meanwhile. In between the cell is *dying*: `cld = 1`, `ext = 0`, `timer` holds
//!   the steps left until `cld` turns 0 (`T_ext − 1` at `t + 1`, down to 1 at `t + T_ext − 1`).
//! * A dying cell keeps its cloud, does not pass the ext wave on (its `ext` is 0), and cannot be
//!   re-triggered. When `cld` turns 0 the timer is 0 and the cell is an ordinary empty cell again.
//!
//! With `T_ext = 1` the timer is never used and the rule is exactly eq. 8:
//! `cld(t+1) = ¬ext(t) ∧ (cld(t) ∨ act(t))`.

use nimbus_core::{Error, Result};
use serde::{Deserialize, Serialize};

/// What a neighbour term that falls outside the grid contributes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Boundary {
    /// Paper §2.3: out-of-grid terms are removed from the OR (the same as zero padding).
    #[default]
    Removed,
    /// Toroidal wrap on every axis.
    Periodic,
}

impl Boundary {
    pub fn parse(s: &str) -> Result<Boundary> {
        match s {
            "removed" => Ok(Boundary::Removed),
            "periodic" => Ok(Boundary::Periodic),
            _ => Err(Error::new(format!("unknown boundary '{s}'")).with_help("use 'removed' or 'periodic'")),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Boundary::Removed => "removed",
            Boundary::Periodic => "periodic",
        }
    }
}

/// Largest neighbour offset accepted along one axis.
pub const MAX_OFFSET: i32 = 1024;
/// Largest disappearing time accepted (countdowns are saved as uint8).
pub const MAX_T_EXT: u32 = 256;

/// A transition rule as data. `act_offsets` define f_act (eq. 4–6), `ext_offsets` f_ext (eq. 7);
/// an empty `ext_offsets` means no extinction wave (Nagel's rules 1–3 alone).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RuleSpec {
    pub name: String,
    pub act_offsets: Vec<[i32; 3]>,
    #[serde(default)]
    pub ext_offsets: Vec<[i32; 3]>,
    /// Disappearing time in steps (≥ 1); 1 is eq. 8 exactly.
    #[serde(default = "one")]
    pub t_ext: u32,
    #[serde(default)]
    pub boundary: Boundary,
}

fn one() -> u32 {
    1
}

/// Eq. 4 (Nagel & Raschke 1992, Dobashi 1998): 11 terms, no (0, 0, +2).
pub const NAGEL1992: [[i32; 3]; 11] = [
    [1, 0, 0],
    [-1, 0, 0],
    [0, 1, 0],
    [0, -1, 0],
    [0, 0, 1],
    [0, 0, -1],
    [2, 0, 0],
    [-2, 0, 0],
    [0, 2, 0],
    [0, -2, 0],
    [0, 0, -2],
];
/// Eq. 5 (Dobashi 1998, parallel wind along +y).
pub const DOBASHI1998: [[i32; 3]; 5] = [[1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1], [0, -1, 0]];
/// Eq. 6 (Fan 2014, convection from below plus wind along +y).
pub const FAN2014: [[i32; 3]; 4] = [[1, 0, 0], [-1, 0, 0], [0, 0, -1], [0, -1, 0]];

impl RuleSpec {
    /// A rule from offsets; f_ext uses the f_act offsets when `ext` is true.
    pub fn from_offsets(name: &str, act: &[[i32; 3]], ext: bool, t_ext: u32, boundary: Boundary) -> RuleSpec {
        RuleSpec {
            name: name.into(),
            act_offsets: act.to_vec(),
            ext_offsets: if ext { act.to_vec() } else { Vec::new() },
            t_ext,
            boundary,
        }
    }

    /// The paper's default rule: eq. 6, extinction with the same offsets, T_ext = 1.
    pub fn fan2014() -> RuleSpec {
        RuleSpec::from_offsets("fan2014", &FAN2014, true, 1, Boundary::Removed)
    }

    pub fn has_ext(&self) -> bool {
        !self.ext_offsets.is_empty()
    }

    /// Check the rule: T_ext in 1..=256, offsets within ±1024, not (0,0,0), at most 4096 each.
    pub fn validate(&self) -> Result<()> {
        let rule = format!("rule '{}'", self.name);
        if self.t_ext == 0 || self.t_ext > MAX_T_EXT {
            return Err(Error::new(format!("{rule}: t_ext = {} is out of range", self.t_ext)).with_help(
                format!("t_ext is the disappearing time in steps, 1 to {MAX_T_EXT}; 1 is eq. 8"),
            ));
        }
        for (what, offs) in [("act_offsets", &self.act_offsets), ("ext_offsets", &self.ext_offsets)] {
            if offs.len() > 4096 {
                return Err(Error::new(format!("{rule}: {what} has {} offsets, at most 4096", offs.len())));
            }
            for o in offs {
                if o.iter().any(|v| v.unsigned_abs() > MAX_OFFSET.unsigned_abs()) {
                    return Err(Error::new(format!("{rule}: {what} offset {o:?} is too far"))
                        .with_help(format!("each offset component must be within ±{MAX_OFFSET}")));
                }
                if *o == [0, 0, 0] {
                    return Err(Error::new(format!("{rule}: {what} contains (0, 0, 0)"))
                        .with_help("f_act and f_ext look at neighbours; the cell itself is not one"));
                }
            }
        }
        if self.act_offsets.is_empty() {
            return Err(Error::new(format!("{rule}: act_offsets is empty"))
                .with_help("f_act needs at least one neighbour offset, e.g. [[1,0,0],[-1,0,0]]"));
        }
        Ok(())
    }

    /// Read a rule from JSON (the `--rule-file` format): `{"name": "...", "act_offsets":
    /// [[dx,dy,dz], ...], "ext_offsets": [...], "t_ext": 1, "boundary": "removed"}`.
    pub fn from_json(text: &str) -> Result<RuleSpec> {
        let r: RuleSpec = serde_json::from_str(text).map_err(|e| {
            Error::new(format!("not a rule: {e}")).with_help(
                "write {\"name\": \"my-rule\", \"act_offsets\": [[1,0,0],[-1,0,0],[0,0,-1]], \
                 \"ext_offsets\": [[1,0,0]], \"t_ext\": 2, \"boundary\": \"removed\"}",
            )
        })?;
        r.validate()?;
        Ok(r)
    }

    /// Offsets parsed from a flat list of numbers, three per offset (plug-in `List` parameters).
    pub fn offsets_from_list(what: &str, v: &[f64]) -> Result<Vec<[i32; 3]>> {
        if !v.len().is_multiple_of(3) {
            return Err(Error::new(format!("{what} has {} numbers, not a multiple of 3", v.len()))
                .with_help("give offsets as dx,dy,dz triples, e.g. 1,0,0,-1,0,0,0,0,-1"));
        }
        v.chunks_exact(3)
            .map(|c| {
                let mut o = [0i32; 3];
                for (d, x) in o.iter_mut().zip(c) {
                    if x.fract() != 0.0 || x.abs() > MAX_OFFSET as f64 {
                        return Err(Error::new(format!(
                            "{what}: {x} is not an integer offset within ±{MAX_OFFSET}"
                        )));
                    }
                    *d = *x as i32;
                }
                Ok(o)
            })
            .collect()
    }

    /// Bits of the bit-sliced countdown: enough for T_ext − 1.
    pub fn timer_bits(&self) -> usize {
        timer_bits(self.t_ext)
    }
}

/// Bits needed to hold values 0..T_ext−1.
pub fn timer_bits(t_ext: u32) -> usize {
    (32 - t_ext.saturating_sub(1).leading_zeros()) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_and_json() {
        assert!(RuleSpec::fan2014().validate().is_ok());
        let mut r = RuleSpec::fan2014();
        r.t_ext = 0;
        assert!(r.validate().is_err());
        r.t_ext = 5;
        r.act_offsets.push([0, 0, 0]);
        assert!(r.validate().is_err());
        let j = r#"{"name":"x","act_offsets":[[1,0,0]],"t_ext":2,"boundary":"periodic"}"#;
        let r = RuleSpec::from_json(j).unwrap();
        assert_eq!(r.boundary, Boundary::Periodic);
        assert!(!r.has_ext());
        assert!(RuleSpec::from_json("{").is_err());
        assert!(RuleSpec::from_json(r#"{"name":"x","act_offsets":[[1,0]]}"#).is_err());
        assert_eq!(timer_bits(1), 0);
        assert_eq!(timer_bits(2), 1);
        assert_eq!(timer_bits(5), 3);
        assert!(RuleSpec::offsets_from_list("a", &[1.0, 0.0]).is_err());
        assert_eq!(RuleSpec::offsets_from_list("a", &[1.0, 0.0, -2.0]).unwrap(), vec![[1, 0, -2]]);
    }

    #[test]
    fn offsets_beyond_the_range_are_refused_on_every_axis() {
        // i32::MIN has no positive counterpart: `abs` wrapped it past the check (and the
        // kernel then panicked sizing its margins).
        for bad in [i32::MIN, i32::MIN + 1, -(MAX_OFFSET + 1), MAX_OFFSET + 1, i32::MAX] {
            for axis in 0..3 {
                let mut o = [0, 0, 0];
                o[axis] = bad;
                let mut r = RuleSpec::fan2014();
                r.act_offsets.push(o);
                let e = r.validate().unwrap_err().to_string();
                assert!(e.contains("too far"), "{o:?}: {e}");
                let mut r = RuleSpec::fan2014();
                r.ext_offsets.push(o);
                assert!(r.validate().is_err(), "ext {o:?}");
            }
        }
        let mut r = RuleSpec::fan2014();
        r.act_offsets.push([MAX_OFFSET, -MAX_OFFSET, 0]);
        assert!(r.validate().is_ok());
    }
}
