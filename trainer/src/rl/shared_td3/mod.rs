//! Shared-TD3 and its two ablations (the paper's Policy module section, Shared-TD3
//! Algorithm), by concern:
//! - [`config`]: the variant, the `[learner]` settings ([`LearnerConfig`]), the dims and the
//!   decoder targets ([`SharedTd3Config`]);
//! - [`learner`]: [`SharedTd3`], one iteration on one mini-batch as three blocks, the decoder
//!   step, the critic step and the actor step;
//! - [`policy`]: the acting [`Policy`], a snapshot of the actor and its encoder;
//! - [`persist`]: the learner's and the policy's state as named files, one table each;
//! - [`polyak`]: the soft target updates.
//!
//! # Convention
//! Rewards are **costs** (lower is better): the critic target takes the *maximum* (most
//! pessimistic) of the twin target critics and the actor *minimises* `Q_1`.
//!
//! # Variants ([`Variant`])
//! - `shared-td3`: one Temporal-Encoder `q_T` shared by the decoder, the actor and the critics.
//! - `no-temporal-decoder`: the same, the decoder step omitted.
//! - `standard-td3`: no decoder; the critics own one LSTM (shared by the twin heads) and the
//!   actor owns another.
//!
//! # Optimiser state
//! One Adam state per step, as three optimisers over parameter groups would have: the decoder
//! step over `{q_T, p_T}`, the critic step over `{q_T, Q_1, Q_2}`, the actor step over
//! `{q_T, pi}`. The encoder therefore carries three independent sets of Adam moments and
//! receives five updates every two iterations (the count the paper's discussion gives).
//!
//! # Encoder passes (what is shared, what is not)
//! Per iteration, for the shared variants:
//! - decoder step: one tracked pass `q_T(s_T)` (forward and backward);
//! - critic step: one untracked target pass `x' = q_T'(s'_T)`, **shared** by the target actor
//!   and both target critics; one tracked pass `q_T(s_T)` with the encoder as the decoder step
//!   left it;
//! - actor step (every second iteration): one tracked pass `x = q_T(s_T)`, **shared** by the
//!   actor and by `Q_1`'s direct input (detached there, so that gradient reaches `q_T` only
//!   through `pi`).
//!
//! Every pass uses the current weights: nothing is stale. Standard TD3 instead needs two target
//! passes (actor's and critic's LSTM on `s'_T`) and, in the actor step, a tracked actor-LSTM
//! pass plus an untracked critic-LSTM pass. The decoder step is not fused with the critic step:
//! the paper updates `q_T` after each step, and burn's autodiff cannot run two backward passes
//! over one recorded forward.

pub mod config;
pub mod learner;
pub mod persist;
pub mod policy;
pub mod polyak;

pub use config::{
    DecoderTarget, LearnerConfig, PriorTarget, SharedTd3Config, TargetLoss, Variant,
    paper_decoder_targets,
};
pub use learner::{ActorGradients, SharedTd3, UpdateStats, decoder_loss_fn};
pub use persist::StateError;
pub use policy::Policy;
pub use polyak::soft_update;
