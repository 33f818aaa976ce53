//! Same seed, same rollout, bit for bit: across rayon thread counts, and across a snapshot /
//! restore in the middle of a run.

use envsim::obs::AssistantAction;
use envsim::{AutoReset, EnvConfig, Observation, StepResult, VecEnv};

/// A deterministic, state-dependent assistant so that the assisted code paths run too.
fn scripted_actions(obs: &[Observation], t: u32) -> Vec<AssistantAction> {
    obs.iter()
        .enumerate()
        .map(|(i, o)| {
            let phase = (t as f32 * 0.13 + i as f32).sin();
            AssistantAction::from_slice(&[
                0.3 * o.critic.goal_offset_body.x.signum() * phase,
                0.2 * phase,
                -0.1,
                0.1 * phase,
                if t.is_multiple_of(37) { 1.0 } else { -1.0 },
                if t % 11 < 3 { 1.0 } else { -1.0 },
                if t % 17 < 2 { 1.0 } else { -1.0 },
            ])
        })
        .collect()
}

/// Runs `steps` steps (alternating assisted and unassisted) and returns a fingerprint of every
/// step's results (bit patterns of the floats) and the last observations.
fn rollout(
    env: &mut VecEnv,
    mut obs: Vec<Observation>,
    steps: u32,
    t0: u32,
) -> (Vec<u64>, Vec<Observation>) {
    let mut prints = Vec::new();
    for t in t0..t0 + steps {
        let actions = scripted_actions(&obs, t);
        let results = env.step(if t.is_multiple_of(2) {
            Some(&actions)
        } else {
            None
        });
        prints.push(fingerprint(&results));
        obs = results.into_iter().map(|r| r.obs).collect();
    }
    (prints, obs)
}

fn fingerprint(results: &[StepResult]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for r in results {
        let o = &r.obs;
        let c = &o.critic;
        for v in [
            o.pose.position.x,
            o.pose.position.y,
            o.pose.position.z,
            o.pose.yaw,
            r.cost,
            c.linear_velocity.z,
            c.patience,
            o.actor.pilot.velocity.x,
            o.targets.outstanding_capture_s,
        ] {
            v.to_bits().hash(&mut h);
        }
        (r.terminated, r.truncated, r.info.outcome.map(|o| o.success)).hash(&mut h);
    }
    h.finish()
}

fn small_config() -> EnvConfig {
    EnvConfig {
        num_envs: 24,
        physics_shards: 3,
        max_steps: 120,
        ..EnvConfig::default()
    }
}

fn run_with_threads(threads: usize) -> Vec<u64> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut env = VecEnv::new(small_config(), AutoReset::SameStep).unwrap();
        let obs = env.reset(42);
        rollout(&mut env, obs, 300, 0).0
    })
}

#[test]
fn same_seed_same_trajectories_whatever_the_thread_count() {
    let one = run_with_threads(1);
    assert_eq!(one, run_with_threads(2));
    assert_eq!(one, run_with_threads(5));
    // A different seed gives a different rollout (so the comparison can fail).
    let mut env = VecEnv::new(small_config(), AutoReset::SameStep).unwrap();
    let obs = env.reset(43);
    assert_ne!(rollout(&mut env, obs, 300, 0).0, one);
}

#[test]
fn snapshot_restore_continues_exactly() {
    let mut env = VecEnv::new(small_config(), AutoReset::SameStep).unwrap();
    let obs = env.reset(7);
    // 150 steps cross at least one autoreset (max_steps 120).
    let (_, obs) = rollout(&mut env, obs, 150, 0);
    let bytes = env.snapshot();
    let (uninterrupted, _) = rollout(&mut env, obs.clone(), 200, 150);
    let mut restored = VecEnv::restore(&bytes).unwrap();
    let (resumed, _) = rollout(&mut restored, obs, 200, 150);
    assert_eq!(uninterrupted, resumed);
}

#[test]
fn corrupt_snapshot_is_an_error() {
    let mut env = VecEnv::new(
        EnvConfig {
            num_envs: 2,
            physics_shards: 1,
            ..EnvConfig::default()
        },
        AutoReset::Off,
    )
    .unwrap();
    env.reset(1);
    let mut bytes = env.snapshot();
    bytes.truncate(bytes.len() / 2);
    assert!(VecEnv::restore(&bytes).is_err());
    assert!(VecEnv::restore(b"not a snapshot").is_err());
}

#[test]
fn episodes_end_and_autoreset_reports_the_final_observation() {
    let cfg = EnvConfig {
        num_envs: 4,
        physics_shards: 2,
        max_steps: 30,
        ..EnvConfig::default()
    };
    let mut env = VecEnv::new(cfg, AutoReset::SameStep).unwrap();
    env.reset(3);
    let mut ended = 0;
    for _ in 0..30 {
        for r in env.step(None) {
            if r.terminated || r.truncated {
                ended += 1;
                let last = r
                    .info
                    .final_observation
                    .expect("same-step autoreset keeps the final observation");
                assert!(r.info.episode.is_some());
                assert_ne!(last.pose, r.obs.pose);
            }
        }
    }
    assert_eq!(ended, 4, "every env hits the 30-step limit exactly once");
    // With autoreset off a finished env stays frozen.
    let mut env = VecEnv::new(
        EnvConfig {
            num_envs: 2,
            physics_shards: 1,
            max_steps: 5,
            ..EnvConfig::default()
        },
        AutoReset::Off,
    )
    .unwrap();
    env.reset(3);
    for _ in 0..5 {
        env.step(None);
    }
    assert!(env.is_done(0) && env.is_done(1));
    let r = env.step(None);
    assert!(r.iter().all(|r| r.info.inactive && r.cost == 0.0));
}
