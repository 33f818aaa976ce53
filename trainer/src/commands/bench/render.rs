//! `trainer bench render`: camera views per second of the renderer, readback and unpacking
//! into the `[view, channel, h, w]` buffer included. A batch is one vector step: both cameras
//! of `--envs` envs (24 envs: 48 views), each env in its own random scene with a fresh random
//! pose per batch, as in training. Reports the median of `--repeats` timed runs per mode, the
//! time per stage, and the combined-view (CM-SVAE target) rate.

use super::BatchRuns;
use envsim::camera::{CameraRig, CameraRigConfig};
use envsim::math::UavPose;
use envsim::scene::{Scene, SceneConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use renderer::{EnvView, Fidelity, ImageBatch, Renderer, RendererConfig};
use serde::Serialize;
use std::time::Instant;

/// Figures of one mode.
#[derive(Serialize)]
struct ModeReport {
    views_per_s: f64,
    ms_per_batch: f64,
    runs_views_per_s: Vec<f64>,
    /// Mean milliseconds per batch of each stage (see `renderer::RenderStats`).
    upload_ms: f64,
    gpu_ms: f64,
    unpack_ms: f64,
    /// Process CPU time (all threads, the software rasteriser's included) per batch, ms; `null`
    /// where `/proc/self/stat` is unavailable. Independent of other load on the machine.
    cpu_ms_per_batch: Option<f64>,
}

#[derive(Serialize)]
struct Report {
    /// Low-fidelity views per second: the mode of every training step.
    views_per_s: f64,
    /// Low-fidelity milliseconds per batch of `views_per_batch` views.
    ms_per_batch: f64,
    views_per_batch: usize,
    envs: usize,
    batches_per_run: u32,
    low: ModeReport,
    high: ModeReport,
    /// Combined views (210 x 140, 22 camera rows each) per second, low fidelity.
    combined_per_s: f64,
    adapter: String,
    backend: String,
    device_type: String,
    cpus: usize,
}

/// User plus system CPU time of this process, seconds (Linux), all threads.
fn process_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // USER_HZ is 100 on every Linux platform Rust targets.
    Some(ticks / 100.0)
}

/// Batches of poses for one timed run, drawn before the clock starts.
fn pose_batches(rng: &mut ChaCha8Rng, envs: usize, batches: u32) -> Vec<Vec<UavPose>> {
    (0..batches)
        .map(|_| (0..envs).map(|_| super::random_pose(rng)).collect())
        .collect()
}

fn views<'a>(scenes: &'a [Scene], poses: &[UavPose]) -> Vec<EnvView<'a>> {
    scenes
        .iter()
        .zip(poses)
        .enumerate()
        .map(|(i, (scene, pose))| EnvView {
            scene,
            pose: *pose,
            appearance_seed: i as u64,
        })
        .collect()
}

fn bench_mode(
    r: &mut Renderer,
    scenes: &[Scene],
    rng: &mut ChaCha8Rng,
    args: BatchRuns,
    fidelity: Fidelity,
) -> anyhow::Result<ModeReport> {
    let views_per_batch = 2 * scenes.len();
    // One output batch reused across steps, as a training loop does.
    let mut out = ImageBatch::zeros(0, 0, 0);
    for poses in pose_batches(rng, scenes.len(), 5) {
        r.render_cameras_into(&views(scenes, &poses), fidelity, &mut out)?;
    }
    let (mut rates, mut stages) = (Vec::new(), [0.0f64; 3]);
    let cpu0 = process_cpu_s();
    for _ in 0..args.repeats {
        let batches = pose_batches(rng, scenes.len(), args.batches);
        let t = Instant::now();
        for poses in &batches {
            r.render_cameras_into(&views(scenes, poses), fidelity, &mut out)?;
            std::hint::black_box(&out);
            let s = r.last_stats();
            stages[0] += s.upload_ms;
            stages[1] += s.gpu_ms;
            stages[2] += s.unpack_ms;
        }
        rates.push(views_per_batch as f64 * args.batches as f64 / t.elapsed().as_secs_f64());
    }
    let n = (args.repeats * args.batches) as f64;
    // Includes drawing the poses, which is negligible next to rendering.
    let cpu_ms_per_batch = cpu0.zip(process_cpu_s()).map(|(a, b)| 1e3 * (b - a) / n);
    let median = super::median(&rates);
    Ok(ModeReport {
        views_per_s: median,
        ms_per_batch: 1e3 * views_per_batch as f64 / median,
        runs_views_per_s: rates,
        upload_ms: stages[0] / n,
        gpu_ms: stages[1] / n,
        unpack_ms: stages[2] / n,
        cpu_ms_per_batch,
    })
}

/// `trainer bench render`.
pub fn run(args: BatchRuns, json: bool) -> anyhow::Result<()> {
    args.check()?;
    let rig = CameraRig::new(&CameraRigConfig::default());
    let mut r = Renderer::new(&RendererConfig::default(), &rig)?;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let scene_cfg = SceneConfig::default();
    let scenes: Vec<Scene> = (0..args.envs)
        .map(|_| scene_cfg.generate(&mut rng))
        .collect();
    let adapter = r.adapter().clone();
    eprintln!(
        "renderer: {} ({}, {}); {} envs = {} views per batch",
        adapter.name,
        adapter.backend,
        adapter.device_type,
        args.envs,
        2 * args.envs
    );
    let low = bench_mode(&mut r, &scenes, &mut rng, args, Fidelity::Low)?;
    let high = bench_mode(&mut r, &scenes, &mut rng, args, Fidelity::High)?;
    let combined_batches = pose_batches(&mut rng, scenes.len(), args.batches.div_ceil(4));
    let mut combined = ImageBatch::zeros(0, 0, 0);
    let t = Instant::now();
    for poses in &combined_batches {
        r.render_combined_into(&views(&scenes, poses), Fidelity::Low, &mut combined)?;
        std::hint::black_box(&combined);
    }
    let combined_per_s = (args.envs * combined_batches.len()) as f64 / t.elapsed().as_secs_f64();
    for (name, m) in [("low ", &low), ("high", &high)] {
        eprintln!(
            "  {name}: {:7.0} views/s, {:6.2} ms per batch (upload {:.2}, draw+readback {:.2}, unpack {:.2} ms; median of {}); {} CPU-ms per batch",
            m.views_per_s,
            m.ms_per_batch,
            m.upload_ms,
            m.gpu_ms,
            m.unpack_ms,
            args.repeats,
            m.cpu_ms_per_batch.map_or("?".into(), |c| format!("{c:.1}"))
        );
    }
    eprintln!("  combined views (low fidelity, 210 x 140 each): {combined_per_s:.0} per s");
    let report = Report {
        views_per_s: low.views_per_s,
        ms_per_batch: low.ms_per_batch,
        views_per_batch: 2 * args.envs,
        envs: args.envs,
        batches_per_run: args.batches,
        low,
        high,
        combined_per_s,
        adapter: adapter.name,
        backend: adapter.backend,
        device_type: adapter.device_type,
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    if json {
        crate::output::print_json_line(&report)?;
    }
    Ok(())
}
