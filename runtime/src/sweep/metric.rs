//! Metrics: what a sweep keeps of each run, `STAT(SIGNAL[, T])`, parsed
//! and evaluated on a run's samples.
//!
//! In: a metric's text; later a run's times and its signal's values. Out:
//! a [`Metric`] (statistic, signal, window) and its value. Must not: look
//! at a model (whether the variable exists is [`super::Sweep::new`]'s
//! question).

use super::grid::{is_name, name_len};
use crate::error::{Error, SweepError};
use vib_compiler::diagnostic::did_you_mean;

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
