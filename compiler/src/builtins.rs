//! Built-in functions: their names, arities and compile-time evaluation.
//! The flat model refers to them by [`Func`], never by name.

use crate::diagnostic::{did_you_mean, Diagnostic, Span};
use crate::syntax::ast::{Expr, Ident, Name};
use crate::value::Value;
use serde::{Deserialize, Serialize};
use std::ops::RangeInclusive;

/// A scalar built-in function that may appear in flat equations.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Func {
    Sin,
    Cos,
    Tan,
    Asin,
    Acos,
    Atan,
    Atan2,
    Sinh,
    Cosh,
    Tanh,
    Exp,
    Log,
    Log10,
    Sqrt,
    Abs,
    Sign,
    Min,
    Max,
    Floor,
    Ceil,
    Mod,
    /// `noEvent(e)`: evaluate `e` literally, without event handling.
    NoEvent,
}

impl Func {
    pub fn name(self) -> &'static str {
        SIGNATURES.iter().find(|s| s.func == Some(self)).map(|s| s.name).unwrap_or("?")
    }

    /// Numeric value for scalar arguments.
    pub fn apply(self, a: &[f64]) -> f64 {
        use Func::*;
        match self {
            Sin => a[0].sin(),
            Cos => a[0].cos(),
            Tan => a[0].tan(),
            Asin => a[0].asin(),
            Acos => a[0].acos(),
            Atan => a[0].atan(),
            Atan2 => a[0].atan2(a[1]),
            Sinh => a[0].sinh(),
            Cosh => a[0].cosh(),
            Tanh => a[0].tanh(),
            Exp => a[0].exp(),
            Log => a[0].ln(),
            Log10 => a[0].log10(),
            Sqrt => a[0].sqrt(),
            Abs => a[0].abs(),
            Sign => {
                if a[0] > 0.0 {
                    1.0
                } else if a[0] < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            }
            Min => a[0].min(a[1]),
            Max => a[0].max(a[1]),
            Floor => a[0].floor(),
            Ceil => a[0].ceil(),
            Mod => a[0] - (a[0] / a[1]).floor() * a[1],
            NoEvent => a[0],
        }
    }
}

pub struct Sig {
    pub name: &'static str,
    pub arity: RangeInclusive<usize>,
    /// `None`: evaluated at compile time only (array constructors, `size`).
    pub func: Option<Func>,
}

const fn sig(name: &'static str, lo: usize, hi: usize, func: Option<Func>) -> Sig {
    Sig { name, arity: lo..=hi, func }
}

/// `v` repeated to the sizes `dims` (outermost first); `None` when a size
/// is not an Integer ≥ 0.
fn filled(v: &Value, dims: &[Value]) -> Option<Value> {
    let Some((first, rest)) = dims.split_first() else { return Some(v.clone()) };
    let n = match first {
        Value::Int(n) if *n >= 0 => *n as usize,
        _ => return None,
    };
    let inner = filled(v, rest)?;
    Some(Value::Array(vec![inner; n]))
}

pub const SIGNATURES: &[Sig] = &[
    sig("sin", 1, 1, Some(Func::Sin)),
    sig("cos", 1, 1, Some(Func::Cos)),
    sig("tan", 1, 1, Some(Func::Tan)),
    sig("asin", 1, 1, Some(Func::Asin)),
    sig("acos", 1, 1, Some(Func::Acos)),
    sig("atan", 1, 1, Some(Func::Atan)),
    sig("atan2", 2, 2, Some(Func::Atan2)),
    sig("sinh", 1, 1, Some(Func::Sinh)),
    sig("cosh", 1, 1, Some(Func::Cosh)),
    sig("tanh", 1, 1, Some(Func::Tanh)),
    sig("exp", 1, 1, Some(Func::Exp)),
    sig("log", 1, 1, Some(Func::Log)),
    sig("log10", 1, 1, Some(Func::Log10)),
    sig("sqrt", 1, 1, Some(Func::Sqrt)),
    sig("abs", 1, 1, Some(Func::Abs)),
    sig("sign", 1, 1, Some(Func::Sign)),
    sig("min", 2, 2, Some(Func::Min)),
    sig("max", 2, 2, Some(Func::Max)),
    sig("floor", 1, 1, Some(Func::Floor)),
    sig("ceil", 1, 1, Some(Func::Ceil)),
    sig("mod", 2, 2, Some(Func::Mod)),
    sig("noEvent", 1, 1, Some(Func::NoEvent)),
    sig("integer", 1, 1, None),
    sig("size", 1, 2, None),
    // `fill(s, n1, n2, …)`, `zeros(n1, n2, …)`: arrays of any dimension.
    sig("fill", 2, 9, None),
    sig("zeros", 1, 8, None),
    sig("ones", 1, 8, None),
    sig("sum", 1, 1, None),
];

/// Names that are valid as calls but are not functions of `SIGNATURES`:
/// operators with their own rules (`der`, `assert`), and those the
/// front end rewrites into other expressions (`smooth(p, e)` is `e`,
/// `homotopy(actual, simplified)` is `actual`, `semiLinear(x, a, b)` is
/// `if x >= 0 then a*x else b*x`, `div` and `rem` truncate towards zero,
/// `String` and `getInstanceName` are compile-time strings, `Integer(e)`
/// the position of an enumeration literal, `cardinality(c)` the number
/// of `connect`s that name connector `c`), and the event operators the
/// flat model keeps (`pre`, `edge`, `change`, `sample`: `flat::EventOp`)
/// or that are statements (`reinit`, `terminate`, in `when`).
pub const OPERATORS: &[&str] = &[
    "der",
    "initial",
    "terminal",
    "assert",
    "smooth",
    "homotopy",
    "semiLinear",
    "div",
    "rem",
    "String",
    "getInstanceName",
    "Integer",
    "cardinality",
    "pre",
    "edge",
    "change",
    "sample",
    "reinit",
    "terminate",
];

/// Is this an event operator: varies in time, never a compile-time value?
pub fn is_event_operator(name: &str) -> bool {
    matches!(name, "pre" | "edge" | "change" | "sample" | "reinit" | "terminate")
}

/// The formal parameters of the operators that take named arguments.
pub fn parameters(name: &str) -> Option<&'static [&'static str]> {
    Some(match name {
        "homotopy" => &["actual", "simplified"],
        "assert" => &["condition", "message", "level"],
        "smooth" => &["p", "u"],
        "semiLinear" => &["x", "k1", "k2"],
        "div" | "rem" => &["x", "y"],
        "String" => &["x", "significantDigits", "minimumLength", "leftJustified"],
        "getInstanceName" => &[],
        "Integer" => &["e"],
        "cardinality" => &["c"],
        "pre" => &["y"],
        "edge" => &["b"],
        "change" => &["v"],
        "sample" => &["start", "interval"],
        "reinit" => &["x", "expr"],
        "terminate" => &["message"],
        _ => return None,
    })
}

/// The arguments of a call of operator `name` by position, named ones
/// put in their place; `None` for an argument not given.
pub fn bind_arguments<'e>(
    func: &Name,
    args: &'e [Expr],
    named: &'e [(Ident, Expr)],
    span: Span,
) -> Result<Vec<Option<&'e Expr>>, Diagnostic> {
    let name = func.dotted();
    let params = parameters(&name).unwrap_or(&[]);
    if args.len() > params.len() {
        return Err(Diagnostic::error(
            "E0306",
            format!("`{name}` takes at most {} argument(s), but {} were given", params.len(), args.len()),
        )
        .at(span, "too many arguments"));
    }
    let mut out: Vec<Option<&Expr>> = vec![None; params.len()];
    for (i, a) in args.iter().enumerate() {
        out[i] = Some(a);
    }
    for (id, e) in named {
        let Some(i) = params.iter().position(|p| *p == id.name) else {
            return Err(Diagnostic::error("E0306", format!("`{name}` has no argument `{}`", id.name))
                .at(id.span, "unknown argument")
                .note(format!("its arguments: {}", params.join(", "))));
        };
        if out[i].is_some() {
            return Err(Diagnostic::error("E0306", format!("argument `{}` of `{name}` is given twice", id.name))
                .at(id.span, "given again"));
        }
        out[i] = Some(e);
    }
    Ok(out)
}

/// A required argument of an operator call.
pub fn required<'e>(bound: &[Option<&'e Expr>], i: usize, func: &Name, span: Span) -> Result<&'e Expr, Diagnostic> {
    bound.get(i).copied().flatten().ok_or_else(|| {
        let params = parameters(&func.dotted()).unwrap_or(&[]);
        Diagnostic::error(
            "E0306",
            format!("`{}` needs its argument `{}`", func.dotted(), params.get(i).copied().unwrap_or("?")),
        )
        .at(span, "missing argument")
    })
}

/// `String(v)` of a compile-time value.
pub fn to_string(v: &Value) -> Option<String> {
    Some(match v {
        Value::Real(x) => crate::fmt::fmt_num(*x),
        Value::Int(n) => n.to_string(),
        Value::Bool(b) => b.to_string(),
        Value::Str(s) => s.clone(),
        Value::Enum(e) => e.literal.clone(),
        Value::Array(_) | Value::Record(_) => return None,
    })
}

/// Modelica operators and functions that the subset does not have yet.
const NOT_YET: &[&str] = &["pure", "delay", "spatialDistribution"];

pub fn lookup(name: &str) -> Option<&'static Sig> {
    let name = name.strip_prefix("Modelica.Math.").unwrap_or(name);
    SIGNATURES.iter().find(|s| s.name == name)
}

/// Is this a Modelica operator the subset does not have yet?
pub fn not_yet(name: &str) -> bool {
    NOT_YET.contains(&name)
}

pub fn unknown_function(func: &Name) -> Diagnostic {
    let name = func.dotted();
    if NOT_YET.contains(&name.as_str()) {
        return Diagnostic::error(
            "E0310",
            format!("`{name}(...)` is a Modelica operator that vibc does not support yet"),
        )
        .at(func.span, "not supported yet");
    }
    let mut d =
        Diagnostic::error("E0213", format!("unknown function `{name}`")).at(func.span, "not a built-in function");
    let names = SIGNATURES.iter().map(|s| s.name).chain(OPERATORS.iter().copied());
    if let Some(b) = did_you_mean(&name, names) {
        d = d.hint(format!("did you mean `{b}`?"));
    } else {
        d = d.note("a function is a built-in one or a `function` class that the name finds (docs/language.md §6a)");
    }
    d
}

pub fn wrong_arity(func: &Name, sig: &Sig, got: usize, span: Span) -> Diagnostic {
    if matches!(sig.name, "min" | "max") && got == 1 {
        return Diagnostic::error("E0310", format!("`{}` of an array (a reduction) is not supported yet", sig.name))
            .at(span, "one array argument")
            .hint(format!("write `{}(a, b)` for two scalars", sig.name));
    }
    let want = if sig.arity.start() == sig.arity.end() {
        format!("{}", sig.arity.start())
    } else {
        format!("{} or {}", sig.arity.start(), sig.arity.end())
    };
    Diagnostic::error("E0306", format!("`{}` takes {want} argument(s), but {got} were given", func.dotted()))
        .at(span, "wrong number of arguments")
}

/// Evaluates a built-in call at compile time.
pub fn eval_call(name: &str, args: Vec<Value>, span: Span) -> Result<Value, Diagnostic> {
    let sig = lookup(name).expect("checked by caller");
    let type_err = |what: &str| {
        Diagnostic::error("E0306", format!("`{}` expects {what}", sig.name)).at(span, "wrong argument type")
    };
    if let Some(f) = sig.func {
        // Element-wise on arrays for the one-argument functions.
        if args.len() == 1 {
            if let Value::Array(items) = &args[0] {
                let mut out = Vec::with_capacity(items.len());
                for it in items {
                    out.push(eval_call(name, vec![it.clone()], span)?);
                }
                return Ok(Value::Array(out));
            }
        }
        let nums: Option<Vec<f64>> = args.iter().map(|a| a.as_f64()).collect();
        let Some(nums) = nums else { return Err(type_err("numbers")) };
        let r = f.apply(&nums);
        if !r.is_finite() {
            return Err(Diagnostic::error("E0306", format!("`{}` of {:?} is not a finite number", sig.name, nums))
                .at(span, "outside the function's domain"));
        }
        let integer_result = matches!(f, Func::Abs | Func::Min | Func::Max | Func::Sign)
            && args.iter().all(|a| matches!(a, Value::Int(_)));
        return Ok(if integer_result { Value::Int(r as i64) } else { Value::Real(r) });
    }
    match (sig.name, args.as_slice()) {
        ("integer", [v]) => v.as_f64().map(|x| Value::Int(x.floor() as i64)).ok_or_else(|| type_err("a number")),
        ("size", [Value::Array(items)]) => Ok(Value::Array(vec![Value::Int(items.len() as i64)])),
        ("size", [Value::Array(items), Value::Int(1)]) => Ok(Value::Int(items.len() as i64)),
        ("size", _) => Err(type_err("a one-dimensional array (and dimension 1)")),
        ("fill", [v, dims @ ..]) => filled(v, dims).ok_or_else(|| type_err("sizes that are Integers ≥ 0")),
        ("zeros", dims) => filled(&Value::Real(0.0), dims).ok_or_else(|| type_err("sizes that are Integers ≥ 0")),
        ("ones", dims) => filled(&Value::Real(1.0), dims).ok_or_else(|| type_err("sizes that are Integers ≥ 0")),
        ("sum", [Value::Array(items)]) => {
            let mut acc = 0.0;
            let mut all_int = true;
            for it in items {
                all_int &= matches!(it, Value::Int(_));
                acc += it.as_f64().ok_or_else(|| type_err("an array of numbers"))?;
            }
            Ok(if all_int { Value::Int(acc as i64) } else { Value::Real(acc) })
        }
        _ => Err(type_err("other arguments")),
    }
}
