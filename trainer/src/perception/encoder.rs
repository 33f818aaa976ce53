//! The frozen encoder of the policy loop: `F_DN` and `q_RGBD` only, on a plain (non-autodiff)
//! device, returning the mean latent `mu` of every env from both of its cameras in one batched
//! forward pass per step.
//!
//! Exported as a directory: `encoder.bpk` (burnpack of the [`Encoder`] module) and
//! `encoder.json` ([`EncoderMeta`]: the model config, the image sizes it was trained for, the
//! training steps and dataset seed).

use super::config::{CmSvaeConfig, Dims};
use super::dataset::{push_inputs, write_file};
use super::error::{PerceptionError, Result};
use super::fast::{FastEncoder, InputMismatch};
use super::model::Encoder;
use crate::modbytes;
use burn::module::Module;
use burn::prelude::*;
use burn::tensor::TensorData;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use renderer::ImageBatch;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Camera images that do not fit the encoder, as a perception error.
fn input(e: InputMismatch) -> PerceptionError {
    PerceptionError::Input(e.to_string())
}

/// The exported files: the weights and their metadata.
const WEIGHTS: &str = "encoder.bpk";
const META: &str = "encoder.json";

/// `encoder.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EncoderMeta {
    pub model: CmSvaeConfig,
    pub dims: Dims,
    /// Training steps behind the weights (0: untrained).
    pub steps: u64,
    /// Seed of the dataset it was trained on.
    pub dataset_seed: u64,
}

/// `encoder.json`: the metadata and the CRC-32 of `encoder.bpk` (absent in encoders written
/// before it was recorded), which loading verifies.
#[derive(Serialize, Deserialize)]
struct MetaFile {
    #[serde(flatten)]
    meta: EncoderMeta,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    weights_crc32: Option<u32>,
}

/// The encoder for inference.
pub struct FrozenEncoder {
    encoder: Encoder,
    pub meta: EncoderMeta,
    device: Device,
    scratch: Vec<f32>,
    /// The forward pass `encode` runs, with the weights of `encoder`.
    fast: FastEncoder,
}

impl FrozenEncoder {
    /// Wraps a (trained) encoder, moved to the plain version of its device.
    pub fn new(encoder: Encoder, meta: EncoderMeta) -> Self {
        let encoder = encoder.valid();
        let device = encoder
            .devices()
            .into_iter()
            .next()
            .expect("the encoder has parameters");
        let fast = FastEncoder::new(&encoder, meta.dims, meta.model.depth_max_m);
        Self {
            encoder,
            meta,
            device,
            scratch: Vec::new(),
            fast,
        }
    }

    /// A freshly initialised encoder (benchmarks: the cost does not depend on the weights).
    pub fn untrained(model: &CmSvaeConfig, dims: Dims, device: &Device) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(model.seed);
        let encoder = Encoder::init(model, &dims, &mut rng, device);
        Self::new(
            encoder,
            EncoderMeta {
                model: model.clone(),
                dims,
                steps: 0,
                dataset_seed: 0,
            },
        )
    }

    /// Writes `dir/encoder.bpk` and `dir/encoder.json` (atomically).
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| PerceptionError::Write {
            path: dir.to_path_buf(),
            reason: e.to_string(),
        })?;
        let weights = dir.join(WEIGHTS);
        let bytes =
            modbytes::module_to_bytes(&self.encoder).map_err(|e| PerceptionError::Write {
                path: weights.clone(),
                reason: e.to_string(),
            })?;
        write_file(&weights, &bytes)?;
        let file = MetaFile {
            meta: self.meta.clone(),
            weights_crc32: Some(crc32fast::hash(&bytes)),
        };
        let meta = serde_json::to_string_pretty(&file).expect("encoder metadata serialises");
        write_file(&dir.join(META), meta.as_bytes())
    }

    /// Loads an exported encoder onto `device` (plain or autodiff; it runs plain). A missing,
    /// unreadable or mismatched file is [`PerceptionError::Encoder`].
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let bad = |path: &Path, reason: String| PerceptionError::Encoder {
            path: path.to_path_buf(),
            reason,
        };
        let meta_path = dir.join(META);
        let text =
            std::fs::read_to_string(&meta_path).map_err(|e| bad(&meta_path, e.to_string()))?;
        let file: MetaFile =
            serde_json::from_str(&text).map_err(|e| bad(&meta_path, e.to_string()))?;
        let meta = file.meta;
        let mut rng = ChaCha8Rng::seed_from_u64(meta.model.seed);
        let encoder = Encoder::init(&meta.model, &meta.dims, &mut rng, device);
        let weights = dir.join(WEIGHTS);
        let bytes = std::fs::read(&weights).map_err(|e| bad(&weights, e.to_string()))?;
        if let Some(want) = file.weights_crc32 {
            let crc = crc32fast::hash(&bytes);
            if crc != want {
                return Err(bad(
                    &weights,
                    format!("corrupt: crc32 {crc:08x}, {META} says {want:08x}"),
                ));
            }
        }
        let encoder = modbytes::module_from_bytes(encoder, &bytes)
            .map_err(|e| bad(&weights, format!("the weights do not fit {META}: {e}")))?;
        Ok(Self::new(encoder, meta))
    }

    /// The plain device the encoder runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn latent(&self) -> usize {
        self.meta.model.latent
    }

    /// The input tensor `[2n, 2, H, W]` of `cams` (both cameras of `n` envs, image `2 env + side`).
    fn input(&mut self, cams: &ImageBatch) -> Result<Tensor<4>> {
        let d = self.meta.dims;
        if !(cams.images.is_multiple_of(2)
            && cams.width == d.cam_width
            && cams.height == d.cam_height)
        {
            return Err(PerceptionError::Input(format!(
                "the encoder expects pairs of {} x {} camera images, got {} of {} x {}",
                d.cam_width, d.cam_height, cams.images, cams.width, cams.height
            )));
        }
        self.scratch.clear();
        push_inputs(&mut self.scratch, cams, self.meta.model.depth_max_m);
        let shape = [cams.images, 2, d.cam_height, d.cam_width];
        Ok(Tensor::<4>::from_data(
            TensorData::new(std::mem::take(&mut self.scratch), shape),
            &self.device,
        ))
    }

    /// Mean latents `[n, latent]` (row-major) of the `n = cams.images / 2` envs, no gradient
    /// (the fast path, [`FastEncoder`]).
    pub fn encode(&mut self, cams: &ImageBatch) -> Result<Vec<f32>> {
        Ok(self.fast.encode(cams).map_err(input)?.to_vec())
    }

    /// [`encode`](Self::encode) through burn's forward pass (the reference of the fast path).
    pub fn encode_burn(&mut self, cams: &ImageBatch) -> Result<Vec<f32>> {
        let x = self.input(cams)?; // [2n, 2, H, W]
        let (mu, _) = self.encoder.forward(x); // [n, latent]
        Ok(mu.into_data().try_to_vec::<f32>().expect("f32 latents"))
    }

    /// [`encode`](Self::encode) into fixed-size rows, e.g. envsim's `[f32; LATENT_DIM]`.
    pub fn encode_into<const L: usize>(
        &mut self,
        cams: &ImageBatch,
        out: &mut [[f32; L]],
    ) -> Result<()> {
        if L != self.latent() {
            return Err(PerceptionError::Input(format!(
                "latent width {L} != {}",
                self.latent()
            )));
        }
        if out.len() * 2 != cams.images {
            return Err(PerceptionError::Input(format!(
                "{} rows for {} images",
                out.len(),
                cams.images
            )));
        }
        let mu = self.fast.encode(cams).map_err(input)?;
        for (row, src) in out.iter_mut().zip(mu.chunks_exact(L)) {
            row.copy_from_slice(src);
        }
        Ok(())
    }
}
