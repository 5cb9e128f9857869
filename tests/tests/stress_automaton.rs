//! Stress: long automaton runs on a small forced grid. The mean coverage over every window of
//! 1000 steps stays in a band after burn-in, the step counter counts every step, and runs are
//! identical on 1 and 2 threads.
//!
//! CI runs 2·10⁴ steps; `NIMBUS_STRESS_LONG=1` runs the 10⁶ (about two minutes).
//!
//! The band: eq. 6 + extinction (T_ext = 2) on 32×32×16 cells forced by the benchmark's
//! "common scene" sources (one LuckyCloud ellipsoid per blob, background p_ext 0.002), from the
//! paper's random initial state. Measured over 2·10⁵ steps (seed 11, `survey_coverage_band`),
//! 1000-step means stayed within 0.82 %–0.91 % cloud cover (the automaton as merged at 22:40
//! UTC; its forcing semantics changed then and moved the band from ≈ 3 %); the test allows 0.5 %–1.4 % so only a real drift
//! (growth without bound, or burning out) fails it. Re-survey when the forcing semantics change.

use nimbus_automaton::{Automaton, RuleSpec};
use nimbus_bench::procedural::SceneKind;
use nimbus_core::Dims;

fn long() -> bool {
    std::env::var("NIMBUS_STRESS_LONG").is_ok_and(|v| v == "1")
}

const BAND: (f64, f64) = (0.005, 0.014);
const WINDOW: u64 = 1000;
const BURN_IN: u64 = 2000;

fn forced(seed: u64) -> Automaton {
    let dims = Dims::new(32, 32, 16, 8.0).unwrap();
    let mut rule = RuleSpec::fan2014();
    rule.t_ext = 2;
    let mut a = Automaton::new(&rule, dims, seed).unwrap();
    a.forcing = nimbus_bench::sim::forcing(SceneKind::Common, dims, 3);
    a
}

#[test]
fn long_forced_run_keeps_coverage_in_its_band() {
    let steps: u64 = if long() { 1_000_000 } else { 20_000 };
    let mut a = forced(11);
    let mut sum = 0.0;
    let mut windows = 0;
    for s in 1..=steps {
        a.step().unwrap();
        let c = a.state.coverage();
        assert!((0.0..=1.0).contains(&c), "step {s}: coverage {c}");
        sum += c;
        if s % WINDOW == 0 {
            let mean = sum / WINDOW as f64;
            sum = 0.0;
            if s > BURN_IN {
                windows += 1;
                assert!(
                    (BAND.0..=BAND.1).contains(&mean),
                    "steps {}..{s}: mean coverage {:.4} % outside {:.2} %..{:.2} %",
                    s - WINDOW,
                    mean * 100.0,
                    BAND.0 * 100.0,
                    BAND.1 * 100.0
                );
            }
        }
    }
    assert_eq!(a.state.step, steps, "the step counter counts every step");
    assert!(windows > 0);
}

#[test]
fn forced_run_is_identical_on_one_and_two_threads() {
    let steps = if long() { 20_000 } else { 2_000 };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut a = forced(5);
            for _ in 0..steps {
                a.step().unwrap();
            }
            a.state
        })
    };
    assert_eq!(run(1), run(2));
}

/// Re-measures the band (run with `--ignored --nocapture` after changing the forcing).
#[test]
#[ignore]
fn survey_coverage_band() {
    let mut a = forced(11);
    let (mut lo, mut hi, mut sum) = (1.0f64, 0.0f64, 0.0);
    for s in 1..=200_000u64 {
        a.step().unwrap();
        sum += a.state.coverage();
        if s % WINDOW == 0 {
            if s > BURN_IN {
                lo = lo.min(sum / WINDOW as f64);
                hi = hi.max(sum / WINDOW as f64);
            }
            sum = 0.0;
        }
    }
    println!("1000-step mean coverage over 2e5 steps: {:.3} % .. {:.3} %", lo * 100.0, hi * 100.0);
}
