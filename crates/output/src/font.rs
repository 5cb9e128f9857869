//! Text from the public-domain 8×8 bitmap font shipped inside the `font8x8` crate: no font file
//! to find on the machine, crisp at integer scales, and deterministic to the pixel.

use font8x8::legacy::BASIC_LEGACY;
use tiny_skia::PixmapMut;

/// Glyph cell side in pixels at scale 1.
pub const GLYPH: u32 = 8;

/// Width and height in pixels of `s` drawn at `scale`.
pub fn text_size(s: &str, scale: u32) -> (u32, u32) {
    (s.chars().count() as u32 * GLYPH * scale, GLYPH * scale)
}

/// The 8 rows of a character's glyph (bit 0 = leftmost pixel); non-ASCII shows as `?`.
pub fn glyph(c: char) -> [u8; 8] {
    let i = if c.is_ascii() { c as usize } else { '?' as usize };
    BASIC_LEGACY[i]
}

/// Draw `s` with its top-left corner at (x, y), each glyph pixel a `scale`×`scale` square of the
/// opaque colour `rgb`; clipped to the pixmap.
pub fn draw_text(pix: &mut PixmapMut, x: i32, y: i32, s: &str, scale: u32, rgb: [u8; 3]) {
    let (w, h) = (pix.width() as i64, pix.height() as i64);
    let data = pix.data_mut();
    let sc = scale.max(1) as i64;
    for (ci, c) in s.chars().enumerate() {
        let g = glyph(c);
        let gx = x as i64 + ci as i64 * GLYPH as i64 * sc;
        if gx >= w {
            break;
        }
        for (row, bits) in g.iter().enumerate() {
            for col in 0..8i64 {
                if (*bits >> col) & 1 == 0 {
                    continue;
                }
                for dy in 0..sc {
                    let py = y as i64 + row as i64 * sc + dy;
                    if py < 0 || py >= h {
                        continue;
                    }
                    for dx in 0..sc {
                        let px = gx + col * sc + dx;
                        if px < 0 || px >= w {
                            continue;
                        }
                        let i = 4 * (py * w + px) as usize;
                        data[i..i + 4].copy_from_slice(&[rgb[0], rgb[1], rgb[2], 255]);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tiny_skia::Pixmap;

    #[test]
    fn glyphs_draw_where_asked_and_clip() {
        assert_eq!(glyph(' '), [0; 8]);
        assert_ne!(glyph('A'), [0; 8]);
        assert_eq!(glyph('é'), glyph('?'));
        assert_eq!(text_size("abc", 2), (48, 16));
        let mut pm = Pixmap::new(40, 20).unwrap();
        draw_text(&mut pm.as_mut(), 4, 2, "H", 2, [255, 0, 0]);
        let lit: Vec<(u32, u32)> = (0..20)
            .flat_map(|y| (0..40).map(move |x| (x, y)))
            .filter(|&(x, y)| pm.pixel(x, y).unwrap().alpha() > 0)
            .collect();
        assert!(!lit.is_empty());
        assert!(lit.iter().all(|&(x, y)| (4..20).contains(&x) && (2..18).contains(&y)));
        // Off-canvas and huge scales never panic.
        draw_text(&mut pm.as_mut(), -100, -3, "clipped text", 3, [1, 2, 3]);
        draw_text(&mut pm.as_mut(), 39, 19, "x", 50, [1, 2, 3]);
        draw_text(&mut pm.as_mut(), i32::MAX, i32::MIN, "x", 1, [1, 2, 3]);
    }
}
