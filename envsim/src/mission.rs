//! Missions: ordered lists of tasks, each an inspection of or a landing on one platform.

use crate::obs::TaskKind;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// One task: what to do and on which platform (index into the scene's platforms).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Task {
    pub kind: TaskKind,
    pub platform: usize,
}

impl Task {
    pub fn inspect(platform: usize) -> Self {
        Self {
            kind: TaskKind::Inspect,
            platform,
        }
    }
    pub fn land(platform: usize) -> Self {
        Self {
            kind: TaskKind::Land,
            platform,
        }
    }
}

/// A mission: tasks done in order.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Mission {
    pub tasks: Vec<Task>,
}

impl Mission {
    /// Tasks of this kind.
    pub fn count(&self, kind: TaskKind) -> u32 {
        self.tasks.iter().filter(|t| t.kind == kind).count() as u32
    }
}

/// Draws a training mission: `tasks_min..=tasks_max` tasks, each a landing with probability
/// `land_probability`, on a platform different from the previous task's when there are at
/// least two platforms.
pub fn training_mission(
    rng: &mut impl Rng,
    platforms: usize,
    tasks_min: u32,
    tasks_max: u32,
    land_probability: f32,
) -> Mission {
    assert!(platforms > 0, "a mission needs at least one platform");
    let n = rng.random_range(tasks_min..=tasks_max) as usize;
    let mut tasks: Vec<Task> = Vec::with_capacity(n);
    for _ in 0..n {
        let mut platform = rng.random_range(0..platforms);
        if let Some(prev) = tasks.last()
            && platforms > 1
            && platform == prev.platform
        {
            platform = (platform + rng.random_range(1..platforms)) % platforms;
        }
        let kind = if rng.random::<f32>() < land_probability {
            TaskKind::Land
        } else {
            TaskKind::Inspect
        };
        tasks.push(Task { kind, platform });
    }
    Mission { tasks }
}

/// The six validation missions of the paper's study (0-2 inspections then a landing; 7
/// inspections and 6 landings in all) on the nine platforms of
/// [`crate::scene::validation_scene`] (0-based indices).
pub fn validation_missions() -> Vec<Mission> {
    use Task as T;
    vec![
        Mission {
            tasks: vec![T::land(2)],
        },
        Mission {
            tasks: vec![T::inspect(0), T::land(4)],
        },
        Mission {
            tasks: vec![T::inspect(6), T::inspect(1), T::land(8)],
        },
        Mission {
            tasks: vec![T::inspect(3), T::land(5)],
        },
        Mission {
            tasks: vec![T::inspect(7), T::inspect(2), T::land(0)],
        },
        Mission {
            tasks: vec![T::inspect(8), T::land(1)],
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn validation_missions_match_the_paper() {
        let ms = validation_missions();
        assert_eq!(ms.len(), 6);
        let count = |k| {
            ms.iter()
                .flat_map(|m| &m.tasks)
                .filter(|t| t.kind == k)
                .count()
        };
        assert_eq!(count(TaskKind::Inspect), 7);
        assert_eq!(count(TaskKind::Land), 6);
        for m in &ms {
            let (last, rest) = m.tasks.split_last().unwrap();
            assert_eq!(last.kind, TaskKind::Land);
            assert!(rest.len() <= 2 && rest.iter().all(|t| t.kind == TaskKind::Inspect));
            assert!(m.tasks.iter().all(|t| t.platform < 9));
        }
    }

    #[test]
    fn training_missions_respect_bounds() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..500 {
            let m = training_mission(&mut rng, 5, 1, 3, 0.5);
            assert!((1..=3).contains(&m.tasks.len()));
            for w in m.tasks.windows(2) {
                assert_ne!(w[0].platform, w[1].platform);
            }
        }
    }
}
