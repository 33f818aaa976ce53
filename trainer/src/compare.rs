//! Several runs side by side, grouped by variant (a sweep directory's variants, or a run
//! directory's `learner.variant`), the seeds of a variant as its replicates: the runs found
//! ([`Comparison::gather`]) with their curves and final evaluations, and each variant's final
//! figures over its seeds ([`results`]: mean, sample standard deviation (n - 1), n, the
//! paper's figure, and each seed's value). The deviation is between seeds, never between
//! episodes: each seed's value is already a mean over the protocol's betas. Where two of the
//! paper's variants are compared, [`paper_ordering`] tests its ordering on their seeds.
//! `trainer compare` writes them out.
//!
//! A run without a final evaluation (not started, training unfinished, or not evaluated) is
//! kept as unfinished. The final evaluation is `eval/final/summary.json` (a sweep's), else a
//! `trainer eval` of the run's last checkpoint.

use crate::curves::Curves;
use crate::error::bad_input;
use crate::evaluation::{EvalSummary, LightsEval, SUMMARY_FILE};
use crate::sweep::{Manifest, checkpoint_step, evaluation_dir, final_eval_dir};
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
    /// Its lights' evaluations beside the final one.
    pub lights: LightsFinals,
    pub curves: Curves,
}

impl Member {
    /// Its value of figure `f` (none without a final evaluation).
    pub fn value(&self, f: Figure) -> Option<f64> {
        self.eval
            .as_ref()
            .and_then(|e| f(e, &self.lights))
            .map(f64::from)
    }
}

/// A figure of a run's final evaluation and the lights' ones beside it.
pub type Figure = fn(&EvalSummary, &LightsFinals) -> Option<f32>;

/// The final evaluation figures in the table: name, label, value.
pub type Metric = (&'static str, &'static str, Figure);

pub const METRICS: [Metric; 20] = [
    ("landing_success", "landing success", |e, _| {
        Some(e.landing_success)
    }),
    ("inspection_success", "inspection success", |e, _| {
        Some(e.inspection_success)
    }),
    ("capture_request_ratio", "captures per request", |e, _| {
        e.capture_request_ratio
    }),
    (
        "request_to_capture_steps",
        "steps from request to capture",
        |e, _| e.request_to_capture_steps,
    ),
    (
        "landing_position_error_m",
        "landing position error, m",
        |e, _| e.assisted.landing.position_error_m,
    ),
    (
        "inspection_position_error_m",
        "inspection position error, m",
        |e, _| e.assisted.inspection.position_error_m,
    ),
    (
        "inspection_time_per_initial_distance_s_per_m",
        "inspection time per initial distance, s/m",
        |e, _| e.assisted.inspection.time_per_initial_distance_s_per_m,
    ),
    (
        "landing_green_precision",
        "green precision, landing",
        |e, _| e.assisted.landing.lights.green_precision,
    ),
    (
        "inspection_green_precision",
        "green precision, inspection",
        |e, _| e.assisted.inspection.lights.green_precision,
    ),
    (
        "unassisted_landing_success",
        "the pilot alone: landing success",
        |e, _| Some(e.unassisted_landing_success),
    ),
    (
        "unassisted_inspection_success",
        "the pilot alone: inspection success",
        |e, _| Some(e.unassisted_inspection_success),
    ),
    (
        "novice_landing_success",
        "novice band: landing success",
        |e, _| novice(e).map(|b| b.assisted.landing.success),
    ),
    (
        "novice_inspection_success",
        "novice band: inspection success",
        |e, _| novice(e).map(|b| b.assisted.inspection.success),
    ),
    (
        "novice_unassisted_landing_success",
        "novice band, the pilot alone: landing success",
        |e, _| novice(e).map(|b| b.unassisted.landing.success),
    ),
    (
        "novice_unassisted_inspection_success",
        "novice band, the pilot alone: inspection success",
        |e, _| novice(e).map(|b| b.unassisted.inspection.success),
    ),
    (
        "needs_green_landing_success",
        "needs green: landing success",
        |_, l| Some(l.needs_green.as_ref()?.landing_success),
    ),
    (
        "needs_green_inspection_success",
        "needs green: inspection success",
        |_, l| Some(l.needs_green.as_ref()?.inspection_success),
    ),
    (
        "needs_green_landing_of_may_react",
        "needs green: landing success, share of may react's",
        |e, l| share(l.needs_green.as_ref()?.landing_success, e.landing_success),
    ),
    (
        "needs_green_inspection_of_may_react",
        "needs green: inspection success, share of may react's",
        |e, l| {
            share(
                l.needs_green.as_ref()?.inspection_success,
                e.inspection_success,
            )
        },
    ),
    (
        "lights_inspection_time_saved",
        "lights shown against hidden: inspection time per initial distance saved",
        |e, l| {
            let hidden = l
                .lights_hidden
                .as_ref()?
                .assisted
                .inspection
                .time_per_initial_distance_s_per_m?;
            let shown = e.assisted.inspection.time_per_initial_distance_s_per_m?;
            (hidden > 0.0).then(|| 1.0 - shown / hidden)
        },
    ),
];

/// `part` as a share of `whole` (none for a zero whole).
fn share(part: f32, whole: f32) -> Option<f32> {
    (whole > 0.0).then(|| part / whole)
}

/// A run's lights' evaluations of its final checkpoint beside the final one, where flown
/// ([`LightsEval`]): by pilots who need green, and with the lights hidden.
#[derive(Clone, Debug, Default)]
pub struct LightsFinals {
    pub needs_green: Option<EvalSummary>,
    pub lights_hidden: Option<EvalSummary>,
}

/// The first skill band's figures (the novices: beta below 1/3 by default).
fn novice(e: &EvalSummary) -> Option<&crate::protocol::BandFigures> {
    e.bands
        .iter()
        .find(|b| b.band == crate::protocol::BAND_NAMES[0])
}

/// The paper's figure of `metric` for `variant` (its validation figures, paper: Policy Module
/// Ablation; the pilot alone's for any variant), where the paper gives one.
pub fn paper_value(variant: &str, metric: &str) -> Option<f64> {
    use crate::protocol::{PAPER_INSPECTION_SUCCESS, PAPER_LANDING_SUCCESS, paper_figures};
    let p = paper_figures(variant);
    let v = match metric {
        "landing_success" => p?.paper_landing_success,
        "inspection_success" => p?.paper_inspection_success,
        "capture_request_ratio" => p?.paper_capture_request_ratio,
        "request_to_capture_steps" => p?.paper_request_to_capture_steps,
        "unassisted_landing_success" => PAPER_LANDING_SUCCESS,
        "unassisted_inspection_success" => PAPER_INSPECTION_SUCCESS,
        _ => return None,
    };
    Some(f64::from(v))
}

/// The paper's ordering of its three variants (paper: Policy Module Ablation), best first.
pub const PAPER_ORDER: [&str; 3] = ["shared-td3", "no-temporal-decoder", "standard-td3"];

/// Whether one variant's seeds are ahead of another's on a figure.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OrderTest {
    /// The variant the paper puts ahead, and the one behind.
    pub ahead: String,
    pub behind: String,
    pub metric: &'static str,
    /// `ahead`'s mean over seeds minus `behind`'s.
    pub difference: Option<f64>,
    /// Pairs of seeds (one of each variant) in the paper's order, of all pairs.
    pub pairs_in_order: usize,
    pub pairs: usize,
    /// The one-sided exact permutation p-value of the difference of means
    /// ([`crate::stats::permutation_p_greater`]).
    pub p: Option<f64>,
}

/// The paper's ordering tested on the success rates, for each pair of its variants in
/// `results` (those whose runs flew one protocol).
pub fn paper_ordering(results: &[VariantResults]) -> Vec<OrderTest> {
    let find = |name: &str| {
        results
            .iter()
            .find(|v| v.variant == name && !v.protocols_differ)
    };
    let mut out = Vec::new();
    for (i, ahead) in PAPER_ORDER.iter().enumerate() {
        for behind in &PAPER_ORDER[i + 1..] {
            let (Some(a), Some(b)) = (find(ahead), find(behind)) else {
                continue;
            };
            for metric in ["landing_success", "inspection_success"] {
                let (Some(ra), Some(rb)) = (a.row(metric), b.row(metric)) else {
                    continue;
                };
                let values =
                    |r: &Row| -> Vec<f64> { r.values.iter().filter_map(|x| x.value).collect() };
                let (xa, xb) = (values(ra), values(rb));
                out.push(OrderTest {
                    ahead: a.variant.clone(),
                    behind: b.variant.clone(),
                    metric,
                    difference: ra.mean.zip(rb.mean).map(|(x, y)| x - y),
                    pairs_in_order: xa.iter().map(|x| xb.iter().filter(|y| x > y).count()).sum(),
                    pairs: xa.len() * xb.len(),
                    p: crate::stats::permutation_p_greater(&xa, &xb),
                });
            }
        }
    }
    out
}

/// One figure of one variant over its seeds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Row {
    pub metric: &'static str,
    pub mean: Option<f64>,
    /// Sample standard deviation (n - 1) over seeds.
    pub sd: Option<f64>,
    /// Seeds with a value.
    pub n: usize,
    /// The paper's figure ([`paper_value`]).
    pub paper: Option<f64>,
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
    /// Whether the run has a final evaluation.
    pub finished: bool,
}

/// What a final evaluation flew: its betas and how its pilots were set up. Figures flown on
/// two protocols do not compare.
#[derive(Clone, Debug, PartialEq)]
pub struct Flown {
    pub betas: Vec<f32>,
    pub pilots: crate::evaluation::Pilots,
}

impl Flown {
    pub fn of(e: &EvalSummary) -> Self {
        Self {
            betas: e.beta_values.clone(),
            pilots: e.pilots.clone(),
        }
    }
}

/// The distinct protocols that `members`' final evaluations flew, in order of appearance.
pub fn protocols<'a>(members: impl IntoIterator<Item = &'a Member>) -> Vec<Flown> {
    let mut out: Vec<Flown> = Vec::new();
    for e in members.into_iter().filter_map(|m| m.eval.as_ref()) {
        let f = Flown::of(e);
        if !out.contains(&f) {
            out.push(f);
        }
    }
    out
}

/// A variant's runs and figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct VariantResults {
    pub variant: String,
    pub seeds: Vec<u64>,
    /// The runs without a final evaluation.
    pub unfinished: Vec<Unfinished>,
    /// Its runs' final evaluations flew different protocols: no mean or sd is given.
    pub protocols_differ: bool,
    pub rows: Vec<Row>,
}

impl VariantResults {
    /// The row of figure `metric`.
    pub fn row(&self, metric: &str) -> Option<&Row> {
        self.rows.iter().find(|r| r.metric == metric)
    }
}

/// The final evaluation of `run` at its last checkpoint `step`: the sweep's `eval/final/`, else
/// a `trainer eval` of that checkpoint (one with the paper's pilots where there is one, then
/// the one with the most betas), never one by the selection pilots (`--selection`), whose
/// figures are for choosing, not for reporting.
fn final_evaluation(run: &RunDir, step: Option<u64>) -> Option<EvalSummary> {
    let validation = envsim::EpisodeSpec::VALIDATION_SEEDS;
    let of_step = |e: &EvalSummary| {
        e.assistant == "policy" && e.checkpoint == step && e.pilots.seeds == validation
    };
    candidates(run, &final_eval_dir(run), of_step)
        .into_iter()
        .max_by_key(|e| (e.pilots.are_the_papers(), e.betas))
}

/// The evaluation in `dir` of `run` if `keep` takes it; else every evaluation of `run` that
/// `keep` takes, in name order.
fn candidates(run: &RunDir, dir: &Path, keep: impl Fn(&EvalSummary) -> bool) -> Vec<EvalSummary> {
    let read = |d: &Path| EvalSummary::read(&d.join(SUMMARY_FILE)).ok();
    if let Some(e) = read(dir).filter(&keep) {
        return vec![e];
    }
    run.eval_dirs()
        .iter()
        .filter_map(|d| read(d))
        .filter(keep)
        .collect()
}

/// The lights' evaluation `which` of `run` beside its final evaluation `fin`: the sweep's
/// `eval/final-<name>/`, else a `trainer eval` of the same checkpoint on the same betas by the
/// same pilots with only the feedback type or the lights changed ([`LightsEval::flown_by`]).
fn lights_evaluation(run: &RunDir, fin: &EvalSummary, which: LightsEval) -> Option<EvalSummary> {
    let beside = |e: &EvalSummary| {
        e.assistant == fin.assistant
            && e.checkpoint == fin.checkpoint
            && e.beta_values == fin.beta_values
            && which.flown_by(&e.pilots, &fin.pilots)
    };
    candidates(run, &evaluation_dir(run, Some(which)), beside)
        .into_iter()
        .next()
}

/// A run that the paths name, before it is read.
#[derive(Debug)]
struct Found {
    /// Where it came from: the sweep directory's name, or the run directory's parent's.
    place: String,
    variant: String,
    seed: u64,
    dir: PathBuf,
    /// The command that trains and evaluates a sweep's run (`None`: a run directory).
    sweep: Option<String>,
}

/// A run directory as a member of the comparison, named `group`.
fn member(found: Found, group: String, warnings: &mut Vec<String>) -> Member {
    let dir = found.dir;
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
    // What finishes it: the sweep again for a sweep's run, else resume or eval.
    let why = |state: &str, command: String| {
        let command = found.sweep.clone().unwrap_or(command);
        Some(format!("{state}; finish it with `{command}`"))
    };
    let resume = || format!("trainer resume {}", dir.display());
    let (unfinished, eval) = match &summary {
        _ if !run.holds_run() => (why("not started", resume()), None),
        None => (why("training unfinished", resume()), None),
        Some(s) if s.status != Ending::Finished => {
            let how = match s.status {
                Ending::Requeue => "training unfinished (stopped for requeue)",
                _ => "training unfinished (stopped)",
            };
            (why(how, resume()), None)
        }
        Some(_) => match final_evaluation(&run, step) {
            Some(e) => (None, Some(e)),
            None => {
                let eval = format!("trainer eval {}", dir.display());
                (why("trained, no final evaluation", eval), None)
            }
        },
    };
    let lights = match &eval {
        Some(e) => LightsFinals {
            needs_green: lights_evaluation(&run, e, LightsEval::NeedsGreen),
            lights_hidden: lights_evaluation(&run, e, LightsEval::LightsHidden),
        },
        None => LightsFinals::default(),
    };
    Member {
        variant: group,
        seed: found.seed,
        dir,
        unfinished,
        eval,
        lights,
        curves,
    }
}

/// The runs that `paths` name: each sweep directory's runs, and run directories.
fn members(paths: &[PathBuf], warnings: &mut Vec<String>) -> anyhow::Result<Vec<Member>> {
    let mut found: Vec<Found> = Vec::new();
    for path in paths {
        let name = path
            .file_name()
            .map_or(path.display().to_string(), |n| n.to_string_lossy().into());
        if let Some(m) = Manifest::read(path)? {
            let sweep = format!(
                "trainer sweep {} --dir {}",
                m.sweep_file.display(),
                path.display()
            );
            for r in m.runs {
                found.push(Found {
                    place: name.clone(),
                    variant: r.variant,
                    seed: r.seed,
                    dir: path.join(r.dir),
                    sweep: Some(sweep.clone()),
                });
            }
        } else if RunDir::new(path).holds_run() {
            let cfg: TrainConfig = TrainConfig::load(Some(&RunDir::new(path).config()), &[])?;
            let place = path
                .parent()
                .and_then(Path::file_name)
                .map_or(name, |n| n.to_string_lossy().into());
            found.push(Found {
                place,
                variant: cfg.learner.variant.name().to_string(),
                seed: cfg.run.seed,
                dir: path.clone(),
                sweep: None,
            });
        } else {
            return Err(bad_input(format!(
                "{}: neither a sweep directory (no sweep.json) nor a run directory (no config.toml)",
                path.display()
            )));
        }
    }
    // A run named twice (or by two spellings of its path) counts once.
    let mut seen = std::collections::HashSet::new();
    found.retain(|f| seen.insert(std::fs::canonicalize(&f.dir).unwrap_or_else(|_| f.dir.clone())));
    let names = group_names(&found);
    Ok(found
        .into_iter()
        .zip(names)
        .map(|(f, name)| member(f, name, warnings))
        .collect())
}

/// Each run's group: its variant; when two runs of one variant and seed come from two places,
/// the variant prefixed by the place (the sweep, or the run directory's parent), or, where that
/// still leaves two runs of one seed in a group, each run directory as given. A group never
/// holds two runs of one seed.
fn group_names(found: &[Found]) -> Vec<String> {
    let places: [fn(&Found) -> String; 3] = [
        |f| f.variant.clone(),
        |f| format!("{}/{}", f.place, f.variant),
        |f| format!("{} ({})", f.dir.display(), f.variant),
    ];
    let unique = |names: &[String]| {
        names.iter().enumerate().all(|(i, a)| {
            names[..i]
                .iter()
                .zip(found)
                .all(|(b, f)| a != b || f.seed != found[i].seed)
        })
    };
    for place in &places[..2] {
        let names: Vec<String> = found.iter().map(place).collect();
        if unique(&names) {
            return names;
        }
    }
    found.iter().map(places[2]).collect()
}

/// The runs to compare, and where their comparison goes by default.
#[derive(Debug)]
pub struct Comparison {
    pub members: Vec<Member>,
    /// What could not be read (segments cut short or skipped, unreadable logs).
    pub warnings: Vec<String>,
    /// `compare/` in the sweep directory when one sweep is compared; else none (the
    /// comparison belongs to no one directory, so `--out` names it).
    pub default_out: Option<PathBuf>,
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
            [one] if Manifest::read(one)?.is_some() => Some(one.join("compare")),
            _ => None,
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
            let protocols_differ = protocols(ms.iter().copied()).len() > 1;
            let rows = METRICS
                .iter()
                .map(|&(metric, _, f)| {
                    let values: Vec<SeedValue> = ms
                        .iter()
                        .map(|m| SeedValue {
                            seed: m.seed,
                            value: m.value(f),
                            finished: m.unfinished.is_none(),
                        })
                        .collect();
                    let present: Vec<f64> = values.iter().filter_map(|v| v.value).collect();
                    let stats = if protocols_differ {
                        None
                    } else {
                        crate::stats::mean_sd(&present)
                    };
                    Row {
                        metric,
                        mean: stats.map(|s| s.0),
                        sd: stats.and_then(|s| s.1),
                        n: present.len(),
                        paper: paper_value(&variant, metric),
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
                protocols_differ,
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
            lights: LightsFinals::default(),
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
    fn a_runs_final_evaluation_is_the_one_with_the_papers_pilots() {
        let dir =
            std::env::temp_dir().join(format!("wingman-compare-final-{}", std::process::id()));
        let run = RunDir::new(&dir);
        // Evaluations of the last checkpoint (20) by other pilots, named to sort on either side.
        let write = |name: &str, landing: f32, feedback: &str, lights: &str| {
            let mut e = member("v", 0, Some(landing)).eval.unwrap();
            e.pilots.feedback = feedback.into();
            e.pilots.lights = lights.into();
            let d = dir.join("eval").join(name);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join(SUMMARY_FILE), serde_json::to_vec(&e).unwrap()).unwrap();
        };
        write("a-needs-green", 0.9, "needs-green", "shown");
        write("b", 0.6, "may-react", "shown");
        write("c-lights-hidden", 0.3, "may-react", "hidden");
        let e = final_evaluation(&run, Some(20)).unwrap();
        assert_eq!(e.landing_success, 0.6);
        // The selection pilots' figures are never the final ones, even the only ones.
        std::fs::remove_dir_all(dir.join("eval")).unwrap();
        write("d-selection", 0.8, "may-react", "shown");
        let d = dir.join("eval/d-selection").join(SUMMARY_FILE);
        let mut e: EvalSummary = serde_json::from_slice(&std::fs::read(&d).unwrap()).unwrap();
        assert!(final_evaluation(&run, Some(20)).is_some());
        e.pilots.seeds = 7000;
        std::fs::write(&d, serde_json::to_vec(&e).unwrap()).unwrap();
        assert!(final_evaluation(&run, Some(20)).is_none());
        assert!(
            final_evaluation(&run, Some(21)).is_none(),
            "another checkpoint's"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_lights_evaluations_are_those_beside_the_final_one() {
        let dir =
            std::env::temp_dir().join(format!("wingman-compare-lights-{}", std::process::id()));
        let run = RunDir::new(&dir);
        let write = |name: &str, landing: f32, feedback: &str, lights: &str, checkpoint: u64| {
            let mut e = member("v", 0, Some(landing)).eval.unwrap();
            e.pilots.feedback = feedback.into();
            e.pilots.lights = lights.into();
            e.checkpoint = Some(checkpoint);
            e.assisted.inspection.time_per_initial_distance_s_per_m =
                Some(if lights == "hidden" { 5.0 } else { 4.0 });
            let d = dir.join("eval").join(name);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join(SUMMARY_FILE), serde_json::to_vec(&e).unwrap()).unwrap();
            e
        };
        let fin = write("final", 0.8, "may-react", "shown", 20);
        // Another checkpoint's, and pilots who differ in more than the lights.
        write("a-old-needs-green", 0.1, "needs-green", "shown", 10);
        write("b-ignores-hidden", 0.2, "ignores", "hidden", 20);
        let find = |l| lights_evaluation(&run, &fin, l).map(|e| e.landing_success);
        assert_eq!(find(LightsEval::NeedsGreen), None);
        assert_eq!(find(LightsEval::LightsHidden), None);
        write("c-needs-green", 0.6, "needs-green", "shown", 20);
        write("final-lights-hidden", 0.7, "may-react", "hidden", 20);
        assert_eq!(find(LightsEval::NeedsGreen), Some(0.6));
        assert_eq!(find(LightsEval::LightsHidden), Some(0.7));
        std::fs::remove_dir_all(&dir).unwrap();

        let mut m = member("v", 0, Some(0.8));
        let value = |m: &Member, name: &str| {
            let f = METRICS.iter().find(|x| x.0 == name).unwrap().2;
            m.value(f)
        };
        assert_eq!(value(&m, "needs_green_landing_of_may_react"), None);
        let mut ng = m.eval.clone().unwrap();
        ng.landing_success = 0.6;
        let mut hidden = m.eval.clone().unwrap();
        hidden.assisted.inspection.time_per_initial_distance_s_per_m = Some(5.0);
        m.eval
            .as_mut()
            .unwrap()
            .assisted
            .inspection
            .time_per_initial_distance_s_per_m = Some(4.0);
        m.lights = LightsFinals {
            needs_green: Some(ng),
            lights_hidden: Some(hidden),
        };
        let close = |x: Option<f64>, want: f64| (x.unwrap() - want).abs() < 1e-6;
        assert!(close(value(&m, "needs_green_landing_success"), 0.6));
        assert!(close(value(&m, "needs_green_landing_of_may_react"), 0.75));
        assert!(close(value(&m, "needs_green_inspection_of_may_react"), 1.0));
        assert!(close(value(&m, "lights_inspection_time_saved"), 0.2));
    }

    fn found(place: &str, variant: &str, seed: u64, dir: &str) -> Found {
        Found {
            place: place.into(),
            variant: variant.into(),
            seed,
            dir: dir.into(),
            sweep: None,
        }
    }

    #[test]
    fn a_group_never_holds_two_runs_of_one_seed() {
        let names = |f: &[Found]| group_names(f);
        // Distinct seeds of one variant: one group, whatever the places.
        let apart = [found("x", "a", 1, "x/r1"), found("y", "a", 2, "y/r2")];
        assert_eq!(names(&apart), ["a", "a"]);
        // Seed 7 twice, from two parents (`A/run B/run`): named by the parent.
        let two = [
            found("A", "a", 7, "A/run"),
            found("B", "a", 7, "B/run"),
            found("B", "b", 7, "B/other"),
        ];
        assert_eq!(names(&two), ["A/a", "B/a", "B/b"]);
        // Seed 7 twice under one parent (`runs/smoke-1 runs/smoke-2`): each run its own group.
        let same_parent = [
            found("runs", "a", 7, "runs/smoke-1"),
            found("runs", "a", 7, "runs/smoke-2"),
        ];
        assert_eq!(
            names(&same_parent),
            ["runs/smoke-1 (a)", "runs/smoke-2 (a)"]
        );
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
        let finished: Vec<bool> = landing.values.iter().map(|v| v.finished).collect();
        assert_eq!(finished, [true, true, false]);
        let b = &r[1];
        assert_eq!(
            (b.rows[0].mean, b.rows[0].sd, b.rows[0].n),
            (Some(1.0), None, 1)
        );
        assert_eq!(b.rows[2].n, 0, "captures per request undefined");
    }
}
