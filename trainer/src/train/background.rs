//! The collector behind a handle: it steps either on the caller's thread or on a thread of its
//! own (the overlapped schedule), and the handle's types admit only those two states. The
//! collector lives behind a mutex that its thread takes for one step at a time, so stopping the
//! thread (after the step in progress) hands it back at rest, ready for a checkpoint.

use super::collector::Collector;
use crate::rl::shared_td3::Policy;
use crossbeam::channel::{Receiver, Sender, unbounded};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The collector, at rest or stepping on its own thread.
pub struct CollectorHandle {
    collector: Arc<Mutex<Collector>>,
    running: Option<Running>,
}

/// A collector thread: it steps until its epoch is over, a step fails, or it is told to stop.
struct Running {
    thread: JoinHandle<Ended>,
    stop: Sender<()>,
    steps: Receiver<usize>,
}

/// How a collector thread ended.
pub struct Ended {
    /// The thread's wall time.
    pub busy: Duration,
    /// The error of a failed step (the collector is as it was before that step).
    pub result: anyhow::Result<()>,
}

/// What the collector thread reported since the last look.
#[derive(Default)]
pub struct Polled {
    /// Transitions staged.
    pub transitions: u64,
    /// Set when the thread ended (it is joined: the collector is at rest).
    pub ended: Option<Ended>,
}

impl CollectorHandle {
    pub fn new(collector: Collector) -> Self {
        Self {
            collector: Arc::new(Mutex::new(collector)),
            running: None,
        }
    }

    pub fn is_running(&self) -> bool {
        self.running.is_some()
    }

    /// Starts stepping the epoch on a thread with `policy` (nothing when already running).
    pub fn start(&mut self, policy: &Policy) {
        if self.running.is_some() {
            return;
        }
        let collector = self.collector.clone();
        let policy = policy.clone();
        let (stop, stop_rx) = unbounded::<()>();
        let (steps_tx, steps) = unbounded::<usize>();
        let thread = std::thread::Builder::new()
            .name("collector".into())
            .spawn(move || {
                let t = Instant::now();
                let result = loop {
                    if stop_rx.try_recv().is_ok() {
                        break Ok(());
                    }
                    let mut c = collector.lock().unwrap_or_else(PoisonError::into_inner);
                    if c.finished() {
                        break Ok(());
                    }
                    match c.step(&policy) {
                        Ok(k) => {
                            let _ = steps_tx.send(k);
                        }
                        Err(e) => break Err(e),
                    }
                };
                Ended {
                    busy: t.elapsed(),
                    result,
                }
            })
            .expect("spawning the collector thread");
        self.running = Some(Running {
            thread,
            stop,
            steps,
        });
    }

    /// The thread's step reports, waiting up to `wait` for the first; joins a thread that has
    /// ended. Nothing when the collector is at rest.
    pub fn poll(&mut self, wait: Duration) -> Polled {
        let Some(r) = &self.running else {
            return Polled::default();
        };
        let mut transitions = 0;
        if wait > Duration::ZERO
            && let Ok(k) = r.steps.recv_timeout(wait)
        {
            transitions += k as u64;
        }
        transitions += r.steps.try_iter().map(|k| k as u64).sum::<u64>();
        let mut polled = if r.thread.is_finished() {
            self.stop()
        } else {
            Polled::default()
        };
        polled.transitions += transitions;
        polled
    }

    /// Stops the thread after its current step and joins it. Nothing when at rest.
    pub fn stop(&mut self) -> Polled {
        let Some(r) = self.running.take() else {
            return Polled::default();
        };
        let _ = r.stop.send(());
        let ended = r.thread.join().expect("the collector thread panicked");
        Polled {
            transitions: r.steps.try_iter().map(|k| k as u64).sum(),
            ended: Some(ended),
        }
    }

    /// The collector at rest: a running thread is stopped first (its report is returned).
    pub fn at_rest(&mut self) -> (Polled, MutexGuard<'_, Collector>) {
        let polled = self.stop();
        let c = self
            .collector
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        (polled, c)
    }
}
