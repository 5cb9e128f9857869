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
//!
//! The sky is a smooth, low-frequency field; on large grids of optically thin cells it is
//! computed on a grid 2× coarser per axis ([`SkyRes`], [`occluded_at`]): the density averaged
//! over 2×2×2 cells, the same kernels run on the coarse scene, and the coarse field (with its
//! moment) interpolated trilinearly back to the cells of the fine occupied bricks.

use super::escape::{coarse_scene_into, coarse_taps, occupied_runs, CoarseBuf};
use super::sweep::{self, SweepSpec};
use crate::VolumeScene;
use glam::Vec3;
use nimbus_core::{geom::check_memory, Dims, Error, Result};
use nimbus_density::Occupancy;
use rayon::prelude::*;
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};

/// The resolution the occluded sky is computed at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkyRes {
    /// Half resolution where it is accurate and pays ([`SkyRes::coarse_for`]), else full.
    Auto,
    /// The density grid's resolution.
    Full,
    /// A grid 2× coarser per axis, interpolated back.
    Half,
}

/// `auto` takes the coarse sky from this many grid cells (below, the sky costs little).
pub const AUTO_MIN_CELLS: usize = 2 << 20;

/// `auto` takes the coarse sky while a coarse cell is at most this many (reduced) optical
/// depths thick at the densest brick: κ·σ_t·max density·2h ≤ this, h the largest cell edge.
pub const AUTO_MAX_DEPTH: f32 = 1.0;

impl SkyRes {
    /// The parameter's value: `auto`, `1` (full) or `2` (half).
    pub fn parse(s: &str) -> Result<SkyRes> {
        match s {
            "auto" => Ok(SkyRes::Auto),
            "1" => Ok(SkyRes::Full),
            "2" => Ok(SkyRes::Half),
            _ => Err(Error::new(format!("sky_res = {s} is not a sky resolution"))
                .with_help("use auto, 1 (the density grid) or 2 (half resolution)")),
        }
    }

    /// Whether the sky of `scene` with reduced extinction κ·σ_t runs on the coarse grid.
    /// `Auto`: when the grid has at least [`AUTO_MIN_CELLS`] cells and a coarse cell at the
    /// densest brick is at most [`AUTO_MAX_DEPTH`] reduced optical depths thick.
    pub fn coarse_for(self, scene: &VolumeScene, kappa: f32) -> bool {
        match self {
            SkyRes::Full => false,
            SkyRes::Half => true,
            SkyRes::Auto => {
                let d = scene.density.dims;
                let h = scene.density.bbox.cell_size(d).max_element();
                let depth = kappa * scene.medium.sigma_t * scene.occupancy.global_max() * 2.0 * h;
                d.cells() >= AUTO_MIN_CELLS && depth <= AUTO_MAX_DEPTH
            }
        }
    }
}

/// The coarse sky's buffers, kept between passes by the light model that owns them (a pass
/// allocates only when the grid changes size).
#[derive(Debug, Default)]
pub struct SkyBuffers(Mutex<ModelSky>);

#[derive(Debug, Default)]
struct ModelSky {
    grid: CoarseBuf,
    sky: Vec<f32>,
    dir: [Vec<f32>; 3],
}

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

/// [`occluded`] at the resolution `res` chooses for this scene: on the density grid, or on a
/// grid 2× coarser (each coarse cell the mean of the up to 2×2×2 fine cells it holds, the box
/// extended to whole coarse cells), with the coarse scene's occupancy (same brick size) and
/// the same kernels, then interpolated trilinearly at the fine cell centres of the fine
/// occupied bricks (coarse centre c at fine coordinate 2c + 0.5, clamped at the edges). The
/// interpolation keeps sky ∈ [0, 1] and the moment clamp sky − |ḡ|·|dir| ≥ 0 (both hold at
/// every coarse cell and are kept by convex combinations, up to rounding). `buffers` holds
/// the coarse grids between passes.
pub fn occluded_at(
    scene: &VolumeScene,
    dirs: usize,
    kappa: f32,
    res: SkyRes,
    buffers: &SkyBuffers,
    sky: &mut [f32],
    dir: Option<[&mut [f32]; 3]>,
) -> Result<()> {
    lebedev(dirs)?;
    if !res.coarse_for(scene, kappa) {
        return occluded(scene, dirs, kappa, sky, dir);
    }
    coarse_pass(scene, dirs, kappa, buffers, Target::Fine(sky, dir))
}

/// The coarse path of [`occluded_at`] (taken whatever `res` says) without the interpolation:
/// the coarse sky (and with `directional` its moment) computed into `field`, which keeps it with
/// its taps and the fine occupancy, so a consumer interpolates only the cells it reads
/// ([`CoarseSkyField::block`], [`CoarseSkyField::value`]) — the same values, bit for bit, as the
/// fine channels [`occluded_at`] writes ([`CoarseSkyField::materialise`]).
pub fn occluded_coarse(
    scene: &VolumeScene,
    dirs: usize,
    kappa: f32,
    directional: bool,
    buffers: &SkyBuffers,
    field: &mut CoarseSkyField,
) -> Result<()> {
    lebedev(dirs)?;
    field.active = false;
    coarse_pass(scene, dirs, kappa, buffers, Target::Field(field, directional))
}

/// Where the coarse path's result goes: interpolated into fine channels, or kept coarse.
enum Target<'a> {
    Fine(&'a mut [f32], Option<[&'a mut [f32]; 3]>),
    Field(&'a mut CoarseSkyField, bool),
}

fn coarse_pass(
    scene: &VolumeScene,
    dirs: usize,
    kappa: f32,
    buffers: &SkyBuffers,
    target: Target,
) -> Result<()> {
    // The kept buffers, or fresh ones while another pass of the same model holds them (a
    // rayon worker waiting inside a pass may start another: it must not wait on itself). The
    // values do not depend on which.
    let (mut guard, mut fresh): (Option<MutexGuard<ModelSky>>, Option<ModelSky>) = (None, None);
    let buf: &mut ModelSky = match buffers.0.try_lock() {
        Ok(g) => guard.insert(g),
        Err(TryLockError::Poisoned(p)) => guard.insert(p.into_inner()),
        Err(TryLockError::WouldBlock) => fresh.insert(ModelSky::default()),
    };
    let mut coarse = coarse_scene_into(scene, 2, &mut buf.grid, true)?;
    let (d, dc) = (scene.density.dims, coarse.density.dims);
    let taps = [coarse_taps(d.nx, dc.nx, 2), coarse_taps(d.ny, dc.ny, 2), coarse_taps(d.nz, dc.nz, 2)];
    mark_read_bricks(&scene.occupancy, d, &taps, Arc::make_mut(&mut coarse.occupancy));
    let directional = match &target {
        Target::Fine(_, dir) => dir.is_some(),
        Target::Field(_, directional) => *directional,
    };
    let channels = if directional { 4 } else { 1 };
    // The coarse kernels into `csky` / `cdir` (sized to the coarse grid, kept between passes).
    let kernel = |csky: &mut Vec<f32>, cdir: &mut [Vec<f32>; 3]| -> Result<()> {
        for (ch, used) in [&mut *csky].into_iter().chain(cdir.iter_mut()).zip([
            true,
            channels > 1,
            channels > 1,
            channels > 1,
        ]) {
            if !used {
                *ch = Vec::new();
            } else if ch.len() != dc.cells() {
                *ch = vec![0.0; dc.cells()];
            }
        }
        let [cx, cy, cz] = cdir;
        let cd = directional.then_some([cx.as_mut_slice(), cy.as_mut_slice(), cz.as_mut_slice()]);
        occluded(&coarse, dirs, kappa, csky, cd)
    };
    let r = check_memory((dc.cells() * 4 * channels) as u64, &format!("a {dc} coarse sky")).and_then(|_| {
        match target {
            Target::Fine(sky, dir) => {
                let ModelSky { sky: csky, dir: cdir, .. } = &mut *buf;
                kernel(csky, cdir)?;
                let mut srcs = vec![&csky[..]];
                let mut outs = vec![sky];
                if let Some([x, y, z]) = dir {
                    srcs.extend(cdir.iter().map(|c| &c[..]));
                    outs.extend([x, y, z]);
                }
                interpolate(&scene.occupancy, d, dc, &taps, &srcs, outs, true);
            }
            Target::Field(f, _) => {
                // The field's own channels (the model's stay as they are).
                let (mut csky, mut cdir) = (std::mem::take(&mut f.sky), std::mem::take(&mut f.dir));
                let r = kernel(&mut csky, &mut cdir);
                (f.sky, f.dir) = (csky, cdir);
                r?;
                f.dims = dc;
                f.fine = d;
                f.taps = taps;
                f.occupancy = Some(scene.occupancy.clone());
                f.compact = false;
                f.factor = 2;
                f.active = true;
            }
        }
        Ok(())
    });
    buf.grid.recover(coarse);
    r
}

/// The occluded sky kept on its coarse grid for a consumer that interpolates it itself (see
/// [`LightVolume::defer_fine_sky`](super::LightVolume::defer_fine_sky)): the coarse `sky` and,
/// with the directional sky, the three `sky_dir` channels, the trilinear taps per fine index
/// along each axis (`escape::coarse_taps`) and the fine occupancy it was computed for (fine cells
/// outside its occupied bricks read 0, as the fine channels hold there). Every value it gives
/// is the one [`occluded_at`] writes into the fine channels, bit for bit: the same blend in y
/// then z (`blend_rows`) and expansion in x (`expand_row`).
#[derive(Debug, Clone, PartialEq)]
pub struct CoarseSkyField {
    /// Set by the consumer: take the coarse form when the model's sky runs coarse.
    defer: bool,
    /// Whether the last pass left the sky here (the fine channels empty).
    active: bool,
    dims: Dims,
    fine: Dims,
    taps: [Vec<(usize, usize, f32)>; 3],
    occupancy: Option<Arc<Occupancy>>,
    sky: Vec<f32>,
    dir: [Vec<f32>; 3],
    /// Rows of [`CoarseSkyField::block`] hold only the channels held (the coarse light's
    /// sun and ms), not four per cell.
    compact: bool,
    /// Fine cells per coarse cell along each axis: 2 (the taps of a 2× coarser grid, whose
    /// pairs of cells the row kernels interpolate together), or 4 (the coarse light's sky,
    /// computed on the coarse light's own 2× coarser grid; every cell from its own taps).
    factor: usize,
}

impl Default for CoarseSkyField {
    /// Not deferred, holding nothing.
    fn default() -> Self {
        let one = Dims { nx: 1, ny: 1, nz: 1 };
        CoarseSkyField {
            defer: false,
            active: false,
            dims: one,
            fine: one,
            taps: Default::default(),
            occupancy: None,
            sky: Vec::new(),
            dir: Default::default(),
            compact: false,
            factor: 2,
        }
    }
}

/// Coarse grids from this many cells have their blocks' rows hinted ahead
/// ([`CoarseSkyField::prefetch_block`]): 128³ (256³ fine); at 64³ (4 MiB of channels) they stay
/// in cache and the hints only cost.
pub const PREFETCH_MIN_COARSE: usize = 1 << 21;

/// Per-thread scratch of [`CoarseSkyField::block`]: the gathered and the y-blended coarse rows
/// of a block, its z-blended row and the occupied segments of a row.
#[derive(Debug, Default)]
pub struct SkyRowScratch {
    g: Vec<f32>,
    y: Vec<f32>,
    row: Vec<f32>,
    segs: Vec<(usize, usize, bool)>,
    /// The block [`CoarseSkyField::block_start`] began, its rows and the brick row of `segs`.
    block: Option<BlockAt>,
    js: Vec<usize>,
    ks: Vec<usize>,
    last: Option<(usize, usize)>,
}

/// Where a block begun by [`CoarseSkyField::block_start`] lies: its cells, coarse hull and
/// first coarse z row.
#[derive(Debug, Clone, Copy)]
struct BlockAt {
    x0: usize,
    len: usize,
    c0: usize,
    w: usize,
    kc0: usize,
}

impl CoarseSkyField {
    /// Whether the consumer asked for the coarse form.
    pub fn deferred(&self) -> bool {
        self.defer
    }

    pub(super) fn set_defer(&mut self, on: bool) {
        self.defer = on;
    }

    /// Whether the volume's sky is held here (its fine `sky`/`sky_dir` channels are empty).
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Whether it holds the directional sky's three channels.
    pub fn has_dir(&self) -> bool {
        self.channels() == 4
    }

    /// Channels held: 1 (sky), 2 (the coarse light's sun and ms, [`super::coarse`]) or
    /// 4 (sky, sky_dir x, y, z); 0 when inactive.
    pub fn channels(&self) -> usize {
        if !self.active {
            return 0;
        }
        1 + self.dir.iter().take_while(|c| !c.is_empty()).count()
    }

    /// Hold coarse channels (`first` and 0, 1 or 3 of `rest`, the others empty), each
    /// `coarse.cells()` long, for the fine grid `fine` with its occupancy: the coarse light's
    /// sun and ms ([`super::coarse`]) or its sky and sky_dir. The taps are those of
    /// [`coarse_taps`] (coarse cell c centred on fine coordinate 2c + 0.5).
    pub(super) fn hold(
        &mut self,
        (first, rest): (Vec<f32>, [Vec<f32>; 3]),
        coarse: Dims,
        fine: Dims,
        occupancy: Arc<Occupancy>,
        compact: bool,
    ) {
        // The taps are kept only if they are the 2× taps of these grids (a retargeted field
        // holds 4× ones for the same fine grid).
        if (self.fine, self.dims, self.factor) != (fine, coarse, 2) || self.taps[0].len() != fine.nx {
            self.taps = [
                coarse_taps(fine.nx, coarse.nx, 2),
                coarse_taps(fine.ny, coarse.ny, 2),
                coarse_taps(fine.nz, coarse.nz, 2),
            ];
        }
        self.compact = compact;
        self.factor = 2;
        self.sky = first;
        self.dir = rest;
        self.dims = coarse;
        self.fine = fine;
        self.occupancy = Some(occupancy);
        self.active = true;
    }

    /// Make a held field (its channels on a grid 2× coarser than the fine grid it was computed
    /// for) stand for the grid `fine` (`factor`× finer than the coarse grid) with its
    /// occupancy: the taps recomputed, the values kept (the coarse light's sky).
    pub(super) fn retarget(&mut self, fine: Dims, occupancy: Arc<Occupancy>, factor: usize) {
        let dc = self.dims;
        self.taps = [
            coarse_taps(fine.nx, dc.nx, factor),
            coarse_taps(fine.ny, dc.ny, factor),
            coarse_taps(fine.nz, dc.nz, factor),
        ];
        self.fine = fine;
        self.occupancy = Some(occupancy);
        self.factor = factor;
    }

    /// Interpolate the held channels into the fine channels `outs` (the first `channels()`
    /// of them; each `fine.cells()` long) on the cells of the fine occupied bricks, the
    /// values [`CoarseSkyField::materialise`] gives; the others are left alone.
    pub(super) fn interpolate_into(&self, mut outs: Vec<&mut [f32]>) {
        let n = self.channels();
        let Some(occ) = &self.occupancy else { return };
        if n == 0 || self.check(self.fine).is_err() {
            return;
        }
        outs.truncate(n);
        interpolate(occ, self.fine, self.dims, &self.taps, &self.srcs()[..n], outs, self.factor == 2);
    }

    /// Give back the channels' buffers (held or left from a materialised field) and deactivate.
    pub(super) fn take(&mut self) -> (Vec<f32>, [Vec<f32>; 3]) {
        self.active = false;
        (std::mem::take(&mut self.sky), std::mem::take(&mut self.dir))
    }

    /// Mark the held sky as gone (its buffers are kept for the next pass).
    pub(super) fn deactivate(&mut self) {
        self.active = false;
    }

    /// Forget the held sky and free its channels (the defer flag stays).
    pub(super) fn release(&mut self) {
        let defer = self.defer;
        *self = CoarseSkyField { defer, ..Default::default() };
    }

    /// Check the field belongs to a fine grid of `d` cells (an error names what does not fit).
    pub fn check(&self, d: Dims) -> Result<()> {
        if !self.active {
            return Ok(());
        }
        let dc = self.dims;
        let bad = |what: &str| {
            Err(Error::new(format!("the coarse sky field does not fit the {d} light volume: {what}"))
                .with_help("compute the light volume again with the light model (compute_into)"))
        };
        if self.fine != d {
            return bad(&format!("it was computed for a {} grid", self.fine));
        }
        // The taps were made for `fine` and `dims` (private, set together): their lengths suffice.
        if self.taps[0].len() != d.nx || self.taps[1].len() != d.ny || self.taps[2].len() != d.nz {
            return bad("its taps");
        }
        let chans = [&self.sky, &self.dir[0], &self.dir[1], &self.dir[2]];
        let n = self.channels();
        if chans.iter().take(n).any(|c| c.len() != dc.cells())
            || chans.iter().skip(n).any(|c| !c.is_empty())
            || n == 3
        {
            return bad("its channels");
        }
        let Some(occ) = &self.occupancy else { return bad("no occupancy") };
        let b = occ.brick.max(1);
        let want = Dims { nx: d.nx.div_ceil(b), ny: d.ny.div_ceil(b), nz: d.nz.div_ceil(b) };
        if occ.brick == 0 || occ.bdims != want || occ.max.len() != want.cells() {
            return bad("its occupancy");
        }
        Ok(())
    }

    fn srcs(&self) -> [&[f32]; 4] {
        [&self.sky, &self.dir[0], &self.dir[1], &self.dir[2]]
    }

    /// Fine cell (i, j, k) of channel `ch` (0 sky, 1–3 sky_dir x, y, z): the value the fine
    /// channel [`CoarseSkyField::materialise`] fills holds there (0 outside the occupied
    /// bricks, and for an inactive field or a channel it does not hold). Indices must be inside
    /// the fine grid ([`CoarseSkyField::check`]).
    pub fn value(&self, ch: usize, i: usize, j: usize, k: usize) -> f32 {
        if ch >= self.channels() {
            return 0.0;
        }
        let Some(occ) = &self.occupancy else { return 0.0 };
        let bs = occ.brick.max(1);
        if occ.max[occ.bdims.index(i / bs, j / bs, k / bs)] == 0.0 {
            return 0.0;
        }
        let [tx, ty, tz] = &self.taps;
        let ((x0, x1, wx), (jy0, jy1, wy), (kz0, kz1, wz)) = (tx[i], ty[j], tz[k]);
        let src = self.srcs()[ch];
        let dc = self.dims;
        let at = |c: usize, jc: usize, kc: usize| src[dc.index(c, jc, kc)];
        // As `blend_rows` then `expand_row` (its generic taps: the pairs give the same bits).
        let b = |c: usize| {
            lerp(lerp(at(c, jy0, kz0), at(c, jy1, kz0), wy), lerp(at(c, jy0, kz1), at(c, jy1, kz1), wy), wz)
        };
        lerp(b(x0), b(x1), wx)
    }

    /// The segments of fine row (j, k), cells `i0..i1`, inside or outside the occupied bricks:
    /// (start, end, occupied), consecutive bricks in the same state merged.
    #[inline(always)]
    fn segments(
        occ: &Occupancy,
        j: usize,
        k: usize,
        i0: usize,
        i1: usize,
        segs: &mut Vec<(usize, usize, bool)>,
    ) {
        segs.clear();
        let bs = occ.brick.max(1);
        let base = occ.bdims.index(0, j / bs, k / bs);
        let row = &occ.max[base..base + occ.bdims.nx];
        let mut bi = i0 / bs;
        let mut a = i0;
        while a < i1 {
            let on = row[bi] > 0.0;
            let b = ((bi + 1) * bs).min(i1);
            match segs.last_mut() {
                Some(s) if s.2 == on => s.1 = b,
                _ => segs.push((a, b, on)),
            }
            a = b;
            bi += 1;
        }
    }

    /// Hint the cache lines [`CoarseSkyField::block`] reads for the same arguments (the
    /// coarse rows and the occupancy rows).
    /// Only on coarse grids of at least [`PREFETCH_MIN_COARSE`] cells (smaller ones stay cached).
    pub fn prefetch_block(&self, x0: usize, len: usize, js: &[usize], ks: &[usize]) {
        if self.dims.cells() < PREFETCH_MIN_COARSE {
            return;
        }
        let (Some(&j0), Some(&j1), Some(&k0), Some(&k1)) = (js.first(), js.last(), ks.first(), ks.last())
        else {
            return;
        };
        if len == 0 {
            return;
        }
        let [tx, ty, tz] = &self.taps;
        let (c0, c1) = (tx[x0].0, tx[x0 + len - 1].1 + 1);
        let dc = self.dims;
        for src in self.srcs().into_iter().take(self.channels()) {
            for kc in tz[k0].0..=tz[k1].1 {
                for jc in ty[j0].0..=ty[j1].1 {
                    let r = dc.index(0, jc, kc);
                    sweep::prefetch(src, r + c0, r + c1);
                }
            }
        }
        if let Some(occ) = &self.occupancy {
            let bs = occ.brick.max(1);
            for bk in k0 / bs..=k1 / bs {
                for bj in j0 / bs..=j1 / bs {
                    let r = occ.bdims.index(0, bj, bk);
                    sweep::prefetch(&occ.max, r + x0 / bs, r + (x0 + len - 1) / bs + 1);
                }
            }
        }
    }

    /// Values per cell of [`CoarseSkyField::block`]'s rows: 4 for the sky (sky, sky_dir x, y,
    /// z; 0 for a channel not held), the number of channels for the coarse light's compact
    /// field (sun, and ms).
    pub fn stride(&self) -> usize {
        if self.compact {
            self.channels().max(1)
        } else {
            4
        }
    }

    /// Every channel held at fine rows (`js[ly]`, `ks[lz]`) for every ly, lz, cells `x0..x0 + len`,
    /// [`CoarseSkyField::stride`] values per cell (sky, sky_dir x, y, z; 0 for a channel not
    /// held): row (ly, lz) into `out[S·(lz·js.len() + ly)·len..][..S·len]` (`js`, `ks`
    /// ascending, inside the fine grid).
    /// The same values as the materialised channels, bit for bit
    /// (per channel the same IEEE operations: the y blend of each coarse row pair, the z blend,
    /// the x lerp — the pairs (2m, 2m + 1) with the weights 0.75 / 0.25 their taps have), the
    /// channels side by side in one row so the loops run over longer rows, each y
    /// blend shared by the fine rows that read it: a run of bricks needs 25 rows of a few cells
    /// each, too short for the row kernels' loops. The lit volume's fill runs the two halves
    /// itself ([`CoarseSkyField::block_start`], then [`CoarseSkyField::block_row`] beside each
    /// row's other work); this runs both for a whole block. The AVX-512 and AVX2 builds are the
    /// same operations compiled for wider vectors.
    pub fn block(
        &self,
        x0: usize,
        len: usize,
        js: &[usize],
        ks: &[usize],
        out: &mut [f32],
        s: &mut SkyRowScratch,
    ) {
        let st = self.stride();
        self.block_start(x0, len, js, ks, s);
        for lz in 0..ks.len() {
            for ly in 0..js.len() {
                self.block_row(ly, lz, &mut out[st * (lz * js.len() + ly) * len..][..st * len], s);
            }
        }
    }

    /// The first half of [`CoarseSkyField::block`]: the coarse cells gathered and blended in y
    /// into `s`, for [`CoarseSkyField::block_row`] to finish row by row (so a consumer can
    /// interleave the rows with its own work).
    pub fn block_start(&self, x0: usize, len: usize, js: &[usize], ks: &[usize], s: &mut SkyRowScratch) {
        match self.stride() {
            1 => self.start_at::<1>(x0, len, js, ks, s),
            2 => self.start_at::<2>(x0, len, js, ks, s),
            _ => self.start_at::<4>(x0, len, js, ks, s),
        }
    }

    /// Row (ly, lz) of the block [`CoarseSkyField::block_start`] began into `out`
    /// ([`CoarseSkyField::stride`] · len values); nothing if the block is empty.
    pub fn block_row(&self, ly: usize, lz: usize, out: &mut [f32], s: &mut SkyRowScratch) {
        match self.stride() {
            1 => self.brow_at::<1>(ly, lz, out, s),
            2 => self.brow_at::<2>(ly, lz, out, s),
            _ => self.brow_at::<4>(ly, lz, out, s),
        }
    }

    #[inline(always)]
    fn start_at<const S: usize>(
        &self,
        x0: usize,
        len: usize,
        js: &[usize],
        ks: &[usize],
        s: &mut SkyRowScratch,
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            if sweep::use_avx512() {
                // SAFETY: the CPU has AVX-512F (checked by `use_avx512`).
                return unsafe { self.start_avx512::<S>(x0, len, js, ks, s) };
            }
            if sweep::use_avx2() {
                // SAFETY: the CPU has AVX2 (checked by `use_avx2`).
                return unsafe { self.start_avx2::<S>(x0, len, js, ks, s) };
            }
        }
        self.start_body::<S>(x0, len, js, ks, s)
    }

    #[inline(always)]
    fn brow_at<const S: usize>(&self, ly: usize, lz: usize, out: &mut [f32], s: &mut SkyRowScratch) {
        #[cfg(target_arch = "x86_64")]
        {
            if sweep::use_avx512() {
                // SAFETY: the CPU has AVX-512F (checked by `use_avx512`).
                return unsafe { self.brow_avx512::<S>(ly, lz, out, s) };
            }
            if sweep::use_avx2() {
                // SAFETY: the CPU has AVX2 (checked by `use_avx2`).
                return unsafe { self.brow_avx2::<S>(ly, lz, out, s) };
            }
        }
        self.brow_body::<S>(ly, lz, out, s)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn start_avx2<const S: usize>(
        &self,
        x0: usize,
        len: usize,
        js: &[usize],
        ks: &[usize],
        s: &mut SkyRowScratch,
    ) {
        self.start_body::<S>(x0, len, js, ks, s)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2")]
    unsafe fn start_avx512<const S: usize>(
        &self,
        x0: usize,
        len: usize,
        js: &[usize],
        ks: &[usize],
        s: &mut SkyRowScratch,
    ) {
        self.start_body::<S>(x0, len, js, ks, s)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn brow_avx2<const S: usize>(&self, ly: usize, lz: usize, out: &mut [f32], s: &mut SkyRowScratch) {
        self.brow_body::<S>(ly, lz, out, s)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2")]
    unsafe fn brow_avx512<const S: usize>(
        &self,
        ly: usize,
        lz: usize,
        out: &mut [f32],
        s: &mut SkyRowScratch,
    ) {
        self.brow_body::<S>(ly, lz, out, s)
    }

    #[inline(always)]
    fn start_body<const S: usize>(
        &self,
        x0: usize,
        len: usize,
        js: &[usize],
        ks: &[usize],
        s: &mut SkyRowScratch,
    ) {
        s.block = None;
        let n = self.channels();
        let (Some(&j0), Some(&j1), Some(&k0), Some(&k1)) = (js.first(), js.last(), ks.first(), ks.last())
        else {
            return;
        };
        if len == 0 || n == 0 || self.occupancy.is_none() {
            return;
        }
        let [tx, ty, tz] = &self.taps;
        let dc = self.dims;
        let (i0, i1) = (x0, x0 + len);
        let (c0, c1) = (tx[i0].0, tx[i1 - 1].1 + 1);
        let w = c1 - c0;
        let ws = S * w;
        let (jc0, jc1) = (ty[j0].0.min(ty[j1].0), ty[j0].1.max(ty[j1].1) + 1);
        let (kc0, kc1) = (tz[k0].0.min(tz[k1].0), tz[k0].1.max(tz[k1].1) + 1);
        let (nj, nk, ny) = (jc1 - jc0, kc1 - kc0, js.len());
        // The coarse cells read, the channels side by side: g[(kc·nj + jc)·Sw + S·cx + c].
        // (With fewer channels than S the other lanes are zeroed: their lerps give the 0 the
        // block holds for channels it does not hold; with S every value is written below.)
        if n < S {
            s.g.clear();
        }
        s.g.resize(nk * nj * ws, 0.0);
        let srcs = self.srcs();
        for (q, g) in s.g.chunks_exact_mut(ws).enumerate() {
            let r = dc.index(c0, jc0 + q % nj, kc0 + q / nj);
            if S == 4 && n == 4 {
                interleave4(srcs.map(|ch| &ch[r..r + w]), g);
            } else if S == 1 {
                g.copy_from_slice(&srcs[0][r..r + w]);
            } else {
                for c in 0..n.min(S) {
                    for (g, &v) in g.chunks_exact_mut(S).zip(&srcs[c][r..r + w]) {
                        g[c] = v;
                    }
                }
            }
        }
        // The y blends: y[(kc·ny + ly)·Sw + S·cx + c].
        s.y.resize(nk * ny * ws, 0.0);
        for (q, y) in s.y.chunks_exact_mut(ws).enumerate() {
            let (kc, ly) = (q / ny, q % ny);
            let (jy0, jy1, wy) = ty[js[ly]];
            let (ra, rb) = ((kc * nj + jy0 - jc0) * ws, (kc * nj + jy1 - jc0) * ws);
            for ((o, &a), &b) in y.iter_mut().zip(&s.g[ra..ra + ws]).zip(&s.g[rb..rb + ws]) {
                *o = lerp(a, b, wy);
            }
        }
        s.row.resize(ws, 0.0);
        s.js.clear();
        s.js.extend_from_slice(js);
        s.ks.clear();
        s.ks.extend_from_slice(ks);
        s.last = None;
        s.block = Some(BlockAt { x0, len, c0, w, kc0 });
    }

    #[inline(always)]
    fn brow_body<const S: usize>(&self, ly: usize, lz: usize, out: &mut [f32], s: &mut SkyRowScratch) {
        let (Some(b), Some(occ)) = (s.block, &self.occupancy) else { return };
        let BlockAt { x0, len, c0, w, kc0 } = b;
        let [tx, _, tz] = &self.taps;
        let dc = self.dims;
        let (i0, i1) = (x0, x0 + len);
        let ws = S * w;
        let ny = s.js.len();
        let (j, k) = (s.js[ly], s.ks[lz]);
        let (kz0, kz1, wz) = tz[k];
        let (ra, rb) = (((kz0 - kc0) * ny + ly) * ws, ((kz1 - kc0) * ny + ly) * ws);
        for ((o, &a), &b) in s.row.iter_mut().zip(&s.y[ra..ra + ws]).zip(&s.y[rb..rb + ws]) {
            *o = lerp(a, b, wz);
        }
        /// Cell x from its own taps (outside the groups).
        #[inline(always)]
        fn generic<const S: usize>(tap: (usize, usize, f32), c0: usize, row: &[f32], o: &mut [f32]) {
            let (x0, x1, wx) = tap;
            let (a, b) = (&row[S * (x0 - c0)..][..S], &row[S * (x1 - c0)..][..S]);
            for ((o, &a), &b) in o.iter_mut().zip(a).zip(b) {
                *o = lerp(a, b, wx);
            }
        }
        let generic = |x: usize, row: &[f32], o: &mut [f32]| generic::<S>(tx[x], c0, row, o);
        let row = &s.row[..];
        let o = &mut out[..S * len];
        // The groups of `factor` cells around each coarse cell m with 1 ≤ m ≤ nc − 2, whose
        // taps are the fixed pattern `group` computes; the cells outside them from their taps.
        let f = self.factor;
        let m0 = i0.div_ceil(f).max(1);
        let m1 = (i1 / f).min(dc.nx.saturating_sub(1)).max(m0);
        let (p0, p1) = (f * m0, f * m1);
        if p0 >= p1 {
            for (x, o) in (i0..i1).zip(o.chunks_exact_mut(S)) {
                generic(x, row, o);
            }
        } else {
            for (x, o) in (i0..p0).zip(o.chunks_exact_mut(S)) {
                generic(x, row, o);
            }
            let groups = &mut o[S * (p0 - i0)..S * (p1 - i0)];
            let (a, b) = (&row[S * (m0 - 1 - c0)..], &row[S * (m0 - c0)..]);
            if f == 2 {
                expand_groups::<S, 2>(a, b, groups);
            } else {
                expand_groups::<S, 4>(a, b, groups);
            }
            for (x, o) in (p1..i1).zip(o[S * (p1 - i0)..].chunks_exact_mut(S)) {
                generic(x, row, o);
            }
        }
        // The cells outside occupied bricks hold 0 (as the fine channels do).
        let bjk = (j / occ.brick.max(1), k / occ.brick.max(1));
        if s.last != Some(bjk) {
            Self::segments(occ, j, k, i0, i1, &mut s.segs);
            s.last = Some(bjk);
        }
        for &(a, b, on) in s.segs.iter() {
            if !on {
                o[S * (a - i0)..S * (b - i0)].fill(0.0);
            }
        }
    }

    /// The fine channels this field stands for: `sky` and, with the directional sky, `sky_dir`
    /// (each `cells()` long, zero outside the occupied bricks), by the interpolation
    /// [`occluded_at`] runs (the same values, bit for bit).
    pub fn materialise(&self) -> Result<(Vec<f32>, [Vec<f32>; 3])> {
        let mut sky = Vec::new();
        let mut dir: [Vec<f32>; 3] = Default::default();
        if !self.active {
            return Ok((sky, dir));
        }
        let d = self.fine;
        self.check(d)?;
        let n = self.channels();
        check_memory((d.cells() * 4 * n) as u64, &format!("the {d} fine channels"))?;
        let Some(occ) = &self.occupancy else { return Ok((Vec::new(), Default::default())) };
        sky = vec![0.0; d.cells()];
        for c in dir.iter_mut().take(n - 1) {
            *c = vec![0.0; d.cells()];
        }
        let mut outs = vec![sky.as_mut_slice()];
        outs.extend(dir.iter_mut().take(n - 1).map(|c| c.as_mut_slice()));
        interpolate(occ, d, self.dims, &self.taps, &self.srcs()[..n], outs, self.factor == 2);
        Ok((sky, dir))
    }
}

/// Mark occupied (with a positive majorant, if it had none) every brick of the coarse
/// occupancy holding a coarse cell that the interpolation of a cell of a fine occupied brick
/// reads, so the coarse kernels compute every value the interpolation needs.
pub(super) fn mark_read_bricks(
    fine: &Occupancy,
    d: Dims,
    taps: &[Vec<(usize, usize, f32)>; 3],
    coarse: &mut Occupancy,
) {
    let (b, bc) = (fine.brick.max(1), coarse.brick.max(1));
    let n = [d.nx, d.ny, d.nz];
    // Per fine brick index along each axis: the coarse bricks its cells read.
    let reads: Vec<Vec<(usize, usize)>> = (0..3)
        .map(|a| {
            (0..fine.bdims.as_array()[a])
                .map(|bi| {
                    let (x0, x1) = (bi * b, ((bi + 1) * b).min(n[a]) - 1);
                    (taps[a][x0].0 / bc, taps[a][x1].1 / bc + 1)
                })
                .collect()
        })
        .collect();
    let (fb, cb) = (fine.bdims, coarse.bdims);
    // The occupied fine bricks of each fine brick layer, listed once (every coarse layer reads
    // one to three fine layers).
    let occupied: Vec<Vec<(usize, usize)>> = (0..fb.nz)
        .into_par_iter()
        .map(|bk| {
            let layer = &fine.max[fb.index(0, 0, bk)..][..fb.nx * fb.ny];
            let on = layer.iter().enumerate().filter(|(_, m)| **m != 0.0);
            on.map(|(q, _)| (q % fb.nx, q / fb.nx)).collect()
        })
        .collect();
    // Parallel over the coarse brick layers (each marks only its own layer).
    coarse.max.par_chunks_mut(cb.nx * cb.ny).enumerate().for_each(|(ck, layer)| {
        for bk in (0..fb.nz).filter(|&bk| (reads[2][bk].0..reads[2][bk].1).contains(&ck)) {
            for &(bi, bj) in &occupied[bk] {
                for cj in reads[1][bj].0..reads[1][bj].1 {
                    for ci in reads[0][bi].0..reads[0][bi].1 {
                        let m = &mut layer[cj * cb.nx + ci];
                        if *m == 0.0 {
                            *m = f32::MIN_POSITIVE;
                        }
                    }
                }
            }
        }
    });
}

/// Trilinear interpolation of the coarse channels `srcs` (grid `dc`) into `outs` (grid `d`) on
/// the cells of the fine occupied bricks, parallel over z slices (per cell the same
/// arithmetic for any thread count): per fine row the four coarse rows around it blended in y
/// then z, then each cell between its two coarse x neighbours (weights from `coarse_taps`).
pub(super) fn interpolate(
    occ: &Occupancy,
    d: Dims,
    dc: Dims,
    [tx, ty, tz]: &[Vec<(usize, usize, f32)>; 3],
    srcs: &[&[f32]],
    outs: Vec<&mut [f32]>,
    pairs: bool,
) {
    let (tx, ty, tz) = (&tx[..], &ty[..], &tz[..]);
    let slice = d.nx * d.ny;
    let mut chunks: Vec<Vec<&mut [f32]>> = (0..d.nz).map(|_| Vec::with_capacity(outs.len())).collect();
    for out in outs {
        for (c, s) in chunks.iter_mut().zip(out.chunks_mut(slice)) {
            c.push(s);
        }
    }
    let ctx = Interp { occ, d, dc, taps: [tx, ty, tz], srcs, pairs };
    let (avx512, avx2) = (sweep::use_avx512(), sweep::use_avx2());
    chunks.into_par_iter().enumerate().for_each_init(
        || (Vec::new(), vec![vec![0.0f32; dc.nx]; srcs.len()]),
        |runs, (k, mut outs)| {
            #[cfg(target_arch = "x86_64")]
            {
                if avx512 {
                    // SAFETY: the CPU has AVX-512F (checked by `use_avx512`).
                    return unsafe { ctx.slice_avx512(k, &mut outs, runs) };
                }
                if avx2 {
                    // SAFETY: the CPU has AVX2 (checked by `use_avx2`).
                    return unsafe { ctx.slice_avx2(k, &mut outs, runs) };
                }
            }
            let _ = (avx512, avx2);
            ctx.slice(k, &mut outs, runs)
        },
    );
}

/// What the interpolation of one fine z slice reads.
struct Interp<'a> {
    occ: &'a Occupancy,
    d: Dims,
    dc: Dims,
    taps: [&'a [(usize, usize, f32)]; 3],
    srcs: &'a [&'a [f32]],
    /// The x taps are a 2× grid's (cells interpolated in pairs; else each from its taps).
    pairs: bool,
}

impl Interp<'_> {
    /// Fine slice k of every channel (`outs`: the channels' slices k). The SIMD builds are
    /// this code compiled for wider vectors: the same IEEE operations per cell (no FMA).
    #[inline(always)]
    fn slice_body(
        &self,
        k: usize,
        outs: &mut [&mut [f32]],
        (runs, blended): &mut (Vec<(usize, usize)>, Vec<Vec<f32>>),
    ) {
        let (d, dc) = (self.d, self.dc);
        let [tx, ty, tz] = self.taps;
        let bs = self.occ.brick.max(1);
        let (kz0, kz1, wz) = tz[k];
        for j in 0..d.ny {
            if j % bs == 0 {
                occupied_runs(self.occ, d, j, k, runs);
            }
            if runs.is_empty() {
                continue;
            }
            // The next row of the brick row has the same runs: its output lines are fetched
            // while this row is computed.
            if (j + 1) % bs != 0 && j + 1 < d.ny {
                let next = (j + 1) * d.nx;
                for out in outs.iter() {
                    for &(a, b) in runs.iter() {
                        sweep::prefetch(out, next + a, next + b);
                    }
                }
            }
            let (jy0, jy1, wy) = ty[j];
            let at = |jc: usize, kc: usize| dc.index(0, jc, kc);
            let starts = [at(jy0, kz0), at(jy1, kz0), at(jy0, kz1), at(jy1, kz1)];
            // Every channel's coarse row blended over the hull of the runs first, then every
            // channel expanded: a blended row is read back only after the other channels' blends
            // (reading it at once, at offsets of ±1 value, stalled on store forwarding).
            let (c0, c1) = (tx[runs[0].0].0, tx[runs[runs.len() - 1].1 - 1].1 + 1);
            // The coarse rows two fine rows on (the next coarse row pair), over this hull.
            if j + 2 < d.ny {
                let (ya, yb, _) = ty[j + 2];
                for src in self.srcs.iter() {
                    for r in [at(ya, kz0), at(yb, kz0), at(ya, kz1), at(yb, kz1)] {
                        sweep::prefetch(src, r + c0, r + c1);
                    }
                }
            }
            for (src, row) in self.srcs.iter().zip(blended.iter_mut()) {
                let rows = starts.map(|r| &src[r + c0..r + c1]);
                blend_rows(rows, wy, wz, &mut row[c0..c1]);
            }
            for (row, out) in blended.iter().zip(outs.iter_mut()) {
                let out = &mut out[j * d.nx..(j + 1) * d.nx];
                for &(a, b) in runs.iter() {
                    expand_row(row, tx, a, b, &mut out[a..b], self.pairs);
                }
            }
        }
    }

    fn slice(&self, k: usize, outs: &mut [&mut [f32]], scratch: &mut (Vec<(usize, usize)>, Vec<Vec<f32>>)) {
        self.slice_body(k, outs, scratch)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn slice_avx2(
        &self,
        k: usize,
        outs: &mut [&mut [f32]],
        scratch: &mut (Vec<(usize, usize)>, Vec<Vec<f32>>),
    ) {
        self.slice_body(k, outs, scratch)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2")]
    unsafe fn slice_avx512(
        &self,
        k: usize,
        outs: &mut [&mut [f32]],
        scratch: &mut (Vec<(usize, usize)>, Vec<Vec<f32>>),
    ) {
        self.slice_body(k, outs, scratch)
    }
}

#[inline(always)]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + t * (b - a)
}

/// `out` = the four coarse rows blended in y (`wy`: a→b, c→d) then z (`wz`).
#[inline(always)]
fn blend_rows([a, b, c, d]: [&[f32]; 4], wy: f32, wz: f32, out: &mut [f32]) {
    for ((((o, &a), &b), &c), &d) in out.iter_mut().zip(a).zip(b).zip(c).zip(d) {
        *o = lerp(lerp(a, b, wy), lerp(c, d, wy), wz);
    }
}

/// Fine cells `i0..i1` of a row from the blended coarse row `r` (x taps `tx` of a 2× coarser
/// grid): cell x between `r[x0]` and `r[x1]` with weight w. Inside the grid
/// (1 ≤ x ≤ 2·(nc − 1)) the taps are (x/2 − 1, x/2, 0.75) for even x and ((x−1)/2, (x+1)/2,
/// 0.25) for odd x, exactly what `coarse_taps` gives: those run as pairs (even, odd) around
/// the coarse cell x/2, over exact-length slices so the loop vectorises.
#[inline(always)]
pub(super) fn expand_row(
    r: &[f32],
    tx: &[(usize, usize, f32)],
    i0: usize,
    i1: usize,
    out: &mut [f32],
    pairs: bool,
) {
    let generic = |x: usize| {
        let (x0, x1, w) = tx[x];
        lerp(r[x0], r[x1], w)
    };
    // The pairs (2m, 2m + 1) with 1 ≤ 2m and 2m + 1 ≤ 2·(nc − 1): m in m0..m1.
    let m0 = i0.div_ceil(2).max(1);
    let m1 = (i1 / 2).min(r.len().saturating_sub(1)).max(m0);
    let (p0, p1) = (2 * m0, 2 * m1);
    if p0 >= p1 || !pairs {
        for (o, x) in out.iter_mut().zip(i0..i1) {
            *o = generic(x);
        }
        return;
    }
    for (o, x) in out[..p0 - i0].iter_mut().zip(i0..p0) {
        *o = generic(x);
    }
    let n = m1 - m0;
    // Coarse cells m − 1, m, m + 1 of pair i (m = m0 + i).
    let (l, c, h) = (&r[m0 - 1..m0 - 1 + n], &r[m0..m0 + n], &r[m0 + 1..m0 + 1 + n]);
    let pairs = &mut out[p0 - i0..p1 - i0];
    for i in 0..n {
        pairs[2 * i] = lerp(l[i], c[i], 0.75);
        pairs[2 * i + 1] = lerp(c[i], h[i], 0.25);
    }
    for (o, x) in out[p1 - i0..].iter_mut().zip(p1..i1) {
        *o = generic(x);
    }
}

/// The cells of whole groups around coarse cells m0, m0 + 1, … (`F` fine cells per coarse
/// cell, S channels per cell): cell r of group q lies between coarse cells m − 1 and m
/// (r < F/2) or m and m + 1, at the weight [`coarse_taps`] gives it, (r + ½)/F + ½ for r < F/2,
/// else (r + ½)/F − ½ (exact in binary: the taps' own values). `a` starts at coarse cell
/// m0 − 1, `b` at m0 (S values per coarse cell).
#[inline(always)]
fn expand_groups<const S: usize, const F: usize>(a: &[f32], b: &[f32], out: &mut [f32]) {
    let w: [f32; F] = std::array::from_fn(|r| {
        let c = (r as f32 + 0.5) / F as f32 - 0.5;
        if r < F / 2 {
            c + 1.0
        } else {
            c
        }
    });
    let n = out.len() / (S * F);
    if S == 4 {
        // Four channels: one 4-lane vector per cell (vectorised across the groups instead,
        // the compiler scatters the stores).
        let v = |s: &[f32], i: usize| glam::Vec4::from_slice(&s[4 * i..4 * i + 4]);
        for (q, o) in out.chunks_exact_mut(4 * F).enumerate() {
            let (lo, mid, hi) = (v(a, q), v(b, q), v(b, q + 1));
            for r in 0..F {
                let (x, y) = if r < F / 2 { (lo, mid) } else { (mid, hi) };
                (x + w[r] * (y - x)).write_to_slice(&mut o[4 * r..4 * r + 4]);
            }
        }
        return;
    }
    // Coarse cells m − 1, m and m + 1 of each group (zipped slices: no bounds checks, so the
    // loop vectorises).
    let (lo, mid, hi) =
        (a[..S * n].chunks_exact(S), b[..S * n].chunks_exact(S), b[S..S * (n + 1)].chunks_exact(S));
    for (((o, lo), mid), hi) in out.chunks_exact_mut(S * F).zip(lo).zip(mid).zip(hi) {
        for r in 0..F {
            let (x, y) = if r < F / 2 { (lo, mid) } else { (mid, hi) };
            for t in 0..S {
                o[S * r + t] = lerp(x[t], y[t], w[r]);
            }
        }
    }
}

/// `g[4x + c] = src[c][x]` (`g` 4× as long as each source): four cells at a time by a 4 × 4
/// transpose in SSE2 on x86-64 (moves only).
#[inline(always)]
fn interleave4(src: [&[f32]; 4], g: &mut [f32]) {
    let w = g.len() / 4;
    let [a, b, c, d] = src.map(|s| &s[..w]);
    let mut x = 0;
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        while x + 4 <= w {
            // SAFETY: SSE2 is baseline on x86-64; x + 4 ≤ w bounds the four-float loads of each
            // source (w long) and the sixteen-float store at 4x (g is 4w long).
            unsafe {
                let (r0, r1) = (_mm_loadu_ps(a.as_ptr().add(x)), _mm_loadu_ps(b.as_ptr().add(x)));
                let (r2, r3) = (_mm_loadu_ps(c.as_ptr().add(x)), _mm_loadu_ps(d.as_ptr().add(x)));
                let (t0, t1) = (_mm_unpacklo_ps(r0, r1), _mm_unpacklo_ps(r2, r3));
                let (t2, t3) = (_mm_unpackhi_ps(r0, r1), _mm_unpackhi_ps(r2, r3));
                let o = g.as_mut_ptr().add(4 * x);
                _mm_storeu_ps(o, _mm_movelh_ps(t0, t1));
                _mm_storeu_ps(o.add(4), _mm_movehl_ps(t1, t0));
                _mm_storeu_ps(o.add(8), _mm_movelh_ps(t2, t3));
                _mm_storeu_ps(o.add(12), _mm_movehl_ps(t3, t2));
            }
            x += 4;
        }
    }
    for x in x..w {
        g[4 * x..4 * x + 4].copy_from_slice(&[a[x], b[x], c[x], d[x]]);
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A pass that finds the kept buffers busy computes into fresh ones: the same values, and
    /// no wait (a wait here would deadlock the test).
    #[test]
    fn busy_buffers_give_the_same_sky() {
        let s = super::super::bench::blob_scene(40, 4, 0.2, 3, Vec3::new(0.3, -0.2, 0.9)).unwrap();
        let n = s.density.dims.cells();
        let run = |b: &SkyBuffers| {
            let (mut a, mut x, mut y, mut z) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            occluded_at(&s, 6, 0.7, SkyRes::Half, b, &mut a, Some([&mut x, &mut y, &mut z])).unwrap();
            [a, x, y, z]
        };
        let b = SkyBuffers::default();
        let free = run(&b);
        let held = b.0.lock().unwrap();
        let busy = run(&b);
        drop(held);
        assert!(free == busy);
        assert!(free[0].iter().any(|&v| v > 0.0 && v < 1.0));
    }

    /// A field that last stood for a 4× coarser grid (the coarse light's sky, retargeted)
    /// and then holds channels of a 2× coarser grid for the same fine grid interpolates them
    /// with the 2× taps: the values of a fresh field holding them.
    #[test]
    fn hold_after_retarget_uses_the_taps_of_its_grid() {
        let s = super::super::bench::blob_scene(24, 2, 0.2, 3, Vec3::Z).unwrap();
        let d = s.density.dims;
        let half = |d: Dims| Dims { nx: d.nx.div_ceil(2), ny: d.ny.div_ceil(2), nz: d.nz.div_ceil(2) };
        let (dc, dc4) = (half(d), half(half(d)));
        let ramp = |n: usize, k: f32| (0..n).map(|i| 0.25 + k * (i % 97) as f32 / 97.0).collect::<Vec<f32>>();
        let occ = s.occupancy.clone();
        let mut reused = CoarseSkyField::default();
        reused.hold((ramp(dc4.cells(), 0.5), Default::default()), dc4, dc, occ.clone(), false);
        reused.retarget(d, occ.clone(), 4);
        reused.hold((ramp(dc.cells(), 0.7), Default::default()), dc, d, occ.clone(), false);
        let mut fresh = CoarseSkyField::default();
        fresh.hold((ramp(dc.cells(), 0.7), Default::default()), dc, d, occ, false);
        let (a, b) = (reused.materialise().unwrap().0, fresh.materialise().unwrap().0);
        assert!(a.iter().any(|&v| v > 0.0));
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    }

    /// An empty grid (no occupied brick) on the coarse path: all zero, nothing computed.
    #[test]
    fn empty_grid_coarse_sky_is_zero() {
        let mut s = super::super::bench::blob_scene(24, 2, 0.1, 5, Vec3::Z).unwrap();
        let d = s.density.dims;
        let grid = nimbus_density::DensityGrid::from_data(d, s.density.bbox, vec![0.0; d.cells()]).unwrap();
        s.occupancy = Arc::new(Occupancy::build(&grid, 4));
        s.density = Arc::new(grid);
        let mut a = vec![0.0; d.cells()];
        occluded_at(&s, 14, 1.0, SkyRes::Half, &SkyBuffers::default(), &mut a, None).unwrap();
        assert!(a.iter().all(|&v| v == 0.0));
    }
}
