//! Diagnostic overlays drawn with tiny-skia onto the 8-bit display image, each optional:
//!
//! - **text** (top left): frame number, scene time, automaton step, then one line per stage
//!   timing (milliseconds) and their total;
//! - **sun** and **wind** gizmos (bottom left): 3D arrows along the sun direction and the wind,
//!   anchored at a point one unit in front of the camera so they always show, and projected with
//!   the frame's own camera (so they turn with the view), beside the world axes (x red, y green,
//!   z blue);
//! - **bbox**: the grid's 12 bounding-box edges, projected, clipped at a near plane so edges
//!   passing behind a camera inside the box are drawn up to where they leave the view;
//! - **top view** (bottom right): an x–y inset (x right, y up) of the bounding box, the camera
//!   path and the current camera position and heading.

use crate::font::{draw_text, text_size, GLYPH};
use crate::RgbaImage8;
use nimbus_core::camera::CameraBasis;
use nimbus_core::{Bbox, Camera, Error, Result, Vec3};
use tiny_skia::{FillRule, Paint, PathBuilder, Pixmap, PixmapMut, Rect, Stroke, Transform};

/// Which overlays to draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OverlaySpec {
    pub text: bool,
    pub sun: bool,
    pub wind: bool,
    pub bbox: bool,
    pub top_view: bool,
    /// Integer text scale; 0 picks one from the image height (1 per 360 rows).
    pub text_scale: u32,
}

impl OverlaySpec {
    pub fn all() -> OverlaySpec {
        OverlaySpec { text: true, sun: true, wind: true, bbox: true, top_view: true, text_scale: 0 }
    }

    pub fn any(&self) -> bool {
        self.text || self.sun || self.wind || self.bbox || self.top_view
    }

    /// Parse a comma-separated list of `text`, `sun`, `wind`, `bbox`, `top`, or `all` / `none`.
    pub fn parse(s: &str) -> Result<OverlaySpec> {
        let mut o = OverlaySpec::default();
        for item in s.split(',').map(|t| t.trim().to_ascii_lowercase()).filter(|t| !t.is_empty()) {
            match item.as_str() {
                "all" => o = OverlaySpec { text_scale: o.text_scale, ..OverlaySpec::all() },
                "none" => o = OverlaySpec::default(),
                "text" | "info" => o.text = true,
                "sun" => o.sun = true,
                "wind" => o.wind = true,
                "bbox" | "box" => o.bbox = true,
                "top" | "topview" | "top-view" | "path" => o.top_view = true,
                _ => {
                    return Err(Error::new(format!("'{item}' is not an overlay"))
                        .with_help("choose from text, sun, wind, bbox, top, all, none (comma-separated)"))
                }
            }
        }
        Ok(o)
    }
}

/// What the overlays show for one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct OverlayInfo {
    pub frame: u64,
    /// Scene time in seconds.
    pub time: f64,
    /// Automaton step.
    pub step: u64,
    /// (stage name, milliseconds).
    pub timings: Vec<(String, f64)>,
    /// Unit vector toward the sun (conventions).
    pub sun_dir: Vec3,
    /// Wind velocity (world units per second), if any.
    pub wind: Option<Vec3>,
    pub bbox: Bbox,
    /// The frame's camera; its width and height are rescaled to the image's if they differ.
    pub camera: Camera,
    /// Camera positions over the whole sequence, for the top view.
    pub camera_path: Vec<Vec3>,
}

impl OverlayInfo {
    /// Info for one frame with no timings, no wind, the sun at the zenith and no camera path;
    /// set the remaining fields as known.
    pub fn new(camera: Camera, bbox: Bbox) -> OverlayInfo {
        OverlayInfo {
            frame: 0,
            time: 0.0,
            step: 0,
            timings: Vec::new(),
            sun_dir: Vec3::Z,
            wind: None,
            bbox,
            camera,
            camera_path: Vec::new(),
        }
    }
}

const SUN_RGB: [u8; 3] = [255, 200, 40];
const WIND_RGB: [u8; 3] = [80, 220, 255];
const BBOX_RGB: [u8; 3] = [255, 255, 255];

fn paint(rgb: [u8; 3], a: u8) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(rgb[0], rgb[1], rgb[2], a);
    p.anti_alias = true;
    p
}

fn stroke(width: f32) -> Stroke {
    Stroke { width, ..Stroke::default() }
}

/// Draw the overlays of `spec` onto `img` in place.
pub fn draw_overlays(img: &mut RgbaImage8, spec: &OverlaySpec, info: &OverlayInfo) -> Result<()> {
    if !spec.any() {
        return Ok(());
    }
    let (w, h) = (img.width, img.height);
    if w == 0 || h == 0 {
        return Err(Error::new(format!("cannot draw overlays on an empty {w}x{h} image")));
    }
    if img.data.len() != 4 * w as usize * h as usize {
        return Err(Error::new("the display image's pixel buffer does not match its size"));
    }
    let basis = if spec.bbox || spec.sun || spec.wind {
        Some(Camera { width: w, height: h, ..info.camera }.basis().map_err(|e| e.context("overlay camera"))?)
    } else {
        None
    };
    // Draw on a transparent layer, then composite it over the image in straight alpha, so
    // untouched pixels keep their exact values.
    let mut layer = Pixmap::new(w, h).ok_or_else(|| Error::new(format!("cannot draw on a {w}x{h} image")))?;
    let mut pix = layer.as_mut();
    let line_w = (h.min(w) as f32 / 320.0).clamp(1.0, 4.0);
    if let (true, Some(b)) = (spec.bbox, &basis) {
        draw_bbox(&mut pix, b, &info.bbox, line_w);
    }
    if let Some(b) = &basis {
        if spec.sun || spec.wind {
            draw_gizmos(&mut pix, b, spec, info, line_w);
        }
    }
    if spec.top_view {
        draw_top_view(&mut pix, info, line_w);
    }
    if spec.text {
        draw_info_text(&mut pix, spec, info);
    }
    composite_over(&mut img.data, layer.data());
    Ok(())
}

/// `layer` (premultiplied) over `dst` (straight alpha), result in straight alpha.
fn composite_over(dst: &mut [u8], layer: &[u8]) {
    for (d, l) in dst.chunks_exact_mut(4).zip(layer.chunks_exact(4)) {
        let la = l[3] as u32;
        if la == 0 {
            continue;
        }
        if la == 255 {
            d.copy_from_slice(l);
            continue;
        }
        // Premultiplied, scaled by 255²: src + dst·(1 − a_src).
        let da = d[3] as u32;
        let keep = da * (255 - la); // dst alpha weight ×255²
        let out_a = la * 255 + keep; // ×255²
        for c in 0..3 {
            let num = l[c] as u32 * 255 * 255 + d[c] as u32 * keep;
            d[c] = ((num + out_a / 2) / out_a).min(255) as u8;
        }
        d[3] = ((out_a + 127) / 255).min(255) as u8;
    }
}

/// Clip the world segment a–b to the half-space in front of the camera's near plane, project
/// it, and clip it to the image (with a margin); `None` when nothing is visible.
fn project_segment(b: &CameraBasis, a: Vec3, c: Vec3, near: f32) -> Option<[(f32, f32); 2]> {
    if !(a.is_finite() && c.is_finite()) {
        return None;
    }
    let za = (a - b.origin).dot(b.forward);
    let zc = (c - b.origin).dot(b.forward);
    if za < near && zc < near {
        return None;
    }
    let (mut p, mut q) = (a, c);
    if za < near {
        p = a + (c - a) * ((near - za) / (zc - za));
    } else if zc < near {
        q = a + (c - a) * ((near - za) / (zc - za));
    }
    let (x0, y0, _) = b.project(p)?;
    let (x1, y1, _) = b.project(q)?;
    let m = 16.0;
    clip_2d([(x0, y0), (x1, y1)], -m, -m, b.width as f32 + m, b.height as f32 + m)
}

/// Liang–Barsky clip of a 2D segment to a rectangle.
fn clip_2d(s: [(f32, f32); 2], xmin: f32, ymin: f32, xmax: f32, ymax: f32) -> Option<[(f32, f32); 2]> {
    let [(x0, y0), (x1, y1)] = s;
    let (dx, dy) = (x1 - x0, y1 - y0);
    let (mut t0, mut t1) = (0f32, 1f32);
    for (p, q) in [(-dx, x0 - xmin), (dx, xmax - x0), (-dy, y0 - ymin), (dy, ymax - y0)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    if !(t0 <= t1) {
        return None;
    }
    Some([(x0 + t0 * dx, y0 + t0 * dy), (x0 + t1 * dx, y0 + t1 * dy)])
}

fn line(pix: &mut PixmapMut, s: [(f32, f32); 2], paint: &Paint, width: f32) {
    let mut pb = PathBuilder::new();
    pb.move_to(s[0].0, s[0].1);
    pb.line_to(s[1].0, s[1].1);
    if let Some(path) = pb.finish() {
        pix.stroke_path(&path, paint, &stroke(width), Transform::identity(), None);
    }
}

fn fill_rect(pix: &mut PixmapMut, x: f32, y: f32, w: f32, h: f32, paint: &Paint) {
    if let Some(r) = Rect::from_xywh(x, y, w, h) {
        pix.fill_rect(r, paint, Transform::identity(), None);
    }
}

/// The 12 edges of a box as corner pairs.
pub fn bbox_edges(bb: &Bbox) -> [(Vec3, Vec3); 12] {
    let c = |i: u32| {
        Vec3::new(
            if i & 1 == 0 { bb.min.x } else { bb.max.x },
            if i & 2 == 0 { bb.min.y } else { bb.max.y },
            if i & 4 == 0 { bb.min.z } else { bb.max.z },
        )
    };
    let mut e = [(Vec3::ZERO, Vec3::ZERO); 12];
    let mut n = 0;
    for i in 0..8u32 {
        for bit in [1u32, 2, 4] {
            if i & bit == 0 {
                e[n] = (c(i), c(i | bit));
                n += 1;
            }
        }
    }
    e
}

fn near_plane(bb: &Bbox) -> f32 {
    let diag = (bb.max - bb.min).length();
    if diag.is_finite() {
        (diag * 1e-4).max(1e-5)
    } else {
        1e-5
    }
}

fn draw_bbox(pix: &mut PixmapMut, b: &CameraBasis, bb: &Bbox, width: f32) {
    let shadow = paint([0, 0, 0], 140);
    let p = paint(BBOX_RGB, 220);
    let near = near_plane(bb);
    let segs: Vec<_> = bbox_edges(bb).iter().filter_map(|&(a, c)| project_segment(b, a, c, near)).collect();
    for s in &segs {
        line(pix, *s, &shadow, width + 1.5);
    }
    for s in &segs {
        line(pix, *s, &p, width);
    }
}

fn arrow(pix: &mut PixmapMut, s: [(f32, f32); 2], rgb: [u8; 3], width: f32) {
    let [(x0, y0), (x1, y1)] = s;
    let (dx, dy) = (x1 - x0, y1 - y0);
    let len = (dx * dx + dy * dy).sqrt();
    let p = paint(rgb, 255);
    if !(len > 1.0) {
        // Pointing straight at or away from the viewer: a dot.
        if let Some(c) = PathBuilder::from_circle(x0, y0, 2.0 * width) {
            pix.fill_path(&c, &p, FillRule::Winding, Transform::identity(), None);
        }
        return;
    }
    line(pix, s, &paint([0, 0, 0], 140), width + 1.5);
    line(pix, s, &p, width);
    let (ux, uy) = (dx / len, dy / len);
    let hl = (0.3 * len).clamp(3.0, 6.0 * width + 4.0);
    let (bx, by) = (x1 - ux * hl, y1 - uy * hl);
    let mut pb = PathBuilder::new();
    pb.move_to(x1, y1);
    pb.line_to(bx - uy * hl * 0.5, by + ux * hl * 0.5);
    pb.line_to(bx + uy * hl * 0.5, by - ux * hl * 0.5);
    pb.close();
    if let Some(tri) = pb.finish() {
        pix.fill_path(&tri, &p, FillRule::Winding, Transform::identity(), None);
    }
}

/// Anchor of the gizmos: one unit in front of the camera, projecting to the bottom-left corner
/// region, and the world length that spans `r` pixels there.
fn gizmo_frame(b: &CameraBasis, r: f32) -> (Vec3, f32, (f32, f32)) {
    let (w, h) = (b.width as f32, b.height as f32);
    let (cx, cy) = (r * 1.25 + 4.0, h - r * 1.25 - 4.0);
    let ndc_x = 2.0 * cx / w - 1.0;
    let ndc_y = 1.0 - 2.0 * cy / h;
    let anchor = b.origin + b.forward + ndc_x * b.tan_half * b.aspect * b.right + ndc_y * b.tan_half * b.up;
    let len = r * 2.0 * b.tan_half / h;
    (anchor, len, (cx, cy))
}

fn draw_gizmos(pix: &mut PixmapMut, b: &CameraBasis, spec: &OverlaySpec, info: &OverlayInfo, width: f32) {
    let r = (b.height.min(b.width) as f32 * 0.09).max(8.0);
    let (anchor, len, (cx, cy)) = gizmo_frame(b, r);
    if let Some(disc) = PathBuilder::from_circle(cx, cy, r * 1.15) {
        pix.fill_path(&disc, &paint([0, 0, 0], 90), FillRule::Winding, Transform::identity(), None);
    }
    let near = 1e-3;
    let axis_w = (width * 0.75).max(1.0);
    for (d, rgb) in [(Vec3::X, [230, 60, 60]), (Vec3::Y, [60, 200, 60]), (Vec3::Z, [80, 120, 255])] {
        if let Some(s) = project_segment(b, anchor, anchor + d * (0.45 * len), near) {
            line(pix, s, &paint(rgb, 200), axis_w);
        }
    }
    let scale = text_scale(spec, b.height);
    let label = |pix: &mut PixmapMut, s: [(f32, f32); 2], text: &str, rgb: [u8; 3]| {
        let (x, y) = s[1];
        draw_text(pix, x as i32 + 2, y as i32 - (GLYPH * scale) as i32 / 2, text, scale, rgb);
    };
    if spec.sun {
        let d = info.sun_dir.normalize_or_zero();
        if d != Vec3::ZERO {
            if let Some(s) = project_segment(b, anchor, anchor + d * len, near) {
                arrow(pix, s, SUN_RGB, width);
                label(pix, s, "sun", SUN_RGB);
            }
        }
    }
    if spec.wind {
        if let Some(wv) = info.wind.filter(|v| v.is_finite()) {
            let d = wv.normalize_or_zero();
            if d != Vec3::ZERO {
                if let Some(s) = project_segment(b, anchor, anchor + d * len, near) {
                    arrow(pix, s, WIND_RGB, width);
                    label(pix, s, &format!("wind {:.2}", wv.length()), WIND_RGB);
                }
            }
        }
    }
}

fn draw_top_view(pix: &mut PixmapMut, info: &OverlayInfo, width: f32) {
    let (w, h) = (pix.width() as f32, pix.height() as f32);
    let side = (w.min(h) * 0.28).clamp(24.0, 320.0);
    if side + 8.0 > w || side + 8.0 > h {
        return;
    }
    let (x0, y0) = (w - side - 4.0, h - side - 4.0);
    fill_rect(pix, x0, y0, side, side, &paint([0, 0, 0], 150));
    let bb = &info.bbox;
    let mut pts: Vec<(f32, f32)> = vec![(bb.min.x, bb.min.y), (bb.max.x, bb.max.y)];
    let cam = info.camera.origin;
    pts.extend(info.camera_path.iter().chain(std::iter::once(&cam)).map(|p| (p.x, p.y)));
    pts.retain(|p| p.0.is_finite() && p.1.is_finite());
    if pts.is_empty() {
        return;
    }
    let (mut lo, mut hi) = ((f32::MAX, f32::MAX), (f32::MIN, f32::MIN));
    for &(x, y) in &pts {
        lo = (lo.0.min(x), lo.1.min(y));
        hi = (hi.0.max(x), hi.1.max(y));
    }
    let extent = (hi.0 - lo.0).max(hi.1 - lo.1).max(1e-6);
    let inner = side * 0.84;
    let s = inner / extent;
    if !s.is_finite() {
        return;
    }
    let mid = ((lo.0 + hi.0) * 0.5, (lo.1 + hi.1) * 0.5);
    let (cx, cy) = (x0 + side * 0.5, y0 + side * 0.5);
    let map = |x: f32, y: f32| (cx + (x - mid.0) * s, cy - (y - mid.1) * s);
    // Bounding box.
    let (ax, ay) = map(bb.min.x, bb.min.y);
    let (bx, by) = map(bb.max.x, bb.max.y);
    if let Some(r) = Rect::from_ltrb(ax.min(bx), ay.min(by), ax.max(bx), ay.max(by)) {
        let path = PathBuilder::from_rect(r);
        pix.stroke_path(&path, &paint(BBOX_RGB, 200), &stroke(width), Transform::identity(), None);
    }
    // Path.
    let mut pb = PathBuilder::new();
    let mut n = 0;
    for p in info.camera_path.iter().filter(|p| p.x.is_finite() && p.y.is_finite()) {
        let (x, y) = map(p.x, p.y);
        if n == 0 {
            pb.move_to(x, y);
        } else {
            pb.line_to(x, y);
        }
        n += 1;
    }
    if n >= 2 {
        if let Some(path) = pb.finish() {
            pix.stroke_path(&path, &paint([120, 180, 255], 230), &stroke(width), Transform::identity(), None);
        }
    }
    // Current camera and heading.
    if cam.is_finite() {
        let (x, y) = map(cam.x, cam.y);
        let f = info.camera.target - cam;
        let f2 = (f.x, f.y);
        let fl = (f2.0 * f2.0 + f2.1 * f2.1).sqrt();
        if fl > 0.0 && fl.is_finite() {
            let k = side * 0.12 / fl;
            line(pix, [(x, y), (x + f2.0 * k, y - f2.1 * k)], &paint([255, 80, 80], 255), width);
        }
        if let Some(c) = PathBuilder::from_circle(x, y, 2.0 * width + 1.0) {
            pix.fill_path(&c, &paint([255, 80, 80], 255), FillRule::Winding, Transform::identity(), None);
        }
    }
}

fn text_scale(spec: &OverlaySpec, height: u32) -> u32 {
    if spec.text_scale > 0 {
        spec.text_scale.min(16)
    } else {
        (height / 360).clamp(1, 4)
    }
}

/// The text lines of the info overlay.
pub fn info_lines(info: &OverlayInfo) -> Vec<String> {
    let mut lines = vec![format!("frame {}  t {:.3} s  step {}", info.frame, info.time, info.step)];
    if !info.timings.is_empty() {
        let wname = info.timings.iter().map(|(n, _)| n.chars().count()).max().unwrap_or(0).max(5);
        for (name, ms) in &info.timings {
            lines.push(format!("{name:<wname$} {ms:8.2} ms"));
        }
        let total: f64 = info.timings.iter().map(|t| t.1).sum();
        lines.push(format!("{:<wname$} {total:8.2} ms", "total"));
    }
    lines
}

fn draw_info_text(pix: &mut PixmapMut, spec: &OverlaySpec, info: &OverlayInfo) {
    let scale = text_scale(spec, pix.height());
    let lines = info_lines(info);
    let lh = (GLYPH + 2) * scale;
    let tw = lines.iter().map(|l| text_size(l, scale).0).max().unwrap_or(0);
    let pad = 3 * scale;
    fill_rect(
        pix,
        0.0,
        0.0,
        (tw + 2 * pad) as f32,
        (lines.len() as u32 * lh + 2 * pad) as f32,
        &paint([0, 0, 0], 150),
    );
    for (i, l) in lines.iter().enumerate() {
        draw_text(pix, pad as i32, (pad + i as u32 * lh) as i32, l, scale, [255, 255, 255]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    const BG: [u8; 4] = [30, 40, 50, 255];

    fn info(origin: Vec3, target: Vec3) -> OverlayInfo {
        OverlayInfo {
            frame: 12,
            time: 3.25,
            step: 40,
            timings: vec![("automaton".into(), 0.44), ("render".into(), 4.1)],
            sun_dir: Vec3::new(-0.4, 0.5, 0.77),
            wind: Some(Vec3::new(2.0, 0.0, 0.0)),
            bbox: Bbox::new(Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 1.4)).unwrap(),
            camera: Camera { origin, target, up: Vec3::Z, fov: 40.0, width: 128, height: 96 },
            camera_path: (0..20).map(|i| origin + Vec3::new(0.1 * i as f32, 0.0, 0.0)).collect(),
        }
    }

    #[test]
    fn bbox_edges_land_on_projected_pixels() {
        let inf = info(Vec3::new(0.0, -6.0, 0.7), Vec3::new(0.0, 0.0, 0.7));
        let spec = OverlaySpec { bbox: true, ..Default::default() };
        let mut img = RgbaImage8::filled(128, 96, BG);
        draw_overlays(&mut img, &spec, &inf).unwrap();
        let b = Camera { width: 128, height: 96, ..inf.camera }.basis().unwrap();
        for (a, c) in bbox_edges(&inf.bbox) {
            let (x, y, _) = b.project((a + c) * 0.5).unwrap();
            let hit = img.count_different(x as u32 - 1, y as u32 - 1, x as u32 + 2, y as u32 + 2, BG);
            assert!(hit > 0, "edge {a}-{c} midpoint ({x}, {y}) not drawn");
        }
        // Far from every edge (the centre of the front face's interior) stays background.
        let (x, y, _) = b.project(Vec3::new(0.5, -1.0, 0.35)).unwrap();
        assert_eq!(img.get(x as u32, y as u32), BG);
    }

    #[test]
    fn text_and_gizmos_and_top_view_draw_in_their_corners() {
        let inf = info(Vec3::new(0.0, -6.0, 0.7), Vec3::new(0.0, 0.0, 0.7));
        let (w, h) = (256, 192);
        let run = |spec: OverlaySpec| {
            let mut img = RgbaImage8::filled(w, h, BG);
            draw_overlays(&mut img, &spec, &inf).unwrap();
            img
        };
        let t = run(OverlaySpec { text: true, ..Default::default() });
        assert!(t.count_different(0, 0, 100, 30, BG) > 50);
        assert_eq!(t.count_different(0, h / 2, w, h, BG), 0);
        let g = run(OverlaySpec { sun: true, wind: true, ..Default::default() });
        assert!(g.count_different(0, h / 2, w / 3, h, BG) > 50);
        assert_eq!(g.count_different(w / 2, 0, w, h / 2, BG), 0);
        let tv = run(OverlaySpec { top_view: true, ..Default::default() });
        assert!(tv.count_different(w * 2 / 3, h * 2 / 3, w, h, BG) > 100);
        assert_eq!(tv.count_different(0, 0, w / 2, h / 2, BG), 0);
        // Nothing asked: untouched.
        assert_eq!(run(OverlaySpec::default()), RgbaImage8::filled(w, h, BG));
        // Alpha of untouched pixels survives the premultiply round trip exactly.
        let mut img = RgbaImage8::filled(64, 64, [200, 100, 50, 77]);
        draw_overlays(&mut img, &OverlaySpec { top_view: true, ..Default::default() }, &inf).unwrap();
        assert_eq!(img.get(2, 2), [200, 100, 50, 77]);
    }

    #[test]
    fn never_panics_for_cameras_inside_behind_or_far() {
        let mut rng = SplitMix64::new(3);
        let mut r = || rng.next_f32() * 2.0 - 1.0;
        for i in 0..300 {
            let s = [0.01f32, 0.5, 1.0, 3.0, 1e4][i % 5];
            let o = Vec3::new(r(), r(), r() + 0.7) * s;
            let t = o + Vec3::new(r(), r(), r() * 0.5);
            let mut inf = info(o, t);
            if i % 7 == 0 {
                inf.camera_path.clear();
                inf.wind = None;
            }
            if i % 11 == 0 {
                inf.sun_dir = Vec3::ZERO;
                inf.camera_path.push(Vec3::NAN);
                inf.time = f64::NAN;
            }
            let (w, h) = [(1, 1), (7, 3), (64, 48), (300, 20)][i % 4];
            let mut img = RgbaImage8::filled(w, h, BG);
            match draw_overlays(&mut img, &OverlaySpec::all(), &inf) {
                Ok(()) => {}
                Err(e) => assert!(e.message.contains("camera"), "{e}"),
            }
        }
        // Camera inside the box looking along an edge still draws edges in front of it.
        let mut inf = info(Vec3::new(0.0, -0.5, 0.7), Vec3::new(0.0, 1.0, 0.7));
        inf.camera.fov = 100.0;
        let mut img = RgbaImage8::filled(128, 96, BG);
        draw_overlays(&mut img, &OverlaySpec { bbox: true, ..Default::default() }, &inf).unwrap();
        assert!(img.count_different(0, 0, 128, 96, BG) > 100);
        // An invalid camera is a clean error.
        let mut bad = info(Vec3::ZERO, Vec3::ZERO);
        bad.camera.target = bad.camera.origin;
        let e = draw_overlays(&mut RgbaImage8::filled(8, 8, BG), &OverlaySpec::all(), &bad).unwrap_err();
        assert!(e.message.contains("camera"), "{e}");
    }

    #[test]
    fn spec_parsing_and_text_lines() {
        assert_eq!(OverlaySpec::parse("all").unwrap(), OverlaySpec::all());
        let s = OverlaySpec::parse("text, bbox").unwrap();
        assert!(s.text && s.bbox && !s.sun && !s.top_view);
        assert!(!OverlaySpec::parse("").unwrap().any());
        assert!(OverlaySpec::parse("text,sparkles").is_err());
        let l = info_lines(&info(Vec3::ZERO, Vec3::Y));
        assert_eq!(l[0], "frame 12  t 3.250 s  step 40");
        assert!(l[1].starts_with("automaton") && l[1].ends_with("0.44 ms"));
        assert!(l[3].starts_with("total") && l[3].ends_with("4.54 ms"));
    }
}
