//! Scenes render end to end: every example script at a tiny size; `--frames` ranges give the
//! same bytes as a full run (from step 0 or from a checkpoint); thread count does not change a
//! byte; an interrupted render resumes with every frame complete; bad input is refused before
//! any work.

use nimbus_scene::pipeline::{self, RunOptions};
use nimbus_scene::plan;
use nimbus_script::{compile_file, compile_source, Compiled, Options};
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("nimbus-script-render-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scripts() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts")
}

fn shrink(c: &mut Compiled, out: &Path, w: u32, h: u32) {
    c.spec.each_panel_mut(&mut |s| {
        s.width = w;
        s.height = h;
        s.output.dir = out.to_path_buf();
    });
}

#[test]
fn every_example_script_renders_at_a_tiny_size() {
    let mut names: Vec<PathBuf> = std::fs::read_dir(scripts())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "rhai"))
        .collect();
    names.sort();
    assert!(names.len() >= 10, "{names:?}");
    for p in &names {
        let mut o = Options::default();
        if p.ends_with("render_volume.rhai") {
            o.set("spp=2").unwrap();
        }
        let mut c = compile_file(p, &o).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let out = tmp(p.file_stem().unwrap().to_str().unwrap());
        shrink(&mut c, &out, 24, 16);
        let pl = plan::plan(&c.spec, &c.plugins, Some(0..1), false)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let r = pipeline::run(&c.spec, &c.plugins, &pl, RunOptions::default())
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!(r.frames, vec![0], "{}", p.display());
        for f in &r.written {
            assert!(std::fs::metadata(f).unwrap().len() > 0, "{}", f.display());
        }
        let _ = std::fs::remove_dir_all(&out);
    }
}

/// A small scene that exercises every time-dependent part: sources moving, wind, blending
/// between steps, a sun that moves, a camera path.
const SEQUENCE: &str = r#"
grid(32, 24, 16);
bbox(-1, -0.75, 0, 1, 0.75, 1);
seed(5);
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
automaton_rate(40.0);
warmup(10);
cloud_source(#{ center: |t| [-0.3 + 0.1 * t, 0.0, 0.35], radii: [0.4, 0.35, 0.25], humidity: 0.2, activation: 0.01, extinction: 0.02 });
wind(#{ direction: [1.0, 0.2], speed: 0.15, profile: |z| 0.5 + z });
kernel("box3");
light("mfs");
medium(#{ sigma_t: 20.0, albedo: 0.95 });
sun(#{ elevation: |t| 30.0 + 5.0 * t, azimuth: 240.0 });
camera_path([
    #{ t: 0.0, origin: [0.0, -2.5, 0.6], target: [0.0, 0.0, 0.4] },
    #{ t: 3.0, origin: [0.8, -2.2, 0.8], target: [0.0, 0.0, 0.4] },
]);
resolution(40, 30);
frame_rate(3.0);
frames(9);
overlays(["frame", "time", "step", "sun", "wind", "bbox", "path"]);
output(#{ dir: "unused", pattern: "f_####", format: "both" });
"#;

fn sequence() -> Compiled {
    compile_source("sequence.rhai", SEQUENCE, &scripts(), &Options::default())
        .unwrap_or_else(|e| panic!("{e}"))
}

fn render(c: &Compiled, out: &Path, range: Option<std::ops::Range<u32>>, resume: bool) -> pipeline::Report {
    let mut s = c.spec.clone();
    s.output.dir = out.to_path_buf();
    let pl = plan::plan(&s, &c.plugins, range, resume).unwrap();
    pipeline::run(&s, &c.plugins, &pl, RunOptions::default()).unwrap()
}

fn bytes(dir: &Path, f: u32) -> Vec<Vec<u8>> {
    ["png", "exr"].iter().map(|e| std::fs::read(dir.join(format!("f_{f:04}.{e}"))).unwrap()).collect()
}

#[test]
fn frame_ranges_and_thread_counts_give_identical_bytes() {
    let c = sequence();
    let full = tmp("full");
    let r = render(&c, &full, None, false);
    assert_eq!(r.frames.len(), 9);
    assert!(r.relights >= 9, "the sun moves every frame: {}", r.relights);
    // A late range from step 0 in a fresh folder, and from the full run's checkpoints.
    let fresh = tmp("fresh");
    let r = render(&c, &fresh, Some(5..9), false);
    assert_eq!(r.resumed_from, 0);
    let r2 = render(&c, &full, Some(5..9), false);
    assert!(r2.resumed_from > 0, "a checkpoint should have been used");
    for f in 5..9 {
        assert_eq!(bytes(&fresh, f), bytes(&full, f), "frame {f} differs between a range and the full run");
    }
    // Split in two ranges.
    let split = tmp("split");
    render(&c, &split, Some(0..4), false);
    render(&c, &split, Some(4..9), false);
    for f in 0..9 {
        assert_eq!(bytes(&split, f), bytes(&full, f), "frame {f}: split run differs");
    }
    // One thread and three threads.
    for n in [1, 3] {
        let d = tmp(&format!("threads{n}"));
        let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        pool.install(|| render(&c, &d, Some(0..3), false));
        for f in 0..3 {
            assert_eq!(bytes(&d, f), bytes(&full, f), "frame {f} differs with {n} threads");
        }
        let _ = std::fs::remove_dir_all(&d);
    }
    for d in [full, fresh, split] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

/// A fixed sun: `relight("auto")` lights once per automaton step and blends the lit volumes.
fn steady(relight: &str) -> Compiled {
    let src = format!(
        r#"
grid(32, 24, 16);
bbox(-1, -0.75, 0, 1, 0.75, 1);
seed(9);
automaton_rate(6.0);
frame_rate(12.0);
warmup(12);
cloud_source(#{{ center: [0.0, 0.0, 0.4], radii: [0.6, 0.5, 0.3], humidity: 0.25, activation: 0.02, extinction: 0.01 }});
kernel("box3");
light("mfs");
medium(#{{ sigma_t: 20.0, albedo: 0.95 }});
sun(#{{ elevation: 35.0, azimuth: 200.0 }});
camera(#{{ origin: [0.4, -2.6, 0.9], target: [0.0, 0.0, 0.4] }});
resolution(40, 30);
frames(6);
relight("{relight}");
output(#{{ dir: "unused", pattern: "f_####", format: "exr" }});
"#
    );
    compile_source("steady.rhai", &src, &scripts(), &Options::default()).unwrap_or_else(|e| panic!("{e}"))
}

fn exr(dir: &Path, f: u32) -> nimbus_core::Image {
    nimbus_output::read_exr(&dir.join(format!("f_{f:04}.exr"))).unwrap()
}

/// Per-step lighting: one light pass per automaton step (not per frame), frames on a step equal
/// the per-frame lighting bit for bit, frames between steps are close to it, and ranges and
/// thread counts give identical bytes as for every scene.
#[test]
fn lighting_per_step_blends_lit_volumes_between_steps() {
    let (step, frame) = (steady("auto"), steady("frame"));
    assert!(step.spec.lights_per_step() && !frame.spec.lights_per_step());
    let (ds, df) = (tmp("per-step"), tmp("per-frame"));
    let rs = render(&step, &ds, None, false);
    let rf = render(&frame, &df, None, false);
    // 6 frames at 12 fps, 6 steps/s: steps 12, 12.5, 13, ..., 14.5 → steps 12..=15 lit once each.
    assert_eq!(rs.relights, 4, "per step");
    assert_eq!(rf.relights, 6, "per frame");
    let mut planned = step.spec.clone();
    planned.output.dir = ds.clone();
    let pl = plan::plan(&planned, &step.plugins, None, false).unwrap();
    assert_eq!(pl.relights, rs.relights, "the plan predicts the light passes");
    let mut worst = 0.0f64;
    for f in 0..6 {
        let (a, b) = (exr(&ds, f), exr(&df, f));
        if f % 2 == 0 {
            assert_eq!(a.data, b.data, "frame {f} falls on a step: identical");
        } else {
            let (pa, pb) = (a.data.as_flattened(), b.data.as_flattened());
            let n = pa.len() as f64;
            let diff: f64 = pa.iter().zip(pb).map(|(x, y)| (x - y).abs() as f64).sum::<f64>() / n;
            let mean: f64 = pb.iter().map(|x| x.abs() as f64).sum::<f64>() / n;
            let cloud = b.data.iter().filter(|p| p[3] > 0.05).count();
            assert!(cloud * 10 > b.data.len(), "frame {f}: the cloud covers {cloud} pixels only");
            assert!(diff > 0.0, "frame {f}: blending light is not relighting the blend");
            worst = worst.max(diff / mean);
        }
    }
    eprintln!("per-step vs per-frame light between steps: {:.3} % mean abs", 100.0 * worst);
    assert!(worst < 0.01, "between steps, blended light is within 1 % (mean abs) of relighting: {worst}");
    // A late range and other thread counts give the same bytes.
    let late = tmp("per-step-late");
    render(&step, &late, Some(3..6), false);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
    let three = tmp("per-step-3");
    pool.install(|| render(&step, &three, None, false));
    let file = |d: &Path, f: u32| std::fs::read(d.join(format!("f_{f:04}.exr"))).unwrap();
    for f in 0..6 {
        assert_eq!(file(&three, f), file(&ds, f), "frame {f} with 3 threads");
        if f >= 3 {
            assert_eq!(file(&late, f), file(&ds, f), "frame {f} of a late range");
        }
    }
    for d in [ds, df, late, three] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

#[test]
fn resume_skips_complete_frames_and_clears_interrupted_writes() {
    let c = sequence();
    let d = tmp("resume");
    render(&c, &d, Some(0..3), false);
    // An interrupted write leaves only a temporary file, never a partial frame.
    std::fs::write(d.join(".f_0003.png.4242.tmp"), b"partial").unwrap();
    let r = render(&c, &d, None, true);
    assert_eq!(r.frames, (3..9).collect::<Vec<_>>());
    let full = tmp("resume-full");
    render(&c, &full, None, false);
    for f in 0..9 {
        assert_eq!(bytes(&d, f), bytes(&full, f));
    }
    let temps = std::fs::read_dir(&d)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with(".tmp"))
        .count();
    assert_eq!(temps, 0);
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_dir_all(&full);
}

#[test]
fn bad_input_is_refused_by_the_plan() {
    let c = sequence();
    let mut s = c.spec.clone();
    s.output.dir = tmp("refused");
    let e = plan::plan(&s, &c.plugins, Some(5..12), false).unwrap_err();
    assert!(e.message.contains("outside the sequence"), "{e}");
    s.output.dir = PathBuf::from("/proc/nimbus-cannot-write-here");
    assert!(plan::plan(&s, &c.plugins, None, false).is_err());
    let big = "grid(20000, 20000, 2000);";
    let e = compile_source("big.rhai", big, &scripts(), &Options::default()).err().unwrap();
    assert!(e.message.contains("memory") && e.location.unwrap().line == Some(1), "{}", e.message);
}
