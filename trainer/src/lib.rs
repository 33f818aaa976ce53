//! # trainer
//!
//! The wingman training server as a library, in tiers (ARCHITECTURE.md, "Layers";
//! `tests/layers.rs` enforces them), from the bottom up:
//! - the foundation: [`fsio`], [`stats`], [`modbytes`], [`checkpoint`], [`mcaplog`],
//!   [`progress`];
//! - the learning libraries: [`rl`] (Shared-TD3, the sequence replay), then [`perception`] (the
//!   CM-SVAE, its dataset, the frozen encoder, a perception run);
//! - the application: [`error`], [`output`], [`logging`], [`plot`] and the evaluation
//!   [`protocol`]; [`config`], [`metrics`] and [`records`]; the policy runtime [`runtime`];
//!   the views of a flight [`viz`] (recordings, the live view, pictures); [`evaluation`]; the training server [`train`]; the readers of runs, [`assistant`] and
//!   [`curves`]; [`sweep`]; [`compare`];
//! - the commands ([`commands`]), and the CLI layer ([`cli`]) that alone knows clap.
//!
//! Only this crate knows burn and Foxglove.

pub mod assistant;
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
pub mod runtime;
pub mod stats;
pub mod sweep;
pub mod train;
pub mod viz;
