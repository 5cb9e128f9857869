//! The phase-function plug-in trait. Implementations live in `plugins/phase`.
//!
//! Convention: ∫ p dΩ = 1 over the sphere (units 1/sr); cos θ is measured between the light's
//! propagation direction and the scattered direction, so g > 0 scatters forward.

/// A phase function of cos θ only (isotropic media).
pub trait PhaseFunction: Send + Sync + std::fmt::Debug {
    /// Registry name, e.g. `henyey-greenstein`.
    fn name(&self) -> &str;

    /// p(cos θ) in 1/sr.
    fn eval(&self, cos_theta: f32) -> f32;

    /// Draw cos θ from `u` uniform in [0, 1); returns (cos θ, pdf in 1/sr of that direction).
    /// Exact samplers return pdf == eval; others return their own pdf for weighting.
    fn sample_cos(&self, u: f32) -> (f32, f32);

    /// Mean cosine ⟨cos θ⟩ = 2π ∫ p(μ) μ dμ.
    fn mean_cosine(&self) -> f32;

    /// p in the exact forward direction, p(l, −l)·4π in Harris's notation divided by 4π.
    fn forward(&self) -> f32 {
        self.eval(1.0)
    }
}
