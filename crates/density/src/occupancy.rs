//! Occupancy bricks: the maximum density over every brick of `b³` cells, dilated by one cell
//! so it bounds every trilinear sample inside the brick. Zero means empty space to skip; the
//! maxima are the majorants of the path tracer's delta tracking.

use crate::DensityGrid;
use nimbus_core::Dims;

#[derive(Debug, Clone, PartialEq)]
pub struct Occupancy {
    /// Brick edge in cells.
    pub brick: usize,
    /// Bricks along x, y, z.
    pub bdims: Dims,
    /// Majorant per brick, x fastest.
    pub max: Vec<f32>,
}

impl Occupancy {
    /// Full rebuild from a density grid.
    pub fn build(grid: &DensityGrid, brick: usize) -> Occupancy {
        let brick = brick.max(1);
        let d = grid.dims;
        let bdims = Dims { nx: d.nx.div_ceil(brick), ny: d.ny.div_ceil(brick), nz: d.nz.div_ceil(brick) };
        let mut max = vec![0.0f32; bdims.cells()];
        for bk in 0..bdims.nz {
            for bj in 0..bdims.ny {
                for bi in 0..bdims.nx {
                    let lo = |b: usize| (b * brick).saturating_sub(1);
                    let hi = |b: usize, n: usize| ((b + 1) * brick + 1).min(n);
                    let mut m = 0.0f32;
                    for k in lo(bk)..hi(bk, d.nz) {
                        for j in lo(bj)..hi(bj, d.ny) {
                            for i in lo(bi)..hi(bi, d.nx) {
                                m = m.max(grid.at(i, j, k));
                            }
                        }
                    }
                    max[bdims.index(bi, bj, bk)] = m;
                }
            }
        }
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
}
