//! The light on a 2× coarser grid (every light model's `res`): against an independent
//! reference (the model on the density averaged naively in f64 with every brick occupied,
//! sampled by `LightVolume::sample` at the fine cell centres), the deferred (coarse) form
//! against the fine channels, reuse between passes, thread counts, the `auto` rule and errors.

mod common;

use common::clump_scene as scene;
use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Catalog, Dims, Params, PluginKind, Value};
use nimbus_density::{DensityGrid, Occupancy};
use nimbus_illumination::light::bench::blob_scene;
use nimbus_illumination::light::coarse::{LightRes, AUTO_MAX_DEPTH, AUTO_MIN_CELLS, AUTO_MIN_CELLS_CHEAP};
use nimbus_illumination::light::{self, LightModel, LightVolume};
use nimbus_illumination::VolumeScene;
use std::sync::Arc;

fn entries() -> Catalog<Arc<dyn LightModel>> {
    Catalog::new(PluginKind::LightModel, light::light_entries())
}

fn model(name: &str, kv: &[(&str, &str)]) -> Arc<dyn LightModel> {
    let p = kv.iter().fold(Params::new(), |p, (k, v)| p.with(k, Value::Text(v.to_string())));
    entries().create(name, &p).unwrap()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn scenes() -> Vec<VolumeScene> {
    vec![
        scene(71, Dims::new(33, 26, 20, 4.0).unwrap(), 4, 12.0, 0.5, false),
        scene(72, Dims::new(21, 15, 11, 4.0).unwrap(), 3, 9.0, 0.3, false),
        scene(73, Dims::new(30, 18, 14, 4.0).unwrap(), 8, 14.0, 0.6, true),
        scene(74, Dims::new(9, 2, 7, 4.0).unwrap(), 2, 8.0, 0.2, false),
        blob_scene(40, 4, 0.2, 3, Vec3::new(0.3, -0.2, 0.9)).unwrap(),
    ]
}

/// The configurations: every model, its sky on the coarse light's grid (`sky_res` 1) or on a
/// grid 2× coarser still (`sky_res` 2: held at 4× the fine cells).
fn configs() -> Vec<(&'static str, Vec<(&'static str, &'static str)>)> {
    let mut out = Vec::new();
    for name in ["single", "mfs", "octaves", "escape"] {
        for sky_res in ["1", "2"] {
            out.push((name, vec![("res", "2"), ("sky_res", sky_res)]));
        }
    }
    out.push(("mfs", vec![("res", "2"), ("sky_res", "2"), ("sky_directional", "false")]));
    out
}

fn param_value(k: &str, v: &str) -> Value {
    match v {
        "true" | "false" if k == "sky_directional" => Value::Bool(v == "true"),
        _ => Value::Text(v.into()),
    }
}

fn create(name: &str, kv: &[(&str, &str)]) -> Arc<dyn LightModel> {
    let p = kv.iter().fold(Params::new(), |p, (k, v)| p.with(k, param_value(k, v)));
    entries().create(name, &p).unwrap()
}

/// A deferring consumer gets sun and ms (and the sky) in coarse form and no fine channel;
/// materialised, and through `sun_at`, `sample_sun` and `sample_sky`, they are the fine
/// channels a pass without deferral writes, bit for bit.
#[test]
fn deferred_coarse_light_is_the_fine_light_bit_for_bit() {
    for (si, s) in scenes().iter().enumerate() {
        let d = s.density.dims;
        for (name, kv) in configs() {
            let what = format!("scene {si} ({d}), {name} {kv:?}");
            let m = create(name, &kv);
            let fine = m.compute(s).unwrap();
            assert!(fine.coarse_sun().is_none() && fine.sun.len() == d.cells(), "{what}: not deferred");
            let mut v = LightVolume::new(d, s.density.bbox, vec![], vec![], vec![]);
            v.defer_fine_sky(true);
            m.compute_into(s, &mut v, None).unwrap();
            let c = v.coarse_sun().expect("the coarse light kept");
            assert!(v.sun.is_empty() && v.ms.is_empty() && v.sky.is_empty(), "{what}: fine channels written");
            assert_eq!(c.channels(), if fine.ms.is_empty() { 1 } else { 2 }, "{what}");
            assert_eq!(v.has_ms(), !fine.ms.is_empty(), "{what}");
            assert_eq!(v.has_sky(), fine.has_sky(), "{what}");
            assert_eq!(v.has_sky_dir(), fine.has_sky_dir(), "{what}");
            for k in 0..d.nz {
                for j in 0..d.ny {
                    for i in 0..d.nx {
                        let want = fine.sun[d.index(i, j, k)];
                        assert_eq!(v.sun_at(i, j, k).to_bits(), want.to_bits(), "{what}: sun at {i},{j},{k}");
                    }
                }
            }
            let mut rng = SplitMix64::stream(si as u64, 5, 5, 5);
            let b = s.density.bbox;
            for _ in 0..200 {
                let t = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 1.1 - Vec3::splat(0.05);
                let p = b.min + t * b.size();
                let dir = Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.5, 1.0).normalize();
                assert_eq!(v.sample_sun(p).to_bits(), fine.sample_sun(p).to_bits(), "{what}: sample_sun");
                assert_eq!(
                    v.sample_sky(p, dir, 0.4).to_bits(),
                    fine.sample_sky(p, dir, 0.4).to_bits(),
                    "{what}: sample_sky"
                );
            }
            let mut mat = v.clone();
            mat.materialise().unwrap();
            assert!(mat.coarse_sun().is_none() && !mat.coarse_sky.is_active(), "{what}");
            assert_eq!(bits(&mat.sun), bits(&fine.sun), "{what}: sun");
            assert_eq!(bits(&mat.ms), bits(&fine.ms), "{what}: ms");
            assert_eq!(bits(&mat.sky), bits(&fine.sky), "{what}: sky");
            for a in 0..3 {
                assert_eq!(bits(&mat.sky_dir[a]), bits(&fine.sky_dir[a]), "{what}: sky_dir {a}");
            }
        }
    }
}

/// The scene on the 2× coarser grid built naively (f64 means of the 2×2×2 blocks, the box
/// extended to whole coarse cells) with every brick occupied.
fn naive_coarse(s: &VolumeScene) -> VolumeScene {
    let (d, g) = (s.density.dims, &s.density);
    let dc = Dims::new(d.nx.div_ceil(2), d.ny.div_ceil(2), d.nz.div_ceil(2), 4.0).unwrap();
    let mut data = vec![0.0f32; dc.cells()];
    for kc in 0..dc.nz {
        for jc in 0..dc.ny {
            for ic in 0..dc.nx {
                let (mut sum, mut n) = (0.0f64, 0);
                for k in 2 * kc..(2 * kc + 2).min(d.nz) {
                    for j in 2 * jc..(2 * jc + 2).min(d.ny) {
                        for i in 2 * ic..(2 * ic + 2).min(d.nx) {
                            sum += g.data[d.index(i, j, k)] as f64;
                            n += 1;
                        }
                    }
                }
                data[dc.index(ic, jc, kc)] = (sum / n as f64) as f32;
            }
        }
    }
    let h = g.bbox.cell_size(d);
    let size = Vec3::new((2 * dc.nx) as f32, (2 * dc.ny) as f32, (2 * dc.nz) as f32) * h;
    let grid = DensityGrid::from_data(dc, Bbox::new(g.bbox.min, g.bbox.min + size).unwrap(), data).unwrap();
    let mut occ = Occupancy::build(&grid, s.occupancy.brick);
    occ.max.iter_mut().for_each(|m| *m = m.max(f32::MIN_POSITIVE));
    VolumeScene { density: Arc::new(grid), occupancy: Arc::new(occ), ..s.clone() }
}

/// Every fine channel is the full-resolution model run on the naive coarse scene and sampled
/// trilinearly at the fine cell centres (on the fine occupied bricks; 0 elsewhere), to float
/// rounding of the coarse means.
#[test]
fn coarse_light_is_the_model_on_the_coarse_grid_interpolated() {
    for (si, s) in scenes().iter().enumerate() {
        let d = s.density.dims;
        let cs = naive_coarse(s);
        for name in ["single", "mfs", "escape"] {
            let what = format!("scene {si} ({d}), {name}");
            let got = create(name, &[("res", "2"), ("sky_res", "1")]).compute(s).unwrap();
            let reference = create(name, &[("res", "1"), ("sky_res", "1")]).compute(&cs).unwrap();
            let occ = &s.occupancy;
            let b = occ.brick;
            let h = s.density.bbox.cell_size(d);
            let (mut worst, mut scale) = (0.0f32, 0.0f32);
            for k in 0..d.nz {
                for j in 0..d.ny {
                    for i in 0..d.nx {
                        let at = d.index(i, j, k);
                        let inside = occ.max[occ.bdims.index(i / b, j / b, k / b)] > 0.0;
                        let p = s.density.bbox.min + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * h;
                        for (ch, g, r) in [
                            ("sun", &got.sun, &reference.sun),
                            ("ms", &got.ms, &reference.ms),
                            ("sky", &got.sky, &reference.sky),
                        ] {
                            assert_eq!(
                                g.len(),
                                r.len().max(usize::from(!r.is_empty()) * d.cells()),
                                "{what}: {ch}"
                            );
                            if r.is_empty() {
                                continue;
                            }
                            let want = if inside { reference.sample(r, p) } else { 0.0 };
                            worst = worst.max((g[at] - want).abs());
                            scale = scale.max(want.abs());
                        }
                    }
                }
            }
            assert!(worst <= 2e-4 * scale.max(1.0), "{what}: worst difference {worst} (scale {scale})");
        }
    }
}

/// Passes into one volume with the scene changing and the deferral switching give each pass's
/// fresh result (the kept coarse volume reused with its stale occupancy); 1–3 threads agree.
#[test]
fn coarse_light_reuse_and_threads() {
    let a = scene(81, Dims::new(33, 26, 20, 4.0).unwrap(), 4, 12.0, 0.5, false);
    let mut b = a.clone();
    let mut g = (*b.density).clone();
    for (n, v) in g.data.iter_mut().enumerate() {
        if n % 7 < 3 {
            *v = 0.0;
        }
    }
    b.occupancy = Arc::new(Occupancy::build(&g, 4));
    b.density = Arc::new(g);
    let d = a.density.dims;
    for name in ["mfs", "escape"] {
        let m = model(name, &[("res", "2"), ("sky_res", "2")]);
        let want = [m.compute(&a).unwrap(), m.compute(&b).unwrap()];
        let mut v = LightVolume::new(d, a.density.bbox, vec![], vec![], vec![]);
        let mut last: Option<Arc<Occupancy>> = None;
        for (pass, (which, defer)) in
            [(0, true), (1, true), (0, false), (1, false), (1, true), (0, true), (0, false)]
                .into_iter()
                .enumerate()
        {
            let s = if which == 0 { &a } else { &b };
            v.defer_fine_sky(defer);
            m.compute_into(s, &mut v, last.as_deref()).unwrap();
            last = Some(s.occupancy.clone());
            let mut mat = v.clone();
            mat.materialise().unwrap();
            let w = &want[which];
            let what = format!("{name}, pass {pass}, scene {which}, defer {defer}");
            assert_eq!(v.coarse_sun().is_some(), defer, "{what}");
            for (got, want, ch) in
                [(&mat.sun, &w.sun, "sun"), (&mat.ms, &w.ms, "ms"), (&mat.sky, &w.sky, "sky")]
            {
                assert_eq!(bits(got), bits(want), "{what}: {ch}");
            }
        }
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let got = pool.install(|| m.compute(&a)).unwrap();
            assert_eq!(got, want[0], "{name}: {threads} threads");
        }
    }
}

/// One volume lit in turn by models whose sky runs on the coarse light's own grid
/// (`sky_res` 2) and on the coarse light's grid (`sky_res` 1): every pass gives that model's
/// fresh result (the kept fields' taps follow the grid they stand for).
#[test]
fn coarse_light_alternating_sky_grids() {
    let s = scene(83, Dims::new(30, 22, 18, 4.0).unwrap(), 4, 12.0, 0.5, false);
    let d = s.density.dims;
    for name in ["mfs", "escape"] {
        let ms =
            [model(name, &[("res", "2"), ("sky_res", "2")]), model(name, &[("res", "2"), ("sky_res", "1")])];
        let want = [ms[0].compute(&s).unwrap(), ms[1].compute(&s).unwrap()];
        let mut v = LightVolume::new(d, s.density.bbox, vec![], vec![], vec![]);
        for (pass, (which, defer)) in
            [(0, true), (1, true), (0, true), (1, false), (0, false), (1, true)].into_iter().enumerate()
        {
            v.defer_fine_sky(defer);
            ms[which].compute_into(&s, &mut v, None).unwrap();
            let mut mat = v.clone();
            mat.materialise().unwrap();
            let w = &want[which];
            for (got, want, ch) in
                [(&mat.sun, &w.sun, "sun"), (&mat.ms, &w.ms, "ms"), (&mat.sky, &w.sky, "sky")]
            {
                assert_eq!(bits(got), bits(want), "{name}, pass {pass}, sky_res {}: {ch}", 2 - which);
            }
        }
    }
}

/// `auto`: coarse from the model's grid size on when a coarse cell is at most
/// `AUTO_MAX_DEPTH` optical depths thick; `2` always but on a grid with a one-cell axis; `1`
/// never. An unknown value is refused by name.
#[test]
fn res_auto_rule_and_errors() {
    let at = |dims: Dims, depth: f32| {
        let mut g = DensityGrid::zeros(dims, Bbox::new(Vec3::ZERO, Vec3::ONE).unwrap()).unwrap();
        let n = g.data.len();
        g.data[n / 2] = 1.0;
        let mut s = scene(3, Dims::new(8, 8, 8, 4.0).unwrap(), 4, 1.0, 0.3, true);
        let h = g.bbox.cell_size(dims).max_element();
        s.medium.sigma_t = depth / (2.0 * h);
        s.occupancy = Arc::new(Occupancy::build(&g, 4));
        s.density = Arc::new(g);
        s
    };
    let big = Dims::new(128, 128, 128, 4.0).unwrap();
    let small = Dims::new(127, 128, 128, 4.0).unwrap();
    let thin = at(Dims::new(64, 64, 1, 4.0).unwrap(), 0.1);
    assert!(LightRes::Auto.coarse_for(&at(big, AUTO_MAX_DEPTH * 0.99), AUTO_MIN_CELLS));
    assert!(!LightRes::Auto.coarse_for(&at(big, AUTO_MAX_DEPTH * 1.01), AUTO_MIN_CELLS));
    assert!(!LightRes::Auto.coarse_for(&at(small, 0.1), AUTO_MIN_CELLS));
    assert!(!LightRes::Auto.coarse_for(&at(big, 0.1), AUTO_MIN_CELLS_CHEAP));
    assert!(LightRes::Half.coarse_for(&at(small, 10.0), AUTO_MIN_CELLS));
    assert!(!LightRes::Half.coarse_for(&thin, AUTO_MIN_CELLS));
    assert!(!LightRes::Full.coarse_for(&at(big, 0.1), AUTO_MIN_CELLS));
    // A grid with a one-cell axis runs at full resolution whatever `res` says.
    let m = model("mfs", &[("res", "2")]);
    let full = model("mfs", &[("res", "1")]);
    assert_eq!(m.compute(&thin).unwrap(), full.compute(&thin).unwrap());
    for bad in ["3", "half", ""] {
        let e = entries().create("escape", &Params::new().with("res", Value::Text(bad.into())));
        let msg = format!("{}", e.expect_err("refused"));
        assert!(msg.contains("res"), "{bad}: {msg}");
    }
    let cat = entries();
    for name in ["single", "mfs", "octaves", "escape"] {
        let info = &cat.find(name).unwrap().info;
        assert!(info.params.iter().any(|p| p.name == "res"), "{name} takes res");
    }
}
