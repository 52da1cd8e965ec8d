//! Flattening, expressions: AST expressions lowered to flat expressions
//! (`FExpr` over `VarId`s), scalars or arrays of them.
//!
//! In: an expression, its scope and the `for` variables in scope (through
//! the [`Flattener`] context). Out: a `Lowered` value: parameters that are
//! known become constants, references become variables, array operations
//! are expanded element-wise. Must not: create variables or equations.

use super::flat::*;
use super::{Flattener, Lowered, R};
use crate::builtins::{self, Func};
use crate::diagnostic::{Diagnostic, Span};
use crate::instantiate::eval::{EvalError, Target};
use crate::instantiate::functions::Callee;
use crate::instantiate::{InstId, InstKind};
use crate::syntax::ast::{self, ComponentRef, Expr, ExprKind, UnOp};
use crate::value::{Tree, Value};

impl<'t, 'a, 'c> Flattener<'t, 'a, 'c> {
    pub(super) fn lower(&mut self, e: &'a Expr, scope: InstId, env: &[(&'a str, i64)]) -> R<Lowered> {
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
            ExprKind::Binary { op, lhs, rhs }
                if self.is_enumeration(lhs, scope, env) || self.is_enumeration(rhs, scope, env) =>
            {
                // Enumeration values exist at compile time only: a
                // comparison of them is decided here.
                match self.eval.eval(self.tree.ctx(self.classes), e, scope, env)? {
                    Value::Bool(b) => Scalar(FExpr::Bool(b)),
                    other => {
                        return Err(Diagnostic::error(
                            "E0306",
                            format!("operator `{}` on enumeration values", crate::instantiate::eval::bin_sym(*op)),
                        )
                        .at(e.span, format!("gives {}, not a Boolean", other.type_name()))
                        .hint("enumeration values can be compared with `==` and `<>`")
                        .into())
                    }
                }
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
                    if let FExpr::Bool(known) = cond {
                        // Decided at compile time (a comparison of
                        // enumeration values): keep only the branch taken.
                        if known {
                            acc = then;
                        }
                        continue;
                    }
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
            ExprKind::Matrix(rows) => {
                let mut out = Vec::with_capacity(rows.len());
                for r in rows {
                    let mut row = Vec::with_capacity(r.len());
                    for x in r {
                        row.push(self.lower(x, scope, env)?);
                    }
                    out.push(row);
                }
                crate::arith::matrix(out, e.span)?
            }
            ExprKind::End => {
                let v = self.eval.eval(self.tree.ctx(self.classes), e, scope, env)?;
                from_value(&v, e.span)?
            }
            ExprKind::Comprehension { body, indices } => self.lower_comprehension(body, indices, scope, env)?,
            ExprKind::FunctionPartial { .. } | ExprKind::Index { .. } | ExprKind::Break => {
                return Err(crate::instantiate::unsupported::expression(e).map_or(EvalError::Silent, EvalError::Diag))
            }
        })
    }

    /// `{body for i in r, ...}`: the body lowered once per index value.
    fn lower_comprehension(
        &mut self,
        body: &'a Expr,
        indices: &'a [(ast::Ident, Option<Expr>)],
        scope: InstId,
        env: &[(&'a str, i64)],
    ) -> R<Lowered> {
        let Some(((name, range), rest)) = indices.split_first() else { return self.lower(body, scope, env) };
        let values = crate::instantiate::eval::loop_values(
            &mut self.eval,
            self.tree.ctx(self.classes),
            name,
            range.as_ref(),
            scope,
            env,
        )?;
        let mut out = Vec::with_capacity(values.len());
        for i in values {
            let mut inner = env.to_vec();
            inner.push((name.name.as_str(), i));
            out.push(self.lower_comprehension(body, rest, scope, &inner)?);
        }
        Ok(Lowered::Array(out))
    }

    /// `min`, `max`, `sum` and `product` of one array (or of a
    /// comprehension): its scalars folded, from the first.
    fn reduction(
        &mut self,
        name: &str,
        arg: &'a Expr,
        span: Span,
        scope: InstId,
        env: &[(&'a str, i64)],
    ) -> R<Lowered> {
        let x = self.lower(arg, scope, env)?;
        reduce(name, x, span)
    }

    pub(super) fn lower_ref(&mut self, cref: &ComponentRef, scope: InstId, env: &[(&'a str, i64)]) -> R<Lowered> {
        if crate::instantiate::eval::has_slice(cref) {
            let (id, subs) = self.eval.sliced(self.tree.ctx(self.classes), cref, scope, env)?;
            let whole = self.node_expr(id, cref.span)?;
            return crate::instantiate::eval::select_slices(&whole, &subs, cref.span);
        }
        let target = self.eval.resolve(self.tree.ctx(self.classes), cref, scope, env)?;
        Ok(match target {
            Target::LoopVar(i) => Lowered::Scalar(FExpr::Const(i as f64)),
            Target::Constant(x) => Lowered::Scalar(FExpr::Const(x)),
            Target::Value(Value::Enum(e)) => {
                return Err(Diagnostic::error(
                    "E0306",
                    format!("`{}.{}` is an enumeration literal, not a number", e.ty, e.literal),
                )
                .at(cref.span, "enumeration literal")
                .hint("compare enumeration values with `==`, or give a literal in a modifier such as `stateSelect`")
                .into())
            }
            Target::Value(v) => from_value(&v, cref.span)?,
            Target::Time => Lowered::Scalar(FExpr::Time),
            Target::Unresolved => return Err(EvalError::Silent),
            Target::Node(id) => self.node_expr(id, cref.span)?,
        })
    }

    /// Does `e` denote an enumeration value (a literal, or a parameter of
    /// an enumeration type)?
    fn is_enumeration(&mut self, e: &Expr, scope: InstId, env: &[(&'a str, i64)]) -> bool {
        let ExprKind::Ref(cref) = &e.kind else { return false };
        match self.eval.resolve(self.tree.ctx(self.classes), cref, scope, env) {
            Ok(Target::Value(Value::Enum(_))) => true,
            Ok(Target::Node(id)) => {
                matches!(
                    self.tree.node(id).kind,
                    InstKind::Scalar { ty: crate::instantiate::classes::Builtin::Enumeration, .. }
                )
            }
            _ => false,
        }
    }

    pub(super) fn node_expr(&self, id: InstId, span: Span) -> R<Lowered> {
        let node = self.tree.node(id);
        if let InstKind::Scalar { ty: crate::instantiate::classes::Builtin::Enumeration, .. } = node.kind {
            let path = self.tree.path(id);
            return Err(Diagnostic::error("E0306", format!("`{path}` is an enumeration value, not a number"))
                .at(span, "enumeration used as a number")
                .hint(format!("compare it with a literal, e.g. `{path} == StateSelect.prefer`"))
                .into());
        }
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
            InstKind::Model { class, .. } if self.classes.def(*class).kind == ast::ClassKind::Record => {
                let mut fields = Vec::with_capacity(node.children.len());
                for &c in &node.children {
                    fields.push((self.tree.node(c).name.clone(), self.node_expr(c, span)?));
                }
                Ok(Lowered::Record(Box::new(super::LRecord {
                    class: self.classes.full_name(*class).to_string(),
                    fields,
                })))
            }
            InstKind::Model { class, .. } => {
                let what = if node.connector { "connector" } else { "component" };
                let path = self.tree.path(id);
                let mut d = Diagnostic::error(
                    "E0306",
                    format!("`{path}` is a {what} of class `{}`, not a variable", self.classes.full_name(*class)),
                )
                .at(span, format!("{what} used as a value"));
                let names: Vec<&str> = node.children.iter().map(|c| self.tree.node(*c).name.as_str()).collect();
                if !names.is_empty() {
                    d = d.hint(format!(
                        "use one of its variables: {}",
                        names.iter().map(|n| format!("`{path}.{n}`")).collect::<Vec<_>>().join(", ")
                    ));
                }
                Err(d.into())
            }
            InstKind::Error | InstKind::Outer { .. } => Err(EvalError::Silent),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn lower_call(
        &mut self,
        e: &'a Expr,
        func: &ast::Name,
        args: &'a [Expr],
        named: &'a [(ast::Ident, Expr)],
        scope: InstId,
        env: &[(&'a str, i64)],
    ) -> R<Lowered> {
        let name = func.dotted();
        if builtins::parameters(&name).is_some() && name != "assert" {
            return self.lower_operator(e, func, args, named, scope, env);
        }
        if crate::instantiate::eval::asks_graph(&name) {
            let v = self.eval.eval(self.tree.ctx(self.classes), e, scope, env)?;
            return from_value(&v, e.span);
        }
        if let Some(m) =
            crate::instantiate::functions::member_function(&self.eval, self.tree.ctx(self.classes), func, scope)
        {
            return self.lower_user_call(e, m.class, &m.defaults, func, args, named, scope, env);
        }
        if !matches!(name.as_str(), "der" | "initial" | "terminal" | "size") {
            let lexical = self.eval.lexical_of(&self.tree.nodes, scope);
            let ctx = self.tree.ctx(self.classes);
            if let Ok(Callee::User(c)) = crate::instantiate::functions::resolve_callee(ctx, lexical, func) {
                return self.lower_user_call(e, c, &[], func, args, named, scope, env);
            }
        }
        if let Some((id, _)) = named.first() {
            let lexical = self.eval.lexical_of(&self.tree.nodes, scope);
            crate::instantiate::eval::resolve_function(self.tree.ctx(self.classes), lexical, func)?;
            return Err(Diagnostic::error("E0306", format!("`{name}` takes no named arguments"))
                .at(id.span, "named argument")
                .into());
        }
        if name == "initial" || name == "terminal" {
            if !args.is_empty() {
                return Err(Diagnostic::error("E0306", format!("`{name}()` takes no arguments"))
                    .at(e.span, "wrong number of arguments")
                    .into());
            }
            return Ok(Lowered::Scalar(if name == "initial" { FExpr::Initial } else { FExpr::Terminal }));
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
        if args.len() == 1 && matches!(name.as_str(), "min" | "max" | "sum" | "product") {
            return self.reduction(&name, &args[0], e.span, scope, env);
        }
        if ARRAY_BUILTINS.contains(&name.as_str()) {
            let mut lowered = Vec::with_capacity(args.len());
            for a in args {
                lowered.push(self.lower(a, scope, env)?);
            }
            return array_builtin(&name, lowered, e.span);
        }
        if matches!(name.as_str(), "identity" | "linspace" | "cat") {
            let v = self.eval.eval(self.tree.ctx(self.classes), e, scope, env)?;
            return from_value(&v, e.span);
        }
        let lexical = self.eval.lexical_of(&self.tree.nodes, scope);
        let sig = crate::instantiate::eval::resolve_function(self.tree.ctx(self.classes), lexical, func)?;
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
                let whole = Lowered::Array(items);
                let mut shape = Vec::new();
                let mut cur = &whole;
                while let Some(items) = cur.items() {
                    shape.push(items.len());
                    match items.first() {
                        Some(first) => cur = first,
                        None => break,
                    }
                }
                let n = |k: usize| Lowered::Scalar(FExpr::Const(shape[k] as f64));
                match args.get(1).map(|d| self.eval.eval(self.tree.ctx(self.classes), d, scope, env)) {
                    None => Ok(Lowered::Array((0..shape.len()).map(n).collect())),
                    Some(Ok(Value::Int(d))) if d >= 1 && d as usize <= shape.len() => Ok(n(d as usize - 1)),
                    Some(Ok(_)) => {
                        Err(Diagnostic::error("E0306", format!("`size(a, d)`: `a` has {} dimension(s)", shape.len()))
                            .at(args[1].span, "dimension out of range")
                            .into())
                    }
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
            None if sig.name == "integer" => match self.eval.eval(self.tree.ctx(self.classes), e, scope, env) {
                // Of a variable: `floor`, at run time (an Integer-valued Real).
                Err(EvalError::NotParameter { .. }) => {
                    let x = self.lower(&args[0], scope, env)?;
                    Ok(map1(x, &mut |x| FExpr::Call(Func::Floor, vec![x])))
                }
                v => from_value(&v?, e.span),
            },
            None => {
                // Array constructors and `size`: values known at compile time.
                let v = self.eval.eval(self.tree.ctx(self.classes), e, scope, env)?;
                from_value(&v, e.span)
            }
        }
    }
}

impl<'t, 'a, 'c> Flattener<'t, 'a, 'c> {
    /// The operators the front end rewrites (see `builtins::OPERATORS`).
    #[allow(clippy::too_many_arguments)]
    fn lower_operator(
        &mut self,
        e: &'a Expr,
        func: &ast::Name,
        args: &'a [Expr],
        named: &'a [(ast::Ident, Expr)],
        scope: InstId,
        env: &[(&'a str, i64)],
    ) -> R<Lowered> {
        let bound = builtins::bind_arguments(func, args, named, e.span)?;
        let arg = |i: usize| builtins::required(&bound, i, func, e.span);
        let name = func.dotted();
        match name.as_str() {
            "smooth" => self.lower(arg(1)?, scope, env),
            // Known at compile time: of an enumeration value, or the count
            // of a connector's connections.
            "Integer" | "cardinality" => {
                let v = self.eval.eval(self.tree.ctx(self.classes), e, scope, env)?;
                from_value(&v, e.span)
            }
            "homotopy" => self.lower(arg(0)?, scope, env),
            "pre" | "edge" | "change" | "sample" | "reinit" | "terminate" => {
                self.lower_event(e, &name, &bound, scope, env)
            }
            "semiLinear" | "div" | "rem" => {
                let mut scalars = Vec::new();
                for i in 0..if name == "semiLinear" { 3 } else { 2 } {
                    let a = arg(i)?;
                    match self.lower(a, scope, env)? {
                        Lowered::Scalar(x) => scalars.push(x),
                        Lowered::Array(_) | Lowered::Record(_) => {
                            return Err(Diagnostic::error("E0310", format!("`{name}` of arrays is not supported yet"))
                                .at(a.span, "an array")
                                .into())
                        }
                    }
                }
                let x = scalars.remove(0);
                let zero = FExpr::Const(0.0);
                Ok(Lowered::Scalar(match name.as_str() {
                    "semiLinear" => {
                        let (k1, k2) = (scalars.remove(0), scalars.remove(0));
                        FExpr::If(
                            Box::new(FExpr::binary(BinOp::Ge, x.clone(), zero)),
                            Box::new(FExpr::binary(BinOp::Mul, k1, x.clone())),
                            Box::new(FExpr::binary(BinOp::Mul, k2, x)),
                        )
                    }
                    "div" => truncated_quotient(x, scalars.remove(0)),
                    _ => {
                        let y = scalars.remove(0);
                        let q = truncated_quotient(x.clone(), y.clone());
                        FExpr::binary(BinOp::Sub, x, FExpr::binary(BinOp::Mul, q, y))
                    }
                }))
            }
            _ => Err(Diagnostic::error("E0306", format!("`{name}(...)` is a String and cannot appear in an equation"))
                .at(e.span, "String value")
                .into()),
        }
    }
}

/// `x / y` truncated towards zero, as `div` defines it.
fn truncated_quotient(x: FExpr, y: FExpr) -> FExpr {
    let q = FExpr::binary(BinOp::Div, x, y);
    FExpr::If(
        Box::new(FExpr::binary(BinOp::Ge, q.clone(), FExpr::Const(0.0))),
        Box::new(FExpr::Call(Func::Floor, vec![q.clone()])),
        Box::new(FExpr::Call(Func::Ceil, vec![q])),
    )
}

/// The scalars of a lowered value, in order (a record's field by field).
pub(super) fn scalars_into(l: Lowered, out: &mut Vec<FExpr>) {
    match l {
        Lowered::Scalar(x) => out.push(x),
        Lowered::Array(items) => items.into_iter().for_each(|x| scalars_into(x, out)),
        Lowered::Record(r) => r.fields.into_iter().for_each(|(_, x)| scalars_into(x, out)),
    }
}

/// `min`, `max`, `sum` or `product` of one array: its scalars folded,
/// from the first.
pub(super) fn reduce(name: &str, x: Lowered, span: Span) -> R<Lowered> {
    let mut items = Vec::new();
    scalars_into(x, &mut items);
    let mut it = items.into_iter();
    let Some(first) = it.next() else {
        return match name {
            "sum" => Ok(Lowered::Scalar(FExpr::Const(0.0))),
            "product" => Ok(Lowered::Scalar(FExpr::Const(1.0))),
            _ => Err(Diagnostic::error("E0306", format!("`{name}` of an empty array")).at(span, "no elements").into()),
        };
    };
    Ok(Lowered::Scalar(it.fold(first, |acc, x| match name {
        "min" => FExpr::Call(Func::Min, vec![acc, x]),
        "max" => FExpr::Call(Func::Max, vec![acc, x]),
        "sum" => FExpr::binary(BinOp::Add, acc, x),
        _ => FExpr::binary(BinOp::Mul, acc, x),
    })))
}

/// The array built-ins `array_builtin` lowers.
pub(super) const ARRAY_BUILTINS: &[&str] =
    &["cross", "skew", "transpose", "outerProduct", "vector", "scalar", "matrix", "diagonal", "symmetric", "ndims"];

pub(super) fn from_value(v: &Value, span: Span) -> R<Lowered> {
    Ok(match v {
        Value::Real(x) => Lowered::Scalar(FExpr::Const(*x)),
        Value::Int(n) => Lowered::Scalar(FExpr::Const(*n as f64)),
        Value::Bool(b) => Lowered::Scalar(FExpr::Bool(*b)),
        Value::Array(items) => Lowered::Array(items.iter().map(|i| from_value(i, span)).collect::<R<Vec<_>>>()?),
        Value::Record(r) => {
            let mut fields = Vec::with_capacity(r.fields.len());
            for (n, v) in &r.fields {
                fields.push((n.clone(), from_value(v, span)?));
            }
            Lowered::Record(Box::new(super::LRecord { class: r.class.clone(), fields }))
        }
        other => {
            return Err(Diagnostic::error("E0306", format!("a {} cannot appear in an equation", other.type_name()))
                .at(span, "not a number")
                .into())
        }
    })
}

pub(super) fn flat_op(op: ast::BinOp) -> BinOp {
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

pub(super) fn map1(x: Lowered, f: &mut dyn FnMut(FExpr) -> FExpr) -> Lowered {
    match x {
        Lowered::Scalar(s) => Lowered::Scalar(f(s)),
        Lowered::Array(items) => Lowered::Array(items.into_iter().map(|i| map1(i, f)).collect()),
        Lowered::Record(mut r) => {
            r.fields = std::mem::take(&mut r.fields).into_iter().map(|(n, x)| (n, map1(x, f))).collect();
            Lowered::Record(r)
        }
    }
}

/// Element-wise combination of two same-shaped values (records field by
/// field).
pub(super) fn zip2(a: Lowered, b: Lowered, span: Span, f: &mut dyn FnMut(FExpr, FExpr) -> FExpr) -> R<Lowered> {
    match (a, b) {
        (Lowered::Scalar(x), Lowered::Scalar(y)) => Ok(Lowered::Scalar(f(x, y))),
        (Lowered::Array(xs), Lowered::Array(ys)) if xs.len() == ys.len() => {
            Ok(Lowered::Array(xs.into_iter().zip(ys).map(|(x, y)| zip2(x, y, span, f)).collect::<R<Vec<_>>>()?))
        }
        (Lowered::Record(a), Lowered::Record(b)) => {
            let pairs = a.pair_with(*b, span)?;
            let class = pairs.0;
            let mut fields = Vec::with_capacity(pairs.1.len());
            for (n, x, y) in pairs.1 {
                fields.push((n, zip2(x, y, span, f)?));
            }
            Ok(Lowered::Record(Box::new(super::LRecord { class, fields })))
        }
        (Lowered::Record(r), _) | (_, Lowered::Record(r)) => Err(Diagnostic::error(
            "E0306",
            format!("a record `{}` cannot be combined with a value that is not a record", r.class),
        )
        .at(span, "record and non-record")
        .into()),
        _ => Err(Diagnostic::error("E0306", "array sizes differ").at(span, "size mismatch").into()),
    }
}

/// `.*`, `./`, `.^`: element by element, a scalar applying to every element.
pub(super) fn elementwise(op: BinOp, a: Lowered, b: Lowered, span: Span) -> R<Lowered> {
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
        (Lowered::Record(r), _) | (_, Lowered::Record(r)) => Err(no_record_arithmetic(&r, op, span)),
    }
}

/// Records have no arithmetic (only `operator record`s, which vibc does
/// not support yet, define it).
fn no_record_arithmetic(r: &super::LRecord, op: BinOp, span: Span) -> EvalError {
    Diagnostic::error("E0306", format!("operator `{}` is not defined for the record `{}`", op.symbol(), r.class))
        .at(span, "record operand")
        .hint("combine the record's fields instead, e.g. `r.x + q.x`")
        .into()
}

pub(super) fn binary(op: BinOp, a: Lowered, b: Lowered, span: Span) -> R<Lowered> {
    use Lowered::*;
    match (a, b) {
        (Record(r), _) | (_, Record(r)) => Err(no_record_arithmetic(&r, op, span)),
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
        (a @ Array(_), b @ Array(_)) if op == BinOp::Mul && (a.rank() == 2 || b.rank() == 2) => {
            lowered_matrix_product(a, b, span)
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
                Lowered::Record(r) => format!("a record `{}`", r.class),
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

pub(super) fn call_elementwise(f: Func, args: Vec<Lowered>, span: Span) -> R<Lowered> {
    if args.iter().any(|a| matches!(a, Lowered::Record(_))) {
        return Err(Diagnostic::error("E0306", format!("`{}` of a record", f.name()))
            .at(span, "record argument")
            .into());
    }
    let mut scalars = Vec::with_capacity(args.len());
    for a in &args {
        match a {
            Lowered::Scalar(s) => scalars.push(s.clone()),
            _ => break,
        }
    }
    if scalars.len() == args.len() {
        return Ok(Lowered::Scalar(FExpr::Call(f, scalars)));
    }
    if args.len() == 1 {
        return Ok(map1(args.into_iter().next().expect("one"), &mut |x| FExpr::Call(f, vec![x])));
    }
    Err(Diagnostic::error("E0306", format!("`{}` takes scalar arguments", f.name())).at(span, "array argument").into())
}

impl Tree for Lowered {
    fn items(&self) -> Option<&[Lowered]> {
        match self {
            Lowered::Array(items) => Some(items),
            Lowered::Scalar(_) | Lowered::Record(_) => None,
        }
    }
    fn into_items(self) -> Result<Vec<Lowered>, Lowered> {
        match self {
            Lowered::Array(items) => Ok(items),
            x => Err(x),
        }
    }
    fn array(items: Vec<Lowered>) -> Lowered {
        Lowered::Array(items)
    }
}

/// `a * b` with a matrix on at least one side (specification 10.6.4).
fn lowered_matrix_product(a: Lowered, b: Lowered, span: Span) -> R<Lowered> {
    use Lowered::Array;
    let dot = |x: &[Lowered], y: &[Lowered]| -> R<Lowered> {
        if x.len() != y.len() {
            return Err(Diagnostic::error("E0306", format!("array sizes differ: {} and {}", x.len(), y.len()))
                .at(span, "size mismatch in a matrix product")
                .into());
        }
        binary(BinOp::Mul, Array(x.to_vec()), Array(y.to_vec()), span)
    };
    let columns = |m: &[Lowered]| -> Vec<Vec<Lowered>> {
        let n = m.first().and_then(|r| r.items()).map_or(0, |r| r.len());
        (0..n)
            .map(|j| m.iter().map(|r| r.items().map_or_else(|| r.clone(), |items| items[j].clone())).collect())
            .collect()
    };
    let (ra, rb) = (a.rank(), b.rank());
    let (Array(xs), Array(ys)) = (a, b) else { unreachable!("arrays") };
    Ok(match (ra, rb) {
        (2, 1) => Array(xs.iter().map(|r| dot(r.items().unwrap_or(&[]), &ys)).collect::<R<Vec<_>>>()?),
        (1, 2) => Array(columns(&ys).iter().map(|c| dot(&xs, c)).collect::<R<Vec<_>>>()?),
        (2, 2) => {
            let cols = columns(&ys);
            let mut out = Vec::with_capacity(xs.len());
            for r in &xs {
                out.push(Array(cols.iter().map(|c| dot(r.items().unwrap_or(&[]), c)).collect::<R<Vec<_>>>()?));
            }
            Array(out)
        }
        _ => {
            return Err(Diagnostic::error(
                "E0306",
                format!("a product of arrays of {ra} and {rb} dimensions is not defined"),
            )
            .at(span, "matrix product")
            .into())
        }
    })
}

/// The array built-ins on lowered expressions (specification 10.3).
pub(super) fn array_builtin(name: &str, args: Vec<Lowered>, span: Span) -> R<Lowered> {
    use Lowered::{Array, Scalar};
    let bad = |what: &str| -> EvalError {
        Diagnostic::error("E0306", format!("`{name}` expects {what}")).at(span, "wrong argument").into()
    };
    let vec3 = |l: &Lowered| -> R<[FExpr; 3]> {
        match l.items() {
            Some([Scalar(a), Scalar(b), Scalar(c)]) => Ok([a.clone(), b.clone(), c.clone()]),
            _ => Err(bad("vectors of 3 elements")),
        }
    };
    let mul = |a: &FExpr, b: &FExpr| FExpr::binary(BinOp::Mul, a.clone(), b.clone());
    let sub = |a: FExpr, b: FExpr| FExpr::binary(BinOp::Sub, a, b);
    let neg = |a: &FExpr| FExpr::Neg(Box::new(a.clone()));
    let zero = || Scalar(FExpr::Const(0.0));
    let row = |xs: Vec<FExpr>| Array(xs.into_iter().map(Scalar).collect());
    let mut scalars = Vec::new();
    fn flat(l: &Lowered, out: &mut Vec<FExpr>) {
        match l {
            Lowered::Scalar(x) => out.push(x.clone()),
            Lowered::Array(items) => items.iter().for_each(|x| flat(x, out)),
            Lowered::Record(r) => r.fields.iter().for_each(|(_, x)| flat(x, out)),
        }
    }
    let one = |i: usize| args.get(i).ok_or_else(|| bad("more arguments"));
    Ok(match name {
        "cross" => {
            let (a, b) = (vec3(one(0)?)?, vec3(one(1)?)?);
            row(vec![
                sub(mul(&a[1], &b[2]), mul(&a[2], &b[1])),
                sub(mul(&a[2], &b[0]), mul(&a[0], &b[2])),
                sub(mul(&a[0], &b[1]), mul(&a[1], &b[0])),
            ])
        }
        "skew" => {
            let a = vec3(one(0)?)?;
            Array(vec![
                Array(vec![zero(), Scalar(neg(&a[2])), Scalar(a[1].clone())]),
                Array(vec![Scalar(a[2].clone()), zero(), Scalar(neg(&a[0]))]),
                Array(vec![Scalar(neg(&a[1])), Scalar(a[0].clone()), zero()]),
            ])
        }
        "transpose" => {
            let m = one(0)?;
            let rows = m.items().ok_or_else(|| bad("a matrix"))?;
            let n = rows.first().and_then(|r| r.items()).map(|r| r.len()).ok_or_else(|| bad("a matrix"))?;
            Array(
                (0..n)
                    .map(|j| Array(rows.iter().map(|r| r.items().map_or_else(zero, |r| r[j].clone())).collect()))
                    .collect(),
            )
        }
        "outerProduct" => {
            let (Some(a), Some(b)) = (one(0)?.items(), one(1)?.items()) else { return Err(bad("two vectors")) };
            let mut out = Vec::with_capacity(a.len());
            for x in a {
                let mut r = Vec::with_capacity(b.len());
                for y in b {
                    r.push(binary(BinOp::Mul, x.clone(), y.clone(), span)?);
                }
                out.push(Array(r));
            }
            Array(out)
        }
        "vector" => {
            flat(one(0)?, &mut scalars);
            row(scalars)
        }
        "scalar" => {
            flat(one(0)?, &mut scalars);
            match <[FExpr; 1]>::try_from(scalars) {
                Ok([x]) => Scalar(x),
                Err(v) => return Err(bad(&format!("one element, not {}", v.len()))),
            }
        }
        "matrix" => match one(0)? {
            Lowered::Record(_) => return Err(bad("an array, not a record")),
            Scalar(x) => Array(vec![row(vec![x.clone()])]),
            Array(items) => Array(
                items
                    .iter()
                    .map(|x| {
                        let mut r = Vec::new();
                        flat(x, &mut r);
                        row(r)
                    })
                    .collect(),
            ),
        },
        "diagonal" => {
            let v = one(0)?.items().ok_or_else(|| bad("a vector"))?;
            Array(
                (0..v.len())
                    .map(|i| Array((0..v.len()).map(|j| if i == j { v[i].clone() } else { zero() }).collect()))
                    .collect(),
            )
        }
        "symmetric" => {
            let rows = one(0)?.items().ok_or_else(|| bad("a square matrix"))?;
            let at = |i: usize, j: usize| rows[i].items().map_or_else(zero, |r| r[j].clone());
            Array(
                (0..rows.len())
                    .map(|i| Array((0..rows.len()).map(|j| if i > j { at(j, i) } else { at(i, j) }).collect()))
                    .collect(),
            )
        }
        _ => Scalar(FExpr::Const(one(0)?.rank() as f64)),
    })
}
