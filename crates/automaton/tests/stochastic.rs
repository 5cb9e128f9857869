//! Bernoulli masks have the requested (quantised) probabilities, lane by lane (chi-square over
//! many words), with independent lanes and words; masks restricted to eligible lanes agree with unrestricted ones; ellipsoid fields
//! are zero where they should be and match the analytic source within the quantisation.

use nimbus_automaton::forcing::{bernoulli, field_key, FieldWord, Fields};
use nimbus_automaton::{Ellipsoid, Falloff};
use nimbus_core::rng::SplitMix64;
use nimbus_core::Dims;

/// Chi-square of 64 lane counts over `words` words against Binomial(words, p); df = 64.
fn lane_chi2(fw: &FieldWord, p: f64, words: u64, key: u64) -> (f64, f64) {
    let mut counts = [0u64; 64];
    let mut total = 0u64;
    for n in 0..words {
        let m = bernoulli(fw, !0, key, n);
        total += m.count_ones() as u64;
        for (c, k) in counts.iter_mut().enumerate() {
            *k += (m >> c) & 1;
        }
    }
    let e = words as f64 * p;
    let var = e * (1.0 - p);
    let chi2 = counts.iter().map(|&o| (o as f64 - e).powi(2) / var).sum();
    (chi2, total as f64 / (64.0 * words as f64))
}

#[test]
fn masks_have_requested_probabilities() {
    let words = 20_000;
    for (i, &p) in [0.5, 0.3, 0.05, 0.001, 0.77, 1.0 / 3.0, 0.9999].iter().enumerate() {
        let fw = FieldWord::quantise(&[p; 64]);
        let q = fw.prob(0);
        assert!((q - p).abs() <= p * 2f64.powi(-8), "quantised {q} for {p}");
        let (chi2, freq) = lane_chi2(&fw, q, words, field_key(11, i as u64, 2));
        // df = 64: mean 64, sd ≈ 11.3; 64 + 6 sd has probability ≈ 1e-6 of failing by chance.
        assert!(chi2 < 64.0 + 6.0 * 128f64.sqrt(), "p {p}: chi2 {chi2}");
        let sd = (q * (1.0 - q) / (64.0 * words as f64)).sqrt();
        assert!((freq - q).abs() < 5.0 * sd, "p {p}: frequency {freq} vs {q}");
    }
    // p = 0 never fires; p = 1 always.
    assert_eq!(bernoulli(&FieldWord::quantise(&[0.0; 64]), !0, 1, 2), 0);
    assert_eq!(bernoulli(&FieldWord::quantise(&[1.0; 64]), !0, 1, 2), !0);
}

/// Lanes are independent: neighbouring lanes (which share every random word, one bit each)
/// and the same lane of neighbouring words (whose words come from different bases) fire
/// together with probability q², chi-square over 63 + 64 pairs.
#[test]
fn lanes_and_words_are_independent() {
    let words = 30_000u64;
    for (i, &p) in [0.5, 0.05, 0.3].iter().enumerate() {
        let fw = FieldWord::quantise(&[p; 64]);
        let q = fw.prob(0);
        let key = field_key(5, i as u64, 1);
        let (mut lane_pairs, mut word_pairs) = ([0u64; 63], [0u64; 64]);
        let mut prev = bernoulli(&fw, !0, key, 0);
        for n in 1..=words {
            let m = bernoulli(&fw, !0, key, n);
            let (both_lanes, both_words) = (m & (m >> 1), m & prev);
            for (c, k) in lane_pairs.iter_mut().enumerate() {
                *k += (both_lanes >> c) & 1;
            }
            for (c, k) in word_pairs.iter_mut().enumerate() {
                *k += (both_words >> c) & 1;
            }
            prev = m;
        }
        let e = words as f64 * q * q;
        let var = e * (1.0 - q * q);
        let chi2: f64 = lane_pairs.iter().chain(&word_pairs).map(|&o| (o as f64 - e).powi(2) / var).sum();
        // df = 127: sd ≈ 15.9; 127 + 6 sd fails by chance with probability ≈ 1e-6.
        assert!(chi2 < 127.0 + 6.0 * 254f64.sqrt(), "p {p}: chi2 {chi2}");
    }
}

#[test]
fn mixed_lanes_and_eligibility() {
    let mut rng = SplitMix64::new(3);
    let p: Vec<f64> = (0..64).map(|c| if c % 7 == 0 { 0.0 } else { rng.next_f64() * 0.4 }).collect();
    let fw = FieldWord::quantise(&p);
    let words = 40_000u64;
    let mut counts = [0u64; 64];
    for n in 0..words {
        let all = bernoulli(&fw, !0, 99, n);
        // Restricting to some lanes does not change their outcome (skipping is exact).
        let elig = rng.next_u64();
        assert_eq!(bernoulli(&fw, elig, 99, n), all & elig);
        for (c, k) in counts.iter_mut().enumerate() {
            *k += (all >> c) & 1;
        }
    }
    let mut chi2 = 0.0;
    for c in 0..64 {
        let q = fw.prob(c);
        if q == 0.0 {
            assert_eq!(counts[c], 0);
            continue;
        }
        assert!((q - p[c]).abs() <= 2f64.powi(-8) * 0.4 + 1e-12, "lane {c}: {q} vs {}", p[c]);
        let e = words as f64 * q;
        chi2 += (counts[c] as f64 - e).powi(2) / (e * (1.0 - q));
    }
    assert!(chi2 < 55.0 + 6.0 * 110f64.sqrt(), "chi2 {chi2}");
}

#[test]
fn ellipsoid_fields_are_zero_outside() {
    let d = Dims::new(70, 40, 30, 1.0).unwrap();
    for falloff in [Falloff::Exp, Falloff::Constant, Falloff::Smooth, Falloff::Wyvill] {
        let e = Ellipsoid {
            center: [30.0, 20.0, 10.0],
            radii: [12.0, 8.0, 5.0],
            falloff,
            p_hum: 0.2,
            p_act: 0.01,
            p_ext: 0.3,
            reach: 1.5,
        };
        let f = Fields::build(d, std::slice::from_ref(&e), 0.0).unwrap();
        let mut inside = 0;
        for k in 0..d.nz {
            for j in 0..d.ny {
                for i in 0..d.nx {
                    let dd = ((i as f64 - 30.0) / 12.0).powi(2)
                        + ((j as f64 - 20.0) / 8.0).powi(2)
                        + ((k as f64 - 10.0) / 5.0).powi(2);
                    let q = f.prob(i, j, k);
                    let a = e.probabilities(i, j, k);
                    if dd >= 1.0 {
                        assert_eq!((q[0], q[1]), (0.0, 0.0), "{falloff:?} supply outside at {i},{j},{k}");
                    } else {
                        inside += 1;
                    }
                    if dd >= 2.25 {
                        assert_eq!(q[2], 0.0, "{falloff:?} p_ext beyond the shell at {i},{j},{k}");
                    }
                    for v in 0..3 {
                        // 8 significant bits relative to the largest lane of the word.
                        assert!((q[v] - a[v]).abs() <= [0.2, 0.01, 0.3][v] * 2f64.powi(-8) + 1e-12);
                    }
                }
            }
        }
        assert!(inside > 1000);
        // The centre: full supply, and for every falloff no extinction.
        let c = f.prob(30, 20, 10);
        assert!((c[0] - 0.2).abs() < 1e-3 && c[2] == 0.0, "{falloff:?} {c:?}");
    }
    // Background: p_ext everywhere, supply nowhere.
    let f = Fields::build(d, &[], 0.01).unwrap();
    assert!((f.prob(69, 39, 29)[2] - 0.01).abs() < 1e-4 && f.prob(0, 0, 0)[0] == 0.0);
    assert!(Fields::build(d, &[], 0.0).unwrap().ext.is_empty());
}
