//! `cargo bench -p nimbus-density`: the density benchmark (see `nimbus_density::bench`).

fn main() {
    let kernel = nimbus_density::KernelSpec::boxed(1, nimbus_density::Boundary::Zero).expect("box3");
    if let Err(e) = nimbus_density::bench::run_bench(&[128, 256], &[1, 2], &kernel, 4, 7) {
        eprintln!("{e}");
        std::process::exit(1);
    }
}
