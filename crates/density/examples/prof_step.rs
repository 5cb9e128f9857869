//! Incremental updates: `prof_step N REPS [THREADS]` times `update` after the bench's
//! "step" (0.1 % of the blob field's cloud cells flipped near cloud surfaces).
fn main() {
    use nimbus_density::*;
    let a: Vec<String> = std::env::args().collect();
    let n: usize = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(256);
    let reps: usize = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(50);
    let threads: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let d = nimbus_core::Dims::new(n, n, n, 4.0).unwrap();
    let base = bench::cloud_field(d, 7);
    let mut next = base.clone();
    bench::perturb(&mut next, (base.count_ones() as f64 * 0.001) as usize, 2000);
    let k = KernelSpec::boxed(1, Boundary::Zero).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut b = DensityBuilder::new(k, d, nimbus_core::Bbox::unit_cells(d), 8).unwrap();
        let mut t = Vec::new();
        let mut tiles = 0;
        for _ in 0..reps {
            b.rebuild(&Source::new(&base)).unwrap();
            let t0 = std::time::Instant::now();
            tiles = b.update(&Source::new(&next)).unwrap().tiles;
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        t.sort_by(|a, b| a.total_cmp(b));
        println!("update min {:.3} ms median {:.3} ms, {tiles} dirty tiles", t[0], t[t.len() / 2]);
    });
}
