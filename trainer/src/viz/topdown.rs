//! Flights without a viewer: a top-down PNG of the arena with the assisted and the unassisted
//! flight of the same pilot (the goals, the pilot's estimates, where lights were shown), and an
//! animated GIF of a flight, the top-down view beside the two cameras.

use anyhow::Context;
use envsim::math::{UavPose, Vec2, Vec3};
use envsim::scene::Scene;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// One step of a flight as the pictures need it.
#[derive(Clone, Copy, Debug)]
pub struct Mark {
    pub pose: UavPose,
    /// The goal platform of the step's task, and the pilot's estimate of it (position, yaw).
    pub goal: Option<usize>,
    pub estimate: (Vec2, f32),
    pub red: bool,
    pub green: bool,
}

/// A flight's marks and its name in the legend.
pub struct Track<'a> {
    pub name: &'a str,
    pub color: RGBColor,
    pub marks: &'a [Mark],
}

/// The assisted flight's colour; the pilot alone's.
pub const ASSISTED: RGBColor = RGBColor(31, 119, 180);
pub const ALONE: RGBColor = RGBColor(255, 127, 14);
const GOAL: RGBColor = RGBColor(230, 120, 20);
const PLATFORM: RGBColor = RGBColor(170, 170, 170);
const ESTIMATE: RGBColor = RGBColor(60, 60, 220);
const RED_LIGHT: RGBColor = RGBColor(220, 30, 30);
const GREEN_LIGHT: RGBColor = RGBColor(30, 170, 50);

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// The arena of `scene` seen from above on `area`: platforms with their marker corner (the
/// goals of `goals` in orange), the wall ring, `tracks` as lines with a dot at every step a
/// light was shown, the estimates of the first track's pilot, and a UAV at `uav`. With
/// `legend` also axes in metres and a legend (needs the plots' font).
fn draw(
    area: &Area<'_>,
    scene: &Scene,
    goals: &[usize],
    tracks: &[Track<'_>],
    uav: Option<UavPose>,
    legend: Option<&str>,
) -> anyhow::Result<()> {
    let r = f64::from(scene.arena.wall_radius) + 0.3;
    let mut builder = ChartBuilder::on(area);
    let mut chart = if let Some(title) = legend {
        builder
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(40)
            .build_cartesian_2d(-r..r, -r..r)?
    } else {
        builder.margin(2).build_cartesian_2d(-r..r, -r..r)?
    };
    if legend.is_some() {
        chart
            .configure_mesh()
            .x_desc("x, m")
            .y_desc("y, m")
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
    }
    let p2 = |v: Vec3| (f64::from(v.x), f64::from(v.y));
    let wall = f64::from(scene.arena.wall_radius);
    chart.draw_series(std::iter::once(PathElement::new(
        (0..=64)
            .map(|k| {
                let a = f64::from(k) / 64.0 * std::f64::consts::TAU;
                (wall * a.cos(), wall * a.sin())
            })
            .collect::<Vec<_>>(),
        BLACK.mix(0.5),
    )))?;
    for (i, p) in scene.platforms.iter().enumerate() {
        let c = p.top_corners();
        let color = if goals.contains(&i) { GOAL } else { PLATFORM };
        chart.draw_series(std::iter::once(Polygon::new(
            c.iter().map(|&v| p2(v)).collect::<Vec<_>>(),
            color.filled(),
        )))?;
        // The marker corner (+x +y): a dark square inside it.
        let m = 0.15f32.min(0.4 * p.width.min(p.length));
        let square: Vec<(f64, f64)> = [(0.0, 0.0), (-m, 0.0), (-m, -m), (0.0, -m)]
            .iter()
            .map(|&(x, y)| p2(c[0] + envsim::math::rotate_z(Vec3::new(x, y, 0.0), p.yaw)))
            .collect();
        chart.draw_series(std::iter::once(Polygon::new(square, BLACK.filled())))?;
    }
    for (t, track) in tracks.iter().enumerate() {
        let line: Vec<(f64, f64)> = track.marks.iter().map(|m| p2(m.pose.position)).collect();
        let series = chart.draw_series(std::iter::once(PathElement::new(
            line,
            track.color.stroke_width(2),
        )))?;
        if legend.is_some() {
            let color = track.color;
            series
                .label(track.name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
        }
        let lights = track.marks.iter().filter(|m| m.red || m.green);
        chart.draw_series(lights.map(|m| {
            let color = if m.red { RED_LIGHT } else { GREEN_LIGHT };
            Circle::new(p2(m.pose.position), 3, color.filled())
        }))?;
        if t == 0 {
            // The pilot's estimate of each goal, where it ended up.
            let mut last: Vec<(usize, Vec2, f32)> = Vec::new();
            for m in track.marks {
                if let Some(g) = m.goal {
                    match last.iter_mut().find(|(lg, ..)| *lg == g) {
                        Some(e) => (e.1, e.2) = m.estimate,
                        None => last.push((g, m.estimate.0, m.estimate.1)),
                    }
                }
            }
            for (_, at, yaw) in last {
                let (x, y) = (f64::from(at.x), f64::from(at.y));
                let (dx, dy) = (0.3 * f64::from(yaw.cos()), 0.3 * f64::from(yaw.sin()));
                chart.draw_series(std::iter::once(Cross::new(
                    (x, y),
                    5,
                    ESTIMATE.stroke_width(2),
                )))?;
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(x, y), (x + dx, y + dy)],
                    ESTIMATE.stroke_width(2),
                )))?;
            }
        }
    }
    if let Some(p) = uav {
        let at = p2(p.position);
        let head = p2(p.position + envsim::math::rotate_z(Vec3::new(0.35, 0.0, 0.0), p.yaw));
        chart.draw_series(std::iter::once(Circle::new(at, 5, BLACK.filled())))?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![at, head],
            BLACK.stroke_width(3),
        )))?;
    }
    if legend.is_some() {
        let mut swatch = |name: &'static str, color: RGBColor| {
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
                .map(|s| {
                    s.label(name)
                        .legend(move |(x, y)| Circle::new((x + 8, y), 4, color.filled()));
                })
        };
        swatch("goal platform", GOAL)?;
        swatch("red light shown", RED_LIGHT)?;
        swatch("green light shown", GREEN_LIGHT)?;
        chart
            .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
            .label("the pilot's goal estimate")
            .legend(|(x, y)| Cross::new((x + 8, y), 5, ESTIMATE.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .label_font(("sans-serif", 13))
            .draw()?;
    }
    Ok(())
}

/// Side of the top-down PNG, pixels.
const PNG_SIDE: u32 = 720;

/// The top-down PNG of one pilot's flights: `tracks` (the assisted flight first) over `scene`.
pub fn write_png(
    path: &Path,
    scene: &Scene,
    tracks: &[Track<'_>],
    title: &str,
) -> anyhow::Result<()> {
    crate::plot::register_font()?;
    let mut goals: Vec<usize> = tracks
        .iter()
        .flat_map(|t| t.marks.iter().filter_map(|m| m.goal))
        .collect();
    goals.dedup();
    let (w, h) = (PNG_SIDE, PNG_SIDE);
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root, scene, &goals, tracks, None, Some(title))
            .with_context(|| format!("drawing {}", path.display()))?;
        root.present()?;
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(&rgb)?;
    }
    crate::fsio::write_atomic(path, &bytes)
}

/// A flight's camera images at one step: both grey images side by side, `width x height` (at
/// half the cameras' size).
#[derive(Clone, Debug)]
pub struct Thumb {
    pub width: usize,
    pub height: usize,
    pub grey: Vec<u8>,
}

/// Most frames of a GIF (the flight is subsampled evenly to at most this many).
pub const GIF_FRAMES: usize = 80;
/// Side of the GIF's top-down view, pixels.
const GIF_SIDE: u32 = 240;

/// The animated GIF of a flight: at most [`GIF_FRAMES`] frames, each the top-down view (the
/// trajectory so far, the UAV) beside the two cameras (grey at half size, left above right), played at
/// twice the flight's speed (`step_s` seconds per step).
pub fn write_gif(
    path: &Path,
    scene: &Scene,
    marks: &[Mark],
    thumbs: &[Thumb],
    step_s: f32,
) -> anyhow::Result<()> {
    anyhow::ensure!(!marks.is_empty(), "a flight without steps");
    let stride = marks.len().div_ceil(GIF_FRAMES).max(1);
    let cam = thumbs.first().map_or((0, 0), |t| (t.width / 2, t.height));
    let (w, h) = (
        GIF_SIDE as usize + cam.0,
        (GIF_SIDE as usize).max(2 * cam.1),
    );
    let mut bytes = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut bytes, w as u16, h as u16, &[])?;
        enc.set_repeat(gif::Repeat::Infinite)?;
        let delay = ((stride as f32 * step_s * 100.0 / 2.0).round() as u16).max(2);
        for i in (0..marks.len()).step_by(stride) {
            let mut rgb = vec![255u8; w * h * 3];
            {
                let root =
                    BitMapBackend::with_buffer(&mut rgb, (w as u32, h as u32)).into_drawing_area();
                let (map, _) = root.split_horizontally(GIF_SIDE);
                let track = Track {
                    name: "",
                    color: ASSISTED,
                    marks: &marks[..=i],
                };
                let goals: Vec<usize> = marks[i].goal.into_iter().collect();
                draw(&map, scene, &goals, &[track], Some(marks[i].pose), None)?;
                root.present()?;
            }
            if let Some(t) = thumbs.get(i) {
                // Left camera above the right one, beside the map.
                for side in 0..2 {
                    for y in 0..t.height {
                        for x in 0..cam.0 {
                            let g = t.grey[y * t.width + side * cam.0 + x];
                            let row = (h - 2 * cam.1) / 2 + side * cam.1 + y;
                            let at = (row * w + GIF_SIDE as usize + x) * 3;
                            rgb[at..at + 3].fill(g);
                        }
                    }
                }
            }
            let mut frame = gif::Frame::from_rgb_speed(w as u16, h as u16, &rgb, 20);
            frame.delay = delay;
            enc.write_frame(&frame)?;
        }
        enc.into_inner()?;
    }
    crate::fsio::write_atomic(path, &bytes)
}
