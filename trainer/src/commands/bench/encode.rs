//! `trainer bench encode`: the perception step of the policy loop, on this machine. A batch is
//! one vector step of `--envs` envs (24: 48 views): render both low-fidelity cameras of every
//! env (each env in its own random scene, a fresh random pose per batch), then encode all views
//! in one batched forward of the frozen encoder to the mean latents. Reports encoder
//! milliseconds per batch and views per second, and transitions per second with rendering
//! included (rendering and encoding run one after the other, as in the loop). Median of
//! `--repeats` timed runs. Every batch is also encoded through burn's forward pass (the fast
//! path's reference), timed apart and left out of the other figures, so that one run measures
//! the ratio of the two.

use super::BatchRuns;
use crate::perception::PerceptionConfig;
use crate::perception::config::Dims;
use crate::perception::encoder::FrozenEncoder;
use envsim::camera::{CameraRig, CameraRigConfig};
use envsim::scene::{Scene, SceneConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use renderer::{EnvView, Fidelity, ImageBatch, Renderer, RendererConfig};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Serialize)]
struct Report {
    /// Views encoded per second (encoder only).
    views_per_s: f64,
    /// Env transitions per second, rendering plus encoding (`envs` per batch).
    transitions_per_s: f64,
    /// Encoder milliseconds per batch of `views_per_batch` views.
    encode_ms_per_batch: f64,
    /// The same batches through burn's forward pass, milliseconds per batch.
    burn_encode_ms_per_batch: f64,
    /// `burn_encode_ms_per_batch / encode_ms_per_batch`.
    burn_over_fast: f64,
    /// Rendering milliseconds per batch (low fidelity, readback included).
    render_ms_per_batch: f64,
    views_per_batch: usize,
    envs: usize,
    batches_per_run: u32,
    runs_transitions_per_s: Vec<f64>,
    encoder: String,
    stem_filters: usize,
    block_filters: [usize; 3],
    adapter: String,
    threads: usize,
    cpus: usize,
}

/// The encoder to time: an exported one, or an untrained one of a perception config's
/// `[model]` and `[env.camera]` (the cost does not depend on the weights).
#[derive(Debug, Clone)]
pub enum EncoderChoice {
    Exported(PathBuf),
    Untrained(Box<PerceptionConfig>),
}

/// `trainer bench encode`.
pub fn run(args: BatchRuns, encoder: &EncoderChoice, json: bool) -> anyhow::Result<()> {
    args.check()?;
    let device =
        crate::rl::device::plain_device(Default::default()).map_err(crate::error::bad_input)?;
    let mut enc = match encoder {
        EncoderChoice::Exported(dir) => FrozenEncoder::load(dir, &device)?,
        EncoderChoice::Untrained(cfg) => {
            let rig = CameraRig::new(&cfg.env.camera);
            FrozenEncoder::untrained(&cfg.model, Dims::of(&rig), &device)
        }
    };
    let d = enc.meta.dims;
    let cam_cfg = CameraRigConfig {
        width: d.cam_width as u32,
        height: d.cam_height as u32,
        target_width: d.target_width as u32,
        target_height: d.target_height as u32,
        ..CameraRigConfig::default()
    };
    let rig = CameraRig::new(&cam_cfg);
    let mut r = Renderer::new(&RendererConfig::default(), &rig)?;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let scene_cfg = SceneConfig::default();
    let scenes: Vec<Scene> = (0..args.envs)
        .map(|_| scene_cfg.generate(&mut rng))
        .collect();
    let mut cams = ImageBatch::zeros(0, 0, 0);
    // Seconds of one batch: rendering, the encoder, burn's forward pass.
    let mut step =
        |rng: &mut ChaCha8Rng, enc: &mut FrozenEncoder| -> anyhow::Result<(f64, f64, f64)> {
            let views: Vec<EnvView> = scenes
                .iter()
                .enumerate()
                .map(|(i, scene)| EnvView {
                    scene,
                    pose: super::random_pose(rng),
                    appearance_seed: i as u64,
                })
                .collect();
            let t = Instant::now();
            r.render_cameras_into(&views, Fidelity::Low, &mut cams)?;
            let t_render = t.elapsed().as_secs_f64();
            let t = Instant::now();
            std::hint::black_box(enc.encode(&cams)?);
            let t_encode = t.elapsed().as_secs_f64();
            let t = Instant::now();
            std::hint::black_box(enc.encode_burn(&cams)?);
            Ok((t_render, t_encode, t.elapsed().as_secs_f64()))
        };
    for _ in 0..3 {
        step(&mut rng, &mut enc)?;
    }
    let (mut rates, mut render_s, mut encode_s, mut burn_s) = (Vec::new(), 0.0, 0.0, 0.0);
    for _ in 0..args.repeats {
        let (t, mut burn_run) = (Instant::now(), 0.0);
        for _ in 0..args.batches {
            let (a, b, c) = step(&mut rng, &mut enc)?;
            render_s += a;
            encode_s += b;
            burn_run += c;
        }
        burn_s += burn_run;
        let loop_s = t.elapsed().as_secs_f64() - burn_run;
        rates.push((args.envs as f64 * args.batches as f64) / loop_s);
    }
    let n = (args.repeats * args.batches) as f64;
    let views = 2 * args.envs;
    let encode_ms = 1e3 * encode_s / n;
    let burn_ms = 1e3 * burn_s / n;
    let report = Report {
        views_per_s: views as f64 / (encode_s / n),
        transitions_per_s: super::median(&rates),
        encode_ms_per_batch: encode_ms,
        burn_encode_ms_per_batch: burn_ms,
        burn_over_fast: burn_ms / encode_ms,
        render_ms_per_batch: 1e3 * render_s / n,
        views_per_batch: views,
        envs: args.envs,
        batches_per_run: args.batches,
        runs_transitions_per_s: rates,
        encoder: match encoder {
            EncoderChoice::Exported(p) => p.display().to_string(),
            EncoderChoice::Untrained(_) => "untrained".into(),
        },
        stem_filters: enc.meta.model.stem_filters,
        block_filters: enc.meta.model.block_filters,
        adapter: r.adapter().name.clone(),
        threads: rayon::current_num_threads(),
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    eprintln!(
        "encode: {} envs = {} views per batch; encoder {:.2} ms per batch ({:.0} views/s), burn's forward {:.1} ms ({:.1}x); render {:.1} ms; {:.0} transitions/s with rendering (median of {})",
        args.envs,
        views,
        report.encode_ms_per_batch,
        report.views_per_s,
        report.burn_encode_ms_per_batch,
        report.burn_over_fast,
        report.render_ms_per_batch,
        report.transitions_per_s,
        args.repeats
    );
    if json {
        crate::output::print_json_line(&report)?;
    }
    Ok(())
}
