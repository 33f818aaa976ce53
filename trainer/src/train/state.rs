//! The training state between two steps, and its checkpoint: every network, target and Adam
//! state with the target-noise RNG (the learner), the acting policy's snapshot, the sequence
//! replay with its sampling RNG, the collector's epoch (observations, windows, OU state and
//! RNG, staged transitions, epoch stats) with the vector env's snapshot, and the schedule's
//! counters. Nothing random lives outside it, so a run restored from a checkpoint continues
//! exactly as the uninterrupted run would have, on any thread count.

use super::collector::Collector;
use super::config::TrainConfig;
use crate::checkpoint::Loaded;
use crate::rl::replay::SequenceReplay;
use crate::rl::shared_td3::{Policy, SharedTd3};
use anyhow::Context;
use burn::prelude::Device;
use serde::{Deserialize, Serialize};

const COUNTERS_FILE: &str = "state.json";
const REPLAY_FILE: &str = "replay.bin";
const COLLECTOR_FILE: &str = "collector.bin";
/// The layout of the binary files of a checkpoint (the collector's observations, the staged
/// records), in `state.json`: a checkpoint of another layout is refused before it is decoded.
/// 1: the critic state with the pilot's goal estimate; 0 (no field): before it.
pub const CHECKPOINT_LAYOUT: u32 = 1;

/// Counters of the schedule (a checkpoint's `state.json`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// The epoch the collector is on (or last finished).
    pub epoch: u64,
    /// The collector's epoch has finished and its transitions are in the replay.
    pub closed: bool,
    /// Iterations of the current update phase, and how many are done.
    pub budget: u64,
    pub done: u64,
    /// Transitions moved into the replay.
    pub total_transitions: u64,
    /// The fraction of an iteration owed after the last epoch (`update_to_data` not integral).
    #[serde(default)]
    pub budget_carry: f64,
    /// The [`CHECKPOINT_LAYOUT`] it was written with (a fresh run's: the current one).
    #[serde(default)]
    pub layout: u32,
}

impl Counters {
    /// Epochs whose transitions are in the replay.
    pub fn epochs_collected(&self) -> u64 {
        self.epoch + u64::from(self.closed)
    }

    /// The counters of a fresh run, in the current layout.
    pub fn fresh() -> Self {
        Self {
            layout: CHECKPOINT_LAYOUT,
            ..Self::default()
        }
    }

    /// Refuses the counters of a checkpoint whose binary files another layout wrote.
    pub fn check_layout(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.layout == CHECKPOINT_LAYOUT,
            "{COUNTERS_FILE}: the checkpoint's layout is {} and this build reads {CHECKPOINT_LAYOUT}: \
             it was written by another version of trainer; resume it with that version",
            self.layout
        );
        Ok(())
    }

    /// Whether iterations of the current update phase remain.
    pub fn updating(&self) -> bool {
        self.done < self.budget
    }
}

/// The state apart from the collector (which a [`super::background::CollectorHandle`] owns).
pub struct State {
    pub learner: SharedTd3,
    /// The policy the collector acts with: a snapshot of the learner's, taken at an epoch
    /// boundary.
    pub policy: Policy,
    pub replay: SequenceReplay,
    pub counters: Counters,
}

impl State {
    /// The fresh state of `cfg`'s run, the learner on `device`.
    pub fn new(cfg: &TrainConfig, device: &Device) -> Self {
        let lc = cfg.learner_config();
        let replay =
            SequenceReplay::new(lc.replay_config(cfg.env.num_envs, cfg.replay.capacity_per_stream));
        let learner = SharedTd3::new(lc, device);
        let policy = learner.policy();
        Self {
            learner,
            policy,
            replay,
            counters: Counters::fresh(),
        }
    }

    /// The run's progress, a checkpoint's step: transitions collected (staged ones included)
    /// plus learner iterations, so it grows with every step.
    pub fn progress_step(&self, collector: &Collector) -> u64 {
        let staged = collector.state.staged.len() as u64;
        self.counters.total_transitions + staged + self.learner.iteration()
    }

    /// A checkpoint's files: this state and the collector's, by file name.
    pub fn checkpoint_files(
        &self,
        collector: &Collector,
    ) -> anyhow::Result<Vec<(String, Vec<u8>)>> {
        let mut files = self.learner.state_files()?;
        files.extend(self.policy.state_files()?);
        files.push((REPLAY_FILE.into(), self.replay.to_bytes()));
        files.push((COLLECTOR_FILE.into(), collector.to_bytes()?));
        files.push((
            COUNTERS_FILE.into(),
            serde_json::to_vec_pretty(&self.counters)?,
        ));
        Ok(files)
    }

    /// Restores this state and the collector's from `checkpoint` (written for `cfg`'s run).
    pub fn restore(
        &mut self,
        cfg: &TrainConfig,
        checkpoint: &Loaded,
        collector: &mut Collector,
    ) -> anyhow::Result<()> {
        let get = |name: &str| checkpoint.file(name);
        self.counters = serde_json::from_slice(get(COUNTERS_FILE)?).context(COUNTERS_FILE)?;
        self.counters.check_layout()?;
        self.learner.load_state_files(get)?;
        self.policy.load_state_files(get)?;
        self.replay = SequenceReplay::from_bytes(get(REPLAY_FILE)?)
            .map_err(|e| anyhow::anyhow!("{REPLAY_FILE}: {e}"))?;
        anyhow::ensure!(
            self.replay.config()
                == &cfg
                    .learner_config()
                    .replay_config(cfg.env.num_envs, cfg.replay.capacity_per_stream),
            "{REPLAY_FILE} was written with another replay layout"
        );
        collector.restore(get(COLLECTOR_FILE)?)
    }

    /// CRC-32s of the learner's parameter values and of the replay: two runs that agree on
    /// both computed the same thing.
    pub fn crcs(&self) -> (u32, u32) {
        let bytes: Vec<u8> = self
            .learner
            .parameters()
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        (
            crc32fast::hash(&bytes),
            crc32fast::hash(&self.replay.to_bytes()),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checkpoint_of_another_layout_is_refused_by_its_counters() {
        assert!(Counters::fresh().check_layout().is_ok());
        // A state.json from before the layout number has none: layout 0.
        let old: Counters = serde_json::from_str(
            r#"{"epoch": 3, "closed": false, "budget": 10, "done": 4, "total_transitions": 99}"#,
        )
        .unwrap();
        let err = old.check_layout().unwrap_err().to_string();
        assert!(
            err.contains("state.json") && err.contains("layout is 0"),
            "{err}"
        );
    }
}
