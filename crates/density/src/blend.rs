//! Temporal blending between automaton steps, so the automaton runs at its own rate while frames
//! interpolate: ρ(t) = (1 − α)·q_n + α·q_{n+1} (algorithms.md §2), and the smoother weighted
//! average over more than two steps (Dobashi 2000's 4-D filter, here a tent of chosen width).
//!
//! Every blended value is clamped to the range of the inputs it mixes, so α = 0 and α = 1
//! reproduce the steps exactly and densities in [0, 1] stay in [0, 1] despite rounding.

use crate::DensityGrid;
use nimbus_core::{Error, Result};
use rayon::prelude::*;

pub(crate) fn same_grid(a: &DensityGrid, b: &DensityGrid) -> Result<()> {
    if a.dims != b.dims || a.bbox != b.bbox {
        return Err(Error::new(format!(
            "cannot blend a {} grid over {:?}..{:?} with a {} grid over {:?}..{:?}",
            a.dims, a.bbox.min, a.bbox.max, b.dims, b.bbox.min, b.bbox.max
        ))
        .with_help("blend densities of the same automaton"));
    }
    Ok(())
}

/// ρ = (1 − α)·a + α·b for α in [0, 1].
pub fn blend(a: &DensityGrid, b: &DensityGrid, alpha: f32) -> Result<DensityGrid> {
    blend_steps(&[a, b], &[1.0 - alpha, alpha])
}

/// ρ = Σ wᵢ·qᵢ / Σ wᵢ over grids of the same shape; weights finite, ≥ 0, not all zero.
pub fn blend_steps(grids: &[&DensityGrid], weights: &[f32]) -> Result<DensityGrid> {
    if grids.is_empty() || grids.len() != weights.len() {
        return Err(Error::new(format!("{} grids but {} weights to blend", grids.len(), weights.len())));
    }
    if weights.iter().any(|w| !(w.is_finite() && *w >= 0.0)) || weights.iter().all(|&w| w == 0.0) {
        return Err(Error::new(format!("blend weights {weights:?} must be finite, >= 0 and not all zero"))
            .with_help("blend factors (alpha) lie in [0, 1]"));
    }
    for g in &grids[1..] {
        same_grid(grids[0], g)?;
    }
    let used: Vec<(&DensityGrid, f32)> =
        grids.iter().copied().zip(weights.iter().copied()).filter(|(_, w)| *w > 0.0).collect();
    let total: f32 = used.iter().map(|(_, w)| w).sum();
    let mut out = DensityGrid::zeros(grids[0].dims, grids[0].bbox)?;
    const CHUNK: usize = 1 << 14;
    out.data.par_chunks_mut(CHUNK).enumerate().for_each(|(c, o)| {
        let base = c * CHUNK;
        for (n, v) in o.iter_mut().enumerate() {
            let (mut s, mut lo, mut hi) = (0.0f32, f32::INFINITY, 0.0f32);
            for (g, w) in &used {
                let q = g.data[base + n];
                s += w * q;
                lo = lo.min(q);
                hi = hi.max(q);
            }
            *v = (s / total).clamp(lo, hi);
        }
    });
    Ok(out)
}

/// Tent weights w_n = max(0, 1 − |t − n| / width) for steps n = first .. first + count, at
/// (fractional) step time `t`. Width 1 is exactly linear blending of the two steps around `t`;
/// wider tents smooth over more steps.
pub fn tent_weights(t: f64, first: i64, count: usize, width: f64) -> Result<Vec<f32>> {
    if !(width.is_finite() && width >= 1.0 && t.is_finite()) {
        return Err(Error::new(format!("tent width {width} must be >= 1 step (at time {t})")));
    }
    let w: Vec<f32> =
        (0..count).map(|i| (1.0 - (t - (first + i as i64) as f64).abs() / width).max(0.0) as f32).collect();
    if w.iter().all(|&x| x == 0.0) {
        return Err(Error::new(format!(
            "time {t} is more than {width} steps away from steps {first}..{}",
            first + count as i64 - 1
        )));
    }
    Ok(w)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;
    use nimbus_core::{Bbox, Dims};

    fn random_grid(seed: u64, dims: Dims) -> DensityGrid {
        let mut r = SplitMix64::new(seed);
        let data = (0..dims.cells())
            .map(|_| match r.next_u64() % 4 {
                0 => 0.0,
                1 => 1.0,
                _ => r.next_f32(),
            })
            .collect();
        DensityGrid::from_data(dims, Bbox::unit_cells(dims), data).unwrap()
    }

    #[test]
    fn blending_endpoints_exact_and_bounded() {
        let d = Dims::new(9, 7, 5, 4.0).unwrap();
        let mut r = SplitMix64::new(99);
        for s in 0..20 {
            let a = random_grid(2 * s, d);
            let b = random_grid(2 * s + 1, d);
            assert_eq!(blend(&a, &b, 0.0).unwrap(), a);
            assert_eq!(blend(&a, &b, 1.0).unwrap(), b);
            let alpha = r.next_f32();
            let m = blend(&a, &b, alpha).unwrap();
            for ((x, y), v) in a.data.iter().zip(&b.data).zip(&m.data) {
                assert!((0.0..=1.0).contains(v));
                assert!(*v >= x.min(*y) && *v <= x.max(*y));
                let want = (1.0 - alpha as f64) * *x as f64 + alpha as f64 * *y as f64;
                assert!((*v as f64 - want).abs() < 1e-6, "{v} vs {want}");
            }
        }
        let a = random_grid(1, d);
        let other = random_grid(1, Dims::new(9, 7, 6, 4.0).unwrap());
        assert!(blend(&a, &other, 0.5).is_err());
        assert!(blend(&a, &a, f32::NAN).is_err());
        assert!(blend(&a, &a, 1.5).is_err());
    }

    #[test]
    fn tent_of_width_one_is_linear_blending() {
        let w = tent_weights(3.25, 2, 4, 1.0).unwrap();
        assert_eq!(w, vec![0.0, 0.75, 0.25, 0.0]);
        let w = tent_weights(3.0, 2, 4, 2.0).unwrap();
        assert_eq!(w, vec![0.5, 1.0, 0.5, 0.0]);
        assert!(tent_weights(10.0, 2, 4, 1.0).is_err());
        assert!(tent_weights(3.0, 2, 4, 0.5).is_err());
        let d = Dims::new(4, 4, 4, 4.0).unwrap();
        let g: Vec<DensityGrid> = (0..4).map(|s| random_grid(s, d)).collect();
        let refs: Vec<&DensityGrid> = g.iter().collect();
        let one = blend_steps(&refs, &tent_weights(3.0, 2, 4, 1.0).unwrap()).unwrap();
        assert_eq!(one, g[1]);
        let smooth = blend_steps(&refs, &tent_weights(3.0, 2, 4, 2.0).unwrap()).unwrap();
        assert!(smooth.data.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
