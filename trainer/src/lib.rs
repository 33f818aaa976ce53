//! # trainer
//!
//! The wingman training server as a library: the CLI layer (`cli`), the validation protocol
//! (`baseline`), benchmarks (`bench`) and, as issues land, the learners, perception and the
//! training loop. Only this crate knows burn; only its CLI layer knows files and clap.

pub mod baseline;
pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod config;
pub mod error;
pub mod eval;
pub mod fsio;
pub mod logging;
pub mod mcaplog;
pub mod output;
pub mod perception;
pub mod perception_cmd;
pub mod progress;
pub mod records;
pub mod render_cmd;
pub mod report;
pub mod rl;
pub mod train;
