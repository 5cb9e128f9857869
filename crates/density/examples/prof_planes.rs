//! Profiling helper on real automaton planes: `prof_planes PREFIX N REPS [KERNEL [THREADS [MODE]]]`
//! loads `PREFIX.old.u8` and `PREFIX.new.u8` (one byte per cell of an N³ grid, as written by
//! `DENSITY_DUMP=PREFIX` of the bench crate's `table2_render` example) and times, with 4³ bricks
//! as the scenes use, an incremental update old → new against a full rebuild of new. MODE
//! `update` or `rebuild` times only that (for `perf record`). Prints an FNV hash of the grid and
//! majorants, to compare builds bit for bit.
fn main() {
    use nimbus_density::*;
    let a: Vec<String> = std::env::args().collect();
    let prefix = a.get(1).expect("usage: prof_planes PREFIX N REPS [KERNEL [THREADS [MODE]]]");
    let n: usize = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(256);
    let reps: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(20);
    let name = a.get(4).map_or("gaussian", |s| s.as_str());
    let threads: usize = a.get(5).and_then(|s| s.parse().ok()).unwrap_or(1);
    let mode = a.get(6).map_or("both", |s| s.as_str());
    let d = nimbus_core::Dims::new(n, n, n, 1.0).unwrap();
    let load = |ext: &str| {
        let bytes = std::fs::read(format!("{prefix}.{ext}.u8")).expect("read planes");
        nimbus_core::BitGrid::from_bytes(d, &bytes).expect("planes")
    };
    let (old, new) = (load("old"), load("new"));
    let cat = nimbus_core::Catalog::new(nimbus_core::PluginKind::Kernel, kernel_entries());
    let k = cat.create(name, &nimbus_core::Params::new()).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut b = DensityBuilder::new(k, d, nimbus_core::Bbox::unit_cells(d), 4).unwrap();
        let (mut tu, mut tr) = (Vec::new(), Vec::new());
        let (mut cu, mut cr) = (Vec::new(), Vec::new());
        let cpu = || nimbus_core::cputime::process_cpu_seconds().unwrap_or(0.0) * 1e3;
        let (mut tiles, mut computed) = (0, 0);
        for _ in 0..reps {
            if mode != "rebuild" {
                b.rebuild(&Source::new(&old)).unwrap();
                let (t0, c0) = (std::time::Instant::now(), cpu());
                let st = b.update(&Source::new(&new)).unwrap();
                (tiles, computed) = (st.tiles, st.computed);
                tu.push(t0.elapsed().as_secs_f64() * 1e3);
                cu.push(cpu() - c0);
            }
            if mode != "update" {
                let (t0, c0) = (std::time::Instant::now(), cpu());
                let st = b.rebuild(&Source::new(&new)).unwrap();
                if mode == "rebuild" {
                    computed = st.computed;
                }
                tr.push(t0.elapsed().as_secs_f64() * 1e3);
                cr.push(cpu() - c0);
            }
        }
        let fnv = |h: u64, v: &f32| (h ^ v.to_bits() as u64).wrapping_mul(0x100000001b3);
        let hash = b.occupancy().max.iter().fold(b.grid().data.iter().fold(0xcbf29ce484222325, fnv), fnv);
        for (what, t, c) in [("update", &mut tu, &mut cu), ("rebuild", &mut tr, &mut cr)] {
            if t.is_empty() {
                continue;
            }
            t.sort_by(|a, b| a.total_cmp(b));
            c.sort_by(|a, b| a.total_cmp(b));
            println!(
                "{what:8} wall min {:.3} ms median {:.3} ms, cpu (all threads) min {:.3} median {:.3} ms",
                t[0],
                t[t.len() / 2],
                c[0],
                c[c.len() / 2]
            );
        }
        println!(
            "{name} {n}³, {tiles} dirty tiles ({computed} computed), occupied bricks {}, hash {hash:016x}",
            b.occupancy().occupied()
        );
    });
}
