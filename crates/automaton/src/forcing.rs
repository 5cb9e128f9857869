//! Stochastic supply and extinction (Dobashi et al. 2000) and wind advection.
//!
//! Probability fields p_hum, p_act, p_ext are built from ellipsoid sources and applied after the
//! rules of each step, only where a field is non-zero:
//!
//! ```text
//! hum |= IS(rnd < p_hum)      act |= IS(rnd < p_act)        (every `supply_interval` steps)
//! ExtMode::Remove:  cld &= ¬IS(rnd < p_ext)                   (Dobashi 2000)
//! ExtMode::Seed:    ext |= IS(rnd < p_ext) where cld ∧ ¬ext ∧ not dying   (Dobashi 1998 / Fan 2014)
//! ```
//!
//! Masks for 64 cells at once compare a uniform `u` against `p` bit by bit from the most
//! significant bit (each random word supplies one bit of `u` for all 64 lanes) and stop as soon as
//! every lane is decided — about 7 random words per 64 cells whatever the precision, and exact for
//! the quantised `p` (see [`FieldWord`]). Random words are a pure function of
//! (seed, step, field, word index, draw number), so results never depend on threads.

use nimbus_core::rng::{hash4, mix64};
use nimbus_core::{Dims, Error, Result};
use serde::{Deserialize, Serialize};

/// How an ellipsoid's strength falls off with `d = Σ (x_i − c_i)² / r_i²` (d < 1 inside).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Falloff {
    /// Intel "LuckyCloud": s = e^(−d) inside, 0 outside.
    #[default]
    Exp,
    /// s = 1 inside, 0 outside.
    Constant,
    /// s = (1 − d)² inside: smooth to zero at the rim.
    Smooth,
    /// Wyvill's field function of a = √d (Dobashi 2000's metaballs).
    Wyvill,
}

impl Falloff {
    pub fn parse(s: &str) -> Result<Falloff> {
        Ok(match s {
            "exp" => Falloff::Exp,
            "constant" => Falloff::Constant,
            "smooth" => Falloff::Smooth,
            "wyvill" => Falloff::Wyvill,
            _ => {
                return Err(Error::new(format!("unknown falloff '{s}'"))
                    .with_help("use exp, constant, smooth or wyvill"))
            }
        })
    }

    /// Strength s(d) in [0, 1]; 0 for d ≥ 1.
    pub fn eval(self, d: f64) -> f64 {
        if d.is_nan() || d >= 1.0 {
            return 0.0;
        }
        match self {
            Falloff::Exp => (-d).exp(),
            Falloff::Constant => 1.0,
            Falloff::Smooth => (1.0 - d) * (1.0 - d),
            Falloff::Wyvill => {
                let a2 = d;
                let a4 = a2 * a2;
                (-4.0 / 9.0 * a4 * a2 + 17.0 / 9.0 * a4 - 22.0 / 9.0 * a2 + 1.0).clamp(0.0, 1.0)
            }
        }
    }
}

/// p_ext removes cloud directly, or seeds the ext wave.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExtMode {
    /// Dobashi 2000 (default): `cld &= ¬IS(rnd < p_ext)`, cell by cell.
    #[default]
    Remove,
    /// Dobashi 1998 / Fan 2014: `ext |= IS(rnd < p_ext)` on healthy cloud, so the cloud fades by
    /// the ext wave and the T_ext countdown. One seed can end a whole connected cloud, so useful
    /// p_ext are far smaller than in `Remove` mode (≈ 1e−5 to 1e−3).
    Seed,
}

/// An ellipsoid source (cell units: cell (i, j, k) has its centre at (i, j, k)).
/// Inside, supply is `p_hum·s`, `p_act·s`; extinction is `p_ext·(1 − s)` for d < reach², so it is
/// likely toward the rim and in a shell around the ellipsoid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ellipsoid {
    pub center: [f64; 3],
    pub radii: [f64; 3],
    #[serde(default)]
    pub falloff: Falloff,
    pub p_hum: f64,
    pub p_act: f64,
    pub p_ext: f64,
    /// Extent of the extinction shell as a multiple of the radii (≥ 1).
    #[serde(default = "default_reach")]
    pub reach: f64,
}

fn default_reach() -> f64 {
    1.25
}

fn check_prob(what: &str, p: f64) -> Result<()> {
    if !(0.0..=1.0).contains(&p) {
        return Err(Error::new(format!("{what} = {p} is not a probability"))
            .with_help("probabilities are numbers from 0 to 1"));
    }
    Ok(())
}

impl Ellipsoid {
    /// LuckyCloud's supply (p_hum 0.05, p_act 0.001, exp falloff) with p_ext 0.02 (LuckyCloud's
    /// 0.2 with its height factor removed made clouds too small on grids of 64–256 cells).
    pub fn lucky(center: [f64; 3], radii: [f64; 3]) -> Ellipsoid {
        Ellipsoid {
            center,
            radii,
            falloff: Falloff::Exp,
            p_hum: 0.05,
            p_act: 0.001,
            p_ext: 0.02,
            reach: 1.25,
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.center.iter().any(|c| !c.is_finite() || c.abs() > 1e9) {
            return Err(Error::new(format!(
                "ellipsoid centre {:?} (in cells) is not finite or beyond ±1e9 cells",
                self.center
            ))
            .with_help(
                "place the source near the grid: check its centre against the bounding box and its cell size",
            ));
        }
        if self.radii.iter().any(|r| !r.is_finite() || *r <= 0.0 || *r > 1e9) {
            return Err(Error::new(format!(
                "ellipsoid radii {:?} (in cells) must be positive, finite and at most 1e9 cells",
                self.radii
            ))
            .with_help(
                "give radii of a few cells to the size of the grid (in the units of the bounding box)",
            ));
        }
        check_prob("p_hum", self.p_hum)?;
        check_prob("p_act", self.p_act)?;
        check_prob("p_ext", self.p_ext)?;
        if !(self.reach >= 1.0 && self.reach <= 100.0) {
            return Err(Error::new(format!("ellipsoid reach {} must be in [1, 100]", self.reach)));
        }
        Ok(())
    }

    fn d(&self, p: [f64; 3]) -> f64 {
        (0..3).map(|a| ((p[a] - self.center[a]) / self.radii[a]).powi(2)).sum()
    }

    /// (p_hum, p_act, p_ext) this source gives cell (i, j, k).
    pub fn probabilities(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        let d = self.d([i as f64, j as f64, k as f64]);
        let s = self.falloff.eval(d);
        let ext = if d < self.reach * self.reach { self.p_ext * (1.0 - s) } else { 0.0 };
        [self.p_hum * s, self.p_act * s, ext]
    }

    /// Cell range per axis that can receive a non-zero value, clipped to the grid.
    fn cell_range(&self, dims: Dims) -> Option<[(usize, usize); 3]> {
        let n = dims.as_array();
        let mut r = [(0, 0); 3];
        for a in 0..3 {
            let ext = self.radii[a] * self.reach;
            let lo = (self.center[a] - ext).floor().max(0.0);
            let hi = (self.center[a] + ext).ceil().min(n[a] as f64 - 1.0);
            if hi < lo {
                return None;
            }
            r[a] = (lo as usize, hi as usize + 1);
        }
        Some(r)
    }
}

/// Wind as advection (Dobashi 2000): layer z moves `speed(z)` cells per step along `direction`
/// (horizontal); fractional displacements accumulate; cells leaving the grid vanish.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Wind {
    /// Horizontal direction (x, y); normalised when applied.
    pub direction: [f64; 2],
    /// Cells per step: one value for every layer, or one per layer z (bottom first).
    pub speed: Vec<f64>,
}

impl Wind {
    pub fn validate(&self, nz: usize) -> Result<()> {
        let [x, y] = self.direction;
        if !(x.is_finite() && y.is_finite()) || x.hypot(y) < 1e-12 {
            return Err(Error::new(format!(
                "wind direction {:?} must be a finite, non-zero (x, y)",
                self.direction
            )));
        }
        if self.speed.len() != 1 && self.speed.len() != nz {
            return Err(Error::new(format!(
                "wind has {} speeds; give one for all layers or one per layer ({nz})",
                self.speed.len()
            )));
        }
        if let Some(v) = self.speed.iter().find(|v| !v.is_finite() || v.abs() > 1e6) {
            return Err(Error::new(format!(
                "wind speed {v:.3e} cells per step is not finite or beyond ±1e6"
            ))
            .with_help("a wind moves cloud a fraction of a cell to a few cells per automaton step"));
        }
        Ok(())
    }

    /// Displacement (x, y) of layer z in one step, in cells.
    pub fn displacement(&self, z: usize) -> [f64; 2] {
        let v = if self.speed.len() == 1 { self.speed[0] } else { self.speed[z] };
        let [x, y] = self.direction;
        let l = x.hypot(y);
        [v * x / l, v * y / l]
    }
}

/// Everything the environment supplies to one step; a script layer can build one per step from
/// sampled schedules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepForcing {
    pub sources: Vec<Ellipsoid>,
    /// A uniform p_ext everywhere (erodes stray cloud far from the sources); 0 for none.
    #[serde(default)]
    pub background_ext: f64,
    #[serde(default)]
    pub ext_mode: ExtMode,
    /// Supply hum/act every this many steps (LuckyCloud: 5); extinction acts every step.
    #[serde(default = "one")]
    pub supply_interval: u32,
    #[serde(default)]
    pub wind: Option<Wind>,
}

fn one() -> u32 {
    1
}

impl StepForcing {
    /// No forcing at all: the deterministic rules alone. (Its `ext_mode` is `Seed`, the mode
    /// callers get when they add sources to it with `..StepForcing::none()`.)
    pub fn none() -> StepForcing {
        StepForcing {
            sources: Vec::new(),
            background_ext: 0.0,
            ext_mode: ExtMode::Seed,
            supply_interval: 1,
            wind: None,
        }
    }

    /// The default scene of `nimbus simulate`: two overlapping [`Ellipsoid::lucky`] sources (with
    /// p_ext 0.02) low in the grid, a weak background extinction (0.005) that erodes the §2.3 random start,
    /// Dobashi 2000 removal, supply every 5 steps (as LuckyCloud), no wind.
    pub fn default_for(dims: Dims) -> StepForcing {
        let [nx, ny, nz] = dims.as_array().map(|n| n as f64);
        // Removal cell by cell wants a weaker p_ext than LuckyCloud's on grids of 64–256 cells.
        let src = |cx: f64, cy: f64, cz: f64, r: f64| Ellipsoid {
            p_ext: 0.02,
            ..Ellipsoid::lucky([cx * nx, cy * ny, cz * nz], [r * nx, r * ny, 0.6 * r * nz])
        };
        StepForcing {
            sources: vec![src(0.4, 0.45, 0.35, 0.22), src(0.62, 0.55, 0.4, 0.16)],
            background_ext: 0.005,
            ext_mode: ExtMode::Remove,
            supply_interval: 5,
            wind: None,
        }
    }

    pub fn validate(&self, dims: Dims) -> Result<()> {
        for (n, s) in self.sources.iter().enumerate() {
            s.validate().map_err(|e| e.context(format!("forcing source {n}")))?;
        }
        check_prob("background_ext", self.background_ext)?;
        if self.supply_interval == 0 {
            return Err(Error::new("supply_interval must be at least 1 step"));
        }
        if let Some(w) = &self.wind {
            w.validate(dims.nz)?;
        }
        Ok(())
    }

    pub fn is_stochastic(&self) -> bool {
        self.background_ext > 0.0
            || self.sources.iter().any(|s| s.p_hum > 0.0 || s.p_act > 0.0 || s.p_ext > 0.0)
    }
}

/// The 64 quantised probabilities of one word: lane c has `p = q_c · 2^−(8+e)` with the 8-bit
/// `q_c` bit-sliced in `planes` (`planes[b]` = bit b), or exactly 1 where `one` is set.
/// `e` is chosen per word so the largest q is ≥ 128: 8 significant bits, relative error ≤ 2^−8.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct FieldWord {
    pub e: u8,
    pub one: u64,
    /// Lanes with p > 0.
    pub nonzero: u64,
    pub planes: [u64; 8],
}

/// Largest exponent: probabilities below 2^−64 quantise to zero.
const MAX_E: i32 = 56;

impl FieldWord {
    /// Quantise up to 64 probabilities (lane c = `p[c]`).
    pub fn quantise(p: &[f64]) -> FieldWord {
        let mut w = FieldWord::default();
        let pmax = p.iter().copied().filter(|&x| x < 1.0).fold(0.0f64, f64::max);
        let mut e = 0i32;
        let mut scale = 256.0;
        while e < MAX_E && pmax * scale * 2.0 < 255.5 {
            e += 1;
            scale *= 2.0;
        }
        w.e = e as u8;
        for (c, &x) in p.iter().enumerate() {
            if x >= 1.0 {
                w.one |= 1 << c;
                w.nonzero |= 1 << c;
                continue;
            }
            let q = ((x * scale + 0.5) as u64).min(255);
            if q > 0 {
                w.nonzero |= 1 << c;
                for b in 0..8 {
                    w.planes[b] |= ((q >> b) & 1) << c;
                }
            }
        }
        w
    }

    /// Lane c's quantised probability as (q, e, one).
    pub fn lane(&self, c: usize) -> (u32, u8, bool) {
        let q = (0..8).map(|b| (((self.planes[b] >> c) & 1) as u32) << b).sum();
        (q, self.e, (self.one >> c) & 1 == 1)
    }

    /// Lane c's probability as a number.
    pub fn prob(&self, c: usize) -> f64 {
        let (q, e, one) = self.lane(c);
        if one {
            1.0
        } else {
            q as f64 * 2f64.powi(-(8 + e as i32))
        }
    }
}

/// Version of the forcing's random stream ([`draw`]): bumped whenever a seed's draws change, so
/// stored automaton states (checkpoints) of one version are never resumed by another.
pub const RANDOM_STREAM: u32 = 2;

/// Random word `i` for word `n` of a field: a pure function of its key and counters. wyrand's
/// output function (one 64 × 64 → 128-bit multiply, high ^ low) on the Weyl sequence
/// `base + (i + 1) · 0xa0761d6478bd642f` from the word's base ([`word_base`]); it replaced
/// SplitMix64's two-multiply finaliser (session 3), which made the draws the forcing's cost.
#[inline(always)]
pub fn draw(base: u64, i: u32) -> u64 {
    let s = base.wrapping_add((i as u64 + 1).wrapping_mul(0xa076_1d64_78bd_642f));
    let t = (s as u128) * ((s ^ 0xe703_7ed1_a0b4_28db) as u128);
    (t >> 64) as u64 ^ t as u64
}

/// Per-word stream base for the field key.
#[inline(always)]
pub fn word_base(key: u64, n: u64) -> u64 {
    mix64(key ^ n.wrapping_mul(0xd6e8_feb8_6659_fd93))
}

/// The key of field `f` (0 hum, 1 act, 2 ext) at step `step`.
pub fn field_key(seed: u64, step: u64, f: u64) -> u64 {
    hash4(seed, step, f, 0xc10d_5eed)
}

/// Bernoulli mask for the lanes in `eligible`: bit c is 1 with probability lane c's p.
/// MSB-first comparison of u (one bit per draw) with p; stops when every lane is decided.
/// Draws go in groups (all leading zeros of p, then p's bits four at a time): the hashes of a
/// group are independent, so they overlap in the pipeline, and `und` is tested once per group
/// (a decided word ignores further draws, so the result is that of testing after every draw).
#[inline]
pub fn bernoulli(fw: &FieldWord, eligible: u64, key: u64, n: u64) -> u64 {
    let mut und = eligible & fw.nonzero & !fw.one;
    let mut res = eligible & fw.one;
    if und == 0 {
        return res;
    }
    let base = word_base(key, n);
    let e = fw.e as u32;
    // Leading zero bits of p: a lane with u-bit 1 is decided (u > p); 0 keeps it open. All e
    // draws before one test: they are independent (they overlap in the pipeline) and a test
    // per few draws is a data-dependent branch the predictor misses.
    let mut z = 0;
    for i in 0..e {
        z |= draw(base, i);
    }
    und &= !z;
    if und == 0 {
        return res;
    }
    // p's 8 bits, most significant first, four draws per test.
    for g in 0..2u32 {
        let r: [u64; 4] = std::array::from_fn(|j| draw(base, e + 4 * g + j as u32));
        for (j, &r) in r.iter().enumerate() {
            let pb = fw.planes[7 - 4 * g as usize - j];
            res |= und & pb & !r;
            und &= !(pb ^ r);
        }
        if und == 0 {
            break;
        }
    }
    res
}

/// A sparse quantised probability field: only words with a non-zero lane are listed, in word
/// order, each pointing into a table of distinct [`FieldWord`]s (a uniform background or a
/// constant source is one table entry however large).
#[derive(Debug, Clone, PartialEq)]
pub struct ProbField {
    /// (word index, table id), sorted by word index.
    entries: Vec<(u32, u32)>,
    /// `entries` of layer k are `layer[k]..layer[k + 1]`.
    layer: Vec<u32>,
    table: Vec<FieldWord>,
    lookup: std::collections::HashMap<FieldWord, u32>,
    /// A uniform background: every word holds `.0` (`.1` as the last word of a row) unless
    /// listed in `sparse`, so the kernel can walk the words it touches instead of every entry.
    background: Option<(FieldWord, FieldWord)>,
    /// The entries that differ from the background, with per-layer bounds as `layer`.
    sparse: Vec<(u32, u32)>,
    sparse_layer: Vec<u32>,
}

impl ProbField {
    fn empty() -> ProbField {
        ProbField {
            entries: Vec::new(),
            layer: vec![0],
            table: Vec::new(),
            lookup: Default::default(),
            background: None,
            sparse: Vec::new(),
            sparse_layer: vec![0],
        }
    }

    /// The uniform background (full word, last word of a row), if the field has one.
    pub fn background(&self) -> Option<&(FieldWord, FieldWord)> {
        self.background.as_ref()
    }

    /// With a background: the words of layer k that differ from it, (word index, field word).
    #[inline]
    pub fn sparse_layer(&self, k: usize) -> &[(u32, u32)] {
        &self.sparse[self.sparse_layer[k] as usize..self.sparse_layer[k + 1] as usize]
    }

    /// A table entry by id (ids of [`ProbField::sparse_layer`]).
    #[inline]
    pub fn entry(&self, id: u32) -> &FieldWord {
        &self.table[id as usize]
    }

    /// Declare that words not listed differently hold `full` (`last` at a row's end, `wpr`
    /// words per row) and list the exceptions.
    fn set_background(&mut self, full: FieldWord, last: FieldWord, wpr: usize) {
        let (fid, lid) = (self.lookup.get(&full).copied(), self.lookup.get(&last).copied());
        self.sparse.clear();
        self.sparse_layer = vec![0];
        for k in 0..self.layer.len() - 1 {
            for &(n, id) in &self.entries[self.layer[k] as usize..self.layer[k + 1] as usize] {
                let implicit = if n as usize % wpr == wpr - 1 { lid } else { fid };
                if implicit != Some(id) {
                    self.sparse.push((n, id));
                }
            }
            self.sparse_layer.push(self.sparse.len() as u32);
        }
        self.background = Some((full, last));
    }

    /// The field word of word `n` (binary search; the kernel walks [`ProbField::layer`]).
    pub fn word(&self, n: usize) -> Option<&FieldWord> {
        let i = self.entries.binary_search_by_key(&(n as u32), |e| e.0).ok()?;
        Some(&self.table[self.entries[i].1 as usize])
    }

    /// The non-zero words of layer k: (word index, field word).
    #[inline]
    pub fn layer(&self, k: usize) -> impl Iterator<Item = (usize, &FieldWord)> {
        let r = self.layer[k] as usize..self.layer[k + 1] as usize;
        self.entries[r].iter().map(|&(n, id)| (n as usize, &self.table[id as usize]))
    }

    /// The (word index, table id) entries of layer k; ids resolve with [`ProbField::entry`].
    #[inline]
    pub fn layer_entries(&self, k: usize) -> &[(u32, u32)] {
        &self.entries[self.layer[k] as usize..self.layer[k + 1] as usize]
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Listed (non-zero) words.
    pub fn stored_words(&self) -> usize {
        self.entries.len()
    }

    fn push(&mut self, n: usize, w: FieldWord) {
        if w.nonzero != 0 {
            let id = *self.lookup.entry(w).or_insert_with(|| {
                self.table.push(w);
                (self.table.len() - 1) as u32
            });
            self.entries.push((n as u32, id));
        }
    }

    fn end_layer(&mut self) {
        self.layer.push(self.entries.len() as u32);
    }
}

/// The three fields built from a forcing's sources.
#[derive(Debug, Clone, PartialEq)]
pub struct Fields {
    pub dims: Dims,
    pub hum: ProbField,
    pub act: ProbField,
    pub ext: ProbField,
}

impl Fields {
    /// Quantise p_hum, p_act, p_ext of `sources` (combined as independent events,
    /// p = 1 − Π(1 − p_i)) plus `background_ext`.
    pub fn build(dims: Dims, sources: &[Ellipsoid], background_ext: f64) -> Result<Fields> {
        check_prob("background_ext", background_ext)?;
        for s in sources {
            s.validate()?;
        }
        let wpr = dims.nx.div_ceil(64);
        let nwords = wpr * dims.ny * dims.nz;
        if nwords >= u32::MAX as usize {
            return Err(Error::new(format!("a {dims} grid is too large for forcing fields (2^32 words)")));
        }
        nimbus_core::geom::check_memory(nwords as u64 * 24, "the forcing fields")?;
        let mut f =
            Fields { dims, hum: ProbField::empty(), act: ProbField::empty(), ext: ProbField::empty() };
        let ranges: Vec<_> = sources.iter().map(|s| s.cell_range(dims)).collect();
        // Words no source reaches hold the background alone: one quantised word per lane count.
        let bg_word = |lanes: usize| {
            let p: Vec<f64> = (0..64).map(|c| if c < lanes { background_ext } else { 0.0 }).collect();
            FieldWord::quantise(&p)
        };
        let bg_full = bg_word(64);
        let bg_last = bg_word(dims.nx - (wpr - 1) * 64);
        let mut p = vec![[0.0f64; 3]; 64];
        for k in 0..dims.nz {
            for j in 0..dims.ny {
                let here: Vec<usize> = (0..sources.len())
                    .filter(|&s| {
                        ranges[s]
                            .is_some_and(|r| (r[1].0..r[1].1).contains(&j) && (r[2].0..r[2].1).contains(&k))
                    })
                    .collect();
                if here.is_empty() && background_ext == 0.0 {
                    continue;
                }
                for w in 0..wpr {
                    let (i0, i1) = (w * 64, ((w + 1) * 64).min(dims.nx));
                    let overl: Vec<usize> = here
                        .iter()
                        .copied()
                        .filter(|&s| ranges[s].is_some_and(|r| r[0].0 < i1 && r[0].1 > i0))
                        .collect();
                    if overl.is_empty() {
                        if background_ext > 0.0 {
                            let n = (k * dims.ny + j) * wpr + w;
                            f.ext.push(n, if w + 1 == wpr { bg_last } else { bg_full });
                        }
                        continue;
                    }
                    for (c, pc) in p.iter_mut().enumerate() {
                        let i = i0 + c;
                        // Probability that none of the independent events happens.
                        let mut none = [1.0, 1.0, 1.0 - background_ext];
                        if i < i1 {
                            for &s in &overl {
                                let q = sources[s].probabilities(i, j, k);
                                for v in 0..3 {
                                    none[v] *= 1.0 - q[v];
                                }
                            }
                        } else {
                            none = [1.0; 3];
                        }
                        *pc = none.map(|x| 1.0 - x);
                    }
                    let n = (k * dims.ny + j) * wpr + w;
                    let col = |v: usize| -> [f64; 64] { std::array::from_fn(|c| p[c][v]) };
                    f.hum.push(n, FieldWord::quantise(&col(0)));
                    f.act.push(n, FieldWord::quantise(&col(1)));
                    f.ext.push(n, FieldWord::quantise(&col(2)));
                }
            }
            f.hum.end_layer();
            f.act.end_layer();
            f.ext.end_layer();
        }
        if background_ext > 0.0 {
            f.ext.set_background(bg_full, bg_last, wpr);
        }
        Ok(f)
    }

    /// Quantised probability of one cell: (p_hum, p_act, p_ext).
    pub fn prob(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        let n = (k * self.dims.ny + j) * self.dims.nx.div_ceil(64) + i / 64;
        [&self.hum, &self.act, &self.ext].map(|f| f.word(n).map_or(0.0, |w| w.prob(i % 64)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    /// The first implementation: one test of `und` per draw (two in the leading zeros).
    fn bernoulli_stepwise(fw: &FieldWord, eligible: u64, key: u64, n: u64) -> u64 {
        let mut und = eligible & fw.nonzero & !fw.one;
        let mut res = eligible & fw.one;
        if und == 0 {
            return res;
        }
        let base = word_base(key, n);
        let e = fw.e as u32;
        let mut i = 0u32;
        while i < e {
            und &= !draw(base, i);
            i += 1;
            if und == 0 {
                return res;
            }
        }
        for b in (0..8).rev() {
            let r = draw(base, i);
            let pb = fw.planes[b];
            res |= und & pb & !r;
            und &= !(pb ^ r);
            i += 1;
            if und == 0 {
                break;
            }
        }
        res
    }

    #[test]
    fn batched_draws_equal_stepwise() {
        let mut rng = SplitMix64::new(0xbe27);
        for t in 0..20_000 {
            // Probabilities across exponents 0..56 (and exact 0 / 1 lanes).
            let scale = 2f64.powi(-((rng.next_u64() % 60) as i32));
            let p: Vec<f64> = (0..64)
                .map(|_| match rng.next_u64() % 10 {
                    0 => 0.0,
                    1 => 1.0,
                    _ => rng.next_f64() * scale,
                })
                .collect();
            let fw = FieldWord::quantise(&p);
            let elig = match t % 3 {
                0 => !0,
                1 => rng.next_u64(),
                _ => rng.next_u64() & rng.next_u64() & rng.next_u64(),
            };
            let (key, n) = (rng.next_u64(), rng.next_u64() % 1_000_000);
            assert_eq!(bernoulli(&fw, elig, key, n), bernoulli_stepwise(&fw, elig, key, n), "{fw:?}");
        }
    }
}
