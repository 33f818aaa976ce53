//! The `trainer` binary: parses the command line, dispatches, maps errors to exit codes
//! (0 success, 2 bad input, 1 internal failure). All logic lives in the `trainer` library.

use clap::Parser;
use trainer::cli::Cli;

fn main() {
    let cli = Cli::parse();
    trainer::logging::init(cli.global.verbose);
    match trainer::cli::run(cli) {
        Ok(()) => {}
        Err(err) => {
            let code = trainer::error::exit_code(&err);
            eprintln!("error: {err:#}");
            std::process::exit(code);
        }
    }
}
