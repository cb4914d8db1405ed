//! Plots of the report, each written as SVG and PNG with `plotters`: time series (leg steps,
//! angles, contact forces) and box plots (distributions of roll and roll rate per
//! configuration, like the thesis's Fig. 4.5 and 5.6).

use crate::metrics::BoxStats;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Fonts tried for the plots' text (the PNG backend needs a real font file).
const FONT_CANDIDATES: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Registers a system font as `sans-serif` once (env `CHIRON_PLOT_FONT` first); the error
/// lists the files tried.
pub fn ensure_font() -> Result<(), String> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let mut tried: Vec<String> = Vec::new();
        let env = std::env::var("CHIRON_PLOT_FONT").ok();
        for p in env.iter().map(String::as_str).chain(FONT_CANDIDATES) {
            if let Ok(bytes) = std::fs::read(p) {
                let leaked: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, leaked).is_ok() {
                    return Ok(());
                }
            }
            tried.push(p.to_string());
        }
        Err(format!(
            "no usable TrueType font for the plots (set CHIRON_PLOT_FONT); tried {}",
            tried.join(", ")
        ))
    })
    .clone()
}

/// One named series of (x, y) points.
pub type Series = (String, Vec<(f64, f64)>);

fn bounds(series: &[Series]) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, pts) in series {
        for &(a, b) in pts {
            if a.is_finite() && b.is_finite() {
                x = (x.0.min(a), x.1.max(a));
                y = (y.0.min(b), y.1.max(b));
            }
        }
    }
    let fix = |r: (f64, f64)| {
        if !r.0.is_finite() {
            (0.0, 1.0)
        } else if r.1 - r.0 < 1e-9 {
            (r.0 - 0.5, r.1 + 0.5)
        } else {
            let pad = 0.05 * (r.1 - r.0);
            (r.0 - pad, r.1 + pad)
        }
    };
    (fix(x), fix(y))
}

/// A figure that can be drawn on any `plotters` backend (the SVG and the PNG one).
trait Figure {
    /// Draws the whole figure on `root` and presents it.
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String>;
}

/// The frame every plot shares: white background, title, margins and label areas, axes over
/// `x` and `y`.
fn chart_on<'a, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    title: &str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> Result<ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>, String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("{e:?}");
    root.fill(&WHITE).map_err(e)?;
    ChartBuilder::on(root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x, y)
        .map_err(e)
}

/// A line plot: one line per named series.
struct Lines<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    series: &'a [Series],
}

impl Figure for Lines<'_> {
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        let e = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("{e:?}");
        let ((x0, x1), (y0, y1)) = bounds(self.series);
        let mut chart = chart_on(&root, self.title, x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(self.x_label)
            .y_desc(self.y_label)
            .draw()
            .map_err(e)?;
        for (i, (name, pts)) in self.series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    pts.iter()
                        .copied()
                        .filter(|(a, b)| a.is_finite() && b.is_finite()),
                    color.stroke_width(2),
                ))
                .map_err(e)?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
        root.present().map_err(e)
    }
}

/// A box plot: one box per named distribution, optionally with the values it was made of
/// (`points[i]` for box `i`; empty: no points).
struct Boxes<'a> {
    title: &'a str,
    y_label: &'a str,
    boxes: &'a [(String, BoxStats)],
    points: &'a [Vec<f64>],
}

impl Figure for Boxes<'_> {
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        let e = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("{e:?}");
        let boxes = self.boxes;
        let lo = boxes.iter().map(|b| b.1.min).fold(f64::INFINITY, f64::min);
        let hi = boxes
            .iter()
            .map(|b| b.1.max)
            .fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo.is_finite() && hi - lo > 1e-12 {
            (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        } else {
            (-1.0, 1.0)
        };
        let n = boxes.len().max(1);
        let names: Vec<String> = boxes.iter().map(|b| b.0.clone()).collect();
        let mut chart = chart_on(&root, self.title, -0.5f64..(n as f64 - 0.5), lo..hi)?;
        let fmt = move |x: &f64| {
            let k = x.round();
            if (x - k).abs() < 1e-6 && k >= 0.0 {
                names.get(k as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        };
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n + 1)
            .x_label_formatter(&fmt)
            .y_desc(self.y_label)
            .draw()
            .map_err(e)?;
        for (i, (_, b)) in boxes.iter().enumerate() {
            let x = i as f64;
            let color = Palette99::pick(i).to_rgba();
            let w = 0.3;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - w, b.q1), (x + w, b.q3)],
                    color.mix(0.3).filled(),
                )))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - w, b.q1), (x + w, b.q3)],
                    color.stroke_width(2),
                )))
                .map_err(e)?;
            let seg =
                |a: (f64, f64), c: (f64, f64)| PathElement::new(vec![a, c], BLACK.stroke_width(2));
            chart
                .draw_series([
                    seg((x - w, b.median), (x + w, b.median)),
                    seg((x, b.q3), (x, b.whisker_hi)),
                    seg((x, b.q1), (x, b.whisker_lo)),
                    seg((x - w / 2.0, b.whisker_hi), (x + w / 2.0, b.whisker_hi)),
                    seg((x - w / 2.0, b.whisker_lo), (x + w / 2.0, b.whisker_lo)),
                ])
                .map_err(e)?;
            // Outliers beyond the whiskers: only the extremes are kept (min and max).
            let outl: Vec<(f64, f64)> = [b.min, b.max]
                .into_iter()
                .filter(|v| *v < b.whisker_lo || *v > b.whisker_hi)
                .map(|v| (x, v))
                .collect();
            chart
                .draw_series(outl.into_iter().map(|p| Circle::new(p, 3, BLACK.filled())))
                .map_err(e)?;
            // One point per seed, spread across the box so equal values stay visible.
            if let Some(pts) = self.points.get(i) {
                let k = pts.len().max(1) as f64;
                chart
                    .draw_series(pts.iter().enumerate().filter(|(_, v)| v.is_finite()).map(
                        |(j, v)| {
                            let dx = (j as f64 + 0.5) / k * 1.6 * w - 0.8 * w;
                            Circle::new((x + dx, *v), 3, BLACK.mix(0.8).filled())
                        },
                    ))
                    .map_err(e)?;
            }
        }
        root.present().map_err(e)
    }
}

const SIZE: (u32, u32) = (960, 540);

/// Writes `figure` as `<stem>.svg` and `<stem>.png`; returns the two paths.
fn write_svg_png(stem: &Path, figure: &impl Figure) -> Result<Vec<PathBuf>, String> {
    ensure_font()?;
    let svg = stem.with_extension("svg");
    let png = stem.with_extension("png");
    figure
        .draw_on(SVGBackend::new(&svg, SIZE).into_drawing_area())
        .map_err(|e| format!("{}: {e}", svg.display()))?;
    figure
        .draw_on(BitMapBackend::new(&png, SIZE).into_drawing_area())
        .map_err(|e| format!("{}: {e}", png.display()))?;
    Ok(vec![svg, png])
}

/// Writes a line plot as `<stem>.svg` and `<stem>.png`; returns the two paths.
pub fn line_plot(
    stem: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<Vec<PathBuf>, String> {
    let figure = Lines {
        title,
        x_label,
        y_label,
        series,
    };
    write_svg_png(stem, &figure)
}

/// Writes a box plot (one box per named distribution) as `<stem>.svg` and `<stem>.png`.
pub fn box_plot(
    stem: &Path,
    title: &str,
    y_label: &str,
    boxes: &[(String, BoxStats)],
) -> Result<Vec<PathBuf>, String> {
    let figure = Boxes {
        title,
        y_label,
        boxes,
        points: &[],
    };
    write_svg_png(stem, &figure)
}

/// Writes a box plot of one metric across seeds (one box per configuration, one point per
/// seed) as `<stem>.svg` and `<stem>.png`; configurations without a finite value are left out.
pub fn seed_box_plot(
    stem: &Path,
    title: &str,
    y_label: &str,
    groups: &[(String, Vec<f64>)],
) -> Result<Vec<PathBuf>, String> {
    let mut boxes = Vec::new();
    let mut points = Vec::new();
    for (name, v) in groups {
        let finite: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        if let Some(b) = BoxStats::of(&finite) {
            boxes.push((name.clone(), b));
            points.push(finite);
        }
    }
    let figure = Boxes {
        title,
        y_label,
        boxes: &boxes,
        points: &points,
    };
    write_svg_png(stem, &figure)
}

/// Every `k`-th point so a plot has at most about `max` points.
pub fn decimate(t: &[f64], y: &[f64], max: usize) -> Vec<(f64, f64)> {
    let n = t.len().min(y.len());
    let k = n.div_ceil(max.max(1)).max(1);
    (0..n).step_by(k).map(|i| (t[i], y[i])).collect()
}
