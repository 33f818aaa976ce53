//! The command line (clap derive): a `Parser` root, one `Subcommand` enum, and the dispatch.
//! Each subcommand's logic lives in its own library module; this file only parses and routes.

use clap::{Args, Parser, Subcommand};

/// wingman: a headless, parallel RL training server for a shared-autonomy UAV assistant.
#[derive(Debug, Parser)]
#[command(name = "trainer", version, about)]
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
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// Worker threads for rayon (default: all cores).
    #[arg(long, global = true)]
    pub threads: Option<usize>,
}

/// Where a command reads its configuration from.
#[derive(Debug, Clone, Default, Args)]
pub struct ConfigArgs {
    /// TOML config file (defaults apply to every field it leaves out).
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Override one field, e.g. `--set env.num_envs=8` (repeatable; applied after the file).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train the assistant (Shared-TD3 or an ablation) in a new run directory.
    Train(crate::train::TrainArgs),
    /// Continue a run from its newest valid checkpoint.
    Resume(crate::train::ResumeArgs),
    /// Plot a run's MCAP curves to PNGs and write a one-page summary.
    Report(crate::report::ReportArgs),
    /// Fly the paper's validation protocol with a checkpoint's assistant beside the pilot.
    Eval(crate::eval::EvalArgs),
    /// Run the paper's validation protocol for the unassisted simulated pilot.
    Baseline(crate::baseline::BaselineArgs),
    /// Benchmarks of the hot paths.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Render camera images of a scene in both fidelity modes to PNGs, for people to inspect.
    Render(crate::render_cmd::RenderArgs),
    /// Train the CM-SVAE perception module (dataset, checkpoints, MCAP, PNG grid, encoder export).
    Perception(crate::perception_cmd::PerceptionArgs),
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Env steps per second of the vector env (physics, pilots, costs; no rendering).
    Env(crate::bench::env::EnvBenchArgs),
    /// Camera views per second of the renderer (48-view batches, readback included).
    Render(crate::bench::render::RenderBenchArgs),
    /// Milliseconds per Shared-TD3 iteration for the three variants (batch 64, n = 50 and 10).
    Update(crate::bench::update::UpdateBenchArgs),
    /// Frozen-encoder inference per 48-view batch, and transitions per second with rendering.
    Encode(crate::bench::encode::EncodeBenchArgs),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    if let Some(threads) = cli.global.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()
            .map_err(|e| crate::error::bad_input(format!("--threads {threads}: {e}")))?;
    }
    match cli.command {
        Command::Train(args) => crate::train::train(&args),
        Command::Resume(args) => crate::train::resume(&args),
        Command::Report(args) => crate::report::run(&args),
        Command::Eval(args) => crate::eval::run(&args),
        Command::Baseline(args) => crate::baseline::run(&args),
        Command::Bench(BenchCommand::Env(args)) => crate::bench::env::run(&args),
        Command::Bench(BenchCommand::Render(args)) => crate::bench::render::run(&args),
        Command::Bench(BenchCommand::Update(args)) => crate::bench::update::run(&args),
        Command::Bench(BenchCommand::Encode(args)) => crate::bench::encode::run(&args),
        Command::Perception(args) => crate::perception_cmd::run(&args),
        Command::Render(args) => crate::render_cmd::run(&args),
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
}
