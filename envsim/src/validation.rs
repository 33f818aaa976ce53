//! The paper's simulated validation protocol (its section "Policy Module Ablation: Simulated
//! Validation"): the six fixed missions, each flown once for every beta in 0.00, 0.01, ...,
//! 1.00 with alpha = Psi = Phi = 0.5 and a fixed seed per mission. Tasks left unfinished at the time limit count as failures.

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

/// Success counts and metric sums for one beta.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BetaResult {
    pub beta: f32,
    pub landings: u32,
    pub landing_successes: u32,
    pub inspections: u32,
    pub inspection_successes: u32,
    /// Means over the tasks that ended (landings and inspections together).
    pub position_error_m: f32,
    pub yaw_error_deg: f32,
    pub time_per_initial_distance_s_per_m: f32,
    pub distance_per_initial_distance: f32,
    /// Assistant captures / pilot requests (NaN without requests or unassisted: 0 captures).
    pub capture_request_ratio: f32,
    /// Mean steps from a pilot's request to the capture that ended the inspection.
    pub request_to_capture_steps: f32,
    pub timeouts: u32,
    #[serde(skip)]
    ended: u32,
    #[serde(skip)]
    requests: u32,
    #[serde(skip)]
    captures: u32,
    #[serde(skip)]
    served: u32,
    #[serde(skip)]
    served_steps: u32,
}

impl BetaResult {
    pub fn landing_rate(&self) -> f32 {
        self.landing_successes as f32 / self.landings.max(1) as f32
    }
    pub fn inspection_rate(&self) -> f32 {
        self.inspection_successes as f32 / self.inspections.max(1) as f32
    }

    fn add(&mut self, o: &TaskOutcome) {
        match o.task.kind {
            TaskKind::Land => self.landing_successes += o.success as u32,
            TaskKind::Inspect => self.inspection_successes += o.success as u32,
        }
        self.ended += 1;
        self.position_error_m += o.position_error_m;
        self.yaw_error_deg += o.yaw_error_deg.abs();
        let d0 = o.initial_distance_m.max(0.1);
        self.time_per_initial_distance_s_per_m += o.duration_s / d0;
        self.distance_per_initial_distance += o.distance_travelled_m / d0;
        self.requests += o.pilot_requests;
        self.captures += o.assistant_captures;
        self.timeouts += o.timed_out as u32;
        if let Some(s) = o.request_to_capture_steps {
            self.served += 1;
            self.served_steps += s;
        }
    }

    fn finish(&mut self) {
        let n = self.ended.max(1) as f32;
        self.position_error_m /= n;
        self.yaw_error_deg /= n;
        self.time_per_initial_distance_s_per_m /= n;
        self.distance_per_initial_distance /= n;
        self.capture_request_ratio = if self.requests > 0 {
            self.captures as f32 / self.requests as f32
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

/// Something that flies with the pilot: given the observations of all envs, one action each.
pub trait Assistant {
    fn act(&mut self, obs: &[Observation]) -> Vec<AssistantAction>;
    /// Env `slot` starts the episode `spec` (its scene, mission and pilot); `act` sees its
    /// first observation next. Assistants with per-episode memory reset it here.
    fn begin_episode(&mut self, _slot: usize, _spec: &EpisodeSpec) {}
}

/// Runs the protocol for `betas` on `cfg.num_envs` parallel envs, with the given assistant or
/// unassisted (`None`). Calls `progress(done, total)` after every finished episode.
pub fn run(
    cfg: &EnvConfig,
    betas: &[f32],
    mut assistant: Option<&mut dyn Assistant>,
    mut progress: impl FnMut(usize, usize),
) -> Result<ValidationReport, ConfigError> {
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
    let start_work = |env: &mut VecEnv,
                      slot: usize,
                      item: (usize, usize),
                      per_beta: &mut [BetaResult],
                      assistant: &mut Option<&mut dyn Assistant>| {
        let spec = EpisodeSpec::validation(&cfg, item.1, betas[item.0]);
        for t in &spec.mission.tasks {
            match t.kind {
                TaskKind::Land => per_beta[item.0].landings += 1,
                TaskKind::Inspect => per_beta[item.0].inspections += 1,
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
            if let Some(o) = &r.info.outcome {
                per_beta[item.0].add(o);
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
        b.finish();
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
