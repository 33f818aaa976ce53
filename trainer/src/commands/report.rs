//! `trainer report RUN_DIR`: plots a run's MCAP curves (`RUN_DIR/logs/seg-NNNN.mcap`) to PNGs
//! and writes a one-page `summary.txt`, by default into `RUN_DIR/report`.
//!
//! The segments are read and merged by [`crate::curves`] (the later segment wins a repeated
//! step; segments cut short by a crash are warned about, and the warnings are listed in the
//! summary).
//!
//! Summarising ([`summarise`], [`summary_text`], [`plots`]) is pure; only [`run`],
//! [`crate::curves::read`] and [`write_plot`] touch files.
//! The plots need a TrueType font at run time (see [`crate::plot`]).

use crate::curves::{Curves, rates, series};
use crate::error::bad_input;
use crate::metrics::{EPOCH_TOPIC, EpochRecord, EvalRecord, UpdateRecord};
use crate::plot::{Line, Panel, num_text, write_plot};
use crate::train::run_dir::RunDir;
use anyhow::Context;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

/// The cost terms of any epoch, in `CostTerms::NAMES` order, unknown terms last.
fn cost_names(c: &Curves) -> Vec<String> {
    let names = envsim::costs::CostTerms::NAMES;
    let found: BTreeSet<&String> = c
        .epochs
        .values()
        .flat_map(|r| r.cost_terms.values.keys())
        .collect();
    let mut found: Vec<String> = found.into_iter().cloned().collect();
    found.sort_by_key(|k| names.iter().position(|n| k == n).unwrap_or(names.len()));
    found
}

/// The decoder's target groups of any update window, by name.
fn decoder_names(c: &Curves) -> Vec<String> {
    let found: BTreeSet<&String> = c
        .updates
        .values()
        .flat_map(|r| r.decoder_targets.values.keys())
        .collect();
    found.into_iter().cloned().collect()
}

fn cost_term(name: &str) -> impl Fn(&EpochRecord) -> f64 + '_ {
    move |r| r.cost_terms.values.get(name).copied().unwrap_or(f64::NAN)
}

fn decoder_target(name: &str) -> impl Fn(&UpdateRecord) -> f64 + '_ {
    move |r| {
        r.decoder_targets
            .values
            .get(name)
            .copied()
            .unwrap_or(f64::NAN)
    }
}

fn decoder_total(r: &UpdateRecord) -> f64 {
    r.decoder_loss.unwrap_or(f64::NAN)
}

/// A value at an epoch.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Point {
    pub epoch: u64,
    pub value: f64,
}

/// The figures of `summary.txt` (and of `--json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// From the last `train/run` record.
    pub variant: Option<String>,
    pub mode: Option<String>,
    pub seed: Option<u64>,
    /// `resumed_from` of each resumed segment, in order.
    pub resumed_from: Vec<u64>,
    pub segments: usize,
    pub epochs: usize,
    pub last_epoch: Option<u64>,
    pub total_transitions: Option<u64>,
    /// Learner iterations: the last `train/update` step or epoch `iteration`, whichever is later.
    pub iterations: Option<u64>,
    pub landing_last: Option<Point>,
    pub landing_best: Option<Point>,
    pub inspection_last: Option<Point>,
    pub inspection_best: Option<Point>,
    pub episode_cost_last: Option<Point>,
    /// The lowest episode cost.
    pub episode_cost_best: Option<Point>,
    /// The last `train/update`'s iteration, losses (`critic_loss`, `actor_loss`, `decoder_*`)
    /// and `q1_mean`.
    pub losses_iteration: Option<u64>,
    pub losses: BTreeMap<String, f64>,
    pub q1_mean: Option<f64>,
    /// Medians ([`crate::stats::median`], as `trainer train --json` computes them) of the
    /// measured (positive) rates.
    pub median_collect_transitions_per_s: Option<f64>,
    pub median_iterations_per_s: Option<f64>,
    /// The last evaluation during training (`eval/protocol`), if any.
    pub eval_last: Option<EvalRecord>,
    /// The evaluation during training with the highest assisted landing success (the
    /// earliest on ties).
    pub eval_best_landing: Option<EvalRecord>,
}

fn last_point(c: &Curves, figure: impl Fn(&EpochRecord) -> f64) -> Option<Point> {
    series(&c.epochs, figure).last().map(|&(e, value)| Point {
        epoch: e as u64,
        value,
    })
}

/// The highest (`lowest` false) or lowest value of an epoch series; the earliest on ties.
fn best_point(c: &Curves, figure: impl Fn(&EpochRecord) -> f64, lowest: bool) -> Option<Point> {
    let better = |a: f64, b: f64| if lowest { a < b } else { a > b };
    series(&c.epochs, figure)
        .into_iter()
        .fold(None, |best: Option<Point>, (e, value)| match best {
            Some(b) if !better(value, b.value) => Some(b),
            _ => Some(Point {
                epoch: e as u64,
                value,
            }),
        })
}

/// The finite value of a figure.
fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

pub fn summarise(c: &Curves) -> Summary {
    let last_run = c.runs.last();
    let last_update = c.updates.iter().next_back();
    let last_epoch = c.epochs.iter().next_back();
    let mut losses = BTreeMap::new();
    if let Some((_, r)) = last_update {
        let named = [
            ("critic_loss".to_string(), r.critic_loss),
            ("actor_loss".into(), r.actor_loss),
            ("decoder_loss".into(), decoder_total(r)),
        ];
        let targets = r
            .decoder_targets
            .values
            .iter()
            .map(|(name, &v)| (format!("decoder_{name}"), v));
        for (k, v) in named.into_iter().chain(targets) {
            if let Some(v) = finite(v) {
                losses.insert(k, v);
            }
        }
    }
    let values = |v: Vec<(f64, f64)>| -> Vec<f64> { v.into_iter().map(|p| p.1).collect() };
    Summary {
        variant: last_run.map(|r| r.variant.clone()),
        mode: last_run.map(|r| r.mode.clone()),
        seed: last_run.map(|r| r.seed),
        resumed_from: c.runs.iter().filter_map(|r| r.resumed_from).collect(),
        segments: c.segments,
        epochs: c.epochs.len(),
        last_epoch: last_epoch.map(|(&e, _)| e),
        total_transitions: last_epoch.map(|(_, r)| r.total_transitions),
        iterations: last_update
            .map(|(&s, _)| s)
            .max(last_epoch.map(|(_, r)| r.iteration)),
        landing_last: last_point(c, |r| r.landing_success_rate),
        landing_best: best_point(c, |r| r.landing_success_rate, false),
        inspection_last: last_point(c, |r| r.inspection_success_rate),
        inspection_best: best_point(c, |r| r.inspection_success_rate, false),
        episode_cost_last: last_point(c, |r| r.episode_cost),
        episode_cost_best: best_point(c, |r| r.episode_cost, true),
        losses_iteration: last_update.map(|(&s, _)| s),
        losses,
        q1_mean: last_update.and_then(|(_, r)| finite(r.q1_mean)),
        median_collect_transitions_per_s: crate::stats::median(&values(rates(&c.epochs, |r| {
            r.collect_transitions_per_s
        }))),
        median_iterations_per_s: crate::stats::median(&values(rates(&c.updates, |r| {
            r.iterations_per_s
        }))),
        eval_last: c.evals.values().next_back().cloned(),
        eval_best_landing: c
            .evals
            .values()
            .filter(|r| r.landing_success.is_finite())
            .fold(None::<&EvalRecord>, |best, r| match best {
                Some(b) if b.landing_success >= r.landing_success => Some(b),
                _ => Some(r),
            })
            .cloned(),
    }
}

fn opt_text<T>(x: Option<T>, f: impl Fn(T) -> String) -> String {
    x.map_or_else(|| "-".to_string(), f)
}

/// The one-page `summary.txt`; `warnings` are listed at its end.
pub fn summary_text(run_dir: &Path, s: &Summary, warnings: &[String]) -> String {
    let rate = |p: Option<Point>| {
        opt_text(p, |p| {
            format!("{:.1} % (epoch {})", 100.0 * p.value, p.epoch)
        })
    };
    let value =
        |p: Option<Point>| opt_text(p, |p| format!("{} (epoch {})", num_text(p.value), p.epoch));
    let n = |x: Option<f64>| opt_text(x, num_text);
    let mut t = String::new();
    let mut line = |label: &str, text: String| {
        writeln!(t, "{:<21} {text}", format!("{label}:")).expect("writing to a String");
    };
    line("run dir", run_dir.display().to_string());
    line("variant", opt_text(s.variant.clone(), |v| v));
    line("mode", opt_text(s.mode.clone(), |v| v));
    line("seed", opt_text(s.seed, |v| v.to_string()));
    let resumed = if s.resumed_from.is_empty() {
        String::new()
    } else {
        let its: Vec<String> = s.resumed_from.iter().map(u64::to_string).collect();
        format!(" (resumed from checkpoint {})", its.join(", "))
    };
    line("segments read", format!("{}{resumed}", s.segments));
    line(
        "epochs",
        format!(
            "{} (last epoch {})",
            s.epochs,
            opt_text(s.last_epoch, |e| e.to_string())
        ),
    );
    line(
        "total transitions",
        opt_text(s.total_transitions, |v| v.to_string()),
    );
    line(
        "learner iterations",
        opt_text(s.iterations, |i| i.to_string()),
    );
    for (label, last, best) in [
        ("landing success", s.landing_last, s.landing_best),
        ("inspection success", s.inspection_last, s.inspection_best),
    ] {
        line(label, format!("last {}, best {}", rate(last), rate(best)));
    }
    line(
        "episode cost",
        format!(
            "last {}, lowest {}",
            value(s.episode_cost_last),
            value(s.episode_cost_best)
        ),
    );
    line(
        "last losses",
        opt_text(s.losses_iteration, |i| format!("at iteration {i}")),
    );
    let mut keys: Vec<&String> = s.losses.keys().collect();
    keys.sort_by_key(|k| (loss_rank(k), k.as_str()));
    for k in keys {
        line(&format!("  {k}"), num_text(s.losses[k]));
    }
    line("  q1_mean", n(s.q1_mean));
    line(
        "median collection",
        format!("{} transitions/s", n(s.median_collect_transitions_per_s)),
    );
    line(
        "median update",
        format!("{} iterations/s", n(s.median_iterations_per_s)),
    );
    let pct = |x: f64| format!("{:.1} %", 100.0 * x);
    for (label, e) in [
        ("eval during training", &s.eval_last),
        ("  best landing", &s.eval_best_landing),
    ] {
        let text = opt_text(e.as_ref(), |r| {
            format!(
                "after epoch {}: landing {}, inspection {} (the pilot alone: {}, {})",
                r.epoch,
                pct(r.landing_success),
                pct(r.inspection_success),
                pct(r.unassisted_landing_success),
                pct(r.unassisted_inspection_success)
            )
        });
        line(label, text);
    }
    if !warnings.is_empty() {
        writeln!(t, "warnings:").expect("writing to a String");
        for w in warnings {
            writeln!(t, "  - {w}").expect("writing to a String");
        }
    }
    t
}

fn loss_rank(k: &str) -> usize {
    match k {
        "critic_loss" => 0,
        "actor_loss" => 1,
        "decoder_loss" => 2,
        _ => 3,
    }
}

/// The plots, by file name, each a column of panels.
pub fn plots(c: &Curves) -> Vec<(&'static str, Vec<Panel>)> {
    const EPOCH: &str = "epoch";
    const ITER: &str = "learner iteration";
    let e = |f: fn(&EpochRecord) -> f64| series(&c.epochs, f);
    let u = |f: fn(&UpdateRecord) -> f64| series(&c.updates, f);
    let one = |name: &str, pts| vec![(name.to_string(), pts)];
    let success = vec![
        ("landing".into(), e(|r| r.landing_success_rate)),
        ("inspection".into(), e(|r| r.inspection_success_rate)),
    ];
    let cost = one("episode cost", e(|r| r.episode_cost));
    let cost_terms: Vec<Line> = cost_names(c)
        .into_iter()
        .map(|name| {
            let pts = series(&c.epochs, cost_term(&name));
            (name, pts)
        })
        .collect();
    let mut losses = vec![
        Panel::new(
            "Critic loss",
            ITER,
            "critic loss",
            one("critic", u(|r| r.critic_loss)),
        )
        .logarithmic(),
        Panel::new(
            "Actor loss",
            ITER,
            "actor loss",
            one("actor", u(|r| r.actor_loss)),
        ),
    ];
    let mut decoder: Vec<Line> = Vec::new();
    if c.updates.values().any(|r| r.decoder_loss.is_some()) {
        decoder.push(("total".into(), u(decoder_total)));
    }
    for name in decoder_names(c) {
        let pts = series(&c.updates, decoder_target(&name));
        decoder.push((name, pts));
    }
    if !decoder.is_empty() {
        losses.push(Panel::new("Decoder loss", ITER, "decoder loss", decoder).logarithmic());
    }
    let per_episode = "mean cost per episode";
    let mut success = vec![
        Panel::new(
            "Success rate in training (tasks cut off by the time limit count as failures)",
            EPOCH,
            "success rate, %",
            success,
        )
        .percent(),
    ];
    if !c.evals.is_empty() {
        let v = |f: fn(&EvalRecord) -> f64| series(&c.evals, f);
        let lines = vec![
            ("landing, assisted".into(), v(|r| r.landing_success)),
            ("inspection, assisted".into(), v(|r| r.inspection_success)),
            (
                "landing, pilot alone".into(),
                v(|r| r.unassisted_landing_success),
            ),
            (
                "inspection, pilot alone".into(),
                v(|r| r.unassisted_inspection_success),
            ),
        ];
        success.push(
            Panel::new(
                "Evaluation during training (reduced validation protocol)",
                "after epoch",
                "success rate, %",
                lines,
            )
            .percent(),
        );
    }
    vec![
        ("success.png", success),
        (
            "cost.png",
            vec![
                Panel::new("Episode cost (lower is better)", EPOCH, per_episode, cost),
                Panel::new("Cost terms", EPOCH, per_episode, cost_terms),
            ],
        ),
        ("losses.png", losses),
        (
            "q.png",
            vec![Panel::new(
                "Q estimate",
                ITER,
                "mean Q1",
                one("q1_mean", u(|r| r.q1_mean)),
            )],
        ),
        (
            "exploration.png",
            vec![Panel::new(
                "Exploration noise",
                EPOCH,
                "sigma",
                one("sigma", e(|r| r.exploration_sigma)),
            )],
        ),
        (
            "throughput.png",
            vec![
                Panel::new(
                    "Collection throughput",
                    EPOCH,
                    "transitions/s",
                    one(
                        "collection",
                        rates(&c.epochs, |r| r.collect_transitions_per_s),
                    ),
                ),
                Panel::new(
                    "Update throughput",
                    ITER,
                    "iterations/s",
                    one("update", rates(&c.updates, |r| r.iterations_per_s)),
                ),
            ],
        ),
    ]
}

#[derive(Serialize)]
struct ReportJson<'a> {
    out: String,
    summary_txt: String,
    plots: Vec<String>,
    warnings: &'a [String],
    summary: &'a Summary,
}

/// `trainer report RUN_DIR [--out DIR]`.
pub fn run(run: &RunDir, out: &Path, json: bool) -> anyhow::Result<()> {
    let logs = run.logs();
    let (curves, warnings) = crate::curves::read(run)?;
    if curves.epochs.is_empty() {
        return Err(bad_input(format!(
            "{}: no {EPOCH_TOPIC} messages in {} readable segment(s)",
            logs.display(),
            curves.segments
        )));
    }
    let summary = summarise(&curves);
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let text = summary_text(run.root(), &summary, &warnings);
    let summary_path = out.join("summary.txt");
    crate::fsio::write_atomic(&summary_path, text.as_bytes())?;
    let mut written = Vec::new();
    for (name, panels) in plots(&curves) {
        let path = out.join(name);
        write_plot(&path, &panels)?;
        written.push(path.display().to_string());
    }
    print!("{text}");
    eprintln!(
        "wrote summary.txt and {} plots to {}",
        written.len(),
        out.display()
    );
    if json {
        crate::output::print_json_line(&ReportJson {
            out: out.display().to_string(),
            summary_txt: summary_path.display().to_string(),
            plots: written,
            warnings: &warnings,
            summary: &summary,
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::curves::merge;
    use crate::mcaplog::{Logger, read_segment};
    use crate::metrics::{EPOCH_TOPIC, RUN_TOPIC, RunRecord, UPDATE_TOPIC};
    use serde_json::Value;
    use serde_json::json;
    use std::path::PathBuf;

    /// A `train/epoch` value (without `step`), with a field of a later version.
    fn epoch(e: u64, landing: f64, inspection: f64, cost: f64) -> Value {
        let mut v = serde_json::to_value(EpochRecord {
            epoch: e,
            iteration: e * 100,
            transitions: 1000,
            total_transitions: (e + 1) * 1000,
            episodes: 10,
            landing_tasks: 10,
            landing_attempts: 10,
            landing_successes: (landing * 10.0) as u64,
            landing_success_rate: landing,
            landing_attempt_success_rate: landing,
            inspection_tasks: 10,
            inspection_attempts: 10,
            inspection_successes: (inspection * 10.0) as u64,
            inspection_success_rate: inspection,
            inspection_attempt_success_rate: inspection,
            episode_cost: cost,
            cost_terms: [
                ("landing_success".into(), cost / 2.0),
                ("red_light".into(), 0.25),
            ]
            .into_iter()
            .collect(),
            exploration_sigma: 0.2 - e as f64 * 0.01,
            collect_transitions_per_s: 1000.0 + e as f64 * 10.0,
            collect_seconds: 1.0,
        })
        .unwrap();
        v["some_future_field"] = "ignored".into();
        v
    }

    /// A `train/update` value (without `step`), with decoder losses.
    fn update(it: u64, critic: f64, ips: f64) -> Value {
        serde_json::to_value(UpdateRecord {
            iteration: it,
            epoch: it / 100,
            iterations: 100,
            critic_loss: critic,
            actor_loss: -critic * 10.0,
            q1_mean: critic * 5.0,
            iterations_per_s: ips,
            decoder_loss: Some(0.5),
            decoder_targets: [("oct".into(), 0.25), ("red".into(), 0.125)]
                .into_iter()
                .collect(),
        })
        .unwrap()
    }

    fn run_msg(segment: u64, resumed_from: Option<u64>) -> Value {
        serde_json::to_value(RunRecord {
            segment: Some(format!("seg-{segment:04}.mcap")),
            variant: "shared-td3".into(),
            seed: 7,
            mode: "synchronous".into(),
            resumed_from,
        })
        .unwrap()
    }

    /// `(topic, value + step)`, as `read_segment` returns it.
    fn msg(topic: &str, step: u64, mut v: Value) -> (String, Value) {
        v["step"] = step.into();
        (topic.to_string(), v)
    }

    #[test]
    fn later_segment_wins_and_series_are_by_step() {
        let a = vec![
            msg(RUN_TOPIC, 0, run_msg(0, None)),
            msg(EPOCH_TOPIC, 0, epoch(0, 0.1, 0.0, 9.0)),
            msg(EPOCH_TOPIC, 1, epoch(1, 0.2, 0.0, 8.0)),
            msg(EPOCH_TOPIC, 2, epoch(2, 0.3, 0.0, 7.0)),
            msg(UPDATE_TOPIC, 200, update(200, 1.0, 50.0)),
            msg("train/other", 2, json!({"x": 1})),
        ];
        let b = vec![
            msg(RUN_TOPIC, 100, run_msg(1, Some(100))),
            msg(EPOCH_TOPIC, 3, epoch(3, 0.5, 0.0, 5.0)),
            msg(EPOCH_TOPIC, 2, epoch(2, 0.9, 0.0, 6.0)),
            msg(UPDATE_TOPIC, 200, update(200, 2.0, 60.0)),
            (EPOCH_TOPIC.into(), json!({"no_step": 1})),
            (EPOCH_TOPIC.into(), json!(3.0)),
        ];
        let c = merge(vec![a, b]);
        assert_eq!(c.segments, 2);
        assert_eq!(c.epochs.keys().copied().collect::<Vec<_>>(), [0, 1, 2, 3]);
        assert_eq!(
            series(&c.epochs, |r| r.landing_success_rate),
            [(0.0, 0.1), (1.0, 0.2), (2.0, 0.9), (3.0, 0.5)]
        );
        assert_eq!(series(&c.updates, |r| r.critic_loss), [(200.0, 2.0)]);
        assert_eq!(c.runs.len(), 2);
        assert_eq!(c.runs[1].resumed_from, Some(100));
    }

    #[test]
    fn summary_figures_on_a_tiny_fixture() {
        let mut nan_epoch = epoch(3, 0.5, 0.5, 6.0);
        nan_epoch["collect_transitions_per_s"] = Value::Null; // a NaN, as serde_json writes it
        let seg = vec![
            msg(RUN_TOPIC, 0, run_msg(0, None)),
            msg(EPOCH_TOPIC, 0, epoch(0, 0.0, 0.0, 9.0)),
            msg(EPOCH_TOPIC, 1, epoch(1, 0.75, 0.25, 5.0)),
            msg(EPOCH_TOPIC, 2, epoch(2, 0.75, 0.5, 5.0)),
            msg(EPOCH_TOPIC, 3, nan_epoch),
            msg(UPDATE_TOPIC, 150, update(150, 4.0, 40.0)),
            msg(UPDATE_TOPIC, 300, update(300, 2.0, 80.0)),
            msg(UPDATE_TOPIC, 350, update(350, 1.0, 30.0)),
            msg(UPDATE_TOPIC, 400, update(400, 0.5, 100.0)),
            msg(UPDATE_TOPIC, 10, update(10, 9.0, 0.0)), // no time measured
        ];
        let seg1 = vec![msg(RUN_TOPIC, 300, run_msg(1, Some(300)))];
        let s = summarise(&merge(vec![seg, seg1]));
        let p = |epoch, value| Some(Point { epoch, value });
        let losses = [
            ("actor_loss", -5.0),
            ("critic_loss", 0.5),
            ("decoder_loss", 0.5),
            ("decoder_oct", 0.25),
            ("decoder_red", 0.125),
        ];
        let expected = Summary {
            variant: Some("shared-td3".into()),
            mode: Some("synchronous".into()),
            seed: Some(7),
            resumed_from: vec![300],
            segments: 2,
            epochs: 4,
            last_epoch: Some(3),
            total_transitions: Some(4000),
            iterations: Some(400),
            landing_last: p(3, 0.5),
            landing_best: p(1, 0.75),
            inspection_last: p(3, 0.5),
            inspection_best: p(2, 0.5),
            episode_cost_last: p(3, 6.0),
            episode_cost_best: p(1, 5.0),
            losses_iteration: Some(400),
            losses: losses.iter().map(|&(k, v)| (k.to_string(), v)).collect(),
            q1_mean: Some(2.5),
            median_collect_transitions_per_s: Some(1010.0),
            median_iterations_per_s: Some(60.0),
            eval_last: None,
            eval_best_landing: None,
        };
        assert_eq!(s, expected);
        let t = summary_text(Path::new("runs/x"), &s, &["seg-0001.mcap: cut".into()]);
        for want in [
            "run dir:              runs/x\n",
            "variant:              shared-td3\n",
            "seed:                 7\n",
            "segments read:        2 (resumed from checkpoint 300)\n",
            "epochs:               4 (last epoch 3)\n",
            "total transitions:    4000\n",
            "learner iterations:   400\n",
            "landing success:      last 50.0 % (epoch 3), best 75.0 % (epoch 1)\n",
            "inspection success:   last 50.0 % (epoch 3), best 50.0 % (epoch 2)\n",
            "episode cost:         last 6 (epoch 3), lowest 5 (epoch 1)\n",
            "last losses:          at iteration 400\n",
            "  critic_loss:        0.5\n  actor_loss:         -5\n  decoder_loss:       0.5\n",
            "  q1_mean:            2.5\n",
            "median collection:    1010 transitions/s\n",
            "median update:        60 iterations/s\n",
            "warnings:\n  - seg-0001.mcap: cut\n",
            "eval during training: -\n",
        ] {
            assert!(t.contains(want), "{want:?} missing from\n{t}");
        }
        // With evaluations during training: the last, and the best for landing.
        let ev = |epoch: u64, landing: f64| EvalRecord {
            epoch,
            iteration: 100 * epoch,
            episodes: 6,
            landing_success: landing,
            inspection_success: 0.25,
            unassisted_landing_success: 0.5,
            unassisted_inspection_success: 0.125,
            capture_request_ratio: f64::NAN,
            request_to_capture_steps: f64::NAN,
            seconds: 1.0,
        };
        let with = Summary {
            eval_last: Some(ev(3, 0.5)),
            eval_best_landing: Some(ev(1, 0.75)),
            ..s
        };
        let t = summary_text(Path::new("runs/x"), &with, &[]);
        for want in [
            "eval during training: after epoch 3: landing 50.0 %, inspection 25.0 % (the pilot alone: 50.0 %, 12.5 %)\n",
            "  best landing:       after epoch 1: landing 75.0 %",
        ] {
            assert!(t.contains(want), "{want:?} missing from\n{t}");
        }
        assert!(t.lines().count() < 40, "one page");
    }

    #[test]
    fn plots_name_their_lines() {
        let seg = vec![
            msg(EPOCH_TOPIC, 0, epoch(0, 0.0, 0.0, 9.0)),
            msg(UPDATE_TOPIC, 100, update(100, 1.0, 10.0)),
        ];
        let plots = plots(&merge(vec![seg]));
        let names = |file: &str| -> Vec<Vec<String>> {
            let (_, panels) = plots.iter().find(|p| p.0 == file).expect("plot");
            let line_names = |p: &Panel| p.lines.iter().map(|l| l.0.clone()).collect();
            panels.iter().map(line_names).collect()
        };
        assert_eq!(names("cost.png")[1], ["landing_success", "red_light"]);
        assert_eq!(names("losses.png")[2], ["total", "oct", "red"]);
        assert_eq!(names("throughput.png").len(), 2);
    }

    fn temp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("wingman-report-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn writes_plots_and_summary_from_segments_one_cut_short() {
        let run_dir = temp_dir("e2e");
        let logs = RunDir::new(&run_dir).logs();
        std::fs::create_dir_all(&logs).unwrap();
        // Segment 0: complete; epochs 0..=3, updates every 100 iterations.
        let mut log = Logger::new(&logs.join("seg-0000.mcap")).unwrap();
        log.log(RUN_TOPIC, 0, &run_msg(0, None)).unwrap();
        for e in 0..4 {
            log.log(
                EPOCH_TOPIC,
                e,
                &epoch(e, 0.1 * e as f64, 0.0, 9.0 - e as f64),
            )
            .unwrap();
            log.log(
                UPDATE_TOPIC,
                (e + 1) * 100,
                &update((e + 1) * 100, 1.0, 50.0),
            )
            .unwrap();
        }
        log.log("perf/other", 0, &json!({"x": 1})).unwrap();
        log.finish().unwrap();
        // Segment 1: created, then killed before anything reached the disk.
        std::fs::write(logs.join("seg-0001.mcap"), b"").unwrap();
        // Segment 2: resumed from the checkpoint after epoch 1, repeats epochs 2 and 3 and goes
        // on; killed after the flush at epoch 4, mid-way through the next chunk.
        let seg2 = logs.join("seg-0002.mcap");
        let mut log = Logger::new(&seg2).unwrap();
        log.log(RUN_TOPIC, 200, &run_msg(2, Some(200))).unwrap();
        let mut flushed = 0;
        for e in 2..8 {
            log.log(
                EPOCH_TOPIC,
                e,
                &epoch(e, 0.15 * e as f64, 0.1, 9.5 - e as f64),
            )
            .unwrap();
            log.log(
                UPDATE_TOPIC,
                (e + 1) * 100,
                &update((e + 1) * 100, 0.5, 70.0),
            )
            .unwrap();
            if e == 4 {
                log.flush().unwrap();
                flushed = std::fs::metadata(&seg2).unwrap().len() as usize;
            }
        }
        log.finish().unwrap();
        let whole = std::fs::read(&seg2).unwrap();
        assert_eq!(read_segment(&seg2).unwrap().messages.len(), 13);
        std::fs::write(&seg2, &whole[..flushed + 5]).unwrap();
        let cut_seg = read_segment(&seg2).unwrap();
        assert_eq!(cut_seg.messages.len(), 7, "run + epochs and updates 2..=4");
        assert!(cut_seg.error.is_some());

        let run_at = RunDir::new(&run_dir);
        let out = run_at.report();
        run(&run_at, &out, true).unwrap();
        for (name, panels) in [
            ("success.png", 1),
            ("cost.png", 2),
            ("losses.png", 3),
            ("q.png", 1),
            ("exploration.png", 1),
            ("throughput.png", 2),
        ] {
            let img = renderer::image_io::read_png(&out.join(name)).unwrap();
            assert_eq!(
                (img.width, img.height, img.channels),
                (
                    crate::plot::PLOT_WIDTH as usize,
                    (crate::plot::PANEL_HEIGHT * panels) as usize,
                    3
                ),
                "{name}"
            );
            let colours: BTreeSet<&[u16]> = img.samples.chunks(3).collect();
            assert!(colours.len() > 10, "{name} has lines and text");
        }
        let t = std::fs::read_to_string(out.join("summary.txt")).unwrap();
        for want in [
            "segments read:        2 (resumed from checkpoint 200)\n",
            "epochs:               5 (last epoch 4)\n",
            "total transitions:    5000\n",
            "learner iterations:   500\n",
            "landing success:      last 60.0 % (epoch 4), best 60.0 % (epoch 4)\n",
            "inspection success:   last 10.0 % (epoch 4), best 10.0 % (epoch 2)\n",
            "episode cost:         last 5.5 (epoch 4), lowest 5.5 (epoch 4)\n",
            "  critic_loss:        0.5\n",
            "median collection:    1020 transitions/s\n",
            "median update:        70 iterations/s\n",
            "seg-0001.mcap: skipped, nothing readable: empty file",
            "seg-0002.mcap: read 7 messages, then",
        ] {
            assert!(t.contains(want), "{want:?} missing from\n{t}");
        }
        std::fs::remove_dir_all(&run_dir).unwrap();
    }

    #[test]
    fn draws_empty_single_point_and_non_positive_log_panels() {
        let dir = temp_dir("panels");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("p.png");
        let line = |pts: &[(f64, f64)]| vec![("l".to_string(), pts.to_vec())];
        let panels = [
            Panel::new("empty", "x", "y", vec![]),
            Panel::new("no points", "x", "y", line(&[])).logarithmic(),
            Panel::new("one point", "x", "y", line(&[(3.0, 2.0)])).logarithmic(),
            Panel::new("zero", "x", "y", line(&[(0.0, 0.0), (1.0, 1e-9)])).logarithmic(),
        ];
        write_plot(&path, &panels).unwrap();
        let img = renderer::image_io::read_png(&path).unwrap();
        assert_eq!((img.width, img.height), (1000, 1600));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_or_empty_logs_are_bad_input() {
        let run_dir = temp_dir("bad");
        let check = |what: &str| {
            let r = RunDir::new(&run_dir);
            let err = run(&r, &r.report(), false).unwrap_err();
            assert_eq!(crate::error::exit_code(&err), 2, "{what}: {err:#}");
            assert!(
                err.to_string().contains("logs"),
                "{what}: names the path: {err}"
            );
        };
        check("no run dir");
        let logs = RunDir::new(&run_dir).logs();
        std::fs::create_dir_all(&logs).unwrap();
        check("empty logs dir");
        let mut log = Logger::new(&logs.join("seg-0000.mcap")).unwrap();
        log.log(RUN_TOPIC, 0, &run_msg(0, None)).unwrap();
        log.finish().unwrap();
        check("no epochs");
        std::fs::remove_dir_all(&run_dir).unwrap();
    }
}
