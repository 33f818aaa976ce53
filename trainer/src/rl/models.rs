//! The Shared-TD3 networks: Temporal-Encoder (LSTM over n lags of `s_T`), Temporal-Decoder,
//! actor and twin critics. Every model has a `#[derive(Config)]` config with the paper's sizes
//! as defaults and `init(&device)`; every forward documents its shapes.
//!
//! Parameters are initialised from a ChaCha RNG seeded by the config's `seed` field (PyTorch's
//! default scheme: uniform in +-1/sqrt(fan_in)), not from burn's global RNG, so that the same
//! config gives the same weights bit for bit, whatever else runs in the process.
//!
//! Default dims (envsim's observations, see `docs/learner.md`):
//! `s_T` record 36 = previous mean latent 24 + user's previous action 5 + assistant's previous
//! action 7; `s_A` 29 = latent 24 + user's action 5; `s_C` 63 = 39 privileged values + latent 24;
//! action 7; decoder targets `y` 9.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::TensorData;
use burn::tensor::activation::{relu, sigmoid, tanh};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `n` values uniform in `[-bound, bound]`.
fn uniform(rng: &mut ChaCha8Rng, n: usize, bound: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-bound..=bound)).collect()
}

/// A fully connected layer `x W + b` with `W: [d_in, d_out]`.
#[derive(Module, Debug)]
pub struct Dense {
    /// `[d_in, d_out]`
    pub weight: Param<Tensor<2>>,
    /// `[d_out]`
    pub bias: Param<Tensor<1>>,
}

impl Dense {
    /// A layer initialised uniform in +-1/sqrt(d_in).
    pub fn init(d_in: usize, d_out: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        let bound = 1.0 / (d_in as f32).sqrt();
        let weight = TensorData::new(uniform(rng, d_in * d_out, bound), [d_in, d_out]);
        let bias = TensorData::new(uniform(rng, d_out, bound), [d_out]);
        Self {
            weight: Param::from_data(weight, device),
            bias: Param::from_data(bias, device),
        }
    }

    /// `[batch, d_in] -> [batch, d_out]`
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        x.matmul(self.weight.val()) + self.bias.val().unsqueeze_dim(0)
    }
}

/// Two hidden ReLU layers and a linear output: `d_in -> h1 -> h2 -> d_out`.
#[derive(Module, Debug)]
pub struct Mlp {
    pub l1: Dense,
    pub l2: Dense,
    pub out: Dense,
}

impl Mlp {
    pub fn init(
        d_in: usize,
        hidden: [usize; 2],
        d_out: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        Self {
            l1: Dense::init(d_in, hidden[0], rng, device),
            l2: Dense::init(hidden[0], hidden[1], rng, device),
            out: Dense::init(hidden[1], d_out, rng, device),
        }
    }

    /// `[batch, d_in] -> [batch, d_out]` (no output activation)
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let x = relu(self.l1.forward(x)); // [batch, h1]
        let x = relu(self.l2.forward(x)); // [batch, h2]
        self.out.forward(x) // [batch, d_out]
    }
}

/// Configuration of the Temporal-Encoder `q_T`: a one-layer LSTM over the `n` lags of `s_T`.
#[derive(Config, Debug)]
pub struct TemporalEncoderConfig {
    /// Features per lag of `s_T` (latent 24 + user action 5 + assistant action 7).
    #[config(default = 36)]
    pub d_input: usize,
    /// LSTM hidden size (the encoding `x` has this many features).
    #[config(default = 128)]
    pub d_hidden: usize,
    /// Run the sequence as one fused op with a hand-written backward (`fused_lstm`) instead of
    /// composing burn tensor ops step by step. Same maths; the fused op is CPU-only (flex) and the
    /// composed path is used on every other backend.
    #[config(default = true)]
    pub fused: bool,
    /// Seed of the parameter initialisation.
    #[config(default = 0)]
    pub seed: u64,
}

/// The Temporal-Encoder `q_T`. Gate order in the packed weights is (input, forget, cell, output).
#[derive(Module, Debug)]
pub struct TemporalEncoder {
    /// Input-to-gates weights `[d_input, 4 * d_hidden]`.
    pub w_ih: Param<Tensor<2>>,
    /// Hidden-to-gates weights `[d_hidden, 4 * d_hidden]`.
    pub w_hh: Param<Tensor<2>>,
    /// Gate bias `[4 * d_hidden]`.
    pub bias: Param<Tensor<1>>,
    pub d_hidden: usize,
    pub fused: bool,
}

impl TemporalEncoderConfig {
    pub fn init(&self, device: &Device) -> TemporalEncoder {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let h4 = 4 * self.d_hidden;
        let bound = 1.0 / (self.d_hidden as f32).sqrt();
        let w_ih = TensorData::new(
            uniform(&mut rng, self.d_input * h4, bound),
            [self.d_input, h4],
        );
        let w_hh = TensorData::new(
            uniform(&mut rng, self.d_hidden * h4, bound),
            [self.d_hidden, h4],
        );
        let bias = TensorData::new(uniform(&mut rng, h4, bound), [h4]);
        TemporalEncoder {
            w_ih: Param::from_data(w_ih, device),
            w_hh: Param::from_data(w_hh, device),
            bias: Param::from_data(bias, device),
            d_hidden: self.d_hidden,
            fused: self.fused,
        }
    }
}

impl TemporalEncoder {
    /// Encodes `n` lags into the last hidden state.
    ///
    /// `s_t: [batch, n, d_input]` (oldest lag first), `mask: [batch, n]` with 1 for a real lag and
    /// 0 for padding. Padding sits only at the front of a window (see `replay`): while the mask is
    /// 0 the state is held at zero, so a padded window encodes exactly like the shorter window
    /// alone. Returns `x: [batch, d_hidden]`.
    pub fn forward(&self, s_t: Tensor<3>, mask: Tensor<2>) -> Tensor<2> {
        if self.fused && super::fused_lstm::supported(&s_t.device()) {
            return super::fused_lstm::lstm_last_hidden(
                s_t,
                mask,
                self.w_ih.val(),
                self.w_hh.val(),
                self.bias.val(),
            );
        }
        self.forward_composed(s_t, mask)
    }

    /// The same maths as [`forward`](Self::forward) composed from burn tensor ops (one input
    /// projection for all lags, then one `[batch, H] x [H, 4H]` matmul per lag). Works on every
    /// backend; the reference for the fused op.
    pub fn forward_composed(&self, s_t: Tensor<3>, mask: Tensor<2>) -> Tensor<2> {
        let [batch, n, d_in] = s_t.dims();
        let hid = self.d_hidden;
        let device = s_t.device();
        // All lags' input projections in one matmul.
        let xp = s_t.reshape([batch * n, d_in]).matmul(self.w_ih.val())
            + self.bias.val().unsqueeze_dim(0); // [batch * n, 4H]
        let xp = xp.reshape([batch, n, 4 * hid]); // [batch, n, 4H]
        let w_hh = self.w_hh.val(); // [H, 4H]
        let mut h = Tensor::<2>::zeros([batch, hid], &device); // [batch, H]
        let mut c = Tensor::<2>::zeros([batch, hid], &device); // [batch, H]
        for t in 0..n {
            let z = xp.clone().narrow(1, t, 1).reshape([batch, 4 * hid]) + h.matmul(w_hh.clone());
            let i = sigmoid(z.clone().narrow(1, 0, hid));
            let f = sigmoid(z.clone().narrow(1, hid, hid));
            let g = tanh(z.clone().narrow(1, 2 * hid, hid));
            let o = sigmoid(z.narrow(1, 3 * hid, hid));
            let m = mask.clone().narrow(1, t, 1); // [batch, 1]
            c = (f * c + i * g) * m.clone();
            h = o * tanh(c.clone()) * m;
        }
        h
    }
}

/// Configuration of the Temporal-Decoder `p_T`: `x -> y_hat`.
#[derive(Config, Debug)]
pub struct TemporalDecoderConfig {
    #[config(default = 128)]
    pub d_encoding: usize,
    #[config(default = "[256, 256]")]
    pub hidden: [usize; 2],
    /// Targets: linear velocity 3, angular velocity 3, OCT 1, red 1, green 1.
    #[config(default = 9)]
    pub d_target: usize,
    #[config(default = 1)]
    pub seed: u64,
}

/// The Temporal-Decoder. Outputs are raw: regression values for the MSE targets and logits for
/// the BCE targets (red and green state, the last two).
#[derive(Module, Debug)]
pub struct TemporalDecoder {
    pub mlp: Mlp,
}

impl TemporalDecoderConfig {
    pub fn init(&self, device: &Device) -> TemporalDecoder {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        TemporalDecoder {
            mlp: Mlp::init(
                self.d_encoding,
                self.hidden,
                self.d_target,
                &mut rng,
                device,
            ),
        }
    }
}

impl TemporalDecoder {
    /// `x: [batch, d_encoding] -> y_hat: [batch, d_target]`
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.mlp.forward(x)
    }
}

/// Configuration of the actor `pi(x, s_A)`.
#[derive(Config, Debug)]
pub struct ActorConfig {
    #[config(default = 128)]
    pub d_encoding: usize,
    /// Current latent 24 + user's current action 5.
    #[config(default = 29)]
    pub d_state: usize,
    #[config(default = "[256, 256]")]
    pub hidden: [usize; 2],
    /// vx, vy, vz, yaw rate, photo, red, green.
    #[config(default = 7)]
    pub d_action: usize,
    /// Residual on the pilot: the network's output is added to the pilot's own action before
    /// the tanh (see [`Actor`]) **[ours]**.
    #[config(default = false)]
    pub residual: bool,
    #[config(default = 2)]
    pub seed: u64,
}

/// Pre-activation of an output switched on (photo with a pending request) or off (photo
/// without one, lights) in the residual actor: `tanh(2) = 0.96`.
pub const RESIDUAL_SWITCH: f32 = 2.0;

/// Scale of the residual actor's initial output layer: it starts as (nearly) the pilot itself.
pub const RESIDUAL_INIT_SCALE: f32 = 0.01;

/// The actor: 7 tanh outputs in [-1, 1]. The first four are the XYZ velocity and yaw-rate
/// command; the last three (take-photo, red light, green light) are continuous during learning
/// and are switched on when positive when acting (see [`crate::rl::action_switches`]).
///
/// Plain (the paper): `a = tanh(mlp([x, s_A]))`. Residual: `a = tanh(b(s_A) + mlp([x, s_A]))`
/// where `b` is the pilot's current action (the last 5 values of `s_A`) in the assistant's
/// action units: `atanh` of its velocity and yaw rate (clipped to +-0.999), `+-RESIDUAL_SWITCH`
/// for the photo (requested or not) and `-RESIDUAL_SWITCH` for both lights; the output layer
/// starts at `RESIDUAL_INIT_SCALE` times the usual initialisation. A residual actor starts as
/// an assistant that repeats the pilot (the blended command is then the pilot's own) and
/// learns corrections to it.
#[derive(Module, Debug)]
pub struct Actor {
    pub mlp: Mlp,
    #[module(skip)]
    pub residual: bool,
}

impl ActorConfig {
    pub fn init(&self, device: &Device) -> Actor {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut mlp = Mlp::init(
            self.d_encoding + self.d_state,
            self.hidden,
            self.d_action,
            &mut rng,
            device,
        );
        if self.residual {
            // Scaled as data, so that the parameters stay leaves of the autodiff graph.
            let scaled = |t: TensorData| {
                let shape = t.shape().clone();
                let v: Vec<f32> = t.iter::<f32>().map(|x| x * RESIDUAL_INIT_SCALE).collect();
                TensorData::new(v, shape)
            };
            mlp.out.weight = Param::from_data(scaled(mlp.out.weight.val().into_data()), device);
            mlp.out.bias = Param::from_data(scaled(mlp.out.bias.val().into_data()), device);
        }
        Actor {
            mlp,
            residual: self.residual,
        }
    }
}

impl Actor {
    /// `x: [batch, d_encoding]`, `s_a: [batch, d_state]` -> `a: [batch, d_action]` in [-1, 1]
    pub fn forward(&self, x: Tensor<2>, s_a: Tensor<2>) -> Tensor<2> {
        let pre = self.mlp.forward(Tensor::cat(vec![x, s_a.clone()], 1));
        if !self.residual {
            return tanh(pre);
        }
        tanh(pre + residual_base(s_a))
    }
}

/// The action that repeats the pilot, `tanh(b(s_A))`: `[batch, 7]` (the pilot prior of the
/// actor step, `learner.pilot_prior`).
pub fn pilot_action(s_a: Tensor<2>) -> Tensor<2> {
    tanh(residual_base(s_a))
}

/// `b(s_A)` of the residual actor: `[batch, 7]` from the pilot's action, the last 5 values of
/// `s_A` (`vx, vy, vz, yaw rate` in assistant units, `photo` as 0/1).
fn residual_base(s_a: Tensor<2>) -> Tensor<2> {
    let [batch, d] = s_a.dims();
    let motion = s_a
        .clone()
        .slice([0..batch, d - 5..d - 1])
        .clamp(-0.999, 0.999);
    // atanh(v) = ln((1 + v) / (1 - v)) / 2
    let motion = ((motion.clone() + 1.0) / (motion.neg() + 1.0)).log() * 0.5;
    let photo = (s_a.slice([0..batch, d - 1..d]) * 2.0 - 1.0) * RESIDUAL_SWITCH;
    let lights = Tensor::<2>::full([batch, 2], -RESIDUAL_SWITCH, &motion.device());
    Tensor::cat(vec![motion, photo, lights], 1)
}

/// Configuration of the twin critics `Q_1, Q_2` (costs: lower is better).
#[derive(Config, Debug)]
pub struct TwinCriticConfig {
    #[config(default = 128)]
    pub d_encoding: usize,
    /// Privileged critic state: 39 env values + latent 24.
    #[config(default = 63)]
    pub d_state: usize,
    #[config(default = 7)]
    pub d_action: usize,
    #[config(default = "[256, 256]")]
    pub hidden: [usize; 2],
    #[config(default = 3)]
    pub seed: u64,
}

/// Two independent critic heads over `[x, s_C, a]`.
#[derive(Module, Debug)]
pub struct TwinCritic {
    pub q1: Mlp,
    pub q2: Mlp,
}

impl TwinCriticConfig {
    pub fn init(&self, device: &Device) -> TwinCritic {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let d_in = self.d_encoding + self.d_state + self.d_action;
        TwinCritic {
            q1: Mlp::init(d_in, self.hidden, 1, &mut rng, device),
            q2: Mlp::init(d_in, self.hidden, 1, &mut rng, device),
        }
    }
}

impl TwinCritic {
    /// `x: [batch, d_encoding]`, `s_c: [batch, d_state]`, `a: [batch, d_action]`
    /// -> `(Q_1, Q_2)`, each `[batch, 1]`
    pub fn forward(&self, x: Tensor<2>, s_c: Tensor<2>, a: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let input = Tensor::cat(vec![x, s_c, a], 1); // [batch, d_encoding + d_state + d_action]
        (self.q1.forward(input.clone()), self.q2.forward(input))
    }

    /// `Q_1` alone (the actor's objective): `[batch, 1]`
    pub fn forward_q1(&self, x: Tensor<2>, s_c: Tensor<2>, a: Tensor<2>) -> Tensor<2> {
        self.q1.forward(Tensor::cat(vec![x, s_c, a], 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// A residual actor starts as an assistant that repeats the pilot: velocity and yaw rate
    /// within a few hundredths, the photo on exactly when requested, the lights off; the plain
    /// actor does not.
    #[test]
    fn residual_actor_starts_as_the_pilot() {
        let device = Device::default();
        let cfg = ActorConfig::new()
            .with_d_encoding(16)
            .with_d_state(29)
            .with_hidden([32, 32]);
        let residual = cfg.clone().with_residual(true).init(&device);
        let plain = cfg.init(&device);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let batch = 32;
        let x: Vec<f32> = uniform(&mut rng, batch * 16, 1.0);
        let mut s_a: Vec<f32> = uniform(&mut rng, batch * 29, 0.9);
        for b in 0..batch {
            s_a[b * 29 + 28] = (b % 2) as f32;
        }
        let x = Tensor::<2>::from_data(TensorData::new(x, [batch, 16]), &device);
        let s = Tensor::<2>::from_data(TensorData::new(s_a.clone(), [batch, 29]), &device);
        let a = rows(residual.forward(x.clone(), s.clone()));
        let p = rows(plain.forward(x, s));
        let mut plain_off = 0.0f32;
        for b in 0..batch {
            for d in 0..4 {
                let pilot = s_a[b * 29 + 24 + d];
                assert!((a[b * 7 + d] - pilot).abs() < 0.05, "row {b} dim {d}");
                plain_off = plain_off.max((p[b * 7 + d] - pilot).abs());
            }
            assert_eq!(a[b * 7 + 4] > 0.0, b % 2 == 1, "photo follows the request");
            assert!(a[b * 7 + 5] < 0.0 && a[b * 7 + 6] < 0.0, "lights off");
        }
        assert!(
            plain_off > 0.2,
            "the plain actor ignores the pilot: {plain_off}"
        );
    }
}
