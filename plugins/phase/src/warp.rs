//! Sampling by a tabulated CDF for phase functions without an exact inverse (Cornette-Shanks,
//! eq. 12).
//!
//! The proposal inside each bin is Henyey-Greenstein with a chosen g_w, whose peak has a
//! similar width, restricted to the bin. Bin edges are the union of equal steps of the HG(g_w)
//! CDF (fine where the peak is) and equal steps of cos θ (fine in the broad part), so the ratio
//! p / p_HG is nearly constant within every bin. A sample picks a bin by the tabulated CDF of p
//! (4-point Gauss-Legendre of that ratio per bin) and inverts the HG CDF inside it; its pdf,
//! `mass · p_HG(μ) / HG-mass of the bin`, is close to p, positive wherever p is, and returned
//! to the caller for weighting.

use std::f64::consts::PI;

/// Bins per family of edges (HG steps and cos θ steps): the weight eval/pdf stays within a
/// few percent of 1 for every registered function and allowed parameter (tested).
pub const BINS: usize = 1024;

/// HG pdf over solid angle, with the denominator in a form without cancellation near μ = 1.
#[inline]
pub fn hg_pdf64(g: f64, mu: f64) -> f64 {
    let d = crate::analytic::hg_denom64(g, mu);
    (1.0 - g) * (1.0 + g) / (4.0 * PI * d * d.sqrt())
}

/// HG inverse CDF: s ∈ [0, 1] → μ ∈ [−1, 1] (exact inversion, Pharr et al. §11.3).
#[inline]
pub fn hg_inverse64(g: f64, s: f64) -> f64 {
    if g.abs() < 1e-4 {
        return (2.0 * s - 1.0).clamp(-1.0, 1.0);
    }
    let q = (1.0 - g) * (1.0 + g) / (1.0 - g + 2.0 * g * s);
    ((1.0 + g * g - q * q) / (2.0 * g)).clamp(-1.0, 1.0)
}

/// Tabulated sampler of p(μ) (any non-negative function, not necessarily normalised).
#[derive(Debug, Clone)]
pub struct WarpTable {
    g_w: f64,
    /// Bin edges in μ, increasing from −1 to 1.
    edges: Vec<f64>,
    /// HG(g_w) CDF at the edges.
    s: Vec<f64>,
    /// CDF of p at the edges, normalised (cdf[0] = 0, last = 1).
    cdf: Vec<f64>,
    /// ∫ p dΩ over the whole sphere (before normalisation).
    pub integral: f64,
    /// ∫ p μ dΩ / ∫ p dΩ.
    pub mean_cosine: f64,
}

const GL4: [(f64, f64); 4] = [
    (-0.861_136_311_594_052_6, 0.347_854_845_137_453_9),
    (-0.339_981_043_584_856_3, 0.652_145_154_862_546_1),
    (0.339_981_043_584_856_3, 0.652_145_154_862_546_1),
    (0.861_136_311_594_052_6, 0.347_854_845_137_453_9),
];

impl WarpTable {
    /// Tabulate `p` (per steradian, in f64) with warp parameter `g_w` (|g_w| < 1).
    pub fn new(g_w: f64, p: impl Fn(f64) -> f64) -> WarpTable {
        let g_w = g_w.clamp(-0.999, 0.999);
        let mut edges: Vec<f64> = (0..=BINS)
            .map(|i| hg_inverse64(g_w, i as f64 / BINS as f64))
            .chain((0..=BINS).map(|i| -1.0 + 2.0 * i as f64 / BINS as f64))
            .collect();
        edges.sort_by(f64::total_cmp);
        edges.dedup_by(|a, b| (*a - *b).abs() < 1e-13);
        edges[0] = -1.0;
        *edges.last_mut().expect("edges") = 1.0;
        let s: Vec<f64> = edges.iter().map(|&m| hg_cdf64(g_w, m)).collect();
        let mut cdf = vec![0.0; edges.len()];
        let (mut total, mut first) = (0.0, 0.0);
        for i in 0..edges.len() - 1 {
            let (s0, s1) = (s[i], s[i + 1]);
            let mut m = 0.0;
            for (x, w) in GL4 {
                let si = s0 + (0.5 + 0.5 * x) * (s1 - s0);
                let mu = hg_inverse64(g_w, si).clamp(edges[i], edges[i + 1]);
                // dΩ = 2π dμ and ds = 2π p_HG dμ, so ∫ p dΩ = ∫ p / p_HG ds.
                let r = p(mu).max(0.0) / hg_pdf64(g_w, mu);
                m += 0.5 * (s1 - s0) * w * r;
                first += 0.5 * (s1 - s0) * w * r * mu;
            }
            total += m;
            cdf[i + 1] = total;
        }
        let inv = if total > 0.0 { 1.0 / total } else { 0.0 };
        for c in &mut cdf {
            *c *= inv;
        }
        *cdf.last_mut().expect("cdf") = 1.0;
        WarpTable { g_w, edges, s, cdf, integral: total, mean_cosine: first * inv }
    }

    /// Draw μ from u ∈ [0, 1); returns (μ, pdf over solid angle).
    pub fn sample(&self, u: f32) -> (f32, f32) {
        let nb = self.edges.len() - 1;
        let u = (u as f64).clamp(0.0, 1.0);
        // Last edge with cdf <= u, skipping empty bins (their mass is zero so they are never hit).
        let mut i = self.cdf.partition_point(|&c| c <= u).saturating_sub(1).min(nb - 1);
        while i + 1 < nb && self.cdf[i + 1] <= self.cdf[i] {
            i += 1;
        }
        let mass = self.cdf[i + 1] - self.cdf[i];
        let t = if mass > 0.0 { ((u - self.cdf[i]) / mass).clamp(0.0, 1.0) } else { 0.5 };
        let si = self.s[i] + t * (self.s[i + 1] - self.s[i]);
        let mu = hg_inverse64(self.g_w, si).clamp(self.edges[i], self.edges[i + 1]) as f32;
        (mu, self.pdf_in_bin(i, mu as f64) as f32)
    }

    /// The sampler's pdf at μ (over solid angle).
    pub fn pdf(&self, mu: f32) -> f32 {
        let mu = (mu as f64).clamp(-1.0, 1.0);
        let i = self.edges.partition_point(|&e| e <= mu).clamp(1, self.edges.len() - 1) - 1;
        self.pdf_in_bin(i, mu) as f32
    }

    fn pdf_in_bin(&self, i: usize, mu: f64) -> f64 {
        let ds = self.s[i + 1] - self.s[i];
        if ds <= 0.0 {
            return 0.0;
        }
        (self.cdf[i + 1] - self.cdf[i]) / ds * hg_pdf64(self.g_w, mu)
    }
}

/// HG CDF over μ (inverse of [`hg_inverse64`]).
pub fn hg_cdf64(g: f64, mu: f64) -> f64 {
    if g.abs() < 1e-4 {
        return ((mu + 1.0) * 0.5).clamp(0.0, 1.0);
    }
    let d = crate::analytic::hg_denom64(g, mu);
    // ∫_{-1}^{μ} 2π p_HG = (1 − g²)/(2g) · (1/√d − 1/(1 + g)).
    ((1.0 - g) * (1.0 + g) / (2.0 * g) * (1.0 / d.sqrt() - 1.0 / (1.0 + g))).clamp(0.0, 1.0)
}
