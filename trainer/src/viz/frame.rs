//! One step of a flight as the viewers show it ([`Frame`]): read from the env after the step,
//! never written back, so watching a flight changes nothing of it.

use envsim::EnvConfig;
use envsim::blend::Blend;
use envsim::costs::CostTerms;
use envsim::env::{EnvState, FailureCause, StepInfo};
use envsim::math::{UavPose, Vec3};
use envsim::obs::{AssistantAction, Observation, PilotAction, TaskKind};
use envsim::pilot::{GoalEstimate, LightState};
use serde::Serialize;

/// How much an event matters on the timeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Info,
    Warning,
    Error,
}

/// Something that happened in a step: a task started, a capture was requested or taken, a
/// landing, a give-up, a failed task and why, the end of the episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Event {
    pub level: Level,
    pub text: String,
}

/// One step of a flight: the pose after it, the commands applied in it, the pilot's state after
/// it, the step's cost terms and events.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Steps flown (0 at the episode's start).
    pub step: u32,
    /// Simulated time since the episode's start, nanoseconds (whole microseconds per step).
    pub time_ns: u64,
    pub pose: UavPose,
    /// The pilot's action applied in the step.
    pub pilot: PilotAction,
    /// The assistant's action applied in the step (`None`: the pilot alone).
    pub assistant: Option<AssistantAction>,
    /// The blend of the two (world velocity m/s, yaw rate rad/s) before noise and the safety
    /// system; the pilot's command alone when unassisted.
    pub blend: (Vec3, f32),
    pub patience: f32,
    pub light: LightState,
    pub costs: CostTerms,
    /// The current task's kind and goal platform (`None` once the mission is over).
    pub task: Option<(TaskKind, usize)>,
    pub task_index: usize,
    /// The pilot's estimate of where its goal is.
    pub estimate: GoalEstimate,
    pub events: Vec<Event>,
}

fn kind_name(k: TaskKind) -> &'static str {
    match k {
        TaskKind::Land => "landing",
        TaskKind::Inspect => "inspection",
    }
}

fn task_text(env: &EnvState) -> Option<Event> {
    env.task().map(|t| Event {
        level: Level::Info,
        text: format!(
            "task {} of {}: {} on platform {}",
            env.task_index + 1,
            env.mission.tasks.len(),
            kind_name(t.kind),
            t.platform
        ),
    })
}

impl Frame {
    fn of(env: &EnvState, cfg: &EnvConfig, obs: &Observation, step: u32) -> Self {
        Self {
            step,
            time_ns: u64::from(step) * (f64::from(cfg.step_dt_s) * 1e6).round() as u64 * 1000,
            pose: obs.pose,
            pilot: PilotAction::default(),
            assistant: None,
            blend: (Vec3::ZERO, 0.0),
            patience: env.pilot.patience,
            light: env.pilot.light,
            costs: CostTerms::default(),
            task: env.task().map(|t| (t.kind, t.platform)),
            task_index: env.task_index,
            estimate: env.pilot.estimate,
            events: Vec::new(),
        }
    }

    /// A frame with every field present (an assistant's too), for the plots' schema.
    pub fn example() -> Self {
        Self {
            step: 0,
            time_ns: 0,
            pose: UavPose {
                position: Vec3::ZERO,
                yaw: 0.0,
            },
            pilot: PilotAction::default(),
            assistant: Some(AssistantAction::default()),
            blend: (Vec3::ZERO, 0.0),
            patience: 1.0,
            light: LightState::NoLight,
            costs: CostTerms::default(),
            task: None,
            task_index: 0,
            estimate: GoalEstimate {
                position: envsim::math::Vec2::ZERO,
                yaw: 0.0,
            },
            events: Vec::new(),
        }
    }

    /// The episode's start: the first task.
    pub fn start(env: &EnvState, cfg: &EnvConfig, obs: &Observation) -> Self {
        let mut f = Self::of(env, cfg, obs, 0);
        f.events.extend(task_text(env));
        f
    }

    /// The step that led to `env` and `obs` (`info` its extras, `action` the assistant's
    /// action, `task_before` the task index before it, `ended` the episode's end).
    pub fn step(
        env: &EnvState,
        cfg: &EnvConfig,
        obs: &Observation,
        info: &StepInfo,
        action: Option<&AssistantAction>,
        task_before: usize,
        ended: bool,
    ) -> Self {
        let mut f = Self::of(env, cfg, obs, env.step);
        let pilot = obs.temporal.prev_pilot;
        f.pilot = pilot;
        f.assistant = action.copied();
        f.blend = match action {
            Some(a) => Blend::new(&cfg.controller).command(&pilot, a.velocity, a.yaw_rate),
            None => (pilot.velocity, pilot.yaw_rate),
        };
        f.costs = info.costs;
        let mut push = |level, text: String| f.events.push(Event { level, text });
        if info.pilot_requested_photo {
            push(Level::Info, "the pilot requests a capture".into());
        }
        if let Some(c) = info.capture {
            if c.success {
                let fills = 100.0 * c.pixel_fraction;
                push(
                    Level::Info,
                    format!("capture as requested (the goal fills {fills:.1} % of the view)"),
                );
            } else {
                push(Level::Warning, "capture failed".into());
            }
        }
        if let Some(o) = &info.outcome {
            let kind = kind_name(o.task.kind);
            if o.timed_out {
                push(
                    Level::Warning,
                    "the pilot gives up waiting for a capture".into(),
                );
            }
            if o.task.kind == TaskKind::Land {
                push(
                    Level::Info,
                    format!(
                        "landing, {:.2} m and {:.0} deg off the goal",
                        o.position_error_m, o.yaw_error_deg
                    ),
                );
            }
            match o.failure {
                None => push(Level::Info, format!("{kind} succeeded")),
                Some(c) => push(Level::Error, failure_text(kind, c)),
            }
        }
        if let Some((kind, cause)) = info.cut_off {
            push(Level::Error, failure_text(kind_name(kind), cause));
        }
        if env.task_index != task_before
            && let Some(e) = task_text(env)
        {
            f.events.push(e);
        }
        if ended {
            f.events.push(Event {
                level: Level::Info,
                text: format!(
                    "episode over after {} steps ({} of {} tasks ended)",
                    env.step, env.summary.tasks_done, env.summary.tasks
                ),
            });
        }
        f
    }

    /// Whether the assistant showed red and green in the step.
    pub fn lights_shown(&self) -> (bool, bool) {
        self.assistant
            .map_or((false, false), |a| (a.red_on(), a.green_on()))
    }

    /// The per-step plot values: the three commands, patience, the pilot's light state, the
    /// lights shown, the cost terms and their total.
    pub fn plots(&self) -> Plots {
        let cmd = |v: Vec3, w: f32| Command {
            vx: v.x,
            vy: v.y,
            vz: v.z,
            yaw_rate: w,
        };
        let (red, green) = self.lights_shown();
        Plots {
            step: self.step,
            pilot: cmd(self.pilot.velocity, self.pilot.yaw_rate),
            assistant: self.assistant.map(|a| cmd(a.velocity, a.yaw_rate)),
            blend: cmd(self.blend.0, self.blend.1),
            pilot_photo: self.pilot.photo,
            assistant_photo: self.assistant.is_some_and(|a| a.photo_on()),
            patience: self.patience,
            pilot_state: light_name(self.light),
            pilot_red: self.light == LightState::Red,
            pilot_green: self.light == LightState::Green,
            red_shown: red,
            green_shown: green,
            cost: self.costs.total(),
            costs: CostTerms::NAMES
                .iter()
                .zip(self.costs.to_array())
                .map(|(n, v)| (n.to_string(), v))
                .collect(),
        }
    }
}

fn failure_text(kind: &str, c: FailureCause) -> String {
    format!("{kind} failed: {}", c.name())
}

/// The name of a pilot's light state.
pub fn light_name(l: LightState) -> &'static str {
    match l {
        LightState::NoLight => "no_light",
        LightState::Red => "red",
        LightState::Green => "green",
        LightState::Frustrated => "frustrated",
    }
}

/// A command: world velocity (m/s; the assistant's normalised to [-1, 1]) and yaw rate.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Command {
    pub vx: f32,
    pub vy: f32,
    pub vz: f32,
    pub yaw_rate: f32,
}

/// The per-step plot message (`/plots`, JSON).
#[derive(Clone, Debug, Serialize)]
pub struct Plots {
    pub step: u32,
    /// The pilot's command, m/s and rad/s.
    pub pilot: Command,
    /// The assistant's motion output, in [-1, 1] (scaled by the controller's assistant scales
    /// before the blend).
    pub assistant: Option<Command>,
    /// The blend, m/s and rad/s.
    pub blend: Command,
    pub pilot_photo: bool,
    pub assistant_photo: bool,
    pub patience: f32,
    pub pilot_state: &'static str,
    pub pilot_red: bool,
    pub pilot_green: bool,
    pub red_shown: bool,
    pub green_shown: bool,
    pub cost: f32,
    pub costs: std::collections::BTreeMap<String, f32>,
}
