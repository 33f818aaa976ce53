//! Plots as PNGs (plotters): a column of panels, each named lines (and shaded bands around
//! them) over one x axis, drawn with a TrueType font found at run time (plotters' `ab_glyph`):
//! `$WINGMAN_REPORT_FONT`, else DejaVu Sans (Debian package `fonts-dejavu-core`) or one of a
//! few other system fonts. Used by `trainer report` (training curves), `trainer eval` (success
//! against beta) and `trainer compare` (curves of several runs, bands over seeds).

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Width of every plot and height of each of its panels, pixels.
pub const PLOT_WIDTH: u32 = 1000;
pub const PANEL_HEIGHT: u32 = 400;

/// Environment variable naming the font file for the plots (tried first).
pub const FONT_ENV: &str = "WINGMAN_REPORT_FONT";

/// Font files tried after `$WINGMAN_REPORT_FONT`, in order.
const FONT_PATHS: [&str; 6] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", // Debian, Ubuntu: fonts-dejavu-core
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf", // Fedora
    "/usr/share/fonts/TTF/DejaVuSans.ttf",             // Arch
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",          // Alpine, older Fedora
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf", // macOS
];

/// A named series of `(x, y)` points.
pub type Line = (String, Vec<(f64, f64)>);

/// A named shaded band `(x, low, high)` in the colour of the panel's line `line`.
#[derive(Clone, Debug, PartialEq)]
pub struct Band {
    pub line: usize,
    pub name: String,
    pub points: Vec<(f64, f64, f64)>,
}

/// One stacked bar at `x` (width 0.8): `segments` from the bottom up, in the colours and
/// names of the panel's `stack_names`; `label` is printed above it.
#[derive(Clone, Debug, PartialEq)]
pub struct Stack {
    pub x: f64,
    pub label: String,
    pub segments: Vec<f64>,
}

/// One chart of a plot: named lines over one x axis.
#[derive(Debug)]
pub struct Panel {
    pub title: &'static str,
    pub x_label: &'static str,
    pub y_label: &'static str,
    pub lines: Vec<Line>,
    /// Bands drawn under the lines.
    pub bands: Vec<Band>,
    /// Log-scale y when every value is positive.
    pub log_y: bool,
    /// Fixed y range instead of the data's.
    pub y_range: Option<(f64, f64)>,
    /// Stacked bars drawn under the lines, and the names of their segments.
    pub stacks: Vec<Stack>,
    pub stack_names: Vec<String>,
}

impl Panel {
    pub fn new(title: &'static str, x: &'static str, y: &'static str, lines: Vec<Line>) -> Self {
        Self {
            title,
            x_label: x,
            y_label: y,
            lines,
            bands: Vec::new(),
            log_y: false,
            y_range: None,
            stacks: Vec::new(),
            stack_names: Vec::new(),
        }
    }

    pub fn logarithmic(self) -> Self {
        Self {
            log_y: true,
            ..self
        }
    }
}

/// Line colours (tab10 and three more), in series order.
const COLORS: [RGBColor; 13] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 0),
    RGBColor(0, 0, 128),
    RGBColor(128, 0, 0),
];

/// The range of `values`, widened by `pad` of its span (or around a single value).
fn span(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if lo > hi {
        (0.0, 1.0)
    } else if hi - lo <= 1e-9 * lo.abs().max(1e-9) {
        let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo - d, hi + d)
    } else {
        let d = (hi - lo) * pad;
        (lo - d, hi + d)
    }
}

/// Draws `p` on `area`; a log y axis plots `log10(y)` with tick labels in `y`.
fn draw_panel(area: &DrawingArea<BitMapBackend<'_>, Shift>, p: &Panel) -> anyhow::Result<()> {
    let points = || p.lines.iter().flat_map(|l| l.1.iter());
    let band_points = || p.bands.iter().flat_map(|b| b.points.iter());
    let empty = points().next().is_none() && p.stacks.is_empty();
    let log = p.log_y
        && !empty
        && points().all(|&(_, y)| y > 0.0)
        && band_points().all(|&(_, lo, _)| lo > 0.0);
    let ty = |y: f64| if log { y.log10() } else { y };
    let lines: Vec<(&str, Vec<(f64, f64)>)> = p
        .lines
        .iter()
        .map(|(name, pts)| {
            (
                name.as_str(),
                pts.iter().map(|&(x, y)| (x, ty(y))).collect(),
            )
        })
        .collect();
    let bands: Vec<(&Band, Vec<(f64, f64)>)> = p
        .bands
        .iter()
        .filter(|b| !b.points.is_empty())
        .map(|b| {
            // The outline: along the top, then back along the bottom.
            let top = b.points.iter().map(|&(x, _, hi)| (x, ty(hi)));
            let bottom = b.points.iter().rev().map(|&(x, lo, _)| (x, ty(lo)));
            (b, top.chain(bottom).collect())
        })
        .collect();
    // Bars are 0.8 wide: room for half of one on either side.
    let (x0, x1) = if p.stacks.is_empty() {
        span(points().map(|q| q.0), 0.0)
    } else {
        let (lo, hi) = span(p.stacks.iter().map(|s| s.x), 0.0);
        (lo - 0.6, hi + 0.6)
    };
    let (y0, y1) = p.y_range.unwrap_or_else(|| {
        let ys = lines.iter().flat_map(|l| l.1.iter().map(|q| q.1));
        span(
            ys.chain(bands.iter().flat_map(|b| b.1.iter().map(|q| q.1))),
            0.05,
        )
    });
    let title = match (empty, log) {
        (true, _) => format!("{} (no data)", p.title),
        (false, true) => format!("{} (log scale)", p.title),
        (false, false) => p.title.to_string(),
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    let y_text = |v: &f64| num_text(if log { 10f64.powf(*v) } else { *v });
    // Steps are whole: no more x ticks than steps (none under bars, which carry labels).
    let x_ticks = ((x1 - x0).round() as usize + 1).clamp(2, 10);
    chart
        .configure_mesh()
        .x_labels(if p.stacks.is_empty() { x_ticks } else { 0 })
        .x_desc(p.x_label)
        .y_desc(p.y_label)
        .x_label_formatter(&|v| num_text(*v))
        .y_label_formatter(&y_text)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .draw()?;
    for (band, outline) in bands {
        let fill = COLORS[band.line % COLORS.len()].mix(0.2).filled();
        chart
            .draw_series(std::iter::once(Polygon::new(outline, fill)))?
            .label(band.name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], fill));
    }
    for (k, name) in p.stack_names.iter().enumerate() {
        let fill = COLORS[k % COLORS.len()].filled();
        let rects = p.stacks.iter().filter_map(|s| {
            let bottom: f64 = s.segments.iter().take(k).sum();
            let h = *s.segments.get(k)?;
            (h > 0.0).then(|| {
                Rectangle::new([(s.x - 0.4, ty(bottom)), (s.x + 0.4, ty(bottom + h))], fill)
            })
        });
        chart
            .draw_series(rects)?
            .label(name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], fill));
    }
    for s in &p.stacks {
        let top: f64 = s.segments.iter().sum();
        chart.draw_series(std::iter::once(Text::new(
            s.label.clone(),
            (s.x - 0.4, ty(top) + 0.02 * (y1 - y0)),
            ("sans-serif", 11),
        )))?;
    }
    for (i, (name, pts)) in lines.into_iter().enumerate() {
        let style = COLORS[i % COLORS.len()].stroke_width(2);
        let dots = if pts.len() <= 40 { 3 } else { 0 };
        chart
            .draw_series(LineSeries::new(pts, style).point_size(dots))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], style));
    }
    if !p.lines.is_empty() || !p.stack_names.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    Ok(())
}

/// Writes `panels` as one column, `PLOT_WIDTH` by `PANEL_HEIGHT` each, to the PNG `path`.
pub fn write_plot(path: &Path, panels: &[Panel]) -> anyhow::Result<()> {
    register_font()?;
    let (w, h) = (PLOT_WIDTH, PANEL_HEIGHT * panels.len().max(1) as u32);
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        for (area, p) in root.split_evenly((panels.len(), 1)).iter().zip(panels) {
            draw_panel(area, p).with_context(|| format!("drawing {}", path.display()))?;
        }
        root.present()?;
    }
    renderer::image_io::write_png8(path, w as usize, h as usize, 3, &rgb)
        .with_context(|| format!("writing {}", path.display()))
}

/// Registers the plots' `sans-serif` font once: `$WINGMAN_REPORT_FONT` or the first of
/// [`FONT_PATHS`] that loads.
pub fn register_font() -> anyhow::Result<()> {
    static FONT: std::sync::OnceLock<Result<PathBuf, String>> = std::sync::OnceLock::new();
    let found = FONT.get_or_init(|| {
        let from_env = std::env::var_os(FONT_ENV).map(PathBuf::from);
        let mut tried = Vec::new();
        for path in from_env.into_iter().chain(FONT_PATHS.map(PathBuf::from)) {
            let Ok(bytes) = std::fs::read(&path) else {
                tried.push(path.display().to_string());
                continue;
            };
            // plotters keeps fonts for the life of the process.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                return Ok(path);
            }
            tried.push(format!("{} (not a usable TrueType font)", path.display()));
        }
        Err(format!(
            "no font for the plots: install the Debian package fonts-dejavu-core \
             (scripts/setup does) or set {FONT_ENV} to a .ttf file; tried {}",
            tried.join(", ")
        ))
    });
    found.as_ref().map(|_| ()).map_err(anyhow::Error::msg)
}

/// A number in at most 4 significant digits, without trailing zeros (integers whole).
pub fn num_text(x: f64) -> String {
    let a = x.abs();
    if x.fract() == 0.0 && a < 1e15 {
        format!("{x:.0}")
    } else if (1e-3..1e6).contains(&a) {
        let digits = (3 - a.log10().floor() as i32).max(0) as usize;
        let t = format!("{x:.digits$}");
        let t = if t.contains('.') {
            t.trim_end_matches('0').trim_end_matches('.')
        } else {
            &t
        };
        t.to_string()
    } else {
        format!("{x:.3e}")
    }
}
