//! envsim's named observations to the learner's flat records (the layouts of
//! `envsim::obs`), with the perception latent filled in: one `s_T` lag, `s_A`, `s_C`, the
//! action and the decoder targets `y` of one env step, ready for `rl::replay::Transition`.

use crate::rl::replay::HostBatch;
use envsim::obs::{
    AssistantAction, CriticState, DecoderTargets, LATENT_DIM, Observation, PilotAction,
    PilotEstimate, TemporalRecord,
};

/// Width of `s_A`: the current latent plus the pilot's current action.
pub const ACTOR_DIM: usize = LATENT_DIM + PilotAction::DIM;
/// Width of the paper's `s_C`: the privileged state plus the current latent.
pub const CRITIC_PAPER_DIM: usize = CriticState::DIM + LATENT_DIM;
/// Width of the full `s_C` record: the paper's, then the pilot's goal estimate. The replay and
/// the critics take its first [`critic_dim`] values.
pub const CRITIC_DIM: usize = CRITIC_PAPER_DIM + PilotEstimate::DIM;

/// The critics' `s_C` width: the paper's 63, or 68 with the pilot's goal estimate
/// (`learner.critic_goal_estimate`).
pub fn critic_dim(goal_estimate: bool) -> usize {
    if goal_estimate {
        CRITIC_DIM
    } else {
        CRITIC_PAPER_DIM
    }
}

/// The flat records of one env step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepRecords {
    /// `[latent_{t-1}, pilot_{t-1}, assistant_{t-1}]`, `[36]`.
    pub lag: [f32; TemporalRecord::DIM],
    /// `[latent_t, pilot_t]`, `[29]`.
    pub s_a: [f32; ACTOR_DIM],
    /// `[privileged_t, latent_t, pilot_estimate_t]`, `[68]`.
    pub s_c: [f32; CRITIC_DIM],
    /// `[9]`.
    pub y: [f32; DecoderTargets::DIM],
}

/// Normalisation of pilot actions into the assistant's units (see `envsim::obs`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scales {
    pub speed: f32,
    pub yaw_rate: f32,
}

impl Scales {
    pub fn from_env(cfg: &envsim::EnvConfig) -> Self {
        Self {
            speed: cfg.controller.assistant_speed_scale,
            yaw_rate: cfg.controller.assistant_yaw_rate_scale,
        }
    }
}

/// Builds the records of an observation given the previous and the current mean latents.
pub fn step_records(
    obs: &Observation,
    prev_latent: &[f32; LATENT_DIM],
    latent: &[f32; LATENT_DIM],
    s: Scales,
) -> StepRecords {
    let mut r = StepRecords {
        lag: [0.0; TemporalRecord::DIM],
        s_a: [0.0; ACTOR_DIM],
        s_c: [0.0; CRITIC_DIM],
        y: [0.0; DecoderTargets::DIM],
    };
    TemporalRecord {
        latent: *prev_latent,
        ..obs.temporal
    }
    .write_to(&mut r.lag, s.speed, s.yaw_rate);
    r.s_a[..LATENT_DIM].copy_from_slice(latent);
    obs.actor
        .pilot
        .write_to(&mut r.s_a[LATENT_DIM..], s.speed, s.yaw_rate);
    obs.critic
        .write_to(&mut r.s_c[..CriticState::DIM], s.speed, s.yaw_rate);
    r.s_c[CriticState::DIM..CRITIC_PAPER_DIM].copy_from_slice(latent);
    obs.critic.estimate.write_to(&mut r.s_c[CRITIC_PAPER_DIM..]);
    obs.targets.write_to(&mut r.y);
    r
}

/// The action as the learner stores it, `[7]`.
pub fn action_record(a: &AssistantAction) -> [f32; AssistantAction::DIM] {
    let mut out = [0.0; AssistantAction::DIM];
    a.write_to(&mut out);
    out
}

/// The privileged guide's action on every row of a sampled batch, `[batch, 7]`, read from
/// each row's `s_C` and `y` (the actor step's prior with `learner.prior_target = "guide"`).
pub fn guide_actions(guide: &envsim::guide::Guide, hb: &HostBatch, s: Scales) -> Vec<f32> {
    let width = hb.s_c.len() / hb.batch.max(1);
    assert!(
        (width == CRITIC_PAPER_DIM || width == CRITIC_DIM)
            && hb.s_c.len() == hb.batch * width
            && hb.y.len() == hb.batch * DecoderTargets::DIM,
        "the guide prior needs the full s_C and y records"
    );
    let mut out = vec![0.0; hb.batch * AssistantAction::DIM];
    for (row, o) in out.chunks_exact_mut(AssistantAction::DIM).enumerate() {
        let r = &hb.s_c[row * width..(row + 1) * width];
        let mut c = CriticState::read_from(r, s.speed, s.yaw_rate);
        if width == CRITIC_DIM {
            c.estimate = PilotEstimate::read_from(&r[CRITIC_PAPER_DIM..]);
        }
        let pending_s = hb.y[row * DecoderTargets::DIM + DecoderTargets::OCT];
        guide.action_on(&c, pending_s).write_to(o);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::shared_td3::SharedTd3Config;
    use envsim::{AutoReset, EnvConfig, VecEnv};

    #[test]
    fn layouts_match_the_learners_default_dims() {
        let c = SharedTd3Config::new();
        assert_eq!(
            (c.d_lag, c.d_actor, c.d_critic, c.d_action, c.d_target()),
            (
                TemporalRecord::DIM,
                ACTOR_DIM,
                CRITIC_PAPER_DIM,
                AssistantAction::DIM,
                DecoderTargets::DIM
            )
        );
        assert_eq!(critic_dim(false), 63);
        assert_eq!(critic_dim(true), 68);
    }

    #[test]
    fn records_carry_the_latents_and_the_observation() {
        let mut env = VecEnv::new(
            EnvConfig {
                num_envs: 1,
                physics_shards: 1,
                ..EnvConfig::default()
            },
            AutoReset::Off,
        )
        .unwrap();
        env.reset(5);
        let a = AssistantAction::from_slice(&[0.5, -0.25, 0.0, 0.1, 1.0, -1.0, 1.0]);
        let obs = env.step(Some(&[a])).pop().unwrap().obs;
        let prev = [0.25; LATENT_DIM];
        let cur: [f32; LATENT_DIM] = std::array::from_fn(|i| i as f32);
        let r = step_records(
            &obs,
            &prev,
            &cur,
            Scales {
                speed: 2.0,
                yaw_rate: 1.0,
            },
        );
        assert_eq!(&r.lag[..LATENT_DIM], &prev);
        // The lag's assistant part is the action just taken; the pilot part is normalised.
        assert_eq!(&r.lag[LATENT_DIM + 5..], &action_record(&a));
        assert_eq!(r.lag[LATENT_DIM], obs.temporal.prev_pilot.velocity.x / 2.0);
        assert_eq!(&r.s_a[..LATENT_DIM], &cur);
        assert_eq!(r.s_a[LATENT_DIM + 3], obs.actor.pilot.yaw_rate);
        assert_eq!(&r.s_c[CriticState::DIM..CRITIC_PAPER_DIM], &cur);
        let mut est = [0.0; PilotEstimate::DIM];
        obs.critic.estimate.write_to(&mut est);
        assert_eq!(&r.s_c[CRITIC_PAPER_DIM..], &est);
        // The estimate is the pilot's, against its goal: at the start it errs, but not by
        // more than the arena.
        let e = obs.critic.estimate.offset_body.length();
        assert!(e > 0.0 && e < 20.0, "{e}");
        assert_eq!(r.s_c[0], obs.critic.position.x);
        assert_eq!(r.y[..3], obs.targets.linear_velocity.to_array());
    }

    #[test]
    fn the_guides_batch_prior_is_its_action_on_the_stored_state() {
        // The paper's s_C with a guide that shows no red, and the full one with a red guide,
        // which reads the pilot's estimate from it.
        for (width, red) in [(CRITIC_PAPER_DIM, false), (CRITIC_DIM, true)] {
            guide_prior_matches_live_actions(width, red);
        }
    }

    fn guide_prior_matches_live_actions(width: usize, red: bool) {
        let cfg = EnvConfig {
            num_envs: 3,
            physics_shards: 1,
            ..EnvConfig::default()
        };
        let guide = envsim::guide::Guide::new(&cfg).with_red(red);
        let scales = Scales::from_env(&cfg);
        let mut env = VecEnv::new(cfg, AutoReset::Off).unwrap();
        let mut obs = env.reset(9);
        let rc = SharedTd3Config::new()
            .with_d_critic(width)
            .replay_config(1, 10);
        let mut hb = HostBatch::synthetic(&rc, 3 * 40, 1);
        let mut want = Vec::new();
        for step in 0..40 {
            let acts: Vec<_> = obs.iter().map(|o| guide.action(o)).collect();
            for (e, o) in obs.iter().enumerate() {
                let r = step_records(o, &[0.0; LATENT_DIM], &[0.5; LATENT_DIM], scales);
                let row = step * 3 + e;
                hb.s_c[row * width..(row + 1) * width].copy_from_slice(&r.s_c[..width]);
                hb.y[row * DecoderTargets::DIM..(row + 1) * DecoderTargets::DIM]
                    .copy_from_slice(&r.y);
                want.extend_from_slice(&action_record(&acts[e]));
            }
            obs = env.step(Some(&acts)).into_iter().map(|r| r.obs).collect();
        }
        let got = guide_actions(&guide, &hb, scales);
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-4, "{g} vs {w}");
        }
        // The guide moved: not every prior is the same action.
        assert!(want.chunks(7).any(|a| a != &want[..7]));
    }
}
