//! What a run segment reports when it ends (`trainer train` and `trainer resume` print it).

use serde::Serialize;

/// Why the loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Ending {
    Finished,
    Stopped,
}

/// The figures of a run segment's end (`--json`).
#[derive(Debug, Serialize)]
pub struct Summary {
    pub status: Ending,
    pub run_dir: String,
    pub checkpoint: String,
    pub variant: &'static str,
    pub mode: &'static str,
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
    /// The one-line account for people.
    pub fn line(&self) -> String {
        format!(
            "{}: {} epochs, {} iterations, {} transitions; checkpoint {}",
            match self.status {
                Ending::Finished => "finished",
                Ending::Stopped => "stopped",
            },
            self.epochs_collected,
            self.iterations,
            self.transitions,
            self.checkpoint
        )
    }
}
