//! The run's progress: the run, collection and update bars (indicatif on a terminal, tracing
//! lines otherwise, see [`crate::progress`]).

use super::config::RunConfig;
use crate::progress::Progress;

/// The run bar counts learner iterations (`run.max_iterations`) or else epochs (`run.epochs`).
struct RunBar {
    bar: Progress,
    by_iterations: bool,
    at: u64,
}

#[derive(Default)]
pub struct Bars {
    run: Option<RunBar>,
    collect: Option<Progress>,
    collected: u64,
    update: Option<Progress>,
    updated: u64,
    update_total: u64,
}

impl Bars {
    /// The run bar, at `iterations` learner iterations and `epochs` collected epochs.
    pub fn begin_run(&mut self, cfg: &RunConfig, iterations: u64, epochs: u64) {
        let (label, total, by_iterations, at) = if cfg.max_iterations > 0 {
            ("run (iterations)", cfg.max_iterations, true, iterations)
        } else if cfg.epochs > 0 {
            ("run (epochs)", cfg.epochs, false, epochs)
        } else {
            self.run = None;
            return;
        };
        let bar = Progress::resumed(label, total, at);
        self.run = Some(RunBar {
            bar,
            by_iterations,
            at,
        });
    }

    /// Moves the run bar to `iterations` or `epochs`, whichever it counts (a position is
    /// reported once, when the bar reaches it).
    pub fn run_at(&mut self, iterations: u64, epochs: u64) {
        if let Some(r) = &mut self.run {
            let at = if r.by_iterations { iterations } else { epochs };
            if at != r.at {
                r.at = at;
                r.bar.set(at);
            }
        }
    }

    pub fn begin_collection(&mut self, max: u64, epoch: u64) {
        if let Some(b) = self.collect.take() {
            b.finish();
        }
        self.collected = 0;
        self.collect = Some(Progress::new(&format!("epoch {epoch} collect"), max));
    }

    /// The collection's epoch is over: its bar goes (the epoch's line reports it).
    pub fn end_collection(&mut self) {
        if let Some(b) = self.collect.take() {
            b.finish();
        }
    }

    pub fn collected(&mut self, transitions: u64) {
        self.collected += transitions;
        if let Some(b) = &mut self.collect {
            b.set(self.collected);
        }
    }

    pub fn begin_updates(&mut self, budget: u64, epoch: u64) {
        if let Some(b) = self.update.take() {
            b.finish();
        }
        self.updated = 0;
        self.update_total = budget;
        if budget > 0 {
            self.update = Some(Progress::new(&format!("epoch {epoch} updates"), budget));
        }
    }

    /// One more update iteration; the phase's bar goes once its budget is done (the epoch's
    /// next line reports it), so that a finished phase does not stand beside the next one.
    pub fn updated(&mut self) {
        self.updated += 1;
        if let Some(b) = &mut self.update {
            b.set(self.updated);
        }
        if self.updated >= self.update_total
            && let Some(b) = self.update.take()
        {
            b.finish();
        }
    }

    pub fn clear(&mut self) {
        let run = self.run.take().map(|r| r.bar);
        for b in [self.collect.take(), self.update.take(), run]
            .into_iter()
            .flatten()
        {
            b.finish();
        }
    }
}
