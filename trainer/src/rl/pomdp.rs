//! A small POMDP that proves the learner learns, cheap enough for CI.
//!
//! **Hidden-velocity point mass.** A unit mass on a line is pushed by a bounded force
//! `u in [-1, 1]`; the task is to bring it to rest at the origin. Per step (dt = 0.1 s):
//! `v <- v + 2 u dt`, `x <- clamp(x + v dt, -3, 3)`, cost `x^2 + 0.1 v^2 + 0.01 u^2`;
//! episodes last 50 steps from `x, v ~ U(-1, 1)`.
//! - the actor sees the position only (`s_A = [x]`) and, through the encoder, the previous
//!   positions and actions (`s_T` lag record `[x_prev, u_prev]`), so it must infer the velocity
//!   from history: a memoryless position controller overshoots and oscillates;
//! - the critic gets the velocity as privileged state (`s_C = [x, v]`);
//! - the velocity is the decoder's target (`y = [v]`, MSE).
//!
//! The layout mirrors envsim's: the lag record of step `t` holds what was known at the end of
//! step `t - 1` (zeros at an episode start), `s_A` the current observation.

use std::collections::VecDeque;

use burn::prelude::*;
use burn::tensor::TensorData;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use super::replay::{ReplayConfig, SequenceReplay, Transition};
use super::shared_td3::{
    DecoderTarget, LearnerConfig, SharedTd3, SharedTd3Config, TargetLoss, Variant,
};

const DT: f32 = 0.1;
const FORCE: f32 = 2.0;
const X_LIMIT: f32 = 3.0;

/// The hidden-velocity point mass (one episode at a time).
#[derive(Debug, Clone)]
pub struct PointMass {
    pub x: f32,
    pub v: f32,
    pub steps: usize,
    pub episode_len: usize,
}

impl PointMass {
    pub fn reset(rng: &mut ChaCha8Rng, episode_len: usize) -> Self {
        Self {
            x: rng.random_range(-1.0..=1.0),
            v: rng.random_range(-1.0..=1.0),
            steps: 0,
            episode_len,
        }
    }

    /// Applies `u` (clamped to [-1, 1]); returns the step's cost and whether the episode ended.
    pub fn step(&mut self, u: f32) -> (f32, bool) {
        let u = u.clamp(-1.0, 1.0);
        self.v += FORCE * u * DT;
        self.x = (self.x + self.v * DT).clamp(-X_LIMIT, X_LIMIT);
        self.steps += 1;
        let cost = self.x * self.x + 0.1 * self.v * self.v + 0.01 * u * u;
        (cost, self.steps >= self.episode_len)
    }
}

/// Training budget and sizes of the POMDP run.
#[derive(Debug, Clone, Serialize)]
pub struct PomdpConfig {
    pub variant: Variant,
    pub seed: u64,
    pub num_envs: usize,
    pub episode_len: usize,
    pub seq_len: usize,
    /// Env steps (per env) of uniform random actions before learning starts.
    pub warmup_steps: usize,
    /// Env steps (per env) in total; after warm-up, one update per transition.
    pub total_steps: usize,
    pub exploration_std: f32,
    /// Evaluate every this many env steps (per env).
    pub eval_every: usize,
    pub eval_episodes: usize,
    pub d_hidden: usize,
    pub hidden: [usize; 2],
    pub batch_size: usize,
}

impl Default for PomdpConfig {
    fn default() -> Self {
        Self {
            variant: Variant::SharedTd3,
            seed: 1,
            num_envs: 4,
            episode_len: 50,
            seq_len: 4,
            warmup_steps: 100,
            total_steps: 1100,
            exploration_std: 0.3,
            eval_every: 100,
            eval_episodes: 16,
            d_hidden: 32,
            hidden: [64, 64],
            batch_size: 64,
        }
    }
}

/// One point of the learning curve.
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    /// Env steps over all envs so far.
    pub env_steps: usize,
    pub iterations: u64,
    /// Mean episode cost of the deterministic policy on the fixed evaluation episodes.
    pub eval_cost: f32,
    /// The decoder's velocity MSE over the evaluation episodes' steps (shared-td3 only).
    pub decoder_velocity_mse: Option<f32>,
}

/// Learner config for the POMDP's dims.
pub fn learner_config(c: &PomdpConfig) -> SharedTd3Config {
    SharedTd3Config::new()
        .with_learner(LearnerConfig {
            variant: c.variant,
            d_hidden: c.d_hidden,
            hidden: c.hidden,
            seq_len: c.seq_len,
            batch_size: c.batch_size,
            ..LearnerConfig::default()
        })
        .with_d_lag(2)
        .with_d_actor(1)
        .with_d_critic(2)
        .with_d_action(1)
        .with_decoder_targets(vec![DecoderTarget {
            name: "velocity".into(),
            width: 1,
            loss: TargetLoss::Mse,
            weight: 1.0,
        }])
        .with_seed(c.seed)
}

/// The acting-side window of the last `n` lag records of one env.
struct History {
    records: VecDeque<[f32; 2]>,
    n: usize,
}

impl History {
    fn new(n: usize) -> Self {
        Self {
            records: VecDeque::with_capacity(n),
            n,
        }
    }

    fn push(&mut self, r: [f32; 2]) {
        if self.records.len() == self.n {
            self.records.pop_front();
        }
        self.records.push_back(r);
    }

    /// `[n, 2]` front-padded window and `[n]` mask, as the replay builds them.
    fn window(&self, out: &mut Vec<f32>, mask: &mut Vec<f32>) {
        let pad = self.n - self.records.len();
        out.extend(std::iter::repeat_n(0.0, 2 * pad));
        mask.extend(std::iter::repeat_n(0.0, pad));
        for r in &self.records {
            out.extend_from_slice(r);
            mask.push(1.0);
        }
    }
}

/// Deterministic actions `[E]` for a batch of envs and, for shared-td3, the decoder's velocity
/// estimates `[E]`.
fn policy(
    learner: &SharedTd3,
    hist: &[History],
    envs: &[PointMass],
    device: &Device,
) -> (Vec<f32>, Option<Vec<f32>>) {
    let (e, n) = (envs.len(), hist[0].n);
    let (mut win, mut mask) = (Vec::with_capacity(e * n * 2), Vec::with_capacity(e * n));
    for h in hist {
        h.window(&mut win, &mut mask);
    }
    let s_a: Vec<f32> = envs.iter().map(|m| m.x).collect();
    let s_t = Tensor::<3>::from_data(TensorData::new(win, [e, n, 2]), device);
    let mask = Tensor::<2>::from_data(TensorData::new(mask, [e, n]), device);
    let s_a = Tensor::<2>::from_data(TensorData::new(s_a, [e, 1]), device);
    let a = learner.act(s_t.clone(), mask.clone(), s_a);
    let to_vec = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().expect("f32 values");
    (to_vec(a), learner.decode(s_t, mask).map(to_vec))
}

/// The deterministic policy on the fixed evaluation episodes (own seed): the mean episode cost
/// and, for shared-td3, the decoder's mean squared velocity error over all their steps.
pub fn evaluate(learner: &SharedTd3, c: &PomdpConfig, device: &Device) -> (f32, Option<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(0xe7a1);
    let mut envs: Vec<PointMass> = (0..c.eval_episodes)
        .map(|_| PointMass::reset(&mut rng, c.episode_len))
        .collect();
    let mut hist: Vec<History> = (0..c.eval_episodes)
        .map(|_| History::new(c.seq_len))
        .collect();
    for h in &mut hist {
        h.push([0.0, 0.0]);
    }
    let (mut total, mut sq_err) = (0.0, 0.0);
    let mut decoded = false;
    for _ in 0..c.episode_len {
        let (actions, v_hat) = policy(learner, &hist, &envs, device);
        if let Some(v_hat) = &v_hat {
            decoded = true;
            sq_err += envs
                .iter()
                .zip(v_hat)
                .map(|(m, v)| (m.v - v).powi(2))
                .sum::<f32>();
        }
        for ((env, h), &u) in envs.iter_mut().zip(&mut hist).zip(&actions) {
            let x_before = env.x;
            let (cost, _) = env.step(u);
            total += cost;
            h.push([x_before, u]);
        }
    }
    let steps = (c.eval_episodes * c.episode_len) as f32;
    (
        total / c.eval_episodes as f32,
        decoded.then_some(sq_err / steps),
    )
}

/// Mean episode cost of a fixed controller `u = f(x, v)` on the evaluation episodes (baselines).
pub fn evaluate_controller(c: &PomdpConfig, f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut rng = ChaCha8Rng::seed_from_u64(0xe7a1);
    let mut total = 0.0;
    for _ in 0..c.eval_episodes {
        let mut env = PointMass::reset(&mut rng, c.episode_len);
        for _ in 0..c.episode_len {
            total += env.step(f(env.x, env.v)).0;
        }
    }
    total / c.eval_episodes as f32
}

/// Trains on the POMDP and returns the learning curve (first point: before learning).
pub fn train(c: &PomdpConfig, device: &Device) -> Vec<CurvePoint> {
    let lc = learner_config(c);
    let mut learner = SharedTd3::new(lc.clone(), device);
    let rcfg = ReplayConfig {
        num_streams: c.num_envs,
        capacity_per_stream: c.total_steps + 1,
        seq_len: c.seq_len,
        d_lag: 2,
        d_actor: 1,
        d_critic: 2,
        d_action: 1,
        d_target: 1,
        seed: c.seed,
    };
    let mut replay = SequenceReplay::new(rcfg.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(c.seed ^ 0xac7);
    let noise = Normal::new(0.0, c.exploration_std).expect("exploration_std >= 0");
    let mut envs: Vec<PointMass> = (0..c.num_envs)
        .map(|_| PointMass::reset(&mut rng, c.episode_len))
        .collect();
    let mut hist: Vec<History> = (0..c.num_envs).map(|_| History::new(c.seq_len)).collect();
    let mut last: Vec<[f32; 2]> = vec![[0.0, 0.0]; c.num_envs];
    let mut starts = vec![true; c.num_envs];
    for h in &mut hist {
        h.push([0.0, 0.0]);
    }

    let mut curve = Vec::new();
    let point = |learner: &SharedTd3, env_steps| {
        let (eval_cost, decoder_velocity_mse) = evaluate(learner, c, device);
        CurvePoint {
            env_steps,
            iterations: learner.iteration(),
            eval_cost,
            decoder_velocity_mse,
        }
    };
    for step in 0..c.total_steps {
        if step >= c.warmup_steps && (step - c.warmup_steps).is_multiple_of(c.eval_every) {
            curve.push(point(&learner, step * c.num_envs));
        }
        let actions: Vec<f32> = if step < c.warmup_steps {
            (0..c.num_envs)
                .map(|_| rng.random_range(-1.0..=1.0))
                .collect()
        } else {
            policy(&learner, &hist, &envs, device)
                .0
                .into_iter()
                .map(|u| (u + noise.sample(&mut rng)).clamp(-1.0, 1.0))
                .collect()
        };
        for i in 0..c.num_envs {
            let env = &mut envs[i];
            let (x, v) = (env.x, env.v);
            let u = actions[i];
            let (cost, ended) = env.step(u);
            replay
                .push(
                    i,
                    &Transition {
                        episode_start: starts[i],
                        lag: &last[i],
                        s_a: &[x],
                        s_c: &[x, v],
                        action: &[u],
                        cost,
                        // The time limit is the only end; treating it as terminal keeps the
                        // cost-to-go bounded by the horizon and every step sampleable.
                        done: ended,
                        y: &[v],
                    },
                )
                .expect("dims match");
            starts[i] = ended;
            if ended {
                *env = PointMass::reset(&mut rng, c.episode_len);
                last[i] = [0.0, 0.0];
                hist[i] = History::new(c.seq_len);
            } else {
                last[i] = [x, u];
            }
            hist[i].push(last[i]);
        }
        if step >= c.warmup_steps {
            for _ in 0..c.num_envs {
                let batch = replay
                    .sample(lc.learner.batch_size)
                    .expect("replay has data");
                learner.update(&batch.to_device(&rcfg, device));
            }
        }
    }
    curve.push(point(&learner, c.total_steps * c.num_envs));
    curve
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mean episode cost (lower is better) the trained policy must reach within the budget
    /// (1 000 env steps x 4 envs, 4 000 iterations). Measured on the evaluation episodes: zero
    /// force 128.4, the best memoryless law `u = -k x` 17.3, a full-state PD law 2.8; the
    /// untrained actor ~135, the trained one 3.0-4.3 over seeds 1-5 (curve in
    /// `docs/learner.md`).
    const RETURN_THRESHOLD: f32 = 8.0;

    #[test]
    fn shared_td3_learns_the_hidden_velocity_point_mass() {
        let c = PomdpConfig::default();
        let device = Device::flex().autodiff();
        let zero = evaluate_controller(&c, |_, _| 0.0);
        let oracle = evaluate_controller(&c, |x, v| (-2.0 * x - 2.0 * v).clamp(-1.0, 1.0));
        // The best memoryless position controller u = -k x (k on a grid): what an actor that
        // ignores the history could at best do with a linear law.
        let memoryless = (1..=40)
            .map(|k| evaluate_controller(&c, |x, _| (-0.25 * k as f32 * x).clamp(-1.0, 1.0)))
            .fold(f32::INFINITY, f32::min);
        let curve = train(&c, &device);
        eprintln!(
            "zero-force cost {zero:.2}, best memoryless u = -k x cost {memoryless:.2}, full-state PD cost {oracle:.2}"
        );
        for p in &curve {
            eprintln!(
                "env steps {:5}  iterations {:5}  eval cost {:7.2}  decoder velocity mse {:?}",
                p.env_steps, p.iterations, p.eval_cost, p.decoder_velocity_mse
            );
        }
        assert!(
            RETURN_THRESHOLD < 0.5 * memoryless,
            "threshold must demand memory"
        );
        let first = &curve[0];
        let last = curve.last().unwrap();
        assert!(
            last.eval_cost <= RETURN_THRESHOLD,
            "final eval cost {} > {RETURN_THRESHOLD}",
            last.eval_cost
        );
        let (m0, m1) = (
            first.decoder_velocity_mse.unwrap(),
            last.decoder_velocity_mse.unwrap(),
        );
        assert!(m1 <= 0.2 * m0, "decoder velocity mse {m0} -> {m1}");
    }
}
