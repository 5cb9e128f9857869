//! The density builder: keeps a density grid and its occupancy bricks in step with the
//! automaton, recomputing after each step only the tiles whose source window changed.
//!
//! It keeps a copy of the planes it last built from, so an update diffs the new planes against
//! exactly what the grid reflects (no way to pass a mismatched "old" state). A changed cell
//! changes density within the kernel radius r and majorants one more cell out, so the dirty
//! 8³ tiles are the changed cells dilated by r, and the bricks to re-bound are those of the
//! dirty tiles dilated by one brick.

use crate::kernel::KernelSpec;
use crate::occupancy::{brick_dims, check_brick, majorant, BrickStats};
use crate::smooth::{Compiled, Source, TILE};
use crate::{DensityGrid, Occupancy};
use nimbus_core::{Bbox, BitGrid, Dims, Error, Result};
use rayon::prelude::*;

/// The planes a grid was built from.
#[derive(Debug, Clone)]
struct Planes {
    cld: BitGrid,
    timer: Vec<BitGrid>,
    t_ext: Option<u32>,
}

/// What an update recomputed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UpdateStats {
    /// 8³ tiles whose density was recomputed.
    pub tiles: usize,
    /// Occupancy bricks whose majorant was recomputed.
    pub bricks: usize,
    /// Whether the update fell back to a full rebuild.
    pub full: bool,
}

#[derive(Debug, Clone)]
pub struct DensityBuilder {
    kernel: KernelSpec,
    compiled: Compiled,
    grid: DensityGrid,
    occ: Occupancy,
    stats: Vec<BrickStats>,
    /// Tiles (x fastest) that may hold non-zero density in `grid`.
    tile_nz: Vec<bool>,
    tdims: Dims,
    prev: Option<Planes>,
}

impl DensityBuilder {
    /// An all-zero density over `dims` cells spanning `bbox`, with `brick`³ occupancy bricks
    /// (4 or 8; also 1 or 2).
    pub fn new(kernel: KernelSpec, dims: Dims, bbox: Bbox, brick: usize) -> Result<DensityBuilder> {
        check_brick(brick)?;
        let grid = DensityGrid::zeros(dims, bbox)?;
        let bdims = brick_dims(dims, brick);
        let tdims = brick_dims(dims, TILE);
        Ok(DensityBuilder {
            compiled: Compiled::new(&kernel),
            kernel,
            grid,
            occ: Occupancy { brick, bdims, max: vec![0.0; bdims.cells()] },
            stats: vec![BrickStats::default(); bdims.cells()],
            tile_nz: vec![false; tdims.cells()],
            tdims,
            prev: None,
        })
    }

    pub fn kernel(&self) -> &KernelSpec {
        &self.kernel
    }
    pub fn grid(&self) -> &DensityGrid {
        &self.grid
    }
    pub fn occupancy(&self) -> &Occupancy {
        &self.occ
    }
    pub fn into_parts(self) -> (DensityGrid, Occupancy) {
        (self.grid, self.occ)
    }

    fn check(&self, src: &Source) -> Result<()> {
        if src.dims() != self.grid.dims {
            return Err(Error::new(format!(
                "the cloud plane is {} but the density grid is {}",
                src.dims(),
                self.grid.dims
            )));
        }
        src.check()
    }

    /// Recompute every tile and every majorant from `src`.
    pub fn rebuild(&mut self, src: &Source) -> Result<UpdateStats> {
        self.check(src)?;
        let dirty = vec![true; self.tdims.cells()];
        let tiles = self.compute_tiles(src, &dirty);
        self.occ = Occupancy::from_stats(&self.stats, self.occ.bdims, self.occ.brick);
        self.prev = Some(Planes {
            cld: src.cld.clone(),
            timer: src.fade.map(|f| f.timer.to_vec()).unwrap_or_default(),
            t_ext: src.fade.map(|f| f.t_ext),
        });
        Ok(UpdateStats { tiles, bricks: self.occ.max.len(), full: true })
    }

    /// Bring density and occupancy up to `src`, recomputing only what changed since the planes
    /// of the last build (a full rebuild on the first call or when the fade setting changes).
    pub fn update(&mut self, src: &Source) -> Result<UpdateStats> {
        self.check(src)?;
        let same_setup = self.prev.as_ref().is_some_and(|p| {
            p.t_ext == src.fade.map(|f| f.t_ext) && p.timer.len() == src.fade.map_or(0, |f| f.timer.len())
        });
        if !same_setup {
            return self.rebuild(src);
        }
        let prev = self.prev.as_mut().expect("checked above");
        let changes = diff_and_copy(prev, src);
        if changes.is_empty() {
            return Ok(UpdateStats::default());
        }
        let dirty = self.dirty_tiles(&changes);
        let tiles = self.compute_tiles(src, &dirty);
        let bricks = self.update_majorants(&dirty);
        Ok(UpdateStats { tiles, bricks, full: false })
    }

    /// Tiles within the kernel radius of a changed cell.
    fn dirty_tiles(&self, changes: &[Change]) -> Vec<bool> {
        let (d, td) = (self.grid.dims, self.tdims);
        let r = self.compiled.r as isize;
        let periodic = self.compiled.periodic;
        let mut dirty = vec![false; td.cells()];
        for c in changes {
            let xs = tile_spans(c.x0 as isize - r, c.x1 as isize + r, d.nx, periodic);
            let ys = tile_spans(c.j as isize - r, c.j as isize + r, d.ny, periodic);
            let zs = tile_spans(c.k as isize - r, c.k as isize + r, d.nz, periodic);
            for &(z0, z1) in &zs {
                for tz in z0..=z1 {
                    for &(y0, y1) in &ys {
                        for ty in y0..=y1 {
                            for &(x0, x1) in &xs {
                                for tx in x0..=x1 {
                                    dirty[td.index(tx, ty, tz)] = true;
                                }
                            }
                        }
                    }
                }
            }
        }
        dirty
    }

    /// Recompute the density and brick stats of the dirty tiles; returns how many were dirty.
    fn compute_tiles(&mut self, src: &Source, dirty: &[bool]) -> usize {
        let d = self.grid.dims;
        let td = self.tdims;
        let brick = self.occ.brick;
        let bd = self.occ.bdims;
        let per_tile = TILE / brick;
        let compiled = &self.compiled;
        self.grid
            .data
            .par_chunks_mut(TILE * d.nx * d.ny)
            .zip(self.stats.par_chunks_mut(per_tile * bd.nx * bd.ny))
            .zip(self.tile_nz.par_chunks_mut(td.nx * td.ny))
            .enumerate()
            .map(|(tz, ((data, stats), nz))| {
                let mut scratch = None;
                let mut count = 0;
                for ty in 0..td.ny {
                    for tx in 0..td.nx {
                        let t = (ty * td.nx) + tx;
                        if !dirty[td.index(tx, ty, tz)] {
                            continue;
                        }
                        count += 1;
                        let (x0, y0, z0) = (tx * TILE, ty * TILE, tz * TILE);
                        let (xn, yn, zn) =
                            ((d.nx - x0).min(TILE), (d.ny - y0).min(TILE), (d.nz - z0).min(TILE));
                        let s = scratch.get_or_insert_with(|| compiled.scratch());
                        let any = compiled.tile(src, x0, y0, z0, s);
                        if !any {
                            if nz[t] {
                                for z in 0..zn {
                                    for y in 0..yn {
                                        let at = (z * d.ny + y0 + y) * d.nx + x0;
                                        data[at..at + xn].fill(0.0);
                                    }
                                }
                                nz[t] = false;
                            }
                        } else {
                            for z in 0..zn {
                                for y in 0..yn {
                                    let at = (z * d.ny + y0 + y) * d.nx + x0;
                                    data[at..at + xn].copy_from_slice(&s.out[(z * TILE + y) * TILE..][..xn]);
                                }
                            }
                            nz[t] = true;
                        }
                        // Stats of the bricks inside this tile (local brick z within the chunk).
                        for bz in 0..zn.div_ceil(brick) {
                            for by in 0..yn.div_ceil(brick) {
                                for bx in 0..xn.div_ceil(brick) {
                                    let (gbx, gby) = (tx * per_tile + bx, ty * per_tile + by);
                                    let idx = (bz * bd.ny + gby) * bd.nx + gbx;
                                    let st = if any {
                                        let xs = bx * brick..((bx + 1) * brick).min(xn);
                                        let out = &s.out;
                                        let row = |y: usize, z: usize| {
                                            &out[(z * TILE + y) * TILE + xs.start
                                                ..(z * TILE + y) * TILE + xs.end]
                                        };
                                        BrickStats::of(
                                            row,
                                            by * brick..((by + 1) * brick).min(yn),
                                            bz * brick..((bz + 1) * brick).min(zn),
                                        )
                                    } else {
                                        BrickStats::default()
                                    };
                                    stats[idx] = st;
                                }
                            }
                        }
                    }
                }
                count
            })
            .sum()
    }

    /// Recompute majorants of the bricks of dirty tiles and their neighbours.
    fn update_majorants(&mut self, dirty: &[bool]) -> usize {
        let td = self.tdims;
        let bd = self.occ.bdims;
        let per_tile = TILE / self.occ.brick;
        let mut mark = vec![false; bd.cells()];
        for tz in 0..td.nz {
            for ty in 0..td.ny {
                for tx in 0..td.nx {
                    if !dirty[td.index(tx, ty, tz)] {
                        continue;
                    }
                    let span = |t: usize, n: usize| {
                        (t * per_tile).saturating_sub(1)..((t + 1) * per_tile + 1).min(n)
                    };
                    for bk in span(tz, bd.nz) {
                        for bj in span(ty, bd.ny) {
                            for bi in span(tx, bd.nx) {
                                mark[bd.index(bi, bj, bk)] = true;
                            }
                        }
                    }
                }
            }
        }
        let stats = &self.stats;
        let mark = &mark;
        self.occ
            .max
            .par_chunks_mut(bd.nx * bd.ny)
            .enumerate()
            .map(|(bk, layer)| {
                let mut n = 0;
                for bj in 0..bd.ny {
                    for bi in 0..bd.nx {
                        if mark[bd.index(bi, bj, bk)] {
                            layer[bj * bd.nx + bi] = majorant(stats, bd, bi, bj, bk);
                            n += 1;
                        }
                    }
                }
                n
            })
            .sum()
    }
}

/// Build the density of `src` in one go.
pub fn smooth(kernel: &KernelSpec, src: &Source, bbox: Bbox) -> Result<DensityGrid> {
    let mut b = DensityBuilder::new(kernel.clone(), src.dims(), bbox, TILE)?;
    b.rebuild(src)?;
    Ok(b.into_parts().0)
}

/// Changed cells of one row: x from `x0` to `x1` inclusive.
#[derive(Debug, Clone, Copy)]
struct Change {
    j: usize,
    k: usize,
    x0: usize,
    x1: usize,
}

/// Changed words between the stored planes and `src` (cloud and countdown planes), copying the
/// new words into the stored planes as it goes.
fn diff_and_copy(prev: &mut Planes, src: &Source) -> Vec<Change> {
    let d = src.dims();
    let wpr = src.cld.words_per_row();
    let plane = wpr * d.ny;
    let mut planes: Vec<(&mut BitGrid, &BitGrid)> = vec![(&mut prev.cld, src.cld)];
    if let Some(f) = &src.fade {
        planes.extend(prev.timer.iter_mut().zip(f.timer.iter()));
    }
    // Per z plane, in parallel: the changed-bit mask of every word, then the new words copied.
    let per_k: Vec<Vec<Change>> = (0..d.nz)
        .into_par_iter()
        .map(|k| {
            let mut out = Vec::new();
            for j in 0..d.ny {
                for w in 0..wpr {
                    let at = k * plane + j * wpr + w;
                    let m = planes.iter().fold(0u64, |m, (old, new)| m | (old.words()[at] ^ new.words()[at]));
                    if m != 0 {
                        out.push(Change {
                            j,
                            k,
                            x0: w * 64 + m.trailing_zeros() as usize,
                            x1: w * 64 + 63 - m.leading_zeros() as usize,
                        });
                    }
                }
            }
            out
        })
        .collect();
    let changes: Vec<Change> = per_k.into_iter().flatten().collect();
    for (old, new) in planes {
        let ow = old.words_mut();
        for c in &changes {
            let at = c.k * plane + c.j * wpr;
            let (w0, w1) = (c.x0 / 64, c.x1 / 64);
            ow[at + w0..=at + w1].copy_from_slice(&new.words()[at + w0..=at + w1]);
        }
    }
    changes
}

/// Tile ranges (inclusive) covering cells `lo..=hi` on an axis of `n` cells.
fn tile_spans(lo: isize, hi: isize, n: usize, periodic: bool) -> Vec<(usize, usize)> {
    let nt = n.div_ceil(TILE);
    let n = n as isize;
    if periodic {
        if hi - lo + 1 >= n {
            return vec![(0, nt - 1)];
        }
        let (a, b) = (lo.rem_euclid(n), hi.rem_euclid(n));
        if a <= b {
            vec![(a as usize / TILE, b as usize / TILE)]
        } else {
            vec![(0, b as usize / TILE), (a as usize / TILE, nt - 1)]
        }
    } else {
        let (a, b) = (lo.max(0), hi.min(n - 1));
        vec![(a as usize / TILE, b as usize / TILE)]
    }
}
