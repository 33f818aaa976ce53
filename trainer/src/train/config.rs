//! `TrainConfig`: the TOML of `trainer train` (`configs/shared_td3.toml`, ...). Every section has
//! defaults (the paper's settings where the paper gives them); unknown fields are rejected;
//! [`TrainConfig::validate`] names the offending field and what is allowed.

use crate::config::load_valid;
use crate::perception::config::validate_env_and_renderer;
use crate::rl::device::DeviceKind;
use crate::rl::shared_td3::{LearnerConfig, SharedTd3Config};
use envsim::EnvConfig;
use envsim::validation::Protocol;
use renderer::RendererConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The whole training run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub run: RunConfig,
    /// The vector env (`[env]`, `[env.pilot]`, ...): 24 envs, 900-step epochs by default.
    pub env: EnvConfig,
    /// The low-fidelity renderer of the policy loop.
    pub renderer: RendererConfig,
    pub perception: PerceptionLink,
    /// `[learner]`: Shared-TD3 and its ablations (the paper's values by default; see
    /// `rl::shared_td3`).
    pub learner: LearnerConfig,
    pub replay: ReplaySettings,
    pub exploration: OuConfig,
    pub checkpoint: CheckpointConfig,
    pub log: LogConfig,
    pub eval: EvalConfig,
}

/// How collection and learning are scheduled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// The paper's loop: collect one epoch, then as many updates as it gave transitions.
    #[default]
    Synchronous,
    /// Collect epoch `k + 1` with the policy of the end of epoch `k` on another thread while the
    /// learner runs epoch `k`'s updates; the same update-to-data ratio, deterministic.
    Overlapped,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Self::Synchronous => "synchronous",
            Self::Overlapped => "overlapped",
        }
    }
}

/// `[run]`: seeds, length and schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Seeds everything: env episodes and pilot populations, exploration noise, network
    /// initialisation, replay sampling, target-policy noise.
    pub seed: u64,
    /// Epochs to collect (0: no limit).
    pub epochs: u64,
    /// Stop once the learner has done this many iterations (0: no limit; paper: 4 M).
    pub max_iterations: u64,
    pub mode: Mode,
    /// The learner's burn backend (`flex` CPU; `wgpu`/`cuda` need the cargo features).
    pub device: DeviceKind,
    /// Update iterations per collected transition (paper: 1).
    pub update_to_data: f64,
    /// Transitions the replay must hold before the first update phase; epochs before that add
    /// no iterations.
    pub learning_starts: usize,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            epochs: 0,
            max_iterations: 4_000_000,
            mode: Mode::Synchronous,
            device: DeviceKind::Flex,
            update_to_data: 1.0,
            learning_starts: 1_000,
        }
    }
}

/// `[perception]`: the frozen CM-SVAE encoder (a directory written by `trainer perception`).
/// `trainer train` copies it into the run directory, so a resumed run never depends on it. A
/// relative path is relative to the config file's directory; the default is the committed
/// encoder of the workspace the binary was built from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionLink {
    pub encoder: PathBuf,
    /// A diagnostic, never a recipe: in place of the encoder's latent, the actor, critics and
    /// Temporal-Encoder see what perfect perception would report
    /// (`envsim::camera::CameraRig::true_view`: the platforms in view, their body-frame
    /// position and full yaw), and nothing is rendered. It measures how much of an
    /// assistant's shortfall is perception's.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub privileged: bool,
}

impl Default for PerceptionLink {
    fn default() -> Self {
        Self {
            encoder: crate::config::installed("assets/perception/encoder"),
            privileged: false,
        }
    }
}

/// `[replay]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplaySettings {
    /// Steps kept per env stream (ring); 24 x 50 000 x 581 B = 0.7 GB.
    pub capacity_per_stream: usize,
}

impl Default for ReplaySettings {
    fn default() -> Self {
        Self {
            capacity_per_stream: 50_000,
        }
    }
}

/// `[exploration]`: Ornstein-Uhlenbeck noise added to the actor's 7 outputs,
/// `x += theta (0 - x) dt + sigma_e sqrt(dt) N(0, 1)`, reset at each episode start, with
/// `sigma_e = max(sigma_min, sigma * decay^e)` in epoch `e`. The paper names the process and the
/// per-epoch decay but not the constants; these are the usual DDPG values.
///
/// Two scales shape the noise **[ours]**, both 1 by default (the same noise everywhere):
/// env `i` of `N` explores with `sigma_e * (env_scale_min + (1 - env_scale_min) i / (N - 1))`,
/// so that with `env_scale_min < 1` some envs fly nearly the policy itself (a landing needs the
/// UAV at rest, which strong noise on the velocity prevents); and the photo and light outputs
/// get `discrete_scale` times the noise of the motion outputs (a noisy photo output fires
/// captures nobody asked for, each a failed capture). Instead, with `discrete_flip` > 0, each
/// of the photo and light outputs is switched to its opposite on a step with that probability,
/// so that the critics see what a capture or a light does where the policy would not show one.
///
/// With `guide_envs = k > 0` **[ours]**, envs `0 .. k` (the least noisy ones) fly the
/// privileged scripted guide (`envsim::guide`) instead of the actor, with the same noise on
/// top: their transitions show the critics what helping the pilot looks like. TD3 learns off
/// policy, so the critics' targets still take the learned actor's actions; evaluation always
/// flies the actor alone, and the guided envs' episodes stay out of the epoch's success
/// figures (`train/epoch`). `guide_reach_m` limits the guide to that horizontal distance from
/// the goal (it repeats the pilot farther away); unset, it acts everywhere. `guide_capture`
/// says when it captures on a pending photo request: `"on-request"` (at once) or `"in-view"`
/// (once the whole goal is in view with margin, where its green shows, out of its reach too).
/// Either way it captures a request still pending `guide_capture_deadline_steps` env steps
/// after it was made; unset, just before the pilot gives up (`env.pilot.photo_timeout_steps`).
/// With `guide_red` it shows red while the pilot heads for another platform within its reach
/// (`envsim::guide::Guide::with_red`), or within `guide_red_reach_m` of the goal where that is
/// set (`envsim::guide::Guide::with_red_reach`: beyond its reach red only slows the pilot).
/// The same guide is the actor step's prior with `learner.prior_target = "guide"`; a red
/// guide's prior reads the pilot's estimate from `s_C`, so it needs
/// `learner.critic_goal_estimate`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OuConfig {
    pub theta: f64,
    pub sigma: f64,
    pub dt: f64,
    pub decay: f64,
    pub sigma_min: f64,
    pub env_scale_min: f64,
    pub discrete_scale: f64,
    pub discrete_flip: f64,
    pub guide_envs: usize,
    pub guide_reach_m: Option<f32>,
    pub guide_capture: envsim::guide::GuideCapture,
    pub guide_capture_deadline_steps: Option<u32>,
    pub guide_red: bool,
    pub guide_red_reach_m: Option<f32>,
}

impl Default for OuConfig {
    fn default() -> Self {
        Self {
            theta: 0.15,
            sigma: 0.3,
            dt: 1.0,
            decay: 0.99,
            sigma_min: 0.02,
            env_scale_min: 1.0,
            discrete_scale: 1.0,
            discrete_flip: 0.0,
            guide_envs: 0,
            guide_reach_m: None,
            guide_capture: envsim::guide::GuideCapture::OnRequest,
            guide_capture_deadline_steps: None,
            guide_red: false,
            guide_red_reach_m: None,
        }
    }
}

impl OuConfig {
    /// The guide of guided envs and of the guide prior.
    pub fn guide(&self, env: &envsim::EnvConfig) -> envsim::guide::Guide {
        envsim::guide::GuideSettings {
            reach_m: self.guide_reach_m,
            capture: self.guide_capture,
            deadline_steps: self.guide_capture_deadline_steps,
            red: self.guide_red,
            red_reach_m: self.guide_red_reach_m,
        }
        .guide(env)
    }

    /// The noise scale of epoch `epoch`.
    pub fn sigma_at(&self, epoch: u64) -> f64 {
        let e = i32::try_from(epoch).unwrap_or(i32::MAX);
        (self.sigma * self.decay.powi(e)).max(self.sigma_min)
    }

    /// The factor on env `env`'s noise among `envs`.
    pub fn env_scale(&self, env: usize, envs: usize) -> f64 {
        if envs < 2 {
            return 1.0;
        }
        self.env_scale_min + (1.0 - self.env_scale_min) * env as f64 / (envs - 1) as f64
    }
}

/// `[checkpoint]`: when to write `checkpoints/<step>/` and how many to keep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// Every this many learner iterations (0: off).
    pub every_iterations: u64,
    /// Every this many minutes of wall time (0: off).
    pub every_minutes: f64,
    /// The newest checkpoints kept; older ones are deleted after a successful write.
    pub keep_last: usize,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self {
            every_iterations: 20_000,
            every_minutes: 30.0,
            keep_last: 3,
        }
    }
}

/// `[log]`: MCAP curves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// `train/update` averages over windows of this many iterations (and at each phase end).
    pub update_every: u64,
    /// Check every parameter for NaN/inf every this many iterations (losses: every iteration;
    /// parameters: also before every checkpoint).
    pub health_every: u64,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            update_every: 500,
            health_every: 1_000,
        }
    }
}

/// `[eval]`: evaluation during training, a reduced validation protocol flown between epochs
/// with the learner's current policy and by the pilot alone (logged on `eval/protocol`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Evaluate after every this many epochs' updates (0: never).
    pub every_epochs: u64,
    /// The betas flown (each with the protocol's six missions).
    pub betas: Vec<f32>,
    /// Seed base of the evaluation's pilots, apart from the final validation's (1000), so that
    /// tuning on these curves never sees the validation protocol's own episodes.
    pub seeds: u64,
    /// The skill bands' edges in beta (`trainer eval` reports every figure per band: novice
    /// below the first, skilled from the second on).
    #[serde(skip_serializing_if = "default_band_edges")]
    pub band_edges: [f32; 2],
}

fn default_band_edges(e: &[f32; 2]) -> bool {
    *e == crate::protocol::DEFAULT_BAND_EDGES
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            every_epochs: 10,
            betas: vec![0.1, 0.5, 0.9],
            seeds: 7_000,
            band_edges: crate::protocol::DEFAULT_BAND_EDGES,
        }
    }
}

/// The environment of a config file, for the commands that only fly it (`trainer baseline`,
/// `trainer bench env`, a reference assistant's `trainer eval`): the file is read and validated
/// as a training config, whose sections all have defaults, so a file of `[env]` alone works as
/// well as a training run's file (whose env is then the run's), and a typo anywhere in it is an
/// error.
pub fn load_env(file: Option<&Path>, overrides: &[String]) -> anyhow::Result<EnvConfig> {
    Ok(TrainConfig::load(file, overrides)?.env)
}

impl TrainConfig {
    /// The fields that hold paths (dotted).
    pub const PATHS: &'static [&'static str] = &["perception.encoder"];

    /// A training config: defaults, then `file`, then `overrides`, validated; errors name the
    /// file (or the override) and the field, and paths are anchored as [`crate::config`] says.
    pub fn load(file: Option<&Path>, overrides: &[String]) -> anyhow::Result<Self> {
        load_valid(file, overrides, Self::PATHS, Self::validate)
    }

    /// The policy runtime of these settings: the frozen encoder in `encoder_dir` checked
    /// against the env's cameras, the renderer, the learner's window length; `config_file` is
    /// where these settings were read from (for errors).
    pub fn open_acting(
        &self,
        encoder_dir: &std::path::Path,
        config_file: &std::path::Path,
    ) -> anyhow::Result<crate::runtime::Acting> {
        crate::runtime::open_acting(
            encoder_dir,
            &config_file.display().to_string(),
            &self.env,
            (!self.perception.privileged).then_some(&self.renderer),
            self.learner.seq_len,
        )
    }

    /// The learner's config for these settings.
    pub fn learner_config(&self) -> SharedTd3Config {
        SharedTd3Config::new()
            .with_d_critic(crate::records::critic_dim(
                self.learner.critic_goal_estimate,
            ))
            .with_learner(self.learner.clone())
            .with_seed(self.run.seed)
    }

    /// The first offending field and why, if any.
    pub fn validate(&self) -> Result<(), (String, String)> {
        validate_env_and_renderer(&self.env, &self.renderer)?;
        let err = |f: &str, why: &str| Err((f.to_string(), why.to_string()));
        let r = &self.run;
        if !(r.update_to_data.is_finite() && r.update_to_data > 0.0) {
            return err("run.update_to_data", "must be a positive number");
        }
        let l = &self.learner;
        l.validate()
            .map_err(|(field, why)| (format!("learner.{field}"), why))?;
        let cap = self.replay.capacity_per_stream;
        if cap < self.env.max_steps as usize || cap < l.seq_len {
            return err(
                "replay.capacity_per_stream",
                "must hold at least one whole episode (env.max_steps) and one window (learner.seq_len)",
            );
        }
        if self.env.max_steps < 2 {
            return err(
                "env.max_steps",
                "must be at least 2 for training (a transition needs a next state)",
            );
        }
        if r.learning_starts > cap * self.env.num_envs {
            return err(
                "run.learning_starts",
                "must not exceed what the replay holds (replay.capacity_per_stream x env.num_envs)",
            );
        }
        if r.learning_starts < l.batch_size {
            return err(
                "run.learning_starts",
                "must be at least learner.batch_size (the first batch needs that many transitions)",
            );
        }
        let o = &self.exploration;
        for (name, v) in [
            ("exploration.theta", o.theta),
            ("exploration.sigma", o.sigma),
            ("exploration.sigma_min", o.sigma_min),
            ("exploration.discrete_scale", o.discrete_scale),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return err(name, "must be a number >= 0");
            }
        }
        if !(0.0..=1.0).contains(&o.env_scale_min) {
            return err("exploration.env_scale_min", "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&o.discrete_flip) {
            return err(
                "exploration.discrete_flip",
                "must be a probability in [0, 1]",
            );
        }
        if o.guide_envs > self.env.num_envs {
            return err(
                "exploration.guide_envs",
                &format!("must be at most env.num_envs ({})", self.env.num_envs),
            );
        }
        if self.learner.prior_target == crate::rl::shared_td3::PriorTarget::Guide
            && self.learner.pilot_prior == 0.0
            && self.learner.pilot_prior_final.is_none_or(|w| w == 0.0)
        {
            return err(
                "learner.prior_target",
                "\"guide\" needs a prior weight: set learner.pilot_prior > 0",
            );
        }
        if o.guide_red
            && self.learner.prior_target == crate::rl::shared_td3::PriorTarget::Guide
            && !self.learner.critic_goal_estimate
        {
            return err(
                "exploration.guide_red",
                "the guide prior shows red only where s_C holds the pilot's estimate: set learner.critic_goal_estimate = true",
            );
        }
        if o.guide_reach_m.is_some_and(|r| !(r.is_finite() && r > 0.0)) {
            return err("exploration.guide_reach_m", "must be a positive number (m)");
        }
        if let Some(r) = o.guide_red_reach_m {
            if !o.guide_red {
                return err(
                    "exploration.guide_red_reach_m",
                    "is the reach of the guide's red: set exploration.guide_red = true",
                );
            }
            if !(r.is_finite() && r > 0.0) {
                return err(
                    "exploration.guide_red_reach_m",
                    "must be a positive number (m)",
                );
            }
        }
        if let Some(why) = o
            .guide_capture_deadline_steps
            .and_then(|k| envsim::guide::Guide::capture_deadline_error(&self.env, k))
        {
            return err("exploration.guide_capture_deadline_steps", &why);
        }
        if !(o.dt.is_finite() && o.dt > 0.0) {
            return err("exploration.dt", "must be a positive number");
        }
        if !(o.decay > 0.0 && o.decay <= 1.0) {
            return err("exploration.decay", "must be in (0, 1]");
        }
        let e = &self.eval;
        if e.every_epochs > 0 && e.betas.is_empty() {
            return err(
                "eval.betas",
                "must name at least one beta when eval.every_epochs > 0",
            );
        }
        if e.betas.iter().any(|b| !(0.0..=1.0).contains(b)) {
            return err("eval.betas", "every beta must be in [0, 1]");
        }
        let [lo, hi] = e.band_edges;
        if !(0.0 < lo && lo < hi && hi <= 1.0) {
            return err(
                "eval.band_edges",
                "must be two betas with 0 < first < second <= 1",
            );
        }
        let paper = Protocol::paper(Vec::new());
        if paper.clone().with_seeds(e.seeds).shares_pilots_with(&paper) {
            let seeds: Vec<u64> = paper.episode_seeds().collect();
            return err(
                "eval.seeds",
                &format!(
                    "must keep its pilots apart from the validation protocol's (seeds {} to {}): \
                     tune on other episodes",
                    seeds[0],
                    seeds[seeds.len() - 1]
                ),
            );
        }
        let c = &self.checkpoint;
        if c.keep_last == 0 {
            return err("checkpoint.keep_last", "must be at least 1");
        }
        if !(c.every_minutes.is_finite() && c.every_minutes >= 0.0) {
            return err("checkpoint.every_minutes", "must be a number >= 0 (0: off)");
        }
        if self.log.update_every == 0 || self.log.health_every == 0 {
            return err(
                "log.update_every",
                "update_every and health_every must be at least 1",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every training and perception config the repository ships loads and validates.
    #[test]
    fn shipped_configs_are_valid() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let mut checked = 0;
        for dir in [root.clone(), root.join("cpu")] {
            for entry in std::fs::read_dir(&dir).unwrap() {
                let path = entry.unwrap().path();
                if path.extension().is_none_or(|e| e != "toml") {
                    continue;
                }
                let name = path.file_name().unwrap().to_string_lossy().to_string();
                if name.starts_with("perception") {
                    load_valid(
                        Some(&path),
                        &[],
                        &[],
                        crate::perception::PerceptionConfig::validate,
                    )
                    .map(|_| ())
                } else {
                    let cfg = TrainConfig::load(Some(&path), &[]).unwrap();
                    assert!(
                        cfg.perception.encoder.join("encoder.json").is_file(),
                        "{}: its encoder {}",
                        path.display(),
                        cfg.perception.encoder.display()
                    );
                    Ok(())
                }
                .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                checked += 1;
            }
        }
        assert!(checked >= 9, "{checked} configs");
    }

    #[test]
    fn defaults_are_valid_and_the_papers() {
        let c = TrainConfig::default();
        c.validate().unwrap();
        assert_eq!(c.env.num_envs, 24);
        assert_eq!(c.learner.batch_size, 64);
        assert_eq!(c.learner.seq_len, 50);
        assert_eq!(c.run.mode, Mode::Synchronous);
    }

    #[test]
    fn validation_names_the_field() {
        let mut c = TrainConfig::default();
        c.learner.gamma = 1.5;
        assert_eq!(c.validate().unwrap_err().0, "learner.gamma");
        let mut c = TrainConfig::default();
        c.run.learning_starts = 3;
        assert_eq!(c.validate().unwrap_err().0, "run.learning_starts");
        let mut c = TrainConfig::default();
        c.replay.capacity_per_stream = 100;
        assert_eq!(c.validate().unwrap_err().0, "replay.capacity_per_stream");
        let mut c = TrainConfig::default();
        c.run.learning_starts = 24 * 50_000 + 1;
        assert_eq!(c.validate().unwrap_err().0, "run.learning_starts");
        let mut c = TrainConfig::default();
        c.env.num_envs = 0;
        assert!(c.validate().unwrap_err().0.starts_with("env."));
        let mut c = TrainConfig::default();
        c.exploration.guide_envs = c.env.num_envs + 1;
        assert_eq!(c.validate().unwrap_err().0, "exploration.guide_envs");
        let mut c = TrainConfig::default();
        c.exploration.guide_reach_m = Some(-1.0);
        assert_eq!(c.validate().unwrap_err().0, "exploration.guide_reach_m");
        let mut c = TrainConfig::default();
        c.exploration.guide_red_reach_m = Some(2.0);
        assert_eq!(c.validate().unwrap_err().0, "exploration.guide_red_reach_m");
        c.exploration.guide_red = true;
        c.exploration.guide_red_reach_m = Some(0.0);
        assert_eq!(c.validate().unwrap_err().0, "exploration.guide_red_reach_m");
        for k in [0, c.env.pilot.photo_timeout_steps] {
            let mut c = TrainConfig::default();
            c.exploration.guide_capture_deadline_steps = Some(k);
            let field = c.validate().unwrap_err().0;
            assert_eq!(field, "exploration.guide_capture_deadline_steps");
        }
        let mut c = TrainConfig::default();
        c.learner.prior_target = crate::rl::shared_td3::PriorTarget::Guide;
        assert_eq!(c.validate().unwrap_err().0, "learner.prior_target");
        c.learner.pilot_prior = 2.0;
        c.exploration.guide_red = true;
        assert_eq!(c.validate().unwrap_err().0, "exploration.guide_red");
        c.learner.critic_goal_estimate = true;
        assert_eq!(c.validate(), Ok(()));
        assert_eq!(c.learner_config().d_critic, 68);
        for seeds in [1000, 1003, 995] {
            let mut c = TrainConfig::default();
            c.eval.seeds = seeds;
            assert_eq!(c.validate().unwrap_err().0, "eval.seeds", "{seeds}");
        }
    }

    /// A file and overrides in a fresh directory: the env they resolve to, or the error's
    /// message (and that it is bad input).
    fn env_of(text: Option<&str>, overrides: &[&str]) -> Result<EnvConfig, String> {
        let dir = std::env::temp_dir().join(format!("wingman-env-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = text.map(|t| {
            let p = dir.join(format!("{:?}.toml", std::thread::current().id()));
            std::fs::write(&p, t).unwrap();
            p
        });
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        load_env(path.as_deref(), &overrides).map_err(|e| {
            assert_eq!(crate::error::exit_code(&e), 2, "{e:#}");
            format!("{e:#}")
        })
    }

    #[test]
    fn the_env_of_a_file() {
        let cfg = env_of(None, &["env.num_envs=8", "env.pilot.k_beta=20.5"]).unwrap();
        assert_eq!((cfg.num_envs, cfg.pilot.k_beta), (8, 20.5));
        assert_eq!(cfg.max_steps, EnvConfig::default().max_steps);
        let cfg = env_of(
            Some("[env.pilot]\nvalidation_feedback = \"ignores\"\n"),
            &[],
        )
        .unwrap();
        assert_eq!(
            cfg.pilot.validation_feedback,
            envsim::pilot::ValidationFeedback::Ignores
        );
        let cfg = env_of(Some("[run]\nseed = 3\n[env]\nnum_envs = 5\n"), &[]).unwrap();
        assert_eq!(cfg.num_envs, 5);
        for (text, field) in [
            ("[env]\nnum_envz = 3\n", "num_envz"),
            ("[env.pilot]\nk_beta = \"fast\"\n", "env.pilot.k_beta"),
            ("[env]\nnum_envs = 0\n", "env.num_envs"),
            (
                "[env.scene]\nwidth_range_m = [0.9, 0.4]\n",
                "env.scene.width_range_m",
            ),
            ("[learner]\ngamma = 1.5\n", "learner.gamma"),
            ("[runn]\nseed = 1\n", "runn"),
        ] {
            let msg = env_of(Some(text), &[]).unwrap_err();
            assert!(msg.contains(field), "`{msg}` should name `{field}`");
        }
    }

    #[test]
    fn noise_decays_to_its_floor() {
        let o = OuConfig::default();
        assert_eq!(o.sigma_at(0), 0.3);
        assert!((o.sigma_at(1) - 0.297).abs() < 1e-12);
        assert_eq!(o.sigma_at(10_000), o.sigma_min);
    }
}
