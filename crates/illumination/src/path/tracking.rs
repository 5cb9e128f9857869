//! Free-flight sampling through the density grid: a DDA over the occupancy bricks, and inside
//! each brick delta tracking (Woodcock) and ratio tracking against the brick's majorant
//! σ̄ = sigma_t · max density of the brick (the occupancy maxima are dilated by one cell, so they
//! bound every trilinear sample in the brick).
//!
//! One walk can do both at once: at each tentative collision (rate σ̄) the ratio-tracking
//! transmittance is multiplied by 1 − σ/σ̄, and the first tentative collision accepted with
//! probability σ/σ̄ is the delta-tracking collision. Each estimate is unbiased on its own.

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Error, Result};
use nimbus_density::{DensityGrid, Occupancy};

/// Below this ratio-tracking transmittance, Russian roulette: survive with probability T/T_RR
/// and continue with T = T_RR (unbiased; T never exceeds 1, so variance stays bounded).
const T_RR: f32 = 0.05;

/// Outcome of a walk along a ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Walk {
    /// Ratio-tracking estimate of the transmittance to the box exit (1 when not requested).
    pub transmittance: f32,
    /// Distance to the first real (delta-tracking) collision, if one was requested and found.
    pub collision: Option<f32>,
    /// Tentative collisions visited (cost measure).
    pub steps: u32,
}

/// Tracking through one density grid with its occupancy majorants.
#[derive(Debug, Clone, Copy)]
pub struct Tracker<'a> {
    grid: &'a DensityGrid,
    occ: &'a Occupancy,
    bbox: Bbox,
    sigma_t: f32,
    min: Vec3,
    inv_h: Vec3,
    brick: f32,
    bdims: [i32; 3],
}

impl<'a> Tracker<'a> {
    pub fn new(grid: &'a DensityGrid, occ: &'a Occupancy, sigma_t: f32) -> Result<Tracker<'a>> {
        let d = grid.dims;
        let b = occ.brick.max(1);
        let want = [d.nx.div_ceil(b), d.ny.div_ceil(b), d.nz.div_ceil(b)];
        if occ.bdims.as_array() != want || occ.max.len() != occ.bdims.cells() {
            return Err(Error::new(format!(
                "occupancy bricks {} (brick {b}) do not match the {} density grid",
                occ.bdims, d
            ))
            .with_help("rebuild the occupancy from the current density grid (Occupancy::build)"));
        }
        if !(sigma_t.is_finite() && sigma_t >= 0.0) {
            return Err(Error::new(format!("sigma_t = {sigma_t} must be finite and >= 0")));
        }
        let h = grid.bbox.cell_size(d);
        Ok(Tracker {
            grid,
            occ,
            bbox: grid.bbox,
            sigma_t,
            min: grid.bbox.min,
            inv_h: h.recip(),
            brick: b as f32,
            bdims: [want[0] as i32, want[1] as i32, want[2] as i32],
        })
    }

    /// σ_t at a world point (zero outside the box).
    pub fn sigma_at(&self, p: Vec3) -> f32 {
        self.sigma_t * self.grid.sample(p)
    }

    /// Ratio-tracking transmittance from `o` along unit `d` to the box exit.
    pub fn transmittance(&self, o: Vec3, d: Vec3, rng: &mut SplitMix64) -> f32 {
        self.walk(o, d, true, false, rng).transmittance
    }

    /// Walk from `o` along unit `d`: ratio tracking when `want_t`, delta tracking when
    /// `want_collision` (stops at the collision unless `want_t`).
    pub fn walk(&self, o: Vec3, d: Vec3, want_t: bool, want_collision: bool, rng: &mut SplitMix64) -> Walk {
        let mut out = Walk { transmittance: 1.0, collision: None, steps: 0 };
        let Some((t0, t1)) = self.bbox.intersect(o, d) else {
            return out;
        };
        if t1 <= t0 || self.sigma_t == 0.0 {
            return out;
        }
        let mut want_t = want_t;
        let mut want_c = want_collision;
        // Cell space: cell i spans [i, i + 1); brick coordinates are cell / brick.
        let a = (o - self.min) * self.inv_h;
        let b = d * self.inv_h;
        let p0 = a + b * t0;
        let mut ib = [0i32; 3];
        let mut step = [0i32; 3];
        let mut t_next = [f32::INFINITY; 3];
        let mut t_delta = [f32::INFINITY; 3];
        for k in 0..3 {
            let q = (p0[k] / self.brick).floor();
            ib[k] = (q as i32).clamp(0, self.bdims[k] - 1);
            if b[k] > 0.0 {
                step[k] = 1;
                t_next[k] = t0 + (((ib[k] + 1) as f32) * self.brick - p0[k]) / b[k];
                t_delta[k] = self.brick / b[k];
            } else if b[k] < 0.0 {
                step[k] = -1;
                t_next[k] = t0 + ((ib[k] as f32) * self.brick - p0[k]) / b[k];
                t_delta[k] = -self.brick / b[k];
            }
        }
        let bd = self.bdims;
        let mut t = t0;
        loop {
            let t_exit = t_next[0].min(t_next[1]).min(t_next[2]).min(t1);
            let idx = ((ib[2] * bd[1] + ib[1]) * bd[0] + ib[0]) as usize;
            let maj = self.sigma_t * self.occ.max[idx];
            if maj > 0.0 && t_exit > t {
                let inv_maj = 1.0 / maj;
                loop {
                    let dt = -(1.0 - rng.next_f32()).ln() * inv_maj;
                    let tn = t + dt;
                    // Force progress where the step is below the f32 spacing of t.
                    t = if tn > t { tn } else { f32::from_bits(t.to_bits() + 1) };
                    if t >= t_exit {
                        break;
                    }
                    out.steps += 1;
                    let c = a + b * t - Vec3::splat(0.5);
                    let r = (self.sigma_t * self.grid.sample_cell_coords(c) * inv_maj).min(1.0);
                    if want_c && rng.next_f32() < r {
                        out.collision = Some(t);
                        want_c = false;
                        if !want_t {
                            return out;
                        }
                    }
                    if want_t {
                        let mut tr = out.transmittance * (1.0 - r);
                        if tr < T_RR {
                            tr = if rng.next_f32() * T_RR < tr { T_RR } else { 0.0 };
                        }
                        out.transmittance = tr;
                        if tr == 0.0 {
                            want_t = false;
                            if !want_c {
                                return out;
                            }
                        }
                    }
                }
            }
            t = t_exit;
            if t_exit >= t1 {
                return out;
            }
            // Advance to the neighbouring brick across the nearest face.
            let k = if t_next[0] <= t_next[1] && t_next[0] <= t_next[2] {
                0
            } else if t_next[1] <= t_next[2] {
                1
            } else {
                2
            };
            ib[k] += step[k];
            if ib[k] < 0 || ib[k] >= bd[k] {
                return out;
            }
            t_next[k] += t_delta[k];
        }
    }
}
