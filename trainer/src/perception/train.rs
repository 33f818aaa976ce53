//! CM-SVAE training: one Adam step per mini-batch, checkpoints that resume exactly.
//!
//! Checkpoints go through [`crate::checkpoint::Store`]: `checkpoints/<step>/` with `model.bpk`,
//! `optim.bpk` (burnpack records) and `state.json`, a manifest of CRC-32s, atomic writes,
//! resumption from the newest one that verifies, and retention that never deletes the newest.

use super::config::{CmSvaeConfig, Dims, TrainConfig};
use super::dataset::{Batch, PoseLabels};
use super::error::{PerceptionError, Result};
use super::model::{CmSvae, Losses, PoseTargets, loss};
use crate::checkpoint::{Loaded, Store};
use crate::modbytes;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::TensorData;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The figures of one step (unweighted loss terms, see [`Losses`]).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StepStats {
    pub step: u64,
    pub total: f32,
    pub gray: f32,
    pub depth: f32,
    pub seg: f32,
    pub kl: f32,
    pub sim: f32,
    pub cos_matched: f32,
    pub cos_mismatched: f32,
    /// The pose term (`None`, and absent from the logs, without it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<f32>,
}

impl StepStats {
    fn of(step: u64, total: f32, l: &Losses) -> Self {
        Self {
            step,
            total,
            gray: l.gray,
            depth: l.depth,
            seg: l.seg,
            kl: l.kl,
            sim: l.sim,
            cos_matched: l.cos_matched,
            cos_mismatched: l.cos_mismatched,
            pose: l.pose,
        }
    }
}

/// Model, optimiser and step counter.
pub struct Trainer {
    pub model: CmSvae,
    optim: ModuleOptimizer,
    pub model_cfg: CmSvaeConfig,
    pub train_cfg: TrainConfig,
    pub dims: Dims,
    /// Steps done.
    pub step: u64,
    device: Device,
    /// The pose term's labels of the dataset, with a pose head.
    labels: Option<PoseLabels>,
}

/// Input tensors of a batch: `(low, high, targets)` as `[2b, 2, H, W]`, `[2b, 2, H, W]`,
/// `[b, 3, TH, TW]`.
pub fn batch_tensors(b: &Batch, device: &Device) -> (Tensor<4>, Tensor<4>, Tensor<4>) {
    let d = b.dims;
    let views = [2 * b.poses, 2, d.cam_height, d.cam_width];
    let low = Tensor::<4>::from_data(TensorData::new(b.low.clone(), views), device);
    let high = Tensor::<4>::from_data(TensorData::new(b.high.clone(), views), device);
    let targets = Tensor::<4>::from_data(
        TensorData::new(
            b.targets.clone(),
            [b.poses, 3, d.target_height, d.target_width],
        ),
        device,
    );
    (low, high, targets)
}

/// Standard normal `[n, latent]` noise of step `step` (a pure function of the seed and step).
fn eps(seed: u64, step: u64, n: usize, latent: usize, device: &Device) -> Tensor<2> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x1a7e_0e25);
    rng.set_stream(step);
    let v: Vec<f32> = (0..n * latent)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
    Tensor::<2>::from_data(TensorData::new(v, [n, latent]), device)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_data().try_to_vec::<f32>().expect("f32 scalar")[0]
}

/// The files of a checkpoint.
const MODEL: &str = "model.bpk";
const OPTIM: &str = "optim.bpk";
const STATE: &str = "state.json";

#[derive(Serialize, Deserialize)]
struct State {
    step: u64,
}

impl Trainer {
    /// A fresh model on `device` (an autodiff device).
    pub fn new(
        model_cfg: &CmSvaeConfig,
        train_cfg: &TrainConfig,
        dims: Dims,
        device: &Device,
    ) -> Self {
        Self {
            model: CmSvae::init(model_cfg, &dims, device),
            optim: AdamConfig::new().init(),
            model_cfg: model_cfg.clone(),
            train_cfg: train_cfg.clone(),
            dims,
            step: 0,
            device: device.clone(),
            labels: None,
        }
    }

    /// The trainer with the labels the pose term needs (it has no pose term without them).
    pub fn with_pose_labels(mut self, labels: PoseLabels) -> Self {
        self.labels = Some(labels);
        self
    }

    /// The pose term's targets of `batch` on `device`, if the model has a head and labels.
    fn pose_targets(&self, batch: &Batch, device: &Device) -> Option<PoseTargets> {
        self.model.pose.as_ref()?;
        let labels = self.labels.as_ref()?.of(&batch.ids);
        Some(PoseTargets::new(&labels, device))
    }

    /// One optimisation step on `batch`.
    pub fn step(&mut self, batch: &Batch) -> StepStats {
        let (low, high, targets) = batch_tensors(batch, &self.device);
        let e = eps(
            self.train_cfg.seed,
            self.step,
            2 * batch.poses,
            self.model_cfg.latent,
            &self.device,
        );
        let fwd = self.model.forward_train(low, high, e);
        let pose = self.pose_targets(batch, &self.device);
        let head = self.model.pose.as_ref();
        let l = loss(&self.model_cfg, &fwd, targets, head, pose.as_ref());
        let total = scalar(l.total.clone());
        let grads = l.total.backward();
        let grads = GradientsParams::from_grads(grads, &self.model);
        self.model = self
            .optim
            .step(self.train_cfg.lr_at(self.step), self.model.clone(), grads);
        let stats = StepStats::of(self.step, total, &l);
        self.step += 1;
        stats
    }

    /// The losses on `batch` without training (noise of step 0, no gradient).
    pub fn evaluate(&self, batch: &Batch) -> StepStats {
        let model = self.model.valid();
        let dev = self.device.clone().inner();
        let (low, high, targets) = batch_tensors(batch, &dev);
        let e = eps(
            self.train_cfg.seed ^ 0xe7a1,
            0,
            2 * batch.poses,
            self.model_cfg.latent,
            &dev,
        );
        let fwd = model.forward_train(low, high, e);
        let pose = self.pose_targets(batch, &dev);
        let l = loss(
            &self.model_cfg,
            &fwd,
            targets,
            model.pose.as_ref(),
            pose.as_ref(),
        );
        StepStats::of(self.step, scalar(l.total.clone()), &l)
    }

    /// Writes checkpoint `step` into `store` (a run's `checkpoints/`), then deletes the oldest
    /// beyond `keep_checkpoints`. Returns the checkpoint's directory.
    pub fn save_checkpoint(&self, store: &Store) -> Result<PathBuf> {
        let model = modbytes::module_to_bytes(&self.model).map_err(record_error(MODEL))?;
        let optim = modbytes::optimizer_to_bytes(&self.optim).map_err(record_error(OPTIM))?;
        let state = serde_json::to_vec(&State { step: self.step }).expect("a step serialises");
        let written = store.write(
            self.step,
            &[(MODEL, &model), (OPTIM, &optim), (STATE, &state)],
        )?;
        store.prune(self.train_cfg.keep_checkpoints)?;
        Ok(written)
    }

    /// Restores the newest checkpoint of `store` that verifies; returns its step (None: no
    /// checkpoint there). Leftovers of a crash mid-write are cleaned up first, and newer
    /// checkpoints that fail their checks are moved aside (logged).
    pub fn load_latest(&mut self, store: &Store) -> Result<Option<u64>> {
        for note in store.recover()? {
            tracing::warn!("perception checkpoints: {note}");
        }
        let (loaded, mut skipped) = store.load_for_resume()?;
        for e in &skipped {
            tracing::warn!("skipping perception checkpoint: {e}");
        }
        let Some(loaded) = loaded else {
            if skipped.is_empty() {
                return Ok(None);
            }
            return Err(PerceptionError::NoValidCheckpoint {
                dir: store.root().to_path_buf(),
                skipped: skipped.len(),
                newest: skipped.remove(0),
            });
        };
        self.restore(&loaded)?;
        Ok(Some(loaded.step))
    }

    fn restore(&mut self, loaded: &Loaded) -> Result<()> {
        let path = |file: &str| loaded.dir.join(file).display().to_string();
        let state: State = serde_json::from_slice(loaded.file(STATE)?).map_err(|e| {
            PerceptionError::CheckpointFile {
                file: path(STATE),
                reason: e.to_string(),
            }
        })?;
        self.model = modbytes::module_from_bytes(self.model.clone(), loaded.file(MODEL)?)
            .map_err(record_error(&path(MODEL)))?;
        let template = std::mem::replace(&mut self.optim, AdamConfig::new().init());
        self.optim = modbytes::optimizer_from_bytes(template, loaded.file(OPTIM)?)
            .map_err(record_error(&path(OPTIM)))?;
        self.step = state.step;
        Ok(())
    }
}

/// A record error about checkpoint file `file`.
fn record_error(file: &str) -> impl FnOnce(burn::store::RecordError) -> PerceptionError {
    let file = file.to_string();
    move |e| PerceptionError::CheckpointFile {
        file,
        reason: e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::config::LrDecay;

    /// A tiny model and a batch of constant images (no renderer needed).
    fn tiny() -> (Trainer, Batch) {
        tiny_with(None)
    }

    /// [`tiny`] with the learning-rate decay `lr_decay`.
    fn tiny_with(lr_decay: Option<LrDecay>) -> (Trainer, Batch) {
        let model = CmSvaeConfig {
            stem_filters: 4,
            block_filters: [4, 4, 4],
            encoder_hidden: 8,
            decoder_channels: 4,
            decoder_stages: 2,
            ..CmSvaeConfig::default()
        };
        let dims = Dims {
            cam_width: 64,
            cam_height: 32,
            target_width: 16,
            target_height: 8,
        };
        let train = TrainConfig {
            keep_checkpoints: 2,
            lr_decay,
            ..TrainConfig::default()
        };
        let device = Device::flex().autodiff();
        let poses = 2;
        let views = 2 * poses * 2 * dims.cam_width * dims.cam_height;
        let batch = Batch {
            poses,
            dims,
            low: vec![0.25; views],
            high: vec![0.5; views],
            targets: vec![0.75; poses * 3 * dims.target_width * dims.target_height],
            ids: vec![(0, 0), (0, 1)],
        };
        (Trainer::new(&model, &train, dims, &device), batch)
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("wingman-cmsvae-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    /// Checkpoints are the store's: CRC-checked, a corrupt newest one is skipped (and moved
    /// aside) in favour of the one before, retention keeps the newest, and the restored trainer
    /// continues exactly.
    #[test]
    fn checkpoints_verify_fall_back_and_keep_the_newest() {
        let dir = scratch("store");
        let store = Store::new(&dir);
        let (mut a, batch) = tiny();
        let mut saved = Vec::new();
        for _ in 0..3 {
            a.step(&batch);
            saved.push(a.save_checkpoint(&store).unwrap());
        }
        assert_eq!(store.steps(), vec![2, 3], "keep_checkpoints = 2");
        let next = a.step(&batch);
        std::fs::write(saved[2].join(MODEL), b"damaged").unwrap();
        let (mut b, _) = tiny();
        assert_eq!(b.load_latest(&store).unwrap(), Some(2));
        assert_eq!(
            store.steps(),
            vec![2],
            "the corrupt checkpoint is moved aside"
        );
        b.step(&batch);
        assert_eq!(
            b.step(&batch),
            next,
            "resumed from step 2, step 3 equals the original"
        );
        std::fs::write(saved[1].join(STATE), b"{}").unwrap();
        let (mut c, _) = tiny();
        let err = c.load_latest(&store).unwrap_err();
        assert!(
            err.is_bad_input() && err.to_string().contains("no valid checkpoint"),
            "{err}"
        );
        let (mut d, _) = tiny();
        assert_eq!(d.load_latest(&Store::new(scratch("empty"))).unwrap(), None);
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// The decay changes the updates from its start, not before.
    #[test]
    fn the_decay_acts_from_its_start_step() {
        let (mut plain, batch) = tiny();
        let (mut decayed, _) = tiny_with(Some(LrDecay {
            start: 2,
            steps: 1,
            final_lr: 1e-5,
        }));
        for step in 0..3 {
            assert_eq!(plain.step(&batch), decayed.step(&batch), "step {step}");
        }
        assert_ne!(
            plain.step(&batch),
            decayed.step(&batch),
            "the losses after step 2's update, made at another learning rate"
        );
    }
}
