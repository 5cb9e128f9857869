//! `nimbus bench render`: per-frame render time at 512×512 for the paper's three scene kinds
//! (Table 2: single cloud, common scene, many clouds) at 64³, 128³ and 256³, per renderer and
//! preset, with each one's error against a converged reference beside it.
//!
//! Scenes are procedural (ellipsoid metaball clusters with Wyvill's field function, as Dobashi
//! splats them) so the benchmark depends on no other stage; the light is a plain sun sweep.

use crate::{preset, renderer_entries, LitVolume, RenderInput, Renderer};
use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Camera, Catalog, Dims, Image, PluginKind, Result};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::light::bench::BenchHg;
use nimbus_illumination::{LightVolume, Medium, Sky, Sun, VolumeScene};
use rayon::prelude::*;
use std::fmt::Write;
use std::sync::Arc;
use std::time::Instant;

/// The three scene kinds of the paper's Table 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    Single,
    Common,
    Many,
}

impl SceneKind {
    pub const ALL: [SceneKind; 3] = [SceneKind::Single, SceneKind::Common, SceneKind::Many];

    /// The kind a profiling driver's argument names (`common`, `many`; anything else or none:
    /// the single cloud).
    pub fn from_arg(arg: Option<&str>) -> SceneKind {
        match arg {
            Some("common") => SceneKind::Common,
            Some("many") => SceneKind::Many,
            _ => SceneKind::Single,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Single => "single cloud",
            SceneKind::Common => "common scene",
            SceneKind::Many => "many clouds",
        }
    }
}

/// Wyvill's field function f(a) = −4/9 a⁶ + 17/9 a⁴ − 22/9 a² + 1 for a ≤ 1, taking a².
fn wyvill(a2: f32) -> f32 {
    if a2 >= 1.0 {
        return 0.0;
    }
    let a4 = a2 * a2;
    // The polynomial has a double root at a² = 1: near it rounding can leave -1e-8, and a
    // density must never be negative.
    (-4.0 / 9.0 * a4 * a2 + 17.0 / 9.0 * a4 - 22.0 / 9.0 * a2 + 1.0).max(0.0)
}

/// Ellipsoid blobs (centre, radii) of `kind` in the unit box, deterministic in `seed`.
pub fn blobs(kind: SceneKind, seed: u64) -> Vec<(Vec3, Vec3)> {
    let mut r = SplitMix64::stream(seed, 0xb10b, 0, 0);
    let (clouds, size) = match kind {
        SceneKind::Single => (1, 0.28),
        SceneKind::Common => (5, 0.16),
        SceneKind::Many => (24, 0.085),
    };
    let mut out = Vec::new();
    for c in 0..clouds {
        let centre = if clouds == 1 {
            Vec3::new(0.5, 0.5, 0.4)
        } else {
            Vec3::new(0.12 + 0.76 * r.next_f32(), 0.12 + 0.76 * r.next_f32(), 0.25 + 0.3 * r.next_f32())
        };
        let s = size * (0.8 + 0.4 * r.next_f32()) * if c == 0 { 1.0 } else { 0.9 };
        for _ in 0..10 {
            let off = Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, 0.6 * r.next_f32() - 0.1) * s * 1.2;
            let rad = Vec3::new(1.0, 1.0, 0.75) * s * (0.45 + 0.4 * r.next_f32());
            out.push((centre + off, rad));
        }
    }
    out
}

/// Density grid of `n³` cells over the unit box from [`blobs`].
pub fn blob_density(kind: SceneKind, n: usize, seed: u64) -> Result<DensityGrid> {
    let dims = Dims::new(n, n, n, 4.0)?;
    let bbox = Bbox::new(Vec3::ZERO, Vec3::ONE)?;
    let mut g = DensityGrid::zeros(dims, bbox)?;
    let bl = blobs(kind, seed);
    let h = 1.0 / n as f32;
    g.data.par_chunks_mut(n * n).enumerate().for_each(|(k, plane)| {
        let z = (k as f32 + 0.5) * h;
        for (c, r) in &bl {
            let dzn = (z - c.z) / r.z;
            if dzn.abs() >= 1.0 {
                continue;
            }
            let lo = |v: f32, rr: f32| (((v - rr) / h - 0.5).floor().max(0.0) as usize).min(n - 1);
            let hi = |v: f32, rr: f32| (((v + rr) / h - 0.5).ceil().max(0.0) as usize).min(n - 1);
            for j in lo(c.y, r.y)..=hi(c.y, r.y) {
                let dy = ((j as f32 + 0.5) * h - c.y) / r.y;
                for i in lo(c.x, r.x)..=hi(c.x, r.x) {
                    let dx = ((i as f32 + 0.5) * h - c.x) / r.x;
                    plane[j * n + i] += wyvill(dx * dx + dy * dy + dzn * dzn);
                }
            }
        }
        for v in plane.iter_mut() {
            *v = v.min(1.0);
        }
    });
    Ok(g)
}

/// Sun transmittance by a plane sweep from the top layer down (sun above the horizon, `dir.z` >
/// 0.2): τ at a cell is τ bilinearly interpolated in the layer above where the sun ray crosses
/// it, plus the trapezoid of σ_t over the step. `sky` gets e^{−τ/2} as a crude sky-visibility.
pub fn sweep_light(g: &DensityGrid, medium: Medium, sun_dir: Vec3) -> LightVolume {
    let d = g.dims;
    let s = sun_dir.normalize();
    let hs = g.bbox.cell_size(d);
    let sz = s.z.max(0.2);
    // Path length of the unit sun direction between two layers.
    let len = hs.z / sz;
    let (ox, oy) = (s.x / sz * hs.z / hs.x, s.y / sz * hs.z / hs.y);
    let mut tau = vec![0.0f32; d.cells()];
    let plane = d.nx * d.ny;
    for k in (0..d.nz).rev() {
        let (done, rest) = tau.split_at_mut((k + 1) * plane);
        let cur = &mut done[k * plane..];
        for j in 0..d.ny {
            for i in 0..d.nx {
                let sig = medium.sigma_t * g.at(i, j, k);
                cur[j * d.nx + i] = if k + 1 == d.nz {
                    0.5 * sig * len
                } else {
                    let (x, y) = (i as f32 + ox, j as f32 + oy);
                    let up = if x < 0.0 || y < 0.0 || x > (d.nx - 1) as f32 || y > (d.ny - 1) as f32 {
                        (0.0, 0.0)
                    } else {
                        let (i0, j0) = (
                            (x as usize).min(d.nx.saturating_sub(2)),
                            (y as usize).min(d.ny.saturating_sub(2)),
                        );
                        let (i1, j1) = ((i0 + 1).min(d.nx - 1), (j0 + 1).min(d.ny - 1));
                        let (fx, fy) = (x - i0 as f32, y - j0 as f32);
                        let above = &rest[..plane];
                        let t = |i: usize, j: usize| above[j * d.nx + i];
                        let sg = |i: usize, j: usize| g.at(i, j, k + 1);
                        let bl = |f: &dyn Fn(usize, usize) -> f32| {
                            let a = f(i0, j0) + fx * (f(i1, j0) - f(i0, j0));
                            let b = f(i0, j1) + fx * (f(i1, j1) - f(i0, j1));
                            a + fy * (b - a)
                        };
                        (bl(&t), medium.sigma_t * bl(&sg))
                    };
                    up.0 + 0.5 * (sig + up.1) * len
                };
            }
        }
    }
    LightVolume {
        dims: d,
        bbox: g.bbox,
        sun: tau.iter().map(|t| (-t).exp()).collect(),
        ms: Vec::new(),
        sky: tau.iter().map(|t| (-0.5 * t).exp()).collect(),
        sky_dir: Default::default(),
        coarse_sky: Default::default(),
        coarse_light: Default::default(),
    }
}

/// A benchmark scene and its light.
pub fn bench_scene(kind: SceneKind, n: usize) -> Result<(VolumeScene, LightVolume)> {
    bench_scene_seeded(kind, n, 7)
}

/// [`bench_scene`] with the blobs of `seed`.
pub fn bench_scene_seeded(kind: SceneKind, n: usize, seed: u64) -> Result<(VolumeScene, LightVolume)> {
    let g = blob_density(kind, n, seed)?;
    let medium = Medium::new(25.0, 0.95)?;
    let sun = Sun::new(Vec3::new(-0.4, 0.3, 1.0), 1.0)?;
    let light = sweep_light(&g, medium, sun.dir);
    let occupancy = Arc::new(Occupancy::build(&g, 4));
    let scene = VolumeScene {
        density: Arc::new(g),
        occupancy,
        medium,
        phase: Arc::new(BenchHg(0.5)),
        sun,
        sky: Sky::new(0.3)?,
    };
    Ok((scene, light))
}

/// The benchmark camera: outside the unit box, looking at its middle.
pub fn bench_camera(size: u32) -> Camera {
    Camera {
        origin: Vec3::new(0.5, -1.1, 0.55),
        target: Vec3::new(0.5, 0.5, 0.4),
        up: Vec3::Z,
        fov: 45.0,
        width: size,
        height: size,
    }
}

/// Relative RMS error of RGB, over pixels where the reference has alpha > 0.01.
pub fn rel_rmse(img: &Image, reference: &Image) -> f64 {
    let (mut e, mut r) = (0.0f64, 0.0f64);
    for (a, b) in img.data.iter().zip(&reference.data) {
        if b[3] > 0.01 {
            for c in 0..3 {
                e += ((a[c] - b[c]) as f64).powi(2);
                r += (b[c] as f64).powi(2);
            }
        }
    }
    if r == 0.0 {
        0.0
    } else {
        (e / r).sqrt()
    }
}

/// CPU time of the whole process in ns ([`nimbus_core::cputime`]), or `None`.
fn cpu_ns() -> Option<u64> {
    nimbus_core::cputime::process_cpu_seconds().map(|s| (s * 1e9) as u64)
}

/// Wall-clock median (ms) of `frames` runs after one warm-up, and the mean CPU ms per run summed
/// over threads (robust on a shared machine: idle 2-core wall time ≈ CPU / 2).
fn timed(mut f: impl FnMut() -> Result<()>, frames: usize) -> Result<(f64, Option<f64>)> {
    f()?; // warm-up
    let mut t = Vec::with_capacity(frames);
    let c0 = cpu_ns();
    for _ in 0..frames {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = c0.and_then(|c0| cpu_ns().map(|c1| (c1.saturating_sub(c0)) as f64 / 1e6 / frames as f64));
    t.sort_by(|a, b| a.total_cmp(b));
    Ok((t[t.len() / 2], cpu))
}

fn median_ms(f: impl FnMut() -> Result<()>, frames: usize) -> Result<f64> {
    Ok(timed(f, frames)?.0)
}

fn fmt_cpu(c: Option<f64>) -> String {
    c.map_or("-".into(), |c| format!("{c:.2}"))
}

/// The 1-minute load average (other processes on the machine), if known.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(String::from))
        .unwrap_or("?".into())
}

/// Run the benchmark over `sizes` (grid edge), `frames` timed frames each; returns the table.
pub fn bench_table(sizes: &[usize], frames: usize) -> Result<String> {
    let cat = Catalog::new(PluginKind::Renderer, renderer_entries());
    let mut out = String::new();
    let _ = writeln!(
        out,
        "render bench: 512x512, median of {frames} frames after warm-up, {} threads, load average {}; \
         cpu = CPU ms per frame summed over threads (idle 2-core wall ≈ cpu / 1.9); error = relative \
         RMS of RGB over cloud pixels vs march step 0.1 (no jitter, no early exit)",
        rayon::current_num_threads(),
        load_average()
    );
    let _ = writeln!(
        out,
        "| scene | grid | bricks | lit build ms | renderer | preset | ms/frame | cpu ms | target | rel. error |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|");
    let cam = bench_camera(512);
    for &n in sizes {
        for kind in SceneKind::ALL {
            let (scene, light) = bench_scene(kind, n)?;
            let mut lit = None;
            let build = median_ms(
                || {
                    lit = Some(LitVolume::build(&scene, &light)?);
                    Ok(())
                },
                frames.min(3),
            )?;
            let lit = lit.expect("built above");
            let input = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), &cam) };
            let reference =
                crate::march::March { step: 0.1, exit: 0.0, jitter: false, samples: 1 }.render(&input)?;
            for r in ["raster", "march"] {
                for q in crate::PRESETS {
                    let rend: Arc<dyn Renderer> = cat.create(r, &preset(r, q)?)?;
                    // One framebuffer reused across frames, as a frame loop does.
                    let mut img = Image::new(0, 0);
                    let (ms, cpu) = timed(|| rend.render_into(&input, &mut img), frames)?;
                    let err = rel_rmse(&img, &reference);
                    let target = match (r, q, n) {
                        ("raster", "default", 128) => "≤ 5",
                        ("raster", "default", 256) => "≤ 10",
                        _ => "",
                    };
                    let _ = writeln!(
                        out,
                        "| {} | {n}³ | {} | {build:.1} | {r} | {q} | {ms:.2} | {} | {target} | {:.2} % |",
                        kind.name(),
                        lit.occupied_bricks(),
                        fmt_cpu(cpu),
                        err * 100.0
                    );
                }
            }
        }
    }
    Ok(out)
}

/// The primitive study: raster slice spacing, volume scale and tile size against the per-pixel
/// ray marcher, on one scene.
pub fn primitive_table(kind: SceneKind, n: usize, frames: usize) -> Result<String> {
    use crate::march::March;
    use crate::raster::{Jitter, Raster};
    let (scene, light) = bench_scene(kind, n)?;
    let lit = LitVolume::build(&scene, &light)?;
    let cam = bench_camera(512);
    let input = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), &cam) };
    let reference = March { step: 0.1, exit: 0.0, jitter: false, samples: 1 }.render(&input)?;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "primitive study: {} at {n}³, 512x512, median of {frames} frames, load average {}",
        kind.name(),
        load_average()
    );
    let _ = writeln!(out, "| variant | ms/frame | cpu ms | rel. error |");
    let _ = writeln!(out, "|---|---|---|---|");
    let r = Raster { scale: 1, jitter: Jitter::On, ..Raster::default() };
    let variants: Vec<(String, Box<dyn Renderer>)> = vec![
        ("raster slices step 0.5".into(), Box::new(Raster { step: 0.5, ..r })),
        ("raster slices step 1".into(), Box::new(Raster { step: 1.0, ..r })),
        ("raster slices step 2".into(), Box::new(Raster { step: 2.0, ..r })),
        ("raster slices step 3".into(), Box::new(Raster { step: 3.0, ..r })),
        ("raster step 2, tile 8".into(), Box::new(Raster { step: 2.0, tile: 8, ..r })),
        ("raster step 2, tile 32".into(), Box::new(Raster { step: 2.0, tile: 32, ..r })),
        ("raster step 2, scale 2".into(), Box::new(Raster { step: 2.0, scale: 2, ..r })),
        ("raster step 2, scale 3".into(), Box::new(Raster { step: 2.0, scale: 3, ..r })),
        ("raster step 2, scale auto".into(), Box::new(Raster { step: 2.0, scale: 0, ..r })),
        ("raster step 2, no jitter".into(), Box::new(Raster { step: 2.0, jitter: Jitter::Off, ..r })),
        ("march rays step 1".into(), Box::new(March { step: 1.0, ..March::default() })),
        ("march rays step 2".into(), Box::new(March { step: 2.0, ..March::default() })),
    ];
    for (name, rend) in variants {
        let mut img = Image::new(0, 0);
        let (ms, cpu) = timed(|| rend.render_into(&input, &mut img), frames)?;
        let err = rel_rmse(&img, &reference);
        let _ = writeln!(out, "| {name} | {ms:.2} | {} | {:.2} % |", fmt_cpu(cpu), err * 100.0);
    }
    Ok(out)
}

/// The quick table of the targets: per scene kind at each size, the lit-volume build (fresh, and
/// `rebuild` into the previous volume's buffers as the pipeline does), the blend of two lit volumes (the whole-frame pipeline's per-frame light cost) and the default
/// raster frame, with its error against the converged `march` reference.
pub fn quick_table(sizes: &[usize], frames: usize) -> Result<String> {
    use crate::raster::Raster;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "render quick bench: 512x512, median of {frames} frames after warm-up, {} threads, load average {}; \
         cpu = CPU ms per call summed over threads",
        rayon::current_num_threads(),
        load_average()
    );
    let _ = writeln!(
        out,
        "| scene | grid | bricks | lit build ms (cpu) | rebuild ms (cpu) | blend ms (cpu) | raster default ms/frame | cpu ms | target | rel. error |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|");
    let cam = bench_camera(512);
    // Every scene, and the single cloud again with the directional sky that every default light
    // model stores (a second trilinear read per sample).
    let cases = SceneKind::ALL.map(|k| (k, false)).into_iter().chain([(SceneKind::Single, true)]);
    for &n in sizes {
        for (kind, dir) in cases.clone() {
            let (scene, mut light) = bench_scene(kind, n)?;
            if dir {
                with_sky_dir(&mut light);
            }
            let mut lit = None;
            let (build, build_cpu) = timed(
                || {
                    lit = Some(LitVolume::build(&scene, &light)?);
                    Ok(())
                },
                frames,
            )?;
            let mut lit = lit.expect("built above");
            let (rebuild, rebuild_cpu) = timed(|| lit.rebuild(&scene, &light), frames)?;
            // The other endpoint of a blend: the next automaton step's cloud, here the same
            // kind with other blobs (differing occupancy).
            let (scene_b, mut light_b) = bench_scene_seeded(kind, n, 8)?;
            if dir {
                with_sky_dir(&mut light_b);
            }
            let lit_b = LitVolume::build(&scene_b, &light_b)?;
            let mut blended = lit.clone();
            let mut alpha = 0.0f32;
            let (blend, blend_cpu) = timed(
                || {
                    alpha = (alpha + 0.37) % 1.0;
                    LitVolume::blend_into(&lit, &lit_b, alpha, &mut blended)
                },
                frames,
            )?;
            let input = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), &cam) };
            let reference =
                crate::march::March { step: 0.1, exit: 0.0, jitter: false, samples: 1 }.render(&input)?;
            let rend = Raster::default();
            let mut img = Image::new(0, 0);
            let (ms, cpu) = timed(|| rend.render_into(&input, &mut img), frames)?;
            let err = rel_rmse(&img, &reference);
            let target = match n {
                128 => "≤ 5",
                256 => "≤ 10",
                _ => "",
            };
            let _ = writeln!(
                out,
                "| {}{} | {n}³ | {} | {build:.2} ({}) | {rebuild:.2} ({}) | {blend:.2} ({}) | {ms:.2} | {} | {target} | {:.2} % |",
                kind.name(),
                if dir { " + directional sky" } else { "" },
                lit.occupied_bricks(),
                fmt_cpu(build_cpu),
                fmt_cpu(rebuild_cpu),
                fmt_cpu(blend_cpu),
                fmt_cpu(cpu),
                err * 100.0
            );
        }
    }
    Ok(out)
}

/// Give `light` a directional sky of a third of the sky's magnitude, as the default light models
/// store one (|ḡ|·|sky_dir| ≤ sky for any phase function).
fn with_sky_dir(light: &mut LightVolume) {
    light.sky_dir = [0.3, -0.2, 0.1].map(|c| light.sky.iter().map(|s| c * s).collect());
}

/// `nimbus bench render --quick`: [`quick_table`] at 128³ and 256³, 7 frames each.
pub fn run_bench_quick() -> Result<()> {
    print!("{}", quick_table(&[128, 256], 7)?);
    Ok(())
}

/// `nimbus bench render`: the full table (64³, 128³, 256³; 5 frames each), printed.
pub fn run_bench() -> Result<()> {
    print!("{}", quick_table(&[128, 256], 7)?);
    print!("{}", bench_table(&[64, 128, 256], 5)?);
    print!("{}", primitive_table(SceneKind::Single, 128, 5)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bench scenes are valid densities (finite, never negative: the Wyvill polynomial
    /// rounds below zero next to its rim), so code that checks them — the coarse sky's
    /// downsampled grid — accepts them.
    #[test]
    fn blob_densities_are_valid_grids() {
        for kind in [SceneKind::Single, SceneKind::Common, SceneKind::Many] {
            let g = blob_density(kind, 64, 7).unwrap();
            assert!(g.data.iter().any(|&v| v > 0.0));
            DensityGrid::from_data(g.dims, g.bbox, g.data).unwrap();
        }
    }
}
