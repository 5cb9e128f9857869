//! The word-parallel step: 64 cells per word along x, one z layer at a time.
//!
//! Per layer, f_act and f_ext are ORed into two scratch planes term group by term group (a group
//! is one source row offset (dy, dz) with its x shifts): a group with only dx = 0 is one flat,
//! vectorisable OR over the layer's contiguous rows; x shifts take the carry bits of the adjacent
//! word. Out-of-grid terms are skipped once per layer/row (paper §2.3) or wrapped (periodic).
//! Then one pass per word combines eqs. 1–3, 7, 8 with the T_ext countdown, applies the
//! stochastic masks where a field is non-zero and writes the result, shifted by the layer's wind
//! if it moves this step. Threads take whole z slabs.

use crate::forcing::{bernoulli, ExtMode, Fields};
use crate::rule::{Boundary, RuleSpec};
use crate::State;
use nimbus_core::Dims;
use rayon::prelude::*;

/// One source-row offset of a stencil with its x offsets.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Group {
    dy: i32,
    dz: i32,
    dxs: Vec<i32>,
}

fn groups(offsets: &[[i32; 3]]) -> Vec<Group> {
    let mut g: Vec<Group> = Vec::new();
    for &[dx, dy, dz] in offsets {
        match g.iter_mut().find(|g| g.dy == dy && g.dz == dz) {
            Some(g) => {
                if !g.dxs.contains(&dx) {
                    g.dxs.push(dx)
                }
            }
            None => g.push(Group { dy, dz, dxs: vec![dx] }),
        }
    }
    g
}

/// A rule compiled for the kernel.
#[derive(Debug, Clone, PartialEq)]
pub struct Compiled {
    pub spec: RuleSpec,
    act: Vec<Group>,
    ext: Vec<Group>,
    tb: usize,
}

impl Compiled {
    pub fn new(spec: &RuleSpec) -> nimbus_core::Result<Compiled> {
        spec.validate()?;
        Ok(Compiled {
            spec: spec.clone(),
            act: groups(&spec.act_offsets),
            ext: groups(&spec.ext_offsets),
            tb: spec.timer_bits(),
        })
    }
}

/// The forcing active in one step.
pub struct Active<'a> {
    pub fields: &'a Fields,
    pub ext_mode: ExtMode,
    pub supply: bool,
    /// Keys of hum, act, ext for this step.
    pub keys: [u64; 3],
}

/// One step `src → dst` (same dims and timer bits). `shift[k]` is layer k's wind displacement
/// this step (cells, x and y), all zero for no wind.
pub fn step(c: &Compiled, src: &State, dst: &mut State, forcing: Option<&Active>, shift: &[(i64, i64)]) {
    let d = src.dims;
    let wpr = d.nx.div_ceil(64);
    let plane = wpr * d.ny;
    let threads = rayon::current_num_threads();
    // Several slabs per thread so uneven forcing balances; each slab is at least one layer.
    let per = if threads <= 1 { d.nz } else { d.nz.div_ceil(threads * 4).max(1) };
    let mut outs: Vec<std::slice::ChunksMut<'_, u64>> = Vec::new();
    let chunk = per * plane;
    let State { hum, act, cld, ext, timer, .. } = dst;
    outs.push(hum.words_mut().chunks_mut(chunk));
    outs.push(act.words_mut().chunks_mut(chunk));
    outs.push(cld.words_mut().chunks_mut(chunk));
    outs.push(ext.words_mut().chunks_mut(chunk));
    for t in timer.iter_mut() {
        outs.push(t.words_mut().chunks_mut(chunk));
    }
    let mut slabs: Vec<(usize, Vec<&mut [u64]>)> = Vec::new();
    for s in 0..d.nz.div_ceil(per) {
        let planes: Vec<&mut [u64]> = outs.iter_mut().map(|it| it.next().expect("slab count")).collect();
        slabs.push((s * per, planes));
    }
    let job = |(k0, mut planes): (usize, Vec<&mut [u64]>)| {
        let mut sc = Scratch::new(plane, 4 + c.tb, shift.iter().any(|s| *s != (0, 0)));
        let k1 = (k0 + per).min(d.nz);
        for k in k0..k1 {
            let off = (k - k0) * plane;
            layer(c, src, k, forcing, shift.get(k).copied().unwrap_or((0, 0)), &mut sc, &mut planes, off);
        }
    };
    if threads <= 1 || slabs.len() == 1 {
        slabs.into_iter().for_each(job);
    } else {
        slabs.into_par_iter().for_each(job);
    }
}

struct Scratch {
    fa: Vec<u64>,
    fe: Vec<u64>,
    /// Unshifted results of one layer, variable-major, when wind moves it.
    out: Vec<u64>,
}

impl Scratch {
    fn new(plane: usize, nvar: usize, wind: bool) -> Scratch {
        Scratch {
            fa: vec![0; plane],
            fe: vec![0; plane],
            out: if wind { vec![0; plane * nvar] } else { Vec::new() },
        }
    }
}

/// Index of a neighbour coordinate, or None if it is removed.
#[inline]
fn resolve(x: i64, n: usize, b: Boundary) -> Option<usize> {
    match b {
        Boundary::Removed => (x >= 0 && (x as usize) < n).then_some(x as usize),
        Boundary::Periodic => Some(x.rem_euclid(n as i64) as usize),
    }
}

/// `f |= OR over groups of the plane words of `grid` at the group's offsets`, for layer k.
fn stencil(d: Dims, wpr: usize, b: Boundary, words: &[u64], groups: &[Group], k: usize, f: &mut [u64]) {
    let plane = wpr * d.ny;
    f.fill(0);
    for g in groups {
        let Some(sk) = resolve(k as i64 + g.dz as i64, d.nz, b) else { continue };
        let sp = &words[sk * plane..(sk + 1) * plane];
        // Row segments (destination row, source row, count).
        let mut segs = [(0usize, 0usize, 0usize); 2];
        let dy = g.dy as i64;
        let ny = d.ny as i64;
        match b {
            Boundary::Removed => {
                let j0 = (-dy).clamp(0, ny);
                let j1 = (ny - dy).clamp(0, ny);
                if j1 > j0 {
                    segs[0] = (j0 as usize, (j0 + dy) as usize, (j1 - j0) as usize);
                }
            }
            Boundary::Periodic => {
                let s0 = dy.rem_euclid(ny) as usize;
                segs[0] = (0, s0, d.ny - s0);
                segs[1] = (d.ny - s0, 0, s0);
            }
        }
        for (dj, sj, cnt) in segs {
            if cnt == 0 {
                continue;
            }
            let dst = &mut f[dj * wpr..(dj + cnt) * wpr];
            let srcs = &sp[sj * wpr..(sj + cnt) * wpr];
            if g.dxs == [0] {
                for (o, s) in dst.iter_mut().zip(srcs) {
                    *o |= *s;
                }
                continue;
            }
            for (drow, srow) in dst.chunks_exact_mut(wpr).zip(srcs.chunks_exact(wpr)) {
                for &dx in &g.dxs {
                    or_shift_row(drow, srow, dx as i64, d.nx, b);
                }
            }
        }
    }
}

/// `dst |= row shifted so that bit i holds source cell i + dx` (cells outside: 0 for Removed,
/// wrapped for Periodic). Bits past nx in `dst` may receive garbage; callers mask them.
#[inline]
pub(crate) fn or_shift_row(dst: &mut [u64], src: &[u64], dx: i64, nx: usize, b: Boundary) {
    let n = src.len();
    if dx == 0 {
        for (o, s) in dst.iter_mut().zip(src) {
            *o |= *s;
        }
        return;
    }
    if b == Boundary::Removed && dx.abs() < 64 {
        if dx > 0 {
            let s = dx as u32;
            for w in 0..n {
                let hi = if w + 1 < n { src[w + 1] << (64 - s) } else { 0 };
                dst[w] |= (src[w] >> s) | hi;
            }
        } else {
            let s = (-dx) as u32;
            for w in 0..n {
                let lo = if w > 0 { src[w - 1] >> (64 - s) } else { 0 };
                dst[w] |= (src[w] << s) | lo;
            }
        }
        return;
    }
    for w in 0..n {
        let start = 64 * w as i64 + dx;
        dst[w] |= match b {
            Boundary::Removed => window_zero(src, start),
            Boundary::Periodic => window_wrap(src, nx, start),
        };
    }
}

/// Bits [start, start + 64) of a row, zero outside its words (padding bits are zero).
#[inline]
fn window_zero(src: &[u64], start: i64) -> u64 {
    let q = start.div_euclid(64);
    let r = start.rem_euclid(64) as u32;
    let get = |i: i64| if i >= 0 && (i as usize) < src.len() { src[i as usize] } else { 0 };
    if r == 0 {
        get(q)
    } else {
        (get(q) >> r) | (get(q + 1) << (64 - r))
    }
}

/// Bits (start + b) mod nx, b = 0..64, of a row.
fn window_wrap(src: &[u64], nx: usize, start: i64) -> u64 {
    let s = start.rem_euclid(nx as i64) as usize;
    if s + 64 <= nx {
        return window_zero(src, s as i64);
    }
    let mut v = 0u64;
    let mut i = s;
    for b in 0..64 {
        v |= ((src[i / 64] >> (i % 64)) & 1) << b;
        i += 1;
        if i == nx {
            i = 0;
        }
    }
    v
}

/// Compute layer k into `planes` (slab-local offset `off`).
#[allow(clippy::needless_range_loop)]
fn layer(
    c: &Compiled,
    src: &State,
    k: usize,
    forcing: Option<&Active>,
    shift: (i64, i64),
    sc: &mut Scratch,
    planes: &mut [&mut [u64]],
    off: usize,
) {
    let d = src.dims;
    let wpr = d.nx.div_ceil(64);
    let plane = wpr * d.ny;
    let b = c.spec.boundary;
    stencil(d, wpr, b, src.act.words(), &c.act, k, &mut sc.fa);
    let has_ext = !c.ext.is_empty();
    if has_ext {
        stencil(d, wpr, b, src.ext.words(), &c.ext, k, &mut sc.fe);
    }
    let base = k * plane;
    let r = base..base + plane;
    let h = &src.hum.words()[r.clone()];
    let a = &src.act.words()[r.clone()];
    let cl = &src.cld.words()[r.clone()];
    let e = &src.ext.words()[r.clone()];
    let tb = c.tb;
    let tconst = c.spec.t_ext.saturating_sub(1);
    let moved = shift != (0, 0);
    let nvar = 4 + tb;
    let fav = &sc.fa;
    let fev = &sc.fe;
    // Results go straight to the slab, or to scratch when the wind moves this layer.
    let mut outv: Vec<&mut [u64]> = if moved {
        sc.out.chunks_mut(plane).collect()
    } else {
        planes.iter_mut().map(|p| &mut p[off..off + plane]).collect()
    };
    for n in 0..plane {
        let (hw, aw, cw, ew) = (h[n], a[n], cl[n], e[n]);
        let fa = fav[n];
        let fe = if has_ext { fev[n] } else { 0 };
        let mut a1 = !aw & hw & fa;
        let mut h1 = hw & !aw;
        let mut t1 = [0u64; 32];
        let (kill, dying) = if tb == 0 {
            (ew, 0)
        } else {
            let mut nz = 0;
            for t in 0..tb {
                nz |= src.timer[t].words()[base + n];
            }
            let mut high = 0;
            for t in 1..tb {
                high |= src.timer[t].words()[base + n];
            }
            let t0 = src.timer[0].words()[base + n];
            // Bit-sliced decrement where the count is non-zero, or the fresh countdown where ext.
            let mut borrow = nz;
            for t in 0..tb {
                let tw = src.timer[t].words()[base + n];
                let dec = tw ^ borrow;
                borrow &= !tw;
                let set = if (tconst >> t) & 1 == 1 { ew } else { 0 };
                t1[t] = (ew & set) | (!ew & dec);
            }
            (t0 & !high, nz)
        };
        let mut c1 = (cw | aw) & !kill;
        let mut e1 = !ew & cw & fe & !dying;
        if let Some(fc) = forcing {
            let gn = (base + n) as u64;
            if fc.supply {
                if let Some(fw) = fc.fields.hum.word(base + n) {
                    h1 |= bernoulli(fw, !h1, fc.keys[0], gn);
                }
                if let Some(fw) = fc.fields.act.word(base + n) {
                    a1 |= bernoulli(fw, !a1, fc.keys[1], gn);
                }
            }
            if let Some(fw) = fc.fields.ext.word(base + n) {
                match fc.ext_mode {
                    ExtMode::Remove => c1 &= !bernoulli(fw, c1, fc.keys[2], gn),
                    ExtMode::Seed => {
                        let mut healthy = c1 & !e1;
                        for t in 0..tb {
                            healthy &= !t1[t];
                        }
                        e1 |= bernoulli(fw, healthy, fc.keys[2], gn);
                    }
                }
            }
        }
        for t in 0..tb {
            t1[t] &= c1;
        }
        outv[0][n] = h1;
        outv[1][n] = a1;
        outv[2][n] = c1;
        outv[3][n] = e1;
        for t in 0..tb {
            outv[4 + t][n] = t1[t];
        }
    }
    drop(outv);
    if moved {
        let (sx, sy) = shift;
        let mask = match d.nx % 64 {
            0 => !0u64,
            r => (1u64 << r) - 1,
        };
        for v in 0..nvar {
            let so = &sc.out[v * plane..(v + 1) * plane];
            let dst = &mut planes[v][off..off + plane];
            dst.fill(0);
            for j in 0..d.ny {
                let sj = j as i64 - sy;
                if sj < 0 || sj >= d.ny as i64 {
                    continue;
                }
                let sj = sj as usize;
                let drow = &mut dst[j * wpr..(j + 1) * wpr];
                if sx.unsigned_abs() as usize >= d.nx {
                    continue;
                }
                or_shift_row(drow, &so[sj * wpr..(sj + 1) * wpr], -sx, d.nx, Boundary::Removed);
                drow[wpr - 1] &= mask;
            }
        }
    }
}
