//! Benchmarks behind `trainer bench ...`. Each prints human-readable figures on stderr and,
//! with `--json`, one JSON object as its last stdout line.

pub mod encode;
pub mod env;
pub mod render;
pub mod update;
