//! The paper's simulated validation protocol as the trainer reports it: the beta sweep, the
//! per-beta CSV and the paper's own figures for the unassisted pilot (the paper's Model
//! Training Results). The protocol itself is envsim's `validation` module.

use envsim::validation::ValidationReport;
use std::fmt::Write as _;

/// The paper's unassisted baseline, for comparison in the output.
pub const PAPER_LANDING_SUCCESS: f32 = 0.488;
pub const PAPER_INSPECTION_SUCCESS: f32 = 0.226;

/// The validation sweep's betas from 0 to 1 in steps of `step` (`--beta-step`; the paper's
/// 0.01 gives 101 values).
pub fn betas(step: f32) -> Result<Vec<f32>, String> {
    if !(step > 0.0 && step <= 1.0) {
        return Err(format!("--beta-step must be in (0, 1], got {step}"));
    }
    let n = (1.0 / step).round() as usize;
    Ok((0..=n).map(|i| (i as f32 * step).min(1.0)).collect())
}

/// One row per beta.
pub fn csv(report: &ValidationReport) -> String {
    let mut s = String::from(
        "beta,landings,landing_successes,landing_rate,inspections,inspection_successes,inspection_rate,position_error_m,yaw_error_deg,time_per_initial_distance_s_per_m,distance_per_initial_distance,capture_request_ratio,request_to_capture_steps,timeouts\n",
    );
    for b in &report.per_beta {
        let _ = writeln!(
            s,
            "{:.2},{},{},{:.4},{},{},{:.4},{:.4},{:.3},{:.4},{:.4},{},{},{}",
            b.beta,
            b.landings,
            b.landing_successes,
            b.landing_rate(),
            b.inspections,
            b.inspection_successes,
            b.inspection_rate(),
            b.position_error_m,
            b.yaw_error_deg,
            b.time_per_initial_distance_s_per_m,
            b.distance_per_initial_distance,
            opt(b.capture_request_ratio),
            opt(b.request_to_capture_steps),
            b.timeouts
        );
    }
    s
}

fn opt(x: f32) -> String {
    if x.is_finite() {
        format!("{x:.4}")
    } else {
        String::new()
    }
}
