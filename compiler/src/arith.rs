//! The operators of expressions on compile-time values: arithmetic,
//! comparison and logic on [`Value`]s, element-wise over arrays.
//!
//! In: operator and operand values. Out: the result value, or an E0306
//! diagnostic (type mismatch, size mismatch, division by zero, overflow)
//! at the given span. Shared by the compile-time evaluator
//! (`instantiate::eval`) and the function interpreter (`function`).
//! Must not: look anything up; it sees values only.

use crate::diagnostic::{Diagnostic, Span};
use crate::syntax::ast::{BinOp, UnOp};
use crate::value::{Tree, Value};

type R<T> = Result<T, Diagnostic>;

/// "a Real", "an Integer".
pub fn article(word: &str) -> String {
    match word.chars().next() {
        Some('A' | 'E' | 'I' | 'O' | 'U' | 'a' | 'e' | 'i' | 'o' | 'u') => format!("an {word}"),
        _ => format!("a {word}"),
    }
}

pub fn unary(op: UnOp, v: Value, span: Span) -> R<Value> {
    Ok(match (op, v) {
        (UnOp::Neg, Value::Real(x)) => Value::Real(-x),
        (UnOp::Neg, Value::Int(n)) => Value::Int(-n),
        (UnOp::Plus, v @ (Value::Real(_) | Value::Int(_))) => v,
        (UnOp::Not, Value::Bool(b)) => Value::Bool(!b),
        (op, Value::Array(items)) if op != UnOp::Not => {
            Value::Array(items.into_iter().map(|x| unary(op, x, span)).collect::<R<Vec<_>>>()?)
        }
        (op, v) => {
            return Err(Diagnostic::error(
                "E0306",
                format!("operator `{}` cannot be applied to {}", un_sym(op), article(v.type_name())),
            )
            .at(span, "type mismatch"))
        }
    })
}

fn un_sym(op: UnOp) -> &'static str {
    match op {
        UnOp::Neg => "-",
        UnOp::Plus => "+",
        UnOp::Not => "not",
    }
}

pub fn bin_sym(op: BinOp) -> &'static str {
    match op {
        BinOp::Add => "+",
        BinOp::Sub => "-",
        BinOp::Mul => "*",
        BinOp::Div => "/",
        BinOp::Pow => "^",
        BinOp::ElemMul => ".*",
        BinOp::ElemDiv => "./",
        BinOp::ElemPow => ".^",
        BinOp::Lt => "<",
        BinOp::Le => "<=",
        BinOp::Gt => ">",
        BinOp::Ge => ">=",
        BinOp::Eq => "==",
        BinOp::Ne => "<>",
        BinOp::And => "and",
        BinOp::Or => "or",
    }
}

/// The scalar operator behind an element-wise one.
pub fn elementwise_base(op: BinOp) -> Option<BinOp> {
    match op {
        BinOp::ElemMul => Some(BinOp::Mul),
        BinOp::ElemDiv => Some(BinOp::Div),
        BinOp::ElemPow => Some(BinOp::Pow),
        _ => None,
    }
}

pub fn binary(op: BinOp, a: Value, b: Value, span: Span) -> R<Value> {
    use Value::*;
    if let Some(base) = elementwise_base(op) {
        return match (a, b) {
            (Array(xs), Array(ys)) => {
                if xs.len() != ys.len() {
                    return Err(Diagnostic::error(
                        "E0306",
                        format!("array sizes differ: {} and {}", xs.len(), ys.len()),
                    )
                    .at(span, "size mismatch"));
                }
                Ok(Array(xs.into_iter().zip(ys).map(|(x, y)| binary(op, x, y, span)).collect::<R<Vec<_>>>()?))
            }
            (Array(xs), y) => Ok(Array(xs.into_iter().map(|x| binary(op, x, y.clone(), span)).collect::<R<Vec<_>>>()?)),
            (x, Array(ys)) => Ok(Array(ys.into_iter().map(|y| binary(op, x.clone(), y, span)).collect::<R<Vec<_>>>()?)),
            (x, y) => binary(base, x, y, span),
        };
    }
    let mismatch = |a: &Value, b: &Value| -> Diagnostic {
        Diagnostic::error(
            "E0306",
            format!(
                "operator `{}` cannot combine {} and {}",
                bin_sym(op),
                article(a.type_name()),
                article(b.type_name())
            ),
        )
        .at(span, "type mismatch")
    };
    Ok(match (op, a, b) {
        (BinOp::And, Bool(x), Bool(y)) => Bool(x && y),
        (BinOp::Or, Bool(x), Bool(y)) => Bool(x || y),
        (BinOp::Eq, Bool(x), Bool(y)) => Bool(x == y),
        (BinOp::Ne, Bool(x), Bool(y)) => Bool(x != y),
        (op, Enum(x), Enum(y)) => {
            if x.ty != y.ty {
                return Err(Diagnostic::error(
                    "E0306",
                    format!(
                        "`{}.{}` and `{}.{}` are literals of different enumerations",
                        x.ty, x.literal, y.ty, y.literal
                    ),
                )
                .at(span, "cannot be compared"));
            }
            let (a, b) = (x.index, y.index);
            Bool(match op {
                BinOp::Eq => a == b,
                BinOp::Ne => a != b,
                BinOp::Lt => a < b,
                BinOp::Le => a <= b,
                BinOp::Gt => a > b,
                BinOp::Ge => a >= b,
                _ => return Err(mismatch(&Enum(x), &Enum(y))),
            })
        }
        (BinOp::Eq, Str(x), Str(y)) => Bool(x == y),
        (BinOp::Ne, Str(x), Str(y)) => Bool(x != y),
        (BinOp::Add, Str(x), Str(y)) => Str(x + &y),
        (op, Int(x), Int(y)) if matches!(op, BinOp::Add | BinOp::Sub | BinOp::Mul) => {
            let r = match op {
                BinOp::Add => x.checked_add(y),
                BinOp::Sub => x.checked_sub(y),
                _ => x.checked_mul(y),
            };
            match r {
                Some(n) => Int(n),
                None => {
                    return Err(Diagnostic::error("E0306", "Integer overflow").at(span, "result does not fit 64 bits"))
                }
            }
        }
        (op, Array(xs), Array(ys)) if matches!(op, BinOp::Add | BinOp::Sub) => {
            if xs.len() != ys.len() {
                return Err(Diagnostic::error("E0306", format!("array sizes differ: {} and {}", xs.len(), ys.len()))
                    .at(span, "size mismatch"));
            }
            Array(xs.into_iter().zip(ys).map(|(x, y)| binary(op, x, y, span)).collect::<R<Vec<_>>>()?)
        }
        (op, Array(xs), y) if matches!(op, BinOp::Mul | BinOp::Div) && !matches!(y, Array(_)) => {
            Array(xs.into_iter().map(|x| binary(op, x, y.clone(), span)).collect::<R<Vec<_>>>()?)
        }
        (BinOp::Mul, a @ Array(_), b @ Array(_)) if rank(&a) == 2 || rank(&b) == 2 => matrix_product(a, b, span)?,
        (BinOp::Mul, Array(xs), Array(ys)) => {
            // Scalar product of two vectors, as in equations.
            if xs.len() != ys.len() {
                return Err(Diagnostic::error("E0306", format!("array sizes differ: {} and {}", xs.len(), ys.len()))
                    .at(span, "size mismatch"));
            }
            let mut acc = Int(0);
            for (x, y) in xs.into_iter().zip(ys) {
                let p = binary(BinOp::Mul, x, y, span)?;
                acc = binary(BinOp::Add, acc, p, span)?;
            }
            acc
        }
        (BinOp::Mul, x, Array(ys)) if !matches!(x, Array(_)) => {
            Array(ys.into_iter().map(|y| binary(BinOp::Mul, x.clone(), y, span)).collect::<R<Vec<_>>>()?)
        }
        (op, a, b) => {
            let (Some(x), Some(y)) = (a.as_f64(), b.as_f64()) else { return Err(mismatch(&a, &b)) };
            match op {
                BinOp::Add => Real(x + y),
                BinOp::Sub => Real(x - y),
                BinOp::Mul => Real(x * y),
                BinOp::Div => {
                    if y == 0.0 {
                        return Err(Diagnostic::error("E0306", "division by zero").at(span, "divisor evaluates to 0"));
                    }
                    Real(x / y)
                }
                BinOp::Pow => {
                    let r = x.powf(y);
                    if !r.is_finite() {
                        return Err(Diagnostic::error(
                            "E0306",
                            format!("({})^({}) is not a finite number", crate::fmt::fmt_num(x), crate::fmt::fmt_num(y)),
                        )
                        .at(span, "here"));
                    }
                    Real(r)
                }
                BinOp::Lt => Bool(x < y),
                BinOp::Le => Bool(x <= y),
                BinOp::Gt => Bool(x > y),
                BinOp::Ge => Bool(x >= y),
                BinOp::Eq => Bool(x == y),
                BinOp::Ne => Bool(x != y),
                BinOp::And | BinOp::Or | BinOp::ElemMul | BinOp::ElemDiv | BinOp::ElemPow => {
                    return Err(mismatch(&a, &b))
                }
            }
        }
    })
}

/// The number of dimensions of a value.
pub fn rank(v: &Value) -> usize {
    match v {
        Value::Array(items) => 1 + items.first().map_or(0, rank),
        _ => 0,
    }
}

/// `a * b` with a matrix on at least one side: matrix × vector, vector ×
/// matrix, matrix × matrix (specification 10.6.4).
fn matrix_product(a: Value, b: Value, span: Span) -> R<Value> {
    let rows = |v: Value| -> Vec<Value> {
        match v {
            Value::Array(items) => items,
            x => vec![x],
        }
    };
    let dot = |x: &[Value], y: &[Value]| -> R<Value> {
        if x.len() != y.len() {
            return Err(Diagnostic::error("E0306", format!("array sizes differ: {} and {}", x.len(), y.len()))
                .at(span, "size mismatch in a matrix product"));
        }
        let mut acc = Value::Int(0);
        for (p, q) in x.iter().zip(y) {
            acc = binary(BinOp::Add, acc, binary(BinOp::Mul, p.clone(), q.clone(), span)?, span)?;
        }
        Ok(acc)
    };
    let columns = |m: &[Value]| -> Vec<Vec<Value>> {
        let n = m.first().and_then(|r| r.items_len()).unwrap_or(0);
        (0..n).map(|j| m.iter().map(|r| r.item(j)).collect()).collect()
    };
    match (rank(&a), rank(&b)) {
        (2, 1) => {
            let y = rows(b);
            let out = rows(a).into_iter().map(|r| dot(&rows(r), &y)).collect::<R<Vec<_>>>()?;
            Ok(Value::Array(out))
        }
        (1, 2) => {
            let x = rows(a);
            let out = columns(&rows(b)).iter().map(|c| dot(&x, c)).collect::<R<Vec<_>>>()?;
            Ok(Value::Array(out))
        }
        (2, 2) => {
            let cols = columns(&rows(b));
            let mut out = Vec::new();
            for r in rows(a) {
                let r = rows(r);
                out.push(Value::Array(cols.iter().map(|c| dot(&r, c)).collect::<R<Vec<_>>>()?));
            }
            Ok(Value::Array(out))
        }
        (ra, rb) => {
            Err(Diagnostic::error("E0306", format!("a product of arrays of {ra} and {rb} dimensions is not defined"))
                .at(span, "matrix product"))
        }
    }
}

trait Items {
    fn items_len(&self) -> Option<usize>;
    fn item(&self, j: usize) -> Value;
}

impl Items for Value {
    fn items_len(&self) -> Option<usize> {
        match self {
            Value::Array(items) => Some(items.len()),
            _ => None,
        }
    }
    fn item(&self, j: usize) -> Value {
        match self {
            Value::Array(items) => items.get(j).cloned().unwrap_or(Value::Int(0)),
            x => x.clone(),
        }
    }
}

/// A matrix literal `[a, b; c, d]` (specification 10.4.2): each element a
/// scalar (1×1), a vector (a column) or a matrix; the elements of a row
/// joined side by side, the rows one under another. Always two
/// dimensions.
pub fn matrix<T: Tree>(rows: Vec<Vec<T>>, span: Span) -> R<T> {
    let as_matrix = |v: T| -> R<Vec<Vec<T>>> {
        match v.rank() {
            0 => Ok(vec![vec![v]]),
            1 => Ok(v.into_items().unwrap_or_default().into_iter().map(|x| vec![x]).collect()),
            2 => Ok(v
                .into_items()
                .unwrap_or_default()
                .into_iter()
                .map(|r| r.into_items().unwrap_or_else(|x| vec![x]))
                .collect()),
            n => Err(Diagnostic::error("E0306", format!("an array of {n} dimensions in a matrix literal"))
                .at(span, "matrix literal")),
        }
    };
    let mut out: Vec<Vec<T>> = Vec::new();
    for row in rows {
        let mut block: Vec<Vec<T>> = Vec::new();
        for x in row {
            let m = as_matrix(x)?;
            if block.is_empty() {
                block = m;
            } else if block.len() != m.len() {
                return Err(Diagnostic::error(
                    "E0306",
                    format!("elements of one row of a matrix have {} and {} rows", block.len(), m.len()),
                )
                .at(span, "matrix literal"));
            } else {
                for (b, r) in block.iter_mut().zip(m) {
                    b.extend(r);
                }
            }
        }
        if let (Some(first), Some(have)) = (out.first(), block.first()) {
            if first.len() != have.len() {
                return Err(Diagnostic::error(
                    "E0306",
                    format!("rows of a matrix have {} and {} columns", first.len(), have.len()),
                )
                .at(span, "matrix literal"));
            }
        }
        out.extend(block);
    }
    Ok(T::array(out.into_iter().map(T::array).collect()))
}
