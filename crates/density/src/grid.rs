//! A density grid over a world box, sampled per the conventions: cell-centred values, trilinear
//! between centres, clamped to the edge value in the outer half cell, zero outside the box.

use glam::Vec3;
use nimbus_core::{geom::check_memory, Bbox, Dims, Error, Result};

#[derive(Debug, Clone, PartialEq)]
pub struct DensityGrid {
    pub dims: Dims,
    pub bbox: Bbox,
    /// `dims.cells()` values, x fastest; finite and non-negative.
    pub data: Vec<f32>,
}

impl DensityGrid {
    pub fn zeros(dims: Dims, bbox: Bbox) -> Result<DensityGrid> {
        check_memory(dims.cells() as u64 * 4, &format!("a {dims} density grid"))?;
        Ok(DensityGrid { dims, bbox, data: vec![0.0; dims.cells()] })
    }

    /// Wrap values, checking the count and that every value is finite and non-negative.
    pub fn from_data(dims: Dims, bbox: Bbox, data: Vec<f32>) -> Result<DensityGrid> {
        if data.len() != dims.cells() {
            return Err(Error::new(format!(
                "a {dims} density grid needs {} values, got {}",
                dims.cells(),
                data.len()
            )));
        }
        if let Some((n, v)) = data.iter().enumerate().find(|(_, v)| !(v.is_finite() && **v >= 0.0)) {
            let i = n % dims.nx;
            let j = (n / dims.nx) % dims.ny;
            let k = n / (dims.nx * dims.ny);
            return Err(Error::new(format!(
                "density at cell ({i}, {j}, {k}) is {v}; densities must be finite and >= 0"
            ))
            .with_help(
                "clean the volume (e.g. numpy.nan_to_num and numpy.clip(a, 0, None)) before importing",
            ));
        }
        Ok(DensityGrid { dims, bbox, data })
    }

    #[inline]
    pub fn at(&self, i: usize, j: usize, k: usize) -> f32 {
        self.data[self.dims.index(i, j, k)]
    }

    pub fn max_value(&self) -> f32 {
        self.data.iter().copied().fold(0.0, f32::max)
    }

    /// World point → continuous cell coordinates, where cell centres sit at integers.
    #[inline]
    pub fn to_cell_coords(&self, p: Vec3) -> Vec3 {
        (p - self.bbox.min) / self.bbox.cell_size(self.dims) - Vec3::splat(0.5)
    }

    /// Trilinear sample at a world point (zero outside the box).
    #[inline]
    pub fn sample(&self, p: Vec3) -> f32 {
        if !self.bbox.contains(p) {
            return 0.0;
        }
        self.sample_cell_coords(self.to_cell_coords(p))
    }

    /// Trilinear sample at continuous cell coordinates, clamped to the edge cells (the caller
    /// has established the point is inside the box).
    #[inline]
    pub fn sample_cell_coords(&self, c: Vec3) -> f32 {
        let d = self.dims;
        let max = Vec3::new((d.nx - 1) as f32, (d.ny - 1) as f32, (d.nz - 1) as f32);
        let c = c.clamp(Vec3::ZERO, max);
        let i0 = (c.x as usize).min(d.nx.saturating_sub(2));
        let j0 = (c.y as usize).min(d.ny.saturating_sub(2));
        let k0 = (c.z as usize).min(d.nz.saturating_sub(2));
        let fx = c.x - i0 as f32;
        let fy = c.y - j0 as f32;
        let fz = c.z - k0 as f32;
        let i1 = (i0 + 1).min(d.nx - 1);
        let j1 = (j0 + 1).min(d.ny - 1);
        let k1 = (k0 + 1).min(d.nz - 1);
        let v = |i, j, k| self.data[d.index(i, j, k)];
        let x00 = v(i0, j0, k0) + fx * (v(i1, j0, k0) - v(i0, j0, k0));
        let x10 = v(i0, j1, k0) + fx * (v(i1, j1, k0) - v(i0, j1, k0));
        let x01 = v(i0, j0, k1) + fx * (v(i1, j0, k1) - v(i0, j0, k1));
        let x11 = v(i0, j1, k1) + fx * (v(i1, j1, k1) - v(i0, j1, k1));
        let y0 = x00 + fy * (x10 - x00);
        let y1 = x01 + fy * (x11 - x01);
        y0 + fz * (y1 - y0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampling_follows_conventions() {
        let dims = Dims::new(2, 1, 1, 4.0).unwrap();
        let bbox = Bbox::new(Vec3::ZERO, Vec3::new(2.0, 1.0, 1.0)).unwrap();
        let g = DensityGrid::from_data(dims, bbox, vec![1.0, 3.0]).unwrap();
        // Centres at x = 0.5 and 1.5; clamped in the outer half cells; zero outside.
        assert_eq!(g.sample(Vec3::new(0.5, 0.5, 0.5)), 1.0);
        assert_eq!(g.sample(Vec3::new(0.1, 0.5, 0.5)), 1.0);
        assert_eq!(g.sample(Vec3::new(1.0, 0.5, 0.5)), 2.0);
        assert_eq!(g.sample(Vec3::new(1.9, 0.2, 0.9)), 3.0);
        assert_eq!(g.sample(Vec3::new(2.1, 0.5, 0.5)), 0.0);
        assert!(DensityGrid::from_data(dims, bbox, vec![1.0, f32::NAN]).is_err());
        assert!(DensityGrid::from_data(dims, bbox, vec![1.0, -1.0]).is_err());
    }
}
