//! Tidy checks: rules of the repository that are data, checked
//! mechanically (as rust-analyzer's and rustc's tidy tests do).
//!
//! In: the repository's files, read as text. Out: a failing test naming
//! every file, crate, function or code that breaks a rule:
//! - every `.rs` file under compiler/, runtime/, capi/, fmu/, testkit/, src/,
//!   tests/ and examples/ opens with its `//!` contract;
//! - every member crate inherits the workspace lints (`[lints]` with
//!   `workspace = true`);
//! - every `#[no_mangle]` function of the C API is declared in
//!   capi/include/vib.h;
//! - every diagnostic code (`E0xxx`, `W0xxx`) in a string literal of the
//!   Rust sources is listed in the codes tables of docs/language.md §10,
//!   and has a test case: a golden file of tests/snapshots/ that shows it
//!   (an error file under tests/errors/, rendered), or a string literal of
//!   test code (tests/, `tests.rs` and `*_tests.rs` modules, and what
//!   follows `#[cfg(test)]` in a source file);
//! - no property test throws its failures away (`failure_persistence:
//!   None`): a failing case goes to `proptest-regressions/`, committed, and
//!   is replayed first on every later run;
//! - the layering rule of ARCHITECTURE.md's module map: every path a
//!   module of the compiler names (`use crate::…`, `use super::…`, a
//!   child's name, `crate::…` written inline) leads to its own module or
//!   to one its row allows, and every row names only rows above it; the
//!   other crates name only the compiler's IRs and leaves (its root, and
//!   the modules of `OTHER_CRATES_MAY_IMPORT`, as ARCHITECTURE.md says);
//! - every class of the component library (`stdlib/*.vib`: models,
//!   blocks, connectors, partials) is named, in backticks, in
//!   docs/library.md.
//!
//! Each rule is a function of file contents, so that
//! `checks_find_planted_problems` can show that it fails when it should.
//!
//! Must not: write anything, or depend on a build (it reads sources, not
//! artifacts).

use super::root;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The folders whose Rust files the rules cover.
const SOURCE_DIRS: &[&str] = &["compiler", "runtime", "capi", "fmu", "testkit", "src", "tests", "examples"];

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

/// A path relative to the repository root, for messages.
fn shown(path: &Path) -> String {
    path.strip_prefix(root()).unwrap_or(path).display().to_string()
}

/// Every `.rs` file under `dir`, in a stable order; `target` folders
/// (build output) are skipped.
fn rust_files_in(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    paths.sort();
    for path in paths {
        if path.is_dir() {
            if path.file_name().is_some_and(|n| n != "target") {
                rust_files_in(&path, out);
            }
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

fn rust_files() -> Vec<PathBuf> {
    let mut files = Vec::new();
    for dir in SOURCE_DIRS {
        rust_files_in(&root().join(dir), &mut files);
    }
    files
}

// ------------------------------------------------------------------ rules

/// Does the file open with a `//!` module contract?
fn has_contract(source: &str) -> bool {
    source.starts_with("//!")
}

/// The members of the workspace: the `members` array of `[workspace]`.
fn workspace_members(manifest: &str) -> Vec<String> {
    let Some(start) = manifest.find("\nmembers") else { return Vec::new() };
    let rest = &manifest[start..];
    let (Some(open), Some(close)) = (rest.find('['), rest.find(']')) else { return Vec::new() };
    rest[open + 1..close].split(',').map(|m| m.trim().trim_matches('"').to_string()).filter(|m| !m.is_empty()).collect()
}

/// Does the manifest have a `[lints]` table with `workspace = true`?
fn inherits_workspace_lints(manifest: &str) -> bool {
    let mut in_lints = false;
    for line in manifest.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.starts_with('[') {
            in_lints = line == "[lints]";
        } else if in_lints && line.replace(' ', "") == "workspace=true" {
            return true;
        }
    }
    false
}

/// The names of the functions marked `#[no_mangle]` in Rust source.
fn exported_functions(source: &str) -> Vec<String> {
    let mut names = Vec::new();
    let mut exported = false;
    for line in source.lines() {
        let line = line.trim();
        if line == "#[no_mangle]" || line == "#[unsafe(no_mangle)]" {
            exported = true;
        } else if exported && !line.starts_with("//") && !line.starts_with("#[") {
            if let Some((_, after)) = line.split_once("fn ") {
                let name: String = after.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                names.push(name);
                exported = false;
            }
        }
    }
    names
}

/// The functions a C header declares: every identifier followed by `(`
/// outside comments (a superset, which is what the check needs: an
/// exported function must be among them).
fn declared_functions(header: &str) -> BTreeSet<String> {
    let code = vib_testkit::c_source::without_comments(header);
    let mut names = BTreeSet::new();
    let mut word = String::new();
    let mut after_word = false;
    for c in code.chars() {
        if c.is_alphanumeric() || c == '_' {
            if after_word {
                word.clear();
                after_word = false;
            }
            word.push(c);
        } else if c.is_whitespace() && !word.is_empty() {
            after_word = true;
        } else {
            if c == '(' && !word.is_empty() {
                names.insert(word.clone());
            }
            word.clear();
            after_word = false;
        }
    }
    names
}

/// The contents of every string literal in Rust source (plain, raw, byte
/// and C strings), comments and char literals skipped. A lexer just good
/// enough for this repository's code: escapes, raw strings' `#`s, nested
/// block comments, lifetimes.
fn string_literals(source: &str) -> Vec<String> {
    let c: Vec<char> = source.chars().collect();
    let at = |i: usize| c.get(i).copied().unwrap_or('\0');
    let mut out = Vec::new();
    let mut i = 0;
    while i < c.len() {
        match c[i] {
            '/' if at(i + 1) == '/' => {
                while i < c.len() && c[i] != '\n' {
                    i += 1;
                }
            }
            '/' if at(i + 1) == '*' => {
                let mut depth = 0;
                while i < c.len() {
                    if c[i] == '/' && at(i + 1) == '*' {
                        depth += 1;
                        i += 2;
                    } else if c[i] == '*' && at(i + 1) == '/' {
                        depth -= 1;
                        i += 2;
                        if depth == 0 {
                            break;
                        }
                    } else {
                        i += 1;
                    }
                }
            }
            'r' if !at(i.wrapping_sub(1)).is_alphanumeric() || matches!(at(i.wrapping_sub(1)), 'b' | 'c') => {
                let hashes = c[i + 1..].iter().take_while(|&&h| h == '#').count();
                if at(i + 1 + hashes) != '"' {
                    i += 1;
                    continue;
                }
                let start = i + 2 + hashes;
                let mut j = start;
                while j < c.len() && !(c[j] == '"' && (1..=hashes).all(|k| at(j + k) == '#')) {
                    j += 1;
                }
                out.push(c[start..j.min(c.len())].iter().collect());
                i = j + 1 + hashes;
            }
            '"' => {
                let mut j = i + 1;
                let mut text = String::new();
                while j < c.len() && c[j] != '"' {
                    if c[j] == '\\' {
                        text.push(c[j]);
                        j += 1;
                    }
                    if j < c.len() {
                        text.push(c[j]);
                    }
                    j += 1;
                }
                out.push(text);
                i = j + 1;
            }
            '\'' if at(i + 1) == '\\' => {
                // An escaped char literal: '\'', '\n', '\u{e9}'.
                let mut j = i + 3;
                while j < c.len() && c[j] != '\'' {
                    j += 1;
                }
                i = j + 1;
            }
            '\'' if at(i + 2) == '\'' => i += 3,
            // A lifetime or a label.
            _ => i += 1,
        }
    }
    out
}

/// The diagnostic codes in a text: `E` or `W` and four digits, as a word.
fn codes_in(text: &str) -> Vec<String> {
    let c: Vec<char> = text.chars().collect();
    let mut codes = Vec::new();
    for i in 0..c.len() {
        let starts_word = i == 0 || !(c[i - 1].is_alphanumeric() || c[i - 1] == '_');
        let digits = (1..=4).all(|k| c.get(i + k).is_some_and(|d| d.is_ascii_digit()));
        let ends_word = c.get(i + 5).is_none_or(|d| !(d.is_alphanumeric() || *d == '_'));
        if matches!(c[i], 'E' | 'W') && starts_word && digits && ends_word {
            codes.push(c[i..i + 5].iter().collect());
        }
    }
    codes
}

/// The codes listed in the tables of docs/language.md §10 (a table row
/// whose first cell is a code).
fn documented_codes(language: &str) -> BTreeSet<String> {
    let mut in_section = false;
    let mut codes = BTreeSet::new();
    for line in language.lines() {
        if line.starts_with("## ") {
            in_section = line.starts_with("## 10.");
        } else if in_section && line.starts_with('|') {
            let first = line.trim_start_matches('|').split('|').next().unwrap_or("").trim();
            if codes_in(first).len() == 1 && first.len() == 5 {
                codes.insert(first.to_string());
            }
        }
    }
    codes
}

/// The test code of a Rust file: all of it for a test file (under tests/,
/// or a `tests.rs` / `*_tests.rs` module), else what follows the first
/// `#[cfg(test)]` (this repository keeps a file's tests at its end).
fn test_code<'a>(path: &str, source: &'a str) -> &'a str {
    let name = path.rsplit('/').next().unwrap_or(path);
    if path.starts_with("tests/") || name == "tests.rs" || name.ends_with("_tests.rs") {
        return source;
    }
    source.find("#[cfg(test)]").map_or("", |at| &source[at..])
}

/// The codes a body of tests exercises: those in the string literals of
/// the test code, and in the golden files (rendered diagnostics).
fn tested_codes<'a>(
    test_sources: impl Iterator<Item = (String, String)>,
    goldens: impl Iterator<Item = &'a str>,
) -> BTreeSet<String> {
    let mut codes = BTreeSet::new();
    for (path, source) in test_sources {
        codes.extend(string_literals(test_code(&path, &source)).iter().flat_map(|l| codes_in(l)));
    }
    codes.extend(goldens.flat_map(codes_in));
    codes
}

/// ARCHITECTURE.md's module map: the rows of its tables, in order, as
/// (module, the modules it may import). `—` is none; the crate root's row
/// ("every module") is left out (the root may import anything).
#[derive(Debug, Default, PartialEq)]
struct ModuleMap {
    /// Between stages: every top-level module of the crate.
    stages: Vec<(String, Vec<String>)>,
    /// Inside a stage: for the stages that have rows here.
    inside: Vec<(String, Vec<String>)>,
}

/// The backticked names in a table cell: `` `a`, `b::c` `` → a, b::c.
fn backticked(cell: &str) -> Vec<String> {
    cell.split('`').skip(1).step_by(2).map(str::to_string).collect()
}

/// The two tables of the section "Module map and the layering rule".
fn module_map(architecture: &str) -> ModuleMap {
    let mut map = ModuleMap::default();
    let Some(start) = architecture.find("## Module map and the layering rule") else { return map };
    let section = &architecture[start..];
    let section = &section[..section[3..].find("\n## ").map_or(section.len(), |e| e + 3)];
    let (mut table, mut in_table) = (0, false);
    for line in section.lines() {
        if !line.starts_with('|') {
            in_table = false;
            continue;
        }
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        if !in_table {
            // A table's header row.
            table += 1;
            in_table = true;
            continue;
        }
        if cells.len() < 2 || cells[0].starts_with("---") || cells[0].starts_with("crate root") {
            continue;
        }
        let Some(module) = backticked(cells[0]).into_iter().next() else { continue };
        let row = (module, backticked(cells[1]));
        if table == 1 {
            map.stages.push(row);
        } else {
            map.inside.push(row);
        }
    }
    map
}

/// The module a source file of the compiler is: `structure/reduced/init.rs`
/// is `structure::reduced::init`, a `mod.rs` its directory's, `lib.rs` the
/// root (empty).
fn module_of(relative: &str) -> String {
    let path = relative.trim_end_matches(".rs");
    let path = path.strip_suffix("/mod").unwrap_or(path);
    if path == "lib" {
        String::new()
    } else {
        path.replace('/', "::")
    }
}

/// `a::{b, c::{d, e}}` → `a::b`, `a::c::d`, `a::c::e` (whitespace removed).
fn expand_use(tree: &str) -> Vec<String> {
    let tree: String = tree.chars().filter(|c| !c.is_whitespace()).collect();
    let Some(open) = tree.find('{') else { return vec![tree] };
    let (prefix, inner) = (&tree[..open], &tree[open + 1..tree.len().saturating_sub(1)]);
    let (mut parts, mut depth, mut from) = (Vec::new(), 0, 0);
    for (i, c) in inner.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                parts.push(&inner[from..i]);
                from = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&inner[from..]);
    parts.into_iter().filter(|p| !p.is_empty()).flat_map(|p| expand_use(&format!("{prefix}{p}"))).collect()
}

/// Rust source with its comments removed and its string literals emptied.
fn code_only(source: &str) -> String {
    let c: Vec<char> = source.chars().collect();
    let at = |i: usize| c.get(i).copied().unwrap_or('\0');
    let mut out = String::with_capacity(source.len());
    let mut i = 0;
    while i < c.len() {
        if c[i] == '/' && at(i + 1) == '/' {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
        } else if c[i] == '"' {
            i += 1;
            while i < c.len() && c[i] != '"' {
                i += if c[i] == '\\' { 2 } else { 1 };
            }
            i += 1;
            out.push_str("\"\"");
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

/// The crate paths a file of module `module` names, made absolute
/// (`flatten::flat::VarId`; a path of the crate root is just `VarId`), from
/// its `use` items and its inline `crate::` paths. `children` are the
/// modules whose parent is `module` (a `use child::…` names one).
fn named_paths(module: &str, source: &str, children: &[String]) -> Vec<String> {
    let code = code_only(source);
    let parent = module.rsplit_once("::").map_or("", |(p, _)| p);
    let absolute = |path: &str| -> Option<String> {
        let path = path.trim_start_matches("::");
        if let Some(rest) = path.strip_prefix("crate::") {
            return Some(rest.to_string());
        }
        if let Some(rest) = path.strip_prefix("super::") {
            return Some(if parent.is_empty() { rest.to_string() } else { format!("{parent}::{rest}") });
        }
        if let Some(rest) = path.strip_prefix("self::") {
            return Some(format!("{module}::{rest}"));
        }
        let first = path.split("::").next().unwrap_or("");
        children.iter().any(|c| c.rsplit("::").next() == Some(first)).then(|| format!("{module}::{path}"))
    };
    let mut paths = Vec::new();
    for item in code.split(';') {
        let item = item.trim_start();
        let words: Vec<&str> = item.split_whitespace().collect();
        let Some(k) = words.iter().position(|w| *w == "use") else { continue };
        // `use` opens the item, or follows only its visibility.
        if !words[..k].iter().all(|w| w.starts_with("pub")) || !item.starts_with(words[0]) {
            continue;
        }
        let tree = &item[item.find("use ").unwrap_or(0) + 4..];
        paths.extend(expand_use(tree).iter().filter_map(|p| absolute(p)));
    }
    let mut rest = code.as_str();
    while let Some(at) = rest.find("crate::") {
        let preceded = rest[..at].chars().last().is_some_and(|c| c.is_alphanumeric() || c == '_');
        let path: String = rest[at..].chars().take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':').collect();
        let in_use = rest[..at].trim_end().ends_with("use") || rest[..at].trim_end().ends_with('{');
        if !preceded && !in_use {
            paths.extend(absolute(path.trim_end_matches(':')));
        }
        rest = &rest[at + 7..];
    }
    paths
}

/// The module a path leads to: its longest prefix that is a module.
fn target_module<'a>(path: &str, modules: &'a [String]) -> Option<&'a str> {
    modules
        .iter()
        .filter(|m| m.is_empty() || path == m.as_str() || path.starts_with(&format!("{m}::")))
        .max_by_key(|m| m.len())
        .map(String::as_str)
}

/// Is `module` the module `row` or inside it?
fn within(module: &str, row: &str) -> bool {
    module == row || module.starts_with(&format!("{row}::"))
}

/// What the map says of `from` importing `to` (both modules; the root is
/// `""`): `None` if allowed, else why not.
fn layering_violation(map: &ModuleMap, from: &str, to: &str) -> Option<String> {
    if from.is_empty() {
        return None;
    }
    if to.is_empty() {
        return Some("the crate root's re-exports are for other crates".into());
    }
    let stage = |m: &str| m.split("::").next().unwrap_or("").to_string();
    let (from_stage, to_stage) = (stage(from), stage(to));
    if from_stage != to_stage {
        let Some((_, allowed)) = map.stages.iter().find(|(m, _)| *m == from_stage) else {
            return Some(format!("`{from_stage}` has no row in the module map"));
        };
        return (!allowed.iter().any(|a| within(to, a))).then(|| format!("`{from_stage}` may not import `{to}`"));
    }
    // Inside one stage: its own table, where it has rows.
    let rows: Vec<&(String, Vec<String>)> = map.inside.iter().filter(|(m, _)| stage(m) == from_stage).collect();
    if rows.is_empty() {
        return None;
    }
    let row_of = |m: &str| rows.iter().filter(|(r, _)| within(m, r)).max_by_key(|(r, _)| r.len()).copied();
    let (Some((from_row, allowed)), Some((to_row, _))) = (row_of(from), row_of(to)) else {
        return Some(format!("`{from}` or `{to}` has no row in its stage's table"));
    };
    if from_row == to_row || allowed.iter().any(|a| a == to_row) {
        None
    } else {
        Some(format!("`{from_row}` may not import `{to_row}`"))
    }
}

/// Rows that name something that is not a row above them: with none, the
/// map has no circle.
fn rows_naming_later_rows(rows: &[(String, Vec<String>)]) -> Vec<String> {
    let mut bad = Vec::new();
    for (k, (module, allowed)) in rows.iter().enumerate() {
        for a in allowed {
            if !rows[..k].iter().any(|(m, _)| within(a, m)) {
                bad.push(format!("`{module}` names `{a}`, which is not a row above it"));
            }
        }
    }
    bad
}

// ------------------------------------------------------------------ the repository

/// The classes a `.vib` library file defines: the name after `model`,
/// `block`, `connector`, `record` or `function` (also `partial model`) at
/// the start of a line, the top-level package left out.
fn library_classes(source: &str) -> Vec<String> {
    const KINDS: &[&str] = &["model", "block", "connector", "record", "function"];
    source
        .lines()
        .filter_map(|line| {
            let words: Vec<&str> = line.split_whitespace().collect();
            let at = usize::from(words.first() == Some(&"partial"));
            let kind = words.get(at)?;
            let name = words.get(at + 1)?;
            KINDS.contains(kind).then(|| name.trim_end_matches(|c: char| !c.is_alphanumeric() && c != '_').to_string())
        })
        .collect()
}

#[test]
fn every_library_class_is_documented() {
    let doc = read(&root().join("docs/library.md"));
    let mut files: Vec<PathBuf> = std::fs::read_dir(root().join("stdlib"))
        .expect("stdlib/")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "vib"))
        .collect();
    files.sort();
    let mut missing = Vec::new();
    let mut count = 0;
    for f in &files {
        for class in library_classes(&read(f)) {
            count += 1;
            if !doc.contains(&format!("`{class}`")) && !doc.contains(&format!("`partial {class}`")) {
                missing.push(format!("{} ({})", class, shown(f)));
            }
        }
    }
    assert!(count > 50, "found only {count} library classes: is the scan right?");
    assert!(missing.is_empty(), "library classes not named in docs/library.md:\n{}", missing.join("\n"));
}

#[test]
fn every_source_file_opens_with_its_contract() {
    let files = rust_files();
    assert!(files.len() > 50, "found only {} Rust files: is the walk right?", files.len());
    let missing: Vec<String> = files.iter().filter(|f| !has_contract(&read(f))).map(|f| shown(f)).collect();
    assert!(
        missing.is_empty(),
        "files without a `//!` contract (In / Out / Must-not) on the first line:\n{}",
        missing.join("\n")
    );
}

#[test]
fn every_member_crate_inherits_the_workspace_lints() {
    let manifest = read(&root().join("Cargo.toml"));
    let members = workspace_members(&manifest);
    assert!(members.len() >= 4, "members not found in Cargo.toml: {members:?}");
    let mut missing = Vec::new();
    for dir in std::iter::once(".".to_string()).chain(members) {
        let path = root().join(&dir).join("Cargo.toml");
        if !inherits_workspace_lints(&read(&path)) {
            missing.push(shown(&path));
        }
    }
    assert!(missing.is_empty(), "manifests without `[lints]` `workspace = true`:\n{}", missing.join("\n"));
}

#[test]
fn every_c_api_function_is_in_the_header() {
    let exported = exported_functions(&read(&root().join("capi/src/lib.rs")));
    assert!(exported.len() > 20, "found only {} #[no_mangle] functions in capi/src/lib.rs", exported.len());
    let declared = declared_functions(&read(&root().join("capi/include/vib.h")));
    let missing: Vec<&String> = exported.iter().filter(|f| !declared.contains(*f)).collect();
    assert!(missing.is_empty(), "#[no_mangle] functions not declared in capi/include/vib.h: {missing:?}");
}

#[test]
fn every_diagnostic_code_is_documented() {
    let documented = documented_codes(&read(&root().join("docs/language.md")));
    assert!(documented.len() > 40, "found only {} codes in docs/language.md §10", documented.len());
    let (mut used, mut missing) = (BTreeSet::new(), BTreeSet::new());
    // This file's own literals are the planted problems of the last test.
    for file in rust_files().into_iter().filter(|f| !f.ends_with("tests/cli/tidy.rs")) {
        for literal in string_literals(&read(&file)) {
            for code in codes_in(&literal) {
                if !documented.contains(&code) {
                    missing.insert(format!("{code} ({})", shown(&file)));
                }
                used.insert(code);
            }
        }
    }
    assert!(used.len() > 40, "found only {} codes in the sources' string literals: is the lexer right?", used.len());
    let missing: Vec<String> = missing.into_iter().collect();
    assert!(
        missing.is_empty(),
        "codes used in the sources but not listed in docs/language.md §10:\n{}",
        missing.join("\n")
    );
}

#[test]
fn every_diagnostic_code_has_a_test_case() {
    let files: Vec<PathBuf> = rust_files().into_iter().filter(|f| !f.ends_with("tests/cli/tidy.rs")).collect();
    let sources: Vec<(String, String)> = files.iter().map(|f| (shown(f), read(f))).collect();
    let mut goldens = Vec::new();
    for entry in std::fs::read_dir(root().join("tests/snapshots")).expect("tests/snapshots").flatten() {
        goldens.push(read(&entry.path()));
    }
    assert!(goldens.len() > 30, "found only {} golden files", goldens.len());
    let tested = tested_codes(sources.iter().cloned(), goldens.iter().map(String::as_str));
    let mut untested = BTreeSet::new();
    for (path, source) in &sources {
        let code_part = &source[..source.len() - test_code(path, source).len()];
        for code in string_literals(code_part).iter().flat_map(|l| codes_in(l)) {
            if !tested.contains(&code) {
                untested.insert(format!("{code} ({path})"));
            }
        }
    }
    let untested: Vec<String> = untested.into_iter().collect();
    assert!(
        untested.is_empty(),
        "codes the sources emit that no test exercises (add an error file under tests/errors/ or a test that \
         asserts the code):\n{}",
        untested.join("\n")
    );
}

#[test]
fn compiler_modules_import_only_what_the_module_map_allows() {
    let map = module_map(&read(&root().join("ARCHITECTURE.md")));
    assert!(map.stages.len() >= 10 && map.inside.len() >= 10, "ARCHITECTURE.md's module map not found: {map:?}");
    let mut problems = rows_naming_later_rows(&map.stages);
    for stage in map.inside.iter().map(|(m, _)| m.split("::").next().unwrap_or("")).collect::<BTreeSet<_>>() {
        let rows: Vec<(String, Vec<String>)> =
            map.inside.iter().filter(|(m, _)| m.split("::").next() == Some(stage)).cloned().collect();
        problems.extend(rows_naming_later_rows(&rows));
        if !map.stages.iter().any(|(m, _)| m == stage) {
            problems.push(format!("`{stage}`: a stage's table for a stage without a row"));
        }
    }
    let src = root().join("compiler/src");
    let mut files = Vec::new();
    rust_files_in(&src, &mut files);
    let relative = |f: &Path| f.strip_prefix(&src).unwrap_or(f).display().to_string().replace('\\', "/");
    let modules: Vec<String> = files.iter().map(|f| module_of(&relative(f))).collect();
    let mut checked = 0;
    for (file, module) in files.iter().zip(&modules) {
        let shown_path = format!("compiler/src/{}", relative(file));
        let source = read(file);
        let code = &source[..source.len() - test_code(&shown_path, &source).len()];
        let children: Vec<String> = modules
            .iter()
            .filter(|m| !m.is_empty() && m.rsplit_once("::").map_or(module.is_empty(), |(p, _)| p == module))
            .cloned()
            .collect();
        for path in named_paths(module, code, &children) {
            let Some(to) = target_module(&path, &modules) else { continue };
            checked += 1;
            if let Some(why) = layering_violation(&map, module, to) {
                problems.push(format!("{shown_path}: `{path}`: {why}"));
            }
        }
    }
    assert!(checked > 150, "only {checked} paths into the crate found: is the reader right?");
    problems.sort();
    problems.dedup();
    assert!(
        problems.is_empty(),
        "imports against ARCHITECTURE.md's module map (change the code, or the map if the new edge is right and \
         makes no circle):\n{}",
        problems.join("\n")
    );
}

/// Does Rust source turn off proptest's failure persistence?
fn discards_proptest_failures(source: &str) -> bool {
    code_only(source).replace(char::is_whitespace, "").contains("failure_persistence:None")
}

#[test]
fn property_tests_keep_their_failures() {
    let files: Vec<PathBuf> = rust_files().into_iter().filter(|f| !f.ends_with("tests/cli/tidy.rs")).collect();
    let proptests = files.iter().filter(|f| read(f).contains("proptest!")).count();
    assert!(proptests >= 5, "found only {proptests} files with property tests");
    let discarding: Vec<String> =
        files.iter().filter(|f| discards_proptest_failures(&read(f))).map(|f| shown(f)).collect();
    assert!(
        discarding.is_empty(),
        "property tests that discard their failures (failure_persistence: None; the default keeps them in \
         proptest-regressions/, to be committed):\n{}",
        discarding.join("\n")
    );
}

/// The compiler's modules the other crates (runtime, capi, fmu, the CLI,
/// tests, examples) may name, besides its root's re-exports: its IRs and
/// leaves (ARCHITECTURE.md, "Module map and the layering rule").
const OTHER_CRATES_MAY_IMPORT: &[&str] = &[
    "diagnostic",
    "fmt",
    "builtins",
    "graph",
    "syntax",
    "function",
    "flatten::flat",
    "structure::reduced",
    "symbolic",
];

/// The `vib_compiler::…` paths in Rust source (code only).
fn compiler_paths(source: &str) -> Vec<String> {
    let code = code_only(source);
    let mut paths = Vec::new();
    let mut rest = code.as_str();
    while let Some(at) = rest.find("vib_compiler::") {
        let after = &rest[at + "vib_compiler::".len()..];
        let path: String = after.chars().take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':').collect();
        let path = path.trim_end_matches(':');
        if let Some(group) = after.strip_prefix('{') {
            // `use vib_compiler::{a::B, c}`: each member.
            let inner = &group[..group.find(';').unwrap_or(group.len())];
            paths.extend(expand_use(&format!("{{{inner}")).into_iter().map(|p| p.trim_end_matches('}').to_string()));
        } else {
            paths.push(path.to_string());
        }
        rest = after;
    }
    paths
}

/// Why another crate may not name `path` of the compiler (`None`: it may).
fn other_crate_violation(path: &str, modules: &[String]) -> Option<String> {
    let to = target_module(path, modules)?;
    // Inside a leaf is fine (`graph::blt`, `syntax::ast`); the files of
    // `structure::reduced` are reached through its re-exports only.
    let allowed = |m: &&str| if *m == "structure::reduced" { to == *m } else { within(to, m) };
    if to.is_empty() || OTHER_CRATES_MAY_IMPORT.iter().any(allowed) {
        return None;
    }
    // `structure`'s own items are SymbolPosition and Positions.
    if to == "structure" && ["structure::SymbolPosition", "structure::Positions"].iter().any(|p| path.starts_with(p)) {
        return None;
    }
    Some(format!("`vib_compiler::{path}`: `{to}` is not one of the compiler's IRs and leaves"))
}

#[test]
fn other_crates_name_only_the_compilers_irs_and_leaves() {
    let architecture = read(&root().join("ARCHITECTURE.md"));
    for m in OTHER_CRATES_MAY_IMPORT {
        assert!(architecture.contains(&format!("`{m}`")), "ARCHITECTURE.md does not name `{m}`");
    }
    let src = root().join("compiler/src");
    let mut files = Vec::new();
    rust_files_in(&src, &mut files);
    let modules: Vec<String> = files
        .iter()
        .map(|f| module_of(&f.strip_prefix(&src).unwrap_or(f).display().to_string().replace('\\', "/")))
        .collect();
    let (mut checked, mut problems) = (0, Vec::new());
    for file in rust_files().into_iter().filter(|f| !f.starts_with(root().join("compiler")) && !f.ends_with("tidy.rs"))
    {
        for path in compiler_paths(&read(&file)) {
            checked += 1;
            if let Some(why) = other_crate_violation(&path, &modules) {
                problems.push(format!("{}: {why}", shown(&file)));
            }
        }
    }
    assert!(checked > 50, "only {checked} vib_compiler paths found: is the reader right?");
    assert!(problems.is_empty(), "other crates naming the compiler's insides:\n{}", problems.join("\n"));
}

// ------------------------------------------------------------------ the rules themselves

/// Each rule, given contents that break it, says so (and accepts the
/// corrected contents): the checks above can fail.
#[test]
fn checks_find_planted_problems() {
    let lib =
        "package P\n  connector C = input Real;\n  partial model Q \"q\"\n  block B\n  // model NotAClass\nend P;\n";
    assert_eq!(library_classes(lib), ["C", "Q", "B"]);

    assert!(!has_contract("use std::fs;\n//! too late\n"));
    assert!(!has_contract("\n//! after a blank line\n"));
    assert!(has_contract("//! In: ... Out: ... Must-not: ...\n"));

    let root_manifest = "[workspace]\nmembers = [\"compiler\", \"runtime\",\n  \"capi\"]\n[package]\n";
    assert_eq!(workspace_members(root_manifest), ["compiler", "runtime", "capi"]);
    assert!(!inherits_workspace_lints("[package]\nname = \"x\"\n"));
    assert!(!inherits_workspace_lints("[lints]\n[dependencies]\nworkspace = true\n"));
    assert!(!inherits_workspace_lints("[lints]\n# workspace = true\n"));
    assert!(inherits_workspace_lints("[package]\n[lints]\nworkspace = true # all of them\n"));

    let rust = "#[no_mangle]\npub extern \"C\" fn vib_a() {}\n#[no_mangle]\n/// docs\npub unsafe extern \"C\" fn vib_b(x: *const u8) {}\nfn vib_c() {}\n";
    assert_eq!(exported_functions(rust), ["vib_a", "vib_b"]);
    let header = "/* vib_b(): only in a comment */\nint vib_a(void);\n// vib_b(void);\nint\nvib_c (int x);\n";
    let declared = declared_functions(header);
    assert!(declared.contains("vib_a") && declared.contains("vib_c") && !declared.contains("vib_b"), "{declared:?}");

    let source = r###"
        // "E0901" in a comment
        /* "E0902" /* nested */ still a comment */
        fn f<'a>(x: &'a str) -> char { let q = '"'; let e = '\''; q }
        let a = "E0001: with \"E0002\" quoted";
        let b = r#"W0003 in a raw "string""#;
        let c = c"E0004";
        let d = "E00051 is no code, nor xE0006";
    "###;
    let found: Vec<String> = string_literals(source).iter().flat_map(|s| codes_in(s)).collect();
    assert_eq!(found, ["E0001", "E0002", "W0003", "E0004"]);
    let language = "## 9. Other\n| E0007 | not here |\n## 10. Diagnostics\n| Code | Meaning |\n|---|---|\n| E0001 | a |\n| W0003 | b |\n### more\n| E0004 | c |\n## 11. Next\n| E0002 | not here |\n";
    assert_eq!(documented_codes(language), BTreeSet::from(["E0001".to_string(), "W0003".into(), "E0004".into()]));

    let emitter = "fn f() { warn(\"W0007\") }\n#[cfg(test)]\nmod tests { fn t() { expect(\"E0008\") } }\n";
    assert_eq!(test_code("compiler/src/x.rs", emitter), "#[cfg(test)]\nmod tests { fn t() { expect(\"E0008\") } }\n");
    assert_eq!(test_code("runtime/src/trust_tests.rs", "x"), "x");
    assert_eq!(test_code("tests/cli.rs", "x"), "x");
    assert_eq!(test_code("compiler/src/x.rs", "no tests"), "");
    let tested = tested_codes(
        [("compiler/src/x.rs".to_string(), emitter.to_string())].into_iter(),
        ["error[E0009]: rendered", "// W0010 in a golden file counts"].into_iter(),
    );
    assert_eq!(
        tested,
        BTreeSet::from(["E0008".to_string(), "E0009".into(), "W0010".into()]),
        "W0007 is emitted, not tested"
    );

    let architecture = "## Module map and the layering rule\n\n| module | may import |\n|---|---|\n| `a` | — |\n\
        | `b` | `a` |\n| `c` | `a`, `b::x` |\n| crate root (`lib.rs`) | every module |\n\ntext\n\n\
        | module | may import from its own stage |\n|---|---|\n| `c::p` | — |\n| `c::q` | `c::p` |\n\n\
        ## Next\n| module | x |\n|---|---|\n| `z` | `y` |\n";
    let map = module_map(architecture);
    assert_eq!(map.stages.iter().map(|r| r.0.as_str()).collect::<Vec<_>>(), ["a", "b", "c"]);
    assert_eq!(map.inside, [("c::p".to_string(), vec![]), ("c::q".to_string(), vec!["c::p".to_string()])]);
    assert!(rows_naming_later_rows(&map.stages).is_empty());
    assert_eq!(rows_naming_later_rows(&[("a".into(), vec!["b".into()]), ("b".into(), vec![])]).len(), 1);
    assert_eq!(module_of("structure/reduced/init.rs"), "structure::reduced::init");
    assert_eq!(module_of("flatten/mod.rs"), "flatten");
    assert_eq!(module_of("lib.rs"), "");
    assert_eq!(expand_use("crate::{a::{b, c}, d}"), ["crate::a::b", "crate::a::c", "crate::d"]);
    let source = "//! use crate::z::X; in a comment\nuse crate::{a::A, b::x::B};\npub(crate) use super::p::P;\n\
        use std::fmt;\nuse flat::F;\nfn f() { let s = \"crate::y\"; crate::b::g(); }\n";
    let children = vec!["c::q::flat".to_string()];
    assert_eq!(named_paths("c::q", source, &children), ["a::A", "b::x::B", "c::p::P", "c::q::flat::F", "b::g"]);
    let modules: Vec<String> = ["", "a", "b", "b::x", "c", "c::p", "c::q"].map(String::from).to_vec();
    assert_eq!(target_module("b::x::B", &modules), Some("b::x"));
    assert_eq!(target_module("VarId", &modules), Some(""));
    assert_eq!(layering_violation(&map, "b", "a"), None);
    assert!(layering_violation(&map, "a", "b").is_some(), "a below b imports b");
    assert_eq!(layering_violation(&map, "c", "b::x"), None);
    assert!(layering_violation(&map, "c", "b").is_some(), "only b::x is allowed");
    assert_eq!(layering_violation(&map, "c::q", "c::p"), None);
    assert!(layering_violation(&map, "c::p", "c::q").is_some(), "inside the stage, against its table");
    assert!(layering_violation(&map, "b", "").is_some(), "the root's re-exports");
    assert_eq!(layering_violation(&map, "", "c::q"), None, "the root imports anything");

    assert_eq!(
        compiler_paths("use vib_compiler::{FlatModel, structure::dae::Dae};\nlet x = vib_compiler::fmt::fmt_num(1.0);"),
        ["FlatModel", "structure::dae::Dae", "fmt::fmt_num"]
    );
    let modules: Vec<String> =
        ["", "fmt", "instantiate", "structure", "structure::dae", "structure::reduced", "structure::reduced::ir"]
            .map(String::from)
            .to_vec();
    assert_eq!(other_crate_violation("FlatModel", &modules), None, "a root re-export");
    assert_eq!(other_crate_violation("fmt::fmt_num", &modules), None);
    assert_eq!(other_crate_violation("structure::reduced::Output", &modules), None);
    assert_eq!(other_crate_violation("structure::SymbolPosition", &modules), None);
    assert!(other_crate_violation("structure::dae::Dae", &modules).is_some(), "a step of structure");
    assert!(other_crate_violation("structure::reduced::ir::Output", &modules).is_some(), "a file of reduced");
    assert!(other_crate_violation("instantiate::eval", &modules).is_some());
    let modules: Vec<String> = ["", "graph", "graph::blt"].map(String::from).to_vec();
    assert_eq!(other_crate_violation("graph::blt::blt", &modules), None, "inside a leaf");
    assert!(discards_proptest_failures("ProptestConfig { cases: 9, failure_persistence: None, ..Default::default() }"));
    assert!(discards_proptest_failures("Config {\n    failure_persistence:\n        None,\n}"));
    assert!(!discards_proptest_failures("ProptestConfig { cases: 9, ..ProptestConfig::default() }"));
    assert!(!discards_proptest_failures(
        "// failure_persistence: None in a comment\nlet s = \"failure_persistence: None\";"
    ));
}
