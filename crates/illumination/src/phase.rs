//! The phase-function plug-in trait. Implementations live in `plugins/phase`.
//!
//! Convention: ∫ p dΩ = 1 over the sphere (units 1/sr); cos θ is measured between the light's
//! propagation direction and the scattered direction, so g > 0 scatters forward. A plug-in that
//! reproduces a paper's raw, unnormalised form says so and reports its factor in [`integral`].
//!
//! [`integral`]: PhaseFunction::integral

/// A phase function of cos θ only (isotropic media).
pub trait PhaseFunction: Send + Sync + std::fmt::Debug {
    /// Registry name, e.g. `henyey-greenstein`.
    fn name(&self) -> &str;

    /// p(cos θ) in 1/sr; finite and ≥ 0 for every cos θ (values outside [−1, 1] are clamped).
    fn eval(&self, cos_theta: f32) -> f32;

    /// Draw cos θ from `u` uniform in [0, 1); returns (cos θ, pdf in 1/sr of that direction).
    /// The pdf is normalised (∫ pdf dΩ = 1) and positive wherever `eval` is. Exact samplers
    /// return pdf == eval; tabulated samplers return their own pdf, so callers weight a sample
    /// by eval / pdf.
    fn sample_cos(&self, u: f32) -> (f32, f32);

    /// Mean cosine ⟨cos θ⟩ = ∫ p cos θ dΩ / ∫ p dΩ (= 2π ∫ p(μ) μ dμ when normalised).
    fn mean_cosine(&self) -> f32;

    /// p in the exact forward direction, p(l, −l)·4π in Harris's notation divided by 4π.
    fn forward(&self) -> f32 {
        self.eval(1.0)
    }

    /// ∫ p dΩ: 1 under the convention; a raw, unnormalised form reports its factor here.
    fn integral(&self) -> f32 {
        1.0
    }

    /// Evaluate many cosines; the default loop is monomorphised per implementation, so an
    /// inlinable `eval` vectorises.
    fn eval_many(&self, cos_theta: &[f32], out: &mut [f32]) {
        for (o, &c) in out.iter_mut().zip(cos_theta) {
            *o = self.eval(c);
        }
    }
}
