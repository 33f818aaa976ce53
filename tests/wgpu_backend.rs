//! The learners on burn's `wgpu` backend, checked against the `flex` CPU backend.
//!
//! Built only with `--features wgpu` (the `[[test]]` entry's `required-features`). On a machine
//! without a GPU it runs on Mesa's lavapipe (Vulkan on the CPU, installed by `scripts/setup`),
//! which is what CI does: `cargo test --release -p trainer --features wgpu --test wgpu_backend`.
//!
//! Each test builds the same learner from the same seed on both backends (the weights come from
//! the learner's own seeded RNG, so they start bit-identical: checked), trains it on the same
//! fixed mini-batches, and compares every loss and every parameter.
//!
//! The fused LSTM op exists for flex only; on wgpu the Temporal-Encoder falls back to its
//! composed path (`TemporalEncoder::forward_composed`: one input projection, then one
//! `[B, H] x [H, 4H]` matmul and burn's element-wise sigmoid/tanh per lag). The flex side keeps
//! the default (fused), so the comparison covers the fallback as a user gets it.
//!
//! Tolerances: both sides compute in f32, but the GPU kernels sum in another order (tiled
//! matmuls, tree reductions) and use their own `exp`/`tanh`, so results agree to rounding, not
//! bit for bit; the flex-composed run beside the flex-fused one shows the size of such
//! differences on one backend. Rounding of ~1e-7 relative per op grows through the LSTM's lags
//! and the backward pass, and Adam divides each gradient by its RMS plus epsilon (burn's 1e-5),
//! so a gradient error `d` moves a weight by at most `lr d / 1e-5 = 100 d` per step: for
//! gradients of order 1 and a few ulps of error, up to ~1e-5 per step. Losses must agree to
//! 1e-4 relative (absolute below 1) and parameters to 1e-4 absolute: above that worst case,
//! two to three orders above the differences measured on lavapipe, and an order below one Adam
//! step (lr 1e-3), so a wrong op, a missed update or a dropped gradient fails (a 5 % change of
//! the learning rate on one side fails by about 10x).

use std::io::Write as _;
use std::time::Instant;

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use trainer::perception::config::Dims;
use trainer::perception::config::{CmSvaeConfig, TrainConfig};
use trainer::perception::dataset::Batch as ImageBatch;
use trainer::perception::train::{StepStats, Trainer};
use trainer::rl::device::{DeviceKind, training_device};
use trainer::rl::fused_lstm;
use trainer::rl::replay::HostBatch;
use trainer::rl::shared_td3::{LearnerConfig, SharedTd3, SharedTd3Config, UpdateStats, Variant};

/// Losses: relative difference allowed (see the module docs).
const LOSS_REL_TOL: f32 = 1e-4;
/// Parameters: absolute difference allowed (see the module docs).
const PARAM_ABS_TOL: f32 = 1e-4;

/// A line on the terminal, past the test harness's output capture (the measured differences
/// belong in CI's log).
fn report(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// `|a - b|` relative to the larger magnitude, or absolute where both are below 1: some
/// figures are differences of nearly equal numbers (`1 - cos` of two close latents, a batch
/// mean of Q-values around zero), exact only to the rounding of the larger terms.
fn rel(a: f32, b: f32) -> f32 {
    (a - b).abs() / a.abs().max(b.abs()).max(1.0)
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "parameter counts differ");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The adapters wgpu finds on Vulkan and GL (burn takes the first graphics API that has a GPU,
/// else the first with any adapter: lavapipe on Vulkan here), named for the log. Fails when
/// there is none, saying what to install.
fn adapters() -> String {
    use burn::backend::wgpu::wgpu;
    let backends = wgpu::Backends::VULKAN | wgpu::Backends::GL;
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    let instance = wgpu::Instance::new(desc);
    // Native adapter enumeration completes without waiting: poll the future once.
    let mut future = std::pin::pin!(instance.enumerate_adapters(backends));
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    let std::task::Poll::Ready(found) = future.as_mut().poll(&mut cx) else {
        panic!("wgpu's adapter enumeration did not complete");
    };
    assert!(
        !found.is_empty(),
        "no wgpu adapter: install Mesa's lavapipe (`scripts/setup`: mesa-vulkan-drivers libvulkan1)"
    );
    let names: Vec<String> = found
        .iter()
        .map(|a| {
            let i = a.get_info();
            format!("{} ({:?}, {:?})", i.name, i.device_type, i.backend)
        })
        .collect();
    names.join(", ")
}

/// The wgpu autodiff device, or a failure that says what is missing.
fn wgpu_device(seed: u64) -> Device {
    static ADAPTERS: std::sync::Once = std::sync::Once::new();
    ADAPTERS.call_once(|| report(&format!("wgpu adapters: {}", adapters())));
    let device = training_device(DeviceKind::Wgpu, seed).expect("built with --features wgpu");
    assert!(
        !fused_lstm::supported(&device),
        "the fused LSTM op is flex-only; wgpu must take the composed path"
    );
    device
}

fn flex_device(seed: u64) -> Device {
    let device = training_device(DeviceKind::Flex, seed).unwrap();
    assert!(fused_lstm::supported(&device));
    device
}

/// A small learner with envsim's observation dims: LSTM 16, MLPs 32 x 32, 6 lags, batch 16.
fn learner_config(variant: Variant, fused_lstm: bool) -> SharedTd3Config {
    SharedTd3Config::new()
        .with_learner(LearnerConfig {
            variant,
            d_hidden: 16,
            hidden: [32, 32],
            seq_len: 6,
            batch_size: 16,
            fused_lstm,
            ..LearnerConfig::default()
        })
        .with_seed(7)
}

/// `iterations` updates on fixed synthetic mini-batches; the stats of each and the final
/// parameters (online and target networks).
fn train_learner(
    config: &SharedTd3Config,
    device: &Device,
    iterations: u64,
) -> (Vec<f32>, Vec<UpdateStats>, Vec<f32>) {
    let rc = config.replay_config(1, 2);
    let mut learner = SharedTd3::new(config.clone(), device);
    let initial = learner.parameters();
    let stats = (0..iterations)
        .map(|k| {
            let batch = HostBatch::synthetic(&rc, config.learner.batch_size, 100 + k);
            learner.update(&batch.to_device(&rc, device))
        })
        .collect();
    (initial, stats, learner.parameters())
}

/// The largest relative difference between two runs' losses, checking that both ran the same
/// steps.
fn stats_diff(a: &[UpdateStats], b: &[UpdateStats]) -> f32 {
    let mut worst = 0.0f32;
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.iteration, y.iteration);
        assert_eq!(x.decoder_loss.is_some(), y.decoder_loss.is_some());
        assert_eq!(x.actor_loss.is_some(), y.actor_loss.is_some());
        let pairs = [
            (x.critic_loss, y.critic_loss),
            (x.q1_mean, y.q1_mean),
            (x.decoder_loss.unwrap_or(0.0), y.decoder_loss.unwrap_or(0.0)),
            (x.actor_loss.unwrap_or(0.0), y.actor_loss.unwrap_or(0.0)),
        ];
        let groups = x.decoder_group_losses.iter().zip(&y.decoder_group_losses);
        for (p, q) in pairs.into_iter().chain(groups.map(|(p, q)| (*p, *q))) {
            assert!(p.is_finite() && q.is_finite(), "non-finite loss");
            worst = worst.max(rel(p, q));
        }
    }
    worst
}

/// Four iterations (two with the actor step and the soft target updates) of each variant.
#[test]
fn shared_td3_iterations_on_wgpu_match_flex() {
    const ITERATIONS: u64 = 4;
    let seed = 7;
    for variant in Variant::ALL {
        let t0 = Instant::now();
        let (init_wgpu, stats_wgpu, params_wgpu) = train_learner(
            &learner_config(variant, true),
            &wgpu_device(seed),
            ITERATIONS,
        );
        let wgpu_s = t0.elapsed().as_secs_f64();
        let (init_flex, stats_flex, params_flex) = train_learner(
            &learner_config(variant, true),
            &flex_device(seed),
            ITERATIONS,
        );
        let (_, stats_composed, params_composed) = train_learner(
            &learner_config(variant, false),
            &flex_device(seed),
            ITERATIONS,
        );

        let name = variant.name();
        assert_eq!(init_wgpu, init_flex, "{name}: initial parameters differ");
        assert_eq!(stats_wgpu.len() as u64, ITERATIONS);
        let moved = max_abs_diff(&params_flex, &init_flex);
        let loss = stats_diff(&stats_wgpu, &stats_flex);
        let param = max_abs_diff(&params_wgpu, &params_flex);
        let loss_composed = stats_diff(&stats_composed, &stats_flex);
        let param_composed = max_abs_diff(&params_composed, &params_flex);
        report(&format!(
            "{name}, {ITERATIONS} iterations, {} parameters: wgpu vs flex: losses {loss:.1e}, \
             parameters {param:.1e} (flex composed vs fused: {loss_composed:.1e}, \
             {param_composed:.1e}; largest parameter move {moved:.1e}); wgpu run {wgpu_s:.1} s",
            init_flex.len()
        ));
        assert!(
            moved > 10.0 * PARAM_ABS_TOL,
            "{name}: training moved nothing"
        );
        assert!(
            loss <= LOSS_REL_TOL,
            "{name}: losses differ by {loss:.2e} relative (tolerance {LOSS_REL_TOL:.0e})"
        );
        assert!(
            param <= PARAM_ABS_TOL,
            "{name}: parameters differ by {param:.2e} (tolerance {PARAM_ABS_TOL:.0e})"
        );
    }
}

/// Collects every float parameter of a module, flattened, in traversal order.
struct Values(Vec<f32>);

impl ModuleVisitor for Values {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let v = param.val().into_data().convert::<f32>();
        self.0
            .extend(v.try_to_vec::<f32>().expect("f32 parameters"));
    }
}

fn values<M: Module>(module: &M) -> Vec<f32> {
    let mut v = Values(Vec::new());
    module.visit(&mut v);
    v.0
}

/// A tiny CM-SVAE (DroNet widths 4 / 4-4-4, two decoder stages on 16 x 8 targets) and a
/// batch of two poses of seeded random images.
fn cm_svae(device: &Device) -> (Trainer, ImageBatch) {
    let model = CmSvaeConfig {
        stem_filters: 4,
        block_filters: [4, 4, 4],
        encoder_hidden: 8,
        decoder_channels: 4,
        decoder_stages: 2,
        seed: 3,
        ..CmSvaeConfig::default()
    };
    let dims = Dims {
        cam_width: 64,
        cam_height: 32,
        target_width: 16,
        target_height: 8,
    };
    let train = TrainConfig {
        seed: 5,
        ..TrainConfig::default()
    };
    let poses = 2;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let views = 2 * poses * 2 * dims.cam_width * dims.cam_height;
    let mut image = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(0.0..1.0)).collect() };
    let (low, high) = (image(views), image(views));
    let plane = dims.target_width * dims.target_height;
    let mut targets = image(poses * 3 * plane);
    for pose in 0..poses {
        // The segmentation plane is 0/1.
        for v in &mut targets[(pose * 3 + 2) * plane..(pose * 3 + 3) * plane] {
            *v = if *v > 0.5 { 1.0 } else { 0.0 };
        }
    }
    let batch = ImageBatch {
        poses,
        dims,
        low,
        high,
        targets,
        ids: vec![(0, 0), (0, 1)],
    };
    (Trainer::new(&model, &train, dims, device), batch)
}

fn step_values(s: &StepStats) -> [f32; 8] {
    [
        s.total,
        s.gray,
        s.depth,
        s.seg,
        s.kl,
        s.sim,
        s.cos_matched,
        s.cos_mismatched,
    ]
}

#[test]
fn cm_svae_steps_on_wgpu_match_flex() {
    const STEPS: usize = 2;
    let run = |device: Device| {
        let (mut trainer, batch) = cm_svae(&device);
        let initial = values(&trainer.model);
        let stats: Vec<StepStats> = (0..STEPS).map(|_| trainer.step(&batch)).collect();
        (initial, stats, values(&trainer.model))
    };
    let t0 = Instant::now();
    let (init_wgpu, stats_wgpu, params_wgpu) = run(wgpu_device(0));
    let wgpu_s = t0.elapsed().as_secs_f64();
    let (init_flex, stats_flex, params_flex) = run(flex_device(0));

    assert_eq!(
        init_wgpu, init_flex,
        "initial parameters must be bit-identical"
    );
    let mut loss = 0.0f32;
    for (a, b) in stats_wgpu.iter().zip(&stats_flex) {
        assert_eq!(a.step, b.step);
        for (p, q) in step_values(a).into_iter().zip(step_values(b)) {
            assert!(p.is_finite() && q.is_finite(), "non-finite loss term");
            loss = loss.max(rel(p, q));
        }
    }
    let moved = max_abs_diff(&params_flex, &init_flex);
    let param = max_abs_diff(&params_wgpu, &params_flex);
    report(&format!(
        "cm-svae, {STEPS} steps, {} parameters: wgpu vs flex: losses {loss:.1e}, parameters \
         {param:.1e} (largest parameter move {moved:.1e}); wgpu run {wgpu_s:.1} s",
        init_flex.len()
    ));
    assert!(moved > 10.0 * PARAM_ABS_TOL, "training moved nothing");
    assert!(
        loss <= LOSS_REL_TOL,
        "loss terms differ by {loss:.2e} relative (tolerance {LOSS_REL_TOL:.0e})"
    );
    assert!(
        param <= PARAM_ABS_TOL,
        "parameters differ by {param:.2e} (tolerance {PARAM_ABS_TOL:.0e})"
    );
}
