//! The engines' own benchmarks, run under the shared harness: each engine prints its table (with
//! its targets) below the machine header; `--quick` and `--full` pick the sizes.

use crate::{BenchOptions, Report};
use nimbus_core::{Params, Result, Value};

fn threads(opts: &BenchOptions) -> Vec<usize> {
    match opts.threads {
        Some(n) => vec![n],
        None => {
            let n = rayon::current_num_threads();
            if n > 1 {
                vec![1, n]
            } else {
                vec![1]
            }
        }
    }
}

/// `nimbus bench automaton`: cells/s and ms per step, packed vs the byte-per-cell reference.
pub fn automaton(opts: &BenchOptions) -> Result<()> {
    let _ = Report::start("automaton", &opts.command);
    let sizes = if opts.full {
        vec![64, 128, 256, 512]
    } else if opts.quick {
        vec![64, 128, 256]
    } else {
        vec![64, 128, 256, 512]
    };
    let o = nimbus_automaton::bench::BenchOptions {
        sizes,
        threads: threads(opts),
        batch_seconds: if opts.quick { 0.05 } else { 0.1 },
        ..Default::default()
    };
    nimbus_automaton::bench::run_bench(&o, &mut std::io::stdout())
}

/// `nimbus bench density`: full and incremental rebuilds at 128³ and 256³.
pub fn density(opts: &BenchOptions) -> Result<()> {
    let _ = Report::start("density", &opts.command);
    let kernel = nimbus_density::KernelSpec::boxed(1, nimbus_density::Boundary::Zero)?;
    let reps = if opts.quick {
        5
    } else if opts.full {
        31
    } else {
        11
    };
    nimbus_density::bench::run_bench(&[128, 256], &threads(opts), &kernel, 8, reps)
}

/// `nimbus bench phase`: the paper's Table 1.
pub fn phase(opts: &BenchOptions) -> Result<()> {
    let _ = Report::start("phase", &opts.command);
    let reps = if opts.quick { 5 } else { 9 };
    // The paper's g = 0.3 and a cloud-like g = 0.8 (eq. 12 then runs at its largest valid g).
    // A failing table is reported and the others still run.
    let mut first_err = None;
    for g in [0.3, 0.8] {
        match nimbus_phase::bench::phase_bench_table(g, 1 << 16, reps) {
            Ok(t) => println!("{t}"),
            Err(e) => {
                println!("phase table at g = {g} failed: {e}\n");
                first_err.get_or_insert(e);
            }
        }
    }
    first_err.map_or(Ok(()), Err)
}

/// `nimbus bench render`: per-frame render time of every renderer and preset at 512×512
/// (error against the converged march), then each one against the path tracer.
pub fn render(opts: &BenchOptions) -> Result<()> {
    let mut report = Report::start("render", &opts.command);
    if opts.quick {
        nimbus_render::bench::run_bench_quick()?;
    } else {
        nimbus_render::bench::run_bench()?;
    }
    println!();
    report.add(crate::render_truth::table(opts)?);
    for p in report.write(&opts.out)? {
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// `nimbus bench light`: the light pass per update of every light model at 128³ and 256³.
pub fn light(opts: &BenchOptions) -> Result<()> {
    let _ = Report::start("light", &opts.command);
    let sizes: &[usize] = if opts.quick { &[128] } else { &[128, 256] };
    nimbus_illumination::light::bench::run_bench_sizes(sizes, &threads(opts))
}

/// `nimbus bench path`: path-tracer throughput (single-scattering and full modes), with the
/// Mitsuba check's phase function (HG, g = 0.5).
pub fn path(opts: &BenchOptions) -> Result<()> {
    let _ = Report::start("path", &opts.command);
    let reg = nimbus_registry::Registry::builtin();
    let phase = reg.phases.create("henyey-greenstein", &Params::new().with("g", Value::Float(0.5)))?;
    nimbus_illumination::path::bench::run_path_bench(phase)
}
