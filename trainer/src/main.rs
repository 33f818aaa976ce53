//! The `trainer` binary: parses the command line, dispatches, maps errors to exit codes
//! (0 success, 2 bad input, 1 internal failure, 75 a training run stopped for requeue). All
//! logic lives in the `trainer` library.

use clap::Parser;
use trainer::cli::Cli;

fn main() {
    runtime_dir();
    keep_freed_memory();
    let cli = Cli::parse();
    trainer::logging::init(cli.global.verbose);
    // A panic is an internal failure like any other: its message is printed by the default
    // hook, and the exit code is 1, not Rust's 101.
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| trainer::cli::run(cli))) {
        Ok(Ok(())) => {}
        Ok(Err(err)) => {
            let code = trainer::error::exit_code(&err);
            if code == trainer::error::EXIT_REQUEUE {
                eprintln!("{err:#}");
            } else {
                eprintln!("error: {err:#}");
            }
            std::process::exit(code);
        }
        Err(_) => {
            eprintln!("error: internal failure (panic, see above)");
            std::process::exit(1);
        }
    }
}

/// The learner allocates and frees the same few-hundred-kB tensors every iteration. glibc
/// serves blocks of that size with fresh `mmap`s by default and returns them on free, so every
/// iteration paid for page faults and zeroed pages (a fifth of the update iteration's time in a
/// profile). Serving them from the heap and keeping up to 256 MiB of freed memory removes
/// that; `GLIBC_TUNABLES` with a `glibc.malloc` setting keeps the user's choice instead.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        if std::env::var("GLIBC_TUNABLES").is_ok_and(|t| t.contains("glibc.malloc")) {
            return;
        }
        // SAFETY: mallopt only changes allocator parameters; called before any thread starts.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
            libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
        }
    }
}

/// Mesa's Vulkan and EGL drivers look for a per-user runtime directory and print
/// `error: XDG_RUNTIME_DIR is invalid or not set` on every start without one, although
/// offscreen rendering never needs it. On headless machines (no login session) point it at a
/// private directory of our own, before any thread starts.
fn runtime_dir() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir()) {
        return;
    }
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    // The process's user owns /proc/self.
    let uid = std::fs::metadata("/proc/self").map_or(0, |m| m.uid());
    let dir = std::env::temp_dir().join(format!("wingman-runtime-{uid}"));
    let made = std::fs::DirBuilder::new().mode(0o700).create(&dir);
    if made.is_ok() || dir.is_dir() {
        // SAFETY: called first thing in `main`, while the process has a single thread, so no
        // other thread can read the environment concurrently.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
    }
}
