//! The packed kernel equals the byte-per-cell reference bit for bit: every paper rule and random
//! data rules, random states, sizes 1–130 per axis, both boundaries, ext on/off,
//! T_ext ∈ {1, 2, 5}, with and without forcing and wind, on 1 and 3 threads, double-buffered and
//! in place, AVX-512 and AVX2 (where the CPU has them) and the baseline instruction set.

mod common;

use common::{pool, random_state, sample_sizes};
use nimbus_automaton::forcing::{field_key, Fields};
use nimbus_automaton::kernel::{self, Active, Compiled, Simd};
use nimbus_automaton::reference::{self, RefForcing, RefState};
use nimbus_automaton::rule::{DOBASHI1998, FAN2014, NAGEL1992};
use nimbus_automaton::{Boundary, Ellipsoid, ExtMode, Falloff, RuleSpec, State};
use nimbus_core::rng::SplitMix64;
use nimbus_core::Dims;

fn random_offsets(rng: &mut SplitMix64) -> Vec<[i32; 3]> {
    let n = 1 + rng.next_u64() % 6;
    let mut v = Vec::new();
    for _ in 0..n {
        let mut o = [0i32; 3];
        for c in o.iter_mut() {
            *c = (rng.next_u64() % 7) as i32 - 3;
        }
        // Sometimes a long x reach (generic word windows) or y/z beyond small grids.
        match rng.next_u64() % 8 {
            0 => o[0] = [70, -70, 130, -64, 64][(rng.next_u64() % 5) as usize],
            1 => o[1] = [5, -9][(rng.next_u64() % 2) as usize],
            _ => {}
        }
        if o == [0, 0, 0] {
            o = [1, 0, 0];
        }
        v.push(o);
    }
    v
}

fn rules(rng: &mut SplitMix64) -> Vec<RuleSpec> {
    let mut v = Vec::new();
    for (name, offs) in
        [("nagel1992", &NAGEL1992[..]), ("dobashi1998", &DOBASHI1998[..]), ("fan2014", &FAN2014[..])]
    {
        v.push(RuleSpec::from_offsets(name, offs, true, 1, Boundary::Removed));
    }
    let a = random_offsets(rng);
    let e = random_offsets(rng);
    v.push(RuleSpec {
        name: "data".into(),
        act_offsets: a,
        ext_offsets: e,
        t_ext: 1,
        boundary: Boundary::Removed,
    });
    v
}

fn random_fields(d: Dims, rng: &mut SplitMix64) -> Fields {
    let n = 1 + rng.next_u64() % 3;
    let falloffs = [Falloff::Exp, Falloff::Constant, Falloff::Smooth, Falloff::Wyvill];
    let sources: Vec<Ellipsoid> = (0..n)
        .map(|_| {
            let c = d.as_array().map(|n| rng.next_f64() * n as f64);
            let r = d.as_array().map(|n| 0.5 + rng.next_f64() * n as f64 * 0.6);
            Ellipsoid {
                center: c,
                radii: r,
                falloff: falloffs[(rng.next_u64() % 4) as usize],
                p_hum: rng.next_f64() * 0.5,
                p_act: rng.next_f64() * 0.05,
                p_ext: if rng.next_u64().is_multiple_of(5) { 1.0 } else { rng.next_f64() * 0.6 },
                reach: 1.0 + rng.next_f64(),
            }
        })
        .collect();
    let bg = if rng.next_u64().is_multiple_of(2) { 0.0 } else { rng.next_f64() * 0.01 };
    Fields::build(d, &sources, bg).unwrap()
}

fn packed_step(
    c: &Compiled,
    s: &State,
    active: Option<&Active>,
    shift: &[(i64, i64)],
    threads: usize,
) -> State {
    let mut out = State::zeros(s.dims, s.t_ext).unwrap();
    pool(threads).install(|| kernel::step(c, s, &mut out, active, shift, true));
    out.step = s.step + 1;
    out
}

fn in_place_step(
    c: &Compiled,
    s: &State,
    active: Option<&Active>,
    shift: &[(i64, i64)],
    threads: usize,
) -> State {
    let mut out = s.clone();
    pool(threads).install(|| kernel::step_in_place(c, &mut out, active, shift, true));
    out.step = s.step + 1;
    out
}

#[test]
fn packed_equals_reference() {
    let mut rng = SplitMix64::new(0x5eed);
    let sizes = sample_sizes(&mut rng, 14);
    let mut cases = 0;
    for (si, &d) in sizes.iter().enumerate() {
        for mut rule in rules(&mut rng) {
            for boundary in [Boundary::Removed, Boundary::Periodic] {
                for with_ext in [true, false] {
                    for t_ext in [1u32, 2, 5] {
                        // Sample the combinations: every rule × boundary, T_ext and ext rotating.
                        if (si + t_ext as usize + with_ext as usize) % 2 == 1 {
                            continue;
                        }
                        rule.boundary = boundary;
                        rule.t_ext = t_ext;
                        let mut r = rule.clone();
                        if !with_ext {
                            r.ext_offsets.clear();
                        }
                        let compiled = Compiled::new(&r).unwrap();
                        let baseline = compiled.clone().with_simd(Simd::Baseline);
                        let avx2 = compiled.clone().with_simd(Simd::Avx2);
                        let mut st = random_state(d, t_ext, &mut rng);
                        let forced = !rng.next_u64().is_multiple_of(3);
                        let fields = forced.then(|| random_fields(d, &mut rng));
                        let mode =
                            if rng.next_u64().is_multiple_of(2) { ExtMode::Seed } else { ExtMode::Remove };
                        let seed = rng.next_u64();
                        let shift: Vec<(i64, i64)> = if rng.next_u64().is_multiple_of(3) {
                            (0..d.nz)
                                .map(|_| ((rng.next_u64() % 5) as i64 - 2, (rng.next_u64() % 3) as i64 - 1))
                                .collect()
                        } else {
                            Vec::new()
                        };
                        let mut rs = RefState::from_state(&st);
                        for _ in 0..3 {
                            let supply = !rng.next_u64().is_multiple_of(4);
                            let active = fields.as_ref().map(|f| Active {
                                fields: f,
                                ext_mode: mode,
                                supply,
                                keys: [0, 1, 2].map(|i| field_key(seed, st.step, i)),
                            });
                            let rf = fields.as_ref().map(|f| RefForcing {
                                fields: f,
                                ext_mode: mode,
                                supply,
                                seed,
                            });
                            let one = packed_step(&compiled, &st, active.as_ref(), &shift, 1);
                            let many = packed_step(&compiled, &st, active.as_ref(), &shift, 3);
                            rs = reference::step(&r, &rs, rf.as_ref(), &shift);
                            let want = rs.to_state();
                            assert_eq!(one, many, "1 vs 3 threads differ: {d} {r:?}");
                            let a = active.as_ref();
                            let base = packed_step(&baseline, &st, a, &shift, 1);
                            assert_eq!(one, base, "{:?} vs baseline differ: {d} {r:?}", compiled.simd());
                            let mid = packed_step(&avx2, &st, a, &shift, 1);
                            assert_eq!(mid, base, "{:?} vs baseline differ: {d} {r:?}", avx2.simd());
                            for (c, t) in [(&compiled, 1), (&baseline, 3), (&compiled, 3), (&avx2, 2)] {
                                let inp = in_place_step(c, &st, a, &shift, t);
                                assert_eq!(
                                    one,
                                    inp,
                                    "in place ({t} threads, {:?}) differs: {d} {r:?}",
                                    c.simd()
                                );
                            }
                            if one != want {
                                panic!(
                                    "packed != reference at {d}, rule {r:?}, forced {forced} {mode:?}, shift {shift:?}\n\
                                     hum {} act {} cld {} ext {} timer {}",
                                    one.hum == want.hum,
                                    one.act == want.act,
                                    one.cld == want.cld,
                                    one.ext == want.ext,
                                    one.timer == want.timer
                                );
                            }
                            st = one;
                            cases += 1;
                        }
                    }
                }
            }
        }
    }
    assert!(cases > 300, "{cases}");
}

/// Planes large enough for the 32-word AVX2 blocks and the 16/8/4/2/1-word tails (the sizes
/// above have at most a few hundred words per plane): every variant against the reference.
#[test]
fn wide_planes_equal_reference() {
    let mut rng = SplitMix64::new(0xb10c);
    for d in [common::dims(200, 37, 4), common::dims(256, 21, 5), common::dims(129, 70, 3)] {
        for mut rule in rules(&mut rng) {
            for t_ext in [1u32, 3] {
                rule.t_ext = t_ext;
                let compiled = Compiled::new(&rule).unwrap();
                let baseline = compiled.clone().with_simd(Simd::Baseline);
                let avx2 = compiled.clone().with_simd(Simd::Avx2);
                let st = random_state(d, t_ext, &mut rng);
                let want = reference::step(&rule, &RefState::from_state(&st), None, &[]).to_state();
                let variants = [
                    packed_step(&compiled, &st, None, &[], 1),
                    packed_step(&baseline, &st, None, &[], 1),
                    in_place_step(&compiled, &st, None, &[], 1),
                    in_place_step(&baseline, &st, None, &[], 2),
                    in_place_step(&compiled, &st, None, &[], 3),
                    packed_step(&avx2, &st, None, &[], 1),
                    in_place_step(&avx2, &st, None, &[], 1),
                ];
                for (i, v) in variants.iter().enumerate() {
                    let mut v = v.clone();
                    v.step = want.step;
                    assert!(v == want, "variant {i} != reference at {d}, rule {rule:?}");
                }
            }
        }
    }
}
