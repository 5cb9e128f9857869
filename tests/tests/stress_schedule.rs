//! Stress: scene times up to 10⁵ s without precision loss. The frame → (automaton step, blend α)
//! mapping of a compiled scene matches exact integer arithmetic at every sampled frame of a
//! 10⁵ s sequence, and keyframe schedules interpolate late keys as precisely as early ones.

use nimbus_script::values::Keyframes;

fn long() -> bool {
    std::env::var("NIMBUS_STRESS_LONG").is_ok_and(|v| v == "1")
}

fn scene(rate: f64, fps: f64) -> nimbus_scene::spec::SceneSpec {
    let src = format!(
        "grid(8, 8, 8);\nseed(1);\nautomaton_rate({rate:?});\nframe_rate({fps:?});\nwarmup(5);\nframes(1);\nresolution(8, 8);\n"
    );
    let dir = std::env::temp_dir();
    nimbus_script::compile_source("schedule.rhai", &src, &dir, &Default::default()).unwrap().spec
}

const PAIRS: [(u64, u64); 3] = [(12, 24), (7, 30), (60, 24)];

fn frames(fps: u64) -> impl Iterator<Item = u64> {
    let last = 100_000 * fps; // the frame at 10⁵ s
    let stride = if long() { 7 } else { 9973 };
    (0..=last).step_by(stride).chain([last - 1, last])
}

/// The blend position (step + α) of every frame is within 1e−6 steps of f·rate/fps, computed
/// exactly in integers, at every sampled frame up to 10⁵ s: no precision is lost at late times.
#[test]
fn blend_positions_keep_precision_up_to_1e5_seconds() {
    for (rate, fps) in PAIRS {
        let spec = scene(rate as f64, fps as f64);
        let mut prev = 0.0;
        for f in frames(fps) {
            let (step, alpha) = spec.frame_step(f as u32);
            assert!((0.0..1.0).contains(&alpha), "rate {rate}, fps {fps}, frame {f}: α {alpha}");
            let pos = (step - 5) as f64 + alpha;
            let exact = (f * rate / fps) as f64 + (f * rate % fps) as f64 / fps as f64;
            assert!((pos - exact).abs() < 1e-6, "rate {rate}, fps {fps}, frame {f}: {pos} vs {exact}");
            assert!(pos >= prev);
            prev = pos;
        }
    }
}

/// Frames that fall exactly on an automaton step get that step with α = 0 (the steps are then
/// reproduced bit for bit). Fails today: `SceneSpec::frame_step` computes ⌊(f / fps)·rate⌋, which
/// rounds e.g. frame 817786 at 60 steps/s and 24 fps to the step before with α = 0.99999….
#[test]
fn frames_on_a_step_get_that_step_exactly() {
    for (rate, fps) in PAIRS {
        let spec = scene(rate as f64, fps as f64);
        for f in frames(fps) {
            let (step, alpha) = spec.frame_step(f as u32);
            let exact_alpha = (f * rate % fps) as f64 / fps as f64;
            assert_eq!(step, 5 + f * rate / fps, "rate {rate}, fps {fps}, frame {f}");
            assert!((alpha - exact_alpha).abs() < 1e-9, "rate {rate}, fps {fps}, frame {f}");
        }
    }
}

#[test]
fn keyframes_interpolate_late_keys_precisely() {
    let k = Keyframes(vec![(0.0, vec![0.0, 1.0]), (1e5, vec![1e5, -1.0])]);
    let late = Keyframes(vec![(99_999.5, vec![0.0]), (1e5, vec![1.0])]);
    let n = if long() { 2_400_000 } else { 24_000 };
    for i in 0..=n {
        let t = i as f64 * (1e5 / n as f64);
        let v = k.at(t);
        assert!((v[0] - t).abs() <= 1e-9 * 1e5, "t = {t}: {v:?}");
        assert!((v[1] - (1.0 - 2.0 * t / 1e5)).abs() < 1e-12 + 1e-9);
    }
    // Half a second of keys at the end of a 10⁵ s sequence still resolves 1/24 s frames.
    for f in 0..=12 {
        let t = 99_999.5 + f as f64 / 24.0;
        let v = late.at(t)[0];
        assert!((v - f as f64 / 12.0).abs() < 1e-9, "t = {t}: {v}");
    }
    assert_eq!(late.at(2e5), vec![1.0]);
    assert_eq!(late.at(-1.0), vec![0.0]);
}
