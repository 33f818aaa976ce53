//! Progress of long jobs: an indicatif bar when stderr is a terminal, plain tracing lines
//! (every 10 %) otherwise.

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::LazyLock;
use std::time::Instant;

/// All bars share one terminal area, so several can run at once (e.g. collection and updates).
static BARS: LazyLock<MultiProgress> = LazyLock::new(MultiProgress::new);

pub struct Progress {
    bar: Option<ProgressBar>,
    label: String,
    total: u64,
    next_report: u64,
    start: Instant,
    /// The units already done when this process took the job up (a resumed run): rates count
    /// only what this process does.
    base: u64,
}

impl Progress {
    pub fn new(label: &str, total: u64) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = BARS.add(ProgressBar::new(total));
            b.set_style(
                ProgressStyle::with_template(
                    "{msg} [{elapsed_precise}] {bar:40} {pos}/{len} ({per_sec}, eta {eta})",
                )
                .expect("valid template"),
            );
            b.set_message(label.to_string());
            b
        });
        Self {
            bar,
            label: label.into(),
            total,
            next_report: total.div_ceil(10),
            start: Instant::now(),
            base: 0,
        }
    }

    /// A bar for a job of which `done` units were finished earlier (a resumed run): it starts
    /// there, and its rate counts only the units done from now on.
    pub fn resumed(label: &str, total: u64, done: u64) -> Self {
        let mut p = Self::new(label, total);
        p.base = done;
        p.set(done);
        if let Some(b) = &p.bar {
            b.reset_eta();
        }
        p
    }

    /// Sets the number of finished units.
    pub fn set(&mut self, done: u64) {
        match &self.bar {
            Some(b) => b.set_position(done),
            None => {
                if done >= self.next_report || done == self.total {
                    let secs = self.start.elapsed().as_secs_f64();
                    if done > self.base && secs > 0.0 {
                        let rate = (done - self.base) as f64 / secs;
                        tracing::info!("{}: {done}/{} ({rate:.1}/s)", self.label, self.total);
                    } else {
                        tracing::info!("{}: {done}/{}", self.label, self.total);
                    }
                    self.next_report = done + self.total.div_ceil(10);
                }
            }
        }
    }

    pub fn finish(self) {
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
    }
}

/// A [`Progress`] that several threads advance (a flight's pilot seeds, both flights at once).
pub struct Shared(std::sync::Mutex<Progress>);

impl Shared {
    pub fn new(label: &str, total: u64) -> Self {
        Self(std::sync::Mutex::new(Progress::new(label, total)))
    }

    pub fn set(&self, done: u64) {
        if let Ok(mut p) = self.0.lock() {
            p.set(done)
        }
    }

    pub fn finish(self) {
        if let Ok(p) = self.0.into_inner() {
            p.finish();
        }
    }
}
