//! `scripts/render_volume.rhai` against the independent path tracer's images in
//! `../shared/reference/mitsuba-check/` (outside the repository, so `#[ignore]`: run with
//! `cargo test --release -p nimbus-tests --test script_mitsuba -- --ignored --nocapture`).
//! Every setting of `scene.json` goes through `--set`, exactly as a hidden scene would.

use nimbus_scene::{pipeline, plan};
use nimbus_script::{compile_file, Options};
use std::path::{Path, PathBuf};

fn reference() -> Option<PathBuf> {
    let p = PathBuf::from(
        std::env::var("NIMBUS_MITSUBA_CHECK").unwrap_or("/work/shared/reference/mitsuba-check".into()),
    );
    p.join("scene.json").is_file().then_some(p)
}

/// `--set` pairs from scene.json (vectors as x,y,z).
fn sets_from_json(dir: &Path) -> Vec<String> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("scene.json")).unwrap()).unwrap();
    let mut out = Vec::new();
    for (k, x) in v.as_object().unwrap() {
        let text = match x {
            serde_json::Value::Array(a) => a.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(","),
            serde_json::Value::String(s) if k == "volume" => dir.join(s).display().to_string(),
            serde_json::Value::String(s) => s.clone(),
            n => n.to_string(),
        };
        out.push(format!("{k}={text}"));
    }
    out
}

fn render(dir: &Path, extra: &[&str]) -> nimbus_core::Image {
    let mut o = Options::default();
    for s in sets_from_json(dir) {
        o.set(&s).unwrap();
    }
    let out = std::env::temp_dir().join(format!(
        "nimbus-mitsuba-{}-{}.exr",
        std::process::id(),
        extra.join("-").replace('=', "_")
    ));
    o.set(&format!("out={}", out.display())).unwrap();
    for s in extra {
        o.set(s).unwrap();
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/render_volume.rhai");
    let c = compile_file(&script, &o).unwrap_or_else(|e| panic!("{e}"));
    let p = plan::plan(&c.spec, &c.plugins, None, false).unwrap();
    pipeline::run(&c.spec, &c.plugins, &p, Default::default()).unwrap();
    let img = nimbus_output::read_exr(&out).unwrap();
    let _ = std::fs::remove_file(&out);
    img
}

fn error(img: &nimbus_core::Image, r: &nimbus_core::Image) -> f64 {
    let mask = nimbus_output::Mask::from_alpha(img, 0.05);
    nimbus_output::block_rel_error(img, r, 8, &mask).unwrap()
}

#[test]
#[ignore]
fn render_volume_matches_the_independent_path_tracer() {
    let Some(dir) = reference() else {
        eprintln!("no mitsuba-check reference; skipped");
        return;
    };
    let full = nimbus_output::read_exr(&dir.join("full.exr")).unwrap();
    let single = nimbus_output::read_exr(&dir.join("single.exr")).unwrap();
    let has_path = nimbus_registry::Registry::builtin().renderers.find("path").is_some();
    for (renderer, model, reference, name) in [
        ("march", "full", &full, "full"),
        ("raster", "full", &full, "full"),
        ("march", "single", &single, "single"),
        ("march", "mfs", &full, "full"),
    ] {
        let img = render(&dir, &[&format!("renderer={renderer}"), &format!("light_model={model}")]);
        println!(
            "{renderer:>6} light_model={model:<7} vs {name:<6}: block-mean relative error {:.3}",
            error(&img, reference)
        );
    }
    if has_path {
        let s = render(&dir, &["renderer=path", "light_model=single", "spp=256"]);
        let es = error(&s, &single);
        let f = render(&dir, &["renderer=path", "light_model=full", "spp=256"]);
        let ef = error(&f, &full);
        println!("  path single vs single: {es:.4}; path full vs full: {ef:.4}");
        // Targets 2 % and 3 %, plus the noise of 256 samples per pixel in 8×8 block means.
        assert!(es < 0.03, "single scattering {es}");
        assert!(ef < 0.04, "full multiple scattering {ef}");
    }
}
