//! Phase functions with closed forms (paper eqs. 9–11), normalised to ∫ p dΩ = 1.
//!
//! The paper prints (9) and (11) so that they integrate to 4π and (10) to 1; here every one is
//! divided accordingly (Rayleigh 3/(16π)(1 + μ²), Cornette-Shanks 3/(8π)·…).

use crate::warp::WarpTable;
use nimbus_illumination::PhaseFunction;
use std::f32::consts::PI;

const INV_4PI: f32 = 1.0 / (4.0 * PI);

/// HG denominator 1 + g² − 2gμ written as (1 − g)² + 2g(1 − μ) for g ≥ 0 and as
/// (1 + g)² − 2g(1 + μ) for g < 0: no cancellation at the peak (μ = ±1), which for |g| → 0.999
/// is only a few f32 ulps of μ wide.
#[inline(always)]
pub fn hg_denom(g: f32, mu: f32) -> f32 {
    if g >= 0.0 {
        (1.0 - g) * (1.0 - g) + 2.0 * g * (1.0 - mu)
    } else {
        (1.0 + g) * (1.0 + g) - 2.0 * g * (1.0 + mu)
    }
}

/// [`hg_denom`] in f64, for tables.
pub fn hg_denom64(g: f64, mu: f64) -> f64 {
    if g >= 0.0 {
        (1.0 - g) * (1.0 - g) + 2.0 * g * (1.0 - mu)
    } else {
        (1.0 + g) * (1.0 + g) - 2.0 * g * (1.0 + mu)
    }
}

#[inline(always)]
fn clamp_mu(mu: f32) -> f32 {
    // NaN becomes 1 (forward) rather than propagating.
    if mu.is_nan() {
        1.0
    } else {
        mu.clamp(-1.0, 1.0)
    }
}

/// Henyey-Greenstein (eq. 10), written with x·√x instead of pow(x, 1.5).
#[inline(always)]
pub fn hg(g: f32, mu: f32) -> f32 {
    let d = hg_denom(g, clamp_mu(mu));
    INV_4PI * (1.0 - g) * (1.0 + g) / (d * d.sqrt())
}

/// Exact HG sampling: returns cos θ.
#[inline]
pub fn hg_sample(g: f32, u: f32) -> f32 {
    crate::warp::hg_inverse64(g as f64, u as f64) as f32
}

/// Uniform over the sphere: 1/(4π).
#[derive(Debug, Clone, Copy)]
pub struct Isotropic;

impl PhaseFunction for Isotropic {
    fn name(&self) -> &str {
        "isotropic"
    }
    #[inline]
    fn eval(&self, _mu: f32) -> f32 {
        INV_4PI
    }
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        ((2.0 * u - 1.0).clamp(-1.0, 1.0), INV_4PI)
    }
    fn mean_cosine(&self) -> f32 {
        0.0
    }
}

/// Rayleigh (eq. 9 without the 1/λ⁴ factor): 3/(16π)·(1 + μ²).
#[derive(Debug, Clone, Copy)]
pub struct Rayleigh;

#[inline(always)]
fn rayleigh(mu: f32) -> f32 {
    let mu = clamp_mu(mu);
    (3.0 / (16.0 * PI)) * (1.0 + mu * mu)
}

impl PhaseFunction for Rayleigh {
    fn name(&self) -> &str {
        "rayleigh"
    }
    #[inline]
    fn eval(&self, mu: f32) -> f32 {
        rayleigh(mu)
    }
    /// Exact inversion of the CDF 3/8·(μ + μ³/3 + 4/3) = u, a depressed cubic with one real
    /// root (Cardano): z = 4u − 2, A = ∛(z + √(z² + 1)), μ = A − 1/A.
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        let z = 4.0 * u as f64 - 2.0;
        let a = (z + (z * z + 1.0).sqrt()).cbrt();
        let mu = ((a - 1.0 / a) as f32).clamp(-1.0, 1.0);
        (mu, rayleigh(mu))
    }
    fn mean_cosine(&self) -> f32 {
        0.0
    }
}

/// Henyey-Greenstein with asymmetry g (eq. 10); exact sampling.
#[derive(Debug, Clone, Copy)]
pub struct HenyeyGreenstein {
    pub g: f32,
}

impl PhaseFunction for HenyeyGreenstein {
    fn name(&self) -> &str {
        "henyey-greenstein"
    }
    #[inline]
    fn eval(&self, mu: f32) -> f32 {
        hg(self.g, mu)
    }
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        let mu = hg_sample(self.g, u);
        (mu, hg(self.g, mu))
    }
    fn mean_cosine(&self) -> f32 {
        self.g
    }
}

/// Cornette-Shanks (eq. 11) normalised: 3/(8π)·(1 − g²)/(2 + g²)·(1 + μ²)/(1 + g² − 2gμ)^{3/2}.
/// Sampled from an HG-warped table (its ratio to HG(g) is the smooth 1 + μ²).
#[derive(Debug, Clone)]
pub struct CornetteShanks {
    pub g: f32,
    k: f32,
    table: WarpTable,
}

#[inline(always)]
fn cornette_shanks(g: f32, k: f32, mu: f32) -> f32 {
    let mu = clamp_mu(mu);
    let d = hg_denom(g, mu);
    k * (1.0 + mu * mu) / (d * d.sqrt())
}

impl CornetteShanks {
    pub fn new(g: f32) -> CornetteShanks {
        let k = 3.0 / (8.0 * PI) * (1.0 - g) * (1.0 + g) / (2.0 + g * g);
        // The table is built in f64 so the peak of |g| → 0.999 is not quantised by f32 μ.
        let (g64, k64) = (g as f64, k as f64);
        let table = WarpTable::new(g64, |mu| k64 * (1.0 + mu * mu) / hg_denom64(g64, mu).powf(1.5));
        CornetteShanks { g, k, table }
    }
}

impl PhaseFunction for CornetteShanks {
    fn name(&self) -> &str {
        "cornette-shanks"
    }
    #[inline]
    fn eval(&self, mu: f32) -> f32 {
        cornette_shanks(self.g, self.k, mu)
    }
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        self.table.sample(u)
    }
    /// Closed form 3g(4 + g²) / (5(2 + g²)).
    fn mean_cosine(&self) -> f32 {
        let g = self.g;
        3.0 * g * (4.0 + g * g) / (5.0 * (2.0 + g * g))
    }
}

/// Two HG lobes: w·HG(g1) + (1 − w)·HG(g2); exact sampling by splitting u between the lobes.
#[derive(Debug, Clone, Copy)]
pub struct DoubleHg {
    pub g1: f32,
    pub g2: f32,
    pub w: f32,
}

impl PhaseFunction for DoubleHg {
    fn name(&self) -> &str {
        "double-hg"
    }
    #[inline]
    fn eval(&self, mu: f32) -> f32 {
        self.w * hg(self.g1, mu) + (1.0 - self.w) * hg(self.g2, mu)
    }
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        let mu = if u < self.w {
            hg_sample(self.g1, u / self.w)
        } else {
            hg_sample(self.g2, ((u - self.w) / (1.0 - self.w)).min(1.0))
        };
        (mu, self.eval(mu))
    }
    fn mean_cosine(&self) -> f32 {
        self.w * self.g1 + (1.0 - self.w) * self.g2
    }
}
