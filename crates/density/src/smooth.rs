//! Smoothing straight from the bit planes, one 8³ tile at a time.
//!
//! A tile computes its 8³ cells and the one-cell shell around them (10³), so the majorants of
//! its occupancy bricks, which must cover one cell beyond each brick, come out of the same
//! computation, exactly. It reads its source window (that plus the kernel radius on every
//! side) row by row from the packed `cld` words. For separable kernels of radius ≤ 3 the x pass
//! is a table lookup: the 4 + 2r window bits of four neighbouring outputs index a table of
//! their four x-filtered sums, so a row costs three lookups; the y and z passes then run over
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

/// `len` (≤ 64) bits of a row starting at x = `s`, all inside the row.
#[inline(always)]
fn extract(row: &[u64], s: usize, len: usize) -> u64 {
    let (w, sh) = (s / 64, s % 64);
    let mut v = row[w] >> sh;
    if sh + len > 64 {
        v |= row[w + 1] << (64 - sh);
    }
    if len >= 64 {
        v
    } else {
        v & ((1u64 << len) - 1)
    }
}

/// `len` (≤ 64) bits of row (j, k) starting at x = `x0`; cells outside read as the boundary says.
pub(crate) fn row_bits(g: &BitGrid, j: isize, k: isize, x0: isize, len: usize, periodic: bool) -> u64 {
    let d = g.dims();
    let (Some(j), Some(k)) = (wrap(j, d.ny, periodic), wrap(k, d.nz, periodic)) else {
        return 0;
    };
    let row = g.row(j, k);
    let n = d.nx as isize;
    if !periodic {
        let (a, b) = (x0.max(0), (x0 + len as isize).min(n));
        return if a < b { extract(row, a as usize, (b - a) as usize) << (a - x0) } else { 0 };
    }
    // Periodic: contiguous segments of the wrapped range.
    let (mut v, mut filled, mut pos) = (0u64, 0usize, x0);
    while filled < len {
        let x = pos.rem_euclid(n) as usize;
        let seg = (len - filled).min(d.nx - x);
        v |= extract(row, x, seg) << filled;
        filled += seg;
        pos += seg as isize;
    }
    v
}

/// Outputs per axis of an extended tile: the tile and one cell around it, so that the
/// majorants of its bricks (which see one cell further) come from the same computation.
pub(crate) const E: usize = T + 2;
/// Outputs computed per x row: three table lookups of four.
pub(crate) const X: usize = 12;
/// Lanes of a box-count row: the 12 outputs padded to two 8-lane SSE registers.
const XB: usize = 16;
/// Cells of one tile layer on the interior path, rows of T with no padding.
const P: usize = T * T;
/// Largest separable radius on the interior path (the x-pass table's).
const FLAT_MAX_RADIUS: usize = TABLE_MAX_RADIUS;
/// Floats of one layer of interior x sums: up to T + 2·3 rows of T.
const XSL: usize = (T + 2 * FLAT_MAX_RADIUS) * T;
/// Outputs the interior y and z passes sum together in registers (4 SSE registers).
const B: usize = 16;

/// Count lanes of the box kernels: 16-bit, or bytes that wrap modulo 256 (exact while every final
/// count is below 256, as for box3 and box5).
trait Lane: Copy + Default {
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
}

impl Lane for i16 {
    #[inline(always)]
    fn add(self, o: i16) -> i16 {
        self.wrapping_add(o)
    }
    #[inline(always)]
    fn sub(self, o: i16) -> i16 {
        self.wrapping_sub(o)
    }
}

impl Lane for u8 {
    #[inline(always)]
    fn add(self, o: u8) -> u8 {
        self.wrapping_add(o)
    }
    #[inline(always)]
    fn sub(self, o: u8) -> u8 {
        self.wrapping_sub(o)
    }
}

/// The y and z passes of a box kernel of width `N` over the x sums `xs` of the `w = E + N − 1`
/// layers (`layer[z]` false: all zero): window sums sliding along y into `ys`, then along z into
/// `counts` (exact in integers).
#[inline(always)]
fn slide_yz<T: Lane, const N: usize>(
    xs: &[[T; XB]],
    ys: &mut [[T; XB]],
    counts: &mut [[T; XB]],
    layer: &[bool],
) {
    let w = E + N - 1;
    #[inline(always)]
    fn add<T: Lane>(a: &mut [T; XB], x: &[T; XB]) {
        for e in 0..XB {
            a[e] = a[e].add(x[e]);
        }
    }
    #[inline(always)]
    fn slide<T: Lane>(a: &mut [T; XB], enter: &[T; XB], leave: &[T; XB]) {
        for e in 0..XB {
            a[e] = a[e].add(enter[e]).sub(leave[e]);
        }
    }
    for zz in 0..w {
        let out = &mut ys[zz * E..(zz + 1) * E];
        if !layer[zz] {
            out.fill([T::default(); XB]);
            continue;
        }
        let row = &xs[zz * w..(zz + 1) * w];
        let mut a = [T::default(); XB];
        for x in &row[..N] {
            add(&mut a, x);
        }
        out[0] = a;
        for y in 1..E {
            slide(&mut a, &row[y + N - 1], &row[y - 1]);
            out[y] = a;
        }
    }
    for y in 0..E {
        let mut a = [T::default(); XB];
        for dz in 0..N {
            add(&mut a, &ys[dz * E + y]);
        }
        counts[y] = a;
        for z in 1..E {
            slide(&mut a, &ys[(z + N - 1) * E + y], &ys[(z - 1) * E + y]);
            counts[z * E + y] = a;
        }
    }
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
    /// Box kernels: x-pass table of 4 counts, and count → density.
    box_table: Option<Vec<[i16; 4]>>,
    /// Box kernels whose counts fit a byte (box3, box5): x-pass table of `byte_lanes` counts
    /// packed in the low bytes of a u64 (8 for box3, 4 for box5), indexed by that many + 2r
    /// window bits.
    byte_table: Option<Vec<u64>>,
    lut: Vec<f32>,
    /// Box kernels: count / total as `c·hi + c·lo` (see [`split_reciprocal`]), checked equal
    /// to the division for every count; None where it is not.
    recip: Option<(f32, f32)>,
    /// Full kernels of radius ≤ 3: an x-pass table per distinct row profile, and the table of
    /// each entry of `rows` (same order).
    profile_tables: Vec<Vec<[f32; 4]>>,
    row_table: Vec<usize>,
}

/// 4 + 2r window bits → the 4 sums Σ_d p[d]·bit(o + d), as [`xsum`] adds them.
fn x_table(p: &[f32], r: usize) -> Vec<[f32; 4]> {
    (0..1usize << (4 + 2 * r))
        .map(|idx| {
            let mut o4 = [0.0f32; 4];
            for (o, v) in o4.iter_mut().enumerate() {
                *v = xsum(p, |d| ((idx >> (o + d)) & 1) as f32);
            }
            o4
        })
        .collect()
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
                let table = (r <= TABLE_MAX_RADIUS).then(|| x_table(w, r));
                // Box kernels sum counts exactly in integers (16-bit lanes, counts ≤
                // 7³): the same values the float passes would give, count / n³, for less work.
                let is_box = w.iter().all(|&v| v == 1.0) && r <= TABLE_MAX_RADIUS;
                let box_table = is_box.then(|| {
                    let m = (1usize << (2 * r + 1)) - 1;
                    (0..1usize << (4 + 2 * r))
                        .map(|idx| [0, 1, 2, 3].map(|o| ((idx >> o) & m).count_ones() as i16))
                        .collect()
                });
                let lut = // count → density
                    if is_box { (0..=n * n * n).map(|c| c as f32 / total).collect() } else { Vec::new() };
                // Counts up to 125 fit a byte: 16 lanes per SSE register instead of 8. Box3
                // looks up 8 lanes from 10 bits (8 KiB), box5 4 lanes from 8 bits.
                let byte_lanes = match r {
                    1 => 8,
                    _ => 4,
                };
                let byte_table = (is_box && r <= 2).then(|| {
                    let m = (1usize << (2 * r + 1)) - 1;
                    (0..1usize << (byte_lanes + 2 * r))
                        .map(|idx| {
                            (0..byte_lanes)
                                .fold(0u64, |a, o| a | (((idx >> o) & m).count_ones() as u64) << (8 * o))
                        })
                        .collect()
                });
                Compiled {
                    r,
                    periodic,
                    sep: Some(w.clone()),
                    rows: Vec::new(),
                    table,
                    total,
                    box_table,
                    byte_table,
                    recip: if is_box { split_reciprocal(total, n * n * n) } else { None },
                    lut,
                    profile_tables: Vec::new(),
                    row_table: Vec::new(),
                }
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
                // Radial kernels repeat few distinct row profiles: one table each.
                let (mut profile_tables, mut row_table) = (Vec::new(), Vec::new());
                if r <= TABLE_MAX_RADIUS {
                    let mut seen: Vec<&Vec<f32>> = Vec::new();
                    for (_, _, p) in &rows {
                        let at = seen.iter().position(|q| *q == p).unwrap_or_else(|| {
                            seen.push(p);
                            profile_tables.push(x_table(p, r));
                            seen.len() - 1
                        });
                        row_table.push(at);
                    }
                }
                Compiled {
                    r,
                    periodic,
                    sep: None,
                    rows,
                    table: None,
                    total,
                    box_table: None,
                    byte_table: None,
                    recip: None,
                    lut: Vec::new(),
                    profile_tables,
                    row_table,
                }
            }
        }
    }

    /// Source rows per y/z axis: the extended tile plus the radius on both sides.
    fn win(&self) -> usize {
        E + 2 * self.r
    }
    /// Source bits per x row.
    fn win_x(&self) -> usize {
        X + 2 * self.r
    }

    pub fn scratch(&self) -> Scratch {
        let (w, wx) = (self.win(), self.win_x());
        Scratch {
            bits: vec![0; w * w],
            vals: vec![0.0; w * w * wx],
            xs: vec![[0.0; X]; w * w],
            ys: vec![[0.0; X]; w * E],
            out: vec![[0.0; X]; E * E],
            layer: vec![false; w],
            ci: vec![[0; XB]; w * w + w * E],
            counts: vec![[0; XB]; E * E],
            cb: vec![[0; XB]; w * w + w * E],
            counts8: vec![[0; XB]; E * E],
            fxs: vec![[0.0; XSL]; w],
            fys: vec![[0.0; P]; w],
            sums: vec![[0.0; P]; T],
            kind: Kind::Floats,
        }
    }

    /// Window bits of every (y, z) row of the window starting at (bx, by, bz); false if none set.
    fn gather(&self, g: &BitGrid, bx: isize, by: isize, bz: isize, bits: &mut [u64]) -> bool {
        let (w, wx) = (self.win(), self.win_x());
        let d = g.dims();
        let interior = bx >= 0
            && by >= 0
            && bz >= 0
            && bx as usize + wx <= d.nx
            && by as usize + w <= d.ny
            && bz as usize + w <= d.nz;
        let mut any = 0u64;
        if interior {
            // One word offset and shift for every row: a funnel shift per row.
            let (wpr, words) = (g.words_per_row(), g.words());
            let (wi, sh) = (bx as usize / 64, bx as usize % 64);
            let mask = (1u64 << wx) - 1;
            // Rows of one window layer are `wpr` words apart: one slice per layer, and the
            // one-word and two-word cases as separate loops.
            let span = (w - 1) * wpr + 2;
            for (zz, out) in bits.chunks_exact_mut(w).enumerate().take(w) {
                let at = ((bz as usize + zz) * d.ny + by as usize) * wpr + wi;
                let layer = &words[at..(at + span).min(words.len())];
                if sh + wx > 64 {
                    for (yy, o) in out.iter_mut().enumerate() {
                        let v = ((layer[yy * wpr] >> sh) | (layer[yy * wpr + 1] << (64 - sh))) & mask;
                        *o = v;
                        any |= v;
                    }
                } else {
                    for (yy, o) in out.iter_mut().enumerate() {
                        let v = (layer[yy * wpr] >> sh) & mask;
                        *o = v;
                        any |= v;
                    }
                }
            }
        } else {
            let x_inside = bx >= 0 && bx as usize + wx <= d.nx;
            for zz in 0..w {
                for yy in 0..w {
                    let (j, k) = (by + yy as isize, bz + zz as isize);
                    let v = match (x_inside, wrap(j, d.ny, self.periodic), wrap(k, d.nz, self.periodic)) {
                        (_, None, _) | (_, _, None) => 0,
                        (true, Some(j), Some(k)) => extract(g.row(j, k), bx as usize, wx),
                        _ => row_bits(g, j, k, bx, wx, self.periodic),
                    };
                    bits[zz * w + yy] = v;
                    any |= v;
                }
            }
        }
        any != 0
    }

    /// Density of the extended tile around the tile whose first cell is (x0, y0, z0): cells
    /// x0 − 1 + e for e in 0..10 per axis, into `s.out[ez·10 + ey][ex]` (entries for cells
    /// past the grid are meaningless). Returns false, leaving `out` stale, when the source
    /// window holds no cloud at all (everything is zero).
    pub fn tile(&self, src: &Source, x0: usize, y0: usize, z0: usize, s: &mut Scratch) -> bool {
        let o = self.r as isize + 1;
        let (bx, by, bz) = (x0 as isize - o, y0 as isize - o, z0 as isize - o);
        if !self.gather(src.cld, bx, by, bz, &mut s.bits) {
            return false;
        }
        s.kind = Kind::Floats;
        if src.fade.is_none() {
            if let Some(tab) = &self.byte_table {
                match self.r {
                    1 => self.box_bytes_n::<3, 8>(tab, s),
                    _ => self.box_bytes_n::<5, 4>(tab, s),
                }
                return true;
            }
            if let Some(tab) = &self.box_table {
                self.box_counts(tab, s);
                return true;
            }
        }
        let tables = if self.sep.is_some() { self.table.is_some() } else { !self.profile_tables.is_empty() };
        let direct = src.fade.is_some() || !tables;
        if direct {
            self.unpack(src, bx, by, bz, s);
        }
        if let Some(wt) = self.sep.as_deref().filter(|_| self.interior()) {
            match self.r {
                1 => self.separable_interior::<3>(wt, direct, s),
                2 => self.separable_interior::<5>(wt, direct, s),
                _ => self.separable_interior::<7>(wt, direct, s),
            }
            return true;
        }
        match &self.sep {
            Some(wt) => self.separable(wt, direct, s),
            None => self.full(direct, s),
        }
        true
    }

    /// Source values of the window as floats (cloud bits times their fade factor).
    fn unpack(&self, src: &Source, bx: isize, by: isize, bz: isize, s: &mut Scratch) {
        let (w, wx) = (self.win(), self.win_x());
        for zz in 0..w {
            for yy in 0..w {
                let b = s.bits[zz * w + yy];
                let v = &mut s.vals[(zz * w + yy) * wx..(zz * w + yy + 1) * wx];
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
                                row_bits(plane, by + yy as isize, bz + zz as isize, bx, wx, self.periodic)
                                    & b;
                            for (t, ct) in c.iter_mut().take(wx).enumerate() {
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
        let (w, wx) = (self.win(), self.win_x());
        let n = wt.len();
        // x pass: (w·w) rows of 12 outputs.
        for zz in 0..w {
            let mut layer_any = false;
            for yy in 0..w {
                let row = zz * w + yy;
                let b = s.bits[row];
                let xs = &mut s.xs[row];
                if b == 0 {
                    *xs = [0.0; X];
                    continue;
                }
                layer_any = true;
                if direct {
                    let v = &s.vals[row * wx..(row + 1) * wx];
                    for (o, x) in xs.iter_mut().enumerate() {
                        *x = xsum(wt, |d| v[o + d]);
                    }
                } else if let Some(tab) = &self.table {
                    let m = (1usize << (4 + 2 * self.r)) - 1;
                    let (a, b2, c) =
                        (&tab[b as usize & m], &tab[(b >> 4) as usize & m], &tab[(b >> 8) as usize & m]);
                    *xs = [a[0], a[1], a[2], a[3], b2[0], b2[1], b2[2], b2[3], c[0], c[1], c[2], c[3]];
                }
            }
            s.layer[zz] = layer_any;
        }
        // y pass: w layers of 10 rows.
        for zz in 0..w {
            let ys = &mut s.ys[zz * E..(zz + 1) * E];
            if !s.layer[zz] {
                ys.fill([0.0; X]);
                continue;
            }
            let xs = &s.xs[zz * w..(zz + 1) * w];
            for (y, out) in ys.iter_mut().enumerate() {
                let mut acc = [0.0f32; X];
                for (dy, &wy) in wt.iter().enumerate() {
                    let x = &xs[y + dy];
                    for o in 0..X {
                        acc[o] += wy * x[o];
                    }
                }
                *out = acc;
            }
        }
        // z pass and normalisation.
        for z in 0..E {
            for y in 0..E {
                let mut acc = [0.0f32; X];
                for dz in 0..n {
                    if !s.layer[z + dz] {
                        continue;
                    }
                    let (wz, ys) = (wt[dz], &s.ys[(z + dz) * E + y]);
                    for o in 0..X {
                        acc[o] += wz * ys[o];
                    }
                }
                s.out[z * E + y] = self.normalise(acc);
            }
        }
    }

    /// Whether tiles compute only their 8³ cells, leaving the brick majorants to a pass over
    /// the finished grid (see the builder), instead of the extended 10³ tile: separable kernels
    /// of radius ≤ 3, whose extended tile would cost nearly twice the arithmetic (10³ outputs
    /// over 14 layers of 10 rows against 8³ over 12 of 8).
    /// Box kernels keep the extended tile: their integer counts make its majorants cheap.
    pub fn interior(&self) -> bool {
        self.sep.is_some() && self.r <= FLAT_MAX_RADIUS && self.box_table.is_none()
    }

    /// Separable kernels of radius ≤ 3 (`N` = 2r + 1 taps), the tile's 8³ cells only: the same
    /// sums as [`Self::separable`], each from 0.0 in ascending tap order, over flat layers of
    /// 8 × 8. The y sum of cell (y, x) reads x sums (y + dy, x), which in a flat layer of rows
    /// of 8 is the same index plus dy·8, so both passes are runs of 4-lane multiply-adds with no
    /// unused lanes, and the x pass stores its two 4-sum table entries as whole rows. Empty
    /// layers are zero and add +0.0 (exactly nothing: every sum is ≥ +0) instead of being
    /// skipped. The window gathered is the extended tile's; this reads it from offset 1 on
    /// every axis. The division by the total is left to [`Self::row_into`].
    fn separable_interior<const N: usize>(&self, wt: &[f32], direct: bool, s: &mut Scratch) {
        let (w, wx) = (self.win(), self.win_x());
        // Window layers and rows used: T + N − 1, from extended index 1.
        let wi = T + N - 1;
        let wt: &[f32; N] = wt.try_into().expect("N = 2r + 1 weights");
        let m = (1usize << (4 + 2 * self.r)) - 1;
        let tab = self.table.as_deref().unwrap_or(&[]);
        // x pass of every layer first, so the y pass does not load what the x pass has just
        // stored (store-forwarding stalls).
        for zz in 0..wi {
            let bits = &s.bits[(zz + 1) * w + 1..(zz + 1) * w + 1 + wi];
            s.layer[zz] = bits.iter().fold(0, |a, &b| a | b) != 0;
            if !s.layer[zz] {
                continue;
            }
            let xs = &mut s.fxs[zz];
            for (yy, &b) in bits.iter().enumerate() {
                let out = &mut xs[yy * T..yy * T + T];
                if direct {
                    let row = (zz + 1) * w + 1 + yy;
                    let v = &s.vals[row * wx + 1..(row + 1) * wx];
                    for (o, x) in out.iter_mut().enumerate() {
                        *x = xsum(wt, |d| v[o + d]);
                    }
                } else {
                    let b = (b >> 1) as usize;
                    out[0..4].copy_from_slice(&tab[b & m]);
                    out[4..8].copy_from_slice(&tab[(b >> 4) & m]);
                }
            }
        }
        // y pass, in blocks of B outputs summed over all taps in registers.
        for zz in 0..wi {
            let ys = &mut s.fys[zz];
            if !s.layer[zz] {
                *ys = [0.0; P];
                continue;
            }
            let xs = &s.fxs[zz];
            for (bi, out) in ys.chunks_exact_mut(B).enumerate() {
                let mut acc = [0.0f32; B];
                for (dy, &wy) in wt.iter().enumerate() {
                    let x: &[f32; B] = xs[bi * B + dy * T..][..B].try_into().expect("B lanes");
                    for l in 0..B {
                        acc[l] += wy * x[l];
                    }
                }
                out.copy_from_slice(&acc);
            }
        }
        // z pass: cell layer z from window layers z..z + N, the same way.
        for z in 0..T {
            let layers = &s.fys[z..z + N];
            for (bi, out) in s.sums[z].chunks_exact_mut(B).enumerate() {
                let mut acc = [0.0f32; B];
                for (layer, &wz) in layers.iter().zip(wt) {
                    let y: &[f32; B] = layer[bi * B..][..B].try_into().expect("B lanes");
                    for l in 0..B {
                        acc[l] += wz * y[l];
                    }
                }
                out.copy_from_slice(&acc);
            }
        }
        s.kind = Kind::Interior;
    }

    /// Box kernels: x, y and z passes as sums of 16-bit counts, 16 lanes per row (two SSE
    /// registers; 12 used).
    fn box_counts(&self, tab: &[[i16; 4]], s: &mut Scratch) {
        match self.r {
            1 => self.box_counts_n::<3>(tab, s),
            2 => self.box_counts_n::<5>(tab, s),
            _ => self.box_counts_n::<7>(tab, s),
        }
    }

    fn box_counts_n<const N: usize>(&self, tab: &[[i16; 4]], s: &mut Scratch) {
        let w = E + N - 1;
        let m = (1usize << (N + 3)) - 1;
        let (xs, ys) = s.ci.split_at_mut(w * w);
        for zz in 0..w {
            let mut any = 0;
            for (x, &b) in xs[zz * w..(zz + 1) * w].iter_mut().zip(&s.bits[zz * w..(zz + 1) * w]) {
                let b = b as usize;
                any |= b;
                *x = [0; XB];
                if b != 0 {
                    x[0..4].copy_from_slice(&tab[b & m]);
                    x[4..8].copy_from_slice(&tab[(b >> 4) & m]);
                    x[8..12].copy_from_slice(&tab[(b >> 8) & m]);
                }
            }
            s.layer[zz] = any != 0;
        }
        slide_yz::<i16, N>(xs, ys, &mut s.counts, &s.layer);
        s.kind = Kind::Counts;
    }

    /// Box kernels with counts ≤ 255 (box3, box5): the passes of [`Self::box_counts_n`] on
    /// byte lanes, 16 per row (one SSE register), the x pass `L` lanes per table lookup.
    /// Sums wrap modulo 256, which is exact because every final count is below 256.
    fn box_bytes_n<const N: usize, const L: usize>(&self, tab: &[u64], s: &mut Scratch) {
        let w = E + N - 1;
        let m = (1usize << (L + N - 1)) - 1;
        let (xs, ys) = s.cb.split_at_mut(w * w);
        for zz in 0..w {
            let bits = &s.bits[zz * w..(zz + 1) * w];
            // An empty layer (common at a cloud's edge) needs no x pass: the y pass zeroes it.
            s.layer[zz] = bits.iter().fold(0, |a, &b| a | b) != 0;
            if !s.layer[zz] {
                continue;
            }
            for (x, &b) in xs[zz * w..(zz + 1) * w].iter_mut().zip(bits) {
                let b = b as usize;
                // Lanes 0..12 from lookups at bit offsets 0, L, 2L, …; lanes past 12 unused.
                let (mut lo, mut hi) = (0u64, 0u64);
                for q in 0..12usize.div_ceil(L) {
                    let v = tab[(b >> (q * L)) & m];
                    let at = q * L * 8;
                    if at < 64 {
                        lo |= v << at;
                    } else {
                        hi |= v << (at - 64);
                    }
                }
                let (lo, hi) = (lo.to_le_bytes(), hi.to_le_bytes());
                x[..8].copy_from_slice(&lo);
                x[8..].copy_from_slice(&hi);
            }
        }
        slide_yz::<u8, N>(xs, ys, &mut s.counts8, &s.layer);
        s.kind = Kind::Bytes;
    }

    /// Counts as densities, count / total correctly rounded: the same value as the float
    /// passes (vectorises for either lane type).
    #[inline(always)]
    fn counts_into<T: Copy + Into<f32>>(&self, c: &[T], out: &mut [f32]) {
        match self.recip {
            Some((hi, lo)) => {
                for (o, &v) in out.iter_mut().zip(c) {
                    let v: f32 = v.into();
                    *o = v * hi + v * lo;
                }
            }
            None => {
                for (o, &v) in out.iter_mut().zip(c) {
                    *o = v.into() / self.total;
                }
            }
        }
    }

    /// Extended-tile row (ez, ey), entries `e0..e0 + out.len()`, as densities.
    #[inline]
    pub fn row_into(&self, s: &Scratch, ez: usize, ey: usize, e0: usize, out: &mut [f32]) {
        match s.kind {
            Kind::Counts => self.counts_into(&s.counts[ez * E + ey][e0..e0 + out.len()], out),
            Kind::Bytes => self.counts_into(&s.counts8[ez * E + ey][e0..e0 + out.len()], out),
            Kind::Floats => out.copy_from_slice(&s.out[ez * E + ey][e0..e0 + out.len()]),
            Kind::Interior => {
                // Extended entries 1..=8 are the tile's cells 0..8.
                let row = &s.sums[ez - 1][(ey - 1) * T + e0 - 1..];
                if let (Ok(out), Some(row)) = (<&mut [f32; T]>::try_from(&mut *out), row.first_chunk::<T>()) {
                    // A whole tile row: fixed length, so it vectorises (no library memcpy).
                    for i in 0..T {
                        out[i] = row[i] / self.total;
                    }
                } else {
                    for (o, &v) in out.iter_mut().zip(row) {
                        *o = v / self.total;
                    }
                }
            }
        }
    }

    /// Per x entry, the largest value over extended-tile rows zs × ys (counts for box kernels,
    /// densities otherwise); [`Column::max`] turns a range of it into a density.
    pub fn column_max(
        &self,
        s: &Scratch,
        zs: std::ops::Range<usize>,
        ys: std::ops::Range<usize>,
    ) -> Column<'_> {
        debug_assert!(s.kind != Kind::Interior, "interior tiles have no shell");
        if s.kind == Kind::Bytes {
            let mut col = [0u8; XB];
            for z in zs {
                for r in &s.counts8[z * E + ys.start..z * E + ys.end] {
                    for e in 0..XB {
                        col[e] = col[e].max(r[e]);
                    }
                }
            }
            Column::Bytes(col, &self.lut)
        } else if s.kind == Kind::Counts {
            let mut col = [0i16; XB];
            for z in zs {
                for r in &s.counts[z * E + ys.start..z * E + ys.end] {
                    for e in 0..XB {
                        col[e] = col[e].max(r[e]);
                    }
                }
            }
            Column::Counts(col, &self.lut)
        } else {
            let mut col = [0.0f32; X];
            for z in zs {
                for r in &s.out[z * E + ys.start..z * E + ys.end] {
                    for e in 0..X {
                        col[e] = if r[e] > col[e] { r[e] } else { col[e] };
                    }
                }
            }
            Column::Densities(col)
        }
    }

    /// Divide by the kernel total (a correctly rounded division, so box kernels give exact
    /// count / n³ and a full window exactly 1).
    #[inline(always)]
    fn normalise(&self, acc: [f32; X]) -> [f32; X] {
        let mut o = [0.0f32; X];
        for i in 0..X {
            o[i] = acc[i] / self.total;
        }
        o
    }

    fn full(&self, direct: bool, s: &mut Scratch) {
        let (w, wx) = (self.win(), self.win_x());
        let m = (1usize << (4 + 2 * self.r)) - 1;
        for z in 0..E {
            for y in 0..E {
                let mut acc = [0.0f32; X];
                for (n, (dy, dz, p)) in self.rows.iter().enumerate() {
                    let row = (z + dz) * w + y + dy;
                    let b = s.bits[row] as usize;
                    if b == 0 {
                        continue;
                    }
                    if direct {
                        let v = &s.vals[row * wx..(row + 1) * wx];
                        for o in 0..X {
                            acc[o] += xsum(p, |d| v[o + d]);
                        }
                    } else {
                        // The same row sums, looked up four at a time.
                        let t = &self.profile_tables[self.row_table[n]];
                        for (q, part) in [b & m, (b >> 4) & m, (b >> 8) & m].into_iter().enumerate() {
                            let four = &t[part];
                            for o in 0..4 {
                                acc[4 * q + o] += four[o];
                            }
                        }
                    }
                }
                s.out[z * E + y] = self.normalise(acc);
            }
        }
    }
}

/// 1 / `total` split as hi + lo, hi with 15 significant bits, so that for a count c ≤ 511
/// the product c·hi is exact and `c·hi + c·lo` (two multiplications and one rounding add) is
/// the correctly rounded c / total: its error, below 2⁻³⁸ relative, is far smaller than the
/// distance of c / total from a rounding midpoint (at least 2⁻²⁵ / total relative, as total is
/// odd). Multiplications instead of a division: the division's throughput bounded the box
/// kernels' output. Checked against the division for every count 0..=`max`; None if any
/// differs (never for box3, box5, box7).
pub(crate) fn split_reciprocal(total: f32, max: usize) -> Option<(f32, f32)> {
    if max > 511 || total.is_nan() || total <= 0.0 {
        return None;
    }
    let hi = f32::from_bits((1.0 / total).to_bits() & !0x1ff);
    let lo = (1.0 / f64::from(total) - f64::from(hi)) as f32;
    (0..=max as u32)
        .all(|c| {
            let c = c as f32;
            (c * hi + c * lo).to_bits() == (c / total).to_bits()
        })
        .then_some((hi, lo))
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

/// Column maxima of an extended tile (see [`Compiled::column_max`]).
pub(crate) enum Column<'a> {
    /// Box kernels: counts, and count → density (increasing, so the largest count gives the
    /// largest density).
    Counts([i16; XB], &'a [f32]),
    Bytes([u8; XB], &'a [f32]),
    Densities([f32; X]),
}

impl Column<'_> {
    /// The largest density over entries `xs`.
    #[inline]
    pub fn max(&self, xs: std::ops::Range<usize>) -> f32 {
        match self {
            Column::Counts(c, lut) => lut[c[xs].iter().copied().max().unwrap_or(0).max(0) as usize],
            Column::Bytes(c, lut) => lut[c[xs].iter().copied().max().unwrap_or(0) as usize],
            Column::Densities(v) => crate::occupancy::slice_max(&v[xs]),
        }
    }
}

/// Per-task buffers of a tile computation (a few KiB, cache-resident).
pub(crate) struct Scratch {
    bits: Vec<u64>,
    vals: Vec<f32>,
    xs: Vec<[f32; X]>,
    ys: Vec<[f32; X]>,
    /// The extended tile's densities, one row of 12 (10 used) per (y, z), x fastest.
    pub out: Vec<[f32; X]>,
    layer: Vec<bool>,
    /// Box kernels: lane counts of the x, y and z passes, and the final counts unpacked.
    ci: Vec<[i16; XB]>,
    counts: Vec<[i16; XB]>,
    /// Box kernels with byte counts: the same, one byte per lane.
    cb: Vec<[u8; XB]>,
    counts8: Vec<[u8; XB]>,
    /// Interior path: x sums and y sums per window layer, and the z sums (not yet divided
    /// by the total) of the tile's cells, `sums[z][y·8 + x]`.
    fxs: Vec<[f32; XSL]>,
    fys: Vec<[f32; P]>,
    sums: Vec<[f32; P]>,
    kind: Kind,
}

/// Which buffer of a [`Scratch`] holds the last tile's result.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Floats,
    Counts,
    Bytes,
    /// `sums`: the tile's 8³ weighted sums, still to be divided by the total.
    Interior,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The split reciprocal reproduces the division for every count of every box kernel.
    #[test]
    fn split_reciprocal_is_the_division() {
        for n in [1usize, 3, 5, 7] {
            let total = (n * n * n) as f32;
            let (hi, lo) = split_reciprocal(total, n * n * n).expect("exact for box kernels");
            for c in 0..=n * n * n {
                let c = c as f32;
                assert_eq!((c * hi + c * lo).to_bits(), (c / total).to_bits(), "{c} / {total}");
            }
        }
        assert_eq!(split_reciprocal(27.0, 600), None);
    }
}
