//! Run configuration: a TOML file, `--set key=value` overrides, typed deserialisation that
//! rejects unknown fields and names the offending field and file, then validation.
//!
//! Relative paths work from any working directory: a path written in a config file is relative
//! to that file's directory, a path given with `--set` (or on the command line) to the working
//! directory, and a built-in default that names a file of the checkout (the committed encoder)
//! to the workspace the binary was built from ([`installed`]). A loaded config holds absolute
//! paths, so the copy a run directory keeps resolves the same wherever it is read.

use crate::error::bad_input;
use anyhow::Context;
use serde::de::DeserializeOwned;
use std::path::{Component, Path, PathBuf};

/// `relative` in the workspace the binary was built from (its `Cargo.toml`'s directory): where
/// a built-in default finds the files that the checkout holds.
pub fn installed(relative: &str) -> PathBuf {
    let trainer = Path::new(env!("CARGO_MANIFEST_DIR"));
    trainer.parent().unwrap_or(trainer).join(relative)
}

/// `path` made absolute against `dir` (when relative), without `.` and with `..` folded.
pub fn anchored(dir: &Path, path: &Path) -> PathBuf {
    let joined = std::path::absolute(dir.join(path)).unwrap_or_else(|_| dir.join(path));
    let mut out = PathBuf::new();
    for c in joined.components() {
        match c {
            Component::CurDir => {}
            // `..` of the root is the root.
            Component::ParentDir => {
                if !out.pop() && !out.has_root() {
                    out.push("..");
                }
            }
            c => out.push(c),
        }
    }
    out
}

/// Makes the string at the dotted `field` of `table`, if any, a path anchored at `dir`.
fn anchor_field(table: &mut toml::Table, field: &str, dir: &Path) {
    let mut parts: Vec<&str> = field.split('.').collect();
    let Some(last) = parts.pop() else { return };
    let mut cur = table;
    for p in parts {
        match cur.get_mut(p).and_then(toml::Value::as_table_mut) {
            Some(t) => cur = t,
            None => return,
        }
    }
    if let Some(toml::Value::String(s)) = cur.get_mut(last) {
        *s = anchored(dir, Path::new(s.as_str())).display().to_string();
    }
}

/// An override written in a file (`KEY=VALUE`, as `--set` takes it) whose key is one of
/// `paths`, with its relative path anchored at `dir`, the file's directory; others unchanged.
pub fn anchor_override(assignment: &str, paths: &[&str], dir: &Path) -> String {
    match assignment.split_once('=') {
        Some((key, raw)) if paths.contains(&key.trim()) => {
            let mut table = toml::Table::new();
            if apply_override(&mut table, assignment).is_err() {
                return assignment.to_string();
            }
            anchor_field(&mut table, key.trim(), dir);
            let value = table_value(&table, key.trim()).map_or(raw.to_string(), |v| v.to_string());
            format!("{}={value}", key.trim())
        }
        _ => assignment.to_string(),
    }
}

/// The value at the dotted `field` of `table`.
fn table_value<'a>(table: &'a toml::Table, field: &str) -> Option<&'a toml::Value> {
    let (parents, last) = field.rsplit_once('.').map_or(("", field), |(p, l)| (p, l));
    let mut cur = table;
    for p in parents.split('.').filter(|p| !p.is_empty()) {
        cur = cur.get(p)?.as_table()?;
    }
    cur.get(last)
}

/// The directory that a config file's relative paths are relative to.
fn file_dir(file: &Path) -> PathBuf {
    anchored(Path::new("."), file.parent().unwrap_or(Path::new(".")))
}

/// Loads a config: defaults, then the file (if any), then each `--set` override in order; the
/// string fields named in `paths` (dotted) are paths, anchored as the module says. Errors are
/// [`crate::error::BadInput`] and name the file and the field.
pub fn load<T: DeserializeOwned>(
    file: Option<&Path>,
    overrides: &[String],
    paths: &[&str],
) -> anyhow::Result<T> {
    let origin = file
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| "<defaults>".into());
    let mut table: toml::Table = match file {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| bad_input(format!("config file {}: {e}", path.display())))?;
            toml::from_str(&text)
                .map_err(|e| bad_input(format!("config file {}: {e}", path.display())))?
        }
        None => toml::Table::new(),
    };
    if let Some(path) = file {
        for field in paths {
            anchor_field(&mut table, field, &file_dir(path));
        }
    }
    for o in overrides {
        apply_override(&mut table, o).map_err(|e| bad_input(format!("--set {o}: {e}")))?;
        let key = o.split_once('=').map_or(o.as_str(), |(k, _)| k).trim();
        if paths.contains(&key) {
            anchor_field(&mut table, key, Path::new("."));
        }
    }
    let value = toml::Value::Table(table);
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        // The field's value came from an override when one set it (or a table around it).
        let set_by = overrides.iter().rev().find(|o| {
            let key = o.split_once('=').map_or(o.as_str(), |(k, _)| k).trim();
            key == path
                || path.starts_with(&format!("{key}."))
                || key.starts_with(&format!("{path}."))
        });
        let origin = match set_by {
            Some(o) => format!("--set {o} (on config {origin})"),
            None => format!("config {origin}"),
        };
        // toml's messages end with the table they were in; the field path already says it.
        let why = e.into_inner().to_string();
        let why = why.trim_end();
        let why = why.rsplit_once("\nin `").map_or(why, |(w, _)| w).trim_end();
        bad_input(format!("{origin}: field `{path}`: {why}"))
    })
}

/// The first offending field of a config (dotted path) and why.
pub type Invalid = (String, String);

/// [`load`], then `validate`; an invalid value is [`crate::error::BadInput`] naming the file
/// (or `<defaults>`) and the field.
pub fn load_valid<T: DeserializeOwned>(
    file: Option<&Path>,
    overrides: &[String],
    paths: &[&str],
    validate: impl FnOnce(&T) -> Result<(), Invalid>,
) -> anyhow::Result<T> {
    let cfg: T = load(file, overrides, paths)?;
    validate(&cfg).map_err(|(field, why)| {
        let origin = file.map_or("<defaults>".to_string(), |p| p.display().to_string());
        bad_input(format!("config {origin}: field `{field}`: {why}"))
    })?;
    Ok(cfg)
}

/// Refuses any `--set` override whose key is not in `allowed` (an entry ending in `.` allows
/// the whole section); `why` says what the command lets one change.
pub fn only_keys(overrides: &[String], allowed: &[&str], why: &str) -> anyhow::Result<()> {
    for o in overrides {
        let key = o.split_once('=').map_or(o.as_str(), |(k, _)| k).trim();
        if !key_allowed(key, allowed) {
            return Err(bad_input(format!("--set {o}: {why}")));
        }
    }
    Ok(())
}

/// Whether dotted `key` is one of `allowed`: equal to an entry, or under one that ends in `.`.
pub fn key_allowed(key: &str, allowed: &[&str]) -> bool {
    allowed.iter().any(|a| {
        if a.ends_with('.') {
            key.starts_with(a)
        } else {
            key == *a
        }
    })
}

/// Sets `a.b.c = value` in a TOML table; `value` is read as a TOML value (number, bool,
/// array, quoted string) or, failing that, as a bare string.
pub fn apply_override(table: &mut toml::Table, assignment: &str) -> anyhow::Result<()> {
    let (key, raw) = assignment.split_once('=').context("expected KEY=VALUE")?;
    let key = key.trim();
    anyhow::ensure!(
        !key.is_empty() && key.split('.').all(|k| !k.is_empty()),
        "empty key segment"
    );
    let value = match toml::from_str::<toml::Table>(&format!("v = {}", raw.trim())) {
        Ok(mut t) => t.remove("v").expect("parsed key"),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().expect("non-empty key");
    let mut cur = table;
    for p in parts {
        let entry = cur
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = entry
            .as_table_mut()
            .with_context(|| format!("`{p}` is not a table"))?;
    }
    cur.insert(last.to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::exit_code;
    use serde::Deserialize;

    #[derive(Debug, Default, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Cfg {
        size: u32,
        inner: Inner,
    }

    #[derive(Debug, Default, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Inner {
        rate: f64,
        name: String,
    }

    fn positive(c: &Cfg) -> Result<(), Invalid> {
        match c.size {
            0 => Err(("size".into(), "must be at least 1".into())),
            _ => Ok(()),
        }
    }

    fn tempdir() -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!(
            "wingman-cfg-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn check_err(text: &str, needle: &[&str]) {
        let p = tempdir().join("bad.toml");
        std::fs::write(&p, text).unwrap();
        let err = load_valid(Some(&p), &[], &[], positive).unwrap_err();
        let msg = format!("{err:#}");
        assert_eq!(exit_code(&err), 2, "{msg}");
        for n in needle {
            assert!(msg.contains(n), "`{msg}` should mention `{n}`");
        }
        assert!(msg.contains("bad.toml"), "{msg}");
    }

    #[test]
    fn defaults_then_file_then_overrides() {
        let cfg: Cfg = load(
            None,
            &[
                "size=8".into(),
                "inner.rate=20.5".into(),
                "inner.name=a b".into(),
            ],
            &[],
        )
        .unwrap();
        assert_eq!((cfg.size, cfg.inner.rate), (8, 20.5));
        assert_eq!(cfg.inner.name, "a b");
        let p = tempdir().join("ok.toml");
        std::fs::write(&p, "size = 3\n[inner]\nrate = 1.5\n").unwrap();
        let cfg: Cfg = load(Some(&p), &["size=4".into()], &[]).unwrap();
        assert_eq!((cfg.size, cfg.inner.rate), (4, 1.5));
    }

    #[test]
    fn malformed_configs_name_the_field() {
        check_err("sise = 3\n", &["sise"]);
        check_err("[inner]\nrate = \"fast\"\n", &["inner.rate"]);
        check_err("size = 0\n", &["size", "at least 1"]);
        check_err("[inner\n", &["bad.toml"]);
    }

    #[test]
    fn an_overridden_field_is_blamed_on_its_override() {
        let p = tempdir().join("ok.toml");
        std::fs::write(&p, "size = 3\n").unwrap();
        let err = load::<Cfg>(Some(&p), &["inner.rat=1".into()], &[]).unwrap_err();
        let msg = format!("{err:#}");
        assert_eq!(exit_code(&err), 2);
        assert!(
            msg.starts_with("--set inner.rat=1 (on config "),
            "names the override: {msg}"
        );
        assert!(
            msg.contains("field `inner.rat`: unknown field `rat`"),
            "{msg}"
        );
        assert!(!msg.contains('\n'), "one line: {msg:?}");
    }

    /// Paths in a file are relative to the file, paths in overrides to the working directory;
    /// a loaded config holds them absolute, however the file was named.
    #[test]
    fn paths_are_anchored_where_they_were_written() {
        let dir = tempdir().join("sub");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("paths.toml");
        std::fs::write(&p, "[inner]\nname = \"../data/x\"\n").unwrap();
        let name = |file: &Path, o: &[String]| {
            load::<Cfg>(Some(file), o, &["inner.name"])
                .unwrap()
                .inner
                .name
        };
        let want = dir.parent().unwrap().join("data/x").display().to_string();
        assert_eq!(name(&p, &[]), want);
        // The same file through a relative name from another working directory: the same path.
        let rel = std::iter::repeat_n(Path::new(".."), 12)
            .collect::<PathBuf>()
            .join(p.strip_prefix("/").unwrap());
        assert_eq!(name(&rel, &[]), want);
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(
            name(&p, &["inner.name=y/z".into()]),
            cwd.join("y/z").display().to_string()
        );
        assert_eq!(name(&p, &["inner.name=/abs".into()]), "/abs");
        // Fields not named as paths are left alone.
        let cfg: Cfg = load(Some(&p), &[], &[]).unwrap();
        assert_eq!(cfg.inner.name, "../data/x");
        assert_eq!(
            anchored(Path::new("/a/b"), Path::new("../c/./d")),
            Path::new("/a/c/d")
        );
        assert!(installed("assets/perception/encoder/encoder.json").is_file());
        let o = anchor_override("inner.name=x", &["inner.name"], Path::new("/f"));
        assert_eq!(o, "inner.name=\"/f/x\"");
        assert_eq!(
            anchor_override("size=3", &["inner.name"], Path::new("/f")),
            "size=3"
        );
    }

    #[test]
    fn missing_file_is_bad_input() {
        let err = load::<Cfg>(Some(Path::new("/nonexistent/wingman.toml")), &[], &[]).unwrap_err();
        assert_eq!(exit_code(&err), 2);
        assert!(format!("{err:#}").contains("/nonexistent/wingman.toml"));
    }

    #[test]
    fn only_the_allowed_keys() {
        let allowed = ["env.", "run.seed"];
        only_keys(
            &["env.num_envs=3".into(), "run.seed=1".into()],
            &allowed,
            "",
        )
        .unwrap();
        let err = only_keys(&["run.epochs=1".into()], &allowed, "not that").unwrap_err();
        assert_eq!(exit_code(&err), 2);
    }
}
