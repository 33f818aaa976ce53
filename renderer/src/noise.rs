//! The sensor-noise function `G_n` of the paper's appendix A, applied on the fly to clean
//! high-fidelity camera images (perception inputs only; targets stay clean).
//!
//! Per image: a random gain, offset and lens vignetting on the grey channel plus per-pixel
//! Gaussian noise; depth noise whose standard deviation grows with the square of the distance
//! (as for stereo and structured-light sensors); and holes (depth set to 0, "no reading"), both at
//! random pixels and, more often, at depth discontinuities where real sensors lose returns.
//! Segmentation is left untouched. The noise of image `i` is drawn from a ChaCha8 stream
//! selected by `(seed, i)`, so it is reproducible and independent of thread scheduling.

use crate::ImageBatch;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Parameters of `G_n` (config section `[renderer.noise]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorNoiseConfig {
    /// Standard deviation of per-pixel grey noise (grey values are in [0, 1]).
    pub gray_sigma: f32,
    /// Per-image grey gain drawn uniformly in `[1 - gain_jitter, 1 + gain_jitter]`.
    pub gain_jitter: f32,
    /// Per-image grey offset drawn uniformly in `[-offset_jitter, offset_jitter]`.
    pub offset_jitter: f32,
    /// Lens vignetting: grey falls by `v r^2`, `r` the distance from the image centre over the
    /// half diagonal, with `v` drawn per image uniformly in `[0, vignetting_max]`.
    pub vignetting_max: f32,
    /// Depth noise standard deviation `depth_sigma_m + depth_sigma_quad * z^2`, metres.
    pub depth_sigma_m: f32,
    /// Coefficient of `z^2` in the depth noise standard deviation, 1 / metre.
    pub depth_sigma_quad: f32,
    /// Probability that a pixel's depth is missing (set to 0).
    pub hole_prob: f32,
    /// Probability that a pixel at a depth discontinuity is missing.
    pub edge_hole_prob: f32,
    /// A jump in depth to a 4-neighbour larger than this is a discontinuity, metres.
    pub edge_threshold_m: f32,
}

impl Default for SensorNoiseConfig {
    fn default() -> Self {
        Self {
            gray_sigma: 0.02,
            gain_jitter: 0.15,
            offset_jitter: 0.05,
            vignetting_max: 0.3,
            depth_sigma_m: 0.002,
            depth_sigma_quad: 0.004,
            hole_prob: 0.01,
            edge_hole_prob: 0.4,
            edge_threshold_m: 0.05,
        }
    }
}

impl SensorNoiseConfig {
    /// Applies `G_n` in place to every image of `batch` (channels grey and depth).
    pub fn apply(&self, batch: &mut ImageBatch, seed: u64) {
        let (h, w) = (batch.height, batch.width);
        let plane = h * w;
        batch
            .pixels
            .par_chunks_mut(ImageBatch::CHANNELS * plane)
            .enumerate()
            .for_each(|(i, img)| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                rng.set_stream(i as u64);
                let (gray, rest) = img.split_at_mut(plane);
                let depth = &mut rest[..plane];
                let gain = 1.0 + self.gain_jitter * rng.random_range(-1.0..=1.0f32);
                let offset = self.offset_jitter * rng.random_range(-1.0..=1.0f32);
                let unit = Normal::new(0.0f32, 1.0).expect("unit normal");
                let vignetting = self.vignetting_max * rng.random::<f32>();
                let (cx, cy) = (0.5 * w as f32, 0.5 * h as f32);
                let inv_r2 = 1.0 / (cx * cx + cy * cy);
                for (k, g) in gray.iter_mut().enumerate() {
                    let (dx, dy) = ((k % w) as f32 + 0.5 - cx, (k / w) as f32 + 0.5 - cy);
                    let lens = 1.0 - vignetting * (dx * dx + dy * dy) * inv_r2;
                    *g = (*g * gain * lens + offset + self.gray_sigma * unit.sample(&mut rng))
                        .clamp(0.0, 1.0);
                }
                // Discontinuities are found on the clean depth before any noise is added.
                let edge = |y: usize, x: usize| {
                    let d = depth[y * w + x];
                    let mut jump = false;
                    if x + 1 < w {
                        jump |= (depth[y * w + x + 1] - d).abs() > self.edge_threshold_m;
                    }
                    if x > 0 {
                        jump |= (depth[y * w + x - 1] - d).abs() > self.edge_threshold_m;
                    }
                    if y + 1 < h {
                        jump |= (depth[(y + 1) * w + x] - d).abs() > self.edge_threshold_m;
                    }
                    if y > 0 {
                        jump |= (depth[(y - 1) * w + x] - d).abs() > self.edge_threshold_m;
                    }
                    jump
                };
                let edges: Vec<bool> = (0..plane).map(|k| edge(k / w, k % w)).collect();
                for (d, is_edge) in depth.iter_mut().zip(edges) {
                    let p = if is_edge {
                        self.edge_hole_prob
                    } else {
                        self.hole_prob
                    };
                    let noise = unit.sample(&mut rng);
                    if rng.random::<f32>() < p {
                        *d = 0.0;
                    } else {
                        *d = (*d + (self.depth_sigma_m + self.depth_sigma_quad * *d * *d) * noise)
                            .max(0.0);
                    }
                }
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat_batch() -> ImageBatch {
        let (h, w) = (40, 50);
        let mut b = ImageBatch::zeros(3, h, w);
        for i in 0..3 {
            b.channel_mut(i, ImageBatch::GRAY).fill(0.5);
            let depth = b.channel_mut(i, ImageBatch::DEPTH);
            for (k, d) in depth.iter_mut().enumerate() {
                *d = if k % w < 25 { 1.0 } else { 1.4 };
            }
        }
        b
    }

    #[test]
    fn noise_is_seeded_and_bounded() {
        let cfg = SensorNoiseConfig::default();
        let (mut a, mut b, mut c) = (flat_batch(), flat_batch(), flat_batch());
        cfg.apply(&mut a, 1);
        cfg.apply(&mut b, 1);
        cfg.apply(&mut c, 2);
        assert_eq!(a.pixels, b.pixels);
        assert_ne!(a.pixels, c.pixels);
        // Images of one batch get different noise.
        assert_ne!(
            a.channel(0, ImageBatch::GRAY),
            a.channel(1, ImageBatch::GRAY)
        );
        let depth = a.channel(0, ImageBatch::DEPTH);
        let holes = depth.iter().filter(|&&d| d == 0.0).count() as f32 / depth.len() as f32;
        assert!(holes > 0.005 && holes < 0.05, "hole fraction {holes}");
        // The discontinuity at column 25 loses far more returns than the flat parts.
        let w = a.width;
        let at_edge = (0..a.height)
            .filter(|y| depth[y * w + 24] == 0.0 || depth[y * w + 25] == 0.0)
            .count();
        assert!(at_edge as f32 / a.height as f32 > 0.3);
        let valid: Vec<f32> = depth.iter().copied().filter(|&d| d > 0.0).collect();
        assert!(
            valid
                .iter()
                .all(|&d| (d - 1.0).abs() < 0.05 || (d - 1.4).abs() < 0.05)
        );
        assert!(
            a.channel(0, ImageBatch::GRAY)
                .iter()
                .all(|g| (0.0..=1.0).contains(g))
        );
        // Vignetting alone darkens the corners, never the centre.
        let vignette_only = SensorNoiseConfig {
            gray_sigma: 0.0,
            gain_jitter: 0.0,
            offset_jitter: 0.0,
            ..cfg.clone()
        };
        let mut v = flat_batch();
        vignette_only.apply(&mut v, 3);
        let darkest = (0..3)
            .map(|i| {
                let g = v.channel(i, ImageBatch::GRAY);
                assert!(g[0] <= g[20 * w + 25] && (g[20 * w + 25] - 0.5).abs() < 1e-3);
                0.5 - g[0]
            })
            .fold(0.0f32, f32::max);
        assert!(darkest > 0.01, "corners darkened by at most {darkest}");
        // Segmentation is not an input: untouched.
        assert_eq!(
            a.channel(0, ImageBatch::SEG),
            flat_batch().channel(0, ImageBatch::SEG)
        );
    }
}
