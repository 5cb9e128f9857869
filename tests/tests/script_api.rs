//! The scene API: values reach the spec, functions of time are sampled per step/frame, scripted
//! rules and phase functions are tabulated once, parameters are typed, modules import, and
//! script plug-ins are registered by name.

use nimbus_scene::spec::{CameraSpec, DensitySource, PhaseSpec, RuleSpec};
use nimbus_script::{compile_source, Options};
use std::path::Path;

fn compile(src: &str) -> nimbus_script::Compiled {
    compile_with(src, &[])
}

fn compile_with(src: &str, sets: &[&str]) -> nimbus_script::Compiled {
    let mut o = Options::default();
    for s in sets {
        o.set(s).unwrap();
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts");
    compile_source("test.rhai", src, &dir, &o).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn settings_reach_the_spec() {
    let c = compile(
        r#"grid(32, 16, 8); bbox(-1, -1, 0, 1, 1, 1); seed(9); automaton_rate(10.0); frame_rate(5.0);
           frames(4); warmup(3); medium(#{sigma_t: 12.5, albedo: 0.9}); ambient(0.3);
           resolution(64, 32); preset("preview"); overlays(["frame"]);
           output("o/seq_###.exr"); camera(#{origin: [0, -4, 1], target: [0, 0, 0.5]});"#,
    );
    let s = &c.spec;
    let sim = s.sim().unwrap();
    assert_eq!(sim.dims.as_array(), [32, 16, 8]);
    assert_eq!((s.seed, s.frame_count, s.fps, sim.rate, sim.warmup), (9, 4, 5.0, 10.0, 3));
    assert_eq!((s.sigma_t, s.albedo, s.ambient), (12.5, 0.9, 0.3));
    assert_eq!((s.width, s.height, s.preset.as_str()), (64, 32, "preview"));
    assert_eq!(s.output.frame_path(3, "exr"), Path::new("o/seq_003.exr"));
    assert!(matches!(s.camera, CameraSpec::Fixed(_)));
    // Frame 3 at 5 fps is t = 0.6 s = step 6 after 3 warm-up steps.
    assert_eq!(s.frame_step(3), (9, 0.0));
}

#[test]
fn time_functions_are_sampled_once_per_step() {
    let c = compile(
        r#"grid(16, 16, 8); automaton_rate(4.0); frame_rate(2.0); frames(3);
           humidity_source(#{center: |t| [2.0 + t, 8.0, 4.0], radii: [3, 3, 2], strength: keys([[0.0, 0.0], [1.0, 0.5]])});"#,
    );
    let sim = c.spec.sim().unwrap();
    // Frame 2 is t = 1 s = step 4: steps 0..4 of forcing.
    assert_eq!(sim.forcing.steps.len(), 4);
    for (s, f) in sim.forcing.steps.iter().enumerate() {
        let t = s as f64 / 4.0;
        assert_eq!(f.sources[0].center, [2.0 + t, 8.0, 4.0]);
        assert!((f.sources[0].p_hum - 0.5 * t).abs() < 1e-12);
    }
}

#[test]
fn sun_and_camera_vary_per_frame() {
    let c = compile(
        r#"grid(8, 8, 8); frames(3); frame_rate(1.0);
           sun(#{elevation: |t| 30.0 + 10.0 * t, azimuth: 0.0});
           orbit(#{center: [4, 4, 4], radius: 10.0, period: 4.0});"#,
    );
    let s = &c.spec;
    assert_eq!(s.sun.len(), 3);
    let el = |f: u32| s.sun_at(f).dir[2].asin().to_degrees();
    assert!((el(2) - 50.0).abs() < 1e-9, "{}", el(2));
    let CameraSpec::PerFrame(cams) = &s.camera else { panic!("orbit is sampled per frame") };
    assert_eq!(cams.len(), 3);
    assert!((cams[1].origin - cams[0].origin).length() > 1.0);
}

#[test]
fn params_take_set_values_of_their_type() {
    let src = r#"let s = param("sigma_t", 20.0); let d = param("sun_dir", [0.0, 0.0, 1.0]);
                 let n = param("n", 16); grid(n, n, n); medium(#{sigma_t: s}); sun(#{dir: d});"#;
    let c = compile_with(src, &["sigma_t=7.5", "sun_dir=1,0,1", "n=8"]);
    assert_eq!(c.spec.sigma_t, 7.5);
    let d = c.spec.sun[0].dir;
    assert!((d[0] - 0.5f64.sqrt()).abs() < 1e-12 && d[1] == 0.0);
    assert_eq!(c.spec.sim().unwrap().dims.nx, 8);
    assert_eq!(c.params.len(), 3);
}

#[test]
fn rule_fn_of_the_paper_form_runs_as_the_packed_offset_rule() {
    let c = compile(
        r#"grid(8, 8, 8);
           rule_fn(|hum, act, cld, ext, n| #{
               hum: hum && !act, act: !act && hum && n.act > 0,
               cld: !ext && (cld || act), ext: !ext && cld && n.ext > 0 });"#,
    );
    let sim = c.spec.sim().unwrap();
    let RuleSpec::Table { rule, .. } = &sim.rule else { panic!("a table rule") };
    assert_eq!(rule.table.len(), 16 * 5 * 5);
    let packed = nimbus_scene::sim::compile_rule(&sim.rule, false, &c.plugins).unwrap();
    let fan = nimbus_automaton::RuleSpec::fan2014();
    assert_eq!(
        (packed.act_offsets.clone(), packed.ext_offsets.clone(), packed.t_ext),
        (fan.act_offsets, fan.ext_offsets, 1)
    );
    // Every table entry is the reference semantics.
    for (i, &e) in rule.table.iter().enumerate() {
        let v = (i % 16) as u8;
        let na = (i / 16) % 5;
        let ne = i / 80;
        assert_eq!(e, nimbus_scene::sim::paper_rule_entry(v, na > 0, ne > 0));
    }
}

/// act' = ¬act∧hum∧(≥ 2 active neighbours), hum' = hum∧¬act, cld' = cld∨act: not the paper's form.
const THRESHOLD_RULE: &str = r#"rule_fn(#{act: [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]},
    |hum, act, cld, ext, n| #{ act: !act && hum && n.act >= 2, hum: hum && !act, cld: cld || act });"#;

/// The same rule as the Rhai function above, cell by cell over byte grids (removed boundary).
fn threshold_step(d: nimbus_core::Dims, s: &nimbus_automaton::reference::RefState) -> Vec<[u8; 4]> {
    let offs = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]];
    let mut out = Vec::new();
    for k in 0..d.nz {
        for j in 0..d.ny {
            for i in 0..d.nx {
                let n = d.index(i, j, k);
                let (h, a, c, e) = (s.hum[n] == 1, s.act[n] == 1, s.cld[n] == 1, s.ext[n]);
                let count = offs
                    .iter()
                    .filter(|o| {
                        let (x, y, z) = (i as i32 + o[0], j as i32 + o[1], k as i32 + o[2]);
                        let inside = (0..d.nx as i32).contains(&x)
                            && (0..d.ny as i32).contains(&y)
                            && (0..d.nz as i32).contains(&z);
                        inside && s.act[d.index(x as usize, y as usize, z as usize)] == 1
                    })
                    .count();
                out.push([(h && !a) as u8, (!a && h && count >= 2) as u8, (c || a) as u8, e]);
            }
        }
    }
    out
}

#[test]
fn other_rule_fns_run_on_the_packed_table_kernel_like_the_script_says() {
    let c = compile(&format!("grid(13, 9, 7); initial(#{{hum: 0.6, act: 0.15}});\n{THRESHOLD_RULE}"));
    let sim = c.spec.sim().unwrap();
    let r = nimbus_scene::sim::compile_sim_rule(&sim.rule, false, &c.plugins).unwrap();
    assert!(r.table.is_some(), "a non-paper table runs on the table kernel");
    let mut s = nimbus_scene::sim::Sim::new(sim, c.spec.bbox, 3, &c.plugins, None, 0).unwrap();
    assert!(s.table().is_some());
    let d = sim.dims;
    let mut changed = 0;
    for step in 1..=5 {
        let before = nimbus_automaton::reference::RefState::from_state(s.state());
        let want = threshold_step(d, &before);
        s.advance_to(step, |_| {}).unwrap();
        let got = nimbus_automaton::reference::RefState::from_state(s.state());
        for (n, w) in want.iter().enumerate() {
            assert_eq!([got.hum[n], got.act[n], got.cld[n], got.ext[n]], *w, "step {step} cell {n}");
        }
        changed += (before.act != got.act) as usize;
    }
    assert!(changed > 0, "the rule should do something on this state");
}

#[test]
fn table_rule_runs_restarted_from_a_checkpoint_equal_a_full_run() {
    let src = format!(
        r#"grid(16, 12, 8); initial(#{{hum: 0.5, act: 0.05}});
           cloud_source(#{{ center: [0.0, 0.0, 0.4], radii: [0.5, 0.5, 0.3], humidity: 0.2, activation: 0.02, extinction: 0.02 }});
           wind(#{{ direction: [1.0, 0.3], speed: 0.15 }});
           {THRESHOLD_RULE}"#
    );
    let c = compile(&src);
    let sim = c.spec.sim().unwrap();
    let dir = std::env::temp_dir().join(format!("nimbus-table-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let target = nimbus_scene::sim::CHECKPOINT_EVERY * 2 + 7;
    let mut full =
        nimbus_scene::sim::Sim::new(sim, c.spec.bbox, 5, &c.plugins, Some(dir.clone()), 0).unwrap();
    full.advance_to(target, |_| {}).unwrap();
    let mut resumed =
        nimbus_scene::sim::Sim::new(sim, c.spec.bbox, 5, &c.plugins, Some(dir.clone()), target).unwrap();
    assert_eq!(resumed.resumed_from, nimbus_scene::sim::CHECKPOINT_EVERY * 2);
    assert!(resumed.table().is_some(), "the table is set again after loading a checkpoint");
    resumed.advance_to(target, |_| {}).unwrap();
    assert_eq!(resumed.state(), full.state());
    assert!(full.state().cld.count_ones() > 0);
    // A damaged checkpoint is an error naming it and saying how to go on.
    let ckpt = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("complete").exists())
        .max()
        .expect("a complete checkpoint");
    // A state of another step than its folder names is not this run's.
    let json = std::fs::read_to_string(ckpt.join("state.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
    v["step"] = serde_json::json!(v["step"].as_u64().unwrap() + 10);
    std::fs::write(ckpt.join("state.json"), v.to_string()).unwrap();
    let e = match nimbus_scene::sim::Sim::new(sim, c.spec.bbox, 5, &c.plugins, Some(dir.clone()), target) {
        Ok(_) => panic!("a checkpoint of another step was loaded"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("holds step") && e.contains("--no-checkpoints"), "{e}");
    std::fs::write(ckpt.join("state.json"), json).unwrap();
    std::fs::write(ckpt.join("cld.npy"), b"damaged").unwrap();
    let e = match nimbus_scene::sim::Sim::new(sim, c.spec.bbox, 5, &c.plugins, Some(dir.clone()), target) {
        Ok(_) => panic!("a damaged checkpoint was loaded"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("checkpoint of step") && e.contains("--no-checkpoints"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn phase_fn_is_tabulated_once() {
    let c = compile("grid(4, 4, 4); phase_fn(|c| 1.0 + c * c, 64);");
    let PhaseSpec::Table { values, .. } = &c.spec.phase else { panic!("a table") };
    assert_eq!(values.len(), 64);
    assert_eq!((values[0], values[63]), (2.0, 2.0));
    assert!((values[31] - (1.0 + (1.0f64 / 63.0).powi(2))).abs() < 1e-12);
}

#[test]
fn script_plugins_are_selected_by_name() {
    let c = compile("grid(8, 8, 8); phase(\"schlick\", #{k: 0.3}); rule(\"convection\");");
    let infos = c.plugins.infos();
    assert!(infos.iter().any(|i| i.name == "schlick" && i.doc.contains("script plug-in")));
    assert!(infos.iter().any(|i| i.name == "convection"));
    let p = c
        .plugins
        .registry
        .phases
        .create("schlick", &nimbus_core::Params::new().with("k", nimbus_core::Value::Float(0.3)))
        .unwrap();
    // Normalised: Schlick's form integrates to 1 already, so the table matches it closely.
    let k = 0.3f32;
    let exact = |mu: f32| (1.0 - k * k) / (4.0 * std::f32::consts::PI * (1.0 - k * mu).powi(2));
    for mu in [-1.0f32, -0.3, 0.0, 0.5, 1.0] {
        assert!((p.eval(mu) - exact(mu)).abs() < 2e-3 * exact(mu), "{mu}: {} vs {}", p.eval(mu), exact(mu));
    }
    let r = nimbus_scene::sim::compile_rule(&c.spec.sim().unwrap().rule, false, &c.plugins).unwrap();
    assert_eq!(r.act_offsets.len(), 5);
    let e = compile_source("t.rhai", "phase(\"schlick\", #{k: 2.0});", Path::new("."), &Options::default())
        .err()
        .unwrap();
    assert!(e.message.contains("'k'") && e.location.unwrap().line == Some(1));
}

#[test]
fn recipes_import_and_their_closures_sample() {
    let c = compile(
        r#"import "lib/weather" as w; grid(16, 16, 8); automaton_rate(1.0); frames(5); frame_rate(1.0);
           w::grow_then_fade([8.0, 8.0, 4.0], [4.0, 4.0, 2.0], 2.0, 4.0);"#,
    );
    let f = &c.spec.sim().unwrap().forcing.steps;
    assert_eq!(f.len(), 4);
    assert!(f[0].sources[0].p_hum > 0.0 && f[3].sources[0].p_hum == 0.0);
    assert!(f[0].background_ext == 0.0 && f[3].background_ext > 0.0);
}

#[test]
fn compare_builds_one_panel_per_value() {
    let c = compile(
        r#"let ph = param("phase", "rayleigh"); compare("phase", ["rayleigh", "isotropic"]); grid(4, 4, 4); phase(ph);"#,
    );
    assert_eq!(c.spec.label, "phase=rayleigh");
    assert_eq!(c.spec.panels.len(), 1);
    let PhaseSpec::Named(p) = &c.spec.panels[0].1.phase else { panic!() };
    assert_eq!(p.name, "isotropic");
}

#[test]
fn inputs_are_declared_and_resolved_beside_the_script() {
    let c = compile(r#"load_volume("data/cumulus_40x40x32.vol");"#);
    let DensitySource::Volume { path, .. } = &c.spec.source else { panic!() };
    assert!(path.is_file());
    assert_eq!(c.spec.inputs, vec![path.clone()]);
}

#[test]
fn the_default_scene_compiles_and_plans() {
    let c = nimbus_script::compile_default(&Options::default()).unwrap();
    assert!(c.spec.sim().is_some());
    let mut s = c.spec.clone();
    s.output.dir = std::env::temp_dir().join(format!("nimbus-default-plan-{}", std::process::id()));
    let p = nimbus_scene::plan::plan(&s, &c.plugins, None, false).unwrap();
    let names: Vec<(&str, bool)> = p.passes.iter().map(|x| (x.name, x.runs)).collect();
    assert!(
        names.contains(&("light", true))
            && names.contains(&("overlays", false))
            && names.contains(&("wind", false))
    );
    let _ = std::fs::remove_dir_all(&s.output.dir);
}

#[test]
fn a_loaded_volume_without_bbox_frames_its_own_box() {
    // The default camera and the plan used the default 64×64×32 box, so the bundled cloud
    // (header box [−1, −1, 0] .. [1, 1, 1.6]) covered about a pixel.
    let c = compile("load_volume(\"data/cumulus_40x40x32.vol\");");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/data/cumulus_40x40x32.vol");
    let (_, header) = nimbus_density::volume::vol_info(&path).unwrap();
    assert_eq!(c.spec.bbox, header);
    assert_eq!(header.min, nimbus_core::Vec3::new(-1.0, -1.0, 0.0));
    // A given box still wins.
    let c = compile("load_volume(\"data/cumulus_40x40x32.vol\"); bbox(0, 0, 0, 4, 4, 3);");
    assert_eq!(c.spec.bbox.max, nimbus_core::Vec3::new(4.0, 4.0, 3.0));
}

#[test]
fn broken_plugin_files_are_errors_naming_them() {
    let dir = std::env::temp_dir().join(format!("nimbus-bad-plugins-{}", std::process::id()));
    let case = |name: &str, src: &str| -> String {
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(format!("{name}.rhai")), src).unwrap();
        match nimbus_script::registry(std::slice::from_ref(&dir)) {
            Ok(_) => panic!("{name}: loaded"),
            Err(e) => {
                assert!(
                    e.location.as_ref().is_some_and(|l| l.file.ends_with(&format!("{name}.rhai"))),
                    "{name}: {e}"
                );
                e.message
            }
        }
    };
    // A reversed range (it read "default 0.5 is not a real in [1, 0]").
    let m = case(
        "rev",
        r#"plugin(#{ kind: "phase", name: "rev", doc: "", params: #{ k: #{ "default": 0.5, min: 1.0, max: 0.0 } } });
           fn phase(cos, p) { 0.1 }"#,
    );
    assert!(m.contains("min 1 is above max 0"), "{m}");
    // A plug-in importing itself overflowed the stack and aborted every command.
    let m = case("selfimp", r#"import "selfimp" as s;"#);
    assert!(m.contains("import cycle: selfimp -> selfimp"), "{m}");
    let _ = std::fs::remove_dir_all(&dir);
}
