//! Run configuration: a TOML file, `--set key=value` overrides, typed deserialisation that
//! rejects unknown fields and names the offending field and file, then validation.

use crate::error::bad_input;
use anyhow::Context;
use serde::de::DeserializeOwned;
use std::path::Path;

/// Loads a config: defaults, then the file (if any), then each `--set` override in order.
/// Errors are [`crate::error::BadInput`] and name the file and the field.
pub fn load<T: DeserializeOwned>(file: Option<&Path>, overrides: &[String]) -> anyhow::Result<T> {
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
    for o in overrides {
        apply_override(&mut table, o).map_err(|e| bad_input(format!("--set {o}: {e}")))?;
    }
    let value = toml::Value::Table(table);
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        bad_input(format!(
            "config {origin}: field `{path}`: {}",
            e.into_inner()
        ))
    })
}

/// The first offending field of a config (dotted path) and why.
pub type Invalid = (String, String);

/// [`load`], then `validate`; an invalid value is [`crate::error::BadInput`] naming the file
/// (or `<defaults>`) and the field.
pub fn load_valid<T: DeserializeOwned>(
    file: Option<&Path>,
    overrides: &[String],
    validate: impl FnOnce(&T) -> Result<(), Invalid>,
) -> anyhow::Result<T> {
    let cfg: T = load(file, overrides)?;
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
        let ok = allowed.iter().any(|a| {
            if a.ends_with('.') {
                key.starts_with(a)
            } else {
                key == *a
            }
        });
        if !ok {
            return Err(bad_input(format!("--set {o}: {why}")));
        }
    }
    Ok(())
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
        let err = load_valid(Some(&p), &[], positive).unwrap_err();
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
        )
        .unwrap();
        assert_eq!((cfg.size, cfg.inner.rate), (8, 20.5));
        assert_eq!(cfg.inner.name, "a b");
        let p = tempdir().join("ok.toml");
        std::fs::write(&p, "size = 3\n[inner]\nrate = 1.5\n").unwrap();
        let cfg: Cfg = load(Some(&p), &["size=4".into()]).unwrap();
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
    fn missing_file_is_bad_input() {
        let err = load::<Cfg>(Some(Path::new("/nonexistent/wingman.toml")), &[]).unwrap_err();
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
