//! The learner: online networks, target copies and one Adam state per step, and one Shared-TD3
//! iteration on a mini-batch as the paper's Policy module section gives it, in three blocks:
//! the decoder step, the critic step and (every `policy_delay` iterations) the actor step,
//! followed by the soft target updates.

use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::TensorData;
use burn::tensor::activation::log_sigmoid;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use super::config::{DecoderTarget, PriorTarget, SharedTd3Config, TargetLoss, Variant};
use super::policy::Policy;
use super::polyak::{CollectParams, soft_update};
use crate::rl::models::{
    Actor, ActorConfig, TemporalDecoder, TemporalDecoderConfig, TemporalEncoder, TwinCritic,
    TwinCriticConfig,
};
use crate::rl::replay::Batch;

/// Losses of one iteration (batch means).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UpdateStats {
    pub iteration: u64,
    /// The decoder step's weighted loss (shared-td3 only).
    pub decoder_loss: Option<f32>,
    /// Per target group: unweighted loss, summed over the group's elements, batch mean.
    pub decoder_group_losses: Vec<f32>,
    pub critic_loss: f32,
    /// Mean of `Q_1(s, a)` over the batch.
    pub q1_mean: f32,
    /// The actor step's loss (mean `Q_1` of the actor's actions), on actor iterations.
    pub actor_loss: Option<f32>,
}

/// Gradients of one actor step, before they are applied (exposed for the routing test).
pub struct ActorGradients {
    pub loss: Tensor<1>,
    pub grads: burn::tensor::Gradients,
}

/// The Adam state of one of the three steps.
pub(crate) struct StepOptimizer(pub(crate) ModuleOptimizer);

impl StepOptimizer {
    pub(crate) fn fresh() -> Self {
        Self(crate::rl::fused_adam::FusedAdam::module_optimizer())
    }

    fn step<M: burn::module::Module>(&mut self, lr: f64, module: M, grads: GradientsParams) -> M {
        self.0.step(lr, module, grads)
    }
}

/// The learner: online networks, target copies, one Adam state per step.
pub struct SharedTd3 {
    pub(crate) config: SharedTd3Config,
    device: Device,
    /// `q_T` (shared variants) or the critics' own LSTM (standard-td3).
    pub encoder: TemporalEncoder,
    /// The actor's own LSTM (standard-td3 only).
    pub actor_encoder: Option<TemporalEncoder>,
    pub decoder: Option<TemporalDecoder>,
    pub actor: Actor,
    pub critic: TwinCritic,
    pub target_encoder: TemporalEncoder,
    pub target_actor_encoder: Option<TemporalEncoder>,
    pub target_actor: Actor,
    pub target_critic: TwinCritic,
    pub(crate) opt_decoder_step: StepOptimizer,
    pub(crate) opt_critic_step: StepOptimizer,
    pub(crate) opt_actor_step: StepOptimizer,
    pub(crate) iteration: u64,
    pub(crate) noise_rng: ChaCha8Rng,
}

impl SharedTd3 {
    /// Builds all networks on `device` (an autodiff device, see `device::training_device`).
    pub fn new(config: SharedTd3Config, device: &Device) -> Self {
        let c = &config;
        let l = &c.learner;
        let encoder = c.encoder(1).init(device);
        let actor_encoder = (l.variant == Variant::StandardTd3).then(|| c.encoder(2).init(device));
        let decoder = l.variant.has_decoder().then(|| {
            TemporalDecoderConfig::new()
                .with_d_encoding(l.d_hidden)
                .with_hidden(l.hidden)
                .with_d_target(c.d_target())
                .with_seed(c.network_seed(3))
                .init(device)
        });
        let actor = ActorConfig::new()
            .with_d_encoding(l.d_hidden)
            .with_d_state(c.d_actor)
            .with_hidden(l.hidden)
            .with_d_action(c.d_action)
            .with_residual(l.residual_actor)
            .with_seed(c.network_seed(4))
            .init(device);
        let critic = TwinCriticConfig::new()
            .with_d_encoding(l.d_hidden)
            .with_d_state(c.d_critic)
            .with_d_action(c.d_action)
            .with_hidden(l.hidden)
            .with_seed(c.network_seed(5))
            .init(device);
        Self {
            target_encoder: encoder.valid(),
            target_actor_encoder: actor_encoder.as_ref().map(|e| e.valid()),
            target_actor: actor.valid(),
            target_critic: critic.valid(),
            encoder,
            actor_encoder,
            decoder,
            actor,
            critic,
            opt_decoder_step: StepOptimizer::fresh(),
            opt_critic_step: StepOptimizer::fresh(),
            opt_actor_step: StepOptimizer::fresh(),
            iteration: 0,
            noise_rng: ChaCha8Rng::seed_from_u64(config.seed ^ 0x5eed_0f40_1ce0_0000),
            device: device.clone(),
            config,
        }
    }

    pub fn config(&self) -> &SharedTd3Config {
        &self.config
    }

    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// One Shared-TD3 iteration on `batch` (tensors on the learner's device): the decoder
    /// step (shared-td3 only), the critic step, and every `policy_delay` iterations the actor
    /// step followed by the soft target updates.
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        // On a rayon worker, the parallel ops inside hand their parts to the other workers
        // directly, instead of a round trip through a waiting outside thread for each op.
        rayon::scope(|_| self.update_here(batch))
    }

    fn update_here(&mut self, batch: &Batch) -> UpdateStats {
        let (decoder, (critic_loss, q1_mean)) = if self.decoder.is_some() {
            // The critic step's target needs only the target networks, which the decoder step
            // leaves alone: it runs beside the decoder step.
            let noise = self.target_noise(batch);
            let targets = Targets {
                encoder: &self.target_encoder,
                actor_encoder: self.target_actor_encoder.as_ref(),
                actor: &self.target_actor,
                critic: &self.target_critic,
                gamma: self.config.learner.gamma,
            };
            let (encoder, dec, opt) = (
                &mut self.encoder,
                &mut self.decoder,
                &mut self.opt_decoder_step,
            );
            let config = &self.config;
            let (target_q, decoder) = beside(
                || targets.q_value(batch, noise),
                || decoder_step_on(encoder, dec, opt, config, batch),
            );
            (Some(decoder), self.critic_step_with(batch, target_q))
        } else {
            (None, self.critic_step(batch))
        };
        let mut actor_loss = None;
        if self
            .iteration
            .is_multiple_of(self.config.learner.policy_delay)
        {
            actor_loss = Some(self.actor_step(batch));
            self.soft_update_targets();
        }
        let (decoder_loss, decoder_group_losses) = match decoder {
            Some((loss, groups)) => (Some(loss), groups),
            None => (None, Vec::new()),
        };
        let stats = UpdateStats {
            iteration: self.iteration,
            decoder_loss,
            decoder_group_losses,
            critic_loss,
            q1_mean,
            actor_loss,
        };
        self.iteration += 1;
        stats
    }
}

/// Step 1, the decoder step (the paper's Policy module section, Shared-TD3 Algorithm).
impl SharedTd3 {
    /// Step 1: `y_hat = p_T(q_T(s_T))`; `L_TD`; update `p_T` and `q_T`. Returns the weighted
    /// loss and the per-group losses. Panics for the variants without a decoder.
    pub fn decoder_step(&mut self, batch: &Batch) -> (f32, Vec<f32>) {
        decoder_step_on(
            &mut self.encoder,
            &mut self.decoder,
            &mut self.opt_decoder_step,
            &self.config,
            batch,
        )
    }

    /// The decoder's per-group losses on `batch` without training (none for the ablations).
    pub fn decoder_eval(&self, batch: &Batch) -> Option<Vec<f32>> {
        let decoder = self.decoder.as_ref()?.valid();
        let x = self
            .encoder
            .valid()
            .forward(batch.s_t.clone().inner(), batch.mask.clone().inner());
        let (_, groups) = decoder_loss_fn(
            &self.config.decoder_targets,
            decoder.forward(x),
            batch.y.clone().inner(),
        );
        Some(groups)
    }

    /// The decoder's estimate `y_hat: [B, d_target]` (raw: logits for the BCE groups) for a batch
    /// of windows `s_t: [B, n, d_lag]`, `mask: [B, n]`, without gradient; `None` for the ablations.
    pub fn decode(&self, s_t: Tensor<3>, mask: Tensor<2>) -> Option<Tensor<2>> {
        let decoder = self.decoder.as_ref()?.valid();
        Some(decoder.forward(self.encoder.valid().forward(s_t.inner(), mask.inner())))
    }
}

/// [`SharedTd3::decoder_step`] on the parts it touches.
fn decoder_step_on(
    encoder: &mut TemporalEncoder,
    decoder: &mut Option<TemporalDecoder>,
    opt: &mut StepOptimizer,
    config: &SharedTd3Config,
    batch: &Batch,
) -> (f32, Vec<f32>) {
    let dec = decoder
        .take()
        .expect("decoder_step needs the shared-td3 variant");
    let x = encoder.forward(batch.s_t.clone(), batch.mask.clone()); // [B, H]
    let y_hat = dec.forward(x); // [B, d_target]
    let (loss, groups) = decoder_loss_fn(&config.decoder_targets, y_hat, batch.y.clone());
    let mut grads = loss.backward();
    let g_enc = GradientsParams::from_module(&mut grads, encoder);
    let g_dec = GradientsParams::from_module(&mut grads, &dec);
    let l = &config.learner;
    *decoder = Some(opt.step(l.lr, dec, g_dec));
    *encoder = opt.step(l.lr * l.decoder_encoder_lr_scale, encoder.clone(), g_enc);
    (scalar(loss), groups)
}

/// `L_TD = sum_g w_g L_g`: per group, the loss summed over the group's elements and averaged
/// over the batch. Returns the weighted total and each group's unweighted value.
pub fn decoder_loss_fn(
    targets: &[DecoderTarget],
    y_hat: Tensor<2>,
    y: Tensor<2>,
) -> (Tensor<1>, Vec<f32>) {
    let [batch, _] = y.dims();
    let mut total: Option<Tensor<1>> = None;
    let mut groups = Vec::with_capacity(targets.len());
    let mut col = 0;
    for t in targets {
        let p = y_hat.clone().narrow(1, col, t.width); // [B, width]
        let q = y.clone().narrow(1, col, t.width); // [B, width]
        col += t.width;
        let per_elem = match t.loss {
            TargetLoss::Mse => (p - q).powi_scalar(2),
            TargetLoss::Bce => {
                // -(y log s(z) + (1 - y) log s(-z)), stable for any logit z.
                let pos = log_sigmoid(p.clone()) * q.clone();
                let neg = log_sigmoid(p.neg()) * q.neg().add_scalar(1.0);
                (pos + neg).neg()
            }
        };
        let group = per_elem.sum().div_scalar(batch as f64); // [1]
        groups.push(scalar(group.clone()));
        let weighted = group.mul_scalar(t.weight);
        total = Some(match total {
            Some(acc) => acc + weighted,
            None => weighted,
        });
    }
    (total.expect("at least one decoder target group"), groups)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_data().try_to_vec::<f32>().expect("f32 scalar")[0]
}

/// Step 2, the critic step (the paper's Policy module section, Shared-TD3 Algorithm).
impl SharedTd3 {
    /// Step 2: `x' = q_T'(s'_T)`; `a' = pi'(x', s'_A) + clip(N(0, sigma^2), -c, c)`;
    /// `Q'_v = cost + gamma max_i Q_i'(x', [s'_C, a'])`; loss on `Q_i(q_T(s_T), [s_C, a]) - Q'_v`
    /// (sum of the two critics' mean squared errors); update `Q_i` and `q_T` (the critics' LSTM
    /// for standard-td3; at `lr` times `learner.critic_encoder_lr_scale`). Returns the loss and
    /// the batch mean of `Q_1`.
    pub fn critic_step(&mut self, batch: &Batch) -> (f32, f32) {
        let noise = self.target_noise(batch);
        let targets = self.targets();
        let (target_q, (q1, q2)) =
            beside(|| targets.q_value(batch, noise), || self.online_q(batch));
        self.critic_update(target_q, q1, q2)
    }

    /// The critic step with its target `Q'_v` computed already (untracked, `[B, 1]`).
    fn critic_step_with(&mut self, batch: &Batch, target_q: Tensor<2>) -> (f32, f32) {
        let (q1, q2) = self.online_q(batch);
        self.critic_update(target_q, q1, q2)
    }

    /// Both critics at the batch's own actions, tracked: `Q_i(q_T(s_T), [s_C, a])`, `[B, 1]` x2.
    fn online_q(&self, batch: &Batch) -> (Tensor<2>, Tensor<2>) {
        let x = self.encoder.forward(batch.s_t.clone(), batch.mask.clone()); // [B, H]
        self.critic
            .forward(x, batch.s_c.clone(), batch.action.clone())
    }

    /// The critic loss against the target, its backward pass and the Adam steps.
    fn critic_update(&mut self, target_q: Tensor<2>, q1: Tensor<2>, q2: Tensor<2>) -> (f32, f32) {
        let target_q = target_q.autodiff(); // [B, 1], constant
        let q1_mean = scalar(q1.clone().mean());
        let loss =
            (q1 - target_q.clone()).powi_scalar(2).mean() + (q2 - target_q).powi_scalar(2).mean();
        let mut grads = loss.backward();
        let g_enc = GradientsParams::from_module(&mut grads, &self.encoder);
        let g_critic = GradientsParams::from_module(&mut grads, &self.critic);
        let l = &self.config.learner;
        let (lr, lr_enc) = (l.lr, l.lr * l.critic_encoder_lr_scale);
        self.critic = self.opt_critic_step.step(lr, self.critic.clone(), g_critic);
        self.encoder = self
            .opt_critic_step
            .step(lr_enc, self.encoder.clone(), g_enc);
        (scalar(loss), q1_mean)
    }

    /// The target policy smoothing noise `clip(N(0, sigma^2), -c, c)`: `[B, d_action]`.
    fn target_noise(&mut self, batch: &Batch) -> Tensor<2> {
        let c = &self.config.learner;
        let [b, _] = batch.next_s_a.dims();
        let d_a = self.config.d_action;
        let normal = Normal::new(0.0, c.policy_noise).expect("policy_noise must be >= 0");
        let noise: Vec<f32> = (0..b * d_a)
            .map(|_| {
                normal
                    .sample(&mut self.noise_rng)
                    .clamp(-c.noise_clip, c.noise_clip) as f32
            })
            .collect();
        Tensor::from_data(
            TensorData::new(noise, [b, d_a]),
            &self.device.clone().without_autodiff(),
        )
    }

    fn targets(&self) -> Targets<'_> {
        Targets {
            encoder: &self.target_encoder,
            actor_encoder: self.target_actor_encoder.as_ref(),
            actor: &self.target_actor,
            critic: &self.target_critic,
            gamma: self.config.learner.gamma,
        }
    }
}

/// `(side(), main())`, with `side` on a rayon worker while the calling thread runs `main` when
/// the pool has more than one thread, one after the other otherwise; the results are the same
/// either way. `main` stays on the calling thread because burn's autodiff graph follows the
/// thread that records it: tracked work there, untracked work (`side`) on the worker.
fn beside<A: Send, B>(side: impl FnOnce() -> A + Send, main: impl FnOnce() -> B) -> (A, B) {
    if rayon::current_num_threads() < 2 {
        let a = side();
        return (a, main());
    }
    let mut a = None;
    let b = rayon::in_place_scope(|scope| {
        scope.spawn(|_| a = Some(side()));
        main()
    });
    (a.expect("the scope waits for its spawned job"), b)
}

/// The target networks, borrowed for the critic step's target.
struct Targets<'a> {
    encoder: &'a TemporalEncoder,
    actor_encoder: Option<&'a TemporalEncoder>,
    actor: &'a Actor,
    critic: &'a TwinCritic,
    gamma: f64,
}

impl Targets<'_> {
    /// `Q'_v = cost + gamma * (1 - done) * max(Q_1', Q_2')` at `(x', [s'_C, a'])` with
    /// `a' = clamp(pi'(x', s'_A) + noise, -1, 1)`. `x'` from the target encoder is shared by the
    /// target actor and both target critics (standard-td3: the target actor uses its own target
    /// LSTM).
    fn q_value(&self, batch: &Batch, noise: Tensor<2>) -> Tensor<2> {
        let next_s_t = batch.next_s_t.clone().inner();
        let next_mask = batch.next_mask.clone().inner();
        let x_next = self.encoder.forward(next_s_t.clone(), next_mask.clone()); // [B, H]
        let x_next_actor = match self.actor_encoder {
            Some(enc) => enc.forward(next_s_t, next_mask),
            None => x_next.clone(),
        };
        let a_next = self
            .actor
            .forward(x_next_actor, batch.next_s_a.clone().inner()); // [B, A]
        let a_next = (a_next + noise).clamp(-1.0, 1.0); // [B, A]
        let (q1, q2) = self
            .critic
            .forward(x_next, batch.next_s_c.clone().inner(), a_next);
        let not_done = batch.done.clone().inner().neg().add_scalar(1.0); // [B, 1]
        batch.cost.clone().inner() + q1.max_pair(q2) * not_done * self.gamma // [B, 1]
    }
}

/// Step 3, the actor step, every `policy_delay` iterations, and the soft target updates (the
/// paper's Policy module section, Shared-TD3 Algorithm).
impl SharedTd3 {
    /// Step 3: `x = q_T(s_T)`; minimise `Q_1(x, [s_C, pi(x, s_A)])` with `x` detached at `Q_1`'s
    /// direct input; update `pi` and `q_T` (the actor's LSTM for standard-td3). The critics'
    /// gradients are computed on the way to `dQ_1/da` but never applied. Returns the loss.
    pub fn actor_step(&mut self, batch: &Batch) -> f32 {
        let ActorGradients { loss, mut grads } = self.actor_gradients(batch);
        let lr = self.config.learner.lr;
        let g_actor = GradientsParams::from_module(&mut grads, &self.actor);
        self.actor = self.opt_actor_step.step(lr, self.actor.clone(), g_actor);
        match self.actor_encoder.take() {
            Some(actor_enc) => {
                let g_enc = GradientsParams::from_module(&mut grads, &actor_enc);
                self.actor_encoder = Some(self.opt_actor_step.step(lr, actor_enc, g_enc));
            }
            None => {
                let g_enc = GradientsParams::from_module(&mut grads, &self.encoder);
                self.encoder = self.opt_actor_step.step(lr, self.encoder.clone(), g_enc);
            }
        }
        scalar(loss)
    }

    /// Step 3's loss and its gradients, not yet applied. Gradient reaches the (actor-side)
    /// encoder only through `pi`: `Q_1`'s direct encoding input is detached (shared variants) or
    /// comes from the critics' own LSTM without tracking (standard-td3). The critics appear in
    /// the graph only to carry `dQ_1/da`; their gradients are never applied.
    pub fn actor_gradients(&self, batch: &Batch) -> ActorGradients {
        let (x_actor, x_critic) = match &self.actor_encoder {
            Some(actor_enc) => {
                let critic_enc = self.encoder.valid();
                let (x_c, x_a) = beside(
                    || critic_enc.forward(batch.s_t.clone().inner(), batch.mask.clone().inner()),
                    || actor_enc.forward(batch.s_t.clone(), batch.mask.clone()), // [B, H]
                );
                (x_a, x_c.autodiff()) // x_c: [B, H], constant
            }
            None => {
                let x = self.encoder.forward(batch.s_t.clone(), batch.mask.clone()); // [B, H]
                (x.clone(), x.detach())
            }
        };
        let a = self.actor.forward(x_actor, batch.s_a.clone()); // [B, A]
        let q1 = self
            .critic
            .forward_q1(x_critic, batch.s_c.clone(), a.clone()); // [B, 1]
        let w = self.config.learner.pilot_prior_at(self.iteration);
        // The normalised form whenever a prior is configured, also once an anneal reaches 0.
        let normalised = w > 0.0 || self.config.learner.pilot_prior_final.is_some();
        let loss = if normalised {
            let scale = q1.clone().abs().mean().detach() + 1e-6;
            let prior = match (&batch.prior, self.config.learner.prior_target) {
                (Some(p), PriorTarget::Guide) => p.clone(),
                _ => crate::rl::models::pilot_action(batch.s_a.clone()),
            }
            .detach();
            q1.mean() / scale + (a - prior).powi_scalar(2).mean() * w
        } else {
            q1.mean()
        };
        let grads = loss.backward();
        ActorGradients { loss, grads }
    }

    /// Polyak averaging `theta' <- tau * theta + (1 - tau) * theta'` of every target copy.
    fn soft_update_targets(&mut self) {
        let tau = self.config.learner.tau;
        self.target_encoder = soft_update(self.target_encoder.clone(), &self.encoder, tau);
        if let (Some(t), Some(o)) = (self.target_actor_encoder.take(), &self.actor_encoder) {
            self.target_actor_encoder = Some(soft_update(t, o, tau));
        }
        self.target_actor = soft_update(self.target_actor.clone(), &self.actor, tau);
        self.target_critic = soft_update(self.target_critic.clone(), &self.critic, tau);
    }
}

/// Acting and inspection.
impl SharedTd3 {
    /// The deterministic policy on a batch of observations, without noise and without gradient:
    /// `s_t: [B, n, d_lag]`, `mask: [B, n]`, `s_a: [B, d_actor]` -> `[B, d_action]` in [-1, 1].
    /// Callers switch the photo/red/green outputs on when positive ([`crate::rl::action_switches`]).
    pub fn act(&self, s_t: Tensor<3>, mask: Tensor<2>, s_a: Tensor<2>) -> Tensor<2> {
        let enc = self.actor_encoder.as_ref().unwrap_or(&self.encoder).valid();
        let x = enc.forward(s_t.inner(), mask.inner());
        self.actor.valid().forward(x, s_a.inner())
    }

    /// The acting networks as they are now, on the plain device (what the collector runs).
    pub fn policy(&self) -> Policy {
        Policy {
            encoder: self.actor_encoder.as_ref().unwrap_or(&self.encoder).valid(),
            actor: self.actor.valid(),
        }
    }

    /// Every float parameter of the online and target networks, in a fixed order (for health
    /// checks and the bit-identity tests).
    pub fn parameters(&self) -> Vec<f32> {
        let mut c = CollectParams(Vec::new());
        self.encoder.visit(&mut c);
        if let Some(m) = &self.actor_encoder {
            m.visit(&mut c);
        }
        if let Some(m) = &self.decoder {
            m.visit(&mut c);
        }
        self.actor.visit(&mut c);
        self.critic.visit(&mut c);
        self.target_encoder.visit(&mut c);
        if let Some(m) = &self.target_actor_encoder {
            m.visit(&mut c);
        }
        self.target_actor.visit(&mut c);
        self.target_critic.visit(&mut c);
        c.0.into_iter()
            .flat_map(|t| t.into_data().try_to_vec::<f32>().expect("f32 parameters"))
            .collect()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::config::LearnerConfig;
    use super::super::polyak::values;
    use super::*;
    use crate::rl::replay::HostBatch;

    pub(crate) fn device() -> Device {
        Device::flex().autodiff()
    }

    pub(crate) fn small(variant: Variant) -> SharedTd3Config {
        SharedTd3Config::new()
            .with_learner(LearnerConfig {
                variant,
                d_hidden: 8,
                hidden: [16, 16],
                seq_len: 4,
                ..LearnerConfig::default()
            })
            .with_d_lag(5)
            .with_d_actor(3)
            .with_d_critic(4)
            .with_d_action(2)
            .with_decoder_targets(vec![
                DecoderTarget {
                    name: "a".into(),
                    width: 2,
                    loss: TargetLoss::Mse,
                    weight: 1.0,
                },
                DecoderTarget {
                    name: "b".into(),
                    width: 1,
                    loss: TargetLoss::Bce,
                    weight: 1.5,
                },
                DecoderTarget {
                    name: "c".into(),
                    width: 1,
                    loss: TargetLoss::Bce,
                    weight: 1.5,
                },
            ])
            .with_seed(11)
    }

    pub(crate) fn batch(c: &SharedTd3Config, seed: u64) -> Batch {
        let rc = c.replay_config(1, 2);
        HostBatch::synthetic(&rc, 6, seed).to_device(&rc, &device())
    }

    fn grad_values(enc: &TemporalEncoder, grads: &burn::tensor::Gradients) -> Vec<f32> {
        let mut out = enc
            .w_ih
            .val()
            .grad(grads)
            .expect("w_ih grad")
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        out.extend(
            enc.w_hh
                .val()
                .grad(grads)
                .expect("w_hh grad")
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
        );
        out.extend(
            enc.bias
                .val()
                .grad(grads)
                .expect("bias grad")
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
        );
        out
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// The encoder's gradient through the actor path alone, by the chain rule in two explicit
    /// stages: `g_a = dQ_1/da` at the current point, then `d/dtheta sum(pi(q_T(s_T), s_A) * g_a)`.
    fn actor_path_reference(l: &SharedTd3, b: &Batch, enc: &TemporalEncoder) -> Vec<f32> {
        let x_actor = enc
            .valid()
            .forward(b.s_t.clone().inner(), b.mask.clone().inner());
        let x_critic = l
            .encoder
            .valid()
            .forward(b.s_t.clone().inner(), b.mask.clone().inner());
        let a = l
            .actor
            .valid()
            .forward(x_actor, b.s_a.clone().inner())
            .autodiff()
            .require_grad();
        let q = l
            .critic
            .forward_q1(x_critic.autodiff(), b.s_c.clone(), a.clone())
            .mean();
        let g_a = a.grad(&q.backward()).expect("dQ/da");
        let x = enc.forward(b.s_t.clone(), b.mask.clone());
        let surrogate = (l.actor.forward(x, b.s_a.clone()) * g_a.autodiff()).sum();
        grad_values(enc, &surrogate.backward())
    }

    #[test]
    fn actor_step_routes_encoder_gradient_through_the_actor_only() {
        for variant in [
            Variant::SharedTd3,
            Variant::NoTemporalDecoder,
            Variant::StandardTd3,
        ] {
            let c = small(variant);
            let mut l = SharedTd3::new(c.clone(), &device());
            // Move away from the initial weights so that the check is not at a special point.
            for k in 0..3 {
                l.update(&batch(&c, 100 + k));
            }
            let b = batch(&c, 7);
            let enc = l.actor_encoder.as_ref().unwrap_or(&l.encoder);
            let got = grad_values(enc, &l.actor_gradients(&b).grads);
            let reference = actor_path_reference(&l, &b, enc);
            let scale = reference.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(scale > 1e-6, "{variant:?}: degenerate gradient");
            let err = max_abs_diff(&got, &reference);
            assert!(
                err <= 1e-4 * scale,
                "{variant:?}: actor-path gradient differs by {err} (scale {scale})"
            );
            if variant != Variant::StandardTd3 {
                // Negative control: without the detach, Q_1's direct input adds a second path
                // and the encoder's gradient changes measurably.
                let x = l.encoder.forward(b.s_t.clone(), b.mask.clone());
                let a = l.actor.forward(x.clone(), b.s_a.clone());
                let q = l.critic.forward_q1(x, b.s_c.clone(), a).mean();
                let undetached = grad_values(&l.encoder, &q.backward());
                assert!(
                    max_abs_diff(&undetached, &reference) > 1e-3 * scale,
                    "{variant:?}: control"
                );
            } else {
                // The critics' own LSTM is outside the actor step's graph.
                let grads = l.actor_gradients(&b).grads;
                assert!(l.encoder.w_ih.val().grad(&grads).is_none());
            }
        }
    }

    #[test]
    fn actor_step_leaves_critics_untouched_and_moves_actor_and_encoder() {
        for variant in Variant::ALL {
            let c = small(variant);
            let mut l = SharedTd3::new(c.clone(), &device());
            l.update(&batch(&c, 1));
            let b = batch(&c, 2);
            let critic_before = values(&l.critic);
            let critic_enc_before = values(&l.encoder);
            let actor_before = values(&l.actor);
            let actor_enc_before = values(l.actor_encoder.as_ref().unwrap_or(&l.encoder));
            let targets_before = (values(&l.target_critic), values(&l.target_encoder));
            l.actor_step(&b);
            assert_eq!(
                values(&l.critic),
                critic_before,
                "{variant:?}: critics changed"
            );
            assert_eq!(
                (values(&l.target_critic), values(&l.target_encoder)),
                targets_before
            );
            assert_ne!(
                values(&l.actor),
                actor_before,
                "{variant:?}: actor did not move"
            );
            let actor_enc_after = values(l.actor_encoder.as_ref().unwrap_or(&l.encoder));
            assert_ne!(
                actor_enc_after, actor_enc_before,
                "{variant:?}: encoder did not move"
            );
            if variant == Variant::StandardTd3 {
                assert_eq!(values(&l.encoder), critic_enc_before, "critic LSTM changed");
            }
        }
    }

    /// How far one step from a fresh learner moves the encoder the critics read and the step's
    /// other network, with `set` applied to the config first.
    fn first_step_moves(
        variant: Variant,
        set: impl Fn(&mut LearnerConfig),
        step: impl Fn(&mut SharedTd3, &Batch),
        other: impl Fn(&SharedTd3) -> Vec<Vec<f32>>,
    ) -> (Vec<f32>, Vec<f32>) {
        let mut c = small(variant);
        set(&mut c.learner);
        let mut l = SharedTd3::new(c.clone(), &device());
        let (enc0, other0) = (values(&l.encoder), other(&l));
        step(&mut l, &batch(&c, 3));
        let diff = |a: Vec<Vec<f32>>, b: Vec<Vec<f32>>| -> Vec<f32> {
            a.concat()
                .iter()
                .zip(b.concat())
                .map(|(x, y)| x - y)
                .collect()
        };
        (diff(values(&l.encoder), enc0), diff(other(&l), other0))
    }

    /// From the same start, the encoder's move at a scale of 0.25 is a quarter of its move at 1
    /// (Adam's first step is `lr` times the gradient's sign), at 0 there is none, and the other
    /// network moves the same at every scale.
    fn assert_scaled_moves(what: &str, moves: impl Fn(f64) -> (Vec<f32>, Vec<f32>)) {
        let (enc_full, other_full) = moves(1.0);
        let (enc_quarter, other_quarter) = moves(0.25);
        let (enc_none, other_none) = moves(0.0);
        let biggest = max_abs_diff(&enc_full, &vec![0.0; enc_full.len()]);
        assert!(
            biggest > 1e-5,
            "{what}: the encoder did not move at scale 1"
        );
        let quarter: Vec<f32> = enc_full.iter().map(|f| 0.25 * f).collect();
        let quarter_err = max_abs_diff(&quarter, &enc_quarter);
        assert!(
            quarter_err < 1e-3 * biggest,
            "{what}: scale 0.25 moved the encoder by {quarter_err} off a quarter"
        );
        assert!(
            enc_none.iter().all(|d| *d == 0.0),
            "{what}: scale 0 moved it"
        );
        assert_eq!(
            other_full, other_quarter,
            "{what}: the other network depends on the scale"
        );
        assert_eq!(
            other_full, other_none,
            "{what}: the other network depends on the scale"
        );
    }

    /// The critic step moves the encoder the critics read at `lr` times
    /// `critic_encoder_lr_scale` and the critics at `lr`.
    #[test]
    fn critic_step_moves_the_encoder_at_its_scaled_rate() {
        for variant in Variant::ALL {
            assert_scaled_moves(&format!("{variant:?} critic step"), |scale| {
                first_step_moves(
                    variant,
                    |l| l.critic_encoder_lr_scale = scale,
                    |l, b| {
                        l.critic_step(b);
                    },
                    |l| values(&l.critic),
                )
            });
        }
    }

    /// The decoder step moves `q_T` at `lr` times `decoder_encoder_lr_scale` and `p_T` at `lr`.
    #[test]
    fn decoder_step_moves_the_encoder_at_its_scaled_rate() {
        assert_scaled_moves("decoder step", |scale| {
            first_step_moves(
                Variant::SharedTd3,
                |l| l.decoder_encoder_lr_scale = scale,
                |l, b| {
                    l.decoder_step(b);
                },
                |l| values(l.decoder.as_ref().unwrap()),
            )
        });
    }

    /// With a dominant pilot prior the actor step pulls the actor onto the action that repeats
    /// the pilot; the residual actor starts there already.
    #[test]
    fn pilot_prior_pulls_the_actor_to_the_pilot() {
        let gap = |l: &SharedTd3, b: &Batch| {
            let a = l.act(b.s_t.clone(), b.mask.clone(), b.s_a.clone());
            let p = crate::rl::models::pilot_action(b.s_a.clone().inner());
            scalar((a - p).abs().mean())
        };
        let base = SharedTd3Config::new()
            .with_learner(LearnerConfig {
                d_hidden: 8,
                hidden: [16, 16],
                seq_len: 4,
                pilot_prior: 50.0,
                ..LearnerConfig::default()
            })
            .with_seed(5);
        let b = batch(&base, 3);
        let mut plain = SharedTd3::new(base.clone(), &device());
        let before = gap(&plain, &b);
        for _ in 0..150 {
            plain.actor_step(&b);
        }
        let after = gap(&plain, &b);
        assert!(after < 0.5 * before, "gap {before} -> {after}");
        let mut residual_cfg = base;
        residual_cfg.learner.residual_actor = true;
        let residual = SharedTd3::new(residual_cfg, &device());
        assert!(gap(&residual, &b) < 0.05, "{}", gap(&residual, &b));
    }

    /// With the guide as the prior's target, a dominant prior pulls the actor onto the batch's
    /// prior actions, not onto the pilot; a batch without them falls back to the pilot.
    #[test]
    fn a_guide_prior_pulls_the_actor_to_the_batch_prior() {
        let cfg = SharedTd3Config::new()
            .with_learner(LearnerConfig {
                d_hidden: 8,
                hidden: [16, 16],
                seq_len: 4,
                pilot_prior: 50.0,
                prior_target: PriorTarget::Guide,
                ..LearnerConfig::default()
            })
            .with_seed(5);
        let mut b = batch(&cfg, 3);
        let target = Tensor::<2>::from_data(
            TensorData::new(
                (0..6 * 7).map(|i| ((i % 7) as f32 - 3.0) / 4.0).collect(),
                [6, 7],
            ),
            &device(),
        );
        b.prior = Some(target.clone());
        let gap = |l: &SharedTd3, b: &Batch, to: Tensor<2>| {
            let a = l.act(b.s_t.clone(), b.mask.clone(), b.s_a.clone());
            scalar((a - to).abs().mean())
        };
        let mut l = SharedTd3::new(cfg.clone(), &device());
        let before = gap(&l, &b, target.clone());
        for _ in 0..150 {
            l.actor_step(&b);
        }
        let after = gap(&l, &b, target.clone());
        assert!(after < 0.5 * before, "gap {before} -> {after}");
        // No prior actions in the batch: the pilot's.
        let mut plain = b.clone();
        plain.prior = None;
        let pilot = crate::rl::models::pilot_action(plain.s_a.clone().inner());
        let mut l = SharedTd3::new(cfg, &device());
        let before = gap(&l, &plain, pilot.clone());
        for _ in 0..150 {
            l.actor_step(&plain);
        }
        assert!(gap(&l, &plain, pilot) < 0.5 * before);
    }

    #[test]
    fn decoder_loss_sums_elements_and_averages_the_batch() {
        let dev = Device::flex();
        let targets = vec![
            DecoderTarget {
                name: "v".into(),
                width: 2,
                loss: TargetLoss::Mse,
                weight: 2.0,
            },
            DecoderTarget {
                name: "r".into(),
                width: 1,
                loss: TargetLoss::Bce,
                weight: 1.5,
            },
        ];
        let y_hat = Tensor::<2>::from_data(
            TensorData::new(vec![1.0, 2.0, 0.0, 0.0, 0.0, 3.0], [2, 3]),
            &dev,
        );
        let y = Tensor::<2>::from_data(
            TensorData::new(vec![0.0, 0.0, 1.0, 1.0, 1.0, 0.0], [2, 3]),
            &dev,
        );
        let (total, groups) = decoder_loss_fn(&targets, y_hat, y);
        // MSE group: rows (1 + 4) and (1 + 1) -> mean 3.5.
        // BCE group: row 1 logit 0, y 1 -> ln 2; row 2 logit 3, y 0 -> ln(1 + e^3).
        let bce = (2f32.ln() + (1.0 + 3f32.exp()).ln()) / 2.0;
        assert!((groups[0] - 3.5).abs() < 1e-5);
        assert!((groups[1] - bce).abs() < 1e-5);
        assert!((scalar(total) - (2.0 * 3.5 + 1.5 * bce)).abs() < 1e-4);
    }

    #[test]
    fn same_seed_same_updates_bit_for_bit() {
        let run = |seed| {
            let c = small(Variant::SharedTd3).with_seed(seed);
            let mut l = SharedTd3::new(c.clone(), &device());
            let stats: Vec<UpdateStats> = (0..4).map(|k| l.update(&batch(&c, k))).collect();
            (stats, values(&l.target_actor))
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5).1, run(6).1);
    }

    /// `update` runs parts of an iteration side by side when the pool has threads to spare;
    /// the results must not depend on it: one thread, three threads, and the steps called one
    /// after another in the paper's order give the same parameters bit for bit.
    #[test]
    fn updates_do_not_depend_on_threads_or_overlap() {
        let pool = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
        };
        for variant in Variant::ALL {
            let c = small(variant);
            let run = |threads: usize| {
                pool(threads).install(|| {
                    let mut l = SharedTd3::new(c.clone(), &device());
                    for k in 0..4 {
                        l.update(&batch(&c, k));
                    }
                    l.parameters()
                })
            };
            let sequential = pool(1).install(|| {
                let mut l = SharedTd3::new(c.clone(), &device());
                for k in 0..4 {
                    let b = batch(&c, k);
                    if l.decoder.is_some() {
                        // The decoder step leaves the target networks and the noise alone, so
                        // the critic step after it draws the same noise as `update`.
                        l.decoder_step(&b);
                    }
                    l.critic_step(&b);
                    if k % 2 == 0 {
                        l.actor_step(&b);
                        l.soft_update_targets();
                    }
                    l.iteration += 1;
                }
                l.parameters()
            });
            let one = run(1);
            assert_eq!(one, run(3), "{variant:?}: 1 vs 3 threads");
            assert_eq!(one, sequential, "{variant:?}: update vs the steps in order");
        }
    }

    #[test]
    fn variants_select_their_networks_and_steps() {
        for variant in Variant::ALL {
            let c = small(variant);
            let mut l = SharedTd3::new(c.clone(), &device());
            let s0 = l.update(&batch(&c, 0));
            let s1 = l.update(&batch(&c, 1));
            assert_eq!(l.decoder.is_some(), variant == Variant::SharedTd3);
            assert_eq!(l.actor_encoder.is_some(), variant == Variant::StandardTd3);
            assert_eq!(s0.decoder_loss.is_some(), variant == Variant::SharedTd3);
            assert!(
                s0.actor_loss.is_some() && s1.actor_loss.is_none(),
                "actor every 2nd iteration"
            );
            assert!(s0.critic_loss.is_finite() && s1.critic_loss.is_finite());
            assert_eq!(variant.name().parse::<Variant>(), Ok(variant));
        }
    }
}
