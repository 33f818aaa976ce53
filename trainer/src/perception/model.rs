//! The CM-SVAE (the paper's Perception module section and appendix A) in burn.
//!
//! - `F_DN`: a Siamese DroNet (ResNet-8) feature extractor applied to every camera view: a 5 x 5
//!   stride-2 convolution, a 3 x 3 stride-2 max pool, three residual blocks (3 x 3 stride-2 and
//!   3 x 3 convolutions, a 1 x 1 stride-2 shortcut), flattened. One set of weights serves the
//!   left and right cameras and both fidelities. DroNet's batch norms are left out **[ours]**:
//!   the encoder runs with single-step batches in the policy loop and must not depend on batch
//!   statistics; the widths are config fields (defaults narrower than DroNet's 32/64/128, for
//!   CPU speed).
//! - `q_RGBD`: `[F_DN(x_L), F_DN(x_R)]` -> hidden ReLU layer -> `[mu, log sigma^2]`, 24 each.
//! - `p_G`, `p_D`, `p_S`: from a latent sample, a dense layer to a `target / 2^stages` feature
//!   map, then stride-2 4 x 4 transposed convolutions up to the target size (96 x 64). Grey and
//!   depth end in a sigmoid (targets in [0, 1]); segmentation gives logits.
//!
//! Inputs are `[views, 2, H, W]`: grey in [0, 1] and depth divided by `depth_max_m`, clipped
//! to [0, 1] (see `dataset::push_inputs`). Parameters are initialised from a ChaCha RNG seeded
//! by the config (uniform in +-1/sqrt(fan_in), as `rl::models` does), so the same config gives
//! the same weights bit for bit.

use super::config::{CmSvaeConfig, Dims};
use super::dataset::POSE_TARGETS;
use crate::rl::models::Dense;
use burn::module::Param;
use burn::prelude::*;
use burn::tensor::TensorData;
use burn::tensor::activation::{log_sigmoid, relu, sigmoid};
use burn::tensor::module::{conv_transpose2d, conv2d, max_pool2d};
use burn::tensor::ops::{ConvOptions, ConvTransposeOptions, MaxPoolOptions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn uniform(rng: &mut ChaCha8Rng, n: usize, bound: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-bound..=bound)).collect()
}

/// A 2-D convolution, `weight: [out, in, k, k]`, symmetric zero padding.
#[derive(Module, Debug)]
pub struct Conv {
    pub weight: Param<Tensor<4>>,
    pub bias: Param<Tensor<1>>,
    pub stride: usize,
    pub padding: usize,
}

impl Conv {
    pub fn init(
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let bound = 1.0 / ((c_in * k * k) as f32).sqrt();
        Self {
            weight: Param::from_data(
                TensorData::new(
                    uniform(rng, c_out * c_in * k * k, bound),
                    [c_out, c_in, k, k],
                ),
                device,
            ),
            bias: Param::from_data(TensorData::new(uniform(rng, c_out, bound), [c_out]), device),
            stride,
            padding: k / 2,
        }
    }

    /// `[n, in, h, w] -> [n, out, ceil(h / stride), ceil(w / stride)]` (odd kernels)
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let (s, p) = (self.stride, self.padding);
        conv2d(
            x,
            self.weight.val(),
            Some(self.bias.val()),
            ConvOptions::new([s, s], [p, p], [1, 1], 1),
        )
    }
}

/// Output size of a stride-`s` layer with "same"-style padding: `ceil(n / s)`.
fn down(n: usize) -> usize {
    n.div_ceil(2)
}

/// A DroNet residual block: `conv3x3_s2(relu(x)) -> relu -> conv3x3` plus `conv1x1_s2(x)`.
#[derive(Module, Debug)]
pub struct ResBlock {
    pub conv1: Conv,
    pub conv2: Conv,
    pub shortcut: Conv,
}

impl ResBlock {
    fn init(c_in: usize, c_out: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        Self {
            conv1: Conv::init(c_in, c_out, 3, 2, rng, device),
            conv2: Conv::init(c_out, c_out, 3, 1, rng, device),
            shortcut: Conv::init(c_in, c_out, 1, 2, rng, device),
        }
    }

    /// `[n, in, h, w] -> [n, out, ceil(h/2), ceil(w/2)]`
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = self.conv1.forward(relu(x.clone()));
        let y = self.conv2.forward(relu(y));
        y + self.shortcut.forward(x)
    }
}

/// `F_DN`: DroNet (ResNet-8) features of one camera view.
#[derive(Module, Debug)]
pub struct DroNet {
    pub stem: Conv,
    pub blocks: Vec<ResBlock>,
}

impl DroNet {
    /// `[views, 2, H, W] -> [views, features]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = self.stem.forward(x); // [v, stem, H/2, W/2]
        let mut x = max_pool2d(
            x,
            MaxPoolOptions::new([3, 3])
                .with_stride([2, 2])
                .with_padding([1, 1]),
        ); // [v, stem, H/4, W/4]
        for b in &self.blocks {
            x = b.forward(x); // halves h and w
        }
        let [v, c, h, w] = x.dims();
        relu(x).reshape([v, c * h * w]) // [v, features]
    }
}

/// Features per camera view of DroNet for `width x height` inputs.
pub fn dronet_features(cfg: &CmSvaeConfig, width: usize, height: usize) -> usize {
    let (mut h, mut w) = (down(down(height)), down(down(width)));
    for _ in 0..3 {
        (h, w) = (down(h), down(w));
    }
    cfg.block_filters[2] * h * w
}

/// The encoder half: `F_DN` and `q_RGBD`. This is what the policy loop runs.
#[derive(Module, Debug)]
pub struct Encoder {
    pub dronet: DroNet,
    pub hidden: Dense,
    pub out: Dense,
    pub latent: usize,
}

impl Encoder {
    pub fn init(cfg: &CmSvaeConfig, dims: &Dims, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        let f = cfg.block_filters;
        let dronet = DroNet {
            stem: Conv::init(2, cfg.stem_filters, 5, 2, rng, device),
            blocks: vec![
                ResBlock::init(cfg.stem_filters, f[0], rng, device),
                ResBlock::init(f[0], f[1], rng, device),
                ResBlock::init(f[1], f[2], rng, device),
            ],
        };
        let feat = dronet_features(cfg, dims.cam_width, dims.cam_height);
        Self {
            dronet,
            hidden: Dense::init(2 * feat, cfg.encoder_hidden, rng, device),
            out: Dense::init(cfg.encoder_hidden, 2 * cfg.latent, rng, device),
            latent: cfg.latent,
        }
    }

    /// Both cameras of `n` poses, `[2n, 2, H, W]` (image `2 i + side`, side 0 left, 1 right) ->
    /// `(mu, log sigma^2)`, each `[n, latent]`.
    pub fn forward(&self, views: Tensor<4>) -> (Tensor<2>, Tensor<2>) {
        let feats = self.dronet.forward(views); // [2n, F]
        let [v, f] = feats.dims();
        let x = feats.reshape([v / 2, 2 * f]); // [n, 2F]: [F_DN(x_L), F_DN(x_R)]
        let h = relu(self.hidden.forward(x)); // [n, hidden]
        let out = self.out.forward(h); // [n, 2 latent]
        let mu = out.clone().narrow(1, 0, self.latent); // [n, latent]
        let logvar = out.narrow(1, self.latent, self.latent).clamp(-10.0, 10.0); // [n, latent]
        (mu, logvar)
    }
}

/// A transposed convolution `weight: [in, out, 4, 4]`, stride 2, padding 1: doubles h and w.
#[derive(Module, Debug)]
pub struct UpConv {
    pub weight: Param<Tensor<4>>,
    pub bias: Param<Tensor<1>>,
}

impl UpConv {
    fn init(c_in: usize, c_out: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        let bound = 1.0 / ((c_out * 16) as f32).sqrt();
        Self {
            weight: Param::from_data(
                TensorData::new(uniform(rng, c_in * c_out * 16, bound), [c_in, c_out, 4, 4]),
                device,
            ),
            bias: Param::from_data(TensorData::new(uniform(rng, c_out, bound), [c_out]), device),
        }
    }

    /// `[n, in, h, w] -> [n, out, 2h, 2w]`
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        conv_transpose2d(
            x,
            self.weight.val(),
            Some(self.bias.val()),
            ConvTransposeOptions::new([2, 2], [1, 1], [0, 0], [1, 1], 1),
        )
    }
}

/// One decoder `p_l`: latent sample -> one `[TH, TW]` channel (before its output activation).
#[derive(Module, Debug)]
pub struct Decoder {
    pub dense: Dense,
    pub ups: Vec<UpConv>,
    pub channels: usize,
    pub h0: usize,
    pub w0: usize,
}

impl Decoder {
    fn init(cfg: &CmSvaeConfig, dims: &Dims, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        let s = 1 << cfg.decoder_stages;
        let (h0, w0) = (dims.target_height / s, dims.target_width / s);
        let c = cfg.decoder_channels;
        let ups = (0..cfg.decoder_stages)
            .map(|i| {
                let out = if i + 1 == cfg.decoder_stages {
                    1
                } else {
                    c >> (i + 1)
                };
                UpConv::init(c >> i, out, rng, device)
            })
            .collect();
        Self {
            dense: Dense::init(cfg.latent, c * h0 * w0, rng, device),
            ups,
            channels: c,
            h0,
            w0,
        }
    }

    /// `[n, latent] -> [n, 1, TH, TW]` (pre-activation)
    pub fn forward(&self, z: Tensor<2>) -> Tensor<4> {
        let [n, _] = z.dims();
        let x = relu(self.dense.forward(z)); // [n, C h0 w0]
        let mut x = x.reshape([n, self.channels, self.h0, self.w0]); // [n, C, h0, w0]
        let last = self.ups.len() - 1;
        for (i, up) in self.ups.iter().enumerate() {
            x = up.forward(x); // doubles h and w
            if i < last {
                x = relu(x);
            }
        }
        x // [n, 1, TH, TW]
    }
}

/// The whole CM-SVAE.
#[derive(Module, Debug)]
pub struct CmSvae {
    pub encoder: Encoder,
    pub p_gray: Decoder,
    pub p_depth: Decoder,
    pub p_seg: Decoder,
    /// The pose head **[ours]**, `mu -> [dx, dy, height, cos r, sin r]` of the nearest
    /// platform; only with `model.w_pose > 0`.
    pub pose: Option<Dense>,
}

/// Reconstructions of a batch of latent samples.
pub struct Reconstruction {
    /// `[n, 1, TH, TW]` in [0, 1].
    pub gray: Tensor<4>,
    /// `[n, 1, TH, TW]` in [0, 1] (depth / depth_max).
    pub depth: Tensor<4>,
    /// `[n, 1, TH, TW]` logits of safe-to-land.
    pub seg_logits: Tensor<4>,
}

impl CmSvae {
    /// A CM-SVAE for images of `dims`, initialised from `cfg.seed`.
    pub fn init(cfg: &CmSvaeConfig, dims: &Dims, device: &Device) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        Self {
            encoder: Encoder::init(cfg, dims, &mut rng, device),
            p_gray: Decoder::init(cfg, dims, &mut rng, device),
            p_depth: Decoder::init(cfg, dims, &mut rng, device),
            p_seg: Decoder::init(cfg, dims, &mut rng, device),
            // Drawn last, so the other weights do not depend on whether it exists.
            pose: (cfg.w_pose > 0.0)
                .then(|| Dense::init(cfg.latent, POSE_TARGETS, &mut rng, device)),
        }
    }

    /// `z: [n, latent]` -> the three reconstructions.
    pub fn decode(&self, z: Tensor<2>) -> Reconstruction {
        Reconstruction {
            gray: sigmoid(self.p_gray.forward(z.clone())),
            depth: sigmoid(self.p_depth.forward(z.clone())),
            seg_logits: self.p_seg.forward(z),
        }
    }
}

/// Everything one training forward pass produces for `b` poses.
pub struct TrainForward {
    /// `[2b, latent]`: rows `0..b` from the low-fidelity inputs (`mu_bar`), `b..2b` from the
    /// high-fidelity ones (`mu`), same pose order.
    pub mu: Tensor<2>,
    pub logvar: Tensor<2>,
    /// Reconstructions of the `2b` samples `[z_bar, z]`.
    pub recon: Reconstruction,
}

/// The weighted loss and its unweighted terms.
pub struct Losses {
    pub total: Tensor<1>,
    pub gray: f32,
    pub depth: f32,
    pub seg: f32,
    pub kl: f32,
    /// `1 - cos(mu, mu_bar)`, batch mean.
    pub sim: f32,
    /// Mean cosine similarity of `mu` and `mu_bar` of the same pose.
    pub cos_matched: f32,
    /// Mean cosine similarity of `mu` of pose `i` and `mu_bar` of pose `i + 1` (mismatched).
    pub cos_mismatched: f32,
    /// The pose term: the squared error of the pose head summed over its targets, mean over
    /// the latents of poses over a platform (`None` without the head or such poses).
    pub pose: Option<f32>,
}

/// The pose term's targets of a batch of `b` poses, for the `2b` latents `[mu_bar, mu]`:
/// `targets: [2b, 5]`, `mask: [2b, 1]` (1 where the pose is over a platform), `count` the
/// mask's sum.
pub struct PoseTargets {
    pub targets: Tensor<2>,
    pub mask: Tensor<2>,
    pub count: usize,
}

impl PoseTargets {
    /// From each pose's label (`None`: not over a platform), both fidelities' rows alike.
    pub fn new(labels: &[Option<[f32; POSE_TARGETS]>], device: &Device) -> Self {
        let b = labels.len();
        let (mut y, mut m) = (
            Vec::with_capacity(2 * b * POSE_TARGETS),
            Vec::with_capacity(2 * b),
        );
        for _ in 0..2 {
            for l in labels {
                y.extend_from_slice(&l.unwrap_or([0.0; POSE_TARGETS]));
                m.push(if l.is_some() { 1.0 } else { 0.0 });
            }
        }
        let count = 2 * labels.iter().filter(|l| l.is_some()).count();
        Self {
            targets: Tensor::from_data(TensorData::new(y, [2 * b, POSE_TARGETS]), device),
            mask: Tensor::from_data(TensorData::new(m, [2 * b, 1]), device),
            count,
        }
    }
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_data().try_to_vec::<f32>().expect("f32 scalar")[0]
}

/// Row-wise cosine similarity of `[n, d]` tensors -> `[n]`.
pub fn cosine(a: Tensor<2>, b: Tensor<2>) -> Tensor<1> {
    let dot = (a.clone() * b.clone()).sum_dim(1); // [n, 1]
    let na = a.powi_scalar(2).sum_dim(1).sqrt(); // [n, 1]
    let nb = b.powi_scalar(2).sum_dim(1).sqrt(); // [n, 1]
    let cos = dot / (na * nb).clamp_min(1e-8); // [n, 1]
    let [n, _] = cos.dims();
    cos.reshape([n])
}

impl CmSvae {
    /// The training forward: `low`, `high`: `[2b, 2, H, W]` (both cameras of `b` poses) and
    /// `eps: [2b, latent]` standard normal noise of the reparameterisation.
    pub fn forward_train(&self, low: Tensor<4>, high: Tensor<4>, eps: Tensor<2>) -> TrainForward {
        let views = Tensor::cat(vec![low, high], 0); // [4b, 2, H, W]
        let (mu, logvar) = self.encoder.forward(views); // [2b, latent] each
        let z = mu.clone() + eps * logvar.clone().mul_scalar(0.5).exp(); // [2b, latent]
        let recon = self.decode(z);
        TrainForward { mu, logvar, recon }
    }
}

/// The CM-SVAE loss. Reconstruction terms are summed over pixels and KL over latent
/// dimensions, each averaged over the `2b` samples (the ELBO's scaling); the similarity term is
/// `1 - cos(mu, mu_bar)` averaged over the `b` poses (the paper's `L_Sim` is the cosine itself,
/// which training raises, i.e. minimises its negative). `targets: [b, 3, TH, TW]` (grey, depth,
/// segmentation), reconstructed from both fidelities. With `pose` and the model's pose head
/// (`head`), the pose term weighs in with `w_pose`.
pub fn loss(
    cfg: &CmSvaeConfig,
    fwd: &TrainForward,
    targets: Tensor<4>,
    head: Option<&Dense>,
    pose: Option<&PoseTargets>,
) -> Losses {
    let [b, _, th, tw] = targets.dims();
    let n = 2 * b;
    let y = Tensor::cat(vec![targets.clone(), targets], 0); // [2b, 3, TH, TW]
    let y_g = y.clone().narrow(1, 0, 1); // [2b, 1, TH, TW]
    let y_d = y.clone().narrow(1, 1, 1);
    let y_s = y.narrow(1, 2, 1);
    let r = &fwd.recon;
    let per_sample = |t: Tensor<4>| t.sum().div_scalar(n as f64); // [1]
    let l_g = per_sample((r.gray.clone() - y_g).powi_scalar(2));
    let l_d = per_sample((r.depth.clone() - y_d).powi_scalar(2));
    let z = r.seg_logits.clone();
    let bce = (log_sigmoid(z.clone()) * y_s.clone()
        + log_sigmoid(z.neg()) * y_s.neg().add_scalar(1.0))
    .neg(); // [2b, 1, TH, TW]
    let l_s = per_sample(bce);
    let (mu, lv) = (fwd.mu.clone(), fwd.logvar.clone());
    let kl = (lv.clone().add_scalar(1.0) - mu.clone().powi_scalar(2) - lv.exp())
        .sum()
        .mul_scalar(-0.5)
        .div_scalar(n as f64); // [1]
    let mu_bar = mu.clone().narrow(0, 0, b); // [b, latent]
    let mu_high = mu.narrow(0, b, b); // [b, latent]
    let cos = cosine(mu_high.clone(), mu_bar.clone()); // [b]
    let l_sim = cos.clone().neg().add_scalar(1.0).mean(); // [1]
    let cos_mis = if b > 1 {
        let shifted = Tensor::cat(
            vec![mu_bar.clone().narrow(0, 1, b - 1), mu_bar.narrow(0, 0, 1)],
            0,
        );
        scalar(cosine(mu_high.detach(), shifted.detach()).mean())
    } else {
        f32::NAN
    };
    let _ = (th, tw);
    let mut total = l_g.clone().mul_scalar(cfg.w_gray)
        + l_d.clone().mul_scalar(cfg.w_depth)
        + l_s.clone().mul_scalar(cfg.w_seg)
        + kl.clone().mul_scalar(cfg.w_kl)
        + l_sim.clone().mul_scalar(cfg.w_sim);
    let mut l_pose = None;
    if let (Some(head), Some(p)) = (head, pose.filter(|p| p.count > 0)) {
        let pred = head.forward(fwd.mu.clone()); // [2b, 5]
        let sq = (pred - p.targets.clone()).powi_scalar(2) * p.mask.clone(); // [2b, 5]
        let term = sq.sum().div_scalar(p.count as f64); // [1]
        l_pose = Some(scalar(term.clone()));
        total = total + term.mul_scalar(cfg.w_pose);
    }
    Losses {
        total,
        gray: scalar(l_g),
        depth: scalar(l_d),
        seg: scalar(l_s),
        kl: scalar(kl),
        sim: scalar(l_sim),
        cos_matched: scalar(cos.mean()),
        cos_mismatched: cos_mis,
        pose: l_pose,
    }
}
