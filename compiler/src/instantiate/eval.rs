//! Compile-time evaluation of parameter expressions, and resolution of
//! component references in the instance tree (shared with `flatten`).
//!
//! Parameter values are memoized per instance; a parameter whose binding
//! refers back to itself is reported as a cycle, never looped on.

use super::classes::{Builtin, ClassId, ClassRef, Classes, BUILTIN_ENUMERATIONS};
use super::modification::Step;
use super::{child_by_name, InstId, InstKind, Instance};
pub use crate::arith::{article, bin_sym, elementwise_base};
use crate::arith::{binary, unary};
use crate::diagnostic::{did_you_mean, Diagnostic, Span};
use crate::syntax::ast::*;
use crate::value::{EnumValue, Tree, Value};
use std::collections::HashMap;

#[derive(Debug)]
pub enum EvalError {
    /// A real problem, to be reported.
    Diag(Diagnostic),
    /// The expression depends on a variable, so it has no compile-time
    /// value; whether that is an error depends on the context.
    NotParameter { name: String, span: Span },
    /// Depends on something whose error was already reported.
    Silent,
    /// Depends on a call of an external (C) function, whose value vibc
    /// cannot compute yet: known only when the model runs.
    External { function: String, span: Span },
}

impl EvalError {
    /// The diagnostic for a value that needs an external function where
    /// it must be known now.
    pub fn external_needed(function: &str, span: Span) -> Diagnostic {
        Diagnostic::error(
            "E0310",
            format!("this needs the value of the external function `{function}`, which vibc does not call yet"),
        )
        .at(span, "calls external C code")
        .hint("external C functions and tables come with issue 17; `vibc check` counts such models")
    }
}

impl From<Diagnostic> for EvalError {
    fn from(d: Diagnostic) -> Self {
        EvalError::Diag(d)
    }
}

type R<T> = Result<T, EvalError>;

/// A `for` loop variable in scope.
pub type Env<'e> = [(&'e str, i64)];

/// What a component reference denotes.
#[derive(Clone, Debug, PartialEq)]
pub enum Target {
    Node(InstId),
    LoopVar(i64),
    Time,
    Constant(f64),
    /// A constant declared in a class (a package constant such as
    /// `Modelica.Constants.g_n`, or one of an enclosing package).
    Value(Value),
    /// Points into a component whose type had an error.
    Unresolved,
}

/// What an evaluation reads: the class table and the instances built so
/// far (all of them once the tree is complete).
#[derive(Clone, Copy)]
pub struct Ctx<'t, 'a> {
    pub classes: &'t Classes<'a>,
    pub nodes: &'t [Instance<'a>],
}

impl<'a> super::InstanceTree<'a> {
    /// The tree with its class table, as the evaluator reads them.
    pub fn ctx<'t>(&'t self, classes: &'t Classes<'a>) -> Ctx<'t, 'a> {
        Ctx { classes, nodes: &self.nodes }
    }
}

/// The answers of the virtual connection graph of overdetermined
/// connectors, which `flatten::overdetermined` builds, for the evaluator.
#[derive(Debug, Default)]
pub struct GraphAnswers {
    /// The root chosen for each connected part of the graph.
    pub roots: std::collections::HashSet<InstId>,
    /// Distance from the root along the spanning tree.
    pub depth: HashMap<InstId, usize>,
    /// The other end of the one `Connections.branch(a, b)` each node is
    /// in (none when it is in none, or in several).
    pub partner: HashMap<InstId, Option<InstId>>,
}

/// The names that ask the graph.
pub fn asks_graph(name: &str) -> bool {
    matches!(name, "Connections.isRoot" | "Connections.rooted" | "rooted")
}

#[derive(Default)]
pub struct Evaluator {
    /// The answers of the virtual connection graph, once flattening has
    /// built it (`Connections.isRoot`, `Connections.rooted`).
    pub graph: Option<GraphAnswers>,
    memo: HashMap<InstId, Value>,
    active: Vec<InstId>,
    /// Parameters whose evaluation failed and was reported: asking again
    /// returns `Silent`, so that one mistake gives one error.
    failed: std::collections::HashSet<InstId>,
    /// When false, parameter reads are not recorded as structural (the
    /// flattener turns it off to compute parameter values and start values).
    pub not_structural: bool,
    /// Parameters whose value shaped the model (array sizes, `for` ranges,
    /// `if`-equation conditions, asserts, folded array constructors, the
    /// `fixed` and `stateSelect` attributes): changing one means compiling
    /// again. Direct reads only; the flattener closes the set over bindings.
    pub structural: std::collections::HashSet<InstId>,
    /// Values of constants declared in classes, by (class, name).
    class_constants: HashMap<(ClassId, String), Value>,
    /// The class an equation being flattened was written in (a base class
    /// of the instance's, for an inherited equation): names in it are
    /// looked up there. `None`: the class of the instance.
    pub lexical: Option<ClassId>,
    /// `cardinality(c)`: the number of `connect`s naming each connector,
    /// once the flattener has counted them (`None` before: during
    /// instantiation, where `cardinality` is not available).
    pub cardinality: Option<HashMap<InstId, i64>>,
    /// The flattener is counting connections: `cardinality` is not known
    /// yet, so an expression reading it cannot be decided.
    pub counting_connections: bool,
    /// Class constants being evaluated (to report cycles), innermost last;
    /// while one is, names are looked up in its class, not in instances.
    class_scope: Vec<(ClassId, String)>,
    /// The functions called so far, built on first use
    /// (`instantiate::functions`).
    pub functions: crate::function::FunctionTable,
    pub(super) fn_ids: HashMap<ClassId, crate::function::FnId>,
    pub(super) fn_failed: std::collections::HashSet<ClassId>,
    /// The sizes `end` stands for in the subscripts being evaluated,
    /// innermost last.
    ends: Vec<i64>,
    /// Warnings of compile-time calls (a function's `assert` at level
    /// warning), for the caller to report.
    pub warnings: Vec<Diagnostic>,
    /// The classes redeclared in the instance tree, which lookups of
    /// class names (`Medium.T`) see.
    pub redeclared: super::redeclare::Redeclared,
}

impl Evaluator {
    /// Resolves `cref` as seen from instance `scope`.
    pub fn resolve(&mut self, cx: Ctx<'_, '_>, cref: &ComponentRef, scope: InstId, env: &Env<'_>) -> R<Target> {
        let first = &cref.parts[0];
        let n = &first.ident.name;
        if cref.global {
            // `.A.b` names nothing in the instance tree: only the top-level
            // names (`.Modelica.Constants.pi`) are left.
            return self.builtin_name(cx.nodes, cref, scope, env);
        }
        if cref.parts.len() == 1 && first.subscripts.is_empty() {
            if let Some((_, v)) = env.iter().rev().find(|(name, _)| name == n) {
                return Ok(Target::LoopVar(*v));
            }
        }
        if let Some((class, _)) = self.class_scope.last().cloned() {
            return self.class_name_target(cx, Some(class), cref, scope, env);
        }
        let Some(mut node) = child_by_name(cx.nodes, scope, n) else {
            let lexical = self.lexical_of(cx.nodes, scope);
            return self.class_name_target(cx, lexical, cref, scope, env);
        };
        for (k, part) in cref.parts.iter().enumerate() {
            if k > 0 {
                let here = &cx.nodes[node.0 as usize];
                match &here.kind {
                    InstKind::Error | InstKind::Outer { .. } => return Ok(Target::Unresolved),
                    InstKind::Model { .. } => match child_by_name(cx.nodes, node, &part.ident.name) {
                        Some(c) => node = c,
                        None => {
                            let names: Vec<&str> =
                                here.children.iter().map(|c| cx.nodes[c.0 as usize].name.as_str()).collect();
                            let mut d = Diagnostic::error(
                                "E0202",
                                format!("`{}` has no element `{}`", super::path(cx.nodes, node), part.ident.name),
                            )
                            .at(part.ident.span, "unknown element");
                            if let Some(b) = did_you_mean(&part.ident.name, names.iter().copied()) {
                                d = d.hint(format!("did you mean `{}.{b}`?", super::path(cx.nodes, node)));
                            }
                            return Err(d.into());
                        }
                    },
                    InstKind::Array { .. } => {
                        return Err(Diagnostic::error(
                            "E0306",
                            format!("`{}` is an array; select an element first", super::path(cx.nodes, node)),
                        )
                        .at(part.ident.span, "element of an array")
                        .hint(format!("write `{}[i].{}`", here.name, part.ident.name))
                        .into())
                    }
                    InstKind::Scalar { ty, .. } => {
                        return Err(Diagnostic::error(
                            "E0202",
                            format!(
                                "`{}` is a {} and has no element `{}`",
                                super::path(cx.nodes, node),
                                ty.name(),
                                part.ident.name
                            ),
                        )
                        .at(part.ident.span, "unknown element")
                        .into())
                    }
                }
            }
            for sub in &part.subscripts {
                node = self.index(cx, node, sub, scope, env)?;
            }
        }
        Ok(Target::Node(node))
    }

    fn index(&mut self, cx: Ctx<'_, '_>, node: InstId, sub: &Subscript, scope: InstId, env: &Env<'_>) -> R<InstId> {
        let here = &cx.nodes[node.0 as usize];
        let Subscript::Expr(e) = sub else {
            let Subscript::Colon(sp) = sub else { unreachable!() };
            return Err(Diagnostic::error("E0310", "slices `[:]` are not supported yet")
                .at(*sp, "slice")
                .hint("use a `for` loop over the elements")
                .into());
        };
        let len = match here.kind {
            InstKind::Array { len, .. } => len,
            InstKind::Error => return Err(EvalError::Silent),
            _ => {
                return Err(Diagnostic::error("E0306", format!("`{}` is not an array", super::path(cx.nodes, node)))
                    .at(e.span, "cannot index a scalar")
                    .into())
            }
        };
        let i = match self.index_value(cx, e, len, scope, env)? {
            IndexValue::One(i) => i,
            IndexValue::Many(_) => {
                return Err(Diagnostic::error("E0306", "array index must be an Integer, found an array")
                    .at(e.span, "several indices")
                    .into())
            }
        };
        if i < 1 || i as usize > len {
            return Err(Diagnostic::error(
                "E0303",
                format!("index {i} is out of range for `{}` of size {len}", super::path(cx.nodes, node)),
            )
            .at(e.span, format!("valid indices are 1 to {len}"))
            .also(here.span, format!("`{}` declared here", here.name))
            .into());
        }
        Ok(here.children[i as usize - 1])
    }

    /// The value of subscript `x` of a dimension of size `size` (which
    /// `end` in it stands for): one index, or several (a range, an array
    /// of indices); not yet checked against the size.
    fn index_value(&mut self, cx: Ctx<'_, '_>, x: &Expr, size: usize, scope: InstId, env: &Env<'_>) -> R<IndexValue> {
        self.ends.push(size as i64);
        let r = self.eval(cx, x, scope, env);
        self.ends.pop();
        let integer = |v: &Value| match v {
            Value::Int(i) => Some(*i),
            Value::Real(r) if r.fract() == 0.0 && r.abs() < 9.0e15 => Some(*r as i64),
            _ => None,
        };
        match r {
            Ok(Value::Array(items)) => match items.iter().map(integer).collect::<Option<Vec<i64>>>() {
                Some(is) => Ok(IndexValue::Many(is)),
                None => Err(Diagnostic::error("E0306", "indices must be Integers").at(x.span, "not an Integer").into()),
            },
            Ok(v) => match integer(&v) {
                Some(i) => Ok(IndexValue::One(i)),
                None => {
                    Err(Diagnostic::error("E0306", format!("array index must be an Integer, found {}", v.type_name()))
                        .at(x.span, "not an Integer")
                        .into())
                }
            },
            Err(EvalError::NotParameter { name, span }) => {
                Err(Diagnostic::error("E0305", "array index must be a parameter expression or loop variable")
                    .at(x.span, "index depends on a variable")
                    .also(span, format!("`{name}` varies in time"))
                    .into())
            }
            Err(other) => Err(other),
        }
    }

    /// A reference with slices (`m[:, 1]`, `x[2:3]`): the array instance
    /// it slices (its last part, without subscripts) and what each
    /// subscript selects.
    pub fn sliced(
        &mut self,
        cx: Ctx<'_, '_>,
        cref: &ComponentRef,
        scope: InstId,
        env: &Env<'_>,
    ) -> R<(InstId, Vec<Slice>)> {
        let (last, init) = cref.parts.split_last().expect("a reference has a part");
        if init.iter().any(|p| p.subscripts.iter().any(is_slice)) {
            return Err(Diagnostic::error("E0310", "slices of components (`a[:].b`) are not supported yet")
                .at(cref.span, "slice before an element")
                .hint("use a `for` loop over the components")
                .into());
        }
        let mut base = cref.clone();
        base.parts.last_mut().expect("a part").subscripts.clear();
        let Target::Node(id) = self.resolve(cx, &base, scope, env)? else {
            return Err(Diagnostic::error("E0306", "only arrays of the model can be sliced")
                .at(cref.span, "not an array component")
                .into());
        };
        let shape = node_shape(cx.nodes, id);
        if last.subscripts.len() > shape.len() {
            return Err(Diagnostic::error(
                "E0306",
                format!("{} subscripts for an array of {} dimension(s)", last.subscripts.len(), shape.len()),
            )
            .at(cref.span, "too many subscripts")
            .into());
        }
        let mut subs = Vec::with_capacity(last.subscripts.len());
        for (k, sub) in last.subscripts.iter().enumerate() {
            let n = shape[k];
            subs.push(match sub {
                Subscript::Colon(_) => Slice::All,
                Subscript::Expr(x) => {
                    let check = |i: i64| -> R<usize> {
                        if i < 1 || i as usize > n {
                            return Err(Diagnostic::error("E0303", format!("index {i} is out of range 1 to {n}"))
                                .at(x.span, format!("dimension {} has size {n}", k + 1))
                                .into());
                        }
                        Ok(i as usize - 1)
                    };
                    match self.index_value(cx, x, n, scope, env)? {
                        IndexValue::One(i) => Slice::One(check(i)?),
                        IndexValue::Many(is) => Slice::Many(is.into_iter().map(check).collect::<R<_>>()?),
                    }
                }
            });
        }
        Ok((id, subs))
    }

    /// The class names in an expression of instance `scope` are looked up
    /// in: the class that wrote the equation being flattened, else the
    /// instance's class.
    pub fn lexical_of(&self, nodes: &[Instance<'_>], scope: InstId) -> Option<ClassId> {
        self.lexical.or_else(|| lexical_class(nodes, scope))
    }

    /// A name that is not an element of the instance: `time`, a built-in
    /// enumeration literal, or a constant of a class (an enclosing
    /// package's, an imported one, or one named by its class:
    /// `Modelica.Constants.pi`), looked up from class `lexical`.
    fn class_name_target(
        &mut self,
        cx: Ctx<'_, '_>,
        lexical: Option<ClassId>,
        cref: &ComponentRef,
        scope: InstId,
        env: &Env<'_>,
    ) -> R<Target> {
        let plain = cref.parts.iter().all(|p| p.subscripts.is_empty());
        let names: Vec<&str> = cref.parts.iter().map(|p| p.ident.name.as_str()).collect();
        let builtin_literal = names.len() == 2 && BUILTIN_ENUMERATIONS.iter().any(|(n, _)| *n == names[0]);
        if plain && names != ["time"] && !builtin_literal {
            if let Some(v) = self.lexical_constant(cx, lexical, &names, (scope, cref.span))? {
                return Ok(Target::Value(v));
            }
        }
        self.builtin_name(cx.nodes, cref, scope, env)
    }

    /// [`Evaluator::lexical_constant`], for the function builder.
    pub(super) fn constant_in(
        &mut self,
        cx: Ctx<'_, '_>,
        lexical: Option<ClassId>,
        names: &[&str],
        span: Span,
    ) -> R<Option<Value>> {
        self.lexical_constant(cx, lexical, names, (InstId(0), span))
    }

    /// The value of the constant `names` denotes in the scope of class
    /// `lexical` (Modelica's lookup: enclosing classes outwards, their
    /// imports, then the global scope), or `None` if it names none.
    fn lexical_constant(
        &mut self,
        cx: Ctx<'_, '_>,
        lexical: Option<ClassId>,
        names: &[&str],
        (scope, span): (InstId, Span),
    ) -> R<Option<Value>> {
        let first = names[0];
        let mut c = lexical;
        while let Some(k) = c {
            if cx.classes.has_nested(k, first) {
                break;
            }
            if names.len() == 1 {
                if let Some(comp) = cx.classes.element(k, first) {
                    if comp.0.prefixes.variability != Variability::Constant {
                        if Some(k) == lexical && self.class_scope.is_empty() {
                            // An element of the instance's own class that
                            // is not instantiated: not a constant.
                            return Ok(None);
                        }
                        return Err(Diagnostic::error(
                            "E0202",
                            format!("`{first}` of `{}` is not a constant", cx.classes.full_name(k)),
                        )
                        .at(span, "only constants of enclosing classes can be used here")
                        .into());
                    }
                    return self.class_constant(cx, k, first, span).map(Some);
                }
            }
            if let Some((pkg, name)) = cx.classes.imported_constant(k, first) {
                if names.len() == 1 {
                    return self.class_constant(cx, pkg, &name, span).map(Some);
                }
            }
            c = cx.classes.get(k).parent;
        }
        // `A.B.c`: the longest prefix that is a class, then its constant.
        for k in (1..names.len()).rev() {
            if let Some(ClassRef::Class(pkg)) = self.find_class(cx, scope, lexical, &names[..k], span) {
                if let Some((ty, literals)) = cx.classes.enumeration(pkg) {
                    if k + 1 != names.len() {
                        return Ok(None);
                    }
                    return match literals.iter().position(|l| l.name.name == names[k]) {
                        Some(i) => Ok(Some(Value::Enum(EnumValue {
                            ty: cx.classes.full_name(ty).to_string(),
                            literal: names[k].to_string(),
                            index: i as i64 + 1,
                        }))),
                        None => {
                            let all: Vec<&str> = literals.iter().map(|l| l.name.name.as_str()).collect();
                            Err(Diagnostic::error(
                                "E0202",
                                format!("the enumeration `{}` has no literal `{}`", cx.classes.full_name(ty), names[k]),
                            )
                            .at(span, "unknown literal")
                            .note(format!("literals: {}", all.join(", ")))
                            .into())
                        }
                    };
                }
                if k + 1 == names.len() && cx.classes.element(pkg, names[k]).is_some() {
                    return self.class_constant(cx, pkg, names[k], span).map(Some);
                }
                return Ok(None);
            }
        }
        Ok(None)
    }

    /// The class `names` denotes in class `lexical` as instance `scope`
    /// sees it (with the classes redeclared there: `Medium.T`).
    fn find_class(
        &self,
        cx: Ctx<'_, '_>,
        scope: InstId,
        lexical: Option<ClassId>,
        names: &[&str],
        span: Span,
    ) -> Option<ClassRef> {
        let name =
            Name { parts: names.iter().map(|n| Ident { name: n.to_string(), span }).collect(), span, global: false };
        match self.redeclared.find(cx.classes, cx.nodes, scope, lexical, &name) {
            Some(Ok((r, _))) => Some(r),
            Some(Err(_)) => None,
            None => cx.classes.find(lexical, names),
        }
    }

    /// The value of constant `name` declared in class `class` (or one of
    /// its bases), evaluated once.
    fn class_constant(&mut self, cx: Ctx<'_, '_>, class: ClassId, name: &str, span: Span) -> R<Value> {
        let key = (class, name.to_string());
        if let Some(v) = self.class_constants.get(&key) {
            return Ok(v.clone());
        }
        let full = format!("{}.{name}", cx.classes.full_name(class));
        if self.class_scope.contains(&key) {
            return Err(Diagnostic::error("E0304", format!("the constant `{full}` depends on itself"))
                .at(span, "cyclic constant")
                .into());
        }
        let Some((comp, lexical)) = cx.classes.element(class, name) else {
            return Err(Diagnostic::error(
                "E0202",
                format!("`{}` has no constant `{name}`", cx.classes.full_name(class)),
            )
            .at(span, "unknown constant")
            .into());
        };
        if comp.prefixes.variability != Variability::Constant {
            return Err(Diagnostic::error("E0202", format!("`{full}` is not a constant"))
                .at(span, "only constants can be used from a class")
                .also(comp.name.span, "declared here")
                .into());
        }
        let Some(binding) = comp.modification.as_ref().and_then(|m| m.binding.as_ref()) else {
            return Err(Diagnostic::error("E0305", format!("the constant `{full}` has no value"))
                .at(span, "used here")
                .also(comp.name.span, "declared without a value")
                .into());
        };
        if self.class_scope.len() > 256 {
            return Err(Diagnostic::error(
                "E0304",
                format!("the constant `{full}` is defined through too many others"),
            )
            .at(span, "used here")
            .into());
        }
        self.class_scope.push((lexical, name.to_string()));
        let r = self.eval(cx, binding, InstId(0), &[]);
        self.class_scope.pop();
        let v = match (cx.classes.builtin_type(lexical, &comp.type_name), r?) {
            (Some(Builtin::Real), Value::Int(n)) => Value::Real(n as f64),
            (_, v) => v,
        };
        self.class_constants.insert(key, v.clone());
        Ok(v)
    }

    fn builtin_name(&mut self, nodes: &[Instance<'_>], cref: &ComponentRef, scope: InstId, env: &Env<'_>) -> R<Target> {
        let names: Vec<&str> = cref.parts.iter().map(|p| p.ident.name.as_str()).collect();
        let plain = cref.parts.iter().all(|p| p.subscripts.is_empty());
        match (names.as_slice(), plain) {
            (["time"], true) => return Ok(Target::Time),
            (["pi"], true) | (["Modelica", "Constants", "pi"], true) => {
                return Ok(Target::Constant(std::f64::consts::PI))
            }
            ([ty, lit], true) if BUILTIN_ENUMERATIONS.iter().any(|(n, _)| n == ty) => {
                let literals = BUILTIN_ENUMERATIONS.iter().find(|(n, _)| n == ty).map(|(_, l)| *l).unwrap_or(&[]);
                if let Some(i) = literals.iter().position(|l| l == lit) {
                    let e = EnumValue { ty: ty.to_string(), literal: lit.to_string(), index: i as i64 + 1 };
                    return Ok(Target::Value(Value::Enum(e)));
                }
                return Err(Diagnostic::error("E0202", format!("`{ty}` has no literal `{lit}`"))
                    .at(cref.parts[1].ident.span, "unknown literal")
                    .note(format!("literals: {}", literals.join(", ")))
                    .into());
            }
            _ => {}
        }
        let first = &cref.parts[0].ident;
        let here = &nodes[scope.0 as usize];
        let mut candidates: Vec<&str> = here.children.iter().map(|c| nodes[c.0 as usize].name.as_str()).collect();
        candidates.extend(env.iter().map(|(n, _)| *n));
        candidates.extend(["time", "pi"]);
        let scope_desc = match super::path(nodes, scope) {
            p if p.is_empty() => "the model".to_string(),
            p => format!("`{p}`"),
        };
        let mut d = Diagnostic::error("E0202", format!("unknown variable `{}`", first.name))
            .at(first.span, format!("not found in {scope_desc}"));
        if let Some(b) = did_you_mean(&first.name, candidates.iter().copied()) {
            d = d.hint(format!("did you mean `{b}`?"));
        }
        Err(d.into())
    }

    /// The value of a parameter or constant scalar instance.
    pub fn param_value(&mut self, cx: Ctx<'_, '_>, id: InstId, at: Span) -> R<Value> {
        if let Some(v) = self.memo.get(&id) {
            return Ok(v.clone());
        }
        if self.failed.contains(&id) {
            return Err(EvalError::Silent);
        }
        let r = self.param_value_uncached(cx, id, at);
        if let Err(EvalError::Diag(_)) = &r {
            self.failed.insert(id);
        }
        r
    }

    fn param_value_uncached(&mut self, cx: Ctx<'_, '_>, id: InstId, at: Span) -> R<Value> {
        let inst = &cx.nodes[id.0 as usize];
        let InstKind::Scalar { ty, attrs, binding } = &inst.kind else {
            return Err(EvalError::Silent);
        };
        if let Some(pos) = self.active.iter().position(|a| *a == id) {
            let mut chain: Vec<String> = self.active[pos..].iter().map(|a| super::path(cx.nodes, *a)).collect();
            chain.push(super::path(cx.nodes, id));
            let mut d = Diagnostic::error("E0304", format!("cyclic parameter binding: {}", chain.join(" → ")))
                .at(inst.span, "this parameter depends on itself")
                .hint("break the cycle by giving one of these parameters a literal value");
            for a in &self.active[pos + 1..] {
                d = d.also(cx.nodes[a.0 as usize].span, "part of the cycle");
            }
            let members: Vec<InstId> = self.active[pos..].to_vec();
            self.failed.extend(members);
            return Err(d.into());
        }
        let source =
            binding.clone().or_else(|| super::modification::item(attrs, "start").and_then(|s| s.m.binding.clone()));
        let Some(b) = source else {
            let user = super::user_span(cx.nodes, id);
            let inst_path = super::path(cx.nodes, id);
            let mut d = Diagnostic::error("E0305", format!("parameter `{inst_path}` has no value"));
            d = if user != inst.span {
                d.at(user, format!("`{inst_path}` is not given a value here"))
                    .also(inst.span, "declared without a value")
            } else {
                d.at(inst.span, "declared without a value")
            };
            if at != inst.span && at != user {
                d = d.also(at, "value needed here");
            }
            let (comp, param) = inst_path.rsplit_once('.').unwrap_or(("", &inst_path));
            let example = if comp.is_empty() {
                format!("`parameter Real {param} = ...;`")
            } else {
                format!("`{comp}({param} = ...)`")
            };
            return Err(d
                .hint(format!(
                    "give it a value with a modifier such as {example}, or on the command line with `--set {inst_path}=...`"
                ))
                .into());
        };
        self.active.push(id);
        // The binding is written where the parameter is declared or
        // modified, not in the equation that reads it.
        let lexical = self.lexical.take();
        let r = self.eval_binding(cx, &b);
        self.lexical = lexical;
        self.active.pop();
        let v = r?;
        let v = match (ty, v) {
            (Builtin::Real, Value::Int(n)) => Value::Real(n as f64),
            (Builtin::Integer, Value::Real(x)) if x.fract() == 0.0 && x.abs() <= 9.007_199_254_740_992e15 => {
                Value::Int(x as i64)
            }
            (Builtin::Integer, v @ (Value::Real(_) | Value::Bool(_) | Value::Str(_) | Value::Enum(_)))
            | (Builtin::Boolean, v @ (Value::Real(_) | Value::Int(_) | Value::Str(_) | Value::Enum(_)))
            | (Builtin::Real, v @ (Value::Bool(_) | Value::Str(_) | Value::Enum(_)))
            | (Builtin::String, v @ (Value::Real(_) | Value::Int(_) | Value::Bool(_) | Value::Enum(_)))
            | (Builtin::Enumeration, v @ (Value::Real(_) | Value::Int(_) | Value::Bool(_) | Value::Str(_))) => {
                return Err(Diagnostic::error(
                    "E0306",
                    format!(
                        "`{}` is {} but its value is {}",
                        super::path(cx.nodes, id),
                        article(ty.name()),
                        article(v.type_name())
                    ),
                )
                .at(b.expr.span, format!("{} value", v.type_name()))
                .also(inst.span, format!("declared {}", ty.name()))
                .into())
            }
            (_, v) => v,
        };
        self.memo.insert(id, v.clone());
        Ok(v)
    }

    /// The value a binding gives: its expression's value (the output it
    /// names, for an output of a call), selected.
    pub fn eval_binding(&mut self, cx: Ctx<'_, '_>, b: &super::modification::Binding<'_>) -> R<Value> {
        if let (Some(Step::Output(k)), ExprKind::Call { func, args, named }) = (b.select.first(), &b.expr.kind) {
            let lexical = self.lexical_of(cx.nodes, b.scope);
            if let Ok(super::functions::Callee::User(class)) = super::functions::resolve_callee(cx, lexical, func) {
                let mut outs = self.call_user_outputs(cx, b.expr, class, &[], args, named, b.scope, &[])?;
                if *k >= outs.len() {
                    return Err(Diagnostic::error(
                        "E0306",
                        format!("`{}` has {} output(s)", func.dotted(), outs.len()),
                    )
                    .at(b.expr.span, "too few outputs")
                    .into());
                }
                return select(outs.swap_remove(*k), &b.select[1..], b.expr.span);
            }
        }
        self.eval(cx, b.expr, b.scope, &[]).and_then(|v| select(v, &b.select, b.expr.span))
    }

    /// Evaluates an expression at compile time.
    pub fn eval(&mut self, cx: Ctx<'_, '_>, e: &Expr, scope: InstId, env: &Env<'_>) -> R<Value> {
        match &e.kind {
            ExprKind::Number { value, integer } => {
                if *integer && *value <= i64::MAX as f64 {
                    Ok(Value::Int(*value as i64))
                } else {
                    Ok(Value::Real(*value))
                }
            }
            ExprKind::String(s) => Ok(Value::Str(s.clone())),
            ExprKind::Bool(b) => Ok(Value::Bool(*b)),
            ExprKind::Ref(cref) if has_slice(cref) => {
                let (id, subs) = self.sliced(cx, cref, scope, env)?;
                let v = self.node_value(cx, id, e.span)?;
                select_slices(&v, &subs, cref.span)
            }
            ExprKind::Ref(cref) => match self.resolve(cx, cref, scope, env)? {
                Target::LoopVar(i) => Ok(Value::Int(i)),
                Target::Constant(x) => Ok(Value::Real(x)),
                Target::Value(v) => Ok(v),
                Target::Time => Err(EvalError::NotParameter { name: "time".into(), span: e.span }),
                Target::Unresolved => Err(EvalError::Silent),
                Target::Node(id) => self.node_value(cx, id, e.span),
            },
            ExprKind::Array(items) => {
                let mut out = Vec::with_capacity(items.len());
                for it in items {
                    out.push(self.eval(cx, it, scope, env)?);
                }
                Ok(Value::Array(out))
            }
            ExprKind::Range { start, step, stop } => {
                let a = self.eval(cx, start, scope, env)?;
                let b = self.eval(cx, stop, scope, env)?;
                let s = match step {
                    Some(s) => self.eval(cx, s, scope, env)?,
                    None => Value::Int(1),
                };
                match (a, s, b) {
                    (Value::Int(a), Value::Int(s), Value::Int(b)) => {
                        if s == 0 {
                            return Err(Diagnostic::error("E0306", "range step is zero")
                                .at(e.span, "infinite range")
                                .into());
                        }
                        let count = if (s > 0 && b < a) || (s < 0 && b > a) { 0 } else { ((b - a) / s + 1) as usize };
                        if count > 100_000_000 {
                            return Err(Diagnostic::error("E0306", format!("range has {count} elements"))
                                .at(e.span, "too large")
                                .into());
                        }
                        Ok(Value::Array((0..count as i64).map(|k| Value::Int(a + k * s)).collect()))
                    }
                    (a, _, b) => Err(Diagnostic::error(
                        "E0306",
                        format!("range bounds must be Integers, found {} and {}", a.type_name(), b.type_name()),
                    )
                    .at(e.span, "not an Integer range")
                    .into()),
                }
            }
            ExprKind::Unary { op, operand } => {
                let v = self.eval(cx, operand, scope, env)?;
                Ok(unary(*op, v, e.span)?)
            }
            ExprKind::Binary { op, lhs, rhs } => {
                let a = self.eval(cx, lhs, scope, env)?;
                // `false and …`, `true or …`: the right side is not needed
                // (`tableOnFile and not isEmpty(fileName)` calls C code
                // only for a table on a file).
                match (op, &a) {
                    (BinOp::And, Value::Bool(false)) | (BinOp::Or, Value::Bool(true)) => return Ok(a),
                    _ => {}
                }
                let b = self.eval(cx, rhs, scope, env)?;
                Ok(binary(*op, a, b, e.span)?)
            }
            ExprKind::If { branches, otherwise } => {
                for (c, v) in branches {
                    match self.eval(cx, c, scope, env)? {
                        Value::Bool(true) => return self.eval(cx, v, scope, env),
                        Value::Bool(false) => {}
                        other => {
                            return Err(Diagnostic::error(
                                "E0306",
                                format!("condition must be Boolean, found {}", other.type_name()),
                            )
                            .at(c.span, "not a Boolean")
                            .into())
                        }
                    }
                }
                self.eval(cx, otherwise, scope, env)
            }
            ExprKind::Call { func, args, named } => self.call(cx, e, func, args, named, scope, env),
            ExprKind::Tuple(_) => Err(Diagnostic::error("E0306", "a parenthesized list is not a value")
                .at(e.span, "tuple")
                .hint("use `{...}` for an array")
                .into()),
            ExprKind::End => match self.ends.last() {
                Some(&n) => Ok(Value::Int(n)),
                None => Err(Diagnostic::error("E0306", "`end` outside a subscript").at(e.span, "end").into()),
            },
            ExprKind::Matrix(rows) => {
                let mut vals = Vec::with_capacity(rows.len());
                for r in rows {
                    let mut row = Vec::with_capacity(r.len());
                    for x in r {
                        row.push(self.eval(cx, x, scope, env)?);
                    }
                    vals.push(row);
                }
                Ok(crate::arith::matrix(vals, e.span)?)
            }
            ExprKind::Comprehension { body, indices } => {
                Ok(Value::Array(self.comprehension(cx, body, indices, scope, env)?))
            }
            ExprKind::FunctionPartial { .. } | ExprKind::Index { .. } | ExprKind::Break => {
                Err(super::unsupported::expression(e).map_or(EvalError::Silent, EvalError::Diag))
            }
        }
    }

    /// The values of `{body for i in r, j in s}`, the first index
    /// outermost (nested arrays for several indices).
    fn comprehension(
        &mut self,
        cx: Ctx<'_, '_>,
        body: &Expr,
        indices: &[(Ident, Option<Expr>)],
        scope: InstId,
        env: &Env<'_>,
    ) -> R<Vec<Value>> {
        let Some(((name, range), rest)) = indices.split_first() else {
            return Ok(vec![self.eval(cx, body, scope, env)?]);
        };
        let mut out = Vec::new();
        for i in loop_values(self, cx, name, range.as_ref(), scope, env)? {
            let mut inner_env = env.to_vec();
            inner_env.push((name.name.as_str(), i));
            if rest.is_empty() {
                out.push(self.eval(cx, body, scope, &inner_env)?);
            } else {
                out.push(Value::Array(self.comprehension(cx, body, rest, scope, &inner_env)?));
            }
        }
        Ok(out)
    }

    fn node_value(&mut self, cx: Ctx<'_, '_>, id: InstId, span: Span) -> R<Value> {
        let inst = &cx.nodes[id.0 as usize];
        match &inst.kind {
            InstKind::Scalar { .. } => match inst.prefixes.variability {
                Variability::Parameter | Variability::Constant => {
                    if !self.not_structural {
                        self.structural.insert(id);
                    }
                    self.param_value(cx, id, span)
                }
                _ => Err(EvalError::NotParameter { name: super::path(cx.nodes, id), span }),
            },
            InstKind::Array { .. } => {
                let kids = inst.children.clone();
                let mut out = Vec::with_capacity(kids.len());
                for k in kids {
                    out.push(self.node_value(cx, k, span)?);
                }
                Ok(Value::Array(out))
            }
            InstKind::Model { class, .. } if cx.classes.def(*class).kind == ClassKind::Record => {
                let class = cx.classes.full_name(*class).to_string();
                let kids = inst.children.clone();
                let mut fields = Vec::with_capacity(kids.len());
                for k in kids {
                    let name = cx.nodes[k.0 as usize].name.clone();
                    fields.push((name, self.node_value(cx, k, span)?));
                }
                Ok(Value::Record(Box::new(crate::value::Record { class, fields })))
            }
            InstKind::Model { .. } => {
                Err(Diagnostic::error("E0306", format!("`{}` is a component, not a value", super::path(cx.nodes, id)))
                    .at(span, "component used as a value")
                    .into())
            }
            InstKind::Error | InstKind::Outer { .. } => Err(EvalError::Silent),
        }
    }

    /// `Connections.isRoot(a)`, `Connections.rooted(a)` (and the older
    /// `rooted(a)`): answered from the virtual connection graph, known
    /// once every equation but the if-equations that ask it is flattened.
    #[allow(clippy::too_many_arguments)]
    fn graph_query(
        &mut self,
        cx: Ctx<'_, '_>,
        e: &Expr,
        name: &str,
        args: &[Expr],
        scope: InstId,
        env: &Env<'_>,
    ) -> R<Value> {
        let [Expr { kind: ExprKind::Ref(cref), .. }] = args else {
            return Err(Diagnostic::error("E0306", format!("`{name}` takes one component reference"))
                .at(e.span, "wrong arguments")
                .into());
        };
        let Target::Node(id) = self.resolve(cx, cref, scope, env)? else {
            return Err(Diagnostic::error("E0306", format!("the argument of `{name}` must be a component"))
                .at(cref.span, "not a component")
                .into());
        };
        let Some(graph) = &self.graph else {
            if self.counting_connections {
                // `cardinality` is counted over every branch that may hold.
                return Err(EvalError::NotParameter { name: name.to_string(), span: e.span });
            }
            return Err(Diagnostic::error(
                "E0310",
                format!("`{name}` is supported in the conditions of if-equations only"),
            )
            .at(e.span, "the connection graph is not known here yet")
            .into());
        };
        if name == "Connections.isRoot" {
            return Ok(Value::Bool(graph.roots.contains(&id)));
        }
        let path = |id: InstId| super::path(cx.nodes, id);
        let Some(&Some(other)) = graph.partner.get(&id) else {
            return Err(Diagnostic::error(
                "E0306",
                format!("`{name}({})` needs exactly one `Connections.branch` with `{}`", path(id), path(id)),
            )
            .at(e.span, "no single branch")
            .into());
        };
        match (graph.depth.get(&id), graph.depth.get(&other)) {
            (Some(a), Some(b)) => Ok(Value::Bool(a < b)),
            _ => Err(EvalError::Silent),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn call(
        &mut self,
        cx: Ctx<'_, '_>,
        e: &Expr,
        func: &Name,
        args: &[Expr],
        named: &[(Ident, Expr)],
        scope: InstId,
        env: &Env<'_>,
    ) -> R<Value> {
        let mut fname = func.dotted();
        if asks_graph(&fname) {
            return self.graph_query(cx, e, &fname, args, scope, env);
        }
        if let Some(m) = super::functions::member_function(self, cx, func, scope) {
            let mut outs = self.call_user_outputs(cx, e, m.class, &m.defaults, args, named, scope, env)?;
            return Ok(outs.swap_remove(0));
        }
        if crate::builtins::parameters(&fname).is_some() && fname != "assert" {
            return self.operator(cx, e, func, args, named, scope, env);
        }
        if !matches!(fname.as_str(), "der" | "initial" | "terminal" | "size") {
            let lexical = self.lexical_of(cx.nodes, scope);
            match super::functions::resolve_callee(cx, lexical, func) {
                Ok(super::functions::Callee::User(c)) => return self.call_user(cx, e, c, args, named, scope, env),
                // A class declared `external "builtin"` (`Blocks.readTable`):
                // the built-in it names.
                Ok(super::functions::Callee::Builtin(b)) => fname = b.to_string(),
                Err(_) => {}
            }
        }
        if let Some((id, _)) = named.first() {
            resolve_function(cx, self.lexical_of(cx.nodes, scope), func)?;
            return Err(Diagnostic::error("E0306", format!("`{fname}` takes no named arguments"))
                .at(id.span, "named argument")
                .into());
        }
        if fname == "der" || (matches!(fname.as_str(), "initial" | "terminal") && args.is_empty()) {
            return Err(EvalError::NotParameter { name: format!("{fname}(...)"), span: e.span });
        }
        // The size of an array is known without its elements' values.
        if fname == "size" {
            if let Some(ExprKind::Ref(cref)) = args.first().map(|a| &a.kind) {
                if let Target::Node(id) = self.resolve(cx, cref, scope, env)? {
                    let shape = node_shape(cx.nodes, id);
                    if !shape.is_empty() {
                        return match args.get(1).map(|d| self.eval(cx, d, scope, env)).transpose()? {
                            None => Ok(Value::Array(shape.iter().map(|&n| Value::Int(n as i64)).collect())),
                            Some(Value::Int(d)) if d >= 1 && d as usize <= shape.len() => {
                                Ok(Value::Int(shape[d as usize - 1] as i64))
                            }
                            Some(_) => Err(Diagnostic::error(
                                "E0306",
                                format!("`size(a, d)`: `a` has {} dimension(s)", shape.len()),
                            )
                            .at(e.span, "dimension out of range")
                            .into()),
                        };
                    }
                }
            }
        }
        let array_builtin = matches!(
            fname.as_str(),
            "identity"
                | "diagonal"
                | "linspace"
                | "transpose"
                | "cross"
                | "skew"
                | "outerProduct"
                | "symmetric"
                | "scalar"
                | "vector"
                | "matrix"
                | "cat"
                | "ndims"
                | "product"
                | "readTable"
        );
        if array_builtin || (args.len() == 1 && matches!(fname.as_str(), "min" | "max" | "sum")) {
            let mut vals = Vec::with_capacity(args.len());
            for a in args {
                vals.push(self.eval(cx, a, scope, env)?);
            }
            return crate::function::interp::builtin(&fname, vals, e.span)
                .map_err(|f| Diagnostic::error("E0306", f.message).at(e.span, "here").into());
        }
        let sig = resolve_function(cx, self.lexical_of(cx.nodes, scope), func)?;
        if !sig.arity.contains(&args.len()) {
            return Err(crate::builtins::wrong_arity(func, sig, args.len(), e.span).into());
        }
        let mut vals = Vec::with_capacity(args.len());
        for a in args {
            vals.push(self.eval(cx, a, scope, env)?);
        }
        crate::builtins::eval_call(sig.name, vals, e.span).map_err(EvalError::Diag)
    }
}

impl Evaluator {
    /// A call of function class `class` at compile time: its arguments
    /// evaluated, then the function run by the interpreter.
    #[allow(clippy::too_many_arguments)]
    fn call_user(
        &mut self,
        cx: Ctx<'_, '_>,
        e: &Expr,
        class: ClassId,
        args: &[Expr],
        named: &[(Ident, Expr)],
        scope: InstId,
        env: &Env<'_>,
    ) -> R<Value> {
        let mut outs = self.call_user_outputs(cx, e, class, &[], args, named, scope, env)?;
        Ok(outs.swap_remove(0))
    }

    /// Every output of a call of function class `class` at compile time.
    #[allow(clippy::too_many_arguments)]
    pub fn call_user_outputs(
        &mut self,
        cx: Ctx<'_, '_>,
        e: &Expr,
        class: ClassId,
        defaults: &[(&Ident, &Expr, InstId)],
        args: &[Expr],
        named: &[(Ident, Expr)],
        scope: InstId,
        env: &Env<'_>,
    ) -> R<Vec<Value>> {
        let id = self.function(cx, class)?;
        let mut vals = Vec::with_capacity(args.len());
        for a in args {
            vals.push(self.eval(cx, a, scope, env)?);
        }
        let mut named_vals = Vec::with_capacity(named.len());
        for (n, a) in named {
            named_vals.push((n, self.eval(cx, a, scope, env)?));
        }
        for &(n, x, at) in defaults {
            let f = self.functions.get(id);
            let positional = f.input_position(&n.name).is_some_and(|k| k < args.len());
            if positional || named.iter().any(|(m, _)| m.name == n.name) {
                continue;
            }
            // Written in the component's class: its names are its own.
            let lexical = self.lexical.take();
            let v = self.eval(cx, x, at, &[]);
            self.lexical = lexical;
            named_vals.push((n, v?));
        }
        let ExprKind::Call { func, .. } = &e.kind else { unreachable!("a call") };
        let placed = super::functions::place_arguments(self.functions.get(id), func, vals, named_vals, e.span)?;
        let f = self.functions.get(id);
        if f.outputs.is_empty() {
            return Err(Diagnostic::error("E0306", format!("`{}` has no output, so its call has no value", f.name))
                .at(e.span, "used as a value")
                .into());
        }
        match crate::function::interp::call(&self.functions, id, placed) {
            Ok((outs, warnings)) => {
                for w in warnings {
                    self.warnings.push(
                        Diagnostic::warning("W0309", format!("`{}`: {}", w.function, w.message))
                            .at(e.span, "in this call, at compile time")
                            .also(w.span, "the assert"),
                    );
                }
                Ok(outs)
            }
            Err(failure) => match failure.external {
                Some(function) => Err(EvalError::External { function, span: e.span }),
                None => Err(call_failed(&self.functions.get(id).name, e.span, failure).into()),
            },
        }
    }

    /// The operators the front end rewrites (see `builtins::OPERATORS`),
    /// at compile time.
    #[allow(clippy::too_many_arguments)]
    fn operator(
        &mut self,
        cx: Ctx<'_, '_>,
        e: &Expr,
        func: &Name,
        args: &[Expr],
        named: &[(Ident, Expr)],
        scope: InstId,
        env: &Env<'_>,
    ) -> R<Value> {
        use crate::builtins::{bind_arguments, required, to_string};
        let bound = bind_arguments(func, args, named, e.span)?;
        let arg = |i: usize| required(&bound, i, func, e.span);
        let name = func.dotted();
        let number = |v: &Value, at: Span| -> R<f64> {
            v.as_f64().ok_or_else(|| {
                Diagnostic::error("E0306", format!("`{name}` expects numbers, found {}", article(v.type_name())))
                    .at(at, "not a number")
                    .into()
            })
        };
        match name.as_str() {
            n if crate::builtins::is_event_operator(n) => {
                Err(EvalError::NotParameter { name: format!("{n}(...)"), span: e.span })
            }
            "smooth" => self.eval(cx, arg(1)?, scope, env),
            "homotopy" => self.eval(cx, arg(0)?, scope, env),
            "semiLinear" => {
                let x = self.eval(cx, arg(0)?, scope, env)?;
                let k1 = self.eval(cx, arg(1)?, scope, env)?;
                let k2 = self.eval(cx, arg(2)?, scope, env)?;
                let (x, k1, k2) = (number(&x, e.span)?, number(&k1, e.span)?, number(&k2, e.span)?);
                Ok(Value::Real(if x >= 0.0 { k1 * x } else { k2 * x }))
            }
            "div" | "rem" => {
                let x = self.eval(cx, arg(0)?, scope, env)?;
                let y = self.eval(cx, arg(1)?, scope, env)?;
                if y.as_f64() == Some(0.0) {
                    return Err(Diagnostic::error("E0306", format!("`{name}` by zero"))
                        .at(e.span, "divisor is 0")
                        .into());
                }
                Ok(match (x, y) {
                    // Rust's integer `/` and `%` truncate towards zero, as
                    // Modelica's `div` and `rem` do.
                    (Value::Int(a), Value::Int(b)) => Value::Int(if name == "div" { a / b } else { a % b }),
                    (a, b) => {
                        let (a, b) = (number(&a, e.span)?, number(&b, e.span)?);
                        let q = (a / b).trunc();
                        Value::Real(if name == "div" { q } else { a - q * b })
                    }
                })
            }
            "cardinality" => {
                let c = arg(0)?;
                let not_connector = || -> EvalError {
                    Diagnostic::error("E0306", "`cardinality` takes a connector").at(c.span, "not a connector").into()
                };
                let ExprKind::Ref(cref) = &c.kind else { return Err(not_connector()) };
                let Target::Node(id) = self.resolve(cx, cref, scope, env)? else { return Err(not_connector()) };
                if !cx.nodes[id.0 as usize].connector {
                    return Err(not_connector());
                }
                if self.counting_connections {
                    return Err(EvalError::NotParameter { name: "cardinality(...)".into(), span: e.span });
                }
                match &self.cardinality {
                    Some(counts) => Ok(Value::Int(counts.get(&id).copied().unwrap_or(0))),
                    None => Err(Diagnostic::error(
                        "E0310",
                        "`cardinality` in a declaration (an array size, a component's condition) is not supported yet",
                    )
                    .at(e.span, "only equations, asserts and bindings can use it")
                    .into()),
                }
            }
            "Integer" => match self.eval(cx, arg(0)?, scope, env)? {
                Value::Enum(lit) => Ok(Value::Int(lit.index)),
                v @ Value::Int(_) => Ok(v),
                v => Err(Diagnostic::error(
                    "E0306",
                    format!("`Integer` expects an enumeration value, found {}", article(v.type_name())),
                )
                .at(e.span, "not an enumeration")
                .hint("`integer(x)` (lower case) rounds a number down")
                .into()),
            },
            "String" => {
                let v = self.eval(cx, arg(0)?, scope, env)?;
                to_string(&v).map(Value::Str).ok_or_else(|| {
                    Diagnostic::error("E0306", "`String` of an array").at(e.span, "give a scalar").into()
                })
            }
            _ => {
                // getInstanceName(): the instance the call is written in.
                let path =
                    if (scope.0 as usize) < cx.nodes.len() { super::path(cx.nodes, scope) } else { String::new() };
                Ok(Value::Str(path))
            }
        }
    }
}

/// The diagnostic of a call that failed at compile time (E0316).
pub fn call_failed(name: &str, at: Span, failure: crate::function::interp::Failure) -> Diagnostic {
    let mut d = Diagnostic::error("E0316", format!("the call of `{name}` failed: {}", failure.message))
        .at(at, "called here")
        .also(failure.span, "failed here");
    // Innermost calls first; a deep recursion shows its two ends.
    let n = failure.calls.len();
    for (k, c) in failure.calls.iter().enumerate() {
        if n > 8 && (4..n - 2).contains(&k) {
            if k == 4 {
                d = d.note(format!("… {} more calls", n - 6));
            }
            continue;
        }
        d = d.note(format!("in {c}"));
    }
    d
}

/// The built-in function a call names: a built-in by name, or a function
/// class declared `external "builtin"` (MSL's `Modelica.Math.sin`). A
/// call of any other function class is E0310 (not supported yet); a name
/// that is no function is E0213.
pub fn resolve_function(
    cx: Ctx<'_, '_>,
    lexical: Option<ClassId>,
    func: &Name,
) -> Result<&'static crate::builtins::Sig, Diagnostic> {
    match super::functions::resolve_callee(cx, lexical, func)? {
        super::functions::Callee::Builtin(name) => {
            crate::builtins::lookup(name).ok_or_else(|| crate::builtins::unknown_function(func))
        }
        super::functions::Callee::User(c) => Err(Diagnostic::error(
            "E0310",
            format!("calling the function `{}` here is not supported yet", cx.classes.full_name(c)),
        )
        .at(func.span, "function call")
        .also(cx.classes.def(c).name.span, "the function is defined here")
        .hint("functions are called in expressions: bindings, equations, assignments (docs/language.md §6a)")),
    }
}

/// The class in whose scope expressions of instance `id` are looked up:
/// the class of the nearest model instance at or above it.
pub fn lexical_class(nodes: &[Instance<'_>], id: InstId) -> Option<ClassId> {
    let mut cur = Some(id);
    while let Some(i) = cur {
        let n = nodes.get(i.0 as usize)?;
        if let InstKind::Model { class, .. } = n.kind {
            return Some(class);
        }
        cur = n.parent;
    }
    None
}

/// `cref` with the array it passes through expanded: `force.y`, where
/// `force` is an array of components, is `force[1].y`, `force[2].y`, …
/// (specification 10.6.1, for each array dimension in turn). `None` when
/// no part before the last is an unsubscripted array.
pub fn array_members(nodes: &[Instance<'_>], cref: &ComponentRef, scope: InstId) -> Option<Vec<ComponentRef>> {
    let mut node = child_by_name(nodes, scope, &cref.parts[0].ident.name)?;
    for (k, part) in cref.parts.iter().enumerate() {
        if k > 0 {
            node = child_by_name(nodes, node, &part.ident.name)?;
        }
        for _ in &part.subscripts {
            match nodes[node.0 as usize].kind {
                // Only literal positions: computed subscripts go the
                // ordinary way (the expansion needs none).
                InstKind::Array { .. } => node = *nodes[node.0 as usize].children.first()?,
                _ => return None,
            }
        }
        if let (InstKind::Array { len, .. }, true) = (&nodes[node.0 as usize].kind, k + 1 < cref.parts.len()) {
            let mut out = Vec::new();
            for i in 1..=*len {
                let mut c = cref.clone();
                c.parts[k].subscripts.push(Subscript::Expr(Expr {
                    kind: ExprKind::Number { value: i as f64, integer: true },
                    span: part.ident.span,
                }));
                match array_members(nodes, &c, scope) {
                    Some(more) => out.extend(more),
                    None => out.push(c),
                }
            }
            return Some(out);
        }
    }
    None
}

/// `cref[i]` (1-based): its last part subscripted once more.
pub fn indexed_ref(cref: &ComponentRef, i: usize) -> ComponentRef {
    let mut c = cref.clone();
    let last = c.parts.last_mut().expect("a reference has a part");
    let span = last.ident.span;
    last.subscripts.push(Subscript::Expr(Expr { kind: ExprKind::Number { value: i as f64, integer: true }, span }));
    c
}

/// Applies the selection of a split array or record modifier.
pub fn select(v: Value, steps: &[Step], span: Span) -> R<Value> {
    let mut v = v;
    for step in steps {
        v = match (step, v) {
            (Step::Index(i), Value::Array(mut items)) => {
                let i = *i;
                if i == 0 || i > items.len() {
                    return Err(Diagnostic::error(
                        "E0303",
                        format!("the array has {} elements but element {i} is needed", items.len()),
                    )
                    .at(span, "too few elements")
                    .hint("give one value per array element, or mark the modifier `each`")
                    .into());
                }
                items.swap_remove(i - 1)
            }
            // A scalar given for an array is used for every element.
            (Step::Index(_), scalar) => scalar,
            (Step::Field(name), Value::Record(mut r)) => match r.fields.iter().position(|(n, _)| n == name) {
                Some(k) => r.fields.swap_remove(k).1,
                None => {
                    return Err(Diagnostic::error(
                        "E0306",
                        format!("the record `{}` given here has no field `{name}`", r.class),
                    )
                    .at(span, "record value")
                    .into())
                }
            },
            (Step::Output(_), v) => v,
            (Step::Field(name), other) => {
                return Err(Diagnostic::error(
                    "E0306",
                    format!(
                        "a record is expected here, with a field `{name}`, but the value is {}",
                        article(other.type_name())
                    ),
                )
                .at(span, "not a record")
                .into())
            }
        };
    }
    Ok(v)
}

/// The sizes of an instance: empty for a scalar or a component, the
/// sizes of each dimension for an array.
pub fn node_shape(nodes: &[Instance<'_>], id: InstId) -> Vec<usize> {
    let mut out = Vec::new();
    let mut cur = id;
    while let InstKind::Array { len, inner } = &nodes[cur.0 as usize].kind {
        out.push(*len);
        match nodes[cur.0 as usize].children.first() {
            Some(&c) => cur = c,
            None => {
                out.extend(inner);
                break;
            }
        }
    }
    out
}

/// The sizes of an expression's value, told from its form where its value
/// is not known at compile time (an array of variables); `None` when the
/// form does not say.
pub fn shape_of(cx: Ctx<'_, '_>, ev: &mut Evaluator, e: &Expr, scope: InstId) -> Option<Vec<usize>> {
    match &e.kind {
        ExprKind::Number { .. } | ExprKind::Bool(_) | ExprKind::String(_) => Some(Vec::new()),
        ExprKind::Array(items) => {
            let inner = match items.first() {
                Some(x) => shape_of(cx, ev, x, scope)?,
                None => Vec::new(),
            };
            Some([vec![items.len()], inner].concat())
        }
        ExprKind::Matrix(rows) => {
            let cols: usize = match rows.first() {
                Some(r) => {
                    let mut n = 0;
                    for x in r {
                        n += shape_of(cx, ev, x, scope)?.first().copied().unwrap_or(1);
                    }
                    n
                }
                None => 0,
            };
            Some(vec![rows.len(), cols])
        }
        ExprKind::Ref(cref) => match ev.resolve(cx, cref, scope, &[]) {
            Ok(Target::Node(id)) => Some(node_shape(cx.nodes, id)),
            Ok(Target::Value(v)) => Some(crate::function::interp::shape(&v)),
            Ok(Target::LoopVar(_) | Target::Constant(_) | Target::Time) => Some(Vec::new()),
            _ => None,
        },
        ExprKind::Unary { operand, .. } => shape_of(cx, ev, operand, scope),
        ExprKind::Binary { op, lhs, rhs } => {
            let (a, b) = (shape_of(cx, ev, lhs, scope)?, shape_of(cx, ev, rhs, scope)?);
            match (op, a.len(), b.len()) {
                (_, 0, _) => Some(b),
                (_, _, 0) => Some(a),
                (BinOp::Mul, 1, 1) => Some(Vec::new()),
                (BinOp::Mul, 2, 1) => Some(vec![a[0]]),
                (BinOp::Mul, 1, 2) => Some(vec![b[1]]),
                (BinOp::Mul, 2, 2) => Some(vec![a[0], b[1]]),
                _ => Some(a),
            }
        }
        ExprKind::If { branches, .. } => shape_of(cx, ev, &branches.first()?.1, scope),
        ExprKind::Call { func, args, .. }
            if args.len() == 1 && crate::builtins::lookup(&func.dotted()).is_some_and(|s| s.func.is_some()) =>
        {
            shape_of(cx, ev, &args[0], scope)
        }
        ExprKind::Call { func, args, .. } if func.dotted() == "der" && args.len() == 1 => {
            shape_of(cx, ev, &args[0], scope)
        }
        // `fill(0.0, 0, 2)`: its sizes say the shape, also where a size is
        // 0 (an empty array's value has no inner sizes).
        ExprKind::Call { func, args, .. } if matches!(func.dotted().as_str(), "fill" | "zeros" | "ones") => {
            let skip = usize::from(func.dotted() == "fill");
            let mut dims = Vec::new();
            for a in args.iter().skip(skip) {
                match ev.eval(cx, a, scope, &[]) {
                    Ok(Value::Int(n)) if n >= 0 => dims.push(n as usize),
                    _ => return None,
                }
            }
            Some(dims)
        }
        _ => match ev.eval(cx, e, scope, &[]) {
            Ok(v) => Some(crate::function::interp::shape(&v)),
            Err(_) => None,
        },
    }
}

/// A subscript's value: one index or several, from 1.
enum IndexValue {
    One(i64),
    Many(Vec<i64>),
}

/// What a subscript of a slice selects in its dimension.
#[derive(Clone, Debug)]
pub enum Slice {
    One(usize),
    Many(Vec<usize>),
    All,
}

fn is_slice(s: &Subscript) -> bool {
    match s {
        Subscript::Colon(_) => true,
        Subscript::Expr(e) => matches!(e.kind, ExprKind::Range { .. } | ExprKind::Array(_)),
    }
}

/// Does the reference slice an array (`:`, a range or an array of indices
/// as a subscript)?
pub fn has_slice(cref: &ComponentRef) -> bool {
    cref.parts.iter().any(|p| p.subscripts.iter().any(is_slice))
}

/// The elements of `v` that `subs` select, dimension by dimension.
pub fn select_slices<T: Tree>(v: &T, subs: &[Slice], span: Span) -> R<T> {
    let Some((first, rest)) = subs.split_first() else { return Ok(v.clone()) };
    let Some(items) = v.items() else {
        return Err(Diagnostic::error("E0306", "too many subscripts")
            .at(span, "a scalar cannot be subscripted")
            .into());
    };
    Ok(match first {
        Slice::One(i) => select_slices(&items[*i], rest, span)?,
        Slice::Many(is) => T::array(is.iter().map(|&i| select_slices(&items[i], rest, span)).collect::<R<Vec<_>>>()?),
        Slice::All => T::array(items.iter().map(|x| select_slices(x, rest, span)).collect::<R<Vec<_>>>()?),
    })
}

/// The Integer values an index of a comprehension or reduction runs over.
pub fn loop_values(
    ev: &mut Evaluator,
    cx: Ctx<'_, '_>,
    name: &Ident,
    range: Option<&Expr>,
    scope: InstId,
    env: &Env<'_>,
) -> R<Vec<i64>> {
    let Some(range) = range else {
        return Err(Diagnostic::error("E0310", "an index without a range (`for i`) is not supported yet")
            .at(name.span, "give the range: `for i in 1:n`")
            .into());
    };
    let v = match ev.eval(cx, range, scope, env) {
        Err(EvalError::NotParameter { name: var, span }) => {
            return Err(Diagnostic::error("E0305", "the range of an index must be a parameter expression")
                .at(range.span, "range depends on a variable")
                .also(span, format!("`{var}` varies in time"))
                .into())
        }
        other => other?,
    };
    let items = match v {
        Value::Array(items) => items,
        one => vec![one],
    };
    items
        .into_iter()
        .map(|x| match x {
            Value::Int(i) => Ok(i),
            other => Err(Diagnostic::error(
                "E0310",
                format!("an index over {} values is not supported yet", other.type_name()),
            )
            .at(range.span, "give an Integer range")
            .into()),
        })
        .collect()
}
