//! `trainer baseline`: the paper's simulated validation protocol (SPEC section 8) for the
//! unassisted simulated pilot: 6 missions x 101 betas, alpha = Psi = Phi = 0.5.

use crate::error::bad_input;
use envsim::validation::{self, BetaResult, ValidationReport};
use serde::Serialize;
use std::fmt::Write as _;
use std::time::Instant;

/// The paper's unassisted baseline, for comparison in the output.
pub const PAPER_LANDING_SUCCESS: f32 = 0.488;
pub const PAPER_INSPECTION_SUCCESS: f32 = 0.226;

#[derive(Debug, clap::Args)]
pub struct BaselineArgs {
    #[command(flatten)]
    pub config: crate::cli::ConfigArgs,
    /// Print one JSON object as the last stdout line.
    #[arg(long)]
    pub json: bool,
    /// Write one CSV row per beta to this file.
    #[arg(long, value_name = "FILE.csv")]
    pub out: Option<std::path::PathBuf>,
    /// Beta step of the sweep from 0 to 1 (the paper's 0.01 gives 101 values).
    #[arg(long, default_value_t = 0.01)]
    pub beta_step: f32,
}

#[derive(Serialize)]
struct Summary {
    landing_success: f32,
    inspection_success: f32,
    paper_landing_success: f32,
    paper_inspection_success: f32,
    betas: usize,
    episodes: u32,
    env_steps: u64,
    seconds: f64,
    position_error_m: f32,
    yaw_error_deg: f32,
    time_per_initial_distance_s_per_m: f32,
    distance_per_initial_distance: f32,
}

pub fn run(args: &BaselineArgs) -> anyhow::Result<()> {
    let env = crate::config::load_env(args.config.config.as_deref(), &args.config.overrides)?;
    let betas = betas(args.beta_step)?;
    let total = betas.len() * envsim::EpisodeSpec::validation_count();
    tracing::info!(
        "validation protocol: {} missions x {} betas on {} envs",
        envsim::EpisodeSpec::validation_count(),
        betas.len(),
        env.num_envs
    );
    let start = Instant::now();
    let mut progress = crate::progress::Progress::new("baseline episodes", total as u64);
    let report = validation::run(&env, &betas, None, |done, _| progress.set(done as u64))
        .map_err(|e| bad_input(format!("field `env.{}`: {}", e.field, e.reason)))?;
    progress.finish();
    let seconds = start.elapsed().as_secs_f64();
    if let Some(path) = &args.out {
        crate::fsio::write_atomic(path, csv(&report).as_bytes())
            .map_err(|e| bad_input(format!("--out {}: {e:#}", path.display())))?;
        tracing::info!("wrote {}", path.display());
    }
    let mean = |f: fn(&BetaResult) -> f32| {
        let v: Vec<f32> = report
            .per_beta
            .iter()
            .map(f)
            .filter(|x| x.is_finite())
            .collect();
        v.iter().sum::<f32>() / v.len().max(1) as f32
    };
    let summary = Summary {
        landing_success: report.landing_success,
        inspection_success: report.inspection_success,
        paper_landing_success: PAPER_LANDING_SUCCESS,
        paper_inspection_success: PAPER_INSPECTION_SUCCESS,
        betas: betas.len(),
        episodes: report.episodes,
        env_steps: report.env_steps,
        seconds,
        position_error_m: mean(|b| b.position_error_m),
        yaw_error_deg: mean(|b| b.yaw_error_deg),
        time_per_initial_distance_s_per_m: mean(|b| b.time_per_initial_distance_s_per_m),
        distance_per_initial_distance: mean(|b| b.distance_per_initial_distance),
    };
    eprintln!(
        "unassisted baseline over {} betas: landing {:.1} % (paper 48.8 %), inspection {:.1} % (paper 22.6 %); {} episodes, {} env steps in {:.1} s",
        summary.betas,
        100.0 * summary.landing_success,
        100.0 * summary.inspection_success,
        summary.episodes,
        summary.env_steps,
        seconds
    );
    eprintln!(
        "position error {:.2} m, yaw error {:.1} deg, time/initial distance {:.2} s/m, distance/initial distance {:.2}",
        summary.position_error_m,
        summary.yaw_error_deg,
        summary.time_per_initial_distance_s_per_m,
        summary.distance_per_initial_distance
    );
    if args.json {
        crate::output::print_json_line(&summary)?;
    }
    Ok(())
}

/// The validation sweep's betas from 0 to 1 in steps of `step` (`--beta-step`; the paper's
/// 0.01 gives 101 values).
pub fn betas(step: f32) -> anyhow::Result<Vec<f32>> {
    if !(step > 0.0 && step <= 1.0) {
        return Err(bad_input(format!(
            "--beta-step must be in (0, 1], got {step}"
        )));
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
