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
//! - **failure causes**: for every failed task, the first success condition it missed
//!   ([`FailureCause`]: wrong platform, position, yaw; or not at rest, time limit, given up,
//!   never requested); they add up to the failed tasks.
//! - **lights**: over the steps flown for tasks of the kind, the steps the assistant showed
//!   red and green; the steps the UAV was placed (within the task's success tolerance of the
//!   goal, [`crate::env::EnvState::placed`]) and those of them with green (green recall; green
//!   precision: placed green steps over green steps); the steps the pilot headed for another
//!   platform and those of them with red; and, threshold-free, how well the assistant's red
//!   output ranks the steps the pilot headed elsewhere above the others (the area under its
//!   ROC curve, from the output's histogram over both kinds of step, [`RedScores`]).
//!
//! With `pilot_seeds` K > 1 every mission is flown by K pilots of the same traits drawn from
//! seeds apart (K = 1 is the paper's protocol). Every task's result is kept in the order of the
//! work list ([`TaskRecord`]), which does not depend on the assistant, so two assistants'
//! flights pair task by task.
//!
//! A mean over no tasks is NaN (JSON: null); averages over betas skip NaNs.

use crate::config::{ConfigError, EnvConfig};
use crate::env::{EnvState, FailureCause, StepInfo, TaskOutcome};
use crate::episode::EpisodeSpec;
use crate::obs::{AssistantAction, Observation, TaskKind};
pub use crate::reference::{Mirror, Zero};
use crate::vector::{AutoReset, VecEnv};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};

/// The paper's beta sweep: 0.00 to 1.00 in steps of 0.01 (101 values).
pub fn paper_betas() -> Vec<f32> {
    (0..=100).map(|i| i as f32 / 100.0).collect()
}

/// What the protocol flies: the betas, the seed base of its pilots
/// ([`EpisodeSpec::VALIDATION_SEEDS`] for the paper's protocol) and how many pilots fly each
/// mission at each beta (1 in the paper's protocol).
#[derive(Clone, Debug, PartialEq)]
pub struct Protocol {
    pub betas: Vec<f32>,
    pub seeds: u64,
    pub pilot_seeds: u32,
}

/// The distance between the seed bases of a protocol's pilot seeds (more than the missions).
pub const PILOT_SEED_STRIDE: u64 = 10;

impl Protocol {
    /// The paper's protocol on these betas.
    pub fn paper(betas: Vec<f32>) -> Self {
        Self {
            betas,
            seeds: EpisodeSpec::VALIDATION_SEEDS,
            pilot_seeds: 1,
        }
    }

    /// The protocol with `k` pilots per mission and beta.
    pub fn with_pilot_seeds(self, k: u32) -> Self {
        Self {
            pilot_seeds: k,
            ..self
        }
    }

    /// The protocol with its pilots seeded from `seeds` (the same missions, other pilots of
    /// the same traits).
    pub fn with_seeds(self, seeds: u64) -> Self {
        Self { seeds, ..self }
    }

    /// The episode seeds the protocol's pilots fly (one per mission and pilot seed; every
    /// beta flies the same ones).
    pub fn episode_seeds(&self) -> impl Iterator<Item = u64> + '_ {
        let missions = EpisodeSpec::validation_count();
        (0..self.pilot_seeds.max(1)).flat_map(move |k| {
            let base = self.seed_base(k);
            (0..missions).map(move |m| EpisodeSpec::validation_seed(base, m))
        })
    }

    /// Whether any pilot of `self` is one of `other`'s (the same episode seed).
    pub fn shares_pilots_with(&self, other: &Protocol) -> bool {
        let theirs: std::collections::HashSet<u64> = other.episode_seeds().collect();
        self.episode_seeds().any(|s| theirs.contains(&s))
    }

    /// Episodes the protocol flies.
    pub fn episodes(&self) -> usize {
        self.betas.len() * EpisodeSpec::validation_count() * self.pilot_seeds.max(1) as usize
    }

    /// The seed base of pilot seed `k`.
    pub fn seed_base(&self, k: u32) -> u64 {
        self.seeds + u64::from(k) * PILOT_SEED_STRIDE
    }
}

/// Failed tasks by the first success condition they missed ([`FailureCause`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FailureCounts {
    pub wrong_platform: u32,
    pub position: u32,
    pub yaw: u32,
    pub not_at_rest: u32,
    pub time_limit: u32,
    pub gave_up: u32,
    pub never_requested: u32,
}

impl FailureCounts {
    fn slot(&mut self, c: FailureCause) -> &mut u32 {
        match c {
            FailureCause::WrongPlatform => &mut self.wrong_platform,
            FailureCause::Position => &mut self.position,
            FailureCause::Yaw => &mut self.yaw,
            FailureCause::NotAtRest => &mut self.not_at_rest,
            FailureCause::TimeLimit => &mut self.time_limit,
            FailureCause::GaveUp => &mut self.gave_up,
            FailureCause::NeverRequested => &mut self.never_requested,
        }
    }

    pub fn get(&self, c: FailureCause) -> u32 {
        *self.clone().slot(c)
    }

    pub fn add(&mut self, c: FailureCause, n: u32) {
        *self.slot(c) += n;
    }

    pub fn total(&self) -> u32 {
        FailureCause::ALL.iter().map(|&c| self.get(c)).sum()
    }

    pub fn merge(&mut self, o: &FailureCounts) {
        for c in FailureCause::ALL {
            self.add(c, o.get(c));
        }
    }
}

/// Histograms of the assistant's red output (in [-1, 1], red on above 0) over the assisted
/// steps with the pilot heading for another platform (`misdirected`) and over the others,
/// in [`Self::BINS`] bins of `atanh` of the output (the actor's pre-`tanh` value), 0.5 wide
/// from -8 to 8 (the end bins hold the outputs beyond, -1 and 1 among them), so that outputs
/// near -1 and 1 stay apart.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RedScores {
    pub misdirected: [u32; RedScores::BINS],
    pub other: [u32; RedScores::BINS],
}

impl RedScores {
    pub const BINS: usize = 32;
    const HALF_RANGE: f32 = 8.0;

    /// The bin of a red output (clamped into [-1, 1]; a non-finite one counts as 0).
    pub fn bin(red: f32) -> usize {
        let r = if red.is_finite() { red } else { 0.0 };
        // 1 - EPSILON keeps ±1 finite (atanh ±8.3): the end bins hold the outputs at ±1.
        let z = r.clamp(-1.0 + f32::EPSILON, 1.0 - f32::EPSILON).atanh();
        let width = 2.0 * Self::HALF_RANGE / Self::BINS as f32;
        (((z + Self::HALF_RANGE) / width).floor().max(0.0) as usize).min(Self::BINS - 1)
    }

    fn add(&mut self, red: f32, misdirected: bool) {
        let h = if misdirected {
            &mut self.misdirected
        } else {
            &mut self.other
        };
        h[Self::bin(red)] += 1;
    }

    fn merge(&mut self, o: &RedScores) {
        for (a, b) in self.misdirected.iter_mut().zip(o.misdirected) {
            *a += b;
        }
        for (a, b) in self.other.iter_mut().zip(o.other) {
            *a += b;
        }
    }

    /// The area under the ROC curve of the red output as a score of heading elsewhere: the
    /// chance that a misdirected step's output is above another step's, ties (one bin)
    /// counting half (`None` without steps of either kind). 0.5 is chance, 1 a perfect
    /// ranking, at whatever threshold.
    pub fn auc(&self) -> Option<f32> {
        let positives: u64 = self.misdirected.iter().map(|&c| c as u64).sum();
        let negatives: u64 = self.other.iter().map(|&c| c as u64).sum();
        if positives == 0 || negatives == 0 {
            return None;
        }
        let (mut below, mut wins) = (0u64, 0.0f64);
        for (p, n) in self.misdirected.iter().zip(self.other) {
            wins += *p as f64 * (below as f64 + 0.5 * n as f64);
            below += n as u64;
        }
        Some((wins / (positives as f64 * negatives as f64)) as f32)
    }
}

/// The assistant's lights over the steps flown for one kind of task (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LightCounts {
    pub steps: u32,
    pub red_steps: u32,
    pub green_steps: u32,
    pub placed_steps: u32,
    pub green_placed_steps: u32,
    pub misdirected_steps: u32,
    pub red_misdirected_steps: u32,
    /// The assistant's red output over the assisted steps (empty unassisted).
    #[serde(default)]
    pub red_scores: RedScores,
}

impl LightCounts {
    /// One step: the assistant's action (`None` unassisted), whether the UAV was placed and
    /// whether the pilot headed for another platform.
    fn add_step(&mut self, a: Option<AssistantAction>, placed: bool, misdirected: bool) {
        let red = a.is_some_and(|a| a.red_on());
        let green = a.is_some_and(|a| a.green_on());
        self.steps += 1;
        self.red_steps += red as u32;
        self.green_steps += green as u32;
        self.placed_steps += placed as u32;
        self.green_placed_steps += (green && placed) as u32;
        self.misdirected_steps += misdirected as u32;
        self.red_misdirected_steps += (red && misdirected) as u32;
        if let Some(a) = a {
            self.red_scores.add(a.red, misdirected);
        }
    }

    pub fn merge(&mut self, o: &LightCounts) {
        self.steps += o.steps;
        self.red_steps += o.red_steps;
        self.green_steps += o.green_steps;
        self.placed_steps += o.placed_steps;
        self.green_placed_steps += o.green_placed_steps;
        self.misdirected_steps += o.misdirected_steps;
        self.red_misdirected_steps += o.red_misdirected_steps;
        self.red_scores.merge(&o.red_scores);
    }

    /// The red output's ROC area for heading elsewhere ([`RedScores::auc`]).
    pub fn red_auc(&self) -> Option<f32> {
        self.red_scores.auc()
    }

    fn ratio(a: u32, b: u32) -> Option<f32> {
        (b > 0).then(|| a as f32 / b as f32)
    }

    /// Share of the steps with red, and with green.
    pub fn red_share(&self) -> Option<f32> {
        Self::ratio(self.red_steps, self.steps)
    }
    pub fn green_share(&self) -> Option<f32> {
        Self::ratio(self.green_steps, self.steps)
    }
    /// Green steps that were placed (`None` without green).
    pub fn green_precision(&self) -> Option<f32> {
        Self::ratio(self.green_placed_steps, self.green_steps)
    }
    /// Placed steps that showed green (`None` never placed).
    pub fn green_recall(&self) -> Option<f32> {
        Self::ratio(self.green_placed_steps, self.placed_steps)
    }
    /// Red steps while the pilot headed for another platform (`None` without red).
    pub fn red_precision(&self) -> Option<f32> {
        Self::ratio(self.red_misdirected_steps, self.red_steps)
    }
    /// Steps with the pilot heading for another platform that showed red.
    pub fn red_recall(&self) -> Option<f32> {
        Self::ratio(self.red_misdirected_steps, self.misdirected_steps)
    }
}

/// One task of the protocol: where in the work list it was flown, and how it ended.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskRecord {
    pub beta_index: u32,
    pub mission: u32,
    pub pilot_seed: u32,
    /// The task's index in its mission.
    pub task: u32,
    pub kind: TaskKind,
    pub success: bool,
    pub failure: Option<FailureCause>,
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
    /// Failed tasks by cause (they add up to `tasks - successes`).
    #[serde(default)]
    pub failures: FailureCounts,
    /// The assistant's lights over the steps flown for these tasks.
    #[serde(default)]
    pub lights: LightCounts,
    /// Tasks cut off by the time limit whose cause is already counted.
    #[serde(skip)]
    cut_off: u32,
}

impl TaskFigures {
    /// Success rate (0 for no tasks).
    pub fn rate(&self) -> f32 {
        self.successes as f32 / self.tasks.max(1) as f32
    }

    fn add(&mut self, o: &TaskOutcome) {
        self.successes += o.success as u32;
        if let Some(c) = o.failure {
            self.failures.add(c, 1);
        }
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

    /// Adds another part's sums (before [`TaskFigures::finish`]).
    fn absorb(&mut self, o: &TaskFigures) {
        self.tasks += o.tasks;
        self.successes += o.successes;
        self.attempts += o.attempts;
        self.gave_up += o.gave_up;
        self.position_error_m += o.position_error_m;
        self.yaw_error_deg += o.yaw_error_deg;
        self.time_per_initial_distance_s_per_m += o.time_per_initial_distance_s_per_m;
        self.distance_per_initial_distance += o.distance_per_initial_distance;
        self.failures.merge(&o.failures);
        self.lights.merge(&o.lights);
        self.cut_off += o.cut_off;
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
        // Unfinished tasks not cut off while open were never reached.
        self.failures.add(
            FailureCause::TimeLimit,
            self.unfinished.saturating_sub(self.cut_off),
        );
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

    /// The figures of one task kind.
    pub fn kind(&self, k: TaskKind) -> &TaskFigures {
        match k {
            TaskKind::Land => &self.landing,
            TaskKind::Inspect => &self.inspection,
        }
    }

    fn kind_mut(&mut self, k: TaskKind) -> &mut TaskFigures {
        match k {
            TaskKind::Land => &mut self.landing,
            TaskKind::Inspect => &mut self.inspection,
        }
    }

    fn add(&mut self, o: &TaskOutcome) {
        self.kind_mut(o.task.kind).add(o);
        if let Some(s) = o.request_to_capture_steps {
            self.served += 1;
            self.served_steps += s;
        }
    }

    /// Adds another part's sums of the same beta (before [`BetaResult::finish`]).
    fn absorb(&mut self, o: &BetaResult) {
        self.landing.absorb(&o.landing);
        self.inspection.absorb(&o.inspection);
        self.pilot_requests += o.pilot_requests;
        self.assistant_captures += o.assistant_captures;
        self.served += o.served;
        self.served_steps += o.served_steps;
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
    /// Every task flown, in the order of the work list (the same for every assistant).
    #[serde(skip)]
    pub tasks: Vec<TaskRecord>,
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

/// One episode of the protocol's work list: the beta (its index and value), the mission and
/// the pilot seed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub beta_index: u32,
    pub beta: f32,
    pub mission: u32,
    pub pilot_seed: u32,
}

/// Watches episodes of a flight of the protocol step by step (to record them) without
/// changing anything of it. Shared by the threads of [`run_watched`], so `&self`.
pub trait Watcher: Sync {
    /// Whether to watch `episode`; the other calls come only for the episodes it watches.
    fn watches(&self, episode: &Episode) -> bool;
    /// `episode` starts in env `env` (its scene, mission and pilot) with the observation
    /// `obs`.
    fn begin(&self, episode: &Episode, env: &EnvState, obs: &Observation);
    /// A step of `episode`: the env after it, the observation and extras of its result, the
    /// assistant's action of the step (`None` unassisted) and whether the episode ended.
    fn step(
        &self,
        episode: &Episode,
        env: &EnvState,
        obs: &Observation,
        info: &StepInfo,
        action: Option<&AssistantAction>,
        ended: bool,
    );
}

/// Runs the protocol on `cfg.num_envs` parallel envs (a finished episode frees its env for the
/// next), with the given assistant or unassisted (`None`). Calls `progress(done, total)` after
/// every finished episode.
pub fn run(
    cfg: &EnvConfig,
    protocol: &Protocol,
    assistant: Option<&mut dyn Assistant>,
    mut progress: impl FnMut(usize, usize),
) -> Result<ValidationReport, ConfigError> {
    let total = protocol.episodes();
    let mut assistant = assistant;
    let mut parts = Vec::new();
    for k in 0..protocol.pilot_seeds.max(1) {
        let before = parts.len() * protocol.betas.len() * EpisodeSpec::validation_count();
        let a = assistant.as_deref_mut();
        let never = AtomicBool::new(false);
        let part = run_seed(cfg, protocol, k, a, None, &never, &mut |d| {
            progress(before + d, total)
        })?;
        parts.push(part.expect("a flight nothing stops ends with its part"));
    }
    Ok(finish(parts))
}

/// [`run`] with the pilot seeds flown on `assistants.len()` threads at once, each with its
/// own assistant (`None`: unassisted): seed `k` on thread `k % n`. Every seed is flown on its
/// own envs as [`run`] flies it, so the report is the same for any number of threads.
pub fn run_parallel(
    cfg: &EnvConfig,
    protocol: &Protocol,
    assistants: Vec<Option<&mut (dyn Assistant + Send)>>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<ValidationReport, ConfigError> {
    run_watched(cfg, protocol, assistants, None, progress)
}

/// [`run_parallel`] with `watcher` shown the episodes it watches; the report is the same.
pub fn run_watched(
    cfg: &EnvConfig,
    protocol: &Protocol,
    assistants: Vec<Option<&mut (dyn Assistant + Send)>>,
    watcher: Option<&dyn Watcher>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<ValidationReport, ConfigError> {
    let never = AtomicBool::new(false);
    let report = run_stoppable(cfg, protocol, assistants, watcher, &never, progress)?;
    Ok(report.expect("a flight nothing stops ends with its report"))
}

/// [`run_watched`] that gives up once `stop` is set (checked on every step of every env):
/// `None` then, since a report of part of the protocol would not compare with any other.
pub fn run_stoppable(
    cfg: &EnvConfig,
    protocol: &Protocol,
    assistants: Vec<Option<&mut (dyn Assistant + Send)>>,
    watcher: Option<&dyn Watcher>,
    stop: &AtomicBool,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Option<ValidationReport>, ConfigError> {
    let seeds = protocol.pilot_seeds.max(1);
    let n = assistants.len().max(1) as u32;
    let total = protocol.episodes();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<Option<Parts>, ConfigError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = assistants
            .into_iter()
            .enumerate()
            .map(|(j, mut a)| {
                let done = &done;
                scope.spawn(move || {
                    let mut out = Vec::new();
                    for k in (j as u32..seeds).step_by(n as usize) {
                        let mut last = 0;
                        let assistant = a.as_mut().map(|a| &mut **a as &mut dyn Assistant);
                        let flown =
                            run_seed(cfg, protocol, k, assistant, watcher, stop, &mut |d| {
                                let new = d - last;
                                last = d;
                                let all = done.fetch_add(new, Ordering::Relaxed);
                                progress(all + new, total);
                            })?;
                        let Some(part) = flown else {
                            return Ok(None);
                        };
                        out.push((k, part));
                    }
                    Ok(Some(out))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a validation thread panicked"))
            .collect()
    });
    let mut parts: Vec<(u32, Part)> = Vec::new();
    let mut stopped = false;
    for r in results {
        match r? {
            Some(p) => parts.extend(p),
            None => stopped = true,
        }
    }
    if stopped {
        return Ok(None);
    }
    parts.sort_by_key(|(k, _)| *k);
    Ok(Some(finish(parts.into_iter().map(|(_, p)| p).collect())))
}

/// The parts one thread flew, each with its pilot seed.
type Parts = Vec<(u32, Part)>;

/// One pilot seed's flight of the protocol, its figures not yet averaged.
struct Part {
    per_beta: Vec<BetaResult>,
    tasks: Vec<TaskRecord>,
    episodes: u32,
    steps: u64,
    assisted: bool,
}

/// The parts' sums merged (in seed order) and averaged into the report.
fn finish(parts: Vec<Part>) -> ValidationReport {
    let mut parts = parts.into_iter();
    let mut all = parts.next().expect("at least one pilot seed");
    for p in parts {
        for (a, b) in all.per_beta.iter_mut().zip(&p.per_beta) {
            a.absorb(b);
        }
        all.tasks.extend(p.tasks);
        all.episodes += p.episodes;
        all.steps += p.steps;
    }
    let mut per_beta = all.per_beta;
    for b in &mut per_beta {
        b.finish(all.assisted);
    }
    let k = per_beta.len().max(1) as f32;
    ValidationReport {
        landing_success: per_beta.iter().map(|b| b.landing_rate()).sum::<f32>() / k,
        inspection_success: per_beta.iter().map(|b| b.inspection_rate()).sum::<f32>() / k,
        per_beta,
        episodes: all.episodes,
        env_steps: all.steps,
        tasks: all.tasks,
    }
}

/// Pilot seed `k` of `protocol`: every beta and mission, a finished episode freeing its env
/// for the next; `progress(done)` after every finished episode. `None` once `stop` is set.
fn run_seed<'a>(
    cfg: &EnvConfig,
    protocol: &Protocol,
    k: u32,
    mut assistant: Option<&mut (dyn Assistant + 'a)>,
    watcher: Option<&dyn Watcher>,
    stop: &AtomicBool,
    progress: &mut dyn FnMut(usize),
) -> Result<Option<Part>, ConfigError> {
    let betas = &protocol.betas;
    let missions = EpisodeSpec::validation_count();
    let work: Vec<(usize, usize, u32)> = (0..betas.len())
        .flat_map(|b| (0..missions).map(move |m| (b, m, k)))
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
    let mut slot_work: Vec<Option<(usize, usize, u32)>> = vec![None; cfg.num_envs];
    let episode = |(beta, mission, pilot): (usize, usize, u32)| Episode {
        beta_index: beta as u32,
        beta: betas[beta],
        mission: mission as u32,
        pilot_seed: pilot,
    };
    // Each slot's episode while a watcher watches it.
    let mut watched: Vec<Option<Episode>> = vec![None; cfg.num_envs];
    let watch_start = |env: &VecEnv, slot: usize, item, obs: &Observation| {
        let w = watcher?;
        let e = episode(item);
        w.watches(&e).then(|| {
            w.begin(&e, env.env(slot), obs);
            e
        })
    };
    // Each slot's first task record and the tasks of its episode that have ended.
    let mut slot_tasks: Vec<(usize, usize, usize)> = vec![(0, 0, 0); cfg.num_envs];
    let mut tasks: Vec<TaskRecord> = Vec::new();
    let mut next = 0;
    let mut finished = 0;
    let mut steps = 0u64;
    let assisted = assistant.is_some();
    let start_work = |env: &mut VecEnv,
                      slot: usize,
                      item: (usize, usize, u32),
                      per_beta: &mut [BetaResult],
                      tasks: &mut Vec<TaskRecord>,
                      slot_tasks: &mut [(usize, usize, usize)],
                      assistant: &mut Option<&mut (dyn Assistant + 'a)>| {
        let (beta, mission, pilot) = item;
        let seeds = protocol.seed_base(pilot);
        let spec = EpisodeSpec::validation_seeded(&cfg, mission, betas[beta], seeds);
        slot_tasks[slot] = (tasks.len(), 0, spec.mission.tasks.len());
        for (i, t) in spec.mission.tasks.iter().enumerate() {
            per_beta[beta].kind_mut(t.kind).tasks += 1;
            tasks.push(TaskRecord {
                beta_index: beta as u32,
                mission: mission as u32,
                pilot_seed: pilot,
                task: i as u32,
                kind: t.kind,
                success: false,
                failure: None,
            });
        }
        if let Some(a) = assistant.as_mut() {
            a.begin_episode(slot, &spec);
        }
        env.reset_with(slot, &spec)
    };
    for slot in 0..cfg.num_envs {
        obs[slot] = start_work(
            &mut env,
            slot,
            work[next],
            &mut per_beta,
            &mut tasks,
            &mut slot_tasks,
            &mut assistant,
        );
        slot_work[slot] = Some(work[next]);
        watched[slot] = watch_start(&env, slot, work[next], &obs[slot]);
        next += 1;
    }
    while finished < work.len() {
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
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
            if let (Some(w), Some(e)) = (watcher, &watched[slot]) {
                let a = actions.as_ref().map(|a| &a[slot]);
                let ended = r.terminated || r.truncated;
                w.step(e, env.env(slot), &obs[slot], &r.info, a, ended);
            }
            steps += 1;
            let b = &mut per_beta[item.0];
            b.pilot_requests += r.info.pilot_requested_photo as u32;
            b.assistant_captures += (assisted && r.info.capture.is_some()) as u32;
            if let Some(kind) = r.info.task {
                let a = actions.as_ref().map(|a| a[slot]);
                b.kind_mut(kind)
                    .lights
                    .add_step(a, r.info.placed, r.info.misdirected);
            }
            let (first, ended, _) = &mut slot_tasks[slot];
            if let Some(o) = &r.info.outcome {
                b.add(o);
                let t = &mut tasks[*first + *ended];
                t.success = o.success;
                t.failure = o.failure;
                *ended += 1;
            }
            if let Some((kind, cause)) = r.info.cut_off {
                let f = b.kind_mut(kind);
                f.failures.add(cause, 1);
                f.cut_off += 1;
                tasks[*first + *ended].failure = Some(cause);
                *ended += 1;
            }
            if r.terminated || r.truncated {
                // Tasks never reached.
                let (first, ended, count) = slot_tasks[slot];
                for t in &mut tasks[first + ended..first + count] {
                    t.failure = Some(FailureCause::TimeLimit);
                }
            }
            if r.terminated || r.truncated {
                finished += 1;
                progress(finished);
                slot_work[slot] = None;
                if next < work.len() {
                    obs[slot] = start_work(
                        &mut env,
                        slot,
                        work[next],
                        &mut per_beta,
                        &mut tasks,
                        &mut slot_tasks,
                        &mut assistant,
                    );
                    slot_work[slot] = Some(work[next]);
                    watched[slot] = watch_start(&env, slot, work[next], &obs[slot]);
                    next += 1;
                } else {
                    watched[slot] = None;
                }
            }
        }
    }
    Ok(Some(Part {
        per_beta,
        tasks,
        episodes: work.len() as u32,
        steps,
        assisted,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::{Mirror, Zero};

    #[test]
    fn protocols_share_pilots_exactly_when_an_episode_seed_is_common() {
        let paper = Protocol::paper(vec![0.5]);
        let n = EpisodeSpec::validation_count() as u64;
        let at = |seeds, k| {
            Protocol::paper(vec![0.5])
                .with_seeds(seeds)
                .with_pilot_seeds(k)
        };
        assert!(paper.shares_pilots_with(&paper));
        // The missions' seeds run from the base: a base one mission short of the end overlaps.
        assert!(at(1000 + n - 1, 1).shares_pilots_with(&paper));
        assert!(!at(1000 + n, 1).shares_pilots_with(&paper));
        assert!(!at(1000 - n, 1).shares_pilots_with(&paper));
        assert!(at(1000 - n + 1, 1).shares_pilots_with(&paper));
        // More pilots reach further: the second pilot's missions start a stride on.
        assert!(!at(7000, 1).shares_pilots_with(&paper.clone().with_pilot_seeds(5)));
        let second = at(1000 + PILOT_SEED_STRIDE, 1);
        assert!(!second.shares_pilots_with(&paper));
        assert!(second.shares_pilots_with(&paper.clone().with_pilot_seeds(2)));
        assert!(
            paper
                .clone()
                .with_pilot_seeds(2)
                .shares_pilots_with(&second)
        );
        assert_eq!(at(7000, 3).episode_seeds().count(), 3 * n as usize);
    }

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
        // The same flights; only the assisted one scores an assistant's red output.
        let unscored = |mut f: TaskFigures| {
            f.lights.red_scores = RedScores::default();
            f
        };
        for (m, a) in mirrored.per_beta.iter().zip(&alone.per_beta) {
            assert_eq!(unscored(m.landing.clone()), a.landing, "beta {}", a.beta);
            assert_eq!(
                unscored(m.inspection.clone()),
                a.inspection,
                "beta {}",
                a.beta
            );
            assert_eq!(m.pilot_requests, a.pilot_requests);
            // Assisted, captures are the assistant's: one per request.
            assert_eq!(m.assistant_captures, m.pilot_requests);
            assert!(a.capture_request_ratio.is_nan());
        }
        assert!(alone.per_beta.iter().any(|b| b.landing.successes > 0));
    }

    #[test]
    fn a_watcher_sees_its_episodes_step_by_step_and_changes_nothing() {
        /// Counts the steps of the episodes of mission 1 and keeps their ends.
        #[derive(Default)]
        struct Count {
            begun: std::sync::Mutex<Vec<Episode>>,
            steps: std::sync::Mutex<Vec<(Episode, u32, bool)>>,
        }
        impl Watcher for Count {
            fn watches(&self, e: &Episode) -> bool {
                e.mission == 1
            }
            fn begin(&self, e: &Episode, env: &EnvState, _: &Observation) {
                assert_eq!(env.step, 0);
                self.begun.lock().unwrap().push(*e);
            }
            fn step(
                &self,
                e: &Episode,
                env: &EnvState,
                _: &Observation,
                _: &StepInfo,
                action: Option<&AssistantAction>,
                ended: bool,
            ) {
                assert!(action.is_some());
                self.steps.lock().unwrap().push((*e, env.step, ended));
            }
        }
        let (cfg, protocol) = quick();
        let mut zero = Zero;
        let plain = run(&cfg, &protocol, Some(&mut zero), |_, _| {}).unwrap();
        let count = Count::default();
        let mut zero = Zero;
        let watched = run_watched(
            &cfg,
            &protocol,
            vec![Some(&mut zero)],
            Some(&count),
            &|_, _| {},
        )
        .unwrap();
        // Debug text: NaN figures (undefined means) compare equal.
        assert_eq!(format!("{watched:?}"), format!("{plain:?}"));
        let begun = count.begun.into_inner().unwrap();
        assert_eq!(begun.len(), protocol.betas.len());
        let steps = count.steps.into_inner().unwrap();
        for e in &begun {
            let mine: Vec<_> = steps.iter().filter(|(x, ..)| x == e).collect();
            // Steps 1, 2, ... in order, the last one ending the episode.
            assert!(mine.iter().enumerate().all(|(i, s)| s.1 == i as u32 + 1));
            assert!(mine.iter().rev().skip(1).all(|s| !s.2));
            assert!(mine.last().unwrap().2);
        }
    }

    #[test]
    fn a_stopped_flight_gives_no_report_and_an_unstopped_one_the_usual() {
        let (cfg, protocol) = quick();
        let plain = run(&cfg, &protocol, Some(&mut Zero), |_, _| {}).unwrap();
        let stop = AtomicBool::new(false);
        let whole = run_stoppable(
            &cfg,
            &protocol,
            vec![Some(&mut Zero)],
            None,
            &stop,
            &|_, _| {},
        )
        .unwrap()
        .expect("nothing stopped it");
        assert_eq!(format!("{whole:?}"), format!("{plain:?}"));
        // Raised after the first finished episode: the flight ends before its last one.
        let seen = std::sync::atomic::AtomicUsize::new(0);
        let stopped = run_stoppable(
            &cfg,
            &protocol,
            vec![Some(&mut Zero)],
            None,
            &stop,
            &|done, _| {
                seen.store(done, Ordering::Relaxed);
                stop.store(true, Ordering::Relaxed);
            },
        )
        .unwrap();
        assert!(stopped.is_none());
        let seen = seen.into_inner();
        assert!(seen >= 1 && seen < protocol.episodes(), "{seen}");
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
    fn every_failure_has_one_cause() {
        let (cfg, protocol) = quick();
        for report in [
            run(&cfg, &protocol, None, |_, _| {}).unwrap(),
            run(&cfg, &protocol, Some(&mut Zero), |_, _| {}).unwrap(),
        ] {
            for b in &report.per_beta {
                for f in [&b.landing, &b.inspection] {
                    assert_eq!(f.failures.total(), f.tasks - f.successes, "{f:?}");
                    assert_eq!(f.failures.gave_up, f.gave_up, "{f:?}");
                }
            }
            assert_eq!(report.tasks.len(), 2 * 13);
            let failed = report.tasks.iter().filter(|t| !t.success).count() as u32;
            let counted: u32 = report
                .per_beta
                .iter()
                .map(|b| b.landing.failures.total() + b.inspection.failures.total())
                .sum();
            assert_eq!(failed, counted);
            assert!(
                report
                    .tasks
                    .iter()
                    .all(|t| t.success != t.failure.is_some())
            );
        }
        // The zero assistant never captures: its inspections are given up or never requested
        // or cut off, none is judged on its geometry.
        let zero = run(&cfg, &protocol, Some(&mut Zero), |_, _| {}).unwrap();
        for b in &zero.per_beta {
            let f = &b.inspection.failures;
            assert_eq!(f.position + f.yaw + f.wrong_platform, 0, "{f:?}");
        }
    }

    fn scores(misdirected: &[f32], other: &[f32]) -> RedScores {
        let mut s = RedScores::default();
        for &r in misdirected {
            s.add(r, true);
        }
        for &r in other {
            s.add(r, false);
        }
        s
    }

    #[test]
    fn red_scores_bin_by_the_pre_tanh_output_and_keep_the_ends_apart() {
        assert_eq!(RedScores::bin(0.0), RedScores::BINS / 2);
        assert!(RedScores::bin(-1.0) < RedScores::bin(-0.999));
        assert!(RedScores::bin(-0.999) < RedScores::bin(-0.99));
        assert!(RedScores::bin(0.99) < RedScores::bin(1.0));
        assert_eq!(RedScores::bin(f32::NAN), RedScores::bin(0.0));
        assert_eq!(RedScores::bin(-5.0), RedScores::bin(-1.0));
        assert_eq!(
            (RedScores::bin(-1.0), RedScores::bin(1.0)),
            (0, RedScores::BINS - 1)
        );
        assert!(RedScores::bin(f32::INFINITY) < RedScores::BINS);
    }

    #[test]
    fn red_auc_is_one_for_a_perfect_ranking_zero_reversed_and_half_for_none() {
        assert_eq!(scores(&[0.9, 0.5], &[-0.9, -0.5]).auc(), Some(1.0));
        assert_eq!(scores(&[-0.9, -0.5], &[0.9, 0.5]).auc(), Some(0.0));
        assert_eq!(scores(&[-1.0; 3], &[-1.0; 5]).auc(), Some(0.5));
        assert_eq!(scores(&[], &[0.3]).auc(), None);
        assert_eq!(scores(&[0.3], &[]).auc(), None);
    }

    proptest::proptest! {
        /// The histogram's area is the pairwise definition over the binned outputs, and
        /// merging histograms is scoring the steps together.
        #[test]
        fn red_auc_is_the_share_of_pairs_ranked_right(
            pos in proptest::collection::vec(-1.0f32..=1.0, 1..40),
            neg in proptest::collection::vec(-1.0f32..=1.0, 1..40),
            split in 0usize..40,
        ) {
            let mut wins = 0.0f64;
            for &p in &pos {
                for &n in &neg {
                    let (bp, bn) = (RedScores::bin(p), RedScores::bin(n));
                    wins += if bp > bn { 1.0 } else if bp == bn { 0.5 } else { 0.0 };
                }
            }
            let want = wins / (pos.len() * neg.len()) as f64;
            let got = scores(&pos, &neg).auc().unwrap() as f64;
            proptest::prop_assert!((got - want).abs() < 1e-5, "{got} vs {want}");
            let k = split.min(pos.len());
            let mut merged = scores(&pos[..k], &neg);
            merged.merge(&scores(&pos[k..], &[]));
            proptest::prop_assert_eq!(merged, scores(&pos, &neg));
        }
    }

    #[test]
    fn lights_are_counted_on_the_steps_they_are_shown() {
        /// Green on every step.
        struct Green;
        impl Assistant for Green {
            fn act(&mut self, obs: &[Observation]) -> Vec<AssistantAction> {
                let a = AssistantAction {
                    photo: -1.0,
                    red: -1.0,
                    green: 1.0,
                    ..AssistantAction::default()
                };
                vec![a; obs.len()]
            }
        }
        let (cfg, protocol) = quick();
        let alone = run(&cfg, &protocol, None, |_, _| {}).unwrap();
        let green = run(&cfg, &protocol, Some(&mut Green), |_, _| {}).unwrap();
        for (a, g) in alone.per_beta.iter().zip(&green.per_beta) {
            for k in [TaskKind::Land, TaskKind::Inspect] {
                let (a, g) = (a.kind(k).lights, g.kind(k).lights);
                assert_eq!(
                    (a.red_steps, a.green_steps),
                    (0, 0),
                    "unassisted: no lights"
                );
                assert!(g.steps > 0);
                assert_eq!(g.green_steps, g.steps, "{g:?}");
                assert_eq!(g.red_steps, 0);
                let scored = |h: [u32; RedScores::BINS]| h.iter().sum::<u32>();
                assert_eq!(
                    scored(a.red_scores.misdirected) + scored(a.red_scores.other),
                    0
                );
                assert_eq!(
                    (scored(g.red_scores.misdirected), scored(g.red_scores.other)),
                    (g.misdirected_steps, g.steps - g.misdirected_steps),
                    "every assisted step's red output is scored"
                );
                assert_eq!(g.green_recall(), (g.placed_steps > 0).then_some(1.0));
                assert!(g.green_placed_steps <= g.placed_steps);
            }
        }
        let placed: u32 = alone
            .per_beta
            .iter()
            .map(|b| b.landing.lights.placed_steps)
            .sum();
        assert!(placed > 0, "the pilot alone gets placed over its goal");
    }

    #[test]
    fn more_pilot_seeds_fly_more_pilots_in_the_same_order() {
        let (cfg, protocol) = quick();
        let one = run(&cfg, &protocol, None, |_, _| {}).unwrap();
        let three = protocol.clone().with_pilot_seeds(3);
        assert_eq!(three.episodes(), 3 * protocol.episodes());
        let three = run(&cfg, &three, None, |_, _| {}).unwrap();
        assert_eq!(three.tasks.len(), 3 * one.tasks.len());
        assert_eq!(three.per_beta[0].landing.tasks, 18);
        // Seed 0 of three flies the one-seed protocol's tasks.
        let seed0: Vec<_> = three.tasks.iter().filter(|t| t.pilot_seed == 0).collect();
        assert_eq!(seed0.len(), one.tasks.len());
        for (a, b) in seed0.iter().zip(&one.tasks) {
            assert_eq!(
                (a.beta_index, a.mission, a.task),
                (b.beta_index, b.mission, b.task)
            );
        }
        // The order does not depend on the assistant.
        let zero = run(&cfg, &protocol, Some(&mut Zero), |_, _| {}).unwrap();
        for (a, b) in zero.tasks.iter().zip(&one.tasks) {
            assert_eq!(
                (a.beta_index, a.mission, a.pilot_seed, a.task, a.kind),
                (b.beta_index, b.mission, b.pilot_seed, b.task, b.kind)
            );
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
