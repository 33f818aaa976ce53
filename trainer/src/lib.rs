//! # trainer
//!
//! The wingman training server as a library, in layers (ARCHITECTURE.md; `scripts/check-layers`
//! enforces them):
//! - the learning libraries: [`rl`] (Shared-TD3, the sequence replay) and [`perception`] (the
//!   CM-SVAE, its dataset, the frozen encoder), with [`checkpoint`], [`fsio`], [`stats`]
//!   and [`records`] below them;
//! - the training server [`train`] and the evaluation [`protocol`], on top of them, with
//!   [`config`], [`mcaplog`], [`metrics`], [`curves`], [`progress`] and [`output`];
//! - the commands ([`commands`]), and the CLI layer ([`cli`]) that alone knows clap.
//!
//! Only this crate knows burn.

pub mod checkpoint;
pub mod cli;
pub mod commands;
pub mod compare;
pub mod config;
pub mod curves;
pub mod error;
pub mod evaluation;
pub mod fsio;
pub mod logging;
pub mod mcaplog;
pub mod metrics;
pub mod modbytes;
pub mod output;
pub mod perception;
pub mod plot;
pub mod progress;
pub mod protocol;
pub mod records;
pub mod rl;
pub mod stats;
pub mod sweep;
pub mod train;
