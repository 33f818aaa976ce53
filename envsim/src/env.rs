//! One environment's logic, apart from the physics world it shares with others: its mission
//! progress, pilot, RNG and the stages of a step that are not physics. The vector layer
//! ([`crate::vector`]) owns the physics worlds, runs the stages in order (see
//! [`crate::stage::Stage`]) and times them:
//! `command -> physics -> sensors -> tasks -> costs -> mission -> pilot -> observe`.
//! `command` and `tasks` to `observe` are methods here; each takes what the earlier ones
//! returned.

use crate::camera::CameraRig;
use crate::config::{ControllerConfig, EnvConfig};
use crate::costs::{AssistantCommand, Capture, CostInputs, CostTerms, step_costs};
use crate::episode::EpisodeSpec;
use crate::math::{UavPose, Vec2, Vec3, rotate_z, wrap_angle};
use crate::mission::{Mission, Task};
use crate::obs::{
    ActorInput, AssistantAction, CriticState, DecoderTargets, LATENT_DIM, Observation, PilotAction,
    PilotEstimate, TaskKind, TemporalRecord,
};
use crate::pilot::{Pilot, PilotView};
use crate::scene::{Platform, Scene};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// What the sensors read after the physics of a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sensors {
    pub pose: UavPose,
    pub linear_velocity: Vec3,
    pub angular_velocity: Vec3,
    /// Feet touching the goal platform, and touching anything.
    pub feet_on_goal: u8,
    pub feet_touching: u8,
}

/// How a task ended, with the paper's validation metrics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskOutcome {
    pub task: Task,
    pub success: bool,
    /// XY distance between the platform centre and the UAV at landing or capture, metres.
    pub position_error_m: f32,
    /// Yaw of the UAV minus the platform's, wrapped, degrees.
    pub yaw_error_deg: f32,
    /// Time from the start of the task to its end, seconds.
    pub duration_s: f32,
    /// XY distance from the UAV to the platform when the task started, metres.
    pub initial_distance_m: f32,
    /// XY distance flown during the task, metres.
    pub distance_travelled_m: f32,
    /// Photo requests of the pilot and captures of the assistant during the task.
    pub pilot_requests: u32,
    pub assistant_captures: u32,
    /// Steps from the pilot's request to the capture that ended an inspection.
    pub request_to_capture_steps: Option<u32>,
    /// The inspection ended because the pilot gave up waiting for a capture.
    pub timed_out: bool,
    /// Why the task failed (`None` for a success).
    #[serde(default)]
    pub failure: Option<FailureCause>,
}

/// Why a task failed: the first of its success conditions that it missed, in the order they
/// are checked (the goal platform, the position on it, the yaw; for tasks that did not end
/// with a landing or a capture: why not).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureCause {
    /// Came to rest on, or captured over, a platform other than the goal.
    WrongPlatform,
    /// Came to rest with fewer than four feet on the goal, or captured without the goal's four
    /// corners in view.
    Position,
    /// Landed or captured with the yaw error beyond the threshold.
    Yaw,
    /// A landing still open at the time limit with the UAV touching down, never at rest.
    NotAtRest,
    /// Still open at the episode's time limit, or never reached.
    TimeLimit,
    /// The pilot gave up waiting for a capture of its request.
    GaveUp,
    /// An inspection still open at the time limit that the pilot never requested.
    NeverRequested,
}

impl FailureCause {
    /// Every cause, in the order of [`FailureCause::name`]'s columns.
    pub const ALL: [FailureCause; 7] = [
        FailureCause::WrongPlatform,
        FailureCause::Position,
        FailureCause::Yaw,
        FailureCause::NotAtRest,
        FailureCause::TimeLimit,
        FailureCause::GaveUp,
        FailureCause::NeverRequested,
    ];

    pub fn name(self) -> &'static str {
        match self {
            FailureCause::WrongPlatform => "wrong_platform",
            FailureCause::Position => "position",
            FailureCause::Yaw => "yaw",
            FailureCause::NotAtRest => "not_at_rest",
            FailureCause::TimeLimit => "time_limit",
            FailureCause::GaveUp => "gave_up",
            FailureCause::NeverRequested => "never_requested",
        }
    }
}

/// Per-step extras (Gymnasium's `info`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepInfo {
    /// Every cost term on its own.
    pub costs: CostTerms,
    /// A task that ended this step.
    pub outcome: Option<TaskOutcome>,
    /// A capture that happened this step.
    pub capture: Option<Capture>,
    /// The pilot requested a photo in the action applied this step.
    pub pilot_requested_photo: bool,
    /// The env was already finished before this step (autoreset off): nothing was simulated
    /// for it and its result repeats the final observation with zero cost.
    pub inactive: bool,
    /// With same-step autoreset, the last observation of the episode that just ended (the
    /// result's `obs` is then the first of the next episode).
    pub final_observation: Option<Box<Observation>>,
    /// Totals of the episode that ended this step.
    pub episode: Option<EpisodeSummary>,
    /// The kind of the task the step was flown for (`None` once the mission is over).
    #[serde(default)]
    pub task: Option<TaskKind>,
    /// After the step the UAV is within the task's success tolerance of its goal
    /// ([`EnvState::placed`]).
    #[serde(default)]
    pub placed: bool,
    /// After the step the pilot heads for a platform that is not its goal
    /// ([`EnvState::misdirected`]).
    #[serde(default)]
    pub misdirected: bool,
    /// The task still open when the episode hit its time limit, and why it failed.
    #[serde(default)]
    pub cut_off: Option<(TaskKind, FailureCause)>,
}

/// Totals of one episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    pub steps: u32,
    pub cost: CostTerms,
    /// Tasks of the mission (of each kind: `landing_tasks`, `inspection_tasks`), and those that
    /// ended (`tasks_done`; per kind `landings`, `inspections`: attempts, given-up inspections
    /// included). Tasks that did not end were cut off by the time limit.
    pub tasks: u32,
    pub tasks_done: u32,
    pub landing_tasks: u32,
    pub inspection_tasks: u32,
    pub landings: u32,
    pub landing_successes: u32,
    pub inspections: u32,
    pub inspection_successes: u32,
}

/// The result of one env step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepResult {
    pub obs: Observation,
    /// Total cost of the step (lower is better).
    pub cost: f32,
    /// The mission is over (all tasks ended).
    pub terminated: bool,
    /// The episode hit the time limit.
    pub truncated: bool,
    pub info: StepInfo,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
struct TaskTracker {
    start_step: u32,
    initial_distance: f32,
    travelled: f32,
    last_xy: Vec2,
    pilot_requests: u32,
    captures: u32,
}

/// The state of one env apart from its physics bodies. Serialisable for snapshots.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvState {
    pub scene: Scene,
    pub mission: Mission,
    pub task_index: usize,
    pub pilot: Pilot,
    noise_rng: ChaCha8Rng,
    /// Draws the next training episode on autoreset.
    pub(crate) episode_rng: ChaCha8Rng,
    pub step: u32,
    /// Step at which the pending photo request was made.
    pending_since: Option<u32>,
    /// The pilot's action to be applied in the next step (shown in the observation).
    pub pilot_action: PilotAction,
    /// The assistant's action of the last step.
    pub prev_assistant: AssistantAction,
    prev_pilot: PilotAction,
    touchdown_armed: bool,
    tracker: TaskTracker,
    pub done: bool,
    pub summary: EpisodeSummary,
    pub last_obs: Option<Observation>,
}

/// The command of one step: blended, noised and made safe.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Command {
    pub velocity: Vec3,
    pub yaw_rate: f32,
}

/// What stage `tasks` found: the input of the later stages.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskEvents {
    /// The task the step was flown for (`None` once the mission is over).
    pub task: Option<Task>,
    /// The pilot's action applied this step.
    pub pilot: PilotAction,
    /// The task ended this step.
    pub outcome: Option<TaskOutcome>,
    /// A capture happened this step.
    pub capture: Option<Capture>,
    /// The UAV came to rest: a successful landing or not.
    pub landing: Option<bool>,
    /// Steps since the photo request still pending after this step.
    pub pending_request_steps: Option<u32>,
    /// After the step: the UAV is placed for the task, the pilot heads for another platform.
    pub placed: bool,
    pub misdirected: bool,
}

/// Whether the episode is over after stage `mission`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Ending {
    /// The mission is over (all tasks ended).
    pub terminated: bool,
    /// The episode hit the time limit.
    pub truncated: bool,
    /// The task the time limit cut off, and why it failed.
    pub cut_off: Option<(TaskKind, FailureCause)>,
}

/// Whether a UAV at `pose` is within a `kind` task's success tolerance of its goal `g`: yaw
/// within the threshold and, for an inspection, the goal's four corners in view (a capture
/// now would succeed); for a landing, all four feet above the goal's top (a descent now would
/// land on it).
pub fn placed(
    cfg: &EnvConfig,
    rig: &CameraRig,
    kind: TaskKind,
    g: &Platform,
    pose: &UavPose,
) -> bool {
    if wrap_angle(pose.yaw - g.yaw).abs() > cfg.yaw_threshold_deg.to_radians() {
        return false;
    }
    match kind {
        TaskKind::Inspect => rig.corners_visible(pose, g),
        TaskKind::Land => {
            let u = &cfg.uav;
            [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)]
                .iter()
                .all(|&(sx, sy)| {
                    let foot = pose.to_env(Vec3::new(sx * u.leg_x_m, sy * u.leg_y_m, 0.0));
                    g.contains_xy(Vec2::new(foot.x, foot.y), 0.0)
                })
        }
    }
}

impl EnvState {
    /// A fresh episode. The UAV body itself is placed by the vector layer.
    pub fn new(cfg: &EnvConfig, spec: &EpisodeSpec, episode_rng: ChaCha8Rng) -> Self {
        let mut pilot = Pilot::new(spec.pilot, spec.pilot_det_seed, spec.pilot_nondet_seed);
        if let Some(first) = spec.mission.tasks.first() {
            pilot.begin_task(&cfg.pilot, first.kind, spec.scene.platforms[first.platform]);
        }
        let xy = Vec2::new(spec.start.position.x, spec.start.position.y);
        let mut s = Self {
            scene: spec.scene.clone(),
            mission: spec.mission.clone(),
            task_index: 0,
            pilot,
            noise_rng: ChaCha8Rng::seed_from_u64(spec.noise_seed),
            episode_rng,
            step: 0,
            pending_since: None,
            pilot_action: PilotAction::default(),
            prev_assistant: AssistantAction::default(),
            prev_pilot: PilotAction::default(),
            touchdown_armed: true,
            tracker: TaskTracker::default(),
            done: false,
            summary: EpisodeSummary {
                tasks: spec.mission.tasks.len() as u32,
                landing_tasks: spec.mission.count(TaskKind::Land),
                inspection_tasks: spec.mission.count(TaskKind::Inspect),
                ..EpisodeSummary::default()
            },
            last_obs: None,
        };
        s.start_tracker(xy, 0);
        s
    }

    /// The current task, if the mission is not over.
    pub fn task(&self) -> Option<Task> {
        self.mission.tasks.get(self.task_index).copied()
    }

    /// The goal platform: the current task's, or the last task's once the mission is over.
    pub fn goal(&self) -> Option<&Platform> {
        let t = self.task().or_else(|| self.mission.tasks.last().copied())?;
        self.scene.platforms.get(t.platform)
    }

    fn start_tracker(&mut self, xy: Vec2, step: u32) {
        let d = self.goal().map(|g| (g.center - xy).length()).unwrap_or(0.0);
        self.tracker = TaskTracker {
            start_step: step,
            initial_distance: d,
            travelled: 0.0,
            last_xy: xy,
            pilot_requests: 0,
            captures: 0,
        };
    }

    /// Height of the feet above the highest surface under the UAV centre (floor or platform).
    pub fn height_above_surface(&self, cfg: &EnvConfig, position: Vec3) -> f32 {
        let xy = Vec2::new(position.x, position.y);
        let ground = self
            .scene
            .platforms
            .iter()
            .filter(|p| p.contains_xy(xy, 0.0))
            .map(|p| p.height)
            .fold(0.0, f32::max);
        (position.z - cfg.uav.foot_drop() - ground).max(0.0)
    }

    fn height_above_goal(&self, cfg: &EnvConfig, position: Vec3) -> f32 {
        let top = self.goal().map(|g| g.height).unwrap_or(0.0);
        (position.z - cfg.uav.foot_drop() - top).max(0.0)
    }

    /// Stage `command`: the mean of pilot and assistant (the pilot's alone when unassisted),
    /// plus clipped Gaussian noise whose std grows near the ground, then the safety system.
    pub fn command(
        &mut self,
        cfg: &EnvConfig,
        assistant: Option<&AssistantAction>,
        pose: &UavPose,
    ) -> Command {
        let c = &cfg.controller;
        let pilot = self.pilot_action;
        let (mut v, mut w) = match assistant {
            Some(a) => crate::blend::Blend::new(c).command(&pilot, a.velocity, a.yaw_rate),
            None => (pilot.velocity, pilot.yaw_rate),
        };
        let h = self.height_above_surface(cfg, pose.position);
        let ge = (1.0 - h / c.ground_effect_height_m).max(0.0);
        let std = c.noise_std + c.ground_effect_std * ge;
        let clip = c.noise_clip;
        let mut noise = |s: f32| {
            if s > 0.0 {
                Normal::new(0.0, s)
                    .unwrap()
                    .sample(&mut self.noise_rng)
                    .clamp(-clip, clip)
            } else {
                0.0
            }
        };
        v += Vec3::new(noise(std), noise(std), noise(std));
        w += noise(c.yaw_noise_std);
        // Safety system: outside the safe zone, replace any outward motion by an inward push;
        // above the ceiling, descend.
        let xy = Vec2::new(pose.position.x, pose.position.y);
        let r = xy.length();
        if r > cfg.scene.safe_radius_m {
            let out = xy / r;
            let radial = v.x * out.x + v.y * out.y;
            let push = -c.safety_push_speed - radial.max(0.0);
            v.x += push * out.x;
            v.y += push * out.y;
        }
        if pose.position.z > cfg.scene.ceiling_m && v.z > -0.3 {
            v.z = -0.3;
        }
        let hs = Vec2::new(v.x, v.y).length();
        if hs > c.max_horizontal_speed {
            let k = c.max_horizontal_speed / hs;
            v.x *= k;
            v.y *= k;
        }
        v.z = v.z.clamp(-c.max_vertical_speed, c.max_vertical_speed);
        w = w.clamp(-c.max_yaw_rate, c.max_yaw_rate);
        Command {
            velocity: v,
            yaw_rate: w,
        }
    }

    /// Stage `tasks`: counts the step, tracks the distance flown, then judges the current
    /// task: photo requests and captures (an inspection succeeds on a capture after a request,
    /// within the yaw threshold, with the goal's four corners in view), touchdowns (a landing
    /// succeeds at rest with four feet on the goal, within the yaw threshold, when the pilot
    /// meant to land) and the pilot giving up on a pending request. A task that ended clears
    /// the request.
    pub fn tasks(
        &mut self,
        cfg: &EnvConfig,
        rig: &CameraRig,
        assistant: Option<&AssistantAction>,
        s: &Sensors,
    ) -> TaskEvents {
        let pose = s.pose;
        let applied_pilot = self.pilot_action;
        let task = self.task();
        let yaw_thr = cfg.yaw_threshold_deg.to_radians();
        let xy = Vec2::new(pose.position.x, pose.position.y);
        self.tracker.travelled += (xy - self.tracker.last_xy).length();
        self.tracker.last_xy = xy;
        self.step += 1;
        let step_now = self.step;

        let mut outcome: Option<TaskOutcome> = None;
        let mut capture: Option<Capture> = None;
        let mut landing: Option<bool> = None;
        let yaw_error = |g: &Platform| wrap_angle(pose.yaw - g.yaw);
        if applied_pilot.photo && task.is_some_and(|t| t.kind == TaskKind::Inspect) {
            self.tracker.pilot_requests += 1;
            if self.pending_since.is_none() {
                self.pending_since = Some(step_now - 1);
            }
        }
        let captured = match assistant {
            Some(a) => a.photo_on(),
            None => applied_pilot.photo,
        };
        if captured {
            self.tracker.captures += assistant.is_some() as u32;
            let requested = self.pending_since.is_some();
            let goal = self.goal().copied();
            let success = match (task, goal) {
                (Some(t), Some(g)) if t.kind == TaskKind::Inspect && requested => {
                    yaw_error(&g).abs() <= yaw_thr && rig.corners_visible(&pose, &g)
                }
                _ => false,
            };
            let pixel_fraction = match goal {
                Some(g) if success => rig.platform_pixel_fraction(&pose, &g),
                _ => 0.0,
            };
            capture = Some(Capture {
                success,
                pixel_fraction,
            });
            if requested && let (Some(t), Some(g)) = (task, goal) {
                let waited = step_now - 1 - self.pending_since.unwrap();
                let mut o = self.outcome(cfg, t, &g, &pose, success, Some(waited), false);
                o.failure = (!success)
                    .then(|| self.miss(t, &pose, || !rig.corners_visible(&pose, &g), yaw_thr));
                outcome = Some(o);
            }
        }
        if outcome.is_none()
            && let Some(since) = self.pending_since
            && step_now - since >= cfg.pilot.photo_timeout_steps
            && let (Some(t), Some(g)) = (task, self.goal().copied())
        {
            let mut o = self.outcome(cfg, t, &g, &pose, false, None, true);
            o.failure = Some(FailureCause::GaveUp);
            outcome = Some(o);
        }
        let resting = s.linear_velocity.length() < cfg.controller.rest_speed
            && s.angular_velocity.z.abs() < cfg.controller.rest_yaw_rate
            && s.feet_touching > 0;
        if s.feet_touching == 0 {
            self.touchdown_armed = true;
        }
        if outcome.is_none() && resting && self.touchdown_armed {
            self.touchdown_armed = false;
            match (task, self.goal().copied()) {
                (Some(t), Some(g)) if t.kind == TaskKind::Land => {
                    let success = self.pilot.intends_to_land()
                        && s.feet_on_goal == 4
                        && yaw_error(&g).abs() <= yaw_thr;
                    landing = Some(success);
                    let mut o = self.outcome(cfg, t, &g, &pose, success, None, false);
                    o.failure =
                        (!success).then(|| self.miss(t, &pose, || s.feet_on_goal < 4, yaw_thr));
                    outcome = Some(o);
                }
                // Coming to rest during an inspection is a failed landing (the pilot did not
                // intend to land), but the inspection goes on.
                (Some(_), _) => landing = Some(false),
                (None, _) => {}
            }
        }
        if outcome.is_some() {
            self.pending_since = None;
        }
        let (placed, misdirected) = match (task, self.goal().copied()) {
            (Some(t), Some(g)) => (placed(cfg, rig, t.kind, &g, &pose), self.misdirected(t)),
            _ => (false, false),
        };
        TaskEvents {
            task,
            pilot: applied_pilot,
            outcome,
            capture,
            landing,
            pending_request_steps: self.pending_since.map(|since| step_now - 1 - since),
            placed,
            misdirected,
        }
    }

    /// Whether the pilot heads for a platform other than task `t`'s goal: the platform nearest
    /// to its goal estimate is another.
    pub fn misdirected(&self, t: Task) -> bool {
        self.scene
            .nearest_platform(self.pilot.estimate.position)
            .is_some_and(|i| i != t.platform)
    }

    /// The first success condition that a failed landing or capture of task `t` at `pose`
    /// missed: the platform under the UAV, then `position_missed`, then the yaw.
    fn miss(
        &self,
        t: Task,
        pose: &UavPose,
        position_missed: impl FnOnce() -> bool,
        yaw_threshold: f32,
    ) -> FailureCause {
        let xy = Vec2::new(pose.position.x, pose.position.y);
        let goal_yaw = self.scene.platforms[t.platform].yaw;
        if self
            .scene
            .platform_under(xy)
            .is_some_and(|i| i != t.platform)
        {
            FailureCause::WrongPlatform
        } else if position_missed() {
            FailureCause::Position
        } else if wrap_angle(pose.yaw - goal_yaw).abs() > yaw_threshold {
            FailureCause::Yaw
        } else {
            // Every geometric condition held: the pilot did not mean it (a landing the pilot
            // did not intend); counted with the position, the condition the assistant controls.
            FailureCause::Position
        }
    }

    /// Stage `costs`: the paper's cost terms of the step (appendix B, Policy Module
    /// Training), added to the episode's totals.
    pub fn costs(
        &mut self,
        cfg: &EnvConfig,
        assistant: Option<&AssistantAction>,
        s: &Sensors,
        events: &TaskEvents,
    ) -> CostTerms {
        let inputs = CostInputs {
            task: events.task.map(|t| t.kind),
            landing: events.landing,
            height_above_goal: self.height_above_goal(cfg, s.pose.position),
            linear_velocity: s.linear_velocity,
            yaw_rate: s.angular_velocity.z,
            pending_request_steps: events.pending_request_steps,
            capture: events.capture,
            request_given_up: events.outcome.as_ref().is_some_and(|o| o.timed_out),
            pilot_velocity: events.pilot.velocity,
            pilot_yaw_rate: events.pilot.yaw_rate,
            assistant: assistant.map(|a| assistant_command(&cfg.controller, a)),
        };
        let terms = step_costs(&cfg.costs, &inputs);
        self.summary.cost.accumulate(&terms);
        self.summary.steps = self.step;
        terms
    }

    /// Stage `mission`: on an outcome, counts it and moves the pilot to the next task, or
    /// ends the mission after the last; then whether the episode is over.
    pub fn advance_mission(
        &mut self,
        cfg: &EnvConfig,
        s: &Sensors,
        outcome: Option<&TaskOutcome>,
    ) -> Ending {
        let mut terminated = false;
        if let Some(o) = outcome {
            self.summary.tasks_done += 1;
            match o.task.kind {
                TaskKind::Land => {
                    self.summary.landings += 1;
                    self.summary.landing_successes += o.success as u32;
                }
                TaskKind::Inspect => {
                    self.summary.inspections += 1;
                    self.summary.inspection_successes += o.success as u32;
                }
            }
            self.pilot.capture_served();
            self.task_index += 1;
            match self.task() {
                Some(next) => {
                    let goal = self.scene.platforms[next.platform];
                    self.pilot.begin_task(&cfg.pilot, next.kind, goal);
                    let xy = Vec2::new(s.pose.position.x, s.pose.position.y);
                    self.start_tracker(xy, self.step);
                }
                None => {
                    self.pilot.finish();
                    terminated = true;
                }
            }
        }
        let truncated = !terminated && self.step >= cfg.max_steps;
        self.done = terminated || truncated;
        let cut_off = if truncated {
            self.task().map(|t| {
                let cause = match t.kind {
                    TaskKind::Land if s.feet_touching > 0 => FailureCause::NotAtRest,
                    TaskKind::Inspect if self.tracker.pilot_requests == 0 => {
                        FailureCause::NeverRequested
                    }
                    _ => FailureCause::TimeLimit,
                };
                (t.kind, cause)
            })
        } else {
            None
        };
        Ending {
            terminated,
            truncated,
            cut_off,
        }
    }

    /// Stage `pilot`: the simulated pilot's action for the next step, from what it sees
    /// now (the assistant's command and lights of this step, `None` when unassisted).
    pub fn pilot_act(&mut self, cfg: &EnvConfig, assistant: Option<&AssistantAction>, s: &Sensors) {
        let assistant_cmd = assistant.map(|a| assistant_command(&cfg.controller, a));
        let view = PilotView {
            position: s.pose.position,
            yaw: s.pose.yaw,
            velocity: s.linear_velocity,
            height_above_goal: self.height_above_goal(cfg, s.pose.position),
            assistant: assistant_cmd.map(|a| (a.velocity, a.yaw_rate)),
            red_shown: cfg.pilot.sees_lights && assistant_cmd.is_some_and(|a| a.red),
            green_shown: cfg.pilot.sees_lights && assistant_cmd.is_some_and(|a| a.green),
            request_pending: self.pending_since.is_some(),
        };
        self.prev_pilot = self.pilot_action;
        self.prev_assistant = assistant.copied().unwrap_or_default();
        self.pilot_action = self.pilot.act(&cfg.pilot, cfg.step_dt_s, &view);
    }

    /// Stage `observe`: the observation of the current state, kept as the last one.
    pub fn observe(&mut self, cfg: &EnvConfig, s: &Sensors) -> Observation {
        let obs = self.observation(cfg, s);
        self.last_obs = Some(obs);
        obs
    }

    /// The step's result from what its stages returned (without autoreset handling).
    pub fn step_result(
        &self,
        obs: Observation,
        terms: CostTerms,
        events: TaskEvents,
        ending: Ending,
    ) -> StepResult {
        StepResult {
            obs,
            cost: terms.total(),
            terminated: ending.terminated,
            truncated: ending.truncated,
            info: StepInfo {
                costs: terms,
                outcome: events.outcome,
                capture: events.capture,
                pilot_requested_photo: events.pilot.photo,
                inactive: false,
                final_observation: None,
                episode: self.done.then_some(self.summary),
                task: events.task.map(|t| t.kind),
                placed: events.placed,
                misdirected: events.misdirected,
                cut_off: ending.cut_off,
            },
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn outcome(
        &self,
        cfg: &EnvConfig,
        task: Task,
        goal: &Platform,
        pose: &UavPose,
        success: bool,
        request_to_capture_steps: Option<u32>,
        timed_out: bool,
    ) -> TaskOutcome {
        let xy = Vec2::new(pose.position.x, pose.position.y);
        TaskOutcome {
            task,
            success,
            position_error_m: (xy - goal.center).length(),
            yaw_error_deg: wrap_angle(pose.yaw - goal.yaw).to_degrees(),
            duration_s: (self.step - self.tracker.start_step) as f32 * cfg.step_dt_s,
            initial_distance_m: self.tracker.initial_distance,
            distance_travelled_m: self.tracker.travelled,
            pilot_requests: self.tracker.pilot_requests,
            assistant_captures: self.tracker.captures,
            request_to_capture_steps,
            timed_out,
            failure: None,
        }
    }

    /// The observation of the current state.
    pub fn observation(&self, cfg: &EnvConfig, s: &Sensors) -> Observation {
        let pose = s.pose;
        let goal = self.goal().copied().unwrap_or(Platform {
            center: Vec2::ZERO,
            yaw: 0.0,
            width: 0.0,
            length: 0.0,
            height: 0.0,
        });
        let kind = self
            .task()
            .or_else(|| self.mission.tasks.last().copied())
            .map(|t| t.kind)
            .unwrap_or(TaskKind::Land);
        // Without a task (a finished mission) the estimate is of nothing: zeros.
        let estimate = self
            .task()
            .map(|t| {
                let est = self.pilot.estimate;
                let off = est.position - goal.center;
                let b = rotate_z(Vec3::new(off.x, off.y, 0.0), -pose.yaw);
                PilotEstimate {
                    offset_body: Vec2::new(b.x, b.y),
                    relative_yaw: wrap_angle(est.yaw - goal.yaw),
                    misdirected: self.misdirected(t),
                }
            })
            .unwrap_or_default();
        Observation {
            temporal: TemporalRecord {
                latent: [0.0; LATENT_DIM],
                prev_pilot: self.prev_pilot,
                prev_assistant: self.prev_assistant,
            },
            actor: ActorInput {
                pilot: self.pilot_action,
            },
            critic: CriticState {
                position: pose.position,
                yaw: pose.yaw,
                linear_velocity: s.linear_velocity,
                angular_velocity: s.angular_velocity,
                pilot: self.pilot_action,
                assistant: self.prev_assistant,
                goal_offset_body: pose.to_body(goal.top_center()),
                goal_relative_yaw: wrap_angle(goal.yaw - pose.yaw),
                task: kind,
                goal_size: Vec3::new(goal.width, goal.length, goal.height),
                patience: self.pilot.patience,
                red: self.pilot.red_state(),
                green: self.pilot.green_state(),
                objective: self.pilot.objective(),
                estimate,
            },
            targets: DecoderTargets {
                linear_velocity: s.linear_velocity,
                angular_velocity: s.angular_velocity,
                outstanding_capture_s: self
                    .pending_since
                    .map(|since| (self.step - since) as f32 * cfg.step_dt_s)
                    .unwrap_or(0.0),
                red_state: self.pilot.red_state(),
                green_state: self.pilot.green_state(),
            },
            pose,
        }
    }

    /// The pilot's first action of an episode, from the start state, and the first
    /// observation.
    pub fn first_action(&mut self, cfg: &EnvConfig, s: &Sensors) -> Observation {
        self.pilot_act(cfg, None, s);
        self.observe(cfg, s)
    }
}

/// The assistant's action as a command: velocity and yaw rate scaled to physical units,
/// lights on or off.
fn assistant_command(c: &ControllerConfig, a: &AssistantAction) -> AssistantCommand {
    AssistantCommand {
        velocity: a.velocity * c.assistant_speed_scale,
        yaw_rate: a.yaw_rate * c.assistant_yaw_rate_scale,
        red: a.red_on(),
        green: a.green_on(),
    }
}
