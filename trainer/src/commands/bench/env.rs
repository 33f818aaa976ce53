//! `trainer bench env`: steps per second of the vector env (physics, pilots, costs, no
//! rendering), with an assistant acting at random so that every cost term is exercised.
//! Reports the median of `--repeats` timed runs and the time per stage.

use envsim::{AssistantAction, AutoReset, VecEnv};
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::time::Instant;

#[derive(Serialize)]
struct Report {
    env_steps_per_s: f64,
    runs_env_steps_per_s: Vec<f64>,
    num_envs: usize,
    physics_shards: usize,
    physics_hz: u32,
    threads: usize,
    steps_per_run: u32,
    /// Microseconds per env step spent in each stage (summed over threads).
    stage_us_per_env_step: std::collections::BTreeMap<&'static str, f64>,
}

/// `trainer bench env`: `steps` vector steps per timed run, `repeats` runs.
pub fn run(cfg: &envsim::EnvConfig, steps: u32, repeats: u32, json: bool) -> anyhow::Result<()> {
    if steps == 0 || repeats == 0 {
        return Err(crate::error::bad_input(
            "--steps and --repeats must be positive",
        ));
    }
    let n = cfg.num_envs;
    let mut env = VecEnv::new(cfg.clone(), AutoReset::SameStep)
        .map_err(|e| crate::error::bad_input(e.to_string()))?;
    env.reset(1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let act = |rng: &mut rand_chacha::ChaCha8Rng| -> Vec<AssistantAction> {
        (0..n)
            .map(|_| {
                AssistantAction::from_slice(&std::array::from_fn::<f32, 7, _>(|_| {
                    rng.random_range(-1.0..1.0)
                }))
            })
            .collect()
    };
    // Warm-up.
    for _ in 0..50 {
        let a = act(&mut rng);
        env.step(Some(&a));
    }
    env.take_stage_times();
    let mut rates = Vec::new();
    let mut total_steps = 0u64;
    for _ in 0..repeats {
        let actions: Vec<Vec<AssistantAction>> = (0..steps).map(|_| act(&mut rng)).collect();
        let t = Instant::now();
        for a in &actions {
            std::hint::black_box(env.step(Some(a)));
        }
        let secs = t.elapsed().as_secs_f64();
        rates.push(n as f64 * steps as f64 / secs);
        total_steps += n as u64 * steps as u64;
    }
    let times = env.take_stage_times();
    let median = super::median(&rates);
    let stage_us_per_env_step = times
        .stages()
        .iter()
        .map(|(k, d)| (*k, d.as_secs_f64() * 1e6 / total_steps as f64))
        .collect();
    let report = Report {
        env_steps_per_s: median,
        runs_env_steps_per_s: rates,
        num_envs: n,
        physics_shards: cfg.physics_shards,
        physics_hz: cfg.physics_hz,
        threads: rayon::current_num_threads(),
        steps_per_run: steps,
        stage_us_per_env_step,
    };
    eprintln!(
        "vector env: {} envs, {} shards, {} Hz physics, {} threads: {:.0} env steps/s (median of {})",
        n, report.physics_shards, report.physics_hz, report.threads, median, repeats
    );
    for (k, _) in times.stages() {
        eprintln!(
            "  {k:>8}: {:7.2} us per env step",
            report.stage_us_per_env_step[k]
        );
    }
    if json {
        crate::output::print_json_line(&report)?;
    }
    Ok(())
}
