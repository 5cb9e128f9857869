//! Simulated benchmark scenes: the automaton (eq. 6 with extinction) forced by Dobashi-2000
//! ellipsoid sources placed where the procedural layout puts its clouds, smoothed into density
//! by two incremental builders that hold the last two steps, so frames blend between them.

use crate::procedural::{bench_bbox, scene_blobs, SceneKind};
use nimbus_automaton::{Automaton, Ellipsoid, RuleSpec, State, StepForcing};
use nimbus_core::{Dims, Result};
use nimbus_density::{blend, DensityBuilder, DensityGrid, KernelSpec, Occupancy, Source};

/// The scene crate's defaults the benchmark mirrors.
pub const KERNEL: &str = "gaussian";
/// Automaton steps per second of scene time and frames per second (the scene defaults).
pub const AUTOMATON_RATE: f64 = 12.0;
pub const FRAME_RATE: f64 = 24.0;

/// An automaton and the densities of its last two steps.
pub struct SimScene {
    pub kind: SceneKind,
    pub automaton: Automaton,
    /// `builders[s % 2]` holds the density of step `s`.
    builders: [DensityBuilder; 2],
}

/// Forcing of a scene kind: one LuckyCloud source per blob of the procedural layout (cell units),
/// a weak background extinction, supply every step.
pub fn forcing(kind: SceneKind, dims: Dims, seed: u64) -> StepForcing {
    let n = [dims.nx, dims.ny, dims.nz].map(|v| v as f64);
    let sources = scene_blobs(kind, seed)
        .iter()
        .map(|b| {
            let c = [b.center.x as f64 * n[0], b.center.y as f64 * n[1], b.center.z as f64 * n[2]];
            let r = [b.radii.x as f64 * n[0], b.radii.y as f64 * n[1], b.radii.z as f64 * n[2]];
            Ellipsoid::lucky(c, r.map(|v| v.max(1.0)))
        })
        .collect();
    StepForcing { sources, background_ext: 0.002, ..StepForcing::none() }
}

impl SimScene {
    /// An empty automaton grown by the kind's forcing for `warmup` steps (clouds form only at
    /// the sources; the paper's random initial state would fill the grid for the first hundreds
    /// of steps), densities of the last two steps built with `kernel`. Coverage settles after
    /// about 80 steps.
    pub fn new(kind: SceneKind, dims: Dims, seed: u64, kernel: &KernelSpec, warmup: u64) -> Result<SimScene> {
        let mut rule = RuleSpec::fan2014();
        rule.t_ext = 2;
        let mut automaton = Automaton::from_state(&rule, State::zeros(dims, rule.t_ext)?, seed)?;
        automaton.forcing = forcing(kind, dims, seed);
        let bbox = bench_bbox(dims);
        let mut builders = [
            DensityBuilder::new(kernel.clone(), dims, bbox, 4)?,
            DensityBuilder::new(kernel.clone(), dims, bbox, 4)?,
        ];
        for s in 0..warmup.max(2) {
            automaton.step()?;
            if s + 2 >= warmup.max(2) {
                let st = automaton.state.step as usize;
                builders[st % 2].rebuild(&Source::new(&automaton.state.cld))?;
            }
        }
        Ok(SimScene { kind, automaton, builders })
    }

    /// One automaton step (timed separately from [`SimScene::update_density`]).
    pub fn step(&mut self) -> Result<()> {
        self.automaton.step()
    }

    /// Bring the older builder up to the current step (incremental).
    pub fn update_density(&mut self) -> Result<nimbus_density::UpdateStats> {
        let st = self.automaton.state.step as usize;
        self.builders[st % 2].update(&Source::new(&self.automaton.state.cld))
    }

    /// Density and occupancy at fraction `alpha` between the previous and the current step.
    pub fn blended(&self, alpha: f32) -> Result<(DensityGrid, Occupancy)> {
        let st = self.automaton.state.step as usize;
        let (prev, cur) = (&self.builders[(st + 1) % 2], &self.builders[st % 2]);
        Ok((
            blend(prev.grid(), cur.grid(), alpha)?,
            Occupancy::blend(prev.occupancy(), cur.occupancy(), alpha)?,
        ))
    }

    /// Density and occupancy of the previous (`current = false`) or the current step.
    pub fn step_density(&self, current: bool) -> (&DensityGrid, &Occupancy) {
        let st = self.automaton.state.step as usize;
        let b = &self.builders[if current { st % 2 } else { (st + 1) % 2 }];
        (b.grid(), b.occupancy())
    }

    /// [`Self::step_density`] with the grid shared (no copy), as the scene pipeline hands a
    /// step's density to its light pass.
    pub fn step_shared(&self, current: bool) -> (std::sync::Arc<DensityGrid>, &Occupancy) {
        let st = self.automaton.state.step as usize;
        let b = &self.builders[if current { st % 2 } else { (st + 1) % 2 }];
        (b.shared_grid(), b.occupancy())
    }

    /// Cloud cells over all cells.
    pub fn coverage(&self) -> f64 {
        self.automaton.state.coverage()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulated_scene_grows_cloud_and_blends_between_steps() {
        let dims = Dims::new(48, 48, 24, 8.0).unwrap();
        let kernel = KernelSpec::gaussian(2, 1.0, nimbus_density::Boundary::Zero).unwrap();
        let mut s = SimScene::new(SceneKind::Common, dims, 5, &kernel, 40).unwrap();
        assert!(s.coverage() > 0.001, "coverage {}", s.coverage());
        s.step().unwrap();
        s.update_density().unwrap();
        let (a, _) = s.blended(0.0).unwrap();
        let (b, occ) = s.blended(1.0).unwrap();
        // α = 1 is the current step's density, built from its cld plane alone.
        let direct =
            nimbus_density::smooth(&kernel, &Source::new(&s.automaton.state.cld), bench_bbox(dims)).unwrap();
        assert_eq!(b.data, direct.data);
        assert_ne!(a.data, b.data, "consecutive steps differ");
        assert!(b.data.iter().all(|v| (0.0..=1.0).contains(v)));
        // Occupancy bounds every cell of the blended grid.
        for k in 0..dims.nz {
            for j in 0..dims.ny {
                for i in 0..dims.nx {
                    assert!(b.at(i, j, k) <= occ.cell_majorant(i, j, k));
                }
            }
        }
    }
}
