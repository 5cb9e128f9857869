//! Smoothing straight from the bit planes, one 8³ tile at a time.
//!
//! A tile reads its source window (the tile plus the kernel radius on every side) row by row
//! from the packed `cld` words. For separable kernels of radius ≤ 3 the x pass is a table
//! lookup: the 4 + 2r window bits of four neighbouring outputs index a table of their four
//! x-filtered sums, so a row of 8 outputs costs two lookups; the y and z passes then run over
//! small cache-resident buffers. Fading cells, wide kernels and the non-separable metaball
//! unpack the window to floats first. Nothing is ever expanded to a whole-grid byte array.
//!
//! Every output is the same sequence of float operations whatever the threading, and all sums
//! add non-negative terms in a fixed order, so a subset of cloud never sums above the full
//! kernel: densities lie in [0, 1], and exactly 1 inside a solid block.

use crate::kernel::{Boundary, KernelSpec, Shape};
use nimbus_core::{BitGrid, Dims, Error, Result};

/// Edge of a compute tile in cells.
pub const TILE: usize = 8;
const T: usize = TILE;
/// Largest radius for which the x pass uses a lookup table (4 + 2r index bits).
const TABLE_MAX_RADIUS: usize = 3;

/// Extinction countdown of the automaton, for fading cells.
#[derive(Debug, Clone, Copy)]
pub struct Fade<'a> {
    /// Bit-sliced remaining count: `timer[b]` holds bit b of each cell's count.
    pub timer: &'a [BitGrid],
    /// The disappearing time T_ext the counts are measured against.
    pub t_ext: u32,
}

/// What the density is made from: the cloud bits and, optionally, their extinction countdown.
///
/// A cloud cell contributes 1; with `fade`, a cloud cell whose countdown `c` is non-zero
/// contributes `min(c, t_ext) / t_ext` instead, so it thins out linearly over its last T_ext
/// steps rather than vanishing at once.
#[derive(Debug, Clone, Copy)]
pub struct Source<'a> {
    pub cld: &'a BitGrid,
    pub fade: Option<Fade<'a>>,
}

impl<'a> Source<'a> {
    pub fn new(cld: &'a BitGrid) -> Source<'a> {
        Source { cld, fade: None }
    }

    pub fn with_fade(cld: &'a BitGrid, timer: &'a [BitGrid], t_ext: u32) -> Source<'a> {
        Source { cld, fade: Some(Fade { timer, t_ext }) }
    }

    pub fn dims(&self) -> Dims {
        self.cld.dims()
    }

    /// Check that the fade planes match the cloud plane.
    pub fn check(&self) -> Result<()> {
        if let Some(f) = &self.fade {
            if f.t_ext == 0 {
                return Err(Error::new("fading needs T_ext >= 1")
                    .with_help("give the automaton's t_ext, or turn fading off"));
            }
            if f.timer.len() > 32 {
                return Err(Error::new(format!(
                    "{} countdown bit planes; at most 32 are supported",
                    f.timer.len()
                )));
            }
            if let Some(t) = f.timer.iter().find(|t| t.dims() != self.cld.dims()) {
                return Err(Error::new(format!(
                    "countdown plane is {} but the cloud plane is {}",
                    t.dims(),
                    self.cld.dims()
                )));
            }
        }
        Ok(())
    }

    /// The source value of one cell (reference path; the tiles compute the same per row).
    pub fn value(&self, i: usize, j: usize, k: usize) -> f32 {
        if !self.cld.get(i, j, k) {
            return 0.0;
        }
        match &self.fade {
            None => 1.0,
            Some(f) => {
                let c: u32 = f.timer.iter().enumerate().map(|(b, t)| (t.get(i, j, k) as u32) << b).sum();
                fade_factor(c, f.t_ext)
            }
        }
    }
}

/// Contribution of a cloud cell with countdown `c`: 1 when not counting down, else c / T_ext.
#[inline]
pub fn fade_factor(c: u32, t_ext: u32) -> f32 {
    if c == 0 {
        1.0
    } else {
        c.min(t_ext) as f32 / t_ext as f32
    }
}

#[inline]
fn wrap(c: isize, n: usize, periodic: bool) -> Option<usize> {
    if periodic {
        Some(c.rem_euclid(n as isize) as usize)
    } else if c >= 0 && (c as usize) < n {
        Some(c as usize)
    } else {
        None
    }
}

/// `len` (≤ 64) bits of row (j, k) starting at x = `x0`; cells outside read as the boundary says.
#[inline]
pub(crate) fn row_bits(g: &BitGrid, j: isize, k: isize, x0: isize, len: usize, periodic: bool) -> u64 {
    let d = g.dims();
    let (Some(j), Some(k)) = (wrap(j, d.ny, periodic), wrap(k, d.nz, periodic)) else {
        return 0;
    };
    let row = g.row(j, k);
    let mask = if len >= 64 { !0 } else { (1u64 << len) - 1 };
    if x0 >= 0 && x0 as usize + len <= d.nx {
        let s = x0 as usize;
        let (w, sh) = (s / 64, s % 64);
        let mut v = row[w] >> sh;
        if sh + len > 64 {
            v |= row[w + 1] << (64 - sh);
        }
        return v & mask;
    }
    let mut v = 0u64;
    for t in 0..len {
        if let Some(x) = wrap(x0 + t as isize, d.nx, periodic) {
            v |= ((row[x / 64] >> (x % 64)) & 1) << t;
        }
    }
    v
}

/// A kernel prepared for tiles: normalising total, x-pass table, non-zero rows.
#[derive(Debug, Clone)]
pub(crate) struct Compiled {
    pub r: usize,
    pub periodic: bool,
    /// 1-D weights of a separable kernel.
    sep: Option<Vec<f32>>,
    /// For a full kernel: (dy + r, dz + r, x profile) of every row with a non-zero weight.
    rows: Vec<(usize, usize, Vec<f32>)>,
    /// x-pass table: 4 + 2r window bits → the 4 x-filtered sums.
    table: Option<Vec<[f32; 4]>>,
    /// Sum of all weights, computed in the order the tiles sum.
    total: f32,
}

impl Compiled {
    pub fn new(k: &KernelSpec) -> Compiled {
        let r = k.radius;
        let n = 2 * r + 1;
        let periodic = k.boundary == Boundary::Periodic;
        match &k.shape {
            Shape::Separable(w) => {
                let wx_sum = xsum(w, |_| 1.0);
                let total =
                    w.iter().fold(0.0f32, |a, &wz| a + wz * w.iter().fold(0.0f32, |b, &wy| b + wy * wx_sum));
                let table = (r <= TABLE_MAX_RADIUS).then(|| {
                    (0..1usize << (4 + 2 * r))
                        .map(|idx| {
                            let mut o4 = [0.0f32; 4];
                            for (o, v) in o4.iter_mut().enumerate() {
                                *v = xsum(w, |d| ((idx >> (o + d)) & 1) as f32);
                            }
                            o4
                        })
                        .collect()
                });
                Compiled { r, periodic, sep: Some(w.clone()), rows: Vec::new(), table, total }
            }
            Shape::Full(w) => {
                let mut rows = Vec::new();
                for dz in 0..n {
                    for dy in 0..n {
                        let p = w[(dz * n + dy) * n..(dz * n + dy + 1) * n].to_vec();
                        if p.iter().any(|&v| v != 0.0) {
                            rows.push((dy, dz, p));
                        }
                    }
                }
                let total = rows.iter().fold(0.0f32, |a, (_, _, p)| a + xsum(p, |_| 1.0));
                Compiled { r, periodic, sep: None, rows, table: None, total }
            }
        }
    }

    /// Window edge: the tile plus the radius on both sides.
    fn win(&self) -> usize {
        T + 2 * self.r
    }

    pub fn scratch(&self) -> Scratch {
        let w = self.win();
        Scratch {
            bits: vec![0; w * w],
            vals: vec![0.0; w * w * w],
            xs: vec![0.0; w * w * T],
            ys: vec![0.0; w * T * T],
            out: vec![0.0; T * T * T],
            layer: vec![false; w],
        }
    }

    /// Density of the tile whose first cell is (x0, y0, z0) into `s.out` (x fastest, 8³; cells
    /// past the grid edge are computed but meaningless). Returns false, leaving `out` stale,
    /// when the source window holds no cloud at all (the tile is all zero).
    pub fn tile(&self, src: &Source, x0: usize, y0: usize, z0: usize, s: &mut Scratch) -> bool {
        let w = self.win();
        let r = self.r as isize;
        let (bx, by, bz) = (x0 as isize - r, y0 as isize - r, z0 as isize - r);
        let mut any = false;
        for zz in 0..w {
            for yy in 0..w {
                let b = row_bits(src.cld, by + yy as isize, bz + zz as isize, bx, w, self.periodic);
                s.bits[zz * w + yy] = b;
                any |= b != 0;
            }
        }
        if !any {
            return false;
        }
        let direct = src.fade.is_some() || self.table.is_none() || self.sep.is_none();
        if direct {
            self.unpack(src, bx, by, bz, s);
        }
        match &self.sep {
            Some(wt) => self.separable(wt, direct, s),
            None => self.full(s),
        }
        true
    }

    /// Source values of the window as floats (cloud bits times their fade factor).
    fn unpack(&self, src: &Source, bx: isize, by: isize, bz: isize, s: &mut Scratch) {
        let w = self.win();
        for zz in 0..w {
            for yy in 0..w {
                let b = s.bits[zz * w + yy];
                let v = &mut s.vals[(zz * w + yy) * w..(zz * w + yy + 1) * w];
                match (&src.fade, b) {
                    (_, 0) => v.fill(0.0),
                    (None, _) => {
                        for (t, x) in v.iter_mut().enumerate() {
                            *x = ((b >> t) & 1) as f32;
                        }
                    }
                    (Some(f), _) => {
                        let mut c = [0u32; 64];
                        for (p, plane) in f.timer.iter().enumerate() {
                            let tb =
                                row_bits(plane, by + yy as isize, bz + zz as isize, bx, w, self.periodic) & b;
                            for (t, ct) in c.iter_mut().take(w).enumerate() {
                                *ct |= (((tb >> t) & 1) as u32) << p;
                            }
                        }
                        for (t, x) in v.iter_mut().enumerate() {
                            *x = if (b >> t) & 1 == 1 { fade_factor(c[t], f.t_ext) } else { 0.0 };
                        }
                    }
                }
            }
        }
    }

    fn separable(&self, wt: &[f32], direct: bool, s: &mut Scratch) {
        let w = self.win();
        let n = wt.len();
        // x pass: (w·w) rows of 8 outputs.
        for zz in 0..w {
            let mut layer_any = false;
            for yy in 0..w {
                let row = zz * w + yy;
                let b = s.bits[row];
                let xs = &mut s.xs[row * T..(row + 1) * T];
                if b == 0 {
                    xs.fill(0.0);
                    continue;
                }
                layer_any = true;
                if direct {
                    let v = &s.vals[row * w..(row + 1) * w];
                    for (o, x) in xs.iter_mut().enumerate() {
                        *x = xsum(wt, |d| v[o + d]);
                    }
                } else if let Some(tab) = &self.table {
                    let m = (1usize << (4 + 2 * self.r)) - 1;
                    xs[..4].copy_from_slice(&tab[b as usize & m]);
                    xs[4..].copy_from_slice(&tab[(b >> 4) as usize & m]);
                }
            }
            s.layer[zz] = layer_any;
        }
        // y pass: w layers of 8×8.
        for zz in 0..w {
            let ys = &mut s.ys[zz * T * T..(zz + 1) * T * T];
            if !s.layer[zz] {
                ys.fill(0.0);
                continue;
            }
            for y in 0..T {
                let mut acc = [0.0f32; T];
                for (dy, &wy) in wt.iter().enumerate() {
                    let xs = &s.xs[(zz * w + y + dy) * T..(zz * w + y + dy + 1) * T];
                    for o in 0..T {
                        acc[o] += wy * xs[o];
                    }
                }
                ys[y * T..(y + 1) * T].copy_from_slice(&acc);
            }
        }
        // z pass and normalisation.
        for z in 0..T {
            for y in 0..T {
                let mut acc = [0.0f32; T];
                for dz in 0..n {
                    if !s.layer[z + dz] {
                        continue;
                    }
                    let ys = &s.ys[((z + dz) * T + y) * T..((z + dz) * T + y + 1) * T];
                    for o in 0..T {
                        acc[o] += wt[dz] * ys[o];
                    }
                }
                let out = &mut s.out[(z * T + y) * T..(z * T + y + 1) * T];
                for o in 0..T {
                    out[o] = acc[o] / self.total;
                }
            }
        }
    }

    fn full(&self, s: &mut Scratch) {
        let w = self.win();
        for z in 0..T {
            for y in 0..T {
                let mut acc = [0.0f32; T];
                for (dy, dz, p) in &self.rows {
                    let row = (z + dz) * w + y + dy;
                    if s.bits[row] == 0 {
                        continue;
                    }
                    let v = &s.vals[row * w..(row + 1) * w];
                    for o in 0..T {
                        acc[o] += xsum(p, |d| v[o + d]);
                    }
                }
                let out = &mut s.out[(z * T + y) * T..(z * T + y + 1) * T];
                for o in 0..T {
                    out[o] = acc[o] / self.total;
                }
            }
        }
    }
}

/// Σ_d w[d]·v(d) in ascending d: the one x-sum every path uses, so they agree bit for bit.
#[inline(always)]
fn xsum(w: &[f32], v: impl Fn(usize) -> f32) -> f32 {
    let mut a = 0.0f32;
    for (d, &wd) in w.iter().enumerate() {
        a += wd * v(d);
    }
    a
}

/// Per-task buffers of a tile computation (a few KiB, cache-resident).
pub(crate) struct Scratch {
    bits: Vec<u64>,
    vals: Vec<f32>,
    xs: Vec<f32>,
    ys: Vec<f32>,
    pub out: Vec<f32>,
    layer: Vec<bool>,
}
