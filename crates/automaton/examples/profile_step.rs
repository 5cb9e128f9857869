//! Run N steps of the default forcing at a cube size (for profilers): `profile_step [n] [steps]`.
//! BG overrides the background extinction; NOFORCE runs the rules alone; WARM=m runs m untimed
//! steps first (the bench develops `full` states for 1500 steps). Steps run inside a rayon
//! pool (RAYON_NUM_THREADS threads), as `nimbus bench automaton` runs them.
fn main() -> nimbus_core::Result<()> {
    let pool = rayon::ThreadPoolBuilder::new()
        .build()
        .map_err(|e| nimbus_core::Error::new(format!("cannot start the threads: {e}")))?;
    pool.install(run)
}

fn run() -> nimbus_core::Result<()> {
    let a: Vec<usize> = std::env::args().skip(1).filter_map(|s| s.parse().ok()).collect();
    let n = a.first().copied().unwrap_or(256);
    let steps = a.get(1).copied().unwrap_or(100);
    let d = nimbus_core::Dims::new(n, n, n, 1.0)?;
    let mut au = nimbus_automaton::Automaton::new(&nimbus_automaton::RuleSpec::fan2014(), d, 7)?;
    au.forcing = nimbus_automaton::StepForcing::default_for(d);
    if std::env::var("NOFORCE").is_ok() {
        au.forcing = nimbus_automaton::StepForcing::none();
    }
    if let Ok(bg) = std::env::var("BG") {
        au.forcing.background_ext = bg.parse().unwrap_or(0.0);
    }
    let t = std::time::Instant::now();
    au.step()?;
    println!("first step (builds the fields) {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    let warm: usize = std::env::var("WARM").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
    for _ in 0..warm {
        au.step()?;
    }
    // Batches of 50 steps (ten supply periods): on a shared machine the fastest batch is the
    // closest to what an idle machine gives, the median to what this run got.
    let c0 = nimbus_automaton::bench::cpu_seconds();
    let t = std::time::Instant::now();
    let mut batches = Vec::new();
    let mut done = 0;
    while done < steps {
        let b = std::time::Instant::now();
        let m = 50.min(steps - done);
        for _ in 0..m {
            au.step()?;
        }
        batches.push(b.elapsed().as_secs_f64() * 1e3 / m as f64);
        done += m;
    }
    let cpu = match (c0, nimbus_automaton::bench::cpu_seconds()) {
        (Some(a), Some(b)) => (b - a) * 1e3 / steps.max(1) as f64,
        _ => f64::NAN,
    };
    batches.sort_by(f64::total_cmp);
    let (min, med) =
        (batches.first().copied().unwrap_or(0.0), batches.get(batches.len() / 2).copied().unwrap_or(0.0));
    println!(
        "{:.3} ms/step wall (batches of 50: min {min:.3}, median {med:.3}), {cpu:.3} ms/step cpu, coverage {:.4}",
        t.elapsed().as_secs_f64() * 1e3 / steps.max(1) as f64,
        au.state.coverage()
    );
    Ok(())
}
