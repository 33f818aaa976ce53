//! The blend of pilot and assistant: the UAV is commanded the mean of the pilot's motion and
//! the assistant's, the assistant's scaled to physical units by `controller.assistant_speed_scale`
//! and `controller.assistant_yaw_rate_scale`. [`Blend::command`] is that rule (the env's
//! `command` stage applies it); [`Blend::assistant_for`] is its inverse, the assistant motion
//! whose blend with the pilot's is a wanted command (what the guide outputs). Both live here
//! so that they change together.

use crate::config::ControllerConfig;
use crate::math::Vec3;
use crate::obs::PilotAction;

/// The blend's scales, from the controller config.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Blend {
    speed_scale: f32,
    yaw_rate_scale: f32,
}

impl Blend {
    pub fn new(c: &ControllerConfig) -> Self {
        Self {
            speed_scale: c.assistant_speed_scale,
            yaw_rate_scale: c.assistant_yaw_rate_scale,
        }
    }

    /// The command (world velocity m/s, yaw rate rad/s) of the pilot's action blended with the
    /// assistant's normalised motion (`velocity`, `yaw_rate` in [-1, 1]).
    pub fn command(&self, pilot: &PilotAction, velocity: Vec3, yaw_rate: f32) -> (Vec3, f32) {
        (
            0.5 * (pilot.velocity + velocity * self.speed_scale),
            0.5 * (pilot.yaw_rate + yaw_rate * self.yaw_rate_scale),
        )
    }

    /// The assistant's normalised motion whose blend with `pilot` is the command `(v, w)`;
    /// unclipped (outside [-1, 1] where the command is out of the assistant's reach).
    pub fn assistant_for(&self, pilot: &PilotAction, v: Vec3, w: f32) -> (Vec3, f32) {
        (
            (v * 2.0 - pilot.velocity) / self.speed_scale,
            (2.0 * w - pilot.yaw_rate) / self.yaw_rate_scale,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn vec3() -> impl Strategy<Value = Vec3> {
        (-3.0f32..3.0, -3.0f32..3.0, -3.0f32..3.0).prop_map(|(x, y, z)| Vec3::new(x, y, z))
    }

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).abs().max_element() <= 1e-5 * (1.0 + b.abs().max_element())
    }

    #[test]
    fn the_command_is_the_mean() {
        let b = Blend::new(&ControllerConfig::default());
        let pilot = PilotAction {
            velocity: Vec3::new(0.4, 0.0, -0.2),
            yaw_rate: 0.2,
            photo: false,
        };
        let (v, w) = b.command(&pilot, Vec3::new(0.0, 0.6, 0.2), -0.4);
        assert_eq!((v, w), (Vec3::new(0.2, 0.3, 0.0), -0.1));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]
        /// The blend of the action `assistant_for` gives is the wanted command, and the other way
        /// round, for any scales.
        #[test]
        fn blend_and_inverse_round_trip(
            pilot_v in vec3(), pilot_w in -2.0f32..2.0, v in vec3(), w in -2.0f32..2.0,
            speed in 0.2f32..3.0, yaw in 0.2f32..3.0,
        ) {
            let c = ControllerConfig {
                assistant_speed_scale: speed,
                assistant_yaw_rate_scale: yaw,
                ..ControllerConfig::default()
            };
            let b = Blend::new(&c);
            let pilot = PilotAction { velocity: pilot_v, yaw_rate: pilot_w, photo: false };
            let (av, aw) = b.assistant_for(&pilot, v, w);
            let (cv, cw) = b.command(&pilot, av, aw);
            prop_assert!(close(cv, v), "{cv:?} vs {v:?}");
            prop_assert!((cw - w).abs() <= 1e-5 * (1.0 + w.abs()), "{cw} vs {w}");
            let (bv, bw) = b.assistant_for(&pilot, cv, cw);
            prop_assert!(close(bv, av), "{bv:?} vs {av:?}");
            prop_assert!((bw - aw).abs() <= 1e-4 * (1.0 + aw.abs()), "{bw} vs {aw}");
        }
    }
}
