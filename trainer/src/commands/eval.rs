//! `trainer eval [TARGET]`: the paper's simulated validation protocol (six fixed missions, each
//! flown for every beta in 0.00..=1.00 with alpha = Psi = Phi = 0.5) flown twice on the same env
//! config and seeds: once with an assistant beside the simulated pilot, once by the pilot
//! alone. The assistant is a trained policy (TARGET a run directory: a checkpoint's actor; or
//! an exported assistant, verified against its manifest) acting deterministically on the
//! training perception, or a reference (`--assistant none|mirror|zero|guide`). The pilots:
//! their feedback type (`--feedback`), whether they see the lights (`--lights`), how many fly
//! each mission and beta (`--pilot-seeds`). `--against` flies a second assistant on the same
//! pilots and pairs the two task by task. The figures are defined in `envsim::validation`.
//!
//! Outputs, in `--out` (default `RUN_DIR/eval/<step>-<assistant>/` for a run directory,
//! `ASSISTANT_DIR/eval/<assistant>/` for an exported assistant; required without a target):
//! `assisted.csv` and `unassisted.csv` (one row per beta, the
//! format of `trainer baseline --out`), `bands.csv`, `failures.csv`, `eval.mcap` (topics
//! `eval/beta`, `eval/band` and `eval/summary`), `success.png`, `lights.png`, `failures.png`
//! and `summary.json` (the `--json` line); with `--record`, `recordings/` (see
//! [`crate::viz::record`]).

use crate::assistant::{AssistantDir, AssistantMeta, EvalTarget, TrainedWith, checkpoint_policy};
use crate::error::bad_input;
use crate::evaluation::{
    Against, EvalSummary, Flier, Pilots, Reference, fly_with, policy_label, record_with_progress,
    seed_threads, write_outputs,
};
use crate::protocol;
use crate::train::config::{EvalConfig, TrainConfig};
use crate::train::run_dir::RunDir;
use crate::viz::record::{Eyes, RECORDINGS_DIR, Recorder, Selection};
use envsim::EnvConfig;
use envsim::pilot::ValidationFeedback;
use envsim::validation::Protocol;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Who flies beside the pilot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AssistantChoice {
    /// The trained policy of the target (a run directory's checkpoint or an exported assistant).
    Policy,
    Reference(Reference),
}

/// What to evaluate (`trainer eval`'s options, resolved).
pub struct EvalRequest {
    /// What flies: the resolved target (its env, config and policy) or a reference's env.
    pub resolved: EvalTarget,
    /// The target's path as given (for the summary).
    pub target: Option<PathBuf>,
    pub assistant: AssistantChoice,
    pub beta_step: f32,
    pub out: Option<PathBuf>,
    /// The validation pilots' feedback type (default: the config's).
    pub feedback: Option<ValidationFeedback>,
    /// The pilots never see the lights.
    pub lights_hidden: bool,
    pub pilot_seeds: u32,
    /// The pilots of the evaluation during training (`eval.seeds`) instead of the protocol's.
    pub selection: bool,
    /// A second assistant flown on the same pilots: a resolved directory (with its path) or a
    /// reference.
    pub against: Option<AgainstTarget>,
    /// Episodes recorded for Foxglove (`--record`).
    pub record: Option<Selection>,
    pub json: bool,
}

/// `--against`: a run directory's or an exported assistant's policy, or a reference.
pub enum AgainstTarget {
    Dir(PathBuf, Box<EvalTarget>),
    Reference(Reference),
}

/// The guide's settings where the choice is the guide.
fn guide_settings(c: AssistantChoice) -> Option<envsim::guide::GuideSettings> {
    match c {
        AssistantChoice::Policy => None,
        AssistantChoice::Reference(r) => r.guide_settings(),
    }
}

/// The name of an assistant choice in summaries and default directories.
pub fn choice_name(c: AssistantChoice) -> &'static str {
    match c {
        AssistantChoice::Policy => "policy",
        AssistantChoice::Reference(r) => r.name(),
    }
}

/// `trainer eval`.
pub fn run(req: &EvalRequest) -> anyhow::Result<()> {
    let resolved = &req.resolved;
    let protocol = Protocol::paper(protocol::betas(req.beta_step).map_err(bad_input)?)
        .with_pilot_seeds(req.pilot_seeds);
    let protocol = if req.selection {
        selection_protocol(protocol, resolved)?
    } else {
        protocol
    };
    let name = choice_name(req.assistant);
    let out = match (&req.out, &resolved.default_out) {
        (Some(out), _) => out.clone(),
        (None, Some(out)) => with_guide_suffix(
            &with_pilots_suffix(
                out,
                req.feedback,
                req.lights_hidden,
                req.pilot_seeds,
                req.selection,
            ),
            req.assistant,
        ),
        (None, None) => {
            return Err(bad_input(
                "eval: --out DIR is needed without a target (the outputs of a run's or an \
                 exported assistant's evaluation go into it)",
            ));
        }
    };
    std::fs::create_dir_all(&out).map_err(|e| bad_input(format!("{}: {e}", out.display())))?;
    let mut env = resolved.env.clone();
    if let Some(f) = req.feedback {
        env.pilot.validation_feedback = f;
    }
    if req.lights_hidden {
        env.pilot.sees_lights = false;
    }
    let threads = seed_threads(&protocol);
    let mut policy = resolved.assistants(&env, threads)?;
    let (flier, label) = match (policy.as_mut(), &resolved.trained, req.assistant) {
        (Some(p), Some(t), _) => (Flier::Policy(p), policy_label(&t.origin)),
        (None, None, AssistantChoice::Reference(r)) => (
            Flier::Reference(r),
            format!("reference assistant `{}`", r.name()),
        ),
        _ => unreachable!("resolve gives a trained policy exactly for --assistant policy"),
    };
    let band_edges = resolved
        .cfg
        .as_ref()
        .map_or(protocol::DEFAULT_BAND_EDGES, |(c, _)| c.eval.band_edges);
    let pilots = Pilots::of(&env, &protocol, band_edges);
    tracing::info!(
        "{} protocol, {label} and the pilot alone: {} missions x {} betas x {} pilots on {} envs ({} pilots, lights {})",
        if req.selection {
            "the selection pilots' (seeds from eval.seeds)"
        } else {
            "validation"
        },
        envsim::EpisodeSpec::validation_count(),
        protocol.betas.len(),
        protocol.pilot_seeds,
        env.num_envs,
        pilots.feedback,
        pilots.lights
    );
    let recorder = match req.record {
        Some(selection) => Some(recorder(resolved, &env, selection, &protocol, &out)?),
        None => None,
    };
    let never = std::sync::atomic::AtomicBool::new(false);
    let evaluation = record_with_progress(
        "eval episodes",
        &env,
        &protocol,
        flier,
        recorder.as_ref(),
        &never,
    )?;
    let recordings = recorder.map(|r| r.finish()).transpose()?;
    let target = req.target.as_ref().map(|p| p.display().to_string());
    let origin = resolved.trained.as_ref().map(|t| &t.origin);
    let mut summary = EvalSummary::new(name, target, origin, &protocol, pilots, &evaluation, &out);
    summary.guide = guide_settings(req.assistant);
    summary.recordings = recordings.map_or_else(Vec::new, |r| r.files);
    if let Some(against) = &req.against {
        summary.against = Some(fly_against(against, &env, &protocol, &evaluation)?);
    }
    write_outputs(&out, &evaluation, &summary, &label)?;
    report(&summary, &label);
    if let Some(note) = protocol::step_limit_note(&summary.unassisted, env.max_steps) {
        tracing::warn!("the pilot alone: {note}");
    }
    if req.json {
        crate::output::print_json_line(&summary)?;
    }
    Ok(())
}

/// `--selection`: the protocol's missions and betas flown by the pilots of the evaluation
/// during training (the target's `eval.seeds`; the default config's for a reference), refused
/// where any of them would be one of the validation protocol's pilots.
fn selection_protocol(protocol: Protocol, resolved: &EvalTarget) -> anyhow::Result<Protocol> {
    let seeds = resolved
        .cfg
        .as_ref()
        .map_or_else(|| EvalConfig::default().seeds, |(c, _)| c.eval.seeds);
    let validation = protocol.clone();
    let selection = protocol.with_seeds(seeds);
    if selection.shares_pilots_with(&validation) {
        return Err(bad_input(format!(
            "--selection: the pilots seeded from eval.seeds = {seeds} include validation pilots \
             with --pilot-seeds {}; fly fewer pilots",
            selection.pilot_seeds
        )));
    }
    Ok(selection)
}

/// A default output directory named for the pilots flown when they are not the protocol's
/// (`-<feedback>` with --feedback, `-lights-hidden`, `-seeds-<K>`, `-selection`), so that
/// evaluations of one target with other pilots sit side by side instead of replacing each
/// other.
fn with_pilots_suffix(
    out: &Path,
    feedback: Option<ValidationFeedback>,
    lights_hidden: bool,
    pilot_seeds: u32,
    selection: bool,
) -> PathBuf {
    let mut name = String::new();
    if let Some(f) = feedback {
        name.push('-');
        name.push_str(f.name());
    }
    if lights_hidden {
        name.push_str("-lights-hidden");
    }
    if pilot_seeds != 1 {
        name.push_str(&format!("-seeds-{pilot_seeds}"));
    }
    if selection {
        name.push_str("-selection");
    }
    with_name_suffix(out, &name)
}

/// `out` with `suffix` appended to its last component.
fn with_name_suffix(out: &Path, suffix: &str) -> PathBuf {
    let mut name = out
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    name.push_str(suffix);
    out.with_file_name(name)
}

/// A default output directory named for the guide's settings where they are not the default
/// (`-reach-<M>`, `-in-view`, `-deadline-<K>`, `-red`, `-red-reach-<M>`), so that evaluations
/// of differently set up guides do not replace each other.
fn with_guide_suffix(out: &Path, assistant: AssistantChoice) -> PathBuf {
    let Some(g) = guide_settings(assistant) else {
        return out.to_path_buf();
    };
    let mut name = String::new();
    if let Some(r) = g.reach_m {
        name.push_str(&format!("-reach-{r}"));
    }
    if g.capture == envsim::guide::GuideCapture::InView {
        name.push_str("-in-view");
    }
    if let Some(k) = g.deadline_steps {
        name.push_str(&format!("-deadline-{k}"));
    }
    if g.red {
        name.push_str("-red");
    }
    if let Some(r) = g.red_reach_m {
        name.push_str(&format!("-red-reach-{r}"));
    }
    with_name_suffix(out, &name)
}

/// The recorder of `selection` into `out/recordings/`, seeing with the target's renderer and,
/// for a trained policy, its encoder.
fn recorder(
    resolved: &EvalTarget,
    env: &EnvConfig,
    selection: Selection,
    protocol: &Protocol,
    out: &Path,
) -> anyhow::Result<Recorder> {
    let renderer = resolved
        .cfg
        .as_ref()
        .map_or_else(Default::default, |(c, _)| c.renderer.clone());
    let origin = resolved
        .cfg
        .as_ref()
        .map(|(_, f)| f.display().to_string())
        .unwrap_or_default();
    let encoder = resolved
        .trained
        .as_ref()
        .map(|t| (t.encoder.as_path(), origin.as_str()));
    let eyes = Eyes::open(env, &renderer, encoder)?;
    tracing::info!(
        "recording {} episodes of each flight into {}",
        selection.count(protocol),
        out.join(RECORDINGS_DIR).display()
    );
    Recorder::new(env, selection, &out.join(RECORDINGS_DIR), eyes)
}

/// Flies the `--against` assistant on the same env, pilots and seeds and pairs it with the
/// evaluated one.
fn fly_against(
    against: &AgainstTarget,
    env: &EnvConfig,
    protocol: &Protocol,
    first: &crate::evaluation::Evaluation,
) -> anyhow::Result<Against> {
    let (name, target, mut policy) = match against {
        AgainstTarget::Reference(r) => (r.name(), None, None),
        AgainstTarget::Dir(dir, r) => (
            "policy",
            Some(dir.display().to_string()),
            r.assistants(env, seed_threads(protocol))?,
        ),
    };
    let flier = match (policy.as_mut(), against) {
        (Some(p), _) => Flier::Policy(p),
        (None, AgainstTarget::Reference(r)) => Flier::Reference(*r),
        (None, AgainstTarget::Dir(..)) => unreachable!("a directory resolves to a policy"),
    };
    let total = protocol.episodes() as u64;
    let progress = crate::progress::Shared::new("against episodes", total);
    let flight = fly_with(env, protocol, flier, &|d| progress.set(d as u64))?;
    progress.finish();
    let mut against_figures = Against::new(name, target, &first.assisted, &flight)?;
    if let AgainstTarget::Reference(r) = against {
        against_figures.guide = r.guide_settings();
    }
    Ok(against_figures)
}

/// The figures on stderr.
fn report(summary: &EvalSummary, label: &str) {
    let ci = |c: [f32; 2]| format!("[{:.1}, {:.1}]", 100.0 * c[0], 100.0 * c[1]);
    eprintln!(
        "assisted ({label}): landing {:.1} % {}, inspection {:.1} % {}; the pilot alone: landing {:.1} % {}, inspection {:.1} % {} (paper: 48.8 % and 22.6 %); 95 % Wilson intervals; {} episodes in {:.1} s; in {}",
        100.0 * summary.landing_success,
        ci(summary.landing_success_ci),
        100.0 * summary.inspection_success,
        ci(summary.inspection_success_ci),
        100.0 * summary.unassisted_landing_success,
        ci(summary.unassisted_landing_success_ci),
        100.0 * summary.unassisted_inspection_success,
        ci(summary.unassisted_inspection_success_ci),
        summary.episodes,
        summary.seconds,
        summary.out
    );
    eprint!(
        "assisted:\n{}unassisted:\n{}",
        protocol::describe(&summary.assisted),
        protocol::describe(&summary.unassisted)
    );
    for b in &summary.bands {
        eprintln!(
            "  {} pilots (beta {:.2}..{:.2}): landing {:.1} % vs {:.1} % alone, inspection {:.1} % vs {:.1} % alone",
            b.band,
            b.beta_low,
            b.beta_high,
            100.0 * b.assisted.landing.success,
            100.0 * b.unassisted.landing.success,
            100.0 * b.assisted.inspection.success,
            100.0 * b.unassisted.inspection.success
        );
    }
    if let Some(p) = &summary.vs_unassisted {
        eprintln!(
            "  against the pilot alone, task by task: landing {:+.1} points (McNemar p = {:.3}), inspection {:+.1} points (p = {:.3})",
            100.0 * p.landing.difference,
            p.landing.mcnemar_p,
            100.0 * p.inspection.difference,
            p.inspection.mcnemar_p
        );
    }
    if let Some(a) = &summary.against {
        eprintln!(
            "against {} ({}): landing {:.1} % {}, inspection {:.1} % {}; paired difference landing {:+.1} points (McNemar p = {:.3}), inspection {:+.1} points (p = {:.3}); {:.1} s",
            a.assistant,
            a.target.as_deref().unwrap_or("reference"),
            100.0 * a.landing_success,
            ci(a.landing_success_ci),
            100.0 * a.inspection_success,
            ci(a.inspection_success_ci),
            100.0 * a.paired.landing.difference,
            a.paired.landing.mcnemar_p,
            100.0 * a.paired.inspection.difference,
            a.paired.inspection.mcnemar_p,
            a.seconds
        );
    }
}

/// `trainer export RUN_DIR --out DIR [--force]`: the acting policy of a checkpoint (default the
/// newest valid one) with the run's frozen encoder and resolved config, as an exported
/// assistant sealed by its manifest.
pub fn export(
    run_dir: &Path,
    checkpoint: Option<u64>,
    out: &Path,
    force: bool,
    json: bool,
) -> anyhow::Result<()> {
    let run = RunDir::existing(run_dir)?;
    let cfg: TrainConfig = TrainConfig::load(Some(&run.config()), &[])?;
    let (policy, origin) = checkpoint_policy(&run, &cfg, checkpoint)?;
    let (iteration, step) = (origin.iteration, origin.checkpoint);
    let plain = crate::rl::device::plain_device(Default::default()).map_err(bad_input)?;
    let encoder = crate::perception::FrozenEncoder::load(&run.encoder(), &plain)
        .map_err(|e| bad_input(format!("{}: {e:#}", run.encoder().display())))?;
    let meta = AssistantMeta {
        variant: cfg.learner.variant.name().to_string(),
        iteration,
        checkpoint: step,
        trained_with: run.read_invocation().map(|i| TrainedWith {
            config_file: i
                .config_file
                .map(|p| crate::train::run_dir::checkout_relative(&p)),
            overrides: i.overrides,
            resume_overrides: i.resume_overrides,
            threads: (i.threads != 0).then_some(i.threads),
            resume_threads: i.resume_threads,
            commit: i.commit,
        }),
    };
    AssistantDir::new(out).write(&cfg, &policy, &encoder, &meta, force)?;
    let bytes: u64 = walk_size(out);
    eprintln!(
        "exported the {} assistant of {} (checkpoint {step}, {iteration} iterations) to {} ({:.1} MB)",
        meta.variant,
        run_dir.display(),
        out.display(),
        bytes as f64 / 1e6
    );
    if json {
        #[derive(Serialize)]
        struct Exported<'a> {
            out: String,
            bytes: u64,
            #[serde(flatten)]
            meta: &'a AssistantMeta,
        }
        crate::output::print_json_line(&Exported {
            out: out.display().to_string(),
            bytes,
            meta: &meta,
        })?;
    }
    Ok(())
}

/// Bytes of the files under `dir`.
fn walk_size(dir: &Path) -> u64 {
    std::fs::read_dir(dir).map_or(0, |entries| {
        entries
            .filter_map(Result::ok)
            .map(|e| match e.metadata() {
                Ok(m) if m.is_dir() => walk_size(&e.path()),
                Ok(m) => m.len(),
                Err(_) => 0,
            })
            .sum()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_directories_are_named_for_pilots_other_than_the_protocols() {
        let out = Path::new("runs/r/eval/240000-policy");
        let name = |f, hidden, seeds| {
            with_pilots_suffix(out, f, hidden, seeds, false)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        };
        assert_eq!(name(None, false, 1), "240000-policy");
        assert_eq!(
            name(Some(ValidationFeedback::NeedsGreen), false, 1),
            "240000-policy-needs-green"
        );
        assert_eq!(name(None, true, 1), "240000-policy-lights-hidden");
        assert_eq!(
            name(Some(ValidationFeedback::Mixed), true, 5),
            "240000-policy-mixed-lights-hidden-seeds-5"
        );
        assert_eq!(
            with_pilots_suffix(out, None, true, 1, false).parent(),
            out.parent()
        );
        let selection = with_pilots_suffix(out, None, false, 3, true);
        assert!(selection.ends_with("240000-policy-seeds-3-selection"));
    }

    #[test]
    fn default_directories_are_named_for_a_guide_set_up_otherwise() {
        use envsim::guide::GuideSettings;
        let out = Path::new("runs/r/eval/guide");
        let guide = |g| AssistantChoice::Reference(Reference::Guide(g));
        assert_eq!(with_guide_suffix(out, guide(GuideSettings::DEFAULT)), out);
        assert_eq!(with_guide_suffix(out, AssistantChoice::Policy), out);
        let red = GuideSettings {
            reach_m: Some(0.8),
            red: true,
            red_reach_m: Some(100.0),
            ..GuideSettings::DEFAULT
        };
        assert_eq!(
            with_guide_suffix(out, guide(red)),
            Path::new("runs/r/eval/guide-reach-0.8-red-red-reach-100")
        );
    }

    #[test]
    fn feedback_names_are_the_configs() {
        for f in [
            ValidationFeedback::Ignores,
            ValidationFeedback::NeedsGreen,
            ValidationFeedback::MayReact,
            ValidationFeedback::Mixed,
        ] {
            assert_eq!(serde_json::to_value(f).unwrap(), f.name());
        }
    }
}
