//! The guide: a scripted assistant that reads the critic's privileged state (the goal
//! platform's offset and yaw, the pending photo request) and flies the blend to the goal.
//!
//! It is not a policy one could deploy (no real assistant knows the goal), but it answers two
//! questions: how far an assistant can lift the pilot in this environment (its validation
//! figures are an upper reference for learned assistants), and, as a behaviour policy in some
//! of the training envs, it shows the critics what helping looks like (off-policy data for
//! TD3, whose target actions always come from the learned actor).
//!
//! Each step it chooses the command a perfectly informed pilot would give (fly over the goal
//! and align with it; on a landing, descend once placed; on an inspection, hold the
//! inspection height once the pilot inspects) and outputs the action that makes the
//! half-and-half blend with the pilot's stick equal that command. While a photo request is
//! pending it captures once the UAV is placed, just before the pilot would give up, and, as
//! [`GuideCapture`] says, on the request itself or only once the whole goal is in view. It
//! shows green while the essential action would succeed a few steps
//! later, when the pilot acts on it ([`crate::env::placed`] with margin): a landing's descent
//! while the UAV is centred over the goal, a capture while the whole goal is in view. So a
//! pilot who needs green to progress does the essential action there, one who may react
//! does it sooner, and the learned actor, whose prior it can be, learns when green pays.
//! With [`Guide::with_red`] it shows red while the pilot heads for another platform (the
//! platform nearest its goal estimate is not the goal, [`crate::obs::PilotEstimate`]) within
//! its reach, where it flies to the goal itself: red slows the pilot's stick, so the blend is
//! more the guide's and the pilot's estimate follows the guide sooner. With
//! [`Guide::with_red_reach`] its red reaches farther than its motion: there it only slows a
//! misled pilot, whose estimate then has longer to come right before it arrives. Without
//! red, it shows no red.

use crate::blend::Blend;
use crate::camera::CameraRig;
use crate::config::EnvConfig;
use crate::env::placed;
use crate::math::{UavPose, Vec2, Vec3, wrap_angle};
use crate::obs::{AssistantAction, CriticState, Objective, Observation, TaskKind};
use crate::scene::Platform;
use crate::validation::Assistant;
use serde::{Deserialize, Serialize};

/// Horizontal offset (m) and yaw error (degrees) within which the UAV counts as placed over
/// the goal.
const PLACED_M: f32 = 0.08;
const PLACED_YAW_DEG: f32 = 8.0;
/// Inspection height tolerance (m) and the UAV's speed limit (m/s) for a capture.
const HEIGHT_TOL_M: f32 = 0.06;
const STEADY_MPS: f32 = 0.15;
/// Margins of the inspection's green: the goal's outline grown by this much (m) on every side
/// must be in view, and the yaw error this much (degrees) within the success threshold.
const VIEW_MARGIN_M: f32 = 0.1;
const VIEW_YAW_MARGIN_DEG: f32 = 6.0;

/// When the guide captures on a pending photo request. In both modes it also captures once
/// the UAV is placed at the inspection height and steady, and just before the pilot would give
/// up.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GuideCapture {
    /// On the pilot's request, wherever the UAV is then (out of its reach too, where it repeats
    /// the pilot).
    #[default]
    OnRequest,
    /// Only while the whole goal is in view with margin, where the inspection's green shows
    /// ([`Guide::in_view`]): a request made beside the goal waits while the guide flies over it,
    /// and out of its reach while the pilot flies on.
    InView,
}

/// The names of the config file (`on-request`, `in-view`), for command-line flags.
impl std::str::FromStr for GuideCapture {
    type Err = serde::de::value::Error;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        use serde::de::IntoDeserializer;
        Self::deserialize(s.into_deserializer())
    }
}

/// How a guide is set up beyond the env's config: its reach (m; `None`: everywhere), its
/// capture mode, its capture deadline (env steps after the request; `None`: just before
/// the pilot gives up) and whether it shows red. One place builds a guide from them, for
/// training and for the reference guide ([`crate::reference::Reference::Guide`]) of
/// `trainer baseline --guide` and `trainer eval --assistant guide`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GuideSettings {
    pub reach_m: Option<f32>,
    pub capture: GuideCapture,
    pub deadline_steps: Option<u32>,
    /// Red while the pilot heads for another platform ([`Guide::with_red`]).
    pub red: bool,
    /// How close to the goal red shows (m; `None`: within `reach_m`), [`Guide::with_red_reach`].
    pub red_reach_m: Option<f32>,
}

impl Default for GuideSettings {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl GuideSettings {
    /// Everywhere, capturing on request just before the pilot gives up, without red: the
    /// guide of [`Guide::new`].
    pub const DEFAULT: Self = Self {
        reach_m: None,
        capture: GuideCapture::OnRequest,
        deadline_steps: None,
        red: false,
        red_reach_m: None,
    };

    /// The guide these settings describe for `cfg`'s envs.
    pub fn guide(&self, cfg: &EnvConfig) -> Guide {
        let mut g = Guide::new(cfg)
            .with_capture(self.capture)
            .with_red(self.red);
        if let Some(r) = self.reach_m {
            g = g.with_reach(r);
        }
        if let Some(k) = self.deadline_steps {
            g = g.with_capture_deadline(k);
        }
        if let Some(r) = self.red_reach_m {
            g = g.with_red_reach(r);
        }
        g
    }
}

/// The guide, its gains and speeds taken from the pilot's config so that its command is the
/// one the pilot itself would give with a perfect goal estimate.
#[derive(Clone, Debug)]
pub struct Guide {
    blend: Blend,
    position_gain: f32,
    yaw_gain: f32,
    top_speed: f32,
    vertical_speed: f32,
    touchdown_speed: f32,
    inspect_height: f32,
    /// A pending request is captured at the latest this long after it was made (s), before
    /// the pilot gives up.
    capture_deadline_s: f32,
    /// The env step (s), to turn a deadline in steps into seconds.
    step_dt_s: f32,
    /// Farther than this from the goal (horizontally, m) the guide repeats the pilot.
    reach_m: f32,
    capture: GuideCapture,
    /// Show red while the pilot is misdirected.
    red: bool,
    /// Red shows this close to the goal (horizontally, m); `None`: within `reach_m`.
    red_reach_m: Option<f32>,
    /// What the success test needs (yaw threshold, legs, the camera rig), for green.
    env: EnvConfig,
    rig: CameraRig,
}

impl Guide {
    pub fn new(cfg: &EnvConfig) -> Self {
        let p = &cfg.pilot;
        let timeout_s = p.photo_timeout_steps as f32 * cfg.step_dt_s;
        Self {
            blend: Blend::new(&cfg.controller),
            position_gain: p.position_gain,
            yaw_gain: p.yaw_gain,
            top_speed: p.speed_range_mps[1].min(cfg.controller.assistant_speed_scale),
            vertical_speed: p.vertical_speed_mps,
            touchdown_speed: p.touchdown_speed_mps,
            inspect_height: p.inspect_height_m,
            capture_deadline_s: (timeout_s - 2.0 * cfg.step_dt_s).max(0.0),
            step_dt_s: cfg.step_dt_s,
            reach_m: f32::INFINITY,
            capture: GuideCapture::OnRequest,
            red: false,
            red_reach_m: None,
            env: cfg.clone(),
            rig: CameraRig::new(&cfg.camera),
        }
    }

    /// A guide that acts only within `reach_m` of the goal and repeats the pilot farther away:
    /// what it does then depends only on what lies below the UAV and the pilot's stick, which
    /// a learned assistant can see too.
    pub fn with_reach(mut self, reach_m: f32) -> Self {
        self.reach_m = reach_m;
        self
    }

    /// A guide that captures as `capture` says.
    pub fn with_capture(mut self, capture: GuideCapture) -> Self {
        self.capture = capture;
        self
    }

    /// A guide that shows red (`true`) while the pilot heads for another platform, the UAV is
    /// within its reach and green does not show: the one case the paper's red is for, read
    /// from the critic state's [`crate::obs::PilotEstimate`]. Out of its reach it shows no
    /// light, as it shows no green.
    pub fn with_red(mut self, red: bool) -> Self {
        self.red = red;
        self
    }

    /// A red guide whose red shows within `red_reach_m` of the goal rather than within its
    /// reach. Farther than its reach it still repeats the pilot, and there red only slows a
    /// pilot who heads for another platform ([`crate::pilot`]'s `S_r`).
    pub fn with_red_reach(mut self, red_reach_m: f32) -> Self {
        self.red_reach_m = Some(red_reach_m);
        self
    }

    /// A guide that captures a pending request at the latest `steps` env steps after it was
    /// made, rather than just before the pilot would give up; [`Guide::capture_deadline_error`]
    /// says which `steps` the pilots wait for. With [`GuideCapture::InView`] a deadline shorter
    /// than the actor's history (`learner.seq_len`) is one the actor can see coming: the
    /// request is still in its window.
    pub fn with_capture_deadline(mut self, steps: u32) -> Self {
        self.capture_deadline_s = steps as f32 * self.step_dt_s;
        self
    }

    /// Why `steps` is no capture deadline for `cfg`'s pilots: it must be positive and below
    /// their patience (`pilot.photo_timeout_steps`), where they give up.
    pub fn capture_deadline_error(cfg: &EnvConfig, steps: u32) -> Option<String> {
        let timeout = cfg.pilot.photo_timeout_steps;
        (steps == 0 || steps >= timeout).then(|| {
            format!("must be in 1 .. env.pilot.photo_timeout_steps ({timeout}), exclusive")
        })
    }

    /// The guide's action for one env's observation.
    pub fn action(&self, o: &Observation) -> AssistantAction {
        self.action_on(&o.critic, o.targets.outstanding_capture_s)
    }

    /// The guide's action from the critic's state and the time since the pilot's pending photo
    /// request (0 when none), the two things it reads.
    pub fn action_on(&self, c: &CriticState, pending_s: f32) -> AssistantAction {
        let pilot = c.pilot;
        let switch = |on: bool| if on { 1.0 } else { -1.0 };
        let act =
            |velocity: Vec3, yaw_rate: f32, photo: bool, red: bool, green: bool| AssistantAction {
                velocity,
                yaw_rate,
                photo: switch(photo),
                red: switch(red),
                green: switch(green),
            };
        let clamp = |x: f32| x.clamp(-1.0, 1.0);
        // The action whose blend with the pilot's stick is the command `(v, w)`.
        let blend_to = |v: Vec3, w: f32| {
            let (a, aw) = self.blend.assistant_for(&pilot, v, w);
            (Vec3::new(clamp(a.x), clamp(a.y), clamp(a.z)), clamp(aw))
        };
        let (s, co) = c.yaw.sin_cos();
        let b = c.goal_offset_body;
        let offset = Vec2::new(co * b.x - s * b.y, s * b.x + co * b.y);
        // The body's height above the goal's top. The pilot measures its inspection height
        // from the feet, so the guide inspects `uav.foot_drop()` (0.135 m) lower than the
        // pilot would: a tighter view, which the guide's placement affords.
        let height = -b.z;
        let dist = offset.length();
        let pending = pending_s > 0.0 || pilot.photo;
        let deadline = pending_s >= self.capture_deadline_s;
        let misled = self.red
            && c.goal_size.x > 0.0
            && c.estimate.misdirected
            && dist <= self.red_reach_m.unwrap_or(self.reach_m);
        if c.goal_size.x <= 0.0 || dist > self.reach_m {
            // No task, or out of reach: repeat the pilot, and its photo request unless the
            // capture waits for the goal in view.
            let (v, w) = blend_to(pilot.velocity, pilot.yaw_rate);
            let photo = match self.capture {
                GuideCapture::OnRequest => pilot.photo,
                GuideCapture::InView => {
                    c.task == TaskKind::Inspect && pending && (deadline || self.in_view(c))
                }
            };
            return act(v, w, photo, misled, false);
        }
        let yaw_err = c.goal_relative_yaw;
        let placed = dist < PLACED_M && yaw_err.abs() < PLACED_YAW_DEG.to_radians();
        let mut v = offset * self.position_gain;
        if v.length() > self.top_speed {
            v = v * (self.top_speed / v.length());
        }
        let vz = match c.task {
            TaskKind::Land if placed => {
                -(self.position_gain * height).clamp(self.touchdown_speed, self.vertical_speed)
            }
            TaskKind::Inspect if c.objective == Objective::Inspecting => (self.position_gain
                * (self.inspect_height - height))
                .clamp(-self.vertical_speed, self.vertical_speed),
            _ => pilot.velocity.z,
        };
        let w = self.yaw_gain * yaw_err;
        let (va, wa) = blend_to(Vec3::new(v.x, v.y, vz), w);
        let at_height = (height - self.inspect_height).abs() < HEIGHT_TOL_M;
        let steady = c.linear_velocity.length() < STEADY_MPS;
        // Green says "do the essential action now". The pilot acts on it N steps later, so
        // it shows only where the action will still succeed then. A descent: within the
        // success tolerance and centred with margin (where the guide descends itself). A
        // capture, which succeeds wherever the whole goal is in view: with the goal's
        // outline grown by a margin in view, at whatever height, moving or not.
        // The env's tests last: they project the goal's corners, and run on every row of a
        // guide-prior batch.
        let in_view = c.task == TaskKind::Inspect && self.in_view(c);
        let green = match c.task {
            TaskKind::Land => placed && self.placed(c),
            TaskKind::Inspect => in_view,
        };
        let on_request = match self.capture {
            GuideCapture::OnRequest => pilot.photo,
            GuideCapture::InView => in_view,
        };
        let photo = c.task == TaskKind::Inspect
            && pending
            && (on_request || (placed && at_height && steady) || deadline);
        // Where green shows, it says what to do there; red would only stop the pilot.
        act(va, wa, photo, misled && !green, green)
    }

    /// Whether the UAV is placed for its task ([`crate::env::placed`]), judged from the
    /// critic's state: the goal platform rebuilt around the UAV from its relative pose.
    pub fn placed(&self, c: &CriticState) -> bool {
        self.goal_around(c, 0.0)
            .is_some_and(|(goal, pose)| placed(&self.env, &self.rig, c.task, &goal, &pose))
    }

    /// Whether a capture would still succeed a few steps from now: the goal grown by
    /// [`VIEW_MARGIN_M`] on every side is in the cameras' combined view, and the yaw error is
    /// [`VIEW_YAW_MARGIN_DEG`] within the success threshold.
    pub fn in_view(&self, c: &CriticState) -> bool {
        let yaw_limit = (self.env.yaw_threshold_deg - VIEW_YAW_MARGIN_DEG).max(0.0);
        c.goal_relative_yaw.abs() < yaw_limit.to_radians()
            && self
                .goal_around(c, VIEW_MARGIN_M)
                .is_some_and(|(goal, pose)| self.rig.corners_visible(&pose, &goal))
    }

    /// The goal platform, grown by `margin_m` on every side, and the UAV's pose, rebuilt
    /// from the critic's state; `None` without a task.
    fn goal_around(&self, c: &CriticState, margin_m: f32) -> Option<(Platform, UavPose)> {
        if c.goal_size.x <= 0.0 {
            return None;
        }
        let pose = UavPose {
            position: c.position,
            yaw: c.yaw,
        };
        let top = pose.to_env(c.goal_offset_body);
        let goal = Platform {
            center: Vec2::new(top.x, top.y),
            yaw: wrap_angle(c.yaw + c.goal_relative_yaw),
            width: c.goal_size.x + 2.0 * margin_m,
            length: c.goal_size.y + 2.0 * margin_m,
            height: top.z,
        };
        Some((goal, pose))
    }
}

impl Assistant for Guide {
    fn act(&mut self, obs: &[Observation]) -> Vec<AssistantAction> {
        obs.iter().map(|o| self.action(o)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::validation::{Protocol, run};

    #[test]
    fn the_guide_lifts_every_pilot_to_near_perfect() {
        // Beta 0 (a pilot that never corrects its depth error) and a proficient one.
        let cfg = EnvConfig {
            num_envs: 6,
            physics_shards: 2,
            ..EnvConfig::default()
        };
        let protocol = Protocol::paper(vec![0.0, 0.8]);
        let alone = run(&cfg, &protocol, None, |_, _| {}).unwrap();
        let mut guide = Guide::new(&cfg);
        let guided = run(&cfg, &protocol, Some(&mut guide), |_, _| {}).unwrap();
        assert!(guided.landing_success >= 0.9, "{}", guided.landing_success);
        assert!(
            guided.inspection_success >= 0.9,
            "{}",
            guided.inspection_success
        );
        assert!(guided.landing_success > alone.landing_success + 0.2);
        assert!(guided.inspection_success > alone.inspection_success + 0.2);
        // Every capture answers a request.
        assert!((guided.capture_request_ratio() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn the_guide_shows_green_only_while_the_uav_is_placed() {
        // Guided flights: on every step whose task goes on, the guide's placement test on the
        // critic's state agrees with the env's success tolerance, and green shows only within
        // it.
        let cfg = EnvConfig {
            num_envs: 4,
            physics_shards: 1,
            ..EnvConfig::default()
        };
        let guide = Guide::new(&cfg);
        let mut env = crate::VecEnv::new(cfg, crate::AutoReset::SameStep).unwrap();
        let mut obs = env.reset(11);
        let (mut steps, mut placed, mut greens) = ([0usize; 2], [0usize; 2], [0usize; 2]);
        for _ in 0..1500 {
            let actions: Vec<_> = obs.iter().map(|o| guide.action(o)).collect();
            let results = env.step(Some(&actions));
            for r in &results {
                let c = &r.obs.critic;
                if r.info.task != Some(c.task) || r.info.outcome.is_some() || r.terminated {
                    continue;
                }
                let k = (c.task == TaskKind::Land) as usize;
                steps[k] += 1;
                placed[k] += r.info.placed as usize;
                assert_eq!(guide.placed(c), r.info.placed, "{c:?}");
                let green = guide.action(&r.obs).green_on();
                assert!(!green || r.info.placed);
                greens[k] += green as usize;
            }
            obs = results.into_iter().map(|r| r.obs).collect();
        }
        assert!(
            greens.iter().all(|&n| n > 0),
            "{greens:?}, {placed:?} of {steps:?}"
        );
    }

    #[test]
    fn the_blend_is_the_guides_command_when_in_range() {
        let cfg = EnvConfig::default();
        let guide = Guide::new(&cfg);
        let mut env = crate::VecEnv::new(
            EnvConfig {
                num_envs: 1,
                physics_shards: 1,
                ..cfg.clone()
            },
            crate::AutoReset::Off,
        )
        .unwrap();
        let o = env.reset(3)[0];
        let a = guide.action(&o);
        // Over a goal 0.2 m ahead and left of the UAV, on a landing with the pilot still: the
        // blended command moves toward it at the pilot's position gain, holding height.
        let mut c = o.critic;
        c.pilot = crate::PilotAction::default();
        c.yaw = 0.0;
        c.goal_offset_body = Vec3::new(0.2, 0.1, -1.0);
        c.goal_relative_yaw = 0.0;
        c.task = TaskKind::Land;
        let a2 = guide.action_on(&c, 0.0);
        let k = cfg.pilot.position_gain;
        let v = a2.velocity * cfg.controller.assistant_speed_scale * 0.5;
        assert!(
            (v.x - k * 0.2).abs() < 1e-5 && (v.y - k * 0.1).abs() < 1e-5,
            "{v:?}"
        );
        assert_eq!(v.z, 0.0);
        assert!(!a2.photo_on());
        assert!(a.velocity.is_finite());
        // Out of reach it repeats the pilot, as the mirror does.
        c.pilot.velocity = Vec3::new(0.3, -0.2, 0.1);
        c.pilot.photo = true;
        let far = guide.clone().with_reach(0.1).action_on(&c, 0.0);
        let mut o2 = o;
        o2.actor.pilot = c.pilot;
        let mirrored = crate::validation::Mirror::new(&cfg).act(&[o2])[0];
        assert_eq!(far, mirrored);
        assert_eq!(
            guide.clone().with_reach(0.3).action_on(&c, 0.0),
            guide.action_on(&c, 0.0)
        );
    }

    /// A one-env config and the critic's state of its first step, to edit into cases.
    fn one_env_critic_state() -> (EnvConfig, CriticState) {
        let cfg = EnvConfig {
            num_envs: 1,
            physics_shards: 1,
            ..EnvConfig::default()
        };
        let mut env = crate::VecEnv::new(cfg.clone(), crate::AutoReset::Off).unwrap();
        let c = env.reset(3)[0].critic;
        (cfg, c)
    }

    #[test]
    fn an_inspections_green_shows_while_the_goal_is_in_view_with_margin() {
        let (cfg, mut c) = one_env_critic_state();
        let guide = Guide::new(&cfg);
        c.task = TaskKind::Inspect;
        c.goal_size = Vec3::new(0.5, 0.5, 0.3);
        c.yaw = 0.0;
        c.position.z = c.goal_size.z + 1.4;
        c.linear_velocity = Vec3::new(0.4, 0.0, 0.0);
        let green = |c: &CriticState| guide.action_on(c, 0.0).green_on();
        // At the approach height, 0.1 m off the goal's centre and moving: the whole goal is in
        // view with room to spare, so a capture now (or N steps later) succeeds.
        c.goal_offset_body = Vec3::new(0.1, 0.0, -1.4);
        c.goal_relative_yaw = 0.0;
        assert!(green(&c) && guide.placed(&c));
        // The yaw error within the success threshold but not within its margin.
        c.goal_relative_yaw = (cfg.yaw_threshold_deg - 0.5 * VIEW_YAW_MARGIN_DEG).to_radians();
        assert!(!green(&c) && guide.placed(&c));
        // Low over the goal's edge, where the outline leaves the view: no green.
        c.goal_relative_yaw = 0.0;
        c.goal_offset_body = Vec3::new(0.3, 0.0, -0.3);
        assert!(!green(&c) && !guide.placed(&c));
        // Never green without a task.
        c.goal_size = Vec3::ZERO;
        assert!(!green(&c));
    }

    #[test]
    fn an_in_view_guide_captures_a_request_only_where_the_capture_succeeds() {
        let (cfg, mut c) = one_env_critic_state();
        let on_request = Guide::new(&cfg);
        let in_view = Guide::new(&cfg).with_capture(GuideCapture::InView);
        c.task = TaskKind::Inspect;
        c.objective = Objective::Inspecting;
        c.goal_size = Vec3::new(0.5, 0.5, 0.3);
        c.yaw = 0.0;
        c.goal_relative_yaw = 0.0;
        c.position.z = c.goal_size.z + 0.3;
        c.linear_velocity = Vec3::new(0.4, 0.0, 0.0);
        c.pilot.photo = true;
        let photo =
            |g: &Guide, c: &CriticState, pending_s: f32| g.action_on(c, pending_s).photo_on();
        // Low beside the goal's edge: the pilot's request fails if captured now.
        c.goal_offset_body = Vec3::new(0.3, 0.0, -0.3);
        assert!(!in_view.in_view(&c));
        assert!(photo(&on_request, &c, 0.0));
        assert!(!photo(&in_view, &c, 0.0));
        // Still pending just before the pilot gives up: both try.
        c.pilot.photo = false;
        let deadline = (cfg.pilot.photo_timeout_steps as f32 - 2.0) * cfg.step_dt_s;
        assert!(!photo(&in_view, &c, 0.5 * deadline));
        assert!(photo(&in_view, &c, deadline));
        // A shorter deadline captures out of view once it has passed, not before; the last
        // step the pilot waits for is a deadline too, and its patience bounds them.
        let dt = cfg.step_dt_s;
        let timeout = cfg.pilot.photo_timeout_steps;
        for k in [1, 6, timeout - 1] {
            assert!(Guide::capture_deadline_error(&cfg, k).is_none());
            let g = in_view.clone().with_capture_deadline(k);
            assert!(!photo(&g, &c, (k - 1) as f32 * dt));
            assert!(photo(&g, &c, k as f32 * dt));
        }
        assert!(Guide::capture_deadline_error(&cfg, 0).is_some());
        assert!(Guide::capture_deadline_error(&cfg, timeout).is_some());
        // Higher, the whole goal in view with margin: the in-view guide captures the pending
        // request, the on-request one waits for placement.
        c.goal_offset_body = Vec3::new(0.15, 0.0, -1.4);
        c.position.z = c.goal_size.z + 1.4;
        assert!(in_view.in_view(&c));
        assert!(photo(&in_view, &c, 0.5 * deadline));
        assert!(!photo(&on_request, &c, 0.5 * deadline));
        // Out of its reach it repeats the pilot's stick, but its capture still waits for the
        // goal in view.
        let near = in_view.clone().with_reach(0.1);
        assert!(photo(&near, &c, 0.5 * deadline));
        c.goal_offset_body = Vec3::new(0.3, 0.0, -0.3);
        c.position.z = c.goal_size.z + 0.3;
        c.pilot.photo = true;
        assert!(!photo(&near, &c, 0.0));
        assert!(photo(&on_request.clone().with_reach(0.1), &c, 0.0));
        c.pilot.photo = false;
        c.goal_offset_body = Vec3::new(0.15, 0.0, -1.4);
        c.position.z = c.goal_size.z + 1.4;
        // No capture without a request, and never on a landing.
        assert!(!photo(&in_view, &c, 0.0));
        c.pilot.photo = true;
        c.task = TaskKind::Land;
        assert!(!photo(&in_view, &c, 0.0));
        assert_eq!("in-view".parse(), Ok(GuideCapture::InView));
        assert_eq!("on-request".parse(), Ok(GuideCapture::OnRequest));
        assert!("never".parse::<GuideCapture>().is_err());
    }

    #[test]
    fn a_red_guide_shows_red_while_the_pilot_heads_elsewhere_within_its_reach() {
        let (cfg, mut c) = one_env_critic_state();
        let plain = Guide::new(&cfg);
        let red_guide = Guide::new(&cfg).with_red(true);
        let red = |g: &Guide, c: &CriticState| g.action_on(c, 0.0).red_on();
        c.task = TaskKind::Land;
        c.goal_size = Vec3::new(0.5, 0.5, 0.3);
        c.yaw = 0.0;
        c.goal_relative_yaw = 0.0;
        c.goal_offset_body = Vec3::new(0.3, 0.0, -1.0);
        c.estimate.misdirected = false;
        assert!(!red(&red_guide, &c) && !red(&plain, &c));
        c.estimate.misdirected = true;
        assert!(red(&red_guide, &c) && !red(&plain, &c));
        // Out of its reach it repeats the pilot and shows nothing, unless its red reaches
        // farther; and no red beyond the red's reach.
        assert!(!red(&red_guide.clone().with_reach(0.2), &c));
        let far_red = red_guide.clone().with_reach(0.2).with_red_reach(0.5);
        assert!(red(&far_red, &c));
        let far = far_red.action_on(&c, 0.0);
        let repeat = red_guide.clone().with_reach(0.2).action_on(&c, 0.0);
        assert_eq!(
            (far.velocity, far.yaw_rate),
            (repeat.velocity, repeat.yaw_rate)
        );
        assert!(!red(&red_guide.clone().with_red_reach(0.2), &c));
        assert!(!red(&plain.clone().with_red_reach(0.5), &c));
        // Placed over the goal, where green says "land": green, not red.
        c.goal_offset_body = Vec3::new(0.0, 0.0, -1.0);
        let a = red_guide.action_on(&c, 0.0);
        assert!(a.green_on() && !a.red_on(), "{a:?}");
        // The settings build it.
        let settings = GuideSettings {
            red: true,
            ..GuideSettings::default()
        };
        c.goal_offset_body = Vec3::new(0.3, 0.0, -1.0);
        assert!(red(&settings.guide(&cfg), &c));
        let settings = GuideSettings {
            reach_m: Some(0.2),
            red_reach_m: Some(0.5),
            ..settings
        };
        assert!(red(&settings.guide(&cfg), &c));
    }
}
