//! What the renderer draws: every object of a scene as a yawed box.
//!
//! The floor is one wide, flat box whose top face is the plane `z = 0`; the wall ring is a
//! polygon of thin boxes standing on the arena's `wall_radius`; each platform is the box of
//! [`envsim::scene::Platform`] with the same centre, yaw and extents. Drawing boxes only keeps
//! the whole batch one instanced draw of one 36-vertex cube.

use crate::RendererConfig;
use envsim::math::{Vec3, rotate_z};
use envsim::scene::Scene;

/// Object id of pixels that see nothing (cleared background).
pub const ID_NONE: u8 = 0;
/// Object id of the floor.
pub const ID_FLOOR: u8 = 1;
/// Object id of the wall ring.
pub const ID_WALL: u8 = 2;
/// Object id of platform `i` (index into `Scene::platforms`) is `ID_PLATFORM_BASE + i`.
pub const ID_PLATFORM_BASE: u8 = 3;
/// Most platforms a scene may hold: ids are 7 bits wide in the packed render target.
pub const MAX_PLATFORMS: usize = 127 - ID_PLATFORM_BASE as usize;

/// Object id of platform `index`.
pub fn platform_id(index: usize) -> u8 {
    ID_PLATFORM_BASE + index as u8
}

/// Which kind of surface a box is; decides its colours and its segmentation label.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BoxKind {
    Floor,
    Wall,
    /// A landing platform: its top face is safe to land on and carries the marker.
    Platform,
}

/// One drawn box in env-local coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneBox {
    /// Centre of the box, env frame, metres.
    pub center: Vec3,
    /// Half extents along the box's local x, y, z axes, metres.
    pub half: Vec3,
    /// Rotation of the local x axis about env +Z, radians.
    pub yaw: f32,
    /// What the box is.
    pub kind: BoxKind,
    /// Object id written into the id buffer.
    pub id: u8,
}

impl SceneBox {
    /// Distance along the ray `origin + s * dir` (`s > 0`) to the box's surface, if it is hit.
    /// `s` is in units of `dir`, so a unit-depth camera ray gives planar depth directly.
    pub fn ray_hit(&self, origin: Vec3, dir: Vec3) -> Option<f32> {
        let o = rotate_z(origin - self.center, -self.yaw);
        let d = rotate_z(dir, -self.yaw);
        let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
        for (o, d, h) in [
            (o.x, d.x, self.half.x),
            (o.y, d.y, self.half.y),
            (o.z, d.z, self.half.z),
        ] {
            if d.abs() < 1e-12 {
                if o.abs() > h {
                    return None;
                }
            } else {
                let (a, b) = ((-h - o) / d, (h - o) / d);
                lo = lo.max(a.min(b));
                hi = hi.min(a.max(b));
            }
        }
        (lo <= hi && lo > 0.0).then_some(lo)
    }
}

/// All boxes drawn for `scene`, in a fixed order: floor, wall segments, then platforms in
/// `scene.platforms` order.
pub fn scene_boxes(scene: &Scene, cfg: &RendererConfig) -> Vec<SceneBox> {
    let mut boxes = Vec::with_capacity(1 + cfg.wall_segments as usize + scene.platforms.len());
    let floor_half = cfg.floor_half_extent_m.max(scene.arena.wall_radius * 1.5);
    boxes.push(SceneBox {
        center: Vec3::new(0.0, 0.0, -0.5),
        half: Vec3::new(floor_half, floor_half, 0.5),
        yaw: 0.0,
        kind: BoxKind::Floor,
        id: ID_FLOOR,
    });
    let n = cfg.wall_segments.max(3);
    let r = scene.arena.wall_radius + 0.5 * cfg.wall_thickness_m;
    // Each segment covers its chord of the outer circle plus a little overlap, so no gaps open.
    let half_len = r * (std::f32::consts::PI / n as f32).tan() + 0.5 * cfg.wall_thickness_m;
    for k in 0..n {
        let phi = std::f32::consts::TAU * k as f32 / n as f32;
        boxes.push(SceneBox {
            center: Vec3::new(r * phi.cos(), r * phi.sin(), 0.5 * cfg.wall_height_m),
            half: Vec3::new(
                0.5 * cfg.wall_thickness_m,
                half_len,
                0.5 * cfg.wall_height_m,
            ),
            yaw: phi,
            kind: BoxKind::Wall,
            id: ID_WALL,
        });
    }
    for (i, p) in scene.platforms.iter().take(MAX_PLATFORMS).enumerate() {
        boxes.push(SceneBox {
            center: Vec3::new(p.center.x, p.center.y, 0.5 * p.height),
            half: Vec3::new(0.5 * p.width, 0.5 * p.length, 0.5 * p.height),
            yaw: p.yaw,
            kind: BoxKind::Platform,
            id: platform_id(i),
        });
    }
    boxes
}

/// Side length of a platform's checkerboard marker, metres: `marker_size_m`, but at most 40 %
/// of the platform's shorter side.
pub fn marker_side(cfg: &RendererConfig, width: f32, length: f32) -> f32 {
    cfg.marker_size_m.min(0.4 * width.min(length))
}

#[cfg(test)]
mod tests {
    use super::*;
    use envsim::scene::{SceneConfig, validation_scene};

    #[test]
    fn ray_hits_a_box_from_above() {
        let b = SceneBox {
            center: Vec3::new(1.0, 0.0, 0.1),
            half: Vec3::new(0.2, 0.3, 0.1),
            yaw: 0.7,
            kind: BoxKind::Platform,
            id: 3,
        };
        let s = b
            .ray_hit(Vec3::new(1.0, 0.0, 2.0), Vec3::new(0.0, 0.0, -1.0))
            .unwrap();
        assert!((s - 1.8).abs() < 1e-6);
        assert!(
            b.ray_hit(Vec3::new(2.0, 0.0, 2.0), Vec3::new(0.0, 0.0, -1.0))
                .is_none()
        );
        // Pointing away.
        assert!(
            b.ray_hit(Vec3::new(1.0, 0.0, 2.0), Vec3::new(0.0, 0.0, 1.0))
                .is_none()
        );
    }

    #[test]
    fn boxes_cover_the_scene() {
        let cfg = RendererConfig::default();
        let scene = validation_scene(&SceneConfig::default());
        let boxes = scene_boxes(&scene, &cfg);
        assert_eq!(boxes.len(), 1 + cfg.wall_segments as usize + 9);
        assert_eq!(boxes[0].kind, BoxKind::Floor);
        // The wall ring is closed: a horizontal ray from the centre hits it in every direction.
        for k in 0..360 {
            let a = (k as f32).to_radians();
            let o = Vec3::new(0.0, 0.0, 1.0);
            let d = Vec3::new(a.cos(), a.sin(), 0.0);
            let hit = boxes
                .iter()
                .filter(|b| b.kind == BoxKind::Wall)
                .filter_map(|b| b.ray_hit(o, d));
            let s = hit.fold(f32::INFINITY, f32::min);
            assert!(
                (s - scene.arena.wall_radius).abs() < 0.02,
                "direction {k}: {s}"
            );
        }
    }
}
