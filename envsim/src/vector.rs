//! The vector env: N environments in a few rapier worlds ("shards"), stepped in parallel.
//!
//! All envs of a shard live in one `PhysicsWorld`, each in its own cell of a grid
//! (`grid_spacing_m` apart) so that they never meet; UAVs collide only with static geometry
//! (collision groups), never with each other. One world for many envs is about 3x cheaper than
//! one world each, because a world pays a fixed cost per substep. Shards are stepped on rayon
//! threads; within a shard everything is sequential, so results are bit-identical whatever the
//! thread count (they do depend on `physics_shards`).
//!
//! **Autoreset** ([`AutoReset`]): with `SameStep`, an env whose episode ends in a step is reset
//! in that same step: the returned `obs` is the first observation of the next (training)
//! episode and `info.final_observation` holds the last one of the finished episode. With `Off`,
//! a finished env stays frozen: later steps return its final observation, zero cost and
//! `info.inactive = true` until it is reset explicitly.

use crate::camera::CameraRig;
use crate::config::{ConfigError, EnvConfig};
use crate::env::{Command, EnvState, Sensors, StepInfo, StepResult};
use crate::episode::EpisodeSpec;
use crate::math::{UavPose, Vec3};
use crate::obs::{AssistantAction, Observation};
use crate::scene::Scene;
use crate::stage::{Stage, StageTimes};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// What happens when an episode ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AutoReset {
    SameStep,
    Off,
}

const UAV_GROUP: Group = Group::GROUP_1;
const STATIC_GROUP: Group = Group::GROUP_2;

/// Physics handles of one env in its shard's world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Slot {
    /// Position of the env's arena centre in the world.
    offset: Vec3,
    body: RigidBodyHandle,
    feet: [ColliderHandle; 4],
    platforms: Vec<ColliderHandle>,
}

#[derive(Serialize, Deserialize)]
struct Shard {
    world: PhysicsWorld,
    slots: Vec<Slot>,
    envs: Vec<EnvState>,
    #[serde(skip)]
    times: StageTimes,
}

impl Shard {
    fn new(cfg: &EnvConfig, first_env: usize, count: usize) -> Self {
        let mut world = PhysicsWorld {
            gravity: Vec3::new(0.0, 0.0, -9.81),
            ..PhysicsWorld::default()
        };
        world.integration_parameters.dt = 1.0 / cfg.physics_hz as f32;
        let cols = (cfg.num_envs as f32).sqrt().ceil() as usize;
        let offsets: Vec<Vec3> = (first_env..first_env + count)
            .map(|i| {
                Vec3::new(
                    (i % cols) as f32 * cfg.grid_spacing_m,
                    (i / cols) as f32 * cfg.grid_spacing_m,
                    0.0,
                )
            })
            .collect();
        // One floor under the whole grid.
        let extent = cols as f32 * cfg.grid_spacing_m;
        let floor = ColliderBuilder::cuboid(extent, extent, 0.5)
            .translation(Vec3::new(
                0.5 * extent - 0.5 * cfg.grid_spacing_m,
                0.5 * extent - 0.5 * cfg.grid_spacing_m,
                -0.5,
            ))
            .collision_groups(InteractionGroups::new(
                STATIC_GROUP,
                UAV_GROUP,
                InteractionTestMode::And,
            ))
            .friction(0.8);
        world.insert_collider(floor, None);
        let u = &cfg.uav;
        let slots = offsets
            .into_iter()
            .map(|offset| {
                let [hx, hy, hz] = u.body_half_extents_m;
                let inertia = Vec3::new(hy * hy + hz * hz, hx * hx + hz * hz, hx * hx + hy * hy)
                    * (u.mass_kg / 3.0);
                let body = RigidBodyBuilder::dynamic()
                    .translation(offset + Vec3::new(0.0, 0.0, 1.0))
                    .enabled_rotations(false, false, true)
                    .additional_mass_properties(MassProperties::new(Vec3::ZERO, u.mass_kg, inertia))
                    .can_sleep(false);
                let groups =
                    InteractionGroups::new(UAV_GROUP, STATIC_GROUP, InteractionTestMode::And);
                let body_collider = ColliderBuilder::cuboid(hx, hy, hz)
                    .density(0.0)
                    .collision_groups(groups);
                let (body, _) = world.insert(body, body_collider);
                let feet = [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)].map(|(sx, sy)| {
                    let foot = ColliderBuilder::ball(u.foot_radius_m)
                        .translation(Vec3::new(sx * u.leg_x_m, sy * u.leg_y_m, -u.leg_z_m))
                        .density(0.0)
                        .friction(u.foot_friction)
                        .collision_groups(groups);
                    world.insert_collider(foot, Some(body))
                });
                Slot {
                    offset,
                    body,
                    feet,
                    platforms: Vec::new(),
                }
            })
            .collect();
        Self {
            world,
            slots,
            envs: Vec::with_capacity(count),
            times: StageTimes::default(),
        }
    }

    /// Replaces env `k`'s platforms and UAV pose for a new episode.
    fn place(&mut self, k: usize, scene: &Scene, start: &UavPose) {
        let slot = &mut self.slots[k];
        for h in slot.platforms.drain(..) {
            self.world.remove_collider(h);
        }
        for p in &scene.platforms {
            let c = ColliderBuilder::cuboid(0.5 * p.width, 0.5 * p.length, 0.5 * p.height)
                .translation(slot.offset + Vec3::new(p.center.x, p.center.y, 0.5 * p.height))
                .rotation(Vec3::new(0.0, 0.0, p.yaw))
                .friction(0.8)
                .collision_groups(InteractionGroups::new(
                    STATIC_GROUP,
                    UAV_GROUP,
                    InteractionTestMode::And,
                ));
            slot.platforms.push(self.world.insert_collider(c, None));
        }
        let rb = &mut self.world.bodies[slot.body];
        rb.set_position(
            Pose::from_parts(
                slot.offset + start.position,
                Rotation::from_rotation_z(start.yaw),
            ),
            true,
        );
        rb.set_linvel(Vec3::ZERO, true);
        rb.set_angvel(Vec3::ZERO, true);
        rb.reset_forces(true);
    }

    /// Env `k`'s UAV pose in its arena.
    fn pose(&self, k: usize) -> UavPose {
        let slot = &self.slots[k];
        let rb = &self.world.bodies[slot.body];
        let q = rb.rotation();
        UavPose {
            position: rb.translation() - slot.offset,
            yaw: crate::math::wrap_angle(2.0 * q.z.atan2(q.w)),
        }
    }

    /// Stage `sensors` of env `k`.
    fn sensors(&self, k: usize) -> Sensors {
        let slot = &self.slots[k];
        let rb = &self.world.bodies[slot.body];
        let env = &self.envs[k];
        let goal = env
            .task()
            .or_else(|| env.mission.tasks.last().copied())
            .and_then(|t| slot.platforms.get(t.platform).copied());
        let (mut on_goal, mut touching) = (0u8, 0u8);
        for &foot in &slot.feet {
            let mut touch = false;
            let mut goal_touch = false;
            for pair in self.world.narrow_phase.contact_pairs_with(foot) {
                if pair.has_any_active_contact() {
                    touch = true;
                    let other = if pair.collider1 == foot {
                        pair.collider2
                    } else {
                        pair.collider1
                    };
                    goal_touch |= Some(other) == goal;
                }
            }
            touching += touch as u8;
            on_goal += goal_touch as u8;
        }
        Sensors {
            pose: self.pose(k),
            linear_velocity: rb.linvel(),
            angular_velocity: rb.angvel(),
            feet_on_goal: on_goal,
            feet_touching: touching,
        }
    }

    /// Starts a new episode in env `k` and returns its first observation.
    fn reset_env(
        &mut self,
        cfg: &EnvConfig,
        k: usize,
        spec: &EpisodeSpec,
        episode_rng: ChaCha8Rng,
    ) -> Observation {
        self.place(k, &spec.scene, &spec.start);
        let state = EnvState::new(cfg, spec, episode_rng);
        if k < self.envs.len() {
            self.envs[k] = state;
        } else {
            self.envs.push(state);
        }
        // Contacts of the new pose are computed by the next physics step; a hovering start
        // touches nothing.
        let s = self.sensors(k);
        self.envs[k].first_action(cfg, &s)
    }

    /// One policy step of every env in the shard: the stages in order (see
    /// [`crate::stage::Stage`]), each timed.
    fn step(
        &mut self,
        cfg: &EnvConfig,
        rig: &CameraRig,
        actions: Option<&[AssistantAction]>,
        autoreset: AutoReset,
    ) -> Vec<StepResult> {
        let n = self.envs.len();
        let mut times = StageTimes::default();
        let commands: Vec<Option<Command>> = times.time(Stage::Command, || {
            (0..n)
                .map(|k| {
                    if self.envs[k].done {
                        return None;
                    }
                    let pose = self.pose(k);
                    Some(self.envs[k].command(cfg, actions.map(|a| &a[k]), &pose))
                })
                .collect()
        });
        times.time(Stage::Physics, || self.physics(cfg, &commands));
        let mut results = Vec::with_capacity(n);
        for k in 0..n {
            if self.envs[k].done {
                let obs = self.envs[k].last_obs.expect("a finished env has observed");
                results.push(StepResult {
                    obs,
                    cost: 0.0,
                    terminated: false,
                    truncated: false,
                    info: StepInfo {
                        inactive: true,
                        ..StepInfo::default()
                    },
                });
                continue;
            }
            let assistant = actions.map(|a| &a[k]);
            let s = times.time(Stage::Sensors, || self.sensors(k));
            let env = &mut self.envs[k];
            let events = times.time(Stage::Tasks, || env.tasks(cfg, rig, assistant, &s));
            let terms = times.time(Stage::Costs, || env.costs(cfg, assistant, &s, &events));
            let ending = times.time(Stage::Mission, || {
                env.advance_mission(cfg, &s, events.outcome.as_ref())
            });
            times.time(Stage::Pilot, || env.pilot_act(cfg, assistant, &s));
            let obs = times.time(Stage::Observe, || env.observe(cfg, &s));
            let mut r = env.step_result(obs, terms, events, ending);
            if env.done && autoreset == AutoReset::SameStep {
                times.time(Stage::Reset, || {
                    let mut rng = self.envs[k].episode_rng.clone();
                    let spec = EpisodeSpec::training(cfg, &mut rng);
                    let first = self.reset_env(cfg, k, &spec, rng);
                    r.info.final_observation = Some(Box::new(std::mem::replace(&mut r.obs, first)));
                });
            }
            results.push(r);
        }
        self.times.add(&times);
        results
    }

    /// Stage `physics`: the flight controller tracks each env's command (a finished env's
    /// is zero) at every substep of the policy step.
    fn physics(&mut self, cfg: &EnvConfig, commands: &[Option<Command>]) {
        let c = &cfg.controller;
        let dt = self.world.integration_parameters.dt;
        let m = cfg.uav.mass_kg;
        for _ in 0..cfg.substeps() {
            for (k, cmd) in commands.iter().enumerate() {
                let cmd = cmd.unwrap_or_default();
                let rb = &mut self.world.bodies[self.slots[k].body];
                let f = crate::controller::force(c, m, cmd.velocity, rb.linvel());
                rb.reset_forces(false);
                rb.add_force(f, true);
                let w = crate::controller::yaw_rate(c, dt, cmd.yaw_rate, rb.angvel().z);
                rb.set_angvel(Vec3::new(0.0, 0.0, w), true);
            }
            self.world.step();
        }
    }
}

/// N environments stepped together. See the module docs for layout and autoreset.
pub struct VecEnv {
    cfg: EnvConfig,
    rig: CameraRig,
    shards: Vec<Shard>,
    autoreset: AutoReset,
}

/// Errors of [`VecEnv::restore`].
#[derive(Debug, thiserror::Error)]
pub enum RestoreError {
    #[error("snapshot is corrupt or from an incompatible version: {0}")]
    Decode(String),
    #[error("snapshot holds {found} envs, config wants {expected}")]
    Mismatch { expected: usize, found: usize },
}

#[derive(Serialize, Deserialize)]
struct Snapshot {
    version: u32,
    cfg: EnvConfig,
    autoreset: AutoReset,
    shards: Vec<Shard>,
}

const SNAPSHOT_VERSION: u32 = 1;

impl VecEnv {
    /// Builds the worlds for `cfg.num_envs` envs. Call [`VecEnv::reset`] (or `reset_with`)
    /// before stepping.
    pub fn new(cfg: EnvConfig, autoreset: AutoReset) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let rig = CameraRig::new(&cfg.camera);
        let (n, s) = (cfg.num_envs, cfg.physics_shards);
        let shards = (0..s)
            .map(|j| {
                let (lo, hi) = (j * n / s, (j + 1) * n / s);
                Shard::new(&cfg, lo, hi - lo)
            })
            .collect();
        Ok(Self {
            cfg,
            rig,
            shards,
            autoreset,
        })
    }

    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }
    pub fn rig(&self) -> &CameraRig {
        &self.rig
    }
    pub fn num_envs(&self) -> usize {
        self.cfg.num_envs
    }

    fn locate(&self, i: usize) -> (usize, usize) {
        let (n, s) = (self.cfg.num_envs, self.cfg.physics_shards);
        let j = (0..s)
            .find(|&j| i < (j + 1) * n / s)
            .expect("env index in range");
        (j, i - j * n / s)
    }

    /// Resets every env to a fresh training episode. Env `i`'s episodes are drawn from a
    /// stream seeded by `(seed, i)`, so the same seed gives the same rollouts.
    pub fn reset(&mut self, seed: u64) -> Vec<Observation> {
        let cfg = &self.cfg;
        self.shards
            .par_iter_mut()
            .enumerate()
            .flat_map_iter(|(j, shard)| {
                let first = j * cfg.num_envs / cfg.physics_shards;
                let count = shard.slots.len();
                shard.envs.clear();
                (0..count)
                    .map(|k| {
                        let mut rng = ChaCha8Rng::seed_from_u64(env_seed(seed, first + k));
                        let spec = EpisodeSpec::training(cfg, &mut rng);
                        shard.reset_env(cfg, k, &spec, rng)
                    })
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    /// Starts a given episode in env `i` (e.g. a validation mission). Later autoresets of
    /// that env draw training episodes from a stream seeded by the spec's noise seed.
    pub fn reset_with(&mut self, i: usize, spec: &EpisodeSpec) -> Observation {
        let (j, k) = self.locate(i);
        let rng = ChaCha8Rng::seed_from_u64(spec.noise_seed ^ 0xA5A5_A5A5_5A5A_5A5A);
        let shard = &mut self.shards[j];
        if k > shard.envs.len() {
            panic!("reset_with({i}): reset the envs before it first");
        }
        shard.reset_env(&self.cfg, k, spec, rng)
    }

    /// Steps every env. `actions` holds one assistant action per env, or `None` for the
    /// unassisted pilot (the command is then the pilot's alone).
    pub fn step(&mut self, actions: Option<&[AssistantAction]>) -> Vec<StepResult> {
        if let Some(a) = actions {
            assert_eq!(a.len(), self.cfg.num_envs, "one assistant action per env");
        }
        let (cfg, rig, autoreset) = (&self.cfg, &self.rig, self.autoreset);
        let (n, s) = (cfg.num_envs, cfg.physics_shards);
        assert!(
            self.shards.iter().all(|sh| sh.envs.len() == sh.slots.len()),
            "reset before stepping"
        );
        self.shards
            .par_iter_mut()
            .enumerate()
            .flat_map_iter(|(j, shard)| {
                let lo = j * n / s;
                let hi = (j + 1) * n / s;
                shard.step(cfg, rig, actions.map(|a| &a[lo..hi]), autoreset)
            })
            .collect()
    }

    /// Whether env `i` has finished its episode (only stays true with autoreset off).
    pub fn is_done(&self, i: usize) -> bool {
        let (j, k) = self.locate(i);
        self.shards[j].envs[k].done
    }

    /// Env `i`'s state (scene, mission, pilot, ...).
    pub fn env(&self, i: usize) -> &EnvState {
        let (j, k) = self.locate(i);
        &self.shards[j].envs[k]
    }

    /// Stage timings summed over shards since creation (or the last `take_stage_times`).
    pub fn take_stage_times(&mut self) -> StageTimes {
        let mut t = StageTimes::default();
        for s in &mut self.shards {
            t.add(&s.times);
            s.times = StageTimes::default();
        }
        t
    }

    /// The complete state (physics worlds, pilots, missions, RNGs, counters) as bytes.
    pub fn snapshot(&self) -> Vec<u8> {
        #[derive(Serialize)]
        struct SnapshotRef<'a> {
            version: u32,
            cfg: &'a EnvConfig,
            autoreset: AutoReset,
            shards: &'a [Shard],
        }
        let s = SnapshotRef {
            version: SNAPSHOT_VERSION,
            cfg: &self.cfg,
            autoreset: self.autoreset,
            shards: &self.shards,
        };
        bincode::serde::encode_to_vec(&s, bincode::config::standard()).expect("snapshot encodes")
    }

    /// Rebuilds a vector env from [`VecEnv::snapshot`] bytes. Continuing the restored env
    /// gives exactly what the original would have given.
    pub fn restore(bytes: &[u8]) -> Result<Self, RestoreError> {
        let (s, _): (Snapshot, usize) =
            bincode::serde::decode_from_slice(bytes, bincode::config::standard())
                .map_err(|e| RestoreError::Decode(e.to_string()))?;
        if s.version != SNAPSHOT_VERSION {
            return Err(RestoreError::Decode(format!(
                "snapshot version {} (expected {SNAPSHOT_VERSION})",
                s.version
            )));
        }
        let found: usize = s.shards.iter().map(|sh| sh.envs.len()).sum();
        if found != s.cfg.num_envs {
            return Err(RestoreError::Mismatch {
                expected: s.cfg.num_envs,
                found,
            });
        }
        s.cfg
            .validate()
            .map_err(|e| RestoreError::Decode(e.to_string()))?;
        let rig = CameraRig::new(&s.cfg.camera);
        Ok(Self {
            cfg: s.cfg,
            rig,
            shards: s.shards,
            autoreset: s.autoreset,
        })
    }
}

/// Seed of env `i`'s episode stream for a reset with `seed` (SplitMix64 of both).
pub fn env_seed(seed: u64, i: usize) -> u64 {
    let mut z = seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    /// A vector env can move to another thread (the trainer collects on its own thread).
    #[test]
    fn vec_env_is_send() {
        fn is_send<T: Send>() {}
        is_send::<super::VecEnv>();
    }
}
