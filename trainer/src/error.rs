//! Error classes and their exit codes.

use crate::perception::PerceptionError;
use std::fmt;

/// Bad input from the user: a config file, a field, an argument or a file on disk.
/// Maps to exit code 2. Everything else is an internal failure (exit code 1).
#[derive(Debug)]
pub struct BadInput(pub String);

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// The exit code of a training run stopped for requeue: SIGUSR1 (a batch system's warning
/// that the job's time is nearly up) or the job's end time near, a checkpoint written
/// (`EX_TEMPFAIL` of sysexits.h: try again later). A job script requeues the job on it.
pub const EXIT_REQUEUE: i32 = 75;

/// A training run stopped for requeue: its checkpoint is written; continue it with
/// `trainer resume`. Maps to [`EXIT_REQUEUE`].
#[derive(Debug)]
pub struct StoppedForRequeue(pub String);

impl fmt::Display for StoppedForRequeue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for StoppedForRequeue {}

/// Shorthand: an `anyhow::Error` carrying [`BadInput`].
pub fn bad_input(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInput(msg.into()))
}

/// Exit code for an error: [`EXIT_REQUEUE`] (75) for a run [`StoppedForRequeue`]; 2 when any
/// error in the chain is bad input ([`BadInput`], or a learning library's error that says so,
/// such as a missing or corrupt dataset or encoder file); else 1.
pub fn exit_code(err: &anyhow::Error) -> i32 {
    if err.downcast_ref::<StoppedForRequeue>().is_some() {
        return EXIT_REQUEUE;
    }
    let bad = |e: &(dyn std::error::Error + 'static)| {
        e.downcast_ref::<BadInput>().is_some()
            || e.downcast_ref::<PerceptionError>()
                .is_some_and(PerceptionError::is_bad_input)
    };
    if err.chain().any(bad) { 2 } else { 1 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;
    use std::path::PathBuf;

    #[test]
    fn bad_input_anywhere_in_the_chain_exits_2() {
        assert_eq!(exit_code(&bad_input("no such field")), 2);
        assert_eq!(exit_code(&anyhow::anyhow!("disk on fire")), 1);
        let dataset = PerceptionError::Dataset {
            path: PathBuf::from("d/manifest.json"),
            reason: "missing".into(),
        };
        let wrapped = Err::<(), _>(dataset)
            .context("opening the dataset")
            .unwrap_err();
        assert_eq!(exit_code(&wrapped), 2);
        let internal = anyhow::Error::new(PerceptionError::LoaderStopped);
        assert_eq!(exit_code(&internal), 1);
        let requeue = anyhow::Error::new(StoppedForRequeue("checkpoint 10".into()));
        assert_eq!(exit_code(&requeue), 75);
    }
}
