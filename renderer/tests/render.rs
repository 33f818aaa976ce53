//! Renderer tests on whatever adapter the machine has (lavapipe in CI): geometry against
//! analytic ray casting and envsim's analytic camera model, golden images, modes and seeding.
//!
//! Tolerances (why): rasterisation samples each pixel at its centre, exactly where envsim's
//! rays go, so disagreements are confined to pixels whose centre lies within float rounding
//! of an edge. Depth agrees to 1 mm + 1e-4 z (f32 interpolation), ids on all but 0.2 % of
//! pixels.

use envsim::camera::{CameraRig, CameraRigConfig, CameraSide};
use envsim::math::{UavPose, Vec2, Vec3};
use envsim::scene::{Platform, Scene, SceneConfig, validation_scene};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use renderer::geometry::{ID_NONE, SceneBox, platform_id, scene_boxes};
use renderer::image_io::{depth_to_mm, gray_to_u8, read_png, seg_to_u8, write_png8, write_png16};
use renderer::{EnvView, Fidelity, ImageBatch, Renderer, RendererConfig};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, OnceLock};

/// One renderer for the whole test binary (device creation and shader compilation are slow on
/// a software rasteriser); tests take turns.
fn renderer() -> MutexGuard<'static, Renderer> {
    static R: OnceLock<Mutex<Renderer>> = OnceLock::new();
    R.get_or_init(|| {
        let rig = CameraRig::new(&CameraRigConfig::default());
        let r = Renderer::new(&RendererConfig::default(), &rig)
            .expect("a wgpu adapter (run scripts/setup)");
        eprintln!("adapter: {:?}", r.adapter());
        Mutex::new(r)
    })
    .lock()
    .unwrap_or_else(|e| e.into_inner())
}

fn random_pose(rng: &mut impl Rng, radius: f32, z: std::ops::Range<f32>) -> UavPose {
    let r = radius * rng.random::<f32>().sqrt();
    let phi = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    UavPose {
        position: Vec3::new(r * phi.cos(), r * phi.sin(), rng.random_range(z)),
        yaw: rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
    }
}

/// Nearest hit of an env-frame ray among the boxes: (planar depth, id).
fn cast(boxes: &[SceneBox], o: Vec3, d: Vec3) -> Option<(f32, u8)> {
    boxes
        .iter()
        .filter_map(|b| b.ray_hit(o, d).map(|s| (s, b.id)))
        .min_by(|a, b| a.0.total_cmp(&b.0))
}

struct Agreement {
    pixels: usize,
    id_mismatch: usize,
    depth_bad: usize,
    max_depth_err: f32,
}

/// Compares one rendered image against ray casting through `ray(u, v)` (body frame, unit depth).
fn compare_with_rays(
    img: &ImageBatch,
    i: usize,
    boxes: &[SceneBox],
    pose: &UavPose,
    far: f32,
    ray: impl Fn(f32, f32) -> (Vec3, Vec3),
) -> Agreement {
    let (w, h) = (img.width, img.height);
    let (depth, ids) = (img.channel(i, ImageBatch::DEPTH), img.image_ids(i));
    let mut a = Agreement {
        pixels: w * h,
        id_mismatch: 0,
        depth_bad: 0,
        max_depth_err: 0.0,
    };
    for v in 0..h {
        for u in 0..w {
            let (o, d) = ray(u as f32 + 0.5, v as f32 + 0.5);
            let (o, d) = (pose.to_env(o), pose.dir_to_env(d));
            let (want_d, want_id) = cast(boxes, o, d)
                .filter(|h| h.0 <= far)
                .unwrap_or((far, ID_NONE));
            let k = v * w + u;
            if ids[k] != want_id {
                a.id_mismatch += 1;
                continue;
            }
            let err = (depth[k] - want_d).abs();
            a.max_depth_err = a.max_depth_err.max(err);
            if err > 1e-3 + 1e-4 * want_d {
                a.depth_bad += 1;
            }
        }
    }
    a
}

fn random_envs(seed: u64, n: usize) -> (Vec<Scene>, Vec<UavPose>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cfg = SceneConfig::default();
    let scenes: Vec<Scene> = (0..n).map(|_| cfg.generate(&mut rng)).collect();
    let poses = (0..n)
        .map(|_| random_pose(&mut rng, 2.8, 0.5..2.8))
        .collect();
    (scenes, poses)
}

fn env_views<'a>(scenes: &'a [Scene], poses: &[UavPose]) -> Vec<EnvView<'a>> {
    scenes
        .iter()
        .zip(poses)
        .enumerate()
        .map(|(i, (s, p))| EnvView {
            scene: s,
            pose: *p,
            appearance_seed: i as u64,
        })
        .collect()
}

#[test]
fn camera_depth_and_ids_match_ray_casting() {
    let (scenes, poses) = random_envs(11, 12);
    let mut r = renderer();
    let rig = *r.rig();
    let img = r
        .render_cameras(&env_views(&scenes, &poses), Fidelity::Low)
        .unwrap();
    assert_eq!((img.images, img.height, img.width), (24, 120, 210));
    let (mut total, mut mismatch, mut bad, mut max_err) = (0, 0, 0, 0.0f32);
    for (e, (scene, pose)) in scenes.iter().zip(&poses).enumerate() {
        let boxes = scene_boxes(scene, r.config());
        for (s, side) in [CameraSide::Left, CameraSide::Right]
            .into_iter()
            .enumerate()
        {
            let a = compare_with_rays(&img, 2 * e + s, &boxes, pose, rig.far, |u, v| {
                rig.pixel_ray(side, u, v)
            });
            total += a.pixels;
            mismatch += a.id_mismatch;
            bad += a.depth_bad;
            max_err = max_err.max(a.max_depth_err);
        }
    }
    eprintln!(
        "cameras: {total} px, id mismatches {mismatch}, depth outside tolerance {bad}, max depth err {max_err} m"
    );
    assert!(
        (mismatch as f64) < 0.002 * total as f64,
        "{mismatch} of {total} ids differ"
    );
    assert_eq!(
        bad, 0,
        "depth outside 1 mm + 1e-4 z on {bad} pixels (max error {max_err} m)"
    );
}

#[test]
fn combined_view_matches_combined_rays() {
    let (scenes, poses) = random_envs(12, 8);
    let mut r = renderer();
    let rig = *r.rig();
    let img = r
        .render_combined(&env_views(&scenes, &poses), Fidelity::Low)
        .unwrap();
    assert_eq!((img.images, img.height, img.width), (8, 140, 210));
    let (mut total, mut mismatch, mut bad, mut max_err) = (0, 0, 0, 0.0f32);
    for (e, (scene, pose)) in scenes.iter().zip(&poses).enumerate() {
        let boxes = scene_boxes(scene, r.config());
        let a = compare_with_rays(&img, e, &boxes, pose, rig.far, |u, v| {
            rig.combined_ray(u, v)
        });
        total += a.pixels;
        mismatch += a.id_mismatch;
        bad += a.depth_bad;
        max_err = max_err.max(a.max_depth_err);
    }
    eprintln!(
        "combined: {total} px, id mismatches {mismatch}, depth outside tolerance {bad}, max depth err {max_err} m"
    );
    assert!(
        (mismatch as f64) < 0.002 * total as f64,
        "{mismatch} of {total} ids differ"
    );
    assert_eq!(bad, 0, "max depth error {max_err} m");
}

/// Poses over random scenes, each aimed loosely at one platform, with the platform's index.
fn poses_over_platforms(seed: u64, n: usize) -> Vec<(Scene, UavPose, usize)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cfg = SceneConfig::default();
    (0..n)
        .map(|_| {
            let scene = cfg.generate(&mut rng);
            let target = rng.random_range(0..scene.platforms.len());
            let p = scene.platforms[target];
            let off = Vec2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let pose = UavPose {
                position: Vec3::new(
                    p.center.x + off.x,
                    p.center.y + off.y,
                    p.height + rng.random_range(0.4..2.5),
                ),
                yaw: rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
            };
            (scene, pose, target)
        })
        .collect()
}

/// Combined-view pixels showing the top face of `platform`: (count, touches the border).
fn top_face_pixels(img: &ImageBatch, i: usize, id: u8) -> (usize, bool) {
    let (w, h) = (img.width, img.height);
    let (ids, seg) = (img.image_ids(i), img.channel(i, ImageBatch::SEG));
    let mut count = 0;
    let mut border = false;
    for y in 0..h {
        for x in 0..w {
            let k = y * w + x;
            if ids[k] == id && seg[k] > 0.5 {
                count += 1;
                border |= x == 0 || y == 0 || x == w - 1 || y == h - 1;
            }
        }
    }
    (count, border)
}

/// Whether some corner of the platform projects within `margin` pixels of the combined view's
/// border (inside or outside), where a pixel-centre rasteriser may legitimately disagree.
fn corner_near_border(rig: &CameraRig, pose: &UavPose, p: &Platform, margin: f32) -> bool {
    let (w, h) = rig.combined_size();
    p.top_corners()
        .iter()
        .any(|&c| match rig.project_combined(pose.to_body(c)) {
            Some((u, r)) => {
                u.abs() < margin
                    || (u - w as f32).abs() < margin
                    || r.abs() < margin
                    || (r - h as f32).abs() < margin
            }
            None => false,
        })
}

/// Whether a taller platform might hide part of `target` (the analytic model ignores occlusion).
fn may_be_occluded(scene: &Scene, target: usize) -> bool {
    let t = scene.platforms[target];
    scene.platforms.iter().enumerate().any(|(i, q)| {
        i != target && q.height > t.height && q.gap_to(&t) < 1.2 * (q.height - t.height) + 0.3
    })
}

#[test]
fn corner_visibility_and_pixel_fraction_agree_with_envsim() {
    let cases = poses_over_platforms(21, 160);
    let mut r = renderer();
    let rig = *r.rig();
    let mut rendered = Vec::new();
    for chunk in cases.chunks(40) {
        let views: Vec<EnvView> = chunk
            .iter()
            .map(|(s, p, _)| EnvView {
                scene: s,
                pose: *p,
                appearance_seed: 0,
            })
            .collect();
        let img = r.render_combined(&views, Fidelity::Low).unwrap();
        for (i, (_, _, target)) in chunk.iter().enumerate() {
            rendered.push(top_face_pixels(&img, i, platform_id(*target)));
        }
    }
    let plane = (rig.combined_size().0 * rig.combined_size().1) as f32;
    let (mut checked, mut visible, mut hidden, mut max_frac_err, mut frac_checked) =
        (0, 0, 0, 0.0f32, 0);
    for ((scene, pose, target), (count, border)) in cases.iter().zip(&rendered) {
        let p = &scene.platforms[*target];
        if may_be_occluded(scene, *target) {
            continue;
        }
        let frac = *count as f32 / plane;
        let analytic_frac = rig.platform_pixel_fraction(pose, p);
        let err = (frac - analytic_frac).abs();
        max_frac_err = max_frac_err.max(err);
        frac_checked += 1;
        assert!(
            err <= 2e-4,
            "pose {pose:?}: rendered fraction {frac} vs analytic {analytic_frac}"
        );
        if corner_near_border(&rig, pose, p, 1.0) {
            continue;
        }
        let analytic = rig.corners_visible(pose, p);
        let from_ids = *count > 0 && !border;
        assert_eq!(
            analytic, from_ids,
            "pose {pose:?} platform {p:?}: analytic {analytic}, rendered {count} px, border {border}"
        );
        checked += 1;
        if analytic {
            visible += 1;
        } else {
            hidden += 1;
        }
    }
    eprintln!(
        "corner visibility: {checked} poses agree ({visible} visible, {hidden} not); pixel fraction: {frac_checked} poses, max |err| {max_frac_err}"
    );
    assert!(
        checked >= 100 && frac_checked >= 100,
        "too few unambiguous poses: {checked}, {frac_checked}"
    );
    assert!(
        visible >= 20 && hidden >= 20,
        "poses must exercise both outcomes: {visible} / {hidden}"
    );
}

#[test]
fn batching_does_not_change_images() {
    // Views are kept apart by clip distances: an env renders the same alone or among others
    // (up to pixels whose centre lies within rounding of an edge, as the atlas size changes).
    let (scenes, poses) = random_envs(31, 10);
    let mut r = renderer();
    let views = env_views(&scenes, &poses);
    let all = r.render_cameras(&views, Fidelity::High).unwrap();
    let one = r.render_cameras(&views[7..8], Fidelity::High).unwrap();
    // Rendering into a reused batch of another shape gives the same images.
    let mut reused = r.render_combined(&views, Fidelity::Low).unwrap();
    r.render_cameras_into(&views[7..8], Fidelity::High, &mut reused)
        .unwrap();
    assert_eq!(reused, one);
    let plane = 120 * 210;
    let (mut id_diff, mut gray_diff, mut depth_diff) = (0, 0, 0);
    for s in 0..2 {
        let (a_ids, b_ids) = (one.image_ids(s), all.image_ids(14 + s));
        let (a_g, b_g) = (
            one.channel(s, ImageBatch::GRAY),
            all.channel(14 + s, ImageBatch::GRAY),
        );
        let (a_d, b_d) = (
            one.channel(s, ImageBatch::DEPTH),
            all.channel(14 + s, ImageBatch::DEPTH),
        );
        for k in 0..plane {
            if a_ids[k] != b_ids[k] {
                id_diff += 1;
                continue;
            }
            gray_diff += usize::from((a_g[k] - b_g[k]).abs() > 1.5 / 255.0);
            depth_diff += usize::from((a_d[k] - b_d[k]).abs() > 1e-4 * a_d[k]);
        }
    }
    eprintln!(
        "batching: {id_diff} ids, {gray_diff} grey, {depth_diff} depth differ of {}",
        2 * plane
    );
    assert!(
        id_diff <= 20 && gray_diff <= 20 && depth_diff == 0,
        "{id_diff} ids, {gray_diff} grey, {depth_diff} depth differ"
    );
}

#[test]
fn modes_share_geometry_and_high_fidelity_is_seeded() {
    let (scenes, poses) = random_envs(41, 4);
    let mut r = renderer();
    let views = env_views(&scenes, &poses);
    let low = r.render_cameras(&views, Fidelity::Low).unwrap();
    let high = r.render_cameras(&views, Fidelity::High).unwrap();
    let again = r.render_cameras(&views, Fidelity::High).unwrap();
    assert_eq!(high, again, "same seeds, same images");
    assert_eq!(low.ids, high.ids);
    for i in 0..low.images {
        assert_eq!(
            low.channel(i, ImageBatch::DEPTH),
            high.channel(i, ImageBatch::DEPTH)
        );
        assert_eq!(
            low.channel(i, ImageBatch::SEG),
            high.channel(i, ImageBatch::SEG)
        );
        assert_ne!(
            low.channel(i, ImageBatch::GRAY),
            high.channel(i, ImageBatch::GRAY)
        );
    }
    let reseeded: Vec<EnvView> = views
        .iter()
        .map(|v| EnvView {
            appearance_seed: v.appearance_seed + 100,
            ..*v
        })
        .collect();
    let other = r.render_cameras(&reseeded, Fidelity::High).unwrap();
    assert_eq!(other.ids, high.ids);
    for i in 0..low.images {
        assert_ne!(
            other.channel(i, ImageBatch::GRAY),
            high.channel(i, ImageBatch::GRAY)
        );
    }
}

#[test]
fn marker_sits_at_the_forward_left_top_corner() {
    let scene = Scene {
        arena: SceneConfig::default().arena(),
        platforms: vec![Platform {
            center: Vec2::new(0.0, 0.0),
            yaw: 0.6,
            width: 0.6,
            length: 0.5,
            height: 0.12,
        }],
    };
    let pose = UavPose {
        position: Vec3::new(0.05, 0.0, 1.2),
        yaw: 0.6,
    };
    let mut r = renderer();
    let rig = *r.rig();
    let img = r
        .render_combined(
            &[EnvView {
                scene: &scene,
                pose,
                appearance_seed: 0,
            }],
            Fidelity::Low,
        )
        .unwrap();
    let gray = img.channel(0, ImageBatch::GRAY);
    let dark = |u: f32, v: f32| gray[v as usize * img.width + u as usize] < 0.1;
    let p = scene.platforms[0];
    let corners = p.top_corners();
    // Dark marker squares lie just inside the marker corner and nowhere near the other three.
    for (k, c) in corners.iter().enumerate() {
        let centre = p.top_center();
        let inside = *c + (centre - *c) * 0.08;
        let (u, v) = rig.project_combined(pose.to_body(inside)).unwrap();
        let near_dark = (-3..=3)
            .flat_map(|du| (-3..=3).map(move |dv| (du, dv)))
            .any(|(du, dv)| dark(u + du as f32, v + dv as f32));
        assert_eq!(near_dark, k == 0, "corner {k} at ({u}, {v})");
    }
    // With the UAV aligned to the platform, the marker (+x +y) is up (left of the UAV) and right (nose).
    let (u, v) = rig.project_combined(pose.to_body(corners[0])).unwrap();
    assert!(
        u > img.width as f32 / 2.0 && v < img.height as f32 / 2.0,
        "marker at ({u}, {v})"
    );
}

#[test]
fn downsampled_targets_have_the_cm_svae_size() {
    let (scenes, poses) = random_envs(51, 3);
    let mut r = renderer();
    let rig = *r.rig();
    let combined = r
        .render_combined(&env_views(&scenes, &poses), Fidelity::Low)
        .unwrap();
    let t = combined.downsample(rig.target_width as usize, rig.target_height as usize);
    assert_eq!((t.images, t.height, t.width), (3, 64, 96));
    for i in 0..3 {
        let mean = |s: &[f32]| s.iter().sum::<f32>() / s.len() as f32;
        let (a, b) = (
            mean(combined.channel(i, ImageBatch::GRAY)),
            mean(t.channel(i, ImageBatch::GRAY)),
        );
        assert!((a - b).abs() < 1e-3);
    }
}

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Compares 8- or 16-bit samples with a golden PNG: at most `max_frac` of the samples may
/// differ by more than `tol`. `WINGMAN_BLESS=1` rewrites the golden instead.
fn check_golden(name: &str, width: usize, height: usize, samples: Golden, tol: u16, max_frac: f64) {
    let path = golden_dir().join(name);
    if std::env::var("WINGMAN_BLESS").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(golden_dir()).unwrap();
        match &samples {
            Golden::Eight(s) => write_png8(&path, width, height, 1, s).unwrap(),
            Golden::Sixteen(s) => write_png16(&path, width, height, s).unwrap(),
        }
        eprintln!("blessed {}", path.display());
        return;
    }
    let want = read_png(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (WINGMAN_BLESS=1 regenerates goldens)",
            path.display()
        )
    });
    assert_eq!(
        (want.width, want.height, want.channels),
        (width, height, 1),
        "{name}: size"
    );
    let got: Vec<u16> = match samples {
        Golden::Eight(s) => s.iter().map(|&v| v as u16).collect(),
        Golden::Sixteen(s) => s,
    };
    let off = got
        .iter()
        .zip(&want.samples)
        .filter(|(a, b)| a.abs_diff(**b) > tol)
        .count();
    let frac = off as f64 / got.len() as f64;
    eprintln!(
        "golden {name}: {off} of {} samples differ by more than {tol}",
        got.len()
    );
    assert!(
        frac <= max_frac,
        "{name}: {off} samples ({:.3} %) differ by more than {tol}",
        100.0 * frac
    );
}

enum Golden {
    Eight(Vec<u8>),
    Sixteen(Vec<u16>),
}

#[test]
fn golden_images() {
    let scene = validation_scene(&SceneConfig::default());
    let pose = UavPose {
        position: Vec3::new(0.3, 0.5, 1.4),
        yaw: 0.5,
    };
    let view = [EnvView {
        scene: &scene,
        pose,
        appearance_seed: 3,
    }];
    let mut r = renderer();
    let low = r.render_combined(&view, Fidelity::Low).unwrap();
    let high = r.render_cameras(&view, Fidelity::High).unwrap();
    let (w, h) = (low.width, low.height);
    // Geometry: a sample may differ only on pixels whose centre lies on an edge.
    check_golden(
        "combined_low_gray.png",
        w,
        h,
        Golden::Eight(gray_to_u8(low.channel(0, ImageBatch::GRAY))),
        1,
        0.003,
    );
    check_golden(
        "combined_low_seg.png",
        w,
        h,
        Golden::Eight(seg_to_u8(low.channel(0, ImageBatch::SEG))),
        0,
        0.003,
    );
    check_golden(
        "combined_low_depth_mm.png",
        w,
        h,
        Golden::Sixteen(depth_to_mm(low.channel(0, ImageBatch::DEPTH))),
        1,
        0.003,
    );
    // Shading: float differences between drivers move a grey level by a step or two.
    let (cw, ch) = (high.width, high.height);
    check_golden(
        "left_high_gray.png",
        cw,
        ch,
        Golden::Eight(gray_to_u8(high.channel(0, ImageBatch::GRAY))),
        3,
        0.01,
    );
    check_golden(
        "right_high_gray.png",
        cw,
        ch,
        Golden::Eight(gray_to_u8(high.channel(1, ImageBatch::GRAY))),
        3,
        0.01,
    );
}

#[test]
fn batches_taller_than_one_atlas_column_wrap_into_more_columns() {
    let mut r = renderer();
    // Enough envs that the stacked views exceed one column of the atlas.
    let per_col = r.adapter().max_texture_dimension as usize / 120;
    let envs = per_col / 2 + 3;
    let (scenes, poses) = random_envs(61, envs);
    let views = env_views(&scenes, &poses);
    let all = r.render_cameras(&views, Fidelity::Low).unwrap();
    assert_eq!(all.images, 2 * envs);
    // The last env lands in the second column; it must match its rendering alone.
    let last = envs - 1;
    let one = r.render_cameras(&views[last..], Fidelity::Low).unwrap();
    for s in 0..2 {
        let (a, b) = (one.image_ids(s), all.image_ids(2 * last + s));
        let differ = a.iter().zip(b).filter(|(x, y)| x != y).count();
        assert!(differ <= 10, "side {s}: {differ} ids differ");
        assert!(b.iter().any(|&id| id != ID_NONE));
    }
}

#[test]
fn missing_adapter_error_names_the_packages() {
    let msg = renderer::RenderError::NoAdapter {
        backends: "VULKAN | GL".into(),
    }
    .to_string();
    for needle in [
        "scripts/setup",
        "mesa-vulkan-drivers",
        "libvulkan1",
        "libegl1",
        "libegl-mesa0",
        "libgl1-mesa-dri",
    ] {
        assert!(msg.contains(needle), "{msg}");
    }
}
