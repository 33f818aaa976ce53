//! End-to-end tests of the training server on `configs/smoke.toml`: the real `trainer` binary,
//! killed, signalled, fed corrupt checkpoints and bad configs, as a user would meet them.
//!
//! The tests that take more than about 30 s on a 2-core machine (each runs the smoke training
//! several times) are `#[ignore]`d: `cargo test -- --include-ignored` runs them (CI does, through
//! `scripts/test --include-ignored`).

mod support;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use support::*;
use trainer::metrics::{
    EPOCH_TOPIC, EVAL_TOPIC, EpochRecord, EvalRecord, RUN_TOPIC, UPDATE_TOPIC, UpdateRecord,
};
use trainer::train::state::Counters;

fn smoke(run_dir: &Path, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "train",
        "--config",
        "configs/smoke.toml",
        "--json",
        "--run-dir",
        run_dir.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec();
    for e in extra {
        a.push("--set".into());
        a.push(e.to_string());
    }
    a
}

/// The uninterrupted smoke run, computed once per test binary.
fn reference() -> &'static (PathBuf, serde_json::Value) {
    static REF: OnceLock<(PathBuf, serde_json::Value)> = OnceLock::new();
    REF.get_or_init(|| {
        let dir = scratch("reference");
        let j = run_ok(&smoke(&dir, &[]));
        assert_eq!(j["status"], "finished");
        assert_eq!(j["epochs_collected"], 3);
        assert!(j["iterations"].as_u64().unwrap() > 0);
        (dir, j)
    })
}

/// The schedule's counters of a checkpoint (its `state.json`), if readable.
fn counters(checkpoint: &Path) -> Option<Counters> {
    let bytes = std::fs::read(checkpoint.join("state.json")).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// CRC-32s of the checkpoint files whose bytes are deterministic: the replay, the collector and
/// env state, the learner's counters and RNG, the schedule. (The `.bpk` records also carry
/// burn's random parameter ids; the parameter values are compared through
/// `parameters_crc32`.)
fn deterministic_files(dir: &Path) -> Vec<(String, u32)> {
    ["replay.bin", "collector.bin", "learner.bin", "state.json"]
        .iter()
        .map(|n| {
            let b = std::fs::read(dir.join(n))
                .unwrap_or_else(|e| panic!("{}: {e}", dir.join(n).display()));
            (n.to_string(), crc32fast::hash(&b))
        })
        .collect()
}

/// `trainer resume DIR --json --set run.epochs=3`, which must succeed; its JSON line.
fn resume_to_three_epochs(dir: &Path) -> serde_json::Value {
    let args = [
        "resume",
        dir.to_str().unwrap(),
        "--json",
        "--set",
        "run.epochs=3",
    ];
    run_ok(&args.map(String::from))
}

fn assert_same_result(a: &serde_json::Value, b: &serde_json::Value) {
    for key in [
        "parameters_crc32",
        "replay_crc32",
        "iterations",
        "transitions",
    ] {
        assert_eq!(a[key], b[key], "{key}: {a} vs {b}");
    }
}

#[test]
#[ignore = "slow: trains the smoke run several times; run with --include-ignored"]
fn kill_9_then_resume_equals_the_uninterrupted_run_bit_for_bit() {
    let (ref_dir, ref_json) = reference();
    let dir = scratch("kill9");
    let args = smoke(&dir, &[]);
    let mut child = spawn(&args);
    // Kill once the first checkpoint is complete, while the run is still going.
    wait_until("the first checkpoint", &mut child, || {
        !checkpoint_steps(&dir).is_empty()
    });
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    assert!(!status.success(), "killed, not finished");
    let killed_at = *checkpoint_steps(&dir).last().unwrap();

    let out = trainer(&["resume", dir.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("resuming from"), "{}", stderr(&out));
    let j = last_json(&out);
    assert_eq!(j["status"], "finished");
    assert_same_result(&j, ref_json);
    assert!(killed_at < j["iterations"].as_u64().unwrap() + j["transitions"].as_u64().unwrap());

    // The final checkpoints hold the same replay, env and learner state, byte for byte.
    let last = |d: &Path| {
        d.join("checkpoints")
            .join(checkpoint_steps(d).last().unwrap().to_string())
    };
    assert_eq!(
        deterministic_files(&last(&dir)),
        deterministic_files(&last(ref_dir))
    );
    // Their counters name the layout of their binary files, which a resume checks.
    let layout = counters(&last(&dir)).map(|c| c.layout);
    assert_eq!(layout, Some(trainer::train::state::CHECKPOINT_LAYOUT));

    // Two segments (the killed one and the resumed one), each readable.
    let mut segs: Vec<PathBuf> = std::fs::read_dir(dir.join("logs"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    segs.sort();
    assert_eq!(segs.len(), 2, "{segs:?}");
    for s in &segs {
        let msgs =
            trainer::mcaplog::read_all(s).unwrap_or_else(|e| panic!("{}: {e:#}", s.display()));
        assert!(msgs.iter().any(|(t, _)| t == RUN_TOPIC), "{}", s.display());
    }
    let resumed = trainer::mcaplog::read_all(&segs[1]).unwrap();
    let record = |topic: &str| {
        let (_, v) = resumed
            .iter()
            .find(|(t, _)| t == topic)
            .unwrap_or_else(|| panic!("{topic} in {}", segs[1].display()));
        v.clone()
    };
    let epoch: EpochRecord = serde_json::from_value(record(EPOCH_TOPIC)).unwrap();
    for (field, v) in [
        ("landing_success_rate", epoch.landing_success_rate),
        ("inspection_success_rate", epoch.inspection_success_rate),
        ("episode_cost", epoch.episode_cost),
        ("exploration_sigma", epoch.exploration_sigma),
        ("collect_transitions_per_s", epoch.collect_transitions_per_s),
    ] {
        assert!(v.is_finite(), "{EPOCH_TOPIC}.{field}: {epoch:?}");
    }
    assert!(
        epoch
            .cost_terms
            .values
            .get("cooperation_xyz")
            .is_some_and(|v| v.is_finite()),
        "{EPOCH_TOPIC}.cost_cooperation_xyz: {epoch:?}"
    );
    // The smoke config evaluates after every epoch (its own episodes): the resumed run logged
    // the epochs it evaluated, with both flights' figures, and trained exactly as the
    // uninterrupted run (checked above), so evaluation drew on no training random stream.
    let eval: EvalRecord = serde_json::from_value(record(EVAL_TOPIC)).unwrap();
    assert_eq!(eval.episodes, 6, "{eval:?}");
    for v in [eval.landing_success, eval.unassisted_inspection_success] {
        assert!((0.0..=1.0).contains(&v), "{eval:?}");
    }
    // The report reads both segments (the killed one is cut short) and draws every plot.
    let out = trainer(&["report", dir.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let plots = last_json(&out)["plots"].as_array().unwrap().len();
    assert_eq!(plots, 6);
    assert!(dir.join("report").join("summary.txt").exists());

    let update: UpdateRecord = serde_json::from_value(record(UPDATE_TOPIC)).unwrap();
    for (field, v) in [
        ("critic_loss", Some(update.critic_loss)),
        ("actor_loss", Some(update.actor_loss)),
        ("q1_mean", Some(update.q1_mean)),
        ("decoder_loss", update.decoder_loss),
        (
            "decoder_outstanding_capture_time",
            update
                .decoder_targets
                .values
                .get("outstanding_capture_time")
                .copied(),
        ),
        ("iterations_per_s", Some(update.iterations_per_s)),
    ] {
        assert!(
            v.is_some_and(f64::is_finite),
            "{UPDATE_TOPIC}.{field}: {update:?}"
        );
    }
}

/// A run does not depend on the thread count. Three envs and a 128-unit LSTM are where it
/// would: the acting batch of three windows, split over two or three threads, would leave a
/// chunk of a single row, and at that width gemm's kernel for one row sums in another order
/// than its kernel for several. The same run on 1, 2 and 3 threads trains the same parameters
/// and replay, and records its thread count.
#[test]
#[ignore = "slow: trains the smoke run several times; run with --include-ignored"]
fn a_run_trains_the_same_on_any_thread_count() {
    let runs: Vec<serde_json::Value> = [1, 2, 3]
        .into_iter()
        .map(|threads| {
            let dir = scratch(&format!("threads-{threads}"));
            let args = smoke(&dir, &["env.num_envs=3", "learner.d_hidden=128"]);
            let out = command_on(threads, &args).output().expect("trainer runs");
            assert!(out.status.success(), "{args:?}: {}", stderr(&out));
            let inv: serde_json::Value =
                serde_json::from_slice(&std::fs::read(dir.join("invocation.json")).unwrap())
                    .unwrap();
            assert_eq!(inv["threads"], threads, "{inv}");
            last_json(&out)
        })
        .collect();
    assert_eq!(runs[0]["status"], "finished");
    assert!(runs[0]["iterations"].as_u64().unwrap() > 0);
    for other in &runs[1..] {
        assert_same_result(&runs[0], other);
    }
}

#[test]
#[ignore = "slow: trains the smoke run several times; run with --include-ignored"]
fn sigterm_writes_a_checkpoint_and_exits_0() {
    let (_, ref_json) = reference();
    let dir = scratch("sigterm");
    // No periodic checkpoints: whatever is on disk afterwards was written because of the signal.
    let args = smoke(&dir, &["checkpoint.every_iterations=0"]);
    let mut child = Watched::spawn(&args);
    let seg = dir.join("logs").join("seg-0000.mcap");
    wait_until("the log segment", &mut child.child, || seg.exists());
    // A second trainer on the same run directory is refused while this one runs.
    let out = trainer(&["resume", dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("another trainer process"),
        "{}",
        stderr(&out)
    );
    // Signalled in the middle of the run: once the first epoch is in the replay (its log
    // line), with its update phase and two more epochs to go.
    child.wait_for_line("epoch 0: ");
    sigterm(&child.child);
    let out = child.finish();
    assert!(
        out.status.success(),
        "exit {:?}: {}",
        out.status,
        stderr(&out)
    );
    let j = last_json(&out);
    assert_eq!(j["status"], "stopped", "{j}");
    assert!(stderr(&out).contains("stop requested"));
    assert_eq!(checkpoint_steps(&dir).len(), 1);
    assert!(
        Path::new(j["checkpoint"].as_str().unwrap())
            .join("manifest.json")
            .exists()
    );

    let j = run_ok(&["resume", dir.to_str().unwrap(), "--json"].map(String::from));
    assert_same_result(&j, ref_json);
}

#[test]
#[ignore = "slow: trains the smoke run several times; run with --include-ignored"]
fn sigusr1_stops_for_requeue_with_exit_75_and_the_resume_equals_the_reference() {
    let (_, ref_json) = reference();
    let dir = scratch("sigusr1");
    let args = smoke(&dir, &["checkpoint.every_iterations=0"]);
    let mut child = Watched::spawn(&args);
    child.wait_for_line("epoch 0: ");
    // A batch system's warning before the time limit, then (as Slurm does to every process
    // of a job) SIGTERM while the stop is under way: the second signal changes nothing.
    assert!(signal(child.child.id(), "USR1"));
    child.wait_for_line("stopping for requeue");
    signal(child.child.id(), "TERM");
    let out = child.finish();
    assert_eq!(out.status.code(), Some(75), "{}", stderr(&out));
    let j = last_json(&out);
    assert_eq!(j["status"], "requeue", "{j}");
    assert!(
        stderr(&out).contains("stopped for requeue"),
        "{}",
        stderr(&out)
    );
    assert_eq!(
        checkpoint_steps(&dir).len(),
        1,
        "one checkpoint, for the stop"
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["status"], "requeue");
    assert_eq!(summary["parameters_crc32"], j["parameters_crc32"]);

    let j = run_ok(&["resume", dir.to_str().unwrap(), "--json"].map(String::from));
    assert_eq!(j["status"], "finished");
    assert_same_result(&j, ref_json);
}

#[test]
fn a_batch_jobs_end_time_stops_the_run_for_requeue_before_it() {
    let dir = scratch("deadline");
    // The job ends 30 s from now: within the margin's 60 s floor already, so the loop's first
    // look at the deadline stops the run, before its first epoch, however fast it runs.
    let end = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs()
        + 30;
    let mut cmd = command(&smoke(&dir, &["run.epochs=40"]));
    cmd.env("SLURM_JOB_END_TIME", end.to_string());
    let out = cmd.output().unwrap();
    assert_eq!(out.status.code(), Some(75), "{}", stderr(&out));
    let log = stderr(&out);
    assert!(log.contains("(from SLURM_JOB_END_TIME)"), "{log}");
    assert!(
        log.contains("s: writing a checkpoint, then stopping for requeue"),
        "the deadline stops the run: {log}"
    );
    let j = last_json(&out);
    assert_eq!(j["status"], "requeue", "{j}");
    assert_eq!(j["epochs_collected"], 0, "stopped at the first check: {j}");
    assert!(
        Path::new(j["checkpoint"].as_str().unwrap())
            .join("manifest.json")
            .exists()
    );
}

#[test]
#[ignore = "slow: trains the smoke run several times; run with --include-ignored"]
fn overlapped_mode_is_deterministic_across_a_stop_and_resume() {
    let overlapped = ["run.mode=\"overlapped\""];
    let whole = run_ok(&smoke(&scratch("overlapped-whole"), &overlapped));
    assert_eq!(whole["mode"], "overlapped");
    assert_eq!(whole["epochs_collected"], 3);
    let dir = scratch("overlapped-stopped");
    let args = smoke(&dir, &overlapped);
    let mut child = spawn(&args);
    // Stop while the second epoch is collected beside the first epoch's updates: the first
    // checkpoint comes at iteration 100 (`checkpoint.every_iterations` of the smoke config),
    // in the first update phase; the signal must arrive before the run's end, hundreds of
    // iterations and two epochs later (the status check below says if it did not).
    wait_until("the first checkpoint", &mut child, || {
        !checkpoint_steps(&dir).is_empty()
    });
    sigterm(&child);
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        last_json(&out)["status"],
        "stopped",
        "the signal came too late"
    );
    let resumed = run_ok(&["resume", dir.to_str().unwrap(), "--json"].map(String::from));
    assert_same_result(&resumed, &whole);

    // A finished 2-epoch overlapped run given a third epoch equals the 3-epoch run too.
    let dir = scratch("overlapped-extend");
    run_ok(&smoke(&dir, &["run.mode=\"overlapped\"", "run.epochs=2"]));
    let extended = resume_to_three_epochs(&dir);
    assert_eq!(extended["epochs_collected"], 3);
    assert_same_result(&extended, &whole);
}

#[test]
#[ignore = "slow: trains the smoke run several times; run with --include-ignored"]
fn kill_9_mid_collection_then_resume_equals_the_uninterrupted_run() {
    let (_, ref_json) = reference();
    let dir = scratch("kill9-collecting");
    // What is timed: checkpoints every 18 ms of wall time, the only ones that can land while
    // an epoch is collected (iteration checkpoints come in update phases). A smoke epoch's
    // collection (60 steps of rendering, encoding and acting for 4 envs) takes about 0.25 s
    // on 2 cores (about 900 transitions/s), so about ten land in each; the test waits for one
    // of epoch 1 or 2 (bounded wait).
    let args = smoke(&dir, &["checkpoint.every_minutes=0.0003"]);
    let mut child = spawn(&args);
    let mid_collection = |c: Option<Counters>| c.is_some_and(|c| c.epoch >= 1 && !c.closed);
    let collecting = |d: &Path| {
        checkpoint_steps(d)
            .iter()
            .any(|s| mid_collection(counters(&d.join("checkpoints").join(s.to_string()))))
    };
    wait_until("a checkpoint taken mid-collection", &mut child, || {
        collecting(&dir)
    });
    child.kill().unwrap();
    child.wait().unwrap();
    // Keep only mid-collection checkpoints, so the resume starts from one of them.
    for s in checkpoint_steps(&dir) {
        let d = dir.join("checkpoints").join(s.to_string());
        if !mid_collection(counters(&d)) {
            std::fs::remove_dir_all(&d).unwrap();
        }
    }
    assert!(collecting(&dir));
    let j = run_ok(&["resume", dir.to_str().unwrap(), "--json"].map(String::from));
    assert_same_result(&j, ref_json);
}

#[test]
fn a_corrupt_checkpoint_is_skipped_with_a_clear_message() {
    let dir = scratch("corrupt");
    // Stop early (SIGTERM-free): a run of 1 epoch keeps its checkpoints for the test to damage.
    run_ok(&smoke(&dir, &["run.epochs=1", "checkpoint.keep_last=5"]));
    let steps = checkpoint_steps(&dir);
    assert!(steps.len() >= 2, "{steps:?}");
    let newest = dir
        .join("checkpoints")
        .join(steps.last().unwrap().to_string());
    let replay = newest.join("replay.bin");
    let mut bytes = std::fs::read(&replay).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&replay, &bytes).unwrap();
    // A resume now continues from the older checkpoint (and runs on to the 1-epoch end).
    let out = trainer(&["resume", dir.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("skipping checkpoint")
            && err.contains("replay.bin")
            && err.contains("corrupt"),
        "{err}"
    );
    let older = steps[steps.len() - 2];
    assert!(err.contains(&format!("checkpoints/{older}")), "{err}");

    // Truncate every checkpoint: nothing valid is left, which is bad input (exit 2).
    for s in checkpoint_steps(&dir) {
        let f = dir
            .join("checkpoints")
            .join(s.to_string())
            .join("collector.bin");
        let b = std::fs::read(&f).unwrap();
        std::fs::write(&f, &b[..b.len() / 3]).unwrap();
    }
    let out = trainer(&["resume", dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("no valid checkpoint"),
        "{}",
        stderr(&out)
    );
    assert!(stderr(&out).contains("manifest says"), "{}", stderr(&out));
}

/// Guided envs and the guide prior (a guide that captures in view and shows red farther than
/// its reach, read from critics' states that hold the pilot's estimate) keep the run
/// deterministic: a 2-epoch guided run given a third epoch equals the 3-epoch guided run, and
/// the guide changes what is learned.
#[test]
#[ignore = "slow: trains the smoke run several times; run with --include-ignored"]
fn a_guided_run_resumes_as_if_it_had_run_at_once() {
    let guided = [
        "exploration.guide_envs=2",
        "exploration.guide_reach_m=0.6",
        "exploration.guide_capture=\"in-view\"",
        "exploration.guide_red=true",
        "exploration.guide_red_reach_m=2.0",
        "learner.critic_goal_estimate=true",
        "learner.prior_target=\"guide\"",
        "learner.pilot_prior=2.0",
    ];
    let whole = run_ok(&smoke(&scratch("guided-whole"), &guided));
    assert_eq!(whole["epochs_collected"], 3);
    let (_, plain) = reference();
    assert_ne!(whole["parameters_crc32"], plain["parameters_crc32"]);
    assert_ne!(whole["replay_crc32"], plain["replay_crc32"]);
    let dir = scratch("guided-extend");
    let two: Vec<&str> = guided.iter().copied().chain(["run.epochs=2"]).collect();
    run_ok(&smoke(&dir, &two));
    let extended = resume_to_three_epochs(&dir);
    assert_same_result(&extended, &whole);
}

#[test]
#[ignore = "slow: trains the smoke run several times; run with --include-ignored"]
fn a_privileged_perception_run_trains_resumes_and_flies_on_the_true_view() {
    let privileged = ["perception.privileged=true"];
    let dir = scratch("privileged");
    let whole = run_ok(&smoke(&dir, &privileged));
    assert_eq!(whole["epochs_collected"], 3);
    // Other latents than the encoder's: other transitions, other parameters.
    let (_, plain) = reference();
    assert_ne!(whole["replay_crc32"], plain["replay_crc32"]);
    assert_ne!(whole["parameters_crc32"], plain["parameters_crc32"]);
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(cfg.contains("privileged = true"), "{cfg}");
    // The run's evaluation flies it on the true view too, and deterministically so.
    let eval = |name: &str| {
        let out = scratch(name);
        run_ok(
            &[
                "eval",
                dir.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "--beta-step",
                "1",
                "--json",
            ]
            .map(String::from),
        )
    };
    let (a, b) = (eval("privileged-eval-a"), eval("privileged-eval-b"));
    assert_eq!(a["landing_success"], b["landing_success"]);
    assert_eq!(a["inspection_success"], b["inspection_success"]);
    let extend = scratch("privileged-extend");
    let two: Vec<&str> = privileged.iter().copied().chain(["run.epochs=2"]).collect();
    run_ok(&smoke(&extend, &two));
    assert_same_result(&resume_to_three_epochs(&extend), &whole);
}

#[test]
#[ignore = "slow: trains the smoke run several times; run with --include-ignored"]
fn a_finished_run_resumes_for_more_epochs_as_if_it_had_run_them_at_once() {
    let (_, ref_json) = reference();
    let dir = scratch("extend");
    let j = run_ok(&smoke(&dir, &["run.epochs=2"]));
    assert_eq!(j["epochs_collected"], 2);
    let out = trainer(&["resume", dir.to_str().unwrap(), "--set", "learner.lr=0.1"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("may change only"), "{}", stderr(&out));
    // A shorter run than it has done is refused, the run left as it was.
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    let segments = std::fs::read_dir(dir.join("logs")).unwrap().count();
    let out = trainer(&["resume", dir.to_str().unwrap(), "--set", "run.epochs=1"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("--set run.epochs=1") && err.contains("has already done 2 epochs"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("config.toml")).unwrap(),
        cfg
    );
    assert_eq!(
        std::fs::read_dir(dir.join("logs")).unwrap().count(),
        segments
    );
    let j = resume_to_three_epochs(&dir);
    assert_same_result(&j, ref_json);
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(cfg.contains("epochs = 3"), "{cfg}");
}

#[test]
#[ignore = "slow: trains the smoke run several times; run with --include-ignored"]
fn eval_flies_a_checkpoint_beside_the_pilot_alone_and_exports_it() {
    let (ref_dir, _) = reference();
    let run = ref_dir.to_str().unwrap();
    let out = scratch("eval");
    let o = out.to_str().unwrap();
    let protocol = ["--beta-step", "0.5", "--set", "env.max_steps=120", "--json"];
    let args: Vec<String> = ["eval", run, "--out", o]
        .iter()
        .chain(&protocol)
        .map(|s| s.to_string())
        .collect();
    let a = run_ok(&args);
    for k in [
        "landing_success",
        "inspection_success",
        "unassisted_landing_success",
        "unassisted_inspection_success",
        "capture_request_ratio",
        "request_to_capture_steps",
        "paper_landing_success",
        "paper_unassisted_landing_success",
    ] {
        assert!(a.get(k).is_some(), "key {k} in {a}");
    }
    assert_eq!(a["episodes"], 36, "3 betas x 6 missions, twice: {a}");
    assert_eq!(
        (a["betas"].as_u64(), a["variant"].as_str()),
        (Some(3), Some("shared-td3"))
    );
    let assisted = std::fs::read_to_string(out.join("assisted.csv")).unwrap();
    assert_eq!(assisted.lines().count(), 4, "header + 3 betas:\n{assisted}");
    let png = renderer::image_io::read_png(&out.join("success.png")).unwrap();
    assert!(png.width > 0 && png.height > 0);
    let log = trainer::mcaplog::read_all(&out.join("eval.mcap")).unwrap();
    let beta_msgs = log.iter().filter(|(t, _)| t == "eval/beta").count();
    assert_eq!(beta_msgs, 6, "3 betas x 2 flights");
    assert!(log.iter().any(|(t, _)| t == "eval/summary"));

    // The pilot alone equals `trainer baseline` on the same config.
    let csv = out.join("baseline.csv");
    let b = run_ok(
        &[
            "baseline",
            "--config",
            ref_dir.join("config.toml").to_str().unwrap(),
            "--out",
            csv.to_str().unwrap(),
        ]
        .iter()
        .chain(&protocol)
        .map(|s| s.to_string())
        .collect::<Vec<_>>(),
    );
    assert_eq!(
        std::fs::read_to_string(&csv).unwrap(),
        std::fs::read_to_string(out.join("unassisted.csv")).unwrap()
    );
    assert_eq!(b["landing_success"], a["unassisted_landing_success"]);
    assert_eq!(b["inspection_success"], a["unassisted_inspection_success"]);

    // The same checkpoint flies the same episodes; so does its exported assistant.
    let again = run_ok(&args);
    assert_eq!(a["assisted"], again["assisted"]);
    let exported = scratch("assistant");
    run_ok(&["export", run, "--out", exported.to_str().unwrap(), "--json"].map(String::from));
    // It says how it was trained, and from which code, not where it lay on one machine.
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(exported.join("assistant.json")).unwrap()).unwrap();
    let with = &meta["trained_with"];
    assert_eq!(with["config_file"], "configs/smoke.toml", "{meta}");
    assert!(with["threads"].as_u64().is_some_and(|t| t >= 1), "{meta}");
    let commit = with["commit"].as_str().unwrap_or_default();
    assert!(
        commit.len() >= 40 && commit[..40].chars().all(|c| c.is_ascii_hexdigit()),
        "{meta}"
    );
    // The commit is the one the binary was built from, which `--version` names too.
    let head = std::process::Command::new("git")
        .args(["-C", env!("CARGO_MANIFEST_DIR"), "rev-parse", "HEAD"])
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&head.stdout).trim(), &commit[..40]);
    let version = trainer(&["--version"]);
    let version = String::from_utf8_lossy(&version.stdout);
    assert!(version.contains(&format!("(commit {commit})")), "{version}");
    assert!(meta.get("run_dir").is_none(), "{meta}");
    // Its config names the encoder it carries, relative to itself.
    let config = std::fs::read_to_string(exported.join("config.toml")).unwrap();
    let config: toml::Value = toml::from_str(&config).unwrap();
    assert_eq!(config["perception"]["encoder"].as_str(), Some("encoder"));
    let loaded =
        trainer::train::config::TrainConfig::load(Some(&exported.join("config.toml")), &[])
            .unwrap();
    assert_eq!(
        loaded.perception.encoder,
        std::path::absolute(exported.join("encoder")).unwrap()
    );
    let out2 = scratch("eval-exported");
    let e = run_ok(
        &[
            "eval",
            exported.to_str().unwrap(),
            "--out",
            out2.to_str().unwrap(),
        ]
        .iter()
        .chain(&protocol)
        .map(|s| s.to_string())
        .collect::<Vec<_>>(),
    );
    assert_eq!(a["assisted"], e["assisted"]);
    assert_eq!(a["iteration"], e["iteration"]);
    // An export never overwrites an assistant unless asked to, and never leaves half of one.
    let again = trainer(&["export", run, "--out", exported.to_str().unwrap()]);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(stderr(&again).contains("--force"), "{}", stderr(&again));
    let manifest = exported.join("manifest.json");
    let before = std::fs::read(&manifest).unwrap();
    run_ok(
        &[
            "export",
            run,
            "--out",
            exported.to_str().unwrap(),
            "--force",
            "--json",
        ]
        .map(String::from),
    );
    assert_eq!(
        std::fs::read(&manifest).unwrap(),
        before,
        "the same checkpoint, the same files"
    );
    let leftovers: Vec<_> = std::fs::read_dir(exported.parent().unwrap())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    assert_eq!(
        assisted,
        std::fs::read_to_string(out2.join("assisted.csv")).unwrap()
    );
    // Only env fields may change, and a missing checkpoint is bad input.
    let out = trainer(&["eval", run, "--set", "learner.lr=0.1"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let out = trainer(&["eval", run, "--checkpoint", "999999"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("999999"), "{}", stderr(&out));
}

/// From another working directory: the config's defaults (the committed encoder) resolve, the
/// run directory is where the command line says, and the run's copy of its config names its
/// paths absolutely; outputs that belong to no run are refused without --out.
#[test]
fn a_run_trains_from_any_working_directory() {
    let cwd = scratch("elsewhere");
    std::fs::create_dir_all(&cwd).unwrap();
    let config = root().join("configs/smoke.toml");
    let out = command(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--set",
        "run.epochs=1",
        "--set",
        "eval.every_epochs=0",
        "--run-dir",
        "run",
        "--json",
    ])
    .current_dir(&cwd)
    .output()
    .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let saved = std::fs::read_to_string(cwd.join("run/config.toml")).unwrap();
    let encoder = root().join("assets/perception/encoder");
    assert!(
        saved.contains(&format!("encoder = \"{}\"", encoder.display())),
        "{saved}"
    );
    let refused = |args: &[&str], needle: &str| {
        let out = command(args).current_dir(&cwd).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(needle), "{args:?}: {}", stderr(&out));
    };
    refused(&["compare", "run"], "--out DIR is needed");
    refused(&["eval", "--assistant", "zero"], "--out DIR is needed");
    assert!(
        !cwd.join("runs").exists(),
        "nothing written in the working directory"
    );
}

#[test]
fn malformed_configs_are_rejected_naming_the_field() {
    let dir = scratch("badcfg");
    let cases: &[(&str, &[&str])] = &[
        ("learner.lrr=0.1", &["learner", "lrr", "unknown field"]),
        ("run.epochs=\"many\"", &["run.epochs"]),
        ("learner.gamma=2.0", &["learner.gamma", "(0, 1]"]),
        (
            "learner.variant=\"td4\"",
            &["learner.variant", "shared-td3"],
        ),
        ("run.mode=\"async\"", &["run.mode", "overlapped"]),
        ("env.num_envs=0", &["env.num_envs"]),
        (
            "perception.encoder=\"/nonexistent/encoder\"",
            &["perception.encoder", "/nonexistent/encoder"],
        ),
        (
            "run.learning_starts=1",
            &["run.learning_starts", "batch_size"],
        ),
    ];
    for (set, needles) in cases {
        let out = trainer(&smoke(&dir, &[set]));
        assert_eq!(out.status.code(), Some(2), "--set {set}: {}", stderr(&out));
        let err = stderr(&out);
        for n in *needles {
            assert!(err.contains(n), "--set {set}: `{n}` not in: {err}");
        }
        assert!(
            !dir.join("config.toml").exists(),
            "--set {set} created a run"
        );
    }
    // A config file with an unknown section names the file.
    let bad = std::env::temp_dir().join(format!("wingman-bad-{}.toml", std::process::id()));
    std::fs::write(&bad, "[learnr]\nlr = 0.1\n").unwrap();
    let out = trainer(&[
        "train",
        "--config",
        bad.to_str().unwrap(),
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains(bad.to_str().unwrap()) && stderr(&out).contains("learnr"),
        "{}",
        stderr(&out)
    );
    // Resuming something that is not a run directory is bad input too.
    let out = trainer(&["resume", "/nonexistent/run"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("not a run directory"));
}

#[test]
fn nan_stops_training_and_keeps_the_last_good_checkpoint() {
    let dir = scratch("nan");
    // A good first epoch (its final checkpoint), then the run's config is changed by hand to
    // an absurd learning rate, which overflows the networks in the next update phase.
    run_ok(&smoke(&dir, &["run.epochs=1"]));
    let cfg_path = dir.join("config.toml");
    let cfg = std::fs::read_to_string(&cfg_path).unwrap();
    let lr = cfg
        .lines()
        .find(|l| l.starts_with("lr = "))
        .expect("the learner's lr in config.toml");
    std::fs::write(&cfg_path, cfg.replace(lr, "lr = 1e30")).unwrap();
    // As if the first segment had run on one thread: the resume on two records it.
    let inv_path = dir.join("invocation.json");
    let mut inv: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&inv_path).unwrap()).unwrap();
    assert_eq!(inv["threads"], 2, "{inv}");
    inv["threads"] = 1.into();
    std::fs::write(&inv_path, serde_json::to_vec(&inv).unwrap()).unwrap();
    let out = trainer(&["resume", dir.to_str().unwrap(), "--set", "run.epochs=2"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(err.contains("training diverged"), "{err}");
    let inv: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&inv_path).unwrap()).unwrap();
    assert_eq!(inv["resume_threads"], serde_json::json!([2]), "{inv}");
    let steps = checkpoint_steps(&dir);
    assert!(!steps.is_empty(), "{err}");
    let newest = dir
        .join("checkpoints")
        .join(steps.last().unwrap().to_string());
    assert!(
        err.contains(&format!("the last good checkpoint is {}", newest.display())),
        "{err}"
    );
    // It is complete: its manifest verifies every file.
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(newest.join("manifest.json")).unwrap()).unwrap();
    for (name, entry) in manifest["files"].as_object().unwrap() {
        let len = std::fs::metadata(newest.join(name)).unwrap().len();
        assert_eq!(Some(len), entry["len"].as_u64(), "{name}");
    }
}
