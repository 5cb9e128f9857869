//! The pinhole camera of the conventions: f = normalize(target − origin),
//! r = normalize(cross(f, up)), u = cross(r, f); `fov` is the vertical full angle in degrees;
//! pixel (0, 0) is top-left.

use crate::{Error, Result};
use glam::Vec3;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub origin: Vec3,
    pub target: Vec3,
    pub up: Vec3,
    /// Vertical full field of view in degrees.
    pub fov: f32,
    pub width: u32,
    pub height: u32,
}

/// Largest image side accepted.
pub const MAX_IMAGE_SIDE: u32 = 16384;

/// Derived basis of a checked camera.
#[derive(Debug, Clone, Copy)]
pub struct CameraBasis {
    pub origin: Vec3,
    pub forward: Vec3,
    pub right: Vec3,
    pub up: Vec3,
    /// tan(fov/2)
    pub tan_half: f32,
    pub aspect: f32,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// Validate and derive the basis.
    pub fn basis(&self) -> Result<CameraBasis> {
        if !(self.origin.is_finite() && self.target.is_finite() && self.up.is_finite()) {
            return Err(Error::new("camera origin, target and up must be finite"));
        }
        if !(self.fov > 0.0 && self.fov < 180.0) {
            return Err(Error::new(format!("camera fov {} is outside (0, 180) degrees", self.fov)));
        }
        if self.width == 0 || self.height == 0 || self.width > MAX_IMAGE_SIDE || self.height > MAX_IMAGE_SIDE
        {
            return Err(Error::new(format!(
                "image size {}x{} is outside 1..={MAX_IMAGE_SIDE} per side",
                self.width, self.height
            )));
        }
        let f = self.target - self.origin;
        if f.length_squared() < 1e-20 {
            return Err(Error::new("camera target equals its origin")
                .with_help("move the target away from the origin"));
        }
        let f = f.normalize();
        let r = f.cross(self.up);
        if r.length_squared() < 1e-12 {
            return Err(Error::new("camera up is parallel to the viewing direction")
                .with_help("choose an up vector that is not parallel to target − origin"));
        }
        let r = r.normalize();
        let u = r.cross(f);
        Ok(CameraBasis {
            origin: self.origin,
            forward: f,
            right: r,
            up: u,
            tan_half: (self.fov.to_radians() * 0.5).tan(),
            aspect: self.width as f32 / self.height as f32,
            width: self.width,
            height: self.height,
        })
    }
}

impl CameraBasis {
    /// Unnormalised direction through image point (x, y) in pixel units, (0, 0) the top-left
    /// corner of the image and (W, H) the bottom-right one.
    #[inline]
    pub fn dir_unnormalized(&self, x: f32, y: f32) -> Vec3 {
        let u = x / self.width as f32;
        let v = y / self.height as f32;
        self.forward
            + (2.0 * u - 1.0) * self.tan_half * self.aspect * self.right
            + (1.0 - 2.0 * v) * self.tan_half * self.up
    }

    /// Unit direction through image point (x, y) in pixel units.
    #[inline]
    pub fn dir(&self, x: f32, y: f32) -> Vec3 {
        self.dir_unnormalized(x, y).normalize()
    }

    /// Project a world point to image coordinates (pixel units) and its depth along `forward`;
    /// `None` behind the camera.
    pub fn project(&self, p: Vec3) -> Option<(f32, f32, f32)> {
        let d = p - self.origin;
        let z = d.dot(self.forward);
        if z <= 1e-6 {
            return None;
        }
        let sx = d.dot(self.right) / (z * self.tan_half * self.aspect);
        let sy = d.dot(self.up) / (z * self.tan_half);
        let x = (sx + 1.0) * 0.5 * self.width as f32;
        let y = (1.0 - sy) * 0.5 * self.height as f32;
        Some((x, y, z))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_inverts_ray_and_is_not_mirrored() {
        let cam = Camera {
            origin: Vec3::new(0.0, -5.0, 0.0),
            target: Vec3::ZERO,
            up: Vec3::Z,
            fov: 40.0,
            width: 64,
            height: 32,
        };
        let b = cam.basis().unwrap();
        // +x world is image right, +z world is image up (small y).
        let (x, y, _) = b.project(Vec3::new(1.0, 0.0, 0.0)).unwrap();
        assert!(x > 32.0 && (y - 16.0).abs() < 1e-3);
        let (_, y2, _) = b.project(Vec3::new(0.0, 0.0, 1.0)).unwrap();
        assert!(y2 < 16.0);
        let d = b.dir(10.5, 20.25);
        let (px, py, _) = b.project(cam.origin + 3.0 * d).unwrap();
        assert!((px - 10.5).abs() < 1e-3 && (py - 20.25).abs() < 1e-3);
        assert!(Camera { up: Vec3::Y, ..cam }.basis().is_err());
    }
}
