//! The camera rig, defined once for envsim's analytic geometry and the renderer.
//!
//! Two downward cameras sit left and right of the body origin. Camera frame: x right (image u
//! grows), y down (image v grows), z along the optical axis. Both cameras look straight down
//! with `x_cam = +x_body` (forward), `y_cam = -y_body` (towards the UAV's right) and
//! `z_cam = -z_body`, so the top of an image is the UAV's left side and its right edge is the
//! UAV's nose. Pixel `(u, v)` covers `[u, u+1) x [v, v+1)`; its centre is `(u + 0.5, v + 0.5)`.
//! Depth is planar (along `z_cam`), in metres.
//!
//! **Combined view** (the paper, appendix A, Perception Module Implementation; **[ours]** for
//! the exact fusion): the two views fused through `N_c` intermediate cameras into
//! `W x (H + N_c)` (210 x 140 by default). Rows `0..H/2` are the left camera's rows `0..H/2`;
//! rows `H/2..H/2+N_c` come from `N_c` intermediate cameras spaced evenly on the baseline
//! between the two cameras, each giving the row through its optical centre (`v = H/2`); rows
//! `H/2+N_c..H+N_c` are the right camera's rows `H/2..H`. Continuous row `r` in the middle
//! band belongs to the camera at fraction `t = (r - H/2) / N_c` along the baseline. The
//! combined view is seamless at the height `baseline * f_y / N_c` below the cameras (1.05 m
//! with the defaults).

use crate::math::{UavPose, Vec3, rotate_z};
use crate::obs::LATENT_DIM;
use crate::scene::{Platform, Scene};
use serde::{Deserialize, Serialize};

/// Camera rig settings (config section `[env.camera]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraRigConfig {
    /// Image width and height of each camera, pixels (paper: 210 x 120).
    pub width: u32,
    pub height: u32,
    /// Horizontal field of view, degrees; pixels are square (`f_x = f_y`).
    pub hfov_deg: f32,
    /// Distance between the two cameras along the body y axis, metres.
    pub baseline_m: f32,
    /// Forward offset of both cameras from the body origin, metres.
    pub mount_x_m: f32,
    /// Vertical offset of both cameras from the body origin, metres (negative: below).
    pub mount_z_m: f32,
    /// Intermediate cameras of the combined view, N_c (paper: 20).
    pub intermediate_cameras: u32,
    /// Size of the CM-SVAE target images, the downsampled combined view (paper: 96 x 64).
    pub target_width: u32,
    pub target_height: u32,
    /// Near and far clip distances, metres.
    pub near_m: f32,
    pub far_m: f32,
}

impl Default for CameraRigConfig {
    fn default() -> Self {
        Self {
            width: 210,
            height: 120,
            hfov_deg: 90.0,
            baseline_m: 0.2,
            mount_x_m: 0.0,
            mount_z_m: -0.05,
            intermediate_cameras: 20,
            target_width: 96,
            target_height: 64,
            near_m: 0.02,
            far_m: 30.0,
        }
    }
}

impl CameraRigConfig {
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if self.width < 8 || self.width > 4096 {
            return Err(("width", format!("must be in 8..=4096, got {}", self.width)));
        }
        if self.height < 8 || self.height > 4096 || !self.height.is_multiple_of(2) {
            return Err((
                "height",
                format!("must be even and in 8..=4096, got {}", self.height),
            ));
        }
        if !(self.hfov_deg > 10.0 && self.hfov_deg < 170.0) {
            return Err((
                "hfov_deg",
                format!("must be in (10, 170), got {}", self.hfov_deg),
            ));
        }
        if !(self.baseline_m >= 0.0 && self.baseline_m < 2.0) {
            return Err((
                "baseline_m",
                format!("must be in [0, 2), got {}", self.baseline_m),
            ));
        }
        if self.intermediate_cameras > 256 {
            return Err(("intermediate_cameras", "must be <= 256".into()));
        }
        if self.target_width == 0 || self.target_height == 0 {
            return Err(("target_width", "target size must be positive".into()));
        }
        if !(self.near_m > 0.0 && self.far_m > self.near_m) {
            return Err(("near_m", "need 0 < near_m < far_m".into()));
        }
        Ok(())
    }
}

/// Pinhole intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

/// Which camera of the rig.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CameraSide {
    Left,
    Right,
}

/// The derived rig: intrinsics plus the two camera origins in the body frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraRig {
    pub intrinsics: Intrinsics,
    /// Optical centre of the left camera, body frame.
    pub left: Vec3,
    /// Optical centre of the right camera, body frame.
    pub right: Vec3,
    /// Intermediate cameras N_c of the combined view.
    pub intermediate: u32,
    pub target_width: u32,
    pub target_height: u32,
    pub near: f32,
    pub far: f32,
}

/// Camera frame direction to body frame (the mapping is its own inverse).
#[inline]
pub fn cam_to_body_dir(d: Vec3) -> Vec3 {
    Vec3::new(d.x, -d.y, -d.z)
}

/// Body frame direction to camera frame.
#[inline]
pub fn body_to_cam_dir(d: Vec3) -> Vec3 {
    cam_to_body_dir(d)
}

impl CameraRig {
    pub fn new(cfg: &CameraRigConfig) -> Self {
        let fx = 0.5 * cfg.width as f32 / (0.5 * cfg.hfov_deg.to_radians()).tan();
        let half_b = 0.5 * cfg.baseline_m;
        Self {
            intrinsics: Intrinsics {
                width: cfg.width,
                height: cfg.height,
                fx,
                fy: fx,
                cx: 0.5 * cfg.width as f32,
                cy: 0.5 * cfg.height as f32,
            },
            left: Vec3::new(cfg.mount_x_m, half_b, cfg.mount_z_m),
            right: Vec3::new(cfg.mount_x_m, -half_b, cfg.mount_z_m),
            intermediate: cfg.intermediate_cameras,
            target_width: cfg.target_width,
            target_height: cfg.target_height,
            near: cfg.near_m,
            far: cfg.far_m,
        }
    }

    /// Optical centre of a camera in the body frame.
    pub fn origin(&self, side: CameraSide) -> Vec3 {
        match side {
            CameraSide::Left => self.left,
            CameraSide::Right => self.right,
        }
    }

    /// Width and height of the combined view, `W x (H + N_c)`.
    pub fn combined_size(&self) -> (u32, u32) {
        (
            self.intrinsics.width,
            self.intrinsics.height + self.intermediate,
        )
    }

    /// Body-frame origin of the camera at fraction `t` in [0, 1] along the baseline (0 = left).
    pub fn baseline_origin(&self, t: f32) -> Vec3 {
        self.left.lerp(self.right, t)
    }

    /// Origin of intermediate camera `k` in `0..N_c`, at `t = (k + 0.5) / N_c`.
    pub fn intermediate_origin(&self, k: u32) -> Vec3 {
        self.baseline_origin((k as f32 + 0.5) / self.intermediate.max(1) as f32)
    }

    /// Ray through continuous pixel coordinates `(u, v)` of one camera, body frame. The direction
    /// has unit depth (`z_cam = 1`), so `origin + depth * dir` is the point at planar depth `depth`.
    pub fn pixel_ray(&self, side: CameraSide, u: f32, v: f32) -> (Vec3, Vec3) {
        let k = &self.intrinsics;
        let d_cam = Vec3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
        (self.origin(side), cam_to_body_dir(d_cam))
    }

    /// Projects a body-frame point into a camera with its optical centre at `origin`:
    /// `(u, v, depth)`, or `None` if it lies behind the near plane. `u, v` may fall outside
    /// the image.
    pub fn project_from(&self, origin: Vec3, p_body: Vec3) -> Option<(f32, f32, f32)> {
        let c = body_to_cam_dir(p_body - origin);
        if c.z < self.near {
            return None;
        }
        let k = &self.intrinsics;
        Some((k.cx + k.fx * c.x / c.z, k.cy + k.fy * c.y / c.z, c.z))
    }

    /// The camera behind continuous row `r` of the combined view: its body-frame optical
    /// centre and the row `v` of that camera the combined row shows (the one place that maps
    /// combined rows to cameras; see the module docs).
    pub fn combined_row_source(&self, r: f32) -> (Vec3, f32) {
        let (half, n) = (self.intrinsics.cy, self.intermediate as f32);
        if r < half {
            (self.left, r)
        } else if r < half + n {
            (self.baseline_origin((r - half) / n), half)
        } else {
            (self.right, r - n)
        }
    }

    /// Ray through continuous coordinates `(u, r)` of the combined view, body frame, unit depth.
    pub fn combined_ray(&self, u: f32, r: f32) -> (Vec3, Vec3) {
        let k = &self.intrinsics;
        let (origin, v) = self.combined_row_source(r);
        let d_cam = Vec3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
        (origin, cam_to_body_dir(d_cam))
    }

    /// Projects a body-frame point into the combined view: `(u, r)` continuous coordinates, or
    /// `None` when the point is behind the cameras. The point is inside the image when
    /// `0 <= u < W` and `0 <= r < H + N_c`.
    pub fn project_combined(&self, p_body: Vec3) -> Option<(f32, f32)> {
        let k = &self.intrinsics;
        let n = self.intermediate as f32;
        let (ul, vl, _) = self.project_from(self.left, p_body)?;
        if vl < k.cy {
            return Some((ul, vl));
        }
        let (ur, vr, _) = self.project_from(self.right, p_body)?;
        if vr >= k.cy {
            return Some((ur, vr + n));
        }
        // Between the two optical-centre planes: the intermediate band.
        let span = self.left.y - self.right.y;
        let t = ((self.left.y - p_body.y) / span).clamp(0.0, 1.0);
        let (u, _, _) = self.project_from(self.baseline_origin(t), p_body)?;
        Some((u, k.cy + n * t))
    }

    /// Whether all four top corners of `platform` fall inside the combined view of a UAV at
    /// `pose` (occlusion by other platforms is not modelled).
    pub fn corners_visible(&self, pose: &UavPose, platform: &Platform) -> bool {
        let (w, h) = self.combined_size();
        platform
            .top_corners()
            .iter()
            .all(|&c| match self.project_combined(pose.to_body(c)) {
                Some((u, r)) => (0.0..w as f32).contains(&u) && (0.0..h as f32).contains(&r),
                None => false,
            })
    }

    /// Analytic platform-pixel fraction `P / (W H)` of the combined view: the share of pixel
    /// centres whose ray hits the platform's top face. Exact for the top face of a level UAV;
    /// side faces and occlusion by other platforms are ignored.
    pub fn platform_pixel_fraction(&self, pose: &UavPose, platform: &Platform) -> f32 {
        let (w, h) = self.combined_size();
        let k = &self.intrinsics;
        let (hw, hl) = (0.5 * platform.width, 0.5 * platform.length);
        let rel_yaw = pose.yaw - platform.yaw;
        let mut pixels = 0u32;
        for row in 0..h {
            let r = row as f32 + 0.5;
            let (origin_body, v) = self.combined_row_source(r);
            let dv = (v - k.cy) / k.fy;
            let origin = pose.to_env(origin_body);
            let depth = origin.z - platform.height;
            if depth < self.near || depth > self.far {
                continue;
            }
            // Points of this row on the top plane: base + a * step_dir, with a = (u - cx) / fx.
            // Body direction of the ray is (a, -dv, -1); scaled by depth it reaches the plane.
            let base_env = origin + pose.dir_to_env(Vec3::new(0.0, -dv * depth, -depth));
            let rel = base_env - platform.top_center();
            let q0 = rotate_z(Vec3::new(rel.x, rel.y, 0.0), -platform.yaw);
            let e = rotate_z(Vec3::new(depth, 0.0, 0.0), rel_yaw);
            let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
            for (q, d, half) in [(q0.x, e.x, hw), (q0.y, e.y, hl)] {
                if d.abs() < 1e-9 {
                    if q.abs() > half {
                        lo = f32::INFINITY;
                    }
                } else {
                    let (a0, a1) = ((-half - q) / d, (half - q) / d);
                    lo = lo.max(a0.min(a1));
                    hi = hi.min(a0.max(a1));
                }
            }
            if lo > hi {
                continue;
            }
            // Pixel centres u_j = j + 0.5 with a_j = (u_j - cx) / fx in [lo, hi].
            let j_lo = (lo * k.fx + k.cx - 0.5).ceil().max(0.0);
            let j_hi = (hi * k.fx + k.cx - 0.5).floor().min(w as f32 - 1.0);
            if j_hi >= j_lo {
                pixels += (j_hi - j_lo) as u32 + 1;
            }
        }
        pixels as f32 / (w * h) as f32
    }

    /// What perfect perception of the combined view would report, in a latent's width: the
    /// platforms whose top face shows in the view, nearest first (horizontally), up to
    /// [`TRUE_VIEW_PLATFORMS`], each as [`TRUE_VIEW_SLOT`] values: 1 (present), the top centre
    /// in the body frame (m), the sine and cosine of the platform's yaw relative to the UAV's
    /// (the full yaw: the marker breaks the box's symmetry), width and length (m). Empty slots
    /// are zeros. A diagnostic stand-in for the encoder's latent (`perception.privileged`):
    /// it tells how well a policy could do if the perception were perfect.
    pub fn true_view(&self, scene: &Scene, pose: &UavPose) -> [f32; LATENT_DIM] {
        let mut seen: Vec<(Vec3, &Platform)> = scene
            .platforms
            .iter()
            .filter(|p| self.platform_pixel_fraction(pose, p) > 0.0)
            .map(|p| (pose.to_body(p.top_center()), p))
            .collect();
        seen.sort_by(|a, b| (a.0.x.hypot(a.0.y)).total_cmp(&b.0.x.hypot(b.0.y)));
        let mut out = [0.0; LATENT_DIM];
        for (slot, (b, p)) in out.chunks_exact_mut(TRUE_VIEW_SLOT).zip(&seen) {
            let (s, c) = (p.yaw - pose.yaw).sin_cos();
            slot.copy_from_slice(&[1.0, b.x, b.y, b.z, s, c, p.width, p.length]);
        }
        out
    }
}

/// Platforms and values per platform of [`CameraRig::true_view`].
pub const TRUE_VIEW_PLATFORMS: usize = 3;
pub const TRUE_VIEW_SLOT: usize = 8;
const _: () = assert!(TRUE_VIEW_PLATFORMS * TRUE_VIEW_SLOT == LATENT_DIM);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Vec2;

    fn rig() -> CameraRig {
        CameraRig::new(&CameraRigConfig::default())
    }

    #[test]
    fn the_true_view_lists_the_platforms_in_view_nearest_first() {
        let rig = rig();
        let p = |x: f32, y: f32, yaw: f32| Platform {
            center: Vec2::new(x, y),
            yaw,
            width: 0.5,
            length: 0.4,
            height: 0.3,
        };
        let scene = Scene {
            arena: crate::scene::SceneConfig::default().arena(),
            platforms: vec![p(0.6, 0.0, 0.5), p(0.1, 0.05, -1.0), p(5.0, 5.0, 0.0)],
        };
        let pose = UavPose {
            position: Vec3::new(0.0, 0.0, 1.5),
            yaw: 0.25,
        };
        let v = rig.true_view(&scene, &pose);
        // The near platform first, the farther one second, the one out of view absent.
        let b = pose.to_body(scene.platforms[1].top_center());
        let (s, c) = (-1.0f32 - 0.25).sin_cos();
        assert_eq!(&v[..8], &[1.0, b.x, b.y, b.z, s, c, 0.5, 0.4]);
        assert_eq!(v[8], 1.0);
        assert!((v[9] - pose.to_body(scene.platforms[0].top_center()).x).abs() < 1e-6);
        assert!(v[16..].iter().all(|&x| x == 0.0));
        // Nothing in view: all zeros.
        let away = UavPose {
            position: Vec3::new(-3.0, -3.0, 1.5),
            yaw: 0.0,
        };
        assert!(rig.true_view(&scene, &away).iter().all(|&x| x == 0.0));
    }

    /// Counts pixel centres whose combined-view ray hits the top face, by brute force.
    fn brute_force_fraction(rig: &CameraRig, pose: &UavPose, p: &Platform) -> f32 {
        let (w, h) = rig.combined_size();
        let mut count = 0;
        for r in 0..h {
            for u in 0..w {
                let (o, d) = rig.combined_ray(u as f32 + 0.5, r as f32 + 0.5);
                let (o, d) = (pose.to_env(o), pose.dir_to_env(d));
                let s = (o.z - p.height) / -d.z;
                let hit = o + s * d;
                if s > 0.0 && p.contains_xy(Vec2::new(hit.x, hit.y), 0.0) {
                    count += 1;
                }
            }
        }
        count as f32 / (w * h) as f32
    }

    #[test]
    fn default_intrinsics() {
        let r = rig();
        assert!((r.intrinsics.fx - 105.0).abs() < 1e-3);
        assert_eq!(r.combined_size(), (210, 140));
        // Seamless height: baseline * fy / N_c.
        assert!((0.2 * r.intrinsics.fy / 20.0 - 1.05).abs() < 1e-3);
    }

    #[test]
    fn projection_inverts_rays() {
        let r = rig();
        for &(u, row) in &[
            (10.5, 5.5),
            (105.0, 60.0),
            (200.0, 70.3),
            (3.0, 79.9),
            (150.0, 139.0),
        ] {
            let (o, d) = r.combined_ray(u, row);
            let p = o + 1.3 * d;
            let (pu, pr) = r.project_combined(p).unwrap();
            assert!(
                (pu - u).abs() < 1e-3 && (pr - row).abs() < 1e-3,
                "{u},{row} -> {pu},{pr}"
            );
        }
    }

    #[test]
    fn pixel_fraction_matches_brute_force() {
        let r = rig();
        let p = Platform {
            center: Vec2::new(0.3, -0.2),
            yaw: 0.4,
            width: 0.5,
            length: 0.7,
            height: 0.12,
        };
        for (x, y, z, yaw) in [
            (0.0, 0.0, 1.2, 0.0),
            (0.4, -0.5, 0.8, 1.0),
            (-0.3, 0.2, 2.0, -2.5),
        ] {
            let pose = UavPose {
                position: Vec3::new(x, y, z),
                yaw,
            };
            let a = r.platform_pixel_fraction(&pose, &p);
            let b = brute_force_fraction(&r, &pose, &p);
            assert!((a - b).abs() < 2e-4, "analytic {a} vs brute {b}");
            assert!(a > 0.0);
        }
    }

    #[test]
    fn corners_visible_overhead_not_far_away() {
        let r = rig();
        let p = Platform {
            center: Vec2::new(0.0, 0.0),
            yaw: 0.0,
            width: 0.5,
            length: 0.5,
            height: 0.12,
        };
        assert!(r.corners_visible(
            &UavPose {
                position: Vec3::new(0.0, 0.0, 1.2),
                yaw: 0.3
            },
            &p
        ));
        assert!(!r.corners_visible(
            &UavPose {
                position: Vec3::new(1.5, 0.0, 1.2),
                yaw: 0.0
            },
            &p
        ));
        // Too low: the platform overflows the view.
        assert!(!r.corners_visible(
            &UavPose {
                position: Vec3::new(0.0, 0.0, 0.3),
                yaw: 0.0
            },
            &p
        ));
    }
}
