//! The Slurm job array of a sweep (`trainer sweep FILE --emit slurm`): one array task per
//! unfinished run. Each task runs `trainer sweep FILE --dir DIR --run <its run>` in the
//! background (the run resumes from its checkpoint if it has one, then its final evaluation is
//! written), forwards SIGUSR1 and SIGTERM to it, and when the trainer stops for requeue (exit
//! code 75, a checkpoint written) requeues its own task, at most `slurm.max_requeues` times.
//!
//! `--signal=B:USR1@S` warns the batch shell `S` seconds before the time limit, `S` the
//! [`crate::train::deadline::margin`] of the slowest checkpoint and evaluation during training
//! measured in the sweep's runs (their `train/checkpoint` and `eval/protocol` curves), or, before
//! any run has written a checkpoint, of a measured write of a file as large as the first run's
//! replay (which dominates a checkpoint and is written at its full capacity).

use super::file::SlurmSettings;
use super::{PlannedRun, Sweep};
use crate::error::bad_input;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The script's file name in `DIR/slurm/`.
pub const SCRIPT_FILE: &str = "sweep.sbatch";

/// Everything the script names.
#[derive(Debug)]
pub struct ScriptSpec<'a> {
    pub job_name: String,
    /// The array's runs, in task order: name and log file.
    pub runs: Vec<(String, PathBuf)>,
    pub trainer: PathBuf,
    pub sweep_file: PathBuf,
    pub dir: PathBuf,
    /// The working directory of the tasks (where the sweep was emitted: the base config and
    /// the encoder are named relative to it).
    pub workdir: PathBuf,
    /// Each task's `--output` (`%x`, `%A`, `%a` expanded by Slurm).
    pub output: PathBuf,
    pub threads: usize,
    pub signal_seconds: u64,
    pub settings: &'a SlurmSettings,
}

/// `text` as one bash word, in single quotes.
fn quote(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

/// A path for an `#SBATCH` line (no whitespace or quotes there).
fn sbatch_path(path: &Path) -> anyhow::Result<String> {
    let s = path.display().to_string();
    if s.chars()
        .any(|c| c.is_whitespace() || c == '"' || c == '\'')
    {
        return Err(bad_input(format!(
            "{s}: a Slurm script's #SBATCH lines need paths without spaces or quotes"
        )));
    }
    Ok(s)
}

/// The sbatch script.
pub fn script(spec: &ScriptSpec<'_>) -> anyhow::Result<String> {
    let s = spec.settings;
    let n = spec.runs.len();
    anyhow::ensure!(n > 0, "a job array needs at least one run");
    let mut array = format!("0-{}", n - 1);
    if let Some(k) = s.max_parallel {
        let _ = write!(array, "%{k}");
    }
    let mut t = String::new();
    let mut line = |l: &str| {
        t.push_str(l);
        t.push('\n');
    };
    line("#!/bin/bash");
    line(&format!(
        "# The job array of the sweep {}: one task per unfinished run, each in its",
        spec.sweep_file.display()
    ));
    line("# directory under the sweep directory (resumed if it has a checkpoint), then its final");
    line("# evaluation. Written by `trainer sweep --emit slurm`; emit again for the runs still");
    line("# unfinished. SIGUSR1 and SIGTERM are forwarded to the trainer; on its exit code 75");
    line("# (stopped for requeue, a checkpoint written) the task requeues itself.");
    line(&format!("#SBATCH --job-name={}", spec.job_name));
    line(&format!("#SBATCH --array={array}"));
    line("#SBATCH --requeue");
    line(&format!("#SBATCH --signal=B:USR1@{}", spec.signal_seconds));
    line("#SBATCH --open-mode=append");
    line(&format!("#SBATCH --output={}", sbatch_path(&spec.output)?));
    line(&format!("#SBATCH --chdir={}", sbatch_path(&spec.workdir)?));
    line("#SBATCH --ntasks=1");
    line(&format!(
        "#SBATCH --cpus-per-task={}",
        s.cpus_per_task.unwrap_or(spec.threads)
    ));
    line(&format!("#SBATCH --time={}", s.time));
    for (flag, value) in [
        ("mem", &s.mem),
        ("partition", &s.partition),
        ("account", &s.account),
    ] {
        if let Some(v) = value {
            line(&format!("#SBATCH --{flag}={v}"));
        }
    }
    for extra in &s.sbatch {
        line(&format!("#SBATCH {extra}"));
    }
    line("set -u");
    line("runs=(");
    for (name, _) in &spec.runs {
        line(&format!("  {}", quote(name)));
    }
    line(")");
    line("logs=(");
    for (_, log) in &spec.runs {
        line(&format!("  {}", quote(&log.display().to_string())));
    }
    line(")");
    line(&format!(
        "trainer={}",
        quote(&spec.trainer.display().to_string())
    ));
    line(&format!(
        "sweep={}",
        quote(&spec.sweep_file.display().to_string())
    ));
    line(&format!("dir={}", quote(&spec.dir.display().to_string())));
    line(&format!("max_requeues={}", s.max_requeues));
    t.push_str(&format!(
        r#"task="${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
run="${{runs[$SLURM_ARRAY_TASK_ID]}}"
log="${{logs[$SLURM_ARRAY_TASK_ID]}}"
mkdir -p "$(dirname "$log")"
echo "task $task: run $run (requeued ${{SLURM_RESTART_COUNT:-0}} times) on $(hostname) at $(date -u +%FT%TZ); its log: $log"
"$trainer" --threads {threads} sweep "$sweep" --dir "$dir" --run "$run" >>"$log" 2>&1 &
pid=$!
interrupted=0
forward() {{ interrupted=1; echo "forwarding SIG$1 to the trainer ($pid)"; kill -s "$1" "$pid" 2>/dev/null; }}
trap 'forward USR1' USR1
trap 'forward TERM' TERM
# A trapped signal interrupts `wait`: wait again until the trainer has exited.
while :; do
  interrupted=0
  status=0
  wait "$pid" || status=$?
  [ "$interrupted" = 1 ] || break
done
echo "task $task: the trainer exited with $status at $(date -u +%FT%TZ)"
if [ "$status" -eq 75 ]; then
  if [ "${{SLURM_RESTART_COUNT:-0}}" -lt "$max_requeues" ]; then
    echo "task $task: stopped for requeue (its checkpoint is written): requeueing it"
    scontrol requeue "$task"
    exit 0
  fi
  echo "task $task: stopped for requeue, but requeued $max_requeues times already; emit the sweep again to continue it"
fi
exit "$status"
"#,
        threads = spec.threads
    ));
    Ok(t)
}

/// `S` of `--signal=B:USR1@S`, from the measured checkpoint time and longest turn.
pub fn signal_seconds(checkpoint: Duration, turn: Duration) -> u64 {
    crate::train::deadline::margin(checkpoint, turn)
        .as_secs_f64()
        .ceil() as u64
}

/// What the warning before the time limit is sized from.
#[derive(Clone, Debug, PartialEq)]
pub struct Measured {
    /// The slowest checkpoint (serialising and writing).
    pub checkpoint: Duration,
    /// The slowest evaluation during training (both flights), the longest turn of the loop.
    pub turn: Duration,
    /// How they were measured, for people.
    pub source: String,
}

/// The slowest checkpoint and evaluation during training logged by `runs`; without any
/// checkpoint logged, a timed write of a file as large as the first run's replay into `dir`.
pub fn measure(runs: &[&PlannedRun], dir: &Path) -> anyhow::Result<Measured> {
    let (mut checkpoint, mut turn, mut n) = (0.0f64, 0.0f64, 0usize);
    for run in runs {
        if !run.dir.logs().is_dir() {
            continue;
        }
        let Ok((curves, _)) = crate::curves::read(&run.dir) else {
            continue;
        };
        for c in curves.checkpoints.values() {
            checkpoint = checkpoint.max(c.seconds);
            n += 1;
        }
        for e in curves.evals.values() {
            // `seconds` is the assisted flight; the pilot alone flies the same protocol.
            turn = turn.max(2.0 * e.seconds);
        }
    }
    let turn = Duration::from_secs_f64(if turn.is_finite() { turn } else { 0.0 });
    if n > 0 {
        return Ok(Measured {
            checkpoint: Duration::from_secs_f64(checkpoint),
            turn,
            source: format!("the slowest of {n} checkpoints the sweep's runs wrote"),
        });
    }
    let Some(first) = runs.first() else {
        return Ok(Measured {
            checkpoint: Duration::ZERO,
            turn,
            source: "nothing to measure".into(),
        });
    };
    let cfg = &first.cfg;
    let bytes = cfg.env.num_envs
        * cfg.replay.capacity_per_stream
        * cfg
            .learner_config()
            .replay_config(cfg.env.num_envs, cfg.replay.capacity_per_stream)
            .bytes_per_transition();
    std::fs::create_dir_all(dir).map_err(|e| bad_input(format!("{}: {e}", dir.display())))?;
    let probe = dir.join(".checkpoint-probe");
    let t = Instant::now();
    let written = crate::fsio::write_atomic(&probe, &vec![0x5a; bytes]);
    let seconds = t.elapsed();
    let _ = std::fs::remove_file(&probe);
    written?;
    Ok(Measured {
        checkpoint: seconds,
        turn,
        source: format!(
            "a {:.1} MB write into {} (no run has written a checkpoint yet)",
            bytes as f64 / 1e6,
            dir.display()
        ),
    })
}

/// The script of `sweep`'s `unfinished` runs, written to `DIR/slurm/sweep.sbatch`; its path
/// and the warning's `S`.
pub fn emit(
    sweep: &Sweep,
    unfinished: &[&PlannedRun],
    trainer: &Path,
) -> anyhow::Result<(PathBuf, u64, Measured)> {
    let abs = |p: &Path| -> anyhow::Result<PathBuf> {
        std::path::absolute(p).map_err(|e| bad_input(format!("{}: {e}", p.display())))
    };
    let dir = abs(&sweep.dir)?;
    let slurm_dir = dir.join("slurm");
    let measured = measure(unfinished, &slurm_dir)?;
    let signal = signal_seconds(measured.checkpoint, measured.turn);
    let s = &sweep.spec.slurm;
    let stem = sweep
        .file
        .file_stem()
        .map_or("sweep".into(), |n| n.to_string_lossy().into_owned());
    let spec = ScriptSpec {
        job_name: s.job_name.clone().unwrap_or(format!("wingman-{stem}")),
        runs: unfinished
            .iter()
            .map(|r| Ok((r.name.clone(), abs(&r.dir.run_log())?)))
            .collect::<anyhow::Result<_>>()?,
        trainer: abs(s.trainer.as_deref().unwrap_or(trainer))?,
        sweep_file: abs(&sweep.file)?,
        dir: dir.clone(),
        workdir: abs(Path::new("."))?,
        output: slurm_dir.join("%x-%A_%a.out"),
        threads: sweep.spec.threads,
        signal_seconds: signal,
        settings: s,
    };
    let text = script(&spec)?;
    std::fs::create_dir_all(&slurm_dir)
        .map_err(|e| bad_input(format!("{}: {e}", slurm_dir.display())))?;
    let path = slurm_dir.join(SCRIPT_FILE);
    crate::fsio::write_atomic(&path, text.as_bytes())?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))?;
    Ok((path, signal, measured))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_script_names_the_runs_and_the_options() {
        let settings = SlurmSettings {
            mem: Some("4G".into()),
            max_parallel: Some(2),
            sbatch: vec!["--qos=normal".into()],
            ..SlurmSettings::default()
        };
        let spec = ScriptSpec {
            job_name: "wingman-smoke".into(),
            runs: vec![
                ("a/seed-1".into(), "/s/a/seed-1/run.log".into()),
                ("b/seed-1".into(), "/s/b/seed-1/run.log".into()),
                ("it's/seed-2".into(), "/s/x/run.log".into()),
            ],
            trainer: "/bin/trainer".into(),
            sweep_file: "/w/configs/sweeps/smoke.toml".into(),
            dir: "/s".into(),
            workdir: "/w".into(),
            output: "/s/slurm/%x-%A_%a.out".into(),
            threads: 2,
            signal_seconds: 61,
            settings: &settings,
        };
        let t = script(&spec).unwrap();
        for want in [
            "#!/bin/bash\n",
            "#SBATCH --array=0-2%2\n",
            "#SBATCH --requeue\n",
            "#SBATCH --signal=B:USR1@61\n",
            "#SBATCH --open-mode=append\n",
            "#SBATCH --output=/s/slurm/%x-%A_%a.out\n",
            "#SBATCH --chdir=/w\n",
            "#SBATCH --cpus-per-task=2\n",
            "#SBATCH --time=1-00:00:00\n",
            "#SBATCH --mem=4G\n",
            "#SBATCH --qos=normal\n",
            "  'a/seed-1'\n",
            "  'it'\\''s/seed-2'\n",
            "\"$trainer\" --threads 2 sweep \"$sweep\" --dir \"$dir\" --run \"$run\"",
            "trap 'forward USR1' USR1\n",
            "trap 'forward TERM' TERM\n",
            "if [ \"$status\" -eq 75 ]; then",
            "scontrol requeue \"$task\"",
            "max_requeues=20\n",
        ] {
            assert!(t.contains(want), "{want:?} missing from\n{t}");
        }
        assert!(!t.contains("--partition"), "no partition set");
        let bad = ScriptSpec {
            workdir: "/my dir".into(),
            ..spec
        };
        assert!(script(&bad).is_err());
    }

    #[test]
    fn the_warning_covers_the_checkpoint_three_times_over() {
        assert_eq!(signal_seconds(Duration::ZERO, Duration::ZERO), 60);
        assert_eq!(
            signal_seconds(Duration::from_millis(2100), Duration::from_secs(4)),
            71
        );
    }
}
