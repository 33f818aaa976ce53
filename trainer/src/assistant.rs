//! Trained assistants outside their run: a checkpoint's acting policy ([`checkpoint_policy`]),
//! flown through the protocol with its outputs written ([`evaluate_checkpoint`], a sweep's
//! final evaluation), and exported assistants ([`AssistantDir`]): what a trained policy needs
//! to fly and nothing else (the acting networks, the frozen encoder, the resolved training
//! config), sealed by a manifest of CRCs that every reader verifies.

use crate::checkpoint::{rename_into_place, seal_dir, verify_dir};
use crate::error::bad_input;
use crate::evaluation::{
    EvalSummary, Flier, Pilots, PolicyAssistant, PolicyOrigin, policy_label, record_with_progress,
    write_outputs,
};
use crate::fsio::write_atomic;
use crate::rl::shared_td3::{Policy, SharedTd3};
use crate::train::config::TrainConfig;
use crate::train::run_dir::RunDir;
use anyhow::Context;
use envsim::validation::Protocol;
use envsim::{EnvConfig, EpisodeSpec};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// `assistant.json` of an exported assistant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AssistantMeta {
    /// The learner variant (`shared-td3`, `no-temporal-decoder`, `standard-td3`).
    pub variant: String,
    /// Learner iterations behind the policy.
    pub iteration: u64,
    /// The checkpoint step it was exported from.
    pub checkpoint: u64,
    /// How the run was trained: the config file and `--set` overrides given to `trainer
    /// train` (and to each `trainer resume`), and the commit of the source tree it was built
    /// from. `config.toml` beside it holds the resolved config.
    #[serde(default)]
    pub trained_with: Option<TrainedWith>,
}

/// The invocation of the run an assistant comes from (`assistant.json`'s `trained_with`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainedWith {
    pub config_file: Option<PathBuf>,
    pub overrides: Vec<String>,
    pub resume_overrides: Vec<String>,
    /// Worker threads of its first segment (none where unrecorded), and the other counts later
    /// segments ran on: how it was run, not what it trained (any count trains the same run).
    #[serde(default)]
    pub threads: Option<usize>,
    #[serde(default)]
    pub resume_threads: Vec<usize>,
    pub commit: Option<String>,
}

/// An exported assistant: `assistant.json`, `config.toml` (the run's resolved config),
/// `encoder/` (the frozen encoder), the acting policy's networks (`policy_encoder.bpk`,
/// `policy_actor.bpk`) and `manifest.json`, the length and CRC-32 of every other file. No
/// replay, no optimiser state.
#[derive(Clone, Debug)]
pub struct AssistantDir {
    root: PathBuf,
}

impl AssistantDir {
    const META: &'static str = "assistant.json";
    const CONFIG: &'static str = "config.toml";
    const ENCODER: &'static str = "encoder";

    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// Whether `dir` holds an exported assistant.
    pub fn is_assistant(dir: &Path) -> bool {
        dir.join(Self::META).is_file()
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn config(&self) -> PathBuf {
        self.root.join(Self::CONFIG)
    }

    pub fn encoder(&self) -> PathBuf {
        self.root.join(Self::ENCODER)
    }

    /// Writes the assistant into the root, which must be absent or empty unless `force`
    /// (then the assistant in it is replaced). Everything is written into a temp directory
    /// beside the root, sealed and renamed into place, so the root holds either the old
    /// assistant or the new one, never a half-written one.
    pub fn write(
        &self,
        cfg: &TrainConfig,
        policy: &Policy,
        encoder: &crate::perception::FrozenEncoder,
        meta: &AssistantMeta,
        force: bool,
    ) -> anyhow::Result<()> {
        let root = &self.root;
        let occupied = std::fs::read_dir(root).is_ok_and(|mut d| d.next().is_some());
        if occupied && !force {
            return Err(bad_input(format!(
                "--out {}: the directory is not empty; pass --force to replace what it holds",
                root.display()
            )));
        }
        if root.exists() && !root.is_dir() {
            return Err(bad_input(format!(
                "--out {}: not a directory",
                root.display()
            )));
        }
        let name = root
            .file_name()
            .map_or("assistant".into(), |n| n.to_string_lossy().into_owned());
        let parent = match root.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent)
            .with_context(|| format!("creating {}", parent.display()))?;
        let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let written = (|| -> anyhow::Result<()> {
            std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
            // The assistant carries its encoder: its config names that copy, relative to the
            // config itself, and no path of the machine it was exported on.
            let mut own = cfg.clone();
            own.perception.encoder = PathBuf::from(Self::ENCODER);
            write_atomic(&tmp.join(Self::CONFIG), toml::to_string(&own)?.as_bytes())?;
            let enc = tmp.join(Self::ENCODER);
            encoder
                .save(&enc)
                .with_context(|| format!("writing {}", enc.display()))?;
            for (file, bytes) in policy.state_files()? {
                write_atomic(&tmp.join(file), &bytes)?;
            }
            write_atomic(
                &tmp.join(Self::META),
                serde_json::to_string_pretty(meta)?.as_bytes(),
            )?;
            seal_dir(&tmp, meta.checkpoint)
                .with_context(|| format!("sealing {}", tmp.display()))?;
            Ok(())
        })();
        if let Err(e) = written {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
        let old = parent.join(format!(".{name}.old-{}", std::process::id()));
        rename_into_place(&tmp, root, &old)?;
        Ok(())
    }

    /// Verifies the assistant's manifest (every file's length and CRC), then reads its
    /// metadata and resolved config (validated) with `overrides` (only `env.*`) applied.
    pub fn read(&self, overrides: &[String]) -> anyhow::Result<(AssistantMeta, TrainConfig)> {
        verify_dir(&self.root).map_err(|e| {
            bad_input(format!(
                "exported assistant {}: {e} (export it again with `trainer export`)",
                self.root.display()
            ))
        })?;
        let meta_path = self.root.join(Self::META);
        let text = std::fs::read_to_string(&meta_path)
            .map_err(|e| bad_input(format!("{}: {e}", meta_path.display())))?;
        let meta: AssistantMeta = serde_json::from_str(&text)
            .map_err(|e| bad_input(format!("{}: {e}", meta_path.display())))?;
        let cfg = TrainConfig::load(Some(&self.config()), overrides)?;
        Ok((meta, cfg))
    }

    /// The acting policy, on the plain device.
    pub fn policy(&self, cfg: &TrainConfig) -> anyhow::Result<Policy> {
        let device = crate::rl::device::plain_device(Default::default()).map_err(bad_input)?;
        let mut policy = SharedTd3::new(cfg.learner_config(), &device).policy();
        // The policy's own table of files names them.
        let files: Vec<(String, Vec<u8>)> = policy
            .state_files()?
            .into_iter()
            .map(|(n, _)| {
                let path = self.root.join(&n);
                std::fs::read(&path)
                    .map(|b| (n, b))
                    .map_err(|e| bad_input(format!("{}: {e}", path.display())))
            })
            .collect::<anyhow::Result<_>>()?;
        policy
            .load_state_files(|name| {
                files
                    .iter()
                    .find(|(n, _)| n == name)
                    .map(|(_, b)| b.as_slice())
                    .ok_or_else(|| crate::checkpoint::CheckpointError::Missing {
                        dir: self.root.clone(),
                        file: name.to_string(),
                        why: "not in the exported assistant".into(),
                    })
            })
            .map_err(|e| bad_input(format!("{}: {e}", self.root.display())))?;
        Ok(policy)
    }
}

/// A checkpoint's acting policy (the learner's current actor) and where it came from
/// (default: the newest valid checkpoint).
pub fn checkpoint_policy(
    run: &RunDir,
    cfg: &TrainConfig,
    step: Option<u64>,
) -> anyhow::Result<(Policy, PolicyOrigin)> {
    let store = run.store();
    let loaded = match step {
        Some(step) if !store.steps().contains(&step) => {
            let steps: Vec<String> = store.steps().iter().map(u64::to_string).collect();
            return Err(bad_input(format!(
                "--checkpoint {step}: {} has no checkpoint {step}; its checkpoints: {}",
                run.root().display(),
                if steps.is_empty() {
                    "none".to_string()
                } else {
                    steps.join(", ")
                }
            )));
        }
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
    let origin = PolicyOrigin {
        variant: cfg.learner.variant.name().to_string(),
        iteration: learner.iteration(),
        checkpoint: loaded.step,
    };
    Ok((learner.policy(), origin))
}

/// Flies `protocol` on the env of `cfg` (the run's config) with the policy of checkpoint
/// `step` of `run` beside the pilot, and by the pilot alone, and writes the outputs to `out`
/// ([`write_outputs`]).
pub fn evaluate_checkpoint(
    run: &RunDir,
    cfg: &TrainConfig,
    step: Option<u64>,
    protocol: &Protocol,
    out: &Path,
    stop: &AtomicBool,
) -> anyhow::Result<EvalSummary> {
    let (policy, origin) = checkpoint_policy(run, cfg, step)?;
    let acting = cfg.open_acting(&run.encoder(), &run.config())?;
    let mut assistant = PolicyAssistant::new(acting, policy, cfg.env.num_envs);
    let label = policy_label(&origin);
    tracing::info!(
        "validation protocol, {label} and the pilot alone: {} missions x {} betas on {} envs",
        EpisodeSpec::validation_count(),
        protocol.betas.len(),
        cfg.env.num_envs
    );
    let e = record_with_progress(
        "eval episodes",
        &cfg.env,
        protocol,
        Flier::Policy(std::slice::from_mut(&mut assistant)),
        None,
        stop,
    )?;
    std::fs::create_dir_all(out).map_err(|err| bad_input(format!("{}: {err}", out.display())))?;
    let target = Some(run.root().display().to_string());
    let pilots = Pilots::of(&cfg.env, protocol, cfg.eval.band_edges);
    let summary = EvalSummary::new("policy", target, Some(&origin), protocol, pilots, &e, out);
    write_outputs(out, &e, &summary, &label)?;
    Ok(summary)
}

/// A trained policy and where it came from.
pub struct Trained {
    pub policy: Policy,
    pub origin: PolicyOrigin,
    pub encoder: PathBuf,
}

/// What an evaluation's target resolves to: the env flown, the training config behind it
/// (targets only) and the trained policy (policies only).
pub struct EvalTarget {
    /// The training config and the file it was read from (targets only).
    pub cfg: Option<(TrainConfig, PathBuf)>,
    pub env: EnvConfig,
    /// The trained policy (for `--assistant policy`).
    pub trained: Option<Trained>,
    /// Where the outputs go without `--out`: in the run directory or the exported assistant
    /// flown (`None` without a target: `--out` is needed).
    pub default_out: Option<PathBuf>,
}

impl EvalTarget {
    /// The assistant's policy runtimes, `n` of them (one per thread), for flying it on
    /// `env`'s envs.
    pub fn assistants(
        &self,
        env: &EnvConfig,
        n: usize,
    ) -> anyhow::Result<Option<Vec<PolicyAssistant>>> {
        let Some(t) = &self.trained else {
            return Ok(None);
        };
        let (cfg, cfg_file) = self.cfg.as_ref().expect("a policy has its config");
        (0..n.max(1))
            .map(|_| {
                let acting = cfg.open_acting(&t.encoder, cfg_file)?;
                Ok(PolicyAssistant::new(acting, t.policy.clone(), env.num_envs))
            })
            .collect::<anyhow::Result<Vec<_>>>()
            .map(Some)
    }
}

/// What `trainer eval` flies: `target` (a run directory, whose checkpoint `checkpoint` or
/// newest valid one gives the policy; or an exported assistant, verified), or without one the
/// env of `config`; `overrides` (`env.*` only) change the env; `policy` asks for the trained
/// policy, `name` names the assistant in the default output directory.
pub fn resolve_target(
    target: Option<&Path>,
    policy: bool,
    name: &str,
    checkpoint: Option<u64>,
    config: Option<&Path>,
    overrides: &[String],
) -> anyhow::Result<EvalTarget> {
    crate::config::only_keys(
        overrides,
        &["env."],
        "eval may change only env.* (the assistant is the target's)",
    )?;
    let Some(target) = target else {
        if policy {
            return Err(bad_input(
                "trainer eval needs a run directory or an exported assistant to fly its policy \
                 (or --assistant none|mirror|zero|guide with --config)",
            ));
        }
        let env = crate::train::config::load_env(config, overrides)?;
        return Ok(EvalTarget {
            cfg: None,
            env,
            trained: None,
            default_out: None,
        });
    };
    if config.is_some() {
        return Err(bad_input(
            "--config is for evaluations without a target: a run directory or an exported \
             assistant brings its own config (change its env with --set env.*)",
        ));
    }
    if AssistantDir::is_assistant(target) {
        let dir = AssistantDir::new(target);
        let (meta, cfg) = dir.read(overrides)?;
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
        return Ok(EvalTarget {
            env: cfg.env.clone(),
            cfg: Some((cfg, dir.config())),
            trained,
            default_out: Some(target.join("eval").join(name)),
        });
    }
    let run = RunDir::existing(target)?;
    let cfg: TrainConfig = TrainConfig::load(Some(&run.config()), overrides)?;
    let (trained, tag) = if policy {
        let (policy, origin) = checkpoint_policy(&run, &cfg, checkpoint)?;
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
    Ok(EvalTarget {
        env: cfg.env.clone(),
        default_out: Some(run.eval_dir(&format!("{tag}-{name}"))),
        cfg: Some((cfg, run.config())),
        trained,
    })
}
