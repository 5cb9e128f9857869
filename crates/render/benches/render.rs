//! `cargo bench -p nimbus-render`: the render benchmark table. `NIMBUS_BENCH_SIZES=64,128`
//! restricts the grid sizes.
fn main() {
    let sizes: Vec<usize> = std::env::var("NIMBUS_BENCH_SIZES")
        .ok()
        .map(|s| s.split(',').filter_map(|t| t.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![64, 128, 256]);
    let kind = nimbus_render::bench::SceneKind::Single;
    match nimbus_render::bench::bench_table(&sizes, 5)
        .and_then(|t| Ok(t + &nimbus_render::bench::primitive_table(kind, 128, 5)?))
    {
        Ok(t) => print!("{t}"),
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    }
}
