//! Plots as PNGs (plotters): a column of panels, each named lines (and shaded bands around
//! them, and dashed reference lines labelled at their end) over one x axis, the legend beside
//! the data, ticks at round numbers (1, 2, 5 times a power of ten; on a log axis decades, or
//! 1-2-5 within few decades), drawn with a TrueType font found at run time (plotters' `ab_glyph`):
//! `$WINGMAN_REPORT_FONT`, else DejaVu Sans (Debian package `fonts-dejavu-core`) or one of a
//! few other system fonts. Used by `trainer report` (training curves), `trainer eval` (success
//! against beta) and `trainer compare` (curves of several runs, bands over seeds).

use anyhow::Context;
use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::ops::Range;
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
    /// Reference lines (not data: a paper's figure, a target), dashed, without markers and
    /// labelled at their right end.
    pub references: Vec<Line>,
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
            references: Vec::new(),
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

    /// A panel of rates in [0, 1] shown in percent (0 to 100, a little room either side).
    pub fn percent(mut self) -> Self {
        for (_, pts) in self.lines.iter_mut().chain(self.references.iter_mut()) {
            for p in pts.iter_mut() {
                p.1 *= 100.0;
            }
        }
        for b in &mut self.bands {
            for p in &mut b.points {
                (p.1, p.2) = (100.0 * p.1, 100.0 * p.2);
            }
        }
        Self {
            y_range: Some((-2.0, 102.0)),
            ..self
        }
    }
}

/// An axis over `range` with ticks at `ticks` (both in plotted units: `log10` of the value on
/// a log axis).
#[derive(Clone, Debug)]
struct Axis {
    lo: f64,
    hi: f64,
    ticks: Vec<f64>,
}

impl Ranged for Axis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        plotters::coord::types::RangedCoordf64::from(self.lo..self.hi).map(value, limit)
    }

    fn key_points<H: KeyPointHint>(&self, _hint: H) -> Vec<f64> {
        self.ticks.clone()
    }

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }
}

/// `10^v` to four significant digits (a log axis's tick value).
fn from_log(v: f64) -> f64 {
    format!("{:.3e}", 10f64.powf(v)).parse().unwrap_or(f64::NAN)
}

/// The smallest of 1, 2, 5 times a power of ten that is at least `raw`.
fn nice_step(raw: f64) -> f64 {
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|&s| s >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * p)
}

/// Ticks at multiples of a 1-2-5 step in `[lo, hi]`, about `target` of them; `whole`: the
/// step is at least 1 (steps and epochs).
fn linear_ticks(lo: f64, hi: f64, target: usize, whole: bool) -> Vec<f64> {
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return vec![lo];
    }
    let mut step = nice_step((hi - lo) / target.max(1) as f64);
    if whole {
        step = step.max(1.0);
    }
    let (a, b) = ((lo / step).ceil() as i64, (hi / step).floor() as i64);
    (a..=b).map(|k| k as f64 * step).collect()
}

/// Ticks of a log axis over `[lo, hi]` (powers of ten): decades when the range spans three or
/// more (every second one past eight), else 1, 2 and 5 times each power of ten, else 1 to 9.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let decades: Vec<f64> = (lo.ceil() as i64..=hi.floor() as i64)
        .map(|k| k as f64)
        .collect();
    if decades.len() >= 3 {
        let every = if decades.len() > 8 { 2 } else { 1 };
        return decades.into_iter().step_by(every).collect();
    }
    for mantissas in [
        &[1.0, 2.0, 5.0][..],
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
    ] {
        let ticks: Vec<f64> = (lo.floor() as i64..=hi.ceil() as i64)
            .flat_map(|k| {
                mantissas
                    .iter()
                    .map(move |m| (m * 10f64.powi(k as i32)).log10())
            })
            .filter(|t| (lo - 1e-9..=hi + 1e-9).contains(t))
            .collect();
        if ticks.len() >= 3 {
            return ticks;
        }
    }
    linear_ticks(lo, hi, 5, false)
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
    let points = || p.lines.iter().chain(&p.references).flat_map(|l| l.1.iter());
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
        let ys = ys.chain(
            p.references
                .iter()
                .flat_map(|l| l.1.iter().map(|q| ty(q.1))),
        );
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
    let whole = points().all(|q| q.0.fract() == 0.0);
    let x_axis = Axis {
        lo: x0,
        hi: x1,
        ticks: if p.stacks.is_empty() {
            linear_ticks(x0, x1, 10, whole)
        } else {
            Vec::new()
        },
    };
    let y_axis = Axis {
        lo: y0,
        hi: y1,
        ticks: if log {
            log_ticks(y0, y1)
        } else {
            linear_ticks(y0, y1, 6, false)
        },
    };
    // The legend goes beside the data, never over it.
    let (plot_area, legend_area) = area.split_horizontally(LEGEND_X);
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(
            &title,
            ("sans-serif", if title.len() > 52 { 16 } else { 22 }),
        )
        .margin(12)
        .margin_right(28)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(x_axis, y_axis)?;
    let y_text = |v: &f64| num_text(if log { from_log(*v) } else { *v });
    chart
        .configure_mesh()
        .x_labels(usize::MAX)
        .y_labels(usize::MAX)
        .x_desc(p.x_label)
        .y_desc(p.y_label)
        .x_label_formatter(&|v| num_text(*v))
        .y_label_formatter(&y_text)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .draw()?;
    let mut legend: Vec<(Mark, String)> = Vec::new();
    for (band, outline) in bands {
        let color = COLORS[band.line % COLORS.len()];
        chart.draw_series(std::iter::once(Polygon::new(
            outline,
            color.mix(0.2).filled(),
        )))?;
        legend.push((Mark::Fill(color, 0.2), band.name.clone()));
    }
    for (k, name) in p.stack_names.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        let rects = p.stacks.iter().filter_map(|s| {
            let bottom: f64 = s.segments.iter().take(k).sum();
            let h = *s.segments.get(k)?;
            (h > 0.0).then(|| {
                Rectangle::new(
                    [(s.x - 0.4, ty(bottom)), (s.x + 0.4, ty(bottom + h))],
                    color.filled(),
                )
            })
        });
        chart.draw_series(rects)?;
        legend.push((Mark::Fill(color, 1.0), name.clone()));
    }
    for s in &p.stacks {
        let top: f64 = s.segments.iter().sum();
        chart.draw_series(std::iter::once(Text::new(
            s.label.clone(),
            (s.x - 0.4, ty(top) + 0.02 * (y1 - y0)),
            ("sans-serif", 11),
        )))?;
    }
    // Reference lines: grey-toned dashes, each named at its right end.
    let n_lines = lines.len();
    for (i, (name, pts)) in p.references.iter().enumerate() {
        let color = COLORS[(n_lines + i) % COLORS.len()];
        let pts: Vec<(f64, f64)> = pts.iter().map(|&(x, y)| (x, ty(y))).collect();
        let style = color.stroke_width(2);
        chart.draw_series(DashedLineSeries::new(pts.clone(), 8, 6, style))?;
        if let Some(&(x, y)) = pts.iter().max_by(|a, b| a.0.total_cmp(&b.0)) {
            let font = ("sans-serif", 13)
                .into_font()
                .color(&color)
                .pos(Pos::new(HPos::Right, VPos::Bottom));
            chart.draw_series(std::iter::once(Text::new(name.clone(), (x, y), font)))?;
        }
        legend.push((Mark::Dashed(color), name.clone()));
    }
    // Earlier lines are drawn wider, so that a later one on the same values leaves them seen.
    for (i, (name, pts)) in lines.into_iter().enumerate() {
        let under = (n_lines - 1 - i).min(3) as u32;
        let width = 2 + under;
        let color = COLORS[i % COLORS.len()];
        let dots = if pts.len() <= 40 { 2 + under } else { 0 };
        chart.draw_series(LineSeries::new(pts, color.stroke_width(width)).point_size(dots))?;
        legend.push((Mark::Line(color, width), name.to_string()));
    }
    draw_legend(&legend_area, &legend)?;
    Ok(())
}

/// Where the legend starts, pixels from the panel's left edge.
const LEGEND_X: u32 = 700;

/// How a legend entry is drawn.
enum Mark {
    Line(RGBColor, u32),
    Dashed(RGBColor),
    Fill(RGBColor, f64),
}

/// The legend: one entry a row, from the top of `area`.
fn draw_legend(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    entries: &[(Mark, String)],
) -> anyhow::Result<()> {
    let font = TextStyle::from(("sans-serif", 13).into_font());
    for (k, (mark, name)) in entries.iter().enumerate() {
        let y = 48 + 22 * k as i32;
        match *mark {
            Mark::Line(c, w) => {
                area.draw(&PathElement::new([(4, y), (28, y)], c.stroke_width(w)))?
            }
            Mark::Dashed(c) => {
                for x in [4, 14, 24] {
                    area.draw(&PathElement::new([(x, y), (x + 6, y)], c.stroke_width(2)))?;
                }
            }
            Mark::Fill(c, alpha) => area.draw(&Rectangle::new(
                [(4, y - 6), (28, y + 6)],
                c.mix(alpha).filled(),
            ))?,
        }
        area.draw(&Text::new(
            name.clone(),
            (34, y),
            font.clone().pos(Pos::new(HPos::Left, VPos::Center)),
        ))?;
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
        // Four significant digits, the mantissa without trailing zeros: 2e-4, 3.162e-4.
        let t = format!("{x:.3e}");
        match t.split_once('e') {
            Some((m, e)) if m.contains('.') => {
                format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
            }
            _ => t,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_numbers() {
        let text = |t: Vec<f64>, log: bool| -> Vec<String> {
            t.into_iter()
                .map(|v| num_text(if log { from_log(v) } else { v }))
                .collect()
        };
        // Log axes: decades over many, 1-2-5 over few, never 6310 or 3.162e-4.
        assert_eq!(
            text(log_ticks(-4.2, 0.1), true),
            ["1e-4", "0.001", "0.01", "0.1", "1"]
        );
        assert_eq!(
            text(log_ticks(2.5f64, 3.9f64), true),
            ["500", "1000", "2000", "5000"]
        );
        assert_eq!(
            text(log_ticks(-3.6, -3.2), true),
            ["3e-4", "4e-4", "5e-4", "6e-4"]
        );
        // Linear axes: 1-2-5 steps; steps and epochs never fractional; beta in tenths.
        assert_eq!(linear_ticks(0.0, 1.0, 10, false).len(), 11);
        assert_eq!(linear_ticks(0.0, 2.0, 10, true), [0.0, 1.0, 2.0]);
        assert_eq!(
            linear_ticks(-2.0, 102.0, 6, false),
            [0.0, 20.0, 40.0, 60.0, 80.0, 100.0]
        );
        assert_eq!(text(linear_ticks(0.0, 1440.0, 10, true), false)[1], "200");
    }
}
