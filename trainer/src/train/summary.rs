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
    /// Transitions in the replay.
    pub transitions: u64,
    /// Transitions of the epoch in progress, collected and kept in the checkpoint, that enter
    /// the replay when the epoch ends (0 when the segment ended between epochs).
    #[serde(default)]
    pub staged_transitions: u64,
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
        let staged = match self.staged_transitions {
            0 => String::new(),
            n => format!(
                " and {n} of epoch {} collected so far (kept in the checkpoint)",
                self.epochs_collected
            ),
        };
        let next = match self.status {
            Ending::Finished => String::new(),
            _ => format!("; continue with `trainer resume {}`", self.run_dir),
        };
        format!(
            "{}: {} epochs, {} iterations, {} transitions in the replay{staged}; checkpoint {}{next}",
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

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(status: Ending, staged: u64) -> Summary {
        Summary {
            status,
            run_dir: "runs/a".into(),
            checkpoint: "runs/a/checkpoints/228".into(),
            variant: "shared-td3".into(),
            mode: "synchronous".into(),
            epochs_collected: 0,
            iterations: 0,
            transitions: 0,
            staged_transitions: staged,
            last_landing_success_rate: None,
            last_inspection_success_rate: None,
            collect_transitions_per_s: None,
            update_iterations_per_s: None,
            parameters_crc32: 0,
            replay_crc32: 0,
            segment: "runs/a/logs/seg-0000.mcap".into(),
        }
    }

    /// A stop mid-collection counts what the checkpoint keeps and says how to go on.
    #[test]
    fn a_stop_mid_collection_counts_the_staged_transitions() {
        assert_eq!(
            summary(Ending::Stopped, 228).line(),
            "stopped: 0 epochs, 0 iterations, 0 transitions in the replay and 228 of epoch 0 \
             collected so far (kept in the checkpoint); checkpoint runs/a/checkpoints/228; \
             continue with `trainer resume runs/a`"
        );
        assert_eq!(
            summary(Ending::Finished, 0).line(),
            "finished: 0 epochs, 0 iterations, 0 transitions in the replay; checkpoint \
             runs/a/checkpoints/228"
        );
    }
}
