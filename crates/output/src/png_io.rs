//! PNG output of the display image: 8-bit sRGB, RGB or RGBA (straight alpha), written atomically.
//!
//! The colour written is the tone-mapped framebuffer colour as it is; with alpha, A is the
//! framebuffer's alpha. A framebuffer that includes the sky background therefore gives an
//! opaque-looking PNG whose A marks the cloud; render with a black background to get a cloud
//! layer for compositing (its colour is then premultiplied by coverage).

use crate::{check_image, tonemap, RgbaImage8, ToneMap};
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use nimbus_core::{fsio, Error, Image, Result};
use std::path::Path;

/// Encode an 8-bit image as PNG bytes, as RGBA or (dropping alpha) RGB.
pub fn encode_rgba8_png(img: &RgbaImage8, with_alpha: bool) -> Result<Vec<u8>> {
    if img.width == 0 || img.height == 0 {
        return Err(Error::new(format!("cannot write a PNG of an empty {}x{} image", img.width, img.height))
            .with_help("give the camera a width and height of at least 1 pixel"));
    }
    let mut out = Vec::new();
    let enc = PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive);
    let res = if with_alpha {
        enc.write_image(&img.data, img.width, img.height, ExtendedColorType::Rgba8)
    } else {
        let rgb: Vec<u8> = img.data.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
        enc.write_image(&rgb, img.width, img.height, ExtendedColorType::Rgb8)
    };
    res.map_err(|e| Error::new(format!("cannot encode the PNG image: {e}")))?;
    Ok(out)
}

/// Tone-map and encode the framebuffer as PNG bytes.
pub fn encode_png(img: &Image, tm: &ToneMap, with_alpha: bool) -> Result<Vec<u8>> {
    check_image(img, "write a PNG of")?;
    encode_rgba8_png(&tonemap(img, tm)?, with_alpha)
}

/// Tone-map `img` and write it to `path` as PNG, atomically.
pub fn write_png(path: &Path, img: &Image, tm: &ToneMap, with_alpha: bool) -> Result<()> {
    let bytes = encode_png(img, tm, with_alpha).map_err(|e| e.in_file(path))?;
    fsio::write_atomic(path, &bytes)
}

/// Write an 8-bit image (e.g. with overlays drawn on it) to `path` as PNG, atomically.
pub fn write_rgba8_png(path: &Path, img: &RgbaImage8, with_alpha: bool) -> Result<()> {
    let bytes = encode_rgba8_png(img, with_alpha).map_err(|e| e.in_file(path))?;
    fsio::write_atomic(path, &bytes)
}

/// Read a PNG (any bit depth or colour type) as 8-bit RGBA; opaque files read with A = 255.
pub fn read_png(path: &Path) -> Result<RgbaImage8> {
    let bytes = fsio::read(path)?;
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .map_err(|e| {
            Error::new(format!("not a readable PNG image: {e}"))
                .in_file(path)
                .with_help("give a valid PNG file")
        })?
        .to_rgba8();
    let (w, h) = img.dimensions();
    RgbaImage8::from_raw(w, h, img.into_raw())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{srgb_encode, Curve, Exposure};

    fn tmpdir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("nimbus-output-png-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn leftovers(d: &Path) -> Vec<String> {
        std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect()
    }

    #[test]
    fn png_reads_back_the_values_written() {
        let d = tmpdir("rt");
        let mut img = Image::new(19, 7);
        for y in 0..7 {
            for x in 0..19 {
                let v = x as f32 / 18.0;
                img.set(x, y, [v, v * v, 1.0 - v, y as f32 / 6.0]);
            }
        }
        let tm = ToneMap { exposure: Exposure::Ev(0.0), curve: Curve::Linear };
        for with_alpha in [true, false] {
            let p = d.join(format!("a{with_alpha}.png"));
            write_png(&p, &img, &tm, with_alpha).unwrap();
            let back = read_png(&p).unwrap();
            assert_eq!((back.width, back.height), (19, 7));
            for y in 0..7 {
                for x in 0..19 {
                    let q = img.get(x, y);
                    let a = if with_alpha { (q[3] * 255.0).round() as u8 } else { 255 };
                    assert_eq!(back.get(x, y), [srgb_encode(q[0]), srgb_encode(q[1]), srgb_encode(q[2]), a]);
                }
            }
        }
        assert!(leftovers(&d).is_empty());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn unwritable_destinations_fail_cleanly_without_temp_files() {
        let d = tmpdir("bad");
        let img = Image::new(4, 4);
        let tm = ToneMap::default();
        // The parent "folder" is a file: the folder cannot be created.
        let file = d.join("plain-file");
        std::fs::write(&file, b"x").unwrap();
        let target = file.join("frame.png");
        let e = write_png(&target, &img, &tm, false).unwrap_err();
        assert!(e.to_string().contains("plain-file"), "{e}");
        assert!(e.help.is_some());
        // The target is an existing folder: the temporary file is written, the rename fails,
        // and the temporary is removed.
        let dir_target = d.join("taken.png");
        std::fs::create_dir(&dir_target).unwrap();
        std::fs::write(dir_target.join("inside"), b"x").unwrap();
        let e = write_png(&dir_target, &img, &tm, false).unwrap_err();
        assert!(e.to_string().contains("taken.png"), "{e}");
        assert!(leftovers(&d).is_empty(), "{:?}", leftovers(&d));
        // Empty images.
        let e = write_png(&d.join("e.png"), &Image::new(5, 0), &tm, true).unwrap_err();
        assert!(e.message.contains("empty") && e.to_string().contains("e.png"), "{e}");
        assert!(!d.join("e.png").exists());
        // Not a PNG.
        std::fs::write(d.join("junk.png"), b"junk").unwrap();
        assert!(read_png(&d.join("junk.png")).unwrap_err().to_string().contains("junk.png"));
        std::fs::remove_dir_all(&d).unwrap();
    }
}
