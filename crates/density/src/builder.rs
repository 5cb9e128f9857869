//! The density builder: keeps a density grid and its occupancy bricks in step with the
//! automaton, recomputing after each step only the tiles whose source window changed.
//!
//! It keeps a copy of the planes it last built from, so an update diffs the new planes against
//! exactly what the grid reflects (no way to pass a mismatched "old" state). A changed cell
//! changes density within the kernel radius r and majorants one more cell out, so the dirty
//! 8³ tiles are the changed cells dilated by r + 1; a tile recomputes its density and the
//! majorants of its bricks together (see `smooth`).

use crate::kernel::KernelSpec;
use crate::occupancy::{brick_dims, check_brick, dilated, inflate};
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
    /// 8³ tiles whose density and brick majorants were recomputed.
    pub tiles: usize,
    /// Whether the update fell back to a full rebuild.
    pub full: bool,
}

#[derive(Debug, Clone)]
pub struct DensityBuilder {
    kernel: KernelSpec,
    compiled: Compiled,
    grid: DensityGrid,
    occ: Occupancy,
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
        // Tiles whose window holds cloud: tiles holding cloud, dilated by the kernel reach.
        // Wrapping past a partial last tile can reach one tile further.
        let (r, periodic) = (self.compiled.r, self.compiled.periodic);
        let d = self.grid.dims;
        let reach = [d.nx, d.ny, d.nz].map(|n| (r + 1).div_ceil(TILE) + (periodic && n % TILE != 0) as usize);
        let window = dilate(&source_tiles(src.cld, self.tdims), self.tdims, reach, periodic);
        let tiles = self.compute_tiles(src, &dirty, Some(&window));
        let timer: &[BitGrid] = src.fade.map_or(&[], |f| f.timer);
        match &mut self.prev {
            // Same shapes: copy the words into the buffers already held.
            Some(p) if p.timer.len() == timer.len() => {
                p.cld.words_mut().copy_from_slice(src.cld.words());
                for (a, b) in p.timer.iter_mut().zip(timer) {
                    a.words_mut().copy_from_slice(b.words());
                }
                p.t_ext = src.fade.map(|f| f.t_ext);
            }
            _ => {
                self.prev = Some(Planes {
                    cld: src.cld.clone(),
                    timer: timer.to_vec(),
                    t_ext: src.fade.map(|f| f.t_ext),
                })
            }
        }
        Ok(UpdateStats { tiles, full: true })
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
        let tiles = self.compute_tiles(src, &dirty, None);
        Ok(UpdateStats { tiles, full: false })
    }

    /// Tiles within the kernel radius + 1 of a changed cell.
    fn dirty_tiles(&self, changes: &[Change]) -> Vec<bool> {
        let (d, td) = (self.grid.dims, self.tdims);
        let r = self.compiled.r as isize + 1;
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

    /// Recompute the density and brick majorants of the dirty tiles; returns how many were
    /// dirty. `window`, if given, says which tiles' source windows may hold cloud.
    fn compute_tiles(&mut self, src: &Source, dirty: &[bool], window: Option<&[bool]>) -> usize {
        let d = self.grid.dims;
        let td = self.tdims;
        let brick = self.occ.brick;
        let bd = self.occ.bdims;
        let per_tile = TILE / brick;
        let compiled = &self.compiled;
        self.grid
            .data
            .par_chunks_mut(TILE * d.nx * d.ny)
            .zip(self.occ.max.par_chunks_mut(per_tile * bd.nx * bd.ny))
            .zip(self.tile_nz.par_chunks_mut(td.nx * td.ny))
            .enumerate()
            .map(|(tz, ((data, maj), nz))| {
                let mut scratch = None;
                let mut count = 0;
                for ty in 0..td.ny {
                    for tx in 0..td.nx {
                        let t = ty * td.nx + tx;
                        if !dirty[td.index(tx, ty, tz)] {
                            continue;
                        }
                        count += 1;
                        let (x0, y0, z0) = (tx * TILE, ty * TILE, tz * TILE);
                        let (xn, yn, zn) =
                            ((d.nx - x0).min(TILE), (d.ny - y0).min(TILE), (d.nz - z0).min(TILE));
                        let s = scratch.get_or_insert_with(|| compiled.scratch());
                        let any = window.is_none_or(|w| w[td.index(tx, ty, tz)])
                            && compiled.tile(src, x0, y0, z0, s);
                        let bricks = (xn.div_ceil(brick), yn.div_ceil(brick), zn.div_ceil(brick));
                        if !any {
                            if nz[t] {
                                for z in 0..zn {
                                    for y in 0..yn {
                                        let at = (z * d.ny + y0 + y) * d.nx + x0;
                                        data[at..at + xn].fill(0.0);
                                    }
                                }
                                for bz in 0..bricks.2 {
                                    for by in 0..bricks.1 {
                                        let at = (bz * bd.ny + ty * per_tile + by) * bd.nx + tx * per_tile;
                                        maj[at..at + bricks.0].fill(0.0);
                                    }
                                }
                                nz[t] = false;
                            }
                            continue;
                        }
                        // Interior cells are extended-tile entries 1..=8 per axis.
                        for z in 0..zn {
                            for y in 0..yn {
                                let at = (z * d.ny + y0 + y) * d.nx + x0;
                                compiled.row_into(s, z + 1, y + 1, 1, &mut data[at..at + xn]);
                            }
                        }
                        // Majorant of each brick: its cells dilated by one, clipped to the grid,
                        // in extended coordinates (cell c ↔ entry c − c0 + 1).
                        let ext = |r: std::ops::Range<usize>, c0: usize| r.start + 1 - c0..r.end + 1 - c0;
                        for bz in 0..bricks.2 {
                            for by in 0..bricks.1 {
                                let (gy, gz) = (ty * per_tile + by, tz * per_tile + bz);
                                let col = compiled.column_max(
                                    s,
                                    ext(dilated(gz, brick, d.nz), z0),
                                    ext(dilated(gy, brick, d.ny), y0),
                                );
                                for bx in 0..bricks.0 {
                                    let gx = tx * per_tile + bx;
                                    let m =
                                        crate::occupancy::slice_max(&col[ext(dilated(gx, brick, d.nx), x0)]);
                                    maj[(bz * bd.ny + gy) * bd.nx + gx] = inflate(m);
                                }
                            }
                        }
                        nz[t] = true;
                    }
                }
                count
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
            // Whole planes compare as memory first: most are unchanged.
            let range = k * plane..(k + 1) * plane;
            if planes.iter().all(|(old, new)| old.words()[range.clone()] == new.words()[range.clone()]) {
                return out;
            }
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

/// Per tile: does it hold any cloud cell? (A pass over the words; most are zero.)
fn source_tiles(cld: &BitGrid, td: Dims) -> Vec<bool> {
    let d = cld.dims();
    let wpr = cld.words_per_row();
    let mut out = vec![false; td.cells()];
    out.par_chunks_mut(td.nx * td.ny).enumerate().for_each(|(tz, layer)| {
        for k in tz * TILE..((tz + 1) * TILE).min(d.nz) {
            for j in 0..d.ny {
                let row = cld.row(j, k);
                for (w, &word) in row.iter().enumerate().take(wpr) {
                    if word == 0 {
                        continue;
                    }
                    for b in 0..64 / TILE {
                        if (word >> (b * TILE)) & 0xff != 0 {
                            layer[(j / TILE) * td.nx + w * (64 / TILE) + b] = true;
                        }
                    }
                }
            }
        }
    });
    out
}

/// OR of `flags` over a box of ±`reach` cells per axis (wrapping if `periodic`), axis by axis.
fn dilate(flags: &[bool], d: Dims, reach: [usize; 3], periodic: bool) -> Vec<bool> {
    let mut cur = flags.to_vec();
    for (axis, r) in reach.into_iter().enumerate() {
        let (n, stride) = [(d.nx, 1), (d.ny, d.nx), (d.nz, d.nx * d.ny)][axis];
        if r == 0 {
            continue;
        }
        let src = cur.clone();
        let r = r as isize;
        for line in 0..d.cells() / n {
            // First element of this line along the axis.
            let base = (line / stride) * stride * n + line % stride;
            for p in 0..n {
                cur[base + p * stride] = (-r..=r).any(|o| {
                    let q = p as isize + o;
                    let q = if periodic { q.rem_euclid(n as isize) } else { q };
                    q >= 0 && (q as usize) < n && src[base + q as usize * stride]
                });
            }
        }
    }
    cur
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
