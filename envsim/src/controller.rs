//! The flight controller **[ours]**: tracks a commanded world-frame velocity and yaw rate with
//! first-order responses and acceleration limits, as a stabilised multirotor in velocity mode
//! does. Applied at every physics substep by the vector layer.

use crate::config::ControllerConfig;
use crate::math::Vec3;

pub const GRAVITY: f32 = 9.81;

/// Force (N, world frame) that makes a body of `mass` at velocity `v` accelerate towards the
/// commanded velocity `cmd`: `(cmd - v) / tau`, limited per axis group, plus gravity
/// compensation. Thrust never pulls down (the vertical acceleration limit stays below g).
pub fn force(c: &ControllerConfig, mass: f32, cmd: Vec3, v: Vec3) -> Vec3 {
    let mut a_h = Vec3::new(cmd.x - v.x, cmd.y - v.y, 0.0) / c.tau_horizontal_s;
    let len = a_h.length();
    if len > c.max_horizontal_accel {
        a_h *= c.max_horizontal_accel / len;
    }
    let a_z = ((cmd.z - v.z) / c.tau_vertical_s).clamp(-c.max_vertical_accel, c.max_vertical_accel);
    mass * Vec3::new(a_h.x, a_h.y, a_z + GRAVITY)
}

/// Yaw rate after one substep of `dt` seconds of first-order tracking of `cmd`.
pub fn yaw_rate(c: &ControllerConfig, dt: f32, cmd: f32, current: f32) -> f32 {
    current + (cmd - current) * (dt / c.tau_yaw_s).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hover_force_balances_gravity() {
        let c = ControllerConfig::default();
        let f = force(&c, 1.2, Vec3::ZERO, Vec3::ZERO);
        assert!((f - Vec3::new(0.0, 0.0, 1.2 * GRAVITY)).length() < 1e-5);
    }

    #[test]
    fn acceleration_is_limited() {
        let c = ControllerConfig::default();
        let f = force(&c, 1.0, Vec3::new(10.0, 0.0, -10.0), Vec3::ZERO);
        assert!((f.x - c.max_horizontal_accel).abs() < 1e-5);
        assert!((f.z - (GRAVITY - c.max_vertical_accel)).abs() < 1e-5);
        assert!(f.z > 0.0);
    }

    #[test]
    fn first_order_velocity_response() {
        // Integrate the point mass: after one time constant the velocity reaches ~63 % of a
        // small step command (below the acceleration limit), and it converges.
        let c = ControllerConfig::default();
        let (m, dt) = (1.2, 0.001);
        let cmd = Vec3::new(0.5, 0.0, 0.0);
        let mut v = Vec3::ZERO;
        let steps = (c.tau_horizontal_s / dt) as usize;
        for _ in 0..steps {
            let f = force(&c, m, cmd, v);
            v += (f / m - Vec3::new(0.0, 0.0, GRAVITY)) * dt;
        }
        assert!(
            (v.x / 0.5 - (1.0 - (-1.0f32).exp())).abs() < 0.01,
            "{}",
            v.x
        );
        for _ in 0..10 * steps {
            let f = force(&c, m, cmd, v);
            v += (f / m - Vec3::new(0.0, 0.0, GRAVITY)) * dt;
        }
        assert!((v.x - 0.5).abs() < 1e-3 && v.z.abs() < 1e-5);
        let mut w = 0.0;
        for _ in 0..200 {
            w = yaw_rate(&c, 0.001, 1.0, w);
        }
        assert!((w - (1.0 - (-1.0f32).exp())).abs() < 0.01, "{w}");
    }
}
