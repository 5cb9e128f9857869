//! Measurements behind the light models' choices (run with `--ignored --nocapture`):
//! integrators against the exact optical depth on the Mitsuba check cloud and the bench scene.

use glam::Vec3;
use nimbus_core::{Catalog, Params, PluginKind, Value};
use nimbus_density::Occupancy;
use nimbus_illumination::light::{self, bench, LightModel};
use nimbus_illumination::{Medium, Sky, Sun, VolumeScene};
use std::sync::Arc;

const MITSUBA: &str = "/work/shared/reference/mitsuba-check/cloud.vol";

fn model(name: &str, kv: &[(&str, &str)]) -> Arc<dyn LightModel> {
    let mut p = Params::new();
    for (k, v) in kv {
        p.insert(k, Value::Text(v.to_string()));
    }
    Catalog::new(PluginKind::LightModel, light::light_entries()).create(name, &p).unwrap()
}

pub fn mitsuba_scene() -> Option<VolumeScene> {
    let g = nimbus_density::volume::read_vol(std::path::Path::new(MITSUBA)).ok()?;
    let occupancy = Arc::new(Occupancy::build(&g, 4));
    Some(VolumeScene {
        density: Arc::new(g),
        occupancy,
        medium: Medium::new(18.0, 0.98).unwrap(),
        phase: Arc::new(bench::BenchHg(0.5)),
        sun: Sun::new(Vec3::new(-0.4, 0.5, 0.77), 2.5).unwrap(),
        sky: Sky::new(0.08).unwrap(),
    })
}

fn compare(label: &str, scene: &VolumeScene) {
    let exact = model("single", &[("sky", "none")]).compute(scene).unwrap();
    let mut cells = Vec::new();
    light::for_each_occupied(scene, |i| {
        if scene.density.data[i] > 0.0 {
            cells.push(i)
        }
    });
    for integrator in ["sweep", "lattice"] {
        let v = model("single", &[("sky", "none"), ("integrator", integrator)]).compute(scene).unwrap();
        // Error weighted by density (what scatters), absolute and relative to the mean T.
        let (mut e, mut w, mut t, mut worst) = (0.0f64, 0.0f64, 0.0f64, 0.0f32);
        for &c in &cells {
            let d = scene.density.data[c] as f64;
            e += d * (v.sun[c] - exact.sun[c]).abs() as f64;
            t += d * exact.sun[c] as f64;
            w += d;
            worst = worst.max((v.sun[c] - exact.sun[c]).abs());
        }
        println!("{label}: {integrator:>8} vs exact: density-weighted mean |ΔT| {:.2e} ({:.2} % of mean T), worst {worst:.3}", e / w, 100.0 * e / t);
    }
}

#[test]
#[ignore]
fn integrators_on_real_clouds() {
    if let Some(s) = mitsuba_scene() {
        compare("mitsuba cloud 48x48x40", &s);
    }
    let s = bench::blob_scene(96, 6, 0.15, 7, Vec3::new(-0.4, 0.5, 0.77)).unwrap();
    compare("blob scene 96³", &s);
}
