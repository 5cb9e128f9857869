//! Property tests over every registered phase function and a grid of allowed parameters.

use crate::analytic::{hg, HenyeyGreenstein, Isotropic, Rayleigh};
use crate::fan2014::fan2014_raw;
use crate::{entries, CornetteShanks, DoubleHg, Fan2014, Tabulated};
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Catalog, Params, PluginKind, Value};
use nimbus_illumination::PhaseFunction;
use std::f64::consts::PI;
use std::sync::Arc;

fn catalog() -> Catalog<Arc<dyn PhaseFunction>> {
    Catalog::new(PluginKind::Phase, entries())
}

fn p(kv: &[(&str, Value)]) -> Params {
    let mut ps = Params::new();
    for (k, v) in kv {
        ps.insert(k, v.clone());
    }
    ps
}

/// Every entry with parameters spanning its allowed range (g → ±0.999 included).
fn cases() -> Vec<(String, Arc<dyn PhaseFunction>)> {
    let c = catalog();
    let gs = [-0.999, -0.9, -0.5, -0.1, 0.0, 0.3, 0.5, 0.9, 0.999];
    let mut out: Vec<(String, Arc<dyn PhaseFunction>)> = Vec::new();
    let mut add = |name: &str, ps: Params| {
        let label =
            ps.0.iter()
                .map(|(k, v)| match v {
                    Value::List(l) => format!("{k}=[{} values]", l.len()),
                    v => format!("{k}={v}"),
                })
                .fold(name.to_string(), |a, b| a + " " + &b);
        out.push((label, c.create(name, &ps).unwrap_or_else(|e| panic!("{name}: {e}"))));
    };
    let mut covered = vec!["isotropic", "rayleigh"];
    add("isotropic", Params::new());
    add("rayleigh", Params::new());
    for g in gs {
        add("henyey-greenstein", p(&[("g", Value::Float(g))]));
        add("cornette-shanks", p(&[("g", Value::Float(g))]));
        for form in ["normalised", "raw"] {
            add(
                "fan2014",
                p(&[
                    ("g", Value::Float(g)),
                    ("form", Value::Text(form.into())),
                    ("negative", Value::Text("clamp".into())),
                ]),
            );
            if g.abs() <= crate::fan2014::NEGATIVE_ABOVE as f64 {
                add("fan2014", p(&[("g", Value::Float(g)), ("form", Value::Text(form.into()))]));
            }
        }
        for (g2, w) in [(-0.3, 0.8), (0.999, 0.5), (-0.999, 0.0), (0.2, 1.0)] {
            add(
                "double-hg",
                p(&[("g1", Value::Float(g)), ("g2", Value::Float(g2)), ("weight", Value::Float(w))]),
            );
        }
    }
    covered.extend(["henyey-greenstein", "cornette-shanks", "fan2014", "double-hg"]);
    let mut rng = SplitMix64::stream(7, 0, 0, 0);
    add("tabulated", Params::new());
    for n in [2usize, 3, 17, 256] {
        let v: Vec<f64> = (0..n).map(|i| if i % 5 == 3 { 0.0 } else { 10.0 * rng.next_f64() }).collect();
        add("tabulated", p(&[("values", Value::List(v))]));
    }
    // A peaked table, like one filled from a cloud phase function.
    let cs = CornetteShanks::new(0.8);
    add(
        "tabulated",
        p(&[(
            "values",
            Value::List((0..512).map(|i| cs.eval(-1.0 + 2.0 * i as f32 / 511.0) as f64).collect()),
        )]),
    );
    covered.push("tabulated");
    for name in c.names() {
        assert!(covered.contains(&name), "phase '{name}' is not covered by the property tests");
    }
    out
}

/// Breakpoints graded toward μ = ±1 (down to 1e-8) and 0, where peaks of |g| → 1 live.
fn graded_breaks() -> Vec<f64> {
    let mut b = vec![-1.0, 0.0, 1.0];
    for k in 0..=64 {
        let d = 10f64.powf(-(k as f64) / 8.0);
        b.push(-1.0 + d);
        b.push(1.0 - d);
    }
    b.sort_by(f64::total_cmp);
    b.dedup();
    b
}

/// ∫_{a}^{b} 2π f(μ) dμ by composite Simpson on the graded mesh (naive and obviously right).
fn integrate(f: &dyn Fn(f64) -> f64, a: f64, b: f64) -> f64 {
    let br = graded_breaks();
    let mut pts: Vec<f64> = vec![a, b];
    pts.extend(br.iter().copied().filter(|&x| x > a && x < b));
    pts.sort_by(f64::total_cmp);
    let mut s = 0.0;
    for w in pts.windows(2) {
        let (x0, x1) = (w[0], w[1]);
        let m = 256;
        let h = (x1 - x0) / m as f64;
        let mut acc = f(x0) + f(x1);
        for i in 1..m {
            acc += f(x0 + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        s += acc * h / 3.0;
    }
    2.0 * PI * s
}

fn ev(ph: &dyn PhaseFunction) -> impl Fn(f64) -> f64 + '_ {
    move |mu| ph.eval(mu as f32) as f64
}

/// f32 cos θ is quantised near ±1 (ulp 6e-8); for |g| = 0.999 the peak, (1 − |g|)²/(2|g|) =
/// 5e-7 wide, spans only a few ulps, so evaluations at f32 nodes carry that quantisation.
fn tol_for(label: &str, tight: f64) -> f64 {
    if label.contains("0.999") {
        2e-3
    } else {
        tight
    }
}

#[test]
fn normalisation_to_stated_tolerance() {
    for (label, ph) in cases() {
        let num = integrate(&ev(ph.as_ref()), -1.0, 1.0);
        let stated = ph.integral() as f64;
        let tol = tol_for(&label, 2e-4);
        assert!((num - stated).abs() <= tol * stated, "{label}: ∫p dΩ = {num}, reported {stated}");
        let raw = label.contains("raw");
        if !raw {
            assert!((stated - 1.0).abs() < 1e-6, "{label}: normalised form reports {stated}");
        }
    }
}

#[test]
fn mean_cosine_matches_numeric_integral() {
    for (label, ph) in cases() {
        let f = ev(ph.as_ref());
        let num = integrate(&|mu| mu * f(mu), -1.0, 1.0) / integrate(&f, -1.0, 1.0);
        let m = ph.mean_cosine() as f64;
        let tol = tol_for(&label, 2e-4);
        assert!((num - m).abs() <= tol, "{label}: numeric mean cosine {num}, reported {m}");
    }
}

#[test]
fn sampling_agrees_with_eval_chi_square() {
    let n = 200_000usize;
    for (ci, (label, ph)) in cases().into_iter().enumerate() {
        // 40 bins of roughly equal probability: equal steps of an HG CDF near the function's shape.
        let gb = (ph.mean_cosine() as f64).clamp(-0.99, 0.99);
        let bins = 40;
        let edges: Vec<f64> =
            (0..=bins).map(|i| crate::warp::hg_inverse64(gb, i as f64 / bins as f64)).collect();
        let f = ev(ph.as_ref());
        let total = integrate(&f, -1.0, 1.0);
        let expect: Vec<f64> = edges.windows(2).map(|w| integrate(&f, w[0], w[1]) / total).collect();
        let mut count = vec![0usize; bins];
        let mut rng = SplitMix64::stream(11, ci as u64, 0, 0);
        let mut w_sum = 0.0f64;
        for _ in 0..n {
            let (mu, pdf) = ph.sample_cos(rng.next_f32());
            assert!(
                (-1.0..=1.0).contains(&mu) && pdf.is_finite() && pdf > 0.0,
                "{label}: sample ({mu}, {pdf})"
            );
            w_sum += (ph.eval(mu) / pdf) as f64;
            let b = edges.partition_point(|&e| e <= mu as f64).clamp(1, bins) - 1;
            count[b] += 1;
        }
        let mut chi2 = 0.0;
        let mut dof = 0;
        for (c, e) in count.iter().zip(&expect) {
            let e = e * n as f64;
            if e > 5.0 {
                chi2 += (*c as f64 - e).powi(2) / e;
                dof += 1;
            } else {
                assert!(
                    (*c as f64) < e + 6.0 * e.sqrt() + 6.0,
                    "{label}: {c} samples in a bin expecting {e}"
                );
            }
        }
        let dof = (dof - 1) as f64;
        let limit = dof + 6.0 * (2.0 * dof).sqrt();
        assert!(chi2 < limit, "{label}: chi-square {chi2:.1} over {dof} dof (limit {limit:.1})");
        // eval / pdf weights average to ∫ p dΩ (unbiased weighting for tabulated samplers).
        let mean_w = w_sum / n as f64;
        assert!(
            (mean_w - ph.integral() as f64).abs() < 3e-3 * ph.integral() as f64,
            "{label}: E[eval/pdf] = {mean_w}"
        );
    }
}

#[test]
fn exact_samplers_return_eval_as_pdf() {
    for (label, ph) in cases() {
        if matches!(ph.name(), "cornette-shanks" | "fan2014") {
            continue;
        }
        let mut rng = SplitMix64::stream(3, 0, 0, 0);
        for _ in 0..2000 {
            let (mu, pdf) = ph.sample_cos(rng.next_f32());
            let e = ph.eval(mu);
            assert!((pdf - e).abs() <= 1e-5 * e, "{label}: pdf {pdf} vs eval {e} at {mu}");
        }
    }
}

#[test]
fn warped_samplers_weight_close_to_one() {
    // The tabulated CDF of CS and eq. 12 keeps eval/pdf near 1, so path weights stay bounded.
    for (label, ph) in cases() {
        if !matches!(ph.name(), "cornette-shanks" | "fan2014") {
            continue;
        }
        let mut rng = SplitMix64::stream(5, 0, 0, 0);
        for _ in 0..5000 {
            let (mu, pdf) = ph.sample_cos(rng.next_f32());
            let w = ph.eval(mu) / pdf / ph.integral();
            // At |g| = 0.999 the peak is ~8 f32 ulps wide: rounding μ moves p by up to ~10 %.
            let (lo, hi) = if label.contains("0.999") { (0.8, 1.25) } else { (0.95, 1.05) };
            assert!((lo..hi).contains(&w), "{label}: weight {w} at μ = {mu}");
        }
    }
}

#[test]
fn no_nan_or_negative_anywhere() {
    let specials = [
        -1.0f32,
        1.0,
        -0.0,
        0.0,
        1.0 - f32::EPSILON,
        -1.0 + f32::EPSILON,
        1.5,
        -7.0,
        f32::NAN,
        f32::INFINITY,
    ];
    for (label, ph) in cases() {
        let grid = (0..=20000).map(|i| -1.0 + 2.0 * i as f32 / 20000.0);
        for mu in grid.chain(specials) {
            let v = ph.eval(mu);
            assert!(v.is_finite() && v >= 0.0, "{label}: p({mu}) = {v}");
        }
        for u in [0.0f32, 1e-7, 0.25, 0.5, 0.999_999, 1.0 - 1.0 / (1u32 << 24) as f32] {
            let (mu, pdf) = ph.sample_cos(u);
            assert!(
                mu.is_finite() && (-1.0..=1.0).contains(&mu) && pdf.is_finite() && pdf > 0.0,
                "{label}: u={u}"
            );
        }
        assert!(ph.mean_cosine().is_finite() && ph.forward().is_finite() && ph.integral() > 0.0, "{label}");
        let mut out = vec![0.0; 5];
        ph.eval_many(&[-1.0, -0.5, 0.0, 0.5, 1.0], &mut out);
        assert_eq!(out[2], ph.eval(0.0));
    }
}

#[test]
fn g_zero_reductions() {
    let mus: Vec<f32> = (0..=200).map(|i| -1.0 + i as f32 / 100.0).collect();
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-6 * b.abs().max(1e-3);
    for normalised in [true, false] {
        let f = Fan2014::new(0.0, normalised, false).unwrap();
        for &m in &mus {
            assert!(close(f.eval(m), Rayleigh.eval(m)), "eq. 12 at g = 0 is Rayleigh ({normalised})");
        }
        assert!((f.integral() - 1.0).abs() < 1e-5);
    }
    let cs = CornetteShanks::new(0.0);
    let h0 = HenyeyGreenstein { g: 0.0 };
    for &m in &mus {
        assert!(close(cs.eval(m), Rayleigh.eval(m)), "eq. 11 at g = 0 is Rayleigh");
        assert!(close(h0.eval(m), Isotropic.eval(m)), "eq. 10 at g = 0 is isotropic");
        for g in [-0.7f32, 0.4] {
            let d = DoubleHg { g1: g, g2: g, w: 0.3 };
            assert!(close(d.eval(m), hg(g, m)), "double-hg with equal lobes is HG");
        }
    }
    let t = Tabulated::new(vec![2.0, 2.0, 2.0]).unwrap();
    assert!(close(t.eval(0.3), Isotropic.eval(0.3)));
}

#[test]
fn fan2014_facts_from_the_sources() {
    let raw_integral = |g: f32| integrate(&|mu| fan2014_raw(g, mu as f32) as f64, -1.0, 1.0) / (4.0 * PI);
    for (g, want) in [(0.0, 1.0), (0.3, 0.92), (0.5, 0.78), (0.76, 0.50)] {
        let got = raw_integral(g);
        assert!((got - want).abs() < 0.006, "∫ eq.12 dΩ / 4π at g = {g}: {got}, sources say {want}");
    }
    assert!((fan2014_raw(0.9, -1.0) + 0.84).abs() < 0.01);
    assert!(fan2014_raw(0.4769, -1.0) > 0.0 && fan2014_raw(0.4770, -1.0) < 0.0);
    assert!(Fan2014::new(crate::fan2014::NEGATIVE_ABOVE, true, false).is_ok());
    assert!(Fan2014::new(-crate::fan2014::NEGATIVE_ABOVE, false, false).is_ok());
    assert!(Fan2014::new(0.4770, true, false).is_err());
    let e = Fan2014::new(0.6, true, false).unwrap_err();
    assert!(e.help.unwrap().contains("clamp"));
    assert!(Fan2014::new(-0.6, false, false).is_err());
    let clamped = Fan2014::new(0.9, false, true).unwrap();
    assert_eq!(clamped.eval(-1.0), 0.0);
    let raw = Fan2014::new(0.3, false, false).unwrap();
    assert!((raw.integral() - 0.92).abs() < 0.006);
}

#[test]
fn parameters_are_checked() {
    let c = catalog();
    for bad in [1.0, -1.0, 0.9995, f64::NAN] {
        assert!(c.create("henyey-greenstein", &p(&[("g", Value::Float(bad))])).is_err(), "g = {bad}");
    }
    assert!(c.create("double-hg", &p(&[("weight", Value::Float(1.5))])).is_err());
    assert!(c.create("tabulated", &p(&[("values", Value::List(vec![1.0, -1.0]))])).is_err());
    assert!(c.create("tabulated", &p(&[("values", Value::List(vec![0.0, 0.0]))])).is_err());
    assert!(c.create("tabulated", &p(&[("values", Value::List(vec![1.0]))])).is_err());
    assert!(c.create("tabulated", &p(&[("values", Value::List(vec![1e300, 1.0]))])).is_err());
    assert!(c.create("fan2014", &p(&[("g", Value::Float(0.9))])).is_err());
    assert!(c.create("fan2014", &p(&[("form", Value::Text("pretty".into()))])).is_err());
    let names = c.names();
    for n in
        ["isotropic", "rayleigh", "henyey-greenstein", "cornette-shanks", "fan2014", "double-hg", "tabulated"]
    {
        assert!(names.contains(&n), "{n} missing");
        assert_eq!(c.create(n, &Params::new()).unwrap().name(), n);
    }
}

#[test]
fn bench_table_runs() {
    let t = crate::bench::phase_bench_table(0.3, 256, 1).unwrap();
    assert!(t.contains("cornette-shanks") && t.contains("fan2014 raw") && t.lines().count() >= 9, "{t}");
}
