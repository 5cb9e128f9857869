//! Golden-image checks for renderer tests: compare a rendered image with a stored float32 EXR
//! reference within a tolerance; set `NIMBUS_BLESS=1` to (re)write the references
//! instead; on failure the actual image and a false-colour diff are written to
//! `$NIMBUS_GOLDEN_OUT` (default: `<temp dir>/nimbus-golden-failures/`) and named in the error.

use crate::{diff_image, read_exr, rel_rmse, write_exr, write_rgba8_png, ExrOptions, Mask};
use nimbus_core::{Error, Image, Result};
use std::path::{Path, PathBuf};

/// How far an image may stray from its reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoldenTolerance {
    /// Relative RMSE of RGB over all pixels.
    pub rel_rmse: f64,
    /// Largest absolute difference of alpha at any pixel.
    pub alpha_abs: f32,
}

impl Default for GoldenTolerance {
    fn default() -> Self {
        GoldenTolerance { rel_rmse: 1e-3, alpha_abs: 1e-3 }
    }
}

/// What a passing check measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoldenReport {
    pub rel_rmse: f64,
    pub alpha_abs: f32,
    /// The reference was (re)written instead of compared.
    pub updated: bool,
}

fn update_requested() -> bool {
    std::env::var("NIMBUS_BLESS").is_ok_and(|v| !v.is_empty() && v != "0")
}

fn failure_dir() -> PathBuf {
    std::env::var_os("NIMBUS_GOLDEN_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("nimbus-golden-failures"))
}

/// Compare `img` with the reference EXR at `reference` (or write it when `NIMBUS_BLESS`
/// is set).
pub fn check_golden(reference: &Path, img: &Image, tol: &GoldenTolerance) -> Result<GoldenReport> {
    check_golden_with(reference, img, tol, update_requested(), &failure_dir())
}

/// [`check_golden`] with the update flag and failure folder given explicitly.
pub fn check_golden_with(
    reference: &Path,
    img: &Image,
    tol: &GoldenTolerance,
    update: bool,
    failures: &Path,
) -> Result<GoldenReport> {
    if update {
        write_exr(reference, img, ExrOptions::default())?;
        return Ok(GoldenReport { rel_rmse: 0.0, alpha_abs: 0.0, updated: true });
    }
    if !reference.exists() {
        return Err(Error::new(format!("golden reference '{}' does not exist", reference.display()))
            .in_file(reference)
            .with_help("run the test with NIMBUS_BLESS=1 to create it, then review and commit it"));
    }
    let r = read_exr(reference)?;
    if (r.width, r.height) != (img.width, img.height) {
        return Err(Error::new(format!(
            "image is {}x{} but the golden reference is {}x{}",
            img.width, img.height, r.width, r.height
        ))
        .in_file(reference)
        .with_help("render at the reference's size, or regenerate it with NIMBUS_BLESS=1"));
    }
    let e = rel_rmse(img, &r, &Mask::all(r.width, r.height))?;
    let a = img.data.iter().zip(&r.data).map(|(p, q)| (p[3] - q[3]).abs()).fold(0f32, |m, d| {
        if d.is_nan() {
            f32::NAN
        } else {
            m.max(d)
        }
    });
    if e <= tol.rel_rmse && a <= tol.alpha_abs {
        return Ok(GoldenReport { rel_rmse: e, alpha_abs: a, updated: false });
    }
    let stem =
        reference.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "golden".into());
    let actual = failures.join(format!("{stem}.actual.exr"));
    let diff = failures.join(format!("{stem}.diff.png"));
    write_exr(&actual, img, ExrOptions::default())?;
    write_rgba8_png(&diff, &diff_image(img, &r)?, false)?;
    Err(Error::new(format!(
        "image differs from its golden reference: relative RMSE {e:.3e} (tolerance {:.1e}), largest alpha difference {a:.3e} (tolerance {:.1e}); wrote {} and {}",
        tol.rel_rmse,
        tol.alpha_abs,
        actual.display(),
        diff.display()
    ))
    .in_file(reference)
    .with_help("look at the diff image; if the change is intended, rerun with NIMBUS_BLESS=1 and commit the new reference"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_round_trip_pass_fail_and_update() {
        let d = std::env::temp_dir().join(format!("nimbus-output-golden-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let fails = d.join("failures");
        let reference = d.join("refs/scene.exr");
        let mut img = Image::new(16, 12);
        img.data.iter_mut().enumerate().for_each(|(i, p)| *p = [0.1 + i as f32 * 0.01, 0.2, 0.3, 0.5]);
        let tol = GoldenTolerance::default();
        // Missing reference: a clean error telling how to create it.
        let e = check_golden_with(&reference, &img, &tol, false, &fails).unwrap_err();
        assert!(e.help.as_deref().unwrap().contains("NIMBUS_BLESS"), "{e}");
        assert!(check_golden_with(&reference, &img, &tol, true, &fails).unwrap().updated);
        let ok = check_golden_with(&reference, &img, &tol, false, &fails).unwrap();
        assert_eq!((ok.rel_rmse, ok.alpha_abs, ok.updated), (0.0, 0.0, false));
        // Within tolerance.
        let mut near = img.clone();
        near.data[0][0] *= 1.0001;
        assert!(check_golden_with(&reference, &near, &tol, false, &fails).is_ok());
        // Outside: error naming both written files, which exist.
        let mut far = img.clone();
        far.data[5][1] += 1.0;
        let e = check_golden_with(&reference, &far, &tol, false, &fails).unwrap_err();
        assert!(e.message.contains("scene.diff.png") && e.message.contains("scene.actual.exr"), "{e}");
        assert!(fails.join("scene.diff.png").exists() && fails.join("scene.actual.exr").exists());
        let mut alpha = img.clone();
        alpha.data[2][3] = 0.9;
        assert!(check_golden_with(&reference, &alpha, &tol, false, &fails).is_err());
        assert!(check_golden_with(&reference, &Image::new(8, 8), &tol, false, &fails)
            .unwrap_err()
            .message
            .contains("8x8"));
        std::fs::remove_dir_all(&d).unwrap();
    }
}
