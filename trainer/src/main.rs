//! The `trainer` binary: parses the command line, dispatches, maps errors to exit codes
//! (0 success, 2 bad input, 1 internal failure). All logic lives in the `trainer` library.

use clap::Parser;
use trainer::cli::Cli;

fn main() {
    let cli = Cli::parse();
    trainer::logging::init(cli.global.verbose);
    // A panic is an internal failure like any other: its message is printed by the default
    // hook, and the exit code is 1, not Rust's 101.
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| trainer::cli::run(cli))) {
        Ok(Ok(())) => {}
        Ok(Err(err)) => {
            let code = trainer::error::exit_code(&err);
            eprintln!("error: {err:#}");
            std::process::exit(code);
        }
        Err(_) => {
            eprintln!("error: internal failure (panic, see above)");
            std::process::exit(1);
        }
    }
}
