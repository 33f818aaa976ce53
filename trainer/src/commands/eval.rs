//! `trainer eval [TARGET]`: the paper's simulated validation protocol (six fixed missions, each
//! flown for every beta in 0.00..=1.00 with alpha = Psi = Phi = 0.5) flown twice on the same env
//! config and seeds: once with an assistant beside the simulated pilot, once by the pilot
//! alone. The assistant is a trained policy (TARGET a run directory: a checkpoint's actor; or
//! an exported assistant) acting deterministically on the training perception, or a reference
//! (`--assistant none|mirror|zero`). The figures are defined in `envsim::validation`.
//!
//! Outputs, in `--out` (default `RUN_DIR/eval/<step>-<assistant>/`, else
//! `runs/eval/<name>-<assistant>/`): `assisted.csv` and `unassisted.csv` (one row per beta, the
//! format of `trainer baseline --out`), `eval.mcap` (topics `eval/beta` and `eval/summary`),
//! `success.png` (success against beta, both flights, the paper's averages as reference lines)
//! and `summary.json` (the `--json` line).

use crate::error::bad_input;
use crate::evaluation::{
    AssistantDir, AssistantMeta, Evaluation, Flier, PolicyAssistant, Reference, evaluate,
};
use crate::metrics::{EVAL_BETA_TOPIC, EVAL_SUMMARY_TOPIC, EvalBetaRecord, EvalSummaryRecord};
use crate::plot::{Line, Panel, write_plot};
use crate::protocol::{self, Figures, PaperFigures};
use crate::rl::shared_td3::{Policy, SharedTd3};
use crate::train::config::TrainConfig;
use crate::train::run_dir::RunDir;
use anyhow::Context;
use envsim::EnvConfig;
use envsim::validation::{Protocol, ValidationReport};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Who flies beside the pilot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AssistantChoice {
    /// The trained policy of the target (a run directory's checkpoint or an exported assistant).
    Policy,
    Reference(Reference),
}

/// What to evaluate (`trainer eval`'s options).
#[derive(Debug, Clone)]
pub struct EvalRequest {
    /// A run directory or an exported assistant (optional for a reference assistant).
    pub target: Option<PathBuf>,
    pub assistant: AssistantChoice,
    pub checkpoint: Option<u64>,
    /// Without a target: the config whose `[env]` is flown.
    pub config: Option<PathBuf>,
    /// `env.*` overrides, for the evaluation only.
    pub overrides: Vec<String>,
    pub beta_step: f32,
    pub out: Option<PathBuf>,
    pub json: bool,
}

/// The `--json` line (and `summary.json`).
#[derive(Serialize)]
struct Summary {
    /// The assisted flight's figures, averaged over betas.
    landing_success: f32,
    inspection_success: f32,
    capture_request_ratio: Option<f32>,
    request_to_capture_steps: Option<f32>,
    /// The pilot alone on the same env config and seeds, measured in the same command.
    unassisted_landing_success: f32,
    unassisted_inspection_success: f32,
    /// The paper's unassisted pilot.
    paper_unassisted_landing_success: f32,
    paper_unassisted_inspection_success: f32,
    /// The paper's figures for the policy's variant (policies only).
    #[serde(flatten)]
    paper: Option<PaperFigures>,
    assistant: String,
    target: Option<String>,
    variant: Option<String>,
    iteration: Option<u64>,
    checkpoint: Option<u64>,
    betas: usize,
    episodes: u32,
    seconds: f64,
    assisted_seconds: f64,
    unassisted_seconds: f64,
    out: String,
    assisted: Figures,
    unassisted: Figures,
}

/// A trained policy and where it came from.
struct Trained {
    policy: Policy,
    variant: String,
    iteration: u64,
    checkpoint: u64,
    encoder: PathBuf,
}

/// What the target resolves to: the env flown, the training config behind it (targets only)
/// and the trained policy (policies only).
struct Resolved {
    cfg: Option<(TrainConfig, PathBuf)>,
    env: EnvConfig,
    trained: Option<Trained>,
    default_out: PathBuf,
}

/// A checkpoint's acting policy (the learner's current actor) and its step.
pub fn checkpoint_policy(
    run: &RunDir,
    cfg: &TrainConfig,
    step: Option<u64>,
) -> anyhow::Result<(Policy, u64, u64)> {
    let store = run.store();
    let loaded = match step {
        Some(step) => store.load(step).map_err(|e| bad_input(e.to_string()))?,
        None => {
            let (l, skipped) = store.load_newest_valid();
            for e in &skipped {
                tracing::warn!("skipping checkpoint: {e}");
            }
            l.ok_or_else(|| {
                bad_input(format!(
                    "{}: no valid checkpoint to evaluate",
                    run.checkpoints().display()
                ))
            })?
        }
    };
    let device =
        crate::rl::device::training_device(cfg.run.device, cfg.run.seed).map_err(bad_input)?;
    let mut learner = SharedTd3::new(cfg.learner_config(), &device);
    learner
        .load_state_files(|name| loaded.file(name))
        .with_context(|| format!("loading the learner of {}", loaded.dir.display()))
        .map_err(|e| bad_input(format!("{e:#}")))?;
    Ok((learner.policy(), learner.iteration(), loaded.step))
}

fn resolve(req: &EvalRequest) -> anyhow::Result<Resolved> {
    let policy = req.assistant == AssistantChoice::Policy;
    let name = match req.assistant {
        AssistantChoice::Policy => "policy",
        AssistantChoice::Reference(r) => r.name(),
    };
    let Some(target) = &req.target else {
        if policy {
            return Err(bad_input(
                "trainer eval needs a run directory or an exported assistant to fly its policy \
                 (or --assistant none|mirror|zero with --config)",
            ));
        }
        let env = crate::config::load_env(req.config.as_deref(), &req.overrides)?;
        let stem = req
            .config
            .as_deref()
            .and_then(Path::file_stem)
            .map_or("defaults".into(), |s| s.to_string_lossy().into_owned());
        return Ok(Resolved {
            cfg: None,
            env,
            trained: None,
            default_out: PathBuf::from("runs/eval").join(format!("{stem}-{name}")),
        });
    };
    if req.config.is_some() {
        return Err(bad_input(
            "--config is for evaluations without a target: a run directory or an exported \
             assistant brings its own config (change its env with --set env.*)",
        ));
    }
    if AssistantDir::is_assistant(target) {
        let dir = AssistantDir::new(target);
        let (meta, cfg) = dir.read(&req.overrides)?;
        let trained = if policy {
            Some(Trained {
                policy: dir.policy(&cfg)?,
                variant: meta.variant.clone(),
                iteration: meta.iteration,
                checkpoint: meta.checkpoint,
                encoder: dir.encoder(),
            })
        } else {
            None
        };
        let stem = target
            .file_name()
            .map_or("assistant".into(), |s| s.to_string_lossy().into_owned());
        return Ok(Resolved {
            env: cfg.env.clone(),
            cfg: Some((cfg, dir.config())),
            trained,
            default_out: PathBuf::from("runs/eval").join(format!("{stem}-{name}")),
        });
    }
    let run = RunDir::existing(target)?;
    let cfg: TrainConfig =
        crate::config::load_valid(Some(&run.config()), &req.overrides, TrainConfig::validate)?;
    let (trained, tag) = if policy {
        let (policy, iteration, step) = checkpoint_policy(&run, &cfg, req.checkpoint)?;
        let trained = Trained {
            policy,
            variant: cfg.learner.variant.name().to_string(),
            iteration,
            checkpoint: step,
            encoder: run.encoder(),
        };
        (Some(trained), step.to_string())
    } else {
        (None, "env".to_string())
    };
    Ok(Resolved {
        env: cfg.env.clone(),
        default_out: run.eval_dir(&format!("{tag}-{name}")),
        cfg: Some((cfg, run.config())),
        trained,
    })
}

/// `trainer eval`.
pub fn run(req: &EvalRequest) -> anyhow::Result<()> {
    crate::config::only_keys(
        &req.overrides,
        &["env."],
        "eval may change only env.* (the assistant is the target's)",
    )?;
    let protocol = Protocol::paper(protocol::betas(req.beta_step).map_err(bad_input)?);
    let resolved = resolve(req)?;
    let out = req.out.clone().unwrap_or(resolved.default_out.clone());
    std::fs::create_dir_all(&out).map_err(|e| bad_input(format!("{}: {e}", out.display())))?;
    let env = &resolved.env;
    let mut policy = match &resolved.trained {
        Some(t) => {
            let (cfg, cfg_file) = resolved.cfg.as_ref().expect("a policy has its config");
            let acting = crate::train::open_acting(&t.encoder, cfg_file, cfg)?;
            Some(PolicyAssistant::new(acting, t.policy.clone(), env.num_envs))
        }
        None => None,
    };
    let (flier, label) = match (policy.as_mut(), &resolved.trained, req.assistant) {
        (Some(p), Some(t), _) => (
            Flier::Policy(p),
            format!("{} after {} iterations", t.variant, t.iteration),
        ),
        (None, None, AssistantChoice::Reference(r)) => (
            Flier::Reference(r),
            format!("reference assistant `{}`", r.name()),
        ),
        _ => unreachable!("resolve gives a trained policy exactly for --assistant policy"),
    };
    tracing::info!(
        "validation protocol, {label} and the pilot alone: {} missions x {} betas on {} envs",
        envsim::EpisodeSpec::validation_count(),
        protocol.betas.len(),
        env.num_envs
    );
    let total = (crate::evaluation::flights(&flier) * protocol.episodes()) as u64;
    let mut progress = crate::progress::Progress::new("eval episodes", total);
    let evaluation = evaluate(env, &protocol, flier, |done, _| progress.set(done as u64))?;
    progress.finish();
    let summary = Summary::new(req, &resolved, &protocol, &evaluation, &out);
    write_outputs(&out, &evaluation, &summary, &label)?;
    eprintln!(
        "assisted ({label}): landing {:.1} %, inspection {:.1} %; the pilot alone: landing {:.1} %, inspection {:.1} % (paper: 48.8 % and 22.6 %); {} episodes in {:.1} s; in {}",
        100.0 * summary.landing_success,
        100.0 * summary.inspection_success,
        100.0 * summary.unassisted_landing_success,
        100.0 * summary.unassisted_inspection_success,
        summary.episodes,
        summary.seconds,
        summary.out
    );
    eprint!(
        "assisted:\n{}unassisted:\n{}",
        protocol::describe(&summary.assisted),
        protocol::describe(&summary.unassisted)
    );
    if req.json {
        crate::output::print_json_line(&summary)?;
    }
    Ok(())
}

impl Summary {
    fn new(
        req: &EvalRequest,
        resolved: &Resolved,
        protocol: &Protocol,
        e: &Evaluation,
        out: &Path,
    ) -> Self {
        let (assisted, unassisted) = (Figures::of(&e.assisted), Figures::of(&e.unassisted));
        let t = resolved.trained.as_ref();
        let (episodes, seconds) = e.flown();
        Self {
            landing_success: assisted.landing.success,
            inspection_success: assisted.inspection.success,
            capture_request_ratio: assisted.capture_request_ratio,
            request_to_capture_steps: assisted.request_to_capture_steps,
            unassisted_landing_success: unassisted.landing.success,
            unassisted_inspection_success: unassisted.inspection.success,
            paper_unassisted_landing_success: protocol::PAPER_LANDING_SUCCESS,
            paper_unassisted_inspection_success: protocol::PAPER_INSPECTION_SUCCESS,
            paper: t.and_then(|t| protocol::paper_figures(&t.variant)),
            assistant: match req.assistant {
                AssistantChoice::Policy => "policy".into(),
                AssistantChoice::Reference(r) => r.name().into(),
            },
            target: req.target.as_ref().map(|p| p.display().to_string()),
            variant: t.map(|t| t.variant.clone()),
            iteration: t.map(|t| t.iteration),
            checkpoint: t.map(|t| t.checkpoint),
            betas: protocol.betas.len(),
            episodes,
            seconds,
            assisted_seconds: e.assisted_seconds,
            unassisted_seconds: e.unassisted_seconds,
            out: out.display().to_string(),
            assisted,
            unassisted,
        }
    }
}

/// The CSVs, the MCAP file, the plot and `summary.json`.
fn write_outputs(out: &Path, e: &Evaluation, summary: &Summary, label: &str) -> anyhow::Result<()> {
    let write = |name: &str, bytes: &[u8]| {
        let path = out.join(name);
        crate::fsio::write_atomic(&path, bytes)
            .map_err(|err| bad_input(format!("{}: {err:#}", path.display())))
    };
    write("assisted.csv", protocol::csv(&e.assisted).as_bytes())?;
    write("unassisted.csv", protocol::csv(&e.unassisted).as_bytes())?;
    write(
        "summary.json",
        serde_json::to_string_pretty(summary)?.as_bytes(),
    )?;
    let mut log = crate::mcaplog::Logger::new(&out.join("eval.mcap"))?;
    for (flight, report) in [("assisted", &e.assisted), ("unassisted", &e.unassisted)] {
        for (i, b) in report.per_beta.iter().enumerate() {
            let record = EvalBetaRecord::of(flight, b);
            log.log(EVAL_BETA_TOPIC, i as u64, &record)?;
        }
    }
    log.log(
        EVAL_SUMMARY_TOPIC,
        0,
        &EvalSummaryRecord::of(&summary.assisted, &summary.unassisted),
    )?;
    log.finish()?;
    write_plot(&out.join("success.png"), &success_panels(e, summary, label))
}

/// Success against beta, as the paper's ablation figure: the assisted and unassisted flights,
/// the paper's averages as flat reference lines.
fn success_panels(e: &Evaluation, s: &Summary, label: &str) -> Vec<Panel> {
    let curve = |r: &ValidationReport, f: fn(&envsim::validation::BetaResult) -> f32| {
        r.per_beta
            .iter()
            .map(|b| (b.beta as f64, 100.0 * f(b) as f64))
            .collect::<Vec<_>>()
    };
    let flat = |y: f32| vec![(0.0, 100.0 * y as f64), (1.0, 100.0 * y as f64)];
    let panel = |title: &'static str,
                 f: fn(&envsim::validation::BetaResult) -> f32,
                 paper: Option<f32>,
                 paper_alone: f32| {
        let mut lines: Vec<Line> = vec![
            (format!("assisted ({label})"), curve(&e.assisted, f)),
            ("pilot alone".into(), curve(&e.unassisted, f)),
        ];
        if let Some(p) = paper {
            lines.push((
                format!("paper: assisted average {:.1} %", 100.0 * p),
                flat(p),
            ));
        }
        lines.push((
            format!("paper: pilot alone average {:.1} %", 100.0 * paper_alone),
            flat(paper_alone),
        ));
        Panel {
            y_range: Some((0.0, 100.0)),
            ..Panel::new(title, "beta (pilot skill)", "success rate, %", lines)
        }
    };
    vec![
        panel(
            "landing success",
            |b| b.landing_rate(),
            s.paper.map(|p| p.paper_landing_success),
            protocol::PAPER_LANDING_SUCCESS,
        ),
        panel(
            "inspection success",
            |b| b.inspection_rate(),
            s.paper.map(|p| p.paper_inspection_success),
            protocol::PAPER_INSPECTION_SUCCESS,
        ),
    ]
}

/// `trainer export RUN_DIR --out DIR`: the acting policy of a checkpoint (default the newest
/// valid one) with the run's frozen encoder and resolved config, as an exported assistant.
pub fn export(
    run_dir: &Path,
    checkpoint: Option<u64>,
    out: &Path,
    json: bool,
) -> anyhow::Result<()> {
    let run = RunDir::existing(run_dir)?;
    let cfg: TrainConfig =
        crate::config::load_valid(Some(&run.config()), &[], TrainConfig::validate)?;
    let (policy, iteration, step) = checkpoint_policy(&run, &cfg, checkpoint)?;
    let plain = crate::rl::device::plain_device(Default::default()).map_err(bad_input)?;
    let encoder = crate::perception::FrozenEncoder::load(&run.encoder(), &plain)
        .map_err(|e| bad_input(format!("{}: {e:#}", run.encoder().display())))?;
    let meta = AssistantMeta {
        variant: cfg.learner.variant.name().to_string(),
        iteration,
        run_dir: run_dir.display().to_string(),
        checkpoint: step,
    };
    AssistantDir::new(out).write(&cfg, &policy, &encoder, &meta)?;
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
