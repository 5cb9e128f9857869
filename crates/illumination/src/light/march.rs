//! Exact optical depth of the trilinear density along a ray.
//!
//! Between two crossings of integer cell coordinates (the planes of cell centres, where the
//! interpolation changes cell) the clamped trilinear field restricted to a line is a product of
//! three linear functions of the distance — a cubic — so Simpson's rule on each such piece is
//! exact up to rounding. Pieces whose occupancy brick is empty are skipped a brick at a time
//! (the brick majorant bounds every trilinear sample in the brick, so zero means zero).

use glam::Vec3;
use nimbus_density::{DensityGrid, Occupancy};

/// ∫ density ds from `start` (continuous cell coordinates, inside the box) along `dir`
/// (world direction, need not be normalised: the length is measured in world units of
/// `dir.normalize()`) until the ray leaves the box. Multiply by σ_t for optical depth.
pub fn density_integral(grid: &DensityGrid, occ: &Occupancy, start: Vec3, dir: Vec3) -> f64 {
    let dims = grid.dims;
    let n = [dims.nx as f64, dims.ny as f64, dims.nz as f64];
    let h = grid.bbox.cell_size(dims);
    let dir = dir.normalize();
    // Cell coordinates per unit world distance.
    let vel = [(dir.x / h.x) as f64, (dir.y / h.y) as f64, (dir.z / h.z) as f64];
    let c0 = [start.x as f64, start.y as f64, start.z as f64];
    let at = |t: f64| -> [f64; 3] { [c0[0] + t * vel[0], c0[1] + t * vel[1], c0[2] + t * vel[2]] };
    let sample = |t: f64| -> f64 {
        let c = at(t);
        grid.sample_cell_coords(Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32)) as f64
    };

    // Exit through the box faces at −0.5 and n − 0.5.
    let mut t_exit = f64::INFINITY;
    for a in 0..3 {
        if vel[a] > 0.0 {
            t_exit = t_exit.min((n[a] - 0.5 - c0[a]) / vel[a]);
        } else if vel[a] < 0.0 {
            t_exit = t_exit.min((-0.5 - c0[a]) / vel[a]);
        }
    }
    if t_exit.is_nan() || t_exit <= 0.0 {
        return 0.0;
    }

    // Next integer crossing per axis, strictly ahead of position `c`.
    let next_cross = |c: &[f64; 3], a: usize| -> f64 {
        if vel[a] > 0.0 {
            (c[a].floor() + 1.0 - c0[a]) / vel[a]
        } else if vel[a] < 0.0 {
            (c[a].ceil() - 1.0 - c0[a]) / vel[a]
        } else {
            f64::INFINITY
        }
    };
    let b = occ.brick as f64;
    let brick_of = |c: &[f64; 3]| -> [usize; 3] {
        let mut k = [0usize; 3];
        for a in 0..3 {
            let cell = (c[a] + 0.5).floor().clamp(0.0, n[a] - 1.0);
            k[a] = (cell / b) as usize;
        }
        k
    };

    let mut t = 0.0f64;
    let mut tn = [0.0f64; 3];
    let c = at(0.0);
    for a in 0..3 {
        tn[a] = next_cross(&c, a);
    }
    let mut f0 = sample(0.0);
    let mut acc = 0.0f64;
    while t < t_exit {
        let t1 = tn[0].min(tn[1]).min(tn[2]).min(t_exit);
        let tm = 0.5 * (t + t1);
        let cm = at(tm);
        let bk = brick_of(&cm);
        if occ.max[occ.bdims.index(bk[0], bk[1], bk[2])] == 0.0 {
            // Jump to where the ray leaves this empty brick (faces at bB − 0.5, (b+1)B − 0.5).
            let mut tb = t_exit;
            for a in 0..3 {
                let lo = bk[a] as f64 * b - 0.5;
                let hi = (bk[a] as f64 + 1.0) * b - 0.5;
                if vel[a] > 0.0 {
                    tb = tb.min((hi - c0[a]) / vel[a]);
                } else if vel[a] < 0.0 {
                    tb = tb.min((lo - c0[a]) / vel[a]);
                }
            }
            let tb = tb.max(t1);
            if tb >= t_exit {
                break;
            }
            t = tb;
            let c = at(t);
            for a in 0..3 {
                tn[a] = next_cross(&c, a).max(t);
            }
            f0 = sample(t);
            continue;
        }
        let fm = sample(tm);
        let f1 = sample(t1);
        acc += (t1 - t) / 6.0 * (f0 + 4.0 * fm + f1);
        for a in 0..3 {
            if tn[a] <= t1 {
                tn[a] += 1.0 / vel[a].abs();
            }
        }
        t = t1;
        f0 = f1;
    }
    acc
}
