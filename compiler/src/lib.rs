//! vib-compiler: the equation compiler of vibc.
//!
//! In: the bytes of a `.vib` or `.mo` model file, or the name of a class of
//! a Modelica library (plus the library path, the embedded vibc library and
//! command-line overrides). Out: a [`Compilation`] holding every
//! diagnostic and, when the front end succeeded, the [`FlatModel`]: scalar
//! variables and equations, each equation with its origin.
//!
//! The pipeline is a chain of stages, each with one input and one output IR:
//! `syntax` (text → AST), `library` (where classes are stored on disk),
//! `instantiate` (AST → instance tree, loading library files lazily), `flatten`
//! (instance tree → flat model, with the balance check), and `structure`
//! (flat model → alias elimination → Pantelides → dummy derivatives → BLT →
//! [`ReducedSystem`], the index-1 DAE for the runtime),
//! built on the expression core in `symbolic` and the graph algorithms
//! (matching, BLT, tearing) in `graph`. This crate must not print,
//! exit or panic on any input: problems are [`Diagnostic`]s, rendered by the
//! command-line layer.

#![forbid(unsafe_code)]

pub mod arith;
pub mod builtins;
pub mod diagnostic;
pub mod flatten;
pub mod fmt;
pub mod function;
pub mod graph;
pub mod instantiate;
pub mod library;
pub mod stdlib;
pub mod structure;
pub mod symbolic;
pub mod syntax;
pub mod value;

// Short paths to the IRs and the names other crates use most (the modules
// stay public, so the long paths work too). Inside this crate the stages
// import from the defining module, never from here (ARCHITECTURE.md,
// "Module map and the layering rule").
pub use builtins::Func;
pub use diagnostic::{Diagnostic, SourceMap};
pub use flatten::flat::{
    Causality, FExpr, FlatEnumeration, FlatModel, FlatObject, FlatVar, Origin, OriginKind, ScalarType, VarId,
    Variability,
};
pub use structure::reduced::{
    reduce_model, reduce_model_dropping_equations, reductions_on_this_thread, Discrete, Output, ReducedSystem, Unknown,
    WhenAction,
};
pub use structure::{Positions, SymbolPosition};
pub use symbolic::{ExprId, ExprPool, Node, Sym};
/// A value of the function interpreter (arguments and results of calls, external ones too).
pub use value::Value;

pub use instantiate::classes::LoadStats;
pub use library::LibraryPath;

use diagnostic::{did_you_mean, FileId, Span};
use instantiate::classes::{ClassId, Classes, Store};
use instantiate::modification::{Binding, Mod, ModItem};
use instantiate::{InstId, InstKind, InstanceTree};
use syntax::ast::{self, ClassKind};

/// What to compile, beyond the file itself.
#[derive(Clone, Debug, Default)]
pub struct Options {
    /// The class to compile (`--model`); default: the last top-level class
    /// of the file that is not a package.
    pub model: Option<String>,
    /// `--set name=value` overrides, as written.
    pub overrides: Vec<String>,
    /// Where Modelica libraries are found (`--lib`, `MODELICAPATH`); the
    /// caller reads the environment, the compiler does not.
    pub library_path: LibraryPath,
}

/// The result of compiling one file.
pub struct Compilation {
    pub sources: SourceMap,
    pub diagnostics: Vec<Diagnostic>,
    /// The flat model, when instantiation and flattening produced one
    /// without errors.
    pub model: Option<FlatModel>,
    /// The flat model also passed the balance check.
    pub balanced: bool,
    /// Wall time of each stage, in pipeline order.
    pub timings: Vec<(&'static str, std::time::Duration)>,
    /// How many files were read and parsed (the user's, and those of the
    /// libraries that lookups needed).
    pub loaded: LoadStats,
}

impl Compilation {
    pub fn has_errors(&self) -> bool {
        self.diagnostics.iter().any(|d| d.is_error())
    }

    /// A compilation that stopped before the front end ran.
    fn failed(sources: SourceMap, diagnostics: Vec<Diagnostic>) -> Compilation {
        Compilation {
            sources,
            diagnostics,
            model: None,
            balanced: false,
            timings: Vec::new(),
            loaded: LoadStats::default(),
        }
    }
}

/// Reads and compiles a file. A missing or unreadable file is a diagnostic.
/// A `.mo` file inside a library (its folder holds a `package.mo`, and so
/// on up) is compiled as the class it defines, with its library loaded from
/// the folder above the library's top (as other Modelica tools do).
pub fn compile_path(path: &std::path::Path, opts: &Options) -> Compilation {
    if path.extension().is_some_and(|e| e == "mo") {
        if let Some((root, class)) = library::library_root_of(path) {
            let mut opts = opts.clone();
            opts.library_path.prepend_root(root);
            let model = opts.model.take().unwrap_or(class);
            return compile_class(&model, &opts);
        }
    }
    match std::fs::read(path) {
        Ok(bytes) => compile_bytes(&path.display().to_string(), &bytes, opts),
        Err(e) => {
            let why = match e.kind() {
                std::io::ErrorKind::NotFound => "no such file".to_string(),
                std::io::ErrorKind::PermissionDenied => "permission denied".to_string(),
                _ if path.is_dir() => "is a directory".to_string(),
                _ => e.to_string(),
            };
            let d = Diagnostic::error("E0001", format!("cannot read `{}`: {why}", path.display()))
                .hint("give the path of a `.vib` model file, or the full name of a class of a library on MODELICAPATH");
            Compilation::failed(SourceMap::new(), vec![d])
        }
    }
}

/// Compiles a class of a library on the library path by its full name
/// (`Modelica.Mechanics.Rotational.Examples.First`); no user file.
pub fn compile_class(name: &str, opts: &Options) -> Compilation {
    let opts = Options { model: Some(name.to_string()), ..opts.clone() };
    on_compiler_stack(name, || compile_with(SourceMap::new(), None, &opts))
}

/// Stack for the compiler's thread: the stages recurse on nesting depth,
/// which the parser bounds (see [`syntax::MAX_NESTING`]); this leaves
/// ample room for the deepest input that passes those bounds.
pub const COMPILER_STACK: usize = 512 << 20;

thread_local! {
    /// The stack this thread was declared to have ([`declare_stack`]);
    /// 0 if nobody said.
    static DECLARED_STACK: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

/// Declares that the calling thread was started with at least `bytes` of
/// stack (`std::thread::Builder::stack_size`). A compilation on a thread
/// with [`COMPILER_STACK`] or more runs on it, instead of on a thread of
/// its own: a short run (a small model's whole process) then starts one
/// thread less. Declaring more than the thread has defeats the guard
/// against deeply nested input.
pub fn declare_stack(bytes: usize) {
    DECLARED_STACK.with(|s| s.set(bytes));
}

/// Runs `f` on a thread with a large stack (this one, if it was declared
/// large enough, else a thread of its own), so that deeply nested input
/// cannot overflow the caller's stack.
fn on_compiler_stack(name: &str, f: impl FnOnce() -> Compilation + Send) -> Compilation {
    if DECLARED_STACK.with(|s| s.get()) >= COMPILER_STACK {
        return f();
    }
    std::thread::scope(|s| {
        let worker = std::thread::Builder::new().stack_size(COMPILER_STACK).spawn_scoped(s, f);
        match worker {
            Ok(handle) => match handle.join() {
                Ok(c) => c,
                Err(_) => internal_error(name),
            },
            // No thread available: the caller's stack is all there is.
            Err(_) => internal_error(name),
        }
    })
}

/// Compiles the bytes of a file named `name`, on a thread with a large
/// stack.
pub fn compile_bytes(name: &str, bytes: &[u8], opts: &Options) -> Compilation {
    on_compiler_stack(name, || compile_bytes_here(name, bytes, opts))
}

fn internal_error(name: &str) -> Compilation {
    let d = Diagnostic::error("E9999", format!("internal compiler error while compiling `{name}`"))
        .hint("this is a bug in vibc; please report it together with the model");
    Compilation::failed(SourceMap::new(), vec![d])
}

fn compile_bytes_here(name: &str, bytes: &[u8], opts: &Options) -> Compilation {
    let mut sources = SourceMap::new();
    let text = match std::str::from_utf8(bytes) {
        Ok(t) => t.to_string(),
        Err(e) => {
            let lossy = String::from_utf8_lossy(bytes).into_owned();
            let at = e.valid_up_to();
            let file = sources.add(name, lossy);
            let binary = bytes.iter().take(4096).any(|b| *b == 0);
            let d = if binary {
                // Do not echo binary bytes to the terminal: say where, without the line.
                let location = sources.location(Span::new(file, at, at + 1));
                Diagnostic::error(
                    "E0002",
                    format!("`{name}` is not UTF-8 text: invalid byte 0x{:02x} at {location}", bytes[at]),
                )
                .hint("this looks like a binary file; give a `.vib` text file")
            } else {
                Diagnostic::error("E0002", format!("`{name}` is not UTF-8 text"))
                    .at(Span::new(file, at, at + 1), format!("invalid byte 0x{:02x}", bytes[at]))
                    .hint("save the file as UTF-8")
            };
            return Compilation::failed(sources, vec![d]);
        }
    };
    let file = sources.add(name, text);
    compile_with(sources, Some(file), opts)
}

/// Compiles a source already in `sources` (as file `file`).
pub fn compile_source(sources: SourceMap, file: FileId, opts: &Options) -> Compilation {
    compile_with(sources, Some(file), opts)
}

/// The front end: the user's file (if any) and the libraries its names
/// need, to a checked flat model.
fn compile_with(mut sources: SourceMap, user_file: Option<FileId>, opts: &Options) -> Compilation {
    let mut diags = Vec::new();
    let mut clock = Stopwatch::new();
    let user = user_file.map(|f| syntax::parse(f, &sources.get(f).text, &mut diags));
    let user_has_syntax_errors = !diags.is_empty();
    let (set_file, overrides) = parse_overrides(&mut sources, &opts.overrides, &mut diags);

    if let (Some(file), Some(user)) = (user_file, &user) {
        if user.classes.is_empty() && !user_has_syntax_errors {
            let text = &sources.get(file).text;
            let what = if text.trim().is_empty() { "is empty" } else { "contains no class definition" };
            diags.push(
                Diagnostic::error("E0003", format!("`{}` {what}", sources.get(file).name))
                    .at(Span::new(file, 0, 0), "expected a model here")
                    .hint("a model file defines a class: `model Name ... end Name;`"),
            );
            return Compilation::failed(sources, diags);
        }
    }

    for lib in &opts.library_path.missing {
        diags.push(
            Diagnostic::error("E0214", format!("--lib `{}`: no such file or folder", lib.display()))
                .hint("give a library folder (with a package.mo), a .mo file, or a folder of libraries"),
        );
    }
    let user_bytes = user_file.map(|f| sources.get(f).text.len());
    let store = Store::default();
    let mut classes = Classes::new(&store, sources, opts.library_path.clone());
    let user = match (user_file, user) {
        (Some(file), Some(def)) => {
            classes.count_parsed(user_bytes.unwrap_or(0));
            Some(classes.add_user_file(file, def))
        }
        _ => None,
    };
    classes.check_imports(&mut diags);
    classes.drain_diagnostics(&mut diags);
    clock.lap("parse");

    let done = |classes: &Classes<'_>, diags: Vec<Diagnostic>, laps| {
        let (sources, loaded) = classes.finish();
        Compilation { sources, diagnostics: diags, model: None, balanced: false, timings: laps, loaded }
    };
    let root = select_model(&classes, user, opts, user_has_syntax_errors, &mut diags);
    classes.drain_diagnostics(&mut diags);
    let Some(root) = root else { return done(&classes, diags, clock.laps) };
    if classes.def(root).partial {
        let def = classes.def(root);
        diags.push(
            Diagnostic::error(
                "E0209",
                format!("`{}` is partial and cannot be compiled as a model", classes.full_name(root)),
            )
            .at(def.name.span, "partial class")
            .hint("compile a model that extends it, with --model"),
        );
        return done(&classes, diags, clock.laps);
    }

    let (mut tree, eval) =
        instantiate::instantiate(&classes, root, |root_inst, _| overrides_mod(&overrides, root_inst), &mut diags);
    check_overrides(&tree, &overrides, set_file, &mut diags);
    classes.drain_diagnostics(&mut diags);
    clock.lap("instantiate");
    let model = flatten::flatten(&mut tree, &classes, eval, &mut diags);
    classes.drain_diagnostics(&mut diags);
    clock.lap("flatten");
    let front_end_ok = !diags.iter().any(|d| d.is_error());
    let balanced = front_end_ok && flatten::balance::check_balance(&model, classes.def(root).name.span, &mut diags);
    clock.lap("balance");
    drop(tree);
    let model = if front_end_ok { Some(model) } else { None };
    let (sources, loaded) = classes.finish();
    Compilation { sources, diagnostics: dedup(diags), model, balanced, timings: clock.laps, loaded }
}

/// Drops repeats of a diagnostic (same code, message and place): a
/// library class used by many components would otherwise report the same
/// problem once per component.
fn dedup(diags: Vec<Diagnostic>) -> Vec<Diagnostic> {
    let mut seen = std::collections::HashSet::new();
    diags.into_iter().filter(|d| seen.insert((d.code, d.message.clone(), d.labels.first().map(|l| l.span)))).collect()
}

/// Measures the stages for `vibc --timings`.
struct Stopwatch {
    last: std::time::Instant,
    laps: Vec<(&'static str, std::time::Duration)>,
}

impl Stopwatch {
    fn new() -> Stopwatch {
        Stopwatch { last: std::time::Instant::now(), laps: Vec::new() }
    }
    fn lap(&mut self, stage: &'static str) {
        let now = std::time::Instant::now();
        self.laps.push((stage, now - self.last));
        self.last = now;
    }
}

/// The class to compile: `--model Name` (a class of the file, or the full
/// name of a library class), or the last top-level class of the file that
/// is not a package.
fn select_model(
    classes: &Classes<'_>,
    user: Option<&ast::StoredDefinition>,
    opts: &Options,
    syntax_errors: bool,
    diags: &mut Vec<Diagnostic>,
) -> Option<ClassId> {
    if let Some(wanted) = &opts.model {
        let parts: Vec<ast::Ident> =
            wanted.split('.').map(|p| ast::Ident { name: p.to_string(), span: Span::new(FileId(0), 0, 0) }).collect();
        let name = ast::Name { span: Span::new(FileId(0), 0, 0), parts, global: false };
        if let Some(c) = classes.global(&name) {
            if classes.def(c).kind == ClassKind::Package {
                diags.push(Diagnostic::error(
                    "E0208",
                    format!("`{wanted}` is a package; choose a model in it with --model {wanted}.Name"),
                ));
                return None;
            }
            return Some(c);
        }
        let all = classes.user_class_names();
        let mut d = Diagnostic::error(
            "E0208",
            if user.is_some() {
                format!("--model: there is no class `{wanted}`")
            } else {
                format!("there is no class `{wanted}`")
            },
        );
        let first = &name.parts[0].name;
        if let Some(b) = did_you_mean(wanted, all.iter().map(|s| s.as_str())) {
            d = d.hint(format!("did you mean `{b}`?"));
        } else if classes.user_root(first).is_none() {
            // A library class: say what is missing, and how to load it.
            if let Err(lookup) = classes.lookup(None, &name) {
                if let Some(h) = lookup.hint {
                    d = d.hint(h);
                }
            }
        } else if !all.is_empty() {
            d = d.note(format!("classes in the file: {}", all.join(", ")));
        }
        diags.push(d);
        return None;
    }
    let user = user?;
    let last = user.classes.iter().rev().find(|c| c.kind != ClassKind::Package);
    match last {
        Some(c) => classes.user_root(&c.name.name),
        // The classes that failed to parse were reported already.
        None if syntax_errors => None,
        None => {
            let models: Vec<String> = user
                .classes
                .iter()
                .filter_map(|c| classes.user_root(&c.name.name))
                .flat_map(|c| user_models(classes, c))
                .collect();
            let span = user.classes.first().map(|c| c.name.span);
            let mut d = Diagnostic::error("E0208", "the file defines only packages; which model should be compiled?")
                .hint(match models.first() {
                    Some(m) => format!("choose one with --model, e.g. `--model {m}`"),
                    None => "add a model: `model Name ... end Name;`".to_string(),
                });
            if models.len() > 1 {
                d = d.note(format!("models in the file: {}", models.join(", ")));
            }
            if let Some(s) = span {
                d = d.at(s, "package");
            }
            diags.push(d);
            None
        }
    }
}

/// The classes that are not packages in a user class, itself included,
/// by full name, in declaration order.
fn user_models(classes: &Classes<'_>, c: ClassId) -> Vec<String> {
    let mut out = Vec::new();
    if classes.def(c).kind != ClassKind::Package {
        out.push(classes.full_name(c).to_string());
    }
    for n in classes.nested_names(c) {
        let name = ast::Name {
            span: Span::new(FileId(0), 0, 0),
            parts: vec![ast::Ident { name: n, span: Span::new(FileId(0), 0, 0) }],
            global: false,
        };
        if let Ok(instantiate::classes::ClassRef::Class(k)) = classes.lookup(Some(c), &name) {
            out.extend(user_models(classes, k));
        }
    }
    out
}

/// A parsed `--set name=value`.
struct Override {
    name: ast::Name,
    value: ast::Expr,
}

/// Parses the overrides into a pseudo-file named `--set`, one per line, so
/// that errors about them point at what the user typed.
fn parse_overrides(
    sources: &mut SourceMap,
    raw: &[String],
    diags: &mut Vec<Diagnostic>,
) -> (Option<FileId>, Vec<Override>) {
    if raw.is_empty() {
        return (None, Vec::new());
    }
    let text = raw.iter().map(|s| s.replace('\n', " ")).collect::<Vec<_>>().join("\n");
    let file = sources.add("--set", text.clone());
    let mut out = Vec::new();
    let mut offset = 0;
    for line in text.split('\n') {
        let start = offset;
        offset += line.len() + 1;
        let Some(eq) = line.find('=') else {
            diags.push(
                Diagnostic::error("E0309", format!("--set `{line}`: expected `name=value`"))
                    .at(Span::new(file, start, start + line.len()), "no `=`")
                    .hint("for example `--set spring.c=2000`"),
            );
            continue;
        };
        let name = syntax::parse_set_name(file, &text, start, start + eq, diags);
        let value = syntax::parse_set_value(file, &text, start + eq + 1, start + line.len(), diags);
        if let (Some(name), Some(value)) = (name, value) {
            out.push(Override { name, value });
        }
    }
    (Some(file), out)
}

/// The overrides as a modifier of the simulated model.
fn overrides_mod(overrides: &[Override], root: InstId) -> Mod<'_> {
    let mut top = Mod::default();
    for o in overrides {
        let mut m = Mod {
            binding: Some(Binding { expr: &o.value, scope: root, select: Vec::new(), is_final: false }),
            items: Vec::new(),
        };
        for part in o.name.parts[1..].iter().rev() {
            m = Mod {
                binding: None,
                items: vec![ModItem {
                    name: part,
                    each: false,
                    is_final: false,
                    span: o.name.span,
                    m,
                    redeclare: None,
                }],
            };
        }
        let item =
            ModItem { name: &o.name.parts[0], each: false, is_final: false, span: o.name.span, m, redeclare: None };
        // Later overrides of the same name win.
        top = instantiate::modification::merge(Mod { binding: None, items: vec![item] }, top, &mut Vec::new());
    }
    top
}

/// `--set` may change parameters (or attributes such as `x.start`), not
/// bind variables.
fn check_overrides(
    tree: &InstanceTree<'_>,
    overrides: &[Override],
    set_file: Option<FileId>,
    diags: &mut Vec<Diagnostic>,
) {
    let Some(_) = set_file else { return };
    for o in overrides {
        let mut node = tree.root;
        let mut attribute = false;
        for part in &o.name.parts {
            match instantiate::child_by_name(&tree.nodes, node, &part.name) {
                Some(c) => node = c,
                None => {
                    attribute = matches!(tree.node(node).kind, InstKind::Scalar { .. });
                    break;
                }
            }
        }
        let n = tree.node(node);
        if attribute {
            continue;
        }
        if let InstKind::Scalar { .. } = n.kind {
            if !matches!(n.prefixes.variability, ast::Variability::Parameter | ast::Variability::Constant) {
                diags.push(
                    Diagnostic::error(
                        "E0309",
                        format!("--set `{}`: `{}` is a variable, not a parameter", o.name.dotted(), tree.path(node)),
                    )
                    .at(o.name.span, "not a parameter")
                    .hint(format!("to change its initial value, use `--set {}.start=...`", tree.path(node))),
                );
            }
        }
    }
}

#[cfg(test)]
mod tests;
