//! The ambient sky term with self-occlusion.
//!
//! Sky light in-scattered at x per unit sky radiance and unit σ_s is ∫ p(ω'·ω) T(x, ω') dω'.
//! Stored isotropically, it is approximated by the solid-angle average of the transmittance,
//! sky(x) ≈ (1/4π) ∫ T(x, ω') dω' — exact for an isotropic phase function or uniform
//! occlusion; with a lobed phase it ignores the correlation between the lobe and the
//! occlusion. The integral is a Lebedev quadrature (6, 14 or 26 directions, exact for spherical
//! harmonics up to degree 3, 5, 7). The six axis directions need no resampling (exact) and run as
//! one brick pass over the occupied cells ([`super::skyaxis`]); 14 and 26 directions run one
//! plane sweep each.
//!
//! For multiple scattering (`kappa` < 1) the transmittance is taken with a reduced extinction
//! κ·σ_t (see [`diffusion_kappa`]): at albedo 1 nothing is lost, κ = 0 and sky(x) = 1 — the
//! white furnace holds exactly.

use super::sweep::{self, SweepSpec};
use crate::VolumeScene;
use glam::Vec3;
use nimbus_core::{Error, Result};

/// A quadrature of the sphere: unit directions and weights summing to 1.
pub fn lebedev(n: usize) -> Result<Vec<(Vec3, f32)>> {
    let axes = [Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z];
    let mut diag = Vec::new();
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                diag.push(Vec3::new(sx, sy, sz).normalize());
            }
        }
    }
    let mut edge = Vec::new();
    for s1 in [-1.0f32, 1.0] {
        for s2 in [-1.0f32, 1.0] {
            edge.push(Vec3::new(s1, s2, 0.0).normalize());
            edge.push(Vec3::new(s1, 0.0, s2).normalize());
            edge.push(Vec3::new(0.0, s1, s2).normalize());
        }
    }
    let with = |v: &[Vec3], w: f32| v.iter().map(move |d| (*d, w)).collect::<Vec<_>>();
    Ok(match n {
        6 => with(&axes, 1.0 / 6.0),
        14 => [with(&axes, 1.0 / 15.0), with(&diag, 3.0 / 40.0)].concat(),
        26 => [with(&axes, 1.0 / 21.0), with(&edge, 4.0 / 105.0), with(&diag, 9.0 / 280.0)].concat(),
        _ => {
            return Err(Error::new(format!("sky_dirs = {n} is not a quadrature nimbus has"))
                .with_help("use 6, 14 or 26 directions"))
        }
    })
}

/// Diffusion theory's effective attenuation relative to extinction,
/// σ_tr/σ_t = √(3(1 − a)(1 − a·g)), capped at 1: the rate at which light that keeps scattering
/// fades with depth. 0 at albedo 1 (nothing absorbed).
pub fn diffusion_kappa(albedo: f32, g: f32) -> f32 {
    (3.0 * (1.0 - albedo) * (1.0 - albedo * g)).max(0.0).sqrt().min(1.0)
}

/// Fill `sky` (`dims.cells()` long, zero outside occupied bricks) with the average of
/// e^(−κ τ(x, ω')) over the quadrature, on the cells of occupied bricks; with `dir`, also the
/// first moment 3·Σ w·T·ω' (the directional part, V(ω') ≈ sky + dir·ω'), scaled down where
/// needed so that sky − |ḡ|·|dir| ≥ 0 for the scene's mean cosine ḡ.
pub fn occluded(
    scene: &VolumeScene,
    dirs: usize,
    kappa: f32,
    sky: &mut [f32],
    dir: Option<[&mut [f32]; 3]>,
) -> Result<()> {
    let g = scene.phase.mean_cosine().abs();
    let m = scene.medium.sigma_t;
    let (grid, occ) = (&*scene.density, &*scene.occupancy);
    if dirs == 6 {
        super::skyaxis::axis_sky(grid, occ, m, kappa, g, sky, dir);
        return Ok(());
    }
    // Larger quadratures: the six axis directions (listed first, equal weights) by the brick
    // kernel, the others by one plane sweep each, added on top; the moment is scaled at the end.
    let quad = lebedev(dirs)?;
    let mut dir = dir;
    super::skyaxis::axis_sky_part(grid, occ, m, kappa, quad[0].1, None, sky, reborrow(&mut dir));
    for (d, w) in quad.into_iter().skip(6) {
        sweep_direction(scene, d, w, kappa, sky, reborrow(&mut dir), true);
    }
    if let Some(parts) = dir {
        scale_moment(scene, g, sky, parts);
    }
    Ok(())
}

/// The moment buffers again, for one more pass.
fn reborrow<'a>(d: &'a mut Option<[&mut [f32]; 3]>) -> Option<[&'a mut [f32]; 3]> {
    d.as_mut().map(|[x, y, z]| [&mut **x, &mut **y, &mut **z])
}

/// One quadrature direction ω of weight w by a plane sweep toward it: w·e^(−κτ) into `sky`, and
/// with `moment` its first moment 3·w·e^(−κτ)·ω, written (the first direction) or added.
fn sweep_direction(
    scene: &VolumeScene,
    d: Vec3,
    w: f32,
    kappa: f32,
    sky: &mut [f32],
    moment: Option<[&mut [f32]; 3]>,
    accumulate: bool,
) {
    let step = |prev: f32, tau: f32| (prev + tau).min(1e30);
    let t = move |tau: f32| sweep::flush(w * sweep::transmittance(kappa * tau));
    match moment {
        None => sweep::sweep(
            scene,
            SweepSpec { dir: d, default: 0.0, step, emit: move |tau| [t(tau)], outs: [sky], accumulate },
        ),
        Some([dx, dy, dz]) => sweep::sweep(
            scene,
            SweepSpec {
                dir: d,
                default: 0.0,
                step,
                emit: move |tau| {
                    let t = t(tau);
                    [t, 3.0 * t * d.x, 3.0 * t * d.y, 3.0 * t * d.z]
                },
                outs: [sky, dx, dy, dz],
                accumulate,
            },
        ),
    }
}

/// Scale the moment down where needed so sky − |ḡ|·|dir| ≥ 0, flushing tiny components.
fn scale_moment(scene: &VolumeScene, g: f32, sky: &[f32], [dx, dy, dz]: [&mut [f32]; 3]) {
    super::for_each_occupied(scene, |i| {
        let a = Vec3::new(dx[i], dy[i], dz[i]);
        let m = g * a.length();
        let scale = if m > sky[i] { sky[i] / m } else { 1.0 };
        let tiny = |x: f32| sweep::flush(x.abs()).copysign(x) * scale;
        dx[i] = tiny(a.x);
        dy[i] = tiny(a.y);
        dz[i] = tiny(a.z);
    });
}

/// [`occluded`] by one plane sweep per direction of the quadrature (any quadrature; the
/// reference for the six-direction brick kernel).
pub fn occluded_sweep(
    scene: &VolumeScene,
    dirs: usize,
    kappa: f32,
    sky: &mut [f32],
    dir: Option<[&mut [f32]; 3]>,
) -> Result<()> {
    let quad = lebedev(dirs)?;
    let mut dir = dir;
    for (n, (d, w)) in quad.into_iter().enumerate() {
        sweep_direction(scene, d, w, kappa, sky, reborrow(&mut dir), n > 0);
    }
    if let Some(parts) = dir {
        scale_moment(scene, scene.phase.mean_cosine().abs(), sky, parts);
    }
    Ok(())
}

/// Fill `sky` with 1 on the cells of occupied bricks (no self-occlusion: every point sees the
/// whole sky).
pub fn unoccluded(scene: &VolumeScene, sky: &mut [f32]) {
    super::for_each_occupied(scene, |i| sky[i] = 1.0);
}
