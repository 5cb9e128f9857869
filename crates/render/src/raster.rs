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
//! j is a per-pixel blue-noise-like jitter in [0, 1) (see [`crate::jitter`]; by default only where
//! pixels average several rays, [`Raster::jitters`]; otherwise ½), so slices do not
//! band.

pub mod refine;

use crate::lit::Corner;
use crate::{EyePass, RenderInput, Renderer};
use glam::{Vec3, Vec3A, Vec4};
use nimbus_core::geom::check_memory;
use nimbus_core::{Entry, Image, ParamKind, ParamSpec, PluginInfo, PluginKind, Result};
use rayon::prelude::*;
use refine::Levels;
use std::sync::Arc;

/// The slice rasteriser; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Raster {
    /// Slice spacing Δz in units of the smallest cell edge; 0 chooses from the projected cell
    /// size ([`Raster::auto_step`]).
    pub step: f32,
    /// Transmittance below which a pixel stops compositing.
    pub exit: f32,
    /// Screen tile edge in pixels.
    pub tile: usize,
    /// Per-pixel slice jitter against banding ([`Jitter`]).
    pub jitter: Jitter,
    /// Volume sampling scale: 1 samples every pixel, s > 1 one ray per s×s block with bilinear
    /// upsampling of the rays' cloud radiance and transmittance (the phase function evaluated
    /// per ray, the background per pixel); 0 chooses from the projected cell size
    /// (`Raster::sampling`).
    pub scale: usize,
    /// Rays per pixel edge: n > 1 box-filters each pixel with n×n stratified sub-pixel rays.
    pub samples: usize,
    /// Adaptive refinement threshold (with the auto scale): blocks whose corner rays differ
    /// by at least this much in relative colour or in opacity get finer rays ([`refine`]);
    /// 0 traces the fixed auto-scale grid.
    pub refine: f32,
}

/// When [`Raster`] jitters its slices per pixel (the offset j of the module docs; otherwise j = ½).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Jitter {
    /// Where rays are upsampled or averaged: the finest rays more than one pixel apart, or
    /// `samples` > 1 ([`Raster::jitters`]).
    Auto,
    On,
    Off,
}

/// The defaults are the `default` quality preset.
impl Default for Raster {
    fn default() -> Self {
        Raster { step: 0.0, exit: 0.002, tile: 8, jitter: Jitter::Auto, scale: 0, samples: 1, refine: 0.1 }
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
                    ParamKind::Float { min: 0.0, max: 16.0, min_open: false, max_open: false },
                    "slice spacing in cell edges, 0 or 0.02 to 16 (smaller: slower, more exact; 0 = auto: 3 for cells <= 3 px wide, 2 for close views and optically thick cells)",
                ),
                ParamSpec::float(
                    "exit",
                    d.exit as f64,
                    ParamKind::float(0.0, 0.5),
                    "early-exit transmittance",
                ),
                ParamSpec::int("tile", d.tile as i64, 4, 128, "screen tile edge in pixels"),
                ParamSpec::choice(
                    "jitter",
                    "auto",
                    &["auto", "on", "off"],
                    "jitter slices per pixel against banding (auto: where rays are upsampled or supersampled; true/false = on/off)",
                ),
                ParamSpec::int(
                    "scale",
                    d.scale as i64,
                    0,
                    4,
                    "one volume ray per scale×scale pixels, upsampled (0: from the projected cell size)",
                ),
                ParamSpec::int("samples", 1, 1, 8, "rays per pixel edge (n×n per pixel, box filter)"),
                ParamSpec::float(
                    "refine",
                    d.refine as f64,
                    ParamKind::float(0.0, 1.0),
                    "adaptive refinement threshold with scale 0: relative contrast that earns finer rays (0: off)",
                ),
            ],
        },
        |r| {
            let step = r.f32("step");
            if step > 0.0 && step < 0.02 {
                return Err(nimbus_core::Error::new(format!("raster step = {step} is below 0.02 cell edges"))
                    .with_help("use 0 (auto) or a spacing of at least 0.02 cells"));
            }
            Ok(Arc::new(Raster {
                step,
                exit: r.f32("exit"),
                tile: r.i64("tile") as usize,
                jitter: match r.text("jitter") {
                    "on" => Jitter::On,
                    "off" => Jitter::Off,
                    _ => Jitter::Auto,
                },
                scale: r.i64("scale") as usize,
                samples: r.i64("samples") as usize,
                refine: r.f32("refine"),
            }) as Arc<dyn Renderer>)
        },
    )
}

/// Tile bins: for each tile, the depth ranges of the primitives overlapping it (CSR layout).
pub(crate) struct Bins {
    start: Vec<u32>,
    ranges: Vec<(f32, f32)>,
}

impl Bins {
    /// Whether no primitive overlaps tile `t` (its rays meet no cloud).
    fn is_empty(&self, t: usize) -> bool {
        self.start[t] == self.start[t + 1]
    }
}

/// `pad` widens every primitive's screen rectangle by that many pixels (for tiles whose rays
/// reach past their own pixels).
fn bin(ep: &EyePass, ts: usize, ntx: usize, nty: usize, pad: usize) -> Bins {
    let pad = pad as f32;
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
            if x1 < -pad || y1 < -pad || x0 > w + pad || y0 > h + pad {
                return None;
            }
            let t = |v: f32, n: usize| ((v.max(0.0) as usize) / ts).min(n - 1);
            Some(([t(x0 - pad, ntx), t(y0 - pad, nty), t(x1 + pad, ntx), t(y1 + pad, nty)], (z0, z1)))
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

/// The `i`-th smallest of `v` (reorders `v`).
fn nth(v: &mut [f32], i: usize) -> f32 {
    *v.select_nth_unstable_by(i, |a, b| a.total_cmp(b)).1
}

/// Mutable references to two distinct elements `p` ≠ `q` of `v`.
#[inline(always)]
fn two<T>(v: &mut [T], p: usize, q: usize) -> (&mut T, &mut T) {
    debug_assert_ne!(p, q);
    if p < q {
        let (a, b) = v.split_at_mut(q);
        (&mut a[p], &mut b[0])
    } else {
        let (a, b) = v.split_at_mut(p);
        (&mut b[0], &mut a[q])
    }
}

/// The rays of a `tw × th` rectangle of the sample grid at (x0, y0), row-major.
fn rect_rays(x0: usize, y0: usize, tw: usize, th: usize, rays: &mut Vec<(u32, u32)>) {
    rays.clear();
    for y in y0..y0 + th {
        rays.extend((x0..x0 + tw).map(|x| (x as u32, y as u32)));
    }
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

/// Per-tile pixel state, reused across the tiles of a band.
pub(crate) struct TileState {
    step: Vec<Vec3A>,
    inv_step: Vec<Vec3A>,
    seg: Vec<f32>,
    jit: Vec<f32>,
    /// Lattice positions beyond the ground, and before which the pixel sits in an empty brick.
    kmax: Vec<f32>,
    kskip: Vec<f32>,
    acc: Vec<Vec4>,
    acc_dir: Vec<Vec4>,
    live: Vec<u16>,
    /// The live rays' per-slice values in lanes (the AVX2 kernel's form of `live`).
    lanes: crate::lit::Lanes,
    /// The live pixels' located samples of the current slice.
    at: Vec<(u16, Corner)>,
    zr: Vec<(f32, f32)>,
    kr: Vec<(i64, i64)>,
}

impl TileState {
    /// Room for `n` rays (at most 65 536: live lists hold u16 indices).
    fn fit(&mut self, n: usize) {
        assert!(n <= 1 << 16, "a tile traces at most 65 536 rays");
        if self.acc.len() < n {
            *self = TileState::new(n);
        }
    }

    pub(crate) fn new(n: usize) -> TileState {
        TileState {
            step: vec![Vec3A::ZERO; n],
            inv_step: vec![Vec3A::ZERO; n],
            seg: vec![0.0; n],
            jit: vec![0.0; n],
            kmax: vec![0.0; n],
            kskip: vec![0.0; n],
            acc: vec![Vec4::W; n],
            acc_dir: vec![Vec4::ZERO; n],
            live: Vec::with_capacity(n),
            lanes: Default::default(),
            at: Vec::with_capacity(n),
            zr: Vec::new(),
            kr: Vec::new(),
        }
    }
}

/// The sample grid: `nx × ny` rays through image points (X + off.0)·scale, (Y + off.1)·scale.
pub(crate) struct Grid {
    nx: usize,
    ny: usize,
    scale: f32,
    /// Slice spacing (world units along the forward axis).
    dz: f32,
    /// Sub-pixel position of the rays in [0, 1)² (0.5, 0.5: pixel centres).
    off: (f32, f32),
    /// Jitter frame index (distinct per supersampling pass).
    frame: u64,
    /// Whether this pass jitters its slices ([`Raster::jitters`]).
    jitter: bool,
}

impl Raster {
    /// Volume-sampling scale and slice spacing Δz (world units) for this frame, judged from the
    /// depths of the occupied 8³ bins in front of the camera.
    ///
    /// Scale: `scale` when set, else the largest s ≤ [`Raster::SCALE_MAX`] that still puts
    /// [`Raster::RAYS_PER_CELL`] volume rays across one cell edge at the far tenth of the cloud
    /// (the 90th percentile of the bins' depths), so nine tenths of the cloud get at least that
    /// (the grid needs 1 by Nyquist): a 128³ grid filling a 512² view gets s = 2, a 256³ one
    /// s = 1. Why these values (bench-notes/render.md, session 8): at ≈ 2 pixels per cell (the
    /// Table 2 128³ frames) rays every 2 pixels cost 27–44 % less than the former rule's
    /// (1.4 rays at the median depth: rays every pixel, refined from 2) at no loss of accuracy
    /// against the converged march; 1 ray at the *median* depth left the far half of a deep
    /// scene below Nyquist (the bench's 24-cloud 128³ frame 0.40 → 0.61 %); s = 4 (64³ frames)
    /// was no faster than s = 3 with refinement and less accurate. (A floor of s = 2 down to
    /// 0.7 rays per cell edge was measured and rejected: it moves the Mitsuba check of `raster`
    /// default from 2.7 % to 3.3 %.) The refinement's coarsest level is judged at the median
    /// depth (see below).
    ///
    /// Δz = `step` × max(smallest cell edge, ray spacing s·pixel there): along the rays the volume
    /// is sampled no more finely than across them, so once the grid is finer than the rays (e.g.
    /// 512³ at 512²) the slice count follows the image's sampling, not the grid.
    pub(crate) fn sampling(&self, ep: &EyePass) -> (usize, f32, Option<Levels>) {
        let b = &ep.basis;
        let cell = ep.lit.cell.min_element();
        // A bin's centre depth along the view axis and its half extent along it.
        let f_abs = b.forward.abs();
        let span = |bx: &nimbus_core::Bbox| {
            ((0.5 * (bx.min + bx.max) - b.origin).dot(b.forward), (0.5 * (bx.max - bx.min)).dot(f_abs))
        };
        let mut depths: Vec<f32> = ep.lit.bins.iter().map(|bx| span(bx).0).filter(|z| *z > 0.0).collect();
        if depths.is_empty() {
            return (
                self.scale.max(1),
                if self.step > 0.0 { self.step } else { Raster::STEP_NEAR } * cell,
                None,
            );
        }
        // World size of one pixel at depth z.
        let pixel = |z: f32| z.max(cell) * 2.0 * b.tan_half / b.height as f32;
        let n = depths.len();
        let px = pixel(nth(&mut depths, n / 2));
        let ppc = cell / px;
        let ppc_far = cell / pixel(nth(&mut depths, (n * 9 / 10).min(n - 1)));
        let s = if self.scale > 0 {
            self.scale
        } else {
            ((ppc_far / Raster::RAYS_PER_CELL) as usize).clamp(1, Raster::SCALE_MAX)
        };
        // Adaptive refinement (auto scale only): the finest spacing is the auto scale, the
        // coarsest the largest s·2^k ≤ 16 that keeps 0.7 rays per cell edge.
        let mut top = s;
        while 2 * top <= 16 && (2 * top) as f32 <= ppc / 0.7 {
            top *= 2;
        }
        let levels = (self.scale == 0 && self.refine > 0.0 && top > s).then_some(Levels {
            top,
            fine: s,
            eps: self.refine,
        });
        let step = if self.step > 0.0 {
            self.step
        } else {
            // The near tenth of the cloud decides, judged by the near face of each bin in
            // front of the camera, so a camera inside or close to a cloud keeps the finer
            // slices wherever it looks.
            let mut near: Vec<f32> = ep
                .lit
                .bins
                .iter()
                .filter_map(|bx| {
                    let (zc, r) = span(bx);
                    (zc + r > 0.0).then_some((zc - r).max(0.0))
                })
                .collect();
            let q = near.len() / 10;
            let z = nth(&mut near, q);
            Raster::auto_step(cell / pixel(z), ep.lit.sigma_max * cell)
        };
        // Rays farther apart than a cell stretch the slices to their spacing, but only up to a
        // sixteenth of the cloud's depth: on a tiny image or under a very wide fov a pixel spans
        // most of the cloud, and slices that far apart step over it (a 2×2 view of a box full
        // of cloud showed none). And the stretched spacing keeps the auto rule's bound of one
        // optical depth per slice (nor below STEP_NEAR cells), which the stretch used to exceed.
        let ray = s as f32 * px;
        if ray <= cell {
            return (s, step * cell, levels);
        }
        let (lo, hi) = ep.lit.bins.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), bx| {
            let (zc, r) = span(bx);
            (lo.min(zc - r), hi.max(zc + r))
        });
        let stretch = ray.min(((hi - lo) / Raster::DEPTH_SLICES).max(cell));
        let mut dz = step * stretch;
        if self.step <= 0.0 && ep.lit.sigma_max > 0.0 {
            dz = dz.min((Raster::TAU_SLICE / ep.lit.sigma_max).max(Raster::STEP_NEAR * cell));
        }
        (s, dz, levels)
    }

    /// Slice spacing of the auto rule (`step` = 0), in cells, from the pixels a cell spans at
    /// the near tenth of the cloud and the largest optical depth of one cell, σ_max·h:
    /// [`Raster::STEP_FAR`] while a cell spans at most 3 pixels, [`Raster::STEP_NEAR`] from 6
    /// pixels on, linear in between, and never more than [`Raster::TAU_SLICE`] of optical depth
    /// per slice (nor below `STEP_NEAR`).
    ///
    /// Why (bench-notes/render.md, `examples/footprint`): seen from outside, slices 3 cells
    /// apart cost 20–40 % less and add at most 0.2 points of relative RMSE against the
    /// converged march (the bench and Table 2 frames stay below 0.7 %); once cells are many
    /// pixels wide (close-ups, cameras inside a cloud) the jitter grain of sparser slices
    /// shows, and where one slice spans an optical depth near 1 the point-sampled segments
    /// overestimate transmittance (Jensen: E\[e^{−x}\] ≥ e^{−E\[x\]}), a bias that grows with the
    /// spacing squared (the Mitsuba check: 2.7 % at 2 cells, 4.0 % at 3, its cells being 0.75
    /// optical depths thick).
    pub fn auto_step(pixels_per_cell: f32, cell_tau: f32) -> f32 {
        let t = ((pixels_per_cell - 3.0) / 3.0).clamp(0.0, 1.0);
        let footprint = Raster::STEP_FAR + t * (Raster::STEP_NEAR - Raster::STEP_FAR);
        let optical = if cell_tau > 0.0 { Raster::TAU_SLICE / cell_tau } else { f32::INFINITY };
        footprint.min(optical).max(Raster::STEP_NEAR)
    }

    /// Volume rays per cell edge the auto scale keeps at the far tenth of the cloud, and its
    /// largest ray spacing in pixels (`Raster::sampling`).
    pub const RAYS_PER_CELL: f32 = 0.9;
    pub const SCALE_MAX: usize = 3;

    /// Whether slices are jittered when the finest rays are `fine` pixels apart.
    ///
    /// `Auto` jitters only where a pixel averages several rays — upsampled from rays `fine` ≥ 2
    /// pixels apart, or box-filtered from `samples` > 1 — and there jittered slices average out
    /// (Table 2 128³ frames at s = 2: 0.41 % against the converged march jittered, 0.51 %
    /// without). At one ray per pixel jitter only trades banding for grain of the same size
    /// (the bench's 256³ frames: 0.146 / 0.058 / 0.122 % jittered, 0.145 / 0.058 / 0.099 %
    /// without), and its grain makes the refinement's contrast test split blocks for noise:
    /// unjittered, the 24-cloud 256³ frame costs 5–27 % less (bench-notes/render.md, session 8).
    /// Unjittered frames are also the same from frame to frame (no flicker).
    pub fn jitters(&self, fine: usize) -> bool {
        match self.jitter {
            Jitter::On => true,
            Jitter::Off => false,
            Jitter::Auto => fine >= 2 || self.samples >= 2,
        }
    }

    /// Largest optical depth of one slice under the auto spacing.
    pub const TAU_SLICE: f32 = 1.0;
    /// Slices the ray spacing may stretch the slice spacing down to, over the depth of the
    /// occupied bins (the auto sampling rule; docs/render.md, "Slice spacing").
    pub const DEPTH_SLICES: f32 = 16.0;

    /// Auto slice spacings (cells) for cells of at most 3 and at least 6 pixels.
    pub const STEP_FAR: f32 = 3.0;
    pub const STEP_NEAR: f32 = 2.0;

    /// Integrate the rays `rays` (sample-grid coordinates) of screen tile `t` into `st.acc[i]`,
    /// `st.acc_dir[i]` for ray i, with the AVX2 and F16C code path when the CPU has them (same IEEE
    /// operations, so the same image: no fused multiply-adds are introduced). That path locates
    /// the samples of eight rays at once ([`crate::lit::Lanes`]): −16 to −25 % of the eye
    /// pass's CPU time at 128³ and 256³ (bench-notes/render.md, session 10).
    pub(crate) fn trace(
        &self,
        ep: &EyePass,
        bins: &Bins,
        g: &Grid,
        t: usize,
        rays: &[(u32, u32)],
        st: &mut TileState,
    ) {
        st.fit(rays.len());
        #[cfg(target_arch = "x86_64")]
        {
            #[cfg(test)]
            let generic = tests::GENERIC.load(std::sync::atomic::Ordering::Relaxed);
            #[cfg(not(test))]
            let generic = false;
            if !generic
                && std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("f16c")
            {
                // SAFETY: the CPU supports AVX2 and F16C, checked just above.
                return unsafe { self.trace_avx2(ep, bins, g, t, rays, st) };
            }
        }
        // SAFETY: no AVX.
        unsafe { self.trace_body::<false>(ep, bins, g, t, rays, st) }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,f16c")]
    unsafe fn trace_avx2(
        &self,
        ep: &EyePass,
        bins: &Bins,
        g: &Grid,
        t: usize,
        rays: &[(u32, u32)],
        st: &mut TileState,
    ) {
        // SAFETY: the CPU has AVX2 (hence AVX) and F16C, this function's contract.
        unsafe { self.trace_body::<true>(ep, bins, g, t, rays, st) }
    }

    /// The ray kernel, specialised on whether the lit volume has the directional sky channels.
    ///
    /// # Safety
    /// With `AVX` the CPU must support AVX2 and F16C.
    #[inline(always)]
    unsafe fn trace_body<const AVX: bool>(
        &self,
        ep: &EyePass,
        bins: &Bins,
        g: &Grid,
        t: usize,
        rays: &[(u32, u32)],
        st: &mut TileState,
    ) {
        if ep.lit.has_sky_dir() {
            // SAFETY: passed on from this function's contract.
            unsafe { self.trace_kernel::<true, AVX>(ep, bins, g, t, rays, st) }
        } else {
            // SAFETY: as above.
            unsafe { self.trace_kernel::<false, AVX>(ep, bins, g, t, rays, st) }
        }
    }

    /// # Safety
    /// With `AVX` the CPU must support AVX2 and F16C.
    #[inline(always)]
    unsafe fn trace_kernel<const DIR: bool, const AVX: bool>(
        &self,
        ep: &EyePass,
        bins: &Bins,
        g: &Grid,
        t: usize,
        rays: &[(u32, u32)],
        st: &mut TileState,
    ) {
        let b = &ep.basis;
        let lit = &*ep.lit;
        let dz = g.dz;
        let c_eye = Vec3A::from(lit.to_cell(b.origin));
        let input = ep.input;
        st.zr.clear();
        st.zr.extend_from_slice(&bins.ranges[bins.start[t] as usize..bins.start[t + 1] as usize]);
        slice_ranges(&mut st.zr, dz, &mut st.kr);
        st.live.clear();
        let seed_j = crate::jitter_offset(input.seed);
        for (p, &(x, y)) in rays.iter().enumerate() {
            st.acc[p] = Vec4::W;
            st.acc_dir[p] = Vec4::ZERO;
            if st.kr.is_empty() {
                continue;
            }
            let d = b.dir_unnormalized((x as f32 + g.off.0) * g.scale, (y as f32 + g.off.1) * g.scale);
            let s = Vec3A::from(dz * d * lit.inv_cell);
            st.step[p] = s;
            st.inv_step[p] = s.recip();
            // In cells of the smallest edge h: the pool stores σ_t·h.
            st.seg[p] = dz * d.length() * lit.inv_h;
            st.jit[p] = if g.jitter { crate::jitter_with(seed_j, g.frame, x, y) } else { 0.5 };
            st.kmax[p] = ep.ground_depth(d) / dz;
            st.kskip[p] = f32::NEG_INFINITY;
            st.live.push(p as u16);
        }
        if AVX {
            st.lanes.clear();
            for &p in &st.live {
                let pu = p as usize;
                st.lanes.push(p, st.jit[pu], st.kmax[pu], st.step[pu], st.inv_step[pu]);
            }
            st.lanes.pad();
        }
        let exit = self.exit;
        let TileState { step, inv_step, seg, jit, kmax, kskip, acc, acc_dir, live, lanes, kr, at, .. } = st;
        'slabs: for &(k0, k1) in kr.iter() {
            for k in k0..=k1 {
                let kf = k as f32;
                // Locate every live pixel's sample first and prefetch it, then composite: the
                // cache misses of the whole slice overlap instead of one pixel's at a time.
                at.clear();
                if AVX {
                    // Eight rays per step, to the same corners and skips (lit/lanes.rs).
                    // SAFETY: the CPU has AVX2 (this function's contract).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        lit.locate_slice::<DIR>(c_eye, kf, lanes, at)
                    };
                } else {
                    for &p in live.iter() {
                        let pu = p as usize;
                        let kk = kf + jit[pu];
                        if kk > kmax[pu] || kk < kskip[pu] {
                            continue;
                        }
                        match lit.locate(c_eye + kk * step[pu], inv_step[pu]) {
                            Ok(c) => {
                                lit.prefetch::<DIR>(&c);
                                at.push((p, c));
                            }
                            Err(m) => kskip[pu] = kk + m,
                        }
                    }
                }
                let mut ended = false;
                // Branch-free: σ_t = 0 composites as T·0 and T·1. Two rays at a time share one
                // vector of exponentials (the rays are distinct: a live list has no repeats).
                let mut rest = &at[..];
                #[cfg(target_arch = "x86_64")]
                if AVX {
                    // Four rays at a time with AVX2: eight exponentials in one vector.
                    let mut quads = at.chunks_exact(4);
                    for qd in &mut quads {
                        let p = [qd[0].0 as usize, qd[1].0 as usize, qd[2].0 as usize, qd[3].0 as usize];
                        // SAFETY: the CPU has AVX2 (this function's contract). No closures here:
                        // a closure body is compiled without this function's target features,
                        // so the AVX intrinsics inside `fetch_wide` would become calls.
                        let s = unsafe {
                            [
                                lit.fetch_wide::<DIR, AVX>(qd[0].1),
                                lit.fetch_wide::<DIR, AVX>(qd[1].1),
                                lit.fetch_wide::<DIR, AVX>(qd[2].1),
                                lit.fetch_wide::<DIR, AVX>(qd[3].1),
                            ]
                        };
                        let ds = [seg[p[0]], seg[p[1]], seg[p[2]], seg[p[3]]];
                        // SAFETY: as above; the rays of a slice's located list are distinct.
                        unsafe { crate::lit::composite_quad::<DIR>(acc, acc_dir, p, &s, ds) };
                        ended |= acc[p[0]].w < exit
                            || acc[p[1]].w < exit
                            || acc[p[2]].w < exit
                            || acc[p[3]].w < exit;
                    }
                    rest = quads.remainder();
                }
                let mut pairs = rest.chunks_exact(2);
                for pr in &mut pairs {
                    let (p, q) = (pr[0].0 as usize, pr[1].0 as usize);
                    // SAFETY: AVX only when the CPU has it (this function's contract).
                    let (v, u) =
                        unsafe { (lit.fetch_wide::<DIR, AVX>(pr[0].1), lit.fetch_wide::<DIR, AVX>(pr[1].1)) };
                    let (ap, aq) = two(acc, p, q);
                    let (dp, dq) = two(acc_dir, p, q);
                    crate::lit::composite_pair::<DIR>([ap, aq], [dp, dq], [&v, &u], [seg[p], seg[q]]);
                    ended |= acc[p].w < exit || acc[q].w < exit;
                }
                if let [(p, c)] = *pairs.remainder() {
                    let p = p as usize;
                    // SAFETY: as above.
                    let v = unsafe { lit.fetch_wide::<DIR, AVX>(c) };
                    crate::lit::composite_with::<DIR>(&mut acc[p], &mut acc_dir[p], &v, seg[p]);
                    ended |= acc[p].w < exit;
                }
                if ended {
                    // The AVX2 path reads its rays from the lanes only.
                    let none = if AVX {
                        lanes.retain(|p| acc[p as usize].w >= exit);
                        lanes.is_empty()
                    } else {
                        live.retain(|&p| acc[p as usize].w >= exit);
                        live.is_empty()
                    };
                    if none {
                        break 'slabs;
                    }
                }
            }
        }
    }
}

impl Renderer for Raster {
    fn name(&self) -> &str {
        "raster"
    }

    fn render(&self, input: &RenderInput) -> Result<Image> {
        let mut img = Image::new(0, 0);
        self.render_sampled(input, &mut img, Raster::sampling)?;
        Ok(img)
    }

    fn render_into(&self, input: &RenderInput, out: &mut Image) -> Result<()> {
        self.render_sampled(input, out, Raster::sampling)
    }
}

impl Raster {
    /// [`Renderer::render`] with the frame's sampling (scale, Δz, refinement levels) chosen by
    /// `sampling` (tests force levels with it).
    fn render_sampled(
        &self,
        input: &RenderInput,
        out: &mut Image,
        sampling: impl Fn(&Raster, &EyePass) -> (usize, f32, Option<Levels>),
    ) -> Result<()> {
        let ep = EyePass::new(input, "raster")?;
        let b = ep.basis;
        let (w, h) = (b.width as usize, b.height as usize);
        check_memory((w * h * 48) as u64, "the framebuffer")?;
        crate::fit_image(out, b.width, b.height);
        let (s, dz, levels) = sampling(self, &ep);
        // At most 128² rays per fixed-grid tile (the parameter's range), within TileState's limit.
        let ts = self.tile.clamp(1, 128);
        if let Some(lv) = levels {
            // Tiles of at least `ts` coarse blocks and 32 pixels (tiles trace their far-edge rays
            // twice), padded so those rays find their bins.
            // and at most 255 px, so a tile's (T + 1)² lattice fits TileState's 65 536 rays.
            let t = lv.top * ts.max(32usize.div_ceil(lv.top)).min(255 / lv.top);
            let (ntx, nty) = (w.div_ceil(t), h.div_ceil(t));
            let bins = bin(&ep, t, ntx, nty, lv.top + 1);
            crate::supersample(self.samples, w, h, input.frame, out, |off, frame, img| {
                let jitter = self.jitters(lv.fine);
                let g = Grid { nx: w, ny: h, scale: 1.0, dz, off, frame, jitter };
                self.refine_pass(&ep, &bins, &g, lv, t, ntx, img)
            });
            return Ok(());
        }
        let (ntx, nty) = (w.div_ceil(s).div_ceil(ts), h.div_ceil(s).div_ceil(ts));
        let bins = bin(&ep, ts * s, ntx, nty, 0);
        crate::supersample(self.samples, w, h, input.frame, out, |off, frame, img| {
            let jitter = self.jitters(s);
            let g = Grid { nx: w.div_ceil(s), ny: h.div_ceil(s), scale: s as f32, dz, off, frame, jitter };
            self.pass(&ep, &bins, &g, ts, ntx, img)
        });
        Ok(())
    }

    /// One image with rays at sub-pixel position `g.off`, into every pixel of `img` (the
    /// camera's size).
    fn pass(&self, ep: &EyePass, bins: &Bins, g: &Grid, ts: usize, ntx: usize, img: &mut Image) {
        let b = ep.basis;
        let (w, s) = (b.width as usize, g.scale as usize);
        let (ox, oy) = g.off;
        if s == 1 {
            // Shade straight from the tile accumulators.
            let flat_bg = ep.constant_background();
            img.data.par_chunks_mut(ts * w).with_max_len(1).enumerate().for_each(|(ty, band)| {
                let mut st = TileState::new(ts * ts);
                let mut rays = Vec::with_capacity(ts * ts);
                let th = band.len() / w;
                for tx in 0..ntx {
                    let x0 = tx * ts;
                    let tw = ts.min(w - x0);
                    if let (Some(bg), true) = (flat_bg, bins.is_empty(ty * ntx + tx) && refine::shortcuts()) {
                        // No primitive reaches the tile: `shade` of rays that met no cloud.
                        for ly in 0..th {
                            band[ly * w + x0..ly * w + x0 + tw].fill(bg);
                        }
                        continue;
                    }
                    rect_rays(x0, ty * ts, tw, th, &mut rays);
                    self.trace(ep, bins, g, ty * ntx + tx, &rays, &mut st);
                    for ly in 0..th {
                        for lx in 0..tw {
                            let dir = || b.dir((x0 + lx) as f32 + ox, (ty * ts + ly) as f32 + oy);
                            let q = ly * tw + lx;
                            band[ly * w + x0 + lx] = ep.shade(st.acc[q], st.acc_dir[q], dir);
                        }
                    }
                }
            });
            return;
        }
        // The coarse rays' cloud part (radiance and T, one phase evaluation per ray, as the
        // refinement does: across one block the phase varies by well under a percent), then
        // per pixel its bilinear interpolation over the background along the pixel's own
        // direction.
        let mut coarse = vec![Vec4::W; g.nx * g.ny];
        coarse.par_chunks_mut(ts * g.nx).with_max_len(1).enumerate().for_each(|(ty, band)| {
            let mut st = TileState::new(ts * ts);
            let mut rays = Vec::with_capacity(ts * ts);
            let th = band.len() / g.nx;
            for tx in 0..ntx {
                let x0 = tx * ts;
                let tw = ts.min(g.nx - x0);
                rect_rays(x0, ty * ts, tw, th, &mut rays);
                self.trace(ep, bins, g, ty * ntx + tx, &rays, &mut st);
                for ly in 0..th {
                    for lx in 0..tw {
                        let q = ly * tw + lx;
                        let (gx, gy) = ((x0 + lx) as f32 + ox, (ty * ts + ly) as f32 + oy);
                        let dir = b.dir(gx * g.scale, gy * g.scale);
                        band[ly * g.nx + x0 + lx] = ep.cloud(st.acc[q], st.acc_dir[q], dir);
                    }
                }
            }
        });
        let sf = s as f32;
        // Per column: the coarse pair and weight (the same for every row).
        let cols: Vec<(usize, usize, f32)> = (0..w)
            .map(|x| {
                let u = ((x as f32 + ox) / sf - ox).clamp(0.0, (g.nx - 1) as f32);
                let x0 = (u as usize).min(g.nx.saturating_sub(2));
                (x0, (x0 + 1).min(g.nx - 1), u - x0 as f32)
            })
            .collect();
        // Per coarse row, the first and last ray that met cloud (`None`: the row's pixels are
        // pure background). With a constant background a pixel whose four rays all met no
        // cloud interpolates (0, 0, 0, 1) exactly, which is the background over no cloud: such
        // pixels are filled without interpolating (the same values; most of a frame is sky).
        let spans: Vec<Option<(usize, usize)>> = coarse
            .chunks(g.nx)
            .map(|r| {
                let lo = r.iter().position(|a| *a != Vec4::W)?;
                Some((lo, r.iter().rposition(|a| *a != Vec4::W)?))
            })
            .collect();
        let flat_bg = ep.constant_background();
        img.data.par_chunks_mut(w).with_max_len(8).enumerate().for_each(|(y, row)| {
            let v = ((y as f32 + oy) / sf - oy).clamp(0.0, (g.ny - 1) as f32);
            let y0 = (v as usize).min(g.ny.saturating_sub(2));
            let y1 = (y0 + 1).min(g.ny - 1);
            let fy = v - y0 as f32;
            // The pixels [xa, xb) whose rays can hold cloud; with a constant background the
            // rest of the row is filled.
            let (mut xa, mut xb) = (0, w);
            if let (Some(bg), true) = (flat_bg, refine::shortcuts()) {
                let (lo, hi) = match (spans[y0], spans[y1]) {
                    (None, None) => {
                        row.fill(bg);
                        return;
                    }
                    (Some(a), None) | (None, Some(a)) => a,
                    (Some(a), Some(b)) => (a.0.min(b.0), a.1.max(b.1)),
                };
                // `cols` is monotone in x: pixels before xa use rays left of lo only, pixels
                // from xb on rays right of hi only.
                xa = cols.partition_point(|c| c.1 < lo);
                xb = cols.partition_point(|c| c.0 <= hi);
                row[..xa].fill(bg);
                row[xb..].fill(bg);
            }
            let (r0, r1) = (&coarse[y0 * g.nx..(y0 + 1) * g.nx], &coarse[y1 * g.nx..(y1 + 1) * g.nx]);
            for (x, (px, &(x0, x1, fx))) in row.iter_mut().zip(&cols).enumerate().skip(xa).take(xb - xa) {
                let v = r0[x0].lerp(r0[x1], fx).lerp(r1[x0].lerp(r1[x1], fx), fy);
                *px = ep.over_background_at(v, || b.dir(x as f32 + ox, y as f32 + oy));
            }
        });
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn auto_jitter_where_pixels_average_rays() {
        use super::{Jitter, Raster};
        let d = Raster::default();
        assert_eq!(d.jitter, Jitter::Auto);
        assert!(!d.jitters(1) && d.jitters(2) && d.jitters(3));
        assert!(Raster { samples: 2, ..d }.jitters(1));
        assert!(Raster { jitter: Jitter::On, ..d }.jitters(1));
        assert!(!Raster { jitter: Jitter::Off, ..d }.jitters(3));
        // The parameter: auto by default, booleans as on/off.
        let create = |v: Option<nimbus_core::Value>| {
            let mut p = nimbus_core::Params::new();
            if let Some(v) = v {
                p.insert("jitter", v);
            }
            let info = super::entry().info;
            info.resolve(&p).map(|r| r.text("jitter").to_string())
        };
        assert_eq!(create(None).unwrap(), "auto");
        assert_eq!(create(Some(nimbus_core::Value::Bool(false))).unwrap(), "off");
        assert_eq!(create(Some(nimbus_core::Value::Text("on".into()))).unwrap(), "on");
        assert!(create(Some(nimbus_core::Value::Text("sometimes".into()))).is_err());
    }

    #[test]
    fn auto_step_follows_footprint_and_optical_depth() {
        use super::Raster;
        // Thin cells: 3 up to 3 px per cell, 2 from 6 px, linear between, monotone.
        assert_eq!(Raster::auto_step(0.5, 0.1), 3.0);
        assert_eq!(Raster::auto_step(3.0, 0.1), 3.0);
        assert_eq!(Raster::auto_step(4.5, 0.1), 2.5);
        assert_eq!(Raster::auto_step(6.0, 0.1), 2.0);
        assert_eq!(Raster::auto_step(1e6, 0.1), 2.0);
        let mut last = f32::INFINITY;
        for k in 0..100 {
            let s = Raster::auto_step(k as f32 * 0.1, 0.2);
            assert!(s <= last && (2.0..=3.0).contains(&s));
            last = s;
        }
        // Thick cells: at most one optical depth per slice, never below 2 cells.
        assert_eq!(Raster::auto_step(1.0, 0.4), 2.5);
        assert_eq!(Raster::auto_step(1.0, 0.75), 2.0);
        assert_eq!(Raster::auto_step(1.0, 1e9), 2.0);
        // Empty or transparent volumes: the footprint alone.
        assert_eq!(Raster::auto_step(1.0, 0.0), 3.0);
    }

    use super::*;
    use crate::bench::{bench_camera, bench_scene, SceneKind};
    use nimbus_core::Camera;
    use nimbus_illumination::{LightVolume, VolumeScene};
    use std::sync::atomic::{AtomicBool, Ordering};

    pub(super) static GENERIC: AtomicBool = AtomicBool::new(false);

    #[test]
    fn avx2_path_is_bit_identical_to_the_generic_one() {
        let (scene, mut light) = bench_scene(SceneKind::Common, 24).unwrap();
        let cam = bench_camera(40);
        for with_dir in [false, true] {
            if with_dir {
                // A directional sky too (|sky_dir| = 0.3·sky), so its channels are compared.
                light.sky_dir = [0.3, -0.2, 0.1].map(|c| light.sky.iter().map(|s| c * s).collect());
            }
            let inp = RenderInput::new(&scene, Some(&light), &cam);
            for scale in [1, 2] {
                let r = Raster { scale, ..Raster::default() };
                let fast = r.render(&inp).unwrap();
                GENERIC.store(true, Ordering::Relaxed);
                let generic = r.render(&inp).unwrap();
                GENERIC.store(false, Ordering::Relaxed);
                assert!(fast.data.iter().any(|p| p[3] > 0.1));
                assert_eq!(fast, generic, "sky_dir {with_dir}, scale {scale}");
            }
        }
    }

    #[test]
    fn avx2_path_refines_like_the_generic_one() {
        let (scene, light, cam) = refine_scene();
        let inp = RenderInput::new(&scene, Some(&light), &cam);
        let fast = Raster::default().render(&inp).unwrap();
        GENERIC.store(true, Ordering::Relaxed);
        let generic = Raster::default().render(&inp).unwrap();
        GENERIC.store(false, Ordering::Relaxed);
        assert_eq!(fast, generic);
    }

    #[test]
    fn empty_space_skipping_changes_no_pixel() {
        // Skipping only passes over samples in empty bricks and bins, which composite nothing:
        // the image is bit for bit the one that visits every lattice sample (march too).
        for (kind, n) in [(SceneKind::Single, 40), (SceneKind::Many, 40), (SceneKind::Many, 72)] {
            let (scene, light) = bench_scene(kind, n).unwrap();
            let cam = bench_camera(48);
            let inp = RenderInput::new(&scene, Some(&light), &cam);
            let renderers: [Box<dyn Renderer>; 3] = [
                Box::new(Raster::default()),
                Box::new(Raster { scale: 1, step: 0.7, ..Raster::default() }),
                Box::new(crate::march::March::default()),
            ];
            for r in renderers {
                let skipping = r.render(&inp).unwrap();
                crate::lit::tests::NO_SKIP.store(true, Ordering::Relaxed);
                let every = r.render(&inp).unwrap();
                crate::lit::tests::NO_SKIP.store(false, Ordering::Relaxed);
                assert!(skipping.data.iter().any(|p| p[3] > 0.1));
                assert_eq!(skipping, every, "{r:?}");
            }
        }
    }

    #[test]
    fn render_into_reused_buffers_is_render() {
        // Every pixel is written whatever the buffer held: a reused buffer full of NaN, one of
        // another size and an empty one all give the fresh frame, for every raster path
        // (refined, fixed scale 1 and 2, supersampled) and for march.
        let (scene, light, cam) = refine_scene();
        let inp = RenderInput::new(&scene, Some(&light), &cam);
        let renderers: [Box<dyn Renderer>; 5] = [
            Box::new(Raster::default()),
            Box::new(Raster { scale: 1, ..Raster::default() }),
            Box::new(Raster { scale: 2, ..Raster::default() }),
            Box::new(Raster { samples: 2, ..Raster::default() }),
            Box::new(crate::march::March::default()),
        ];
        for r in renderers {
            let want = r.render(&inp).unwrap();
            assert!(want.data.iter().any(|p| p[3] > 0.1));
            let mut same = Image::new(cam.width, cam.height);
            same.data.fill([f32::NAN; 4]);
            for mut out in [same, Image::new(7, 3), Image::new(0, 0)] {
                r.render_into(&inp, &mut out).unwrap();
                assert_eq!(out, want, "{r:?}");
            }
        }
    }

    #[test]
    fn tile_size_changes_no_pixel() {
        // Every sample that meets cloud lies in an occupied bin whose projection covers its
        // pixel's tile, whatever the tile size; the slice lattice is global. So the tile edge is
        // a pure speed knob.
        let (scene, light) = bench_scene(SceneKind::Many, 48).unwrap();
        let cam = bench_camera(64);
        let inp = RenderInput::new(&scene, Some(&light), &cam);
        for scale in [1, 2] {
            let want = Raster { tile: 16, scale, ..Raster::default() }.render(&inp).unwrap();
            assert!(want.data.iter().any(|p| p[3] > 0.1));
            for tile in [4, 5, 8, 32] {
                let got = Raster { tile, scale, ..Raster::default() }.render(&inp).unwrap();
                assert_eq!(got, want, "tile {tile}, scale {scale}");
            }
        }
    }

    /// The single-cloud bench scene at 48³ seen so that a cell is ≈ 2 px (`fine` 1, `top` 2).
    fn refine_scene() -> (VolumeScene, LightVolume, Camera) {
        let (scene, light) = bench_scene(SceneKind::Many, 48).unwrap();
        (scene, light, bench_camera(96))
    }

    #[test]
    fn the_auto_levels_refine_where_a_cell_spans_pixels() {
        let (scene, light, cam) = refine_scene();
        let inp = RenderInput::new(&scene, Some(&light), &cam);
        let ep = EyePass::new(&inp, "raster").unwrap();
        let (s, _, lv) = Raster::default().sampling(&ep);
        let lv = lv.expect("refinement applies");
        assert_eq!((s, lv.fine), (1, 1));
        assert!(lv.top >= 2);
        assert!(Raster { refine: 0.0, ..Raster::default() }.sampling(&ep).2.is_none());
        assert!(Raster { scale: 1, ..Raster::default() }.sampling(&ep).2.is_none());
    }

    #[test]
    fn refining_every_block_is_the_one_ray_per_pixel_image() {
        // eps = 0 refines every block down to `fine` = 1: every pixel is its own ray, bit for
        // bit the fixed-scale image at scale 1 (same rays, same Δz, same shading).
        let (scene, light, cam) = refine_scene();
        let inp = RenderInput::new(&scene, Some(&light), &cam);
        let fixed = Raster { scale: 1, ..Raster::default() };
        let want = fixed.render(&inp).unwrap();
        assert!(want.data.iter().any(|p| p[3] > 0.1));
        for (top, tile) in [(2, 8), (4, 8), (8, 3)] {
            let r = Raster { tile, ..Raster::default() };
            let mut got = Image::new(0, 0);
            r.render_sampled(&inp, &mut got, |r, ep| {
                let (s, dz, _) = fixed.sampling(ep);
                assert_eq!(s, 1);
                let _ = r;
                (1, dz, Some(Levels { top, fine: 1, eps: 0.0 }))
            })
            .unwrap();
            assert_eq!(got, want, "top {top}, tile {tile}");
        }
    }

    #[test]
    fn refinement_is_close_to_the_fine_image() {
        // The default threshold against one ray per pixel: a fraction of a percent.
        let (scene, light, cam) = refine_scene();
        let inp = RenderInput::new(&scene, Some(&light), &cam);
        let fine = Raster { scale: 1, ..Raster::default() }.render(&inp).unwrap();
        let r = Raster::default();
        let got = r.render(&inp).unwrap();
        let e = crate::bench::rel_rmse(&got, &fine);
        assert!(e > 0.0 && e < 0.01, "relative RMSE {e}");
        // A huge threshold keeps only the coarse rays: visibly worse, so the test can fail.
        let coarse = Raster { refine: 1.0, ..r }.render(&inp).unwrap();
        assert!(crate::bench::rel_rmse(&coarse, &fine) > 2.0 * e);
    }

    #[test]
    fn refinement_keeps_a_varying_background_per_pixel() {
        // Interpolated pixels take the cloud's radiance and transmittance from their block and
        // the background (sky gradient, sun disc, ground with cloud shadows) along their own
        // direction, so the background stays as sharp as in the one-ray-per-pixel image.
        let (scene, light, mut cam) = refine_scene();
        cam.origin.z -= 0.4; // look up a little: sky gradient, sun disc and ground in view
        let mut inp = RenderInput::new(&scene, Some(&light), &cam);
        inp.background = crate::Background {
            sky: crate::Sky::Gradient {
                zenith: glam::Vec3::new(0.2, 0.3, 0.6),
                horizon: glam::Vec3::new(0.8, 0.8, 0.9),
                sun_radius: 3.0,
                sun_radiance: 50.0,
            },
            ground: Some(crate::Ground { height: scene.density.bbox.min.z, albedo: glam::Vec3::splat(0.3) }),
        };
        let fine = Raster { scale: 1, ..Raster::default() }.render(&inp).unwrap();
        let got = Raster::default().render(&inp).unwrap();
        // Over the whole image (sky and ground included), not only the cloud.
        let (mut e, mut n) = (0.0f64, 0.0f64);
        for (a, r) in got.data.iter().zip(&fine.data) {
            for c in 0..3 {
                e += ((a[c] - r[c]) as f64).powi(2);
                n += (r[c] as f64).powi(2);
            }
        }
        let rel = (e / n).sqrt();
        assert!(rel > 0.0 && rel < 0.01, "relative RMSE {rel}");
        // Where no ray met cloud the pixel is the background along its own direction, exactly
        // (an interpolated background would be off wherever the gradient or ground varies).
        let clear: Vec<_> =
            got.data.iter().zip(&fine.data).filter(|(a, r)| a[3] == 0.0 && r[3] == 0.0).collect();
        assert!(clear.len() > 1000, "{} clear pixels", clear.len());
        for (a, r) in clear {
            assert_eq!(a, r);
        }
    }

    #[test]
    fn the_largest_tiles_stay_within_the_ray_limit() {
        // A camera inside a cloud: cells are many pixels wide (auto scale 3, coarse level 12) and
        // contrast is everywhere. With the largest tile parameter an uncapped tile would be
        // 2048 px, here the whole 1536² image, and queue about ¾·(1536/3)² > 65 536
        // finest-level rays in one batch.
        let (scene, light) = bench_scene(SceneKind::Single, 32).unwrap();
        let c = 0.5 * (scene.density.bbox.min + scene.density.bbox.max);
        let cam = Camera { origin: c, target: c + Vec3::X, ..bench_camera(1536) };
        let inp = RenderInput::new(&scene, Some(&light), &cam);
        let ep = EyePass::new(&inp, "raster").unwrap();
        let lv = Raster::default().sampling(&ep).2.expect("refines");
        assert_eq!((lv.fine, lv.top), (Raster::SCALE_MAX, 4 * Raster::SCALE_MAX));
        let r = Raster { refine: 1e-6, ..Raster::default() };
        let want = r.render(&inp).unwrap();
        assert!(want.data.iter().all(|p| p[3] > 0.01));
        assert_eq!(Raster { tile: 128, ..r }.render(&inp).unwrap(), want);
    }

    #[test]
    fn refinement_depends_on_neither_tile_size_nor_thread_count() {
        let (scene, light, cam) = refine_scene();
        let inp = RenderInput::new(&scene, Some(&light), &cam);
        let want = Raster::default().render(&inp).unwrap();
        for tile in [1, 3, 8, 40] {
            let got = Raster { tile, ..Raster::default() }.render(&inp).unwrap();
            assert_eq!(got, want, "tile {tile}");
        }
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let got = one.install(|| Raster::default().render(&inp).unwrap());
        assert_eq!(got, want, "1 thread");
        // Supersampled too (each pass refines at its own sub-pixel offset).
        let ss = Raster { samples: 2, ..Raster::default() };
        assert_eq!(one.install(|| ss.render(&inp).unwrap()), ss.render(&inp).unwrap());
    }

    #[test]
    fn slice_ranges_cover_every_lattice_slice_once() {
        let mut z = vec![(3.2, 5.0), (0.1, 1.0), (4.0, 9.5), (20.0, 21.0)];
        let mut out = Vec::new();
        slice_ranges(&mut z, 0.5, &mut out);
        assert_eq!(out, vec![(0, 2), (6, 19), (40, 42)]);
        // Every lattice point (k + j)·dz inside a range has its k in one of the index ranges.
        for &(a, b) in &z {
            for j in [0.0f32, 0.3, 0.99] {
                let mut k = 0i64;
                while (k as f32 + j) * 0.5 <= b {
                    let zz = (k as f32 + j) * 0.5;
                    if zz >= a {
                        assert!(out.iter().filter(|r| r.0 <= k && k <= r.1).count() == 1, "k={k}");
                    }
                    k += 1;
                }
            }
        }
    }
}
