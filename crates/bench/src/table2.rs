//! The paper's Table 2: frames per second of the whole frame for single / common / large-scale
//! scenes at five grid sizes, beside the paper's figures and the project's targets.
//!
//! A frame costs, with `s` automaton steps per frame (the scene's automaton rate divided by its
//! frame rate), lit per step as the scene pipeline does by default (`relight("auto")`):
//!   s·(step + density update + light pass + lit-volume build) + b·blend + render
//! where `b` is the fraction of frames that fall between two steps and blend their lit volumes.

use crate::procedural::SceneKind;
use crate::table::{check_cells, check_columns, Cell, Goal, Table};
use crate::timing::fps;
use nimbus_core::{Dims, Result};

/// The light model Table 2 times unless told otherwise: the paper's own (Harris's multiple
/// forward scattering), so the fps compare like with like; `--light escape` times nimbus's
/// default, more accurate model.
pub const PAPER_LIGHT: &str = "mfs";

/// The paper's Table 2 (fps on an i5-2380P, 2 cores), rows in [`crate::scenes::TABLE2_GRIDS`]
/// order, columns single / common / large.
pub const PAPER_FPS: [[f64; 3]; 5] = [
    [211.0, 197.0, 182.0],
    [117.0, 109.0, 102.0],
    [98.0, 83.0, 53.0],
    [74.0, 50.0, 29.0],
    [38.0, 29.0, 15.0],
];

fn col(kind: SceneKind) -> usize {
    match kind {
        SceneKind::Single => 0,
        SceneKind::Common => 1,
        SceneKind::Large => 2,
    }
}

fn row(dims: Dims) -> Option<usize> {
    crate::scenes::TABLE2_GRIDS.iter().position(|&(x, y, z)| dims == Dims { nx: x, ny: y, nz: z })
}

/// The paper's fps for a grid and scene type (None for grids the paper did not list).
pub fn paper_fps(dims: Dims, kind: SceneKind) -> Option<f64> {
    row(dims).map(|r| PAPER_FPS[r][col(kind)])
}

/// The whole-frame targets (2 cores, 512×512): 64³, 128³ and 256³ only.
pub fn target_fps(dims: Dims, kind: SceneKind) -> Option<f64> {
    let t = match (dims.nx, dims.ny, dims.nz) {
        (64, 64, 64) => [350.0, 320.0, 280.0],
        (128, 128, 128) => [200.0, 170.0, 140.0],
        (256, 256, 256) => [100.0, 85.0, 60.0],
        _ => return None,
    };
    Some(t[col(kind)])
}

/// Median seconds of each stage of one frame, and how often each runs per frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameCost {
    /// Automaton steps per frame.
    pub steps_per_frame: f64,
    /// One automaton step.
    pub step: f64,
    /// Density update after one step.
    pub density: f64,
    /// One temporal blend of two steps' lit volumes.
    pub blend: f64,
    /// Blends per frame (frames between two steps).
    pub blends_per_frame: f64,
    /// One light pass with its lit-volume build.
    pub light: f64,
    /// Light passes per frame.
    pub lights_per_frame: f64,
    /// Eye pass at the frame's resolution.
    pub render: f64,
}

impl FrameCost {
    /// Amortised seconds per frame of each stage: (automaton, density update, blend, light,
    /// render).
    pub fn per_frame(&self) -> [f64; 5] {
        [
            self.steps_per_frame * self.step,
            self.steps_per_frame * self.density,
            self.blends_per_frame * self.blend,
            self.lights_per_frame * self.light,
            self.render,
        ]
    }

    pub fn frame_seconds(&self) -> f64 {
        self.per_frame().iter().sum()
    }
}

/// Column names of the Table 2 report.
pub fn columns() -> Vec<String> {
    let mut c: Vec<String> = [
        "grid",
        "scene",
        "cover %",
        "step ms",
        "density ms",
        "blend ms",
        "light ms",
        "render ms",
        "frame ms",
        "frame CPU ms",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    c.extend(check_columns("fps"));
    c
}

/// One row: wall-clock stage times amortised per frame (ms), the frame's wall and CPU time (all
/// threads), and fps (wall) against target and paper.
pub fn row_cells(dims: Dims, kind: SceneKind, coverage: f64, cost: &FrameCost, cpu: &FrameCost) -> Vec<Cell> {
    let ms = cost.per_frame().map(|s| s * 1e3);
    let frame = cost.frame_seconds();
    let mut r = vec![Cell::text(dims.to_string()), Cell::text(kind.name()), Cell::Num(100.0 * coverage, 1)];
    r.extend(ms.iter().map(|&m| Cell::Num(m, 3)));
    r.push(Cell::Num(frame * 1e3, 3));
    r.push(Cell::Num(cpu.frame_seconds() * 1e3, 3));
    r.extend(check_cells(fps(frame), target_fps(dims, kind).map(Goal::AtLeast), paper_fps(dims, kind)));
    r
}

/// An empty Table 2 with its title.
pub fn new_table(title_suffix: &str) -> Table {
    Table::new("table2", &format!("Table 2: whole-frame fps, 512x512{title_suffix}"), columns())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_and_targets_by_grid() {
        let d = |x, y, z| Dims { nx: x, ny: y, nz: z };
        assert_eq!(paper_fps(d(64, 64, 64), SceneKind::Single), Some(211.0));
        assert_eq!(paper_fps(d(256, 128, 128), SceneKind::Common), Some(50.0));
        assert_eq!(paper_fps(d(256, 256, 256), SceneKind::Large), Some(15.0));
        assert_eq!(paper_fps(d(32, 32, 32), SceneKind::Large), None);
        assert_eq!(target_fps(d(128, 128, 128), SceneKind::Common), Some(170.0));
        assert_eq!(target_fps(d(128, 128, 64), SceneKind::Common), None);
        assert_eq!(target_fps(d(256, 256, 256), SceneKind::Large), Some(60.0));
    }

    #[test]
    fn frame_cost_amortises_steps() {
        let c = FrameCost {
            steps_per_frame: 0.25,
            step: 0.004,
            density: 0.002,
            blend: 0.001,
            blends_per_frame: 0.5,
            light: 0.003,
            lights_per_frame: 1.0,
            render: 0.005,
        };
        let p = c.per_frame();
        assert!((p[0] - 0.001).abs() < 1e-12 && (p[1] - 0.0005).abs() < 1e-12 && p[2] == 0.0005);
        assert!((c.frame_seconds() - 0.010).abs() < 1e-12);
        let mut t = new_table("");
        t.push(row_cells(Dims { nx: 64, ny: 64, nz: 64 }, SceneKind::Single, 0.1, &c, &c));
        let s = t.render();
        assert!(s.contains("100") && s.contains(">= 350") && s.contains("211") && s.contains("MISS"), "{s}");
    }
}

/// What `bench scenes` measures.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenesPlan {
    pub grids: Vec<Dims>,
    pub kinds: Vec<SceneKind>,
    /// Automaton steps before timing starts (clouds form).
    pub warmup_steps: u64,
    /// Timed automaton steps (each followed by a timed density update).
    pub steps: usize,
    /// Timed frames (render each, and a blend of the two steps' lit volumes every other one).
    pub frames: usize,
    /// Light passes timed per step (each of the last two steps is lit this many times).
    pub light_reps: usize,
    pub width: u32,
    /// Light model and parameters of every frame.
    pub light: String,
    pub light_params: nimbus_core::Params,
}

impl ScenesPlan {
    pub fn for_options(opts: &crate::BenchOptions) -> ScenesPlan {
        let all: Vec<Dims> = opts.grids.clone().unwrap_or_else(|| {
            crate::scenes::TABLE2_GRIDS.iter().map(|&(x, y, z)| Dims { nx: x, ny: y, nz: z }).collect()
        });
        let (steps, frames) = if opts.quick {
            (4, 5)
        } else if opts.full {
            (15, 21)
        } else {
            (7, 9)
        };
        ScenesPlan {
            grids: all,
            kinds: SceneKind::ALL.to_vec(),
            warmup_steps: 100,
            steps,
            frames,
            light_reps: if opts.quick { 2 } else { 4 },
            width: 512,
            light: opts.light.clone().unwrap_or_else(|| PAPER_LIGHT.to_string()),
            light_params: opts.light_params.clone(),
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    crate::Stats::from_seconds({
        v.retain(|x| x.is_finite());
        &v
    })
    .median
}

/// Time one (grid, kind): automaton steps with density updates, then frames blending between
/// the last two steps, relit and rendered. Returns the wall-clock and the CPU-time (all
/// threads) medians per stage, and the cloud cover.
pub fn measure_scene(
    plugins: &nimbus_registry::Registry,
    plan: &ScenesPlan,
    dims: Dims,
    kind: SceneKind,
    seed: u64,
) -> Result<(FrameCost, FrameCost, f64)> {
    use crate::timing::time_once_cpu as time_once;
    use nimbus_core::{Params, Value};
    use std::sync::Arc;
    let light = plugins.lights.create(&plan.light, &plan.light_params)?;
    let kernel = plugins.kernels.create(crate::sim::KERNEL, &Params::new())?;
    let mut sim = crate::sim::SimScene::new(kind, dims, seed, &kernel, plan.warmup_steps)?;
    let (mut step_t, mut dens_t) = (Vec::new(), Vec::new());
    let (mut step_c, mut dens_c) = (Vec::new(), Vec::new());
    for _ in 0..plan.steps {
        let (r, w, c) = time_once(|| sim.step());
        r?;
        step_t.push(w);
        step_c.push(c);
        let (r, w, c) = time_once(|| sim.update_density());
        r?;
        dens_t.push(w);
        dens_c.push(c);
    }
    let coverage = sim.coverage();
    let phase = plugins.phases.create("fan2014", &Params::new().with("g", Value::Float(0.3)))?;
    let renderer = plugins.renderers.create("raster", &nimbus_render::preset("raster", "default")?)?;
    let bbox = crate::procedural::bench_bbox(dims);
    let camera = crate::scenes::framing_camera(&bbox, crate::scenes::VIEW_DIR, plan.width, plan.width);
    let sun = nimbus_illumination::Sun::new(
        crate::scenes::sun_dir(crate::scenes::Lighting::TopLeft, crate::scenes::VIEW_DIR),
        2.5,
    )?;
    let scene_of = |density: Arc<nimbus_density::DensityGrid>,
                    occupancy: Arc<nimbus_density::Occupancy>|
     -> Result<nimbus_illumination::VolumeScene> {
        Ok(nimbus_illumination::VolumeScene {
            density,
            occupancy,
            medium: nimbus_illumination::Medium::new(16.0, 0.98)?,
            phase: phase.clone(),
            sun,
            sky: nimbus_illumination::Sky::new(0.08)?,
        })
    };
    // Per step, as the pipeline: the step's density handed to the light model, its light pass
    // and the packed lit volume (timed together), for the previous and the current step.
    let (mut light_t, mut light_c) = (Vec::new(), Vec::new());
    // The pipeline lends each step the buffers of the step lit two steps before; so do the
    // repetitions here (the first, with fresh buffers, is a warm-up).
    type StepLit =
        (nimbus_illumination::VolumeScene, nimbus_illumination::LightVolume, nimbus_render::LitVolume);
    let mut lit: Vec<StepLit> = Vec::new();
    for rep in 0..=plan.light_reps.max(1) {
        for (k, current) in [false, true].into_iter().enumerate() {
            let old = (lit.len() > k).then(|| lit.remove(k));
            let (step_lit, tl, cl) = time_once(|| -> Result<StepLit> {
                let (g, o) = sim.step_shared(current);
                let scene = scene_of(g, Arc::new(o.clone()))?;
                let (lv, lit) = match old {
                    Some((prev, lv, lit)) => nimbus_scene::engines::light_scene(
                        light.as_ref(),
                        &scene,
                        Some((lv, &prev.occupancy, lit)),
                    )?,
                    None => nimbus_scene::engines::light_scene(light.as_ref(), &scene, None)?,
                };
                Ok((scene, lv, lit))
            });
            lit.insert(k, step_lit?);
            if rep > 0 {
                light_t.push(tl);
                light_c.push(cl);
            }
        }
    }
    let (mut blend_t, mut render_t) = (Vec::new(), Vec::new());
    let (mut blend_c, mut render_c) = (Vec::new(), Vec::new());
    let mut blended = lit[0].2.clone();
    let mut img = nimbus_core::Image::new(plan.width, plan.width);
    // One warm-up frame, then frames alternating on a step (α = 0) and halfway (α = ½).
    for f in 0..=plan.frames {
        let alpha = if f % 2 == 0 { 0.5 } else { 0.0 };
        let (scene, lv, step_lit) = &lit[0];
        let frame_lit = if alpha > 0.0 {
            let (r, tb, cb) = time_once(|| {
                nimbus_render::LitVolume::blend_into(step_lit, &lit[1].2, alpha, &mut blended)?;
                nimbus_density::Occupancy::blend(&scene.occupancy, &lit[1].0.occupancy, alpha)
            });
            r?;
            if f > 0 {
                blend_t.push(tb);
                blend_c.push(cb);
            }
            &blended
        } else {
            step_lit
        };
        let mut input = nimbus_render::RenderInput::new(scene, Some(lv), &camera);
        input.lit = Some(frame_lit);
        // The displayed frame's buffer is reused, as a viewer presenting frames would.
        let (r, tr, cr) = time_once(|| renderer.render_into(&input, &mut img));
        r?;
        if !img.is_valid() {
            return Err(nimbus_core::Error::new(format!(
                "{kind:?} at {dims}: the frame has non-finite pixels"
            )));
        }
        if f > 0 {
            render_t.push(tr);
            render_c.push(cr);
        }
    }
    let spf = crate::sim::AUTOMATON_RATE / crate::sim::FRAME_RATE;
    let cost = |step, density, blend, light, render| FrameCost {
        steps_per_frame: spf,
        step: median(step),
        density: median(density),
        blend: median(blend),
        // With k = 1/s frames per step, k − 1 of every k frames fall between two steps.
        blends_per_frame: (1.0 - spf).max(0.0),
        light: median(light),
        lights_per_frame: spf,
        render: median(render),
    };
    Ok((
        cost(step_t, dens_t, blend_t, light_t, render_t),
        cost(step_c, dens_c, blend_c, light_c, render_c),
        coverage,
    ))
}

/// `nimbus bench scenes`: the paper's Table 2.
pub fn run(opts: &crate::BenchOptions) -> Result<()> {
    let plan = ScenesPlan::for_options(opts);
    let plugins = nimbus_registry::Registry::builtin();
    let mut report = crate::Report::start("scenes", &opts.command);
    let mut table = new_table("");
    for &dims in &plan.grids {
        for &kind in &plan.kinds {
            let (cost, cpu, coverage) = measure_scene(&plugins, &plan, dims, kind, opts.seed)?;
            let cells = row_cells(dims, kind, coverage, &cost, &cpu);
            let [a, d, b, l, r] = cost.per_frame().map(|s| s * 1e3);
            println!(
                "  {dims} {:<6}: {:.2} ms/frame, {:.2} ms CPU (automaton {a:.3}, density {d:.3}, blend {b:.3}, light {l:.3}, render {r:.3}; cover {:.1} %)",
                kind.name(),
                cost.frame_seconds() * 1e3,
                cpu.frame_seconds() * 1e3,
                coverage * 100.0
            );
            table.push(cells);
        }
    }
    table.note(format!(
        "frame = {s:.2} x (automaton step + incremental density update + light pass with lit-volume build) + {b:.2} x blend of two steps' lit volumes + raster render into the reused framebuffer; stage columns are per frame (amortised)",
        s = crate::sim::AUTOMATON_RATE / crate::sim::FRAME_RATE,
        b = (1.0 - crate::sim::AUTOMATON_RATE / crate::sim::FRAME_RATE).max(0.0),
    ));
    table.note("light once per automaton step, frames blend the two steps' lit volumes: the scene pipeline's default (relight(\"auto\") with a fixed sun); relight(\"frame\") lights every frame's blended density instead");
    let lp: Vec<String> = plan.light_params.0.iter().map(|(k, v)| format!("{k}={v}")).collect();
    table.note(format!(
        "light model: {} {}{}",
        plan.light,
        if lp.is_empty() { "(defaults)".to_string() } else { lp.join(" ") },
        if plan.light == PAPER_LIGHT {
            format!(
                " - the paper's method, like for like with its fps; scenes default to the more accurate {} (--light {})",
                nimbus_scene::DEFAULT_LIGHT,
                nimbus_scene::DEFAULT_LIGHT
            )
        } else {
            String::new()
        }
    ));
    if !plan.light_params.0.contains_key("res") {
        table.note(format!(
            "light resolution: res=auto, the light on the grid 2x coarser per axis where its cells are <= {} optical depths thick (escape and octaves from 128^3, mfs and single from 256^3), interpolated back; --light-param res=1 for the full grid",
            nimbus_illumination::light::coarse::AUTO_MAX_DEPTH
        ));
    }
    table.note(format!(
        "automaton rate {} steps/s at {} fps (the scene defaults); medians of {} steps and {} frames after {} warm-up steps",
        crate::sim::AUTOMATON_RATE,
        crate::sim::FRAME_RATE,
        plan.steps,
        plan.frames,
        plan.warmup_steps
    ));
    table.note("scenes: eq. 6 + extinction (T_ext = 2), LuckyCloud sources per cloud; gaussian kernel; fan2014 phase g = 0.3; raster default preset, 512x512");
    table.note("frame CPU ms: CPU time of all threads per frame (CLOCK_PROCESS_CPUTIME_ID, rayon's idle spinning included); a loaded machine (see the load average) inflates the wall-clock columns and fps, not this one");
    table.note(
        "paper: i5-2380P 2 cores, image size not stated; targets: this project's (64^3, 128^3, 256^3 only)",
    );
    report.add(table);
    for p in report.write(&opts.out)? {
        println!("wrote {}", p.display());
    }
    Ok(())
}
