//! When the run writes checkpoints, and which one it resumes from.
//!
//! Periodic checkpoints come every `checkpoint.every_iterations` learner iterations and every
//! `checkpoint.every_minutes` of wall time; the store keeps the newest `checkpoint.keep_last`.
//! A resume takes the newest valid checkpoint and moves the corrupt newer ones aside.

use super::config::CheckpointConfig;
use super::run_dir::RunDir;
use crate::checkpoint::{Loaded, Store};
use crate::error::bad_input;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The run's checkpoint store and the newest checkpoint of this process.
pub struct Checkpoints {
    root: PathBuf,
    store: Store,
    cfg: CheckpointConfig,
    /// The newest checkpoint written or resumed from: its step and directory.
    last: Option<(u64, PathBuf)>,
    /// When, and at which learner iteration, the last checkpoint was attempted.
    last_time: Instant,
    last_iteration: u64,
}

impl Checkpoints {
    /// Opens the run's store, recovering what a crash mid-write left behind.
    pub fn open(run: &RunDir, cfg: CheckpointConfig) -> anyhow::Result<Self> {
        let store = run.store();
        for note in store.recover()? {
            tracing::warn!("checkpoints: {note}");
        }
        Ok(Self {
            root: run.checkpoints(),
            store,
            cfg,
            last: None,
            last_time: Instant::now(),
            last_iteration: 0,
        })
    }

    /// The newest valid checkpoint, if any. Corrupt ones are skipped with a warning and, since
    /// they are newer, moved aside so that retention (which keeps the newest steps) can never
    /// delete a good checkpoint in their favour. Bad input when every checkpoint is corrupt.
    pub fn newest_valid(&mut self) -> anyhow::Result<Option<Loaded>> {
        let (loaded, skipped) = self.store.load_newest_valid();
        for e in &skipped {
            tracing::warn!("skipping checkpoint: {e}");
        }
        let Some(l) = loaded else {
            return match skipped.first() {
                None => Ok(None),
                Some(newest) => Err(bad_input(format!(
                    "{}: no valid checkpoint ({} skipped, newest: {newest})",
                    self.root.display(),
                    skipped.len(),
                ))),
            };
        };
        tracing::info!("resuming from {}", l.dir.display());
        for e in &skipped {
            if let Some(step) = e.dir().file_name().and_then(|n| n.to_str()?.parse().ok()) {
                match self.store.quarantine(step) {
                    Ok(to) => tracing::warn!("moved the bad checkpoint to {}", to.display()),
                    Err(err) => tracing::warn!("{err:#}"),
                }
            }
        }
        Ok(Some(l))
    }

    /// Marks `loaded`, restored at learner iteration `iteration`, as the newest checkpoint.
    pub fn resumed(&mut self, loaded: &Loaded, iteration: u64) {
        self.last = Some((loaded.step, loaded.dir.clone()));
        self.last_iteration = iteration;
    }

    /// The newest good checkpoint's directory.
    pub fn last_dir(&self) -> Option<&Path> {
        self.last.as_ref().map(|(_, d)| d.as_path())
    }

    /// Whether a periodic checkpoint is due at learner iteration `iteration`.
    pub fn due(&self, iteration: u64) -> bool {
        let c = &self.cfg;
        let by_iterations = c.every_iterations > 0
            && iteration > 0
            && iteration.is_multiple_of(c.every_iterations)
            && iteration != self.last_iteration;
        let by_time = c.every_minutes > 0.0
            && self.last_time.elapsed().as_secs_f64() >= 60.0 * c.every_minutes;
        by_iterations || by_time
    }

    /// The checkpoint of `step` already exists (nothing changed since): counts as written now.
    pub fn existing(&mut self, step: u64, iteration: u64) -> Option<PathBuf> {
        let dir = self.last.as_ref().filter(|(s, _)| *s == step)?.1.clone();
        self.attempted(iteration);
        Some(dir)
    }

    /// A checkpoint attempt at learner iteration `iteration` (the periodic clocks restart).
    pub fn attempted(&mut self, iteration: u64) {
        self.last_time = Instant::now();
        self.last_iteration = iteration;
    }

    /// Writes checkpoint `step` of learner iteration `iteration`, then prunes old ones.
    pub fn write(
        &mut self,
        step: u64,
        iteration: u64,
        files: &[(String, Vec<u8>)],
    ) -> anyhow::Result<Written> {
        let t = Instant::now();
        let refs: Vec<(&str, &[u8])> = files
            .iter()
            .map(|(n, b)| (n.as_str(), b.as_slice()))
            .collect();
        let dir = self.store.write(step, &refs)?;
        let seconds = t.elapsed();
        let pruned = self.store.prune(self.cfg.keep_last)?;
        self.last = Some((step, dir.clone()));
        self.attempted(iteration);
        let bytes = files.iter().map(|(_, b)| b.len() as u64).sum::<u64>();
        tracing::info!(
            "checkpoint {} ({:.1} MB, {:.2} s{})",
            dir.display(),
            bytes as f64 / 1e6,
            seconds.as_secs_f64(),
            if pruned.is_empty() {
                String::new()
            } else {
                format!(", pruned {pruned:?}")
            }
        );
        Ok(Written {
            dir,
            bytes,
            seconds,
        })
    }
}

/// A checkpoint just written: where, how many bytes, and how long the write took (files,
/// fsyncs, renames; pruning apart).
#[derive(Clone, Debug)]
pub struct Written {
    pub dir: PathBuf,
    pub bytes: u64,
    pub seconds: std::time::Duration,
}
