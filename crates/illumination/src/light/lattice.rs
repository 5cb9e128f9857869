//! Optical depth toward the light on a lattice of parallel rays (long characteristics).
//!
//! The plane sweep resamples τ from plane to plane, and the repeated bilinear interpolation
//! blurs it sideways by ≈ √m cells after m planes. Here a lattice of rays parallel to the light
//! direction, one per cell of the sun-ward plane (extended so every cell is surrounded), carries
//! its own τ without any resampling: at plane m ray l sits at l + m·δ, where the density is a
//! bilinear stencil with constant weights per plane (every ray has the same fractional
//! position), so the step is still a vectorisable loop. The segment between two planes is
//! integrated by Simpson's rule per piece between the interpolation knots (the kinks of the
//! trilinear field, at the same parameters for every ray of a plane), which is exact. A cell
//! takes τ by one bilinear interpolation between the four rays around it (again constant
//! weights per plane): the only approximation, made once instead of once per plane.
//!
//! As in [`super::sweep`], planes before the first and after the last occupied brick layer are
//! skipped, the lattice covers only the occupied region's shadow-casting footprint, outputs go
//! to cells of occupied bricks, and workers meet at a spin barrier once per plane.

use super::sweep::{band, layer_rects, Rect, Shared, Span, SpinBarrier, SweepGeom};
use glam::Vec3;
use nimbus_density::{DensityGrid, Occupancy};

/// Floor and fraction of a shift, in f64 so m·δ stays exact enough over many planes.
#[inline]
fn split(x: f64) -> (isize, f32) {
    let f = x.floor();
    (f as isize, (x - f) as f32)
}

/// Bilinear taps at a constant integer offset and fractions.
#[derive(Clone, Copy)]
struct Taps {
    off: isize,
    w: isize,
    fu: f32,
    fv: f32,
}

impl Taps {
    fn new(su: f64, sv: f64, w: usize) -> Taps {
        let (ou, fu) = split(su);
        let (ov, fv) = split(sv);
        Taps { off: ou + ov * w as isize, w: w as isize, fu, fv }
    }
    #[inline(always)]
    fn at(&self, s: &[f32], base: usize) -> f32 {
        let i = (base as isize + self.off) as usize;
        let w = self.w as usize;
        let a = s[i] + self.fu * (s[i + 1] - s[i]);
        let b = s[i + w] + self.fu * (s[i + w + 1] - s[i + w]);
        a + self.fv * (b - a)
    }
}

/// Write `emit(τ)` for every cell of an occupied brick, τ the optical depth toward `dir`.
/// The row kernels run an AVX2 build when the CPU has it (no FMA: the same values as SSE2).
pub fn lattice<E, const N: usize>(
    grid: &DensityGrid,
    occ: &Occupancy,
    sigma_t: f32,
    dir: Vec3,
    emit: E,
    outs: [&mut [f32]; N],
) where
    E: Fn(f32) -> [f32; N] + Sync,
{
    let dims = grid.dims;
    for o in outs.iter() {
        assert_eq!(o.len(), dims.cells(), "lattice output of the wrong size");
    }
    let g = SweepGeom::new(dims, grid.bbox.cell_size(dims), dir);
    let b = occ.brick;
    let layers = layer_rects(&g, occ, dims);
    let occ_of = |m: usize| layers[g.plane(m) / b];
    let Some(m0) = (0..g.na).find(|&m| !occ_of(m).is_empty()) else { return };
    let m1 = (0..g.na).rev().find(|&m| !occ_of(m).is_empty()).unwrap_or(m0);
    let mut ro = Rect::EMPTY;
    for m in m0..=m1 {
        ro = ro.union(occ_of(m));
    }
    let ro = ro.grow(1, 1).clamp(g.nu, g.nv);
    // Moving one plane away from the light shifts a ray by −δ.
    let (du, dv) = (-g.du as f64, -g.dv as f64);

    // Lattice range: every occupied cell of every plane has its four rays.
    let lo_hi = |r0: isize, r1: isize, d: f64| {
        let (mut lo, mut hi) = (isize::MAX, isize::MIN);
        for m in [m0, m1] {
            let o = split(-(m as f64) * d).0;
            lo = lo.min(r0 + o);
            hi = hi.max(r1 + o + 2);
        }
        (lo, hi)
    };
    let (lu0, lu1) = lo_hi(ro.u0, ro.u1, du);
    let (lv0, lv1) = lo_hi(ro.v0, ro.v1, dv);
    let lw = (lu1 - lu0) as usize;
    let lh = (lv1 - lv0) as usize;
    // Density buffer range: every tap of every ray (positions l + s·δ, s ∈ [m0 − 1, m1]).
    let span = |l0: isize, l1: isize, d: f64| {
        let (mut lo, mut hi) = (0isize, 0isize);
        for s in [m0 as f64 - 1.0, m1 as f64] {
            lo = lo.min(l0 + split(s * d).0);
            hi = hi.max(l1 + split(s * d).0 + 2);
        }
        (lo - 1, hi + 1)
    };
    let (du0, du1) = span(lu0, lu1, du);
    let (dv0, dv1) = span(lv0, lv1, dv);
    let (du0, du1) = (du0.min(0), du1.max(g.nu as isize));
    let (dv0, dv1) = (dv0.min(0), dv1.max(g.nv as isize));
    let dw = (du1 - du0) as usize;
    let dlen = dw * (dv1 - dv0) as usize;

    // Rays still needed at plane m: those around an occupied cell of a plane ≥ m (a ray's τ
    // accumulates from m0, so it runs until its last use and no further).
    let mut need = vec![Rect::EMPTY; g.na];
    let mut acc_need = Rect::EMPTY;
    for m in (m0..=m1).rev() {
        let r = occ_of(m).grow(1, 1).clamp(g.nu, g.nv);
        if !r.is_empty() {
            let (ou, ov) = (split(-(m as f64) * du).0, split(-(m as f64) * dv).0);
            acc_need =
                acc_need.union(Rect { u0: r.u0 + ou, u1: r.u1 + ou + 1, v0: r.v0 + ov, v1: r.v1 + ov + 1 });
        }
        need[m] = acc_need.intersect(Rect { u0: lu0, u1: lu1, v0: lv0, v1: lv1 });
    }
    // The same per lattice row (a ray's τ is only ever read where the rectangle's rows would
    // read it, so advancing just the rows' spans changes no value): per brick layer and grid
    // row v the u-hull of the occupied bricks of rows v−1..=v+1 grown by one cell (the
    // rectangle's margins), shifted per plane onto the rays it reads (rows lv, lv + 1 and one
    // more ray along u), accumulated from the last plane back.
    let (bu_n, bv_n) = (g.nu.div_ceil(b), g.nv.div_ceil(b));
    // Per brick row (layer, bv): the runs of consecutive occupied bricks along u, as cell
    // ranges (`runs[run_idx[x]..run_idx[x + 1]]`, what the output emits), and their hull.
    let mut brick_rows = vec![Span::EMPTY; g.na.div_ceil(b) * bv_n];
    let mut runs: Vec<(usize, usize)> = Vec::new();
    let mut run_idx = Vec::with_capacity(brick_rows.len() + 1);
    for (x, sp) in brick_rows.iter_mut().enumerate() {
        let (l, bv) = (x / bv_n, x % bv_n);
        run_idx.push(runs.len());
        let mut open = false;
        for bu in 0..bu_n {
            let mut c = [0; 3];
            c[g.a] = l;
            c[g.u] = bu;
            c[g.v] = bv;
            if occ.max[occ.bdims.index(c[0], c[1], c[2])] > 0.0 {
                let (lo, hi) = (bu * b, ((bu + 1) * b).min(g.nu));
                *sp = sp.union(Span(lo as isize, hi as isize));
                match runs.last_mut() {
                    Some(r) if open => r.1 = hi,
                    _ => runs.push((lo, hi)),
                }
                open = true;
            } else {
                open = false;
            }
        }
    }
    run_idx.push(runs.len());
    let mut need_rows = vec![Span::EMPTY; g.na * lh];
    let mut acc_rows = vec![Span::EMPTY; lh];
    for m in (m0..=m1).rev() {
        let l = g.plane(m) / b;
        let (ou, ov) = (split(-(m as f64) * du).0, split(-(m as f64) * dv).0);
        for v in 0..g.nv {
            let mut h = Span::EMPTY;
            for w in v.saturating_sub(1)..(v + 2).min(g.nv) {
                h = h.union(brick_rows[l * bv_n + w / b]);
            }
            let h = h.grow(1).clamp(g.nu as isize);
            if h.is_empty() {
                continue;
            }
            for lv in [v as isize + ov, v as isize + ov + 1] {
                if lv >= lv0 && lv < lv1 {
                    let r = &mut acc_rows[(lv - lv0) as usize];
                    *r = r.union(Span(h.0 + ou, h.1 + ou + 1));
                }
            }
        }
        for (dst, r) in need_rows[m * lh..(m + 1) * lh].iter_mut().zip(&acc_rows) {
            *dst = r.intersect(Span(lu0, lu1));
        }
    }
    let mut rho = [vec![0.0f32; dlen], vec![0.0f32; dlen], vec![0.0f32; dlen]];
    let mut tau = [vec![0.0f32; lw * lh], vec![0.0f32; lw * lh]];
    let mut rho_end = vec![0.0f32; lw * lh];
    let rho_p = [Shared::new(&mut rho[0]), Shared::new(&mut rho[1]), Shared::new(&mut rho[2])];
    let tau_p = [Shared::new(&mut tau[0]), Shared::new(&mut tau[1])];
    let end_p = Shared::new(&mut rho_end);
    let outs_p: [Shared; N] = outs.map(Shared::new);

    let strides = [1usize, dims.nx, dims.nx * dims.ny];
    let (sa, su, sv) = (strides[g.a], strides[g.u], strides[g.v]);
    let k = g.ds * sigma_t;
    // Density buffer index of lattice ray (lu, lv) at its unshifted position.
    let dbase = |lu: isize, lv: isize| ((lu - du0) + (lv - dv0) * dw as isize) as usize;

    let gather = |m: usize, buf: &Shared, wk: usize, n: usize| {
        let q = g.plane(m);
        // All non-zero density lies in `ro`; outside it the buffers stay zero.
        let r = ro;
        let (v0, v1) = band(r.v0, r.v1, wk, n);
        for v in v0..v1 {
            let start = dbase(r.u0, v);
            // SAFETY: rows [v0, v1) of this buffer belong to this worker in this phase.
            let dst = unsafe { buf.slice(start, (r.u1 - r.u0) as usize) };
            let base = q * sa + v as usize * sv + r.u0 as usize * su;
            if su == 1 {
                dst.copy_from_slice(&grid.data[base..base + dst.len()]);
            } else {
                for (t, d) in dst.iter_mut().enumerate() {
                    *d = grid.data[base + t * su];
                }
            }
        }
    };

    // Rays of lattice rows [v0, v1) to plane m.
    let advance = |m: usize, wk: usize, n: usize| {
        let nr = need[m];
        if nr.is_empty() {
            return;
        }
        let (v0, v1) = band(nr.v0, nr.v1, wk, n);
        // Columns of the needed rays, relative to the lattice row start.
        let (c0, c1) = ((nr.u0 - lu0) as usize, (nr.u1 - lu0) as usize);
        let len = c1 - c0;
        let w = dw;
        let mf = m as f64;
        // SAFETY: phase-exclusive access as documented on each buffer.
        let (tau_cur, tau_prev) = (&tau_p[m % 2], &tau_p[(m + 1) % 2]);
        if m == m0 {
            let rc = unsafe { rho_p[m % 3].all() };
            let t_end = Taps::new(mf * du, mf * dv, w);
            let t_half = Taps::new(mf * du - 0.5 * du, mf * dv - 0.5 * dv, w);
            for lv in v0..v1 {
                let row = (lv - lv0) as usize * lw + c0;
                let out = unsafe { tau_cur.slice(row, len) };
                let end = unsafe { end_p.slice(row, len) };
                for t in 0..len {
                    let base = dbase(nr.u0 + t as isize, lv);
                    let e = t_end.at(rc, base);
                    end[t] = e;
                    // A face plane: the clamped outer half cell toward the light (trapezoid).
                    out[t] = if m == 0 { 0.25 * k * (e + t_half.at(rc, base)) } else { 0.0 };
                }
            }
            return;
        }
        let (rp, rc) = unsafe { (rho_p[(m + 2) % 3].all(), rho_p[m % 3].all()) };
        let tp = unsafe { tau_prev.all() };
        // Knots: where the segment (parameter s ∈ [0, 1] from plane m−1) crosses integer
        // transverse coordinates; the same for every ray.
        let mut knots = vec![0.0f64, 1.0];
        for (d, x0) in [(du, (mf - 1.0) * du), (dv, (mf - 1.0) * dv)] {
            if d != 0.0 {
                let (lo, hi) = if d > 0.0 { (x0, x0 + d) } else { (x0 + d, x0) };
                let mut c = lo.floor() + 1.0;
                while c < hi {
                    let s = (c - x0) / d;
                    if s > 1e-9 && s < 1.0 - 1e-9 {
                        knots.push(s);
                    }
                    c += 1.0;
                }
            }
        }
        knots.sort_by(|a, b| a.total_cmp(b));
        // Simpson per piece: samples at the piece midpoints and inner knots, each blending
        // planes m−1 and m linearly along the axis. Weights per sample (×ds·σ_t).
        let mut samples = Vec::new();
        let at = |s: f64| ((mf - 1.0 + s) * du, (mf - 1.0 + s) * dv);
        let mut w_start = 0.0f32;
        let mut w_end = 0.0f32;
        for p in knots.windows(2) {
            let (s0, s1) = (p[0], p[1]);
            let len = (s1 - s0) as f32;
            let sm = 0.5 * (s0 + s1);
            for (s, wt) in [(sm, 4.0 * len / 6.0), (s1, len / 6.0)] {
                if s == 1.0 {
                    w_end += wt;
                    continue;
                }
                let (xu, xv) = at(s);
                samples.push(Sample { prev: Taps::new(xu, xv, w), s: s as f32, w: wt });
            }
            if s0 == 0.0 {
                w_start += len / 6.0;
            } else {
                // The piece's start knot is the previous piece's end, already pushed: add weight.
                let sk = s0 as f32;
                if let Some(sm) = samples.iter_mut().find(|x| x.s == sk) {
                    sm.w += len / 6.0;
                }
            }
        }
        let t_end = Taps::new(mf * du, mf * dv, w);
        let mut acc = vec![0.0f32; len];
        for lv in v0..v1 {
            // This row's needed rays (within the rectangle's columns).
            let sp = need_rows[m * lh + (lv - lv0) as usize].intersect(Span(nr.u0, nr.u1));
            if sp.is_empty() {
                continue;
            }
            let (c0, len) = ((sp.0 - lu0) as usize, (sp.1 - sp.0) as usize);
            let row = (lv - lv0) as usize * lw + c0;
            let out = unsafe { tau_cur.slice(row, len) };
            let end = unsafe { end_p.slice(row, len) };
            let prev = &tp[row..row + len];
            let base = dbase(sp.0, lv);
            let ws = [w_start, w_end, k];
            advance_row(Rows { rp, rc, base }, t_end, &samples, ws, prev, end, out, &mut acc[..len]);
        }
    };

    // Cells of occupied bricks in plane m from the rays around them: per run of consecutive
    // occupied bricks along u, τ interpolated into `tb` and emitted in one element-wise loop
    // (vectorised, exponentials included; `em` holds the values of a strided run).
    let output = |m: usize, wk: usize, n: usize, tb: &mut [f32], em: &mut [Vec<f32>; N]| {
        let q = g.plane(m);
        let mf = m as f64;
        let (ou, fu) = split(-mf * du);
        let (ov, fv) = split(-mf * dv);
        let tv = unsafe { tau_p[m % 2].all() };
        let (v0, v1) = band(ro.v0, ro.v1, wk, n);
        let emit_run = |v: isize, lo: usize, hi: usize, tb: &mut [f32], em: &mut [Vec<f32>; N]| {
            let len = hi - lo;
            let l = ((lo as isize + ou - lu0) + (v + ov - lv0) * lw as isize) as usize;
            let (r0, r1) = (&tv[l..l + len + 1], &tv[l + lw..l + lw + len + 1]);
            let idx = q * sa + lo * su + v as usize * sv;
            if su == 1 {
                // SAFETY: each cell is emitted once, by the worker owning its row.
                let dst = outs_p.each_ref().map(|o| unsafe { o.slice(idx, len) });
                emit_row(r0, r1, [fu, fv], &mut tb[..len], dst, &emit);
            } else {
                let dst = em.each_mut().map(|e| &mut e[..len]);
                emit_row(r0, r1, [fu, fv], &mut tb[..len], dst, &emit);
                for (o, e) in outs_p.iter().zip(em.iter()) {
                    for (t, &val) in e[..len].iter().enumerate() {
                        // SAFETY: as above.
                        unsafe { o.write(idx + t * su, val, false) };
                    }
                }
            }
        };
        // The runs of the brick row, clipped to the rectangle (every occupied cell is in it).
        let (ru0, ru1) = (ro.u0 as usize, ro.u1 as usize);
        let l = q / b;
        for v in v0..v1 {
            let x = l * bv_n + v as usize / b;
            for &(lo, hi) in &runs[run_idx[x]..run_idx[x + 1]] {
                let (lo, hi) = (lo.max(ru0), hi.min(ru1));
                if lo < hi {
                    emit_run(v, lo, hi, tb, em);
                }
            }
        }
    };

    let work = ((m1 - m0 + 1) * lw * lh) as f64;
    let threads = if work >= 65536.0 && !super::sweep::is_serial() {
        rayon::current_num_threads().clamp(1, 16)
    } else {
        1
    };
    let barrier = SpinBarrier::new(threads);
    let run = |wk: usize| {
        let mut tb = vec![0.0f32; g.nu];
        let mut em: [Vec<f32>; N] =
            std::array::from_fn(|_| if g.u == 0 { Vec::new() } else { vec![0.0; g.nu] });
        gather(m0, &rho_p[m0 % 3], wk, threads);
        barrier.wait();
        for m in m0..=m1 + 1 {
            if m <= m1 {
                advance(m, wk, threads);
                if m < m1 {
                    gather(m + 1, &rho_p[(m + 1) % 3], wk, threads);
                }
            }
            if m > m0 {
                output(m - 1, wk, threads, &mut tb, &mut em);
            }
            barrier.wait();
        }
    };
    if threads == 1 {
        run(0);
    } else {
        std::thread::scope(|s| {
            for wk in 1..threads {
                let run = &run;
                s.spawn(move || run(wk));
            }
            run(0);
        });
    }
}

/// A Simpson sample between planes m−1 and m: the bilinear taps of its transverse position,
/// its parameter s along the segment and its weight.
struct Sample {
    prev: Taps,
    s: f32,
    w: f32,
}

/// The density buffers of planes m−1 (`rp`) and m (`rc`) and a row's base index in them.
#[derive(Clone, Copy)]
struct Rows<'a> {
    rp: &'a [f32],
    rc: &'a [f32],
    base: usize,
}

/// One lattice row advanced to plane m: out = min(prev + k·Σ w·ρ, 1e30), Σ over the segment's
/// Simpson samples (the start and end planes weighted by `w_start`, `w_end`); `end` (ρ of the
/// rays at plane m−1) becomes ρ at plane m. Each sample's two interpolations and its blend are
/// one loop (the same operations per cell as interpolating whole rows first).
#[allow(clippy::too_many_arguments)]
fn advance_row(
    rows: Rows,
    t_end: Taps,
    samples: &[Sample],
    ws: [f32; 3],
    prev: &[f32],
    end: &mut [f32],
    out: &mut [f32],
    acc: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    if super::sweep::use_avx2() {
        // SAFETY: the CPU has AVX2; no FMA, so the same values as the portable build.
        return unsafe { advance_row_avx2(rows, t_end, samples, ws, prev, end, out, acc) };
    }
    advance_row_body(rows, t_end, samples, ws, prev, end, out, acc)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn advance_row_avx2(
    rows: Rows,
    t_end: Taps,
    samples: &[Sample],
    ws: [f32; 3],
    prev: &[f32],
    end: &mut [f32],
    out: &mut [f32],
    acc: &mut [f32],
) {
    advance_row_body(rows, t_end, samples, ws, prev, end, out, acc)
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn advance_row_body(
    Rows { rp, rc, base }: Rows,
    t_end: Taps,
    samples: &[Sample],
    [w_start, w_end, k]: [f32; 3],
    prev: &[f32],
    end: &mut [f32],
    out: &mut [f32],
    acc: &mut [f32],
) {
    let len = out.len();
    let (prev, end, acc) = (&prev[..len], &mut end[..len], &mut acc[..len]);
    {
        let i = (base as isize + t_end.off) as usize;
        let w = t_end.w as usize;
        let (r0, r1) = (&rc[i..i + len + 1], &rc[i + w..i + w + len + 1]);
        let (fu, fv) = (t_end.fu, t_end.fv);
        for t in 0..len {
            let a = r0[t] + fu * (r0[t + 1] - r0[t]);
            let b = r1[t] + fu * (r1[t + 1] - r1[t]);
            let tc = a + fv * (b - a);
            acc[t] = w_start * end[t] + w_end * tc;
            end[t] = tc;
        }
    }
    for smp in samples {
        let tp = smp.prev;
        let i = (base as isize + tp.off) as usize;
        let w = tp.w as usize;
        let (p0, p1) = (&rp[i..i + len + 1], &rp[i + w..i + w + len + 1]);
        let (c0, c1) = (&rc[i..i + len + 1], &rc[i + w..i + w + len + 1]);
        let (fu, fv, sw, ss) = (tp.fu, tp.fv, smp.w, smp.s);
        for t in 0..len {
            let a = p0[t] + fu * (p0[t + 1] - p0[t]);
            let b = p1[t] + fu * (p1[t + 1] - p1[t]);
            let ta = a + fv * (b - a);
            let a = c0[t] + fu * (c0[t + 1] - c0[t]);
            let b = c1[t] + fu * (c1[t + 1] - c1[t]);
            let tc = a + fv * (b - a);
            acc[t] += sw * (ta + ss * (tc - ta));
        }
    }
    for t in 0..len {
        out[t] = (prev[t] + k * acc[t]).min(1e30);
    }
}

/// τ of a run of cells from the two lattice rows around it (bilinear, fractions `fu`, `fv`),
/// into `tb`, then `emit(τ)` into `dst` in one element-wise loop (the exponentials vectorise).
fn emit_row<E, const N: usize>(
    r0: &[f32],
    r1: &[f32],
    f: [f32; 2],
    tb: &mut [f32],
    dst: [&mut [f32]; N],
    emit: &E,
) where
    E: Fn(f32) -> [f32; N] + Sync,
{
    #[cfg(target_arch = "x86_64")]
    if super::sweep::use_avx2() {
        // SAFETY: the CPU has AVX2; no FMA, so the same values as the portable build.
        return unsafe { emit_row_avx2(r0, r1, f, tb, dst, emit) };
    }
    emit_row_body(r0, r1, f, tb, dst, emit)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn emit_row_avx2<E, const N: usize>(
    r0: &[f32],
    r1: &[f32],
    f: [f32; 2],
    tb: &mut [f32],
    dst: [&mut [f32]; N],
    emit: &E,
) where
    E: Fn(f32) -> [f32; N] + Sync,
{
    emit_row_body(r0, r1, f, tb, dst, emit)
}

#[inline(always)]
fn emit_row_body<E, const N: usize>(
    r0: &[f32],
    r1: &[f32],
    [fu, fv]: [f32; 2],
    tb: &mut [f32],
    dst: [&mut [f32]; N],
    emit: &E,
) where
    E: Fn(f32) -> [f32; N] + Sync,
{
    let len = tb.len();
    let (r0, r1) = (&r0[..len + 1], &r1[..len + 1]);
    for t in 0..len {
        let a = r0[t] + fu * (r0[t + 1] - r0[t]);
        let b = r1[t] + fu * (r1[t + 1] - r1[t]);
        tb[t] = a + fv * (b - a);
    }
    super::sweep::emit_span::<E, N, false>(tb, dst, emit);
}
