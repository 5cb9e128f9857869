//! The `nimbus` binary: a render killed mid-sequence resumes with no corrupt or missing frame,
//! and bad input is refused before any work starts, with a message and a non-zero exit.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn nimbus() -> PathBuf {
    // Cargo builds the binary for this package's integration tests and names it here.
    PathBuf::from(env!("CARGO_BIN_EXE_nimbus"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("nimbus-script-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const SCENE: &str = r#"
let n = param("n", 32);
grid(n, n, 16);
bbox(-1, -1, 0, 1, 1, 1);
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
automaton_rate(20.0);
warmup(10);
cloud_source(#{ center: [0.0, 0.0, 0.35], radii: [0.5, 0.4, 0.25], humidity: 0.2, activation: 0.01, extinction: 0.02 });
light("mfs");
medium(#{ sigma_t: 20.0, albedo: 0.95 });
orbit(#{ center: [0, 0, 0.4], radius: 2.5, height: 0.5, period: 8.0 });
resolution(96, 64);
frame_rate(4.0);
frames(24);
output("frames/f_####.png");
"#;

fn scene(dir: &Path) -> PathBuf {
    let p = dir.join("scene.rhai");
    std::fs::write(&p, SCENE).unwrap();
    p
}

fn run(args: &[&str]) -> (bool, String) {
    let o = Command::new(nimbus()).args(args).output().unwrap();
    (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn killed_render_resumes_with_every_frame_complete() {
    let d = tmp("kill");
    let s = scene(&d);
    let out = d.join("out");
    let full = d.join("full");
    let (ok, err) = run(&["render", s.to_str().unwrap(), "--out", full.to_str().unwrap()]);
    assert!(ok, "{err}");
    let mut child = Command::new(nimbus())
        .args(["render", s.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !out.join("f_0004.png").exists() && t.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let done_before = (0..24).filter(|f| out.join(format!("f_{f:04}.png")).exists()).count();
    let (ok, err) = run(&["render", s.to_str().unwrap(), "--out", out.to_str().unwrap(), "--resume"]);
    assert!(ok, "{err}");
    for f in 0..24 {
        let name = format!("f_{f:04}.png");
        assert_eq!(
            std::fs::read(out.join(&name)).unwrap(),
            std::fs::read(full.join(&name)).unwrap(),
            "{name}"
        );
    }
    let temps = std::fs::read_dir(&out)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with(".tmp"))
        .count();
    assert_eq!(temps, 0);
    assert!(done_before < 24, "the render was not interrupted");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn bad_input_is_refused_before_work_starts() {
    let d = tmp("bad");
    let s = scene(&d);
    let s = s.to_str().unwrap();
    let blocker = d.join("a-file");
    std::fs::write(&blocker, b"").unwrap();
    let unwritable = blocker.join("out");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["render", s, "--out", unwritable.to_str().unwrap()], "cannot create output folder"),
        (vec!["render", "no/such/scene.rhai"], "cannot read script"),
        (vec!["render", s, "--set", "n=many"], "is not a whole number"),
        (vec!["render", s, "--set", "m=3"], "declares no parameter 'm'"),
        (vec!["render", s, "--frames", "20..30"], "outside the sequence"),
        (vec!["render", s, "--set", "n=60000"], "memory"),
        (vec!["render", s, "--format", "jpg"], "not an output format"),
        (vec!["render", s, "--width", "0"], "out of range"),
        (vec!["check", s, "--frames", "x..y"], "not a frame range"),
    ];
    let refused = d.join("refused");
    for (mut args, want) in cases {
        if !args.contains(&"--out") {
            args.extend(["--out", refused.to_str().unwrap()]);
        }
        let t = Instant::now();
        let (ok, err) = run(&args);
        assert!(!ok, "{args:?} succeeded");
        assert!(err.contains(want), "{args:?}: expected '{want}' in:\n{err}");
        assert!(err.contains("error:"), "{err}");
        assert!(t.elapsed() < Duration::from_secs(20), "{args:?} took {:?}", t.elapsed());
    }
    // Nothing was rendered by any refused command.
    let rendered = std::fs::read_dir(&refused)
        .map(|r| r.filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "png")).count())
        .unwrap_or(0);
    assert_eq!(rendered, 0);
    let missing = d.join("missing.rhai");
    std::fs::write(&missing, "load_volume(\"nope.vol\");").unwrap();
    let (ok, err) = run(&["render", missing.to_str().unwrap()]);
    assert!(!ok && err.contains("does not exist") && err.contains("missing.rhai:1:"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn simulate_and_export_accept_scripts() {
    let d = tmp("simexp");
    let s = scene(&d);
    let s = s.to_str().unwrap();
    let csv = d.join("cov.csv");
    let (ok, err) = run(&["simulate", s, "--steps", "12", "--coverage", csv.to_str().unwrap()]);
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 14, "{text}");
    assert!(text.lines().last().unwrap().split(',').nth(1).unwrap().parse::<f64>().unwrap() > 0.0);
    let pat = d.join("v_####.vol");
    let (ok, err) = run(&["export", s, "--frames", "2..4", "--out", pat.to_str().unwrap()]);
    assert!(ok, "{err}");
    for f in [2, 3] {
        let g = nimbus_density::volume::read_vol(&d.join(format!("v_{f:04}.vol"))).unwrap();
        assert_eq!(g.dims.as_array(), [32, 32, 16]);
        assert_eq!(g.bbox.min.to_array(), [-1.0, -1.0, 0.0]);
        assert!(g.max_value() > 0.0);
    }
    let (ok, err) = run(&["export", s, "--frames", "20..30", "--out", pat.to_str().unwrap()]);
    assert!(!ok && err.contains("outside the sequence"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}
