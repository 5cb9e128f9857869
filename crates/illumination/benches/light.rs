//! `cargo bench -p nimbus-illumination --bench light [-- SIZE...]`: the light-pass benchmark.

fn main() -> nimbus_core::Result<()> {
    let sizes: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    if sizes.is_empty() {
        nimbus_illumination::light::run_bench()
    } else {
        nimbus_illumination::light::bench::run_bench_sizes(&sizes, &[1, 2])
    }
}
