//! `trainer baseline`: the paper's simulated validation protocol (SPEC section 8) for the
//! unassisted simulated pilot: 6 missions x 101 betas, alpha = Psi = Phi = 0.5.

use crate::error::bad_input;
use envsim::validation::{self, BetaResult};
use serde::Serialize;
use std::time::Instant;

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

/// `trainer baseline`: the protocol for `env`, one CSV row per beta to `out`.
pub fn run(
    env: &envsim::EnvConfig,
    beta_step: f32,
    out: Option<&std::path::Path>,
    json: bool,
) -> anyhow::Result<()> {
    let betas = crate::protocol::betas(beta_step).map_err(bad_input)?;
    let total = betas.len() * envsim::EpisodeSpec::validation_count();
    tracing::info!(
        "validation protocol: {} missions x {} betas on {} envs",
        envsim::EpisodeSpec::validation_count(),
        betas.len(),
        env.num_envs
    );
    let start = Instant::now();
    let mut progress = crate::progress::Progress::new("baseline episodes", total as u64);
    let report = validation::run(env, &betas, None, |done, _| progress.set(done as u64))
        .map_err(|e| bad_input(format!("field `env.{}`: {}", e.field, e.reason)))?;
    progress.finish();
    let seconds = start.elapsed().as_secs_f64();
    if let Some(path) = out {
        crate::fsio::write_atomic(path, crate::protocol::csv(&report).as_bytes())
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
        paper_landing_success: crate::protocol::PAPER_LANDING_SUCCESS,
        paper_inspection_success: crate::protocol::PAPER_INSPECTION_SUCCESS,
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
    if json {
        crate::output::print_json_line(&summary)?;
    }
    Ok(())
}
