//! Perception: the CM-SVAE (SPEC section 7; paper, "Perception module" and appendix A).
//!
//! - [`dataset`]: generation with the renderer (both modes per pose), the on-disk format and the
//!   streaming loader that applies the sensor-noise function `G_n` on the fly;
//! - [`model`]: the Siamese DroNet, the encoder `q_RGBD` to a 24-dim Gaussian latent, the decoders
//!   `p_G`, `p_D`, `p_S` and the five-term loss;
//! - [`train`]: optimisation steps and resumable checkpoints;
//! - [`encoder`]: the frozen encoder of the policy loop (mean latent, batched, no autodiff);
//! - [`fast`]: the frozen encoder's forward pass on the CPU without burn, which it runs;
//! - [`grid`]: the PNG grid of inputs and reconstructions.

pub mod config;
pub mod dataset;
pub mod encoder;
pub mod fast;
pub mod grid;
pub mod model;
pub mod train;

pub use config::PerceptionConfig;
pub use encoder::{EncoderMeta, FrozenEncoder};

#[cfg(test)]
pub(crate) mod tests;
