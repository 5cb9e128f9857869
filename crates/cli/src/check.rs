//! `nimbus check [SCRIPT]`: compile and validate a scene without rendering, and print the plan:
//! which passes run and why, which are skipped, the frames and the memory.

use crate::render::{compile, plan_for, SceneArgs};
use nimbus_core::Result;
use nimbus_scene::spec::DensitySource;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Plan as `--resume` would (skip complete frames).
    #[arg(long)]
    pub resume: bool,
}

pub fn run(a: Args) -> Result<()> {
    let c = compile(&a.scene)?;
    let plan = plan_for(&c, &a.scene, a.resume)?;
    let s = &c.spec;
    let name =
        a.scene.script.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "default scene".into());
    println!("{name}: ok");
    let source = match &s.source {
        DensitySource::Simulate(sim) => format!("simulated {} grid, seed {}", sim.dims, s.seed),
        DensitySource::Volume { path, .. } => format!("volume {} ({} cells)", path.display(), plan.dims),
        DensitySource::State { dir } => format!("saved state {} ({} cells)", dir.display(), plan.dims),
    };
    println!("  scene       {source}, box {:?} .. {:?}", s.bbox.min.to_array(), s.bbox.max.to_array());
    println!(
        "  frames      {}..{} of {} at {} fps ({} to render)",
        plan.range.start,
        plan.range.end,
        s.frame_count,
        s.fps,
        plan.frames.len()
    );
    if !c.params.is_empty() {
        println!(
            "  parameters  {}",
            c.params.iter().map(|p| format!("{}={}", p.name, p.value)).collect::<Vec<_>>().join(", ")
        );
    }
    println!("passes:");
    print!("{}", plan.describe());
    Ok(())
}
