//! Grid dimensions and world bounding boxes (conventions: z up, cell-centred samples,
//! x-fastest flat index).

use crate::{Error, Result};
use glam::Vec3;
use std::fmt;

/// Memory any single plan may claim, in bytes. `NIMBUS_MEMORY_LIMIT` (bytes, or with a
/// `K`/`M`/`G` suffix) overrides the default of 16 GiB on this 24 GiB machine class.
pub fn memory_limit() -> u64 {
    std::env::var("NIMBUS_MEMORY_LIMIT").ok().and_then(|s| parse_bytes(&s)).unwrap_or(16 << 30)
}

fn parse_bytes(s: &str) -> Option<u64> {
    let s = s.trim();
    let (num, mul) = match s.chars().last()? {
        'K' | 'k' => (&s[..s.len() - 1], 1u64 << 10),
        'M' | 'm' => (&s[..s.len() - 1], 1 << 20),
        'G' | 'g' => (&s[..s.len() - 1], 1 << 30),
        _ => (s, 1),
    };
    num.trim().parse::<u64>().ok()?.checked_mul(mul)
}

/// Human-readable byte count.
pub fn fmt_bytes(b: u64) -> String {
    const U: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1024.0 && u < U.len() - 1 {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} B")
    } else {
        format!("{v:.1} {}", U[u])
    }
}

/// Refuse a plan needing `bytes` before allocating it.
pub fn check_memory(bytes: u64, what: &str) -> Result<()> {
    let limit = memory_limit();
    if bytes > limit {
        return Err(Error::new(format!(
            "{what} would need {} of memory, more than the limit of {}",
            fmt_bytes(bytes),
            fmt_bytes(limit)
        ))
        .with_help(
            "use a smaller grid or image, or raise NIMBUS_MEMORY_LIMIT if the machine has the memory",
        ));
    }
    Ok(())
}

/// Cells along x, y, z (z up). Always at least 1 along each axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Dims {
    pub nx: usize,
    pub ny: usize,
    pub nz: usize,
}

/// Largest extent accepted along one axis.
pub const MAX_AXIS: usize = 1 << 16;

impl Dims {
    /// Checked constructor: every axis in 1..=65536 and `bytes_per_cell` bytes per cell within the
    /// memory limit.
    pub fn new(nx: usize, ny: usize, nz: usize, bytes_per_cell: f64) -> Result<Dims> {
        for (n, a) in [(nx, "x"), (ny, "y"), (nz, "z")] {
            if n == 0 || n > MAX_AXIS {
                return Err(Error::new(format!(
                    "grid size {nx}x{ny}x{nz} has {n} cells along {a}; each axis needs 1 to {MAX_AXIS}"
                )));
            }
        }
        let d = Dims { nx, ny, nz };
        let bytes = d.cells() as f64 * bytes_per_cell;
        check_memory(bytes.min(u64::MAX as f64) as u64, &format!("a {d} grid"))?;
        Ok(d)
    }

    /// Parse `NXxNYxNZ` (also `N` for a cube).
    pub fn parse(s: &str, bytes_per_cell: f64) -> Result<Dims> {
        let bad = || {
            Error::new(format!("'{s}' is not a grid size"))
                .with_help("write it as NXxNYxNZ, e.g. 128x128x64, or a single number for a cube")
        };
        let parts: Vec<&str> = s.trim().split(['x', 'X', '×']).collect();
        let nums: Vec<usize> =
            parts.iter().map(|p| p.trim().parse::<usize>().map_err(|_| bad())).collect::<Result<_>>()?;
        match nums.as_slice() {
            [n] => Dims::new(*n, *n, *n, bytes_per_cell),
            [x, y, z] => Dims::new(*x, *y, *z, bytes_per_cell),
            _ => Err(bad()),
        }
    }

    pub fn cells(&self) -> usize {
        self.nx * self.ny * self.nz
    }

    /// Flat x-fastest index `(k·ny + j)·nx + i`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (k * self.ny + j) * self.nx + i
    }

    pub fn as_array(&self) -> [usize; 3] {
        [self.nx, self.ny, self.nz]
    }
}

impl fmt::Display for Dims {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}x{}", self.nx, self.ny, self.nz)
    }
}

/// Axis-aligned world box `[min, max]`, non-empty on every axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bbox {
    pub min: Vec3,
    pub max: Vec3,
}

impl Bbox {
    pub fn new(min: Vec3, max: Vec3) -> Result<Bbox> {
        if !(min.is_finite() && max.is_finite()) {
            return Err(Error::new(format!("bounding box {min} .. {max} is not finite")));
        }
        if !(min.x < max.x && min.y < max.y && min.z < max.z) {
            return Err(Error::new(format!(
                "bounding box ({},{},{}) .. ({},{},{}) is empty or inverted",
                min.x, min.y, min.z, max.x, max.y, max.z
            ))
            .with_help("every max must be larger than the matching min"));
        }
        Ok(Bbox { min, max })
    }

    /// Parse `xmin,ymin,zmin,xmax,ymax,zmax`.
    pub fn parse(s: &str) -> Result<Bbox> {
        let v: Vec<f32> =
            s.split(',').map(|p| p.trim().parse::<f32>()).collect::<std::result::Result<_, _>>().map_err(
                |_| {
                    Error::new(format!("'{s}' is not a bounding box"))
                        .with_help("write it as xmin,ymin,zmin,xmax,ymax,zmax")
                },
            )?;
        if v.len() != 6 {
            return Err(Error::new(format!("'{s}' has {} numbers, a bounding box needs 6", v.len()))
                .with_help("write it as xmin,ymin,zmin,xmax,ymax,zmax"));
        }
        Bbox::new(Vec3::new(v[0], v[1], v[2]), Vec3::new(v[3], v[4], v[5]))
    }

    /// The box a grid of unit cells spans, [0, n] per axis.
    pub fn unit_cells(d: Dims) -> Bbox {
        Bbox { min: Vec3::ZERO, max: Vec3::new(d.nx as f32, d.ny as f32, d.nz as f32) }
    }

    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }

    /// Cell size h = (max − min) / n per axis.
    pub fn cell_size(&self, d: Dims) -> Vec3 {
        self.size() / Vec3::new(d.nx as f32, d.ny as f32, d.nz as f32)
    }

    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }

    /// Ray/box slab intersection: the parameter interval `[t0, t1]` (clipped to `t >= 0`) where
    /// `o + t·d` is inside, or `None`.
    pub fn intersect(&self, o: Vec3, d: Vec3) -> Option<(f32, f32)> {
        let inv = d.recip();
        let a = (self.min - o) * inv;
        let b = (self.max - o) * inv;
        let lo = a.min(b);
        let hi = a.max(b);
        // NaN from 0·inf (ray in a slab plane) is dropped by max/min element selection below.
        let t0 = lo.x.max(lo.y).max(lo.z).max(0.0);
        let t1 = hi.x.min(hi.y).min(hi.z);
        (t1 >= t0).then_some((t0, t1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dims_refuse_zero_and_absurd() {
        assert!(Dims::new(0, 4, 4, 1.0).is_err());
        let e = Dims::new(60000, 60000, 60000, 1.0).unwrap_err();
        assert!(e.message.contains("memory"), "{e}");
        assert_eq!(Dims::parse("4x5x6", 1.0).unwrap(), Dims { nx: 4, ny: 5, nz: 6 });
        assert_eq!(Dims::parse("7", 1.0).unwrap(), Dims { nx: 7, ny: 7, nz: 7 });
        assert!(Dims::parse("4x5", 1.0).is_err());
        assert!(Dims::parse("ax5x6", 1.0).is_err());
    }

    #[test]
    fn bbox_checks_and_intersects() {
        assert!(Bbox::parse("0,0,0,1,1,0").is_err());
        assert!(Bbox::parse("0,0,0,1,1").is_err());
        let b = Bbox::parse("-1,-1,0,1,1,2").unwrap();
        let (t0, t1) = b.intersect(Vec3::new(0.0, -5.0, 1.0), Vec3::Y).unwrap();
        assert!((t0 - 4.0).abs() < 1e-6 && (t1 - 6.0).abs() < 1e-6);
        assert!(b.intersect(Vec3::new(0.0, -5.0, 3.0), Vec3::Y).is_none());
        let (t0, _) = b.intersect(Vec3::new(0.0, 0.0, 1.0), Vec3::X).unwrap();
        assert_eq!(t0, 0.0);
    }
}
