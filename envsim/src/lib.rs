//! # envsim
//!
//! The UAV shared-autonomy multi-task environment of the paper "From Novice to Skilled"
//! (its Policy module section and appendix B, Policy Module Training): scenes of platforms, missions of inspection and landing tasks, a flight
//! controller on rapier3d, the parametric simulated pilot, the paper's costs, and a vectorised
//! environment with snapshot/restore. It knows nothing of burn, wgpu or MCAP.
//!
//! Entry points: [`VecEnv`] (Gymnasium-style `reset(seed)` / `step(actions)`),
//! [`EnvConfig`] (every tunable, paper defaults), [`validation`] (the paper's protocol).

// Config validation writes `!(x >= 0.0)` on purpose: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod blend;
pub mod camera;
pub mod config;
pub mod controller;
pub mod costs;
pub mod env;
pub mod episode;
pub mod guide;
pub mod math;
pub mod mission;
pub mod obs;
pub mod pilot;
pub mod reference;
pub mod scene;
pub mod stage;
pub mod validation;
pub mod vector;

pub use config::EnvConfig;
pub use env::{StepInfo, StepResult};
pub use episode::EpisodeSpec;
pub use obs::{AssistantAction, Observation, PilotAction};
pub use vector::{AutoReset, VecEnv};
