//! Shared helpers of the automaton tests: random states and sizes from a counter-based rng.
#![allow(dead_code)]

use nimbus_automaton::reference::RefState;
use nimbus_automaton::State;
use nimbus_core::rng::SplitMix64;
use nimbus_core::Dims;

pub fn dims(nx: usize, ny: usize, nz: usize) -> Dims {
    Dims::new(nx, ny, nz, 1.0).unwrap()
}

/// A random state: each variable with its own density, countdowns only on dying cells.
pub fn random_state(d: Dims, t_ext: u32, rng: &mut SplitMix64) -> State {
    let n = d.cells();
    let dens: Vec<f64> = (0..4).map(|_| rng.next_f64()).collect();
    let mut bits = |p: f64| -> Vec<u8> { (0..n).map(|_| (rng.next_f64() < p) as u8).collect() };
    let mut hum = bits(dens[0]);
    let mut act = bits(dens[1]);
    let mut cld = bits(dens[2]);
    let mut ext = bits(dens[3] * 0.5);
    // Often some layers of a variable hold no 1 at all (as act and ext in a developed scene):
    // the kernel drops stencil terms over such layers.
    let layer = d.nx * d.ny;
    for v in [&mut hum, &mut act, &mut cld, &mut ext] {
        if rng.next_u64().is_multiple_of(3) {
            for l in v.chunks_mut(layer) {
                if rng.next_u64().is_multiple_of(2) {
                    l.fill(0);
                }
            }
        }
    }
    let timer = (0..n)
        .map(|c| {
            if t_ext > 1 && cld[c] == 1 && ext[c] == 0 && rng.next_f64() < 0.4 {
                (rng.next_u64() % t_ext as u64) as u32
            } else {
                0
            }
        })
        .collect();
    RefState { dims: d, step: rng.next_u64() % 1000, hum, act, cld, ext, timer, t_ext }.to_state()
}

/// Sizes covering word edges (1, 63, 64, 65, 127, 128, 130) on each axis, kept small in volume.
pub fn sample_sizes(rng: &mut SplitMix64, random: usize) -> Vec<Dims> {
    let mut v = vec![
        dims(1, 1, 1),
        dims(1, 4, 3),
        dims(2, 1, 5),
        dims(63, 3, 2),
        dims(64, 2, 3),
        dims(65, 3, 3),
        dims(127, 2, 2),
        dims(128, 3, 2),
        dims(130, 2, 3),
        dims(3, 130, 2),
        dims(2, 3, 130),
        dims(70, 9, 7),
    ];
    for _ in 0..random {
        let mut a = [0usize; 3];
        for x in a.iter_mut() {
            *x = 1 + (rng.next_u64() % 130) as usize;
        }
        // Keep the volume small: shrink the largest axes until under 12k cells.
        while a[0] * a[1] * a[2] > 12_000 {
            let m = (0..3).max_by_key(|&i| a[i]).unwrap();
            a[m] = (a[m] / 3).max(1);
        }
        v.push(dims(a[0], a[1], a[2]));
    }
    v
}

pub fn pool(t: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap()
}
