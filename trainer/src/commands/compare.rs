//! `trainer compare DIR|RUN_DIR...`: several runs side by side, grouped by variant (a sweep
//! directory's variants, or a run directory's `learner.variant`), the seeds of a variant as
//! its replicates.
//!
//! - Curves: per variant, the mean over seeds of each training curve (success rates and episode
//!   cost per epoch, losses per learner iteration, evaluation during training), interpolated
//!   linearly onto a common step grid (every step any run logged, or 200 even steps), each
//!   step counting the seeds whose curve covers it; the band is plus and minus one sample
//!   standard deviation over those seeds (`success.png`, `cost.png`, `losses.png`,
//!   `eval.png`).
//! - Results: per variant, each final evaluation figure's mean, sample standard deviation
//!   (n - 1) and n over seeds, and each seed's value (`results.md`, `results.csv` and the
//!   long `per_seed.csv`). The deviation is between seeds, never between episodes: each seed's
//!   value is already a mean over the protocol's betas.
//!
//! A run without a final evaluation (not started, training unfinished, or not evaluated) is
//! listed as unfinished in the table, its curves drawn as far as they go and counted in the
//! legend. The final evaluation is `eval/final/summary.json` (a sweep's), else a `trainer eval`
//! of the run's last checkpoint.

use crate::curves::{Curves, series};
use crate::error::bad_input;
use crate::evaluation::{EvalSummary, SUMMARY_FILE};
use crate::metrics::{EpochRecord, EvalRecord, UpdateRecord};
use crate::plot::{Band, Line, Panel, num_text, write_plot};
use crate::sweep::{Manifest, checkpoint_step, final_eval_dir};
use crate::train::config::TrainConfig;
use crate::train::run_dir::RunDir;
use crate::train::summary::Ending;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One run of the comparison.
#[derive(Debug)]
pub struct Member {
    pub variant: String,
    pub seed: u64,
    pub dir: PathBuf,
    /// Why it has no final evaluation (`None`: it has one).
    pub unfinished: Option<String>,
    pub eval: Option<EvalSummary>,
    pub curves: Curves,
}

/// The final evaluation figures in the table: name, label, value.
type Metric = (&'static str, &'static str, fn(&EvalSummary) -> Option<f32>);

const METRICS: [Metric; 8] = [
    ("landing_success", "landing success", |e| {
        Some(e.landing_success)
    }),
    ("inspection_success", "inspection success", |e| {
        Some(e.inspection_success)
    }),
    ("capture_request_ratio", "captures per request", |e| {
        e.capture_request_ratio
    }),
    (
        "request_to_capture_steps",
        "steps from request to capture",
        |e| e.request_to_capture_steps,
    ),
    (
        "landing_position_error_m",
        "landing position error, m",
        |e| e.assisted.landing.position_error_m,
    ),
    (
        "inspection_position_error_m",
        "inspection position error, m",
        |e| e.assisted.inspection.position_error_m,
    ),
    (
        "unassisted_landing_success",
        "the pilot alone: landing success",
        |e| Some(e.unassisted_landing_success),
    ),
    (
        "unassisted_inspection_success",
        "the pilot alone: inspection success",
        |e| Some(e.unassisted_inspection_success),
    ),
];

/// One figure of one variant over its seeds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Row {
    pub metric: &'static str,
    pub mean: Option<f64>,
    /// Sample standard deviation (n - 1) over seeds.
    pub sd: Option<f64>,
    /// Seeds with a value.
    pub n: usize,
    /// Each seed's value.
    pub values: Vec<SeedValue>,
}

/// A run without a final evaluation, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Unfinished {
    pub seed: u64,
    pub why: String,
}

/// One seed's value of a figure (`None`: unfinished, or the figure undefined for that run).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeedValue {
    pub seed: u64,
    pub value: Option<f64>,
}

/// A variant's runs and figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct VariantResults {
    pub variant: String,
    pub seeds: Vec<u64>,
    /// The runs without a final evaluation.
    pub unfinished: Vec<Unfinished>,
    pub rows: Vec<Row>,
}

/// The final evaluation of `run` at its last checkpoint `step`: the sweep's `eval/final/`, else
/// a `trainer eval` of that checkpoint (the one with the most betas).
fn final_evaluation(run: &RunDir, step: Option<u64>) -> Option<EvalSummary> {
    let of_step = |e: &EvalSummary| e.assistant == "policy" && e.checkpoint == step;
    let fin = EvalSummary::read(&final_eval_dir(run).join(SUMMARY_FILE)).ok();
    if let Some(e) = fin.filter(of_step) {
        return Some(e);
    }
    let evals = std::fs::read_dir(run.root().join("eval")).ok()?;
    evals
        .filter_map(|d| EvalSummary::read(&d.ok()?.path().join(SUMMARY_FILE)).ok())
        .filter(of_step)
        .max_by_key(|e| e.betas)
}

/// A run directory as a member of the comparison.
fn member(variant: String, seed: u64, dir: PathBuf, warnings: &mut Vec<String>) -> Member {
    let run = RunDir::new(&dir);
    let curves = if run.logs().is_dir() {
        match crate::curves::read(&run) {
            Ok((c, w)) => {
                warnings.extend(w);
                c
            }
            Err(e) => {
                warnings.push(format!("{}: {e:#}", dir.display()));
                Curves::default()
            }
        }
    } else {
        Curves::default()
    };
    let summary = run.read_summary();
    let step = summary
        .as_ref()
        .and_then(|s| checkpoint_step(&s.checkpoint));
    let (unfinished, eval) = match &summary {
        _ if !run.holds_run() => (Some("not started".to_string()), None),
        None => (Some("training unfinished".to_string()), None),
        Some(s) if s.status != Ending::Finished => {
            let how = match s.status {
                Ending::Requeue => "stopped for requeue",
                _ => "stopped",
            };
            (Some(format!("training unfinished ({how})")), None)
        }
        Some(_) => match final_evaluation(&run, step) {
            Some(e) => (None, Some(e)),
            None => (Some("trained, no final evaluation".to_string()), None),
        },
    };
    Member {
        variant,
        seed,
        dir,
        unfinished,
        eval,
        curves,
    }
}

/// The runs that `paths` name: each sweep directory's runs, and run directories.
pub fn gather(paths: &[PathBuf], warnings: &mut Vec<String>) -> anyhow::Result<Vec<Member>> {
    let mut found: Vec<(String, String, u64, PathBuf)> = Vec::new();
    for path in paths {
        let source = path
            .file_name()
            .map_or(path.display().to_string(), |n| n.to_string_lossy().into());
        if let Some(m) = Manifest::read(path)? {
            for r in m.runs {
                found.push((source.clone(), r.variant, r.seed, path.join(r.dir)));
            }
        } else if RunDir::new(path).holds_run() {
            let cfg: TrainConfig = crate::config::load_valid(
                Some(&RunDir::new(path).config()),
                &[],
                TrainConfig::validate,
            )?;
            let variant = cfg.learner.variant.name().to_string();
            let parent = path
                .parent()
                .and_then(Path::file_name)
                .map_or(source, |n| n.to_string_lossy().into());
            found.push((parent, variant, cfg.run.seed, path.clone()));
        } else {
            return Err(bad_input(format!(
                "{}: neither a sweep directory (no sweep.json) nor a run directory (no config.toml)",
                path.display()
            )));
        }
    }
    // The same variant and seed from two places: name the variants by their place too.
    let clash = found.iter().enumerate().any(|(i, a)| {
        found[..i]
            .iter()
            .any(|b| a.1 == b.1 && a.2 == b.2 && a.3 != b.3)
    });
    Ok(found
        .into_iter()
        .map(|(source, variant, seed, dir)| {
            let name = if clash {
                format!("{source}/{variant}")
            } else {
                variant
            };
            member(name, seed, dir, warnings)
        })
        .collect())
}

/// The variants in order of first appearance, each with its members by seed.
fn by_variant(members: &[Member]) -> Vec<(String, Vec<&Member>)> {
    let mut out: Vec<(String, Vec<&Member>)> = Vec::new();
    for m in members {
        match out.iter_mut().find(|(v, _)| *v == m.variant) {
            Some((_, ms)) => ms.push(m),
            None => out.push((m.variant.clone(), vec![m])),
        }
    }
    for (_, ms) in &mut out {
        ms.sort_by_key(|m| m.seed);
    }
    out
}

/// Each variant's figures.
pub fn results(members: &[Member]) -> Vec<VariantResults> {
    by_variant(members)
        .into_iter()
        .map(|(variant, ms)| {
            let rows = METRICS
                .iter()
                .map(|&(metric, _, f)| {
                    let values: Vec<SeedValue> = ms
                        .iter()
                        .map(|m| SeedValue {
                            seed: m.seed,
                            value: m.eval.as_ref().and_then(f).map(f64::from),
                        })
                        .collect();
                    let present: Vec<f64> = values.iter().filter_map(|v| v.value).collect();
                    let stats = crate::stats::mean_sd(&present);
                    Row {
                        metric,
                        mean: stats.map(|s| s.0),
                        sd: stats.and_then(|s| s.1),
                        n: present.len(),
                        values,
                    }
                })
                .collect();
            VariantResults {
                variant,
                seeds: ms.iter().map(|m| m.seed).collect(),
                unfinished: ms
                    .iter()
                    .filter_map(|m| {
                        let why = m.unfinished.clone()?;
                        Some(Unfinished { seed: m.seed, why })
                    })
                    .collect(),
                rows,
            }
        })
        .collect()
}

fn label(metric: &str) -> &'static str {
    METRICS.iter().find(|m| m.0 == metric).map_or("?", |m| m.1)
}

fn fixed(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.3}"))
}

/// What the final evaluations flew, for the table's note (the betas of each distinct
/// protocol, and a warning when they differ).
fn protocols(members: &[Member]) -> Vec<Vec<f32>> {
    let mut out: Vec<Vec<f32>> = Vec::new();
    for e in members.iter().filter_map(|m| m.eval.as_ref()) {
        if !out.contains(&e.beta_values) {
            out.push(e.beta_values.clone());
        }
    }
    out
}

fn betas_text(b: &[f32]) -> String {
    match b.len() {
        0 => "unrecorded betas".into(),
        1..=6 => {
            let v: Vec<String> = b.iter().map(|x| num_text(f64::from(*x))).collect();
            format!("betas {}", v.join(", "))
        }
        n => format!(
            "{n} betas from {} to {}",
            num_text(f64::from(b[0])),
            num_text(f64::from(b[n - 1]))
        ),
    }
}

/// The Markdown results: a note on what the figures are, then one table per variant.
pub fn markdown(members: &[Member], results: &[VariantResults]) -> String {
    let mut t = String::new();
    let finished = members.iter().filter(|m| m.unfinished.is_none()).count();
    let _ = writeln!(
        t,
        "# Final evaluation of {} runs ({finished} finished)\n",
        members.len()
    );
    let flown = protocols(members);
    let what = match flown.as_slice() {
        [] => "no run has a final evaluation yet".to_string(),
        [one] => format!("the validation protocol at {}", betas_text(one)),
        many => {
            let v: Vec<String> = many.iter().map(|b| betas_text(b)).collect();
            format!(
                "WARNING: the runs were evaluated on different protocols ({}), so their figures do not compare",
                v.join("; ")
            )
        }
    };
    let _ = writeln!(
        t,
        "Each run's policy flew {what}, beside the simulated pilot; \"the pilot alone\" flew the \
         same episodes unassisted. A run's value is its figure averaged over betas. mean and sd \
         are over seeds: sd is the sample standard deviation (n - 1) of the seeds' values, n the \
         seeds with a value; \"unfinished\" marks a run without a final evaluation, \"-\" a \
         figure undefined for that run.\n"
    );
    for v in results {
        let _ = writeln!(t, "## {}\n", v.variant);
        let seeds: Vec<String> = v.seeds.iter().map(|s| format!("seed {s}")).collect();
        let _ = writeln!(t, "| metric | mean | sd | n | {} |", seeds.join(" | "));
        let _ = writeln!(t, "|---|---:|---:|---:|{}", "---:|".repeat(v.seeds.len()));
        for r in &v.rows {
            let cells: Vec<String> = r
                .values
                .iter()
                .map(|x| match x.value {
                    Some(x) => format!("{x:.3}"),
                    None if v.unfinished.iter().any(|u| u.seed == x.seed) => "unfinished".into(),
                    None => "-".into(),
                })
                .collect();
            let _ = writeln!(
                t,
                "| {} | {} | {} | {} | {} |",
                label(r.metric),
                fixed(r.mean),
                fixed(r.sd),
                r.n,
                cells.join(" | ")
            );
        }
        if !v.unfinished.is_empty() {
            let u: Vec<String> = v
                .unfinished
                .iter()
                .map(|u| format!("seed {} ({})", u.seed, u.why))
                .collect();
            let _ = writeln!(t, "\nUnfinished: {}.", u.join(", "));
        }
        t.push('\n');
    }
    t
}

/// `results.csv`: one row per variant and figure.
pub fn results_csv(results: &[VariantResults]) -> String {
    let mut t = String::from("variant,metric,mean,sd,n,unfinished\n");
    let o = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v:.6}"));
    for v in results {
        for r in &v.rows {
            let _ = writeln!(
                t,
                "{},{},{},{},{},{}",
                v.variant,
                r.metric,
                o(r.mean),
                o(r.sd),
                r.n,
                v.unfinished.len()
            );
        }
    }
    t
}

/// `per_seed.csv`: one row per run and figure.
pub fn per_seed_csv(members: &[Member]) -> String {
    let mut t = String::from("variant,seed,run_dir,status,metric,value\n");
    for m in members {
        let status = if m.unfinished.is_some() {
            "unfinished"
        } else {
            "finished"
        };
        for (metric, _, f) in METRICS {
            let value = m
                .eval
                .as_ref()
                .and_then(f)
                .map_or(String::new(), |v| format!("{v:.6}"));
            let _ = writeln!(
                t,
                "{},{},{},{status},{metric},{value}",
                m.variant,
                m.seed,
                m.dir.display()
            );
        }
    }
    t
}

/// Series of several runs on one step grid: every step any of them has, or `max_points` even
/// steps over their span when there are more.
pub fn grid(series: &[Vec<(f64, f64)>], max_points: usize) -> Vec<f64> {
    let mut xs: Vec<f64> = series.iter().flatten().map(|p| p.0).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    if xs.len() <= max_points {
        return xs;
    }
    let (lo, hi) = (xs[0], xs[xs.len() - 1]);
    let k = max_points.max(2) - 1;
    (0..=k)
        .map(|i| lo + (hi - lo) * i as f64 / k as f64)
        .collect()
}

/// `s` (by x) at `x` by linear interpolation; `None` outside its span.
pub fn interpolate(s: &[(f64, f64)], x: f64) -> Option<f64> {
    let (first, last) = (s.first()?, s.last()?);
    if x < first.0 || x > last.0 {
        return None;
    }
    let i = s.partition_point(|p| p.0 < x);
    let b = s[i];
    if b.0 == x || i == 0 {
        return Some(b.1);
    }
    let a = s[i - 1];
    Some(a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0))
}

/// A band's `(x, low, high)` points.
pub type BandPoints = Vec<(f64, f64, f64)>;

/// The mean over `series` at each grid step, and the band of plus and minus one sample
/// standard deviation where at least two series cover the step.
pub fn mean_band(series: &[Vec<(f64, f64)>]) -> (Vec<(f64, f64)>, BandPoints) {
    let (mut mean, mut band) = (Vec::new(), Vec::new());
    for x in grid(series, 200) {
        let at: Vec<f64> = series.iter().filter_map(|s| interpolate(s, x)).collect();
        if let Some((m, sd)) = crate::stats::mean_sd(&at) {
            mean.push((x, m));
            if let Some(sd) = sd {
                band.push((x, m - sd, m + sd));
            }
        }
    }
    (mean, band)
}

/// One panel: per variant, the mean line and its band of a figure of each member's curves.
fn panel(
    variants: &[(String, Vec<&Member>)],
    title: &'static str,
    x: &'static str,
    y: &'static str,
    figure: &dyn Fn(&Curves) -> Vec<(f64, f64)>,
) -> Panel {
    let mut lines: Vec<Line> = Vec::new();
    let mut bands = Vec::new();
    for (variant, ms) in variants {
        let series: Vec<Vec<(f64, f64)>> = ms
            .iter()
            .map(|m| figure(&m.curves))
            .filter(|s| !s.is_empty())
            .collect();
        if series.is_empty() {
            continue;
        }
        let unfinished = ms.iter().filter(|m| m.unfinished.is_some()).count();
        let (mean, band) = mean_band(&series);
        let n = series.len();
        let note = if unfinished > 0 {
            format!(", {unfinished} unfinished")
        } else {
            String::new()
        };
        let seeds = if n == 1 { "seed" } else { "seeds" };
        if !band.is_empty() {
            bands.push(Band {
                line: lines.len(),
                name: format!("{variant}: +/- 1 sd over seeds"),
                points: band,
            });
        }
        lines.push((format!("{variant}: mean of {n} {seeds}{note}"), mean));
    }
    Panel {
        bands,
        ..Panel::new(title, x, y, lines)
    }
}

/// The comparison's plots, by file name.
pub fn plots(members: &[Member]) -> Vec<(&'static str, Vec<Panel>)> {
    const EPOCH: &str = "epoch";
    const ITER: &str = "learner iteration";
    let variants = by_variant(members);
    let epoch = |f: fn(&EpochRecord) -> f64| move |c: &Curves| series(&c.epochs, f);
    let update = |f: fn(&UpdateRecord) -> f64| move |c: &Curves| series(&c.updates, f);
    let eval = |f: fn(&EvalRecord) -> f64| move |c: &Curves| series(&c.evals, f);
    let rate = |p: Panel| Panel {
        y_range: Some((-0.02, 1.02)),
        ..p
    };
    let mut out = vec![
        (
            "success.png",
            vec![
                rate(panel(
                    &variants,
                    "Landing success in training (lines: mean over seeds; bands: +/- 1 sd over seeds)",
                    EPOCH,
                    "success rate",
                    &epoch(|r| r.landing_success_rate),
                )),
                rate(panel(
                    &variants,
                    "Inspection success in training (lines: mean over seeds; bands: +/- 1 sd over seeds)",
                    EPOCH,
                    "success rate",
                    &epoch(|r| r.inspection_success_rate),
                )),
            ],
        ),
        (
            "cost.png",
            vec![panel(
                &variants,
                "Episode cost in training, lower is better (mean and +/- 1 sd over seeds)",
                EPOCH,
                "mean cost per episode",
                &epoch(|r| r.episode_cost),
            )],
        ),
        (
            "losses.png",
            vec![
                panel(
                    &variants,
                    "Critic loss (mean and +/- 1 sd over seeds)",
                    ITER,
                    "critic loss",
                    &update(|r| r.critic_loss),
                )
                .logarithmic(),
                panel(
                    &variants,
                    "Actor loss (mean and +/- 1 sd over seeds)",
                    ITER,
                    "actor loss",
                    &update(|r| r.actor_loss),
                ),
            ],
        ),
    ];
    if members.iter().any(|m| !m.curves.evals.is_empty()) {
        out.push((
            "eval.png",
            vec![
                rate(panel(
                    &variants,
                    "Evaluation during training: landing success, assisted (mean and +/- 1 sd over seeds)",
                    "after epoch",
                    "success rate",
                    &eval(|r| r.landing_success),
                )),
                rate(panel(
                    &variants,
                    "Evaluation during training: inspection success, assisted (mean and +/- 1 sd over seeds)",
                    "after epoch",
                    "success rate",
                    &eval(|r| r.inspection_success),
                )),
            ],
        ));
    }
    out
}

#[derive(Serialize)]
struct CompareJson<'a> {
    out: String,
    markdown: String,
    results_csv: String,
    per_seed_csv: String,
    plots: Vec<String>,
    runs: usize,
    finished: usize,
    variants: &'a [VariantResults],
    warnings: &'a [String],
}

/// `trainer compare PATH... [--out DIR]`.
pub fn run(paths: &[PathBuf], out: Option<&Path>, json: bool) -> anyhow::Result<()> {
    let mut warnings = Vec::new();
    let members = gather(paths, &mut warnings)?;
    if members.is_empty() {
        return Err(bad_input(
            "no runs to compare (the sweep directories list none)",
        ));
    }
    for w in &warnings {
        tracing::warn!("{w}");
    }
    let out = match (out, paths) {
        (Some(o), _) => o.to_path_buf(),
        (None, [one]) if Manifest::read(one)?.is_some() => one.join("compare"),
        _ => PathBuf::from("runs/compare"),
    };
    std::fs::create_dir_all(&out).map_err(|e| bad_input(format!("{}: {e}", out.display())))?;
    let results = results(&members);
    let text = markdown(&members, &results);
    let write = |name: &str, body: &str| -> anyhow::Result<String> {
        let p = out.join(name);
        crate::fsio::write_atomic(&p, body.as_bytes())?;
        Ok(p.display().to_string())
    };
    let md = write("results.md", &text)?;
    let csv = write("results.csv", &results_csv(&results))?;
    let per_seed = write("per_seed.csv", &per_seed_csv(&members))?;
    let mut written = Vec::new();
    for (name, panels) in plots(&members) {
        let p = out.join(name);
        write_plot(&p, &panels)?;
        written.push(p.display().to_string());
    }
    print!("{text}");
    eprintln!(
        "wrote results.md, results.csv, per_seed.csv and {} plots to {}",
        written.len(),
        out.display()
    );
    if json {
        crate::output::print_json_line(&CompareJson {
            out: out.display().to_string(),
            markdown: md,
            results_csv: csv,
            per_seed_csv: per_seed,
            plots: written,
            runs: members.len(),
            finished: members.iter().filter(|m| m.unfinished.is_none()).count(),
            variants: &results,
            warnings: &warnings,
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn member(variant: &str, seed: u64, landing: Option<f32>) -> Member {
        let eval = landing.map(|l| {
            let mut e: EvalSummary = serde_json::from_value(serde_json::json!({
                "landing_success": l, "inspection_success": 0.5,
                "capture_request_ratio": null, "request_to_capture_steps": null,
                "unassisted_landing_success": 0.25, "unassisted_inspection_success": 0.125,
                "paper_unassisted_landing_success": 0.488,
                "paper_unassisted_inspection_success": 0.226,
                "assistant": "policy", "target": null, "variant": variant, "iteration": 10,
                "checkpoint": 20, "betas": 1, "beta_values": [0.5], "episodes": 12,
                "seconds": 1.0, "assisted_seconds": 0.5, "unassisted_seconds": 0.5, "out": "o",
                "assisted": figures(), "unassisted": figures()
            }))
            .unwrap();
            e.assisted.landing.position_error_m = Some(0.5);
            e
        });
        Member {
            variant: variant.into(),
            seed,
            dir: PathBuf::from(format!("s/{variant}/seed-{seed}")),
            unfinished: landing.is_none().then(|| "training unfinished".into()),
            eval,
            curves: Curves::default(),
        }
    }

    fn figures() -> serde_json::Value {
        let kind = serde_json::json!({"success": 0.5, "position_error_m": null,
            "yaw_error_deg": null, "time_per_initial_distance_s_per_m": null,
            "distance_per_initial_distance": null, "tasks": 1, "successes": 0, "attempts": 0,
            "gave_up": 0, "unfinished": 0});
        serde_json::json!({"landing": kind, "inspection": kind, "capture_request_ratio": null,
            "request_to_capture_steps": null, "episodes": 6, "env_steps": 60})
    }

    #[test]
    fn results_are_over_seeds_and_mark_the_unfinished() {
        let members = [
            member("a", 2, Some(0.5)),
            member("a", 1, Some(0.25)),
            member("a", 3, None),
            member("b", 1, Some(1.0)),
        ];
        let r = results(&members);
        assert_eq!(r.len(), 2);
        let a = &r[0];
        assert_eq!(a.seeds, [1, 2, 3]);
        let why = "training unfinished".to_string();
        assert_eq!(a.unfinished, [Unfinished { seed: 3, why }]);
        let landing = &a.rows[0];
        assert_eq!(landing.n, 2);
        assert_eq!(landing.mean, Some(0.375));
        let sd = (2.0f64 * 0.125 * 0.125).sqrt();
        assert!(
            (landing.sd.unwrap() - sd).abs() < 1e-12,
            "n - 1: {:?}",
            landing.sd
        );
        let values: Vec<(u64, Option<f64>)> =
            landing.values.iter().map(|v| (v.seed, v.value)).collect();
        assert_eq!(values, [(1, Some(0.25)), (2, Some(0.5)), (3, None)]);
        let b = &r[1];
        assert_eq!(
            (b.rows[0].mean, b.rows[0].sd, b.rows[0].n),
            (Some(1.0), None, 1)
        );
        assert_eq!(b.rows[2].n, 0, "captures per request undefined");
        let md = markdown(&members, &r);
        for want in [
            "# Final evaluation of 4 runs (3 finished)",
            "the validation protocol at betas 0.5",
            "sample standard deviation (n - 1)",
            "## a\n\n| metric | mean | sd | n | seed 1 | seed 2 | seed 3 |",
            "| landing success | 0.375 | 0.177 | 2 | 0.250 | 0.500 | unfinished |",
            "| captures per request | - | - | 0 | - | - | unfinished |",
            "| landing position error, m | 0.500 | 0.000 | 2 |",
            "Unfinished: seed 3 (training unfinished).",
            "| landing success | 1.000 | - | 1 | 1.000 |",
        ] {
            assert!(md.contains(want), "{want:?} missing from\n{md}");
        }
        let csv = results_csv(&r);
        assert!(
            csv.contains("a,landing_success,0.375000,0.176777,2,1\n"),
            "{csv}"
        );
        let per = per_seed_csv(&members);
        assert!(
            per.contains("a,3,s/a/seed-3,unfinished,landing_success,\n"),
            "{per}"
        );
        assert_eq!(per.lines().count(), 1 + 4 * METRICS.len());
    }

    #[test]
    fn curves_meet_on_one_grid() {
        let a = vec![(0.0, 0.0), (10.0, 1.0)];
        let b = vec![(0.0, 1.0), (5.0, 1.0), (20.0, 4.0)];
        assert_eq!(grid(&[a.clone(), b.clone()], 200), [0.0, 5.0, 10.0, 20.0]);
        assert_eq!(
            grid(&[a.clone(), b.clone()], 3),
            [0.0, 10.0, 20.0],
            "even steps"
        );
        assert_eq!(interpolate(&a, 5.0), Some(0.5));
        assert_eq!(interpolate(&b, 20.0), Some(4.0));
        assert_eq!(interpolate(&a, 11.0), None);
        let (mean, band) = mean_band(&[a, b]);
        assert_eq!(mean, [(0.0, 0.5), (5.0, 0.75), (10.0, 1.5), (20.0, 4.0)]);
        // Step 20 is covered by one run only: no band there.
        assert_eq!(band.len(), 3);
        let sd0 = 0.5f64.sqrt();
        assert!((band[0].1 - (0.5 - sd0)).abs() < 1e-12 && (band[0].2 - (0.5 + sd0)).abs() < 1e-12);
    }
}
