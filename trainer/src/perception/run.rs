//! A perception run, `trainer perception`'s whole path: generate (or reuse) the dataset, train
//! the CM-SVAE from the run directory's newest checkpoint, log the losses to MCAP, write the PNG
//! grid of inputs and reconstructions, export the encoder and probe it.
//!
//! The run directory ([`RunDir`], the only place that spells its layout):
//! - `config.toml`: the resolved config; a rerun must resolve to the same one, except that it
//!   may ask for another `train.steps` (it trains on to them from the newest checkpoint);
//! - `dataset/`: the dataset (unless the run is given another directory);
//! - `checkpoints/<step>/`: [`crate::checkpoint`]'s store of the model and the optimiser;
//! - `logs/seg-NNNN.mcap`: one per invocation; topics `perception/train` every `log_every`
//!   steps, `perception/eval` at checkpoints, `perception/grid` at the end;
//! - `grid.png`, `encoder/` (`encoder.bpk`, `encoder.json`).

use super::config::PerceptionConfig;
use super::dataset::{self, Batch, Loader, Manifest, PoseLabels, Records};
use super::encoder::{EncoderMeta, FrozenEncoder};
use super::error::{PerceptionError, Result};
use super::grid::{GridStats, write_grid};
use super::probe::{ProbeReport, probe};
use super::train::{StepStats, Trainer};
use crate::checkpoint::Store;
use crate::mcaplog::{Logger, next_segment};
use crate::progress::Progress;
use burn::module::Module;
use envsim::camera::CameraRig;
use renderer::Renderer;
use serde::Serialize;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

const CONFIG_FILE: &str = "config.toml";

/// A perception run directory (it need not exist yet).
#[derive(Clone, Debug)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The default of a config: `runs/perception-s<train.seed>`.
    pub fn default_for(cfg: &PerceptionConfig) -> Self {
        Self::new(format!("runs/perception-s{}", cfg.train.seed))
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn config(&self) -> PathBuf {
        self.root.join(CONFIG_FILE)
    }

    pub fn dataset(&self) -> PathBuf {
        self.root.join("dataset")
    }

    pub fn checkpoints(&self) -> Store {
        Store::new(self.root.join("checkpoints"))
    }

    pub fn logs(&self) -> PathBuf {
        self.root.join("logs")
    }

    pub fn grid(&self) -> PathBuf {
        self.root.join("grid.png")
    }

    pub fn encoder(&self) -> PathBuf {
        self.root.join("encoder")
    }

    /// Creates the directory and pins `cfg` in it: writes `config.toml`, or checks that the
    /// one there is `cfg` up to `train.steps`, and writes `cfg` there when its steps differ.
    pub fn pin(&self, cfg: &PerceptionConfig) -> Result<()> {
        let bad = |reason: String| PerceptionError::RunDir {
            path: self.root.clone(),
            reason,
        };
        std::fs::create_dir_all(&self.root).map_err(|e| bad(e.to_string()))?;
        let path = self.config();
        if let Ok(old) = std::fs::read_to_string(&path) {
            let old: PerceptionConfig =
                toml::from_str(&old).map_err(|e| bad(format!("{}: {e}", path.display())))?;
            let mut same_steps = old.clone();
            same_steps.train.steps = cfg.train.steps;
            if &same_steps != cfg {
                return Err(bad(format!(
                    "made with another config ({}; only train.steps may change); use a new run directory",
                    path.display()
                )));
            }
            if old.train.steps == cfg.train.steps {
                return Ok(());
            }
            tracing::info!(
                "{}: train.steps {} -> {}",
                path.display(),
                old.train.steps,
                cfg.train.steps
            );
        }
        let text = toml::to_string(cfg).expect("a perception config serialises");
        crate::fsio::write_atomic(&path, text.as_bytes()).map_err(|e| PerceptionError::Write {
            path,
            reason: format!("{e:#}"),
        })
    }
}

/// What a perception run reports.
#[derive(Debug, Serialize)]
pub struct RunSummary {
    pub run: String,
    pub dataset: String,
    pub records: usize,
    pub dataset_generated: bool,
    pub dataset_s: f64,
    pub resumed_from: Option<u64>,
    pub steps: u64,
    pub train_s: f64,
    pub s_per_step: f64,
    /// Mean training losses over the first and the last `log window` steps of this invocation.
    pub first: Option<StepStats>,
    pub last: Option<StepStats>,
    /// Evaluation (fixed batch, no training) before and after this invocation's steps.
    pub eval_before: StepStats,
    pub eval_after: StepStats,
    pub grid: GridStats,
    /// The latent probe of the exported encoder (`[probe]`, held-out scenes).
    pub probe: ProbeReport,
    pub grid_png: String,
    pub encoder: String,
    pub log: String,
}

/// Mean of a window of step figures.
fn mean_stats(w: &[StepStats]) -> Option<StepStats> {
    let n = w.len() as f32;
    let last = w.last()?;
    let m = |f: fn(&StepStats) -> f32| w.iter().map(f).sum::<f32>() / n;
    Some(StepStats {
        step: last.step,
        total: m(|s| s.total),
        gray: m(|s| s.gray),
        depth: m(|s| s.depth),
        seg: m(|s| s.seg),
        kl: m(|s| s.kl),
        sim: m(|s| s.sim),
        cos_matched: m(|s| s.cos_matched),
        cos_mismatched: m(|s| s.cos_mismatched),
        // Over the steps that had the term (a batch may hold no pose over a platform).
        pose: {
            let v: Vec<f32> = w.iter().filter_map(|s| s.pose).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32)
        },
    })
}

/// Reuses the dataset in `dir` if it is the one `cfg` describes (and passes its CRC checks),
/// else generates it. Returns the manifest and whether it was generated.
pub fn ensure_dataset(
    cfg: &PerceptionConfig,
    rig: &CameraRig,
    dir: &Path,
) -> Result<(Manifest, bool)> {
    if let Ok(m) = Manifest::read(dir)
        && m.made_by(cfg, rig)
        && m.verify(dir).is_ok()
    {
        tracing::info!(
            "reusing the dataset in {} ({} records)",
            dir.display(),
            m.records
        );
        return Ok((m, false));
    }
    let mut renderer = Renderer::new(&cfg.renderer, rig)?;
    tracing::info!(
        "generating {} scenes x {} poses into {} ({}, {})",
        cfg.dataset.scenes,
        cfg.dataset.poses_per_scene,
        dir.display(),
        renderer.adapter().name,
        renderer.adapter().backend
    );
    let mut progress = Progress::new("dataset scenes", cfg.dataset.scenes as u64);
    let m = dataset::generate(cfg, &mut renderer, dir, |done| progress.set(done as u64))?;
    progress.finish();
    Ok((m, true))
}

/// The fixed evaluation batch: `n` records spread evenly over the dataset, noise seed fixed.
fn eval_batch(records: &Records, cfg: &PerceptionConfig, n: usize) -> Result<Batch> {
    let total = records.len();
    let n = n.min(total).max(2.min(total));
    let idx: Vec<usize> = (0..n).map(|i| i * total / n).collect();
    records.batch(
        &idx,
        &cfg.renderer.noise,
        cfg.train.seed ^ 0xe7a1_0000,
        cfg.model.depth_max_m,
    )
}

/// The run's MCAP log, its errors as perception errors.
struct Log {
    logger: Logger,
    path: PathBuf,
}

impl Log {
    fn open(dir: &Path) -> Result<Self> {
        let path = next_segment(dir).map_err(|e| log_error(dir, e))?;
        let logger = Logger::new(&path).map_err(|e| log_error(&path, e))?;
        Ok(Self { logger, path })
    }

    fn error(&self, e: impl std::fmt::Display) -> PerceptionError {
        log_error(&self.path, e)
    }

    fn log(&mut self, topic: &str, step: u64, value: &impl Serialize) -> Result<()> {
        self.logger
            .log(topic, step, value)
            .map_err(|e| self.error(e))
    }

    fn flush(&mut self) -> Result<()> {
        self.logger.flush().map_err(|e| self.error(e))
    }

    fn finish(self) -> Result<PathBuf> {
        let path = self.path;
        self.logger.finish().map_err(|e| log_error(&path, e))?;
        Ok(path)
    }
}

fn log_error(path: &Path, e: impl std::fmt::Display) -> PerceptionError {
    PerceptionError::Log {
        path: path.to_path_buf(),
        reason: format!("{e:#}"),
    }
}

/// Runs `cfg` in `run`: the dataset in `run`'s `dataset/` or in `dataset_dir`, training up to
/// `train.steps` from the newest checkpoint, the grid, the encoder (also exported to `export`,
/// if given) and its probe. `trainer perception` pins the config first ([`RunDir::pin`]).
pub fn train(
    cfg: &PerceptionConfig,
    run: &RunDir,
    dataset_dir: Option<&Path>,
    export: Option<&Path>,
) -> Result<RunSummary> {
    let rig = CameraRig::new(&cfg.env.camera);
    let data_dir = dataset_dir.map_or_else(|| run.dataset(), Path::to_path_buf);
    let t0 = Instant::now();
    let (_, generated) = ensure_dataset(cfg, &rig, &data_dir)?;
    let dataset_s = t0.elapsed().as_secs_f64();
    let records = Arc::new(Records::open(&data_dir)?);
    let device = crate::rl::device::training_device(cfg.train.device, cfg.train.seed)
        .map_err(PerceptionError::Device)?;
    let dims = records.manifest.dims;
    let mut trainer = Trainer::new(&cfg.model, &cfg.train, dims, &device);
    if cfg.model.w_pose > 0.0 {
        trainer = trainer.with_pose_labels(PoseLabels::new(cfg));
    }
    let store = run.checkpoints();
    let resumed_from = trainer.load_latest(&store)?;
    if let Some(s) = resumed_from {
        tracing::info!("resuming from checkpoint step {s}");
    }
    let mut log = Log::open(&run.logs())?;
    let eval = eval_batch(&records, cfg, cfg.train.grid_poses.max(8))?;
    let eval_before = trainer.evaluate(&eval);
    log.log("perception/eval", trainer.step, &eval_before)?;
    let loader = Loader::new(
        records.clone(),
        cfg.train.batch,
        cfg.train.seed,
        trainer.step,
        cfg.renderer.noise.clone(),
        cfg.model.depth_max_m,
    );
    let start_step = trainer.step;
    let todo = cfg.train.steps.saturating_sub(start_step);
    let mut progress = Progress::new("perception steps", todo);
    let window = (cfg.train.log_every as usize).min(todo.max(1) as usize);
    let (mut first, mut recent) = (Vec::new(), VecDeque::new());
    let t1 = Instant::now();
    while trainer.step < cfg.train.steps {
        let batch = loader.next_batch()?;
        let s = trainer.step(&batch);
        if !s.total.is_finite() {
            return Err(PerceptionError::Diverged {
                step: s.step,
                loss: s.total,
            });
        }
        if first.len() < window {
            first.push(s.clone());
        }
        recent.push_back(s.clone());
        if recent.len() > window {
            recent.pop_front();
        }
        if s.step.is_multiple_of(cfg.train.log_every) {
            log.log("perception/train", s.step, &s)?;
        }
        if trainer.step.is_multiple_of(cfg.train.checkpoint_every) && trainer.step < cfg.train.steps
        {
            trainer.save_checkpoint(&store)?;
            log.log("perception/eval", trainer.step, &trainer.evaluate(&eval))?;
            log.flush()?;
        }
        progress.set(trainer.step - start_step);
    }
    progress.finish();
    drop(loader);
    let train_s = t1.elapsed().as_secs_f64();
    trainer.save_checkpoint(&store)?;
    let eval_after = trainer.evaluate(&eval);
    log.log("perception/eval", trainer.step, &eval_after)?;
    let grid_png = run.grid();
    let grid_batch = eval_batch(&records, cfg, cfg.train.grid_poses)?;
    let grid = write_grid(&trainer.model.valid(), &grid_batch, &grid_png)?;
    log.log("perception/grid", trainer.step, &grid)?;
    let log_path = log.finish()?;
    let mut frozen = FrozenEncoder::new(
        trainer.model.encoder.clone(),
        EncoderMeta {
            model: cfg.model.clone(),
            dims,
            steps: trainer.step,
            dataset_seed: cfg.dataset.seed,
        },
    );
    let enc_dir = run.encoder();
    frozen.save(&enc_dir)?;
    if let Some(dir) = export {
        frozen.save(dir)?;
    }
    let mut renderer = Renderer::new(&cfg.renderer, &rig)?;
    let probe = probe(cfg, &mut frozen, &mut renderer)?;
    let done = trainer.step - start_step;
    Ok(RunSummary {
        run: run.root().display().to_string(),
        dataset: data_dir.display().to_string(),
        records: records.len(),
        dataset_generated: generated,
        dataset_s,
        resumed_from,
        steps: trainer.step,
        train_s,
        s_per_step: train_s / done.max(1) as f64,
        first: mean_stats(&first),
        last: mean_stats(recent.make_contiguous()),
        eval_before,
        eval_after,
        grid,
        probe,
        grid_png: grid_png.display().to_string(),
        encoder: enc_dir.display().to_string(),
        log: log_path.display().to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::{RunDir, train};
    use crate::perception::PerceptionConfig;
    use crate::perception::dataset::Records;
    use crate::perception::encoder::FrozenEncoder;
    use crate::perception::tests::{dims, shared_dataset, temp, tiny_config};
    use crate::perception::train::{Trainer, batch_tensors};
    use burn::prelude::*;
    use renderer::ImageBatch;

    /// A perception run's whole path on the tiny config: dataset reuse, training, checkpoint,
    /// resume, MCAP log, grid PNG and the exported encoder, which reloads to the same latents.
    #[test]
    fn a_run_trains_resumes_and_exports() {
        let mut cfg = tiny_config(8);
        cfg.train.steps = 4;
        cfg.train.checkpoint_every = 2;
        cfg.train.log_every = 1;
        let run = temp("cmd");
        let dir = RunDir::new(&run);
        let data = shared_dataset();
        let s = train(&cfg, &dir, Some(data), None).unwrap();
        assert!(!s.dataset_generated);
        assert_eq!((s.steps, s.resumed_from), (4, None));
        cfg.train.steps = 6;
        let s2 = train(&cfg, &dir, Some(data), None).unwrap();
        assert_eq!((s2.steps, s2.resumed_from), (6, Some(4)));
        let png = renderer::image_io::read_png(&run.join("grid.png")).unwrap();
        let d = dims(&cfg);
        assert_eq!(
            (png.width, png.height),
            (
                crate::perception::grid::COLUMNS * d.cam_width,
                4 * d.cam_height
            )
        );
        let msgs = crate::mcaplog::read_all(&run.join("logs/seg-0001.mcap")).unwrap();
        let train: Vec<_> = msgs
            .iter()
            .filter(|(t, _)| t == "perception/train")
            .collect();
        assert_eq!(train.len(), 2, "steps 4 and 5 of the resumed segment");
        assert_eq!(train[0].1["step"], 4);
        assert!(train[1].1["total"].as_f64().unwrap().is_finite());
        assert!(msgs.iter().any(|(t, _)| t == "perception/grid"));
        let device = Device::flex();
        let mut enc = FrozenEncoder::load(&run.join("encoder"), &device).unwrap();
        assert_eq!(enc.meta.steps, 6);
        let records = Records::open(data).unwrap();
        let b = records
            .batch(&[7, 8], &cfg.renderer.noise, 1, cfg.model.depth_max_m)
            .unwrap();
        let mut cams = ImageBatch::zeros(4, d.cam_height, d.cam_width);
        let px = d.cam_width * d.cam_height;
        for v in 0..4 {
            let gray = &b.low[v * 2 * px..v * 2 * px + px];
            let depth: Vec<f32> = b.low[v * 2 * px + px..(v + 1) * 2 * px]
                .iter()
                .map(|x| x * cfg.model.depth_max_m)
                .collect();
            cams.channel_mut(v, ImageBatch::GRAY).copy_from_slice(gray);
            cams.channel_mut(v, ImageBatch::DEPTH)
                .copy_from_slice(&depth);
        }
        let latents = enc.encode(&cams).unwrap();
        let dev = Device::flex();
        let mut trainer = Trainer::new(&cfg.model, &cfg.train, d, &dev.clone().autodiff());
        trainer.load_latest(&dir.checkpoints()).unwrap();
        let (low, _, _) = batch_tensors(&b, &dev);
        let want = trainer
            .model
            .valid()
            .encoder
            .forward(low)
            .0
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        for (x, y) in latents.iter().zip(&want) {
            assert!((x - y).abs() < 1e-4, "{x} vs {y}");
        }
        std::fs::remove_dir_all(run).unwrap();
    }

    /// A run directory keeps its config; a rerun may change `train.steps` only.
    #[test]
    fn a_run_directory_pins_its_config_but_its_steps() {
        let cfg = tiny_config(8);
        let run = temp("pin");
        let dir = RunDir::new(&run);
        dir.pin(&cfg).unwrap();
        dir.pin(&cfg).unwrap();
        let mut longer = cfg.clone();
        longer.train.steps += 10;
        dir.pin(&longer).unwrap();
        let text = std::fs::read_to_string(dir.config()).unwrap();
        let pinned: PerceptionConfig = toml::from_str(&text).unwrap();
        assert_eq!(pinned, longer, "the new steps are written");
        let mut other = longer.clone();
        other.train.lr *= 2.0;
        let err = dir.pin(&other).unwrap_err().to_string();
        assert!(err.contains("only train.steps may change"), "{err}");
        let pinned: PerceptionConfig =
            toml::from_str(&std::fs::read_to_string(dir.config()).unwrap()).unwrap();
        assert_eq!(pinned, longer, "a refused config leaves the pinned one");
        std::fs::remove_dir_all(run).unwrap();
    }
}
