//! Reinforcement learning in burn: the Shared-TD3 networks (`models`), the learner and its
//! ablations (`shared_td3`), the sequence replay (`replay`), the fused LSTM op (`fused_lstm`), the
//! learner's device (`device`) and a small POMDP that proves the learner learns (`pomdp`).
//!
//! Only this crate knows burn; envsim's observation types are adapted to the replay's flat
//! records by the training loop.

pub mod device;
pub mod fused_adam;
pub mod fused_lstm;
pub mod models;
pub mod pomdp;
pub mod replay;
pub mod shared_td3;

/// Index of the first of the three switch outputs (take-photo, red, green) in an action.
pub const FIRST_SWITCH: usize = 4;

/// The actor's switch outputs as acted on: photo, red light, green light are "on" when their
/// continuous output is above 0. `action` is one 7-value action (vx, vy, vz, yaw rate, photo,
/// red, green).
pub fn action_switches(action: &[f32]) -> [bool; 3] {
    [
        action[FIRST_SWITCH] > 0.0,
        action[FIRST_SWITCH + 1] > 0.0,
        action[FIRST_SWITCH + 2] > 0.0,
    ]
}

#[cfg(test)]
mod tests {
    #[test]
    fn switches_are_on_above_zero() {
        let a = [0.3, -0.2, 0.0, 0.9, 0.01, 0.0, -0.5];
        assert_eq!(super::action_switches(&a), [true, false, false]);
    }
}
