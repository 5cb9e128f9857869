//! Stress: temporal blending at exactly α = 0 and α = 1 reproduces the two steps bit for bit
//! (densities and occupancy majorants), at sampled grid sizes 1..130 per axis; in between it
//! stays within the inputs; and blend weights keep their precision at scene times up to 10⁵ s.

use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Dims};
use nimbus_density::{blend, tent_weights, DensityGrid, Occupancy};

fn long() -> bool {
    std::env::var("NIMBUS_STRESS_LONG").is_ok_and(|v| v == "1")
}

fn axis(rng: &mut SplitMix64) -> usize {
    const EDGES: [usize; 8] = [1, 2, 7, 63, 64, 65, 129, 130];
    if rng.next_f32() < 0.5 {
        EDGES[(rng.next_u64() % EDGES.len() as u64) as usize]
    } else {
        1 + (rng.next_u64() % 130) as usize
    }
}

fn grid(rng: &mut SplitMix64, dims: Dims) -> DensityGrid {
    let data = (0..dims.cells())
        .map(|_| match rng.next_u64() % 5 {
            0 | 1 => 0.0,
            2 => 1.0,
            3 => f32::MIN_POSITIVE * rng.next_f32(), // denormals
            _ => rng.next_f32(),
        })
        .collect();
    DensityGrid::from_data(dims, Bbox::unit_cells(dims), data).unwrap()
}

#[test]
fn blend_endpoints_are_exact_and_interior_is_bounded() {
    let mut rng = SplitMix64::new(2024);
    let cases = if long() { 120 } else { 16 };
    for case in 0..cases {
        // Keep the volume small enough for CI: at most one axis near 130.
        let dims = Dims::new(axis(&mut rng), axis(&mut rng), axis(&mut rng).min(24), 4.0).unwrap();
        let (a, b) = (grid(&mut rng, dims), grid(&mut rng, dims));
        let brick = [1, 2, 4, 8][case % 4];
        let (oa, ob) = (Occupancy::build(&a, brick), Occupancy::build(&b, brick));
        assert_eq!(blend(&a, &b, 0.0).unwrap().data, a.data, "{dims}: α = 0");
        assert_eq!(blend(&a, &b, 1.0).unwrap().data, b.data, "{dims}: α = 1");
        assert_eq!(Occupancy::blend(&oa, &ob, 0.0).unwrap(), oa);
        assert_eq!(Occupancy::blend(&oa, &ob, 1.0).unwrap(), ob);
        let alpha = rng.next_f32();
        let m = blend(&a, &b, alpha).unwrap();
        let om = Occupancy::blend(&oa, &ob, alpha).unwrap();
        for k in 0..dims.nz {
            for j in 0..dims.ny {
                for i in 0..dims.nx {
                    let (x, y, v) = (a.at(i, j, k), b.at(i, j, k), m.at(i, j, k));
                    assert!(v.is_finite() && x.min(y) <= v && v <= x.max(y), "{dims} ({i},{j},{k})");
                    assert!(v <= om.cell_majorant(i, j, k), "{dims}: majorant below the blend");
                }
            }
        }
    }
}

/// At 12 steps/s, 10⁵ s of scene time is step 1.2·10⁶: the fraction between two steps must still
/// resolve a 1/24 s frame (α = 0.5 exactly at mid-step, weights summing to 1).
#[test]
fn blend_weights_keep_precision_at_long_scene_times() {
    let rate = 12.0f64;
    let fps = 24.0f64;
    let last_frame = (1e5 * fps) as u64;
    let frames: Vec<u64> = if long() {
        (0..=last_frame).step_by(997).collect()
    } else {
        vec![0, 1, 2399, last_frame - 1, last_frame]
    };
    for f in frames {
        let t = f as f64 / fps * rate; // in steps
        let n = t.floor() as i64;
        let w = tent_weights(t, n, 2, 1.0).unwrap();
        let alpha = t - n as f64;
        assert!(
            (w[0] as f64 - (1.0 - alpha)).abs() < 1e-6 && (w[1] as f64 - alpha).abs() < 1e-6,
            "frame {f}: {w:?}"
        );
        assert!(((w[0] + w[1]) - 1.0).abs() < 1e-6);
        // Odd frames sit exactly half-way between two steps.
        if f % 2 == 1 {
            assert_eq!(w, vec![0.5, 0.5], "frame {f}");
        }
    }
}
