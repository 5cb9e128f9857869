//! IEEE binary16 storage of the lit pool: four halves per `Vec4` ([`H4`], 8 bytes).
//!
//! Why: the blend of two steps' lit volumes is bound by memory bandwidth, its time following its
//! bytes, so the pool is stored at half of them (the blend −37 to −51 %, whole frames −6 to
//! −16 %, the images moving by 0.002 % at most: bench-notes/render.md, session 11). Conversions:
//! - f32 → f16 ([`encode`]): round to nearest even, after mapping NaN to 0 and clamping to
//!   ±65504 (the largest finite half), so the pool never holds an infinity or a NaN. With F16C
//!   (`vcvtps2ph`, chosen at run time) eight lanes at a time, else [`to_f16`], which gives the same
//!   bits (tested over every rounding boundary and random values). The eye pass and the blend
//!   convert in their own kernels (lit.rs), with the same instructions.
//! - f16 → f32 ([`decode`]): exact. With F16C `vcvtph2ps`, else [`from_f16`] (the exponent
//!   re-biased by one multiply by 2¹¹², exact for every finite half, subnormals included), the
//!   same bits (tested over all finite halves).
//!
//! The quantities stored are well-ranged (lit.rs): τ_sun ≥ 0 (at most ≈ 69 + ln sun_max), the
//! light channels (≈ 0..1), and the optical depth per cell edge σ_t·h (clamped at 65504, where
//! every segment's e^{−σ_t Δs} is exactly 0). The rounding error is at most half an ulp: 2⁻¹¹
//! (4.9e-4) of the value at worst; below 6.1e-5 (subnormal halves) at most 3e-8 absolute.

use glam::Vec4;

/// Four IEEE binary16 values: one `Vec4` of the lit pool.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
#[repr(C, align(8))]
pub struct H4(pub [u16; 4]);

/// The largest finite half.
pub const F16_MAX: f32 = 65504.0;

/// Whether the CPU converts with F16C (checked once; a cached atomic load afterwards).
#[inline]
pub fn has_f16c() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        #[cfg(test)]
        if super::tests::NO_F16C.load(std::sync::atomic::Ordering::Relaxed) {
            return false;
        }
        std::arch::is_x86_feature_detected!("f16c")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// NaN → 0 and clamped to ±[`F16_MAX`]: what the pool stores of `x` before rounding.
#[inline(always)]
fn sanitize(x: f32) -> f32 {
    if x.is_nan() {
        0.0
    } else {
        x.clamp(-F16_MAX, F16_MAX)
    }
}

/// f32 → f16 bits, round to nearest even, after [`sanitize`] (so never infinite or NaN).
/// Branch-light integer arithmetic (F. Giesen's `float_to_half_fast3_rtne`).
#[inline(always)]
pub fn to_f16(x: f32) -> u16 {
    let x = sanitize(x);
    let u = x.to_bits();
    let sign = ((u >> 16) & 0x8000) as u16;
    let a = u & 0x7fff_ffff;
    let h = if a < (113 << 23) {
        // Subnormal or zero half: let the f32 adder round the value into the low mantissa
        // bits (x + 0.5 has its ulp at 2⁻²⁴, the half subnormals' spacing).
        const MAGIC: u32 = ((127 - 15) + (23 - 10) + 1) << 23;
        (f32::from_bits(a) + f32::from_bits(MAGIC)).to_bits() - MAGIC
    } else {
        let odd = (a >> 13) & 1;
        a.wrapping_add(((15i32 - 127) << 23) as u32).wrapping_add(0xfff).wrapping_add(odd) >> 13
    };
    sign | h as u16
}

/// f16 bits → f32, exact for every finite half (the pool holds no others).
#[inline(always)]
pub fn from_f16(h: u16) -> f32 {
    let mag = f32::from_bits(((h & 0x7fff) as u32) << 13) * f32::from_bits((127 + 112) << 23);
    f32::from_bits(mag.to_bits() | (((h & 0x8000) as u32) << 16))
}

/// [`to_f16`] per lane.
#[inline(always)]
pub fn encode4(v: Vec4) -> H4 {
    H4(v.to_array().map(to_f16))
}

/// [`from_f16`] per lane.
#[inline(always)]
pub fn decode4(h: H4) -> Vec4 {
    Vec4::from_array(h.0.map(from_f16))
}

/// `dst[i] = encode4(src[i])`, the same bits on every path: F16C `vcvtps2ph` (eight lanes at a
/// time, 64-byte stores with AVX-512F) after the same NaN and range mapping, or [`to_f16`].
#[inline]
pub fn encode(src: &[Vec4], dst: &mut [H4]) {
    assert_eq!(src.len(), dst.len());
    #[cfg(target_arch = "x86_64")]
    {
        if has_avx512() {
            // SAFETY: the CPU has AVX-512F and F16C, checked just above.
            return unsafe { encode_avx512(src, dst) };
        }
        if has_f16c() {
            // SAFETY: the CPU has F16C (and AVX), checked just above.
            return unsafe { encode_f16c(src, dst) };
        }
    }
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = encode4(s);
    }
}

/// `dst.copy_from_slice(src)`; with `nt` (x86-64) as non-temporal stores ([`fence`] after a
/// task's last one): whole 64-byte lines with AVX-512F (plain stores before the first line
/// boundary of `dst` and after its last whole line), else one 8-byte `movnti` per `H4`.
/// Why whole lines: a line written by one store leaves the write-combining buffer at once (the
/// 256³ rebuild's copy to the pool −9 % against 16-byte streams, bench-notes/render.md,
/// session 11).
///
/// [`fence`]: super::fill::fence
#[inline]
pub fn copy(src: &[H4], dst: &mut [H4], nt: bool) {
    assert_eq!(src.len(), dst.len());
    #[cfg(target_arch = "x86_64")]
    if nt {
        if has_avx512() {
            // SAFETY: the CPU has AVX-512F, checked just above.
            return unsafe { copy_lines(src, dst) };
        }
        for (d, s) in dst.iter_mut().zip(src) {
            // SAFETY: SSE2 is baseline on x86-64; `d` is a valid, 8-byte aligned H4.
            unsafe {
                std::arch::x86_64::_mm_stream_si64((d as *mut H4).cast(), i64::from_ne_bytes(bytes(s)))
            };
        }
        return;
    }
    let _ = nt;
    dst.copy_from_slice(src);
}

/// The 8 bytes of an `H4` in memory order.
#[inline(always)]
fn bytes(h: &H4) -> [u8; 8] {
    let [a, b, c, d] = h.0.map(u16::to_ne_bytes);
    [a[0], a[1], b[0], b[1], c[0], c[1], d[0], d[1]]
}

/// [`copy`]'s streaming path with AVX-512F.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn copy_lines(src: &[H4], dst: &mut [H4]) {
    use std::arch::x86_64::{_mm512_loadu_si512, _mm512_stream_si512};
    let n = dst.len();
    let head = ((64 - dst.as_ptr() as usize % 64) % 64 / 8).min(n);
    let lines = (n - head) / 8;
    let tail = head + 8 * lines;
    dst[..head].copy_from_slice(&src[..head]);
    dst[tail..].copy_from_slice(&src[tail..]);
    for q in 0..lines {
        let i = head + 8 * q;
        // SAFETY: AVX-512F per the contract; i + 8 ≤ n, so both 64-byte accesses stay inside
        // `src` and `dst`, and `dst + i` is 64-byte aligned (the stream's requirement).
        unsafe {
            _mm512_stream_si512(
                dst.as_mut_ptr().add(i).cast(),
                _mm512_loadu_si512(src.as_ptr().add(i).cast()),
            )
        };
    }
}

/// `dst[i] = decode4(src[i])` (F16C when the CPU has it: the same bits).
#[inline]
pub fn decode(src: &[H4], dst: &mut [Vec4]) {
    assert_eq!(src.len(), dst.len());
    #[cfg(target_arch = "x86_64")]
    if has_f16c() {
        // SAFETY: as in `encode`.
        return unsafe { decode_f16c(src, dst) };
    }
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = decode4(s);
    }
}

/// Whether the CPU has AVX-512F and F16C (the line-streaming encoder's instructions).
#[inline]
fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        has_f16c() && std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Eight lanes clamped for `vcvtps2ph`: NaN → 0 (the ordered mask), then ±[`F16_MAX`].
///
/// # Safety
/// The CPU must support AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn sanitize8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let x = _mm256_and_ps(x, _mm256_cmp_ps::<_CMP_ORD_Q>(x, x));
    _mm256_max_ps(_mm256_min_ps(x, _mm256_set1_ps(F16_MAX)), _mm256_set1_ps(-F16_MAX))
}

/// Eight lanes as halves, as every F16C path of the pool rounds them: the NaN and range mapping
/// of [`sanitize8`], then `vcvtps2ph` to nearest (the one definition the encoder, the fill and
/// the blend share, so they give the same bits).
///
/// # Safety
/// The CPU must support F16C (and AVX).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,f16c")]
#[inline]
pub(super) unsafe fn cvt8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m128i {
    use std::arch::x86_64::*;
    // SAFETY: AVX per the contract.
    _mm256_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(unsafe { sanitize8(x) })
}

/// Four lanes as halves, as [`cvt8`] rounds them (its mapping in 128-bit registers: through
/// the 256-bit one the rebuild's packing ran 5 % slower): the low 64 bits of the result.
///
/// # Safety
/// The CPU must support F16C (and AVX).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,f16c")]
#[inline]
pub(super) unsafe fn cvt4(x: std::arch::x86_64::__m128) -> std::arch::x86_64::__m128i {
    use std::arch::x86_64::*;
    let x = _mm_and_ps(x, _mm_cmpord_ps(x, x));
    let x = _mm_max_ps(_mm_min_ps(x, _mm_set1_ps(F16_MAX)), _mm_set1_ps(-F16_MAX));
    _mm_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(x)
}

/// # Safety
/// The CPU must support F16C (and AVX).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,f16c")]
unsafe fn encode_f16c(src: &[Vec4], dst: &mut [H4]) {
    use std::arch::x86_64::*;
    for (d, s) in dst.chunks_mut(2).zip(src.chunks(2)) {
        // SAFETY: F16C per the contract; loads and stores of the chunk's lanes only.
        unsafe {
            let x = if s.len() == 2 {
                _mm256_loadu_ps(s.as_ptr().cast())
            } else {
                _mm256_castps128_ps256(_mm_loadu_ps(s.as_ptr().cast()))
            };
            let h = cvt8(x);
            if d.len() == 2 {
                _mm_storeu_si128(d.as_mut_ptr().cast(), h);
            } else {
                _mm_storel_epi64(d.as_mut_ptr().cast(), h);
            }
        }
    }
}

/// Thirty-two floats (eight `Vec4`s from `p`) converted to halves after the pool's NaN and
/// range mapping: one 64-byte line. (No closures here: a closure body would not get this
/// function's target features, and its intrinsics would become calls.)
///
/// # Safety
/// AVX-512F and F16C; 32 floats readable from `p`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,f16c,avx512f")]
#[inline]
unsafe fn cvt32(p: *const f32) -> std::arch::x86_64::__m512i {
    use std::arch::x86_64::*;
    // SAFETY: per the contract.
    unsafe {
        let h0 = cvt8(_mm256_loadu_ps(p));
        let h1 = cvt8(_mm256_loadu_ps(p.add(8)));
        let h2 = cvt8(_mm256_loadu_ps(p.add(16)));
        let h3 = cvt8(_mm256_loadu_ps(p.add(24)));
        let lo = _mm256_set_m128i(h1, h0);
        let hi = _mm256_set_m128i(h3, h2);
        _mm512_inserti64x4::<1>(_mm512_castsi256_si512(lo), hi)
    }
}

/// [`encode`] with plain stores, 64 bytes (eight `H4`) per store, the rest by [`encode_f16c`].
///
/// # Safety
/// The CPU must support AVX-512F and F16C.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,f16c,avx512f")]
unsafe fn encode_avx512(src: &[Vec4], dst: &mut [H4]) {
    use std::arch::x86_64::*;
    let whole = dst.len() / 8 * 8;
    for i in (0..whole).step_by(8) {
        // SAFETY: AVX-512F and F16C per the contract; i + 8 ≤ len, so the reads stay inside
        // `src` and the 64-byte store inside `dst`.
        unsafe { _mm512_storeu_si512(dst.as_mut_ptr().add(i).cast(), cvt32(src.as_ptr().add(i).cast())) };
    }
    // SAFETY: F16C per the contract, on in-bounds subslices.
    unsafe { encode_f16c(&src[whole..], &mut dst[whole..]) };
}

/// # Safety
/// The CPU must support F16C.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,f16c")]
unsafe fn decode_f16c(src: &[H4], dst: &mut [Vec4]) {
    use std::arch::x86_64::*;
    for (d, s) in dst.chunks_mut(2).zip(src.chunks(2)) {
        // SAFETY: F16C per the contract; loads and stores of the chunk's lanes only.
        unsafe {
            if s.len() == 2 {
                let x = _mm256_cvtph_ps(_mm_loadu_si128(s.as_ptr().cast()));
                _mm256_storeu_ps(d.as_mut_ptr().cast(), x);
            } else {
                let x = _mm_cvtph_ps(_mm_loadl_epi64(s.as_ptr().cast()));
                _mm_storeu_ps(d.as_mut_ptr().cast(), x);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    /// The value of a finite half from its fields (the independent definition).
    fn value(h: u16) -> f64 {
        let s = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
        let e = ((h >> 10) & 0x1f) as i32;
        let m = (h & 0x3ff) as f64;
        s * if e == 0 { m * 2f64.powi(-24) } else { (1024.0 + m) * 2f64.powi(e - 25) }
    }

    #[test]
    fn decode_is_exact_for_every_finite_half() {
        for h in 0..=u16::MAX {
            if (h >> 10) & 0x1f == 0x1f {
                continue; // infinities and NaNs are never stored
            }
            let v = from_f16(h);
            assert_eq!(v as f64, value(h), "{h:#06x}");
            assert_eq!(v.to_bits() >> 31, (h >> 15) as u32, "{h:#06x}: sign");
        }
    }

    /// The nearest half by the definition (ties to the even mantissa), after the clamp: the
    /// largest half at or below |x| by bisection (halves of one sign are ordered like their
    /// bits), then the nearer of it and the next one.
    fn nearest(x: f32) -> u16 {
        let x = if x.is_nan() { 0.0 } else { x.clamp(-F16_MAX, F16_MAX) } as f64;
        let sign = if x.is_sign_negative() { 0x8000u16 } else { 0 };
        let a = x.abs();
        let (mut lo, mut hi) = (0u16, 0x7bffu16);
        while lo < hi {
            let mid = (lo + hi).div_ceil(2);
            if value(mid) <= a {
                lo = mid;
            } else {
                hi = mid - 1;
            }
        }
        let best = if lo == 0x7bff {
            lo
        } else {
            let (d0, d1) = (a - value(lo), value(lo + 1) - a);
            if d1 < d0 || (d1 == d0 && (lo + 1) & 1 == 0) {
                lo + 1
            } else {
                lo
            }
        };
        sign | best
    }

    #[test]
    fn encode_rounds_to_the_nearest_half_ties_to_even() {
        let mut r = SplitMix64::stream(31, 0, 0, 0);
        let mut xs: Vec<f32> = vec![
            0.0,
            -0.0,
            1.0,
            F16_MAX,
            65519.0,
            65520.0,
            1e30,
            -1e30,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            6.1035156e-5,
            6.0e-5,
            5.96e-8,
            2.98e-8,
            2.9802322e-8,
            1e-9,
            f32::MIN_POSITIVE,
            1e-45,
        ];
        // Every rounding boundary region: halfway points between neighbouring halves and one f32
        // ulp either side, over the whole range.
        for h in (0..0x7bffu16).step_by(7) {
            let mid = ((value(h) + value(h + 1)) / 2.0) as f32;
            for x in [mid, f32::from_bits(mid.to_bits() - 1), f32::from_bits(mid.to_bits() + 1)] {
                xs.push(x);
                xs.push(-x);
            }
        }
        for _ in 0..3000 {
            xs.push((r.next_f32() * 2.0 - 1.0) * 10f32.powf(14.0 * r.next_f32() - 9.0));
        }
        for &x in &xs {
            let want = nearest(x);
            assert_eq!(to_f16(x), want, "{x:e}");
        }
    }

    /// The F16C conversions give the portable bits (when the CPU has F16C), for slices of odd
    /// and even length.
    #[test]
    fn f16c_matches_the_portable_conversions() {
        if !has_f16c() {
            return;
        }
        let mut r = SplitMix64::stream(32, 0, 0, 0);
        let special = [0.0, -0.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e-40, 3e-8, 65520.0, -7e5];
        for len in 0..70 {
            let src: Vec<Vec4> = (0..len)
                .map(|_| {
                    Vec4::from_array(std::array::from_fn(|_| match r.next_u64() % 5 {
                        0 => special[(r.next_u64() % special.len() as u64) as usize],
                        _ => (r.next_f32() * 2.0 - 1.0) * 10f32.powf(16.0 * r.next_f32() - 10.0),
                    }))
                })
                .collect();
            let mut got = vec![H4::default(); len];
            // SAFETY: has_f16c() above.
            unsafe { encode_f16c(&src, &mut got) };
            let want: Vec<H4> = src.iter().map(|&v| encode4(v)).collect();
            assert_eq!(got, want, "len {len}");
            // The AVX-512 encoder.
            if has_avx512() {
                let mut wide = vec![H4::default(); len];
                // SAFETY: has_avx512() just above.
                unsafe { encode_avx512(&src, &mut wide) };
                assert_eq!(wide, want, "len {len}: plain AVX-512");
            }
            // The streaming copy at every alignment.
            for off in 0..8 {
                let mut out = vec![H4([0x7e00; 4]); off + len + 1];
                copy(&want, &mut out[off..off + len], true);
                super::super::fill::fence(true);
                assert_eq!(out[off..off + len], want[..], "copy of {len}, offset {off}");
                assert!(out[..off].iter().chain(&out[off + len..]).all(|h| *h == H4([0x7e00; 4])));
            }
            let mut back = vec![Vec4::ZERO; len];
            // SAFETY: as above.
            unsafe { decode_f16c(&got, &mut back) };
            for (b, &h) in back.iter().zip(&got) {
                assert_eq!(b.to_array().map(f32::to_bits), decode4(h).to_array().map(f32::to_bits));
            }
        }
        // Every finite half decodes to the portable bits.
        let all: Vec<H4> = (0..0x7c00u16)
            .step_by(4)
            .map(|h| H4([h, h + 1, h | 0x8000, (h + 3).min(0x7bff) | 0x8000]))
            .collect();
        let mut back = vec![Vec4::ZERO; all.len()];
        // SAFETY: as above.
        unsafe { decode_f16c(&all, &mut back) };
        for (b, &h) in back.iter().zip(&all) {
            assert_eq!(b.to_array().map(f32::to_bits), decode4(h).to_array().map(f32::to_bits));
        }
    }
}
