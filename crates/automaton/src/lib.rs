//! The cloud cellular automaton (paper §2; Nagel & Raschke 1992, Dobashi 1998/2000), bit-packed
//! 64 cells per word along x.
//!
//! * [`RuleSpec`]: rules as data (eqs. 4–8, T_ext, boundary); the countdown is defined in [`rule`].
//! * [`Automaton`]: state + compiled rule + seed; [`Automaton::step`] / [`Automaton::step_with`].
//! * [`StepForcing`]: Dobashi 2000 ellipsoid sources, extinction mode and wind for one step.
//! * [`reference`](mod@reference): the byte-per-cell implementation every optimised path is tested against.
//! * [`io`]: save and load a state as `.npy` files plus `state.json`.

pub mod bench;
pub mod forcing;
pub mod io;
pub mod kernel;
pub mod reference;
pub mod rule;
pub mod sim;
pub mod table;

pub use forcing::{Ellipsoid, ExtMode, Falloff, Fields, StepForcing, Wind};
pub use rule::{Boundary, RuleSpec};
pub use table::{TableRule, Var};

use nimbus_core::rng::hash4;
use nimbus_core::{BitGrid, Dims, Error, Result};

/// The automaton's state at one step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct State {
    pub dims: Dims,
    pub step: u64,
    pub hum: BitGrid,
    pub act: BitGrid,
    pub cld: BitGrid,
    pub ext: BitGrid,
    /// Extinction countdown, bit-sliced: `timer[b]` holds bit b of each cell's count c.
    /// c > 0 only on *dying* cells (ext fired at an earlier step): `cld` turns 0 exactly c steps
    /// later. `timer.len()` = bits of `t_ext − 1` (none for T_ext = 1). See [`rule`].
    pub timer: Vec<BitGrid>,
    /// The disappearing time the countdown was sized for.
    pub t_ext: u32,
}

/// Bytes of packed state per cell for a rule with `t_ext`, double-buffered.
pub fn bytes_per_cell(t_ext: u32) -> f64 {
    2.0 * (4 + rule::timer_bits(t_ext)) as f64 / 8.0
}

impl State {
    /// An empty state (everything 0), refusing sizes beyond the memory limit before allocating.
    pub fn zeros(dims: Dims, t_ext: u32) -> Result<State> {
        if t_ext == 0 || t_ext > rule::MAX_T_EXT {
            return Err(Error::new(format!("t_ext = {t_ext} is out of range (1 to {})", rule::MAX_T_EXT)));
        }
        let words = dims.nx.div_ceil(64) as u64 * dims.ny as u64 * dims.nz as u64;
        let planes = 4 + rule::timer_bits(t_ext) as u64;
        nimbus_core::geom::check_memory(
            words * 8 * planes * 2,
            &format!("the automaton state of a {dims} grid"),
        )?;
        Ok(State {
            dims,
            step: 0,
            hum: BitGrid::zeros(dims),
            act: BitGrid::zeros(dims),
            cld: BitGrid::zeros(dims),
            ext: BitGrid::zeros(dims),
            timer: (0..rule::timer_bits(t_ext)).map(|_| BitGrid::zeros(dims)).collect(),
            t_ext,
        })
    }

    /// Paper §2.3: hum and act random 0/1 (each bit 1 with probability ½), act only where hum,
    /// cld = ext = 0. A pure function of the seed.
    pub fn seeded(dims: Dims, t_ext: u32, seed: u64) -> Result<State> {
        let mut s = State::zeros(dims, t_ext)?;
        for (n, (h, a)) in s.hum.words_mut().iter_mut().zip(s.act.words_mut()).enumerate() {
            *h = hash4(seed, 0x1417, n as u64, 0);
            *a = *h & hash4(seed, 0x1417, n as u64, 1);
        }
        s.hum.clear_padding();
        s.act.clear_padding();
        Ok(s)
    }

    /// Steps until cell (i, j, k) loses its cloud by extinction: `t_ext` where ext is 1 (the
    /// countdown starts now), the count c on dying cells, 0 where no countdown runs (healthy
    /// cloud or no cloud). Density fades dying cells by `remaining / t_ext`.
    pub fn remaining(&self, i: usize, j: usize, k: usize) -> u32 {
        if !self.cld.get(i, j, k) {
            return 0;
        }
        if self.ext.get(i, j, k) {
            return self.t_ext;
        }
        self.timer.iter().enumerate().map(|(b, t)| (t.get(i, j, k) as u32) << b).sum()
    }

    /// Fraction of cells with cloud.
    pub fn coverage(&self) -> f64 {
        self.cld.count_ones() as f64 / self.dims.cells() as f64
    }

    /// Timer bits as a value per cell (the raw count c), x fastest.
    pub fn timer_values(&self) -> Vec<u8> {
        let mut v = vec![0u8; self.dims.cells()];
        for (b, t) in self.timer.iter().enumerate() {
            for (x, bit) in v.iter_mut().zip(t.to_bytes()) {
                *x |= bit << b;
            }
        }
        v
    }

    fn same_shape(&self, o: &State) -> bool {
        self.dims == o.dims && self.timer.len() == o.timer.len()
    }
}

/// Wind displacements carried between steps (fractional parts, per layer).
#[derive(Debug, Clone, PartialEq, Default)]
struct WindAcc {
    acc: Vec<[f64; 2]>,
}

/// A running automaton: state, compiled rule, seed, and a cache of the forcing fields.
pub struct Automaton {
    pub state: State,
    back: State,
    rule: kernel::Compiled,
    pub seed: u64,
    /// Forcing used by [`Automaton::step`] (none by default).
    pub forcing: StepForcing,
    cache: Option<(Vec<Ellipsoid>, f64, Fields)>,
    wind: WindAcc,
    /// A truth-table rule replacing the offset rule's eqs. 1–8 (forcing and wind still apply).
    table: Option<table::CompiledTable>,
    /// Forcing work per layer at the last step, where the next step cuts its thread slabs.
    balance: kernel::Balance,
}

impl Automaton {
    /// A seeded initial state (§2.3) for `rule`.
    pub fn new(rule: &RuleSpec, dims: Dims, seed: u64) -> Result<Automaton> {
        rule.validate()?;
        Automaton::from_state(rule, State::seeded(dims, rule.t_ext, seed)?, seed)
    }

    /// Continue from a given state (e.g. loaded); the state's countdown must fit the rule's T_ext.
    pub fn from_state(rule: &RuleSpec, state: State, seed: u64) -> Result<Automaton> {
        let compiled = kernel::Compiled::new(rule)?;
        let state = io::retime(state, rule.t_ext)?;
        let mut back = State::zeros(state.dims, rule.t_ext)?;
        back.step = state.step;
        Ok(Automaton {
            state,
            back,
            rule: compiled,
            seed,
            forcing: StepForcing::none(),
            cache: None,
            wind: WindAcc::default(),
            table: None,
            balance: kernel::Balance::default(),
        })
    }

    pub fn rule(&self) -> &RuleSpec {
        &self.rule.spec
    }

    /// Step with a truth-table rule instead of the offset rule (None: back to the offset rule).
    /// The forcing and wind of each step still apply after the table. Saved states record the
    /// offset rule; pass the table again when continuing.
    pub fn set_table(&mut self, t: Option<&TableRule>) -> Result<()> {
        self.table = t.map(table::CompiledTable::new).transpose()?;
        Ok(())
    }

    pub fn table(&self) -> Option<&TableRule> {
        self.table.as_ref().map(|t| &t.rule)
    }

    /// One step with [`Automaton::forcing`].
    pub fn step(&mut self) -> Result<()> {
        let f = std::mem::replace(&mut self.forcing, StepForcing::none());
        let r = self.step_with(&f);
        self.forcing = f;
        r
    }

    /// One step: rules, then the forcing's stochastic terms, then wind advection.
    pub fn step_with(&mut self, f: &StepForcing) -> Result<()> {
        let d = self.state.dims;
        f.validate(d)?;
        let stochastic = f.is_stochastic();
        if stochastic {
            let fresh = match &self.cache {
                Some((s, b, _)) => s != &f.sources || *b != f.background_ext,
                None => true,
            };
            if fresh {
                let fields = Fields::build(d, &f.sources, f.background_ext)?;
                self.cache = Some((f.sources.clone(), f.background_ext, fields));
            }
        }
        let shift = self.wind_shift(f.wind.as_ref());
        let t = self.state.step;
        let active = match (&self.cache, stochastic) {
            (Some((_, _, fields)), true) => Some(kernel::Active {
                fields,
                ext_mode: f.ext_mode,
                supply: t.is_multiple_of(f.supply_interval as u64),
                keys: [0, 1, 2].map(|i| forcing::field_key(self.seed, t, i)),
            }),
            _ => None,
        };
        debug_assert!(self.state.same_shape(&self.back));
        let words = d.nx.div_ceil(64) * d.ny * d.nz;
        let parallel = words >= kernel::SEQUENTIAL_WORDS;
        match &self.table {
            Some(tb) => {
                table::step(tb, &self.state, &mut self.back, parallel);
                kernel::post(&mut self.back, active.as_ref(), &shift, parallel);
                self.back.step = t + 1;
                std::mem::swap(&mut self.state, &mut self.back);
            }
            None if kernel::can_step_in_place(&self.rule) => {
                let (st, b) = (&mut self.state, &mut self.balance);
                kernel::step_in_place_balanced(&self.rule, st, active.as_ref(), &shift, parallel, b);
                self.state.step = t + 1;
            }
            None => {
                let (src, dst, b) = (&self.state, &mut self.back, &mut self.balance);
                kernel::step_balanced(&self.rule, src, dst, active.as_ref(), &shift, parallel, b);
                self.back.step = t + 1;
                std::mem::swap(&mut self.state, &mut self.back);
            }
        }
        Ok(())
    }

    /// Whole-cell displacement of every layer this step; the fractions carry over.
    fn wind_shift(&mut self, wind: Option<&Wind>) -> Vec<(i64, i64)> {
        let nz = self.state.dims.nz;
        let Some(w) = wind else { return Vec::new() };
        if self.wind.acc.len() != nz {
            self.wind.acc = vec![[0.0; 2]; nz];
        }
        (0..nz)
            .map(|k| {
                let dv = w.displacement(k);
                let a = &mut self.wind.acc[k];
                a[0] += dv[0];
                a[1] += dv[1];
                let s = [a[0].floor(), a[1].floor()];
                a[0] -= s[0];
                a[1] -= s[1];
                (s[0] as i64, s[1] as i64)
            })
            .collect()
    }
}

impl Automaton {
    /// Fractional wind displacement carried per layer, for checkpoints: a run restarted from a
    /// saved state continues bit-identically only if it carries the same fractions.
    pub fn wind_carry(&self) -> Vec<[f64; 2]> {
        self.wind.acc.clone()
    }

    /// Restore the carried fractions of [`Automaton::wind_carry`].
    pub fn set_wind_carry(&mut self, carry: Vec<[f64; 2]>) {
        self.wind.acc = carry;
    }
}
