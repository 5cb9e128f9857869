//! Camera paths: keyframes (time, position, target, fov) interpolated with a C¹ Catmull-Rom
//! spline in time, plus orbit and fly-through helpers.
//!
//! Tangents are the non-uniform Catmull-Rom (cardinal, tension 0) finite differences
//! m_i = (p_{i+1} − p_{i−1}) / (t_{i+1} − t_{i−1}) with one-sided differences at the ends, and each
//! segment is a cubic Hermite in time, so velocity is continuous across keys even when keys are
//! unevenly spaced in time (no kinks at keys).

use glam::Vec3;
use nimbus_core::{Camera, Error, Result};

/// One keyframe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraKey {
    pub time: f32,
    pub position: Vec3,
    pub target: Vec3,
    /// Vertical field of view in degrees.
    pub fov: f32,
}

/// A camera pose at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    pub position: Vec3,
    pub target: Vec3,
    pub fov: f32,
}

impl CameraPose {
    /// The pinhole camera of this pose (z up).
    pub fn camera(&self, width: u32, height: u32) -> Camera {
        Camera { origin: self.position, target: self.target, up: Vec3::Z, fov: self.fov, width, height }
    }
}

/// A camera path.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraPath {
    /// Interpolated keyframes, times strictly increasing.
    Keys(Vec<CameraKey>),
    /// Circle of `radius` around `center` at `height` above it, looking at the centre, one turn
    /// every `period` seconds starting at azimuth `phase` degrees (0 = +x, counter-clockwise).
    Orbit { center: Vec3, radius: f32, height: f32, period: f32, phase: f32, fov: f32 },
}

impl CameraPath {
    /// Keyframe path; keys are checked (finite, times strictly increasing, fov in (0, 180)).
    pub fn keys(keys: Vec<CameraKey>) -> Result<CameraPath> {
        if keys.is_empty() {
            return Err(Error::new("a camera path needs at least one keyframe"));
        }
        for (n, k) in keys.iter().enumerate() {
            if !(k.time.is_finite() && k.position.is_finite() && k.target.is_finite()) {
                return Err(Error::new(format!("camera keyframe {n} has a value that is not finite")));
            }
            if !(k.fov > 0.0 && k.fov < 180.0) {
                return Err(Error::new(format!("camera keyframe {n}: fov {} is outside (0, 180)", k.fov)));
            }
            if n > 0 && k.time <= keys[n - 1].time {
                return Err(Error::new(format!(
                    "camera keyframe {n} has time {} not after the previous key's {}",
                    k.time,
                    keys[n - 1].time
                ))
                .with_help("list keyframes in strictly increasing time"));
            }
        }
        Ok(CameraPath::Keys(keys))
    }

    /// Orbit helper (see [`CameraPath::Orbit`]).
    pub fn orbit(center: Vec3, radius: f32, height: f32, period: f32, fov: f32) -> Result<CameraPath> {
        if !(center.is_finite() && radius.is_finite() && radius > 0.0 && height.is_finite()) {
            return Err(Error::new("orbit centre, radius and height must be finite and the radius > 0"));
        }
        if !(period.is_finite() && period > 0.0 && fov > 0.0 && fov < 180.0) {
            return Err(Error::new("orbit period must be > 0 and fov within (0, 180)"));
        }
        Ok(CameraPath::Orbit { center, radius, height, period, phase: 0.0, fov })
    }

    /// Fly-through helper: pass through `waypoints` at constant `speed` (world units per second),
    /// looking `look_ahead` seconds ahead along the path.
    pub fn fly_through(waypoints: &[Vec3], speed: f32, fov: f32, look_ahead: f32) -> Result<CameraPath> {
        if waypoints.len() < 2 {
            return Err(Error::new("a fly-through needs at least two waypoints"));
        }
        if !(speed.is_finite() && speed > 0.0 && look_ahead.is_finite() && look_ahead > 0.0) {
            return Err(Error::new("fly-through speed and look-ahead must be > 0"));
        }
        let mut t = 0.0;
        let mut keys = Vec::with_capacity(waypoints.len());
        for (n, &p) in waypoints.iter().enumerate() {
            if n > 0 {
                let d = (p - waypoints[n - 1]).length();
                if d <= 0.0 {
                    return Err(Error::new(format!("fly-through waypoints {} and {n} coincide", n - 1)));
                }
                t += d / speed;
            }
            keys.push(CameraKey { time: t, position: p, target: p, fov });
        }
        // Targets: where the camera will be `look_ahead` later (extrapolated past the end).
        let path = CameraPath::keys(keys.clone())?;
        for k in keys.iter_mut() {
            let ahead = path.eval(k.time + look_ahead).position;
            let fallback = k.position + path.velocity(k.time) * look_ahead;
            k.target =
                if (ahead - k.position).length() > 1e-3 * speed * look_ahead { ahead } else { fallback };
        }
        CameraPath::keys(keys)
    }

    /// Time range of the path (an orbit is periodic and has no end).
    pub fn duration(&self) -> f32 {
        match self {
            CameraPath::Keys(k) => k[k.len() - 1].time - k[0].time,
            CameraPath::Orbit { period, .. } => *period,
        }
    }

    /// Pose at `time` (clamped to the keyframe range).
    pub fn eval(&self, time: f32) -> CameraPose {
        match self {
            CameraPath::Orbit { center, radius, height, period, phase, fov } => {
                let a = phase.to_radians() + std::f32::consts::TAU * time / period;
                CameraPose {
                    position: *center + Vec3::new(radius * a.cos(), radius * a.sin(), *height),
                    target: *center,
                    fov: *fov,
                }
            }
            CameraPath::Keys(k) => {
                let n = k.len();
                if n == 1 || time <= k[0].time {
                    return pose(&k[0]);
                }
                if time >= k[n - 1].time {
                    return pose(&k[n - 1]);
                }
                let i = k.partition_point(|key| key.time <= time) - 1;
                let (t0, t1) = (k[i].time, k[i + 1].time);
                let h = t1 - t0;
                let s = (time - t0) / h;
                let herm = |f: &dyn Fn(&CameraKey) -> Vec3| {
                    let m0 = tangent(k, i, f) * h;
                    let m1 = tangent(k, i + 1, f) * h;
                    let (p0, p1) = (f(&k[i]), f(&k[i + 1]));
                    let (s2, s3) = (s * s, s * s * s);
                    (2.0 * s3 - 3.0 * s2 + 1.0) * p0
                        + (s3 - 2.0 * s2 + s) * m0
                        + (-2.0 * s3 + 3.0 * s2) * p1
                        + (s3 - s2) * m1
                };
                let fov = herm(&|k| Vec3::splat(k.fov)).x.clamp(1e-3, 179.0);
                CameraPose { position: herm(&|k| k.position), target: herm(&|k| k.target), fov }
            }
        }
    }

    /// Velocity of the camera position at `time` (central difference of [`CameraPath::eval`]).
    pub fn velocity(&self, time: f32) -> Vec3 {
        let e = 1e-3 * self.duration().max(1e-3);
        (self.eval(time + e).position - self.eval(time - e).position) / (2.0 * e)
    }

    /// Camera at `time`.
    pub fn camera(&self, time: f32, width: u32, height: u32) -> Camera {
        self.eval(time).camera(width, height)
    }
}

fn pose(k: &CameraKey) -> CameraPose {
    CameraPose { position: k.position, target: k.target, fov: k.fov }
}

/// Catmull-Rom tangent dp/dt at key i (one-sided at the ends).
fn tangent(k: &[CameraKey], i: usize, f: &dyn Fn(&CameraKey) -> Vec3) -> Vec3 {
    let n = k.len();
    let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
    (f(&k[b]) - f(&k[a])) / (k[b].time - k[a].time)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(t: f32, x: f32, y: f32) -> CameraKey {
        CameraKey { time: t, position: Vec3::new(x, y, 1.0), target: Vec3::ZERO, fov: 40.0 + t }
    }

    #[test]
    fn passes_keys_and_has_no_kinks() {
        let p = CameraPath::keys(vec![
            key(0.0, 0.0, 0.0),
            key(1.0, 3.0, 1.0),
            key(3.5, 4.0, -2.0),
            key(4.0, 0.0, 0.0),
        ])
        .unwrap();
        for k in match &p {
            CameraPath::Keys(k) => k.clone(),
            _ => unreachable!(),
        } {
            let e = p.eval(k.time);
            assert!((e.position - k.position).length() < 1e-5 && (e.fov - k.fov).abs() < 1e-4);
        }
        // One-sided velocities agree at interior keys (C¹).
        for t in [1.0f32, 3.5] {
            let e = 4e-4;
            let left = (p.eval(t).position - p.eval(t - e).position) / e;
            let right = (p.eval(t + e).position - p.eval(t).position) / e;
            assert!(
                (left - right).length() < 0.02 * left.length().max(1.0),
                "kink at {t}: {left} vs {right}"
            );
        }
        assert!(CameraPath::keys(vec![key(1.0, 0.0, 0.0), key(1.0, 1.0, 0.0)]).is_err());
        assert!(CameraPath::keys(vec![]).is_err());
    }

    #[test]
    fn orbit_and_fly_through() {
        let o = CameraPath::orbit(Vec3::new(1.0, 2.0, 0.0), 5.0, 2.0, 10.0, 45.0).unwrap();
        let p = o.eval(2.5);
        assert!((p.position - Vec3::new(1.0, 7.0, 2.0)).length() < 1e-4);
        assert!(o.camera(0.0, 8, 8).basis().is_ok());
        let f = CameraPath::fly_through(
            &[Vec3::ZERO, Vec3::X * 10.0, Vec3::new(10.0, 10.0, 0.0)],
            2.0,
            50.0,
            0.5,
        )
        .unwrap();
        assert!((f.duration() - 10.0).abs() < 1e-4);
        let p = f.eval(0.0);
        assert!((p.target - p.position).normalize().dot(Vec3::X) > 0.9);
        assert!(CameraPath::fly_through(&[Vec3::ZERO, Vec3::ZERO], 1.0, 50.0, 0.5).is_err());
    }
}
