//! Files written so that a crash or a full disk never leaves a half-written file in place of
//! a good one: write a temp file in the same directory, fsync it, rename it over the target,
//! fsync the directory.

use anyhow::Context;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let (pending, mut file) = Pending::create(path)?;
    file.write_all(bytes)
        .with_context(|| format!("writing {}", pending.tmp.display()))?;
    pending.commit(file)
}

/// A file being written under a temp name beside its target: [`Pending::commit`] syncs it and
/// renames it into place; dropped uncommitted, the temp file is removed. For files written
/// over time (a recording) that [`write_atomic`] cannot hold in memory at once.
pub struct Pending {
    tmp: PathBuf,
    path: PathBuf,
    dir: PathBuf,
    committed: bool,
}

impl Pending {
    /// The temp file of `path` (created, truncated) and its open handle.
    pub fn create(path: &Path) -> anyhow::Result<(Self, File)> {
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        let name = path
            .file_name()
            .context("target has no file name")?
            .to_string_lossy();
        let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
        let file = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let pending = Self {
            tmp,
            path: path.to_path_buf(),
            dir,
            committed: false,
        };
        Ok((pending, file))
    }

    /// Syncs `file` (the handle of [`Pending::create`], all written) and renames it over the
    /// target.
    pub fn commit(mut self, file: File) -> anyhow::Result<()> {
        file.sync_all()
            .with_context(|| format!("syncing {}", self.tmp.display()))?;
        drop(file);
        std::fs::rename(&self.tmp, &self.path).with_context(|| {
            format!("renaming {} to {}", self.tmp.display(), self.path.display())
        })?;
        self.committed = true;
        if let Ok(d) = File::open(&self.dir) {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_atomically_and_leaves_no_temp() {
        let dir = std::env::temp_dir().join(format!("wingman-fsio-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.csv");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let leftovers: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .ends_with(".tmp")
            })
            .collect();
        assert!(leftovers.is_empty());
        // A target in a missing directory fails and leaves the old file alone.
        assert!(write_atomic(&dir.join("missing/x.csv"), b"x").is_err());
    }
}
