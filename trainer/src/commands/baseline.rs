//! `trainer baseline`: the paper's simulated validation protocol (the paper, "Policy Module
//! Ablation: Simulated Validation") for the unassisted simulated pilot: 6 missions x 101
//! betas, alpha = Psi = Phi = 0.5. The figures are defined in `envsim::validation`. With
//! `--guide`, the same protocol is flown a second time with the privileged scripted guide
//! (`envsim::guide`) as the assistant: an upper reference for what an assistant can add.

use crate::error::bad_input;
use crate::evaluation::{Flier, Reference, evaluate_with_progress};
use crate::protocol::{self, Figures};
use envsim::validation::Protocol;
use serde::Serialize;
use std::time::Instant;

#[derive(Serialize)]
struct Summary {
    landing_success: f32,
    inspection_success: f32,
    paper_landing_success: f32,
    paper_inspection_success: f32,
    betas: usize,
    seconds: f64,
    #[serde(flatten)]
    figures: Figures,
    #[serde(skip_serializing_if = "Option::is_none")]
    guide_landing_success: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    guide_inspection_success: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    guide: Option<Figures>,
}

/// `trainer baseline`: the protocol for `env`, one CSV row per beta to `out`.
pub fn run(
    env: &envsim::EnvConfig,
    beta_step: f32,
    out: Option<&std::path::Path>,
    guide: Option<envsim::guide::GuideSettings>,
    json: bool,
) -> anyhow::Result<()> {
    let protocol = Protocol::paper(protocol::betas(beta_step).map_err(bad_input)?);
    tracing::info!(
        "validation protocol: {} missions x {} betas on {} envs",
        envsim::EpisodeSpec::validation_count(),
        protocol.betas.len(),
        env.num_envs
    );
    let start = Instant::now();
    let flier = Flier::Reference(guide.map_or(Reference::None, Reference::Guide));
    let e = evaluate_with_progress("baseline episodes", env, &protocol, flier)?;
    let report = e.unassisted;
    let guided = guide.is_some().then(|| Figures::of(&e.assisted));
    let seconds = start.elapsed().as_secs_f64();
    if let Some(path) = out {
        crate::fsio::write_atomic(path, protocol::csv(&report).as_bytes())
            .map_err(|e| bad_input(format!("--out {}: {e:#}", path.display())))?;
        tracing::info!("wrote {}", path.display());
    }
    let figures = Figures::of(&report);
    eprintln!(
        "unassisted baseline over {} betas: landing {:.1} % (paper 48.8 %), inspection {:.1} % (paper 22.6 %); {} episodes, {} env steps in {:.1} s",
        protocol.betas.len(),
        100.0 * figures.landing.success,
        100.0 * figures.inspection.success,
        figures.episodes,
        figures.env_steps,
        seconds
    );
    eprint!("{}", protocol::describe(&figures));
    if let Some(g) = &guided {
        eprintln!(
            "with the privileged guide: landing {:.1} %, inspection {:.1} %",
            100.0 * g.landing.success,
            100.0 * g.inspection.success
        );
        eprint!("{}", protocol::describe(g));
    }
    if json {
        crate::output::print_json_line(&Summary {
            landing_success: figures.landing.success,
            inspection_success: figures.inspection.success,
            paper_landing_success: protocol::PAPER_LANDING_SUCCESS,
            paper_inspection_success: protocol::PAPER_INSPECTION_SUCCESS,
            betas: protocol.betas.len(),
            seconds,
            figures,
            guide_landing_success: guided.as_ref().map(|g| g.landing.success),
            guide_inspection_success: guided.as_ref().map(|g| g.inspection.success),
            guide: guided,
        })?;
    }
    Ok(())
}
