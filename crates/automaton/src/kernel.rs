//! The word-parallel step: 64 cells per word along x, one z layer at a time.
//!
//! Per layer, f_act and f_ext are ORed into two scratch planes. With the removed boundary and
//! |dx| < 64 every neighbour term is ORed into register accumulators block by
//! block (AVX-512 or AVX2 intrinsics where the CPU has them, see [`Simd`]); otherwise term group
//! by term group (a group is one source row offset (dy, dz) with its x shifts), wrapping for the
//! periodic boundary. Then one pass per word combines eqs. 1–3, 7, 8 with the T_ext countdown
//! (for T_ext = 1 on AVX-512, in the same pass as the stencils: `fused_layer`), the stochastic
//! masks are applied where a field is non-zero, and the layer is shifted by its wind if it moves
//! this step. Threads take whole z slabs of about equal work ([`Balance`]), the same slabs on
//! the same thread every step. [`step`] writes a second state; [`step_in_place`] (what
//! [`crate::Automaton`] uses for the paper's rules) updates one state in place. Both give the
//! same bits on any thread count and instruction set.

use crate::forcing::{bernoulli, ExtMode, Fields};
use crate::rule::{Boundary, RuleSpec};
use crate::State;
use nimbus_core::Dims;
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

/// One source-row offset of a stencil with its x offsets.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Group {
    dy: i32,
    dz: i32,
    dxs: Vec<i32>,
}

fn groups(offsets: &[[i32; 3]]) -> Vec<Group> {
    let mut g: Vec<Group> = Vec::new();
    for &[dx, dy, dz] in offsets {
        match g.iter_mut().find(|g| g.dy == dy && g.dz == dz) {
            Some(g) => {
                if !g.dxs.contains(&dx) {
                    g.dxs.push(dx)
                }
            }
            None => g.push(Group { dy, dz, dxs: vec![dx] }),
        }
    }
    g
}

/// A rule compiled for the kernel.
#[derive(Debug, Clone, PartialEq)]
pub struct Compiled {
    pub spec: RuleSpec,
    act: Vec<Group>,
    ext: Vec<Group>,
    tb: usize,
    simd: Simd,
}

impl Compiled {
    pub fn new(spec: &RuleSpec) -> nimbus_core::Result<Compiled> {
        spec.validate()?;
        Ok(Compiled {
            spec: spec.clone(),
            act: groups(&spec.act_offsets),
            ext: groups(&spec.ext_offsets),
            tb: spec.timer_bits(),
            simd: Simd::detect(),
        })
    }

    /// The same rule on a chosen instruction set (tests compare them all); a set the CPU lacks
    /// falls back to the best one it has.
    pub fn with_simd(mut self, simd: Simd) -> Compiled {
        self.simd = simd.min(Simd::detect());
        self
    }

    pub fn simd(&self) -> Simd {
        self.simd
    }
}

/// The forcing active in one step.
pub struct Active<'a> {
    pub fields: &'a Fields,
    pub ext_mode: ExtMode,
    pub supply: bool,
    /// Keys of hum, act, ext for this step.
    pub keys: [u64; 3],
}

/// Which instruction set the word loops use. All give the same bits; tests run each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Simd {
    /// The default x86-64 build (SSE2).
    Baseline,
    /// AVX2 kernels, chosen at run time when the CPU has AVX2.
    Avx2,
    /// AVX-512 (F, VL, VBMI2) stencil blocks and rule combination, chosen at run time: eight
    /// words per register, x shifts with their carry in one funnel shift (`vpshldvq`), row-end
    /// carries dropped by masked loads, three-input logic in one `vpternlogq`.
    Avx512,
}

impl Simd {
    /// The best set this CPU has.
    pub fn detect() -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx2") {
                let avx512 = has!("avx512f") && has!("avx512vl") && has!("avx512vbmi2");
                return if avx512 { Simd::Avx512 } else { Simd::Avx2 };
            }
        }
        Simd::Baseline
    }
}

/// [`crate::Automaton`] steps grids with fewer words than this on the calling thread: a
/// fork-join (≈ 13 µs) would cost more than the step.
pub const SEQUENTIAL_WORDS: usize = 16 * 1024;

/// One step `src → dst` (same dims and timer bits). `shift[k]` is layer k's wind displacement
/// this step (cells, x and y), all zero for no wind. With `parallel`, z slabs run on the current
/// rayon pool; the result is the same bit for bit either way.
pub fn step(
    c: &Compiled,
    src: &State,
    dst: &mut State,
    forcing: Option<&Active>,
    shift: &[(i64, i64)],
    parallel: bool,
) {
    step_balanced(c, src, dst, forcing, shift, parallel, &mut Balance::default())
}

/// [`step`] with its slabs cut where `balance` (the forcing work per layer of the previous
/// step) says, and this step's work recorded in it. Only the split changes, never a bit.
pub fn step_balanced(
    c: &Compiled,
    src: &State,
    dst: &mut State,
    forcing: Option<&Active>,
    shift: &[(i64, i64)],
    parallel: bool,
    balance: &mut Balance,
) {
    let d = src.dims;
    let wpr = d.nx.div_ceil(64);
    let plane = wpr * d.ny;
    let threads = if parallel { rayon::current_num_threads() } else { 1 };
    let bounds = balance.slabs(forcing, d, threads);
    let State { hum, act, cld, ext, timer, .. } = dst;
    let grids = [hum, act, cld, ext].into_iter().chain(timer.iter_mut());
    let planes = split_layers(grids.map(|g| g.words_mut()).collect(), &bounds, plane);
    let visits = split_layers(vec![&mut balance.visits[..]], &bounds, 1);
    let slabs: Vec<_> = bounds.iter().zip(planes).zip(visits).map(|((b, p), v)| (b.0, b.1, p, v)).collect();
    let job = |(k0, k1, mut planes, mut visits): (usize, usize, Vec<&mut [u64]>, Vec<&mut [u32]>)| {
        let mut sc = Scratch::new(wpr, plane, 4 + c.tb, shift.iter().any(|s| *s != (0, 0)));
        for k in k0..k1 {
            let off = (k - k0) * plane;
            let sh = shift.get(k).copied().unwrap_or((0, 0));
            visits[0][k - k0] = layer(c, src, k, forcing, sh, &mut sc, &mut planes, off);
        }
    };
    run_slabs(slabs, threads, job);
}

/// Run `job` on every slab on up to `threads` workers of the current rayon pool. Worker w owns
/// the slabs `w·n/W .. (w+1)·n/W` (W workers): the same layers land on the same thread step
/// after step, so their planes stay in that core's cache (slabs taken by whichever thread was
/// free, as `par_iter` does, moved much of the 128³ state between the cores every step). A
/// worker done with its own slabs takes those of a worker that has not started (asleep, or
/// descheduled on a busy machine), from the far end, then spins briefly for the rest (see
/// [`wait_briefly`]). Which thread runs a slab never changes a result.
fn run_slabs<S: Send>(slabs: Vec<S>, threads: usize, job: impl Fn(S) + Sync) {
    let n = slabs.len();
    if n <= 1 || threads <= 1 {
        return slabs.into_iter().for_each(job);
    }
    let workers = threads.min(n);
    let owned = |w: usize| w * n / workers..(w + 1) * n / workers;
    let cells: Vec<Mutex<Option<S>>> = slabs.into_iter().map(|s| Mutex::new(Some(s))).collect();
    let take = |s: usize| cells[s].lock().ok().and_then(|mut c| c.take());
    let started: Vec<AtomicBool> = (0..workers).map(|_| AtomicBool::new(false)).collect();
    let done = AtomicUsize::new(0);
    let worker = |w: usize| {
        let own = owned(w);
        started[w].store(true, Ordering::Release);
        for s in own {
            if let Some(slab) = take(s) {
                job(slab);
                done.fetch_add(1, Ordering::Release);
            }
        }
        // Help a worker that has not started yet (asleep or descheduled), from the far end of
        // its slabs; a worker that has started finishes its own.
        for v in (0..workers).filter(|&v| v != w) {
            for s in owned(v).rev() {
                if started[v].load(Ordering::Acquire) {
                    break;
                }
                if let Some(slab) = take(s) {
                    job(slab);
                    done.fetch_add(1, Ordering::Release);
                }
            }
        }
        wait_briefly(|| done.load(Ordering::Acquire) == n);
    };
    fn split(lo: usize, hi: usize, worker: &(impl Fn(usize) + Sync)) {
        if hi - lo == 1 {
            worker(lo)
        } else {
            let mid = lo + (hi - lo) / 2;
            rayon::join(|| split(lo, mid, worker), || split(mid, hi, worker));
        }
    }
    split(0, workers, &worker);
}

/// Spin until `ready()` or for at most [`SPIN_LIMIT`]. A worker that finishes its slabs
/// first waits here for the others instead of in `rayon::join`, which sleeps after a few idle
/// rounds, and waking a sleeping thread costs ≈ 40 µs on this machine (a developed 128³ step
/// is ≈ 60 µs of work per thread). Spinning also keeps the other worker awake into the next
/// step, so it starts within a µs instead of 10 µs or more.
fn wait_briefly(ready: impl Fn() -> bool) {
    let t = std::time::Instant::now();
    let mut spins = 0u32;
    while !ready() {
        std::hint::spin_loop();
        spins += 1;
        if spins.is_multiple_of(64) && t.elapsed() > SPIN_LIMIT {
            return;
        }
    }
}

/// Longest spin of [`wait_briefly`]: about two 128³ steps (a worker descheduled by the OS is
/// then waited for asleep, in `rayon::join`).
const SPIN_LIMIT: std::time::Duration = std::time::Duration::from_micros(150);

/// Slabs per thread: a few, so a thread that starts late (or is descheduled on a busy
/// machine) leaves slabs to the other instead of making it wait.
const SLABS_PER_THREAD: usize = 2;

/// Relative cost of a layer's work, in units of one plane word of the rules pass: a word the
/// extinction visits (a Bernoulli draw and the walk to it), a supply entry (a draw). From a
/// 128³ profile (1 thread): ≈ 1.4 ns per rules word, ≈ 20 ns per visit, ≈ 15 ns per entry; with
/// empty layers skipped the two workers of a developed 128³ step still measured 60 / 65 µs.
const VISIT_COST: u64 = 14;
const SUPPLY_COST: u64 = 10;

/// Where the forcing worked at the last step, per layer: the next step cuts its z slabs so each
/// holds about the same work (the forcing sits in the few layers the cloud and the sources
/// occupy, so slabs of equal height leave one thread most of it). It only moves slab bounds:
/// results never depend on it.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Balance {
    /// Words the extinction visited in each layer at the last step.
    visits: Vec<u32>,
}

impl Balance {
    /// Slab bounds [k0, k1) for this step (one slab on one thread), and `visits` sized to nz.
    fn slabs(&mut self, forcing: Option<&Active>, d: Dims, threads: usize) -> Vec<(usize, usize)> {
        if self.visits.len() != d.nz {
            self.visits = vec![0; d.nz];
        }
        if threads <= 1 || d.nz == 1 {
            return vec![(0, d.nz)];
        }
        let plane = (d.nx.div_ceil(64) * d.ny) as u64;
        let cost: Vec<u64> = (0..d.nz)
            .map(|k| {
                let mut w = plane;
                if let Some(fc) = forcing {
                    w += VISIT_COST * self.visits[k] as u64;
                    if fc.supply {
                        let n = fc.fields.hum.layer_entries(k).len() + fc.fields.act.layer_entries(k).len();
                        w += SUPPLY_COST * n as u64;
                    }
                }
                w
            })
            .collect();
        plan_slabs(&cost, threads * SLABS_PER_THREAD)
    }
}

/// Cut layers with costs `cost` into at most `n` slabs of about equal total cost: in order,
/// covering every layer, each at least one layer.
fn plan_slabs(cost: &[u64], n: usize) -> Vec<(usize, usize)> {
    let nz = cost.len();
    let n = n.clamp(1, nz.max(1));
    let total: u64 = cost.iter().sum();
    let mut bounds = Vec::with_capacity(n);
    let (mut k0, mut acc) = (0, 0u64);
    for (k, &w) in cost.iter().enumerate() {
        let s = bounds.len() + 1;
        if s == n {
            break;
        }
        // Slab s ends where the running cost passes s/n of the total: after layer k or before
        // it, whichever is nearer, leaving a layer for each slab still to come.
        let mark = total * s as u64 / n as u64;
        let after = acc + w;
        if after >= mark {
            let end = if k == k0 || after - mark <= mark.saturating_sub(acc) { k + 1 } else { k };
            let end = end.min(nz - (n - s));
            bounds.push((k0, end));
            k0 = end;
        }
        acc = after;
    }
    bounds.push((k0, nz));
    bounds
}

/// Split each of `planes` (layer-major, `per_layer` items per layer) at the slab `bounds`:
/// one Vec of per-plane slices per slab.
fn split_layers<'a, T>(
    planes: Vec<&'a mut [T]>,
    bounds: &[(usize, usize)],
    per_layer: usize,
) -> Vec<Vec<&'a mut [T]>> {
    let mut out: Vec<Vec<&'a mut [T]>> = bounds.iter().map(|_| Vec::with_capacity(planes.len())).collect();
    for p in planes {
        let mut rest = p;
        for (s, &(k0, k1)) in bounds.iter().enumerate() {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut((k1 - k0) * per_layer);
            out[s].push(head);
            rest = tail;
        }
    }
    out
}

struct Scratch {
    edges: (Vec<u64>, Vec<u64>),
    fa: Vec<u64>,
    fe: Vec<u64>,
    /// Unshifted results of one layer, variable-major, when wind moves it.
    out: Vec<u64>,
}

impl Scratch {
    fn new(wpr: usize, plane: usize, nvar: usize, wind: bool) -> Scratch {
        Scratch {
            edges: row_edges(wpr, plane),
            fa: vec![0; plane],
            fe: vec![0; plane],
            out: if wind { vec![0; plane * nvar] } else { Vec::new() },
        }
    }
}

/// Index of a neighbour coordinate, or None if it is removed.
#[inline]
fn resolve(x: i64, n: usize, b: Boundary) -> Option<usize> {
    match b {
        Boundary::Removed => (x >= 0 && (x as usize) < n).then_some(x as usize),
        Boundary::Periodic => Some(x.rem_euclid(n as i64) as usize),
    }
}

/// `f |= OR over groups of the plane words of `grid` at the group's offsets`, for layer k.
#[allow(clippy::too_many_arguments)]
fn stencil(
    simd: Simd,
    d: Dims,
    wpr: usize,
    b: Boundary,
    words: &[u64],
    groups: &[Group],
    k: usize,
    f: &mut [u64],
    edges: &(Vec<u64>, Vec<u64>),
) {
    let plane = wpr * d.ny;
    if b == Boundary::Removed && groups.iter().all(|g| g.dxs.iter().all(|dx| dx.abs() < 64)) {
        stencil_fused(simd, d, wpr, &|sk| Some(&words[sk * plane..(sk + 1) * plane]), groups, k, f, edges);
        return;
    }
    f.fill(0);
    for g in groups {
        let Some(sk) = resolve(k as i64 + g.dz as i64, d.nz, b) else { continue };
        let sp = &words[sk * plane..(sk + 1) * plane];
        // Row segments (destination row, source row, count).
        let mut segs = [(0usize, 0usize, 0usize); 2];
        let dy = g.dy as i64;
        let ny = d.ny as i64;
        match b {
            Boundary::Removed => {
                let j0 = (-dy).clamp(0, ny);
                let j1 = (ny - dy).clamp(0, ny);
                if j1 > j0 {
                    segs[0] = (j0 as usize, (j0 + dy) as usize, (j1 - j0) as usize);
                }
            }
            Boundary::Periodic => {
                let s0 = dy.rem_euclid(ny) as usize;
                segs[0] = (0, s0, d.ny - s0);
                segs[1] = (d.ny - s0, 0, s0);
            }
        }
        for (dj, sj, cnt) in segs {
            if cnt == 0 {
                continue;
            }
            let dst = &mut f[dj * wpr..(dj + cnt) * wpr];
            let srcs = &sp[sj * wpr..(sj + cnt) * wpr];
            if g.dxs == [0] {
                for (o, s) in dst.iter_mut().zip(srcs) {
                    *o |= *s;
                }
                continue;
            }
            for &dx in &g.dxs {
                if b == Boundary::Removed && dx.abs() < 64 {
                    or_shift_flat(dst, srcs, dx, wpr, edges);
                } else {
                    for (drow, srow) in dst.chunks_exact_mut(wpr).zip(srcs.chunks_exact(wpr)) {
                        or_shift_row(drow, srow, dx as i64, d.nx, b);
                    }
                }
            }
        }
    }
}

/// One term of a fused stencil: a source layer, the flat word offset of its row (dy · wpr) and
/// its x shift (|dx| < 64).
#[derive(Clone, Copy)]
struct Term<'a> {
    src: &'a [u64],
    off: isize,
    dx: i32,
    /// Also −dx (dx > 0): the symmetric pair shares its loads.
    both: bool,
}

/// Words per block of the fused stencil: the accumulator stays in registers.
const BLOCK: usize = 8;

/// One term's word for output word `w` (Removed boundary): 0 where the source row is outside
/// the grid; x carries masked at row ends. The checked path for edge words.
#[inline]
fn term_word(t: &Term, w: usize, edges: &(Vec<u64>, Vec<u64>)) -> u64 {
    let idx = w as isize + t.off;
    if idx < 0 || idx as usize >= t.src.len() {
        return 0;
    }
    let i = idx as usize;
    let v = t.src[i];
    if t.dx == 0 {
        return v;
    }
    let s = t.dx.unsigned_abs();
    // Not the last (first) word of its row, so i + 1 (i − 1) is in the same source row.
    let right = || (v >> s) | if edges.0[w] != 0 { t.src[i + 1] << (64 - s) } else { 0 };
    let left = || (v << s) | if edges.1[w] != 0 { t.src[i - 1] >> (64 - s) } else { 0 };
    match (t.dx > 0, t.both) {
        (true, false) => right(),
        (true, true) => right() | left(),
        _ => left(),
    }
}

/// [`stencil`] for the removed boundary with |dx| < 64: every term ORed into a register
/// accumulator of [`BLOCK`] words, one store per word, instead of one pass over the layer per
/// term. Words whose terms may fall outside the layer (the first and last rows) take the
/// checked [`term_word`]; the result is the same bit for bit.
fn stencil_fused<'a>(
    simd: Simd,
    d: Dims,
    wpr: usize,
    layer_of: &dyn Fn(usize) -> Option<&'a [u64]>,
    groups: &[Group],
    k: usize,
    f: &mut [u64],
    edges: &(Vec<u64>, Vec<u64>),
) {
    let plane = wpr * d.ny;
    let (terms, lo, hi) = fused_terms(d, wpr, layer_of, groups, k);
    let mut w = 0;
    if lo < hi {
        while w < lo {
            f[w] = terms.iter().fold(0, |a, t| a | term_word(t, w, edges));
            w += 1;
        }
        w = stencil_blocks(simd, &terms, edges, f, w, hi);
    }
    while w < plane {
        f[w] = terms.iter().fold(0, |a, t| a | term_word(t, w, edges));
        w += 1;
    }
}

/// The terms of a fused stencil for layer k (removed boundary, |dx| < 64) and the output words
/// [lo, hi) whose terms' words (with the ±1 carry neighbour) all lie in their layers.
fn fused_terms<'a>(
    d: Dims,
    wpr: usize,
    layer_of: &dyn Fn(usize) -> Option<&'a [u64]>,
    groups: &[Group],
    k: usize,
) -> (Vec<Term<'a>>, usize, usize) {
    let plane = wpr * d.ny;
    let mut terms: Vec<Term> = Vec::new();
    for g in groups {
        let sk = k as i64 + g.dz as i64;
        if sk < 0 || sk >= d.nz as i64 || g.dy.unsigned_abs() as usize >= d.ny {
            continue;
        }
        // A layer known to be all zero adds nothing to the OR.
        let Some(src) = layer_of(sk as usize) else { continue };
        let off = g.dy as isize * wpr as isize;
        for &dx in &g.dxs {
            let pair = g.dxs.contains(&-dx);
            if pair && dx < 0 {
                continue; // taken with +|dx|
            }
            terms.push(Term { src, off, dx, both: pair && dx > 0 });
        }
    }
    let lo = terms.iter().map(|t| 1 - t.off).max().unwrap_or(0).max(0) as usize;
    let hi = terms.iter().map(|t| plane as isize - 1 - t.off).min().unwrap_or(plane as isize).max(0) as usize;
    (terms, lo, hi.min(plane))
}

/// The interior blocks of [`stencil_fused`] from word `w` while a whole block fits below `hi`;
/// returns the first word not done. AVX2 where `simd` says so (same result).
fn stencil_blocks(
    simd: Simd,
    terms: &[Term],
    edges: &(Vec<u64>, Vec<u64>),
    f: &mut [u64],
    w: usize,
    hi: usize,
) -> usize {
    #[cfg(target_arch = "x86_64")]
    match simd {
        // SAFETY: Simd::Avx2 / Avx512 are only chosen when the CPU reports them (Simd::detect).
        Simd::Avx2 => return unsafe { stencil_blocks_avx2(terms, edges, f, w, hi) },
        Simd::Avx512 => return unsafe { stencil_blocks_avx512(terms, edges, f, w, hi) },
        Simd::Baseline => {}
    }
    let w = stencil_blocks_body::<BLOCK>(terms, edges, f, w, hi);
    stencil_tail(terms, edges, f, w, hi)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn stencil_blocks_avx2(
    terms: &[Term],
    edges: &(Vec<u64>, Vec<u64>),
    f: &mut [u64],
    w: usize,
    hi: usize,
) -> usize {
    // SAFETY: this function runs only where AVX2 is available.
    let w = unsafe { stencil_blocks_avx2_32(terms, edges, f, w, hi) };
    stencil_tail(terms, edges, f, w, hi)
}

/// [`stencil_blocks_body`] for 32-word blocks written with AVX2 intrinsics: 8 ymm accumulators
/// per block (LLVM's own vectorisation of large blocks spills them to the stack).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn stencil_blocks_avx2_32(
    terms: &[Term],
    edges: &(Vec<u64>, Vec<u64>),
    f: &mut [u64],
    mut w: usize,
    hi: usize,
) -> usize {
    unsafe {
        use std::arch::x86_64::*;
        const B: usize = 32;
        const V: usize = B / 4;
        // SAFETY (all loads and stores below): every pointer is into a slice whose length was
        // checked to cover the B (+2 for the carry neighbours) words read or written.
        let ld = |p: *const u64| _mm256_loadu_si256(p as *const __m256i);
        while w + B <= hi {
            let mut acc = [_mm256_setzero_si256(); V];
            let (ml, mf) = (edges.0[w..w + B].as_ptr(), edges.1[w..w + B].as_ptr());
            for t in terms {
                let i0 = (w as isize + t.off) as usize;
                let s = t.src[i0 - 1..i0 + B + 1].as_ptr();
                let sh = t.dx.unsigned_abs() as i64;
                let (r, l) = (_mm_cvtsi64_si128(sh), _mm_cvtsi64_si128(64 - sh));
                match (t.dx, t.both) {
                    (0, _) => {
                        for (v, a) in acc.iter_mut().enumerate() {
                            *a = _mm256_or_si256(*a, ld(s.add(1 + 4 * v)));
                        }
                    }
                    (dx, both) if dx > 0 => {
                        for (v, a) in acc.iter_mut().enumerate() {
                            let mid = ld(s.add(1 + 4 * v));
                            let next = ld(s.add(2 + 4 * v));
                            let carry = _mm256_and_si256(_mm256_sll_epi64(next, l), ld(ml.add(4 * v)));
                            let mut x = _mm256_or_si256(_mm256_srl_epi64(mid, r), carry);
                            if both {
                                let prev = ld(s.add(4 * v));
                                let carry = _mm256_and_si256(_mm256_srl_epi64(prev, l), ld(mf.add(4 * v)));
                                x = _mm256_or_si256(x, _mm256_or_si256(_mm256_sll_epi64(mid, r), carry));
                            }
                            *a = _mm256_or_si256(*a, x);
                        }
                    }
                    _ => {
                        for (v, a) in acc.iter_mut().enumerate() {
                            let mid = ld(s.add(1 + 4 * v));
                            let prev = ld(s.add(4 * v));
                            let carry = _mm256_and_si256(_mm256_srl_epi64(prev, l), ld(mf.add(4 * v)));
                            *a = _mm256_or_si256(*a, _mm256_or_si256(_mm256_sll_epi64(mid, r), carry));
                        }
                    }
                }
            }
            let out = f[w..w + B].as_mut_ptr();
            for (v, a) in acc.iter().enumerate() {
                _mm256_storeu_si256(out.add(4 * v) as *mut __m256i, *a);
            }
            w += B;
        }
    }
    w
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512vbmi2")]
unsafe fn stencil_blocks_avx512(
    terms: &[Term],
    edges: &(Vec<u64>, Vec<u64>),
    f: &mut [u64],
    w: usize,
    hi: usize,
) -> usize {
    // SAFETY: this function runs only where AVX-512F/VL/VBMI2 are available.
    let w = unsafe { stencil_blocks_avx512_32(terms, edges, f, w, hi) };
    stencil_tail(terms, edges, f, w, hi)
}

/// Words per AVX-512 block (four registers).
#[cfg(target_arch = "x86_64")]
const B512: usize = 32;

/// Per register of a block starting at word w: the lanes whose word is not the last (`.0`) /
/// first (`.1`) of its row, i.e. whose x carry is kept.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512vbmi2")]
#[inline]
unsafe fn carry_masks(
    edges: &(Vec<u64>, Vec<u64>),
    w: usize,
) -> ([std::arch::x86_64::__mmask8; 4], [std::arch::x86_64::__mmask8; 4]) {
    use std::arch::x86_64::*;
    let (ml, mf) = (&edges.0[w..w + B512], &edges.1[w..w + B512]);
    // SAFETY: both slices hold B512 = 32 words.
    let m = |p: &[u64], v: usize| unsafe {
        let x = _mm512_loadu_si512(p.as_ptr().add(8 * v) as *const __m512i);
        _mm512_test_epi64_mask(x, x)
    };
    (std::array::from_fn(|v| m(ml, v)), std::array::from_fn(|v| m(mf, v)))
}

/// The OR of every term over the 32 words from w, in four 512-bit registers. A ±dx term is one
/// funnel shift of the word with its neighbour (`(mid >> s) | (next << (64 − s))` is
/// `vpshrdvq`); the neighbour is loaded with the lanes at a row end masked to zero, which is
/// the removed boundary's zero carry.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512vbmi2")]
#[inline]
unsafe fn terms512(
    terms: &[Term],
    w: usize,
    (kl, kf): &([std::arch::x86_64::__mmask8; 4], [std::arch::x86_64::__mmask8; 4]),
) -> [std::arch::x86_64::__m512i; 4] {
    unsafe {
        use std::arch::x86_64::*;
        // SAFETY (all loads below): `s` points into a slice checked to cover the B512 words
        // read, plus one carry neighbour either side.
        let ld = |p: *const u64| _mm512_loadu_si512(p as *const __m512i);
        let mut acc = [_mm512_setzero_si512(); 4];
        for t in terms {
            let i0 = (w as isize + t.off) as usize;
            let s = t.src[i0 - 1..i0 + B512 + 1].as_ptr();
            let sh = _mm512_set1_epi64(t.dx.unsigned_abs() as i64);
            match (t.dx, t.both) {
                (0, _) => {
                    for (v, a) in acc.iter_mut().enumerate() {
                        *a = _mm512_or_si512(*a, ld(s.add(1 + 8 * v)));
                    }
                }
                (dx, both) if dx > 0 => {
                    for (v, a) in acc.iter_mut().enumerate() {
                        let mid = ld(s.add(1 + 8 * v));
                        let next = _mm512_maskz_loadu_epi64(kl[v], s.add(2 + 8 * v) as *const i64);
                        let right = _mm512_shrdv_epi64(mid, next, sh);
                        *a = if both {
                            let prev = _mm512_maskz_loadu_epi64(kf[v], s.add(8 * v) as *const i64);
                            // a | right | left in one three-input OR.
                            _mm512_ternarylogic_epi64::<0xFE>(*a, right, _mm512_shldv_epi64(mid, prev, sh))
                        } else {
                            _mm512_or_si512(*a, right)
                        };
                    }
                }
                _ => {
                    for (v, a) in acc.iter_mut().enumerate() {
                        let mid = ld(s.add(1 + 8 * v));
                        let prev = _mm512_maskz_loadu_epi64(kf[v], s.add(8 * v) as *const i64);
                        *a = _mm512_or_si512(*a, _mm512_shldv_epi64(mid, prev, sh));
                    }
                }
            }
        }
        acc
    }
}

/// [`stencil_blocks_body`] for 32-word blocks with [`terms512`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512vbmi2")]
unsafe fn stencil_blocks_avx512_32(
    terms: &[Term],
    edges: &(Vec<u64>, Vec<u64>),
    f: &mut [u64],
    mut w: usize,
    hi: usize,
) -> usize {
    use std::arch::x86_64::*;
    while w + B512 <= hi {
        // SAFETY: w + 32 ≤ hi ≤ the plane, the length of `f` and of the edge masks.
        unsafe {
            let acc = terms512(terms, w, &carry_masks(edges, w));
            let out = f[w..w + B512].as_mut_ptr();
            for (v, a) in acc.iter().enumerate() {
                _mm512_storeu_si512(out.add(8 * v) as *mut __m512i, *a);
            }
        }
        w += B512;
    }
    w
}

/// One layer of a T_ext = 1 rule in place, the stencils and the rules in one pass per 32-word
/// block: f_act and f_ext stay in registers, and the layer's four planes stream together.
/// Same maths as [`rules_in_place_body`] after [`stencil_fused`]; the words outside the blocks
/// take those two.
#[allow(clippy::too_many_arguments)]
fn fused_layer<'a>(
    c: &Compiled,
    d: Dims,
    act_of: &dyn Fn(usize) -> Option<&'a [u64]>,
    ext_of: &dyn Fn(usize) -> Option<&'a [u64]>,
    k: usize,
    [h, cl]: [&mut [u64]; 2],
    [a, e]: [&[u64]; 2],
    [oa, oe]: [&mut [u64]; 2],
    sc: &mut Scratch,
) {
    let wpr = d.nx.div_ceil(64);
    let plane = wpr * d.ny;
    let (ta, lo_a, hi_a) = fused_terms(d, wpr, act_of, &c.act, k);
    let (te, lo_e, hi_e) = fused_terms(d, wpr, ext_of, &c.ext, k);
    let (lo, hi) = (lo_a.max(lo_e), hi_a.min(hi_e));
    let mut end = lo;
    #[cfg(target_arch = "x86_64")]
    if c.simd == Simd::Avx512 && lo + B512 <= hi {
        // SAFETY: Simd::Avx512 is only chosen when the CPU reports it (Simd::detect).
        end = unsafe { fused_blocks_avx512(&ta, &te, &sc.edges, [h, cl], [a, e], [oa, oe], lo, hi) };
    }
    // The other words: f_act and f_ext checked (first and last rows) or in short blocks, then
    // the rules word by word.
    let (lo, end) = if lo < hi { (lo, end) } else { (plane, plane) };
    let edges = &sc.edges;
    for (terms, f) in [(&ta, &mut sc.fa), (&te, &mut sc.fe)] {
        for w in (0..lo).chain(hi.max(end)..plane) {
            f[w] = terms.iter().fold(0, |a, t| a | term_word(t, w, edges));
        }
        if end < hi {
            stencil_tail(terms, edges, f, end, hi);
        }
    }
    for w in (0..lo).chain(end..plane) {
        let (hw, aw, cw, ew) = (h[w], a[w], cl[w], e[w]);
        h[w] = hw & !aw;
        oa[w] = !aw & hw & sc.fa[w];
        cl[w] = (cw | aw) & !ew;
        oe[w] = !ew & cw & sc.fe[w];
    }
}

/// The 32-word blocks of [`fused_layer`] for the words [w, hi) (at least one block); returns
/// `hi`. A last partial block is computed over the 32 words ending at `hi` with only its new
/// words stored (act and ext are read from the old planes, and the lanes it does not store are
/// never read back as hum or cld), so no word is left to the slower paths.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512vbmi2")]
#[allow(clippy::too_many_arguments)]
unsafe fn fused_blocks_avx512(
    ta: &[Term],
    te: &[Term],
    edges: &(Vec<u64>, Vec<u64>),
    [h, cl]: [&mut [u64]; 2],
    [a, e]: [&[u64]; 2],
    [oa, oe]: [&mut [u64]; 2],
    mut w: usize,
    hi: usize,
) -> usize {
    use std::arch::x86_64::*;
    debug_assert!(w + B512 <= hi);
    let mut block = |w: usize, keep: [__mmask8; 4]| {
        let r = w..w + B512;
        let (h, cl, a, e, oa, oe) = (
            &mut h[r.clone()],
            &mut cl[r.clone()],
            &a[r.clone()],
            &e[r.clone()],
            &mut oa[r.clone()],
            &mut oe[r],
        );
        // SAFETY: w + 32 ≤ hi ≤ the plane; each slice above holds the block's 32 words.
        unsafe {
            let masks = carry_masks(edges, w);
            let fa = terms512(ta, w, &masks);
            let fe = terms512(te, w, &masks);
            let ld = |p: &[u64], v: usize| _mm512_loadu_si512(p.as_ptr().add(8 * v) as *const __m512i);
            let st = |p: &mut [u64], v: usize, x| {
                _mm512_mask_storeu_epi64(p.as_mut_ptr().add(8 * v) as *mut i64, keep[v], x)
            };
            for v in 0..4 {
                let (hw, aw, cw, ew) = (ld(h, v), ld(a, v), ld(cl, v), ld(e, v));
                st(h, v, _mm512_andnot_si512(aw, hw)); // h ∧ ¬act
                st(oa, v, _mm512_ternarylogic_epi64::<0x08>(aw, hw, fa[v])); // ¬act ∧ h ∧ f_act
                st(cl, v, _mm512_ternarylogic_epi64::<0x54>(cw, aw, ew)); // (cld ∨ act) ∧ ¬ext
                st(oe, v, _mm512_ternarylogic_epi64::<0x08>(ew, cw, fe[v])); // ¬ext ∧ cld ∧ f_ext
            }
        }
    };
    while w + B512 <= hi {
        block(w, [0xff; 4]);
        w += B512;
    }
    if w < hi {
        // Lanes of words ≥ w only.
        let w0 = hi - B512;
        let keep = std::array::from_fn(|v| {
            let first = (w0 + 8 * v) as isize;
            let skip = (w as isize - first).clamp(0, 8) as u32;
            (0xffu32 << skip) as u8
        });
        block(w0, keep);
    }
    hi
}

/// The last interior words in blocks of 8, 4, 2 and 1 (still unchecked: all inside the layer).
#[inline(always)]
fn stencil_tail(terms: &[Term], edges: &(Vec<u64>, Vec<u64>), f: &mut [u64], w: usize, hi: usize) -> usize {
    let w = stencil_blocks_body::<8>(terms, edges, f, w, hi);
    let w = stencil_blocks_body::<4>(terms, edges, f, w, hi);
    let w = stencil_blocks_body::<2>(terms, edges, f, w, hi);
    stencil_blocks_body::<1>(terms, edges, f, w, hi)
}

/// Blocks of `B` words: per term a few bounds checks, then `B` words ORed into registers.
#[inline(always)]
fn stencil_blocks_body<const B: usize>(
    terms: &[Term],
    edges: &(Vec<u64>, Vec<u64>),
    f: &mut [u64],
    mut w: usize,
    hi: usize,
) -> usize {
    {
        while w + B <= hi {
            let mut acc = [0u64; B];
            for t in terms {
                let i0 = (w as isize + t.off) as usize;
                let s = &t.src[i0 - 1..i0 + B + 1];
                match t.dx {
                    0 => {
                        for b in 0..B {
                            acc[b] |= s[b + 1];
                        }
                    }
                    dx if t.both => {
                        let sh = dx as u32;
                        let ml: &[u64; B] = edges.0[w..w + B].try_into().expect("block");
                        let mf: &[u64; B] = edges.1[w..w + B].try_into().expect("block");
                        for b in 0..B {
                            let right = (s[b + 1] >> sh) | ((s[b + 2] << (64 - sh)) & ml[b]);
                            let left = (s[b + 1] << sh) | ((s[b] >> (64 - sh)) & mf[b]);
                            acc[b] |= right | left;
                        }
                    }
                    dx if dx > 0 => {
                        let sh = dx as u32;
                        let m: &[u64; B] = edges.0[w..w + B].try_into().expect("block");
                        for b in 0..B {
                            acc[b] |= (s[b + 1] >> sh) | ((s[b + 2] << (64 - sh)) & m[b]);
                        }
                    }
                    dx => {
                        let sh = (-dx) as u32;
                        let m: &[u64; B] = edges.1[w..w + B].try_into().expect("block");
                        for b in 0..B {
                            acc[b] |= (s[b + 1] << sh) | ((s[b] >> (64 - sh)) & m[b]);
                        }
                    }
                }
            }
            f[w..w + B].copy_from_slice(&acc);
            w += B;
        }
    }
    w
}

/// Per word of a plane: !0 unless it is the last (`.0`) / first (`.1`) word of its row.
/// Built row by row (a division per word cost more than a small grid's step).
pub(crate) fn row_edges(wpr: usize, plane: usize) -> (Vec<u64>, Vec<u64>) {
    let (mut not_last, mut not_first) = (vec![!0u64; plane], vec![!0u64; plane]);
    for row in 0..plane / wpr {
        not_last[row * wpr + wpr - 1] = 0;
        not_first[row * wpr] = 0;
    }
    (not_last, not_first)
}

/// [`or_shift_row`] for |dx| < 64 with zero padding over whole rows at once: one flat loop,
/// carries between words masked at row ends.
fn or_shift_flat(dst: &mut [u64], src: &[u64], dx: i32, wpr: usize, edges: &(Vec<u64>, Vec<u64>)) {
    let n = dst.len();
    if dx == 0 {
        for (o, s) in dst.iter_mut().zip(src) {
            *o |= *s;
        }
        return;
    }
    let s = dx.unsigned_abs();
    if wpr == 1 {
        if dx > 0 {
            dst.iter_mut().zip(src).for_each(|(o, v)| *o |= v >> s);
        } else {
            dst.iter_mut().zip(src).for_each(|(o, v)| *o |= v << s);
        }
        return;
    }
    if dx > 0 {
        let m = &edges.0[..n - 1];
        for (((o, v), nx), m) in dst[..n - 1].iter_mut().zip(&src[..n - 1]).zip(&src[1..n]).zip(m) {
            *o |= (v >> s) | ((nx << (64 - s)) & m);
        }
        dst[n - 1] |= src[n - 1] >> s;
    } else {
        let m = &edges.1[1..n];
        dst[0] |= src[0] << s;
        for (((o, v), pv), m) in dst[1..].iter_mut().zip(&src[1..n]).zip(&src[..n - 1]).zip(m) {
            *o |= (v << s) | ((pv >> (64 - s)) & m);
        }
    }
}

/// `dst |= row shifted so that bit i holds source cell i + dx` (cells outside: 0 for Removed,
/// wrapped for Periodic). Bits past nx in `dst` may receive garbage; callers mask them.
#[inline]
pub(crate) fn or_shift_row(dst: &mut [u64], src: &[u64], dx: i64, nx: usize, b: Boundary) {
    let n = src.len();
    if dx == 0 {
        for (o, s) in dst.iter_mut().zip(src) {
            *o |= *s;
        }
        return;
    }
    if b == Boundary::Removed && dx.abs() < 64 {
        if dx > 0 {
            let s = dx as u32;
            for w in 0..n {
                let hi = if w + 1 < n { src[w + 1] << (64 - s) } else { 0 };
                dst[w] |= (src[w] >> s) | hi;
            }
        } else {
            let s = (-dx) as u32;
            for w in 0..n {
                let lo = if w > 0 { src[w - 1] >> (64 - s) } else { 0 };
                dst[w] |= (src[w] << s) | lo;
            }
        }
        return;
    }
    for w in 0..n {
        let start = 64 * w as i64 + dx;
        dst[w] |= match b {
            Boundary::Removed => window_zero(src, start),
            Boundary::Periodic => window_wrap(src, nx, start),
        };
    }
}

/// Bits [start, start + 64) of a row, zero outside its words (padding bits are zero).
#[inline]
fn window_zero(src: &[u64], start: i64) -> u64 {
    let q = start.div_euclid(64);
    let r = start.rem_euclid(64) as u32;
    let get = |i: i64| if i >= 0 && (i as usize) < src.len() { src[i as usize] } else { 0 };
    if r == 0 {
        get(q)
    } else {
        (get(q) >> r) | (get(q + 1) << (64 - r))
    }
}

/// Bits (start + b) mod nx, b = 0..64, of a row.
fn window_wrap(src: &[u64], nx: usize, start: i64) -> u64 {
    let s = start.rem_euclid(nx as i64) as usize;
    if s + 64 <= nx {
        return window_zero(src, s as i64);
    }
    let mut v = 0u64;
    let mut i = s;
    for b in 0..64 {
        v |= ((src[i / 64] >> (i % 64)) & 1) << b;
        i += 1;
        if i == nx {
            i = 0;
        }
    }
    v
}

/// Compute layer k into `planes` (slab-local offset `off`); returns the forcing's visits.
fn layer(
    c: &Compiled,
    src: &State,
    k: usize,
    forcing: Option<&Active>,
    shift: (i64, i64),
    sc: &mut Scratch,
    planes: &mut [&mut [u64]],
    off: usize,
) -> u32 {
    let d = src.dims;
    let wpr = d.nx.div_ceil(64);
    let plane = wpr * d.ny;
    let b = c.spec.boundary;
    stencil(c.simd, d, wpr, b, src.act.words(), &c.act, k, &mut sc.fa, &sc.edges);
    if !c.ext.is_empty() {
        stencil(c.simd, d, wpr, b, src.ext.words(), &c.ext, k, &mut sc.fe, &sc.edges);
    }
    let base = k * plane;
    let moved = shift != (0, 0);
    // Results go straight to the slab, or to scratch when the wind moves this layer.
    let mut outv: Vec<&mut [u64]> = if moved {
        sc.out.chunks_mut(plane).collect()
    } else {
        planes.iter_mut().map(|p| &mut p[off..off + plane]).collect()
    };
    let srcs: Vec<&[u64]> = [&src.hum, &src.act, &src.cld, &src.ext]
        .into_iter()
        .chain(src.timer.iter())
        .map(|g| &g.words()[base..base + plane])
        .collect();
    let visits = combine(c, &srcs, (&sc.fa, &sc.fe), forcing, k, base, &mut outv);
    drop(outv);
    if moved {
        advect(d, shift, &sc.out, planes, off, 4 + c.tb);
    }
    visits
}

/// Layer k's next state from its own words `srcs` and the stencils f_act, f_ext: the rules,
/// then the forcing (`base` = the layer's first word index in the grid). Returns the forcing's
/// visits ([`apply_forcing`]).
fn combine(
    c: &Compiled,
    srcs: &[&[u64]],
    (fa, fe): (&[u64], &[u64]),
    forcing: Option<&Active>,
    k: usize,
    base: usize,
    outv: &mut [&mut [u64]],
) -> u32 {
    #[cfg(target_arch = "x86_64")]
    if c.simd != Simd::Baseline {
        // SAFETY: Simd::Avx2 / Avx512 are only chosen when the CPU reports them (Simd::detect).
        unsafe {
            if c.simd == Simd::Avx512 {
                rules_avx512(c.tb, c.spec.t_ext, srcs, fa, fe, outv)
            } else {
                rules_avx2(c.tb, c.spec.t_ext, srcs, fa, fe, outv)
            }
        };
        return forcing_after(c, forcing, k, base, outv);
    }
    rules(c.tb, c.spec.t_ext, srcs, fa, fe, outv);
    forcing_after(c, forcing, k, base, outv)
}

fn forcing_after(
    c: &Compiled,
    forcing: Option<&Active>,
    k: usize,
    base: usize,
    outv: &mut [&mut [u64]],
) -> u32 {
    forcing.map_or(0, |fc| apply_forcing(fc, k, base, c.tb, outv))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn rules_avx2(tb: usize, t_ext: u32, s: &[&[u64]], fa: &[u64], fe: &[u64], o: &mut [&mut [u64]]) {
    rules(tb, t_ext, s, fa, fe, o)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512vbmi2")]
unsafe fn rules_avx512(tb: usize, t_ext: u32, s: &[&[u64]], fa: &[u64], fe: &[u64], o: &mut [&mut [u64]]) {
    rules(tb, t_ext, s, fa, fe, o)
}

#[inline(always)]
fn rules(tb: usize, t_ext: u32, s: &[&[u64]], fa: &[u64], fe: &[u64], o: &mut [&mut [u64]]) {
    if tb == 0 {
        rules_plain(s, fa, fe, o);
    } else {
        rules_countdown(s, fa, fe, o, t_ext - 1);
    }
}

/// An old layer a slab reads from a neighbouring slab: (layer, act words, ext words).
type Halo = (usize, Vec<u64>, Vec<u64>);

/// One thread's work in place: its layers, their planes (every variable), its halo layers and
/// its share of [`Balance`]'s visits.
type Slab<'a, 'b> = (std::ops::Range<usize>, Vec<&'a mut [u64]>, &'b Vec<Halo>, &'a mut [u32]);

/// Most layers a rule may reach along z (dz_max − dz_min) for [`step_in_place`].
const MAX_DZ_SPAN: i32 = 8;

/// Range of dz over both stencils, with 0 included.
fn dz_range(c: &Compiled) -> (i32, i32) {
    c.act.iter().chain(&c.ext).fold((0, 0), |(lo, hi), g| (lo.min(g.dz), hi.max(g.dz)))
}

/// Whether [`step_in_place`] runs this rule in place (removed boundary, |dx| < 64, a z reach
/// of at most 8 layers, `MAX_DZ_SPAN`); other rules take the double-buffered [`step`].
pub fn can_step_in_place(c: &Compiled) -> bool {
    let (lo, hi) = dz_range(c);
    c.spec.boundary == Boundary::Removed
        && hi - lo <= MAX_DZ_SPAN
        && c.act.iter().chain(&c.ext).all(|g| g.dxs.iter().all(|dx| dx.abs() < 64))
}

/// One step of `st` in place, equal bit for bit to [`step`] from a copy of `st`. Reading and
/// writing the same planes saves the write-allocate reads of a second buffer (at 256³ the
/// step streams from L3/DRAM). Each thread walks its z slab upwards; a layer's result waits in
/// a ring of `−dz_min + 1` layers until no later layer of the slab reads its old values, and the
/// old act/ext layers a slab reads from its neighbours are copied before any thread starts.
/// Rules [`can_step_in_place`] refuses run [`step`] from a copy.
pub fn step_in_place(
    c: &Compiled,
    st: &mut State,
    forcing: Option<&Active>,
    shift: &[(i64, i64)],
    parallel: bool,
) {
    step_in_place_balanced(c, st, forcing, shift, parallel, &mut Balance::default())
}

/// [`step_in_place`] with its slabs cut where `balance` says (see [`step_balanced`]).
pub fn step_in_place_balanced(
    c: &Compiled,
    st: &mut State,
    forcing: Option<&Active>,
    shift: &[(i64, i64)],
    parallel: bool,
    balance: &mut Balance,
) {
    if !can_step_in_place(c) {
        let src = st.clone();
        step_balanced(c, &src, st, forcing, shift, parallel, balance);
        return;
    }
    let d = st.dims;
    let wpr = d.nx.div_ceil(64);
    let plane = wpr * d.ny;
    let nvar = 4 + c.tb;
    let (dzmin, dzmax) = dz_range(c);
    let lag = (-dzmin) as usize;
    let threads = if parallel { rayon::current_num_threads() } else { 1 };
    let bounds = balance.slabs(forcing, d, threads);
    // Old act/ext layers each slab reads outside itself, copied before anything changes.
    let halo = |k0: usize, k1: usize| -> Vec<Halo> {
        let below = (k0 as i64 + dzmin as i64).max(0) as usize..k0;
        let above = k1..(k1 + dzmax as usize).min(d.nz);
        below
            .chain(above)
            .map(|kk| {
                let r = kk * plane..(kk + 1) * plane;
                (kk, st.act.words()[r.clone()].to_vec(), st.ext.words()[r].to_vec())
            })
            .collect()
    };
    let halos: Vec<_> = bounds.iter().map(|&(k0, k1)| halo(k0, k1)).collect();
    let State { hum, act, cld, ext, timer, .. } = st;
    let grids = [hum, act, cld, ext].into_iter().chain(timer.iter_mut());
    let planes = split_layers(grids.map(|g| g.words_mut()).collect(), &bounds, plane);
    let visits = split_layers(vec![&mut balance.visits[..]], &bounds, 1);
    let slabs: Vec<Slab> = (bounds.iter().zip(planes).zip(visits).zip(&halos))
        .map(|(((&(k0, k1), p), mut v), h)| (k0..k1, p, h, v.pop().expect("one visits slice")))
        .collect();
    let job = |(ks, mut planes, halo, visits): Slab| {
        let (k0, k1) = (ks.start, ks.end);
        // Which old act / ext layers the slab reads hold any 1: a stencil term over an all-zero
        // layer is dropped. In a developed scene most layers have no act, and ext is 0
        // everywhere unless something seeds it. Layer kk is tested when it enters the stencil
        // window (at layer kk − dz_max, before anything changed it), just before the pass
        // reads it, so the test costs no extra trip to memory at 256³.
        let reads = (k0 as i64 + dzmin as i64).max(0) as usize..(k1 + dzmax as usize).min(d.nz);
        let mut live = [vec![false; d.nz], vec![false; d.nz]];
        let mut tested = reads.start;
        let mut sc = Scratch::new(wpr, plane, nvar, false);
        let slots = lag + 1;
        let mut ring = vec![0u64; slots * nvar * plane];
        // Layers whose old act (ext) was all zero and whose new act (ext) is known to be zero:
        // no stencil term survived and the forcing cannot set it. Their write-back is skipped.
        let mut still_zero = vec![[false; 2]; d.nz];
        // Write layer kk's result (ring slot kk % slots) over its old values, moved by the wind.
        let write_back = |kk: usize, planes: &mut [&mut [u64]], ring: &[u64], zero: [bool; 2]| {
            let slot = &ring[(kk % slots) * nvar * plane..][..nvar * plane];
            let off = (kk - k0) * plane;
            let sh = shift.get(kk).copied().unwrap_or((0, 0));
            if sh == (0, 0) {
                // hum, cld and the countdown were written in place; act and ext waited here.
                for (v, z) in [1, 3].into_iter().zip(zero) {
                    if !z {
                        planes[v][off..off + plane].copy_from_slice(&slot[v * plane..(v + 1) * plane]);
                    }
                }
            } else {
                advect(d, sh, slot, planes, off, nvar);
            }
        };
        for k in k0..k1 {
            while tested < reads.end && tested <= k + dzmax as usize {
                for (l, v) in live.iter_mut().zip([1, 3]) {
                    l[tested] = any_set(c.simd, slab_layer(planes[v], halo, v, tested, k0..k1, plane));
                }
                tested += 1;
            }
            let live = &live;
            let moved = shift.get(k).is_some_and(|s| *s != (0, 0));
            let any_term = |groups: &[Group], l: &[bool]| {
                groups.iter().any(|g| {
                    let sk = k as i64 + g.dz as i64;
                    sk >= 0 && (sk as usize) < d.nz && l[sk as usize]
                })
            };
            let supplies_act =
                forcing.is_some_and(|fc| fc.supply && !fc.fields.act.layer_entries(k).is_empty());
            let seeds_ext = forcing.is_some_and(|fc| fc.ext_mode == ExtMode::Seed);
            still_zero[k] = [
                !live[0][k] && !any_term(&c.act, &live[0]) && !supplies_act,
                !live[1][k] && !any_term(&c.ext, &live[1]) && !seeds_ext,
            ];
            if !moved && c.tb == 0 && c.simd == Simd::Avx512 {
                // Stencils and rules in one pass (T_ext = 1, AVX-512).
                let r = (k - k0) * plane..(k - k0 + 1) * plane;
                let slot = (k % slots) * nvar * plane;
                let mut parts: Vec<&mut [u64]> = ring[slot..slot + nvar * plane].chunks_mut(plane).collect();
                let [_, oa, _, oe] = &mut parts[..] else { unreachable!("four planes") };
                let [ph, pa, pc, pe] = &mut planes[..] else { unreachable!("four planes") };
                let (pa, pe): (&[u64], &[u64]) = (pa, pe);
                let (h, cl) = (&mut ph[r.clone()], &mut pc[r.clone()]);
                let (a, e) = (&pa[r.clone()], &pe[r]);
                let act_of = |kk: usize| live[0][kk].then(|| slab_layer(pa, halo, 1, kk, k0..k1, plane));
                let ext_of = |kk: usize| live[1][kk].then(|| slab_layer(pe, halo, 3, kk, k0..k1, plane));
                fused_layer(c, d, &act_of, &ext_of, k, [h, cl], [a, e], [oa, oe], &mut sc);
                if let Some(fc) = forcing {
                    visits[k - k0] = apply_forcing(fc, k, k * plane, 0, &mut [h, oa, cl, oe]);
                }
                if k >= k0 + lag {
                    write_back(k - lag, &mut planes, &ring, still_zero[k - lag]);
                }
                continue;
            }
            {
                let own = |v: usize, kk: usize| -> &[u64] {
                    if (k0..k1).contains(&kk) {
                        &planes[v][(kk - k0) * plane..(kk - k0 + 1) * plane]
                    } else {
                        let h = halo.iter().find(|h| h.0 == kk).expect("halo layer");
                        if v == 1 {
                            &h.1
                        } else {
                            &h.2
                        }
                    }
                };
                let act_of = |kk: usize| live[0][kk].then(|| own(1, kk));
                stencil_fused(c.simd, d, wpr, &act_of, &c.act, k, &mut sc.fa, &sc.edges);
                if !c.ext.is_empty() {
                    let ext_of = |kk: usize| live[1][kk].then(|| own(3, kk));
                    stencil_fused(c.simd, d, wpr, &ext_of, &c.ext, k, &mut sc.fe, &sc.edges);
                }
                if moved {
                    // The whole layer waits in the ring: the wind moves it on write-back.
                    let srcs: Vec<&[u64]> = (0..nvar).map(|v| own(v, k)).collect();
                    let slot = (k % slots) * nvar * plane;
                    let mut outv: Vec<&mut [u64]> =
                        ring[slot..slot + nvar * plane].chunks_mut(plane).collect();
                    visits[k - k0] = combine(c, &srcs, (&sc.fa, &sc.fe), forcing, k, k * plane, &mut outv);
                }
            }
            if !moved {
                // hum, cld and the countdown are read only by this layer: update them in place;
                // act and ext go to the ring until no later layer reads their old values.
                let r = (k - k0) * plane..(k - k0 + 1) * plane;
                let slot = (k % slots) * nvar * plane;
                let mut parts: Vec<&mut [u64]> = ring[slot..slot + nvar * plane].chunks_mut(plane).collect();
                let [_, oa, _, oe, ..] = &mut parts[..] else { unreachable!("at least four planes") };
                let [ph, pa, pc, pe, pt @ ..] = &mut planes[..] else { unreachable!("at least four planes") };
                let (h, a, cl, e) = (&mut ph[r.clone()], &pa[r.clone()], &mut pc[r.clone()], &pe[r.clone()]);
                let mut ts: Vec<&mut [u64]> = pt.iter_mut().map(|p| &mut p[r.clone()]).collect();
                rules_in_place(c, [h, cl], [a, e], &mut ts, (&sc.fa, &sc.fe), [oa, oe]);
                if let Some(fc) = forcing {
                    let mut o: Vec<&mut [u64]> = vec![h, oa, cl, oe];
                    o.extend(ts);
                    visits[k - k0] = apply_forcing(fc, k, k * plane, c.tb, &mut o);
                }
            }
            if k >= k0 + lag {
                write_back(k - lag, &mut planes, &ring, still_zero[k - lag]);
            }
        }
        for kk in k1.saturating_sub(lag).max(k0)..k1 {
            write_back(kk, &mut planes, &ring, still_zero[kk]);
        }
    };
    run_slabs(slabs, threads, job);
}

/// Layer kk of act (v = 1) or ext (v = 3) for a slab over layers `ks` whose plane is `p`: its
/// own words, or the old words copied into the halo.
fn slab_layer<'a>(
    p: &'a [u64],
    halo: &'a [Halo],
    v: usize,
    kk: usize,
    ks: std::ops::Range<usize>,
    plane: usize,
) -> &'a [u64] {
    if ks.contains(&kk) {
        &p[(kk - ks.start) * plane..(kk - ks.start + 1) * plane]
    } else {
        let h = halo.iter().find(|h| h.0 == kk).expect("halo layer");
        if v == 1 {
            &h.1
        } else {
            &h.2
        }
    }
}

/// Whether any word of `l` is non-zero (64 words per test, so the ORs vectorise; with AVX-512,
/// 32 words per iteration in four registers: a layer with no 1 is read to its end).
fn any_set(simd: Simd, l: &[u64]) -> bool {
    #[cfg(target_arch = "x86_64")]
    if simd == Simd::Avx512 {
        // SAFETY: Simd::Avx512 is only chosen when the CPU reports it (Simd::detect).
        return unsafe { any_set_avx512(l) };
    }
    let _ = simd;
    l.chunks(64).any(|c| c.iter().fold(0, |a, w| a | w) != 0)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn any_set_avx512(l: &[u64]) -> bool {
    use std::arch::x86_64::*;
    let mut blocks = l.chunks_exact(32);
    for b in blocks.by_ref() {
        // SAFETY: b holds 32 words, four unaligned 8-word loads.
        let x: [__m512i; 4] =
            std::array::from_fn(|v| unsafe { _mm512_loadu_si512(b.as_ptr().add(8 * v) as *const __m512i) });
        let o = _mm512_or_si512(_mm512_or_si512(x[0], x[1]), _mm512_or_si512(x[2], x[3]));
        if _mm512_test_epi64_mask(o, o) != 0 {
            return true;
        }
    }
    blocks.remainder().iter().any(|&w| w != 0)
}

/// [`rules`] with hum, cld and the countdown `t` updated in place and the new act, ext written to
/// `o`; `a`, `e` are the layer's old act and ext. Same maths as [`rules_plain`] and
/// [`rules_countdown`] (each word is read before it is written).
fn rules_in_place(
    c: &Compiled,
    hc: [&mut [u64]; 2],
    ae: [&[u64]; 2],
    t: &mut [&mut [u64]],
    f: (&[u64], &[u64]),
    o: [&mut [u64]; 2],
) {
    #[cfg(target_arch = "x86_64")]
    match c.simd {
        // SAFETY: Simd::Avx2 / Avx512 are only chosen when the CPU reports them (Simd::detect).
        Simd::Avx2 => return unsafe { rules_in_place_avx2(c.spec.t_ext, hc, ae, t, f, o) },
        Simd::Avx512 => return unsafe { rules_in_place_avx512(c.spec.t_ext, hc, ae, t, f, o) },
        Simd::Baseline => {}
    }
    rules_in_place_body(c.spec.t_ext, hc, ae, t, f, o)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn rules_in_place_avx2(
    t_ext: u32,
    hc: [&mut [u64]; 2],
    ae: [&[u64]; 2],
    t: &mut [&mut [u64]],
    f: (&[u64], &[u64]),
    o: [&mut [u64]; 2],
) {
    rules_in_place_body(t_ext, hc, ae, t, f, o)
}

/// The same loop compiled for AVX-512 (three-input logic in one `vpternlogq`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512vbmi2")]
unsafe fn rules_in_place_avx512(
    t_ext: u32,
    hc: [&mut [u64]; 2],
    ae: [&[u64]; 2],
    t: &mut [&mut [u64]],
    f: (&[u64], &[u64]),
    o: [&mut [u64]; 2],
) {
    rules_in_place_body(t_ext, hc, ae, t, f, o)
}

#[inline(always)]
fn rules_in_place_body(
    t_ext: u32,
    [h, cl]: [&mut [u64]; 2],
    [a, e]: [&[u64]; 2],
    t: &mut [&mut [u64]],
    (fa, fe): (&[u64], &[u64]),
    [oa, oe]: [&mut [u64]; 2],
) {
    let n = fa.len();
    let (h, cl, a, e, fe, oa, oe) =
        (&mut h[..n], &mut cl[..n], &a[..n], &e[..n], &fe[..n], &mut oa[..n], &mut oe[..n]);
    if t.is_empty() {
        for i in 0..n {
            let (hw, aw, cw, ew) = (h[i], a[i], cl[i], e[i]);
            h[i] = hw & !aw;
            oa[i] = !aw & hw & fa[i];
            cl[i] = (cw | aw) & !ew;
            oe[i] = !ew & cw & fe[i];
        }
        return;
    }
    let tconst = t_ext - 1;
    let tb = t.len();
    for i in 0..n {
        let (hw, aw, cw, ew) = (h[i], a[i], cl[i], e[i]);
        let mut nz = 0;
        let mut high = 0;
        for (b, tp) in t.iter().enumerate() {
            nz |= tp[i];
            if b > 0 {
                high |= tp[i];
            }
        }
        let kill = t[0][i] & !high;
        let c1 = (cw | aw) & !kill;
        let mut borrow = nz;
        for b in 0..tb {
            let tw = t[b][i];
            let dec = tw ^ borrow;
            borrow &= !tw;
            let set = if (tconst >> b) & 1 == 1 { ew } else { 0 };
            t[b][i] = (set | (!ew & dec)) & c1;
        }
        h[i] = hw & !aw;
        oa[i] = !aw & hw & fa[i];
        cl[i] = c1;
        oe[i] = !ew & cw & fe[i] & !nz;
    }
}

/// Eqs. 1–3, 7, 8 with T_ext = 1 (no countdown): the hot loop.
#[inline(always)]
fn rules_plain(s: &[&[u64]], fa: &[u64], fe: &[u64], o: &mut [&mut [u64]]) {
    let n = fa.len();
    let (h, a, cl, e) = (&s[0][..n], &s[1][..n], &s[2][..n], &s[3][..n]);
    let (fa, fe) = (&fa[..n], &fe[..n]);
    let [oh, oa, oc, oe] = o else { unreachable!("four planes without a countdown") };
    let (oh, oa, oc, oe) = (&mut oh[..n], &mut oa[..n], &mut oc[..n], &mut oe[..n]);
    for i in 0..n {
        let (hw, aw, cw, ew) = (h[i], a[i], cl[i], e[i]);
        oh[i] = hw & !aw;
        oa[i] = !aw & hw & fa[i];
        oc[i] = (cw | aw) & !ew;
        oe[i] = !ew & cw & fe[i];
    }
}

/// The same with the bit-sliced T_ext countdown (see [`crate::rule`]).
#[inline(always)]
fn rules_countdown(s: &[&[u64]], fa: &[u64], fe: &[u64], o: &mut [&mut [u64]], tconst: u32) {
    let n = fa.len();
    let tb = s.len() - 4;
    for i in 0..n {
        let (hw, aw, cw, ew) = (s[0][i], s[1][i], s[2][i], s[3][i]);
        let mut nz = 0;
        let mut high = 0;
        for t in 0..tb {
            nz |= s[4 + t][i];
            if t > 0 {
                high |= s[4 + t][i];
            }
        }
        let kill = s[4][i] & !high;
        let c1 = (cw | aw) & !kill;
        // Decrement where the count is non-zero; load T_ext − 1 where ext fires the countdown.
        let mut borrow = nz;
        for t in 0..tb {
            let tw = s[4 + t][i];
            let dec = tw ^ borrow;
            borrow &= !tw;
            let set = if (tconst >> t) & 1 == 1 { ew } else { 0 };
            o[4 + t][i] = (set | (!ew & dec)) & c1;
        }
        o[0][i] = hw & !aw;
        o[1][i] = !aw & hw & fa[i];
        o[2][i] = c1;
        o[3][i] = !ew & cw & fe[i] & !nz;
    }
}

/// Dobashi 2000's stochastic terms on the non-zero words of layer k, after the rules. Returns
/// the words the extinction visited (the layer's share of the next step's forcing, [`Balance`]).
fn apply_forcing(fc: &Active, k: usize, base: usize, tb: usize, o: &mut [&mut [u64]]) -> u32 {
    if fc.supply {
        for (v, field) in [(0, &fc.fields.hum), (1, &fc.fields.act)] {
            let list = field.layer_entries(k);
            for (i, &(n, id)) in list.iter().enumerate() {
                if let Some(&(_, ahead)) = list.get(i + PREFETCH_AHEAD) {
                    prefetch_word(field.entry(ahead));
                }
                let (n, l) = (n as usize, n as usize - base);
                o[v][l] |= bernoulli(field.entry(id), !o[v][l], fc.keys[v], n as u64);
            }
        }
    }
    let ext = &fc.fields.ext;
    if let Some((full, last)) = ext.background() {
        // Every word has a p_ext: visit the words with cloud (the eligible ones), taking the
        // listed exceptions in order and the background elsewhere.
        let wpr = fc.fields.dims.nx.div_ceil(64);
        let ragged = full != last;
        let sparse = ext.sparse_layer(k);
        let mut next = 0;
        let mut l = 0;
        let mut visits = 0;
        while let Some(found) = next_nonzero(o[2], l) {
            visits += 1;
            l = found;
            let n = base + l;
            while next < sparse.len() && (sparse[next].0 as usize) < n {
                next += 1;
            }
            if let Some(&(_, ahead)) = sparse.get(next + PREFETCH_AHEAD) {
                prefetch_word(ext.entry(ahead));
            }
            let fw = match sparse.get(next) {
                Some(&(m, id)) if m as usize == n => ext.entry(id),
                // The last word of a row differs only when nx is not a multiple of 64.
                _ if ragged && l % wpr == wpr - 1 => last,
                _ => full,
            };
            extinction(fc, fw, n, l, tb, o);
            l += 1;
        }
        return visits;
    }
    let mut visits = 0;
    for (n, fw) in ext.layer(k) {
        let l = n - base;
        if o[2][l] != 0 {
            visits += 1;
            extinction(fc, fw, n, l, tb, o);
        }
    }
    visits
}

/// Field words are requested this many list entries ahead: the tables (≈ 90 bytes per word of
/// a source) outgrow L2 at 256³ and a miss stalls the Bernoulli draws.
const PREFETCH_AHEAD: usize = 8;

/// Hint the cache to fetch a field word (both of its lines).
#[inline(always)]
fn prefetch_word(fw: &crate::forcing::FieldWord) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let p = fw as *const crate::forcing::FieldWord as *const i8;
        // SAFETY: prefetch is a hint; it never faults and reads nothing architecturally.
        unsafe {
            _mm_prefetch(p, _MM_HINT_T0);
            _mm_prefetch(p.wrapping_add(std::mem::size_of::<crate::forcing::FieldWord>() - 1), _MM_HINT_T0);
        }
    }
}

/// First index ≥ `from` of a non-zero word (8 words per test: cloud is sparse).
#[inline]
fn next_nonzero(words: &[u64], from: usize) -> Option<usize> {
    let mut i = from;
    while i < words.len() && !i.is_multiple_of(8) {
        if words[i] != 0 {
            return Some(i);
        }
        i += 1;
    }
    let tail = words.get(i..)?;
    let mut chunks = tail.chunks_exact(8);
    for c in chunks.by_ref() {
        if c.iter().fold(0, |a, w| a | w) != 0 {
            return c.iter().position(|&w| w != 0).map(|p| i + p);
        }
        i += 8;
    }
    chunks.remainder().iter().position(|&w| w != 0).map(|p| i + p)
}

/// p_ext on word l (grid word n) of a layer with cloud: remove it or seed ext (see [`ExtMode`]).
#[inline(always)]
fn extinction(
    fc: &Active,
    fw: &crate::forcing::FieldWord,
    n: usize,
    l: usize,
    tb: usize,
    o: &mut [&mut [u64]],
) {
    {
        match fc.ext_mode {
            ExtMode::Remove => {
                let m = bernoulli(fw, o[2][l], fc.keys[2], n as u64);
                o[2][l] &= !m;
                for t in 0..tb {
                    o[4 + t][l] &= !m;
                }
            }
            ExtMode::Seed => {
                let mut healthy = o[2][l] & !o[3][l];
                for t in 0..tb {
                    healthy &= !o[4 + t][l];
                }
                if healthy != 0 {
                    o[3][l] |= bernoulli(fw, healthy, fc.keys[2], n as u64);
                }
            }
        }
    }
}

/// Write layer results `so` (variable-major) into the slab shifted by the wind (sx, sy);
/// cells moved past the grid vanish, cells entering are empty.
fn advect(d: Dims, (sx, sy): (i64, i64), so: &[u64], planes: &mut [&mut [u64]], off: usize, nvar: usize) {
    let wpr = d.nx.div_ceil(64);
    let plane = wpr * d.ny;
    let mask = match d.nx % 64 {
        0 => !0u64,
        r => (1u64 << r) - 1,
    };
    for v in 0..nvar {
        let so = &so[v * plane..(v + 1) * plane];
        let dst = &mut planes[v][off..off + plane];
        dst.fill(0);
        if sx.unsigned_abs() as usize >= d.nx {
            continue;
        }
        for j in 0..d.ny {
            let sj = j as i64 - sy;
            if sj < 0 || sj >= d.ny as i64 {
                continue;
            }
            let sj = sj as usize;
            let drow = &mut dst[j * wpr..(j + 1) * wpr];
            or_shift_row(drow, &so[sj * wpr..(sj + 1) * wpr], -sx, d.nx, Boundary::Removed);
            drow[wpr - 1] &= mask;
        }
    }
}

/// `f` = the plane words of `words` at one offset (dx, dy, dz) around layer k (table rules).
pub(crate) fn stencil_one(
    d: Dims,
    wpr: usize,
    b: Boundary,
    words: &[u64],
    o: [i32; 3],
    k: usize,
    f: &mut [u64],
    edges: &(Vec<u64>, Vec<u64>),
) {
    let g = [Group { dy: o[1], dz: o[2], dxs: vec![o[0]] }];
    stencil(Simd::detect(), d, wpr, b, words, &g, k, f, edges);
}

/// The forcing and wind of a step applied to an already computed next state `dst` (for rules
/// that compute the next state elsewhere, e.g. truth tables): exactly what [`step`] does after
/// the rules, layer by layer.
pub fn post(dst: &mut State, forcing: Option<&Active>, shift: &[(i64, i64)], parallel: bool) {
    let moved_any = shift.iter().any(|s| *s != (0, 0));
    if forcing.is_none() && !moved_any {
        return;
    }
    let d = dst.dims;
    let wpr = d.nx.div_ceil(64);
    let plane = wpr * d.ny;
    let tb = dst.timer.len();
    let threads = if parallel { rayon::current_num_threads() } else { 1 };
    let per = if threads <= 1 { d.nz } else { d.nz.div_ceil(threads * 4).max(1) };
    let chunk = per * plane;
    let State { hum, act, cld, ext, timer, .. } = dst;
    let mut outs: Vec<std::slice::ChunksMut<'_, u64>> = [hum, act, cld, ext]
        .into_iter()
        .chain(timer.iter_mut())
        .map(|g| g.words_mut().chunks_mut(chunk))
        .collect();
    let mut slabs: Vec<(usize, Vec<&mut [u64]>)> = Vec::new();
    for s in 0..d.nz.div_ceil(per) {
        slabs.push((s * per, outs.iter_mut().map(|it| it.next().expect("slab count")).collect()));
    }
    let job = |(k0, mut planes): (usize, Vec<&mut [u64]>)| {
        let mut scratch = if moved_any { vec![0u64; plane * (4 + tb)] } else { Vec::new() };
        for k in k0..(k0 + per).min(d.nz) {
            let off = (k - k0) * plane;
            if let Some(fc) = forcing {
                let mut outv: Vec<&mut [u64]> = planes.iter_mut().map(|p| &mut p[off..off + plane]).collect();
                apply_forcing(fc, k, k * plane, tb, &mut outv);
            }
            let sh = shift.get(k).copied().unwrap_or((0, 0));
            if sh != (0, 0) {
                for (v, p) in planes.iter().enumerate() {
                    scratch[v * plane..(v + 1) * plane].copy_from_slice(&p[off..off + plane]);
                }
                advect(d, sh, &scratch, &mut planes, off, 4 + tb);
            }
        }
    };
    if threads <= 1 || slabs.len() == 1 {
        slabs.into_iter().for_each(job);
    } else {
        slabs.into_par_iter().for_each(job);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    #[test]
    fn slabs_cover_every_layer_and_share_the_cost() {
        let mut rng = SplitMix64::new(0xb1a5);
        for case in 0..2000 {
            let nz = 1 + (rng.next_u64() % 130) as usize;
            let n = 1 + (rng.next_u64() % 9) as usize;
            // Mostly light layers with a few heavy ones, as the forcing makes them.
            let cost: Vec<u64> = (0..nz)
                .map(|_| match rng.next_u64() % 8 {
                    0 => rng.next_u64() % 5000,
                    1 => 0,
                    _ => 1 + rng.next_u64() % 40,
                })
                .collect();
            let b = plan_slabs(&cost, n);
            assert!(!b.is_empty() && b.len() <= n.min(nz), "case {case}: {b:?}");
            assert_eq!(b[0].0, 0, "case {case}");
            assert_eq!(b.last().unwrap().1, nz, "case {case}");
            assert!(b.windows(2).all(|w| w[0].1 == w[1].0), "case {case}: {b:?}");
            assert!(b.iter().all(|&(k0, k1)| k0 < k1), "case {case}: {b:?}");
            // Each slab holds at most its share plus two layers (one either side of a cut).
            let total: u64 = cost.iter().sum();
            let max = cost.iter().copied().max().unwrap_or(0);
            for &(k0, k1) in &b {
                let c: u64 = cost[k0..k1].iter().sum();
                assert!(c <= total / n as u64 + 2 * max, "case {case}: {c} of {total} in {b:?}");
            }
            if n <= nz && cost.iter().all(|&c| c == cost[0] && c > 0) {
                assert_eq!(b.len(), n, "case {case}: uniform layers give every slab some");
            }
        }
    }

    #[test]
    fn any_set_finds_a_single_bit_on_every_instruction_set() {
        for simd in [Simd::Baseline, Simd::Avx2, Simd::Avx512].map(|s| s.min(Simd::detect())) {
            for n in [0, 1, 7, 31, 32, 33, 64, 100, 257] {
                let mut l = vec![0u64; n];
                assert!(!any_set(simd, &l), "{simd:?} {n}");
                for i in 0..n {
                    l[i] = 1 << (i % 64);
                    assert!(any_set(simd, &l), "{simd:?} {n} {i}");
                    l[i] = 0;
                }
            }
        }
    }

    #[test]
    fn every_slab_runs_once_on_any_thread_count() {
        for threads in 1..=4 {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            for n in [1, 2, 3, 5, 8, 17] {
                let runs: Vec<AtomicUsize> = (0..n).map(|_| AtomicUsize::new(0)).collect();
                pool.install(|| {
                    run_slabs((0..n).collect(), threads, |s: usize| {
                        runs[s].fetch_add(1, Ordering::Relaxed);
                    })
                });
                assert!(runs.iter().all(|r| r.load(Ordering::Relaxed) == 1), "{threads} threads, {n} slabs");
            }
        }
    }
}
