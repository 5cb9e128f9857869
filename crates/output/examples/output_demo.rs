//! Writes a demo frame with every overlay, its EXR, a diff image and a Pareto plot into a folder:
//! `cargo run --release -p nimbus-output --example output_demo -- /tmp/nimbus-demo`.

use nimbus_core::{Bbox, Camera, Vec3};
use nimbus_output::*;
use std::path::PathBuf;

fn main() {
    let dir = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "nimbus-output-demo".into()));
    if let Err(e) = run(&dir) {
        eprintln!("{e}");
        std::process::exit(1);
    }
}

fn run(dir: &std::path::Path) -> nimbus_core::Result<()> {
    let (w, h) = (512, 384);
    let img = bench::bench_frame(w, h);
    let tm = ToneMap { exposure: Exposure::auto(), curve: Curve::AcesFitted };
    let mut display = tonemap(&img, &tm)?;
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
            fov: 50.0,
            width: w,
            height: h,
        },
        camera_path: (0..120)
            .map(|i| Vec3::new((i as f32 * 0.05).cos() * 3.1, (i as f32 * 0.05).sin() * 3.1, 1.2))
            .collect(),
    };
    draw_overlays(&mut display, &OverlaySpec::all(), &info)?;
    write_rgba8_png(&dir.join("overlays.png"), &display, false)?;
    write_exr(&dir.join("frame.exr"), &img, ExrOptions::default())?;
    let mut other = img.clone();
    for (i, p) in other.data.iter_mut().enumerate() {
        p[0] *= 1.0 + 0.2 * ((i % 97) as f32 / 97.0 - 0.5);
    }
    write_rgba8_png(&dir.join("diff.png"), &diff_image(&other, &img)?, false)?;
    let series = vec![
        Series {
            name: "raster".into(),
            points: vec![
                (2.1, 0.12, "preview".into()),
                (4.6, 0.065, "default".into()),
                (11.0, 0.05, "final".into()),
            ],
        },
        Series {
            name: "march".into(),
            points: vec![(9.0, 0.04, "default".into()), (31.0, 0.02, "final".into())],
        },
        Series { name: "path".into(), points: vec![(900.0, 0.03, "64spp".into())] },
    ];
    plot_pareto(&dir.join("pareto.png"), &series, true)?;
    println!("wrote {}", dir.display());
    Ok(())
}
