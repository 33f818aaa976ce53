//! The paper's simulated validation protocol as the trainer reports it: the beta sweep, the
//! figures of one flight of the protocol averaged over betas, the per-beta CSV, and the
//! paper's own figures (the paper, "Policy Module Ablation: Simulated Validation Results").
//! The protocol itself, and the definition of every figure, is envsim's `validation` module.

use crate::stats::{Z95, mcnemar_exact, wilson};
use envsim::env::FailureCause;
use envsim::obs::TaskKind;
use envsim::validation::{
    BetaResult, FailureCounts, LightCounts, TaskFigures, TaskRecord, ValidationReport,
};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// The paper's unassisted simulated pilot, averaged over betas.
pub const PAPER_LANDING_SUCCESS: f32 = 0.488;
pub const PAPER_INSPECTION_SUCCESS: f32 = 0.226;

/// The paper's figures for one trained model in simulated validation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PaperFigures {
    pub paper_landing_success: f32,
    pub paper_inspection_success: f32,
    pub paper_capture_request_ratio: f32,
    pub paper_request_to_capture_steps: f32,
}

/// The paper's figures for a learner variant (`shared-td3`, `no-temporal-decoder`,
/// `standard-td3`).
pub fn paper_figures(variant: &str) -> Option<PaperFigures> {
    let (l, i, r, s) = match variant {
        "shared-td3" => (0.976, 0.946, 1.01, 7.5),
        "no-temporal-decoder" => (0.844, 0.639, 2.22, 1.0),
        "standard-td3" => (0.764, 0.463, 3.25, 0.4),
        _ => return None,
    };
    Some(PaperFigures {
        paper_landing_success: l,
        paper_inspection_success: i,
        paper_capture_request_ratio: r,
        paper_request_to_capture_steps: s,
    })
}

/// The validation sweep's betas from 0 to 1 in steps of `step` (`--beta-step`; the paper's
/// 0.01 gives 101 values).
/// `x` to four decimals, without trailing zeros.
fn short(x: f32) -> f32 {
    (x * 1e4).round() / 1e4
}

/// The step must divide [0, 1] into whole steps, so that the sweep ends at beta = 1.
pub fn betas(step: f32) -> Result<Vec<f32>, String> {
    if !(step > 0.0 && step <= 1.0) {
        return Err(format!("--beta-step must be in (0, 1], got {step}"));
    }
    let n = (1.0 / step).round() as usize;
    if (n as f32 * step - 1.0).abs() > 1e-4 {
        return Err(format!(
            "--beta-step {step} does not divide [0, 1] into whole steps (1 / {step} = {:.2}), so \
             the sweep would miss beta = 1; take 1 / n, e.g. {} or {}",
            1.0 / step,
            short(1.0 / n.max(1) as f32),
            short(1.0 / (n + 1) as f32)
        ));
    }
    let mut b: Vec<f32> = (0..=n).map(|i| (i as f32 * step).min(1.0)).collect();
    b[n] = 1.0;
    Ok(b)
}

/// A note for a flight most of whose tasks were still open at the episode's step limit: its
/// success rates then measure `env.max_steps` more than the flying.
pub fn step_limit_note(f: &Figures, max_steps: u32) -> Option<String> {
    let tasks = f.landing.tasks + f.inspection.tasks;
    let open = f.landing.unfinished + f.inspection.unfinished;
    let protocol = envsim::EnvConfig::default().max_steps;
    (tasks > 0 && 2 * open > tasks && max_steps < protocol).then(|| {
        format!(
            "{open} of {tasks} tasks were still open when their episodes ended at env.max_steps = \
             {max_steps} (the validation protocol's is {protocol}): these success rates measure \
             that limit; --set env.max_steps={protocol} flies the whole missions"
        )
    })
}

/// One task kind's figures averaged over betas (success rate, errors and efficiency; `None`
/// where a figure is undefined at every beta), and its task counts summed over betas.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KindSummary {
    pub success: f32,
    pub position_error_m: Option<f32>,
    pub yaw_error_deg: Option<f32>,
    pub time_per_initial_distance_s_per_m: Option<f32>,
    pub distance_per_initial_distance: Option<f32>,
    pub tasks: u32,
    pub successes: u32,
    pub attempts: u32,
    pub gave_up: u32,
    pub unfinished: u32,
    /// The 95 % Wilson score interval of the success rate over the tasks flown.
    #[serde(default)]
    pub success_ci: [f32; 2],
    /// Failed tasks by the first success condition they missed.
    #[serde(default)]
    pub failures: FailureCounts,
    /// The assistant's lights over the steps flown for these tasks.
    #[serde(default)]
    pub lights: LightSummary,
}

/// The lights of one task kind: the step counts and their ratios (`None` where undefined).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LightSummary {
    #[serde(flatten)]
    pub counts: LightCounts,
    pub red_share: Option<f32>,
    pub green_share: Option<f32>,
    /// Green steps with the UAV placed, over green steps.
    pub green_precision: Option<f32>,
    /// Placed steps with green, over placed steps.
    pub green_recall: Option<f32>,
    /// Red steps with the pilot heading for another platform, over red steps.
    pub red_precision: Option<f32>,
    /// Steps with the pilot heading for another platform that showed red.
    pub red_recall: Option<f32>,
    /// How well the red output ranks those steps above the others, at any threshold (the
    /// ROC area: 0.5 chance, 1 perfect).
    #[serde(default)]
    pub red_auc: Option<f32>,
}

impl LightSummary {
    pub fn of(c: LightCounts) -> Self {
        Self {
            counts: c,
            red_share: c.red_share(),
            green_share: c.green_share(),
            green_precision: c.green_precision(),
            green_recall: c.green_recall(),
            red_precision: c.red_precision(),
            red_recall: c.red_recall(),
            red_auc: c.red_auc(),
        }
    }
}

/// The figures of one flight of the protocol (assisted, or the pilot alone).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Figures {
    pub landing: KindSummary,
    pub inspection: KindSummary,
    /// Pooled over the protocol; `None` unassisted or without requests.
    pub capture_request_ratio: Option<f32>,
    pub request_to_capture_steps: Option<f32>,
    pub episodes: u32,
    pub env_steps: u64,
}

fn finite(x: f32) -> Option<f32> {
    x.is_finite().then_some(x)
}

impl Figures {
    pub fn of(report: &ValidationReport) -> Self {
        let kind = |f: fn(&BetaResult) -> &TaskFigures| {
            let sum = |g: fn(&TaskFigures) -> u32| report.per_beta.iter().map(|b| g(f(b))).sum();
            KindSummary {
                success: report.mean(|b| f(b).rate()),
                position_error_m: finite(report.mean(|b| f(b).position_error_m)),
                yaw_error_deg: finite(report.mean(|b| f(b).yaw_error_deg)),
                time_per_initial_distance_s_per_m: finite(
                    report.mean(|b| f(b).time_per_initial_distance_s_per_m),
                ),
                distance_per_initial_distance: finite(
                    report.mean(|b| f(b).distance_per_initial_distance),
                ),
                tasks: sum(|t| t.tasks),
                successes: sum(|t| t.successes),
                attempts: sum(|t| t.attempts),
                gave_up: sum(|t| t.gave_up),
                unfinished: sum(|t| t.unfinished),
                success_ci: wilson(sum(|t| t.successes), sum(|t| t.tasks), Z95).map(|x| x as f32),
                failures: report
                    .per_beta
                    .iter()
                    .fold(FailureCounts::default(), |mut a, b| {
                        a.merge(&f(b).failures);
                        a
                    }),
                lights: LightSummary::of(report.per_beta.iter().fold(
                    LightCounts::default(),
                    |mut a, b| {
                        a.merge(&f(b).lights);
                        a
                    },
                )),
            }
        };
        Self {
            landing: kind(|b| &b.landing),
            inspection: kind(|b| &b.inspection),
            capture_request_ratio: finite(report.capture_request_ratio()),
            request_to_capture_steps: finite(report.request_to_capture_steps()),
            episodes: report.episodes,
            env_steps: report.env_steps,
        }
    }
}

/// The skill bands of the pilots: novice below the first edge, skilled from the second on,
/// intermediate between (betas; default 1/3 and 2/3).
pub const DEFAULT_BAND_EDGES: [f32; 2] = [1.0 / 3.0, 2.0 / 3.0];

/// The names of the three skill bands, from the lowest beta up.
pub const BAND_NAMES: [&str; 3] = ["novice", "intermediate", "skilled"];

/// One skill band's figures: its beta range `[low, high)` (the last band's includes 1) and
/// both flights' figures over its betas.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BandFigures {
    pub band: String,
    pub beta_low: f32,
    pub beta_high: f32,
    pub betas: usize,
    pub assisted: Figures,
    pub unassisted: Figures,
}

/// The band index of `beta` for `edges`.
pub fn band_of(beta: f32, edges: [f32; 2]) -> usize {
    if beta < edges[0] {
        0
    } else if beta < edges[1] {
        1
    } else {
        2
    }
}

/// `report` restricted to the betas of band `band`.
fn band_report(report: &ValidationReport, edges: [f32; 2], band: usize) -> ValidationReport {
    let keep: Vec<usize> = (0..report.per_beta.len())
        .filter(|&i| band_of(report.per_beta[i].beta, edges) == band)
        .collect();
    let per_beta: Vec<BetaResult> = keep.iter().map(|&i| report.per_beta[i].clone()).collect();
    let k = per_beta.len().max(1) as f32;
    ValidationReport {
        landing_success: per_beta.iter().map(|b| b.landing_rate()).sum::<f32>() / k,
        inspection_success: per_beta.iter().map(|b| b.inspection_rate()).sum::<f32>() / k,
        episodes: 0,
        env_steps: 0,
        tasks: report
            .tasks
            .iter()
            .filter(|t| keep.contains(&(t.beta_index as usize)))
            .copied()
            .collect(),
        per_beta,
    }
}

/// Both flights' figures per skill band (bands without betas are left out).
pub fn bands(
    assisted: &ValidationReport,
    unassisted: &ValidationReport,
    edges: [f32; 2],
) -> Vec<BandFigures> {
    let bounds = [0.0, edges[0], edges[1], 1.0];
    (0..3)
        .filter_map(|band| {
            let a = band_report(assisted, edges, band);
            if a.per_beta.is_empty() {
                return None;
            }
            let u = band_report(unassisted, edges, band);
            Some(BandFigures {
                band: BAND_NAMES[band].into(),
                beta_low: bounds[band],
                beta_high: bounds[band + 1],
                betas: a.per_beta.len(),
                assisted: Figures::of(&a),
                unassisted: Figures::of(&u),
            })
        })
        .collect()
}

/// Two flights of the same protocol compared task by task for one task kind: the tasks both,
/// only the first, only the second and neither succeeded, the difference of the success rates
/// (first minus second) and McNemar's exact two-sided p-value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Paired {
    pub tasks: u32,
    pub both: u32,
    pub first_only: u32,
    pub second_only: u32,
    pub neither: u32,
    pub difference: f32,
    pub mcnemar_p: f64,
}

/// Both task kinds paired ([`paired`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairedFigures {
    pub landing: Paired,
    pub inspection: Paired,
}

/// The flights `first` and `second` paired task by task, or why they cannot be (not the same
/// protocol).
pub fn paired(first: &[TaskRecord], second: &[TaskRecord]) -> Result<PairedFigures, String> {
    let same = first.len() == second.len()
        && first.iter().zip(second).all(|(a, b)| {
            (a.beta_index, a.mission, a.pilot_seed, a.task, a.kind)
                == (b.beta_index, b.mission, b.pilot_seed, b.task, b.kind)
        });
    if !same {
        return Err("the two flights did not fly the same tasks".into());
    }
    let kind = |k: TaskKind| {
        let mut p = Paired {
            tasks: 0,
            both: 0,
            first_only: 0,
            second_only: 0,
            neither: 0,
            difference: 0.0,
            mcnemar_p: 1.0,
        };
        for (a, b) in first.iter().zip(second).filter(|(a, _)| a.kind == k) {
            p.tasks += 1;
            match (a.success, b.success) {
                (true, true) => p.both += 1,
                (true, false) => p.first_only += 1,
                (false, true) => p.second_only += 1,
                (false, false) => p.neither += 1,
            }
        }
        p.difference = (p.first_only as f32 - p.second_only as f32) / p.tasks.max(1) as f32;
        p.mcnemar_p = mcnemar_exact(p.first_only, p.second_only);
        p
    };
    Ok(PairedFigures {
        landing: kind(TaskKind::Land),
        inspection: kind(TaskKind::Inspect),
    })
}

/// The per-beta CSV's header.
const CSV_HEADER: &str = "beta,\
landings,landing_successes,landing_rate,landing_attempts,landing_unfinished,\
landing_position_error_m,landing_yaw_error_deg,landing_time_per_initial_distance_s_per_m,landing_distance_per_initial_distance,\
inspections,inspection_successes,inspection_rate,inspection_attempts,inspection_gave_up,inspection_unfinished,\
inspection_position_error_m,inspection_yaw_error_deg,inspection_time_per_initial_distance_s_per_m,inspection_distance_per_initial_distance,\
pilot_requests,assistant_captures,capture_request_ratio,request_to_capture_steps";

/// The light columns of each task kind, after its failure columns.
const LIGHT_COLUMNS: [&str; 7] = [
    "steps",
    "red_steps",
    "green_steps",
    "placed_steps",
    "green_placed_steps",
    "misdirected_steps",
    "red_misdirected_steps",
];

/// The per-beta CSV's header: the figures, then per task kind its failures by cause and its
/// light counts.
fn csv_header() -> String {
    let mut h = String::from(CSV_HEADER);
    for kind in ["landing", "inspection"] {
        for c in FailureCause::ALL {
            let _ = write!(h, ",{kind}_failed_{}", c.name());
        }
        for l in LIGHT_COLUMNS {
            let _ = write!(h, ",{kind}_{l}");
        }
    }
    h.push('\n');
    h
}

/// One row per beta; undefined figures are empty fields.
pub fn csv(report: &ValidationReport) -> String {
    let mut s = csv_header();
    for b in &report.per_beta {
        let _ = write!(s, "{:.2}", b.beta);
        for (f, gave_up) in [(&b.landing, false), (&b.inspection, true)] {
            let _ = write!(
                s,
                ",{},{},{:.4},{},",
                f.tasks,
                f.successes,
                f.rate(),
                f.attempts
            );
            if gave_up {
                let _ = write!(s, "{},", f.gave_up);
            }
            let _ = write!(
                s,
                "{},{},{},{},{}",
                f.unfinished,
                opt(f.position_error_m),
                opt(f.yaw_error_deg),
                opt(f.time_per_initial_distance_s_per_m),
                opt(f.distance_per_initial_distance)
            );
        }
        let _ = write!(
            s,
            ",{},{},{},{}",
            b.pilot_requests,
            b.assistant_captures,
            opt(b.capture_request_ratio),
            opt(b.request_to_capture_steps)
        );
        for f in [&b.landing, &b.inspection] {
            for c in FailureCause::ALL {
                let _ = write!(s, ",{}", f.failures.get(c));
            }
            let l = &f.lights;
            for v in [
                l.steps,
                l.red_steps,
                l.green_steps,
                l.placed_steps,
                l.green_placed_steps,
                l.misdirected_steps,
                l.red_misdirected_steps,
            ] {
                let _ = write!(s, ",{v}");
            }
        }
        s.push('\n');
    }
    s
}

/// `bands.csv`: one row per flight and skill band.
pub fn bands_csv(bands: &[BandFigures]) -> String {
    let mut s = String::from(
        "flight,band,beta_low,beta_high,betas,landing_success,landing_ci_low,landing_ci_high,\
inspection_success,inspection_ci_low,inspection_ci_high,landing_tasks,inspection_tasks,\
landing_green_precision,landing_green_recall,inspection_green_precision,inspection_green_recall\n",
    );
    for b in bands {
        for (flight, f) in [("assisted", &b.assisted), ("unassisted", &b.unassisted)] {
            let o = |x: Option<f32>| x.map_or(String::new(), |v| format!("{v:.4}"));
            let _ = writeln!(
                s,
                "{flight},{},{:.4},{:.4},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{},{},{},{},{},{}",
                b.band,
                b.beta_low,
                b.beta_high,
                b.betas,
                f.landing.success,
                f.landing.success_ci[0],
                f.landing.success_ci[1],
                f.inspection.success,
                f.inspection.success_ci[0],
                f.inspection.success_ci[1],
                f.landing.tasks,
                f.inspection.tasks,
                o(f.landing.lights.green_precision),
                o(f.landing.lights.green_recall),
                o(f.inspection.lights.green_precision),
                o(f.inspection.lights.green_recall),
            );
        }
    }
    s
}

/// `failures.csv`: failed tasks by cause, one row per flight, band (and `all`), task kind and
/// cause.
pub fn failures_csv(assisted: &Figures, unassisted: &Figures, bands: &[BandFigures]) -> String {
    let mut s = String::from("flight,band,kind,cause,tasks,failed\n");
    let mut rows = |flight: &str, band: &str, f: &Figures| {
        for (kind, k) in [("landing", &f.landing), ("inspection", &f.inspection)] {
            for c in FailureCause::ALL {
                let _ = writeln!(
                    s,
                    "{flight},{band},{kind},{},{},{}",
                    c.name(),
                    k.tasks,
                    k.failures.get(c)
                );
            }
        }
    };
    rows("assisted", "all", assisted);
    rows("unassisted", "all", unassisted);
    for b in bands {
        rows("assisted", &b.band, &b.assisted);
        rows("unassisted", &b.band, &b.unassisted);
    }
    s
}

/// The figures as lines of text, one per task kind (for stderr).
pub fn describe(f: &Figures) -> String {
    let o = |x: Option<f32>, d: usize| x.map_or("-".into(), |v| format!("{v:.d$}"));
    let mut s = String::new();
    for (name, k) in [("landing", &f.landing), ("inspection", &f.inspection)] {
        let _ = writeln!(
            s,
            "  {name}: {:.1} % [{:.1}, {:.1}] ({} of {} tasks; {} attempts, {} given up, {} unfinished); position error {} m, yaw error {} deg, time/initial distance {} s/m, distance/initial distance {}",
            100.0 * k.success,
            100.0 * k.success_ci[0],
            100.0 * k.success_ci[1],
            k.successes,
            k.tasks,
            k.attempts,
            k.gave_up,
            k.unfinished,
            o(k.position_error_m, 3),
            o(k.yaw_error_deg, 1),
            o(k.time_per_initial_distance_s_per_m, 2),
            o(k.distance_per_initial_distance, 2)
        );
    }
    for (name, k) in [("landings", &f.landing), ("inspections", &f.inspection)] {
        let failed: Vec<String> = FailureCause::ALL
            .iter()
            .filter(|&&c| k.failures.get(c) > 0)
            .map(|&c| format!("{} {}", c.name(), k.failures.get(c)))
            .collect();
        let l = &k.lights;
        let _ = writeln!(
            s,
            "  failed {name}: {}; lights: red {} and green {} of {} steps, green precision {}, green recall {}, red precision {}, red recall {}, red ROC area {}",
            if failed.is_empty() {
                "none".into()
            } else {
                failed.join(", ")
            },
            l.counts.red_steps,
            l.counts.green_steps,
            l.counts.steps,
            o(l.green_precision, 2),
            o(l.green_recall, 2),
            o(l.red_precision, 2),
            o(l.red_recall, 2),
            o(l.red_auc, 2)
        );
    }
    let _ = writeln!(
        s,
        "  captures per request {}, steps from request to capture {}",
        o(f.capture_request_ratio, 2),
        o(f.request_to_capture_steps, 1)
    );
    s
}

fn opt(x: f32) -> String {
    if x.is_finite() {
        format!("{x:.4}")
    } else {
        String::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use envsim::EnvConfig;
    use envsim::validation::{self, Protocol};

    #[test]
    fn betas_cover_zero_to_one() {
        assert_eq!(betas(0.01).unwrap().len(), 101);
        assert_eq!(betas(0.5).unwrap(), [0.0, 0.5, 1.0]);
        assert!(betas(0.0).is_err() && betas(1.5).is_err());
        for step in [0.01, 0.1, 0.2, 0.25, 1.0 / 3.0, 1.0] {
            let b = betas(step).unwrap();
            assert_eq!((b[0], *b.last().unwrap()), (0.0, 1.0), "{step}: {b:?}");
        }
        let old = betas(0.01).unwrap();
        assert_eq!(old[37], 37.0 * 0.01f32, "the paper's grid as before");
        let err = betas(0.3).unwrap_err();
        assert!(
            err.contains("does not divide") && err.contains("0.33"),
            "{err}"
        );
        assert!(betas(0.15).is_err() && betas(0.4).is_err());
    }

    /// A flight cut short by a small env.max_steps says so; the protocol's own limit does not.
    #[test]
    fn a_step_limit_that_ends_most_tasks_is_noted() {
        let cfg = EnvConfig {
            num_envs: 6,
            physics_shards: 2,
            max_steps: 60,
            ..EnvConfig::default()
        };
        let report = validation::run(&cfg, &Protocol::paper(vec![0.5]), None, |_, _| {}).unwrap();
        let f = Figures::of(&report);
        let note = step_limit_note(&f, 60).expect("most tasks open after 60 steps");
        assert!(
            note.contains("env.max_steps = 60") && note.contains("900"),
            "{note}"
        );
        assert_eq!(step_limit_note(&f, 900), None, "the protocol's own limit");
    }

    #[test]
    fn csv_rows_have_every_column_and_figures_add_up() {
        let cfg = EnvConfig {
            num_envs: 6,
            physics_shards: 2,
            ..EnvConfig::default()
        };
        let report = validation::run(&cfg, &Protocol::paper(vec![0.2, 0.8]), None, |_, _| {})
            .expect("valid config");
        let text = csv(&report);
        let columns = csv_header().trim_end().split(',').count();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3);
        for l in &lines {
            assert_eq!(l.split(',').count(), columns, "{l}");
        }
        assert!(lines[1].starts_with("0.20,6,"));
        let f = Figures::of(&report);
        assert_eq!((f.landing.tasks, f.inspection.tasks), (12, 14));
        assert_eq!(f.capture_request_ratio, None, "unassisted");
        let mean = (report.per_beta[0].landing_rate() + report.per_beta[1].landing_rate()) / 2.0;
        assert_eq!(f.landing.success, mean);
        assert_eq!(f.landing.success, report.landing_success);
    }

    #[test]
    fn bands_partition_the_betas_and_flights_pair_task_by_task() {
        let cfg = EnvConfig {
            num_envs: 6,
            physics_shards: 2,
            ..EnvConfig::default()
        };
        let protocol = Protocol::paper(vec![0.0, 0.3, 0.5, 0.9, 1.0]);
        let alone = validation::run(&cfg, &protocol, None, |_, _| {}).unwrap();
        let zero = validation::run(
            &cfg,
            &protocol,
            Some(&mut envsim::reference::Zero),
            |_, _| {},
        )
        .unwrap();
        let bands = bands(&zero, &alone, DEFAULT_BAND_EDGES);
        let names: Vec<&str> = bands.iter().map(|b| b.band.as_str()).collect();
        assert_eq!(names, BAND_NAMES);
        assert_eq!(bands.iter().map(|b| b.betas).collect::<Vec<_>>(), [2, 1, 2]);
        let tasks: u32 = bands.iter().map(|b| b.unassisted.landing.tasks).sum();
        assert_eq!(tasks, Figures::of(&alone).landing.tasks);
        let successes: u32 = bands.iter().map(|b| b.unassisted.landing.successes).sum();
        assert_eq!(successes, Figures::of(&alone).landing.successes);
        assert_eq!(band_of(1.0 / 3.0, DEFAULT_BAND_EDGES), 1);
        assert_eq!(band_of(2.0 / 3.0, DEFAULT_BAND_EDGES), 2);

        let same = paired(&alone.tasks, &alone.tasks).unwrap();
        assert_eq!(same.landing.first_only + same.landing.second_only, 0);
        assert_eq!(same.landing.mcnemar_p, 1.0);
        assert_eq!(same.landing.tasks, 5 * 6);
        let p = paired(&alone.tasks, &zero.tasks).unwrap();
        let f = Figures::of(&alone);
        assert_eq!(
            p.landing.first_only, f.landing.successes,
            "zero never lands"
        );
        assert_eq!(p.inspection.second_only, 0);
        assert!((p.landing.difference - f.landing.success).abs() < 1e-6);
        assert!(paired(&alone.tasks, &alone.tasks[1..]).is_err());
        // The summary's failures and lights add up over the betas.
        let z = Figures::of(&zero);
        assert_eq!(
            z.inspection.failures.total(),
            z.inspection.tasks - z.inspection.successes
        );
        assert!(z.landing.lights.counts.steps > 0);
        assert_eq!(z.landing.lights.green_share, Some(0.0));
    }

    #[test]
    fn paper_figures_name_the_three_variants() {
        assert_eq!(
            paper_figures("shared-td3").unwrap().paper_landing_success,
            0.976
        );
        assert!(paper_figures("no-temporal-decoder").is_some());
        assert!(paper_figures("standard-td3").is_some());
        assert!(paper_figures("other").is_none());
    }
}
