//! Run configuration: a TOML file, `--set key=value` overrides, typed deserialisation that
//! rejects unknown fields and names the offending field and file, then validation.

use crate::error::bad_input;
use anyhow::Context;
use envsim::EnvConfig;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The configuration of commands that only need the environment (`baseline`, `bench env`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvOnlyConfig {
    /// The environment (`[env]`, with `[env.pilot]`, `[env.costs]`, ... sub-tables).
    pub env: EnvConfig,
}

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

/// The `[env]` section's check, with its dotted path.
pub fn validate_env(env: &EnvConfig) -> Result<(), Invalid> {
    env.validate()
        .map_err(|e| (format!("env.{}", e.field), e.reason.to_string()))
}

pub use crate::perception::config::validate_env_and_renderer;

/// Loads the environment of a config file: an [`EnvOnlyConfig`], or the `[env]` of a
/// training config (a file with other sections is loaded and validated whole as a
/// [`crate::train::config::TrainConfig`], so `trainer baseline --config configs/smoke.toml`
/// flies the smoke run's env, and a typo anywhere in it is still an error).
pub fn load_env(file: Option<&Path>, overrides: &[String]) -> anyhow::Result<EnvConfig> {
    let training = match file {
        Some(path) => std::fs::read_to_string(path)
            .ok()
            .and_then(|text| text.parse::<toml::Table>().ok())
            .is_some_and(|t| t.keys().any(|k| k != "env")),
        None => false,
    };
    if training {
        let cfg: crate::train::config::TrainConfig =
            load_valid(file, overrides, crate::train::config::TrainConfig::validate)?;
        return Ok(cfg.env);
    }
    let cfg: EnvOnlyConfig = load_valid(file, overrides, |c: &EnvOnlyConfig| validate_env(&c.env))?;
    Ok(cfg.env)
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

    fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn check_err(text: &str, needle: &[&str]) {
        let dir = tempdir();
        let p = write(&dir, "bad.toml", text);
        let err = load_env(Some(&p), &[]).unwrap_err();
        let msg = format!("{err:#}");
        assert_eq!(exit_code(&err), 2, "{msg}");
        for n in needle {
            assert!(msg.contains(n), "`{msg}` should mention `{n}`");
        }
        assert!(msg.contains("bad.toml"), "{msg}");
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

    #[test]
    fn defaults_and_overrides() {
        let cfg = load_env(
            None,
            &["env.num_envs=8".into(), "env.pilot.k_beta=20.5".into()],
        )
        .unwrap();
        assert_eq!(cfg.num_envs, 8);
        assert_eq!(cfg.pilot.k_beta, 20.5);
        assert_eq!(cfg.max_steps, EnvConfig::default().max_steps);
        let cfg = load_env(None, &["env.pilot.validation_feedback=ignores".into()]).unwrap();
        assert_eq!(
            cfg.pilot.validation_feedback,
            envsim::pilot::ValidationFeedback::Ignores
        );
    }

    #[test]
    fn malformed_configs_name_the_field() {
        check_err("[env]\nnum_envz = 3\n", &["num_envz", "env"]);
        check_err("[env.pilot]\nk_beta = \"fast\"\n", &["env.pilot.k_beta"]);
        check_err("[env]\nnum_envs = 0\n", &["env.num_envs", "1..=4096"]);
        check_err(
            "[env.scene]\nwidth_range_m = [0.9, 0.4]\n",
            &["env.scene.width_range_m"],
        );
        check_err("[env\n", &["bad.toml"]);
    }

    #[test]
    fn missing_file_is_bad_input() {
        let err = load_env(Some(Path::new("/nonexistent/wingman.toml")), &[]).unwrap_err();
        assert_eq!(exit_code(&err), 2);
        assert!(format!("{err:#}").contains("/nonexistent/wingman.toml"));
    }
}
