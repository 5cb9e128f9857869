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
use nimbus_density::occupancy::inflate;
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
#[derive(Debug, Clone)]
pub struct Tracker<'a> {
    grid: &'a DensityGrid,
    occ: &'a Occupancy,
    sigma_t: f32,
    min: Vec3,
    inv_h: Vec3,
    brick: f32,
    bdims: [i32; 3],
    /// Majorants of the dual cells (between cell centres, (n + 1)³ of them, the max of their 8
    /// corner values: an exact bound of the trilinear field there), used inside occupied
    /// bricks whose majorant optical depth is large; empty when not needed.
    dual: Vec<f32>,
    ddims: [i32; 3],
    /// World box of the occupied bricks (walks are clipped to it); `None` when all are empty.
    occupied: Option<Bbox>,
}

/// Brick majorant optical depth across one cell above which the dual-cell majorants are used
/// inside that brick (where a loose brick majorant would cost many null collisions).
const REFINE_TAU: f32 = 2.0;

/// A 3D DDA over a regular grid of `size`-wide cells in some coordinate frame.
struct Dda {
    cell: [i32; 3],
    step: [i32; 3],
    t_next: [f32; 3],
    t_delta: [f32; 3],
    dims: [i32; 3],
}

impl Dda {
    /// Start at parameter `t0`, where the ray is at `p0` (frame coordinates) moving by `b` per unit t.
    fn new(p0: Vec3, b: Vec3, t0: f32, size: f32, dims: [i32; 3]) -> Dda {
        let mut d =
            Dda { cell: [0; 3], step: [0; 3], t_next: [f32::INFINITY; 3], t_delta: [f32::INFINITY; 3], dims };
        for k in 0..3 {
            d.cell[k] = ((p0[k] / size).floor() as i32).clamp(0, dims[k] - 1);
            if b[k] > 0.0 {
                d.step[k] = 1;
                d.t_next[k] = t0 + ((d.cell[k] + 1) as f32 * size - p0[k]) / b[k];
                d.t_delta[k] = size / b[k];
            } else if b[k] < 0.0 {
                d.step[k] = -1;
                d.t_next[k] = t0 + (d.cell[k] as f32 * size - p0[k]) / b[k];
                d.t_delta[k] = -size / b[k];
            }
        }
        d
    }

    #[inline]
    fn t_exit(&self) -> f32 {
        self.t_next[0].min(self.t_next[1]).min(self.t_next[2])
    }

    #[inline]
    fn index(&self) -> usize {
        ((self.cell[2] * self.dims[1] + self.cell[1]) * self.dims[0] + self.cell[0]) as usize
    }

    /// Step across the nearest face; false when leaving the grid.
    #[inline]
    fn advance(&mut self) -> bool {
        let t = &self.t_next;
        let k = if t[0] <= t[1] && t[0] <= t[2] {
            0
        } else if t[1] <= t[2] {
            1
        } else {
            2
        };
        self.cell[k] += self.step[k];
        self.t_next[k] += self.t_delta[k];
        self.cell[k] >= 0 && self.cell[k] < self.dims[k]
    }
}

/// State of one walk.
struct Track {
    t: f32,
    out: Walk,
    want_t: bool,
    want_c: bool,
}

impl Track {
    /// Tentative collisions at rate `maj` from `self.t` to `t_end`; true when the walk is done.
    #[inline]
    fn segment(
        &mut self,
        tr: &Tracker,
        maj: f32,
        t_end: f32,
        a: Vec3,
        b: Vec3,
        rng: &mut SplitMix64,
    ) -> bool {
        if t_end <= self.t {
            return false;
        }
        if maj <= 0.0 {
            self.t = t_end;
            return false;
        }
        let inv_maj = 1.0 / maj;
        loop {
            let tn = self.t - (1.0 - rng.next_f32()).ln() * inv_maj;
            // Force progress where the step is below the f32 spacing of t.
            self.t = if tn > self.t { tn } else { f32::from_bits(self.t.to_bits() + 1) };
            if self.t >= t_end {
                self.t = t_end;
                return false;
            }
            self.out.steps += 1;
            let c = a + b * self.t - Vec3::splat(0.5);
            let r = (tr.sigma_t * tr.grid.sample_cell_coords(c) * inv_maj).min(1.0);
            if self.want_c && rng.next_f32() < r {
                self.out.collision = Some(self.t);
                self.want_c = false;
                if !self.want_t {
                    return true;
                }
            }
            if self.want_t {
                let mut x = self.out.transmittance * (1.0 - r);
                if x < T_RR {
                    x = if rng.next_f32() * T_RR < x { T_RR } else { 0.0 };
                }
                self.out.transmittance = x;
                if x == 0.0 {
                    self.want_t = false;
                    if !self.want_c {
                        return true;
                    }
                }
            }
        }
    }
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
        let mut tr = Tracker {
            grid,
            occ,
            sigma_t,
            min: grid.bbox.min,
            inv_h: h.recip(),
            brick: b as f32,
            bdims: [want[0] as i32, want[1] as i32, want[2] as i32],
            dual: Vec::new(),
            ddims: [d.nx as i32 + 1, d.ny as i32 + 1, d.nz as i32 + 1],
            occupied: occupied_box(grid, occ),
        };
        let hmax = h.max_element();
        if sigma_t * occ.global_max() * hmax > REFINE_TAU {
            tr.dual = dual_majorants(grid)?;
        }
        Ok(tr)
    }

    /// The same tracker without dual-cell refinement (brick majorants only), for comparison.
    pub fn bricks_only(mut self) -> Self {
        self.dual = Vec::new();
        self
    }

    /// Whether dual-cell majorants refine thick bricks.
    pub fn refined(&self) -> bool {
        !self.dual.is_empty()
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
        let out = Walk { transmittance: 1.0, collision: None, steps: 0 };
        let Some((t0, t1)) = self.occupied.and_then(|b| b.intersect(o, d)) else {
            return out;
        };
        if t1 <= t0 || self.sigma_t == 0.0 || !(want_t || want_collision) {
            return out;
        }
        // Cell space: cell i spans [i, i + 1); bricks are `brick` cells wide; dual cell m spans
        // [m − 0.5, m + 0.5), i.e. [m, m + 1) after a shift by 0.5.
        let a = (o - self.min) * self.inv_h;
        let b = d * self.inv_h;
        let mut w = Track { t: t0, out, want_t, want_c: want_collision };
        let mut bricks = Dda::new(a + b * t0, b, t0, self.brick, self.bdims);
        let thick = REFINE_TAU * self.inv_h.min_element();
        loop {
            let t_exit = bricks.t_exit().min(t1);
            let maj = self.sigma_t * self.occ.max[bricks.index()];
            if maj > 0.0 && t_exit > w.t {
                if maj > thick && !self.dual.is_empty() {
                    let mut cells = Dda::new(a + b * w.t + Vec3::splat(0.5), b, w.t, 1.0, self.ddims);
                    loop {
                        let te = cells.t_exit().min(t_exit);
                        let m = self.sigma_t * self.dual[cells.index()];
                        if w.segment(self, m, te, a, b, rng) {
                            return w.out;
                        }
                        if te >= t_exit || !cells.advance() {
                            break;
                        }
                    }
                } else if w.segment(self, maj, t_exit, a, b, rng) {
                    return w.out;
                }
            }
            w.t = w.t.max(t_exit);
            if t_exit >= t1 || !bricks.advance() {
                return w.out;
            }
        }
    }
}

/// World box of the bricks with a non-zero majorant (clipped to the grid's box).
fn occupied_box(grid: &DensityGrid, occ: &Occupancy) -> Option<Bbox> {
    let bd = occ.bdims;
    let (mut lo, mut hi) = ([usize::MAX; 3], [0usize; 3]);
    for k in 0..bd.nz {
        for j in 0..bd.ny {
            for i in 0..bd.nx {
                if occ.max[bd.index(i, j, k)] > 0.0 {
                    for (a, v) in [i, j, k].into_iter().enumerate() {
                        lo[a] = lo[a].min(v);
                        hi[a] = hi[a].max(v + 1);
                    }
                }
            }
        }
    }
    if lo[0] == usize::MAX {
        return None;
    }
    let n = grid.dims.as_array();
    let h = grid.bbox.cell_size(grid.dims);
    let b = occ.brick;
    let cell = |a: usize, v: usize| grid.bbox.min[a] + (v * b).min(n[a]) as f32 * h[a];
    let min = Vec3::new(cell(0, lo[0]), cell(1, lo[1]), cell(2, lo[2])).max(grid.bbox.min);
    let max = Vec3::new(cell(0, hi[0]), cell(1, hi[1]), cell(2, hi[2])).min(grid.bbox.max);
    // The full box when rounding would make the clipped one empty.
    Some(Bbox::new(min, max).unwrap_or(grid.bbox))
}

/// Dual-cell majorants of a grid (see [`Tracker`]), refusing absurd sizes before allocating.
pub(crate) fn dual_majorants(grid: &DensityGrid) -> Result<Vec<f32>> {
    let d = grid.dims;
    let (mx, my, mz) = (d.nx + 1, d.ny + 1, d.nz + 1);
    nimbus_core::geom::check_memory((mx * my * mz * 4) as u64, "the path tracer's dual-cell majorants")?;
    // Max over the corner pair (m − 1, m) per axis, clamped to the grid: separable passes.
    let pair = |m: usize, n: usize| (m.saturating_sub(1), m.min(n - 1));
    let mut ax = vec![0.0f32; mx * d.ny * d.nz];
    for k in 0..d.nz {
        for j in 0..d.ny {
            for m in 0..mx {
                let (i0, i1) = pair(m, d.nx);
                ax[(k * d.ny + j) * mx + m] = grid.at(i0, j, k).max(grid.at(i1, j, k));
            }
        }
    }
    let mut ay = vec![0.0f32; mx * my * d.nz];
    for k in 0..d.nz {
        for m in 0..my {
            let (j0, j1) = pair(m, d.ny);
            for i in 0..mx {
                ay[(k * my + m) * mx + i] = ax[(k * d.ny + j0) * mx + i].max(ax[(k * d.ny + j1) * mx + i]);
            }
        }
    }
    let mut out = vec![0.0f32; mx * my * mz];
    for m in 0..mz {
        let (k0, k1) = pair(m, d.nz);
        for j in 0..my {
            for i in 0..mx {
                // Raised past the few ulps a float trilinear sample can overshoot its corners.
                out[(m * my + j) * mx + i] =
                    inflate(ay[(k0 * my + j) * mx + i].max(ay[(k1 * my + j) * mx + i]));
            }
        }
    }
    Ok(out)
}
