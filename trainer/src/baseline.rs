//! `trainer baseline`: the paper's simulated validation protocol for the unassisted pilot.

#[derive(Debug, clap::Args)]
pub struct BaselineArgs {
    #[command(flatten)]
    pub config: crate::cli::ConfigArgs,
    /// Print one JSON object as the last stdout line.
    #[arg(long)]
    pub json: bool,
    /// Write one CSV row per beta to this file.
    #[arg(long, value_name = "FILE.csv")]
    pub out: Option<std::path::PathBuf>,
}

pub fn run(_args: &BaselineArgs) -> anyhow::Result<()> {
    anyhow::bail!("baseline: in progress")
}
