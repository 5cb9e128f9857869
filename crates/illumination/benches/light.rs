//! `cargo bench -p nimbus-illumination --bench light [-- SIZE... [FILTER]]`: the light-pass
//! benchmark, for the configurations whose label contains FILTER (e.g. `mfs`).

fn main() -> nimbus_core::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let sizes: Vec<usize> = args.iter().filter_map(|a| a.parse().ok()).collect();
    let filter = args.iter().find(|a| a.parse::<usize>().is_err()).map(String::as_str);
    if sizes.is_empty() && filter.is_none() {
        nimbus_illumination::light::run_bench()
    } else {
        let sizes = if sizes.is_empty() { vec![128, 256] } else { sizes };
        nimbus_illumination::light::bench::run_bench_filtered(&sizes, &[1, 2], filter)
    }
}
