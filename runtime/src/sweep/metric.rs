//! Metrics: what a sweep keeps of each run, `STAT(SIGNAL[, T])`, parsed
//! and evaluated on a run's samples.
//!
//! In: a metric's text; later a run's times and its signal's values. Out:
//! a [`Metric`] (statistic, signal, window) and its value. Must not: look
//! at a model (whether the variable exists is [`super::Sweep::new`]'s
//! question).

use super::grid::flat_name;
use crate::error::{Error, SweepError};
use vib_compiler::diagnostic::did_you_mean;
use vib_compiler::diagnostic::{FileId, Span};
use vib_compiler::syntax::ast::{ComponentRef, Expr, ExprKind, UnOp};
use vib_compiler::Diagnostic;

/// What a metric computes from its signal.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Statistic {
    Max,
    Min,
    Mean,
    Rms,
    Final,
    /// The time of the maximum.
    Argmax,
    /// The time of the minimum.
    Argmin,
    /// (max − min)/2 over the last T seconds.
    Amplitude,
}

const STATISTICS: [(&str, Statistic); 8] = [
    ("max", Statistic::Max),
    ("min", Statistic::Min),
    ("mean", Statistic::Mean),
    ("rms", Statistic::Rms),
    ("final", Statistic::Final),
    ("argmax", Statistic::Argmax),
    ("argmin", Statistic::Argmin),
    ("amplitude", Statistic::Amplitude),
];

impl Statistic {
    pub fn name(self) -> &'static str {
        STATISTICS.iter().find(|(_, s)| *s == self).map(|(n, _)| *n).unwrap_or("?")
    }
}

/// The time series a metric reads: a variable or its absolute value.
#[derive(Clone, Debug, PartialEq)]
pub enum Signal {
    Var(String),
    Abs(String),
}

impl Signal {
    pub fn variable(&self) -> &str {
        match self {
            Signal::Var(v) | Signal::Abs(v) => v,
        }
    }
}

/// A metric: `STAT(SIGNAL)` or `STAT(SIGNAL, T)` over the last `T`
/// seconds of the run; `amplitude` needs its `T`, `final` takes none. The
/// signal's variable may be `time` (`final(time)`: where the run ended).
#[derive(Clone, Debug, PartialEq)]
pub struct Metric {
    pub statistic: Statistic,
    pub signal: Signal,
    /// The window: the last `T` seconds (`None`: the whole run).
    pub window: Option<f64>,
}

impl std::fmt::Display for Metric {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}(", self.statistic.name())?;
        match &self.signal {
            Signal::Var(v) => write!(f, "{v}")?,
            Signal::Abs(v) => write!(f, "abs({v})")?,
        }
        if let Some(t) = self.window {
            write!(f, ", {t}")?;
        }
        write!(f, ")")
    }
}

/// The code of a metric that does not parse (docs/language.md §10).
pub const METRIC_SYNTAX: &str = "E0311";

/// The statistic whose name is a keyword, and how it is spelt for parsing.
const FINAL: &str = "final";
const FINAL_AS_NAME: &str = "FINAL";

/// What a malformed metric shows besides the problem.
const EXAMPLES: &str = "a metric is e.g. `max(abs(mass.s))`, `amplitude(mass.s, 3)` or `final(mass.v)`";

/// A problem with a metric's text: where (byte range) and why.
struct Bad {
    at: usize,
    end: usize,
    why: String,
}

fn bad(at: usize, end: usize, why: impl Into<String>) -> Bad {
    Bad { at, end, why: why.into() }
}

impl Metric {
    /// Parses `max(EXPR)`, `min`, `mean`, `rms`, `argmax`, `argmin` (each
    /// with an optional window `, T`), `final(EXPR)` and
    /// `amplitude(EXPR, T)`, where EXPR is a variable or `abs(VARIABLE)`.
    /// The text is an expression of the modelling language, parsed by the
    /// compiler's parser; the error says where (its column) and why.
    pub fn parse(text: &str) -> Result<Metric, Error> {
        Metric::analyse(FileId(0), text)
            .map_err(|b| SweepError::MetricSyntax { text: text.to_string(), column: b.at + 1, why: b.why }.into())
    }

    /// As [`Metric::parse`], the error as a diagnostic ([`METRIC_SYNTAX`])
    /// whose label points at the offending token of `text` in `file` (the
    /// caller's pseudo-file holding the metric), for rendering with the
    /// caller's source map.
    pub fn parse_in(file: FileId, text: &str) -> Result<Metric, Box<Diagnostic>> {
        Metric::analyse(file, text).map_err(|b| {
            let label = if b.end > b.at { "here" } else { "the metric ends here" };
            Box::new(
                Diagnostic::error(METRIC_SYNTAX, format!("--metric `{text}`: {}", b.why))
                    .at(Span::new(file, b.at, b.end), label)
                    .hint(EXAMPLES),
            )
        })
    }

    fn analyse(file: FileId, text: &str) -> Result<Metric, Bad> {
        // `final` is a keyword of the modelling language (a `final`
        // modifier), so a metric's leading `final` is parsed spelt as a
        // name of the same length: every span stays where it was.
        let lead = text.len() - text.trim_start().len();
        let keyword = text[lead..].starts_with(FINAL)
            && !text[lead + FINAL.len()..].starts_with(|c: char| c.is_ascii_alphanumeric() || c == '_');
        let spelt = if keyword {
            format!("{}{FINAL_AS_NAME}{}", &text[..lead], &text[lead + FINAL.len()..])
        } else {
            text.to_string()
        };
        let mut diags = Vec::new();
        let parsed = vib_compiler::syntax::parse_expression(file, &spelt, &mut diags);
        if let Some(d) = diags.first() {
            let (at, end) = d.labels.first().map_or((0, 0), |l| (l.span.start as usize, l.span.end as usize));
            return Err(match d.code {
                "E0101" => explain_syntax(text, at, end),
                "E0106" => bad(at, end, format!("`{}` is not a number", &text[at..end])),
                _ => bad(at, end, d.message.clone()),
            });
        }
        let Some(e) = parsed else { return Err(bad(0, 0, "expected a function such as `max`, found the end")) };
        let span = |e: &Expr| (e.span.start as usize, e.span.end as usize);
        let found = |e: &Expr| match &e.kind {
            ExprKind::Number { value, .. } => format!("the number {value}"),
            _ => format!("`{}`", &text[e.span.start as usize..e.span.end as usize]),
        };
        let names: Vec<&str> = STATISTICS.iter().map(|(n, _)| *n).collect();
        let statistic = |f: &str, at: usize, end: usize| match STATISTICS.iter().find(|(n, _)| *n == f) {
            Some((_, s)) => Ok(*s),
            None => {
                let hint = did_you_mean(f, names.iter().copied())
                    .map(|b| format!("; did you mean `{b}`?"))
                    .unwrap_or_default();
                Err(bad(at, end, format!("unknown function `{f}`{hint} (the functions are {})", names.join(", "))))
            }
        };
        let (func, args, named) = match &e.kind {
            ExprKind::Call { func, args, named } => (func, args, named),
            ExprKind::Ref(r) if r.parts.len() == 1 && r.parts[0].subscripts.is_empty() => {
                let name = &r.parts[0].ident.name;
                let f = if keyword && name == FINAL_AS_NAME { FINAL } else { name };
                let (at, end) = span(&e);
                statistic(f, at, end)?;
                return Err(bad(end, end, format!("expected `(` after `{f}`, found the end")));
            }
            _ => {
                // `max(x) + 1`: a metric and something after it.
                let mut first = &e;
                while let ExprKind::Binary { lhs, .. } = &first.kind {
                    first = lhs;
                }
                if matches!(first.kind, ExprKind::Call { .. }) && first.span != e.span {
                    let after = skip_space(text, first.span.end as usize);
                    let tok = token_at(text, after);
                    return Err(bad(after, after + tok.len(), format!("unexpected `{tok}` after the metric")));
                }
                let (at, end) = span(&e);
                return Err(bad(at, end, format!("expected a function such as `max`, found {}", found(&e))));
            }
        };
        let f = match func.dotted() {
            f if keyword && f == FINAL_AS_NAME && func.span.start as usize == lead => FINAL.to_string(),
            f => f,
        };
        let statistic = statistic(&f, func.span.start as usize, func.span.end as usize)?;
        if let Some((name, _)) = named.first() {
            let (at, end) = (name.span.start as usize, name.span.end as usize);
            return Err(bad(at, end, format!("unexpected `{}=`: a metric's arguments have no names", name.name)));
        }
        let close = (e.span.end as usize).saturating_sub(1);
        let Some(arg) = args.first() else {
            return Err(bad(close, close + 1, "expected a variable or `abs(VARIABLE)`, found `)`"));
        };
        let signal = match &arg.kind {
            ExprKind::Ref(r) => Signal::Var(variable(text, r)?),
            ExprKind::Call { func, args: inner, .. } if func.dotted() == "abs" => {
                let close = (arg.span.end as usize).saturating_sub(1);
                match &inner[..] {
                    [] => return Err(bad(close, close + 1, "expected a variable inside `abs(...)`, found `)`")),
                    [v, rest @ ..] => {
                        let ExprKind::Ref(r) = &v.kind else {
                            let (at, end) = span(v);
                            let why = format!("expected a variable inside `abs(...)`, found {}", found(v));
                            return Err(bad(at, end, why));
                        };
                        if !rest.is_empty() {
                            let comma = comma_after(text, v.span.end as usize);
                            let why = "expected `)` after the variable in `abs(...)`, found `,`";
                            return Err(bad(comma, comma + 1, why));
                        }
                        Signal::Abs(variable(text, r)?)
                    }
                }
            }
            ExprKind::Call { func, .. } => {
                let (at, end) = (func.span.start as usize, func.span.end as usize);
                let why = format!("`{}(...)` is not a signal: write a variable or `abs(VARIABLE)`", func.dotted());
                return Err(bad(at, end, why));
            }
            _ => {
                let (at, end) = span(arg);
                return Err(bad(at, end, format!("expected a variable or `abs(VARIABLE)`, found {}", found(arg))));
            }
        };
        let window = match args.get(1) {
            None => None,
            Some(w) => {
                let (at, end) = span(w);
                let value = match &w.kind {
                    ExprKind::Number { value, .. } => Some(*value),
                    ExprKind::Unary { op, operand } => match (&operand.kind, op) {
                        (ExprKind::Number { value, .. }, UnOp::Neg) => Some(-*value),
                        (ExprKind::Number { value, .. }, UnOp::Plus) => Some(*value),
                        _ => None,
                    },
                    _ => None,
                };
                let Some(x) = value else {
                    return Err(bad(at, end, format!("expected the window in seconds, found {}", found(w))));
                };
                if x <= 0.0 {
                    return Err(bad(at, end, format!("the window must be a positive number of seconds, not {x}")));
                }
                Some(x)
            }
        };
        if let Some(extra) = args.get(2) {
            let comma = comma_after(text, args[1].span.end as usize).min(extra.span.start as usize);
            return Err(bad(comma, comma + 1, "expected `)`, found `,`"));
        }
        let whole = text.len();
        match (statistic, window) {
            (Statistic::Amplitude, None) => Err(bad(
                0,
                whole,
                "`amplitude` needs a window: `amplitude(VARIABLE, T)` is (max − min)/2 over the last T seconds",
            )),
            (Statistic::Final, Some(_)) => {
                Err(bad(0, whole, "`final` takes no window: it is the value at the end of the run"))
            }
            _ => Ok(Metric { statistic, signal, window }),
        }
    }

    /// The metric of one run, from its output times and the signal's
    /// variable at those times. Extremes (and their times) between samples
    /// are refined by the parabola through the extreme sample and its two
    /// neighbours; means are time-weighted (trapezoids). NaN with no data.
    pub fn evaluate(&self, times: &[f64], values: &[f64]) -> f64 {
        let n = times.len().min(values.len());
        if n == 0 {
            return f64::NAN;
        }
        let y: Vec<f64> = match self.signal {
            Signal::Var(_) => values[..n].to_vec(),
            Signal::Abs(_) => values[..n].iter().map(|x| x.abs()).collect(),
        };
        let t = &times[..n];
        let end = t[n - 1];
        let first = match self.window {
            None => 0,
            Some(w) => {
                let from = end - w - 1e-9 * (1.0 + end.abs());
                t.iter().position(|x| *x >= from).unwrap_or(n - 1)
            }
        };
        let (t, y) = (&t[first..], &y[first..]);
        match self.statistic {
            Statistic::Final => y[y.len() - 1],
            Statistic::Max => extreme(t, y, 1.0).1,
            Statistic::Min => extreme(t, y, -1.0).1,
            Statistic::Argmax => extreme(t, y, 1.0).0,
            Statistic::Argmin => extreme(t, y, -1.0).0,
            Statistic::Amplitude => (extreme(t, y, 1.0).1 - extreme(t, y, -1.0).1) / 2.0,
            Statistic::Mean | Statistic::Rms => {
                let square = self.statistic == Statistic::Rms;
                let f = |x: f64| if square { x * x } else { x };
                let span = t[t.len() - 1] - t[0];
                let m = if span > 0.0 {
                    t.windows(2).zip(y.windows(2)).map(|(t, y)| 0.5 * (t[1] - t[0]) * (f(y[0]) + f(y[1]))).sum::<f64>()
                        / span
                } else {
                    f(y[0])
                };
                if square {
                    m.sqrt()
                } else {
                    m
                }
            }
        }
    }
}

/// (time, value) of the maximum of `sign·y`, refined by a parabola through
/// the extreme sample and its neighbours. NaN samples make it NaN.
fn extreme(t: &[f64], y: &[f64], sign: f64) -> (f64, f64) {
    if y.iter().any(|x| x.is_nan()) {
        return (f64::NAN, f64::NAN);
    }
    let mut k = 0;
    for i in 1..y.len() {
        if sign * y[i] > sign * y[k] {
            k = i;
        }
    }
    if k == 0 || k + 1 >= y.len() {
        return (t[k], y[k]);
    }
    let (t0, t1, t2) = (t[k - 1], t[k], t[k + 1]);
    let (y0, y1, y2) = (sign * y[k - 1], sign * y[k], sign * y[k + 1]);
    // Newton form p(τ) = y0 + d1 (τ − t0) + a (τ − t0)(τ − t1).
    let d1 = (y1 - y0) / (t1 - t0);
    let d2 = (y2 - y1) / (t2 - t1);
    let a = (d2 - d1) / (t2 - t0);
    if a.is_nan() || a >= 0.0 || !a.is_finite() {
        return (t[k], y[k]);
    }
    let tv = (0.5 * (t0 + t1) - d1 / (2.0 * a)).clamp(t0, t2);
    let pv = y0 + d1 * (tv - t0) + a * (tv - t0) * (tv - t1);
    (tv, sign * pv.max(y1))
}

/// The variable a component reference names (see [`flat_name`]).
fn variable(text: &str, r: &ComponentRef) -> Result<String, Bad> {
    let (at, end) = (r.span.start as usize, r.span.end as usize);
    flat_name(r).ok_or_else(|| bad(at, end, format!("`{}` is not a variable name", &text[at..end])))
}

/// The metric language's wording of a syntax error the compiler's parser
/// found at `at..end` of `text` (where the parse failed, and the token
/// there): what a metric lacks or has too much at that place.
fn explain_syntax(text: &str, at: usize, end: usize) -> Bad {
    let before = &text[..at];
    let depth = before.matches('(').count() as i64 - before.matches(')').count() as i64;
    let found = &text[at..end];
    let prev = before.trim_end();
    let prev_char = prev.chars().last();
    let Some(first) = found.chars().next() else {
        let why = if text.trim().is_empty() {
            "expected a function such as `max`, found the end"
        } else if depth == 1 {
            "expected `)` or `, T` (a window in seconds), found the end"
        } else if depth >= 2 {
            "expected `)` after the variable in `abs(...)`, found the end"
        } else {
            "unexpected end of the metric"
        };
        return bad(at, at, why);
    };
    // A subscript that is not closed, or not a whole number.
    if let Some(open) = before.rfind('[').filter(|&i| !before[i..].contains(']')) {
        return bad(open, open + 1, "unexpected `[`: a subscript is a whole number, as in `m[2].s`");
    }
    if !first.is_ascii() {
        return bad(at, at + first.len_utf8(), format!("unexpected `{first}`"));
    }
    if found == ")" {
        match prev_char {
            Some('.') => {
                let start =
                    prev.rfind(|c: char| !(c.is_ascii_alphanumeric() || "_.[],".contains(c))).map_or(0, |i| i + 1);
                return bad(start, prev.len(), format!("`{}` is not a variable name", &prev[start..]));
            }
            Some(c) if "+-*/^".contains(c) => return bad(prev.len() - 1, prev.len(), format!("unexpected `{c}`")),
            _ if depth <= 0 => return bad(at, end, "unexpected `)` after the metric"),
            _ => {}
        }
    }
    let word = |c: char| c.is_ascii_alphanumeric() || c == '_';
    if depth == 0 && (first.is_ascii_alphabetic() || first == '_') && prev_char.is_some_and(word) {
        let start = prev.rfind(|c: char| !word(c)).map_or(0, |i| i + 1);
        return bad(at, end, format!("expected `(` after `{}`, found `{found}`", &prev[start..]));
    }
    bad(at, end, format!("unexpected `{found}`"))
}

/// The first position at or after `at` that is not white space.
fn skip_space(text: &str, at: usize) -> usize {
    at + (text[at..].len() - text[at..].trim_start().len())
}

/// Where the next `,` after `at` is (or `at`).
fn comma_after(text: &str, at: usize) -> usize {
    text[at..].find(',').map_or(at, |i| at + i)
}

/// The token at `at`: a word or number, or one character (empty at the end).
fn token_at(text: &str, at: usize) -> &str {
    let rest = &text[at..];
    match rest.chars().next() {
        None => "",
        Some(c) if c.is_ascii_alphanumeric() || c == '_' || c == '.' => {
            &rest[..rest.find(|x: char| !(x.is_ascii_alphanumeric() || x == '_' || x == '.')).unwrap_or(rest.len())]
        }
        Some(c) => &rest[..c.len_utf8()],
    }
}
