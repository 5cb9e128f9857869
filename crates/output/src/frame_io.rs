//! One call to write a frame in the format its name asks for: `.png` through the tone map (with
//! overlays, if any), `.exr` unchanged (overlays are never drawn into the measurement).

use crate::{
    draw_overlays, tonemap, write_exr, write_rgba8_png, ExrOptions, OverlayInfo, OverlaySpec, ToneMap,
};
use nimbus_core::{Error, Image, Result};
use std::path::Path;

/// Output file format, chosen by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Png,
    Exr,
}

impl Format {
    pub fn from_path(path: &Path) -> Result<Format> {
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
        match ext.as_deref() {
            Some("png") => Ok(Format::Png),
            Some("exr") => Ok(Format::Exr),
            _ => Err(Error::new(format!("cannot tell the image format of '{}'", path.display()))
                .in_file(path)
                .with_help("end the file name in .png (tone-mapped, 8-bit) or .exr (linear float)")),
        }
    }
}

/// How frames are written.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameOptions {
    pub tonemap: ToneMap,
    /// PNG: store alpha (RGBA) instead of RGB.
    pub with_alpha: bool,
    pub exr: ExrOptions,
    /// PNG only.
    pub overlays: OverlaySpec,
}

/// Write `img` to `path` atomically in the format of its extension; overlays are drawn on PNGs
/// when `info` is given and `opts.overlays` asks for any.
pub fn write_frame(path: &Path, img: &Image, opts: &FrameOptions, info: Option<&OverlayInfo>) -> Result<()> {
    match Format::from_path(path)? {
        Format::Exr => write_exr(path, img, opts.exr),
        Format::Png => {
            let mut d = tonemap(img, &opts.tonemap).map_err(|e| e.in_file(path))?;
            if let (Some(info), true) = (info, opts.overlays.any()) {
                draw_overlays(&mut d, &opts.overlays, info).map_err(|e| e.in_file(path))?;
            }
            write_rgba8_png(path, &d, opts.with_alpha)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{read_exr, read_png, FramePattern};

    #[test]
    fn writes_by_extension_and_resumes_by_existence() {
        let d = std::env::temp_dir().join(format!("nimbus-output-frameio-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let mut img = Image::new(6, 4);
        img.data.iter_mut().enumerate().for_each(|(i, p)| *p = [i as f32 * 0.1, 0.5, 0.25, 1.0]);
        for pat in ["f_##.png", "f_%03d.exr"] {
            let fp = FramePattern::parse(&format!("{}/{pat}", d.display())).unwrap();
            for f in [0, 2] {
                write_frame(&fp.path(f), &img, &FrameOptions::default(), None).unwrap();
            }
            assert_eq!(fp.missing(0..4), vec![1, 3]);
        }
        assert_eq!(read_exr(&d.join("f_002.exr")).unwrap(), img);
        assert_eq!(read_png(&d.join("f_02.png")).unwrap().width, 6);
        let e = write_frame(&d.join("f.jpg"), &img, &FrameOptions::default(), None).unwrap_err();
        assert!(e.to_string().contains("f.jpg") && e.help.is_some());
        let leftovers = std::fs::read_dir(&d)
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with(".tmp"))
            .count();
        assert_eq!(leftovers, 0);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
