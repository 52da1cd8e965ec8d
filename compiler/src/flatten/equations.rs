//! Flattening, equations: the equations of every model instance, as scalar
//! flat equations with their origins.
//!
//! In: the instance tree and the variables already declared (through the
//! [`Flattener`] context). Out: `FlatEquation`s, initial equations and
//! asserts: `for` loops unrolled, `if`-equations with parameter conditions
//! chosen, array equations split into scalars, bindings of variables made
//! equations; `connect`s are recorded for `connect.rs`. Must not: reorder,
//! solve or eliminate equations.

use super::flat::*;
use super::{Flattener, Lowered};
use crate::builtins;
use crate::diagnostic::{Diagnostic, Span};
use crate::instantiate::classes::ClassId;
use crate::instantiate::eval::EvalError;
use crate::instantiate::{InstId, InstKind};
use crate::syntax::ast::{self, Equation, EquationKind, Expr, ExprKind};
use crate::value::Value;
use std::sync::Arc;

impl<'t, 'a, 'c> Flattener<'t, 'a, 'c> {
    /// Equations of a model instance and, recursively, of its components.
    pub(super) fn equations_of(&mut self, id: InstId) {
        let tree = self.tree;
        let node = tree.node(id);
        let InstKind::Model { class, equations, initial_equations } = &node.kind else { return };
        // Binding equations of this instance's variables.
        for &c in &node.children {
            self.binding_equations(c);
        }
        let mut env: Vec<(&'a str, i64)> = Vec::new();
        let component: Arc<str> = Arc::from(tree.path(id));
        for (eq, lexical) in equations {
            let origin = self.origin_of(&component, *lexical);
            self.equation(eq, id, *lexical, &origin, &mut env, false);
        }
        for (eq, lexical) in initial_equations {
            let origin = self.origin_of(&component, *lexical);
            self.equation(eq, id, *lexical, &origin, &mut env, true);
        }
        let _ = class;
        for &c in &node.children {
            self.equations_in(c);
        }
    }

    /// The origin of equations written in class `lexical` for `component`.
    fn origin_of(&mut self, component: &Arc<str>, lexical: ClassId) -> OriginKind {
        let class = self.intern(self.classes.full_name(lexical));
        OriginKind::Equation { component: component.clone(), class }
    }

    fn equations_in(&mut self, id: InstId) {
        let node = self.tree.node(id);
        match node.kind {
            InstKind::Model { .. } => self.equations_of(id),
            InstKind::Array { .. } => {
                for &c in &node.children {
                    self.equations_in(c);
                }
            }
            _ => {}
        }
    }

    fn binding_equations(&mut self, id: InstId) {
        let tree = self.tree;
        let node = tree.node(id);
        match &node.kind {
            InstKind::Array { .. } => {
                for &c in &node.children {
                    self.binding_equations(c);
                }
            }
            InstKind::Scalar { binding: Some(b), .. } => {
                let Some(vid) = self.var_of[id.0 as usize] else { return };
                if !self.model.variables[vid.0 as usize].is_unknown()
                    && !self.model.variables[vid.0 as usize].external_input
                {
                    return;
                }
                if self.model.variables[vid.0 as usize].external_input {
                    // A binding makes a top-level input an ordinary variable.
                    self.model.variables[vid.0 as usize].external_input = false;
                }
                match self.lower_binding(b) {
                    Ok(rhs) => self.model.equations.push(FlatEquation {
                        lhs: FExpr::Var(vid),
                        rhs,
                        origin: Origin { kind: OriginKind::Binding { variable: vid }, span: b.expr.span },
                    }),
                    Err(e) => self.report(e),
                }
            }
            _ => {}
        }
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn equation(
        &mut self,
        eq: &'a Equation,
        scope: InstId,
        lexical: ClassId,
        origin: &OriginKind,
        env: &mut Vec<(&'a str, i64)>,
        initial: bool,
    ) {
        let outer = self.eval.lexical.replace(lexical);
        self.equation_in(eq, scope, lexical, origin, env, initial);
        self.eval.lexical = outer;
    }

    /// [`Self::equation`], with names looked up in class `lexical`.
    #[allow(clippy::too_many_arguments)]
    fn equation_in(
        &mut self,
        eq: &'a Equation,
        scope: InstId,
        lexical: ClassId,
        origin: &OriginKind,
        env: &mut Vec<(&'a str, i64)>,
        initial: bool,
    ) {
        match &eq.kind {
            // Became the binding of the parameters it computes.
            EquationKind::Simple { .. }
                if initial && self.tree.computed_by_initial_equations.contains(&(scope, eq as *const Equation)) => {}
            EquationKind::Simple { lhs: ast_tuple @ Expr { kind: ExprKind::Tuple(targets), .. }, rhs } => {
                let outputs = match self.lower_call_outputs(rhs, scope, env) {
                    Ok(o) => o,
                    Err(e) => return self.report(e),
                };
                if targets.len() > outputs.len() {
                    self.diags.push(
                        Diagnostic::error(
                            "E0306",
                            format!("{} outputs are assigned, the function has {}", targets.len(), outputs.len()),
                        )
                        .at(ast_tuple.span, "too many outputs"),
                    );
                    return;
                }
                for (target, value) in targets.iter().zip(outputs) {
                    let Some(target) = target else { continue };
                    match self.lower(target, scope, env) {
                        Ok(l) => {
                            let origin = Origin { kind: origin.clone(), span: eq.span };
                            self.push_equations(l, value, origin, eq.span, initial);
                        }
                        Err(e) => self.report(e),
                    }
                }
            }
            EquationKind::Simple { lhs, rhs } => {
                let l = self.lower(lhs, scope, env);
                let r = self.lower(rhs, scope, env);
                let (l, r) = match (l, r) {
                    (Ok(l), Ok(r)) => (l, r),
                    (l, r) => {
                        if let Err(e) = l {
                            self.report(e);
                        }
                        if let Err(e) = r {
                            self.report(e);
                        }
                        return;
                    }
                };
                let origin = Origin { kind: origin.clone(), span: eq.span };
                self.push_equations(l, r, origin, eq.span, initial);
            }
            EquationKind::Connect { a, b } => {
                if initial {
                    self.diags.push(
                        Diagnostic::error("E0302", "`connect` is not allowed in an initial equation section")
                            .at(eq.span, "move this to the `equation` section"),
                    );
                    return;
                }
                self.record_connect(a, b, scope, env, eq.span);
            }
            EquationKind::For { indices, body } => {
                self.for_equation(indices, body, scope, lexical, origin, env, initial)
            }
            EquationKind::If { branches, otherwise } => {
                let conditions = branches.iter().map(|(c, _)| c);
                if self.defer_if_graph(eq, conditions, scope, lexical, origin, env, initial) {
                    return;
                }
                for (k, (cond, eqs)) in branches.iter().enumerate() {
                    match self.eval.eval(self.tree.ctx(self.classes), cond, scope, env) {
                        Ok(Value::Bool(true)) => {
                            for e in eqs {
                                self.equation(e, scope, lexical, origin, env, initial);
                            }
                            return;
                        }
                        Ok(Value::Bool(false)) => {}
                        Ok(v) => {
                            self.diags.push(
                                Diagnostic::error(
                                    "E0306",
                                    format!("condition must be Boolean, found {}", v.type_name()),
                                )
                                .at(cond.span, "not a Boolean"),
                            );
                            return;
                        }
                        Err(EvalError::NotParameter { .. }) => {
                            let rest = IfBranches { branches: &branches[k..], otherwise, span: eq.span };
                            self.varying_if_equation(rest, scope, lexical, origin, env, initial);
                            return;
                        }
                        Err(e) => {
                            self.report(e);
                            return;
                        }
                    }
                }
                for e in otherwise {
                    self.equation(e, scope, lexical, origin, env, initial);
                }
            }
            EquationKind::Call(call) => self.call_equation(call, scope, origin, env, eq.span),
            EquationKind::When { branches } => self.when_equation(eq, branches, scope, lexical, origin, env, initial),
        }
    }

    /// An `if`-equation whose conditions vary in time (from the first
    /// that is not a parameter expression on): every branch must give as
    /// many scalar equations, and the i-th equation of the result is the
    /// i-th of whichever branch holds, `lhs = rhs` written as
    /// `(if c1 then l1 elseif … else le) = (if c1 then r1 elseif … else re)`
    /// (the same residual in each branch). The conditions' relations are
    /// event relations, as in if-expressions.
    #[allow(clippy::too_many_arguments)]
    fn varying_if_equation(
        &mut self,
        rest: IfBranches<'a>,
        scope: InstId,
        lexical: ClassId,
        origin: &OriginKind,
        env: &mut Vec<(&'a str, i64)>,
        initial: bool,
    ) {
        let mut conditions = Vec::new();
        for (cond, _) in rest.branches {
            match self.lower(cond, scope, env) {
                Ok(Lowered::Scalar(c)) => conditions.push(c),
                Ok(Lowered::Array(_) | Lowered::Record(_)) => {
                    self.diags
                        .push(Diagnostic::error("E0306", "an `if` condition must be a scalar").at(cond.span, "array"));
                    return;
                }
                Err(e) => {
                    self.report(e);
                    return;
                }
            }
        }
        let bodies: Vec<&'a [Equation]> =
            rest.branches.iter().map(|(_, eqs)| eqs.as_slice()).chain(std::iter::once(rest.otherwise)).collect();
        let mut flat: Vec<Vec<FlatEquation>> = Vec::new();
        for body in &bodies {
            let (eqs_before, asserts_before, connects_before, whens_before) =
                (self.target(initial).len(), self.model.asserts.len(), self.connects.len(), self.model.whens.len());
            for e in *body {
                self.equation(e, scope, lexical, origin, env, initial);
            }
            if self.model.whens.len() > whens_before {
                self.model.whens.truncate(whens_before);
                self.diags.push(
                    Diagnostic::error("E0315", "a `when` equation cannot be inside an `if`-equation whose condition varies in time")
                        .at(rest.span, "this if-equation")
                        .hint("put the `if` inside the `when`, or make the condition a parameter expression (Modelica §8.3.5)"),
                );
            }
            if self.model.asserts.len() > asserts_before || self.connects.len() > connects_before {
                self.model.asserts.truncate(asserts_before);
                self.connects.truncate(connects_before);
                self.diags.push(
                    Diagnostic::error(
                        "E0310",
                        "`assert` and `connect` inside an `if`-equation whose condition varies in time are not supported yet",
                    )
                    .at(rest.span, "this if-equation"),
                );
            }
            flat.push(self.target(initial).split_off(eqs_before));
        }
        if self.diags.iter().any(|d| d.is_error()) {
            // An error in a branch (here, or reported once for an earlier
            // instance) leaves it short of equations: its count would
            // mislead, and the compilation fails anyway.
            return;
        }
        let counts: Vec<usize> = flat.iter().map(|f| f.len()).collect();
        if counts.iter().any(|n| *n != counts[0]) {
            self.diags.push(
                Diagnostic::error(
                    "E0306",
                    format!(
                        "the branches of an `if`-equation whose condition varies in time must give as many equations (they give {})",
                        counts.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(", ")
                    ),
                )
                .at(rest.span, "this if-equation")
                .hint("give every branch, `else` included, the same number of equations"),
            );
            return;
        }
        let mut per_branch: Vec<std::vec::IntoIter<FlatEquation>> = flat.into_iter().map(|f| f.into_iter()).collect();
        for _ in 0..counts[0] {
            let row: Vec<FlatEquation> = per_branch.iter_mut().filter_map(|it| it.next()).collect();
            let Some((last, branches)) = row.split_last() else { continue };
            // `u = a` in one branch and `u = b` in the other: `u = if … then
            // a else b`; other pairs as residuals, `0 = if … then l1 - r1 …`.
            let same_lhs = branches.iter().all(|e| e.lhs == last.lhs);
            let residual = |e: &FlatEquation| FExpr::binary(BinOp::Sub, e.lhs.clone(), e.rhs.clone());
            let (lhs, mut rhs) =
                if same_lhs { (last.lhs.clone(), last.rhs.clone()) } else { (FExpr::Const(0.0), residual(last)) };
            for (eq, cond) in branches.iter().zip(&conditions).rev() {
                let this = if same_lhs { eq.rhs.clone() } else { residual(eq) };
                rhs = FExpr::If(Box::new(cond.clone()), Box::new(this), Box::new(rhs));
            }
            let origin = branches.first().map_or_else(|| last.origin.clone(), |e| e.origin.clone());
            self.target(initial).push(FlatEquation { lhs, rhs, origin });
        }
    }

    /// The equations an equation section adds to.
    fn target(&mut self, initial: bool) -> &mut Vec<FlatEquation> {
        if initial {
            &mut self.model.initial_equations
        } else {
            &mut self.model.equations
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn for_equation(
        &mut self,
        indices: &'a [(ast::Ident, Option<Expr>)],
        body: &'a [Equation],
        scope: InstId,
        lexical: ClassId,
        origin: &OriginKind,
        env: &mut Vec<(&'a str, i64)>,
        initial: bool,
    ) {
        let Some(((ident, range), rest)) = indices.split_first() else {
            for e in body {
                self.equation(e, scope, lexical, origin, env, initial);
            }
            return;
        };
        let Some(range) = range else {
            self.diags.push(
                Diagnostic::error("E0310", "a `for` loop needs a range: `for i in 1:n loop`")
                    .at(ident.span, "range missing"),
            );
            return;
        };
        let values = match self.eval.eval(self.tree.ctx(self.classes), range, scope, env) {
            Ok(Value::Array(items)) => items,
            Ok(v) => {
                self.diags.push(
                    Diagnostic::error(
                        "E0306",
                        format!("a `for` range must be an array or `a:b`, found {}", v.type_name()),
                    )
                    .at(range.span, "not a range"),
                );
                return;
            }
            Err(EvalError::NotParameter { name, span: s }) => {
                self.diags.push(
                    Diagnostic::error("E0305", "a `for` range must be a parameter expression")
                        .at(range.span, "depends on a variable")
                        .also(s, format!("`{name}` varies in time")),
                );
                return;
            }
            Err(e) => {
                self.report(e);
                return;
            }
        };
        for v in values {
            let Value::Int(i) = v else {
                self.diags.push(
                    Diagnostic::error("E0306", format!("`for` loops run over Integers, found {}", v.type_name()))
                        .at(range.span, "not an Integer range"),
                );
                return;
            };
            env.push((ident.name.as_str(), i));
            let before = self.diags.len();
            if rest.is_empty() {
                for e in body {
                    self.equation(e, scope, lexical, origin, env, initial);
                }
            } else {
                self.for_equation(rest, body, scope, lexical, origin, env, initial);
            }
            env.pop();
            // One error per loop body is enough: the others repeat it.
            if self.diags.len() > before {
                return;
            }
        }
    }

    pub(super) fn call_equation(
        &mut self,
        call: &'a Expr,
        scope: InstId,
        origin: &OriginKind,
        env: &mut Vec<(&'a str, i64)>,
        span: Span,
    ) {
        // A lone expression was reported by the parser.
        let ExprKind::Call { func, args: given, named } = &call.kind else { return };
        if matches!(func.dotted().as_str(), "reinit" | "terminate") {
            self.when_call(call, scope, env, span);
            return;
        }
        if crate::builtins::not_yet(&func.dotted()) {
            self.diags.push(builtins::unknown_function(func));
            return;
        }
        if self.connections_statement(call, scope, env) {
            return;
        }
        if func.dotted() != "assert" {
            self.diags.push(
                Diagnostic::error("E0310", format!("`{}(...)` cannot stand as an equation", func.dotted()))
                    .at(call.span, "only `assert(...)` can be called as an equation")
                    .hint("write `lhs = rhs;`"),
            );
            return;
        }
        let bound = match builtins::bind_arguments(func, given, named, call.span) {
            Ok(b) => b,
            Err(d) => {
                self.diags.push(d);
                return;
            }
        };
        let (Some(condition), Some(message_expr)) = (bound[0], bound[1]) else {
            self.diags.push(
                Diagnostic::error("E0306", "`assert` takes a condition and a message")
                    .at(call.span, "write `assert(condition, \"message\")`"),
            );
            return;
        };
        let args: [&'a Expr; 2] = [condition, message_expr];
        // `level = AssertionLevel.warning`: a failure is a warning.
        let warning = match bound[2] {
            None => false,
            Some(level) => match self.eval.eval(self.tree.ctx(self.classes), level, scope, env) {
                Ok(Value::Enum(l)) if l.ty == "AssertionLevel" && l.literal == "warning" => true,
                Ok(Value::Enum(l)) if l.ty == "AssertionLevel" && l.literal == "error" => false,
                Ok(_) => {
                    self.diags.push(
                        Diagnostic::error("E0306", "the level of `assert` must be an `AssertionLevel`")
                            .at(level.span, "write `AssertionLevel.error` or `AssertionLevel.warning`"),
                    );
                    return;
                }
                Err(e) => {
                    self.report(e);
                    return;
                }
            },
        };
        let message = match self.eval.eval(self.tree.ctx(self.classes), args[1], scope, env) {
            Ok(Value::Str(s)) => s,
            Ok(v) => {
                self.diags.push(
                    Diagnostic::error(
                        "E0306",
                        format!("the message of `assert` must be a String, found {}", v.type_name()),
                    )
                    .at(args[1].span, "not a String"),
                );
                return;
            }
            // Built from variables (`"s = " + String(s)`): its literal
            // parts, the rest written `…`.
            Err(EvalError::NotParameter { .. }) => message_template(args[1]),
            Err(e) => {
                self.report(e);
                return;
            }
        };
        // An assert on parameters is checked now, for the compiled values,
        // and kept in the flat model, so that the runtime checks it again
        // for values set at run time: it does not make them structural.
        self.eval.not_structural = true;
        let evaluated = self.eval.eval(self.tree.ctx(self.classes), args[0], scope, env);
        self.eval.not_structural = false;
        match evaluated {
            Ok(Value::Bool(true)) => match self.lower(args[0], scope, env) {
                Ok(Lowered::Scalar(condition)) => {
                    let origin = Origin { kind: origin.clone(), span };
                    self.model.asserts.push(FlatAssert { condition, message, origin, warning });
                }
                // No flat form (it compares Strings, say): the runtime
                // cannot check it, so its parameters stay as compiled.
                _ => {
                    let _ = self.eval.eval(self.tree.ctx(self.classes), args[0], scope, env);
                }
            },
            Ok(Value::Bool(false)) => {
                let path = self.tree.path(scope);
                let whose = if path.is_empty() { String::new() } else { format!(" in `{path}`") };
                let mut d = if warning {
                    Diagnostic::warning("W0308", format!("assertion failed{whose} (level = warning): {message}"))
                } else {
                    Diagnostic::error("E0308", format!("assertion failed{whose}: {message}"))
                }
                .at(args[0].span, "this condition is false for the given parameters");
                if !path.is_empty() {
                    d = d.also(self.tree.node(scope).span, "for this component");
                }
                self.diags.push(d);
            }
            Ok(v) => self.diags.push(
                Diagnostic::error(
                    "E0306",
                    format!("the condition of `assert` must be Boolean, found {}", v.type_name()),
                )
                .at(args[0].span, "not a Boolean"),
            ),
            Err(EvalError::NotParameter { .. }) => match self.lower(args[0], scope, env) {
                Ok(Lowered::Scalar(condition)) => {
                    let origin = Origin { kind: origin.clone(), span };
                    self.model.asserts.push(FlatAssert { condition, message, origin, warning });
                }
                Ok(Lowered::Array(_) | Lowered::Record(_)) => self.diags.push(
                    Diagnostic::error("E0306", "the condition of `assert` must be a scalar").at(args[0].span, "array"),
                ),
                Err(e) => self.report(e),
            },
            Err(e) => self.report(e),
        }
    }

    /// Pairs the sides of an (array) equation into scalar equations.
    pub(super) fn push_equations(&mut self, l: Lowered, r: Lowered, origin: Origin, span: Span, initial: bool) {
        match (l, r) {
            (Lowered::Scalar(lhs), Lowered::Scalar(rhs)) => {
                let eq = FlatEquation { lhs, rhs, origin };
                if initial {
                    self.model.initial_equations.push(eq);
                } else {
                    self.model.equations.push(eq);
                }
            }
            (Lowered::Array(a), Lowered::Array(b)) if a.len() == b.len() => {
                for (x, y) in a.into_iter().zip(b) {
                    self.push_equations(x, y, origin.clone(), span, initial);
                }
            }
            // A record equation is one equation per field.
            (Lowered::Record(a), Lowered::Record(b)) => match a.pair_with(*b, span) {
                Ok((_, pairs)) => {
                    for (_, x, y) in pairs {
                        self.push_equations(x, y, origin.clone(), span, initial);
                    }
                }
                Err(e) => self.report(e),
            },
            (a, b) => {
                let shape = |x: &Lowered| match x {
                    Lowered::Scalar(_) => "a scalar".to_string(),
                    Lowered::Array(v) => format!("an array of {}", v.len()),
                    Lowered::Record(r) => format!("a record `{}`", r.class),
                };
                self.diags.push(
                    Diagnostic::error(
                        "E0306",
                        format!("the two sides of this equation differ in size: {} and {}", shape(&a), shape(&b)),
                    )
                    .at(span, "size mismatch"),
                );
            }
        }
    }
}

/// The text of a message that depends on variables: its string literals,
/// and `…` for each other part of the `+` chain.
fn message_template(e: &Expr) -> String {
    let mut out = String::new();
    let mut stack = vec![e];
    while let Some(e) = stack.pop() {
        match &e.kind {
            ExprKind::String(s) => out.push_str(s),
            ExprKind::Binary { op: ast::BinOp::Add, lhs, rhs } => {
                stack.push(rhs);
                stack.push(lhs);
            }
            _ => out.push('…'),
        }
    }
    out
}

/// The branches of an `if`-equation from one on, with its `else`.
struct IfBranches<'a> {
    branches: &'a [(Expr, Vec<Equation>)],
    otherwise: &'a [Equation],
    span: Span,
}
