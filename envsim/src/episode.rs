//! What defines one episode: scene, mission, pilot and start pose, plus the two generators
//! (training episodes and the fixed validation protocol).

use crate::config::EnvConfig;
use crate::math::{UavPose, Vec3, wrap_angle};
use crate::mission::{Mission, training_mission, validation_missions};
use crate::pilot::PilotParams;
use crate::scene::{Scene, validation_scene};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Everything that defines an episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSpec {
    pub scene: Scene,
    pub mission: Mission,
    pub pilot: PilotParams,
    /// Seeds of the pilot's deterministic and non-deterministic RNG streams.
    pub pilot_det_seed: u64,
    pub pilot_nondet_seed: u64,
    /// Seed of the env's own RNG (command noise).
    pub noise_seed: u64,
    pub start: UavPose,
}

impl EpisodeSpec {
    /// A random training episode: a generated scene, a 1-3 task mission, a pilot with
    /// alpha, beta, Psi, Phi uniform in [0, 1], and a random hovering start pose.
    pub fn training(cfg: &EnvConfig, rng: &mut impl Rng) -> Self {
        let scene = cfg.scene.generate(rng);
        let mission = training_mission(
            rng,
            scene.platforms.len(),
            cfg.tasks_min,
            cfg.tasks_max,
            cfg.land_probability,
        );
        let pilot_det_seed = rng.random();
        let pilot = PilotParams::sample(&cfg.pilot, rng, pilot_det_seed);
        let r = 0.8 * cfg.scene.safe_radius_m * rng.random::<f32>().sqrt();
        let phi = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        let start = UavPose {
            position: Vec3::new(r * phi.cos(), r * phi.sin(), rng.random_range(1.0..1.8)),
            yaw: wrap_angle(rng.random_range(-std::f32::consts::PI..std::f32::consts::PI)),
        };
        Self {
            scene,
            mission,
            pilot,
            pilot_det_seed,
            pilot_nondet_seed: rng.random(),
            noise_seed: rng.random(),
            start,
        }
    }

    /// The seed base of the paper's validation protocol ([`EpisodeSpec::validation`]).
    pub const VALIDATION_SEEDS: u64 = 1000;

    /// Validation episode `mission` (0..6) for a pilot with the given beta and
    /// alpha = Psi = Phi = 0.5, in the nine-platform arena. The seeds are fixed per mission,
    /// so only beta differs between the runs of one mission.
    pub fn validation(cfg: &EnvConfig, mission: usize, beta: f32) -> Self {
        Self::validation_seeded(cfg, mission, beta, Self::VALIDATION_SEEDS)
    }

    /// [`EpisodeSpec::validation`] with the pilot's and the env's seeds drawn from `seeds`
    /// instead of the protocol's own: the same missions flown by other pilots of the same
    /// traits (evaluation during training keeps its seeds apart from the final validation's).
    pub fn validation_seeded(cfg: &EnvConfig, mission: usize, beta: f32, seeds: u64) -> Self {
        let missions = validation_missions();
        let seed = Self::validation_seed(seeds, mission);
        let pilot_det_seed = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let pilot = PilotParams::with_traits(
            &cfg.pilot,
            0.5,
            beta,
            0.5,
            0.5,
            cfg.pilot.validation_feedback.fixed(),
            pilot_det_seed,
        );
        Self {
            scene: validation_scene(&cfg.scene),
            mission: missions[mission].clone(),
            pilot,
            pilot_det_seed,
            pilot_nondet_seed: pilot_det_seed ^ 0x5DEE_CE66_D1CE_4E5B,
            noise_seed: seed,
            // Start at 1.4 m on the pilot's side of the arena, facing away from the pilot.
            start: UavPose {
                position: Vec3::new(0.0, -2.4, cfg.pilot.cruise_altitude_m),
                yaw: std::f32::consts::FRAC_PI_2,
            },
        }
    }

    /// The seed of validation mission `mission` flown from seed base `seeds`: its pilot's
    /// and its env's streams derive from it, the same at every beta.
    pub fn validation_seed(seeds: u64, mission: usize) -> u64 {
        seeds + mission as u64
    }

    /// Number of validation missions.
    pub fn validation_count() -> usize {
        validation_missions().len()
    }
}
