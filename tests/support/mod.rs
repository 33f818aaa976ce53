//! What the end-to-end tests that run the real `trainer` binary share (`mod support;`).
#![allow(dead_code)]

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The workspace root: configs and the committed encoder are named relative to it.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

pub fn command<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Command {
    command_on(2, args)
}

/// `trainer --threads THREADS ARGS` in the workspace root.
pub fn command_on<S: AsRef<std::ffi::OsStr>>(threads: usize, args: &[S]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_trainer"));
    c.args(args)
        .current_dir(root())
        .env("RUST_LOG", "info")
        .arg("--threads")
        .arg(threads.to_string());
    c
}

pub fn trainer<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    command(args).output().expect("trainer runs")
}

pub fn spawn<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Child {
    command(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("trainer starts")
}

/// Sends the signal `name` (`TERM`, `USR1`, ...) to `pid`; false when there is no such
/// process (any more).
pub fn signal(pid: u32, name: &str) -> bool {
    Command::new("kill")
        .args([&format!("-{name}"), &pid.to_string()])
        .stderr(Stdio::null())
        .status()
        .unwrap()
        .success()
}

/// Sends SIGTERM, as a service manager would.
pub fn sigterm(child: &Child) {
    assert!(signal(child.id(), "TERM"));
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The last stdout line, parsed as JSON.
pub fn last_json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .last()
        .unwrap_or_else(|| panic!("no stdout; stderr: {}", stderr(out)));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("last line is not JSON ({e}): {line}"))
}

pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wingman-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

pub fn run_ok(args: &[String]) -> serde_json::Value {
    let out = trainer(args);
    assert!(out.status.success(), "{args:?}: {}", stderr(&out));
    last_json(&out)
}

pub fn checkpoint_steps(run_dir: &Path) -> Vec<u64> {
    let mut v: Vec<u64> = std::fs::read_dir(run_dir.join("checkpoints"))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse().ok())
        .collect();
    v.sort_unstable();
    v
}

pub fn wait_until(what: &str, child: &mut Child, mut ready: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ready() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "trainer exited before {what}"
        );
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "timeout: {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A trainer whose stderr is read as it runs, so a test can wait for a log line.
pub struct Watched {
    pub child: Child,
    stderr: Arc<Mutex<String>>,
    reader: std::thread::JoinHandle<()>,
}

impl Watched {
    pub fn spawn(args: &[String]) -> Self {
        Self::start(command(args))
    }

    /// Starts `cmd` (stdout and stderr piped).
    pub fn start(mut cmd: Command) -> Self {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("trainer starts");
        let pipe = child.stderr.take().expect("piped stderr");
        let stderr = Arc::new(Mutex::new(String::new()));
        let sink = stderr.clone();
        let reader = std::thread::spawn(move || {
            for line in std::io::BufReader::new(pipe).lines() {
                let Ok(line) = line else { break };
                let mut s = sink.lock().unwrap();
                s.push_str(&line);
                s.push('\n');
            }
        });
        Self {
            child,
            stderr,
            reader,
        }
    }

    /// Waits until a stderr line contains `needle`.
    pub fn wait_for_line(&mut self, needle: &str) {
        let stderr = self.stderr.clone();
        wait_until(
            &format!("a log line with {needle:?}"),
            &mut self.child,
            || stderr.lock().unwrap().contains(needle),
        );
    }

    /// The stderr read so far.
    pub fn stderr_text(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    /// Waits for the exit; the output with all of stderr.
    pub fn finish(self) -> Output {
        let mut out = self.child.wait_with_output().unwrap();
        self.reader.join().unwrap();
        out.stderr = Arc::try_unwrap(self.stderr)
            .unwrap()
            .into_inner()
            .unwrap()
            .into_bytes();
        out
    }
}
