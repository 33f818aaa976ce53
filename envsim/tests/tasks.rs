//! Success tests end to end: a pilot with perfect depth perception lands and inspects; a
//! pilot whose estimate is far off fails.

use envsim::obs::TaskKind;
use envsim::{AutoReset, EnvConfig, EpisodeSpec, VecEnv};

fn outcomes(cfg: &EnvConfig, mission: usize, beta: f32) -> Vec<(TaskKind, bool)> {
    let mut env = VecEnv::new(
        EnvConfig {
            num_envs: 1,
            physics_shards: 1,
            ..cfg.clone()
        },
        AutoReset::Off,
    )
    .unwrap();
    env.reset(0);
    env.reset_with(0, &EpisodeSpec::validation(cfg, mission, beta));
    let mut got = Vec::new();
    loop {
        let r = env.step(None).pop().unwrap();
        if let Some(o) = r.info.outcome {
            got.push((o.task.kind, o.success));
        }
        if r.terminated || r.truncated {
            return got;
        }
    }
}

#[test]
fn perfect_pilot_completes_every_validation_mission() {
    let mut cfg = EnvConfig::default();
    cfg.pilot.depth_error_std_m = 0.0;
    cfg.pilot.lateral_error_std_m = 0.0;
    cfg.pilot.yaw_error_std_deg = 0.0;
    for m in 0..EpisodeSpec::validation_count() {
        let spec = EpisodeSpec::validation(&cfg, m, 1.0);
        let got = outcomes(&cfg, m, 1.0);
        let expected: Vec<(TaskKind, bool)> =
            spec.mission.tasks.iter().map(|t| (t.kind, true)).collect();
        assert_eq!(got, expected, "mission {m}");
    }
}

#[test]
fn badly_misjudging_pilot_fails() {
    let mut cfg = EnvConfig::default();
    // Every estimate is ~1 m off, and beta = 0 never corrects it. Tasks that never end
    // (the pilot aims outside the safe zone) are failures too.
    cfg.pilot.depth_error_std_m = 1.0;
    cfg.pilot.lateral_error_std_m = 1.0;
    for m in 0..EpisodeSpec::validation_count() {
        let got = outcomes(&cfg, m, 0.0);
        assert!(got.iter().all(|(_, ok)| !ok), "mission {m}: {got:?}");
    }
}
