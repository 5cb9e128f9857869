//! Phase-function plug-ins (paper §3.2–3.3): `isotropic`, `rayleigh` (eq. 9),
//! `henyey-greenstein` (eq. 10), `cornette-shanks` (eq. 11), `fan2014` (eq. 12, raw or
//! normalised), `double-hg` and `tabulated`.
//!
//! One convention: ∫ p dΩ = 1 (the paper's (9) and (11) integrate to 4π and are divided by it);
//! only `fan2014 form=raw` departs, and reports its factor through `PhaseFunction::integral`.
//! Asymmetries are limited to |g| ≤ 0.999: beyond that the HG forward peak, (1 − g)²/(2g)
//! wide in cos θ, is narrower than the f32 spacing of cos θ near 1 (6e-8).

pub mod analytic;
pub mod bench;
pub mod fan2014;
pub mod tabulated;
pub mod warp;

#[cfg(test)]
mod tests;

pub use analytic::{CornetteShanks, DoubleHg, HenyeyGreenstein, Isotropic, Rayleigh};
pub use bench::{phase_bench_rows, phase_bench_table, run_phase_bench, PhaseBenchRow};
pub use fan2014::Fan2014;
pub use tabulated::Tabulated;

use nimbus_core::{Entry, ParamKind, ParamSpec, PluginInfo, PluginKind, Value};
use nimbus_illumination::PhaseFunction;
use std::sync::Arc;

/// Largest |g| accepted (see the crate docs).
pub const G_MAX: f64 = 0.999;

fn g_param(name: &str, default: f64, doc: &str) -> ParamSpec {
    ParamSpec::float(name, default, ParamKind::float(-G_MAX, G_MAX), doc)
}

fn info(name: &str, doc: &str, params: Vec<ParamSpec>) -> PluginInfo {
    PluginInfo { kind: PluginKind::Phase, name: name.into(), doc: doc.into(), params }
}

/// The registry entries of every phase function, in listing order.
pub fn entries() -> Vec<Entry<Arc<dyn PhaseFunction>>> {
    vec![
        Entry::new(info("isotropic", "uniform over the sphere, 1/(4π)", vec![]), |_| {
            Ok(Arc::new(Isotropic) as _)
        }),
        Entry::new(
            info("rayleigh", "Rayleigh, eq. 9 normalised: 3/(16π)(1 + cos²θ); exact sampling", vec![]),
            |_| Ok(Arc::new(Rayleigh) as _),
        ),
        Entry::new(
            info(
                "henyey-greenstein",
                "Henyey-Greenstein, eq. 10; exact sampling",
                vec![g_param("g", 0.5, "asymmetry (mean cosine); > 0 scatters forward")],
            ),
            |r| Ok(Arc::new(HenyeyGreenstein { g: r.f32("g") }) as _),
        ),
        Entry::new(
            info(
                "cornette-shanks",
                "Cornette-Shanks, eq. 11 normalised; sampled from an HG-warped table",
                vec![g_param("g", 0.5, "asymmetry parameter of the HG factor; > 0 forward")],
            ),
            |r| Ok(Arc::new(CornetteShanks::new(r.f32("g"))) as _),
        ),
        Entry::new(
            info(
                "fan2014",
                "the paper's improved function, eq. 12 (negative backward for |g| > 0.477)",
                vec![
                    g_param("g", 0.3, "asymmetry parameter; the paper uses about 0.3"),
                    ParamSpec::choice(
                        "form",
                        "normalised",
                        &["normalised", "raw"],
                        "normalised: divided by its integral; raw: the paper's scale P/(4π), integral ≠ 1",
                    ),
                    ParamSpec::choice(
                        "negative",
                        "refuse",
                        &["refuse", "clamp"],
                        "refuse a g where eq. 12 goes negative, or clamp it to 0 there",
                    ),
                ],
            ),
            |r| {
                let f =
                    Fan2014::new(r.f32("g"), r.text("form") == "normalised", r.text("negative") == "clamp")?;
                Ok(Arc::new(f) as _)
            },
        ),
        Entry::new(
            info(
                "double-hg",
                "two HG lobes, weight·HG(g1) + (1 − weight)·HG(g2); exact sampling",
                vec![
                    g_param("g1", 0.8, "asymmetry of the first (forward) lobe"),
                    g_param("g2", -0.3, "asymmetry of the second (backward) lobe"),
                    ParamSpec::float("weight", 0.8, ParamKind::float(0.0, 1.0), "weight of the first lobe"),
                ],
            ),
            |r| Ok(Arc::new(DoubleHg { g1: r.f32("g1"), g2: r.f32("g2"), w: r.f32("weight") }) as _),
        ),
        Entry::new(
            info(
                "tabulated",
                "values at equally spaced cos θ from -1 to 1, linear between, normalised; exact sampling",
                vec![ParamSpec::new(
                    "values",
                    ParamKind::List { min_len: 2, max_len: 65536 },
                    Value::List(vec![1.0, 1.0]),
                    "non-negative values at cos θ = -1 … 1 (any scale; normalised to ∫ p dΩ = 1); a script array holds at most 16384 (phase_fn tabulates a function instead)",
                )],
            ),
            |r| {
                let v: Vec<f32> = r.list("values").iter().map(|&x| x as f32).collect();
                Ok(Arc::new(Tabulated::new(v)?) as _)
            },
        ),
    ]
}
