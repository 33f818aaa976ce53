//! End-to-end tests of `trainer sweep` and `trainer compare` on `configs/sweeps/smoke.toml`
//! (two variants x two seeds of the smoke config): the real binary, its sweep killed with
//! SIGKILL and run again, bad sweep files, changed configs, the Slurm script. The Slurm job
//! array itself runs on a real one-node cluster in `scripts/slurm-test`.

mod support;

use serde_json::Value;
use std::path::Path;
use support::*;

const SMOKE: &str = "configs/sweeps/smoke.toml";
const RUNS: [&str; 4] = [
    "shared-td3/seed-1",
    "shared-td3/seed-2",
    "standard-td3/seed-1",
    "standard-td3/seed-2",
];

fn sweep(file: &str, dir: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["sweep", file, "--dir", dir.to_str().unwrap(), "--json"];
    args.extend_from_slice(extra);
    trainer(&args)
}

/// The sweep's `--json` row of `run`.
fn row<'a>(j: &'a Value, run: &str) -> &'a Value {
    j["runs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["run"] == run)
        .unwrap_or_else(|| panic!("{run} in {j}"))
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_string()
}

/// `trainer train` on the smoke config as the sweep's run `standard-td3/seed-1`, with `extra`
/// overrides, into `dir`: its `--json` summary.
fn train_standard_seed_1(dir: &Path, extra: &[&str]) -> Value {
    let mut args = vec!["train", "--config", "configs/smoke.toml"];
    for o in ["learner.variant=standard-td3", "run.seed=1"]
        .iter()
        .chain(extra)
    {
        args.extend(["--set", o]);
    }
    args.extend(["--run-dir", dir.to_str().unwrap(), "--json"]);
    run_ok(&args.into_iter().map(String::from).collect::<Vec<_>>())
}

/// The smoke sweep file's text, its base named absolutely, for copies written elsewhere.
fn smoke_sweep() -> String {
    let text = std::fs::read_to_string(root().join(SMOKE)).unwrap();
    let base = root().join("configs/smoke.toml");
    let relative = "base = \"../smoke.toml\"";
    assert!(text.contains(relative), "{text}");
    text.replace(relative, &format!("base = \"{}\"", base.display()))
}

#[test]
fn bad_sweep_files_exit_2_naming_the_file_and_the_field() {
    let dir = scratch("sweep-bad");
    let smoke = smoke_sweep();
    for (name, text, needles) in [
        (
            "typo.toml",
            smoke.replace("seeds = [1, 2]", "seedz = [1, 2]"),
            &["typo.toml", "seedz"][..],
        ),
        (
            "twice.toml",
            smoke.replace("name = \"standard-td3\"", "name = \"shared-td3\""),
            &["twice.toml", "variant[1].name"][..],
        ),
        (
            "variant.toml",
            smoke.replace("learner.variant=standard-td3", "learner.variant=td4"),
            &[
                "variant.toml",
                "standard-td3/seed-1",
                "learner.variant",
                "td4",
            ][..],
        ),
    ] {
        let file = write(&dir, name, &text);
        let out = sweep(&file, &dir.join("runs"), &[]);
        assert_eq!(out.status.code(), Some(2), "{name}: {}", stderr(&out));
        for n in needles {
            assert!(
                stderr(&out).contains(n),
                "{name}: {n:?} in {}",
                stderr(&out)
            );
        }
    }
    assert!(
        !dir.join("runs").exists(),
        "nothing is written for a bad sweep file"
    );
}

#[test]
fn the_slurm_array_covers_the_unfinished_runs_and_a_changed_config_is_refused() {
    let dir = scratch("sweep-emit");
    let out = sweep(SMOKE, &dir, &["--emit", "slurm"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let j = last_json(&out);
    assert_eq!(j["array"], "0-3%2", "{j}");
    assert_eq!(j["runs"].as_array().unwrap().len(), 4);
    assert!(j["signal_seconds"].as_u64().unwrap() >= 60, "{j}");
    let script = std::fs::read_to_string(j["script"].as_str().unwrap()).unwrap();
    for want in [
        "#SBATCH --array=0-3%2\n",
        "#SBATCH --requeue\n",
        "#SBATCH --open-mode=append\n",
        "#SBATCH --cpus-per-task=2\n",
        "#SBATCH --time=00:30:00\n",
        "#SBATCH --mem=2G\n",
        "  'standard-td3/seed-2'\n",
        "--threads 2 sweep \"$sweep\" --dir \"$dir\" --run \"$run\"",
        "trap 'forward USR1' USR1\n",
        "scontrol requeue \"$task\"",
    ] {
        assert!(script.contains(want), "{want:?} missing from\n{script}");
    }
    let signal = format!("#SBATCH --signal=B:USR1@{}\n", j["signal_seconds"]);
    assert!(script.contains(&signal), "{signal:?} in\n{script}");
    let manifest: Value =
        serde_json::from_slice(&std::fs::read(dir.join("sweep.json")).unwrap()).unwrap();
    let runs = manifest["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4);
    assert_eq!(runs[2]["name"], "standard-td3/seed-1");
    assert_eq!(
        runs[2]["overrides"],
        serde_json::json!(["learner.variant=standard-td3", "run.seed=1"])
    );
    let hash = runs[2]["config_sha256"].as_str().unwrap();
    assert!(hash.len() == 64 && hash.bytes().all(|b| b.is_ascii_hexdigit()));
    assert!(
        runs[2]["config"]
            .as_str()
            .unwrap()
            .contains("variant = \"standard-td3\"")
    );

    // The same sweep with longer episodes: every run was made with another config.
    let smoke = smoke_sweep();
    let changed = write(
        &scratch("sweep-emit-file"),
        "smoke.toml",
        &smoke.replace("overrides = []", "overrides = [\"env.max_steps=90\"]"),
    );
    let out = sweep(&changed, &dir, &[]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    for want in [
        "standard-td3/seed-2",
        "sweep.json",
        "env.max_steps: 60 -> 90",
        "--force",
    ] {
        assert!(stderr(&out).contains(want), "{want:?} in {}", stderr(&out));
    }
    let out = sweep(&changed, &dir, &["--emit", "slurm", "--force"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let manifest: Value =
        serde_json::from_slice(&std::fs::read(dir.join("sweep.json")).unwrap()).unwrap();
    assert_ne!(manifest["runs"][2]["config_sha256"].as_str().unwrap(), hash);

    let out = sweep(SMOKE, &dir, &["--run", "shared-td3/seed-9"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("shared-td3/seed-1"),
        "{}",
        stderr(&out)
    );
}

#[test]
#[ignore = "slow: runs smoke sweeps several times; run with --include-ignored"]
fn an_interrupted_sweep_skips_finished_runs_resumes_the_killed_one_and_ends_as_the_uninterrupted_one()
 {
    // The uninterrupted sweep, two runs at a time.
    let whole = scratch("sweep-whole");
    let out = sweep(SMOKE, &whole, &["--jobs", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let reference = last_json(&out);
    assert_eq!(reference["finished"], 4, "{reference}");

    // The same sweep, one run at a time, its process killed with SIGKILL while the second run
    // trains: the run's process sees its sweep gone and stops with a checkpoint.
    let cut = scratch("sweep-cut");
    let mut child = spawn(&["sweep", SMOKE, "--dir", cut.to_str().unwrap(), "--json"]);
    let second = cut.join(RUNS[1]);
    wait_until("the second run's first checkpoint", &mut child, || {
        !checkpoint_steps(&second).is_empty()
    });
    child.kill().unwrap();
    child.wait().unwrap();
    let stopped = || {
        std::fs::read(second.join("summary.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
            .is_some_and(|s| s["status"] == "stopped")
    };
    let start = std::time::Instant::now();
    while !stopped() {
        assert!(
            start.elapsed().as_secs() < 120,
            "the orphaned run did not stop"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }

    // Compared now, the unfinished runs are marked, not dropped.
    let out = trainer(&["compare", cut.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let j = last_json(&out);
    assert_eq!(
        (j["runs"].as_u64(), j["finished"].as_u64()),
        (Some(4), Some(1)),
        "{j}"
    );
    let md = std::fs::read_to_string(j["markdown"].as_str().unwrap()).unwrap();
    assert!(md.contains("| unfinished |"), "{md}");
    // Each with the command that finishes it: the sweep again.
    let again = format!(
        "finish it with `trainer sweep {SMOKE} --dir {}`",
        cut.display()
    );
    assert!(
        md.contains(&format!("seed 2 (training unfinished (stopped); {again})")),
        "{md}"
    );
    assert!(
        md.contains(&format!("seed 1 (not started; {again})")),
        "{md}"
    );

    // Emitted now, the job array leaves out the finished run.
    let out = sweep(SMOKE, &cut, &["--emit", "slurm"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let j = last_json(&out);
    assert_eq!(j["runs"], serde_json::json!(RUNS[1..]), "{j}");
    assert_eq!(j["array"], "0-2%2");
    let measured = j["measured_from"].as_str().unwrap();
    assert!(
        measured.contains("checkpoints the sweep's runs wrote"),
        "{measured}"
    );

    // Run again: the finished run is skipped, the killed one resumed, the others trained.
    let out = sweep(SMOKE, &cut, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let again = last_json(&out);
    for (run, action) in RUNS.iter().zip(["skip", "resume", "train", "train"]) {
        let (r, w) = (row(&again, run), row(&reference, run));
        assert_eq!(
            (r["action"].as_str(), r["status"].as_str()),
            (Some(action), Some("finished")),
            "{r}"
        );
        for key in ["parameters_crc32", "replay_crc32", "landing_success"] {
            assert_eq!(r[key], w[key], "{run} {key}: {r} vs {w}");
        }
    }
    let log = std::fs::read_to_string(second.join("run.log")).unwrap();
    for want in [
        "is gone: stopping this run",
        "resuming from",
        "final evaluation",
    ] {
        assert!(log.contains(want), "{want:?} in {log}");
    }

    // A sweep's run is the command line's run: the same resolved config, bit for bit.
    let cli = scratch("sweep-cli");
    let j = train_standard_seed_1(&cli, &[]);
    assert_eq!(
        j["parameters_crc32"],
        row(&reference, RUNS[2])["parameters_crc32"]
    );
    let config = |d: &Path| std::fs::read_to_string(d.join("config.toml")).unwrap();
    assert_eq!(config(&cli), config(&whole.join(RUNS[2])));

    // Everything finished: nothing runs, and no job array is left to submit.
    let out = sweep(SMOKE, &whole, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let j = last_json(&out);
    assert!(RUNS.iter().all(|r| row(&j, r)["action"] == "skip"), "{j}");
    let out = sweep(SMOKE, &whole, &["--emit", "slurm"]);
    assert!(last_json(&out)["script"].is_null());

    // The comparison of the finished sweep: both variants, every figure, the plots.
    let out = trainer(&["compare", whole.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let j = last_json(&out);
    assert_eq!(j["finished"], 4, "{j}");
    let md = std::fs::read_to_string(j["markdown"].as_str().unwrap()).unwrap();
    for want in [
        "## shared-td3\n",
        "## standard-td3\n",
        "| metric | mean | sd | n | paper | seed 1 | seed 2 |",
        "| landing success |",
        "| novice band: landing success |",
        "the validation protocol at betas 0, 0.25, 0.5, 0.75, 1",
        "## The paper's ordering\n",
        "| shared-td3 | standard-td3 | landing success |",
    ] {
        assert!(md.contains(want), "{want:?} in {md}");
    }
    // The paper's figures beside ours, and its ordering tested on both success rates.
    let rows = j["variants"][0]["rows"].as_array().unwrap();
    assert_eq!(rows[0]["paper"], serde_json::json!(0.976f32 as f64), "{j}");
    let ordering = j["ordering"].as_array().unwrap();
    assert_eq!(ordering.len(), 2, "{j}");
    assert_eq!(ordering[0]["pairs"], 4, "{j}");
    let csv = std::fs::read_to_string(j["results_csv"].as_str().unwrap()).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 20, "{csv}");
    assert!(csv.contains("\nshared-td3,landing_success,"), "{csv}");
    let plots = j["plots"].as_array().unwrap();
    assert_eq!(
        plots.len(),
        4,
        "success, cost, losses, eval during training"
    );
    for p in plots {
        let img = renderer::image_io::read_png(Path::new(p.as_str().unwrap())).unwrap();
        assert_eq!(img.width, 1000);
    }
    // Without lights' evaluations, the lights' rows have no values.
    let metric = |j: &Value, m: &str| -> Value {
        let rows = j["variants"][0]["rows"].as_array().unwrap();
        rows.iter().find(|r| r["metric"] == m).unwrap().clone()
    };
    const LIGHTS_ROWS: [&str; 4] = [
        "needs_green_landing_success",
        "needs_green_inspection_success",
        "needs_green_landing_of_may_react",
        "lights_inspection_time_saved",
    ];
    for m in LIGHTS_ROWS {
        assert_eq!(metric(&j, m)["n"], 0, "{m}: {j}");
    }

    // The lights' evaluations asked for later: every finished run is evaluated again, by
    // pilots who need green and with the lights hidden, its final evaluation left as it was.
    let fin = |run: &str| std::fs::read(whole.join(run).join("eval/final/summary.json")).unwrap();
    let finals: Vec<Vec<u8>> = RUNS.iter().map(|r| fin(r)).collect();
    let lit = write(
        &scratch("sweep-lights-file"),
        "smoke.toml",
        &smoke_sweep().replace(
            "beta_step = 0.25",
            "beta_step = 0.25\nalso = [\"needs-green\", \"lights-hidden\"]",
        ),
    );
    let out = sweep(&lit, &whole, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let j = last_json(&out);
    for (run, before) in RUNS.iter().zip(&finals) {
        let r = row(&j, run);
        assert_eq!(
            (r["action"].as_str(), r["status"].as_str()),
            (Some("evaluate"), Some("finished")),
            "{r}"
        );
        assert_eq!(
            &fin(run),
            before,
            "{run}: its final evaluation was flown again"
        );
        for (dir, feedback, lights) in [
            ("final-needs-green", "needs-green", "shown"),
            ("final-lights-hidden", "may-react", "hidden"),
        ] {
            let path = whole.join(run).join("eval").join(dir).join("summary.json");
            let e: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
            assert_eq!(e["pilots"]["feedback"], feedback, "{}", path.display());
            assert_eq!(e["pilots"]["lights"], lights, "{}", path.display());
            assert_eq!(e["beta_values"].as_array().unwrap().len(), 5);
        }
    }
    let log = std::fs::read_to_string(whole.join(RUNS[0]).join("run.log")).unwrap();
    assert!(log.contains("final evaluation, lights-hidden"), "{log}");
    let out = sweep(&lit, &whole, &[]);
    let again = last_json(&out);
    assert!(
        RUNS.iter().all(|r| row(&again, r)["action"] == "skip"),
        "{again}"
    );
    // Compared now, the lights' rows hold every seed.
    let out = trainer(&["compare", whole.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let j = last_json(&out);
    for m in &LIGHTS_ROWS[..2] {
        assert_eq!(metric(&j, m)["n"], 2, "{m}: {j}");
    }
    // The needs-green pilots' success as a share of the paper's pilots' is given wherever
    // that is not zero (the smoke runs may land on none of their tasks).
    let values = |m: &str| -> Vec<Option<f64>> {
        let row = metric(&j, m);
        let v = row["values"].as_array().unwrap();
        v.iter().map(|v| v["value"].as_f64()).collect()
    };
    let landed: Vec<bool> = values("landing_success")
        .iter()
        .map(|v| v.unwrap() > 0.0)
        .collect();
    let shared: Vec<bool> = values("needs_green_landing_of_may_react")
        .iter()
        .map(Option::is_some)
        .collect();
    assert_eq!(shared, landed, "{j}");
    let md = std::fs::read_to_string(j["markdown"].as_str().unwrap()).unwrap();
    assert!(
        md.contains("| needs green: landing success, share of may react's |"),
        "{md}"
    );

    // A longer run in the sweep file extends the finished runs: each is resumed to the new
    // length and evaluated again, and ends as the run trained to that length in one go.
    let longer = write(
        &scratch("sweep-longer-file"),
        "smoke.toml",
        &smoke_sweep().replace("overrides = []", "overrides = [\"run.epochs=4\"]"),
    );
    let out = sweep(&longer, &whole, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("standard-td3/seed-1: resumed with run.epochs=4"),
        "{}",
        stderr(&out)
    );
    let extended = last_json(&out);
    for run in RUNS {
        let r = row(&extended, run);
        assert_eq!(
            (r["action"].as_str(), r["status"].as_str()),
            (Some("resume"), Some("finished")),
            "{r}"
        );
        assert_ne!(
            r["parameters_crc32"],
            row(&reference, run)["parameters_crc32"]
        );
    }
    let direct = scratch("sweep-longer-cli");
    let j = train_standard_seed_1(&direct, &["run.epochs=4"]);
    let r = row(&extended, RUNS[2]);
    for key in ["parameters_crc32", "replay_crc32"] {
        assert_eq!(j[key], r[key], "{key}: {j} vs {r}");
    }
    assert_eq!(config(&direct), config(&whole.join(RUNS[2])));
    let out = sweep(&longer, &whole, &[]);
    let j = last_json(&out);
    assert!(RUNS.iter().all(|r| row(&j, r)["action"] == "skip"), "{j}");

    // Run directories compare too, grouped by their config's variant.
    let out_dir = scratch("sweep-compare-runs");
    let (a, b) = (whole.join(RUNS[0]), whole.join(RUNS[1]));
    let args = ["compare", a.to_str().unwrap(), b.to_str().unwrap()];
    let out = trainer(&[&args[..], &["--out", out_dir.to_str().unwrap(), "--json"]].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    let j = last_json(&out);
    assert_eq!(j["variants"].as_array().unwrap().len(), 1, "{j}");
    assert_eq!(j["variants"][0]["variant"], "shared-td3");
    assert_eq!(j["variants"][0]["rows"][0]["n"], 2);
}

#[test]
#[ignore = "slow: runs smoke sweeps several times; run with --include-ignored"]
fn a_failed_run_does_not_stop_the_others() {
    // One seed, two variants: the second diverges (its learning rate) and fails.
    let smoke = smoke_sweep();
    let file = write(
        &scratch("sweep-fail-file"),
        "fail.toml",
        &smoke.replace("seeds = [1, 2]", "seeds = [1]").replace(
            "overrides = [\"learner.variant=standard-td3\"]",
            "overrides = [\"learner.variant=standard-td3\", \"learner.lr=1e30\"]",
        ),
    );
    let dir = scratch("sweep-fail");
    let out = sweep(&file, &dir, &[]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let j = last_json(&out);
    assert_eq!(
        (j["finished"].as_u64(), j["failed"].as_u64()),
        (Some(1), Some(1)),
        "{j}"
    );
    let ok = row(&j, "shared-td3/seed-1");
    assert_eq!(ok["status"], "finished", "{ok}");
    let bad = row(&j, "standard-td3/seed-1");
    assert_eq!(
        (bad["status"].as_str(), bad["exit_code"].as_u64()),
        (Some("failed"), Some(1)),
        "{bad}"
    );
    let log = std::fs::read_to_string(bad["log"].as_str().unwrap()).unwrap();
    assert!(log.contains("training diverged"), "{log}");
    for want in ["1 of 2 runs failed: standard-td3/seed-1", "log: "] {
        assert!(stderr(&out).contains(want), "{want:?} in {}", stderr(&out));
    }
}

#[test]
#[ignore = "slow: trains a smoke run; run with --include-ignored"]
fn a_signal_during_a_final_evaluation_stops_it_and_the_next_sweep_evaluates_again() {
    // One short run whose final evaluation is the whole protocol (101 betas, 900-step
    // episodes): minutes, where a signal must stop it within a step.
    let smoke = smoke_sweep()
        .replace("seeds = [1, 2]", "seeds = [1]")
        .replace(
            "overrides = []",
            "overrides = [\"run.epochs=1\", \"env.max_steps=900\"]",
        )
        .replace("beta_step = 0.25", "beta_step = 0.01");
    let mut variants = smoke.split("[[variant]]");
    let head = variants.next().unwrap();
    let first = variants.next().unwrap();
    let eval = smoke.find("[eval]").unwrap();
    let text = format!("{head}[[variant]]{first}{}", &smoke[eval..]);
    assert!(!text.contains("standard-td3"), "{text}");
    let file = write(&scratch("sweep-eval-stop-file"), "one.toml", &text);
    let dir = scratch("sweep-eval-stop");
    let run = dir.join("shared-td3/seed-1");
    let log = run.join("run.log");
    let summary = run.join("eval/final/summary.json");
    for (action, signal_name) in [("train", "INT"), ("evaluate", "TERM")] {
        let mut child = spawn(&["sweep", &file, "--dir", dir.to_str().unwrap(), "--json"]);
        let before = std::fs::read_to_string(&log).map_or(0, |l| l.len());
        wait_until("the final evaluation", &mut child, || {
            std::fs::read_to_string(&log)
                .is_ok_and(|l| l[before..].contains("validation protocol, shared-td3"))
        });
        assert!(signal(child.id(), signal_name));
        let out = child.wait_with_output().unwrap();
        assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
        let j = last_json(&out);
        let r = row(&j, "shared-td3/seed-1");
        assert_eq!(
            (r["action"].as_str(), r["status"].as_str()),
            (Some(action), Some("stopped")),
            "{r}"
        );
        assert!(
            !summary.exists(),
            "a stopped evaluation left {}",
            summary.display()
        );
        let text = std::fs::read_to_string(&log).unwrap();
        let want = format!(
            "final evaluation stopped by a signal before its last episode; nothing of it is kept: `trainer sweep {file} --dir {}` evaluates it again",
            dir.display()
        );
        assert!(text[before..].contains(&want), "{}", &text[before..]);
        assert!(
            stderr(&out).contains("1 of 1 runs are not finished"),
            "{}",
            stderr(&out)
        );
    }
    // The training itself finished: its summary says so.
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["status"], "finished", "{s}");
}
