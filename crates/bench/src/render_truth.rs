//! The renderers against the path tracer: `nimbus bench render`'s second table. The clouds are
//! the render benchmark's (Table 2's three kinds of blobs at 64³, 128³ and 256³), framed, lit
//! and given a medium as `bench pareto` does its scenes ([`BenchScene::with_density`]). Each
//! renderer and preset is fed by the `single` light model and compared with the path tracer in
//! single-scattering mode: both then solve the same equation (one scattering of sun and sky
//! light, shadowed, plus the attenuated background), so the error is the eye pass's and the
//! light volume's discretisation, not a light model's physics (that is `bench pareto`'s
//! question). Renders at 512² are box-filtered to the reference's 64² before comparing.

use crate::pareto::{beyond_noise, evaluate, reference_in_mode, Config, LightCache, RefSettings};
use crate::scenes::{BenchScene, Lighting};
use crate::table::{Cell, Table};
use crate::timing::TimingPlan;
use crate::BenchOptions;
use nimbus_core::{Params, Result};
use nimbus_illumination::path::PathMode;
use nimbus_registry::Registry;
use std::time::Duration;

/// The render benchmark's scene kinds, in its order.
const KINDS: [nimbus_render::bench::SceneKind; 3] = nimbus_render::bench::SceneKind::ALL;

/// Reference resolution and samples: single scattering converges fast (next-event estimation of
/// the sun at the one scattering), so 4096 spp cost about 2 s per scene and leave under 1 %
/// noise over the cloud.
pub const REFERENCE: RefSettings = RefSettings { width: 64, spp: 4096 };

/// Grid sizes of a run: quick 64³ and 128³, otherwise also 256³.
pub fn sizes(opts: &BenchOptions) -> Vec<usize> {
    if opts.quick {
        vec![64, 128]
    } else {
        vec![64, 128, 256]
    }
}

/// Every renderer except the path tracer, at every preset, with the `single` light model.
pub fn configs(reg: &Registry) -> Result<Vec<Config>> {
    let mut out = Vec::new();
    for renderer in reg.renderers.names() {
        if renderer == "path" {
            continue;
        }
        for preset in nimbus_render::PRESETS {
            out.push(Config {
                renderer: renderer.into(),
                preset: preset.into(),
                render_params: nimbus_render::preset(renderer, preset)?,
                light: Some("single".into()),
                light_params: Params::new(),
                phase: None,
                knob: String::new(),
                coarsen: 1,
            });
        }
    }
    Ok(out)
}

/// The table: per scene, each configuration's light and render time at 512² beside its error.
pub fn table(opts: &BenchOptions) -> Result<Table> {
    let reg = Registry::builtin();
    let cache = opts.out.join("ref-cache");
    let tm = nimbus_output::ToneMap::default();
    let plan = TimingPlan {
        warmup: 1,
        min_reps: 3,
        max_reps: if opts.quick { 3 } else { 7 },
        min_time: Duration::from_millis(200),
    };
    let cfgs = configs(&reg)?;
    let mut t = Table::with_columns(
        "render_vs_path",
        "Renderers against the path tracer (single scattering), 512x512 box-filtered to 64x64",
        &[
            "scene",
            "grid",
            "ref noise %",
            "renderer",
            "preset",
            "light ms",
            "render ms",
            "rel RMSE %",
            "beyond noise %",
            "bias %",
        ],
    );
    for n in sizes(opts) {
        for kind in KINDS {
            let density = nimbus_render::bench::blob_density(kind, n, 7)?;
            let name = format!("{}-{n}", kind.name().replace(' ', "-"));
            let scene = BenchScene::with_density(name.clone(), density, 25.0, Lighting::TopLeft, 512);
            let vs = scene.volume_scene(&reg.phases)?;
            let reference = reference_in_mode(&scene, &vs, REFERENCE, &cache, PathMode::SingleScatter)?;
            let mask = nimbus_output::Mask::from_alpha(&reference.image, 0.02);
            let noise = reference.rel_noise(&mask.on);
            println!(
                "{name}: single-scattering reference {}x{} at {} spp ({}; noise {:.2} %)",
                REFERENCE.width,
                REFERENCE.width,
                reference.spp,
                if reference.cached { "cached".to_string() } else { format!("{:.1} s", reference.seconds) },
                noise * 100.0
            );
            let mut lights = LightCache::new();
            for cfg in &cfgs {
                let o = evaluate(&reg, cfg, &scene, &vs, &reference, plan, &tm, &mut lights)?;
                t.push(vec![
                    Cell::text(kind.name()),
                    Cell::text(format!("{n}³")),
                    Cell::Num(noise * 100.0, 2),
                    Cell::text(&cfg.renderer),
                    Cell::text(&cfg.preset),
                    Cell::Num(o.light_ms, 1),
                    Cell::Num(o.render_ms, 2),
                    Cell::Num(o.rel_rmse * 100.0, 2),
                    Cell::Num(beyond_noise(o.rel_rmse, noise) * 100.0, 2),
                    Cell::Num(o.bias * 100.0, 2),
                ]);
            }
        }
    }
    t.note(format!(
        "reference: the path tracer in single-scattering mode at {}x{}, {} spp (cached under --out/ref-cache); renderers fed by the `single` light model, timed at 512x512 (median of {}-{} after a warm-up) and box-filtered down",
        REFERENCE.width, REFERENCE.width, REFERENCE.spp, plan.min_reps, plan.max_reps
    ));
    t.note("scenes: the render benchmark's blob clouds (sigma_t 25, albedo 0.98, HG g = 0.5), sun from the top left; beyond noise = sqrt(RMSE^2 - noise^2)");
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configurations_cover_every_real_time_renderer_and_preset() {
        let reg = Registry::builtin();
        let c = configs(&reg).unwrap();
        let real_time = reg.renderers.names().iter().filter(|n| **n != "path").count();
        assert!(real_time >= 2);
        assert_eq!(c.len(), real_time * nimbus_render::PRESETS.len());
        assert!(c.iter().all(|c| c.renderer != "path" && c.light.as_deref() == Some("single")));
    }
}
