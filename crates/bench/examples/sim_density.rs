//! Profiling driver for the density stage of `nimbus bench scenes` (Table 2): grows the
//! simulated scene of one kind at N³ as the benchmark does, then times STEPS automaton steps
//! and the incremental density updates between them, printing what each update recomputed:
//! `cargo run --release -p nimbus-bench --example sim_density -- N STEPS [single|common|large]`.
use nimbus_bench::procedural::SceneKind;
use nimbus_core::{Dims, Params};
use std::time::Instant;

fn main() -> nimbus_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(256);
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(8);
    let kind = match args.get(3).map(|s| s.as_str()) {
        Some("common") => SceneKind::Common,
        Some("large") => SceneKind::Large,
        _ => SceneKind::Single,
    };
    let dims = Dims::new(n, n, n, 1.0)?;
    let plugins = nimbus_registry::Registry::builtin();
    let kernel = plugins.kernels.create(nimbus_bench::sim::KERNEL, &Params::new())?;
    let mut sim = nimbus_bench::sim::SimScene::new(kind, dims, 1, &kernel, 100)?;
    for _ in 0..steps {
        let t = Instant::now();
        sim.step()?;
        let ts = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let stats = sim.update_density()?;
        let td = t.elapsed().as_secs_f64() * 1e3;
        println!("step {ts:7.3} ms  density {td:7.3} ms  {stats:?}  cover {:.2} %", 100.0 * sim.coverage());
    }
    // Incremental update over two steps against a full rebuild of the same state.
    let old = sim.automaton.state.cld.clone();
    sim.step()?;
    sim.step()?;
    let new = sim.automaton.state.cld.clone();
    {
        let bbox = nimbus_bench::procedural::bench_bbox(dims);
        let mut b = nimbus_density::DensityBuilder::new(kernel.clone(), dims, bbox, 4)?;
        let (mut tu, mut tr) = (Vec::new(), Vec::new());
        for _ in 0..5 {
            b.rebuild(&nimbus_density::Source::new(&old))?;
            let s = Instant::now();
            let st = b.update(&nimbus_density::Source::new(&new))?;
            tu.push(s.elapsed().as_secs_f64() * 1e3);
            let s = Instant::now();
            let sr = b.rebuild(&nimbus_density::Source::new(&new))?;
            tr.push(s.elapsed().as_secs_f64() * 1e3);
            println!("  update {st:?} {:.3} ms, rebuild {sr:?} {:.3} ms", tu[tu.len() - 1], tr[tr.len() - 1]);
        }
    }
    // The same state rebuilt in full, with the scene's kernel and with box3, for comparison.
    let bbox = nimbus_bench::procedural::bench_bbox(dims);
    let src = nimbus_density::Source::new(&sim.automaton.state.cld);
    for (name, portable) in
        [(nimbus_bench::sim::KERNEL, false), (nimbus_bench::sim::KERNEL, true), ("box3", false)]
    {
        nimbus_density::smooth::force_portable(portable);
        let k = plugins.kernels.create(name, &Params::new())?;
        let mut b = nimbus_density::DensityBuilder::new(k, dims, bbox, 4)?;
        b.rebuild(&src)?;
        let mut t = Vec::new();
        for _ in 0..7 {
            let s = Instant::now();
            b.rebuild(&src)?;
            t.push(s.elapsed().as_secs_f64() * 1e3);
        }
        t.sort_by(f64::total_cmp);
        let build = if portable { "portable" } else { "best SIMD" };
        println!("full rebuild, {name} ({build}): median {:.3} ms, min {:.3} ms", t[3], t[0]);
    }
    Ok(())
}
