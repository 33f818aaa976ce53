//! The learner's configuration: the variant of the ablation study, the user-facing settings (a
//! training config's `[learner]` section, [`LearnerConfig`]), and the dimensions and decoder
//! targets that the observation layout fixes ([`SharedTd3Config`]).

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::rl::models::TemporalEncoderConfig;
use crate::rl::replay::ReplayConfig;

/// What the actor step's prior pulls the actor toward **[ours]**.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PriorTarget {
    /// The action that repeats the pilot.
    Pilot,
    /// The batch's own prior actions (`Batch::prior`), which the training loop fills with the
    /// privileged guide's action on each sampled state (`envsim::guide`); batches without
    /// them fall back to the pilot.
    Guide,
}

/// Which algorithm of the ablation study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    SharedTd3,
    NoTemporalDecoder,
    StandardTd3,
}

impl Variant {
    pub const ALL: [Variant; 3] = [Self::SharedTd3, Self::NoTemporalDecoder, Self::StandardTd3];

    pub fn name(self) -> &'static str {
        match self {
            Self::SharedTd3 => "shared-td3",
            Self::NoTemporalDecoder => "no-temporal-decoder",
            Self::StandardTd3 => "standard-td3",
        }
    }

    pub(crate) fn has_decoder(self) -> bool {
        self == Self::SharedTd3
    }
}

impl std::str::FromStr for Variant {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| {
                format!("unknown variant `{s}` (shared-td3, no-temporal-decoder, standard-td3)")
            })
    }
}

/// Loss of one group of decoder targets.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetLoss {
    /// Squared error.
    Mse,
    /// Binary cross-entropy on a logit output (0/1 targets).
    Bce,
}

/// A contiguous group of decoder targets, its loss and its weight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecoderTarget {
    pub name: String,
    pub width: usize,
    pub loss: TargetLoss,
    pub weight: f64,
}

/// The paper's decoder targets and weights (appendix B): linear velocity, angular velocity,
/// outstanding capture time (MSE; 1.0, 1.0, 5.0), red and green state (BCE; 1.5, 1.5).
pub fn paper_decoder_targets() -> Vec<DecoderTarget> {
    let t = |name: &str, width, loss, weight| DecoderTarget {
        name: name.into(),
        width,
        loss,
        weight,
    };
    vec![
        t("linear-velocity", 3, TargetLoss::Mse, 1.0),
        t("angular-velocity", 3, TargetLoss::Mse, 1.0),
        t("outstanding-capture-time", 1, TargetLoss::Mse, 5.0),
        t("red-state", 1, TargetLoss::Bce, 1.5),
        t("green-state", 1, TargetLoss::Bce, 1.5),
    ]
}

/// The learner's user-facing settings, the `[learner]` section of a training config. Every
/// field has the paper's value as its default; unknown fields are rejected.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    pub variant: Variant,
    /// LSTM hidden size.
    pub d_hidden: usize,
    /// Hidden sizes of the decoder, actor and critic MLPs.
    pub hidden: [usize; 2],
    /// Lags per window `n` (paper: 50 = 10 s), used by the replay and the benchmark.
    pub seq_len: usize,
    /// Mini-batch size (paper: 64).
    pub batch_size: usize,
    pub gamma: f64,
    /// Soft target update rate.
    pub tau: f64,
    /// Std of the target policy smoothing noise.
    pub policy_noise: f64,
    /// Clip of the target policy smoothing noise.
    pub noise_clip: f64,
    /// Actor step (and target update) every `policy_delay` iterations.
    pub policy_delay: u64,
    /// Adam learning rate of all three steps.
    pub lr: f64,
    /// Use the fused LSTM op where the backend supports it (flex); elsewhere the composed path.
    pub fused_lstm: bool,
    /// The actor as a residual on the pilot's action (`crate::rl::models::Actor`) **[ours]**;
    /// the paper's actor when false.
    pub residual_actor: bool,
    /// Weight of the pilot prior in the actor step **[ours]**: with `w > 0` the actor minimises
    /// `mean(Q_1) / mean(|Q_1|) + w mean((a - a_pilot)^2)`, `a_pilot` the action that repeats
    /// the pilot (the TD3+BC form, with the pilot as the behaviour to stay near); 0 is the
    /// paper's `mean(Q_1)`.
    pub pilot_prior: f64,
    /// What the prior pulls toward: the pilot's action (`"pilot"`, the default) or the
    /// privileged guide's action on the sampled state (`"guide"`) **[ours]**. The guide reads
    /// the critic's privileged state; the actor still sees only its own inputs, so it learns
    /// to do from the latent what the guide does from the simulator's truth.
    pub prior_target: PriorTarget,
    /// The pilot prior's weight at the end of its anneal **[ours]**; unset keeps `pilot_prior`
    /// for the whole run.
    pub pilot_prior_final: Option<f64>,
    /// Iterations `[start, end]` over which the pilot prior's weight moves linearly from
    /// `pilot_prior` to `pilot_prior_final` **[ours]**: the critics learn under the full prior
    /// before the actor is let away from the pilot.
    pub pilot_prior_anneal: [u64; 2],
    /// The critics' state also holds the pilot's goal estimate against the goal
    /// (`envsim::obs::PilotEstimate`: 5 values after the latent, `s_C` 68 wide) **[ours]**:
    /// the paper's critic sees the pilot's patience and lights but not where it believes the
    /// goal is, so it cannot value a red light, which is for a pilot heading elsewhere, nor
    /// tell a well-informed pilot from a misled one.
    pub critic_goal_estimate: bool,
    /// Scale on the learning rate at which the critic step moves the encoder the critics read
    /// (`q_T` in the shared variants; the critics' own LSTM in standard-td3) **[ours]**: 1 is
    /// the paper's joint optimisation at `lr`; below 1 the shared encoder follows the actor's
    /// (and the decoder's) gradients more and the critics' less. Each step keeps its own Adam
    /// state, so the scale is the ratio of the two steps' moves, whatever the loss magnitudes.
    pub critic_encoder_lr_scale: f64,
    /// The same for the decoder step's move of `q_T` (shared-td3) **[ours]**: 1 is the
    /// paper's; the decoder itself always moves at `lr`.
    pub decoder_encoder_lr_scale: f64,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            variant: Variant::SharedTd3,
            d_hidden: 128,
            hidden: [256, 256],
            seq_len: 50,
            batch_size: 64,
            gamma: 0.99,
            tau: 0.005,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_delay: 2,
            lr: 1e-3,
            fused_lstm: true,
            residual_actor: false,
            pilot_prior: 0.0,
            prior_target: PriorTarget::Pilot,
            pilot_prior_final: None,
            pilot_prior_anneal: [0, 0],
            critic_goal_estimate: false,
            critic_encoder_lr_scale: 1.0,
            decoder_encoder_lr_scale: 1.0,
        }
    }
}

impl LearnerConfig {
    /// The pilot prior's weight at `iteration`: `pilot_prior` before the anneal, linear to
    /// `pilot_prior_final` across it, `pilot_prior_final` after.
    pub fn pilot_prior_at(&self, iteration: u64) -> f64 {
        let Some(last) = self.pilot_prior_final else {
            return self.pilot_prior;
        };
        let [start, end] = self.pilot_prior_anneal;
        if iteration <= start {
            self.pilot_prior
        } else if iteration >= end {
            last
        } else {
            let t = (iteration - start) as f64 / (end - start) as f64;
            self.pilot_prior + t * (last - self.pilot_prior)
        }
    }

    /// Checks ranges; returns the offending field (its name in this section) and why.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let err = |f: &str, why: &str| Err((f.to_string(), why.to_string()));
        if self.d_hidden == 0 || self.hidden.contains(&0) {
            return err("d_hidden", "d_hidden and hidden sizes must be positive");
        }
        if self.seq_len == 0 {
            return err("seq_len", "must be at least 1");
        }
        if self.batch_size == 0 {
            return err("batch_size", "must be at least 1");
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return err("gamma", "must be in (0, 1]");
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return err("tau", "must be in (0, 1]");
        }
        if !(self.policy_noise.is_finite() && self.policy_noise >= 0.0) {
            return err("policy_noise", "must be a number >= 0");
        }
        if !(self.noise_clip.is_finite() && self.noise_clip >= 0.0) {
            return err("noise_clip", "must be a number >= 0");
        }
        if self.policy_delay == 0 {
            return err("policy_delay", "must be at least 1");
        }
        if !(self.pilot_prior.is_finite() && self.pilot_prior >= 0.0) {
            return err("pilot_prior", "must be a number >= 0");
        }
        if let Some(f) = self.pilot_prior_final
            && !(f.is_finite() && f >= 0.0)
        {
            return err("pilot_prior_final", "must be a number >= 0");
        }
        if self.pilot_prior_anneal[0] > self.pilot_prior_anneal[1] {
            return err(
                "pilot_prior_anneal",
                "must be [start, end] with start <= end",
            );
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return err("lr", "must be a positive number");
        }
        for (field, scale) in [
            ("critic_encoder_lr_scale", self.critic_encoder_lr_scale),
            ("decoder_encoder_lr_scale", self.decoder_encoder_lr_scale),
        ] {
            if !(scale.is_finite() && (0.0..=1.0).contains(&scale)) {
                return err(field, "must be a number in [0, 1]");
            }
        }
        Ok(())
    }
}

/// Everything the learner needs: the user-facing settings, plus the dimensions and decoder
/// targets of the observation layout (defaults: envsim's) and the seed.
#[derive(Config, Debug)]
pub struct SharedTd3Config {
    /// The user-facing settings (a training config's `[learner]` section).
    #[config(default = "LearnerConfig::default()")]
    pub learner: LearnerConfig,
    /// Features per `s_T` lag record.
    #[config(default = 36)]
    pub d_lag: usize,
    /// `s_A` features.
    #[config(default = 29)]
    pub d_actor: usize,
    /// `s_C` features (privileged).
    #[config(default = 63)]
    pub d_critic: usize,
    #[config(default = 7)]
    pub d_action: usize,
    /// Decoder target groups (their widths sum to `d_target`).
    #[config(default = "paper_decoder_targets()")]
    pub decoder_targets: Vec<DecoderTarget>,
    /// Seeds parameter initialisation and the target-policy noise.
    #[config(default = 0)]
    pub seed: u64,
}

impl SharedTd3Config {
    pub fn d_target(&self) -> usize {
        self.decoder_targets.iter().map(|t| t.width).sum()
    }

    /// A replay layout with this learner's dims.
    pub fn replay_config(&self, num_streams: usize, capacity_per_stream: usize) -> ReplayConfig {
        ReplayConfig {
            num_streams,
            capacity_per_stream,
            seq_len: self.learner.seq_len,
            d_lag: self.d_lag,
            d_actor: self.d_actor,
            d_critic: self.d_critic,
            d_action: self.d_action,
            d_target: self.d_target(),
            seed: self.seed,
        }
    }

    /// The seed of network `k` of the learner (1: `q_T`, 2: standard-td3's actor LSTM,
    /// 3: `p_T`, 4: `pi`, 5: the twin critics).
    pub(crate) fn network_seed(&self, k: u64) -> u64 {
        self.seed.wrapping_mul(16).wrapping_add(k)
    }

    /// A Temporal-Encoder of this learner, seeded as network `k`.
    pub(crate) fn encoder(&self, k: u64) -> TemporalEncoderConfig {
        TemporalEncoderConfig::new()
            .with_d_input(self.d_lag)
            .with_d_hidden(self.learner.d_hidden)
            .with_fused(self.learner.fused_lstm)
            .with_seed(self.network_seed(k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learner_section_has_the_papers_defaults_and_names_its_fields() {
        let c: LearnerConfig = toml::from_str("").unwrap();
        assert_eq!(c, LearnerConfig::default());
        assert_eq!((c.batch_size, c.seq_len, c.policy_delay), (64, 50, 2));
        c.validate().unwrap();
        let c: LearnerConfig = toml::from_str("variant = \"standard-td3\"\nlr = 3e-4").unwrap();
        assert_eq!((c.variant, c.lr), (Variant::StandardTd3, 3e-4));
        assert!(toml::from_str::<LearnerConfig>("learning_rate = 1").is_err());
        let bad = LearnerConfig {
            tau: 0.0,
            ..LearnerConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "tau");
        for scale in [-0.1, 1.5, f64::NAN] {
            let bad = LearnerConfig {
                critic_encoder_lr_scale: scale,
                ..LearnerConfig::default()
            };
            assert_eq!(bad.validate().unwrap_err().0, "critic_encoder_lr_scale");
            let bad = LearnerConfig {
                decoder_encoder_lr_scale: scale,
                ..LearnerConfig::default()
            };
            assert_eq!(bad.validate().unwrap_err().0, "decoder_encoder_lr_scale");
        }
    }

    #[test]
    fn the_pilot_prior_anneals_linearly_between_its_iterations() {
        let fixed = LearnerConfig {
            pilot_prior: 2.0,
            ..LearnerConfig::default()
        };
        assert_eq!(fixed.pilot_prior_at(1_000_000), 2.0);
        let c: LearnerConfig = toml::from_str(
            "pilot_prior = 2.0\npilot_prior_final = 0.5\npilot_prior_anneal = [100, 400]",
        )
        .unwrap();
        c.validate().unwrap();
        let at = |i| c.pilot_prior_at(i);
        assert_eq!(
            (at(0), at(100), at(250), at(400), at(9000)),
            (2.0, 2.0, 1.25, 0.5, 0.5)
        );
        let backwards = LearnerConfig {
            pilot_prior_anneal: [5, 4],
            ..c.clone()
        };
        assert_eq!(backwards.validate().unwrap_err().0, "pilot_prior_anneal");
        let negative = LearnerConfig {
            pilot_prior_final: Some(-1.0),
            ..c
        };
        assert_eq!(negative.validate().unwrap_err().0, "pilot_prior_final");
    }
}
