//! Truth-table rules compiled to counters and a BDD equal the byte-per-cell table lookup, and a
//! table written from eqs. 1–3, 7, 8 equals the native fan2014 kernel.

mod common;

use common::{dims, pool, random_state, sample_sizes};
use nimbus_automaton::kernel::{self, Compiled};
use nimbus_automaton::reference::{self, RefState};
use nimbus_automaton::rule::FAN2014;
use nimbus_automaton::table::{self, CompiledTable, TableRule, Var};
use nimbus_automaton::{Boundary, RuleSpec, State};
use nimbus_core::rng::SplitMix64;

fn random_rule(rng: &mut SplitMix64, boundary: Boundary) -> TableRule {
    let nsets = 1 + (rng.next_u64() % 3) as usize;
    let sets: Vec<Vec<[i32; 3]>> = (0..nsets)
        .map(|_| {
            (0..(rng.next_u64() % 7))
                .map(|_| {
                    let mut o = [0i32; 3];
                    for c in o.iter_mut() {
                        *c = (rng.next_u64() % 5) as i32 - 2;
                    }
                    if rng.next_u64().is_multiple_of(6) {
                        o[0] = 65;
                    }
                    o
                })
                .collect()
        })
        .collect();
    let vars = [Var::Hum, Var::Act, Var::Cld, Var::Ext];
    let count_vars = (0..nsets).map(|_| vars[(rng.next_u64() % 4) as usize]).collect();
    // Structured enough to have a small BDD sometimes, random otherwise.
    let structured = rng.next_u64().is_multiple_of(2);
    let salt = rng.next_u64();
    TableRule::from_fn("random", sets, count_vars, boundary, |own, counts| {
        if structured {
            let c: usize = counts.iter().sum();
            ((c >= 2) as u8) << 1 | (own & 1) | (((own >> 2) & 1) | (c == 1) as u8) << 2
        } else {
            let mut h = salt ^ own as u64;
            for &c in counts {
                h = nimbus_core::rng::mix64(h ^ c as u64);
            }
            (nimbus_core::rng::mix64(h) & 15) as u8
        }
    })
    .unwrap()
}

#[test]
fn table_kernel_equals_reference() {
    let mut rng = SplitMix64::new(66);
    let sizes = sample_sizes(&mut rng, 6);
    for (si, &d) in sizes.iter().enumerate() {
        for boundary in [Boundary::Removed, Boundary::Periodic] {
            let rule = random_rule(&mut rng, boundary);
            let c = CompiledTable::new(&rule).unwrap();
            let mut st = random_state(d, 1, &mut rng);
            let mut rs = RefState::from_state(&st);
            for _ in 0..2 {
                let threads = if si % 2 == 0 { 1 } else { 3 };
                let mut out = State::zeros(d, 1).unwrap();
                pool(threads).install(|| table::step(&c, &st, &mut out, true));
                rs = reference::step_table(&rule, &rs);
                assert_eq!(out, rs.to_state(), "{d} {boundary:?} {rule:?}");
                st = out;
            }
        }
    }
}

#[test]
fn fan2014_as_a_table_equals_the_native_kernel() {
    let sets = vec![FAN2014.to_vec(), FAN2014.to_vec()];
    let rule =
        TableRule::from_fn("fan-table", sets, vec![Var::Act, Var::Ext], Boundary::Removed, |own, c| {
            let (h, a, cl, e) = (own & 1, (own >> 1) & 1, (own >> 2) & 1, (own >> 3) & 1);
            let (fa, fe) = ((c[0] > 0) as u8, (c[1] > 0) as u8);
            let h1 = h & (1 - a);
            let a1 = (1 - a) & h & fa;
            let c1 = (cl | a) & (1 - e);
            let e1 = (1 - e) & cl & fe;
            h1 | a1 << 1 | c1 << 2 | e1 << 3
        })
        .unwrap();
    let ct = CompiledTable::new(&rule).unwrap();
    // Boolean ORs of counts reduce to a small BDD.
    assert!(ct.node_count() < 60, "{} nodes", ct.node_count());
    let native = Compiled::new(&RuleSpec::fan2014()).unwrap();
    let mut rng = SplitMix64::new(5);
    let d = dims(130, 20, 9);
    let mut st = random_state(d, 1, &mut rng);
    for _ in 0..5 {
        let mut a = State::zeros(d, 1).unwrap();
        let mut b = State::zeros(d, 1).unwrap();
        table::step(&ct, &st, &mut a, true);
        kernel::step(&native, &st, &mut b, None, &[], true);
        b.step = st.step + 1;
        assert_eq!(a, b);
        st = a;
    }
}

#[test]
fn bad_tables_are_errors() {
    let sets = vec![vec![[1, 0, 0]]];
    let ok = TableRule::from_fn("t", sets.clone(), vec![Var::Act], Boundary::Removed, |_, _| 0).unwrap();
    assert_eq!(ok.table.len(), 32);
    let mut bad = ok.clone();
    bad.table.pop();
    assert!(CompiledTable::new(&bad).is_err());
    let mut bad = ok.clone();
    bad.table[3] = 16;
    assert!(CompiledTable::new(&bad).is_err());
    let mut bad = ok.clone();
    bad.count_vars.clear();
    assert!(CompiledTable::new(&bad).is_err());
    let huge = vec![vec![[1, 0, 0]; 4000]; 3];
    assert!(TableRule::from_fn("h", huge, vec![Var::Act; 3], Boundary::Removed, |_, _| 0).is_err());
}

#[test]
fn automaton_with_a_table_applies_forcing_and_wind_like_the_native_rule() {
    use nimbus_automaton::{Automaton, StepForcing, Wind};
    let d = dims(130, 64, 90);
    let mut f = StepForcing::default_for(d);
    f.supply_interval = 1;
    f.background_ext = 0.05;
    f.wind = Some(Wind { direction: [1.0, -0.5], speed: (0..d.nz).map(|k| 0.1 * k as f64).collect() });
    let table = nimbus_automaton::bench::fan2014_table().unwrap();
    let mut native = Automaton::new(&RuleSpec::fan2014(), d, 9).unwrap();
    let mut tabled = Automaton::new(&RuleSpec::fan2014(), d, 9).unwrap();
    tabled.set_table(Some(&table)).unwrap();
    assert!(tabled.table().is_some());
    for mode in [nimbus_automaton::ExtMode::Remove, nimbus_automaton::ExtMode::Seed] {
        f.ext_mode = mode;
        for _ in 0..6 {
            pool(2).install(|| native.step_with(&f)).unwrap();
            pool(3).install(|| tabled.step_with(&f)).unwrap();
            assert_eq!(native.state, tabled.state, "{mode:?} step {}", native.state.step);
        }
    }
}
