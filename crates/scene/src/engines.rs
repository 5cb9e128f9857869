//! The calls into the light and output engines, and reading volume headers, kept in one place.

use crate::native::Plugins;
use crate::spec::SceneSpec;
use nimbus_core::{Dims, Error, Image, Result};
use nimbus_density::Occupancy;
use nimbus_illumination::{LightModel, LightVolume, VolumeScene};
use nimbus_output::{Curve, Exposure, FrameOptions, OverlayInfo, OverlaySpec, ToneMap};
use nimbus_render::LitVolume;
use std::path::Path;
use std::sync::Arc;

/// Check the scene's light model can be created (the path renderer needs none).
pub fn check_light(plugins: &Plugins, spec: &SceneSpec) -> Result<()> {
    if spec.renderer.name == "path" {
        return Ok(());
    }
    light_model(plugins, spec).map(|_| ())
}

/// The scene's light model.
pub fn light_model(plugins: &Plugins, spec: &SceneSpec) -> Result<Arc<dyn LightModel>> {
    plugins.registry.lights.create(&spec.light.name, &spec.light.params).map_err(|e| spec.light.locate(e))
}

/// An earlier light of the same model whose buffers a new one may reuse: its light volume, the
/// occupancy it was computed on, and its packed lit volume.
pub type LightBuffers<'a> = (LightVolume, &'a Occupancy, LitVolume);

/// Light a scene: the light volume and the packed lit volume the eye pass reads. With `reuse`,
/// both are computed into its buffers (no allocation or page faults per update); the result
/// equals a fresh computation.
///
/// The light volume defers its fine sky ([`LightVolume::defer_fine_sky`]): a sky computed on
/// the coarse grid stays there and the lit volume interpolates it as it packs (the same bits
/// as from fine channels); the renderers read the sky only through the lit volume. A consumer
/// of the returned light volume's `sky`/`sky_dir` channels calls
/// [`LightVolume::materialise_sky`] first.
pub fn light_scene(
    model: &dyn LightModel,
    scene: &VolumeScene,
    reuse: Option<LightBuffers>,
) -> Result<(LightVolume, LitVolume)> {
    match reuse {
        Some((mut lv, stale, mut lit)) => {
            lv.defer_fine_sky(true);
            model.compute_into(scene, &mut lv, Some(stale))?;
            lit.rebuild(scene, &lv)?;
            Ok((lv, lit))
        }
        None => {
            let d = &scene.density;
            let mut lv = LightVolume::new(d.dims, d.bbox, Vec::new(), Vec::new(), Vec::new());
            lv.defer_fine_sky(true);
            model.compute_into(scene, &mut lv, None)?;
            let lit = LitVolume::build(scene, &lv)?;
            Ok((lv, lit))
        }
    }
}

/// The overlays a scene asks for, in the output crate's terms.
pub fn overlay_spec(spec: &SceneSpec) -> OverlaySpec {
    let has = |n: &str| spec.overlays.iter().any(|o| o == n);
    OverlaySpec {
        text: ["frame", "time", "step", "timings"].iter().any(|n| has(n)),
        sun: has("sun"),
        wind: has("wind"),
        bbox: has("bbox"),
        top_view: has("path"),
        text_scale: 0,
    }
}

/// How frames are written: exposure, then the ACES fit and sRGB for PNG; EXR linear float32.
pub fn frame_options(spec: &SceneSpec) -> FrameOptions {
    FrameOptions {
        tonemap: ToneMap {
            exposure: Exposure::Multiplier(spec.output.exposure as f32),
            curve: Curve::AcesFitted,
        },
        overlays: overlay_spec(spec),
        ..FrameOptions::default()
    }
}

/// Write one frame image to `path` (format from its extension), atomically.
pub fn write_image(path: &Path, img: &Image, spec: &SceneSpec, info: Option<&OverlayInfo>) -> Result<()> {
    nimbus_output::write_frame(path, img, &frame_options(spec), info)
}

/// Grid size of a `.vol` (from its header) or `.npy` volume.
pub fn volume_dims(path: &Path) -> Result<Dims> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    if ext == "vol" {
        // The whole header and the file's length, checked as the render will read them.
        let (d, _) = nimbus_density::volume::vol_info(path)?;
        Dims::new(d.nx, d.ny, d.nz, crate::BYTES_PER_CELL).map_err(|e| e.in_file(path))
    } else {
        let a = nimbus_core::npy::read(path)?;
        if a.shape.len() != 3 {
            return Err(Error::new(format!(
                "a density .npy must be 3-D (nz, ny, nx), this one has shape {:?}",
                a.shape
            ))
            .in_file(path));
        }
        Dims::new(a.shape[2], a.shape[1], a.shape[0], crate::BYTES_PER_CELL).map_err(|e| e.in_file(path))
    }
}

/// Grid size of a saved automaton state.
pub fn state_dims(dir: &Path) -> Result<Dims> {
    Ok(nimbus_automaton::io::load(dir)?.state.dims)
}
