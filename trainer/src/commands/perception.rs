//! `trainer perception --config FILE [--set key=value ...]`: generates (or reuses) the CM-SVAE
//! dataset, trains the CM-SVAE, checkpoints (resuming from the run directory's newest
//! checkpoint), logs losses to MCAP, writes the PNG grid of inputs and reconstructions and
//! exports the encoder for the policy loop.
//!
//! Run directory (`--run`, default `runs/perception-s<train.seed>`):
//! `config.toml` (the resolved config; a rerun must resolve to the same one), `dataset/`
//! (unless `--dataset` points elsewhere), `checkpoints/<step>/`, `logs/seg-NNNN.mcap`
//! (one per invocation; topics `perception/train` every `log_every` steps and
//! `perception/eval` at checkpoints), `grid.png`, `encoder/` (`encoder.bpk`, `encoder.json`).

use crate::error::bad_input;
use crate::mcaplog::{Logger, next_segment};
use crate::perception::PerceptionConfig;
use crate::perception::dataset::{self, Loader, Manifest, Records};
use crate::perception::encoder::{EncoderMeta, FrozenEncoder};
use crate::perception::grid::{GridStats, write_grid};
use crate::perception::probe::{ProbeReport, probe};
use crate::perception::train::{StepStats, Trainer};
use crate::progress::Progress;
use burn::module::Module;
use envsim::camera::CameraRig;
use renderer::Renderer;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// What `trainer perception` reports.
#[derive(Debug, Serialize)]
pub struct PerceptionSummary {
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
    })
}

/// Reuses the dataset in `dir` if it is the one `cfg` describes (and passes its CRC checks),
/// else generates it. Returns the manifest and whether it was generated.
pub fn ensure_dataset(
    cfg: &PerceptionConfig,
    rig: &CameraRig,
    dir: &Path,
) -> anyhow::Result<(Manifest, bool)> {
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
fn eval_batch(
    records: &Records,
    cfg: &PerceptionConfig,
    n: usize,
) -> anyhow::Result<dataset::Batch> {
    let total = records.len();
    let n = n.min(total).max(2.min(total));
    let idx: Vec<usize> = (0..n).map(|i| i * total / n).collect();
    Ok(records.batch(
        &idx,
        &cfg.renderer.noise,
        cfg.train.seed ^ 0xe7a1_0000,
        cfg.model.depth_max_m,
    )?)
}

/// Writes (or checks) `run/config.toml`.
fn pin_config(run: &Path, cfg: &PerceptionConfig) -> anyhow::Result<()> {
    let text = toml::to_string(cfg)?;
    let path = run.join("config.toml");
    if let Ok(old) = std::fs::read_to_string(&path) {
        let old: PerceptionConfig =
            toml::from_str(&old).map_err(|e| bad_input(format!("{}: {e}", path.display())))?;
        if &old != cfg {
            return Err(bad_input(format!(
                "run directory {} was made with another config ({}); use a new --run",
                run.display(),
                path.display()
            )));
        }
        return Ok(());
    }
    crate::fsio::write_atomic(&path, text.as_bytes())
}

/// `trainer perception`: `run` defaults to `runs/perception-s<train.seed>`.
pub fn run(
    cfg: &PerceptionConfig,
    run: Option<&Path>,
    dataset: Option<&Path>,
    export: Option<&Path>,
    json: bool,
) -> anyhow::Result<()> {
    let run = run.map_or_else(
        || PathBuf::from(format!("runs/perception-s{}", cfg.train.seed)),
        Path::to_path_buf,
    );
    std::fs::create_dir_all(&run)
        .map_err(|e| bad_input(format!("--run {}: {e}", run.display())))?;
    pin_config(&run, cfg)?;
    let summary = train_run(cfg, &run, dataset, export)?;
    eprintln!(
        "perception: {} steps ({:.2} s/step); loss {:.1} -> {:.1}; eval cos(mu, mu_bar) {:.3} -> {:.3} (mismatched poses {:.3}); grid {}; encoder {}\n{}",
        summary.steps,
        summary.s_per_step,
        summary.first.as_ref().map_or(f32::NAN, |s| s.total),
        summary.last.as_ref().map_or(f32::NAN, |s| s.total),
        summary.eval_before.cos_matched,
        summary.eval_after.cos_matched,
        summary.eval_after.cos_mismatched,
        summary.grid_png,
        summary.encoder,
        crate::perception::probe::describe(&summary.probe)
    );
    if json {
        crate::output::print_json_line(&summary)?;
    }
    Ok(())
}

/// What `trainer probe` reports: one probe per encoder, on the same poses.
#[derive(Debug, Serialize)]
pub struct ProbeSummary {
    pub encoders: Vec<ProbedEncoder>,
}

#[derive(Debug, Serialize)]
pub struct ProbedEncoder {
    pub encoder: String,
    /// Training steps of the CM-SVAE the encoder came from.
    pub steps: u64,
    #[serde(flatten)]
    pub report: ProbeReport,
}

/// `trainer probe ENCODER_DIR...`: the latent probe of `cfg.probe` for each encoder.
pub fn probe_encoders(cfg: &PerceptionConfig, dirs: &[PathBuf], json: bool) -> anyhow::Result<()> {
    let rig = CameraRig::new(&cfg.env.camera);
    let mut renderer = Renderer::new(&cfg.renderer, &rig)?;
    let device = crate::rl::device::plain_device(Default::default()).map_err(bad_input)?;
    let mut encoders = Vec::new();
    for dir in dirs {
        let mut enc = FrozenEncoder::load(dir, &device)?;
        if enc.meta.dims != crate::perception::config::Dims::of(&rig) {
            return Err(bad_input(format!(
                "{}: the encoder was trained on {:?}, the config's cameras are {:?}",
                dir.display(),
                enc.meta.dims,
                crate::perception::config::Dims::of(&rig)
            )));
        }
        let report = probe(cfg, &mut enc, &mut renderer)?;
        eprintln!(
            "{} ({} steps)\n{}",
            dir.display(),
            enc.meta.steps,
            crate::perception::probe::describe(&report)
        );
        encoders.push(ProbedEncoder {
            encoder: dir.display().to_string(),
            steps: enc.meta.steps,
            report,
        });
    }
    if json {
        crate::output::print_json_line(&ProbeSummary { encoders })?;
    }
    Ok(())
}

/// The whole command for a resolved config (also what the tests call).
pub fn train_run(
    cfg: &PerceptionConfig,
    run: &Path,
    dataset_dir: Option<&Path>,
    export: Option<&Path>,
) -> anyhow::Result<PerceptionSummary> {
    let rig = CameraRig::new(&cfg.env.camera);
    let data_dir = dataset_dir.map_or_else(|| run.join("dataset"), Path::to_path_buf);
    let t0 = Instant::now();
    let (_, generated) = ensure_dataset(cfg, &rig, &data_dir)?;
    let dataset_s = t0.elapsed().as_secs_f64();
    let records = Arc::new(Records::open(&data_dir)?);
    let device =
        crate::rl::device::training_device(cfg.train.device, cfg.train.seed).map_err(bad_input)?;
    let dims = records.manifest.dims;
    let mut trainer = Trainer::new(&cfg.model, &cfg.train, dims, &device);
    let ckpt_dir = run.join("checkpoints");
    let resumed_from = trainer.load_latest(&ckpt_dir)?;
    if let Some(s) = resumed_from {
        tracing::info!("resuming from checkpoint step {s}");
    }
    let log_path = next_segment(&run.join("logs"))?;
    let mut log = Logger::new(&log_path)?;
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
    let (mut first, mut recent) = (Vec::new(), std::collections::VecDeque::new());
    let t1 = Instant::now();
    while trainer.step < cfg.train.steps {
        let batch = loader.next_batch()?;
        let s = trainer.step(&batch);
        if !s.total.is_finite() {
            anyhow::bail!("perception: loss is {} at step {}", s.total, s.step);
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
            trainer.save_checkpoint(&ckpt_dir)?;
            log.log("perception/eval", trainer.step, &trainer.evaluate(&eval))?;
            log.flush()?;
        }
        progress.set(trainer.step - start_step);
    }
    progress.finish();
    drop(loader);
    let train_s = t1.elapsed().as_secs_f64();
    trainer.save_checkpoint(&ckpt_dir)?;
    let eval_after = trainer.evaluate(&eval);
    log.log("perception/eval", trainer.step, &eval_after)?;
    let grid_png = run.join("grid.png");
    let grid_batch = eval_batch(&records, cfg, cfg.train.grid_poses)?;
    let grid = write_grid(&trainer.model.valid(), &grid_batch, &grid_png)?;
    log.log("perception/grid", trainer.step, &grid)?;
    log.finish()?;
    let mut frozen = FrozenEncoder::new(
        trainer.model.encoder.clone(),
        EncoderMeta {
            model: cfg.model.clone(),
            dims,
            steps: trainer.step,
            dataset_seed: cfg.dataset.seed,
        },
    );
    let enc_dir = run.join("encoder");
    frozen.save(&enc_dir)?;
    if let Some(dir) = export {
        frozen.save(dir)?;
    }
    let mut renderer = Renderer::new(&cfg.renderer, &rig)?;
    let probe = probe(cfg, &mut frozen, &mut renderer)?;
    let done = trainer.step - start_step;
    Ok(PerceptionSummary {
        run: run.display().to_string(),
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
    use super::train_run;
    use crate::perception::dataset::Records;
    use crate::perception::encoder::FrozenEncoder;
    use crate::perception::tests::{dims, shared_dataset, temp, tiny_config};
    use crate::perception::train::{Trainer, batch_tensors};
    use burn::prelude::*;
    use renderer::ImageBatch;

    /// `trainer perception`'s whole path on the tiny config: dataset reuse, training, checkpoint,
    /// resume, MCAP log, grid PNG and the exported encoder, which reloads to the same latents.
    #[test]
    fn perception_command_trains_resumes_and_exports() {
        let mut cfg = tiny_config(8);
        cfg.train.steps = 4;
        cfg.train.checkpoint_every = 2;
        cfg.train.log_every = 1;
        let run = temp("cmd");
        let data = shared_dataset();
        let s = train_run(&cfg, &run, Some(data), None).unwrap();
        assert!(!s.dataset_generated);
        assert_eq!((s.steps, s.resumed_from), (4, None));
        cfg.train.steps = 6;
        let s2 = train_run(&cfg, &run, Some(data), None).unwrap();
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
        trainer.load_latest(&run.join("checkpoints")).unwrap();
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
}
