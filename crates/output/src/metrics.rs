//! Image error metrics for `nimbus bench pareto` and golden tests. `a` is the image under test,
//! `r` the reference; sums run over the RGB channels of the pixels in a [`Mask`] (by default the
//! cloud: pixels where either image's alpha exceeds a threshold), in double precision.
//!
//! - relative RMSE: `sqrt(Σ (a − r)²) / sqrt(Σ r²)` — the RMS error as a fraction of the
//!   reference's RMS level, so 0.1 means "10 % error";
//! - mean bias: `Σ (a − r) / Σ r` — a uniform 10 % overestimate gives +0.1;
//! - block error: the relative RMSE of k×k block means (over blocks holding a masked pixel),
//!   which averages out per-pixel path-tracer noise;
//! - SSIM (Wang, Bovik, Sheikh, Simoncelli 2004) on the display luminance: both images through
//!   the same tone map (exposure resolved on the reference) and the sRGB OETF, Y = Rec. 709
//!   weights, dynamic range L = 1, C1 = (0.01 L)², C2 = (0.03 L)², an 11×11 Gaussian window
//!   (σ = 1.5) or an 8×8 box, averaged over all window positions inside the image (or those whose
//!   centre pixel is in the mask).
//!
//! Non-finite pixels propagate: a NaN in the image under test gives a NaN metric, never a panic.

use crate::tonemap::{luminance, srgb_encode, srgb_oetf};
use crate::{RgbaImage8, ToneMap};
use nimbus_core::{Error, Image, Result};

/// Which pixels a metric looks at.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    pub on: Vec<bool>,
}

impl Mask {
    pub fn all(width: u32, height: u32) -> Mask {
        Mask { width, height, on: vec![true; width as usize * height as usize] }
    }

    /// Pixels whose alpha exceeds `threshold`.
    pub fn from_alpha(img: &Image, threshold: f32) -> Mask {
        Mask { width: img.width, height: img.height, on: img.data.iter().map(|p| p[3] > threshold).collect() }
    }

    /// Pixels where either image's alpha exceeds `threshold` (the cloud of either).
    pub fn either(a: &Image, b: &Image, threshold: f32) -> Result<Mask> {
        check_same(a, b)?;
        Ok(Mask {
            width: a.width,
            height: a.height,
            on: a.data.iter().zip(&b.data).map(|(p, q)| p[3] > threshold || q[3] > threshold).collect(),
        })
    }

    pub fn count(&self) -> usize {
        self.on.iter().filter(|&&m| m).count()
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> bool {
        self.on[y * self.width as usize + x]
    }
}

fn check_same(a: &Image, b: &Image) -> Result<()> {
    if a.width != b.width || a.height != b.height {
        return Err(Error::new(format!(
            "cannot compare a {}x{} image with a {}x{} reference",
            a.width, a.height, b.width, b.height
        ))
        .with_help("render at the reference's resolution"));
    }
    let n = a.width as usize * a.height as usize;
    if a.data.len() != n || b.data.len() != n {
        return Err(Error::new("an image's pixel buffer does not match its size"));
    }
    if n == 0 {
        return Err(Error::new("cannot compare empty images"));
    }
    Ok(())
}

fn check_mask(a: &Image, m: &Mask) -> Result<()> {
    if m.width != a.width || m.height != a.height || m.on.len() != a.data.len() {
        return Err(Error::new(format!(
            "the {}x{} mask does not fit the {}x{} image",
            m.width, m.height, a.width, a.height
        )));
    }
    if m.count() == 0 {
        return Err(Error::new("the comparison mask is empty: neither image has any cloud")
            .with_help("lower the alpha threshold, or compare over the whole image"));
    }
    Ok(())
}

/// Σ (a − r)² and Σ r² over the masked RGB channels.
fn sq_sums(a: &Image, r: &Image, m: &Mask) -> (f64, f64) {
    let (mut e, mut n) = (0.0, 0.0);
    for ((p, q), &on) in a.data.iter().zip(&r.data).zip(&m.on) {
        if on {
            for c in 0..3 {
                let d = p[c] as f64 - q[c] as f64;
                e += d * d;
                n += q[c] as f64 * q[c] as f64;
            }
        }
    }
    (e, n)
}

fn ratio(num: f64, den: f64) -> f64 {
    if den > 0.0 {
        num / den
    } else if num == 0.0 {
        0.0
    } else {
        f64::INFINITY
    }
}

/// Relative RMSE of `a` against the reference `r` over `mask` (0 for identical images; ∞ when the
/// reference is black there but `a` is not).
pub fn rel_rmse(a: &Image, r: &Image, mask: &Mask) -> Result<f64> {
    check_same(a, r)?;
    check_mask(a, mask)?;
    let (e, n) = sq_sums(a, r, mask);
    Ok(ratio(e, n).sqrt())
}

/// Relative mean bias `Σ(a − r) / Σ r` over `mask`.
pub fn bias(a: &Image, r: &Image, mask: &Mask) -> Result<f64> {
    check_same(a, r)?;
    check_mask(a, mask)?;
    let (mut d, mut s) = (0.0, 0.0);
    for ((p, q), &on) in a.data.iter().zip(&r.data).zip(&mask.on) {
        if on {
            for c in 0..3 {
                d += p[c] as f64 - q[c] as f64;
                s += q[c] as f64;
            }
        }
    }
    Ok(if s != 0.0 {
        d / s.abs()
    } else if d == 0.0 {
        0.0
    } else {
        f64::INFINITY.copysign(d)
    })
}

/// Means of the k×k blocks of an image (partial blocks at the right and bottom edges dropped).
#[derive(Debug, Clone, PartialEq)]
pub struct BlockMeans {
    pub k: u32,
    /// Blocks across and down.
    pub bw: u32,
    pub bh: u32,
    /// `bw·bh` RGBA means, row-major.
    pub means: Vec<[f64; 4]>,
}

/// k×k block means of `img`.
pub fn block_means(img: &Image, k: u32) -> Result<BlockMeans> {
    if k == 0 || k > img.width || k > img.height {
        return Err(Error::new(format!("block size {k} does not fit a {}x{} image", img.width, img.height))
            .with_help("choose a block size between 1 and the image's smaller side"));
    }
    let (bw, bh) = (img.width / k, img.height / k);
    let mut means = vec![[0f64; 4]; (bw * bh) as usize];
    for y in 0..bh * k {
        for x in 0..bw * k {
            let p = img.get(x, y);
            let m = &mut means[((y / k) * bw + x / k) as usize];
            for c in 0..4 {
                m[c] += p[c] as f64;
            }
        }
    }
    let inv = 1.0 / (k as f64 * k as f64);
    for m in &mut means {
        for v in m.iter_mut() {
            *v *= inv;
        }
    }
    Ok(BlockMeans { k, bw, bh, means })
}

/// Relative RMSE of k×k block means over the blocks that hold at least one masked pixel.
pub fn block_rel_error(a: &Image, r: &Image, k: u32, mask: &Mask) -> Result<f64> {
    check_same(a, r)?;
    check_mask(a, mask)?;
    let (ba, br) = (block_means(a, k)?, block_means(r, k)?);
    let (mut e, mut n, mut used) = (0.0, 0.0, 0usize);
    for by in 0..ba.bh {
        for bx in 0..ba.bw {
            let any =
                (0..k).any(|dy| (0..k).any(|dx| mask.at((bx * k + dx) as usize, (by * k + dy) as usize)));
            if !any {
                continue;
            }
            used += 1;
            let i = (by * ba.bw + bx) as usize;
            for c in 0..3 {
                let d = ba.means[i][c] - br.means[i][c];
                e += d * d;
                n += br.means[i][c] * br.means[i][c];
            }
        }
    }
    if used == 0 {
        return Err(Error::new(format!("no whole {k}x{k} block holds a masked pixel"))
            .with_help("use a smaller block size"));
    }
    Ok(ratio(e, n).sqrt())
}

/// The SSIM window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SsimWindow {
    /// 11×11 circular-symmetric Gaussian, σ = 1.5 (Wang et al. 2004, the standard choice).
    #[default]
    Gaussian11,
    /// 8×8 uniform window (Wang et al. 2004's first variant).
    Box8,
}

impl SsimWindow {
    /// Normalised 1D weights; the 2D window is their outer product.
    pub fn weights(&self) -> Vec<f64> {
        match self {
            SsimWindow::Box8 => vec![1.0 / 8.0; 8],
            SsimWindow::Gaussian11 => {
                let g: Vec<f64> =
                    (0..11).map(|i| (-((i as f64 - 5.0).powi(2)) / (2.0 * 1.5 * 1.5)).exp()).collect();
                let s: f64 = g.iter().sum();
                g.into_iter().map(|v| v / s).collect()
            }
        }
    }
}

/// Display luminance of each pixel: Y of the sRGB-encoded tone-mapped colour, in [0, 1].
fn display_luma(img: &Image, tm: &ToneMap, m: f32) -> Vec<f64> {
    img.data
        .iter()
        .map(|p| {
            let e = |c: f32| srgb_oetf(tm.display(m, c));
            let q = [e(p[0]), e(p[1]), e(p[2]), 0.0];
            if p[..3].iter().any(|c| c.is_nan()) {
                f64::NAN
            } else {
                luminance(q) as f64
            }
        })
        .collect()
}

/// Filter `v` (w×h) with the separable window `g`, keeping only positions where the window fits.
fn filter_valid(v: &[f64], w: usize, h: usize, g: &[f64]) -> Vec<f64> {
    let k = g.len();
    let (ow, oh) = (w + 1 - k, h + 1 - k);
    let mut rows = vec![0.0; ow * h];
    for y in 0..h {
        for x in 0..ow {
            rows[y * ow + x] = g.iter().enumerate().map(|(i, wt)| wt * v[y * w + x + i]).sum();
        }
    }
    let mut out = vec![0.0; ow * oh];
    for y in 0..oh {
        for x in 0..ow {
            out[y * ow + x] = g.iter().enumerate().map(|(i, wt)| wt * rows[(y + i) * ow + x]).sum();
        }
    }
    out
}

const C1: f64 = 0.01 * 0.01;
const C2: f64 = 0.03 * 0.03;

/// SSIM of the local statistics of one window.
#[inline]
fn ssim_of(mu_a: f64, mu_b: f64, var_a: f64, var_b: f64, cov: f64) -> f64 {
    ((2.0 * mu_a * mu_b + C1) * (2.0 * cov + C2)) / ((mu_a * mu_a + mu_b * mu_b + C1) * (var_a + var_b + C2))
}

/// Mean SSIM of `a` against the reference `r` on display luminance (see the module docs); with a
/// mask, over the windows whose centre pixel is in it.
pub fn ssim(a: &Image, r: &Image, tm: &ToneMap, window: SsimWindow, mask: Option<&Mask>) -> Result<f64> {
    check_same(a, r)?;
    if let Some(m) = mask {
        check_mask(a, m)?;
    }
    let g = window.weights();
    let k = g.len();
    let (w, h) = (a.width as usize, a.height as usize);
    if w < k || h < k {
        return Err(Error::new(format!("SSIM needs images of at least {k}x{k} pixels, got {w}x{h}"))
            .with_help("render larger images, or use the 8x8 box window"));
    }
    let m = tm.resolve(r)?;
    let (la, lb) = (display_luma(a, tm, m), display_luma(r, tm, m));
    let prod = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(p, q)| p * q).collect::<Vec<f64>>();
    let mu_a = filter_valid(&la, w, h, &g);
    let mu_b = filter_valid(&lb, w, h, &g);
    let aa = filter_valid(&prod(&la, &la), w, h, &g);
    let bb = filter_valid(&prod(&lb, &lb), w, h, &g);
    let ab = filter_valid(&prod(&la, &lb), w, h, &g);
    let ow = w + 1 - k;
    let (mut sum, mut n) = (0.0, 0usize);
    for i in 0..mu_a.len() {
        let (x, y) = (i % ow, i / ow);
        if let Some(mk) = mask {
            if !mk.at(x + k / 2, y + k / 2) {
                continue;
            }
        }
        let (ma, mb) = (mu_a[i], mu_b[i]);
        sum += ssim_of(ma, mb, aa[i] - ma * ma, bb[i] - mb * mb, ab[i] - ma * mb);
        n += 1;
    }
    if n == 0 {
        return Err(Error::new("no SSIM window is centred on a masked pixel")
            .with_help("compare over the whole image or a larger mask"));
    }
    Ok(sum / n as f64)
}

/// The metrics `nimbus bench pareto` reports for one image against its reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metrics {
    pub rel_rmse: f64,
    pub bias: f64,
    pub block_rel_error: f64,
    pub ssim: f64,
    /// Pixels in the comparison mask.
    pub mask_pixels: usize,
}

/// Compare `a` with the reference `r` over the cloud of either (alpha > `alpha_threshold`):
/// relative RMSE, bias, `k`×`k` block error and masked Gaussian SSIM under `tm`.
pub fn compare(a: &Image, r: &Image, alpha_threshold: f32, k: u32, tm: &ToneMap) -> Result<Metrics> {
    let mask = Mask::either(a, r, alpha_threshold)?;
    Ok(Metrics {
        rel_rmse: rel_rmse(a, r, &mask)?,
        bias: bias(a, r, &mask)?,
        block_rel_error: block_rel_error(a, r, k, &mask)?,
        ssim: ssim(a, r, tm, SsimWindow::Gaussian11, Some(&mask))?,
        mask_pixels: mask.count(),
    })
}

/// False-colour difference for golden-test failures: red where `a` is brighter than `b`, blue
/// where darker (intensity = |ΔY| relative to the largest difference in the image, sRGB-encoded so
/// small differences show), green for alpha differences, magenta where either pixel is not finite,
/// black where equal.
pub fn diff_image(a: &Image, b: &Image) -> Result<RgbaImage8> {
    check_same(a, b)?;
    let finite = |p: &[f32; 4]| p.iter().all(|c| c.is_finite());
    let dl: Vec<Option<(f32, f32)>> = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(p, q)| (finite(p) && finite(q)).then(|| (luminance(*p) - luminance(*q), (p[3] - q[3]).abs())))
        .collect();
    let scale = dl.iter().flatten().map(|d| d.0.abs()).fold(0f32, f32::max);
    let mut data = Vec::with_capacity(dl.len() * 4);
    for d in &dl {
        let px = match *d {
            None => [255, 0, 255, 255],
            Some((dy, da)) => {
                let v = if scale > 0.0 { srgb_encode(dy.abs() / scale) } else { 0 };
                let g = srgb_encode(da.min(1.0));
                if dy > 0.0 {
                    [v, g, 0, 255]
                } else {
                    [0, g, v, 255]
                }
            }
        };
        data.extend_from_slice(&px);
    }
    RgbaImage8::from_raw(a.width, a.height, data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Curve, Exposure};
    use nimbus_core::rng::SplitMix64;

    fn random_image(w: u32, h: u32, seed: u64) -> Image {
        let mut rng = SplitMix64::new(seed);
        let mut img = Image::new(w, h);
        for p in img.data.iter_mut() {
            let v = rng.next_f32();
            *p = [v, v * 0.9 + 0.05, rng.next_f32(), if rng.next_f32() > 0.3 { 1.0 } else { 0.0 }];
        }
        img
    }

    fn scaled(img: &Image, s: f32) -> Image {
        let mut o = img.clone();
        for p in &mut o.data {
            for c in 0..3 {
                p[c] *= s;
            }
        }
        o
    }

    const LIN: ToneMap = ToneMap { exposure: Exposure::Multiplier(1.0), curve: Curve::Linear };

    #[test]
    fn identical_images_are_perfect() {
        let a = random_image(40, 30, 1);
        let m = Mask::either(&a, &a, 0.01).unwrap();
        assert_eq!(rel_rmse(&a, &a, &m).unwrap(), 0.0);
        assert_eq!(bias(&a, &a, &m).unwrap(), 0.0);
        assert_eq!(block_rel_error(&a, &a, 8, &m).unwrap(), 0.0);
        for w in [SsimWindow::Gaussian11, SsimWindow::Box8] {
            assert!((ssim(&a, &a, &LIN, w, None).unwrap() - 1.0).abs() < 1e-12);
            assert!((ssim(&a, &a, &ToneMap::default(), w, Some(&m)).unwrap() - 1.0).abs() < 1e-12);
        }
        let c = compare(&a, &a, 0.01, 4, &ToneMap::default()).unwrap();
        assert_eq!((c.rel_rmse, c.bias, c.block_rel_error), (0.0, 0.0, 0.0));
        assert!((c.ssim - 1.0).abs() < 1e-12);
        assert_eq!(c.mask_pixels, m.count());
        let d = diff_image(&a, &a).unwrap();
        assert!(d.data.chunks(4).all(|p| p == [0, 0, 0, 255]));
    }

    #[test]
    fn known_perturbations_give_known_values() {
        let r = random_image(32, 32, 2);
        let m = Mask::all(32, 32);
        // A uniform 10 % overestimate: relative RMSE 0.1, bias +0.1, block error 0.1.
        let a = scaled(&r, 1.1);
        assert!((rel_rmse(&a, &r, &m).unwrap() - 0.1).abs() < 1e-6);
        assert!((bias(&a, &r, &m).unwrap() - 0.1).abs() < 1e-6);
        assert!((block_rel_error(&a, &r, 8, &m).unwrap() - 0.1).abs() < 1e-6);
        assert!((bias(&scaled(&r, 0.75), &r, &m).unwrap() + 0.25).abs() < 1e-6);
        // Zero-mean noise ±e on a constant 1 reference: relative RMSE e, bias 0, block error 0
        // when the checkerboard cancels inside each block.
        let mut one = Image::new(16, 16);
        one.data.iter_mut().for_each(|p| *p = [1.0, 1.0, 1.0, 1.0]);
        let mut noisy = one.clone();
        for y in 0..16 {
            for x in 0..16 {
                let s = if (x + y) % 2 == 0 { 1.05 } else { 0.95 };
                noisy.set(x, y, [s, s, s, 1.0]);
            }
        }
        let m16 = Mask::all(16, 16);
        assert!((rel_rmse(&noisy, &one, &m16).unwrap() - 0.05).abs() < 1e-6);
        assert!(bias(&noisy, &one, &m16).unwrap().abs() < 1e-7);
        assert!(block_rel_error(&noisy, &one, 4, &m16).unwrap() < 1e-7);
        // Constant images: SSIM reduces to the luminance term (2 μa μb + C1) / (μa² + μb² + C1).
        let (va, vb) = (0.25f32, 0.5f32);
        let mut ca = Image::new(12, 12);
        ca.data.iter_mut().for_each(|p| *p = [va, va, va, 1.0]);
        let mut cb = ca.clone();
        cb.data.iter_mut().for_each(|p| *p = [vb, vb, vb, 1.0]);
        let (ya, yb) = (srgb_oetf(va) as f64, srgb_oetf(vb) as f64);
        let expect = (2.0 * ya * yb + C1) / (ya * ya + yb * yb + C1);
        let got = ssim(&ca, &cb, &LIN, SsimWindow::Gaussian11, None).unwrap();
        assert!((got - expect).abs() < 1e-6, "{got} vs {expect}");
        // Masked metrics ignore the outside.
        let mut half = r.clone();
        for y in 0..32 {
            for x in 16..32 {
                let p = half.get(x, y);
                half.set(x, y, [p[0] + 5.0, p[1], p[2], 0.0]);
            }
            for x in 0..16 {
                let p = half.get(x, y);
                half.set(x, y, [p[0], p[1], p[2], 1.0]);
            }
        }
        let mut rr = r.clone();
        rr.data.iter_mut().enumerate().for_each(|(i, p)| p[3] = if i % 32 < 16 { 1.0 } else { 0.0 });
        let mk = Mask::either(&half, &rr, 0.5).unwrap();
        assert_eq!(mk.count(), 16 * 32);
        assert_eq!(rel_rmse(&half, &rr, &mk).unwrap(), 0.0);
    }

    /// Direct 2D SSIM: every window summed explicitly.
    fn ssim_naive(a: &Image, r: &Image, tm: &ToneMap, window: SsimWindow) -> f64 {
        let g = window.weights();
        let k = g.len();
        let (w, h) = (a.width as usize, a.height as usize);
        let m = tm.resolve(r).unwrap();
        let (la, lb) = (display_luma(a, tm, m), display_luma(r, tm, m));
        let mut total = 0.0;
        let mut n = 0;
        for y in 0..=h - k {
            for x in 0..=w - k {
                let (mut ma, mut mb) = (0.0, 0.0);
                for j in 0..k {
                    for i in 0..k {
                        let wt = g[i] * g[j];
                        ma += wt * la[(y + j) * w + x + i];
                        mb += wt * lb[(y + j) * w + x + i];
                    }
                }
                let (mut va, mut vb, mut cv) = (0.0, 0.0, 0.0);
                for j in 0..k {
                    for i in 0..k {
                        let wt = g[i] * g[j];
                        let (p, q) = (la[(y + j) * w + x + i] - ma, lb[(y + j) * w + x + i] - mb);
                        va += wt * p * p;
                        vb += wt * q * q;
                        cv += wt * p * q;
                    }
                }
                total += ssim_of(ma, mb, va, vb, cv);
                n += 1;
            }
        }
        total / n as f64
    }

    #[test]
    fn ssim_matches_naive_reference_and_is_bounded() {
        for seed in 0..6 {
            let (w, h) = (11 + seed as u32 * 3, 13 + seed as u32 * 2);
            let r = random_image(w, h, 10 + seed);
            let mut a = random_image(w, h, 20 + seed);
            // Mix so SSIM spans a range of values.
            for (p, q) in a.data.iter_mut().zip(&r.data) {
                for c in 0..3 {
                    p[c] = q[c] * (seed as f32 / 6.0) + p[c] * (1.0 - seed as f32 / 6.0);
                }
            }
            for win in [SsimWindow::Gaussian11, SsimWindow::Box8] {
                let tm = ToneMap { exposure: Exposure::auto(), curve: Curve::AcesFitted };
                let fast = ssim(&a, &r, &tm, win, None).unwrap();
                let slow = ssim_naive(&a, &r, &tm, win);
                assert!((fast - slow).abs() < 1e-9, "{win:?} seed {seed}: {fast} vs {slow}");
                assert!((-1.0..=1.0).contains(&fast));
                let sym = ssim(
                    &r,
                    &a,
                    &ToneMap { exposure: Exposure::Multiplier(tm.resolve(&r).unwrap()), ..tm },
                    win,
                    None,
                )
                .unwrap();
                assert!((sym - fast).abs() < 1e-9, "SSIM is symmetric for a fixed exposure");
            }
        }
        let w = SsimWindow::Gaussian11.weights();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12 && w[5] > w[4] && w[0] == w[10]);
    }

    #[test]
    fn mitsuba_full_is_brighter_than_single_scattering() {
        let Some(dir) = crate::mitsuba_dir() else {
            eprintln!("skipping: Mitsuba reference images not present");
            return;
        };
        let (Ok(full), Ok(single)) =
            (crate::read_exr(&dir.join("full.exr")), crate::read_exr(&dir.join("single.exr")))
        else {
            eprintln!("skipping: Mitsuba reference images not present");
            return;
        };
        let all = Mask::all(full.width, full.height);
        // Multiple scattering only adds light: positive bias of full against single, a clear
        // error, and SSIM below 1 but far from 0 (same cloud, same background).
        let b = bias(&full, &single, &all).unwrap();
        let e = block_rel_error(&full, &single, 8, &all).unwrap();
        let s = ssim(
            &full,
            &single,
            &ToneMap { exposure: Exposure::auto(), curve: Curve::AcesFitted },
            SsimWindow::Gaussian11,
            None,
        )
        .unwrap();
        assert!(b > 0.05 && e > 0.05, "bias {b}, block error {e}");
        assert!(s > 0.3 && s < 0.999, "ssim {s}");
        eprintln!("Mitsuba full vs single: bias {b:.3}, block error {e:.3}, SSIM {s:.3}");
    }

    #[test]
    fn bad_inputs_are_errors_and_nan_propagates() {
        let a = random_image(16, 16, 3);
        let b = random_image(16, 8, 4);
        assert!(rel_rmse(&a, &b, &Mask::all(16, 16)).is_err());
        assert!(diff_image(&a, &b).is_err());
        let none = Mask { width: 16, height: 16, on: vec![false; 256] };
        assert!(rel_rmse(&a, &a, &none).unwrap_err().help.is_some());
        assert!(block_means(&a, 0).is_err() && block_means(&a, 17).is_err());
        assert!(ssim(&b, &b, &LIN, SsimWindow::Gaussian11, None).is_err());
        assert!(ssim(&b, &b, &LIN, SsimWindow::Box8, None).is_ok());
        let mut n = a.clone();
        n.data[5][0] = f32::NAN;
        assert!(rel_rmse(&n, &a, &Mask::all(16, 16)).unwrap().is_nan());
        let d = diff_image(&n, &a).unwrap();
        assert_eq!(d.get(5, 0), [255, 0, 255, 255]);
        // Brighter → red, darker → blue.
        let d = diff_image(&scaled(&a, 2.0), &a).unwrap();
        assert!(d.data.chunks(4).all(|p| p[2] == 0));
        let bm = block_means(&a, 5).unwrap();
        assert_eq!((bm.bw, bm.bh, bm.means.len()), (3, 3, 9));
        let mut s = [0f64; 4];
        for y in 0..5 {
            for x in 0..5 {
                let p = a.get(x, y);
                (0..4).for_each(|c| s[c] += p[c] as f64 / 25.0);
            }
        }
        assert!((0..4).all(|c| (s[c] - bm.means[0][c]).abs() < 1e-12));
    }
}
