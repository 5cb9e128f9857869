//! The six-direction (axis) sky quadrature, computed brick by brick.
//!
//! Along a grid axis a cell's ray toward the sky runs through cell centres, so its optical
//! depth needs no resampling: τ(k) = σ_t·h·(ρ_k/2 + Σ_{m>k} ρ_m) — the trapezoid between
//! centres plus the clamped (constant) outer half cell, which is what the plane sweep computes
//! for an axis direction, up to rounding. Empty bricks hold no density (the occupancy is a
//! dilated majorant), so the sum entering a brick through each of its six faces is the sum of
//! the column sums of the occupied bricks in its line. Each occupied brick is then finished in
//! cache: the six transmittances by running products (one exponential per cell and axis — one in
//! all for cubic cells — plus one per face line), and the sky with its first moment written
//! once. Cost O(occupied cells) — no work at all in empty space — and every
//! brick is independent, so the result does not depend on the thread count.
//!
//! With 4³ bricks (the scene pipeline's) the SIMD builds run the bricks of a brick layer 16 at
//! a time, one per lane (`Kernel::layer_group`): the per-brick loops are only 4 wide there.
//! Each cell sees the same operations in the same order as in the per-brick kernel, so the
//! same bits (tested against it).

use super::sweep::{flush, transmittance};
use nimbus_density::{DensityGrid, Occupancy};
use rayon::prelude::*;

const NONE: u32 = u32::MAX;

/// Bricks per group of the brick-group kernel (one per lane of an AVX-512 register).
const G: usize = 16;

/// A brick edge: a compile-time constant for the common sizes (fixed-length, fully vectorised
/// loops), or a run-time value for any other.
trait Edge: Copy + Send + Sync {
    fn get(self) -> usize;
}

#[derive(Clone, Copy)]
struct Fixed<const B: usize>;

impl<const B: usize> Edge for Fixed<B> {
    #[inline(always)]
    fn get(self) -> usize {
        B
    }
}

#[derive(Clone, Copy)]
struct Any(usize);

impl Edge for Any {
    #[inline(always)]
    fn get(self) -> usize {
        self.0
    }
}

/// Fill `sky` with the average of e^(−κτ) over the six axis directions (weights 1/6) on the cells
/// of occupied bricks, and with `dir` the first moment 3·Σ w·T·ω' scaled so sky − ḡ·|dir| ≥ 0
/// (`g_abs` = |ḡ|). Cells of empty bricks are not written.
pub fn axis_sky(
    grid: &DensityGrid,
    occ: &Occupancy,
    sigma_t: f32,
    kappa: f32,
    g_abs: f32,
    sky: &mut [f32],
    dir: Option<[&mut [f32]; 3]>,
) {
    axis_sky_part(grid, occ, sigma_t, kappa, 1.0 / 6.0, Some(g_abs), sky, dir)
}

/// The axis part of a larger quadrature: `sky` = w·Σ T and `dir` = 3·w·Σ T·ω' over the six
/// axis directions, each of weight `w`, on the cells of occupied bricks (overwritten), scaled
/// so sky − ḡ·|dir| ≥ 0 only with `clamp` = Some(|ḡ|) (otherwise the caller adds the other
/// directions and scales at the end).
#[allow(clippy::too_many_arguments)]
pub fn axis_sky_part(
    grid: &DensityGrid,
    occ: &Occupancy,
    sigma_t: f32,
    kappa: f32,
    weight: f32,
    clamp: Option<f32>,
    sky: &mut [f32],
    dir: Option<[&mut [f32]; 3]>,
) {
    axis_sky_with(grid, occ, [sigma_t, kappa, weight], clamp, Group::Auto, sky, dir)
}

/// Which kernel runs 4³ bricks (every other brick size runs the per-brick kernel).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Group {
    /// The brick-group kernel ([`Kernel::layer_group`]) in the AVX-512 and AVX2 builds, the
    /// per-brick kernel in the portable one (where the group kernel's lane-at-a-time moves
    /// cost more than it gains).
    Auto,
    /// The per-brick kernel (the reference the group kernel must equal bit for bit).
    #[cfg(test)]
    Never,
    /// The group kernel with these transposes (tests: the CPU must have the features).
    #[cfg(test)]
    Force(Wide),
}

/// [`axis_sky_part`] with the parameters σ_t, κ, w in `p`, 4³ bricks through the kernel `group`
/// selects.
fn axis_sky_with(
    grid: &DensityGrid,
    occ: &Occupancy,
    p: [f32; 3],
    clamp: Option<f32>,
    group: Group,
    sky: &mut [f32],
    dir: Option<[&mut [f32]; 3]>,
) {
    let [sigma_t, kappa, weight] = p;
    let d = grid.dims;
    assert_eq!(sky.len(), d.cells(), "sky output of the wrong size");
    let h = grid.bbox.cell_size(d).to_array();
    let b = occ.brick.max(1);
    let mut k = Kernel {
        grid,
        occ,
        slots: Vec::new(),
        list: Vec::new(),
        faces: Vec::new(),
        scale: std::array::from_fn(|a| sigma_t * kappa * h[a]),
        weight,
        clamp,
        group,
    };
    match b {
        4 => k.run(Fixed::<4>, sky, dir),
        8 => k.run(Fixed::<8>, sky, dir),
        16 => k.run(Fixed::<16>, sky, dir),
        _ => k.run(Any(b), sky, dir),
    }
}

struct Kernel<'a> {
    grid: &'a DensityGrid,
    occ: &'a Occupancy,
    /// Slot of every brick in `list` (NONE: empty).
    slots: Vec<u32>,
    /// Occupied bricks (flat brick index).
    list: Vec<usize>,
    /// Per slot, 9 faces of b² values: column sums along x, y, z (transverse index (k, j),
    /// (k, i), (j, i)), then the sums entering from the low and high side of x, y, z.
    faces: Vec<f32>,
    /// σ_t·κ·h per axis.
    scale: [f32; 3],
    /// Quadrature weight of each axis direction.
    weight: f32,
    /// |ḡ| for the final scaling of the moment, or None (the caller scales).
    clamp: Option<f32>,
    /// Which kernel runs 4³ bricks.
    group: Group,
}

type Outs<'s> = [Option<&'s mut [f32]>; 3];

impl Kernel<'_> {
    fn run<E: Edge>(&mut self, e: E, sky: &mut [f32], dir: Option<[&mut [f32]; 3]>) {
        let bd = self.occ.bdims;
        self.slots = vec![NONE; bd.cells()];
        for (i, m) in self.occ.max.iter().enumerate() {
            if *m > 0.0 {
                self.slots[i] = self.list.len() as u32;
                self.list.push(i);
            }
        }
        if self.list.is_empty() {
            return;
        }
        let b = e.get();
        let bb = b * b;
        // Column sums of every occupied brick, reading the grid in memory order (whole rows of
        // a layer of bricks; brick-by-brick access was latency- and TLB-bound). Slots are
        // numbered in brick order, so each layer's slots are one range of `faces`.
        let mut faces = take_faces(self.list.len() * 9 * bb);
        let mut layers: Vec<(usize, &mut [f32])> = Vec::with_capacity(bd.nz);
        let mut rest = faces.as_mut_slice();
        let per_layer = bd.nx * bd.ny;
        for bk in 0..bd.nz {
            let first = self.list.partition_point(|&i| i < bk * per_layer);
            let end = self.list.partition_point(|&i| i < (bk + 1) * per_layer);
            let (mine, tail) = rest.split_at_mut((end - first) * 9 * bb);
            rest = tail;
            layers.push((first, mine));
        }
        layers.into_par_iter().enumerate().for_each(|(bk, (first, f))| {
            #[cfg(target_arch = "x86_64")]
            if super::sweep::use_avx2() {
                // SAFETY: the CPU has AVX2; sums in the same order as the portable build.
                return unsafe { self.layer_sums_avx2(e, bk, first, f) };
            }
            self.layer_sums(e, bk, first, f)
        });
        self.entries(bb, &mut faces);
        self.faces = faces;

        // Each layer of bricks along z is one task: disjoint output slabs.
        let d = self.grid.dims;
        let layer = b * d.nx * d.ny;
        let directional = dir.is_some();
        let [dx, dy, dz] = match dir {
            Some(o) => o.map(Some),
            None => [None, None, None],
        };
        fn split(o: Option<&mut [f32]>, layer: usize, layers: usize) -> Vec<Option<&mut [f32]>> {
            match o {
                Some(s) => s.chunks_mut(layer).map(Some).collect(),
                None => (0..layers).map(|_| None).collect(),
            }
        }
        let (lx, ly, lz) = (split(dx, layer, bd.nz), split(dy, layer, bd.nz), split(dz, layer, bd.nz));
        let tasks: Vec<(usize, &mut [f32], Outs)> = sky
            .chunks_mut(layer)
            .zip(lx.into_iter().zip(ly).zip(lz))
            .enumerate()
            .map(|(bk, (s, ((x, y), z)))| (bk, s, [x, y, z]))
            .collect();
        let this = &*self;
        // The group kernel and its transposes, or None (per brick).
        let wide = match self.group {
            _ if b != 4 => None,
            Group::Auto if super::sweep::use_avx512() => Some(Wide::Avx512),
            Group::Auto if super::sweep::use_avx2() => Some(Wide::Avx2),
            Group::Auto => None,
            #[cfg(test)]
            Group::Never => None,
            #[cfg(test)]
            Group::Force(w) => Some(w),
        };
        tasks.into_par_iter().for_each(|(bk, s_out, mut d_out)| {
            match wide {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `use_avx512` (or a test that checked the CPU) chose this: the CPU has
                // AVX-512F. No FMA, so the same bits as the other builds.
                Some(Wide::Avx512) => {
                    return unsafe { this.layer_group_avx512(e, bk, s_out, &mut d_out, directional) }
                }
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above, the CPU has AVX2.
                Some(Wide::Avx2) => {
                    return unsafe { this.layer_group_avx2(e, bk, s_out, &mut d_out, directional) }
                }
                Some(_) => return this.layer_group(e, bk, s_out, &mut d_out, directional),
                None => {}
            }
            #[cfg(target_arch = "x86_64")]
            if super::sweep::use_avx2() {
                // SAFETY: the CPU has AVX2. No FMA is enabled, so results are bit-identical to
                // the portable path.
                return unsafe { this.layer_avx2(e, bk, s_out, &mut d_out, directional) };
            }
            this.layer(e, bk, s_out, &mut d_out, directional)
        });
        *FACES.lock().unwrap_or_else(|e| e.into_inner()) = std::mem::take(&mut self.faces);
    }

    /// Column sums (faces 0–2) of the occupied bricks of layer `bk`, whose slots start at
    /// `first` (`f` holds their faces).
    #[inline(always)]
    fn layer_sums<E: Edge>(&self, e: E, bk: usize, first: usize, f: &mut [f32]) {
        let (b, bd, d) = (e.get(), self.occ.bdims, self.grid.dims);
        let bb = b * b;
        let n = d.as_array();
        let ez = b.min(n[2] - bk * b);
        let pf = super::sweep::prefetch_worth(d.cells());
        // The buffer is reused: its column sums start from zero here (the entry faces are all
        // overwritten by `entries`).
        for slot in f.chunks_mut(9 * bb) {
            slot[..3 * bb].fill(0.0);
        }
        let mut row_bricks: Vec<(usize, u32)> = Vec::with_capacity(bd.nx);
        for bj in 0..bd.ny {
            // The occupied bricks of this brick row and their slots, looked up once (not per
            // grid row).
            row_bricks.clear();
            row_bricks.extend(
                (0..bd.nx).map(|bi| (bi, self.slots[bd.index(bi, bj, bk)])).filter(|&(_, s)| s != NONE),
            );
            if row_bricks.is_empty() {
                continue;
            }
            let ey = b.min(n[1] - bj * b);
            for kk in 0..ez {
                for jj in 0..ey {
                    let row = d.index(0, bj * b + jj, bk * b + kk);
                    // The same row one z slice on: prefetched a brick row (b grid rows) ahead, once
                    // over the row's occupied bricks (per brick, small bricks prefetched each
                    // line several times).
                    if kk + 1 < ez && pf {
                        let a = row + d.nx * d.ny;
                        let (lo, hi) = (row_bricks[0].0, row_bricks[row_bricks.len() - 1].0);
                        super::sweep::prefetch(&self.grid.data, a + lo * b, a + ((hi + 1) * b).min(n[0]));
                    }
                    for &(bi, slot) in &row_bricks {
                        let ex = b.min(n[0] - bi * b);
                        let fs = &mut f[(slot as usize - first) * 9 * bb..][..3 * bb];
                        let seg = &self.grid.data[row + bi * b..row + bi * b + ex];
                        let (cx, rest) = fs.split_at_mut(bb);
                        let (cy, cz) = rest.split_at_mut(bb);
                        cx[kk * b + jj] = seg.iter().sum();
                        add_row(e, &mut cy[kk * b..], seg);
                        add_row(e, &mut cz[jj * b..], seg);
                    }
                }
            }
        }
    }

    /// Sums entering each occupied brick from either side of each axis: running sums of the
    /// column sums along every line of bricks, in brick order. The occupied bricks are visited
    /// in flat order (x fastest) for the low sides and in reverse for the high sides — along
    /// every line that is brick order — with one running sum per line: no lookups of empty
    /// bricks, and the face buffer read and written in slot order. The two sides run in
    /// parallel (they write different faces); each line's sum runs in the same order whatever
    /// the thread count.
    fn entries(&self, bb: usize, faces: &mut [f32]) {
        let bd = self.occ.bdims;
        let shared = super::sweep::Shared::new(faces);
        let pass = |side: usize| {
            // Running sums of the current x line, of the y lines of the current layer, and of
            // every z line.
            let mut run_x = vec![0.0f32; bb];
            let mut run_y = vec![0.0f32; bd.nx * bb];
            let mut run_z = vec![0.0f32; bd.nx * bd.ny * bb];
            let (mut row, mut layer) = (usize::MAX, usize::MAX);
            let n = self.list.len();
            for k in 0..n {
                let slot = if side == 0 { k } else { n - 1 - k };
                let i = self.list[slot];
                let (bi, r) = (i % bd.nx, i / bd.nx);
                let bk = r / bd.ny;
                if r != row {
                    run_x.fill(0.0);
                    row = r;
                }
                if bk != layer {
                    run_y.fill(0.0);
                    layer = bk;
                }
                let zl = i % (bd.nx * bd.ny);
                let runs: [&mut [f32]; 3] =
                    [&mut run_x, &mut run_y[bi * bb..(bi + 1) * bb], &mut run_z[zl * bb..(zl + 1) * bb]];
                let at = slot * 9 * bb;
                for (a, run) in runs.into_iter().enumerate() {
                    // SAFETY: this pass alone writes side `side`'s entry faces; the column sums
                    // are read-only here.
                    let (cols, entry) = unsafe {
                        (shared.slice_ro(at + a * bb, bb), shared.slice(at + (3 + 2 * a + side) * bb, bb))
                    };
                    // One loop (a separate copy was a `memcpy` call per face).
                    for ((e, r), c) in entry.iter_mut().zip(run.iter_mut()).zip(cols) {
                        *e = *r;
                        *r += c;
                    }
                }
            }
        };
        rayon::join(|| pass(0), || pass(1));
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn layer_sums_avx2<E: Edge>(&self, e: E, bk: usize, first: usize, f: &mut [f32]) {
        self.layer_sums(e, bk, first, f)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn layer_avx2<E: Edge>(&self, e: E, bk: usize, s_out: &mut [f32], d_out: &mut Outs, dir: bool) {
        self.layer(e, bk, s_out, d_out, dir)
    }

    /// Every occupied brick of brick layer `bk`: six τ fields, their exponentials, the sky and
    /// its moment, written into this layer's output slabs. Works a row of bricks at a time so
    /// the grid is read and the outputs written in whole rows (memory order).
    #[inline(always)]
    fn layer<E: Edge>(&self, e: E, bk: usize, s_out: &mut [f32], d_out: &mut Outs, directional: bool) {
        let (b, bd, d) = (e.get(), self.occ.bdims, self.grid.dims);
        let (bb, cube) = (b * b, b * b * b);
        let n = d.as_array();
        let mut rho = vec![0.0f32; bd.nx * cube];
        let mut t = vec![0.0f32; 6 * cube];
        let mut acc = vec![0.0f32; bb];
        let mut half = vec![0.0f32; 6 * cube];
        let mut row_bricks = Vec::with_capacity(bd.nx);
        let ez = b.min(n[2] - bk * b);
        // Prefetch the next z slice's density rows and the next brick's output lines (large
        // grids only, as the sweep).
        let pf = super::sweep::prefetch_worth(d.cells());
        for bj in 0..bd.ny {
            row_bricks.clear();
            row_bricks.extend((0..bd.nx).filter(|&bi| self.slots[bd.index(bi, bj, bk)] != NONE));
            if row_bricks.is_empty() {
                continue;
            }
            let ey = b.min(n[1] - bj * b);
            let ext = |bi: usize| b.min(n[0] - bi * b);
            // Density of the row's occupied bricks, zero beyond the grid.
            for &bi in &row_bricks {
                if ext(bi) < b || ey < b || ez < b {
                    rho[bi * cube..(bi + 1) * cube].fill(0.0);
                }
            }
            for kk in 0..ez {
                for jj in 0..ey {
                    let row = d.index(0, bj * b + jj, bk * b + kk);
                    // As in `layer_sums`: the next z slice's row, once over the occupied bricks.
                    if kk + 1 < ez && pf {
                        let a = row + d.nx * d.ny;
                        let (lo, hi) = (row_bricks[0], row_bricks[row_bricks.len() - 1]);
                        super::sweep::prefetch(&self.grid.data, a + lo * b, a + hi * b + ext(hi));
                    }
                    for &bi in &row_bricks {
                        let x = bi * cube + (kk * b + jj) * b;
                        copy_row(e, &mut rho[x..], &self.grid.data[row + bi * b..], ext(bi));
                    }
                }
            }
            for (r, &bi) in row_bricks.iter().enumerate() {
                // Fetch the output lines the next brick writes while this one is computed
                // (its scattered 32-byte row stores into four volumes missed one line at a
                // time): one z slice of them (4·b lines) at each of b points of the brick's
                // work, not all 4·b² at once — a burst that filled the line-fill buffers and
                // stalled the core until most of it had issued.
                let next = row_bricks.get(r + 1).filter(|_| pf);
                let (s_ro, d_ro) = (&*s_out, &*d_out);
                let mut tick = |kk: usize| {
                    if let Some(&nb) = next.filter(|_| kk < ez) {
                        for jj in 0..ey {
                            let at = d.index(0, bj * b + jj, kk) + nb * b;
                            prefetch_w(s_ro, at);
                            for o in d_ro.iter().flatten() {
                                prefetch_w(o, at);
                            }
                        }
                    }
                };
                let slot = self.slots[bd.index(bi, bj, bk)] as usize;
                let faces = &self.faces[slot * 9 * bb..(slot + 1) * 9 * bb];
                let r_b = &rho[bi * cube..(bi + 1) * cube];
                let ticks = self.brick(e, r_b, faces, &mut t, &mut acc, &mut half, &mut tick);
                for kk in ticks..ez {
                    tick(kk);
                }
                combine(&mut t, cube, self.weight, self.clamp, directional);
                // Straight into the outputs, a brick row at a time (indices inside this layer's
                // slab, which starts at z = bk·b).
                for kk in 0..ez {
                    for jj in 0..ey {
                        let x = (kk * b + jj) * b;
                        let row = d.index(0, bj * b + jj, kk) + bi * b;
                        copy_row(e, &mut s_out[row..], &t[x..], ext(bi));
                        for (ch, o) in d_out.iter_mut().enumerate() {
                            if let Some(o) = o {
                                copy_row(e, &mut o[row..], &t[(ch + 1) * cube + x..], ext(bi));
                            }
                        }
                    }
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn layer_group_avx512<E: Edge>(
        &self,
        e: E,
        bk: usize,
        s_out: &mut [f32],
        d_out: &mut Outs,
        dir: bool,
    ) {
        self.layer_group_with(e, bk, s_out, d_out, dir, Wide::Avx512)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn layer_group_avx2<E: Edge>(
        &self,
        e: E,
        bk: usize,
        s_out: &mut [f32],
        d_out: &mut Outs,
        dir: bool,
    ) {
        self.layer_group_with(e, bk, s_out, d_out, dir, Wide::Avx2)
    }

    /// The occupied bricks of brick layer `bk` as [`layer`](Self::layer) computes them, but
    /// [`G`] bricks at a time, one per SIMD lane: the group's buffers hold, for every cell
    /// position of a brick, the G bricks' values side by side (`[f32; G]`), so every running
    /// product, exponential and the combination run G wide whatever the brick size (at 4³ the
    /// per-brick loops are 4 wide). The bricks of a group are consecutive occupied bricks of the
    /// layer in brick order (any of them: lanes are independent), the last group padded with
    /// empty lanes that are not written. Each cell sees the same operations in the same order
    /// as in [`brick`](Self::brick) and [`combine`], so the same bits.
    #[inline(always)]
    fn layer_group<E: Edge>(&self, e: E, bk: usize, s_out: &mut [f32], d_out: &mut Outs, directional: bool) {
        self.layer_group_with(e, bk, s_out, d_out, directional, Wide::No)
    }

    /// [`layer_group`](Self::layer_group); with `wide` (from the AVX-512 and AVX2 builds) groups
    /// of whole 4³ bricks move their density, entry faces and outputs by in-register transposes
    /// ([`rows_in`], [`rows_out`]) instead of one lane at a time.
    #[inline(always)]
    fn layer_group_with<E: Edge>(
        &self,
        e: E,
        bk: usize,
        s_out: &mut [f32],
        d_out: &mut Outs,
        directional: bool,
        wide: Wide,
    ) {
        let (b, bd, d) = (e.get(), self.occ.bdims, self.grid.dims);
        let (bb, cube) = (b * b, b * b * b);
        let n = d.as_array();
        let per_layer = bd.nx * bd.ny;
        let first = self.list.partition_point(|&i| i < bk * per_layer);
        let end = self.list.partition_point(|&i| i < (bk + 1) * per_layer);
        if first == end {
            return;
        }
        let ez = b.min(n[2] - bk * b);
        let z0 = bk * b;
        let s_out_len = s_out.len();
        let pf = super::sweep::prefetch_worth(d.cells());
        let mut rho = vec![[0.0f32; G]; cube];
        let mut t = vec![[0.0f32; G]; 6 * cube];
        let mut half = vec![[0.0f32; G]; 6 * cube];
        // The six entry faces (x low, x high, y low, …) of the group's bricks.
        let mut ent = vec![[0.0f32; G]; 6 * bb];
        let mut acc = vec![[0.0f32; G]; bb];
        for group in (first..end).collect::<Vec<_>>().chunks(G) {
            // Where each lane's brick is: its slot, origin (x, y) and extent.
            let lanes: Vec<(usize, usize, usize, usize, usize)> = group
                .iter()
                .map(|&slot| {
                    let i = self.list[slot];
                    let (bi, bj) = (i % bd.nx, (i / bd.nx) % bd.ny);
                    (slot, bi * b, bj * b, b.min(n[0] - bi * b), b.min(n[1] - bj * b))
                })
                .collect();
            // A group of whole 4³ bricks (every brick at 256³): the wide path, with the lanes
            // of a short group reading zeros and writing to a scratch row.
            let whole = wide != Wide::No && b == 4 && ez == b && lanes.iter().all(|l| l.3 == b && l.4 == b);
            let nl = lanes.len();
            #[cfg(target_arch = "x86_64")]
            if whole {
                // SAFETY: only the AVX-512 and AVX2 builds pass `wide`; every brick is whole, so each
                // 4-value row read (density, faces) and written (outputs) lies inside its slice
                // (checked once per brick below); padding lanes read `zeros` and write `scratch`.
                unsafe {
                    let data = &self.grid.data;
                    let zeros = [0.0f32; 4];
                    let mut scratch = [0.0f32; 4];
                    let (zp, sp) = (zeros.as_ptr(), scratch.as_mut_ptr());
                    // Per lane: the brick's first density cell, first output cell (in the
                    // slab), first entry face value; padding lanes repeat the last brick's.
                    let (mut origin, mut out_origin, mut at) = ([0usize; G], [0usize; G], [0usize; G]);
                    for l in 0..G {
                        let (slot, x0, y0, _, _) = lanes[l.min(nl - 1)];
                        origin[l] = d.index(x0, y0, z0);
                        out_origin[l] = d.index(x0, y0, 0);
                        at[l] = slot * 9 * bb + 3 * bb;
                    }
                    for l in 0..nl {
                        assert!(origin[l] + 3 * (d.nx * d.ny + d.nx) + 4 <= data.len());
                        assert!(out_origin[l] + 3 * (d.nx * d.ny + d.nx) + 4 <= s_out.len());
                    }
                    for kk in 0..4 {
                        for jj in 0..4 {
                            let off = kk * d.nx * d.ny + jj * d.nx;
                            let mut src = [zp; G];
                            for l in 0..nl {
                                src[l] = data.as_ptr().add(origin[l] + off);
                            }
                            let x = (kk * 4 + jj) * 4;
                            rows_in(wide, &src, &mut rho[x..x + 4]);
                        }
                    }
                    assert!(at.iter().all(|&a| a + 6 * bb <= self.faces.len()));
                    for r in 0..6 * bb / 4 {
                        let mut src = [zp; G];
                        for l in 0..nl {
                            src[l] = self.faces.as_ptr().add(at[l] + 4 * r);
                        }
                        rows_in(wide, &src, &mut ent[4 * r..4 * r + 4]);
                    }
                    // The next group's density and entry faces, fetched while this one is
                    // computed (large grids only): its slots follow this group's, its loads
                    // were the kernel's hot spot.
                    if pf {
                        let mut last = usize::MAX;
                        for slot in group[0] + G..(group[0] + 2 * G).min(end) {
                            for f in (3 * bb..9 * bb).step_by(16) {
                                prefetch_w(&self.faces, slot * 9 * bb + f);
                            }
                            let i = self.list[slot];
                            let o = d.index((i % bd.nx) * b, ((i / bd.nx) % bd.ny) * b, z0);
                            // Neighbours along x share their rows' lines.
                            if last != usize::MAX && o / 16 == last / 16 {
                                continue;
                            }
                            last = o;
                            for kk in 0..b {
                                for jj in 0..b {
                                    prefetch_w(data, o + kk * d.nx * d.ny + jj * d.nx);
                                }
                            }
                        }
                    }
                    self.brick_group(e, &rho, &ent, &mut t, &mut acc, &mut half);
                    combine(t.as_flattened_mut(), cube * G, self.weight, self.clamp, directional);
                    let chans = if directional { 4 } else { 1 };
                    for ch in 0..chans {
                        let o: &mut [f32] = if ch == 0 {
                            &mut *s_out
                        } else {
                            match d_out[ch - 1].as_deref_mut() {
                                Some(o) => o,
                                None => continue,
                            }
                        };
                        assert!(o.len() == s_out_len);
                        for kk in 0..4 {
                            for jj in 0..4 {
                                let off = kk * d.nx * d.ny + jj * d.nx;
                                let mut dst = [sp; G];
                                for l in 0..nl {
                                    dst[l] = o.as_mut_ptr().add(out_origin[l] + off);
                                }
                                let x = ch * cube + (kk * 4 + jj) * 4;
                                rows_out(wide, &t[x..x + 4], &dst);
                            }
                        }
                    }
                }
                continue;
            }
            if lanes.len() < G {
                // Padding lanes: no density, entry faces 0 (finite values, never written).
                for v in rho.iter_mut().chain(ent.iter_mut()) {
                    v[lanes.len()..].fill(0.0);
                }
            }
            for (l, &(slot, x0, y0, ex, ey)) in lanes.iter().enumerate() {
                if ex < b || ey < b || ez < b {
                    for v in rho.iter_mut() {
                        v[l] = 0.0;
                    }
                }
                for kk in 0..ez {
                    for jj in 0..ey {
                        let row = d.index(x0, y0 + jj, z0 + kk);
                        let src = &self.grid.data[row..row + ex];
                        let dst = &mut rho[(kk * b + jj) * b..];
                        for (v, &r) in dst.iter_mut().zip(src) {
                            v[l] = r;
                        }
                    }
                }
                let faces = &self.faces[slot * 9 * bb + 3 * bb..(slot + 1) * 9 * bb];
                for (v, &f) in ent.iter_mut().zip(faces) {
                    v[l] = f;
                }
            }
            self.brick_group(e, &rho, &ent, &mut t, &mut acc, &mut half);
            combine(t.as_flattened_mut(), cube * G, self.weight, self.clamp, directional);
            // Each lane's brick into the outputs (indices inside this layer's slab).
            for (l, &(_, x0, y0, ex, ey)) in lanes.iter().enumerate() {
                for kk in 0..ez {
                    for jj in 0..ey {
                        let x = (kk * b + jj) * b;
                        let row = d.index(x0, y0 + jj, kk);
                        for (o, v) in s_out[row..row + ex].iter_mut().zip(&t[x..]) {
                            *o = v[l];
                        }
                        for (ch, o) in d_out.iter_mut().enumerate() {
                            if let Some(o) = o {
                                let src = &t[(ch + 1) * cube + x..];
                                for (o, v) in o[row..row + ex].iter_mut().zip(src) {
                                    *o = v[l];
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// [`brick`](Self::brick) for a group of [`G`] bricks, one per lane: density `rho` and the
    /// six entry faces `ent` in, the six transmittance blocks into `t`.
    #[inline(always)]
    fn brick_group<E: Edge>(
        &self,
        e: E,
        rho: &[[f32; G]],
        ent: &[[f32; G]],
        t: &mut [[f32; G]],
        acc: &mut [[f32; G]],
        half: &mut [[f32; G]],
    ) {
        let b = e.get();
        let (bb, cube) = (b * b, b * b * b);
        let sc = self.scale;
        let same = sc[0] == sc[1] && sc[1] == sc[2];
        let (rho_f, half_f) = (rho.as_flattened(), half.as_flattened_mut());
        let cg = cube * G;
        for a in 0..if same { 1 } else { 3 } {
            let h = &mut half_f[2 * a * cg..(2 * a + 1) * cg];
            for (h, &r) in h.iter_mut().zip(rho_f) {
                *h = tiny(transmittance(sc[a] * 0.5 * r));
            }
        }
        let half = &*half;
        let hs = |a: usize| {
            let a = if same { 0 } else { a };
            &half[2 * a * cube..(2 * a + 1) * cube]
        };
        let entry = |acc: &mut [[f32; G]], f: usize, s: f32| {
            for (p, &f) in acc.as_flattened_mut().iter_mut().zip(ent[f * bb..(f + 1) * bb].as_flattened()) {
                *p = tiny(transmittance(s * f.min(1e30)));
            }
        };
        for side in 0..2 {
            let order = |step: usize| if side == 1 { b - 1 - step } else { step };
            // x: along each row; the b rows of a z slice step together.
            let h = hs(0);
            entry(acc, side, sc[0]);
            let out = &mut t[side * cube..(side + 1) * cube];
            for kk in 0..b {
                let pr = &mut acc[kk * b..(kk + 1) * b];
                let base = kk * bb;
                let (hs_, o) = (&h[base..base + bb], &mut out[base..base + bb]);
                for step in 0..b {
                    let ii = order(step);
                    for (jj, p) in pr.iter_mut().enumerate() {
                        let x = jj * b + ii;
                        axis_row_sq(&hs_[x], p, &mut o[x]);
                    }
                }
            }
            // y: per z slice, one running row over x (b·G lanes).
            let h = hs(1);
            entry(acc, 2 + side, sc[1]);
            let out = &mut t[(2 + side) * cube..(3 + side) * cube];
            for kk in 0..b {
                let ac = acc[kk * b..(kk + 1) * b].as_flattened_mut();
                for step in 0..b {
                    let x = (kk * b + order(step)) * b;
                    let r = x..x + b;
                    axis_row_sq(h[r.clone()].as_flattened(), ac, out[r].as_flattened_mut());
                }
            }
            // z: one running plane over (x, y) (b²·G lanes).
            let h = hs(2);
            entry(acc, 4 + side, sc[2]);
            let out = &mut t[(4 + side) * cube..(5 + side) * cube];
            let ac = acc.as_flattened_mut();
            for step in 0..b {
                let x = order(step) * bb;
                let r = x..x + bb;
                axis_row_sq(h[r.clone()].as_flattened(), ac, out[r].as_flattened_mut());
            }
        }
    }

    /// Transmittances of one brick (density `rho`, a full b³ cube) toward the low (side 0) and
    /// high (side 1) end of each axis, into six blocks of `t`, as products: with
    /// h = e^(−s·ρ/2) per cell and P = e^(−s·S) entering the brick (S the face's density sum),
    /// T(k) = P(k)·h(k) and P(k+1) = P(k)·h(k)² — one exponential per cell and axis (one in
    /// all for cubic cells) instead of one per direction, and chains of at most b products.
    /// Values below [`TINY`] are zero, so no product is ever denormal. Zero padding beyond the
    /// grid multiplies by 1. `tick(i)` is called for i = 0, 1, … at points spread over the work
    /// (for prefetches); returns how many times.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn brick<E: Edge>(
        &self,
        e: E,
        rho: &[f32],
        faces: &[f32],
        t: &mut [f32],
        acc: &mut [f32],
        half: &mut [f32],
        tick: &mut impl FnMut(usize),
    ) -> usize {
        let mut ticks = 0;
        let mut tick = || {
            tick(ticks);
            ticks += 1;
        };
        tick();
        let b = e.get();
        let (bb, cube) = (b * b, b * b * b);
        let face = |f: usize| &faces[f * bb..(f + 1) * bb];
        let sc = self.scale;
        let same = sc[0] == sc[1] && sc[1] == sc[2];
        for a in 0..if same { 1 } else { 3 } {
            tick();
            let h = &mut half[2 * a * cube..(2 * a + 1) * cube];
            for (h, &r) in h.iter_mut().zip(rho) {
                *h = tiny(transmittance(sc[a] * 0.5 * r));
            }
            let (h, hh) = half[2 * a * cube..(2 * a + 2) * cube].split_at_mut(cube);
            for (q, &h) in hh.iter_mut().zip(h.iter()) {
                *q = h * h;
            }
        }
        let hs = |a: usize| {
            let a = if same { 0 } else { a };
            (&half[2 * a * cube..(2 * a + 1) * cube], &half[(2 * a + 1) * cube..(2 * a + 2) * cube])
        };
        let entry = |acc: &mut [f32], f: &[f32], s: f32| {
            for (p, &f) in acc.iter_mut().zip(f) {
                *p = tiny(transmittance(s * f.min(1e30)));
            }
        };
        for side in 0..2 {
            let order = |step: usize| if side == 1 { b - 1 - step } else { step };
            // x: along each row.
            tick();
            let (h, hh) = hs(0);
            entry(acc, face(3 + side), sc[0]);
            let out = &mut t[side * cube..(side + 1) * cube];
            // The b rows of a z slice step together: b independent product chains in flight
            // (one chain per row at a time was latency-bound).
            for kk in 0..b {
                let pr = &mut acc[kk * b..(kk + 1) * b];
                let base = kk * bb;
                let (hs_, hhs, o) = (&h[base..base + bb], &hh[base..base + bb], &mut out[base..base + bb]);
                for step in 0..b {
                    let ii = order(step);
                    for (jj, p) in pr.iter_mut().enumerate() {
                        let x = jj * b + ii;
                        o[x] = *p * hs_[x];
                        *p = tiny(*p * hhs[x]);
                    }
                }
            }
            // y: per z slice, one running row over x.
            tick();
            let (h, hh) = hs(1);
            entry(acc, face(5 + side), sc[1]);
            let out = &mut t[(2 + side) * cube..(3 + side) * cube];
            for kk in 0..b {
                let ac = &mut acc[kk * b..(kk + 1) * b];
                for step in 0..b {
                    let x = (kk * b + order(step)) * b;
                    axis_row(&h[x..x + b], &hh[x..x + b], ac, &mut out[x..x + b]);
                }
            }
            // z: one running plane over (x, y).
            tick();
            let (h, hh) = hs(2);
            entry(acc, face(7 + side), sc[2]);
            let out = &mut t[(4 + side) * cube..(5 + side) * cube];
            for step in 0..b {
                let kk = order(step);
                for jj in 0..b {
                    let x = (kk * b + jj) * b;
                    let ac = &mut acc[jj * b..(jj + 1) * b];
                    axis_row(&h[x..x + b], &hh[x..x + b], ac, &mut out[x..x + b]);
                }
            }
        }
        ticks
    }
}

/// Which in-register transposes the brick-group kernel may use.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Wide {
    No,
    Avx2,
    Avx512,
}

/// Sixteen rows of four values (`src[l]`, l = 0…15) transposed into `dst` (4 long): value i of
/// row l to `dst[i][l]`.
///
/// # Safety
/// Each `src[l]` points to 4 readable values; the CPU has the features `wide` names (not No).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn rows_in(wide: Wide, src: &[*const f32; 16], dst: &mut [[f32; 16]]) {
    debug_assert!(wide != Wide::No);
    // SAFETY: as the caller promises (the AVX-512 build moves data with the AVX2 transposes
    // too: AVX-512 intrinsics need a newer Rust than the workspace's 1.85).
    unsafe { rows_in_256(src, dst) }
}

/// The inverse of [`rows_in`]: `src[i][l]` to value i of row `dst[l]`.
///
/// # Safety
/// Each `dst[l]` points to 4 writable values; the CPU has the features `wide` names (not No).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn rows_out(wide: Wide, src: &[[f32; 16]], dst: &[*mut f32; 16]) {
    debug_assert!(wide != Wide::No);
    // SAFETY: as the caller promises.
    unsafe { rows_out_256(src, dst) }
}

/// [`rows_in`] in AVX2: for each half of the rows, `z[q]` holds rows 8h+q and 8h+q+4 in its two
/// 128-bit lanes; a 4×4 transpose inside each 128-bit lane then puts row 8h+4c+q's value i in
/// lane 4c+q of vector i (half h of `dst[i]`). (No closures here: a closure does not inherit
/// the target features, and its intrinsics were out-of-line calls.)
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn rows_in_256(src: &[*const f32; 16], dst: &mut [[f32; 16]]) {
    use std::arch::x86_64::*;
    let dst = &mut dst[..4];
    // SAFETY: as the caller promises.
    unsafe {
        for h in 0..2 {
            let mut z = [_mm256_setzero_ps(); 4];
            for q in 0..4 {
                z[q] = _mm256_set_m128(_mm_loadu_ps(src[8 * h + q + 4]), _mm_loadu_ps(src[8 * h + q]));
            }
            let t = transpose_4x4_256(z);
            for i in 0..4 {
                _mm256_storeu_ps(dst[i].as_mut_ptr().add(8 * h), t[i]);
            }
        }
    }
}

/// [`rows_out`] in AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn rows_out_256(src: &[[f32; 16]], dst: &[*mut f32; 16]) {
    use std::arch::x86_64::*;
    let src = &src[..4];
    // SAFETY: as the caller promises.
    unsafe {
        for h in 0..2 {
            let z = transpose_4x4_256([
                _mm256_loadu_ps(src[0].as_ptr().add(8 * h)),
                _mm256_loadu_ps(src[1].as_ptr().add(8 * h)),
                _mm256_loadu_ps(src[2].as_ptr().add(8 * h)),
                _mm256_loadu_ps(src[3].as_ptr().add(8 * h)),
            ]);
            for q in 0..4 {
                _mm_storeu_ps(dst[8 * h + q], _mm256_castps256_ps128(z[q]));
                _mm_storeu_ps(dst[8 * h + 4 + q], _mm256_extractf128_ps::<1>(z[q]));
            }
        }
    }
}

/// A 4×4 transpose inside each 128-bit lane (AVX2): value i of vector q to value q of vector i.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn transpose_4x4_256(z: [std::arch::x86_64::__m256; 4]) -> [std::arch::x86_64::__m256; 4] {
    use std::arch::x86_64::*;
    let t0 = _mm256_castps_pd(_mm256_unpacklo_ps(z[0], z[1]));
    let t1 = _mm256_castps_pd(_mm256_unpackhi_ps(z[0], z[1]));
    let t2 = _mm256_castps_pd(_mm256_unpacklo_ps(z[2], z[3]));
    let t3 = _mm256_castps_pd(_mm256_unpackhi_ps(z[2], z[3]));
    [
        _mm256_castpd_ps(_mm256_unpacklo_pd(t0, t2)),
        _mm256_castpd_ps(_mm256_unpackhi_pd(t0, t2)),
        _mm256_castpd_ps(_mm256_unpacklo_pd(t1, t3)),
        _mm256_castpd_ps(_mm256_unpackhi_pd(t1, t3)),
    ]
}

/// The face buffer of the last run (≈ 20 MB at 256³): reused, so an update neither faults in
/// nor zeroes a fresh one (measured: −3.5 % CPU for a 256³ `mfs` update).
static FACES: std::sync::Mutex<Vec<f32>> = std::sync::Mutex::new(Vec::new());

/// A face buffer of `len` values (old values inside: every use overwrites or zeroes first).
fn take_faces(len: usize) -> Vec<f32> {
    let mut f = std::mem::take(&mut *FACES.lock().unwrap_or_else(|e| e.into_inner()));
    if f.len() >= len {
        f.truncate(len);
    } else {
        f.resize(len, 0.0);
    }
    f
}

/// Prefetch the cache line of `s[i]` (an output line about to be written); a hint only.
/// (The write hint ET0 is the same instruction here: the portable and AVX2 builds have no
/// PREFETCHW; tried with it, within this machine's noise.)
#[inline(always)]
fn prefetch_w(s: &[f32], i: usize) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults and has no architectural effect; SSE is baseline.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
            s.as_ptr().wrapping_add(i) as *const i8
        )
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (s, i);
}

/// Transmittances below this are zero: every factor and product of the brick kernel is then
/// zero or ≥ 1e−36, a normal float (no denormal slow-downs); the error is ≤ 1e−12 absolute.
pub const TINY: f32 = 1e-12;

#[inline(always)]
fn tiny(x: f32) -> f32 {
    if x < TINY {
        0.0
    } else {
        x
    }
}

/// `dst[..len] += src` (len = src.len() ≤ b), fixed-length for a whole row.
#[inline(always)]
fn add_row<E: Edge>(e: E, dst: &mut [f32], src: &[f32]) {
    let b = e.get();
    let len = if src.len() == b { b } else { src.len() };
    for (d, s) in dst[..len].iter_mut().zip(&src[..len]) {
        *d += s;
    }
}

/// Copy `len` ≤ b values; a fixed-length copy (inlined, no library call) for a whole row.
#[inline(always)]
fn copy_row<E: Edge>(e: E, dst: &mut [f32], src: &[f32], len: usize) {
    let b = e.get();
    if len == b {
        dst[..b].copy_from_slice(&src[..b]);
    } else {
        dst[..len].copy_from_slice(&src[..len]);
    }
}

/// One row of running products across rows: T = P·h, then P ← P·h².
#[inline(always)]
fn axis_row(h: &[f32], hh: &[f32], p: &mut [f32], out: &mut [f32]) {
    for (((o, p), &h), &hh) in out.iter_mut().zip(p.iter_mut()).zip(h).zip(hh) {
        *o = *p * h;
        *p = tiny(*p * hh);
    }
}

/// [`axis_row`] with h² formed on the fly (the same product as a stored h², so the same bits).
#[inline(always)]
fn axis_row_sq(h: &[f32], p: &mut [f32], out: &mut [f32]) {
    for ((o, p), &h) in out.iter_mut().zip(p.iter_mut()).zip(h) {
        *o = *p * h;
        *p = tiny(*p * (h * h));
    }
}

/// Six transmittances per cell (x low, x high, y low, …, in six blocks of `cube`) to, in the
/// first four blocks: sky = (1/6)·Σ T, and the moment 3·(1/6)·Σ T·ω' (ω' = ±axis, the
/// direction the sky is seen in), scaled so sky − |ḡ|·|moment| ≥ 0. A flat loop (vectorised).
#[inline(always)]
fn combine(t: &mut [f32], cube: usize, weight: f32, clamp: Option<f32>, directional: bool) {
    let w3 = 3.0 * weight;
    let (g_abs, scaled) = match clamp {
        Some(g) => (g, true),
        None => (0.0, false),
    };
    let (s_x, rest) = t.split_at_mut(2 * cube);
    let (s_y, s_z) = rest.split_at_mut(2 * cube);
    let (x0, x1) = s_x.split_at_mut(cube);
    let (y0, y1) = s_y.split_at_mut(cube);
    let (z0, z1) = s_z[..2 * cube].split_at_mut(cube);
    for i in 0..cube {
        let (a0, a1, b0, b1, c0, c1) = (x0[i], x1[i], y0[i], y1[i], z0[i], z1[i]);
        let sk = flush(((a0 + a1) + (b0 + b1) + (c0 + c1)) * weight);
        x0[i] = sk;
        if directional {
            let m = [w3 * (a1 - a0), w3 * (b1 - b0), w3 * (c1 - c0)];
            let len = g_abs * (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
            let sc = if scaled && len > sk { sk / len } else { 1.0 };
            let tiny = |v: f32| flush(v.abs()).copysign(v) * sc;
            x1[i] = tiny(m[0]);
            y0[i] = tiny(m[1]);
            y1[i] = tiny(m[2]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;
    use nimbus_core::rng::SplitMix64;
    use nimbus_core::{Bbox, Dims};

    /// A reused face buffer full of junk (NaN, and longer or shorter than needed) gives the
    /// same bits as a fresh zeroed one: every value is overwritten or zeroed before use.
    #[test]
    fn reused_face_buffer_gives_fresh_results() {
        let mut rng = SplitMix64::stream(3, 0x5c1, 0, 0);
        for (round, dims) in [Dims::new(37, 30, 26, 4.0), Dims::new(24, 24, 40, 4.0)].into_iter().enumerate()
        {
            let dims = dims.unwrap();
            let mut data = vec![0.0f32; dims.cells()];
            for d in data.iter_mut() {
                if rng.next_f32() < 0.05 {
                    *d = 2.0 * rng.next_f32();
                }
            }
            let grid = DensityGrid::from_data(dims, Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap(), data).unwrap();
            let occ = Occupancy::build(&grid, 8);
            let run = || {
                let n = dims.cells();
                let (mut s, mut x, mut y, mut z) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
                axis_sky(&grid, &occ, 30.0, 1.0, 0.5, &mut s, Some([&mut x, &mut y, &mut z]));
                [s, x, y, z]
            };
            *FACES.lock().unwrap() = Vec::new();
            let fresh = run();
            *FACES.lock().unwrap() = vec![f32::NAN; 1000 + round * 100_000];
            let junk = run();
            let same = fresh
                .iter()
                .zip(&junk)
                .all(|(a, b)| a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits()));
            assert!(same, "round {round}: a reused face buffer changed the sky");
        }
    }
    /// The brick-group kernel (4³ bricks, G per group) equals the per-brick kernel bit for bit:
    /// random occupancy patterns with isolated bricks, pairs, long runs and full layers, grids
    /// whose edges are not multiples of the brick, cubic and non-cubic cells, with and without
    /// the moment and its clamp, in the build the CPU selects.
    #[test]
    fn group_kernel_equals_per_brick_kernel() {
        let mut rng = SplitMix64::stream(7, 0x6a0, 0, 0);
        // The group kernel's builds this CPU can run: lane-at-a-time moves, AVX2 and AVX-512
        // transposes.
        let mut modes = vec![Wide::No];
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") {
                modes.push(Wide::Avx2);
            }
            if std::is_x86_feature_detected!("avx512f") {
                modes.push(Wide::Avx512);
            }
        }
        let cases = [
            (Dims::new(37, 30, 26, 4.0), Vec3::ONE, 0.002, 0usize),
            (Dims::new(64, 20, 9, 4.0), Vec3::new(1.0, 0.5, 0.3), 0.0, 3),
            (Dims::new(23, 41, 18, 4.0), Vec3::ONE, 0.01, 1),
            (Dims::new(50, 50, 13, 4.0), Vec3::new(0.7, 1.0, 1.3), 0.0, 2),
            (Dims::new(17, 6, 5, 4.0), Vec3::ONE, 1.0, 0),
            // Every brick whole and occupied: whole groups only (the AVX-512 build's
            // transposing path).
            (Dims::new(48, 16, 8, 4.0), Vec3::new(1.0, 0.4, 0.2), 1.0, 0),
            // Whole bricks, few per layer: short groups (padding lanes) on the transposing path.
            (Dims::new(40, 24, 12, 4.0), Vec3::ONE, 0.004, 0),
            (Dims::new(5, 5, 5, 4.0), Vec3::ONE, 0.3, 0),
        ];
        for (case, (dims, size, p_point, blobs)) in cases.into_iter().enumerate() {
            let dims = dims.unwrap();
            let [nx, ny, nz] = dims.as_array();
            let mut data = vec![0.0f32; dims.cells()];
            // Isolated points (single bricks, pairs where two land in neighbours) …
            for d in data.iter_mut() {
                if rng.next_f32() < p_point {
                    *d = 3.0 * rng.next_f32();
                }
            }
            // … and boxes (runs of many bricks along x, whole rows and layers).
            for _ in 0..blobs {
                let lo = [nx, ny, nz].map(|n| (rng.next_f32() * n as f32 * 0.6) as usize);
                let hi = [nx, ny, nz].map(|n| n);
                let hi = std::array::from_fn::<usize, 3, _>(|a| {
                    (lo[a] + 1 + (rng.next_f32() * (hi[a] - lo[a]) as f32) as usize).min(hi[a])
                });
                for z in lo[2]..hi[2] {
                    for y in lo[1]..hi[1] {
                        for x in lo[0]..hi[0] {
                            data[dims.index(x, y, z)] = 0.5 + rng.next_f32();
                        }
                    }
                }
            }
            let grid = DensityGrid::from_data(dims, Bbox::new(Vec3::ZERO, size).unwrap(), data).unwrap();
            let occ = Occupancy::build(&grid, 4);
            assert!(occ.max.iter().any(|&m| m > 0.0), "case {case}: nothing occupied");
            for (clamp, directional) in [(Some(0.6), true), (None, true), (Some(0.3), false)] {
                let run = |group: Group| {
                    let n = dims.cells();
                    let (mut s, mut x, mut y, mut z) =
                        (vec![-1.0; n], vec![-1.0; n], vec![-1.0; n], vec![-1.0; n]);
                    let dir = directional.then_some([&mut x[..], &mut y[..], &mut z[..]]);
                    axis_sky_with(&grid, &occ, [20.0, 0.8, 1.0 / 6.0], clamp, group, &mut s, dir);
                    [s, x, y, z]
                };
                let brick = run(Group::Never);
                assert!(brick[0].iter().any(|&v| v > 0.0 && v < 1.0), "case {case}: no occlusion");
                for mode in modes.iter().map(|&w| Group::Force(w)).chain([Group::Auto]) {
                    let group = run(mode);
                    for (ch, (a, b)) in group.iter().zip(&brick).enumerate() {
                        let diff = a.iter().zip(b).filter(|(p, q)| p.to_bits() != q.to_bits()).count();
                        assert_eq!(
                            diff, 0,
                            "case {case} {mode:?} clamp {clamp:?} channel {ch}: {diff} cells differ"
                        );
                    }
                }
            }
        }
    }
    /// Timing of the whole axis sky with 4³ bricks, per-brick kernel against the group kernel
    /// (`Group::Auto`), alternating in one process so the machine's speed swings hit both:
    /// `cargo test --release -p nimbus-illumination --lib group_kernel_timing -- --ignored
    /// --nocapture` (NIMBUS_SKY_N = grid edge, default 256; RAYON_NUM_THREADS as usual).
    #[test]
    #[ignore]
    fn group_kernel_timing() {
        use crate::light::bench::{blob_scene, process_cpu_ms};
        let n = std::env::var("NIMBUS_SKY_N").ok().and_then(|v| v.parse().ok()).unwrap_or(256);
        for (name, fill) in [("blob", 0.15), ("sparse blob", 0.03)] {
            let s = blob_scene(n, 6, fill, 7, Vec3::new(-0.4, 0.5, 0.77)).unwrap();
            let occ = Occupancy::build(&s.density, 4);
            let bricks = occ.max.iter().filter(|&&m| m > 0.0).count();
            let c = s.density.dims.cells();
            let (mut sky, mut x, mut y, mut z) = (vec![0.0; c], vec![0.0; c], vec![0.0; c], vec![0.0; c]);
            let mut times = [Vec::new(), Vec::new()];
            for _ in 0..15 {
                for (m, mode) in [Group::Never, Group::Auto].into_iter().enumerate() {
                    let t = process_cpu_ms();
                    let dir = Some([&mut x[..], &mut y[..], &mut z[..]]);
                    axis_sky_with(&s.density, &occ, [30.0, 0.5, 1.0 / 6.0], Some(0.5), mode, &mut sky, dir);
                    times[m].push(process_cpu_ms() - t);
                }
            }
            let stat = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                (v[0], v[v.len() / 2])
            };
            let ([b0, b1], [g0, g1]) = (stat(&mut times[0]).into(), stat(&mut times[1]).into());
            println!(
                "{name} {n}³, {bricks} occupied 4³ bricks: per-brick CPU min {b0:.2} median {b1:.2} ms; \
                 group min {g0:.2} median {g1:.2} ms; group/per-brick {:.3} (min) {:.3} (median)",
                g0 / b0,
                g1 / b1
            );
        }
    }
}
