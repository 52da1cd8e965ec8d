//! Forward-mode differentiation of a function's body: the derivative
//! function, as Modelica's `annotation(derivative = f_der)` defines one.
//!
//! In: a function of the table. Out: its derivative function, added to the
//! table once (later calls find it in `Function::derivative`): inputs are
//! the original inputs, then one derivative per Real input (`dx`, the
//! same sizes); outputs are the derivatives of the original outputs. Each
//! Real assignment `v := e` becomes `dv := ∂e; v := e` (the derivative
//! first, since `e` may read the old `v`); loops and branches keep their
//! shape; a call of another function calls its derivative.
//! Must not: change the original function, or differentiate what has no
//! derivative silently: an operator it does not know is an error naming it.

use super::*;

type R<T> = Result<T, String>;

/// The derivative function of `id`: with `annotated`, the one its
/// `annotation(derivative = ...)` gives if it has one; otherwise the one
/// built from its body (on first use).
pub fn derivative(table: &mut FunctionTable, id: FnId, annotated: bool) -> R<FnId> {
    if let Some(d) = table.get(id).derivative.filter(|_| annotated) {
        return Ok(d);
    }
    if let Some(d) = table.get(id).generated {
        return Ok(d);
    }
    if table.functions.len() > 10_000 {
        return Err("too many derivative functions (a derivative of a derivative of ...)".into());
    }
    let f = table.get(id).clone();
    if f.external.is_some() {
        return Ok(numeric(table, id));
    }
    // The derivative's locals: the originals (outputs become protected),
    // then a derivative of each Real local but `for` variables.
    let (locals, d_of) = derivative_locals(&f, |l| l.ty.has_derivative() && l.kind != LocalKind::Loop);
    let new_id = FnId(table.functions.len() as u32);
    // Entered first, so that a recursive function's derivative calls itself.
    table.functions.push(derivative_of(&f, locals.clone(), Vec::new(), Vec::new(), Vec::new()));
    table.functions[id.0 as usize].generated = Some(new_id);
    let built = (|| -> R<Function> {
        let mut dx = Diff { table, d_of: &d_of };
        let mut locals = locals;
        for (s, l) in f.locals.iter().enumerate() {
            if let (Some(ds), Some(default)) = (d_of[s], &l.default) {
                locals[ds as usize].default = Some(dx.expr(default)?);
            }
        }
        // Derivatives of the dimensions are the dimensions.
        let mut inputs = f.inputs.clone();
        inputs.extend(f.inputs.iter().filter_map(|&s| d_of[s as usize]));
        // Only Real outputs have derivatives (`derivative_output`).
        let outputs = f.outputs.iter().filter_map(|&s| d_of[s as usize]).collect();
        let body = dx.block(&f.body)?;
        Ok(derivative_of(&f, locals, inputs, outputs, body))
    })();
    match built {
        Ok(g) => {
            table.functions[new_id.0 as usize] = g;
            Ok(new_id)
        }
        Err(why) => {
            table.functions[id.0 as usize].generated = None;
            table.functions.truncate(new_id.0 as usize);
            Err(format!("`{}` cannot be differentiated: {why}", f.name))
        }
    }
}

/// The derivative function `der(f)` with these locals, inputs, outputs and
/// body.
fn derivative_of(f: &Function, locals: Vec<Local>, inputs: Vec<u32>, outputs: Vec<u32>, body: Vec<Stmt>) -> Function {
    Function {
        name: format!("der({})", f.name),
        locals,
        inputs,
        outputs,
        body,
        span: f.span,
        derivative: None,
        generated: None,
        no_derivative: Vec::new(),
        record: false,
        external: None,
        numeric_of: None,
    }
}

/// A derivative function's locals: `f`'s (its outputs protected), then
/// `der_x` for each local `x` that `takes` (of its kind, type and sizes);
/// and where each local's derivative is.
fn derivative_locals(f: &Function, takes: impl Fn(&Local) -> bool) -> (Vec<Local>, Vec<Option<u32>>) {
    let mut locals = f.locals.clone();
    for l in &mut locals {
        if l.kind == LocalKind::Output {
            l.kind = LocalKind::Protected;
        }
    }
    let mut d_of: Vec<Option<u32>> = vec![None; f.locals.len()];
    for (s, l) in f.locals.iter().enumerate() {
        if takes(l) {
            d_of[s] = Some(locals.len() as u32);
            locals.push(Local { name: format!("der_{}", l.name), default: None, ..l.clone() });
        }
    }
    (locals, d_of)
}

/// The derivative of external function `id`, by central differences (see
/// [`Function::numeric_of`]): the signature of a built derivative
/// (the inputs, then a derivative of each Real input; a derivative of
/// each Real output), no body.
fn numeric(table: &mut FunctionTable, id: FnId) -> FnId {
    let f = table.get(id).clone();
    let (locals, d_of) =
        derivative_locals(&f, |l| l.ty == ScalarType::Real && matches!(l.kind, LocalKind::Input | LocalKind::Output));
    let mut inputs = f.inputs.clone();
    inputs.extend(f.inputs.iter().filter_map(|&s| d_of[s as usize]));
    let outputs = f.outputs.iter().filter_map(|&s| d_of[s as usize]).collect();
    let new_id = FnId(table.functions.len() as u32);
    table.functions.push(Function { numeric_of: Some(id), ..derivative_of(&f, locals, inputs, outputs, Vec::new()) });
    table.functions[id.0 as usize].generated = Some(new_id);
    new_id
}

/// The output of the derivative function that is the derivative of output
/// `output`: its place among the Real outputs; `None` for an output that
/// is not Real (piecewise constant).
pub fn derivative_output(f: &Function, output: usize) -> Option<usize> {
    let o = *f.outputs.get(output)?;
    if !f.locals[o as usize].ty.has_derivative() {
        return None;
    }
    Some(f.outputs[..output].iter().filter(|&&p| f.locals[p as usize].ty.has_derivative()).count())
}

struct Diff<'t> {
    table: &'t mut FunctionTable,
    d_of: &'t [Option<u32>],
}

fn zero_like(e: &FnExpr) -> FnExpr {
    // 0·e: a zero of e's sizes.
    FnExpr::Binary {
        op: BinOp::Mul,
        lhs: Box::new(FnExpr::Const(Value::Real(0.0))),
        rhs: Box::new(e.clone()),
        span: e.span().unwrap_or(crate::diagnostic::Span::new(crate::diagnostic::FileId(0), 0, 0)),
    }
}

/// Is `e` a zero that `zero_like` made (an exponent with no derivative:
/// a constant, an Integer or a `for` variable)?
fn is_zero(e: &FnExpr) -> bool {
    match e {
        FnExpr::Binary { op: BinOp::Mul, lhs, .. } => matches!(**lhs, FnExpr::Const(Value::Real(z)) if z == 0.0),
        _ => false,
    }
}

fn bin(op: BinOp, a: FnExpr, b: FnExpr, span: Span) -> FnExpr {
    FnExpr::Binary { op, lhs: Box::new(a), rhs: Box::new(b), span }
}

fn call(name: &str, args: Vec<FnExpr>, span: Span) -> FnExpr {
    FnExpr::Builtin { name: name.to_string(), args, span }
}

fn real(x: f64) -> FnExpr {
    FnExpr::Const(Value::Real(x))
}

impl Diff<'_> {
    fn block(&mut self, body: &[Stmt]) -> R<Vec<Stmt>> {
        let mut out = Vec::with_capacity(body.len() * 2);
        for s in body {
            self.stmt(s, &mut out)?;
        }
        Ok(out)
    }

    fn stmt(&mut self, s: &Stmt, out: &mut Vec<Stmt>) -> R<()> {
        match s {
            Stmt::Assign { place, value, span } => {
                if let Some(ds) = self.d_of[place.slot as usize] {
                    let dvalue = self.expr(value)?;
                    out.push(Stmt::Assign { place: Place { slot: ds, ..place.clone() }, value: dvalue, span: *span });
                }
                out.push(s.clone());
            }
            Stmt::AssignOutputs { places, func, args, span } => {
                let (dfunc, dargs) = self.derivative_call(*func, args)?;
                let callee = self.table.get(*func).clone();
                let dplaces: Vec<Option<Place>> = places
                    .iter()
                    .zip(&callee.outputs)
                    .filter(|(_, &o)| callee.locals[o as usize].ty.has_derivative())
                    .map(|(p, _)| {
                        p.as_ref().and_then(|p| self.d_of[p.slot as usize].map(|ds| Place { slot: ds, ..p.clone() }))
                    })
                    .collect();
                out.push(Stmt::AssignOutputs { places: dplaces, func: dfunc, args: dargs, span: *span });
                out.push(s.clone());
            }
            Stmt::If { branches, otherwise } => {
                let mut bs = Vec::with_capacity(branches.len());
                for (c, body) in branches {
                    bs.push((c.clone(), self.block(body)?));
                }
                out.push(Stmt::If { branches: bs, otherwise: self.block(otherwise)? });
            }
            Stmt::For { slot, range, body, span } => {
                out.push(Stmt::For { slot: *slot, range: range.clone(), body: self.block(body)?, span: *span })
            }
            Stmt::While { condition, body, span } => {
                out.push(Stmt::While { condition: condition.clone(), body: self.block(body)?, span: *span })
            }
            Stmt::Break | Stmt::Return | Stmt::Assert { .. } | Stmt::Call(_) => out.push(s.clone()),
        }
        Ok(())
    }

    /// The derivative function of `func` and the arguments of its call:
    /// the originals, then the derivatives of the Real inputs' arguments.
    fn derivative_call(&mut self, func: FnId, args: &[Option<FnExpr>]) -> R<(FnId, Vec<Option<FnExpr>>)> {
        // Inside a body, the exact derivative of the callee's body.
        let dfunc = derivative(self.table, func, false)?;
        let with = self.table.get(func).derivative_inputs(false);
        let mut dargs = args.to_vec();
        for (a, has) in args.iter().zip(with) {
            if !has {
                continue;
            }
            dargs.push(match a {
                Some(a) => Some(self.expr(a)?),
                None => None,
            });
        }
        Ok((dfunc, dargs))
    }

    /// ∂e, the derivative of a Real expression.
    fn expr(&mut self, e: &FnExpr) -> R<FnExpr> {
        Ok(match e {
            FnExpr::Const(_) | FnExpr::Range { .. } | FnExpr::End(_) => zero_like(e),
            FnExpr::Local(s) => match self.d_of[*s as usize] {
                Some(ds) => FnExpr::Local(ds),
                None => zero_like(e),
            },
            FnExpr::Index { base, subscripts, span } => {
                FnExpr::Index { base: Box::new(self.expr(base)?), subscripts: subscripts.clone(), span: *span }
            }
            FnExpr::Unary { op: UnOp::Neg, operand, span } => {
                FnExpr::Unary { op: UnOp::Neg, operand: Box::new(self.expr(operand)?), span: *span }
            }
            FnExpr::Unary { op: UnOp::Plus, operand, .. } => self.expr(operand)?,
            FnExpr::Unary { op: UnOp::Not, .. } => zero_like(e),
            FnExpr::Binary { op, lhs, rhs, span } => self.binary(*op, lhs, rhs, *span)?,
            FnExpr::If { branches, otherwise, span } => {
                let mut bs = Vec::with_capacity(branches.len());
                for (c, v) in branches {
                    bs.push((c.clone(), self.expr(v)?));
                }
                FnExpr::If { branches: bs, otherwise: Box::new(self.expr(otherwise)?), span: *span }
            }
            FnExpr::Array(items) => FnExpr::Array(items.iter().map(|x| self.expr(x)).collect::<R<_>>()?),
            FnExpr::Matrix(rows, span) => FnExpr::Matrix(
                rows.iter().map(|r| r.iter().map(|x| self.expr(x)).collect::<R<Vec<_>>>()).collect::<R<_>>()?,
                *span,
            ),
            FnExpr::Comprehension { body, slot, range, span } => FnExpr::Comprehension {
                body: Box::new(self.expr(body)?),
                slot: *slot,
                range: range.clone(),
                span: *span,
            },
            FnExpr::Builtin { name, args, span } => self.builtin(e, name, args, *span)?,
            FnExpr::Field { base, name, span } => {
                FnExpr::Field { base: Box::new(self.expr(base)?), name: name.clone(), span: *span }
            }
            FnExpr::Record { ty, fields, span } => {
                // The derivative of a record is the record of its fields'
                // derivatives; a field that has none keeps its value.
                let types: Vec<ScalarType> = self.table.record_fields(*ty).map(|l| l.ty).collect();
                let mut out = Vec::with_capacity(fields.len());
                for (x, t) in fields.iter().zip(types) {
                    out.push(if t.has_derivative() { self.expr(x)? } else { x.clone() });
                }
                FnExpr::Record { ty: *ty, fields: out, span: *span }
            }
            FnExpr::Call { func, args, output, span } => match derivative_output(self.table.get(*func), *output) {
                Some(k) => {
                    let (dfunc, dargs) = self.derivative_call(*func, args)?;
                    FnExpr::Call { func: dfunc, args: dargs, output: k, span: *span }
                }
                None => zero_like(e),
            },
        })
    }

    fn binary(&mut self, op: BinOp, a: &FnExpr, b: &FnExpr, span: Span) -> R<FnExpr> {
        Ok(match op {
            BinOp::Add | BinOp::Sub => bin(op, self.expr(a)?, self.expr(b)?, span),
            BinOp::Mul | BinOp::ElemMul => {
                let (da, db) = (self.expr(a)?, self.expr(b)?);
                bin(BinOp::Add, bin(op, da, b.clone(), span), bin(op, a.clone(), db, span), span)
            }
            BinOp::Div | BinOp::ElemDiv => {
                // (a/b)' = a'/b − (a/b)·b'/b
                let (da, db) = (self.expr(a)?, self.expr(b)?);
                let q = bin(op, a.clone(), b.clone(), span);
                let elem = if op == BinOp::Div { BinOp::Mul } else { BinOp::ElemMul };
                bin(BinOp::Sub, bin(op, da, b.clone(), span), bin(op, bin(elem, q, db, span), b.clone(), span), span)
            }
            BinOp::Pow | BinOp::ElemPow => {
                // (a^b)' = b·a^(b−1)·a' + a^b·log(a)·b'; the second term only
                // when the exponent is not a constant.
                let da = self.expr(a)?;
                let elem = if op == BinOp::Pow { BinOp::Mul } else { BinOp::ElemMul };
                let first = bin(
                    elem,
                    bin(elem, b.clone(), bin(op, a.clone(), bin(BinOp::Sub, b.clone(), real(1.0), span), span), span),
                    da,
                    span,
                );
                let db = self.expr(b)?;
                if is_zero(&db) {
                    first
                } else {
                    let second = bin(
                        elem,
                        bin(elem, bin(op, a.clone(), b.clone(), span), call("log", vec![a.clone()], span), span),
                        db,
                        span,
                    );
                    bin(BinOp::Add, first, second, span)
                }
            }
            // Relations and logic are piecewise constant.
            _ => zero_like(&bin(op, a.clone(), b.clone(), span)),
        })
    }

    fn builtin(&mut self, e: &FnExpr, name: &str, args: &[FnExpr], span: Span) -> R<FnExpr> {
        let x = || args[0].clone();
        let dx = |me: &mut Self| me.expr(&args[0]);
        let chain = |me: &mut Self, outer: FnExpr| -> R<FnExpr> { Ok(bin(BinOp::ElemMul, outer, dx(me)?, span)) };
        Ok(match (name, args.len()) {
            ("sin", 1) => chain(self, call("cos", vec![x()], span))?,
            ("cos", 1) => {
                chain(self, FnExpr::Unary { op: UnOp::Neg, operand: Box::new(call("sin", vec![x()], span)), span })?
            }
            ("tan", 1) => chain(
                self,
                bin(
                    BinOp::ElemDiv,
                    real(1.0),
                    bin(BinOp::ElemPow, call("cos", vec![x()], span), real(2.0), span),
                    span,
                ),
            )?,
            ("exp", 1) => chain(self, call("exp", vec![x()], span))?,
            ("log", 1) => chain(self, bin(BinOp::ElemDiv, real(1.0), x(), span))?,
            ("log10", 1) => chain(self, bin(BinOp::ElemDiv, real(1.0 / std::f64::consts::LN_10), x(), span))?,
            ("sqrt", 1) => chain(self, bin(BinOp::ElemDiv, real(0.5), call("sqrt", vec![x()], span), span))?,
            ("asin", 1) | ("acos", 1) => {
                let s = call(
                    "sqrt",
                    vec![bin(BinOp::Sub, real(1.0), bin(BinOp::ElemPow, x(), real(2.0), span), span)],
                    span,
                );
                let sign = if name == "asin" { 1.0 } else { -1.0 };
                chain(self, bin(BinOp::ElemDiv, real(sign), s, span))?
            }
            ("atan", 1) => chain(
                self,
                bin(
                    BinOp::ElemDiv,
                    real(1.0),
                    bin(BinOp::Add, real(1.0), bin(BinOp::ElemPow, x(), real(2.0), span), span),
                    span,
                ),
            )?,
            ("sinh", 1) => chain(self, call("cosh", vec![x()], span))?,
            ("cosh", 1) => chain(self, call("sinh", vec![x()], span))?,
            ("tanh", 1) => chain(
                self,
                bin(BinOp::Sub, real(1.0), bin(BinOp::ElemPow, call("tanh", vec![x()], span), real(2.0), span), span),
            )?,
            ("abs", 1) => chain(self, call("sign", vec![x()], span))?,
            ("atan2", 2) => {
                // (x·y' − y·x')/(x² + y²) for atan2(y, x)
                let (y, xx) = (args[0].clone(), args[1].clone());
                let (dy, dxx) = (self.expr(&args[0])?, self.expr(&args[1])?);
                let num =
                    bin(BinOp::Sub, bin(BinOp::Mul, xx.clone(), dy, span), bin(BinOp::Mul, y.clone(), dxx, span), span);
                let den =
                    bin(BinOp::Add, bin(BinOp::Mul, xx.clone(), xx, span), bin(BinOp::Mul, y.clone(), y, span), span);
                bin(BinOp::Div, num, den, span)
            }
            ("min" | "max", 2) => {
                let op = if name == "min" { BinOp::Lt } else { BinOp::Gt };
                let (da, db) = (self.expr(&args[0])?, self.expr(&args[1])?);
                FnExpr::If {
                    branches: vec![(bin(op, args[0].clone(), args[1].clone(), span), da)],
                    otherwise: Box::new(db),
                    span,
                }
            }
            ("sum", 1)
            | ("noEvent", 1)
            | ("transpose", 1)
            | ("vector", 1)
            | ("scalar", 1)
            | ("matrix", 1)
            | ("skew", 1)
            | ("symmetric", 1)
            | ("diagonal", 1) => call(name, vec![dx(self)?], span),
            ("homotopy", 2) => dx(self)?,
            ("smooth", 2) => self.expr(&args[1])?,
            ("fill", _) => call(
                "fill",
                std::iter::once(dx(self)).chain(args[1..].iter().map(|a| Ok(a.clone()))).collect::<R<_>>()?,
                span,
            ),
            ("cross", 2) | ("outerProduct", 2) => {
                let (da, db) = (self.expr(&args[0])?, self.expr(&args[1])?);
                bin(
                    BinOp::Add,
                    call(name, vec![da, args[1].clone()], span),
                    call(name, vec![args[0].clone(), db], span),
                    span,
                )
            }
            ("semiLinear", 3) => {
                let (dx, dk1, dk2) = (self.expr(&args[0])?, self.expr(&args[1])?, self.expr(&args[2])?);
                let pos = bin(
                    BinOp::Add,
                    bin(BinOp::Mul, args[1].clone(), dx.clone(), span),
                    bin(BinOp::Mul, x(), dk1, span),
                    span,
                );
                let neg =
                    bin(BinOp::Add, bin(BinOp::Mul, args[2].clone(), dx, span), bin(BinOp::Mul, x(), dk2, span), span);
                FnExpr::If {
                    branches: vec![(bin(BinOp::Ge, x(), real(0.0), span), pos)],
                    otherwise: Box::new(neg),
                    span,
                }
            }
            // Piecewise constant, or Integer-valued.
            (
                "sign" | "floor" | "ceil" | "integer" | "div" | "rem" | "mod" | "size" | "ndims" | "Integer" | "String",
                _,
            )
            | ("zeros" | "ones" | "identity" | "linspace", _) => zero_like(e),
            _ => return Err(format!("no derivative of `{name}` with {} argument(s)", args.len())),
        })
    }
}
