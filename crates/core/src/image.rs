//! Linear HDR framebuffer: RGB radiance plus alpha = 1 − transmittance, row-major, top row first.

#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// `width·height` pixels, `[r, g, b, a]`, row 0 at the top.
    pub data: Vec<[f32; 4]>,
}

impl Image {
    pub fn new(width: u32, height: u32) -> Image {
        Image { width, height, data: vec![[0.0; 4]; width as usize * height as usize] }
    }

    #[inline]
    pub fn get(&self, x: u32, y: u32) -> [f32; 4] {
        self.data[y as usize * self.width as usize + x as usize]
    }

    #[inline]
    pub fn set(&mut self, x: u32, y: u32, v: [f32; 4]) {
        let w = self.width as usize;
        self.data[y as usize * w + x as usize] = v;
    }

    /// True when every channel of every pixel is finite and alpha lies in [0, 1].
    pub fn is_valid(&self) -> bool {
        self.data.iter().all(|p| p.iter().all(|c| c.is_finite()) && (0.0..=1.0).contains(&p[3]))
    }
}
