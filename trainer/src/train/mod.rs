//! The training server behind `trainer train` and `trainer resume`, in parts:
//! [`run_dir`] (the run directory's layout, its invocation record and lock), [`state`] (the
//! training state and its checkpoint), [`checkpoints`] (when to write them, which to resume
//! from), [`collector`] (one epoch of experience) behind [`background`] (the collector on this
//! thread or its own), [`health`] (NaN/inf checks), [`schedule`] (the loop over these parts),
//! [`bars`] and [`summary`] (progress and the end-of-segment figures). The curves it logs are
//! [`crate::metrics`]' records.
//!
//! # The loop (the paper's Policy module, Training)
//! Epoch `e` ([`collector`]): all envs fly one fresh mission each with a new pilot population,
//! the policy acting with OU noise of scale `sigma_e`; its transitions then enter the sequence
//! replay, and the learner runs `round(update_to_data * transitions)` Shared-TD3 iterations on
//! mini-batches of 64 ([`Mode::Synchronous`](config::Mode), the default: it is the paper's
//! schedule, so curves compare with the paper's figures). [`Mode::Overlapped`](config::Mode)
//! collects epoch `e + 1` on a second thread, with the policy as it was at the end of epoch
//! `e`, while the learner runs epoch `e`'s iterations; the data of epoch `e + 1` enters the
//! replay only when both are done. The ratio of updates to data is the same, and the result
//! does not depend on thread timing.
//!
//! # Determinism
//! Everything random is seeded from `run.seed`. A checkpoint holds the whole state between two
//! steps ([`state`]), so `trainer resume` continues exactly as the uninterrupted run would have,
//! on any thread count: no result depends on how work is split over the threads. A
//! checkpoint's `<step>` is the run's progress: transitions collected plus learner iterations,
//! so it grows with every checkpoint. The transitions include those the overlapped collector has
//! staged so far, which depends on timing: two runs of one seed hold the same state at the same
//! iteration but may name its checkpoint differently.
//!
//! # Stopping
//! SIGINT or SIGTERM: the step in progress finishes, a checkpoint is written, exit 0 (a second
//! SIGINT exits at once). SIGUSR1, a batch system's warning before a job's time limit, does
//! the same but ends with status `requeue` and exit code 75 (stopped for requeue), and so does
//! the batch job's end coming near ([`deadline`]). NaN or inf in a loss or a parameter stops
//! training with a diagnostic and writes no checkpoint, so the last good one stays the newest
//! ([`health`]).

pub mod background;
pub mod bars;
pub mod checkpoints;
pub mod collector;
pub mod config;
pub mod deadline;
pub mod health;
pub mod periodic;
pub mod run_dir;
pub mod schedule;
pub mod state;
pub mod summary;

use self::config::TrainConfig;
use self::run_dir::{Invocation, RunDir, RunLock};
use self::schedule::Segment;
use self::summary::Summary;
use crate::error::bad_input;
use crate::perception::encoder::FrozenEncoder;
use anyhow::Context;

/// A new run in `run` (which must not hold one), configured by `cfg` as `invocation` records,
/// trained to its end or until stopped.
pub fn start(run: &RunDir, cfg: TrainConfig, invocation: &Invocation) -> anyhow::Result<Summary> {
    begin(run, None, cfg, invocation, None)
}

/// [`start`] serving the live view of one training env on `live` (`trainer train --live`);
/// what is trained is the same.
pub fn start_live(
    run: &RunDir,
    cfg: TrainConfig,
    invocation: &Invocation,
    live: Option<std::net::SocketAddr>,
) -> anyhow::Result<Summary> {
    begin(run, None, cfg, invocation, live)
}

/// [`start`] in an existing directory whose lock the caller holds.
pub fn start_locked(
    run: &RunDir,
    lock: RunLock,
    cfg: TrainConfig,
    invocation: &Invocation,
) -> anyhow::Result<Summary> {
    begin(run, Some(lock), cfg, invocation, None)
}

fn begin(
    run: &RunDir,
    lock: Option<RunLock>,
    cfg: TrainConfig,
    invocation: &Invocation,
    live: Option<std::net::SocketAddr>,
) -> anyhow::Result<Summary> {
    let origin = invocation
        .config_file
        .as_ref()
        .map_or("<defaults>".to_string(), |p| p.display().to_string());
    let root = run.root();
    if run.holds_run() {
        return Err(bad_input(format!(
            "{} already holds a run; continue it with `trainer resume {}` or pick another --run-dir",
            root.display(),
            root.display()
        )));
    }
    // Check the encoder before creating anything.
    let plain = crate::rl::device::plain_device(Default::default()).map_err(bad_input)?;
    let encoder = FrozenEncoder::load(&cfg.perception.encoder, &plain).map_err(|e| {
        bad_input(format!(
            "config {origin}: field `perception.encoder`: {}: {e:#}",
            cfg.perception.encoder.display()
        ))
    })?;
    crate::runtime::check_encoder(&cfg.env, &encoder, &cfg.perception.encoder, &origin)?;
    // The live view's address is checked before anything is created.
    let live = match live {
        Some(addr) => {
            let shown = cfg.exploration.guide_envs.min(cfg.env.num_envs.max(1) - 1);
            let view = crate::viz::live::Live::start(addr, &cfg.env, shown)?;
            tracing::info!(
                "live view of env {shown} on ws://{} (Foxglove: open a connection, Foxglove WebSocket)",
                view.addr()
            );
            Some(view)
        }
        None => None,
    };
    let existed = root.exists();
    std::fs::create_dir_all(root)
        .with_context(|| format!("creating the run directory {}", root.display()))?;
    let lock = match lock {
        Some(lock) => lock,
        None => run.lock()?,
    };
    encoder
        .save(&run.encoder())
        .context("copying the encoder into the run directory")?;
    run.write_invocation(invocation)?;
    // The config goes last: its presence marks a complete run directory.
    run.write_config(&cfg)?;
    tracing::info!("new run in {}", root.display());
    let segment = match Segment::open(run, lock, cfg) {
        Ok(segment) => segment,
        Err(e) => {
            // Nothing ran: leave no half-made run behind (a retry can use the same directory).
            if !existed {
                let _ = std::fs::remove_dir_all(root);
            } else {
                let _ = std::fs::remove_file(run.config());
            }
            return Err(e);
        }
    };
    let mut segment = segment;
    if let Some(view) = live {
        segment.serve_live(view);
    }
    segment.run_to_end()
}

/// Continues the run in `run` from its newest valid checkpoint. `cfg` is its config with
/// `overrides` applied ([`RunDir::resumed_config`]); they are saved into the run directory.
pub fn resume(run: &RunDir, cfg: TrainConfig, overrides: &[String]) -> anyhow::Result<Summary> {
    resume_locked(run, run.lock()?, cfg, overrides)
}

/// [`resume`] with the run directory's lock, which the caller holds.
pub fn resume_locked(
    run: &RunDir,
    lock: RunLock,
    cfg: TrainConfig,
    overrides: &[String],
) -> anyhow::Result<Summary> {
    let mut segment = Segment::open(run, lock, cfg.clone())?;
    segment.resume_newest()?;
    // A resumed run only goes on: a shorter run.epochs or run.max_iterations than it has done
    // is refused before anything of the run changes.
    if let Err(e) = segment.check_not_past() {
        segment.discard();
        return Err(e);
    }
    if !overrides.is_empty() {
        run.write_config(&cfg)?;
        let mut inv = run.read_invocation().unwrap_or(Invocation {
            config_file: None,
            overrides: Vec::new(),
            created_unix_s: 0,
            resume_overrides: Vec::new(),
            threads: 0,
            resume_threads: Vec::new(),
            commit: None,
        });
        inv.resume_overrides.extend(overrides.iter().cloned());
        run.write_invocation(&inv)?;
        tracing::info!(
            "{} updated: {}",
            run.config().display(),
            overrides.join(" ")
        );
    }
    // Recorded, not warned about: the run continues bit for bit on any thread count.
    let threads = rayon::current_num_threads();
    if let Some(mut inv) = run.read_invocation()
        && inv.threads != 0
        && inv.threads != threads
        && !inv.resume_threads.contains(&threads)
    {
        inv.resume_threads.push(threads);
        run.write_invocation(&inv)?;
    }
    segment.run_to_end()
}
