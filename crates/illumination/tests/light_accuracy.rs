//! The `escape` light model: its escape channels against an analytic case and a naive
//! per-cell march, its limits (one octave = single scattering, no cloud around = no multiple
//! scattering), bounds over random parameters, and determinism across thread counts.
//! Image-space accuracy against the path tracer is measured by the bench example
//! `light_accuracy` (see docs/light-accuracy.md), not here.

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Catalog, Dims, Params, PluginKind, Value};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::light::bench::BenchHg as Hg;
use nimbus_illumination::light::{self, escape, march, LightModel};
use nimbus_illumination::{Medium, Sky, Sun, VolumeScene};
use std::f32::consts::PI;
use std::sync::Arc;

fn model(name: &str, kv: &[(&str, &str)]) -> Arc<dyn LightModel> {
    let mut p = Params::new();
    for (k, v) in kv {
        p.insert(k, Value::Text(v.to_string()));
    }
    Catalog::new(PluginKind::LightModel, light::light_entries()).create(name, &p).unwrap()
}

fn scene_from(grid: DensityGrid, sigma_t: f32, albedo: f32, sun: Vec3) -> VolumeScene {
    VolumeScene {
        occupancy: Arc::new(Occupancy::build(&grid, 4)),
        density: Arc::new(grid),
        medium: Medium::new(sigma_t, albedo).unwrap(),
        phase: Arc::new(Hg(0.5)),
        sun: Sun::new(sun, 1.0).unwrap(),
        sky: Sky::new(0.1).unwrap(),
    }
}

/// Random blobs with empty margins (so empty bricks exist).
fn blobs(seed: u64, dims: Dims, sigma_t: f32, sun: Vec3) -> VolumeScene {
    let bbox = Bbox::new(Vec3::new(-1.0, -0.5, 0.0), Vec3::new(1.2, 0.8, 1.5)).unwrap();
    let mut rng = SplitMix64::stream(seed, 7, 0, 0);
    let centres: Vec<(Vec3, f32)> = (0..3)
        .map(|_| {
            (
                Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 0.5 + 0.25,
                0.15 + 0.1 * rng.next_f32(),
            )
        })
        .collect();
    let mut data = vec![0.0f32; dims.cells()];
    for k in 0..dims.nz {
        for j in 0..dims.ny {
            for i in 0..dims.nx {
                let p = (Vec3::new(i as f32, j as f32, k as f32) + 0.5)
                    / Vec3::new(dims.nx as f32, dims.ny as f32, dims.nz as f32);
                let v: f32 =
                    centres.iter().map(|(c, r)| (1.0 - ((p - *c).length() / r).powi(2)).max(0.0)).sum();
                data[dims.index(i, j, k)] = v;
            }
        }
    }
    scene_from(DensityGrid::from_data(dims, bbox, data).unwrap(), sigma_t, 0.95, sun)
}

/// Escape channels at rates r: E = 1 − mean over the six axis directions of e^(−r·τ), with τ
/// marched naively per cell.
fn naive_escape(scene: &VolumeScene, rate: f32) -> Vec<f32> {
    let g = &scene.density;
    let d = g.dims;
    let mut out = vec![0.0; d.cells()];
    let axes = [Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z];
    light::for_each_occupied(scene, |n| {
        let (i, j, k) = (n % d.nx, (n / d.nx) % d.ny, n / (d.nx * d.ny));
        let c = Vec3::new(i as f32, j as f32, k as f32);
        let mut v = 0.0f64;
        for a in axes {
            let tau = scene.medium.sigma_t as f64 * march::density_integral(g, &scene.occupancy, c, a);
            v += (-(rate as f64) * tau).exp() / 6.0;
        }
        out[n] = (1.0 - v).clamp(0.0, 1.0) as f32;
    });
    out
}

#[test]
fn escape_of_a_uniform_box_is_analytic() {
    // Uniform density fills the box to its faces (clamped outer half cells), so along the
    // axes τ = σ·(distance from the cell centre to the face).
    let dims = Dims::new(12, 10, 8, 4.0).unwrap();
    let bbox = Bbox::new(Vec3::ZERO, Vec3::new(1.2, 1.0, 0.8)).unwrap();
    let grid = DensityGrid::from_data(dims, bbox, vec![1.0; dims.cells()]).unwrap();
    let sigma = 3.0;
    let scene = scene_from(grid, sigma, 0.9, Vec3::new(0.3, 0.2, 0.9));
    let rates = [1.0f32, 0.3, 0.09];
    let mut esc = Vec::new();
    escape::escape_channels(&scene, &rates, &mut esc).unwrap();
    let h = 0.1f32;
    for k in 0..dims.nz {
        for j in 0..dims.ny {
            for i in 0..dims.nx {
                let x = [(i, dims.nx), (j, dims.ny), (k, dims.nz)];
                for (r, e) in rates.iter().zip(&esc) {
                    let mut v = 0.0;
                    for (c, n) in x {
                        let lo = (c as f32 + 0.5) * h;
                        let hi = (n as f32 - c as f32 - 0.5) * h;
                        v += ((-r * sigma * lo).exp() + (-r * sigma * hi).exp()) / 6.0;
                    }
                    let got = e[dims.index(i, j, k)];
                    assert!((got - (1.0 - v)).abs() < 2e-4, "({i},{j},{k}) rate {r}: {got} vs {}", 1.0 - v);
                }
            }
        }
    }
}

#[test]
fn escape_channels_match_a_naive_march() {
    let dims = Dims::new(20, 18, 22, 4.0).unwrap();
    let scene = blobs(3, dims, 12.0, Vec3::new(-0.4, 0.5, 0.77));
    let rates = [0.7f32, 0.2, 0.05, 0.6];
    let mut esc = Vec::new();
    escape::escape_channels(&scene, &rates, &mut esc).unwrap();
    for (r, e) in rates.iter().zip(&esc) {
        let naive = naive_escape(&scene, *r);
        light::for_each_occupied(&scene, |n| {
            assert!((e[n] - naive[n]).abs() < 1e-3, "cell {n} rate {r}: {} vs {}", e[n], naive[n]);
        });
    }
}

#[test]
fn coarse_grid_is_the_block_mean_and_keeps_the_mass() {
    let dims = Dims::new(21, 18, 23, 4.0).unwrap();
    let scene = blobs(9, dims, 6.0, Vec3::new(-0.4, 0.5, 0.77));
    let c = escape::coarse_scene(&scene, 2).unwrap();
    let (g, gc) = (&scene.density, &c.density);
    assert_eq!((gc.dims.nx, gc.dims.ny, gc.dims.nz), (11, 9, 12));
    // Same cell size and origin, box extended to whole coarse cells.
    let (h, hc) = (g.bbox.cell_size(g.dims), gc.bbox.cell_size(gc.dims));
    assert!((hc - 2.0 * h).abs().max_element() < 1e-6 && gc.bbox.min == g.bbox.min);
    for (n, v) in gc.data.iter().enumerate() {
        let (i, j, k) = (n % 11, (n / 11) % 9, n / 99);
        let mut sum = 0.0;
        for (x, y, z) in (0..8).map(|b| (2 * i + (b & 1), 2 * j + ((b >> 1) & 1), 2 * k + (b >> 2))) {
            if x < 21 && y < 18 && z < 23 {
                sum += g.data[dims.index(x, y, z)];
            }
        }
        assert_eq!(*v, sum / 8.0, "coarse cell {n}: the block mean, summed z, y, x as coarse_scene does");
    }
    // Blocks across brick edges (f = 3 with 4³ bricks): the same exact block sums.
    let c3 = escape::coarse_scene(&scene, 3).unwrap();
    let d3 = c3.density.dims;
    for (n, v) in c3.density.data.iter().enumerate() {
        let (i, j, k) = (n % d3.nx, (n / d3.nx) % d3.ny, n / (d3.nx * d3.ny));
        let mut sum = 0.0;
        for z in 3 * k..(3 * k + 3).min(23) {
            for y in 3 * j..(3 * j + 3).min(18) {
                for x in 3 * i..(3 * i + 3).min(21) {
                    sum += g.data[dims.index(x, y, z)];
                }
            }
        }
        assert_eq!(*v, sum * (1.0 / 27.0), "f = 3, coarse cell {n}");
    }
    // Total mass is kept (each fine cell counted once, at 1/8 of a coarse cell's volume).
    let (m, mc): (f64, f64) =
        (g.data.iter().map(|v| *v as f64).sum(), gc.data.iter().map(|v| 8.0 * *v as f64).sum());
    assert!((m - mc).abs() < 1e-4 * m);
    // The coarse occupancy (built only where the coarse grid can be non-zero) equals a full
    // build's, for brick edges below, at and above the coarse factor.
    for (f, brick) in [(2, 4), (3, 4), (2, 1), (2, 2), (4, 2), (2, 8), (3, 8)] {
        let mut s = scene.clone();
        s.occupancy = Arc::new(Occupancy::build(&s.density, brick));
        let c = escape::coarse_scene(&s, f).unwrap();
        assert_eq!(*c.occupancy, Occupancy::build(&c.density, brick), "f {f}, brick {brick}");
        assert!(c.occupancy.occupied() > 0);
    }
}

#[test]
fn one_octave_is_single_scattering_and_lone_wisps_get_no_multiple_scattering() {
    let dims = Dims::new(16, 16, 16, 4.0).unwrap();
    let scene = blobs(5, dims, 10.0, Vec3::new(0.2, -0.3, 0.9));
    let one = model("escape", &[("octaves", "1")]).compute(&scene).unwrap();
    let single = model("single", &[("integrator", "lattice"), ("sky", "none")]).compute(&scene).unwrap();
    assert_eq!(one.sun, single.sun);
    assert!(one.ms.iter().all(|m| *m == 0.0));
    // A cloud of vanishing optical depth: nothing around to scatter light back, so the
    // multiple-scattering terms vanish with it (linearly in σ_t) while the direct beam stays.
    let thin = scene_from((*scene.density).clone(), 1e-4, 0.95, scene.sun.dir);
    let v = model("escape", &[]).compute(&thin).unwrap();
    let mut worst = 0.0f32;
    light::for_each_occupied(&thin, |i| worst = worst.max(v.ms[i]).max(v.sun[i] - single_t(&thin, i)));
    assert!(worst < 1e-4, "thin cloud gets multiple scattering {worst}");
}

fn single_t(scene: &VolumeScene, i: usize) -> f32 {
    let d = scene.density.dims;
    let c = Vec3::new((i % d.nx) as f32, ((i / d.nx) % d.ny) as f32, (i / (d.nx * d.ny)) as f32);
    let tau = scene.medium.sigma_t as f64
        * march::density_integral(&scene.density, &scene.occupancy, c, scene.sun.dir);
    (-tau).exp() as f32
}

#[test]
fn random_parameters_give_bounded_finite_light() {
    let mut rng = SplitMix64::stream(11, 0, 0, 0);
    for case in 0..12 {
        let sigma = 10f32.powf(-3.0 + 7.0 * rng.next_f32());
        let sun = Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.5, rng.next_f32() - 0.2);
        let dims = Dims::new(8 + case, 12, 9 + 2 * case, 4.0).unwrap();
        let mut scene = blobs(case as u64, dims, sigma, sun);
        scene.medium = Medium::new(sigma, rng.next_f32()).unwrap();
        let (o, b, c, d) =
            (1 + (case % escape::MAX_OCTAVES), 0.05 + 0.9 * rng.next_f32(), rng.next_f32(), rng.next_f32());
        let kv = [
            ("octaves", o.to_string()),
            ("b", b.to_string()),
            ("c", c.to_string()),
            ("d", d.to_string()),
            ("s", (10.0 * rng.next_f32()).to_string()),
            ("eb", (0.05 + 0.9 * rng.next_f32()).to_string()),
            ("p", (0.5 + 3.0 * rng.next_f32()).to_string()),
            ("reach", (2.0 * rng.next_f32()).to_string()),
            ("tail", (2.0 * rng.next_f32()).to_string()),
            ("h", (20.0 * rng.next_f32() - 10.0).to_string()),
            ("hn", (4.0 * rng.next_f32()).to_string()),
        ];
        let tail: f32 = kv[8].1.parse().unwrap();
        let kv: Vec<(&str, &str)> = kv.iter().map(|(k, v)| (*k, v.as_str())).collect();
        let v = model("escape", &kv).compute(&scene).unwrap();
        // Energy: each octave carries at most (a·c)^k of the beam and the tail
        // tail·Σ_{k≥n}(a·c)^k, split between the lobe (sun channel, weighted by the normalised
        // phase) and the isotropic ms channel, whatever the flux lobe does.
        let ac = scene.medium.albedo * c;
        let mut total: f32 = (1..o).map(|k| ac.powi(k as i32)).sum();
        if o > 1 && ac < 1.0 {
            total += tail * ac.powi(o as i32) / (1.0 - ac);
        }
        for i in 0..dims.cells() {
            assert!(v.sun[i].is_finite() && v.ms[i].is_finite() && v.sky[i].is_finite(), "case {case}");
            assert!(v.ms[i] >= 0.0 && v.sun[i] >= 0.0, "case {case}");
            assert!(
                v.sun[i] + 4.0 * PI * v.ms[i] <= (1.0 + total) * (1.0 + 1e-5),
                "case {case}: energy created"
            );
            assert!((0.0..=1.0 + 1e-5).contains(&v.sky[i]), "case {case}: sky {}", v.sky[i]);
        }
    }
}

#[test]
fn escape_does_not_depend_on_thread_count() {
    let dims = Dims::new(40, 36, 44, 4.0).unwrap();
    let scene = blobs(21, dims, 8.0, Vec3::new(-0.4, 0.5, 0.77));
    let m = model("escape", &[]);
    let run = |t: usize| {
        rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap().install(|| m.compute(&scene).unwrap())
    };
    let (a, b, c) = (run(1), run(2), run(3));
    assert!(a == b && b == c);
    // compute_into on a stale buffer of another scene gives the same result as a fresh compute.
    let other = blobs(22, dims, 30.0, Vec3::new(0.4, 0.1, 0.9));
    let mut v = m.compute(&other).unwrap();
    m.compute_into(&scene, &mut v, Some(&other.occupancy)).unwrap();
    assert!(v == a);
}

#[test]
fn tiny_and_flat_grids_give_finite_light() {
    for (nx, ny, nz) in [(1, 1, 1), (1, 3, 2), (2, 1, 5), (7, 1, 1), (3, 4, 1)] {
        let dims = Dims::new(nx, ny, nz, 4.0).unwrap();
        let bbox = Bbox::new(Vec3::ZERO, Vec3::new(nx as f32, ny as f32, nz as f32) * 0.1).unwrap();
        let grid = DensityGrid::from_data(dims, bbox, vec![1.0; dims.cells()]).unwrap();
        let scene = scene_from(grid, 5.0, 0.98, Vec3::new(0.3, -0.2, 0.9));
        for coarse in ["1", "2", "4"] {
            let v = model("escape", &[("coarse", coarse)]).compute(&scene).unwrap();
            for i in 0..dims.cells() {
                assert!(
                    v.sun[i].is_finite() && v.ms[i].is_finite() && v.ms[i] >= 0.0,
                    "{dims} coarse {coarse}"
                );
            }
        }
    }
}

/// The per-cell octave pass written plainly, one cell at a time (scalar): the six axis depths
/// (within the reach; coarse ones interpolated trilinearly, x, then y, then z), then per term
/// (octaves k = 1..n−1 and the diffusive tail) e = T^(r_k)·E_k^p with
/// E_k = 1 − (1/6)·Σ_axes t_a, t_a = e^(−rate_k·τ_a), plus the flux lobe f from the escape
/// vector Σ_a ω_a·t_a/6, summed into sun and ms and clipped as the model documents.
fn naive_escape_light(scene: &VolumeScene, kv: &[(&str, &str)], coarse: usize) -> (Vec<f32>, Vec<f32>) {
    use light::sweep::{flush, transmittance};
    let get = |k: &str, dflt: f32| kv.iter().find(|(n, _)| *n == k).map_or(dflt, |(_, v)| v.parse().unwrap());
    let (octaves, b, c, s, eb, dl, p) = (
        get("octaves", 5.0) as i32,
        get("b", 0.34),
        get("c", 0.91),
        get("s", 8.0),
        get("eb", 0.31),
        get("d", 0.53),
        get("p", 2.0),
    );
    let (reach, tail, h, hn) = (get("reach", 0.6), get("tail", 1.15), get("h", 2.7), get("hn", 0.6));
    let reach = if reach > 0.0 { reach } else { f32::INFINITY };
    let mut kv1: Vec<(&str, &str)> = kv.iter().filter(|(k, _)| *k != "octaves").copied().collect();
    kv1.push(("octaves", "1"));
    let base = model("escape", &kv1).compute(scene).unwrap();
    let (mut sun, mut ms) = (base.sun.clone(), vec![0.0f32; base.sun.len()]);
    let d = scene.density.dims;
    let (c_scene, f) =
        if coarse > 1 { (escape::coarse_scene(scene, coarse).unwrap(), coarse) } else { (scene.clone(), 1) };
    let dc = c_scene.density.dims;
    let mut depths = Vec::new();
    escape::axis_depths_within(&c_scene, reach, &mut depths).unwrap();
    let tap = |x: usize, n: usize| {
        let cc = ((x as f32 + 0.5) / f as f32 - 0.5).clamp(0.0, (n - 1) as f32);
        let c0 = (cc as usize).min(n.saturating_sub(2));
        (c0, (c0 + 1).min(n - 1), cc - c0 as f32)
    };
    let lerp = |a: f32, b: f32, t: f32| a + t * (b - a);
    let a = scene.medium.albedo;
    let ac = a * c;
    let n_oct = octaves.min(escape::MAX_OCTAVES as i32);
    // Terms: [wl, wi, r, rate, flux weight].
    let mut terms: Vec<[f32; 5]> = (1..n_oct)
        .map(|o| {
            let w = ac.powi(o);
            [w * dl.powi(o), w * (1.0 - dl.powi(o)) / (4.0 * PI), b.powi(o), s * eb.powi(o), h * w]
        })
        .collect();
    if tail > 0.0 && n_oct > 1 && ac < 1.0 {
        let kappa = light::sky::diffusion_kappa(a, scene.phase.mean_cosine());
        let w = ac.powi(n_oct) * (tail / (1.0 - ac));
        let hw = h * ac.powi(n_oct) * (tail / (1.0 - ac));
        terms.push([0.0, w / (4.0 * PI), kappa.max(b.powi(n_oct)), s * eb.powi(n_oct - 1), hw]);
    }
    let flux = terms.iter().any(|t| t[4] != 0.0);
    let sd = scene.sun.dir.normalize_or_zero() / 6.0;
    let pow = |e: f32| {
        if p == 1.0 {
            e
        } else if p == 2.0 {
            e * e
        } else if p == 3.0 {
            e * e * e
        } else if e > 0.0 {
            e.powf(p)
        } else {
            0.0
        }
    };
    light::for_each_occupied(scene, |n| {
        let (i, j, k) = (n % d.nx, (n / d.nx) % d.ny, n / (d.nx * d.ny));
        let axis: Vec<f32> = (0..6)
            .map(|ch| {
                let v = &depths[ch];
                if f == 1 {
                    return v[n];
                }
                let ((i0, i1, fx), (j0, j1, fy), (k0, k1, fz)) =
                    (tap(i, dc.nx), tap(j, dc.ny), tap(k, dc.nz));
                let at = |i: usize, j: usize, k: usize| v[dc.index(i, j, k)];
                let y0 = lerp(
                    lerp(at(i0, j0, k0), at(i1, j0, k0), fx),
                    lerp(at(i0, j1, k0), at(i1, j1, k0), fx),
                    fy,
                );
                let y1 = lerp(
                    lerp(at(i0, j0, k1), at(i1, j0, k1), fx),
                    lerp(at(i0, j1, k1), at(i1, j1, k1), fx),
                    fy,
                );
                lerp(y0, y1, fz)
            })
            .collect();
        let t = sun[n];
        let tau = -t.max(1e-30).ln();
        let (mut lobe, mut iso) = (0.0f32, 0.0f32);
        for &[wl, wi, r, rate, hw] in &terms {
            let ta: Vec<f32> = axis.iter().map(|x| transmittance(rate * x)).collect();
            if !flux {
                let mut v = 0.0;
                for x in &ta {
                    v += x;
                }
                let esc: f32 = (1.0 - v / 6.0).clamp(0.0, 1.0);
                let e = transmittance(r * tau) * pow(esc);
                lobe += wl * e;
                iso += wi * e;
                continue;
            }
            let v = ta[0] + ta[1] + ta[2] + ta[3] + ta[4] + ta[5];
            let esc: f32 = (1.0 - v / 6.0).clamp(0.0, 1.0);
            let m = [ta[0] - ta[1], ta[2] - ta[3], ta[4] - ta[5]];
            let m_dot = m[0] * sd.x + m[1] * sd.y + m[2] * sd.z;
            let ts = transmittance(r * tau);
            let pe1 = if p == 2.0 {
                esc
            } else if esc > 0.0 {
                pow(esc) / esc
            } else {
                0.0
            };
            let e = ts * pe1 * esc;
            let mut fl = (ts * pe1 * m_dot).max(-e).min(e);
            if fl < 0.0 {
                fl *= hn;
            }
            let m2 = m[0] * m[0] + m[1] * m[1] + m[2] * m[2];
            let cos = if m2 > 0.0 { ((6.0 * m_dot.abs()) / m2.sqrt()).min(1.0) } else { 0.0 };
            fl *= cos;
            lobe += wl * e - hw * fl;
            iso += wi * e + hw / (4.0 * PI) * fl;
        }
        if !flux {
            (sun[n], ms[n]) = (flush(t + lobe), flush(iso));
            return;
        }
        if iso < 0.0 {
            lobe += 4.0 * PI * iso;
            iso = 0.0;
        }
        if lobe < -0.5 * t {
            iso -= (-0.5 * t - lobe) / (4.0 * PI);
            lobe = -0.5 * t;
        }
        (sun[n], ms[n]) = (flush(t + lobe), flush(iso.max(0.0)));
    });
    (sun, ms)
}

#[test]
fn the_octave_pass_is_bit_identical_to_the_scalar_formula() {
    let cases: [(u64, &[(&str, &str)]); 8] = [
        (31, &[]),
        (32, &[("coarse", "1")]),
        (33, &[("coarse", "3"), ("p", "1.0")]),
        (34, &[("p", "2.7"), ("octaves", "8"), ("eb", "0.5")]),
        (35, &[("p", "3.0"), ("coarse", "4"), ("octaves", "3")]),
        // Without the flux lobe (the plain octave loop), without reach and tail, and with a
        // strong flux lobe that makes both clips bind somewhere.
        (36, &[("h", "0.0")]),
        (37, &[("h", "0.0"), ("tail", "0.0"), ("reach", "0.0")]),
        (38, &[("h", "-9.0"), ("hn", "4.0"), ("reach", "0.2"), ("tail", "3.0")]),
    ];
    for (seed, kv) in cases {
        let dims = Dims::new(30 + seed as usize % 3, 26, 23, 4.0).unwrap();
        let scene = blobs(seed, dims, 14.0, Vec3::new(-0.4, 0.5, 0.77));
        let coarse = kv.iter().find(|(k, _)| *k == "coarse").map_or(2, |(_, v)| v.parse().unwrap());
        let (sun, ms) = naive_escape_light(&scene, kv, coarse);
        // Both builds of the octave loop: AVX2 where the CPU has it, and the portable SSE2 one
        // (process-wide switch; every other test's results are the same either way).
        for portable in [false, true] {
            light::sweep::force_portable(portable);
            let got = model("escape", kv).compute(&scene).unwrap();
            light::sweep::force_portable(false);
            assert!(
                got.sun == sun && got.ms == ms,
                "seed {seed} {kv:?} portable {portable}: not bit-identical"
            );
        }
    }
}

#[test]
fn windowed_axis_depths_weight_distant_cloud_by_the_reach() {
    // Cloud everywhere (every brick occupied) so every cell has its depths. Along an axis the
    // full depth obeys D(i) = D(i⁺) + seg(i) (i⁺ the neighbour toward the boundary); the
    // windowed one D_w(i) = e^(−h/reach)·D_w(i⁺) + seg(i): cloud at distance r weighs e^(−r/reach).
    let dims = Dims::new(20, 14, 17, 4.0).unwrap();
    let mut scene = blobs(41, dims, 6.0, Vec3::new(0.3, 0.2, 0.9));
    let mut g = (*scene.density).clone();
    for v in g.data.iter_mut() {
        *v += 0.2;
    }
    scene.occupancy = Arc::new(Occupancy::build(&g, 4));
    scene.density = Arc::new(g);
    let h = scene.density.bbox.cell_size(dims);
    let (mut full, mut win) = (Vec::new(), Vec::new());
    escape::axis_depths(&scene, &mut full).unwrap();
    for reach in [0.05f32, 0.3, 2.0] {
        escape::axis_depths_within(&scene, reach, &mut win).unwrap();
        // +x (channel 0): the boundary is at i = nx − 1; −z (channel 5): at k = 0.
        for (ch, step) in [(0usize, h.x), (5, h.z)] {
            let w = (-step / reach).exp();
            for k in 0..dims.nz {
                for j in 0..dims.ny {
                    let line: Vec<usize> = if ch == 0 {
                        (0..dims.nx).rev().map(|i| dims.index(i, j, k)).collect()
                    } else {
                        (0..dims.nz).map(|kk| dims.index(k % dims.nx, j, kk)).collect()
                    };
                    let (mut prev_full, mut expect) = (0.0f64, 0.0f64);
                    for &c in &line {
                        let seg = full[ch][c] as f64 - prev_full;
                        expect = w as f64 * expect + seg;
                        prev_full = full[ch][c] as f64;
                        let got = win[ch][c] as f64;
                        assert!(
                            (got - expect).abs() <= 2e-4 * (1.0 + full[ch][c] as f64),
                            "reach {reach} axis {ch}: {got} vs {expect}"
                        );
                        assert!(got <= full[ch][c] as f64 * (1.0 + 1e-5) + 1e-6);
                    }
                }
            }
        }
    }
    // Infinite reach is the full depth exactly.
    escape::axis_depths_within(&scene, f32::INFINITY, &mut win).unwrap();
    assert!(win == full);
}
