//! Records the commit this binary is built from as `WINGMAN_BUILD_COMMIT`, with `-dirty` when
//! tracked files differ from it, so that a run names the code that trained it even when the
//! checkout has moved on since the build. Left unset outside a git checkout. `WINGMAN_VERSION`
//! is what `trainer --version` prints: the crate's version and that commit.

use std::path::Path;
use std::process::Command;

/// What the binary is built from, relative to the workspace root.
const SOURCES: [&str; 5] = ["envsim", "renderer", "trainer", "Cargo.toml", "Cargo.lock"];

fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(root)
        .args(args)
        .output()
        .ok()
        .filter(|o| o.status.success())?;
    Some(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let manifest = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    let root = Path::new(&manifest)
        .parent()
        .expect("the trainer crate lies in the workspace");
    // Rerun when the commit moves (HEAD, the branch it names, the index a commit rewrites) or
    // when any source the binary is built from changes, so `-dirty` stays true.
    for path in SOURCES {
        println!("cargo:rerun-if-changed={}", root.join(path).display());
    }
    let mut watched = vec!["HEAD".to_string(), "index".into(), "packed-refs".into()];
    watched.extend(git(root, &["symbolic-ref", "-q", "HEAD"]));
    for name in watched {
        let args = ["rev-parse", "--path-format=absolute", "--git-path", &name];
        // A path that is not there (no packed refs yet, a branch kept only in them) would
        // count as changed on every build.
        if let Some(path) = git(root, &args).filter(|p| Path::new(p).exists()) {
            println!("cargo:rerun-if-changed={path}");
        }
    }
    let version = std::env::var("CARGO_PKG_VERSION").expect("cargo sets CARGO_PKG_VERSION");
    let Some(head) = git(root, &["rev-parse", "HEAD"]).filter(|h| !h.is_empty()) else {
        println!("cargo:rustc-env=WINGMAN_VERSION={version}");
        return;
    };
    // Without optional locks `git status` leaves the index as it is: rewriting it would make
    // the next build run this script, and rebuild the trainer, again.
    let status = [
        "--no-optional-locks",
        "status",
        "--porcelain",
        "--untracked-files=no",
        "--",
    ];
    let dirty = git(root, &[&status[..], &SOURCES[..]].concat()).is_some_and(|s| !s.is_empty());
    let commit = if dirty { format!("{head}-dirty") } else { head };
    println!("cargo:rustc-env=WINGMAN_BUILD_COMMIT={commit}");
    println!("cargo:rustc-env=WINGMAN_VERSION={version} (commit {commit})");
}
