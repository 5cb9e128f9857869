//! Profiling helper: `prof_density N dense|cloud REPS [KERNEL [THREADS [BRICK]]]` (kernel from the catalog).
fn main() {
    use nimbus_density::*;
    let a: Vec<String> = std::env::args().collect();
    let n: usize = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(256);
    let dense = a.get(2).is_some_and(|s| s == "dense");
    let reps: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(30);
    let d = nimbus_core::Dims::new(n, n, n, 4.0).unwrap();
    let g = if dense {
        let mut g = nimbus_core::BitGrid::zeros(d);
        for (i, w) in g.words_mut().iter_mut().enumerate() {
            *w = nimbus_core::rng::hash4(1, i as u64, 0, 0);
        }
        g.clear_padding();
        g
    } else {
        bench::cloud_field(d, 7)
    };
    let name = a.get(4).map_or("box3", |s| s.as_str());
    let cat = nimbus_core::Catalog::new(nimbus_core::PluginKind::Kernel, kernel_entries());
    let k = cat.create(name, &nimbus_core::Params::new()).unwrap();
    let threads: usize = a.get(5).and_then(|s| s.parse().ok()).unwrap_or(1);
    let brick: usize = a.get(6).and_then(|s| s.parse().ok()).unwrap_or(4);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut b = DensityBuilder::new(k, d, nimbus_core::Bbox::unit_cells(d), brick).unwrap();
        let mut t = Vec::new();
        for _ in 0..reps {
            let t0 = std::time::Instant::now();
            b.rebuild(&Source::new(&g)).unwrap();
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        t.sort_by(|a, b| a.total_cmp(b));
        println!("min {:.3} ms median {:.3} ms, occupied {}", t[0], t[t.len() / 2], b.occupancy().occupied());
    });
}
