//! `escape`: multiple-scattering octaves weighted by how much cloud surrounds each point.
//!
//! Wrenninge-style octaves (see [`Octaves`]) give the multiply-scattered sunlight at x as
//! Σ_k (a·c)^k/(4π) · T_sun^(b^k): octave k is light scattered about k more times, weaker and
//! reaching deeper. They ignore that light can only scatter again where there is cloud to
//! scatter it: a point of a thin wisp receives little but the direct beam. Here octave k is
//! also weighted by the probability that light leaving x at that octave's reduced extinction is
//! scattered back rather than escaping,
//!
//!   E_k(x) = 1 − Σ_j w_j · e^(−s·b^k·τ(x, ω_j)),
//!
//! the complement of the mean transmittance to the sky over a Lebedev quadrature (w_j, ω_j),
//! τ(x, ω) the optical depth from x to the box boundary along ω. Deep in dense cloud E_k → 1
//! (the octaves as calibrated); in thin cloud E_k ≈ s·b^k·τ̄, so octave k fades with the
//! surrounding optical depth as k-fold scattering does; at a dense cloud's surface E_k ≈ ½
//! (half the directions lead straight out). Each quadrature direction is one plane sweep
//! ([`super::sweep`]) emitting all octaves at once; axis directions need no resampling.
//!
//!   ms(x) = Σ_{k=1}^{n−1} (a·c)^k/(4π) · T_sun(x)^(b^k) · E_k(x),
//!
//! sun and sky channels as `octaves` computes them (its diffusive, self-occluded sky).

use super::models::{info, integrator_of, integrator_spec, sky_of, sky_specs, Integrator, Octaves, SkyTerm};
use super::sweep::{self, transmittance, SweepSpec};
use super::{sky, LightModel, LightVolume};
use crate::VolumeScene;
use nimbus_core::{Entry, Error, ParamKind, ParamSpec, Resolved, Result};
use nimbus_density::Occupancy;
use std::f32::consts::PI;
use std::sync::{Arc, Mutex};

/// Most octaves the model takes (the escape sweeps emit one channel per octave above the first).
pub const MAX_OCTAVES: usize = 6;

/// Octaves weighted by the local escape probability (see the module doc).
#[derive(Debug)]
pub struct Escape {
    /// Number of octaves, 1..=[`MAX_OCTAVES`] (1: single scattering only).
    pub octaves: usize,
    /// Extinction scale per octave (Wrenninge's a).
    pub b: f32,
    /// Contribution per octave before albedo (Wrenninge's c).
    pub c: f32,
    /// Scale of the optical depth in the escape probability.
    pub s: f32,
    /// Escape rate decay per octave: octave k's escape probability takes the optical depth
    /// times s·eb^k.
    pub eb: f32,
    /// Lobe contraction per octave: octave k keeps the fraction d^k of the phase lobe.
    pub d: f32,
    /// Octave k's escape factor is the product E_1·…·E_k (k re-scatterings) instead of E_k.
    pub chain: bool,
    /// E_k = min(1, gain·(1 − mean transmittance)): 2 makes the surface of a half-space of
    /// dense cloud (half the directions blocked) count as fully surrounded.
    pub gain: f32,
    /// Directions of the escape quadrature (6, 14 or 26).
    pub escape_dirs: usize,
    pub integrator: Integrator,
    pub sky: SkyTerm,
    /// Escape channels of the last computation, reused (one per octave above the first).
    scratch: Mutex<Vec<Vec<f32>>>,
}

impl Escape {
    pub fn new(
        octaves: usize,
        b: f32,
        c: f32,
        s: f32,
        eb: f32,
        d: f32,
        chain: bool,
        gain: f32,
        escape_dirs: usize,
        integrator: Integrator,
        sky: SkyTerm,
    ) -> Escape {
        Escape {
            octaves,
            b,
            c,
            s,
            eb,
            d,
            chain,
            gain,
            escape_dirs,
            integrator,
            sky,
            scratch: Mutex::new(Vec::new()),
        }
    }

    /// Per octave k = 1..n−1: the weight of its lobed part (a·c)^k·d^k (carried by the
    /// `sun` channel, which the renderers weight by the phase function), of its isotropic
    /// part (a·c)^k·(1 − d^k)/(4π) (the `ms` channel), and its extinction scale b^k.
    pub fn octave_terms(&self, albedo: f32) -> Vec<[f32; 3]> {
        (1..self.octaves.min(MAX_OCTAVES))
            .map(|k| {
                let w = (albedo * self.c).powi(k as i32);
                let lobe = self.d.powi(k as i32);
                [w * lobe, w * (1.0 - lobe) / (4.0 * PI), self.b.powi(k as i32)]
            })
            .collect()
    }
}

/// Accumulate Σ_j w_j·e^(−r_k·τ(x, ω_j)) into `outs[k]` for the rates `rates` (N of them).
fn mean_transmittance<const N: usize>(
    scene: &VolumeScene,
    quad: &[(glam::Vec3, f32)],
    rates: [f32; N],
    outs: &mut [Vec<f32>],
) {
    for (n, &(d, w)) in quad.iter().enumerate() {
        let mut it = outs.iter_mut();
        let outs: [&mut [f32]; N] = std::array::from_fn(|_| it.next().expect("N channels").as_mut_slice());
        sweep::sweep(
            scene,
            SweepSpec {
                dir: d,
                default: 0.0,
                step: |prev, tau| (prev + tau).min(1e30),
                emit: move |tau| rates.map(|r| w * transmittance(r * tau)),
                outs,
                accumulate: n > 0,
            },
        );
    }
}

/// The escape channels E_k = 1 − mean transmittance at rate s·b^k, k = 1..terms.len(),
/// in `outs` (resized; valid on occupied cells).
pub fn escape_channels(
    scene: &VolumeScene,
    dirs: usize,
    rates: &[f32],
    chain: bool,
    gain: f32,
    outs: &mut Vec<Vec<f32>>,
) -> Result<()> {
    let quad = sky::lebedev(dirs)?;
    let n = scene.density.dims.cells();
    outs.resize_with(rates.len(), Vec::new);
    for o in outs.iter_mut() {
        o.resize(n, 0.0);
    }
    let mut done = 0;
    while done < rates.len() {
        // Up to three octaves per set of sweeps.
        let rest = &mut outs[done..];
        let r = &rates[done..];
        match r.len() {
            1 => mean_transmittance(scene, &quad, [r[0]], rest),
            2 => mean_transmittance(scene, &quad, [r[0], r[1]], rest),
            _ => mean_transmittance(scene, &quad, [r[0], r[1], r[2]], rest),
        }
        done += r.len().min(3);
    }
    for o in outs.iter_mut() {
        super::for_each_occupied(scene, |i| o[i] = (gain * (1.0 - o[i])).clamp(0.0, 1.0));
    }
    if chain {
        // Octave k needs k re-scatterings: the product of the first k factors.
        for k in 1..outs.len() {
            let (lo, hi) = outs.split_at_mut(k);
            let (prev, cur) = (&lo[k - 1], &mut hi[0]);
            super::for_each_occupied(scene, |i| cur[i] *= prev[i]);
        }
    }
    Ok(())
}

impl LightModel for Escape {
    fn name(&self) -> &str {
        "escape"
    }
    fn compute_into(
        &self,
        scene: &VolumeScene,
        out: &mut LightVolume,
        stale: Option<&Occupancy>,
    ) -> Result<()> {
        // Sun transmittance and the diffusive sky, exactly as `octaves` computes them (one
        // octave: its ms channel is sized and zeroed, filled below).
        Octaves {
            octaves: 1,
            b: self.b,
            c: self.c,
            integrator: self.integrator,
            sky: self.sky,
            sky_diffusive: true,
            diffuse: 0.0,
        }
        .compute_into(scene, out, stale)?;
        let a = scene.medium.albedo;
        let terms = self.octave_terms(a);
        if terms.is_empty() {
            return Ok(());
        }
        let rates: Vec<f32> = (1..=terms.len()).map(|k| self.s * self.eb.powi(k as i32)).collect();
        let mut esc = self.scratch.lock().unwrap_or_else(|p| p.into_inner());
        escape_channels(scene, self.escape_dirs, &rates, self.chain, self.gain, &mut esc)?;
        let (sun, ms) = (&mut out.sun, &mut out.ms);
        super::for_each_occupied(scene, |i| {
            let t = sun[i];
            let tau = -t.max(1e-30).ln();
            let (mut lobe, mut iso) = (0.0, 0.0);
            for (k, &[wl, wi, r]) in terms.iter().enumerate() {
                let e = transmittance(r * tau) * esc[k][i];
                lobe += wl * e;
                iso += wi * e;
            }
            sun[i] = sweep::flush(t + lobe);
            ms[i] = sweep::flush(iso);
        });
        Ok(())
    }
}

/// The registry entry of `escape`.
pub(super) fn entry() -> Entry<Arc<dyn LightModel>> {
    let [sky, sky_dirs, sky_directional] = sky_specs("occluded", "14");
    Entry::new(
        info(
            "escape",
            "multiple-scattering octaves weighted by the local escape probability 1 - mean e^(-s b^k tau) over the sky directions",
            vec![
                ParamSpec::int("octaves", 6, 1, MAX_OCTAVES as i64, "number of octaves (1 = single scattering)"),
                ParamSpec::float("b", 0.31, ParamKind::float_open(0.0, 1.0), "extinction scale per octave"),
                ParamSpec::float("c", 0.91, ParamKind::float(0.0, 1.0), "contribution per octave, times the albedo"),
                ParamSpec::float("s", 2.9, ParamKind::float(0.0, 100.0), "optical-depth scale of the escape probability"),
                ParamSpec::float("eb", 0.3, ParamKind::float_open(0.0, 1.0), "escape rate decay per octave: octave k's escape probability takes s*eb^k times the optical depth"),
                ParamSpec::float("d", 0.46, ParamKind::float(0.0, 1.0), "lobe contraction per octave: octave k keeps d^k of the phase lobe (0: isotropic octaves)"),
                ParamSpec::bool("chain", false, "octave k's escape factor is the product of the first k (k re-scatterings)"),
                ParamSpec::float("gain", 1.0, ParamKind::float(0.0, 10.0), "E = min(1, gain*(1 - mean transmittance)); 2: a dense cloud's flat surface counts as surrounded"),
                ParamSpec::choice("escape_dirs", "6", &["6", "14", "26"], "directions of the escape quadrature (one sweep each)"),
                integrator_spec("lattice"),
                sky,
                sky_dirs,
                sky_directional,
            ],
        ),
        |r: &Resolved| -> Result<Arc<dyn LightModel>> {
            let dirs: usize = r.text("escape_dirs").parse().map_err(|_| Error::new("escape_dirs is not a number"))?;
            Ok(Arc::new(Escape::new(
                r.i64("octaves") as usize,
                r.f64("b") as f32,
                r.f64("c") as f32,
                r.f64("s") as f32,
                r.f64("eb") as f32,
                r.f64("d") as f32,
                r.bool("chain"),
                r.f64("gain") as f32,
                dirs,
                integrator_of(r),
                sky_of(r)?,
            )))
        },
    )
}
