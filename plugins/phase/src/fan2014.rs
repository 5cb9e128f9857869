//! The paper's "improved" phase function (eq. 12):
//!
//!   P(μ) = 3/2·(1 − g²)/(2 + g²)·(1 + μ²)/(1 + g² − 2gμ) + g·μ
//!
//! It is Cornette-Shanks with the exponent 3/2 dropped and a g·μ term added. Facts (checked by
//! the tests): at g = 0 it is Rayleigh; ∫ P dΩ = 4π only at g = 0 (0.92·4π at g = 0.3, 0.78·4π
//! at 0.5, 0.50·4π at 0.76); and P(−1) < 0 for |g| > 0.476955 (P(μ; −g) = P(−μ; g)).
//!
//! Two choices, both parameters:
//! - `form`: `normalised` (default) divides by the integral so ∫ p dΩ = 1, like every other
//!   phase function here; `raw` keeps the paper's scale, p = P/(4π) — the same 1/(4π) that
//!   brings (9) and (11) to the convention — so ∫ p dΩ = [`PhaseFunction::integral`] ≠ 1.
//! - `negative`: `refuse` (default) rejects a g for which P goes negative anywhere; `clamp`
//!   uses max(P, 0) (and the normalised form renormalises the clamped function).

use crate::warp::WarpTable;
use nimbus_core::{Error, Result};
use nimbus_illumination::PhaseFunction;
use std::f32::consts::PI;

/// |g| beyond which eq. 12 is negative backward: the root of 3(1 − g) = g(2 + g²)(1 + g), where
/// P(−1) = 0 (the minimum over the sphere is at μ = −1), 0.476955…; rounded down.
pub const NEGATIVE_ABOVE: f32 = 0.47695;

/// Eq. 12 exactly as printed (can be negative).
#[inline(always)]
pub fn fan2014_raw(g: f32, mu: f32) -> f32 {
    let a = 1.5 * (1.0 - g) * (1.0 + g) / (2.0 + g * g);
    a * (1.0 + mu * mu) / crate::analytic::hg_denom(g, mu) + g * mu
}

/// [`fan2014_raw`] in f64, for tables.
pub fn fan2014_raw64(g: f64, mu: f64) -> f64 {
    let a = 1.5 * (1.0 - g) * (1.0 + g) / (2.0 + g * g);
    a * (1.0 + mu * mu) / crate::analytic::hg_denom64(g, mu) + g * mu
}

#[derive(Debug, Clone)]
pub struct Fan2014 {
    pub g: f32,
    pub normalised: bool,
    pub clamp: bool,
    /// Factor applied to max(P, 0): 1/(4π) raw, 1/(4π·integral) normalised.
    scale: f32,
    /// ∫ p dΩ of what `eval` returns.
    integral: f32,
    mean_cosine: f32,
    table: WarpTable,
}

impl Fan2014 {
    pub fn new(g: f32, normalised: bool, clamp: bool) -> Result<Fan2014> {
        if !(g.is_finite() && g.abs() < 1.0) {
            return Err(Error::new(format!("fan2014: g = {g} must lie in (-1, 1)")));
        }
        let min =
            (0..=4096).map(|i| fan2014_raw(g, -1.0 + 2.0 * i as f32 / 4096.0)).fold(f32::INFINITY, f32::min);
        if min < 0.0 && !clamp {
            return Err(Error::new(format!(
                "fan2014: with g = {g} eq. 12 is negative (down to {min:.3}) in part of the sphere"
            ))
            .with_help(format!(
                "use |g| <= {NEGATIVE_ABOVE} (the paper's g ≈ 0.3 is fine), or negative=clamp to use max(P, 0) in place of the negative part"
            )));
        }
        // Warp near the peak of 1/(1 + g² − 2gμ): HG with the same forward/backward ratio,
        // ((1 + g_w)/(1 − g_w))³ = ((1 + g)/(1 − g))².
        let r = ((1.0 + g as f64) / (1.0 - g as f64)).powf(2.0 / 3.0);
        let g_w = (r - 1.0) / (r + 1.0);
        let g64 = g as f64;
        let table = WarpTable::new(g_w, |mu| fan2014_raw64(g64, mu).max(0.0) / (4.0 * std::f64::consts::PI));
        let raw_integral = table.integral as f32;
        let (scale, integral) = if normalised {
            (1.0 / (4.0 * PI * raw_integral), 1.0)
        } else {
            (1.0 / (4.0 * PI), raw_integral)
        };
        Ok(Fan2014 { g, normalised, clamp, scale, integral, mean_cosine: table.mean_cosine as f32, table })
    }
}

impl PhaseFunction for Fan2014 {
    fn name(&self) -> &str {
        "fan2014"
    }
    #[inline]
    fn eval(&self, mu: f32) -> f32 {
        let mu = if mu.is_nan() { 1.0 } else { mu.clamp(-1.0, 1.0) };
        self.scale * fan2014_raw(self.g, mu).max(0.0)
    }
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        self.table.sample(u)
    }
    fn mean_cosine(&self) -> f32 {
        self.mean_cosine
    }
    fn integral(&self) -> f32 {
        self.integral
    }
}
