//! `trainer sweep FILE`: an ablation sweep ([`crate::sweep`]) on this machine, `--jobs` runs at
//! a time, each in a process of its own (`trainer sweep FILE --run NAME`, the same command a
//! Slurm array task runs) whose output goes to the run's `run.log`; or, with `--emit slurm`, a
//! job array script for the unfinished runs ([`crate::sweep::slurm`]).
//!
//! A run's process takes the run directory's lock (waiting for a process that is still
//! stopping), then: a finished run is skipped, a trained one evaluated, a run directory
//! resumed, anything else trained, and a run trained to its end gets its final evaluation in
//! `eval/final/` (and the lights' evaluations of `[eval] also` beside it). A failed run does
//! not stop the others; the summary lists each run's status and the command exits 1 unless
//! every run finished.
//!
//! Signals: SIGINT or SIGTERM to the sweep stops launching runs and is passed on to each
//! running run once (a second one again: it then exits at once). The runs' processes are in
//! process groups of their own and watch the sweep's process: if it dies (kill -9), each stops
//! as on SIGTERM (a checkpoint), and running the sweep again resumes them.

use crate::assistant::evaluate_checkpoint;
use crate::evaluation::{EvalSummary, EvaluationStopped, SUMMARY_FILE};
use crate::sweep::{PlannedRun, RunState, Sweep, checkpoint_step, evaluation_dir, final_eval_dir};
use crate::train::config::TrainConfig;
use crate::train::run_dir::{Invocation, RunLock};
use crate::train::summary::Ending;
use anyhow::Context;
use serde::Serialize;
use std::collections::VecDeque;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What `trainer sweep` was asked.
#[derive(Debug)]
pub struct SweepRequest {
    /// The sweep, opened.
    pub sweep: Sweep,
    pub mode: Mode,
    /// Runs at a time (at least 1).
    pub jobs: usize,
    /// Set aside the runs whose config changed and train them afresh.
    pub force: bool,
    /// `-v` count, passed on to the runs' processes.
    pub verbose: u8,
    pub json: bool,
}

/// What `trainer sweep` does with the sweep.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Every unfinished run, `jobs` at a time, each in its own process.
    All,
    /// Only the run `name`, in this process (`--run`); `parent` is the sweep process that
    /// launched it.
    One { name: String, parent: Option<u32> },
    /// Write the Slurm job array script instead of running (`--emit slurm`).
    EmitSlurm,
}

/// One run's outcome (a row of the summary, and the `--run` process's `--json` line).
#[derive(Clone, Debug, Serialize)]
pub struct Outcome {
    pub run: String,
    pub variant: String,
    pub seed: u64,
    pub dir: String,
    /// `skip`, `evaluate`, `resume` or `train`.
    pub action: &'static str,
    /// `finished`, `stopped`, `requeue` (stopped for requeue), `failed` or `not-started`.
    pub status: &'static str,
    pub exit_code: Option<i32>,
    pub seconds: Option<f64>,
    pub log: String,
    pub parameters_crc32: Option<u32>,
    pub replay_crc32: Option<u32>,
    /// The final evaluation's assisted success rates, averaged over betas.
    pub landing_success: Option<f32>,
    pub inspection_success: Option<f32>,
}

/// The sweep's `--json` line.
#[derive(Serialize)]
struct SweepJson<'a> {
    sweep_file: String,
    dir: String,
    manifest: String,
    runs: &'a [Outcome],
    finished: usize,
    failed: usize,
    unfinished: usize,
}

/// The Slurm script's `--json` line.
#[derive(Serialize)]
struct EmitJson {
    script: Option<String>,
    runs: Vec<String>,
    array: Option<String>,
    signal_seconds: Option<u64>,
    measured_from: Option<String>,
    manifest: String,
}

/// `trainer sweep`.
pub fn run(req: &SweepRequest) -> anyhow::Result<()> {
    let sweep = &req.sweep;
    match &req.mode {
        Mode::One { name, parent } => run_one(sweep, name, *parent, req.json),
        Mode::EmitSlurm => emit_slurm(sweep, req.force, req.json),
        Mode::All => run_all(sweep, req),
    }
}

/// A run's row as its directory tells it, after `action` (`exit_code`, `seconds`: of its
/// process, if one ran).
fn outcome(
    sweep: &Sweep,
    run: &PlannedRun,
    action: &'static str,
    exit_code: Option<i32>,
    seconds: Option<f64>,
) -> Outcome {
    let state = sweep.state(run);
    let summary = run.dir.read_summary();
    let status = match exit_code {
        _ if state == RunState::Finished => "finished",
        Some(0) => "stopped",
        Some(crate::error::EXIT_REQUEUE) => "requeue",
        Some(_) => "failed",
        None => "not-started",
    };
    let eval = EvalSummary::read(&final_eval_dir(&run.dir).join(SUMMARY_FILE)).ok();
    let finished = state == RunState::Finished;
    Outcome {
        run: run.name.clone(),
        variant: run.variant.clone(),
        seed: run.seed,
        dir: run.dir.root().display().to_string(),
        action,
        status,
        exit_code,
        seconds,
        log: run.dir.run_log().display().to_string(),
        parameters_crc32: summary.as_ref().map(|s| s.parameters_crc32),
        replay_crc32: summary.as_ref().map(|s| s.replay_crc32),
        landing_success: eval
            .as_ref()
            .filter(|_| finished)
            .map(|e| e.landing_success),
        inspection_success: eval.filter(|_| finished).map(|e| e.inspection_success),
    }
}

/// Every unfinished run, `req.jobs` at a time, each in its own process.
fn run_all(sweep: &Sweep, req: &SweepRequest) -> anyhow::Result<()> {
    for note in sweep.prepare(req.force)? {
        tracing::warn!("{note}");
    }
    let n = sweep.runs.len();
    let states: Vec<RunState> = sweep.runs.iter().map(|r| sweep.state(r)).collect();
    let count = |s: RunState| states.iter().filter(|&&x| x == s).count();
    eprintln!(
        "sweep {}: {n} runs in {}: {} finished (skipped), {} to evaluate, {} to resume, {} to train; {} at a time",
        sweep.file.display(),
        sweep.dir.display(),
        count(RunState::Finished),
        count(RunState::Evaluate),
        count(RunState::Resume),
        count(RunState::Train),
        req.jobs
    );
    let exe = std::env::current_exe().context("finding the trainer binary")?;
    let (tx, signals) = std::sync::mpsc::channel();
    let mut hook = signal_hook::iterator::Signals::new([
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
    ])?;
    let handle = hook.handle();
    let listener = std::thread::spawn(move || {
        for sig in hook.forever() {
            if tx.send(sig).is_err() {
                break;
            }
        }
    });
    let mut outcomes: Vec<Option<Outcome>> = vec![None; n];
    let mut queue: VecDeque<usize> = VecDeque::new();
    for (i, (run, state)) in sweep.runs.iter().zip(&states).enumerate() {
        if *state == RunState::Finished {
            outcomes[i] = Some(outcome(sweep, run, state.action(), None, None));
        } else {
            queue.push_back(i);
        }
    }
    let skipped = n - queue.len();
    let done = |o: &[Option<Outcome>]| (o.iter().filter(|o| o.is_some()).count() - skipped) as u64;
    let mut progress = crate::progress::Progress::new("sweep runs", queue.len() as u64);
    struct Running {
        index: usize,
        child: Child,
        action: &'static str,
        started: Instant,
    }
    let mut running: Vec<Running> = Vec::new();
    let mut stopping = false;
    loop {
        while !stopping && running.len() < req.jobs {
            let Some(i) = queue.pop_front() else { break };
            let run = &sweep.runs[i];
            let action = states[i].action();
            match spawn(&exe, sweep, run, req, action) {
                Ok(child) => {
                    tracing::info!(
                        "{}: {action} (pid {}, log {})",
                        run.name,
                        child.id(),
                        run.dir.run_log().display()
                    );
                    running.push(Running {
                        index: i,
                        child,
                        action,
                        started: Instant::now(),
                    });
                }
                Err(e) => {
                    tracing::error!("{}: could not start: {e:#}", run.name);
                    let mut o = outcome(sweep, run, action, Some(1), None);
                    o.status = "failed";
                    outcomes[i] = Some(o);
                }
            }
        }
        if running.is_empty() {
            break;
        }
        if let Ok(sig) = signals.recv_timeout(Duration::from_millis(100)) {
            stopping = true;
            tracing::warn!(
                "signal {sig}: no further runs start; passing it on to the {} running",
                running.len()
            );
            for r in &running {
                forward(&r.child, sig);
            }
        }
        let mut still = Vec::new();
        for mut r in running {
            match r.child.try_wait()? {
                None => still.push(r),
                Some(status) => {
                    let run = &sweep.runs[r.index];
                    let secs = r.started.elapsed().as_secs_f64();
                    let code = status.code().unwrap_or(128 + signal_of(&status));
                    let o = outcome(sweep, run, r.action, Some(code), Some(secs));
                    let crc = o
                        .parameters_crc32
                        .map_or(String::new(), |c| format!(", parameters_crc32 {c}"));
                    match o.status {
                        "failed" => tracing::error!(
                            "{}: failed (exit code {code}) after {secs:.1} s; see {}",
                            run.name,
                            o.log
                        ),
                        s => tracing::info!("{}: {s} after {secs:.1} s{crc}", run.name),
                    }
                    outcomes[r.index] = Some(o);
                    progress.set(done(&outcomes));
                }
            }
        }
        running = still;
    }
    progress.finish();
    handle.close();
    let _ = listener.join();
    let rows: Vec<Outcome> = outcomes
        .into_iter()
        .zip(&sweep.runs)
        .map(|(o, run)| o.unwrap_or_else(|| outcome(sweep, run, "none", None, None)))
        .collect();
    eprint!("{}", table(&rows));
    let failed = rows.iter().filter(|o| o.status == "failed").count();
    let finished = rows.iter().filter(|o| o.status == "finished").count();
    if req.json {
        crate::output::print_json_line(&SweepJson {
            sweep_file: sweep.file.display().to_string(),
            dir: sweep.dir.display().to_string(),
            manifest: sweep.manifest_path().display().to_string(),
            runs: &rows,
            finished,
            failed,
            unfinished: n - finished - failed,
        })?;
    }
    if failed > 0 {
        let names: Vec<&str> = rows
            .iter()
            .filter(|o| o.status == "failed")
            .map(|o| o.run.as_str())
            .collect();
        anyhow::bail!(
            "{failed} of {n} runs failed: {} (see their run.log)",
            names.join(", ")
        );
    }
    if finished < n {
        anyhow::bail!(
            "{} of {n} runs are not finished; run the sweep again to continue them",
            n - finished
        );
    }
    Ok(())
}

/// `trainer sweep FILE --dir DIR --run NAME` for one run, its output appended to its log.
fn spawn(
    exe: &Path,
    sweep: &Sweep,
    run: &PlannedRun,
    req: &SweepRequest,
    action: &str,
) -> anyhow::Result<Child> {
    use std::io::Write as _;
    use std::os::unix::process::CommandExt;
    let root = run.dir.root();
    std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
    let path = run.dir.run_log();
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    writeln!(
        log,
        "=== trainer sweep {}: {} {action}, at Unix time {now} ===",
        sweep.file.display(),
        run.name
    )?;
    let mut cmd = Command::new(exe);
    cmd.arg("--threads").arg(sweep.spec.threads.to_string());
    if req.verbose > 0 {
        cmd.arg(format!("-{}", "v".repeat(req.verbose.into())));
    }
    cmd.arg("sweep")
        .arg(&sweep.file)
        .arg("--dir")
        .arg(&sweep.dir)
        .arg("--run")
        .arg(&run.name)
        .arg("--parent")
        .arg(std::process::id().to_string())
        .arg("--json")
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        // Signals reach it through the sweep only, once each.
        .process_group(0);
    cmd.spawn()
        .with_context(|| format!("starting {}", exe.display()))
}

/// Passes signal `sig` on to `child`.
fn forward(child: &Child, sig: i32) {
    let Ok(pid) = i32::try_from(child.id()) else {
        return;
    };
    // SAFETY: kill(2) with the pid of a child this process has not reaped yet (so the pid
    // names that child) and a valid signal number; it touches no memory of this process.
    unsafe {
        libc::kill(pid, sig);
    }
}

/// The signal that ended a process, 0 if none.
fn signal_of(status: &std::process::ExitStatus) -> i32 {
    use std::os::unix::process::ExitStatusExt;
    status.signal().unwrap_or(0)
}

/// The summary table, for people.
fn table(rows: &[Outcome]) -> String {
    use std::fmt::Write as _;
    let w = rows.iter().map(|o| o.run.len()).max().unwrap_or(3).max(3);
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{:<w$}  {:<8}  {:<11}  {:>8}  {:>16}  {:>8}  {:>10}",
        "run", "action", "status", "seconds", "parameters_crc32", "landing", "inspection"
    );
    let pct = |x: Option<f32>| x.map_or("-".into(), |v| format!("{:.1} %", 100.0 * v));
    for o in rows {
        let _ = writeln!(
            t,
            "{:<w$}  {:<8}  {:<11}  {:>8}  {:>16}  {:>8}  {:>10}",
            o.run,
            o.action,
            o.status,
            o.seconds.map_or("-".into(), |s| format!("{s:.1}")),
            o.parameters_crc32.map_or("-".into(), |c| c.to_string()),
            pct(o.landing_success),
            pct(o.inspection_success),
        );
        if o.status == "failed" {
            let _ = writeln!(t, "{:<w$}  log: {}", "", o.log);
        }
    }
    t
}

/// Stops this process as on SIGTERM once the process `parent` is gone (its sweep was killed).
fn watch_parent(parent: u32) {
    std::thread::spawn(move || {
        loop {
            if std::os::unix::process::parent_id() != parent {
                tracing::warn!(
                    "the sweep process {parent} is gone: stopping this run (a checkpoint is written)"
                );
                let _ = signal_hook::low_level::raise(signal_hook::consts::SIGTERM);
                return;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    });
}

/// One run in this process: what its directory needs, then its final evaluation.
fn run_one(sweep: &Sweep, name: &str, parent: Option<u32>, json: bool) -> anyhow::Result<()> {
    let threads = sweep.spec.threads;
    // The CLI builds the pool for --threads; without it the sweep file's count applies.
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global();
    if rayon::current_num_threads() != threads {
        tracing::info!(
            "the sweep file asks for {threads} threads, this process has {} (the same run, at another speed)",
            rayon::current_num_threads()
        );
    }
    let run = sweep.run(name)?;
    sweep.verify(run)?;
    if let Some(p) = parent {
        watch_parent(p);
    }
    let root = run.dir.root();
    std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
    let started = Instant::now();
    let mut lock = Some(run.dir.lock_waiting()?);
    let state = sweep.state(run);
    tracing::info!("{}: {}", run.name, state.action());
    let held = |lock: &mut Option<RunLock>| lock.take().expect("the lock is held");
    let trained = match state {
        RunState::Train => {
            let inv = Invocation::new(Some(&sweep.spec.base), &run.overrides);
            let cfg = run.cfg.clone();
            Some(crate::train::start_locked(
                &run.dir,
                held(&mut lock),
                cfg,
                &inv,
            )?)
        }
        RunState::Resume => {
            let overrides = Sweep::extension_of(run).unwrap_or_default();
            let cfg = run.dir.resumed_config(&overrides)?;
            Some(crate::train::resume_locked(
                &run.dir,
                held(&mut lock),
                cfg,
                &overrides,
            )?)
        }
        RunState::Evaluate | RunState::Finished => None,
    };
    if let Some(s) = &trained {
        eprintln!("{}", s.line());
    }
    let end = |code: i32| {
        let o = outcome(
            sweep,
            run,
            state.action(),
            Some(code),
            Some(started.elapsed().as_secs_f64()),
        );
        if json {
            crate::output::print_json_line(&o)?;
        }
        anyhow::Ok(())
    };
    if let Some(s) = trained.as_ref().filter(|s| s.status != Ending::Finished) {
        let code = match s.status {
            Ending::Requeue => crate::error::EXIT_REQUEUE,
            _ => 0,
        };
        end(code)?;
        return s.requeue_as_error();
    }
    // The training segment has let go of the directory: take it again for the evaluation.
    let _lock = match lock.take() {
        Some(l) => l,
        None => run.dir.lock_waiting()?,
    };
    if sweep.state(run) != RunState::Finished {
        let stop = EvaluationSignals::catch()?;
        match final_evaluation(sweep, run, &stop.stop) {
            Err(e) if e.downcast_ref::<EvaluationStopped>().is_some() => {
                let requeue = stop.requeue.load(Ordering::SeqCst);
                let again = format!(
                    "`trainer sweep {} --dir {}` evaluates it again",
                    sweep.file.display(),
                    sweep.dir.display()
                );
                let msg = format!(
                    "{}: final evaluation stopped by a signal before its last episode; nothing of it is kept: {again}",
                    run.name
                );
                if requeue {
                    end(crate::error::EXIT_REQUEUE)?;
                    return Err(crate::error::StoppedForRequeue(msg).into());
                }
                eprintln!("{msg}");
                return end(0);
            }
            r => r?,
        }
    }
    end(0)
}

/// SIGINT, SIGTERM and SIGUSR1 caught while a run's final evaluation flies, which then stops
/// within a step; SIGUSR1 marks the stop as one for requeue, and a second SIGINT exits at once.
/// The handlers go when this does.
struct EvaluationSignals {
    stop: Arc<AtomicBool>,
    requeue: Arc<AtomicBool>,
    ids: Vec<signal_hook::SigId>,
}

impl EvaluationSignals {
    fn catch() -> anyhow::Result<Self> {
        use signal_hook::consts::{SIGINT, SIGTERM, SIGUSR1};
        let stop = Arc::new(AtomicBool::new(false));
        let requeue = Arc::new(AtomicBool::new(false));
        // `requeue` first, so a stop seen set by SIGUSR1 always sees it too.
        let ids = vec![
            signal_hook::flag::register_conditional_shutdown(SIGINT, 130, stop.clone())?,
            signal_hook::flag::register(SIGINT, stop.clone())?,
            signal_hook::flag::register(SIGTERM, stop.clone())?,
            signal_hook::flag::register(SIGUSR1, requeue.clone())?,
            signal_hook::flag::register(SIGUSR1, stop.clone())?,
        ];
        Ok(Self { stop, requeue, ids })
    }
}

impl Drop for EvaluationSignals {
    fn drop(&mut self) {
        for id in self.ids.drain(..) {
            signal_hook::low_level::unregister(id);
        }
    }
}

/// The final evaluation of a run trained to its end, on its last checkpoint, and the lights'
/// evaluations the sweep file asks for beside it: those its directory lacks.
fn final_evaluation(sweep: &Sweep, run: &PlannedRun, stop: &AtomicBool) -> anyhow::Result<()> {
    let summary = run.dir.read_summary().ok_or_else(|| {
        anyhow::anyhow!(
            "{}: no summary.json after training",
            run.dir.root().display()
        )
    })?;
    let step = checkpoint_step(&summary.checkpoint);
    let trained: TrainConfig = TrainConfig::load(Some(&run.dir.config()), &[])?;
    let protocol = envsim::validation::Protocol::paper(sweep.betas.clone());
    for which in sweep.missing_evaluations(run, step) {
        let mut cfg = trained.clone();
        if let Some(l) = which {
            l.apply(&mut cfg.env);
        }
        let out = evaluation_dir(&run.dir, which);
        // A summary of another evaluation must never stand beside this one's files.
        let _ = std::fs::remove_file(out.join(SUMMARY_FILE));
        let e = evaluate_checkpoint(&run.dir, &cfg, step, &protocol, &out, stop)?;
        eprintln!(
            "{}: {} ({} betas, {} episodes, {:.1} s): landing {:.1} %, inspection {:.1} % (the pilot alone: {:.1} %, {:.1} %); in {}",
            run.name,
            which.map_or("final evaluation".to_string(), |l| format!(
                "final evaluation, {}",
                l.name()
            )),
            e.betas,
            e.episodes,
            e.seconds,
            100.0 * e.landing_success,
            100.0 * e.inspection_success,
            100.0 * e.unassisted_landing_success,
            100.0 * e.unassisted_inspection_success,
            out.display()
        );
    }
    Ok(())
}

/// The Slurm job array of the unfinished runs.
fn emit_slurm(sweep: &Sweep, force: bool, json: bool) -> anyhow::Result<()> {
    for note in sweep.prepare(force)? {
        tracing::warn!("{note}");
    }
    let unfinished: Vec<&PlannedRun> = sweep
        .runs
        .iter()
        .filter(|r| sweep.state(r) != RunState::Finished)
        .collect();
    let names: Vec<String> = unfinished.iter().map(|r| r.name.clone()).collect();
    let manifest = sweep.manifest_path().display().to_string();
    if unfinished.is_empty() {
        eprintln!(
            "every run of {} is finished: no job array to submit",
            sweep.dir.display()
        );
        if json {
            crate::output::print_json_line(&EmitJson {
                script: None,
                runs: names,
                array: None,
                signal_seconds: None,
                measured_from: None,
                manifest,
            })?;
        }
        return Ok(());
    }
    let exe = std::env::current_exe().context("finding the trainer binary")?;
    let (path, signal, measured) = crate::sweep::slurm::emit(sweep, &unfinished, &exe)?;
    let array = format!(
        "0-{}{}",
        unfinished.len() - 1,
        sweep
            .spec
            .slurm
            .max_parallel
            .map_or(String::new(), |k| format!("%{k}"))
    );
    eprintln!(
        "wrote {}: a job array of {} tasks ({}); SIGUSR1 {signal} s before the time limit (sized from {}); submit it with\n  sbatch {}",
        path.display(),
        unfinished.len(),
        names.join(", "),
        measured.source,
        path.display()
    );
    if json {
        crate::output::print_json_line(&EmitJson {
            script: Some(path.display().to_string()),
            runs: names,
            array: Some(array),
            signal_seconds: Some(signal),
            measured_from: Some(measured.source),
            manifest,
        })?;
    }
    Ok(())
}
