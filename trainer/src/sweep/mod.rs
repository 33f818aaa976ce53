//! Ablation sweeps from a sweep file ([`file`]): every variant trained once per seed, each run
//! in a fixed directory `DIR/<variant>/seed-<k>/` (no timestamps, no counters), so that running
//! the sweep again finds its runs where it left them.
//!
//! A run's config is the base file with the sweep's overrides, the variant's, then
//! `run.seed=<k>`, resolved by [`crate::config::load_valid`] exactly as `trainer train --config
//! BASE --set ...` resolves them. The sweep manifest `DIR/sweep.json` ([`Manifest`]) holds each
//! run's resolved config and its SHA-256; a run whose resolved config differs from the
//! manifest's, or from its run directory's `config.toml`, is refused ([`Sweep::prepare`])
//! unless forced, and then its old directory is moved aside to
//! `seed-<k>.config-<first 8 hex digits of its config's hash>` and the run starts afresh.
//! Where it differs only in what a resumed run may change (a longer `run.max_iterations` or
//! `run.epochs`, `checkpoint.*`, `log.*`: [`extension`]), the run is resumed from its newest
//! checkpoint with the new values, finished or not, as `trainer resume RUN --set ...` would.
//!
//! A run's state ([`RunState`]) comes from its directory: `summary.json` with status
//! `finished` and a final evaluation (`eval/final/summary.json`) of that checkpoint on the
//! sweep's betas, with the lights' evaluations the sweep file asks for beside it
//! (`eval/final-needs-green/`, `eval/final-lights-hidden/`): finished; finished but not
//! evaluated (or on other betas): evaluate; a run directory: resume; else train. [`slurm`]
//! writes the job array script.

pub mod file;
pub mod slurm;

use crate::error::bad_input;
use crate::evaluation::{EvalSummary, LightsEval, Pilots};
use crate::train::config::TrainConfig;
use crate::train::run_dir::{RESUMABLE, RunDir};
use crate::train::summary::Ending;
use anyhow::Context;
use file::SweepFile;
use serde::{Deserialize, Serialize};
use sha2::Digest;
use std::path::{Path, PathBuf};

/// The manifest's file name in the sweep directory.
pub const MANIFEST_FILE: &str = "sweep.json";
/// The name of a run's final evaluation (`RUN_DIR/eval/final/`).
pub const FINAL_EVAL: &str = "final";

/// A sweep file resolved into its runs, with its directory.
#[derive(Debug)]
pub struct Sweep {
    /// The sweep file, as given.
    pub file: PathBuf,
    pub spec: SweepFile,
    pub dir: PathBuf,
    pub runs: Vec<PlannedRun>,
    /// The final evaluation's betas.
    pub betas: Vec<f32>,
}

/// One run of a sweep: a variant and a seed.
#[derive(Debug)]
pub struct PlannedRun {
    /// `<variant>/seed-<k>`, also its directory relative to the sweep directory.
    pub name: String,
    pub variant: String,
    pub seed: u64,
    pub dir: RunDir,
    /// The `--set` overrides on the base file, in order.
    pub overrides: Vec<String>,
    pub cfg: TrainConfig,
    /// The resolved config as TOML, and its SHA-256 (hex).
    pub config: String,
    pub config_sha256: String,
}

/// `DIR/sweep.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub sweep_file: PathBuf,
    pub base: PathBuf,
    pub threads: usize,
    /// The final evaluation's betas.
    pub eval_betas: Vec<f32>,
    /// The lights' evaluations flown beside it.
    #[serde(default)]
    pub eval_also: Vec<LightsEval>,
    pub runs: Vec<ManifestRun>,
}

/// One run in the manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ManifestRun {
    pub name: String,
    pub variant: String,
    pub seed: u64,
    /// The run directory, relative to the sweep directory.
    pub dir: PathBuf,
    pub overrides: Vec<String>,
    pub config_sha256: String,
    /// The resolved config (TOML).
    pub config: String,
}

impl Manifest {
    /// The manifest of the sweep directory `dir`, if it has one; bad input if it is unreadable.
    pub fn read(dir: &Path) -> anyhow::Result<Option<Self>> {
        let path = dir.join(MANIFEST_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(bad_input(format!("{}: {e}", path.display()))),
        };
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| bad_input(format!("{}: {e}", path.display())))
    }
}

/// What a run needs, judged from its directory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunState {
    /// Trained to its end and evaluated: skipped.
    Finished,
    /// Trained to its end; the final evaluation or a lights' one is missing (or on other
    /// betas).
    Evaluate,
    /// Has a run directory: resumed from its newest checkpoint.
    Resume,
    /// Not started.
    Train,
}

impl RunState {
    /// What the sweep does about it.
    pub fn action(self) -> &'static str {
        match self {
            Self::Finished => "skip",
            Self::Evaluate => "evaluate",
            Self::Resume => "resume",
            Self::Train => "train",
        }
    }
}

/// The SHA-256 of a resolved config's TOML, in hex.
pub fn config_hash(toml_text: &str) -> String {
    let digest = sha2::Sha256::digest(toml_text.as_bytes());
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// A resolved config as the canonical TOML that is hashed (and that `config.toml` holds).
pub fn canonical(cfg: &TrainConfig) -> anyhow::Result<String> {
    Ok(toml::to_string(cfg)?)
}

/// One dotted key whose value differs between two configs (TOML); `None` where it is absent.
#[derive(Clone, Debug, PartialEq)]
pub struct Change {
    pub key: String,
    pub from: Option<toml::Value>,
    pub to: Option<toml::Value>,
}

/// The dotted keys whose values differ between two configs (TOML), in key order.
pub fn changes(a: &str, b: &str) -> Vec<Change> {
    fn walk(prefix: &str, a: Option<&toml::Value>, b: Option<&toml::Value>, out: &mut Vec<Change>) {
        match (a, b) {
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&p, x.get(k), y.get(k), out);
                }
            }
            (x, y) if x == y => {}
            (x, y) => out.push(Change {
                key: prefix.to_string(),
                from: x.cloned(),
                to: y.cloned(),
            }),
        }
    }
    let parse = |t: &str| t.parse::<toml::Table>().ok().map(toml::Value::Table);
    let mut out = Vec::new();
    walk("", parse(a).as_ref(), parse(b).as_ref(), &mut out);
    out
}

/// The dotted keys whose values differ between two configs (TOML), as `key: a -> b`.
pub fn differences(a: &str, b: &str) -> Vec<String> {
    let show = |v: &Option<toml::Value>| v.as_ref().map_or("(absent)".into(), |v| v.to_string());
    changes(a, b)
        .iter()
        .map(|c| format!("{}: {} -> {}", c.key, show(&c.from), show(&c.to)))
        .collect()
}

/// The `--set` overrides that take a run made with config `recorded` on to config `planned`
/// by resuming it, where the two differ and only in what a resumed run may change
/// ([`RESUMABLE`]: how long it goes on, how it checkpoints and logs); `None` otherwise.
pub fn extension(recorded: &str, planned: &str) -> Option<Vec<String>> {
    let changes = changes(recorded, planned);
    if changes.is_empty() {
        return None;
    }
    changes
        .iter()
        .map(|c| {
            let to = c.to.as_ref()?;
            crate::config::key_allowed(&c.key, &RESUMABLE).then(|| format!("{}={to}", c.key))
        })
        .collect()
}

/// A run whose resolved config differs from the one recorded for it.
#[derive(Debug)]
struct Conflict {
    run: usize,
    /// The manifest or the run directory's `config.toml`.
    recorded_in: PathBuf,
    recorded: String,
}

impl Sweep {
    /// Reads the sweep file and resolves its runs in `dir` (default: the file's `dir`, else
    /// `runs/sweeps/<file stem>`).
    pub fn open(file: &Path, dir: Option<&Path>) -> anyhow::Result<Self> {
        let spec = SweepFile::load(file)?;
        let betas = spec.eval.betas().map_err(|(f, why)| {
            bad_input(format!("sweep file {}: field `{f}`: {why}", file.display()))
        })?;
        let dir = match (dir, &spec.dir) {
            (Some(d), _) => d.to_path_buf(),
            (None, Some(d)) => d.clone(),
            (None, None) => {
                let stem = file
                    .file_stem()
                    .map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
                PathBuf::from("runs/sweeps").join(stem)
            }
        };
        let mut runs = Vec::new();
        for v in &spec.variants {
            for &seed in &spec.seeds {
                let name = format!("{}/seed-{seed}", v.name);
                let mut overrides = spec.overrides.clone();
                overrides.extend(v.overrides.iter().cloned());
                overrides.push(format!("run.seed={seed}"));
                let cfg: TrainConfig = TrainConfig::load(Some(&spec.base), &overrides)
                    .with_context(|| format!("sweep file {}: run {name}", file.display()))?;
                let config = canonical(&cfg)?;
                runs.push(PlannedRun {
                    dir: RunDir::new(dir.join(&name)),
                    variant: v.name.clone(),
                    seed,
                    overrides,
                    config_sha256: config_hash(&config),
                    config,
                    cfg,
                    name,
                });
            }
        }
        Ok(Self {
            file: file.to_path_buf(),
            spec,
            dir,
            runs,
            betas,
        })
    }

    pub fn manifest_path(&self) -> PathBuf {
        self.dir.join(MANIFEST_FILE)
    }

    /// The manifest these runs make.
    pub fn manifest(&self) -> Manifest {
        Manifest {
            sweep_file: self.file.clone(),
            base: self.spec.base.clone(),
            threads: self.spec.threads,
            eval_betas: self.betas.clone(),
            eval_also: self.spec.eval.also.clone(),
            runs: self
                .runs
                .iter()
                .map(|r| ManifestRun {
                    name: r.name.clone(),
                    variant: r.variant.clone(),
                    seed: r.seed,
                    dir: PathBuf::from(&r.name),
                    overrides: r.overrides.clone(),
                    config_sha256: r.config_sha256.clone(),
                    config: r.config.clone(),
                })
                .collect(),
        }
    }

    /// The run named `name` (`<variant>/seed-<k>`); bad input listing the names otherwise.
    pub fn run(&self, name: &str) -> anyhow::Result<&PlannedRun> {
        self.runs.iter().find(|r| r.name == name).ok_or_else(|| {
            let names: Vec<&str> = self.runs.iter().map(|r| r.name.as_str()).collect();
            bad_input(format!(
                "sweep file {}: no run {name} (its runs: {})",
                self.file.display(),
                names.join(", ")
            ))
        })
    }

    /// The resolved config of `run`'s directory, canonical, if it holds a run.
    fn dir_config(run: &PlannedRun) -> anyhow::Result<Option<String>> {
        if !run.dir.holds_run() {
            return Ok(None);
        }
        let cfg: TrainConfig = TrainConfig::load(Some(&run.dir.config()), &[])?;
        Ok(Some(canonical(&cfg)?))
    }

    /// The overrides that resume `run`'s directory on to its planned config ([`extension`]):
    /// where the sweep file now asks only for a longer run (or other checkpoints and logs).
    pub fn extension_of(run: &PlannedRun) -> Option<Vec<String>> {
        let text = Self::dir_config(run).ok().flatten()?;
        extension(&text, &run.config)
    }

    /// The runs whose resolved config differs from the manifest's or from their directory's,
    /// beyond what resuming them changes ([`extension`]).
    fn conflicts(&self, manifest: Option<&Manifest>) -> anyhow::Result<Vec<Conflict>> {
        let mut out = Vec::new();
        for (i, run) in self.runs.iter().enumerate() {
            let recorded = manifest.and_then(|m| m.runs.iter().find(|m| m.name == run.name));
            if let Some(m) = recorded
                && m.config_sha256 != run.config_sha256
                && extension(&m.config, &run.config).is_none()
            {
                out.push(Conflict {
                    run: i,
                    recorded_in: self.manifest_path(),
                    recorded: m.config.clone(),
                });
            } else if let Some(text) = Self::dir_config(run)?
                && config_hash(&text) != run.config_sha256
                && extension(&text, &run.config).is_none()
            {
                out.push(Conflict {
                    run: i,
                    recorded_in: run.dir.config(),
                    recorded: text,
                });
            }
        }
        Ok(out)
    }

    /// Checks every run against the manifest and the run directories, then writes the
    /// manifest. A run whose resolved config differs is bad input naming the run and the
    /// fields, unless `force`: then its old directory is moved aside (see the module docs).
    /// Returns notes for the user.
    pub fn prepare(&self, force: bool) -> anyhow::Result<Vec<String>> {
        let manifest = Manifest::read(&self.dir)?;
        let conflicts = self.conflicts(manifest.as_ref())?;
        let mut notes = Vec::new();
        if !conflicts.is_empty() && !force {
            let lines: Vec<String> = conflicts
                .iter()
                .map(|c| {
                    let run = &self.runs[c.run];
                    let diff = differences(&c.recorded, &run.config);
                    format!(
                        "  {}: its resolved config differs from the one in {} ({})",
                        run.name,
                        c.recorded_in.display(),
                        summarise(&diff)
                    )
                })
                .collect();
            return Err(bad_input(format!(
                "sweep file {}: {} run(s) of {} were made with another config:\n{}\n\
                 restore the sweep file (or the base config), or pass --force to set those runs \
                 aside and train them afresh",
                self.file.display(),
                conflicts.len(),
                self.dir.display(),
                lines.join("\n")
            )));
        }
        for c in &conflicts {
            let run = &self.runs[c.run];
            let root = run.dir.root();
            if root.exists() {
                let old =
                    config_hash(&Self::dir_config(run)?.unwrap_or_else(|| c.recorded.clone()));
                let to = aside(root, &old);
                std::fs::rename(root, &to).with_context(|| {
                    format!("moving {} aside to {}", root.display(), to.display())
                })?;
                notes.push(format!(
                    "{}: its config changed; the old run is in {}",
                    run.name,
                    to.display()
                ));
            } else {
                notes.push(format!(
                    "{}: its config changed (not started yet)",
                    run.name
                ));
            }
        }
        for run in &self.runs {
            if let Some(overrides) = Self::extension_of(run) {
                notes.push(format!(
                    "{}: resumed with {} (the sweep file asks for no other change)",
                    run.name,
                    overrides.join(" ")
                ));
            }
        }
        if let Some(m) = &manifest {
            for old in &m.runs {
                if !self.runs.iter().any(|r| r.name == old.name) {
                    notes.push(format!(
                        "{}: no longer in the sweep file; its directory is left as it is",
                        old.name
                    ));
                }
            }
        }
        std::fs::create_dir_all(&self.dir)
            .map_err(|e| bad_input(format!("{}: {e}", self.dir.display())))?;
        crate::fsio::write_atomic(
            &self.manifest_path(),
            serde_json::to_string_pretty(&self.manifest())?.as_bytes(),
        )?;
        Ok(notes)
    }

    /// For a process running one run: the manifest must list it with this config, and its
    /// directory (if any) must hold that config; bad input otherwise.
    pub fn verify(&self, run: &PlannedRun) -> anyhow::Result<()> {
        let manifest = Manifest::read(&self.dir)?.ok_or_else(|| {
            bad_input(format!(
                "{}: no sweep manifest; run `trainer sweep {}` (or --emit slurm) first",
                self.manifest_path().display(),
                self.file.display()
            ))
        })?;
        if !manifest.runs.iter().any(|m| m.name == run.name) {
            return Err(bad_input(format!(
                "{}: no run {} in the manifest; run `trainer sweep {}` first",
                self.manifest_path().display(),
                run.name,
                self.file.display()
            )));
        }
        let conflicts = self.conflicts(Some(&manifest))?;
        match conflicts.iter().find(|c| self.runs[c.run].name == run.name) {
            Some(c) => Err(bad_input(format!(
                "{}: its resolved config differs from the one in {} ({}); run `trainer sweep {}` \
                 (with --force to set the old run aside)",
                run.name,
                c.recorded_in.display(),
                summarise(&differences(&c.recorded, &run.config)),
                self.file.display()
            ))),
            None => Ok(()),
        }
    }

    /// What `run` needs ([`RunState`]). A run whose directory's config the sweep file extends
    /// ([`Self::extension_of`]) is resumed, finished or not.
    pub fn state(&self, run: &PlannedRun) -> RunState {
        if Self::extension_of(run).is_some() {
            return RunState::Resume;
        }
        match run.dir.read_summary() {
            Some(s) if s.status == Ending::Finished => {
                let step = checkpoint_step(&s.checkpoint);
                if step.is_some() && self.missing_evaluations(run, step).is_empty() {
                    RunState::Finished
                } else {
                    RunState::Evaluate
                }
            }
            _ if run.dir.holds_run() => RunState::Resume,
            _ => RunState::Train,
        }
    }

    /// The evaluations of `run`'s checkpoint `step` that its directory lacks (or holds for
    /// another checkpoint, other betas or other pilots), in the order they are flown: the final
    /// one (`None`), then the lights' ones the sweep file asks for.
    pub fn missing_evaluations(
        &self,
        run: &PlannedRun,
        step: Option<u64>,
    ) -> Vec<Option<LightsEval>> {
        let protocol = envsim::validation::Protocol::paper(self.betas.clone());
        let paper = Pilots::of(&run.cfg.env, &protocol, run.cfg.eval.band_edges);
        let done = |which: Option<LightsEval>| {
            let dir = evaluation_dir(&run.dir, which);
            EvalSummary::read(&dir.join(crate::evaluation::SUMMARY_FILE)).is_ok_and(|e| {
                e.checkpoint == step
                    && e.beta_values == self.betas
                    && which.is_none_or(|l| l.flown_by(&e.pilots, &paper))
            })
        };
        std::iter::once(None)
            .chain(self.spec.eval.also.iter().copied().map(Some))
            .filter(|&which| !done(which))
            .collect()
    }
}

/// A run's final evaluation directory, `eval/final/`.
pub fn final_eval_dir(run: &RunDir) -> PathBuf {
    run.eval_dir(FINAL_EVAL)
}

/// The directory of a run's final evaluation (`None`: `eval/final/`) or of a lights' one
/// beside it (`eval/final-needs-green/`, `eval/final-lights-hidden/`).
pub fn evaluation_dir(run: &RunDir, which: Option<LightsEval>) -> PathBuf {
    match which {
        None => final_eval_dir(run),
        Some(l) => run.eval_dir(&format!("{FINAL_EVAL}-{}", l.name())),
    }
}

/// The step of a checkpoint directory `.../checkpoints/<step>`.
pub fn checkpoint_step(dir: &str) -> Option<u64> {
    Path::new(dir).file_name()?.to_str()?.parse().ok()
}

/// The first few differences, for a message.
fn summarise(diff: &[String]) -> String {
    match diff.len() {
        0 => "the same fields, written differently".into(),
        n if n <= 4 => diff.join("; "),
        n => format!("{}; and {} more", diff[..4].join("; "), n - 4),
    }
}

/// A free name beside `root` for its old run: `<name>.config-<hash8>` (then `-2`, `-3`, ...).
fn aside(root: &Path, old_hash: &str) -> PathBuf {
    let name = root
        .file_name()
        .map_or("run".into(), |n| n.to_string_lossy().into_owned());
    let base = format!("{name}.config-{}", &old_hash[..8.min(old_hash.len())]);
    let parent = root.parent().unwrap_or(Path::new("."));
    let mut to = parent.join(&base);
    let mut n = 2;
    while to.exists() {
        to = parent.join(format!("{base}-{n}"));
        n += 1;
    }
    to
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_longer_run_or_other_checkpoints_and_logs_extend_a_run() {
        let a = "[run]\nseed = 0\nmax_iterations = 100\n[checkpoint]\nkeep_last = 2\n";
        let longer = a.replace("100", "200");
        assert_eq!(
            extension(a, &longer),
            Some(vec!["run.max_iterations=200".to_string()])
        );
        let kept = longer.replace("keep_last = 2", "keep_last = 3");
        assert_eq!(
            extension(a, &kept),
            Some(vec![
                "checkpoint.keep_last=3".to_string(),
                "run.max_iterations=200".to_string()
            ])
        );
        // Anything else changed with it, a key removed, or nothing changed: no extension.
        assert_eq!(extension(a, &longer.replace("seed = 0", "seed = 1")), None);
        assert_eq!(extension(a, &a.replace("keep_last = 2\n", "")), None);
        assert_eq!(extension(a, a), None);
        // The overrides read back as the planned values.
        let mut t: toml::Table = a.parse().unwrap();
        for o in extension(a, &kept).unwrap() {
            crate::config::apply_override(&mut t, &o).unwrap();
        }
        assert_eq!(t, kept.parse::<toml::Table>().unwrap());
    }

    #[test]
    fn differences_name_the_dotted_keys() {
        let a = "[run]\nseed = 1\nepochs = 3\n[env]\nnum_envs = 4\n";
        let b = "[run]\nseed = 1\nepochs = 4\n[env]\nnum_envs = 4\nmax_steps = 60\n";
        assert_eq!(
            differences(a, b),
            ["env.max_steps: (absent) -> 60", "run.epochs: 3 -> 4"]
        );
        assert!(differences(a, a).is_empty());
    }

    /// The resolved config of `trainer train --config FILE --set run.seed=K` (and `more`).
    fn train_config(file: &Path, seed: u64, more: &[&str]) -> String {
        let mut overrides: Vec<String> = more.iter().map(|s| s.to_string()).collect();
        overrides.push(format!("run.seed={seed}"));
        canonical(&TrainConfig::load(Some(file), &overrides).unwrap()).unwrap()
    }

    /// Each run of the shipped ablation sweep is the run that the README's `trainer train
    /// --config configs/cpu/<variant>.toml --set run.seed=K` trains; the reach-0.6 sweep's runs
    /// are those with the guide acting within 0.6 m, and the paper-rates sweep's are those with
    /// both encoder rates at 1 as well, so its standard-td3 runs are the reach-0.6 sweep's.
    #[test]
    fn the_ablation_sweeps_train_the_cpu_recipe() {
        let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let open = |f: &str| Sweep::open(&configs.join("sweeps").join(f), None).unwrap();
        let (ablation, narrow, paper) = (
            open("ablation.toml"),
            open("ablation-reach06.toml"),
            open("ablation-paper-rates.toml"),
        );
        for s in [&narrow, &paper] {
            assert_eq!(s.runs.len(), ablation.runs.len());
        }
        assert_eq!(ablation.runs.len(), 9);
        let reach = "exploration.guide_reach_m=0.6";
        let rates = [
            reach,
            "learner.critic_encoder_lr_scale=1",
            "learner.decoder_encoder_lr_scale=1",
        ];
        for ((run, near), old) in ablation.runs.iter().zip(&narrow.runs).zip(&paper.runs) {
            assert_eq!((&run.name, &run.name), (&near.name, &old.name));
            let file = configs.join(format!("cpu/{}.toml", run.variant.replace('-', "_")));
            let planned = [
                (run, train_config(&file, run.seed, &[])),
                (near, train_config(&file, run.seed, &[reach])),
                (old, train_config(&file, run.seed, &rates)),
            ];
            for (r, config) in planned {
                assert_eq!(r.config, config, "{}", r.name);
            }
            let shared = run.variant != "standard-td3";
            assert_eq!(run.cfg.learner.critic_encoder_lr_scale < 1.0, shared);
            assert_eq!(run.cfg.exploration.guide_reach_m, Some(0.8), "{}", run.name);
            assert_eq!(differences(&run.config, &near.config).len(), 1);
            assert_eq!(near.config == old.config, !shared, "{}", run.name);
        }
    }

    #[test]
    fn hashes_and_steps() {
        assert_eq!(
            config_hash(""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        assert_eq!(checkpoint_step("runs/a/checkpoints/1440"), Some(1440));
        assert_eq!(checkpoint_step("runs/a/checkpoints/x"), None);
    }
}
