//! Dominance of (time, error) points, both minimised: the question the issue asks of the paper's
//! configuration — is another one at least as fast and as accurate, and better in one? (The front
//! itself, for the plot, is `nimbus_output::pareto_front`.)

/// `a` dominates `b`: no worse on both axes and strictly better on one.
pub fn dominates(a: (f64, f64), b: (f64, f64)) -> bool {
    a.0 <= b.0 && a.1 <= b.1 && (a.0 < b.0 || a.1 < b.1)
}

/// Indices of every point that dominates `points[i]` (non-finite points dominate nothing).
pub fn dominators(points: &[(f64, f64)], i: usize) -> Vec<usize> {
    let finite = |p: (f64, f64)| p.0.is_finite() && p.1.is_finite();
    (0..points.len()).filter(|&j| j != i && finite(points[j]) && dominates(points[j], points[i])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    #[test]
    fn small_cases() {
        let p = [(1.0, 5.0), (2.0, 3.0), (3.0, 4.0), (4.0, 1.0), (2.0, 3.0), (0.5, f64::NAN)];
        // (3, 4) is dominated by both copies of (2, 3); equal points do not dominate each other.
        assert_eq!(dominators(&p, 2), vec![1, 4]);
        assert!(dominators(&p, 1).is_empty() && dominators(&p, 3).is_empty());
        assert!(!dominates((1.0, f64::NAN), (2.0, 2.0)));
    }

    /// Property: a point has no dominators exactly when no other point is ≤ on both axes and
    /// different (checked naively), and the undominated points agree with the plot's front.
    #[test]
    fn dominators_match_the_definition_and_the_plotted_front() {
        let mut rng = SplitMix64::new(7);
        for case in 0..200 {
            let n = 1 + case % 40;
            // Coarse values so ties happen often.
            let pts: Vec<(f64, f64)> = (0..n)
                .map(|_| ((rng.next_f32() * 8.0).floor() as f64, (rng.next_f32() * 8.0).floor() as f64))
                .collect();
            for i in 0..n {
                let naive = (0..n).any(|j| pts[j].0 <= pts[i].0 && pts[j].1 <= pts[i].1 && pts[j] != pts[i]);
                assert_eq!(!dominators(&pts, i).is_empty(), naive, "case {case}: {pts:?}");
            }
            // The plotted front keeps one of identical points: compare as sets of values.
            let mut front: Vec<(f64, f64)> =
                nimbus_output::pareto_front(&pts).iter().map(|&i| pts[i]).collect();
            let mut undominated: Vec<(f64, f64)> =
                (0..n).filter(|&i| dominators(&pts, i).is_empty()).map(|i| pts[i]).collect();
            for v in [&mut front, &mut undominated] {
                v.sort_by(|a, b| a.partial_cmp(b).unwrap());
                v.dedup();
            }
            assert_eq!(front, undominated, "case {case}");
        }
    }
}
