//! Tracing setup: human-readable lines on stderr, so stdout stays free for `--json` output;
//! coloured only on a terminal (a sweep's `run.log`, a batch job's output file stay plain).

/// Installs the global subscriber. `RUST_LOG` overrides the level chosen by `-v`.
pub fn init(verbose: u8) {
    let default = match verbose {
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .try_init();
}
