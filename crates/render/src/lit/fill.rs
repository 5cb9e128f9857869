//! The block filler of [`LitVolume::rebuild`](super::LitVolume::rebuild).
//!
//! Why runs: a brick's 5³ samples read 25 short rows (5 voxels, 20 bytes) of each dense light
//! channel and the density — filled one brick at a time that is about 150 scattered cache misses
//! per brick with little to overlap them, and the rebuild ran ≈ 3× above its bandwidth floor.
//! Bricks consecutive along x read the same rows, so a run of them is filled row by row: each
//! dense row segment is read once as one contiguous span (hinted two rows ahead, so a row's
//! lines are in flight while the previous one is converted), converted once per voxel (not once
//! per sample: neighbouring bricks share their apron voxel) into a row of packed samples,
//! rounded to half precision once per voxel (with F16C straight from the registers, [`pack_h4`]),
//! and copied five samples per brick into a small
//! scratch block that stays in cache. The finished run is copied to its (contiguous) pool span,
//! with non-temporal stores when the pool is large ([`streams`]): it is written once and not read
//! until the eye pass, so plain stores would first read every line they write (write-allocate).
//! What is left is bound by its per-voxel work (the coarse sky's interpolation, τ's logarithm,
//! the row packing; bench-notes/render.md, session 11), not by the pool's stores.

use super::{half, ln_pos, APRON, BRICK, BRICK_SAMPLES, H4};
use glam::Vec4;
use nimbus_core::Dims;
use nimbus_density::occupancy::max_from;
use nimbus_illumination::light::sky::{CoarseSkyField, SkyRowScratch};
use rayon::prelude::*;

/// Most bricks filled as one run: a whole brick row of grids up to 256 cells wide. Each run
/// pays a fixed cost (the coarse light's and sky's rows gathered and blended in y, the 25 rows'
/// calls and scalar remainders), which runs of at most 16 bricks paid four times per 256³ row:
/// 64 took the 256³ rebuild ×0.79–0.86 (session 15, bit-identical). The scratch is
/// `RUN · 125 · lanes` samples (128 KB with the directional sky), in L2 beside the rows read.
const RUN: usize = 64;
/// Dense voxels along one row of a run (four per brick plus the last apron voxel).
const ROW: usize = BRICK * RUN + 1;
/// Rows of a run's read ahead by the software prefetch.
const AHEAD: usize = 2;

/// The dense inputs of a rebuild and the medium's scales; optional channels may be empty
/// (the const parameters of [`Fill::run`] say which are read).
pub(super) struct Fill<'a> {
    pub sun: &'a [f32],
    pub ms: &'a [f32],
    pub sky: &'a [f32],
    pub dir: [&'a [f32]; 3],
    /// The sky in coarse form, read instead of `sky` and `dir` (which are then empty): each
    /// run's rows interpolated by [`CoarseSkyField::block_start`] and
    /// [`CoarseSkyField::block_row`] (the fine channels' bits).
    pub coarse: Option<&'a CoarseSkyField>,
    /// The light's `sun` and `ms` in coarse form (a light model's `res` = 2), read instead of
    /// `sun` and `ms` (then empty), interpolated the same way as the coarse sky.
    pub coarse_sun: Option<&'a CoarseSkyField>,
    pub rho: &'a [f32],
    pub st: f32,
    pub a: f32,
    pub nb: [usize; 3],
    pub d: Dims,
    /// ln sun_max when it is known before the fill ([`Fill::sun_max`]) and above 0: the fill
    /// then stores the final τ = max(ln sun_max − ln max(sun, 1e-30), 0), with no pass after.
    pub ln_max: Option<f32>,
}

impl Fill<'_> {
    /// Fill the blocks of `bricks` (ascending) with (−ln max(sun, 1e-30), a·ms, a·sky, σ_t) (the
    /// τ offset by [`Fill::ln_max`] when it is set) and,
    /// with 2 `lanes`, (a·sky_dir, 0) after each; non-finite sun reads as 0 (a NaN would poison
    /// every pixel through the interpolation). Returns the largest finite sun value read (at
    /// least 1). `nt`: stream the pool with non-temporal stores (x86-64; ignored elsewhere).
    pub fn run<const MS: bool, const SKY: bool>(
        &self,
        bricks: &[u32],
        pool: &mut [H4],
        lanes: usize,
        nt: bool,
    ) -> f32 {
        if lanes == 2 {
            self.run_with::<MS, SKY, true>(bricks, pool, nt)
        } else {
            self.run_with::<MS, SKY, false>(bricks, pool, nt)
        }
    }

    fn run_with<const MS: bool, const SKY: bool, const DIR: bool>(
        &self,
        bricks: &[u32],
        pool: &mut [H4],
        nt: bool,
    ) -> f32 {
        let per = BRICK_SAMPLES * if DIR { 2 } else { 1 };
        // Each run with its pool span and the first brick of the next run (for the prefetch
        // across runs).
        let runs = self.runs(bricks);
        let mut spans = Vec::with_capacity(runs.len());
        let mut rest = pool;
        for (q, &(b0, n)) in runs.iter().enumerate() {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(n * per);
            spans.push((head, b0, n, runs.get(q + 1).map(|r| r.0)));
            rest = tail;
        }
        spans
            .into_par_iter()
            .map_init(
                || {
                    let coarse = |c: Option<_>| c.map(|_| (SkyRowScratch::default(), vec![0.0f32; 4 * ROW]));
                    let (sky, sun) = (coarse(self.coarse), coarse(self.coarse_sun));
                    let scratch = vec![H4::default(); RUN * per];
                    (
                        scratch,
                        sky.unwrap_or_default(),
                        sun.unwrap_or_default(),
                        Box::new(RowScratch::default()),
                    )
                },
                |(scratch, sky, sun, rows), (out, b0, n, next)| {
                    let scratch = &mut scratch[..n * per];
                    let m = self.fill_run::<MS, SKY, DIR>(b0, n, next, scratch, sky, sun, rows);
                    half::copy(scratch, out, nt);
                    fence(nt);
                    m
                },
            )
            .reduce(|| 1.0, f32::max)
    }

    /// Runs of `bricks` (ascending) consecutive along x in one brick row, at most RUN long:
    /// (first brick, length), in order.
    fn runs(&self, bricks: &[u32]) -> Vec<(usize, usize)> {
        let mut runs = Vec::with_capacity(bricks.len() / 2 + 1);
        let mut s = 0;
        while s < bricks.len() {
            let b0 = bricks[s] as usize;
            let mut n = 1;
            while s + n < bricks.len()
                && n < RUN
                && bricks[s + n] as usize == b0 + n
                && !(b0 + n).is_multiple_of(self.nb[0])
            {
                n += 1;
            }
            runs.push((b0, n));
            s += n;
        }
        runs
    }

    /// The largest finite sun value (at least 1) the blocks of `bricks` read — what
    /// [`Fill::run`] returns — from the fine sun channel alone, run by run and row by row as
    /// there (a coarse light gives its bound instead, [`LightVolume::sun_bound`]).
    ///
    /// [`LightVolume::sun_bound`]: nimbus_illumination::LightVolume::sun_bound
    pub fn sun_max(&self, bricks: &[u32]) -> f32 {
        let runs = self.runs(bricks);
        runs.par_iter()
            .enumerate()
            .map(|(q, &(b0, n))| {
                let (run, next) = (self.rows(b0, n), runs.get(q + 1).map(|r| self.rows(r.0, 1)));
                let rows = APRON * APRON;
                let mut m = 1.0f32;
                for r in 0..rows {
                    if r + AHEAD < rows {
                        prefetch_row(self.sun, run.at(r + AHEAD));
                    } else if let Some(next) = &next {
                        prefetch_row(self.sun, next.at(r + AHEAD - rows));
                    }
                    let (at, len) = run.at(r);
                    m = max_from(m, &self.sun[at..at + len], false);
                }
                m
            })
            .reduce(|| 1.0, f32::max)
    }

    /// The first dense row (clamped) of the run from brick `b0`, its x extent for `n` bricks, and
    /// the strides to the run's other rows (so the 25 rows cost no divisions).
    #[inline]
    fn rows(&self, b0: usize, n: usize) -> Rows {
        let d = self.d;
        let (bi, bj, bk) = (b0 % self.nb[0], (b0 / self.nb[0]) % self.nb[1], b0 / (self.nb[0] * self.nb[1]));
        let x0 = bi * BRICK;
        Rows { y0: bj * BRICK, z0: bk * BRICK, x0, len: (x0 + BRICK * n + 1).min(d.nx) - x0, d }
    }

    /// Hint the cache lines of row `r` of `run` of every channel read (the coarse sky's rows
    /// when it is read instead of the fine sky).
    #[inline]
    fn prefetch<const MS: bool, const SKY: bool, const DIR: bool>(&self, run: &Rows, r: usize) {
        let (at, len) = run.at(r);
        let fine_sky = self.coarse.is_none();
        let fine_sun = self.coarse_sun.is_none();
        let [dx, dy, dz] = self.dir;
        let chans = [
            (self.sun, fine_sun),
            (self.rho, true),
            (self.ms, MS && fine_sun),
            (self.sky, SKY && fine_sky),
            (dx, DIR && fine_sky),
            (dy, DIR && fine_sky),
            (dz, DIR && fine_sky),
        ];
        for (c, _) in chans.into_iter().filter(|c| c.1) {
            prefetch_row(c, (at, len));
        }
    }

    /// Fill the `n` blocks of the run from brick `b0` into `out` (block after block, samples
    /// x fastest); returns the largest finite sun value read (at least 1).
    fn fill_run<const MS: bool, const SKY: bool, const DIR: bool>(
        &self,
        b0: usize,
        n: usize,
        next: Option<usize>,
        out: &mut [H4],
        (sky_scratch, cs): &mut (SkyRowScratch, Vec<f32>),
        (sun_scratch, csun): &mut (SkyRowScratch, Vec<f32>),
        RowScratch { tau, row, hrow, sun: sun_row, ms: ms_row }: &mut RowScratch,
    ) -> f32 {
        let l = if DIR { 2 } else { 1 };
        let per = BRICK_SAMPLES * l;
        let w = BRICK * n + 1;
        let mut sun_max = 1.0f32;
        let rows = APRON * APRON;
        let run = self.rows(b0, n);
        let next = next.map(|b| self.rows(b, 1));
        // The coarse sky (when it is read): the run's coarse cells gathered and blended in y
        // (each row finished in the loop), and the next run's coarse rows hinted.
        let coarse = if SKY { self.coarse } else { None };
        if let Some(c) = coarse {
            let (js, ks) = run.jks();
            c.block_start(run.x0, run.len, &js, &ks, sky_scratch);
            if let Some(next) = &next {
                let (js, ks) = next.jks();
                c.prefetch_block(next.x0, next.len, &js, &ks);
            }
        }
        if let Some(c) = self.coarse_sun {
            let (js, ks) = run.jks();
            c.block_start(run.x0, run.len, &js, &ks, sun_scratch);
            if let Some(next) = &next {
                let (js, ks) = next.jks();
                c.prefetch_block(next.x0, next.len, &js, &ks);
            }
        }
        for r in 0..rows {
            // The row AHEAD rows on, in this run or the next one.
            if r + AHEAD < rows {
                self.prefetch::<MS, SKY, DIR>(&run, r + AHEAD);
            } else if let Some(next) = &next {
                // The next run's length is unknown here; its first brick's row is what it
                // reads first.
                self.prefetch::<MS, SKY, DIR>(next, r + AHEAD - rows);
            }
            let (at, len) = run.at(r);
            let rho = &self.rho[at..at + len];
            // sun and ms: the fine channels' rows, or the coarse light's row interpolated.
            let (sun, ms) = match self.coarse_sun {
                Some(c) if c.stride() == 1 => {
                    let v = &mut csun[..len];
                    c.block_row(r % APRON, r / APRON, v, sun_scratch);
                    (&csun[..len], rho)
                }
                Some(c) => {
                    let v = &mut csun[..2 * len];
                    c.block_row(r % APRON, r / APRON, v, sun_scratch);
                    for ((s, m), v) in sun_row.iter_mut().zip(ms_row.iter_mut()).zip(v.chunks_exact(2)) {
                        (*s, *m) = (v[0], v[1]);
                    }
                    (&sun_row[..len], &ms_row[..len])
                }
                None => (&self.sun[at..at + len], if MS { &self.ms[at..at + len] } else { rho }),
            };
            sun_max = tau_row(sun, &mut tau[..len], sun_max);
            if let Some(ln_max) = self.ln_max {
                for t in &mut tau[..len] {
                    *t = (ln_max + *t).max(0.0);
                }
            }
            // Voxels 0..packed packed by `pack` (0..rounded of them already in half precision),
            // the rest below.
            let (packed, rounded);
            if let Some(c) = coarse {
                // (sky, sky_dir) per cell from the coarse block (its row finished here, beside
                // this row's other work): the same products as below.
                let cs = &mut cs[..4 * len];
                c.block_row(r % APRON, r / APRON, cs, sky_scratch);
                let cs = &cs[..];
                (packed, rounded) = pack::<MS, true, DIR>(
                    &tau[..len],
                    ms,
                    rho,
                    Sky::Coarse(cs),
                    (self.a, self.st),
                    (&mut row[..], &mut hrow[..]),
                );
                for (i, s) in cs.chunks_exact(4).enumerate().skip(packed) {
                    row[i * l] = Vec4::new(
                        tau[i],
                        if MS { self.a * ms[i] } else { 0.0 },
                        self.a * s[0],
                        self.st * rho[i],
                    );
                }
                if DIR {
                    for (i, s) in cs.chunks_exact(4).enumerate().skip(packed) {
                        row[2 * i + 1] = Vec4::new(self.a * s[1], self.a * s[2], self.a * s[3], 0.0);
                    }
                }
            } else {
                let sky = if SKY { &self.sky[at..at + len] } else { rho };
                let [dx, dy, dz] = self.dir;
                let dirs =
                    if DIR { [&dx[at..at + len], &dy[at..at + len], &dz[at..at + len]] } else { [rho; 3] };
                (packed, rounded) = pack::<MS, SKY, DIR>(
                    &tau[..len],
                    ms,
                    rho,
                    Sky::Fine(sky, dirs),
                    (self.a, self.st),
                    (&mut row[..], &mut hrow[..]),
                );
                for i in packed..len {
                    row[i * l] = Vec4::new(
                        tau[i],
                        if MS { self.a * ms[i] } else { 0.0 },
                        if SKY { self.a * sky[i] } else { 0.0 },
                        self.st * rho[i],
                    );
                }
                if DIR {
                    let [dx, dy, dz] = dirs;
                    for i in packed..len {
                        row[2 * i + 1] = Vec4::new(self.a * dx[i], self.a * dy[i], self.a * dz[i], 0.0);
                    }
                }
            }
            // Rounded to half precision once per voxel (neighbouring bricks share the apron
            // voxel; `pack` rounded the first ones), then copied five samples per brick. Past
            // the grid's + edge the samples repeat the last voxel (clamping).
            half::encode(&row[rounded * l..len * l], &mut hrow[rounded * l..len * l]);
            for i in len..w {
                hrow.copy_within((len - 1) * l..len * l, i * l);
            }
            for t in 0..n {
                let src = &hrow[BRICK * t * l..(BRICK * t + APRON) * l];
                out[t * per + r * APRON * l..][..APRON * l].copy_from_slice(src);
            }
        }
        sun_max
    }
}

/// One row's working arrays of [`Fill::fill_run`], kept across runs (every entry a row reads is
/// written first; as locals they were zeroed on every run, 2.6 % of the 256³ rebuild).
struct RowScratch {
    tau: [f32; ROW],
    row: [Vec4; 2 * ROW],
    hrow: [H4; 2 * ROW],
    /// The coarse light's sun and ms, interpolated for the row.
    sun: [f32; ROW],
    ms: [f32; ROW],
}

impl Default for RowScratch {
    fn default() -> Self {
        RowScratch {
            tau: [0.0; ROW],
            row: [Vec4::ZERO; 2 * ROW],
            hrow: [H4::default(); 2 * ROW],
            sun: [0.0; ROW],
            ms: [0.0; ROW],
        }
    }
}

/// Where the 25 dense rows (5 × 5, z-major, clamped to the grid) of a run of bricks start.
struct Rows {
    x0: usize,
    y0: usize,
    z0: usize,
    /// Voxels per row (four per brick and the last apron voxel, clamped to the grid).
    len: usize,
    d: Dims,
}

impl Rows {
    /// The grid rows' y and z (clamped to the grid): row r is (ys[r % 5], zs[r / 5]).
    #[inline(always)]
    fn jks(&self) -> ([usize; APRON], [usize; APRON]) {
        let d = self.d;
        (
            std::array::from_fn(|l| (self.y0 + l).min(d.ny - 1)),
            std::array::from_fn(|l| (self.z0 + l).min(d.nz - 1)),
        )
    }

    /// Dense index of the start of row `r` and its length.
    #[inline(always)]
    fn at(&self, r: usize) -> (usize, usize) {
        let d = self.d;
        let (ly, lz) = (r % APRON, r / APRON);
        let j = (self.y0 + ly).min(d.ny - 1);
        let k = (self.z0 + lz).min(d.nz - 1);
        ((k * d.ny + j) * d.nx + self.x0, self.len)
    }
}

/// The sky of one row for [`pack4`]: the coarse field's interpolated (sky, sky_dir) per voxel,
/// or the fine sky and sky_dir channels.
enum Sky<'a> {
    Coarse(&'a [f32]),
    Fine(&'a [f32], [&'a [f32]; 3]),
}

/// The voxels of a row the SIMD packers do (a multiple of four), after asserting that every
/// input they read holds them and the output has room for `room` voxels.
#[inline(always)]
fn simd_len<const SKY: bool, const DIR: bool>(
    tau: &[f32],
    ms: &[f32],
    rho: &[f32],
    sky: &Sky,
    room: usize,
) -> usize {
    let n = tau.len() / 4 * 4;
    assert!(ms.len() >= n && rho.len() >= n && room >= n);
    match sky {
        Sky::Coarse(cs) => assert!(cs.len() >= 4 * n),
        Sky::Fine(s, d) => assert!((!SKY || s.len() >= n) && (!DIR || d.iter().all(|d| d.len() >= n))),
    }
    n
}

/// The row's first voxels packed: with F16C straight to half precision in `hrow` by
/// [`pack_h4`], else by [`pack4`] into `row`. Returns (voxels packed, voxels already rounded).
#[inline(always)]
fn pack<const MS: bool, const SKY: bool, const DIR: bool>(
    tau: &[f32],
    ms: &[f32],
    rho: &[f32],
    sky: Sky,
    k: (f32, f32),
    (row, hrow): (&mut [Vec4], &mut [H4]),
) -> (usize, usize) {
    #[cfg(target_arch = "x86_64")]
    if half::has_f16c() {
        // SAFETY: the CPU has F16C (checked just above; F16C implies AVX).
        let n = unsafe { pack_h4::<MS, SKY, DIR>(tau, ms, rho, sky, k, hrow) };
        return (n, n);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = hrow;
    (pack4::<MS, SKY, DIR>(tau, ms, rho, sky, k, row), 0)
}

/// [`pack4`] and [`half::encode`] of the same voxels in one pass, four at a time: each value
/// rounded from its register (the same products, NaN and range mapping and rounding, so the
/// same bits) and the halves interleaved into samples with integer unpacks, with no f32 row
/// written and read back between. Returns how many voxels it did (a multiple of four).
///
/// # Safety
/// The CPU must support F16C (and AVX).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,f16c")]
unsafe fn pack_h4<const MS: bool, const SKY: bool, const DIR: bool>(
    tau: &[f32],
    ms: &[f32],
    rho: &[f32],
    sky: Sky,
    (a, st): (f32, f32),
    out: &mut [H4],
) -> usize {
    use half::{cvt4, cvt8};
    use std::arch::x86_64::*;
    let l = if DIR { 2 } else { 1 };
    let n = simd_len::<SKY, DIR>(tau, ms, rho, &sky, out.len() / l);
    // SAFETY: AVX and F16C per the contract; every load reads 4 (8 for the coarse sky's
    // interleaved cells) floats below the lengths asserted above, every store one H4 pair
    // (or one H4 without DIR) of `out` below n·l.
    unsafe {
        let (av, sv, av8) = (_mm_set1_ps(a), _mm_set1_ps(st), _mm256_set1_ps(a));
        let zero = _mm_setzero_si128();
        let o = out.as_mut_ptr().cast::<__m128i>();
        for i in (0..n).step_by(4) {
            let ld = |v: &[f32]| _mm_loadu_ps(v.as_ptr().add(i));
            let t = cvt4(ld(tau));
            let m = if MS { cvt4(_mm_mul_ps(av, ld(ms))) } else { zero };
            let r = cvt4(_mm_mul_ps(sv, ld(rho)));
            // The four voxels' a·sky halves (low 64 bits) and their (a·sky_dir, 0) samples,
            // two per register.
            let (s, d01, d23) = match sky {
                Sky::Coarse(cs) => {
                    // Per voxel (sky, dx, dy, dz) → one H4; its dir sample is the H4 shifted
                    // down one half (dx, dy, dz, 0).
                    let p = cs.as_ptr().add(4 * i);
                    let c01 = cvt8(_mm256_mul_ps(av8, _mm256_loadu_ps(p)));
                    let c23 = cvt8(_mm256_mul_ps(av8, _mm256_loadu_ps(p.add(8))));
                    let (lo, hi) = (_mm_unpacklo_epi16(c01, c23), _mm_unpackhi_epi16(c01, c23));
                    (_mm_unpacklo_epi16(lo, hi), _mm_srli_epi64::<16>(c01), _mm_srli_epi64::<16>(c23))
                }
                Sky::Fine(sk, [dx, dy, dz]) => {
                    let s = if SKY { cvt4(_mm_mul_ps(av, ld(sk))) } else { zero };
                    if DIR {
                        let xy =
                            _mm_unpacklo_epi16(cvt4(_mm_mul_ps(av, ld(dx))), cvt4(_mm_mul_ps(av, ld(dy))));
                        let z0 = _mm_unpacklo_epi16(cvt4(_mm_mul_ps(av, ld(dz))), zero);
                        (s, _mm_unpacklo_epi32(xy, z0), _mm_unpackhi_epi32(xy, z0))
                    } else {
                        (s, zero, zero)
                    }
                }
            };
            // (τ, a·ms, a·sky, σ_t·ρ) per voxel: voxels 0, 1 and 2, 3.
            let (tm, sr) = (_mm_unpacklo_epi16(t, m), _mm_unpacklo_epi16(s, r));
            let (f01, f23) = (_mm_unpacklo_epi32(tm, sr), _mm_unpackhi_epi32(tm, sr));
            let o = o.add(i * l / 2);
            if DIR {
                _mm_storeu_si128(o, _mm_unpacklo_epi64(f01, d01));
                _mm_storeu_si128(o.add(1), _mm_unpackhi_epi64(f01, d01));
                _mm_storeu_si128(o.add(2), _mm_unpacklo_epi64(f23, d23));
                _mm_storeu_si128(o.add(3), _mm_unpackhi_epi64(f23, d23));
            } else {
                _mm_storeu_si128(o, f01);
                _mm_storeu_si128(o.add(1), f23);
            }
        }
        n
    }
}

/// The row of packed samples, four voxels at a time in SSE2 (x86-64): (τ, a·ms, a·sky, σ_t·ρ)
/// and with `DIR` (a·sky_dir, 0) after each, the same products as the scalar loops (which
/// finish the row from the returned count on). The four channels are transposed in registers
/// instead of assembled lane by lane (that assembly was a fifth of the 128³ rebuild).
#[inline(always)]
fn pack4<const MS: bool, const SKY: bool, const DIR: bool>(
    tau: &[f32],
    ms: &[f32],
    rho: &[f32],
    sky: Sky,
    (a, st): (f32, f32),
    row: &mut [Vec4],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        let l = if DIR { 2 } else { 1 };
        let n = simd_len::<SKY, DIR>(tau, ms, rho, &sky, row.len() / l);
        // SAFETY: SSE2 is baseline on x86-64; every load reads 4 floats below the lengths
        // asserted above, every store writes one Vec4 of `row` below n·l.
        unsafe {
            let (av, sv) = (_mm_set1_ps(a), _mm_set1_ps(st));
            let ld = |v: &[f32], i: usize| _mm_loadu_ps(v.as_ptr().add(i));
            let shift = |v: __m128| _mm_castsi128_ps(_mm_srli_si128::<4>(_mm_castps_si128(v)));
            // Four vectors of four voxels each → per voxel its four values (a 4×4 transpose).
            let transpose = |a: __m128, b: __m128, c: __m128, d: __m128| {
                let (ab_lo, ab_hi) = (_mm_unpacklo_ps(a, b), _mm_unpackhi_ps(a, b));
                let (cd_lo, cd_hi) = (_mm_unpacklo_ps(c, d), _mm_unpackhi_ps(c, d));
                [
                    _mm_movelh_ps(ab_lo, cd_lo),
                    _mm_movehl_ps(cd_lo, ab_lo),
                    _mm_movelh_ps(ab_hi, cd_hi),
                    _mm_movehl_ps(cd_hi, ab_hi),
                ]
            };
            let out = row.as_mut_ptr().cast::<f32>();
            for i in (0..n).step_by(4) {
                let t = ld(tau, i);
                let m = if MS { _mm_mul_ps(av, ld(ms, i)) } else { _mm_setzero_ps() };
                let r = _mm_mul_ps(sv, ld(rho, i));
                // The sky of the four voxels, and their (a·sky_dir, 0) vectors.
                let (s, d) = match sky {
                    Sky::Coarse(cs) => {
                        let c = [0, 1, 2, 3].map(|k| _mm_mul_ps(av, ld(cs, 4 * (i + k))));
                        let s = _mm_movelh_ps(_mm_unpacklo_ps(c[0], c[1]), _mm_unpacklo_ps(c[2], c[3]));
                        (s, c.map(shift))
                    }
                    Sky::Fine(sk, [dx, dy, dz]) => {
                        let s = if SKY { _mm_mul_ps(av, ld(sk, i)) } else { _mm_setzero_ps() };
                        let d = if DIR {
                            let [x, y, z] = [dx, dy, dz].map(|c| _mm_mul_ps(av, ld(c, i)));
                            transpose(x, y, z, _mm_setzero_ps())
                        } else {
                            [_mm_setzero_ps(); 4]
                        };
                        (s, d)
                    }
                };
                let v = transpose(t, m, s, r);
                for k in 0..4 {
                    _mm_storeu_ps(out.add(4 * (i + k) * l), v[k]);
                    if DIR {
                        _mm_storeu_ps(out.add(4 * ((i + k) * l + 1)), d[k]);
                    }
                }
            }
            n
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (tau, ms, rho, sky, a, st, row);
        0
    }
}

/// τ = −ln max(sun, 1e-30) of a row (non-finite sun as 0) and the running largest finite sun
/// value `m`: four lanes at a time with SSE2 on x86-64 (the same IEEE operations per lane as
/// [`ln_pos`], so the same bits; the maximum of a set is exact in any order).
#[inline]
fn tau_row(sun: &[f32], tau: &mut [f32], m: f32) -> f32 {
    #[inline(always)]
    fn one(s: f32, m: &mut f32) -> f32 {
        let finite = s < f32::INFINITY;
        *m = if finite && s > *m { s } else { *m };
        -ln_pos(if finite && s >= 1e-30 { s } else { 1e-30 })
    }
    let mut m = m;
    #[cfg(target_arch = "x86_64")]
    let (sun, tau) = if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        let n = unsafe { tau_row8(sun, tau, &mut m) };
        (&sun[n..], &mut tau[n..])
    } else {
        (sun, tau)
    };
    let mut sc = sun.chunks_exact(4);
    let mut tc = tau.chunks_exact_mut(4);
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY: SSE2 is baseline on x86-64; unaligned loads and stores of 4-float chunks.
        unsafe {
            let mut acc = _mm_set1_ps(m);
            for (s, t) in (&mut sc).zip(&mut tc) {
                let x = _mm_loadu_ps(s.as_ptr());
                let finite = _mm_cmplt_ps(x, _mm_set1_ps(f32::INFINITY));
                let up = _mm_and_ps(finite, _mm_cmpgt_ps(x, acc));
                acc = _mm_or_ps(_mm_and_ps(up, x), _mm_andnot_ps(up, acc));
                let tiny = _mm_set1_ps(1e-30);
                let keep = _mm_and_ps(finite, _mm_cmpge_ps(x, tiny));
                let x = _mm_or_ps(_mm_and_ps(keep, x), _mm_andnot_ps(keep, tiny));
                let ln = ln_pos4(x);
                _mm_storeu_ps(t.as_mut_ptr(), _mm_xor_ps(ln, _mm_set1_ps(-0.0)));
            }
            let mut lanes = [0.0f32; 4];
            _mm_storeu_ps(lanes.as_mut_ptr(), acc);
            m = lanes.into_iter().fold(m, f32::max);
        }
    }
    for (s, t) in (&mut sc).zip(&mut tc) {
        for c in 0..4 {
            t[c] = one(s[c], &mut m);
        }
    }
    for (&s, t) in sc.remainder().iter().zip(tc.into_remainder()) {
        *t = one(s, &mut m);
    }
    m
}

/// [`tau_row`]'s SSE2 loop eight lanes at a time (the same operations per lane, so the same
/// bits; the running maximum in lanes is exact in any order): returns how many values it did.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn tau_row8(sun: &[f32], tau: &mut [f32], m: &mut f32) -> usize {
    use std::arch::x86_64::*;
    let n = sun.len().min(tau.len()) / 8 * 8;
    // SAFETY: AVX2 per the contract; loads and stores of 8 floats below n.
    unsafe {
        let c = |v: f32| _mm256_set1_ps(v);
        let mut acc = c(*m);
        for i in (0..n).step_by(8) {
            let x = _mm256_loadu_ps(sun.as_ptr().add(i));
            let finite = _mm256_cmp_ps::<_CMP_LT_OQ>(x, c(f32::INFINITY));
            let up = _mm256_and_ps(finite, _mm256_cmp_ps::<_CMP_GT_OQ>(x, acc));
            acc = _mm256_or_ps(_mm256_and_ps(up, x), _mm256_andnot_ps(up, acc));
            let keep = _mm256_and_ps(finite, _mm256_cmp_ps::<_CMP_GE_OQ>(x, c(1e-30)));
            let x = _mm256_or_ps(_mm256_and_ps(keep, x), _mm256_andnot_ps(keep, c(1e-30)));
            // ln_pos, as ln_pos4.
            let bits = _mm256_castps_si256(x);
            let q = _mm256_srai_epi32::<23>(_mm256_sub_epi32(bits, _mm256_set1_epi32(0x3f35_04f3)));
            let e = _mm256_cvtepi32_ps(q);
            let mm = _mm256_castsi256_ps(_mm256_sub_epi32(bits, _mm256_slli_epi32::<23>(q)));
            let s = _mm256_div_ps(_mm256_sub_ps(mm, c(1.0)), _mm256_add_ps(mm, c(1.0)));
            let s2 = _mm256_mul_ps(s, s);
            let p = _mm256_add_ps(c(1.0 / 7.0), _mm256_mul_ps(s2, c(1.0 / 9.0)));
            let p = _mm256_add_ps(c(0.2), _mm256_mul_ps(s2, p));
            let p = _mm256_add_ps(c(1.0 / 3.0), _mm256_mul_ps(s2, p));
            let p = _mm256_add_ps(c(1.0), _mm256_mul_ps(s2, p));
            let ln = _mm256_add_ps(
                _mm256_mul_ps(e, c(std::f32::consts::LN_2)),
                _mm256_mul_ps(_mm256_mul_ps(c(2.0), s), p),
            );
            _mm256_storeu_ps(tau.as_mut_ptr().add(i), _mm256_xor_ps(ln, c(-0.0)));
        }
        let mut lanes = [0.0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), acc);
        *m = lanes.into_iter().fold(*m, f32::max);
    }
    n
}

/// [`ln_pos`] of four lanes in SSE2 (the same operations in the same order).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn ln_pos4(x: std::arch::x86_64::__m128) -> std::arch::x86_64::__m128 {
    use std::arch::x86_64::*;
    // SAFETY: SSE2 is baseline on x86-64; plain register operations.
    unsafe {
        let bits = _mm_castps_si128(x);
        let q = _mm_srai_epi32::<23>(_mm_sub_epi32(bits, _mm_set1_epi32(0x3f35_04f3)));
        let e = _mm_cvtepi32_ps(q);
        let m = _mm_castsi128_ps(_mm_sub_epi32(bits, _mm_slli_epi32::<23>(q)));
        let one = _mm_set1_ps(1.0);
        let s = _mm_div_ps(_mm_sub_ps(m, one), _mm_add_ps(m, one));
        let s2 = _mm_mul_ps(s, s);
        let c = |v: f32| _mm_set1_ps(v);
        let p = _mm_add_ps(c(1.0 / 7.0), _mm_mul_ps(s2, c(1.0 / 9.0)));
        let p = _mm_add_ps(c(0.2), _mm_mul_ps(s2, p));
        let p = _mm_add_ps(c(1.0 / 3.0), _mm_mul_ps(s2, p));
        let p = _mm_add_ps(one, _mm_mul_ps(s2, p));
        _mm_add_ps(_mm_mul_ps(e, c(std::f32::consts::LN_2)), _mm_mul_ps(_mm_mul_ps(c(2.0), s), p))
    }
}

/// Hint the cache lines of `len` values of `c` from `at`.
#[inline(always)]
fn prefetch_row(c: &[f32], (at, len): (usize, usize)) {
    let p = c.as_ptr().wrapping_add(at);
    let mut off = 0;
    while off < len {
        prefetch(p.wrapping_add(off));
        off += 16;
    }
    prefetch(p.wrapping_add(len - 1));
}

/// Hint one cache line (a no-op off x86-64; a prefetch never faults, whatever the address).
#[inline(always)]
fn prefetch(p: *const f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: prefetching reads nothing architecturally.
    unsafe {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>(p.cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Pools from this size on are streamed past the caches (x86-64: SSE2 `movntps`). Measured on
/// the project machine: at 256³ (91 MB in f32) streaming cut the rebuild's CPU time by 15–30 % and the
/// blend's by ≈ 10 %; at 128³ (14 MB, cache-resident) plain stores rebuilt 10–15 % faster.
const NT_MIN_BYTES: usize = 32 << 20;

/// Whether a pool of `bytes` is written with non-temporal stores.
pub(super) fn streams(bytes: usize) -> bool {
    cfg!(target_arch = "x86_64") && bytes >= NT_MIN_BYTES
}

/// Order this thread's non-temporal stores before whatever follows (the join that hands the
/// pool to its readers); nothing without `nt`.
#[inline]
pub(super) fn fence(nt: bool) {
    #[cfg(target_arch = "x86_64")]
    if nt {
        // SAFETY: SSE is baseline on x86-64.
        unsafe { std::arch::x86_64::_mm_sfence() };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = nt;
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    /// The vectorised row conversion is the scalar one per voxel, bit for bit, and its maximum
    /// the scalar running maximum, on random rows of every length up to a run's with special
    /// values mixed in.
    #[test]
    fn tau_row_is_the_scalar_conversion_bit_for_bit() {
        let special = [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
            -2.0,
            1e-30,
            9.9e-31,
            1e-45,
            1.0,
            f32::MAX,
        ];
        let mut r = SplitMix64::stream(5, 0, 0, 0);
        for n in 0..4000 {
            let len = n % (ROW + 1);
            let sun: Vec<f32> = (0..len)
                .map(|_| match r.next_u64() % 6 {
                    0 => special[(r.next_u64() % special.len() as u64) as usize],
                    1 => 10f32.powf(70.0 * r.next_f32() - 40.0),
                    _ => 3.0 * r.next_f32(),
                })
                .collect();
            let mut tau = vec![0.0; len];
            let m0 = if n % 3 == 0 { 1.0 } else { 1.0 + r.next_f32() };
            let m = tau_row(&sun, &mut tau, m0);
            let mut want_m = m0;
            for (&s, &t) in sun.iter().zip(&tau) {
                let finite = s < f32::INFINITY;
                want_m = if finite && s > want_m { s } else { want_m };
                let want = -ln_pos(if finite && s >= 1e-30 { s } else { 1e-30 });
                assert_eq!(t.to_bits(), want.to_bits(), "sun {s}");
            }
            assert_eq!(m.to_bits(), want_m.to_bits(), "row {n}");
        }
    }
}
