//! Perception: the CM-SVAE (the paper's Perception module section and appendix A).
//!
//! - [`dataset`]: generation with the renderer (both modes per pose), the on-disk format and the
//!   streaming loader that applies the sensor-noise function `G_n` on the fly;
//! - [`model`]: the Siamese DroNet, the encoder `q_RGBD` to a 24-dim Gaussian latent, the decoders
//!   `p_G`, `p_D`, `p_S` and the five-term loss;
//! - [`train`]: optimisation steps and resumable checkpoints (a [`crate::checkpoint::Store`]);
//! - [`encoder`]: the frozen encoder of the policy loop (mean latent, batched, no autodiff);
//! - [`fast`]: the frozen encoder's forward pass on the CPU without burn, which it runs;
//! - [`grid`]: the PNG grid of inputs and reconstructions;
//! - [`probe`]: a ridge probe of what the mean latent tells about the platform below;
//! - [`run`]: a perception run in its run directory (`trainer perception`);
//! - [`error`]: [`PerceptionError`], which tells bad input from internal failures.

pub mod config;
pub mod dataset;
pub mod encoder;
pub mod error;
pub mod fast;
pub mod grid;
pub mod model;
pub mod probe;
pub mod run;
pub mod train;

pub use config::PerceptionConfig;
pub use encoder::{EncoderMeta, FrozenEncoder};
pub use error::PerceptionError;

#[cfg(test)]
pub(crate) mod tests;
