//! Why a perception operation failed. Files that are not what they should be (a dataset or an
//! exported encoder that is missing, unreadable or corrupt, a run without a valid checkpoint, a
//! run directory made with another config) and a device this build lacks are the user's input
//! ([`PerceptionError::is_bad_input`]); everything else is an internal failure.

use std::path::PathBuf;

use crate::checkpoint::CheckpointError;

#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    /// A dataset file that is missing, unreadable, or not what its manifest says.
    #[error("dataset {path}: {reason}")]
    Dataset { path: PathBuf, reason: String },
    /// An exported encoder file that is missing, unreadable or does not fit its metadata.
    #[error("encoder {path}: {reason}")]
    Encoder { path: PathBuf, reason: String },
    /// Checkpoints exist but none verifies.
    #[error("{dir}: no valid checkpoint ({skipped} skipped, newest: {newest})")]
    NoValidCheckpoint {
        dir: PathBuf,
        skipped: usize,
        newest: CheckpointError,
    },
    /// A checkpoint that could not be written, or a verified one that does not fit the model.
    #[error("checkpoint {file}: {reason}")]
    CheckpointFile { file: String, reason: String },
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// Writing an output file (a shard, a manifest, the grid, the exported encoder) failed.
    #[error("writing {path}: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error(transparent)]
    Render(#[from] renderer::RenderError),
    /// The renderer's two modes disagree where they must not.
    #[error("renderer: {0}")]
    Renderer(String),
    /// Camera images or output rows the encoder cannot take.
    #[error("encoder input: {0}")]
    Input(String),
    /// A perception run directory that cannot be used: not creatable, or made with another
    /// config.
    #[error("run directory {path}: {reason}")]
    RunDir { path: PathBuf, reason: String },
    /// A burn device this build cannot give.
    #[error("{0}")]
    Device(String),
    /// Writing the run's MCAP log failed.
    #[error("log {path}: {reason}")]
    Log { path: PathBuf, reason: String },
    /// The training loss is no longer a finite number.
    #[error("the loss is {loss} at step {step}")]
    Diverged { step: u64, loss: f32 },
    /// The dataset loader's thread stopped without a batch.
    #[error("the loader thread stopped")]
    LoaderStopped,
}

impl PerceptionError {
    /// Whether the error is about the user's input (exit code 2) rather than an internal failure.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            Self::Dataset { .. }
                | Self::Encoder { .. }
                | Self::NoValidCheckpoint { .. }
                | Self::RunDir { .. }
                | Self::Device(_)
        )
    }
}

pub type Result<T> = std::result::Result<T, PerceptionError>;
