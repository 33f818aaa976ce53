//! The paper's simulated validation protocol as the trainer reports it: the beta sweep, the
//! figures of one flight of the protocol averaged over betas, the per-beta CSV, and the
//! paper's own figures (the paper, "Policy Module Ablation: Simulated Validation Results").
//! The protocol itself, and the definition of every figure, is envsim's `validation` module.

use envsim::validation::{BetaResult, TaskFigures, ValidationReport};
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
pub fn betas(step: f32) -> Result<Vec<f32>, String> {
    if !(step > 0.0 && step <= 1.0) {
        return Err(format!("--beta-step must be in (0, 1], got {step}"));
    }
    let n = (1.0 / step).round() as usize;
    Ok((0..=n).map(|i| (i as f32 * step).min(1.0)).collect())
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

/// The per-beta CSV's header.
const CSV_HEADER: &str = "beta,\
landings,landing_successes,landing_rate,landing_attempts,landing_unfinished,\
landing_position_error_m,landing_yaw_error_deg,landing_time_per_initial_distance_s_per_m,landing_distance_per_initial_distance,\
inspections,inspection_successes,inspection_rate,inspection_attempts,inspection_gave_up,inspection_unfinished,\
inspection_position_error_m,inspection_yaw_error_deg,inspection_time_per_initial_distance_s_per_m,inspection_distance_per_initial_distance,\
pilot_requests,assistant_captures,capture_request_ratio,request_to_capture_steps\n";

/// One row per beta; undefined figures are empty fields.
pub fn csv(report: &ValidationReport) -> String {
    let mut s = String::from(CSV_HEADER);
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
        let _ = writeln!(
            s,
            ",{},{},{},{}",
            b.pilot_requests,
            b.assistant_captures,
            opt(b.capture_request_ratio),
            opt(b.request_to_capture_steps)
        );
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
            "  {name}: {:.1} % ({} of {} tasks; {} attempts, {} given up, {} unfinished); position error {} m, yaw error {} deg, time/initial distance {} s/m, distance/initial distance {}",
            100.0 * k.success,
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
        let columns = CSV_HEADER.trim_end().split(',').count();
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
