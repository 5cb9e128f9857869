//! `march`: a per-pixel ray marcher over the same lit volume as `raster`.
//!
//! Per pixel: cull against the screen rectangle of the occupied region, clip the ray to the
//! occupied bounds, walk the scene's occupancy bricks with a 3D DDA (Amanatides–Woo) and sample
//! only inside bricks with a non-zero majorant, at t_k = (k + j)·Δt on a lattice fixed per ray (so
//! skipping never shifts samples), compositing each segment exactly for constant σ_t and stopping
//! once transmittance drops below `exit`. Rows are scheduled in small dynamic tiles of 4 rows.

use crate::{jitter_offset, jitter_with, EyePass, RenderInput, Renderer};
use glam::{Vec3, Vec4};
use nimbus_core::geom::check_memory;
use nimbus_core::{Entry, Error, Image, ParamKind, ParamSpec, PluginInfo, PluginKind, Result};
use rayon::prelude::*;
use std::sync::Arc;

/// The ray marcher; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct March {
    /// Step Δt in units of the smallest cell edge.
    pub step: f32,
    pub exit: f32,
    pub jitter: bool,
    /// Rays per pixel edge: n > 1 box-filters each pixel with n×n stratified sub-pixel rays.
    pub samples: usize,
}

/// The defaults are the `default` quality preset.
impl Default for March {
    fn default() -> Self {
        March { step: 1.0, exit: 0.002, jitter: true, samples: 1 }
    }
}

pub(crate) fn entry() -> Entry<Arc<dyn Renderer>> {
    let d = March::default();
    Entry::new(
        PluginInfo {
            kind: PluginKind::Renderer,
            name: "march".into(),
            doc: "ray marcher with occupancy-brick DDA skipping, jittered start and early exit".into(),
            params: vec![
                ParamSpec::float(
                    "step",
                    d.step as f64,
                    ParamKind::float(0.02, 16.0),
                    "step length in cell edges (smaller: slower, more exact)",
                ),
                ParamSpec::float(
                    "exit",
                    d.exit as f64,
                    ParamKind::float(0.0, 0.5),
                    "early-exit transmittance",
                ),
                ParamSpec::bool("jitter", d.jitter, "jitter the start of each ray against banding"),
                ParamSpec::int("samples", 1, 1, 8, "rays per pixel edge (n×n per pixel, box filter)"),
            ],
        },
        |r| {
            Ok(Arc::new(March {
                step: r.f32("step"),
                exit: r.f32("exit"),
                jitter: r.bool("jitter"),
                samples: r.i64("samples") as usize,
            }) as Arc<dyn Renderer>)
        },
    )
}

/// Rows per dynamically scheduled work item.
const ROWS: usize = 4;

impl Renderer for March {
    fn name(&self) -> &str {
        "march"
    }

    fn render(&self, input: &RenderInput) -> Result<Image> {
        let mut img = Image::new(0, 0);
        self.render_into(input, &mut img)?;
        Ok(img)
    }

    fn render_into(&self, input: &RenderInput, out: &mut Image) -> Result<()> {
        let ep = EyePass::new(input, "march")?;
        let b = ep.basis;
        let (w, h) = (b.width as usize, b.height as usize);
        check_memory((w * h * 16) as u64, "the framebuffer")?;
        let occ = &*input.scene.occupancy;
        let d = input.scene.density.dims;
        let ob = occ.brick;
        if occ.bdims.nx != d.nx.div_ceil(ob)
            || occ.bdims.ny != d.ny.div_ceil(ob)
            || occ.bdims.nz != d.nz.div_ceil(ob)
        {
            return Err(Error::new(format!(
                "occupancy bricks {} of {ob} cells do not cover the {d} density grid",
                occ.bdims
            ))
            .with_help("rebuild the occupancy (Occupancy::build) after changing the density grid"));
        }
        let lit = &*ep.lit;
        let dt = self.step * lit.cell.min_element();
        let bounds = lit.occupied;
        // Screen rectangle of the occupied region (whole screen if it straddles the eye plane).
        let rect = bounds.map(|bx| {
            let mut r = [f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
            for q in 0..8 {
                let p = Vec3::new(
                    if q & 1 == 0 { bx.min.x } else { bx.max.x },
                    if q & 2 == 0 { bx.min.y } else { bx.max.y },
                    if q & 4 == 0 { bx.min.z } else { bx.max.z },
                );
                match b.project(p) {
                    Some((x, y, _)) => r = [r[0].min(x), r[1].min(y), r[2].max(x), r[3].max(y)],
                    None => return [f32::NEG_INFINITY, f32::NEG_INFINITY, f32::INFINITY, f32::INFINITY],
                }
            }
            r
        });
        let e_eye = (b.origin - lit.bbox.min) * lit.inv_cell; // cell-edge coordinates
        let bd = [occ.bdims.nx as i64, occ.bdims.ny as i64, occ.bdims.nz as i64];
        let obf = ob as f32;
        let seed_j = jitter_offset(input.seed);
        crate::fit_image(out, b.width, b.height);
        crate::supersample(self.samples, w, h, input.frame, out, |(ox, oy), frame, img| {
            img.data.par_chunks_mut(ROWS * w).with_max_len(1).enumerate().for_each(|(band, out)| {
                for (n, px) in out.iter_mut().enumerate() {
                    let (x, y) = ((n % w) as u32, (band * ROWS + n / w) as u32);
                    let (fx, fy) = (x as f32 + ox, y as f32 + oy);
                    let dir = b.dir(fx, fy);
                    let mut acc = Vec4::W;
                    let mut acc_dir = Vec4::ZERO;
                    let inside = rect.is_some_and(|r| fx >= r[0] && fx <= r[2] && fy >= r[1] && fy <= r[3]);
                    if let (true, Some(bx)) = (inside, bounds) {
                        if let Some((ta, tb)) = bx.intersect(b.origin, dir) {
                            let tb = tb.min(ep.bg.ground_t(b.origin, dir).unwrap_or(f32::INFINITY));
                            let j = if self.jitter { jitter_with(seed_j, frame, x, y) } else { 0.5 };
                            let e_dir = dir * lit.inv_cell;
                            let acc = (&mut acc, &mut acc_dir);
                            march_ray(lit, occ, bd, obf, e_eye, e_dir, ta, tb, dt, j, self.exit, acc);
                        }
                    }
                    *px = ep.shade(acc, acc_dir, || dir);
                }
            });
        });
        Ok(())
    }
}

/// DDA over occupancy bricks between ray parameters `ta` and `tb` (cell-edge space: position
/// e(t) = e_eye + t·e_dir, brick b spans [b·brick, (b+1)·brick) per axis), sampling non-empty bricks.
#[allow(clippy::too_many_arguments)]
fn march_ray(
    lit: &crate::LitVolume,
    occ: &nimbus_density::Occupancy,
    bd: [i64; 3],
    ob: f32,
    e_eye: Vec3,
    e_dir: Vec3,
    ta: f32,
    tb: f32,
    dt: f32,
    j: f32,
    exit: f32,
    (acc, acc_dir): (&mut Vec4, &mut Vec4),
) {
    let e0 = e_eye + ta * e_dir;
    let mut cell = [0i64; 3];
    let mut t_next = [f32::INFINITY; 3];
    let mut t_delta = [f32::INFINITY; 3];
    let mut stepv = [0i64; 3];
    for a in 0..3 {
        cell[a] = ((e0[a] / ob).floor() as i64).clamp(0, bd[a] - 1);
        if e_dir[a] > 0.0 {
            stepv[a] = 1;
            t_delta[a] = ob / e_dir[a];
            t_next[a] = ta + (((cell[a] + 1) as f32) * ob - e0[a]) / e_dir[a];
        } else if e_dir[a] < 0.0 {
            stepv[a] = -1;
            t_delta[a] = -ob / e_dir[a];
            t_next[a] = ta + ((cell[a] as f32) * ob - e0[a]) / e_dir[a];
        }
    }
    let c_eye = e_eye - Vec3::splat(0.5);
    let mut t = ta;
    // Next lattice index at or after t.
    let mut k = ((t / dt) - j).ceil().max(0.0);
    while t < tb {
        let a = if t_next[0] <= t_next[1] && t_next[0] <= t_next[2] {
            0
        } else if t_next[1] <= t_next[2] {
            1
        } else {
            2
        };
        let t_exit = t_next[a].min(tb);
        let idx = ((cell[2] * bd[1] + cell[1]) * bd[0] + cell[0]) as usize;
        if occ.max[idx] > 0.0 {
            let seg = dt;
            loop {
                let ts = (k + j) * dt;
                if ts >= t_exit {
                    break;
                }
                let v = lit.sample(c_eye + ts * e_dir);
                if v.v.w > 0.0 {
                    crate::lit::composite(acc, acc_dir, &v, seg);
                    if acc.w < exit {
                        return;
                    }
                }
                k += 1.0;
            }
        } else {
            k = k.max(((t_exit / dt) - j).ceil());
        }
        t = t_exit;
        cell[a] += stepv[a];
        if cell[a] < 0 || cell[a] >= bd[a] {
            return;
        }
        t_next[a] += t_delta[a];
    }
}
