//! Evaluation during training (`[eval]`): after every `eval.every_epochs` epochs' updates, the
//! reduced validation protocol (the configured betas, pilots seeded apart from the final
//! validation's) flown with the learner's current policy, and by the pilot alone (flown once:
//! it does not change), logged on `eval/protocol`. It has its own vector env, renderer and
//! encoder and draws on no random stream of training, so a run with evaluation trains exactly
//! as one without, and a resumed run exactly as the uninterrupted one.

use super::config::TrainConfig;
use super::run_dir::RunDir;
use crate::evaluation::{Flier, Flight, PolicyAssistant, evaluate};
use crate::metrics::EvalRecord;
use crate::protocol::Figures;
use crate::rl::shared_td3::Policy;
use envsim::validation::Protocol;

/// The evaluator of a run segment, opened at its first evaluation.
pub struct Periodic {
    protocol: Protocol,
    every: u64,
    assistant: Option<PolicyAssistant>,
    unassisted: Option<Flight>,
}

impl Periodic {
    pub fn new(cfg: &TrainConfig) -> Self {
        Self {
            protocol: Protocol {
                betas: cfg.eval.betas.clone(),
                seeds: cfg.eval.seeds,
                pilot_seeds: 1,
            },
            every: cfg.eval.every_epochs,
            assistant: None,
            unassisted: None,
        }
    }

    /// Whether the updates of `epoch` end with an evaluation.
    pub fn due(&self, epoch: u64) -> bool {
        self.every > 0 && (epoch + 1).is_multiple_of(self.every)
    }

    /// Flies the protocol with `policy` (and, the first time, the pilot alone).
    pub fn evaluate(
        &mut self,
        run: &RunDir,
        cfg: &TrainConfig,
        policy: Policy,
        epoch: u64,
        iteration: u64,
    ) -> anyhow::Result<EvalRecord> {
        let env = &cfg.env;
        let assistant = match &mut self.assistant {
            Some(a) => {
                a.set_policy(policy);
                a
            }
            None => {
                let acting = cfg.open_acting(&run.encoder(), &run.config())?;
                self.assistant
                    .insert(PolicyAssistant::new(acting, policy, env.num_envs))
            }
        };
        // The pilot alone is flown once: it does not change.
        let e = evaluate(
            env,
            &self.protocol,
            Flier::Policy(std::slice::from_mut(assistant)),
            self.unassisted.as_ref(),
            |_, _| {},
        )?;
        let first = self.unassisted.is_none();
        if first {
            self.unassisted = Some(Flight {
                report: e.unassisted.clone(),
                seconds: e.unassisted_seconds,
            });
        }
        let seconds = e.assisted_seconds;
        let f = Figures::of(&e.assisted);
        let alone = Figures::of(&e.unassisted);
        if first && let Some(note) = crate::protocol::step_limit_note(&alone, env.max_steps) {
            tracing::warn!("evaluation during training, the pilot alone: {note}");
        }
        let nan = |x: Option<f32>| x.map_or(f64::NAN, f64::from);
        Ok(EvalRecord {
            epoch,
            iteration,
            episodes: u64::from(f.episodes),
            landing_success: f64::from(f.landing.success),
            inspection_success: f64::from(f.inspection.success),
            unassisted_landing_success: f64::from(alone.landing.success),
            unassisted_inspection_success: f64::from(alone.inspection.success),
            capture_request_ratio: nan(f.capture_request_ratio),
            request_to_capture_steps: nan(f.request_to_capture_steps),
            seconds,
        })
    }
}
