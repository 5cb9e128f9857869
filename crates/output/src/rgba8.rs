//! The 8-bit display image: sRGB-encoded RGBA with straight (not premultiplied) alpha, row-major,
//! top row first — what PNG stores and what overlays are drawn onto.

use nimbus_core::{Error, Result};

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbaImage8 {
    pub width: u32,
    pub height: u32,
    /// `4·width·height` bytes, `[r, g, b, a]` per pixel.
    pub data: Vec<u8>,
}

impl RgbaImage8 {
    /// An image filled with one colour.
    pub fn filled(width: u32, height: u32, rgba: [u8; 4]) -> RgbaImage8 {
        let n = width as usize * height as usize;
        RgbaImage8 { width, height, data: rgba.repeat(n) }
    }

    /// Wrap raw bytes, checking their length.
    pub fn from_raw(width: u32, height: u32, data: Vec<u8>) -> Result<RgbaImage8> {
        let n = width as usize * height as usize * 4;
        if data.len() != n {
            return Err(Error::new(format!(
                "an 8-bit {width}x{height} RGBA image needs {n} bytes, got {}",
                data.len()
            )));
        }
        Ok(RgbaImage8 { width, height, data })
    }

    #[inline]
    pub fn get(&self, x: u32, y: u32) -> [u8; 4] {
        let i = 4 * (y as usize * self.width as usize + x as usize);
        [self.data[i], self.data[i + 1], self.data[i + 2], self.data[i + 3]]
    }

    #[inline]
    pub fn set(&mut self, x: u32, y: u32, v: [u8; 4]) {
        let i = 4 * (y as usize * self.width as usize + x as usize);
        self.data[i..i + 4].copy_from_slice(&v);
    }

    /// Number of pixels in the rectangle `[x0, x1) × [y0, y1)` (clipped to the image) that differ
    /// from `background`; handy for checking that something was drawn where expected.
    pub fn count_different(&self, x0: u32, y0: u32, x1: u32, y1: u32, background: [u8; 4]) -> usize {
        let (x1, y1) = (x1.min(self.width), y1.min(self.height));
        let mut n = 0;
        for y in y0..y1 {
            for x in x0..x1 {
                if self.get(x, y) != background {
                    n += 1;
                }
            }
        }
        n
    }
}
