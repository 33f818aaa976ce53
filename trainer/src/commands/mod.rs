//! The commands behind `trainer`'s subcommands, one module each. Each takes resolved, typed
//! inputs from the CLI layer (`crate::cli`), prints human-readable text on stderr and, with
//! `--json`, one JSON object as its last stdout line. No other module imports a command.

pub mod baseline;
pub mod bench;
pub mod compare;
pub mod eval;
pub mod perception;
pub mod render;
pub mod report;
pub mod sweep;
pub mod train;
