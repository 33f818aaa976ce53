//! What a run segment reports when it ends (`trainer train` and `trainer resume` print it).

use serde::{Deserialize, Serialize};

/// Why the loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Ending {
    Finished,
    /// SIGINT or SIGTERM.
    Stopped,
    /// SIGUSR1, or the batch job's end time near: stopped for requeue (exit code 75).
    Requeue,
}

/// The figures of a run segment's end (`--json`, and the run directory's `summary.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub status: Ending,
    pub run_dir: String,
    pub checkpoint: String,
    pub variant: String,
    pub mode: String,
    pub epochs_collected: u64,
    pub iterations: u64,
    pub transitions: u64,
    pub last_landing_success_rate: Option<f64>,
    pub last_inspection_success_rate: Option<f64>,
    /// Medians ([`crate::stats::median`]) of the epochs' and update windows' measured rates,
    /// as `trainer report` computes them from the curves.
    pub collect_transitions_per_s: Option<f64>,
    pub update_iterations_per_s: Option<f64>,
    pub parameters_crc32: u32,
    pub replay_crc32: u32,
    pub segment: String,
}

impl Summary {
    /// A segment stopped for requeue as [`crate::error::StoppedForRequeue`] (exit code 75),
    /// after its summary is reported; `Ok` for every other ending.
    pub fn requeue_as_error(&self) -> anyhow::Result<()> {
        if self.status == Ending::Requeue {
            return Err(anyhow::Error::new(crate::error::StoppedForRequeue(
                format!(
                    "stopped for requeue: continue with `trainer resume {}`",
                    self.run_dir
                ),
            )));
        }
        Ok(())
    }

    /// The one-line account for people.
    pub fn line(&self) -> String {
        format!(
            "{}: {} epochs, {} iterations, {} transitions; checkpoint {}",
            match self.status {
                Ending::Finished => "finished",
                Ending::Stopped => "stopped",
                Ending::Requeue => "stopped for requeue",
            },
            self.epochs_collected,
            self.iterations,
            self.transitions,
            self.checkpoint
        )
    }
}
