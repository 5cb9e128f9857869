//! Occupancy bricks: a majorant per brick of `b³` cells that bounds every trilinear sample whose
//! point lies in the brick's cells. Such a sample reads cells up to one cell outside the brick,
//! so the majorant covers the brick dilated by one cell. Zero means empty space to skip; the
//! values are the majorants of the path tracer's delta tracking.
//!
//! The majorant is the maximum over the brick dilated by one cell (clipped to the grid, since
//! sampling clamps there), raised by 2⁻²⁰ relative: more than the few ulps a float trilinear
//! interpolation can overshoot its corner values.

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

/// Raise a majorant past any float overshoot of trilinear interpolation (zero stays zero).
#[inline]
pub fn inflate(m: f32) -> f32 {
    m * (1.0 + 1.0 / 1_048_576.0)
}

/// Majorant of a brick blended at `alpha` from majorants `x` and `y`. A blended value lies
/// between its two inputs, so below the weighted majorants (inflated past rounding) and never
/// above the larger one; it is clamped to at least the smaller input, which the weighted sum can
/// round below when the values are subnormal, hence the floor at the smaller majorant.
#[inline]
pub(crate) fn blend_majorant(x: f32, y: f32, alpha: f32) -> f32 {
    match alpha {
        0.0 => x,
        1.0 => y,
        _ => inflate((1.0 - alpha) * x + alpha * y).max(x.min(y)).min(x.max(y)),
    }
}

/// Cell range of brick `b` dilated by one cell, clipped to `n` cells.
#[inline]
pub(crate) fn dilated(b: usize, brick: usize, n: usize) -> std::ops::Range<usize> {
    (b * brick).saturating_sub(1)..((b + 1) * brick + 1).min(n)
}

/// Largest value of a slice of non-negative floats (vectorises; no NaN handling needed).
#[inline]
pub(crate) fn slice_max(v: &[f32]) -> f32 {
    v.iter().fold(0.0f32, |a, &b| if b > a { b } else { a })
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
        let bdims = brick_dims(d, brick);
        let mut max = vec![0.0f32; bdims.cells()];
        max.par_chunks_mut(bdims.nx * bdims.ny).enumerate().for_each(|(bk, layer)| {
            for bj in 0..bdims.ny {
                for bi in 0..bdims.nx {
                    let xs = dilated(bi, brick, d.nx);
                    let mut m = 0.0f32;
                    for k in dilated(bk, brick, d.nz) {
                        for j in dilated(bj, brick, d.ny) {
                            let at = d.index(0, j, k);
                            m = m.max(slice_max(&grid.data[at + xs.start..at + xs.end]));
                        }
                    }
                    layer[bj * bdims.nx + bi] = inflate(m);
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
        if !(0.0..=1.0).contains(&alpha) {
            return Err(Error::new(format!("blend factor {alpha} is not in [0, 1]")));
        }
        let max = a.max.iter().zip(&b.max).map(|(&x, &y)| blend_majorant(x, y, alpha)).collect();
        Ok(Occupancy { brick: a.brick, bdims: a.bdims, max })
    }
}
