//! Every rule plug-in, created by name with checked parameters, runs the packed kernel equal to
//! the byte-per-cell reference; bad parameters are errors naming the plug-in.

use nimbus_automaton::kernel::{self, Compiled};
use nimbus_automaton::reference::{self, RefState};
use nimbus_automaton::State;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Catalog, Dims, Params, PluginKind, Value};

fn catalog() -> Catalog<nimbus_automaton::RuleSpec> {
    Catalog::new(PluginKind::Rule, nimbus_rules::entries())
}

#[test]
fn every_plugin_matches_reference() {
    let cat = catalog();
    let mut rng = SplitMix64::new(9);
    for name in cat.names() {
        for (t_ext, boundary, ext) in
            [(1, "removed", "true"), (2, "periodic", "false"), (5, "removed", "true")]
        {
            let mut p = Params::new();
            p.parse_kv(&format!("t_ext={t_ext}")).unwrap();
            p.parse_kv(&format!("boundary={boundary}")).unwrap();
            p.parse_kv(&format!("extinction={ext}")).unwrap();
            let rule = cat.create(name, &p).unwrap();
            assert_eq!(rule.t_ext, t_ext);
            for d in [Dims::new(67, 5, 4, 1.0).unwrap(), Dims::new(1, 3, 9, 1.0).unwrap()] {
                let mut rs = RefState::from_state(&State::seeded(d, t_ext, rng.next_u64()).unwrap());
                // Some ext so the wave and the countdown run.
                for (n, e) in rs.ext.iter_mut().enumerate() {
                    *e = (rs.act[n] == 1 && rng.next_u64() % 3 == 0) as u8;
                    rs.cld[n] |= *e | rs.act[n];
                }
                let mut st = rs.to_state();
                let c = Compiled::new(&rule).unwrap();
                for _ in 0..6 {
                    let mut out = State::zeros(d, t_ext).unwrap();
                    kernel::step(&c, &st, &mut out, None, &[], true);
                    out.step = st.step + 1;
                    rs = reference::step(&rule, &rs, None, &[]);
                    assert_eq!(out, rs.to_state(), "{name} t_ext {t_ext} {boundary} at {d}");
                    st = out;
                }
            }
        }
    }
}

#[test]
fn parameters_are_checked() {
    let cat = catalog();
    let e = cat.create("fan2014", &Params::new().with("t_ext", Value::Int(0))).unwrap_err();
    assert!(e.message.contains("fan2014") && e.message.contains("t_ext"), "{e}");
    assert!(cat.create("fan2014", &Params::new().with("boundary", Value::Text("open".into()))).is_err());
    assert!(cat.create("fan2014", &Params::new().with("speed", Value::Int(1))).is_err());
    let e = cat.create("nosuch", &Params::new()).unwrap_err();
    assert!(e.message.contains("unknown rule"), "{e}");
    let mut p = Params::new();
    p.parse_kv("act_offsets=1,0,0,0,0").unwrap();
    assert!(cat.create("custom", &p).is_err());
    let mut p = Params::new();
    p.parse_kv("act_offsets=0,0,0").unwrap();
    assert!(cat.create("custom", &p).is_err());
    let mut p = Params::new();
    p.parse_kv("act_offsets=[1,0,0,0,0,-1]").unwrap();
    p.parse_kv("ext_offsets=0,1,0").unwrap();
    let r = cat.create("custom", &p).unwrap();
    assert_eq!(r.act_offsets, vec![[1, 0, 0], [0, 0, -1]]);
    assert_eq!(r.ext_offsets, vec![[0, 1, 0]]);
    assert_eq!(cat.create("fan2014", &Params::new()).unwrap(), nimbus_automaton::RuleSpec::fan2014());
    assert!(cat.create("nagel1992", &Params::new()).unwrap().ext_offsets.is_empty());
}
