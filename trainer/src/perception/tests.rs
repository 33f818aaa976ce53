//! Tests of the perception module on a tiny configuration (84 x 48 cameras, 48 x 32 targets,
//! narrow widths) so that the whole file runs in well under a minute in release mode on two
//! cores. Tests that render need Mesa's software Vulkan or GL (as the renderer's tests do).

use super::config::Dims;
use super::config::PerceptionConfig;
use super::dataset::{self, Records, batch_indices};
use super::encoder::{EncoderMeta, FrozenEncoder};
use super::model::{CmSvae, dronet_features};
use super::train::{Trainer, batch_tensors};
use crate::checkpoint::Store;
use burn::prelude::*;
use envsim::camera::CameraRig;
use renderer::{ImageBatch, Renderer};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// The tiny config the tests share.
pub(crate) fn tiny_config(scenes: usize) -> PerceptionConfig {
    let mut c = PerceptionConfig::default();
    c.env.camera.width = 84;
    c.env.camera.height = 48;
    c.env.camera.target_width = 48;
    c.env.camera.target_height = 32;
    c.dataset.scenes = scenes;
    c.dataset.seed = 3;
    c.dataset.scenes_per_shard = 2;
    c.model.stem_filters = 8;
    c.model.block_filters = [8, 16, 16];
    c.model.encoder_hidden = 64;
    c.model.decoder_channels = 16;
    c.model.decoder_stages = 3;
    c.train.batch = 8;
    c.train.lr = 2e-3;
    c.train.log_every = 5;
    c.train.grid_poses = 4;
    c.probe.scenes = 12;
    c.probe.folds = 3;
    c.validate().expect("tiny config is valid");
    c
}

pub(crate) fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wingman-perception-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn generate(cfg: &PerceptionConfig, dir: &Path) -> dataset::Manifest {
    let rig = CameraRig::new(&cfg.env.camera);
    let mut r = Renderer::new(&cfg.renderer, &rig).expect("a renderer adapter");
    dataset::generate(cfg, &mut r, dir, |_| {}).expect("dataset generation")
}

/// The 8-scene (80-pose) tiny dataset, generated once per test binary.
pub(crate) fn shared_dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = temp("shared");
        generate(&tiny_config(8), &dir);
        dir
    })
}

pub(crate) fn dims(cfg: &PerceptionConfig) -> Dims {
    Dims::of(&CameraRig::new(&cfg.env.camera))
}

#[test]
fn dataset_generation_is_deterministic_by_seed() {
    let cfg = tiny_config(3);
    let (a, b, c) = (temp("det-a"), temp("det-b"), temp("det-c"));
    let ma = generate(&cfg, &a);
    let mb = generate(&cfg, &b);
    let mut other = cfg.clone();
    other.dataset.seed = 4;
    let mc = generate(&other, &c);
    assert_eq!(ma.records, 30);
    assert_eq!(ma.shards.len(), 2, "3 scenes at 2 per shard");
    assert_eq!(ma, mb, "same seed, same manifest (CRCs included)");
    for s in &ma.shards {
        let (x, y) = (
            std::fs::read(a.join(&s.file)).unwrap(),
            std::fs::read(b.join(&s.file)).unwrap(),
        );
        assert_eq!(
            x, y,
            "shard {} differs between two runs of the same seed",
            s.file
        );
        assert_eq!(x.len(), s.records * ma.record_bytes);
    }
    assert_ne!(
        ma.shards[0].crc32, mc.shards[0].crc32,
        "another seed gives other data"
    );
    ma.verify(&a).unwrap();
    assert!(ma.made_by(&cfg, &CameraRig::new(&cfg.env.camera)));
    assert!(!mc.made_by(&cfg, &CameraRig::new(&cfg.env.camera)));
    // Corruption is detected.
    let shard = a.join(&ma.shards[1].file);
    let mut bytes = std::fs::read(&shard).unwrap();
    bytes[100] ^= 0xff;
    std::fs::write(&shard, bytes).unwrap();
    assert!(ma.verify(&a).is_err());
    for d in [a, b, c] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn loader_batches_are_seeded_noised_and_shaped() {
    let cfg = tiny_config(8);
    let records = Arc::new(Records::open(shared_dataset()).unwrap());
    let d = records.manifest.dims;
    assert_eq!(records.len(), 80);
    // Batch order: a permutation per epoch, the same for the same (seed, k).
    let per_epoch = 80 / 8;
    let epoch0: Vec<usize> = (0..per_epoch as u64)
        .flat_map(|k| batch_indices(80, 8, 5, k))
        .collect();
    let mut sorted = epoch0.clone();
    sorted.sort_unstable();
    assert_eq!(sorted, (0..80).collect::<Vec<_>>());
    assert_eq!(batch_indices(80, 8, 5, 3), batch_indices(80, 8, 5, 3));
    assert_ne!(batch_indices(80, 8, 5, 3), batch_indices(80, 8, 6, 3));
    assert_ne!(
        batch_indices(80, 8, 5, 0),
        batch_indices(80, 8, 5, per_epoch as u64)
    );
    let noise = &cfg.renderer.noise;
    let b = records
        .batch(&[0, 1, 2], noise, 9, cfg.model.depth_max_m)
        .unwrap();
    assert_eq!(b.low.len(), 3 * 2 * 2 * d.cam_width * d.cam_height);
    assert_eq!(b.high.len(), b.low.len());
    assert_eq!(b.targets.len(), 3 * 3 * d.target_width * d.target_height);
    assert!(
        b.low
            .iter()
            .chain(&b.high)
            .chain(&b.targets)
            .all(|x| (0.0..=1.0).contains(x))
    );
    assert_eq!(b.ids[1], (0, 1));
    // G_n is applied on the fly: the same records with another noise seed differ only in the
    // high-fidelity inputs; with no noise, high-fidelity depth equals low-fidelity depth.
    let b2 = records
        .batch(&[0, 1, 2], noise, 10, cfg.model.depth_max_m)
        .unwrap();
    assert_eq!(b.low, b2.low);
    assert_eq!(b.targets, b2.targets);
    assert_ne!(b.high, b2.high);
    assert_eq!(
        b,
        records
            .batch(&[0, 1, 2], noise, 9, cfg.model.depth_max_m)
            .unwrap()
    );
    let quiet = renderer::SensorNoiseConfig {
        gray_sigma: 0.0,
        gain_jitter: 0.0,
        offset_jitter: 0.0,
        vignetting_max: 0.0,
        depth_sigma_m: 0.0,
        depth_sigma_quad: 0.0,
        hole_prob: 0.0,
        edge_hole_prob: 0.0,
        edge_threshold_m: 0.05,
    };
    let clean = records
        .batch(&[4], &quiet, 0, cfg.model.depth_max_m)
        .unwrap();
    let px = d.cam_width * d.cam_height;
    assert_eq!(
        clean.low[px..2 * px],
        clean.high[px..2 * px],
        "depth of the left camera"
    );
    assert_ne!(
        clean.low[..px],
        clean.high[..px],
        "grey differs between the modes"
    );
    // The streaming loader yields exactly these batches, from any start.
    let loader = dataset::Loader::new(
        records.clone(),
        8,
        5,
        2,
        noise.clone(),
        cfg.model.depth_max_m,
    );
    let first = loader.next_batch().unwrap();
    let want = records
        .batch(
            &batch_indices(80, 8, 5, 2),
            noise,
            dataset::noise_seed(5, 2),
            cfg.model.depth_max_m,
        )
        .unwrap();
    assert_eq!(first, want);
}

#[test]
fn tensor_shapes() {
    let cfg = tiny_config(1);
    let dims = dims(&cfg);
    let device = Device::flex();
    let model = CmSvae::init(&cfg.model, &dims, &device);
    let b = 3;
    let views = [2 * b, 2, dims.cam_height, dims.cam_width];
    let low = Tensor::<4>::zeros(views, &device);
    let high = Tensor::<4>::ones(views, &device);
    let eps = Tensor::<2>::zeros([2 * b, 24], &device);
    let fwd = model.forward_train(low, high, eps);
    assert_eq!(fwd.mu.dims(), [2 * b, 24]);
    assert_eq!(fwd.logvar.dims(), [2 * b, 24]);
    for t in [&fwd.recon.gray, &fwd.recon.depth, &fwd.recon.seg_logits] {
        assert_eq!(t.dims(), [2 * b, 1, 32, 48]);
    }
    let f = model
        .encoder
        .dronet
        .forward(Tensor::<4>::zeros([1, 2, 48, 84], &device));
    assert_eq!(f.dims(), [1, dronet_features(&cfg.model, 84, 48)]);
    // The paper's sizes: 210 x 120 cameras -> 7 x 4 maps after the five stride-2 stages.
    let paper = PerceptionConfig::default();
    assert_eq!(
        dronet_features(&paper.model, 210, 120),
        paper.model.block_filters[2] * 4 * 7
    );
    let pdims = Dims::of(&CameraRig::new(&paper.env.camera));
    let big = CmSvae::init(&paper.model, &pdims, &device);
    let r = big.decode(Tensor::<2>::zeros([2, 24], &device));
    assert_eq!(r.gray.dims(), [2, 1, 64, 96]);
    // The frozen encoder: one mean latent per env from its two cameras.
    let mut frozen = FrozenEncoder::new(
        model.encoder.clone(),
        EncoderMeta {
            model: cfg.model.clone(),
            dims,
            steps: 0,
            dataset_seed: 0,
        },
    );
    let cams = ImageBatch::zeros(2 * 5, dims.cam_height, dims.cam_width);
    assert_eq!(frozen.encode(&cams).unwrap().len(), 5 * 24);
    let mut rows = vec![[0.0f32; envsim::obs::LATENT_DIM]; 5];
    frozen.encode_into(&cams, &mut rows).unwrap();
    assert!(
        frozen
            .encode(&ImageBatch::zeros(3, dims.cam_height, dims.cam_width))
            .is_err()
    );
}

/// Batches of 8 from `records`, with the train seed 0 and `cfg`'s noise.
fn training_loader(records: Arc<Records>, cfg: &PerceptionConfig) -> dataset::Loader {
    dataset::Loader::new(
        records,
        8,
        1,
        0,
        cfg.renderer.noise.clone(),
        cfg.model.depth_max_m,
    )
}

/// Losses fall, and the high- and low-fidelity latents of the same pose line up, during a short
/// training run on the tiny dataset.
#[test]
fn training_reduces_losses_and_aligns_latents() {
    let cfg = tiny_config(8);
    let records = Arc::new(Records::open(shared_dataset()).unwrap());
    let device = crate::rl::device::training_device(Default::default(), 0).unwrap();
    let mut trainer = Trainer::new(&cfg.model, &cfg.train, records.manifest.dims, &device);
    let eval_idx: Vec<usize> = (0..16).map(|i| i * 5).collect();
    let eval = records
        .batch(&eval_idx, &cfg.renderer.noise, 77, cfg.model.depth_max_m)
        .unwrap();
    let before = trainer.evaluate(&eval);
    let loader = training_loader(records, &cfg);
    let steps = 600;
    let mut mid = None;
    for k in 0..steps {
        trainer.step(&loader.next_batch().unwrap());
        if k + 1 == steps / 3 {
            mid = Some(trainer.evaluate(&eval));
        }
    }
    let mid = mid.unwrap();
    let after = trainer.evaluate(&eval);
    eprintln!("before {before:?}\nmid {mid:?}\nafter {after:?}");
    // At initialisation every latent is nearly the same vector (cosine ~1 for matched and
    // mismatched poses alike: no information). Once the latents carry the pose (~step 150) the
    // matched cosine drops, then rises again under the similarity loss, to > 0.9 by step 600
    // while mismatched poses stay near 0 (measured: 0.46 at step 200, 0.97 at 600, mismatched
    // -0.01).
    assert!(
        after.total < 0.6 * before.total,
        "total {} -> {}",
        before.total,
        after.total
    );
    assert!(
        after.gray < 0.5 * before.gray,
        "grey {} -> {}",
        before.gray,
        after.gray
    );
    assert!(
        after.depth < 0.5 * before.depth,
        "depth {} -> {}",
        before.depth,
        after.depth
    );
    assert!(
        after.seg < before.seg,
        "seg {} -> {}",
        before.seg,
        after.seg
    );
    assert!(
        after.cos_matched > mid.cos_matched + 0.2,
        "matched cosine should rise from step {} ({}) to the end ({})",
        mid.step,
        mid.cos_matched,
        after.cos_matched
    );
    assert!(
        after.cos_matched > 0.9,
        "matched cosine {}",
        after.cos_matched
    );
    let gap = |s: &super::train::StepStats| s.cos_matched - s.cos_mismatched;
    assert!(gap(&before).abs() < 0.05, "initial gap {}", gap(&before));
    assert!(
        gap(&after) > 0.5,
        "matched {} vs mismatched {}",
        after.cos_matched,
        after.cos_mismatched
    );

    // The probe: the trained latent tells where the platform below is, far better than the
    // training mean and than an untrained encoder's latent.
    let rig = envsim::camera::CameraRig::new(&cfg.env.camera);
    let mut renderer = renderer::Renderer::new(&cfg.renderer, &rig).unwrap();
    let meta = super::EncoderMeta {
        model: cfg.model.clone(),
        dims: dims(&cfg),
        steps,
        dataset_seed: cfg.dataset.seed,
    };
    let mut trained = super::FrozenEncoder::new(trainer.model.encoder.clone(), meta);
    let plain = crate::rl::device::plain_device(Default::default()).unwrap();
    let mut untrained = super::FrozenEncoder::untrained(&cfg.model, dims(&cfg), &plain);
    let p_trained = super::probe::probe(&cfg, &mut trained, &mut renderer).unwrap();
    let p_untrained = super::probe::probe(&cfg, &mut untrained, &mut renderer).unwrap();
    eprintln!("probe trained {p_trained:?}\nprobe untrained {p_untrained:?}");
    let rmse = |p: &super::probe::ProbeReport| p.latent.position_rmse_m;
    assert!(
        rmse(&p_trained) < 0.8 * p_trained.mean_predictor.position_rmse_m,
        "{p_trained:?}"
    );
    assert!(rmse(&p_trained) < rmse(&p_untrained), "{p_untrained:?}");
}

#[test]
fn checkpoints_resume_exactly() {
    let cfg = tiny_config(8);
    let records = Arc::new(Records::open(shared_dataset()).unwrap());
    let dims = records.manifest.dims;
    let device = crate::rl::device::training_device(Default::default(), 0).unwrap();
    let batches: Vec<_> = (0..4)
        .map(|k| {
            records
                .batch(
                    &batch_indices(80, 8, 2, k),
                    &cfg.renderer.noise,
                    k,
                    cfg.model.depth_max_m,
                )
                .unwrap()
        })
        .collect();
    let mut straight = Trainer::new(&cfg.model, &cfg.train, dims, &device);
    let full: Vec<f32> = batches.iter().map(|b| straight.step(b).total).collect();
    let dir = temp("ckpt");
    let mut first = Trainer::new(&cfg.model, &cfg.train, dims, &device);
    first.step(&batches[0]);
    first.step(&batches[1]);
    first.save_checkpoint(&Store::new(&dir)).unwrap();
    let mut resumed = Trainer::new(&cfg.model, &cfg.train, dims, &device);
    assert_eq!(resumed.load_latest(&Store::new(&dir)).unwrap(), Some(2));
    let tail: Vec<f32> = batches[2..].iter().map(|b| resumed.step(b).total).collect();
    assert_eq!(
        tail,
        full[2..],
        "resumed losses equal the uninterrupted run's"
    );
    let (low, _, _) = batch_tensors(&batches[3], &device.clone().inner());
    let a = straight
        .model
        .valid()
        .encoder
        .forward(low.clone())
        .0
        .into_data();
    let b = resumed.model.valid().encoder.forward(low).0.into_data();
    assert_eq!(a, b);
    std::fs::remove_dir_all(dir).unwrap();
}

/// The pose term: without `w_pose` the model has no head and the paper's loss is untouched
/// (the same paper terms, no pose figure); with it, the head learns the platform's pose from the
/// latent on the poses over a platform.
#[test]
fn the_pose_term_trains_a_head_on_the_poses_over_a_platform() {
    let cfg = tiny_config(8);
    let mut posed = cfg.clone();
    posed.model.w_pose = 20.0;
    posed.validate().unwrap();
    let records = Arc::new(Records::open(shared_dataset()).unwrap());
    let device = crate::rl::device::training_device(Default::default(), 0).unwrap();
    let dims = records.manifest.dims;
    let plain = Trainer::new(&cfg.model, &cfg.train, dims, &device);
    let labels = dataset::PoseLabels::new(&posed);
    let mut trainer =
        Trainer::new(&posed.model, &posed.train, dims, &device).with_pose_labels(labels.clone());
    assert!(plain.model.pose.is_none() && trainer.model.pose.is_some());
    let ids: Vec<(u32, u32)> = (0..8).flat_map(|s| (0..10).map(move |p| (s, p))).collect();
    let over = labels.of(&ids).iter().filter(|l| l.is_some()).count();
    assert!(
        (20..=70).contains(&over),
        "{over} of 80 poses over a platform"
    );
    let eval_idx: Vec<usize> = (0..16).map(|i| i * 5).collect();
    let eval = records
        .batch(&eval_idx, &cfg.renderer.noise, 77, cfg.model.depth_max_m)
        .unwrap();
    let (untouched, before) = (plain.evaluate(&eval), trainer.evaluate(&eval));
    assert_eq!(untouched.pose, None);
    let paper_terms = |s: &super::train::StepStats| {
        [
            s.gray,
            s.depth,
            s.seg,
            s.kl,
            s.sim,
            s.cos_matched,
            s.cos_mismatched,
        ]
    };
    assert_eq!(
        paper_terms(&untouched),
        paper_terms(&before),
        "the head is drawn after every other weight, so the rest of the model is the same"
    );
    let before = before
        .pose
        .expect("the eval batch holds poses over a platform");
    let loader = training_loader(records, &cfg);
    for _ in 0..300 {
        trainer.step(&loader.next_batch().unwrap());
    }
    let after = trainer.evaluate(&eval).pose.unwrap();
    eprintln!("pose term {before} -> {after}");
    assert!(after < 0.5 * before, "pose term {before} -> {after}");
}

#[test]
fn a_pose_over_a_platform_centre_aligned_with_it_is_labelled_so() {
    let cfg = tiny_config(1);
    let (scene, _) = dataset::scene_and_poses(&cfg, 0);
    let p = scene.platforms[0];
    let pose = envsim::math::UavPose {
        position: envsim::math::Vec3::new(p.center.x, p.center.y, p.height + 1.5),
        yaw: p.yaw,
    };
    let l = dataset::pose_label(&scene, &pose, 1.0).expect("over the platform");
    let want = [0.0, 0.0, 1.5, 1.0, 0.0];
    assert!(
        l.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-4),
        "{l:?}"
    );
    let far = envsim::math::UavPose {
        position: envsim::math::Vec3::new(100.0, 100.0, 2.0),
        yaw: 0.0,
    };
    assert!(dataset::pose_label(&scene, &far, 1.0).is_none());
    let in_decimetres = dataset::pose_label(&scene, &pose, 0.1).unwrap();
    assert!((in_decimetres[2] - 15.0).abs() < 1e-3, "{in_decimetres:?}");
}
