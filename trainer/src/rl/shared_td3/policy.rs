//! The acting policy: a snapshot of the learner's actor and its Temporal-Encoder on the plain
//! device, what the collector and the evaluation run.

use burn::prelude::*;

use crate::rl::models::{Actor, TemporalEncoder};

/// The deterministic policy's networks on the plain device: a snapshot of the learner's actor
/// and its Temporal-Encoder (the shared `q_T`, or standard-td3's actor LSTM).
#[derive(Clone, Debug)]
pub struct Policy {
    pub encoder: TemporalEncoder,
    pub actor: Actor,
}

impl Policy {
    /// `s_t: [B, n, d_lag]`, `mask: [B, n]`, `s_a: [B, d_actor]` (plain device) -> `[B, d_action]`.
    pub fn act(&self, s_t: Tensor<3>, mask: Tensor<2>, s_a: Tensor<2>) -> Tensor<2> {
        self.actor.forward(self.encoder.forward(s_t, mask), s_a)
    }
}
