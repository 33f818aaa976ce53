//! Evaluation: the paper's validation protocol flown twice on the same env config and seeds,
//! once with an assistant beside the simulated pilot and once by the pilot alone, so that every
//! assisted figure has its unassisted counterpart measured in the same command. The figures
//! are defined in `envsim::validation`.
//!
//! The assistants: a trained policy ([`PolicyAssistant`]: the actor of a checkpoint or of an
//! exported assistant, acting deterministically on the training perception: low-fidelity
//! cameras, the frozen encoder, `n`-lag windows), or a reference that checks the assisted
//! path itself ([`Reference`]). [`evaluate_checkpoint`] flies a run directory's checkpoint and
//! writes the outputs ([`write_outputs`], [`EvalSummary`]) that `trainer eval` writes and a
//! sweep's final evaluation. An exported assistant ([`AssistantDir`]) is what a trained
//! policy needs to fly and nothing else: the acting networks, the frozen encoder and the
//! resolved training config.

use crate::fsio::write_atomic;
use crate::metrics::{EVAL_BETA_TOPIC, EVAL_SUMMARY_TOPIC, EvalBetaRecord, EvalSummaryRecord};
use crate::plot::{Line, Panel, write_plot};
use crate::protocol::{self, Figures, PaperFigures};
use crate::rl::shared_td3::{Policy, SharedTd3};
use crate::train::acting::{ACT, Acting, EnvInput, push_lag};
use crate::train::config::TrainConfig;
use crate::train::run_dir::RunDir;
use anyhow::Context;
use envsim::EnvConfig;
use envsim::EpisodeSpec;
use envsim::obs::{AssistantAction, LATENT_DIM, Observation};
use envsim::scene::Scene;
use envsim::validation::{self, Assistant, Mirror, Protocol, ValidationReport, Zero};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The reference assistants.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reference {
    /// No assistant: both flights are the pilot alone (`trainer baseline`'s figures).
    None,
    /// Repeats the pilot's own action ([`validation::Mirror`]).
    Mirror,
    /// No motion, no lights, no photo ([`validation::Zero`]).
    Zero,
    /// The privileged scripted guide ([`envsim::guide::Guide`]), acting everywhere: the upper
    /// reference.
    Guide,
}

impl Reference {
    pub fn name(self) -> &'static str {
        match self {
            Reference::None => "none",
            Reference::Mirror => "mirror",
            Reference::Zero => "zero",
            Reference::Guide => "guide",
        }
    }
}

/// A trained policy as a validation assistant.
pub struct PolicyAssistant {
    acting: Acting,
    policy: Policy,
    scenes: Vec<Option<Scene>>,
    windows: Vec<Vec<f32>>,
    prev_latent: Vec<[f32; LATENT_DIM]>,
    /// The first failure of a step (rendering, encoding): the protocol cannot fail, so the
    /// error waits here and is reported after the run.
    error: Option<anyhow::Error>,
}

impl PolicyAssistant {
    /// The policy acting through `acting` in up to `envs` envs at once.
    pub fn new(acting: Acting, policy: Policy, envs: usize) -> Self {
        Self {
            acting,
            policy,
            scenes: vec![None; envs],
            windows: vec![Vec::new(); envs],
            prev_latent: vec![[0.0; LATENT_DIM]; envs],
            error: None,
        }
    }

    /// Flies `policy` from now on.
    pub fn set_policy(&mut self, policy: Policy) {
        self.policy = policy;
    }

    /// The first error of a step, if any (the protocol's actions after it were zeros).
    pub fn take_error(&mut self) -> Option<anyhow::Error> {
        self.error.take()
    }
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

/// What flies beside the pilot in the assisted flight.
pub enum Flier<'a> {
    Policy(&'a mut PolicyAssistant),
    Reference(Reference),
}

/// Both flights of the protocol.
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub assisted: ValidationReport,
    pub unassisted: ValidationReport,
    pub assisted_seconds: f64,
    pub unassisted_seconds: f64,
    /// Flights flown: 2, or 1 for [`Reference::None`], whose assisted flight is the pilot alone.
    pub flights: usize,
}

impl Evaluation {
    /// Episodes flown and their wall time, over the flights flown.
    pub fn flown(&self) -> (u32, f64) {
        match self.flights {
            1 => (self.unassisted.episodes, self.unassisted_seconds),
            _ => (
                self.assisted.episodes + self.unassisted.episodes,
                self.assisted_seconds + self.unassisted_seconds,
            ),
        }
    }
}

/// Flights [`evaluate`] flies for `flier`.
pub fn flights(flier: &Flier<'_>) -> usize {
    match flier {
        Flier::Reference(Reference::None) => 1,
        _ => 2,
    }
}

/// One flight of the protocol; `progress(done)` after every finished episode.
pub fn fly(
    env: &EnvConfig,
    protocol: &Protocol,
    assistant: Option<&mut dyn Assistant>,
    progress: &mut dyn FnMut(usize),
) -> anyhow::Result<(ValidationReport, f64)> {
    let start = Instant::now();
    let report = validation::run(env, protocol, assistant, |done, _| progress(done))
        .map_err(|e| anyhow::anyhow!("field `env.{}`: {}", e.field, e.reason))?;
    Ok((report, start.elapsed().as_secs_f64()))
}

/// Flies `protocol` on `env` by the pilot alone, then with `flier` (unless it is
/// [`Reference::None`], whose flight is the same). `progress(done, total)` counts the episodes
/// of the flights flown ([`flights`] of them).
pub fn evaluate(
    env: &EnvConfig,
    protocol: &Protocol,
    flier: Flier<'_>,
    mut progress: impl FnMut(usize, usize),
) -> anyhow::Result<Evaluation> {
    let episodes = protocol.episodes();
    let flights = flights(&flier);
    let total = flights * episodes;
    let (unassisted, unassisted_seconds) = fly(env, protocol, None, &mut |d| progress(d, total))?;
    let mut tick = |d: usize| progress(episodes + d, total);
    let (assisted, assisted_seconds) = match flier {
        Flier::Policy(p) => {
            let flown = fly(env, protocol, Some(&mut *p), &mut tick)?;
            if let Some(e) = p.take_error() {
                return Err(e.context("the assistant failed during the validation protocol"));
            }
            flown
        }
        Flier::Reference(Reference::None) => (unassisted.clone(), unassisted_seconds),
        Flier::Reference(Reference::Mirror) => {
            fly(env, protocol, Some(&mut Mirror::new(env)), &mut tick)?
        }
        Flier::Reference(Reference::Zero) => fly(env, protocol, Some(&mut Zero), &mut tick)?,
        Flier::Reference(Reference::Guide) => fly(
            env,
            protocol,
            Some(&mut envsim::guide::Guide::new(env)),
            &mut tick,
        )?,
    };
    Ok(Evaluation {
        assisted,
        unassisted,
        assisted_seconds,
        unassisted_seconds,
        flights,
    })
}

/// `assistant.json` of an exported assistant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AssistantMeta {
    /// The learner variant (`shared-td3`, `no-temporal-decoder`, `standard-td3`).
    pub variant: String,
    /// Learner iterations behind the policy.
    pub iteration: u64,
    /// Where it was exported from: the run directory and the checkpoint step.
    pub run_dir: String,
    pub checkpoint: u64,
}

/// An exported assistant: `assistant.json`, `config.toml` (the run's resolved config),
/// `encoder/` (the frozen encoder) and the acting policy's networks
/// (`policy_encoder.bpk`, `policy_actor.bpk`). No replay, no optimiser state.
#[derive(Clone, Debug)]
pub struct AssistantDir {
    root: PathBuf,
}

impl AssistantDir {
    const META: &'static str = "assistant.json";
    const CONFIG: &'static str = "config.toml";

    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// Whether `dir` holds an exported assistant.
    pub fn is_assistant(dir: &Path) -> bool {
        dir.join(Self::META).is_file()
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn config(&self) -> PathBuf {
        self.root.join(Self::CONFIG)
    }

    pub fn encoder(&self) -> PathBuf {
        self.root.join("encoder")
    }

    /// Writes the assistant: every file atomically, `assistant.json` last (its presence marks
    /// a complete export).
    pub fn write(
        &self,
        cfg: &TrainConfig,
        policy: &Policy,
        encoder: &crate::perception::FrozenEncoder,
        meta: &AssistantMeta,
    ) -> anyhow::Result<()> {
        std::fs::create_dir_all(&self.root)
            .with_context(|| format!("creating {}", self.root.display()))?;
        let _ = std::fs::remove_file(self.root.join(Self::META));
        write_atomic(&self.config(), toml::to_string(cfg)?.as_bytes())?;
        encoder
            .save(&self.encoder())
            .with_context(|| format!("writing {}", self.encoder().display()))?;
        for (name, bytes) in policy.state_files()? {
            write_atomic(&self.root.join(name), &bytes)?;
        }
        write_atomic(
            &self.root.join(Self::META),
            serde_json::to_string_pretty(meta)?.as_bytes(),
        )
    }

    /// The assistant's metadata and resolved config (validated), and `overrides` (only
    /// `env.*`) applied to it.
    pub fn read(&self, overrides: &[String]) -> anyhow::Result<(AssistantMeta, TrainConfig)> {
        let meta_path = self.root.join(Self::META);
        let text = std::fs::read_to_string(&meta_path)
            .map_err(|e| crate::error::bad_input(format!("{}: {e}", meta_path.display())))?;
        let meta: AssistantMeta = serde_json::from_str(&text)
            .map_err(|e| crate::error::bad_input(format!("{}: {e}", meta_path.display())))?;
        let cfg =
            crate::config::load_valid(Some(&self.config()), overrides, TrainConfig::validate)?;
        Ok((meta, cfg))
    }

    /// The acting policy, on the plain device.
    pub fn policy(&self, cfg: &TrainConfig) -> anyhow::Result<Policy> {
        let device =
            crate::rl::device::plain_device(Default::default()).map_err(crate::error::bad_input)?;
        let mut policy = SharedTd3::new(cfg.learner_config(), &device).policy();
        // The policy's own table of files names them.
        let files: Vec<(String, Vec<u8>)> = policy
            .state_files()?
            .into_iter()
            .map(|(n, _)| {
                let path = self.root.join(&n);
                std::fs::read(&path)
                    .map(|b| (n, b))
                    .map_err(|e| crate::error::bad_input(format!("{}: {e}", path.display())))
            })
            .collect::<anyhow::Result<_>>()?;
        policy
            .load_state_files(|name| {
                files
                    .iter()
                    .find(|(n, _)| n == name)
                    .map(|(_, b)| b.as_slice())
                    .ok_or_else(|| crate::checkpoint::CheckpointError::Missing {
                        dir: self.root.clone(),
                        file: name.to_string(),
                        why: "not in the exported assistant".into(),
                    })
            })
            .map_err(|e| crate::error::bad_input(format!("{}: {e}", self.root.display())))?;
        Ok(policy)
    }
}

/// Where a trained policy came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PolicyOrigin {
    pub variant: String,
    pub iteration: u64,
    pub checkpoint: u64,
}

/// An evaluation's figures and what was flown: `trainer eval`'s `--json` line and
/// `summary.json`, which a sweep's final evaluation writes too and `trainer compare` reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// The assisted flight's figures, averaged over betas.
    pub landing_success: f32,
    pub inspection_success: f32,
    pub capture_request_ratio: Option<f32>,
    pub request_to_capture_steps: Option<f32>,
    /// The pilot alone on the same env config and seeds, measured in the same command.
    pub unassisted_landing_success: f32,
    pub unassisted_inspection_success: f32,
    /// The paper's unassisted pilot.
    pub paper_unassisted_landing_success: f32,
    pub paper_unassisted_inspection_success: f32,
    /// The paper's figures for the policy's variant (policies only).
    #[serde(flatten)]
    pub paper: Option<PaperFigures>,
    pub assistant: String,
    pub target: Option<String>,
    pub variant: Option<String>,
    pub iteration: Option<u64>,
    pub checkpoint: Option<u64>,
    /// How many betas were flown, and which.
    pub betas: usize,
    #[serde(default)]
    pub beta_values: Vec<f32>,
    pub episodes: u32,
    pub seconds: f64,
    pub assisted_seconds: f64,
    pub unassisted_seconds: f64,
    pub out: String,
    pub assisted: Figures,
    pub unassisted: Figures,
}

impl EvalSummary {
    /// The figures of `e`, flown on `protocol` by `assistant` (`policy` or a reference's
    /// name) of `target`; `trained` for a policy.
    pub fn new(
        assistant: &str,
        target: Option<String>,
        trained: Option<&PolicyOrigin>,
        protocol: &Protocol,
        e: &Evaluation,
        out: &Path,
    ) -> Self {
        let (assisted, unassisted) = (Figures::of(&e.assisted), Figures::of(&e.unassisted));
        let (episodes, seconds) = e.flown();
        Self {
            landing_success: assisted.landing.success,
            inspection_success: assisted.inspection.success,
            capture_request_ratio: assisted.capture_request_ratio,
            request_to_capture_steps: assisted.request_to_capture_steps,
            unassisted_landing_success: unassisted.landing.success,
            unassisted_inspection_success: unassisted.inspection.success,
            paper_unassisted_landing_success: protocol::PAPER_LANDING_SUCCESS,
            paper_unassisted_inspection_success: protocol::PAPER_INSPECTION_SUCCESS,
            paper: trained.and_then(|t| protocol::paper_figures(&t.variant)),
            assistant: assistant.into(),
            target,
            variant: trained.map(|t| t.variant.clone()),
            iteration: trained.map(|t| t.iteration),
            checkpoint: trained.map(|t| t.checkpoint),
            betas: protocol.betas.len(),
            beta_values: protocol.betas.clone(),
            episodes,
            seconds,
            assisted_seconds: e.assisted_seconds,
            unassisted_seconds: e.unassisted_seconds,
            out: out.display().to_string(),
            assisted,
            unassisted,
        }
    }

    /// Reads a `summary.json` of [`write_outputs`]; bad input naming the file otherwise.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| crate::error::bad_input(format!("{}: {e}", path.display())))?;
        serde_json::from_str(&text)
            .map_err(|e| crate::error::bad_input(format!("{}: {e}", path.display())))
    }
}

/// The summary's file name in an evaluation's output directory.
pub const SUMMARY_FILE: &str = "summary.json";

/// A checkpoint's acting policy (the learner's current actor) and where it came from
/// (default: the newest valid checkpoint).
pub fn checkpoint_policy(
    run: &RunDir,
    cfg: &TrainConfig,
    step: Option<u64>,
) -> anyhow::Result<(Policy, PolicyOrigin)> {
    let store = run.store();
    let loaded = match step {
        Some(step) => store
            .load(step)
            .map_err(|e| crate::error::bad_input(e.to_string()))?,
        None => {
            let (l, skipped) = store.load_newest_valid();
            for e in &skipped {
                tracing::warn!("skipping checkpoint: {e}");
            }
            l.ok_or_else(|| {
                crate::error::bad_input(format!(
                    "{}: no valid checkpoint to evaluate",
                    run.checkpoints().display()
                ))
            })?
        }
    };
    let device = crate::rl::device::training_device(cfg.run.device, cfg.run.seed)
        .map_err(crate::error::bad_input)?;
    let mut learner = SharedTd3::new(cfg.learner_config(), &device);
    learner
        .load_state_files(|name| loaded.file(name))
        .with_context(|| format!("loading the learner of {}", loaded.dir.display()))
        .map_err(|e| crate::error::bad_input(format!("{e:#}")))?;
    let origin = PolicyOrigin {
        variant: cfg.learner.variant.name().to_string(),
        iteration: learner.iteration(),
        checkpoint: loaded.step,
    };
    Ok((learner.policy(), origin))
}

/// The label of a trained policy in logs and plots.
pub fn policy_label(t: &PolicyOrigin) -> String {
    format!("{} after {} iterations", t.variant, t.iteration)
}

/// Flies `protocol` on the env of `cfg` (the run's config) with the policy of checkpoint
/// `step` of `run` beside the pilot, and by the pilot alone, and writes the outputs to `out`
/// ([`write_outputs`]).
pub fn evaluate_checkpoint(
    run: &RunDir,
    cfg: &TrainConfig,
    step: Option<u64>,
    protocol: &Protocol,
    out: &Path,
) -> anyhow::Result<EvalSummary> {
    let (policy, origin) = checkpoint_policy(run, cfg, step)?;
    let acting = crate::train::open_acting(&run.encoder(), &run.config(), cfg)?;
    let mut assistant = PolicyAssistant::new(acting, policy, cfg.env.num_envs);
    let label = policy_label(&origin);
    tracing::info!(
        "validation protocol, {label} and the pilot alone: {} missions x {} betas on {} envs",
        EpisodeSpec::validation_count(),
        protocol.betas.len(),
        cfg.env.num_envs
    );
    let flier = Flier::Policy(&mut assistant);
    let total = (flights(&flier) * protocol.episodes()) as u64;
    let mut progress = crate::progress::Progress::new("eval episodes", total);
    let e = evaluate(&cfg.env, protocol, flier, |done, _| {
        progress.set(done as u64)
    })?;
    progress.finish();
    std::fs::create_dir_all(out)
        .map_err(|err| crate::error::bad_input(format!("{}: {err}", out.display())))?;
    let target = Some(run.root().display().to_string());
    let summary = EvalSummary::new("policy", target, Some(&origin), protocol, &e, out);
    write_outputs(out, &e, &summary, &label)?;
    Ok(summary)
}

/// The outputs of an evaluation in `out`: `assisted.csv` and `unassisted.csv`, `eval.mcap`,
/// `success.png` and `summary.json`.
pub fn write_outputs(
    out: &Path,
    e: &Evaluation,
    summary: &EvalSummary,
    label: &str,
) -> anyhow::Result<()> {
    let write = |name: &str, bytes: &[u8]| {
        let path = out.join(name);
        write_atomic(&path, bytes)
            .map_err(|err| crate::error::bad_input(format!("{}: {err:#}", path.display())))
    };
    write("assisted.csv", protocol::csv(&e.assisted).as_bytes())?;
    write("unassisted.csv", protocol::csv(&e.unassisted).as_bytes())?;
    let mut log = crate::mcaplog::Logger::new(&out.join("eval.mcap"))?;
    for (flight, report) in [("assisted", &e.assisted), ("unassisted", &e.unassisted)] {
        for (i, b) in report.per_beta.iter().enumerate() {
            let record = EvalBetaRecord::of(flight, b);
            log.log(EVAL_BETA_TOPIC, i as u64, &record)?;
        }
    }
    log.log(
        EVAL_SUMMARY_TOPIC,
        0,
        &EvalSummaryRecord::of(&summary.assisted, &summary.unassisted),
    )?;
    log.finish()?;
    write_plot(&out.join("success.png"), &success_panels(e, summary, label))?;
    // Last: its presence marks a complete evaluation.
    write(
        SUMMARY_FILE,
        serde_json::to_string_pretty(summary)?.as_bytes(),
    )
}

/// Success against beta, as the paper's ablation figure: the assisted and unassisted flights,
/// the paper's averages as flat reference lines.
fn success_panels(e: &Evaluation, s: &EvalSummary, label: &str) -> Vec<Panel> {
    let curve = |r: &ValidationReport, f: fn(&validation::BetaResult) -> f32| {
        r.per_beta
            .iter()
            .map(|b| (b.beta as f64, 100.0 * f(b) as f64))
            .collect::<Vec<_>>()
    };
    let flat = |y: f32| vec![(0.0, 100.0 * y as f64), (1.0, 100.0 * y as f64)];
    let panel = |title: &'static str,
                 f: fn(&validation::BetaResult) -> f32,
                 paper: Option<f32>,
                 paper_alone: f32| {
        let mut lines: Vec<Line> = vec![
            (format!("assisted ({label})"), curve(&e.assisted, f)),
            ("pilot alone".into(), curve(&e.unassisted, f)),
        ];
        if let Some(p) = paper {
            lines.push((
                format!("paper: assisted average {:.1} %", 100.0 * p),
                flat(p),
            ));
        }
        lines.push((
            format!("paper: pilot alone average {:.1} %", 100.0 * paper_alone),
            flat(paper_alone),
        ));
        Panel {
            y_range: Some((0.0, 100.0)),
            ..Panel::new(title, "beta (pilot skill)", "success rate, %", lines)
        }
    };
    vec![
        panel(
            "landing success",
            |b| b.landing_rate(),
            s.paper.map(|p| p.paper_landing_success),
            protocol::PAPER_LANDING_SUCCESS,
        ),
        panel(
            "inspection success",
            |b| b.inspection_rate(),
            s.paper.map(|p| p.paper_inspection_success),
            protocol::PAPER_INSPECTION_SUCCESS,
        ),
    ]
}
