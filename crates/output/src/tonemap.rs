//! Linear radiance → display: `display = srgb(curve(m · radiance))` per RGB channel, where `m` is
//! the exposure multiplier, `curve` one of the tone curves below (each maps [0, ∞) monotonically
//! into [0, 1]) and `srgb` the exact piecewise sRGB OETF (IEC 61966-2-1), quantised by rounding
//! to 8 bits. Alpha is written linearly, `round(255 · clamp(a, 0, 1))`.
//!
//! Non-finite input never panics and never reaches the file: NaN and negative values become 0,
//! +∞ becomes white.

use crate::{check_image, RgbaImage8};
use nimbus_core::{Error, Image, Result};
use std::sync::OnceLock;

/// How linear radiance is scaled before the tone curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Exposure {
    /// Photographic exposure value: multiplier `2^ev`.
    Ev(f32),
    /// Direct multiplier.
    Multiplier(f32),
    /// Scale so that the `percentile` (a fraction in (0, 1]) of luminance over the cloud
    /// (pixels with alpha > 0.05; every pixel if there are none) maps to `key` before the curve.
    /// Per frame, so a sequence flickers if the cloud changes: resolve it once on a
    /// representative frame ([`ToneMap::resolve`]) and pass the multiplier on.
    Auto { percentile: f32, key: f32 },
}

impl Exposure {
    /// The default auto exposure: the 95th percentile of cloud luminance maps to 0.8.
    pub fn auto() -> Exposure {
        Exposure::Auto { percentile: 0.95, key: 0.8 }
    }

    /// Parse `auto`, `auto:P` (P a percentile in (0, 100]), `xM` (a multiplier) or a number
    /// (EV, optionally suffixed `ev`).
    pub fn parse(s: &str) -> Result<Exposure> {
        let t = s.trim().to_ascii_lowercase();
        let bad = || {
            Error::new(format!("'{s}' is not an exposure"))
                .with_help("write an EV such as 0, +1.5 or -2ev, a multiplier such as x4, or auto / auto:95")
        };
        let e = if t == "auto" {
            Exposure::auto()
        } else if let Some(p) = t.strip_prefix("auto:") {
            let p: f32 = p.trim().parse().map_err(|_| bad())?;
            Exposure::Auto { percentile: p / 100.0, key: 0.8 }
        } else if let Some(m) = t.strip_prefix('x') {
            Exposure::Multiplier(m.trim().parse().map_err(|_| bad())?)
        } else {
            let n = t.strip_suffix("ev").unwrap_or(&t).trim();
            Exposure::Ev(n.parse().map_err(|_| bad())?)
        };
        e.check()?;
        Ok(e)
    }

    /// Refuse exposures that cannot give a finite positive multiplier.
    pub fn check(&self) -> Result<()> {
        let ok = match *self {
            Exposure::Ev(ev) => ev.is_finite() && ev.abs() <= 64.0,
            Exposure::Multiplier(m) => m.is_finite() && m > 0.0,
            Exposure::Auto { percentile, key } => {
                percentile > 0.0 && percentile <= 1.0 && key.is_finite() && key > 0.0
            }
        };
        if ok {
            Ok(())
        } else {
            Err(Error::new(format!("exposure {self:?} is out of range")).with_help(
                "EV must lie in [-64, 64], a multiplier must be positive and finite, an auto \
                 percentile in (0, 100] with a positive key",
            ))
        }
    }
}

/// The tone curve applied per channel after exposure; each maps [0, ∞) into [0, 1], monotone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Curve {
    /// `clamp(x, 0, 1)`: exact for values already in range (golden tests, masks).
    Linear,
    /// Reinhard 2002: `x / (1 + x)`.
    Reinhard,
    /// Narkowicz 2015 fit of the ACES RRT+ODT:
    /// `x(2.51x + 0.03) / (x(2.43x + 0.59) + 0.14)`, clamped to [0, 1] (applied to `x` as given,
    /// without Narkowicz's optional 0.6 pre-scale).
    AcesFitted,
    /// Hable's "Uncharted 2" filmic curve `h(2x) / h(11.2)` with
    /// `h(x) = (x(Ax + CB) + DE) / (x(Ax + B) + DF) − E/F`, A = 0.15, B = 0.50, C = 0.10,
    /// D = 0.20, E = 0.02, F = 0.30 (exposure bias 2, white point 11.2), clamped to [0, 1].
    Filmic,
}

impl Curve {
    pub fn parse(s: &str) -> Result<Curve> {
        match s.trim().to_ascii_lowercase().as_str() {
            "linear" | "clamp" => Ok(Curve::Linear),
            "reinhard" => Ok(Curve::Reinhard),
            "aces" | "aces-fitted" | "narkowicz" => Ok(Curve::AcesFitted),
            "filmic" | "hable" | "uncharted2" => Ok(Curve::Filmic),
            _ => Err(Error::new(format!("'{s}' is not a tone curve"))
                .with_help("choose one of linear, reinhard, aces, filmic")),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Curve::Linear => "linear",
            Curve::Reinhard => "reinhard",
            Curve::AcesFitted => "aces",
            Curve::Filmic => "filmic",
        }
    }

    /// Apply the curve to an exposed linear value; NaN and negatives map to 0, +∞ to 1.
    #[inline]
    pub fn apply(&self, x: f32) -> f32 {
        // Branch-free so whole rows vectorise: `max` maps NaN to 0, and past 1e18 (where the
        // rational curves would overflow x²) every curve is within 1e-18 of 1.
        let positive = x > 0.0;
        #[allow(clippy::manual_clamp)] // clamp would keep NaN; max maps it to 0
        let x = x.max(0.0).min(1e18);
        let y = match self {
            Curve::Linear => x.min(1.0),
            // 1 − 1/(1 + x) rather than x/(1 + x): monotone under f32 rounding.
            Curve::Reinhard => 1.0 - 1.0 / (1.0 + x),
            Curve::AcesFitted => (x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14)).clamp(0.0, 1.0),
            Curve::Filmic => (hable(2.0 * x) / hable(HABLE_WHITE)).clamp(0.0, 1.0),
        };
        if positive {
            y
        } else {
            0.0
        }
    }
}

const HABLE_WHITE: f32 = 11.2;

#[inline]
fn hable(x: f32) -> f32 {
    const A: f32 = 0.15;
    const B: f32 = 0.50;
    const C: f32 = 0.10;
    const D: f32 = 0.20;
    const E: f32 = 0.02;
    const F: f32 = 0.30;
    (x * (A * x + C * B) + D * E) / (x * (A * x + B) + D * F) - E / F
}

/// Exposure and tone curve for PNG output and for SSIM's display-referred comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToneMap {
    pub exposure: Exposure,
    pub curve: Curve,
}

impl Default for ToneMap {
    /// EV 0 through the ACES fit.
    fn default() -> Self {
        ToneMap { exposure: Exposure::Ev(0.0), curve: Curve::AcesFitted }
    }
}

/// Rec. 709 / sRGB luminance of linear RGB.
#[inline]
pub fn luminance(p: [f32; 4]) -> f32 {
    0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2]
}

/// Alpha above which a pixel counts as cloud for auto exposure.
pub const AUTO_ALPHA: f32 = 0.05;

impl ToneMap {
    /// The exposure multiplier for this image (auto exposure looks at the image).
    pub fn resolve(&self, img: &Image) -> Result<f32> {
        self.exposure.check()?;
        Ok(match self.exposure {
            Exposure::Ev(ev) => ev.exp2(),
            Exposure::Multiplier(m) => m,
            Exposure::Auto { percentile, key } => {
                let lum = |only_cloud: bool| -> Vec<f32> {
                    img.data
                        .iter()
                        .filter(|p| !only_cloud || p[3] > AUTO_ALPHA)
                        .map(|p| luminance(*p))
                        .filter(|l| l.is_finite())
                        .collect()
                };
                let mut l = lum(true);
                if l.is_empty() {
                    l = lum(false);
                }
                match percentile_of(&mut l, percentile) {
                    Some(lp) if lp > 0.0 && lp.is_finite() => key / lp,
                    _ => 1.0,
                }
            }
        })
    }

    /// The same tone map with the exposure fixed to this image's multiplier.
    pub fn fixed_for(&self, img: &Image) -> Result<ToneMap> {
        Ok(ToneMap { exposure: Exposure::Multiplier(self.resolve(img)?), curve: self.curve })
    }

    /// Display value in [0, 1] (before sRGB encoding) of one linear channel.
    #[inline]
    pub fn display(&self, multiplier: f32, x: f32) -> f32 {
        self.curve.apply(multiplier * x)
    }
}

/// Nearest-rank percentile (`p` in (0, 1]) of `v`, reordering it.
fn percentile_of(v: &mut [f32], p: f32) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    let rank = ((p as f64 * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    let (_, x, _) = v.select_nth_unstable_by(rank, |a, b| a.total_cmp(b));
    Some(*x)
}

/// The exact sRGB OETF: `12.92·x` up to 0.0031308, `1.055·x^(1/2.4) − 0.055` above; input
/// clamped to [0, 1] (NaN → 0).
#[inline]
pub fn srgb_oetf(x: f32) -> f32 {
    srgb_oetf_f64(x as f64) as f32
}

fn srgb_oetf_f64(x: f64) -> f64 {
    if !(x > 0.0) {
        0.0
    } else if x >= 1.0 {
        1.0
    } else if x <= 0.0031308 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// The reference 8-bit code of a display value: `round(255 · oetf(x))` in double precision.
fn srgb_code_reference(x: f32) -> u8 {
    (255.0 * srgb_oetf_f64(x as f64)).round() as u8
}

struct SrgbTables {
    /// `thr[c]` is the smallest f32 whose reference code exceeds `c` (`thr[255]` = ∞).
    thr: [f32; 256],
    /// Code at the start of each bucket of x in [2^-24, 1); a bucket is one value of the top
    /// bits `bits(x) >> LUT_SHIFT` (128 buckets per octave), so no float-to-int conversion is
    /// needed and each bucket spans at most one code boundary.
    lut: Vec<u8>,
}

const LUT_SHIFT: u32 = 16;
/// `bits(2^-24) >> LUT_SHIFT`: below 2^-24 every code is 0.
const LUT_BASE: u32 = (103 << 23) >> LUT_SHIFT;
/// `bits(1.0) >> LUT_SHIFT`.
const LUT_END: u32 = (127 << 23) >> LUT_SHIFT;

fn tables() -> &'static SrgbTables {
    static T: OnceLock<SrgbTables> = OnceLock::new();
    T.get_or_init(|| {
        let mut thr = [f32::INFINITY; 256];
        for (c, t) in thr.iter_mut().enumerate().take(255) {
            // Invert the OETF at the rounding boundary (c + 0.5)/255, then settle on the exact
            // f32 boundary of the reference function.
            let v = (c as f64 + 0.5) / 255.0;
            let lin = if v <= 12.92 * 0.0031308 { v / 12.92 } else { ((v + 0.055) / 1.055).powf(2.4) };
            let mut x = lin as f32;
            while srgb_code_reference(x) as usize > c {
                x = f32::from_bits(x.to_bits() - 1);
            }
            while srgb_code_reference(x) as usize <= c {
                x = f32::from_bits(x.to_bits() + 1);
            }
            *t = x;
        }
        let lut = (LUT_BASE..=LUT_END)
            .map(|b| {
                let x = f32::from_bits(b << LUT_SHIFT);
                thr.iter().filter(|&&t| x >= t).count() as u8
            })
            .collect();
        SrgbTables { thr, lut }
    })
}

/// 8-bit sRGB code of a display value in [0, 1]: exactly `round(255 · srgb_oetf(x))` (computed
/// in double precision) for every f32, via a bucket table and the exact code boundaries.
#[inline]
pub fn srgb_encode(x: f32) -> u8 {
    encode_with(tables(), x)
}

#[inline(always)]
fn encode_with(t: &SrgbTables, x: f32) -> u8 {
    if !(x > 0.0) {
        return 0;
    }
    if x >= 1.0 {
        return 255;
    }
    let b = (x.to_bits() >> LUT_SHIFT).max(LUT_BASE) - LUT_BASE;
    // A bucket holds at most one code boundary (at most 0.44 codes per bucket; checked by a
    // test), so one comparison finishes the job, without a branch.
    let c = t.lut[b as usize] as usize;
    (c + (x >= t.thr[c]) as usize) as u8
}

#[inline]
fn alpha8(a: f32) -> u8 {
    if !(a > 0.0) {
        0
    } else if a >= 1.0 {
        255
    } else {
        (a * 255.0 + 0.5) as u8
    }
}

/// Tone-map a linear framebuffer to the 8-bit display image (straight alpha = the framebuffer's
/// alpha).
pub fn tonemap(img: &Image, tm: &ToneMap) -> Result<RgbaImage8> {
    check_image(img, "tone-map")?;
    let m = tm.resolve(img)?;
    let mut data = vec![0u8; img.data.len() * 4];
    // One monomorphised loop per curve, so the curve's arithmetic is inlined.
    let c = tm.curve;
    match c {
        Curve::Linear => encode_all(&img.data, &mut data, |x| Curve::Linear.apply(m * x)),
        Curve::Reinhard => encode_all(&img.data, &mut data, |x| Curve::Reinhard.apply(m * x)),
        Curve::AcesFitted => encode_all(&img.data, &mut data, |x| Curve::AcesFitted.apply(m * x)),
        Curve::Filmic => encode_all(&img.data, &mut data, |x| Curve::Filmic.apply(m * x)),
    }
    RgbaImage8::from_raw(img.width, img.height, data)
}

fn encode_all(src: &[[f32; 4]], out: &mut [u8], f: impl Fn(f32) -> f32) {
    let t = tables();
    // Two passes per block of pixels: the curve over the flat floats (vectorises), then the
    // table-driven sRGB encoding.
    const BLOCK: usize = 256;
    let mut display = [0f32; 4 * BLOCK];
    for (sp, op) in src.chunks(BLOCK).zip(out.chunks_mut(4 * BLOCK)) {
        let flat = sp.as_flattened();
        let d = &mut display[..flat.len()];
        for (o, &x) in d.iter_mut().zip(flat) {
            *o = f(x);
        }
        for ((o, dv), p) in op.chunks_exact_mut(4).zip(d.chunks_exact(4)).zip(sp) {
            o[0] = encode_with(t, dv[0]);
            o[1] = encode_with(t, dv[1]);
            o[2] = encode_with(t, dv[2]);
            o[3] = alpha8(p[3]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    #[test]
    fn srgb_oetf_at_known_points() {
        assert_eq!(srgb_oetf(0.0), 0.0);
        assert_eq!(srgb_oetf(1.0), 1.0);
        assert!((srgb_oetf(0.0031308) - 0.0404500).abs() < 1e-6);
        assert!((srgb_oetf(0.001) - 0.01292).abs() < 1e-7);
        // 0.5 linear → 0.735357 encoded; 0.18 (mid grey) → 0.461356.
        assert!((srgb_oetf(0.5) - 0.735_357).abs() < 1e-5);
        assert!((srgb_oetf(0.18) - 0.461_356).abs() < 1e-5);
        assert_eq!(srgb_encode(0.5), 188);
        assert_eq!(srgb_encode(0.18), 118);
        assert_eq!(srgb_encode(0.0), 0);
        assert_eq!(srgb_encode(1.0), 255);
        assert_eq!(srgb_encode(f32::NAN), 0);
        assert_eq!(srgb_encode(-1.0), 0);
        assert_eq!(srgb_encode(7.0), 255);
        // Both sides of the linear/power knee.
        assert_eq!(srgb_encode(0.003), srgb_code_reference(0.003));
        assert_eq!(srgb_encode(0.0032), srgb_code_reference(0.0032));
    }

    #[test]
    fn each_table_bucket_spans_at_most_one_code_boundary() {
        let t = tables();
        for b in LUT_BASE..LUT_END {
            let lo = f32::from_bits(b << LUT_SHIFT);
            let hi = f32::from_bits(((b + 1) << LUT_SHIFT) - 1);
            let (cl, ch) = (srgb_code_reference(lo), srgb_code_reference(hi));
            assert!(ch - cl <= 1, "bucket {b}: codes {cl}..{ch}");
            assert_eq!(t.lut[(b - LUT_BASE) as usize], cl);
        }
        assert_eq!(srgb_code_reference(f32::from_bits(LUT_BASE << LUT_SHIFT)), 0);
    }

    #[test]
    fn fast_srgb_encode_equals_reference_everywhere() {
        // Exact at every code boundary (and one ulp either side) and at random points.
        let t = tables();
        for &x in t.thr[..255].iter() {
            for y in [f32::from_bits(x.to_bits() - 1), x, f32::from_bits(x.to_bits() + 1)] {
                assert_eq!(srgb_encode(y), srgb_code_reference(y), "x = {y:e}");
            }
        }
        let mut rng = SplitMix64::new(7);
        for _ in 0..200_000 {
            let u = (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
            let x = u * u * 1.1; // denser near 0 where the codes are dense
            assert_eq!(srgb_encode(x), srgb_code_reference(x), "x = {x:e}");
        }
    }

    #[test]
    fn tone_curves_are_monotone_and_bounded() {
        for c in [Curve::Linear, Curve::Reinhard, Curve::AcesFitted, Curve::Filmic] {
            let mut prev = c.apply(0.0);
            assert_eq!(prev, 0.0, "{c:?}(0)");
            let mut x = 1e-6f32;
            while x < 1e20 {
                let y = c.apply(x);
                assert!((0.0..=1.0).contains(&y), "{c:?}({x}) = {y}");
                assert!(y >= prev, "{c:?} not monotone at {x}: {y} < {prev}");
                prev = y;
                x *= 1.01;
            }
            assert_eq!(c.apply(f32::INFINITY), 1.0);
            assert_eq!(c.apply(f32::NAN), 0.0);
            assert_eq!(c.apply(-3.0), 0.0);
            assert!(c.apply(1e6) > 0.99, "{c:?} should saturate");
        }
        assert_eq!(Curve::Linear.apply(0.25), 0.25);
        assert!((Curve::Reinhard.apply(1.0) - 0.5).abs() < 1e-7);
        // ACES fit at 1: 2.54 / 3.16.
        assert!((Curve::AcesFitted.apply(1.0) - 2.54 / 3.16).abs() < 1e-6);
        // Filmic reaches white at the white point (11.2 / 2 because of the exposure bias).
        assert!((Curve::Filmic.apply(5.6) - 1.0).abs() < 1e-5);
    }

    #[test]
    fn exposure_parsing_and_resolution() {
        assert_eq!(Exposure::parse("1.5").unwrap(), Exposure::Ev(1.5));
        assert_eq!(Exposure::parse("-2ev").unwrap(), Exposure::Ev(-2.0));
        assert_eq!(Exposure::parse("x4").unwrap(), Exposure::Multiplier(4.0));
        assert_eq!(Exposure::parse("auto").unwrap(), Exposure::auto());
        assert!(
            matches!(Exposure::parse("auto:99").unwrap(), Exposure::Auto { percentile, .. } if (percentile - 0.99).abs() < 1e-6)
        );
        for bad in ["", "bright", "x0", "x-1", "auto:0", "auto:150", "100"] {
            assert!(Exposure::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(Curve::parse("ACES").unwrap(), Curve::AcesFitted);
        assert!(Curve::parse("gamma").is_err());

        let mut img = Image::new(10, 10);
        for (i, p) in img.data.iter_mut().enumerate() {
            let v = (i + 1) as f32; // 1..100
            *p = [v, v, v, if i < 50 { 0.0 } else { 1.0 }];
        }
        let tm = ToneMap { exposure: Exposure::Ev(2.0), curve: Curve::Linear };
        assert_eq!(tm.resolve(&img).unwrap(), 4.0);
        // Cloud = pixels 51..100; the 50th percentile of those is 75 (nearest rank 25 of 50).
        let auto = ToneMap { exposure: Exposure::Auto { percentile: 0.5, key: 1.0 }, curve: Curve::Linear };
        let m = auto.resolve(&img).unwrap();
        assert!((m - 1.0 / 75.0).abs() < 1e-6, "{m}");
        // No cloud: every pixel; black image: multiplier 1.
        let black = Image::new(4, 4);
        assert_eq!(auto.resolve(&black).unwrap(), 1.0);
    }

    #[test]
    fn tonemap_equals_naive_per_pixel_formula() {
        let mut rng = SplitMix64::new(11);
        let mut img = Image::new(300, 7); // several blocks, a partial last one
        for p in img.data.iter_mut() {
            let mag = 10f32.powf(rng.next_f32() * 8.0 - 5.0);
            *p = [mag * rng.next_f32(), rng.next_f32(), mag, rng.next_f32() * 1.2 - 0.1];
        }
        img.data[3] = [f32::NAN, -1.0, f32::INFINITY, f32::NAN];
        for curve in [Curve::Linear, Curve::Reinhard, Curve::AcesFitted, Curve::Filmic] {
            for exposure in [Exposure::Ev(1.5), Exposure::auto()] {
                let tm = ToneMap { exposure, curve };
                let m = tm.resolve(&img).unwrap();
                let d = tonemap(&img, &tm).unwrap();
                for (i, p) in img.data.iter().enumerate() {
                    let naive = |x: f32| srgb_code_reference(curve.apply(m * x));
                    let a = if p[3].is_nan() { 0 } else { (p[3].clamp(0.0, 1.0) * 255.0).round() as u8 };
                    assert_eq!(
                        &d.data[4 * i..4 * i + 4],
                        &[naive(p[0]), naive(p[1]), naive(p[2]), a],
                        "{curve:?} pixel {i}"
                    );
                }
            }
        }
    }

    #[test]
    fn tonemap_handles_nan_and_alpha() {
        let mut img = Image::new(3, 1);
        img.data =
            vec![[f32::NAN, f32::INFINITY, -1.0, f32::NAN], [0.5, 0.18, 1.0, 0.5], [2.0, 0.0, 0.0, 2.0]];
        let tm = ToneMap { exposure: Exposure::Ev(0.0), curve: Curve::Linear };
        let d = tonemap(&img, &tm).unwrap();
        assert_eq!(d.get(0, 0), [0, 255, 0, 0]);
        assert_eq!(d.get(1, 0), [188, 118, 255, 128]);
        assert_eq!(d.get(2, 0), [255, 0, 0, 255]);
        assert!(tonemap(&Image::new(0, 5), &tm).is_err());
    }
}
