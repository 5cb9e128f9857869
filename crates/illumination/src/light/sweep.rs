//! Plane sweeps along a light direction's dominant axis (Harris's light pass, on the grid).
//!
//! Planes of cell centres are visited in order of distance from the light. A cell's ray toward
//! the light crosses the previous plane at a fixed transverse offset δ (the same for every cell,
//! since the direction and the cell size are uniform), so resampling the previous plane is a
//! 2×2 stencil with constant weights — a vectorisable loop. The optical depth of the segment
//! between the planes is Simpson's rule on the trilinear density (end points and midpoint).
//!
//! Cost is kept to where it matters: only the transverse rectangle where the state differs
//! from its default (lit, τ = 0) or the density is non-zero is computed, planes before the
//! first and after the last occupied brick layer are skipped, and outputs are written only
//! for cells of occupied bricks. Planes of large sweeps are split into bands of rows that run
//! as a pipeline (a band's plane p needs its upstream band's plane p − 1 only): workers (rayon
//! tasks, one per thread) each keep to their own band and take over the planes of a band whose
//! worker has not started, so a late or descheduled partner costs its share of the speed-up,
//! never a stall. Every cell is computed by the same arithmetic whatever the thread count or
//! who ran it: results do not depend on them.

use crate::VolumeScene;
use glam::Vec3;
use nimbus_core::Dims;
use nimbus_density::{DensityGrid, Occupancy};
use std::sync::atomic::{AtomicUsize, Ordering};

static PORTABLE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Force the portable (SSE2) build of the light kernels even where AVX2 is available
/// (process-wide; for tests that the two builds agree bit for bit).
pub fn force_portable(on: bool) {
    PORTABLE.store(on, Ordering::Relaxed);
}

/// Whether the light kernels may use their AVX2 build: the CPU has it and
/// [`force_portable`] is off.
#[inline]
pub fn use_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        !PORTABLE.load(Ordering::Relaxed) && std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

static NO_AVX512: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Keep the light kernels that have an AVX-512 build (the sweeps' workers, `escape`'s per-cell
/// pass) on their AVX2 build (process-wide; for tests that the builds agree bit for bit —
/// [`force_portable`] turns off both).
pub fn force_no_avx512(on: bool) {
    NO_AVX512.store(on, Ordering::Relaxed);
}

/// Whether the light kernels may use their AVX-512 build: [`use_avx2`], the CPU has
/// AVX-512F and [`force_no_avx512`] is off. No FMA is enabled in any build (Rust never
/// contracts a·b + c on its own), so every build gives the same bits.
#[inline]
pub fn use_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use_avx2() && !NO_AVX512.load(Ordering::Relaxed) && std::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Plane buffers in flight when the sweep runs on several workers: how far (in planes) a worker
/// may run ahead of the one that reads its rows.
const RING: usize = 8;

/// Smallest plane (cells) whose sweep is split over the rayon threads, by default.
pub const MIN_SPLIT_AREA: usize = 64 * 64;

static SPLIT_AREA: AtomicUsize = AtomicUsize::new(MIN_SPLIT_AREA);

/// Set the smallest plane area whose sweeps are split over the threads (process-wide; for
/// tests and benchmarks of the multi-worker path — results are the same either way).
pub fn set_min_split_area(cells: usize) {
    SPLIT_AREA.store(cells, Ordering::Relaxed);
}

/// Smallest grid (cells) whose sweeps prefetch the next plane, by default: 4 Mi cells,
/// 16 MiB per f32 volume.
const PREFETCH_MIN_CELLS: usize = 1 << 22;

static PREFETCH_MIN: AtomicUsize = AtomicUsize::new(PREFETCH_MIN_CELLS);

/// Whether the light kernels prefetch on a grid of `cells` (large grids only: at 128³ the
/// volumes stay cached between updates and the hints only cost).
#[inline]
pub(crate) fn prefetch_worth(cells: usize) -> bool {
    cells >= PREFETCH_MIN.load(Ordering::Relaxed)
}

/// Values this small are flushed to zero so thick cloud never produces denormals.
pub const FLUSH: f32 = 1e-30;

/// Flush values below [`FLUSH`] to zero.
#[inline(always)]
pub fn flush(x: f32) -> f32 {
    if x < FLUSH {
        0.0
    } else {
        x
    }
}

/// e^(−τ) for τ ≥ 0, flushed to zero below [`FLUSH`] (τ > 69) so no denormal ever appears.
///
/// Branch-free (Cody-Waite reduction, degree-6 polynomial, exponent by bit assembly) so the
/// sweeps' loops vectorise; relative error ≈ 2e−7, the same for every caller and thread.
#[inline(always)]
pub fn transmittance(tau: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const MAGIC: f32 = 12_582_912.0; // 1.5·2²³: adding it rounds to an integer in the low bits
    let x = tau.clamp(-80.0, 69.0);
    let t = -x * LOG2E;
    let nm = t + MAGIC;
    let n = nm - MAGIC;
    let r = (-x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let ni = nm.to_bits().wrapping_sub(MAGIC.to_bits()) as i32;
    let scale = f32::from_bits((ni.wrapping_add(127) as u32) << 23);
    if tau < 69.0 {
        p * scale
    } else {
        0.0
    }
}

/// Geometry of one sweep: axes, plane offsets and the segment length.
#[derive(Debug, Clone, Copy)]
pub struct SweepGeom {
    /// Sweep axis and the two transverse axes (0 = x, 1 = y, 2 = z); `u` is the faster in memory.
    pub a: usize,
    pub u: usize,
    pub v: usize,
    pub na: usize,
    pub nu: usize,
    pub nv: usize,
    /// +1 when the light lies toward high indices along `a`.
    pub toward: isize,
    /// Transverse offset, in cells, from a cell centre to its light ray's crossing of the
    /// light-ward neighbour plane.
    pub du: f32,
    pub dv: f32,
    /// World length of the ray between two neighbour planes.
    pub ds: f32,
}

impl SweepGeom {
    /// `dir` points toward the light. The sweep axis is the one the ray crosses most cells of,
    /// so |δ| ≤ 1 on both transverse axes.
    pub fn new(dims: Dims, h: Vec3, dir: Vec3) -> SweepGeom {
        let n = dims.as_array();
        let rate = [dir.x.abs() / h.x, dir.y.abs() / h.y, dir.z.abs() / h.z];
        let mut a = 2;
        for ax in [1, 0] {
            if rate[ax] > rate[a] {
                a = ax;
            }
        }
        let (u, v) = match a {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        let d = dir.to_array();
        let hh = h.to_array();
        let da = d[a].abs().max(1e-30);
        SweepGeom {
            a,
            u,
            v,
            na: n[a],
            nu: n[u],
            nv: n[v],
            toward: if d[a] >= 0.0 { 1 } else { -1 },
            du: (d[u] / da) * (hh[a] / hh[u]),
            dv: (d[v] / da) * (hh[a] / hh[v]),
            ds: hh[a] / da,
        }
    }

    /// Plane index along `a` of the `p`-th plane visited.
    #[inline]
    pub fn plane(&self, p: usize) -> usize {
        if self.toward > 0 {
            self.na - 1 - p
        } else {
            p
        }
    }

    /// Grid cell (x, y, z) of plane coordinates (q, u, v).
    #[inline]
    pub fn cell(&self, q: usize, u: usize, v: usize) -> [usize; 3] {
        let mut c = [0; 3];
        c[self.a] = q;
        c[self.u] = u;
        c[self.v] = v;
        c
    }
}

/// Half-open rectangle of plane cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Rect {
    pub u0: isize,
    pub u1: isize,
    pub v0: isize,
    pub v1: isize,
}

impl Rect {
    pub const EMPTY: Rect = Rect { u0: 0, u1: 0, v0: 0, v1: 0 };
    pub fn is_empty(&self) -> bool {
        self.u0 >= self.u1 || self.v0 >= self.v1
    }
    pub fn union(self, o: Rect) -> Rect {
        if self.is_empty() {
            return o;
        }
        if o.is_empty() {
            return self;
        }
        Rect { u0: self.u0.min(o.u0), u1: self.u1.max(o.u1), v0: self.v0.min(o.v0), v1: self.v1.max(o.v1) }
    }
    pub fn intersect(self, o: Rect) -> Rect {
        let r = Rect {
            u0: self.u0.max(o.u0),
            u1: self.u1.min(o.u1),
            v0: self.v0.max(o.v0),
            v1: self.v1.min(o.v1),
        };
        if r.is_empty() {
            Rect::EMPTY
        } else {
            r
        }
    }
    pub fn grow(self, gu: isize, gv: isize) -> Rect {
        if self.is_empty() {
            return self;
        }
        Rect { u0: self.u0 - gu, u1: self.u1 + gu, v0: self.v0 - gv, v1: self.v1 + gv }
    }
    pub fn clamp(self, nu: usize, nv: usize) -> Rect {
        let r = Rect {
            u0: self.u0.max(0),
            u1: self.u1.min(nu as isize),
            v0: self.v0.max(0),
            v1: self.v1.min(nv as isize),
        };
        if r.is_empty() {
            Rect::EMPTY
        } else {
            r
        }
    }
}

/// Half-open span [0, 1) of cells along u in one row (empty when 0 ≥ 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Span(pub isize, pub isize);

impl Span {
    pub const EMPTY: Span = Span(0, 0);
    #[inline]
    pub fn is_empty(self) -> bool {
        self.0 >= self.1
    }
    #[inline]
    pub fn union(self, o: Span) -> Span {
        if self.is_empty() {
            o
        } else if o.is_empty() {
            self
        } else {
            Span(self.0.min(o.0), self.1.max(o.1))
        }
    }
    #[inline]
    pub fn intersect(self, o: Span) -> Span {
        let r = Span(self.0.max(o.0), self.1.min(o.1));
        if r.is_empty() {
            Span::EMPTY
        } else {
            r
        }
    }
    /// Start moved by `a`, end by `b` (empty stays empty).
    #[inline]
    pub fn shift(self, a: isize, b: isize) -> Span {
        if self.is_empty() {
            self
        } else {
            Span(self.0 + a, self.1 + b)
        }
    }
    #[inline]
    pub fn grow(self, g: isize) -> Span {
        self.shift(-g, g)
    }
    #[inline]
    pub fn clamp(self, n: isize) -> Span {
        Span(self.0.max(0), self.1.min(n)).intersect(Span(0, n))
    }
}

/// A 2×2 bilinear stencil at a constant offset: integer part and weights.
#[derive(Debug, Clone, Copy)]
struct Stencil {
    /// Offsets into a padded plane (row-major, width `w`) of the four taps.
    off: [isize; 4],
    w: usize,
    fu: f32,
    fv: f32,
}

impl Stencil {
    fn new(du: f32, dv: f32, w: usize) -> Stencil {
        let ou = du.floor();
        let ov = dv.floor();
        let fu = du - ou;
        let fv = dv - ov;
        let (ou, ov, w) = (ou as isize, ov as isize, w as isize);
        Stencil {
            off: [ov * w + ou, ov * w + ou + 1, (ov + 1) * w + ou, (ov + 1) * w + ou + 1],
            w: w as usize,
            fu,
            fv,
        }
    }

    /// The two rows (len + 1 values each) the taps of `len` cells from padded index `c0` read.
    #[inline(always)]
    fn rows<'s>(&self, s: &'s [f32], c0: usize, len: usize) -> (&'s [f32], &'s [f32]) {
        let i = (c0 as isize + self.off[0]) as usize;
        (&s[i..i + len + 1], &s[i + self.w..i + self.w + len + 1])
    }

    /// [`Self::rows`] of a shared buffer, as two slices over just those rows.
    ///
    /// # Safety
    /// No worker writes those two rows meanwhile.
    #[inline(always)]
    unsafe fn rows_shared<'s>(&self, s: &'s Shared, c0: usize, len: usize) -> (&'s [f32], &'s [f32]) {
        let i = (c0 as isize + self.off[0]) as usize;
        // SAFETY: the caller's promise.
        unsafe { (s.slice_ro(i, len + 1), s.slice_ro(i + self.w, len + 1)) }
    }

    /// Bilinear samples of `dst.len()` consecutive cells starting at padded index `c0`.
    #[allow(dead_code)]
    #[inline(always)]
    fn row(&self, s: &[f32], c0: usize, dst: &mut [f32]) {
        let len = dst.len();
        let i = (c0 as isize + self.off[0]) as usize;
        let r0 = &s[i..i + len + 1];
        let r1 = &s[i + self.w..i + self.w + len + 1];
        let (fu, fv) = (self.fu, self.fv);
        for t in 0..len {
            let a = r0[t] + fu * (r0[t + 1] - r0[t]);
            let b = r1[t] + fu * (r1[t + 1] - r1[t]);
            dst[t] = a + fv * (b - a);
        }
    }
    /// Integer part along u and v (for rectangle reach).
    fn int_part(du: f32, dv: f32) -> (isize, isize) {
        (du.floor() as isize, dv.floor() as isize)
    }
}

/// What a sweep propagates and what it writes.
pub struct SweepSpec<'a, F, E, const N: usize>
where
    F: Fn(f32, f32) -> f32 + Sync,
    E: Fn(f32) -> [f32; N] + Sync,
{
    /// Direction toward the light (need not be normalised).
    pub dir: Vec3,
    /// State outside the cloud (0 for optical depth, 1 for intensity).
    pub default: f32,
    /// New state from the light-ward state and the segment's optical depth.
    pub step: F,
    /// Output values of a cell from its state.
    pub emit: E,
    /// Output volumes (each `dims.cells()` long); only cells of occupied bricks are written.
    pub outs: [&'a mut [f32]; N],
    /// Add to the outputs instead of overwriting them.
    pub accumulate: bool,
}

/// Run a sweep over a scene's density (σ_t = medium.sigma_t · density).
pub fn sweep<F, E, const N: usize>(scene: &VolumeScene, spec: SweepSpec<'_, F, E, N>)
where
    F: Fn(f32, f32) -> f32 + Sync,
    E: Fn(f32) -> [f32; N] + Sync,
{
    sweep_grid(&scene.density, &scene.occupancy, scene.medium.sigma_t, spec)
}

/// [`sweep`] on a bare grid and occupancy.
pub fn sweep_grid<F, E, const N: usize>(
    grid: &DensityGrid,
    occ: &Occupancy,
    sigma_t: f32,
    spec: SweepSpec<'_, F, E, N>,
) where
    F: Fn(f32, f32) -> f32 + Sync,
    E: Fn(f32) -> [f32; N] + Sync,
{
    let dims = grid.dims;
    for o in spec.outs.iter() {
        assert_eq!(o.len(), dims.cells(), "sweep output of the wrong size");
    }
    let h = grid.bbox.cell_size(dims);
    let g = SweepGeom::new(dims, h, spec.dir);
    let plan = plan_for(&g, occ);
    let Some(last) = plan.last else { return };
    let area = g.nu * g.nv;
    // Workers own bands of rows and run as a pipeline (see [`Ctx::worker`]); measured slower
    // than one worker at 128³ and 256³ while this 2-core machine was shared, so by default
    // only planes of at least `MIN_SPLIT_AREA` cells are split.
    let threads = if area >= SPLIT_AREA.load(Ordering::Relaxed) && !SERIAL.with(|s| s.get()) {
        rayon::current_num_threads().clamp(1, 16).min(g.nv.max(1))
    } else {
        1
    };
    let ring = if threads > 1 { RING } else { 2 };

    let (pu, pv) = (plan.pad_u, plan.pad_v);
    let w = g.nu + 2 * pu;
    let plane_len = w * (g.nv + 2 * pv);
    let mut state: Vec<Vec<f32>> = (0..ring).map(|_| clean_state(plane_len, spec.default)).collect();
    let layout = [w, g.nv + 2 * pv, pu, pv];
    let mut rho: Vec<Vec<f32>> = (0..3 * threads).map(|_| padded_density(layout)).collect();

    let st_prev = Stencil::new(g.du, g.dv, w);
    let st_half = Stencil::new(0.5 * g.du, 0.5 * g.dv, w);
    let tau_scale = g.ds * sigma_t;

    let strides = [1usize, dims.nx, dims.nx * dims.ny];
    let ctx = Ctx {
        g,
        plan: &plan,
        grid,
        occ,
        w,
        pu,
        pv,
        st_prev,
        st_half,
        tau_scale,
        default: spec.default,
        strides,
        accumulate: spec.accumulate,
        last,
        ring,
        prefetch: prefetch_worth(dims.cells()),
    };
    let work = Work {
        bands: plan.bands(threads),
        progress: (0..threads).map(|_| AtomicUsize::new(0)).collect(),
        claimed: (0..threads).map(|_| AtomicUsize::new(0)).collect(),
        state: state.iter_mut().map(|b| Shared::new(b)).collect(),
        rho: rho
            .chunks_mut(3)
            .map(|c| {
                let [a, b, c] = c else { unreachable!("three per band") };
                [Shared::new(a), Shared::new(b), Shared::new(c)]
            })
            .collect(),
        outs: spec.outs.map(Shared::new),
    };
    let run = |me: usize| ctx.worker(me, &work, &spec.step, &spec.emit);
    if threads == 1 {
        run(0);
    } else {
        // Rayon tasks, not threads: a worker that starts late (or never, when every other
        // thread of the pool is busy) only means the others take its planes.
        rayon::scope(|s| {
            for me in 1..threads {
                let run = &run;
                s.spawn(move |_| run(me));
            }
            run(0);
        });
    }
    // Restore the state ring to the default (each buffer differs from it only in the spans of
    // the last plane it held) so the next sweep need not refill it.
    for p in (last + 1).saturating_sub(ring)..=last {
        let buf = &mut state[p % ring];
        let r = plan.state[p];
        for v in r.v0.max(0)..r.v1 {
            let sp = plan.span(p, v);
            if !sp.is_empty() {
                let i = ctx.pidx(sp.0, v);
                buf[i..i + (sp.1 - sp.0) as usize].fill(spec.default);
            }
        }
    }
    for b in state {
        recycle_clean(spec.default, b);
    }
    for b in rho {
        recycle_padded(layout, b);
    }
}

thread_local! {
    /// State-ring buffers left all equal to a default value (its bits) by earlier sweeps.
    static CLEAN: std::cell::RefCell<Vec<(u32, Vec<f32>)>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A buffer of `len` values all `v`: a clean one from an earlier sweep if there is one of that
/// size (no refill), else [`pooled`].
fn clean_state(len: usize, v: f32) -> Vec<f32> {
    let found = CLEAN.with(|c| {
        let mut c = c.borrow_mut();
        let i = c.iter().position(|(bits, b)| *bits == v.to_bits() && b.len() == len)?;
        Some(c.swap_remove(i).1)
    });
    found.unwrap_or_else(|| pooled(len, v))
}

/// Keep a buffer all equal to `v` for [`clean_state`] (at most 16 are kept).
fn recycle_clean(v: f32, b: Vec<f32>) {
    CLEAN.with(|c| {
        let mut c = c.borrow_mut();
        if c.len() >= 16 {
            c.remove(0);
        }
        c.push((v.to_bits(), b));
    });
}

thread_local! {
    /// Density plane buffers of earlier sweeps with their layout (width, rows, padding along u
    /// and v): zero in the padding, which gathers never write, and junk inside, which is
    /// only read where the sweep gathered first.
    static PADDED: std::cell::RefCell<Vec<([usize; 4], Vec<f32>)>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A density plane buffer of `layout` ([width, rows, pad_u, pad_v]) that is zero in its
/// padding: one of an earlier sweep of that layout if there is one (no refill), else zeros.
fn padded_density(layout: [usize; 4]) -> Vec<f32> {
    let found = PADDED.with(|c| {
        let mut c = c.borrow_mut();
        let i = c.iter().position(|(l, _)| *l == layout)?;
        Some(c.swap_remove(i).1)
    });
    found.unwrap_or_else(|| pooled(layout[0] * layout[1], 0.0))
}

/// Keep a density plane buffer of `layout` for [`padded_density`] (at most 12 are kept).
fn recycle_padded(layout: [usize; 4], b: Vec<f32>) {
    PADDED.with(|c| {
        let mut c = c.borrow_mut();
        if c.len() >= 12 {
            recycle(c.remove(0).1);
        }
        c.push((layout, b));
    });
}

thread_local! {
    /// Set while [`serial`] runs: sweeps on this thread use one worker.
    static SERIAL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Run `f` with every sweep it starts on this thread single-threaded — for a sweep that runs
/// beside other work (e.g. the sun pass beside the sky term in a `rayon::join`), where a
/// second sweep worker would only compete for the same cores. Results are the same.
pub fn serial<R>(f: impl FnOnce() -> R) -> R {
    let old = SERIAL.with(|s| s.replace(true));
    let r = f();
    SERIAL.with(|s| s.set(old));
    r
}

/// Whether sweeps started on this thread now run single-threaded (inside [`serial`]).
pub(crate) fn is_serial() -> bool {
    SERIAL.with(|s| s.get())
}

thread_local! {
    /// Plane buffers of earlier sweeps on this thread: a light update runs several sweeps, and
    /// fresh megabyte buffers each time cost page faults and zeroing.
    static POOL: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A buffer of `len` values all `v`, reusing a pooled allocation.
pub(crate) fn pooled(len: usize, v: f32) -> Vec<f32> {
    let mut b = POOL.with(|p| p.borrow_mut().pop()).unwrap_or_default();
    b.clear();
    b.resize(len, v);
    b
}

/// Return a buffer to this thread's pool (at most eight are kept).
pub(crate) fn recycle(b: Vec<f32>) {
    POOL.with(|p| {
        let mut p = p.borrow_mut();
        if p.len() < 8 {
            p.push(b);
        }
    });
}

/// Cells a sweep toward `dir` computes (its per-plane rectangles), against the grid's cells:
/// the effect of empty-space skipping.
pub fn sweep_work(grid: &DensityGrid, occ: &Occupancy, dir: Vec3) -> (usize, usize) {
    let g = SweepGeom::new(grid.dims, grid.bbox.cell_size(grid.dims), dir);
    let plan = Plan::new(&g, occ, &plane_bricks(&g, occ));
    let cells = match plan.last {
        None => 0,
        Some(last) => plan.spans[..(last + 1) * plan.nv].iter().map(|s| (s.1 - s.0).max(0) as usize).sum(),
    };
    recycle_plan(plan);
    (cells, grid.dims.cells())
}

/// Per-plane rectangles, fixed before the sweep starts.
#[derive(Debug, PartialEq)]
struct Plan {
    pad_u: usize,
    pad_v: usize,
    /// Bounding rectangle of the cells whose state is computed, per visited plane.
    state: Vec<Rect>,
    /// Cells whose state is computed: one span per row (v) of every visited plane.
    spans: Vec<Span>,
    nv: usize,
    /// Rectangle of density gathered, per visited plane.
    gather: Vec<Rect>,
    /// Cells of it gathered: one span per row of every visited plane (what the stencils of
    /// the plane and of the next one read).
    gather_spans: Vec<Span>,
    /// Last visited plane that holds occupied bricks (None: nothing to light).
    last: Option<usize>,
    /// Bricks along v (rows of bricks per brick layer: [`Self::run_idx`]'s layout).
    nbv: usize,
    /// Cells computed in each row over planes 0..=last, plus one (what [`Self::bands`] splits).
    row_work: Vec<usize>,
    /// Runs [start, end) of consecutive occupied bricks (brick units along u) of every row of
    /// bricks (brick layer along `a`, then bv): row i's are `runs[run_idx[i]..run_idx[i + 1]]`.
    runs: Vec<(u32, u32)>,
    run_idx: Vec<u32>,
}

/// [`Plan::runs`] and [`Plan::run_idx`] of `bricks` (plane order, rows of `nbu` bricks).
fn brick_runs(bricks: &[bool], nbu: usize) -> (Vec<(u32, u32)>, Vec<u32>) {
    let mut runs = Vec::new();
    let mut idx = Vec::with_capacity(bricks.len() / nbu.max(1) + 1);
    idx.push(0);
    for row in bricks.chunks(nbu.max(1)).take(bricks.len() / nbu.max(1)) {
        let mut bu = 0;
        while bu < row.len() {
            if row[bu] {
                let start = bu;
                while bu < row.len() && row[bu] {
                    bu += 1;
                }
                runs.push((start as u32, bu as u32));
            }
            bu += 1;
        }
        idx.push(runs.len() as u32);
    }
    (runs, idx)
}

impl Plan {
    /// Rows [start, end) of each of `n` workers, balancing the computed cells of planes
    /// 0..=last.
    fn bands(&self, n: usize) -> Vec<(isize, isize)> {
        let nv = self.nv;
        let work = &self.row_work;
        let total: usize = work.iter().sum();
        let mut cuts = vec![0isize];
        let mut acc = 0;
        for (v, w) in work.iter().enumerate() {
            acc += w;
            while cuts.len() < n && acc * n >= total * cuts.len() {
                cuts.push(v as isize + 1);
            }
        }
        while cuts.len() < n {
            cuts.push(nv as isize);
        }
        cuts.push(nv as isize);
        (0..n).map(|w| (cuts[w], cuts[w + 1])).collect()
    }

    /// Computed span of row `v` of visited plane `p`.
    #[inline(always)]
    fn span(&self, p: usize, v: isize) -> Span {
        self.spans[p * self.nv + v as usize]
    }
}

/// What a [`Plan`] depends on: the sweep geometry and the brick occupancy (in plane order).
#[derive(PartialEq)]
struct PlanKey {
    geom: [usize; 7],
    delta: [u32; 2],
    brick: usize,
    /// Occupied bricks as a bit mask in flat (x-fastest) order: the same information as the
    /// plan's bricks in plane order, built in one pass (the reordering is only needed to plan).
    bricks: Vec<u64>,
}

/// Plans of recent sweeps: a light update runs the same sweeps again whenever the density
/// changed but its brick occupancy and the light directions did not (the plan is a fixed
/// ≈ 15 % of a 128³ sun sweep, and serial).
static PLANS: std::sync::Mutex<Vec<(PlanKey, std::sync::Arc<Plan>)>> = std::sync::Mutex::new(Vec::new());

/// Plans kept in [`PLANS`] (the sun and a 14-direction sky's eight plane sweeps), and the
/// most row spans they may hold together (16 B each: 16 MB).
const PLANS_KEPT: usize = 16;
const PLAN_SPANS_KEPT: usize = 1 << 20;

/// The plan of a sweep, from [`PLANS`] when the same geometry and occupancy were planned
/// before (the plan is a pure function of the key, so results are the same either way).
fn plan_for(g: &SweepGeom, occ: &Occupancy) -> std::sync::Arc<Plan> {
    let bricks = occ
        .max
        .chunks(64)
        .map(|c| c.iter().enumerate().fold(0u64, |w, (i, m)| w | (((*m > 0.0) as u64) << i)))
        .collect();
    let key = PlanKey {
        geom: [g.a, g.u, g.v, g.na, g.nu, g.nv, (g.toward > 0) as usize],
        delta: [g.du.to_bits(), g.dv.to_bits()],
        brick: occ.brick,
        bricks,
    };
    let mut cache = PLANS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(i) = cache.iter().position(|(k, _)| *k == key) {
        let hit = cache.remove(i);
        let plan = hit.1.clone();
        cache.push(hit);
        return plan;
    }
    drop(cache);
    let plan = std::sync::Arc::new(Plan::new(g, occ, &plane_bricks(g, occ)));
    let mut cache = PLANS.lock().unwrap_or_else(|e| e.into_inner());
    cache.push((key, plan.clone()));
    let mut evicted = Vec::new();
    while cache.len() > PLANS_KEPT
        || cache.iter().map(|(_, p)| p.spans.len()).sum::<usize>() > PLAN_SPANS_KEPT
    {
        evicted.push(cache.remove(0).1);
    }
    drop(cache);
    // The next plan planned on this thread reuses an evicted plan's buffers.
    for e in evicted {
        if let Ok(p) = std::sync::Arc::try_unwrap(e) {
            recycle_plan(p);
        }
    }
    plan
}

thread_local! {
    /// Span buffers of plans evicted from [`PLANS`] (or planned for [`sweep_work`]), and the
    /// planning scratch rows: a plan at 256³ writes ≈ 3 MB, and fresh allocations there were
    /// page faults (≈ 2.5 µs per 4 KiB page on this VM, ≈ 1.5 ms per plan), paid whenever the
    /// occupancy or the sun changes — once per automaton step in the scene pipeline.
    static PLAN_BUFS: std::cell::RefCell<(Vec<Vec<Span>>, Vec<PSpan>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// A span buffer of `len` empty spans (an earlier plan's allocation when there is one).
fn span_buf(len: usize) -> Vec<Span> {
    let mut b = PLAN_BUFS.with(|c| c.borrow_mut().0.pop()).unwrap_or_default();
    b.clear();
    b.resize(len, Span::EMPTY);
    b
}

/// Keep a plan's span buffers for [`span_buf`] (at most two: one plan's).
fn recycle_plan(p: Plan) {
    PLAN_BUFS.with(|c| {
        let bufs = &mut c.borrow_mut().0;
        for b in [p.spans, p.gather_spans] {
            if bufs.len() < 2 {
                bufs.push(b);
            }
        }
    });
}

/// Occupancy of every brick, in plane order: brick layer along `a`, then (bv, bu).
fn plane_bricks(g: &SweepGeom, occ: &Occupancy) -> Vec<bool> {
    let bd = occ.bdims.as_array();
    let (nbu, nbv) = (bd[g.u], bd[g.v]);
    let mut bricks = Vec::with_capacity(occ.max.len());
    for l in 0..bd[g.a] {
        for bv in 0..nbv {
            for bu in 0..nbu {
                let c = g.cell(l, bu, bv);
                bricks.push(occ.max[occ.bdims.index(c[0], c[1], c[2])] > 0.0);
            }
        }
    }
    bricks
}

/// A row span during planning, with branch-free set operations: the empty span is
/// `(PE, −PE)`, far beyond any grid coordinate, so a union is a min and a max, and shifting or
/// growing an empty span by a few cells leaves it empty. Only intersections can produce a
/// near empty span, so they return the canonical one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct PSpan(isize, isize);

const PE: isize = 1 << 40;

impl PSpan {
    const EMPTY: PSpan = PSpan(PE, -PE);
    #[inline(always)]
    fn union(self, o: PSpan) -> PSpan {
        PSpan(self.0.min(o.0), self.1.max(o.1))
    }
    #[inline(always)]
    fn shift(self, a: isize, b: isize) -> PSpan {
        PSpan(self.0 + a, self.1 + b)
    }
    #[inline(always)]
    fn canon(self) -> PSpan {
        if self.0 >= self.1 {
            PSpan::EMPTY
        } else {
            self
        }
    }
    #[inline(always)]
    fn intersect(self, o: PSpan) -> PSpan {
        PSpan(self.0.max(o.0), self.1.min(o.1)).canon()
    }
    #[inline(always)]
    fn clamp(self, n: isize) -> PSpan {
        PSpan(self.0.max(0), self.1.min(n)).canon()
    }
    #[inline(always)]
    fn is_empty(self) -> bool {
        self.0 >= self.1
    }
    #[inline(always)]
    fn span(self) -> Span {
        if self.is_empty() {
            Span::EMPTY
        } else {
            Span(self.0, self.1)
        }
    }
}

impl Plan {
    /// `bricks`: [`plane_bricks`] of `g` and `occ`.
    ///
    /// Row spans are combined with branch-free unions ([`PSpan`]) over rows padded with
    /// empty spans (no bounds tests per row), into buffers of earlier plans ([`span_buf`]);
    /// the result equals [`Self::new_reference`]'s. The plan is rebuilt whenever the occupancy
    /// or the sun changes — once per automaton step in the scene pipeline: 2.8 → 1.1 ms at
    /// 256³ (blob scene, one thread), 0.57 → 0.24 ms at 128³.
    fn new(g: &SweepGeom, occ: &Occupancy, bricks: &[bool]) -> Plan {
        let pad_u = g.du.abs().ceil() as usize + 1;
        let pad_v = g.dv.abs().ceil() as usize + 1;
        let b = occ.brick;
        let bd = occ.bdims.as_array();
        let (nbu, nbv) = (bd[g.u], bd[g.v]);
        let nv = g.nv;
        let nu = g.nu as isize;
        let (iu, iv) = Stencil::int_part(g.du, g.dv);
        let (gu, gv) = (pad_u as isize, pad_v as isize);
        // Rows are padded by R empty spans on both sides: every row offset below (|iv| + 1
        // ≤ 2 and the ±gv windows) stays inside.
        let r = gv.max(2) as usize + 1;
        let w = nv + 2 * r;
        // Occupied span of every row of every brick layer (bounding the row's occupied bricks,
        // one per row of bricks), and the same over the rows ±pad_v grown by pad_u: where the
        // density of a segment ending in that layer can be non-zero.
        let layers = bd[g.a];
        let mut occ_rows = vec![PSpan::EMPTY; layers * w];
        let mut dens_rows = vec![PSpan::EMPTY; layers * nv];
        let mut layer_any = vec![false; layers];
        for l in 0..layers {
            let rows = &mut occ_rows[l * w..(l + 1) * w];
            for bv in 0..nbv {
                let mut sp = PSpan::EMPTY;
                for bu in 0..nbu {
                    if bricks[(l * nbv + bv) * nbu + bu] {
                        sp = sp.union(PSpan((bu * b) as isize, ((bu + 1) * b).min(g.nu) as isize));
                    }
                }
                layer_any[l] |= !sp.is_empty();
                rows[r + bv * b..r + ((bv + 1) * b).min(nv)].fill(sp);
            }
            for v in 0..nv {
                let mut sp = PSpan::EMPTY;
                for x in &rows[r + v - gv as usize..=r + v + gv as usize] {
                    sp = sp.union(*x);
                }
                dens_rows[l * nv + v] = sp.shift(-gu, gu);
            }
        }
        let layer_of = |p: usize| g.plane(p) / b;
        // Forward: cells whose state can differ from the default (density around, or a
        // stencil reading a non-default cell of the previous plane), row by row.
        let mut fwd = PLAN_BUFS.with(|c| std::mem::take(&mut c.borrow_mut().1));
        fwd.clear();
        fwd.resize(g.na * w, PSpan::EMPTY);
        let mut last = None;
        for p in 0..g.na {
            let l = layer_of(p);
            if layer_any[l] {
                last = Some(p);
            }
            let dens = &dens_rows[l * nv..(l + 1) * nv];
            let (done, rest) = fwd.split_at_mut(p * w);
            let cur = &mut rest[r..r + nv];
            if p == 0 {
                for (c, d) in cur.iter_mut().zip(dens) {
                    *c = d.clamp(nu);
                }
            } else {
                let dprev = &dens_rows[layer_of(p - 1) * nv..][..nv];
                let prev = &done[(p - 1) * w..p * w];
                // Rows v + iv and v + iv + 1 of the previous plane, shifted by the stencil.
                let (a0, a1) = ((r as isize + iv) as usize, (r as isize + iv + 1) as usize);
                let (p0, p1) = (&prev[a0..a0 + nv], &prev[a1..a1 + nv]);
                for v in 0..nv {
                    let sp = dens[v]
                        .union(dprev[v])
                        .union(p0[v].shift(-iu - 1, -iu))
                        .union(p1[v].shift(-iu - 1, -iu));
                    cur[v] = sp.clamp(nu);
                }
            }
        }
        // Backward: only what reaches an occupied cell further on is needed — the occupied
        // cells and the cells their stencils read.
        let mut need = vec![PSpan::EMPTY; w];
        let mut next = vec![PSpan::EMPTY; w];
        for p in (0..g.na).rev() {
            let l = layer_of(p);
            let occr = &occ_rows[l * w + r..][..nv];
            {
                let (a0, a1) = ((r as isize - iv) as usize, (r as isize - iv - 1) as usize);
                let (n0, n1) = (&need[a0..a0 + nv], &need[a1..a1 + nv]);
                for v in 0..nv {
                    let sp = occr[v].union(n0[v].shift(iu, iu + 1)).union(n1[v].shift(iu, iu + 1));
                    next[r + v] = sp.clamp(nu);
                }
            }
            std::mem::swap(&mut need, &mut next);
            for (s, n) in fwd[p * w + r..][..nv].iter_mut().zip(&need[r..r + nv]) {
                *s = s.intersect(*n);
            }
        }
        // Bounding rectangle of each plane's spans.
        let state: Vec<Rect> = (0..g.na)
            .map(|p| {
                let rows = &fwd[p * w + r..][..nv];
                let Some(v0) = rows.iter().position(|s| !s.is_empty()) else { return Rect::EMPTY };
                let v1 = nv - rows.iter().rev().position(|s| !s.is_empty()).unwrap_or(0);
                let (mut u0, mut u1) = (PE, -PE);
                for s in &rows[v0..v1] {
                    u0 = u0.min(s.0);
                    u1 = u1.max(s.1);
                }
                Rect { u0, u1, v0: v0 as isize, v1: v1 as isize }
            })
            .collect();
        let gather = Plan::gather_rects(g, &state, gu, gv);
        // Per row of the gather rectangle, the cells read: a stencil of row v reads rows
        // v − pad_v ..= v + pad_v, cells of its span grown by pad_u, of its own plane and of
        // the previous one.
        let mut gather_spans = span_buf(g.na * nv);
        // The window of 2·pad_v + 1 rows (pad_v is 1 or 2) as unions of three-row windows.
        let mut pair = vec![PSpan::EMPTY; w];
        let mut three = vec![PSpan::EMPTY; w];
        for p in 0..last.map_or(0, |l| l + 1) {
            let a = &fwd[p * w + r..][..nv];
            if p + 1 < g.na {
                let b = &fwd[(p + 1) * w + r..][..nv];
                for ((x, s), t) in pair[r..r + nv].iter_mut().zip(a).zip(b) {
                    *x = s.union(*t);
                }
            } else {
                pair[r..r + nv].copy_from_slice(a);
            }
            for v in r - 1..r + nv + 1 {
                three[v] = pair[v - 1].union(pair[v]).union(pair[v + 1]);
            }
            let out = &mut gather_spans[p * nv..(p + 1) * nv];
            if gv == 1 {
                for (o, t) in out.iter_mut().zip(&three[r..r + nv]) {
                    *o = t.shift(-gu, gu).clamp(nu).span();
                }
            } else if gv == 2 {
                let (lo, hi) = (&three[r - 1..r - 1 + nv], &three[r + 1..r + 1 + nv]);
                for ((o, x), y) in out.iter_mut().zip(lo).zip(hi) {
                    *o = x.union(*y).shift(-gu, gu).clamp(nu).span();
                }
            } else {
                // |δv| rounded just above 1 (ties between axes): any width.
                for v in 0..nv {
                    let mut sp = PSpan::EMPTY;
                    for x in &pair[r + v - gv as usize..=r + v + gv as usize] {
                        sp = sp.union(*x);
                    }
                    out[v] = sp.shift(-gu, gu).clamp(nu).span();
                }
            }
        }
        let mut spans = span_buf(0);
        spans.extend((0..g.na).flat_map(|p| fwd[p * w + r..][..nv].iter().map(|s| s.span())));
        PLAN_BUFS.with(|c| c.borrow_mut().1 = fwd);
        let mut row_work = vec![1usize; nv];
        for p in 0..last.map_or(0, |l| l + 1) {
            for (v, w) in row_work.iter_mut().enumerate() {
                let sp = spans[p * nv + v];
                *w += (sp.1 - sp.0).max(0) as usize;
            }
        }
        let (runs, run_idx) = brick_runs(bricks, nbu);
        Plan { pad_u, pad_v, state, spans, nv, gather, gather_spans, last, nbv, row_work, runs, run_idx }
    }

    /// Per plane, the rectangle its stencils read: its own and the next plane's state, grown
    /// by the stencil's reach (gu, gv) and clamped to the plane.
    fn gather_rects(g: &SweepGeom, state: &[Rect], gu: isize, gv: isize) -> Vec<Rect> {
        (0..g.na)
            .map(|p| {
                let next = if p + 1 < g.na { state[p + 1] } else { Rect::EMPTY };
                state[p].union(next).grow(gu, gv).clamp(g.nu, g.nv)
            })
            .collect()
    }

    /// The plan as first written (per-span branches): [`Self::new`] must equal it.
    #[cfg(test)]
    fn new_reference(g: &SweepGeom, occ: &Occupancy, bricks: &[bool]) -> Plan {
        let pad_u = g.du.abs().ceil() as usize + 1;
        let pad_v = g.dv.abs().ceil() as usize + 1;
        let b = occ.brick;
        let bd = occ.bdims.as_array();
        let (nbu, nbv) = (bd[g.u], bd[g.v]);
        let (nu, nv) = (g.nu as isize, g.nv as isize);
        let (iu, iv) = Stencil::int_part(g.du, g.dv);
        let (gu, gv) = (pad_u as isize, pad_v as isize);
        // Occupied span of every row of every brick layer (bounding the row's occupied bricks),
        // and the same grown by the stencils' reach (rows ±pad_v, cells ±pad_u): where the
        // density of a segment ending in that layer can be non-zero.
        let layers = bd[g.a];
        let mut occ_rows = vec![Span::EMPTY; layers * g.nv];
        let mut dens_rows = vec![Span::EMPTY; layers * g.nv];
        for l in 0..layers {
            for v in 0..g.nv {
                let bv = v / b;
                let mut sp = Span::EMPTY;
                for bu in 0..nbu {
                    if bricks[(l * nbv + bv) * nbu + bu] {
                        sp = sp.union(Span((bu * b) as isize, ((bu + 1) * b).min(g.nu) as isize));
                    }
                }
                occ_rows[l * g.nv + v] = sp;
            }
            for v in 0..nv {
                let mut sp = Span::EMPTY;
                for w in (v - gv).max(0)..(v + gv + 1).min(nv) {
                    sp = sp.union(occ_rows[l * g.nv + w as usize]);
                }
                dens_rows[l * g.nv + v as usize] = sp.grow(gu);
            }
        }
        let layer_of = |p: usize| g.plane(p) / b;
        // Forward: cells whose state can differ from the default (density around, or a
        // stencil reading a non-default cell of the previous plane), row by row.
        let mut spans = vec![Span::EMPTY; g.na * g.nv];
        let mut last = None;
        for p in 0..g.na {
            let l = layer_of(p);
            if (0..g.nv).any(|v| !occ_rows[l * g.nv + v].is_empty()) {
                last = Some(p);
            }
            for v in 0..nv {
                let mut sp = dens_rows[l * g.nv + v as usize];
                if p > 0 {
                    sp = sp.union(dens_rows[layer_of(p - 1) * g.nv + v as usize]);
                    for w in [v + iv, v + iv + 1] {
                        if (0..nv).contains(&w) {
                            let prev = spans[(p - 1) * g.nv + w as usize];
                            sp = sp.union(prev.shift(-iu - 1, -iu));
                        }
                    }
                }
                spans[p * g.nv + v as usize] = sp.clamp(nu);
            }
        }
        // Backward: only what reaches an occupied cell further on is needed — the occupied
        // cells and the cells their stencils read.
        let mut need = vec![Span::EMPTY; g.nv];
        let mut next = vec![Span::EMPTY; g.nv];
        for p in (0..g.na).rev() {
            let l = layer_of(p);
            for r in 0..nv {
                let mut sp = occ_rows[l * g.nv + r as usize];
                for w in [r - iv, r - iv - 1] {
                    if (0..nv).contains(&w) {
                        sp = sp.union(need[w as usize].shift(iu, iu + 1));
                    }
                }
                next[r as usize] = sp.clamp(nu);
            }
            std::mem::swap(&mut need, &mut next);
            for v in 0..g.nv {
                let s = &mut spans[p * g.nv + v];
                *s = s.intersect(need[v]);
            }
        }
        // Bounding rectangle of each plane's spans.
        let state: Vec<Rect> = (0..g.na)
            .map(|p| {
                let mut r = Rect::EMPTY;
                for v in 0..g.nv {
                    let sp = spans[p * g.nv + v];
                    if !sp.is_empty() {
                        r = r.union(Rect { u0: sp.0, u1: sp.1, v0: v as isize, v1: v as isize + 1 });
                    }
                }
                r
            })
            .collect();
        let gather = Plan::gather_rects(g, &state, gu, gv);
        // Per row of the gather rectangle, the cells read: a stencil of row v reads rows
        // v − pad_v ..= v + pad_v, cells of its span grown by pad_u, of its own plane and of
        // the previous one.
        let mut gather_spans = vec![Span::EMPTY; g.na * g.nv];
        for p in 0..last.map_or(0, |l| l + 1) {
            let rows = |p: usize, v: usize| if p < g.na { spans[p * g.nv + v] } else { Span::EMPTY };
            for w in 0..nv {
                let mut sp = Span::EMPTY;
                for v in (w - gv).max(0)..(w + gv + 1).min(nv) {
                    sp = sp.union(rows(p, v as usize)).union(rows(p + 1, v as usize));
                }
                gather_spans[p * g.nv + w as usize] = sp.grow(gu).clamp(nu);
            }
        }
        let mut row_work = vec![1usize; g.nv];
        for p in 0..last.map_or(0, |l| l + 1) {
            for (v, w) in row_work.iter_mut().enumerate() {
                let sp = spans[p * g.nv + v];
                *w += (sp.1 - sp.0).max(0) as usize;
            }
        }
        let (runs, run_idx) = brick_runs(bricks, nbu);
        Plan {
            pad_u,
            pad_v,
            state,
            spans,
            nv: g.nv,
            gather,
            gather_spans,
            last,
            nbv,
            row_work,
            runs,
            run_idx,
        }
    }
}

/// Occupied rectangle (plane cells) of every brick layer along the sweep axis.
pub(crate) fn layer_rects(g: &SweepGeom, occ: &Occupancy, dims: Dims) -> Vec<Rect> {
    let b = occ.brick;
    let bd = occ.bdims.as_array();
    let n = dims.as_array();
    (0..bd[g.a])
        .map(|l| {
            let mut r = Rect::EMPTY;
            for bv in 0..bd[g.v] {
                for bu in 0..bd[g.u] {
                    let mut c = [0; 3];
                    c[g.a] = l;
                    c[g.u] = bu;
                    c[g.v] = bv;
                    if occ.max[occ.bdims.index(c[0], c[1], c[2])] > 0.0 {
                        let (u0, v0) = ((bu * b) as isize, (bv * b) as isize);
                        r = r.union(Rect {
                            u0,
                            u1: ((bu + 1) * b).min(n[g.u]) as isize,
                            v0,
                            v1: ((bv + 1) * b).min(n[g.v]) as isize,
                        });
                    }
                }
            }
            r
        })
        .collect()
}

struct Ctx<'a> {
    g: SweepGeom,
    plan: &'a Plan,
    grid: &'a DensityGrid,
    occ: &'a Occupancy,
    w: usize,
    pu: usize,
    pv: usize,
    st_prev: Stencil,
    st_half: Stencil,
    tau_scale: f32,
    default: f32,
    strides: [usize; 3],
    accumulate: bool,
    last: usize,
    /// Plane buffers in the state ring.
    ring: usize,
    /// Prefetch the next plane's density and output rows (large grids only).
    prefetch: bool,
}

/// What the workers of one sweep share: bands of rows, per band the planes finished
/// (`progress`) and the next plane to take (`claimed`), the state ring, per band three density
/// buffers, and the outputs.
struct Work<const N: usize> {
    bands: Vec<(isize, isize)>,
    progress: Vec<AtomicUsize>,
    claimed: Vec<AtomicUsize>,
    state: Vec<Shared>,
    rho: Vec<[Shared; 3]>,
    outs: [Shared; N],
}

/// Rows `[v0, v1)` of a band of work split over `n` workers.
pub(crate) fn band(v0: isize, v1: isize, wk: usize, n: usize) -> (isize, isize) {
    let len = (v1 - v0).max(0) as usize;
    (v0 + (len * wk / n) as isize, v0 + (len * (wk + 1) / n) as isize)
}

impl Ctx<'_> {
    #[inline]
    fn pidx(&self, u: isize, v: isize) -> usize {
        (u + self.pu as isize) as usize + (v + self.pv as isize) as usize * self.w
    }

    /// Copy the density of visited plane `p` over its gather rectangle, rows [lo, hi) only,
    /// into this worker's own buffer.
    /// Rows of visited plane `p`'s gather rectangle within [lo, hi) (empty: v0 ≥ v1).
    #[inline]
    fn gather_rows(&self, p: usize, lo: isize, hi: isize) -> (isize, isize) {
        let r = self.plan.gather[p];
        if r.is_empty() {
            (0, 0)
        } else {
            (r.v0.max(lo), r.v1.min(hi))
        }
    }

    /// Prefetch row `v` of visited plane `p`: its density over the gather rectangle, and its
    /// outputs over the computed span (contiguous rows only: u along x).
    #[inline(always)]
    fn prefetch_row<const N: usize>(&self, p: usize, v: isize, outs: &[Shared; N]) {
        let su = self.strides[self.g.u];
        if su != 1 {
            return;
        }
        let q = self.g.plane(p);
        let row = q * self.strides[self.g.a] + v as usize * self.strides[self.g.v];
        let gs = self.plan.gather_spans[p * self.plan.nv + v as usize];
        if !gs.is_empty() {
            prefetch(&self.grid.data, row + gs.0 as usize, row + gs.1 as usize);
        }
        let sp = if v >= self.plan.state[p].v0 && v < self.plan.state[p].v1 {
            self.plan.span(p, v)
        } else {
            Span::EMPTY
        };
        if !sp.is_empty() {
            for o in outs {
                o.prefetch(row + sp.0 as usize, row + sp.1 as usize);
            }
        }
    }

    fn gather(&self, p: usize, buf: &Shared, lo: isize, hi: isize) {
        let r = self.plan.gather[p];
        if r.is_empty() {
            return;
        }
        let q = self.g.plane(p);
        let (v0, v1) = (r.v0.max(lo), r.v1.min(hi));
        let sa = self.strides[self.g.a];
        let su = self.strides[self.g.u];
        let sv = self.strides[self.g.v];
        let data = &self.grid.data;
        for v in v0..v1 {
            let gs = self.plan.gather_spans[p * self.plan.nv + v as usize];
            if gs.is_empty() {
                continue;
            }
            let start = self.pidx(gs.0, v);
            // SAFETY: the buffer is this worker's own.
            let dst = unsafe { buf.slice(start, (gs.1 - gs.0) as usize) };
            let base = q * sa + v as usize * sv + gs.0 as usize * su;
            if su == 1 {
                dst.copy_from_slice(&data[base..base + dst.len()]);
            } else {
                for (t, d) in dst.iter_mut().enumerate() {
                    *d = data[base + t * su];
                }
            }
        }
    }

    /// One worker of the sweep: rows `bands[wk]` of every plane. A cell's stencil reads rows
    /// v + iv and v + iv + 1 of the previous plane, iv = ⌊δv⌋ ∈ {−1, 0, 1} (|δv| ≤ 1), so every
    /// band depends on one neighbour band only (the higher one for iv ≥ 0, else the lower one):
    /// the workers form a pipeline. A worker starts plane p once its upstream neighbour has
    /// finished plane p − 1, and reuses a buffer of the state ring once its downstream
    /// neighbour no longer reads it — no barrier, and a worker may run up to `ring − 2` planes
    /// ahead. Every cell is computed by the same arithmetic whatever the bands.
    #[allow(clippy::too_many_arguments)]
    fn worker<F, E, const N: usize>(&self, me: usize, work: &Work<N>, step: &F, emit: &E)
    where
        F: Fn(f32, f32) -> f32 + Sync,
        E: Fn(f32) -> [f32; N] + Sync,
    {
        #[cfg(target_arch = "x86_64")]
        if use_avx512() {
            // SAFETY: the CPU has AVX-512F; no FMA, so the same bits as the other builds.
            return unsafe { self.worker_avx512(me, work, step, emit) };
        }
        #[cfg(target_arch = "x86_64")]
        if use_avx2() {
            // SAFETY: the CPU has AVX2. No FMA is enabled, so results are bit-identical to
            // the portable path (Rust never contracts a·b + c on its own).
            return unsafe { self.worker_avx2(me, work, step, emit) };
        }
        self.worker_body(me, work, step, emit)
    }

    /// [`Self::worker_body`] compiled for AVX-512 (16 lanes: half the instructions of the row
    /// kernels and the emission's exponential; −11 % CPU at 256³ on one thread, −18 % on two).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn worker_avx512<F, E, const N: usize>(&self, me: usize, work: &Work<N>, step: &F, emit: &E)
    where
        F: Fn(f32, f32) -> f32 + Sync,
        E: Fn(f32) -> [f32; N] + Sync,
    {
        self.worker_body(me, work, step, emit)
    }

    /// [`Self::worker_body`] compiled for AVX2 (8 lanes instead of SSE2's 4).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn worker_avx2<F, E, const N: usize>(&self, me: usize, work: &Work<N>, step: &F, emit: &E)
    where
        F: Fn(f32, f32) -> f32 + Sync,
        E: Fn(f32) -> [f32; N] + Sync,
    {
        self.worker_body(me, work, step, emit)
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn worker_body<F, E, const N: usize>(&self, me: usize, work: &Work<N>, step: &F, emit: &E)
    where
        F: Fn(f32, f32) -> f32 + Sync,
        E: Fn(f32) -> [f32; N] + Sync,
    {
        // A worker runs its own band's planes in order while their dependencies (the upstream
        // band's previous plane, the downstream band's use of the ring buffer) are taken by
        // someone; when one is not — its band's worker has not started, or was descheduled
        // before taking it — it takes the lowest plane nobody has taken (whose dependencies
        // are all taken: planes are taken in an order one worker alone could run), so no
        // worker ever waits for a plane nobody runs. With its own band done it takes only
        // planes that are ready now, so it does not trade planes with a partner that is
        // keeping up (their rows would move between the cores' caches).
        loop {
            let Some((p, b)) = self.next_plane(me, work) else { return };
            if work.claimed[b].compare_exchange(p, p + 1, Ordering::AcqRel, Ordering::Relaxed).is_ok() {
                self.plane(p, b, work, step, emit);
            }
        }
    }

    /// The plane (p, band) worker `me` should try to take next, or None when it is done.
    fn next_plane<const N: usize>(&self, me: usize, work: &Work<N>) -> Option<(usize, usize)> {
        let n = work.bands.len();
        let k = self.ring;
        let claimed = |b: usize| work.claimed[b].load(Ordering::Acquire);
        let own = claimed(me);
        let (up, down) = self.neighbours(me, n);
        if own <= self.last {
            let untaken = up.is_some_and(|u| claimed(u) < own)
                || down.is_some_and(|d| claimed(d) < (own + 2).saturating_sub(k));
            if !untaken {
                return Some((own, me));
            }
        }
        let mut pick: Option<(usize, usize)> = None;
        for b in 0..n {
            let p = claimed(b);
            if p <= self.last && pick.is_none_or(|(q, _)| p < q) {
                pick = Some((p, b));
            }
        }
        let (p, b) = pick?;
        if own > self.last {
            let (up, down) = self.neighbours(b, n);
            let done = |b: usize, p: usize| work.progress[b].load(Ordering::Acquire) >= p;
            let ready = done(b, p)
                && up.is_none_or(|u| done(u, p))
                && down.is_none_or(|d| done(d, (p + 2).saturating_sub(k)));
            if !ready {
                return None;
            }
        }
        Some((p, b))
    }

    /// The band band `b` reads (upstream) and the band reading it (downstream), of `n` bands.
    #[inline]
    fn neighbours(&self, b: usize, n: usize) -> (Option<usize>, Option<usize>) {
        let (_, iv) = Stencil::int_part(self.g.du, self.g.dv);
        if iv >= 0 {
            ((b + 1 < n).then_some(b + 1), b.checked_sub(1))
        } else {
            (b.checked_sub(1), (b + 1 < n).then_some(b + 1))
        }
    }

    /// Plane `p` of band `b`: its rows of the state, its outputs, and the next plane's density
    /// rows the band reads (into the band's own buffers).
    #[inline(always)]
    fn plane<F, E, const N: usize>(&self, p: usize, wk: usize, work: &Work<N>, step: &F, emit: &E)
    where
        F: Fn(f32, f32) -> f32 + Sync,
        E: Fn(f32) -> [f32; N] + Sync,
    {
        let (bands, progress, state, rho, outs) =
            (&work.bands, &work.progress, &work.state, &work.rho[wk], &work.outs);
        let (b0, b1) = bands[wk];
        // Upstream: the band this one reads; downstream: the band reading this one.
        let (up, down) = self.neighbours(wk, bands.len());
        // Density rows this band's stencils read: own rows and two beyond on either side.
        let (g0, g1) = (b0 - self.pv as isize - 2, b1 + self.pv as isize + 2);
        let k = self.ring;
        // The band's previous plane (perhaps run by another worker).
        wait_for(&progress[wk], p);
        if p == 0 {
            self.gather(0, &rho[0], g0, g1);
        }
        {
            if let Some(u) = up {
                wait_for(&progress[u], p);
            }
            if let Some(d) = down {
                wait_for(&progress[d], (p + 2).saturating_sub(k));
            }
            let cur = &state[p % k];
            let prev = &state[(p + k - 1) % k];
            let r_cur = &rho[p % 3];
            let r_prev = &rho[(p + 2) % 3];
            let r = self.plan.state[p];
            let old = if p >= k { self.plan.state[p - k] } else { Rect::EMPTY };
            let rows = r.union(old);
            let (v0, v1) = (rows.v0.max(b0), rows.v1.min(b1));
            // Prefetch what the next plane reads from memory (its density rows) and writes
            // (its output rows), spread over this plane's rows: the short rows of a sweep are
            // too short for the hardware prefetchers. Only for grids beyond
            // `PREFETCH_MIN_CELLS` (measured: −10 % at 256³, +3 % at 128³, whose volumes stay
            // in the last-level cache between updates).
            let (n0, n1) =
                if p < self.last && self.prefetch { self.gather_rows(p + 1, g0, g1) } else { (0, 0) };
            for v in n0..n1.min(v0) {
                self.prefetch_row(p + 1, v, outs);
            }
            for v in n0.max(v1.max(v0))..n1 {
                self.prefetch_row(p + 1, v, outs);
            }
            for v in v0..v1 {
                if v >= n0 && v < n1 {
                    self.prefetch_row(p + 1, v, outs);
                }
                let new = if v >= r.v0 && v < r.v1 { self.plan.span(p, v) } else { Span::EMPTY };
                // Restore the default where plane p − ring left values (this buffer held it),
                // only where the new span will not overwrite it anyway.
                let was = if v >= old.v0 && v < old.v1 { self.plan.span(p - k, v) } else { Span::EMPTY };
                if !was.is_empty() {
                    let parts = if new.is_empty() {
                        [(was.0, was.1), (0, 0)]
                    } else {
                        [(was.0, was.1.min(new.0)), (was.0.max(new.1), was.1)]
                    };
                    for (a, b) in parts {
                        if a < b {
                            // SAFETY: row v of `cur` belongs to this worker.
                            let row = unsafe { cur.slice(self.pidx(a, v), (b - a) as usize) };
                            row.fill(self.default);
                        }
                    }
                }
                if !new.is_empty() {
                    let span = Rect { u0: new.0, u1: new.1, v0: v, v1: v + 1 };
                    self.row(p, v, span, cur, prev, r_cur, r_prev, outs, step, emit);
                }
            }
            if p < self.last {
                self.gather(p + 1, &rho[(p + 1) % 3], g0, g1);
            }
            progress[wk].store(p + 1, Ordering::Release);
        }
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn row<F, E, const N: usize>(
        &self,
        p: usize,
        v: isize,
        r: Rect,
        cur: &Shared,
        prev: &Shared,
        r_cur: &Shared,
        r_prev: &Shared,
        outs: &[Shared; N],
        step: &F,
        emit: &E,
    ) where
        F: Fn(f32, f32) -> f32 + Sync,
        E: Fn(f32) -> [f32; N] + Sync,
    {
        let len = (r.u1 - r.u0) as usize;
        let c0 = self.pidx(r.u0, v);
        // SAFETY: `cur` row v is this worker's; the other planes are read-only in this phase.
        let out = unsafe { cur.slice(c0, len) };
        let (sp, hp) = (self.st_prev, self.st_half);
        let rc = unsafe { r_cur.all() };
        let rc_row = &rc[c0..c0 + len];
        if p == 0 {
            // First plane: the half segment from the centre to the box face, in the clamped
            // outer half cell (density constant along the axis): trapezoid in the plane.
            let half = 0.25 * self.tau_scale;
            let (h0, h1) = hp.rows(rc, c0, len);
            first_row(out, [h0, h1], rc_row, [hp.fu, hp.fv], half, self.default, step);
        } else {
            let rp = unsafe { r_prev.all() };
            // One fused loop over eight shifted rows (bounds checks hoisted by the slicing).
            // SAFETY: the two state rows read are final (this band's, or its upstream's, which
            // finished this plane before this worker started the next one).
            let (s0, s1) = unsafe { sp.rows_shared(prev, c0, len) };
            let (p0, p1) = sp.rows(rp, c0, len);
            let (q0, q1) = hp.rows(rp, c0, len);
            let (c0r, c1r) = hp.rows(rc, c0, len);
            let k = self.tau_scale * (1.0 / 6.0);
            let taps = [s0, s1, p0, p1, q0, q1, c0r, c1r];
            simpson_row(out, taps, rc_row, [sp.fu, sp.fv, hp.fu, hp.fv], k, step);
        }
        // Emit the cells of occupied bricks.
        let q = self.g.plane(p);
        let b = self.occ.brick;
        let (u0, u1) = (r.u0 as usize, r.u1 as usize);
        let sa = self.strides[self.g.a];
        let su = self.strides[self.g.u];
        let sv = self.strides[self.g.v];
        let bv = v as usize / b;
        // One span per run of consecutive occupied bricks (long loops vectorise; a loop per
        // 8-cell brick ran in its scalar remainder), from the plan's runs of the brick row.
        let brow = (q / b) * self.plan.nbv + bv;
        let (r0, r1) = (self.plan.run_idx[brow] as usize, self.plan.run_idx[brow + 1] as usize);
        for &(s, e) in &self.plan.runs[r0..r1] {
            let (s, e) = (s as usize * b, e as usize * b);
            if e <= u0 {
                continue;
            }
            if s >= u1 {
                break;
            }
            let (lo, hi) = (s.max(u0), e.min(u1));
            {
                let first = q * sa + lo * su + v as usize * sv;
                let src = &out[lo - u0..hi - u0];
                if su == 1 {
                    // Contiguous spans, one per output, written in one loop (emit once per cell).
                    // SAFETY: each cell of the volume is emitted by exactly one worker once.
                    let dst: [&mut [f32]; N] = outs.each_ref().map(|o| unsafe { o.slice(first, src.len()) });
                    if self.accumulate {
                        emit_span::<E, N, true>(src, dst, emit);
                    } else {
                        emit_span::<E, N, false>(src, dst, emit);
                    }
                } else {
                    for (t, &x) in src.iter().enumerate() {
                        let vals = emit(x);
                        for (o, val) in outs.iter().zip(vals) {
                            // SAFETY: as above.
                            unsafe { o.write(first + t * su, val, self.accumulate) };
                        }
                    }
                }
            }
        }
    }
}

// The row kernels take their rows as slice arguments: inlined, they keep the arguments'
// no-alias scopes, so LLVM knows the output row overlaps none of the rows it reads (the
// buffers behind [`Shared`] are raw pointers) and vectorises with no runtime overlap checks
// and no scalar epilogue of 1–8 cells. Same arithmetic per cell, in the same order.

/// First plane: the half segment from the centre to the box face, trapezoid in the plane
/// (`rc` the cells' density, `h` the two rows of the half-offset tap).
#[inline(always)]
fn first_row<F>(out: &mut [f32], h: [&[f32]; 2], rc: &[f32], f: [f32; 2], half: f32, default: f32, step: &F)
where
    F: Fn(f32, f32) -> f32 + Sync,
{
    let len = out.len();
    let [h0, h1] = h;
    let (h0, h1, rc) = (&h0[..len + 1], &h1[..len + 1], &rc[..len]);
    for t in 0..len {
        let rh = bil(h0, h1, t, f[0], f[1]);
        out[t] = step(default, half * (rc[t] + rh));
    }
}

/// One row of a plane after the first: the state resampled from the previous plane
/// (`taps[0..2]`), and Simpson's rule on the segment — the previous plane's density at the
/// full offset (`taps[2..4]`), the midpoint blending both planes at the half offset
/// (`taps[4..8]`), and the cells' own density `rc`. `f` = the full and half offsets' weights.
#[inline(always)]
fn simpson_row<F>(out: &mut [f32], taps: [&[f32]; 8], rc: &[f32], f: [f32; 4], k: f32, step: &F)
where
    F: Fn(f32, f32) -> f32 + Sync,
{
    let len = out.len();
    let [s0, s1, p0, p1, q0, q1, c0r, c1r] = taps;
    let (s0, s1, p0, p1) = (&s0[..len + 1], &s1[..len + 1], &p0[..len + 1], &p1[..len + 1]);
    let (q0, q1, c0r, c1r) = (&q0[..len + 1], &q1[..len + 1], &c0r[..len + 1], &c1r[..len + 1]);
    let rc = &rc[..len];
    if len < CHUNK {
        let taps = [s0, s1, p0, p1, q0, q1, c0r, c1r];
        for t in 0..len {
            out[t] = simpson_cell(taps, rc[t], t, f, k, step);
        }
        return;
    }
    // Whole chunks of CHUNK cells (one AVX-512 vector) over fixed-size copies of the rows (no
    // bounds checks or spills inside a chunk), the last chunk overlapping the one before when
    // `len` is not a multiple: every cell is a function of the rows read only (`out` is none
    // of them), so a cell computed twice stores the same value — and no scalar remainder of
    // up to 15 cells. The same arithmetic per cell as the short loop above (bit-identical);
    // −27 % CPU at 256³ and 128³ against that loop over the whole row.
    let mut t0 = 0;
    loop {
        let (s0, s1, p0, p1) = (chunk(s0, t0), chunk(s1, t0), chunk(p0, t0), chunk(p1, t0));
        let (q0, q1, c0r, c1r) = (chunk(q0, t0), chunk(q1, t0), chunk(c0r, t0), chunk(c1r, t0));
        let rcc: [f32; CHUNK] = rc[t0..t0 + CHUNK].try_into().expect("a chunk");
        let taps = [&s0[..], &s1, &p0, &p1, &q0, &q1, &c0r, &c1r];
        let mut o = [0.0f32; CHUNK];
        for j in 0..CHUNK {
            o[j] = simpson_cell(taps, rcc[j], j, f, k, step);
        }
        out[t0..t0 + CHUNK].copy_from_slice(&o);
        if t0 + CHUNK == len {
            break;
        }
        t0 = (t0 + CHUNK).min(len - CHUNK);
    }
}

/// Cell `t` of [`simpson_row`] from its eight tap rows (s0, s1, ρ0, ρ1, q0, q1, c0, c1) and
/// rc = its own cell's density: Simpson over the segment — ends and midpoint, the midpoint
/// blending the two planes equally — then `step`. One function for both of the row's loops
/// (a function, not a closure, for the reason [`chunk`] gives).
#[inline(always)]
fn simpson_cell<F>(taps: [&[f32]; 8], rc: f32, t: usize, f: [f32; 4], k: f32, step: &F) -> f32
where
    F: Fn(f32, f32) -> f32,
{
    let [s0, s1, p0, p1, q0, q1, c0r, c1r] = taps;
    let [fu, fv, hu, hv] = f;
    let s_in = bil(s0, s1, t, fu, fv);
    let rho_in = bil(p0, p1, t, fu, fv);
    let mid = bil(q0, q1, t, hu, hv) + bil(c0r, c1r, t, hu, hv);
    step(s_in, k * (rho_in + 2.0 * mid + rc))
}

/// Cells per chunk of the row kernels: one AVX-512 vector (two AVX2, four SSE2 ones).
const CHUNK: usize = 16;

/// The CHUNK + 1 values of a tap row from `t0` (a function, not a closure: the closures of a
/// `target_feature` function are compiled without its features and may stay out of line).
#[inline(always)]
fn chunk(r: &[f32], t0: usize) -> [f32; CHUNK + 1] {
    r[t0..t0 + CHUNK + 1].try_into().expect("a chunk")
}

/// `dst[k][t] = emit(src[t])[k]` (or `+=` with `ADD`) over a span of cells.
///
/// For one output the loop runs over zipped slices: indexed through the array of output
/// slices, the vector loop kept a scalar epilogue of 1–8 cells (the stores' bounds checks), so
/// every brick-aligned run (8·m cells) sent its last brick through the scalar exponential. Each cell is the same function of its own
/// input either way.
#[inline(always)]
pub(crate) fn emit_span<E, const N: usize, const ADD: bool>(src: &[f32], dst: [&mut [f32]; N], emit: &E)
where
    E: Fn(f32) -> [f32; N] + Sync,
{
    if N == 1 && !ADD && src.len() >= CHUNK {
        // Whole chunks, the last one overlapping (as in `simpson_row`: storing a cell's value
        // twice is harmless when not accumulating).
        let d = &mut dst[0][..src.len()];
        let len = src.len();
        let mut t0 = 0;
        loop {
            let o: &mut [f32; CHUNK] = (&mut d[t0..t0 + CHUNK]).try_into().expect("a chunk");
            let x: &[f32; CHUNK] = src[t0..t0 + CHUNK].try_into().expect("a chunk");
            for (o, &x) in o.iter_mut().zip(x) {
                *o = emit(x)[0];
            }
            if t0 + CHUNK == len {
                break;
            }
            t0 = (t0 + CHUNK).min(len - CHUNK);
        }
    } else if N == 1 {
        for (d, &x) in dst[0].iter_mut().zip(src) {
            let v = emit(x)[0];
            if ADD {
                *d += v;
            } else {
                *d = v;
            }
        }
    } else {
        for (t, &x) in src.iter().enumerate() {
            let v = emit(x);
            for k in 0..N {
                if ADD {
                    dst[k][t] += v[k];
                } else {
                    dst[k][t] = v[k];
                }
            }
        }
    }
}

/// Prefetch (into all cache levels) the cache lines of `data[a..b]`; a hint only.
#[inline(always)]
pub(crate) fn prefetch(data: &[f32], a: usize, b: usize) {
    let b = b.min(data.len());
    let mut i = a;
    while i < b {
        prefetch_ptr(data.as_ptr().wrapping_add(i));
        i += 16;
    }
    if a < b {
        prefetch_ptr(data.as_ptr().wrapping_add(b - 1));
    }
}

#[inline(always)]
fn prefetch_ptr(p: *const f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults and has no architectural effect; SSE is baseline.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p as *const i8)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Bilinear tap t of two rows.
#[inline(always)]
fn bil(r0: &[f32], r1: &[f32], t: usize, fu: f32, fv: f32) -> f32 {
    let a = r0[t] + fu * (r0[t + 1] - r0[t]);
    let b = r1[t] + fu * (r1[t + 1] - r1[t]);
    a + fv * (b - a)
}

/// A buffer shared by the sweep's workers, each writing only its own rows (or cells) per phase,
/// with a barrier between phases.
pub(crate) struct Shared {
    ptr: *mut f32,
    len: usize,
}

// SAFETY: access is partitioned between workers and phases are separated by the barrier.
unsafe impl Send for Shared {}
unsafe impl Sync for Shared {}

impl Shared {
    pub(crate) fn new(s: &mut [f32]) -> Shared {
        Shared { ptr: s.as_mut_ptr(), len: s.len() }
    }
    /// # Safety
    /// No other worker accesses `[start, start+len)` during the current phase.
    #[allow(clippy::mut_from_ref)]
    pub(crate) unsafe fn slice(&self, start: usize, len: usize) -> &mut [f32] {
        assert!(start + len <= self.len);
        // SAFETY: in bounds (checked); exclusivity is the caller's promise.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), len) }
    }
    /// # Safety
    /// No worker writes `[start, start+len)` while the slice lives.
    pub(crate) unsafe fn slice_ro(&self, start: usize, len: usize) -> &[f32] {
        assert!(start + len <= self.len);
        // SAFETY: in bounds (checked); no concurrent writes is the caller's promise.
        unsafe { std::slice::from_raw_parts(self.ptr.add(start), len) }
    }
    /// Prefetch cells [a, b) (clipped to the buffer); a hint, no access.
    #[inline(always)]
    pub(crate) fn prefetch(&self, a: usize, b: usize) {
        let b = b.min(self.len);
        let mut i = a;
        while i < b {
            prefetch_ptr(self.ptr.wrapping_add(i));
            i += 16;
        }
        if a < b {
            prefetch_ptr(self.ptr.wrapping_add(b - 1));
        }
    }
    /// # Safety
    /// No worker writes this buffer during the current phase.
    pub(crate) unsafe fn all(&self) -> &[f32] {
        // SAFETY: the caller promises the buffer is read-only in this phase.
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }
    /// # Safety
    /// No other worker accesses cell `i` during the current phase.
    pub(crate) unsafe fn write(&self, i: usize, v: f32, add: bool) {
        assert!(i < self.len);
        // SAFETY: in bounds (checked); exclusivity is the caller's promise.
        unsafe {
            let p = self.ptr.add(i);
            *p = if add { *p + v } else { v };
        }
    }
}

/// Spin (then yield: 2 cores shared by many jobs) until `counter` ≥ `target`.
fn wait_for(counter: &AtomicUsize, target: usize) {
    let mut spins = 0u32;
    while counter.load(Ordering::Acquire) < target {
        spins += 1;
        if spins < 2000 {
            std::hint::spin_loop();
        } else {
            std::thread::yield_now();
        }
    }
}

/// A sense-reversing spin barrier that yields after a short spin (2 cores shared by many jobs).
pub(crate) struct SpinBarrier {
    n: usize,
    count: AtomicUsize,
    generation: AtomicUsize,
}

impl SpinBarrier {
    pub(crate) fn new(n: usize) -> SpinBarrier {
        SpinBarrier { n, count: AtomicUsize::new(0), generation: AtomicUsize::new(0) }
    }
    pub(crate) fn wait(&self) {
        if self.n == 1 {
            return;
        }
        let gen = self.generation.load(Ordering::Acquire);
        if self.count.fetch_add(1, Ordering::AcqRel) + 1 == self.n {
            self.count.store(0, Ordering::Relaxed);
            self.generation.fetch_add(1, Ordering::Release);
        } else {
            let mut spins = 0u32;
            while self.generation.load(Ordering::Acquire) == gen {
                spins += 1;
                if spins < 2000 {
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;
    use nimbus_core::Bbox;

    /// Random bricks of a `n`³ grid filled with density (about `fill` of them).
    fn random_occupancy(n: usize, fill: f32, rng: &mut SplitMix64) -> Occupancy {
        let dims = Dims::new(n, n, n, 8.0).unwrap();
        let mut data = vec![0.0f32; dims.cells()];
        let nb = n.div_ceil(8);
        for bk in 0..nb {
            for bj in 0..nb {
                for bi in 0..nb {
                    if rng.next_f32() < fill {
                        let (i, j, k) =
                            ((bi * 8 + 3).min(n - 1), (bj * 8 + 3).min(n - 1), (bk * 8 + 3).min(n - 1));
                        data[dims.index(i, j, k)] = 0.5;
                    }
                }
            }
        }
        let grid = DensityGrid::from_data(dims, Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap(), data).unwrap();
        Occupancy::build(&grid, 8)
    }

    /// The plan cache returns exactly the plan a fresh planning gives, for the geometry and
    /// occupancy asked — never a stale plan of another occupancy or direction.
    #[test]
    fn cached_plans_equal_fresh_plans() {
        let mut rng = SplitMix64::stream(5, 0x91a, 0, 0);
        let n = 40;
        let occs: Vec<Occupancy> =
            (0..3).map(|i| random_occupancy(n, 0.15 + 0.2 * i as f32, &mut rng)).collect();
        let dims = Dims::new(n, n, n, 8.0).unwrap();
        let h = Vec3::splat(1.0 / n as f32);
        let dirs: Vec<Vec3> = (0..4)
            .map(|_| Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.5, rng.next_f32() - 0.5))
            .collect();
        for round in 0..40 {
            let occ = &occs[(round * 7 + round / 3) % occs.len()];
            let g = SweepGeom::new(dims, h, dirs[(round * 5 + round / 2) % dirs.len()]);
            let cached = plan_for(&g, occ);
            let fresh = Plan::new(&g, occ, &plane_bricks(&g, occ));
            assert_eq!(*cached, fresh, "round {round}");
        }
    }

    /// The branch-free planning equals the plan as first written, for random occupancies
    /// (8³ and 4³ bricks, grids that are not whole bricks) and directions (axis-aligned and
    /// diagonal ones included).
    #[test]
    fn plans_equal_the_reference_planning() {
        let mut rng = SplitMix64::stream(9, 0x91e, 0, 0);
        let mut dirs = vec![
            Vec3::Z,
            -Vec3::X,
            Vec3::new(1.0, 1.0, 1.0),
            Vec3::new(-1.0, 1.0, -1.0),
            Vec3::new(0.0, 1.0, 1.0),
            Vec3::new(-0.4, 0.5, 0.77),
        ];
        dirs.extend(
            (0..10).map(|_| Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.5, rng.next_f32() - 0.5)),
        );
        for (round, dir) in dirs.iter().enumerate() {
            let (nx, ny, nz) = (30 + round % 7, 25 + (round * 3) % 11, 20 + (round * 5) % 13);
            let dims = Dims::new(nx, ny, nz, 8.0).unwrap();
            let mut data = vec![0.0f32; dims.cells()];
            let fill = [0.005, 0.03, 0.2][round % 3];
            for d in data.iter_mut() {
                if rng.next_f32() < fill {
                    *d = rng.next_f32();
                }
            }
            let grid = DensityGrid::from_data(dims, Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap(), data).unwrap();
            for brick in [8, 4] {
                let occ = Occupancy::build(&grid, brick);
                let g = SweepGeom::new(dims, grid.bbox.cell_size(dims), *dir);
                let new = Plan::new(&g, &occ, &plane_bricks(&g, &occ));
                let reference = Plan::new_reference(&g, &occ, &plane_bricks(&g, &occ));
                assert!(new.last.is_some() || fill < 0.01, "round {round}: nothing to light");
                assert_eq!(new, reference, "round {round}, {brick}³ bricks, dir {dir}");
            }
        }
    }

    /// The chunked row kernels (whole chunks, an overlapping last one) give every cell the
    /// per-cell formula's bits, for every row length around the chunk size.
    #[test]
    fn chunked_rows_equal_the_per_cell_formula() {
        let mut rng = SplitMix64::stream(10, 0x91f, 0, 0);
        let step = |prev: f32, tau: f32| (prev + 0.8 * tau).min(1e30);
        for len in (1..80).chain([127, 128, 129, 255]) {
            let rows: Vec<Vec<f32>> = (0..8).map(|_| (0..=len).map(|_| rng.next_f32()).collect()).collect();
            let rc: Vec<f32> = (0..len).map(|_| rng.next_f32()).collect();
            let f = [rng.next_f32(), rng.next_f32(), rng.next_f32(), rng.next_f32()];
            let taps: [&[f32]; 8] = std::array::from_fn(|i| rows[i].as_slice());
            let mut out = vec![f32::NAN; len];
            simpson_row(&mut out, taps, &rc, f, 0.3, &step);
            for t in 0..len {
                let [s0, s1, p0, p1, q0, q1, c0, c1] = taps;
                let s_in = bil(s0, s1, t, f[0], f[1]);
                let rho_in = bil(p0, p1, t, f[0], f[1]);
                let mid = bil(q0, q1, t, f[2], f[3]) + bil(c0, c1, t, f[2], f[3]);
                let want = step(s_in, 0.3 * (rho_in + 2.0 * mid + rc[t]));
                assert_eq!(out[t].to_bits(), want.to_bits(), "len {len}, cell {t}");
            }
            let src: Vec<f32> = (0..len).map(|_| 30.0 * rng.next_f32()).collect();
            let mut dst = vec![f32::NAN; len];
            emit_span::<_, 1, false>(&src, [&mut dst], &|t: f32| [transmittance(t)]);
            let mut acc = vec![1.0f32; len];
            emit_span::<_, 1, true>(&src, [&mut acc], &|t: f32| [transmittance(t)]);
            for t in 0..len {
                assert_eq!(dst[t].to_bits(), transmittance(src[t]).to_bits(), "len {len}, cell {t}");
                assert_eq!(acc[t].to_bits(), (1.0 + transmittance(src[t])).to_bits(), "len {len}, cell {t}");
            }
        }
    }

    /// A split sweep whose other worker never starts (the pool's other thread is blocked until
    /// the sweep is done) is finished by the one that did, with the single-worker result; and
    /// sweeps on 2, 3 and 4 threads equal it too.
    #[test]
    fn a_sweep_finishes_alone_when_its_partner_never_starts() {
        let mut rng = SplitMix64::stream(7, 0x91c, 0, 0);
        let n = 70;
        let dims = Dims::new(n, n - 6, n + 4, 8.0).unwrap();
        let mut data = vec![0.0f32; dims.cells()];
        for d in data.iter_mut() {
            if rng.next_f32() < 0.03 {
                *d = rng.next_f32();
            }
        }
        let grid = DensityGrid::from_data(dims, Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap(), data).unwrap();
        let occ = Occupancy::build(&grid, 8);
        let run = |dir: Vec3| {
            let mut out = vec![0.0; dims.cells()];
            sweep_grid(
                &grid,
                &occ,
                25.0,
                SweepSpec {
                    dir,
                    default: 0.0,
                    step: |prev, tau| (prev + tau).min(1e30),
                    emit: |t| [transmittance(t)],
                    outs: [&mut out],
                    accumulate: false,
                },
            );
            out
        };
        let pool = |t: usize| rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap();
        for dir in [Vec3::new(-0.4, 0.5, 0.77), Vec3::new(0.3, -0.9, 0.2), Vec3::new(0.2, 0.1, -0.9)] {
            let one = serial(|| run(dir));
            set_min_split_area(0);
            let done = std::sync::atomic::AtomicBool::new(false);
            let alone = pool(2).install(|| {
                rayon::join(
                    || {
                        while !done.load(Ordering::Acquire) {
                            std::thread::yield_now();
                        }
                    },
                    || {
                        let out = run(dir);
                        done.store(true, Ordering::Release);
                        out
                    },
                )
                .1
            });
            let many: Vec<Vec<f32>> = [2, 3, 4].map(|t| pool(t).install(|| run(dir))).into();
            set_min_split_area(MIN_SPLIT_AREA);
            assert!(alone == one, "{dir}: a sweep finished alone differs");
            assert!(many.iter().all(|m| *m == one), "{dir}: differs across thread counts");
        }
    }

    /// Sweeps reusing the buffers of earlier sweeps (same layout, other scenes) give what a
    /// sweep on a fresh thread (empty buffer pools) gives.
    #[test]
    fn reused_buffers_give_fresh_results() {
        let mut rng = SplitMix64::stream(8, 0x91d, 0, 0);
        let dims = Dims::new(40, 36, 44, 8.0).unwrap();
        let dir = Vec3::new(0.35, -0.45, 0.8);
        let scenes: Vec<(DensityGrid, Occupancy)> = (0..5)
            .map(|i| {
                let mut data = vec![0.0f32; dims.cells()];
                for d in data.iter_mut() {
                    if rng.next_f32() < 0.01 + 0.02 * i as f32 {
                        *d = 2.0 * rng.next_f32();
                    }
                }
                let grid =
                    DensityGrid::from_data(dims, Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap(), data).unwrap();
                let occ = Occupancy::build(&grid, 8);
                (grid, occ)
            })
            .collect();
        let run = |(grid, occ): &(DensityGrid, Occupancy)| {
            let mut out = vec![0.0; dims.cells()];
            serial(|| {
                sweep_grid(
                    grid,
                    occ,
                    20.0,
                    SweepSpec {
                        dir,
                        default: 0.0,
                        step: |prev, tau| (prev + tau).min(1e30),
                        emit: |t| [t],
                        outs: [&mut out],
                        accumulate: false,
                    },
                )
            });
            out
        };
        let reused: Vec<Vec<f32>> = scenes.iter().map(run).collect();
        for (i, s) in scenes.iter().enumerate() {
            let fresh = std::thread::scope(|t| t.spawn(|| run(s)).join().unwrap());
            assert!(fresh == reused[i], "scene {i}: a sweep on reused buffers differs");
        }
        // With prefetching (a hint only) on this small grid: the same values.
        PREFETCH_MIN.store(0, Ordering::Relaxed);
        let prefetched: Vec<Vec<f32>> = scenes.iter().map(run).collect();
        PREFETCH_MIN.store(PREFETCH_MIN_CELLS, Ordering::Relaxed);
        assert!(prefetched == reused, "prefetching changed a result");
    }

    /// After a sweep its state-ring buffers are all back at the default (the next sweep takes
    /// them without refilling), whatever the occupancy, direction and number of workers.
    #[test]
    fn state_ring_is_left_clean() {
        let mut rng = SplitMix64::stream(6, 0x91b, 0, 0);
        let n = 72;
        let dims = Dims::new(n, n, n, 8.0).unwrap();
        for round in 0..6 {
            let mut data = vec![0.0f32; dims.cells()];
            for d in data.iter_mut() {
                if rng.next_f32() < 0.02 {
                    *d = rng.next_f32();
                }
            }
            let grid =
                DensityGrid::from_data(dims, nimbus_core::Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap(), data)
                    .unwrap();
            let occ = Occupancy::build(&grid, 8);
            let dir = Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.5, rng.next_f32() - 0.5);
            set_min_split_area(if round % 2 == 0 { 0 } else { usize::MAX });
            let mut out = vec![0.0; dims.cells()];
            let default = if round % 3 == 0 { 1.0 } else { 0.0 };
            sweep_grid(
                &grid,
                &occ,
                30.0,
                SweepSpec {
                    dir,
                    default,
                    step: |prev, tau| (prev + tau).min(1e30),
                    emit: |t| [t],
                    outs: [&mut out],
                    accumulate: false,
                },
            );
            CLEAN.with(|c| {
                for (bits, b) in c.borrow().iter() {
                    let v = f32::from_bits(*bits);
                    assert!(
                        b.iter().all(|x| x.to_bits() == v.to_bits()),
                        "round {round}: a dirty ring buffer"
                    );
                }
            });
        }
        set_min_split_area(MIN_SPLIT_AREA);
    }
}
