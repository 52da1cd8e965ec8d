//! Flattening, hybrid constructs: `when`-equations, `algorithm` and
//! `initial algorithm` sections, and the event operators `pre`, `edge`,
//! `change`, `sample` (with `reinit` and `terminate`, which are statements).
//!
//! In: the AST of those constructs in a model instance (through the
//! [`Flattener`] context), and `InstanceTree::algorithms`. Out: the flat
//! model's `whens` (each branch's conditions, its `v = expr` equations and
//! its `reinit`/`assert`/`terminate` actions, with origins and spans),
//! `algorithms` and `initial_algorithms` (statements over flat variables,
//! `for` loops unrolled, with the distinct variables each section assigns),
//! and `FExpr::Event` nodes. Checks the rules the balance check relies on
//! (specification §8.3.5): the left side of an equation in a `when` is a
//! variable, every branch assigns the same variables, `when`s are not
//! nested and not in initial equations (E0315). Must not: simulate,
//! reorder or solve anything; the balance check counts what this builds
//! (`balance.rs`), the structural stages turn the `when`s into the reduced
//! system's discrete part (`structure/reduced/discrete.rs`) and refuse
//! what is not simulated yet (`FlatModel::first_hybrid`: algorithm
//! sections, `sample`).

use super::flat::*;
use super::{Flattener, Lowered, R};
use crate::builtins;
use crate::diagnostic::{Diagnostic, Span};
use crate::instantiate::classes::ClassId;
use crate::instantiate::eval::EvalError;
use crate::instantiate::InstId;
use crate::syntax::ast::{self, Equation, Expr, ExprKind, Statement, StatementKind};
use crate::value::Value;
use std::collections::HashSet;
use std::sync::Arc;

/// What a statement list is inside of, and what the section assigns.
#[derive(Default)]
struct Section {
    assigned: Vec<VarId>,
    seen: HashSet<VarId>,
    in_when: bool,
    loops: usize,
}

fn e0315(message: impl Into<String>, span: Span, label: &str) -> Diagnostic {
    Diagnostic::error("E0315", message).at(span, label.to_string())
}

impl<'t, 'a, 'c> Flattener<'t, 'a, 'c> {
    /// `pre(v)`, `edge(b)`, `change(v)`, `sample(start, interval)`; `reinit`
    /// and `terminate` in an expression are errors (they are statements).
    pub(super) fn lower_event(
        &mut self,
        e: &'a Expr,
        name: &str,
        bound: &[Option<&'a Expr>],
        scope: InstId,
        env: &[(&'a str, i64)],
    ) -> R<Lowered> {
        let func = match &e.kind {
            ExprKind::Call { func, .. } => func,
            _ => return Err(EvalError::Silent),
        };
        let arg = |i: usize| builtins::required(bound, i, func, e.span);
        let op = match name {
            "pre" => EventOp::Pre,
            "edge" => EventOp::Edge,
            "change" => EventOp::Change,
            "sample" => {
                let mut scalars = Vec::new();
                for i in 0..2 {
                    let a = arg(i)?;
                    match self.lower(a, scope, env)? {
                        Lowered::Scalar(x) => scalars.push(x),
                        Lowered::Array(_) | Lowered::Record(_) => {
                            return Err(Diagnostic::error("E0306", "the arguments of `sample` are scalars")
                                .at(a.span, "an array")
                                .into())
                        }
                    }
                }
                return Ok(Lowered::Scalar(FExpr::Event(EventOp::Sample, scalars)));
            }
            _ => {
                return Err(e0315(
                    format!("`{name}(...)` is a statement, not a value"),
                    e.span,
                    "used in an expression",
                )
                .hint(format!("write `{name}(...);` on its own inside a `when`"))
                .into())
            }
        };
        let a = arg(0)?;
        let x = self.lower(a, scope, env)?;
        self.map_event(op, x, a.span)
    }

    fn map_event(&mut self, op: EventOp, x: Lowered, span: Span) -> R<Lowered> {
        match x {
            Lowered::Record(mut r) => {
                for (_, f) in &mut r.fields {
                    *f = self.map_event(op, std::mem::replace(f, Lowered::Array(Vec::new())), span)?;
                }
                Ok(Lowered::Record(r))
            }
            Lowered::Array(items) => {
                Ok(Lowered::Array(items.into_iter().map(|i| self.map_event(op, i, span)).collect::<R<Vec<_>>>()?))
            }
            Lowered::Scalar(FExpr::Var(v)) if self.model.var(v).is_unknown() || self.model.var(v).external_input => {
                Ok(Lowered::Scalar(FExpr::Event(op, vec![FExpr::Var(v)])))
            }
            // A parameter or constant does not change at events.
            Lowered::Scalar(k @ (FExpr::Var(_) | FExpr::Const(_) | FExpr::Bool(_))) => Ok(Lowered::Scalar(match op {
                EventOp::Pre => k,
                _ => FExpr::Bool(false),
            })),
            Lowered::Scalar(_) => {
                Err(Diagnostic::error("E0306", format!("the argument of `{}` must be a variable", op.name()))
                    .at(span, "not a variable")
                    .hint("Modelica allows only a component reference here, e.g. `pre(x)`")
                    .into())
            }
        }
    }

    /// A `when`-equation with its `elsewhen` branches.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn when_equation(
        &mut self,
        eq: &'a Equation,
        branches: &'a [(Expr, Vec<Equation>)],
        scope: InstId,
        lexical: ClassId,
        origin: &OriginKind,
        env: &mut Vec<(&'a str, i64)>,
        initial: bool,
    ) {
        if initial {
            self.diags.push(
                e0315("a `when` equation cannot be in an initial equation section", eq.span, "when equation").hint(
                    "use `when initial() then` in the `equation` section, or write the initial equations plainly",
                ),
            );
            return;
        }
        if self.when_actions.is_some() {
            self.diags.push(
                e0315("`when` equations cannot be nested", eq.span, "inside another when equation")
                    .hint("use `elsewhen`, or combine the conditions"),
            );
            return;
        }
        let errors_before = self.error_count();
        let mut out = Vec::with_capacity(branches.len());
        for (cond, body) in branches {
            let conditions = match self.lower(cond, scope, env) {
                Ok(c) => match scalars(c) {
                    Some(cs) => cs,
                    None => {
                        self.diags.push(
                            Diagnostic::error("E0306", "a `when` condition is a Boolean or a vector of them")
                                .at(cond.span, "nested array"),
                        );
                        return;
                    }
                },
                Err(e) => {
                    self.report(e);
                    return;
                }
            };
            let (eqs_before, asserts_before, connects_before) =
                (self.model.equations.len(), self.model.asserts.len(), self.connects.len());
            self.when_actions = Some(Vec::new());
            for e in body {
                self.equation(e, scope, lexical, origin, env, false);
            }
            let mut actions = self.when_actions.take().unwrap_or_default();
            let equations = self.model.equations.split_off(eqs_before);
            for a in self.model.asserts.split_off(asserts_before) {
                let kind = FlatStatementKind::Assert { condition: a.condition, message: a.message, warning: a.warning };
                actions.push(FlatStatement { kind, span: a.origin.span });
            }
            if self.connects.len() > connects_before {
                self.connects.truncate(connects_before);
                self.diags.push(e0315("`connect` cannot be inside a `when` equation", eq.span, "this when equation"));
            }
            out.push(WhenBranch { conditions, equations, actions });
        }
        if self.error_count() > errors_before {
            return;
        }
        // Every left side a variable (§8.3.5.1), and every branch the same set.
        let mut sets: Vec<Vec<VarId>> = Vec::with_capacity(out.len());
        for b in &out {
            let mut set = Vec::with_capacity(b.equations.len());
            for e in &b.equations {
                match e.lhs {
                    FExpr::Var(v) if self.model.var(v).is_unknown() => set.push(v),
                    _ => {
                        self.diags.push(
                            e0315(
                                format!(
                                    "the left side of an equation in a `when` must be a variable, not `{}`",
                                    self.model.expr_text(&e.lhs)
                                ),
                                e.origin.span,
                                "this equation",
                            )
                            .hint("write `v = expression;`, with the variable `v` that the when equation assigns"),
                        );
                        return;
                    }
                }
            }
            set.sort_unstable();
            set.dedup();
            sets.push(set);
        }
        if let Some(k) = sets.iter().position(|s| *s != sets[0]) {
            let names = |set: &[VarId]| -> String {
                if set.is_empty() {
                    "nothing".to_string()
                } else {
                    set.iter().map(|v| format!("`{}`", self.model.var(*v).name)).collect::<Vec<_>>().join(", ")
                }
            };
            let d = e0315(
                "the branches of a `when` equation must assign the same variables",
                eq.span,
                "this when equation",
            )
            .also(branches[k].0.span, format!("this branch assigns {}", names(&sets[k])))
            .note(format!("the `when` branch assigns {}", names(&sets[0])))
            .hint("assign every variable in every branch (`v = pre(v)` keeps a value), Modelica §8.3.5");
            self.diags.push(d);
            return;
        }
        self.model.whens.push(FlatWhen { branches: out, origin: Origin { kind: origin.clone(), span: eq.span } });
    }

    fn error_count(&self) -> usize {
        self.diags.iter().filter(|d| d.is_error()).count()
    }

    /// `reinit(x, e)` and `terminate(message)` standing as equations or
    /// statements: allowed inside a `when` only.
    pub(super) fn when_call(&mut self, call: &'a Expr, scope: InstId, env: &[(&'a str, i64)], span: Span) {
        match self.when_statement_call(call, scope, env, span) {
            Ok(Some(st)) => match &mut self.when_actions {
                Some(actions) => actions.push(st),
                None => self.diags.push(
                    e0315(
                        format!(
                            "`{}` can only be used inside a `when`",
                            if matches!(st.kind, FlatStatementKind::Reinit { .. }) { "reinit" } else { "terminate" }
                        ),
                        span,
                        "outside a when",
                    )
                    .hint("write it in a `when condition then ... end when;`"),
                ),
            },
            Ok(None) => {}
            Err(e) => self.report(e),
        }
    }

    /// The statement of a `reinit` or `terminate` call.
    fn when_statement_call(
        &mut self,
        call: &'a Expr,
        scope: InstId,
        env: &[(&'a str, i64)],
        span: Span,
    ) -> R<Option<FlatStatement>> {
        let ExprKind::Call { func, args, named } = &call.kind else { return Ok(None) };
        let bound = builtins::bind_arguments(func, args, named, call.span)?;
        let arg = |i: usize| builtins::required(&bound, i, func, call.span);
        if func.dotted() == "terminate" {
            let m = arg(0)?;
            let message = match self.eval.eval(self.tree.ctx(self.classes), m, scope, env)? {
                Value::Str(s) => s,
                v => {
                    return Err(Diagnostic::error(
                        "E0306",
                        format!("the message of `terminate` must be a String, found {}", v.type_name()),
                    )
                    .at(m.span, "not a String")
                    .into())
                }
            };
            return Ok(Some(FlatStatement { kind: FlatStatementKind::Terminate { message }, span }));
        }
        let (x, value) = (arg(0)?, arg(1)?);
        let var = match self.lower(x, scope, env)? {
            Lowered::Scalar(FExpr::Var(v)) if self.model.var(v).variability == Variability::Continuous => v,
            _ => {
                return Err(e0315(
                    "the first argument of `reinit` must be a continuous Real variable",
                    x.span,
                    "not a state",
                )
                .hint("`reinit(x, e)` restarts a state `x` (a variable that appears differentiated) at `e`")
                .into())
            }
        };
        let value = match self.lower(value, scope, env)? {
            Lowered::Scalar(v) => v,
            Lowered::Array(_) | Lowered::Record(_) => {
                return Err(Diagnostic::error("E0306", "`reinit` of a scalar takes a scalar value")
                    .at(value.span, "an array")
                    .into())
            }
        };
        Ok(Some(FlatStatement { kind: FlatStatementKind::Reinit { var, value }, span }))
    }

    /// Flattens every algorithm section of the instance tree.
    pub(super) fn algorithms(&mut self) {
        let tree = self.tree;
        for alg in &tree.algorithms {
            let component: Arc<str> = Arc::from(tree.path(alg.instance));
            let class = self.intern(self.classes.full_name(alg.lexical));
            let origin = Origin { kind: OriginKind::Equation { component, class }, span: alg.section.span };
            let outer = self.eval.lexical.replace(alg.lexical);
            let mut section = Section::default();
            let mut env = Vec::new();
            let statements = self.statements(&alg.section.statements, alg.instance, &mut env, &mut section);
            self.eval.lexical = outer;
            let flat = FlatAlgorithm { statements, assigned: section.assigned, origin, unsupported: None };
            if alg.initial {
                self.model.initial_algorithms.push(flat);
            } else {
                self.model.algorithms.push(flat);
            }
        }
    }

    fn statements(
        &mut self,
        stmts: &'a [Statement],
        scope: InstId,
        env: &mut Vec<(&'a str, i64)>,
        section: &mut Section,
    ) -> Vec<FlatStatement> {
        let mut out = Vec::with_capacity(stmts.len());
        for st in stmts {
            self.statement(st, scope, env, section, &mut out);
        }
        out
    }

    fn statement(
        &mut self,
        st: &'a Statement,
        scope: InstId,
        env: &mut Vec<(&'a str, i64)>,
        section: &mut Section,
        out: &mut Vec<FlatStatement>,
    ) {
        let span = st.span;
        match &st.kind {
            StatementKind::Assign { lhs, rhs } => {
                let (l, r) = match (self.lower_ref(lhs, scope, env), self.lower(rhs, scope, env)) {
                    (Ok(l), Ok(r)) => (l, r),
                    (l, r) => {
                        for e in [l.err(), r.err()].into_iter().flatten() {
                            self.report(e);
                        }
                        return;
                    }
                };
                self.assignments(l, r, span, section, out);
            }
            StatementKind::Call(call) => self.call_statement(call, scope, env, span, section, out),
            StatementKind::TupleAssign { call, .. } => {
                // The call is a function's (E0310 until functions are supported).
                match self.lower(call, scope, env) {
                    Err(e) => self.report(e),
                    Ok(_) => self.report_unsupported(
                        Diagnostic::error("E0310", "`(a, b) := f(...)` is not supported yet")
                            .at(span, "tuple assignment"),
                    ),
                }
            }
            StatementKind::If { branches, otherwise } => {
                let mut varying: Vec<(FExpr, Vec<FlatStatement>)> = Vec::new();
                for (cond, body) in branches {
                    match self.eval.eval(self.tree.ctx(self.classes), cond, scope, env) {
                        Ok(Value::Bool(true)) => {
                            let body = self.statements(body, scope, env, section);
                            if varying.is_empty() {
                                out.extend(body);
                            } else {
                                let kind = FlatStatementKind::If { branches: varying, otherwise: body };
                                out.push(FlatStatement { kind, span });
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
                        Err(EvalError::NotParameter { .. }) => match self.lower(cond, scope, env) {
                            Ok(Lowered::Scalar(c)) => {
                                let body = self.statements(body, scope, env, section);
                                varying.push((c, body));
                            }
                            Ok(Lowered::Array(_) | Lowered::Record(_)) => {
                                self.diags.push(
                                    Diagnostic::error("E0306", "an `if` condition must be a scalar")
                                        .at(cond.span, "array"),
                                );
                                return;
                            }
                            Err(e) => {
                                self.report(e);
                                return;
                            }
                        },
                        Err(e) => {
                            self.report(e);
                            return;
                        }
                    }
                }
                let otherwise = self.statements(otherwise, scope, env, section);
                if varying.is_empty() {
                    out.extend(otherwise);
                } else {
                    out.push(FlatStatement { kind: FlatStatementKind::If { branches: varying, otherwise }, span });
                }
            }
            StatementKind::For { indices, body } => {
                if let Some(st) = self.for_statement(indices, body, scope, env, section, span) {
                    out.push(st);
                }
            }
            StatementKind::While { condition, body } => {
                let condition = match self.lower(condition, scope, env) {
                    Ok(Lowered::Scalar(c)) => c,
                    Ok(Lowered::Array(_) | Lowered::Record(_)) => {
                        self.diags.push(
                            Diagnostic::error("E0306", "a `while` condition must be a scalar")
                                .at(condition.span, "array"),
                        );
                        return;
                    }
                    Err(e) => {
                        self.report(e);
                        return;
                    }
                };
                section.loops += 1;
                let body = self.statements(body, scope, env, section);
                section.loops -= 1;
                out.push(FlatStatement { kind: FlatStatementKind::While { condition, body }, span });
            }
            StatementKind::When { branches } => {
                if section.in_when {
                    self.diags.push(
                        e0315("`when` statements cannot be nested", span, "inside another when statement")
                            .hint("use `elsewhen`, or combine the conditions"),
                    );
                    return;
                }
                let mut flat = Vec::with_capacity(branches.len());
                for (cond, body) in branches {
                    let conditions = match self.lower(cond, scope, env).map(scalars) {
                        Ok(Some(cs)) => cs,
                        Ok(None) => {
                            self.diags.push(
                                Diagnostic::error("E0306", "a `when` condition is a Boolean or a vector of them")
                                    .at(cond.span, "nested array"),
                            );
                            return;
                        }
                        Err(e) => {
                            self.report(e);
                            return;
                        }
                    };
                    section.in_when = true;
                    let body = self.statements(body, scope, env, section);
                    section.in_when = false;
                    flat.push((conditions, body));
                }
                out.push(FlatStatement { kind: FlatStatementKind::When { branches: flat }, span });
            }
            StatementKind::Break => {
                if section.loops == 0 {
                    self.diags.push(e0315("`break` outside a loop", span, "not in a `for` or `while`"));
                    return;
                }
                out.push(FlatStatement { kind: FlatStatementKind::Break, span });
            }
            StatementKind::Return => out.push(FlatStatement { kind: FlatStatementKind::Return, span }),
        }
    }

    /// `target := value`, element by element; records the assigned variables.
    fn assignments(&mut self, l: Lowered, r: Lowered, span: Span, section: &mut Section, out: &mut Vec<FlatStatement>) {
        match (l, r) {
            (Lowered::Scalar(FExpr::Var(target)), Lowered::Scalar(value)) if self.model.var(target).is_unknown() => {
                if section.seen.insert(target) {
                    section.assigned.push(target);
                }
                out.push(FlatStatement { kind: FlatStatementKind::Assign { target, value }, span });
            }
            (Lowered::Scalar(l), Lowered::Scalar(_)) => self.diags.push(
                e0315(
                    format!("only a variable can be assigned, not `{}`", self.model.expr_text(&l)),
                    span,
                    "this assignment",
                )
                .hint("parameters and constants are fixed; assign a variable"),
            ),
            (Lowered::Array(a), Lowered::Array(b)) if a.len() == b.len() => {
                for (x, y) in a.into_iter().zip(b) {
                    self.assignments(x, y, span, section, out);
                }
            }
            (Lowered::Record(a), Lowered::Record(b)) => match a.pair_with(*b, span) {
                Ok((_, pairs)) => {
                    for (_, x, y) in pairs {
                        self.assignments(x, y, span, section, out);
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
                        format!("the two sides of this assignment differ in size: {} and {}", shape(&a), shape(&b)),
                    )
                    .at(span, "size mismatch"),
                );
            }
        }
    }

    /// A call standing as a statement: `assert`, `terminate`, `reinit`.
    #[allow(clippy::too_many_arguments)]
    fn call_statement(
        &mut self,
        call: &'a Expr,
        scope: InstId,
        env: &mut Vec<(&'a str, i64)>,
        span: Span,
        section: &mut Section,
        out: &mut Vec<FlatStatement>,
    ) {
        let ExprKind::Call { func, .. } = &call.kind else { return };
        match func.dotted().as_str() {
            "assert" => {
                let before = self.model.asserts.len();
                // The origin is replaced by the statement's span below.
                let origin = OriginKind::Equation { component: Arc::from(""), class: Arc::from("") };
                self.call_equation(call, scope, &origin, env, span);
                for a in self.model.asserts.split_off(before) {
                    let kind =
                        FlatStatementKind::Assert { condition: a.condition, message: a.message, warning: a.warning };
                    out.push(FlatStatement { kind, span });
                }
            }
            name @ ("reinit" | "terminate") => match self.when_statement_call(call, scope, env, span) {
                Ok(Some(st)) if name == "terminate" || section.in_when => out.push(st),
                Ok(Some(_)) => self.diags.push(
                    e0315("`reinit` can only be used inside a `when`", span, "outside a when")
                        .hint("write it in a `when condition then ... end when;`"),
                ),
                Ok(None) => {}
                Err(e) => self.report(e),
            },
            _ => {
                let lexical = self.eval.lexical_of(&self.tree.nodes, scope);
                if let Err(d) = crate::instantiate::eval::resolve_function(self.tree.ctx(self.classes), lexical, func) {
                    self.report(EvalError::Diag(d));
                    return;
                }
                self.diags.push(
                    Diagnostic::error("E0310", format!("`{}(...)` cannot stand as a statement", func.dotted()))
                        .at(call.span, "a call without outputs")
                        .hint("assign its value: `x := f(...);`"),
                );
            }
        }
    }

    /// A `for` statement, unrolled: one iteration per value of the index;
    /// several indices nest, the first outermost.
    #[allow(clippy::too_many_arguments)]
    fn for_statement(
        &mut self,
        indices: &'a [(ast::Ident, Option<Expr>)],
        body: &'a [Statement],
        scope: InstId,
        env: &mut Vec<(&'a str, i64)>,
        section: &mut Section,
        span: Span,
    ) -> Option<FlatStatement> {
        let ((ident, range), rest) = indices.split_first()?;
        let Some(range) = range else {
            self.diags.push(
                Diagnostic::error("E0310", "a `for` loop needs a range: `for i in 1:n loop`")
                    .at(ident.span, "range missing"),
            );
            return None;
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
                return None;
            }
            Err(EvalError::NotParameter { name, span: s }) => {
                self.diags.push(
                    Diagnostic::error("E0305", "a `for` range must be a parameter expression")
                        .at(range.span, "depends on a variable")
                        .also(s, format!("`{name}` varies in time"))
                        .hint("use a `while` loop for a range known only at run time"),
                );
                return None;
            }
            Err(e) => {
                self.report(e);
                return None;
            }
        };
        let mut iterations = Vec::with_capacity(values.len());
        section.loops += 1;
        for v in values {
            let Value::Int(i) = v else {
                self.diags.push(
                    Diagnostic::error("E0306", format!("`for` loops run over Integers, found {}", v.type_name()))
                        .at(range.span, "not an Integer range"),
                );
                break;
            };
            env.push((ident.name.as_str(), i));
            let before = self.diags.len();
            let iteration = if rest.is_empty() {
                self.statements(body, scope, env, section)
            } else {
                self.for_statement(rest, body, scope, env, section, span).into_iter().collect()
            };
            env.pop();
            iterations.push(iteration);
            // One error per loop body is enough: the others repeat it.
            if self.diags.len() > before {
                break;
            }
        }
        section.loops -= 1;
        Some(FlatStatement { kind: FlatStatementKind::For { iterations }, span })
    }
}

/// The scalars of a condition: itself, or the elements of a vector.
fn scalars(x: Lowered) -> Option<Vec<FExpr>> {
    match x {
        Lowered::Scalar(c) => Some(vec![c]),
        Lowered::Record(_) => None,
        Lowered::Array(items) => items
            .into_iter()
            .map(|i| match i {
                Lowered::Scalar(c) => Some(c),
                Lowered::Array(_) | Lowered::Record(_) => None,
            })
            .collect(),
    }
}
