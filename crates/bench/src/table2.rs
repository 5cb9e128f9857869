//! The paper's Table 2: frames per second of the whole frame for single / common / large-scale
//! scenes at five grid sizes, beside the paper's figures and the project's targets.
//!
//! A frame costs, with `s` automaton steps per frame (the scene's automaton rate divided by its
//! frame rate):
//!   s·(step + density rebuild) + blend + u·light + render
//! where `u` is the number of light updates per frame (1 when the density is blended every
//! frame, `s` when it only changes on automaton steps).

use crate::procedural::SceneKind;
use crate::table::{check_cells, check_columns, Cell, Goal, Table};
use crate::timing::fps;
use nimbus_core::Dims;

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
    /// Temporal blend per frame (0 when not blending).
    pub blend: f64,
    /// One light pass.
    pub light: f64,
    /// Light passes per frame.
    pub lights_per_frame: f64,
    /// Eye pass at the frame's resolution.
    pub render: f64,
}

impl FrameCost {
    /// Amortised seconds per frame of each stage: (automaton, density, light, render).
    pub fn per_frame(&self) -> [f64; 4] {
        [
            self.steps_per_frame * self.step,
            self.steps_per_frame * self.density + self.blend,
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
    let mut c: Vec<String> =
        ["grid", "scene", "cover %", "step ms", "density ms", "light ms", "render ms", "frame ms"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    c.extend(check_columns("fps"));
    c
}

/// One row: stage times amortised per frame (ms), the frame time and fps against target/paper.
pub fn row_cells(dims: Dims, kind: SceneKind, coverage: f64, cost: &FrameCost) -> Vec<Cell> {
    let ms = cost.per_frame().map(|s| s * 1e3);
    let frame = cost.frame_seconds();
    let mut r = vec![Cell::text(dims.to_string()), Cell::text(kind.name()), Cell::Num(100.0 * coverage, 1)];
    r.extend(ms.iter().map(|&m| Cell::Num(m, 3)));
    r.push(Cell::Num(frame * 1e3, 3));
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
            blend: 0.0005,
            light: 0.003,
            lights_per_frame: 1.0,
            render: 0.005,
        };
        let p = c.per_frame();
        assert!((p[0] - 0.001).abs() < 1e-12 && (p[1] - 0.001).abs() < 1e-12);
        assert!((c.frame_seconds() - 0.010).abs() < 1e-12);
        let mut t = new_table("");
        t.push(row_cells(Dims { nx: 64, ny: 64, nz: 64 }, SceneKind::Single, 0.1, &c));
        let s = t.render();
        assert!(s.contains("100") && s.contains(">= 350") && s.contains("211") && s.contains("MISS"), "{s}");
    }
}
