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

/// Shorthand: an `anyhow::Error` carrying [`BadInput`].
pub fn bad_input(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInput(msg.into()))
}

/// Exit code for an error: 2 when any error in the chain is bad input ([`BadInput`], or a
/// learning library's error that says so, such as a missing or corrupt dataset or encoder
/// file), else 1.
pub fn exit_code(err: &anyhow::Error) -> i32 {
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
    }
}
