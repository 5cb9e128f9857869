//! Profiling helper: `prof_blend N REPS [THREADS]`: `blend_into` of two blob steps (4³ bricks).
fn main() {
    use nimbus_density::*;
    let a: Vec<String> = std::env::args().collect();
    let n: usize = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(256);
    let reps: usize = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(30);
    let threads: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let d = nimbus_core::Dims::new(n, n, n, 4.0).unwrap();
    let ga = bench::cloud_field(d, 7);
    let mut gb = ga.clone();
    bench::perturb(&mut gb, (ga.count_ones() / 100) as usize, 11);
    let k = KernelSpec::boxed(1, Boundary::Zero).unwrap();
    let build = |g| {
        let mut b = DensityBuilder::new(k.clone(), d, nimbus_core::Bbox::unit_cells(d), 4).unwrap();
        b.rebuild(&Source::new(g)).unwrap();
        b
    };
    let (ba, bb) = (build(&ga), build(&gb));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut blender = Blender::new();
        let mut t = Vec::new();
        for r in 0..reps {
            let t0 = std::time::Instant::now();
            let alpha: f32 = std::env::var("ALPHA")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(if r % 2 == 0 { 0.37 } else { 0.5 });
            blender.blend(ba.grid(), bb.grid(), ba.occupancy(), bb.occupancy(), alpha).unwrap();
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        t.sort_by(|a, b| a.total_cmp(b));
        println!("min {:.3} ms median {:.3} ms", t[0], t[t.len() / 2]);
    });
}
