//! `PerceptionConfig`: the TOML of `trainer perception` (`configs/perception*.toml`). Every
//! section has defaults; unknown fields are rejected; [`PerceptionConfig::validate`] names the
//! offending field.

use crate::rl::device::DeviceKind;
use envsim::EnvConfig;
use envsim::camera::CameraRig;
use renderer::RendererConfig;
use serde::{Deserialize, Serialize};

/// The whole perception run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionConfig {
    /// Cameras (`[env.camera]`) and scene generation (`[env.scene]`), the same sections the
    /// training run uses, so that an exported encoder matches the policy loop's cameras.
    pub env: EnvConfig,
    /// The renderer, with the sensor-noise function `G_n` (`[renderer.noise]`).
    pub renderer: RendererConfig,
    pub dataset: DatasetConfig,
    pub model: CmSvaeConfig,
    pub train: TrainConfig,
    /// The latent probe run after training and by `trainer probe`.
    pub probe: ProbeConfig,
}

/// Dataset generation (`[dataset]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DatasetConfig {
    /// Random scenes (each with `N_p` platforms drawn by `[env.scene]`).
    pub scenes: usize,
    /// Random poses per scene, each rendered in both modes (paper: 10).
    pub poses_per_scene: usize,
    /// Seed of scenes, poses and high-fidelity appearance.
    pub seed: u64,
    /// Fraction of poses hovering above a random platform; the rest are uniform over the arena.
    pub over_platform_fraction: f32,
    /// Altitude range of the uniform poses, metres above the floor.
    pub altitude_m: [f32; 2],
    /// Height range of the hovering poses above the platform's top, metres.
    pub hover_m: [f32; 2],
    /// Scenes per shard file.
    pub scenes_per_shard: usize,
    /// Scenes rendered per renderer call.
    pub scenes_per_batch: usize,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self {
            scenes: 200,
            poses_per_scene: 10,
            seed: 0,
            over_platform_fraction: 0.5,
            altitude_m: [0.3, 2.8],
            hover_m: [0.3, 2.0],
            scenes_per_shard: 20,
            scenes_per_batch: 4,
        }
    }
}

/// The CM-SVAE (`[model]`): DroNet widths, latent, decoders, loss weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CmSvaeConfig {
    /// Latent width (paper: 24; must equal envsim's `LATENT_DIM` for the policy loop).
    pub latent: usize,
    /// Filters of DroNet's first 5 x 5 stride-2 convolution (DroNet: 32). It dominates the
    /// encoder's CPU cost (the only layer at 105 x 60): 16 filters cost twice what 8 do.
    pub stem_filters: usize,
    /// Filters of DroNet's three residual blocks (DroNet: 32, 64, 128).
    pub block_filters: [usize; 3],
    /// Hidden width of the encoder `q_RGBD` between the concatenated features and the latent.
    pub encoder_hidden: usize,
    /// Channels of each decoder's first feature map, halved at every upsampling stage.
    pub decoder_channels: usize,
    /// Stride-2 transposed-convolution stages of each decoder: the decoders start from a
    /// `target / 2^stages` map (96 x 64 with 4 stages: 6 x 4).
    pub decoder_stages: usize,
    /// Depth normalisation: input and target depth is divided by this and clipped to [0, 1].
    pub depth_max_m: f32,
    /// Loss weights (paper: 3.0, 1.0, 0.5, 4.0, 1.0).
    pub w_gray: f32,
    pub w_depth: f32,
    pub w_seg: f32,
    pub w_kl: f32,
    pub w_sim: f32,
    /// Weight of the pose term **[ours]**: a linear head on the mean latent regresses the
    /// nearest platform's body-frame offset, the height above it and its full relative yaw
    /// (`cos r`, `sin r`) on poses over a platform, so that the latent must hold the
    /// orientation marker. 0 (the default, the paper's loss) leaves the head out.
    pub w_pose: f32,
    /// The pose term's unit of length in metres (1 by default). The squared error weighs a
    /// landing's two tolerances unequally in metres: 0.05 m off on both axes costs 0.005, 20
    /// degrees of yaw 0.12; in units of 0.2 m both cost about 0.12.
    pub pose_unit_m: f32,
    /// Seed of the parameter initialisation.
    pub seed: u64,
}

impl Default for CmSvaeConfig {
    fn default() -> Self {
        Self {
            latent: envsim::obs::LATENT_DIM,
            stem_filters: 8,
            block_filters: [8, 16, 32],
            encoder_hidden: 128,
            decoder_channels: 32,
            decoder_stages: 4,
            depth_max_m: 5.0,
            w_gray: 3.0,
            w_depth: 1.0,
            w_seg: 0.5,
            w_kl: 4.0,
            w_sim: 1.0,
            w_pose: 0.0,
            pose_unit_m: 1.0,
            seed: 0,
        }
    }
}

/// Training (`[train]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Poses per mini-batch (each gives four camera views: left/right x low/high).
    pub batch: usize,
    /// Optimisation steps in total (a resumed run continues up to this).
    pub steps: u64,
    /// Adam learning rate.
    pub lr: f64,
    /// Seed of batch order, sensor noise and latent sampling.
    pub seed: u64,
    /// Checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
    /// Checkpoints kept (oldest deleted first).
    pub keep_checkpoints: usize,
    /// Log losses every this many steps.
    pub log_every: u64,
    /// Poses in the PNG reconstruction grid.
    pub grid_poses: usize,
    /// Burn backend.
    pub device: DeviceKind,
    /// `[train.lr_decay]`: a fall of the learning rate late in training (none: `lr` throughout).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lr_decay: Option<LrDecay>,
}

/// The learning rate's fall from `lr` to `final_lr` along a half cosine over the steps
/// `start .. start + steps`, `final_lr` after them. The steps before `start` train exactly as
/// without it, so a run resumed from a checkpoint before `start` with it added is the run
/// trained with it from the beginning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LrDecay {
    /// The first step with a learning rate below `lr`'s.
    pub start: u64,
    /// Steps of the fall.
    pub steps: u64,
    /// The learning rate at its end and after.
    pub final_lr: f64,
}

impl TrainConfig {
    /// The learning rate of optimisation step `step` (counted from 0).
    pub fn lr_at(&self, step: u64) -> f64 {
        let Some(d) = &self.lr_decay else {
            return self.lr;
        };
        if step < d.start {
            return self.lr;
        }
        let done = ((step - d.start + 1) as f64 / d.steps as f64).min(1.0);
        let cos = 0.5 * (1.0 + (std::f64::consts::PI * done).cos());
        d.final_lr + (self.lr - d.final_lr) * cos
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            batch: 16,
            steps: 2000,
            lr: 1e-3,
            seed: 0,
            checkpoint_every: 250,
            keep_checkpoints: 3,
            log_every: 10,
            grid_poses: 6,
            device: DeviceKind::Flex,
            lr_decay: None,
        }
    }
}

/// `[probe]`: the held-out poses and the regression.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProbeConfig {
    /// Scenes rendered for the probe (each with `[dataset] poses_per_scene` hovering poses).
    pub scenes: usize,
    /// Seed of the probe's scenes and poses; keep it apart from `[dataset] seed`.
    pub seed: u64,
    /// Fraction of the scenes held out for measuring (the rest fit the regression).
    pub test_fraction: f64,
    /// Folds of the cross-validation that picks the ridge penalty.
    pub folds: usize,
    /// Candidate ridge penalties (on standardised latents, per training pose).
    pub penalties: Vec<f64>,
}

impl Default for ProbeConfig {
    fn default() -> Self {
        Self {
            scenes: 150,
            seed: 0x5052_4f42,
            test_fraction: 0.3,
            folds: 5,
            penalties: vec![1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0],
        }
    }
}

impl ProbeConfig {
    pub fn validate(&self) -> std::result::Result<(), (&'static str, String)> {
        if self.scenes < 4 {
            return Err(("probe.scenes", "must be at least 4".into()));
        }
        if !(self.test_fraction > 0.0 && self.test_fraction < 1.0) {
            return Err(("probe.test_fraction", "must be in (0, 1)".into()));
        }
        if self.folds < 2 {
            return Err(("probe.folds", "must be at least 2".into()));
        }
        if self.penalties.is_empty() || self.penalties.iter().any(|&p| p.is_nan() || p <= 0.0) {
            return Err(("probe.penalties", "must be positive and non-empty".into()));
        }
        Ok(())
    }
}

/// The image sizes of a camera rig: the cameras' images and the decoders' targets (the
/// downsampled combined view). A dataset, the model and the frozen encoder are made for one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    /// Camera image size.
    pub cam_width: usize,
    pub cam_height: usize,
    /// Target (downsampled combined view) size.
    pub target_width: usize,
    pub target_height: usize,
}

impl Dims {
    pub fn of(rig: &CameraRig) -> Self {
        Self {
            cam_width: rig.intrinsics.width as usize,
            cam_height: rig.intrinsics.height as usize,
            target_width: rig.target_width as usize,
            target_height: rig.target_height as usize,
        }
    }

    /// Pixels of one camera image.
    pub fn cam_px(&self) -> usize {
        self.cam_width * self.cam_height
    }

    /// Pixels of one target image.
    pub fn target_px(&self) -> usize {
        self.target_width * self.target_height
    }
}

fn pos(x: f32) -> bool {
    x.is_finite() && x > 0.0
}

/// The `[env]` and `[renderer]` checks of the configs that hold both (perception's and
/// training's): the offending field as a dotted path from the config's root, and why.
pub fn validate_env_and_renderer(
    env: &envsim::EnvConfig,
    renderer: &renderer::RendererConfig,
) -> Result<(), (String, String)> {
    env.validate()
        .map_err(|e| (format!("env.{}", e.field), e.reason.to_string()))?;
    renderer
        .validate()
        .map_err(|(f, why)| (format!("renderer.{f}"), why))
}

impl PerceptionConfig {
    /// Checks ranges; returns the offending field (dotted path) and why.
    pub fn validate(&self) -> Result<(), (String, String)> {
        validate_env_and_renderer(&self.env, &self.renderer)?;
        self.probe
            .validate()
            .map_err(|(f, why)| (f.to_string(), why))?;
        let err = |f: &str, why: &str| Err((f.to_string(), why.to_string()));
        let d = &self.dataset;
        if d.scenes == 0 || d.poses_per_scene == 0 {
            return err(
                "dataset.scenes",
                "scenes and poses_per_scene must be positive",
            );
        }
        if !(0.0..=1.0).contains(&d.over_platform_fraction) {
            return err("dataset.over_platform_fraction", "must be in [0, 1]");
        }
        for (name, r) in [
            ("dataset.altitude_m", d.altitude_m),
            ("dataset.hover_m", d.hover_m),
        ] {
            if !(pos(r[0]) && r[1] > r[0] && r[1].is_finite()) {
                return err(name, "need 0 < min < max");
            }
        }
        if d.scenes_per_shard == 0 || d.scenes_per_batch == 0 {
            return err(
                "dataset.scenes_per_shard",
                "scenes_per_shard and scenes_per_batch must be positive",
            );
        }
        let m = &self.model;
        if m.latent == 0 || m.stem_filters == 0 || m.block_filters.contains(&0) {
            return err("model.latent", "latent and filter counts must be positive");
        }
        if m.encoder_hidden == 0 || m.decoder_channels >> m.decoder_stages.saturating_sub(1) == 0 {
            return err(
                "model.decoder_channels",
                "encoder_hidden must be positive and decoder_channels >= 2^(decoder_stages - 1)",
            );
        }
        let (tw, th) = (
            self.env.camera.target_width as usize,
            self.env.camera.target_height as usize,
        );
        let s = 1usize << m.decoder_stages;
        if m.decoder_stages == 0 || m.decoder_stages > 6 || tw % s != 0 || th % s != 0 {
            return err(
                "model.decoder_stages",
                &format!("must be in 1..=6 with the target size {tw} x {th} divisible by 2^stages"),
            );
        }
        if !pos(m.depth_max_m) {
            return err("model.depth_max_m", "must be positive");
        }
        if !pos(m.pose_unit_m) {
            return err("model.pose_unit_m", "must be positive");
        }
        let w = [
            ("w_gray", m.w_gray),
            ("w_depth", m.w_depth),
            ("w_seg", m.w_seg),
            ("w_kl", m.w_kl),
            ("w_sim", m.w_sim),
            ("w_pose", m.w_pose),
        ];
        if let Some((name, _)) = w.iter().find(|(_, x)| !(x.is_finite() && *x >= 0.0)) {
            return err(
                &format!("model.{name}"),
                "loss weights must be finite and >= 0",
            );
        }
        let t = &self.train;
        if t.batch < 2 || t.steps == 0 || !(t.lr.is_finite() && t.lr > 0.0) {
            return err("train.batch", "need batch >= 2, steps > 0 and lr > 0");
        }
        if let Some(d) = &t.lr_decay {
            if d.steps == 0 {
                return err("train.lr_decay.steps", "must be positive");
            }
            if !(d.final_lr.is_finite() && d.final_lr > 0.0 && d.final_lr <= t.lr) {
                return err("train.lr_decay.final_lr", "need 0 < final_lr <= train.lr");
            }
        }
        if t.checkpoint_every == 0 || t.keep_checkpoints == 0 || t.log_every == 0 {
            return err(
                "train.checkpoint_every",
                "checkpoint_every, keep_checkpoints and log_every must be positive",
            );
        }
        if t.grid_poses == 0 || t.grid_poses > 64 {
            return err("train.grid_poses", "must be in 1..=64");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decaying(start: u64, steps: u64, final_lr: f64) -> TrainConfig {
        TrainConfig {
            lr: 1e-3,
            lr_decay: Some(LrDecay {
                start,
                steps,
                final_lr,
            }),
            ..TrainConfig::default()
        }
    }

    #[test]
    fn the_learning_rate_falls_only_from_its_start() {
        let plain = TrainConfig::default();
        assert!((0..10_000).step_by(97).all(|s| plain.lr_at(s) == plain.lr));
        let t = decaying(100, 50, 1e-5);
        assert!(
            (0..100).all(|s| t.lr_at(s) == 1e-3),
            "unchanged before start"
        );
        assert!(
            t.lr_at(100) < 1e-3 && t.lr_at(100) > 0.99e-3,
            "the first step falls a little"
        );
        let fall: Vec<f64> = (100..150).map(|s| t.lr_at(s)).collect();
        assert!(fall.windows(2).all(|w| w[1] < w[0]), "strictly falling");
        let mid = t.lr_at(124);
        assert!(
            (mid - (1e-3 + 1e-5) / 2.0).abs() < 1e-12,
            "half way at the middle: {mid}"
        );
        assert_eq!(t.lr_at(149), 1e-5, "final at the last step of the fall");
        assert!((150..1000).all(|s| t.lr_at(s) == 1e-5), "and after");
    }

    #[test]
    fn a_bad_decay_names_its_field() {
        let mut cfg = PerceptionConfig::default();
        assert!(cfg.validate().is_ok());
        cfg.train = decaying(0, 0, 1e-5);
        assert_eq!(cfg.validate().unwrap_err().0, "train.lr_decay.steps");
        for bad in [0.0, -1e-5, 2e-3, f64::NAN] {
            cfg.train = decaying(0, 10, bad);
            assert_eq!(cfg.validate().unwrap_err().0, "train.lr_decay.final_lr");
        }
    }

    #[test]
    fn a_config_without_decay_reads_and_writes_as_before() {
        let plain = PerceptionConfig::default();
        let text = toml::to_string(&plain).unwrap();
        assert!(!text.contains("lr_decay"), "no decay, no table");
        assert_eq!(toml::from_str::<PerceptionConfig>(&text).unwrap(), plain);
        let with = PerceptionConfig {
            train: decaying(6000, 3000, 5e-5),
            ..PerceptionConfig::default()
        };
        let text = toml::to_string(&with).unwrap();
        assert!(text.contains("[train.lr_decay]"), "{text}");
        assert_eq!(toml::from_str::<PerceptionConfig>(&text).unwrap(), with);
        let unknown = text.replace("final_lr", "final");
        assert!(toml::from_str::<PerceptionConfig>(&unknown).is_err());
    }
}
