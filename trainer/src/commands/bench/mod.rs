//! Benchmarks behind `trainer bench ...`. Each prints human-readable figures on stderr and,
//! with `--json`, one JSON object as its last stdout line.

pub mod encode;
pub mod env;
pub mod render;
pub mod update;

use envsim::math::{UavPose, Vec3};

/// How much a rendering benchmark times: `envs` envs per batch (two views each), `batches`
/// per timed run, `repeats` timed runs (the median is reported).
#[derive(Debug, Clone, Copy)]
pub struct BatchRuns {
    pub envs: usize,
    pub batches: u32,
    pub repeats: u32,
}

impl BatchRuns {
    /// Every count must be positive.
    pub fn check(&self) -> anyhow::Result<()> {
        if self.envs == 0 || self.batches == 0 || self.repeats == 0 {
            return Err(crate::error::bad_input(
                "--envs, --batches and --repeats must be positive",
            ));
        }
        Ok(())
    }
}
use rand::Rng;

/// Median of the timed runs (at least one run: the commands reject `--repeats 0`).
pub fn median(runs: &[f64]) -> f64 {
    crate::stats::median(runs).expect("at least one timed run")
}

/// A random pose inside the arena at 0.4-2.8 m, for the render and encode benchmarks.
pub fn random_pose(rng: &mut impl Rng) -> UavPose {
    let r = 2.6 * rng.random::<f32>().sqrt();
    let phi = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    UavPose {
        position: Vec3::new(r * phi.cos(), r * phi.sin(), rng.random_range(0.4..2.8)),
        yaw: rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
    }
}
