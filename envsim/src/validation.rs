//! The paper's simulated validation protocol (the paper, "Policy Module Ablation: Simulated
//! Validation"): the six fixed missions, each flown once for every beta in 0.00, 0.01, ..., 1.00
//! with alpha = Psi = Phi = 0.5 and a fixed seed per mission, with an assistant or unassisted.
//!
//! # The figures (per beta, for landings and inspections apart)
//! - **success rate**: successful tasks / tasks flown. Every task of every mission counts:
//!   a task still open when the episode reaches its time limit, or never reached, is a
//!   failure, and so is an inspection the pilot gave up waiting for a capture.
//! - **position error**, **yaw error** (absolute): at the landing or the image capture (the
//!   paper's user-study definitions), over the tasks that ended with one, successful or not.
//! - **time / initial distance**, **distance travelled / initial distance**: time and XY
//!   distance flown from the task's start to its landing or capture, over the initial XY
//!   distance to the goal platform (at least 0.1 m), over the same tasks.
//! - **capture / request ratio**: the assistant's image captures over the pilot's image
//!   requests, pooled over all steps of the beta's episodes (undefined unassisted, where the
//!   pilot's request is the capture).
//! - **request to capture steps**: steps from a pilot's request to the capture that ended the
//!   inspection, over the inspections that ended so.
//!
//! A mean over no tasks is NaN (JSON: null); averages over betas skip NaNs.

use crate::config::{ConfigError, EnvConfig};
use crate::env::TaskOutcome;
use crate::episode::EpisodeSpec;
use crate::obs::{AssistantAction, Observation, TaskKind};
use crate::vector::{AutoReset, VecEnv};
use serde::{Deserialize, Serialize};

/// The paper's beta sweep: 0.00 to 1.00 in steps of 0.01 (101 values).
pub fn paper_betas() -> Vec<f32> {
    (0..=100).map(|i| i as f32 / 100.0).collect()
}

/// What the protocol flies: the betas, and the seed base of its pilots
/// ([`EpisodeSpec::VALIDATION_SEEDS`] for the paper's protocol).
#[derive(Clone, Debug, PartialEq)]
pub struct Protocol {
    pub betas: Vec<f32>,
    pub seeds: u64,
}

impl Protocol {
    /// The paper's protocol on these betas.
    pub fn paper(betas: Vec<f32>) -> Self {
        Self {
            betas,
            seeds: EpisodeSpec::VALIDATION_SEEDS,
        }
    }

    /// Episodes the protocol flies.
    pub fn episodes(&self) -> usize {
        self.betas.len() * EpisodeSpec::validation_count()
    }
}

/// One task kind's figures at one beta (see the module docs for their definitions).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TaskFigures {
    /// Tasks of this kind in the missions flown.
    pub tasks: u32,
    pub successes: u32,
    /// Tasks that ended with a landing (landings) or a capture answering a request
    /// (inspections), successful or not.
    pub attempts: u32,
    /// Inspections the pilot gave up waiting for a capture.
    pub gave_up: u32,
    /// Tasks still open at the episode's end (time limit) or never reached.
    pub unfinished: u32,
    pub position_error_m: f32,
    pub yaw_error_deg: f32,
    pub time_per_initial_distance_s_per_m: f32,
    pub distance_per_initial_distance: f32,
}

impl TaskFigures {
    /// Success rate (0 for no tasks).
    pub fn rate(&self) -> f32 {
        self.successes as f32 / self.tasks.max(1) as f32
    }

    fn add(&mut self, o: &TaskOutcome) {
        self.successes += o.success as u32;
        if o.timed_out {
            self.gave_up += 1;
            return;
        }
        self.attempts += 1;
        self.position_error_m += o.position_error_m;
        self.yaw_error_deg += o.yaw_error_deg.abs();
        let d0 = o.initial_distance_m.max(0.1);
        self.time_per_initial_distance_s_per_m += o.duration_s / d0;
        self.distance_per_initial_distance += o.distance_travelled_m / d0;
    }

    fn finish(&mut self) {
        let n = self.attempts as f32;
        let mean = |sum: &mut f32| *sum = if n > 0.0 { *sum / n } else { f32::NAN };
        mean(&mut self.position_error_m);
        mean(&mut self.yaw_error_deg);
        mean(&mut self.time_per_initial_distance_s_per_m);
        mean(&mut self.distance_per_initial_distance);
        // Every task ends once: as an attempt (successful or not), given up, or unfinished.
        self.unfinished = self.tasks.saturating_sub(self.attempts + self.gave_up);
    }
}

/// The figures of one beta.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BetaResult {
    pub beta: f32,
    pub landing: TaskFigures,
    pub inspection: TaskFigures,
    /// The pilot's image requests and the assistant's captures over all steps.
    pub pilot_requests: u32,
    pub assistant_captures: u32,
    pub capture_request_ratio: f32,
    /// Mean steps from a request to the capture that ended the inspection.
    pub request_to_capture_steps: f32,
    /// Inspections that ended by a capture answering a request, and their summed waits.
    #[serde(skip)]
    served: u32,
    #[serde(skip)]
    served_steps: u32,
}

impl BetaResult {
    pub fn landing_rate(&self) -> f32 {
        self.landing.rate()
    }
    pub fn inspection_rate(&self) -> f32 {
        self.inspection.rate()
    }

    fn add(&mut self, o: &TaskOutcome) {
        match o.task.kind {
            TaskKind::Land => self.landing.add(o),
            TaskKind::Inspect => self.inspection.add(o),
        }
        if let Some(s) = o.request_to_capture_steps {
            self.served += 1;
            self.served_steps += s;
        }
    }

    fn finish(&mut self, assisted: bool) {
        self.landing.finish();
        self.inspection.finish();
        self.capture_request_ratio = if assisted && self.pilot_requests > 0 {
            self.assistant_captures as f32 / self.pilot_requests as f32
        } else {
            f32::NAN
        };
        self.request_to_capture_steps = if self.served > 0 {
            self.served_steps as f32 / self.served as f32
        } else {
            f32::NAN
        };
    }
}

/// Results of the protocol.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ValidationReport {
    pub per_beta: Vec<BetaResult>,
    /// Success rates averaged over betas, in [0, 1].
    pub landing_success: f32,
    pub inspection_success: f32,
    pub episodes: u32,
    pub env_steps: u64,
}

impl ValidationReport {
    /// The mean over betas of a per-beta figure, skipping betas where it is undefined (NaN;
    /// NaN when it is undefined at every beta).
    pub fn mean(&self, f: impl Fn(&BetaResult) -> f32) -> f32 {
        let v: Vec<f32> = self
            .per_beta
            .iter()
            .map(f)
            .filter(|x| x.is_finite())
            .collect();
        if v.is_empty() {
            f32::NAN
        } else {
            v.iter().sum::<f32>() / v.len() as f32
        }
    }

    /// The pooled capture / request ratio over all betas (NaN unassisted or without requests).
    pub fn capture_request_ratio(&self) -> f32 {
        let requests: u32 = self.per_beta.iter().map(|b| b.pilot_requests).sum();
        let captures: u32 = self.per_beta.iter().map(|b| b.assistant_captures).sum();
        let assisted = self
            .per_beta
            .iter()
            .any(|b| !b.capture_request_ratio.is_nan());
        if assisted && requests > 0 {
            captures as f32 / requests as f32
        } else {
            f32::NAN
        }
    }

    /// The pooled mean steps from a request to its capture over all betas.
    pub fn request_to_capture_steps(&self) -> f32 {
        let served: u32 = self.per_beta.iter().map(|b| b.served).sum();
        let steps: u32 = self.per_beta.iter().map(|b| b.served_steps).sum();
        if served > 0 {
            steps as f32 / served as f32
        } else {
            f32::NAN
        }
    }
}

/// Something that flies with the pilot: given the observations of all envs, one action each.
pub trait Assistant {
    fn act(&mut self, obs: &[Observation]) -> Vec<AssistantAction>;
    /// Env `slot` starts the episode `spec` (its scene, mission and pilot); `act` sees its
    /// first observation next. Assistants with per-episode memory reset it here.
    fn begin_episode(&mut self, _slot: usize, _spec: &EpisodeSpec) {}
}

/// A reference assistant that repeats the pilot's own action: its velocity and yaw rate (in
/// the assistant's normalised units, clamped to its [-1, 1] range) and its photo request; no
/// lights. Blended half and half with the pilot's, the command is the pilot's own whenever the
/// pilot stays within the assistant's range, and a photo is captured exactly when the pilot
/// requests it, so the protocol reproduces the unassisted pilot's figures: it checks the
/// assisted path itself. One rule of assisted flight remains: the pilot's goal estimate moves
/// with the difference between the assistant's motion and its own stick (the paper's alpha
/// term), and the applied action the mirror repeats carries the stick's jitter, so the
/// estimate drifts by `alpha * jitter / K_alpha` a step (nothing without jitter).
#[derive(Clone, Debug)]
pub struct Mirror {
    speed_scale: f32,
    yaw_rate_scale: f32,
}

impl Mirror {
    pub fn new(cfg: &EnvConfig) -> Self {
        Self {
            speed_scale: cfg.controller.assistant_speed_scale,
            yaw_rate_scale: cfg.controller.assistant_yaw_rate_scale,
        }
    }
}

impl Assistant for Mirror {
    fn act(&mut self, obs: &[Observation]) -> Vec<AssistantAction> {
        let c = |x: f32| x.clamp(-1.0, 1.0);
        obs.iter()
            .map(|o| {
                let p = o.actor.pilot;
                let v = p.velocity / self.speed_scale;
                AssistantAction {
                    velocity: crate::math::Vec3::new(c(v.x), c(v.y), c(v.z)),
                    yaw_rate: c(p.yaw_rate / self.yaw_rate_scale),
                    photo: if p.photo { 1.0 } else { -1.0 },
                    red: -1.0,
                    green: -1.0,
                }
            })
            .collect()
    }
}

/// A reference assistant that does nothing: no motion, no lights, no photo. Blending halves
/// the pilot's command and no photo is ever captured, so it shows what blending alone costs.
#[derive(Clone, Copy, Debug, Default)]
pub struct Zero;

impl Assistant for Zero {
    fn act(&mut self, obs: &[Observation]) -> Vec<AssistantAction> {
        let off = AssistantAction {
            photo: -1.0,
            red: -1.0,
            green: -1.0,
            ..AssistantAction::default()
        };
        vec![off; obs.len()]
    }
}

/// Runs the protocol on `cfg.num_envs` parallel envs (a finished episode frees its env for the
/// next), with the given assistant or unassisted (`None`). Calls `progress(done, total)` after
/// every finished episode.
pub fn run(
    cfg: &EnvConfig,
    protocol: &Protocol,
    mut assistant: Option<&mut dyn Assistant>,
    mut progress: impl FnMut(usize, usize),
) -> Result<ValidationReport, ConfigError> {
    let betas = &protocol.betas;
    let missions = EpisodeSpec::validation_count();
    let work: Vec<(usize, usize)> = (0..betas.len())
        .flat_map(|b| (0..missions).map(move |m| (b, m)))
        .collect();
    let mut cfg = cfg.clone();
    cfg.num_envs = cfg.num_envs.min(work.len()).max(1);
    cfg.physics_shards = cfg.physics_shards.min(cfg.num_envs);
    let mut env = VecEnv::new(cfg.clone(), AutoReset::Off)?;
    let mut obs = env.reset(0);
    let mut per_beta: Vec<BetaResult> = betas
        .iter()
        .map(|&beta| BetaResult {
            beta,
            ..BetaResult::default()
        })
        .collect();
    let mut slot_work: Vec<Option<(usize, usize)>> = vec![None; cfg.num_envs];
    let mut next = 0;
    let mut finished = 0;
    let mut steps = 0u64;
    let assisted = assistant.is_some();
    let start_work = |env: &mut VecEnv,
                      slot: usize,
                      item: (usize, usize),
                      per_beta: &mut [BetaResult],
                      assistant: &mut Option<&mut dyn Assistant>| {
        let spec = EpisodeSpec::validation_seeded(&cfg, item.1, betas[item.0], protocol.seeds);
        for t in &spec.mission.tasks {
            match t.kind {
                TaskKind::Land => per_beta[item.0].landing.tasks += 1,
                TaskKind::Inspect => per_beta[item.0].inspection.tasks += 1,
            }
        }
        if let Some(a) = assistant.as_mut() {
            a.begin_episode(slot, &spec);
        }
        env.reset_with(slot, &spec)
    };
    for slot in 0..cfg.num_envs {
        obs[slot] = start_work(&mut env, slot, work[next], &mut per_beta, &mut assistant);
        slot_work[slot] = Some(work[next]);
        next += 1;
    }
    while finished < work.len() {
        let actions = assistant.as_mut().map(|a| a.act(&obs));
        let results = env.step(actions.as_deref());
        for (slot, r) in results.into_iter().enumerate() {
            obs[slot] = r.obs;
            let Some(item) = slot_work[slot] else {
                continue;
            };
            if r.info.inactive {
                continue;
            }
            steps += 1;
            let b = &mut per_beta[item.0];
            b.pilot_requests += r.info.pilot_requested_photo as u32;
            b.assistant_captures += (assisted && r.info.capture.is_some()) as u32;
            if let Some(o) = &r.info.outcome {
                b.add(o);
            }
            if r.terminated || r.truncated {
                finished += 1;
                progress(finished, work.len());
                slot_work[slot] = None;
                if next < work.len() {
                    obs[slot] =
                        start_work(&mut env, slot, work[next], &mut per_beta, &mut assistant);
                    slot_work[slot] = Some(work[next]);
                    next += 1;
                }
            }
        }
    }
    for b in &mut per_beta {
        b.finish(assisted);
    }
    let k = per_beta.len().max(1) as f32;
    Ok(ValidationReport {
        landing_success: per_beta.iter().map(|b| b.landing_rate()).sum::<f32>() / k,
        inspection_success: per_beta.iter().map(|b| b.inspection_rate()).sum::<f32>() / k,
        per_beta,
        episodes: work.len() as u32,
        env_steps: steps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quick() -> (EnvConfig, Protocol) {
        let cfg = EnvConfig {
            num_envs: 6,
            physics_shards: 2,
            ..EnvConfig::default()
        };
        (cfg, Protocol::paper(vec![0.3, 0.9]))
    }

    #[test]
    fn the_mirror_reproduces_the_unassisted_pilot() {
        // The one rule of assisted flight the mirror meets: the pilot reads the assistant's
        // motion against its own stick (the goal-estimate update's alpha term), and the
        // mirror repeats the applied action, stick jitter included. Without jitter the two
        // flights are the same to the bit.
        let (mut cfg, protocol) = quick();
        cfg.pilot.stick_jitter_std = 0.0;
        let alone = run(&cfg, &protocol, None, |_, _| {}).unwrap();
        let mut mirror = Mirror::new(&cfg);
        let mirrored = run(&cfg, &protocol, Some(&mut mirror), |_, _| {}).unwrap();
        assert_eq!(mirrored.env_steps, alone.env_steps);
        for (m, a) in mirrored.per_beta.iter().zip(&alone.per_beta) {
            assert_eq!(m.landing, a.landing, "beta {}", a.beta);
            assert_eq!(m.inspection, a.inspection, "beta {}", a.beta);
            assert_eq!(m.pilot_requests, a.pilot_requests);
            // Assisted, captures are the assistant's: one per request.
            assert_eq!(m.assistant_captures, m.pilot_requests);
            assert!(a.capture_request_ratio.is_nan());
        }
        assert!(alone.per_beta.iter().any(|b| b.landing.successes > 0));
    }

    #[test]
    fn the_zero_assistant_never_captures() {
        let (cfg, protocol) = quick();
        let report = run(&cfg, &protocol, Some(&mut Zero), |_, _| {}).unwrap();
        for b in &report.per_beta {
            assert_eq!(b.assistant_captures, 0);
            assert_eq!(b.inspection.successes, 0);
            assert_eq!(b.inspection.attempts, 0);
        }
        assert_eq!(report.capture_request_ratio(), 0.0);
    }

    #[test]
    fn every_task_is_counted_once() {
        let (cfg, protocol) = quick();
        let report = run(&cfg, &protocol, None, |_, _| {}).unwrap();
        for b in &report.per_beta {
            for f in [&b.landing, &b.inspection] {
                assert!(f.successes <= f.attempts, "{f:?}");
                assert_eq!(f.attempts + f.gave_up + f.unfinished, f.tasks, "{f:?}");
            }
            assert_eq!(b.landing.tasks, 6);
            assert_eq!(b.inspection.tasks, 7);
        }
    }

    #[test]
    fn other_seeds_fly_other_pilots() {
        let (cfg, protocol) = quick();
        let paper = run(&cfg, &protocol, None, |_, _| {}).unwrap();
        let other = Protocol {
            seeds: 5000,
            ..protocol
        };
        let other = run(&cfg, &other, None, |_, _| {}).unwrap();
        assert_ne!(paper.env_steps, other.env_steps);
    }
}
