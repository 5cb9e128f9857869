//! `nimbus bench output`: time of the output stages at 512×512 — tone map, PNG encode, EXR
//! encode (float32 and half), overlay drawing — as medians over repeated runs after warm-up.

use crate::{
    draw_overlays, encode_exr, encode_rgba8_png, tonemap, ExrCompression, ExrOptions, OverlayInfo,
    OverlaySpec, ToneMap,
};
use nimbus_core::{rng::hash4, Bbox, Camera, Image, Result, Vec3};
use std::time::Instant;

/// A 512×512 cloud-like test frame: a soft disc of varying radiance over the ambient sky.
pub fn bench_frame(w: u32, h: u32) -> Image {
    let mut img = Image::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f32 / w as f32 - 0.5, y as f32 / h as f32 - 0.5);
            let r2 = (u * u + v * v) * 6.0;
            let a = (1.0 - r2).clamp(0.0, 1.0);
            let noise = (hash4(1, x as u64, y as u64, 0) >> 40) as f32 / (1u64 << 24) as f32;
            let c = 0.08 * (1.0 - a) + a * (0.6 + 0.8 * (1.0 - v) + 0.1 * noise);
            img.set(x, y, [c, c, c * 1.02, a]);
        }
    }
    img
}

/// CPU time this thread has run, in ns (Linux; tick-granular, so only used over many calls).
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// (median wall, min wall, mean CPU time) per call in ms. On a shared, loaded machine the
/// minimum and the CPU time are the steadier figures: a long call is more often preempted.
fn median_ms(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<(f64, f64, Option<f64>)> {
    f()?; // warm-up
    let mut t = Vec::with_capacity(reps);
    let cpu0 = thread_cpu_ns();
    for _ in 0..reps {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = match (cpu0, thread_cpu_ns()) {
        (Some(a), Some(b)) => Some((b - a) as f64 / 1e6 / reps as f64),
        _ => None,
    };
    t.sort_by(f64::total_cmp);
    Ok((t[reps / 2], t[0], cpu))
}

/// Run the output benchmark and print a table (medians in ms).
pub fn run_bench() -> Result<()> {
    let (w, h) = (512, 512);
    let img = bench_frame(w, h);
    let reps = 41;
    let tm = ToneMap::default();
    let auto = ToneMap { exposure: crate::Exposure::auto(), ..tm };
    let display = tonemap(&img, &tm)?;
    let info = OverlayInfo {
        frame: 42,
        time: 12.5,
        step: 250,
        timings: vec![
            ("automaton".into(), 0.4),
            ("density".into(), 1.6),
            ("light".into(), 2.2),
            ("render".into(), 4.8),
        ],
        sun_dir: Vec3::new(-0.4, 0.5, 0.77),
        wind: Some(Vec3::new(3.0, 1.0, 0.0)),
        bbox: Bbox::new(Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 1.4))?,
        camera: Camera {
            origin: Vec3::new(2.3, -2.1, 1.2),
            target: Vec3::new(0.0, 0.0, 0.5),
            up: Vec3::Z,
            fov: 32.0,
            width: w,
            height: h,
        },
        camera_path: (0..120)
            .map(|i| Vec3::new((i as f32 * 0.05).cos() * 3.1, (i as f32 * 0.05).sin() * 3.1, 1.2))
            .collect(),
    };
    type Row<'a> = (&'a str, (f64, f64, Option<f64>));
    let rows: Vec<Row> = vec![
        ("tonemap (EV 0, ACES, sRGB)", median_ms(reps, || tonemap(&img, &tm).map(drop))?),
        ("tonemap (auto exposure)", median_ms(reps, || tonemap(&img, &auto).map(drop))?),
        ("PNG encode RGB (fast zlib)", median_ms(reps, || encode_rgba8_png(&display, false).map(drop))?),
        ("PNG encode RGBA", median_ms(reps, || encode_rgba8_png(&display, true).map(drop))?),
        (
            "tonemap + PNG encode",
            median_ms(reps, || encode_rgba8_png(&tonemap(&img, &tm)?, false).map(drop))?,
        ),
        ("EXR encode float32 (ZIP)", median_ms(9, || encode_exr(&img, ExrOptions::default()).map(drop))?),
        (
            "EXR encode float32 (RLE)",
            median_ms(9, || {
                encode_exr(&img, ExrOptions { compression: ExrCompression::Rle, ..Default::default() })
                    .map(drop)
            })?,
        ),
        (
            "EXR encode float32 (none)",
            median_ms(9, || {
                encode_exr(&img, ExrOptions { compression: ExrCompression::None, ..Default::default() })
                    .map(drop)
            })?,
        ),
        (
            "EXR encode half (ZIP)",
            median_ms(9, || encode_exr(&img, ExrOptions { half: true, ..Default::default() }).map(drop))?,
        ),
        (
            "overlays: all",
            median_ms(reps, || {
                let mut d = display.clone();
                draw_overlays(&mut d, &OverlaySpec::all(), &info)
            })?,
        ),
        (
            "overlays: text only",
            median_ms(reps, || {
                let mut d = display.clone();
                draw_overlays(&mut d, &OverlaySpec { text: true, ..Default::default() }, &info)
            })?,
        ),
        (
            "(clone of the display image)",
            median_ms(reps, || {
                drop(display.clone());
                Ok(())
            })?,
        ),
    ];
    println!("nimbus bench output: {w}x{h}, {reps} runs (EXR: 9) after warm-up, 1 thread");
    println!("{:<32} {:>10} {:>10} {:>10}", "stage", "median ms", "min ms", "cpu ms");
    for (name, (med, min, cpu)) in rows {
        let cpu = cpu.map_or("-".to_string(), |c| format!("{c:.3}"));
        println!("{name:<32} {med:>10.3} {min:>10.3} {cpu:>10}");
    }
    Ok(())
}
