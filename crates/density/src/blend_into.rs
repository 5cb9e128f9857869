//! The per-frame temporal blend into a reused grid, costing only what is occupied.
//!
//! A frame between automaton steps needs ρ = (1 − α)·a + α·b and its occupancy. The clouds fill
//! a few percent of the grid, so instead of a fresh grid per frame ([`crate::blend()`]) this
//! writes into the caller's grid and touches only bricks occupied in `a` or `b`: elsewhere both
//! inputs are zero, so the blend is zero. Bricks that held cloud last frame but are empty now are
//! cleared; the output's own occupancy says which those are (a brick with majorant zero holds
//! only zeros), so no extra record is kept and nothing is allocated after the first call.
//!
//! Each cell is computed with exactly the operations of `blend`, and each majorant with those
//! of [`Occupancy::blend`], so the results are identical to the two of them.

use crate::occupancy::{blend_majorant, brick_dims};
use crate::{DensityGrid, Occupancy};
use nimbus_core::{Error, Result};
use rayon::prelude::*;

/// Call `f(start, end)` for every run of consecutive set bits of `m`.
#[inline]
fn for_runs(mut m: u64, mut f: impl FnMut(usize, usize)) {
    while m != 0 {
        let s = m.trailing_zeros();
        let len = (!(m >> s)).trailing_zeros();
        f(s as usize, (s + len) as usize);
        m &= if s + len >= 64 { 0 } else { !0u64 << (s + len) };
    }
}

fn check_occupancy(g: &DensityGrid, o: &Occupancy, what: &str) -> Result<()> {
    if o.bdims != brick_dims(g.dims, o.brick) || o.max.len() != o.bdims.cells() {
        return Err(Error::new(format!(
            "the occupancy of {what} has {} bricks of {}³ cells, which does not fit its {} grid",
            o.bdims, o.brick, g.dims
        ))
        .with_help("pass the occupancy built with that grid (DensityBuilder::occupancy)"));
    }
    Ok(())
}

/// `out` ← `blend(a, b, alpha)` and `out_occ` ← `Occupancy::blend(occ_a, occ_b, alpha)`,
/// touching only bricks occupied in `a` or `b` and bricks to clear.
///
/// `occ_a` and `occ_b` must be the occupancies of `a` and `b` (same brick grid). `out_occ` must
/// describe `out` conservatively — true of what a previous call left, of a zero grid with a zero
/// occupancy, and of `Occupancy::build(out, ..)` — because its zero bricks are taken to hold
/// zeros and are not rewritten. When `out` or `out_occ` has another shape (e.g. on the first
/// call, with empty buffers), both are reallocated to the right shape; afterwards nothing is
/// allocated. The result is bit for bit that of `blend` and `Occupancy::blend`.
pub fn blend_into(
    a: &DensityGrid,
    b: &DensityGrid,
    occ_a: &Occupancy,
    occ_b: &Occupancy,
    alpha: f32,
    out: &mut DensityGrid,
    out_occ: &mut Occupancy,
) -> Result<()> {
    crate::blend::same_grid(a, b)?;
    check_occupancy(a, occ_a, "the first grid")?;
    check_occupancy(b, occ_b, "the second grid")?;
    if occ_a.brick != occ_b.brick {
        return Err(Error::new("cannot blend occupancies of different brick grids")
            .with_help("build both densities with the same brick size"));
    }
    if !(0.0..=1.0).contains(&alpha) {
        return Err(Error::new(format!("blend factor {alpha} is not in [0, 1]"))
            .with_help("blend factors (alpha) lie in [0, 1]"));
    }
    let (d, brick, bd) = (a.dims, occ_a.brick, occ_a.bdims);
    let same_shape = out.dims == d
        && out.data.len() == d.cells()
        && out_occ.brick == brick
        && out_occ.bdims == bd
        && out_occ.max.len() == bd.cells();
    if !same_shape {
        *out = DensityGrid::zeros(d, a.bbox)?;
        *out_occ = Occupancy { brick, bdims: bd, max: vec![0.0; bd.cells()] };
    }
    out.bbox = a.bbox;
    let mix = Mix::new(alpha);
    let slab = brick * d.nx * d.ny;
    let layer = bd.nx * bd.ny;
    out.data.par_chunks_mut(slab).zip(out_occ.max.par_chunks_mut(layer)).enumerate().for_each(
        |(bk, (data, maj))| {
            let z0 = bk * brick;
            let zn = (d.nz - z0).min(brick);
            // Per brick row and 64 bricks along x: which to blend (occupied in an input) and
            // which to clear (empty in both but non-zero last call: `maj` still holds last call's
            // majorants). Then every cell row of the brick row as runs of those bricks.
            for bj in 0..bd.ny {
                for c0 in (0..bd.nx).step_by(64) {
                    let cn = (bd.nx - c0).min(64);
                    let at = bj * bd.nx + c0;
                    let (mut blend_m, mut clear_m) = (0u64, 0u64);
                    for i in 0..cn {
                        let g = bk * layer + at + i;
                        let occupied = occ_a.max[g] > 0.0 || occ_b.max[g] > 0.0;
                        blend_m |= (occupied as u64) << i;
                        clear_m |= ((!occupied && maj[at + i] != 0.0) as u64) << i;
                    }
                    if blend_m | clear_m == 0 {
                        continue;
                    }
                    let y0 = bj * brick;
                    for z in 0..zn {
                        for y in y0..(y0 + brick).min(d.ny) {
                            let row = (z * d.ny + y) * d.nx;
                            let g = ((z0 + z) * d.ny + y) * d.nx;
                            for_runs(blend_m, |i0, i1| {
                                let xs = (c0 + i0) * brick..((c0 + i1) * brick).min(d.nx);
                                mix.row(
                                    &mut data[row + xs.start..row + xs.end],
                                    &a.data[g + xs.start..g + xs.end],
                                    &b.data[g + xs.start..g + xs.end],
                                );
                            });
                            for_runs(clear_m, |i0, i1| {
                                let xs = (c0 + i0) * brick..((c0 + i1) * brick).min(d.nx);
                                data[row + xs.start..row + xs.end].fill(0.0);
                            });
                        }
                    }
                }
            }
            for (at, m) in maj.iter_mut().enumerate() {
                *m = blend_majorant(occ_a.max[bk * layer + at], occ_b.max[bk * layer + at], alpha);
            }
        },
    );
    Ok(())
}

/// The per-cell operations of `blend_steps` for weights (1 − α, α), chosen once per call so
/// the row loops are branch-free and vectorise.
#[derive(Clone, Copy)]
enum Mix {
    /// One weight of 1: `blend_steps` sums from 0.0 (turning −0.0 into +0.0), divides by 1 and
    /// clamps to the value itself, which leaves 0.0 + q.
    A,
    B,
    /// (0.0 + w0·a + w1·b) / total clamped to [min, max] of the two; `divide` is false when the
    /// total is exactly 1 (x / 1 = x).
    Both {
        w0: f32,
        w1: f32,
        total: f32,
        divide: bool,
    },
}

impl Mix {
    fn new(alpha: f32) -> Mix {
        let (w0, w1) = (1.0 - alpha, alpha);
        if w1 == 0.0 {
            Mix::A
        } else if w0 == 0.0 {
            Mix::B
        } else {
            // The positive weights summed in order, as `blend_steps` does.
            let total = 0.0f32 + w0 + w1;
            Mix::Both { w0, w1, total, divide: total != 1.0 }
        }
    }

    #[inline]
    fn row(self, out: &mut [f32], a: &[f32], b: &[f32]) {
        #[inline(always)]
        fn clamp(v: f32, p: f32, q: f32) -> f32 {
            // f32::clamp(v, p.min(q), p.max(q)) for finite values, in selects that vectorise
            // (which zero a tie returns cannot matter: v ≥ +0 and v > 0 only if p or q is).
            let (lo, hi) = if p < q { (p, q) } else { (q, p) };
            let v = if v < lo { lo } else { v };
            if v > hi {
                hi
            } else {
                v
            }
        }
        let n = out.len();
        let (a, b) = (&a[..n], &b[..n]);
        match self {
            Mix::A => out.iter_mut().zip(a).for_each(|(v, &p)| *v = 0.0 + p),
            Mix::B => out.iter_mut().zip(b).for_each(|(v, &q)| *v = 0.0 + q),
            Mix::Both { w0, w1, total, divide: true } => {
                for ((v, &p), &q) in out.iter_mut().zip(a).zip(b) {
                    *v = clamp((0.0 + w0 * p + w1 * q) / total, p, q);
                }
            }
            Mix::Both { w0, w1, divide: false, .. } => {
                for ((v, &p), &q) in out.iter_mut().zip(a).zip(b) {
                    *v = clamp(0.0 + w0 * p + w1 * q, p, q);
                }
            }
        }
    }
}

/// Owns the blended grid and occupancy of [`blend_into`], so the per-frame blend reuses them
/// and they always describe each other.
#[derive(Debug, Clone, Default)]
pub struct Blender {
    out: Option<(DensityGrid, Occupancy)>,
}

impl Blender {
    pub fn new() -> Blender {
        Blender::default()
    }

    /// Blend `a` and `b` (with their occupancies) at `alpha` into the owned buffers.
    pub fn blend(
        &mut self,
        a: &DensityGrid,
        b: &DensityGrid,
        occ_a: &Occupancy,
        occ_b: &Occupancy,
        alpha: f32,
    ) -> Result<(&DensityGrid, &Occupancy)> {
        let (g, o) = match &mut self.out {
            Some(p) => p,
            none => {
                crate::blend::same_grid(a, b)?;
                check_occupancy(a, occ_a, "the first grid")?;
                let bd = occ_a.bdims;
                let empty = Occupancy { brick: occ_a.brick, bdims: bd, max: vec![0.0; bd.cells()] };
                none.insert((DensityGrid::zeros(a.dims, a.bbox)?, empty))
            }
        };
        blend_into(a, b, occ_a, occ_b, alpha, g, o)?;
        Ok((g, o))
    }

    /// The last blend (None before the first).
    pub fn output(&self) -> Option<(&DensityGrid, &Occupancy)> {
        self.out.as_ref().map(|(g, o)| (g, o))
    }

    pub fn into_parts(self) -> Option<(DensityGrid, Occupancy)> {
        self.out
    }
}
