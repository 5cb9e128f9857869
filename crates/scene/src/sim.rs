//! Running the automaton of a scene: the spec's rule and sampled forcing turned into the
//! automaton's native types, and checkpoints so a late frame range starts cheaply and gives
//! byte-identical states to a full run.

use crate::native::Plugins;
use crate::spec::{RuleSpec as SceneRule, SimSpec, StepForcing as SceneForcing, TableRule, Var};
use nimbus_automaton::table::{TableRule as AutoTable, Var as AutoVar};
use nimbus_automaton::{
    io, Automaton, Boundary, Ellipsoid, ExtMode, Falloff, RuleSpec, State, StepForcing, Wind,
};
use nimbus_core::{Bbox, Error, Result};
use std::path::{Path, PathBuf};

/// Steps between automaton checkpoints.
pub const CHECKPOINT_EVERY: u64 = 50;

/// A scene's rule compiled for the automaton: the offset rule, and for a scripted table that is
/// not of the paper's form the automaton's truth table, which then replaces the offset rule's
/// eqs. 1–8 (the offset rule only sizes the state and is recorded in saved states).
#[derive(Debug, Clone, PartialEq)]
pub struct SimRule {
    pub spec: RuleSpec,
    pub table: Option<AutoTable>,
}

/// The automaton rule of a scene (for a general table, the offset rule that carries it; see
/// [`compile_sim_rule`]).
pub fn compile_rule(rule: &SceneRule, periodic: bool, reg: &Plugins) -> Result<RuleSpec> {
    compile_sim_rule(rule, periodic, reg).map(|r| r.spec)
}

/// The automaton rule of a scene: named plug-ins and offset rules natively, scripted tables as the
/// native offset kernel when they equal the paper's rules (6–8× faster) and as the automaton's
/// word-parallel table kernel otherwise.
pub fn compile_sim_rule(rule: &SceneRule, periodic: bool, reg: &Plugins) -> Result<SimRule> {
    let boundary = if periodic { Boundary::Periodic } else { Boundary::Removed };
    match rule {
        SceneRule::Named(p) => {
            let mut params = p.params.clone();
            if periodic && !params.0.contains_key("boundary") {
                params.insert("boundary", nimbus_core::Value::Text("periodic".into()));
            }
            if let Some((info, tab)) = reg.script_rules.iter().find(|(i, _)| i.name == p.name) {
                let resolved = info.resolve(&params).map_err(|e| p.locate(e))?;
                let table = tab(&resolved).map_err(|e| p.locate(e))?;
                let t_ext = t_ext_param(&params);
                return compile_table(&table, boundary, t_ext)
                    .map_err(|e| p.locate(e.context(format!("script rule '{}'", p.name))));
            }
            let spec = reg.create_rule(&p.name, &params, boundary).map_err(|e| p.locate(e))?;
            Ok(SimRule { spec, table: None })
        }
        SceneRule::Offsets { act, ext, params, origin } => {
            let t_ext = t_ext_param(params);
            let periodic =
                matches!(params.0.get("periodic"), Some(nimbus_core::Value::Bool(true))) || periodic;
            let r = RuleSpec {
                name: "offsets".into(),
                act_offsets: act.clone(),
                ext_offsets: ext.clone(),
                t_ext,
                boundary: if periodic { Boundary::Periodic } else { boundary },
            };
            r.validate().map_err(|e| match origin {
                Some(l) => e.at(l.clone()),
                None => e,
            })?;
            Ok(SimRule { spec: r, table: None })
        }
        SceneRule::Table { rule, origin } => compile_table(rule, boundary, 1).map_err(|e| match origin {
            Some(l) => e.at(l.clone()),
            None => e,
        }),
    }
}

fn t_ext_param(params: &nimbus_core::Params) -> u32 {
    match params.0.get("t_ext") {
        Some(nimbus_core::Value::Int(t)) => (*t).clamp(0, u32::MAX as i64) as u32,
        Some(nimbus_core::Value::Float(t)) => *t as u32,
        _ => 1,
    }
}

/// A scripted table: the paper's form → the native offset kernel (with `t_ext`); any other table
/// → the automaton's table kernel, which has no countdown, so `t_ext > 1` is refused.
pub fn compile_table(t: &TableRule, boundary: Boundary, t_ext: u32) -> Result<SimRule> {
    if let Some(mut spec) = table_to_offsets(t, boundary) {
        spec.t_ext = t_ext;
        spec.validate()?;
        return Ok(SimRule { spec, table: None });
    }
    if t_ext > 1 {
        return Err(Error::new(format!(
            "t_ext = {t_ext} asks for the extinction countdown, but this rule's table is not the paper's form"
        ))
        .with_help(
            "general truth-table rules step cld and ext exactly as the table says (no T_ext countdown): \
             use t_ext = 1, or write the paper's rules (act' = !act && hum && n.act > 0, ...) to get the countdown",
        ));
    }
    let table = to_automaton_table(t, boundary)?;
    Ok(SimRule { spec: carrier_rule(t, boundary), table: Some(table) })
}

/// The scene's table as the automaton's: the same entry layout (own bits hum | act<<1 | cld<<2 |
/// ext<<3, counts in order with radix |set|+1, outputs in the same bits), one offset set and
/// counted variable per neighbourhood.
pub fn to_automaton_table(t: &TableRule, boundary: Boundary) -> Result<AutoTable> {
    let var = |v: Var| match v {
        Var::Hum => AutoVar::Hum,
        Var::Act => AutoVar::Act,
        Var::Cld => AutoVar::Cld,
        Var::Ext => AutoVar::Ext,
    };
    let r = AutoTable {
        name: "rule_fn".into(),
        offset_sets: t.counts.iter().map(|c| c.offsets.clone()).collect(),
        count_vars: t.counts.iter().map(|c| var(c.var)).collect(),
        table: t.table.clone(),
        boundary,
    };
    r.validate()?;
    Ok(r)
}

/// The offset rule stored with a general table (it sizes the state and names what the table
/// reads in saved states and plans): every counted offset as f_act, the ext-counted ones as f_ext.
fn carrier_rule(t: &TableRule, boundary: Boundary) -> RuleSpec {
    let mut act: Vec<[i32; 3]> = Vec::new();
    let mut ext: Vec<[i32; 3]> = Vec::new();
    for c in &t.counts {
        for o in &c.offsets {
            if !act.contains(o) {
                act.push(*o);
            }
            if c.var == Var::Ext && !ext.contains(o) {
                ext.push(*o);
            }
        }
    }
    if act.is_empty() {
        act.push([1, 0, 0]);
    }
    RuleSpec { name: "rule_fn table".into(), act_offsets: act, ext_offsets: ext, t_ext: 1, boundary }
}

/// The next state of the paper's rules (T_ext = 1) for one cell, as a [`TableRule`] entry.
pub fn paper_rule_entry(vars: u8, f_act: bool, f_ext: bool) -> u8 {
    let b = |v: Var| vars & v.bit() != 0;
    let (h, a, c, e) = (b(Var::Hum), b(Var::Act), b(Var::Cld), b(Var::Ext));
    let h1 = h && !a;
    let a1 = !a && h && f_act;
    let c1 = (c || a) && !e;
    let e1 = !e && c && f_ext;
    let bit = |on: bool, v: Var| if on { v.bit() } else { 0 };
    bit(h1, Var::Hum) | bit(a1, Var::Act) | bit(c1, Var::Cld) | bit(e1, Var::Ext)
}

/// A tabulated rule that is exactly the paper's rules over its counted offsets (any count > 0
/// fires), as the automaton's packed offset rule; `None` if it is any other function.
pub fn table_to_offsets(t: &TableRule, boundary: Boundary) -> Option<RuleSpec> {
    let mut act = None;
    let mut ext = None;
    for c in &t.counts {
        match c.var {
            Var::Act if act.is_none() => act = Some(c.offsets.clone()),
            Var::Ext if ext.is_none() => ext = Some(c.offsets.clone()),
            _ => return None,
        }
    }
    let act_i = t.counts.iter().position(|c| c.var == Var::Act)?;
    let ext_i = t.counts.iter().position(|c| c.var == Var::Ext);
    let radix: Vec<usize> = t.counts.iter().map(|c| c.offsets.len() + 1).collect();
    for (idx, &next) in t.table.iter().enumerate() {
        let vars = (idx % 16) as u8;
        let mut rest = idx / 16;
        let mut counts = vec![0usize; radix.len()];
        for (c, r) in counts.iter_mut().zip(&radix) {
            *c = rest % r;
            rest /= r;
        }
        let fa = counts[act_i] > 0;
        let fe = ext_i.is_some_and(|i| counts[i] > 0);
        if paper_rule_entry(vars, fa, fe) != next {
            return None;
        }
    }
    let r = RuleSpec {
        name: "rule_fn".into(),
        act_offsets: act?,
        ext_offsets: ext.unwrap_or_default(),
        t_ext: 1,
        boundary,
    };
    r.validate().ok()?;
    Some(r)
}

fn falloff(name: &str) -> Result<Falloff> {
    Falloff::parse(name)
}

/// The automaton's forcing for one step of a scene, converting world units to cells (cell
/// (i, j, k) has its centre at (i, j, k) in the automaton's ellipsoid coordinates).
pub fn step_forcing(f: &SceneForcing, sim: &SimSpec, bbox: Bbox) -> Result<StepForcing> {
    let d = sim.dims;
    let h = bbox.cell_size(d);
    let h = [h.x as f64, h.y as f64, h.z as f64];
    let lo = [bbox.min.x as f64, bbox.min.y as f64, bbox.min.z as f64];
    let mut sources = Vec::with_capacity(f.sources.len());
    for s in &f.sources {
        sources.push(Ellipsoid {
            center: [0, 1, 2].map(|a| (s.center[a] - lo[a]) / h[a] - 0.5),
            radii: [0, 1, 2].map(|a| s.radii[a] / h[a]),
            falloff: falloff(&s.falloff)?,
            p_hum: s.p_hum,
            p_act: s.p_act,
            p_ext: s.p_ext,
            reach: s.reach,
        });
    }
    let wind = if f.wind_speed != 0.0 {
        // Direction and speed in cell units: (dx/hx, dy/hy) per world unit travelled.
        let dc = [f.wind_dir[0] / h[0], f.wind_dir[1] / h[1]];
        let scale = (dc[0] * dc[0] + dc[1] * dc[1]).sqrt();
        let per_step = f.wind_speed / sim.rate * scale;
        let speed = if sim.forcing.wind_profile.is_empty() {
            vec![per_step]
        } else {
            sim.forcing.wind_profile.iter().map(|p| per_step * p).collect()
        };
        Some(Wind { direction: dc, speed })
    } else {
        None
    };
    Ok(StepForcing {
        sources,
        background_ext: f.background_ext,
        ext_mode: if sim.forcing.ext_mode == "remove" { ExtMode::Remove } else { ExtMode::Seed },
        supply_interval: sim.forcing.supply_interval.max(1),
        wind,
    })
}

/// A scene's automaton advanced step by step with the sampled forcing, checkpointing every
/// [`CHECKPOINT_EVERY`] steps into `checkpoints` (when given).
pub struct Sim {
    pub auto: Automaton,
    spec: SimSpec,
    bbox: Bbox,
    rule: RuleSpec,
    table: Option<AutoTable>,
    checkpoints: Option<PathBuf>,
    /// Cached native forcing and the scene forcing it was built from.
    cached: Option<(SceneForcing, StepForcing)>,
    /// Step the run started from (0, or a checkpoint's).
    pub resumed_from: u64,
}

impl Sim {
    /// Start at step 0, or from the latest checkpoint at or before `target`.
    pub fn new(
        spec: &SimSpec,
        bbox: Bbox,
        seed: u64,
        reg: &Plugins,
        checkpoints: Option<PathBuf>,
        target: u64,
    ) -> Result<Sim> {
        let SimRule { spec: rule, table } = compile_sim_rule(&spec.rule, spec.periodic, reg)?;
        let mut auto = Automaton::from_state(&rule, initial_state(spec, &rule, seed)?, seed)?;
        let mut resumed_from = 0;
        if let Some(dir) = &checkpoints {
            if let Some((step, path)) = latest_checkpoint(dir, target) {
                // A damaged checkpoint (a disk error, an edited file) says how to go on.
                let damaged = |e: Error| {
                    e.context(format!("checkpoint of step {step}")).with_help(format!(
                        "delete '{}' (it is rebuilt) or render with --no-checkpoints",
                        dir.display()
                    ))
                };
                let loaded = io::load(&path).map_err(damaged)?;
                // The folder names the step; a state of another step (or seed) is not this run's.
                if let Some(m) = loaded.meta.as_ref().filter(|m| m.step != step || m.seed != seed) {
                    return Err(damaged(
                        Error::new(format!(
                            "its state.json holds step {} and seed {}, not step {step} and seed {seed}",
                            m.step, m.seed
                        ))
                        .in_file(path.join("state.json")),
                    ));
                }
                let carry = read_carry(&path).map_err(damaged)?;
                auto = Automaton::from_state(&rule, loaded.state, seed).map_err(damaged)?;
                auto.set_wind_carry(carry);
                resumed_from = step;
            }
        }
        // Saved states record only the offset rule: the table is set again on every start.
        auto.set_table(table.as_ref())?;
        Ok(Sim { auto, spec: spec.clone(), bbox, rule, table, checkpoints, cached: None, resumed_from })
    }

    pub fn step(&self) -> u64 {
        self.auto.state.step
    }

    pub fn rule(&self) -> &RuleSpec {
        &self.rule
    }

    /// The truth table stepping the automaton instead of [`Sim::rule`]'s eqs. 1–8, if any.
    pub fn table(&self) -> Option<&AutoTable> {
        self.table.as_ref()
    }

    /// Advance to `step` (never backwards), calling `tick` after every step.
    pub fn advance_to(&mut self, step: u64, mut tick: impl FnMut(u64)) -> Result<()> {
        while self.auto.state.step < step {
            let s = self.auto.state.step as usize;
            let sf = &self.spec.forcing.steps;
            let f = sf.get(s).or(sf.last());
            match f {
                Some(f) => {
                    let fresh = !matches!(&self.cached, Some((c, _)) if c == f);
                    if fresh {
                        self.cached = Some((f.clone(), step_forcing(f, &self.spec, self.bbox)?));
                    }
                    let native = &self.cached.as_ref().expect("set above").1;
                    self.auto.step_with(native)?;
                }
                None => self.auto.step_with(&StepForcing::none())?,
            }
            let now = self.auto.state.step;
            if now % CHECKPOINT_EVERY == 0 {
                if let Some(dir) = &self.checkpoints {
                    save_checkpoint(dir, &self.auto, &self.rule).map_err(|e| {
                        e.context("saving an automaton checkpoint").with_help(format!(
                            "make '{}' writable, or render with --no-checkpoints",
                            dir.display()
                        ))
                    })?;
                }
            }
            tick(now);
        }
        Ok(())
    }

    pub fn state(&self) -> &State {
        &self.auto.state
    }
}

fn initial_state(spec: &SimSpec, rule: &RuleSpec, seed: u64) -> Result<State> {
    let mut s = State::zeros(spec.dims, rule.t_ext)?;
    let (ph, pa) = (spec.init.p_hum, spec.init.p_act);
    if ph > 0.0 {
        // §2.3: random hum, act only where hum; cld = 0. Counter-based per cell, so the state is
        // a pure function of the seed.
        let d = spec.dims;
        let unit = |x: u64| (x >> 11) as f64 / (1u64 << 53) as f64;
        for k in 0..d.nz {
            for j in 0..d.ny {
                for i in 0..d.nx {
                    let n = d.index(i, j, k) as u64;
                    let h = unit(nimbus_core::rng::hash4(seed, 0x5ce1, n, 0)) < ph;
                    let a = h && unit(nimbus_core::rng::hash4(seed, 0x5ce1, n, 1)) < pa;
                    if h {
                        s.hum.set(i, j, k, true);
                    }
                    if a {
                        s.act.set(i, j, k, true);
                    }
                }
            }
        }
    }
    Ok(s)
}

fn step_dir(dir: &Path, step: u64) -> PathBuf {
    dir.join(format!("step_{step:09}"))
}

/// The latest complete checkpoint at or before `target`.
fn latest_checkpoint(dir: &Path, target: u64) -> Option<(u64, PathBuf)> {
    let rd = std::fs::read_dir(dir).ok()?;
    let mut best: Option<(u64, PathBuf)> = None;
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(n) = name.strip_prefix("step_").and_then(|n| n.parse::<u64>().ok()) else { continue };
        if n <= target && e.path().join("complete").is_file() && best.as_ref().is_none_or(|b| n > b.0) {
            best = Some((n, e.path()));
        }
    }
    best
}

fn save_checkpoint(dir: &Path, a: &Automaton, rule: &RuleSpec) -> Result<()> {
    let d = step_dir(dir, a.state.step);
    if d.join("complete").is_file() {
        return Ok(());
    }
    io::save(&d, &a.state, a.seed, rule)?;
    let carry: Vec<String> =
        a.wind_carry().iter().map(|c| format!("{:016x} {:016x}", c[0].to_bits(), c[1].to_bits())).collect();
    nimbus_core::fsio::write_atomic(&d.join("wind_carry.txt"), carry.join("\n").as_bytes())?;
    // Written last: a checkpoint without it (an interrupted save) is ignored.
    nimbus_core::fsio::write_atomic(&d.join("complete"), b"")
}

/// The wind carry of checkpoint folder `d` (its errors get their help from the caller, which
/// says how to go on from a damaged checkpoint).
fn read_carry(d: &Path) -> Result<Vec<[f64; 2]>> {
    let p = d.join("wind_carry.txt");
    let text = nimbus_core::fsio::read_text(&p, "checkpoint file")?;
    let bad = || Error::new("corrupt wind carry in checkpoint").in_file(&p);
    text.lines()
        .filter(|l| !l.is_empty())
        .map(|l| {
            let (a, b) = l.split_once(' ').ok_or_else(bad)?;
            let a = u64::from_str_radix(a, 16).map_err(|_| bad())?;
            let b = u64::from_str_radix(b, 16).map_err(|_| bad())?;
            Ok([f64::from_bits(a), f64::from_bits(b)])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::NeighbourCount;
    use nimbus_automaton::reference::{step_table, RefState};
    use nimbus_core::rng::SplitMix64;
    use nimbus_core::Dims;

    /// A random scene table over random counted variables and offset sets.
    fn random_table(rng: &mut SplitMix64) -> TableRule {
        let sets = 1 + (rng.next_u64() % 3) as usize;
        let counts: Vec<NeighbourCount> = (0..sets)
            .map(|_| {
                let var = Var::ALL[(rng.next_u64() % 4) as usize];
                let len = 1 + (rng.next_u64() % 4) as usize;
                let mut offsets: Vec<[i32; 3]> = Vec::new();
                while offsets.len() < len {
                    let o = [0, 1, 2].map(|_| (rng.next_u64() % 5) as i32 - 2);
                    if o != [0, 0, 0] && !offsets.contains(&o) {
                        offsets.push(o);
                    }
                }
                NeighbourCount { var, offsets }
            })
            .collect();
        let n = TableRule::entries_for(&counts).unwrap();
        let table = (0..n).map(|_| (rng.next_u64() % 16) as u8).collect();
        TableRule { counts, table }
    }

    /// The scene's semantics cell by cell: counts in scene order, then `TableRule::next`.
    fn scene_step(t: &TableRule, s: &RefState, periodic: bool) -> Vec<u8> {
        let d = s.dims;
        let vars = [&s.hum, &s.act, &s.cld, &s.ext];
        let mut out = Vec::new();
        for k in 0..d.nz {
            for j in 0..d.ny {
                for i in 0..d.nx {
                    let n = d.index(i, j, k);
                    let own = s.hum[n] | s.act[n] << 1 | s.cld[n] << 2 | s.ext[n] << 3;
                    let counts: Vec<usize> = t
                        .counts
                        .iter()
                        .map(|c| {
                            c.offsets
                                .iter()
                                .filter(|o| {
                                    let dim = [d.nx, d.ny, d.nz].map(|x| x as i64);
                                    let mut p = [
                                        i as i64 + o[0] as i64,
                                        j as i64 + o[1] as i64,
                                        k as i64 + o[2] as i64,
                                    ];
                                    for a in 0..3 {
                                        if periodic {
                                            p[a] = p[a].rem_euclid(dim[a]);
                                        } else if !(0..dim[a]).contains(&p[a]) {
                                            return false;
                                        }
                                    }
                                    vars[c.var as usize][d.index(p[0] as usize, p[1] as usize, p[2] as usize)]
                                        == 1
                                })
                                .count()
                        })
                        .collect();
                    out.push(t.next(own, &counts));
                }
            }
        }
        out
    }

    #[test]
    fn converted_tables_agree_with_the_scene_semantics_cell_by_cell() {
        let mut rng = SplitMix64::new(41);
        for case in 0..12 {
            let t = random_table(&mut rng);
            let periodic = case % 2 == 1;
            let boundary = if periodic { Boundary::Periodic } else { Boundary::Removed };
            let d = Dims::new(7 + (rng.next_u64() % 70) as usize, 5, 4, 1.0).unwrap();
            let mut s = State::zeros(d, 1).unwrap();
            for g in [&mut s.hum, &mut s.act, &mut s.cld, &mut s.ext] {
                for w in g.words_mut() {
                    *w = rng.next_u64();
                }
                g.clear_padding();
            }
            let r = RefState::from_state(&s);
            let want = scene_step(&t, &r, periodic);
            let at = to_automaton_table(&t, boundary).unwrap();
            let reference = step_table(&at, &r);
            let compiled = nimbus_automaton::table::CompiledTable::new(&at).unwrap();
            let mut packed = State::zeros(d, 1).unwrap();
            nimbus_automaton::table::step(&compiled, &s, &mut packed, false);
            let packed = RefState::from_state(&packed);
            for (n, &w) in want.iter().enumerate() {
                let of = |x: &RefState| x.hum[n] | x.act[n] << 1 | x.cld[n] << 2 | x.ext[n] << 3;
                assert_eq!(of(&reference), w, "case {case}: reference, cell {n}");
                assert_eq!(of(&packed), w, "case {case}: packed, cell {n}");
            }
        }
    }

    #[test]
    fn paper_tables_keep_the_offset_kernel_and_others_refuse_a_countdown() {
        let fan = nimbus_automaton::RuleSpec::fan2014();
        let counts = vec![
            NeighbourCount { var: Var::Act, offsets: fan.act_offsets.clone() },
            NeighbourCount { var: Var::Ext, offsets: fan.ext_offsets.clone() },
        ];
        let n = TableRule::entries_for(&counts).unwrap();
        let paper: Vec<u8> =
            (0..n).map(|i| paper_rule_entry((i % 16) as u8, (i / 16) % 5 > 0, i / 16 / 5 > 0)).collect();
        let t = TableRule { counts: counts.clone(), table: paper };
        let r = compile_table(&t, Boundary::Removed, 3).unwrap();
        assert!(r.table.is_none());
        assert_eq!((r.spec.act_offsets, r.spec.t_ext), (fan.act_offsets, 3));
        let mut other = t.clone();
        other.table[17] ^= 2;
        let r = compile_table(&other, Boundary::Removed, 1).unwrap();
        assert!(r.table.is_some());
        let e = compile_table(&other, Boundary::Removed, 2).unwrap_err();
        assert!(e.message.contains("t_ext = 2") && e.help.is_some(), "{e}");
    }
}
