//! Path-tracer throughput: camera paths per second and scattering events per second on a
//! procedural cumulus of the Mitsuba check's size (48×48×40 cells, σ_t = 18, albedo 0.98).

use super::{PathMode, PathTracer};
use crate::{Medium, PhaseFunction, Sky, Sun, VolumeScene};
use glam::Vec3;
use nimbus_core::{Bbox, Camera, Dims, Result};
use nimbus_density::{DensityGrid, Occupancy};
use std::sync::Arc;
use std::time::Instant;

/// A deterministic cloud of overlapping smooth blobs in [−1, 1]² × [0, 1.4], density in [0, 1].
pub fn bench_cloud(nx: usize, ny: usize, nz: usize) -> Result<DensityGrid> {
    let dims = Dims::new(nx, ny, nz, 4.0)?;
    let bbox = Bbox::new(Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 1.4))?;
    let blobs = [
        (Vec3::new(0.0, 0.0, 0.55), 0.45),
        (Vec3::new(0.35, 0.1, 0.5), 0.35),
        (Vec3::new(-0.3, -0.15, 0.45), 0.33),
        (Vec3::new(0.1, -0.3, 0.8), 0.3),
        (Vec3::new(-0.1, 0.3, 0.75), 0.28),
    ];
    let h = bbox.cell_size(dims);
    let mut data = vec![0.0f32; dims.cells()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let p = bbox.min + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * h;
                let f: f32 =
                    blobs.iter().map(|(c, r)| (1.0 - (p - *c).length_squared() / (r * r)).max(0.0)).sum();
                data[dims.index(i, j, k)] = (2.0 * f).min(1.0);
            }
        }
    }
    DensityGrid::from_data(dims, bbox, data)
}

/// The scene and camera of the Mitsuba check around [`bench_cloud`].
pub fn bench_scene(phase: Arc<dyn PhaseFunction>, size: u32) -> Result<(VolumeScene, Camera)> {
    let grid = bench_cloud(48, 48, 40)?;
    let occ = Occupancy::build(&grid, 4);
    let scene = VolumeScene {
        density: Arc::new(grid),
        occupancy: Arc::new(occ),
        medium: Medium::new(18.0, 0.98)?,
        phase,
        sun: Sun::new(Vec3::new(-0.4, 0.5, 0.77), 2.5)?,
        sky: Sky::new(0.08)?,
    };
    let cam = Camera {
        origin: Vec3::new(2.3, -2.1, 1.2),
        target: Vec3::new(0.0, 0.0, 0.5),
        up: Vec3::Z,
        fov: 32.0,
        width: size,
        height: size,
    };
    Ok((scene, cam))
}

/// One measured configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct PathBenchRow {
    pub mode: PathMode,
    pub spp: u32,
    /// Median seconds per render.
    pub seconds: f64,
    pub paths_per_s: f64,
    pub scatter_events_per_s: f64,
    pub tracking_steps_per_s: f64,
    /// Scattering events per camera path.
    pub bounces: f64,
}

/// Throughput of both modes on [`bench_scene`] at `size`² pixels, median of `reps` renders.
pub fn path_bench_rows(
    phase: Arc<dyn PhaseFunction>,
    size: u32,
    spp: u32,
    reps: usize,
) -> Result<Vec<PathBenchRow>> {
    let (scene, cam) = bench_scene(phase, size)?;
    let mut rows = Vec::new();
    for mode in [PathMode::SingleScatter, PathMode::Full] {
        let pt = PathTracer { spp, seed: 1, mode, max_depth: None };
        let mut times = Vec::new();
        let mut stats = Default::default();
        for _ in 0..reps.max(1) {
            let t = Instant::now();
            stats = pt.render(&scene, &cam)?.stats;
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        let sec = times[times.len() / 2];
        let s: super::PathStats = stats;
        rows.push(PathBenchRow {
            mode,
            spp,
            seconds: sec,
            paths_per_s: s.paths as f64 / sec,
            scatter_events_per_s: s.scatter_events as f64 / sec,
            tracking_steps_per_s: s.tracking_steps as f64 / sec,
            bounces: s.scatter_events as f64 / s.paths as f64,
        });
    }
    Ok(rows)
}

/// `nimbus bench path`: throughput of both modes (median of 3 renders each), printed.
pub fn run_path_bench(phase: Arc<dyn PhaseFunction>) -> Result<()> {
    let rows = path_bench_rows(phase, 64, 16, 3)?;
    println!(
        "path tracer on a 48x48x40 cloud, sigma_t 18, albedo 0.98, 64x64 pixels, {} threads",
        rayon::current_num_threads()
    );
    println!(
        "{:<8} {:>5} {:>10} {:>12} {:>14} {:>14} {:>9}",
        "mode", "spp", "ms", "paths/s", "scatters/s", "steps/s", "bounces"
    );
    for r in rows {
        println!(
            "{:<8} {:>5} {:>10.1} {:>12.0} {:>14.0} {:>14.0} {:>9.2}",
            if r.mode == PathMode::Full { "full" } else { "single" },
            r.spp,
            r.seconds * 1e3,
            r.paths_per_s,
            r.scatter_events_per_s,
            r.tracking_steps_per_s,
            r.bounces
        );
    }
    Ok(())
}
