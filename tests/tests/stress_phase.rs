//! Stress: every registered phase function over random parameters drawn from its own declared
//! ranges (g in (−1, 1) and the rest): whenever creation succeeds, evaluation is finite and
//! ≥ 0 over the whole cos θ range (and outside it), sampling returns cos θ in [−1, 1] with a
//! finite positive pdf, and the mean cosine lies in [−1, 1]. Creation may refuse a parameter
//! (fan2014 where eq. 12 goes negative) but must do so with an error, never a panic.

use nimbus_core::rng::SplitMix64;
use nimbus_core::{ParamKind, Params, Value};
use nimbus_registry::Registry;

fn long() -> bool {
    std::env::var("NIMBUS_STRESS_LONG").is_ok_and(|v| v == "1")
}

/// A random value of a parameter kind, with the range ends hit often.
fn draw(kind: &ParamKind, rng: &mut SplitMix64) -> Option<Value> {
    Some(match kind {
        ParamKind::Float { min, max, min_open, max_open } => {
            let (lo, hi) = (min.max(-1e6), max.min(1e6));
            let u = rng.next_f64();
            let x = match rng.next_u64() % 6 {
                0 if !min_open => lo,
                1 if !max_open => hi,
                // Just inside the ends (g → ±0.999…).
                2 => lo + (hi - lo) * 1e-6,
                3 => hi - (hi - lo) * 1e-6,
                _ => lo + (hi - lo) * u,
            };
            Value::Float(x)
        }
        ParamKind::Int { min, max } => {
            let span = (*max - *min) as u64 + 1;
            Value::Int(*min + (rng.next_u64() % span.max(1)) as i64)
        }
        ParamKind::Bool => Value::Bool(rng.next_u64() % 2 == 0),
        ParamKind::Choice(words) => {
            Value::Text(words[(rng.next_u64() % words.len() as u64) as usize].clone())
        }
        ParamKind::List { min_len, max_len } => {
            let n = (*min_len).max(2) + (rng.next_u64() % 64) as usize;
            let n = n.min(*max_len);
            Value::List(
                (0..n)
                    .map(|_| match rng.next_u64() % 4 {
                        0 => 0.0,
                        1 => 1e6 * rng.next_f64(),
                        _ => rng.next_f64(),
                    })
                    .collect(),
            )
        }
    })
}

#[test]
fn every_phase_function_is_finite_and_non_negative_over_its_parameter_range() {
    let reg = Registry::builtin();
    let mut rng = SplitMix64::new(31337);
    let draws = if long() { 2000 } else { 150 };
    let mut created = 0;
    for name in reg.phases.names() {
        let info = reg.phases.find(name).unwrap().info.clone();
        for d in 0..draws {
            let mut params = Params::new();
            for spec in &info.params {
                if let Some(v) = draw(&spec.kind, &mut rng) {
                    params.insert(&spec.name, v);
                }
            }
            let p = match reg.phases.create(name, &params) {
                Ok(p) => p,
                Err(e) => {
                    assert!(!e.message.is_empty());
                    continue;
                }
            };
            created += 1;
            let what = format!("{name} {params:?} (draw {d})");
            for i in 0..=400 {
                let mu = -1.02 + 2.04 * i as f32 / 400.0;
                let v = p.eval(mu);
                assert!(v.is_finite() && v >= 0.0, "{what}: p({mu}) = {v}");
            }
            for i in 0..64 {
                let u = (i as f32 + rng.next_f32()) / 64.0;
                let u = u.min(1.0 - f32::EPSILON);
                let (mu, pdf) = p.sample_cos(u);
                assert!(
                    (-1.0..=1.0).contains(&mu) && pdf.is_finite() && pdf > 0.0,
                    "{what}: sample({u}) = {mu}, {pdf}"
                );
            }
            let g = p.mean_cosine();
            assert!(g.is_finite() && (-1.0..=1.0).contains(&g), "{what}: mean cosine {g}");
            assert!(p.forward().is_finite() && p.integral().is_finite() && p.integral() > 0.0, "{what}");
        }
    }
    assert!(created > draws, "too few phase functions were created ({created})");
}
