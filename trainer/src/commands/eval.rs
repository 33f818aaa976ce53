//! `trainer eval RUN_DIR`: the paper's simulated validation protocol (its Model Training
//! Results: six fixed missions, each flown for every beta in 0.00..=1.00 with
//! alpha = Psi = Phi = 0.5) with the assistant of a training checkpoint flying beside the
//! simulated pilot: the learner's current
//! actor, acting deterministically (no exploration noise) on the same perception as in training
//! (low-fidelity cameras, the run's frozen encoder, `n`-lag windows). The run's env config is
//! used as it is, episode limit included. Compare with `trainer baseline` (the unassisted pilot).

use crate::error::bad_input;
use crate::rl::shared_td3::{Policy, SharedTd3};
use crate::train::acting::{ACT, Acting, EnvInput, push_lag};
use crate::train::config::TrainConfig;
use crate::train::run_dir::RunDir;
use anyhow::Context;
use envsim::EpisodeSpec;
use envsim::obs::{AssistantAction, LATENT_DIM, Observation};
use envsim::scene::Scene;
use envsim::validation::{self, Assistant};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Serialize)]
struct Summary {
    run_dir: String,
    checkpoint: String,
    variant: &'static str,
    iteration: u64,
    landing_success: f32,
    inspection_success: f32,
    /// The paper's unassisted pilot, for comparison (`trainer baseline` reproduces it).
    unassisted_landing_success: f32,
    unassisted_inspection_success: f32,
    betas: usize,
    episodes: u32,
    env_steps: u64,
    seconds: f64,
    csv: String,
}

/// The policy of a checkpoint as a validation assistant.
struct PolicyAssistant {
    acting: Acting,
    policy: Policy,
    scenes: Vec<Option<Scene>>,
    windows: Vec<Vec<f32>>,
    prev_latent: Vec<[f32; LATENT_DIM]>,
    /// The first failure of a step (rendering, encoding): the protocol cannot fail, so the
    /// error waits here and is reported after the run.
    error: Option<anyhow::Error>,
}

impl Assistant for PolicyAssistant {
    fn begin_episode(&mut self, slot: usize, spec: &EpisodeSpec) {
        self.scenes[slot] = Some(spec.scene.clone());
        self.windows[slot].clear();
        self.prev_latent[slot] = [0.0; LATENT_DIM];
    }

    fn act(&mut self, obs: &[Observation]) -> Vec<AssistantAction> {
        let mut actions = vec![AssistantAction::default(); obs.len()];
        if self.error.is_some() {
            return actions;
        }
        let slots: Vec<usize> = (0..obs.len())
            .filter(|&i| self.scenes[i].is_some())
            .collect();
        let inputs: Vec<EnvInput> = slots
            .iter()
            .map(|&i| EnvInput {
                scene: self.scenes[i].as_ref().expect("filtered"),
                obs: &obs[i],
                window: &self.windows[i],
                prev_latent: &self.prev_latent[i],
                appearance_seed: i as u64,
            })
            .collect();
        let acted = match self.acting.act(&self.policy, &inputs) {
            Ok(a) => a,
            Err(e) => {
                self.error = Some(e);
                return actions;
            }
        };
        let n = self.acting.seq_len();
        for (row, &i) in slots.iter().enumerate() {
            push_lag(&mut self.windows[i], &acted.records[row].lag, n);
            self.prev_latent[i] = acted.latents[row];
            actions[i] = AssistantAction::from_slice(&acted.actions[row * ACT..(row + 1) * ACT]);
        }
        actions
    }
}

/// What to evaluate (`trainer eval`'s options).
#[derive(Debug, Clone)]
pub struct EvalRequest {
    pub run_dir: PathBuf,
    pub checkpoint: Option<u64>,
    pub beta_step: f32,
    pub out: Option<PathBuf>,
    pub overrides: Vec<String>,
    pub json: bool,
}

pub fn run(args: &EvalRequest) -> anyhow::Result<()> {
    let betas = crate::protocol::betas(args.beta_step).map_err(bad_input)?;
    let run = RunDir::existing(&args.run_dir)?;
    crate::config::only_keys(
        &args.overrides,
        &["env."],
        "eval may change only env.* (the learner is the checkpoint's)",
    )?;
    let cfg: TrainConfig =
        crate::config::load_valid(Some(&run.config()), &args.overrides, TrainConfig::validate)?;
    let store = run.store();
    let loaded = match args.checkpoint {
        Some(step) => store.load(step).map_err(|e| bad_input(e.to_string()))?,
        None => {
            let (l, skipped) = store.load_newest_valid();
            for e in &skipped {
                tracing::warn!("skipping checkpoint: {e}");
            }
            l.ok_or_else(|| {
                bad_input(format!(
                    "{}: no valid checkpoint to evaluate",
                    run.checkpoints().display()
                ))
            })?
        }
    };
    let device =
        crate::rl::device::training_device(cfg.run.device, cfg.run.seed).map_err(bad_input)?;
    let mut learner = SharedTd3::new(cfg.learner_config(), &device);
    learner
        .load_state_files(|name| loaded.file(name))
        .with_context(|| format!("loading the learner of {}", loaded.dir.display()))
        .map_err(|e| bad_input(format!("{e:#}")))?;
    let n = cfg.env.num_envs;
    let mut assistant = PolicyAssistant {
        acting: crate::train::open_acting(&run, &cfg)?,
        policy: learner.policy(),
        scenes: vec![None; n],
        windows: vec![Vec::new(); n],
        prev_latent: vec![[0.0; LATENT_DIM]; n],
        error: None,
    };

    let total = betas.len() * EpisodeSpec::validation_count();
    tracing::info!(
        "validation protocol with the assistant of {}: {} missions x {} betas on {} envs",
        loaded.dir.display(),
        EpisodeSpec::validation_count(),
        betas.len(),
        n
    );
    let start = Instant::now();
    let mut progress = crate::progress::Progress::new("eval episodes", total as u64);
    let report = validation::run(
        &cfg.env,
        &validation::Protocol::paper(betas.clone()),
        Some(&mut assistant),
        |done, _| progress.set(done as u64),
    )
    .map_err(|e| bad_input(format!("field `env.{}`: {}", e.field, e.reason)))?;
    progress.finish();
    if let Some(e) = assistant.error.take() {
        return Err(e.context("the assistant failed during the validation protocol"));
    }
    let seconds = start.elapsed().as_secs_f64();
    let csv_path = args
        .out
        .clone()
        .unwrap_or_else(|| run.eval_csv(loaded.step));
    if let Some(parent) = csv_path.parent() {
        std::fs::create_dir_all(parent)
            .map_err(|e| bad_input(format!("{}: {e}", parent.display())))?;
    }
    crate::fsio::write_atomic(&csv_path, crate::protocol::csv(&report).as_bytes())
        .map_err(|e| bad_input(format!("{}: {e:#}", csv_path.display())))?;
    let summary = Summary {
        run_dir: args.run_dir.display().to_string(),
        checkpoint: loaded.dir.display().to_string(),
        variant: cfg.learner.variant.name(),
        iteration: learner.iteration(),
        landing_success: report.landing_success,
        inspection_success: report.inspection_success,
        unassisted_landing_success: crate::protocol::PAPER_LANDING_SUCCESS,
        unassisted_inspection_success: crate::protocol::PAPER_INSPECTION_SUCCESS,
        betas: betas.len(),
        episodes: report.episodes,
        env_steps: report.env_steps,
        seconds,
        csv: csv_path.display().to_string(),
    };
    eprintln!(
        "assisted ({} after {} iterations) over {} betas: landing {:.1} %, inspection {:.1} % (unassisted, paper: 48.8 % and 22.6 %); {} episodes in {:.1} s; per beta in {}",
        summary.variant,
        summary.iteration,
        summary.betas,
        100.0 * summary.landing_success,
        100.0 * summary.inspection_success,
        summary.episodes,
        seconds,
        summary.csv
    );
    if args.json {
        crate::output::print_json_line(&summary)?;
    }
    Ok(())
}
