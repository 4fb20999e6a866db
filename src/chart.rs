//! Line charts (SVG and PNG) with an embedded font, so charts need no system font library.

use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in; registering it cannot fail unless the bytes are corrupt.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One named line of `(x, y)` points; `dashed` draws it as a reference guide.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub dashed: bool,
}

/// Drawing options beyond the axes; [`line_chart`] uses the defaults.
#[derive(Clone, Copy, Debug)]
pub struct Style {
    /// Mark the points of a solid series with dots only when it has at most this many points
    /// (long time series read better, and make smaller SVG files, as plain lines).
    pub max_marked_points: usize,
}

impl Default for Style {
    fn default() -> Style {
        Style {
            max_marked_points: usize::MAX,
        }
    }
}

/// Axes of a chart.
pub struct Axes<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub log_x: bool,
    pub log_y: bool,
}

fn range(v: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v.filter(|x| x.is_finite() && (!log || *x > 0.0)) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if log {
        (lo / 1.5, hi * 1.5)
    } else if hi - lo <= 1e-9 * hi.abs().max(lo.abs()) {
        // A constant series (e.g. the aspect ratio 1 of a rigid cell): a +-5% window.
        let pad = if hi == 0.0 { 1.0 } else { 0.05 * hi.abs() };
        (lo - pad, hi + pad)
    } else {
        let pad = 0.05 * (hi - lo);
        (lo - pad, hi + pad)
    }
}

/// Decimals that tell ticks apart on a linear axis spanning `span`: at least 3, more for
/// narrow ranges far from zero (a height that changes by 1e-4 um around 7.7 um).
fn decimals(span: f64) -> usize {
    if span > 0.0 && span.is_finite() {
        ((-(span / 10.0).log10()).ceil() + 1.0).clamp(3.0, 12.0) as usize
    } else {
        3
    }
}

/// Tick text: short scientific notation on log axes and for very small or large values.
fn tick(v: f64, log: bool, decimals: usize) -> String {
    let a = v.abs();
    if log || (a != 0.0 && !(1e-3..1e5).contains(&a)) {
        format!("{v:.0e}")
    } else {
        let s = format!("{v:.decimals$}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// Write `path` (`.svg` or `.png`, by extension) with the series as lines. The points of a
/// series are drawn in order, so a series can be a trajectory (x-z) as well as a time series.
pub fn line_chart(path: &Path, axes: &Axes, series: &[Series]) -> Result<(), String> {
    line_chart_styled(path, axes, series, &Style::default())
}

/// [`line_chart`] with drawing options.
pub fn line_chart_styled(
    path: &Path,
    axes: &Axes,
    series: &[Series],
    style: &Style,
) -> Result<(), String> {
    register_font();
    let svg = path.extension().is_some_and(|e| e == "svg");
    let size = (900, 600);
    if svg {
        draw(
            SVGBackend::new(path, size).into_drawing_area(),
            axes,
            series,
            style,
        )
    } else {
        draw(
            BitMapBackend::new(path, size).into_drawing_area(),
            axes,
            series,
            style,
        )
    }
    .map_err(|e| format!("cannot draw {}: {e}", path.display()))
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    axes: &Axes,
    series: &[Series],
    opts: &Style,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let xr = range(
        series.iter().flat_map(|s| s.points.iter().map(|p| p.0)),
        axes.log_x,
    );
    let yr = range(
        series.iter().flat_map(|s| s.points.iter().map(|p| p.1)),
        axes.log_y,
    );
    let mut b = ChartBuilder::on(&root);
    b.caption(axes.title, ("sans-serif", 24))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(80);
    let colours = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            let (dx, dy) = (decimals(xr.1 - xr.0), decimals(yr.1 - yr.0));
            let fx = |v: &f64| tick(*v, axes.log_x, dx);
            let fy = |v: &f64| tick(*v, axes.log_y, dy);
            chart
                .configure_mesh()
                .x_desc(axes.x_label)
                .y_desc(axes.y_label)
                .x_label_formatter(&fx)
                .y_label_formatter(&fy)
                .label_style(("sans-serif", 16))
                .draw()
                .map_err(e)?;
            for (k, s) in series.iter().enumerate() {
                let c = colours[k % colours.len()];
                let pts: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .cloned()
                    .filter(|p| p.0.is_finite() && p.1.is_finite())
                    .collect();
                let style = if s.dashed {
                    c.mix(0.5).stroke_width(1)
                } else {
                    c.stroke_width(2)
                };
                chart
                    .draw_series(LineSeries::new(pts.clone(), style))
                    .map_err(e)?
                    .label(s.name.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
                if !s.dashed && pts.len() <= opts.max_marked_points {
                    chart
                        .draw_series(pts.iter().map(|p| Circle::new(*p, 3, c.filled())))
                        .map_err(e)?;
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 16))
                .draw()
                .map_err(e)?;
        }};
    }
    match (axes.log_x, axes.log_y) {
        (false, false) => body!(b.build_cartesian_2d(xr.0..xr.1, yr.0..yr.1).map_err(e)?),
        (true, false) => body!(b
            .build_cartesian_2d((xr.0..xr.1).log_scale(), yr.0..yr.1)
            .map_err(e)?),
        (false, true) => body!(b
            .build_cartesian_2d(xr.0..xr.1, (yr.0..yr.1).log_scale())
            .map_err(e)?),
        (true, true) => body!(b
            .build_cartesian_2d((xr.0..xr.1).log_scale(), (yr.0..yr.1).log_scale())
            .map_err(e)?),
    }
    root.present().map_err(e)?;
    Ok(())
}
