//! Flattening, variables: a flat variable for every scalar leaf of the
//! instance tree, with its attributes, binding and bounds.
//!
//! In: the instance tree (through the [`Flattener`] context). Out: the
//! flat model's `variables` (named by instance path, with variability,
//! causality, binding, value, start, fixed, unit, min/max/nominal,
//! stateSelect) and `var_of`. Must not: create equations (bindings become
//! equations in `equations.rs`).

use super::flat::*;
use super::{Flattener, Lowered, R};
use crate::diagnostic::{Diagnostic, Span};
use crate::fmt::fmt_num;
use crate::instantiate::classes::Builtin;
use crate::instantiate::eval::{select, EvalError};
use crate::instantiate::modification::Binding;
use crate::instantiate::modification::Step;
use crate::instantiate::{InstId, InstKind};
use crate::syntax::ast;
use crate::value::Value;

impl<'t, 'a, 'c> Flattener<'t, 'a, 'c> {
    /// Creates a flat variable for every scalar leaf, depth first in
    /// declaration order.
    pub(super) fn declare_vars(&mut self, id: InstId, in_connector: bool, user_span: Option<Span>) {
        let tree = self.tree;
        let node = tree.node(id);
        let in_connector = in_connector || node.connector;
        // Children of the model itself are the user's declarations.
        let user_span = user_span.or(if node.parent == Some(tree.root) { Some(node.span) } else { None });
        match &node.kind {
            InstKind::Scalar { ty, .. } => {
                let is_param =
                    matches!(node.prefixes.variability, ast::Variability::Parameter | ast::Variability::Constant);
                if *ty == Builtin::Enumeration {
                    // Enumeration parameters are compile-time values (read
                    // by the evaluator), not flat variables.
                    if !is_param {
                        self.diags.push(
                            Diagnostic::error(
                                "E0310",
                                format!("`{}`: enumeration variables are not supported yet", tree.path(id)),
                            )
                            .at(node.span, "declared here")
                            .hint("make it a parameter, or use an Integer"),
                        );
                    } else if node.prefixes.variability == ast::Variability::Parameter && !self.is_protected(id) {
                        self.enumerations.push(id);
                    }
                    return;
                }
                let external_input =
                    node.prefixes.causality == ast::Causality::Input && !is_param && self.is_top_level(id);
                let ty = match ty {
                    Builtin::Real => ScalarType::Real,
                    Builtin::Integer => ScalarType::Integer,
                    Builtin::Boolean => ScalarType::Boolean,
                    Builtin::String => ScalarType::String,
                    Builtin::Enumeration => unreachable!("returned above"),
                };
                let variability = match node.prefixes.variability {
                    ast::Variability::Constant => Variability::Constant,
                    ast::Variability::Parameter => Variability::Parameter,
                    ast::Variability::Discrete => Variability::Discrete,
                    // Integer and Boolean variables can only change at events.
                    ast::Variability::Continuous if ty != ScalarType::Real => Variability::Discrete,
                    ast::Variability::Continuous => Variability::Continuous,
                };
                let mut v = FlatVar::new(tree.path(id), ty, variability, node.span);
                v.causality = match node.prefixes.causality {
                    ast::Causality::Input => Causality::Input,
                    ast::Causality::Output => Causality::Output,
                    ast::Causality::None => Causality::None,
                };
                v.flow = node.prefixes.flow;
                v.external_input = external_input;
                v.protected = self.is_protected(id);
                v.doc = node.decl.and_then(|d| d.doc.as_deref()).map(|d| self.intern(d));
                v.user_span = user_span.unwrap_or(node.span);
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
            // An `outer` component's variables are its `inner` one's.
            InstKind::Error | InstKind::Outer { .. } => {}
        }
    }

    /// The enumeration parameters found by `declare_vars`, with their
    /// values and literals, once everything else is flattened: evaluated
    /// without marking what they read as structural, and left out when
    /// that fails (an error there is the equations' to report, where the
    /// value is used).
    pub(super) fn list_enumerations(&mut self) {
        let tree = self.tree;
        for id in std::mem::take(&mut self.enumerations) {
            let node = tree.node(id);
            let was = std::mem::replace(&mut self.eval.not_structural, true);
            let value = self.eval.param_value(tree.ctx(self.classes), id, node.span);
            self.eval.not_structural = was;
            let Ok(Value::Enum(e)) = value else { continue };
            let literals: Vec<String> =
                match crate::instantiate::classes::BUILTIN_ENUMERATIONS.iter().find(|(n, _)| *n == e.ty) {
                    Some((_, l)) => l.iter().map(|s| s.to_string()).collect(),
                    None => {
                        let scope = crate::instantiate::eval::lexical_class(&tree.nodes, id);
                        let class = node.decl.and_then(|d| self.classes.find_name(scope, &d.type_name));
                        match class {
                            Some(crate::instantiate::classes::ClassRef::Class(c)) => self
                                .classes
                                .enumeration(c)
                                .map(|(_, l)| l.iter().map(|l| l.name.name.clone()).collect())
                                .unwrap_or_default(),
                            _ => Vec::new(),
                        }
                    }
                };
            if !literals.contains(&e.literal) {
                continue;
            }
            let doc = node.decl.and_then(|d| d.doc.clone());
            self.model.enumerations.push(super::flat::FlatEnumeration {
                name: tree.path(id),
                ty: e.ty,
                value: e.literal,
                literals,
                doc,
            });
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

    /// An external object: its constructor call, with the arguments
    /// evaluated now (they must be parameter expressions, and become
    /// structural), for the run to make before anything else; the
    /// variable is its handle, which nothing may set.
    fn external_object(
        &mut self,
        vid: VarId,
        class: crate::instantiate::classes::ClassId,
        binding: Option<&crate::instantiate::modification::Binding<'a>>,
        at: crate::diagnostic::Span,
    ) {
        let ctx = self.tree.ctx(self.classes);
        let name = self.model.variables[vid.0 as usize].name.clone();
        self.model.variables[vid.0 as usize].structural = true;
        let call = binding.and_then(|b| match &b.expr.kind {
            ast::ExprKind::Call { func, args, named } => Some((b, func, args, named)),
            _ => None,
        });
        let Some((b, func, args, named)) = call else {
            self.diags.push(
                Diagnostic::error("E0314", format!("the external object `{name}` has no constructor call"))
                    .at(binding.map_or(at, |b| b.expr.span), "external object")
                    .hint(format!(
                        "bind it to its class's constructor: `{name} = {}(...)`",
                        self.classes.def(class).name.name
                    )),
            );
            return;
        };
        let result = (|| -> Result<FlatObject, EvalError> {
            let constructor = match self.classes.member_class(class, "constructor") {
                Some(c) => self.eval.function(ctx, c)?,
                None => {
                    return Err(EvalError::Diag(
                        Diagnostic::error(
                            "E0213",
                            format!("`{}` has no `constructor` function", self.classes.full_name(class)),
                        )
                        .at(b.expr.span, "external object constructed here"),
                    ))
                }
            };
            let destructor = match self.classes.member_class(class, "destructor") {
                Some(d) => Some(self.eval.function(ctx, d)?),
                None => None,
            };
            let mut values = Vec::with_capacity(args.len());
            for a in args {
                values.push(self.eval.eval(ctx, a, b.scope, &[])?);
            }
            let mut given = Vec::with_capacity(named.len());
            for (n, a) in named {
                given.push((n, self.eval.eval(ctx, a, b.scope, &[])?));
            }
            let f = self.eval.functions.get(constructor);
            let args = crate::instantiate::functions::place_arguments(f, func, values, given, b.expr.span)?;
            Ok(FlatObject { var: vid, constructor, args, destructor })
        })();
        match result {
            Ok(o) => self.model.objects.push(o),
            Err(EvalError::NotParameter { name: v, span }) => self.diags.push(
                Diagnostic::error(
                    "E0314",
                    format!("the external object `{name}` is constructed from the variable `{v}`"),
                )
                .at(span, "varies in time")
                .hint("an external object's constructor takes parameter expressions only"),
            ),
            Err(e) => self.report(e),
        }
    }

    /// Evaluates bindings and attributes of every variable, and frees the
    /// attribute modifiers: nothing reads them after this.
    pub(super) fn fill_attributes(&mut self) {
        let tree = self.tree;
        let attributes = std::mem::take(&mut self.attributes);
        for (i, node) in tree.nodes.iter().enumerate() {
            let Some(vid) = self.var_of[i] else { continue };
            let InstKind::Scalar { binding, .. } = &node.kind else { continue };
            let attrs = &attributes[i];
            let id = InstId(i as u32);
            let is_param = matches!(
                self.model.variables[vid.0 as usize].variability,
                Variability::Parameter | Variability::Constant
            );
            let is_string = self.model.variables[vid.0 as usize].ty == ScalarType::String;
            if let Some(&class) = tree.objects.get(&id) {
                self.external_object(vid, class, binding.as_ref(), node.span);
                continue;
            }
            if is_param {
                // A final parameter cannot change, at run time either.
                let fixed = binding.as_ref().is_some_and(|b| b.is_final) || node.decl.is_some_and(|d| d.is_final);
                self.model.variables[vid.0 as usize].structural |= fixed;
                self.eval.not_structural = true;
                let evaluated = self.eval.param_value(tree.ctx(self.classes), id, node.span);
                self.eval.not_structural = false;
                // Lower the binding only when it evaluated: one mistake, one error.
                // One that external code computes when the model runs (a
                // table's bounds) is lowered too: a call at run time.
                let lowered = evaluated.is_ok() || matches!(evaluated, Err(EvalError::External { .. }));
                if let (Some(b), true, false) = (binding, lowered, is_string) {
                    // A binding that evaluated but has no flat form (it compares
                    // Strings or StateSelect literals) keeps just its value.
                    if let Ok(e) = self.lower_binding(b) {
                        self.model.variables[vid.0 as usize].binding = Some(Box::new(e));
                    }
                }
                match evaluated {
                    Ok(v) => self.model.variables[vid.0 as usize].value = scalar_number(&v),
                    Err(EvalError::NotParameter { name, span }) => self.diags.push(
                        Diagnostic::error("E0314", format!("parameter `{}` depends on the variable `{name}`", tree.path(id)))
                            .at(span, "varies in time")
                            .also(node.span, "parameter declared here")
                            .hint("a parameter is constant during a simulation; make this a variable, or bind it to parameters only"),
                    ),
                    // Computed by external code when the model runs (an
                    // external object, a table's bounds): no value now.
                    Err(EvalError::External { .. }) => {}
                    Err(e) => self.report(e),
                }
            }
            for item in attrs {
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
                                format!("attribute `{attr}` of `{}` must be a parameter expression", tree.path(id)),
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
                        Ok(e) => self.model.variables[vid.0 as usize].start = Some(Box::new(e)),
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
                        var.rare_mut().display_unit = interned;
                        true
                    }
                    ("min" | "max" | "nominal", v) => match v.as_f64() {
                        Some(x) => {
                            match attr {
                                "min" => var.rare_mut().min = Some(x),
                                "max" => var.rare_mut().max = Some(x),
                                _ => var.rare_mut().nominal = Some(x),
                            }
                            true
                        }
                        None => false,
                    },
                    ("stateSelect", Value::Enum(e)) if e.ty == "StateSelect" => {
                        match StateSelect::from_literal(&e.literal) {
                            Some(s) => {
                                var.state_select = s;
                                true
                            }
                            None => false,
                        }
                    }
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
                            format!(
                                "attribute `{attr}` of `{}` must be {want}, found {}",
                                tree.path(id),
                                v.type_name()
                            ),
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
        let below = v.min().is_some_and(|m| x < m);
        let above = v.max().is_some_and(|m| x > m);
        if below || above {
            let (bound, lim) = if below { ("min", v.min()) } else { ("max", v.max()) };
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

    pub(super) fn lower_binding(&mut self, b: &Binding<'a>) -> R<FExpr> {
        let (mut l, steps) = match b.select.first() {
            Some(Step::Output(k)) => {
                let mut outs = self.lower_call_outputs(b.expr, b.scope, &[])?;
                if *k >= outs.len() {
                    return Err(Diagnostic::error("E0306", "too few outputs").at(b.expr.span, "this call").into());
                }
                (outs.swap_remove(*k), &b.select[1..])
            }
            _ => (self.lower(b.expr, b.scope, &[])?, &b.select[..]),
        };
        for step in steps {
            l = match (step, l) {
                (Step::Index(i), Lowered::Array(mut items)) => {
                    let i = *i;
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
                (Step::Index(_) | Step::Output(_), s) => s,
                (Step::Field(name), Lowered::Record(mut r)) => match r.fields.iter().position(|(n, _)| n == name) {
                    Some(k) => r.fields.swap_remove(k).1,
                    None => {
                        return Err(Diagnostic::error(
                            "E0306",
                            format!("the record `{}` given here has no field `{name}`", r.class),
                        )
                        .at(b.expr.span, "record value")
                        .into())
                    }
                },
                (Step::Field(name), _) => {
                    return Err(Diagnostic::error("E0306", format!("a record is expected here, with a field `{name}`"))
                        .at(b.expr.span, "not a record")
                        .into())
                }
            };
        }
        match l {
            Lowered::Scalar(e) => Ok(e),
            Lowered::Array(items) => {
                Err(Diagnostic::error("E0306", format!("an array of {} elements is given for a scalar", items.len()))
                    .at(b.expr.span, "array value")
                    .into())
            }
            Lowered::Record(r) => {
                Err(Diagnostic::error("E0306", format!("a record `{}` is given for a scalar", r.class))
                    .at(b.expr.span, "record value")
                    .into())
            }
        }
    }
}

fn scalar_number(v: &Value) -> Option<f64> {
    match v {
        Value::Real(x) => Some(*x),
        Value::Int(n) => Some(*n as f64),
        Value::Bool(b) => Some(if *b { 1.0 } else { 0.0 }),
        _ => None,
    }
}
