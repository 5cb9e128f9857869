//! Pareto fronts of (time, error) points, both to be minimised, and the dominance question the
//! issue asks: is the paper's configuration beaten on both axes by another one?

/// `a` dominates `b`: no worse on both axes and strictly better on one.
pub fn dominates(a: (f64, f64), b: (f64, f64)) -> bool {
    a.0 <= b.0 && a.1 <= b.1 && (a.0 < b.0 || a.1 < b.1)
}

/// Indices of the non-dominated points, sorted by time (then error). Points with a non-finite
/// coordinate are never on the front. O(n²), fine for the few hundred configurations timed.
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<usize> {
    let finite = |p: (f64, f64)| p.0.is_finite() && p.1.is_finite();
    let mut front: Vec<usize> = (0..points.len())
        .filter(|&i| finite(points[i]))
        .filter(|&i| !points.iter().any(|&q| finite(q) && dominates(q, points[i])))
        .collect();
    front.sort_by(|&a, &b| points[a].0.total_cmp(&points[b].0).then(points[a].1.total_cmp(&points[b].1)));
    front
}

/// Indices of every point that dominates `points[i]`.
pub fn dominators(points: &[(f64, f64)], i: usize) -> Vec<usize> {
    (0..points.len()).filter(|&j| j != i && dominates(points[j], points[i])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    #[test]
    fn small_front() {
        let p = [(1.0, 5.0), (2.0, 3.0), (3.0, 4.0), (4.0, 1.0), (2.0, 3.0), (0.5, f64::NAN)];
        // (3, 4) is dominated by (2, 3); equal points do not dominate each other.
        assert_eq!(pareto_front(&p), vec![0, 1, 4, 3]);
        assert_eq!(dominators(&p, 2), vec![1, 4]);
        assert!(dominators(&p, 3).is_empty());
    }

    /// Property: the front is exactly the set no other point dominates (checked naively), and
    /// no front point dominates another front point.
    #[test]
    fn front_matches_definition_on_random_sets() {
        let mut rng = SplitMix64::new(7);
        for case in 0..200 {
            let n = 1 + case % 40;
            // Coarse values so ties happen often.
            let pts: Vec<(f64, f64)> = (0..n)
                .map(|_| ((rng.next_f32() * 8.0).floor() as f64, (rng.next_f32() * 8.0).floor() as f64))
                .collect();
            let front = pareto_front(&pts);
            for i in 0..n {
                let dominated = (0..n).any(|j| {
                    let (a, b) = (pts[j], pts[i]);
                    a.0 <= b.0 && a.1 <= b.1 && a != b
                });
                assert_eq!(front.contains(&i), !dominated, "case {case}: {pts:?}");
            }
            for &a in &front {
                for &b in &front {
                    assert!(!dominates(pts[a], pts[b]));
                }
            }
        }
    }
}
