//! The eye pass's sample lookup for eight rays at once (AVX2).
//!
//! Why: where the lit volume sits in cache (128³ and smaller), the per-sample address work of
//! [`LitVolume::locate`] — range test, clamp, floor, brick-table load, and for empty bricks the
//! skip distance — is about a quarter of the frame (doubling it cost +25–30 %; at 256³, where
//! the pool's cache misses dominate, +5–10 %). Here the same IEEE operations run in eight lanes,
//! one ray per lane, with the brick table and the bin mask read by gathers, so every ray gets
//! the [`Corner`] or skip distance the scalar lookup gives, bit for bit (tested).

use super::{Corner, LitVolume, BRICK, BRICK_SAMPLES, DY, DZ, EMPTY};
use glam::Vec3A;

/// The per-ray values the slice loop reads, in live order and as a structure of arrays padded to
/// whole groups of eight (padding lanes never sample: `kmax` = −∞).
#[derive(Default)]
pub(crate) struct Lanes {
    /// The ray (tile-state index) of each lane.
    pub p: Vec<u16>,
    jit: Vec<f32>,
    kmax: Vec<f32>,
    /// Lattice position before which the ray sits in an empty brick.
    kskip: Vec<f32>,
    step: [Vec<f32>; 3],
    inv: [Vec<f32>; 3],
    /// Live rays (the arrays are longer by the padding).
    n: usize,
}

impl Lanes {
    pub fn clear(&mut self) {
        self.n = 0;
        for v in self.all_f32() {
            v.clear();
        }
        self.p.clear();
    }

    fn all_f32(&mut self) -> [&mut Vec<f32>; 9] {
        let [sx, sy, sz] = &mut self.step;
        let [ix, iy, iz] = &mut self.inv;
        [&mut self.jit, &mut self.kmax, &mut self.kskip, sx, sy, sz, ix, iy, iz]
    }

    /// Add live ray `p` (call [`Lanes::pad`] after the last one).
    pub fn push(&mut self, p: u16, jit: f32, kmax: f32, step: Vec3A, inv: Vec3A) {
        self.p.push(p);
        let vals = [jit, kmax, f32::NEG_INFINITY, step.x, step.y, step.z, inv.x, inv.y, inv.z];
        for (v, x) in self.all_f32().into_iter().zip(vals) {
            v.push(x);
        }
        self.n += 1;
    }

    /// Pad to a whole number of groups of eight with lanes that never sample.
    pub fn pad(&mut self) {
        let n = self.n;
        let m = n.div_ceil(8) * 8;
        self.p.resize(m, 0);
        for (i, v) in self.all_f32().into_iter().enumerate() {
            v.truncate(n);
            v.resize(m, if i == 1 { f32::NEG_INFINITY } else { 0.0 });
        }
    }

    /// Whether no ray is live.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The padded length, checked to be whole groups of eight and the same for every array
    /// (what [`LitVolume::locate_slice`]'s vector loads rely on).
    fn padded_len(&self) -> usize {
        let len = self.p.len();
        let [sx, sy, sz] = &self.step;
        let [ix, iy, iz] = &self.inv;
        let all = [&self.jit, &self.kmax, &self.kskip, sx, sy, sz, ix, iy, iz];
        assert!(len.is_multiple_of(8) && all.iter().all(|v| v.len() == len), "lanes not padded");
        len
    }

    /// Keep the rays for which `keep(p)` holds, in order (and re-pad).
    pub fn retain(&mut self, mut keep: impl FnMut(u16) -> bool) {
        let mut w = 0;
        for r in 0..self.n {
            let p = self.p[r];
            if keep(p) {
                self.p[w] = p;
                for v in self.all_f32() {
                    v[w] = v[r];
                }
                w += 1;
            }
        }
        self.n = w;
        self.pad();
    }
}

impl LitVolume {
    /// One slice of the eye pass for every live ray of `lanes`: the rays whose lattice position
    /// kk = `kf` + jitter lies in [kskip, kmax] are located at `c_eye` + kk·step as
    /// [`LitVolume::locate`] does; a sample is hinted ([`LitVolume::prefetch`]) and pushed to
    /// `at` in live order, an empty brick or the outside sets the ray's kskip to kk + m.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub(crate) unsafe fn locate_slice<const DIR: bool>(
        &self,
        c_eye: Vec3A,
        kf: f32,
        lanes: &mut Lanes,
        at: &mut Vec<(u16, Corner)>,
    ) {
        use std::arch::x86_64::*;
        const { assert!(BRICK.is_power_of_two() && BRICK <= 8) };
        // log2 of the brick edge, and of the bin's (2×2×2 bricks).
        const BSH: i32 = BRICK.trailing_zeros() as i32;
        const BSH1: i32 = BSH + 1;
        // Every index below fits i32 lanes: cells per axis are below 2^16 and the rebuild
        // refuses tables of 2^31 bricks or more.
        let nb = self.nb.map(|v| v as i32);
        let nbin = self.nbin.map(|v| v as i32);
        let table = self.table.as_ptr().cast::<i32>();
        let words = self.bin_mask.as_ptr().cast::<i32>();
        #[cfg(test)]
        let no_skip = super::tests::NO_SKIP.load(std::sync::atomic::Ordering::Relaxed);
        #[cfg(not(test))]
        let no_skip = false;
        // SAFETY: AVX2 per the contract; loads stay inside the padded lane arrays (length a
        // multiple of 8, asserted), gathers are masked to lanes whose indices were computed from
        // clamped in-grid cells (table) or from empty-brick lanes (bin words), both in range.
        unsafe {
            let kfv = _mm256_set1_ps(kf);
            let zero = _mm256_setzero_ps();
            let ce = [c_eye.x, c_eye.y, c_eye.z].map(|v| _mm256_set1_ps(v));
            let lo_edge = _mm256_set1_ps(-0.5);
            let edge = [self.edge.x, self.edge.y, self.edge.z].map(|v| _mm256_set1_ps(v));
            let cmax = [self.cmax.x, self.cmax.y, self.cmax.z].map(|v| _mm256_set1_ps(v));
            let len = lanes.padded_len();
            let ld = |v: &Vec<f32>, g: usize| _mm256_loadu_ps(v.as_ptr().add(g));
            let mut fx = [0f32; 8];
            let mut fy = [0f32; 8];
            let mut fz = [0f32; 8];
            let mut off = [0i32; 8];
            let mut blk = [0i32; 8];
            let all = _mm256_set1_epi32(-1);
            // Index (k·n1 + j)·n0 + i of cells (i, j, k) on a grid of n per axis, x fastest.
            let linear = |c: [__m256i; 3], n: [i32; 3]| {
                let kj = _mm256_add_epi32(_mm256_mullo_epi32(c[2], _mm256_set1_epi32(n[1])), c[1]);
                _mm256_add_epi32(_mm256_mullo_epi32(kj, _mm256_set1_epi32(n[0])), c[0])
            };
            for g in (0..len).step_by(8) {
                let kk = _mm256_add_ps(kfv, ld(&lanes.jit, g));
                // `kk > kmax || kk < kskip`: not sampled this slice.
                let out = _mm256_or_ps(
                    _mm256_cmp_ps::<_CMP_GT_OQ>(kk, ld(&lanes.kmax, g)),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(kk, ld(&lanes.kskip, g)),
                );
                let act = !_mm256_movemask_ps(out) as u32 & 0xff;
                if act == 0 {
                    continue;
                }
                let s = [0, 1, 2].map(|a| ld(&lanes.step[a], g));
                let c = [0, 1, 2].map(|a| _mm256_add_ps(ce[a], _mm256_mul_ps(kk, s[a])));
                // Inside: −0.5 ≤ c ≤ edge on all three axes (NaN is outside).
                let mut inside = _mm256_castsi256_ps(all);
                for a in 0..3 {
                    inside = _mm256_and_ps(inside, _mm256_cmp_ps::<_CMP_GE_OQ>(c[a], lo_edge));
                    inside = _mm256_and_ps(inside, _mm256_cmp_ps::<_CMP_LE_OQ>(c[a], edge[a]));
                }
                let cc = [0, 1, 2].map(|a| _mm256_min_ps(_mm256_max_ps(c[a], zero), cmax[a]));
                let ci = cc.map(|v| _mm256_cvttps_epi32(v));
                let fl = ci.map(|v| _mm256_cvtepi32_ps(v));
                let idx = linear(ci.map(|v| _mm256_srli_epi32::<BSH>(v)), nb);
                let look = _mm256_andnot_ps(out, inside);
                let b = _mm256_mask_i32gather_epi32::<4>(
                    _mm256_set1_epi32(EMPTY as i32),
                    table,
                    idx,
                    _mm256_castps_si256(look),
                );
                let empty = _mm256_cmpeq_epi32(b, _mm256_set1_epi32(EMPTY as i32));
                let ok = _mm256_andnot_si256(empty, _mm256_castps_si256(look));
                let okm = _mm256_movemask_ps(_mm256_castsi256_ps(ok)) as u32;
                let bm = _mm256_set1_epi32(BRICK as i32 - 1);
                let o = _mm256_add_epi32(
                    _mm256_add_epi32(
                        _mm256_mullo_epi32(_mm256_and_si256(ci[2], bm), _mm256_set1_epi32(DZ as i32)),
                        _mm256_mullo_epi32(_mm256_and_si256(ci[1], bm), _mm256_set1_epi32(DY as i32)),
                    ),
                    _mm256_and_si256(ci[0], bm),
                );
                _mm256_storeu_si256(off.as_mut_ptr().cast(), o);
                _mm256_storeu_si256(blk.as_mut_ptr().cast(), b);
                _mm256_storeu_ps(fx.as_mut_ptr(), _mm256_sub_ps(cc[0], fl[0]));
                _mm256_storeu_ps(fy.as_mut_ptr(), _mm256_sub_ps(cc[1], fl[1]));
                _mm256_storeu_ps(fz.as_mut_ptr(), _mm256_sub_ps(cc[2], fl[2]));
                let errm = act & !okm;
                if errm != 0 {
                    // Skip distance m: 0 outside the box; in an empty brick, to the exit of the
                    // brick or of its bin of 2×2×2 bricks when the whole bin is empty.
                    let eb = _mm256_castps_si256(_mm256_and_ps(_mm256_castsi256_ps(empty), look));
                    let q = linear(ci.map(|v| _mm256_srli_epi32::<BSH1>(v)), nbin);
                    let word = _mm256_mask_i32gather_epi32::<4>(
                        _mm256_setzero_si256(),
                        words,
                        _mm256_srli_epi32::<5>(q),
                        eb,
                    );
                    let bit = _mm256_and_si256(
                        _mm256_srlv_epi32(word, _mm256_and_si256(q, _mm256_set1_epi32(31))),
                        _mm256_set1_epi32(1),
                    );
                    // Shift 3 (bin) when the bin's bit is clear, else 2 (brick), for BRICK = 4.
                    let sh = _mm256_sub_epi32(_mm256_set1_epi32(BSH1), bit);
                    let size = _mm256_cvtepi32_ps(_mm256_sllv_epi32(_mm256_set1_epi32(1), sh));
                    let mut m = [zero; 3];
                    for a in 0..3 {
                        let lo = _mm256_cvtepi32_ps(_mm256_sllv_epi32(_mm256_srlv_epi32(ci[a], sh), sh));
                        let inv = ld(&lanes.inv[a], g);
                        let pos = _mm256_cmp_ps::<_CMP_GT_OQ>(inv, zero);
                        let bound = _mm256_or_ps(
                            _mm256_andnot_ps(pos, lo),
                            _mm256_and_ps(_mm256_add_ps(lo, size), pos),
                        );
                        m[a] = _mm256_mul_ps(_mm256_sub_ps(bound, c[a]), inv);
                    }
                    // glam's min_element: min(min(x, y), z).
                    let mm = _mm256_min_ps(_mm256_min_ps(m[0], m[1]), m[2]);
                    let mm = _mm256_and_ps(mm, _mm256_cmp_ps::<_CMP_GT_OQ>(mm, zero));
                    // Outside the box (or NO_SKIP in tests): m = 0.
                    let keep = if no_skip { zero } else { _mm256_castsi256_ps(eb) };
                    let mm = _mm256_and_ps(mm, keep);
                    // kskip = kk + m on the lanes that sampled nothing (no per-lane branch).
                    let err = _mm256_andnot_ps(out, _mm256_castsi256_ps(_mm256_xor_si256(ok, all)));
                    let ks = _mm256_blendv_ps(ld(&lanes.kskip, g), _mm256_add_ps(kk, mm), err);
                    _mm256_storeu_ps(lanes.kskip.as_mut_ptr().add(g), ks);
                }
                let mut bits = okm;
                while bits != 0 {
                    let l = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    let at_c = Corner {
                        base: blk[l] as u32 as usize * BRICK_SAMPLES + off[l] as usize,
                        f: Vec3A::new(fx[l], fy[l], fz[l]),
                    };
                    self.prefetch::<DIR>(&at_c);
                    at.push((lanes.p[g + l], at_c));
                }
            }
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    /// The scalar slice loop of the eye pass (the reference of [`LitVolume::locate_slice`]).
    fn scalar_slice(v: &LitVolume, c_eye: Vec3A, kf: f32, rays: &mut [Ray], at: &mut Vec<(u16, Corner)>) {
        for r in rays.iter_mut() {
            let kk = kf + r.jit;
            if kk > r.kmax || kk < r.kskip {
                continue;
            }
            match v.locate(c_eye + kk * r.step, r.step.recip()) {
                Ok(c) => at.push((r.p, c)),
                Err(m) => r.kskip = kk + m,
            }
        }
    }

    #[derive(Clone, Copy)]
    struct Ray {
        p: u16,
        jit: f32,
        kmax: f32,
        kskip: f32,
        step: Vec3A,
    }

    fn key(at: &[(u16, Corner)]) -> Vec<(u16, usize, [u32; 3])> {
        at.iter().map(|(p, c)| (*p, c.base, c.f.to_array().map(f32::to_bits))).collect()
    }

    #[test]
    fn lanes_locate_like_the_scalar_lookup_bit_for_bit() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: the lane lookup is not used, nothing to compare");
            return;
        }
        let mut checked = 0usize;
        for (seed, dims) in
            [(1, [9, 7, 5]), (2, [16, 16, 16]), (3, [1, 13, 6]), (4, [37, 3, 1]), (5, [23, 18, 11])]
        {
            let v = crate::lit::tests::lit(seed, dims, 2.0, seed % 2 == 0);
            let mut r = SplitMix64::stream(seed, 0x51, 0, 0);
            let e = v.edge;
            for trial in 0..40 {
                // Eyes inside, on the faces of and outside the box; steps of every sign,
                // including axis-aligned rays (a ±0 component: ±∞ reciprocal, 0·∞ = NaN).
                let u = |r: &mut SplitMix64| r.next_f32();
                let c_eye = Vec3A::new(u(&mut r), u(&mut r), u(&mut r)) * (e + 6.0) - Vec3A::splat(3.0);
                // Some eyes on cell centres, some on brick boundaries (where an axis-aligned ray
                // meets 0·∞ in the skip distance).
                let c_eye = match trial % 5 {
                    0 => c_eye.round() - Vec3A::splat(0.5),
                    1 => (c_eye / 4.0).round() * 4.0,
                    _ => c_eye,
                };
                let n = 1 + (r.next_u64() % 29) as usize;
                let mut rays: Vec<Ray> = (0..n)
                    .map(|p| {
                        let mut s = Vec3A::new(u(&mut r), u(&mut r), u(&mut r)) * 2.4 - Vec3A::splat(1.2);
                        for a in 0..3 {
                            match r.next_u64() % 8 {
                                0 => s[a] = 0.0,
                                1 => s[a] = -0.0,
                                _ => {}
                            }
                        }
                        if s == Vec3A::ZERO {
                            s.x = 0.7;
                        }
                        let kmax = match r.next_u64() % 4 {
                            0 => f32::NEG_INFINITY,
                            1 => 3.0 + 10.0 * u(&mut r),
                            _ => f32::INFINITY,
                        };
                        Ray { p: p as u16, jit: u(&mut r), kmax, kskip: f32::NEG_INFINITY, step: s }
                    })
                    .collect();
                let mut lanes = Lanes::default();
                for ray in &rays {
                    lanes.push(ray.p, ray.jit, ray.kmax, ray.step, ray.step.recip());
                }
                lanes.pad();
                let (mut want, mut got) = (Vec::new(), Vec::new());
                for k in 0..60 {
                    let kf = k as f32;
                    want.clear();
                    got.clear();
                    scalar_slice(&v, c_eye, kf, &mut rays, &mut want);
                    // SAFETY: AVX2 checked above.
                    unsafe { v.locate_slice::<false>(c_eye, kf, &mut lanes, &mut got) };
                    assert_eq!(key(&got), key(&want), "seed {seed} trial {trial} slice {k}");
                    let ks: Vec<u32> = rays.iter().map(|r| r.kskip.to_bits()).collect();
                    assert_eq!(lanes.kskip[..lanes.n].iter().map(|v| v.to_bits()).collect::<Vec<_>>(), ks);
                    checked += want.len();
                    if k == 30 {
                        // Rays ending part way: both sides drop the same ones.
                        let drop = |p: u16| !(p as u64 * 7 + seed).is_multiple_of(3);
                        rays.retain(|r| drop(r.p));
                        lanes.retain(drop);
                        assert_eq!(lanes.p[..lanes.n], rays.iter().map(|r| r.p).collect::<Vec<_>>()[..]);
                    }
                }
            }
        }
        assert!(checked > 1000, "only {checked} samples located: the test scenes miss the cloud");
    }
}
