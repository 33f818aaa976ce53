//! `trainer eval [TARGET]`: the paper's simulated validation protocol (six fixed missions, each
//! flown for every beta in 0.00..=1.00 with alpha = Psi = Phi = 0.5) flown twice on the same env
//! config and seeds: once with an assistant beside the simulated pilot, once by the pilot
//! alone. The assistant is a trained policy (TARGET a run directory: a checkpoint's actor; or
//! an exported assistant) acting deterministically on the training perception, or a reference
//! (`--assistant none|mirror|zero|guide`). The figures are defined in `envsim::validation`.
//!
//! Outputs, in `--out` (default `RUN_DIR/eval/<step>-<assistant>/`, else
//! `runs/eval/<name>-<assistant>/`): `assisted.csv` and `unassisted.csv` (one row per beta, the
//! format of `trainer baseline --out`), `eval.mcap` (topics `eval/beta` and `eval/summary`),
//! `success.png` (success against beta, both flights, the paper's averages as reference lines)
//! and `summary.json` (the `--json` line).

use crate::error::bad_input;
use crate::evaluation::{
    AssistantDir, AssistantMeta, EvalSummary, Flier, PolicyAssistant, PolicyOrigin, Reference,
    checkpoint_policy, evaluate, policy_label, write_outputs,
};
use crate::protocol;
use crate::rl::shared_td3::Policy;
use crate::train::config::TrainConfig;
use crate::train::run_dir::RunDir;
use envsim::EnvConfig;
use envsim::validation::Protocol;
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

/// A trained policy and where it came from.
struct Trained {
    policy: Policy,
    origin: PolicyOrigin,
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
                 (or --assistant none|mirror|zero|guide with --config)",
            ));
        }
        let env = crate::train::config::load_env(req.config.as_deref(), &req.overrides)?;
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
                origin: PolicyOrigin {
                    variant: meta.variant.clone(),
                    iteration: meta.iteration,
                    checkpoint: meta.checkpoint,
                },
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
        let (policy, origin) = checkpoint_policy(&run, &cfg, req.checkpoint)?;
        let step = origin.checkpoint;
        let trained = Trained {
            policy,
            origin,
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
        (Some(p), Some(t), _) => (Flier::Policy(p), policy_label(&t.origin)),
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
    let assistant = match req.assistant {
        AssistantChoice::Policy => "policy",
        AssistantChoice::Reference(r) => r.name(),
    };
    let target = req.target.as_ref().map(|p| p.display().to_string());
    let origin = resolved.trained.as_ref().map(|t| &t.origin);
    let summary = EvalSummary::new(assistant, target, origin, &protocol, &evaluation, &out);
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
    let (policy, origin) = checkpoint_policy(&run, &cfg, checkpoint)?;
    let (iteration, step) = (origin.iteration, origin.checkpoint);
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
