//! The schedule: one run segment's loop over the parts of the server, from the state it opens
//! with (fresh, or restored from a checkpoint) until the run is done or a signal stops it.
//!
//! Each turn of the loop does one thing: a collection step, closing an epoch, or one learner
//! iteration ([`Mode::Synchronous`]); in [`Mode::Overlapped`] the collector steps on its own
//! thread while the learner iterates, and the turn polls it. Between turns the loop checks for
//! a stop request (SIGINT or SIGTERM: stop; SIGUSR1, or the batch job's end near: stop for
//! requeue, see [`super::deadline`]) and writes the periodic checkpoints.

use super::background::{CollectorHandle, Polled};
use super::bars::Bars;
use super::checkpoints::Checkpoints;
use super::collector::{Collector, EpochStats};
use super::config::{Mode, TrainConfig};
use super::deadline::{self, Deadline};
use super::health::{self, HealthError};
use super::periodic::Periodic;
use super::run_dir::{RunDir, RunLock};
use super::state::State;
use super::summary::{Ending, Summary};
use crate::checkpoint::Loaded;
use crate::error::bad_input;
use crate::mcaplog::Logger;
use crate::metrics::{
    CHECKPOINT_TOPIC, CheckpointRecord, EPOCH_TOPIC, EVAL_TOPIC, EpochRecord, RUN_TOPIC, RunRecord,
    UPDATE_TOPIC, UpdateRecord,
};
use crate::rl::shared_td3::UpdateStats;
use anyhow::Context;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, MutexGuard};
use std::time::{Duration, Instant};

/// One run segment: the state, the collector, and what they report to.
pub struct Segment {
    run: RunDir,
    /// Held until the process ends.
    _lock: RunLock,
    cfg: TrainConfig,
    state: State,
    collection: CollectorHandle,
    collecting: Collecting,
    checkpoints: Checkpoints,
    log: Logger,
    stop: Arc<AtomicBool>,
    /// Set with `stop` by SIGUSR1: the stop is for requeue.
    requeue: Arc<AtomicBool>,
    /// The batch job's end, if the run is in one.
    deadline: Option<Deadline>,
    /// The privileged guide, when the actor step's prior pulls toward it.
    guide: Option<(envsim::guide::Guide, crate::records::Scales)>,
    /// The slowest checkpoint read (at resume) or write of this process.
    slowest_io: Duration,
    /// The longest turn of the loop so far.
    longest_turn: Duration,
    resumed_from: Option<u64>,
    window: UpdateWindow,
    collect_rates: Vec<f64>,
    update_rates: Vec<f64>,
    last_epoch: Option<EpochStats>,
    bars: Bars,
    periodic: Periodic,
}

/// What the collector did that the loop has not taken in yet.
#[derive(Default)]
struct Collecting {
    /// Collection wall time of the current epoch in this process.
    time: Duration,
    /// Transitions of the current epoch collected before this process took it up (a resume
    /// mid-collection): the epoch's rate counts only the others, over `time`.
    before: u64,
    /// A failed step's error: the loop raises it (after a checkpoint attempt, which refuses).
    error: Option<anyhow::Error>,
}

impl Collecting {
    fn take_in(&mut self, bars: &mut Bars, polled: Polled) {
        bars.collected(polled.transitions);
        if let Some(ended) = polled.ended {
            self.time += ended.busy;
            if let Err(e) = ended.result {
                self.error.get_or_insert(e);
            }
        }
    }

    fn raise(&mut self) -> anyhow::Result<()> {
        self.error.take().map_or(Ok(()), Err)
    }
}

/// The collector at rest (a background thread is stopped after its current step, its report
/// taken in).
fn at_rest<'a>(
    collection: &'a mut CollectorHandle,
    collecting: &mut Collecting,
    bars: &mut Bars,
) -> MutexGuard<'a, Collector> {
    let (polled, c) = collection.at_rest();
    collecting.take_in(bars, polled);
    c
}

/// Means of the learner's figures over a window of iterations (`train/update`).
#[derive(Default)]
struct UpdateWindow {
    n: u64,
    critic: f64,
    q1: f64,
    actor: f64,
    actor_n: u64,
    /// The previous window's actor loss, reported when the delayed actor did not step.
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

impl Segment {
    /// Serves the live view of one of the collector's envs (`trainer train --live`).
    pub fn serve_live(&mut self, live: crate::viz::live::Live) {
        let (_, mut collector) = self.collection.at_rest();
        collector.serve_live(live);
    }

    /// Builds every part from the run's config (a fresh state) and opens a new log segment.
    pub fn open(run: &RunDir, lock: RunLock, cfg: TrainConfig) -> anyhow::Result<Self> {
        let device =
            crate::rl::device::training_device(cfg.run.device, cfg.run.seed).map_err(bad_input)?;
        let acting = cfg.open_acting(&run.encoder(), &run.config())?;
        let state = State::new(&cfg, &device);
        let collector = Collector::new(
            cfg.env.clone(),
            acting,
            cfg.exploration.clone(),
            cfg.run.seed,
            0,
        )?;
        // Signals are caught before the segment exists: once it does, a signal means a checkpoint.
        let stop = Arc::new(AtomicBool::new(false));
        // A second SIGINT while the first is being handled exits at once (someone pressing
        // Ctrl-C again). A repeated SIGTERM changes nothing: Slurm signals every process of a
        // job and its batch script forwards the signal too.
        signal_hook::flag::register_conditional_shutdown(
            signal_hook::consts::SIGINT,
            130,
            stop.clone(),
        )?;
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, stop.clone())?;
        }
        // SIGUSR1 is SIGTERM for requeue; `requeue` is set first, so a stop seen set by it
        // always sees it too.
        let requeue = Arc::new(AtomicBool::new(false));
        signal_hook::flag::register(signal_hook::consts::SIGUSR1, requeue.clone())?;
        signal_hook::flag::register(signal_hook::consts::SIGUSR1, stop.clone())?;
        let deadline = Deadline::from_environment();
        if let Some(d) = &deadline {
            let left = d.remaining(std::time::SystemTime::now());
            tracing::info!(
                "the batch job ends in {:.0} s (from {}): the run stops for requeue before then",
                left.as_secs_f64(),
                d.source
            );
        }
        let checkpoints = Checkpoints::open(run, cfg.checkpoint.clone())?;
        let log = Logger::new(&run.next_segment()?)?;
        Ok(Self {
            run: run.clone(),
            _lock: lock,
            state,
            collection: CollectorHandle::new(collector),
            collecting: Collecting::default(),
            checkpoints,
            log,
            stop,
            requeue,
            deadline,
            guide: (cfg.learner.prior_target == crate::rl::shared_td3::PriorTarget::Guide).then(
                || {
                    (
                        cfg.exploration.guide(&cfg.env),
                        crate::records::Scales::from_env(&cfg.env),
                    )
                },
            ),
            slowest_io: Duration::ZERO,
            longest_turn: Duration::ZERO,
            resumed_from: None,
            window: UpdateWindow::default(),
            collect_rates: Vec::new(),
            update_rates: Vec::new(),
            last_epoch: None,
            bars: Bars::default(),
            periodic: Periodic::new(&cfg),
            cfg,
        })
    }

    /// Continues from the run's newest valid checkpoint, if it has one.
    pub fn resume_newest(&mut self) -> anyhow::Result<()> {
        let t = Instant::now();
        let newest = self.checkpoints.newest_valid()?;
        self.slowest_io = self.slowest_io.max(t.elapsed());
        let Some(loaded) = newest else {
            tracing::info!("no checkpoint yet: starting the run from its beginning");
            return Ok(());
        };
        self.restore(&loaded)
            .with_context(|| format!("restoring checkpoint {}", loaded.dir.display()))
            .map_err(|e| bad_input(format!("{e:#}")))?;
        self.resumed_from = Some(loaded.step);
        self.checkpoints
            .resumed(&loaded, self.state.learner.iteration());
        Ok(())
    }

    /// Bad input when the restored run has already gone past the end its config sets
    /// (`run.epochs`, `run.max_iterations` lowered on resume below what it has done).
    pub fn check_not_past(&self) -> anyhow::Result<()> {
        let (r, c) = (&self.cfg.run, &self.state.counters);
        let (epochs, iterations) = (c.epochs_collected(), self.state.learner.iteration());
        let at = self
            .checkpoints
            .last_dir()
            .map_or(String::new(), |d| format!(" (checkpoint {})", d.display()));
        let past = |field: &str, set: u64, done: u64, what: &str| {
            bad_input(format!(
                "--set {field}={set}: {} has already done {done} {what}{at}; a resumed run only \
                 goes on, so give at least {done} (its config is unchanged)",
                self.run.root().display()
            ))
        };
        if r.epochs > 0 && epochs > r.epochs {
            return Err(past("run.epochs", r.epochs, epochs, "epochs"));
        }
        if r.max_iterations > 0 && iterations > r.max_iterations {
            return Err(past(
                "run.max_iterations",
                r.max_iterations,
                iterations,
                "iterations",
            ));
        }
        Ok(())
    }

    /// Drops this segment unused, removing the log file it opened.
    pub fn discard(self) {
        let path = self.log.path().to_path_buf();
        drop(self);
        let _ = std::fs::remove_file(path);
    }

    fn restore(&mut self, loaded: &Loaded) -> anyhow::Result<()> {
        let mut c = at_rest(&mut self.collection, &mut self.collecting, &mut self.bars);
        self.state.restore(&self.cfg, loaded, &mut c)?;
        let before = c.state.stats.transitions;
        drop(c);
        self.collecting.before = before;
        Ok(())
    }

    /// Runs the loop, then writes the final checkpoint; on an error the MCAP segment is
    /// flushed so that its curves up to the failure stay readable.
    pub fn run_to_end(mut self) -> anyhow::Result<Summary> {
        match self.execute() {
            Ok(ending) => self.finish(ending),
            Err(e) => {
                self.bars.clear();
                let _ = self.log.flush();
                Err(e)
            }
        }
    }

    /// The paper's loop (or the overlapped one) until done or stopped.
    fn execute(&mut self) -> anyhow::Result<Ending> {
        self.begin()?;
        let ending = loop {
            self.collecting.raise()?;
            if self.stop.load(Ordering::SeqCst) {
                if self.requeue.load(Ordering::SeqCst) {
                    tracing::info!("SIGUSR1: writing a checkpoint, then stopping for requeue");
                    break Ending::Requeue;
                }
                tracing::info!("stop requested: writing a checkpoint");
                break Ending::Stopped;
            }
            if let Some(left) = self.deadline_near() {
                tracing::info!(
                    "the batch job ends in {:.0} s: writing a checkpoint, then stopping for requeue",
                    left.as_secs_f64()
                );
                break Ending::Requeue;
            }
            if self.iteration_limit_reached() {
                break Ending::Finished;
            }
            let t = Instant::now();
            let more = match self.cfg.run.mode {
                Mode::Synchronous => self.synchronous_turn()?,
                Mode::Overlapped => self.overlapped_turn()?,
            };
            self.longest_turn = self.longest_turn.max(t.elapsed());
            if !more {
                break Ending::Finished;
            }
            self.collecting.raise()?;
            self.checkpoint_if_due()?;
        };
        let polled = self.collection.stop();
        self.collecting.take_in(&mut self.bars, polled);
        self.collecting.raise()?;
        Ok(ending)
    }

    /// The paper's schedule: collect an epoch, move it into the replay, run its iterations,
    /// start the next epoch with the updated policy. False when the run has collected all its
    /// epochs and run their iterations.
    fn synchronous_turn(&mut self) -> anyhow::Result<bool> {
        let closed = self.state.counters.closed;
        if !closed && !self.collector_finished() {
            self.collect_step()?;
        } else if !closed {
            self.close_epoch()?;
        } else if self.state.counters.updating() {
            self.update_once()?;
        } else if !self.start_next_epoch() {
            return Ok(false);
        }
        Ok(true)
    }

    /// The overlapped schedule: epoch `e + 1` is collected on the collector's thread while
    /// the learner runs epoch `e`'s iterations; the epoch closes when both are done.
    fn overlapped_turn(&mut self) -> anyhow::Result<bool> {
        let closed = self.state.counters.closed;
        if !closed && !self.collector_finished() {
            self.collection.start(&self.state.policy);
        }
        if self.state.counters.updating() {
            self.update_once()?;
            let polled = self.collection.poll(Duration::ZERO);
            self.collecting.take_in(&mut self.bars, polled);
        } else if self.collection.is_running() {
            let polled = self.collection.poll(Duration::from_millis(100));
            self.collecting.take_in(&mut self.bars, polled);
        } else if !closed {
            self.close_epoch()?;
            self.start_next_epoch();
        } else if !self.start_next_epoch() {
            // Only reached at the end, or when a finished run is given more epochs.
            return Ok(false);
        }
        Ok(true)
    }

    /// Logs the segment's `train/run` record and puts up the bars where the state is.
    fn begin(&mut self) -> anyhow::Result<()> {
        let record = RunRecord {
            segment: self
                .log
                .path()
                .file_name()
                .map(|s| s.to_string_lossy().into_owned()),
            variant: self.cfg.learner.variant.name().into(),
            seed: self.cfg.run.seed,
            mode: self.cfg.run.mode.name().into(),
            resumed_from: self.resumed_from,
        };
        self.log
            .log(RUN_TOPIC, self.state.learner.iteration(), &record)?;
        let max =
            at_rest(&mut self.collection, &mut self.collecting, &mut self.bars).max_transitions();
        let c = &self.state.counters;
        self.bars.begin_run(
            &self.cfg.run,
            self.state.learner.iteration(),
            c.epochs_collected(),
        );
        if !c.closed {
            self.bars.begin_collection(max, c.epoch);
        }
        if c.updating() {
            self.bars.begin_updates(c.budget - c.done, c.epoch);
        }
        Ok(())
    }

    fn collector_finished(&mut self) -> bool {
        !self.collection.is_running()
            && at_rest(&mut self.collection, &mut self.collecting, &mut self.bars).finished()
    }

    /// One collection step on this thread.
    fn collect_step(&mut self) -> anyhow::Result<()> {
        let mut c = at_rest(&mut self.collection, &mut self.collecting, &mut self.bars);
        let t = Instant::now();
        let k = c.step(&self.state.policy)?;
        drop(c);
        self.collecting.time += t.elapsed();
        self.bars.collected(k as u64);
        Ok(())
    }

    /// The collector's epoch is over: its transitions enter the replay, the next update budget
    /// is set, and the epoch's curves are logged.
    fn close_epoch(&mut self) -> anyhow::Result<()> {
        let mut c = at_rest(&mut self.collection, &mut self.collecting, &mut self.bars);
        let sigma = c.sigma();
        let stats = c.state.stats.clone();
        let moved = c.drain_into(&mut self.state.replay)?;
        drop(c);
        let run = &self.cfg.run;
        let counters = &mut self.state.counters;
        let epoch = counters.epoch;
        counters.total_transitions += moved;
        counters.closed = true;
        // `update_to_data` iterations per transition; the fraction carries over to the next
        // epoch, so any ratio is kept on average.
        (counters.budget, counters.budget_carry) = if self.state.replay.len() >= run.learning_starts
        {
            let owed = run.update_to_data * moved as f64 + counters.budget_carry;
            (owed.floor() as u64, owed.fract())
        } else {
            (0, 0.0)
        };
        counters.done = 0;
        let (budget, total_transitions) = (counters.budget, counters.total_transitions);
        if run.mode == Mode::Overlapped {
            // The next epoch is collected with the learner as it is now, beside the updates.
            self.state.policy = self.state.learner.policy();
        }
        let secs = std::mem::take(&mut self.collecting.time).as_secs_f64();
        let here = stats.transitions - std::mem::take(&mut self.collecting.before);
        let rate = if secs > 0.0 && here > 0 {
            here as f64 / secs
        } else {
            0.0
        };
        if rate > 0.0 {
            self.collect_rates.push(rate);
        }
        let (episode_cost, terms) = stats.mean_costs();
        let ratio = |s: u64, n: u64| if n == 0 { 0.0 } else { s as f64 / n as f64 };
        let record = EpochRecord {
            epoch,
            iteration: self.state.learner.iteration(),
            transitions: stats.transitions,
            total_transitions,
            episodes: stats.episodes,
            landing_tasks: stats.landing_tasks,
            landing_attempts: stats.landings,
            landing_successes: stats.landing_successes,
            landing_success_rate: ratio(stats.landing_successes, stats.landing_tasks),
            landing_attempt_success_rate: ratio(stats.landing_successes, stats.landings),
            inspection_tasks: stats.inspection_tasks,
            inspection_attempts: stats.inspections,
            inspection_successes: stats.inspection_successes,
            inspection_success_rate: ratio(stats.inspection_successes, stats.inspection_tasks),
            inspection_attempt_success_rate: ratio(stats.inspection_successes, stats.inspections),
            episode_cost,
            cost_terms: terms.into_iter().collect(),
            exploration_sigma: sigma,
            collect_transitions_per_s: rate,
            collect_seconds: secs,
        };
        self.log.log(EPOCH_TOPIC, epoch, &record)?;
        tracing::info!(
            "epoch {epoch}: {} transitions, {} episodes, landing {:.1} %, inspection {:.1} %, cost {:.1}, sigma {:.3}, {:.0} transitions/s; {budget} update iterations next",
            stats.transitions,
            stats.episodes,
            100.0 * record.landing_success_rate,
            100.0 * record.inspection_success_rate,
            episode_cost,
            sigma,
            rate,
        );
        self.last_epoch = Some(stats);
        self.bars.end_collection();
        self.bars.run_at(self.state.learner.iteration(), epoch + 1);
        self.bars.begin_updates(budget, epoch);
        Ok(())
    }

    /// Moves to the next epoch (false when the run has collected all its epochs).
    fn start_next_epoch(&mut self) -> bool {
        let e = self.cfg.run.epochs;
        let counters = &mut self.state.counters;
        if e != 0 && counters.epoch + 1 >= e {
            return false;
        }
        counters.epoch += 1;
        counters.closed = false;
        let epoch = counters.epoch;
        if self.cfg.run.mode == Mode::Synchronous {
            // The paper's schedule: the epoch after the updates acts with their result.
            self.state.policy = self.state.learner.policy();
        }
        let mut c = at_rest(&mut self.collection, &mut self.collecting, &mut self.bars);
        c.begin_epoch(epoch);
        let max = c.max_transitions();
        drop(c);
        self.bars.begin_collection(max, epoch);
        true
    }

    /// The evaluation during training after `epoch`'s updates, logged on `eval/protocol`.
    fn evaluate(&mut self, epoch: u64) -> anyhow::Result<()> {
        let it = self.state.learner.iteration();
        let policy = self.state.learner.policy();
        let r = self
            .periodic
            .evaluate(&self.run, &self.cfg, policy, epoch, it)
            .context("evaluation during training")?;
        self.log.log(EVAL_TOPIC, epoch, &r)?;
        tracing::info!(
            "eval after epoch {epoch} ({} episodes, {:.1} s): landing {:.1} %, inspection {:.1} % (the pilot alone: {:.1} %, {:.1} %)",
            r.episodes,
            r.seconds,
            100.0 * r.landing_success,
            100.0 * r.inspection_success,
            100.0 * r.unassisted_landing_success,
            100.0 * r.unassisted_inspection_success,
        );
        Ok(())
    }

    /// One learner iteration on a mini-batch of the replay, with its health check and curves.
    fn update_once(&mut self) -> anyhow::Result<()> {
        let s = &mut self.state;
        let mut hb = s
            .replay
            .sample(self.cfg.learner.batch_size)
            .map_err(|e| anyhow::anyhow!("sampling the replay: {e}"))?;
        if let Some((guide, scales)) = &self.guide {
            hb.prior = Some(crate::records::guide_actions(guide, &hb, *scales));
        }
        let batch = hb.to_device(s.replay.config(), s.learner.device());
        let stats = s.learner.update(&batch);
        if let Some(what) = health::bad_loss(&stats) {
            return Err(self.diverged(&what));
        }
        s.counters.done += 1;
        self.window.add(&stats);
        self.bars.updated();
        let it = s.learner.iteration();
        self.bars.run_at(it, s.counters.epochs_collected());
        if it.is_multiple_of(self.cfg.log.health_every) {
            self.check_parameters()?;
        }
        let c = &self.state.counters;
        let (phase_done, epoch) = (c.done == c.budget, c.epoch);
        if it.is_multiple_of(self.cfg.log.update_every) || phase_done {
            self.log_updates()?;
        }
        if phase_done && self.periodic.due(epoch) {
            self.evaluate(epoch)?;
        }
        Ok(())
    }

    /// Logs the window of iterations since the last `train/update` record.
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
        let learner = &self.state.learner;
        let decoder = learner.decoder.is_some();
        let record = UpdateRecord {
            iteration: learner.iteration(),
            epoch: self.state.counters.epoch,
            iterations: w.n,
            critic_loss: w.critic / n,
            actor_loss: actor,
            q1_mean: w.q1 / n,
            iterations_per_s: rate,
            decoder_loss: decoder.then(|| w.decoder / n),
            decoder_targets: if decoder {
                let targets = learner.config().decoder_targets.iter();
                targets
                    .zip(&w.groups)
                    .map(|(t, g)| (t.name.replace('-', "_"), g / n))
                    .collect()
            } else {
                Default::default()
            },
        };
        self.log.log(UPDATE_TOPIC, learner.iteration(), &record)?;
        Ok(())
    }

    /// The time left when the batch job's end is within [`deadline::margin`] of the figures
    /// measured so far.
    fn deadline_near(&self) -> Option<Duration> {
        let left = self
            .deadline
            .as_ref()?
            .remaining(std::time::SystemTime::now());
        (left <= deadline::margin(self.slowest_io, self.longest_turn)).then_some(left)
    }

    fn iteration_limit_reached(&self) -> bool {
        let m = self.cfg.run.max_iterations;
        m > 0 && self.state.learner.iteration() >= m
    }

    fn check_parameters(&self) -> anyhow::Result<()> {
        match health::bad_parameter(&self.state.learner.parameters()) {
            Some(what) => Err(self.diverged(&what)),
            None => Ok(()),
        }
    }

    fn diverged(&self, what: &str) -> anyhow::Error {
        anyhow::Error::new(health::diverged(
            what,
            self.state.learner.iteration(),
            self.state.counters.epoch,
            self.checkpoints.last_dir(),
        ))
    }

    /// Writes a checkpoint of the state as it is now (parameters checked first).
    fn checkpoint(&mut self) -> anyhow::Result<PathBuf> {
        self.check_parameters()?;
        let it = self.state.learner.iteration();
        let c = at_rest(&mut self.collection, &mut self.collecting, &mut self.bars);
        let step = self.state.progress_step(&c);
        if let Some(dir) = self.checkpoints.existing(step, it) {
            return Ok(dir);
        }
        if let Some(e) = &self.collecting.error {
            // Left in place: the loop raises it as the run's error after this attempt.
            anyhow::bail!("the collector failed ({e:#}); no checkpoint of its state is written");
        }
        // The curves reach the disk first, so a log always covers its newest checkpoint.
        let t = Instant::now();
        self.log.flush()?;
        let files = self.state.checkpoint_files(&c)?;
        drop(c);
        let written = self.checkpoints.write(step, it, &files)?;
        let seconds = t.elapsed();
        self.slowest_io = self.slowest_io.max(seconds);
        let record = CheckpointRecord {
            iteration: it,
            bytes: written.bytes,
            seconds: seconds.as_secs_f64(),
        };
        self.log.log(CHECKPOINT_TOPIC, step, &record)?;
        Ok(written.dir)
    }

    /// A periodic checkpoint: a failure (e.g. a full disk) is reported and training goes on;
    /// the earlier checkpoints are untouched.
    fn checkpoint_if_due(&mut self) -> anyhow::Result<()> {
        let it = self.state.learner.iteration();
        if self.checkpoints.due(it)
            && let Err(e) = self.checkpoint()
        {
            if e.downcast_ref::<HealthError>().is_some() {
                return Err(e);
            }
            tracing::error!("checkpoint failed, training goes on: {e:#}");
            self.checkpoints.attempted(it);
        }
        Ok(())
    }

    /// Writes the final checkpoint and closes the log segment.
    fn finish(mut self, ending: Ending) -> anyhow::Result<Summary> {
        self.log_updates()?;
        let dir = self.checkpoint().context("writing the final checkpoint")?;
        let staged_transitions = at_rest(&mut self.collection, &mut self.collecting, &mut self.bars)
            .state
            .staged
            .len() as u64;
        self.bars.clear();
        let (parameters_crc32, replay_crc32) = self.state.crcs();
        let rate = |s: u64, n: u64| (n > 0).then(|| s as f64 / n as f64);
        let last = self.last_epoch.as_ref();
        let summary = Summary {
            status: ending,
            run_dir: self.run.root().display().to_string(),
            checkpoint: dir.display().to_string(),
            variant: self.cfg.learner.variant.name().into(),
            mode: self.cfg.run.mode.name().into(),
            epochs_collected: self.state.counters.epochs_collected(),
            iterations: self.state.learner.iteration(),
            transitions: self.state.counters.total_transitions,
            staged_transitions,
            last_landing_success_rate: last
                .and_then(|e| rate(e.landing_successes, e.landing_tasks)),
            last_inspection_success_rate: last
                .and_then(|e| rate(e.inspection_successes, e.inspection_tasks)),
            collect_transitions_per_s: crate::stats::median(&self.collect_rates),
            update_iterations_per_s: crate::stats::median(&self.update_rates),
            parameters_crc32,
            replay_crc32,
            segment: self.log.path().display().to_string(),
        };
        let path = self.log.path().to_path_buf();
        self.log
            .finish()
            .with_context(|| format!("closing {}", path.display()))?;
        self.run.write_summary(&summary)?;
        Ok(summary)
    }
}
