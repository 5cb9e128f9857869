//! Save/load round trips, states written by other programs, and bad input returning errors.

mod common;

use common::{dims, random_state};
use nimbus_automaton::sim::{simulate, Forcing, SimOptions};
use nimbus_automaton::{io, Automaton, Ellipsoid, RuleSpec, State, StepForcing};
use nimbus_core::rng::SplitMix64;
use nimbus_core::{npy, Dims};
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("nimbus-automaton-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn save_load_round_trip() {
    let mut rng = SplitMix64::new(8);
    let d = dims(67, 5, 3);
    let st = random_state(d, 5, &mut rng);
    let rule = RuleSpec { t_ext: 5, ..RuleSpec::fan2014() };
    let dir = tmp("rt");
    io::save(&dir, &st, 77, &rule).unwrap();
    let l = io::load(&dir).unwrap();
    assert_eq!(l.state, st);
    let m = l.meta.unwrap();
    assert_eq!((m.step, m.seed, m.dims, m.rule), (st.step, 77, [67, 5, 3], rule.clone()));
    // A rule with a larger T_ext can continue it; one too small for the counts cannot.
    let a = Automaton::from_state(&RuleSpec { t_ext: 9, ..rule.clone() }, l.state.clone(), 1).unwrap();
    assert_eq!(a.state.timer_values(), st.timer_values());
    if st.timer_values().iter().any(|&c| c > 1) {
        assert!(Automaton::from_state(&RuleSpec { t_ext: 2, ..rule }, l.state, 1).is_err());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Write a uint8 array with the header layout numpy 1.x writes ('<u1' is not used by numpy
/// for uint8: it writes '|u1'; 'b1' is bool).
fn numpy_like(path: &std::path::Path, descr: &str, shape: &str, data: &[u8]) {
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let mut h = dict.into_bytes();
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(b' ');
    }
    h.push(b'\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(h.len() as u16).to_le_bytes());
    b.extend_from_slice(&h);
    b.extend_from_slice(data);
    std::fs::write(path, b).unwrap();
}

#[test]
fn loads_states_written_by_other_programs() {
    let dir = tmp("np");
    std::fs::create_dir_all(&dir).unwrap();
    let (nz, ny, nx) = (2, 3, 4);
    let n = nz * ny * nx;
    let hum: Vec<u8> = (0..n).map(|i| (i % 2) as u8).collect();
    let act: Vec<u8> = (0..n).map(|i| (i % 4 == 1) as u8).collect();
    let cld: Vec<u8> = (0..n).map(|i| (i % 3 == 0) as u8).collect();
    numpy_like(&dir.join("hum.npy"), "|u1", "(2, 3, 4)", &hum);
    numpy_like(&dir.join("act.npy"), "|b1", "(2, 3, 4)", &act);
    numpy_like(&dir.join("cld.npy"), "|u1", "(2, 3, 4)", &cld);
    let l = io::load(&dir).unwrap();
    assert!(l.meta.is_none());
    assert_eq!(l.state.dims, dims(4, 3, 2));
    assert_eq!(l.state.hum.to_bytes(), hum);
    // a[k, j, i] is cell (i, j, k): flat index (k·ny + j)·nx + i.
    assert_eq!(l.state.cld.get(3, 2, 1), cld[(ny + 2) * nx + 3] == 1);
    assert_eq!(l.state.ext.count_ones(), 0);
    // Runs from it.
    let opts = SimOptions {
        grid: None,
        seed: None,
        rule: None,
        forcing: Forcing::Off,
        load_state: Some(dir.clone()),
        steps: 3,
        save_state: None,
        coverage_csv: None,
        progress: false,
    };
    let mut out = Vec::new();
    let r = simulate(&opts, &mut out).unwrap();
    assert_eq!(r.coverage.len(), 4);
    assert_eq!(String::from_utf8(out).unwrap().lines().count(), 4);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_state_files_are_errors() {
    let dir = tmp("bad");
    let st = State::seeded(dims(5, 4, 3), 1, 1).unwrap();
    let rule = RuleSpec::fan2014();
    let reset = || {
        let _ = std::fs::remove_dir_all(&dir);
        io::save(&dir, &st, 1, &rule).unwrap();
    };
    let check = |what: &str, needle: &str| {
        let e = io::load(&dir).expect_err(what);
        let text = e.to_string();
        assert!(text.contains(needle), "{what}: {text}");
        assert!(e.location.is_some(), "{what}: no file named: {text}");
    };
    reset();
    std::fs::write(dir.join("hum.npy"), b"not numpy at all").unwrap();
    check("garbage", "hum.npy");
    reset();
    npy::write_u8(&dir.join("act.npy"), &[3, 4, 6], &[0; 72]).unwrap();
    check("mismatched shape", "shape");
    reset();
    npy::write_u8(&dir.join("cld.npy"), &[3, 4, 5], &[2; 60]).unwrap();
    check("value 2", "0 or 1");
    reset();
    npy::write_f32(&dir.join("hum.npy"), &[3, 4, 5], &vec![0.0; 60]).unwrap();
    check("float32", "uint8");
    reset();
    let b = std::fs::read(dir.join("act.npy")).unwrap();
    std::fs::write(dir.join("act.npy"), &b[..b.len() - 7]).unwrap();
    check("truncated", "bytes");
    reset();
    std::fs::remove_file(dir.join("cld.npy")).unwrap();
    check("missing", "cld.npy");
    reset();
    npy::write_u8(&dir.join("timer.npy"), &[3, 4, 5], &[3; 60]).unwrap();
    check("countdown beyond t_ext", "countdown");
    reset();
    std::fs::write(dir.join("state.json"), b"{\"step\": 1}").unwrap();
    check("bad json", "state.json");
    reset();
    // A step counter near u64::MAX (a later run would wrap it) and an offset of i32::MIN
    // (whose `abs` wrapped past the range check, then panicked in the kernel).
    let json = std::fs::read_to_string(dir.join("state.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let mut huge = v.clone();
    huge["step"] = serde_json::json!(u64::MAX);
    std::fs::write(dir.join("state.json"), huge.to_string()).unwrap();
    check("step u64::MAX", "beyond");
    let mut far = v.clone();
    far["rule"]["act_offsets"] = serde_json::json!([[0, 0, i32::MIN]]);
    std::fs::write(dir.join("state.json"), far.to_string()).unwrap();
    check("offset i32::MIN", "too far");
    std::fs::write(dir.join("state.json"), &json).unwrap();
    assert!(io::load(&dir).is_ok());
    assert!(io::load(&dir.join("nosuch")).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_parameters_are_errors() {
    // Zero and absurd grids, refused before allocating, with the memory named.
    assert!(Dims::new(0, 4, 4, 1.0).is_err());
    let e = Dims::new(65536, 65536, 65536, nimbus_automaton::bytes_per_cell(1)).unwrap_err();
    assert!(e.to_string().contains("memory"), "{e}");
    let big = Dims { nx: 65536, ny: 65536, nz: 4096 };
    let e = State::zeros(big, 1).unwrap_err();
    assert!(e.to_string().contains("memory") && e.to_string().contains("GiB"), "{e}");
    assert!(State::zeros(dims(2, 2, 2), 0).is_err());
    let rule = RuleSpec { t_ext: 0, ..RuleSpec::fan2014() };
    assert!(Automaton::new(&rule, dims(2, 2, 2), 1).is_err());
    let mut a = Automaton::new(&RuleSpec::fan2014(), dims(8, 8, 8), 1).unwrap();
    for bad in [-0.1, 1.5, f64::NAN, f64::INFINITY] {
        let mut e = Ellipsoid::lucky([4.0; 3], [3.0; 3]);
        e.p_hum = bad;
        let f = StepForcing { sources: vec![e], ..StepForcing::none() };
        assert!(a.step_with(&f).is_err(), "p_hum {bad}");
        let f = StepForcing { background_ext: bad, ..StepForcing::none() };
        assert!(a.step_with(&f).is_err(), "background {bad}");
    }
    let mut e = Ellipsoid::lucky([4.0; 3], [3.0; 3]);
    e.radii[1] = 0.0;
    assert!(a.step_with(&StepForcing { sources: vec![e], ..StepForcing::none() }).is_err());
    assert!(a.step_with(&StepForcing { supply_interval: 0, ..StepForcing::none() }).is_err());
    assert_eq!(a.state.step, 0, "failed steps change nothing");
    // --grid not matching a loaded state.
    let dir = tmp("grid");
    io::save(&dir, &State::seeded(dims(4, 4, 4), 1, 1).unwrap(), 1, &RuleSpec::fan2014()).unwrap();
    let opts = SimOptions {
        grid: Some(dims(5, 4, 4)),
        seed: None,
        rule: None,
        forcing: Forcing::Default,
        load_state: Some(dir.clone()),
        steps: 1,
        save_state: None,
        coverage_csv: None,
        progress: false,
    };
    assert!(simulate(&opts, &mut Vec::new()).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn steps_zero_saves_the_initial_state_and_csv_is_written() {
    let dir = tmp("zero");
    let csv = dir.join("cov.csv");
    let d = dims(33, 9, 5);
    let opts = SimOptions {
        grid: Some(d),
        seed: Some(4),
        rule: None,
        forcing: Forcing::Default,
        load_state: None,
        steps: 0,
        save_state: Some(dir.join("s")),
        coverage_csv: Some(csv.clone()),
        progress: false,
    };
    simulate(&opts, &mut Vec::new()).unwrap();
    let l = io::load(&dir.join("s")).unwrap();
    assert_eq!(l.state, State::seeded(d, 1, 4).unwrap());
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), "step,coverage\n0,0.00000000\n");
    // Continuing from the saved state equals an uninterrupted run.
    let run = |steps: u64, load: Option<PathBuf>, save: PathBuf| {
        let o = SimOptions {
            steps,
            load_state: load,
            grid: None,
            save_state: Some(save),
            coverage_csv: None,
            ..opts.clone()
        };
        let o = if o.load_state.is_none() { SimOptions { grid: Some(d), ..o } } else { o };
        simulate(&o, &mut Vec::new()).unwrap()
    };
    run(10, None, dir.join("a"));
    run(4, None, dir.join("b"));
    run(6, Some(dir.join("b")), dir.join("c"));
    assert_eq!(io::load(&dir.join("a")).unwrap().state, io::load(&dir.join("c")).unwrap().state);
    std::fs::remove_dir_all(&dir).unwrap();
}
