//! Scenes: the arena and its platforms, in env-local coordinates (see [`crate::math`]).
//!
//! A platform is a box standing on the floor. Its local +x axis is its *orientation*; the
//! checkerboard marker sits at its top-left corner, i.e. the forward-left corner (+x, +y)
//! when the platform is seen from above with its +x axis pointing up the image.

use crate::math::{Vec2, Vec3, rotate_z, wrap_angle};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// One platform: a yawed box on the floor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Platform {
    /// Centre of the footprint on the floor, env frame, metres.
    pub center: Vec2,
    /// Orientation of the platform's +x axis, radians, wrapped to [-pi, pi).
    pub yaw: f32,
    /// Extent along the platform's local x axis, metres.
    pub width: f32,
    /// Extent along the platform's local y axis, metres.
    pub length: f32,
    /// Height of the top face above the floor, metres.
    pub height: f32,
}

impl Platform {
    /// Radius of the circle circumscribing the footprint.
    pub fn footprint_radius(&self) -> f32 {
        0.5 * (self.width * self.width + self.length * self.length).sqrt()
    }

    /// Centre of the top face.
    pub fn top_center(&self) -> Vec3 {
        Vec3::new(self.center.x, self.center.y, self.height)
    }

    /// The four corners of the top face in env frame, in the order
    /// top-left (marker corner, +x +y), top-right (+x -y), bottom-right (-x -y), bottom-left (-x +y).
    pub fn top_corners(&self) -> [Vec3; 4] {
        let (hw, hl) = (0.5 * self.width, 0.5 * self.length);
        [(hw, hl), (hw, -hl), (-hw, -hl), (-hw, hl)]
            .map(|(x, y)| self.top_center() + rotate_z(Vec3::new(x, y, 0.0), self.yaw))
    }

    /// Whether an env-frame horizontal point lies within the footprint (inclusive), with `margin`
    /// metres shrinking (positive) or growing (negative) the footprint.
    pub fn contains_xy(&self, p: Vec2, margin: f32) -> bool {
        let local = rotate_z(
            Vec3::new(p.x - self.center.x, p.y - self.center.y, 0.0),
            -self.yaw,
        );
        local.x.abs() <= 0.5 * self.width - margin && local.y.abs() <= 0.5 * self.length - margin
    }

    /// Gap between the circumscribed footprint circles of two platforms (negative if they overlap).
    pub fn gap_to(&self, other: &Platform) -> f32 {
        (self.center - other.center).length() - self.footprint_radius() - other.footprint_radius()
    }
}

/// The arena: a circular safety zone on an infinite floor, with a wall ring at its edge.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Arena {
    /// Radius of the wall ring (the paper's 7.2 m diameter truss), metres.
    pub wall_radius: f32,
    /// Radius of the safe-to-fly zone the safety system enforces, metres.
    pub safe_radius: f32,
    /// Highest altitude the safety system allows, metres.
    pub ceiling: f32,
}

/// A scene: arena plus platforms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub arena: Arena,
    pub platforms: Vec<Platform>,
}

impl Scene {
    /// The platform whose footprint holds the env-frame horizontal point `p`, if any.
    pub fn platform_under(&self, p: Vec2) -> Option<usize> {
        self.platforms.iter().position(|pl| pl.contains_xy(p, 0.0))
    }

    /// The platform whose footprint centre is nearest to `p` (none in an empty scene).
    pub fn nearest_platform(&self, p: Vec2) -> Option<usize> {
        self.platforms
            .iter()
            .enumerate()
            .min_by(|(_, a), (_, b)| (a.center - p).length().total_cmp(&(b.center - p).length()))
            .map(|(i, _)| i)
    }
}

/// How training scenes are generated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneConfig {
    /// Radius of the wall ring, metres (paper: 7.2 m diameter circle).
    pub wall_radius_m: f32,
    /// Safe-to-fly radius enforced by the safety system, metres (paper: 6 m zone).
    pub safe_radius_m: f32,
    /// Highest altitude the safety system allows, metres.
    pub ceiling_m: f32,
    /// Platform centres are drawn uniformly inside this radius, metres.
    pub placement_radius_m: f32,
    /// Number of platforms N_p, drawn uniformly in [min, max].
    pub platforms_min: u32,
    pub platforms_max: u32,
    /// Ranges of platform width, length and height, metres.
    pub width_range_m: [f32; 2],
    pub length_range_m: [f32; 2],
    pub height_range_m: [f32; 2],
    /// Minimum gap between the circumscribed footprint circles of two platforms, metres.
    pub min_gap_m: f32,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            wall_radius_m: 3.6,
            safe_radius_m: 3.0,
            ceiling_m: 3.0,
            placement_radius_m: 2.6,
            platforms_min: 4,
            platforms_max: 9,
            width_range_m: [0.4, 0.9],
            length_range_m: [0.4, 0.9],
            height_range_m: [0.05, 0.4],
            min_gap_m: 0.4,
        }
    }
}

impl SceneConfig {
    pub fn arena(&self) -> Arena {
        Arena {
            wall_radius: self.wall_radius_m,
            safe_radius: self.safe_radius_m,
            ceiling: self.ceiling_m,
        }
    }

    /// Checks ranges; returns the offending field and why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let range = |name: &'static str, r: [f32; 2], lo: f32| {
            if !(r[0].is_finite() && r[1].is_finite() && lo <= r[0] && r[0] <= r[1]) {
                Err((
                    name,
                    format!("must be [min, max] with {lo} <= min <= max, got {r:?}"),
                ))
            } else {
                Ok(())
            }
        };
        range("width_range_m", self.width_range_m, 0.05)?;
        range("length_range_m", self.length_range_m, 0.05)?;
        range("height_range_m", self.height_range_m, 0.01)?;
        if self.platforms_min < 1
            || self.platforms_min > self.platforms_max
            || self.platforms_max > 64
        {
            return Err((
                "platforms_min",
                "need 1 <= platforms_min <= platforms_max <= 64".into(),
            ));
        }
        if !(self.safe_radius_m > 0.5 && self.safe_radius_m <= self.wall_radius_m) {
            return Err(("safe_radius_m", "must be in (0.5, wall_radius_m]".into()));
        }
        if !(self.placement_radius_m > 0.0 && self.placement_radius_m <= self.safe_radius_m) {
            return Err(("placement_radius_m", "must be in (0, safe_radius_m]".into()));
        }
        if !(self.min_gap_m >= 0.0) {
            return Err(("min_gap_m", "must be >= 0".into()));
        }
        if !(self.ceiling_m > 1.0) {
            return Err(("ceiling_m", "must be > 1 m".into()));
        }
        Ok(())
    }

    /// Draws a random scene. Platforms are placed by rejection sampling so that every pair keeps
    /// `min_gap_m`; if the arena is too crowded for the drawn count, fewer are placed (at least
    /// one is always placed).
    pub fn generate(&self, rng: &mut impl Rng) -> Scene {
        let count = rng.random_range(self.platforms_min..=self.platforms_max) as usize;
        let mut platforms: Vec<Platform> = Vec::with_capacity(count);
        let mut attempts = 0;
        while platforms.len() < count && attempts < 200 * count {
            attempts += 1;
            let r = self.placement_radius_m * rng.random::<f32>().sqrt();
            let phi = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
            let p = Platform {
                center: Vec2::new(r * phi.cos(), r * phi.sin()),
                yaw: wrap_angle(rng.random_range(-std::f32::consts::PI..std::f32::consts::PI)),
                width: rng.random_range(self.width_range_m[0]..=self.width_range_m[1]),
                length: rng.random_range(self.length_range_m[0]..=self.length_range_m[1]),
                height: rng.random_range(self.height_range_m[0]..=self.height_range_m[1]),
            };
            let fits_arena = p.center.length() + p.footprint_radius() <= self.safe_radius_m;
            if fits_arena && platforms.iter().all(|q| p.gap_to(q) >= self.min_gap_m) {
                platforms.push(p);
            }
        }
        if platforms.is_empty() {
            // Only reachable with extreme configs: fall back to one small platform at the centre.
            platforms.push(Platform {
                center: Vec2::ZERO,
                yaw: 0.0,
                width: self.width_range_m[0],
                length: self.length_range_m[0],
                height: self.height_range_m[0],
            });
        }
        Scene {
            arena: self.arena(),
            platforms,
        }
    }
}

/// The fixed validation arena of the paper's user study: nine 0.5 x 0.5 x 0.12 m platforms
/// inside the 7.2 m circle, on a 3 x 3 grid 1.6 m apart with fixed orientations. Platform
/// `i` (0-based) is the study's platform `i + 1`, numbered row by row from the far side.
pub fn validation_scene(cfg: &SceneConfig) -> Scene {
    const YAWS_DEG: [f32; 9] = [0.0, 35.0, -60.0, 90.0, 150.0, -120.0, 20.0, -15.0, 75.0];
    let mut platforms = Vec::with_capacity(9);
    for (i, yaw_deg) in YAWS_DEG.iter().enumerate() {
        let (row, col) = ((i / 3) as f32, (i % 3) as f32);
        platforms.push(Platform {
            center: Vec2::new((col - 1.0) * 1.6, (1.0 - row) * 1.6),
            yaw: wrap_angle(yaw_deg.to_radians()),
            width: 0.5,
            length: 0.5,
            height: 0.12,
        });
    }
    Scene {
        arena: cfg.arena(),
        platforms,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn validation_scene_matches_the_paper() {
        let s = validation_scene(&SceneConfig::default());
        assert_eq!(s.platforms.len(), 9);
        for p in &s.platforms {
            assert_eq!((p.width, p.length, p.height), (0.5, 0.5, 0.12));
            assert!(p.center.length() + p.footprint_radius() < 3.6);
        }
        for (i, a) in s.platforms.iter().enumerate() {
            for b in &s.platforms[i + 1..] {
                assert!(a.gap_to(b) >= SceneConfig::default().min_gap_m);
            }
        }
    }

    #[test]
    fn corners_are_ordered_and_marker_is_forward_left() {
        let p = Platform {
            center: Vec2::new(1.0, 2.0),
            yaw: std::f32::consts::FRAC_PI_2,
            width: 0.6,
            length: 0.4,
            height: 0.1,
        };
        let c = p.top_corners();
        // yaw 90 deg: local +x is env +y, local +y is env -x.
        assert!((c[0] - Vec3::new(1.0 - 0.2, 2.3, 0.1)).length() < 1e-5);
        assert!(p.contains_xy(Vec2::new(1.0, 2.29), 0.0));
        assert!(!p.contains_xy(Vec2::new(1.21, 2.0), 0.0));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]
        #[test]
        fn generated_platforms_keep_min_gap(seed in any::<u64>(), gap in 0.0f32..0.8) {
            let cfg = SceneConfig { min_gap_m: gap, ..SceneConfig::default() };
            let scene = cfg.generate(&mut ChaCha8Rng::seed_from_u64(seed));
            prop_assert!(!scene.platforms.is_empty());
            for (i, a) in scene.platforms.iter().enumerate() {
                prop_assert!((-std::f32::consts::PI..std::f32::consts::PI).contains(&a.yaw));
                for b in &scene.platforms[i + 1..] {
                    prop_assert!(a.gap_to(b) >= gap, "gap {} < {}", a.gap_to(b), gap);
                }
            }
        }
    }
}
