//! End-to-end tests: run the real `trainer` binary as a user would.

use std::path::PathBuf;
use std::process::{Command, Output};

fn trainer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("trainer runs")
}

/// The last stdout line, parsed as JSON.
fn last_json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().unwrap_or_else(|| {
        panic!(
            "no stdout; stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    serde_json::from_str(line).unwrap_or_else(|e| panic!("last line is not JSON ({e}): {line}"))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wingman-e2e-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn baseline_reproduces_the_paper_within_ten_points() {
    let dir = scratch("baseline");
    let csv = dir.join("baseline.csv");
    let out = trainer(&["baseline", "--json", "--out", csv.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j = last_json(&out);
    let landing = j["landing_success"].as_f64().unwrap();
    let inspection = j["inspection_success"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&landing) && (0.0..=1.0).contains(&inspection));
    assert!((landing - 0.488).abs() <= 0.10, "landing {landing}");
    assert!(
        (inspection - 0.226).abs() <= 0.10,
        "inspection {inspection}"
    );
    assert_eq!(j["episodes"].as_u64(), Some(606));
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 102, "header + 101 betas");
    assert!(text.lines().nth(1).unwrap().starts_with("0.00,"));
    assert!(text.lines().last().unwrap().starts_with("1.00,"));
}

#[test]
fn bad_config_exits_2_and_names_the_field() {
    let dir = scratch("badcfg");
    let cfg = dir.join("bad.toml");
    std::fs::write(&cfg, "[env.pilot]\nk_betta = 3.0\n").unwrap();
    let out = trainer(&["baseline", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("k_betta") && err.contains("bad.toml"), "{err}");
    let out = trainer(&["baseline", "--set", "env.num_envs=0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("env.num_envs"));
    let out = trainer(&["baseline", "--config", "/nonexistent.toml"]);
    assert_eq!(out.status.code(), Some(2));
    let out = trainer(&["no-such-command"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn bench_env_reports_steps_per_second() {
    let out = trainer(&[
        "bench",
        "env",
        "--json",
        "--steps",
        "20",
        "--repeats",
        "1",
        "--set",
        "env.num_envs=4",
    ]);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j = last_json(&out);
    assert!(j["env_steps_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(j["num_envs"].as_u64(), Some(4));
}

/// The reference assistants check the assisted path: `none` is `trainer baseline`, and the
/// mirror (the pilot's own action as the assistant's) reproduces the pilot alone to the bit
/// once the one rule of assisted flight it meets is out of play (stick jitter: the pilot reads
/// the assistant's motion against its own stick).
#[test]
fn reference_assistants_reproduce_the_unassisted_pilot() {
    let dir = scratch("reference-assistants");
    let d = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let grid = ["--beta-step", "0.25", "--json"];
    let with = |extra: &[&str]| {
        let args: Vec<&str> = extra.iter().chain(&grid).copied().collect();
        let out = trainer(&args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        last_json(&out)
    };
    let base = with(&["baseline", "--out", &d("baseline.csv")]);
    let none = with(&["eval", "--assistant", "none", "--out", &d("none")]);
    let read = |p: &str| std::fs::read_to_string(p).unwrap();
    assert_eq!(read(&d("baseline.csv")), read(&d("none/unassisted.csv")));
    assert_eq!(
        read(&d("none/assisted.csv")),
        read(&d("none/unassisted.csv"))
    );
    assert_eq!(none["landing_success"], base["landing_success"]);
    assert_eq!(none["inspection_success"], base["inspection_success"]);
    assert_eq!(none["episodes"], 30, "one flight of 5 betas x 6 missions");

    let jitter = "env.pilot.stick_jitter_std=0";
    let mirror = with(&[
        "eval",
        "--assistant",
        "mirror",
        "--set",
        jitter,
        "--out",
        &d("mirror"),
    ]);
    assert_eq!(read(&d("mirror/assisted.csv")).lines().count(), 6);
    assert_eq!(
        mirror["assisted"]["landing"],
        mirror["unassisted"]["landing"]
    );
    assert_eq!(
        mirror["assisted"]["inspection"],
        mirror["unassisted"]["inspection"]
    );
    assert_eq!(
        mirror["capture_request_ratio"], 1.0,
        "a capture for every request"
    );
    assert_eq!(mirror["episodes"], 60);

    let zero = with(&["eval", "--assistant", "zero", "--out", &d("zero")]);
    assert_eq!(zero["inspection_success"], 0.0, "no photo, no inspection");
    assert_eq!(zero["unassisted_landing_success"], base["landing_success"]);

    // The privileged guide: the upper reference, far above the pilot alone.
    let guide = with(&["eval", "--assistant", "guide", "--out", &d("guide")]);
    assert!(guide["landing_success"].as_f64().unwrap() >= 0.9, "{guide}");
    assert!(
        guide["inspection_success"].as_f64().unwrap() >= 0.9,
        "{guide}"
    );
    assert_eq!(guide["unassisted_landing_success"], base["landing_success"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The committed assistant helps the pilot: on a coarse grid of the protocol (11 betas), its
/// landing success is at least 10 points above the pilot alone's and its inspection success
/// above the pilot's, both flights measured in the same command (the full protocol's figures
/// are in docs/calibration.md).
#[test]
fn the_committed_assistant_beats_the_pilot_alone() {
    let dir = scratch("assistant");
    let assistant = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/assistant");
    let out = trainer(&[
        "eval",
        assistant.to_str().unwrap(),
        "--beta-step",
        "0.1",
        "--out",
        dir.join("eval").to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j = last_json(&out);
    let f = |k: &str| j[k].as_f64().unwrap();
    assert_eq!(j["variant"], "shared-td3");
    assert!(
        f("landing_success") >= f("unassisted_landing_success") + 0.10,
        "{j}"
    );
    assert!(
        f("inspection_success") >= f("unassisted_inspection_success"),
        "{j}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
