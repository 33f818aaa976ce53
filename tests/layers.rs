//! The trainer crate's layering rule (ARCHITECTURE.md, "Layers"), checked on its sources.
//!
//! From the bottom up:
//! 1. foundation: `fsio`, `stats`, `checkpoint`, `modbytes`: no other module of the crate;
//! 2. learning libraries: `rl`, `perception`: the foundation only, typed errors (no `anyhow`);
//! 3. application: the training server `train`, `protocol`, `evaluation`, `config`, `records`,
//!    `mcaplog`, `metrics`, `curves`, `plot`, `error`, `output`, `progress`, `logging`, `sweep`:
//!    anything below, no command;
//! 4. commands (`commands::*`): anything below; no command imports another command;
//! 5. the CLI layer (`cli`, `main`): everything, and the only place that knows clap.

use std::path::{Path, PathBuf};

const FOUNDATION: &[&str] = &["fsio", "stats", "checkpoint", "modbytes"];
const LEARNING: &[&str] = &["rl", "perception"];
const APPLICATION: &[&str] = &[
    "train",
    "protocol",
    "config",
    "records",
    "mcaplog",
    "metrics",
    "curves",
    "sweep",
    "error",
    "output",
    "progress",
    "logging",
    "plot",
    "evaluation",
    "runtime",
    "assistant",
];

/// Every `.rs` file under `dir`.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("readable source dir") {
        let path = entry.expect("dir entry").path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// Source text without its comments (doc comments may name anything).
fn code(text: &str) -> String {
    text.lines()
        .map(|l| match l.find("//") {
            Some(i) if !l[..i].contains('"') => &l[..i],
            _ => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The top-level modules of the crate that `code` names through `crate::`.
fn crate_refs(code: &str) -> Vec<String> {
    let mut refs: Vec<String> = code
        .match_indices("crate::")
        .map(|(i, _)| {
            code[i + 7..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect()
        })
        .collect();
    refs.sort();
    refs.dedup();
    refs
}

/// Whether `code` uses the crate `name` (as a path root).
fn uses_crate(code: &str, name: &str) -> bool {
    code.match_indices(name).any(|(i, _)| {
        let before = code[..i].chars().next_back();
        let after = &code[i + name.len()..];
        !before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':')
            && (after.starts_with("::") || after.starts_with(';') || after.starts_with(" as "))
    })
}

/// The violations of the rule in the crate's sources.
fn violations(src: &Path) -> Vec<String> {
    let mut files = Vec::new();
    sources(src, &mut files);
    files.sort();
    let mut bad = Vec::new();
    for file in files {
        let rel = file.strip_prefix(src).expect("under src");
        let parts: Vec<String> = rel
            .iter()
            .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string())
            .collect();
        let top = parts[0].as_str();
        let code = code(&std::fs::read_to_string(&file).expect("readable source"));
        let refs = crate_refs(&code);
        let name = rel.display();
        if matches!(top, "cli" | "main" | "lib") {
            continue;
        }
        if uses_crate(&code, "clap") {
            bad.push(format!("{name}: uses clap (only the CLI layer may)"));
        }
        let allowed: Vec<&str> = if FOUNDATION.contains(&top) {
            FOUNDATION.to_vec()
        } else if LEARNING.contains(&top) {
            if uses_crate(&code, "anyhow") {
                bad.push(format!(
                    "{name}: a learning library returns typed errors, not anyhow"
                ));
            }
            [FOUNDATION, LEARNING].concat()
        } else if APPLICATION.contains(&top) {
            [FOUNDATION, LEARNING, APPLICATION].concat()
        } else if top == "commands" {
            for r in &refs {
                if r == "commands" {
                    bad.push(format!("{name}: imports a command through crate::commands"));
                }
            }
            [FOUNDATION, LEARNING, APPLICATION].concat()
        } else {
            bad.push(format!(
                "{name}: module `{top}` has no layer in tests/layers.rs"
            ));
            continue;
        };
        for r in refs {
            if r != top && !allowed.contains(&r.as_str()) {
                bad.push(format!("{name}: uses crate::{r}, which is above its layer"));
            }
        }
    }
    bad
}

#[test]
fn every_module_keeps_to_its_layer() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let bad = violations(&src);
    assert!(bad.is_empty(), "layering rule broken:\n{}", bad.join("\n"));
}

#[test]
fn the_check_finds_what_it_must() {
    assert_eq!(
        crate_refs("use crate::rl::x; crate::cli::run()"),
        ["cli", "rl"]
    );
    assert!(uses_crate("use clap::Args;", "clap"));
    assert!(uses_crate("fn f() -> anyhow::Result<()>", "anyhow"));
    assert!(!uses_crate("use crate::anyhow_like::x;", "anyhow"));
    assert!(!uses_crate("my_clap::x", "clap"));
    assert_eq!(
        code("use a; // crate::cli\n/// crate::x\nb"),
        "use a; \n\nb"
    );
    assert_eq!(code("let s = \"//\"; x"), "let s = \"//\"; x");
}
