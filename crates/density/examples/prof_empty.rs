//! Fixed costs: `prof_empty N THREADS REPS` times rebuilds of an all-clear grid.
fn main() {
    use nimbus_density::*;
    let a: Vec<String> = std::env::args().collect();
    let n: usize = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(128);
    let threads: usize = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let reps: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let d = nimbus_core::Dims::new(n, n, n, 4.0).unwrap();
    let empty = nimbus_core::BitGrid::zeros(d);
    let k = KernelSpec::boxed(1, Boundary::Zero).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut b = DensityBuilder::new(k, d, nimbus_core::Bbox::unit_cells(d), 8).unwrap();
        let mut t = Vec::new();
        for _ in 0..reps {
            let t0 = std::time::Instant::now();
            b.rebuild(&Source::new(&empty)).unwrap();
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        t.sort_by(|a, b| a.total_cmp(b));
        println!("empty rebuild min {:.4} ms median {:.4} ms", t[0], t[t.len() / 2]);
    });
}
