//! `trainer bench env`: vector-env steps per second.

#[derive(Debug, clap::Args)]
pub struct EnvBenchArgs {
    #[command(flatten)]
    pub config: crate::cli::ConfigArgs,
    /// Print one JSON object as the last stdout line.
    #[arg(long)]
    pub json: bool,
}

pub fn run(_args: &EnvBenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("bench env: in progress")
}
