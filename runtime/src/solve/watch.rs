//! What a run checks besides integrating: at the start, the parameter
//! values against their `min`/`max` and the asserts on parameters; at
//! every output point, that every value is finite, that variables with
//! `min`/`max` stay inside them, the asserts on variables, and how far
//! each state moved (for the small-motion warning at the end).
//!
//! In: the reduced system and flat model (once, [`Checks::new`]), then per
//! run the parameter values and, per output point, the recorded row and
//! IDA's y, y′. Out: [`RunError`]s (E0308 for parameters, E0501, E0503,
//! E0507) and warnings (W0502, W0503, W0506), each pointing at the
//! equation or declaration concerned ([`Places`]).
//!
//! Must not: change any value, or evaluate anything but the expressions
//! it was given (asserts on the tape's output program, parameter asserts
//! with the expression pool, once per run).

use crate::report::{self, name_list, Diagnostic, RunError};
use vib_compiler::diagnostic::Span;
use vib_compiler::fmt::fmt_num;
use vib_compiler::{
    ExprId, ExprPool, FlatModel, Origin, OriginKind, Output, ReducedSystem, Sym, Unknown, VarId, Variability,
};

/// An assert failed during the run.
pub const ASSERT_FAILED: &str = "E0507";

/// An equation's place in the model: its source, and the component whose
/// class wrote it (empty for the model's own equations and connections).
#[derive(Clone, Debug)]
pub(crate) struct Place {
    pub span: Span,
    pub component: std::sync::Arc<str>,
}

impl Place {
    fn of(origin: &Origin) -> Place {
        let component = match &origin.kind {
            OriginKind::Equation { component, .. } => component.clone(),
            _ => "".into(),
        };
        Place { span: origin.span, component }
    }

    /// `what`, and in which component (a library class's equation is
    /// shared by all its instances).
    pub(crate) fn label(&self, what: &str) -> String {
        if self.component.is_empty() {
            what.to_string()
        } else {
            format!("{what} (in `{}`)", self.component)
        }
    }
}

/// Where each unknown and each variable comes from in the model: the
/// equation that determines it (for "it became NaN here").
#[derive(Clone, Debug, Default)]
pub(crate) struct Places {
    /// Per IDA unknown (states, then algebraic): the equation solved for it
    /// (for a state, the equation of its derivative).
    pub unknowns: Vec<Option<Place>>,
    /// Per flat variable: the equation that defines it, if any.
    pub variables: Vec<Option<Place>>,
    /// Per residual of the integrator's system: its equation.
    pub rows: Vec<Place>,
    /// Per flat variable: its place in the evaluation order of the
    /// observed variables (`u32::MAX` for the others).
    pub rank: Vec<u32>,
}

impl Places {
    pub(crate) fn new(sys: &ReducedSystem) -> Places {
        let ns = sys.states.len();
        let mut unknowns = vec![None; ns + sys.algebraic.len()];
        for eq in &sys.equations {
            let col = match eq.solves {
                Unknown::StateDerivative(k) => k,
                Unknown::Algebraic(j) => ns + j,
            };
            if let Some(u) = unknowns.get_mut(col) {
                u.get_or_insert_with(|| Place::of(&eq.origin));
            }
        }
        let observed: rustc_hash::FxHashMap<Sym, &Origin> =
            sys.observed.iter().zip(&sys.observed_origins).map(|((s, _), o)| (*s, o)).collect();
        let direct = |i: usize, o: &Output| match o {
            Output::State(k) => unknowns.get(*k).cloned().flatten(),
            Output::Algebraic(j) => unknowns.get(ns + j).cloned().flatten(),
            Output::Observed(_) => observed.get(&Sym::new(VarId(i as u32))).map(|o| Place::of(o)),
            _ => None,
        };
        let variables = (0..sys.outputs.len())
            .map(|i| match &sys.outputs[i] {
                Output::Alias { of, .. } => sys.outputs.get(of.0 as usize).and_then(|o| direct(of.0 as usize, o)),
                o => direct(i, o),
            })
            .collect();
        let rows = sys.equations.iter().map(|e| Place::of(&e.origin)).collect();
        let mut rank = vec![u32::MAX; sys.outputs.len()];
        for (k, (s, _)) in sys.observed.iter().enumerate() {
            if let (0, Some(r)) = (s.order, rank.get_mut(s.var.0 as usize)) {
                *r = k as u32;
            }
        }
        Places { unknowns, variables, rows, rank }
    }
}

/// A variable with bounds, watched at the output points.
#[derive(Clone, Debug)]
pub(crate) struct Bounded {
    pub name: String,
    /// Its declaration, and that of its outermost component in the
    /// user's model (where the bounds may have been given).
    pub span: Span,
    pub user_span: Span,
    /// Its index among the simulator's recordable outputs.
    pub output: usize,
    pub min: Option<f64>,
    pub max: Option<f64>,
}

/// An assert on variables: its condition (wrapped in `noEvent`, so that
/// it is evaluated as it is, not held between events) and message.
#[derive(Clone, Debug)]
pub(crate) struct RunAssert {
    pub condition: ExprId,
    pub message: String,
    pub span: Span,
    /// `level = AssertionLevel.warning`: W0507 the first time it is false,
    /// and the run goes on.
    pub warning: bool,
}

/// A warning-level assert that became false (W0507).
pub const ASSERT_WARNING: &str = "W0507";

/// What is checked, prepared once per compiled model.
#[derive(Clone, Debug, Default)]
pub(crate) struct Checks {
    pub bounded: Vec<Bounded>,
    /// Asserts on variables (checked at the output points).
    pub asserts: Vec<RunAssert>,
    /// Asserts on parameters only (checked at the start of each run).
    pub parameter_asserts: Vec<RunAssert>,
}

impl Checks {
    /// `outputs`: the flat variable of each recordable output, in order.
    pub(crate) fn new(model: &FlatModel, sys: &mut ReducedSystem, outputs: &[VarId]) -> Checks {
        let mut checks = Checks::default();
        for (k, v) in outputs.iter().enumerate() {
            let var = model.var(*v);
            if var.min().is_some() || var.max().is_some() {
                checks.bounded.push(Bounded {
                    name: var.name.clone(),
                    span: var.span,
                    user_span: var.user_span,
                    output: k,
                    min: var.min(),
                    max: var.max(),
                });
            }
        }
        for a in &model.asserts {
            let Some(condition) = reduced_expr(model, sys, &a.condition) else { continue };
            let on_parameters = sys.pool.symbols(condition).iter().all(|s| s.order == 0 && is_parameter(model, s.var))
                && !sys.pool.contains_time(condition)
                && !sys.pool.contains_initial(condition);
            let message = a.message.clone();
            // A warning-level assert is watched at the output points even
            // on parameters: a warning does not stop the run at its start.
            if on_parameters && !a.warning {
                checks.parameter_asserts.push(RunAssert { condition, message, span: a.origin.span, warning: false });
            } else {
                let condition = sys.pool.call(vib_compiler::Func::NoEvent, vec![condition]);
                checks.asserts.push(RunAssert { condition, message, span: a.origin.span, warning: a.warning });
            }
        }
        checks
    }

    /// The run's parameter values against their bounds and the asserts on
    /// parameters: E0308, as `vibc check` reports for compiled values.
    pub(crate) fn parameters(
        &self,
        model: &FlatModel,
        pool: &ExprPool,
        value: &[f64],
        t0: f64,
    ) -> Result<(), RunError> {
        for (i, v) in model.variables.iter().enumerate() {
            if !matches!(v.variability, Variability::Parameter) {
                continue;
            }
            let x = value.get(i).copied().unwrap_or(f64::NAN);
            let below = v.min().is_some_and(|m| x < m);
            let above = v.max().is_some_and(|m| x > m);
            if below || above || (x.is_nan() && v.value.is_some_and(f64::is_finite)) {
                let (bound, lim) = if below { ("min", v.min()) } else { ("max", v.max()) };
                let what = if x.is_nan() {
                    format!("parameter `{}` is not a number for the values given", v.name)
                } else {
                    format!(
                        "parameter `{}` = {} violates {bound} = {}",
                        v.name,
                        fmt_num(x),
                        fmt_num(lim.unwrap_or(0.0))
                    )
                };
                return Err(RunError::new("E0308", t0, what)
                    .at(Some(v.user_span), "value out of range")
                    .also(v.span, "bounds declared here")
                    .hint(
                        "give a value within the bounds (set at run time, or computed from parameters set at run time)",
                    ));
            }
        }
        for a in &self.parameter_asserts {
            let ok = pool.eval(a.condition, &|s| value.get(s.var.0 as usize).copied().unwrap_or(f64::NAN), t0);
            if ok == 0.0 {
                return Err(RunError::new(
                    "E0308",
                    t0,
                    format!("assertion failed for the parameter values of this run: {}", a.message),
                )
                .at(Some(a.span), "this condition is false"));
            }
        }
        Ok(())
    }
}

fn is_parameter(model: &FlatModel, v: VarId) -> bool {
    matches!(model.var(v).variability, Variability::Parameter | Variability::Constant)
}

/// A flat expression in the reduced system's symbols: each variable
/// replaced by how the run computes it (a state, an algebraic unknown, an
/// observed expression, an alias of one); parameters stay loads.
pub(crate) fn reduced_expr(model: &FlatModel, sys: &mut ReducedSystem, e: &vib_compiler::FExpr) -> Option<ExprId> {
    let id = sys.pool.from_flat(e, &|_: Sym| false);
    let mut map = rustc_hash::FxHashMap::default();
    for s in sys.pool.symbols(id) {
        if s.order != 0 || is_parameter(model, s.var) {
            continue;
        }
        let by = output_expr(sys, s.var)?;
        map.insert(s, by);
    }
    Some(if map.is_empty() { id } else { sys.pool.substitute_map(id, &map) })
}

/// How the run computes variable `v`, as an expression.
fn output_expr(sys: &mut ReducedSystem, v: VarId) -> Option<ExprId> {
    let (sign, at, out) = match sys.outputs.get(v.0 as usize)?.clone() {
        Output::Alias { sign, of } => (sign, of, sys.outputs.get(of.0 as usize)?.clone()),
        o => (1.0, v, o),
    };
    let e = match out {
        Output::State(k) => sys.pool.sym(*sys.states.get(k)?),
        Output::Algebraic(j) => sys.pool.sym(*sys.algebraic.get(j)?),
        Output::Known(e) | Output::Observed(e) => e,
        Output::Held => sys.pool.var(at),
        Output::Parameter(_) | Output::Alias { .. } => return None,
    };
    if sign == 1.0 {
        return Some(e);
    }
    let s = sys.pool.constant(sign);
    Some(sys.pool.mul(s, e))
}

/// The first time a variable was outside its bounds, and the worst value.
#[derive(Clone, Debug)]
struct BoundHit {
    first: (f64, f64),
    worst: (f64, f64),
}

/// What one run has seen so far.
#[derive(Clone, Debug, Default)]
pub(crate) struct Watch {
    /// Per state: the smallest and largest value at the output points.
    range: Vec<(f64, f64)>,
    /// Per bounded variable (as in `Checks::bounded`).
    hits: Vec<Option<BoundHit>>,
    /// Output points whose algebraic part is IDA's interpolation (the
    /// consistent solve failed there): how many, and the first time.
    interpolated: (usize, f64),
    /// Per assert on variables (as in `Checks::asserts`): the first time
    /// a warning-level one was false.
    assert_false: Vec<Option<f64>>,
}

impl Watch {
    pub(crate) fn new(ns: usize, checks: &Checks) -> Watch {
        Watch {
            range: vec![(f64::INFINITY, f64::NEG_INFINITY); ns],
            hits: vec![None; checks.bounded.len()],
            interpolated: (0, f64::NAN),
            assert_false: vec![None; checks.asserts.len()],
        }
    }

    /// A warning-level assert (`k` in `Checks::asserts`) is false at `t`.
    pub(crate) fn assert_false(&mut self, k: usize, t: f64) {
        if let Some(slot @ None) = self.assert_false.get_mut(k) {
            *slot = Some(t);
        }
    }

    /// Records the states' values at an output point.
    pub(crate) fn states(&mut self, x: &[f64]) {
        for (r, v) in self.range.iter_mut().zip(x) {
            r.0 = r.0.min(*v);
            r.1 = r.1.max(*v);
        }
    }

    /// An output point whose algebraic part could not be made consistent.
    pub(crate) fn interpolated(&mut self, t: f64) {
        if self.interpolated.0 == 0 {
            self.interpolated.1 = t;
        }
        self.interpolated.0 += 1;
    }

    /// A bounded variable's value `x` at time `t`; with `strict`, the first
    /// violation is an error. Values within the run's tolerances of a
    /// bound count as inside it.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn bound(
        &mut self,
        k: usize,
        b: &Bounded,
        x: f64,
        t: f64,
        rtol: f64,
        atol: f64,
        strict: bool,
    ) -> Result<(), RunError> {
        let slack = |lim: f64| rtol * lim.abs().max(x.abs()) + atol;
        let below = b.min.is_some_and(|m| x < m - slack(m));
        let above = b.max.is_some_and(|m| x > m + slack(m));
        if !(below || above) {
            return Ok(());
        }
        if strict {
            let (bound, lim) = if below { ("min", b.min) } else { ("max", b.max) };
            return Err(RunError::new(
                report::BOUND_ERROR,
                t,
                format!(
                    "`{}` = {} at t = {} violates {bound} = {}",
                    b.name,
                    fmt_num(x),
                    fmt_num(t),
                    fmt_num(lim.unwrap_or(0.0))
                ),
            )
            .at(Some(b.user_span), format!("`{}` is part of this", b.name))
            .also(b.span, "declared here")
            .hint("without --strict-bounds this is a warning and the run goes on"));
        }
        let worse = |w: &(f64, f64)| if below { x < w.1 } else { x > w.1 };
        match &mut self.hits[k] {
            None => self.hits[k] = Some(BoundHit { first: (t, x), worst: (t, x) }),
            Some(h) if worse(&h.worst) => h.worst = (t, x),
            Some(_) => {}
        }
        Ok(())
    }

    /// The warnings of the run so far: bounds left (W0503), states whose
    /// motion stayed within 100 times what the tolerances resolve
    /// (W0502), output points left interpolated (W0506).
    pub(crate) fn warnings(&self, checks: &Checks, state_names: &[String], rtol: f64, atol: &[f64]) -> Vec<Diagnostic> {
        let mut out = Vec::new();
        for (a, first) in checks.asserts.iter().zip(&self.assert_false) {
            if let Some(t) = first {
                out.push(
                    Diagnostic::warning(
                        ASSERT_WARNING,
                        format!("assertion (level = warning) false from t = {} on: {}", fmt_num(*t), a.message),
                    )
                    .at(a.span, "this condition became false"),
                );
            }
        }
        for (b, hit) in checks.bounded.iter().zip(&self.hits) {
            let Some(h) = hit else { continue };
            let bounds = match (b.min, b.max) {
                (Some(lo), Some(hi)) => format!("[{}, {}]", fmt_num(lo), fmt_num(hi)),
                (Some(lo), None) => format!("min = {}", fmt_num(lo)),
                (None, Some(hi)) => format!("max = {}", fmt_num(hi)),
                (None, None) => String::new(),
            };
            out.push(
                Diagnostic::warning(
                    report::BOUND_WARNING,
                    format!(
                        "`{}` left its bounds ({bounds}): {} at t = {} first, {} at t = {} at worst",
                        b.name,
                        fmt_num(h.first.1),
                        fmt_num(h.first.0),
                        fmt_num(h.worst.1),
                        fmt_num(h.worst.0)
                    ),
                )
                .at(b.user_span, format!("`{}` is part of this", b.name))
                .also(b.span, "declared here")
                .hint("check the model and its parameters; `--strict-bounds` makes this an error that stops the run"),
            );
        }
        let small: Vec<(String, f64, f64)> = self
            .range
            .iter()
            .enumerate()
            .filter_map(|(k, (lo, hi))| {
                let span = hi - lo;
                let size = lo.abs().max(hi.abs());
                let a = atol.get(k).copied().unwrap_or(0.0);
                let resolved = a + rtol * size;
                // A state at rest changes by rounding only: that is no
                // motion to warn about.
                let noise = (1e-6 * a).max(64.0 * f64::EPSILON * size);
                (span.is_finite() && span > noise && span < 100.0 * resolved)
                    .then(|| (state_names.get(k).cloned().unwrap_or_default(), span, resolved))
            })
            .collect();
        if !small.is_empty() {
            let names: Vec<String> = small.iter().map(|(n, ..)| n.clone()).collect();
            let (name, span, resolved) = &small[0];
            out.push(
                Diagnostic::warning(report::SMALL_MOTION, format!("the motion of {} is within 100 times what the tolerances resolve, so it may be inaccurate", name_list(&names, 4)))
                    .note(format!("`{name}` moved by {} in all; the tolerances allow an error of {} in it", fmt_num(*span), fmt_num(*resolved)))
                    .hint("give such variables a `nominal` of the size of their motion (e.g. `s(nominal = 1e-8)`: absolute tolerance rtol·nominal), or set `--atol`"),
            );
        }
        if self.interpolated.0 > 0 {
            out.push(
                Diagnostic::warning(report::INTERPOLATED, format!("at {} output points (the first at t = {}) the algebraic variables are the integrator's interpolation: solving them from the states failed there", self.interpolated.0, fmt_num(self.interpolated.1)))
                    .hint("values at the integrator's own steps (`--every-step`) are exact"),
            );
        }
        out
    }
}

/// Is every value finite? Otherwise the first that is not.
pub(crate) fn first_not_finite(values: &[f64]) -> Option<usize> {
    values.iter().position(|v| !v.is_finite())
}
