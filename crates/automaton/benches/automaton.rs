//! `cargo bench -p nimbus-automaton`: the automaton speed table (see `nimbus_automaton::bench`).
//! NIMBUS_BENCH_SIZES=64,128,256 limits the cube sizes.

fn main() {
    let mut o = nimbus_automaton::bench::BenchOptions::default();
    if let Ok(s) = std::env::var("NIMBUS_BENCH_SIZES") {
        o.sizes = s.split(',').filter_map(|x| x.trim().parse().ok()).collect();
    }
    if let Err(e) = nimbus_automaton::bench::run_bench(&o, &mut std::io::stdout()) {
        eprintln!("{e}");
        std::process::exit(1);
    }
}
