//! Truth-table rules: the next hum/act/cld/ext of a cell as a table over its own four bits and
//! neighbour *counts* over a few offset sets, so a rule written as a script function (evaluated
//! once per input combination, before any loop) runs at packed speed.
//!
//! Compilation: counts become bit-sliced binary numbers (one ripple-carry add of a shifted
//! neighbour plane per offset); the table becomes one reduced ordered BDD over the input bits,
//! shared by the four outputs; a step evaluates the BDD's nodes as word-wide multiplexers
//! `v = (x & hi) | (¬x & lo)`, 64 cells at a time.
//!
//! Table layout: index = `own + 16·(c₀ + (n₀+1)·(c₁ + (n₁+1)·…))` with
//! `own = hum | act<<1 | cld<<2 | ext<<3`, `cₛ` the count over offset set s (0..=nₛ = its size);
//! entry bit 0 = hum, 1 = act, 2 = cld, 3 = ext at t+1. The countdown is not used (it is cleared).

use crate::kernel::{row_edges, stencil_one};
use crate::rule::{Boundary, MAX_OFFSET};
use crate::State;
use nimbus_core::{Error, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// A state variable a neighbour count reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Var {
    Hum,
    #[default]
    Act,
    Cld,
    Ext,
}

/// A rule given as a table (see the module docs for the layout).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TableRule {
    pub name: String,
    pub offset_sets: Vec<Vec<[i32; 3]>>,
    /// The variable each offset set counts (same length as `offset_sets`).
    pub count_vars: Vec<Var>,
    /// One entry per input combination, 4 output bits each.
    pub table: Vec<u8>,
    #[serde(default)]
    pub boundary: Boundary,
}

/// Most input bits a table may have (own 4 + count bits).
pub const MAX_INPUT_BITS: usize = 22;

fn bits_for(n: usize) -> usize {
    (usize::BITS - n.leading_zeros()) as usize
}

impl TableRule {
    /// Entries the table must have: 16 · Π (nₛ + 1).
    pub fn table_len(offset_sets: &[Vec<[i32; 3]>]) -> usize {
        offset_sets.iter().fold(16usize, |a, s| a.saturating_mul(s.len() + 1))
    }

    /// Build a table by calling `f(own, counts)` once per input combination (`own` as in the
    /// layout; returns the 4 output bits).
    pub fn from_fn(
        name: &str,
        offset_sets: Vec<Vec<[i32; 3]>>,
        count_vars: Vec<Var>,
        boundary: Boundary,
        mut f: impl FnMut(u8, &[usize]) -> u8,
    ) -> Result<TableRule> {
        let len = TableRule::table_len(&offset_sets);
        check_size(&offset_sets)?;
        let mut table = Vec::with_capacity(len);
        let mut counts = vec![0usize; offset_sets.len()];
        for idx in 0..len {
            let mut r = idx / 16;
            for (c, s) in counts.iter_mut().zip(&offset_sets) {
                *c = r % (s.len() + 1);
                r /= s.len() + 1;
            }
            table.push(f((idx % 16) as u8, &counts) & 15);
        }
        let t = TableRule { name: name.into(), offset_sets, count_vars, table, boundary };
        t.validate()?;
        Ok(t)
    }

    pub fn validate(&self) -> Result<()> {
        let rule = format!("table rule '{}'", self.name);
        if self.count_vars.len() != self.offset_sets.len() {
            return Err(Error::new(format!(
                "{rule}: {} offset sets but {} count variables",
                self.offset_sets.len(),
                self.count_vars.len()
            ))
            .with_help("give one counted variable (hum, act, cld or ext) per offset set"));
        }
        check_size(&self.offset_sets).map_err(|e| e.context(&rule))?;
        for o in self.offset_sets.iter().flatten() {
            if o.iter().any(|v| v.unsigned_abs() > MAX_OFFSET.unsigned_abs()) {
                return Err(Error::new(format!("{rule}: offset {o:?} is beyond ±{MAX_OFFSET}")));
            }
        }
        let len = TableRule::table_len(&self.offset_sets);
        if self.table.len() != len {
            return Err(Error::new(format!(
                "{rule}: the table has {} entries, {len} expected",
                self.table.len()
            ))
            .with_help("16 own-state combinations times (size + 1) per offset set"));
        }
        if let Some(i) = self.table.iter().position(|&v| v > 15) {
            return Err(Error::new(format!(
                "{rule}: entry {i} is {}, more than 4 output bits",
                self.table[i]
            )));
        }
        Ok(())
    }
}

fn check_size(sets: &[Vec<[i32; 3]>]) -> Result<()> {
    let bits = 4 + sets.iter().map(|s| bits_for(s.len())).sum::<usize>();
    if bits > MAX_INPUT_BITS {
        return Err(Error::new(format!("the counts need {bits} input bits, at most {MAX_INPUT_BITS}"))
            .with_help("use fewer or smaller offset sets"));
    }
    Ok(())
}

/// A BDD node: `v = (x[var] & v[hi]) | (¬x[var] & v[lo])`; ids 0 and 1 are the constants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct Node {
    var: u16,
    lo: u32,
    hi: u32,
}

/// A table rule compiled to counters and a shared BDD.
#[derive(Debug, Clone)]
pub struct CompiledTable {
    pub rule: TableRule,
    /// Count bits per set.
    bits: Vec<usize>,
    nodes: Vec<Node>,
    /// Value ids of the outputs hum, act, cld, ext.
    roots: [u32; 4],
}

impl CompiledTable {
    pub fn new(rule: &TableRule) -> Result<CompiledTable> {
        rule.validate()?;
        let bits: Vec<usize> = rule.offset_sets.iter().map(|s| bits_for(s.len())).collect();
        let m = 4 + bits.iter().sum::<usize>();
        let mut nodes: Vec<Node> = Vec::new();
        let mut unique: HashMap<Node, u32> = HashMap::new();
        let mut roots = [0u32; 4];
        for (o, root) in roots.iter_mut().enumerate() {
            // Leaves in input-bit order (bit 0 = own hum); unreachable counts are 0.
            let mut level: Vec<u32> = (0..1usize << m)
                .map(|x| {
                    let mut idx = x & 15;
                    let (mut shift, mut mul) = (4, 16);
                    for (s, &b) in bits.iter().enumerate() {
                        let c = (x >> shift) & ((1 << b) - 1);
                        if c > rule.offset_sets[s].len() {
                            return 0;
                        }
                        idx += c * mul;
                        mul *= rule.offset_sets[s].len() + 1;
                        shift += b;
                    }
                    ((rule.table[idx] >> o) & 1) as u32
                })
                .collect();
            for var in 0..m {
                level = level
                    .chunks_exact(2)
                    .map(|p| {
                        if p[0] == p[1] {
                            return p[0];
                        }
                        let n = Node { var: var as u16, lo: p[0], hi: p[1] };
                        *unique.entry(n).or_insert_with(|| {
                            nodes.push(n);
                            nodes.len() as u32 + 1
                        })
                    })
                    .collect();
            }
            *root = level[0];
        }
        Ok(CompiledTable { rule: rule.clone(), bits, nodes, roots })
    }

    /// BDD nodes (word operations ≈ 3 per node per 64 cells).
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }
}

/// Words per block of node evaluation.
const BLOCK: usize = 32;

/// One table step `src → dst` (same dims); timer planes of `dst` are cleared.
pub fn step(c: &CompiledTable, src: &State, dst: &mut State, parallel: bool) {
    let d = src.dims;
    let wpr = d.nx.div_ceil(64);
    let plane = wpr * d.ny;
    let threads = if parallel { rayon::current_num_threads() } else { 1 };
    let per = if threads <= 1 { d.nz } else { d.nz.div_ceil(threads * 4).max(1) };
    let chunk = per * plane;
    for t in dst.timer.iter_mut() {
        t.words_mut().fill(0);
    }
    let State { hum, act, cld, ext, .. } = dst;
    let mut its: Vec<_> = [hum, act, cld, ext].into_iter().map(|g| g.words_mut().chunks_mut(chunk)).collect();
    let mut slabs = Vec::new();
    for s in 0..d.nz.div_ceil(per) {
        let p: Vec<&mut [u64]> = its.iter_mut().map(|i| i.next().expect("slab")).collect();
        slabs.push((s * per, p));
    }
    let mask = match d.nx % 64 {
        0 => !0u64,
        r => (1u64 << r) - 1,
    };
    let nbits: usize = c.bits.iter().sum();
    let job = |(k0, mut out): (usize, Vec<&mut [u64]>)| {
        let edges = row_edges(wpr, plane);
        let mut tmp = vec![0u64; plane];
        // Count bits, set-major: counts[(s_base + b) * plane + n].
        let mut counts = vec![0u64; nbits * plane];
        // Node values for a block of words, node-major, so each node is one vectorisable loop.
        let mut vals = vec![[0u64; BLOCK]; c.nodes.len() + 2];
        vals[1] = [!0; BLOCK];
        let vars = [&src.hum, &src.act, &src.cld, &src.ext];
        for k in k0..(k0 + per).min(d.nz) {
            counts.fill(0);
            let mut base_bit = 0;
            for (s, set) in c.rule.offset_sets.iter().enumerate() {
                let words = vars[c.rule.count_vars[s] as usize].words();
                let nb = c.bits[s];
                for o in set {
                    stencil_one(d, wpr, c.rule.boundary, words, *o, k, &mut tmp, &edges);
                    // Ripple-carry add of a 1-bit plane into the set's counter (tmp = carry).
                    for b in 0..nb {
                        let cb = &mut counts[(base_bit + b) * plane..(base_bit + b + 1) * plane];
                        for (cw, t) in cb.iter_mut().zip(tmp.iter_mut()) {
                            let carry = *cw & *t;
                            *cw ^= *t;
                            *t = carry;
                        }
                    }
                }
                base_bit += nb;
            }
            let base = k * plane;
            let off = (k - k0) * plane;
            let own: Vec<&[u64]> = vars.iter().map(|g| &g.words()[base..base + plane]).collect();
            for n0 in (0..plane).step_by(BLOCK) {
                let len = BLOCK.min(plane - n0);
                for (i, nd) in c.nodes.iter().enumerate() {
                    let v = nd.var as usize;
                    let xs =
                        if v < 4 { &own[v][n0..n0 + len] } else { &counts[(v - 4) * plane + n0..][..len] };
                    let (done, cur) = vals.split_at_mut(i + 2);
                    let (hi, lo) = (&done[nd.hi as usize], &done[nd.lo as usize]);
                    for (q, x) in xs.iter().enumerate() {
                        cur[0][q] = (x & hi[q]) | (!x & lo[q]);
                    }
                }
                for (v, o) in out.iter_mut().enumerate() {
                    o[off + n0..off + n0 + len].copy_from_slice(&vals[c.roots[v] as usize][..len]);
                }
            }
            // Constant-1 outputs and negations reach the padding bits: clear them.
            if mask != !0 {
                for o in out.iter_mut() {
                    for row in o[off..off + plane].chunks_exact_mut(wpr) {
                        row[wpr - 1] &= mask;
                    }
                }
            }
        }
    };
    if threads <= 1 || slabs.len() == 1 {
        slabs.into_iter().for_each(job);
    } else {
        slabs.into_par_iter().for_each(job);
    }
    dst.step = src.step + 1;
}
