//! The path tracer against Mitsuba 3's `volpath` on `/work/shared/reference/mitsuba-check/`
//! (see its README): block means where the cloud is, compared beyond noise.
//!
//! Rendering at a lower resolution with the same camera gives exactly the block means of the
//! full-resolution image (a pixel is the box average over its footprint), so the CI check renders
//! 12×12 pixels (8×8 blocks of the 96×96 reference) at modest spp; the full-resolution comparison
//! is `#[ignore]`d (`cargo test --release -p nimbus-tests --test mitsuba -- --ignored --nocapture`).

use glam::Vec3;
use nimbus_core::{Bbox, Camera, Dims};
use nimbus_core::{Params, Value};
use nimbus_density::DensityGrid;
use nimbus_illumination::{PathImage, PathMode, PathTracer, VolumeScene};
use nimbus_registry::Registry;
use nimbus_tests::mitsuba;
use std::path::{Path, PathBuf};

fn dir() -> PathBuf {
    mitsuba::dir()
}

/// Minimal Mitsuba `.vol` reader (conventions.md): "VOL", 3, int32 encoding 1, xres, yres, zres,
/// channels 1, six f32 bbox, f32 data x fastest, little-endian.
fn read_vol(path: &Path) -> DensityGrid {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[0..3], b"VOL");
    assert_eq!(b[3], 3);
    let i32_at = |o: usize| i32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    let f32_at = |o: usize| f32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    assert_eq!(i32_at(4), 1);
    let (nx, ny, nz, ch) = (i32_at(8) as usize, i32_at(12) as usize, i32_at(16) as usize, i32_at(20));
    assert_eq!(ch, 1);
    let bb: Vec<f32> = (0..6).map(|i| f32_at(24 + 4 * i)).collect();
    let data: Vec<f32> = (0..nx * ny * nz).map(|i| f32_at(48 + 4 * i)).collect();
    let dims = Dims::new(nx, ny, nz, 4.0).unwrap();
    let bbox = Bbox::new(Vec3::new(bb[0], bb[1], bb[2]), Vec3::new(bb[3], bb[4], bb[5])).unwrap();
    DensityGrid::from_data(dims, bbox, data).unwrap()
}

/// Grey radiance (mean of R, G, B) of an EXR, row-major, with its size.
fn read_exr(path: &Path) -> (usize, usize, Vec<f32>) {
    let img = exr::prelude::read_first_rgba_layer_from_file(
        path,
        |res, _| (res.width(), res.height(), vec![0.0f32; res.width() * res.height()]),
        |(w, _, px): &mut (usize, usize, Vec<f32>), pos, (r, g, b, _a): (f32, f32, f32, f32)| {
            px[pos.y() * *w + pos.x()] = (r + g + b) / 3.0;
        },
    )
    .unwrap();
    img.layer_data.channel_data.pixels
}

/// The scene of `scene.json` at image size `size`.
fn scene(size: u32) -> (VolumeScene, Camera) {
    let (scene, cam) = mitsuba::scene(&Registry::builtin(), size);
    // The official reader agrees with the minimal one written from conventions.md.
    let path = dir().join(mitsuba::settings()["volume"].as_str().unwrap());
    assert_eq!(*scene.density, read_vol(&path));
    (scene, cam)
}

/// Reference block means and their standard errors for blocks of `b`×`b` pixels.
fn ref_blocks(name: &str, b: usize) -> (Vec<f64>, Vec<f64>) {
    let (w, h, v) = read_exr(&dir().join(format!("{name}.exr")));
    let (_, _, e) = read_exr(&dir().join(format!("{name}_stderr.exr")));
    let (bw, bh) = (w / b, h / b);
    let mut mean = vec![0.0; bw * bh];
    let mut se = vec![0.0; bw * bh];
    for y in 0..bh * b {
        for x in 0..bw * b {
            let k = (y / b) * bw + x / b;
            mean[k] += v[y * w + x] as f64;
            se[k] += (e[y * w + x] as f64).powi(2);
        }
    }
    let n = (b * b) as f64;
    (mean.iter().map(|m| m / n).collect(), se.iter().map(|s| s.sqrt() / n).collect())
}

#[derive(Debug)]
struct Report {
    blocks: usize,
    /// Largest |relative difference| beyond 3 standard errors of the difference.
    worst_beyond_noise: f64,
    /// Σ (mine − ref) / Σ ref over cloud blocks, and its standard error.
    bias: f64,
    bias_se: f64,
    /// RMS relative difference (includes noise).
    rms_rel: f64,
    /// Mean of ((|d| − tol·ref)⁺ / σ)²: at most about 1 when every block is within `tol` up to noise.
    excess_chi2: f64,
}

/// Compare a render whose pixels are `b`×`b` blocks of the reference, allowing `tol` relative.
fn compare(name: &str, img: &PathImage, b: usize, tol: f64) -> Report {
    let (m, se) = ref_blocks(name, b);
    let w = img.image.width as usize;
    assert_eq!(m.len(), img.stderr.len());
    let show = std::env::var("NIMBUS_BLOCKS").is_ok();
    let (mut worst, mut sd, mut sr, mut sv, mut s2, mut chi, mut n) =
        (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
    for k in 0..m.len() {
        let px = img.image.data[k];
        // Where the cloud is: at least 20 % of the primary rays' light blocked.
        if px[3] < 0.2 {
            continue;
        }
        let mine = ((px[0] + px[1] + px[2]) / 3.0) as f64;
        let d = mine - m[k];
        let var = se[k].powi(2) + (img.stderr[k] as f64).powi(2);
        let sigma = var.sqrt();
        worst = worst.max((d.abs() - 3.0 * sigma).max(0.0) / m[k]);
        chi += ((d.abs() - tol * m[k]).max(0.0) / sigma).powi(2);
        if show {
            eprintln!(
                "{name} ({:2},{:2}) mine {mine:.5} ref {:.5} d {:+.2}% se_ref {:.2}% se_mine {:.2}% alpha {:.2}",
                k % w,
                k / w,
                m[k],
                d / m[k] * 100.0,
                se[k] / m[k] * 100.0,
                img.stderr[k] as f64 / m[k] * 100.0,
                px[3]
            );
        }
        sd += d;
        sr += m[k];
        sv += var;
        s2 += (d / m[k]).powi(2);
        n += 1;
    }
    let r = Report {
        blocks: n,
        worst_beyond_noise: worst,
        bias: sd / sr,
        bias_se: sv.sqrt() / sr,
        rms_rel: (s2 / n as f64).sqrt(),
        excess_chi2: chi / n as f64,
    };
    eprintln!(
        "{name} {b}x{b} blocks: {} cloud blocks, bias {:+.2} % ± {:.2} %, rms {:.2} %, worst beyond 3σ {:.2} %, excess χ²/n {:.2}",
        r.blocks,
        r.bias * 100.0,
        r.bias_se * 100.0,
        r.rms_rel * 100.0,
        r.worst_beyond_noise * 100.0,
        r.excess_chi2
    );
    r
}

/// Every check a render must pass against the reference with relative tolerance `tol`.
fn assert_agrees(r: &Report, tol: f64) {
    assert!(r.blocks >= 40, "the cloud should cover many blocks, got {}", r.blocks);
    assert!(r.worst_beyond_noise < tol, "{r:?}: a block differs beyond noise by more than {tol}");
    // The overall bias is held tighter than the per-block target: a 3 % error in the sun's
    // irradiance (1.7–1.8 % overall) fails it.
    assert!(r.bias.abs() < tol / 4.0 + 3.0 * r.bias_se, "{r:?}: overall bias beyond {tol}/4 + 3σ");
    let n = r.blocks as f64;
    assert!(
        r.excess_chi2 < 1.0 + 4.0 * (2.0 / n).sqrt(),
        "{r:?}: blocks beyond {tol} more than noise explains"
    );
}

fn spp() -> u32 {
    std::env::var("NIMBUS_SPP").ok().and_then(|s| s.parse().ok()).unwrap_or(4096)
}

fn run(mode: PathMode, size: u32, spp: u32) -> PathImage {
    let (s, cam) = scene(size);
    PathTracer { spp, seed: 2014, mode, max_depth: None }.render(&s, &cam).unwrap()
}

#[test]
fn single_scattering_matches_mitsuba_blocks() {
    // 12×12 pixels = 8×8 blocks of the 96×96 reference.
    let img = run(PathMode::SingleScatter, 12, spp());
    assert_agrees(&compare("single", &img, 8, 0.02), 0.02);
}

#[test]
fn full_scattering_matches_mitsuba_blocks() {
    let img = run(PathMode::Full, 12, spp());
    assert_agrees(&compare("full", &img, 8, 0.03), 0.03);
}

#[test]
#[ignore = "full-resolution comparison, a few minutes of CPU"]
fn full_resolution_mitsuba_comparison() {
    let spp = std::env::var("NIMBUS_SPP").ok().and_then(|s| s.parse().ok()).unwrap_or(4096);
    for (name, mode, tol) in [("single", PathMode::SingleScatter, 0.02), ("full", PathMode::Full, 0.03)] {
        let t = std::time::Instant::now();
        let img = run(mode, 96, spp);
        println!("{name}: 96x96 at {spp} spp in {:.0} s, {:?}", t.elapsed().as_secs_f64(), img.stats);
        for b in [8usize, 4] {
            let nb = 96 / b;
            let mut data = vec![[0.0f32; 4]; nb * nb];
            let mut se = vec![0.0f32; nb * nb];
            for y in 0..96 {
                for x in 0..96 {
                    let k = (y / b) * nb + x / b;
                    let p = img.image.data[y * 96 + x];
                    for c in 0..4 {
                        data[k][c] += p[c] / (b * b) as f32;
                    }
                    se[k] += img.stderr[y * 96 + x].powi(2);
                }
            }
            let se = se.iter().map(|s| s.sqrt() / (b * b) as f32).collect();
            let blocks = PathImage {
                image: nimbus_core::Image { width: nb as u32, height: nb as u32, data },
                stderr: se,
                stats: img.stats,
            };
            let r = compare(name, &blocks, b, tol);
            println!("{name} {b}x{b}: {r:?}");
        }
    }
}

/// Not a check of the path tracer but of the real-time models, against the same reference: the
/// block errors of each light model under the `march` renderer, printed.
/// `cargo test --release -p nimbus-tests --test mitsuba models_vs_mitsuba -- --ignored --nocapture`
#[test]
#[ignore = "report: real-time light models against Mitsuba"]
fn models_vs_mitsuba() {
    let reg = Registry::builtin();
    let (s, cam) = scene(96);
    for (light, params) in [
        ("single", vec![]),
        ("single", vec![("sky", "none")]),
        ("mfs", vec![]),
        ("octaves", vec![]),
        ("escape", vec![]),
    ] {
        let mut p = Params::new();
        for (k, v) in &params {
            p.insert(k, Value::Text(v.to_string()));
        }
        let Ok(model) = reg.lights.create(light, &p) else {
            println!("{light} {params:?}: not available");
            continue;
        };
        let lv = model.compute(&s).unwrap();
        let r = reg.renderers.create("march", &Params::new()).unwrap();
        let img = r.render(&nimbus_render::RenderInput::new(&s, Some(&lv), &cam)).unwrap();
        let mut data = vec![[0.0f32; 4]; 144];
        for y in 0..96 {
            for x in 0..96 {
                let p = img.get(x, y);
                for c in 0..4 {
                    data[(y as usize / 8) * 12 + x as usize / 8][c] += p[c] / 64.0;
                }
            }
        }
        let blocks = PathImage {
            image: nimbus_core::Image { width: 12, height: 12, data },
            stderr: vec![0.0; 144],
            stats: Default::default(),
        };
        for reference in ["single", "full"] {
            let r = compare(reference, &blocks, 8, 0.0);
            println!(
                "march + {light} {params:?} vs Mitsuba {reference}: bias {:+.1} %, rms {:.1} % over {} blocks",
                r.bias * 100.0,
                r.rms_rel * 100.0,
                r.blocks
            );
        }
    }
}
