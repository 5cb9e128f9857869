//! Adaptive refinement of the ray grid (Levoy 1990, "Volume rendering by adaptive refinement").
//!
//! Rays sit on the pixel centres. A coarse level traces every `top`-th pixel in x and y; a block
//! of `s × s` pixels whose four corner rays differ, in shaded colour relative to their brightness
//! or in opacity, by at least `eps` gets the five rays of its midpoints traced and splits into
//! four blocks of `s/2`, down to the finest spacing `fine`. Every pixel then interpolates the
//! cloud's own radiance and its transmittance bilinearly from the corners of the smallest block
//! it lies in (the phase function is evaluated per ray, not per pixel: it varies by well under a
//! percent across a block) and adds the background along its own direction, so sky, sun disc
//! and ground stay sharp; a pixel that is itself a ray keeps that ray's value. Smooth cloud interiors and empty sky pay for one
//! ray per `top²` pixels, edges and detail for up to one per `fine²`.
//!
//! Screen tiles of `T × T` pixels are independent: each traces its own lattice including the
//! corner rays on its far edges (shared with the next tile, traced twice, to the same values), so
//! the image depends neither on the tile size nor on the thread count. With `eps = 0` every block
//! is refined and the image is the fixed-scale image at `fine`, bit for bit (tested).

use super::{Bins, Grid, Raster, TileState};
use crate::EyePass;
use glam::Vec4;
use nimbus_core::Image;
use rayon::prelude::*;

/// The levels of one frame: coarsest and finest ray spacing in pixels (`top` = `fine`·2^k) and
/// the contrast threshold.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Levels {
    pub top: usize,
    pub fine: usize,
    pub eps: f32,
}

/// Per-tile scratch: the `(T + 1)²` lattice of traced rays and the blocks.
struct Lattice {
    n1: usize,
    /// Per traced ray: the cloud's own radiance and the transmittance ([`EyePass::cloud`]).
    cloud: Vec<Vec4>,
    rgba: Vec<[f32; 4]>,
    traced: Vec<bool>,
    rays: Vec<(u32, u32)>,
    slots: Vec<usize>,
    blocks: Vec<(usize, usize)>,
    next: Vec<(usize, usize)>,
    /// The unrefined blocks (i, j, edge) that tile the tile's pixels.
    leaves: Vec<(usize, usize, usize)>,
}

impl Lattice {
    fn new(t: usize) -> Lattice {
        let n1 = t + 1;
        Lattice {
            n1,
            cloud: vec![Vec4::W; n1 * n1],
            rgba: vec![[0.0; 4]; n1 * n1],
            traced: vec![false; n1 * n1],
            rays: Vec::new(),
            slots: Vec::new(),
            blocks: Vec::new(),
            next: Vec::new(),
            leaves: Vec::new(),
        }
    }

    /// Queue the ray at lattice point (i, j) unless it is traced or queued already.
    fn want(&mut self, x0: usize, y0: usize, i: usize, j: usize) {
        let q = j * self.n1 + i;
        if !self.traced[q] {
            self.traced[q] = true;
            self.rays.push(((x0 + i) as u32, (y0 + j) as u32));
            self.slots.push(q);
        }
    }

    /// The contrast of block (i, j) of edge `s`: the largest spread of its corners' shaded
    /// colour channels relative to their largest mean brightness, or of their opacity.
    fn contrast(&self, i: usize, j: usize, s: usize) -> f32 {
        let n1 = self.n1;
        let c = [j * n1 + i, j * n1 + i + s, (j + s) * n1 + i, (j + s) * n1 + i + s].map(|q| self.rgba[q]);
        if c[1] == c[0] && c[2] == c[0] && c[3] == c[0] && shortcuts() {
            // Equal corners (e.g. all background): no spread, as the general case finds.
            return 0.0;
        }
        let (mut lo, mut hi) = (c[0], c[0]);
        let mut bright = 0.0f32;
        for p in &c {
            for ch in 0..4 {
                lo[ch] = lo[ch].min(p[ch]);
                hi[ch] = hi[ch].max(p[ch]);
            }
            bright = bright.max((p[0] + p[1] + p[2]) / 3.0);
        }
        let spread = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(hi[2] - lo[2]);
        (spread / bright.max(1e-30)).max(hi[3] - lo[3])
    }
}

/// Whether the shortcuts for empty tiles (here and in the fixed grid) and equal corners are on (tests turn them off to
/// compare with the full computation).
#[inline(always)]
pub(super) fn shortcuts() -> bool {
    #[cfg(test)]
    return !tests::FULL.load(std::sync::atomic::Ordering::Relaxed);
    #[cfg(not(test))]
    true
}

impl Raster {
    /// One image with adaptively refined rays at sub-pixel position `g.off` (`g.scale` is 1:
    /// the grid is the pixel grid) into every pixel of `img` (the camera's size); `bins` are
    /// binned for `t`-pixel tiles padded by `top + 1`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn refine_pass(
        &self,
        ep: &EyePass,
        bins: &Bins,
        g: &Grid,
        lv: Levels,
        t: usize,
        ntx: usize,
        img: &mut Image,
    ) {
        let b = ep.basis;
        let w = b.width as usize;
        let (ox, oy) = g.off;
        let flat_bg = ep.constant_background();
        img.data.par_chunks_mut(t * w).with_max_len(1).enumerate().for_each(|(ty, band)| {
            let mut st = TileState::new(0);
            let mut la = Lattice::new(t);
            let th = band.len() / w;
            let y0 = ty * t;
            for tx in 0..ntx {
                let x0 = tx * t;
                let tw = t.min(w - x0);
                if let (Some(bg), true) = (flat_bg, bins.is_empty(ty * ntx + tx) && shortcuts()) {
                    // No primitive reaches the tile: every ray would meet no cloud, and every
                    // pixel would be the constant background (as the all-clear blocks below).
                    for py in 0..th {
                        band[py * w + x0..py * w + x0 + tw].fill(bg);
                    }
                    continue;
                }
                self.refine_tile(ep, bins, g, lv, ty * ntx + tx, (x0, y0, tw, th), &mut st, &mut la);
                let n1 = la.n1;
                for &(i, j, l) in &la.leaves {
                    let q = j * n1 + i;
                    if l == 1 {
                        // A pixel that is its own ray (its far corners may be untraced).
                        band[j * w + x0 + i] = la.rgba[q];
                        continue;
                    }
                    let c = [la.cloud[q], la.cloud[q + l], la.cloud[q + l * n1], la.cloud[q + l * n1 + l]];
                    let (pw, ph) = (l.min(tw - i), l.min(th - j));
                    // A block whose corners met no cloud interpolates to no cloud (the lerps of
                    // equal values are exact): the constant background, when there is one.
                    if let (Some(bg), true) = (flat_bg, c.iter().all(|v| *v == Vec4::W)) {
                        for py in j..j + ph {
                            band[py * w + x0 + i..py * w + x0 + i + pw].fill(bg);
                        }
                        continue;
                    }
                    let inv = 1.0 / l as f32;
                    for py in j..j + ph {
                        let fy = (py - j) as f32 * inv;
                        for px in i..i + pw {
                            let out = &mut band[py * w + x0 + px];
                            if px == i && py == j {
                                *out = la.rgba[q];
                                continue;
                            }
                            let fx = (px - i) as f32 * inv;
                            // The cloud's radiance and transmittance interpolated; the background
                            // behind it along the pixel's own direction.
                            let v = c[0].lerp(c[1], fx).lerp(c[2].lerp(c[3], fx), fy);
                            let (x, y) = (x0 + px, y0 + py);
                            *out = ep.over_background_at(v, || b.dir(x as f32 + ox, y as f32 + oy));
                        }
                    }
                }
            }
        });
    }

    /// Trace one tile's lattice, coarse to fine, leaving in `la` the traced rays' integrals and
    /// shaded values and the leaf blocks.
    #[allow(clippy::too_many_arguments)]
    fn refine_tile(
        &self,
        ep: &EyePass,
        bins: &Bins,
        g: &Grid,
        lv: Levels,
        tile: usize,
        (x0, y0, tw, th): (usize, usize, usize, usize),
        st: &mut TileState,
        la: &mut Lattice,
    ) {
        let b = ep.basis;
        let (ox, oy) = g.off;
        la.traced.fill(false);
        la.leaves.clear();
        la.rays.clear();
        la.slots.clear();
        la.blocks.clear();
        // The coarse lattice: far enough to hold the far corners of the last pixels' blocks.
        let s = lv.top;
        let (ex, ey) = ((tw - 1) / s * s + s, (th - 1) / s * s + s);
        for j in (0..=ey).step_by(s) {
            for i in (0..=ex).step_by(s) {
                la.want(x0, y0, i, j);
            }
        }
        for j in (0..th).step_by(s) {
            for i in (0..tw).step_by(s) {
                la.blocks.push((i, j));
            }
        }
        let mut s = lv.top;
        loop {
            // Trace what the last level queued and shade it for the contrast test.
            self.trace(ep, bins, g, tile, &la.rays, st);
            for (r, &q) in la.slots.iter().enumerate() {
                let (x, y) = la.rays[r];
                // One phase evaluation per ray: its pixel value and, for the pixels interpolated
                // from it, the cloud part alone (`shade` is exactly `over_background ∘ cloud`).
                let dir = b.dir(x as f32 + ox, y as f32 + oy);
                la.cloud[q] = ep.cloud(st.acc[r], st.acc_dir[r], dir);
                la.rgba[q] = ep.over_background(la.cloud[q], dir);
            }
            la.rays.clear();
            la.slots.clear();
            if s <= lv.fine {
                la.leaves.extend(la.blocks.iter().map(|&(i, j)| (i, j, s)));
                break;
            }
            let hs = s / 2;
            la.next.clear();
            for k in 0..la.blocks.len() {
                let (i, j) = la.blocks[k];
                if la.contrast(i, j, s) < lv.eps {
                    la.leaves.push((i, j, s));
                    continue;
                }
                // The midpoints; at one ray per pixel the far-edge ones are other blocks' pixels,
                // which only those blocks' own refinement needs.
                let far = if hs == 1 { 3 } else { 5 };
                for (a, c) in [(i + hs, j), (i, j + hs), (i + hs, j + hs), (i + s, j + hs), (i + hs, j + s)]
                    .into_iter()
                    .take(far)
                {
                    la.want(x0, y0, a, c);
                }
                for (a, c) in [(i, j), (i + hs, j), (i, j + hs), (i + hs, j + hs)] {
                    if a < tw && c < th {
                        la.next.push((a, c));
                    }
                }
            }
            std::mem::swap(&mut la.blocks, &mut la.next);
            s = hs;
        }
    }
}

#[cfg(test)]
pub(super) mod tests {
    use crate::bench::{bench_camera, bench_scene, SceneKind};
    use crate::raster::Raster;
    use crate::{RenderInput, Renderer};
    use std::sync::atomic::{AtomicBool, Ordering};

    pub(in crate::raster) static FULL: AtomicBool = AtomicBool::new(false);

    #[test]
    fn empty_tile_and_equal_corner_shortcuts_change_no_pixel() {
        // Tiles no primitive reaches are filled with the constant background (refined and fixed
        // grids), so are the pixels of upsampled rows beyond the rays that met cloud (fixed
        // scale > 1), and blocks with equal corners count as flat without the spread loop: bit for
        // bit what tracing and testing them gives, on views with many empty tiles and with the
        // cloud at the edge.
        let (scene, light) = bench_scene(SceneKind::Many, 48).unwrap();
        for (w, dx) in [(96, 0.0), (160, 0.0), (128, 0.35)] {
            let mut cam = bench_camera(w);
            cam.origin.x += dx;
            cam.target.x += dx;
            let inp = RenderInput::new(&scene, Some(&light), &cam);
            let fixed = [1, 2, 3]
                .map(|scale| Raster { scale, ..Raster::default() })
                .into_iter()
                .chain([Raster { refine: 0.0, ..Raster::default() }]);
            for r in
                [0.02, 0.1, 0.5].map(|refine| Raster { refine, ..Raster::default() }).into_iter().chain(fixed)
            {
                let fast = r.render(&inp).unwrap();
                FULL.store(true, Ordering::Relaxed);
                let full = r.render(&inp).unwrap();
                FULL.store(false, Ordering::Relaxed);
                assert!(fast.data.iter().any(|p| p[3] > 0.1));
                assert!(fast.data.iter().any(|p| p[3] == 0.0));
                assert_eq!(fast, full, "{w} px, shift {dx}, {r:?}");
            }
        }
    }
}
