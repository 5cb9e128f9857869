//! Frames out of nimbus: the linear HDR framebuffer ([`nimbus_core::Image`]) to EXR unchanged,
//! to PNG through exposure, a documented tone curve and the exact sRGB encoding; frame-sequence
//! names; tiny-skia overlays (text, gizmos, bounding box, top view); image metrics for
//! benchmarks and golden tests; and the Pareto plot of `nimbus bench pareto`.
//!
//! Every file is written atomically ([`nimbus_core::fsio::write_atomic`]): encoded in memory,
//! written to a temporary name beside the target and renamed, so an interrupted render never
//! leaves a half-written frame under its final name.

// `!(x > 0.0)` is the deliberate NaN-catching form used for non-finite pixel values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod bench;
pub mod exr_io;
pub mod font;
pub mod frame_io;
pub mod frames;
pub mod golden;
pub mod metrics;
pub mod overlay;
pub mod plot;
pub mod png_io;
pub mod rgba8;
pub mod tonemap;

pub use bench::run_bench;
pub use exr_io::{encode_exr, read_exr, read_exr_info, write_exr, ExrCompression, ExrInfo, ExrOptions};
pub use frame_io::{write_frame, Format, FrameOptions};
pub use frames::FramePattern;
pub use golden::{check_golden, check_golden_with, GoldenReport, GoldenTolerance};
pub use metrics::{
    bias, block_means, block_rel_error, compare, diff_image, rel_rmse, ssim, BlockMeans, Mask, Metrics,
    SsimWindow,
};
pub use overlay::{draw_overlays, OverlayInfo, OverlaySpec};
pub use plot::{pareto_front, plot_pareto, plot_pareto_with, PlotOptions, Series};
pub use png_io::{encode_png, encode_rgba8_png, read_png, write_png, write_rgba8_png};
pub use rgba8::RgbaImage8;
pub use tonemap::{srgb_encode, srgb_oetf, tonemap, Curve, Exposure, ToneMap};

use nimbus_core::{Error, Image, Result};

/// Refuse images that cannot be encoded: zero-sized, or whose pixel buffer does not match the size.
pub(crate) fn check_image(img: &Image, what: &str) -> Result<()> {
    if img.width == 0 || img.height == 0 {
        return Err(Error::new(format!("cannot {what} an empty {}x{} image", img.width, img.height))
            .with_help("give the camera a width and height of at least 1 pixel"));
    }
    let n = img.width as usize * img.height as usize;
    if img.data.len() != n {
        return Err(Error::new(format!(
            "cannot {what}: the {}x{} image holds {} pixels instead of {n}",
            img.width,
            img.height,
            img.data.len()
        ))
        .with_help("this is a bug in the renderer that produced the image; please report it"));
    }
    Ok(())
}

/// The Mitsuba reference folder of `shared/` (beside the repository, or at /work/shared), if any.
#[cfg(test)]
pub(crate) fn mitsuba_dir() -> Option<std::path::PathBuf> {
    let beside =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/reference/mitsuba-check");
    [beside, std::path::PathBuf::from("/work/shared/reference/mitsuba-check")]
        .into_iter()
        .find(|p| p.join("full.exr").exists())
}
