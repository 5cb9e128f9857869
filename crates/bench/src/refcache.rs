//! Converged path-traced references, computed once and cached on disk keyed by the scene's
//! content hash and the reference settings, so `bench pareto` pays for them only once.
//!
//! Layout under the cache folder, for key `K` (16 hex digits):
//! `K.npy` — float32 (H, W, 4) linear RGBA; `K_stderr.npy` — float32 (H, W) per-pixel standard
//! error of the luminance; `K.json` — how it was made (scene name, spp, seconds, noise).

use nimbus_core::{fsio, npy, Error, Image, Result};
use serde_json::json;
use std::path::{Path, PathBuf};

/// A reference image with its own noise estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    pub image: Image,
    /// Per-pixel standard error (same units as the image), row-major.
    pub stderr: Vec<f32>,
    pub spp: u32,
    /// Seconds it took to compute (when it was computed, not loaded).
    pub seconds: f64,
    /// Whether it came from the cache.
    pub cached: bool,
}

impl Reference {
    /// Relative noise over the cloud: sqrt(Σ se² / Σ L²) over pixels where `mask` holds — the
    /// floor under which a relative RMSE against this reference means nothing.
    pub fn rel_noise(&self, mask: &[bool]) -> f64 {
        let (mut se2, mut l2) = (0.0f64, 0.0f64);
        for ((p, s), m) in self.image.data.iter().zip(&self.stderr).zip(mask) {
            if *m {
                let l = (p[0] + p[1] + p[2]) as f64 / 3.0;
                se2 += (*s as f64).powi(2);
                l2 += l * l;
            }
        }
        if l2 > 0.0 {
            (se2 / l2).sqrt()
        } else {
            0.0
        }
    }
}

/// Cache key of a scene hash and the settings that change a reference.
pub fn key(scene_hash: u64, settings: &str) -> String {
    let mut h = scene_hash;
    for b in settings.bytes() {
        h = nimbus_core::rng::mix64(h ^ b as u64);
    }
    format!("{h:016x}")
}

fn paths(dir: &Path, key: &str) -> (PathBuf, PathBuf, PathBuf) {
    (dir.join(format!("{key}.npy")), dir.join(format!("{key}_stderr.npy")), dir.join(format!("{key}.json")))
}

/// Load the reference `key` from `dir`, or compute it with `compute` (image, stderr, spp) and
/// store it. A damaged cache entry is recomputed, never trusted.
pub fn load_or_compute(
    dir: &Path,
    key: &str,
    label: &str,
    compute: impl FnOnce() -> Result<(Image, Vec<f32>, u32)>,
) -> Result<Reference> {
    if let Some(r) = load(dir, key) {
        return Ok(r);
    }
    let t0 = std::time::Instant::now();
    let (image, stderr, spp) = compute()?;
    let seconds = t0.elapsed().as_secs_f64();
    if stderr.len() != image.data.len() {
        return Err(Error::new(format!(
            "reference '{label}': {} standard errors for {} pixels",
            stderr.len(),
            image.data.len()
        )));
    }
    let r = Reference { image, stderr, spp, seconds, cached: false };
    store(dir, key, label, &r)?;
    Ok(r)
}

fn load(dir: &Path, key: &str) -> Option<Reference> {
    let (img_p, se_p, meta_p) = paths(dir, key);
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(&meta_p).ok()?).ok()?;
    let a = npy::read(&img_p).ok()?;
    let s = npy::read(&se_p).ok()?;
    let (h, w) = match a.shape.as_slice() {
        [h, w, 4] => (*h, *w),
        _ => return None,
    };
    if s.shape != [h, w] || a.dtype != npy::Dtype::F32 || s.dtype != npy::Dtype::F32 {
        return None;
    }
    let vals = f32s(&a.data)?;
    let stderr = f32s(&s.data)?;
    if vals.len() != h * w * 4 || stderr.len() != h * w {
        return None;
    }
    let mut image = Image::new(w as u32, h as u32);
    for (p, c) in image.data.iter_mut().zip(vals.chunks_exact(4)) {
        *p = [c[0], c[1], c[2], c[3]];
    }
    Some(Reference {
        image,
        stderr,
        spp: meta["spp"].as_u64()? as u32,
        seconds: meta["seconds"].as_f64().unwrap_or(0.0),
        cached: true,
    })
}

fn f32s(bytes: &[u8]) -> Option<Vec<f32>> {
    (bytes.len() % 4 == 0)
        .then(|| bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

fn store(dir: &Path, key: &str, label: &str, r: &Reference) -> Result<()> {
    let (img_p, se_p, meta_p) = paths(dir, key);
    let (w, h) = (r.image.width as usize, r.image.height as usize);
    let flat: Vec<f32> = r.image.data.iter().flatten().copied().collect();
    npy::write_f32(&img_p, &[h, w, 4], &flat)?;
    npy::write_f32(&se_p, &[h, w], &r.stderr)?;
    let meta = json!({ "scene": label, "spp": r.spp, "seconds": r.seconds, "width": w, "height": h });
    // The metadata goes last: an entry without it is incomplete and is recomputed.
    fsio::write_atomic(&meta_p, serde_json::to_string_pretty(&meta).expect("json").as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn computes_once_then_loads_bit_exactly() {
        let dir = std::env::temp_dir().join(format!("nimbus-refcache-{}", std::process::id()));
        let mut img = Image::new(3, 2);
        for (n, p) in img.data.iter_mut().enumerate() {
            *p = [n as f32 * 0.5, 1.0 / (n as f32 + 1.0), 3.0, 0.25];
        }
        let se: Vec<f32> = (0..6).map(|n| n as f32 * 0.01).collect();
        let k = key(42, "full spp=64");
        assert_ne!(k, key(42, "full spp=65"));
        let mut calls = 0;
        let a = load_or_compute(&dir, &k, "t", || {
            calls += 1;
            Ok((img.clone(), se.clone(), 64))
        })
        .unwrap();
        assert!(!a.cached);
        let b = load_or_compute(&dir, &k, "t", || panic!("must come from the cache")).unwrap();
        assert!(b.cached && calls == 1);
        assert_eq!((b.image, b.stderr, b.spp), (img, se, 64));
        // A damaged entry is recomputed.
        std::fs::write(dir.join(format!("{k}.npy")), b"junk").unwrap();
        let c = load_or_compute(&dir, &k, "t", || Ok((Image::new(3, 2), vec![0.0; 6], 8))).unwrap();
        assert!(!c.cached && c.spp == 8);
        // A mismatched stderr is an error, not a panic.
        assert!(load_or_compute(&dir, "other", "t", || Ok((Image::new(2, 2), vec![0.0; 3], 1))).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn noise_is_relative_to_the_signal() {
        let mut img = Image::new(2, 1);
        img.data = vec![[2.0, 2.0, 2.0, 1.0], [100.0, 100.0, 100.0, 0.0]];
        let r = Reference { image: img, stderr: vec![0.2, 50.0], spp: 1, seconds: 0.0, cached: false };
        assert!((r.rel_noise(&[true, false]) - 0.1).abs() < 1e-6);
        assert_eq!(r.rel_noise(&[false, false]), 0.0);
    }
}
