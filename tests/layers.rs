//! The trainer crate's layering rule (ARCHITECTURE.md, "Layers"), checked on its sources.
//!
//! Every top-level module of the crate has a tier ([`TIERS`], from the bottom up). A module may
//! use the modules of lower tiers only: neither a module of its own tier nor one above it, so no
//! two modules can use each other. Inside a module, its files must not form a cycle either
//! (test code aside). Paths are read as the compiler resolves them: `crate::`, `super::`
//! (inline modules included) and `self::`, with `use` groups expanded. A broken rule names
//! both files and the path that joins them.
//!
//! Besides: only the CLI layer knows clap; the learning libraries return typed errors (no
//! `anyhow`); no command uses another command (shared logic lives in the tiers below).

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};

/// The tiers, from the bottom up: a tier's name and its top-level modules.
const TIERS: &[(&str, &[&str])] = &[
    (
        "foundation",
        &[
            "fsio",
            "stats",
            "modbytes",
            "checkpoint",
            "mcaplog",
            "progress",
        ],
    ),
    ("learner", &["rl"]),
    ("perception", &["perception"]),
    (
        "support",
        &["error", "output", "logging", "plot", "protocol"],
    ),
    ("contracts", &["config", "metrics", "records"]),
    ("policy runtime", &["runtime"]),
    ("views of a flight", &["viz"]),
    ("evaluation", &["evaluation"]),
    ("training server", &["train"]),
    ("run readers", &["assistant", "curves"]),
    ("sweeps", &["sweep"]),
    ("comparison", &["compare"]),
    ("commands", &["commands"]),
    ("cli", &["cli", "main"]),
];

/// The modules that return typed errors only.
const TYPED_ERRORS: &[&str] = &["rl", "perception"];

/// The modules that may know clap.
const CLI: &[&str] = &["cli", "main"];

/// The tier of the top-level module `top`.
fn tier(top: &str) -> Option<usize> {
    TIERS.iter().position(|(_, mods)| mods.contains(&top))
}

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

/// The module path of a source file relative to `src` (`train/mod.rs` is `train`, `lib.rs`
/// the crate root).
fn module_of(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string())
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts
}

/// Source text with comments blanked and string and character literals emptied (their quotes
/// kept), so that neither doc text nor messages count as code. Line breaks are kept.
fn code(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    let blank = |ch: char| if ch == '\n' { '\n' } else { ' ' };
    while i < c.len() {
        let next = c.get(i + 1).copied();
        if c[i] == '/' && next == Some('/') {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
        } else if c[i] == '/' && next == Some('*') {
            let mut depth = 0;
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    out.push(blank(c[i]));
                    i += 1;
                }
            }
        } else if c[i] == 'r'
            && (next == Some('"') || next == Some('#'))
            && !c[..i]
                .last()
                .is_some_and(|p| p.is_alphanumeric() || *p == '_')
        {
            let mut j = i + 1;
            let mut hashes = 0;
            while c.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if c.get(j) != Some(&'"') {
                out.push(c[i]);
                i += 1;
                continue;
            }
            out.push('"');
            j += 1;
            while j < c.len() {
                if c[j] == '"' && (1..=hashes).all(|k| c.get(j + k) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                out.push(blank(c[j]));
                j += 1;
            }
            out.push('"');
            i = j;
        } else if c[i] == '"' {
            out.push('"');
            i += 1;
            while i < c.len() && c[i] != '"' {
                if c[i] == '\\' {
                    i += 1;
                }
                if let Some(&ch) = c.get(i) {
                    out.push(blank(ch));
                }
                i += 1;
            }
            out.push('"');
            i += 1;
        } else if c[i] == '\'' && (c.get(i + 2) == Some(&'\'') || next == Some('\\')) {
            // A character literal (a lifetime has no closing quote).
            out.push_str("' '");
            i = if next == Some('\\') {
                c[i + 3..]
                    .iter()
                    .position(|&x| x == '\'')
                    .map_or(c.len(), |p| i + 4 + p)
            } else {
                i + 3
            };
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

/// One path of the crate that a file names.
#[derive(Clone, Debug, PartialEq)]
struct Ref {
    /// As written (`super::config::TrainConfig`).
    text: String,
    /// Resolved from the crate root.
    target: Vec<String>,
    /// Inside `#[cfg(test)]` code.
    test: bool,
}

/// What a scan of one file finds.
#[derive(Debug, Default)]
struct Scan {
    refs: Vec<Ref>,
    /// Child modules declared with `mod name;` and whether under `#[cfg(test)]`.
    children: Vec<(String, bool)>,
}

fn ident_char(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// A small reader of stripped source text.
struct Reader<'a> {
    c: &'a [char],
    i: usize,
}

impl Reader<'_> {
    fn skip_ws(&mut self) {
        while self.c.get(self.i).is_some_and(|c| c.is_whitespace()) {
            self.i += 1;
        }
    }

    fn ident(&mut self) -> Option<String> {
        self.skip_ws();
        let start = self.i;
        if self.c.get(self.i) == Some(&'$') {
            self.i += 1;
        }
        while self.c.get(self.i).is_some_and(|&c| ident_char(c)) {
            self.i += 1;
        }
        (self.i > start).then(|| self.c[start..self.i].iter().collect())
    }

    fn eat(&mut self, s: &str) -> bool {
        self.skip_ws();
        let n = s.chars().count();
        if self.c.len() >= self.i + n && self.c[self.i..self.i + n].iter().copied().eq(s.chars()) {
            self.i += n;
            true
        } else {
            false
        }
    }

    /// The rest of a path after its first segment: `::a::b`, `::{a, b::{c, self}}`, `::*`;
    /// each full path is pushed to `out` as segments.
    fn path_tail(&mut self, prefix: Vec<String>, out: &mut Vec<Vec<String>>) {
        let save = self.i;
        if !self.eat("::") {
            self.i = save;
            out.push(prefix);
            return;
        }
        if self.eat("{") {
            loop {
                if self.eat("}") {
                    break;
                }
                if self.eat(",") {
                    continue;
                }
                if self.eat("*") {
                    out.push(prefix.clone());
                    continue;
                }
                let before = self.i;
                match self.ident() {
                    Some(s) if s == "self" => out.push(prefix.clone()),
                    Some(s) => {
                        let mut p = prefix.clone();
                        p.push(s);
                        self.path_tail(p, out);
                    }
                    None => {
                        self.i = before + 1;
                        if self.i >= self.c.len() {
                            break;
                        }
                    }
                }
                let save = self.i;
                if self.eat("as") && self.ident().is_some() {
                } else {
                    self.i = save;
                }
            }
            return;
        }
        if self.eat("*") {
            out.push(prefix);
            return;
        }
        match self.ident() {
            Some(s) => {
                let mut p = prefix;
                p.push(s);
                self.path_tail(p, out);
            }
            None => out.push(prefix),
        }
    }
}

/// The crate paths in `code` (stripped source of the module `module`) and its child module
/// declarations.
fn scan(code: &str, module: &[String]) -> Scan {
    let c: Vec<char> = code.chars().collect();
    let mut r = Reader { c: &c, i: 0 };
    let mut scan = Scan::default();
    // Open blocks that matter: an inline module's name (none for a `#[cfg(test)]` item that
    // is no module), the brace depth inside it, and whether it is test code.
    let mut open: Vec<(Option<String>, usize, bool)> = Vec::new();
    let mut depth = 0usize;
    // An item's `#[cfg(test)]` applies until the item opens its body or ends.
    let mut cfg_test = false;
    while r.i < c.len() {
        let ch = c[r.i];
        let in_test = open.iter().any(|m| m.2);
        match ch {
            '{' => {
                depth += 1;
                if cfg_test {
                    open.push((None, depth, true));
                    cfg_test = false;
                }
                r.i += 1;
                continue;
            }
            '}' => {
                if open.last().is_some_and(|m| m.1 == depth) {
                    open.pop();
                }
                depth = depth.saturating_sub(1);
                cfg_test = false;
                r.i += 1;
                continue;
            }
            ';' => {
                cfg_test = false;
                r.i += 1;
                continue;
            }
            '#' => {
                r.i += 1;
                r.eat("!");
                if r.eat("[") {
                    let attr_start = r.i;
                    let mut level = 1;
                    while r.i < c.len() && level > 0 {
                        match c[r.i] {
                            '[' => level += 1,
                            ']' => level -= 1,
                            _ => {}
                        }
                        r.i += 1;
                    }
                    let attr: String = c[attr_start..r.i - 1]
                        .iter()
                        .filter(|c| !c.is_whitespace())
                        .collect();
                    if attr == "cfg(test)" {
                        cfg_test = true;
                    }
                }
                continue;
            }
            _ => {}
        }
        if !ident_char(ch) && ch != '$' {
            r.i += 1;
            continue;
        }
        let boundary = r.i == 0 || !(ident_char(c[r.i - 1]) || c[r.i - 1] == ':');
        let start = r.i;
        let word = r.ident().unwrap_or_default();
        if !boundary {
            continue;
        }
        let here: Vec<String> = module
            .iter()
            .cloned()
            .chain(open.iter().filter_map(|m| m.0.clone()))
            .collect();
        let test = cfg_test || in_test;
        match word.as_str() {
            "mod" => {
                if let Some(name) = r.ident() {
                    if r.eat("{") {
                        depth += 1;
                        open.push((Some(name), depth, test));
                    } else if r.eat(";") {
                        scan.children.push((name, test));
                    }
                    cfg_test = false;
                }
            }
            "crate" | "$crate" | "super" | "self" => {
                let save = r.i;
                if !r.eat("::") {
                    r.i = save;
                    continue;
                }
                r.i = save;
                let mut base: Vec<String> = match word.as_str() {
                    "super" => here[..here.len().saturating_sub(1)].to_vec(),
                    "self" => here.clone(),
                    _ => Vec::new(),
                };
                // `super::super::...`
                loop {
                    let save = r.i;
                    if r.eat("::") && r.ident().as_deref() == Some("super") {
                        base.pop();
                    } else {
                        r.i = save;
                        break;
                    }
                }
                let mut paths = Vec::new();
                r.path_tail(base, &mut paths);
                let text: String = c[start..r.i]
                    .iter()
                    .filter(|c| !c.is_whitespace())
                    .collect::<String>()
                    .replace(",}", "}");
                for target in paths {
                    scan.refs.push(Ref {
                        text: text.clone(),
                        target,
                        test,
                    });
                }
            }
            _ => {}
        }
    }
    scan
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

/// A source file of the crate.
struct File {
    /// Relative to `src`.
    name: String,
    module: Vec<String>,
    code: String,
    scan: Scan,
    /// Compiled only for tests (declared under `#[cfg(test)]`).
    test: bool,
}

/// The unit that the tier rule and the command rule compare: the top-level module, or for a
/// command `commands::<name>`.
fn unit(module: &[String]) -> String {
    match module {
        [c, name, ..] if c == "commands" => format!("commands::{name}"),
        [top, ..] => top.clone(),
        [] => String::new(),
    }
}

/// The violations of the rule in the crate's sources under `src`.
fn violations(src: &Path) -> Vec<String> {
    let mut paths = Vec::new();
    sources(src, &mut paths);
    paths.sort();
    let mut files: Vec<File> = paths
        .iter()
        .map(|path| {
            let rel = path.strip_prefix(src).expect("under src");
            let module = module_of(rel);
            let code = code(&std::fs::read_to_string(path).expect("readable source"));
            let scan = scan(&code, &module);
            File {
                name: rel.display().to_string(),
                module,
                code,
                scan,
                test: false,
            }
        })
        .collect();
    // Files declared under #[cfg(test)], and everything below them.
    let mut test_modules: Vec<Vec<String>> = Vec::new();
    for f in &files {
        for (child, test) in &f.scan.children {
            if *test {
                let mut m = f.module.clone();
                m.push(child.clone());
                test_modules.push(m);
            }
        }
    }
    for f in &mut files {
        f.test = test_modules.iter().any(|m| f.module.starts_with(m));
    }
    let by_module: BTreeMap<Vec<String>, usize> = files
        .iter()
        .enumerate()
        .map(|(i, f)| (f.module.clone(), i))
        .collect();
    // The file that defines a path: the longest prefix that is a file's module.
    let file_of = |target: &[String]| -> Option<usize> {
        (1..=target.len())
            .rev()
            .find_map(|n| by_module.get(&target[..n]).copied())
    };

    let mut bad = Vec::new();
    // Non-test edges between files, with the path that makes each.
    let mut edges: BTreeMap<usize, BTreeMap<usize, String>> = BTreeMap::new();
    for (i, f) in files.iter().enumerate() {
        if f.module.is_empty() {
            continue; // lib.rs and main.rs declare the modules.
        }
        let name = &f.name;
        let top = f.module[0].as_str();
        let Some(my_tier) = tier(top) else {
            bad.push(format!(
                "{name}: module `{top}` has no tier in tests/layers.rs"
            ));
            continue;
        };
        if !CLI.contains(&top) && uses_crate(&f.code, "clap") {
            bad.push(format!("{name}: uses clap (only the CLI layer may)"));
        }
        if TYPED_ERRORS.contains(&top) && uses_crate(&f.code, "anyhow") {
            bad.push(format!(
                "{name}: a learning library returns typed errors, not anyhow"
            ));
        }
        let mine = unit(&f.module);
        let mut seen = BTreeSet::new();
        for r in &f.scan.refs {
            let Some(j) = file_of(&r.target) else {
                continue; // the crate root's items, or a macro's own path
            };
            if j == i {
                continue;
            }
            let other = &files[j];
            let theirs = unit(&other.module);
            let test = r.test || f.test;
            if !test {
                edges
                    .entry(i)
                    .or_default()
                    .entry(j)
                    .or_insert(r.text.clone());
            }
            if theirs == mine || !seen.insert((j, r.text.clone())) {
                continue;
            }
            let their_top = other.module[0].as_str();
            let Some(their_tier) = tier(their_top) else {
                continue; // reported for that file
            };
            let why = if their_tier > my_tier {
                format!(
                    "`{their_top}` is in tier {} ({}), above `{top}`'s tier {} ({})",
                    their_tier + 1,
                    TIERS[their_tier].0,
                    my_tier + 1,
                    TIERS[my_tier].0
                )
            } else if their_tier == my_tier && top == "commands" {
                "a command uses another command".to_string()
            } else if their_tier == my_tier {
                format!(
                    "`{their_top}` and `{top}` are both in tier {} ({}): modules of one tier do not use each other",
                    my_tier + 1,
                    TIERS[my_tier].0
                )
            } else {
                continue;
            };
            bad.push(format!("{name} uses {} ({}): {why}", other.name, r.text));
        }
    }
    for cycle in cycles(&edges) {
        let mut line = String::from("import cycle: ");
        for (k, &a) in cycle.iter().enumerate() {
            let b = cycle[(k + 1) % cycle.len()];
            line += &format!(
                "{} uses {} ({})",
                files[a].name, files[b].name, edges[&a][&b]
            );
            line += if k + 1 < cycle.len() { "; " } else { "" };
        }
        bad.push(line);
    }
    bad
}

/// Cycles of files: the shortest through each file, each set of files once.
fn cycles(edges: &BTreeMap<usize, BTreeMap<usize, String>>) -> Vec<Vec<usize>> {
    let next = |a: usize| edges.get(&a).into_iter().flat_map(|m| m.keys().copied());
    let reaches = |from: usize, to: usize| -> Option<Vec<usize>> {
        // The shortest path from `from` to `to` (breadth first).
        let mut prev: BTreeMap<usize, usize> = BTreeMap::new();
        let mut queue = VecDeque::from([from]);
        while let Some(a) = queue.pop_front() {
            for b in next(a) {
                if b == to {
                    let mut path = vec![a];
                    let mut x = a;
                    while x != from {
                        x = prev[&x];
                        path.push(x);
                    }
                    path.reverse();
                    return Some(path);
                }
                if b != from && !prev.contains_key(&b) {
                    prev.insert(b, a);
                    queue.push_back(b);
                }
            }
        }
        None
    };
    let mut seen: BTreeSet<Vec<usize>> = BTreeSet::new();
    let mut out = Vec::new();
    for &a in edges.keys() {
        if let Some(cycle) = reaches(a, a) {
            let mut files = cycle.clone();
            files.sort();
            if seen.insert(files) {
                out.push(cycle);
            }
        }
    }
    out
}

#[test]
fn every_module_keeps_to_its_tier() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let bad = violations(&src);
    assert!(bad.is_empty(), "layering rule broken:\n{}", bad.join("\n"));
}

/// The targets `scan` finds in `text` of the module `module`.
fn targets(text: &str, module: &[&str]) -> Vec<(String, bool)> {
    let module: Vec<String> = module.iter().map(|s| s.to_string()).collect();
    scan(&code(text), &module)
        .refs
        .into_iter()
        .map(|r| (r.target.join("::"), r.test))
        .collect()
}

#[test]
fn paths_resolve_as_the_compiler_does() {
    assert_eq!(
        targets("use crate::rl::x; crate::cli::run()", &["train"]),
        [("rl::x".into(), false), ("cli::run".into(), false)]
    );
    assert_eq!(
        targets(
            "use super::config::A; use self::b::C;",
            &["train", "schedule"]
        ),
        [
            ("train::config::A".into(), false),
            ("train::schedule::b::C".into(), false)
        ]
    );
    assert_eq!(
        targets(
            "use crate::{a::{self, b}, c as d};\nuse super::super::e::*;",
            &["x", "y", "z"]
        ),
        [
            ("a".into(), false),
            ("a::b".into(), false),
            ("c".into(), false),
            ("x::e".into(), false)
        ]
    );
    assert_eq!(
        targets(
            "#[cfg(test)]\nmod tests {\n use super::f;\n mod inner { use super::super::g; }\n}\nuse super::h;",
            &["m", "n"]
        ),
        [
            ("m::n::f".into(), true),
            ("m::n::g".into(), true),
            ("m::h".into(), false)
        ]
    );
    assert_eq!(
        targets(
            "let s = \"crate::cli\"; // crate::cli\n/* super::x */ let c = '\"'; crate::a::b",
            &["m"]
        ),
        [("a::b".into(), false)]
    );
    assert_eq!(
        targets("my_crate::x; Self::new(); self.crate_x", &["m"]),
        Vec::<(String, bool)>::new()
    );
    assert!(uses_crate("use clap::Args;", "clap"));
    assert!(uses_crate("fn f() -> anyhow::Result<()>", "anyhow"));
    assert!(!uses_crate("use crate::anyhow_like::x;", "anyhow"));
    assert!(!uses_crate("my_clap::x", "clap"));
}

/// A crate of `files` (path, text) in a fresh directory.
fn fake_crate(name: &str, files: &[(&str, &str)]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("wingman-layers-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    for (path, text) in files {
        let p = dir.join(path);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    }
    dir
}

#[test]
fn upward_imports_and_cycles_name_both_files() {
    let src = fake_crate(
        "bad",
        &[
            ("lib.rs", "pub mod rl; pub mod train; pub mod evaluation;"),
            ("rl/mod.rs", "pub mod a; pub mod b;"),
            ("rl/a.rs", "use super::b::B; pub struct A;"),
            (
                "rl/b.rs",
                "use crate::rl::a::A; use crate::train::T; pub struct B;",
            ),
            ("train.rs", "use crate::evaluation::E; pub struct T;"),
            ("evaluation.rs", "use crate::train::T; pub struct E;"),
        ],
    );
    let bad = violations(&src);
    std::fs::remove_dir_all(&src).unwrap();
    let has = |needle: &str| bad.iter().any(|l| l.contains(needle));
    assert!(has("rl/b.rs uses train.rs (crate::train::T)"), "{bad:#?}");
    assert!(
        has("train.rs uses evaluation.rs (crate::evaluation::E)"),
        "{bad:#?}"
    );
    assert!(
        has("import cycle: rl/a.rs uses rl/b.rs (super::b::B); rl/b.rs uses rl/a.rs"),
        "{bad:#?}"
    );
    assert!(
        has(
            "import cycle: evaluation.rs uses train.rs (crate::train::T); train.rs uses evaluation.rs"
        ),
        "{bad:#?}"
    );
    assert_eq!(bad.len(), 4, "{bad:#?}");
}
