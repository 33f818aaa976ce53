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
