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

/// The largest of `floor` and the values of `xs` that are not NaN (and, unless `with_inf`,
/// not +∞): with `with_inf` what `xs.fold(floor, f32::max)` gives, else the largest finite
/// value (at least `floor`). `floor` must be finite and ≥ 0.
///
/// Compares bit patterns as `i32`: for non-negative floats their order is the values' order,
/// negative floats (and NaNs with the sign bit) are negative integers, so below `floor`'s, and
/// the patterns above the limit (+∞ unless `with_inf`, the positive NaNs) are masked to 0.
/// Branchless, so it vectorises: the scalar fold's compare and branch per value was a tenth
/// of a 256³ `mfs` light pass (the coarse light's sun bound).
pub fn max_from(floor: f32, xs: &[f32], with_inf: bool) -> f32 {
    debug_assert!(floor.is_finite() && floor >= 0.0);
    const LANES: usize = 16;
    let limit = if with_inf { 0x7f80_0000 } else { 0x7f7f_ffff };
    let key = |x: f32| {
        let b = x.to_bits() as i32;
        if b > limit {
            0
        } else {
            b
        }
    };
    let mut acc = [floor.to_bits() as i32; LANES];
    let chunks = xs.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a = (*a).max(key(x));
        }
    }
    let mut m = acc.into_iter().max().unwrap_or(0);
    for &x in rest {
        m = m.max(key(x));
    }
    f32::from_bits(m as u32)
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
        max_from(0.0, &self.max, true)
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

#[cfg(test)]
mod max_tests {
    use super::max_from;

    /// The scalar folds `max_from` replaced: the references.
    fn finite_fold(floor: f32, xs: &[f32]) -> f32 {
        xs.iter().fold(floor, |m, &s| if s < f32::INFINITY && s > m { s } else { m })
    }

    fn max_fold(floor: f32, xs: &[f32]) -> f32 {
        xs.iter().copied().fold(floor, f32::max)
    }

    #[test]
    fn max_from_matches_the_scalar_folds() {
        let special = [
            0.0,
            -0.0,
            1.0,
            0.999_999_94,
            1.000_000_1,
            2.5,
            -3.0,
            f32::MAX,
            -f32::MAX,
            f32::MIN_POSITIVE,
            1e-45,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
            f32::from_bits(0x7fc0_0001),
            f32::from_bits(0xffff_ffff),
        ];
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for len in [0usize, 1, 2, 15, 16, 17, 31, 33, 100, 1000] {
            for _ in 0..200 {
                let xs: Vec<f32> = (0..len)
                    .map(|_| {
                        let r = next();
                        match r % 4 {
                            0 => special[(r >> 8) as usize % special.len()],
                            1 => f32::from_bits((r >> 16) as u32),
                            _ => (r >> 40) as f32 / (1u64 << 23) as f32,
                        }
                    })
                    .collect();
                let got = max_from(1.0, &xs, false);
                assert_eq!(got.to_bits(), finite_fold(1.0, &xs).to_bits(), "{xs:?}");
                // f32::max may give either zero for ±0; the values agree.
                for floor in [0.0, 1.0] {
                    assert_eq!(max_from(floor, &xs, true), max_fold(floor, &xs), "{xs:?}");
                }
            }
        }
        // The largest value wins wherever it stands, beside non-finite ones.
        let mut xs = vec![0.5f32; 40];
        xs[7] = f32::INFINITY;
        xs[23] = f32::NAN;
        xs[39] = 3.0;
        assert_eq!(max_from(1.0, &xs, false), 3.0);
        assert_eq!(max_from(0.0, &xs, true), f32::INFINITY);
        xs[7] = 0.5;
        xs[39] = 0.5;
        xs[5] = f32::MAX;
        assert_eq!(max_from(1.0, &xs, false), f32::MAX);
        assert_eq!(max_from(2.0, &[0.5, f32::NAN, -7.0], true), 2.0);
    }
}
