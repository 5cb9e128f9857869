//! A Monte Carlo reference for exactly what a light volume approximates: the in-scattered
//! radiance at a point, per unit σ_s, beyond the direct sun term.
//!
//! L_s(x, ω) = ∫ p(ω'·ω) L(x, ω') dω' (ω' the propagation direction of the incoming light).
//! Without the direct sun (E·p·T_sun, which the `sun` channel carries exactly), it splits into
//! sunlight scattered at least once before (per unit irradiance: compare with `ms`) and sky light
//! (per unit sky radiance: compare with `sky`). Estimated by unbiased path tracing: directions
//! from the phase function, delta tracking against the global majorant, next-event estimation of
//! the sun with the exact transmittance ([`super::march`]), escape to the sky, Russian roulette
//! only on low path weight (the weight never exceeds 1, so the variance stays bounded).
//! Used to calibrate the models (`tests/light_calibrate.rs`); it is not a renderer.

use super::march::density_integral;
use crate::VolumeScene;
use glam::Vec3;
use nimbus_core::rng::SplitMix64;

/// Estimates with their standard errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inscatter {
    /// Multiply-scattered sunlight per unit irradiance.
    pub ms: f64,
    pub ms_se: f64,
    /// Sky light (scattered any number of times, including none) per unit sky radiance.
    pub sky: f64,
    pub sky_se: f64,
}

/// Orthonormal vectors perpendicular to `a` (unit).
fn basis(a: Vec3) -> (Vec3, Vec3) {
    let t = if a.x.abs() < 0.9 { Vec3::X } else { Vec3::Y };
    let b1 = a.cross(t).normalize();
    (b1, a.cross(b1))
}

/// A direction at cos θ = `c` from `axis`, azimuth from `u`.
fn around(axis: Vec3, c: f32, u: f32) -> Vec3 {
    let (b1, b2) = basis(axis);
    let s = (1.0 - c * c).max(0.0).sqrt();
    let phi = std::f32::consts::TAU * u;
    (axis * c + (b1 * phi.cos() + b2 * phi.sin()) * s).normalize()
}

/// Transmittance from world point `p` toward the sun.
fn sun_transmittance(scene: &VolumeScene, p: Vec3) -> f64 {
    let g = &scene.density;
    let c = g.to_cell_coords(p);
    (-(scene.medium.sigma_t as f64) * density_integral(g, &scene.occupancy, c, scene.sun.dir)).exp()
}

/// In-scattered radiance at world point `x` toward propagation direction `omega`, from `paths`
/// paths keyed by `seed` (deterministic).
pub fn inscatter(scene: &VolumeScene, x: Vec3, omega: Vec3, paths: usize, seed: u64) -> Inscatter {
    let g = &scene.density;
    let phase = &scene.phase;
    let sigma = scene.medium.sigma_t as f64;
    let albedo = scene.medium.albedo as f64;
    let majorant = sigma * scene.occupancy.global_max() as f64;
    let omega = omega.normalize();
    let sun = scene.sun.dir;
    let (mut ms, mut ms2, mut sky, mut sky2) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for n in 0..paths {
        let mut rng = SplitMix64::stream(seed, n as u64, 0x5ca7, 0);
        let (mut ms_p, mut sky_p) = (0.0f64, 0.0f64);
        // Incoming light at x propagates along ω_in, p(ω_in·ω); the path walks back along −ω_in.
        let (c, pdf) = phase.sample_cos(rng.next_f32());
        let mut w = if pdf > 0.0 { (phase.eval(c) / pdf) as f64 } else { 0.0 };
        let mut d = -around(omega, c, rng.next_f32());
        let mut pos = x;
        let mut bounces = 0u32;
        while w > 0.0 {
            let Some((_, t_exit)) = g.bbox.intersect(pos, d) else {
                sky_p += w;
                break;
            };
            let mut t = 0.0f64;
            let mut scattered = false;
            if majorant > 0.0 {
                loop {
                    t -= (1.0 - rng.next_f64()).ln() / majorant;
                    if t >= t_exit as f64 {
                        break;
                    }
                    let y = pos + d * t as f32;
                    if rng.next_f64() * majorant < sigma * g.sample(y) as f64 {
                        pos = y;
                        scattered = true;
                        break;
                    }
                }
            }
            if !scattered {
                sky_p += w;
                break;
            }
            // Real collision: scatter with the albedo as weight.
            w *= albedo;
            bounces += 1;
            // Next event: sunlight propagating along −sun scatters into −d (toward the
            // previous vertex): cos θ = (−sun)·(−d).
            ms_p += w * phase.eval(sun.dot(d)) as f64 * sun_transmittance(scene, pos);
            let (c, pdf) = phase.sample_cos(rng.next_f32());
            if pdf <= 0.0 {
                break;
            }
            w *= (phase.eval(c) / pdf) as f64;
            // New incoming light propagates at cos c from the outgoing −d; walk back along it.
            d = -around(-d, c, rng.next_f32());
            if bounces > 3 && w < 0.25 {
                let q = w / 0.25;
                if rng.next_f64() >= q {
                    break;
                }
                w /= q;
            }
            if bounces > 100_000 {
                break;
            }
        }
        ms += ms_p;
        ms2 += ms_p * ms_p;
        sky += sky_p;
        sky2 += sky_p * sky_p;
    }
    let n = paths.max(1) as f64;
    let se = |s: f64, s2: f64| ((s2 / n - (s / n).powi(2)).max(0.0) / (n - 1.0).max(1.0)).sqrt();
    Inscatter { ms: ms / n, ms_se: se(ms, ms2), sky: sky / n, sky_se: se(sky, sky2) }
}
