//! The training server: `trainer train` and `trainer resume`.
//!
//! # The loop (paper: Policy module, Training)
//! Epoch `e` ([`collector`]): all envs fly one fresh mission each with a new pilot population,
//! the policy acting with OU noise of scale `sigma_e`; its transitions then enter the sequence
//! replay, and the learner runs `round(update_to_data * transitions)` Shared-TD3 iterations on
//! mini-batches of 64 ([`Mode::Synchronous`], the default: it is the paper's schedule, so curves
//! compare with the paper's figures). [`Mode::Overlapped`] collects epoch `e + 1` on a second
//! thread, with the policy as it was at the end of epoch `e`, while the learner runs epoch `e`'s
//! iterations; the data of epoch `e + 1` enters the replay only when both are done. The ratio of
//! updates to data is the same, and the result does not depend on thread timing.
//!
//! # The run directory
//! `config.toml` (the resolved config), `invocation.json` (the config file and `--set`
//! overrides that produced it), `encoder/` (a copy of the frozen encoder, so the run never
//! depends on files outside it), `checkpoints/<step>/` ([`crate::checkpoint`]: every network,
//! target, optimiser, the replay, the collector and env state, the counters), `logs/seg-NNNN.mcap`
//! (one per run segment). `<step>` is the run's progress: transitions collected plus learner
//! iterations, so it grows with every checkpoint.
//!
//! # Determinism
//! Everything random is seeded from `run.seed`. A checkpoint holds the whole state between two
//! steps, so `trainer resume` continues exactly as the uninterrupted run would have (same
//! thread count: burn's CPU kernels split work by thread).
//!
//! # Stopping
//! SIGINT or SIGTERM: the step in progress finishes, a checkpoint is written, exit 0 (a second
//! SIGINT exits at once). NaN or inf in a loss or a parameter stops training with a diagnostic
//! and writes no checkpoint, so the last good one stays the newest.

pub mod acting;
pub mod collector;
pub mod config;

use self::collector::{Collector, EpochStats};
use self::config::{Mode, TrainConfig};
use crate::checkpoint::Store;
use crate::error::bad_input;
use crate::mcaplog::Logger;
use crate::perception::encoder::FrozenEncoder;
use crate::rl::replay::SequenceReplay;
use crate::rl::shared_td3::{Policy, SharedTd3, UpdateStats};
use anyhow::Context;
use crossbeam::channel::{Receiver, RecvTimeoutError, Sender, unbounded};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const CONFIG_FILE: &str = "config.toml";
const INVOCATION_FILE: &str = "invocation.json";

/// How a run was configured (`invocation.json`).
#[derive(Debug, Serialize, Deserialize)]
struct Invocation {
    config_file: Option<PathBuf>,
    overrides: Vec<String>,
    created_unix_s: u64,
    /// `--set` overrides of later `trainer resume` calls, in order.
    #[serde(default)]
    resume_overrides: Vec<String>,
    /// Worker threads of the first segment: burn's CPU kernels split work by thread, so a
    /// resume with another count continues differently (validly, but not bit for bit).
    #[serde(default)]
    threads: usize,
}

/// Counters of the schedule (a checkpoint's `state.json`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Counters {
    /// The epoch the collector is on (or last finished).
    epoch: u64,
    /// The collector's epoch has finished and its transitions are in the replay.
    closed: bool,
    /// Iterations of the current update phase, and how many are done.
    budget: u64,
    done: u64,
    /// Transitions moved into the replay.
    total_transitions: u64,
    /// The fraction of an iteration owed after the last epoch (`update_to_data` not integral).
    #[serde(default)]
    budget_carry: f64,
}

/// Why the loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
enum Ending {
    Finished,
    Stopped,
}

/// The figures `train`/`resume` print.
#[derive(Serialize)]
struct Summary {
    status: Ending,
    run_dir: String,
    checkpoint: String,
    variant: &'static str,
    mode: &'static str,
    epochs_collected: u64,
    iterations: u64,
    transitions: u64,
    last_landing_success_rate: Option<f64>,
    last_inspection_success_rate: Option<f64>,
    collect_transitions_per_s: Option<f64>,
    update_iterations_per_s: Option<f64>,
    parameters_crc32: u32,
    replay_crc32: u32,
    segment: String,
}

/// `trainer train`: a new run.
/// `cfg` was resolved from `config_file` (if any) and `overrides`, which the run directory
/// records; `run_dir` defaults to `runs/<config file stem>`.
pub fn train(
    cfg: TrainConfig,
    config_file: Option<&Path>,
    overrides: &[String],
    run_dir: Option<&Path>,
    json: bool,
) -> anyhow::Result<()> {
    let origin = config_file.map_or("<defaults>".to_string(), |p| p.display().to_string());
    let run_dir = run_dir.map(Path::to_path_buf).unwrap_or_else(|| {
        let stem = config_file
            .and_then(|p| p.file_stem())
            .map_or("default".into(), |s| s.to_string_lossy().into_owned());
        PathBuf::from("runs").join(stem)
    });
    if run_dir.join(CONFIG_FILE).exists() {
        return Err(bad_input(format!(
            "{} already holds a run; continue it with `trainer resume {}` or pick another --run-dir",
            run_dir.display(),
            run_dir.display()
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
    check_encoder(&cfg, &encoder, &origin)?;
    let existed = run_dir.exists();
    std::fs::create_dir_all(&run_dir)
        .with_context(|| format!("creating the run directory {}", run_dir.display()))?;
    let lock = lock_run_dir(&run_dir)?;
    encoder
        .save(&run_dir.join("encoder"))
        .context("copying the encoder into the run directory")?;
    let inv = Invocation {
        config_file: config_file.map(Path::to_path_buf),
        overrides: overrides.to_vec(),
        created_unix_s: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
        resume_overrides: Vec::new(),
        threads: rayon::current_num_threads(),
    };
    crate::fsio::write_atomic(
        &run_dir.join(INVOCATION_FILE),
        serde_json::to_string_pretty(&inv)?.as_bytes(),
    )?;
    // The config goes last: its presence marks a complete run directory.
    crate::fsio::write_atomic(
        &run_dir.join(CONFIG_FILE),
        toml::to_string(&cfg)?.as_bytes(),
    )?;
    tracing::info!("new run in {}", run_dir.display());
    let run = match Run::open(&run_dir, cfg, lock) {
        Ok(run) => run,
        Err(e) => {
            // Nothing ran: leave no half-made run behind (a retry can use the same directory).
            if !existed {
                let _ = std::fs::remove_dir_all(&run_dir);
            } else {
                let _ = std::fs::remove_file(run_dir.join(CONFIG_FILE));
            }
            return Err(e);
        }
    };
    run.run_to_end(json)
}

/// `trainer resume`: continues a run from its newest valid checkpoint; `overrides` may change
/// only how long it goes on and how it checkpoints and logs.
pub fn resume(run_dir: &Path, overrides: &[String], json: bool) -> anyhow::Result<()> {
    let path = run_dir.join(CONFIG_FILE);
    if !path.exists() {
        return Err(bad_input(format!(
            "{}: not a run directory (no {CONFIG_FILE})",
            run_dir.display()
        )));
    }
    let lock = lock_run_dir(run_dir)?;
    crate::config::only_keys(
        overrides,
        &["run.epochs", "run.max_iterations", "checkpoint.", "log."],
        "a resumed run may change only run.epochs, run.max_iterations, checkpoint.* and log.*",
    )?;
    let cfg: TrainConfig =
        crate::config::load_valid(Some(&path), overrides, TrainConfig::validate)?;
    if !overrides.is_empty() {
        crate::fsio::write_atomic(&path, toml::to_string(&cfg)?.as_bytes())?;
        let inv_path = run_dir.join(INVOCATION_FILE);
        let mut inv = read_invocation(run_dir).unwrap_or(Invocation {
            config_file: None,
            overrides: Vec::new(),
            created_unix_s: 0,
            resume_overrides: Vec::new(),
            threads: 0,
        });
        inv.resume_overrides.extend(overrides.iter().cloned());
        crate::fsio::write_atomic(&inv_path, serde_json::to_string_pretty(&inv)?.as_bytes())?;
        tracing::info!("{} updated: {}", path.display(), overrides.join(" "));
    }
    if let Some(inv) = read_invocation(run_dir)
        && inv.threads != 0
        && inv.threads != rayon::current_num_threads()
    {
        tracing::warn!(
            "this run was started with {} threads and resumes with {} (pass --threads {}): burn's CPU kernels split work by thread, so it will continue validly but not bit for bit as the uninterrupted run",
            inv.threads,
            rayon::current_num_threads(),
            inv.threads
        );
    }
    let mut run = Run::open(run_dir, cfg, lock)?;
    let store = run.store.clone();
    let (loaded, skipped) = store.load_newest_valid();
    for e in &skipped {
        tracing::warn!("skipping checkpoint: {e}");
    }
    match loaded {
        Some(l) => {
            run.restore(&l)
                .with_context(|| format!("restoring checkpoint {}", l.dir.display()))
                .map_err(|e| bad_input(format!("{e:#}")))?;
            run.resumed_from = Some(l.step);
            run.last_checkpoint = Some((l.step, l.dir.clone()));
            run.last_checkpoint_iteration = run.learner.iteration();
            tracing::info!("resuming from {}", l.dir.display());
            // The skipped ones are newer: move them aside so that retention, which keeps the
            // newest steps, can never delete a good checkpoint in their favour.
            for e in &skipped {
                if let Some(step) = e.dir().file_name().and_then(|n| n.to_str()?.parse().ok()) {
                    match store.quarantine(step) {
                        Ok(to) => tracing::warn!("moved the bad checkpoint to {}", to.display()),
                        Err(err) => tracing::warn!("{err:#}"),
                    }
                }
            }
        }
        None if skipped.is_empty() => {
            tracing::info!("no checkpoint yet: starting the run from its beginning");
        }
        None => {
            return Err(bad_input(format!(
                "{}: no valid checkpoint ({} skipped, newest: {})",
                store_root(run_dir).display(),
                skipped.len(),
                skipped[0]
            )));
        }
    }
    run.run_to_end(json)
}

/// The perception and acting of a run directory: its copy of the frozen encoder (checked
/// against the config's cameras) and a renderer of the config's rig.
pub(crate) fn open_acting(dir: &Path, cfg: &TrainConfig) -> anyhow::Result<acting::Acting> {
    let plain = crate::rl::device::plain_device(Default::default()).map_err(bad_input)?;
    let encoder_dir = dir.join("encoder");
    let encoder = FrozenEncoder::load(&encoder_dir, &plain)
        .map_err(|e| bad_input(format!("{}: {e:#}", encoder_dir.display())))?;
    check_encoder(cfg, &encoder, &dir.join(CONFIG_FILE).display().to_string())?;
    let rig = envsim::camera::CameraRig::new(&cfg.env.camera);
    let renderer = renderer::Renderer::new(&cfg.renderer, &rig)?;
    tracing::info!("renderer: {}", renderer.adapter().name);
    Ok(acting::Acting::new(
        renderer,
        encoder,
        crate::records::Scales::from_env(&cfg.env),
        cfg.learner.seq_len,
    ))
}

fn read_invocation(run_dir: &Path) -> Option<Invocation> {
    let path = run_dir.join(INVOCATION_FILE);
    let bytes = std::fs::read(&path).ok()?;
    serde_json::from_slice(&bytes)
        .inspect_err(|e| tracing::warn!("{}: unreadable ({e}); rewriting it", path.display()))
        .ok()
}

/// An exclusive lock on `RUN_DIR/.lock` for the life of the process: two trainers on one run
/// directory would overwrite each other's checkpoints.
fn lock_run_dir(dir: &Path) -> anyhow::Result<std::fs::File> {
    let path = dir.join(".lock");
    let file =
        std::fs::File::create(&path).map_err(|e| bad_input(format!("{}: {e}", path.display())))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => Err(bad_input(format!(
            "{}: another trainer process is using this run directory",
            dir.display()
        ))),
        Err(std::fs::TryLockError::Error(e)) => {
            Err(anyhow::Error::new(e).context(format!("locking {}", path.display())))
        }
    }
}

fn store_root(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

/// The encoder must see the cameras the env config describes and produce the env's latent.
fn check_encoder(cfg: &TrainConfig, enc: &FrozenEncoder, origin: &str) -> anyhow::Result<()> {
    let d = enc.meta.dims;
    let cam = &cfg.env.camera;
    if (d.cam_width, d.cam_height) != (cam.width as usize, cam.height as usize) {
        return Err(bad_input(format!(
            "config {origin}: field `env.camera`: the encoder {} was trained on {} x {} images, the env renders {} x {}",
            cfg.perception.encoder.display(),
            d.cam_width,
            d.cam_height,
            cam.width,
            cam.height
        )));
    }
    if enc.latent() != envsim::obs::LATENT_DIM {
        return Err(bad_input(format!(
            "config {origin}: field `perception.encoder`: latent width {} but the policy expects {}",
            enc.latent(),
            envsim::obs::LATENT_DIM
        )));
    }
    Ok(())
}

/// Where the collector is: on this thread, or stepping on its own (overlapped mode).
enum Slot {
    Idle(Box<Collector>),
    Running {
        handle: JoinHandle<(Box<Collector>, anyhow::Result<()>)>,
        pause: Sender<()>,
        steps: Receiver<usize>,
    },
    Empty,
}

/// Means of the learner's figures over a window of iterations (`train/update`).
#[derive(Default)]
struct UpdateWindow {
    n: u64,
    critic: f64,
    q1: f64,
    actor: f64,
    actor_n: u64,
    last_actor: f64,
    decoder: f64,
    groups: Vec<f64>,
    start: Option<Instant>,
}

impl UpdateWindow {
    fn add(&mut self, s: &UpdateStats) {
        self.start.get_or_insert_with(Instant::now);
        self.n += 1;
        self.critic += f64::from(s.critic_loss);
        self.q1 += f64::from(s.q1_mean);
        if let Some(a) = s.actor_loss {
            self.actor += f64::from(a);
            self.actor_n += 1;
        }
        if let Some(d) = s.decoder_loss {
            self.decoder += f64::from(d);
        }
        self.groups.resize(s.decoder_group_losses.len(), 0.0);
        for (g, v) in self.groups.iter_mut().zip(&s.decoder_group_losses) {
            *g += f64::from(*v);
        }
    }
}

/// One run segment: everything `train` and `resume` share.
struct Run {
    dir: PathBuf,
    /// Held until the process ends ([`lock_run_dir`]).
    _lock: std::fs::File,
    cfg: TrainConfig,
    learner: SharedTd3,
    policy: Policy,
    replay: SequenceReplay,
    slot: Slot,
    counters: Counters,
    store: Store,
    log: Logger,
    stop: Arc<AtomicBool>,
    resumed_from: Option<u64>,
    last_checkpoint: Option<(u64, PathBuf)>,
    last_checkpoint_time: Instant,
    last_checkpoint_iteration: u64,
    collector_error: Option<anyhow::Error>,
    window: UpdateWindow,
    collect_time: Duration,
    collect_rates: Vec<f64>,
    update_rates: Vec<f64>,
    last_epoch: Option<EpochStats>,
    bars: Bars,
}

impl Run {
    /// Builds every part from the run directory's config (a fresh state).
    fn open(dir: &Path, cfg: TrainConfig, lock: std::fs::File) -> anyhow::Result<Self> {
        let device =
            crate::rl::device::training_device(cfg.run.device, cfg.run.seed).map_err(bad_input)?;
        let acting = open_acting(dir, &cfg)?;
        let lc = cfg.learner_config();
        let replay =
            SequenceReplay::new(lc.replay_config(cfg.env.num_envs, cfg.replay.capacity_per_stream));
        let learner = SharedTd3::new(lc, &device);
        let policy = learner.policy();
        let collector = Collector::new(
            cfg.env.clone(),
            acting,
            cfg.exploration.clone(),
            cfg.run.seed,
            0,
        )?;
        // Signals are caught before the segment exists: once it does, a signal means a checkpoint.
        let stop = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            // A second signal while the first is being handled exits at once.
            signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())?;
            signal_hook::flag::register(sig, stop.clone())?;
        }
        let store = Store::new(store_root(dir));
        for note in store.recover()? {
            tracing::warn!("checkpoints: {note}");
        }
        let log_path = crate::mcaplog::next_segment(&dir.join("logs"))?;
        let log = Logger::new(&log_path)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            store,
            _lock: lock,
            learner,
            policy,
            replay,
            slot: Slot::Idle(Box::new(collector)),
            counters: Counters::default(),
            log,
            stop,
            resumed_from: None,
            last_checkpoint: None,
            last_checkpoint_time: Instant::now(),
            last_checkpoint_iteration: 0,
            collector_error: None,
            window: UpdateWindow::default(),
            collect_time: Duration::ZERO,
            collect_rates: Vec::new(),
            update_rates: Vec::new(),
            last_epoch: None,
            bars: Bars::default(),
            cfg,
        })
    }

    fn collector(&mut self) -> &mut Collector {
        self.pause_collector();
        match &mut self.slot {
            Slot::Idle(c) => c,
            _ => unreachable!("paused above"),
        }
    }

    /// Stops a background collector after its current step and takes it back.
    fn pause_collector(&mut self) {
        if let Slot::Running { .. } = self.slot {
            let Slot::Running {
                handle,
                pause,
                steps,
            } = std::mem::replace(&mut self.slot, Slot::Empty)
            else {
                unreachable!()
            };
            let _ = pause.send(());
            let (mut c, result) = handle.join().expect("the collector thread panicked");
            for k in steps.try_iter() {
                self.bars.collected(k as u64);
            }
            self.collect_time += std::mem::take(&mut c.busy);
            self.slot = Slot::Idle(c);
            if let Err(e) = result {
                // Raised by the loop; the collector stays here for the checkpoint.
                self.collector_error.get_or_insert(e);
            }
        }
    }

    /// The progress step of the state as it is now.
    fn progress_step(&mut self) -> u64 {
        let staged = self.collector().state.staged.len() as u64;
        self.counters.total_transitions + staged + self.learner.iteration()
    }

    fn restore(&mut self, checkpoint: &crate::checkpoint::Loaded) -> anyhow::Result<()> {
        let get = |name: &str| checkpoint.file(name);
        self.counters = serde_json::from_slice(get("state.json")?).context("state.json")?;
        self.learner.load_state_files(get)?;
        self.policy.load_state_files(get)?;
        self.replay = SequenceReplay::from_bytes(get("replay.bin")?)
            .map_err(|e| anyhow::anyhow!("replay.bin: {e}"))?;
        anyhow::ensure!(
            self.replay.config()
                == &self
                    .cfg
                    .learner_config()
                    .replay_config(self.cfg.env.num_envs, self.cfg.replay.capacity_per_stream),
            "replay.bin was written with another replay layout"
        );
        self.collector().restore(get("collector.bin")?)?;
        Ok(())
    }

    /// Writes a checkpoint of the state as it is now (parameters checked first).
    fn checkpoint(&mut self) -> anyhow::Result<PathBuf> {
        self.check_parameters()?;
        let step = self.progress_step();
        if let Some((s, dir)) = &self.last_checkpoint
            && *s == step
        {
            let dir = dir.clone();
            self.last_checkpoint_time = Instant::now();
            self.last_checkpoint_iteration = self.learner.iteration();
            return Ok(dir);
        }
        if let Some(e) = &self.collector_error {
            // Left in place: the loop raises it as the run's error after this attempt.
            anyhow::bail!("the collector failed ({e:#}); no checkpoint of its state is written");
        }
        // The curves reach the disk first, so a log always covers its newest checkpoint.
        self.log.flush()?;
        let t = Instant::now();
        let mut files = self.learner.state_files()?;
        files.extend(self.policy.state_files()?);
        files.push(("replay.bin".into(), self.replay.to_bytes()));
        files.push(("collector.bin".into(), self.collector().to_bytes()?));
        files.push((
            "state.json".into(),
            serde_json::to_vec_pretty(&self.counters)?,
        ));
        let refs: Vec<(&str, &[u8])> = files
            .iter()
            .map(|(n, b)| (n.as_str(), b.as_slice()))
            .collect();
        let dir = self.store.write(step, &refs)?;
        let pruned = self.store.prune(self.cfg.checkpoint.keep_last)?;
        self.last_checkpoint = Some((step, dir.clone()));
        self.last_checkpoint_time = Instant::now();
        self.last_checkpoint_iteration = self.learner.iteration();
        tracing::info!(
            "checkpoint {} ({:.1} MB, {:.2} s{})",
            dir.display(),
            files.iter().map(|(_, b)| b.len()).sum::<usize>() as f64 / 1e6,
            t.elapsed().as_secs_f64(),
            if pruned.is_empty() {
                String::new()
            } else {
                format!(", pruned {pruned:?}")
            }
        );
        Ok(dir)
    }

    /// A periodic checkpoint: a failure (e.g. a full disk) is reported and training goes on;
    /// the earlier checkpoints are untouched.
    fn checkpoint_if_due(&mut self) -> anyhow::Result<()> {
        let c = &self.cfg.checkpoint;
        let it = self.learner.iteration();
        let by_iterations = c.every_iterations > 0
            && it > 0
            && it.is_multiple_of(c.every_iterations)
            && it != self.last_checkpoint_iteration;
        let by_time = c.every_minutes > 0.0
            && self.last_checkpoint_time.elapsed().as_secs_f64() >= 60.0 * c.every_minutes;
        if (by_iterations || by_time)
            && let Err(e) = self.checkpoint()
        {
            if e.downcast_ref::<HealthError>().is_some() {
                return Err(e);
            }
            tracing::error!("checkpoint failed, training goes on: {e:#}");
            self.last_checkpoint_time = Instant::now();
            self.last_checkpoint_iteration = it;
        }
        Ok(())
    }

    fn check_parameters(&self) -> anyhow::Result<()> {
        if let Some(bad) = self
            .learner
            .parameters()
            .iter()
            .position(|v| !v.is_finite())
        {
            return Err(self.health(format!("parameter value #{bad} is not finite")));
        }
        Ok(())
    }

    fn health(&self, what: String) -> anyhow::Error {
        let keep = self
            .last_checkpoint
            .as_ref()
            .map_or("no checkpoint was written yet".into(), |(_, d)| {
                format!("the last good checkpoint is {}", d.display())
            });
        anyhow::Error::new(HealthError(format!(
            "training diverged at learner iteration {} (epoch {}): {what}; {keep}; try a lower learner.lr",
            self.learner.iteration(),
            self.counters.epoch
        )))
    }

    fn iteration_limit_reached(&self) -> bool {
        let m = self.cfg.run.max_iterations;
        m > 0 && self.learner.iteration() >= m
    }

    fn more_epochs(&self) -> bool {
        let e = self.cfg.run.epochs;
        e == 0 || self.counters.epoch + 1 < e
    }

    /// The paper's loop (or the overlapped one) until done or stopped.
    fn execute(&mut self) -> anyhow::Result<Ending> {
        self.log.log(
            "train/run",
            self.learner.iteration(),
            &serde_json::json!({
                "segment": self.log.path().file_name().map(|s| s.to_string_lossy().into_owned()),
                "variant": self.cfg.learner.variant.name(),
                "seed": self.cfg.run.seed,
                "mode": self.cfg.run.mode.name(),
                "resumed_from": self.resumed_from,
            }),
        )?;
        let max = self.collector().max_transitions();
        let epochs_done = self.counters.epoch + u64::from(self.counters.closed);
        self.bars
            .begin_run(&self.cfg.run, self.learner.iteration(), epochs_done);
        if !self.counters.closed {
            self.bars.begin_collection(max, self.counters.epoch);
        }
        if self.counters.done < self.counters.budget {
            self.bars.begin_updates(
                self.counters.budget - self.counters.done,
                self.counters.epoch,
            );
        }
        let ending = loop {
            if let Some(e) = self.collector_error.take() {
                return Err(e);
            }
            if self.stop.load(Ordering::SeqCst) {
                tracing::info!("stop requested: writing a checkpoint");
                break Ending::Stopped;
            }
            if self.iteration_limit_reached() {
                break Ending::Finished;
            }
            let collecting = !self.counters.closed && !self.collector_finished();
            let updating = self.counters.done < self.counters.budget;
            match self.cfg.run.mode {
                Mode::Synchronous => {
                    if collecting {
                        self.collect_inline()?;
                    } else if !self.counters.closed {
                        self.close_epoch()?;
                    } else if updating {
                        self.update_once()?;
                    } else if !self.start_next_epoch() {
                        break Ending::Finished;
                    }
                }
                Mode::Overlapped => {
                    if collecting {
                        self.ensure_running();
                    }
                    if updating {
                        self.update_once()?;
                        self.poll_collector(Duration::ZERO)?;
                    } else if matches!(self.slot, Slot::Running { .. }) {
                        self.poll_collector(Duration::from_millis(100))?;
                    } else if !self.counters.closed {
                        self.close_epoch()?;
                        self.start_next_epoch();
                    } else if !self.start_next_epoch() {
                        // Only reached at the end, or when a finished run is given more epochs.
                        break Ending::Finished;
                    }
                }
            }
            if let Some(e) = self.collector_error.take() {
                return Err(e);
            }
            self.checkpoint_if_due()?;
        };
        self.pause_collector();
        if let Some(e) = self.collector_error.take() {
            return Err(e);
        }
        Ok(ending)
    }

    fn collector_finished(&self) -> bool {
        match &self.slot {
            Slot::Idle(c) => c.finished(),
            Slot::Running { .. } => false,
            Slot::Empty => unreachable!(),
        }
    }

    fn collect_inline(&mut self) -> anyhow::Result<()> {
        self.pause_collector();
        let Slot::Idle(c) = &mut self.slot else {
            unreachable!("paused above")
        };
        let t = Instant::now();
        let k = c.step(&self.policy)?;
        self.collect_time += t.elapsed();
        self.bars.collected(k as u64);
        Ok(())
    }

    /// Starts the background collector if it is idle (overlapped mode).
    fn ensure_running(&mut self) {
        if !matches!(self.slot, Slot::Idle(_)) {
            return;
        }
        let Slot::Idle(mut c) = std::mem::replace(&mut self.slot, Slot::Empty) else {
            unreachable!()
        };
        let policy = self.policy.clone();
        let (pause_tx, pause_rx) = unbounded::<()>();
        let (steps_tx, steps_rx) = unbounded::<usize>();
        let handle = std::thread::Builder::new()
            .name("collector".into())
            .spawn(move || {
                let t = Instant::now();
                while pause_rx.try_recv().is_err() && !c.finished() {
                    match c.step(&policy) {
                        Ok(k) => {
                            let _ = steps_tx.send(k);
                        }
                        Err(e) => return (c, Err(e)),
                    }
                }
                c.busy += t.elapsed();
                (c, Ok(()))
            })
            .expect("spawning the collector thread");
        self.slot = Slot::Running {
            handle,
            pause: pause_tx,
            steps: steps_rx,
        };
    }

    /// Takes step reports from the background collector; joins it once its epoch is done.
    fn poll_collector(&mut self, wait: Duration) -> anyhow::Result<()> {
        let Slot::Running { handle, steps, .. } = &self.slot else {
            return Ok(());
        };
        let mut got = Vec::new();
        if wait > Duration::ZERO {
            match steps.recv_timeout(wait) {
                Ok(k) => got.push(k),
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => {}
            }
        }
        got.extend(steps.try_iter());
        let ended = handle.is_finished();
        for k in got {
            self.bars.collected(k as u64);
        }
        if ended {
            self.pause_collector();
        }
        Ok(())
    }

    /// The collector's epoch is over: its transitions enter the replay, the next update budget
    /// is set, and the epoch's curves are logged.
    fn close_epoch(&mut self) -> anyhow::Result<()> {
        let epoch = self.counters.epoch;
        self.pause_collector();
        let Slot::Idle(c) = &mut self.slot else {
            unreachable!("paused above")
        };
        let sigma = c.sigma();
        let stats = c.state.stats.clone();
        let moved = c.drain_into(&mut self.replay)?;
        self.counters.total_transitions += moved;
        self.counters.closed = true;
        // `update_to_data` iterations per transition; the fraction carries over to the next
        // epoch, so any ratio is kept on average.
        (self.counters.budget, self.counters.budget_carry) =
            if self.replay.len() >= self.cfg.run.learning_starts {
                let owed = self.cfg.run.update_to_data * moved as f64 + self.counters.budget_carry;
                (owed.floor() as u64, owed.fract())
            } else {
                (0, 0.0)
            };
        self.counters.done = 0;
        if self.cfg.run.mode == Mode::Overlapped {
            // The next epoch is collected with the learner as it is now, beside the updates.
            self.policy = self.learner.policy();
        }
        let secs = self.collect_time.as_secs_f64();
        let rate = (secs > 0.0).then(|| stats.transitions as f64 / secs);
        if let Some(r) = rate {
            self.collect_rates.push(r);
        }
        self.collect_time = Duration::ZERO;
        let (episode_cost, terms) = stats.mean_costs();
        let ratio = |s: u64, n: u64| if n == 0 { 0.0 } else { s as f64 / n as f64 };
        let mut msg = serde_json::json!({
            "epoch": epoch,
            "iteration": self.learner.iteration(),
            "transitions": stats.transitions,
            "total_transitions": self.counters.total_transitions,
            "episodes": stats.episodes,
            "landing_attempts": stats.landings,
            "landing_successes": stats.landing_successes,
            "landing_success_rate": ratio(stats.landing_successes, stats.landings),
            "inspection_attempts": stats.inspections,
            "inspection_successes": stats.inspection_successes,
            "inspection_success_rate": ratio(stats.inspection_successes, stats.inspections),
            "episode_cost": episode_cost,
            "exploration_sigma": sigma,
            "collect_transitions_per_s": rate.unwrap_or(0.0),
            "collect_seconds": secs,
        });
        for (name, v) in terms {
            msg[format!("cost_{name}")] = v.into();
        }
        self.log.log("train/epoch", epoch, &msg)?;
        tracing::info!(
            "epoch {epoch}: {} transitions, {} episodes, landing {:.1} %, inspection {:.1} %, cost {:.1}, sigma {:.3}, {:.0} transitions/s; {} update iterations next",
            stats.transitions,
            stats.episodes,
            100.0 * ratio(stats.landing_successes, stats.landings),
            100.0 * ratio(stats.inspection_successes, stats.inspections),
            episode_cost,
            sigma,
            rate.unwrap_or(0.0),
            self.counters.budget
        );
        self.last_epoch = Some(stats);
        self.bars.run_at(self.learner.iteration(), epoch + 1);
        self.bars
            .begin_updates(self.counters.budget, self.counters.epoch);
        Ok(())
    }

    /// Moves to the next epoch (false when the run has collected all its epochs).
    fn start_next_epoch(&mut self) -> bool {
        if !self.more_epochs() {
            return false;
        }
        self.counters.epoch += 1;
        self.counters.closed = false;
        if self.cfg.run.mode == Mode::Synchronous {
            // The paper's schedule: the epoch after the updates acts with their result.
            self.policy = self.learner.policy();
        }
        let epoch = self.counters.epoch;
        let c = self.collector();
        c.begin_epoch(epoch);
        let max = c.max_transitions();
        self.bars.begin_collection(max, epoch);
        true
    }

    fn update_once(&mut self) -> anyhow::Result<()> {
        let bs = self.cfg.learner.batch_size;
        let hb = self
            .replay
            .sample(bs)
            .map_err(|e| anyhow::anyhow!("sampling the replay: {e}"))?;
        let batch = hb.to_device(self.replay.config(), self.learner.device());
        let s = self.learner.update(&batch);
        for (name, v) in [
            ("critic loss", Some(s.critic_loss)),
            ("Q estimate", Some(s.q1_mean)),
            ("actor loss", s.actor_loss),
            ("decoder loss", s.decoder_loss),
        ] {
            if let Some(v) = v
                && !v.is_finite()
            {
                return Err(self.health(format!("{name} is {v}")));
            }
        }
        self.counters.done += 1;
        self.window.add(&s);
        self.bars.updated();
        let epochs_done = self.counters.epoch + u64::from(self.counters.closed);
        self.bars.run_at(self.learner.iteration(), epochs_done);
        let it = self.learner.iteration();
        if it.is_multiple_of(self.cfg.log.health_every) {
            self.check_parameters()?;
        }
        if it.is_multiple_of(self.cfg.log.update_every)
            || self.counters.done == self.counters.budget
        {
            self.log_updates()?;
        }
        Ok(())
    }

    fn log_updates(&mut self) -> anyhow::Result<()> {
        let w = std::mem::take(&mut self.window);
        if w.n == 0 {
            return Ok(());
        }
        let n = w.n as f64;
        let secs = w.start.map_or(0.0, |t| t.elapsed().as_secs_f64());
        let rate = if secs > 0.0 { n / secs } else { 0.0 };
        if rate > 0.0 {
            self.update_rates.push(rate);
        }
        let actor = if w.actor_n > 0 {
            w.actor / w.actor_n as f64
        } else {
            w.last_actor
        };
        self.window.last_actor = actor;
        let mut msg = serde_json::json!({
            "iteration": self.learner.iteration(),
            "epoch": self.counters.epoch,
            "iterations": w.n,
            "critic_loss": w.critic / n,
            "actor_loss": actor,
            "q1_mean": w.q1 / n,
            "iterations_per_s": rate,
        });
        if self.learner.decoder.is_some() {
            msg["decoder_loss"] = (w.decoder / n).into();
            for (t, g) in self.learner.config().decoder_targets.iter().zip(&w.groups) {
                msg[format!("decoder_{}", t.name.replace('-', "_"))] = (g / n).into();
            }
        }
        self.log
            .log("train/update", self.learner.iteration(), &msg)?;
        Ok(())
    }

    /// Executes the loop, then the final checkpoint and summary; on an error the MCAP segment
    /// is flushed so that its curves up to the failure stay readable.
    fn run_to_end(mut self, json: bool) -> anyhow::Result<()> {
        match self.execute() {
            Ok(ending) => self.finish(ending, json),
            Err(e) => {
                self.bars.clear();
                let _ = self.log.flush();
                Err(e)
            }
        }
    }

    /// Writes the final checkpoint and prints the summary.
    fn finish(mut self, ending: Ending, json: bool) -> anyhow::Result<()> {
        self.log_updates()?;
        let dir = self.checkpoint().context("writing the final checkpoint")?;
        self.bars.clear();
        let params = self.learner.parameters();
        let bytes: Vec<u8> = params.iter().flat_map(|v| v.to_le_bytes()).collect();
        let epochs_collected = self.counters.epoch + u64::from(self.counters.closed);
        let rate = |s: u64, n: u64| (n > 0).then(|| s as f64 / n as f64);
        let summary = Summary {
            status: ending,
            run_dir: self.dir.display().to_string(),
            checkpoint: dir.display().to_string(),
            variant: self.cfg.learner.variant.name(),
            mode: self.cfg.run.mode.name(),
            epochs_collected,
            iterations: self.learner.iteration(),
            transitions: self.counters.total_transitions,
            last_landing_success_rate: self
                .last_epoch
                .as_ref()
                .and_then(|e| rate(e.landing_successes, e.landings)),
            last_inspection_success_rate: self
                .last_epoch
                .as_ref()
                .and_then(|e| rate(e.inspection_successes, e.inspections)),
            collect_transitions_per_s: crate::stats::median(&self.collect_rates),
            update_iterations_per_s: crate::stats::median(&self.update_rates),
            parameters_crc32: crc32fast::hash(&bytes),
            replay_crc32: crc32fast::hash(&self.replay.to_bytes()),
            segment: self.log.path().display().to_string(),
        };
        let path = self.log.path().to_path_buf();
        self.log
            .finish()
            .with_context(|| format!("closing {}", path.display()))?;
        eprintln!(
            "{}: {} epochs, {} iterations, {} transitions; checkpoint {}",
            match ending {
                Ending::Finished => "finished",
                Ending::Stopped => "stopped",
            },
            summary.epochs_collected,
            summary.iterations,
            summary.transitions,
            summary.checkpoint
        );
        if json {
            crate::output::print_json_line(&summary)?;
        }
        Ok(())
    }
}

/// Training diverged (NaN or inf): exit code 1, no checkpoint written.
#[derive(Debug)]
pub struct HealthError(pub String);

impl std::fmt::Display for HealthError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for HealthError {}

/// The run, collection and update bars (indicatif on a terminal, tracing lines otherwise).
#[derive(Default)]
struct Bars {
    /// The whole run: learner iterations of `run.max_iterations`, else epochs of `run.epochs`.
    run: Option<(crate::progress::Progress, bool)>,
    collect: Option<crate::progress::Progress>,
    collected: u64,
    update: Option<crate::progress::Progress>,
    updated: u64,
}

impl Bars {
    fn begin_run(&mut self, cfg: &config::RunConfig, iterations: u64, epochs: u64) {
        self.run = if cfg.max_iterations > 0 {
            let mut p = crate::progress::Progress::new("run (iterations)", cfg.max_iterations);
            p.set(iterations);
            Some((p, true))
        } else if cfg.epochs > 0 {
            let mut p = crate::progress::Progress::new("run (epochs)", cfg.epochs);
            p.set(epochs);
            Some((p, false))
        } else {
            None
        };
    }

    /// The run bar's position: `iterations` or `epochs`, whichever it counts.
    fn run_at(&mut self, iterations: u64, epochs: u64) {
        if let Some((p, by_iterations)) = &mut self.run {
            p.set(if *by_iterations { iterations } else { epochs });
        }
    }

    fn begin_collection(&mut self, max: u64, epoch: u64) {
        if let Some(b) = self.collect.take() {
            b.finish();
        }
        self.collected = 0;
        self.collect = Some(crate::progress::Progress::new(
            &format!("epoch {epoch} collect"),
            max,
        ));
    }

    fn collected(&mut self, k: u64) {
        self.collected += k;
        if let Some(b) = &mut self.collect {
            b.set(self.collected);
        }
    }

    fn begin_updates(&mut self, budget: u64, epoch: u64) {
        if let Some(b) = self.update.take() {
            b.finish();
        }
        self.updated = 0;
        if budget > 0 {
            self.update = Some(crate::progress::Progress::new(
                &format!("epoch {epoch} updates"),
                budget,
            ));
        }
    }

    fn updated(&mut self) {
        self.updated += 1;
        if let Some(b) = &mut self.update {
            b.set(self.updated);
        }
    }

    fn clear(&mut self) {
        let run = self.run.take().map(|(p, _)| p);
        for b in [self.collect.take(), self.update.take(), run]
            .into_iter()
            .flatten()
        {
            b.finish();
        }
    }
}
