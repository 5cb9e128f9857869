//! The lit volume every eye pass reads: per voxel (τ_sun, a·ms, a·sky, σ_t) packed as one `Vec4`
//! (plus (a·sky_dir, 0) as a second `Vec4` only when the light has a directional sky), stored
//! only for occupied 4³ bricks with a one-voxel apron (5³ samples per brick), so a trilinear
//! sample is eight aligned loads from one compact block with no bounds or clamp logic.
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

/// Brick edge in voxels of the compact pool.
pub const BRICK: usize = 4;
/// Samples per brick axis (brick plus the apron voxel on its + side).
const APRON: usize = BRICK + 1;
const BRICK_SAMPLES: usize = APRON * APRON * APRON;
const EMPTY: u32 = u32::MAX;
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
    pool: Vec<Vec4>,
    /// (a·sky_dir.xyz, 0) in the same layout as `pool`; empty when the light has no directional sky.
    pool_dir: Vec<Vec4>,
    /// a·sun_max: the factor of e^{−τ_sun} (see the module docs).
    pub sun_scale: f32,
    /// Highest cell coordinate before clamping (n − 1) and the box edge in cell coordinates (n − 0.5).
    cmax: Vec3A,
    edge: Vec3A,
    /// World boxes of occupied 8³ bins (2×2×2 bricks): the raster's primitives for binning.
    pub bins: Vec<Bbox>,
    /// World box of everything occupied, `None` when the volume is empty.
    pub occupied: Option<Bbox>,
}

impl LitVolume {
    /// Pack the scene's extinction and the light volume. The light volume must sit on the density
    /// grid (same dims and box); empty `ms`/`sky` mean zero.
    pub fn build(scene: &VolumeScene, light: &LightVolume) -> Result<LitVolume> {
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
        let has_dir = !sd[0].is_empty() || !sd[1].is_empty() || !sd[2].is_empty();
        for (name, v, optional) in [
            ("sun", &light.sun, false),
            ("ms", &light.ms, true),
            ("sky", &light.sky, true),
            ("sky_dir x", &sd[0], !has_dir),
            ("sky_dir y", &sd[1], !has_dir),
            ("sky_dir z", &sd[2], !has_dir),
        ] {
            if !(v.len() == n || (optional && v.is_empty())) {
                return Err(Error::new(format!(
                    "light volume channel '{name}' holds {} values, the grid has {n} cells",
                    v.len()
                ))
                .with_help(fix));
            }
        }
        let nb = [d.nx.div_ceil(BRICK), d.ny.div_ceil(BRICK), d.nz.div_ceil(BRICK)];
        let nbricks = nb[0] * nb[1] * nb[2];
        // A brick is needed when any voxel its samples touch (cells bB..=bB+B, clamped) is non-zero.
        let occ: Vec<bool> = (0..nbricks)
            .into_par_iter()
            .map(|b| {
                let (bi, bj, bk) = (b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1]));
                let r = |bb: usize, m: usize| (bb * BRICK)..(bb * BRICK + APRON).min(m);
                r(bk, d.nz).any(|k| r(bj, d.ny).any(|j| r(bi, d.nx).any(|i| g.data[d.index(i, j, k)] > 0.0)))
            })
            .collect();
        let mut table = vec![EMPTY; nbricks];
        let mut list = Vec::new();
        for (b, &o) in occ.iter().enumerate() {
            if o {
                table[b] = list.len() as u32;
                list.push(b);
            }
        }
        let per = if has_dir { 32 } else { 16 };
        check_memory((list.len() * BRICK_SAMPLES * per) as u64, "the lit volume's brick pool")?;
        let mut pool = vec![Vec4::ZERO; list.len() * BRICK_SAMPLES];
        let mut pool_dir = vec![Vec4::ZERO; if has_dir { list.len() * BRICK_SAMPLES } else { 0 }];
        let (st, a) = (scene.medium.sigma_t, scene.medium.albedo);
        let chan = |v: &Vec<f32>, idx: usize| if v.is_empty() { 0.0 } else { v[idx] };
        // Finite sun values only (a NaN would poison every pixel through the interpolation).
        let sun_max = light.sun.iter().copied().filter(|s| s.is_finite()).fold(1.0f32, f32::max);
        // τ = −ln max(sun, 1e-30) as the reference (finite: at most 69 + ln sun_max), offset by
        // ln sun_max so it is ≥ 0 for exp_neg.
        let ln_max = sun_max.ln();
        let tau = |s: f32| {
            let s = if s.is_finite() { s } else { 0.0 };
            (ln_max - s.max(1e-30).ln()).max(0.0)
        };
        let mut dir_blocks: Vec<&mut [Vec4]> = pool_dir.chunks_mut(BRICK_SAMPLES).collect();
        dir_blocks.resize_with(list.len(), || &mut []);
        pool.par_chunks_mut(BRICK_SAMPLES).zip(dir_blocks.into_par_iter()).zip(list.par_iter()).for_each(
            |((block, dblock), &b)| {
                let (bi, bj, bk) = (b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1]));
                let mut s = 0;
                for lk in 0..APRON {
                    let k = (bk * BRICK + lk).min(d.nz - 1);
                    for lj in 0..APRON {
                        let j = (bj * BRICK + lj).min(d.ny - 1);
                        for li in 0..APRON {
                            let i = (bi * BRICK + li).min(d.nx - 1);
                            let idx = d.index(i, j, k);
                            block[s] = Vec4::new(
                                tau(light.sun[idx]),
                                a * chan(&light.ms, idx),
                                a * chan(&light.sky, idx),
                                st * g.data[idx],
                            );
                            if has_dir {
                                dblock[s] = Vec4::new(a * sd[0][idx], a * sd[1][idx], a * sd[2][idx], 0.0);
                            }
                            s += 1;
                        }
                    }
                }
            },
        );
        let cell = g.bbox.cell_size(d);
        let nf = Vec3::new(d.nx as f32, d.ny as f32, d.nz as f32);
        let mut lit = LitVolume {
            dims: d,
            bbox: g.bbox,
            cell,
            inv_cell: cell.recip(),
            nb,
            table,
            pool,
            pool_dir,
            sun_scale: a * sun_max,
            cmax: Vec3A::from(nf - Vec3::ONE),
            edge: Vec3A::from(nf - Vec3::splat(0.5)),
            bins: Vec::new(),
            occupied: None,
        };
        lit.bins = lit.make_bins();
        lit.occupied =
            lit.bins.iter().copied().reduce(|u, b| Bbox { min: u.min.min(b.min), max: u.max.max(b.max) });
        Ok(lit)
    }

    /// Cell-coordinate interval `[lo, hi)` whose samples read brick (or bin) `b` of `size` voxels on an
    /// axis of `n` voxels; the outer half cells clamp into the first and last brick.
    fn cell_range(b: usize, size: usize, n: usize) -> (f32, f32) {
        let lo = if b == 0 { -0.5 } else { (b * size) as f32 };
        let hi = if (b + 1) * size >= n { n as f32 - 0.5 } else { ((b + 1) * size) as f32 };
        (lo, hi)
    }

    fn make_bins(&self) -> Vec<Bbox> {
        let nb = self.nb;
        let bins = [nb[0].div_ceil(2), nb[1].div_ceil(2), nb[2].div_ceil(2)];
        let n = [self.dims.nx, self.dims.ny, self.dims.nz];
        let mut out = Vec::new();
        for ck in 0..bins[2] {
            for cj in 0..bins[1] {
                for ci in 0..bins[0] {
                    let any = (0..8).any(|q| {
                        let (i, j, k) = (2 * ci + (q & 1), 2 * cj + ((q >> 1) & 1), 2 * ck + (q >> 2));
                        i < nb[0]
                            && j < nb[1]
                            && k < nb[2]
                            && self.table[(k * nb[1] + j) * nb[0] + i] != EMPTY
                    });
                    if any {
                        let mut lo = Vec3::ZERO;
                        let mut hi = Vec3::ZERO;
                        for (ax, c) in [ci, cj, ck].into_iter().enumerate() {
                            let (a, b) = Self::cell_range(c, 2 * BRICK, n[ax]);
                            lo[ax] = a;
                            hi[ax] = b;
                        }
                        out.push(Bbox { min: self.to_world(lo), max: self.to_world(hi) });
                    }
                }
            }
        }
        out
    }

    /// Number of occupied bricks.
    pub fn occupied_bricks(&self) -> usize {
        self.pool.len() / BRICK_SAMPLES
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
        !self.pool_dir.is_empty()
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
        if !(c.cmpge(Vec3A::splat(-0.5)).all() && c.cmple(self.edge).all()) {
            return Err(0.0);
        }
        let cc = c.max(Vec3A::ZERO).min(self.cmax);
        // cc >= 0 and below 2^16, so truncation is floor.
        // SAFETY: the range test above rejects NaN and anything outside [−0.5, n − 0.5], so after
        // the clamp every component is finite, in [0, n − 1] and n ≤ 65536: exact as u32.
        let (i, j, k) = unsafe {
            (
                cc.x.to_int_unchecked::<u32>() as usize,
                cc.y.to_int_unchecked::<u32>() as usize,
                cc.z.to_int_unchecked::<u32>() as usize,
            )
        };
        let b = self.table[((k / BRICK) * self.nb[1] + j / BRICK) * self.nb[0] + i / BRICK];
        if b == EMPTY {
            let lo = Vec3A::new(
                (i / BRICK * BRICK) as f32,
                (j / BRICK * BRICK) as f32,
                (k / BRICK * BRICK) as f32,
            );
            let bound = Vec3A::select(inv_step.cmpgt(Vec3A::ZERO), lo + Vec3A::splat(BRICK as f32), lo);
            let m = ((bound - c) * inv_step).min_element();
            return Err(if m > 0.0 { m } else { 0.0 });
        }
        let base = b as usize * BRICK_SAMPLES + (k % BRICK) * DZ + (j % BRICK) * DY + (i % BRICK);
        let f = cc - Vec3A::new(i as f32, j as f32, k as f32);
        let v = trilinear(&self.pool[base..base + DZ + DY + DX + 1], f);
        let dir = if !DIR { Vec4::ZERO } else { trilinear(&self.pool_dir[base..base + DZ + DY + DX + 1], f) };
        Ok(LitSample { v, dir })
    }
}

/// Trilinear interpolation inside a brick block from corner `p[0]` with fractions `f`.
#[inline(always)]
fn trilinear(p: &[Vec4], f: Vec3A) -> Vec4 {
    let x00 = p[0].lerp(p[DX], f.x);
    let x10 = p[DY].lerp(p[DY + DX], f.x);
    let x01 = p[DZ].lerp(p[DZ + DX], f.x);
    let x11 = p[DZ + DY].lerp(p[DZ + DY + DX], f.x);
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
    let t = acc.w;
    let tr = exp_neg(s.v.w * ds);
    let w = t * (1.0 - tr);
    *acc += w * Vec4::new(exp_neg(s.v.x), s.v.y, s.v.z, 0.0);
    acc.w = t * tr;
    if DIR {
        *acc_dir += w * s.dir;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
