//! Simulation of a reduced system: the IDA problem built from the
//! [`ReducedSystem`] (residuals and the analytic Jacobian on one tape), a
//! consistent start, output at fixed intervals, and every user-visible
//! variable reconstructed from the solution (aliases included).

use crate::error::{Error, InvalidValue, NameError};
use crate::ida::{DaeProblem, Ida, IdaError, Options, Reached, Stats};
use crate::report::{self, Diagnostic, RunError};
use crate::solve::consistent::{Projector, Tolerances};
use crate::solve::events::{self, EventPlan, EventState};
use crate::solve::init::RunModel;
use crate::solve::tape::{Source, Tape};
use crate::solve::watch::{self, Checks, Places, Watch};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use vib_compiler::{ExprId, FlatModel, Output, ReducedSystem, Sym, SymbolPosition, VarId, Variability};

/// What to simulate: the experiment, with defaults.
#[derive(Clone, Debug)]
pub struct Experiment {
    /// Default 0, or the model's StartTime.
    pub start: f64,
    /// Default 1, or the model's StopTime.
    pub stop: f64,
    /// Output interval; default (stop - start)/500, or the model's Interval.
    pub interval: f64,
    pub solver: Options,
    /// Run-time values of non-structural parameters (see
    /// [`crate::parameters::settable`]); default none.
    pub parameters: Vec<(VarId, f64)>,
    /// Run-time start values (see [`crate::parameters::start_role`]): an
    /// initial value, or the initialization's first guess; default none
    /// (the model's start values).
    pub starts: Vec<(VarId, f64)>,
    /// Record at every internal step of IDA (and at events) instead of at
    /// the output interval (default false).
    pub every_step: bool,
    /// The variables to record (default `None`: every variable that is not
    /// a parameter). Unknown names are ignored; fewer columns, less work
    /// at every output point.
    pub variables: Option<Vec<String>>,
    /// A variable outside its `min`/`max` at an output point stops the
    /// run with error E0503 instead of warning W0503 (default false).
    pub strict_bounds: bool,
    /// Stops the run when cancelled (default none): the run ends with
    /// error E0504 and the results so far.
    pub cancel: Option<CancelToken>,
    /// Keep a log of the events (`Results::event_log`; default false).
    pub log_events: bool,
    /// For a model with `when`-equations or `pre`, record a row just
    /// before and one just after every event, at the event's time
    /// (default true; see `docs/language.md` §5a).
    pub event_rows: bool,
}

/// A cancellation flag shared between a run and whoever may stop it (a
/// signal handler, an interactive server, another thread): cloning shares
/// it. It carries a reason, a number other than 0 (the command line
/// stores the signal's number).
#[derive(Clone, Debug, Default)]
pub struct CancelToken(Arc<AtomicUsize>);

impl CancelToken {
    pub fn new() -> CancelToken {
        CancelToken::default()
    }

    /// The shared flag itself, for handlers that store a number into it
    /// (`signal_hook::flag::register_usize`).
    pub fn flag(&self) -> Arc<AtomicUsize> {
        self.0.clone()
    }

    /// Asks the run to stop, with reason 1.
    pub fn cancel(&self) {
        self.0.store(1, Ordering::Relaxed);
    }

    pub fn is_cancelled(&self) -> bool {
        self.reason() != 0
    }

    /// Why it was cancelled: 0 if it was not.
    pub fn reason(&self) -> usize {
        self.0.load(Ordering::Relaxed)
    }
}

impl Experiment {
    /// The output interval of a run from `start` to `stop` that gives
    /// none: the model's `Interval`, else a 500th of the span (every
    /// caller that changes the stop time takes it from here).
    pub fn default_interval(model: &FlatModel, start: f64, stop: f64) -> f64 {
        model.experiment.interval.unwrap_or((stop - start) / 500.0)
    }

    /// The model's `experiment` annotation, with the defaults above.
    pub fn of(model: &FlatModel) -> Experiment {
        let e = &model.experiment;
        let start = e.start_time.unwrap_or(0.0);
        let stop = e.stop_time.unwrap_or(start + 1.0);
        let interval = Experiment::default_interval(model, start, stop);
        let mut solver = Options::default();
        if let Some(tol) = e.tolerance {
            solver.rtol = tol;
        }
        Experiment {
            start,
            stop,
            interval,
            solver,
            parameters: Vec::new(),
            starts: Vec::new(),
            every_step: false,
            variables: None,
            strict_bounds: false,
            cancel: None,
            log_events: false,
            event_rows: true,
        }
    }
}

/// Results at the output times: one row per time, one column per name,
/// stored row after row in one buffer.
#[derive(Clone, Debug, Default)]
pub struct Results {
    pub names: Vec<String>,
    pub times: Vec<f64>,
    /// `times.len() × names.len()` values, row-major.
    values: Vec<f64>,
    pub stats: Stats,
    /// How many events (relation switches) the run handled.
    pub events: usize,
    /// What the run warns about (W05xx): bounds left, motions too small
    /// for the tolerances, output points that could not be made consistent.
    pub warnings: Vec<Diagnostic>,
    /// The `terminate` that ended the run early: its time and message.
    pub terminated: Option<(f64, String)>,
    /// The events, when [`Experiment::log_events`] asked for them.
    pub event_log: Vec<crate::solve::events::EventRecord>,
}

impl Results {
    /// Empty results with these columns.
    pub fn with_names(names: Vec<String>) -> Results {
        Results { names, ..Results::default() }
    }

    /// Appends the row at time `t` (one value per name).
    pub fn push(&mut self, t: f64, row: impl IntoIterator<Item = f64>) {
        self.times.push(t);
        self.values.extend(row);
        self.values.resize(self.times.len() * self.names.len(), f64::NAN);
    }

    /// The values at output point `i`, one per name.
    pub fn row(&self, i: usize) -> &[f64] {
        let w = self.names.len();
        &self.values[i * w..(i + 1) * w]
    }

    /// The rows, in time order.
    pub fn rows(&self) -> impl Iterator<Item = &[f64]> + '_ {
        (0..self.times.len()).map(|i| self.row(i))
    }

    /// The column of a variable.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let k = self.names.iter().position(|n| n == name)?;
        Some(self.rows().map(|r| r[k]).collect())
    }

    /// Only the named columns, in the order given (unknown names are skipped).
    pub fn select(&self, names: &[String]) -> Results {
        let idx: Vec<usize> = names.iter().filter_map(|n| self.names.iter().position(|m| m == n)).collect();
        Results {
            names: idx.iter().map(|k| self.names[*k].clone()).collect(),
            times: self.times.clone(),
            values: self.rows().flat_map(|r| idx.iter().map(move |k| r[*k])).collect(),
            stats: self.stats.clone(),
            events: self.events,
            warnings: self.warnings.clone(),
            terminated: self.terminated.clone(),
            event_log: self.event_log.clone(),
        }
    }

    /// Removes the first `n` rows (those a streaming run has written out),
    /// calling `each(t, row)` on each, in order.
    pub fn drain_front(&mut self, n: usize, each: &mut dyn FnMut(f64, &[f64])) {
        let (n, w) = (n.min(self.times.len()), self.names.len());
        for i in 0..n {
            each(self.times[i], &self.values[i * w..(i + 1) * w]);
        }
        self.times.drain(..n);
        self.values.drain(..n * w);
    }

    /// Drops the rows from output point `i` on (a failed run keeps what was
    /// finite).
    pub fn truncate(&mut self, i: usize) {
        self.times.truncate(i);
        self.values.truncate(i * self.names.len());
    }

    /// CSV with a header row `time,<names>`.
    pub fn to_csv(&self) -> String {
        let mut out = Vec::new();
        self.write_csv(&mut out).expect("writing to memory");
        String::from_utf8(out).expect("CSV is ASCII")
    }

    /// Writes the CSV form (see [`Results::to_csv`]): numbers as the
    /// shortest decimals that read back to the same value, with an
    /// exponent where that is shorter (`1e-300`, `2.5e20`).
    pub fn write_csv(&self, out: &mut dyn std::io::Write) -> std::io::Result<()> {
        Results::write_csv_header(&self.names, out)?;
        let mut line = String::new();
        for (t, row) in self.times.iter().zip(self.rows()) {
            Results::write_csv_row(*t, row.iter().copied(), &mut line, out)?;
        }
        Ok(())
    }

    /// The CSV header `time,<names>` (names quoted where they need it).
    pub fn write_csv_header(names: &[String], out: &mut dyn std::io::Write) -> std::io::Result<()> {
        let mut line = String::from("time");
        for n in names {
            line.push(',');
            line.push_str(&csv_name(n));
        }
        line.push('\n');
        out.write_all(line.as_bytes())
    }

    /// One CSV row, `t,<values>`, formatted as [`Results::write_csv`] does
    /// (`line` is scratch space, reused between rows).
    pub fn write_csv_row(
        t: f64,
        values: impl Iterator<Item = f64>,
        line: &mut String,
        out: &mut dyn std::io::Write,
    ) -> std::io::Result<()> {
        line.clear();
        push_shortest(line, t);
        for v in values {
            line.push(',');
            push_shortest(line, v);
        }
        line.push('\n');
        out.write_all(line.as_bytes())
    }
}

/// The shortest decimal that reads back as `x` (Rust's float formatting
/// is round-trip exact): plain or with an exponent, whichever is shorter.
pub fn shortest(x: f64) -> String {
    let mut s = String::with_capacity(24);
    push_shortest(&mut s, x);
    s
}

/// Appends [`shortest`]`(x)` to `out` without allocating: the shortest
/// digits that read back as `x` (zmij's Schubfach, the digits Rust's `{x}`
/// and `{x:e}` print, 2.4–3 times as fast), laid out as `{x:e}` or
/// as `{x}`, whichever is shorter (plain on a tie) — the cost of writing a
/// large CSV is this function.
pub fn push_shortest(out: &mut String, x: f64) {
    if !x.is_finite() {
        out.push_str(if x.is_nan() {
            "NaN"
        } else if x > 0.0 {
            "inf"
        } else {
            "-inf"
        });
        return;
    }
    let mut buffer = zmij::Buffer::new();
    let Some(d) = Decimal::read(buffer.format_finite(x)) else {
        // Not the shape zmij documents: Rust's formatting, which is right.
        use std::fmt::Write;
        let _ = write!(out, "{x}");
        return;
    };
    let (digits, e, n) = (&d.digits[..d.len], d.exponent, d.len);
    // The chosen form is at most as long as the exponent form: 17 digits,
    // a point, `e` and `-324` with the sign, 24 bytes. Built here and
    // appended once (a push per character was half the time).
    let mut text = [b'0'; 32];
    let mut len = 0;
    let mut put = |b: u8| {
        text[len] = b;
        len += 1;
    };
    if d.negative {
        put(b'-');
    }
    let exp_len = n + usize::from(n > 1) + 1 + decimal_len(e);
    let plain_len =
        if e >= 0 { (e as usize + 1).max(n) + usize::from(n > e as usize + 1) } else { 1 + (-e) as usize + n };
    if n == 0 {
        put(b'0');
    } else if exp_len < plain_len {
        put(digits[0]);
        if n > 1 {
            put(b'.');
            digits[1..].iter().for_each(|d| put(*d));
        }
        put(b'e');
        if e < 0 {
            put(b'-');
        }
        let magnitude = e.unsigned_abs();
        for power in [100, 10, 1] {
            if magnitude >= power || power == 1 {
                put(b'0' + (magnitude / power % 10) as u8);
            }
        }
    } else if e >= 0 {
        let int = e as usize + 1;
        for k in 0..int.max(n) {
            if k == int {
                put(b'.');
            }
            put(digits.get(k).copied().unwrap_or(b'0'));
        }
    } else {
        put(b'0');
        put(b'.');
        (0..(-e - 1)).for_each(|_| put(b'0'));
        digits.iter().for_each(|d| put(*d));
    }
    out.push_str(std::str::from_utf8(&text[..len]).expect("digits, signs, points and `e` are ASCII"));
}

/// A finite number's shortest digits (no leading or trailing zeros; none
/// for zero) and the power of ten of the first: `d₁.d₂d₃… × 10^exponent`.
struct Decimal {
    negative: bool,
    digits: [u8; 24],
    len: usize,
    exponent: i32,
}

impl Decimal {
    /// Reads zmij's two forms: `-1.2345e-7`, `1e+21` and `-0.000015`,
    /// `1234567.0`, `0.0`, in one pass over the bytes. `None` for
    /// anything else.
    fn read(text: &str) -> Option<Decimal> {
        let bytes = text.as_bytes();
        let negative = bytes.first() == Some(&b'-');
        let mut d = Decimal { negative, digits: [0; 24], len: 0, exponent: 0 };
        // Digits read, those before the point, and the index of the first
        // significant one.
        let (mut digits_read, mut int_digits, mut first, mut seen_point) = (0i32, 0i32, None, false);
        let mut k = usize::from(negative);
        while let Some(&b) = bytes.get(k) {
            match b {
                b'0'..=b'9' => {
                    if b != b'0' || first.is_some() {
                        first.get_or_insert(digits_read);
                        *d.digits.get_mut(d.len)? = b;
                        d.len += 1;
                    }
                    digits_read += 1;
                    if !seen_point {
                        int_digits += 1;
                    }
                }
                b'.' if !seen_point => seen_point = true,
                b'e' => break,
                _ => return None,
            }
            k += 1;
        }
        let mut exp10 = 0i32;
        if bytes.get(k) == Some(&b'e') {
            let sign = match bytes.get(k + 1) {
                Some(b'-') => -1,
                Some(b'+') => 1,
                _ => return None,
            };
            let exponent = bytes.get(k + 2..).filter(|e| (1..=3).contains(&e.len()))?;
            for &b in exponent {
                exp10 = exp10 * 10 + i32::from(b.checked_sub(b'0').filter(|v| *v <= 9)?);
            }
            exp10 *= sign;
        }
        while d.len > 0 && d.digits[d.len - 1] == b'0' {
            d.len -= 1;
        }
        if let Some(first) = first {
            d.exponent = int_digits - 1 - first + exp10;
        }
        Some(d)
    }
}

/// The number of characters of `e` in decimal, with its sign.
fn decimal_len(e: i32) -> usize {
    usize::from(e < 0) + e.unsigned_abs().checked_ilog10().map_or(1, |l| l as usize + 1)
}

/// A column name as a CSV field: quoted if it holds a comma or quote
/// (`der(x)` and array elements `m[1].s` need none).
fn csv_name(n: &str) -> String {
    if n.contains([',', '"', '\n']) {
        format!("\"{}\"", n.replace('"', "\"\""))
    } else {
        n.to_string()
    }
}

/// A failed run: what was computed before the failure, and why.
#[derive(Debug)]
pub struct Failure {
    pub partial: Results,
    pub error: RunError,
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({} output points computed before)", self.error, self.partial.times.len())
    }
}

impl std::error::Error for Failure {}

/// How an output column is computed from y and the tape.
#[derive(Clone, Debug)]
pub(crate) enum Column {
    Y(usize, f64),
    Expr(ExprId, f64),
    /// A register of the output program.
    Reg(u32, f64),
}

/// The tape's programs.
const RESIDUALS: usize = 0;
const JACOBIAN: usize = 1;
const OUTPUTS: usize = 2;

pub(crate) struct Problem {
    n: usize,
    ns: usize,
    /// A model with events and nothing to integrate gets one placeholder
    /// state, `der(p) = 0` (unknown n), so that IDA runs its clock and
    /// finds the crossings (a noise source alone, a counter of `sample`
    /// ticks).
    placeholder: bool,
    pub(crate) tape: Tape,
    /// Registers of the residuals.
    residuals: Vec<u32>,
    /// (row, column, register of ∂F/∂y or ∂F/∂y', is it the y' part?)
    jacobian: Vec<(usize, usize, u32, bool)>,
    /// The column each residual solves for (the compiler's BLT matching).
    matching: Vec<usize>,
    /// Each unknown's nominal value, where its variables give one.
    nominals: Vec<Option<f64>>,
    /// The last residual that was not finite for finite y, y′: what to
    /// report if IDA gives up there.
    not_finite: Option<NotFinite>,
    cancel: Option<CancelToken>,
    /// Solves (x′, z) from the states at output times (and at events).
    pub(crate) projector: Projector,
}

/// Where a residual was last not finite for finite values: the time, the
/// residual's row, and the y, y′ it was evaluated at.
struct NotFinite {
    t: f64,
    row: usize,
    y: Vec<f64>,
    yp: Vec<f64>,
}

impl DaeProblem for Problem {
    fn size(&self) -> usize {
        self.n + self.placeholder as usize
    }
    fn differential(&self) -> Vec<bool> {
        (0..self.size()).map(|i| i < self.ns || i == self.n).collect()
    }
    fn residual(&mut self, t: f64, y: &[f64], yp: &[f64], r: &mut [f64]) -> bool {
        self.tape.run_program(RESIDUALS, t, y, yp);
        let mut bad = None;
        for (row, (ri, e)) in r.iter_mut().zip(&self.residuals).enumerate() {
            *ri = self.tape.reg(*e);
            if bad.is_none() && !ri.is_finite() {
                bad = Some(row);
            }
        }
        // The equation that made finite values into NaN or ±Inf is the one
        // to report (after a failure IDA may try non-finite values too).
        if let (Some(row), true) = (bad, y.iter().chain(yp).all(|v| v.is_finite())) {
            self.not_finite = Some(NotFinite { t, row, y: y.to_vec(), yp: yp.to_vec() });
        }
        if self.placeholder {
            r[self.n] = yp[self.n];
        }
        bad.is_none()
    }
    fn jacobian(&mut self, t: f64, cj: f64, y: &[f64], yp: &[f64], out: &mut dyn FnMut(usize, usize, f64)) {
        self.tape.run_program(JACOBIAN, t, y, yp);
        for (row, col, e, is_yp) in &self.jacobian {
            let v = self.tape.reg(*e);
            out(*row, *col, if *is_yp { cj * v } else { v });
        }
        if self.placeholder {
            out(self.n, self.n, cj);
        }
    }
    fn n_roots(&self) -> usize {
        self.tape.n_relations()
    }
    fn roots(&mut self, t: f64, y: &[f64], yp: &[f64], g: &mut [f64]) {
        self.tape.run_roots(t, y, yp);
        self.tape.root_values(g);
    }
    fn matching(&self) -> Option<Vec<usize>> {
        let mut m = self.matching.clone();
        if self.placeholder {
            m.push(self.n);
        }
        Some(m)
    }
    fn nominals(&self) -> Vec<Option<f64>> {
        let mut nominals = self.nominals.clone();
        if self.placeholder {
            nominals.push(None);
        }
        nominals
    }
    fn cancelled(&self) -> bool {
        self.cancel.as_ref().is_some_and(CancelToken::is_cancelled)
    }
}

/// Simulates the reduced system of `model` over `exp`.
pub fn simulate(model: &FlatModel, sys: ReducedSystem, exp: &Experiment) -> Result<Results, Box<Failure>> {
    Simulator::new(model, sys).run(exp, &mut |_| {})
}

/// As [`simulate`], calling `progress(t)` after every output point.
pub fn simulate_with_progress(
    model: &FlatModel,
    sys: ReducedSystem,
    exp: &Experiment,
    progress: &mut dyn FnMut(f64),
) -> Result<Results, Box<Failure>> {
    Simulator::new(model, sys).run(exp, progress)
}

/// A compiled model lowered once and simulated any number of times (with
/// other experiments and parameter values): the symbolic Jacobian, the
/// output map, the tape and the initialization's structure are built in
/// [`Simulator::new`]; [`Simulator::run`] only fills in the values of the
/// run, folds constants and integrates.
pub struct Simulator<'m> {
    core: Core<'m>,
    /// Residuals, Jacobian entries and every output expression, with
    /// parameter and start values open (`Source::Var`).
    template: Tape,
    residual_regs: Vec<u32>,
    /// (row, column, register, is it the y′ part?)
    jacobian: Vec<(usize, usize, u32, bool)>,
    /// Every variable that can be recorded, with its column, and its flat
    /// variable.
    outputs: Arc<Vec<(String, Column)>>,
    output_vars: Arc<Vec<VarId>>,
    /// Per output: does it read an algebraic unknown or a derivative (so
    /// that its value at an output time needs them solved)?
    solved: Vec<bool>,
    /// Does an assert on variables read one?
    asserts_read_solved: bool,
    matching: Vec<usize>,
    /// Names of IDA's unknowns, for failure reports.
    unknown_names: Vec<String>,
    /// Each unknown's nominal value (the smallest of its alias set's).
    nominals: Vec<Option<f64>>,
    /// The equations behind the unknowns and variables, for reports.
    places: Arc<Places>,
    /// The registers of the asserts on variables.
    assert_regs: Vec<u32>,
    /// The discrete part (`when`s, `pre` values) on the tape.
    events: Arc<EventPlan>,
    /// The text of each event relation, for the event log and errors.
    relation_texts: Arc<Vec<String>>,
}

/// What a consistent start needs, which the lowering makes before the
/// integration's tape: the model and its system, their external code and
/// objects, the checks, and the initialization plan.
struct Core<'m> {
    model: &'m FlatModel,
    sys: ReducedSystem,
    ns: usize,
    n: usize,
    /// Bounds, asserts: what each run checks.
    checks: Arc<Checks>,
    /// `None` once a start made once ([`Simulator::start_once`],
    /// [`run_once`]) has used it.
    init: Option<crate::solve::init::InitPlan>,
    /// The model's external C code, loaded (or why it could not be).
    external: Result<(), crate::external::ExternalError>,
    /// The external objects, made by the first run and shared by the
    /// later ones and their sessions (their constructors' arguments are
    /// structural, so every run would make the same).
    objects: Option<Arc<crate::external::Objects>>,
}

/// How a start uses the initialization plan: kept for more runs, or used
/// once (its tape made runnable in place, the plan dropped once solved).
enum PlanUse<'p> {
    Kept(&'p crate::solve::init::InitPlan),
    Once(Box<crate::solve::init::InitPlan>),
}

/// The first half of [`Simulator::new`]: every expression the tapes
/// compute, the checks and the initialization plan, but not the
/// integration's tape. A run made once ([`run_once`]) solves its
/// consistent start here and drops the plan before [`Lowering::finish`]
/// makes that tape: on a large model the plan and the tape together were
/// the run's memory peak.
struct Lowering<'m> {
    core: Core<'m>,
    residuals: Vec<ExprId>,
    /// (row, column, ∂F/∂y or ∂F/∂y′, is it the y′ part?)
    jacobian: Vec<(usize, usize, ExprId, bool)>,
    /// Every variable that can be recorded, with its column (an
    /// expression not yet on a tape), and its flat variable.
    columns: Vec<(String, Column)>,
    output_vars: Vec<VarId>,
    /// The expressions of the columns and the asserts.
    shown: Vec<ExprId>,
    solved: Vec<bool>,
    asserts_read_solved: bool,
    tracked: Vec<(VarId, Column, bool)>,
    event_roots: Vec<ExprId>,
}

impl<'m> Simulator<'m> {
    /// Lowers `sys` (compiled from `model`) for simulation.
    pub fn new(model: &'m FlatModel, sys: ReducedSystem) -> Simulator<'m> {
        Lowering::new(model, sys).finish()
    }

    /// The names of the variables a run can record, in the flat model's order.
    pub fn variable_names(&self) -> impl Iterator<Item = &str> {
        self.outputs.iter().map(|(n, _)| n.as_str())
    }

    /// The consistent initial point of `exp`: per flat variable the value
    /// a tape loads for it, and IDA's y and y′. Parameter values that break
    /// their bounds or an assert are an error (E0308), as in `vibc check`.
    pub fn initial_point(&mut self, exp: &Experiment) -> Result<InitialPoint, RunError> {
        let core = &mut self.core;
        let given = core.values(exp)?;
        let init = core.init.as_ref().expect("a simulator started once is consumed");
        solve_initial_point(core.model, &core.sys, (PlanUse::Kept(init), &core.checks), exp, given)
    }

    /// The absolute tolerance of each unknown of the integrator (states,
    /// then algebraic unknowns) with these options: `rtol·|nominal|` for
    /// those whose variables have a `nominal` (the smallest in an alias
    /// set), else `opts.atol`.
    pub fn absolute_tolerances(&self, opts: &Options) -> Vec<(String, f64)> {
        let atol = crate::ida::absolute_tolerances(&self.nominals, self.core.n, opts);
        self.unknown_names.iter().cloned().zip(atol).collect()
    }

    /// The discrete part on the tape (for Model Exchange).
    pub(crate) fn event_plan(&self) -> Arc<EventPlan> {
        self.events.clone()
    }

    /// The text of each event relation (for messages).
    pub(crate) fn relation_texts(&self) -> Arc<Vec<String>> {
        self.relation_texts.clone()
    }

    /// Does the model have events of its own (`when`-equations, `pre`)?
    pub fn is_hybrid(&self) -> bool {
        !self.events.is_empty()
    }

    /// The reduced system being simulated.
    pub fn system(&self) -> &ReducedSystem {
        &self.core.sys
    }

    /// The reduced system back, the simulator dropped: the one it was
    /// made from, its pool grown by the expressions the lowering interned
    /// (and its external functions attached). For a caller that needs a
    /// simulator only briefly and the system after, without holding two
    /// copies of a large one.
    pub fn into_system(self) -> ReducedSystem {
        self.core.sys
    }

    /// The length of the lowered tape (its operations), before a run
    /// specializes it: a measure of the lowering's size.
    pub fn tape_len(&self) -> usize {
        self.template.len()
    }

    /// Simulates over `exp`, calling `progress(t)` after every output point.
    /// A run that fails (or is cancelled) returns what it computed up to
    /// the last point where every value was finite, and why it stopped.
    pub fn run(&mut self, exp: &Experiment, progress: &mut dyn FnMut(f64)) -> Result<Results, Box<Failure>> {
        self.run_streaming(exp, progress, None)
    }

    /// As [`Simulator::run`], handing the rows to `stream` as they are
    /// computed, so that a run's memory does not grow with its output:
    /// after each output point `stream(results)` is called, and may take
    /// every row but the last out of `results` ([`Results::drain_front`]);
    /// the last may still be replaced (by the row after an event at the
    /// same time, or at `terminal()`). The results returned (or a
    /// failure's partial ones) hold the rows not taken.
    pub fn run_streaming(
        &mut self,
        exp: &Experiment,
        progress: &mut dyn FnMut(f64),
        stream: Option<&mut dyn FnMut(&mut Results)>,
    ) -> Result<Results, Box<Failure>> {
        self.start(exp)?.run_to_end(exp, progress, stream)
    }

    /// Starts a simulation of `exp` that the caller advances itself
    /// ([`Session::advance_to`]): initialized, consistent, at the start time.
    pub fn start(&mut self, exp: &Experiment) -> Result<Session, Box<Failure>> {
        self.start_keeping(exp, true)
    }

    /// [`Simulator::start`] for a simulator that runs once: the
    /// initialization plan's tape is made runnable in place (not copied),
    /// and the plan is dropped as soon as it has solved, before the
    /// integration's tape is made (on a large model the plan, the lowered
    /// model and that tape together were the run's memory peak).
    pub fn start_once(mut self, exp: &Experiment) -> Result<Session, Box<Failure>> {
        self.start_keeping(exp, false)
    }

    /// [`Simulator::start`]; `keep_init`: keep the initialization plan for
    /// another run.
    fn start_keeping(&mut self, exp: &Experiment, keep_init: bool) -> Result<Session, Box<Failure>> {
        let outputs = &self.outputs;
        let names = || recorded_names(outputs.iter().map(|(n, _)| n.as_str()), exp);
        let initialized = self.core.initialize(exp, keep_init, &names)?;
        self.start_from(exp, initialized)
    }

    /// Starts a run of `exp` from its consistent start.
    fn start_from(&mut self, exp: &Experiment, start: InitialPoint) -> Result<Session, Box<Failure>> {
        let (ns, n) = (self.core.ns, self.core.n);
        let (values, mut y0, mut yp0) = start;
        let objects = self.core.objects.clone();
        // The recorded columns, and the output program that computes them
        // (with the bounded variables and the asserts, which are checked).
        let wanted: Option<rustc_hash::FxHashSet<&str>> =
            exp.variables.as_ref().map(|v| v.iter().map(|s| s.as_str()).collect());
        let mut names = Vec::new();
        let mut columns = Vec::new();
        let mut recorded_vars = Vec::new();
        // States alone are as accurate interpolated as at IDA's steps.
        let checks = self.core.checks.clone();
        let mut reads_solved = self.asserts_read_solved || checks.bounded.iter().any(|b| self.solved[b.output]);
        for (((name, c), v), solved) in self.outputs.iter().zip(self.output_vars.iter()).zip(&self.solved) {
            if wanted.as_ref().is_some_and(|w| !w.contains(name.as_str())) {
                continue;
            }
            reads_solved |= *solved;
            names.push(name.clone());
            columns.push(c.clone());
            recorded_vars.push(*v);
        }
        let bounded: Vec<Column> = checks.bounded.iter().map(|b| self.outputs[b.output].1.clone()).collect();
        let shown: Vec<u32> = columns
            .iter()
            .chain(&bounded)
            .filter_map(|c| if let Column::Reg(r, _) = c { Some(*r) } else { None })
            .chain(self.assert_regs.iter().copied())
            .collect();
        let hybrid = !self.events.is_empty();
        // A hybrid model without unknowns integrates one placeholder.
        let placeholder = n == 0 && hybrid;
        if placeholder {
            y0.push(0.0);
            yp0.push(0.0);
        }
        let mut groups = vec![self.template.group(RESIDUALS).to_vec(), self.template.group(JACOBIAN).to_vec(), shown];
        let inputs = Inputs::of(self.core.model, &values);
        let mut live = Inputs::vars(&inputs);
        let tape = if hybrid {
            groups.push(self.template.group(events::EVENTS).to_vec());
            live.extend(self.events.held.iter().copied());
            self.template.specialize_hybrid(&values, exp.start, Some(groups), &live)
        } else {
            self.template.specialize_live(&values, exp.start, Some(groups), &live)
        };
        let projector =
            Projector::new(ns, &self.residual_regs, &self.jacobian, (RESIDUALS, JACOBIAN), self.matching.clone());
        let problem = Problem {
            n,
            ns,
            placeholder,
            tape,
            residuals: self.residual_regs.clone(),
            jacobian: self.jacobian.clone(),
            matching: self.matching.clone(),
            nominals: self.nominals.clone(),
            not_finite: None,
            cancel: exp.cancel.clone(),
            projector,
        };
        let fail =
            |error: RunError, names: Vec<String>| Box::new(Failure { partial: Results::with_names(names), error });
        let watch = Watch::new(ns, &checks);
        let context = Context {
            unknown_names: self.unknown_names.clone(),
            recorded_vars,
            bounded,
            places: self.places.clone(),
            checks,
            assert_regs: self.assert_regs.clone(),
            outputs: self.outputs.clone(),
            output_vars: self.output_vars.clone(),
            strict_bounds: exp.strict_bounds,
            consistent_outputs: exp.solver.consistent_outputs && reads_solved,
            cancel: exp.cancel.clone(),
            rtol: exp.solver.rtol,
            atol: crate::ida::absolute_tolerances(&self.nominals, n, &exp.solver),
        };
        let stop = exp.stop;
        let plan = self.events.clone();
        let discrete = EventState::new(&plan, exp.log_events);
        let relation_texts = if exp.log_events && self.relation_texts.is_empty() {
            Arc::new(relation_texts(&self.template, &self.core.sys))
        } else {
            self.relation_texts.clone()
        };
        let event_rows = hybrid && exp.event_rows;
        let session = move |engine: Engine, inputs: Option<Inputs>, names: Vec<String>| Session {
            engine,
            columns,
            names,
            stop,
            events: 0,
            inputs,
            watch,
            context,
            plan,
            discrete,
            relation_texts,
            event_rows,
            pending: Vec::new(),
            roots_at: None,
            muted_since: None,
            interval: exp.interval,
            _objects: objects,
        };
        if n == 0 && !hybrid {
            // Nothing to integrate: every variable is a function of time.
            return Ok(session(Engine::Explicit(Box::new(problem), exp.start), inputs, names));
        }
        let mut solver = exp.solver.clone();
        // Modes can make the iteration matrix singular (stuck friction
        // sharing a load): the runtime's own LU handles it.
        solver.min_norm_fallback |= hybrid;
        if ns == 0 {
            // Without states, the algebraic unknowns are all the error test has
            // to limit the step size; without it IDA would stride past the
            // output points and interpolate.
            solver.suppress_algebraic_error = false;
        }
        let mut ida = match Ida::new(problem, exp.start, &y0, &yp0, &solver) {
            Ok(i) => i,
            Err(e) => return Err(fail(e.into(), names.clone())),
        };
        let first = (exp.interval.min(exp.stop - exp.start)).max(1e-12);
        // The event relations take their values at the start, then hold them
        // between events.
        {
            let p = ida.problem();
            p.tape.held = false;
            p.tape.run(exp.start, &y0, &yp0);
            p.tape.capture_modes();
            p.tape.held = true;
        }
        // The initialization solved for y and y′ together; IDA's own
        // consistent-initial-condition solve is needed only if it left a
        // residual (it stops at 1e-11 per block, far below IDA's tolerance).
        if hybrid {
            let plan = self.events.clone();
            let mut state = EventState::new(&plan, exp.log_events);
            let atol = crate::ida::absolute_tolerances(&self.nominals, n, &exp.solver);
            let tol = Tolerances { rtol: exp.solver.rtol, atol: &atol };
            let mut host = events::IdaHost { ida: &mut ida, solve: events::Restart { stop: exp.stop, tol } };
            let initial = events::initialization(&plan, &mut state, &mut host);
            if let Err(e) = initial {
                return Err(fail(e, names.clone()));
            }
            let engine = Engine::Integrated(Box::new(ida));
            let all_names = names.clone();
            let mut s = session(engine, inputs, names);
            s.discrete = state;
            if let Err(e) = s.begin_integration() {
                return Err(fail(e, all_names));
            }
            if let Some((t, _)) = s.discrete.terminated {
                s.stop = t;
            }
            if let Engine::Integrated(ida) = &mut s.engine {
                ida.set_stop_time(s.stop);
            }
            return Ok(s);
        }
        let consistent = {
            let (p, t, y, yp) = ida.problem_at();
            let mut r = vec![0.0; n];
            p.residual(t, y, yp, &mut r) && r.iter().all(|x| x.abs() <= 1e-10)
        };
        if !consistent {
            if let Err(e) = ida.consistent_start(exp.start + first) {
                return Err(fail(e.into(), names.clone()));
            }
        }
        ida.set_stop_time(exp.stop);
        Ok(session(Engine::Integrated(Box::new(ida)), inputs, names))
    }
}

impl Core<'_> {
    /// The run's values: parameters (overrides applied, bindings evaluated
    /// again) and start values; and per flat variable the value a tape
    /// loads for it (a parameter's value, else its start value).
    fn values(&mut self, exp: &Experiment) -> Result<(crate::parameters::Values, Vec<f64>), RunError> {
        let objects = self.objects(exp.start)?;
        Ok(run_values(self.model, &mut self.sys, exp, objects.as_deref()))
    }

    /// The model's external objects, made on first use; an error when its
    /// C code could not be built or loaded, or a constructor failed (E0510).
    fn objects(&mut self, start: f64) -> Result<Option<Arc<crate::external::Objects>>, RunError> {
        if let Err(e) = &self.external {
            return Err(external_error(e, start));
        }
        if self.objects.is_none() && !self.model.objects.is_empty() {
            let made = crate::external::Objects::construct(&self.sys.pool.functions, &self.model.objects)
                .map_err(|e| RunError::new(report::EXTERNAL, start, e.message))?;
            self.objects = Some(Arc::new(made));
        }
        Ok(self.objects.clone())
    }

    /// The consistent start of `exp`: its times checked, the run's values,
    /// the parameters checked against their bounds and asserts (E0308),
    /// then the initialization system (fixed starts, initial equations,
    /// the DAE itself) solved block by block. `keep_init`: keep the plan
    /// for another run; else its tape is made runnable in place and the
    /// plan dropped once it has solved. A failure's partial results have
    /// the columns `names()` gives.
    fn initialize(
        &mut self,
        exp: &Experiment,
        keep_init: bool,
        names: &dyn Fn() -> Vec<String>,
    ) -> Result<InitialPoint, Box<Failure>> {
        if let Err(why) = check_times(exp) {
            return Err(Box::new(Failure {
                partial: Results::default(),
                error: RunError::new(report::SOLVER, exp.start, why.to_string()),
            }));
        }
        let given = self.values(exp).map_err(|error| Box::new(Failure { partial: Results::default(), error }))?;
        // (`init` is `None` only after a start made once, which consumed
        // the simulator.)
        const CONSUMED: &str = "a simulator started once is consumed";
        let plan = if keep_init {
            PlanUse::Kept(self.init.as_ref().expect(CONSUMED))
        } else {
            PlanUse::Once(Box::new(self.init.take().expect(CONSUMED)))
        };
        solve_initial_point(self.model, &self.sys, (plan, &self.checks), exp, given)
            .map_err(|error| Box::new(Failure { partial: Results::with_names(names()), error }))
    }
}

/// The names of the columns `exp` records, of `all`, in order.
fn recorded_names<'n>(all: impl Iterator<Item = &'n str>, exp: &Experiment) -> Vec<String> {
    match &exp.variables {
        None => all.map(String::from).collect(),
        Some(wanted) => {
            let wanted: rustc_hash::FxHashSet<&str> = wanted.iter().map(|s| s.as_str()).collect();
            all.filter(|n| wanted.contains(n)).map(String::from).collect()
        }
    }
}

impl<'m> Lowering<'m> {
    /// The first half of the lowering of `sys` (compiled from `model`).
    fn new(model: &'m FlatModel, mut sys: ReducedSystem) -> Lowering<'m> {
        // Before the tapes copy the function table: they call through it.
        let external = crate::external::attach(&mut sys.pool.functions);
        let ns = sys.states.len();
        let n = ns + sys.algebraic.len();
        let positions = sys.positions();
        let residuals: Vec<ExprId> = sys.equations.iter().map(|e| e.residual).collect();
        // The analytic Jacobian, symbolically: ∂F/∂y and ∂F/∂y'. (The
        // vectors here are sized before they are filled: grown by
        // doubling, a large model's were up to twice their length, at the
        // lowering's memory peak.)
        let mut jacobian = Vec::with_capacity(sys.jacobian.len());
        let (mut wrt, mut at) = (Vec::new(), Vec::new());
        for (row, &r) in residuals.iter().enumerate() {
            wrt.clear();
            at.clear();
            for s in sys.pool.symbols(r) {
                let position = positions.get(s);
                let Some(c) = position.column(ns) else { continue };
                wrt.push(s);
                at.push((c, matches!(position, SymbolPosition::Derivative(_))));
            }
            for (d, &(c, yp)) in sys.pool.partials(r, &wrt).into_iter().zip(&at) {
                if sys.pool.as_const(d) != Some(0.0) {
                    jacobian.push((row, c, d, yp));
                }
            }
        }
        // Output columns: every variable that is not a parameter.
        let at_most = sys.outputs.iter().filter(|o| !matches!(o, Output::Parameter(_))).count();
        let mut columns = Vec::with_capacity(at_most);
        let mut output_vars = Vec::with_capacity(at_most);
        let mut shown = Vec::with_capacity(at_most);
        let held = held_columns(&mut sys);
        for (i, out) in sys.outputs.iter().enumerate() {
            match (out, held[i].clone().or_else(|| resolve(&sys.outputs, i, ns))) {
                (Output::Parameter(_), _) | (_, None) => continue,
                (_, Some(c)) => {
                    if let Column::Expr(e, _) = c {
                        shown.push(e);
                    }
                    columns.push((sys.names[i].clone(), c));
                    output_vars.push(VarId(i as u32));
                }
            }
        }
        let checks = Checks::new(model, &mut sys, &output_vars);
        shown.extend(checks.asserts.iter().map(|a| a.condition));
        // Which outputs (and asserts) read an algebraic unknown or a
        // derivative: only those need the values solved at output times.
        let reads_solved = |pool: &vib_compiler::ExprPool, e: ExprId| {
            pool.symbols(e)
                .iter()
                .any(|s| matches!(positions.get(*s), SymbolPosition::Derivative(_) | SymbolPosition::Algebraic(_)))
        };
        let solved: Vec<bool> = columns
            .iter()
            .map(|(_, c)| match c {
                Column::Y(k, _) => *k >= ns,
                Column::Expr(e, _) => reads_solved(&sys.pool, *e),
                Column::Reg(..) => true,
            })
            .collect();
        let asserts_read_solved = checks.asserts.iter().any(|a| reads_solved(&sys.pool, a.condition));
        let tracked = tracked_variables(model, &sys, &held);
        // A column per flat variable: not kept to the initialization
        // plan below, where a large model's lowering peaks.
        drop(held);
        let event_roots = EventPlan::roots(&sys, &tracked.iter().map(|(v, c, _)| (*v, c.clone())).collect::<Vec<_>>());
        // The initialization's plan before the integration's tape: each is
        // made with only the other's finished form alive, not its
        // transients (on a large model, the lowering's memory peak).
        let init = crate::solve::init::InitPlan::new(&mut sys, &|s: Sym| source(&positions, ns, s));
        let core = Core { model, sys, ns, n, checks: Arc::new(checks), init: Some(init), external, objects: None };
        Lowering {
            core,
            residuals,
            jacobian,
            columns,
            output_vars,
            shown,
            solved,
            asserts_read_solved,
            tracked,
            event_roots,
        }
    }

    /// The second half of [`Simulator::new`]: the integration's tape, and
    /// what is made from it.
    fn finish(self) -> Simulator<'m> {
        let core = self.core;
        let (model, sys, ns, checks) = (core.model, &core.sys, core.ns, &core.checks);
        let (residuals, shown) = (&self.residuals, &self.shown);
        let positions = sys.positions();
        let source = |s: Sym| source(&positions, ns, s);
        let derivatives: Vec<ExprId> = self.jacobian.iter().map(|j| j.2).collect();
        let mut template = Tape::template(&sys.pool, &[residuals, &derivatives, shown, &self.event_roots], &source);
        let whole =
            |v: VarId| !matches!(model.var(v).ty, vib_compiler::ScalarType::Real | vib_compiler::ScalarType::String);
        let events = Arc::new(EventPlan::lower(sys, &template, self.tracked, whole));
        // The relations' text, for the event log and errors of hybrid
        // models (a continuous model's run makes them only when it logs
        // its events: no start-up work otherwise).
        let relation_texts = Arc::new(if events.is_empty() { Vec::new() } else { relation_texts(&template, sys) });
        let outputs: Vec<(String, Column)> = self
            .columns
            .into_iter()
            .map(|(name, c)| match c {
                Column::Expr(e, sign) => (name, Column::Reg(template.slot(e), sign)),
                c => (name, c),
            })
            .collect();
        let assert_regs = checks.asserts.iter().map(|a| template.slot(a.condition)).collect();
        let residual_regs = residuals.iter().map(|e| template.slot(*e)).collect();
        let jacobian: Vec<(usize, usize, u32, bool)> =
            self.jacobian.into_iter().map(|(r, c, e, yp)| (r, c, template.slot(e), yp)).collect();
        // Calls only `when` bodies read run when their branch fires.
        let (body, mut others) = events.registers();
        others.extend(residuals.iter().chain(&derivatives).chain(shown).map(|e| template.slot(*e)));
        others.extend(checks.asserts.iter().map(|a| template.slot(a.condition)));
        template.defer_when_calls(&body, &others);
        let unknown_names = sys.states.iter().chain(sys.algebraic.iter()).map(|s| sys.sym_name(*s)).collect();
        let matching = sys.matching();
        let nominals = unknown_nominals(model, sys);
        let places = Arc::new(Places::new(sys));
        let (outputs, output_vars) = (Arc::new(outputs), Arc::new(self.output_vars));
        Simulator {
            core,
            solved: self.solved,
            asserts_read_solved: self.asserts_read_solved,
            template,
            residual_regs,
            jacobian,
            outputs,
            output_vars,
            matching,
            unknown_names,
            nominals,
            places,
            assert_regs,
            events,
            relation_texts,
        }
    }
}

/// The text of each event relation of `template`, in its order.
fn relation_texts(template: &Tape, sys: &ReducedSystem) -> Vec<String> {
    template.relation_exprs().iter().map(|e| sys.expr_text(*e)).collect()
}

/// The column of each variable a `when` assigns (its own symbol, a live
/// value on the tape), `None` for the others.
fn held_columns(sys: &mut ReducedSystem) -> Vec<Option<Column>> {
    let (outputs, pool) = (&sys.outputs, &mut sys.pool);
    outputs
        .iter()
        .enumerate()
        .map(|(i, o)| matches!(o, Output::Held).then(|| Column::Expr(pool.var(VarId(i as u32)), 1.0)))
        .collect()
}

/// The variables with a `pre` value in a hybrid model (none in a model
/// without `when`s and `pre`): those `pre(...)` reads, those `when`s
/// assign (their columns in `held`) and the discrete unknowns (Integer,
/// Boolean, `discrete`); each with its column and whether a change of it
/// is a change of the discrete state.
fn tracked_variables(model: &FlatModel, sys: &ReducedSystem, held: &[Option<Column>]) -> Vec<(VarId, Column, bool)> {
    let mut read_pre = vec![false; model.variables.len()];
    for i in 0..sys.pool.len() {
        if let vib_compiler::Node::Pre(v) = sys.pool.node(ExprId(i as u32)) {
            read_pre[v.0 as usize] = true;
        }
    }
    if sys.discrete.is_empty() && !read_pre.contains(&true) {
        return Vec::new();
    }
    // A state that a `reinit` sets is tracked too, so that the event log
    // lists its jump (it is no discrete state: its change is no new round).
    let mut reinit = vec![false; model.variables.len()];
    for a in sys.discrete.whens.iter().flat_map(|w| &w.branches).flat_map(|b| &b.actions) {
        if let vib_compiler::WhenAction::Reinit { var, .. } = a {
            reinit[var.0 as usize] = true;
        }
    }
    let ns = sys.states.len();
    let mut tracked = Vec::new();
    for (i, v) in model.variables.iter().enumerate() {
        let discrete = held[i].is_some() || (v.is_unknown() && v.is_discrete());
        if !(discrete || read_pre[i] || reinit[i]) {
            continue;
        }
        // A parameter or constant has no column: its `pre` is its value,
        // which the tape holds already.
        if let Some(c) = held[i].clone().or_else(|| resolve(&sys.outputs, i, ns)) {
            tracked.push((VarId(i as u32), c, discrete));
        }
    }
    tracked
}

/// Each IDA unknown's nominal value: the smallest |nominal| among the flat
/// variables that are it (its alias set), where any has one. A derivative
/// unknown (`der(x)`) has the nominal of a variable that is it (`v`), not
/// that of `x`.
fn unknown_nominals(model: &FlatModel, sys: &ReducedSystem) -> Vec<Option<f64>> {
    let ns = sys.states.len();
    let mut out: Vec<Option<f64>> = vec![None; ns + sys.algebraic.len()];
    let mut offer = |col: usize, nominal: f64| {
        if let Some(slot) = out.get_mut(col) {
            let nominal = nominal.abs();
            *slot = Some(slot.map_or(nominal, |n: f64| n.min(nominal)));
        }
    };
    for (i, v) in model.variables.iter().enumerate() {
        let Some(nominal) = v.nominal().filter(|x| x.is_finite() && *x != 0.0) else { continue };
        let target = match sys.outputs.get(i) {
            Some(Output::Alias { of, .. }) => sys.outputs.get(of.0 as usize),
            o => o,
        };
        match target {
            Some(Output::State(k)) => offer(*k, nominal),
            Some(Output::Algebraic(j)) => offer(ns + j, nominal),
            _ => {}
        }
    }
    out
}

impl Session {
    /// Runs a session just started ([`Simulator::start`] of `exp`) to the
    /// stop time, as [`Simulator::run_streaming`] does (output points,
    /// `stream`, `progress`). The session owns what it needs: its
    /// simulator, flat model and reduced system may be dropped first
    /// ([`run_once`]).
    pub fn run_to_end(
        mut self,
        exp: &Experiment,
        progress: &mut dyn FnMut(f64),
        mut stream: Option<&mut dyn FnMut(&mut Results)>,
    ) -> Result<Results, Box<Failure>> {
        let session = &mut self;
        let mut results = Results::with_names(session.names.clone());
        let streaming = stream.is_some();
        let mut stream = move |r: &mut Results| {
            if let Some(s) = stream.as_mut() {
                s(r);
            }
        };
        let (steps, output_time) = output_times(exp);
        // Room for the rows up front, but not for an output so large that
        // the run may well be stopped long before it ends (none when
        // the rows are streamed).
        let rows = if streaming { 2 } else { (steps + 1).min(1 << 20) };
        results.times.reserve(rows);
        results.values.reserve(rows.saturating_mul(results.names.len()).min(1 << 26));
        let finish = |session: &mut Session, mut results: Results, error: Option<RunError>| {
            results.stats = session.stats();
            results.events = session.events;
            results.warnings = session.warnings();
            results.terminated = session.discrete.terminated.clone();
            results.event_log = session.discrete.log.take().unwrap_or_default();
            match error {
                None => Ok(results),
                Some(error) => Err(Box::new(Failure { partial: results, error: session.explain(error) })),
            }
        };
        if let Err(e) = session.record(&mut results) {
            return finish(session, results, Some(e));
        }
        stream(&mut results);
        if exp.every_step && session.is_integrated() {
            // Output at every internal step (and at events), up to the stop time.
            while session.time() < session.stop_time() {
                if let Err(e) = session.step().and_then(|_| session.record(&mut results)) {
                    return finish(session, results, Some(e));
                }
                stream(&mut results);
                progress(session.time());
            }
            let end = session.terminal(&mut results);
            return finish(session, results, end.err());
        }
        for tout in (1..=steps).map(output_time) {
            if let Err(e) = session.advance_to(tout).and_then(|_| session.record(&mut results)) {
                return finish(session, results, Some(e));
            }
            stream(&mut results);
            progress(tout);
            if session.discrete.terminated.is_some() {
                return finish(session, results, None);
            }
        }
        if let Err(e) = session.terminal(&mut results) {
            return finish(session, results, Some(e));
        }
        finish(session, results, None)
    }
}

/// One run of a model simulated once (`vibc run`): lowered, initialized,
/// and then the compiled model — the flat model, the reduced system with
/// its expression pool, the lowering's templates — dropped before the
/// integration starts, so that a large model integrates in a fraction of
/// the memory its compilation needed.
pub fn run_once(
    model: FlatModel,
    sys: ReducedSystem,
    exp: &Experiment,
    progress: &mut dyn FnMut(f64),
    stream: Option<&mut dyn FnMut(&mut Results)>,
) -> Result<Results, Box<Failure>> {
    // The consistent start is solved, and the initialization plan
    // dropped, before the integration's tape is made.
    let mut lowering = Lowering::new(&model, sys);
    let names = || recorded_names(lowering.columns.iter().map(|(n, _)| n.as_str()), exp);
    let initialized = lowering.core.initialize(exp, false, &names)?;
    let mut simulator = lowering.finish();
    let session = simulator.start_from(exp, initialized)?;
    drop(simulator);
    drop(model);
    session.run_to_end(exp, progress, stream)
}

/// The lowered model as an evaluator other than IDA needs it (Model
/// Exchange, [`crate::exchange`]): borrowed from the [`Simulator`].
pub(crate) struct Lowered<'a> {
    pub ns: usize,
    /// Residuals, Jacobian entries and outputs, parameter values open.
    pub template: &'a Tape,
    pub residuals: &'a [u32],
    /// (row, column, register, is it the y′ part?)
    pub jacobian: &'a [(usize, usize, u32, bool)],
    /// The column each residual solves for.
    pub matching: &'a [usize],
    /// Every recorded variable, in [`Simulator::variable_names`] order.
    pub outputs: &'a [(String, Column)],
    /// The names of the states, then of the algebraic unknowns.
    pub unknown_names: &'a [String],
    /// Each unknown's nominal value, where the model gives one.
    pub nominals: &'a [Option<f64>],
    pub model: &'a FlatModel,
}

impl Simulator<'_> {
    /// What [`crate::exchange::Exchange`] evaluates.
    pub(crate) fn lowered(&self) -> Lowered<'_> {
        Lowered {
            ns: self.core.ns,
            template: &self.template,
            residuals: &self.residual_regs,
            jacobian: &self.jacobian,
            matching: &self.matching,
            outputs: &self.outputs,
            unknown_names: &self.unknown_names,
            nominals: &self.nominals,
            model: self.core.model,
        }
    }
}

/// Per flat variable the value a tape loads for it, and IDA's y and y′, at
/// the consistent initial point.
pub type InitialPoint = (Vec<f64>, Vec<f64>, Vec<f64>);

/// The consistent initial point of `exp`, as [`Simulator::initial_point`]
/// finds it, without the rest of a simulator (the tapes of the residuals,
/// their Jacobian and the outputs, which are most of a large model's
/// lowering): for a model without events of its own (`when`, `pre`) or
/// external objects, whose initial point is the initialization's solution
/// alone. `None` for the others, which need the simulator. `sys`'s pool
/// grows by the expressions the initialization plan interns.
pub fn initial_point_only(
    model: &FlatModel,
    sys: &mut ReducedSystem,
    exp: &Experiment,
) -> Option<Result<InitialPoint, RunError>> {
    if sys.is_hybrid() || !model.objects.is_empty() {
        return None;
    }
    if let Err(e) = crate::external::attach(&mut sys.pool.functions) {
        return Some(Err(external_error(&e, exp.start)));
    }
    let (positions, ns) = (sys.positions(), sys.states.len());
    let checks = Checks::new(model, sys, &[]);
    let init = crate::solve::init::InitPlan::new(sys, &|s| source(&positions, ns, s));
    let given = run_values(model, sys, exp, None);
    Some(solve_initial_point(model, sys, (PlanUse::Kept(&init), &checks), exp, given))
}

/// Where the tapes read a symbol from: IDA's y and y′, a variable's value
/// (parameters, and what the system knows), or 0 for a known symbol's
/// derivative.
fn source(positions: &vib_compiler::Positions, ns: usize, s: Sym) -> Source {
    match positions.get(s) {
        SymbolPosition::State(k) => Source::Y(k),
        SymbolPosition::Derivative(k) => Source::Yp(k),
        SymbolPosition::Algebraic(j) => Source::Y(ns + j),
        SymbolPosition::Known if s.order == 0 => Source::Var(s.var),
        SymbolPosition::Known => Source::Value(0.0),
    }
}

/// A run's values: parameters (overrides and external objects' handles
/// applied, bindings evaluated again) and start values; and per flat
/// variable the value a tape loads for it (a parameter's value, else its
/// start value).
fn run_values(
    model: &FlatModel,
    sys: &mut ReducedSystem,
    exp: &Experiment,
    objects: Option<&crate::external::Objects>,
) -> (crate::parameters::Values, Vec<f64>) {
    let mut overrides = exp.parameters.clone();
    overrides.extend(objects.iter().flat_map(|o| o.handles.iter().copied()));
    let given = crate::parameters::evaluate(model, &mut sys.pool, &overrides, &exp.starts);
    let values = model
        .variables
        .iter()
        .enumerate()
        .map(|(i, v)| match v.variability {
            Variability::Parameter | Variability::Constant => given.value[i],
            _ => given.start[i],
        })
        .collect();
    (given, values)
}

/// The parameter values checked against their bounds and asserts
/// (E0308), before any work; then the initialization system (fixed
/// starts, initial equations, the DAE itself) solved block by block.
fn solve_initial_point(
    model: &FlatModel,
    sys: &ReducedSystem,
    (init, checks): (PlanUse<'_>, &Checks),
    exp: &Experiment,
    (given, values): (crate::parameters::Values, Vec<f64>),
) -> Result<InitialPoint, RunError> {
    checks.parameters(model, &sys.pool, &given.value, exp.start)?;
    let n = sys.states.len() + sys.algebraic.len();
    let (mut y, mut yp) = (vec![0.0; n], vec![0.0; n]);
    let run = RunModel { model, sys, values: &values };
    match init {
        PlanUse::Kept(plan) => plan.solve(run, &given.start, exp.start, &mut y, &mut yp)?,
        PlanUse::Once(plan) => plan.solve_once(run, &given.start, exp.start, &mut y, &mut yp)?,
    }
    Ok((values, y, yp))
}

/// Why a model's external code is not available (E0510).
fn external_error(e: &crate::external::ExternalError, start: f64) -> RunError {
    RunError::new(report::EXTERNAL, start, e.message.clone())
        .hint("external functions are compiled with the system C compiler (`cc`, or $CC) into vibc's cache")
}

/// What a session needs to check and report, beyond its solver.
struct Context {
    /// Names of IDA's unknowns, for failure reports.
    unknown_names: Vec<String>,
    /// The flat variable of each recorded column.
    recorded_vars: Vec<VarId>,
    /// The columns of the bounded variables (as in `checks.bounded`).
    bounded: Vec<Column>,
    places: Arc<Places>,
    checks: Arc<Checks>,
    assert_regs: Vec<u32>,
    /// Every recordable variable and its flat variable (the Simulator's).
    outputs: Arc<Vec<(String, Column)>>,
    output_vars: Arc<Vec<VarId>>,
    strict_bounds: bool,
    /// Solve the algebraic part at interpolated output times.
    consistent_outputs: bool,
    cancel: Option<CancelToken>,
    rtol: f64,
    /// Per unknown.
    atol: Vec<f64>,
}

/// A simulation in progress, advanced by its owner: the embedding API for
/// co-simulation and stepping (the C API's `vib_session_*`, FMUs).
pub struct Session {
    engine: Engine,
    columns: Vec<Column>,
    names: Vec<String>,
    stop: f64,
    /// Events handled so far.
    pub events: usize,
    /// The model's inputs, which the owner may change as it goes.
    inputs: Option<Inputs>,
    watch: Watch,
    context: Context,
    /// The discrete part, and its state between events.
    plan: Arc<EventPlan>,
    discrete: EventState,
    relation_texts: Arc<Vec<String>>,
    /// Record a row before and after each event ([`Experiment::event_rows`]).
    event_rows: bool,
    /// Rows recorded at events since the last call of `record`.
    pending: Vec<(f64, Vec<f64>)>,
    /// The root functions at the last output time or event restart, where
    /// the next search for a crossing starts.
    roots_at: Option<(f64, Vec<f64>)>,
    /// Since when a root function is muted as rounding noise, if one is.
    muted_since: Option<f64>,
    /// The output interval (how long `--every-step` keeps a root muted).
    interval: f64,
    /// The external objects the run's calls use, alive while it is.
    _objects: Option<Arc<crate::external::Objects>>,
}

/// A model's top-level inputs during a run: live values on the tape
/// ([`Tape::specialize_live`]), which the owner changes as it goes.
pub(crate) struct Inputs {
    /// The top-level `input` variables and their current values.
    values: Vec<(VarId, f64)>,
}

impl Inputs {
    /// For a model with top-level inputs (`None` without), at the values
    /// the run starts with (`loads`, per flat variable).
    pub(crate) fn of(model: &FlatModel, loads: &[f64]) -> Option<Inputs> {
        let values: Vec<(VarId, f64)> = (0..model.variables.len())
            .filter(|i| model.variables[*i].external_input)
            .map(|i| (VarId(i as u32), loads.get(i).copied().unwrap_or(f64::NAN)))
            .collect();
        (!values.is_empty()).then_some(Inputs { values })
    }

    /// The inputs' variables, to keep live when specializing the tape.
    pub(crate) fn vars(inputs: &Option<Inputs>) -> Vec<VarId> {
        inputs.as_ref().map(|i| i.values.iter().map(|(v, _)| *v).collect()).unwrap_or_default()
    }

    /// Sets input `var` to `x` on `tape`; whether the value changed.
    pub(crate) fn set(&mut self, var: VarId, x: f64, tape: &mut Tape) -> Result<bool, Error> {
        let Some(slot) = self.values.iter_mut().find(|(v, _)| *v == var) else {
            return Err(NameError::NotAnInput.into());
        };
        if !x.is_finite() {
            return Err(InvalidValue::Input(x).into());
        }
        if slot.1 == x {
            return Ok(false);
        }
        slot.1 = x;
        tape.set_input(var, x);
        Ok(true)
    }

    /// The current value of input `var`.
    pub(crate) fn value(&self, var: VarId) -> Option<f64> {
        self.values.iter().find(|(v, _)| *v == var).map(|(_, x)| *x)
    }
}

enum Engine {
    Integrated(Box<Ida<Problem>>),
    /// No unknowns: the variables are functions of time (and the time).
    Explicit(Box<Problem>, f64),
}

impl Session {
    /// The current time.
    pub fn time(&self) -> f64 {
        match &self.engine {
            Engine::Integrated(ida) => ida.time(),
            Engine::Explicit(_, t) => *t,
        }
    }

    /// The stop time of the experiment (never passed).
    pub fn stop_time(&self) -> f64 {
        self.stop
    }

    /// The recorded variables' names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    fn is_integrated(&self) -> bool {
        matches!(self.engine, Engine::Integrated(_))
    }

    /// Solver statistics so far.
    pub fn stats(&self) -> Stats {
        match &self.engine {
            Engine::Integrated(ida) => ida.stats(),
            Engine::Explicit(..) => Stats::default(),
        }
    }

    /// The recorded variables at the current time.
    pub fn values(&mut self) -> Vec<f64> {
        let columns = &self.columns;
        match &mut self.engine {
            Engine::Integrated(ida) => {
                let (p, t, y, yp) = ida.problem_at();
                p.tape.run_program(OUTPUTS, t, y, yp);
                columns.iter().map(|c| column_value(c, y, &p.tape)).collect()
            }
            Engine::Explicit(p, t) => {
                p.tape.run_program(OUTPUTS, *t, &[], &[]);
                columns.iter().map(|c| column_value(c, &[], &p.tape)).collect()
            }
        }
    }

    /// Appends the current values to `results` after checking them: a
    /// value that is not finite is an error (E0501) and the row is not
    /// kept; bounds and asserts are checked on the same evaluation.
    /// At the stop time, for a model that reads `terminal()`: the flag is
    /// set, the algebraic part solved again from the states (as after an
    /// event), and the last row recorded again with those values.
    /// `error` with the failure of a function called at run time, when
    /// one failed: its message first (the NaN it gave is its consequence),
    /// where it failed, and the calls with their arguments.
    fn explain(&mut self, error: RunError) -> RunError {
        let failure = match &mut self.engine {
            Engine::Integrated(ida) => ida.problem().tape.function_failure(),
            Engine::Explicit(p, _) => p.tape.function_failure(),
        };
        let Some(f) = failure else { return error };
        let mut d = *error.diagnostic;
        let callee = f.calls.first().map(|c| c.split('(').next().unwrap_or(c).to_string()).unwrap_or_default();
        d.message = format!("the function `{callee}` failed: {}; so {}", f.message, d.message);
        d.labels.push(vib_compiler::diagnostic::Label { span: f.span, message: "failed here".into(), primary: false });
        for c in &f.calls {
            d.notes.push(format!("in {c}"));
        }
        RunError { time: error.time, diagnostic: Box::new(d) }
    }

    fn terminal(&mut self, results: &mut Results) -> Result<(), RunError> {
        let last = results.times.len().checked_sub(1);
        match &mut self.engine {
            Engine::Integrated(ida) => {
                if !ida.problem().tape.has_terminal() {
                    return Ok(());
                }
                ida.problem().tape.set_terminal(true);
                let t = ida.time();
                restart(ida, t, self.stop).map_err(|e| self.context.solver_error(ida, e))?;
                self.after_step(false)?;
            }
            Engine::Explicit(p, _) => {
                if !p.tape.has_terminal() {
                    return Ok(());
                }
                p.tape.set_terminal(true);
            }
        }
        if let Some(row) = last {
            results.truncate(row);
        }
        self.record(results)
    }

    fn record(&mut self, results: &mut Results) -> Result<(), RunError> {
        let mut last_event = None;
        for (t, row) in self.pending.drain(..) {
            last_event = Some(t);
            results.push(t, row);
        }
        let columns = &self.columns;
        let (tape, t, y) = match &mut self.engine {
            Engine::Integrated(ida) => {
                let (p, t, y, yp) = ida.problem_at();
                p.tape.run_program(OUTPUTS, t, y, yp);
                (&p.tape, t, y)
            }
            Engine::Explicit(p, t) => {
                p.tape.run_program(OUTPUTS, *t, &[], &[]);
                (&p.tape, *t, &[][..])
            }
        };
        // An output time at the event just recorded: its row is the row
        // after the event (checked here like any other).
        if last_event.is_some_and(|te| (te - t).abs() <= 1e-12 * (1.0 + t.abs())) {
            results.truncate(results.times.len() - 1);
        }
        let row = results.times.len();
        results.push(t, columns.iter().map(|c| column_value(c, y, tape)));
        let ctx = &self.context;
        if let Some(k) = watch::first_not_finite(results.row(row)) {
            let value = results.row(row)[k];
            results.truncate(row);
            let var = ctx.recorded_vars[k];
            let name = &results.names[k];
            return Err(RunError::new(report::NOT_FINITE, t, format!("`{name}` is {} at t = {t}", fmt_value(value)))
                .at_place(ctx.places.variables.get(var.0 as usize).and_then(Option::as_ref), &format!("`{name}` is computed here"))
                .hint(format!("the results up to the last point where every value was finite are kept; look for a division by zero or a function outside its domain (sqrt, log, …) in the equations that give `{name}`")));
        }
        for (k, (b, c)) in ctx.checks.bounded.iter().zip(&ctx.bounded).enumerate() {
            let x = column_value(c, y, tape);
            let atol = match c {
                Column::Y(i, _) => ctx.atol.get(*i).copied().unwrap_or(0.0),
                _ => 0.0,
            };
            self.watch.bound(k, b, x, t, ctx.rtol, atol, ctx.strict_bounds)?;
        }
        for (k, (a, reg)) in ctx.checks.asserts.iter().zip(&ctx.assert_regs).enumerate() {
            if tape.reg(*reg) == 0.0 && a.warning {
                self.watch.assert_false(k, t);
            } else if tape.reg(*reg) == 0.0 {
                return Err(RunError::new(
                    watch::ASSERT_FAILED,
                    t,
                    format!("assertion failed at t = {t}: {}", a.message),
                )
                .at(Some(a.span), "this condition became false"));
            }
        }
        if let Engine::Integrated(ida) = &self.engine {
            self.watch.states(&ida.y()[..ida.y().len().min(ida.problem_ref().ns)]);
        }
        Ok(())
    }

    /// The warnings of the run so far (W05xx): bounds left, motions too
    /// small for the tolerances, output points left interpolated.
    pub fn warnings(&self) -> Vec<Diagnostic> {
        let ctx = &self.context;
        let ns = match &self.engine {
            Engine::Integrated(ida) => ida.problem_ref().ns,
            Engine::Explicit(..) => 0,
        };
        let mut w = self.watch.warnings(
            &ctx.checks,
            &ctx.unknown_names[..ns.min(ctx.unknown_names.len())],
            ctx.rtol,
            &ctx.atol,
        );
        w.extend(self.discrete.warnings.iter().cloned());
        w
    }

    /// The `terminate` that ended the run (its time and message), if one did.
    pub fn terminated(&self) -> Option<&(f64, String)> {
        self.discrete.terminated.as_ref()
    }

    /// The events so far, when the experiment asked for a log.
    pub fn event_log(&self) -> &[crate::solve::events::EventRecord] {
        self.discrete.log.as_deref().unwrap_or(&[])
    }

    /// Sets a top-level `input` of the model to `x` from now on (held
    /// until set again, as a co-simulation master's zero-order hold): a
    /// live value on the tape, changed in place. A change is a
    /// discontinuity: the integration restarts here from consistent
    /// values, as at an event.
    pub fn set_input(&mut self, var: VarId, x: f64) -> Result<(), Error> {
        let Some(inputs) = &mut self.inputs else { return Err(NameError::NoInputs.into()) };
        let stop = self.stop;
        match &mut self.engine {
            Engine::Integrated(ida) if !self.plan.is_empty() => {
                // In a hybrid model the change is an event: the left limits
                // first, then the event iteration with the new value.
                let tol = Tolerances { rtol: self.context.rtol, atol: &self.context.atol };
                let mut host = events::IdaHost { ida, solve: events::Restart { stop, tol } };
                let before = events::left_limits(&self.plan, &mut self.discrete, &mut host);
                if !inputs.set(var, x, &mut host.ida.problem().tape)? {
                    return Ok(());
                }
                self.events += 1;
                events::iterate(&self.plan, &mut self.discrete, &mut host, events::Cause::Input, before)
                    .map_err(Error::from)
            }
            Engine::Integrated(ida) => {
                let t = ida.time();
                if !inputs.set(var, x, &mut ida.problem().tape)? {
                    return Ok(());
                }
                restart(ida, t, stop).map_err(|e| RunError::from(e).into())
            }
            Engine::Explicit(p, _) => inputs.set(var, x, &mut p.tape).map(|_| ()),
        }
    }

    /// The current value of a top-level input.
    pub fn input(&self, var: VarId) -> Option<f64> {
        self.inputs.as_ref()?.value(var)
    }

    /// Integrates to `tout` (at most the stop time), handling events on
    /// the way; the values there are made consistent (the states from
    /// IDA's interpolation, the algebraic part solved from them, see
    /// `consistent.rs`). On failure the session stays at the last
    /// time reached.
    pub fn advance_to(&mut self, tout: f64) -> Result<(), RunError> {
        if !tout.is_finite() {
            return Err(RunError::new(
                report::SOLVER,
                self.time(),
                format!("the time to advance to must be finite (it is {tout})"),
            ));
        }
        let tout = tout.min(self.stop);
        self.check_cancel()?;
        if self.discrete.terminated.is_some() {
            return Ok(());
        }
        let ida = match &mut self.engine {
            Engine::Explicit(_, t) => {
                *t = tout.max(*t);
                return Ok(());
            }
            Engine::Integrated(ida) => ida,
        };
        if tout <= ida.time() {
            return Ok(());
        }
        ida.problem().not_finite = None;
        loop {
            let Engine::Integrated(ida) = &mut self.engine else { return Ok(()) };
            let from = ida.time();
            match ida.solve_to(tout) {
                Ok(Reached::Time(_)) => {
                    if !self.crossing_before(from, tout)? {
                        break;
                    }
                }
                Ok(Reached::Root(t, info)) => {
                    let t = self.event(from, t, &info)?;
                    // An event exactly at the requested time (or a
                    // `terminate`): it is reached.
                    if t >= tout - 1e-12 * (1.0 + tout.abs()) || self.discrete.terminated.is_some() {
                        return self.after_step(false);
                    }
                }
                Err(e) => return Err(self.context.solver_error(ida, e)),
            }
        }
        self.after_step(true)
    }

    /// One internal step of the integrator (or to the next event).
    fn step(&mut self) -> Result<(), RunError> {
        self.check_cancel()?;
        let Engine::Integrated(ida) = &mut self.engine else { return Ok(()) };
        ida.problem().not_finite = None;
        let from = ida.time();
        match ida.step_towards(self.stop) {
            // A root muted as rounding noise is looked at again once a step
            // ends an output interval after it was muted, as after an output
            // time (after every step, noise would come back at every step).
            Ok(Reached::Time(t)) if self.muted_since.is_some_and(|m| t >= m + self.interval) => {
                self.crossing_before(from, t)?;
            }
            Ok(Reached::Time(_)) => {}
            Ok(Reached::Root(t, info)) => {
                self.event(from, t, &info)?;
            }
            Err(e) => return Err(self.context.solver_error(ida, e)),
        }
        self.after_step(false)
    }

    /// After IDA returned: at an interpolated output time (`interpolated`)
    /// the algebraic part is solved from the states; then every unknown
    /// and derivative must be finite.
    fn after_step(&mut self, interpolated: bool) -> Result<(), RunError> {
        let Engine::Integrated(ida) = &mut self.engine else { return Ok(()) };
        if interpolated && self.context.consistent_outputs {
            let tol = Tolerances { rtol: self.context.rtol, atol: &self.context.atol };
            let (p, t, y, yp) = ida.problem_at_mut();
            if p.projector.project(&mut p.tape, t, y, yp, tol).is_err() {
                self.watch.interpolated(t);
            }
        }
        let (t, y, yp) = (ida.time(), ida.y(), ida.yp());
        let ns = ida.problem_ref().ns;
        let bad = watch::first_not_finite(y)
            .map(|k| (k, false, y[k]))
            .or_else(|| watch::first_not_finite(yp).map(|k| (k, true, yp[k])));
        if let Some((k, derivative, value)) = bad {
            let name = unknown_name(&self.context.unknown_names, k);
            let name = if derivative && k < ns { format!("der({name})") } else { name };
            return Err(RunError::new(report::NOT_FINITE, t, format!("`{name}` is {} at t = {t}", fmt_value(value)))
                .at_place(
                    self.context.places.unknowns.get(k).and_then(Option::as_ref),
                    &format!("`{name}` is solved from this equation"),
                ));
        }
        self.check_cancel()
    }

    /// An error (E0504) if the run was asked to stop.
    fn check_cancel(&self) -> Result<(), RunError> {
        match &self.context.cancel {
            Some(c) if c.is_cancelled() => Err(interrupted(self.time(), c)),
            _ => Ok(()),
        }
    }
}

impl Context {
    /// What an IDA failure is reported as: an interruption if the run was
    /// cancelled (IDA saw it as a failing residual), a value that is not
    /// finite if a residual was NaN or infinite just before (E0501, at its
    /// equation), else the solver's failure (E0505) with the unknowns that
    /// dominated its error estimate.
    fn solver_error(&self, ida: &mut Ida<Problem>, mut e: IdaError) -> RunError {
        if let Some(c) = self.cancel.as_ref().filter(|c| c.is_cancelled()) {
            return interrupted(ida.time(), c);
        }
        // A value that was not finite at or after the time IDA got stuck
        // is why it got stuck (one before it was stepped around).
        if let Some(nf) = ida.problem().not_finite.take().filter(|nf| nf.t >= e.time - 1e-12 * (1.0 + e.time.abs())) {
            return self.not_finite_at(ida.problem(), &nf, &e);
        }
        e.culprits =
            ida.worst_unknowns(3).into_iter().map(|(i, x)| (unknown_name(&self.unknown_names, i), x)).collect();
        e.into()
    }
}

impl Context {
    /// E0501 for residual `nf.row`, not finite at (t, y, y′) where IDA
    /// gave up: pointed at the variable computed first (in evaluation
    /// order) among those that are not finite there, which is where NaN or
    /// ±Inf came from (`f = sqrt(s)` rather than the equation of motion
    /// that uses `f`); else at the residual's own equation.
    fn not_finite_at(&self, p: &mut Problem, nf: &NotFinite, e: &IdaError) -> RunError {
        let NotFinite { t, row, ref y, ref yp } = *nf;
        // Every node (only on this failure path: no program of its own).
        p.tape.run(t, y, yp);
        let first = self
            .outputs
            .iter()
            .zip(self.output_vars.iter())
            .filter(|((_, c), _)| !column_value(c, y, &p.tape).is_finite())
            .min_by_key(|(_, v)| self.places.rank.get(v.0 as usize).copied().unwrap_or(u32::MAX));
        let hint = "the results up to the last finite point are kept; look for a division by zero or a function outside its domain (sqrt, log, …) here";
        if let Some(((name, c), v)) = first {
            let value = column_value(c, y, &p.tape);
            return RunError::new(
                report::NOT_FINITE,
                t,
                format!(
                    "`{name}` became {} at t = {t}; the solver could not step past it ({})",
                    fmt_value(value),
                    e.flag
                ),
            )
            .at_place(
                self.places.variables.get(v.0 as usize).and_then(Option::as_ref),
                &format!("`{name}` is computed here"),
            )
            .hint(hint);
        }
        let col = p.matching.get(row).copied().unwrap_or(usize::MAX);
        let name = unknown_name(&self.unknown_names, col);
        let name = if col < p.ns { format!("der({name})") } else { name };
        RunError::new(
            report::NOT_FINITE,
            t,
            format!(
                "the equation solved for `{name}` is not finite at t = {t}: the solver could not step past it ({})",
                e.flag
            ),
        )
        .at_place(self.places.rows.get(row), "this equation gives NaN or an infinite value")
        .hint(hint)
    }
}

/// The run was cancelled at `t`.
fn interrupted(t: f64, c: &CancelToken) -> RunError {
    let why = match c.reason() {
        2 => " (SIGINT)".to_string(),
        15 => " (SIGTERM)".to_string(),
        _ => String::new(),
    };
    RunError::new(report::INTERRUPTED, t, format!("interrupted{why} at t = {t}"))
}

/// NaN, +Inf or −Inf, as a message says it.
fn fmt_value(x: f64) -> &'static str {
    if x.is_nan() {
        "NaN"
    } else if x > 0.0 {
        "+Inf"
    } else {
        "−Inf"
    }
}

impl Session {
    /// An event at `t` (the root functions that crossed in `info`): the
    /// crossed relations switch; in a hybrid model the event iteration
    /// runs (with the rows before and after recorded), else IDA restarts
    /// from consistent values.
    fn event(&mut self, from: f64, t: f64, info: &[i32]) -> Result<f64, RunError> {
        let Engine::Integrated(ida) = &mut self.engine else { return Ok(t) };
        let tol = Tolerances { rtol: self.context.rtol, atol: &self.context.atol };
        let (t, info) = events::relocate_crossing(ida, from, t, info, tol);
        self.event_at(t, &info)
    }

    /// The event at the start of the integration, after the
    /// initialization: with the initialization's values as the row before
    /// it when it changes them (an output at the start then has two rows,
    /// as at any event).
    fn begin_integration(&mut self) -> Result<(), RunError> {
        let Engine::Integrated(ida) = &mut self.engine else { return Ok(()) };
        let before = self.event_rows.then(|| current_row(&self.columns, ida));
        let tol = Tolerances { rtol: self.context.rtol, atol: &self.context.atol };
        let mut host = events::IdaHost { ida, solve: events::Restart { stop: self.stop, tol } };
        events::begin_integration(&self.plan, &mut self.discrete, &mut host)?;
        let bits = |row: &[f64]| row.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
        if let Some(row) = before {
            let after = current_row(&self.columns, ida);
            if bits(&row) != bits(&after) {
                self.pending.push((ida.time(), row));
                self.pending.push((ida.time(), after));
            }
        }
        Ok(())
    }

    /// After an output time `tout` reached from `from`: a crossing in
    /// between that IDA's polynomial put after `tout` (so no root yet),
    /// seen on consistent values at both ends, is an event where it is.
    /// Whether there was one (then IDA is at it, and goes on from there).
    fn crossing_before(&mut self, from: f64, tout: f64) -> Result<bool, RunError> {
        let Engine::Integrated(ida) = &mut self.engine else { return Ok(false) };
        let tol = Tolerances { rtol: self.context.rtol, atol: &self.context.atol };
        let at_from = self.roots_at.take().filter(|(t, _)| *t == from).map(|(_, g)| g);
        let was_muted = ida.problem().tape.unmute_roots();
        self.muted_since = None;
        match events::crossing_between(ida, from, at_from, &was_muted, tout, tol) {
            events::Between::Event(t, info) => self.event_at(t, &info).map(|_| true),
            events::Between::Quiet(g) => {
                self.roots_at = g.map(|g| (tout, g));
                Ok(false)
            }
        }
    }

    /// The event at `t`; then the root functions at the restart, for the
    /// next [`Session::crossing_before`].
    fn event_at(&mut self, t: f64, info: &[i32]) -> Result<f64, RunError> {
        let t = self.handle_event(t, info)?;
        if let Engine::Integrated(ida) = &mut self.engine {
            self.roots_at = Some((ida.time(), events::roots_here(ida)));
        }
        Ok(t)
    }

    fn handle_event(&mut self, t: f64, info: &[i32]) -> Result<f64, RunError> {
        self.events += 1;
        let Engine::Integrated(ida) = &mut self.engine else { return Ok(t) };
        if self.plan.is_empty() {
            on_event(ida, t, info, self.stop).map_err(|e| self.context.solver_error(ida, e))?;
            if let Some(log) = self.discrete.log.as_mut() {
                // No `when`s, no discrete state: the event is the relations
                // that switched.
                let p = ida.problem();
                let causes = (0..info.len())
                    .filter(|k| info[*k] != 0)
                    .map(|k| events::crossing_text(&p.tape, &self.relation_texts, k).1)
                    .collect();
                log.push(events::EventRecord {
                    time: t,
                    causes,
                    fired: Vec::new(),
                    changed: Vec::new(),
                    iterations: 1,
                });
            }
            return Ok(t);
        }
        // A root function that crossed back to the side its relation is
        // held on switches nothing: the last event's values, solved again,
        // left it a rounding error across (a relation on a derivative, say),
        // and IDA's own values at the root are on the right side. Not an
        // event: IDA restarts from its own values, so that it does not
        // find the same crossing again at once.
        // A crossing of rounding noise around a threshold is muted until the
        // next output time (`events::noise_crossings`), where it is looked
        // at again.
        let mut info = info.to_vec();
        let tol = Tolerances { rtol: self.context.rtol, atol: &self.context.atol };
        let noise = {
            let mut host = events::IdaHost { ida, solve: events::Restart { stop: self.stop, tol } };
            events::noise_crossings(&mut host, &info)
        };
        for k in noise {
            ida.problem().tape.mute_root(k);
            info[k] = 0;
            self.muted_since.get_or_insert(t);
        }
        let info = &info[..];
        let p = ida.problem();
        let switches = info
            .iter()
            .enumerate()
            .any(|(k, dir)| *dir != 0 && p.tape.crossing_value(k, *dir > 0) != p.tape.held_value(k));
        if !switches {
            self.events -= 1;
            // Still counted against chattering: a crossing that keeps
            // coming back at once must not hang the run.
            let again: Vec<(usize, String, bool)> = (0..info.len())
                .filter(|k| info[*k] != 0)
                .map(|k| {
                    let r = p.tape.relation_of_root(k);
                    (r, self.relation_texts.get(r).cloned().unwrap_or_default(), p.tape.held_value(k))
                })
                .collect();
            events::check_chattering(&mut self.discrete, t, &again)?;
            return ida.reinit().map(|_| t).map_err(|e| self.context.solver_error(ida, e));
        }
        if self.event_rows {
            let row = current_row(&self.columns, ida);
            self.pending.push((t, row));
        }
        let tol = Tolerances { rtol: self.context.rtol, atol: &self.context.atol };
        let mut host = events::IdaHost { ida, solve: events::Restart { stop: self.stop, tol } };
        let before = events::left_limits(&self.plan, &mut self.discrete, &mut host);
        let p = host.ida.problem();
        let mut crossed = Vec::new();
        let mut took = Vec::new();
        for (k, dir) in info.iter().enumerate() {
            if *dir != 0 {
                p.tape.cross(k, *dir > 0);
                let (r, cause) = events::crossing_text(&p.tape, &self.relation_texts, k);
                crossed.push((r, cause));
                took.push((r, self.relation_texts.get(r).cloned().unwrap_or_default(), p.tape.modes[r]));
            }
        }
        events::check_chattering(&mut self.discrete, t, &took)?;
        events::iterate(&self.plan, &mut self.discrete, &mut host, events::Cause::Crossed(&crossed), before)?;
        let ida = host.ida;
        if let Some((tt, _)) = self.discrete.terminated {
            self.stop = tt;
            ida.set_stop_time(tt);
        }
        if self.event_rows {
            let row = current_row(&self.columns, ida);
            self.pending.push((t, row));
        }
        Ok(t)
    }
}

/// The recorded columns at IDA's current point.
fn current_row(columns: &[Column], ida: &mut Ida<Problem>) -> Vec<f64> {
    let (p, t, y, yp) = ida.problem_at();
    p.tape.run_program(OUTPUTS, t, y, yp);
    columns.iter().map(|c| column_value(c, y, &p.tape)).collect()
}

/// An event: switch the relations that crossed, then restart from
/// consistent values.
fn on_event(ida: &mut Ida<Problem>, t: f64, info: &[i32], stop: f64) -> Result<(), IdaError> {
    let p = ida.problem();
    for (k, dir) in info.iter().enumerate() {
        if *dir != 0 {
            p.tape.cross(k, *dir > 0);
        }
    }
    restart(ida, t, stop)
}

/// Restarts IDA at `t` from consistent values (after an event or an input
/// change), its consistent-initial-condition solve aimed just past `t`.
fn restart(ida: &mut Ida<Problem>, t: f64, stop: f64) -> Result<(), IdaError> {
    let tout1 = t + (1e-6 * (1.0 + t.abs())).min((stop - t).max(1e-12));
    ida.restart(tout1)
}

/// The largest |time| a run may have: far beyond any physical time, and
/// far below where IDA's step and root-finding arithmetic overflows (a run
/// to 4.5e307 s looped forever in `IDARootfind`).
const MAX_TIME: f64 = 1e100;

/// The experiment's times are finite, in order and within ±[`MAX_TIME`].
fn check_times(exp: &Experiment) -> Result<(), InvalidValue> {
    let ok = |t: f64| t.is_finite() && t.abs() <= MAX_TIME;
    if !(ok(exp.start) && ok(exp.stop)) {
        return Err(InvalidValue::Times { start: exp.start, stop: exp.stop });
    }
    if exp.stop < exp.start {
        return Err(InvalidValue::StopBeforeStart { start: exp.start, stop: exp.stop });
    }
    Ok(())
}

/// The output times: start, every interval, and the stop time; as their
/// number of intervals and output time k (0 ≤ k ≤ steps).
fn output_times(exp: &Experiment) -> (usize, impl Fn(usize) -> f64) {
    let steps = ((exp.stop - exp.start) / exp.interval).round().max(1.0) as usize;
    let (start, stop, interval) = (exp.start, exp.stop, exp.interval);
    (steps, move |k: usize| if k == steps { stop } else { start + k as f64 * interval })
}

/// An output column's value after the output program ran.
pub(crate) fn column_value(c: &Column, y: &[f64], tape: &Tape) -> f64 {
    match c {
        Column::Y(k, sign) => sign * y[*k],
        Column::Reg(r, sign) => sign * tape.reg(*r),
        // Lowered to registers when the tape is built.
        Column::Expr(..) => f64::NAN,
    }
}

/// The column for output `i`, following one alias step.
fn resolve(outputs: &[Output], i: usize, ns: usize) -> Option<Column> {
    let direct = |o: &Output, sign: f64| match o {
        Output::State(k) => Some(Column::Y(*k, sign)),
        Output::Algebraic(j) => Some(Column::Y(ns + j, sign)),
        Output::Known(e) | Output::Observed(e) => Some(Column::Expr(*e, sign)),
        _ => None,
    };
    match &outputs[i] {
        Output::Alias { sign, of } => direct(&outputs[of.0 as usize], *sign),
        o => direct(o, 1.0),
    }
}

fn unknown_name(names: &[String], i: usize) -> String {
    names.get(i).cloned().unwrap_or_else(|| format!("unknown {i}"))
}
