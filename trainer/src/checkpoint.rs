//! Checkpoints on disk: `checkpoints/<step>/` holds named files plus `manifest.json` with each
//! file's length and CRC-32. A checkpoint is written into a temp directory, every file and the
//! directory fsynced, then renamed into place, so a crash or a full disk never leaves a
//! half-written checkpoint under a step name and never touches the earlier ones. Loading
//! verifies every checksum; a corrupt or truncated checkpoint is reported and skipped.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

const MANIFEST: &str = "manifest.json";

/// One file's entry in the manifest.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    pub len: u64,
    pub crc32: u32,
}

/// The manifest of a checkpoint.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Manifest {
    pub step: u64,
    pub files: BTreeMap<String, FileEntry>,
}

/// Why a checkpoint could not be used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{dir}: missing or unreadable manifest: {why}")]
    Manifest { dir: PathBuf, why: String },
    #[error("{dir}: file `{file}` is missing or unreadable: {why}")]
    Missing {
        dir: PathBuf,
        file: String,
        why: String,
    },
    #[error("{dir}: file `{file}` is corrupt ({why})")]
    Corrupt {
        dir: PathBuf,
        file: String,
        why: String,
    },
    /// A file name that cannot be a checkpoint file.
    #[error("{dir}: invalid checkpoint file name `{file}`")]
    InvalidName { dir: PathBuf, file: String },
    /// Writing, renaming or removing on disk failed.
    #[error("{action} {path}: {source}")]
    Io {
        action: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
}

/// `result`'s I/O error as [`CheckpointError::Io`] about `path`.
fn io<T>(
    result: std::io::Result<T>,
    action: &'static str,
    path: &Path,
) -> Result<T, CheckpointError> {
    result.map_err(|source| CheckpointError::Io {
        action,
        path: path.to_path_buf(),
        source,
    })
}

impl CheckpointError {
    /// The checkpoint directory the error is about.
    pub fn dir(&self) -> &Path {
        match self {
            Self::Manifest { dir, .. }
            | Self::Missing { dir, .. }
            | Self::Corrupt { dir, .. }
            | Self::InvalidName { dir, .. } => dir,
            Self::Io { path, .. } => path,
        }
    }
}

/// A verified checkpoint's files, by name.
#[derive(Debug)]
pub struct Loaded {
    pub step: u64,
    pub dir: PathBuf,
    pub files: BTreeMap<String, Vec<u8>>,
}

impl Loaded {
    /// One file's bytes, or an error naming it.
    pub fn file(&self, name: &str) -> Result<&[u8], CheckpointError> {
        self.files
            .get(name)
            .map(Vec::as_slice)
            .ok_or_else(|| CheckpointError::Missing {
                dir: self.dir.clone(),
                file: name.to_string(),
                why: "not in the manifest".into(),
            })
    }
}

/// Seals the directory `dir` (files in subdirectories too): writes its `manifest.json` with
/// every other file's length and CRC-32 under its relative path (`/`-separated), so that
/// [`verify_dir`] finds any flipped bit or truncation. The caller makes the directory's
/// appearance atomic (write it under a temp name, seal, rename).
pub fn seal_dir(dir: &Path, step: u64) -> Result<Manifest, CheckpointError> {
    let mut manifest = Manifest {
        step,
        files: BTreeMap::new(),
    };
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in io(std::fs::read_dir(&d), "listing", &d)? {
            let path = io(entry, "listing", &d)?.path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            let rel = path
                .strip_prefix(dir)
                .expect("under dir")
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join("/");
            if rel == MANIFEST {
                continue;
            }
            let bytes = io(std::fs::read(&path), "reading", &path)?;
            manifest.files.insert(
                rel,
                FileEntry {
                    len: bytes.len() as u64,
                    crc32: crc32fast::hash(&bytes),
                },
            );
        }
    }
    let text = serde_json::to_vec_pretty(&manifest).expect("a manifest serialises");
    write_synced(&dir.join(MANIFEST), &text)?;
    sync_dir(dir);
    Ok(manifest)
}

/// Verifies a directory sealed by [`seal_dir`]: the manifest is there and every file it
/// names has its length and CRC-32.
pub fn verify_dir(dir: &Path) -> Result<Manifest, CheckpointError> {
    let manifest = read_manifest(dir)?;
    for (name, entry) in &manifest.files {
        if name.split('/').any(|c| c.is_empty() || c == "..") {
            return Err(CheckpointError::InvalidName {
                dir: dir.to_path_buf(),
                file: name.clone(),
            });
        }
        let bytes = std::fs::read(dir.join(name)).map_err(|e| CheckpointError::Missing {
            dir: dir.to_path_buf(),
            file: name.clone(),
            why: e.to_string(),
        })?;
        check_entry(dir, name, &bytes, entry)?;
    }
    Ok(manifest)
}

/// Renames the complete directory `tmp` to `target`. An existing `target` is moved aside to
/// `aside` first (so that the rename cannot fail on a non-empty directory) and removed after,
/// so `target` always names either the old directory or the new one.
pub fn rename_into_place(tmp: &Path, target: &Path, aside: &Path) -> Result<(), CheckpointError> {
    if target.exists() {
        io(std::fs::rename(target, aside), "moving aside", target)?;
        io(std::fs::rename(tmp, target), "renaming into", target)?;
        let _ = std::fs::remove_dir_all(aside);
    } else {
        io(std::fs::rename(tmp, target), "renaming into", target)?;
    }
    if let Some(parent) = target.parent() {
        sync_dir(parent);
    }
    Ok(())
}

/// The manifest of `dir`.
fn read_manifest(dir: &Path) -> Result<Manifest, CheckpointError> {
    let bad = |why: String| CheckpointError::Manifest {
        dir: dir.to_path_buf(),
        why,
    };
    let text = std::fs::read(dir.join(MANIFEST)).map_err(|e| bad(e.to_string()))?;
    serde_json::from_slice(&text).map_err(|e| bad(e.to_string()))
}

/// One file's bytes against its manifest entry.
fn check_entry(
    dir: &Path,
    name: &str,
    bytes: &[u8],
    entry: &FileEntry,
) -> Result<(), CheckpointError> {
    if bytes.len() as u64 != entry.len {
        return Err(CheckpointError::Corrupt {
            dir: dir.to_path_buf(),
            file: name.to_string(),
            why: format!("{} bytes, manifest says {}", bytes.len(), entry.len),
        });
    }
    let crc = crc32fast::hash(bytes);
    if crc != entry.crc32 {
        return Err(CheckpointError::Corrupt {
            dir: dir.to_path_buf(),
            file: name.to_string(),
            why: format!("crc32 {crc:08x}, manifest says {:08x}", entry.crc32),
        });
    }
    Ok(())
}

/// The checkpoints of one run directory.
#[derive(Clone, Debug)]
pub struct Store {
    root: PathBuf,
}

impl Store {
    /// `root` is the run's `checkpoints/` directory (created on the first write).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The store's directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn dir(&self, step: u64) -> PathBuf {
        self.root.join(step.to_string())
    }

    /// Writes checkpoint `step` atomically. An existing checkpoint of the same step is
    /// replaced only once the new one is complete on disk.
    pub fn write(&self, step: u64, files: &[(&str, &[u8])]) -> Result<PathBuf, CheckpointError> {
        io(std::fs::create_dir_all(&self.root), "creating", &self.root)?;
        let tmp = self
            .root
            .join(format!(".tmp-{step}-{}", std::process::id()));
        let result = self.write_into(&tmp, step, files);
        if let Err(e) = result {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
        let target = self.dir(step);
        let old = self
            .root
            .join(format!(".old-{step}-{}", std::process::id()));
        rename_into_place(&tmp, &target, &old)?;
        Ok(target)
    }

    fn write_into(
        &self,
        tmp: &Path,
        step: u64,
        files: &[(&str, &[u8])],
    ) -> Result<(), CheckpointError> {
        let _ = std::fs::remove_dir_all(tmp);
        io(std::fs::create_dir_all(tmp), "creating", tmp)?;
        let mut manifest = Manifest {
            step,
            files: BTreeMap::new(),
        };
        for (name, bytes) in files {
            if name.is_empty()
                || *name == MANIFEST
                || name.contains(['/', '\\'])
                || name.starts_with('.')
            {
                return Err(CheckpointError::InvalidName {
                    dir: self.dir(step),
                    file: name.to_string(),
                });
            }
            write_synced(&tmp.join(name), bytes)?;
            manifest.files.insert(
                name.to_string(),
                FileEntry {
                    len: bytes.len() as u64,
                    crc32: crc32fast::hash(bytes),
                },
            );
        }
        let text = serde_json::to_vec_pretty(&manifest).expect("a manifest serialises");
        write_synced(&tmp.join(MANIFEST), &text)?;
        sync_dir(tmp);
        Ok(())
    }

    /// Steps of the complete-looking checkpoints (directories named by a number), ascending.
    pub fn steps(&self) -> Vec<u64> {
        let mut steps: Vec<u64> = std::fs::read_dir(&self.root)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.path().is_dir())
            .filter_map(|e| e.file_name().to_str()?.parse().ok())
            .collect();
        steps.sort_unstable();
        steps
    }

    /// Reads and verifies checkpoint `step`.
    pub fn load(&self, step: u64) -> Result<Loaded, CheckpointError> {
        let dir = self.dir(step);
        let manifest = read_manifest(&dir)?;
        if manifest.step != step {
            return Err(CheckpointError::Manifest {
                dir,
                why: format!("manifest says step {}", manifest.step),
            });
        }
        let mut files = BTreeMap::new();
        for (name, entry) in &manifest.files {
            let bytes = std::fs::read(dir.join(name)).map_err(|e| CheckpointError::Missing {
                dir: dir.clone(),
                file: name.clone(),
                why: e.to_string(),
            })?;
            check_entry(&dir, name, &bytes, entry)?;
            files.insert(name.clone(), bytes);
        }
        Ok(Loaded { step, dir, files })
    }

    /// The newest checkpoint that verifies, plus the errors of newer ones that did not.
    pub fn load_newest_valid(&self) -> (Option<Loaded>, Vec<CheckpointError>) {
        let mut skipped = Vec::new();
        for step in self.steps().into_iter().rev() {
            match self.load(step) {
                Ok(l) => return (Some(l), skipped),
                Err(e) => skipped.push(e),
            }
        }
        (None, skipped)
    }

    /// [`load_newest_valid`](Self::load_newest_valid) for resuming a run: once a checkpoint
    /// verifies, the newer ones that did not are moved aside ([`quarantine`](Self::quarantine)),
    /// so that retention, which keeps the newest steps, can never delete a good checkpoint in
    /// their favour. With none valid nothing is moved. Returns the checkpoint and the errors of
    /// the skipped ones.
    pub fn load_for_resume(
        &self,
    ) -> Result<(Option<Loaded>, Vec<CheckpointError>), CheckpointError> {
        let (loaded, skipped) = self.load_newest_valid();
        if loaded.is_some() {
            for e in &skipped {
                if let Some(step) = e.dir().file_name().and_then(|n| n.to_str()?.parse().ok()) {
                    self.quarantine(step)?;
                }
            }
        }
        Ok((loaded, skipped))
    }

    /// Cleans up after a crash in [`write`](Self::write): a `.old-<step>-*` directory whose
    /// `<step>` is missing (the crash came between its two renames) is renamed back; other
    /// `.tmp-*` and `.old-*` directories are deleted. Returns what was done, for the log.
    pub fn recover(&self) -> Result<Vec<String>, CheckpointError> {
        let mut notes = Vec::new();
        let Ok(entries) = std::fs::read_dir(&self.root) else {
            return Ok(notes); // nothing written yet
        };
        let mut names: Vec<String> = entries
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        for name in names {
            let path = self.root.join(&name);
            let old_step = name
                .strip_prefix(".old-")
                .and_then(|r| r.split('-').next())
                .and_then(|s| s.parse::<u64>().ok());
            if let Some(step) = old_step
                && !self.dir(step).exists()
            {
                io(std::fs::rename(&path, self.dir(step)), "restoring", &path)?;
                notes.push(format!("restored {} from {name}", self.dir(step).display()));
            } else if name.starts_with(".tmp-") || name.starts_with(".old-") {
                io(std::fs::remove_dir_all(&path), "removing", &path)?;
                notes.push(format!("removed the leftover {}", path.display()));
            }
        }
        Ok(notes)
    }

    /// Moves checkpoint `step` aside to `.corrupt-<step>` (kept for inspection, no longer a
    /// checkpoint, so retention and resume ignore it). Returns the new path.
    pub fn quarantine(&self, step: u64) -> Result<PathBuf, CheckpointError> {
        let to = self.root.join(format!(".corrupt-{step}"));
        let _ = std::fs::remove_dir_all(&to);
        io(
            std::fs::rename(self.dir(step), &to),
            "moving aside",
            &self.dir(step),
        )?;
        Ok(to)
    }

    /// Deletes the checkpoints that [`retention`] says to drop; returns their steps. The
    /// newest is always kept, even for `keep_last = 0`.
    pub fn prune(&self, keep_last: usize) -> Result<Vec<u64>, CheckpointError> {
        let drop = retention(&self.steps(), keep_last);
        for s in &drop {
            io(
                std::fs::remove_dir_all(self.dir(*s)),
                "removing",
                &self.dir(*s),
            )?;
        }
        Ok(drop)
    }
}

/// Which checkpoints to delete so that the newest `keep_last` remain (at least one is always
/// kept). `steps` may be in any order; the result is ascending.
pub fn retention(steps: &[u64], keep_last: usize) -> Vec<u64> {
    let mut sorted = steps.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let keep = keep_last.max(1);
    let n = sorted.len().saturating_sub(keep);
    sorted.truncate(n);
    sorted
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let mut f = io(std::fs::File::create(path), "creating", path)?;
    io(f.write_all(bytes), "writing", path)?;
    io(f.sync_all(), "syncing", path)
}

fn sync_dir(dir: &Path) {
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("wingman-ckpt-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn round_trip_and_newest_valid() {
        let store = Store::new(scratch("rt"));
        store
            .write(100, &[("model.bin", b"aaaa"), ("replay.bin", b"bb")])
            .unwrap();
        store
            .write(200, &[("model.bin", b"cccc"), ("replay.bin", b"dd")])
            .unwrap();
        assert_eq!(store.steps(), vec![100, 200]);
        let (l, skipped) = store.load_newest_valid();
        let l = l.unwrap();
        assert_eq!(
            (l.step, l.files["model.bin"].as_slice()),
            (200, b"cccc".as_slice())
        );
        assert!(skipped.is_empty());
    }

    #[test]
    fn corrupt_and_truncated_checkpoints_are_skipped_with_a_reason() {
        let store = Store::new(scratch("corrupt"));
        store.write(1, &[("model.bin", b"good")]).unwrap();
        store.write(2, &[("model.bin", b"good2")]).unwrap();
        store.write(3, &[("model.bin", b"good3")]).unwrap();
        // 3: flipped bytes; 2: truncated.
        std::fs::write(store.dir(3).join("model.bin"), b"bad3!").unwrap();
        std::fs::write(store.dir(2).join("model.bin"), b"go").unwrap();
        let (l, skipped) = store.load_newest_valid();
        assert_eq!(l.unwrap().step, 1);
        assert_eq!(skipped.len(), 2);
        let msgs: Vec<String> = skipped.iter().map(|e| e.to_string()).collect();
        assert!(
            msgs[0].contains("crc32") && msgs[0].contains("model.bin"),
            "{}",
            msgs[0]
        );
        assert!(msgs[1].contains("bytes"), "{}", msgs[1]);
        // A missing manifest (e.g. a directory made by hand) is skipped too.
        std::fs::create_dir_all(store.dir(9)).unwrap();
        let (l, skipped) = store.load_newest_valid();
        assert_eq!(l.unwrap().step, 1);
        assert!(skipped[0].to_string().contains("manifest"));
        // Resuming moves the bad newer ones aside, so that retention keeps the good one.
        let (l, skipped) = store.load_for_resume().unwrap();
        assert_eq!((l.unwrap().step, skipped.len()), (1, 3));
        assert_eq!(store.steps(), vec![1]);
        store.write(4, &[("model.bin", b"good4")]).unwrap();
        assert_eq!(store.prune(1).unwrap(), vec![1]);
        assert_eq!(store.load(4).unwrap().files["model.bin"], b"good4");
    }

    #[test]
    fn a_failed_write_keeps_the_earlier_checkpoint() {
        let store = Store::new(scratch("fail"));
        store.write(5, &[("model.bin", b"v1")]).unwrap();
        // An invalid name fails half-way through, after a first file was written.
        assert!(
            store
                .write(5, &[("model.bin", b"v2"), ("../escape", b"x")])
                .is_err()
        );
        let l = store.load(5).unwrap();
        assert_eq!(l.files["model.bin"], b"v1");
        // No temp directories are left behind.
        let names: Vec<String> = std::fs::read_dir(&store.root)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["5".to_string()]);
        // Replacing a step with a complete new checkpoint works.
        store.write(5, &[("model.bin", b"v3")]).unwrap();
        assert_eq!(store.load(5).unwrap().files["model.bin"], b"v3");
    }

    #[test]
    fn recover_cleans_up_after_a_crash_mid_write() {
        let store = Store::new(scratch("recover"));
        store.write(3, &[("m", b"three")]).unwrap();
        store.write(4, &[("m", b"four")]).unwrap();
        // A crash while writing step 5, and one between the renames that replace step 4.
        std::fs::create_dir_all(store.root.join(".tmp-5-123")).unwrap();
        std::fs::rename(store.dir(4), store.root.join(".old-4-123")).unwrap();
        std::fs::create_dir_all(store.root.join(".old-3-99")).unwrap();
        let notes = store.recover().unwrap();
        assert_eq!(notes.len(), 3, "{notes:?}");
        assert_eq!(store.steps(), vec![3, 4]);
        assert_eq!(store.load(4).unwrap().files["m"], b"four");
        assert_eq!(store.load(3).unwrap().files["m"], b"three");
        let hidden = std::fs::read_dir(&store.root)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .count();
        assert_eq!(hidden, 0);
        // A quarantined checkpoint is kept on disk but is no longer one.
        let to = store.quarantine(4).unwrap();
        assert!(to.join("m").exists());
        assert_eq!(store.steps(), vec![3]);
        assert!(store.recover().unwrap().is_empty());
    }

    #[test]
    fn retention_by_hand() {
        assert_eq!(retention(&[30, 10, 20, 40], 2), vec![10, 20]);
        assert_eq!(retention(&[10], 3), Vec::<u64>::new());
        assert_eq!(retention(&[10, 20], 0), vec![10], "always keeps one");
        let store = Store::new(scratch("prune"));
        for s in [1, 2, 3, 4] {
            store.write(s, &[("m", b"x")]).unwrap();
        }
        assert_eq!(store.prune(2).unwrap(), vec![1, 2]);
        assert_eq!(store.steps(), vec![3, 4]);
        // Retention of none still keeps the newest checkpoint.
        assert_eq!(store.prune(0).unwrap(), vec![3]);
        assert_eq!(store.steps(), vec![4]);
        assert_eq!(store.prune(0).unwrap(), Vec::<u64>::new());
        assert_eq!(store.load(4).unwrap().files["m"], b"x");
    }

    proptest! {
        #[test]
        fn retention_keeps_the_newest(steps in proptest::collection::vec(0u64..1000, 0..30), keep in 0usize..10) {
            let drop = retention(&steps, keep);
            let mut uniq = steps.clone();
            uniq.sort_unstable();
            uniq.dedup();
            let kept: Vec<u64> = uniq.iter().copied().filter(|s| !drop.contains(s)).collect();
            prop_assert_eq!(kept.len(), uniq.len().min(keep.max(1)));
            prop_assert!(drop.iter().all(|d| kept.iter().all(|k| d < k)));
        }
    }
}
