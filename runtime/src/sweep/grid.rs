//! The grid of a sweep: the swept parameters' values, parsed from
//! `--param` specs, and their Cartesian product.
//!
//! In: `NAME=START:STOP:COUNT[:log]` or `NAME=V1,V2,...` specs. Out:
//! [`Parameter`]s and the [`Grid`] of their points, in nested-loop order.
//! Must not: look at a model (whether a name can be swept is
//! [`super::Sweep::new`]'s question).

use crate::error::{Error, SweepError};
use vib_compiler::diagnostic::FileId;
use vib_compiler::syntax::ast::{ComponentRef, Expr, ExprKind, Subscript};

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
        let written: String = name.split_whitespace().collect();
        let Some(name) = parse_name(&written) else {
            return Err(bad(&format!("`{written}` is not a parameter name")));
        };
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

/// A variable's name as the flat model writes it (`mass.s`, `m[3].s`,
/// `plate[1,2].v`): a component reference of the modelling language whose
/// subscripts are whole numbers; `None` for any other reference.
pub(super) fn flat_name(r: &ComponentRef) -> Option<String> {
    let mut parts = Vec::new();
    for p in &r.parts {
        let mut part = p.ident.name.clone();
        if !p.subscripts.is_empty() {
            let subscripts = p
                .subscripts
                .iter()
                .map(|s| match s {
                    Subscript::Expr(Expr { kind: ExprKind::Number { value, integer: true }, .. }) => {
                        Some(format!("{value}"))
                    }
                    _ => None,
                })
                .collect::<Option<Vec<String>>>()?;
            part += &format!("[{}]", subscripts.join(","));
        }
        parts.push(part);
    }
    Some(parts.join("."))
}

/// `text`, all of it, as a variable's name (see [`flat_name`]), parsed by
/// the compiler's expression parser.
fn parse_name(text: &str) -> Option<String> {
    let e = vib_compiler::syntax::parse_expression(FileId(0), text, &mut Vec::new())?;
    match &e.kind {
        ExprKind::Ref(r) => flat_name(r),
        _ => None,
    }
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
            runs = runs
                .checked_mul(p.values.len())
                .filter(|n| *n <= MAX_RUNS)
                .ok_or(SweepError::TooManyPoints { max: MAX_RUNS })?;
        }
        Ok(Grid { parameters })
    }

    /// The grid of no parameters: one point, the experiment as it is (for
    /// a caller that sweeps the other parameters itself, a structural one
    /// by compiling again per value, as the Python package does).
    pub fn single() -> Grid {
        Grid { parameters: Vec::new() }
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
