//! Benchmarks behind `trainer bench ...`. Each prints human-readable figures on stderr and,
//! with `--json`, one JSON object as its last stdout line.

pub mod encode;
pub mod env;
pub mod render;
pub mod update;

use envsim::math::{UavPose, Vec3};
use rand::Rng;

/// Median of the timed runs (the upper middle one for an even count).
pub fn median(runs: &[f64]) -> f64 {
    let mut s = runs.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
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
