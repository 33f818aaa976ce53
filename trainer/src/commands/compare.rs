//! `trainer compare DIR|RUN_DIR...`: several runs side by side ([`crate::compare`]), written
//! out.
//!
//! - Curves: per variant, the mean over seeds of each training curve (success rates and episode
//!   cost per epoch, losses per learner iteration, evaluation during training), interpolated
//!   linearly onto a common step grid (every step any run logged, or 200 even steps), each
//!   step counting the seeds whose curve covers it; the band is plus and minus one sample
//!   standard deviation over those seeds (`success.png`, `cost.png`, `losses.png`,
//!   `eval.png`).
//! - Results: per variant, each final evaluation figure's mean, sample standard deviation
//!   (n - 1) and n over seeds, the paper's figure where it gives one, and each seed's value
//!   (`results.md`, `results.csv` and the long `per_seed.csv`); where the table holds two of
//!   the paper's variants, the paper's ordering tested on their seeds' success rates (the
//!   difference of means, the pairs of seeds in order, a one-sided exact permutation p).
//!
//! A run without a final evaluation is listed as unfinished in the table, its curves drawn as
//! far as they go and counted in the legend.

use crate::compare::{
    Comparison, Flown, METRICS, Member, OrderTest, PAPER_ORDER, VariantResults, by_variant,
    paper_ordering, protocols, results,
};
use crate::curves::{Curves, mean_band, series};
use crate::error::bad_input;
use crate::metrics::{EpochRecord, EvalRecord, UpdateRecord};
use crate::plot::{Band, Line, Panel, num_text, write_plot};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

fn label(metric: &str) -> &'static str {
    METRICS.iter().find(|m| m.0 == metric).map_or("?", |m| m.1)
}

/// Whether figure `metric` is a share (a success rate, a share of another figure, a time
/// saved), shown in percent.
fn is_share(metric: &str) -> bool {
    ["_success", "_of_may_react", "_saved"]
        .iter()
        .any(|end| metric.ends_with(end))
}

/// A figure as the table shows it: shares in percent, other figures as they are.
fn shown(metric: &str, x: Option<f64>) -> String {
    match x {
        None => "-".into(),
        Some(v) if is_share(metric) => format!("{:.1} %", 100.0 * v),
        Some(v) => format!("{v:.3}"),
    }
}

/// A protocol as the table's note names it: its betas, and its pilots where they are not the
/// paper's (one pilot per mission and beta who may react to the lights and sees them).
fn protocol_text(f: &Flown) -> String {
    let p = &f.pilots;
    let mut t = betas_text(&f.betas);
    if !p.are_the_papers() {
        let _ = write!(
            t,
            " ({} pilots, lights {}, {} per mission and beta)",
            p.feedback, p.lights, p.pilot_seeds
        );
    }
    t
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
        [one] => format!("the validation protocol at {}", protocol_text(one)),
        _ => "the validation protocol".to_string(),
    };
    if flown.len() > 1 {
        let v: Vec<String> = flown.iter().map(protocol_text).collect();
        let _ = writeln!(
            t,
            "WARNING: the runs were evaluated on different protocols ({}), so their figures do \
             not compare; a variant whose runs differ gets no mean or sd.\n",
            v.join("; ")
        );
    }
    let _ = writeln!(
        t,
        "Each run's policy flew {what}, beside the simulated pilot; \"the pilot alone\" flew the \
         same episodes unassisted. A run's value is its figure averaged over betas, success rates \
         and shares in percent. The needs-green rows are of the same protocol flown by pilots who \
         need green to progress, the time saved of it flown with the lights hidden (a sweep's \
         `[eval] also`, or `trainer eval RUN --feedback needs-green` and `--lights hidden`). mean \
         and sd are over seeds: sd is the sample standard deviation (n - 1) of \
         the seeds' values, n the seeds with a value; \"unfinished\" marks a run without a final \
         evaluation, \"-\" a figure undefined for that run.\n"
    );
    for v in results {
        let _ = writeln!(t, "## {}\n", v.variant);
        let seeds: Vec<String> = v.seeds.iter().map(|s| format!("seed {s}")).collect();
        let _ = writeln!(
            t,
            "| metric | mean | sd | n | paper | {} |",
            seeds.join(" | ")
        );
        let _ = writeln!(
            t,
            "|---|---:|---:|---:|---:|{}",
            "---:|".repeat(v.seeds.len())
        );
        for r in &v.rows {
            let cells: Vec<String> = r
                .values
                .iter()
                .map(|x| match x.value {
                    Some(x) => shown(r.metric, Some(x)),
                    None if !x.finished => "unfinished".into(),
                    None => "-".into(),
                })
                .collect();
            let _ = writeln!(
                t,
                "| {} | {} | {} | {} | {} | {} |",
                label(r.metric),
                shown(r.metric, r.mean),
                shown(r.metric, r.sd),
                r.n,
                shown(r.metric, r.paper),
                cells.join(" | ")
            );
        }
        if v.protocols_differ {
            let _ = writeln!(
                t,
                "\nNo mean or sd: these runs' final evaluations flew different protocols."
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
    ordering_markdown(&mut t, &paper_ordering(results));
    t
}

/// The section on the paper's ordering of its variants, where the table has two of them.
fn ordering_markdown(t: &mut String, tests: &[OrderTest]) {
    if tests.is_empty() {
        return;
    }
    let _ = writeln!(
        t,
        "## The paper's ordering\n\nThe paper (Policy Module Ablation) orders its variants {} \
         on both tasks. Per pair: the difference of the means over seeds (percentage points), \
         the pairs of seeds (one of each variant) in the paper's order, and the one-sided \
         exact permutation p-value of the difference (the share of the ways to relabel the \
         pooled seeds that give a difference at least as large; with three seeds each it is \
         0.05 at best, when every seed of one is ahead of every seed of the other).\n",
        PAPER_ORDER.join(" > ")
    );
    let _ = writeln!(
        t,
        "| ahead | behind | figure | difference | seed pairs in order | p (one-sided) |"
    );
    let _ = writeln!(t, "|---|---|---|---:|---:|---:|");
    for o in tests {
        let _ = writeln!(
            t,
            "| {} | {} | {} | {} | {} of {} | {} |",
            o.ahead,
            o.behind,
            label(o.metric),
            o.difference
                .map_or("-".into(), |d| format!("{:+.1}", 100.0 * d)),
            o.pairs_in_order,
            o.pairs,
            o.p.map_or("-".into(), |p| format!("{p:.2}"))
        );
    }
    t.push('\n');
}

/// `results.csv`: one row per variant and figure.
pub fn results_csv(results: &[VariantResults]) -> String {
    let mut t = String::from("variant,metric,mean,sd,n,paper,unfinished\n");
    let o = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v:.6}"));
    for v in results {
        for r in &v.rows {
            let _ = writeln!(
                t,
                "{},{},{},{},{},{},{}",
                v.variant,
                r.metric,
                o(r.mean),
                o(r.sd),
                r.n,
                o(r.paper),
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
            let value = m.value(f).map_or(String::new(), |v| format!("{v:.6}"));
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
    let rate = Panel::percent;
    let mut out = vec![
        (
            "success.png",
            vec![
                rate(panel(
                    &variants,
                    "Landing success in training (lines: mean over seeds; bands: +/- 1 sd over seeds)",
                    EPOCH,
                    "success rate, %",
                    &epoch(|r| r.landing_success_rate),
                )),
                rate(panel(
                    &variants,
                    "Inspection success in training (lines: mean over seeds; bands: +/- 1 sd over seeds)",
                    EPOCH,
                    "success rate, %",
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
                    "success rate, %",
                    &eval(|r| r.landing_success),
                )),
                rate(panel(
                    &variants,
                    "Evaluation during training: inspection success, assisted (mean and +/- 1 sd over seeds)",
                    "after epoch",
                    "success rate, %",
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
    /// The paper's ordering of its variants, tested on the seeds.
    ordering: Vec<OrderTest>,
    warnings: &'a [String],
}

/// `trainer compare PATH... [--out DIR]`: the comparison written to `out`.
pub fn run(comparison: &Comparison, out: &Path, json: bool) -> anyhow::Result<()> {
    let (members, warnings) = (&comparison.members, &comparison.warnings);
    for w in warnings {
        tracing::warn!("{w}");
    }
    std::fs::create_dir_all(out).map_err(|e| bad_input(format!("{}: {e}", out.display())))?;
    let results = results(members);
    let text = markdown(members, &results);
    let write = |name: &str, body: &str| -> anyhow::Result<String> {
        let p = out.join(name);
        crate::fsio::write_atomic(&p, body.as_bytes())?;
        Ok(p.display().to_string())
    };
    let md = write("results.md", &text)?;
    let csv = write("results.csv", &results_csv(&results))?;
    let per_seed = write("per_seed.csv", &per_seed_csv(members))?;
    let mut written = Vec::new();
    for (name, panels) in plots(members) {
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
            finished: comparison.finished(),
            variants: &results,
            ordering: paper_ordering(&results),
            warnings,
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::compare::tests::four_members;

    #[test]
    fn the_table_and_csvs_mark_the_unfinished() {
        let members = four_members();
        let r = results(&members);
        let md = markdown(&members, &r);
        for want in [
            "# Final evaluation of 4 runs (3 finished)",
            "the validation protocol at betas 0.5",
            "sample standard deviation (n - 1)",
            "## a\n\n| metric | mean | sd | n | paper | seed 1 | seed 2 | seed 3 |",
            "| landing success | 37.5 % | 17.7 % | 2 | - | 25.0 % | 50.0 % | unfinished |",
            "| captures per request | - | - | 0 | - | - | - | unfinished |",
            "| landing position error, m | 0.500 | 0.000 | 2 | - |",
            "| the pilot alone: landing success | 25.0 % | 0.0 % | 2 | 48.8 % |",
            "Unfinished: seed 3 (training unfinished).",
            "| landing success | 100.0 % | - | 1 | - | 100.0 % |",
        ] {
            assert!(md.contains(want), "{want:?} missing from\n{md}");
        }
        let csv = results_csv(&r);
        assert!(
            csv.contains("a,landing_success,0.375000,0.176777,2,,1\n"),
            "{csv}"
        );
        let per = per_seed_csv(&members);
        assert!(
            per.contains("a,3,s/a/seed-3,unfinished,landing_success,\n"),
            "{per}"
        );
        assert_eq!(per.lines().count(), 1 + 4 * METRICS.len());
        assert!(!md.contains("WARNING"), "{md}");
        assert!(
            !md.contains("ordering"),
            "no section without the paper's variants"
        );
    }

    #[test]
    fn runs_on_different_protocols_get_a_warning_and_no_mean() {
        let mut members = four_members();
        let e = members[1].eval.as_mut().unwrap();
        e.beta_values = vec![0.0, 0.5, 1.0];
        let r = results(&members);
        assert!(r[0].protocols_differ && !r[1].protocols_differ);
        assert_eq!((r[0].rows[0].mean, r[0].rows[0].sd), (None, None));
        assert_eq!(r[0].rows[0].n, 2, "each seed's value is still there");
        let md = markdown(&members, &r);
        let warning = "WARNING: the runs were evaluated on different protocols (betas 0.5; betas \
                       0, 0.5, 1), so their figures do not compare";
        let first = md.split("\n\n").nth(1).unwrap();
        assert!(first.starts_with(warning), "a paragraph of its own:\n{md}");
        assert!(
            md.contains("Each run's policy flew the validation protocol, beside"),
            "{md}"
        );
        for want in [
            "| landing success | - | - | 2 | - | 25.0 % | 50.0 % | unfinished |",
            "No mean or sd: these runs' final evaluations flew different protocols.",
        ] {
            assert!(md.contains(want), "{want:?} missing from\n{md}");
        }
    }

    #[test]
    fn the_paper_s_ordering_is_tested_on_the_seeds() {
        use crate::compare::tests::member;
        let members = [
            member("standard-td3", 0, Some(0.5)),
            member("standard-td3", 1, Some(0.6)),
            member("standard-td3", 2, Some(0.4)),
            member("shared-td3", 0, Some(0.8)),
            member("shared-td3", 1, Some(0.9)),
            member("shared-td3", 2, Some(0.7)),
        ];
        let r = results(&members);
        let o = paper_ordering(&r);
        assert_eq!(o.len(), 2, "one pair, two tasks: {o:?}");
        let (land, insp) = (&o[0], &o[1]);
        assert_eq!(
            (land.ahead.as_str(), land.behind.as_str()),
            ("shared-td3", "standard-td3")
        );
        assert!((land.difference.unwrap() - 0.3).abs() < 1e-6);
        assert_eq!((land.pairs_in_order, land.pairs), (9, 9));
        assert!((land.p.unwrap() - 0.05).abs() < 1e-12);
        // Equal inspection figures: no pair in order, and nothing to reject.
        assert_eq!(
            (insp.difference, insp.pairs_in_order, insp.p),
            (Some(0.0), 0, Some(1.0))
        );
        let md = markdown(&members, &r);
        assert!(
            md.contains("| shared-td3 | standard-td3 | landing success | +30.0 | 9 of 9 | 0.05 |"),
            "{md}"
        );
        assert!(
            md.contains("| landing success | 80.0 % | 10.0 % | 3 | 97.6 % |"),
            "{md}"
        );
    }
}
