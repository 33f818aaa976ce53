//! Every tunable of the environment, with the paper's values (or our documented choices where
//! the paper is silent) as defaults. All sections reject unknown fields.

use crate::camera::CameraRigConfig;
use crate::costs::CostWeights;
use crate::pilot::PilotConfig;
use crate::scene::SceneConfig;
use serde::{Deserialize, Serialize};

/// The environment configuration (config table `[env]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Number of vectorised environments (paper: 24).
    pub num_envs: usize,
    /// Physics worlds the envs are split over; each world is stepped on one thread. Results do
    /// not depend on the thread count, but they do depend on this value.
    pub physics_shards: usize,
    /// Distance between neighbouring env arenas on the world grid, metres.
    pub grid_spacing_m: f32,
    /// Policy step, seconds of simulated time (paper: 200 ms).
    pub step_dt_s: f32,
    /// Physics substeps per second **[ours]**.
    pub physics_hz: u32,
    /// Episode limit in policy steps (paper: 3 minutes = 900 steps of 200 ms).
    pub max_steps: u32,
    /// Tasks per training mission, uniform in [min, max] (paper: 1-3).
    pub tasks_min: u32,
    pub tasks_max: u32,
    /// Probability that a training task is a landing (else an inspection). A landing that is not
    /// the last task is followed by a take-off.
    pub land_probability: f32,
    /// Yaw threshold of both success tests, degrees (paper: 20).
    pub yaw_threshold_deg: f32,
    pub scene: SceneConfig,
    pub camera: CameraRigConfig,
    pub uav: UavConfig,
    pub controller: ControllerConfig,
    pub pilot: PilotConfig,
    pub costs: CostWeights,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            num_envs: 24,
            physics_shards: 2,
            grid_spacing_m: 12.0,
            step_dt_s: 0.2,
            physics_hz: 100,
            max_steps: 900,
            tasks_min: 1,
            tasks_max: 3,
            land_probability: 0.5,
            yaw_threshold_deg: 20.0,
            scene: SceneConfig::default(),
            camera: CameraRigConfig::default(),
            uav: UavConfig::default(),
            controller: ControllerConfig::default(),
            pilot: PilotConfig::default(),
            costs: CostWeights::default(),
        }
    }
}

/// A config field that failed validation: dotted path below `[env]` and the reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `{field}`: {reason}")]
pub struct ConfigError {
    pub field: String,
    pub reason: String,
}

fn err(field: impl Into<String>, reason: impl Into<String>) -> ConfigError {
    ConfigError {
        field: field.into(),
        reason: reason.into(),
    }
}

impl EnvConfig {
    /// Substeps per policy step.
    pub fn substeps(&self) -> u32 {
        ((self.step_dt_s * self.physics_hz as f32).round() as u32).max(1)
    }

    /// Checks every field; the error names the first offending one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.num_envs == 0 || self.num_envs > 4096 {
            return Err(err(
                "num_envs",
                format!("must be in 1..=4096, got {}", self.num_envs),
            ));
        }
        if self.physics_shards == 0 || self.physics_shards > self.num_envs {
            return Err(err(
                "physics_shards",
                format!(
                    "must be in 1..=num_envs ({}), got {}",
                    self.num_envs, self.physics_shards
                ),
            ));
        }
        if !(self.step_dt_s > 0.0 && self.step_dt_s <= 1.0) {
            return Err(err(
                "step_dt_s",
                format!("must be in (0, 1], got {}", self.step_dt_s),
            ));
        }
        if !(20..=2000).contains(&self.physics_hz) {
            return Err(err(
                "physics_hz",
                format!("must be in 20..=2000, got {}", self.physics_hz),
            ));
        }
        if self.max_steps == 0 {
            return Err(err("max_steps", "must be positive"));
        }
        if self.tasks_min == 0 || self.tasks_min > self.tasks_max || self.tasks_max > 16 {
            return Err(err(
                "tasks_min",
                format!(
                    "need 1 <= tasks_min <= tasks_max <= 16, got {}..{}",
                    self.tasks_min, self.tasks_max
                ),
            ));
        }
        if !(0.0..=1.0).contains(&self.land_probability) {
            return Err(err("land_probability", "must be in [0, 1]"));
        }
        if !(self.yaw_threshold_deg > 0.0 && self.yaw_threshold_deg <= 180.0) {
            return Err(err("yaw_threshold_deg", "must be in (0, 180]"));
        }
        self.scene
            .validate()
            .map_err(|(f, r)| err(format!("scene.{f}"), r))?;
        if !(self.grid_spacing_m >= 2.0 * self.scene.wall_radius_m + 1.0) {
            return Err(err(
                "grid_spacing_m",
                format!(
                    "must be >= 2 * scene.wall_radius_m + 1 ({}), got {}",
                    2.0 * self.scene.wall_radius_m + 1.0,
                    self.grid_spacing_m
                ),
            ));
        }
        self.camera
            .validate()
            .map_err(|(f, r)| err(format!("camera.{f}"), r))?;
        self.uav
            .validate()
            .map_err(|(f, r)| err(format!("uav.{f}"), r))?;
        self.controller
            .validate()
            .map_err(|(f, r)| err(format!("controller.{f}"), r))?;
        self.pilot
            .validate()
            .map_err(|(f, r)| err(format!("pilot.{f}"), r))?;
        self.costs
            .validate()
            .map_err(|(f, r)| err(format!("costs.{f}"), r))?;
        Ok(())
    }
}

/// The airframe **[ours]**: a box body with four ball feet.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UavConfig {
    /// Total mass, kg.
    pub mass_kg: f32,
    /// Half extents of the body box, metres.
    pub body_half_extents_m: [f32; 3],
    /// Feet sit at (+-x, +-y, -z) from the body origin, metres.
    pub leg_x_m: f32,
    pub leg_y_m: f32,
    pub leg_z_m: f32,
    /// Radius of each foot, metres.
    pub foot_radius_m: f32,
    /// Friction coefficient of the feet.
    pub foot_friction: f32,
}

impl Default for UavConfig {
    fn default() -> Self {
        Self {
            mass_kg: 1.2,
            body_half_extents_m: [0.14, 0.14, 0.04],
            leg_x_m: 0.11,
            leg_y_m: 0.11,
            leg_z_m: 0.12,
            foot_radius_m: 0.015,
            foot_friction: 0.9,
        }
    }
}

impl UavConfig {
    fn validate(&self) -> Result<(), (&'static str, String)> {
        if !(self.mass_kg > 0.05 && self.mass_kg < 50.0) {
            return Err(("mass_kg", "must be in (0.05, 50)".into()));
        }
        if self
            .body_half_extents_m
            .iter()
            .any(|&h| !(h > 0.005 && h < 2.0))
        {
            return Err(("body_half_extents_m", "each must be in (0.005, 2)".into()));
        }
        if !(self.leg_x_m > 0.0 && self.leg_y_m > 0.0 && self.leg_z_m > self.body_half_extents_m[2])
        {
            return Err((
                "leg_z_m",
                "legs need positive x/y offsets and must reach below the body".into(),
            ));
        }
        if !(self.foot_radius_m > 0.001 && self.foot_radius_m < 0.2) {
            return Err(("foot_radius_m", "must be in (0.001, 0.2)".into()));
        }
        if !(self.foot_friction >= 0.0) {
            return Err(("foot_friction", "must be >= 0".into()));
        }
        Ok(())
    }

    /// Height of the foot bottoms below the body origin, metres.
    pub fn foot_drop(&self) -> f32 {
        self.leg_z_m + self.foot_radius_m
    }
}

/// Flight controller and disturbance model **[ours]** (the paper's UAV runs ArduPilot).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Time constant of horizontal velocity tracking, seconds.
    pub tau_horizontal_s: f32,
    /// Time constant of vertical velocity tracking, seconds.
    pub tau_vertical_s: f32,
    /// Time constant of yaw-rate tracking, seconds.
    pub tau_yaw_s: f32,
    /// Acceleration limits, m/s^2.
    pub max_horizontal_accel: f32,
    pub max_vertical_accel: f32,
    /// Command limits after blending, m/s and rad/s.
    pub max_horizontal_speed: f32,
    pub max_vertical_speed: f32,
    pub max_yaw_rate: f32,
    /// Scale of the assistant's normalised velocity outputs, m/s per unit.
    pub assistant_speed_scale: f32,
    /// Scale of the assistant's normalised yaw-rate output, rad/s per unit.
    pub assistant_yaw_rate_scale: f32,
    /// Command noise std far from the ground, m/s (and rad/s for yaw).
    pub noise_std: f32,
    pub yaw_noise_std: f32,
    /// Extra std at zero height from the ground effect, fading linearly to 0 at
    /// `ground_effect_height_m` above the surface below the UAV.
    pub ground_effect_std: f32,
    pub ground_effect_height_m: f32,
    /// Noise is clipped to +- this, m/s.
    pub noise_clip: f32,
    /// Speed the safety system pushes inward with outside the safe zone, m/s.
    pub safety_push_speed: f32,
    /// Linear speed below which the UAV counts as at rest, m/s; yaw rate likewise, rad/s.
    pub rest_speed: f32,
    pub rest_yaw_rate: f32,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            tau_horizontal_s: 0.35,
            tau_vertical_s: 0.25,
            tau_yaw_s: 0.2,
            max_horizontal_accel: 4.0,
            max_vertical_accel: 3.0,
            max_horizontal_speed: 2.0,
            max_vertical_speed: 1.0,
            max_yaw_rate: 1.5,
            assistant_speed_scale: 1.0,
            assistant_yaw_rate_scale: 1.0,
            noise_std: 0.02,
            yaw_noise_std: 0.02,
            ground_effect_std: 0.12,
            ground_effect_height_m: 0.6,
            noise_clip: 0.3,
            safety_push_speed: 0.6,
            rest_speed: 0.06,
            rest_yaw_rate: 0.1,
        }
    }
}

impl ControllerConfig {
    fn validate(&self) -> Result<(), (&'static str, String)> {
        let pos = [
            ("tau_horizontal_s", self.tau_horizontal_s),
            ("tau_vertical_s", self.tau_vertical_s),
            ("tau_yaw_s", self.tau_yaw_s),
            ("max_horizontal_accel", self.max_horizontal_accel),
            ("max_vertical_accel", self.max_vertical_accel),
            ("max_horizontal_speed", self.max_horizontal_speed),
            ("max_vertical_speed", self.max_vertical_speed),
            ("max_yaw_rate", self.max_yaw_rate),
            ("assistant_speed_scale", self.assistant_speed_scale),
            ("assistant_yaw_rate_scale", self.assistant_yaw_rate_scale),
            ("ground_effect_height_m", self.ground_effect_height_m),
            ("rest_speed", self.rest_speed),
            ("rest_yaw_rate", self.rest_yaw_rate),
        ];
        for (name, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err((name, format!("must be positive and finite, got {v}")));
            }
        }
        let non_neg = [
            ("noise_std", self.noise_std),
            ("yaw_noise_std", self.yaw_noise_std),
            ("ground_effect_std", self.ground_effect_std),
            ("noise_clip", self.noise_clip),
            ("safety_push_speed", self.safety_push_speed),
        ];
        for (name, v) in non_neg {
            if !(v.is_finite() && v >= 0.0) {
                return Err((name, format!("must be >= 0 and finite, got {v}")));
            }
        }
        if self.max_vertical_accel >= 9.0 {
            return Err((
                "max_vertical_accel",
                "must be < 9 m/s^2 (thrust cannot pull down)".into(),
            ));
        }
        Ok(())
    }
}
