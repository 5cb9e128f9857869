//! OpenEXR output of the linear framebuffer, unchanged: channels R, G, B, A (A = 1 − transmittance),
//! float32 by default or half on request, ZIP (16 scanlines) lossless compression, one layer.
//!
//! Values are written as they are, NaN and infinities included: the EXR is the measurement, and
//! hiding a renderer's NaN there would hide a bug (the PNG path clamps them instead).
//! Reading accepts any RGB EXR; a file without an A channel (Mitsuba's) reads with A = 1, and
//! [`read_exr_info`] says whether A was present.

use crate::check_image;
#[allow(unused_imports)]
use exr::prelude::traits::*;
use exr::prelude::{
    f16, Blocks, Compression, Encoding, Image as ExrImage, Layer, LayerAttributes, LineOrder, RgbaChannels,
    SpecificChannels, Vec2,
};
use nimbus_core::{fsio, geom::check_memory, Error, Image, Result};
use std::io::Cursor;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ExrOptions {
    /// Store half floats (16 bit) instead of float32: half the size, ~3 significant digits,
    /// values above 65504 become infinite.
    pub half: bool,
    pub compression: ExrCompression,
}

/// Lossless EXR compression. Measured at 512×512 float32 on this machine (see
/// bench-notes/output.md): ZIP ≈ 45 ms for ~35 % of the raw size, RLE ≈ 7–10 ms for ~90 %,
/// none ≈ 3 ms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExrCompression {
    /// ZIP over blocks of 16 scanlines: small files, the usual choice.
    #[default]
    Zip,
    /// Run-length: fast, compresses only flat regions (the sky).
    Rle,
    /// Uncompressed: fastest to write, 16 bytes per pixel.
    None,
}

impl ExrCompression {
    pub fn parse(s: &str) -> Result<ExrCompression> {
        match s.trim().to_ascii_lowercase().as_str() {
            "zip" => Ok(ExrCompression::Zip),
            "rle" => Ok(ExrCompression::Rle),
            "none" | "uncompressed" => Ok(ExrCompression::None),
            _ => {
                Err(Error::new(format!("'{s}' is not an EXR compression"))
                    .with_help("choose zip, rle or none"))
            }
        }
    }

    fn encoding(self) -> Encoding {
        let compression = match self {
            ExrCompression::Zip => Compression::ZIP16,
            ExrCompression::Rle => Compression::RLE,
            ExrCompression::None => Compression::Uncompressed,
        };
        Encoding { compression, blocks: Blocks::ScanLines, line_order: LineOrder::Increasing }
    }
}

/// What [`read_exr_info`] learnt about the file besides its pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExrInfo {
    /// The file had an A channel; without one A was set to 1.
    pub has_alpha: bool,
}

/// Encode the image as EXR bytes.
///
/// Compression runs on the calling thread: the exr crate's parallel mode builds a new thread pool
/// per image, which measured 4–7× slower than serial on this loaded 2-core machine
/// (bench-notes/output.md) and would compete with the renderer's pool.
pub fn encode_exr(img: &Image, opts: ExrOptions) -> Result<Vec<u8>> {
    check_image(img, "write an EXR of")?;
    let (w, h) = (img.width as usize, img.height as usize);
    let px = |p: Vec2<usize>| img.data[p.y() * w + p.x()];
    let mut out = Cursor::new(Vec::new());
    let attrs = LayerAttributes::named("nimbus");
    let result = if opts.half {
        let layer = Layer::new(
            (w, h),
            attrs,
            opts.compression.encoding(),
            SpecificChannels::rgba(|p: Vec2<usize>| {
                let [r, g, b, a] = px(p);
                (f16::from_f32(r), f16::from_f32(g), f16::from_f32(b), f16::from_f32(a))
            }),
        );
        ExrImage::from_layer(layer).write().non_parallel().to_buffered(&mut out)
    } else {
        let layer = Layer::new(
            (w, h),
            attrs,
            opts.compression.encoding(),
            SpecificChannels::rgba(|p: Vec2<usize>| {
                let [r, g, b, a] = px(p);
                (r, g, b, a)
            }),
        );
        ExrImage::from_layer(layer).write().non_parallel().to_buffered(&mut out)
    };
    result.map_err(|e| Error::new(format!("cannot encode the EXR image: {e}")))?;
    Ok(out.into_inner())
}

/// Write `img` to `path` as EXR, atomically.
pub fn write_exr(path: &Path, img: &Image, opts: ExrOptions) -> Result<()> {
    let bytes = encode_exr(img, opts).map_err(|e| e.in_file(path))?;
    fsio::write_atomic(path, &bytes)
}

/// Read the first RGB(A) layer of an EXR file as linear float32 (half and uint channels are
/// converted); A = 1 when the file has none.
pub fn read_exr(path: &Path) -> Result<Image> {
    read_exr_info(path).map(|(img, _)| img)
}

/// [`read_exr`], also telling whether the file had alpha.
pub fn read_exr_info(path: &Path) -> Result<(Image, ExrInfo)> {
    let bytes = fsio::read(path)?;
    decode_exr(&bytes).map_err(|e| e.in_file(path))
}

/// Decode EXR bytes (see [`read_exr`]).
pub fn decode_exr(bytes: &[u8]) -> Result<(Image, ExrInfo)> {
    // Refuse absurd sizes from a corrupt header before the decoder allocates them.
    let meta = exr::meta::MetaData::read_from_buffered(Cursor::new(bytes), false)
        .map_err(|e| bad_exr(format!("{e}")))?;
    for h in &meta.headers {
        let s = h.layer_size;
        check_memory(
            (s.width() as u64).saturating_mul(s.height() as u64).saturating_mul(16),
            "the EXR image",
        )?;
    }
    let has = |name: &str| {
        meta.headers.first().is_some_and(|h| h.channels.list.iter().any(|c| c.name.eq_case_insensitive(name)))
    };
    let has_alpha = has("A");
    if !has("R") && has("Y") {
        return decode_grey(bytes).map(|img| (img, ExrInfo { has_alpha }));
    }
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .rgba_channels(
            |size: Vec2<usize>, _: &RgbaChannels| Image::new(size.width() as u32, size.height() as u32),
            |img: &mut Image, p: Vec2<usize>, (r, g, b, a): (f32, f32, f32, f32)| {
                let w = img.width as usize;
                img.data[p.y() * w + p.x()] = [r, g, b, a];
            },
        )
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| bad_exr(format!("{e}")))?;
    let img = image.layer_data.channel_data.pixels;
    if img.width == 0 || img.height == 0 {
        return Err(bad_exr("the image is empty".into()));
    }
    Ok((img, ExrInfo { has_alpha }))
}

/// A luminance-only (Y, optional A) EXR as grey RGB.
fn decode_grey(bytes: &[u8]) -> Result<Image> {
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .specific_channels()
        .required("Y")
        .optional("A", 1.0f32)
        .collect_pixels(
            |size: Vec2<usize>, _| Image::new(size.width() as u32, size.height() as u32),
            |img: &mut Image, p: Vec2<usize>, (y, a): (f32, f32)| {
                let w = img.width as usize;
                img.data[p.y() * w + p.x()] = [y, y, y, a];
            },
        )
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| bad_exr(format!("{e}")))?;
    let img = image.layer_data.channel_data.pixels;
    if img.width == 0 || img.height == 0 {
        return Err(bad_exr("the image is empty".into()));
    }
    Ok(img)
}

fn bad_exr(why: String) -> Error {
    Error::new(format!("not a readable RGB EXR image: {why}"))
        .with_help("give an OpenEXR file with R, G and B channels, or a grey Y channel (A optional)")
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    fn tmpdir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("nimbus-output-exr-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn random_image(w: u32, h: u32, seed: u64) -> Image {
        let mut rng = SplitMix64::new(seed);
        let mut img = Image::new(w, h);
        for p in img.data.iter_mut() {
            // Bit patterns spanning many magnitudes, plus alpha in [0, 1].
            let mag = 10f32.powf(rng.next_f32() * 12.0 - 6.0);
            *p = [mag * rng.next_f32(), rng.next_f32(), -rng.next_f32() * mag, rng.next_f32()];
        }
        img
    }

    #[test]
    fn float32_round_trip_is_bit_exact() {
        let d = tmpdir("f32");
        let mut img = random_image(37, 23, 1);
        img.data[0] = [f32::NAN, f32::INFINITY, -0.0, f32::MIN_POSITIVE / 8.0];
        let p = d.join("a.exr");
        write_exr(&p, &img, ExrOptions::default()).unwrap();
        let (back, info) = read_exr_info(&p).unwrap();
        assert!(info.has_alpha);
        assert_eq!((back.width, back.height), (37, 23));
        for (a, b) in img.data.iter().zip(&back.data) {
            for c in 0..4 {
                assert_eq!(a[c].to_bits(), b[c].to_bits());
            }
        }
        let names: Vec<_> = std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1, "temporary files left: {names:?}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn every_compression_round_trips_deterministically() {
        let img = random_image(300, 230, 9);
        for compression in [ExrCompression::Zip, ExrCompression::Rle, ExrCompression::None] {
            for half in [false, true] {
                let o = ExrOptions { half, compression };
                let serial = encode_exr(&img, o).unwrap();
                assert_eq!(serial, encode_exr(&img, o).unwrap(), "{o:?}");
                let (back, _) = decode_exr(&serial).unwrap();
                if !half {
                    assert_eq!(back, img);
                }
            }
        }
        assert_eq!(ExrCompression::parse("RLE").unwrap(), ExrCompression::Rle);
        assert!(ExrCompression::parse("jpeg").is_err());
    }

    #[test]
    fn half_round_trip_within_half_precision() {
        let d = tmpdir("half");
        let img = random_image(16, 9, 2);
        let p = d.join("h.exr");
        write_exr(&p, &img, ExrOptions { half: true, ..Default::default() }).unwrap();
        let back = read_exr(&p).unwrap();
        for (a, b) in img.data.iter().zip(&back.data) {
            for c in 0..4 {
                let (x, y) = (a[c], b[c]);
                if x.abs() > 65504.0 {
                    assert!(y.is_infinite() && y.signum() == x.signum());
                } else if x.abs() < 6.1e-5 {
                    assert!((x - y).abs() <= 6.0e-8, "{x} vs {y}"); // subnormal half spacing
                } else {
                    assert!((x - y).abs() <= x.abs() * 2f32.powi(-11), "{x} vs {y}");
                }
            }
        }
        assert!(
            std::fs::metadata(&p).unwrap().len()
                < encode_exr(&img, ExrOptions::default()).unwrap().len() as u64
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn reads_mitsuba_rgb_without_alpha() {
        let Some(dir) = crate::mitsuba_dir() else {
            eprintln!("skipping: Mitsuba reference images not present");
            return;
        };
        let p = dir.join("full.exr");
        let (img, info) = read_exr_info(&p).unwrap();
        assert!(!info.has_alpha);
        assert_eq!((img.width, img.height), (96, 96));
        assert!(img.data.iter().all(|q| q[3] == 1.0 && q[0].is_finite() && q[0] >= 0.0));
        // Grey: R = G = B; the background is the ambient 0.08 in the corners.
        let c = img.get(0, 0);
        assert!(c[0] == c[1] && c[1] == c[2]);
        assert!((c[0] - 0.08).abs() < 0.02, "{c:?}");
    }

    #[test]
    fn reads_grey_y_channel_as_rgb() {
        use exr::prelude::{Image as ExrImage, WritableImage};
        let d = tmpdir("grey");
        let p = d.join("y.exr");
        let pixels = SpecificChannels::build()
            .with_channel("Y")
            .with_pixel_fn(|q: Vec2<usize>| (q.x() as f32 * 0.5 + q.y() as f32,));
        ExrImage::from_channels((5, 3), pixels).write().to_file(&p).unwrap();
        let (img, info) = read_exr_info(&p).unwrap();
        assert!(!info.has_alpha);
        assert_eq!((img.width, img.height), (5, 3));
        assert_eq!(img.get(4, 2), [4.0, 4.0, 4.0, 1.0]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn bad_inputs_are_clean_errors() {
        let d = tmpdir("bad");
        let e = write_exr(&d.join("z.exr"), &Image::new(0, 4), ExrOptions::default()).unwrap_err();
        assert!(e.message.contains("empty") && e.location.is_some(), "{e}");
        let junk = d.join("junk.exr");
        std::fs::write(&junk, b"not an exr at all").unwrap();
        let e = read_exr(&junk).unwrap_err();
        assert!(e.to_string().contains("junk.exr"), "{e}");
        let e = read_exr(&d.join("missing.exr")).unwrap_err();
        assert!(e.to_string().contains("missing.exr"), "{e}");
        // Truncated file.
        let good = encode_exr(&random_image(8, 8, 3), ExrOptions::default()).unwrap();
        std::fs::write(&junk, &good[..good.len() / 2]).unwrap();
        assert!(read_exr(&junk).is_err());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
