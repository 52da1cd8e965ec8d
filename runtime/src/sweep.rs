//! Parameter sweeps by simulation: one compiled model run over a grid of
//! parameter values, in parallel (rayon), each run reduced to a few numbers
//! (metrics such as `max(abs(mass.s))` or `amplitude(mass.s, 3)`).
//!
//! In: a [`Compiled`] model, an [`Experiment`] (the base of every run), a
//! [`Grid`] of non-structural parameters (or start values, `x.start`) and
//! the [`Metric`]s. Out: one [`Row`] per grid point, in grid order
//! whatever the scheduling; a run that fails gives NaN metrics and its
//! error text, and the sweep goes on.
//!
//! Everything that can be wrong with the request (unknown or structural
//! parameters, unknown variables, malformed metrics, windows longer than
//! the run) is reported by [`Sweep::new`], before any run starts.
//!
//! ```
//! use vib_runtime::{sweep, Compiled};
//!
//! let compiled = Compiled::from_source(
//!     "decay.vib",
//!     "model Decay parameter Real k = 1; Real x(start = 1, fixed = true); \
//!      equation der(x) = -k*x; annotation(experiment(StopTime = 1)); end Decay;",
//! ).expect("compiles");
//! let grid = sweep::Grid::parse(&["k=1:3:3"]).expect("a grid");
//! let metrics = vec![sweep::Metric::parse("final(x)").expect("a metric")];
//! let s = sweep::Sweep::new(&compiled, compiled.experiment(), grid, metrics).expect("checked");
//! let table = s.run(&|| {});
//! for (row, k) in table.rows.iter().zip([1.0f64, 2.0, 3.0]) {
//!     assert!((row.metrics[0] - (-k).exp()).abs() < 1e-5);
//! }
//! ```

use crate::compiled::Compiled;
use crate::error::{Error, SweepError};
use crate::parameters::{NotASetting, NotSettable, Setting};
use crate::simulate::{Experiment, Simulator};
use rayon::prelude::*;
use std::sync::Mutex;
use vib_compiler::diagnostic::did_you_mean;
use vib_compiler::flatten::flat::{VarId, Variability};

/// The largest number of runs a grid may have.
pub const MAX_RUNS: usize = 10_000_000;

/// One swept parameter and its values.
#[derive(Clone, Debug, PartialEq)]
pub struct Parameter {
    pub name: String,
    pub values: Vec<f64>,
}

impl Parameter {
    /// Parses `NAME=START:STOP:COUNT` (COUNT ≥ 1 evenly spaced values,
    /// both ends included; COUNT = 1 gives START), `NAME=START:STOP:COUNT:log`
    /// (evenly spaced logarithms, START and STOP positive) or
    /// `NAME=V1,V2,...` (a list, a single value included).
    pub fn parse(spec: &str) -> Result<Parameter, Error> {
        let bad = |why: &str| Error::from(SweepError::Spec { spec: spec.to_string(), why: why.to_string() });
        let (name, values) = spec.split_once('=').ok_or_else(|| bad("no `=`"))?;
        let name: String = name.split_whitespace().collect();
        if !is_name(&name) {
            return Err(bad(&format!("`{name}` is not a parameter name")));
        }
        let number = |s: &str, what: &str| -> Result<f64, Error> {
            let s = s.trim();
            match s.parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(x),
                _ => Err(bad(&format!("the {what} `{s}` is not a finite number"))),
            }
        };
        let values = values.trim();
        if values.contains(':') {
            let parts: Vec<&str> = values.split(':').collect();
            let (start, stop, count, log) = match parts[..] {
                [start, stop, count] => (start, stop, count, false),
                [start, stop, count, spacing] if spacing.trim() == "log" => (start, stop, count, true),
                [_, _, _, spacing] if spacing.trim() == "lin" => {
                    return Parameter::parse(&spec[..spec.rfind(':').unwrap_or(spec.len())]);
                }
                [_, _, _, spacing] => {
                    return Err(bad(&format!("the spacing `{}` is neither `log` nor `lin`", spacing.trim())));
                }
                _ => return Err(bad("a range has three parts, START:STOP:COUNT (and optionally `:log`)")),
            };
            let (start, stop) = (number(start, "start")?, number(stop, "stop")?);
            let count: usize = match count.trim().parse() {
                Ok(n) if n >= 1 => n,
                _ => return Err(bad(&format!("the count `{}` is not a whole number of at least 1", count.trim()))),
            };
            if count > MAX_RUNS {
                return Err(bad(&format!("{count} values are more than {MAX_RUNS}")));
            }
            if log && !(start > 0.0 && stop > 0.0) {
                return Err(bad("a `:log` range needs a positive START and STOP"));
            }
            let values = (0..count)
                .map(|i| {
                    let u = i as f64 / (count - 1).max(1) as f64;
                    match i {
                        0 => start,
                        i if i + 1 == count => stop,
                        // Rounded to 15 significant digits, so that 0.1:3:59
                        // gives 1.15 rather than 1.1500000000000001.
                        _ if log => round15(start * (stop / start).powf(u)),
                        _ => round15(start + (stop - start) * u),
                    }
                })
                .collect();
            return Ok(Parameter { name, values });
        }
        if values.is_empty() {
            return Err(bad("no values"));
        }
        let values = values.split(',').map(|v| number(v, "value")).collect::<Result<Vec<_>, _>>()?;
        Ok(Parameter { name, values })
    }
}

fn round15(x: f64) -> f64 {
    format!("{x:.14e}").parse().unwrap_or(x)
}

/// A dotted name whose parts may carry subscripts: `mass.s`, `m[3].s`,
/// `plate[1,2].v`.
fn is_name(s: &str) -> bool {
    !s.is_empty() && name_len(s) == s.len() && !s.ends_with('.') && !s.contains("..")
}

/// The length of the name at the start of `s` (0 if none): identifier
/// characters, dots, and subscripts `[1]`, `[1,2]` right after an
/// identifier.
fn name_len(s: &str) -> usize {
    let b = s.as_bytes();
    if !b.first().is_some_and(|c| c.is_ascii_alphabetic() || *c == b'_') {
        return 0;
    }
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        if c.is_ascii_alphanumeric() || c == b'_' || c == b'.' {
            i += 1;
        } else if c == b'[' && i > 0 && b[i - 1] != b'.' {
            let Some(close) = s[i..].find(']') else { break };
            let inside = &s[i + 1..i + close];
            if inside.is_empty()
                || !inside.split(',').all(|d| !d.trim().is_empty() && d.trim().bytes().all(|x| x.is_ascii_digit()))
            {
                break;
            }
            i += close + 1;
        } else {
            break;
        }
    }
    i
}

/// The Cartesian product of the parameters' values. Point `i` takes the
/// values in the order of a nested loop written in the parameters' order:
/// the first parameter varies slowest, the last fastest.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    pub parameters: Vec<Parameter>,
}

impl Grid {
    /// At least one parameter, no name twice, at most [`MAX_RUNS`] points.
    pub fn new(parameters: Vec<Parameter>) -> Result<Grid, Error> {
        if parameters.is_empty() {
            return Err(SweepError::NoParameters.into());
        }
        for (i, p) in parameters.iter().enumerate() {
            if p.values.is_empty() {
                return Err(SweepError::NoValues { name: p.name.clone() }.into());
            }
            if parameters[..i].iter().any(|q| q.name == p.name) {
                return Err(SweepError::Twice { name: p.name.clone() }.into());
            }
        }
        let mut runs: usize = 1;
        for p in &parameters {
            runs = runs.checked_mul(p.values.len()).filter(|n| *n <= MAX_RUNS).ok_or(SweepError::TooManyPoints)?;
        }
        Ok(Grid { parameters })
    }

    /// Parses each `--param` (see [`Parameter::parse`]) and forms the grid.
    pub fn parse<S: AsRef<str>>(specs: &[S]) -> Result<Grid, Error> {
        Grid::new(specs.iter().map(|s| Parameter::parse(s.as_ref())).collect::<Result<_, _>>()?)
    }

    /// The number of points (runs).
    pub fn len(&self) -> usize {
        self.parameters.iter().map(|p| p.values.len()).product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The parameter values of point `i`, one per parameter.
    pub fn point(&self, mut i: usize) -> Vec<f64> {
        let mut out = vec![0.0; self.parameters.len()];
        for (k, p) in self.parameters.iter().enumerate().rev() {
            let n = p.values.len();
            out[k] = p.values[i % n];
            i /= n;
        }
        out
    }

    pub fn names(&self) -> Vec<String> {
        self.parameters.iter().map(|p| p.name.clone()).collect()
    }
}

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

/// A hand-written tokenizer and recursive-descent parser for metrics.
struct Parser<'a> {
    text: &'a str,
    pos: usize,
}

#[derive(Debug, PartialEq)]
enum Token<'a> {
    Name(&'a str),
    Number(f64),
    Open,
    Close,
    Comma,
    End,
}

impl<'a> Parser<'a> {
    fn error(&self, at: usize, why: &str) -> Error {
        SweepError::MetricSyntax { text: self.text.to_string(), column: at + 1, why: why.to_string() }.into()
    }

    fn skip_space(&mut self) {
        while self.text[self.pos..].starts_with(char::is_whitespace) {
            self.pos += self.text[self.pos..].chars().next().map_or(1, char::len_utf8);
        }
    }

    /// The next token and where it starts.
    fn next(&mut self) -> Result<(usize, Token<'a>), Error> {
        self.skip_space();
        let start = self.pos;
        let rest = &self.text[start..];
        let Some(c) = rest.chars().next() else { return Ok((start, Token::End)) };
        let single = match c {
            '(' => Some(Token::Open),
            ')' => Some(Token::Close),
            ',' => Some(Token::Comma),
            _ => None,
        };
        if let Some(t) = single {
            self.pos += 1;
            return Ok((start, t));
        }
        if c.is_ascii_alphabetic() || c == '_' {
            let len = name_len(rest);
            let name = &rest[..len];
            if !is_name(name) {
                return Err(self.error(start, &format!("`{name}` is not a variable name")));
            }
            self.pos += len;
            return Ok((start, Token::Name(name)));
        }
        let signed = (c == '-' || c == '+') && rest[1..].starts_with(|x: char| x.is_ascii_digit() || x == '.');
        if c.is_ascii_digit() || c == '.' || signed {
            // A number: digits, a point, an exponent with its sign.
            let b = rest.as_bytes();
            let mut len = 0;
            while len < b.len() {
                let x = b[len];
                let sign_ok = (x == b'-' || x == b'+') && (len == 0 || matches!(b[len - 1], b'e' | b'E'));
                if x.is_ascii_digit() || x == b'.' || x == b'e' || x == b'E' || sign_ok {
                    len += 1;
                } else {
                    break;
                }
            }
            let s = &rest[..len];
            return match s.parse::<f64>() {
                Ok(x) if x.is_finite() => {
                    self.pos += len;
                    Ok((start, Token::Number(x)))
                }
                _ => Err(self.error(start, &format!("`{s}` is not a number"))),
            };
        }
        Err(self.error(start, &format!("unexpected `{c}`")))
    }

    fn expect(&mut self, want: Token<'static>, what: &str) -> Result<(), Error> {
        let (at, t) = self.next()?;
        if t == want {
            Ok(())
        } else {
            Err(self.error(at, &format!("expected {what}, found {}", describe(&t))))
        }
    }

    fn signal(&mut self) -> Result<Signal, Error> {
        let (at, t) = self.next()?;
        let Token::Name(name) = t else {
            return Err(self.error(at, &format!("expected a variable or `abs(VARIABLE)`, found {}", describe(&t))));
        };
        // `abs(` makes it the absolute value; `abs` alone is a variable.
        let save = self.pos;
        if name == "abs" {
            if let Ok((_, Token::Open)) = self.next() {
                let (at, t) = self.next()?;
                let Token::Name(v) = t else {
                    return Err(
                        self.error(at, &format!("expected a variable inside `abs(...)`, found {}", describe(&t)))
                    );
                };
                self.expect(Token::Close, "`)` after the variable in `abs(...)`")?;
                return Ok(Signal::Abs(v.split_whitespace().collect()));
            }
            self.pos = save;
        }
        let (at, t) = self.next()?;
        self.pos = save;
        if t == Token::Open {
            return Err(self.error(at, &format!("`{name}(...)` is not a signal: write a variable or `abs(VARIABLE)`")));
        }
        Ok(Signal::Var(name.split_whitespace().collect()))
    }
}

fn describe(t: &Token) -> String {
    match t {
        Token::Name(n) => format!("`{n}`"),
        Token::Number(x) => format!("the number {x}"),
        Token::Open => "`(`".into(),
        Token::Close => "`)`".into(),
        Token::Comma => "`,`".into(),
        Token::End => "the end".into(),
    }
}

impl Metric {
    /// Parses `max(EXPR)`, `min`, `mean`, `rms`, `argmax`, `argmin` (each
    /// with an optional window `, T`), `final(EXPR)` and
    /// `amplitude(EXPR, T)`, where EXPR is a variable or `abs(VARIABLE)`.
    pub fn parse(text: &str) -> Result<Metric, Error> {
        let mut p = Parser { text, pos: 0 };
        let (at, t) = p.next()?;
        let Token::Name(f) = t else {
            return Err(p.error(at, &format!("expected a function such as `max`, found {}", describe(&t))));
        };
        let Some(statistic) = STATISTICS.iter().find(|(n, _)| *n == f).map(|(_, s)| *s) else {
            let hint = did_you_mean(f, STATISTICS.iter().map(|(n, _)| *n))
                .map(|b| format!("; did you mean `{b}`?"))
                .unwrap_or_default();
            let all: Vec<&str> = STATISTICS.iter().map(|(n, _)| *n).collect();
            return Err(p.error(at, &format!("unknown function `{f}`{hint} (the functions are {})", all.join(", "))));
        };
        p.expect(Token::Open, &format!("`(` after `{f}`"))?;
        let signal = p.signal()?;
        let (at, t) = p.next()?;
        let window = match t {
            Token::Close => None,
            Token::Comma => {
                let (at, t) = p.next()?;
                let Token::Number(x) = t else {
                    return Err(p.error(at, &format!("expected the window in seconds, found {}", describe(&t))));
                };
                if x <= 0.0 {
                    return Err(p.error(at, &format!("the window must be a positive number of seconds, not {x}")));
                }
                p.expect(Token::Close, "`)`")?;
                Some(x)
            }
            t => {
                return Err(p.error(at, &format!("expected `)` or `, T` (a window in seconds), found {}", describe(&t))))
            }
        };
        let (at, t) = p.next()?;
        if t != Token::End {
            return Err(p.error(at, &format!("unexpected {} after the metric", describe(&t))));
        }
        match (statistic, window) {
            (Statistic::Amplitude, None) => Err(p.error(
                0,
                "`amplitude` needs a window: `amplitude(VARIABLE, T)` is (max − min)/2 over the last T seconds",
            )),
            (Statistic::Final, Some(_)) => {
                Err(p.error(0, "`final` takes no window: it is the value at the end of the run"))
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

/// The outcome of one run: its parameter values, its metrics (NaN when the
/// run failed) and the error when it failed.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub parameters: Vec<f64>,
    pub metrics: Vec<f64>,
    pub error: Option<String>,
    /// The run's warnings (`W0502: …`): its metrics may be inaccurate.
    pub warnings: Vec<String>,
}

/// The result of a sweep: the parameters' names, the metrics' texts and
/// one row per grid point, in grid order.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    pub parameters: Vec<String>,
    pub metrics: Vec<String>,
    pub rows: Vec<Row>,
    /// How many runs the grid has: more than `rows` if the sweep was
    /// cancelled (its experiment's token), which keeps the runs that had
    /// finished.
    pub runs: usize,
}

impl Table {
    /// Did every run of the grid finish (not cancelled)?
    pub fn is_complete(&self) -> bool {
        self.rows.len() == self.runs
    }

    /// How many runs failed.
    pub fn failures(&self) -> usize {
        self.rows.iter().filter(|r| r.error.is_some()).count()
    }

    /// CSV: a header `<parameters>,<metrics>,error`, one row per run
    /// (fields with commas or quotes quoted; NaN for a failed run's
    /// metrics, the error text in the last column, empty when it succeeded).
    pub fn to_csv(&self) -> String {
        let mut out = String::new();
        let header: Vec<String> =
            self.parameters.iter().chain(&self.metrics).map(|s| csv_field(s)).chain(["error".to_string()]).collect();
        out.push_str(&header.join(","));
        out.push('\n');
        for r in &self.rows {
            let mut fields: Vec<String> =
                r.parameters.iter().chain(&r.metrics).map(|x| crate::simulate::shortest(*x)).collect();
            fields.push(r.error.as_deref().map(csv_field).unwrap_or_default());
            out.push_str(&fields.join(","));
            out.push('\n');
        }
        out
    }

    /// JSON: `{"model", "parameters": [names], "metrics": [texts], "rows":
    /// [{"parameters": [values], "metrics": [values or null], "error":
    /// null or text}]}`.
    pub fn to_json(&self, model: &str) -> serde_json::Value {
        let num = |x: &f64| if x.is_finite() { serde_json::json!(x) } else { serde_json::Value::Null };
        let rows: Vec<serde_json::Value> = self
            .rows
            .iter()
            .map(|r| {
                serde_json::json!({
                    "parameters": r.parameters.iter().map(num).collect::<Vec<_>>(),
                    "metrics": r.metrics.iter().map(num).collect::<Vec<_>>(),
                    "error": r.error,
                })
            })
            .collect();
        serde_json::json!({ "model": model, "parameters": self.parameters, "metrics": self.metrics, "rows": rows })
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The column of a metric on `time`, which every run has.
const TIME: usize = usize::MAX;

/// Compiles the model again with compile-time overrides (`NAME=VALUE`, the
/// structural parameters of one grid point), for a sweep over structural
/// parameters; the caller adds whatever else it compiled with.
pub type Recompile<'r> = dyn Fn(&[String]) -> Result<Compiled, String> + Sync + 'r;

/// What one grid parameter changes.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Axis {
    /// A parameter or a start value, at run time.
    RunTime(Setting),
    /// A structural parameter: the model is compiled again.
    Structural,
}

/// The models compiled for the structural parameters' values seen so far
/// (by their bits), each compiled once by whichever worker needs it first.
type Recompiled = Mutex<rustc_hash::FxHashMap<Vec<u64>, std::sync::Arc<std::sync::OnceLock<Result<Compiled, String>>>>>;

/// A checked sweep, ready to run.
pub struct Sweep<'c> {
    compiled: &'c Compiled,
    experiment: Experiment,
    grid: Grid,
    /// What each grid parameter changes.
    axes: Vec<Axis>,
    recompile: Option<&'c Recompile<'c>>,
    recompiled: Recompiled,
    metrics: Vec<Metric>,
    /// The variable each metric reads, as an index into `variables`
    /// ([`TIME`] for `time`).
    columns: Vec<usize>,
    variables: Vec<String>,
    /// A lowered simulator kept between runs (the one `new` lowered to
    /// find the recordable variables, at first).
    spare: Mutex<Option<Simulator<'c>>>,
}

/// A worker's simulator, put back in its thread's slot when rayon's job
/// ends, so that each thread lowers the model once.
struct Lease<'a, 'c> {
    slot: Option<&'a Mutex<Option<Simulator<'c>>>>,
    sim: Option<Simulator<'c>>,
}

impl Drop for Lease<'_, '_> {
    fn drop(&mut self) {
        if let (Some(slot), Some(sim)) = (self.slot, self.sim.take()) {
            if let Ok(mut s) = slot.lock() {
                *s = Some(sim);
            }
        }
    }
}

impl<'c> Sweep<'c> {
    /// Checks the sweep: every grid parameter can change at run time and is
    /// not also in `experiment.parameters`, every metric's variable is
    /// recorded by a simulation, every window fits in the run.
    pub fn new(
        compiled: &'c Compiled,
        experiment: Experiment,
        grid: Grid,
        metrics: Vec<Metric>,
    ) -> Result<Sweep<'c>, Error> {
        Sweep::build(compiled, experiment, grid, metrics, None)
    }

    /// As [`Sweep::new`], and structural parameters may be swept too: for
    /// each combination of their values, `recompile` compiles the model
    /// once (in the worker that needs it first), and the runs of that
    /// combination use it. The other settings are resolved by name in each
    /// model so compiled.
    pub fn with_recompile(
        compiled: &'c Compiled,
        experiment: Experiment,
        grid: Grid,
        metrics: Vec<Metric>,
        recompile: &'c Recompile<'c>,
    ) -> Result<Sweep<'c>, Error> {
        Sweep::build(compiled, experiment, grid, metrics, Some(recompile))
    }

    fn build(
        compiled: &'c Compiled,
        mut experiment: Experiment,
        grid: Grid,
        metrics: Vec<Metric>,
        recompile: Option<&'c Recompile<'c>>,
    ) -> Result<Sweep<'c>, Error> {
        let model = &compiled.model;
        let names = || model.variables.iter().map(|v| v.name.as_str());
        let parameter_names = || {
            model
                .variables
                .iter()
                .filter(|v| v.variability == Variability::Parameter && !v.structural)
                .map(|v| v.name.as_str())
        };
        let mut axes = Vec::new();
        for p in &grid.parameters {
            let structural = model
                .variables
                .iter()
                .any(|v| v.name == p.name && v.variability == Variability::Parameter && v.structural);
            if structural && recompile.is_some() {
                axes.push(Axis::Structural);
                continue;
            }
            let id = crate::parameters::setting(model, &compiled.system, &p.name).map_err(|e| {
                let e = match e {
                    NotASetting::Start(e) => {
                        let why = format!("the start value of `{}`: {e}", p.name.trim_end_matches(".start"));
                        return SweepError::Parameter { name: p.name.clone(), why };
                    }
                    NotASetting::Parameter(e) => e,
                };
                let what = match e {
                    NotSettable::Unknown => {
                        let hint = did_you_mean(&p.name, parameter_names()).map(|b| format!("; did you mean `{b}`?")).unwrap_or_default();
                        format!("the model has no parameter `{}`{hint}", p.name)
                    }
                    NotSettable::NotAParameter => format!("`{}` is not a parameter (a sweep varies parameters)", p.name),
                    NotSettable::Constant => format!("`{}` is a constant; it cannot be swept", p.name),
                    NotSettable::Structural => format!(
                        "`{}` is a structural (or final) parameter: its value shaped the compiled model (`Sweep::with_recompile` compiles it again per value)",
                        p.name
                    ),
                };
                SweepError::Parameter { name: p.name.clone(), why: what }
            })?;
            let also_set = match id {
                Setting::Parameter(v) => experiment.parameters.iter().any(|(w, _)| *w == v),
                Setting::Start(v, _) => experiment.starts.iter().any(|(w, _)| *w == v),
            };
            if also_set {
                let why = "the parameter is also set (--set); give it once".to_string();
                return Err(SweepError::Parameter { name: p.name.clone(), why }.into());
            }
            if let Setting::Parameter(v) = id {
                for x in &p.values {
                    crate::parameters::check_value(model, v, *x)
                        .map_err(|e| SweepError::Parameter { name: p.name.clone(), why: e.to_string() })?;
                }
            }
            axes.push(Axis::RunTime(id));
        }
        if metrics.is_empty() {
            return Err(SweepError::NoMetrics.into());
        }
        // The variables a run can record: every variable that is not a parameter.
        let simulator = compiled.simulator();
        let recordable: rustc_hash::FxHashSet<&str> = simulator.variable_names().collect();
        let span = experiment.stop - experiment.start;
        let mut variables: Vec<String> = Vec::new();
        let mut columns = Vec::new();
        for m in &metrics {
            let v = m.signal.variable();
            if v == "time" {
                columns.push(TIME);
                continue;
            }
            if !recordable.contains(v) {
                let why = if names().any(|n| n == v) {
                    format!("`{v}` is a parameter or constant, not a variable that changes in time")
                } else {
                    let hint = did_you_mean(v, recordable.iter().copied())
                        .map(|b| format!("; did you mean `{b}`?"))
                        .unwrap_or_default();
                    format!("the model has no variable `{v}`{hint}")
                };
                return Err(SweepError::Metric { metric: m.to_string(), why }.into());
            }
            if let Some(w) = m.window {
                if w > span * (1.0 + 1e-12) {
                    let why = format!(
                        "the window of {w} s is longer than the run ({} to {} s)",
                        experiment.start, experiment.stop
                    );
                    return Err(SweepError::Metric { metric: m.to_string(), why }.into());
                }
            }
            let k = match variables.iter().position(|x| x == v) {
                Some(k) => k,
                None => {
                    variables.push(v.to_string());
                    variables.len() - 1
                }
            };
            columns.push(k);
        }
        experiment.variables = Some(variables.clone());
        let recompiled = Mutex::new(rustc_hash::FxHashMap::default());
        Ok(Sweep {
            compiled,
            experiment,
            grid,
            axes,
            recompile,
            recompiled,
            metrics,
            columns,
            variables,
            spare: Mutex::new(Some(simulator)),
        })
    }

    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    pub fn metrics(&self) -> &[Metric] {
        &self.metrics
    }

    /// Runs grid point `i` with `simulator` (lowered from the same model).
    /// A panic inside the run (a bug) becomes that run's error, and the
    /// simulator is lowered again.
    pub fn run_point(&self, simulator: &mut Simulator<'c>, i: usize) -> Row {
        let parameters = self.grid.point(i);
        if self.axes.contains(&Axis::Structural) {
            return self.run_recompiled(parameters);
        }
        let mut exp = self.experiment.clone();
        let settings: Vec<(Setting, f64)> = self
            .axes
            .iter()
            .zip(&parameters)
            .filter_map(|(a, x)| if let Axis::RunTime(s) = a { Some((*s, *x)) } else { None })
            .collect();
        let (values, starts) = crate::parameters::split(&settings);
        exp.parameters.extend(values);
        exp.starts.extend(starts);
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| simulator.run(&exp, &mut |_| {})));
        let outcome = match outcome {
            Ok(o) => o,
            Err(panic) => {
                *simulator = self.compiled.simulator();
                let what = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()));
                let error = format!("internal error in the simulation (a bug in vibc): {}", what.unwrap_or_default());
                return Row {
                    parameters,
                    metrics: vec![f64::NAN; self.metrics.len()],
                    error: Some(error),
                    warnings: Vec::new(),
                };
            }
        };
        self.row(parameters, outcome)
    }

    /// A run's row: its metrics, or its error.
    fn row(
        &self,
        parameters: Vec<f64>,
        outcome: Result<crate::simulate::Results, Box<crate::simulate::Failure>>,
    ) -> Row {
        match outcome {
            Ok(r) => {
                let cols: Vec<Vec<f64>> = self.variables.iter().map(|v| r.column(v).unwrap_or_default()).collect();
                let metrics = self
                    .metrics
                    .iter()
                    .zip(&self.columns)
                    .map(|(m, k)| m.evaluate(&r.times, if *k == TIME { &r.times } else { &cols[*k] }))
                    .collect();
                // A variable outside its bounds makes the run's metrics
                // meaningless: that row's error.
                if let Some(w) = r.warnings.iter().find(|w| w.code == crate::report::BOUND_WARNING) {
                    return Row {
                        parameters,
                        metrics: vec![f64::NAN; self.metrics.len()],
                        error: Some(crate::report::one_line(w)),
                        warnings: Vec::new(),
                    };
                }
                let warnings = r.warnings.iter().map(crate::report::one_line).collect();
                Row { parameters, metrics, error: None, warnings }
            }
            Err(f) => Row {
                parameters,
                metrics: vec![f64::NAN; self.metrics.len()],
                error: Some(f.to_string()),
                warnings: Vec::new(),
            },
        }
    }

    /// A grid point with structural parameters: the model compiled for
    /// their values (once per combination), the other settings and the
    /// base experiment's resolved by name in it, one run.
    fn run_recompiled(&self, parameters: Vec<f64>) -> Row {
        let failed = |error: String, parameters: Vec<f64>| Row {
            parameters,
            metrics: vec![f64::NAN; self.metrics.len()],
            error: Some(error),
            warnings: Vec::new(),
        };
        let Some(recompile) = self.recompile else {
            return failed("a structural parameter needs the model compiled again".into(), parameters);
        };
        let mut key = Vec::new();
        let mut overrides = Vec::new();
        for ((p, axis), x) in self.grid.parameters.iter().zip(&self.axes).zip(&parameters) {
            if *axis == Axis::Structural {
                key.push(x.to_bits());
                overrides.push(format!("{}={}", p.name, fmt_override(*x)));
            }
        }
        let cell = match self.recompiled.lock() {
            Ok(mut map) => map.entry(key).or_default().clone(),
            Err(_) => return failed("internal error: the compiled models' cache is poisoned".into(), parameters),
        };
        let compiled = match cell.get_or_init(|| recompile(&overrides)) {
            Ok(c) => c,
            Err(e) => return failed(format!("compiling with {}: {e}", overrides.join(", ")), parameters),
        };
        let exp = match self.experiment_for(compiled, &parameters) {
            Ok(e) => e,
            Err(e) => return failed(e.to_string(), parameters),
        };
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| compiled.simulate(&exp)));
        match outcome {
            Ok(outcome) => self.row(parameters, outcome),
            Err(_) => failed("internal error in the simulation (a bug in vibc)".into(), parameters),
        }
    }

    /// The experiment of a grid point in a model compiled again: the base
    /// experiment's parameter and start values and the grid's run-time
    /// settings, by name.
    fn experiment_for(&self, compiled: &Compiled, point: &[f64]) -> Result<Experiment, Error> {
        let base = &self.compiled.model;
        let mut exp = self.experiment.clone();
        let by_name = |v: VarId| base.var(v).name.clone();
        let mut settings: Vec<(String, f64)> =
            self.experiment.parameters.iter().map(|(v, x)| (by_name(*v), *x)).collect();
        settings.extend(self.experiment.starts.iter().map(|(v, x)| (format!("{}.start", by_name(*v)), *x)));
        for ((p, axis), x) in self.grid.parameters.iter().zip(&self.axes).zip(point) {
            if *axis != Axis::Structural {
                settings.push((p.name.clone(), *x));
            }
        }
        let mut resolved = Vec::new();
        for (name, x) in settings {
            let s = crate::parameters::setting(&compiled.model, &compiled.system, &name)
                .map_err(|e| SweepError::Recompiled { name: name.clone(), why: e.to_string() })?;
            resolved.push((s, x));
        }
        (exp.parameters, exp.starts) = crate::parameters::split(&resolved);
        Ok(exp)
    }

    /// Runs every grid point in the current rayon thread pool (each worker
    /// thread lowers its own [`Simulator`] once and reuses it), calling
    /// `progress()` after each run. The rows are in grid order.
    pub fn run(&self, progress: &(dyn Fn() + Sync)) -> Table {
        let slots: Vec<Mutex<Option<Simulator<'c>>>> =
            (0..rayon::current_num_threads().max(1)).map(|_| Mutex::new(None)).collect();
        if let (Ok(mut spare), Ok(mut first)) = (self.spare.lock(), slots[0].lock()) {
            *first = spare.take();
        }
        let rows = (0..self.grid.len())
            .into_par_iter()
            .map_init(
                || {
                    let slot = rayon::current_thread_index().and_then(|i| slots.get(i));
                    let sim = slot.and_then(|s| s.lock().ok().and_then(|mut s| s.take()));
                    Lease { slot, sim }
                },
                |lease, i| {
                    if self.cancelled() {
                        return None;
                    }
                    let sim = lease.sim.get_or_insert_with(|| self.compiled.simulator());
                    let row = self.run_point(sim, i);
                    progress();
                    self.kept(row)
                },
            )
            .collect::<Vec<Option<Row>>>()
            .into_iter()
            .flatten()
            .collect();
        if let Some(sim) = slots.into_iter().find_map(|s| s.into_inner().ok().flatten()) {
            if let Ok(mut spare) = self.spare.lock() {
                *spare = Some(sim);
            }
        }
        self.table(rows)
    }

    /// Runs every grid point one after the other on this thread, with one
    /// simulator.
    pub fn run_sequential(&self) -> Table {
        let spare = self.spare.lock().ok().and_then(|mut s| s.take());
        let mut sim = spare.unwrap_or_else(|| self.compiled.simulator());
        let rows = (0..self.grid.len())
            .take_while(|_| !self.cancelled())
            .filter_map(|i| self.kept(self.run_point(&mut sim, i)))
            .collect();
        if let Ok(mut spare) = self.spare.lock() {
            *spare = Some(sim);
        }
        self.table(rows)
    }

    fn table(&self, rows: Vec<Row>) -> Table {
        Table {
            parameters: self.grid.names(),
            metrics: self.metrics.iter().map(|m| m.to_string()).collect(),
            rows,
            runs: self.grid.len(),
        }
    }

    /// Has the sweep been asked to stop (its experiment's token)?
    fn cancelled(&self) -> bool {
        self.experiment.cancel.as_ref().is_some_and(|c| c.is_cancelled())
    }

    /// A row to keep: once the sweep is cancelled, a run that failed may
    /// have been stopped by it, and is left out with those never started.
    fn kept(&self, row: Row) -> Option<Row> {
        (row.error.is_none() || !self.cancelled()).then_some(row)
    }
}

/// A structural parameter's value as a compile-time override: whole numbers
/// without a decimal point (an Integer parameter takes no `3.0`).
fn fmt_override(x: f64) -> String {
    if x.fract() == 0.0 && x.abs() < 1e15 {
        format!("{}", x as i64)
    } else {
        format!("{x:?}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE1: &str = include_str!("../../examples/spring_mass_damper.vib");

    fn example1() -> Compiled {
        Compiled::from_source("spring_mass_damper.vib", EXAMPLE1).expect("Example 1 compiles")
    }

    /// The steady-state amplitude of m x'' + c x' + k x = F0 cos(ω t),
    /// derived here: with x = X cos(ω t − θ), the complex amplitude is
    /// F0 / (k − m ω² + i c ω), so X = F0 / √((k − m ω²)² + (c ω)²).
    fn closed_form_amplitude(m: f64, c: f64, k: f64, f0: f64, w: f64) -> f64 {
        f0 / ((k - m * w * w).powi(2) + (c * w).powi(2)).sqrt()
    }

    /// A structural parameter (the array size n) swept with a run-time one
    /// (k): each n is compiled once, and x_i' = −k i x_i, x_i(0) = 1 gives
    /// final(total) = Σ_{i=1..n} e^(−k i T), derived here. A value the
    /// compiler refuses (n = −1) is that row's error, and the sweep goes on.
    #[test]
    fn structural_parameters_are_swept_by_compiling_again() {
        let src = "model P\n  parameter Integer n = 1;\n  parameter Real k = 1;\n  Real x[n](each start = 1, each fixed = true);\n  Real total = sum(x);\nequation\n  for i in 1:n loop\n    der(x[i]) = -k*i*x[i];\n  end for;\n  annotation(experiment(StopTime = 0.5, Tolerance = 1e-9));\nend P;\n";
        let compiled = Compiled::from_source("p.vib", src).unwrap();
        let compiles = std::sync::atomic::AtomicUsize::new(0);
        let recompile = |overrides: &[String]| {
            compiles.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            Compiled::from_source_with(
                "p.vib",
                src,
                &vib_compiler::Options { model: None, overrides: overrides.to_vec() },
            )
            .map_err(|e| e.to_string())
        };
        let grid = Grid::parse(&["n=1,2,3,-1".to_string(), "k=1,2".to_string()]).unwrap();
        let sweep = Sweep::with_recompile(
            &compiled,
            compiled.experiment(),
            grid,
            vec![Metric::parse("final(total)").unwrap()],
            &recompile,
        )
        .unwrap();
        let table = sweep.run(&|| {});
        assert_eq!(compiles.load(std::sync::atomic::Ordering::SeqCst), 4, "once per value of n");
        for row in &table.rows {
            let (n, k) = (row.parameters[0], row.parameters[1]);
            if n < 0.0 {
                assert!(row.error.as_deref().is_some_and(|e| e.contains("compiling with n=-1")), "{:?}", row.error);
                continue;
            }
            let exact: f64 = (1..=n as usize).map(|i| (-k * i as f64 * 0.5).exp()).sum();
            assert!(row.error.is_none(), "{:?}", row.error);
            assert!((row.metrics[0] - exact).abs() < 1e-7, "n = {n}, k = {k}: {} against {exact}", row.metrics[0]);
        }
        // Without a way to compile again, a structural parameter is refused.
        let grid = Grid::parse(&["n=1,2".to_string()]).unwrap();
        let refused = Sweep::new(&compiled, compiled.experiment(), grid, vec![Metric::parse("final(total)").unwrap()])
            .err()
            .unwrap()
            .to_string();
        assert!(refused.contains("structural"), "{refused}");
    }

    #[test]
    fn sweep_example1_amplitude_matches_the_closed_form() {
        let compiled = example1();
        let mut exp = compiled.experiment();
        exp.solver.rtol = 1e-8;
        exp.solver.atol = 1e-10;
        // Drive frequencies in Hz, below, at and above resonance (ω_n = 10 rad/s = 1.59 Hz).
        let freqs = [0.5, 1.0, 10.0 / (2.0 * std::f64::consts::PI), 2.0, 3.0];
        let list = freqs.iter().map(|f| f.to_string()).collect::<Vec<_>>().join(",");
        let grid = Grid::parse(&[format!("source.f={list}")]).unwrap();
        let metrics =
            vec![Metric::parse("amplitude(mass.s, 3)").unwrap(), Metric::parse("max(abs(mass.s), 3)").unwrap()];
        let sweep = Sweep::new(&compiled, exp, grid, metrics).unwrap();
        let table = sweep.run(&|| {});
        assert_eq!(table.parameters, ["source.f"]);
        assert_eq!(table.metrics, ["amplitude(mass.s, 3)", "max(abs(mass.s), 3)"]);
        assert_eq!(table.rows.len(), freqs.len());
        for (row, f) in table.rows.iter().zip(freqs) {
            assert_eq!(row.parameters, [f]);
            assert!(row.error.is_none(), "{:?}", row.error);
            let x = closed_form_amplitude(10.0, 100.0, 1000.0, 100.0, 2.0 * std::f64::consts::PI * f);
            // The transient decays as e^(−ζ ω_n t) = e^(−5 t): gone by t = 7.
            for (k, got) in row.metrics.iter().enumerate() {
                let rel = (got - x).abs() / x;
                assert!(rel < 2e-6, "f = {f} Hz, metric {k}: {got} against X = {x} (relative error {rel:e})");
            }
        }
        // At ω = 8.16 rad/s, the seed's steady-state amplitude 0.1134089965 m.
        assert!((closed_form_amplitude(10.0, 100.0, 1000.0, 100.0, 8.16) - 0.1134089965).abs() < 1e-9);
    }

    /// The seed's Example 2 (spring pendulum) driven gently: the swept
    /// steady-state amplitude of the nonlinear multibody model against the
    /// small-angle closed form, and its peak at ω_n √(1 − 2ζ²).
    #[test]
    fn sweep_example2_resonance_of_the_spring_pendulum() {
        let compiled =
            Compiled::from_source("spring_pendulum.vib", include_str!("../../examples/spring_pendulum.vib")).unwrap();
        let mut exp = compiled.experiment();
        exp.stop = 25.0;
        exp.interval = 0.01;
        // M(t) = M0 cos(ω t) with M0 = 0.1 N·m: about 1° of swing, where
        // sin θ ≈ θ to 5·10⁻⁵.
        let m0 = 0.1;
        exp.parameters.push((compiled.parameter("source.amplitude").unwrap(), m0));
        // Small angles, derived here: the point mass m at l, the
        // spring-damper (k, c) horizontal at l/2, gravity:
        // m l² θ'' + c (l/2)² θ' + (k (l/2)² + m g l) θ = M0 cos ω t.
        let (m, l, k, c, g) = (2.0f64, 0.5f64, 20.0f64, 20.0f64, 9.80665f64);
        let inertia = m * l * l;
        let damping = c * l * l / 4.0;
        let stiffness = k * l * l / 4.0 + m * g * l;
        let amplitude = |w: f64| m0 / ((stiffness - inertia * w * w).powi(2) + (damping * w).powi(2)).sqrt();
        let wn = (stiffness / inertia).sqrt();
        let zeta = damping / (2.0 * (stiffness * inertia).sqrt());
        let w_peak = wn * (1.0 - 2.0 * zeta * zeta).sqrt();
        assert!((w_peak - 4.358).abs() < 2e-3, "the README's 4.358 rad/s: {w_peak}");
        // ω from 3.6 to 5.2 rad/s in steps of 0.1, as drive frequencies in Hz.
        let omegas: Vec<f64> = (0..17).map(|i| 3.6 + 0.1 * i as f64).collect();
        let list = omegas.iter().map(|w| (w / (2.0 * std::f64::consts::PI)).to_string()).collect::<Vec<_>>().join(",");
        let grid = Grid::parse(&[format!("source.f={list}")]).unwrap();
        // The transient decays as e^(−ζ ω_n t) = e^(−1.25 t): gone by t = 20.
        let sweep =
            Sweep::new(&compiled, exp, grid, vec![Metric::parse("amplitude(revolute.phi, 5)").unwrap()]).unwrap();
        let table = sweep.run(&|| {});
        let got: Vec<f64> = table.rows.iter().map(|r| r.metrics[0]).collect();
        for (w, x) in omegas.iter().zip(&got) {
            let rel = (x - amplitude(*w)).abs() / amplitude(*w);
            assert!(rel < 1e-3, "ω = {w}: amplitude {x} against the small-angle {} (relative {rel:e})", amplitude(*w));
        }
        // The resonance from the sweep: the parabola through the largest
        // amplitude and its neighbours.
        let top = (1..got.len() - 1).max_by(|a, b| got[*a].total_cmp(&got[*b])).unwrap();
        let (y0, y1, y2) = (got[top - 1], got[top], got[top + 1]);
        let w_sweep = omegas[top] + 0.1 * 0.5 * (y0 - y2) / (y0 - 2.0 * y1 + y2);
        assert!(
            (w_sweep - w_peak).abs() < 2e-3,
            "the swept resonance at {w_sweep} rad/s, the closed form's at {w_peak}"
        );
    }

    #[test]
    fn sweep_parallel_equals_sequential_and_keeps_grid_order() {
        let compiled = example1();
        let grid = Grid::parse(&["source.f=0.2:2.8:7", "springDamper.d=50,100"]).unwrap();
        let metrics = [
            "max(mass.s)",
            "argmax(mass.s)",
            "min(mass.v)",
            "argmin(mass.v)",
            "mean(mass.s)",
            "rms(mass.s, 2)",
            "final(mass.v)",
        ];
        let metrics: Vec<Metric> = metrics.iter().map(|m| Metric::parse(m).unwrap()).collect();
        let sweep = Sweep::new(&compiled, compiled.experiment(), grid.clone(), metrics).unwrap();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let count = std::sync::atomic::AtomicUsize::new(0);
        let progress = || {
            count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        };
        let a = one.install(|| sweep.run(&progress));
        let b = two.install(|| sweep.run(&progress));
        let c = sweep.run_sequential();
        assert_eq!(count.load(std::sync::atomic::Ordering::Relaxed), 28, "progress after every run");
        let bits = |t: &Table| {
            t.rows.iter().map(|r| r.metrics.iter().map(|x| x.to_bits()).collect::<Vec<_>>()).collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(bits(&a), bits(&c));
        // Grid order: the first parameter varies slowest.
        for (i, r) in b.rows.iter().enumerate() {
            let f = 0.2 + (2.8 - 0.2) * (i / 2) as f64 / 6.0;
            assert!(
                (r.parameters[0] - f).abs() < 1e-12 && r.parameters[1] == [50.0, 100.0][i % 2],
                "row {i}: {:?}",
                r.parameters
            );
            assert!(r.error.is_none() && r.metrics.iter().all(|x| x.is_finite()));
        }
        // Less damping, more motion, at every frequency.
        for pair in b.rows.chunks(2) {
            assert!(pair[0].metrics[0] > pair[1].metrics[0]);
        }
    }

    #[test]
    fn sweep_grid_parsing() {
        let p = Parameter::parse("source.f=0.1:3:30").unwrap();
        assert_eq!(p.name, "source.f");
        assert_eq!(p.values.len(), 30);
        assert_eq!((p.values[0], p.values[29]), (0.1, 3.0));
        assert!((p.values[1] - 0.2).abs() < 1e-12);
        let p = Parameter::parse("f=0.1:3:59").unwrap();
        assert_eq!((p.values[21], p.values[21].to_string()), (1.15, "1.15".to_string()));
        assert!(p.values.windows(2).all(|w| (w[1] - w[0] - 0.05).abs() < 1e-14));
        assert_eq!(Parameter::parse("k = 1, 2.5 ,-3e2").unwrap().values, [1.0, 2.5, -300.0]);
        assert_eq!(Parameter::parse("k=4").unwrap().values, [4.0]);
        assert_eq!(Parameter::parse("sd[3].c=1,2").unwrap().name, "sd[3].c");
        assert_eq!(Parameter::parse("k=2:5:1").unwrap().values, [2.0]);
        assert_eq!(Parameter::parse("k=3:1:3").unwrap().values, [3.0, 2.0, 1.0]);
        assert_eq!(Parameter::parse("w=1:1000:4:log").unwrap().values, [1.0, 10.0, 100.0, 1000.0]);
        assert_eq!(
            Parameter::parse("w=0.1:10:5: log ").unwrap().values,
            [0.1, 0.316227766016838, 1.0, 3.16227766016838, 10.0]
        );
        assert_eq!(Parameter::parse("w=1:2:3:lin").unwrap().values, [1.0, 1.5, 2.0]);
        for (bad, says) in [
            ("k", "no `=`"),
            ("=1:2:3", "not a parameter name"),
            ("k=", "no values"),
            ("k=1:2", "three parts"),
            ("k=1:2:3:4", "neither `log` nor `lin`"),
            ("k=1:2:3:log:5", "three parts"),
            ("k=0:2:3:log", "positive START and STOP"),
            ("k=-1:-2:3:log", "positive START and STOP"),
            ("k=1:2:0", "at least 1"),
            ("k=1:2:x", "whole number"),
            ("k=1:2:2.5", "whole number"),
            ("k=a:2:3", "start `a`"),
            ("k=1:inf:3", "stop `inf`"),
            ("k=1,,2", "value ``"),
            ("k=1,NaN", "value `NaN`"),
            ("2k=1", "not a parameter name"),
        ] {
            let e = Parameter::parse(bad).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("NAME=START:STOP:COUNT"), "{bad}: {e}");
        }
        let g = Grid::parse(&["a=1:3:3", "b=10,20"]).unwrap();
        assert_eq!(g.len(), 6);
        let points: Vec<Vec<f64>> = (0..6).map(|i| g.point(i)).collect();
        assert_eq!(points, [[1.0, 10.0], [1.0, 20.0], [2.0, 10.0], [2.0, 20.0], [3.0, 10.0], [3.0, 20.0]]);
        assert!(Grid::parse(&["a=1", "a=2"]).unwrap_err().to_string().contains("twice"));
        assert!(Grid::new(vec![Parameter { name: "a".into(), values: vec![] }])
            .unwrap_err()
            .to_string()
            .contains("no values"));
        assert!(Grid::parse::<&str>(&[]).unwrap_err().to_string().contains("at least one"));
        assert!(Grid::parse(&["a=0:1:10000", "b=0:1:10000"]).unwrap_err().to_string().contains("more than"));
    }

    #[test]
    fn sweep_metric_parsing() {
        let m = Metric::parse(" max ( abs( mass.s ) ) ").unwrap();
        assert_eq!(m, Metric { statistic: Statistic::Max, signal: Signal::Abs("mass.s".into()), window: None });
        assert_eq!(m.to_string(), "max(abs(mass.s))");
        let m = Metric::parse("amplitude(mass.s,2.5)").unwrap();
        assert_eq!(
            (m.statistic, m.window, m.to_string()),
            (Statistic::Amplitude, Some(2.5), "amplitude(mass.s, 2.5)".to_string())
        );
        assert_eq!(Metric::parse("argmin(x_1, 1e-1)").unwrap().window, Some(0.1));
        assert_eq!(Metric::parse("final(abs)").unwrap().signal, Signal::Var("abs".into()));
        assert_eq!(Metric::parse("max(abs(m[2].s))").unwrap().signal, Signal::Abs("m[2].s".into()));
        assert_eq!(Metric::parse("rms(plate[1, 2].v)").unwrap().signal, Signal::Var("plate[1,2].v".into()));
        for (bad, says) in [
            ("", "expected a function"),
            ("maxx(mass.s)", "did you mean `max`"),
            ("peak(mass.s)", "unknown function `peak`"),
            ("max mass.s", "expected `(` after `max`"),
            ("max(mass.s", "expected `)` or `, T`"),
            ("max()", "expected a variable"),
            ("max(abs())", "inside `abs(...)`"),
            ("max(abs(x)", "expected `)`"),
            ("max(sin(x))", "not a signal"),
            ("max(x, 0)", "positive"),
            ("max(x, -2)", "positive"),
            ("max(x, y)", "window in seconds"),
            ("max(x) + 1", "unexpected `+`"),
            ("max(x, +)", "unexpected `+`"),
            ("max(x))", "after the metric"),
            ("amplitude(x)", "needs a window"),
            ("final(x, 2)", "no window"),
            ("max(x.)", "not a variable name"),
            ("max(x, 1e999)", "not a number"),
            ("max(x; 2)", "unexpected `;`"),
            ("max(ü)", "unexpected `ü`"),
            ("ümax(x)", "unexpected `ü`"),
            ("max(x, 1ü)", "unexpected `ü`"),
            ("max(m[1.s)", "unexpected `[`"),
            ("max(m[].s)", "unexpected `[`"),
        ] {
            let e = Metric::parse(bad).unwrap_err().to_string();
            assert!(e.contains(says), "{bad:?}: {e}");
            assert!(e.starts_with(&format!("--metric `{bad}`")), "{e}");
        }
    }

    /// No input makes the parsers panic: random strings over the characters
    /// that matter (and some that do not).
    #[test]
    fn sweep_parsers_never_panic() {
        let alphabet: Vec<char> = "maxbsfinlrtpud(),.:=[]0123456789eE+- _;ü→\"".chars().collect();
        let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as usize
        };
        for _ in 0..20_000 {
            let len = next() % 16;
            let text: String = (0..len).map(|_| alphabet[next() % alphabet.len()]).collect();
            for prefix in ["", "max(", "amplitude(m[1].s, ", "k="] {
                let t = format!("{prefix}{text}");
                let _ = Metric::parse(&t);
                let _ = Parameter::parse(&t);
            }
        }
    }

    /// The statistics on signals whose values are known exactly.
    #[test]
    fn sweep_metric_values() {
        // y = sin(t) sampled every 0.1 over [0, 10]: refined extremes are
        // near 1 and −1 at π/2 + 2kπ and 3π/2 + 2kπ.
        let t: Vec<f64> = (0..=100).map(|i| i as f64 * 0.1).collect();
        let y: Vec<f64> = t.iter().map(|t| t.sin()).collect();
        let eval = |m: &str| Metric::parse(m).unwrap().evaluate(&t, &y);
        let pi = std::f64::consts::PI;
        assert!((eval("max(y)") - 1.0).abs() < 1e-4, "{}", eval("max(y)"));
        assert!((eval("min(y)") + 1.0).abs() < 1e-4);
        // Two maxima of 1 (π/2 and 5π/2): the larger sample, sin(1.6) > sin(7.9), decides.
        assert!((eval("argmax(y)") - pi / 2.0).abs() < 1e-4, "{}", eval("argmax(y)"));
        assert!((eval("argmin(y)") - 1.5 * pi).abs() < 1e-4, "{}", eval("argmin(y)"));
        assert!((eval("argmax(y, 5)") - 2.5 * pi).abs() < 1e-4, "{}", eval("argmax(y, 5)"));
        assert!((eval("amplitude(y, 7)") - 1.0).abs() < 1e-4);
        assert!((eval("max(abs(y), 4)") - 1.0).abs() < 1e-4);
        // On [8, 10] |sin| is largest at the window's first sample.
        assert!((eval("max(abs(y), 2)") - 8f64.sin()).abs() < 1e-12);
        assert!((eval("min(abs(y))")).abs() < 1e-12, "|sin| is 0 at t = 0");
        assert_eq!(eval("final(y)"), 10f64.sin());
        // Mean of sin over [0, 10] is (1 − cos 10)/10; rms² is 1/2 − sin(20)/40.
        assert!((eval("mean(y)") - (1.0 - 10f64.cos()) / 10.0).abs() < 1e-3);
        assert!((eval("rms(y)") - (0.5 - 20f64.sin() / 40.0).sqrt()).abs() < 1e-3);
        // Over the last 1 s (t in [9, 10]) sin decreases from sin 9 to sin 10.
        assert!((eval("max(y, 1)") - 9f64.sin()).abs() < 1e-12);
        assert!((eval("argmin(y, 1)") - 10.0).abs() < 1e-12);
        assert!((eval("mean(y, 1)") - (9f64.cos() - 10f64.cos())).abs() < 1e-3);
        // A NaN sample poisons the extremes; no samples give NaN.
        let mut z = y.clone();
        z[50] = f64::NAN;
        assert!(Metric::parse("max(y)").unwrap().evaluate(&t, &z).is_nan());
        assert!(Metric::parse("max(y)").unwrap().evaluate(&[], &[]).is_nan());
    }

    #[test]
    fn sweep_errors_before_any_run() {
        let compiled = example1();
        let exp = compiled.experiment();
        let check = |params: &[&str], metrics: &[&str]| {
            let grid = Grid::parse(params).unwrap();
            let metrics = metrics.iter().map(|m| Metric::parse(m).unwrap()).collect();
            Sweep::new(&compiled, exp.clone(), grid, metrics).err().map(|e| e.to_string()).unwrap_or_default()
        };
        let e = check(&["source.ff=1,2"], &["max(mass.s)"]);
        assert!(e.contains("no parameter `source.ff`") && e.contains("did you mean `source.f`"), "{e}");
        let e = check(&["mass.s=1,2"], &["max(mass.s)"]);
        assert!(e.contains("`mass.s` is not a parameter"), "{e}");
        let e = check(&["source.f=1,2"], &["max(mass.ss)"]);
        assert!(
            e.contains("--metric `max(mass.ss)`")
                && e.contains("no variable `mass.ss`")
                && e.contains("did you mean `mass.s`"),
            "{e}"
        );
        let e = check(&["source.f=1,2"], &["max(mass.m)"]);
        assert!(e.contains("parameter or constant"), "{e}");
        let e = check(&["source.f=1,2"], &["amplitude(mass.s, 11)"]);
        assert!(e.contains("longer than the run"), "{e}");
        let e = check(&["source.f=1,2"], &[]);
        assert!(e.contains("at least one --metric"), "{e}");
        let mut set = exp.clone();
        set.parameters.push((compiled.parameter("source.f").unwrap(), 1.0));
        let grid = Grid::parse(&["source.f=1,2"]).unwrap();
        let e = Sweep::new(&compiled, set, grid, vec![Metric::parse("max(mass.s)").unwrap()])
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("also set"), "{e}");
        // A structural parameter: its value shaped the compiled model.
        let chain = Compiled::from_source("chain.vib", include_str!("../../examples/mass_chain.vib")).unwrap();
        let structural = chain
            .model
            .variables
            .iter()
            .find(|v| v.structural && v.variability == Variability::Parameter)
            .unwrap()
            .name
            .clone();
        let grid = Grid::parse(&[format!("{structural}=2,3")]).unwrap();
        let e = Sweep::new(&chain, chain.experiment(), grid, vec![Metric::parse("max(time)").unwrap()])
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains(&format!("--param {structural}")) && e.contains("structural") && e.contains("with_recompile"),
            "{e}"
        );
    }

    /// A run that fails in the middle of a sweep gives NaN metrics and its
    /// error; the runs around it are unaffected.
    #[test]
    fn sweep_a_failing_run_does_not_abort() {
        // x' = 1/(p − t): x = −ln(1 − t/p) for t < p; p = 0.5 makes the
        // derivative infinite inside the run, which IDA cannot pass.
        let src = "model Blow parameter Real p = 2; Real x(start = 0, fixed = true); \
                   equation der(x) = 1/(p - time); annotation(experiment(StopTime = 1)); end Blow;";
        let compiled = Compiled::from_source("blow.vib", src).unwrap();
        let grid = Grid::parse(&["p=2,3,0.5,4,5"]).unwrap();
        let metrics = vec![Metric::parse("final(x)").unwrap(), Metric::parse("final(time)").unwrap()];
        let sweep = Sweep::new(&compiled, compiled.experiment(), grid, metrics).unwrap();
        let table = sweep.run(&|| {});
        assert_eq!(table.rows.len(), 5);
        assert_eq!(table.failures(), 1);
        let bad = &table.rows[2];
        assert_eq!(bad.parameters, [0.5]);
        assert!(bad.metrics[0].is_nan());
        assert!(bad.error.as_deref().unwrap_or("").contains("IDA failed"), "{:?}", bad.error);
        for (i, p) in [(0, 2.0f64), (1, 3.0), (3, 4.0), (4, 5.0)] {
            let r = &table.rows[i];
            assert!(r.error.is_none());
            let exact = -(1.0 - 1.0 / p).ln();
            assert!((r.metrics[0] - exact).abs() < 1e-4, "p = {p}: {} against {exact}", r.metrics[0]);
            assert_eq!(r.metrics[1], 1.0, "the run reached the StopTime");
        }
        let csv = table.to_csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], "p,final(x),final(time),error");
        assert!(
            lines[3].starts_with("0.5,NaN,NaN,\"E0505: IDA failed")
                || lines[3].starts_with("0.5,NaN,NaN,E0505: IDA failed"),
            "{}",
            lines[3]
        );
        assert!(lines[1].starts_with("2,") && lines[1].ends_with(','));
        let json = table.to_json("Blow");
        assert_eq!(json["model"], "Blow");
        assert_eq!(json["rows"][2]["metrics"][0], serde_json::Value::Null);
        assert!(json["rows"][2]["error"].is_string() && json["rows"][1]["error"].is_null());
    }

    #[test]
    fn sweep_csv_quotes_metric_texts() {
        let t = Table {
            parameters: vec!["a".into()],
            metrics: vec!["amplitude(x, 2)".into()],
            rows: vec![Row { parameters: vec![1.0], metrics: vec![0.5], error: None, warnings: Vec::new() }],
            runs: 1,
        };
        assert_eq!(t.to_csv(), "a,\"amplitude(x, 2)\",error\n1,0.5,\n");
    }
}
