//! The lit volume every eye pass reads: per voxel (τ_sun, a·ms, a·sky, σ_t·h) packed as one
//! half-precision `Vec4` (followed by (a·sky_dir, 0) as a second, in the same 16 bytes, only when
//! the light has a directional sky), stored only for occupied 4³ bricks with a one-voxel apron
//! (5³ samples per brick), so a trilinear sample is eight loads from one compact block with no
//! bounds or clamp logic (with the directional sky, eight 16-byte loads interpolated as 8-lane
//! vectors).
//!
//! The pool stores IEEE half precision ([`H4`]: 16 bytes per sample, 8 without the directional
//! sky) and σ_t as the optical depth per cell edge σ_t·h (h the smallest cell edge), a
//! well-ranged quantity (see the `half` module). Why: the rebuild's pool stores and the blend are
//! bound by memory bandwidth, and the blend's time follows its bytes (bench-notes/render.md,
//! session 11); every kernel converts with F16C where the CPU has it, to the portable
//! conversions' bits.
//!
//! τ_sun = −ln(sun / sun_max) is the sun's optical depth (offset so it is ≥ 0 even with Harris's
//! forward gain), interpolated and then exponentiated as [`LightVolume::sample_sun`] does; the
//! constant a·sun_max ([`LitVolume::sun_scale`]) multiplies once per pixel. In-scattered
//! radiance toward the eye along view direction d per unit σ_t is then
//!   a·L_s = E_sun·c_sun·(p(cos θ)·a·sun + a·ms) + L_sky·c_sky·(a·sky + ḡ·a·sky_dir·d),
//! and with piecewise-constant σ_t over a segment of length Δ the exact segment integral is
//!   (1 − e^{−σ_t Δ})·a·L_s,   T_seg = e^{−σ_t Δ}.

use glam::{Vec3, Vec3A, Vec4};
use nimbus_core::{geom::check_memory, Bbox, Dims, Error, Result};
use nimbus_illumination::{LightVolume, VolumeScene};
use rayon::prelude::*;

mod fill;
mod half;
mod lanes;
use fill::Fill;
pub use half::H4;
pub(crate) use lanes::Lanes;

/// Brick edge in voxels of the compact pool.
pub const BRICK: usize = 4;
/// Samples per brick axis (brick plus the apron voxel on its + side).
const APRON: usize = BRICK + 1;
const BRICK_SAMPLES: usize = APRON * APRON * APRON;
const EMPTY: u32 = u32::MAX;
/// Blocks per parallel task of the blend (one store fence each).
const BLEND_TASK: usize = 16;
/// Offsets of the eight trilinear corners inside a brick block.
const DX: usize = 1;
const DY: usize = APRON;
const DZ: usize = APRON * APRON;

/// The packed, brick-compacted lit volume (see the module docs).
#[derive(Debug, Clone)]
pub struct LitVolume {
    pub dims: Dims,
    pub bbox: Bbox,
    /// Cell size per axis and its reciprocal.
    pub cell: Vec3,
    pub inv_cell: Vec3,
    /// Bricks per axis.
    pub nb: [usize; 3],
    /// Per brick: index of its block in `pool`, or `EMPTY`.
    table: Vec<u32>,
    /// Per block `BRICK_SAMPLES` samples of `lanes` half-precision `Vec4`s ([`H4`]):
    /// (τ_sun, a·ms, a·sky, σ_t·h) and, with the directional sky, (a·sky_dir.xyz, 0) right
    /// after it.
    pool: Vec<H4>,
    /// 1 / h, h the smallest cell edge: the pool's σ_t·h times this is σ_t.
    pub inv_h: f32,
    /// 2 when the light has a directional sky, else 1.
    lanes: usize,
    /// a·sun_max: the factor of e^{−τ_sun} (see the module docs).
    pub sun_scale: f32,
    /// An upper bound of σ_t over the volume (the medium's σ_t times the occupancy's largest
    /// brick majorant): what the raster's auto slice spacing bounds the optical depth per slice by.
    pub sigma_max: f32,
    /// Highest cell coordinate before clamping (n − 1) and the box edge in cell coordinates (n − 0.5).
    cmax: Vec3A,
    edge: Vec3A,
    /// World boxes of occupied 8³ bins (2×2×2 bricks): the raster's primitives for binning.
    pub bins: Vec<Bbox>,
    /// World box of everything occupied, `None` when the volume is empty.
    pub occupied: Option<Bbox>,
    /// Brick index (x fastest) of every pool block, ascending.
    bricks: Vec<u32>,
    /// Scratch of [`LitVolume::blend_into`]: per output block, its source blocks in a and b.
    src: Vec<[u32; 2]>,
    /// Whether the last rebuild read sun values above 1 (see [`LitVolume::rebuild`]).
    sun_gain: bool,
    /// Occupied 8³ bins, one bit each (x fastest), and bins per axis.
    bin_mask: Vec<u64>,
    nbin: [usize; 3],
}

impl LitVolume {
    /// Pack the scene's extinction and the light volume. The light volume must sit on the density
    /// grid (same dims and box); empty `ms`/`sky` mean zero. A light holding its sky in coarse
    /// form ([`LightVolume::defer_fine_sky`]) is interpolated here, to the same bits as from
    /// its materialised fine channels.
    pub fn build(scene: &VolumeScene, light: &LightVolume) -> Result<LitVolume> {
        let d = scene.density.dims;
        let mut lit = LitVolume {
            dims: d,
            bbox: scene.density.bbox,
            cell: Vec3::ONE,
            inv_cell: Vec3::ONE,
            nb: [0; 3],
            table: Vec::new(),
            pool: Vec::new(),
            inv_h: 1.0,
            lanes: 1,
            sun_scale: 0.0,
            sigma_max: 0.0,
            cmax: Vec3A::ZERO,
            edge: Vec3A::ZERO,
            bins: Vec::new(),
            occupied: None,
            bricks: Vec::new(),
            src: Vec::new(),
            sun_gain: false,
            bin_mask: Vec::new(),
            nbin: [0; 3],
        };
        lit.rebuild(scene, light)?;
        Ok(lit)
    }

    /// [`LitVolume::build`] into this volume, reusing its buffers (the pipeline rebuilds once per
    /// light update; a fresh multi-megabyte pool would pay its page faults every time).
    ///
    /// Only occupied bricks cost anything beyond one test per brick: the scene's occupancy
    /// (4³ bricks, majorant over the brick dilated by one cell, so zero proves our brick's 5³
    /// samples are empty) rules out the rest, the candidates are checked exactly, and the blocks
    /// are filled in parallel, in runs of bricks consecutive along x read row by row and streamed
    /// to the pool (see the `fill` module: each dense row is read once per run, not per brick).
    pub fn rebuild(&mut self, scene: &VolumeScene, light: &LightVolume) -> Result<()> {
        self.rebuild_by(scene, light, Filler::Runs { nt: None })
    }

    /// [`LitVolume::rebuild`] with the block filler `how`.
    fn rebuild_by(&mut self, scene: &VolumeScene, light: &LightVolume, how: Filler) -> Result<()> {
        let g = &scene.density;
        let d = g.dims;
        let fix =
            "compute the light volume from the same scene (a light model writes it on the density grid)";
        if light.dims != d {
            return Err(Error::new(format!("light volume is {} but the density grid is {d}", light.dims))
                .with_help(fix));
        }
        if (light.bbox.min - g.bbox.min).abs().max_element() > 1e-4 * g.bbox.size().max_element()
            || (light.bbox.max - g.bbox.max).abs().max_element() > 1e-4 * g.bbox.size().max_element()
        {
            return Err(Error::new("light volume and density grid span different boxes").with_help(fix));
        }
        let n = d.cells();
        let sd = &light.sky_dir;
        // The sky in coarse form (the light's fine sky channels are then empty): interpolated
        // row by row inside the fill, to the fine channels' values bit for bit.
        let coarse = light.coarse_sky.is_active().then_some(&light.coarse_sky);
        if let Some(c) = coarse {
            c.check(d)?;
        }
        // The light computed coarse (a model's `res`): sun and ms interpolated in the fill too.
        let coarse_sun = light.coarse_sun();
        if let Some(c) = coarse_sun {
            c.check(d)?;
        }
        let has_dir = match coarse {
            Some(c) => c.has_dir(),
            None => !sd[0].is_empty() || !sd[1].is_empty() || !sd[2].is_empty(),
        };
        for (name, v, optional) in [
            ("sun", &light.sun, coarse_sun.is_some()),
            ("ms", &light.ms, true),
            ("sky", &light.sky, true),
            ("sky_dir x", &sd[0], !has_dir || coarse.is_some()),
            ("sky_dir y", &sd[1], !has_dir || coarse.is_some()),
            ("sky_dir z", &sd[2], !has_dir || coarse.is_some()),
        ] {
            if !(v.len() == n || (optional && v.is_empty())) {
                return Err(Error::new(format!(
                    "light volume channel '{name}' holds {} values, the grid has {n} cells",
                    v.len()
                ))
                .with_help(fix));
            }
        }
        if g.data.len() != n {
            return Err(Error::new(format!("density grid holds {} values for {n} cells", g.data.len()))
                .with_help("build the density grid with DensityGrid::zeros for its dims"));
        }
        let nb = [d.nx.div_ceil(BRICK), d.ny.div_ceil(BRICK), d.nz.div_ceil(BRICK)];
        let nbricks = nb[0] * nb[1] * nb[2];
        // The eye pass indexes the brick table in 32-bit lanes (lit/lanes.rs).
        if nbricks > i32::MAX as usize {
            return Err(Error::new(format!("a {d} grid has too many bricks for the lit volume ({nbricks})"))
                .with_help("render a grid of at most 2^31 bricks of 4³ cells (about 5000³ cells)"));
        }
        let occ = &scene.occupancy;
        let majorants = (occ.brick == BRICK
            && occ.bdims == Dims { nx: nb[0], ny: nb[1], nz: nb[2] }
            && occ.max.len() == nbricks)
            .then_some(&occ.max[..]);
        // A brick is needed when any voxel its samples touch (cells bB..=bB+B, clamped) is non-zero.
        needed_bricks(&g.data, d, nb, majorants, &mut self.bricks);
        self.table.clear();
        self.table.resize(nbricks, EMPTY);
        for (q, &b) in self.bricks.iter().enumerate() {
            self.table[b as usize] = q as u32;
        }
        let m = self.bricks.len();
        let per = if has_dir { 16 } else { 8 };
        check_memory((m * BRICK_SAMPLES * per) as u64, "the lit volume's brick pool")?;
        self.lanes = if has_dir { 2 } else { 1 };
        size_pool(&mut self.pool, m * BRICK_SAMPLES * self.lanes);
        let cell = g.bbox.cell_size(d);
        let h = cell.min_element();
        let mut k = Fill {
            sun: &light.sun,
            ms: &light.ms,
            sky: &light.sky,
            dir: [&sd[0], &sd[1], &sd[2]],
            coarse,
            coarse_sun,
            rho: &g.data,
            st: scene.medium.sigma_t * h,
            a: scene.medium.albedo,
            nb,
            d,
            ln_max: None,
        };
        // A light that bounds its sun (the coarse light) gives the offset at once. Otherwise a
        // light whose sun exceeded 1 last time (Harris's forward gain) likely does again:
        // find sun_max first from the sun channel alone, so the fill stores the final τ and the
        // offset pass over the whole pool is not needed.
        let bound = light.sun_bound();
        if let Some(b) = bound {
            k.ln_max = (b > 1.0).then(|| b.ln());
        } else if self.sun_gain && coarse_sun.is_none() && matches!(how, Filler::Runs { .. }) {
            let m = k.sun_max(&self.bricks);
            k.ln_max = (m > 1.0).then(|| m.ln());
        }
        let (bricks, pool, l) = (&self.bricks[..], &mut self.pool[..], self.lanes);
        let fill =
            |k: &Fill, pool: &mut [H4]| match (!light.has_ms(), light.sky.is_empty() && coarse.is_none()) {
                (false, false) => how.fill::<true, true>(k, bricks, pool, l),
                (false, true) => how.fill::<true, false>(k, bricks, pool, l),
                (true, false) => how.fill::<false, true>(k, bricks, pool, l),
                (true, true) => how.fill::<false, false>(k, bricks, pool, l),
            };
        let read = fill(&k, pool);
        // The blocks hold −ln max(sun, 1e-30); `read` is the largest finite sun value they read
        // (at least 1), sun_max the light's bound or that, and τ = ln sun_max − ln max(sun,
        // 1e-30) ≥ 0 for exp_neg (finite: at most 69 + ln sun_max). Only a light with sun above
        // 1 (Harris's forward gain) needs the offset: unless the fill applied it, the blocks are
        // filled again with it, so τ is rounded to half precision once, from f32, whichever way
        // sun_max was found (this happens on the first rebuild with such a light; later ones
        // find sun_max first).
        self.sun_gain = read > 1.0;
        let sun_max = match bound {
            Some(b) if read <= b => b,
            _ => read,
        };
        let ln_max = (sun_max > 1.0).then(|| sun_max.ln());
        if ln_max != k.ln_max {
            k.ln_max = ln_max;
            fill(&k, pool);
        }
        let nf = Vec3::new(d.nx as f32, d.ny as f32, d.nz as f32);
        self.dims = d;
        self.bbox = g.bbox;
        self.cell = cell;
        self.inv_cell = cell.recip();
        self.inv_h = 1.0 / h;
        self.nb = nb;
        self.sun_scale = scene.medium.albedo * sun_max;
        self.sigma_max = scene.medium.sigma_t * scene.occupancy.global_max();
        self.cmax = Vec3A::from(nf - Vec3::ONE);
        self.edge = Vec3A::from(nf - Vec3::splat(0.5));
        self.update_bins();
        Ok(())
    }

    /// Blend two lit volumes of one grid, `(1 − alpha)·a + alpha·b`, into `out` (whose previous
    /// contents are replaced; once its buffers are large enough nothing is allocated):
    /// - bricks occupied in both: every channel lerped, the sun's optical depths first shifted to
    ///   the common scale `out.sun_scale = max(a.sun_scale, b.sun_scale)` (τ + ln(out/side), so
    ///   e^{−τ}·sun_scale is kept);
    /// - bricks occupied in one only: σ_t scaled by that side's weight, light copied from it (the
    ///   other side has no density there, so its light only matters at trilinear edges).
    ///
    /// The frames between two automaton steps read light computed once per step this way; the
    /// cost is proportional to the occupied bricks, in parallel over them, and bound by reading
    /// the two pools (each value is decoded, blended in f32 and rounded to half once).
    pub fn blend_into(a: &LitVolume, b: &LitVolume, alpha: f32, out: &mut LitVolume) -> Result<()> {
        LitVolume::blend_into_by(a, b, alpha, out, None)
    }

    /// [`LitVolume::blend_into`], streaming the output with non-temporal stores when `nt`
    /// (`None`: when it is large, [`fill::streams`]).
    fn blend_into_by(
        a: &LitVolume,
        b: &LitVolume,
        alpha: f32,
        out: &mut LitVolume,
        nt: Option<bool>,
    ) -> Result<()> {
        if a.dims != b.dims || a.bbox != b.bbox {
            return Err(Error::new(format!(
                "cannot blend lit volumes of different grids ({} over {:?}..{:?} and {} over {:?}..{:?})",
                a.dims, a.bbox.min, a.bbox.max, b.dims, b.bbox.min, b.bbox.max
            ))
            .with_help("blend the light of two steps of one simulation (same grid dims and box)"));
        }
        if !(0.0..=1.0).contains(&alpha) {
            return Err(Error::new(format!("blend factor {alpha} is not in [0, 1]"))
                .with_help("alpha is the position between the two steps: 0 gives a, 1 gives b"));
        }
        let nbricks = a.table.len();
        out.dims = a.dims;
        out.bbox = a.bbox;
        out.cell = a.cell;
        out.inv_cell = a.inv_cell;
        out.inv_h = a.inv_h;
        out.nb = a.nb;
        out.cmax = a.cmax;
        out.edge = a.edge;
        // The union of the two ascending brick lists, with each output block's sources.
        out.bricks.clear();
        out.src.clear();
        let (mut i, mut j) = (0, 0);
        while i < a.bricks.len() || j < b.bricks.len() {
            let (x, y) =
                (a.bricks.get(i).copied().unwrap_or(u32::MAX), b.bricks.get(j).copied().unwrap_or(u32::MAX));
            let id = x.min(y);
            let sa = if x == id {
                i += 1;
                (i - 1) as u32
            } else {
                EMPTY
            };
            let sb = if y == id {
                j += 1;
                (j - 1) as u32
            } else {
                EMPTY
            };
            out.bricks.push(id);
            out.src.push([sa, sb]);
        }
        let n = out.bricks.len();
        out.table.clear();
        out.table.resize(nbricks, EMPTY);
        for (q, &id) in out.bricks.iter().enumerate() {
            out.table[id as usize] = q as u32;
        }
        let has_dir = a.has_sky_dir() || b.has_sky_dir();
        let l = if has_dir { 2 } else { 1 };
        out.lanes = l;
        size_pool(&mut out.pool, n * BRICK_SAMPLES * l);
        out.sun_scale = a.sun_scale.max(b.sun_scale);
        out.sigma_max = a.sigma_max.max(b.sigma_max);
        // τ shift of each side onto out.sun_scale (a side with no sun at all contributes none).
        let shift = |side: f32| {
            if side > 0.0 {
                (out.sun_scale / side).ln().max(0.0)
            } else if out.sun_scale > 0.0 {
                88.0
            } else {
                0.0
            }
        };
        let (wa, wb) = (1.0 - alpha, alpha);
        let (da, db) = (shift(a.sun_scale), shift(b.sun_scale));
        let src = &out.src;
        let per = BRICK_SAMPLES * l;
        let nt = nt.unwrap_or_else(|| fill::streams(std::mem::size_of_val(&out.pool[..])));
        let mix = Mix { a, b, l, da, db, wa, wb };
        let f16c = half::has_f16c();
        // Tasks of BLEND_TASK blocks; with `nt` the samples are streamed out (the output is
        // written once and read by the eye pass: plain stores would first read every line).
        out.pool.par_chunks_mut(BLEND_TASK * per).zip(src.par_chunks(BLEND_TASK)).for_each(|(o, src)| {
            for (o, &s) in o.chunks_exact_mut(per).zip(src) {
                match (f16c, nt) {
                    // SAFETY: the CPU has F16C (checked once above).
                    #[cfg(target_arch = "x86_64")]
                    (true, true) => unsafe { mix.block_f16c::<true>(o, s) },
                    // SAFETY: as above.
                    #[cfg(target_arch = "x86_64")]
                    (true, false) => unsafe { mix.block_f16c::<false>(o, s) },
                    _ => mix.block(o, s),
                }
            }
            fill::fence(nt);
        });
        out.update_bins();
        Ok(())
    }

    /// [`LitVolume::blend_into`] into a new volume.
    pub fn blend(a: &LitVolume, b: &LitVolume, alpha: f32) -> Result<LitVolume> {
        let mut out = a.clone();
        LitVolume::blend_into(a, b, alpha, &mut out)?;
        Ok(out)
    }

    /// Cell-coordinate interval `[lo, hi)` whose samples read brick (or bin) `b` of `size` voxels on an
    /// axis of `n` voxels; the outer half cells clamp into the first and last brick.
    fn cell_range(b: usize, size: usize, n: usize) -> (f32, f32) {
        let lo = if b == 0 { -0.5 } else { (b * size) as f32 };
        let hi = if (b + 1) * size >= n { n as f32 - 0.5 } else { ((b + 1) * size) as f32 };
        (lo, hi)
    }

    /// Recompute `bins` (ascending bin index) and `occupied` from the brick list: one bit per bin
    /// set from the occupied bricks, then the set bits in order, so the cost follows the occupied
    /// bricks (plus one word per 64 bins).
    fn update_bins(&mut self) {
        let nb = self.nb;
        let nbin = [nb[0].div_ceil(2), nb[1].div_ceil(2), nb[2].div_ceil(2)];
        let n = [self.dims.nx, self.dims.ny, self.dims.nz];
        let mut mask = std::mem::take(&mut self.bin_mask);
        mask.clear();
        mask.resize((nbin[0] * nbin[1] * nbin[2]).div_ceil(64), 0);
        for &id in &self.bricks {
            let id = id as usize;
            let (i, j, k) = (id % nb[0], (id / nb[0]) % nb[1], id / (nb[0] * nb[1]));
            let c = ((k / 2) * nbin[1] + j / 2) * nbin[0] + i / 2;
            mask[c / 64] |= 1 << (c % 64);
        }
        self.bins.clear();
        for (w, &word) in mask.iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                let c = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let (ci, cj, ck) = (c % nbin[0], (c / nbin[0]) % nbin[1], c / (nbin[0] * nbin[1]));
                let mut lo = Vec3::ZERO;
                let mut hi = Vec3::ZERO;
                for (ax, cc) in [ci, cj, ck].into_iter().enumerate() {
                    let (a, b) = Self::cell_range(cc, 2 * BRICK, n[ax]);
                    lo[ax] = a;
                    hi[ax] = b;
                }
                let bx = Bbox { min: self.to_world(lo), max: self.to_world(hi) };
                self.bins.push(bx);
            }
        }
        self.bin_mask = mask;
        self.nbin = nbin;
        self.occupied =
            self.bins.iter().copied().reduce(|u, b| Bbox { min: u.min.min(b.min), max: u.max.max(b.max) });
    }

    /// The brick pool decoded to f32: per occupied brick (ascending index) its 5³ samples of
    /// [`LitVolume::has_sky_dir`]` + 1` `Vec4`s as stored, (τ_sun, a·ms, a·sky, σ_t·h) and
    /// (a·sky_dir, 0) (for checksums and comparisons).
    pub fn pool(&self) -> Vec<Vec4> {
        let mut v = vec![Vec4::ZERO; self.pool.len()];
        half::decode(&self.pool, &mut v);
        v
    }

    /// Bytes of the brick pool.
    pub fn pool_bytes(&self) -> usize {
        std::mem::size_of_val(&self.pool[..])
    }

    /// Number of occupied bricks.
    pub fn occupied_bricks(&self) -> usize {
        self.pool.len() / (BRICK_SAMPLES * self.lanes)
    }

    /// World point → cell coordinates (cell centres at integers).
    #[inline]
    pub fn to_cell(&self, p: Vec3) -> Vec3 {
        (p - self.bbox.min) * self.inv_cell - Vec3::splat(0.5)
    }

    #[inline]
    pub fn to_world(&self, c: Vec3) -> Vec3 {
        self.bbox.min + (c + Vec3::splat(0.5)) * self.cell
    }

    /// Whether the volume carries the directional sky channels.
    #[inline(always)]
    pub fn has_sky_dir(&self) -> bool {
        self.lanes == 2
    }

    /// Trilinear [`LitSample`] at cell coordinates `c`, zero outside the box, clamped to the edge
    /// voxels in the outer half cell (the conventions).
    #[inline(always)]
    pub fn sample(&self, c: Vec3) -> LitSample {
        self.sample_or_skip(Vec3A::from(c), Vec3A::ZERO).unwrap_or(LitSample::ZERO)
    }

    /// [`LitVolume::sample`] for a point stepping by `1 / inv_step` per sample: `Err(m)` when the
    /// point is in an empty brick (or outside the box), where `m` is how many further steps stay
    /// inside that empty brick (0 outside the box), so callers can skip them.
    #[inline(always)]
    pub fn sample_or_skip(&self, c: Vec3A, inv_step: Vec3A) -> Result<LitSample, f32> {
        if self.has_sky_dir() {
            self.sample_or_skip_with::<true>(c, inv_step)
        } else {
            self.sample_or_skip_with::<false>(c, inv_step)
        }
    }

    /// [`LitVolume::sample_or_skip`] for kernels specialised on [`LitVolume::has_sky_dir`]
    /// (`DIR` must equal it; with `DIR = false` the directional channels are not read).
    #[inline(always)]
    pub fn sample_or_skip_with<const DIR: bool>(&self, c: Vec3A, inv_step: Vec3A) -> Result<LitSample, f32> {
        self.locate(c, inv_step).map(|at| {
            let mut s = self.fetch::<DIR>(at);
            s.v.w *= self.inv_h;
            s
        })
    }

    /// The address half of [`LitVolume::sample_or_skip`]: where the trilinear sample at `c` reads
    /// its eight corners, or `Err(m)` as there. Kernels that locate a batch of samples first and
    /// [`LitVolume::prefetch`] them overlap the cache misses of the batch.
    #[inline(always)]
    pub fn locate(&self, c: Vec3A, inv_step: Vec3A) -> Result<Corner, f32> {
        if !(c.cmpge(Vec3A::splat(-0.5)).all() && c.cmple(self.edge).all()) {
            return Err(0.0);
        }
        let cc = c.max(Vec3A::ZERO).min(self.cmax);
        // cc >= 0 and below 2^16, so truncation is floor.
        let (i, j, k, fl) = floor_cell(cc);
        let b = self.table[((k / BRICK) * self.nb[1] + j / BRICK) * self.nb[0] + i / BRICK];
        if b == EMPTY {
            #[cfg(test)]
            if tests::NO_SKIP.load(std::sync::atomic::Ordering::Relaxed) {
                return Err(0.0);
            }
            // Skip to the exit of the empty brick, or of its 8³ bin when the whole bin is empty.
            let q = ((k / 8) * self.nbin[1] + j / 8) * self.nbin[0] + i / 8;
            let sh = if (self.bin_mask[q / 64] >> (q % 64)) & 1 == 0 { 3 } else { 2 };
            let lo = Vec3A::new(((i >> sh) << sh) as f32, ((j >> sh) << sh) as f32, ((k >> sh) << sh) as f32);
            let size = Vec3A::splat((1 << sh) as f32);
            let bound = Vec3A::select(inv_step.cmpgt(Vec3A::ZERO), lo + size, lo);
            let m = ((bound - c) * inv_step).min_element();
            return Err(if m > 0.0 { m } else { 0.0 });
        }
        let base = b as usize * BRICK_SAMPLES + (k % BRICK) * DZ + (j % BRICK) * DY + (i % BRICK);
        Ok(Corner { base, f: cc - fl })
    }

    /// Hint the cache lines a [`Corner`]'s eight reads touch (a no-op off x86-64).
    #[inline(always)]
    pub fn prefetch<const DIR: bool>(&self, at: &Corner) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            let l = if DIR { 2 } else { 1 };
            for o in [0, DY, DZ, DZ + DY] {
                // A row's two samples: 16 bytes (32 with the directional sky) from its first
                // `H4`, hinted at both ends since they may straddle a line (inside the block:
                // `locate` only returns corners of stored blocks). No bounds check: a prefetch
                // never faults, whatever the address.
                for e in if DIR { &[0, 3][..] } else { &[0, 1][..] } {
                    let v = self.pool.as_ptr().wrapping_add((at.base + o) * l + e);
                    // SAFETY: prefetching reads nothing architecturally.
                    unsafe { _mm_prefetch::<_MM_HINT_T0>(v.cast()) };
                }
            }
        }
    }

    /// The data half of [`LitVolume::sample_or_skip`] (`DIR` as in
    /// [`LitVolume::sample_or_skip_with`]), as stored: `v.w` is σ_t·h (times
    /// [`LitVolume::inv_h`] it is σ_t).
    #[inline(always)]
    pub fn fetch<const DIR: bool>(&self, at: Corner) -> LitSample {
        // SAFETY: without F16C no F16C or AVX instruction is used.
        unsafe { self.fetch_wide::<DIR, false>(at) }
    }

    /// [`LitVolume::fetch`], with `F16C` the corners converted by `vcvtph2ps` and interpolated
    /// as 8-lane vectors (the same per-lane operations on the same decoded values, so the same
    /// results): with the directional sky one corner's two `H4`s per vector; without it a row's
    /// two corners per vector, so the x lerp is one lerp of the vector's halves.
    ///
    /// # Safety
    /// With `F16C` the CPU must support AVX and F16C (callers check `is_x86_feature_detected!`).
    #[inline(always)]
    pub(crate) unsafe fn fetch_wide<const DIR: bool, const F16C: bool>(&self, at: Corner) -> LitSample {
        let Corner { base, f } = at;
        #[cfg(target_arch = "x86_64")]
        if F16C {
            use std::arch::x86_64::*;
            if DIR {
                let p = &self.pool[2 * base..2 * (base + DZ + DY + DX + 1)];
                // SAFETY: AVX and F16C per the contract; each load reads the two H4 (16 bytes)
                // of corner o, inside `p`.
                unsafe {
                    let c = |o: usize| _mm256_cvtph_ps(_mm_loadu_si128(p[2 * o..2 * o + 2].as_ptr().cast()));
                    let lerp = |a: __m256, b: __m256, s: f32| {
                        _mm256_add_ps(
                            _mm256_mul_ps(a, _mm256_set1_ps(1.0 - s)),
                            _mm256_mul_ps(b, _mm256_set1_ps(s)),
                        )
                    };
                    let x00 = lerp(c(0), c(DX), f.x);
                    let x10 = lerp(c(DY), c(DY + DX), f.x);
                    let x01 = lerp(c(DZ), c(DZ + DX), f.x);
                    let x11 = lerp(c(DZ + DY), c(DZ + DY + DX), f.x);
                    let t = lerp(lerp(x00, x10, f.y), lerp(x01, x11, f.y), f.z);
                    return LitSample {
                        v: Vec4::from(_mm256_castps256_ps128(t)),
                        dir: Vec4::from(_mm256_extractf128_ps::<1>(t)),
                    };
                }
            }
            let p = &self.pool[base..base + DZ + DY + DX + 1];
            // SAFETY: as above; each load reads the H4 pair (16 bytes) of corners o and o + DX.
            unsafe {
                let l4 = |a: __m128, b: __m128, s: f32| {
                    _mm_add_ps(_mm_mul_ps(a, _mm_set1_ps(1.0 - s)), _mm_mul_ps(b, _mm_set1_ps(s)))
                };
                let x = |o: usize| {
                    let r = _mm256_cvtph_ps(_mm_loadu_si128(p[o..o + 2].as_ptr().cast()));
                    l4(_mm256_castps256_ps128(r), _mm256_extractf128_ps::<1>(r), f.x)
                };
                let (x00, x10, x01, x11) = (x(0), x(DY), x(DZ), x(DZ + DY));
                let t = l4(l4(x00, x10, f.y), l4(x01, x11, f.y), f.z);
                return LitSample { v: Vec4::from(t), dir: Vec4::ZERO };
            }
        }
        if !DIR {
            let p = &self.pool[base..base + DZ + DY + DX + 1];
            return LitSample { v: trilinear_lanes::<1>(p, 0, f), dir: Vec4::ZERO };
        }
        // Two 4-lane chains over the interleaved samples (the F16C path above computes the same
        // per-lane operations in one 8-lane chain).
        let p = &self.pool[2 * base..2 * (base + DZ + DY + DX + 1)];
        LitSample { v: trilinear_lanes::<2>(p, 0, f), dir: trilinear_lanes::<2>(p, 1, f) }
    }
}

/// A located trilinear sample: the pool index of its lowest corner and the fractions.
#[derive(Debug, Clone, Copy)]
pub struct Corner {
    base: usize,
    f: Vec3A,
}

/// Integer cell (i, j, k) of clamped cell coordinates `cc` (finite, in [0, 65535]) and the
/// same as floats: one SSE2 conversion each way on x86-64 (the same values as scalar casts).
#[inline(always)]
fn floor_cell(cc: Vec3A) -> (usize, usize, usize, Vec3A) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY: SSE2 is part of the x86-64 baseline; plain register operations. (The caller's
        // range test and clamp make every lane finite and in [0, 65535], so the truncation is
        // exact and non-negative.)
        unsafe {
            let ci = _mm_cvttps_epi32(cc.into());
            let fl = Vec3A::from(_mm_cvtepi32_ps(ci));
            let i = _mm_cvtsi128_si32(ci) as u32 as usize;
            let j = _mm_cvtsi128_si32(_mm_shuffle_epi32(ci, 0b01)) as u32 as usize;
            let k = _mm_cvtsi128_si32(_mm_shuffle_epi32(ci, 0b10)) as u32 as usize;
            (i, j, k, fl)
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let (i, j, k) = (cc.x as u32 as usize, cc.y as u32 as usize, cc.z as u32 as usize);
        (i, j, k, Vec3A::new(i as f32, j as f32, k as f32))
    }
}

/// The voxels a brick's 5³ samples read, clamped to the grid: x range `x0..x1` and the start of
/// each (j, k) row (the tests' brick-at-a-time references).
#[cfg(test)]
struct Apron {
    x0: usize,
    x1: usize,
    ys: [usize; APRON],
    zs: [usize; APRON],
    nx: usize,
    plane: usize,
    /// Distinct rows along y and z (fewer at the + edges of the grid).
    ny: usize,
    nz: usize,
}

#[cfg(test)]
impl Apron {
    #[inline]
    fn new(b: usize, nb: [usize; 3], d: Dims) -> Apron {
        let (bi, bj, bk) = (b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1]));
        let (y0, z0) = (bj * BRICK, bk * BRICK);
        Apron {
            x0: bi * BRICK,
            x1: (bi * BRICK + APRON).min(d.nx),
            ys: std::array::from_fn(|l| (y0 + l).min(d.ny - 1)),
            zs: std::array::from_fn(|l| (z0 + l).min(d.nz - 1)),
            nx: d.nx,
            plane: d.nx * d.ny,
            ny: APRON.min(d.ny - y0),
            nz: APRON.min(d.nz - z0),
        }
    }

    /// Start index of every distinct row.
    #[inline]
    fn rows(&self) -> impl Iterator<Item = usize> + '_ {
        self.zs[..self.nz]
            .iter()
            .flat_map(move |&k| self.ys[..self.ny].iter().map(move |&j| k * self.plane + j * self.nx))
    }
}

/// The bricks (ascending) whose 5³ samples touch a non-zero voxel (cells bB..=bB+B per axis,
/// clamped to the grid), among those with a non-zero majorant when `majorants` is given. Brick
/// rows run in parallel, each brick's voxel rows scanned in a plain loop nest with an early
/// exit: no divisions or iterator adaptors per brick (the scan by [`Apron`] took 1.6–1.8 ms
/// of a 256³ rebuild's 12, this one 0.8–1.3; 97 % of the candidates are needed, so what is
/// left is mostly the first row's cache miss).
fn needed_bricks(data: &[f32], d: Dims, nb: [usize; 3], majorants: Option<&[f32]>, out: &mut Vec<u32>) {
    let (nx, plane) = (d.nx, d.nx * d.ny);
    out.clear();
    out.par_extend((0..nb[1] * nb[2]).into_par_iter().flat_map_iter(|q| {
        let (bj, bk) = (q % nb[1], q / nb[1]);
        let (ys, zs) =
            (bj * BRICK..(bj * BRICK + APRON).min(d.ny), bk * BRICK..(bk * BRICK + APRON).min(d.nz));
        let mut found = Vec::new();
        for bi in 0..nb[0] {
            let b = q * nb[0] + bi;
            if !majorants.is_none_or(|m| m[b] > 0.0) {
                continue;
            }
            let (x0, x1) = (bi * BRICK, (bi * BRICK + APRON).min(nx));
            let hit = zs.clone().any(|k| {
                ys.clone().any(|j| {
                    let r = k * plane + j * nx;
                    data[r + x0..r + x1].iter().any(|&v| v > 0.0)
                })
            });
            if hit {
                found.push(b as u32);
            }
        }
        found
    }));
}

/// ln x for finite x > 0, libm-free so the build's loops vectorise: x = m·2^e with m in
/// [√½, √2), ln m = 2·atanh(s), s = (m − 1)/(m + 1), |s| ≤ 0.172, by its odd series to s⁹
/// (truncation below 1e-9 relative).
#[inline(always)]
fn ln_pos(x: f32) -> f32 {
    let bits = x.to_bits() as i32;
    // Exponent relative to √½: m = x·2^{−e} in [√½, √2).
    let e = ((bits - 0x3f35_04f3) >> 23) as f32; // 0x3f3504f3 = √½
    let m = f32::from_bits((bits - (((bits - 0x3f35_04f3) >> 23) << 23)) as u32);
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let p = 1.0 + s2 * (1.0 / 3.0 + s2 * (0.2 + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0))));
    e * std::f32::consts::LN_2 + 2.0 * s * p
}

/// Which block filler a rebuild runs.
#[derive(Debug, Clone, Copy)]
enum Filler {
    /// [`Fill::run`]: runs of bricks row by row; `nt` streams the pool (`None`: when it is
    /// large, [`fill::streams`]).
    Runs { nt: Option<bool> },
    /// The brick-at-a-time filler the runs replaced (the tests' reference).
    #[cfg(test)]
    Brickwise,
}

impl Filler {
    fn fill<const MS: bool, const SKY: bool>(
        self,
        k: &Fill,
        bricks: &[u32],
        pool: &mut [H4],
        l: usize,
    ) -> f32 {
        match self {
            Filler::Runs { nt } => {
                let nt = nt.unwrap_or_else(|| fill::streams(std::mem::size_of_val(pool)));
                k.run::<MS, SKY>(bricks, pool, l, nt)
            }
            #[cfg(test)]
            Filler::Brickwise => tests::brickwise::<MS, SKY>(k, bricks, pool, l),
        }
    }
}

/// Block `q` of a volume's pool and its lanes per sample.
#[inline]
fn blk(v: &LitVolume, q: u32) -> (&[H4], usize) {
    let n = BRICK_SAMPLES * v.lanes;
    (&v.pool[q as usize * n..(q as usize + 1) * n], v.lanes)
}

/// The per-block kernel of [`LitVolume::blend_into`]: the two sides, the output's lanes, their
/// τ shifts and weights. Every output `Vec4` is, per lane, in f32 and rounded to half once:
/// - bricks of both sides: (x + s_a)·w_a + (y + s_b)·w_b;
/// - a brick of one side: (x + s)·(1, 1, 1, w) for a sample's first `Vec4`, (x + 0)·1 for its
///   directional one;
///
/// with the shifts s in lane 0 of a sample's first `Vec4` only, and a side's missing
/// directional sky read as zero. [`Mix::block`] computes it `Vec4` by `Vec4`,
/// [`Mix::block_f16c`] two at a time in 8-lane vectors, the same operations in the same order.
struct Mix<'a> {
    a: &'a LitVolume,
    b: &'a LitVolume,
    l: usize,
    da: f32,
    db: f32,
    wa: f32,
    wb: f32,
}

impl Mix<'_> {
    /// The shift and the σ_t weight of output `Vec4` `k` of a block (`k % l == 0`: a sample's
    /// first `Vec4`).
    #[inline(always)]
    fn lane_consts(&self, k: usize, d: f32, w: f32) -> (Vec4, Vec4) {
        if k.is_multiple_of(self.l) {
            (Vec4::new(d, 0.0, 0.0, 0.0), Vec4::new(1.0, 1.0, 1.0, w))
        } else {
            (Vec4::ZERO, Vec4::ONE)
        }
    }

    /// Output `Vec4` `k` of side block `x` (of `lx` lanes), zero where the side has no such lane.
    #[inline(always)]
    fn side(&self, (x, lx): (&[H4], usize), k: usize) -> Vec4 {
        let (s, lane) = (k / self.l, k % self.l);
        if lane < lx {
            half::decode4(x[s * lx + lane])
        } else {
            Vec4::ZERO
        }
    }

    /// Output block `o` from source blocks `[sa, sb]` (`EMPTY`: that side has no brick), with
    /// the portable conversions and plain stores.
    fn block(&self, o: &mut [H4], [sa, sb]: [u32; 2]) {
        let Mix { a, b, da, db, wa, wb, .. } = *self;
        for (k, o) in o.iter_mut().enumerate() {
            let v = match (sa != EMPTY, sb != EMPTY) {
                (true, true) => {
                    let ((sx, _), (sy, _)) = (self.lane_consts(k, da, wa), self.lane_consts(k, db, wb));
                    (self.side(blk(a, sa), k) + sx) * wa + (self.side(blk(b, sb), k) + sy) * wb
                }
                (true, false) => {
                    let (sh, w) = self.lane_consts(k, da, wa);
                    (self.side(blk(a, sa), k) + sh) * w
                }
                _ => {
                    let (sh, w) = self.lane_consts(k, db, wb);
                    (self.side(blk(b, sb), k) + sh) * w
                }
            };
            *o = half::encode4(v);
        }
    }

    /// [`Mix::block`] with F16C: two output `Vec4`s per 8-lane vector (one sample with the
    /// directional sky, two without), stored with `NT` as non-temporal stores. Blocks whose
    /// sides lack a lane of the output go through [`Mix::block`].
    ///
    /// # Safety
    /// The CPU must support F16C (and AVX).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx,f16c")]
    unsafe fn block_f16c<const NT: bool>(&self, o: &mut [H4], [sa, sb]: [u32; 2]) {
        use std::arch::x86_64::*;
        let Mix { a, b, l, da, db, wa, wb } = *self;
        let lanes_match = (sa == EMPTY || a.lanes == l) && (sb == EMPTY || b.lanes == l);
        if !lanes_match {
            return self.block(o, [sa, sb]);
        }
        // The per-lane shift and weight of the output Vec4 pair starting at an even index
        // (the pair is (v, dir) with the directional sky, (v, v) without).
        // (Arrays, not intrinsics, inside the closure: see the `f16v` module.)
        let pair = |d: f32, w: f32| {
            let (s0, w0) = self.lane_consts(0, d, w);
            let (s1, w1) = self.lane_consts(1, d, w);
            let cat = |u: Vec4, v: Vec4| {
                let mut c = [0f32; 8];
                c[..4].copy_from_slice(&u.to_array());
                c[4..].copy_from_slice(&v.to_array());
                c
            };
            (cat(s0, s1), cat(w0, w1))
        };
        // SAFETY: AVX per the contract; an 8-float load of the array.
        let v8 = |c: [f32; 8]| unsafe { _mm256_loadu_ps(c.as_ptr()) };
        let n = o.len();
        use f16v::{ld, ld1, put, put1};
        // SAFETY (of the loads and stores below): every index k + 1 < n, or k < n for the
        // single Vec4 of an odd block, inside the blocks (all of n Vec4s with matching lanes).
        unsafe {
            match (sa != EMPTY, sb != EMPTY) {
                (true, true) => {
                    let ((x, _), (y, _)) = (blk(a, sa), blk(b, sb));
                    let ((sx, _), (sy, _)) = (pair(da, wa), pair(db, wb));
                    let (sx, sy) = (v8(sx), v8(sy));
                    let (wav, wbv) = (_mm256_set1_ps(wa), _mm256_set1_ps(wb));
                    for k in (0..n - 1).step_by(2) {
                        let r = _mm256_add_ps(
                            _mm256_mul_ps(_mm256_add_ps(ld(x, k), sx), wav),
                            _mm256_mul_ps(_mm256_add_ps(ld(y, k), sy), wbv),
                        );
                        put::<NT>(o, k, r);
                    }
                    if n % 2 == 1 {
                        let k = n - 1;
                        let (sx, sy) = (_mm256_castps256_ps128(sx), _mm256_castps256_ps128(sy));
                        let r = _mm_add_ps(
                            _mm_mul_ps(_mm_add_ps(ld1(x, k), sx), _mm256_castps256_ps128(wav)),
                            _mm_mul_ps(_mm_add_ps(ld1(y, k), sy), _mm256_castps256_ps128(wbv)),
                        );
                        put1::<NT>(o, k, r);
                    }
                }
                (one_a, _) => {
                    let ((x, _), (sh, w)) =
                        if one_a { (blk(a, sa), pair(da, wa)) } else { (blk(b, sb), pair(db, wb)) };
                    let (sh, w) = (v8(sh), v8(w));
                    for k in (0..n - 1).step_by(2) {
                        put::<NT>(o, k, _mm256_mul_ps(_mm256_add_ps(ld(x, k), sh), w));
                    }
                    if n % 2 == 1 {
                        let k = n - 1;
                        let (sh, w) = (_mm256_castps256_ps128(sh), _mm256_castps256_ps128(w));
                        put1::<NT>(o, k, _mm_mul_ps(_mm_add_ps(ld1(x, k), sh), w));
                    }
                }
            }
        }
    }
}

/// The blend's 8- and 4-lane half-precision loads and stores (separate functions, not closures:
/// a closure body is compiled without its caller's target features, so the intrinsics inside
/// would become calls).
#[cfg(target_arch = "x86_64")]
mod f16v {
    use super::{half, H4};
    use std::arch::x86_64::*;

    /// `x[k]` and `x[k + 1]` decoded.
    ///
    /// # Safety
    /// F16C; k + 1 < x.len().
    #[inline]
    #[target_feature(enable = "avx,f16c")]
    pub unsafe fn ld(x: &[H4], k: usize) -> __m256 {
        // SAFETY: per the contract, a 16-byte load inside `x`.
        unsafe { _mm256_cvtph_ps(_mm_loadu_si128(x.as_ptr().add(k).cast())) }
    }

    /// `x[k]` decoded.
    ///
    /// # Safety
    /// F16C; k < x.len().
    #[inline]
    #[target_feature(enable = "avx,f16c")]
    pub unsafe fn ld1(x: &[H4], k: usize) -> __m128 {
        // SAFETY: per the contract, an 8-byte load inside `x`.
        unsafe { _mm_cvtph_ps(_mm_loadl_epi64(x.as_ptr().add(k).cast())) }
    }

    /// `o[k]`, `o[k + 1]` = `r` rounded to half (after the pool's NaN and range mapping),
    /// with `NT` as non-temporal stores (16 bytes where aligned, else two of 8).
    ///
    /// # Safety
    /// F16C; k + 1 < o.len().
    #[inline]
    #[target_feature(enable = "avx,f16c")]
    pub unsafe fn put<const NT: bool>(o: &mut [H4], k: usize, r: __m256) {
        // SAFETY: per the contract, stores inside `o` (a 16-byte stream only where aligned).
        unsafe {
            let h = half::cvt8(r);
            let p = o.as_mut_ptr().add(k);
            if NT && (p as usize).is_multiple_of(16) {
                _mm_stream_si128(p.cast(), h);
            } else if NT {
                _mm_stream_si64(p.cast(), _mm_cvtsi128_si64(h));
                _mm_stream_si64(p.add(1).cast(), _mm_extract_epi64::<1>(h));
            } else {
                _mm_storeu_si128(p.cast(), h);
            }
        }
    }

    /// `o[k]` = `r` rounded to half, as [`put`].
    ///
    /// # Safety
    /// F16C; k < o.len().
    #[inline]
    #[target_feature(enable = "avx,f16c")]
    pub unsafe fn put1<const NT: bool>(o: &mut [H4], k: usize, r: __m128) {
        // SAFETY: per the contract, an 8-byte store inside `o`.
        unsafe {
            let h = half::cvt4(r);
            let p = o.as_mut_ptr().add(k);
            if NT {
                _mm_stream_si64(p.cast(), _mm_cvtsi128_si64(h));
            } else {
                _mm_storel_epi64(p.cast(), h);
            }
        }
    }
}

/// Trilinear interpolation inside a brick block from corner `p[0]` with fractions `f`, over a
/// block of `L` `H4`s per sample, reading lane `lane` of each (decoded exactly).
#[inline(always)]
fn trilinear_lanes<const L: usize>(p: &[H4], lane: usize, f: Vec3A) -> Vec4 {
    let c = |o: usize| half::decode4(p[L * o + lane]);
    let x00 = c(0).lerp(c(DX), f.x);
    let x10 = c(DY).lerp(c(DY + DX), f.x);
    let x01 = c(DZ).lerp(c(DZ + DX), f.x);
    let x11 = c(DZ + DY).lerp(c(DZ + DY + DX), f.x);
    let y0 = x00.lerp(x10, f.y);
    let y1 = x01.lerp(x11, f.y);
    y0.lerp(y1, f.z)
}

/// One trilinear sample of the lit volume.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LitSample {
    /// (τ_sun, a·ms, a·sky, σ_t).
    pub v: Vec4,
    /// (a·sky_dir.xyz, 0); zero when the volume has no directional sky.
    pub dir: Vec4,
}

impl LitSample {
    pub const ZERO: LitSample = LitSample { v: Vec4::ZERO, dir: Vec4::ZERO };
}

/// e^{−x} for x ≥ 0, flushed to zero beyond x = 80 so thick cloud never produces denormals;
/// branch-light and libm-free for the hot compositing loops. Range reduction to
/// e^{−x} = 2^{−n}·e^{−u}, |u| ≤ ln2/2, then a degree-4 Taylor polynomial in Estrin form (short
/// dependency chain): relative error below 6e-5 at |u| = 0.35 and O(x⁵) for small x, so the
/// segment opacity 1 − e^{−x} of thin media stays accurate.
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    if x >= 80.0 {
        return 0.0;
    }
    let t = x.max(0.0) * std::f32::consts::LOG2_E;
    // Round to nearest: t − n in [−0.5, 0.5]; t in [0, 116], so the cast is exact.
    let n = (t + 0.5) as i32;
    let u = (t - n as f32) * std::f32::consts::LN_2;
    let u2 = u * u;
    let p = (1.0 - u) + u2 * ((0.5 - u * (1.0 / 6.0)) + u2 * (1.0 / 24.0));
    p * f32::from_bits(((127 - n) as u32) << 23)
}

/// [`exp_neg`] of four lanes at once, bit for bit the same per lane (the same IEEE operations in
/// the same order, with SSE2 integer ops for the rounding and the exponent; x86-64 always has
/// SSE2). The eye pass needs two per sample (the segment's e^{−σ_t Δs} and the sun's e^{−τ}).
#[inline(always)]
pub fn exp_neg4(x: Vec4) -> Vec4 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY: SSE2 is part of the x86-64 baseline; these are plain register operations.
        unsafe {
            let xv: __m128 = x.into();
            let big = _mm_cmpge_ps(xv, _mm_set1_ps(80.0));
            // max(x, 0) with NaN → 0, as f32::max(NaN, 0) gives.
            let t = _mm_mul_ps(_mm_max_ps(xv, _mm_setzero_ps()), _mm_set1_ps(std::f32::consts::LOG2_E));
            let n = _mm_cvttps_epi32(_mm_add_ps(t, _mm_set1_ps(0.5)));
            let u = _mm_mul_ps(_mm_sub_ps(t, _mm_cvtepi32_ps(n)), _mm_set1_ps(std::f32::consts::LN_2));
            let u2 = _mm_mul_ps(u, u);
            let one = _mm_set1_ps(1.0);
            let inner = _mm_add_ps(
                _mm_sub_ps(_mm_set1_ps(0.5), _mm_mul_ps(u, _mm_set1_ps(1.0 / 6.0))),
                _mm_mul_ps(u2, _mm_set1_ps(1.0 / 24.0)),
            );
            let p = _mm_add_ps(_mm_sub_ps(one, u), _mm_mul_ps(u2, inner));
            // For x ≥ 80 the lane is masked to 0 below, whatever n was.
            let scale = _mm_castsi128_ps(_mm_slli_epi32(_mm_sub_epi32(_mm_set1_epi32(127), n), 23));
            Vec4::from(_mm_andnot_ps(big, _mm_mul_ps(p, scale)))
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Vec4::new(exp_neg(x.x), exp_neg(x.y), exp_neg(x.z), exp_neg(x.w))
    }
}

/// One eye-pass segment, front to back, for lit sample `s` over length `ds`: with
/// w = T·(1 − e^{−σ_t Δs}), `acc.xyz` += w·(e^{−τ_sun}, a·ms, a·sky), T = `acc.w` *= e^{−σ_t Δs},
/// and `acc_dir` += w·(a·sky_dir, 0). The sun's a·sun_max factor is applied per pixel.
#[inline(always)]
pub fn composite(acc: &mut Vec4, acc_dir: &mut Vec4, s: &LitSample, ds: f32) {
    composite_with::<true>(acc, acc_dir, s, ds)
}

/// [`composite`], skipping `acc_dir` when `DIR` is false (the sample then has no sky_dir).
#[inline(always)]
pub fn composite_with<const DIR: bool>(acc: &mut Vec4, acc_dir: &mut Vec4, s: &LitSample, ds: f32) {
    // Both exponentials in one vector: (e^{−σ_t Δs}, e^{−τ_sun}, 1, 1).
    let e = exp_neg4(Vec4::new(s.v.w * ds, s.v.x, 0.0, 0.0));
    accumulate::<DIR>(acc, acc_dir, s, e.x, e.y);
}

/// [`composite_with`] for the samples of two rays at once: their four exponentials in one
/// vector (the same per-lane operations, so the same results as two calls).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn composite_pair<const DIR: bool>(
    acc: [&mut Vec4; 2],
    acc_dir: [&mut Vec4; 2],
    s: [&LitSample; 2],
    ds: [f32; 2],
) {
    let e = exp_neg4(Vec4::new(s[0].v.w * ds[0], s[0].v.x, s[1].v.w * ds[1], s[1].v.x));
    let [a0, a1] = acc;
    let [d0, d1] = acc_dir;
    for (a, d, s, (tr, sun)) in [(a0, d0, s[0], (e.x, e.y)), (a1, d1, s[1], (e.z, e.w))] {
        accumulate::<DIR>(a, d, s, tr, sun);
    }
}

/// The segment of [`composite_with`] once its two exponentials are known: segment
/// transmittance `tr` = e^{−σ_t Δs} and `sun` = e^{−τ_sun}.
#[inline(always)]
fn accumulate<const DIR: bool>(a: &mut Vec4, d: &mut Vec4, s: &LitSample, tr: f32, sun: f32) {
    let t = a.w;
    let w = t * (1.0 - tr);
    *a += w * Vec4::new(sun, s.v.y, s.v.z, 0.0);
    a.w = t * tr;
    if DIR {
        *d += w * s.dir;
    }
}

/// [`composite_pair`] for four rays (`p`: their indices into `acc` and `acc_dir`, distinct):
/// their eight exponentials in one AVX2 vector, the same per-lane operations as
/// [`exp_neg4`], so the same results as four [`composite_with`] calls.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) unsafe fn composite_quad<const DIR: bool>(
    acc: &mut [Vec4],
    acc_dir: &mut [Vec4],
    p: [usize; 4],
    s: &[LitSample; 4],
    ds: [f32; 4],
) {
    use std::arch::x86_64::*;
    let x = [0, 1, 2, 3].map(|i| [s[i].v.w * ds[i], s[i].v.x]);
    let mut e = [0f32; 8];
    // SAFETY: AVX2 per the contract; plain register operations and an 8-float load/store.
    unsafe {
        let xv = _mm256_loadu_ps(x.as_ptr().cast());
        let big = _mm256_cmp_ps::<_CMP_GE_OQ>(xv, _mm256_set1_ps(80.0));
        let t =
            _mm256_mul_ps(_mm256_max_ps(xv, _mm256_setzero_ps()), _mm256_set1_ps(std::f32::consts::LOG2_E));
        let n = _mm256_cvttps_epi32(_mm256_add_ps(t, _mm256_set1_ps(0.5)));
        let u =
            _mm256_mul_ps(_mm256_sub_ps(t, _mm256_cvtepi32_ps(n)), _mm256_set1_ps(std::f32::consts::LN_2));
        let u2 = _mm256_mul_ps(u, u);
        let inner = _mm256_add_ps(
            _mm256_sub_ps(_mm256_set1_ps(0.5), _mm256_mul_ps(u, _mm256_set1_ps(1.0 / 6.0))),
            _mm256_mul_ps(u2, _mm256_set1_ps(1.0 / 24.0)),
        );
        let q = _mm256_add_ps(_mm256_sub_ps(_mm256_set1_ps(1.0), u), _mm256_mul_ps(u2, inner));
        let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_sub_epi32(_mm256_set1_epi32(127), n)));
        _mm256_storeu_ps(e.as_mut_ptr(), _mm256_andnot_ps(big, _mm256_mul_ps(q, scale)));
    }
    for i in 0..4 {
        accumulate::<DIR>(&mut acc[p[i]], &mut acc_dir[p[i]], &s[i], e[2 * i], e[2 * i + 1]);
    }
}

/// Size `v` to `n` samples, for the filler to write every one. A pool that must grow gets a
/// fresh allocation, its old samples dropped, and its capacity at least doubles, so a
/// pool growing by a few bricks per step is seldom reallocated. A new pool of 8 MiB or more is
/// advised to use transparent huge pages before its first touch (Linux
/// `madvise(MADV_HUGEPAGE)`); a reallocation would copy or remap the old 4 KiB pages instead.
/// Why: the eye pass's samples land all over the pool (91 MB at 256³ in f32, 45 MB in half
/// precision), and 4 KiB pages cost
/// it a TLB miss per sample or so; with 2 MiB pages the Table 2 256³ eye pass took 6–9 % less
/// CPU (the rebuild and the blend stream and were unchanged; bench-notes/render.md, session
/// 10). Where the machine's THP mode is `never` or the OS has no madvise, only the
/// reservation remains.
fn size_pool<T: Copy + Default>(v: &mut Vec<T>, n: usize) {
    if v.capacity() < n {
        *v = Vec::with_capacity(n.max(2 * v.capacity()));
        advise_huge_pages(v);
    }
    v.resize(n, T::default());
}

/// Advise transparent huge pages for the whole 2 MiB pages of a fresh allocation of 8 MiB or
/// more (see [`size_pool`]); a no-op off Linux.
fn advise_huge_pages<T>(v: &mut Vec<T>) {
    #[cfg(target_os = "linux")]
    if v.capacity() * std::mem::size_of::<T>() >= 8 << 20 {
        extern "C" {
            fn madvise(addr: *mut std::ffi::c_void, len: usize, advice: i32) -> i32;
        }
        const MADV_HUGEPAGE: i32 = 14;
        const HUGE: usize = 2 << 20;
        let start = v.as_mut_ptr() as usize;
        // Whole 4 KiB pages of the allocation only.
        let end = (start + v.capacity() * std::mem::size_of::<T>()) & !4095;
        let first = start.next_multiple_of(HUGE);
        if end > first {
            // SAFETY: advice on whole pages inside this vector's own allocation; madvise reads
            // and writes no memory, and a failure (an old kernel, THP disabled) only means the
            // advice is not taken.
            unsafe { madvise(first as *mut std::ffi::c_void, end - first, MADV_HUGEPAGE) };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = v;
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;
    use nimbus_density::{DensityGrid, Occupancy};
    use nimbus_illumination::light::bench::BenchHg;
    use nimbus_illumination::{Medium, Sky, Sun};
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;

    /// The session-4 block filler, one brick at a time (the reference of [`Fill::run`]): fill
    /// the blocks with (−ln max(sun, 1e-30), a·ms, a·sky, σ_t·h), τ offset by `ln_max` as
    /// there when it is set; returns the largest finite sun value read (at least 1).
    pub(super) fn brickwise<const MS: bool, const SKY: bool>(
        f: &Fill,
        bricks: &[u32],
        pool: &mut [H4],
        lanes: usize,
    ) -> f32 {
        let l = lanes;
        let d = f.d;
        let plane = d.nx * d.ny;
        let xs_of = |b: usize| -> [usize; APRON] {
            let x0 = (b % f.nb[0]) * BRICK;
            std::array::from_fn(|l| (x0 + l).min(d.nx - 1))
        };
        pool.par_chunks_mut(BRICK_SAMPLES * l)
            .zip(bricks.par_iter())
            .map(|(out, &b)| {
                let mut block = vec![Vec4::ZERO; BRICK_SAMPLES * l];
                let b = b as usize;
                let ix = Apron::new(b, f.nb, d);
                let xs = xs_of(b);
                let mut s = 0;
                let mut sun_max = 1.0f32;
                for &k in &ix.zs {
                    for &j in &ix.ys {
                        let row = k * plane + j * d.nx;
                        for &i in &xs {
                            let idx = row + i;
                            // Non-finite sun reads as 0 (a NaN would poison every pixel through
                            // the interpolation).
                            let sun = match f.coarse_sun {
                                Some(c) => c.value(0, i, j, k),
                                None => f.sun[idx],
                            };
                            let finite = sun < f32::INFINITY;
                            sun_max = if finite && sun > sun_max { sun } else { sun_max };
                            let sun = if finite && sun >= 1e-30 { sun } else { 1e-30 };
                            let tau = -ln_pos(sun);
                            block[s * l] = Vec4::new(
                                match f.ln_max {
                                    Some(m) => (m + tau).max(0.0),
                                    None => tau,
                                },
                                if MS {
                                    f.a * match f.coarse_sun {
                                        Some(c) => c.value(1, i, j, k),
                                        None => f.ms[idx],
                                    }
                                } else {
                                    0.0
                                },
                                if SKY {
                                    f.a * match f.coarse {
                                        Some(c) => c.value(0, i, j, k),
                                        None => f.sky[idx],
                                    }
                                } else {
                                    0.0
                                },
                                f.st * f.rho[idx],
                            );
                            s += 1;
                        }
                    }
                }
                if l == 2 {
                    let [dx, dy, dz] = f.dir;
                    let mut s = 0;
                    for &k in &ix.zs {
                        for &j in &ix.ys {
                            let row = k * plane + j * d.nx;
                            for &i in &xs {
                                let idx = row + i;
                                let v = |c: usize, ch: &[f32]| match f.coarse {
                                    Some(cs) => cs.value(c, i, j, k),
                                    None => ch[idx],
                                };
                                block[2 * s + 1] =
                                    Vec4::new(f.a * v(1, dx), f.a * v(2, dy), f.a * v(3, dz), 0.0);
                                s += 1;
                            }
                        }
                    }
                }
                half::encode(&block, out);
                sun_max
            })
            .reduce(|| 1.0, f32::max)
    }

    /// Test switch: the portable half conversions, as on a CPU without F16C.
    pub(crate) static NO_F16C: AtomicBool = AtomicBool::new(false);

    /// Test switch: no empty-space skipping (every lattice sample is visited).
    pub(crate) static NO_SKIP: AtomicBool = AtomicBool::new(false);

    /// A random sparse volume on `dims`: a few boxes of random density (so occupancy differs by
    /// seed) and random light in every voxel, sun up to `sun_gain`, optionally a directional sky.
    pub(crate) fn random_volume(
        seed: u64,
        dims: [usize; 3],
        sun_gain: f32,
        dir: bool,
    ) -> (VolumeScene, LightVolume) {
        let d = Dims::new(dims[0], dims[1], dims[2], 4.0).unwrap();
        let bbox = Bbox::new(Vec3::new(-1.0, 0.0, 0.5), Vec3::new(2.0, 1.5, 2.0)).unwrap();
        let mut g = DensityGrid::zeros(d, bbox).unwrap();
        let mut r = SplitMix64::stream(seed, 0x11, 0, 0);
        let mut below = |n: usize| (r.next_u64() % n as u64) as usize;
        let nboxes = 1 + below(4);
        for _ in 0..nboxes {
            let lo = [below(d.nx), below(d.ny), below(d.nz)];
            let ext = [1 + below(6), 1 + below(6), 1 + below(6)];
            for k in lo[2]..(lo[2] + ext[2]).min(d.nz) {
                for j in lo[1]..(lo[1] + ext[1]).min(d.ny) {
                    for i in lo[0]..(lo[0] + ext[0]).min(d.nx) {
                        g.data[d.index(i, j, k)] = 0.05 + below(1000) as f32 / 1000.0;
                    }
                }
            }
        }
        let mut r = SplitMix64::stream(seed, 0x12, 0, 0);
        let mut ch = |scale: f32| (0..d.cells()).map(|_| scale * r.next_f32()).collect::<Vec<f32>>();
        let sun = ch(sun_gain);
        let (ms, sky) = (ch(0.3), ch(1.0));
        let mut light = LightVolume::new(d, bbox, sun, ms, sky);
        if dir {
            light.sky_dir = [ch(0.2), ch(0.2), ch(0.2)];
        }
        let occupancy = Arc::new(Occupancy::build(&g, 4));
        let scene = VolumeScene {
            density: Arc::new(g),
            occupancy,
            medium: Medium::new(20.0, 0.9).unwrap(),
            phase: Arc::new(BenchHg(0.5)),
            sun: Sun::new(Vec3::new(0.2, 0.1, 1.0), 1.0).unwrap(),
            sky: Sky::new(0.3).unwrap(),
        };
        (scene, light)
    }

    pub(crate) fn lit(seed: u64, dims: [usize; 3], sun_gain: f32, dir: bool) -> LitVolume {
        let (s, l) = random_volume(seed, dims, sun_gain, dir);
        LitVolume::build(&s, &l).unwrap()
    }

    /// Random cell-coordinate points covering the box, its outer half cells and a margin.
    fn points(v: &LitVolume, seed: u64, n: usize) -> Vec<Vec3> {
        let mut r = SplitMix64::stream(seed, 0x13, 0, 0);
        let e = Vec3::from(v.edge) + Vec3::splat(0.5);
        (0..n)
            .map(|_| Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * (e + 2.0) - Vec3::splat(1.5))
            .collect()
    }

    /// The original bin pass: every bin, testing its 8 bricks in the table.
    fn bins_by_table(v: &LitVolume) -> Vec<Bbox> {
        let nb = v.nb;
        let bins = [nb[0].div_ceil(2), nb[1].div_ceil(2), nb[2].div_ceil(2)];
        let n = [v.dims.nx, v.dims.ny, v.dims.nz];
        let mut out = Vec::new();
        for ck in 0..bins[2] {
            for cj in 0..bins[1] {
                for ci in 0..bins[0] {
                    let any = (0..8).any(|q| {
                        let (i, j, k) = (2 * ci + (q & 1), 2 * cj + ((q >> 1) & 1), 2 * ck + (q >> 2));
                        i < nb[0] && j < nb[1] && k < nb[2] && v.table[(k * nb[1] + j) * nb[0] + i] != EMPTY
                    });
                    if any {
                        let (mut lo, mut hi) = (Vec3::ZERO, Vec3::ZERO);
                        for (ax, c) in [ci, cj, ck].into_iter().enumerate() {
                            (lo[ax], hi[ax]) = LitVolume::cell_range(c, 2 * BRICK, n[ax]);
                        }
                        out.push(Bbox { min: v.to_world(lo), max: v.to_world(hi) });
                    }
                }
            }
        }
        out
    }

    fn check_structure(v: &LitVolume) {
        assert_eq!(v.bins, bins_by_table(v));
        let occ = v.bins.iter().copied().reduce(|u, b| Bbox { min: u.min.min(b.min), max: u.max.max(b.max) });
        assert_eq!(v.occupied, occ);
        assert!(v.bricks.windows(2).all(|w| w[0] < w[1]));
        for (q, &id) in v.bricks.iter().enumerate() {
            assert_eq!(v.table[id as usize], q as u32);
        }
        assert_eq!(v.table.iter().filter(|&&t| t != EMPTY).count(), v.bricks.len());
        assert_eq!(v.pool.len(), v.bricks.len() * BRICK_SAMPLES * v.lanes);
    }

    /// The pool as (light samples, directional-sky samples), the latter empty without it.
    fn split(v: &LitVolume) -> (Vec<Vec4>, Vec<Vec4>) {
        let (l, p) = (v.lanes, v.pool());
        (
            p.iter().step_by(l).copied().collect(),
            p.iter().skip(1).step_by(2).take_while(|_| l == 2).copied().collect(),
        )
    }

    /// Sampling the blend is the lerp of the samples of a and b: σ_t and the light channels
    /// directly, τ_sun after the shift onto the common sun scale. A side whose brick is empty
    /// has σ_t = 0 there and the light of the other side. Tolerance: one half-precision rounding
    /// of the inputs' magnitudes (trilinear weights and the lerp commute exactly in real
    /// arithmetic).
    /// Returns how many points fell in bricks of both sides, of a only and of b only.
    fn check_blend(a: &LitVolume, b: &LitVolume, alpha: f32, out: &LitVolume, pts: &[Vec3]) -> [usize; 3] {
        let mut seen = [0; 3];
        let (wa, wb) = (1.0 - alpha, alpha);
        assert_eq!(out.sun_scale, a.sun_scale.max(b.sun_scale));
        let (sa, sb) = ((out.sun_scale / a.sun_scale).ln(), (out.sun_scale / b.sun_scale).ln());
        let get = |v: &LitVolume, c: Vec3| v.sample_or_skip(Vec3A::from(c), Vec3A::ZERO).ok();
        for &c in pts {
            let (x, y, o) = (get(a, c), get(b, c), get(out, c));
            let want = match (x, y) {
                (None, None) => {
                    assert!(o.is_none(), "{c}: neither side occupied, blend is");
                    continue;
                }
                (Some(x), Some(y)) => (
                    seen[0] += 1,
                    (x.v + Vec4::X * sa) * wa + (y.v + Vec4::X * sb) * wb,
                    x.dir * wa + y.dir * wb,
                    (x.v.abs() + Vec4::X * sa) * wa + (y.v.abs() + Vec4::X * sb) * wb,
                    x.dir.abs() * wa + y.dir.abs() * wb,
                ),
                (Some(x), None) => {
                    let v = (x.v + Vec4::X * sa) * Vec4::new(1.0, 1.0, 1.0, wa);
                    ((seen[1] += 1), v, x.dir, v.abs() + Vec4::X * sa, x.dir.abs())
                }
                (None, Some(y)) => {
                    let v = (y.v + Vec4::X * sb) * Vec4::new(1.0, 1.0, 1.0, wb);
                    ((seen[2] += 1), v, y.dir, v.abs() + Vec4::X * sb, y.dir.abs())
                }
            };
            let o = o.unwrap_or_else(|| panic!("{c}: a side is occupied, the blend is not"));
            let ((), v, dir, mag, dmag) = want;
            // One rounding to half per stored value (2^-11 of its magnitude, or half the
            // subnormal spacing 2^-25; σ_t is stored as σ_t·h and read back times 1/h).
            let floor = Vec4::new(1.0, 1.0, 1.0, out.inv_h) * 2f32.powi(-25);
            let tol = mag * (2f32.powi(-11) + 4e-6) + floor;
            assert!(((o.v - v).abs().cmple(tol)).all(), "{c} alpha {alpha}: {:?} vs {v:?}", o.v);
            let dtol = dmag * (2f32.powi(-11) + 4e-6) + Vec4::splat(2f32.powi(-25));
            assert!(((o.dir - dir).abs().cmple(dtol)).all(), "{c}: {:?} vs {dir:?}", o.dir);
        }
        seen
    }

    /// The obvious build: every brick, every clamped apron voxel tested; sun_max over the
    /// stored samples; τ with libm's ln. Returns (brick list, pool, pool_dir, sun_max).
    fn naive_build(s: &VolumeScene, l: &LightVolume) -> (Vec<u32>, Vec<Vec4>, Vec<Vec4>, f32) {
        let d = s.density.dims;
        let nb = [d.nx.div_ceil(4), d.ny.div_ceil(4), d.nz.div_ceil(4)];
        let at = |b: usize, q: usize| {
            let (bi, bj, bk) = (b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1]));
            let (lx, ly, lz) = (q % 5, (q / 5) % 5, q / 25);
            d.index((4 * bi + lx).min(d.nx - 1), (4 * bj + ly).min(d.ny - 1), (4 * bk + lz).min(d.nz - 1))
        };
        let bricks: Vec<u32> = (0..nb[0] * nb[1] * nb[2])
            .filter(|&b| (0..125).any(|q| s.density.data[at(b, q)] > 0.0))
            .map(|b| b as u32)
            .collect();
        let mut sun_max = 1.0f32;
        for &b in &bricks {
            for q in 0..125 {
                let x = l.sun[at(b as usize, q)];
                if x.is_finite() {
                    sun_max = sun_max.max(x);
                }
            }
        }
        let a = s.medium.albedo;
        let h = s.density.bbox.cell_size(d).min_element();
        let chan = |v: &Vec<f32>, i: usize| if v.is_empty() { 0.0 } else { v[i] };
        let mut pool = Vec::new();
        let mut dir = Vec::new();
        for &b in &bricks {
            for q in 0..125 {
                let i = at(b as usize, q);
                let sun = if l.sun[i].is_finite() { l.sun[i] } else { 0.0 };
                let tau = (sun_max.ln() - sun.max(1e-30).ln()).max(0.0);
                pool.push(Vec4::new(
                    tau,
                    a * chan(&l.ms, i),
                    a * chan(&l.sky, i),
                    s.medium.sigma_t * h * s.density.data[i],
                ));
                if !l.sky_dir[0].is_empty() {
                    dir.push(Vec4::new(a * l.sky_dir[0][i], a * l.sky_dir[1][i], a * l.sky_dir[2][i], 0.0));
                }
            }
        }
        (bricks, pool, dir, sun_max)
    }

    /// [`needed_bricks`] against the per-brick scan it replaced (every brick's apron rows by
    /// [`Apron`], the largest value above 0): odd and one-cell grids, sparse random voxels
    /// (negative, −0, NaN and subnormal values among them), with and without majorants (some
    /// zero where voxels are not, as a stale majorant would be, and some NaN).
    #[test]
    fn needed_bricks_match_the_per_brick_scan() {
        let slice_max = |v: &[f32]| v.iter().fold(0.0f32, |a, &b| if b > a { b } else { a });
        let mut r = SplitMix64::stream(5, 0x41, 0, 0);
        let special = [-1.0, -0.0, f32::NAN, 1e-40, 0.5, 0.0];
        for case in 0..60 {
            let dims = [1, 1, 1].map(|_| 1 + (r.next_u64() % 13) as usize);
            let d = Dims::new(dims[0], dims[1], dims[2], 1.0).unwrap();
            let nb = [d.nx.div_ceil(BRICK), d.ny.div_ceil(BRICK), d.nz.div_ceil(BRICK)];
            let n = nb[0] * nb[1] * nb[2];
            let data: Vec<f32> = (0..d.cells())
                .map(|_| if r.next_f32() < 0.03 { special[(r.next_u64() % 6) as usize] } else { 0.0 })
                .collect();
            let maj: Vec<f32> = (0..n).map(|_| special[(r.next_u64() % 6) as usize].abs()).collect();
            for m in [None, Some(&maj[..])] {
                let want: Vec<u32> = (0..n as u32)
                    .filter(|&b| {
                        m.is_none_or(|m| m[b as usize] > 0.0) && {
                            let ix = Apron::new(b as usize, nb, d);
                            let any = ix.rows().any(|row| slice_max(&data[row + ix.x0..row + ix.x1]) > 0.0);
                            any
                        }
                    })
                    .collect();
                let mut got = vec![7];
                needed_bricks(&data, d, nb, m, &mut got);
                assert_eq!(got, want, "case {case}, {d}, majorants {}", m.is_some());
            }
        }
    }

    #[test]
    fn ln_pos_matches_libm() {
        let mut r = SplitMix64::stream(77, 0, 0, 0);
        for n in 0..200_000 {
            // Log-uniform over the whole range the build feeds it, [1e-30, 1e30], plus exact powers.
            let x = if n < 121 { 2f32.powi(n - 60) } else { 10f32.powf(60.0 * r.next_f32() - 30.0) };
            let (got, want) = (ln_pos(x), (x as f64).ln());
            assert!((got as f64 - want).abs() <= 2e-7 * want.abs().max(1.0), "ln {x}: {got} vs {want}");
        }
        assert_eq!(ln_pos(1.0), 0.0);
    }

    /// Pool contents as bits (−0 ≠ +0).
    fn pool_bits(v: &LitVolume) -> Vec<[u16; 4]> {
        v.pool.iter().map(|h| h.0).collect()
    }

    /// A light model's volume on `scene` with the fine sky deferred (the coarse sky kept), and
    /// the same volume materialised.
    fn coarse_light(scene: &VolumeScene, model: &str, directional: bool) -> (LightVolume, LightVolume) {
        coarse_light_at(scene, model, directional, ("1", "2"))
    }

    /// [`coarse_light`] with the model's `res` and `sky_res`: with `res` 2 the whole light is
    /// held coarse (sun and ms too; the sky on the coarse light's grid, or on its own 2×
    /// coarser grid with `sky_res` 2), unless an axis has one cell.
    fn coarse_light_at(
        scene: &VolumeScene,
        model: &str,
        directional: bool,
        (res, sky_res): (&str, &str),
    ) -> (LightVolume, LightVolume) {
        use nimbus_core::{Catalog, Params, PluginKind, Value};
        let entries = Catalog::new(PluginKind::LightModel, nimbus_illumination::light::light_entries());
        let mut p = Params::new()
            .with("res", Value::Text(res.into()))
            .with("sky_res", Value::Text(sky_res.into()))
            .with("sky_directional", Value::Bool(directional));
        if model == "mfs" && !directional {
            // A strong forward gain: sun above 1 (the fill's sun_max paths).
            p = p.with("gamma", Value::Float(12.0));
        }
        let m = entries.create(model, &p).unwrap();
        let d = &scene.density;
        let mut v = LightVolume::new(d.dims, d.bbox, vec![], vec![], vec![]);
        v.defer_fine_sky(true);
        m.compute_into(scene, &mut v, None).unwrap();
        let thin = d.dims.nx < 2 || d.dims.ny < 2 || d.dims.nz < 2;
        if res == "2" && !thin {
            assert!(v.coarse_sun().is_some() && v.sun.is_empty(), "{model} at {}", d.dims);
        } else if sky_res == "2" {
            assert!(v.coarse_sky.is_active() && v.sky.is_empty());
        }
        let mut f = v.clone();
        f.materialise().unwrap();
        assert!(f.coarse_sun().is_none() && !f.coarse_sky.is_active() && f.sun.len() == d.dims.cells());
        (v, f)
    }

    /// A lit volume packed from a light holding its sky coarse equals the one packed from the
    /// materialised fine channels, bit for bit: built and rebuilt (into buffers of another
    /// scene), plain and streamed stores, the brick-at-a-time filler, 1–3 threads; grids not
    /// divisible by 4 or 2, one-cell axes, occupancy bricks of 2, 4 and 8, sparse and dense
    /// cloud, with and without the directional sky, `mfs`, `single` and `escape`, and the blob
    /// scene.
    #[test]
    fn coarse_sky_rebuild_matches_the_materialised_sky_bit_for_bit() {
        let mut r = SplitMix64::stream(77, 0, 0, 0);
        let mut scenes = Vec::new();
        for seed in 0..14u64 {
            let mut below = |n: usize| (r.next_u64() % n as u64) as usize;
            let dims = match seed {
                0 => [1, 1, 13],
                1 => [9, 1, 7],
                2 => [1, 17, 6],
                // Wider than a run of the fill (`fill::RUN` bricks).
                4 => [263, 1 + below(11), 1 + below(9)],
                _ => [1 + below(70), 1 + below(23), 1 + below(21)],
            };
            let (mut scene, _) = random_volume(seed + 300, dims, 1.0, false);
            let brick = [4, 2, 8][seed as usize % 3];
            let mut g = (*scene.density).clone();
            if seed % 2 == 0 {
                let mut q = SplitMix64::stream(seed, 0x31, 0, 0);
                for v in g.data.iter_mut() {
                    if q.next_f32() < 0.6 {
                        *v = q.next_f32();
                    }
                }
            }
            scene.occupancy = Arc::new(Occupancy::build(&g, brick));
            scene.density = Arc::new(g);
            scenes.push(scene);
        }
        scenes.push(
            nimbus_illumination::light::bench::blob_scene(37, 4, 0.2, 3, Vec3::new(0.3, -0.2, 0.9)).unwrap(),
        );
        let other = LitVolume::build(&scenes[5], &coarse_light(&scenes[5], "mfs", true).1).unwrap();
        // The sky coarse alone; the whole light coarse, its sky on its own grid or 2× coarser.
        let configs = [("1", "2"), ("2", "1"), ("2", "2")];
        for ((si, scene), res) in scenes.iter().enumerate().flat_map(|s| configs.map(|c| (s, c))) {
            let (model, dir) = [("mfs", true), ("mfs", false), ("single", true), ("escape", true)][si % 4];
            let (coarse, fine) = coarse_light_at(scene, model, dir, res);
            let what = format!(
                "scene {si} ({}), {model}, directional {dir}, res/sky_res {res:?}",
                scene.density.dims
            );
            let want = LitVolume::build(scene, &fine).unwrap();
            assert_eq!(want.has_sky_dir(), dir, "{what}");
            let built = LitVolume::build(scene, &coarse).unwrap();
            assert_eq!(pool_bits(&built), pool_bits(&want), "{what}: build");
            assert_eq!((&built.bricks, built.lanes), (&want.bricks, want.lanes), "{what}");
            for threads in [1, 2, 3] {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                for how in
                    [Filler::Runs { nt: Some(false) }, Filler::Runs { nt: Some(true) }, Filler::Brickwise]
                {
                    // Twice: the second rebuild of a light with sun above 1 finds sun_max first.
                    let mut v = other.clone();
                    for pass in 0..2 {
                        pool.install(|| v.rebuild_by(scene, &coarse, how)).unwrap();
                        assert_eq!(
                            pool_bits(&v),
                            pool_bits(&want),
                            "{what}: {how:?}, {threads} threads, {pass}"
                        );
                        assert_eq!(v.sun_scale, want.sun_scale, "{what}");
                    }
                }
                // The portable conversions (the runs packed through the f32 row).
                let mut v = other.clone();
                NO_F16C.store(true, std::sync::atomic::Ordering::Relaxed);
                let rebuilt = pool.install(|| v.rebuild_by(scene, &coarse, Filler::Runs { nt: Some(false) }));
                NO_F16C.store(false, std::sync::atomic::Ordering::Relaxed);
                rebuilt.unwrap();
                assert_eq!(pool_bits(&v), pool_bits(&want), "{what}: portable, {threads} threads");
            }
            // A coarse field that does not fit the grid is refused.
            let mut bad = coarse.clone();
            bad.dims = Dims::new(bad.dims.nx + 1, bad.dims.ny, bad.dims.nz, 4.0).unwrap();
            let mut s2 = scene.clone();
            let mut g = (*s2.density).clone();
            g.dims = bad.dims;
            g.data = vec![0.5; bad.dims.cells()];
            s2.occupancy = Arc::new(Occupancy::build(&g, 4));
            s2.density = Arc::new(g);
            bad.sun = vec![1.0; bad.dims.cells()];
            assert!(LitVolume::build(&s2, &bad).is_err(), "{what}: a misfit coarse sky");
        }
    }

    /// The run filler (streamed and plain stores) gives the brick-at-a-time filler's pool bit for
    /// bit: grid sizes not divisible by 4, sparse and dense occupancy (runs longer than one
    /// batch), with and without ms/sky/sky_dir, sun above 1 and non-finite or tiny sun.
    #[test]
    fn run_filler_matches_the_brickwise_filler_bit_for_bit() {
        let mut r = SplitMix64::stream(91, 0, 0, 0);
        let mut gains = 0;
        for seed in 0..24u64 {
            let mut below = |n: usize| (r.next_u64() % n as u64) as usize;
            // Every third grid wider than a run (`fill::RUN` bricks), so runs are also cut short.
            let dims =
                [if seed % 3 == 0 { 257 + below(43) } else { 1 + below(90) }, 1 + below(23), 1 + below(21)];
            let gain = [1.0, 0.5, 3.0, 1e6][seed as usize % 4];
            let (mut scene, mut light) = random_volume(seed + 900, dims, gain, seed % 3 != 1);
            if seed % 2 == 0 {
                // Dense: most cells occupied, so runs span whole brick rows.
                let mut g = (*scene.density).clone();
                let mut q = SplitMix64::stream(seed, 0x21, 0, 0);
                for v in g.data.iter_mut() {
                    if q.next_f32() < 0.7 {
                        *v = q.next_f32();
                    }
                }
                scene.occupancy = Arc::new(Occupancy::build(&g, 4));
                scene.density = Arc::new(g);
            }
            if seed % 5 == 1 {
                light.ms.clear();
            }
            if seed % 7 == 2 {
                light.sky.clear();
            }
            let n = light.sun.len();
            for (t, bad) in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -1.0, 1e-38, 1e-45, f32::MAX]
                .into_iter()
                .enumerate()
            {
                if (seed as usize + t).is_multiple_of(3) {
                    light.sun[(seed as usize * 131 + t * 977) % n] = bad;
                }
            }
            let reference = {
                let mut v = LitVolume::build(&scene, &light).unwrap();
                v.rebuild_by(&scene, &light, Filler::Brickwise).unwrap();
                v
            };
            // Built fresh (any offset applied after the fill), then rebuilt (with sun above 1,
            // sun_max found first and the offset applied in the fill), plain and streamed.
            let fresh = LitVolume::build(&scene, &light).unwrap();
            assert_eq!(pool_bits(&fresh), pool_bits(&reference), "seed {seed} dims {dims:?} fresh");
            assert_eq!(fresh.sun_gain, reference.sun_scale > scene.medium.albedo);
            gains += fresh.sun_gain as usize;
            // With F16C the runs pack straight to half precision (`pack_h4`); without it (the
            // portable conversions) through the f32 row.
            for (nt, portable) in [(false, false), (true, false), (false, true)] {
                let mut v = fresh.clone();
                NO_F16C.store(portable, std::sync::atomic::Ordering::Relaxed);
                let rebuilt = v.rebuild_by(&scene, &light, Filler::Runs { nt: Some(nt) });
                NO_F16C.store(false, std::sync::atomic::Ordering::Relaxed);
                rebuilt.unwrap();
                let what = format!("seed {seed} dims {dims:?} nt {nt} portable {portable}");
                assert_eq!(pool_bits(&v), pool_bits(&reference), "{what}");
                assert_eq!(v.sun_scale.to_bits(), reference.sun_scale.to_bits(), "seed {seed}");
                assert_eq!(
                    (&v.bricks, &v.table, v.lanes),
                    (&reference.bricks, &reference.table, reference.lanes)
                );
            }
        }
        assert!(gains >= 6, "only {gains} scenes with sun above 1");
    }

    /// Rebuild and blend give the same pools on 1, 2 and 3 threads (the runs are independent,
    /// the sun maximum is exact in any order).
    #[test]
    fn rebuild_and_blend_do_not_depend_on_the_thread_count() {
        let dims = [83, 19, 14];
        let (s0, l0) = random_volume(77, dims, 3.0, true);
        let (s1, l1) = random_volume(78, dims, 1.0, true);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let a = LitVolume::build(&s0, &l0).unwrap();
                // Rebuilt from another volume's buffers, then again (sun above 1: sun-first path).
                let mut b = LitVolume::build(&s1, &l1).unwrap();
                b.rebuild(&s0, &l0).unwrap();
                assert!(b.sun_gain);
                b.rebuild(&s0, &l0).unwrap();
                let mut c = LitVolume::build(&s1, &l1).unwrap();
                LitVolume::blend_into_by(&a, &c.clone(), 0.3, &mut c, Some(true)).unwrap();
                (pool_bits(&a), pool_bits(&b), pool_bits(&c))
            })
        };
        let one = run(1);
        assert_eq!(one.0, one.1, "a rebuild from another volume differs from a build");
        for threads in [2, 3] {
            assert!(run(threads) == one, "{threads} threads");
        }
    }

    #[test]
    fn build_matches_the_naive_build() {
        for seed in 0..16 {
            let dims = [3 + seed as usize * 5 % 23, 4 + seed as usize * 3 % 17, 1 + seed as usize * 7 % 19];
            let gain = if seed % 3 == 0 { 3.0 } else { 1.0 };
            let (mut scene, mut light) = random_volume(seed + 40, dims, gain, seed % 2 == 1);
            if seed % 4 == 2 {
                light.ms.clear();
            }
            if seed % 5 == 3 {
                light.sky.clear();
            }
            if seed % 7 == 1 {
                let n = light.sun.len();
                light.sun[seed as usize % n] = f32::NAN;
                light.sun[(seed as usize * 13) % n] = f32::INFINITY;
                light.sun[(seed as usize * 31) % n] = 0.0;
            }
            let (bricks, pool, dir, sun_max) = naive_build(&scene, &light);
            let got = LitVolume::build(&scene, &light).unwrap();
            // The occupancy prefilter must not change anything: without it (a brick size the
            // build cannot use) every brick is tested exactly.
            scene.occupancy = Arc::new(Occupancy::build(&scene.density, 2));
            let unfiltered = LitVolume::build(&scene, &light).unwrap();
            for v in [&got, &unfiltered] {
                assert_eq!(v.bricks, bricks, "seed {seed}");
                assert_eq!(v.sun_scale, scene.medium.albedo * sun_max);
                let (vpool, vdir) = split(v);
                // Rounded to half as the pool is.
                let round = |v: &Vec4| half::decode4(half::encode4(*v));
                assert_eq!(vdir, dir.iter().map(round).collect::<Vec<_>>());
                assert_eq!(vpool.len(), pool.len());
                for (x, y) in vpool.iter().zip(&pool) {
                    // ms, sky, σ_t·h exactly; τ to the fast ln's rounding (2e-7 of ln's
                    // magnitude) and one half-precision rounding (2^-11 of τ).
                    let r = round(y);
                    assert_eq!((x.y, x.z, x.w), (r.y, r.z, r.w));
                    let tol = 2e-7 * (y.x + sun_max.ln()).max(1.0) + 1e-6 + y.x * 2f32.powi(-11);
                    assert!((x.x - y.x).abs() <= tol, "{x} vs {y}");
                }
                check_structure(v);
            }
            assert!(
                !bricks.is_empty() || dims.iter().product::<usize>() < 30,
                "seed {seed}: nothing occupied"
            );
        }
    }

    #[test]
    fn rebuild_reuses_buffers_and_matches_build() {
        let vols: Vec<_> =
            (0..5).map(|s| random_volume(300 + s, [26, 22, 18], 1.0 + s as f32, s % 2 == 0)).collect();
        let mut lit = LitVolume::build(&vols[0].0, &vols[0].1).unwrap();
        lit.pool.reserve(60_000);
        let ptr = lit.pool.as_ptr();
        for (s, l) in vols.iter().chain(vols.iter().rev()) {
            lit.rebuild(s, l).unwrap();
            let fresh = LitVolume::build(s, l).unwrap();
            assert_eq!(
                (&lit.pool, lit.lanes, &lit.table, &lit.bins),
                (&fresh.pool, fresh.lanes, &fresh.table, &fresh.bins)
            );
            assert_eq!((lit.sun_scale, lit.occupied), (fresh.sun_scale, fresh.occupied));
            assert_eq!(lit.pool.as_ptr(), ptr);
        }
    }

    #[test]
    fn bins_from_the_brick_list_match_the_table_scan() {
        for seed in 0..20 {
            let dims = [5 + seed as usize % 7 * 3, 9 + seed as usize % 5, 4 + seed as usize % 13];
            check_structure(&lit(seed, dims, 1.0, seed % 2 == 0));
        }
    }

    #[test]
    fn blend_endpoints_reproduce_each_side() {
        let dims = [21, 14, 17];
        let mut r = SplitMix64::stream(3, 0, 0, 0);
        let mut total = [0; 3];
        for seed in 0..12 {
            // Sun gains above 1 on one side only: that side's scale becomes the common one.
            let (ga, gb) = if seed % 2 == 0 { (2.5, 1.0) } else { (1.0, 1.0) };
            let (a, b) = (lit(seed, dims, ga, seed % 3 != 0), lit(seed + 100, dims, gb, seed % 3 == 1));
            assert!(a.sun_scale >= b.sun_scale);
            let pts = points(&a, seed, 4000);
            let mut out = LitVolume::blend(&a, &b, 0.0).unwrap();
            check_structure(&out);
            // α = 0 with a's sun scale the common one: a's samples bit for bit wherever a has
            // a brick, σ_t = 0 (b's light) where only b has one.
            for &c in &pts {
                let c = Vec3A::from(c);
                match (a.sample_or_skip(c, Vec3A::ZERO), out.sample_or_skip(c, Vec3A::ZERO)) {
                    (Ok(x), Ok(o)) if a.has_sky_dir() || !out.has_sky_dir() => assert_eq!(x, o, "{c}"),
                    (Ok(x), Ok(o)) => assert_eq!((x.v, Vec4::ZERO), (o.v, o.dir), "{c}"),
                    (Err(_), Ok(o)) => assert_eq!(o.v.w, 0.0, "{c}"),
                    (Ok(_), Err(_)) => panic!("{c}: a is occupied, the blend is not"),
                    (Err(_), Err(_)) => {}
                }
            }
            check_blend(&a, &b, 0.0, &out, &pts);
            // α = 1 reproduces b: exactly in σ_t and the light, τ_sun shifted by ln(a/b) so that
            // sun_scale·e^{−τ} agrees to rounding (of the shifted τ to half precision).
            LitVolume::blend_into(&a, &b, 1.0, &mut out).unwrap();
            check_blend(&a, &b, 1.0, &out, &pts);
            let shift = (a.sun_scale / b.sun_scale).ln();
            for &c in &pts {
                let c = Vec3A::from(c);
                if let (Ok(y), Ok(o)) = (b.sample_or_skip(c, Vec3A::ZERO), out.sample_or_skip(c, Vec3A::ZERO))
                {
                    assert_eq!((y.v.y, y.v.z, y.v.w), (o.v.y, o.v.z, o.v.w), "{c}");
                    if b.has_sky_dir() {
                        assert_eq!(y.dir, o.dir, "{c}");
                    }
                    let (sy, so) = (b.sun_scale * exp_neg(y.v.x), out.sun_scale * exp_neg(o.v.x));
                    // The shifted τ is rounded to half once: 2^-11 of τ in the exponent.
                    let tol = (2e-4 + o.v.x * 2f32.powi(-11)) * sy.max(1e-6);
                    assert!((sy - so).abs() <= tol, "{c}: {sy} vs {so}");
                    if shift == 0.0 {
                        assert_eq!(y.v.x, o.v.x);
                    }
                }
            }
            let alpha = r.next_f32();
            LitVolume::blend_into(&a, &b, alpha, &mut out).unwrap();
            let seen = check_blend(&a, &b, alpha, &out, &pts);
            for c in 0..3 {
                total[c] += seen[c];
            }
            check_structure(&out);
        }
        // Every case met: bricks in both, in a only, in b only.
        assert!(total.iter().all(|&n| n > 100), "{total:?}");
    }

    #[test]
    fn blend_into_reuses_its_buffers_across_changing_occupancy() {
        let dims = [30, 26, 19];
        let vols: Vec<LitVolume> =
            (0..6).map(|s| lit(200 + s, dims, 1.0 + (s % 3) as f32, s % 2 == 0)).collect();
        let mut out = LitVolume::blend(&vols[0], &vols[1], 0.5).unwrap();
        // Room for any union of two of them.
        let most = vols.iter().map(|v| v.pool.len()).sum::<usize>();
        out.pool.reserve(2 * most);
        out.bricks.reserve(most);
        out.src.reserve(most);
        out.bins.reserve(most);
        let ptrs = |o: &LitVolume| (o.pool.as_ptr(), o.bricks.as_ptr(), o.table.as_ptr());
        let before = ptrs(&out);
        let mut r = SplitMix64::stream(9, 0, 0, 0);
        for step in 0..12 {
            let (i, j) = (step % 6, (step * 5 + 1) % 6);
            let alpha = r.next_f32();
            LitVolume::blend_into(&vols[i], &vols[j], alpha, &mut out).unwrap();
            // The same as blending into a fresh volume, bit for bit.
            let fresh = LitVolume::blend(&vols[i], &vols[j], alpha).unwrap();
            assert_eq!(out.pool, fresh.pool);
            assert_eq!(out.lanes, fresh.lanes);
            assert_eq!(
                (&out.table, &out.bricks, &out.bins, out.occupied),
                (&fresh.table, &fresh.bricks, &fresh.bins, fresh.occupied)
            );
            assert_eq!(out.sun_scale, fresh.sun_scale);
            check_structure(&out);
            check_blend(&vols[i], &vols[j], alpha, &out, &points(&out, step as u64, 1500));
            assert_eq!(ptrs(&out), before, "step {step}: blend_into reallocated");
        }
    }

    /// The streamed blend writes the plain-store blend's pool bit for bit, and so does the blend
    /// with the portable half conversions (both sides, one side only, mixed lanes, sun scales
    /// above 1, α at 0, 1 and between).
    #[test]
    fn streamed_blend_matches_the_plain_blend_bit_for_bit() {
        let mut r = SplitMix64::stream(17, 0, 0, 0);
        for seed in 0..10u64 {
            let dims = [7 + seed as usize * 9 % 40, 5 + seed as usize * 5 % 17, 3 + seed as usize * 3 % 14];
            let a = lit(seed + 500, dims, [1.0, 2.0][seed as usize % 2], seed % 3 != 0);
            let b = lit(seed + 600, dims, [1.0, 4.0, 1.0][seed as usize % 3], seed % 4 != 1);
            for alpha in [0.0, 1.0, r.next_f32()] {
                let mut plain = a.clone();
                LitVolume::blend_into_by(&a, &b, alpha, &mut plain, Some(false)).unwrap();
                let mut streamed = b.clone();
                LitVolume::blend_into_by(&a, &b, alpha, &mut streamed, Some(true)).unwrap();
                assert_eq!(pool_bits(&streamed), pool_bits(&plain), "seed {seed} alpha {alpha}");
                // The portable conversions (no F16C) give the same bits.
                NO_F16C.store(true, std::sync::atomic::Ordering::Relaxed);
                let mut portable = b.clone();
                LitVolume::blend_into_by(&a, &b, alpha, &mut portable, Some(true)).unwrap();
                NO_F16C.store(false, std::sync::atomic::Ordering::Relaxed);
                assert_eq!(pool_bits(&portable), pool_bits(&plain), "seed {seed} alpha {alpha}: portable");
                assert_eq!((&streamed.bricks, &streamed.table), (&plain.bricks, &plain.table));
                assert_eq!(streamed.sun_scale.to_bits(), plain.sun_scale.to_bits());
                check_blend(&a, &b, alpha, &streamed, &points(&streamed, seed, 500));
            }
        }
    }

    #[test]
    fn blending_different_grids_or_a_bad_alpha_is_an_error() {
        let a = lit(1, [12, 12, 12], 1.0, false);
        let b = lit(2, [12, 12, 13], 1.0, false);
        let mut out = a.clone();
        let e = LitVolume::blend_into(&a, &b, 0.5, &mut out).unwrap_err();
        assert!(e.message.contains("different grids") && e.help.is_some(), "{e}");
        let mut c = lit(3, [12, 12, 12], 1.0, false);
        c.bbox.max.x += 0.5;
        assert!(LitVolume::blend_into(&a, &c, 0.5, &mut out).is_err());
        for alpha in [-0.1, 1.5, f32::NAN] {
            let e = LitVolume::blend_into(&a, &a, alpha, &mut out).unwrap_err();
            assert!(e.message.contains("blend factor") && e.help.is_some(), "{e}");
        }
        assert!(LitVolume::blend_into(&a, &lit(4, [12, 12, 12], 1.0, true), 0.25, &mut out).is_ok());
    }

    #[test]
    fn exp_neg_matches_libm() {
        let mut x = 0.0f32;
        while x < 90.0 {
            let e = (-x).exp();
            let a = exp_neg(x);
            if x < 80.0 {
                assert!((a - e).abs() <= (6e-5 + 1e-7 * x) * e + 1e-37, "x={x}: {a} vs {e}");
            } else {
                assert_eq!(a, 0.0);
            }
            x += 0.0137;
        }
        assert_eq!(exp_neg(0.0), 1.0);
        // Thin media: the segment opacity keeps its relative accuracy.
        for x in [1e-6f32, 1e-4, 1e-2] {
            let o = 1.0 - exp_neg(x);
            assert!((o as f64 - (-(x as f64)).exp_m1().abs()).abs() < 1e-3 * x as f64 + 1e-7, "{x}");
        }
        assert!(exp_neg(-1.0) == 1.0);
    }

    #[test]
    fn exp_neg4_is_exp_neg_per_lane_bit_for_bit() {
        let mut r = SplitMix64::stream(8, 0, 0, 0);
        let special = [0.0, -0.0, -1.0, 79.99999, 80.0, 1e30, f32::INFINITY, f32::NAN, 1e-40, 0.3465736];
        for n in 0..100_000 {
            let lane = |r: &mut SplitMix64| match r.next_u64() % 8 {
                0 => special[(r.next_u64() % special.len() as u64) as usize],
                1 => r.next_f32() * 1e-3,
                _ => r.next_f32() * 100.0 - 5.0,
            };
            let x = Vec4::new(lane(&mut r), lane(&mut r), lane(&mut r), lane(&mut r));
            let got = exp_neg4(x);
            for c in 0..4 {
                assert_eq!(got[c].to_bits(), exp_neg(x[c]).to_bits(), "case {n} lane {c}: exp_neg({})", x[c]);
            }
        }
    }

    #[test]
    fn size_pool_grows_amortised_into_fresh_allocations() {
        // 16 MiB: the huge-page advice is given (on Linux); small pools only reserve.
        for n in [1 << 20, 1000] {
            let mut v: Vec<Vec4> = vec![Vec4::ONE; 300];
            size_pool(&mut v, n);
            assert!(v.capacity() >= n && v.len() == n);
            assert!(v.iter().all(|x| *x == Vec4::ZERO), "a grown pool is fresh: the fill rewrites it");
            // A pool already large enough keeps its allocation and its first samples.
            v[0] = Vec4::ONE;
            let (p, c) = (v.as_ptr(), v.capacity());
            size_pool(&mut v, n / 2);
            assert_eq!((v.as_ptr(), v.capacity(), v.len(), v[0]), (p, c, n / 2, Vec4::ONE));
            // Growing by one sample at least doubles the room.
            size_pool(&mut v, c + 1);
            assert!(v.capacity() >= 2 * c && v.len() == c + 1);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn composite_quad_is_four_composites_bit_for_bit() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: composite_quad is not used, nothing to compare");
            return;
        }
        let mut r = SplitMix64::stream(9, 0, 0, 0);
        let special = [0.0, -0.0, 79.99999, 80.0, 1e30, f32::INFINITY, f32::NAN, 1e-40];
        let val = |r: &mut SplitMix64, scale: f32| match r.next_u64() % 8 {
            0 => special[(r.next_u64() % special.len() as u64) as usize],
            _ => r.next_f32() * scale,
        };
        for n in 0..20_000 {
            let mut acc: Vec<Vec4> =
                (0..6).map(|_| Vec4::new(r.next_f32(), r.next_f32(), r.next_f32(), r.next_f32())).collect();
            let mut dir: Vec<Vec4> = (0..6).map(|_| Vec4::splat(r.next_f32())).collect();
            let (mut acc1, mut dir1) = (acc.clone(), dir.clone());
            let s: [LitSample; 4] = std::array::from_fn(|_| LitSample {
                v: Vec4::new(val(&mut r, 40.0), val(&mut r, 1.0), val(&mut r, 1.0), val(&mut r, 200.0)),
                dir: Vec4::new(val(&mut r, 0.3), val(&mut r, 0.3), val(&mut r, 0.3), 0.0),
            });
            let ds: [f32; 4] = std::array::from_fn(|_| val(&mut r, 0.5));
            let p = [(n % 6), (n + 1) % 6, (n + 3) % 6, (n + 4) % 6];
            // SAFETY: AVX2 checked above.
            unsafe { composite_quad::<true>(&mut acc, &mut dir, p, &s, ds) };
            for i in 0..4 {
                composite_with::<true>(&mut acc1[p[i]], &mut dir1[p[i]], &s[i], ds[i]);
            }
            let bits = |v: &[Vec4]| v.iter().flat_map(|x| x.to_array().map(f32::to_bits)).collect::<Vec<_>>();
            assert_eq!(bits(&acc), bits(&acc1), "case {n}");
            assert_eq!(bits(&dir), bits(&dir1), "case {n}");
        }
    }
}
