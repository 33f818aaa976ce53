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
    let out = trainer(&["baseline", "--guide", "--guide-capture-deadline", "25"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--guide-capture-deadline"), "{err}");
    let out = trainer(&["baseline", "--guide", "--guide-capture", "never"]);
    assert_eq!(out.status.code(), Some(2));
    // The red's reach needs a red guide, and a positive distance.
    let out = trainer(&["baseline", "--guide", "--guide-red-reach", "1"]);
    assert_eq!(out.status.code(), Some(2));
    let red_reach = [
        "baseline",
        "--guide",
        "--guide-red",
        "--guide-red-reach",
        "0",
    ];
    let out = trainer(&red_reach);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--guide-red-reach"), "{err}");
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
    // The same flights; only the assisted one scores the assistant's red output.
    let unscored = |flight: &str, kind: &str| {
        let mut k = mirror[flight][kind].clone();
        let lights = k["lights"].as_object_mut().unwrap();
        lights.remove("red_scores");
        lights.remove("red_auc");
        k
    };
    assert_eq!(
        unscored("assisted", "landing"),
        unscored("unassisted", "landing")
    );
    assert_eq!(
        unscored("assisted", "inspection"),
        unscored("unassisted", "inspection")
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
    // `trainer baseline --guide` flies the same guide, with the lights shown or hidden as
    // `trainer eval --lights` does; hiding them changes the flights.
    let shown = with(&["baseline", "--guide"]);
    assert_eq!(shown["guide"], guide["assisted"]);
    let hidden = with(&["baseline", "--guide", "--lights", "hidden"]);
    let eval_hidden = with(&[
        "eval",
        "--assistant",
        "guide",
        "--lights",
        "hidden",
        "--out",
        &d("guide-hidden"),
    ]);
    assert_eq!(hidden["guide"], eval_hidden["assisted"]);
    let time = |j: &serde_json::Value| {
        j["guide"]["inspection"]["time_per_initial_distance_s_per_m"]
            .as_f64()
            .unwrap()
    };
    assert_ne!(time(&shown), time(&hidden), "{shown} {hidden}");
    // Set up as `baseline --guide` sets it up: a reach and red, recorded in the summary. Its
    // red, read from the goal, ranks the steps the pilot heads elsewhere perfectly.
    let red = [
        "--guide-reach",
        "0.8",
        "--guide-red",
        "--guide-red-reach",
        "100",
    ];
    let baseline_red: Vec<&str> = ["baseline", "--guide"]
        .iter()
        .chain(&red)
        .copied()
        .collect();
    let baseline_red = with(&baseline_red);
    let red_out = d("guide-red");
    let eval_red: Vec<&str> = ["eval", "--assistant", "guide", "--out", &red_out]
        .iter()
        .chain(&red)
        .copied()
        .collect();
    let eval_red = with(&eval_red);
    assert_eq!(baseline_red["guide"], eval_red["assisted"]);
    assert_eq!(eval_red["guide"]["reach_m"], 0.8);
    assert_eq!(eval_red["guide"]["red"], true);
    assert!(guide["guide"]["red"] == false, "{}", guide["guide"]);
    let landing = &eval_red["assisted"]["landing"]["lights"];
    assert!(
        landing["misdirected_steps"].as_u64().unwrap() > 0,
        "{landing}"
    );
    assert_eq!(landing["red_auc"], 1.0, "{landing}");
    assert_eq!(landing["red_precision"], 1.0, "{landing}");
    // They set up the guide of `--against guide` too.
    let against = with(&[
        "eval",
        "--assistant",
        "zero",
        "--against",
        "guide",
        "--guide-reach",
        "0.8",
        "--out",
        &d("zero-against-guide"),
    ]);
    assert_eq!(
        against["against"]["guide"]["reach_m"], 0.8,
        "{}",
        against["against"]
    );
    let reach = with(&["baseline", "--guide", "--guide-reach", "0.8"]);
    assert_eq!(against["against"]["figures"], reach["guide"]);
    // Guide flags set up a guide: without one they are bad input, even at their defaults.
    for flags in [["--guide-reach", "0.8"], ["--guide-capture", "on-request"]] {
        let args: Vec<&str> = ["eval", "--assistant", "zero"]
            .iter()
            .chain(&flags)
            .copied()
            .collect();
        let out = trainer(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--assistant guide"), "{err}");
    }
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
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(assistant.join("assistant.json")).unwrap())
            .unwrap();
    assert_eq!(j["variant"], meta["variant"], "{j}");
    assert!(
        f("landing_success") >= f("unassisted_landing_success") + 0.10,
        "{j}"
    );
    assert!(
        f("inspection_success") >= f("unassisted_inspection_success"),
        "{j}"
    );
    // Intervals, skill bands, failure causes and lights, and the pairing with the pilot alone.
    for k in ["landing_success_ci", "unassisted_inspection_success_ci"] {
        let ci = j[k].as_array().unwrap_or_else(|| panic!("{k} in {j}"));
        assert!(
            ci[0].as_f64().unwrap() <= ci[1].as_f64().unwrap(),
            "{k}: {j}"
        );
    }
    let lo = j["landing_success_ci"][0].as_f64().unwrap();
    let hi = j["landing_success_ci"][1].as_f64().unwrap();
    assert!(
        lo <= f("landing_success") && f("landing_success") <= hi,
        "{j}"
    );
    let bands: Vec<&str> = j["bands"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["band"].as_str().unwrap())
        .collect();
    assert_eq!(bands, ["novice", "intermediate", "skilled"]);
    for flight in ["assisted", "unassisted"] {
        for kind in ["landing", "inspection"] {
            let k = &j[flight][kind];
            let failed: u64 = k["failures"]
                .as_object()
                .unwrap()
                .values()
                .map(|v| v.as_u64().unwrap())
                .sum();
            assert_eq!(
                failed,
                k["tasks"].as_u64().unwrap() - k["successes"].as_u64().unwrap(),
                "{flight} {kind}: {k}"
            );
            assert!(k["lights"]["steps"].as_u64().unwrap() > 0, "{k}");
        }
    }
    let paired = &j["vs_unassisted"]["landing"];
    assert!(paired["mcnemar_p"].as_f64().unwrap() <= 1.0, "{paired}");
    for file in ["bands.csv", "failures.csv", "lights.png", "failures.png"] {
        assert!(dir.join("eval").join(file).is_file(), "{file}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Copies the committed assistant into `to`.
fn copy_assistant(to: &std::path::Path) {
    let from = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/assistant");
    for rel in [
        "assistant.json",
        "config.toml",
        "manifest.json",
        "policy_actor.bpk",
        "policy_encoder.bpk",
        "encoder/encoder.bpk",
        "encoder/encoder.json",
    ] {
        let dst = to.join(rel);
        std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
        std::fs::copy(from.join(rel), dst).unwrap();
    }
}

/// An exported assistant is flown only as its manifest describes it: a flipped byte, a
/// truncated file or a missing manifest is bad input naming the file, before anything flies.
#[test]
fn a_corrupt_exported_assistant_is_refused_naming_the_file() {
    let dir = scratch("corrupt-assistant");
    let eval = |a: &std::path::Path| {
        trainer(&[
            "eval",
            a.to_str().unwrap(),
            "--beta-step",
            "1",
            "--out",
            dir.join("eval").to_str().unwrap(),
        ])
    };
    for (case, file) in [
        ("flip", "policy_actor.bpk"),
        ("truncate", "encoder/encoder.bpk"),
        ("truncate", "config.toml"),
    ] {
        let a = dir.join(format!("{case}-{}", file.replace('/', "-")));
        copy_assistant(&a);
        let path = a.join(file);
        let mut bytes = std::fs::read(&path).unwrap();
        match case {
            "flip" => {
                let i = bytes.len() / 2;
                bytes[i] ^= 0x01;
            }
            _ => bytes.truncate(bytes.len() - 1),
        }
        std::fs::write(&path, bytes).unwrap();
        let out = eval(&a);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{case} {file}: {err}");
        assert!(err.contains(file), "{case} {file}: {err}");
    }
    let a = dir.join("no-manifest");
    copy_assistant(&a);
    std::fs::remove_file(a.join("manifest.json")).unwrap();
    let out = eval(&a);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("manifest"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The pilots' feedback types, hidden lights, the selection pilots and more pilot seeds: each
/// flag reaches the pilots (the summary says how they were set up), more seeds fly more tasks,
/// and two assistants flown on the same pilots pair task by task.
#[test]
fn eval_flies_other_pilots_and_pairs_two_assistants() {
    let dir = scratch("eval-pilots");
    let run = |args: &[&str], name: &str| {
        let out_dir = dir.join(name);
        let mut all = vec!["eval", "--beta-step", "0.5", "--json", "--out"];
        all.push(out_dir.to_str().unwrap());
        all.extend_from_slice(args);
        let out = trainer(&all);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        last_json(&out)
    };
    let base = run(&["--assistant", "guide"], "guide");
    assert_eq!(base["pilots"]["feedback"], "may-react");
    assert_eq!(base["pilots"]["lights"], "shown");
    let needs = run(&["--assistant", "guide", "--feedback", "needs-green"], "ng");
    assert_eq!(needs["pilots"]["feedback"], "needs-green");
    // The pilot alone never lands when it needs green, with no assistant to show it.
    assert_eq!(needs["unassisted_landing_success"], 0.0, "{needs}");
    let mixed = run(&["--assistant", "mirror", "--feedback", "mixed"], "mixed");
    assert_eq!(mixed["pilots"]["feedback"], "mixed");
    let hidden = run(&["--assistant", "guide", "--lights", "hidden"], "hidden");
    assert_eq!(hidden["pilots"]["lights"], "hidden");
    // The selection pilots fly the same missions, seeded from the config's eval.seeds.
    let selection = run(&["--assistant", "guide", "--selection"], "selection");
    assert_eq!(base["pilots"]["seeds"], 1000);
    assert_eq!(selection["pilots"]["seeds"], 7000);
    assert_eq!(selection["episodes"], base["episodes"]);
    assert_ne!(selection["unassisted"], base["unassisted"]);
    let three = run(
        &[
            "--assistant",
            "guide",
            "--pilot-seeds",
            "3",
            "--against",
            "zero",
        ],
        "three",
    );
    assert_eq!(three["pilots"]["pilot_seeds"], 3);
    assert_eq!(three["episodes"], 3 * base["episodes"].as_u64().unwrap());
    assert_eq!(three["assisted"]["landing"]["tasks"], 3 * 3 * 6);
    let a = &three["against"];
    assert_eq!(a["assistant"], "zero");
    let p = &a["paired"]["inspection"];
    // The zero assistant never captures: every inspection the guide gets is the guide's alone.
    assert_eq!(p["second_only"], 0, "{p}");
    assert_eq!(p["both"], 0, "{p}");
    assert!(p["mcnemar_p"].as_f64().unwrap() < 0.05, "{p}");
    for bad in [
        vec!["--assistant", "zero", "--pilot-seeds", "0"],
        vec!["--assistant", "zero", "--feedback", "sometimes"],
        vec!["--assistant", "zero", "--against", "/nonexistent/assistant"],
    ] {
        let mut all = vec!["eval", "--beta-step", "0.5"];
        all.extend(bad.iter());
        let out = trainer(&all);
        assert_eq!(out.status.code(), Some(2), "{bad:?}");
    }
    // 601 selection pilots from 7000 reach the validation protocol's 601st, seeded from 7000.
    let out_dir = dir.join("overlap");
    let out = trainer(&[
        "eval",
        "--assistant",
        "zero",
        "--selection",
        "--pilot-seeds",
        "601",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--selection"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
