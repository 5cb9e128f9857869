//! Stress: output depends only on (inputs, parameters, seed). Every light model, renderer and
//! the path tracer give bit-identical results on 1 and 2 threads; a scripted sequence rendered
//! whole on 2 threads and in split frame ranges on 1 thread writes byte-identical frames.

use nimbus_bench::procedural::SceneKind;
use nimbus_bench::scenes::{BenchScene, Lighting};
use nimbus_core::{Dims, Params};
use nimbus_illumination::path::{PathMode, PathTracer};
use nimbus_registry::Registry;
use nimbus_render::RenderInput;
use std::path::{Path, PathBuf};

fn on_threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap().install(f)
}

#[test]
fn engines_are_identical_on_one_and_two_threads() {
    let reg = Registry::builtin();
    let dims = Dims::new(33, 24, 16, 8.0).unwrap();
    for lighting in [Lighting::Back] {
        let scene = BenchScene::simulated(SceneKind::Common, dims, lighting, 9, 48, 60).unwrap();
        let vs = scene.volume_scene(&reg.phases).unwrap();
        for light in reg.lights.names() {
            let model = reg.lights.create(light, &Params::new()).unwrap();
            let (l1, l2) = (
                on_threads(1, || model.compute(&vs).unwrap()),
                on_threads(2, || model.compute(&vs).unwrap()),
            );
            assert!(l1 == l2, "{light} differs between 1 and 2 threads");
            for r in reg.renderers.names() {
                for preset in nimbus_render::PRESETS {
                    let renderer =
                        reg.renderers.create(r, &nimbus_render::preset(r, preset).unwrap()).unwrap();
                    let input = RenderInput::new(&vs, Some(&l1), &scene.camera);
                    let a = on_threads(1, || renderer.render(&input).unwrap());
                    let b = on_threads(2, || renderer.render(&input).unwrap());
                    assert!(a == b, "{r}/{preset} with {light} differs between 1 and 2 threads");
                }
            }
        }
        for mode in [PathMode::SingleScatter, PathMode::Full] {
            let pt = PathTracer { spp: 4, seed: 5, mode, max_depth: None };
            let a = on_threads(1, || pt.render(&vs, &scene.camera).unwrap());
            let b = on_threads(2, || pt.render(&vs, &scene.camera).unwrap());
            assert!(a == b, "path tracer {mode:?} differs between 1 and 2 threads");
        }
    }
}

const SCENE: &str = r#"
import "lib/weather" as weather;
grid(32, 32, 16);
bbox(-1.0, -1.0, 0.0, 1.0, 1.0, 1.0);
seed(3);
rule("fan2014");
initial(#{ hum: 0.0, act: 0.0 });
automaton_rate(12.0);
warmup(30);
weather::grow_then_fade([0.0, 0.0, 0.35], [0.55, 0.45, 0.25], 100.0, 200.0);
kernel("gaussian", #{ radius: 2, sigma: 1.2 });
phase("henyey-greenstein", #{ g: 0.5 });
medium(#{ sigma_t: 40.0, albedo: 0.98 });
camera(#{ origin: [0.0, -3.2, 0.9], target: [0.0, 0.0, 0.35], fov: 36.0 });
resolution(40, 24);
frames(7);
output("out/f_####.png");
"#;

fn render(dir: &Path, range: &str, threads: usize) -> Vec<PathBuf> {
    let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts");
    let mut c = nimbus_script::compile_source("stress.rhai", SCENE, &scripts, &Default::default()).unwrap();
    c.spec.output.dir = dir.to_path_buf();
    let plan = nimbus_scene::plan::plan(
        &c.spec,
        &c.plugins,
        Some(nimbus_scene::plan::parse_frames(range).unwrap()),
        false,
    )
    .unwrap();
    on_threads(threads, || {
        let opts = nimbus_scene::pipeline::RunOptions { checkpoints: false, progress: None };
        nimbus_scene::pipeline::run(&c.spec, &c.plugins, &plan, opts).unwrap()
    })
    .written
}

#[test]
fn split_frame_ranges_and_thread_counts_write_identical_frames() {
    let root = std::env::temp_dir().join(format!("nimbus-stress-det-{}", std::process::id()));
    let (whole, split) = (root.join("whole"), root.join("split"));
    let all = render(&whole, "0..7", 2);
    assert_eq!(all.len(), 7, "{all:?}");
    let mut parts = render(&split, "0..3", 1);
    parts.extend(render(&split, "3..5", 1));
    parts.extend(render(&split, "5..", 1));
    assert_eq!(parts.len(), 7);
    for f in &all {
        let name = f.file_name().unwrap();
        let a = std::fs::read(f).unwrap();
        let b = std::fs::read(split.join(name)).unwrap();
        assert!(a == b, "{name:?} differs between the whole run (2 threads) and the split runs (1 thread)");
    }
    // Consecutive frames differ: the sequence is really animated, so the check means something.
    assert_ne!(std::fs::read(&all[0]).unwrap(), std::fs::read(&all[6]).unwrap());
    std::fs::remove_dir_all(&root).unwrap();
}
