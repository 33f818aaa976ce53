//! The paper's reward, written as a **cost** (appendix B): lower is better. A successful
//! landing contributes `-k0`, a failed one `+k0`; every other term is a non-negative penalty
//! except the inspection success bonus `-k5 P / (W H)`. Learners keep this convention: the
//! twin-critic target takes the *maximum* and the actor *minimises* Q.
//!
//! `R = R_Landing + R_Inspection + R_Cooperation`, with
//! - `R_Landing = k0 R_LS + k1 R_HVel + k2 R_VVel + k3 R_YVel`,
//!   `R_iVel = (H_T - H) / H_T * v_i^2` if `H < H_T` else 0, during landing tasks, `H` being
//!   the height of the feet above the goal platform's top;
//! - `R_Inspection = k4 R_IT + k5 R_IS + k6 R_IVel + k7 R_IA`, `R_IT = 1.07^T` while a photo
//!   request is pending (`T` steps since the request), `R_IS = -P / (W H)` for a successful
//!   capture and `1` for a failed or unrequested one (and for a request the pilot gave up on),
//!   `R_IVel = V^2` and `R_IA = omega^2` at the moment of a capture;
//! - `R_Cooperation = k8 |v_a - v_u|^2 + k9 (w_a - w_u)^2 + k10 [red on] + k11 [green on]`,
//!   velocities in m/s and yaw rates in rad/s (zero when no assistant flies);
//! - **[ours]** `k12` on every step with a task in progress (`task_time`, 0 by default: the
//!   paper's reward has no such term).

use crate::math::Vec3;
use crate::obs::TaskKind;
use serde::{Deserialize, Serialize};

/// Weights of the cost terms (config table `[env.costs]`), the paper's values by default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CostWeights {
    pub landing_success: f32,
    pub landing_horizontal_velocity: f32,
    pub landing_vertical_velocity: f32,
    pub landing_yaw_velocity: f32,
    pub inspection_time: f32,
    pub inspection_success: f32,
    pub inspection_velocity: f32,
    pub inspection_angular_velocity: f32,
    pub cooperation_xyz: f32,
    pub cooperation_yaw: f32,
    pub red_light: f32,
    pub green_light: f32,
    /// Cost of every step with a task in progress **[ours]** (0 in the paper): makes a task
    /// that never ends dearer than a failed one.
    pub task_time: f32,
    /// Threshold height H_T of the landing velocity penalties, metres **[ours]**.
    pub landing_threshold_height_m: f32,
    /// Base of the pending-time penalty `base^T` (paper: 1.07).
    pub inspection_time_base: f32,
}

impl Default for CostWeights {
    fn default() -> Self {
        Self {
            landing_success: 12.0,
            landing_horizontal_velocity: 30.0,
            landing_vertical_velocity: 5.0,
            landing_yaw_velocity: 15.0,
            inspection_time: 0.4,
            inspection_success: 50.0,
            inspection_velocity: 150.0,
            inspection_angular_velocity: 150.0,
            cooperation_xyz: 0.45,
            cooperation_yaw: 0.3,
            red_light: 0.07,
            green_light: 0.07,
            task_time: 0.0,
            landing_threshold_height_m: 1.0,
            inspection_time_base: 1.07,
        }
    }
}

impl CostWeights {
    pub(crate) fn validate(&self) -> Result<(), (&'static str, String)> {
        if !(self.landing_threshold_height_m > 0.0) {
            return Err(("landing_threshold_height_m", "must be positive".into()));
        }
        if !(self.inspection_time_base >= 1.0 && self.inspection_time_base < 2.0) {
            return Err(("inspection_time_base", "must be in [1, 2)".into()));
        }
        let all = [
            self.landing_success,
            self.landing_horizontal_velocity,
            self.landing_vertical_velocity,
            self.landing_yaw_velocity,
            self.inspection_time,
            self.inspection_success,
            self.inspection_velocity,
            self.inspection_angular_velocity,
            self.cooperation_xyz,
            self.cooperation_yaw,
            self.red_light,
            self.green_light,
            self.task_time,
        ];
        if all.iter().any(|w| !w.is_finite()) {
            return Err(("landing_success", "every weight must be finite".into()));
        }
        Ok(())
    }
}

/// Each weighted term of one step's cost; `total()` is their sum.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CostTerms {
    pub landing_success: f32,
    pub landing_horizontal_velocity: f32,
    pub landing_vertical_velocity: f32,
    pub landing_yaw_velocity: f32,
    pub inspection_time: f32,
    pub inspection_success: f32,
    pub inspection_velocity: f32,
    pub inspection_angular_velocity: f32,
    pub cooperation_xyz: f32,
    pub cooperation_yaw: f32,
    pub red_light: f32,
    pub green_light: f32,
    pub task_time: f32,
}

impl CostTerms {
    /// Names of the terms, in `to_array` order (for logs and CSV headers).
    pub const NAMES: [&'static str; 13] = [
        "landing_success",
        "landing_horizontal_velocity",
        "landing_vertical_velocity",
        "landing_yaw_velocity",
        "inspection_time",
        "inspection_success",
        "inspection_velocity",
        "inspection_angular_velocity",
        "cooperation_xyz",
        "cooperation_yaw",
        "red_light",
        "green_light",
        "task_time",
    ];

    pub fn to_array(&self) -> [f32; 13] {
        [
            self.landing_success,
            self.landing_horizontal_velocity,
            self.landing_vertical_velocity,
            self.landing_yaw_velocity,
            self.inspection_time,
            self.inspection_success,
            self.inspection_velocity,
            self.inspection_angular_velocity,
            self.cooperation_xyz,
            self.cooperation_yaw,
            self.red_light,
            self.green_light,
            self.task_time,
        ]
    }

    pub fn total(&self) -> f32 {
        self.to_array().iter().sum()
    }

    /// Adds another step's terms (for episode sums).
    pub fn accumulate(&mut self, o: &CostTerms) {
        let mut a = self.to_array();
        for (x, y) in a.iter_mut().zip(o.to_array()) {
            *x += y;
        }
        *self = Self::from_array(a);
    }

    pub fn from_array(a: [f32; 13]) -> Self {
        Self {
            landing_success: a[0],
            landing_horizontal_velocity: a[1],
            landing_vertical_velocity: a[2],
            landing_yaw_velocity: a[3],
            inspection_time: a[4],
            inspection_success: a[5],
            inspection_velocity: a[6],
            inspection_angular_velocity: a[7],
            cooperation_xyz: a[8],
            cooperation_yaw: a[9],
            red_light: a[10],
            green_light: a[11],
            task_time: a[12],
        }
    }
}

/// A photo capture this step and how it went.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Capture {
    /// Requested by the pilot, of the goal of an inspection task, all four corners in view and
    /// yaw within the threshold.
    pub success: bool,
    /// Platform-pixel fraction `P / (W H)` of the goal platform in the combined view.
    pub pixel_fraction: f32,
}

/// What the cost of one step depends on (measured at the end of the step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CostInputs {
    /// The task in progress during the step (`None` once the mission is over).
    pub task: Option<TaskKind>,
    /// A landing attempt ended this step: `Some(success)`.
    pub landing: Option<bool>,
    /// Height of the feet above the goal platform's top, metres (clamped at 0).
    pub height_above_goal: f32,
    pub linear_velocity: Vec3,
    pub yaw_rate: f32,
    /// Steps since the pilot's pending photo request (`None` if none is pending).
    pub pending_request_steps: Option<u32>,
    pub capture: Option<Capture>,
    /// The pilot gave up waiting for a capture this step: the inspection failed without one.
    pub request_given_up: bool,
    /// Pilot's commanded velocity and yaw rate (physical units).
    pub pilot_velocity: Vec3,
    pub pilot_yaw_rate: f32,
    /// Assistant's commanded velocity and yaw rate (physical units) and its lights, if an
    /// assistant flies.
    pub assistant: Option<AssistantCommand>,
}

/// The assistant's contribution, in physical units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AssistantCommand {
    pub velocity: Vec3,
    pub yaw_rate: f32,
    pub red: bool,
    pub green: bool,
}

/// Computes every weighted cost term of one step.
pub fn step_costs(w: &CostWeights, x: &CostInputs) -> CostTerms {
    let mut t = CostTerms::default();
    if let Some(success) = x.landing {
        t.landing_success = w.landing_success * if success { -1.0 } else { 1.0 };
    }
    if x.task == Some(TaskKind::Land) && x.height_above_goal < w.landing_threshold_height_m {
        let scale = (w.landing_threshold_height_m - x.height_above_goal.max(0.0))
            / w.landing_threshold_height_m;
        let v = x.linear_velocity;
        t.landing_horizontal_velocity =
            w.landing_horizontal_velocity * scale * (v.x * v.x + v.y * v.y);
        t.landing_vertical_velocity = w.landing_vertical_velocity * scale * v.z * v.z;
        t.landing_yaw_velocity = w.landing_yaw_velocity * scale * x.yaw_rate * x.yaw_rate;
    }
    if let Some(steps) = x.pending_request_steps {
        t.inspection_time = w.inspection_time * w.inspection_time_base.powi(steps as i32);
    }
    if let Some(c) = x.capture {
        t.inspection_success =
            w.inspection_success * if c.success { -c.pixel_fraction } else { 1.0 };
        t.inspection_velocity = w.inspection_velocity * x.linear_velocity.length_squared();
        t.inspection_angular_velocity = w.inspection_angular_velocity * x.yaw_rate * x.yaw_rate;
    }
    if x.request_given_up {
        // The paper's pilot waits for a capture however long it takes (R_IT grows without
        // bound); ours gives up after `pilot.photo_timeout_steps`, and the inspection is
        // charged as the failed capture it is, so that outwaiting the pilot never pays.
        t.inspection_success = w.inspection_success;
    }
    if x.task.is_some() {
        t.task_time = w.task_time;
    }
    if let Some(a) = x.assistant {
        t.cooperation_xyz = w.cooperation_xyz * (a.velocity - x.pilot_velocity).length_squared();
        let dy = a.yaw_rate - x.pilot_yaw_rate;
        t.cooperation_yaw = w.cooperation_yaw * dy * dy;
        t.red_light = if a.red { w.red_light } else { 0.0 };
        t.green_light = if a.green { w.green_light } else { 0.0 };
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn quiet() -> CostInputs {
        CostInputs {
            task: None,
            landing: None,
            height_above_goal: 5.0,
            linear_velocity: Vec3::ZERO,
            yaw_rate: 0.0,
            pending_request_steps: None,
            request_given_up: false,
            capture: None,
            pilot_velocity: Vec3::ZERO,
            pilot_yaw_rate: 0.0,
            assistant: None,
        }
    }

    #[test]
    fn quiet_step_costs_nothing() {
        assert_eq!(
            step_costs(&CostWeights::default(), &quiet()),
            CostTerms::default()
        );
    }

    #[test]
    fn landing_success_and_failure() {
        let w = CostWeights::default();
        let ok = step_costs(
            &w,
            &CostInputs {
                landing: Some(true),
                ..quiet()
            },
        );
        assert_eq!(ok.landing_success, -12.0);
        let bad = step_costs(
            &w,
            &CostInputs {
                landing: Some(false),
                ..quiet()
            },
        );
        assert_eq!(bad.landing_success, 12.0);
        assert_eq!(bad.total(), 12.0);
    }

    #[test]
    fn landing_velocity_terms_by_hand() {
        // H = 0.25 m, H_T = 1: scale 0.75. v = (0.2, -0.4, -0.3), yaw rate 0.5.
        let w = CostWeights::default();
        let x = CostInputs {
            task: Some(TaskKind::Land),
            height_above_goal: 0.25,
            linear_velocity: Vec3::new(0.2, -0.4, -0.3),
            yaw_rate: 0.5,
            ..quiet()
        };
        let t = step_costs(&w, &x);
        assert!((t.landing_horizontal_velocity - 30.0 * 0.75 * 0.2).abs() < 1e-5); // 0.04+0.16
        assert!((t.landing_vertical_velocity - 5.0 * 0.75 * 0.09).abs() < 1e-5);
        assert!((t.landing_yaw_velocity - 15.0 * 0.75 * 0.25).abs() < 1e-5);
        // Above H_T, or during an inspection: nothing.
        assert_eq!(
            step_costs(
                &w,
                &CostInputs {
                    height_above_goal: 1.0,
                    ..x
                }
            )
            .landing_vertical_velocity,
            0.0
        );
        assert_eq!(
            step_costs(
                &w,
                &CostInputs {
                    task: Some(TaskKind::Inspect),
                    ..x
                }
            )
            .landing_vertical_velocity,
            0.0
        );
    }

    #[test]
    fn inspection_terms_by_hand() {
        let w = CostWeights::default();
        let t = step_costs(
            &w,
            &CostInputs {
                pending_request_steps: Some(3),
                ..quiet()
            },
        );
        assert!((t.inspection_time - 0.4 * 1.07f32.powi(3)).abs() < 1e-6); // 0.4 * 1.225043
        let given_up = step_costs(
            &w,
            &CostInputs {
                request_given_up: true,
                ..quiet()
            },
        );
        assert_eq!(given_up.inspection_success, 50.0);
        let cap = CostInputs {
            capture: Some(Capture {
                success: true,
                pixel_fraction: 0.2,
            }),
            linear_velocity: Vec3::new(0.1, 0.0, 0.1),
            yaw_rate: 0.2,
            ..quiet()
        };
        let t = step_costs(&w, &cap);
        assert!((t.inspection_success + 10.0).abs() < 1e-5); // -50 * 0.2
        assert!((t.inspection_velocity - 150.0 * 0.02).abs() < 1e-5);
        assert!((t.inspection_angular_velocity - 150.0 * 0.04).abs() < 1e-5);
        let fail = CostInputs {
            capture: Some(Capture {
                success: false,
                pixel_fraction: 0.2,
            }),
            ..quiet()
        };
        assert_eq!(step_costs(&w, &fail).inspection_success, 50.0);
    }

    #[test]
    fn cooperation_terms_by_hand() {
        let w = CostWeights::default();
        let x = CostInputs {
            pilot_velocity: Vec3::new(1.0, 0.0, 0.0),
            pilot_yaw_rate: 0.5,
            assistant: Some(AssistantCommand {
                velocity: Vec3::new(0.0, 1.0, 0.0),
                yaw_rate: -0.5,
                red: true,
                green: false,
            }),
            ..quiet()
        };
        let t = step_costs(&w, &x);
        assert!((t.cooperation_xyz - 0.45 * 2.0).abs() < 1e-6);
        assert!((t.cooperation_yaw - 0.3 * 1.0).abs() < 1e-6);
        assert_eq!((t.red_light, t.green_light), (0.07, 0.0));
        assert!((t.total() - (0.9 + 0.3 + 0.07)).abs() < 1e-5);
    }

    proptest! {
        #[test]
        fn costs_are_finite(
            h in 0.0f32..3.0, vx in -3.0f32..3.0, vz in -2.0f32..2.0, yr in -2.0f32..2.0,
            pending in proptest::option::of(0u32..900), frac in 0.0f32..1.0, success in any::<bool>(),
            land in proptest::option::of(any::<bool>()), ax in -1.0f32..1.0,
        ) {
            let x = CostInputs {
                task: Some(if success { TaskKind::Land } else { TaskKind::Inspect }),
                landing: land,
                height_above_goal: h,
                linear_velocity: Vec3::new(vx, -vx, vz),
                yaw_rate: yr,
                pending_request_steps: pending,
                capture: Some(Capture { success, pixel_fraction: frac }),
                request_given_up: false,
                pilot_velocity: Vec3::new(vz, vx, 0.0),
                pilot_yaw_rate: yr,
                assistant: Some(AssistantCommand { velocity: Vec3::splat(ax), yaw_rate: ax, red: success, green: !success }),
            };
            let t = step_costs(&CostWeights::default(), &x);
            prop_assert!(t.to_array().iter().all(|v| v.is_finite()));
            prop_assert!(t.total().is_finite());
        }
    }
}
