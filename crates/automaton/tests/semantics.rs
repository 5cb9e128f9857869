//! Analytic checks of the rules: the extinction countdown as documented in `rule`, eq. 8 at
//! T_ext = 1, wind advection with accumulated fractions, the §2.3 initial state, and the same
//! seed giving the same states on 1 and N threads through `Automaton`.

mod common;

use common::{dims, pool};
use nimbus_automaton::{Automaton, Boundary, RuleSpec, State, StepForcing, Wind};

/// A row of cloud along x with ext at its left end; the ext wave uses ±x only.
fn row_state(n: usize, t_ext: u32) -> State {
    let d = dims(n, 1, 1);
    let mut s = State::zeros(d, t_ext).unwrap();
    for i in 0..n {
        s.cld.set(i, 0, 0, true);
    }
    s.ext.set(0, 0, 0, true);
    s
}

fn row_rule(t_ext: u32) -> RuleSpec {
    RuleSpec::from_offsets("row", &[[1, 0, 0], [-1, 0, 0]], true, t_ext, Boundary::Removed)
}

#[test]
fn countdown_matches_the_documented_rule() {
    for t_ext in [1u32, 2, 5] {
        let n = 12;
        let mut a = Automaton::from_state(&row_rule(t_ext), row_state(n, t_ext), 1).unwrap();
        // Cell i fires ext at step i (the wave moves one cell per step), never again, and loses
        // its cloud at step i + T_ext; meanwhile remaining() counts down T_ext, T_ext−1, …, 1.
        for t in 0..(n as u32 + t_ext + 2) {
            let s = &a.state;
            for i in 0..n as u32 {
                let ext = s.ext.get(i as usize, 0, 0);
                let cld = s.cld.get(i as usize, 0, 0);
                assert_eq!(ext, t == i, "T_ext {t_ext}, step {t}, cell {i}: ext");
                assert_eq!(cld, t < i + t_ext, "T_ext {t_ext}, step {t}, cell {i}: cld");
                let want = if t >= i && t < i + t_ext { i + t_ext - t } else { 0 };
                assert_eq!(s.remaining(i as usize, 0, 0), want, "T_ext {t_ext}, step {t}, cell {i}");
            }
            a.step().unwrap();
        }
    }
}

#[test]
fn t_ext_one_is_eq_8_and_act_cannot_save_a_cell() {
    // cld(t+1) = ¬ext ∧ (cld ∨ act): a cell with ext and act loses its cloud next step.
    let d = dims(3, 1, 1);
    let mut s = State::zeros(d, 1).unwrap();
    s.cld.set(1, 0, 0, true);
    s.ext.set(1, 0, 0, true);
    s.act.set(1, 0, 0, true);
    s.act.set(2, 0, 0, true);
    let mut a = Automaton::from_state(&row_rule(1), s, 1).unwrap();
    a.step().unwrap();
    assert!(!a.state.cld.get(1, 0, 0));
    assert!(a.state.cld.get(2, 0, 0), "act turns into cloud (eq. 2)");
    assert!(!a.state.ext.get(2, 0, 0), "ext needs cld at t (eq. 7)");
}

#[test]
fn wind_moves_layers_and_cells_leave() {
    let d = dims(20, 6, 2);
    let mut s = State::zeros(d, 1).unwrap();
    s.cld.set(2, 1, 0, true);
    s.cld.set(2, 1, 1, true);
    // Rules that cannot change a lone cloud cell (no hum, no act, no ext).
    let rule = RuleSpec::from_offsets("r", &[[1, 0, 0]], false, 1, Boundary::Removed);
    let mut a = Automaton::from_state(&rule, s, 1).unwrap();
    let mut f = StepForcing::none();
    // Layer 0 at 0.5 cells/step along +x, layer 1 at 1.5 along +x.
    f.wind = Some(Wind { direction: [2.0, 0.0], speed: vec![0.5, 1.5] });
    for t in 1..=12u64 {
        a.step_with(&f).unwrap();
        let x0 = 2 + t / 2;
        let x1 = 2 + (3 * t) / 2;
        assert!(a.state.cld.get(x0 as usize, 1, 0), "step {t}: layer 0 at {x0}");
        assert_eq!(a.state.cld.count_ones(), 1 + (x1 < 20) as u64, "step {t}");
        if x1 < 20 {
            assert!(a.state.cld.get(x1 as usize, 1, 1), "step {t}: layer 1 at {x1}");
        }
    }
    // Negative y wind: the cell leaves through y = 0 and is gone.
    f.wind = Some(Wind { direction: [0.0, -1.0], speed: vec![1.0] });
    a.step_with(&f).unwrap();
    a.step_with(&f).unwrap();
    assert_eq!(a.state.cld.count_ones(), 0);
    // Bad wind is an error, not a panic.
    f.wind = Some(Wind { direction: [0.0, 0.0], speed: vec![1.0] });
    assert!(a.step_with(&f).is_err());
    f.wind = Some(Wind { direction: [1.0, 0.0], speed: vec![1.0, 2.0, 3.0] });
    assert!(a.step_with(&f).is_err());
}

#[test]
fn initial_state_follows_section_2_3() {
    let d = dims(130, 17, 9);
    let s = State::seeded(d, 1, 42).unwrap();
    assert_eq!(s, State::seeded(d, 1, 42).unwrap());
    assert_ne!(s.hum, State::seeded(d, 1, 43).unwrap().hum);
    let (h, a) = (s.hum.to_bytes(), s.act.to_bytes());
    assert!(h.iter().zip(&a).all(|(h, a)| *a <= *h), "act only where hum");
    assert_eq!(s.cld.count_ones() + s.ext.count_ones(), 0);
    let fh = s.hum.count_ones() as f64 / d.cells() as f64;
    let fa = s.act.count_ones() as f64 / d.cells() as f64;
    assert!((fh - 0.5).abs() < 0.02 && (fa - 0.25).abs() < 0.02, "{fh} {fa}");
}

#[test]
fn same_seed_same_states_on_any_thread_count() {
    // Large enough (≥ 16k words) that Automaton steps it in parallel. T_ext = 1 without wind
    // takes the fused in-place pass, T_ext = 3 with wind the general one; both cut their thread
    // slabs from the last step's forcing work, so the slabs move from step to step.
    let d = dims(130, 64, 90);
    for (t_ext, wind) in [(3, true), (1, false), (1, true)] {
        let rule = RuleSpec { t_ext, ..RuleSpec::fan2014() };
        let run = |threads: usize| {
            pool(threads).install(|| {
                let mut a = Automaton::new(&rule, d, 5).unwrap();
                let mut f = StepForcing::default_for(d);
                if wind {
                    f.wind = Some(Wind {
                        direction: [1.0, 0.4],
                        speed: (0..d.nz).map(|k| k as f64 * 0.05).collect(),
                    });
                }
                f.supply_interval = 2;
                for _ in 0..12 {
                    a.step_with(&f).unwrap();
                }
                a.state.clone()
            })
        };
        let one = run(1);
        assert_eq!(one, run(2), "t_ext {t_ext}, wind {wind}");
        assert_eq!(one, run(3), "t_ext {t_ext}, wind {wind}");
        assert_eq!(one.step, 12);
    }
}
