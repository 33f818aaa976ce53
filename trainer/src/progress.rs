//! Progress of long jobs: an indicatif bar when stderr is a terminal, else a plain tracing line
//! every [`LOG_EVERY`] while the job runs (a job done sooner prints none: whoever runs it
//! reports its result in one line).

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::LazyLock;
use std::time::{Duration, Instant};

/// How often a job's position is logged when stderr is not a terminal.
pub const LOG_EVERY: Duration = Duration::from_secs(30);

/// All bars share one terminal area, so several can run at once (e.g. collection and updates).
static BARS: LazyLock<MultiProgress> = LazyLock::new(MultiProgress::new);

pub struct Progress {
    bar: Option<ProgressBar>,
    label: String,
    total: u64,
    /// The last position set, and when it was last logged.
    done: u64,
    logged: Instant,
    /// Whether the rate (units per second) means something to show.
    rate: bool,
    start: Instant,
    /// The units already done when this process took the job up (a resumed run): rates count
    /// only what this process does.
    base: u64,
}

impl Progress {
    /// A job of `total` units, shown with its rate.
    pub fn new(label: &str, total: u64) -> Self {
        Self::with_rate(label, total, true)
    }

    fn with_rate(label: &str, total: u64, rate: bool) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = BARS.add(ProgressBar::new(total));
            let template = if rate {
                "{msg} [{elapsed_precise}] {bar:40} {pos}/{len} ({rate}, eta {eta})"
            } else {
                "{msg} [{elapsed_precise}] {bar:40} {pos}/{len} (eta {eta})"
            };
            // One decimal, as the log lines write it (indicatif's own `per_sec` has four).
            let per_sec = |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{:.1}/s", s.per_sec());
            };
            b.set_style(
                ProgressStyle::with_template(template)
                    .expect("valid template")
                    .with_key("rate", per_sec),
            );
            b.set_message(label.to_string());
            b
        });
        let now = Instant::now();
        Self {
            bar,
            label: label.into(),
            total,
            done: 0,
            logged: now,
            rate,
            start: now,
            base: 0,
        }
    }

    /// A job counted in units too coarse for a rate (a run's epochs), of which `done` were
    /// finished earlier (a resumed run): it starts there.
    pub fn resumed(label: &str, total: u64, done: u64) -> Self {
        let mut p = Self::with_rate(label, total, false);
        p.base = done;
        p.done = done;
        p.set(done);
        if let Some(b) = &p.bar {
            b.reset_eta();
        }
        p
    }

    /// Sets the number of finished units.
    pub fn set(&mut self, done: u64) {
        let advanced = done > self.done;
        self.done = done;
        match &self.bar {
            Some(b) => b.set_position(done),
            None if advanced && self.logged.elapsed() >= LOG_EVERY => {
                self.logged = Instant::now();
                let secs = self.start.elapsed().as_secs_f64();
                if self.rate && done > self.base && secs > 0.0 {
                    let rate = (done - self.base) as f64 / secs;
                    tracing::info!("{}: {done}/{} ({rate:.1}/s)", self.label, self.total);
                } else {
                    tracing::info!("{}: {done}/{}", self.label, self.total);
                }
            }
            None => {}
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
