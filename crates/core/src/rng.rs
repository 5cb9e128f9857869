//! Counter-based randomness: every random word is a pure function of (seed, stream, counter…),
//! so results never depend on thread count or scheduling (ARCHITECTURE.md, invariant 3).

/// The SplitMix64 finaliser: a bijective 64-bit mixer with full avalanche.
#[inline(always)]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hash of a key and three counters (e.g. seed, step, word index, draw number).
#[inline(always)]
pub fn hash4(key: u64, a: u64, b: u64, c: u64) -> u64 {
    let h = mix64(key ^ 0x9e37_79b9_7f4a_7c15);
    let h = mix64(h ^ a.wrapping_mul(0xd1b5_4a32_d192_ed03));
    let h = mix64(h ^ b.wrapping_mul(0x8cb9_2ba7_2f3d_8dd7));
    mix64(h ^ c.wrapping_mul(0xa076_1d64_78bd_642f))
}

/// Small sequential generator (SplitMix64) for per-pixel or per-path streams, seeded from
/// [`hash4`] so each stream is independent of the others and of scheduling.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// A stream identified by a key and counters.
    pub fn stream(key: u64, a: u64, b: u64, c: u64) -> Self {
        SplitMix64 { state: hash4(key, a, b, c) }
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix64(self.state)
    }

    /// Uniform in [0, 1) with 24 bits, never 1.0.
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Uniform in [0, 1) with 53 bits.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_mean_and_range() {
        let mut r = SplitMix64::stream(1, 2, 3, 4);
        let n = 100_000;
        let mut s = 0.0;
        for _ in 0..n {
            let u = r.next_f32();
            assert!((0.0..1.0).contains(&u));
            s += u as f64;
        }
        assert!((s / n as f64 - 0.5).abs() < 0.005);
        assert_ne!(hash4(1, 2, 3, 4), hash4(1, 2, 4, 3));
    }
}
