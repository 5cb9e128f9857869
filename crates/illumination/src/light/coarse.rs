//! `res`: a light model run on a grid 2× coarser per axis and interpolated back.
//!
//! Every light channel is smooth where the medium is optically thin per cell: the sun's
//! transmittance e^(−τ) changes by a factor e^(−σ_t·ρ·h) per cell of edge h, the multiply
//! scattered and sky light more slowly still. Where a coarse cell (edge 2h) is well below one
//! optical depth thick, the light computed on the coarse grid (each coarse cell the mean of
//! the 2×2×2 fine cells it holds) and interpolated trilinearly at the fine cell centres is
//! within a fraction of a per cent of the fine light in the image (bench-notes/light.md,
//! session 13), for 1/8 of the model's cells: at 256³ the `mfs` pass ×0.2, `escape` ×0.25.
//!
//! The wrapper [`Coarsened`] runs any model so. Its result is the fine light volume the model
//! would write with the coarse values interpolated (the sky's coarse path, [`super::sky`],
//! does the same for the sky alone). A consumer that interpolates for itself (the lit volume,
//! through [`LightVolume::defer_fine_sky`]) gets the coarse channels instead: `sun` and `ms`
//! in [`LightVolume::coarse_light`], the sky in [`LightVolume::coarse_sky`], and no fine
//! channel is written at all.

use super::escape::{coarse_scene_into, coarse_taps, CoarseBuf};
use super::models::prepare;
use super::sky::{mark_read_bricks, CoarseSkyField};
use super::{LightModel, LightVolume};
use crate::VolumeScene;
use nimbus_core::{Error, Result};
use nimbus_density::occupancy::max_from;
use nimbus_density::Occupancy;
use rayon::prelude::*;
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};

/// The resolution a light model runs at (the `res` parameter of every light model).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LightRes {
    /// Half resolution where it is accurate and pays ([`LightRes::coarse_for`]), else full.
    Auto,
    /// The density grid's resolution.
    Full,
    /// A grid 2× coarser per axis, interpolated back.
    Half,
}

/// `auto` runs the light of the multiple-scattering models (`escape`, `octaves`) coarse from
/// this many grid cells (128³): their per-cell pass costs several times the lit volume's
/// interpolation of the coarse channels (Table 2 128³, light and rebuild per step: `escape`
/// ×0.61). Below it the light costs little beside the rest of a frame.
pub const AUTO_MIN_CELLS: usize = 2 << 20;

/// `auto` runs the light of the cheap models (`mfs`, `single`) coarse from this many cells
/// (256³): at 128³ their pass saves less than the interpolation costs (Table 2 128³ `mfs`,
/// light and rebuild per step ×1.05; 256³ ×0.86).
pub const AUTO_MIN_CELLS_CHEAP: usize = 16 << 20;

/// `auto` runs the light coarse while a coarse cell at the densest brick is at most this many
/// optical depths thick: σ_t·max density·2h ≤ this, h the largest cell edge.
pub const AUTO_MAX_DEPTH: f32 = 0.5;

impl LightRes {
    /// The parameter's value: `auto`, `1` (full) or `2` (half).
    pub fn parse(s: &str) -> Result<LightRes> {
        match s {
            "auto" => Ok(LightRes::Auto),
            "1" => Ok(LightRes::Full),
            "2" => Ok(LightRes::Half),
            _ => Err(Error::new(format!("res = {s} is not a light resolution"))
                .with_help("use auto, 1 (the density grid) or 2 (half resolution)")),
        }
    }

    /// Whether the light of `scene` runs on the coarse grid. `Auto`: on grids of at least
    /// `min_cells` cells whose coarse cells are at most [`AUTO_MAX_DEPTH`] optical depths
    /// thick at the densest brick. Never on a grid with an axis of one cell.
    pub fn coarse_for(self, scene: &VolumeScene, min_cells: usize) -> bool {
        let d = scene.density.dims;
        if d.nx < 2 || d.ny < 2 || d.nz < 2 {
            return false;
        }
        match self {
            LightRes::Full => false,
            LightRes::Half => true,
            LightRes::Auto => {
                let h = scene.density.bbox.cell_size(d).max_element();
                let depth = scene.medium.sigma_t * scene.occupancy.global_max() * 2.0 * h;
                d.cells() >= min_cells && depth <= AUTO_MAX_DEPTH
            }
        }
    }
}

/// What a light volume keeps of a coarse pass: `sun` and `ms` on the coarse grid (active
/// while the consumer deferred the fine channels), and the coarse pass's own volume and
/// occupancy for the next pass to reuse.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CoarseLight {
    /// `sun` (channel 0) and, when the model has it, `ms` (channel 1) on the coarse grid,
    /// read like the coarse sky ([`CoarseSkyField::block`], [`CoarseSkyField::value`]).
    pub field: CoarseSkyField,
    /// The coarse pass's light volume (its channels moved into the fields while they hold them).
    volume: Option<Box<LightVolume>>,
    /// The coarse occupancy the kept volume was computed on (None: the volume holds anything).
    occupancy: Option<Arc<Occupancy>>,
    /// Whether [`LightVolume::coarse_sky`] holds the coarse pass's sky.
    sky_held: bool,
    /// At least every finite `sun` value the interpolation gives ([`LightVolume::sun_bound`]).
    sun_bound: Option<f32>,
}

impl CoarseLight {
    pub(super) fn sun_bound(&self) -> Option<f32> {
        self.sun_bound
    }

    /// Forget the coarse pass (its buffers are freed).
    pub(super) fn release(&mut self) {
        *self = CoarseLight::default();
    }
}

/// A light model run on the 2× coarser grid where `res` says so (see the module docs).
#[derive(Debug)]
pub struct Coarsened {
    pub inner: Arc<dyn LightModel>,
    pub res: LightRes,
    /// The grid size from which `auto` runs coarse ([`AUTO_MIN_CELLS`] or [`AUTO_MIN_CELLS_CHEAP`]).
    pub min_cells: usize,
    /// The coarse density grid, kept between passes.
    grid: Mutex<CoarseBuf>,
}

impl Coarsened {
    pub fn new(inner: Arc<dyn LightModel>, res: LightRes, min_cells: usize) -> Coarsened {
        Coarsened { inner, res, min_cells, grid: Mutex::new(CoarseBuf::default()) }
    }
}

impl LightModel for Coarsened {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn compute_into(
        &self,
        scene: &VolumeScene,
        out: &mut LightVolume,
        stale: Option<&Occupancy>,
    ) -> Result<()> {
        if !self.res.coarse_for(scene, self.min_cells) {
            if out.coarse_light.sky_held {
                out.coarse_sky.release();
            }
            out.coarse_light.release();
            return self.inner.compute_into(scene, out, stale);
        }
        // The kept grid, or a fresh one while another pass of this model holds it (a rayon
        // worker waiting inside a pass may start another). The values do not depend on which.
        let (mut guard, mut fresh): (Option<MutexGuard<CoarseBuf>>, Option<CoarseBuf>) = (None, None);
        let buf: &mut CoarseBuf = match self.grid.try_lock() {
            Ok(g) => guard.insert(g),
            Err(TryLockError::Poisoned(p)) => guard.insert(p.into_inner()),
            Err(TryLockError::WouldBlock) => fresh.insert(CoarseBuf::default()),
        };
        let mut coarse = coarse_scene_into(scene, 2, buf, true)?;
        let r = coarse_pass(&*self.inner, scene, &mut coarse, out, stale);
        buf.recover(coarse);
        r
    }
}

/// The coarse pass into `out` (see [`Coarsened`]); `coarse` is the coarse scene.
fn coarse_pass(
    inner: &dyn LightModel,
    scene: &VolumeScene,
    coarse: &mut VolumeScene,
    out: &mut LightVolume,
    stale: Option<&Occupancy>,
) -> Result<()> {
    let (d, dc) = (scene.density.dims, coarse.density.dims);
    let taps = [coarse_taps(d.nx, dc.nx, 2), coarse_taps(d.ny, dc.ny, 2), coarse_taps(d.nz, dc.nz, 2)];
    // Every coarse cell the interpolation at a fine occupied cell reads is computed.
    mark_read_bricks(&scene.occupancy, d, &taps, Arc::make_mut(&mut coarse.occupancy));
    let deferred = out.coarse_sky.deferred();
    // The coarse volume of the last pass, its channels taken back from the fields.
    let kept = &mut out.coarse_light;
    kept.sun_bound = None;
    let mut v = kept
        .volume
        .take()
        .map(|b| *b)
        .unwrap_or_else(|| LightVolume::new(dc, coarse.density.bbox, Vec::new(), Vec::new(), Vec::new()));
    let (sun, [ms, _, _]) = kept.field.take();
    if !sun.is_empty() {
        (v.sun, v.ms) = (sun, ms);
    }
    if std::mem::take(&mut kept.sky_held) {
        (v.sky, v.sky_dir) = out.coarse_sky.take();
    }
    let stale_coarse = kept.occupancy.take().filter(|_| v.dims == dc);
    v.dims = dc;
    v.bbox = coarse.density.bbox;
    // The coarse pass leaves its sky coarse when it runs it on its own coarse grid (4× the
    // fine cells; read through the fine grid's taps, not interpolated twice), else on the
    // coarse grid. Its field (and the buffers of the last pass's) moves through `v`.
    std::mem::swap(&mut v.coarse_sky, &mut out.coarse_sky);
    v.defer_fine_sky(true);
    let r = inner.compute_into(coarse, &mut v, stale_coarse.as_deref());
    std::mem::swap(&mut v.coarse_sky, &mut out.coarse_sky);
    v.coarse_sky = Default::default();
    out.coarse_sky.set_defer(deferred);
    r?;
    let kept = &mut out.coarse_light;
    kept.occupancy = Some(coarse.occupancy.clone());
    // Interpolated values are convex combinations of coarse ones: none exceeds their largest
    // (the bound raised past the lerps' rounding).
    let top = v.sun.par_chunks(1 << 16).map(|c| max_from(1.0, c, false)).reduce(|| 1.0, f32::max);
    kept.sun_bound = Some(if top > 1.0 { nimbus_density::occupancy::inflate(top) } else { 1.0 });
    let fine_occ = scene.occupancy.clone();
    let sun_ms = (std::mem::take(&mut v.sun), [std::mem::take(&mut v.ms), Vec::new(), Vec::new()]);
    kept.field.hold(sun_ms, dc, d, fine_occ.clone(), true);
    if out.coarse_sky.is_active() {
        out.coarse_sky.retarget(d, fine_occ, 4);
    } else if !v.sky.is_empty() {
        let sky = (std::mem::take(&mut v.sky), std::mem::take(&mut v.sky_dir));
        out.coarse_sky.hold(sky, dc, d, fine_occ, false);
        kept.sky_held = true;
    }
    out.coarse_light.volume = Some(Box::new(v));
    out.dims = d;
    out.bbox = scene.density.bbox;
    if deferred {
        // Kept coarse: the fine channels are not written (and not kept).
        out.sun = Vec::new();
        out.ms = Vec::new();
        out.sky = Vec::new();
        out.sky_dir = Default::default();
        return Ok(());
    }
    // The fine channels from the fields, on the fine occupied bricks (zero elsewhere): the
    // values a deferring consumer reads, bit for bit.
    let (sky, light) = (std::mem::take(&mut out.coarse_sky), std::mem::take(&mut out.coarse_light.field));
    let r = (|| {
        let has = |f: &CoarseSkyField, n: usize| f.channels() >= n;
        let used = [true, has(&light, 2), has(&sky, 1), has(&sky, 4)];
        prepare(scene, out, used, stale, false)?;
        let LightVolume { sun, ms, sky: s, sky_dir: [x, y, z], .. } = &mut *out;
        light.interpolate_into(vec![sun.as_mut_slice(), ms.as_mut_slice()]);
        sky.interpolate_into(vec![s.as_mut_slice(), x.as_mut_slice(), y.as_mut_slice(), z.as_mut_slice()]);
        Ok(())
    })();
    // The fields keep their buffers for the next pass, inactive.
    (out.coarse_sky, out.coarse_light.field) = (sky, light);
    out.coarse_sky.deactivate();
    out.coarse_light.field.deactivate();
    out.coarse_sky.set_defer(false);
    r
}

/// The `res` parameter of a light model whose `auto` runs coarse from `min_cells` cells.
pub fn res_spec(min_cells: usize) -> nimbus_core::ParamSpec {
    let n = match min_cells {
        AUTO_MIN_CELLS => "2 Mi (128^3)".to_string(),
        AUTO_MIN_CELLS_CHEAP => "16 Mi (256^3)".to_string(),
        n => n.to_string(),
    };
    nimbus_core::ParamSpec::choice(
        "res",
        "auto",
        &["auto", "1", "2"],
        &format!("resolution of the whole light pass: 1 the density grid, 2 a grid 2x coarser per axis (1/8 of the cells, every channel interpolated back trilinearly), auto = 2 on grids of >= {n} cells whose coarse cells are <= {AUTO_MAX_DEPTH} optical depths thick (sigma_t*max density*2h), else 1"),
    )
}

/// `entry` with the `res` parameter (`auto` coarse from `min_cells` cells): the model it
/// creates runs through [`Coarsened`] unless `res` = 1.
pub fn with_res(
    mut entry: nimbus_core::Entry<Arc<dyn LightModel>>,
    min_cells: usize,
) -> nimbus_core::Entry<Arc<dyn LightModel>> {
    entry.info.params.push(res_spec(min_cells));
    let create = entry.create.clone();
    nimbus_core::Entry::new(entry.info, move |r: &nimbus_core::Resolved| -> Result<Arc<dyn LightModel>> {
        let model = create(r)?;
        Ok(match LightRes::parse(r.text("res"))? {
            LightRes::Full => model,
            res => Arc::new(Coarsened::new(model, res, min_cells)),
        })
    })
}
