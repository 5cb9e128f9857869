//! Save and load a state: one uint8 `.npy` of shape (nz, ny, nx) per variable (`hum`, `act`,
//! `cld`, `ext` hold 0/1; `timer` holds the countdown c of dying cells, see [`crate::rule`]) plus
//! `state.json` with step, seed, rule and dimensions. Loading accepts states written by other
//! programs: only `hum.npy`, `act.npy` and `cld.npy` are required (`ext` and `timer` default to
//! 0, and without `state.json` the step is 0 and the dimensions come from the arrays).

use crate::rule::{self, RuleSpec};
use crate::State;
use nimbus_core::{npy, BitGrid, Dims, Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The contents of `state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    pub step: u64,
    pub seed: u64,
    pub rule: RuleSpec,
    /// [nx, ny, nz].
    pub dims: [usize; 3],
}

/// What a state folder held.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub state: State,
    /// `state.json`, if the folder had one.
    pub meta: Option<Meta>,
}

const VARS: [&str; 4] = ["hum", "act", "cld", "ext"];

/// Write `state` into `dir` (created if needed); every file is written atomically.
pub fn save(dir: &Path, state: &State, seed: u64, rule: &RuleSpec) -> Result<()> {
    nimbus_core::fsio::check_writable_dir(dir)?;
    let d = state.dims;
    let shape = [d.nz, d.ny, d.nx];
    for (name, g) in VARS.iter().zip([&state.hum, &state.act, &state.cld, &state.ext]) {
        npy::write_u8(&dir.join(format!("{name}.npy")), &shape, &g.to_bytes())?;
    }
    npy::write_u8(&dir.join("timer.npy"), &shape, &state.timer_values())?;
    let meta = Meta { step: state.step, seed, rule: rule.clone(), dims: [d.nx, d.ny, d.nz] };
    let json = serde_json::to_string_pretty(&meta)
        .map_err(|e| Error::new(format!("cannot encode state.json: {e}")))?;
    nimbus_core::fsio::write_atomic(&dir.join("state.json"), json.as_bytes())
}

/// Largest step counter a loaded state may have (2^53: every step still exact as an f64 time,
/// and no run from it can wrap the counter).
pub const MAX_LOADED_STEP: u64 = 1 << 53;

/// Read a state folder written by [`save`] or by another program (e.g. `numpy.save`).
pub fn load(dir: &Path) -> Result<Loaded> {
    if !dir.is_dir() {
        return Err(Error::new(format!("'{}' is not a folder", dir.display()))
            .in_file(dir)
            .with_help("--load-state takes a folder holding hum.npy, act.npy, cld.npy (and ext.npy, timer.npy, state.json)"));
    }
    let jp = dir.join("state.json");
    let meta: Option<Meta> = if jp.exists() {
        let text = nimbus_core::fsio::read_text(&jp, "state.json")?;
        let m: Meta = serde_json::from_str(&text).map_err(|e| {
            Error::new(format!("state.json is malformed: {e}"))
                .in_file(&jp)
                .with_help("it needs step, seed, rule and dims, as `nimbus simulate --save-state` writes")
        })?;
        m.rule.validate().map_err(|e| e.in_file(&jp))?;
        if m.step > MAX_LOADED_STEP {
            return Err(Error::new(format!("state.json: step {} is beyond {MAX_LOADED_STEP}", m.step))
                .in_file(&jp)
                .with_help("the step counter of a saved state; a value this large is a damaged file (steps from it would wrap around)"));
        }
        Some(m)
    } else {
        None
    };
    let expect = meta.as_ref().map(|m| [m.dims[2], m.dims[1], m.dims[0]]);
    let mut shape: Option<[usize; 3]> = expect;
    let mut grids: Vec<Option<(Vec<u8>, std::path::PathBuf)>> = Vec::new();
    for name in VARS.iter().copied().chain(["timer"]) {
        let p = dir.join(format!("{name}.npy"));
        if !p.exists() {
            if matches!(name, "ext" | "timer") {
                grids.push(None);
                continue;
            }
            return Err(Error::new(format!("the state has no {name}.npy")).in_file(&p).with_help(
                "a state folder needs hum.npy, act.npy and cld.npy as uint8 (nz, ny, nx) arrays",
            ));
        }
        let (sh, data) = npy::read_u8_3d(&p, shape.as_ref().map(|s| &s[..]))?;
        let s3 = [sh[0], sh[1], sh[2]];
        if shape.is_none() {
            Dims::new(s3[2], s3[1], s3[0], crate::bytes_per_cell(1)).map_err(|e| e.in_file(&p))?;
            shape = Some(s3);
        }
        grids.push(Some((data, p)));
    }
    let [nz, ny, nx] = shape.expect("hum.npy read");
    let t_ext = match &meta {
        Some(m) => m.rule.t_ext,
        None => grids[4].as_ref().map_or(1, |(t, _)| t.iter().copied().max().unwrap_or(0) as u32 + 1),
    };
    let dims = Dims::new(nx, ny, nz, crate::bytes_per_cell(t_ext))?;
    let mut st = State::zeros(dims, t_ext)?;
    st.step = meta.as_ref().map_or(0, |m| m.step);
    for (v, g) in grids.iter().take(4).enumerate() {
        let Some((data, p)) = g else { continue };
        let grid = BitGrid::from_bytes(dims, data).map_err(|e| e.in_file(p))?;
        match v {
            0 => st.hum = grid,
            1 => st.act = grid,
            2 => st.cld = grid,
            _ => st.ext = grid,
        }
    }
    if let Some((t, p)) = &grids[4] {
        set_timer(&mut st, t).map_err(|e| e.in_file(p))?;
    }
    Ok(Loaded { state: st, meta })
}

/// Fill the bit-sliced countdown from one count per cell, checking the counts are consistent.
fn set_timer(st: &mut State, counts: &[u8]) -> Result<()> {
    let d = st.dims;
    let cld = st.cld.to_bytes();
    let ext = st.ext.to_bytes();
    for (n, &c) in counts.iter().enumerate() {
        if c == 0 {
            continue;
        }
        let (i, j, k) = (n % d.nx, (n / d.nx) % d.ny, n / (d.nx * d.ny));
        if c as u32 >= st.t_ext {
            return Err(Error::new(format!(
                "cell ({i}, {j}, {k}) has countdown {c}, but t_ext = {} allows at most {}",
                st.t_ext,
                st.t_ext - 1
            ))
            .with_help("load it with a rule whose t_ext is larger than every count"));
        }
        if cld[n] == 0 || ext[n] == 1 {
            return Err(Error::new(format!(
                "cell ({i}, {j}, {k}) has countdown {c} but {}",
                if cld[n] == 0 { "no cloud" } else { "ext = 1" }
            ))
            .with_help("a countdown runs only on cloud cells whose ext fired earlier (ext = 0 now)"));
        }
        for (b, t) in st.timer.iter_mut().enumerate() {
            if (c >> b) & 1 == 1 {
                t.set(i, j, k, true);
            }
        }
    }
    Ok(())
}

/// The same state with its countdown sized for `t_ext` (an error if a count does not fit).
pub fn retime(state: State, t_ext: u32) -> Result<State> {
    if state.t_ext == t_ext && state.timer.len() == rule::timer_bits(t_ext) {
        return Ok(state);
    }
    let counts = state.timer_values();
    let mut s = State::zeros(state.dims, t_ext)?;
    s.step = state.step;
    s.hum = state.hum;
    s.act = state.act;
    s.cld = state.cld;
    s.ext = state.ext;
    set_timer(&mut s, &counts)?;
    Ok(s)
}
