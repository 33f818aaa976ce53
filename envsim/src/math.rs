//! Small geometry helpers shared by the whole crate (and by the renderer).
//!
//! Frames: the **env frame** is right-handed, Z up, origin at the arena centre on the floor.
//! The **body frame** of the UAV has x forward, y left, z up. The UAV is kept level by its
//! flight controller (roll and pitch are not simulated), so a pose is a position plus a yaw.

pub use rapier3d::glamx::{Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::f32::consts::{PI, TAU};

/// Wraps an angle in radians to `[-pi, pi)`.
pub fn wrap_angle(a: f32) -> f32 {
    let w = (a + PI).rem_euclid(TAU) - PI;
    // rem_euclid can return TAU for tiny negative inputs because of rounding.
    if w >= PI { w - TAU } else { w }
}

/// Rotates a horizontal vector by `yaw` radians about +Z.
pub fn rotate_z(v: Vec3, yaw: f32) -> Vec3 {
    let (s, c) = yaw.sin_cos();
    Vec3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
}

/// Pose of a level UAV in the env frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct UavPose {
    /// Position of the body origin (centre of the airframe), metres.
    pub position: Vec3,
    /// Heading of the body +x axis, radians, counter-clockwise from env +x.
    pub yaw: f32,
}

impl UavPose {
    /// Body-frame point to env frame.
    pub fn to_env(&self, p_body: Vec3) -> Vec3 {
        self.position + rotate_z(p_body, self.yaw)
    }
    /// Env-frame point to body frame.
    pub fn to_body(&self, p_env: Vec3) -> Vec3 {
        rotate_z(p_env - self.position, -self.yaw)
    }
    /// Body-frame direction to env frame.
    pub fn dir_to_env(&self, d_body: Vec3) -> Vec3 {
        rotate_z(d_body, self.yaw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_known_values() {
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-6);
        assert!((wrap_angle(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-6);
        assert_eq!(wrap_angle(0.25), 0.25);
        assert!((wrap_angle(PI) + PI).abs() < 1e-6);
    }

    #[test]
    fn pose_round_trip() {
        let pose = UavPose {
            position: Vec3::new(1.0, -2.0, 1.5),
            yaw: 0.7,
        };
        let p = Vec3::new(0.3, 0.1, -0.2);
        let back = pose.to_body(pose.to_env(p));
        assert!((back - p).length() < 1e-5);
    }

    proptest::proptest! {
        #[test]
        fn wrapped_angles_stay_in_range(a in -1000.0f32..1000.0) {
            let w = wrap_angle(a);
            proptest::prop_assert!((-PI..PI).contains(&w));
            // Same direction as the input.
            proptest::prop_assert!((w.sin() - a.sin()).abs() < 1e-3 && (w.cos() - a.cos()).abs() < 1e-3);
        }
    }
}
