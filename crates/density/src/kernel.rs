//! Smoothing kernels that turn the binary `cld` field into density (Dobashi 2000; algorithms.md
//! §2): q(x) = Σ w(d)·s(x + d) / Σ w(d), with s the cell's source value (1 for cloud, or its
//! fade factor). Each kernel is a plug-in created by name with checked parameters.
//!
//! Normalisation divides by the full kernel sum, so a solid block of cloud has density exactly 1
//! in its interior, and near the grid edge (zero boundary) density falls off as if the grid were
//! surrounded by clear sky.

use nimbus_core::{Entry, Error, ParamKind, ParamSpec, PluginInfo, PluginKind, Resolved, Result};

/// What the kernel sees past the grid edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Boundary {
    /// Cells outside the grid hold no cloud (the paper's boundary: terms outside are removed).
    Zero,
    /// The grid wraps around (toroidal), matching a periodic automaton.
    Periodic,
}

/// The weights of a kernel, unnormalised.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// w(dx, dy, dz) = w1(dx)·w1(dy)·w1(dz); `w1` has `2r + 1` entries, index `d + r`.
    Separable(Vec<f32>),
    /// Any weights over the `(2r + 1)³` cube, x fastest, index `((dz+r)·n + dy+r)·n + dx+r`.
    Full(Vec<f32>),
}

/// A compiled smoothing kernel: radius (support `[-r, r]` per axis), weights and boundary.
#[derive(Debug, Clone, PartialEq)]
pub struct KernelSpec {
    pub name: String,
    pub radius: usize,
    pub shape: Shape,
    pub boundary: Boundary,
}

/// Largest support radius in cells any kernel may have.
pub const MAX_RADIUS: usize = 8;

impl KernelSpec {
    /// Plain average over a `(2r + 1)³` box (box3: r = 1, box5: r = 2).
    pub fn boxed(radius: usize, boundary: Boundary) -> Result<KernelSpec> {
        check_radius(radius)?;
        let name = format!("box{}", 2 * radius + 1);
        Ok(KernelSpec { name, radius, shape: Shape::Separable(vec![1.0; 2 * radius + 1]), boundary })
    }

    /// Truncated Gaussian exp(−d²/2σ²) per axis over `[-r, r]`; separable.
    pub fn gaussian(radius: usize, sigma: f64, boundary: Boundary) -> Result<KernelSpec> {
        check_radius(radius)?;
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(Error::new(format!("gaussian sigma {sigma} must be a positive number of cells")));
        }
        let r = radius as i64;
        let w = (-r..=r).map(|d| (-(d * d) as f64 / (2.0 * sigma * sigma)).exp() as f32).collect();
        Ok(KernelSpec { name: "gaussian".into(), radius, shape: Shape::Separable(w), boundary })
    }

    /// Wyvill's field function f(a) = −4/9 a⁶ + 17/9 a⁴ − 22/9 a² + 1 for a = |d|/R < 1 (Dobashi
    /// 2000's metaballs, one per cloud cell), R in cells; support r = ⌈R⌉ − 1.
    pub fn metaball(radius: f64, boundary: Boundary) -> Result<KernelSpec> {
        if !(radius.is_finite() && (1.0..=MAX_RADIUS as f64 + 1.0).contains(&radius)) {
            return Err(Error::new(format!(
                "metaball radius {radius} must be between 1 and {} cells",
                MAX_RADIUS + 1
            )));
        }
        let r = (radius.ceil() as usize).saturating_sub(1);
        let n = 2 * r + 1;
        let mut w = vec![0.0f32; n * n * n];
        let ri = r as i64;
        for dz in -ri..=ri {
            for dy in -ri..=ri {
                for dx in -ri..=ri {
                    let a2 = (dx * dx + dy * dy + dz * dz) as f64 / (radius * radius);
                    let idx = (((dz + ri) as usize * n) + (dy + ri) as usize) * n + (dx + ri) as usize;
                    w[idx] = wyvill(a2) as f32;
                }
            }
        }
        Ok(KernelSpec { name: "metaball".into(), radius: r, shape: Shape::Full(w), boundary })
    }

    /// Weight at offset (dx, dy, dz), each in `[-r, r]` (0 outside).
    pub fn weight(&self, dx: i64, dy: i64, dz: i64) -> f32 {
        let r = self.radius as i64;
        // Unsigned magnitudes: `abs` of i64::MIN wraps below r.
        if [dx, dy, dz].iter().any(|d| d.unsigned_abs() > r as u64) {
            return 0.0;
        }
        let n = (2 * r + 1) as usize;
        let (x, y, z) = ((dx + r) as usize, (dy + r) as usize, (dz + r) as usize);
        match &self.shape {
            Shape::Separable(w) => w[x] * w[y] * w[z],
            Shape::Full(w) => w[(z * n + y) * n + x],
        }
    }
}

/// Wyvill's f as a function of a² (a = distance / radius); zero for a ≥ 1.
pub fn wyvill(a2: f64) -> f64 {
    if a2 >= 1.0 {
        return 0.0;
    }
    let a4 = a2 * a2;
    // A double root at a² = 1: rounding next to it must not make a weight negative.
    (-4.0 / 9.0 * a4 * a2 + 17.0 / 9.0 * a4 - 22.0 / 9.0 * a2 + 1.0).max(0.0)
}

fn check_radius(r: usize) -> Result<()> {
    if r == 0 || r > MAX_RADIUS {
        return Err(Error::new(format!("kernel radius {r} must be 1 to {MAX_RADIUS} cells")));
    }
    Ok(())
}

fn boundary_param() -> ParamSpec {
    ParamSpec::choice(
        "boundary",
        "zero",
        &["zero", "periodic"],
        "outside the grid: zero = clear sky (the paper's rule), periodic = wrap around",
    )
}

fn boundary_of(r: &Resolved) -> Boundary {
    match r.text("boundary") {
        "periodic" => Boundary::Periodic,
        _ => Boundary::Zero,
    }
}

fn info(name: &str, doc: &str, mut params: Vec<ParamSpec>) -> PluginInfo {
    params.push(boundary_param());
    PluginInfo { kind: PluginKind::Kernel, name: name.into(), doc: doc.into(), params }
}

/// The native smoothing kernels, for the registry.
pub fn kernel_entries() -> Vec<Entry<KernelSpec>> {
    vec![
        Entry::new(info("box3", "plain average over 3x3x3 cells (LuckyCloud's smoothing)", vec![]), |r| {
            KernelSpec::boxed(1, boundary_of(r))
        }),
        Entry::new(info("box5", "plain average over 5x5x5 cells", vec![]), |r| {
            KernelSpec::boxed(2, boundary_of(r))
        }),
        Entry::new(
            info(
                "gaussian",
                "separable truncated Gaussian",
                vec![
                    ParamSpec::int("radius", 2, 1, MAX_RADIUS as i64, "support half-width in cells"),
                    ParamSpec::float(
                        "sigma",
                        1.0,
                        ParamKind::Float { min: 0.0, max: 16.0, min_open: true, max_open: false },
                        "standard deviation in cells",
                    ),
                ],
            ),
            |r| KernelSpec::gaussian(r.i64("radius") as usize, r.f64("sigma"), boundary_of(r)),
        ),
        Entry::new(
            info(
                "metaball",
                "Wyvill field function of Dobashi 2000, one metaball per cloud cell",
                vec![ParamSpec::float(
                    "radius",
                    2.0,
                    ParamKind::float(1.0, MAX_RADIUS as f64 + 1.0),
                    "metaball radius in cells",
                )],
            ),
            |r| KernelSpec::metaball(r.f64("radius"), boundary_of(r)),
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::{Catalog, Params, Value};

    #[test]
    fn catalog_creates_checked_kernels() {
        let c = Catalog::new(PluginKind::Kernel, kernel_entries());
        assert_eq!(c.names(), ["box3", "box5", "gaussian", "metaball"]);
        let k = c.create("box5", &Params::new()).unwrap();
        assert_eq!((k.radius, k.boundary), (2, Boundary::Zero));
        let g = c
            .create(
                "gaussian",
                &Params::new().with("radius", Value::Int(3)).with("boundary", Value::Text("periodic".into())),
            )
            .unwrap();
        assert_eq!((g.radius, g.boundary), (3, Boundary::Periodic));
        assert!(c.create("gaussian", &Params::new().with("sigma", Value::Float(0.0))).is_err());
        assert!(c.create("gaussian", &Params::new().with("radius", Value::Int(99))).is_err());
        assert!(c.create("box3", &Params::new().with("boundary", Value::Text("mirror".into()))).is_err());
        let m = c.create("metaball", &Params::new()).unwrap();
        assert_eq!(m.radius, 1);
        assert_eq!(m.weight(0, 0, 0), 1.0);
        assert!(m.weight(1, 1, 1) > 0.0 && m.weight(1, 1, 1) < m.weight(1, 0, 0));
    }

    #[test]
    fn weight_is_zero_outside_the_radius_even_at_the_extremes() {
        let k = KernelSpec::gaussian(2, 1.0, Boundary::Zero).unwrap();
        for d in [i64::MIN, i64::MIN + 1, -3, 3, i64::MAX] {
            assert_eq!(k.weight(d, 0, 0), 0.0, "{d}");
            assert_eq!(k.weight(0, d, 0), 0.0, "{d}");
            assert_eq!(k.weight(0, 0, d), 0.0, "{d}");
        }
        assert!(k.weight(2, -2, 0) > 0.0);
    }

    #[test]
    fn wyvill_is_one_at_centre_and_zero_at_rim() {
        assert_eq!(wyvill(0.0), 1.0);
        assert!(wyvill(1.0 - 1e-12).abs() < 1e-9);
        assert_eq!(wyvill(1.5), 0.0);
        // f(0.5) = −4/9/64 + 17/9/16 − 22/9/4 + 1
        let a = 0.5f64;
        let want = -4.0 / 9.0 * a.powi(6) + 17.0 / 9.0 * a.powi(4) - 22.0 / 9.0 * a.powi(2) + 1.0;
        assert!((wyvill(a * a) - want).abs() < 1e-15);
    }

    /// Next to its double root at a² = 1 the polynomial rounds either way: never below zero.
    #[test]
    fn wyvill_is_never_negative_next_to_the_rim() {
        let mut x = 1.0f64;
        for _ in 0..200_000 {
            x = f64::from_bits(x.to_bits() - 1);
            assert!(wyvill(x) >= 0.0, "wyvill({x}) = {}", wyvill(x));
        }
    }
}
