//! Flattening: the instance tree in, a [`FlatModel`] out — scalar variables
//! named by instance path, and scalar equations over them, each with its
//! origin. `for` loops are unrolled, `if`-equations with parameter
//! conditions resolved, array equations split into scalars, and `connect`
//! statements turned into connection-set equations (potentials equal, flows
//! summing to zero, unconnected flows zero).
//!
//! This stage must not reorder, solve or eliminate equations: the
//! structural stages do that and need every equation's origin.

pub mod balance;
pub mod flat;

use crate::builtins::{self, Func};
use crate::diagnostic::{Diagnostic, Span};
use crate::fmt::fmt_num;
use crate::instantiate::classes::{Builtin, ClassId, Classes};
use crate::instantiate::eval::{select, EvalError, Evaluator, Target};
use crate::instantiate::modification::Binding;
use crate::instantiate::{InstId, InstKind, InstanceTree};
use crate::syntax::ast::{self, ComponentRef, Equation, EquationKind, Expr, ExprKind, UnOp};
use crate::value::Value;
use flat::*;
use std::collections::HashMap;
use std::sync::Arc;

/// A lowered expression: a scalar, or an array of lowered expressions.
#[derive(Clone, Debug)]
enum Lowered {
    Scalar(FExpr),
    Array(Vec<Lowered>),
}

type R<T> = Result<T, EvalError>;

/// A `connect` after name resolution.
struct Connect {
    a: InstId,
    b: InstId,
    a_outside: bool,
    b_outside: bool,
    span: Span,
}

pub struct Flattener<'t, 'a, 'c> {
    tree: &'t InstanceTree<'a>,
    classes: &'c Classes<'a>,
    eval: Evaluator,
    var_of: Vec<Option<VarId>>,
    model: FlatModel,
    connects: Vec<Connect>,
    /// For each variable: is it a leaf of a connector?
    in_connector: Vec<bool>,
    /// Shared copies of repeated strings (units, doc strings, class names).
    strings: HashMap<String, Arc<str>>,
    diags: Vec<Diagnostic>,
}

/// Flattens an instance tree. Errors are appended to `diags`.
pub fn flatten<'a>(
    tree: &InstanceTree<'a>,
    classes: &Classes<'a>,
    eval: Evaluator,
    diags: &mut Vec<Diagnostic>,
) -> FlatModel {
    let root_def = classes.def(tree.root_class);
    let mut f = Flattener {
        tree,
        classes,
        eval,
        var_of: vec![None; tree.nodes.len()],
        model: FlatModel {
            name: classes.full_name(tree.root_class).to_string(),
            doc: root_def.doc.clone(),
            ..FlatModel::default()
        },
        connects: Vec::new(),
        in_connector: Vec::new(),
        strings: HashMap::new(),
        diags: Vec::new(),
    };
    let scalars = tree.nodes.iter().filter(|n| matches!(n.kind, InstKind::Scalar { .. })).count();
    f.model.variables.reserve_exact(scalars);
    f.in_connector.reserve_exact(scalars);
    f.declare_vars(tree.root, false, None);
    f.fill_attributes();
    f.equations_of(tree.root);
    f.connection_equations();
    f.model.experiment = experiment(tree, classes, &mut f.diags);
    f.mark_structural();
    diags.append(&mut f.diags);
    f.model
}

impl<'t, 'a, 'c> Flattener<'t, 'a, 'c> {
    /// Marks the parameters that shaped the model, and those their
    /// bindings depend on, as structural.
    fn mark_structural(&mut self) {
        let mut stack: Vec<VarId> = self.eval.structural.iter().filter_map(|id| self.var_of[id.0 as usize]).collect();
        let mut seen = vec![false; self.model.variables.len()];
        while let Some(v) = stack.pop() {
            if std::mem::replace(&mut seen[v.0 as usize], true) {
                continue;
            }
            let var = &mut self.model.variables[v.0 as usize];
            var.structural = true;
            if let Some(b) = &var.binding {
                b.for_each_var(&mut |d| stack.push(d));
            }
        }
    }

    fn intern(&mut self, s: &str) -> Arc<str> {
        if let Some(a) = self.strings.get(s) {
            return a.clone();
        }
        let a: Arc<str> = Arc::from(s);
        self.strings.insert(s.to_string(), a.clone());
        a
    }

    /// Reports an evaluation error. `NotParameter` reaching here means an
    /// expression that must be known at compile time depends on a variable.
    fn report(&mut self, e: EvalError) {
        match e {
            EvalError::Diag(d) => self.diags.push(d),
            EvalError::NotParameter { name, span } => self.diags.push(
                Diagnostic::error("E0305", format!("this must be known at compile time, but `{name}` is a variable"))
                    .at(span, "varies in time")
                    .hint("array sizes, ranges and the arguments of `fill`, `zeros`, `ones` and `integer` may only use parameters"),
            ),
            EvalError::Silent => {}
        }
    }

    // ------------------------------------------------------------ variables

    /// Creates a flat variable for every scalar leaf, depth first in
    /// declaration order.
    fn declare_vars(&mut self, id: InstId, in_connector: bool, user_span: Option<Span>) {
        let tree = self.tree;
        let node = tree.node(id);
        let in_connector = in_connector || node.connector;
        // Children of the model itself are the user's declarations.
        let user_span = user_span.or(if node.parent == Some(tree.root) { Some(node.span) } else { None });
        match &node.kind {
            InstKind::Scalar { ty, .. } => {
                let is_param =
                    matches!(node.prefixes.variability, ast::Variability::Parameter | ast::Variability::Constant);
                let external_input =
                    node.prefixes.causality == ast::Causality::Input && !is_param && self.is_top_level(id);
                let v = FlatVar {
                    name: node.path.clone(),
                    ty: match ty {
                        Builtin::Real => ScalarType::Real,
                        Builtin::Integer => ScalarType::Integer,
                        Builtin::Boolean => ScalarType::Boolean,
                        Builtin::String => ScalarType::String,
                    },
                    variability: match node.prefixes.variability {
                        ast::Variability::Constant => Variability::Constant,
                        ast::Variability::Parameter => Variability::Parameter,
                        ast::Variability::Discrete => Variability::Discrete,
                        // Integer and Boolean variables can only change at events.
                        ast::Variability::Continuous if *ty != Builtin::Real => Variability::Discrete,
                        ast::Variability::Continuous => Variability::Continuous,
                    },
                    causality: match node.prefixes.causality {
                        ast::Causality::Input => Causality::Input,
                        ast::Causality::Output => Causality::Output,
                        ast::Causality::None => Causality::None,
                    },
                    flow: node.prefixes.flow,
                    external_input,
                    protected: self.is_protected(id),
                    binding: None,
                    value: None,
                    start: None,
                    start_value: None,
                    fixed: None,
                    unit: None,
                    display_unit: None,
                    min: None,
                    max: None,
                    nominal: None,
                    state_select: StateSelect::Default,
                    structural: false,
                    doc: node.decl.and_then(|d| d.doc.as_deref()).map(|d| self.intern(d)),
                    span: node.span,
                    user_span: user_span.unwrap_or(node.span),
                };
                let vid = VarId(self.model.variables.len() as u32);
                self.model.variables.push(v);
                self.in_connector.push(in_connector);
                self.var_of[id.0 as usize] = Some(vid);
            }
            InstKind::Model { .. } | InstKind::Array { .. } => {
                for &c in &node.children {
                    self.declare_vars(c, in_connector, user_span);
                }
            }
            InstKind::Error => {}
        }
    }

    /// Inputs declared in the simulated model itself (also inside its own
    /// connectors) are known from outside.
    fn is_top_level(&self, mut id: InstId) -> bool {
        loop {
            let node = self.tree.node(id);
            match node.parent {
                Some(p) if p == self.tree.root => return true,
                Some(p) => {
                    let parent = self.tree.node(p);
                    if !(parent.connector || matches!(parent.kind, InstKind::Array { .. })) {
                        return false;
                    }
                    id = p;
                }
                None => return true,
            }
        }
    }

    fn is_protected(&self, mut id: InstId) -> bool {
        loop {
            let node = self.tree.node(id);
            if node.protected {
                return true;
            }
            match node.parent {
                Some(p) => id = p,
                None => return false,
            }
        }
    }

    /// Evaluates bindings and attributes of every variable.
    fn fill_attributes(&mut self) {
        let tree = self.tree;
        for (i, node) in tree.nodes.iter().enumerate() {
            let Some(vid) = self.var_of[i] else { continue };
            let InstKind::Scalar { attrs, binding, .. } = &node.kind else { continue };
            let id = InstId(i as u32);
            let is_param = matches!(
                self.model.variables[vid.0 as usize].variability,
                Variability::Parameter | Variability::Constant
            );
            let is_string = self.model.variables[vid.0 as usize].ty == ScalarType::String;
            if is_param {
                // A final parameter cannot change, at run time either.
                let fixed = binding.as_ref().is_some_and(|b| b.is_final) || node.decl.is_some_and(|d| d.is_final);
                self.model.variables[vid.0 as usize].structural |= fixed;
                self.eval.not_structural = true;
                let evaluated = self.eval.param_value(tree.ctx(self.classes), id, node.span);
                self.eval.not_structural = false;
                // Lower the binding only when it evaluated: one mistake, one error.
                if let (Some(b), true, false) = (binding, evaluated.is_ok(), is_string) {
                    // A binding that evaluated but has no flat form (it compares
                    // Strings or StateSelect literals) keeps just its value.
                    if let Ok(e) = self.lower_binding(b) {
                        self.model.variables[vid.0 as usize].binding = Some(e);
                    }
                }
                match evaluated {
                    Ok(v) => self.model.variables[vid.0 as usize].value = scalar_number(&v),
                    Err(EvalError::NotParameter { name, span }) => self.diags.push(
                        Diagnostic::error("E0314", format!("parameter `{}` depends on the variable `{name}`", node.path))
                            .at(span, "varies in time")
                            .also(node.span, "parameter declared here")
                            .hint("a parameter is constant during a simulation; make this a variable, or bind it to parameters only"),
                    ),
                    Err(e) => self.report(e),
                }
            }
            for item in &attrs.items {
                let Some(b) = &item.m.binding else { continue };
                let attr = item.name.name.as_str();
                let allowed = crate::instantiate::REAL_ATTRIBUTES.contains(&attr);
                if attr == "quantity" || !allowed {
                    // Unknown attributes were reported by `instantiate`.
                    continue;
                }
                // `fixed` and `stateSelect` shape the system; the others do not.
                self.eval.not_structural = !matches!(attr, "fixed" | "stateSelect");
                let value = self
                    .eval
                    .eval(tree.ctx(self.classes), b.expr, b.scope, &[])
                    .and_then(|v| select(v, &b.select, b.expr.span));
                self.eval.not_structural = false;
                let v = match value {
                    Ok(v) => v,
                    Err(EvalError::NotParameter { name, span }) => {
                        self.diags.push(
                            Diagnostic::error(
                                "E0305",
                                format!("attribute `{attr}` of `{}` must be a parameter expression", node.path),
                            )
                            .at(b.expr.span, "depends on a variable")
                            .also(span, format!("`{name}` varies in time")),
                        );
                        continue;
                    }
                    Err(e) => {
                        self.report(e);
                        continue;
                    }
                };
                if attr == "start" && matches!(v, Value::Real(_) | Value::Int(_) | Value::Bool(_)) {
                    match self.lower_binding(b) {
                        Ok(e) => self.model.variables[vid.0 as usize].start = Some(e),
                        Err(e) => self.report(e),
                    }
                }
                let interned = match &v {
                    Value::Str(s) => Some(self.intern(s)),
                    _ => None,
                };
                let var = &mut self.model.variables[vid.0 as usize];
                let ok = match (attr, &v) {
                    ("start", v) => {
                        var.start_value = scalar_number(v);
                        var.start_value.is_some()
                    }
                    ("fixed", Value::Bool(f)) => {
                        var.fixed = Some(*f);
                        true
                    }
                    ("unit", Value::Str(_)) => {
                        var.unit = interned;
                        true
                    }
                    ("displayUnit", Value::Str(_)) => {
                        var.display_unit = interned;
                        true
                    }
                    ("min" | "max" | "nominal", v) => match v.as_f64() {
                        Some(x) => {
                            match attr {
                                "min" => var.min = Some(x),
                                "max" => var.max = Some(x),
                                _ => var.nominal = Some(x),
                            }
                            true
                        }
                        None => false,
                    },
                    ("stateSelect", Value::Enum(l)) => match StateSelect::from_literal(l) {
                        Some(s) => {
                            var.state_select = s;
                            true
                        }
                        None => false,
                    },
                    _ => false,
                };
                if !ok {
                    let want = match attr {
                        "fixed" => "a Boolean",
                        "unit" | "displayUnit" => "a String",
                        "stateSelect" => "a StateSelect literal such as `StateSelect.prefer`",
                        _ => "a number",
                    };
                    self.diags.push(
                        Diagnostic::error(
                            "E0306",
                            format!("attribute `{attr}` of `{}` must be {want}, found {}", node.path, v.type_name()),
                        )
                        .at(b.expr.span, "wrong type"),
                    );
                }
            }
            self.check_bounds(vid);
        }
    }

    /// A parameter value outside its declared `min`/`max` is an error.
    fn check_bounds(&mut self, vid: VarId) {
        let v = &self.model.variables[vid.0 as usize];
        let Some(x) = v.value else { return };
        let below = v.min.is_some_and(|m| x < m);
        let above = v.max.is_some_and(|m| x > m);
        if below || above {
            let (bound, lim) = if below { ("min", v.min) } else { ("max", v.max) };
            self.diags.push(
                Diagnostic::error(
                    "E0308",
                    format!(
                        "parameter `{}` = {} violates {bound} = {}",
                        v.name,
                        fmt_num(x),
                        fmt_num(lim.unwrap_or(0.0))
                    ),
                )
                .at(v.user_span, "value out of range")
                .also(v.span, "bounds declared here"),
            );
        }
    }

    fn lower_binding(&mut self, b: &Binding<'a>) -> R<FExpr> {
        let lowered = self.lower(b.expr, b.scope, &[])?;
        let mut l = lowered;
        for &i in &b.select {
            l = match l {
                Lowered::Array(mut items) => {
                    if i == 0 || i > items.len() {
                        return Err(Diagnostic::error(
                            "E0303",
                            format!("the array has {} elements but element {i} is needed", items.len()),
                        )
                        .at(b.expr.span, "too few elements")
                        .hint("give one value per array element, or mark the modifier `each`")
                        .into());
                    }
                    items.swap_remove(i - 1)
                }
                s => s,
            };
        }
        match l {
            Lowered::Scalar(e) => Ok(e),
            Lowered::Array(items) => {
                Err(Diagnostic::error("E0306", format!("an array of {} elements is given for a scalar", items.len()))
                    .at(b.expr.span, "array value")
                    .into())
            }
        }
    }

    // ------------------------------------------------------------ equations

    /// Equations of a model instance and, recursively, of its components.
    fn equations_of(&mut self, id: InstId) {
        let tree = self.tree;
        let node = tree.node(id);
        let InstKind::Model { class, equations, initial_equations } = &node.kind else { return };
        // Binding equations of this instance's variables.
        for &c in &node.children {
            self.binding_equations(c);
        }
        let mut env: Vec<(&'a str, i64)> = Vec::new();
        let component: Arc<str> = Arc::from(node.path.as_str());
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
    fn equation(
        &mut self,
        eq: &'a Equation,
        scope: InstId,
        lexical: ClassId,
        origin: &OriginKind,
        env: &mut Vec<(&'a str, i64)>,
        initial: bool,
    ) {
        match &eq.kind {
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
                for (cond, eqs) in branches {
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
                        Err(EvalError::NotParameter { name, span }) => {
                            self.diags.push(
                                Diagnostic::error(
                                    "E0307",
                                    "the condition of an `if`-equation must be a parameter expression",
                                )
                                .at(cond.span, "depends on a variable")
                                .also(span, format!("`{name}` varies in time"))
                                .hint("use an `if`-expression instead: `x = if cond then a else b;`"),
                            );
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

    fn call_equation(
        &mut self,
        call: &'a Expr,
        scope: InstId,
        origin: &OriginKind,
        env: &mut Vec<(&'a str, i64)>,
        span: Span,
    ) {
        // A lone expression was reported by the parser.
        let ExprKind::Call { func, args, .. } = &call.kind else { return };
        if crate::builtins::not_yet(&func.dotted()) {
            self.diags.push(builtins::unknown_function(func));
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
        if !(2..=3).contains(&args.len()) {
            self.diags.push(
                Diagnostic::error("E0306", "`assert` takes a condition and a message")
                    .at(call.span, "write `assert(condition, \"message\")`"),
            );
            return;
        }
        let message = match self.eval.eval(self.tree.ctx(self.classes), &args[1], scope, env) {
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
            Err(e) => {
                self.report(e);
                return;
            }
        };
        // An assert on parameters is checked now, for the compiled values,
        // and kept in the flat model, so that the runtime checks it again
        // for values set at run time: it does not make them structural.
        self.eval.not_structural = true;
        let evaluated = self.eval.eval(self.tree.ctx(self.classes), &args[0], scope, env);
        self.eval.not_structural = false;
        match evaluated {
            Ok(Value::Bool(true)) => match self.lower(&args[0], scope, env) {
                Ok(Lowered::Scalar(condition)) => {
                    let origin = Origin { kind: origin.clone(), span };
                    self.model.asserts.push(FlatAssert { condition, message, origin });
                }
                // No flat form (it compares Strings, say): the runtime
                // cannot check it, so its parameters stay as compiled.
                _ => {
                    let _ = self.eval.eval(self.tree.ctx(self.classes), &args[0], scope, env);
                }
            },
            Ok(Value::Bool(false)) => {
                let path = self.tree.node(scope).path.clone();
                let whose = if path.is_empty() { String::new() } else { format!(" in `{path}`") };
                let mut d = Diagnostic::error("E0308", format!("assertion failed{whose}: {message}"))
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
            Err(EvalError::NotParameter { .. }) => match self.lower(&args[0], scope, env) {
                Ok(Lowered::Scalar(condition)) => {
                    let origin = Origin { kind: origin.clone(), span };
                    self.model.asserts.push(FlatAssert { condition, message, origin });
                }
                Ok(Lowered::Array(_)) => self.diags.push(
                    Diagnostic::error("E0306", "the condition of `assert` must be a scalar").at(args[0].span, "array"),
                ),
                Err(e) => self.report(e),
            },
            Err(e) => self.report(e),
        }
    }

    /// Pairs the sides of an (array) equation into scalar equations.
    fn push_equations(&mut self, l: Lowered, r: Lowered, origin: Origin, span: Span, initial: bool) {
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
            (a, b) => {
                let shape = |x: &Lowered| match x {
                    Lowered::Scalar(_) => "a scalar".to_string(),
                    Lowered::Array(v) => format!("an array of {}", v.len()),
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

    // ---------------------------------------------------------- expressions

    fn lower(&mut self, e: &'a Expr, scope: InstId, env: &[(&'a str, i64)]) -> R<Lowered> {
        use Lowered::Scalar;
        Ok(match &e.kind {
            ExprKind::Number { value, .. } => Scalar(FExpr::Const(*value)),
            ExprKind::Bool(b) => Scalar(FExpr::Bool(*b)),
            ExprKind::String(_) => {
                return Err(Diagnostic::error("E0306", "strings cannot appear in equations")
                    .at(e.span, "String value")
                    .into())
            }
            ExprKind::Ref(cref) => self.lower_ref(cref, scope, env)?,
            ExprKind::Unary { op, operand } => {
                let x = self.lower(operand, scope, env)?;
                map1(x, &mut |x| match op {
                    UnOp::Neg => match x {
                        FExpr::Const(c) => FExpr::Const(-c),
                        x => FExpr::Neg(Box::new(x)),
                    },
                    UnOp::Plus => x,
                    UnOp::Not => FExpr::Not(Box::new(x)),
                })
            }
            ExprKind::Binary { op, lhs, rhs } => {
                let a = self.lower(lhs, scope, env)?;
                let b = self.lower(rhs, scope, env)?;
                match crate::instantiate::eval::elementwise_base(*op) {
                    Some(base) => elementwise(flat_op(base), a, b, e.span)?,
                    None => binary(flat_op(*op), a, b, e.span)?,
                }
            }
            ExprKind::If { branches, otherwise } => {
                let mut acc = self.lower(otherwise, scope, env)?;
                for (c, v) in branches.iter().rev() {
                    let Scalar(cond) = self.lower(c, scope, env)? else {
                        return Err(Diagnostic::error("E0306", "an `if` condition must be a scalar")
                            .at(c.span, "array")
                            .into());
                    };
                    let then = self.lower(v, scope, env)?;
                    acc = zip2(then, acc, e.span, &mut |t, f| {
                        FExpr::If(Box::new(cond.clone()), Box::new(t), Box::new(f))
                    })?;
                }
                acc
            }
            ExprKind::Array(items) => {
                let mut out = Vec::with_capacity(items.len());
                for it in items {
                    out.push(self.lower(it, scope, env)?);
                }
                Lowered::Array(out)
            }
            ExprKind::Range { .. } => {
                let v = self.eval.eval(self.tree.ctx(self.classes), e, scope, env)?;
                from_value(&v, e.span)?
            }
            ExprKind::Call { func, args, named } => self.lower_call(e, func, args, named, scope, env)?,
            ExprKind::Tuple(_) => {
                return Err(Diagnostic::error("E0306", "a parenthesized list is not a value")
                    .at(e.span, "tuple")
                    .hint("use `{...}` for an array")
                    .into())
            }
        })
    }

    fn lower_ref(&mut self, cref: &ComponentRef, scope: InstId, env: &[(&'a str, i64)]) -> R<Lowered> {
        let target = self.eval.resolve(self.tree.ctx(self.classes), cref, scope, env)?;
        Ok(match target {
            Target::LoopVar(i) => Lowered::Scalar(FExpr::Const(i as f64)),
            Target::Constant(x) => Lowered::Scalar(FExpr::Const(x)),
            Target::Time => Lowered::Scalar(FExpr::Time),
            Target::Unresolved => return Err(EvalError::Silent),
            Target::Enum(l) => {
                return Err(Diagnostic::error(
                    "E0306",
                    format!("`StateSelect.{l}` can only be used in a `stateSelect` modifier"),
                )
                .at(cref.span, "enumeration literal")
                .into())
            }
            Target::Node(id) => self.node_expr(id, cref.span)?,
        })
    }

    fn node_expr(&self, id: InstId, span: Span) -> R<Lowered> {
        let node = self.tree.node(id);
        match &node.kind {
            InstKind::Scalar { .. } => match self.var_of[id.0 as usize] {
                Some(v) => Ok(Lowered::Scalar(FExpr::Var(v))),
                None => Err(EvalError::Silent),
            },
            InstKind::Array { .. } => {
                let mut out = Vec::with_capacity(node.children.len());
                for &c in &node.children {
                    out.push(self.node_expr(c, span)?);
                }
                Ok(Lowered::Array(out))
            }
            InstKind::Model { class, .. } => {
                let what = if node.connector { "connector" } else { "component" };
                let mut d = Diagnostic::error(
                    "E0306",
                    format!(
                        "`{}` is a {what} of class `{}`, not a variable",
                        node.path,
                        self.classes.full_name(*class)
                    ),
                )
                .at(span, format!("{what} used as a value"));
                let names: Vec<&str> = node.children.iter().map(|c| self.tree.node(*c).name.as_str()).collect();
                if !names.is_empty() {
                    d = d.hint(format!(
                        "use one of its variables: {}",
                        names.iter().map(|n| format!("`{}.{n}`", node.path)).collect::<Vec<_>>().join(", ")
                    ));
                }
                Err(d.into())
            }
            InstKind::Error => Err(EvalError::Silent),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn lower_call(
        &mut self,
        e: &'a Expr,
        func: &ast::Name,
        args: &'a [Expr],
        named: &[(ast::Ident, Expr)],
        scope: InstId,
        env: &[(&'a str, i64)],
    ) -> R<Lowered> {
        let name = func.dotted();
        if let Some((id, _)) = named.first() {
            return Err(Diagnostic::error("E0306", format!("`{name}` takes no named arguments"))
                .at(id.span, "named argument")
                .into());
        }
        if name == "der" {
            if args.len() != 1 {
                return Err(Diagnostic::error("E0306", "`der` takes one argument")
                    .at(e.span, "wrong number of arguments")
                    .into());
            }
            let x = self.lower(&args[0], scope, env)?;
            return Ok(map1(x, &mut |x| FExpr::Der(Box::new(x))));
        }
        let Some(sig) = builtins::lookup(&name) else {
            return Err(builtins::unknown_function(func).into());
        };
        if !sig.arity.contains(&args.len()) {
            return Err(builtins::wrong_arity(func, sig, args.len(), e.span).into());
        }
        match sig.func {
            Some(f) => {
                let mut lowered = Vec::with_capacity(args.len());
                for a in args {
                    lowered.push(self.lower(a, scope, env)?);
                }
                call_elementwise(f, lowered, e.span)
            }
            None if sig.name == "size" => {
                // The size of an array of variables is known at compile time.
                let x = self.lower(&args[0], scope, env)?;
                let Lowered::Array(items) = x else {
                    return Err(Diagnostic::error("E0306", "`size` expects an array")
                        .at(args[0].span, "a scalar")
                        .into());
                };
                let n = FExpr::Const(items.len() as f64);
                match args.get(1).map(|d| self.eval.eval(self.tree.ctx(self.classes), d, scope, env)) {
                    None => Ok(Lowered::Array(vec![Lowered::Scalar(n)])),
                    Some(Ok(Value::Int(1))) => Ok(Lowered::Scalar(n)),
                    Some(Ok(_)) => Err(Diagnostic::error(
                        "E0306",
                        "arrays have one dimension; `size(a, 1)` is the only valid form",
                    )
                    .at(args[1].span, "dimension out of range")
                    .into()),
                    Some(Err(e)) => Err(e),
                }
            }
            None if sig.name == "sum" => {
                let x = self.lower(&args[0], scope, env)?;
                let Lowered::Array(items) = x else { return Ok(x) };
                let mut acc: Option<FExpr> = None;
                for it in items {
                    let Lowered::Scalar(s) = it else {
                        return Err(Diagnostic::error("E0310", "`sum` of nested arrays is not supported")
                            .at(e.span, "here")
                            .into());
                    };
                    acc = Some(match acc {
                        None => s,
                        Some(a) => FExpr::binary(BinOp::Add, a, s),
                    });
                }
                Ok(Lowered::Scalar(acc.unwrap_or(FExpr::Const(0.0))))
            }
            None => {
                // Array constructors and `size`: values known at compile time.
                let v = self.eval.eval(self.tree.ctx(self.classes), e, scope, env)?;
                from_value(&v, e.span)
            }
        }
    }

    // ---------------------------------------------------------- connections

    fn record_connect(
        &mut self,
        a: &ComponentRef,
        b: &ComponentRef,
        scope: InstId,
        env: &[(&'a str, i64)],
        span: Span,
    ) {
        let ra = self.eval.resolve(self.tree.ctx(self.classes), a, scope, env);
        let rb = self.eval.resolve(self.tree.ctx(self.classes), b, scope, env);
        let (na, nb) = match (ra, rb) {
            (Ok(Target::Node(x)), Ok(Target::Node(y))) => (x, y),
            (ra, rb) => {
                for (r, c) in [(ra, a), (rb, b)] {
                    match r {
                        Err(e) => self.report(e),
                        Ok(Target::Node(_)) | Ok(Target::Unresolved) => {}
                        Ok(_) => self.diags.push(
                            Diagnostic::error("E0302", format!("`{}` is not a connector", cref_text(c)))
                                .at(c.span, "not a connector"),
                        ),
                    }
                }
                return;
            }
        };
        let outside = |cref: &ComponentRef, this: &Self| {
            crate::instantiate::child_by_name(&this.tree.nodes, scope, &cref.parts[0].ident.name)
                .is_some_and(|first| this.tree.node(first).connector)
        };
        let a_outside = outside(a, self);
        let b_outside = outside(b, self);
        for (n, c, other) in [(na, a, b), (nb, b, a)] {
            let node = self.tree.node(n);
            if matches!(node.kind, InstKind::Error) {
                return;
            }
            if !node.connector {
                let what = match &node.kind {
                    InstKind::Model { class, .. } => {
                        format!("a component of class `{}`", self.classes.full_name(*class))
                    }
                    InstKind::Scalar { ty, .. } => format!("a {} variable", ty.name()),
                    InstKind::Array { .. } => "an array of non-connectors".to_string(),
                    InstKind::Error => String::new(),
                };
                let mut d = Diagnostic::error(
                    "E0302",
                    format!(
                        "cannot connect `{}` to `{}`: `{}` is not a connector but {what}",
                        cref_text(a),
                        cref_text(b),
                        node.path
                    ),
                )
                .at(c.span, "only connectors can be connected")
                .also(other.span, "the other side");
                let conns: Vec<String> = node
                    .children
                    .iter()
                    .filter(|ch| self.tree.node(**ch).connector)
                    .map(|ch| format!("`{}`", self.tree.node(*ch).path))
                    .collect();
                if !conns.is_empty() {
                    d = d.hint(format!("connect one of its connectors: {}", conns.join(", ")));
                }
                self.diags.push(d);
                return;
            }
        }
        self.pair_connectors(na, nb, a_outside, b_outside, span);
    }

    /// Checks that two connectors have the same structure and records the
    /// connection (element-wise for arrays of connectors).
    fn pair_connectors(&mut self, na: InstId, nb: InstId, a_out: bool, b_out: bool, span: Span) {
        let (x, y) = (self.tree.node(na), self.tree.node(nb));
        let shape_a = self.connector_shape(na);
        let shape_b = self.connector_shape(nb);
        if shape_a != shape_b {
            let describe = |s: &[(String, bool, Option<Builtin>)]| {
                s.iter()
                    .map(|(n, flow, ty)| match (n.is_empty(), ty) {
                        (true, Some(t)) => format!("a single {} signal", t.name()),
                        (true, None) => "nothing".to_string(),
                        (false, _) if *flow => format!("flow {n}"),
                        _ => n.clone(),
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let ta = self.type_desc(na);
            let tb = self.type_desc(nb);
            let mut d =
                Diagnostic::error("E0301", format!("cannot connect `{}` ({ta}) to `{}` ({tb})", x.path, y.path))
                    .at(span, "incompatible connectors")
                    .note(format!("`{}` has: {}", x.path, describe(&shape_a)))
                    .note(format!("`{}` has: {}", y.path, describe(&shape_b)));
            if let (InstKind::Array { len: la }, InstKind::Array { len: lb }) = (&x.kind, &y.kind) {
                if la != lb {
                    d = Diagnostic::error(
                        "E0301",
                        format!(
                            "cannot connect arrays of different sizes: `{}` has {la}, `{}` has {lb}",
                            x.path, y.path
                        ),
                    )
                    .at(span, "size mismatch");
                }
            }
            if ta == tb {
                d = d.hint("the connectors have the same type but different array sizes or contents");
            } else {
                d = d
                    .hint("connect connectors of the same type, e.g. a translational flange to a translational flange");
            }
            self.diags.push(d);
            return;
        }
        self.connects.push(Connect { a: na, b: nb, a_outside: a_out, b_outside: b_out, span });
    }

    fn type_desc(&self, n: InstId) -> String {
        let node = self.tree.node(n);
        match &node.kind {
            InstKind::Model { class, .. } => self.classes.full_name(*class).to_string(),
            _ => node.decl.map(|d| d.type_name.dotted()).unwrap_or_else(|| "?".into()),
        }
    }

    /// Relative leaf names, flow prefixes and types of a connector.
    fn connector_shape(&self, n: InstId) -> Vec<(String, bool, Option<Builtin>)> {
        let mut out = Vec::new();
        self.leaves(n, String::new(), &mut |rel, id| {
            let node = self.tree.node(id);
            let ty = match &node.kind {
                InstKind::Scalar { ty, .. } => Some(*ty),
                _ => None,
            };
            out.push((rel, node.prefixes.flow, ty));
        });
        out
    }

    fn leaves(&self, n: InstId, rel: String, f: &mut dyn FnMut(String, InstId)) {
        let node = self.tree.node(n);
        match &node.kind {
            InstKind::Scalar { .. } | InstKind::Error => f(rel, n),
            InstKind::Model { .. } | InstKind::Array { .. } => {
                for &c in &node.children {
                    let cn = &self.tree.node(c).name;
                    let r = match &node.kind {
                        // Array elements are named `x[i]`; keep only `[i]`.
                        InstKind::Array { .. } => {
                            let idx = cn.find('[').map_or(cn.as_str(), |i| &cn[i..]);
                            format!("{rel}{idx}")
                        }
                        _ if rel.is_empty() => cn.clone(),
                        _ => format!("{rel}.{cn}"),
                    };
                    self.leaves(c, r, f);
                }
            }
        }
    }

    /// The scalar leaves of a connector, in declaration order.
    fn leaf_ids(&self, n: InstId, out: &mut Vec<InstId>) {
        let node = self.tree.node(n);
        match &node.kind {
            InstKind::Scalar { .. } | InstKind::Error => out.push(n),
            InstKind::Model { .. } | InstKind::Array { .. } => {
                for &c in &node.children {
                    self.leaf_ids(c, out);
                }
            }
        }
    }

    /// Builds the connection-set equations from all recorded connects.
    fn connection_equations(&mut self) {
        let nvars = self.model.variables.len();
        // Potentials: union-find over variables. Flows: over (variable,
        // inside/outside) pairs, element 2v is inside, 2v+1 outside.
        let mut pot = UnionFind::new(nvars);
        let mut flow = UnionFind::new(2 * nvars);
        let mut first_connect = vec![u32::MAX; 2 * nvars];
        let mut pot_first = vec![u32::MAX; nvars];
        // The connector through which each connected variable was reached.
        let mut owner: Vec<Option<InstId>> = vec![None; nvars];
        let connects = std::mem::take(&mut self.connects);
        let (mut la, mut lb) = (Vec::new(), Vec::new());
        for (k, c) in connects.iter().enumerate() {
            let k = k as u32;
            la.clear();
            lb.clear();
            self.leaf_ids(c.a, &mut la);
            self.leaf_ids(c.b, &mut lb);
            for (&ia, &ib) in la.iter().zip(&lb) {
                let (Some(va), Some(vb)) = (self.var_of[ia.0 as usize], self.var_of[ib.0 as usize]) else { continue };
                owner[va.0 as usize].get_or_insert(c.a);
                owner[vb.0 as usize].get_or_insert(c.b);
                if self.model.variables[va.0 as usize].flow {
                    let ea = 2 * va.0 as usize + c.a_outside as usize;
                    let eb = 2 * vb.0 as usize + c.b_outside as usize;
                    for e in [ea, eb] {
                        first_connect[e] = first_connect[e].min(k);
                    }
                    flow.union(ea, eb);
                } else {
                    for v in [va, vb] {
                        pot_first[v.0 as usize] = pot_first[v.0 as usize].min(k);
                    }
                    pot.union(va.0 as usize, vb.0 as usize);
                }
            }
        }
        let member_names = |this: &Self, vars: &mut dyn Iterator<Item = usize>| -> Arc<[String]> {
            let mut names: Vec<String> = Vec::new();
            for v in vars {
                let name = match owner[v] {
                    Some(n) => this.tree.node(n).path.clone(),
                    None => this.model.variables[v].name.rsplit_once('.').map_or(String::new(), |(c, _)| c.to_string()),
                };
                if names.last() != Some(&name) {
                    names.push(name);
                }
            }
            names.into()
        };
        let mut out: Vec<(u32, FlatEquation)> = Vec::new();

        // Potential sets: v0 = vk for each other member. Grouping by sorting
        // (root, variable) keeps this linear-logarithmic and deterministic.
        let mut members: Vec<(usize, u32)> =
            (0..nvars).filter(|v| pot_first[*v] != u32::MAX).map(|v| (pot.find(v), v as u32)).collect();
        members.sort_unstable();
        for group in members.chunk_by(|a, b| a.0 == b.0) {
            let k = group.iter().map(|(_, m)| pot_first[*m as usize]).min().unwrap_or(0);
            let names = member_names(self, &mut group.iter().map(|(_, m)| *m as usize));
            let origin = Origin { kind: OriginKind::Connection { members: names }, span: connects[k as usize].span };
            let first = VarId(group[0].1);
            for &(_, m) in &group[1..] {
                out.push((
                    k,
                    FlatEquation { lhs: FExpr::Var(first), rhs: FExpr::Var(VarId(m)), origin: origin.clone() },
                ));
            }
        }

        // Flow sets: inside flows count +, outside flows −. An inside flow
        // connected to nothing forms a set of its own and is set to zero.
        let mut elems: Vec<(usize, usize)> = Vec::new();
        for v in 0..nvars {
            if !(self.model.variables[v].flow && self.in_connector[v]) {
                continue;
            }
            for e in [2 * v, 2 * v + 1] {
                if e % 2 == 0 || first_connect[e] != u32::MAX {
                    elems.push((flow.find(e), e));
                }
            }
        }
        // Within a set: inside flows first, in declaration order.
        elems.sort_unstable_by_key(|(root, e)| (*root, e % 2, *e));
        let mut unconnected: Vec<FlatEquation> = Vec::new();
        for group in elems.chunk_by(|a, b| a.0 == b.0) {
            let k = group.iter().map(|(_, e)| first_connect[*e]).min().unwrap_or(u32::MAX);
            if k == u32::MAX {
                for &(_, e) in group {
                    let v = VarId((e / 2) as u32);
                    let span = self.model.variables[v.0 as usize].user_span;
                    unconnected.push(FlatEquation {
                        lhs: FExpr::Var(v),
                        rhs: FExpr::Const(0.0),
                        origin: Origin { kind: OriginKind::UnconnectedFlow { variable: v }, span },
                    });
                }
                continue;
            }
            let mut sum: Option<FExpr> = None;
            for &(_, e) in group {
                let term = FExpr::Var(VarId((e / 2) as u32));
                sum = Some(match (sum, e % 2 == 1) {
                    (None, false) => term,
                    (None, true) => FExpr::Neg(Box::new(term)),
                    (Some(s), false) => FExpr::binary(BinOp::Add, s, term),
                    (Some(s), true) => FExpr::binary(BinOp::Sub, s, term),
                });
            }
            let names = member_names(self, &mut group.iter().map(|(_, e)| e / 2));
            let origin = Origin { kind: OriginKind::Connection { members: names }, span: connects[k as usize].span };
            out.push((k, FlatEquation { lhs: sum.expect("non-empty set"), rhs: FExpr::Const(0.0), origin }));
        }
        // Deterministic order: by first connect, potentials before flows,
        // then by the equation's first variable.
        out.sort_by_key(|(k, eq)| (*k, matches!(eq.rhs, FExpr::Const(_)), first_var(&eq.lhs)));
        self.model.equations.reserve(out.len() + unconnected.len());
        self.model.equations.extend(out.into_iter().map(|(_, e)| e));
        unconnected.sort_by_key(|e| first_var(&e.lhs));
        self.model.equations.extend(unconnected);
    }
}

/// A reference as written, with subscripts elided: `a.b[…].c`.
fn cref_text(c: &ComponentRef) -> String {
    let parts: Vec<String> = c
        .parts
        .iter()
        .map(|p| if p.subscripts.is_empty() { p.ident.name.clone() } else { format!("{}[…]", p.ident.name) })
        .collect();
    parts.join(".")
}

fn first_var(e: &FExpr) -> u32 {
    let mut first = u32::MAX;
    e.for_each_var(&mut |v| first = first.min(v.0));
    first
}

fn scalar_number(v: &Value) -> Option<f64> {
    match v {
        Value::Real(x) => Some(*x),
        Value::Int(n) => Some(*n as f64),
        Value::Bool(b) => Some(if *b { 1.0 } else { 0.0 }),
        _ => None,
    }
}

fn from_value(v: &Value, span: Span) -> R<Lowered> {
    Ok(match v {
        Value::Real(x) => Lowered::Scalar(FExpr::Const(*x)),
        Value::Int(n) => Lowered::Scalar(FExpr::Const(*n as f64)),
        Value::Bool(b) => Lowered::Scalar(FExpr::Bool(*b)),
        Value::Array(items) => Lowered::Array(items.iter().map(|i| from_value(i, span)).collect::<R<Vec<_>>>()?),
        other => {
            return Err(Diagnostic::error("E0306", format!("a {} cannot appear in an equation", other.type_name()))
                .at(span, "not a number")
                .into())
        }
    })
}

fn flat_op(op: ast::BinOp) -> BinOp {
    match op {
        ast::BinOp::Add => BinOp::Add,
        ast::BinOp::Sub => BinOp::Sub,
        ast::BinOp::Mul => BinOp::Mul,
        ast::BinOp::Div => BinOp::Div,
        ast::BinOp::Pow | ast::BinOp::ElemPow => BinOp::Pow,
        ast::BinOp::ElemMul => BinOp::Mul,
        ast::BinOp::ElemDiv => BinOp::Div,
        ast::BinOp::Lt => BinOp::Lt,
        ast::BinOp::Le => BinOp::Le,
        ast::BinOp::Gt => BinOp::Gt,
        ast::BinOp::Ge => BinOp::Ge,
        ast::BinOp::Eq => BinOp::Eq,
        ast::BinOp::Ne => BinOp::Ne,
        ast::BinOp::And => BinOp::And,
        ast::BinOp::Or => BinOp::Or,
    }
}

fn map1(x: Lowered, f: &mut dyn FnMut(FExpr) -> FExpr) -> Lowered {
    match x {
        Lowered::Scalar(s) => Lowered::Scalar(f(s)),
        Lowered::Array(items) => Lowered::Array(items.into_iter().map(|i| map1(i, f)).collect()),
    }
}

/// Element-wise combination of two same-shaped values.
fn zip2(a: Lowered, b: Lowered, span: Span, f: &mut dyn FnMut(FExpr, FExpr) -> FExpr) -> R<Lowered> {
    match (a, b) {
        (Lowered::Scalar(x), Lowered::Scalar(y)) => Ok(Lowered::Scalar(f(x, y))),
        (Lowered::Array(xs), Lowered::Array(ys)) if xs.len() == ys.len() => {
            Ok(Lowered::Array(xs.into_iter().zip(ys).map(|(x, y)| zip2(x, y, span, f)).collect::<R<Vec<_>>>()?))
        }
        _ => Err(Diagnostic::error("E0306", "array sizes differ").at(span, "size mismatch").into()),
    }
}

/// `.*`, `./`, `.^`: element by element, a scalar applying to every element.
fn elementwise(op: BinOp, a: Lowered, b: Lowered, span: Span) -> R<Lowered> {
    use Lowered::*;
    match (a, b) {
        (Scalar(x), Scalar(y)) => Ok(Scalar(FExpr::binary(op, x, y))),
        (a @ Array(_), b @ Array(_)) => zip2(a, b, span, &mut |x, y| FExpr::binary(op, x, y)),
        (Array(xs), y @ Scalar(_)) => {
            Ok(Array(xs.into_iter().map(|x| elementwise(op, x, y.clone(), span)).collect::<R<Vec<_>>>()?))
        }
        (x @ Scalar(_), Array(ys)) => {
            Ok(Array(ys.into_iter().map(|y| elementwise(op, x.clone(), y, span)).collect::<R<Vec<_>>>()?))
        }
    }
}

fn binary(op: BinOp, a: Lowered, b: Lowered, span: Span) -> R<Lowered> {
    use Lowered::*;
    match (a, b) {
        (Scalar(x), Scalar(y)) => Ok(Scalar(FExpr::binary(op, x, y))),
        (a @ Array(_), b @ Array(_)) if matches!(op, BinOp::Add | BinOp::Sub) => {
            zip2(a, b, span, &mut |x, y| FExpr::binary(op, x, y))
        }
        (Array(xs), Scalar(y)) if matches!(op, BinOp::Mul | BinOp::Div) => {
            Ok(Array(xs.into_iter().map(|x| binary(op, x, Scalar(y.clone()), span)).collect::<R<Vec<_>>>()?))
        }
        (Scalar(x), Array(ys)) if op == BinOp::Mul => {
            Ok(Array(ys.into_iter().map(|y| binary(op, Scalar(x.clone()), y, span)).collect::<R<Vec<_>>>()?))
        }
        (Array(xs), Array(ys)) if op == BinOp::Mul && xs.len() == ys.len() => {
            // Scalar product of two vectors.
            let mut acc: Option<FExpr> = None;
            for (x, y) in xs.into_iter().zip(ys) {
                let Scalar(p) = binary(BinOp::Mul, x, y, span)? else {
                    return Err(Diagnostic::error("E0310", "products of nested arrays are not supported")
                        .at(span, "here")
                        .into());
                };
                acc = Some(match acc {
                    None => p,
                    Some(a) => FExpr::binary(BinOp::Add, a, p),
                });
            }
            Ok(Scalar(acc.unwrap_or(FExpr::Const(0.0))))
        }
        (a, b) => {
            let shape = |x: &Lowered| match x {
                Scalar(_) => "a scalar".to_string(),
                Array(v) => format!("an array of {}", v.len()),
            };
            Err(Diagnostic::error(
                "E0306",
                format!("operator `{}` cannot combine {} and {}", op.symbol(), shape(&a), shape(&b)),
            )
            .at(span, "size mismatch")
            .into())
        }
    }
}

fn call_elementwise(f: Func, args: Vec<Lowered>, span: Span) -> R<Lowered> {
    if args.iter().all(|a| matches!(a, Lowered::Scalar(_))) {
        let scalars = args.into_iter().map(|a| match a {
            Lowered::Scalar(s) => s,
            Lowered::Array(_) => unreachable!(),
        });
        return Ok(Lowered::Scalar(FExpr::Call(f, scalars.collect())));
    }
    if args.len() == 1 {
        return Ok(map1(args.into_iter().next().expect("one"), &mut |x| FExpr::Call(f, vec![x])));
    }
    Err(Diagnostic::error("E0306", format!("`{}` takes scalar arguments", f.name())).at(span, "array argument").into())
}

/// The `experiment(...)` annotation of the simulated class.
fn experiment(tree: &InstanceTree<'_>, classes: &Classes<'_>, diags: &mut Vec<Diagnostic>) -> Experiment {
    let mut exp = Experiment::default();
    let ast::ClassBody::Long(comp) = &classes.def(tree.root_class).body else { return exp };
    for ann in &comp.annotations {
        for arg in &ann.args {
            if arg.name.dotted() != "experiment" {
                continue;
            }
            let Some(m) = &arg.modification else { continue };
            for a in &m.args {
                let key = a.name.dotted();
                let Some(value) = a.modification.as_ref().and_then(|m| m.binding.as_ref()) else { continue };
                let number = constant_number(value);
                let slot = match key.as_str() {
                    "StartTime" => &mut exp.start_time,
                    "StopTime" => &mut exp.stop_time,
                    "Tolerance" => &mut exp.tolerance,
                    "Interval" => &mut exp.interval,
                    _ => {
                        diags.push(
                            Diagnostic::warning("W0201", format!("unknown experiment setting `{key}`; it is ignored"))
                                .at(a.name.span, "not StartTime, StopTime, Tolerance or Interval"),
                        );
                        continue;
                    }
                };
                match number {
                    Some(x) => *slot = Some(x),
                    None => diags.push(
                        Diagnostic::error("E0306", format!("`{key}` must be a number"))
                            .at(value.span, "not a literal number"),
                    ),
                }
            }
        }
    }
    if let (Some(a), Some(b)) = (exp.start_time, exp.stop_time) {
        if b < a {
            diags.push(
                Diagnostic::error("E0308", format!("StopTime = {} is before StartTime = {}", fmt_num(b), fmt_num(a)))
                    .at(classes.def(tree.root_class).name.span, "in this model's experiment annotation"),
            );
        }
    }
    exp
}

/// A literal number, possibly negated or a simple product like `1e-3*5`.
fn constant_number(e: &Expr) -> Option<f64> {
    match &e.kind {
        ExprKind::Number { value, .. } => Some(*value),
        ExprKind::Unary { op: UnOp::Neg, operand } => constant_number(operand).map(|x| -x),
        ExprKind::Binary { op, lhs, rhs } => {
            let (a, b) = (constant_number(lhs)?, constant_number(rhs)?);
            match op {
                ast::BinOp::Mul => Some(a * b),
                ast::BinOp::Div if b != 0.0 => Some(a / b),
                ast::BinOp::Add => Some(a + b),
                ast::BinOp::Sub => Some(a - b),
                _ => None,
            }
        }
        _ => None,
    }
}

/// Union-find with path halving and union by size.
struct UnionFind {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl UnionFind {
    fn new(n: usize) -> UnionFind {
        UnionFind { parent: (0..n as u32).collect(), size: vec![1; n] }
    }
    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] as usize != x {
            let p = self.parent[x] as usize;
            self.parent[x] = self.parent[p];
            x = p;
        }
        x
    }
    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return;
        }
        let (big, small) = if self.size[ra] >= self.size[rb] { (ra, rb) } else { (rb, ra) };
        self.parent[small] = big as u32;
        self.size[big] += self.size[small];
    }
}
