//! Experience collection, one epoch at a time: the vector env steps every env, the renderer
//! draws their low-fidelity cameras, the frozen encoder turns them into mean latents, the
//! policy acts on its window of `n` lag records plus `s_A`, and Ornstein-Uhlenbeck noise
//! explores. Transitions are staged here and handed to the replay at the end of the epoch.
//!
//! An epoch is the paper's: every env starts a fresh training mission with a fresh simulated
//! pilot (a new population, drawn from the run seed and the epoch index) and runs it once,
//! until the mission is over or the episode limit (3 minutes) truncates it; finished envs sit
//! out the rest of the epoch (autoreset off).
//!
//! Everything that the next step depends on is in [`CollectorState`] plus the vector env's
//! snapshot, so a checkpoint taken between two steps resumes the epoch exactly.

use super::config::OuConfig;
use crate::records::{ACTOR_DIM, CRITIC_DIM, action_record};
use crate::rl::replay::{SequenceReplay, Transition};
use crate::rl::shared_td3::Policy;
use crate::runtime::{ACT, Acted, Acting, EnvInput, LAG, push_lag};
use anyhow::Context;
use envsim::costs::CostTerms;
use envsim::env::EpisodeSummary;
use envsim::obs::{AssistantAction, DecoderTargets, LATENT_DIM, Observation};
use envsim::vector::env_seed;
use envsim::{AutoReset, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

const Y: usize = DecoderTargets::DIM;
/// Floats of one staged transition: lag, `s_A`, `s_C`, action, `y`.
const RECORD: usize = LAG + ACTOR_DIM + CRITIC_DIM + ACT + Y;

/// One transition waiting for the replay.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Staged {
    pub stream: u32,
    pub episode_start: bool,
    pub done: bool,
    pub cost: f32,
    /// `[lag, s_A, s_C, action, y]`.
    pub data: Vec<f32>,
}

/// Totals of one epoch's episodes (the `train/epoch` curves).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    pub transitions: u64,
    pub episodes: u64,
    /// Tasks of the epoch's missions, of each kind (those that did not end were cut off by the
    /// episode's time limit).
    pub landing_tasks: u64,
    pub inspection_tasks: u64,
    /// Tasks that ended (attempts; given-up inspections included) and their successes.
    pub landings: u64,
    pub landing_successes: u64,
    pub inspections: u64,
    pub inspection_successes: u64,
    /// Sum over episodes of each cost term, in `CostTerms::NAMES` order.
    pub cost_terms: Vec<f64>,
}

impl EpochStats {
    fn add_episode(&mut self, e: &EpisodeSummary) {
        self.episodes += 1;
        self.landing_tasks += u64::from(e.landing_tasks);
        self.inspection_tasks += u64::from(e.inspection_tasks);
        self.landings += u64::from(e.landings);
        self.landing_successes += u64::from(e.landing_successes);
        self.inspections += u64::from(e.inspections);
        self.inspection_successes += u64::from(e.inspection_successes);
        let terms = e.cost.to_array();
        self.cost_terms.resize(terms.len(), 0.0);
        for (sum, t) in self.cost_terms.iter_mut().zip(terms) {
            *sum += f64::from(t);
        }
    }

    /// Mean per episode of the total cost and of each term.
    pub fn mean_costs(&self) -> (f64, Vec<(String, f64)>) {
        let n = self.episodes.max(1) as f64;
        let terms: Vec<(String, f64)> = CostTerms::NAMES
            .iter()
            .enumerate()
            .map(|(k, name)| {
                let v = self.cost_terms.get(k).copied().unwrap_or(0.0);
                (name.to_string(), v / n)
            })
            .collect();
        (terms.iter().map(|(_, v)| v).sum(), terms)
    }
}

/// The collector's resumable state (the vector env is snapshotted beside it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CollectorState {
    pub epoch: u64,
    /// The current observation of each env.
    obs: Vec<Observation>,
    /// The mean latent of each env's previous step (zeros before the first).
    prev_latent: Vec<[f32; LATENT_DIM]>,
    /// Each env's lag records of its current episode, newest last, at most `n`.
    windows: Vec<Vec<f32>>,
    episode_step: Vec<u32>,
    active: Vec<bool>,
    ou: Vec<[f32; ACT]>,
    ou_rng: ChaCha8Rng,
    sigma: f64,
    pub staged: Vec<Staged>,
    pub stats: EpochStats,
}

/// The collection side of the loop: env, renderer, encoder and the state of the epoch.
pub struct Collector {
    vec: VecEnv,
    acting: Acting,
    ou_cfg: OuConfig,
    guide: envsim::guide::Guide,
    seed: u64,
    pub state: CollectorState,
    /// The live view of one env (`trainer train --live`): it only reads.
    live: Option<crate::viz::live::Live>,
}

/// Seed of epoch `epoch`'s episodes and pilots, and of its exploration noise.
fn epoch_seed(seed: u64, epoch: u64, stream: u64) -> u64 {
    env_seed(
        seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03),
        epoch as usize,
    )
}

impl Collector {
    /// A collector positioned at the start of epoch `epoch`.
    pub fn new(
        env: envsim::EnvConfig,
        acting: Acting,
        ou_cfg: OuConfig,
        seed: u64,
        epoch: u64,
    ) -> anyhow::Result<Self> {
        let guide = ou_cfg.guide(&env);
        let vec = VecEnv::new(env, AutoReset::Off).map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut c = Self {
            vec,
            acting,
            ou_cfg,
            guide,
            seed,
            live: None,
            state: CollectorState {
                epoch,
                obs: Vec::new(),
                prev_latent: Vec::new(),
                windows: Vec::new(),
                episode_step: Vec::new(),
                active: Vec::new(),
                ou: Vec::new(),
                ou_rng: ChaCha8Rng::seed_from_u64(0),
                sigma: 0.0,
                staged: Vec::new(),
                stats: EpochStats::default(),
            },
        };
        c.begin_epoch(epoch);
        Ok(c)
    }

    /// Starts epoch `epoch`: a new mission and a new pilot in every env, noise state reset.
    pub fn begin_epoch(&mut self, epoch: u64) {
        let n = self.vec.num_envs();
        let obs = self.vec.reset(epoch_seed(self.seed, epoch, 1));
        self.state = CollectorState {
            epoch,
            obs,
            prev_latent: vec![[0.0; LATENT_DIM]; n],
            windows: vec![Vec::new(); n],
            episode_step: vec![0; n],
            active: vec![true; n],
            ou: vec![[0.0; ACT]; n],
            ou_rng: ChaCha8Rng::seed_from_u64(epoch_seed(self.seed, epoch, 2)),
            sigma: self.ou_cfg.sigma_at(epoch),
            staged: Vec::new(),
            stats: EpochStats::default(),
        };
    }

    pub fn num_envs(&self) -> usize {
        self.vec.num_envs()
    }

    /// Shows every step of the live view's env to it from now on.
    pub fn serve_live(&mut self, live: crate::viz::live::Live) {
        self.live = Some(live);
    }

    /// The most transitions an epoch can give (every env runs to the episode limit).
    pub fn max_transitions(&self) -> u64 {
        self.vec.num_envs() as u64 * u64::from(self.vec.config().max_steps)
    }

    pub fn sigma(&self) -> f64 {
        self.state.sigma
    }

    /// Whether every env has finished its episode.
    pub fn finished(&self) -> bool {
        !self.state.active.iter().any(|&a| a)
    }

    /// One policy step of every active env. Returns the transitions it staged.
    pub fn step(&mut self, policy: &Policy) -> anyhow::Result<usize> {
        let active: Vec<usize> = (0..self.num_envs())
            .filter(|&i| self.state.active[i])
            .collect();
        if active.is_empty() {
            return Ok(0);
        }
        let a = active.len();
        let n = self.acting.seq_len();
        let s = &mut self.state;

        // Perception and the policy, one batch over the active envs.
        let inputs: Vec<EnvInput> = active
            .iter()
            .map(|&i| EnvInput {
                scene: &self.vec.env(i).scene,
                obs: &s.obs[i],
                window: &s.windows[i],
                prev_latent: &s.prev_latent[i],
                appearance_seed: i as u64,
            })
            .collect();
        let Acted {
            records,
            latents,
            actions: out,
        } = self.acting.act(policy, &inputs)?;

        // Exploration: one OU process per env and action output, reset at episode start.
        let (theta, dt) = (self.ou_cfg.theta, self.ou_cfg.dt);
        let envs = s.active.len();
        let mut actions = vec![AssistantAction::default(); envs];
        for (row, &i) in active.iter().enumerate() {
            if s.episode_step[i] == 0 {
                s.ou[i] = [0.0; ACT];
            }
            let sigma = s.sigma * self.ou_cfg.env_scale(i, envs);
            let mut base = [0.0f32; ACT];
            if i < self.ou_cfg.guide_envs {
                self.guide.action(&s.obs[i]).write_to(&mut base);
            } else {
                base.copy_from_slice(&out[row * ACT..(row + 1) * ACT]);
            }
            let mut act = [0.0f32; ACT];
            for d in 0..ACT {
                let z: f64 = StandardNormal.sample(&mut s.ou_rng);
                let x = f64::from(s.ou[i][d]);
                // Outputs 0-3 move the UAV; 4-6 are the photo and the lights.
                let sigma = if d < 4 {
                    sigma
                } else {
                    sigma * self.ou_cfg.discrete_scale
                };
                let x = x - theta * x * dt + sigma * dt.sqrt() * z;
                s.ou[i][d] = x as f32;
                act[d] = (base[d] + x as f32).clamp(-1.0, 1.0);
            }
            let flip = self.ou_cfg.discrete_flip;
            if flip > 0.0 {
                for a in &mut act[4..] {
                    if s.ou_rng.random::<f64>() < flip {
                        *a = if *a > 0.0 { -1.0 } else { 1.0 };
                    }
                }
            }
            actions[i] = AssistantAction::from_slice(&act);
        }

        let results = self.vec.step(Some(&actions));
        if let Some(live) = &mut self.live
            && let Some(row) = active.iter().position(|&i| i == live.index)
        {
            let i = live.index;
            let r = &results[i];
            let shown = live.step(&crate::viz::live::LiveStep {
                env: self.vec.env(i),
                obs: &r.obs,
                info: &r.info,
                action: &actions[i],
                cameras: (self.acting.cameras(), row),
                latent: &latents[row],
                first: s.episode_step[i] == 0,
                ended: r.terminated || r.truncated,
            });
            if let Err(e) = shown {
                tracing::warn!("the live view stopped: {e:#}");
                self.live = None;
            }
        }
        for (row, &i) in active.iter().enumerate() {
            let res = &results[i];
            let r = &records[row];
            push_lag(&mut s.windows[i], &r.lag, n);
            let mut data = Vec::with_capacity(RECORD);
            data.extend_from_slice(&r.lag);
            data.extend_from_slice(&r.s_a);
            data.extend_from_slice(&r.s_c);
            data.extend_from_slice(&action_record(&actions[i]));
            data.extend_from_slice(&r.y);
            s.staged.push(Staged {
                stream: i as u32,
                episode_start: s.episode_step[i] == 0,
                done: res.terminated,
                cost: res.cost,
                data,
            });
            // The epoch's success figures are the actor's: guided envs' episodes stay out.
            if let Some(e) = res
                .info
                .episode
                .as_ref()
                .filter(|_| i >= self.ou_cfg.guide_envs)
            {
                s.stats.add_episode(e);
            }
            s.obs[i] = res.obs;
            s.prev_latent[i] = latents[row];
            s.episode_step[i] += 1;
            if res.terminated || res.truncated {
                s.active[i] = false;
            }
        }
        s.stats.transitions += a as u64;
        Ok(a)
    }

    /// Moves the staged transitions into `replay`, in the order they were collected.
    pub fn drain_into(&mut self, replay: &mut SequenceReplay) -> anyhow::Result<u64> {
        let staged = std::mem::take(&mut self.state.staged);
        let count = staged.len() as u64;
        // The replay keeps the critics' width of the full s_C record (`records::critic_dim`).
        let d_critic = replay.config().d_critic;
        for t in &staged {
            let d = &t.data;
            let (lag, rest) = d.split_at(LAG);
            let (s_a, rest) = rest.split_at(ACTOR_DIM);
            let (s_c, rest) = rest.split_at(CRITIC_DIM);
            let s_c = &s_c[..d_critic];
            let (action, y) = rest.split_at(ACT);
            replay
                .push(
                    t.stream as usize,
                    &Transition {
                        episode_start: t.episode_start,
                        lag,
                        s_a,
                        s_c,
                        action,
                        cost: t.cost,
                        done: t.done,
                        y,
                    },
                )
                .map_err(|e| anyhow::anyhow!("replay push: {e}"))?;
        }
        Ok(count)
    }

    /// The collector's state and the vector env's snapshot (a checkpoint's `collector.bin`).
    pub fn to_bytes(&self) -> anyhow::Result<Vec<u8>> {
        Ok(bincode::serde::encode_to_vec(
            (&self.state, self.vec.snapshot()),
            bincode::config::standard(),
        )?)
    }

    /// Restores [`to_bytes`](Self::to_bytes) (same env config).
    pub fn restore(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        let ((state, snap), _): ((CollectorState, Vec<u8>), usize) =
            bincode::serde::decode_from_slice(bytes, bincode::config::standard())
                .context("decoding the collector state")?;
        let vec = VecEnv::restore(&snap).map_err(|e| anyhow::anyhow!("{e}"))?;
        anyhow::ensure!(
            vec.config() == self.vec.config() && state.obs.len() == vec.num_envs(),
            "the collector state was written for another env config"
        );
        self.vec = vec;
        self.state = state;
        Ok(())
    }
}
