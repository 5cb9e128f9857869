//! The light-model plug-ins: `single`, `mfs`, `octaves`.

use super::sweep::{self, transmittance, SweepSpec};
use super::{march, sky, LightModel, LightVolume};
use crate::VolumeScene;
use nimbus_core::{
    geom::check_memory, Dims, Entry, Error, ParamKind, ParamSpec, PluginInfo, PluginKind, Resolved, Result,
};
use nimbus_density::Occupancy;
use rayon::prelude::*;
use std::f32::consts::PI;
use std::sync::Arc;

/// How the optical depth toward the sun is integrated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Integrator {
    /// Per-voxel ray, exact integral of the trilinear field (Simpson per interpolation cell),
    /// skipping empty bricks. Error: rounding only. Cost: O(cells · path length).
    Exact,
    /// Parallel rays from the light (see [`super::lattice`]): exact along each ray, one
    /// bilinear interpolation between rays per cell. Cost: O(cells).
    Lattice,
    /// Plane sweep with bilinear resampling of τ (see [`super::sweep`]). Cost: O(cells); the
    /// resampling blurs τ sideways (by ≈ √(m·f(1−f)) cells after m planes of cloud, f the
    /// fractional offset), exact when the sun lies along a grid axis.
    Sweep,
}

/// The ambient sky term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SkyTerm {
    /// No sky light in the volume (`sky` channel empty).
    None,
    /// Every point sees the whole sky: sky(x) = 1.
    Unoccluded,
    /// Average of e^(−κ·τ(x, ω')) over a Lebedev quadrature of `dirs` directions, and with
    /// `directional` its first moment (the `sky_dir` channels), computed at resolution `res`.
    Occluded { dirs: usize, kappa: f32, directional: bool, res: sky::SkyRes },
}

impl SkyTerm {
    fn channel(&self) -> bool {
        !matches!(self, SkyTerm::None)
    }
    fn directional(&self) -> bool {
        matches!(self, SkyTerm::Occluded { directional: true, .. })
    }
    /// Whether a pass into `out` leaves the sky in coarse form: the consumer deferred the fine
    /// sky and this term is an occluded sky computed on the coarse grid for `scene`.
    fn defers(&self, scene: &VolumeScene, out: &LightVolume) -> bool {
        match *self {
            SkyTerm::Occluded { kappa, res, .. } => out.coarse_sky.deferred() && res.coarse_for(scene, kappa),
            _ => false,
        }
    }
    fn fill_channels(&self, scene: &VolumeScene, buffers: &sky::SkyBuffers, out: SkyOut) -> Result<()> {
        match (*self, out) {
            (SkyTerm::None, _) => Ok(()),
            (SkyTerm::Unoccluded, SkyOut::Fine(sky, _)) => {
                sky::unoccluded(scene, sky);
                Ok(())
            }
            (SkyTerm::Occluded { dirs, kappa, directional, res }, SkyOut::Fine(sky, sky_dir)) => {
                let [x, y, z] = sky_dir;
                let dir = directional.then_some([x.as_mut_slice(), y.as_mut_slice(), z.as_mut_slice()]);
                sky::occluded_at(scene, dirs, kappa, res, buffers, sky, dir)
            }
            (SkyTerm::Occluded { dirs, kappa, directional, .. }, SkyOut::Coarse(field)) => {
                sky::occluded_coarse(scene, dirs, kappa, directional, buffers, field)
            }
            (SkyTerm::Unoccluded, SkyOut::Coarse(_)) => {
                Err(Error::new("internal: an unoccluded sky has no coarse form"))
            }
        }
    }
}

/// Where a pass writes its sky: the fine channels, or the volume's coarse field.
enum SkyOut<'a> {
    Fine(&'a mut [f32], &'a mut [Vec<f32>; 3]),
    Coarse(&'a mut sky::CoarseSkyField),
}

impl<'a> SkyOut<'a> {
    /// The fine channels of `out`, or its coarse field when `deferred` (see [`SkyTerm::defers`]).
    fn of(out: &'a mut LightVolume, deferred: bool) -> (SkyOut<'a>, &'a mut Vec<f32>, &'a mut Vec<f32>) {
        let LightVolume { sun, ms, sky, sky_dir, coarse_sky, .. } = out;
        let o = if deferred { SkyOut::Coarse(coarse_sky) } else { SkyOut::Fine(sky, sky_dir) };
        (o, sun, ms)
    }
}

/// Run the sun pass `sun` and fill the sky channels. The six-direction sky (a parallel brick
/// kernel) runs beside a single-worker sun sweep: two coarse tasks instead of a sweep whose
/// workers meet at a barrier every plane. Results do not depend on which runs where.
fn sun_and_sky(
    scene: &VolumeScene,
    term: SkyTerm,
    buffers: &sky::SkyBuffers,
    out: SkyOut,
    sun: impl FnOnce() + Send,
) -> Result<()> {
    if matches!(term, SkyTerm::Occluded { dirs: 6, .. }) && rayon::current_num_threads() > 1 {
        rayon::join(|| sweep::serial(sun), || term.fill_channels(scene, buffers, out)).1
    } else {
        sun();
        term.fill_channels(scene, buffers, out)
    }
}

/// Make `out` ready for a computation on `scene`: the used channels sized and zero outside the
/// occupied bricks (only the bricks `stale` marked occupied can hold old values), the unused
/// channels empty.
///
/// `deferred` (see [`SkyTerm::defers`]): the sky goes to the coarse field, so the fine sky
/// channels are emptied too; otherwise the coarse field is released (the fine channels hold
/// the sky, or there is none).
pub(super) fn prepare(
    scene: &VolumeScene,
    out: &mut LightVolume,
    used: [bool; 4],
    stale: Option<&Occupancy>,
    deferred: bool,
) -> Result<()> {
    let used = if deferred { [used[0], used[1], false, false] } else { used };
    if !deferred {
        out.coarse_sky.release();
    }
    let n = scene.density.dims.cells();
    let occ = &scene.occupancy;
    let d = scene.density.dims;
    let b = occ.brick.max(1);
    let want = Dims { nx: d.nx.div_ceil(b), ny: d.ny.div_ceil(b), nz: d.nz.div_ceil(b) };
    if occ.brick == 0 || occ.bdims != want || occ.max.len() != want.cells() {
        return Err(Error::new(format!(
            "the occupancy ({} bricks of {} cells) does not belong to the {d} density grid",
            occ.bdims, occ.brick
        ))
        .with_help("rebuild the occupancy from the density (Occupancy::build) after changing the grid"));
    }
    let count = used.iter().take(3).filter(|u| **u).count() + if used[3] { 3 } else { 0 };
    check_memory((n * 4 * count) as u64, &format!("a {} light volume", scene.density.dims))?;
    let same =
        stale.is_some_and(|s| s.brick == occ.brick && s.bdims == occ.bdims) && out.dims == scene.density.dims;
    // Bricks that became empty (their old values must go), found in one pass over the bricks
    // for all channels (a pass per channel cost ≈ 3 ms at 256³ with 4³ bricks).
    let emptied: Vec<usize> = match stale {
        Some(st) if same => (0..occ.max.len()).filter(|&bx| st.max[bx] > 0.0 && occ.max[bx] == 0.0).collect(),
        _ => Vec::new(),
    };
    let [dx, dy, dz] = &mut out.sky_dir;
    let used = [used[0], used[1], used[2], used[3], used[3], used[3]];
    for (ch, u) in [&mut out.sun, &mut out.ms, &mut out.sky, dx, dy, dz].into_iter().zip(used) {
        if !u {
            *ch = Vec::new();
        } else if ch.len() != n {
            *ch = vec![0.0; n];
        } else if same {
            for &bx in &emptied {
                let (bi, bj, bk) = (
                    bx % occ.bdims.nx,
                    (bx / occ.bdims.nx) % occ.bdims.ny,
                    bx / (occ.bdims.nx * occ.bdims.ny),
                );
                for k in bk * b..((bk + 1) * b).min(d.nz) {
                    for j in bj * b..((bj + 1) * b).min(d.ny) {
                        let row = d.index(0, j, k);
                        ch[row + bi * b..row + ((bi + 1) * b).min(d.nx)].fill(0.0);
                    }
                }
            }
        } else {
            ch.fill(0.0);
        }
    }
    out.dims = d;
    out.bbox = scene.density.bbox;
    Ok(())
}

/// Optical depth toward the sun, exact, on occupied cells (0 elsewhere), parallel over z slices.
pub fn exact_tau(scene: &VolumeScene) -> Vec<f32> {
    let d = scene.density.dims;
    let occ = &scene.occupancy;
    let b = occ.brick;
    let dir = scene.sun.dir;
    let sigma = scene.medium.sigma_t as f64;
    let mut tau = vec![0.0f32; d.cells()];
    tau.par_chunks_mut(d.nx * d.ny).enumerate().for_each(|(k, slice)| {
        for j in 0..d.ny {
            for bi in 0..occ.bdims.nx {
                if occ.max[occ.bdims.index(bi, j / b, k / b)] == 0.0 {
                    continue;
                }
                for i in bi * b..((bi + 1) * b).min(d.nx) {
                    let c = glam::Vec3::new(i as f32, j as f32, k as f32);
                    let t = sigma * march::density_integral(&scene.density, occ, c, dir);
                    slice[j * d.nx + i] = t.min(1e30) as f32;
                }
            }
        }
    });
    tau
}

/// Sun channels computed from the optical depth τ toward the sun by `emit`.
fn sun_channels<const N: usize>(
    scene: &VolumeScene,
    integrator: Integrator,
    emit: impl Fn(f32) -> [f32; N] + Sync,
    mut outs: [&mut Vec<f32>; N],
) {
    match integrator {
        Integrator::Exact => {
            let tau = exact_tau(scene);
            super::for_each_occupied(scene, |i| {
                let v = emit(tau[i]);
                for (o, x) in outs.iter_mut().zip(v) {
                    o[i] = x;
                }
            });
        }
        Integrator::Lattice => {
            let g = &scene.density;
            super::lattice::lattice(
                g,
                &scene.occupancy,
                scene.medium.sigma_t,
                scene.sun.dir,
                emit,
                outs.map(|o| o.as_mut_slice()),
            )
        }
        Integrator::Sweep => sweep::sweep(
            scene,
            SweepSpec {
                dir: scene.sun.dir,
                default: 0.0,
                step: |prev, tau| (prev + tau).min(1e30),
                emit,
                outs: outs.map(|o| o.as_mut_slice()),
                accumulate: false,
            },
        ),
    }
}

/// Single scattering (Blinn 1982, Dobashi 2000): sun(x) = e^(−∫σ_t ds toward the sun).
#[derive(Debug, Clone)]
pub struct Single {
    pub integrator: Integrator,
    pub sky: SkyTerm,
    /// The coarse sky's buffers, kept between passes.
    pub sky_buffers: Arc<sky::SkyBuffers>,
}

impl LightModel for Single {
    fn name(&self) -> &str {
        "single"
    }
    fn compute_into(
        &self,
        scene: &VolumeScene,
        out: &mut LightVolume,
        stale: Option<&Occupancy>,
    ) -> Result<()> {
        let deferred = self.sky.defers(scene, out);
        prepare(scene, out, [true, false, self.sky.channel(), self.sky.directional()], stale, deferred)?;
        let (sky, sun, _) = SkyOut::of(out, deferred);
        sun_and_sky(scene, self.sky, &self.sky_buffers, sky, || {
            sun_channels(scene, self.integrator, |tau| [transmittance(tau)], [sun])
        })
    }
}

/// The discrete form of Harris's light pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MfsForm {
    /// Harris's recurrence per plane step as printed: I_k = (T_k + g_k/I_k)·I_{k−1}, with
    /// g_k = a·τ_k·p(l,−l)·γ·I_k (p in 1/sr), the factor capped at 1 so no energy is created.
    Harris,
    /// The same model integrated exactly over each step, I_k = I_{k−1}·e^(−(1−c)·τ_k),
    /// c = a·p(l,−l)·γ ≤ a: the limit of Harris's recurrence for thin steps, so the result
    /// does not depend on the grid resolution. Swept as the effective optical depth
    /// (1−c)·τ, resampled bilinearly, and exponentiated per occupied cell.
    Exact,
}

/// Harris's multiple forward scattering light pass (paper §3, Harris 2001–2003).
#[derive(Debug, Clone)]
pub struct Mfs {
    /// Solid angle γ of the forward cone, in sr.
    pub gamma: f32,
    /// Albedo, or None for the medium's.
    pub albedo: Option<f32>,
    /// p(l, −l) in 1/sr, or None for the phase function's forward value.
    pub forward: Option<f32>,
    pub form: MfsForm,
    pub sky: SkyTerm,
    /// The coarse sky's buffers, kept between passes.
    pub sky_buffers: Arc<sky::SkyBuffers>,
}

impl Mfs {
    /// The forward gain per unit optical depth, c = a·p(l,−l)·γ, capped at the albedo (the
    /// cone cannot hold more light than is scattered).
    pub fn gain(&self, scene: &VolumeScene) -> f32 {
        let a = self.albedo.unwrap_or(scene.medium.albedo);
        let p = self.forward.unwrap_or_else(|| scene.phase.forward());
        let c = a * p.max(0.0) * self.gamma;
        if c.is_finite() {
            c.min(a)
        } else {
            a
        }
    }
}

impl LightModel for Mfs {
    fn name(&self) -> &str {
        "mfs"
    }
    fn compute_into(
        &self,
        scene: &VolumeScene,
        out: &mut LightVolume,
        stale: Option<&Occupancy>,
    ) -> Result<()> {
        let deferred = self.sky.defers(scene, out);
        prepare(scene, out, [true, false, self.sky.channel(), self.sky.directional()], stale, deferred)?;
        let c = self.gain(scene);
        let flush = sweep::flush;
        let (sky, sun, _) = SkyOut::of(out, deferred);
        let outs = [sun.as_mut_slice()];
        let sun_pass = || match self.form {
            MfsForm::Exact => {
                // I = e^(−(1−c)·τ): sweep the effective optical depth (bilinear resampling of
                // τ_eff, additive, no exponential per step) and exponentiate once per
                // occupied cell.
                let k = 1.0 - c;
                sweep::sweep(
                    scene,
                    SweepSpec {
                        dir: scene.sun.dir,
                        default: 0.0,
                        step: |prev, tau| (prev + k * tau).min(1e30),
                        emit: |t| [transmittance(t)],
                        outs,
                        accumulate: false,
                    },
                )
            }
            MfsForm::Harris => sweep::sweep(
                scene,
                SweepSpec {
                    dir: scene.sun.dir,
                    default: 1.0,
                    step: |prev, tau| flush(prev * (transmittance(tau) + c * tau).min(1.0)),
                    emit: |i| [i],
                    outs,
                    accumulate: false,
                },
            ),
        };
        sun_and_sky(scene, self.sky, &self.sky_buffers, sky, sun_pass)
    }
}

/// Multiple-scattering octaves (after Wrenninge et al. 2013), beyond the paper:
/// sun(x) = T, ms(x) = (1/4π)·Σ_{i=1}^{n−1} (a_s·c)^i · T^(b^i), T = e^(−τ_sun), with a_s the
/// albedo. Octave i stands for light scattered about i more times: weaker (c^i, one albedo per
/// event) but reaching deeper (extinction scaled by b^i). Higher octaves are stored
/// isotropic (Wrenninge's lobe contraction g·b^i makes them nearly so). The sky term fades with
/// the diffusive rate κ = √(3(1−a)(1−a·g)) so the white furnace holds.
#[derive(Debug, Clone)]
pub struct Octaves {
    pub octaves: usize,
    /// Extinction scale per octave (Wrenninge's a).
    pub b: f32,
    /// Contribution per octave before albedo (Wrenninge's c).
    pub c: f32,
    pub integrator: Integrator,
    pub sky: SkyTerm,
    /// `sky` with κ from diffusion when true (else κ = 1, single-scattered sky).
    pub sky_diffusive: bool,
    /// Weight of the diffuse term: sunlight that entered anywhere on the cloud and diffused to
    /// x, ms += diffuse·a/(4π)·V(x), V the diffusive visibility (the sky quadrature with κ).
    pub diffuse: f32,
    /// The coarse sky's buffers, kept between passes.
    pub sky_buffers: Arc<sky::SkyBuffers>,
}

impl LightModel for Octaves {
    fn name(&self) -> &str {
        "octaves"
    }
    fn compute_into(
        &self,
        scene: &VolumeScene,
        out: &mut LightVolume,
        stale: Option<&Occupancy>,
    ) -> Result<()> {
        let a = scene.medium.albedo;
        let mut weights = Vec::new();
        let mut rates = Vec::new();
        for i in 1..self.octaves {
            weights.push((a * self.c).powi(i as i32) / (4.0 * PI));
            rates.push(self.b.powi(i as i32));
        }
        let kappa = sky::diffusion_kappa(a, scene.phase.mean_cosine());
        let (dirs, res) = match self.sky {
            SkyTerm::Occluded { dirs, res, .. } => (dirs, res),
            _ => (6, sky::SkyRes::Full),
        };
        let term = match self.sky {
            SkyTerm::Occluded { dirs, directional, res, .. } if self.sky_diffusive => {
                SkyTerm::Occluded { dirs, kappa, directional, res }
            }
            s => s,
        };
        // The diffuse term reads the fine sky channel: no coarse form then.
        let deferred = self.diffuse <= 0.0 && term.defers(scene, out);
        prepare(scene, out, [true, true, self.sky.channel(), self.sky.directional()], stale, deferred)?;
        let (sky, sun, ms) = SkyOut::of(out, deferred);
        // The sun pass beside the sky term (as `mfs` runs them; the same values).
        let sun_pass = || {
            if weights.is_empty() {
                // One octave (as `escape` runs it): ms = flush(0) = 0. Without the loop over
                // the weights the emission inlines and vectorises.
                sun_channels(scene, self.integrator, |tau| [transmittance(tau), 0.0], [sun, ms]);
            } else {
                sun_channels(
                    scene,
                    self.integrator,
                    |tau| {
                        let mut m = 0.0;
                        for (w, r) in weights.iter().zip(&rates) {
                            m += w * transmittance(r * tau);
                        }
                        [transmittance(tau), sweep::flush(m)]
                    },
                    [sun, ms],
                );
            }
        };
        sun_and_sky(scene, term, &self.sky_buffers, sky, sun_pass)?;
        if self.diffuse > 0.0 {
            // The diffusive visibility: the sky channel when it is that, else computed apart.
            let own;
            let vis: &[f32] = if matches!(self.sky, SkyTerm::Occluded { .. }) && self.sky_diffusive {
                &out.sky
            } else {
                let mut v = vec![0.0; out.sun.len()];
                sky::occluded_at(scene, dirs, kappa, res, &self.sky_buffers, &mut v, None)?;
                own = v;
                &own
            };
            let k = self.diffuse * a / (4.0 * PI);
            let ms = &mut out.ms;
            super::for_each_occupied(scene, |i| ms[i] += k * vis[i]);
        }
        Ok(())
    }
}

pub(super) fn integrator_spec(default: &str) -> ParamSpec {
    ParamSpec::choice(
        "integrator",
        default,
        &["exact", "lattice", "sweep"],
        "optical depth toward the sun: exact per-voxel rays, a lattice of exact parallel rays (one interpolation), or the plane sweep (blurs)",
    )
}

pub(super) fn sky_specs(default: &str, dirs: &str) -> [ParamSpec; 4] {
    [
        ParamSpec::choice(
            "sky",
            default,
            &["occluded", "unoccluded", "none"],
            "ambient sky term: averaged transmittance over directions, 1 everywhere, or none",
        ),
        ParamSpec::choice(
            "sky_dirs",
            dirs,
            &["6", "14", "26"],
            "directions of the sky quadrature (one sweep each)",
        ),
        ParamSpec::bool(
            "sky_directional",
            true,
            "also store the sky's first moment (sky_dir) so renderers weight the sky by the phase function",
        ),
        ParamSpec::choice(
            "sky_res",
            "auto",
            &["auto", "1", "2"],
            "resolution of the occluded sky: 1 the density grid, 2 a grid 2x coarser per axis (the sky kernels on 1/8 of the cells, interpolated back trilinearly), auto = 2 on grids of >= 2 Mi cells whose coarse cells are <= 1 reduced optical depth thick (kappa*sigma_t*max density*2h), else 1",
        ),
    ]
}

pub(super) fn integrator_of(r: &Resolved) -> Integrator {
    match r.text("integrator") {
        "exact" => Integrator::Exact,
        "lattice" => Integrator::Lattice,
        _ => Integrator::Sweep,
    }
}

pub(super) fn sky_of(r: &Resolved) -> Result<SkyTerm> {
    Ok(match r.text("sky") {
        "none" => SkyTerm::None,
        "unoccluded" => SkyTerm::Unoccluded,
        _ => {
            let dirs: usize =
                r.text("sky_dirs").parse().map_err(|_| Error::new("sky_dirs is not a number"))?;
            sky::lebedev(dirs)?;
            SkyTerm::Occluded {
                dirs,
                kappa: 1.0,
                directional: r.bool("sky_directional"),
                res: sky::SkyRes::parse(r.text("sky_res"))?,
            }
        }
    })
}

pub(super) fn info(name: &str, doc: &str, params: Vec<ParamSpec>) -> PluginInfo {
    PluginInfo { kind: PluginKind::LightModel, name: name.into(), doc: doc.into(), params }
}

/// The registry entries of every light model, in listing order.
pub fn light_entries() -> Vec<Entry<Arc<dyn LightModel>>> {
    let [sky, sky_dirs, sky_directional, sky_res] = sky_specs("occluded", "14");
    // mfs is the paper's real-time model: its error is the missing multiple scattering (−68 %
    // on the Mitsuba check), so it takes the cheaper sky quadrature (6 sweeps instead of 14).
    let [_, mfs_sky_dirs, _, _] = sky_specs("occluded", "6");
    let single = Entry::new(
        info(
            "single",
            "single scattering: sun transmittance e^(-tau) toward the sun, plus the occluded sky",
            vec![
                integrator_spec("exact"),
                sky.clone(),
                sky_dirs.clone(),
                sky_directional.clone(),
                sky_res.clone(),
            ],
        ),
        |r: &Resolved| -> Result<Arc<dyn LightModel>> {
            Ok(Arc::new(Single {
                integrator: integrator_of(r),
                sky: sky_of(r)?,
                sky_buffers: Default::default(),
            }))
        },
    );
    let mfs = Entry::new(
        info(
            "mfs",
            "Harris's multiple forward scattering: sunlight gains a*p(l,-l)*gamma per unit optical depth",
            vec![
                ParamSpec::float("gamma", 0.09, ParamKind::float(0.0, 4.0 * std::f64::consts::PI), "forward cone solid angle in sr (Harris: 0.09)"),
                ParamSpec::float("albedo", -1.0, ParamKind::float(-1.0, 1.0), "albedo of the forward gain; negative: the medium's"),
                ParamSpec::float("forward", -1.0, ParamKind::float(-1.0, 1e6), "p(l,-l) in 1/sr; negative: the phase function's forward value"),
                ParamSpec::choice("form", "exact", &["exact", "harris"], "exact: each step integrated exactly (resolution-independent); harris: the printed recurrence"),
                sky.clone(),
                mfs_sky_dirs,
                sky_directional.clone(),
                sky_res.clone(),
            ],
        ),
        |r: &Resolved| -> Result<Arc<dyn LightModel>> {
            let opt = |k: &str| {
                let v = r.f64(k) as f32;
                (v >= 0.0).then_some(v)
            };
            Ok(Arc::new(Mfs {
                gamma: r.f64("gamma") as f32,
                albedo: opt("albedo"),
                forward: opt("forward"),
                form: if r.text("form") == "harris" { MfsForm::Harris } else { MfsForm::Exact },
                sky: sky_of(r)?,
                sky_buffers: Default::default(),
            }))
        },
    );
    let octaves = Entry::new(
        info(
            "octaves",
            "multiple-scattering octaves (Wrenninge): sun T plus isotropic sum (albedo*c)^i T^(b^i), diffusive sky",
            vec![
                ParamSpec::int("octaves", 4, 1, 16, "number of octaves (1 = single scattering)"),
                ParamSpec::float("b", 0.3, ParamKind::float_open(0.0, 1.0), "extinction scale per octave (calibrated on the Mitsuba check: 0.3)"),
                ParamSpec::float("c", 0.7, ParamKind::float(0.0, 0.8), "contribution per octave, times the albedo (calibrated: 0.7; <= 0.8 keeps ms below a white diffuser 1/pi)"),
                integrator_spec("lattice"),
                sky,
                sky_dirs,
                sky_directional,
                sky_res,
                ParamSpec::bool("sky_diffusive", true, "sky fades with the diffusive rate sqrt(3(1-a)(1-a g)) instead of e^(-tau)"),
                ParamSpec::float("diffuse", 0.0, ParamKind::float(0.0, 4.0), "weight of diffused sunlight, ms += diffuse*a/(4 pi)*diffusive visibility"),
            ],
        ),
        |r: &Resolved| -> Result<Arc<dyn LightModel>> {
            Ok(Arc::new(Octaves {
                octaves: r.i64("octaves") as usize,
                b: r.f64("b") as f32,
                c: r.f64("c") as f32,
                integrator: integrator_of(r),
                sky: sky_of(r)?,
                sky_diffusive: r.bool("sky_diffusive"),
                diffuse: r.f64("diffuse") as f32,
                sky_buffers: Default::default(),
            }))
        },
    );
    use super::coarse::{with_res, AUTO_MIN_CELLS, AUTO_MIN_CELLS_CHEAP};
    vec![
        with_res(single, AUTO_MIN_CELLS_CHEAP),
        with_res(mfs, AUTO_MIN_CELLS_CHEAP),
        with_res(octaves, AUTO_MIN_CELLS),
        with_res(super::escape::entry(), AUTO_MIN_CELLS),
    ]
}
