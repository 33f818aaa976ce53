//! The PNG grid of inputs and reconstructions, one row per pose, for people to look at.
//!
//! Columns (grey 8-bit, each in a cell of the camera size, smaller images centred on black):
//! 0-1 low-fidelity input left/right (grey), 2-3 high-fidelity input left/right after `G_n`,
//! then for each of grey, depth and segmentation: the target, the reconstruction from the
//! low-fidelity latent and the one from the high-fidelity latent (both decoded at the mean,
//! `z = mu`). Depth is shown as `1 - depth / depth_max` (near bright).

use super::dataset::Batch;
use super::error::{PerceptionError, Result};
use super::model::{CmSvae, cosine};
use burn::prelude::*;
use burn::tensor::activation::sigmoid;
use serde::Serialize;
use std::path::Path;

/// Columns of the grid.
pub const COLUMNS: usize = 13;

/// Figures of the grid's poses.
#[derive(Clone, Debug, Serialize)]
pub struct GridStats {
    pub poses: usize,
    /// Mean squared error per pixel of the grey / depth reconstructions, from the low- and the
    /// high-fidelity latent.
    pub gray_mse_low: f32,
    pub gray_mse_high: f32,
    pub depth_mse_low: f32,
    pub depth_mse_high: f32,
    /// Mean cosine similarity of `mu` and `mu_bar` of the same pose.
    pub cos_matched: f32,
}

fn to_vec(t: Tensor<4>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32")
}

fn mse(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>() / a.len() as f32
}

/// Writes the grid of `batch`'s poses through the plain (`valid()`) `model` to `path`.
pub fn write_grid(model: &CmSvae, batch: &Batch, path: &Path) -> Result<GridStats> {
    let device = model
        .devices()
        .into_iter()
        .next()
        .expect("the model has parameters");
    let (low, high, targets) = super::train::batch_tensors(batch, &device);
    let b = batch.poses;
    let (mu, _) = model.encoder.forward(Tensor::cat(vec![low, high], 0)); // [2b, latent]
    let cos = cosine(mu.clone().narrow(0, b, b), mu.clone().narrow(0, 0, b)).mean();
    let r = model.decode(mu); // [2b, 1, TH, TW] each
    let (gray, depth, seg) = (
        to_vec(r.gray),
        to_vec(r.depth),
        to_vec(sigmoid(r.seg_logits)),
    );
    let targets = to_vec(targets); // [b, 3, TH, TW]
    let d = batch.dims;
    let (cw, ch, tw, th) = (d.cam_width, d.cam_height, d.target_width, d.target_height);
    let (cell_w, cell_h) = (cw.max(tw), ch.max(th));
    let (img_w, img_h) = (COLUMNS * cell_w, b * cell_h);
    let mut img = vec![0u8; img_w * img_h];
    let mut put = |row: usize, col: usize, w: usize, h: usize, px: &[f32]| {
        let (x0, y0) = (
            col * cell_w + (cell_w - w) / 2,
            row * cell_h + (cell_h - h) / 2,
        );
        for y in 0..h {
            for x in 0..w {
                img[(y0 + y) * img_w + x0 + x] =
                    (px[y * w + x].clamp(0.0, 1.0) * 255.0).round() as u8;
            }
        }
    };
    let (cam, t) = (cw * ch, tw * th);
    let flip = |v: &[f32]| v.iter().map(|x| 1.0 - x).collect::<Vec<f32>>();
    let (mut g_lo, mut g_hi, mut d_lo, mut d_hi) = (0.0, 0.0, 0.0, 0.0);
    for i in 0..b {
        for side in 0..2 {
            // Grey channel of view 2 i + side: [view, 2, H, W].
            let v = 2 * i + side;
            put(i, side, cw, ch, &batch.low[v * 2 * cam..v * 2 * cam + cam]);
            put(
                i,
                2 + side,
                cw,
                ch,
                &batch.high[v * 2 * cam..v * 2 * cam + cam],
            );
        }
        let tgt = |c: usize| &targets[(i * 3 + c) * t..(i * 3 + c + 1) * t];
        let lo = |v: &[f32]| v[i * t..(i + 1) * t].to_vec();
        let hi = |v: &[f32]| v[(b + i) * t..(b + i + 1) * t].to_vec();
        put(i, 4, tw, th, tgt(0));
        put(i, 5, tw, th, &lo(&gray));
        put(i, 6, tw, th, &hi(&gray));
        put(i, 7, tw, th, &flip(tgt(1)));
        put(i, 8, tw, th, &flip(&lo(&depth)));
        put(i, 9, tw, th, &flip(&hi(&depth)));
        put(i, 10, tw, th, tgt(2));
        put(i, 11, tw, th, &lo(&seg));
        put(i, 12, tw, th, &hi(&seg));
        g_lo += mse(&lo(&gray), tgt(0));
        g_hi += mse(&hi(&gray), tgt(0));
        d_lo += mse(&lo(&depth), tgt(1));
        d_hi += mse(&hi(&depth), tgt(1));
    }
    renderer::image_io::write_png8(path, img_w, img_h, 1, &img).map_err(|e| {
        PerceptionError::Write {
            path: path.to_path_buf(),
            reason: e.to_string(),
        }
    })?;
    let n = b as f32;
    Ok(GridStats {
        poses: b,
        gray_mse_low: g_lo / n,
        gray_mse_high: g_hi / n,
        depth_mse_low: d_lo / n,
        depth_mse_high: d_hi / n,
        cos_matched: cos.into_data().try_to_vec::<f32>().expect("f32")[0],
    })
}
