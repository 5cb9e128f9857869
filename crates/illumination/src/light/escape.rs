//! `escape`: multiple-scattering octaves weighted by how much cloud surrounds each point.
//!
//! Wrenninge-style octaves (see [`Octaves`]) give the multiply-scattered sunlight at x as
//! Σ_k (a·c)^k · T_sun^(b^k): octave k is light scattered about k more times, weaker (one
//! albedo and a loss c per octave) and reaching deeper (extinction scaled by b^k). They ignore
//! that light can only scatter again where there is cloud to scatter it: a point of a thin
//! wisp receives little but the direct beam, so `octaves` is +70–95 % too bright on thin
//! front-lit clouds. Here octave k is also weighted by the probability that light leaving x
//! meets cloud again rather than escaping,
//!
//!   E_k(x) = 1 − (1/6)·Σ_{±x,±y,±z} e^(−s·eb^k·τ(x, ω)),
//!
//! the complement of the mean transmittance to the outside over the six axis directions (a
//! Lebedev rule exact to degree 3), τ(x, ω) the optical depth from x to the box boundary along
//! ω. Deep in dense cloud E_k → 1 (the octaves as Wrenninge calibrated them, for thick
//! clouds); in a thin wisp E_k ≈ s·eb^k·τ̄, vanishing with the surrounding optical depth; at
//! the flat surface of a dense cloud E_k ≈ ½. The weight is E_k^p: with p = 2 (calibrated) an
//! octave needs cloud both where the light re-scatters and around it, so k-th order light in
//! a wisp fades like τ² rather than τ. The six directions are six plane sweeps
//! ([`super::sweep`]) along the grid axes (exact, no resampling), each emitting every octave.
//!
//! Octave k's phase lobe contracts (Wrenninge: g·d^k); it is stored as the mixture of the
//! scene's phase function (weight λ_k; λ_k = d^k gives the mean cosine g·d^k) and an
//! isotropic part:
//!
//!   sun(x) = T + Σ_k w_k·λ_k·e_k            (weighted by p(θ) in the eye pass)
//!   ms(x)  =     Σ_k w_k·(1 − λ_k)/(4π)·e_k,   w_k = (a·c)^k, e_k = T^(b^k)·E_k^p,
//!
//! T = e^(−τ_sun); the sky channels are those of `octaves` (diffusive, self-occluded sky).
//! Three terms added for issue #7 (dense front-lit and wispy front-lit clouds):
//!
//! - **Reach.** Each axis ray stands for a sixth of the sphere; cloud far along it covers
//!   only a small part of that cone, so the axis depths count cloud at distance r with weight
//!   e^(−r/reach) (a recursive window in the same sweeps, no extra cost). Without it a wisp in
//!   a wide field of wisps saw the whole field along the horizontal axes and got the multiple
//!   scattering of a thick cloud.
//! - **Diffusive tail.** The orders past the last octave, Σ_{k≥n}(a·c)^k (several times the
//!   octaves' own energy at albedo 0.98), kept as one isotropic term with weight `tail` times
//!   that sum, attenuated toward the sun at diffusion's rate κ = √(3(1−a)(1−a·g)) and weighted
//!   by the last octave's escape E^p, so it lives only deep in big dense clouds.
//! - **Flux lobe.** Diffuse light streams toward where it escapes: its radiance has a first
//!   moment j ≈ m/E, m = (1/6)·Σ_axes ω·e^(−rate·τ(ω)) (six-point rule, exact for P1). Its
//!   part along the sun axis is a lobe the sun channel can carry: λ_k = d^k − h·(j·ŝ)·|cos|
//!   (flux away from the sun weighted hn·h, |cos| the cosine between j and ŝ, the part of
//!   the flux that the sun axis represents). On the lit face of a dense cloud the reflected
//!   light streams back toward the sun, so λ_k < 0: brighter seen from the sun side, as the
//!   path tracer shows, where the isotropic octaves were 13 % too dark. Clipped so ms ≥ 0
//!   and sun ≥ T/2, energy kept.
//!
//! Constants calibrated on procedural training clouds and the two benchmark scenes the model
//! missed (bench example `light_accuracy`, see docs/light-accuracy.md), checked on the rest.

use super::models::{info, integrator_of, integrator_spec, sky_of, sky_specs, Integrator, Octaves, SkyTerm};
use super::sweep::{self, transmittance, SweepSpec};
use super::{LightModel, LightVolume};
use crate::VolumeScene;
use glam::Vec3;
use nimbus_core::{geom::check_memory, Bbox, Dims, Entry, ParamKind, ParamSpec, Resolved, Result};
use nimbus_density::{DensityGrid, Occupancy};
use rayon::prelude::*;
use std::f32::consts::PI;
use std::sync::{Arc, Mutex};

/// Most octaves the model takes (the escape sweeps emit one channel per octave above the first).
pub const MAX_OCTAVES: usize = 8;

/// The six axis directions with equal weights.
const AXES: [Vec3; 6] = [Vec3::X, Vec3::NEG_X, Vec3::Y, Vec3::NEG_Y, Vec3::Z, Vec3::NEG_Z];

/// Octaves weighted by the local escape probability (see the module doc).
#[derive(Debug)]
pub struct Escape {
    /// Number of octaves, 1..=[`MAX_OCTAVES`] (1: single scattering only).
    pub octaves: usize,
    /// Extinction scale per octave (Wrenninge's a).
    pub b: f32,
    /// Contribution per octave before albedo (Wrenninge's c).
    pub c: f32,
    /// Scale of the optical depth in the escape probability.
    pub s: f32,
    /// Escape rate ratio per octave: octave k's escape probability takes s·eb^k·τ.
    pub eb: f32,
    /// Lobe contraction per octave: octave k keeps the fraction d^k of the phase lobe.
    pub d: f32,
    /// The escape depths are swept on a grid this many times coarser (1: the density grid).
    pub coarse: usize,
    /// Power of the escape probability (octave k weighted by E_k^p).
    pub p: f32,
    /// Reach of the escape depths (scene length units): cloud at distance r along an axis
    /// counts with weight e^(−r/reach) (infinite: to the box boundary).
    pub reach: f32,
    /// Fraction of the octave series' remainder Σ_{k≥n}(a·c)^k kept as one diffusive term.
    pub tail: f32,
    /// Weight of the diffuse flux in the octaves' lobes (see the module doc).
    pub h: f32,
    /// The flux lobe's weight for flux away from the sun, as a fraction of `h`.
    pub hn: f32,
    pub integrator: Integrator,
    pub sky: SkyTerm,
    /// Axis depths and the coarse density of the last computation, reused.
    scratch: Mutex<DepthScratch>,
    /// The coarse sky's buffers, kept between passes.
    sky_buffers: Arc<super::sky::SkyBuffers>,
}

impl Escape {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        octaves: usize,
        b: f32,
        c: f32,
        s: f32,
        eb: f32,
        d: f32,
        p: f32,
        coarse: usize,
        integrator: Integrator,
        sky: SkyTerm,
    ) -> Escape {
        Escape {
            octaves,
            b,
            c,
            s,
            eb,
            d,
            p,
            coarse,
            reach: f32::INFINITY,
            tail: 0.0,
            h: 0.0,
            hn: 1.0,
            integrator,
            sky,
            scratch: Mutex::new(DepthScratch::default()),
            sky_buffers: Default::default(),
        }
    }

    /// The tail's weight over (a·c)^n: tail/(1 − a·c).
    pub fn tail_weight(&self, albedo: f32) -> f32 {
        let ac = albedo * self.c;
        if ac < 1.0 {
            self.tail / (1.0 - ac)
        } else {
            0.0
        }
    }

    /// Escape rate of octave k ≥ 1 (the tail takes the last octave's).
    pub fn rate(&self, k: usize) -> f32 {
        self.s * self.eb.powi(k as i32)
    }

    /// Per octave k = 1..n−1: the weight of its lobed part (a·c)^k·d^k (carried by the
    /// `sun` channel), of its isotropic part (a·c)^k·(1 − d^k)/(4π) (the `ms` channel), and
    /// its extinction scale b^k.
    pub fn octave_terms(&self, albedo: f32) -> Vec<[f32; 3]> {
        self.octave_terms_with(albedo, 0.0)
    }

    /// [`Self::octave_terms`] with diffusion's κ (the tail's extinction scale), and the tail
    /// as a last term [0, w_tail/(4π), κ] when `tail` > 0.
    pub fn octave_terms_with(&self, albedo: f32, kappa: f32) -> Vec<[f32; 3]> {
        let n = self.octaves.min(MAX_OCTAVES);
        let ac = albedo * self.c;
        let mut t: Vec<[f32; 3]> = (1..n)
            .map(|k| {
                let k = k as i32;
                let w = ac.powi(k);
                let lobe = self.d.powi(k);
                [w * lobe, w * (1.0 - lobe) / (4.0 * PI), self.b.powi(k)]
            })
            .collect();
        if self.tail > 0.0 && n > 1 && ac < 1.0 {
            // Orders n.. as one isotropic term, attenuated at diffusion's rate.
            let w = ac.powi(n as i32) * self.tail_weight(albedo);
            t.push([0.0, w / (4.0 * PI), kappa.max(self.b.powi(n as i32))]);
        }
        t
    }
}

/// x^p for x in [0, 1]: exact products for the integer powers 1, 2, 3 (the calibrated
/// value is 2), powf otherwise.
#[inline(always)]
fn power(x: f32, p: f32) -> f32 {
    if p == 1.0 {
        x
    } else if p == 2.0 {
        x * x
    } else if p == 3.0 {
        x * x * x
    } else if x > 0.0 {
        x.powf(p)
    } else {
        0.0
    }
}

/// The optical depth from each cell to the box boundary along each of the six axis
/// directions, one channel per direction in `outs` (resized to the grid; valid on the cells
/// of occupied bricks): six plane sweeps along the grid axes, exact (no resampling), in
/// parallel (the same values for any thread count).
pub fn axis_depths(scene: &VolumeScene, outs: &mut Vec<Vec<f32>>) -> Result<()> {
    axis_depths_within(scene, f32::INFINITY, outs)
}

/// [`axis_depths`] with the cloud at distance r (scene length units) weighted by
/// e^(−r/reach) (a recursive window along each axis; infinite reach: [`axis_depths`]).
pub fn axis_depths_within(scene: &VolumeScene, reach: f32, outs: &mut Vec<Vec<f32>>) -> Result<()> {
    axis_depths_reusing(scene, reach, outs, &mut None)
}

/// What the six depth channels of a [`DepthScratch`] hold outside the cells the next sweeps
/// write: zero, except on the cells of the occupied bricks of `occ` (a grid of `dims`).
#[derive(Debug)]
struct Written {
    dims: Dims,
    occ: Arc<Occupancy>,
}

/// [`axis_depths_within`] into channels that an earlier call left as `written` says (None:
/// unknown, zeroed whole): only the cells of bricks occupied then and empty now are zeroed (the
/// sweeps overwrite every cell of an occupied brick, and the rest is zero), so the channels
/// equal freshly zeroed ones swept. `written` then describes this call's sweeps.
fn axis_depths_reusing(
    scene: &VolumeScene,
    reach: f32,
    outs: &mut Vec<Vec<f32>>,
    written: &mut Option<Written>,
) -> Result<()> {
    let dims = scene.density.dims;
    let h = scene.density.bbox.cell_size(dims);
    let n = dims.cells();
    check_memory((n * 4 * AXES.len()) as u64, &format!("the escape channels of a {dims} grid"))?;
    let occ = &scene.occupancy;
    let prev = written.take().filter(|w| {
        w.dims == dims
            && w.occ.brick == occ.brick
            && w.occ.bdims == occ.bdims
            && w.occ.max.len() == occ.max.len()
            && outs.len() == AXES.len()
            && outs.iter().all(|o| o.len() == n)
    });
    outs.resize_with(AXES.len(), Vec::new);
    // The six sweeps are independent: run side by side, each on one worker (a sweep's own
    // pipelined workers only spin against each other on this small coarse grid).
    outs.par_iter_mut().zip(AXES).for_each(|(o, dir)| {
        let step = dir.abs().dot(h);
        let w = if reach.is_finite() { (-step / reach.max(1e-6)).exp() } else { 1.0 };
        // Cells outside occupied bricks are read by the coarse interpolation: zero.
        match &prev {
            Some(p) => zero_emptied(o, dims, &p.occ, occ),
            None => {
                o.clear();
                o.resize(n, 0.0);
            }
        }
        sweep::serial(|| {
            sweep::sweep(
                scene,
                SweepSpec {
                    dir,
                    default: 0.0,
                    step: |prev, tau| {
                        if w == 1.0 {
                            (prev + tau).min(1e30)
                        } else {
                            sweep::flush(prev * w + tau).min(1e30)
                        }
                    },
                    emit: |tau| [tau],
                    outs: [o.as_mut_slice()],
                    accumulate: false,
                },
            )
        });
    });
    *written = Some(Written { dims, occ: occ.clone() });
    Ok(())
}

/// Zero the cells of `o` (a channel of a `d` grid) in bricks occupied in `old` and empty in `new`.
fn zero_emptied(o: &mut [f32], d: Dims, old: &Occupancy, new: &Occupancy) {
    let (b, bd) = (new.brick, new.bdims);
    for bk in 0..bd.nz {
        for bj in 0..bd.ny {
            let at = bd.index(0, bj, bk);
            let (was, now) = (&old.max[at..at + bd.nx], &new.max[at..at + bd.nx]);
            for bi in 0..bd.nx {
                if was[bi] == 0.0 || now[bi] != 0.0 {
                    continue;
                }
                let xs = bi * b..((bi + 1) * b).min(d.nx);
                for k in bk * b..((bk + 1) * b).min(d.nz) {
                    for j in bj * b..((bj + 1) * b).min(d.ny) {
                        let row = d.index(0, j, k);
                        o[row + xs.start..row + xs.end].fill(0.0);
                    }
                }
            }
        }
    }
}

/// E = 1 − (1/6)·Σ_axes e^(−r·τ_axis) from the six axis depths of a cell.
#[inline(always)]
fn escape_of(tau: &[f32; 6], r: f32) -> f32 {
    let mut v = 0.0;
    for t in tau {
        v += transmittance(r * t);
    }
    (1.0 - v / 6.0).clamp(0.0, 1.0)
}

fn depths_at(depths: &[Vec<f32>], i: usize) -> [f32; 6] {
    std::array::from_fn(|j| depths[j][i])
}

/// The scene on a grid `f` times coarser (each coarse cell the mean of its f³ fine cells; the
/// box extended to whole coarse cells with empty cells), for the escape depths: they describe
/// the cloud around a point over several cells, so the coarse grid keeps them to a few
/// per cent at 1/f³ of the cost.
pub fn coarse_scene(scene: &VolumeScene, f: usize) -> Result<VolumeScene> {
    coarse_scene_into(scene, f, &mut CoarseBuf::default(), false)
}

/// The reused buffers of the escape depths between passes.
#[derive(Debug, Default)]
struct DepthScratch {
    /// The six axis-depth channels (fine or coarse grid).
    depths: Vec<Vec<f32>>,
    /// What `depths` holds outside the cells the next sweeps write (None: unknown).
    written: Option<Written>,
    coarse: CoarseBuf,
}

/// A coarse density grid kept between passes: zero except on the x range `rows[r]` of each
/// coarse row r (the cells the last build wrote), so a new build zeroes only those.
#[derive(Debug, Default)]
pub(super) struct CoarseBuf {
    dims: Option<Dims>,
    data: Vec<f32>,
    rows: Vec<(usize, usize)>,
}

/// [`coarse_scene`] into `buf`'s buffer (its data moves into the returned scene's grid; give
/// it back with [`CoarseBuf::recover`]). Visits only the coarse cells of fine occupied bricks:
/// each coarse cell is summed z, y, x as before, and cells touching only empty bricks are 0
/// (the sum of their zeros), so the grid and its occupancy equal a full build's. With `mean`
/// a coarse cell at an odd edge is the mean of the fine cells it holds (the coarse sky's
/// downsampling); without, the sum over f³ (missing cells count as empty; `escape`'s). The
/// two agree bit for bit on whole coarse cells.
pub(super) fn coarse_scene_into(
    scene: &VolumeScene,
    f: usize,
    buf: &mut CoarseBuf,
    mean: bool,
) -> Result<VolumeScene> {
    let g = &scene.density;
    let d = g.dims;
    let dc = Dims { nx: d.nx.div_ceil(f), ny: d.ny.div_ceil(f), nz: d.nz.div_ceil(f) };
    check_memory((dc.cells() * 4) as u64, &format!("a {dc} coarse density grid"))?;
    let h = g.bbox.cell_size(d);
    let size = glam::Vec3::new((dc.nx * f) as f32, (dc.ny * f) as f32, (dc.nz * f) as f32) * h;
    let bbox = Bbox::new(g.bbox.min, g.bbox.min + size)?;
    if buf.dims != Some(dc) || buf.data.len() != dc.cells() || buf.rows.len() != dc.ny * dc.nz {
        buf.dims = Some(dc);
        buf.data = vec![0.0f32; dc.cells()];
        buf.rows = vec![(0, 0); dc.ny * dc.nz];
    }
    let inv = 1.0 / (f * f * f) as f32;
    // Fine cells of coarse index c along an axis of n fine cells, and the bricks they touch.
    let span = |c: usize, n: usize| c * f..((c + 1) * f).min(n);
    let occ = &scene.occupancy;
    let bs = occ.brick;
    let bricks = |r: &std::ops::Range<usize>| r.start / bs..(r.end - 1) / bs + 1;
    let valid = |v: f32| v.is_finite() && v >= 0.0;
    let all_valid = buf
        .data
        .par_chunks_mut(dc.nx * dc.ny)
        .zip(buf.rows.par_chunks_mut(dc.ny))
        .enumerate()
        .map(|(kc, (slab, rows))| {
            let (ks, bk) = (span(kc, d.nz), bricks(&span(kc, d.nz)));
            let mut ok = true;
            // Per coarse row: the fine bricks occupied in any of its fine rows, whose runs give
            // the runs of coarse cells to sum (the others touch only empty bricks: 0).
            let nbx = occ.bdims.nx;
            let mut hit = vec![false; nbx];
            // The brick rows `hit` was last gathered over (coarse rows in one brick row share it).
            let mut hit_of = None;
            let mut any = false;
            let mut acc = vec![0.0f32; dc.nx];
            // Coarse cells of f whole fine cells (all but a partial last one).
            let whole = d.nx / f;
            for (jc, written) in rows.iter_mut().enumerate() {
                let out = &mut slab[jc * dc.nx..(jc + 1) * dc.nx];
                let (lo, hi) = std::mem::take(written);
                out[lo..hi].fill(0.0);
                let (js, bj) = (span(jc, d.ny), bricks(&span(jc, d.ny)));
                // 1/(fine cells of a whole coarse cell of this row), and the count of one of f
                // fine rows' worth per partial cell.
                let rows_in = if mean { js.len() * ks.len() } else { f * f };
                let inv_whole = if mean { 1.0 / (f * rows_in) as f32 } else { inv };
                if hit_of.as_ref() != Some(&bj) {
                    hit.fill(false);
                    for k in bk.clone() {
                        for j in bj.clone() {
                            let at = occ.bdims.index(0, j, k);
                            for (h, &m) in hit.iter_mut().zip(&occ.max[at..at + nbx]) {
                                *h |= m != 0.0;
                            }
                        }
                    }
                    any = hit.iter().any(|&h| h);
                    hit_of = Some(bj.clone());
                }
                if !any {
                    continue;
                }
                let (mut lo, mut hi) = (dc.nx, 0);
                let mut bi = 0;
                while bi < nbx {
                    if !hit[bi] {
                        bi += 1;
                        continue;
                    }
                    let b0 = bi;
                    while bi < nbx && hit[bi] {
                        bi += 1;
                    }
                    // Coarse cells whose fine cells meet bricks b0..bi.
                    let (c0, c1) = (b0 * bs / f, ((bi * bs).min(d.nx) - 1) / f + 1);
                    let cw = c1.min(whole).max(c0);
                    // Whole cells row by row (per cell the fine values in z, y, x order, as
                    // one cell's loop adds them), a partial last cell on its own.
                    let acc = &mut acc[c0..c1];
                    acc.fill(0.0);
                    let (aw, ap) = acc.split_at_mut(cw - c0);
                    // The up to f×f fine rows, in z, y order.
                    let rows = || {
                        ks.clone().flat_map(|k| js.clone().map(move |j| &g.data[d.index(0, j, k)..][..d.nx]))
                    };
                    if f == 2 {
                        let mut r2: [&[f32]; 4] = [&[]; 4];
                        let mut nr = 0;
                        for row in rows() {
                            r2[nr] = row;
                            nr += 1;
                        }
                        pair_sums(&r2[..nr], c0, aw);
                    } else {
                        for row in rows() {
                            for (a, p) in aw.iter_mut().zip(row[f * c0..f * cw].chunks_exact(f)) {
                                for v in p {
                                    *a += v;
                                }
                            }
                        }
                    }
                    for row in rows() {
                        for (a, ic) in ap.iter_mut().zip(cw..c1) {
                            for v in &row[span(ic, d.nx)] {
                                *a += v;
                            }
                        }
                    }
                    for ((o, &sum), ic) in out[c0..c1].iter_mut().zip(acc.iter()).zip(c0..) {
                        let v = if ic < cw || !mean {
                            sum * inv_whole
                        } else {
                            sum * (1.0 / (span(ic, d.nx).len() * rows_in) as f32)
                        };
                        ok &= valid(v);
                        *o = v;
                    }
                    (lo, hi) = (lo.min(c0), c1);
                }
                *written = (lo, hi);
            }
            ok
        })
        .reduce(|| true, |a, b| a && b);
    let data = std::mem::take(&mut buf.data);
    let grid = if all_valid {
        DensityGrid { dims: dc, bbox, data }
    } else {
        // The same error as for any grid of such values (the first bad cell).
        buf.rows.clear();
        DensityGrid::from_data(dc, bbox, data)?
    };
    let occupancy = coarse_occupancy(&grid, bs, &buf.rows);
    Ok(VolumeScene { occupancy: Arc::new(occupancy), density: Arc::new(grid), ..scene.clone() })
}

/// `acc[q]` += row[2c] then row[2c + 1] for each row in order, c = c0 + q (the whole coarse
/// cells of a 2× coarse row; the order of one cell's loop, so the same bits). With AVX2 eight
/// cells at a time: the even and odd fine values split by shuffles, the sums in registers.
fn pair_sums(rows: &[&[f32]], c0: usize, acc: &mut [f32]) {
    let n = acc.len();
    for r in rows {
        assert!(r.len() >= 2 * (c0 + n), "a fine row shorter than its coarse cells");
    }
    let mut q = 0;
    #[cfg(target_arch = "x86_64")]
    if sweep::use_avx2() {
        // SAFETY: the CPU has AVX2; every row holds 2·(c0 + n) values (checked above).
        q = unsafe { pair_sums_avx2(rows, c0, acc) };
    }
    for q in q..n {
        let c = c0 + q;
        let mut a = acc[q];
        for r in rows {
            a += r[2 * c];
            a += r[2 * c + 1];
        }
        acc[q] = a;
    }
}

/// The AVX2 part of [`pair_sums`]: cells in blocks of eight; returns how many it summed.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn pair_sums_avx2(rows: &[&[f32]], c0: usize, acc: &mut [f32]) -> usize {
    use std::arch::x86_64::*;
    let n = acc.len() / 8 * 8;
    let mut q = 0;
    while q < n {
        // SAFETY: q + 8 ≤ acc.len(), and each row holds 2·(c0 + acc.len()) ≥ 2·(c0 + q) + 16
        // values (the caller's check).
        unsafe {
            let mut a = _mm256_loadu_ps(acc.as_ptr().add(q));
            for r in rows {
                let p = r.as_ptr().add(2 * (c0 + q));
                let (v0, v1) = (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8)));
                // Per 128-bit lane: (v0 evens, v1 evens) and (v0 odds, v1 odds); the 64-bit
                // permute puts the cells in order.
                let ev = _mm256_shuffle_ps::<0b10_00_10_00>(v0, v1);
                let od = _mm256_shuffle_ps::<0b11_01_11_01>(v0, v1);
                let ev = _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(ev)));
                let od = _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(od)));
                a = _mm256_add_ps(a, ev);
                a = _mm256_add_ps(a, od);
            }
            _mm256_storeu_ps(acc.as_mut_ptr().add(q), a);
        }
        q += 8;
    }
    n
}

impl CoarseBuf {
    /// Take back the data of a grid built by [`coarse_scene_into`] (if nothing else holds it).
    pub(super) fn recover(&mut self, scene: VolumeScene) {
        match Arc::try_unwrap(scene.density) {
            Ok(g) if Some(g.dims) == self.dims => self.data = g.data,
            _ => self.data = Vec::new(),
        }
    }
}

/// `Occupancy::build(grid, brick)` of a coarse grid that is zero outside the x range
/// `rows[r]` of each row r: bricks whose dilated block misses those ranges get the majorant
/// of zeros (0), the others the same maximum over the same cells.
fn coarse_occupancy(grid: &DensityGrid, brick: usize, rows: &[(usize, usize)]) -> Occupancy {
    let brick = brick.max(1);
    let d = grid.dims;
    let bdims = Dims { nx: d.nx.div_ceil(brick), ny: d.ny.div_ceil(brick), nz: d.nz.div_ceil(brick) };
    let dilated = |b: usize, n: usize| (b * brick).saturating_sub(1)..((b + 1) * brick + 1).min(n);
    let mut max = vec![0.0f32; bdims.cells()];
    if rows.len() != d.ny * d.nz {
        // No row ranges (an invalid grid never gets here): every brick.
        return Occupancy::build(grid, brick);
    }
    max.par_chunks_mut(bdims.nx * bdims.ny).enumerate().for_each(|(bk, layer)| {
        for bj in 0..bdims.ny {
            // The x hull of the written ranges of the rows the dilated bricks cover.
            let (mut lo, mut hi) = (d.nx, 0);
            for k in dilated(bk, d.nz) {
                for j in dilated(bj, d.ny) {
                    let (a, b) = rows[k * d.ny + j];
                    if a < b {
                        (lo, hi) = (lo.min(a), hi.max(b));
                    }
                }
            }
            if lo >= hi {
                continue;
            }
            for bi in 0..bdims.nx {
                let xs = dilated(bi, d.nx);
                if xs.end <= lo || xs.start >= hi {
                    continue;
                }
                let mut m = 0.0f32;
                for k in dilated(bk, d.nz) {
                    for j in dilated(bj, d.ny) {
                        let at = d.index(0, j, k);
                        let row = &grid.data[at + xs.start..at + xs.end];
                        m = m.max(row.iter().fold(0.0f32, |a, &b| if b > a { b } else { a }));
                    }
                }
                layer[bj * bdims.nx + bi] = nimbus_density::occupancy::inflate(m);
            }
        }
    });
    Occupancy { brick, bdims, max }
}

/// Per fine index along one axis: the two coarse cells around it and the weight of the second
/// (trilinear between coarse cell centres `f` fine cells apart, clamped at the edges).
pub(super) fn coarse_taps(fine: usize, coarse: usize, f: usize) -> Vec<(usize, usize, f32)> {
    (0..fine)
        .map(|x| {
            let c = ((x as f32 + 0.5) / f as f32 - 0.5).clamp(0.0, (coarse - 1) as f32);
            let c0 = (c as usize).min(coarse.saturating_sub(2));
            let c1 = (c0 + 1).min(coarse - 1);
            (c0, c1, c - c0 as f32)
        })
        .collect()
}

/// The escape probabilities E = 1 − (1/6)·Σ_axes e^(−r·τ(x, ω)), one channel per rate in
/// `outs` (resized to the grid; valid on the cells of occupied bricks).
pub fn escape_channels(scene: &VolumeScene, rates: &[f32], outs: &mut Vec<Vec<f32>>) -> Result<()> {
    let mut depths = Vec::new();
    axis_depths(scene, &mut depths)?;
    let n = scene.density.dims.cells();
    outs.resize_with(rates.len(), Vec::new);
    for (o, &r) in outs.iter_mut().zip(rates) {
        o.resize(n, 0.0);
        super::for_each_occupied(scene, |i| o[i] = escape_of(&depths_at(&depths, i), r));
    }
    Ok(())
}

/// Runs `[i0, i1)` of row (j, k) covered by occupied bricks, adjacent bricks merged: the cells
/// the per-cell pass computes (the others keep the sun pass's values, and `ms` zero).
pub(super) fn occupied_runs(occ: &Occupancy, d: Dims, j: usize, k: usize, runs: &mut Vec<(usize, usize)>) {
    let bs = occ.brick;
    runs.clear();
    for bi in 0..occ.bdims.nx {
        if occ.max[occ.bdims.index(bi, j / bs, k / bs)] == 0.0 {
            continue;
        }
        let (a, b) = (bi * bs, ((bi + 1) * bs).min(d.nx));
        match runs.last_mut() {
            Some(r) if r.1 == a => r.1 = b,
            _ => runs.push((a, b)),
        }
    }
}

/// Widest vector of the per-cell pass (AVX-512: 16 lanes); its row buffers are this much longer.
const LANES: usize = 16;

/// Per-row buffers of the per-cell pass: the six axis depths and the sun optical depth of
/// each cell of a run, and the octave sums. Row-wise (structure of arrays) so the octave loops
/// are element-wise and vectorise; every cell gets exactly the scalar arithmetic.
struct RowScratch {
    axis: [Vec<f32>; 6],
    tau_sun: Vec<f32>,
    lobe: Vec<f32>,
    iso: Vec<f32>,
    xrows: XRows,
}

thread_local! {
    /// The per-cell pass's buffers on this thread, kept between passes (set up per pass they
    /// cost more than the pass on sparse clouds).
    static SCRATCH: std::cell::RefCell<Option<RowScratch>> = const { std::cell::RefCell::new(None) };
}

impl RowScratch {
    /// Sized for rows of `n` fine cells and coarse grid `dc`.
    fn fits(&self, n: usize, dc: Dims) -> bool {
        self.tau_sun.len() == n + LANES && self.xrows.nyc == dc.ny
    }

    fn new(n: usize, dc: Dims) -> RowScratch {
        RowScratch {
            axis: std::array::from_fn(|_| vec![0.0; n + LANES]),
            tau_sun: vec![0.0; n + LANES],
            lobe: vec![0.0; n + LANES],
            iso: vec![0.0; n + LANES],
            xrows: XRows::new(n, dc.ny),
        }
    }
}

/// Coarse depth rows interpolated along x to every fine cell (trilinear between
/// coarse cell centres: x first, then y, then z), computed on first use: each serves two fine rows
/// of each of two fine slices, so a fine cell pays one gathered lerp per axis instead of four,
/// and the y and z lerps run over contiguous rows. Two coarse slices are held, in slot
/// kc mod 2 (the two slices a fine slice interpolates between differ in parity).
struct XRows {
    nx: usize,
    nyc: usize,
    /// [slot][coarse row][axis][fine x].
    vals: Vec<f32>,
    /// Per slot and coarse row, `words` bit words: the blocks of [`XBLOCK`] fine cells
    /// computed for the slot's slice (a row's runs can lie far apart: a computed hull would
    /// compute the cells between them too).
    done: Vec<u64>,
    words: usize,
    /// Coarse slice held by each slot.
    slice: [usize; 2],
}

/// Fine cells per block of [`XRows::done`].
const XBLOCK: usize = 8;

impl XRows {
    fn new(nx: usize, nyc: usize) -> XRows {
        let words = nx.div_ceil(XBLOCK).div_ceil(64);
        XRows {
            nx,
            nyc,
            vals: vec![0.0; 2 * nyc * 6 * nx],
            done: vec![0; 2 * nyc * words],
            words,
            slice: [usize::MAX; 2],
        }
    }

    /// Make fine cells `xs` of row (jc, kc) available (only the blocks runs ask for: sparse
    /// clouds have short runs); returns the row's offset in `vals`. Inlined into the per-cell
    /// pass's SIMD builds.
    #[inline(always)]
    fn ensure(
        &mut self,
        depths: &[Vec<f32>],
        dc: Dims,
        tx: &[(usize, usize, f32)],
        pairs: bool,
        (jc, kc): (usize, usize),
        xs: (usize, usize),
    ) -> usize {
        let slot = kc % 2;
        let w = self.words;
        if self.slice[slot] != kc {
            self.slice[slot] = kc;
            self.done[slot * self.nyc * w..(slot + 1) * self.nyc * w].fill(0);
        }
        let row = slot * self.nyc + jc;
        let off = row * 6 * self.nx;
        let done = &mut self.done[row * w..(row + 1) * w];
        let r = dc.nx * (jc + dc.ny * kc);
        // Runs of blocks of xs not yet computed, each computed whole (the same value per cell
        // whenever it is computed).
        let (b0, b1) = (xs.0 / XBLOCK, xs.1.div_ceil(XBLOCK));
        let mut b = b0;
        while b < b1 {
            if done[b / 64] >> (b % 64) & 1 == 1 {
                b += 1;
                continue;
            }
            let s = b;
            while b < b1 && done[b / 64] >> (b % 64) & 1 == 0 {
                done[b / 64] |= 1 << (b % 64);
                b += 1;
            }
            let (p0, p1) = (s * XBLOCK, (b * XBLOCK).min(self.nx));
            for (a, ch) in depths.iter().enumerate() {
                let ch = &ch[r..r + dc.nx];
                let dst = &mut self.vals[off + a * self.nx..][p0..p1];
                // Each cell lerp(ch[i0], ch[i1], fx) by its taps; on a 2× grid the cells in
                // pairs with the taps' fixed weights (the same values, vectorised).
                super::sky::expand_row(ch, tx, p0, p1, dst, pairs);
            }
        }
        off
    }
}

#[inline(always)]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + t * (b - a)
}

/// glibc's `logf` table (`__logf_data`: 1/c and ln c of 16 subintervals of [0.7, 1.4]), ln 2
/// and its log1p polynomial, as glibc 2.28+ evaluates them (sysdeps/ieee754/flt-32/e_logf.c).
const LOGF_INVC: [f64; 16] = [
    f64::from_bits(0x3ff661ec79f8f3be),
    f64::from_bits(0x3ff571ed4aaf883d),
    f64::from_bits(0x3ff49539f0f010b0),
    f64::from_bits(0x3ff3c995b0b80385),
    f64::from_bits(0x3ff30d190c8864a5),
    f64::from_bits(0x3ff25e227b0b8ea0),
    f64::from_bits(0x3ff1bb4a4a1a343f),
    f64::from_bits(0x3ff12358f08ae5ba),
    f64::from_bits(0x3ff0953f419900a7),
    f64::from_bits(0x3ff0000000000000),
    f64::from_bits(0x3fee608cfd9a47ac),
    f64::from_bits(0x3feca4b31f026aa0),
    f64::from_bits(0x3feb2036576afce6),
    f64::from_bits(0x3fe9c2d163a1aa2d),
    f64::from_bits(0x3fe886e6037841ed),
    f64::from_bits(0x3fe767dcf5534862),
];
const LOGF_LOGC: [f64; 16] = [
    f64::from_bits(0xbfd57bf7808caade),
    f64::from_bits(0xbfd2bef0a7c06ddb),
    f64::from_bits(0xbfd01eae7f513a67),
    f64::from_bits(0xbfcb31d8a68224e9),
    f64::from_bits(0xbfc6574f0ac07758),
    f64::from_bits(0xbfc1aa2bc79c8100),
    f64::from_bits(0xbfba4e76ce8c0e5e),
    f64::from_bits(0xbfb1973c5a611ccc),
    f64::from_bits(0xbfa252f438e10c1e),
    f64::from_bits(0x0000000000000000),
    f64::from_bits(0x3faaa5aa5df25984),
    f64::from_bits(0x3fbc5e53aa362eb4),
    f64::from_bits(0x3fc526e57720db08),
    f64::from_bits(0x3fcbc2860d224770),
    f64::from_bits(0x3fd1058bc8a07ee1),
    f64::from_bits(0x3fd4043057b6ee09),
];
const LOGF_LN2: f64 = f64::from_bits(0x3fe62e42fefa39ef);
const LOGF_A: [f64; 3] = [
    f64::from_bits(0xbfd00ea348b88334),
    f64::from_bits(0x3fd5575b0be00b6a),
    f64::from_bits(0xbfdffffef20a4123),
];

/// ln x for a positive normal x, computed as glibc's `logf` does on a CPU with FMA (its
/// `__logf_fma` build, which glibc picks on every x86-64 CPU with FMA, so on every CPU with
/// AVX-512): x = 2^k·z, c the table point near z, ln x = k·ln 2 + ln c + log1p(z/c − 1), the
/// polynomial in double with fused multiply-adds in the order of that build, rounded to f32
/// once. Other inputs (zero, subnormal, negative, infinite, NaN) go to `f32::ln`. Every build
/// of [`neg_ln`] gives these bits (fused multiply-adds are exact roundings on any CPU).
#[inline(always)]
pub fn ln_fma(x: f32) -> f32 {
    let ix = x.to_bits();
    if ix.wrapping_sub(0x0080_0000) >= 0x7f80_0000 - 0x0080_0000 {
        return x.ln();
    }
    let tmp = ix.wrapping_sub(0x3f33_0000);
    let i = ((tmp >> 19) % 16) as usize;
    let k = (tmp as i32) >> 23;
    let iz = ix.wrapping_sub(tmp & 0xff80_0000);
    let z = f32::from_bits(iz) as f64;
    let r = z.mul_add(LOGF_INVC[i], -1.0);
    let y0 = (k as f64).mul_add(LOGF_LN2, LOGF_LOGC[i]);
    let y = r.mul_add(LOGF_A[1], LOGF_A[2]);
    let r2 = r * r;
    let y = r2.mul_add(LOGF_A[0], y);
    r2.mul_add(y, r + y0) as f32
}

/// dst = −ln(max(src, 1e−30)) per cell (the sun's optical depth from its transmittance), by
/// [`ln_fma`]: 16 cells at a time with AVX-512, else one at a time (FMA instructions where the
/// CPU has them). The same bits from every build.
pub fn neg_ln(src: &[f32], dst: &mut [f32]) {
    let n = src.len().min(dst.len());
    let (src, dst) = (&src[..n], &mut dst[..n]);
    #[cfg(target_arch = "x86_64")]
    if sweep::use_avx512() {
        // SAFETY: the CPU has AVX-512F.
        return unsafe { neg_ln_avx512(src, dst) };
    }
    #[cfg(target_arch = "x86_64")]
    if sweep::use_avx2() && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA.
        return unsafe { neg_ln_fma(src, dst) };
    }
    for (d, &t) in dst.iter_mut().zip(src) {
        *d = -ln_fma(t.max(1e-30));
    }
}

/// [`neg_ln`]'s scalar loop with the CPU's FMA instructions (mul_add is otherwise a call).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn neg_ln_fma(src: &[f32], dst: &mut [f32]) {
    for (d, &t) in dst.iter_mut().zip(src) {
        *d = -ln_fma(t.max(1e-30));
    }
}

/// [`neg_ln`] 16 cells at a time ([`neg_ln16`]), the last chunk padded with ones.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn neg_ln_avx512(src: &[f32], dst: &mut [f32]) {
    let n = src.len();
    let (mut inp, mut out) = ([1.0f32; 16], [0.0f32; 16]);
    let mut c = 0;
    while c + 16 <= n {
        inp.copy_from_slice(&src[c..c + 16]);
        // SAFETY: the caller's CPU has AVX-512F.
        unsafe { neg_ln16(&inp, &mut out) };
        dst[c..c + 16].copy_from_slice(&out);
        c += 16;
    }
    if c < n {
        inp = [1.0; 16];
        inp[..n - c].copy_from_slice(&src[c..]);
        // SAFETY: as above.
        unsafe { neg_ln16(&inp, &mut out) };
        dst[c..].copy_from_slice(&out[..n - c]);
    }
}

/// −ln(max(t, 1e−30)) of 16 values: the steps of [`ln_fma`] in two vectors of 8 doubles, the
/// table looked up by permutes; a chunk with any input outside the normal range goes through
/// [`ln_fma`] value by value.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn neg_ln16(inp: &[f32; 16], out: &mut [f32; 16]) {
    use std::arch::x86_64::*;
    // SAFETY: 16 f32 read from `inp`.
    let v = unsafe { _mm512_loadu_ps(inp.as_ptr()) };
    // max(t, 1e−30) as f32::max: vmaxps returns its second operand when either is NaN.
    let v = _mm512_max_ps(v, _mm512_set1_ps(1e-30));
    let ix = _mm512_castps_si512(v);
    let off = _mm512_sub_epi32(ix, _mm512_set1_epi32(0x0080_0000));
    if _mm512_cmpge_epu32_mask(off, _mm512_set1_epi32(0x7f00_0000)) != 0 {
        for (o, &t) in out.iter_mut().zip(inp) {
            *o = -ln_fma(t.max(1e-30));
        }
        return;
    }
    let tmp = _mm512_sub_epi32(ix, _mm512_set1_epi32(0x3f33_0000));
    let i = _mm512_and_si512(_mm512_srli_epi32::<19>(tmp), _mm512_set1_epi32(15));
    let k = _mm512_srai_epi32::<23>(tmp);
    let iz = _mm512_sub_epi32(ix, _mm512_and_si512(tmp, _mm512_set1_epi32(0xff80_0000u32 as i32)));
    // SAFETY: AVX-512F, as this function.
    let lo = unsafe { ln8(_mm512_castsi512_si256(iz), _mm512_castsi512_si256(k), _mm512_castsi512_si256(i)) };
    // SAFETY: as above.
    let hi = unsafe {
        ln8(
            _mm512_extracti64x4_epi64::<1>(iz),
            _mm512_extracti64x4_epi64::<1>(k),
            _mm512_extracti64x4_epi64::<1>(i),
        )
    };
    let both =
        _mm512_inserti64x4::<1>(_mm512_castsi256_si512(_mm256_castps_si256(lo)), _mm256_castps_si256(hi));
    // −ln: flip the sign bit.
    let neg = _mm512_xor_si512(both, _mm512_set1_epi32(i32::MIN));
    // SAFETY: 16 f32 written to `out`.
    unsafe { _mm512_storeu_si512(out.as_mut_ptr() as *mut __m512i, neg) };
}

/// ln of 8 values from their reduced mantissas z (bits `iz`), exponents `k` and table indices.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn ln8(
    iz: std::arch::x86_64::__m256i,
    k: std::arch::x86_64::__m256i,
    i: std::arch::x86_64::__m256i,
) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    // SAFETY: 8 f64 read from each half of the 16-entry tables.
    let (ic_lo, ic_hi, lc_lo, lc_hi) = unsafe {
        (
            _mm512_loadu_pd(LOGF_INVC.as_ptr()),
            _mm512_loadu_pd(LOGF_INVC[8..].as_ptr()),
            _mm512_loadu_pd(LOGF_LOGC.as_ptr()),
            _mm512_loadu_pd(LOGF_LOGC[8..].as_ptr()),
        )
    };
    let z = _mm512_cvtps_pd(_mm256_castsi256_ps(iz));
    let kd = _mm512_cvtepi32_pd(k);
    let idx = _mm512_cvtepu32_epi64(i);
    let invc = _mm512_permutex2var_pd(ic_lo, idx, ic_hi);
    let logc = _mm512_permutex2var_pd(lc_lo, idx, lc_hi);
    let r = _mm512_fmadd_pd(z, invc, _mm512_set1_pd(-1.0));
    let y0 = _mm512_fmadd_pd(kd, _mm512_set1_pd(LOGF_LN2), logc);
    let y = _mm512_fmadd_pd(r, _mm512_set1_pd(LOGF_A[1]), _mm512_set1_pd(LOGF_A[2]));
    let r2 = _mm512_mul_pd(r, r);
    let y = _mm512_fmadd_pd(r2, _mm512_set1_pd(LOGF_A[0]), y);
    _mm512_cvtpd_ps(_mm512_fmadd_pd(r2, y, _mm512_add_pd(r, y0)))
}

/// What the per-cell pass needs besides the cells: octave terms, escape rates, the power p
/// and the axis depths (fine, or coarse with the x taps of [`coarse_taps`]).
struct CellPass<'a> {
    terms: &'a [[f32; 3]],
    rates: &'a [f32],
    p: f32,
    /// Per term h·(a·c)^k (the flux part of its lobe; all zero: no flux term), and the
    /// direction toward the sun over 6.
    flux: &'a [f32],
    sun6: [f32; 3],
    hn: f32,
    /// Whether the last term is the tail (same escape rate as the octave before it).
    tail: bool,
    depths: &'a [Vec<f32>],
    dc: Dims,
    coarse: bool,
    tx: &'a [(usize, usize, f32)],
    /// The taps are a 2× coarser grid's (x rows interpolated in pairs).
    pairs: bool,
}

impl CellPass<'_> {
    /// The cells i0.. of row (j, k): `sun` (the sun pass's transmittance on entry) and `ms`
    /// get the octaves, per cell
    ///   sun = flush(T + Σ_k wl_k·e_k), ms = flush(Σ_k wi_k·e_k),
    ///   e_k = T^(b^k)·E_k^p, T^(b^k) = e^(−b^k·(−ln T)), E_k from the six axis depths.
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        s: &mut RowScratch,
        t: ((usize, usize, f32), (usize, usize, f32)),
        j: usize,
        k: usize,
        d: Dims,
        i0: usize,
        sun: &mut [f32],
        ms: &mut [f32],
    ) {
        #[cfg(target_arch = "x86_64")]
        if sweep::use_avx512() {
            // SAFETY: the CPU has AVX-512F. Rust never contracts a·b + c into an FMA on its
            // own, so the results are bit-identical to the portable path.
            return unsafe { self.run_avx512(s, t, j, k, d, i0, sun, ms) };
        }
        #[cfg(target_arch = "x86_64")]
        if sweep::use_avx2() {
            // SAFETY: the CPU has AVX2. No FMA is enabled, so the results are bit-identical
            // to the portable path (Rust never contracts a·b + c on its own).
            return unsafe { self.run_avx2(s, t, j, k, d, i0, sun, ms) };
        }
        self.run_body(s, t, j, k, d, i0, sun, ms)
    }

    /// [`Self::run_body`] compiled for AVX-512 (16 lanes: the octave loops are arithmetic-bound).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn run_avx512(
        &self,
        s: &mut RowScratch,
        t: ((usize, usize, f32), (usize, usize, f32)),
        j: usize,
        k: usize,
        d: Dims,
        i0: usize,
        sun: &mut [f32],
        ms: &mut [f32],
    ) {
        self.run_body(s, t, j, k, d, i0, sun, ms)
    }

    /// [`Self::run_body`] compiled for AVX2 (8 lanes instead of SSE2's 4).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn run_avx2(
        &self,
        s: &mut RowScratch,
        t: ((usize, usize, f32), (usize, usize, f32)),
        j: usize,
        k: usize,
        d: Dims,
        i0: usize,
        sun: &mut [f32],
        ms: &mut [f32],
    ) {
        self.run_body(s, t, j, k, d, i0, sun, ms)
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn run_body(
        &self,
        s: &mut RowScratch,
        (ty, tz): ((usize, usize, f32), (usize, usize, f32)),
        j: usize,
        k: usize,
        d: Dims,
        i0: usize,
        sun: &mut [f32],
        ms: &mut [f32],
    ) {
        let n = sun.len();
        if self.coarse {
            let ((j0, j1, fy), (k0, k1, fz)) = (ty, tz);
            let xs = (i0, i0 + n);
            let o = [
                s.xrows.ensure(self.depths, self.dc, self.tx, self.pairs, (j0, k0), xs),
                s.xrows.ensure(self.depths, self.dc, self.tx, self.pairs, (j1, k0), xs),
                s.xrows.ensure(self.depths, self.dc, self.tx, self.pairs, (j0, k1), xs),
                s.xrows.ensure(self.depths, self.dc, self.tx, self.pairs, (j1, k1), xs),
            ];
            let nx = s.xrows.nx;
            for (a, dst) in s.axis.iter_mut().enumerate() {
                let row = |q: usize| &s.xrows.vals[o[q] + a * nx + i0..o[q] + a * nx + i0 + n];
                let (x00, x10, x01, x11, dst) = (row(0), row(1), row(2), row(3), &mut dst[..n]);
                for c in 0..n {
                    let y0 = lerp(x00[c], x10[c], fy);
                    let y1 = lerp(x01[c], x11[c], fy);
                    dst[c] = lerp(y0, y1, fz);
                }
            }
        } else {
            let at = d.index(i0, j, k);
            for (dst, ch) in s.axis.iter_mut().zip(self.depths) {
                dst[..n].copy_from_slice(&ch[at..at + n]);
            }
        }
        neg_ln(&sun[..n], &mut s.tau_sun[..n]);
        // The octave loops run over whole vectors: the lanes past the run hold earlier runs'
        // (finite) values, are computed and never stored, so no run ends in a scalar loop.
        let nv = n.next_multiple_of(LANES).min(s.tau_sun.len());
        let (lobe, iso) = (&mut s.lobe[..nv], &mut s.iso[..nv]);
        lobe.fill(0.0);
        iso.fill(0.0);
        let tau_sun = &s.tau_sun[..nv];
        let ax: [&[f32]; 6] = std::array::from_fn(|a| &s.axis[a][..nv]);
        if self.flux.iter().all(|&h| h == 0.0) {
            octaves(self.terms, self.rates, self.p, ax, tau_sun, lobe, iso);
            return self.finish(sun, ms, lobe, iso);
        }
        // The tail takes the last octave's escape rate: both from one set of transmittances.
        let m = self.terms.len();
        let fuse = self.tail && m >= 2 && self.rates[m - 1] == self.rates[m - 2];
        let term = |i: usize| {
            let [wl, wi, r] = self.terms[i];
            [wl, wi, r, self.rates[i], self.flux[i], self.hn]
        };
        for i in 0..if fuse { m - 1 } else { m } {
            let (a, b) = (term(i), if fuse && i == m - 2 { Some(term(m - 1)) } else { None });
            match (self.p, b) {
                (2.0, None) => octave_flux::<false>(ax, tau_sun, lobe, iso, a, a, self.sun6, |e| e),
                (2.0, Some(b)) => octave_flux::<true>(ax, tau_sun, lobe, iso, a, b, self.sun6, |e| e),
                (p, b) => {
                    let pow_over = |e: f32| if e > 0.0 { power(e, p) / e } else { 0.0 };
                    match b {
                        None => octave_flux::<false>(ax, tau_sun, lobe, iso, a, a, self.sun6, pow_over),
                        Some(b) => octave_flux::<true>(ax, tau_sun, lobe, iso, a, b, self.sun6, pow_over),
                    }
                }
            }
        }
        // The mixture must stay a radiance: ms ≥ 0 (a lobed fraction above 1 is clipped to
        // 1) and sun ≥ T/2 (a backward lobe is negative in the forward direction; clipped),
        // each clip moving its part to the other channel so sun + 4π·ms stays T + Σ_k w_k·e_k.
        // The two never bind together (lobe + 4π·iso ≥ 0).
        let n = sun.len();
        let (lobe, iso, ms) = (&lobe[..n], &iso[..n], &mut ms[..n]);
        for c in 0..n {
            let t = sun[c];
            let (mut l, mut i) = (lobe[c], iso[c]);
            if i < 0.0 {
                l += 4.0 * PI * i;
                i = 0.0;
            }
            if l < -0.5 * t {
                i -= (-0.5 * t - l) / (4.0 * PI);
                l = -0.5 * t;
            }
            sun[c] = sweep::flush(t + l);
            ms[c] = sweep::flush(i.max(0.0));
        }
    }

    /// sun = flush(T + lobe), ms = flush(iso).
    #[inline(always)]
    fn finish(&self, sun: &mut [f32], ms: &mut [f32], lobe: &[f32], iso: &[f32]) {
        let n = sun.len();
        let (lobe, iso, ms) = (&lobe[..n], &iso[..n], &mut ms[..n]);
        for c in 0..n {
            sun[c] = sweep::flush(sun[c] + lobe[c]);
            ms[c] = sweep::flush(iso[c]);
        }
    }
}

/// Every octave over a run of cells (see [`octave`]).
#[inline(always)]
fn octaves(
    terms: &[[f32; 3]],
    rates: &[f32],
    p: f32,
    ax: [&[f32]; 6],
    tau_sun: &[f32],
    lobe: &mut [f32],
    iso: &mut [f32],
) {
    for (&[wl, wi, r], &rate) in terms.iter().zip(rates) {
        // The power's branch hoisted out of the loop (the calibrated p = 2 vectorises).
        match p {
            1.0 => octave(ax, tau_sun, lobe, iso, wl, wi, r, rate, |e| e),
            2.0 => octave(ax, tau_sun, lobe, iso, wl, wi, r, rate, |e| e * e),
            3.0 => octave(ax, tau_sun, lobe, iso, wl, wi, r, rate, |e| e * e * e),
            p => octave(ax, tau_sun, lobe, iso, wl, wi, r, rate, |e| power(e, p)),
        }
    }
}

/// One octave with the diffuse-flux lobe over a run of cells: with t_a the six escape
/// transmittances e^(−rate·τ_a), E = 1 − Σ t_a/6 and the escape vector m = Σ_a ω_a·t_a/6
/// (where light leaves: the diffuse flux of light arriving at x points along it, of relative
/// size j = m/E, |j| ≤ 1), e = T^(b^k)·E^p and
///   lobe += (wl − hw·j·ŝ)·e,  iso += (wi + hw·j·ŝ/(4π))·e.
/// `pow_over` is E^(p−1). With `TWO`, a second term of the same escape rate (the tail) is
/// added from the same transmittances (the same arithmetic as two separate passes).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn octave_flux<const TWO: bool>(
    ax: [&[f32]; 6],
    tau_sun: &[f32],
    lobe: &mut [f32],
    iso: &mut [f32],
    [wl, wi, r, rate, hw, hn]: [f32; 6],
    [wl2, wi2, r2, _, hw2, _]: [f32; 6],
    [sx, sy, sz]: [f32; 3],
    pow_over: impl Fn(f32) -> f32,
) {
    let n = tau_sun.len();
    let (a0, a1, a2, a3, a4, a5) =
        (&ax[0][..n], &ax[1][..n], &ax[2][..n], &ax[3][..n], &ax[4][..n], &ax[5][..n]);
    let (lobe, iso) = (&mut lobe[..n], &mut iso[..n]);
    let (hwi, hwi2) = (hw / (4.0 * PI), hw2 / (4.0 * PI));
    for c in 0..n {
        let t = [
            transmittance(rate * a0[c]),
            transmittance(rate * a1[c]),
            transmittance(rate * a2[c]),
            transmittance(rate * a3[c]),
            transmittance(rate * a4[c]),
            transmittance(rate * a5[c]),
        ];
        let v = t[0] + t[1] + t[2] + t[3] + t[4] + t[5];
        let esc = (1.0 - v / 6.0).clamp(0.0, 1.0);
        // (m·ŝ)·E^(p−1) = (j·ŝ)·E^p, |j| ≤ 1.
        let ms_dot = (t[0] - t[1]) * sx + (t[2] - t[3]) * sy + (t[4] - t[5]) * sz;
        let pe1 = pow_over(esc);
        // Only the flux along the sun axis is carried by the sun lobe: weighted by |cos| of
        // its angle to ŝ, (6·|m·ŝ|)/|6m| (sun6 is ŝ/6).
        let (mx, my, mz) = (t[0] - t[1], t[2] - t[3], t[4] - t[5]);
        let m2 = mx * mx + my * my + mz * mz;
        let cos = if m2 > 0.0 { ((6.0 * ms_dot.abs()) / m2.sqrt()).min(1.0) } else { 0.0 };
        // e = T^r·E^p and its flux part f, for a term of extinction scale r.
        let ef = |r: f32| {
            let ts = transmittance(r * tau_sun[c]);
            let e = ts * pe1 * esc;
            // max/min, not clamp: clamp's check of its bounds would keep the loop scalar.
            let f = (ts * pe1 * ms_dot).max(-e).min(e);
            let f = if f < 0.0 { hn * f } else { f };
            (e, f * cos)
        };
        let (e, f) = ef(r);
        lobe[c] += wl * e - hw * f;
        iso[c] += wi * e + hwi * f;
        if TWO {
            let (e, f) = ef(r2);
            lobe[c] += wl2 * e - hw2 * f;
            iso[c] += wi2 * e + hwi2 * f;
        }
    }
}

/// One octave over a run of cells: lobe += wl·e, iso += wi·e, e = T^(b^k)·E^p with
/// E = 1 − (1/6)·Σ_axes e^(−rate·τ_axis) (the same operations, in the same order, as
/// [`escape_of`] and [`power`]).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn octave(
    ax: [&[f32]; 6],
    tau_sun: &[f32],
    lobe: &mut [f32],
    iso: &mut [f32],
    wl: f32,
    wi: f32,
    r: f32,
    rate: f32,
    pow: impl Fn(f32) -> f32,
) {
    let n = tau_sun.len();
    let (a0, a1, a2, a3, a4, a5) =
        (&ax[0][..n], &ax[1][..n], &ax[2][..n], &ax[3][..n], &ax[4][..n], &ax[5][..n]);
    let (lobe, iso) = (&mut lobe[..n], &mut iso[..n]);
    for c in 0..n {
        let mut v = 0.0;
        v += transmittance(rate * a0[c]);
        v += transmittance(rate * a1[c]);
        v += transmittance(rate * a2[c]);
        v += transmittance(rate * a3[c]);
        v += transmittance(rate * a4[c]);
        v += transmittance(rate * a5[c]);
        let esc = (1.0 - v / 6.0).clamp(0.0, 1.0);
        let e = transmittance(r * tau_sun[c]) * pow(esc);
        lobe[c] += wl * e;
        iso[c] += wi * e;
    }
}

impl LightModel for Escape {
    fn name(&self) -> &str {
        "escape"
    }
    fn compute_into(
        &self,
        scene: &VolumeScene,
        out: &mut LightVolume,
        stale: Option<&Occupancy>,
    ) -> Result<()> {
        // Sun transmittance and the diffusive sky exactly as `octaves` computes them (with one
        // octave its ms channel is sized and zeroed; filled below).
        let base = Octaves {
            octaves: 1,
            b: self.b,
            c: self.c,
            integrator: self.integrator,
            sky: self.sky,
            sky_diffusive: true,
            diffuse: 0.0,
            sky_buffers: self.sky_buffers.clone(),
        };
        let a = scene.medium.albedo;
        let kappa = super::sky::diffusion_kappa(a, scene.phase.mean_cosine());
        let terms = self.octave_terms_with(a, kappa);
        if terms.is_empty() {
            return base.compute_into(scene, out, stale);
        }
        let n = self.octaves.min(MAX_OCTAVES);
        // The tail (a term past octave n − 1) takes the last octave's escape rate.
        let rates: Vec<f32> = (1..=terms.len()).map(|k| self.rate(k.min(n - 1))).collect();
        let mut scratch = self.scratch.lock().unwrap_or_else(|p| p.into_inner());
        let f = self.coarse.max(1);
        // The escape depths depend only on the density: swept beside the sun and sky passes,
        // into the buffers of the last pass.
        let axis = |s: &mut DepthScratch| -> Result<Dims> {
            if f > 1 {
                let c = coarse_scene_into(scene, f, &mut s.coarse, false)?;
                let r = axis_depths_reusing(&c, self.reach, &mut s.depths, &mut s.written);
                let dc = c.density.dims;
                s.coarse.recover(c);
                r.map(|_| dc)
            } else {
                axis_depths_reusing(scene, self.reach, &mut s.depths, &mut s.written)?;
                Ok(scene.density.dims)
            }
        };
        let own: &mut DepthScratch = &mut scratch;
        let (sun_sky, dc) = rayon::join(|| base.compute_into(scene, out, stale), || axis(own));
        sun_sky?;
        let dc = dc?;
        let depths = &scratch.depths;
        // Per cell, independent: parallel over z slices (same arithmetic for any thread count).
        let d = scene.density.dims;
        let slice = d.nx * d.ny;
        let (tx, ty, tz) =
            (coarse_taps(d.nx, dc.nx, f), coarse_taps(d.ny, dc.ny, f), coarse_taps(d.nz, dc.nz, f));
        let flux: Vec<f32> = (1..=terms.len())
            .map(|k| {
                self.h * (a * self.c).powi(k.min(n) as i32) * if k < n { 1.0 } else { self.tail_weight(a) }
            })
            .collect();
        let sd = scene.sun.dir.normalize_or_zero() / 6.0;
        let pass = CellPass {
            terms: &terms,
            rates: &rates,
            p: self.p,
            flux: &flux,
            sun6: [sd.x, sd.y, sd.z],
            hn: self.hn,
            tail: terms.len() >= n,
            depths,
            dc,
            coarse: f > 1,
            tx: &tx,
            pairs: f == 2,
        };
        // Coarse tasks (a few per thread) of consecutive slices: consecutive slices share
        // their x-interpolated coarse rows, and the scratch is set up once per task.
        let zs = d.nz.div_ceil(8 * rayon::current_num_threads()).max(1);
        out.sun.par_chunks_mut(slice * zs).zip(out.ms.par_chunks_mut(slice * zs)).enumerate().for_each(
            |(t, (sun, ms))| {
                SCRATCH.with(|cell| {
                    let mut cell = cell.borrow_mut();
                    if !cell.as_ref().is_some_and(|s| s.fits(d.nx, dc)) {
                        *cell = Some(RowScratch::new(d.nx, dc));
                    }
                    let Some(scratch) = cell.as_mut() else { return };
                    scratch.xrows.slice = [usize::MAX; 2]; // rows of an earlier pass are stale
                    let mut runs = Vec::new();
                    // The runs of a brick row serve all its grid rows: found once per brick row.
                    let bs = scene.occupancy.brick;
                    let mut runs_of = None;
                    for (kz, (sun, ms)) in sun.chunks_mut(slice).zip(ms.chunks_mut(slice)).enumerate() {
                        let k = t * zs + kz;
                        for j in 0..d.ny {
                            if runs_of != Some((j / bs, k / bs)) {
                                occupied_runs(&scene.occupancy, d, j, k, &mut runs);
                                runs_of = Some((j / bs, k / bs));
                            }
                            // The next row of the brick row has the same runs: its sun
                            // and ms lines are fetched while this row is computed.
                            if (j + 1) / bs == j / bs && j + 1 < d.ny {
                                let next = (j + 1) * d.nx;
                                for &(i0, i1) in runs.iter() {
                                    sweep::prefetch(sun, next + i0, next + i1);
                                    sweep::prefetch(ms, next + i0, next + i1);
                                }
                            }
                            for &(i0, i1) in runs.iter() {
                                let row = j * d.nx;
                                pass.run(
                                    scratch,
                                    (ty[j], tz[k]),
                                    j,
                                    k,
                                    d,
                                    i0,
                                    &mut sun[row + i0..row + i1],
                                    &mut ms[row + i0..row + i1],
                                );
                            }
                        }
                    }
                })
            },
        );
        Ok(())
    }
}

/// The registry entry of `escape`.
pub(super) fn entry() -> Entry<Arc<dyn LightModel>> {
    // Six sky directions: cheaper than 14 and no less accurate on the training clouds.
    let [sky, sky_dirs, sky_directional, sky_res] = sky_specs("occluded", "6");
    Entry::new(
        info(
            "escape",
            "multiple-scattering octaves (a c)^k T^(b^k) weighted by the escape probability 1 - mean e^(-s eb^k tau) over the six axes (within a reach), a diffusive tail, lobes from d^k and the diffuse flux in the sun channel",
            vec![
                ParamSpec::int("octaves", 5, 1, MAX_OCTAVES as i64, "number of octaves (1 = single scattering)"),
                ParamSpec::float("b", 0.34, ParamKind::float_open(0.0, 1.0), "extinction scale per octave (calibrated on training clouds)"),
                ParamSpec::float("c", 0.91, ParamKind::float(0.0, 1.0), "contribution per octave, times the albedo (calibrated)"),
                ParamSpec::float("s", 8.0, ParamKind::float(0.0, 100.0), "optical-depth scale of the escape probability (calibrated)"),
                ParamSpec::float("eb", 0.31, ParamKind::float(0.01, 1.0), "escape rate ratio per octave: octave k's escape probability takes s*eb^k times the optical depth (calibrated)"),
                ParamSpec::float("d", 0.53, ParamKind::float(0.0, 1.0), "lobe contraction per octave: octave k keeps d^k of the phase lobe, 0 = isotropic octaves (calibrated)"),
                ParamSpec::float("p", 2.0, ParamKind::float(0.1, 8.0), "power of the escape probability: octave k weighted by E_k^p (calibrated)"),
                ParamSpec::int("coarse", 2, 1, 4, "the escape depths are swept on a grid this many times coarser (1: the density grid)"),
                ParamSpec::float("reach", 0.6, ParamKind::float(0.0, 1e6), "reach of the escape depths in scene length units: cloud at distance r along an axis weighted by e^(-r/reach), 0 = to the box boundary (calibrated)"),
                ParamSpec::float("tail", 1.15, ParamKind::float(0.0, 4.0), "fraction of the remaining orders sum_{k>=n} (a c)^k kept as one diffusive term, attenuated at diffusion's rate (calibrated)"),
                ParamSpec::float("h", 2.7, ParamKind::float(-10.0, 10.0), "weight of the diffuse flux (from the six escape transmittances) in the octaves' lobes: light streaming back toward the sun gets a backward lobe, 0 = none (calibrated)"),
                ParamSpec::float("hn", 0.6, ParamKind::float(-4.0, 4.0), "the flux lobe's weight for flux away from the sun, as a fraction of h (calibrated)"),
                integrator_spec("lattice"),
                sky,
                sky_dirs,
                sky_directional,
                sky_res,
            ],
        ),
        |r: &Resolved| -> Result<Arc<dyn LightModel>> {
            let mut e = Escape::new(
                r.i64("octaves") as usize,
                r.f64("b") as f32,
                r.f64("c") as f32,
                r.f64("s") as f32,
                r.f64("eb") as f32,
                r.f64("d") as f32,
                r.f64("p") as f32,
                r.i64("coarse") as usize,
                integrator_of(r),
                sky_of(r)?,
            );
            let reach = r.f64("reach") as f32;
            e.reach = if reach > 0.0 { reach } else { f32::INFINITY };
            e.tail = r.f64("tail") as f32;
            e.h = r.f64("h") as f32;
            e.hn = r.f64("hn") as f32;
            Ok(Arc::new(e))
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    /// [`pair_sums`] (AVX2 where the CPU has it) gives the scalar loop's bits: 1–4 rows,
    /// lengths around the 8-cell blocks, offsets, signed zeros, subnormals and NaN.
    #[test]
    fn pair_sums_is_the_scalar_loop_bit_for_bit() {
        let mut r = SplitMix64::stream(5, 1, 2, 3);
        for case in 0..400 {
            let nrows = 1 + case % 4;
            let n = (r.next_u64() % 40) as usize;
            let c0 = (r.next_u64() % 5) as usize;
            let width = 2 * (c0 + n) + (r.next_u64() % 3) as usize;
            let rows: Vec<Vec<f32>> = (0..nrows)
                .map(|_| {
                    (0..width)
                        .map(|_| match r.next_u64() % 16 {
                            0 => -0.0,
                            1 => 1e-40,
                            2 if case % 7 == 0 => f32::NAN,
                            _ => r.next_f32() * 3.0 - 1.0,
                        })
                        .collect()
                })
                .collect();
            let refs: Vec<&[f32]> = rows.iter().map(|v| &v[..]).collect();
            let start: Vec<f32> = (0..n).map(|q| if q % 3 == 0 { -0.0 } else { r.next_f32() }).collect();
            let mut got = start.clone();
            pair_sums(&refs, c0, &mut got);
            let mut want = start;
            for (q, a) in want.iter_mut().enumerate() {
                for row in &refs {
                    *a += row[2 * (c0 + q)];
                    *a += row[2 * (c0 + q) + 1];
                }
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(&want), "case {case}: {nrows} rows, {n} cells from {c0}");
        }
    }
}
