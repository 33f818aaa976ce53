//! # renderer
//!
//! Batched offscreen rendering of the UAV's two downward RGB-D cameras with wgpu, headless:
//! a scene plus UAV poses in, camera images out. It runs on a real GPU where there is one and
//! otherwise on Mesa's software Vulkan (lavapipe) or GL (llvmpipe); no window is ever opened.
//! It knows nothing of costs, learning or files beyond PNG helpers.
//!
//! What is rendered, for each env of a batch:
//! - [`Renderer::render_cameras`]: the left and right cameras of envsim's
//!   [`CameraRig`](envsim::camera::CameraRig), with exactly its intrinsics and mounting;
//! - [`Renderer::render_combined`]: the combined view of the paper, appendix A
//!   (`W x (H + N_c)`, 210 x 140 by default), defined row by row in `envsim::camera`'s module
//!   doc: the left camera's upper half, one row from each of the `N_c` intermediate cameras, the
//!   right camera's lower half;
//! - [`ImageBatch::downsample`]: its area-resampled CM-SVAE targets (96 x 64 by default).
//!
//! Every image has three f32 channels, grey in [0, 1], planar depth in metres and the
//! safe-to-land segmentation (1 on platform top faces), plus an object-id plane (see
//! [`geometry`] for the ids), in one contiguous `[image, channel, height, width]` buffer.
//!
//! Two modes ([`Fidelity`]): low fidelity draws fixed default grey levels without lighting;
//! high fidelity draws seeded random lighting and procedural materials from a bank of 500
//! ([`appearance`]), and [`SensorNoiseConfig::apply`] is the seeded sensor-noise function
//! `G_n`. Geometry, depth, segmentation and ids are identical in both modes.
//!
//! How: every box of every view goes into one instanced draw of a cube, into one atlas texture
//! with one tile per view, each view held inside its tile by clip distances; one copy reads the
//! atlas back and the CPU unpacks it into the output layout.

pub mod appearance;
pub mod geometry;
pub mod image_io;
pub mod noise;
mod render;

pub use noise::SensorNoiseConfig;
pub use render::{AdapterSummary, RenderStats, Renderer};

use envsim::math::UavPose;
use envsim::scene::Scene;
use serde::{Deserialize, Serialize};

/// Renderer settings (config section `[renderer]`). Geometry that envsim does not define (the
/// floor's extent, the wall ring's look, the marker) lives here.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RendererConfig {
    /// Height of the wall ring, metres.
    pub wall_height_m: f32,
    /// Thickness of the wall ring, metres.
    pub wall_thickness_m: f32,
    /// Number of straight segments approximating the wall circle.
    pub wall_segments: u32,
    /// Half side of the square floor, metres (at least 1.5 x the wall radius is used).
    pub floor_half_extent_m: f32,
    /// Side of a platform's checkerboard marker, metres (at most 40 % of its shorter side).
    pub marker_size_m: f32,
    /// Squares per side of the marker's checkerboard.
    pub marker_cells: u32,
    /// Size of the high-fidelity material bank (paper: 500).
    pub materials: u32,
    /// The sensor-noise function `G_n`.
    pub noise: SensorNoiseConfig,
}

impl Default for RendererConfig {
    fn default() -> Self {
        Self {
            wall_height_m: 4.0,
            wall_thickness_m: 0.05,
            wall_segments: 32,
            floor_half_extent_m: 12.0,
            marker_size_m: 0.15,
            marker_cells: 4,
            materials: appearance::DEFAULT_MATERIALS,
            noise: SensorNoiseConfig::default(),
        }
    }
}

impl RendererConfig {
    /// Checks ranges; returns the offending field and why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if !(positive(self.wall_height_m) && positive(self.wall_thickness_m)) {
            return Err((
                "wall_height_m",
                "wall height and thickness must be positive".into(),
            ));
        }
        if !(3..=1024).contains(&self.wall_segments) {
            return Err((
                "wall_segments",
                format!("must be in 3..=1024, got {}", self.wall_segments),
            ));
        }
        if !positive(self.floor_half_extent_m) {
            return Err(("floor_half_extent_m", "must be positive".into()));
        }
        if !(positive(self.marker_size_m) || self.marker_size_m == 0.0)
            || !(1..=64).contains(&self.marker_cells)
        {
            return Err((
                "marker_size_m",
                "need marker_size_m >= 0 and 1 <= marker_cells <= 64".into(),
            ));
        }
        if !(1..=65536).contains(&self.materials) {
            return Err((
                "materials",
                format!("must be in 1..=65536, got {}", self.materials),
            ));
        }
        Ok(())
    }
}

/// Finite and greater than zero (false for NaN).
fn positive(x: f32) -> bool {
    x.is_finite() && x > 0.0
}

/// Rendering mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fidelity {
    /// Default grey levels, no lighting, markers: the cheap images of every training step and
    /// the CM-SVAE targets.
    Low,
    /// Seeded random lighting and procedural materials: the perception module's inputs.
    High,
}

/// One env of a batch: its scene, the UAV pose (env-local) and, for high fidelity, the seed of
/// the scene's random appearance (lighting and materials; ignored in low fidelity).
#[derive(Clone, Copy, Debug)]
pub struct EnvView<'a> {
    /// The env's scene, env-local coordinates.
    pub scene: &'a Scene,
    /// The UAV's pose in the same coordinates.
    pub pose: UavPose,
    /// Seed of the scene's high-fidelity lighting and materials.
    pub appearance_seed: u64,
}

/// Rendered images, contiguous and ready for tensors.
///
/// `pixels` is `[image, CHANNELS, height, width]` f32, row-major: channel [`GRAY`](Self::GRAY)
/// in [0, 1], [`DEPTH`](Self::DEPTH) planar depth along the optical axis in metres (the far
/// distance where nothing is hit, 0 for a sensor hole after `G_n`), [`SEG`](Self::SEG) 1 where
/// the pixel sees a platform's top face (safe to land) and 0 elsewhere. `ids` is `[image,
/// height, width]` object ids (see [`geometry`]). Which image is which depends on the call:
/// `env * 2 + side` (0 left, 1 right) for [`Renderer::render_cameras`], `env` for
/// [`Renderer::render_combined`].
#[derive(Clone, Debug, PartialEq)]
pub struct ImageBatch {
    /// Number of images.
    pub images: usize,
    /// Rows per image.
    pub height: usize,
    /// Columns per image.
    pub width: usize,
    /// `[image, CHANNELS, height, width]`, see the type's doc.
    pub pixels: Vec<f32>,
    /// `[image, height, width]` object ids.
    pub ids: Vec<u8>,
}

impl ImageBatch {
    /// Channels per image in `pixels`.
    pub const CHANNELS: usize = 3;
    /// Channel index of grey, [0, 1].
    pub const GRAY: usize = 0;
    /// Channel index of planar depth, metres.
    pub const DEPTH: usize = 1;
    /// Channel index of the safe-to-land segmentation, {0, 1} (a fraction after downsampling).
    pub const SEG: usize = 2;

    /// A batch of zeros.
    pub fn zeros(images: usize, height: usize, width: usize) -> Self {
        Self {
            images,
            height,
            width,
            pixels: vec![0.0; images * Self::CHANNELS * height * width],
            ids: vec![0; images * height * width],
        }
    }

    /// Sets the shape, keeping the allocation where it is large enough. Contents are
    /// unspecified afterwards (the renderer overwrites every element).
    pub fn reshape(&mut self, images: usize, height: usize, width: usize) {
        (self.images, self.height, self.width) = (images, height, width);
        self.pixels
            .resize(images * Self::CHANNELS * height * width, 0.0);
        self.ids.resize(images * height * width, 0);
    }

    /// One channel of one image, `[height, width]`.
    pub fn channel(&self, image: usize, channel: usize) -> &[f32] {
        let plane = self.height * self.width;
        let start = (image * Self::CHANNELS + channel) * plane;
        &self.pixels[start..start + plane]
    }

    /// Mutable access to one channel of one image, `[height, width]`.
    pub fn channel_mut(&mut self, image: usize, channel: usize) -> &mut [f32] {
        let plane = self.height * self.width;
        let start = (image * Self::CHANNELS + channel) * plane;
        &mut self.pixels[start..start + plane]
    }

    /// The object ids of one image, `[height, width]`.
    pub fn image_ids(&self, image: usize) -> &[u8] {
        let plane = self.height * self.width;
        &self.ids[image * plane..(image + 1) * plane]
    }

    /// Area-resamples every image to `width x height` (the CM-SVAE targets: 96 x 64 from the
    /// 210 x 140 combined view). Each output pixel averages the input pixels under its
    /// footprint, weighted by overlap, so grey and depth are box-filtered and the segmentation
    /// becomes the safe-to-land fraction in [0, 1]. Ids take the input pixel under the output
    /// pixel's centre.
    pub fn downsample(&self, width: usize, height: usize) -> ImageBatch {
        let wx = area_weights(self.width, width);
        let wy = area_weights(self.height, height);
        let mut out = ImageBatch::zeros(self.images, height, width);
        let mut tmp = vec![0.0f32; self.height * width];
        for i in 0..self.images {
            for c in 0..Self::CHANNELS {
                let src = self.channel(i, c);
                for y in 0..self.height {
                    for (x, taps) in wx.iter().enumerate() {
                        tmp[y * width + x] =
                            taps.iter().map(|&(k, w)| w * src[y * self.width + k]).sum();
                    }
                }
                let dst = out.channel_mut(i, c);
                for (y, taps) in wy.iter().enumerate() {
                    for x in 0..width {
                        dst[y * width + x] =
                            taps.iter().map(|&(k, w)| w * tmp[k * width + x]).sum();
                    }
                }
            }
            let (src, plane) = (self.image_ids(i), height * width);
            for y in 0..height {
                let sy = ((y as f32 + 0.5) * self.height as f32 / height as f32) as usize;
                for x in 0..width {
                    let sx = ((x as f32 + 0.5) * self.width as f32 / width as f32) as usize;
                    out.ids[i * plane + y * width + x] =
                        src[sy.min(self.height - 1) * self.width + sx.min(self.width - 1)];
                }
            }
        }
        out
    }
}

/// For each of `n_out` output cells over `n_in` input cells: the input cells it overlaps and
/// the overlap weights (summing to 1).
fn area_weights(n_in: usize, n_out: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|o| {
            let (lo, hi) = (o as f64 * scale, (o + 1) as f64 * scale);
            let mut taps = Vec::new();
            let mut k = lo.floor() as usize;
            while (k as f64) < hi && k < n_in {
                let overlap = (hi.min(k as f64 + 1.0) - lo.max(k as f64)).max(0.0);
                if overlap > 0.0 {
                    taps.push((k, (overlap / scale) as f32));
                }
                k += 1;
            }
            taps
        })
        .collect()
}

/// Errors of the renderer.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No adapter at all: neither a GPU nor Mesa's software drivers.
    #[error(
        "no graphics adapter found (backends tried: {backends}). Install Mesa's software Vulkan \
         and GL drivers with `scripts/setup`, or `apt-get install mesa-vulkan-drivers libvulkan1 \
         libegl1 libegl-mesa0 libgl1-mesa-dri`; `WGPU_BACKEND=vulkan|gl` forces one backend"
    )]
    NoAdapter { backends: String },
    /// The adapter lacks something the renderer needs.
    #[error("adapter {adapter} is unsuitable: {reason}")]
    Unsuitable { adapter: String, reason: String },
    #[error("requesting the device failed: {0}")]
    Device(String),
    /// A batch the renderer cannot lay out or a scene it cannot draw.
    #[error("invalid batch: {0}")]
    InvalidBatch(String),
    #[error("GPU readback failed: {0}")]
    Readback(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_weights_sum_to_one_and_cover() {
        for (n_in, n_out) in [(210, 96), (140, 64), (10, 10), (7, 3)] {
            let w = area_weights(n_in, n_out);
            assert_eq!(w.len(), n_out);
            for taps in &w {
                let s: f32 = taps.iter().map(|t| t.1).sum();
                assert!((s - 1.0).abs() < 1e-5);
            }
            let total: f32 = w.iter().flatten().map(|t| t.1).sum();
            assert!((total - n_out as f32).abs() < 1e-3);
        }
    }

    #[test]
    fn downsample_preserves_means() {
        let mut b = ImageBatch::zeros(1, 140, 210);
        for (k, v) in b.channel_mut(0, ImageBatch::DEPTH).iter_mut().enumerate() {
            *v = (k % 210) as f32 * 0.01 + (k / 210) as f32 * 0.002;
        }
        b.channel_mut(0, ImageBatch::SEG)[..210 * 70].fill(1.0);
        let d = b.downsample(96, 64);
        let mean = |s: &[f32]| s.iter().sum::<f32>() / s.len() as f32;
        let (a, c) = (
            mean(b.channel(0, ImageBatch::DEPTH)),
            mean(d.channel(0, ImageBatch::DEPTH)),
        );
        assert!((a - c).abs() < 1e-3, "{a} vs {c}");
        assert!((mean(d.channel(0, ImageBatch::SEG)) - 0.5).abs() < 1e-4);
        assert!(
            d.channel(0, ImageBatch::SEG)
                .iter()
                .all(|s| (0.0..=1.0 + 1e-6).contains(s))
        );
    }

    #[test]
    fn default_config_is_valid() {
        assert!(RendererConfig::default().validate().is_ok());
        let bad = RendererConfig {
            wall_segments: 2,
            ..RendererConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "wall_segments");
    }
}
