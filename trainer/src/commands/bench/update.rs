//! `trainer bench update`: milliseconds per Shared-TD3 iteration for the three variants, with the
//! paper's layer sizes, on a fixed synthetic batch (replay sampling and upload are excluded).

use std::time::Instant;

use serde::Serialize;

use crate::rl::device::{DeviceKind, training_device};
use crate::rl::replay::HostBatch;
use crate::rl::shared_td3::{LearnerConfig, SharedTd3, SharedTd3Config, Variant};

#[derive(Debug, Serialize)]
struct SeqResult {
    seq_len: usize,
    shared_ms: f64,
    no_decoder_ms: f64,
    standard_ms: f64,
    shared_over_standard: f64,
    no_decoder_over_standard: f64,
    /// Process CPU ms per iteration (all threads), when measurable.
    shared_cpu_ms: Option<f64>,
    no_decoder_cpu_ms: Option<f64>,
    standard_cpu_ms: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Report {
    batch: usize,
    iters: usize,
    /// The LSTM that ran (`composed` on backends without the fused op).
    lstm: String,
    device: String,
    threads: usize,
    /// The first sequence length's figures (n = 50 by default).
    shared_ms: f64,
    no_decoder_ms: f64,
    standard_ms: f64,
    shared_over_standard: f64,
    no_decoder_over_standard: f64,
    results: Vec<SeqResult>,
}

/// This process's CPU time (user + system, all threads) in ms, from `/proc/self/stat` (Linux;
/// `None` elsewhere). Unlike wall time it does not grow when other processes share the cores.
fn process_cpu_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks * 10.0) // USER_HZ is 100 on Linux
}

/// Mean wall and CPU milliseconds per iteration of `variant`.
fn time_variant(
    variant: Variant,
    seq_len: usize,
    args: &UpdateBench,
    fused: bool,
    device: &burn::prelude::Device,
) -> (f64, Option<f64>) {
    let config = SharedTd3Config::new().with_learner(LearnerConfig {
        variant,
        seq_len,
        batch_size: args.batch,
        fused_lstm: fused,
        ..LearnerConfig::default()
    });
    let rc = config.replay_config(1, 2);
    let batch = HostBatch::synthetic(&rc, args.batch, 1).to_device(&rc, device);
    let mut learner = SharedTd3::new(config, device);
    for _ in 0..args.warmup {
        learner.update(&batch);
    }
    let cpu0 = process_cpu_ms();
    let start = Instant::now();
    for _ in 0..args.iters {
        learner.update(&batch);
    }
    let wall = start.elapsed().as_secs_f64() * 1e3 / args.iters as f64;
    let cpu = cpu0
        .zip(process_cpu_ms())
        .map(|(a, b)| (b - a) / args.iters as f64);
    (wall, cpu)
}

/// What `trainer bench update` times.
#[derive(Debug, Clone)]
pub struct UpdateBench {
    /// Timed iterations per variant and sequence length.
    pub iters: usize,
    /// Untimed iterations first.
    pub warmup: usize,
    pub batch: usize,
    pub seq_lens: Vec<usize>,
    /// `fused` or `composed` (asked for; the report names the one that ran).
    pub lstm: String,
    /// `flex`, `wgpu` or `cuda`.
    pub device: String,
    pub json: bool,
}

/// `trainer bench update`.
pub fn run(args: &UpdateBench) -> anyhow::Result<()> {
    use crate::error::bad_input;
    let fused = match args.lstm.as_str() {
        "fused" => true,
        "composed" => false,
        other => {
            return Err(bad_input(format!(
                "--lstm {other}: expected fused or composed"
            )));
        }
    };
    if args.iters == 0 || args.batch == 0 || args.seq_lens.is_empty() || args.seq_lens.contains(&0)
    {
        return Err(bad_input(
            "--iters, --batch and every --seq-lens value must be positive",
        ));
    }
    let kind: DeviceKind = args
        .device
        .parse()
        .map_err(|e: String| bad_input(format!("--device: {e}")))?;
    let device = training_device(kind, 0).map_err(|e| bad_input(format!("--device: {e}")))?;
    // The LSTM that runs: the fused op exists for flex only, other backends compose it.
    let lstm = if fused && !crate::rl::fused_lstm::supported(&device) {
        "composed"
    } else {
        args.lstm.as_str()
    };
    let threads = rayon::current_num_threads();
    eprintln!(
        "Shared-TD3 update: batch {}, LSTM 128 ({lstm}), MLPs 256x256, {} timed iterations, {} device, {threads} threads",
        args.batch, args.iters, args.device
    );
    eprintln!(
        "{:>4}  {:>12}  {:>12}  {:>12}  {:>15}  {:>19}",
        "n", "shared ms", "no-dec ms", "standard ms", "shared/standard", "no-dec/standard"
    );
    let mut results = Vec::new();
    for &n in &args.seq_lens {
        let (shared, shared_cpu) = time_variant(Variant::SharedTd3, n, args, fused, &device);
        let (no_dec, no_dec_cpu) =
            time_variant(Variant::NoTemporalDecoder, n, args, fused, &device);
        let (standard, standard_cpu) = time_variant(Variant::StandardTd3, n, args, fused, &device);
        let r = SeqResult {
            seq_len: n,
            shared_ms: shared,
            no_decoder_ms: no_dec,
            standard_ms: standard,
            shared_over_standard: shared / standard,
            no_decoder_over_standard: no_dec / standard,
            shared_cpu_ms: shared_cpu,
            no_decoder_cpu_ms: no_dec_cpu,
            standard_cpu_ms: standard_cpu,
        };
        eprintln!(
            "{:>4}  {:>12.2}  {:>12.2}  {:>12.2}  {:>15.2}  {:>19.2}",
            n,
            r.shared_ms,
            r.no_decoder_ms,
            r.standard_ms,
            r.shared_over_standard,
            r.no_decoder_over_standard
        );
        if let (Some(a), Some(b), Some(c)) =
            (r.shared_cpu_ms, r.no_decoder_cpu_ms, r.standard_cpu_ms)
        {
            eprintln!("      CPU ms (all threads): shared {a:.1}, no-dec {b:.1}, standard {c:.1}");
        }
        results.push(r);
    }
    eprintln!("paper (RTX-3090, n = 50): shared/standard 0.92, no-dec/standard 0.70");
    let first = &results[0];
    let report = Report {
        batch: args.batch,
        iters: args.iters,
        lstm: lstm.to_string(),
        device: args.device.clone(),
        threads,
        shared_ms: first.shared_ms,
        no_decoder_ms: first.no_decoder_ms,
        standard_ms: first.standard_ms,
        shared_over_standard: first.shared_over_standard,
        no_decoder_over_standard: first.no_decoder_over_standard,
        results,
    };
    if args.json {
        crate::output::print_json_line(&report)?;
    }
    Ok(())
}
