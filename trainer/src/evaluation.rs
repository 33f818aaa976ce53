//! Evaluation: the paper's validation protocol flown twice on the same env config and seeds,
//! once with an assistant beside the simulated pilot and once by the pilot alone, so that every
//! assisted figure has its unassisted counterpart measured in the same command. The figures
//! are defined in `envsim::validation`.
//!
//! The assistants: a trained policy ([`PolicyAssistant`]: the actor of a checkpoint or of an
//! exported assistant, acting deterministically on the training perception: low-fidelity
//! cameras, the frozen encoder, `n`-lag windows), or a reference that checks the assisted
//! path itself ([`Reference`]). An exported assistant ([`AssistantDir`]) is what a trained
//! policy needs to fly and nothing else: the acting networks, the frozen encoder and the
//! resolved training config.

use crate::fsio::write_atomic;
use crate::rl::shared_td3::{Policy, SharedTd3};
use crate::train::acting::{ACT, Acting, EnvInput, push_lag};
use crate::train::config::TrainConfig;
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
}

impl Reference {
    pub fn name(self) -> &'static str {
        match self {
            Reference::None => "none",
            Reference::Mirror => "mirror",
            Reference::Zero => "zero",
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
