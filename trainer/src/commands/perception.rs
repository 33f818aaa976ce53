//! `trainer perception --config FILE [--set key=value ...]`: a perception run
//! ([`crate::perception::run`]: dataset, training, checkpoints, MCAP log, grid, the exported
//! encoder and its probe) in its run directory (`--run`, default `runs/perception-s<train.seed>`),
//! and `trainer probe ENCODER_DIR...`.

use crate::error::bad_input;
use crate::perception::PerceptionConfig;
use crate::perception::config::Dims;
use crate::perception::encoder::FrozenEncoder;
use crate::perception::probe::{ProbeReport, describe, probe};
use crate::perception::run::{RunDir, train};
use envsim::camera::CameraRig;
use renderer::Renderer;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// `trainer perception`: the run of `cfg` in `run`, which must have been made with `cfg` (or
/// be new).
pub fn run(
    cfg: &PerceptionConfig,
    run: &RunDir,
    dataset: Option<&Path>,
    export: Option<&Path>,
    json: bool,
) -> anyhow::Result<()> {
    run.pin(cfg)?;
    let summary = train(cfg, run, dataset, export)?;
    let pose = match (summary.eval_before.pose, summary.eval_after.pose) {
        (Some(b), Some(a)) => format!("; eval pose term {b:.3} -> {a:.3}"),
        _ => String::new(),
    };
    eprintln!(
        "perception: {} steps ({:.2} s/step); loss {:.1} -> {:.1}; eval cos(mu, mu_bar) {:.3} -> {:.3} (mismatched poses {:.3}){pose}; grid {}; encoder {}\n{}",
        summary.steps,
        summary.s_per_step,
        summary.first.as_ref().map_or(f32::NAN, |s| s.total),
        summary.last.as_ref().map_or(f32::NAN, |s| s.total),
        summary.eval_before.cos_matched,
        summary.eval_after.cos_matched,
        summary.eval_after.cos_mismatched,
        summary.grid_png,
        summary.encoder,
        describe(&summary.probe)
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
        if enc.meta.dims != Dims::of(&rig) {
            return Err(bad_input(format!(
                "{}: the encoder was trained on {:?}, the config's cameras are {:?}",
                dir.display(),
                enc.meta.dims,
                Dims::of(&rig)
            )));
        }
        let report = probe(cfg, &mut enc, &mut renderer)?;
        eprintln!(
            "{} ({} steps)\n{}",
            dir.display(),
            enc.meta.steps,
            describe(&report)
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
