//! Transition-rule plug-ins (paper eqs. 4–6): `nagel1992`, `dobashi1998`, `fan2014` (the
//! default) and `custom` (offsets as data). Every rule takes `t_ext` (the disappearing time, see
//! `nimbus_automaton::rule` for the exact countdown), `boundary` and `extinction`.

use nimbus_automaton::rule::{DOBASHI1998, FAN2014, MAX_T_EXT, NAGEL1992};
use nimbus_automaton::{Boundary, RuleSpec};
use nimbus_core::{Entry, ParamKind, ParamSpec, PluginInfo, PluginKind, Resolved, Result, Value};

/// The rule used when none is named.
pub const DEFAULT: &str = "fan2014";

fn common(ext_default: bool) -> Vec<ParamSpec> {
    vec![
        ParamSpec::int(
            "t_ext",
            1,
            1,
            MAX_T_EXT as i64,
            "disappearing time: steps from ext firing until cld turns 0 (1 = eq. 8)",
        ),
        ParamSpec::choice(
            "boundary",
            "removed",
            &["removed", "periodic"],
            "out-of-grid neighbour terms: removed (paper §2.3) or wrapped",
        ),
        ParamSpec::bool(
            "extinction",
            ext_default,
            "run the ext wave (eq. 7) with f_ext over the same offsets as f_act",
        ),
    ]
}

fn build(name: &str, act: &[[i32; 3]], ext: Option<Vec<[i32; 3]>>, r: &Resolved) -> Result<RuleSpec> {
    let boundary = Boundary::parse(r.text("boundary"))?;
    let mut spec = RuleSpec::from_offsets(name, act, r.bool("extinction"), r.i64("t_ext") as u32, boundary);
    if let Some(e) = ext {
        if r.bool("extinction") && !e.is_empty() {
            spec.ext_offsets = e;
        }
    }
    spec.validate()?;
    Ok(spec)
}

fn paper(name: &'static str, doc: &str, offs: &'static [[i32; 3]], ext: bool) -> Entry<RuleSpec> {
    let info = PluginInfo { kind: PluginKind::Rule, name: name.into(), doc: doc.into(), params: common(ext) };
    Entry::new(info, move |r| build(name, offs, None, r))
}

fn flat(o: &[[i32; 3]]) -> Vec<f64> {
    o.iter().flat_map(|v| v.iter().map(|&x| x as f64)).collect()
}

/// The registry entries of every rule, in listing order.
pub fn entries() -> Vec<Entry<RuleSpec>> {
    let mut params = common(true);
    params.push(ParamSpec::new(
        "act_offsets",
        ParamKind::List { min_len: 3, max_len: 3 * 4096 },
        Value::List(flat(&FAN2014)),
        "f_act neighbour offsets as dx,dy,dz triples, e.g. 1,0,0,-1,0,0,0,0,-1",
    ));
    params.push(ParamSpec::new(
        "ext_offsets",
        ParamKind::List { min_len: 0, max_len: 3 * 4096 },
        Value::List(Vec::new()),
        "f_ext offsets as dx,dy,dz triples; empty = the act offsets",
    ));
    let custom = PluginInfo {
        kind: PluginKind::Rule,
        name: "custom".into(),
        doc: "rule from data: any f_act / f_ext neighbour offsets, same packed kernel".into(),
        params,
    };
    vec![
        paper(
            "nagel1992",
            "eq. 4: 11 neighbours (±1, ±2 in x and y; ±1, −2 in z); no extinction by default",
            &NAGEL1992,
            false,
        ),
        paper("dobashi1998", "eq. 5: ±x, ±z and the upwind cell (y−1): parallel wind", &DOBASHI1998, true),
        paper(
            "fan2014",
            "eq. 6 (default): ±x, below (z−1) and upwind (y−1): convection + wind",
            &FAN2014,
            true,
        ),
        Entry::new(custom, |r| {
            let act = RuleSpec::offsets_from_list("act_offsets", r.list("act_offsets"))?;
            let ext = RuleSpec::offsets_from_list("ext_offsets", r.list("ext_offsets"))?;
            build("custom", &act, Some(ext), r)
        }),
    ]
}
