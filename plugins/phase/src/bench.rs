//! Table 1 of the paper, honestly: time per evaluation of each phase function, one call at a
//! time and in a vectorisable loop over an array of cosines, beside its RMS difference from
//! Cornette-Shanks and from Henyey-Greenstein at the same g (all normalised, 1/sr).
//!
//! The paper's speed gap comes from `pow(x, 1.5)`; the `HG (powf 1.5)` row shows that cost,
//! the other rows use x·√x.

use crate::analytic::{CornetteShanks, HenyeyGreenstein, Rayleigh};
use crate::{Fan2014, Tabulated};
use nimbus_core::Result;
use nimbus_illumination::PhaseFunction;
use std::fmt::Write as _;
use std::hint::black_box;
use std::time::Instant;

/// HG as the paper computes it, with pow(x, 1.5).
#[derive(Debug, Clone, Copy)]
struct HgPowf {
    g: f32,
}

impl PhaseFunction for HgPowf {
    fn name(&self) -> &str {
        "hg-powf"
    }
    #[inline]
    fn eval(&self, mu: f32) -> f32 {
        let g = self.g;
        (1.0 - g * g) / (4.0 * std::f32::consts::PI * (1.0 + g * g - 2.0 * g * mu).powf(1.5))
    }
    fn sample_cos(&self, u: f32) -> (f32, f32) {
        HenyeyGreenstein { g: self.g }.sample_cos(u)
    }
    fn mean_cosine(&self) -> f32 {
        self.g
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median ns per evaluation, scalar (one opaque call per cosine) and vectorisable.
fn time<P: PhaseFunction>(p: &P, mu: &[f32], reps: usize) -> (f64, f64) {
    let mut out = vec![0.0f32; mu.len()];
    let n = mu.len() as f64;
    let mut scalar = Vec::new();
    let mut vector = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        let mut acc = 0.0f32;
        for &m in mu {
            acc += p.eval(black_box(m));
        }
        black_box(acc);
        scalar.push(t.elapsed().as_secs_f64() * 1e9 / n);
        let t = Instant::now();
        p.eval_many(black_box(mu), &mut out);
        black_box(&out);
        vector.push(t.elapsed().as_secs_f64() * 1e9 / n);
    }
    (median(scalar), median(vector))
}

fn rms_vs(p: &dyn PhaseFunction, r: &dyn PhaseFunction) -> (f64, f64) {
    let n = 4096;
    let (mut e2, mut r2) = (0.0f64, 0.0f64);
    for i in 0..n {
        let mu = -1.0 + 2.0 * (i as f32 + 0.5) / n as f32;
        let d = (p.eval(mu) - r.eval(mu)) as f64;
        e2 += d * d;
        r2 += (r.eval(mu) as f64).powi(2);
    }
    ((e2 / n as f64).sqrt(), (e2 / r2).sqrt() * 100.0)
}

/// One row of Table 1.
#[derive(Debug, Clone, PartialEq)]
pub struct PhaseBenchRow {
    pub name: String,
    /// Median ns per evaluation, one opaque call at a time.
    pub scalar_ns: f64,
    /// Median ns per evaluation in a vectorisable loop over an array.
    pub vector_ns: f64,
    /// RMS difference from Cornette-Shanks at the same g (1/sr), and relative to CS's own RMS (%).
    pub rms_vs_cs: f64,
    pub pct_vs_cs: f64,
    /// The same against Henyey-Greenstein.
    pub rms_vs_hg: f64,
    pub pct_vs_hg: f64,
}

/// Table 1 rows for asymmetry `g` over `n` cosines, `reps` repetitions (median reported).
pub fn phase_bench_rows(g: f32, n: usize, reps: usize) -> Result<Vec<PhaseBenchRow>> {
    let n = n.max(1);
    let reps = reps.max(1);
    let mu: Vec<f32> = (0..n).map(|i| -1.0 + 2.0 * ((i * 7919) % n) as f32 / n as f32).collect();
    let cs = CornetteShanks::new(g);
    let hgf = HenyeyGreenstein { g };
    // Beyond |g| = 0.477 eq. 12 goes negative: bench its clamped form there.
    let clamp = g.abs() > crate::fan2014::NEGATIVE_ABOVE;
    let fan_n = Fan2014::new(g, true, clamp)?;
    let fan_r = Fan2014::new(g, false, clamp)?;
    let fan_label = if clamp { " clamped" } else { "" };
    let lut = Tabulated::new((0..256).map(|i| cs.eval(-1.0 + 2.0 * i as f32 / 255.0)).collect())?;
    let powf = HgPowf { g };
    let timed: Vec<(String, (f64, f64), &dyn PhaseFunction)> = vec![
        (format!("henyey-greenstein g={g}"), time(&hgf, &mu, reps), &hgf),
        (format!("HG (powf 1.5) g={g}"), time(&powf, &mu, reps), &powf),
        (format!("cornette-shanks g={g}"), time(&cs, &mu, reps), &cs),
        (format!("fan2014 normalised{fan_label} g={g}"), time(&fan_n, &mu, reps), &fan_n),
        (format!("fan2014 raw{fan_label} g={g}"), time(&fan_r, &mu, reps), &fan_r),
        ("rayleigh".into(), time(&Rayleigh, &mu, reps), &Rayleigh),
        ("tabulated 256 (CS)".into(), time(&lut, &mu, reps), &lut),
    ];
    Ok(timed
        .into_iter()
        .map(|(name, (scalar_ns, vector_ns), p)| {
            let (rms_vs_cs, pct_vs_cs) = rms_vs(p, &cs);
            let (rms_vs_hg, pct_vs_hg) = rms_vs(p, &hgf);
            PhaseBenchRow { name, scalar_ns, vector_ns, rms_vs_cs, pct_vs_cs, rms_vs_hg, pct_vs_hg }
        })
        .collect())
}

/// The table for asymmetry `g` as text.
pub fn phase_bench_table(g: f32, n: usize, reps: usize) -> Result<String> {
    let rows = phase_bench_rows(g, n, reps)?;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "phase functions: ns per evaluation (median of {reps} runs over {n} cosines) and RMS error"
    );
    let _ = writeln!(
        s,
        "{:<34} {:>9} {:>9} {:>12} {:>8} {:>12} {:>8}",
        "function", "scalar", "vector", "rms vs CS", "% CS", "rms vs HG", "% HG"
    );
    for r in &rows {
        let _ = writeln!(
            s,
            "{:<34} {:>9.2} {:>9.3} {:>12.5} {:>7.1}% {:>12.5} {:>7.1}%",
            r.name, r.scalar_ns, r.vector_ns, r.rms_vs_cs, r.pct_vs_cs, r.rms_vs_hg, r.pct_vs_hg
        );
    }
    let raw = Fan2014::new(g, false, g.abs() > crate::fan2014::NEGATIVE_ABOVE)?;
    let _ = writeln!(
        s,
        "(rms in 1/sr over cos θ uniform in [-1, 1]; % relative to the reference's own rms; fan2014 raw integrates to {:.3})",
        raw.integral()
    );
    Ok(s)
}

/// `nimbus bench phase`: Table 1 at the paper's g = 0.3 and at a cloud-like g = 0.8.
pub fn run_phase_bench() -> Result<()> {
    for g in [0.3, 0.8] {
        println!("{}", phase_bench_table(g, 1 << 16, 9)?);
    }
    Ok(())
}
