//! The command line (clap derive): a `Parser` root, one `Subcommand` enum, every argument type,
//! and the dispatch. This is the only module that knows clap: it resolves each command's config
//! (file, `--set` overrides, validation) and calls the command with typed values.

use crate::commands::{self, bench};
use crate::config;
use crate::error::bad_input;
use crate::train::run_dir::RunDir;
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::{Path, PathBuf};

/// wingman: a headless, parallel RL training server for a shared-autonomy UAV assistant.
#[derive(Debug, Parser)]
#[command(name = "trainer", version = env!("WINGMAN_VERSION"), about, after_help = PATHS_HELP)]
pub struct Cli {
    #[command(flatten)]
    pub global: GlobalArgs,
    #[command(subcommand)]
    pub command: Command,
}

/// Flags every subcommand accepts.
#[derive(Debug, Clone, Args)]
pub struct GlobalArgs {
    /// More log output (-v debug, -vv trace); `RUST_LOG` overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count, help_heading = GLOBAL)]
    pub verbose: u8,
    /// Worker threads for rayon [default: all cores].
    #[arg(long, global = true, value_name = "N", help_heading = GLOBAL)]
    pub threads: Option<usize>,
}

/// Where a command reads its configuration from.
#[derive(Debug, Clone, Default, Args)]
pub struct ConfigArgs {
    /// TOML config file; defaults apply to every field it leaves out, and the paths written in
    /// it are relative to its directory.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one field of the config, `SECTION.FIELD=VALUE` (repeatable; applied after the
    /// file; a path relative to the working directory).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

/// `--json`: one JSON object as the last stdout line.
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct JsonArg {
    /// Print one JSON object as the last stdout line.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train the assistant (Shared-TD3 or an ablation) in a new run directory.
    #[command(
        after_help = "Example:\n  trainer train --config configs/smoke.toml --run-dir runs/smoke"
    )]
    Train(TrainArgs),
    /// Continue a run from its newest valid checkpoint.
    #[command(after_help = "Example:\n  trainer resume runs/smoke --set run.epochs=6")]
    Resume(ResumeArgs),
    /// Plot a run's MCAP curves to PNGs and write a one-page summary.
    #[command(after_help = "Example:\n  trainer report runs/smoke")]
    Report(ReportArgs),
    /// Fly the paper's validation protocol with an assistant beside the pilot, and alone.
    #[command(after_help = EVAL_EXAMPLE, after_long_help = EVAL_FIGURES)]
    Eval(EvalArgs),
    /// Write a checkpoint's assistant (policy, frozen encoder, config) to its own directory.
    #[command(after_help = "Example:\n  trainer export runs/smoke --out runs/smoke-assistant")]
    Export(ExportArgs),
    /// Run the paper's validation protocol for the unassisted simulated pilot.
    #[command(after_help = "Example:\n  trainer baseline --beta-step 0.1 --json")]
    Baseline(BaselineArgs),
    /// Benchmarks of the hot paths.
    #[command(subcommand, after_help = "Example:\n  trainer bench env --json")]
    Bench(BenchCommand),
    /// Render camera images of a scene in both fidelity modes to PNGs, for people to inspect.
    #[command(after_help = "Example:\n  trainer render --seed 3 --out runs/render")]
    Render(RenderArgs),
    /// Train the CM-SVAE perception module (dataset, checkpoints, MCAP, PNG grid, encoder export).
    #[command(
        after_help = "Example:\n  trainer perception --config configs/perception-smoke.toml --run-dir runs/perception-smoke"
    )]
    Perception(PerceptionArgs),
    /// Probe exported encoders: how well a ridge regression reads the platform below (position,
    /// height, yaw) off the mean latent, on held-out scenes.
    #[command(after_help = "Example:\n  trainer probe assets/perception/encoder --json")]
    Probe(ProbeArgs),
    /// Run an ablation sweep (variants x seeds of a sweep file): here, N runs at a time, or as
    /// a Slurm job array (`--emit slurm`); finished runs are skipped, interrupted ones resumed.
    #[command(after_help = SWEEP_EXAMPLE, after_long_help = SWEEP_HELP)]
    Sweep(SweepArgs),
    /// Overlay the curves of several runs (mean and standard deviation over seeds) and
    /// tabulate their final evaluations per variant.
    #[command(after_help = "Example:\n  trainer compare runs/sweeps/smoke")]
    Compare(CompareArgs),
}

/// The heading of the flags that every subcommand takes, listed after its own.
const GLOBAL: &str = "Global options";

/// `trainer --help`'s rule for relative paths.
const PATHS_HELP: &str = "\
Relative paths: on the command line (and in --set) relative to the working directory; written
in a config or sweep file, relative to that file's directory; the built-in default encoder is
the one in the checkout this binary was built from. So every command works from any directory.

Example:
  trainer train --config configs/smoke.toml --run-dir runs/smoke";

const EVAL_EXAMPLE: &str = "Example:\n  trainer eval runs/smoke --beta-step 0.1 --json";
const SWEEP_EXAMPLE: &str = "Example:\n  trainer sweep configs/sweeps/smoke.toml --jobs 2";

/// `trainer sweep --help`'s account of the sweep directory.
const SWEEP_HELP: &str = "\
Each run lives in DIR/<variant>/seed-<k>/ (a run directory of `trainer train`, plus run.log and
its final evaluation in eval/final/); DIR/sweep.json holds each run's resolved config and its
SHA-256. A run whose config changed is refused unless --force, which moves its old directory
aside to seed-<k>.config-<hash>. Exit codes: 0 when every run finished, 1 when any failed or is
unfinished, 2 for a bad sweep file; a --run process exits 75 when stopped for requeue.

Example:
  trainer sweep configs/sweeps/smoke.toml --jobs 2";

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Env steps per second of the vector env (physics, pilots, costs; no rendering).
    #[command(after_help = "Example:\n  trainer bench env --json")]
    Env(EnvBenchArgs),
    /// Camera views per second of the renderer (48-view batches, readback included).
    #[command(after_help = "Example:\n  trainer bench render --json")]
    Render(RenderBenchArgs),
    /// Milliseconds per Shared-TD3 iteration for the three variants (batch 64, n = 50 and 10).
    #[command(after_help = "Example:\n  trainer bench update --iters 10 --json")]
    Update(UpdateBenchArgs),
    /// Frozen-encoder inference per 48-view batch, and transitions per second with rendering.
    #[command(after_help = "Example:\n  trainer bench encode --json")]
    Encode(EncodeBenchArgs),
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Run directory; must not hold a run already [default: runs/<config file stem>].
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// Serve a live view of one training env for Foxglove (open a Foxglove WebSocket
    /// connection to ws://ADDR; docs/foxglove/layout.json): the topics of `trainer eval
    /// --record`, at most 10 frames a second while a client is connected. Without ADDR
    /// loopback, 127.0.0.1:8765 (port 0: a free port, named in the log); it never blocks the
    /// run and changes nothing of what is trained.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = crate::viz::live::DEFAULT_ADDR)]
    pub live: Option<std::net::SocketAddr>,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Args)]
pub struct ResumeArgs {
    /// The run directory of an earlier `trainer train`.
    pub run_dir: PathBuf,
    /// Change how long the run goes on or how it checkpoints and logs, e.g.
    /// `--set run.epochs=50` (only `run.epochs`, `run.max_iterations`, `checkpoint.*`, `log.*`:
    /// anything else would change the experiment). Saved into the run's `config.toml`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The run directory (its MCAP segments are in `logs/`).
    pub run_dir: PathBuf,
    /// Output directory, created if missing [default: RUN_DIR/report].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub json: JsonArg,
}

/// `trainer eval`'s assistants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AssistantArg {
    /// The target's trained policy (a run directory's checkpoint, or an exported assistant).
    Policy,
    /// No assistant: the pilot alone in both flights (`trainer baseline`'s figures).
    None,
    /// Repeats the pilot's own action, photo request included: checks the assisted path.
    Mirror,
    /// No motion, no lights, no photo: what blending alone costs the pilot.
    Zero,
    /// The privileged scripted guide (it reads the goal from the simulator): what an assistant
    /// can add.
    Guide,
}

/// `trainer eval --help`'s definitions of the figures (docs/evaluation.md has them in full).
const EVAL_FIGURES: &str = "\
The protocol is flown twice on the same env config and seeds: with the assistant, and by the
pilot alone. Figures, per beta and for landings and inspections apart:
  success rate      successes / tasks flown; a task still open at the time limit (or never
                    reached) and an inspection the pilot gave up waiting for a capture are
                    failures
  position error,   at the landing or the capture (XY distance from the platform's centre;
  yaw error         absolute yaw difference), over the tasks that ended with one
  time / initial distance, distance travelled / initial distance
                    from the task's start to its landing or capture, over the same tasks
  captures per request
                    the assistant's captures / the pilot's requests, pooled (assisted only)
  steps from request to capture
                    over the inspections that ended with a capture answering a request
Averages are means over betas (betas where a figure is undefined are left out).

Example:
  trainer eval runs/smoke --beta-step 0.1 --json";

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A run directory of `trainer train` or an exported assistant (`trainer export`);
    /// optional for `--assistant none|mirror|zero|guide` (then `--config` gives the env).
    pub target: Option<PathBuf>,
    /// Who flies beside the pilot.
    #[arg(long, value_enum, default_value_t = AssistantArg::Policy)]
    pub assistant: AssistantArg,
    /// Checkpoint step of a run directory [default: the newest valid one].
    #[arg(long, value_name = "STEP")]
    pub checkpoint: Option<u64>,
    /// Without a target: the config whose `[env]` is flown (an env or a training config).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Change the env for the evaluation only, e.g. `--set env.max_steps=900` (only `env.*`;
    /// the target is not modified).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Beta step of the sweep from 0 to 1 (the paper's 0.01 gives 101 values).
    #[arg(long, default_value_t = 0.01)]
    pub beta_step: f32,
    /// Output directory [default: RUN_DIR/eval/<step>-<assistant>, or
    /// ASSISTANT_DIR/eval/<assistant>, then `-<feedback>`, `-lights-hidden`, `-seeds-<K>`,
    /// `-selection` for pilots other than the protocol's; required without a target].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// How the validation pilots respond to the lights: `may-react` (the default of the
    /// target's config, the paper's protocol), `needs-green` (no photo request or final descent
    /// without green), `ignores`, or `mixed` (the training population, each pilot's type drawn
    /// from its seed with `env.pilot.feedback_weights`).
    #[arg(long, value_enum, value_name = "TYPE")]
    pub feedback: Option<FeedbackArg>,
    /// `hidden`: the assistant acts and shows its lights, but the pilots never see them (the
    /// user study's Assisted condition; `shown` is Assisted-Lights).
    #[arg(long, value_enum, value_name = "SHOWN|HIDDEN")]
    pub lights: Option<LightsArg>,
    /// Pilots per mission and beta, from seeds apart (1: the paper's protocol).
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub pilot_seeds: u32,
    /// Fly the protocol's missions with the pilots of the evaluation during training (seeded
    /// from the target's `eval.seeds`, the default config's for a reference) instead of the
    /// validation protocol's: the figures to choose a recipe or a checkpoint on, so that the
    /// validation figures never steer training. Each mission's pilot flies all its betas, so
    /// compare on many of them: `--pilot-seeds 10 --beta-step 0.1` flies 60 landing pilots in
    /// about the time of the protocol's six.
    #[arg(long)]
    pub selection: bool,
    #[command(flatten)]
    pub guide_args: GuideArgs,
    /// A second assistant flown on the same pilots and seeds: a run directory, an exported
    /// assistant or a reference (`none`, `mirror`, `zero`, `guide`, set up by the `--guide-*`
    /// flags as `--assistant guide` is); reports the paired
    /// difference with McNemar's exact test.
    #[arg(long, value_name = "TARGET")]
    pub against: Option<String>,
    /// Record flights for Foxglove into OUT/recordings/: `N` records the first N missions of
    /// every beta flown by the first pilot, `all` every episode. Per episode: an MCAP of the
    /// assisted flight and one of the pilot alone (the arena in 3D, transforms, both cameras,
    /// the assistant's latent, per-step plots, events; open with docs/foxglove/layout.json), a
    /// top-down PNG of both flights and a GIF of the assisted one. The figures do not change.
    #[arg(long, value_name = "N|all", value_parser = crate::viz::record::Selection::parse)]
    pub record: Option<crate::viz::record::Selection>,
    #[command(flatten)]
    pub json: JsonArg,
}

/// `trainer eval --feedback`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum FeedbackArg {
    MayReact,
    NeedsGreen,
    Ignores,
    Mixed,
}

/// `trainer eval --lights`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum LightsArg {
    Shown,
    Hidden,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The run directory of `trainer train`.
    pub run_dir: PathBuf,
    /// Checkpoint step [default: the newest valid one].
    #[arg(long, value_name = "STEP")]
    pub checkpoint: Option<u64>,
    /// The assistant's directory, created (e.g. `runs/my-assistant`); it must be absent or
    /// empty unless --force.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Replace the assistant (or whatever else) in a non-empty --out.
    #[arg(long)]
    pub force: bool,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Args)]
pub struct BaselineArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub json: JsonArg,
    /// Write one CSV row per beta to this file.
    #[arg(long, value_name = "FILE.csv")]
    pub out: Option<PathBuf>,
    /// Beta step of the sweep from 0 to 1 (the paper's 0.01 gives 101 values).
    #[arg(long, default_value_t = 0.01)]
    pub beta_step: f32,
    /// Fly the protocol a second time with the privileged scripted guide as the assistant (it
    /// reads the goal from the simulator): an upper reference for learned assistants.
    #[arg(long)]
    pub guide: bool,
    #[command(flatten)]
    pub guide_args: GuideArgs,
    /// With --guide: `hidden` flies pilots that never see the guide's lights (against
    /// `shown`, what its lights add).
    #[arg(long, value_enum, value_name = "SHOWN|HIDDEN", requires = "guide")]
    pub lights: Option<LightsArg>,
}

/// How the privileged guide is set up: `trainer baseline --guide` and the guide of
/// `trainer eval --assistant guide` (and `--against guide`).
#[derive(Debug, Args)]
pub struct GuideArgs {
    /// The guide acts only this close to the goal (m) and repeats the pilot farther away
    /// [default: everywhere].
    #[arg(long, value_name = "M")]
    pub guide_reach: Option<f32>,
    /// When the guide captures on a pending photo request, `on-request` (at once) or `in-view`
    /// (once the whole goal is in view with margin); it captures once placed, or just before
    /// the pilot gives up, either way [default: on-request].
    #[arg(long, value_name = "ON-REQUEST|IN-VIEW")]
    pub guide_capture: Option<envsim::guide::GuideCapture>,
    /// The guide captures a request still pending this many env steps after it was made
    /// [default: just before the pilot gives up].
    #[arg(long, value_name = "STEPS")]
    pub guide_capture_deadline: Option<u32>,
    /// The guide shows red while the pilot heads for another platform (within its reach,
    /// where green does not show).
    #[arg(long)]
    pub guide_red: bool,
    /// With --guide-red: red shows within this distance of the goal (m), farther than the
    /// guide's reach too, where it only slows the pilot [default: the guide's reach].
    #[arg(long, value_name = "M", requires = "guide_red")]
    pub guide_red_reach: Option<f32>,
}

impl GuideArgs {
    /// The settings these flags give for `env`'s guide; `needs` names what they need (e.g.
    /// `--guide`), and `present` says whether it was given: without it, any guide flag is bad
    /// input.
    pub fn settings(
        &self,
        env: &envsim::EnvConfig,
        needs: &str,
        present: bool,
    ) -> anyhow::Result<envsim::guide::GuideSettings> {
        let given = self.guide_reach.is_some()
            || self.guide_capture.is_some()
            || self.guide_capture_deadline.is_some()
            || self.guide_red
            || self.guide_red_reach.is_some();
        if !present && given {
            return Err(bad_input(format!(
                "the --guide-* flags set up the guide: they need {needs}"
            )));
        }
        let s = envsim::guide::GuideSettings {
            reach_m: self.guide_reach,
            capture: self.guide_capture.unwrap_or_default(),
            deadline_steps: self.guide_capture_deadline,
            red: self.guide_red,
            red_reach_m: self.guide_red_reach,
        };
        for (flag, reach) in [
            ("--guide-reach", s.reach_m),
            ("--guide-red-reach", s.red_reach_m),
        ] {
            if let Some(reach) = reach
                && (reach.is_nan() || reach <= 0.0)
            {
                return Err(bad_input(format!("{flag} must be positive, got {reach}")));
            }
        }
        if let Some(why) = s
            .deadline_steps
            .and_then(|k| envsim::guide::Guide::capture_deadline_error(env, k))
        {
            return Err(bad_input(format!("--guide-capture-deadline {why}")));
        }
        Ok(s)
    }
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Seed of the scene, the poses and the high-fidelity appearance.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Number of poses to render.
    #[arg(long, default_value_t = 3)]
    pub poses: usize,
    /// Render the paper's nine-platform validation arena instead of a random scene.
    #[arg(long)]
    pub validation: bool,
    /// Depth that maps to black in the depth pictures, metres (0 m maps to white). Default:
    /// each picture spans its own nearest (white) to farthest (black) depth.
    #[arg(long, value_name = "METRES")]
    pub depth_range: Option<f32>,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Args)]
pub struct PerceptionArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Run directory [default: runs/perception-s<train.seed>].
    #[arg(long, value_name = "DIR", alias = "run")]
    pub run_dir: Option<PathBuf>,
    /// Dataset directory, generated there unless it already holds the dataset this config
    /// describes [default: RUN_DIR/dataset].
    #[arg(long, value_name = "DIR")]
    pub dataset: Option<PathBuf>,
    /// Also copy the exported encoder to this directory (e.g. `assets/perception/encoder`).
    #[arg(long, value_name = "DIR")]
    pub export: Option<PathBuf>,
    #[command(flatten)]
    pub json: JsonArg,
}

/// Where `trainer sweep` sends its runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EmitArg {
    /// A Slurm job array script (`DIR/slurm/sweep.sbatch`), one task per unfinished run.
    Slurm,
}

#[derive(Debug, Args)]
pub struct SweepArgs {
    /// The sweep file (TOML: base config, variants, seeds, overrides; see configs/sweeps/).
    pub file: PathBuf,
    /// The sweep directory [default: the file's `dir`, else runs/sweeps/<file stem>].
    #[arg(long, value_name = "DIR")]
    pub dir: Option<PathBuf>,
    /// Runs at a time, each in its own process (each with the sweep file's `threads`).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Train the runs whose resolved config changed afresh (their old directories are moved
    /// aside, never deleted).
    #[arg(long)]
    pub force: bool,
    /// Write a job script for the unfinished runs instead of running them here.
    #[arg(long, value_enum, value_name = "SYSTEM")]
    pub emit: Option<EmitArg>,
    /// Run only this run of the sweep in this process: what each of --jobs' processes and each
    /// Slurm array task does.
    #[arg(long, value_name = "VARIANT/seed-K")]
    pub run: Option<String>,
    /// With --run: the sweep process that started this one (stop when it is gone).
    #[arg(long, value_name = "PID", hide = true)]
    pub parent: Option<u32>,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Sweep directories (with sweep.json) and run directories, in any mix.
    #[arg(required = true)]
    pub paths: Vec<PathBuf>,
    /// Output directory [default: DIR/compare for one sweep directory; required otherwise].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Args)]
pub struct ProbeArgs {
    /// Exported encoder directories (`encoder.bpk`, `encoder.json`), each probed on the same
    /// poses.
    #[arg(required = true, value_name = "ENCODER_DIR")]
    pub encoders: Vec<PathBuf>,
    /// Perception config whose `[probe]`, `[env]` and `[renderer]` sections are used.
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Args)]
pub struct EnvBenchArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Vector steps per timed run.
    #[arg(long, default_value_t = 1000)]
    pub steps: u32,
    /// Timed runs; the median is reported.
    #[arg(long, default_value_t = 3)]
    pub repeats: u32,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Args)]
pub struct RenderBenchArgs {
    /// Envs per batch (two camera views each).
    #[arg(long, default_value_t = 24)]
    pub envs: usize,
    /// Batches per timed run.
    #[arg(long, default_value_t = 100)]
    pub batches: u32,
    /// Timed runs per mode; the median is reported.
    #[arg(long, default_value_t = 3)]
    pub repeats: u32,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Args)]
pub struct UpdateBenchArgs {
    /// Timed iterations per variant and sequence length (an even number covers actor steps
    /// fairly: the actor runs every second iteration).
    #[arg(long, default_value_t = 20)]
    pub iters: usize,
    /// Untimed iterations first.
    #[arg(long, default_value_t = 4)]
    pub warmup: usize,
    /// Mini-batch size.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Sequence lengths (lags) to measure, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "50,10")]
    pub seq_lens: Vec<usize>,
    /// LSTM implementation: `fused` (one op per sequence, hand-written backward; flex only,
    /// other devices compose) or `composed` (burn tensor ops step by step).
    #[arg(long, default_value = "fused")]
    pub lstm: String,
    /// Backend: flex, wgpu or cuda (the latter two need the cargo features).
    #[arg(long, default_value = "flex")]
    pub device: String,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Args)]
pub struct EncodeBenchArgs {
    /// Envs per batch (two camera views each).
    #[arg(long, default_value_t = 24)]
    pub envs: usize,
    /// Batches per timed run.
    #[arg(long, default_value_t = 20)]
    pub batches: u32,
    /// Timed runs; the median is reported.
    #[arg(long, default_value_t = 3)]
    pub repeats: u32,
    /// Exported encoder directory [default: an untrained encoder of the perception config's
    /// `[model]` and `[env.camera]`; the cost does not depend on the weights].
    #[arg(long, value_name = "DIR")]
    pub encoder: Option<PathBuf>,
    /// Perception config for the untrained encoder (`trainer perception`'s TOML and `--set`).
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub json: JsonArg,
}

impl ConfigArgs {
    /// The config these arguments resolve to: defaults, the file, the overrides, then
    /// `validate`; errors name the file and the field.
    fn resolve<T: serde::de::DeserializeOwned>(
        &self,
        validate: impl FnOnce(&T) -> Result<(), config::Invalid>,
    ) -> anyhow::Result<T> {
        config::load_valid(self.config.as_deref(), &self.overrides, &[], validate)
    }

    fn env(&self) -> anyhow::Result<envsim::EnvConfig> {
        crate::train::config::load_env(self.config.as_deref(), &self.overrides)
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    let verbose = cli.global.verbose;
    if let Some(threads) = cli.global.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()
            .map_err(|e| bad_input(format!("--threads {threads}: {e}")))?;
    }
    match cli.command {
        Command::Train(a) => {
            let file = a.config.config.as_deref();
            let cfg = crate::train::config::TrainConfig::load(file, &a.config.overrides)?;
            let (overrides, dir) = (&a.config.overrides, a.run_dir.as_deref());
            commands::train::train(cfg, file, overrides, dir, a.live, a.json.json)
        }
        Command::Resume(a) => {
            let run = RunDir::existing(a.run_dir)?;
            let cfg = run.resumed_config(&a.overrides)?;
            commands::train::resume(&run, cfg, &a.overrides, a.json.json)
        }
        Command::Report(a) => {
            let run = RunDir::existing(a.run_dir)?;
            let out = a.out.unwrap_or_else(|| run.report());
            commands::report::run(&run, &out, a.json.json)
        }
        Command::Eval(a) => {
            use crate::evaluation::Reference;
            use commands::eval::{AgainstTarget, AssistantChoice};
            use envsim::pilot::ValidationFeedback;
            if a.pilot_seeds == 0 {
                return Err(bad_input("--pilot-seeds must be at least 1"));
            }
            let policy = a.assistant == AssistantArg::Policy;
            let reference = |guide| match a.assistant {
                AssistantArg::Policy => AssistantChoice::Policy,
                AssistantArg::None => AssistantChoice::Reference(Reference::None),
                AssistantArg::Mirror => AssistantChoice::Reference(Reference::Mirror),
                AssistantArg::Zero => AssistantChoice::Reference(Reference::Zero),
                AssistantArg::Guide => AssistantChoice::Reference(Reference::Guide(guide)),
            };
            let resolved = crate::assistant::resolve_target(
                a.target.as_deref(),
                policy,
                commands::eval::choice_name(reference(envsim::guide::GuideSettings::DEFAULT)),
                a.checkpoint,
                a.config.as_deref(),
                &a.overrides,
            )?;
            // A reference's name, unless a directory of that name exists.
            let against_reference = a
                .against
                .as_deref()
                .and_then(|t| Reference::parse(t).filter(|_| !Path::new(t).exists()));
            let guided = a.assistant == AssistantArg::Guide
                || against_reference.is_some_and(|r| r.guide_settings().is_some());
            let guide = a.guide_args.settings(
                &resolved.env,
                "--assistant guide or --against guide",
                guided,
            )?;
            let assistant = reference(guide);
            let against = match (a.against, against_reference) {
                (None, _) => None,
                (Some(_), Some(Reference::Guide(_))) => {
                    Some(AgainstTarget::Reference(Reference::Guide(guide)))
                }
                (Some(_), Some(r)) => Some(AgainstTarget::Reference(r)),
                (Some(t), None) => {
                    let dir = PathBuf::from(t);
                    let r = crate::assistant::resolve_target(
                        Some(&dir),
                        true,
                        "policy",
                        None,
                        None,
                        &[],
                    )?;
                    Some(AgainstTarget::Dir(dir, Box::new(r)))
                }
            };
            let feedback = a.feedback.map(|f| match f {
                FeedbackArg::MayReact => ValidationFeedback::MayReact,
                FeedbackArg::NeedsGreen => ValidationFeedback::NeedsGreen,
                FeedbackArg::Ignores => ValidationFeedback::Ignores,
                FeedbackArg::Mixed => ValidationFeedback::Mixed,
            });
            commands::eval::run(&commands::eval::EvalRequest {
                resolved,
                target: a.target,
                assistant,
                beta_step: a.beta_step,
                out: a.out,
                feedback,
                lights_hidden: a.lights == Some(LightsArg::Hidden),
                pilot_seeds: a.pilot_seeds,
                selection: a.selection,
                against,
                record: a.record,
                json: a.json.json,
            })
        }
        Command::Export(a) => {
            commands::eval::export(&a.run_dir, a.checkpoint, &a.out, a.force, a.json.json)
        }
        Command::Baseline(a) => {
            let mut env = a.config.env()?;
            env.pilot.sees_lights = a.lights != Some(LightsArg::Hidden);
            commands::baseline::run(
                &env,
                a.beta_step,
                a.out.as_deref(),
                a.guide
                    .then_some(a.guide_args.settings(&env, "--guide", a.guide)?),
                a.json.json,
            )
        }
        Command::Bench(BenchCommand::Env(a)) => {
            let env = a.config.env()?;
            bench::env::run(&env, a.steps, a.repeats, a.json.json)
        }
        Command::Bench(BenchCommand::Render(a)) => {
            let (envs, batches, repeats) = (a.envs, a.batches, a.repeats);
            bench::render::run(
                bench::BatchRuns {
                    envs,
                    batches,
                    repeats,
                },
                a.json.json,
            )
        }
        Command::Bench(BenchCommand::Update(a)) => {
            bench::update::run(&bench::update::UpdateBench {
                iters: a.iters,
                warmup: a.warmup,
                batch: a.batch,
                seq_lens: a.seq_lens,
                lstm: a.lstm,
                device: a.device,
                json: a.json.json,
            })
        }
        Command::Bench(BenchCommand::Encode(a)) => {
            let encoder = match a.encoder {
                Some(dir) => bench::encode::EncoderChoice::Exported(dir),
                None => bench::encode::EncoderChoice::Untrained(Box::new(
                    a.config
                        .resolve(crate::perception::PerceptionConfig::validate)?,
                )),
            };
            let (envs, batches, repeats) = (a.envs, a.batches, a.repeats);
            let runs = bench::BatchRuns {
                envs,
                batches,
                repeats,
            };
            bench::encode::run(runs, &encoder, a.json.json)
        }
        Command::Perception(a) => {
            let cfg = a
                .config
                .resolve(crate::perception::PerceptionConfig::validate)?;
            let run = a.run_dir.map_or_else(
                || crate::perception::run::RunDir::default_for(&cfg),
                crate::perception::run::RunDir::new,
            );
            let (data, export) = (a.dataset.as_deref(), a.export.as_deref());
            commands::perception::run(&cfg, &run, data, export, a.json.json)
        }
        Command::Probe(a) => {
            let cfg = a
                .config
                .resolve(crate::perception::PerceptionConfig::validate)?;
            commands::perception::probe_encoders(&cfg, &a.encoders, a.json.json)
        }
        Command::Sweep(a) => {
            use commands::sweep::Mode;
            if a.jobs == 0 {
                return Err(bad_input("--jobs must be at least 1"));
            }
            let mode = match (a.run, a.emit) {
                (Some(_), Some(_)) => {
                    return Err(bad_input(
                        "--run and --emit are separate uses of trainer sweep",
                    ));
                }
                (Some(name), None) => Mode::One {
                    name,
                    parent: a.parent,
                },
                (None, Some(EmitArg::Slurm)) => Mode::EmitSlurm,
                (None, None) => Mode::All,
            };
            commands::sweep::run(&commands::sweep::SweepRequest {
                sweep: crate::sweep::Sweep::open(&a.file, a.dir.as_deref())?,
                mode,
                jobs: a.jobs,
                force: a.force,
                verbose,
                json: a.json.json,
            })
        }
        Command::Compare(a) => {
            let comparison = crate::compare::Comparison::gather(&a.paths)?;
            let out = match (a.out, &comparison.default_out) {
                (Some(out), _) => out,
                (None, Some(out)) => out.clone(),
                (None, None) => {
                    return Err(bad_input(
                        "compare: --out DIR is needed unless one sweep directory is compared \
                         (its comparison goes to DIR/compare)",
                    ));
                }
            };
            commands::compare::run(&comparison, &out, a.json.json)
        }
        Command::Render(a) => commands::render::run(&commands::render::RenderRequest {
            seed: a.seed,
            out: a.out,
            poses: a.poses,
            validation: a.validation,
            depth_range: a.depth_range,
            json: a.json.json,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_is_well_formed() {
        Cli::command().debug_assert();
    }

    /// Every subcommand's help ends with an example, and lists the global flags after its own.
    #[test]
    fn every_subcommand_has_an_example_and_the_global_flags_last() {
        let mut root = Cli::command();
        root.build();
        let mut checked = 0;
        let mut all: Vec<&clap::Command> = root
            .get_subcommands()
            .filter(|c| c.get_name() != "help")
            .collect();
        let nested: Vec<&clap::Command> = all.iter().flat_map(|c| c.get_subcommands()).collect();
        all.extend(nested);
        for c in all.into_iter().filter(|c| c.get_name() != "help") {
            let help = c.clone().render_help().to_string();
            assert!(
                help.contains("Example:\n  trainer "),
                "{}: {help}",
                c.get_name()
            );
            for a in c.get_arguments().filter(|a| a.is_global_set()) {
                assert_eq!(a.get_help_heading(), Some(GLOBAL), "{}", c.get_name());
            }
            let long = c.clone().render_long_help().to_string();
            let own = long.find("Options:").unwrap_or(0);
            let global = long.find("Global options:").expect("a global heading");
            assert!(own < global, "{}: the global flags come last", c.get_name());
            checked += 1;
        }
        assert!(checked >= 16, "{checked}");
    }

    #[test]
    fn parses_a_report_command_line() {
        let cli = Cli::try_parse_from(["trainer", "report", "runs/a"]).unwrap();
        let Command::Report(a) = cli.command else {
            panic!("not report")
        };
        assert_eq!(
            (a.run_dir, a.out, a.json.json),
            ("runs/a".into(), None, false)
        );
        let cli = Cli::try_parse_from(["trainer", "report", "r", "--out", "o", "--json"]).unwrap();
        let Command::Report(a) = cli.command else {
            panic!("not report")
        };
        assert_eq!((a.out, a.json.json), (Some("o".into()), true));
    }

    #[test]
    fn parses_sweep_and_compare_command_lines() {
        let cli = Cli::try_parse_from([
            "trainer", "sweep", "s.toml", "--jobs", "2", "--emit", "slurm", "--force",
        ])
        .unwrap();
        let Command::Sweep(a) = cli.command else {
            panic!("not sweep")
        };
        assert_eq!(
            (a.file, a.jobs, a.emit, a.force),
            ("s.toml".into(), 2, Some(EmitArg::Slurm), true)
        );
        assert_eq!((a.dir, a.run, a.parent), (None, None, None));
        let cli = Cli::try_parse_from(["trainer", "sweep", "s.toml", "--run", "a/seed-1"]).unwrap();
        let Command::Sweep(a) = cli.command else {
            panic!("not sweep")
        };
        assert_eq!((a.jobs, a.run.as_deref()), (1, Some("a/seed-1")));
        assert!(Cli::try_parse_from(["trainer", "sweep", "s.toml", "--emit", "pbs"]).is_err());
        assert!(
            Cli::try_parse_from(["trainer", "compare"]).is_err(),
            "a path is required"
        );
        let cli = Cli::try_parse_from(["trainer", "compare", "a", "b", "--json"]).unwrap();
        let Command::Compare(a) = cli.command else {
            panic!("not compare")
        };
        assert_eq!((a.paths.len(), a.out, a.json.json), (2, None, true));
    }
}
