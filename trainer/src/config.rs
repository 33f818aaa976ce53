//! Run configuration: loading TOML with `--set` overrides.
