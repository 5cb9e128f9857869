//! A phase function given by values over cos θ: piecewise linear between n equally spaced
//! samples μ_i = −1 + 2i/(n − 1), normalised to ∫ p dΩ = 1, sampled exactly by inverting its
//! piecewise-quadratic CDF (so pdf == eval).

use nimbus_core::{Error, Result};
use nimbus_illumination::PhaseFunction;
use std::f64::consts::PI;

#[derive(Debug, Clone)]
pub struct Tabulated {
    /// Normalised values at the n nodes.
    values: Vec<f32>,
    /// Per segment (value at its start, slope per unit of the node coordinate), n − 1 of them:
    /// one bounds check per evaluation.
    segs: Vec<[f32; 2]>,
    /// CDF at the nodes (n values, cdf[0] = 0, cdf[n − 1] = 1).
    cdf: Vec<f64>,
    /// ∫ p dΩ of the stored (f32-rounded) values, 1 up to rounding; scales the CDF back.
    norm: f64,
    mean_cosine: f32,
}

impl Tabulated {
    /// Build from raw values at equally spaced cos θ from −1 to 1 (any positive scale).
    pub fn new(values: Vec<f32>) -> Result<Tabulated> {
        let n = values.len();
        if n < 2 {
            return Err(Error::new(format!("tabulated phase function needs at least 2 values, got {n}"))
                .with_help("give values at equally spaced cos θ from -1 to 1, e.g. [1, 1] for isotropic"));
        }
        if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !(v.is_finite() && **v >= 0.0)) {
            return Err(Error::new(format!(
                "tabulated phase function value {i} is {v}; values must be finite and >= 0"
            )));
        }
        let dmu = 2.0 / (n - 1) as f64;
        let seg = |a: f32, b: f32| 2.0 * PI * dmu * 0.5 * (a as f64 + b as f64);
        let total: f64 = values.windows(2).map(|w| seg(w[0], w[1])).sum();
        if !(total > 0.0 && total.is_finite()) {
            return Err(Error::new("tabulated phase function has no positive value")
                .with_help("give at least one value > 0"));
        }
        let values: Vec<f32> = values.iter().map(|&v| (v as f64 / total) as f32).collect();
        let mut cdf = vec![0.0; n];
        let mut first = 0.0;
        for i in 0..n - 1 {
            let (a, b) = (values[i] as f64, values[i + 1] as f64);
            cdf[i + 1] = cdf[i] + 2.0 * PI * dmu * 0.5 * (a + b);
            // ∫ μ p dμ over a linear segment [m0, m1].
            let m0 = -1.0 + i as f64 * dmu;
            let m1 = m0 + dmu;
            first += 2.0 * PI * dmu * (a * (2.0 * m0 + m1) + b * (m0 + 2.0 * m1)) / 6.0;
        }
        let norm = cdf[n - 1];
        for c in &mut cdf {
            *c /= norm;
        }
        let segs = values.windows(2).map(|w| [w[0], w[1] - w[0]]).collect();
        Ok(Tabulated { values, segs, cdf, norm, mean_cosine: (first / norm) as f32 })
    }

    pub fn values(&self) -> &[f32] {
        &self.values
    }
}

impl PhaseFunction for Tabulated {
    fn name(&self) -> &str {
        "tabulated"
    }
    #[inline]
    fn eval(&self, mu: f32) -> f32 {
        let m = self.segs.len();
        // max/min rather than clamp: a NaN becomes −1 instead of propagating.
        #[allow(clippy::manual_clamp)]
        let mu = mu.max(-1.0).min(1.0);
        let x = (mu + 1.0) * (0.5 * m as f32);
        let i = (x as usize).min(m - 1);
        let [v, slope] = self.segs[i];
        v + (x - i as f32) * slope
    }
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        let n = self.values.len();
        let u = (u as f64).clamp(0.0, 1.0);
        let mut i = self.cdf.partition_point(|&c| c <= u).saturating_sub(1).min(n - 2);
        while i + 2 < n && self.cdf[i + 1] <= self.cdf[i] {
            i += 1;
        }
        let dmu = 2.0 / (n - 1) as f64;
        let (a, b) = (self.values[i] as f64, self.values[i + 1] as f64);
        // Solve 2π(a·x + (b − a)·x²/(2Δ)) = r for x in [0, Δ] in the cancellation-free form.
        let c = (u - self.cdf[i]).max(0.0) * self.norm / (2.0 * PI);
        let k = (b - a) / (2.0 * dmu);
        let disc = (a * a + 4.0 * k * c).max(0.0);
        let den = a + disc.sqrt();
        let x = if den > 0.0 { (2.0 * c / den).clamp(0.0, dmu) } else { 0.5 * dmu };
        let mu = ((-1.0 + i as f64 * dmu + x) as f32).clamp(-1.0, 1.0);
        (mu, self.eval(mu))
    }
    fn mean_cosine(&self) -> f32 {
        self.mean_cosine
    }
}
