//! `cargo bench -p nimbus-output`: the output stages at 512×512 (see `nimbus_output::run_bench`).

fn main() {
    if let Err(e) = nimbus_output::run_bench() {
        eprintln!("{e}");
        std::process::exit(1);
    }
}
