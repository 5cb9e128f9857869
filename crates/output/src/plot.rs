//! The run-time-against-error plot of `nimbus bench pareto`, drawn with tiny-skia: log-scaled ms
//! per frame across, error up, one colour per series, point labels, and the Pareto front (the
//! configurations no other one beats in both time and error) joined by a staircase and ringed.

use crate::font::{draw_text, text_size};
use crate::{write_rgba8_png, RgbaImage8};
use nimbus_core::{Error, Result};
use std::path::Path;
use tiny_skia::{FillRule, Paint, PathBuilder, Pixmap, Rect, Stroke, StrokeDash, Transform};

/// One curve of the plot: a renderer/light-model family, say.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    /// (milliseconds per frame, error, label).
    pub points: Vec<(f64, f64, String)>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PlotOptions {
    pub width: u32,
    pub height: u32,
    pub title: String,
    pub x_label: String,
    pub y_label: String,
}

impl Default for PlotOptions {
    fn default() -> Self {
        PlotOptions {
            width: 960,
            height: 600,
            title: "run time against error".into(),
            x_label: "ms per frame (log scale)".into(),
            y_label: "error".into(),
        }
    }
}

/// Indices of the Pareto-optimal points (minimising both coordinates), sorted by the first
/// coordinate. Of identical points only the first is kept.
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<usize> {
    let mut idx: Vec<usize> =
        (0..points.len()).filter(|&i| points[i].0.is_finite() && points[i].1.is_finite()).collect();
    idx.sort_by(|&a, &b| {
        points[a].0.total_cmp(&points[b].0).then(points[a].1.total_cmp(&points[b].1)).then(a.cmp(&b))
    });
    let mut best = f64::INFINITY;
    let mut front = Vec::new();
    for i in idx {
        if points[i].1 < best {
            best = points[i].1;
            front.push(i);
        }
    }
    front
}

const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
];

fn paint(rgb: [u8; 3]) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(rgb[0], rgb[1], rgb[2], 255);
    p.anti_alias = true;
    p
}

fn seg(pm: &mut Pixmap, a: (f32, f32), b: (f32, f32), rgb: [u8; 3], width: f32) {
    let mut pb = PathBuilder::new();
    pb.move_to(a.0, a.1);
    pb.line_to(b.0, b.1);
    if let Some(p) = pb.finish() {
        pm.stroke_path(&p, &paint(rgb), &Stroke { width, ..Stroke::default() }, Transform::identity(), None);
    }
}

fn text(pm: &mut Pixmap, x: f32, y: f32, s: &str, rgb: [u8; 3]) {
    draw_text(&mut pm.as_mut(), x.round() as i32, y.round() as i32, s, 1, rgb);
}

/// A "nice" tick step (1, 2 or 5 × 10^k) giving about `n` ticks over `span`.
fn nice_step(span: f64, n: f64) -> f64 {
    let raw = span / n;
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    mag * if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    }
}

fn fmt_tick(v: f64, step: f64) -> String {
    let dec = if step >= 1.0 { 0 } else { (-step.log10().floor()) as usize };
    format!("{v:.dec$}")
}

fn fmt_decade(k: i32) -> String {
    if k >= 0 {
        format!("{}", 10f64.powi(k))
    } else {
        format!("{:.*}", (-k) as usize, 10f64.powi(k))
    }
}

/// Render the plot to an 8-bit image.
pub fn render_pareto(opts: &PlotOptions, series: &[Series], front: bool) -> Result<RgbaImage8> {
    let (w, h) = (opts.width, opts.height);
    if !(200..=8192).contains(&w) || !(150..=8192).contains(&h) {
        return Err(Error::new(format!("plot size {w}x{h} is outside 200x150 .. 8192x8192")));
    }
    let all: Vec<(usize, &(f64, f64, String))> =
        series.iter().enumerate().flat_map(|(s, se)| se.points.iter().map(move |p| (s, p))).collect();
    if all.is_empty() {
        return Err(Error::new("nothing to plot: no series has any point")
            .with_help("run at least one configuration before plotting"));
    }
    for (s, p) in &all {
        if !(p.0.is_finite() && p.0 > 0.0 && p.1.is_finite()) {
            return Err(Error::new(format!(
                "cannot plot point '{}' of series '{}': time {} ms and error {} must be finite, the time positive",
                p.2, series[*s].name, p.0, p.1
            )));
        }
    }
    let mut pm = Pixmap::new(w, h).ok_or_else(|| Error::new("cannot allocate the plot image"))?;
    pm.fill(tiny_skia::Color::WHITE);
    let (l, r, t, b) = (78.0f32, 24.0f32, 40.0f32, 56.0f32);
    let (pw, ph) = (w as f32 - l - r, h as f32 - t - b);

    // Axes ranges: whole decades across, a nice linear range up.
    let lx: Vec<f64> = all.iter().map(|(_, p)| p.0.log10()).collect();
    let (mut x0, mut x1) = (
        lx.iter().cloned().fold(f64::MAX, f64::min).floor(),
        lx.iter().cloned().fold(f64::MIN, f64::max).ceil(),
    );
    if x1 <= x0 {
        x0 -= 1.0;
        x1 += 1.0;
    }
    let ys: Vec<f64> = all.iter().map(|(_, p)| p.1).collect();
    let ymin = ys.iter().cloned().fold(0.0, f64::min);
    let ymax = ys.iter().cloned().fold(0.0, f64::max);
    let span = if ymax - ymin > 0.0 { ymax - ymin } else { 1.0 };
    let ystep = nice_step(span * 1.1, 5.0);
    let (y0, y1) = ((ymin / ystep).floor() * ystep, ((ymax + 0.05 * span) / ystep).ceil() * ystep);
    let y1 = if y1 > y0 { y1 } else { y0 + ystep };
    let px = |ms: f64| l + ((ms.log10() - x0) / (x1 - x0)) as f32 * pw;
    let py = |e: f64| t + ph - ((e - y0) / (y1 - y0)) as f32 * ph;

    // Grid, ticks and labels.
    let grid = [225, 225, 225];
    let ink = [40, 40, 40];
    for k in x0 as i32..=x1 as i32 {
        let x = px(10f64.powi(k));
        seg(&mut pm, (x, t), (x, t + ph), grid, 1.0);
        seg(&mut pm, (x, t + ph), (x, t + ph + 6.0), ink, 1.0);
        let s = fmt_decade(k);
        text(&mut pm, x - text_size(&s, 1).0 as f32 / 2.0, t + ph + 10.0, &s, ink);
        if k < x1 as i32 {
            for m in 2..10 {
                let xm = px(m as f64 * 10f64.powi(k));
                seg(&mut pm, (xm, t + ph), (xm, t + ph + 3.0), ink, 1.0);
            }
        }
    }
    let nticks = ((y1 - y0) / ystep).round() as i64;
    for i in 0..=nticks {
        let v = y0 + i as f64 * ystep;
        let y = py(v);
        seg(&mut pm, (l, y), (l + pw, y), grid, 1.0);
        seg(&mut pm, (l - 6.0, y), (l, y), ink, 1.0);
        let s = fmt_tick(v, ystep);
        text(&mut pm, l - 10.0 - text_size(&s, 1).0 as f32, y - 4.0, &s, ink);
    }
    if let Some(rect) = Rect::from_xywh(l, t, pw, ph) {
        pm.stroke_path(
            &PathBuilder::from_rect(rect),
            &paint(ink),
            &Stroke { width: 1.5, ..Stroke::default() },
            Transform::identity(),
            None,
        );
    }
    draw_text(
        &mut pm.as_mut(),
        (w as f32 / 2.0 - text_size(&opts.title, 2).0 as f32 / 2.0) as i32,
        10,
        &opts.title,
        2,
        ink,
    );
    text(
        &mut pm,
        l + pw / 2.0 - text_size(&opts.x_label, 1).0 as f32 / 2.0,
        h as f32 - 22.0,
        &opts.x_label,
        ink,
    );
    text(&mut pm, 6.0, t - 14.0, &opts.y_label, ink);

    // Pareto front over every point of every series.
    let pts: Vec<(f64, f64)> = all.iter().map(|(_, p)| (p.0, p.1)).collect();
    let front_idx = if front { pareto_front(&pts) } else { Vec::new() };
    if front_idx.len() >= 2 {
        let mut pb = PathBuilder::new();
        for (n, &i) in front_idx.iter().enumerate() {
            let (x, y) = (px(pts[i].0), py(pts[i].1));
            if n == 0 {
                pb.move_to(x, y);
            } else {
                pb.line_to(x, py(pts[front_idx[n - 1]].1));
                pb.line_to(x, y);
            }
        }
        if let Some(path) = pb.finish() {
            let stroke =
                Stroke { width: 2.0, dash: StrokeDash::new(vec![6.0, 4.0], 0.0), ..Stroke::default() };
            pm.stroke_path(&path, &paint([90, 90, 90]), &stroke, Transform::identity(), None);
        }
    }
    for &i in &front_idx {
        if let Some(c) = PathBuilder::from_circle(px(pts[i].0), py(pts[i].1), 8.0) {
            pm.stroke_path(
                &c,
                &paint([0, 0, 0]),
                &Stroke { width: 2.0, ..Stroke::default() },
                Transform::identity(),
                None,
            );
        }
    }
    // Points and labels (all labels when few points, else the front's).
    let label_all = all.len() <= 40;
    for (n, (s, p)) in all.iter().enumerate() {
        let (x, y) = (px(p.0), py(p.1));
        let col = PALETTE[s % PALETTE.len()];
        if let Some(c) = PathBuilder::from_circle(x, y, 4.5) {
            pm.fill_path(&c, &paint(col), FillRule::Winding, Transform::identity(), None);
        }
        if !p.2.is_empty() && (label_all || front_idx.contains(&n)) {
            let tw = text_size(&p.2, 1).0 as f32;
            let lx = if x + 9.0 + tw > w as f32 - 2.0 { x - 9.0 - tw } else { x + 9.0 };
            text(&mut pm, lx, y - 12.0, &p.2, [70, 70, 70]);
        }
    }
    // Legend, top right inside the axes.
    let names = series.iter().map(|s| s.name.as_str()).chain(front.then_some("Pareto front"));
    let lw = names.map(|n| text_size(n, 1).0).max().unwrap_or(0) as f32 + 34.0;
    let lh = 14.0 * series.len() as f32 + (if front { 14.0 } else { 0.0 }) + 8.0;
    let (lx0, ly0) = (l + pw - lw - 8.0, t + 8.0);
    if let Some(rect) = Rect::from_xywh(lx0, ly0, lw, lh) {
        pm.fill_rect(rect, &paint([250, 250, 250]), Transform::identity(), None);
        pm.stroke_path(
            &PathBuilder::from_rect(rect),
            &paint([180, 180, 180]),
            &Stroke::default(),
            Transform::identity(),
            None,
        );
    }
    for (i, s) in series.iter().enumerate() {
        let y = ly0 + 8.0 + 14.0 * i as f32;
        if let Some(c) = PathBuilder::from_circle(lx0 + 12.0, y + 4.0, 4.5) {
            pm.fill_path(
                &c,
                &paint(PALETTE[i % PALETTE.len()]),
                FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
        text(&mut pm, lx0 + 24.0, y, &s.name, ink);
    }
    if front {
        let y = ly0 + 8.0 + 14.0 * series.len() as f32;
        if let Some(c) = PathBuilder::from_circle(lx0 + 12.0, y + 4.0, 6.0) {
            pm.stroke_path(
                &c,
                &paint([0, 0, 0]),
                &Stroke { width: 2.0, ..Stroke::default() },
                Transform::identity(),
                None,
            );
        }
        text(&mut pm, lx0 + 24.0, y, "Pareto front", ink);
    }
    // Opaque white background: premultiplied equals straight alpha.
    RgbaImage8::from_raw(w, h, pm.take())
}

/// Plot with default options and write the PNG atomically.
pub fn plot_pareto(path: &Path, series: &[Series], front: bool) -> Result<()> {
    plot_pareto_with(path, &PlotOptions::default(), series, front)
}

/// Plot with `opts` and write the PNG atomically.
pub fn plot_pareto_with(path: &Path, opts: &PlotOptions, series: &[Series], front: bool) -> Result<()> {
    let img = render_pareto(opts, series, front).map_err(|e| e.in_file(path))?;
    write_rgba8_png(path, &img, false)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::rng::SplitMix64;

    fn front_naive(p: &[(f64, f64)]) -> Vec<usize> {
        let mut f: Vec<usize> = (0..p.len())
            .filter(|&i| {
                !(0..p.len()).any(|j| {
                    (p[j].0 <= p[i].0 && p[j].1 <= p[i].1 && (p[j].0 < p[i].0 || p[j].1 < p[i].1))
                        || (p[j] == p[i] && j < i)
                })
            })
            .collect();
        f.sort_by(|&a, &b| p[a].0.total_cmp(&p[b].0));
        f
    }

    #[test]
    fn pareto_front_matches_naive_definition() {
        let mut rng = SplitMix64::new(5);
        for n in 0..60 {
            // Coarse values so ties happen.
            let p: Vec<(f64, f64)> = (0..n)
                .map(|_| ((rng.next_u64() % 10) as f64 + 1.0, (rng.next_u64() % 8) as f64 * 0.1))
                .collect();
            assert_eq!(pareto_front(&p), front_naive(&p), "{p:?}");
        }
        assert_eq!(pareto_front(&[(1.0, 0.5), (2.0, 0.1), (3.0, 0.3)]), vec![0, 1]);
    }

    #[test]
    fn plot_draws_points_front_and_reports_bad_input() {
        let series = vec![
            Series {
                name: "raster".into(),
                points: vec![
                    (2.0, 0.12, "preview".into()),
                    (4.5, 0.06, "default".into()),
                    (11.0, 0.05, "final".into()),
                ],
            },
            Series {
                name: "march".into(),
                points: vec![(9.0, 0.04, "default".into()), (30.0, 0.07, "slow".into())],
            },
        ];
        let opts = PlotOptions::default();
        let img = render_pareto(&opts, &series, true).unwrap();
        assert_eq!((img.width, img.height), (opts.width, opts.height));
        // Something coloured with the first series' colour exists (points are drawn).
        let blue = PALETTE[0];
        assert!(img.data.chunks(4).any(|p| p[..3] == blue));
        assert!(img.data.chunks(4).any(|p| p[..3] == PALETTE[1]));
        let d = std::env::temp_dir().join(format!("nimbus-output-plot-{}", std::process::id()));
        let path = d.join("pareto.png");
        plot_pareto(&path, &series, true).unwrap();
        let back = crate::read_png(&path).unwrap();
        assert_eq!(back, RgbaImage8 { data: img.data.clone(), ..back.clone() });
        assert!(plot_pareto(&d.join("e.png"), &[], true).is_err());
        let bad = vec![Series { name: "x".into(), points: vec![(0.0, 0.1, "zero".into())] }];
        let e = plot_pareto(&d.join("b.png"), &bad, true).unwrap_err();
        assert!(e.message.contains("zero") && e.to_string().contains("b.png"), "{e}");
        let nan = vec![Series { name: "x".into(), points: vec![(1.0, f64::NAN, "n".into())] }];
        assert!(render_pareto(&opts, &nan, false).is_err());
        // A single point, or all points at one time, still plots.
        let one = vec![Series { name: "one".into(), points: vec![(3.0, 0.0, String::new())] }];
        render_pareto(&opts, &one, true).unwrap();
        std::fs::remove_dir_all(&d).unwrap();
    }
}
