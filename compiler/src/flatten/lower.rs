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
use crate::instantiate::{InstId, InstKind};
use crate::syntax::ast::{self, ComponentRef, Expr, ExprKind, UnOp};
use crate::value::Value;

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
            ExprKind::End
            | ExprKind::Matrix(_)
            | ExprKind::Comprehension { .. }
            | ExprKind::FunctionPartial { .. }
            | ExprKind::Index { .. }
            | ExprKind::Break => {
                return Err(crate::instantiate::unsupported::expression(e).map_or(EvalError::Silent, EvalError::Diag))
            }
        })
    }

    fn lower_ref(&mut self, cref: &ComponentRef, scope: InstId, env: &[(&'a str, i64)]) -> R<Lowered> {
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

    fn node_expr(&self, id: InstId, span: Span) -> R<Lowered> {
        let node = self.tree.node(id);
        if let InstKind::Scalar { ty: crate::instantiate::classes::Builtin::Enumeration, .. } = node.kind {
            return Err(Diagnostic::error("E0306", format!("`{}` is an enumeration value, not a number", node.path))
                .at(span, "enumeration used as a number")
                .hint(format!("compare it with a literal, e.g. `{} == StateSelect.prefer`", node.path))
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
            "semiLinear" | "div" | "rem" => {
                let mut scalars = Vec::new();
                for i in 0..if name == "semiLinear" { 3 } else { 2 } {
                    let a = arg(i)?;
                    match self.lower(a, scope, env)? {
                        Lowered::Scalar(x) => scalars.push(x),
                        Lowered::Array(_) => {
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
