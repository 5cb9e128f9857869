//! `raster`: a tile-binned software rasteriser of view-aligned slices.
//!
//! Primitives are the slices z = (k + j)·Δz perpendicular to the camera's forward axis (the GPU
//! texture-slicing scheme of Kniss/Ikits, the CPU analogue of Harris's billboards), clipped to the
//! occupied parts of the volume:
//! 1. every occupied 8³ bin of the lit volume is projected; its screen rectangle and depth range
//!    are binned into square screen tiles (counting sort, CSR);
//! 2. per tile the bins' depth ranges are sorted and merged into disjoint slab intervals, so only
//!    slices that can meet cloud are visited, and tiles no bin touches show only the background;
//! 3. per tile, slice by slice front to back, every live pixel samples the lit volume where the
//!    slice crosses its ray (cell coordinates c = c_eye + (k + j)·Δz·D_pixel, one multiply-add),
//!    composites L += T·(1 − e^{−σ_t Δs})·a·L_s, T *= e^{−σ_t Δs} with Δs = Δz·|d|, and drops out
//!    of the tile's live list once T falls below `exit`;
//! 4. rows of tiles are scheduled dynamically across threads (rayon). Every pixel's result depends
//!    only on its own samples, so images do not depend on thread count.
//!
//! j is a per-pixel blue-noise-like jitter in [0, 1) (see [`crate::jitter`]), so slices do not
//! band.

use crate::{jitter, EyePass, RenderInput, Renderer};
use glam::{Vec3, Vec4};
use nimbus_core::geom::check_memory;
use nimbus_core::{Entry, Image, ParamKind, ParamSpec, PluginInfo, PluginKind, Result};
use rayon::prelude::*;
use std::sync::Arc;

/// The slice rasteriser; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Raster {
    /// Slice spacing Δz in units of the smallest cell edge.
    pub step: f32,
    /// Transmittance below which a pixel stops compositing.
    pub exit: f32,
    /// Screen tile edge in pixels.
    pub tile: usize,
    pub jitter: bool,
}

impl Default for Raster {
    fn default() -> Self {
        Raster { step: 1.0, exit: 0.002, tile: 16, jitter: true }
    }
}

pub(crate) fn entry() -> Entry<Arc<dyn Renderer>> {
    let d = Raster::default();
    Entry::new(
        PluginInfo {
            kind: PluginKind::Renderer,
            name: "raster".into(),
            doc: "software rasteriser of view-aligned slices binned into screen tiles (default, fast)".into(),
            params: vec![
                ParamSpec::float(
                    "step",
                    d.step as f64,
                    ParamKind::Float { min: 0.02, max: 16.0, min_open: false, max_open: false },
                    "slice spacing in cell edges (smaller: slower, more exact)",
                ),
                ParamSpec::float(
                    "exit",
                    d.exit as f64,
                    ParamKind::float(0.0, 0.5),
                    "early-exit transmittance",
                ),
                ParamSpec::int("tile", d.tile as i64, 4, 128, "screen tile edge in pixels"),
                ParamSpec::bool("jitter", d.jitter, "jitter slices per pixel against banding"),
            ],
        },
        |r| {
            Ok(Arc::new(Raster {
                step: r.f32("step"),
                exit: r.f32("exit"),
                tile: r.i64("tile") as usize,
                jitter: r.bool("jitter"),
            }) as Arc<dyn Renderer>)
        },
    )
}

/// Tile bins: for each tile, the depth ranges of the primitives overlapping it (CSR layout).
struct Bins {
    start: Vec<u32>,
    ranges: Vec<(f32, f32)>,
}

fn bin(ep: &EyePass, ts: usize, ntx: usize, nty: usize) -> Bins {
    let b = &ep.basis;
    let (w, h) = (b.width as f32, b.height as f32);
    // Projected screen rectangle (in tiles) and depth range per occupied bin.
    let prims: Vec<([usize; 4], (f32, f32))> = ep
        .lit
        .bins
        .iter()
        .filter_map(|bx| {
            let (mut x0, mut y0, mut x1, mut y1) =
                (f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY);
            let (mut z0, mut z1) = (f32::INFINITY, 0.0f32);
            let mut behind = false;
            for q in 0..8 {
                let p = Vec3::new(
                    if q & 1 == 0 { bx.min.x } else { bx.max.x },
                    if q & 2 == 0 { bx.min.y } else { bx.max.y },
                    if q & 4 == 0 { bx.min.z } else { bx.max.z },
                );
                z1 = z1.max((p - b.origin).dot(b.forward));
                match b.project(p) {
                    Some((x, y, z)) => {
                        x0 = x0.min(x);
                        x1 = x1.max(x);
                        y0 = y0.min(y);
                        y1 = y1.max(y);
                        z0 = z0.min(z);
                    }
                    None => behind = true,
                }
            }
            if z1 <= 0.0 {
                return None; // wholly behind the camera
            }
            if behind {
                // The box straddles the eye plane: its projection is unbounded.
                return Some(([0, 0, ntx - 1, nty - 1], (0.0, z1)));
            }
            if x1 < 0.0 || y1 < 0.0 || x0 > w || y0 > h {
                return None;
            }
            let t = |v: f32, n: usize| ((v.max(0.0) as usize) / ts).min(n - 1);
            Some(([t(x0, ntx), t(y0, nty), t(x1, ntx), t(y1, nty)], (z0, z1)))
        })
        .collect();
    let ntiles = ntx * nty;
    let mut count = vec![0u32; ntiles + 1];
    for (r, _) in &prims {
        for ty in r[1]..=r[3] {
            for tx in r[0]..=r[2] {
                count[ty * ntx + tx + 1] += 1;
            }
        }
    }
    for i in 0..ntiles {
        count[i + 1] += count[i];
    }
    let mut fill = count.clone();
    let mut ranges = vec![(0.0, 0.0); count[ntiles] as usize];
    for (r, z) in &prims {
        for ty in r[1]..=r[3] {
            for tx in r[0]..=r[2] {
                let t = ty * ntx + tx;
                ranges[fill[t] as usize] = *z;
                fill[t] += 1;
            }
        }
    }
    Bins { start: count, ranges }
}

/// Depth ranges → disjoint inclusive slice-index ranges [k0, k1] covering every lattice slice
/// (k + j)·Δz, j in [0, 1), that lies inside one of them.
fn slice_ranges(z: &mut [(f32, f32)], dz: f32, out: &mut Vec<(i64, i64)>) {
    out.clear();
    z.sort_by(|a, b| a.0.total_cmp(&b.0));
    for &(a, b) in z.iter() {
        let k0 = (a / dz).floor().max(0.0) as i64;
        let k1 = (b / dz).ceil().max(0.0) as i64;
        match out.last_mut() {
            Some(last) if k0 <= last.1 + 1 => last.1 = last.1.max(k1),
            _ => out.push((k0, k1)),
        }
    }
}

impl Renderer for Raster {
    fn name(&self) -> &str {
        "raster"
    }

    fn render(&self, input: &RenderInput) -> Result<Image> {
        let ep = EyePass::new(input, "raster")?;
        let b = ep.basis;
        let (w, h) = (b.width as usize, b.height as usize);
        check_memory((w * h * 16) as u64, "the framebuffer")?;
        let lit = &*ep.lit;
        let dz = self.step * lit.cell.min_element();
        let ts = self.tile.clamp(1, 1024);
        let (ntx, nty) = (w.div_ceil(ts), h.div_ceil(ts));
        let bins = bin(&ep, ts, ntx, nty);
        let c_eye = lit.to_cell(b.origin);
        let exit = self.exit;
        let mut img = Image::new(b.width, b.height);
        img.data.par_chunks_mut(ts * w).with_max_len(1).enumerate().for_each(|(ty, band)| {
            let n = ts * ts;
            let mut step = vec![Vec3::ZERO; n];
            let mut seg = vec![0.0f32; n];
            let mut jit = vec![0.0f32; n];
            let mut kmax = vec![0.0f32; n];
            let mut acc = vec![Vec4::W; n];
            let mut live: Vec<u16> = Vec::with_capacity(n);
            let mut zr: Vec<(f32, f32)> = Vec::new();
            let mut kr: Vec<(i64, i64)> = Vec::new();
            let rows = band.len() / w;
            for tx in 0..ntx {
                let t = ty * ntx + tx;
                let (x0, x1) = (tx * ts, ((tx + 1) * ts).min(w));
                let tw = x1 - x0;
                zr.clear();
                zr.extend_from_slice(&bins.ranges[bins.start[t] as usize..bins.start[t + 1] as usize]);
                slice_ranges(&mut zr, dz, &mut kr);
                live.clear();
                for ly in 0..rows {
                    for lx in 0..tw {
                        let p = ly * tw + lx;
                        acc[p] = Vec4::W;
                        if kr.is_empty() {
                            continue;
                        }
                        let (x, y) = ((x0 + lx) as u32, (ty * ts + ly) as u32);
                        let d = b.dir_unnormalized(x as f32 + 0.5, y as f32 + 0.5);
                        step[p] = dz * d * lit.inv_cell;
                        seg[p] = dz * d.length();
                        jit[p] = if self.jitter { jitter(input.seed, input.frame, x, y) } else { 0.5 };
                        kmax[p] = ep.ground_depth(d) / dz;
                        live.push(p as u16);
                    }
                }
                'slabs: for &(k0, k1) in &kr {
                    for k in k0..=k1 {
                        let kf = k as f32;
                        let mut ended = false;
                        for &p in &live {
                            let p = p as usize;
                            let kk = kf + jit[p];
                            if kk > kmax[p] {
                                continue;
                            }
                            let v = lit.sample(c_eye + kk * step[p]);
                            if v.x > 0.0 {
                                let tr = crate::lit::exp_neg(v.x * seg[p]);
                                let a = &mut acc[p];
                                let wgt = a.w * (1.0 - tr);
                                *a += Vec4::new(wgt * v.y, wgt * v.z, wgt * v.w, 0.0);
                                a.w *= tr;
                                ended |= a.w < exit;
                            }
                        }
                        if ended {
                            live.retain(|&p| acc[p as usize].w >= exit);
                            if live.is_empty() {
                                break 'slabs;
                            }
                        }
                    }
                }
                for ly in 0..rows {
                    for lx in 0..tw {
                        let (x, y) = ((x0 + lx) as f32 + 0.5, (ty * ts + ly) as f32 + 0.5);
                        band[ly * w + x0 + lx] = ep.shade(acc[ly * tw + lx], b.dir(x, y));
                    }
                }
            }
        });
        Ok(img)
    }
}
