//! Long-run stability: 10⁵ steps of a small forced grid keep the coverage inside a documented
//! band once the §2.3 random start has eroded, and no counter overflows.
//!
//! Band (docs/automaton.md): with `StepForcing::default_for` on a 32×32×16 grid, after step
//! 5 000 the coverage stays within [0.0005, 0.05] (measured: 0.0014 – 0.019, mean ≈ 0.007),
//! i.e. the sources keep making cloud and removal keeps it from filling them.

use nimbus_automaton::{Automaton, ExtMode, RuleSpec, StepForcing};
use nimbus_core::Dims;

#[test]
fn hundred_thousand_forced_steps_stay_in_band() {
    let d = Dims::new(32, 32, 16, 1.0).unwrap();
    let mut a = Automaton::new(&RuleSpec::fan2014(), d, 2014).unwrap();
    a.forcing = StepForcing::default_for(d);
    let (mut lo, mut hi, mut sum, mut n) = (1.0f64, 0.0f64, 0.0, 0u32);
    for t in 0..100_000u64 {
        a.step().unwrap();
        if t >= 5_000 {
            let c = a.state.coverage();
            lo = lo.min(c);
            hi = hi.max(c);
            sum += c;
            n += 1;
        }
    }
    assert_eq!(a.state.step, 100_000);
    let mean = sum / n as f64;
    assert!(lo >= 0.0005 && hi <= 0.05, "coverage left the band: {lo} .. {hi} (mean {mean})");
}

#[test]
fn seeded_ext_with_countdown_runs_long_without_overflow() {
    // The Fan/Dobashi 1998 path: p_ext seeds the ext wave, T_ext = 7 counts down.
    let d = Dims::new(24, 24, 12, 1.0).unwrap();
    let rule = RuleSpec { t_ext: 7, ..RuleSpec::fan2014() };
    let mut a = Automaton::new(&rule, d, 3).unwrap();
    let mut f = StepForcing::default_for(d);
    f.ext_mode = ExtMode::Seed;
    f.background_ext = 1e-4;
    for s in &mut f.sources {
        s.p_ext = 1e-3;
    }
    a.forcing = f;
    let mut seen_dying = false;
    for _ in 0..30_000 {
        a.step().unwrap();
        let counts = a.state.timer_values();
        assert!(counts.iter().all(|&c| (c as u32) < 7));
        seen_dying |= counts.iter().any(|&c| c > 0);
    }
    assert!(seen_dying, "the countdown never ran");
    let c = a.state.coverage();
    assert!(c > 0.0 && c < 0.2, "coverage {c}");
}
