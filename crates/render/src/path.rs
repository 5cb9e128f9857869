//! `path`: the illumination crate's reference path tracer as a renderer plug-in.
//!
//! It computes its own light (no light volume needed) and sees only the conventions' constant
//! ambient sky, so other backgrounds are refused rather than silently ignored. Its samples are
//! keyed by (plug-in seed, input seed, frame), so animations get fresh noise per frame and
//! images stay independent of thread count.

use crate::{RenderInput, Renderer};
use nimbus_core::rng::hash4;
use nimbus_core::{Entry, Error, Image, ParamSpec, PluginInfo, PluginKind, Result};
use nimbus_illumination::path::{PathMode, PathTracer, DEPTH_CAP, MAX_SPP};
use std::sync::Arc;

/// The path-tracer plug-in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Path {
    pub tracer: PathTracer,
}

pub(crate) fn entry() -> Entry<Arc<dyn Renderer>> {
    Entry::new(
        PluginInfo {
            kind: PluginKind::Renderer,
            name: "path".into(),
            doc: "reference volumetric path tracer (unbiased, slow; ambient sky background only)".into(),
            params: vec![
                ParamSpec::int("spp", 64, 1, MAX_SPP as i64, "samples per pixel"),
                ParamSpec::int("seed", 0, 0, i64::MAX, "sample seed (mixed with the scene seed and frame)"),
                ParamSpec::choice(
                    "mode",
                    "full",
                    &["full", "single"],
                    "full multiple scattering, or single scattering only",
                ),
                ParamSpec::int(
                    "max_depth",
                    0,
                    0,
                    DEPTH_CAP as i64,
                    "most scattering events per path (0: unlimited)",
                ),
            ],
        },
        |r| {
            let mode = if r.text("mode") == "single" { PathMode::SingleScatter } else { PathMode::Full };
            let depth = r.i64("max_depth") as u32;
            Ok(Arc::new(Path {
                tracer: PathTracer {
                    spp: r.i64("spp") as u32,
                    seed: r.i64("seed") as u64,
                    mode,
                    max_depth: (depth > 0).then_some(depth),
                },
            }) as Arc<dyn Renderer>)
        },
    )
}

impl Renderer for Path {
    fn name(&self) -> &str {
        "path"
    }

    fn render(&self, input: &RenderInput) -> Result<Image> {
        if !input.background.is_ambient() {
            return Err(Error::new("renderer 'path' renders only the constant ambient sky background")
                .with_help("drop the sky gradient and ground plane, or use the raster or march renderer"));
        }
        let tracer =
            PathTracer { seed: hash4(self.tracer.seed, input.seed, input.frame, 0x7a7d), ..self.tracer };
        let r = tracer.render(input.scene, input.camera)?;
        // Paths cut at the event cap lose their light: past a thousandth of them the image is
        // visibly dark (a thick albedo-1 medium), which must not pass as a reference.
        let s = r.stats;
        if s.truncated * 1000 > s.paths {
            return Err(Error::new(format!(
                "renderer 'path': {} of {} paths reached the cap of {DEPTH_CAP} scattering events, so the image is too dark",
                s.truncated, s.paths
            ))
            .with_help("the medium is too thick and white for the path tracer: lower sigma_t or the albedo, or render with raster or march"));
        }
        Ok(r.image)
    }
}
