//! Flattening, calls of Modelica functions in equations.
//!
//! In: a call of a function class (resolved by `instantiate::functions`),
//! its arguments, scope and `for` variables. Out: a `Lowered` value, the
//! first way that applies:
//! 1. every argument is a parameter expression: the call is made now, by
//!    the interpreter, and its value is a constant (the parameters read
//!    become structural, so changing one compiles again);
//! 2. the function is straight-line (assignments only, scalar inputs and
//!    first output, built-in and straight-line callees): its body is
//!    inlined, so the call is an ordinary expression that runs, and that
//!    index reduction and the Jacobian differentiate; its `if` conditions
//!    are wrapped in `noEvent`, since relations in a function generate no
//!    events;
//! 3. otherwise an `FExpr::FnCall` over the arguments' scalars, which the
//!    balance check counts and `reduce_model` refuses (not supported yet).
//!
//! Must not: create variables or equations.

use super::flat::*;
use super::lower::{binary, call_elementwise, elementwise, flat_op, from_value, map1, zip2};
use super::{Flattener, Lowered, R};
use crate::function::{FnExpr, FnId, Function, LocalKind, Stmt};
use crate::instantiate::classes::ClassId;
use crate::instantiate::eval::EvalError;
use crate::instantiate::functions::{resolve_callee, Callee};
use crate::instantiate::InstId;
use crate::syntax::ast::{self, Expr, ExprKind, UnOp};
use crate::value::{Tree, Value};

/// How deep inlining follows straight-line callees.
const MAX_INLINE_DEPTH: usize = 16;

impl<'t, 'a, 'c> Flattener<'t, 'a, 'c> {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn lower_user_call(
        &mut self,
        e: &'a Expr,
        class: ClassId,
        defaults: &[(&'a ast::Ident, &'a Expr, InstId)],
        func: &ast::Name,
        args: &'a [Expr],
        named: &'a [(ast::Ident, Expr)],
        scope: InstId,
        env: &[(&'a str, i64)],
    ) -> R<Lowered> {
        let ctx = self.tree.ctx(self.classes);
        match self.eval.eval(ctx, e, scope, env) {
            Ok(v) => return from_value(&v, e.span),
            // Known only at run time: a call in the equations.
            Err(EvalError::NotParameter { .. } | EvalError::External { .. }) => {}
            Err(other) => return Err(other),
        }
        let id = self.eval.function(ctx, class)?;
        let placed = self.placed_arguments(id, e, func, defaults, args, named, scope, env)?;
        call_placed(&self.eval.functions, id, placed, 0, e.span)
    }

    /// The arguments of a call of `id`, lowered and placed on its inputs.
    #[allow(clippy::too_many_arguments)]
    fn placed_arguments(
        &mut self,
        id: FnId,
        e: &'a Expr,
        func: &ast::Name,
        defaults: &[(&'a ast::Ident, &'a Expr, InstId)],
        args: &'a [Expr],
        named: &'a [(ast::Ident, Expr)],
        scope: InstId,
        env: &[(&'a str, i64)],
    ) -> R<Vec<Option<Lowered>>> {
        let ty_of = |f: &Function, k: Option<usize>| k.and_then(|k| f.inputs.get(k)).map(|&s| f.locals[s as usize].ty);
        let mut lowered = Vec::with_capacity(args.len());
        for (k, a) in args.iter().enumerate() {
            let ty = ty_of(self.eval.functions.get(id), Some(k));
            lowered.push(self.lower_argument(a, ty, scope, env)?);
        }
        let mut named_lowered = Vec::with_capacity(named.len());
        for (n, a) in named {
            let f = self.eval.functions.get(id);
            let ty = ty_of(f, f.input_position(&n.name));
            named_lowered.push((n, self.lower_argument(a, ty, scope, env)?));
        }
        for &(n, x, at) in defaults {
            let f = self.eval.functions.get(id);
            let positional = f.input_position(&n.name).is_some_and(|k| k < args.len());
            if !positional && !named.iter().any(|(m, _)| m.name == n.name) {
                let ty = ty_of(f, f.input_position(&n.name));
                named_lowered.push((n, self.lower_argument(x, ty, at, &[])?));
            }
        }
        crate::instantiate::functions::place_arguments(
            self.eval.functions.get(id),
            func,
            lowered,
            named_lowered,
            e.span,
        )
    }

    /// An argument for an input of type `ty`: an enumeration (known at
    /// compile time) as its literal's position, what the inlined body
    /// compares it with; anything else lowered.
    fn lower_argument(
        &mut self,
        a: &'a Expr,
        ty: Option<crate::function::ScalarType>,
        scope: InstId,
        env: &[(&'a str, i64)],
    ) -> R<Lowered> {
        if ty == Some(crate::function::ScalarType::Enumeration) {
            if let Value::Enum(lit) = self.eval.eval(self.tree.ctx(self.classes), a, scope, env)? {
                return Ok(Lowered::Scalar(FExpr::Const(lit.index as f64)));
            }
        }
        self.lower(a, scope, env)
    }

    /// `(a, b) = f(x)`: every output of the call, for an equation per
    /// output.
    pub(super) fn lower_call_outputs(&mut self, e: &'a Expr, scope: InstId, env: &[(&'a str, i64)]) -> R<Vec<Lowered>> {
        let not_a_call = || -> EvalError {
            crate::diagnostic::Diagnostic::error(
                "E0306",
                "`(a, b) = ...` needs a call of a function with several outputs",
            )
            .at(e.span, "not a function call")
            .into()
        };
        let ExprKind::Call { func, args, named } = &e.kind else { return Err(not_a_call()) };
        let ctx = self.tree.ctx(self.classes);
        let lexical = self.eval.lexical_of(&self.tree.nodes, scope);
        let Callee::User(class) = resolve_callee(ctx, lexical, func)? else { return Err(not_a_call()) };
        match self.eval.call_user_outputs(ctx, e, class, &[], args, named, scope, env) {
            Ok(vals) => return vals.iter().map(|v| from_value(v, e.span)).collect(),
            // Known only at run time: a call in the equations.
            Err(EvalError::NotParameter { .. } | EvalError::External { .. }) => {}
            Err(other) => return Err(other),
        }
        let id = self.eval.function(ctx, class)?;
        let placed = self.placed_arguments(id, e, func, &[], args, named, scope, env)?;
        let n = self.eval.functions.get(id).outputs.len();
        (0..n).map(|k| call_placed(&self.eval.functions, id, placed.clone(), k, e.span)).collect()
    }
}

/// A call of `id` with its arguments placed (one per input; `None` for a
/// default): evaluated if constant, inlined, or kept as a call.
pub(super) fn call_function(
    table: &crate::function::FunctionTable,
    id: FnId,
    placed: Vec<Option<Lowered>>,
    span: crate::diagnostic::Span,
) -> R<Lowered> {
    call_placed(table, id, placed, 0, span)
}

/// A call with its arguments placed: vectorized over the arrays given for
/// scalar inputs (specification 12.4.6), then inlined, or kept as a call.
fn call_placed(
    table: &crate::function::FunctionTable,
    id: FnId,
    placed: Vec<Option<Lowered>>,
    output: usize,
    span: crate::diagnostic::Span,
) -> R<Lowered> {
    let f = table.get(id);
    let n = crate::function::interp::vectorized(f, &placed, span)
        .map_err(|fail| crate::diagnostic::Diagnostic::error("E0306", fail.message).at(span, "this call"))?;
    if let Some(n) = n {
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            let mut a = placed.clone();
            for (k, slot) in f.inputs.iter().enumerate() {
                if let (true, Some(Lowered::Array(items))) = (f.locals[*slot as usize].dims.is_empty(), &placed[k]) {
                    a[k] = Some(items[i].clone());
                }
            }
            out.push(call_placed(table, id, a, output, span)?);
        }
        return Ok(Lowered::Array(out));
    }
    if let Some(v) = inline(table, id, &placed, output, span, 0)? {
        return Ok(v);
    }
    // A record argument is passed as its scalars, field by field (the
    // callee's declared record type lays them out again): its size is
    // their count.
    let mut shapes: Vec<Option<Vec<usize>>> = Vec::with_capacity(placed.len());
    for (k, a) in placed.iter().enumerate() {
        let ty = f.inputs.get(k).map(|&s| f.locals[s as usize].ty);
        shapes.push(match (a, ty) {
            (None, _) => None,
            (Some(Lowered::Record(_)), Some(crate::function::ScalarType::Record(_))) => {
                Some(vec![count_scalars(a.as_ref().expect("some"))])
            }
            (Some(Lowered::Record(r)), _) => {
                return Err(crate::diagnostic::Diagnostic::error(
                    "E0306",
                    format!("a record `{}` is given for an input of `{}` that is not a record", r.class, f.name),
                )
                .at(span, "this call")
                .into())
            }
            (Some(_), Some(crate::function::ScalarType::Record(rid))) => {
                return Err(crate::diagnostic::Diagnostic::error(
                    "E0306",
                    format!(
                        "input {} of `{}` is the record `{}`, but the argument is not a record",
                        k + 1,
                        f.name,
                        table.get(rid).name
                    ),
                )
                .at(span, "this call")
                .into())
            }
            (Some(a), _) => Some(shape_of_lowered(a)),
        });
    }
    let out_ty = f.outputs.get(output).map(|&s| (f.locals[s as usize].ty, f.locals[s as usize].dims.is_empty()));
    if let Some((crate::function::ScalarType::Record(_), scalar)) = out_ty {
        if !scalar {
            return Err(crate::diagnostic::Diagnostic::error(
                "E0310",
                format!(
                    "an array of records as the output of `{}`, with arguments that vary in time, is not supported yet",
                    f.name
                ),
            )
            .at(span, "call with time-varying arguments")
            .into());
        }
    }
    let Some(shape) = crate::function::interp::output_shape(table, id, output, &shapes) else {
        return Err(crate::diagnostic::Diagnostic::error(
            "E0310",
            format!("an output of `{}` whose size is not declared (`:`), with arguments that vary in time, is not supported yet", f.name),
        )
        .at(span, "call with time-varying arguments")
        .into());
    };
    let mut scalars = Vec::new();
    for a in placed.into_iter().flatten() {
        super::lower::scalars_into(a, &mut scalars);
    }
    let proto = FnCall { name: f.name.clone(), func: id, inputs: shapes, output, element: Vec::new(), args: scalars };
    if let Some((ty @ crate::function::ScalarType::Record(_), true)) = out_ty {
        // One call per scalar of the record the output is, laid out as
        // its type declares it.
        let template = crate::function::interp::default_of(table, ty);
        return Ok(record_elements(&proto, &template, &mut Vec::new()));
    }
    Ok(call_elements(&proto, &shape, &mut Vec::new()))
}

/// The calls of each scalar of a record output, shaped as `template`.
fn record_elements(proto: &FnCall, template: &Value, at: &mut Vec<usize>) -> Lowered {
    let each = |items: Vec<&Value>, at: &mut Vec<usize>| -> Vec<Lowered> {
        items
            .into_iter()
            .enumerate()
            .map(|(i, v)| {
                at.push(i);
                let l = record_elements(proto, v, at);
                at.pop();
                l
            })
            .collect()
    };
    match template {
        Value::Record(r) => {
            let lowered = each(r.fields.iter().map(|(_, v)| v).collect(), at);
            let fields = r.fields.iter().map(|(n, _)| n.clone()).zip(lowered).collect();
            Lowered::Record(Box::new(super::LRecord { class: r.class.clone(), fields }))
        }
        Value::Array(items) => Lowered::Array(each(items.iter().collect(), at)),
        _ => Lowered::Scalar(FExpr::FnCall(Box::new(FnCall { element: at.clone(), ..proto.clone() }))),
    }
}

fn count_scalars(l: &Lowered) -> usize {
    match l {
        Lowered::Scalar(_) => 1,
        Lowered::Array(items) => items.iter().map(count_scalars).sum(),
        Lowered::Record(r) => r.fields.iter().map(|(_, x)| count_scalars(x)).sum(),
    }
}

/// The calls of each element of an output of the given sizes.
fn call_elements(proto: &FnCall, shape: &[usize], at: &mut Vec<usize>) -> Lowered {
    match shape.split_first() {
        None => Lowered::Scalar(FExpr::FnCall(Box::new(FnCall { element: at.clone(), ..proto.clone() }))),
        Some((&n, rest)) => Lowered::Array(
            (0..n)
                .map(|i| {
                    at.push(i);
                    let l = call_elements(proto, rest, at);
                    at.pop();
                    l
                })
                .collect(),
        ),
    }
}

/// The value of a lowered expression of constants.
fn constant_value(l: &Lowered) -> Option<Value> {
    match l {
        Lowered::Scalar(FExpr::Const(x)) => Some(Value::Real(*x)),
        Lowered::Scalar(FExpr::Bool(b)) => Some(Value::Bool(*b)),
        Lowered::Scalar(_) | Lowered::Record(_) => None,
        Lowered::Array(items) => items.iter().map(constant_value).collect::<Option<Vec<_>>>().map(Value::Array),
    }
}

fn shape_of_lowered(l: &Lowered) -> Vec<usize> {
    let mut out = Vec::new();
    let mut cur = l;
    while let Lowered::Array(items) = cur {
        out.push(items.len());
        match items.first() {
            Some(first) => cur = first,
            None => break,
        }
    }
    out
}

/// Is `f` straight-line: a body of assignments to whole locals, no loops?
fn straight_line(f: &Function) -> bool {
    !f.outputs.is_empty()
        && f.locals.iter().all(|l| l.kind != LocalKind::Loop)
        && f.body
            .iter()
            .all(|s| matches!(s, Stmt::Assign { place, .. } if place.subscripts.is_empty() && place.fields.is_empty()))
}

/// The body of `id` with `args` in place of its inputs, as a flat
/// expression of its first output; `None` when it is not straight-line
/// (or uses what inlining cannot express).
fn inline(
    table: &crate::function::FunctionTable,
    id: FnId,
    args: &[Option<Lowered>],
    output: usize,
    span: crate::diagnostic::Span,
    depth: usize,
) -> R<Option<Lowered>> {
    let f = table.get(id);
    if depth > MAX_INLINE_DEPTH || !straight_line(f) {
        return Ok(None);
    }
    let mut env: Vec<Option<Lowered>> = vec![None; f.locals.len()];
    for (&slot, a) in f.inputs.iter().zip(args) {
        env[slot as usize] = match a {
            Some(a) => Some(a.clone()),
            None => match &f.locals[slot as usize].default {
                Some(d) => match lower_fn_expr(table, d, &env, span, depth)? {
                    Some(v) => Some(v),
                    None => return Ok(None),
                },
                None => return Ok(None),
            },
        };
    }
    for (slot, local) in f.locals.iter().enumerate() {
        if local.kind == LocalKind::Input {
            continue;
        }
        if let Some(d) = &local.default {
            match lower_fn_expr(table, d, &env, span, depth)? {
                Some(v) => env[slot] = Some(v),
                None => return Ok(None),
            }
        }
    }
    for s in &f.body {
        let Stmt::Assign { place, value, .. } = s else { return Ok(None) };
        match lower_fn_expr(table, value, &env, span, depth)? {
            Some(v) => env[place.slot as usize] = Some(v),
            None => return Ok(None),
        }
    }
    // An output never assigned has no value to inline.
    Ok(f.outputs.get(output).and_then(|&o| env[o as usize].take()))
}

/// A function expression over lowered locals; `None` for what has no flat
/// form.
fn lower_fn_expr(
    table: &crate::function::FunctionTable,
    e: &FnExpr,
    env: &[Option<Lowered>],
    span: crate::diagnostic::Span,
    depth: usize,
) -> R<Option<Lowered>> {
    let sub = |x: &FnExpr| lower_fn_expr(table, x, env, span, depth);
    Ok(Some(match e {
        FnExpr::Const(v @ (Value::Real(_) | Value::Int(_) | Value::Bool(_))) => from_value(v, span)?,
        // Enumeration arguments are passed as their literals' positions.
        FnExpr::Const(Value::Enum(lit)) => Lowered::Scalar(FExpr::Const(lit.index as f64)),
        FnExpr::Const(_) => return Ok(None),
        FnExpr::Local(s) => match &env[*s as usize] {
            Some(v) => v.clone(),
            None => return Ok(None),
        },
        FnExpr::Unary { op, operand, .. } => {
            let Some(x) = sub(operand)? else { return Ok(None) };
            map1(x, &mut |x| match op {
                UnOp::Neg => match x {
                    FExpr::Const(c) => FExpr::Const(-c),
                    x => FExpr::Neg(Box::new(x)),
                },
                UnOp::Plus => x,
                UnOp::Not => FExpr::Not(Box::new(x)),
            })
        }
        FnExpr::Binary { op, lhs, rhs, span } => {
            let (Some(a), Some(b)) = (sub(lhs)?, sub(rhs)?) else { return Ok(None) };
            match crate::arith::elementwise_base(*op) {
                Some(base) => elementwise(flat_op(base), a, b, *span)?,
                None => binary(flat_op(*op), a, b, *span)?,
            }
        }
        FnExpr::If { branches, otherwise, span } => {
            let Some(mut acc) = sub(otherwise)? else { return Ok(None) };
            for (c, v) in branches.iter().rev() {
                let (Some(Lowered::Scalar(cond)), Some(then)) = (sub(c)?, sub(v)?) else { return Ok(None) };
                // Relations inside a function generate no events
                // (specification 8.5): inlined, they stay literal.
                let cond = FExpr::Call(crate::builtins::Func::NoEvent, vec![cond]);
                acc = zip2(then, acc, *span, &mut |t, f| FExpr::If(Box::new(cond.clone()), Box::new(t), Box::new(f)))?;
            }
            acc
        }
        FnExpr::Array(items) => {
            let mut out = Vec::with_capacity(items.len());
            for x in items {
                let Some(x) = sub(x)? else { return Ok(None) };
                out.push(x);
            }
            Lowered::Array(out)
        }
        FnExpr::Matrix(rows, span) => {
            let mut out = Vec::with_capacity(rows.len());
            for r in rows {
                let mut row = Vec::with_capacity(r.len());
                for x in r {
                    let Some(x) = sub(x)? else { return Ok(None) };
                    row.push(x);
                }
                out.push(row);
            }
            crate::arith::matrix(out, *span)?
        }
        FnExpr::Index { base, subscripts, span } => {
            let Some(whole) = sub(base)? else { return Ok(None) };
            let mut slices = Vec::with_capacity(subscripts.len());
            let mut cur = Some(&whole);
            for s in subscripts {
                let size = cur.and_then(|c| c.items()).map_or(0, |items| items.len());
                let slice = match s {
                    crate::function::FnSub::All => crate::instantiate::eval::Slice::All,
                    crate::function::FnSub::Index(x) => {
                        let Some(Lowered::Scalar(FExpr::Const(k))) = sub(x)? else { return Ok(None) };
                        if k.fract() != 0.0 || k < 1.0 || k as usize > size {
                            return Ok(None);
                        }
                        crate::instantiate::eval::Slice::One(k as usize - 1)
                    }
                };
                cur = match &slice {
                    crate::instantiate::eval::Slice::One(i) => cur.and_then(|c| c.items()).map(|items| &items[*i]),
                    _ => cur.and_then(|c| c.items()).and_then(|items| items.first()),
                };
                slices.push(slice);
            }
            crate::instantiate::eval::select_slices(&whole, &slices, *span)?
        }
        FnExpr::Builtin { name, args, span } if name == "size" => {
            let Some(x) = args.first().map(sub).transpose()?.flatten() else { return Ok(None) };
            let shape = shape_of_lowered(&x);
            match args.get(1).map(sub).transpose()?.flatten() {
                None => Lowered::Array(shape.iter().map(|&n| Lowered::Scalar(FExpr::Const(n as f64))).collect()),
                Some(Lowered::Scalar(FExpr::Const(d))) if d >= 1.0 && (d as usize) <= shape.len() => {
                    Lowered::Scalar(FExpr::Const(shape[d as usize - 1] as f64))
                }
                Some(_) => {
                    return Err(crate::diagnostic::Diagnostic::error("E0306", "`size(a, d)`: no such dimension")
                        .at(*span, "here")
                        .into())
                }
            }
        }
        FnExpr::Builtin { name, args, span } if super::lower::ARRAY_BUILTINS.contains(&name.as_str()) => {
            let mut lowered = Vec::with_capacity(args.len());
            for a in args {
                let Some(x) = sub(a)? else { return Ok(None) };
                lowered.push(x);
            }
            super::lower::array_builtin(name, lowered, *span)?
        }
        FnExpr::Builtin { name, args, span }
            if args.len() == 1 && matches!(name.as_str(), "sum" | "product" | "min" | "max") =>
        {
            let Some(x) = sub(&args[0])? else { return Ok(None) };
            if x.items().is_none() {
                return Ok(None);
            }
            super::lower::reduce(name, x, *span)?
        }
        FnExpr::Builtin { name, args, span } if crate::builtins::lookup(name).and_then(|s| s.func).is_none() => {
            // Array constructors and conversions (`identity(3)`,
            // `zeros(n)`, `fill(x, n)`, `String(k)`) of constant arguments:
            // evaluated now.
            let mut vals = Vec::with_capacity(args.len());
            for a in args {
                let Some(x) = sub(a)? else { return Ok(None) };
                let Some(v) = constant_value(&x) else { return Ok(None) };
                vals.push(v);
            }
            match crate::function::interp::builtin(name, vals, *span) {
                Ok(v) => match from_value(&v, *span) {
                    Ok(l) => l,
                    Err(_) => return Ok(None),
                },
                Err(_) => return Ok(None),
            }
        }
        FnExpr::Builtin { name, args, span } => {
            let Some(sig) = crate::builtins::lookup(name) else { return Ok(None) };
            let Some(func) = sig.func else { return Ok(None) };
            if !sig.arity.contains(&args.len()) {
                return Ok(None);
            }
            let mut lowered = Vec::with_capacity(args.len());
            for a in args {
                let Some(x) = sub(a)? else { return Ok(None) };
                lowered.push(x);
            }
            call_elementwise(func, lowered, *span)?
        }
        FnExpr::Field { base, name, .. } => match sub(base)? {
            Some(Lowered::Record(r)) => match r.field(name) {
                Some(x) => x.clone(),
                None => return Ok(None),
            },
            _ => return Ok(None),
        },
        FnExpr::Record { ty, fields, .. } => {
            let names: Vec<String> = table.record_fields(*ty).map(|l| l.name.clone()).collect();
            let mut out = Vec::with_capacity(fields.len());
            for (n, x) in names.into_iter().zip(fields) {
                let Some(x) = sub(x)? else { return Ok(None) };
                out.push((n, x));
            }
            Lowered::Record(Box::new(super::LRecord { class: table.get(*ty).name.clone(), fields: out }))
        }
        FnExpr::Call { func, args, output, span } => {
            let mut lowered = Vec::with_capacity(args.len());
            for a in args {
                lowered.push(match a {
                    None => None,
                    Some(a) => match sub(a)? {
                        Some(x) => Some(x),
                        None => return Ok(None),
                    },
                });
            }
            match inline(table, *func, &lowered, *output, *span, depth + 1)? {
                Some(v) => v,
                None => return Ok(None),
            }
        }
        _ => return Ok(None),
    }))
}
