//! Actions and observations as named types (appendix B of the paper), each with a fixed flat
//! layout (`DIM`, `write_to`) for the learner.
//!
//! Normalisation: velocities are divided by `controller.assistant_speed_scale` and yaw rates by
//! `controller.assistant_yaw_rate_scale`, so pilot and assistant actions share one unit.

use crate::math::{UavPose, Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Width of the perception latent (the CM-SVAE mean, paper: 24).
pub const LATENT_DIM: usize = 24;

/// The pilot's joystick action: world-frame target velocity (m/s), yaw rate (rad/s) and the
/// take-photo request. 5 values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PilotAction {
    pub velocity: Vec3,
    pub yaw_rate: f32,
    pub photo: bool,
}

impl PilotAction {
    pub const DIM: usize = 5;

    /// Writes `[vx, vy, vz, yaw_rate, photo]` normalised by the given scales (`photo` as 0/1).
    pub fn write_to(&self, out: &mut [f32], speed_scale: f32, yaw_scale: f32) {
        out[..3].copy_from_slice(&(self.velocity / speed_scale).to_array());
        out[3] = self.yaw_rate / yaw_scale;
        out[4] = self.photo as u8 as f32;
    }

    /// Reads what [`write_to`](Self::write_to) wrote with the same scales (`photo` is on above
    /// 0.5).
    pub fn read_from(inp: &[f32], speed_scale: f32, yaw_scale: f32) -> Self {
        Self {
            velocity: Vec3::new(inp[0], inp[1], inp[2]) * speed_scale,
            yaw_rate: inp[3] * yaw_scale,
            photo: inp[4] > 0.5,
        }
    }
}

/// The assistant's action, as the actor outputs it: 7 values in [-1, 1]. Velocity and yaw
/// rate are scaled by the controller's assistant scales; `photo`, `red` and `green` are
/// continuous and count as *on* when `> 0`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AssistantAction {
    pub velocity: Vec3,
    pub yaw_rate: f32,
    pub photo: f32,
    pub red: f32,
    pub green: f32,
}

impl AssistantAction {
    pub const DIM: usize = 7;

    /// Reads `[vx, vy, vz, yaw_rate, photo, red, green]`, clamping each to [-1, 1]
    /// (non-finite values become 0).
    pub fn from_slice(a: &[f32]) -> Self {
        let c = |x: f32| {
            if x.is_finite() {
                x.clamp(-1.0, 1.0)
            } else {
                0.0
            }
        };
        Self {
            velocity: Vec3::new(c(a[0]), c(a[1]), c(a[2])),
            yaw_rate: c(a[3]),
            photo: c(a[4]),
            red: c(a[5]),
            green: c(a[6]),
        }
    }

    pub fn write_to(&self, out: &mut [f32]) {
        out[..3].copy_from_slice(&self.velocity.to_array());
        out[3] = self.yaw_rate;
        out[4] = self.photo;
        out[5] = self.red;
        out[6] = self.green;
    }

    pub fn photo_on(&self) -> bool {
        self.photo > 0.0
    }
    pub fn red_on(&self) -> bool {
        self.red > 0.0
    }
    pub fn green_on(&self) -> bool {
        self.green > 0.0
    }
}

/// One lag of the Temporal-Encoder input `s_T` (36 values): the previous mean latent, the
/// pilot's previous action and the assistant's previous action. envsim leaves `latent` at
/// zero; the perception module fills it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TemporalRecord {
    pub latent: [f32; LATENT_DIM],
    pub prev_pilot: PilotAction,
    pub prev_assistant: AssistantAction,
}

impl TemporalRecord {
    pub const DIM: usize = LATENT_DIM + PilotAction::DIM + AssistantAction::DIM;

    pub fn write_to(&self, out: &mut [f32], speed_scale: f32, yaw_scale: f32) {
        out[..LATENT_DIM].copy_from_slice(&self.latent);
        self.prev_pilot
            .write_to(&mut out[LATENT_DIM..LATENT_DIM + 5], speed_scale, yaw_scale);
        self.prev_assistant
            .write_to(&mut out[LATENT_DIM + 5..Self::DIM]);
    }
}

/// The actor's current-branch input `s_A` without the latent: the pilot's current action
/// (5 values; the learner prepends the current mean latent for 29 in all).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ActorInput {
    pub pilot: PilotAction,
}

impl ActorInput {
    pub const DIM: usize = PilotAction::DIM;
}

/// Task type of the current task, as the critic sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TaskKind {
    Inspect,
    Land,
}

/// The simulated pilot's objective, as the critic sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Objective {
    Approach,
    Landing,
    Inspecting,
}

/// The critic's privileged state `s_C` without the latent (39 values; the learner appends the
/// mean latent for 63 in all, and with `learner.critic_goal_estimate` the pilot's goal
/// estimate, [`PilotEstimate`], after it). Available in simulation only.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CriticState {
    /// UAV position relative to the arena centre (m), yaw (rad), linear (m/s) and angular
    /// (rad/s) velocity, env frame.
    pub position: Vec3,
    pub yaw: f32,
    pub linear_velocity: Vec3,
    pub angular_velocity: Vec3,
    pub pilot: PilotAction,
    /// The assistant's previous action.
    pub assistant: AssistantAction,
    /// Goal platform's top centre relative to the UAV, in the body frame (m).
    pub goal_offset_body: Vec3,
    /// Goal platform's yaw minus the UAV's, wrapped to [-pi, pi).
    pub goal_relative_yaw: f32,
    pub task: TaskKind,
    /// Goal platform width, length, height (m).
    pub goal_size: Vec3,
    pub patience: f32,
    pub red: bool,
    pub green: bool,
    pub objective: Objective,
    /// The pilot's goal estimate against the goal; not in the 39 values of
    /// [`write_to`](Self::write_to), but in its own block ([`PilotEstimate::write_to`]).
    pub estimate: PilotEstimate,
}

impl CriticState {
    pub const DIM: usize = 39;

    /// Layout: position 3, yaw (sin, cos) 2, linear velocity 3, angular velocity 3, pilot
    /// action 5, assistant action 7, goal offset 3, goal relative yaw (sin, cos) 2, task one-hot
    /// (inspect, land) 2, goal size 3, patience 1, red 1, green 1, objective one-hot (approach,
    /// landing, inspecting) 3.
    pub fn write_to(&self, out: &mut [f32], speed_scale: f32, yaw_scale: f32) {
        let mut w = Writer { out, at: 0 };
        w.vec3(self.position);
        w.push(self.yaw.sin());
        w.push(self.yaw.cos());
        w.vec3(self.linear_velocity);
        w.vec3(self.angular_velocity);
        self.pilot.write_to(w.take(5), speed_scale, yaw_scale);
        self.assistant.write_to(w.take(7));
        w.vec3(self.goal_offset_body);
        w.push(self.goal_relative_yaw.sin());
        w.push(self.goal_relative_yaw.cos());
        w.push((self.task == TaskKind::Inspect) as u8 as f32);
        w.push((self.task == TaskKind::Land) as u8 as f32);
        w.vec3(self.goal_size);
        w.push(self.patience);
        w.push(self.red as u8 as f32);
        w.push(self.green as u8 as f32);
        for o in [
            Objective::Approach,
            Objective::Landing,
            Objective::Inspecting,
        ] {
            w.push((self.objective == o) as u8 as f32);
        }
        debug_assert_eq!(w.at, Self::DIM);
    }

    /// Reads what [`write_to`](Self::write_to) wrote with the same scales: angles come back
    /// from their sine and cosine, one-hots by their largest entry.
    pub fn read_from(inp: &[f32], speed_scale: f32, yaw_scale: f32) -> Self {
        let v3 = |i: usize| Vec3::new(inp[i], inp[i + 1], inp[i + 2]);
        let angle = |i: usize| inp[i].atan2(inp[i + 1]);
        let on = |i: usize| inp[i] > 0.5;
        let objective = [
            Objective::Approach,
            Objective::Landing,
            Objective::Inspecting,
        ][(0..3).fold(0, |best, k| {
            if inp[36 + k] > inp[36 + best] {
                k
            } else {
                best
            }
        })];
        Self {
            position: v3(0),
            yaw: angle(3),
            linear_velocity: v3(5),
            angular_velocity: v3(8),
            pilot: PilotAction::read_from(&inp[11..16], speed_scale, yaw_scale),
            assistant: AssistantAction::from_slice(&inp[16..23]),
            goal_offset_body: v3(23),
            goal_relative_yaw: angle(26),
            task: if inp[28] > inp[29] {
                TaskKind::Inspect
            } else {
                TaskKind::Land
            },
            goal_size: v3(30),
            patience: inp[33],
            red: on(34),
            green: on(35),
            objective,
            estimate: PilotEstimate::default(),
        }
    }
}

/// The simulated pilot's goal estimate, as the critic may see it **[ours]**: the paper's
/// critic state holds the pilot's patience and light states but not where it believes the goal
/// is, and without that a critic cannot tell a pilot heading for the wrong platform, the one
/// a red light is for, from one heading for its goal. 5 values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PilotEstimate {
    /// The estimated goal centre minus the goal's centre, horizontal, in the UAV's body frame
    /// (m).
    pub offset_body: Vec2,
    /// The estimated goal yaw minus the goal's, wrapped to [-pi, pi).
    pub relative_yaw: f32,
    /// The platform nearest the estimate is not the goal: the pilot heads for another
    /// platform ([`crate::env::EnvState::misdirected`]).
    pub misdirected: bool,
}

impl PilotEstimate {
    pub const DIM: usize = 5;

    /// Layout: offset 2, relative yaw (sin, cos) 2, misdirected 1.
    pub fn write_to(&self, out: &mut [f32]) {
        let mut w = Writer { out, at: 0 };
        w.push(self.offset_body.x);
        w.push(self.offset_body.y);
        w.push(self.relative_yaw.sin());
        w.push(self.relative_yaw.cos());
        w.push(self.misdirected as u8 as f32);
        debug_assert_eq!(w.at, Self::DIM);
    }

    /// Reads what [`write_to`](Self::write_to) wrote.
    pub fn read_from(inp: &[f32]) -> Self {
        Self {
            offset_body: Vec2::new(inp[0], inp[1]),
            relative_yaw: inp[2].atan2(inp[3]),
            misdirected: inp[4] > 0.5,
        }
    }
}

/// Ground truth for the Temporal-Decoder `y` (9 values).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DecoderTargets {
    /// UAV linear velocity, env frame, m/s.
    pub linear_velocity: Vec3,
    /// UAV angular velocity, env frame, rad/s.
    pub angular_velocity: Vec3,
    /// Outstanding capture time: seconds since the pilot's photo request that has not yet been
    /// served (0 when none is pending).
    pub outstanding_capture_s: f32,
    /// Whether the pilot is in the red / green state (BCE targets, 0 or 1).
    pub red_state: bool,
    pub green_state: bool,
}

impl DecoderTargets {
    pub const DIM: usize = 9;
    /// Index of `outstanding_capture_s` in the flat layout.
    pub const OCT: usize = 6;

    pub fn write_to(&self, out: &mut [f32]) {
        let mut w = Writer { out, at: 0 };
        w.vec3(self.linear_velocity);
        w.vec3(self.angular_velocity);
        w.push(self.outstanding_capture_s);
        w.push(self.red_state as u8 as f32);
        w.push(self.green_state as u8 as f32);
    }
}

/// Everything one env reports after a step or reset.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// The `s_T` record of this step (previous latent slot, previous actions).
    pub temporal: TemporalRecord,
    /// `s_A` without the latent.
    pub actor: ActorInput,
    /// `s_C` without the latent.
    pub critic: CriticState,
    /// Temporal-Decoder targets `y`.
    pub targets: DecoderTargets,
    /// UAV pose in the env frame, for the renderer.
    pub pose: UavPose,
}

struct Writer<'a> {
    out: &'a mut [f32],
    at: usize,
}

impl Writer<'_> {
    fn push(&mut self, v: f32) {
        self.out[self.at] = v;
        self.at += 1;
    }
    fn vec3(&mut self, v: Vec3) {
        self.take(3).copy_from_slice(&v.to_array());
    }
    fn take(&mut self, n: usize) -> &mut [f32] {
        let s = &mut self.out[self.at..self.at + n];
        self.at += n;
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dims_match_the_paper_layout() {
        assert_eq!(TemporalRecord::DIM, 36);
        assert_eq!(LATENT_DIM + ActorInput::DIM, 29);
        assert_eq!(CriticState::DIM + LATENT_DIM, 63);
        assert_eq!(DecoderTargets::DIM, 9);
    }

    #[test]
    fn assistant_action_round_trips_and_clamps() {
        let a = AssistantAction::from_slice(&[0.5, -2.0, f32::NAN, 0.1, 0.2, -0.3, 1.0]);
        let mut out = [0.0; 7];
        a.write_to(&mut out);
        assert_eq!(out, [0.5, -1.0, 0.0, 0.1, 0.2, -0.3, 1.0]);
        assert!(a.photo_on() && !a.red_on() && a.green_on());
    }

    #[test]
    fn critic_state_reads_back_what_it_wrote() {
        let c = CriticState {
            position: Vec3::new(1.0, -2.0, 0.5),
            yaw: 2.5,
            linear_velocity: Vec3::new(0.1, 0.2, -0.3),
            angular_velocity: Vec3::new(0.0, 0.01, -0.4),
            pilot: PilotAction {
                velocity: Vec3::new(0.6, -0.2, 0.1),
                yaw_rate: -0.3,
                photo: true,
            },
            assistant: AssistantAction {
                velocity: Vec3::new(0.5, 0.0, -0.5),
                yaw_rate: 0.25,
                photo: -1.0,
                red: 1.0,
                green: -1.0,
            },
            goal_offset_body: Vec3::new(0.3, -0.1, -0.9),
            goal_relative_yaw: -3.0,
            task: TaskKind::Inspect,
            goal_size: Vec3::new(0.5, 0.6, 0.12),
            patience: 0.75,
            red: true,
            green: false,
            objective: Objective::Inspecting,
            estimate: PilotEstimate::default(),
        };
        let mut flat = [0.0; CriticState::DIM];
        c.write_to(&mut flat, 2.0, 0.5);
        let back = CriticState::read_from(&flat, 2.0, 0.5);
        let mut again = [0.0; CriticState::DIM];
        back.write_to(&mut again, 2.0, 0.5);
        for (a, b) in flat.iter().zip(&again) {
            assert!((a - b).abs() < 1e-5, "{flat:?} vs {again:?}");
        }
        assert!((back.yaw - c.yaw).abs() < 1e-5);
        assert!((back.goal_relative_yaw - c.goal_relative_yaw).abs() < 1e-5);
        assert_eq!((back.task, back.objective), (c.task, c.objective));
        assert!(back.pilot.photo && back.red && !back.green);
    }

    #[test]
    fn pilot_estimate_reads_back_what_it_wrote() {
        for e in [
            PilotEstimate {
                offset_body: Vec2::new(0.4, -1.2),
                relative_yaw: -2.9,
                misdirected: true,
            },
            PilotEstimate::default(),
        ] {
            let mut flat = [0.0; PilotEstimate::DIM];
            e.write_to(&mut flat);
            let back = PilotEstimate::read_from(&flat);
            assert_eq!(back.offset_body, e.offset_body);
            assert!((back.relative_yaw - e.relative_yaw).abs() < 1e-5);
            assert_eq!(back.misdirected, e.misdirected);
        }
    }
}
