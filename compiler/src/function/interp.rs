//! The function interpreter: runs a [`Function`] of the table on argument
//! values.
//!
//! In: the table, the function, one value (or `None`: the default) per
//! input. Out: the values of its outputs, or a [`Failure`] that names what
//! failed (an `assert`, a division by zero, an index out of range, a
//! recursion or a loop that does not end) with the chain of calls and
//! their arguments. Must not: panic on any function or argument, loop
//! without bound (every call has a step budget), or recurse deeper than
//! [`MAX_DEPTH`] calls.

use super::*;
use crate::arith::{binary, unary};
use crate::fmt::fmt_num;

/// The deepest chain of calls (recursion) a call may make.
pub const MAX_DEPTH: usize = 100;
/// Statements and loop iterations one top-level call may execute.
pub const MAX_STEPS: u64 = 10_000_000;

/// Why a call failed.
#[derive(Clone, Debug, PartialEq)]
pub struct Failure {
    pub message: String,
    /// The statement or expression that failed.
    pub span: Span,
    /// The calls that led there, innermost first: `f(x = 1, n = 2)`.
    pub calls: Vec<String>,
    /// The external function whose call failed, when that is the cause.
    pub external: Option<String>,
}

/// A warning an `assert(..., level = AssertionLevel.warning)` gave.
#[derive(Clone, Debug, PartialEq)]
pub struct Warning {
    pub message: String,
    pub span: Span,
    pub function: String,
}

type R<T> = Result<T, Failure>;

/// Calls `id` with `args` (one per input; `None` takes the default).
pub fn call(table: &FunctionTable, id: FnId, args: Vec<Option<Value>>) -> Result<(Vec<Value>, Vec<Warning>), Failure> {
    let mut m = Machine { table, depth: 0, steps: 0, warnings: Vec::new(), names: Vec::new() };
    let out = m.call(id, args, table.get(id).span)?;
    Ok((out, m.warnings))
}

struct Machine<'t> {
    table: &'t FunctionTable,
    depth: usize,
    steps: u64,
    warnings: Vec<Warning>,
    /// The functions being run, innermost last.
    names: Vec<&'t str>,
}

struct Frame {
    vals: Vec<Value>,
    /// The sizes `end` stands for, innermost subscript last.
    ends: Vec<i64>,
    /// Locals assigned so far (or given a binding).
    assigned: Vec<bool>,
}

enum Flow {
    Next,
    Break,
    Return,
}

fn fail(message: impl Into<String>, span: Span) -> Failure {
    Failure { message: message.into(), span, calls: Vec::new(), external: None }
}

fn diag(d: crate::diagnostic::Diagnostic, span: Span) -> Failure {
    fail(d.message, d.labels.first().map_or(span, |l| l.span))
}

/// The text of a value in a call trace.
pub fn show(v: &Value) -> String {
    match v {
        Value::Real(x) => fmt_num(*x),
        Value::Int(n) => n.to_string(),
        Value::Bool(b) => b.to_string(),
        Value::Str(s) => format!("{s:?}"),
        Value::Enum(e) => format!("{}.{}", e.ty, e.literal),
        Value::Array(items) => {
            let shown: Vec<String> = items.iter().take(8).map(show).collect();
            let more = if items.len() > 8 { ", …" } else { "" };
            format!("{{{}{more}}}", shown.join(", "))
        }
        Value::Record(r) => {
            let shown: Vec<String> = r.fields.iter().map(|(n, v)| format!("{n} = {}", show(v))).collect();
            format!("{}({})", r.class, shown.join(", "))
        }
    }
}

/// The pure functions of MSL's `ModelicaStrings.c` that parameter
/// bindings call, computed as the C code does (bytes, indices from 1), so
/// that compiling does not need the C code; `None` for any other.
fn string_function(c_name: &str, args: &[Value]) -> Option<Value> {
    let text = |k: usize| match args.get(k) {
        Some(Value::Str(s)) => Some(s.as_bytes()),
        _ => None,
    };
    let int = |k: usize| match args.get(k) {
        Some(Value::Int(n)) => Some(*n),
        _ => None,
    };
    match c_name {
        "ModelicaStrings_length" => Some(Value::Int(text(0)?.len() as i64)),
        "ModelicaStrings_skipWhiteSpace" => {
            let s = text(0)?;
            let start = int(1)?.max(1) as usize;
            let skipped = s
                .iter()
                .skip(start - 1)
                .take_while(|c| matches!(c, b' ' | b'\t' | b'\n' | 0x0b | 0x0c | b'\r'))
                .count();
            Some(Value::Int((start + skipped).min(s.len() + 1) as i64))
        }
        _ => None,
    }
}

/// The largest magnitude among a value's numbers.
fn max_abs(v: &Value) -> f64 {
    match v {
        Value::Array(items) => items.iter().map(max_abs).fold(0.0, f64::max),
        Value::Real(x) => x.abs(),
        Value::Int(n) => (*n as f64).abs(),
        _ => 0.0,
    }
}

/// The sizes of a (possibly nested) array value; empty for a scalar.
pub fn shape(v: &Value) -> Vec<usize> {
    let mut out = Vec::new();
    let mut cur = v;
    while let Value::Array(items) = cur {
        out.push(items.len());
        match items.first() {
            Some(first) => cur = first,
            None => break,
        }
    }
    out
}

/// The value a local of type `ty` starts with (a record's fields from
/// their constant bindings or zeros of their declared sizes): how record
/// arguments and outputs of run-time calls are laid out.
pub fn default_of(table: &FunctionTable, ty: ScalarType) -> Value {
    zero_of(table, ty)
}

/// The value a local of type `ty` starts with when it has no binding: a
/// zero, or for a record its fields' bindings where they are constant
/// (zeros of the declared sizes otherwise).
fn zero_of(table: &FunctionTable, ty: ScalarType) -> Value {
    match ty {
        ScalarType::Real => Value::Real(0.0),
        ScalarType::Integer | ScalarType::Enumeration | ScalarType::Object => Value::Int(0),
        ScalarType::Boolean => Value::Bool(false),
        ScalarType::String => Value::Str(String::new()),
        ScalarType::Record(id) => {
            let ctor = table.get(id);
            let mut m = Machine { table, depth: 0, steps: 0, warnings: Vec::new(), names: Vec::new() };
            let mut frame =
                Frame { vals: vec![Value::Int(0); ctor.locals.len()], ends: Vec::new(), assigned: Vec::new() };
            let mut fields = Vec::with_capacity(ctor.inputs.len());
            for &slot in &ctor.inputs {
                let l = &ctor.locals[slot as usize];
                let given = l.default.as_ref().and_then(|d| m.eval(&mut frame, d).ok());
                let v = match given.and_then(|v| coerce(table, v, l.ty).ok()) {
                    Some(v) => v,
                    None => {
                        let mut dims = Vec::with_capacity(l.dims.len());
                        for d in &l.dims {
                            let n = match d {
                                Dim::Size(e) => m.eval(&mut frame, e).ok().and_then(|n| as_int(&n, "", l.span).ok()),
                                Dim::Colon => Some(0),
                            };
                            dims.push(n.unwrap_or(0).max(0) as usize);
                        }
                        filled(&dims, &zero_of(table, l.ty))
                    }
                };
                frame.vals[slot as usize] = v.clone();
                fields.push((l.name.clone(), v));
            }
            Value::Record(Box::new(crate::value::Record { class: ctor.name.clone(), fields }))
        }
    }
}

fn filled(dims: &[usize], v: &Value) -> Value {
    match dims.split_first() {
        None => v.clone(),
        Some((&n, rest)) => Value::Array((0..n).map(|_| filled(rest, v)).collect()),
    }
}

/// `v` as a value of type `ty` (an Integer where a Real is declared
/// becomes a Real; a record's fields in its declared order), or why it
/// cannot be.
fn coerce(table: &FunctionTable, v: Value, ty: ScalarType) -> Result<Value, String> {
    match (ty, v) {
        (_, Value::Array(items)) => {
            Ok(Value::Array(items.into_iter().map(|x| coerce(table, x, ty)).collect::<Result<Vec<_>, _>>()?))
        }
        (ScalarType::Real, Value::Int(n)) => Ok(Value::Real(n as f64)),
        (ScalarType::Real, v @ Value::Real(_))
        | (ScalarType::Integer | ScalarType::Object, v @ Value::Int(_))
        | (ScalarType::Boolean, v @ Value::Bool(_))
        | (ScalarType::String, v @ Value::Str(_))
        | (ScalarType::Enumeration, v @ Value::Enum(_)) => Ok(v),
        (ScalarType::Record(id), Value::Record(mut r)) => {
            // Records are compatible when they have the declared fields
            // (specification 6.4): taken by name, in the declared order.
            let declared: Vec<(String, ScalarType)> = table.record_fields(id).map(|l| (l.name.clone(), l.ty)).collect();
            let mut fields = Vec::with_capacity(declared.len());
            for (name, fty) in declared {
                let Some(k) = r.fields.iter().position(|(n, _)| *n == name) else {
                    return Err(format!("the record `{}` has no field `{name}` of `{}`", r.class, table.get(id).name));
                };
                let v = r.fields.swap_remove(k).1;
                fields.push((name.clone(), coerce(table, v, fty).map_err(|why| format!("field `{name}`: {why}"))?));
            }
            Ok(Value::Record(Box::new(crate::value::Record { class: table.get(id).name.clone(), fields })))
        }
        (ScalarType::Record(id), v) => Err(format!(
            "{} where the record `{}` is declared",
            crate::arith::article(v.type_name()),
            table.get(id).name
        )),
        (ty, v) => Err(format!(
            "{} where {} is declared",
            crate::arith::article(v.type_name()),
            crate::arith::article(ty.name())
        )),
    }
}

fn as_int(v: &Value, what: &str, span: Span) -> R<i64> {
    match v {
        Value::Int(n) => Ok(*n),
        Value::Enum(e) => Ok(e.index),
        Value::Real(x) if x.fract() == 0.0 && x.abs() < 9.0e15 => Ok(*x as i64),
        other => {
            Err(fail(format!("{what} must be an Integer, not {}", crate::arith::article(other.type_name())), span))
        }
    }
}

fn as_bool(v: &Value, span: Span) -> R<bool> {
    match v {
        Value::Bool(b) => Ok(*b),
        other => {
            Err(fail(format!("a condition must be a Boolean, not {}", crate::arith::article(other.type_name())), span))
        }
    }
}

fn as_real(v: &Value, span: Span) -> R<f64> {
    v.as_f64().ok_or_else(|| fail(format!("expected a number, found {}", crate::arith::article(v.type_name())), span))
}

/// How a subscript selects along one dimension.
enum Sel {
    One(usize),
    Many(Vec<usize>),
    All,
}

impl<'t> Machine<'t> {
    fn call(&mut self, id: FnId, args: Vec<Option<Value>>, at: Span) -> R<Vec<Value>> {
        let f = self.table.get(id);
        if self.depth >= MAX_DEPTH {
            return Err(fail(
                format!("`{}` recursed deeper than {MAX_DEPTH} calls (a recursion that does not end?)", f.name),
                at,
            ));
        }
        if let Some(n) = vectorized(f, &args, at)? {
            return self.call_elementwise(id, args, n, at);
        }
        self.depth += 1;
        self.names.push(&f.name);
        let r = self.run(id, f, args);
        self.names.pop();
        self.depth -= 1;
        r
    }

    /// A call vectorized over `n` elements (specification 12.4.6): one
    /// call per element, each output the array of the calls' outputs.
    fn call_elementwise(&mut self, id: FnId, args: Vec<Option<Value>>, n: usize, at: Span) -> R<Vec<Value>> {
        let f = self.table.get(id);
        let mut per_output: Vec<Vec<Value>> = vec![Vec::with_capacity(n); f.outputs.len()];
        for i in 0..n {
            let mut a = args.clone();
            for (k, slot) in f.inputs.iter().enumerate() {
                if let (true, Some(Value::Array(items))) = (f.locals[*slot as usize].dims.is_empty(), &args[k]) {
                    a[k] = Some(items[i].clone());
                }
            }
            for (o, v) in self.call(id, a, at)?.into_iter().enumerate() {
                per_output[o].push(v);
            }
        }
        Ok(per_output.into_iter().map(Value::Array).collect())
    }

    fn run(&mut self, id: FnId, f: &'t Function, args: Vec<Option<Value>>) -> R<Vec<Value>> {
        let mut frame = Frame {
            vals: vec![Value::Int(0); f.locals.len()],
            ends: Vec::new(),
            assigned: vec![false; f.locals.len()],
        };
        let trace = |frame: &Frame| -> String {
            let shown: Vec<String> = f
                .inputs
                .iter()
                .map(|&s| format!("{} = {}", f.locals[s as usize].name, show(&frame.vals[s as usize])))
                .collect();
            format!("{}({})", f.name, shown.join(", "))
        };
        let mut args = args;
        args.resize(f.inputs.len(), None);
        let r = (|| -> R<Vec<Value>> {
            for (k, (&slot, arg)) in f.inputs.iter().zip(args).enumerate() {
                let local = &f.locals[slot as usize];
                let v = match arg {
                    Some(v) => v,
                    None => match &local.default {
                        Some(d) => self.eval(&mut frame, d)?,
                        None => {
                            return Err(fail(
                                format!("`{}` needs its argument `{}` (input {})", f.name, local.name, k + 1),
                                local.span,
                            ))
                        }
                    },
                };
                let v = coerce(self.table, v, local.ty)
                    .map_err(|why| fail(format!("argument `{}` of `{}`: {why}", local.name, f.name), local.span))?;
                frame.vals[slot as usize] = v;
            }
            for &slot in &f.inputs {
                self.check_dims(&mut frame, f, slot)?;
            }
            for (slot, local) in f.locals.iter().enumerate() {
                if matches!(local.kind, LocalKind::Input | LocalKind::Loop) {
                    continue;
                }
                let v = match &local.default {
                    Some(d) => {
                        let v = self.eval(&mut frame, d)?;
                        coerce(self.table, v, local.ty)
                            .map_err(|why| fail(format!("`{}`: {why}", local.name), local.span))?
                    }
                    None => {
                        let mut dims = Vec::with_capacity(local.dims.len());
                        for d in &local.dims {
                            match d {
                                Dim::Colon => {
                                    dims.clear();
                                    break;
                                }
                                Dim::Size(e) => {
                                    let n = self.eval(&mut frame, e)?;
                                    let n = as_int(&n, "an array size", local.span)?;
                                    dims.push(n.max(0) as usize);
                                }
                            }
                        }
                        if local.dims.is_empty() || !dims.is_empty() {
                            filled(&dims, &zero_of(self.table, local.ty))
                        } else {
                            Value::Array(Vec::new())
                        }
                    }
                };
                frame.vals[slot] = v;
            }
            match (&f.external, f.numeric_of) {
                (Some(x), _) => self.external(&mut frame, id, f, x)?,
                (None, Some(of)) => self.central_difference(&mut frame, f, of)?,
                (None, None) => {
                    self.block(&mut frame, &f.body)?;
                }
            }
            for &s in &f.outputs {
                let l = &f.locals[s as usize];
                // A scalar output the body never gives a value has none: a
                // silent zero would be a wrong answer.
                if l.dims.is_empty() && l.default.is_none() && !frame.assigned[s as usize] {
                    return Err(fail(format!("the output `{}` of `{}` is never assigned", l.name, f.name), l.span));
                }
            }
            Ok(f.outputs.iter().map(|&s| frame.vals[s as usize].clone()).collect())
        })();
        r.map_err(|mut e| {
            e.calls.push(trace(&frame));
            e
        })
    }

    /// Runs an external function's C code: its call's arguments from the
    /// frame (outputs as buffers of their declared sizes), the outputs
    /// and the return value written back.
    fn external(&mut self, frame: &mut Frame, id: FnId, f: &Function, x: &External) -> R<()> {
        if let (Some(why), Some(_)) = (&x.unsupported, &self.table.externals) {
            return Err(fail(format!("`{}` cannot be called: {why}", f.name), f.span));
        }
        let mut args = Vec::with_capacity(x.args.len());
        for a in &x.args {
            args.push(match a {
                ExternalArg::Local(s) => frame.vals[*s as usize].clone(),
                ExternalArg::Value { expr, ty } => {
                    let v = self.eval(frame, expr)?;
                    coerce(self.table, v, *ty)
                        .map_err(|why| fail(format!("an argument of `{}`: {why}", x.c_name), f.span))?
                }
                ExternalArg::Size { slot, dim } => {
                    Value::Int(shape(&frame.vals[*slot as usize]).get(*dim).copied().unwrap_or(0) as i64)
                }
            });
        }
        let mut ret = x.returns.map(|s| frame.vals[s as usize].clone());
        let Some(ext) = self.table.externals.clone() else {
            // Without the C code (compiling): MSL's string functions that
            // parameter bindings use (`isEmpty(fileName)`), else unknown.
            if let (Some(v), Some(s)) = (string_function(&x.c_name, &args), x.returns) {
                frame.vals[s as usize] = v;
                frame.assigned[s as usize] = true;
                return Ok(());
            }
            let mut e = fail(
                format!(
                    "`{}` is an external function (C `{}`): its value is known when the model runs",
                    f.name, x.c_name
                ),
                f.span,
            );
            e.external = Some(f.name.clone());
            return Err(e);
        };
        ext.call(id, f, &mut args, ret.as_mut()).map_err(|message| {
            let mut e = fail(format!("its C function `{}` reported: {message}", x.c_name), f.span);
            e.external = Some(f.name.clone());
            e
        })?;
        for (a, v) in x.args.iter().zip(args) {
            if let ExternalArg::Local(s) = a {
                if f.locals[*s as usize].kind != LocalKind::Input {
                    frame.vals[*s as usize] = v;
                    frame.assigned[*s as usize] = true;
                }
            }
        }
        if let (Some(s), Some(v)) = (x.returns, ret) {
            frame.vals[s as usize] = v;
            frame.assigned[s as usize] = true;
        }
        Ok(())
    }

    /// The derivative `d` of external function `of` (whose body vibc
    /// cannot see) along its inputs' derivatives, by a central difference:
    /// `(of(x + h·dx) − of(x − h·dx)) / 2h`, with `h` the cube root of the
    /// machine epsilon relative to the inputs' size and the direction's
    /// (an error of order h² where `of` is smooth, exact where it is
    /// linear, as a table's segments are).
    fn central_difference(&mut self, frame: &mut Frame, d: &Function, of: FnId) -> R<()> {
        let f = self.table.get(of);
        let n = f.inputs.len();
        let x: Vec<Value> = d.inputs[..n].iter().map(|&s| frame.vals[s as usize].clone()).collect();
        let mut dx: Vec<Option<Value>> = vec![None; n];
        let mut next = n;
        for (k, &s) in f.inputs.iter().enumerate() {
            if f.locals[s as usize].ty == ScalarType::Real {
                dx[k] = d.inputs.get(next).map(|&ds| frame.vals[ds as usize].clone());
                next += 1;
            }
        }
        let (mut scale, mut size) = (1.0_f64, 0.0_f64);
        for (xk, dk) in x.iter().zip(&dx) {
            if let Some(dk) = dk {
                scale = scale.max(1.0 + max_abs(xk));
                size = size.max(max_abs(dk));
            }
        }
        let real_outputs: Vec<usize> =
            (0..f.outputs.len()).filter(|&o| f.locals[f.outputs[o] as usize].ty == ScalarType::Real).collect();
        if size == 0.0 || !size.is_finite() {
            for (j, _) in real_outputs.iter().enumerate() {
                let slot = d.outputs[j] as usize;
                frame.vals[slot] = binary(BinOp::Mul, frame.vals[slot].clone(), Value::Real(0.0), f.span)
                    .map_err(|d| diag(d, f.span))?;
                frame.assigned[slot] = true;
            }
            return Ok(());
        }
        let h = f64::EPSILON.cbrt() * scale / size;
        let span = f.span;
        // x + a·dx, element by element, in the interpreter's own arithmetic.
        let along = |x: &Value, a: f64, dx: &Value| -> R<Value> {
            let step = binary(BinOp::Mul, dx.clone(), Value::Real(a), span).map_err(|d| diag(d, span))?;
            binary(BinOp::Add, x.clone(), step, span).map_err(|d| diag(d, span))
        };
        let moved = |sign: f64| -> R<Vec<Option<Value>>> {
            let mut args = Vec::with_capacity(x.len());
            for (xk, dk) in x.iter().zip(&dx) {
                args.push(Some(match dk {
                    Some(dk) => along(xk, sign * h, dk)?,
                    None => xk.clone(),
                }));
            }
            Ok(args)
        };
        let (plus, minus) = (moved(1.0)?, moved(-1.0)?);
        let above = self.call(of, plus, f.span)?;
        let below = self.call(of, minus, f.span)?;
        for (j, &o) in real_outputs.iter().enumerate() {
            let slot = d.outputs[j] as usize;
            let difference = binary(BinOp::Sub, above[o].clone(), below[o].clone(), span).map_err(|d| diag(d, span))?;
            frame.vals[slot] = binary(BinOp::Mul, difference, Value::Real(0.5 / h), span).map_err(|d| diag(d, span))?;
            frame.assigned[slot] = true;
        }
        Ok(())
    }

    /// An input's declared sizes against its argument's.
    fn check_dims(&mut self, frame: &mut Frame, f: &Function, slot: u32) -> R<()> {
        let local = &f.locals[slot as usize];
        if local.dims.is_empty() {
            if let Value::Array(_) = frame.vals[slot as usize] {
                return Err(fail(
                    format!("argument `{}` of `{}` is an array, but a scalar is declared", local.name, f.name),
                    local.span,
                ));
            }
            return Ok(());
        }
        let have = shape(&frame.vals[slot as usize]);
        // An empty array (`fill(0.0, 0, 2)`, MSL's table when it is read
        // from a file) has no inner sizes to compare.
        if have.first() == Some(&0) {
            return Ok(());
        }
        if have.len() < local.dims.len() {
            return Err(fail(
                format!(
                    "argument `{}` of `{}` has {} dimension(s), {} declared",
                    local.name,
                    f.name,
                    have.len(),
                    local.dims.len()
                ),
                local.span,
            ));
        }
        for (k, d) in local.dims.iter().enumerate() {
            if let Dim::Size(e) = d {
                let n = self.eval(frame, e)?;
                let n = as_int(&n, "an array size", local.span)?;
                if n as usize != have[k] {
                    return Err(fail(
                        format!(
                            "argument `{}` of `{}` has size {} in dimension {}, {n} declared",
                            local.name,
                            f.name,
                            have[k],
                            k + 1
                        ),
                        local.span,
                    ));
                }
            }
        }
        Ok(())
    }

    fn step(&mut self, span: Span) -> R<()> {
        self.steps += 1;
        if self.steps > MAX_STEPS {
            return Err(fail(
                format!("the call did not finish within {MAX_STEPS} steps (a loop that does not end?)"),
                span,
            ));
        }
        Ok(())
    }

    fn block(&mut self, frame: &mut Frame, body: &[Stmt]) -> R<Flow> {
        for s in body {
            match self.stmt(frame, s)? {
                Flow::Next => {}
                other => return Ok(other),
            }
        }
        Ok(Flow::Next)
    }

    fn stmt(&mut self, frame: &mut Frame, s: &Stmt) -> R<Flow> {
        match s {
            Stmt::Assign { place, value, span } => {
                self.step(*span)?;
                let v = self.eval(frame, value)?;
                self.assign(frame, place, v)?;
            }
            Stmt::AssignOutputs { places, func, args, span } => {
                self.step(*span)?;
                let vals = self.args(frame, args)?;
                let outs = self.call(*func, vals, *span)?;
                for (p, v) in places.iter().zip(outs) {
                    if let Some(p) = p {
                        self.assign(frame, p, v)?;
                    }
                }
            }
            Stmt::If { branches, otherwise } => {
                for (c, body) in branches {
                    let cv = self.eval(frame, c)?;
                    if as_bool(&cv, c.span().unwrap_or(Span::new(crate::diagnostic::FileId(0), 0, 0)))? {
                        return self.block(frame, body);
                    }
                }
                return self.block(frame, otherwise);
            }
            Stmt::For { slot, range, body, span } => {
                let r = self.eval(frame, range)?;
                let items = match r {
                    Value::Array(items) => items,
                    scalar => vec![scalar],
                };
                for it in items {
                    self.step(*span)?;
                    frame.vals[*slot as usize] = it;
                    match self.block(frame, body)? {
                        Flow::Next => {}
                        Flow::Break => break,
                        Flow::Return => return Ok(Flow::Return),
                    }
                }
            }
            Stmt::While { condition, body, span } => loop {
                self.step(*span)?;
                let c = self.eval(frame, condition)?;
                if !as_bool(&c, *span)? {
                    break;
                }
                match self.block(frame, body)? {
                    Flow::Next => {}
                    Flow::Break => break,
                    Flow::Return => return Ok(Flow::Return),
                }
            },
            Stmt::Break => return Ok(Flow::Break),
            Stmt::Return => return Ok(Flow::Return),
            Stmt::Assert { condition, message, warning, span } => {
                let c = self.eval(frame, condition)?;
                if !as_bool(&c, *span)? {
                    let m = match self.eval(frame, message)? {
                        Value::Str(s) => s,
                        other => show(&other),
                    };
                    if *warning {
                        let function = self.names.last().map_or(String::new(), |n| n.to_string());
                        self.warnings.push(Warning { message: m, span: *span, function });
                    } else {
                        return Err(fail(format!("assertion failed: {m}"), *span));
                    }
                }
            }
            Stmt::Call(e) => {
                if let FnExpr::Call { func, args, span, .. } = e {
                    self.step(*span)?;
                    let vals = self.args(frame, args)?;
                    self.call(*func, vals, *span)?;
                } else {
                    self.eval(frame, e)?;
                }
            }
        }
        Ok(Flow::Next)
    }

    fn args(&mut self, frame: &mut Frame, args: &[Option<FnExpr>]) -> R<Vec<Option<Value>>> {
        args.iter().map(|a| a.as_ref().map(|e| self.eval(frame, e)).transpose()).collect()
    }

    fn assign(&mut self, frame: &mut Frame, place: &Place, v: Value) -> R<()> {
        if let Some(a) = frame.assigned.get_mut(place.slot as usize) {
            *a = true;
        }
        if !place.fields.is_empty() {
            let whole = std::mem::replace(&mut frame.vals[place.slot as usize], Value::Int(0));
            let r = self.update(frame, whole.clone(), &place.subscripts, &place.fields, v, place.span);
            frame.vals[place.slot as usize] = match r {
                Ok(new) => new,
                Err(e) => {
                    frame.vals[place.slot as usize] = whole;
                    return Err(e);
                }
            };
            return Ok(());
        }
        // The local's type is known to the function, not to the place.
        let mut sels = Vec::with_capacity(place.subscripts.len());
        for (k, s) in place.subscripts.iter().enumerate() {
            let size = dim_size(&frame.vals[place.slot as usize], k);
            sels.push(self.selection(frame, s, size, place.span)?);
        }
        let target = &mut frame.vals[place.slot as usize];
        if sels.is_empty() {
            *target = v;
            return Ok(());
        }
        store(target, &sels, v, place.span)
    }

    /// `cur` with `v` stored at `cur[subs].f1[subs1]...` (`r.a[2].b := v`).
    #[allow(clippy::too_many_arguments)]
    fn update(
        &mut self,
        frame: &mut Frame,
        mut cur: Value,
        subs: &[FnSub],
        fields: &[(String, Vec<FnSub>)],
        v: Value,
        span: Span,
    ) -> R<Value> {
        if !subs.is_empty() {
            let mut sels = Vec::with_capacity(subs.len());
            for (k, s) in subs.iter().enumerate() {
                let size = dim_size(&cur, k);
                sels.push(self.selection(frame, s, size, span)?);
            }
            let element = select(&cur, &sels, span)?;
            let new = self.update(frame, element, &[], fields, v, span)?;
            store(&mut cur, &sels, new, span)?;
            return Ok(cur);
        }
        let Some(((name, inner), rest)) = fields.split_first() else { return Ok(v) };
        let Value::Record(mut r) = cur else {
            return Err(fail(
                format!("`.{name}` of {}, not of a record", crate::arith::article(cur.type_name())),
                span,
            ));
        };
        let Some(field) = r.field_mut(name) else {
            return Err(fail(format!("the record `{}` has no field `{name}`", r.class), span));
        };
        let old = std::mem::replace(field, Value::Int(0));
        let new = self.update(frame, old, inner, rest, v, span)?;
        *r.field_mut(name).expect("found above") = new;
        Ok(Value::Record(r))
    }

    fn selection(&mut self, frame: &mut Frame, s: &FnSub, size: usize, span: Span) -> R<Sel> {
        match s {
            FnSub::All => Ok(Sel::All),
            FnSub::Index(e) => {
                frame.ends.push(size as i64);
                let r = self.eval(frame, e);
                frame.ends.pop();
                let at = e.span().unwrap_or(span);
                let check = |i: i64| -> R<usize> {
                    if i < 1 || i as usize > size {
                        return Err(fail(format!("index {i} is out of range 1 to {size}"), at));
                    }
                    Ok(i as usize - 1)
                };
                match r? {
                    Value::Array(items) => {
                        let mut out = Vec::with_capacity(items.len());
                        for it in &items {
                            out.push(check(as_int(it, "an index", at)?)?);
                        }
                        Ok(Sel::Many(out))
                    }
                    v => Ok(Sel::One(check(as_int(&v, "an index", at)?)?)),
                }
            }
        }
    }

    fn eval(&mut self, frame: &mut Frame, e: &FnExpr) -> R<Value> {
        match e {
            FnExpr::Const(v) => Ok(v.clone()),
            FnExpr::Local(s) => Ok(frame.vals[*s as usize].clone()),
            FnExpr::Index { base, subscripts, span } => {
                let b = self.eval(frame, base)?;
                let mut sels = Vec::with_capacity(subscripts.len());
                for (k, s) in subscripts.iter().enumerate() {
                    let size = dim_size(&b, k);
                    sels.push(self.selection(frame, s, size, *span)?);
                }
                select(&b, &sels, *span)
            }
            FnExpr::Unary { op, operand, span } => {
                let v = self.eval(frame, operand)?;
                unary(*op, v, *span).map_err(|d| diag(d, *span))
            }
            FnExpr::Binary { op, lhs, rhs, span } => {
                let a = self.eval(frame, lhs)?;
                // `and`/`or` decide on their left operand when they can, so
                // `i <= n and x[i] > 0` does not index out of range.
                match (op, &a) {
                    (BinOp::And, Value::Bool(false)) => return Ok(Value::Bool(false)),
                    (BinOp::Or, Value::Bool(true)) => return Ok(Value::Bool(true)),
                    _ => {}
                }
                let b = self.eval(frame, rhs)?;
                binary(*op, a, b, *span).map_err(|d| diag(d, *span))
            }
            FnExpr::If { branches, otherwise, span } => {
                for (c, v) in branches {
                    let cv = self.eval(frame, c)?;
                    if as_bool(&cv, *span)? {
                        return self.eval(frame, v);
                    }
                }
                self.eval(frame, otherwise)
            }
            FnExpr::Array(items) => {
                let mut out = Vec::with_capacity(items.len());
                for it in items {
                    out.push(self.eval(frame, it)?);
                }
                Ok(Value::Array(out))
            }
            FnExpr::Matrix(rows, span) => {
                let mut vals = Vec::with_capacity(rows.len());
                for row in rows {
                    let mut r = Vec::with_capacity(row.len());
                    for it in row {
                        r.push(self.eval(frame, it)?);
                    }
                    vals.push(r);
                }
                crate::arith::matrix(vals, *span).map_err(|d| diag(d, *span))
            }
            FnExpr::Range { start, step, stop, span } => {
                let a = self.eval(frame, start)?;
                let s = match step {
                    Some(s) => self.eval(frame, s)?,
                    None => Value::Int(1),
                };
                let b = self.eval(frame, stop)?;
                range(a, s, b, *span)
            }
            FnExpr::Comprehension { body, slot, range, span } => {
                let items = match self.eval(frame, range)? {
                    Value::Array(items) => items,
                    v => vec![v],
                };
                let mut out = Vec::with_capacity(items.len());
                for it in items {
                    self.step(*span)?;
                    frame.vals[*slot as usize] = it;
                    out.push(self.eval(frame, body)?);
                }
                Ok(Value::Array(out))
            }
            FnExpr::End(span) => {
                frame.ends.last().map(|&n| Value::Int(n)).ok_or_else(|| fail("`end` outside a subscript", *span))
            }
            FnExpr::Builtin { name, args, span } => {
                let mut vals = Vec::with_capacity(args.len());
                for a in args {
                    vals.push(self.eval(frame, a)?);
                }
                builtin(name, vals, *span)
            }
            FnExpr::Field { base, name, span } => match self.eval(frame, base)? {
                Value::Record(r) => match r.field(name) {
                    Some(v) => Ok(v.clone()),
                    None => Err(fail(format!("the record `{}` has no field `{name}`", r.class), *span)),
                },
                other => Err(fail(
                    format!("`.{name}` of {}, not of a record", crate::arith::article(other.type_name())),
                    *span,
                )),
            },
            FnExpr::Record { ty, fields, span } => {
                let declared: Vec<(String, ScalarType)> =
                    self.table.record_fields(*ty).map(|l| (l.name.clone(), l.ty)).collect();
                let mut out = Vec::with_capacity(fields.len());
                for ((name, fty), x) in declared.into_iter().zip(fields) {
                    let v = self.eval(frame, x)?;
                    let v = coerce(self.table, v, fty).map_err(|why| fail(format!("field `{name}`: {why}"), *span))?;
                    out.push((name, v));
                }
                Ok(Value::Record(Box::new(crate::value::Record {
                    class: self.table.get(*ty).name.clone(),
                    fields: out,
                })))
            }
            FnExpr::Call { func, args, output, span } => {
                self.step(*span)?;
                let vals = self.args(frame, args)?;
                let mut outs = self.call(*func, vals, *span)?;
                if *output >= outs.len() {
                    return Err(fail(format!("`{}` has no output {}", self.table.get(*func).name, output + 1), *span));
                }
                Ok(outs.swap_remove(*output))
            }
        }
    }
}

/// The element count a call is vectorized over: the size of the arrays
/// given for scalar inputs, which must agree; `None` when no array is given
/// for a scalar input.
pub fn vectorized<T: crate::value::Tree>(f: &Function, args: &[Option<T>], at: Span) -> R<Option<usize>> {
    let mut n = None;
    for (k, slot) in f.inputs.iter().enumerate() {
        let local = &f.locals[*slot as usize];
        let Some(items) = args.get(k).and_then(|a| a.as_ref()).and_then(|a| a.items()) else { continue };
        if !local.dims.is_empty() {
            continue;
        }
        match n {
            None => n = Some(items.len()),
            Some(m) if m != items.len() => {
                return Err(fail(
                    format!("`{}` applied element-wise to arrays of sizes {m} and {}", f.name, items.len()),
                    at,
                ))
            }
            _ => {}
        }
    }
    Ok(n)
}

fn dim_size(v: &Value, k: usize) -> usize {
    shape(v).get(k).copied().unwrap_or(0)
}

fn select(v: &Value, sels: &[Sel], span: Span) -> R<Value> {
    let Some((first, rest)) = sels.split_first() else { return Ok(v.clone()) };
    let Value::Array(items) = v else {
        return Err(fail("a scalar cannot be subscripted", span));
    };
    Ok(match first {
        Sel::One(i) => select(&items[*i], rest, span)?,
        Sel::Many(is) => Value::Array(is.iter().map(|&i| select(&items[i], rest, span)).collect::<R<Vec<_>>>()?),
        Sel::All => Value::Array(items.iter().map(|x| select(x, rest, span)).collect::<R<Vec<_>>>()?),
    })
}

fn store(target: &mut Value, sels: &[Sel], v: Value, span: Span) -> R<()> {
    let Some((first, rest)) = sels.split_first() else {
        *target = v;
        return Ok(());
    };
    let Value::Array(items) = target else {
        return Err(fail("a scalar cannot be subscripted", span));
    };
    match first {
        Sel::One(i) => store(&mut items[*i], rest, v, span),
        Sel::Many(_) | Sel::All => {
            let picked: Vec<usize> = match first {
                Sel::Many(is) => is.clone(),
                _ => (0..items.len()).collect(),
            };
            let Value::Array(vals) = v else {
                for &i in &picked {
                    store(&mut items[i], rest, v.clone(), span)?;
                }
                return Ok(());
            };
            if vals.len() != picked.len() {
                return Err(fail(format!("assigning {} elements to {}", vals.len(), picked.len()), span));
            }
            for (&i, x) in picked.iter().zip(vals) {
                store(&mut items[i], rest, x, span)?;
            }
            Ok(())
        }
    }
}

fn range(a: Value, s: Value, b: Value, span: Span) -> R<Value> {
    match (a, s, b) {
        (Value::Int(a), Value::Int(s), Value::Int(b)) => {
            if s == 0 {
                return Err(fail("range step is zero", span));
            }
            let count = if (s > 0 && b < a) || (s < 0 && b > a) { 0 } else { (b - a) / s + 1 };
            if count > 100_000_000 {
                return Err(fail(format!("range has {count} elements"), span));
            }
            Ok(Value::Array((0..count).map(|k| Value::Int(a + k * s)).collect()))
        }
        (a, s, b) => {
            let (a, s, b) = (as_real(&a, span)?, as_real(&s, span)?, as_real(&b, span)?);
            if s == 0.0 || !s.is_finite() {
                return Err(fail("range step is zero", span));
            }
            let n = ((b - a) / s + 1e-10).floor();
            if !(0.0..=1e8).contains(&(n + 1.0)) && n >= 0.0 {
                return Err(fail("range has too many elements", span));
            }
            let count = if n < 0.0 { 0 } else { n as i64 + 1 };
            Ok(Value::Array((0..count).map(|k| Value::Real(a + k as f64 * s)).collect()))
        }
    }
}

fn flat_reals(v: &Value, out: &mut Vec<Value>) {
    match v {
        Value::Array(items) => items.iter().for_each(|x| flat_reals(x, out)),
        x => out.push(x.clone()),
    }
}

/// The built-in functions and operators, on values.
pub fn builtin(name: &str, args: Vec<Value>, span: Span) -> R<Value> {
    let n = args.len();
    let arg =
        |i: usize| -> R<&Value> { args.get(i).ok_or_else(|| fail(format!("`{name}` needs argument {}", i + 1), span)) };
    let reduce = |op: BinOp, start: Value| -> R<Value> {
        let mut items = Vec::new();
        flat_reals(arg(0)?, &mut items);
        let mut acc: Option<Value> = None;
        for x in items {
            acc = Some(match acc {
                None => x,
                Some(a) => match op {
                    BinOp::Lt | BinOp::Gt => {
                        let better =
                            as_bool(&binary(op, x.clone(), a.clone(), span).map_err(|d| diag(d, span))?, span)?;
                        if better {
                            x
                        } else {
                            a
                        }
                    }
                    _ => binary(op, a, x, span).map_err(|d| diag(d, span))?,
                },
            });
        }
        match acc {
            Some(a) => Ok(a),
            None if matches!(op, BinOp::Lt | BinOp::Gt) => Err(fail(format!("`{name}` of an empty array"), span)),
            None => Ok(start),
        }
    };
    let dims_of = |from: usize| -> R<Vec<usize>> {
        args[from..].iter().map(|d| as_int(d, "a size", span).map(|n| n.max(0) as usize)).collect()
    };
    match (name, n) {
        ("size", 1) => Ok(Value::Array(shape(arg(0)?).into_iter().map(|d| Value::Int(d as i64)).collect())),
        ("size", 2) => {
            let d = as_int(arg(1)?, "a dimension", span)?;
            let s = shape(arg(0)?);
            // An empty array's value keeps no inner sizes: they hold no
            // element either way.
            if d >= 1 && s.first() == Some(&0) && d as usize > s.len() {
                return Ok(Value::Int(0));
            }
            if d < 1 || d as usize > s.len() {
                return Err(fail(format!("`size(a, {d})` of an array with {} dimension(s)", s.len()), span));
            }
            Ok(Value::Int(s[d as usize - 1] as i64))
        }
        ("ndims", 1) => Ok(Value::Int(shape(arg(0)?).len() as i64)),
        ("sum", 1) => reduce(BinOp::Add, Value::Int(0)),
        ("product", 1) => reduce(BinOp::Mul, Value::Int(1)),
        ("min", 1) => reduce(BinOp::Lt, Value::Int(0)),
        ("max", 1) => reduce(BinOp::Gt, Value::Int(0)),
        ("min" | "max", 2) => {
            let (a, b) = (arg(0)?.clone(), arg(1)?.clone());
            if let (Value::Int(x), Value::Int(y)) = (&a, &b) {
                return Ok(Value::Int(if name == "min" { *x.min(y) } else { *x.max(y) }));
            }
            let (x, y) = (as_real(&a, span)?, as_real(&b, span)?);
            Ok(Value::Real(if name == "min" { x.min(y) } else { x.max(y) }))
        }
        ("abs", 1) if matches!(args[0], Value::Int(_)) => Ok(Value::Int(as_int(&args[0], "", span)?.abs())),
        ("fill", _) if n >= 2 => Ok(filled(&dims_of(1)?, &args[0])),
        ("zeros", _) if n >= 1 => Ok(filled(&dims_of(0)?, &Value::Int(0))),
        ("ones", _) if n >= 1 => Ok(filled(&dims_of(0)?, &Value::Int(1))),
        ("identity", 1) => {
            let k = dims_of(0)?[0];
            Ok(Value::Array(
                (0..k).map(|i| Value::Array((0..k).map(|j| Value::Int((i == j) as i64)).collect())).collect(),
            ))
        }
        ("diagonal", 1) => {
            let Value::Array(v) = arg(0)? else { return Err(fail("`diagonal` takes a vector", span)) };
            let k = v.len();
            Ok(Value::Array(
                (0..k)
                    .map(|i| Value::Array((0..k).map(|j| if i == j { v[i].clone() } else { Value::Int(0) }).collect()))
                    .collect(),
            ))
        }
        // `Blocks.readTable(fileName, tableName)`: a table from a file.
        ("readTable", 1 | 2) => {
            let text = |k: usize| match args.get(k) {
                Some(Value::Str(s)) => Ok(s.clone()),
                None => Ok(String::new()),
                Some(other) => Err(fail(format!("`readTable` takes Strings, not {}", other.type_name()), span)),
            };
            let rows = table_file::read(&text(0)?, &text(1)?).map_err(|e| fail(e, span))?;
            Ok(Value::Array(rows.into_iter().map(|r| Value::Array(r.into_iter().map(Value::Real).collect())).collect()))
        }
        ("linspace", 3) => {
            let (a, b) = (as_real(arg(0)?, span)?, as_real(arg(1)?, span)?);
            let k = as_int(arg(2)?, "the number of points", span)?;
            if k < 2 {
                return Err(fail("`linspace` needs at least 2 points", span));
            }
            Ok(Value::Array((0..k).map(|i| Value::Real(a + (b - a) * i as f64 / (k - 1) as f64)).collect()))
        }
        ("transpose", 1) => {
            let s = shape(arg(0)?);
            if s.len() < 2 {
                return Err(fail("`transpose` takes a matrix", span));
            }
            let Value::Array(rows) = arg(0)? else { unreachable!() };
            let cols = (0..s[1])
                .map(|j| {
                    Value::Array(
                        rows.iter()
                            .map(|r| match r {
                                Value::Array(c) => c[j].clone(),
                                x => x.clone(),
                            })
                            .collect(),
                    )
                })
                .collect();
            Ok(Value::Array(cols))
        }
        ("cross", 2) => {
            let (a, b) = (vec3(arg(0)?, span)?, vec3(arg(1)?, span)?);
            Ok(reals(&[a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]))
        }
        ("skew", 1) => {
            let a = vec3(arg(0)?, span)?;
            Ok(Value::Array(vec![reals(&[0.0, -a[2], a[1]]), reals(&[a[2], 0.0, -a[0]]), reals(&[-a[1], a[0], 0.0])]))
        }
        ("outerProduct", 2) => {
            let (Value::Array(a), Value::Array(b)) = (arg(0)?, arg(1)?) else {
                return Err(fail("`outerProduct` takes two vectors", span));
            };
            let mut rows = Vec::with_capacity(a.len());
            for x in a {
                let mut r = Vec::with_capacity(b.len());
                for y in b {
                    r.push(binary(BinOp::Mul, x.clone(), y.clone(), span).map_err(|d| diag(d, span))?);
                }
                rows.push(Value::Array(r));
            }
            Ok(Value::Array(rows))
        }
        ("symmetric", 1) => {
            let Value::Array(rows) = arg(0)? else { return Err(fail("`symmetric` takes a square matrix", span)) };
            let at = |i: usize, j: usize| match &rows[i] {
                Value::Array(r) => r.get(j).cloned().unwrap_or(Value::Int(0)),
                x => x.clone(),
            };
            let k = rows.len();
            Ok(Value::Array(
                (0..k)
                    .map(|i| Value::Array((0..k).map(|j| if i > j { at(j, i) } else { at(i, j) }).collect()))
                    .collect(),
            ))
        }
        ("scalar", 1) => {
            let mut items = Vec::new();
            flat_reals(arg(0)?, &mut items);
            match items.as_slice() {
                [x] => Ok(x.clone()),
                _ => Err(fail(format!("`scalar` of an array of {} elements", items.len()), span)),
            }
        }
        ("vector", 1) => {
            let mut items = Vec::new();
            flat_reals(arg(0)?, &mut items);
            Ok(Value::Array(items))
        }
        ("matrix", 1) => Ok(match arg(0)? {
            Value::Array(items) => Value::Array(
                items
                    .iter()
                    .map(|x| match x {
                        Value::Array(r) => {
                            let mut row = Vec::new();
                            for y in r {
                                flat_reals(y, &mut row);
                            }
                            Value::Array(row)
                        }
                        s => Value::Array(vec![s.clone()]),
                    })
                    .collect(),
            ),
            s => Value::Array(vec![Value::Array(vec![s.clone()])]),
        }),
        ("cat", _) if n >= 2 => {
            let d = as_int(&args[0], "the dimension", span)?;
            if d != 1 {
                return Err(fail("`cat` along a dimension other than 1 is not supported yet", span));
            }
            let mut out = Vec::new();
            for a in &args[1..] {
                match a {
                    Value::Array(items) => out.extend(items.iter().cloned()),
                    s => out.push(s.clone()),
                }
            }
            Ok(Value::Array(out))
        }
        ("String", _) if n >= 1 => {
            crate::builtins::to_string(&args[0]).map(Value::Str).ok_or_else(|| fail("`String` of an array", span))
        }
        ("Integer", 1) => Ok(Value::Int(as_int(&args[0], "`Integer`'s argument", span)?)),
        ("div" | "rem", 2) => {
            if args[1].as_f64() == Some(0.0) {
                return Err(fail(format!("`{name}` by zero"), span));
            }
            Ok(match (&args[0], &args[1]) {
                (Value::Int(a), Value::Int(b)) => Value::Int(if name == "div" { a / b } else { a % b }),
                (a, b) => {
                    let (a, b) = (as_real(a, span)?, as_real(b, span)?);
                    let q = (a / b).trunc();
                    Value::Real(if name == "div" { q } else { a - q * b })
                }
            })
        }
        ("noEvent", 1) | ("homotopy", 2) => Ok(args.into_iter().next().expect("one argument")),
        ("smooth", 2) => Ok(args.into_iter().nth(1).expect("two arguments")),
        ("semiLinear", 3) => {
            let (x, k1, k2) = (as_real(&args[0], span)?, as_real(&args[1], span)?, as_real(&args[2], span)?);
            Ok(Value::Real(if x >= 0.0 { k1 * x } else { k2 * x }))
        }
        ("integer", 1) => Ok(Value::Int(as_real(&args[0], span)?.floor() as i64)),
        _ => match crate::builtins::lookup(name) {
            Some(sig) if sig.arity.contains(&n) => {
                let v = crate::builtins::eval_call(name, args, span).map_err(|d| diag(d, span))?;
                if let Value::Real(x) = v {
                    if !x.is_finite() {
                        return Err(fail(format!("`{name}` gave {}", fmt_num(x)), span));
                    }
                }
                Ok(v)
            }
            _ => Err(fail(format!("`{name}` with {n} argument(s) is not supported in functions"), span)),
        },
    }
}

fn vec3(v: &Value, span: Span) -> R<[f64; 3]> {
    match v {
        Value::Array(items) if items.len() == 3 => {
            Ok([as_real(&items[0], span)?, as_real(&items[1], span)?, as_real(&items[2], span)?])
        }
        _ => Err(fail("expected a vector of 3 elements", span)),
    }
}

fn reals(xs: &[f64]) -> Value {
    Value::Array(xs.iter().map(|&x| Value::Real(x)).collect())
}

/// The sizes output `output` of `id` has for arguments of the given sizes
/// (`None`: left to the default): its declared sizes evaluated with zero
/// arguments of those sizes, since sizes depend on sizes, not values.
/// `None` when they cannot be told (a `:` output, a failure).
pub fn output_shape(
    table: &FunctionTable,
    id: FnId,
    output: usize,
    arg_shapes: &[Option<Vec<usize>>],
) -> Option<Vec<usize>> {
    let f = table.get(id);
    let slot = *f.outputs.get(output)?;
    let local = &f.locals[slot as usize];
    if local.dims.is_empty() {
        return Some(Vec::new());
    }
    let mut m = Machine { table, depth: 0, steps: 0, warnings: Vec::new(), names: Vec::new() };
    let mut frame =
        Frame { vals: vec![Value::Int(0); f.locals.len()], ends: Vec::new(), assigned: vec![false; f.locals.len()] };
    for (k, &s) in f.inputs.iter().enumerate() {
        let l = &f.locals[s as usize];
        frame.vals[s as usize] = match arg_shapes.get(k).cloned().flatten() {
            Some(shape) => filled(&shape, &zero_of(table, l.ty)),
            None => match &l.default {
                Some(d) => m.eval(&mut frame, d).ok()?,
                None => return None,
            },
        };
    }
    let mut dims = Vec::with_capacity(local.dims.len());
    for d in &local.dims {
        match d {
            Dim::Colon => return None,
            Dim::Size(e) => dims.push(as_int(&m.eval(&mut frame, e).ok()?, "", local.span).ok()?.max(0) as usize),
        }
    }
    Some(dims)
}

/// A run-time call: the arguments' scalars shaped as the call site says,
/// the function run, the scalar the site selects returned.
pub fn call_site(table: &FunctionTable, site: &CallSite, args: &[f64]) -> Result<f64, Failure> {
    let f = table.get(site.func);
    let mut at = 0;
    let mut vals = Vec::with_capacity(site.inputs.len());
    for (k, shape) in site.inputs.iter().enumerate() {
        let ty = f.inputs.get(k).map_or(ScalarType::Real, |&s| f.locals[s as usize].ty);
        vals.push(match shape {
            None => None,
            Some(sh) => {
                let n: usize = sh.iter().product();
                let xs = &args[at..at + n];
                at += n;
                Some(match ty {
                    // A record's scalars, field by field, into its type's layout.
                    ScalarType::Record(_) => {
                        let mut v = zero_of(table, ty);
                        let mut it = xs.iter();
                        if !fill_scalars(&mut v, &mut it) || it.next().is_some() {
                            return Err(fail(
                                format!(
                                    "argument {} of `{}` has {n} numbers, not those of its record type",
                                    k + 1,
                                    f.name
                                ),
                                f.span,
                            ));
                        }
                        v
                    }
                    _ => shaped(xs, sh, ty),
                })
            }
        });
    }
    let (outs, _) = call(table, site.func, vals)?;
    let mut v =
        outs.get(site.output).ok_or_else(|| fail(format!("`{}` has no output {}", f.name, site.output + 1), f.span))?;
    for &i in &site.element {
        v = match v {
            Value::Array(items) if i < items.len() => &items[i],
            Value::Record(r) if i < r.fields.len() => &r.fields[i].1,
            _ => return Err(fail(format!("`{}` returned an output of another size than declared", f.name), f.span)),
        };
    }
    v.as_f64().ok_or_else(|| fail(format!("`{}` returned {}, not a number", f.name, v.type_name()), f.span))
}

/// Stores the numbers of `it` into the scalars of `v`, in order; false
/// when they run out.
fn fill_scalars(v: &mut Value, it: &mut std::slice::Iter<'_, f64>) -> bool {
    match v {
        Value::Array(items) => items.iter_mut().all(|x| fill_scalars(x, it)),
        Value::Record(r) => r.fields.iter_mut().all(|(_, x)| fill_scalars(x, it)),
        Value::Int(n) => it.next().map(|&x| *n = x as i64).is_some(),
        Value::Bool(b) => it.next().map(|&x| *b = x != 0.0).is_some(),
        other => it.next().map(|&x| *other = Value::Real(x)).is_some(),
    }
}

/// Scalars laid out in the given sizes (row-major).
fn shaped(xs: &[f64], shape: &[usize], ty: ScalarType) -> Value {
    match shape.split_first() {
        None => {
            let x = xs.first().copied().unwrap_or(f64::NAN);
            match ty {
                ScalarType::Integer | ScalarType::Object if x.fract() == 0.0 && x.abs() < 9.0e15 => {
                    Value::Int(x as i64)
                }
                ScalarType::Boolean => Value::Bool(x != 0.0),
                _ => Value::Real(x),
            }
        }
        Some((&n, rest)) => {
            let stride: usize = rest.iter().product();
            Value::Array((0..n).map(|i| shaped(&xs[i * stride..(i + 1) * stride], rest, ty)).collect())
        }
    }
}
