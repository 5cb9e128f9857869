//! The plain, obviously-correct byte-per-cell automaton: one byte per variable per cell, one
//! cell at a time, straight from the equations. The packed kernel is tested against it bit for
//! bit and the benchmark compares speeds with it.

use crate::forcing::{draw, field_key, word_base, ExtMode, Fields};
use crate::rule::{Boundary, RuleSpec};
use crate::State;
use nimbus_core::{BitGrid, Dims};

/// A state with one byte (or count) per cell, x fastest.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RefState {
    pub dims: Dims,
    pub step: u64,
    pub hum: Vec<u8>,
    pub act: Vec<u8>,
    pub cld: Vec<u8>,
    pub ext: Vec<u8>,
    /// Countdown c per cell.
    pub timer: Vec<u32>,
    pub t_ext: u32,
}

impl RefState {
    pub fn from_state(s: &State) -> RefState {
        RefState {
            dims: s.dims,
            step: s.step,
            hum: s.hum.to_bytes(),
            act: s.act.to_bytes(),
            cld: s.cld.to_bytes(),
            ext: s.ext.to_bytes(),
            timer: s.timer_values().into_iter().map(u32::from).collect(),
            t_ext: s.t_ext,
        }
    }

    pub fn to_state(&self) -> State {
        let d = self.dims;
        let bits = crate::rule::timer_bits(self.t_ext);
        let timer = (0..bits)
            .map(|b| {
                let v: Vec<u8> = self.timer.iter().map(|t| ((t >> b) & 1) as u8).collect();
                BitGrid::from_bytes(d, &v).expect("0/1")
            })
            .collect();
        State {
            dims: d,
            step: self.step,
            hum: BitGrid::from_bytes(d, &self.hum).expect("0/1"),
            act: BitGrid::from_bytes(d, &self.act).expect("0/1"),
            cld: BitGrid::from_bytes(d, &self.cld).expect("0/1"),
            ext: BitGrid::from_bytes(d, &self.ext).expect("0/1"),
            timer,
            t_ext: self.t_ext,
        }
    }
}

/// The forcing the reference applies in one step.
pub struct RefForcing<'a> {
    pub fields: &'a Fields,
    pub ext_mode: ExtMode,
    pub supply: bool,
    pub seed: u64,
}

fn coord(x: i64, n: usize, b: Boundary) -> Option<usize> {
    if x >= 0 && (x as usize) < n {
        Some(x as usize)
    } else if b == Boundary::Periodic {
        Some(x.rem_euclid(n as i64) as usize)
    } else {
        None
    }
}

/// OR of `v` over the offsets around (i, j, k); out-of-grid terms removed or wrapped.
fn f_or(d: Dims, v: &[u8], offs: &[[i32; 3]], b: Boundary, i: usize, j: usize, k: usize) -> bool {
    for o in offs {
        let x = coord(i as i64 + o[0] as i64, d.nx, b);
        let y = coord(j as i64 + o[1] as i64, d.ny, b);
        let z = coord(k as i64 + o[2] as i64, d.nz, b);
        if let (Some(x), Some(y), Some(z)) = (x, y, z) {
            if v[d.index(x, y, z)] == 1 {
                return true;
            }
        }
    }
    false
}

/// Cell (i, j, k)'s Bernoulli outcome for field `f`, one bit of u per draw, compared with p.
fn bern_cell(fields: &Fields, f: usize, key: u64, i: usize, j: usize, k: usize) -> bool {
    let d = fields.dims;
    let n = (k * d.ny + j) * d.nx.div_ceil(64) + i / 64;
    let c = i % 64;
    let field = [&fields.hum, &fields.act, &fields.ext][f];
    let Some(w) = field.word(n) else { return false };
    let (q, e, one) = w.lane(c);
    if one {
        return true;
    }
    if q == 0 {
        return false;
    }
    let base = word_base(key, n as u64);
    for bit in 0..(8 + e as u32) {
        let u = (draw(base, bit) >> c) & 1;
        let p = if bit < e as u32 { 0 } else { ((q >> (7 - (bit - e as u32))) & 1) as u64 };
        if u != p {
            return u < p;
        }
    }
    false
}

/// One step: eqs. 1–3, 7, 8 with the T_ext countdown (see [`crate::rule`]), then the forcing,
/// then the wind shift `shift[k]` = (sx, sy) of layer k (empty: no wind).
pub fn step(rule: &RuleSpec, s: &RefState, forcing: Option<&RefForcing>, shift: &[(i64, i64)]) -> RefState {
    let d = s.dims;
    let t_ext = rule.t_ext;
    let b = rule.boundary;
    let mut o = s.clone();
    o.step = s.step + 1;
    let keys = forcing.map(|f| [0, 1, 2].map(|v| field_key(f.seed, s.step, v)));
    for k in 0..d.nz {
        for j in 0..d.ny {
            for i in 0..d.nx {
                let n = d.index(i, j, k);
                let (h, a, c, e, t) =
                    (s.hum[n] == 1, s.act[n] == 1, s.cld[n] == 1, s.ext[n] == 1, s.timer[n]);
                let fa = f_or(d, &s.act, &rule.act_offsets, b, i, j, k);
                let fe = f_or(d, &s.ext, &rule.ext_offsets, b, i, j, k);
                let kill = if t_ext == 1 { e } else { t == 1 };
                let dying = t > 0;
                let mut h1 = h && !a;
                let mut a1 = !a && h && fa;
                let mut c1 = (c || a) && !kill;
                let mut e1 = !e && c && !dying && fe;
                let mut t1 = if e && t_ext > 1 {
                    t_ext - 1
                } else if t > 0 {
                    t - 1
                } else {
                    0
                };
                if let (Some(f), Some(keys)) = (forcing, keys) {
                    if f.supply {
                        h1 |= bern_cell(f.fields, 0, keys[0], i, j, k);
                        a1 |= bern_cell(f.fields, 1, keys[1], i, j, k);
                    }
                    match f.ext_mode {
                        ExtMode::Remove => {
                            if c1 && bern_cell(f.fields, 2, keys[2], i, j, k) {
                                c1 = false;
                            }
                        }
                        ExtMode::Seed => {
                            if c1 && !e1 && t1 == 0 && bern_cell(f.fields, 2, keys[2], i, j, k) {
                                e1 = true;
                            }
                        }
                    }
                }
                if !c1 {
                    t1 = 0;
                }
                o.hum[n] = h1 as u8;
                o.act[n] = a1 as u8;
                o.cld[n] = c1 as u8;
                o.ext[n] = e1 as u8;
                o.timer[n] = t1;
            }
        }
    }
    if shift.iter().any(|s| *s != (0, 0)) {
        let r = o.clone();
        for k in 0..d.nz {
            let (sx, sy) = shift[k];
            for j in 0..d.ny {
                for i in 0..d.nx {
                    let n = d.index(i, j, k);
                    let (si, sj) = (i as i64 - sx, j as i64 - sy);
                    let inside = si >= 0 && sj >= 0 && (si as usize) < d.nx && (sj as usize) < d.ny;
                    let m = if inside { Some(d.index(si as usize, sj as usize, k)) } else { None };
                    o.hum[n] = m.map_or(0, |m| r.hum[m]);
                    o.act[n] = m.map_or(0, |m| r.act[m]);
                    o.cld[n] = m.map_or(0, |m| r.cld[m]);
                    o.ext[n] = m.map_or(0, |m| r.ext[m]);
                    o.timer[n] = m.map_or(0, |m| r.timer[m]);
                }
            }
        }
    }
    o
}

/// One step of a table rule, cell by cell: count each offset set, look the entry up.
pub fn step_table(rule: &crate::table::TableRule, s: &RefState) -> RefState {
    let d = s.dims;
    let mut o = s.clone();
    o.step = s.step + 1;
    o.timer.iter_mut().for_each(|t| *t = 0);
    let vars = [&s.hum, &s.act, &s.cld, &s.ext];
    for k in 0..d.nz {
        for j in 0..d.ny {
            for i in 0..d.nx {
                let n = d.index(i, j, k);
                let own = s.hum[n] | s.act[n] << 1 | s.cld[n] << 2 | s.ext[n] << 3;
                let mut idx = own as usize;
                let mut mul = 16;
                for (set, var) in rule.offset_sets.iter().zip(&rule.count_vars) {
                    let v = vars[*var as usize];
                    let count = set
                        .iter()
                        .filter(|off| f_or(d, v, std::slice::from_ref(off), rule.boundary, i, j, k))
                        .count();
                    idx += count * mul;
                    mul *= set.len() + 1;
                }
                let e = rule.table[idx];
                o.hum[n] = e & 1;
                o.act[n] = (e >> 1) & 1;
                o.cld[n] = (e >> 2) & 1;
                o.ext[n] = (e >> 3) & 1;
            }
        }
    }
    o
}
