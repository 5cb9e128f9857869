//! The density builder: keeps a density grid and its occupancy bricks in step with the
//! automaton, recomputing after each step only the tiles whose source window changed.
//!
//! It keeps a copy of the planes it last built from, so an update diffs the new planes against
//! exactly what the grid reflects (no way to pass a mismatched "old" state). A changed cell
//! changes density within the kernel radius r and majorants one more cell out, so the dirty
//! 8³ tiles are the changed cells dilated by r + 1; a tile recomputes its density and the
//! majorants of its bricks together (see `smooth`).

use crate::kernel::KernelSpec;
use crate::occupancy::{brick_dims, check_brick, dilated, inflate, slice_max};
use crate::smooth::{Compiled, Source, TILE};
use crate::{DensityGrid, Occupancy};
use nimbus_core::{Bbox, BitGrid, Dims, Error, Result};
use rayon::prelude::*;
use std::sync::Arc;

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
    /// Of those, the tiles whose source window held cloud, so whose density was computed (the
    /// others were cleared or already zero).
    pub computed: usize,
    /// Whether the grid was still shared (a [`DensityBuilder::shared_grid`] handle alive), so
    /// the update first copied it (64 MB at 256³, milliseconds): drop handles before updating.
    pub copied: bool,
}

#[derive(Debug, Clone)]
pub struct DensityBuilder {
    kernel: KernelSpec,
    compiled: Compiled,
    /// Shared with the light pass and renderers of the step it holds (see [`Self::shared_grid`]).
    grid: Arc<DensityGrid>,
    occ: Occupancy,
    /// Tiles that may hold non-zero density in `grid`, a tile bit set (see [`tile_bit`]).
    tile_nz: Vec<u64>,
    tdims: Dims,
    prev: Option<Planes>,
    /// Reused buffers of a rebuild: one bit per tile whose window may hold cloud, and scratch.
    window: Vec<u64>,
    dilate_tmp: Vec<u64>,
    faces: Vec<u64>,
    /// Reused by updates: the cells changed since the last build, as a bit plane.
    changed: Option<BitGrid>,
    /// Reused: the tiles computed by the last build whose majorants come from the grid.
    fresh: Vec<u64>,
}

impl DensityBuilder {
    /// An all-zero density over `dims` cells spanning `bbox`, with `brick`³ occupancy bricks
    /// (4 or 8; also 1 or 2).
    pub fn new(kernel: KernelSpec, dims: Dims, bbox: Bbox, brick: usize) -> Result<DensityBuilder> {
        check_brick(brick)?;
        let grid = Arc::new(DensityGrid::zeros(dims, bbox)?);
        let bdims = brick_dims(dims, brick);
        let tdims = brick_dims(dims, TILE);
        Ok(DensityBuilder {
            compiled: Compiled::new(&kernel),
            kernel,
            grid,
            occ: Occupancy { brick, bdims, max: vec![0.0; bdims.cells()] },
            tile_nz: vec![0; tile_words(tdims)],
            tdims,
            prev: None,
            window: Vec::new(),
            dilate_tmp: Vec::new(),
            faces: Vec::new(),
            changed: None,
            fresh: Vec::new(),
        })
    }

    pub fn kernel(&self) -> &KernelSpec {
        &self.kernel
    }
    pub fn grid(&self) -> &DensityGrid {
        &self.grid
    }
    /// The grid itself, without copying it (a 256³ grid is 64 MB: a copy per step costs
    /// milliseconds). Copy-on-write: while a clone is alive, the next update or rebuild first
    /// copies the grid, so the clone keeps this step's density; drop clones before updating
    /// to avoid the copy.
    pub fn shared_grid(&self) -> Arc<DensityGrid> {
        self.grid.clone()
    }
    pub fn occupancy(&self) -> &Occupancy {
        &self.occ
    }
    pub fn into_parts(self) -> (DensityGrid, Occupancy) {
        (Arc::unwrap_or_clone(self.grid), self.occ)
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
        let timer: &[BitGrid] = src.fade.map_or(&[], |f| f.timer);
        let t_ext = src.fade.map(|f| f.t_ext);
        let td = self.tdims;
        let mut bits = std::mem::take(&mut self.window);
        bits.resize(tile_words(td), 0);
        let (r, periodic) = (self.compiled.r, self.compiled.periodic);
        // A tile's window reaches r + 1 cells past it. Without wrapping and within one tile,
        // the windows holding cloud come exactly from per-tile face words; otherwise from the
        // tiles holding cloud, dilated by whole tiles.
        let exact = !periodic && r < TILE;
        let faces = &mut self.faces;
        let mut scan = |copy: Option<&mut [u64]>| {
            if exact {
                source_faces(src.cld, td, r + 1, faces, copy);
            } else {
                source_tiles(src.cld, td, &mut bits, copy);
            }
        };
        match &mut self.prev {
            // Same shapes: copy the words into the buffers already held, the cloud plane in
            // the same pass that finds the tiles holding cloud.
            Some(p) if p.timer.len() == timer.len() => {
                scan(Some(p.cld.words_mut()));
                for (a, b) in p.timer.iter_mut().zip(timer) {
                    a.words_mut().copy_from_slice(b.words());
                }
                p.t_ext = t_ext;
            }
            _ => {
                scan(None);
                self.prev = Some(Planes { cld: src.cld.clone(), timer: timer.to_vec(), t_ext });
            }
        }
        let copied = Arc::strong_count(&self.grid) > 1;
        let (tiles, computed) = if exact {
            // Each slab task derives its own window bits from the faces (no serial pass).
            let faces = std::mem::take(&mut self.faces);
            let window = Window::Faces { faces: &faces, wpr: src.cld.words_per_row(), rho: r + 1 };
            let counts = self.compute_tiles(src, None, window);
            self.faces = faces;
            counts
        } else {
            // Wrapping past a partial last tile can reach one tile further.
            let d = self.grid.dims;
            let reach =
                [d.nx, d.ny, d.nz].map(|n| (r + 1).div_ceil(TILE) + (periodic && n % TILE != 0) as usize);
            dilate(&mut bits, &mut self.dilate_tmp, td, reach, periodic);
            self.compute_tiles(src, None, Window::Bits(&bits))
        };
        self.window = bits;
        Ok(UpdateStats { tiles, full: true, computed, copied })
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
        let (r, periodic, td) = (self.compiled.r, self.compiled.periodic, self.tdims);
        if !periodic && r < TILE {
            // The dirty tiles are exactly those whose window (r + 1 cells around the tile: the
            // density within r of a changed cell, the majorants one cell further) holds a
            // changed cell: the rebuild's exact window test, on the plane of changed cells.
            let prev = self.prev.as_mut().expect("checked above");
            let changed = self.changed.get_or_insert_with(|| BitGrid::zeros(src.dims()));
            if !diff_planes(prev, src, changed.words_mut()) {
                return Ok(UpdateStats::default());
            }
            source_faces(changed, td, r + 1, &mut self.faces, None);
            let mut dirty = std::mem::take(&mut self.window);
            dirty.resize(tile_words(td), 0);
            let (wpr, tw) = (src.cld.words_per_row(), td.nx.div_ceil(64));
            let faces = &self.faces;
            dirty
                .par_chunks_mut(tw * td.ny)
                .enumerate()
                .for_each(|(tz, layer)| exact_window_layer(faces, td, wpr, r + 1, tz, layer));
            let copied = Arc::strong_count(&self.grid) > 1;
            let (tiles, computed) = self.compute_tiles(src, Some(&dirty), Window::All);
            self.window = dirty;
            return Ok(UpdateStats { tiles, full: false, computed, copied });
        }
        let prev = self.prev.as_mut().expect("checked above");
        let changes = diff_and_copy(prev, src);
        if changes.is_empty() {
            return Ok(UpdateStats::default());
        }
        let dirty = self.dirty_tiles(&changes);
        let copied = Arc::strong_count(&self.grid) > 1;
        let (tiles, computed) = self.compute_tiles(src, Some(&dirty), Window::All);
        Ok(UpdateStats { tiles, full: false, computed, copied })
    }

    /// Tiles within the kernel radius + 1 of a changed cell, as a tile bit set. Chunks of
    /// changes mark their own copies of the (small: 512 words at 256³) set in parallel, OR-ed
    /// together after.
    fn dirty_tiles(&self, changes: &[Change]) -> Vec<u64> {
        let (d, td) = (self.grid.dims, self.tdims);
        let r = self.compiled.r as isize + 1;
        let periodic = self.compiled.periodic;
        let tw = td.nx.div_ceil(64);
        let words = tile_words(td);
        let mark = |mut dirty: Vec<u64>, chunk: &[Change]| {
            for c in chunk {
                let xs = tile_spans(c.x0 as isize - r, c.x1 as isize + r, d.nx, periodic);
                let ys = tile_spans(c.j as isize - r, c.j as isize + r, d.ny, periodic);
                let zs = tile_spans(c.k as isize - r, c.k as isize + r, d.nz, periodic);
                for &(z0, z1) in zs.iter() {
                    for tz in z0..=z1 {
                        for &(y0, y1) in ys.iter() {
                            for ty in y0..=y1 {
                                for &(x0, x1) in xs.iter() {
                                    for tx in x0..=x1 {
                                        dirty[(tz * td.ny + ty) * tw + tx / 64] |= 1 << (tx % 64);
                                    }
                                }
                            }
                        }
                    }
                }
            }
            dirty
        };
        const CHUNK: usize = 4096;
        if changes.len() <= CHUNK {
            return mark(vec![0u64; words], changes);
        }
        changes.par_chunks(CHUNK).map(|c| mark(vec![0u64; words], c)).reduce(
            || vec![0u64; words],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x |= y);
                a
            },
        )
    }

    /// Recompute the density and brick majorants of the dirty tiles (all if `dirty` is None);
    /// returns how many were dirty and how many of those were computed. `window` says which
    /// tiles' source windows may hold cloud. `dirty` is a tile bit set.
    fn compute_tiles(&mut self, src: &Source, dirty: Option<&[u64]>, window: Window) -> (usize, usize) {
        let d = self.grid.dims;
        let (td, bd, brick) = (self.tdims, self.occ.bdims, self.occ.brick);
        let per_tile = TILE / brick;
        let tl = td.nx.div_ceil(64) * td.ny;
        let job = Tiles { d, td, bd, brick, compiled: &self.compiled, src, dirty, window };
        let mut fresh = std::mem::take(&mut self.fresh);
        fresh.clear();
        fresh.resize(tile_words(td), 0);
        let counts = Arc::make_mut(&mut self.grid)
            .data
            .par_chunks_mut(TILE * d.nx * d.ny)
            .zip(self.occ.max.par_chunks_mut(per_tile * bd.nx * bd.ny))
            .zip(self.tile_nz.par_chunks_mut(tl).zip(fresh.par_chunks_mut(tl)))
            .enumerate()
            .map(|(tz, ((data, maj), (nz, fresh)))| job.slab(tz, data, maj, nz, fresh))
            .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        if self.compiled.interior() {
            // The computed tiles' majorants, now that every cell they see is final.
            let grid = &self.grid.data;
            self.occ
                .max
                .par_chunks_mut(per_tile * bd.nx * bd.ny)
                .zip(fresh.par_chunks(tl))
                .enumerate()
                .for_each(|(tz, (maj, fresh))| brick_majorants(grid, d, td, bd, brick, tz, maj, fresh));
        }
        self.fresh = fresh;
        counts
    }
}

/// The tiles of one rebuild or update: what every slab task reads.
struct Tiles<'a> {
    d: Dims,
    td: Dims,
    bd: Dims,
    brick: usize,
    compiled: &'a Compiled,
    src: &'a Source<'a>,
    dirty: Option<&'a [u64]>,
    window: Window<'a>,
}

/// Which tiles' source windows may hold cloud.
#[derive(Clone, Copy)]
enum Window<'a> {
    /// Any (incremental updates test each dirty tile's window as they gather it).
    All,
    /// A tile bit set.
    Bits(&'a [u64]),
    /// Exactly, from the face words of [`source_faces`] (`wpr` words per row, reach `rho`).
    Faces { faces: &'a [u64], wpr: usize, rho: usize },
}

impl Tiles<'_> {
    /// Recompute the dirty tiles of slab `tz` (its density rows, brick majorants and tile bits
    /// `nz`). Visits, word by word of the tile bit sets, only dirty tiles whose window may hold
    /// cloud or which must be cleared; returns how many tiles were dirty and computed. Tiles
    /// computed without their shell (see [`Compiled::interior`]) leave their majorants to
    /// [`brick_majorants`] and are marked in `fresh`.
    fn slab(
        &self,
        tz: usize,
        data: &mut [f32],
        maj: &mut [f32],
        nz: &mut [u64],
        fresh: &mut [u64],
    ) -> (usize, usize) {
        let Tiles { d, td, bd, brick, compiled, src, dirty, window } = *self;
        let per_tile = TILE / brick;
        let tw = td.nx.div_ceil(64);
        let mut scratch = None;
        let (mut count, mut computed) = (0, 0);
        let mut own = Vec::new();
        let window = match window {
            Window::All => None,
            Window::Bits(b) => Some(&b[tz * td.ny * tw..(tz + 1) * td.ny * tw]),
            Window::Faces { faces, wpr, rho } => {
                own.resize(td.ny * tw, 0);
                exact_window_layer(faces, td, wpr, rho, tz, &mut own);
                Some(&own[..])
            }
        };
        for ty in 0..td.ny {
            for wi in 0..tw {
                let (at, lo) = ((tz * td.ny + ty) * tw + wi, ty * tw + wi);
                let valid = if (wi + 1) * 64 <= td.nx { !0 } else { (1u64 << (td.nx % 64)) - 1 };
                let dirty = dirty.map_or(!0, |b| b[at]) & valid;
                let window = window.map_or(!0, |b| b[lo]);
                count += dirty.count_ones() as usize;
                let mut visit = dirty & (window | nz[lo]);
                while visit != 0 {
                    let bit = visit.trailing_zeros() as usize;
                    visit &= visit - 1;
                    let tx = wi * 64 + bit;
                    let (x0, y0, z0) = (tx * TILE, ty * TILE, tz * TILE);
                    let (xn, yn, zn) = ((d.nx - x0).min(TILE), (d.ny - y0).min(TILE), (d.nz - z0).min(TILE));
                    let s = scratch.get_or_insert_with(|| compiled.scratch());
                    let any = (window >> bit) & 1 == 1 && compiled.tile(src, x0, y0, z0, s);
                    let bricks = (xn.div_ceil(brick), yn.div_ceil(brick), zn.div_ceil(brick));
                    if !any {
                        if (nz[lo] >> bit) & 1 == 1 {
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
                            nz[lo] &= !(1 << bit);
                        }
                        continue;
                    }
                    computed += 1;
                    // Interior cells are extended-tile entries 1..=8 per axis.
                    for z in 0..zn {
                        for y in 0..yn {
                            let at = (z * d.ny + y0 + y) * d.nx + x0;
                            compiled.row_into(s, z + 1, y + 1, 1, &mut data[at..at + xn]);
                        }
                    }
                    nz[lo] |= 1 << bit;
                    if compiled.interior() {
                        fresh[lo] |= 1 << bit;
                        continue;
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
                                let m = col.max(ext(dilated(gx, brick, d.nx), x0));
                                maj[(bz * bd.ny + gy) * bd.nx + gx] = inflate(m);
                            }
                        }
                    }
                }
            }
        }
        (count, computed)
    }
}

/// Majorants of the bricks of the tiles of layer `tz` set in `fresh` (its tile bits), from the
/// finished `grid`: the largest value over each brick dilated by one cell, clipped to the grid,
/// inflated — what [`Occupancy::build`] computes (the maximum of the same values in another
/// order: exact). Per tile, over the x range of the tile and its one-cell shell (≤ 10 cells,
/// whole SSE registers): the maxima over each brick's rows, layer by layer, then over its
/// layers, then over each brick's x range.
#[allow(clippy::too_many_arguments)]
fn brick_majorants(
    grid: &[f32],
    d: Dims,
    td: Dims,
    bd: Dims,
    brick: usize,
    tz: usize,
    maj: &mut [f32],
    fresh: &[u64],
) {
    const XS: usize = TILE + 2;
    #[inline(always)]
    fn max_into(acc: &mut [f32; 12], row: &[f32]) {
        if let Some(r) = row.first_chunk::<XS>() {
            for i in 0..XS {
                acc[i] = if r[i] > acc[i] { r[i] } else { acc[i] };
            }
        } else {
            for (a, &v) in acc.iter_mut().zip(row) {
                *a = if v > *a { v } else { *a };
            }
        }
    }
    let per_tile = TILE / brick;
    let tw = td.nx.div_ceil(64);
    // Per layer of the shell-extended tile and brick row: maxima over the brick's rows.
    let mut rows = [[[0.0f32; 12]; TILE]; XS];
    for (lo, &word) in fresh.iter().enumerate() {
        let mut bits = word;
        while bits != 0 {
            let bit = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let (ty, tx) = (lo / tw, (lo % tw) * 64 + bit);
            let (x0, y0, z0) = (tx * TILE, ty * TILE, tz * TILE);
            let bricks = [d.nx - x0, d.ny - y0, d.nz - z0].map(|n| n.min(TILE).div_ceil(brick));
            let shell = |c0: usize, n: usize| c0.saturating_sub(1)..(c0 + TILE + 1).min(n);
            let (xs, zs) = (shell(x0, d.nx), shell(z0, d.nz));
            for (zi, z) in zs.clone().enumerate() {
                for (by, acc) in rows[zi].iter_mut().enumerate().take(bricks[1]) {
                    *acc = [0.0; 12];
                    for y in dilated(ty * per_tile + by, brick, d.ny) {
                        max_into(acc, &grid[(z * d.ny + y) * d.nx + xs.start..][..xs.len()]);
                    }
                }
            }
            for bz in 0..bricks[2] {
                let gz = tz * per_tile + bz;
                for by in 0..bricks[1] {
                    let mut acc = [0.0f32; 12];
                    for z in dilated(gz, brick, d.nz) {
                        max_into(&mut acc, &rows[z - zs.start][by]);
                    }
                    let at = (bz * bd.ny + ty * per_tile + by) * bd.nx + tx * per_tile;
                    for bx in 0..bricks[0] {
                        let r = dilated(tx * per_tile + bx, brick, d.nx);
                        maj[at + bx] = inflate(slice_max(&acc[r.start - xs.start..r.end - xs.start]));
                    }
                }
            }
        }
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

/// The cells changed between the stored planes and `src` (cloud or countdown) into `changed`,
/// copying the new words into the stored planes; false if nothing changed. In parallel over
/// z planes.
fn diff_planes(prev: &mut Planes, src: &Source, changed: &mut [u64]) -> bool {
    let plane = src.cld.words_per_row() * src.dims().ny;
    let diff = |first: bool, old: &mut [u64], new: &[u64], changed: &mut [u64]| {
        changed
            .par_chunks_mut(plane)
            .zip(old.par_chunks_mut(plane))
            .zip(new.par_chunks(plane))
            .map(|((c, o), n)| {
                let mut any = 0;
                for ((c, o), &n) in c.iter_mut().zip(o.iter_mut()).zip(n) {
                    let m = *o ^ n;
                    *c = if first { m } else { *c | m };
                    *o = n;
                    any |= m;
                }
                any != 0
            })
            .reduce(|| false, |a, b| a | b)
    };
    let mut any = diff(true, prev.cld.words_mut(), src.cld.words(), changed);
    if let Some(f) = &src.fade {
        for (old, new) in prev.timer.iter_mut().zip(f.timer) {
            any |= diff(false, old.words_mut(), new.words(), changed);
        }
    }
    any
}

/// Words of a tile bit set: one bit per tile, `td.nx.div_ceil(64)` words per row of tiles
/// (rows y fastest, then z).
fn tile_words(td: Dims) -> usize {
    td.nx.div_ceil(64) * td.ny * td.nz
}

/// Bit of tile (tx, ty, tz) in a tile bit set.
#[inline]
#[cfg(test)]
fn tile_bit(bits: &[u64], td: Dims, tx: usize, ty: usize, tz: usize) -> bool {
    let tw = td.nx.div_ceil(64);
    (bits[(tz * td.ny + ty) * tw + tx / 64] >> (tx % 64)) & 1 == 1
}

/// Per tile, one bit: does it hold any cloud cell? A parallel pass over the words (most are
/// zero) that also copies them into `copy` if given (the planes a rebuild keeps).
fn source_tiles(cld: &BitGrid, td: Dims, bits: &mut [u64], copy: Option<&mut [u64]>) {
    let d = cld.dims();
    let wpr = cld.words_per_row();
    let tw = td.nx.div_ceil(64);
    let slab = TILE * wpr * d.ny;
    let words = cld.words();
    let scan = |tz: usize, layer: &mut [u64], copy: Option<&mut [u64]>| {
        layer.fill(0);
        let w0 = tz * slab;
        let src = &words[w0..(w0 + slab).min(words.len())];
        if let Some(c) = copy {
            c.copy_from_slice(src);
        }
        // OR of the words of each tile row (8 rows × 8 planes), then one bit per tile from it.
        let mut acc = vec![0u64; td.ny * wpr];
        for plane in src.chunks_exact(wpr * d.ny) {
            for (group, a) in plane.chunks(TILE * wpr).zip(acc.chunks_exact_mut(wpr)) {
                for row in group.chunks_exact(wpr) {
                    for (a, &w) in a.iter_mut().zip(row) {
                        *a |= w;
                    }
                }
            }
        }
        for (ty, a) in acc.chunks_exact(wpr).enumerate() {
            mark_tiles(&mut layer[ty * tw..][..tw], a);
        }
    };
    let layers = bits.par_chunks_mut(tw * td.ny).enumerate();
    match copy {
        Some(c) => layers.zip(c.par_chunks_mut(slab)).for_each(|((tz, l), c)| scan(tz, l, Some(c))),
        None => layers.for_each(|(tz, l)| scan(tz, l, None)),
    }
}

/// Face classes of a tile along an axis: its first `rho` cells, all, its last `rho` cells.
const HEAD: usize = 0;
const ALL: usize = 1;
const TAIL: usize = 2;

/// Per tile row (ty, tz) and word w of a row, 9 ORs of cloud words: over the tile's planes of
/// z class a and rows of y class b, at `faces[((tz·ny_t + ty)·wpr + w)·9 + a·3 + b]`. A
/// parallel pass over the words that also copies them into `copy` if given.
fn source_faces(cld: &BitGrid, td: Dims, rho: usize, faces: &mut Vec<u64>, copy: Option<&mut [u64]>) {
    let d = cld.dims();
    let wpr = cld.words_per_row();
    let slab = TILE * wpr * d.ny;
    let words = cld.words();
    faces.resize(td.nz * td.ny * wpr * 9, 0);
    let scan = |tz: usize, f: &mut [u64], copy: Option<&mut [u64]>| {
        f.fill(0);
        let w0 = tz * slab;
        let src = &words[w0..(w0 + slab).min(words.len())];
        if let Some(c) = copy {
            c.copy_from_slice(src);
        }
        // Per plane: the ORs of each tile row's rows by y class, then into the z classes.
        let mut pl = vec![0u64; td.ny * 3 * wpr];
        for (kk, plane) in src.chunks_exact(wpr * d.ny).enumerate() {
            pl.fill(0);
            let mut any = false;
            for (j, row) in plane.chunks_exact(wpr).enumerate() {
                if row.iter().fold(0, |a, &w| a | w) == 0 {
                    continue;
                }
                any = true;
                let (ty, jj) = (j / TILE, j % TILE);
                let mut or_into = |b: usize| {
                    for (o, &w) in pl[(ty * 3 + b) * wpr..][..wpr].iter_mut().zip(row) {
                        *o |= w;
                    }
                };
                or_into(ALL);
                if jj < rho {
                    or_into(HEAD);
                }
                if jj >= TILE - rho {
                    or_into(TAIL);
                }
            }
            if !any {
                continue;
            }
            let (head, tail) = (kk < rho, kk >= TILE - rho);
            for ty in 0..td.ny {
                for b in 0..3 {
                    for w in 0..wpr {
                        let v = pl[(ty * 3 + b) * wpr + w];
                        let cell = &mut f[(ty * wpr + w) * 9..][..9];
                        cell[ALL * 3 + b] |= v;
                        if head {
                            cell[HEAD * 3 + b] |= v;
                        }
                        if tail {
                            cell[TAIL * 3 + b] |= v;
                        }
                    }
                }
            }
        }
    };
    let chunks = faces.par_chunks_mut(td.ny * wpr * 9).enumerate();
    match copy {
        Some(c) => chunks.zip(c.par_chunks_mut(slab)).for_each(|((tz, f), c)| scan(tz, f, Some(c))),
        None => chunks.for_each(|(tz, f)| scan(tz, f, None)),
    }
}

/// Tiles whose window (the tile and `rho` ≤ 8 cells around it, zero boundary) holds cloud,
/// exactly: per tile row, the OR of the neighbouring tile rows' facing classes (the last `rho`
/// planes or rows of the tile row before, all of this one, the first of the one after), dilated
/// by `rho` cells along x, then one bit per 8-cell byte.
#[cfg(test)]
fn exact_window(faces: &[u64], td: Dims, wpr: usize, rho: usize, bits: &mut [u64]) {
    let tw = td.nx.div_ceil(64);
    for (tz, layer) in bits.chunks_exact_mut(tw * td.ny).enumerate() {
        exact_window_layer(faces, td, wpr, rho, tz, layer);
    }
}

/// [`exact_window`] for the tiles of layer `tz` (`out`: its `td.ny` rows of tile bits).
fn exact_window_layer(faces: &[u64], td: Dims, wpr: usize, rho: usize, tz: usize, out: &mut [u64]) {
    let tw = td.nx.div_ceil(64);
    out.fill(0);
    let (mut row, mut dil) = (vec![0u64; wpr], vec![0u64; wpr]);
    // Facing class of the neighbour at offset o: TAIL of the one before, HEAD of the one after.
    let class = |o: isize| [TAIL, ALL, HEAD][(o + 1) as usize];
    for ty in 0..td.ny {
        row.fill(0);
        for oz in -1isize..=1 {
            let qz = tz as isize + oz;
            if qz < 0 || qz >= td.nz as isize {
                continue;
            }
            for oy in -1isize..=1 {
                let qy = ty as isize + oy;
                if qy < 0 || qy >= td.ny as isize {
                    continue;
                }
                let c = class(oz) * 3 + class(oy);
                let base = (qz as usize * td.ny + qy as usize) * wpr;
                for (w, r) in row.iter_mut().enumerate() {
                    *r |= faces[(base + w) * 9 + c];
                }
            }
        }
        if row.iter().all(|&w| w == 0) {
            continue;
        }
        for w in 0..wpr {
            let (lo, cur, hi) =
                (if w > 0 { row[w - 1] } else { 0 }, row[w], row.get(w + 1).copied().unwrap_or(0));
            let mut v = cur;
            for s in 1..=rho {
                v |= (cur << s) | (lo >> (64 - s)) | (cur >> s) | (hi << (64 - s));
            }
            dil[w] = v;
        }
        let out = &mut out[ty * tw..][..tw];
        mark_tiles(out, &dil);
        // Cells dilated past the last tile belong to no tile.
        if td.nx % 64 != 0 {
            out[tw - 1] &= (1u64 << (td.nx % 64)) - 1;
        }
    }
}

/// OR of a per-tile bit set over a box of ±`reach` tiles per axis (wrapping if `periodic`),
/// axis by axis, in place (`tmp` is scratch).
fn dilate(bits: &mut [u64], tmp: &mut Vec<u64>, td: Dims, reach: [usize; 3], periodic: bool) {
    let tw = td.nx.div_ceil(64);
    let n = td.nx;
    // x: one tile per round, shifting across words; bits past the last tile stay clear.
    for row in bits.chunks_mut(tw) {
        for _ in 0..reach[0] {
            let first = row[0] & 1;
            let last = (row[(n - 1) / 64] >> ((n - 1) % 64)) & 1;
            let mut below = 0u64;
            for w in 0..tw {
                let cur = row[w];
                let above = if w + 1 < tw { row[w + 1] } else { 0 };
                row[w] = cur | (cur << 1) | (below >> 63) | (cur >> 1) | (above << 63);
                below = cur;
            }
            if n % 64 != 0 {
                row[tw - 1] &= (1u64 << (n % 64)) - 1;
            }
            if periodic {
                row[0] |= last;
                row[(n - 1) / 64] |= first << ((n - 1) % 64);
            }
        }
    }
    // y and z: OR of whole rows of tiles.
    tmp.resize(bits.len(), 0);
    for (axis, r) in [(1, reach[1]), (2, reach[2])] {
        if r == 0 {
            continue;
        }
        tmp.copy_from_slice(bits);
        let (len, stride) = if axis == 1 { (td.ny, tw) } else { (td.nz, tw * td.ny) };
        let r = r as isize;
        for (at, out) in bits.chunks_mut(tw).enumerate() {
            let (p, base) = ((at * tw / stride) % len, at * tw - ((at * tw / stride) % len) * stride);
            for o in -r..=r {
                let q = p as isize + o;
                let q = if periodic { q.rem_euclid(len as isize) } else { q };
                if q == p as isize || q < 0 || q >= len as isize {
                    continue;
                }
                let src = &tmp[base + q as usize * stride..][..tw];
                for (a, b) in out.iter_mut().zip(src) {
                    *a |= b;
                }
            }
        }
    }
}

/// Tile ranges (inclusive) covering cells `lo..=hi` on an axis of `n` cells.
fn tile_spans(lo: isize, hi: isize, n: usize, periodic: bool) -> Spans {
    let nt = n.div_ceil(TILE);
    let n = n as isize;
    let one = |a: usize, b: usize| Spans { n: 1, s: [(a, b), (0, 0)] };
    if periodic {
        if hi - lo + 1 >= n {
            return one(0, nt - 1);
        }
        let (a, b) = (lo.rem_euclid(n), hi.rem_euclid(n));
        if a <= b {
            one(a as usize / TILE, b as usize / TILE)
        } else {
            Spans { n: 2, s: [(0, b as usize / TILE), (a as usize / TILE, nt - 1)] }
        }
    } else {
        let (a, b) = (lo.max(0), hi.min(n - 1));
        one(a as usize / TILE, b as usize / TILE)
    }
}

/// Set in `out` (a row of tile bits) the tile of every 8-cell byte of `words` (a row of cell
/// words) that holds a set cell: word w covers tiles w·8 .. w·8 + 8.
fn mark_tiles(out: &mut [u64], words: &[u64]) {
    for (w, &word) in words.iter().enumerate() {
        if word == 0 {
            continue;
        }
        let mut m = 0u64;
        for b in 0..64 / TILE {
            m |= (((word >> (b * TILE)) & 0xff != 0) as u64) << b;
        }
        let t = w * (64 / TILE);
        out[t / 64] |= m << (t % 64);
    }
}

/// One or two (wrapped) inclusive tile ranges, without allocating (called per changed word).
#[derive(Debug, Clone, Copy)]
struct Spans {
    n: usize,
    s: [(usize, usize); 2],
}

impl std::ops::Deref for Spans {
    type Target = [(usize, usize)];
    fn deref(&self) -> &[(usize, usize)] {
        &self.s[..self.n]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    /// The exact window bits against a direct test: tile t is set iff a cloud cell lies
    /// within `rho` cells of it on every axis (zero boundary), for random shapes with partial
    /// tiles, and the copy of the words is exact.
    #[test]
    fn exact_windows_match_direct_test() {
        let mut r = SplitMix64::new(23);
        for case in 0..60 {
            let n =
                [1 + r.next_u64() % 300, 1 + r.next_u64() % 40, 1 + r.next_u64() % 30].map(|v| v as usize);
            let d = Dims::new(n[0], n[1], n[2], 4.0).unwrap();
            let td = brick_dims(d, TILE);
            let mut g = BitGrid::zeros(d);
            for _ in 0..1 + r.next_u64() % 8 {
                let c = [d.nx, d.ny, d.nz].map(|m| (r.next_u64() % m as u64) as usize);
                g.set(c[0], c[1], c[2], true);
            }
            let rho = 1 + (r.next_u64() % 8) as usize;
            let (mut faces, mut bits) = (Vec::new(), vec![!0u64; tile_words(td)]);
            let mut copy = vec![0; g.words().len()];
            source_faces(&g, td, rho, &mut faces, Some(&mut copy));
            assert_eq!(copy, g.words());
            exact_window(&faces, td, g.words_per_row(), rho, &mut bits);
            let span = |t: usize, m: usize| t * TILE - rho.min(t * TILE)..((t + 1) * TILE + rho).min(m);
            for tz in 0..td.nz {
                for ty in 0..td.ny {
                    for tx in 0..td.nx {
                        let want = span(tz, d.nz)
                            .any(|k| span(ty, d.ny).any(|j| span(tx, d.nx).any(|i| g.get(i, j, k))));
                        assert_eq!(
                            tile_bit(&bits, td, tx, ty, tz),
                            want,
                            "case {case} rho {rho} tile ({tx},{ty},{tz})"
                        );
                    }
                }
            }
            // No bits past the last tile of a row.
            let tw = td.nx.div_ceil(64);
            if td.nx % 64 != 0 {
                assert!(bits.chunks(tw).all(|row| row[tw - 1] >> (td.nx % 64) == 0), "case {case}");
            }
        }
    }

    /// A shared grid keeps its step's density through later updates (copy-on-write), an
    /// unshared one is updated in place, and both paths give the grid a rebuild gives.
    #[test]
    fn shared_grid_is_copy_on_write() {
        let d = Dims::new(40, 24, 20, 4.0).unwrap();
        let bbox = Bbox::new(glam::Vec3::ZERO, glam::Vec3::new(40.0, 24.0, 20.0)).unwrap();
        let kernel = KernelSpec::gaussian(2, 1.0, crate::Boundary::Zero).unwrap();
        let mut r = SplitMix64::new(5);
        let mut plane = BitGrid::zeros(d);
        let mut b = DensityBuilder::new(kernel.clone(), d, bbox, 8).unwrap();
        for step in 0..6 {
            for _ in 0..40 {
                let c = [d.nx, d.ny, d.nz].map(|m| (r.next_u64() % m as u64) as usize);
                plane.set(c[0], c[1], c[2], step % 3 != 2);
            }
            let held = b.shared_grid();
            let before = held.data.clone();
            let st = b.update(&Source::new(&plane)).unwrap();
            assert!(st.copied || st.tiles == 0, "step {step}: {st:?}");
            assert_eq!(held.data, before, "step {step}: a held grid changed under its holder");
            let fresh = crate::smooth(&kernel, &Source::new(&plane), bbox).unwrap();
            assert_eq!(b.grid().data, fresh.data, "step {step}");
            drop(held);
            let ptr = Arc::as_ptr(&b.shared_grid());
            plane.set(step, step, step, true);
            assert!(!b.update(&Source::new(&plane)).unwrap().copied, "step {step}");
            assert_eq!(Arc::as_ptr(&b.shared_grid()), ptr, "step {step}: an unshared grid was copied");
        }
    }

    /// The tile bit sets against a direct count: tile t is set iff a cloud cell lies in a tile
    /// within ±reach of t (wrapping if periodic).
    #[test]
    fn window_tiles_match_direct_dilation() {
        let mut r = SplitMix64::new(17);
        for case in 0..40 {
            let n =
                [1 + r.next_u64() % 700, 1 + r.next_u64() % 40, 1 + r.next_u64() % 30].map(|v| v as usize);
            let d = Dims::new(n[0], n[1], n[2], 4.0).unwrap();
            let td = brick_dims(d, TILE);
            let mut g = BitGrid::zeros(d);
            for _ in 0..1 + r.next_u64() % 6 {
                let c = [d.nx, d.ny, d.nz].map(|m| (r.next_u64() % m as u64) as usize);
                g.set(c[0], c[1], c[2], true);
            }
            let reach = [0, 1, 2, 3].map(|_| (r.next_u64() % 3) as usize);
            let reach = [reach[0], reach[1], reach[2]];
            let periodic = case % 2 == 1;
            let mut bits = vec![0; td.nx.div_ceil(64) * td.ny * td.nz];
            let mut copy = vec![0; g.words().len()];
            source_tiles(&g, td, &mut bits, Some(&mut copy));
            assert_eq!(copy, g.words());
            dilate(&mut bits, &mut Vec::new(), td, reach, periodic);
            let holds = |t: [usize; 3]| {
                (t[2] * TILE..((t[2] + 1) * TILE).min(d.nz)).any(|k| {
                    (t[1] * TILE..((t[1] + 1) * TILE).min(d.ny))
                        .any(|j| (t[0] * TILE..((t[0] + 1) * TILE).min(d.nx)).any(|i| g.get(i, j, k)))
                })
            };
            let near = |p: usize, q: usize, m: usize, reach: usize| {
                let dist = p.abs_diff(q);
                dist <= reach || (periodic && m - dist <= reach)
            };
            for tz in 0..td.nz {
                for ty in 0..td.ny {
                    for tx in 0..td.nx {
                        let want = (0..td.nz).any(|qz| {
                            near(tz, qz, td.nz, reach[2])
                                && (0..td.ny).any(|qy| {
                                    near(ty, qy, td.ny, reach[1])
                                        && (0..td.nx)
                                            .any(|qx| near(tx, qx, td.nx, reach[0]) && holds([qx, qy, qz]))
                                })
                        });
                        assert_eq!(
                            tile_bit(&bits, td, tx, ty, tz),
                            want,
                            "case {case} tile ({tx},{ty},{tz})"
                        );
                    }
                }
            }
        }
    }
}
