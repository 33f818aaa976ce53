//! `trainer render --seed S --out DIR`: renders a random scene (or the validation arena) from a
//! few poses above its platforms, in both modes, and writes PNGs for a person to look at: each
//! camera, the combined view and its CM-SVAE target, depth, segmentation and object ids, plus
//! the high-fidelity cameras after the sensor-noise function `G_n`.
//!
//! File names: `pose{i}_{low|high}_{left|right|combined|target}_{gray|depth|seg|ids}.png` and
//! `pose{i}_high_noisy_{left|right}_{gray|depth}.png`. Grey and segmentation are 8-bit; depth
//! pictures map the nearest depth of each picture to white and the farthest (and holes) to
//! black, or 0 m to white and `--depth-range` metres to black; `*_depth_mm.png`
//! of the combined view is 16-bit millimetres. `poses.json` lists the scene and the poses.

use envsim::camera::{CameraRig, CameraRigConfig};
use envsim::math::{UavPose, Vec3};
use envsim::scene::{Scene, SceneConfig, validation_scene};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use renderer::image_io::{
    depth_to_mm, depth_to_u8, gray_to_u8, ids_to_rgb, seg_to_u8, write_png8, write_png16,
};
use renderer::{EnvView, Fidelity, ImageBatch, Renderer, RendererConfig};
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Serialize)]
struct PoseRecord {
    index: usize,
    position: [f32; 3],
    yaw: f32,
    /// Platform the pose hovers over, and whether all its corners are in the combined view
    /// (envsim's analytic test).
    platform: usize,
    corners_visible: bool,
}

#[derive(Serialize)]
struct Summary {
    out: String,
    seed: u64,
    files: usize,
    platforms: usize,
    poses: Vec<PoseRecord>,
    adapter: String,
    backend: String,
}

/// Poses hovering at 0.9-1.8 m above the top of random platforms, with random offsets and yaws.
fn poses_over(scene: &Scene, rng: &mut ChaCha8Rng, n: usize) -> Vec<(UavPose, usize)> {
    (0..n)
        .map(|_| {
            let target = rng.random_range(0..scene.platforms.len());
            let p = scene.platforms[target];
            let pose = UavPose {
                position: Vec3::new(
                    p.center.x + rng.random_range(-0.3..0.3),
                    p.center.y + rng.random_range(-0.3..0.3),
                    p.height + rng.random_range(0.9..1.8),
                ),
                yaw: rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
            };
            (pose, target)
        })
        .collect()
}

struct Writer<'a> {
    dir: &'a Path,
    depth_range: Option<f32>,
    files: usize,
}

/// An 8-bit picture of a depth image: `0..range` or, without a range, its own nearest to
/// farthest valid depth, white to black; holes are black.
fn depth_picture(depth: &[f32], range: Option<f32>) -> Vec<u8> {
    match range {
        Some(r) => depth_to_u8(depth, 0.0, r),
        None => {
            let valid = depth.iter().copied().filter(|&d| d > 0.0);
            let (lo, hi) = valid.fold((f32::INFINITY, 0.0f32), |(lo, hi), d| {
                (lo.min(d), hi.max(d))
            });
            let lo = lo.min(hi);
            depth_to_u8(depth, lo, hi.max(lo + 1e-3))
        }
    }
}

impl Writer<'_> {
    fn file(&mut self, name: &str) -> PathBuf {
        self.files += 1;
        self.dir.join(name)
    }

    /// Grey, depth picture, segmentation and ids of image `i` of `batch`.
    fn image(&mut self, prefix: &str, batch: &ImageBatch, i: usize) -> anyhow::Result<()> {
        let (w, h) = (batch.width, batch.height);
        let gray = gray_to_u8(batch.channel(i, ImageBatch::GRAY));
        write_png8(&self.file(&format!("{prefix}_gray.png")), w, h, 1, &gray)?;
        let depth = depth_picture(batch.channel(i, ImageBatch::DEPTH), self.depth_range);
        write_png8(&self.file(&format!("{prefix}_depth.png")), w, h, 1, &depth)?;
        let seg = seg_to_u8(batch.channel(i, ImageBatch::SEG));
        write_png8(&self.file(&format!("{prefix}_seg.png")), w, h, 1, &seg)?;
        let ids = ids_to_rgb(batch.image_ids(i));
        write_png8(&self.file(&format!("{prefix}_ids.png")), w, h, 3, &ids)?;
        Ok(())
    }
}

/// What to render (`trainer render`'s options).
#[derive(Debug, Clone)]
pub struct RenderRequest {
    pub seed: u64,
    pub out: PathBuf,
    pub poses: usize,
    pub validation: bool,
    pub depth_range: Option<f32>,
    pub json: bool,
}

pub fn run(args: &RenderRequest) -> anyhow::Result<()> {
    if args.poses == 0 || args.poses > 64 {
        return Err(crate::error::bad_input("--poses must be in 1..=64"));
    }
    if args
        .depth_range
        .is_some_and(|r| !(r.is_finite() && r > 0.0))
    {
        return Err(crate::error::bad_input(
            "--depth-range must be a positive number of metres",
        ));
    }
    std::fs::create_dir_all(&args.out)
        .map_err(|e| crate::error::bad_input(format!("--out {}: {e}", args.out.display())))?;
    let rig = CameraRig::new(&CameraRigConfig::default());
    let cfg = RendererConfig::default();
    let mut r = Renderer::new(&cfg, &rig)?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let scene_cfg = SceneConfig::default();
    let scene = if args.validation {
        validation_scene(&scene_cfg)
    } else {
        scene_cfg.generate(&mut rng)
    };
    let poses = poses_over(&scene, &mut rng, args.poses);
    let views: Vec<EnvView> = poses
        .iter()
        .map(|(pose, _)| EnvView {
            scene: &scene,
            pose: *pose,
            appearance_seed: args.seed,
        })
        .collect();
    let mut out = Writer {
        dir: &args.out,
        depth_range: args.depth_range,
        files: 0,
    };
    for (mode, fidelity) in [("low", Fidelity::Low), ("high", Fidelity::High)] {
        let cams = r.render_cameras(&views, fidelity)?;
        let combined = r.render_combined(&views, fidelity)?;
        let targets = combined.downsample(rig.target_width as usize, rig.target_height as usize);
        for i in 0..views.len() {
            out.image(&format!("pose{i}_{mode}_left"), &cams, 2 * i)?;
            out.image(&format!("pose{i}_{mode}_right"), &cams, 2 * i + 1)?;
            out.image(&format!("pose{i}_{mode}_combined"), &combined, i)?;
            out.image(&format!("pose{i}_{mode}_target"), &targets, i)?;
            let mm = depth_to_mm(combined.channel(i, ImageBatch::DEPTH));
            let (w, h) = (combined.width, combined.height);
            write_png16(
                &out.file(&format!("pose{i}_{mode}_combined_depth_mm.png")),
                w,
                h,
                &mm,
            )?;
        }
        if fidelity == Fidelity::High {
            let mut noisy = cams.clone();
            cfg.noise.apply(&mut noisy, args.seed);
            for i in 0..views.len() {
                for (s, side) in ["left", "right"].iter().enumerate() {
                    let (w, h) = (noisy.width, noisy.height);
                    let gray = gray_to_u8(noisy.channel(2 * i + s, ImageBatch::GRAY));
                    let depth = depth_picture(
                        noisy.channel(2 * i + s, ImageBatch::DEPTH),
                        args.depth_range,
                    );
                    write_png8(
                        &out.file(&format!("pose{i}_high_noisy_{side}_gray.png")),
                        w,
                        h,
                        1,
                        &gray,
                    )?;
                    write_png8(
                        &out.file(&format!("pose{i}_high_noisy_{side}_depth.png")),
                        w,
                        h,
                        1,
                        &depth,
                    )?;
                }
            }
        }
    }
    let records: Vec<PoseRecord> = poses
        .iter()
        .enumerate()
        .map(|(index, (pose, platform))| PoseRecord {
            index,
            position: pose.position.to_array(),
            yaw: pose.yaw,
            platform: *platform,
            corners_visible: rig.corners_visible(pose, &scene.platforms[*platform]),
        })
        .collect();
    let summary = Summary {
        out: args.out.display().to_string(),
        seed: args.seed,
        files: out.files + 1,
        platforms: scene.platforms.len(),
        poses: records,
        adapter: r.adapter().name.clone(),
        backend: r.adapter().backend.clone(),
    };
    std::fs::write(
        args.out.join("poses.json"),
        serde_json::to_string_pretty(&summary)?,
    )?;
    eprintln!(
        "wrote {} files to {} ({} poses over a {}-platform scene, {} on {})",
        summary.files, summary.out, args.poses, summary.platforms, summary.adapter, summary.backend
    );
    if args.json {
        crate::output::print_json_line(&summary)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use renderer::image_io::read_png;

    #[test]
    fn writes_every_picture_with_the_rig_sizes() {
        let out = std::env::temp_dir().join(format!("trainer-render-{}", std::process::id()));
        let args = RenderRequest {
            seed: 5,
            out: out.clone(),
            poses: 2,
            validation: true,
            depth_range: None,
            json: false,
        };
        run(&args).unwrap();
        let names: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        // Per pose and mode: 4 images x 4 pictures + the 16-bit depth; high fidelity adds 4 noisy.
        assert_eq!(names.len(), 2 * (2 * 17 + 4) + 1, "{names:?}");
        for (name, w, h) in [
            ("pose1_low_left_gray.png", 210, 120),
            ("pose1_high_combined_seg.png", 210, 140),
            ("pose0_low_target_depth.png", 96, 64),
            ("pose0_high_combined_depth_mm.png", 210, 140),
        ] {
            let png = read_png(&out.join(name)).unwrap();
            assert_eq!((png.width, png.height), (w, h), "{name}");
        }
        // Poses hover over platforms: some safe-to-land pixels in each combined view.
        for i in 0..2 {
            let seg = read_png(&out.join(format!("pose{i}_low_combined_seg.png"))).unwrap();
            assert!(seg.samples.contains(&255));
        }
        let poses: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("poses.json")).unwrap())
                .unwrap();
        assert_eq!(poses["platforms"], 9);
        std::fs::remove_dir_all(&out).unwrap();
    }
}
