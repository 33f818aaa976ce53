//! Several runs side by side, grouped by variant (a sweep directory's variants, or a run
//! directory's `learner.variant`), the seeds of a variant as its replicates: the runs found
//! ([`Comparison::gather`]) with their curves and final evaluations, and each variant's final
//! figures over its seeds ([`results`]: mean, sample standard deviation (n - 1), n, and each
//! seed's value). The deviation is between seeds, never between episodes: each seed's value is
//! already a mean over the protocol's betas. `trainer compare` writes them out.
//!
//! A run without a final evaluation (not started, training unfinished, or not evaluated) is
//! kept as unfinished. The final evaluation is `eval/final/summary.json` (a sweep's), else a
//! `trainer eval` of the run's last checkpoint.

use crate::curves::Curves;
use crate::error::bad_input;
use crate::evaluation::{EvalSummary, SUMMARY_FILE};
use crate::sweep::{Manifest, checkpoint_step, final_eval_dir};
use crate::train::config::TrainConfig;
use crate::train::run_dir::RunDir;
use crate::train::summary::Ending;
use serde::Serialize;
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
pub type Metric = (&'static str, &'static str, fn(&EvalSummary) -> Option<f32>);

pub const METRICS: [Metric; 8] = [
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
    run.eval_dirs()
        .iter()
        .filter_map(|d| EvalSummary::read(&d.join(SUMMARY_FILE)).ok())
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
fn members(paths: &[PathBuf], warnings: &mut Vec<String>) -> anyhow::Result<Vec<Member>> {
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

/// The runs to compare, and where their comparison goes by default.
#[derive(Debug)]
pub struct Comparison {
    pub members: Vec<Member>,
    /// What could not be read (segments cut short or skipped, unreadable logs).
    pub warnings: Vec<String>,
    /// `compare/` in the sweep directory when one sweep is compared, else `runs/compare`.
    pub default_out: PathBuf,
}

impl Comparison {
    /// The runs of `paths` (sweep directories and run directories); bad input when a path is
    /// neither, or when they hold no run.
    pub fn gather(paths: &[PathBuf]) -> anyhow::Result<Self> {
        let mut warnings = Vec::new();
        let members = members(paths, &mut warnings)?;
        if members.is_empty() {
            return Err(bad_input(
                "no runs to compare (the sweep directories list none)",
            ));
        }
        let default_out = match paths {
            [one] if Manifest::read(one)?.is_some() => one.join("compare"),
            _ => PathBuf::from("runs/compare"),
        };
        Ok(Self {
            members,
            warnings,
            default_out,
        })
    }

    /// The runs with a final evaluation.
    pub fn finished(&self) -> usize {
        self.members
            .iter()
            .filter(|m| m.unfinished.is_none())
            .count()
    }
}

/// The variants in order of first appearance, each with its members by seed.
pub fn by_variant(members: &[Member]) -> Vec<(String, Vec<&Member>)> {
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn member(variant: &str, seed: u64, landing: Option<f32>) -> Member {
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

    /// Variant `a` with seeds 2, 1 and an unfinished 3; `b` with seed 1.
    pub(crate) fn four_members() -> [Member; 4] {
        [
            member("a", 2, Some(0.5)),
            member("a", 1, Some(0.25)),
            member("a", 3, None),
            member("b", 1, Some(1.0)),
        ]
    }

    #[test]
    fn results_are_over_seeds_and_mark_the_unfinished() {
        let r = results(&four_members());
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
    }
}
