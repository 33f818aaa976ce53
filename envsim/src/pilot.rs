//! The parametric simulated pilot (the paper's section "Simulating Users").
//!
//! Parameters `alpha` (conformance), `beta` (depth-perception proficiency), `Psi` (thumb
//! aggressiveness: how fast the stick moves) and `Phi` (how far it is pushed: top speed). The
//! pilot keeps an estimate `G_hat = (x, y, yaw)` of the goal platform, updated every step by
//!
//! ```text
//! G_hat[i+1] = G_hat[i] + alpha * (a_a - a_u) / K_alpha + beta * (G - G_hat[i]) / K_beta
//! ```
//!
//! where `a_a - a_u` is the difference of the previous assistant and pilot actions (horizontal
//! velocity moves the position estimate, yaw rate the yaw estimate; the term is absent when
//! no assistant flies). The initial estimate errs mostly along the pilot's line of sight
//! (depth perception) **[ours]**.
//!
//! Waypoint state machine: align yaw to the estimated platform orientation at cruise altitude,
//! approach the estimated platform, then either descend onto it (landing) or hover at the
//! inspection height and request a photo (inspection).
//!
//! Light feedback: `patience` in [0, 1]; states no-light, red, green and frustrated, with `N`
//! consecutive steps showing only one light to enter red/green, `M` steps without it to leave,
//! patience falling by `patience_decay * alpha` on a step with a light shown and rising by
//! `patience_recovery * alpha` on a step without; at zero the pilot is frustrated (ignores
//! lights) until patience is back at 1. Red scales the pilot's action by `S_r` in [0, 0.5].
//! Green makes the pilot do the essential action: request a photo now (inspection) or descend
//! (landing). Feedback types: [`FeedbackType`].
//!
//! Two RNG streams, as in the paper: `det` draws the pilot's fixed traits (N, M, S_r, feedback
//! type, the initial goal error of each task); `nondet` draws the moment-to-moment stick jitter.

use crate::math::{Vec2, Vec3, wrap_angle};
use crate::obs::{Objective, PilotAction, TaskKind};
use crate::scene::Platform;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// How close to the cruise altitude (m) the pilot must be, once aligned, to start the approach.
const CRUISE_ALTITUDE_TOL_M: f32 = 0.3;
/// The horizontal speed (m/s) below which the pilot, within the approach tolerance, has arrived.
const ARRIVED_SPEED_MPS: f32 = 0.25;
/// An inspection's photo is requested within this many approach tolerances of the goal ...
const INSPECT_RADIUS_FACTOR: f32 = 2.0;
/// ... and this close (m) to the inspection height.
const INSPECT_HEIGHT_TOL_M: f32 = 0.12;
/// A descent holding at a floor height descends while above it by more than this (m).
const HOLD_MARGIN_M: f32 = 0.05;
/// The floor of a descent that holds nowhere: below any goal (m).
const NO_FLOOR_M: f32 = -1.0;

/// How a pilot responds to the assistant's lights.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FeedbackType {
    /// Never enters the red or green state.
    Ignores,
    /// Needs the green state to do the essential action (photo request, final descent).
    NeedsGreen,
    /// Enters red/green and reacts, but progresses without green too.
    MayReact,
}

/// The feedback type of validation pilots: one type for all, or `mixed`, the training
/// population (each pilot's type drawn from its deterministic stream with `feedback_weights`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ValidationFeedback {
    Ignores,
    NeedsGreen,
    MayReact,
    Mixed,
}

impl ValidationFeedback {
    /// The type's name in configs and on the command line (`may-react`, ...).
    pub fn name(self) -> &'static str {
        match self {
            ValidationFeedback::Ignores => "ignores",
            ValidationFeedback::NeedsGreen => "needs-green",
            ValidationFeedback::MayReact => "may-react",
            ValidationFeedback::Mixed => "mixed",
        }
    }

    /// The one type every pilot has (`None` for `mixed`).
    pub fn fixed(self) -> Option<FeedbackType> {
        match self {
            ValidationFeedback::Ignores => Some(FeedbackType::Ignores),
            ValidationFeedback::NeedsGreen => Some(FeedbackType::NeedsGreen),
            ValidationFeedback::MayReact => Some(FeedbackType::MayReact),
            ValidationFeedback::Mixed => None,
        }
    }
}

fn yes() -> bool {
    true
}

/// Pilot model constants (config table `[env.pilot]`). The paper leaves these open; the
/// defaults are calibrated so that the unassisted validation baseline lands near the paper's
/// 48.8 % landing and 22.6 % inspection success (see `docs/calibration.md`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PilotConfig {
    /// Scaling constant K_alpha of the conformance term, steps (m/s -> m per step).
    pub k_alpha: f32,
    /// Scaling constant K_beta of the depth-perception term, steps.
    pub k_beta: f32,
    /// Where the pilot stands, env frame (paper: 11 m from the arena centre).
    pub stand_position_m: [f32; 2],
    /// Std of the initial goal error along the pilot's line of sight, metres.
    pub depth_error_std_m: f32,
    /// Std of the initial goal error across the line of sight, metres.
    pub lateral_error_std_m: f32,
    /// Std of the initial error of the platform orientation, degrees.
    pub yaw_error_std_deg: f32,
    /// Altitude of approach flights, metres (paper: start at 1.4 m).
    pub cruise_altitude_m: f32,
    /// Hover height of the feet above the platform top for an inspection photo, metres.
    pub inspect_height_m: f32,
    /// Top speed at Phi = 0 and Phi = 1, m/s.
    pub speed_range_mps: [f32; 2],
    /// Stick slew (rate of change of commanded velocity) at Psi = 0 and Psi = 1, m/s^2.
    pub slew_range_mps2: [f32; 2],
    /// Top yaw rate at Phi = 0 and Phi = 1, rad/s.
    pub yaw_rate_range: [f32; 2],
    /// Proportional gains towards the waypoint (1/s) and the yaw target (1/s).
    pub position_gain: f32,
    pub yaw_gain: f32,
    /// Max vertical speed of climbs and descents, m/s; slowest descent near touchdown, m/s.
    pub vertical_speed_mps: f32,
    pub touchdown_speed_mps: f32,
    /// Yaw alignment tolerance before approaching and before a photo, degrees.
    pub yaw_tolerance_deg: f32,
    /// Horizontal distance to the estimated goal that ends the approach, metres.
    pub approach_tolerance_m: f32,
    /// Speed below which the pilot considers the UAV steady for a photo, m/s.
    pub photo_speed_mps: f32,
    /// Steps the pilot waits for the capture after a request before giving up the inspection.
    pub photo_timeout_steps: u32,
    /// Height above the platform top where a needs-green pilot waits for green, metres.
    pub hold_height_m: f32,
    /// Std of the stick jitter, m/s (and rad/s).
    pub stick_jitter_std: f32,
    /// Ranges of N and M (steps) and S_r.
    pub n_range: [u32; 2],
    pub m_range: [u32; 2],
    pub red_scale_range: [f32; 2],
    /// Patience change per step, multiplied by alpha.
    pub patience_decay: f32,
    pub patience_recovery: f32,
    /// Relative frequencies of the feedback types in training populations
    /// (ignores, needs-green, may-react).
    pub feedback_weights: [f32; 3],
    /// Feedback type of the validation pilots (see `docs/calibration.md`: an unassisted pilot
    /// that needs green never lands, so validation uses may-react; `mixed` flies the training
    /// population).
    pub validation_feedback: ValidationFeedback,
    /// Whether the pilot sees the assistant's lights (false: the assistant still acts and
    /// shows them, but no pilot reacts; the user study's Assisted condition beside
    /// Assisted-Lights). Not a config key: `trainer eval --lights hidden` sets it for one
    /// evaluation.
    #[serde(skip, default = "yes")]
    pub sees_lights: bool,
}

impl Default for PilotConfig {
    fn default() -> Self {
        Self {
            k_alpha: 8.0,
            k_beta: 34.0,
            stand_position_m: [0.0, -11.0],
            depth_error_std_m: 0.6,
            lateral_error_std_m: 0.08,
            yaw_error_std_deg: 20.0,
            cruise_altitude_m: 1.4,
            inspect_height_m: 0.62,
            speed_range_mps: [0.3, 1.5],
            slew_range_mps2: [0.6, 3.0],
            yaw_rate_range: [0.3, 1.0],
            position_gain: 1.2,
            yaw_gain: 1.5,
            vertical_speed_mps: 0.5,
            touchdown_speed_mps: 0.15,
            yaw_tolerance_deg: 6.0,
            approach_tolerance_m: 0.12,
            photo_speed_mps: 0.12,
            photo_timeout_steps: 25,
            hold_height_m: 0.5,
            stick_jitter_std: 0.03,
            n_range: [1, 4],
            m_range: [2, 6],
            red_scale_range: [0.0, 0.5],
            patience_decay: 0.08,
            patience_recovery: 0.04,
            feedback_weights: [1.0, 1.0, 1.0],
            validation_feedback: ValidationFeedback::MayReact,
            sees_lights: true,
        }
    }
}

impl PilotConfig {
    pub(crate) fn validate(&self) -> Result<(), (&'static str, String)> {
        let positive = [
            ("k_alpha", self.k_alpha),
            ("k_beta", self.k_beta),
            ("cruise_altitude_m", self.cruise_altitude_m),
            ("inspect_height_m", self.inspect_height_m),
            ("position_gain", self.position_gain),
            ("yaw_gain", self.yaw_gain),
            ("vertical_speed_mps", self.vertical_speed_mps),
            ("touchdown_speed_mps", self.touchdown_speed_mps),
            ("yaw_tolerance_deg", self.yaw_tolerance_deg),
            ("approach_tolerance_m", self.approach_tolerance_m),
            ("photo_speed_mps", self.photo_speed_mps),
            ("hold_height_m", self.hold_height_m),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err((name, format!("must be positive and finite, got {v}")));
            }
        }
        let non_neg = [
            ("depth_error_std_m", self.depth_error_std_m),
            ("lateral_error_std_m", self.lateral_error_std_m),
            ("yaw_error_std_deg", self.yaw_error_std_deg),
            ("stick_jitter_std", self.stick_jitter_std),
            ("patience_decay", self.patience_decay),
            ("patience_recovery", self.patience_recovery),
        ];
        for (name, v) in non_neg {
            if !(v.is_finite() && v >= 0.0) {
                return Err((name, format!("must be >= 0 and finite, got {v}")));
            }
        }
        for (name, r) in [
            ("speed_range_mps", self.speed_range_mps),
            ("slew_range_mps2", self.slew_range_mps2),
            ("yaw_rate_range", self.yaw_rate_range),
        ] {
            if !(r[0] > 0.0 && r[0] <= r[1] && r[1].is_finite()) {
                return Err((
                    name,
                    format!("must be [min, max] with 0 < min <= max, got {r:?}"),
                ));
            }
        }
        if !(self.red_scale_range[0] >= 0.0
            && self.red_scale_range[0] <= self.red_scale_range[1]
            && self.red_scale_range[1] <= 0.5)
        {
            return Err((
                "red_scale_range",
                "must lie within [0, 0.5] with min <= max".into(),
            ));
        }
        for (name, r) in [("n_range", self.n_range), ("m_range", self.m_range)] {
            if r[0] == 0 || r[0] > r[1] {
                return Err((
                    name,
                    format!("must be [min, max] with 1 <= min <= max, got {r:?}"),
                ));
            }
        }
        if self.feedback_weights.iter().any(|w| !(*w >= 0.0))
            || self.feedback_weights.iter().sum::<f32>() <= 0.0
        {
            return Err((
                "feedback_weights",
                "must be non-negative with a positive sum".into(),
            ));
        }
        if self.photo_timeout_steps == 0 {
            return Err(("photo_timeout_steps", "must be positive".into()));
        }
        Ok(())
    }
}

/// The four sampled parameters plus the light-response traits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PilotParams {
    pub alpha: f32,
    pub beta: f32,
    pub psi: f32,
    pub phi: f32,
    pub feedback: FeedbackType,
    /// Steps of a lone light needed to enter red/green.
    pub n: u32,
    /// Steps without the light needed to leave red/green.
    pub m: u32,
    /// Action scale in the red state, in [0, 0.5].
    pub red_scale: f32,
}

impl PilotParams {
    /// Draws a training pilot: the four parameters uniform in [0, 1], the traits from `det`.
    pub fn sample(cfg: &PilotConfig, rng: &mut impl Rng, det_seed: u64) -> Self {
        let (alpha, beta, psi, phi) = (rng.random(), rng.random(), rng.random(), rng.random());
        Self::with_traits(cfg, alpha, beta, psi, phi, None, det_seed)
    }

    /// A pilot with the given parameters; N, M, S_r (and the feedback type unless given) are
    /// drawn from the deterministic stream seeded by `det_seed`.
    pub fn with_traits(
        cfg: &PilotConfig,
        alpha: f32,
        beta: f32,
        psi: f32,
        phi: f32,
        feedback: Option<FeedbackType>,
        det_seed: u64,
    ) -> Self {
        let mut det = ChaCha8Rng::seed_from_u64(det_seed ^ 0x7261_6974_7300_0000);
        let w = cfg.feedback_weights;
        let pick = det.random::<f32>() * (w[0] + w[1] + w[2]);
        let sampled = if pick < w[0] {
            FeedbackType::Ignores
        } else if pick < w[0] + w[1] {
            FeedbackType::NeedsGreen
        } else {
            FeedbackType::MayReact
        };
        Self {
            alpha,
            beta,
            psi,
            phi,
            feedback: feedback.unwrap_or(sampled),
            n: det.random_range(cfg.n_range[0]..=cfg.n_range[1]),
            m: det.random_range(cfg.m_range[0]..=cfg.m_range[1]),
            red_scale: det.random_range(cfg.red_scale_range[0]..=cfg.red_scale_range[1]),
        }
    }
}

/// The pilot's light state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum LightState {
    NoLight,
    Red,
    Green,
    Frustrated,
}

/// Where the pilot is in the waypoint state machine.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Phase {
    /// Align yaw with the estimated platform orientation while reaching cruise altitude.
    AlignYaw,
    /// Fly to the estimated platform at cruise altitude.
    Approach,
    /// Descend onto the estimated platform (landing tasks).
    Descent,
    /// Hover above the estimated platform and request a photo (inspection tasks).
    Inspect,
    /// Photo requested; hover and wait for the capture.
    AwaitCapture,
    /// Mission over.
    Idle,
}

/// The pilot's goal estimate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalEstimate {
    pub position: Vec2,
    pub yaw: f32,
}

/// What the pilot perceives of the UAV and the assistant each step.
#[derive(Clone, Copy, Debug)]
pub struct PilotView {
    pub position: Vec3,
    pub yaw: f32,
    pub velocity: Vec3,
    /// Height of the feet above the goal platform's top, metres.
    pub height_above_goal: f32,
    /// Assistant's previous command in physical units (velocity, yaw rate), if it flies.
    pub assistant: Option<(Vec3, f32)>,
    /// Lights the assistant showed this step.
    pub red_shown: bool,
    pub green_shown: bool,
    /// Whether the pilot's photo request is still waiting for a capture.
    pub request_pending: bool,
}

/// A simulated pilot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pilot {
    pub params: PilotParams,
    det: ChaCha8Rng,
    nondet: ChaCha8Rng,
    pub phase: Phase,
    pub task: Option<(TaskKind, Platform)>,
    pub estimate: GoalEstimate,
    pub light: LightState,
    pub patience: f32,
    red_streak: u32,
    green_streak: u32,
    off_streak: u32,
    /// The pilot's previous stick output (physical units).
    pub last_action: PilotAction,
}

impl Pilot {
    pub fn new(params: PilotParams, det_seed: u64, nondet_seed: u64) -> Self {
        Self {
            params,
            det: ChaCha8Rng::seed_from_u64(det_seed),
            nondet: ChaCha8Rng::seed_from_u64(nondet_seed),
            phase: Phase::Idle,
            task: None,
            estimate: GoalEstimate {
                position: Vec2::ZERO,
                yaw: 0.0,
            },
            light: LightState::NoLight,
            patience: 1.0,
            red_streak: 0,
            green_streak: 0,
            off_streak: 0,
            last_action: PilotAction::default(),
        }
    }

    /// Starts a task: draws the initial (depth-perception-limited) goal estimate.
    pub fn begin_task(&mut self, cfg: &PilotConfig, kind: TaskKind, goal: Platform) {
        let stand = Vec2::from(cfg.stand_position_m);
        let sight = (goal.center - stand).try_normalize().unwrap_or(Vec2::Y);
        let across = sight.perp();
        let n =
            |std: f32, rng: &mut ChaCha8Rng| Normal::new(0.0, std.max(1e-9)).unwrap().sample(rng);
        let depth_err: f32 = n(cfg.depth_error_std_m, &mut self.det);
        let lateral_err: f32 = n(cfg.lateral_error_std_m, &mut self.det);
        let yaw_err: f32 = n(cfg.yaw_error_std_deg.to_radians(), &mut self.det);
        self.estimate = GoalEstimate {
            position: goal.center + sight * depth_err + across * lateral_err,
            yaw: wrap_angle(goal.yaw + yaw_err),
        };
        self.task = Some((kind, goal));
        self.phase = Phase::AlignYaw;
        // Green answers the task it was shown for ("do the essential action now"): the next
        // task starts without it, where the paper's M steps would carry it over and have the
        // pilot request a photo or descend at the next task's start.
        if self.light == LightState::Green {
            self.light = LightState::NoLight;
            self.off_streak = 0;
        }
        self.green_streak = 0;
    }

    /// The mission is over: hover.
    pub fn finish(&mut self) {
        self.task = None;
        self.phase = Phase::Idle;
    }

    /// Gives up waiting for a capture (timeout) or learns it was served: back to hovering.
    pub fn capture_served(&mut self) {
        if self.phase == Phase::AwaitCapture {
            self.phase = Phase::Inspect;
        }
    }

    pub fn objective(&self) -> Objective {
        match self.phase {
            Phase::Descent => Objective::Landing,
            Phase::Inspect | Phase::AwaitCapture => Objective::Inspecting,
            _ => Objective::Approach,
        }
    }

    /// Whether the pilot intends to land: its task is a landing (paper: a landing succeeds
    /// when "the user intends to land"), whatever phase of it the pilot is in, so that an
    /// assistant that sets the UAV down on the goal before the pilot's own descent succeeds.
    pub fn intends_to_land(&self) -> bool {
        matches!(self.task, Some((TaskKind::Land, _)))
    }

    pub fn red_state(&self) -> bool {
        self.light == LightState::Red
    }
    pub fn green_state(&self) -> bool {
        self.light == LightState::Green
    }

    /// Updates patience and the light state from the lights shown this step.
    pub fn update_lights(&mut self, cfg: &PilotConfig, red: bool, green: bool) {
        if self.params.feedback == FeedbackType::Ignores {
            return;
        }
        let alpha = self.params.alpha;
        if red || green {
            self.patience = (self.patience - cfg.patience_decay * alpha).max(0.0);
        } else {
            self.patience = (self.patience + cfg.patience_recovery * alpha).min(1.0);
        }
        if self.light == LightState::Frustrated {
            if self.patience >= 1.0 {
                self.light = LightState::NoLight;
            }
            return;
        }
        if self.patience <= 0.0 {
            self.light = LightState::Frustrated;
            self.red_streak = 0;
            self.green_streak = 0;
            self.off_streak = 0;
            return;
        }
        self.red_streak = if red && !green {
            self.red_streak + 1
        } else {
            0
        };
        self.green_streak = if green && !red {
            self.green_streak + 1
        } else {
            0
        };
        match self.light {
            LightState::NoLight => {
                if self.red_streak >= self.params.n {
                    self.light = LightState::Red;
                    self.off_streak = 0;
                } else if self.green_streak >= self.params.n {
                    self.light = LightState::Green;
                    self.off_streak = 0;
                }
            }
            LightState::Red | LightState::Green => {
                let shown = if self.light == LightState::Red {
                    red
                } else {
                    green
                };
                self.off_streak = if shown { 0 } else { self.off_streak + 1 };
                if self.off_streak >= self.params.m {
                    self.light = LightState::NoLight;
                    self.off_streak = 0;
                }
            }
            LightState::Frustrated => unreachable!(),
        }
    }

    /// Applies the goal-estimate update equation for one step.
    pub fn update_estimate(&mut self, cfg: &PilotConfig, assistant: Option<(Vec3, f32)>) {
        let Some((_, goal)) = self.task else { return };
        let p = &self.params;
        let mut pos = self.estimate.position;
        let mut yaw = self.estimate.yaw;
        if let Some((v_a, w_a)) = assistant {
            let v_u = self.last_action.velocity;
            pos += p.alpha * Vec2::new(v_a.x - v_u.x, v_a.y - v_u.y) / cfg.k_alpha;
            yaw += p.alpha * (w_a - self.last_action.yaw_rate) / cfg.k_alpha;
        }
        pos += p.beta * (goal.center - self.estimate.position) / cfg.k_beta;
        yaw += p.beta * wrap_angle(goal.yaw - self.estimate.yaw) / cfg.k_beta;
        self.estimate = GoalEstimate {
            position: pos,
            yaw: wrap_angle(yaw),
        };
    }

    /// One step of the pilot: lights, goal estimate, then its three phases: the waypoint state
    /// machine (`advance`), the command it wants (`wanted`) and the thumbs that
    /// give it (`thumbs`). Returns the action for the next policy step.
    pub fn act(&mut self, cfg: &PilotConfig, dt: f32, view: &PilotView) -> PilotAction {
        self.update_lights(cfg, view.red_shown, view.green_shown);
        self.update_estimate(cfg, view.assistant);
        let yaw_err = wrap_angle(self.estimate.yaw - view.yaw);
        let aligned = yaw_err.abs() < cfg.yaw_tolerance_deg.to_radians();
        let photo = self.advance(cfg, view, aligned);
        let (v_des, w_des) = self.wanted(cfg, view, yaw_err);
        self.thumbs(cfg, dt, v_des, w_des, photo)
    }

    /// The waypoint state machine's transitions for this step; returns whether the pilot
    /// requests the photo.
    fn advance(&mut self, cfg: &PilotConfig, view: &PilotView, aligned: bool) -> bool {
        let to_goal = self.estimate.position - Vec2::new(view.position.x, view.position.y);
        let green = self.light == LightState::Green;
        let kind = self.task.map(|(k, _)| k);
        match (self.phase, kind) {
            (Phase::AlignYaw, Some(_))
                if aligned
                    && (view.position.z - cfg.cruise_altitude_m).abs() < CRUISE_ALTITUDE_TOL_M =>
            {
                self.phase = Phase::Approach;
            }
            (Phase::Approach, Some(k)) => {
                let horizontal_speed = Vec2::new(view.velocity.x, view.velocity.y).length();
                let arrived = to_goal.length() < cfg.approach_tolerance_m
                    && horizontal_speed < ARRIVED_SPEED_MPS;
                // Green means "do the essential action now" (paper: Simulating Users):
                // descend on a landing, request the photo on an inspection.
                if arrived || green {
                    self.phase = if k == TaskKind::Land {
                        Phase::Descent
                    } else {
                        Phase::Inspect
                    };
                }
            }
            _ => {}
        }
        if self.phase == Phase::Inspect && !view.request_pending {
            let steady = view.velocity.length() < cfg.photo_speed_mps;
            let placed = to_goal.length() < INSPECT_RADIUS_FACTOR * cfg.approach_tolerance_m
                && (view.height_above_goal - cfg.inspect_height_m).abs() < INSPECT_HEIGHT_TOL_M;
            let ready = steady && placed && aligned;
            let needs_green = self.params.feedback == FeedbackType::NeedsGreen;
            if green || (ready && !needs_green) {
                self.phase = Phase::AwaitCapture;
                return true;
            }
        }
        false
    }

    /// The command the pilot wants in its phase: the velocity toward the phase's waypoint
    /// (horizontal target and vertical speed) within its top speed, and the yaw rate that turns
    /// it to the goal's estimated yaw.
    fn wanted(&self, cfg: &PilotConfig, view: &PilotView, yaw_err: f32) -> (Vec3, f32) {
        let p = self.params;
        let top_speed = lerp(cfg.speed_range_mps, p.phi);
        let top_yaw_rate = lerp(cfg.yaw_rate_range, p.phi);
        let g = self.estimate.position;
        let green = self.light == LightState::Green;
        let climb_to = |target_z: f32| {
            (cfg.position_gain * (target_z - view.position.z))
                .clamp(-cfg.vertical_speed_mps, cfg.vertical_speed_mps)
        };
        let (horizontal_target, vz) = match self.phase {
            Phase::AlignYaw => (None, climb_to(cfg.cruise_altitude_m)),
            Phase::Approach => (Some(g), climb_to(cfg.cruise_altitude_m)),
            Phase::Descent => {
                // A pilot who needs green holds above the goal until it is shown.
                let floor = if p.feedback == FeedbackType::NeedsGreen && !green {
                    cfg.hold_height_m
                } else {
                    NO_FLOOR_M
                };
                let h = view.height_above_goal;
                let vz = if h > floor + HOLD_MARGIN_M {
                    -(cfg.position_gain * h).clamp(cfg.touchdown_speed_mps, cfg.vertical_speed_mps)
                } else {
                    climb_to(view.position.z + (floor - h))
                };
                (Some(g), vz)
            }
            Phase::Inspect | Phase::AwaitCapture => {
                let target_z = view.position.z + (cfg.inspect_height_m - view.height_above_goal);
                (Some(g), climb_to(target_z))
            }
            Phase::Idle => return (Vec3::ZERO, 0.0),
        };
        let v_des = match horizontal_target {
            Some(t) => {
                let d = t - Vec2::new(view.position.x, view.position.y);
                let v = cfg.position_gain * d;
                let v = if v.length() > top_speed {
                    v * (top_speed / v.length())
                } else {
                    v
                };
                Vec3::new(v.x, v.y, vz)
            }
            None => Vec3::new(0.0, 0.0, vz),
        };
        let w_des = (cfg.yaw_gain * yaw_err).clamp(-top_yaw_rate, top_yaw_rate);
        (v_des, w_des)
    }

    /// The thumbs: the stick slews toward the wanted command at the pilot's slew rate, jitter
    /// is added (from the non-deterministic stream), and red scales what reaches the UAV. The
    /// stick state itself is kept unscaled.
    fn thumbs(
        &mut self,
        cfg: &PilotConfig,
        dt: f32,
        v_des: Vec3,
        w_des: f32,
        photo: bool,
    ) -> PilotAction {
        let slew = lerp(cfg.slew_range_mps2, self.params.psi) * dt;
        let prev = self.last_action;
        let step = |from: f32, to: f32| from + (to - from).clamp(-slew, slew);
        let jitter = Normal::new(0.0, cfg.stick_jitter_std.max(1e-9)).unwrap();
        let mut j = || {
            if cfg.stick_jitter_std > 0.0 {
                jitter.sample(&mut self.nondet)
            } else {
                0.0
            }
        };
        let stick = Vec3::new(
            step(prev.velocity.x, v_des.x),
            step(prev.velocity.y, v_des.y),
            step(prev.velocity.z, v_des.z),
        );
        let stick_yaw = step(prev.yaw_rate, w_des);
        let (jx, jy, jz, jw) = (j(), j(), j(), j());
        let mut action = PilotAction {
            velocity: stick + Vec3::new(jx, jy, jz),
            yaw_rate: stick_yaw + jw,
            photo,
        };
        self.last_action = PilotAction {
            velocity: stick,
            yaw_rate: stick_yaw,
            photo,
        };
        if self.light == LightState::Red {
            action.velocity *= self.params.red_scale;
            action.yaw_rate *= self.params.red_scale;
        }
        action
    }
}

fn lerp(r: [f32; 2], t: f32) -> f32 {
    r[0] + (r[1] - r[0]) * t.clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pilot(feedback: FeedbackType, n: u32, m: u32, alpha: f32) -> Pilot {
        let params = PilotParams {
            alpha,
            beta: 0.5,
            psi: 0.5,
            phi: 0.5,
            feedback,
            n,
            m,
            red_scale: 0.25,
        };
        Pilot::new(params, 1, 2)
    }

    /// A 0.5 m platform 2 m ahead of a UAV at the origin.
    /// The default pilot without stick jitter or patience decay: actions are deterministic.
    fn steady_config() -> PilotConfig {
        PilotConfig {
            stick_jitter_std: 0.0,
            patience_decay: 0.0,
            ..PilotConfig::default()
        }
    }

    fn goal_ahead() -> Platform {
        Platform {
            center: Vec2::new(2.0, 0.0),
            yaw: 0.0,
            width: 0.5,
            length: 0.5,
            height: 0.1,
        }
    }

    /// A pilot on its way to `goal`, its estimate exact.
    fn approaching(feedback: FeedbackType, kind: TaskKind, goal: Platform) -> Pilot {
        let mut p = pilot(feedback, 1, 1, 0.5);
        p.task = Some((kind, goal));
        p.estimate = GoalEstimate {
            position: goal.center,
            yaw: 0.0,
        };
        p.phase = Phase::Approach;
        p
    }

    #[test]
    fn enters_red_after_n_lone_steps_and_leaves_after_m() {
        let cfg = PilotConfig {
            patience_decay: 0.0,
            patience_recovery: 0.0,
            ..PilotConfig::default()
        };
        let mut p = pilot(FeedbackType::MayReact, 3, 2, 0.5);
        p.update_lights(&cfg, true, false);
        p.update_lights(&cfg, true, false);
        assert_eq!(p.light, LightState::NoLight);
        // Both lights at once break the streak.
        p.update_lights(&cfg, true, true);
        p.update_lights(&cfg, true, false);
        p.update_lights(&cfg, true, false);
        assert_eq!(p.light, LightState::NoLight);
        p.update_lights(&cfg, true, false);
        assert_eq!(p.light, LightState::Red);
        // Stays while red continues; one dark step is not enough with M = 2.
        p.update_lights(&cfg, true, false);
        p.update_lights(&cfg, false, false);
        assert_eq!(p.light, LightState::Red);
        p.update_lights(&cfg, true, false);
        p.update_lights(&cfg, false, false);
        p.update_lights(&cfg, false, false);
        assert_eq!(p.light, LightState::NoLight);
    }

    #[test]
    fn green_needs_lone_green() {
        let cfg = PilotConfig {
            patience_decay: 0.0,
            ..PilotConfig::default()
        };
        let mut p = pilot(FeedbackType::NeedsGreen, 1, 1, 0.5);
        p.update_lights(&cfg, false, true);
        assert_eq!(p.light, LightState::Green);
        p.update_lights(&cfg, false, false);
        assert_eq!(p.light, LightState::NoLight);
    }

    #[test]
    fn a_new_task_starts_without_the_last_tasks_green() {
        let cfg = PilotConfig::default();
        let goal = Platform {
            center: Vec2::new(0.5, 0.5),
            yaw: 0.0,
            width: 0.5,
            length: 0.5,
            height: 0.3,
        };
        let mut p = pilot(FeedbackType::MayReact, 2, 6, 0.5);
        p.begin_task(&cfg, TaskKind::Inspect, goal);
        p.update_lights(&cfg, false, true);
        p.update_lights(&cfg, false, true);
        assert_eq!(p.light, LightState::Green);
        p.begin_task(&cfg, TaskKind::Land, goal);
        assert_eq!(p.light, LightState::NoLight);
        // And a green streak begun in the last task does not count toward the next's.
        p.update_lights(&cfg, false, true);
        p.begin_task(&cfg, TaskKind::Inspect, goal);
        p.update_lights(&cfg, false, true);
        assert_eq!(p.light, LightState::NoLight);
        // Red carries over: it is about where the pilot heads, not about one task.
        p.update_lights(&cfg, true, false);
        p.update_lights(&cfg, true, false);
        p.begin_task(&cfg, TaskKind::Land, goal);
        assert_eq!(p.light, LightState::Red);
    }

    #[test]
    fn patience_runs_out_into_frustration_and_recovers() {
        // alpha 0.5, decay 0.2 -> 0.1 per lit step: 10 lit steps empty it.
        let cfg = PilotConfig {
            patience_decay: 0.2,
            patience_recovery: 0.1,
            ..PilotConfig::default()
        };
        let mut p = pilot(FeedbackType::MayReact, 1, 3, 0.5);
        for i in 0..9 {
            p.update_lights(&cfg, true, false);
            assert_eq!(p.light, LightState::Red, "step {i}");
        }
        assert!((p.patience - 0.1).abs() < 1e-5);
        p.update_lights(&cfg, true, false);
        assert_eq!(p.light, LightState::Frustrated);
        // Lights are ignored while frustrated; recovery is 0.05 per dark step: 20 steps to 1.
        for _ in 0..19 {
            p.update_lights(&cfg, false, false);
            assert_eq!(p.light, LightState::Frustrated);
        }
        p.update_lights(&cfg, false, false);
        assert_eq!(p.light, LightState::NoLight);
        assert_eq!(p.patience, 1.0);
    }

    #[test]
    fn ignoring_pilot_never_changes_state() {
        let cfg = PilotConfig::default();
        let mut p = pilot(FeedbackType::Ignores, 1, 1, 1.0);
        for _ in 0..50 {
            p.update_lights(&cfg, true, false);
        }
        assert_eq!((p.light, p.patience), (LightState::NoLight, 1.0));
    }

    #[test]
    fn goal_update_equation_by_hand() {
        let cfg = PilotConfig {
            k_alpha: 4.0,
            k_beta: 10.0,
            ..PilotConfig::default()
        };
        let mut p = pilot(FeedbackType::MayReact, 1, 1, 0.5);
        let goal = Platform {
            center: Vec2::new(1.0, 0.0),
            yaw: 0.0,
            width: 0.5,
            length: 0.5,
            height: 0.1,
        };
        p.task = Some((TaskKind::Land, goal));
        p.estimate = GoalEstimate {
            position: Vec2::new(0.0, 0.0),
            yaw: 0.2,
        };
        p.last_action = PilotAction {
            velocity: Vec3::new(0.2, 0.0, 0.0),
            yaw_rate: 0.0,
            photo: false,
        };
        // a_a - a_u = (0.6, 0.4); alpha/K_alpha = 0.125; beta/K_beta = 0.05.
        p.update_estimate(&cfg, Some((Vec3::new(0.8, 0.4, 0.0), 0.4)));
        assert!((p.estimate.position.x - (0.125 * 0.6 + 0.05 * 1.0)).abs() < 1e-6);
        assert!((p.estimate.position.y - 0.125 * 0.4).abs() < 1e-6);
        assert!((p.estimate.yaw - (0.2 + 0.125 * 0.4 - 0.05 * 0.2)).abs() < 1e-6);
    }

    #[test]
    fn red_state_scales_the_action() {
        let cfg = steady_config();
        let goal = goal_ahead();
        let view = PilotView {
            position: Vec3::new(0.0, 0.0, 1.4),
            yaw: 0.0,
            velocity: Vec3::ZERO,
            height_above_goal: 1.2,
            assistant: None,
            red_shown: true,
            green_shown: false,
            request_pending: false,
        };
        let mut a = approaching(FeedbackType::MayReact, TaskKind::Land, goal);
        let mut b = approaching(FeedbackType::Ignores, TaskKind::Land, goal);
        let ra = a.act(&cfg, 0.2, &view);
        let rb = b.act(&cfg, 0.2, &view);
        assert_eq!(a.light, LightState::Red);
        assert!(rb.velocity.x > 0.0);
        assert!((ra.velocity.x - 0.25 * rb.velocity.x).abs() < 1e-6);
    }

    /// Green is "do the essential action now": on the way to an inspection the pilot requests
    /// the photo at once, on the way to a landing it descends; without green it keeps flying.
    #[test]
    fn green_on_the_way_requests_the_photo_or_descends() {
        let cfg = steady_config();
        let goal = goal_ahead();
        let view = |green: bool| PilotView {
            position: Vec3::new(0.0, 0.0, 1.4),
            yaw: 0.0,
            velocity: Vec3::new(0.5, 0.0, 0.0),
            height_above_goal: 1.2,
            assistant: None,
            red_shown: false,
            green_shown: green,
            request_pending: false,
        };
        for kind in [TaskKind::Inspect, TaskKind::Land] {
            for green in [false, true] {
                let mut p = approaching(FeedbackType::MayReact, kind, goal);
                let a = p.act(&cfg, 0.2, &view(green));
                let expected = match (green, kind) {
                    (false, _) => Phase::Approach,
                    (true, TaskKind::Inspect) => Phase::AwaitCapture,
                    (true, TaskKind::Land) => Phase::Descent,
                };
                assert_eq!(p.phase, expected, "{kind:?}, green {green}");
                assert_eq!(a.photo, green && kind == TaskKind::Inspect);
                assert_eq!(p.intends_to_land(), kind == TaskKind::Land);
            }
        }
    }
}
