//! The stages of a vector step, in the order the vector layer ([`crate::vector`]) runs them,
//! and the time spent in each (for `trainer bench env`). The stages themselves are methods of
//! [`crate::env::EnvState`] (`command`, and `tasks` to `observe`) and of the vector layer
//! (`physics`, `sensors`, `reset`); only the vector layer times them.

use std::time::{Duration, Instant};

/// One stage of a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// The blended, noised and made-safe command of every env.
    Command,
    /// The flight controller and the rapier worlds, over the substeps of a policy step.
    Physics,
    /// Pose, velocities and foot contacts read back from the world.
    Sensors,
    /// Photo requests and captures, touchdowns, timeouts: how the current task fared.
    Tasks,
    /// The paper's cost terms of the step.
    Costs,
    /// The next task on an outcome, termination and truncation.
    Mission,
    /// The simulated pilot's action for the next step.
    Pilot,
    /// The observation.
    Observe,
    /// Same-step autoreset of an env whose episode ended.
    Reset,
}

impl Stage {
    /// Every stage, in step order.
    pub const ALL: [Stage; 9] = [
        Stage::Command,
        Stage::Physics,
        Stage::Sensors,
        Stage::Tasks,
        Stage::Costs,
        Stage::Mission,
        Stage::Pilot,
        Stage::Observe,
        Stage::Reset,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Command => "command",
            Stage::Physics => "physics",
            Stage::Sensors => "sensors",
            Stage::Tasks => "tasks",
            Stage::Costs => "costs",
            Stage::Mission => "mission",
            Stage::Pilot => "pilot",
            Stage::Observe => "observe",
            Stage::Reset => "reset",
        }
    }
}

/// Time spent per stage, summed over envs and steps.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes([Duration; Stage::ALL.len()]);

impl StageTimes {
    /// Runs `f` and adds its wall time to `stage`.
    pub fn time<R>(&mut self, stage: Stage, f: impl FnOnce() -> R) -> R {
        let t = Instant::now();
        let r = f();
        self.0[stage as usize] += t.elapsed();
        r
    }

    /// Time spent in `stage`.
    pub fn get(&self, stage: Stage) -> Duration {
        self.0[stage as usize]
    }

    pub fn add(&mut self, o: &StageTimes) {
        for (a, b) in self.0.iter_mut().zip(o.0) {
            *a += b;
        }
    }

    /// `(name, duration)` pairs in stage order.
    pub fn stages(&self) -> [(&'static str, Duration); Stage::ALL.len()] {
        Stage::ALL.map(|s| (s.name(), self.get(s)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_index_in_step_order() {
        for (i, s) in Stage::ALL.iter().enumerate() {
            assert_eq!(*s as usize, i);
        }
        let mut t = StageTimes::default();
        let v = t.time(Stage::Mission, || 7);
        assert_eq!(v, 7);
        let mut sum = StageTimes::default();
        sum.add(&t);
        sum.add(&t);
        assert_eq!(sum.get(Stage::Mission), 2 * t.get(Stage::Mission));
        assert_eq!(sum.stages()[5].0, "mission");
        assert_eq!(sum.get(Stage::Tasks), Duration::ZERO);
    }
}
