//! Occupancy bricks: a majorant per brick of `b³` cells that bounds every trilinear sample whose
//! point lies in the brick's cells. Such a sample reads cells up to one cell outside the brick,
//! so the majorant covers the brick dilated by one cell. Zero means empty space to skip; the
//! values are the majorants of the path tracer's delta tracking.
//!
//! Per brick we keep its maximum and the maxima of its six one-cell-thick faces. The dilated
//! maximum is then bounded, without touching the cells again, by the brick's own maximum and,
//! for each of the 26 neighbours, the face that touches the brick (the smaller of the two or
//! three faces for an edge or corner neighbour). Majorants are finally raised by 2⁻²⁰ relative,
//! more than the few ulps a float trilinear interpolation can overshoot its corner values.

use crate::DensityGrid;
use nimbus_core::{Dims, Error, Result};
use rayon::prelude::*;

#[derive(Debug, Clone, PartialEq)]
pub struct Occupancy {
    /// Brick edge in cells.
    pub brick: usize,
    /// Bricks along x, y, z.
    pub bdims: Dims,
    /// Majorant per brick, x fastest.
    pub max: Vec<f32>,
}

/// Maximum of a brick's cells and of its faces (−x, +x, −y, +y, −z, +z).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct BrickStats {
    pub max: f32,
    pub face: [f32; 6],
}

#[inline]
fn vmax(a: f32, b: f32) -> f32 {
    if b > a {
        b
    } else {
        a
    }
}

impl BrickStats {
    /// Stats of a brick whose rows (y, z) for y in `ys`, z in `zs` are given by `row` (the
    /// brick's x range of that row, non-empty).
    pub fn of<'a>(
        row: impl Fn(usize, usize) -> &'a [f32],
        ys: std::ops::Range<usize>,
        zs: std::ops::Range<usize>,
    ) -> BrickStats {
        let mut s = BrickStats::default();
        let (ylast, zlast) = (ys.end - 1, zs.end - 1);
        for z in zs.clone() {
            for y in ys.clone() {
                let r = row(y, z);
                let m = r.iter().fold(0.0f32, |a, &b| vmax(a, b));
                s.max = vmax(s.max, m);
                s.face[0] = vmax(s.face[0], r[0]);
                s.face[1] = vmax(s.face[1], r[r.len() - 1]);
                if y == ys.start {
                    s.face[2] = vmax(s.face[2], m);
                }
                if y == ylast {
                    s.face[3] = vmax(s.face[3], m);
                }
                if z == zs.start {
                    s.face[4] = vmax(s.face[4], m);
                }
                if z == zlast {
                    s.face[5] = vmax(s.face[5], m);
                }
            }
        }
        s
    }
}

/// Raise a majorant past any float overshoot of trilinear interpolation (zero stays zero).
#[inline]
pub fn inflate(m: f32) -> f32 {
    m * (1.0 + 1.0 / 1_048_576.0)
}

/// Majorant of brick (bi, bj, bk) from the stats of it and its 26 neighbours.
pub(crate) fn majorant(stats: &[BrickStats], bd: Dims, bi: usize, bj: usize, bk: usize) -> f32 {
    let mut m = stats[bd.index(bi, bj, bk)].max;
    for dz in -1i64..=1 {
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                let (i, j, k) = (bi as i64 + dx, bj as i64 + dy, bk as i64 + dz);
                if (dx, dy, dz) == (0, 0, 0)
                    || i < 0
                    || j < 0
                    || k < 0
                    || i >= bd.nx as i64
                    || j >= bd.ny as i64
                    || k >= bd.nz as i64
                {
                    continue;
                }
                let s = &stats[bd.index(i as usize, j as usize, k as usize)];
                if s.max <= m {
                    continue;
                }
                // The neighbour at +x touches this brick with its −x face, and so on.
                let mut bound = s.max;
                for (d, lo) in [(dx, 0), (dy, 2), (dz, 4)] {
                    if d == 1 {
                        bound = bound.min(s.face[lo]);
                    } else if d == -1 {
                        bound = bound.min(s.face[lo + 1]);
                    }
                }
                m = vmax(m, bound);
            }
        }
    }
    inflate(m)
}

/// Check a brick edge.
pub fn check_brick(brick: usize) -> Result<()> {
    if ![1, 2, 4, 8].contains(&brick) {
        return Err(Error::new(format!("brick size {brick} is not supported"))
            .with_help("use 4 or 8 cells (also 1 or 2)"));
    }
    Ok(())
}

pub(crate) fn brick_dims(d: Dims, brick: usize) -> Dims {
    Dims { nx: d.nx.div_ceil(brick), ny: d.ny.div_ceil(brick), nz: d.nz.div_ceil(brick) }
}

impl Occupancy {
    /// Full rebuild from a density grid (any brick edge ≥ 1).
    pub fn build(grid: &DensityGrid, brick: usize) -> Occupancy {
        let brick = brick.max(1);
        let d = grid.dims;
        let bd = brick_dims(d, brick);
        let stats: Vec<BrickStats> = (0..bd.cells())
            .into_par_iter()
            .map(|b| {
                let (bi, bj, bk) = (b % bd.nx, (b / bd.nx) % bd.ny, b / (bd.nx * bd.ny));
                let xs = bi * brick..((bi + 1) * brick).min(d.nx);
                let row = |j: usize, k: usize| &grid.data[d.index(xs.start, j, k)..d.index(xs.end, j, k)];
                BrickStats::of(
                    row,
                    bj * brick..((bj + 1) * brick).min(d.ny),
                    bk * brick..((bk + 1) * brick).min(d.nz),
                )
            })
            .collect();
        Occupancy::from_stats(&stats, bd, brick)
    }

    pub(crate) fn from_stats(stats: &[BrickStats], bdims: Dims, brick: usize) -> Occupancy {
        let mut max = vec![0.0f32; bdims.cells()];
        max.par_chunks_mut(bdims.nx * bdims.ny).enumerate().for_each(|(bk, layer)| {
            for bj in 0..bdims.ny {
                for bi in 0..bdims.nx {
                    layer[bj * bdims.nx + bi] = majorant(stats, bdims, bi, bj, bk);
                }
            }
        });
        Occupancy { brick, bdims, max }
    }

    /// Majorant of the brick holding cell (i, j, k).
    #[inline]
    pub fn cell_majorant(&self, i: usize, j: usize, k: usize) -> f32 {
        let b = self.brick;
        self.max[self.bdims.index(i / b, j / b, k / b)]
    }

    pub fn global_max(&self) -> f32 {
        self.max.iter().copied().fold(0.0, f32::max)
    }

    /// Number of bricks with a non-zero majorant.
    pub fn occupied(&self) -> usize {
        self.max.iter().filter(|&&m| m > 0.0).count()
    }

    /// Majorants of `blend(a, b, alpha)` from those of `a` and `b` (same bricks): every blended
    /// value lies between its two inputs, and below their weighted majorants.
    pub fn blend(a: &Occupancy, b: &Occupancy, alpha: f32) -> Result<Occupancy> {
        if a.brick != b.brick || a.bdims != b.bdims {
            return Err(Error::new("cannot blend occupancies of different brick grids"));
        }
        let alpha = alpha.clamp(0.0, 1.0);
        let max = a
            .max
            .iter()
            .zip(&b.max)
            .map(|(&x, &y)| match alpha {
                0.0 => x,
                1.0 => y,
                _ => inflate((1.0 - alpha) * x + alpha * y).min(x.max(y)),
            })
            .collect();
        Ok(Occupancy { brick: a.brick, bdims: a.bdims, max })
    }
}
