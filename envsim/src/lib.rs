//! # envsim
//!
//! The UAV shared-autonomy multi-task environment of the paper "From Novice to Skilled"
//! (see `SPEC.md`): scenes of platforms, missions of inspection and landing tasks, a flight
//! controller on rapier3d, the parametric simulated pilot, the paper's costs, and a vectorised
//! environment. It knows nothing of burn, wgpu or MCAP.

pub mod camera;
pub mod math;
pub mod scene;
