//! CM-SVAE training: one Adam step per mini-batch, checkpoints that resume exactly.

use super::config::{CmSvaeConfig, TrainConfig};
use super::dataset::{Batch, Dims};
use super::model::{CmSvae, Losses, loss};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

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

/// Checkpoint directory of `step` under `dir`.
pub fn checkpoint_dir(dir: &Path, step: u64) -> PathBuf {
    dir.join(format!("step-{step:08}"))
}

/// Steps of the complete checkpoints under `dir` (those with `state.json`), ascending.
pub fn checkpoint_steps(dir: &Path) -> Vec<u64> {
    let mut steps: Vec<u64> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let step = name.strip_prefix("step-")?.parse().ok()?;
            e.path().join("state.json").exists().then_some(step)
        })
        .collect();
    steps.sort_unstable();
    steps
}

/// Which of the checkpoint `steps` to delete to keep the newest `keep`.
pub fn retention(steps: &[u64], keep: usize) -> Vec<u64> {
    let mut s = steps.to_vec();
    s.sort_unstable();
    s.truncate(s.len().saturating_sub(keep));
    s
}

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
        }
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
        let l = loss(&self.model_cfg, &fwd, targets);
        let total = scalar(l.total.clone());
        let grads = l.total.backward();
        let grads = GradientsParams::from_grads(grads, &self.model);
        self.model = self
            .optim
            .step(self.train_cfg.lr, self.model.clone(), grads);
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
        let l = loss(&self.model_cfg, &fwd, targets);
        StepStats::of(self.step, scalar(l.total.clone()), &l)
    }

    /// Writes `dir/step-NNNNNNNN/{model,optim}.bpk` and, last, `state.json`, each atomically,
    /// then deletes the oldest checkpoints beyond `keep_checkpoints`.
    pub fn save_checkpoint(&self, dir: &Path) -> anyhow::Result<PathBuf> {
        let d = checkpoint_dir(dir, self.step);
        std::fs::create_dir_all(&d)?;
        let model = self.model.clone().into_record().into_bytes()?;
        crate::fsio::write_atomic(&d.join("model.bpk"), &model)?;
        let optim = self.optim.into_bytes()?;
        crate::fsio::write_atomic(&d.join("optim.bpk"), &optim)?;
        crate::fsio::write_atomic(
            &d.join("state.json"),
            serde_json::to_string(&State { step: self.step })?.as_bytes(),
        )?;
        for old in retention(&checkpoint_steps(dir), self.train_cfg.keep_checkpoints) {
            std::fs::remove_dir_all(checkpoint_dir(dir, old))?;
        }
        Ok(d)
    }

    /// Restores the newest complete checkpoint under `dir`; returns its step (None: none there).
    pub fn load_latest(&mut self, dir: &Path) -> anyhow::Result<Option<u64>> {
        let Some(&step) = checkpoint_steps(dir).last() else {
            return Ok(None);
        };
        let d = checkpoint_dir(dir, step);
        let state: State = serde_json::from_str(&std::fs::read_to_string(d.join("state.json"))?)?;
        let record =
            ModuleRecord::from_bytes(Bytes::from_bytes_vec(std::fs::read(d.join("model.bpk"))?))?;
        self.model = self.model.clone().try_load_record(record)?;
        let optim = std::mem::replace(&mut self.optim, AdamConfig::new().init());
        self.optim =
            optim.from_bytes(Bytes::from_bytes_vec(std::fs::read(d.join("optim.bpk"))?))?;
        self.step = state.step;
        Ok(Some(step))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retention_keeps_the_newest() {
        assert_eq!(retention(&[30, 10, 20, 40], 2), vec![10, 20]);
        assert_eq!(retention(&[10], 3), Vec::<u64>::new());
        assert_eq!(retention(&[], 1), Vec::<u64>::new());
    }
}
