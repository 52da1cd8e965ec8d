//! The constructs of Modelica 3.6 that parse but that instantiation and
//! flattening do not support yet, each as its E0310 diagnostic.
//!
//! In: an AST node that instantiation or flattening has just met while
//! building the selected model (a class that is never used is never
//! looked at). Out: the E0310 diagnostic that names the construct, pointing
//! at where it is written; `None` when the node is supported. Must not:
//! decide what to do after the error (the caller does: skip the element,
//! or instantiate it as declared), or report anything but E0310.
//!
//! One function per kind of node, so that supporting a construct means
//! deleting its case here and handling it in the caller (conditional
//! components went that way: `Instantiator::condition_holds`).

use crate::diagnostic::{Diagnostic, Span};
use crate::syntax::ast::*;

fn not_yet(what: &str, at: Span, label: &str) -> Diagnostic {
    Diagnostic::error("E0310", format!("{what} not supported yet")).at(at, label.to_string())
}

/// The sections of a class's composition that are not supported:
/// `external` (algorithm sections are flattened, and counted by the
/// balance check).
pub fn composition(comp: &Composition) -> Vec<Diagnostic> {
    let mut out = Vec::new();
    if let Some(x) = &comp.external {
        out.push(not_yet("`external` function bodies are", x.span, "external clause"));
    }
    out
}

/// `break x` and `break connect(a, b)` in an `extends` modifier.
pub fn extends_clause(x: &Extends) -> Vec<Diagnostic> {
    x.breaks
        .iter()
        .map(|b| not_yet("`break` in an `extends` modifier (selective model extension) is", b.span, "break"))
        .collect()
}

/// Prefixes of a component declaration (`replaceable`, `redeclare`,
/// `inner` and `outer` are supported: `replace.rs`, `inner_outer.rs`).
pub fn component(c: &Component) -> Vec<Diagnostic> {
    let mut out = Vec::new();
    if c.prefixes.stream {
        out.push(not_yet("`stream` variables are", c.name.span, "declared `stream` here"));
    }
    out
}

/// The kind of class a component is declared with (or the model to
/// compile): functions, `operator`s, `operator record`s and `expandable
/// connector`s are not supported as instances.
pub fn class_kind(def: &ClassDef, full_name: &str, used_at: Span) -> Option<Diagnostic> {
    let what = match def.kind {
        ClassKind::Function | ClassKind::OperatorFunction => "functions as component types are",
        ClassKind::Operator => "`operator` classes are",
        ClassKind::OperatorRecord => "`operator record`s are",
        ClassKind::ExpandableConnector => "`expandable connector`s are",
        _ => return None,
    };
    Some(
        not_yet(what, used_at, &format!("`{full_name}` is {}", article_kind(def.kind)))
            .also(def.name.span, "defined here"),
    )
}

fn article_kind(k: ClassKind) -> String {
    let w = k.keyword();
    if w.starts_with(['a', 'e', 'i', 'o', 'u']) {
        format!("an {w}")
    } else {
        format!("a {w}")
    }
}

/// A class body that cannot be the type of a component or a base class:
/// enumerations and `der(...)` classes (and a `class extends` compiled
/// as the model itself).
pub fn class_body(def: &ClassDef, full_name: &str, used_at: Span) -> Option<Diagnostic> {
    let what = match def.body {
        ClassBody::Enumeration { .. } => "enumeration(:) (an enumeration without literals) is",
        ClassBody::Der { .. } => "`der(...)` function classes are",
        ClassBody::Extends(_) => "`class extends` (extending an inherited replaceable class) is",
        ClassBody::Long(_) | ClassBody::Short(_) => return None,
    };
    let mut d = not_yet(what, used_at, &format!("`{full_name}` used here")).also(def.name.span, "defined here");
    if let ClassBody::Enumeration { .. } = def.body {
        d = d.hint("list the literals: `enumeration(a, b, c)`");
    }
    Some(d)
}

/// An expression that parses but has no value in vibc yet; `None` for the
/// supported kinds.
pub fn expression(e: &Expr) -> Option<Diagnostic> {
    let d = match &e.kind {
        ExprKind::FunctionPartial { .. } => not_yet("function partial application is", e.span, "function argument"),
        ExprKind::Index { .. } => not_yet("subscripts on a parenthesized expression are", e.span, "subscripted"),
        ExprKind::Break => not_yet("`break` as a modifier value is", e.span, "break"),
        _ => return None,
    };
    Some(d)
}
