//! The run directory: the one place that knows its layout.
//!
//! - `config.toml`: the resolved config; its presence marks a complete run directory;
//! - `invocation.json`: the config file and `--set` overrides that produced it ([`Invocation`]);
//! - `.lock`: held by the trainer process using the directory ([`RunDir::lock`]);
//! - `encoder/`: a copy of the frozen encoder, so the run never depends on files outside it;
//! - `checkpoints/<step>/`: [`crate::checkpoint`]'s store of the whole training state;
//! - `logs/seg-NNNN.mcap`: the curves, one MCAP file per run segment ([`crate::metrics`]);
//! - `summary.json`: the last segment's end-of-segment summary (status `finished`, `stopped`
//!   or `requeue`, the CRCs), written after its final checkpoint;
//! - `eval/<name>/`: `trainer eval`'s outputs (`eval/final/`: a sweep's final evaluation);
//!   `report/`: `trainer report`'s output;
//! - `run.log`: the output of the processes a sweep ran on this run, appended.

use super::config::TrainConfig;
use super::summary::Summary;
use crate::checkpoint::Store;
use crate::error::bad_input;
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

const CONFIG_FILE: &str = "config.toml";
/// The config keys a resumed run may change (an entry ending in `.` covers its section): how
/// long the run goes on, and how it checkpoints and logs; none changes what the run computes.
pub const RESUMABLE: [&str; 4] = ["run.epochs", "run.max_iterations", "checkpoint.", "log."];
const INVOCATION_FILE: &str = "invocation.json";
const LOCK_FILE: &str = ".lock";
const SUMMARY_FILE: &str = "summary.json";
const RUN_LOG_FILE: &str = "run.log";
const EVAL_DIR: &str = "eval";

/// A run directory (it need not exist yet).
#[derive(Clone, Debug)]
pub struct RunDir {
    root: PathBuf,
}

/// How a run was configured (`invocation.json`).
#[derive(Debug, Serialize, Deserialize)]
pub struct Invocation {
    pub config_file: Option<PathBuf>,
    pub overrides: Vec<String>,
    pub created_unix_s: u64,
    /// `--set` overrides of later `trainer resume` calls, in order.
    #[serde(default)]
    pub resume_overrides: Vec<String>,
    /// Worker threads of the first segment. They set the speed, not the result: a resume on
    /// another count continues bit for bit.
    #[serde(default)]
    pub threads: usize,
    /// The other thread counts later segments ran on, each once, in the order first met.
    #[serde(default)]
    pub resume_threads: Vec<usize>,
    /// The commit of the source tree the trainer that started the run was built from
    /// ([`source_commit`]; `None` where it was not built in a git checkout).
    #[serde(default)]
    pub commit: Option<String>,
}

/// `git describe`-like identity of the source tree the binary was built from: its `HEAD`
/// commit, with `-dirty` when tracked sources differed from it; `None` when it was not built
/// in a git checkout. Recorded at build time (`trainer/build.rs`), so it names the code that
/// trains a run even after the checkout has moved on.
pub fn source_commit() -> Option<String> {
    option_env!("WINGMAN_BUILD_COMMIT").map(str::to_string)
}

/// `path` as it reads from the root of the git checkout it lies in (the nearest ancestor with a
/// `.git`), so that a record names the same file on every machine; an absolute path outside
/// any checkout, or a relative one, is returned as given.
pub fn checkout_relative(path: &Path) -> PathBuf {
    if !path.is_absolute() {
        return path.to_path_buf();
    }
    path.ancestors()
        .skip(1)
        .find(|dir| dir.join(".git").exists())
        .and_then(|root| path.strip_prefix(root).ok())
        .map_or_else(|| path.to_path_buf(), Path::to_path_buf)
}

impl Invocation {
    /// A new run's record: now, on this process's worker threads.
    pub fn new(config_file: Option<&Path>, overrides: &[String]) -> Self {
        Self {
            config_file: config_file.map(Path::to_path_buf),
            overrides: overrides.to_vec(),
            created_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            resume_overrides: Vec::new(),
            threads: rayon::current_num_threads(),
            resume_threads: Vec::new(),
            commit: source_commit(),
        }
    }
}

/// The exclusive lock on a run directory, held until dropped (the process's end): two trainers
/// on one run directory would overwrite each other's checkpoints.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

impl RunDir {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// `runs/<config file stem>` (`runs/default` without a file).
    pub fn default_for(config_file: Option<&Path>) -> Self {
        let stem = config_file
            .and_then(|p| p.file_stem())
            .map_or("default".into(), |s| s.to_string_lossy().into_owned());
        Self::new(PathBuf::from("runs").join(stem))
    }

    /// A directory that holds a run; bad input otherwise.
    pub fn existing(root: impl Into<PathBuf>) -> anyhow::Result<Self> {
        let dir = Self::new(root);
        if !dir.holds_run() {
            let why = if dir.root.is_dir() {
                format!("no {CONFIG_FILE}")
            } else {
                "no such directory".to_string()
            };
            return Err(bad_input(format!(
                "{}: not a run directory ({why})",
                dir.root.display()
            )));
        }
        Ok(dir)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn holds_run(&self) -> bool {
        self.config().exists()
    }

    pub fn config(&self) -> PathBuf {
        self.root.join(CONFIG_FILE)
    }

    pub fn invocation(&self) -> PathBuf {
        self.root.join(INVOCATION_FILE)
    }

    pub fn encoder(&self) -> PathBuf {
        self.root.join("encoder")
    }

    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// The checkpoint store of `checkpoints/`.
    pub fn store(&self) -> Store {
        Store::new(self.checkpoints())
    }

    pub fn logs(&self) -> PathBuf {
        self.root.join("logs")
    }

    /// `trainer eval`'s default output directory `eval/<name>`.
    pub fn eval_dir(&self, name: &str) -> PathBuf {
        self.root.join(EVAL_DIR).join(name)
    }

    /// The run's evaluation directories (`eval/<name>/`), in name order; none without `eval/`.
    pub fn eval_dirs(&self) -> Vec<PathBuf> {
        let mut dirs: Vec<PathBuf> = std::fs::read_dir(self.root.join(EVAL_DIR))
            .into_iter()
            .flatten()
            .filter_map(|d| Some(d.ok()?.path()))
            .filter(|p| p.is_dir())
            .collect();
        dirs.sort();
        dirs
    }

    /// The last segment's summary, `summary.json`.
    pub fn summary(&self) -> PathBuf {
        self.root.join(SUMMARY_FILE)
    }

    /// The log of the processes a sweep ran on this run.
    pub fn run_log(&self) -> PathBuf {
        self.root.join(RUN_LOG_FILE)
    }

    /// Writes `summary.json`.
    pub fn write_summary(&self, summary: &Summary) -> anyhow::Result<()> {
        crate::fsio::write_atomic(
            &self.summary(),
            serde_json::to_string_pretty(summary)?.as_bytes(),
        )
    }

    /// `summary.json`, if there is one that reads (a damaged one is warned about).
    pub fn read_summary(&self) -> Option<Summary> {
        let path = self.summary();
        let bytes = std::fs::read(&path).ok()?;
        serde_json::from_slice(&bytes)
            .inspect_err(|e| tracing::warn!("{}: unreadable ({e})", path.display()))
            .ok()
    }

    /// `trainer report`'s default output directory.
    pub fn report(&self) -> PathBuf {
        self.root.join("report")
    }

    /// Takes the directory's lock (the directory must exist); bad input while another process
    /// holds it.
    pub fn lock(&self) -> anyhow::Result<RunLock> {
        let (path, file) = self.lock_file()?;
        match file.try_lock() {
            Ok(()) => Ok(RunLock { _file: file }),
            Err(std::fs::TryLockError::WouldBlock) => Err(bad_input(format!(
                "{}: another trainer process is using this run directory",
                self.root.display()
            ))),
            Err(std::fs::TryLockError::Error(e)) => {
                Err(anyhow::Error::new(e).context(format!("locking {}", path.display())))
            }
        }
    }

    /// Takes the directory's lock, waiting (with a message) while another process holds it:
    /// for a process that takes over a run from one that is stopping.
    pub fn lock_waiting(&self) -> anyhow::Result<RunLock> {
        let (path, file) = self.lock_file()?;
        if file.try_lock().is_err() {
            tracing::info!(
                "waiting for the trainer process using {} to end",
                self.root.display()
            );
            file.lock()
                .with_context(|| format!("locking {}", path.display()))?;
        }
        Ok(RunLock { _file: file })
    }

    fn lock_file(&self) -> anyhow::Result<(PathBuf, std::fs::File)> {
        let path = self.root.join(LOCK_FILE);
        let file = std::fs::File::create(&path)
            .map_err(|e| bad_input(format!("{}: {e}", path.display())))?;
        Ok((path, file))
    }

    /// The run's config as `trainer resume` continues it: `overrides` may change only how long
    /// it goes on and how it checkpoints and logs ([`RESUMABLE`]).
    pub fn resumed_config(&self, overrides: &[String]) -> anyhow::Result<TrainConfig> {
        crate::config::only_keys(
            overrides,
            &RESUMABLE,
            "a resumed run may change only run.epochs, run.max_iterations, checkpoint.* and log.*",
        )?;
        TrainConfig::load(Some(&self.config()), overrides)
    }

    /// Writes `config.toml`.
    pub fn write_config(&self, cfg: &TrainConfig) -> anyhow::Result<()> {
        crate::fsio::write_atomic(&self.config(), toml::to_string(cfg)?.as_bytes())
    }

    pub fn write_invocation(&self, inv: &Invocation) -> anyhow::Result<()> {
        crate::fsio::write_atomic(
            &self.invocation(),
            serde_json::to_string_pretty(inv)?.as_bytes(),
        )
    }

    /// `invocation.json`, if readable (a damaged one is warned about).
    pub fn read_invocation(&self) -> Option<Invocation> {
        let path = self.invocation();
        let bytes = std::fs::read(&path).ok()?;
        serde_json::from_slice(&bytes)
            .inspect_err(|e| tracing::warn!("{}: unreadable ({e}); rewriting it", path.display()))
            .ok()
    }

    /// The first unused `logs/seg-NNNN.mcap` (`logs/` is created).
    pub fn next_segment(&self) -> anyhow::Result<PathBuf> {
        crate::mcaplog::next_segment(&self.logs())
    }

    /// The run's MCAP segments, by name; bad input when there is none.
    pub fn segments(&self) -> anyhow::Result<Vec<PathBuf>> {
        let logs = self.logs();
        if !logs.is_dir() {
            return Err(bad_input(format!(
                "{}: no logs directory (a run keeps its curves in logs/seg-NNNN.mcap)",
                logs.display()
            )));
        }
        let paths = crate::mcaplog::segments(&logs)?;
        if paths.is_empty() {
            return Err(bad_input(format!(
                "{}: no MCAP segments (seg-NNNN.mcap)",
                logs.display()
            )));
        }
        Ok(paths)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recorded_config_file_reads_from_its_checkout_root() {
        let root = std::env::temp_dir().join(format!("wingman-checkout-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(root.join("repo/.git")).unwrap();
        std::fs::create_dir_all(root.join("repo/configs/cpu")).unwrap();
        let inside = root.join("repo/configs/cpu/shared_td3.toml");
        assert_eq!(
            checkout_relative(&inside),
            Path::new("configs/cpu/shared_td3.toml")
        );
        // A git worktree or submodule has a `.git` file, not a directory.
        std::fs::create_dir_all(root.join("repo/tree/configs")).unwrap();
        std::fs::write(root.join("repo/tree/.git"), "gitdir: elsewhere").unwrap();
        assert_eq!(
            checkout_relative(&root.join("repo/tree/configs/a.toml")),
            Path::new("configs/a.toml")
        );
        let outside = root.join("elsewhere/a.toml");
        if !root.ancestors().any(|dir| dir.join(".git").exists()) {
            assert_eq!(checkout_relative(&outside), outside);
        }
        let relative = Path::new("configs/smoke.toml");
        assert_eq!(checkout_relative(relative), relative);
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn segments_are_numbered_and_listed_in_order() {
        let root = std::env::temp_dir().join(format!("wingman-rundir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let run = RunDir::new(&root);
        assert!(run.segments().is_err(), "no logs directory");
        let first = run.next_segment().unwrap();
        assert!(first.ends_with("logs/seg-0000.mcap"));
        assert!(run.segments().is_err(), "no segment yet");
        std::fs::write(&first, b"").unwrap();
        let second = run.next_segment().unwrap();
        assert!(second.ends_with("logs/seg-0001.mcap"));
        std::fs::write(&second, b"").unwrap();
        std::fs::write(run.logs().join("notes.txt"), b"").unwrap();
        assert_eq!(run.segments().unwrap(), [first, second]);
        assert!(RunDir::existing(&root).is_err(), "no config.toml");
        let lock = run.lock().unwrap();
        assert!(run.lock().is_err(), "locked");
        drop(lock);
        assert!(run.lock().is_ok());
        std::fs::remove_dir_all(&root).unwrap();
    }
}
