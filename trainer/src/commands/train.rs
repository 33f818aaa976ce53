//! `trainer train` and `trainer resume`: the training server ([`crate::train`]) on a run
//! directory, its end-of-segment summary on stderr and, with `--json`, as the last stdout line.
//! A run stopped for requeue (SIGUSR1, or its batch job's end near) exits with code 75.

use crate::train::config::TrainConfig;
use crate::train::run_dir::{Invocation, RunDir};
use crate::train::summary::Summary;
use std::path::Path;

/// `trainer train`: a new run. `cfg` was resolved from `config_file` (if any) and `overrides`,
/// which the run directory records; `run_dir` defaults to `runs/<config file stem>`; `live`
/// serves the live view of one training env there.
pub fn train(
    cfg: TrainConfig,
    config_file: Option<&Path>,
    overrides: &[String],
    run_dir: Option<&Path>,
    live: Option<std::net::SocketAddr>,
    json: bool,
) -> anyhow::Result<()> {
    let run = run_dir.map_or_else(|| RunDir::default_for(config_file), RunDir::new);
    let invocation = Invocation::new(config_file, overrides);
    let summary = crate::train::start_live(&run, cfg, &invocation, live)?;
    report(&summary, json)
}

/// `trainer resume`: continues `run` from its newest valid checkpoint with `cfg`, its config
/// with `overrides` applied.
pub fn resume(
    run: &RunDir,
    cfg: TrainConfig,
    overrides: &[String],
    json: bool,
) -> anyhow::Result<()> {
    let summary = crate::train::resume(run, cfg, overrides)?;
    report(&summary, json)
}

fn report(summary: &Summary, json: bool) -> anyhow::Result<()> {
    eprintln!("{}", summary.line());
    if json {
        crate::output::print_json_line(summary)?;
    }
    summary.requeue_as_error()
}
