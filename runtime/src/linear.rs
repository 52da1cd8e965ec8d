//! Vibration analysis on the compiled model: linearization, modal analysis
//! and frequency response.
//!
//! In: a flat model, the names of its inputs (input connector variables,
//! cut from what drives them, or parameters) and outputs (any variable),
//! and an operating point (where, and optionally the values at which to
//! hold cut inputs). Out: the linear model of deviations from that point,
//! from the analytic Jacobian of the reduced index-1 system: with
//! w = (x', z) the unknowns the integrator solves for,
//! `F_w dw = −(F_x dx + Σ_k F_u⁽ᵏ⁾ du⁽ᵏ⁾)` — a cut input enters with the
//! derivatives index reduction took of it (a prescribed position's velocity
//! in a damper) — so `x' = A x + Σ_k B_k u⁽ᵏ⁾`, and an output
//! `y = g(x, w, u⁽ᵏ⁾)`. When derivatives of an input enter, the states are
//! shifted, `x̃ = x − Σ_k M_k u⁽ᵏ⁻¹⁾`, so that `x̃' = A x̃ + B u,
//! y = C x̃ + D u` holds exactly; an output that depends on an input's
//! derivatives itself (an improper transfer function) has no such form:
//! [`linearize`] refuses it and says why, and the frequency response keeps
//! the polynomial part. Also the operating point itself (the inputs' held
//! values and where they came from, the states that moved from their start
//! values, warnings such as W0501 for a time-varying driver frozen), the
//! modes (eigenvalues and eigenvectors of A, rigid-body ones recognized
//! relative to the spectrum) and G(jω), from the state space or from the
//! sparse linearized DAE, where an input's k-th derivative is (jω)^k·u.
//! Must not: print (warnings are returned), or integrate itself (the
//! operating point at a time comes from `Simulator::run`).

use crate::error::{AnalysisError, Error, InvalidValue, NameError};
use crate::simulate::{Experiment, Simulator};
use crate::sparse::SparseFactor;
pub use faer::{c64, Mat};
use vib_compiler::flatten::flat::{Causality, FExpr, FlatModel, OriginKind, VarId, Variability};
use vib_compiler::structure::reduced::{reduce_model, Output, ReducedSystem};
use vib_compiler::symbolic::{ExprId, Sym};

/// Where to linearize.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OperatingPoint {
    /// The consistent initial point of the experiment (default).
    Start,
    /// An equilibrium: all state derivatives zero, from the start values.
    Steady,
    /// The state a simulation reaches at this time.
    Time(f64),
}

impl std::str::FromStr for OperatingPoint {
    type Err = Error;
    fn from_str(s: &str) -> Result<OperatingPoint, Error> {
        match s {
            "start" => Ok(OperatingPoint::Start),
            "steady" => Ok(OperatingPoint::Steady),
            t => t
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .map(OperatingPoint::Time)
                .ok_or_else(|| InvalidValue::OperatingPoint(t.to_string()).into()),
        }
    }
}

impl OperatingPoint {
    /// `start`, `steady` or the time, as the command line writes it.
    pub fn name(self) -> String {
        match self {
            OperatingPoint::Start => "start".into(),
            OperatingPoint::Steady => "steady".into(),
            OperatingPoint::Time(t) => format!("{t}"),
        }
    }
}

/// A linear model `x' = A x + B u, y = C x + D u` (deviations from the
/// operating point).
#[derive(Clone, Debug)]
pub struct Linear {
    pub states: Vec<String>,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    pub a: Mat<f64>,
    pub b: Mat<f64>,
    pub c: Mat<f64>,
    pub d: Mat<f64>,
    /// When derivatives of an input drive the states (a prescribed
    /// position acting through a damper), A, B, C, D are of the shifted
    /// states `x̃ = x − Σ_k M_k u⁽ᵏ⁻¹⁾`: `shift[k − 1]` is M_k (states ×
    /// inputs). Empty when no derivative of an input enters.
    pub shift: Vec<Mat<f64>>,
    /// The part of G(s) that grows with s, `Σ_k P_k s^k` (`improper[k − 1]`
    /// is P_k, outputs × inputs): non-zero only when an output depends on
    /// an input's derivatives directly, and then the model has no
    /// state-space form ([`linearize`] refuses; [`linearize_sparse`] keeps
    /// it for the frequency response). Empty when no derivative enters.
    pub improper: Vec<Mat<f64>>,
    /// The operating point asked for, its time, and the states' values
    /// there and at the start of the experiment.
    pub at: OperatingPoint,
    pub time: f64,
    pub point: Vec<f64>,
    pub start: Vec<f64>,
    /// The inputs held constant at the operating point: every cut input
    /// (an analysed one or one given a value), and the model's own drives
    /// that vary with time (frozen at their value there).
    pub held: Vec<Held>,
    /// What the operating point hides (W0501: a driver that varies with
    /// time was frozen), for the caller to show.
    pub warnings: Vec<Warning>,
    /// Whether the matrices depend on the operating point (a nonlinear
    /// model): a linear model's are the same about any point, so a frozen
    /// drive only moves the point (no W0501).
    pub depends_on_point: bool,
    /// For each state, the state it is the derivative of (`v` of `s` when
    /// `der(s) = v`), so that mode shapes can show positions only.
    pub velocity_of: Vec<Option<usize>>,
    /// The linearized DAE itself, sparse: what large frequency responses
    /// solve instead of forming (jωI − A)⁻¹.
    pub pencil: Pencil,
}

/// An input held constant at the operating point.
#[derive(Clone, Debug, PartialEq)]
pub struct Held {
    pub name: String,
    pub value: f64,
    pub by: HeldBy,
    /// One of the linearization's inputs (a column of B).
    pub analysed: bool,
}

/// Where a held input's value came from.
#[derive(Clone, Debug, PartialEq)]
pub enum HeldBy {
    /// A parameter taken as an input: its value.
    Parameter,
    /// A top-level `input` of the model: its start value.
    TopLevel,
    /// The value the caller chose (`--input-value`).
    Chosen,
    /// Its driver's value at the operating time: the driver (the other
    /// side of its connection), and whether that varies with time (then
    /// the value was frozen there, and a W0501 warning says so).
    Driver { driver: String, varies: bool },
}

/// A warning about the operating point, with its stable code.
#[derive(Clone, Debug, PartialEq)]
pub struct Warning {
    pub code: &'static str,
    pub message: String,
    pub hint: String,
}

impl Linear {
    /// The states whose value at the operating point differs from their
    /// start value (beyond rounding): (index, start, value).
    pub fn moved(&self) -> Vec<(usize, f64, f64)> {
        let scale = self.start.iter().chain(&self.point).fold(0.0f64, |m, x| m.max(x.abs()));
        (0..self.point.len())
            .map(|k| (k, self.start.get(k).copied().unwrap_or(f64::NAN), self.point[k]))
            .filter(|(_, x0, x)| !((x - x0).abs() <= 1e-9 * (x0.abs() + x.abs()) || (x - x0).abs() <= 1e-14 * scale))
            .collect()
    }

    /// The operating point as JSON: `{"at", "time", "inputs": [{"name",
    /// "value", "source", "driver", "frozen", "analysed"}], "states":
    /// {name: value}, "moved": {name: {"start", "value"}}, "warnings":
    /// [{"code", "message", "hint"}]}`.
    pub fn operating_point_json(&self) -> serde_json::Value {
        use serde_json::json;
        let inputs: Vec<serde_json::Value> = self
            .held
            .iter()
            .map(|h| {
                let (source, driver, frozen) = match &h.by {
                    HeldBy::Parameter => ("parameter", None, false),
                    HeldBy::TopLevel => ("top-level input", None, false),
                    HeldBy::Chosen => ("chosen", None, false),
                    HeldBy::Driver { driver, varies } => ("driver", Some(driver.clone()), *varies),
                };
                json!({ "name": h.name, "value": h.value, "source": source, "driver": driver, "frozen": frozen, "analysed": h.analysed })
            })
            .collect();
        let states: serde_json::Map<String, serde_json::Value> =
            self.states.iter().zip(&self.point).map(|(n, x)| (n.clone(), json!(x))).collect();
        let moved: serde_json::Map<String, serde_json::Value> = self
            .moved()
            .into_iter()
            .map(|(k, x0, x)| (self.states[k].clone(), json!({ "start": x0, "value": x })))
            .collect();
        let warnings: Vec<serde_json::Value> =
            self.warnings.iter().map(|w| json!({ "code": w.code, "message": w.message, "hint": w.hint })).collect();
        let at = match self.at {
            OperatingPoint::Time(t) => json!(t),
            other => json!(other.name()),
        };
        json!({ "at": at, "time": self.time, "inputs": inputs, "states": states, "moved": moved, "warnings": warnings })
    }
}

/// The linearized reduced system `F_x X + jω F_x′ X + F_z Z = −Σ_k (jω)^k F_u⁽ᵏ⁾ U`
/// (rows: the residuals in BLT order; columns: the states, then the
/// algebraic unknowns) and each output's
/// `g_x X + jω g_x′ X + g_z Z + Σ_k (jω)^k g_u⁽ᵏ⁾ U`.
#[derive(Clone, Debug, Default)]
pub struct Pencil {
    /// (row, column, F_x, F_x′) for state columns; (row, column, F_z, 0)
    /// for algebraic ones.
    pub entries: Vec<(usize, usize, f64, f64)>,
    /// Per input: (row, k, ∂F/∂u⁽ᵏ⁾), the input's k-th derivative.
    pub inputs: Vec<Vec<(usize, u8, f64)>>,
    /// Per output: (column, ∂g/∂x or ∂g/∂z, ∂g/∂x′) and per input
    /// (k, ∂g/∂u⁽ᵏ⁾).
    pub outputs: Vec<PencilOutput>,
    /// The column each row is solved for (the BLT matching).
    pub matching: Vec<usize>,
}

/// One output's row of the pencil: (column, ∂g/∂x or ∂g/∂z, ∂g/∂x′) for
/// the columns it depends on, and per input (k, ∂g/∂u⁽ᵏ⁾).
pub type PencilOutput = (Vec<(usize, f64, f64)>, Vec<Vec<(u8, f64)>>);

/// How to linearize, beyond where.
#[derive(Clone, Debug, Default)]
pub struct Options {
    /// Values at which to hold cut inputs (name, value) instead of their
    /// drivers' values at the operating time. An input connector named
    /// here but not among the inputs is cut and held too (so that, say,
    /// the modes about an undriven equilibrium can be asked for).
    pub input_values: Vec<(String, f64)>,
    /// A state-space model is wanted: always dense, and an error where
    /// there is none (an output depends on an input's derivatives).
    /// Otherwise above 64 states only the sparse [`Pencil`] is built.
    pub state_space: bool,
}

/// Linearizes `model` about `at`; `exp` gives the start time and parameter
/// values. An error where the outputs have no state-space form.
pub fn linearize(
    model: &FlatModel,
    inputs: &[String],
    outputs: &[String],
    at: OperatingPoint,
    exp: &Experiment,
) -> Result<Linear, Error> {
    linearize_with(model, inputs, outputs, at, exp, &Options { state_space: true, ..Options::default() })
}

/// As [`linearize`], but above 64 states only the sparse [`Pencil`] is
/// built (A, B, C, D are left empty): what a frequency response of a large
/// model needs, without the O(n³) dense state-space form. An output that
/// depends on an input's derivatives is kept (in [`Linear::improper`]).
pub fn linearize_sparse(
    model: &FlatModel,
    inputs: &[String],
    outputs: &[String],
    at: OperatingPoint,
    exp: &Experiment,
) -> Result<Linear, Error> {
    linearize_with(model, inputs, outputs, at, exp, &Options::default())
}

/// Linearizes `model` about `at` with `options`.
pub fn linearize_with(
    model: &FlatModel,
    inputs: &[String],
    outputs: &[String],
    at: OperatingPoint,
    exp: &Experiment,
    options: &Options,
) -> Result<Linear, Error> {
    // The variables to cut: the inputs, then those only given a value.
    let mut cut_names: Vec<String> = inputs.to_vec();
    for (name, v) in &options.input_values {
        if !v.is_finite() {
            return Err(InvalidValue::InputValue { name: name.clone(), value: *v }.into());
        }
        if !cut_names.contains(name) {
            cut_names.push(name.clone());
        }
    }
    let (cut, cut_vars, drivers) = cut_inputs(model, &cut_names)?;
    let chosen = |id: VarId| {
        options.input_values.iter().rev().find(|(n, _)| *n == model.variables[id.0 as usize].name).map(|(_, v)| *v)
    };
    for &id in &cut_vars {
        let v = &model.variables[id.0 as usize];
        if chosen(id).is_some() && matches!(v.variability, Variability::Parameter | Variability::Constant) {
            return Err(NameError::ParameterAsInput { name: v.name.clone() }.into());
        }
    }
    let input_vars = &cut_vars[..inputs.len()];
    let mut warnings = Vec::new();
    let sys = reduce_model(&cut, &mut warnings).map_err(|d| AnalysisError::Reduce(d.message))?;
    let mut sim = Simulator::new(&cut, sys.clone());
    // The cut model's parameter and start values (a chosen input value is
    // the input's start), and its initial point.
    let mut cut_exp = exp.clone();
    cut_exp.starts.extend(cut_vars.iter().filter_map(|&id| chosen(id).map(|x| (id, x))));
    let (mut values, mut y, mut yp) = sim.initial_point(&cut_exp)?;
    let mut sys = sys;
    let ns = sys.states.len();
    let states: Vec<String> = sys.states.iter().map(|s| sys.sym_name(*s)).collect();
    let lin = Jacobians::new(&mut sys, input_vars);
    let mut start = y[..ns].to_vec();
    // The operating point is the model's own, with its inputs driven as
    // they are: simulate the model as written to the chosen time (an
    // instant for `start` and `steady`), and take the states and the cut
    // inputs' values there (unless a value was chosen).
    let time = match at {
        OperatingPoint::Time(t) if t < exp.start => {
            return Err(InvalidValue::OperatingTime { time: t, start: exp.start }.into())
        }
        OperatingPoint::Time(t) => t,
        _ => exp.start,
    };
    let is_driven = |id: VarId| {
        let v = &model.variables[id.0 as usize];
        !matches!(v.variability, Variability::Parameter | Variability::Constant)
            && !v.external_input
            && chosen(id).is_none()
    };
    let driven: Vec<usize> = cut_vars.iter().filter(|id| is_driven(**id)).map(|id| id.0 as usize).collect();
    let mut uncut: Option<ReducedSystem> = None;
    if !driven.is_empty() || time > exp.start {
        let sys0 = reduce_model(model, &mut warnings).map_err(|d| AnalysisError::Reduce(d.message))?;
        let mut run = exp.clone();
        run.stop = if time > exp.start { time } else { exp.start + 1e-9 * (1.0 + exp.start.abs()) };
        run.interval = run.stop - exp.start;
        let wanted: Vec<String> =
            states.iter().cloned().chain(driven.iter().map(|i| model.variables[*i].name.clone())).collect();
        run.variables = Some(wanted);
        let r = Simulator::new(model, sys0.clone())
            .run(&run, &mut |_| {})
            .map_err(|f| Error::Simulation { error: f.error, computed: f.partial.times.len() })?;
        let row = if time > exp.start { r.times.len().saturating_sub(1) } else { 0 };
        let pick_at = |row: usize, name: &str| r.names.iter().position(|n| n == name).map(|j| r.row(row)[j]);
        let pick = |name: &str| pick_at(row, name);
        for (k, name) in states.iter().enumerate() {
            if let Some(v) = pick(name) {
                y[k] = v;
            }
            if let Some(v) = pick_at(0, name) {
                start[k] = v;
            }
        }
        for i in &driven {
            if let Some(v) = pick(&model.variables[*i].name) {
                values[*i] = v;
            }
        }
        lin.solve_unknowns(Fixed { sys: &sys, values: &values, t: time }, &mut y, &mut yp, false)?;
        uncut = Some(sys0);
    }
    if at == OperatingPoint::Steady {
        yp[..ns].iter_mut().for_each(|v| *v = 0.0);
        lin.solve_unknowns(Fixed { sys: &sys, values: &values, t: time }, &mut y, &mut yp, true)?;
    }
    let n = ns + sys.algebraic.len();
    let eval =
        |pool: &vib_compiler::symbolic::ExprPool, e: ExprId| pool.eval(e, &|s| lin.value(s, &values, &y, &yp), time);
    // F_w W = −[F_x F_u⁽ᵏ⁾]: the columns of the inputs (order 0 first, then
    // each derivative that occurs).
    let nu = input_vars.len();
    let dense = options.state_space || ns <= 64;
    let mut ucols: Vec<(usize, u8)> = (0..nu).map(|i| (i, 0)).collect();
    for &(_, i, k, _) in &lin.f_u {
        if !ucols.contains(&(i, k)) {
            ucols.push((i, k));
        }
    }
    let ucol = |i: usize, k: u8| ucols.iter().position(|c| *c == (i, k)).unwrap_or(0);
    let (dn, dm) = if dense { (n, ns + ucols.len()) } else { (0, 0) };
    let mut fw = Mat::<f64>::zeros(dn, dn);
    let mut rhs = Mat::<f64>::zeros(dn, dm);
    let mut pencil = Pencil { inputs: vec![Vec::new(); nu], ..Pencil::default() };
    for &(row, col, e) in &lin.f_w {
        let v = eval(&sys.pool, e);
        if dense {
            fw[(row, col)] += v;
        }
        pencil.entries.push(if col < ns { (row, col, 0.0, v) } else { (row, col, v, 0.0) });
    }
    for &(row, col, e) in &lin.f_x {
        let v = eval(&sys.pool, e);
        if dense {
            rhs[(row, col)] -= v;
        }
        pencil.entries.push((row, col, v, 0.0));
    }
    for &(row, i, k, e) in &lin.f_u {
        let v = eval(&sys.pool, e);
        if dense {
            rhs[(row, ns + ucol(i, k))] -= v;
        }
        pencil.inputs[i].push((row, k, v));
    }
    pencil.matching = sys.matching();
    let w = if n == 0 || !dense {
        // (Nothing dense for a large model: an n × n zero matrix alone
        // would be 800 MB at 10,000 states.)
        Mat::<f64>::zeros(0, if dense { ns + ucols.len() } else { 0 })
    } else {
        use faer::linalg::solvers::Solve;
        fw.partial_piv_lu().solve(&rhs)
    };
    if (0..w.nrows()).any(|i| (0..w.ncols()).any(|j| !w[(i, j)].is_finite())) {
        return Err(AnalysisError::Singular.into());
    }
    let da = if dense { ns } else { 0 };
    let a = Mat::from_fn(da, da, |i, j| w[(i, j)]);
    // B_k, D_k per input derivative order k (D_k may reach orders the
    // residuals do not, when an output is an input's derivative).
    let mut b_k: Vec<Mat<f64>> = Vec::new();
    let mut d_k: Vec<Mat<f64>> = Vec::new();
    let ny = if dense { outputs.len() } else { 0 };
    let nb = if dense { nu } else { 0 };
    for &(i, k) in &ucols {
        grow(&mut b_k, k, da, nb);
        for r in 0..da {
            b_k[k as usize][(r, i)] = w[(r, ns + ucol(i, k))];
        }
    }
    grow(&mut b_k, 0, da, nb);
    grow(&mut d_k, 0, ny, nb);
    let mut c = Mat::<f64>::zeros(ny, da);
    // Whether the matrices depend on where they are taken (a nonlinear
    // model): only then can a frozen input change them.
    let mut depends_on_point = lin
        .f_w
        .iter()
        .chain(&lin.f_x)
        .map(|e| e.2)
        .chain(lin.f_u.iter().map(|e| e.3))
        .any(|e| !constant_at_every_point(model, &sys.pool, e));
    for (o, name) in outputs.iter().enumerate() {
        let e = output_expr(&mut sys, name)?;
        let (mut g_cols, mut g_u) = (Vec::new(), vec![Vec::new(); nu]);
        for s in sys.pool.symbols(e) {
            let de = sys.pool.diff(e, s);
            depends_on_point |= !constant_at_every_point(model, &sys.pool, de);
            let g = eval(&sys.pool, de);
            let row = match lin.place(s) {
                Some(Place::State(i)) => {
                    g_cols.push((i, g, 0.0));
                    if dense {
                        c[(o, i)] += g;
                    }
                    None
                }
                Some(Place::Derivative(j)) => {
                    g_cols.push((j, 0.0, g));
                    Some(j)
                }
                Some(Place::Algebraic(j)) => {
                    g_cols.push((ns + j, g, 0.0));
                    Some(ns + j)
                }
                Some(Place::Input { index, order }) => {
                    g_u[index].push((order, g));
                    if dense {
                        grow(&mut d_k, order, ny, nb);
                        d_k[order as usize][(o, index)] += g;
                    }
                    None
                }
                None => None,
            };
            // An unknown of w: through W's row, on the states and inputs.
            if let (Some(j), true) = (row, dense) {
                for i in 0..ns {
                    c[(o, i)] += g * w[(j, i)];
                }
                for &(i, k) in &ucols {
                    grow(&mut d_k, k, ny, nb);
                    d_k[k as usize][(o, i)] += g * w[(j, ns + ucol(i, k))];
                }
            }
        }
        pencil.outputs.push((g_cols, g_u));
    }
    let realized = realize(&a, &c, b_k, d_k);
    if options.state_space {
        if let Some((o, i, k)) = realized.improper_at {
            return Err(
                AnalysisError::Improper { output: outputs[o].clone(), input: inputs[i].clone(), order: k }.into()
            );
        }
    }
    let velocity_of = velocities(&sys);
    let point = y[..ns].to_vec();
    let mut out = Linear {
        states,
        inputs: inputs.to_vec(),
        outputs: outputs.to_vec(),
        a,
        b: realized.b,
        c,
        d: realized.d,
        shift: realized.shift,
        improper: realized.improper,
        at,
        time,
        point,
        start,
        held: Vec::new(),
        warnings: Vec::new(),
        depends_on_point,
        velocity_of,
        pencil,
    };
    // What was held, and from where.
    for (k, &id) in cut_vars.iter().enumerate() {
        let v = &model.variables[id.0 as usize];
        let value = values[id.0 as usize];
        let by = if chosen(id).is_some() {
            HeldBy::Chosen
        } else if matches!(v.variability, Variability::Parameter | Variability::Constant) {
            HeldBy::Parameter
        } else if v.external_input {
            HeldBy::TopLevel
        } else {
            let varies = uncut.as_mut().is_some_and(|s| varies(model, s, &v.name));
            HeldBy::Driver { driver: drivers[k].clone().unwrap_or_else(|| "its connection".into()), varies }
        };
        if let (HeldBy::Driver { driver, varies: true }, true) = (&by, depends_on_point) {
            out.warnings.push(frozen_warning(at, &format!("the input `{}`", v.name), &v.name, driver, time, value));
        }
        out.held.push(Held { name: v.name.clone(), value, by, analysed: k < inputs.len() });
    }
    // The model's own drives that vary with time are frozen too.
    for (i, v) in cut.variables.iter().enumerate() {
        if v.causality != Causality::Input
            || v.external_input
            || matches!(v.variability, Variability::Parameter | Variability::Constant)
        {
            continue;
        }
        let Some(driver) = driver_of(&cut, VarId(i as u32)) else { continue };
        let Ok(e) = output_expr(&mut sys, &v.name) else { continue };
        if !sys.pool.contains_time(e) {
            continue;
        }
        let value = eval(&sys.pool, e);
        if depends_on_point {
            out.warnings.push(frozen_warning(at, &format!("`{}`", v.name), &v.name, &driver, time, value));
        }
        out.held.push(Held {
            name: v.name.clone(),
            value,
            by: HeldBy::Driver { driver, varies: true },
            analysed: false,
        });
    }
    Ok(out)
}

/// W0501: `subject` (an input, or a source inside the model, named
/// `name`), driven by `driver` that varies with time, is held at its value
/// at `time`, and the result depends on it.
fn frozen_warning(at: OperatingPoint, subject: &str, name: &str, driver: &str, time: f64, value: f64) -> Warning {
    let what = if at == OperatingPoint::Steady {
        "and the equilibrium and the linearization about it depend on it"
    } else {
        "and the linearization depends on it (the model is nonlinear)"
    };
    Warning {
        code: "W0501",
        message: format!("{subject} is driven by `{driver}`, which varies with time: it is held at its value at t = {time}, {value}, {what}"),
        hint: format!("choose the value with `--input-value {name}=V` (0 for the undriven model)"),
    }
}

/// Whether `e` is the same at every operating point: no time, no
/// variable, only parameters and constants.
fn constant_at_every_point(model: &FlatModel, pool: &vib_compiler::symbolic::ExprPool, e: ExprId) -> bool {
    !pool.contains_time(e)
        && pool.symbols(e).iter().all(|s| {
            matches!(
                model.variables.get(s.var.0 as usize).map(|v| v.variability),
                Some(Variability::Parameter | Variability::Constant)
            )
        })
}

/// Whether the variable `name` of the (uncut) reduced system changes
/// during a run: its expression depends on time, or on the motion.
fn varies(model: &FlatModel, sys: &mut ReducedSystem, name: &str) -> bool {
    let Ok(e) = output_expr(sys, name) else { return false };
    sys.pool.contains_time(e)
        || sys.pool.symbols(e).iter().any(|s| {
            !matches!(model.variables[s.var.0 as usize].variability, Variability::Parameter | Variability::Constant)
        })
}

/// `v[k]`, adding zero `rows × cols` matrices up to it.
fn grow(v: &mut Vec<Mat<f64>>, k: u8, rows: usize, cols: usize) {
    while v.len() <= k as usize {
        v.push(Mat::zeros(rows, cols));
    }
}

/// A state-space realization of `x' = A x + Σ_k B_k u⁽ᵏ⁾, y = C x + Σ_k D_k u⁽ᵏ⁾`.
struct Realization {
    b: Mat<f64>,
    d: Mat<f64>,
    shift: Vec<Mat<f64>>,
    improper: Vec<Mat<f64>>,
    /// The first (output, input, order) whose P_k entry is not zero.
    improper_at: Option<(usize, usize, u8)>,
}

/// With `x̃ = x − Σ_{k=1}^{K} M_k u⁽ᵏ⁻¹⁾`, `M_K = B_K` and
/// `M_k = B_k + A M_{k+1}`, the derivatives of u cancel from `x̃'`:
/// `x̃' = A x̃ + (B_0 + A M_1) u`, and
/// `y = C x̃ + (D_0 + C M_1) u + Σ_{k≥1} (D_k + C M_{k+1}) u⁽ᵏ⁾`, whose last
/// terms (P_k) must vanish for a state-space form. An entry of P_k is taken
/// as zero when it is rounding against the terms it is the sum of.
fn realize(a: &Mat<f64>, c: &Mat<f64>, b_k: Vec<Mat<f64>>, d_k: Vec<Mat<f64>>) -> Realization {
    let top = b_k.len().max(d_k.len());
    let (ns, nu, ny) = (a.nrows(), b_k[0].ncols(), d_k[0].nrows());
    let (mut b_k, mut d_k) = (b_k, d_k);
    grow(&mut b_k, (top - 1) as u8, ns, nu);
    grow(&mut d_k, (top - 1) as u8, ny, nu);
    if top == 1 {
        return Realization {
            b: b_k.swap_remove(0),
            d: d_k.swap_remove(0),
            shift: Vec::new(),
            improper: Vec::new(),
            improper_at: None,
        };
    }
    let kmax = top - 1;
    // m[k] = M_k for k = 1..=K (m[0] unused), M_{K+1} = 0.
    let mut m: Vec<Mat<f64>> = vec![Mat::zeros(ns, nu); kmax + 2];
    for k in (1..=kmax).rev() {
        m[k] = &b_k[k] + a * &m[k + 1];
    }
    let b = &b_k[0] + a * &m[1];
    let d = &d_k[0] + c * &m[1];
    let abs = |x: &Mat<f64>| Mat::from_fn(x.nrows(), x.ncols(), |i, j| x[(i, j)].abs());
    let mut improper = Vec::new();
    let mut improper_at = None;
    for k in 1..=kmax {
        let mut p = &d_k[k] + c * &m[k + 1];
        let scale = abs(&d_k[k]) + abs(c) * abs(&m[k + 1]);
        for o in 0..ny {
            for i in 0..nu {
                if p[(o, i)].abs() <= 1e-10 * scale[(o, i)] {
                    p[(o, i)] = 0.0;
                } else if improper_at.is_none() {
                    improper_at = Some((o, i, k as u8));
                }
            }
        }
        improper.push(p);
    }
    Realization { b, d, shift: m.drain(1..=kmax).collect(), improper, improper_at }
}

/// A model with inputs cut: the model, the inputs' variables, and what
/// drove each cut one (`None` for a parameter or a top-level input).
type CutModel = (FlatModel, Vec<VarId>, Vec<Option<String>>);

/// The model with each input connector variable among `inputs` cut from
/// what drives it (its connection equation removed, the variable made an
/// input of the model); parameters stay. Returns the input variables and,
/// for each cut one, what drove it (the other side of the connection).
fn cut_inputs(model: &FlatModel, inputs: &[String]) -> Result<CutModel, Error> {
    let mut cut = model.clone();
    let mut vars = Vec::new();
    let mut drivers = Vec::new();
    for name in inputs {
        let Some(i) = cut.variables.iter().position(|v| &v.name == name) else {
            let names = cut.variables.iter().map(|v| v.name.as_str());
            let suggestion = vib_compiler::diagnostic::did_you_mean(name, names);
            return Err(NameError::UnknownVariable { name: name.clone(), suggestion }.into());
        };
        let id = VarId(i as u32);
        vars.push(id);
        let v = &cut.variables[i];
        if matches!(v.variability, Variability::Parameter | Variability::Constant) || v.external_input {
            drivers.push(None);
            continue;
        }
        if v.causality != Causality::Input {
            return Err(NameError::NotAnInputOrParameter { name: name.clone() }.into());
        }
        drivers.push(driver_of(&cut, id));
        let is_v = |e: &FExpr| matches!(e, FExpr::Var(x) if *x == id);
        let before = cut.equations.len();
        cut.equations.retain(|eq| {
            !(matches!(eq.origin.kind, OriginKind::Connection { .. }) && (is_v(&eq.lhs) || is_v(&eq.rhs)))
        });
        if cut.equations.len() + 1 != before {
            let connections = before - cut.equations.len();
            return Err(NameError::ManyConnections { name: name.clone(), connections }.into());
        }
        cut.variables[i].external_input = true;
    }
    Ok((cut, vars, drivers))
}

/// What drives input `id`: the other side of its connection equation.
fn driver_of(model: &FlatModel, id: VarId) -> Option<String> {
    let is_v = |e: &FExpr| matches!(e, FExpr::Var(x) if *x == id);
    model.equations.iter().filter(|eq| matches!(eq.origin.kind, OriginKind::Connection { .. })).find_map(|eq| {
        let other = if is_v(&eq.lhs) {
            &eq.rhs
        } else if is_v(&eq.rhs) {
            &eq.lhs
        } else {
            return None;
        };
        Some(model.expr_text(other))
    })
}

/// Where a symbol of the reduced system sits in the linearization.
#[derive(Clone, Copy, Debug)]
enum Place {
    State(usize),
    /// A state's derivative: column k of w = (x′, z).
    Derivative(usize),
    /// An algebraic unknown: column ns + j of w.
    Algebraic(usize),
    /// The `order`-th derivative of input `index`.
    Input {
        index: usize,
        order: u8,
    },
}

/// What stays fixed while Newton's method solves for the unknowns at the
/// operating point: the cut system, the values of its parameters and held
/// inputs, and the time.
#[derive(Clone, Copy)]
struct Fixed<'a> {
    sys: &'a ReducedSystem,
    values: &'a [f64],
    t: f64,
}

/// The symbolic Jacobian entries of the residuals: F_w (w = x′, z), F_x
/// and F_u⁽ᵏ⁾, as (row, column, expression).
struct Jacobians {
    ns: usize,
    f_w: Vec<(usize, usize, ExprId)>,
    f_x: Vec<(usize, usize, ExprId)>,
    /// (row, input, k, ∂F/∂u⁽ᵏ⁾).
    f_u: Vec<(usize, usize, u8, ExprId)>,
    /// F_x and F_z for the steady-state solve: (row, column in (x, z)).
    f_xz: Vec<(usize, usize, ExprId)>,
    residuals: Vec<ExprId>,
    places: rustc_hash::FxHashMap<Sym, Place>,
    inputs: rustc_hash::FxHashMap<VarId, usize>,
}

impl Jacobians {
    fn new(sys: &mut ReducedSystem, inputs: &[VarId]) -> Jacobians {
        let ns = sys.states.len();
        let mut places = rustc_hash::FxHashMap::default();
        for (k, s) in sys.states.iter().enumerate() {
            places.insert(*s, Place::State(k));
            places.insert(s.der(), Place::Derivative(k));
        }
        for (j, s) in sys.algebraic.iter().enumerate() {
            places.insert(*s, Place::Algebraic(j));
        }
        let mut input_index = rustc_hash::FxHashMap::default();
        for (i, v) in inputs.iter().enumerate() {
            input_index.entry(*v).or_insert(i);
        }
        let mut lin = Jacobians {
            ns,
            f_w: Vec::new(),
            f_x: Vec::new(),
            f_u: Vec::new(),
            f_xz: Vec::new(),
            residuals: Vec::new(),
            places,
            inputs: input_index,
        };
        lin.residuals = sys.equations.iter().map(|e| e.residual).collect();
        for row in 0..lin.residuals.len() {
            let r = lin.residuals[row];
            for s in sys.pool.symbols(r) {
                let Some(place) = lin.place(s) else { continue };
                let d = sys.pool.diff(r, s);
                if sys.pool.as_const(d) == Some(0.0) {
                    continue;
                }
                match place {
                    Place::State(k) => {
                        lin.f_x.push((row, k, d));
                        lin.f_xz.push((row, k, d));
                    }
                    Place::Derivative(k) => lin.f_w.push((row, k, d)),
                    Place::Algebraic(j) => {
                        lin.f_w.push((row, ns + j, d));
                        lin.f_xz.push((row, ns + j, d));
                    }
                    Place::Input { index, order } => lin.f_u.push((row, index, order, d)),
                }
            }
        }
        lin
    }

    fn place(&self, s: Sym) -> Option<Place> {
        self.places
            .get(&s)
            .copied()
            .or_else(|| self.inputs.get(&s.var).map(|&index| Place::Input { index, order: s.order }))
    }

    /// A symbol's value at the operating point; a held input's derivatives
    /// are zero.
    fn value(&self, s: Sym, values: &[f64], y: &[f64], yp: &[f64]) -> f64 {
        match self.places.get(&s) {
            Some(Place::State(k)) => y[*k],
            Some(Place::Derivative(k)) => yp[*k],
            Some(Place::Algebraic(j)) => y[self.ns + j],
            _ if s.order == 0 => values.get(s.var.0 as usize).copied().unwrap_or(f64::NAN),
            _ => 0.0,
        }
    }

    /// Newton's method on the residuals: for the unknowns w = (x′, z) at
    /// the given states, or (`steady`) for the states and z with x′ = 0.
    fn solve_unknowns(
        &self,
        fixed: Fixed<'_>,
        y: &mut [f64],
        yp: &mut [f64],
        steady: bool,
    ) -> Result<(), AnalysisError> {
        use faer::linalg::solvers::Solve;
        let Fixed { sys, values, t } = fixed;
        let n = self.residuals.len();
        let ns = self.ns;
        let entries = if steady { &self.f_xz } else { &self.f_w };
        for _ in 0..50 {
            let r: Vec<f64> =
                self.residuals.iter().map(|e| sys.pool.eval(*e, &|s| self.value(s, values, y, yp), t)).collect();
            let norm = r.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if !norm.is_finite() {
                return Err(AnalysisError::NotFinite);
            }
            if norm < 1e-12 {
                return Ok(());
            }
            let mut j = Mat::<f64>::zeros(n, n);
            for &(row, col, e) in entries {
                j[(row, col)] += sys.pool.eval(e, &|s| self.value(s, values, y, yp), t);
            }
            let rhs = Mat::from_fn(n, 1, |i, _| -r[i]);
            let step = j.partial_piv_lu().solve(&rhs);
            for col in 0..n {
                let dv = step[(col, 0)];
                if !dv.is_finite() {
                    return Err(if steady {
                        AnalysisError::SingularEquilibrium
                    } else {
                        AnalysisError::SingularUnknowns
                    });
                }
                match (col < ns, steady) {
                    (true, false) => yp[col] += dv,
                    (true, true) => y[col] += dv,
                    (false, _) => y[col] += dv,
                }
            }
        }
        Err(if steady { AnalysisError::EquilibriumNotConverged } else { AnalysisError::UnknownsNotConverged })
    }
}

/// The expression of a variable in the reduced system.
fn output_expr(sys: &mut ReducedSystem, name: &str) -> Result<ExprId, NameError> {
    let Some(i) = sys.outputs.iter().position(|(n, _)| n == name) else {
        // Suggest a variable rather than a parameter.
        let variables = sys.outputs.iter().filter(|(_, o)| !matches!(o, Output::Parameter(_))).map(|(n, _)| n.as_str());
        let suggestion = vib_compiler::diagnostic::did_you_mean(name, variables);
        return Err(NameError::UnknownVariable { name: name.to_string(), suggestion });
    };
    let (sign, at, out) = match &sys.outputs[i].1 {
        Output::Alias { sign, of } => (*sign, of.0 as usize, sys.outputs[of.0 as usize].1.clone()),
        o => (1.0, i, o.clone()),
    };
    let e = match out {
        Output::State(k) => sys.pool.sym(sys.states[k]),
        Output::Algebraic(j) => sys.pool.sym(sys.algebraic[j]),
        Output::Known(e) | Output::Observed(e) => e,
        Output::Parameter(_) => sys.pool.var(VarId(at as u32)),
        Output::Alias { .. } => return Err(NameError::AliasOfAlias { name: name.to_string() }),
    };
    let s = sys.pool.constant(sign);
    Ok(sys.pool.mul(s, e))
}

/// `der(x_j) = x_k` equations: state k is the velocity of state j.
fn velocities(sys: &ReducedSystem) -> Vec<Option<usize>> {
    let ns = sys.states.len();
    let mut of = vec![None; ns];
    let index: rustc_hash::FxHashMap<Sym, usize> = sys.states.iter().enumerate().map(|(k, s)| (*s, k)).collect();
    for eq in &sys.equations {
        let syms = sys.pool.symbols(eq.residual);
        if let [a, b] = syms[..] {
            let (x, d) = if a.order == 0 { (a, b) } else { (b, a) };
            if let (Some(&k), Some(&j)) =
                (index.get(&x), index.get(&Sym { var: d.var, order: d.order.saturating_sub(1) }))
            {
                if d.order >= 1 && k != j && of[k].is_none() {
                    of[k] = Some(j);
                }
            }
        }
    }
    of
}

/// What kind of motion a mode is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModeKind {
    /// A damped oscillation (a complex pair of eigenvalues).
    Oscillatory,
    /// A real, decaying eigenvalue: over-damped (or first-order) motion.
    Overdamped,
    /// A zero eigenvalue: a free rigid-body motion (or an integrator).
    RigidBody,
    /// A real eigenvalue with a positive real part.
    Unstable,
}

impl ModeKind {
    pub fn name(self) -> &'static str {
        match self {
            ModeKind::Oscillatory => "oscillatory",
            ModeKind::Overdamped => "overdamped",
            ModeKind::RigidBody => "rigid-body",
            ModeKind::Unstable => "unstable",
        }
    }
}

/// One mode of the linear model.
#[derive(Clone, Debug)]
pub struct Mode {
    pub kind: ModeKind,
    /// The eigenvalue λ (the one with Im λ ≥ 0 of a pair).
    pub eigenvalue: c64,
    /// Undamped natural frequency |λ| (rad/s), and in Hz.
    pub omega_n: f64,
    pub freq_hz: f64,
    /// Damped frequency |Im λ| (rad/s).
    pub omega_d: f64,
    /// Damping ratio −Re λ / |λ| (for an oscillatory pair; for two real
    /// eigenvalues of one degree of freedom, from their product and sum).
    pub zeta: Option<f64>,
    /// The eigenvector on the position states (velocities left out),
    /// scaled so that its largest entry is 1.
    pub shape: Vec<(String, f64)>,
}

/// The modes of `lin`, sorted by ω_n.
pub fn modes(lin: &Linear) -> Result<Vec<Mode>, Error> {
    let ns = lin.a.nrows();
    if ns == 0 {
        return Ok(Vec::new());
    }
    let evd = lin.a.eigen().map_err(|e| AnalysisError::Eigen(format!("{e:?}")))?;
    let (u, s) = (evd.U(), evd.S());
    let lambdas: Vec<c64> = (0..ns).map(|i| s[i]).collect();
    let vectors: Vec<Vec<c64>> = (0..ns).map(|i| (0..ns).map(|k| u[(k, i)]).collect()).collect();
    let spectrum = lambdas.iter().map(|l| l.norm()).fold(0.0, f64::max);
    Ok(classify(lin, &lambdas, &vectors, spectrum))
}

/// |λ| below this fraction of the spectrum's scale is a rigid-body mode
/// (λ = 0): a free body's double zero eigenvalue is defective, and comes
/// out of the eigensolver as ±√(ε‖A‖) ≈ 1e-8·|λ_max| or more, real or
/// imaginary; a mode that slow is indistinguishable from rigid motion in
/// double precision anyway.
pub const RIGID_BODY_TOLERANCE: f64 = 1e-6;

/// Modes from eigenvalues and their eigenvectors on the states (all of
/// them, or those nearest a shift), sorted by ω_n. `spectrum` is the
/// spectrum's scale (rad/s: the largest |λ|, or the model's frequency
/// scale), relative to which λ is rigid-body, real or complex.
pub(crate) fn classify(lin: &Linear, lambdas: &[c64], vectors: &[Vec<c64>], spectrum: f64) -> Vec<Mode> {
    let ns = lin.states.len();
    let scale = spectrum;
    // Position states: those that are not the velocity of another state.
    let positions: Vec<usize> = (0..ns).filter(|k| lin.velocity_of[*k].is_none()).collect();
    let shape_of = |i: usize| -> Vec<(String, f64)> {
        let v = &vectors[i];
        let pick: Vec<usize> = if positions.is_empty() { (0..ns).collect() } else { positions.clone() };
        let big = pick.iter().copied().max_by(|a, b| v[*a].norm().total_cmp(&v[*b].norm())).unwrap_or(0);
        let r = v[big];
        let rn = r.norm();
        pick.iter().map(|k| (lin.states[*k].clone(), if rn > 0.0 { (v[*k] / r).re } else { 0.0 })).collect()
    };
    let mut out = Vec::new();
    let mut real: Vec<(usize, f64)> = Vec::new();
    let mut rigid: Vec<usize> = Vec::new();
    for (i, l) in lambdas.iter().enumerate() {
        let tol = 1e-9 * scale;
        if l.norm() <= RIGID_BODY_TOLERANCE * scale {
            rigid.push(i);
        } else if l.im.abs() > tol {
            if l.im > 0.0 {
                let wn = l.norm();
                out.push(Mode {
                    kind: ModeKind::Oscillatory,
                    eigenvalue: *l,
                    omega_n: wn,
                    freq_hz: wn / (2.0 * std::f64::consts::PI),
                    omega_d: l.im,
                    zeta: Some(-l.re / wn),
                    shape: shape_of(i),
                });
            }
        } else {
            real.push((i, l.re));
        }
    }
    // Two decaying real eigenvalues whose eigenvectors have the same shape
    // on the positions belong to one over-damped degree of freedom (its
    // displacement and velocity decay together): one mode, with
    // ω_n = √(λ₁λ₂) and ζ = −(λ₁ + λ₂)/(2ω_n). Others stay single.
    let unit = |i: usize| -> Vec<f64> {
        let v: Vec<f64> = shape_of(i).into_iter().map(|(_, x)| x).collect();
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.into_iter().map(|x| if norm > 0.0 { x / norm } else { 0.0 }).collect()
    };
    // (1e-6: eigenvectors from the sparse iteration are that accurate;
    // distinct shapes are far from parallel.)
    let parallel = |i: usize, j: usize| {
        let (u, w) = (unit(i), unit(j));
        u.iter().zip(&w).map(|(x, y)| x * y).sum::<f64>().abs() > 1.0 - 1e-6
    };
    // A free body's position and velocity share the double eigenvalue 0
    // (a defective pair with one shape): one rigid-body mode.
    let mut seen: Vec<usize> = Vec::new();
    for &i in &rigid {
        if seen.iter().any(|&j| parallel(i, j)) {
            continue;
        }
        seen.push(i);
        out.push(Mode {
            kind: ModeKind::RigidBody,
            eigenvalue: c64::new(0.0, 0.0),
            omega_n: 0.0,
            freq_hz: 0.0,
            omega_d: 0.0,
            zeta: None,
            shape: shape_of(i),
        });
    }
    let mut used = vec![false; real.len()];
    for a in 0..real.len() {
        if used[a] {
            continue;
        }
        used[a] = true;
        let (i, l1) = real[a];
        let partner =
            (a + 1..real.len()).find(|b| !used[*b] && l1 < 0.0 && real[*b].1 < 0.0 && parallel(i, real[*b].0));
        match partner {
            Some(b) => {
                used[b] = true;
                let l2 = real[b].1;
                let wn = (l1 * l2).sqrt();
                out.push(Mode {
                    kind: ModeKind::Overdamped,
                    eigenvalue: c64::new(l1.max(l2), 0.0),
                    omega_n: wn,
                    freq_hz: wn / (2.0 * std::f64::consts::PI),
                    omega_d: 0.0,
                    zeta: Some(-(l1 + l2) / (2.0 * wn)),
                    shape: shape_of(i),
                });
            }
            None => {
                let kind = if l1 < 0.0 { ModeKind::Overdamped } else { ModeKind::Unstable };
                out.push(Mode {
                    kind,
                    eigenvalue: c64::new(l1, 0.0),
                    omega_n: l1.abs(),
                    freq_hz: l1.abs() / (2.0 * std::f64::consts::PI),
                    omega_d: 0.0,
                    zeta: None,
                    shape: shape_of(i),
                });
            }
        }
    }
    // −0 prints as "−0": an undamped mode has ζ = 0.
    for m in &mut out {
        if let Some(z) = &mut m.zeta {
            if z.abs() < 1e-12 {
                *z = 0.0;
            }
        }
    }
    out.sort_by(|a, b| a.omega_n.total_cmp(&b.omega_n));
    out
}

/// G(jω) for input `i` and output `o`: `C (jωI − A)⁻¹ B + D` (plus
/// `Σ_k P_k (jω)^k` where the output depends on the input's derivatives,
/// [`Linear::improper`]), prepared once and evaluated at any ω. Up to 64
/// states the dense complex system is solved at each frequency (A, B, C, D
/// of the shifted states when derivatives of the input enter: the same
/// G); above, the sparse linearized DAE itself, where the input's k-th
/// derivative is (jω)^k·u,
/// (`Pencil`) is factorized at each frequency, with its rows permuted by
/// the BLT matching and a fill-reducing order computed once — the cost per
/// frequency grows with the model's non-zeros, not with n³.
pub struct Response<'a> {
    lin: &'a Linear,
    i: usize,
    o: usize,
    sparse: Option<std::cell::RefCell<PencilLu>>,
}

impl<'a> Response<'a> {
    pub fn new(lin: &'a Linear, i: usize, o: usize) -> Response<'a> {
        let dense = lin.a.nrows() == lin.states.len();
        let sparse = if lin.states.len() > 64 || !dense {
            PencilLu::new(&lin.pencil).map(std::cell::RefCell::new)
        } else {
            None
        };
        Response { lin, i, o, sparse }
    }

    /// G(jω) (NaN if it cannot be computed there).
    pub fn at(&self, w: f64) -> c64 {
        let lin = self.lin;
        if let Some(lu) = &self.sparse {
            if let Some(g) = sparse_at(&mut lu.borrow_mut(), &lin.pencil, self.i, self.o, w) {
                return g;
            }
        }
        let ns = lin.a.nrows();
        if ns != lin.states.len() || lin.d.nrows() <= self.o || lin.d.ncols() <= self.i {
            return c64::new(f64::NAN, f64::NAN);
        }
        // D plus the improper part Σ_k P_k (jω)^k (zero for a proper output).
        let jw = c64::new(0.0, w);
        let d = lin
            .improper
            .iter()
            .zip(1..)
            .fold(c64::new(lin.d[(self.o, self.i)], 0.0), |acc, (p, k)| acc + jw.powi(k) * p[(self.o, self.i)]);
        if ns == 0 {
            return d;
        }
        use faer::linalg::solvers::Solve;
        let m = Mat::<c64>::from_fn(ns, ns, |r, c| c64::new(-lin.a[(r, c)], if r == c { w } else { 0.0 }));
        let b = Mat::<c64>::from_fn(ns, 1, |r, _| c64::new(lin.b[(r, self.i)], 0.0));
        let x = m.partial_piv_lu().solve(&b);
        (0..ns).map(|k| c64::new(lin.c[(self.o, k)], 0.0) * x[(k, 0)]).fold(d, |acc, v| acc + v)
    }
}

/// G(jω) at each of `omegas` (see [`Response`]).
pub fn frequency_response(lin: &Linear, i: usize, o: usize, omegas: &[f64]) -> Vec<c64> {
    let r = Response::new(lin, i, o);
    omegas.iter().map(|w| r.at(*w)).collect()
}

fn sparse_at(lu: &mut PencilLu, p: &Pencil, i: usize, o: usize, w: f64) -> Option<c64> {
    if !lu.factor_at(p, c64::new(0.0, w)) {
        return None;
    }
    // An input's k-th derivative is (jω)^k times it.
    let jw = c64::new(0.0, w);
    let mut b = vec![c64::new(0.0, 0.0); lu.size()];
    for &(r, k, v) in &p.inputs[i] {
        b[r] -= jw.powi(k as i32) * v;
    }
    let mut x = vec![c64::new(0.0, 0.0); lu.size()];
    if !lu.solve(&b, &mut x) {
        return None;
    }
    let (g_cols, g_u) = &p.outputs[o];
    let mut y = g_u[i].iter().fold(c64::new(0.0, 0.0), |acc, &(k, g)| acc + jw.powi(k as i32) * g);
    for &(c, g, gp) in g_cols {
        y += x[c] * c64::new(g, w * gp);
    }
    y.re.is_finite().then_some(y)
}

/// The pencil `F_x + s F_x′ | F_z` factorized at a complex `s`
/// ([`SparseFactor`]: rows in the BLT matching's order, columns in a
/// fill-reducing order found at the first factorization and kept, since
/// the pattern does not depend on `s`).
pub(crate) struct PencilLu {
    factor: SparseFactor<c64>,
}

impl PencilLu {
    /// `None` if the pencil has no perfect matching to order its rows by.
    pub(crate) fn new(p: &Pencil) -> Option<PencilLu> {
        let n = p.matching.len();
        let mut seen = vec![false; n];
        if n == 0 || !p.matching.iter().all(|&c| c < n && !std::mem::replace(&mut seen[c], true)) {
            return None;
        }
        Some(PencilLu { factor: SparseFactor::new(n, Some(p.matching.clone())) })
    }

    /// The pencil's size (states and algebraic unknowns).
    pub(crate) fn size(&self) -> usize {
        self.factor.size()
    }

    /// Factorizes `F_x + s F_x′ | F_z`; false if it is singular there.
    pub(crate) fn factor_at(&mut self, p: &Pencil, s: c64) -> bool {
        self.factor
            .factorize(|add| {
                for &(r, c, a, b) in &p.entries {
                    add(r, c, c64::new(a, 0.0) + s * b);
                }
            })
            .is_ok()
    }

    /// Solves with the last factorization: `b` by row (residual), `x` by
    /// column (states, then algebraic unknowns); false if not finite.
    pub(crate) fn solve(&mut self, b: &[c64], x: &mut [c64]) -> bool {
        self.factor.solve(b, x)
    }
}

/// A peak of |G(jω)|.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Peak {
    pub omega: f64,
    pub magnitude: f64,
    pub phase: f64,
}

/// The local maxima of |G| on the grid, each refined between its
/// neighbours to where the slope of |G|² vanishes (about 1e-11 relative in
/// ω); largest first. End points are not peaks.
pub fn peaks(lin: &Linear, i: usize, o: usize, omegas: &[f64], g: &[c64]) -> Vec<Peak> {
    let response = Response::new(lin, i, o);
    let mag: Vec<f64> = g.iter().map(|z| z.norm()).collect();
    let unwrapped = unwrapped_phase(g);
    let mut out = Vec::new();
    for k in 1..mag.len().saturating_sub(1) {
        if mag[k] > mag[k - 1] && mag[k] >= mag[k + 1] {
            // The root of d|G|²/dω (central differences, h = 1e-5 ω) by
            // bisection between the neighbours: where |G| is flat at its top,
            // its slope still has a clear sign, so ω comes out to ~1e-11
            // relative rather than the √ε of maximizing |G| itself.
            let slope = |w: f64| {
                let h = 1e-5 * w.abs().max(1e-300);
                response.at(w + h).norm_sqr() - response.at(w - h).norm_sqr()
            };
            let (mut a, mut b) = (omegas[k - 1], omegas[k + 1]);
            for _ in 0..200 {
                let m = 0.5 * (a + b);
                if (b - a) <= 1e-13 * m.abs() || m == a || m == b {
                    break;
                }
                if slope(m) > 0.0 {
                    a = m;
                } else {
                    b = m;
                }
            }
            let w = 0.5 * (a + b);
            let z = response.at(w);
            // The phase continued from the nearest grid point.
            let phase = unwrap_near(z.arg(), unwrapped[k]);
            out.push(Peak { omega: w, magnitude: z.norm(), phase });
        }
    }
    out.sort_by(|a, b| b.magnitude.total_cmp(&a.magnitude));
    out
}

/// The phase of each point, unwrapped along the curve (no jumps of 2π),
/// starting in (−π, π].
pub fn unwrapped_phase(g: &[c64]) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::with_capacity(g.len());
    for z in g {
        let p = z.arg();
        out.push(match out.last() {
            Some(prev) => unwrap_near(p, *prev),
            None => p,
        });
    }
    out
}

fn unwrap_near(p: f64, near: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    p + two_pi * ((near - p) / two_pi).round()
}

/// `points` frequencies from `from` to `to`, logarithmically spaced (or
/// linearly).
pub fn grid(from: f64, to: f64, points: usize, log: bool) -> Vec<f64> {
    let n = points.max(2);
    (0..n)
        .map(|k| {
            let f = k as f64 / (n - 1) as f64;
            if log {
                (from.ln() + f * (to.ln() - from.ln())).exp()
            } else {
                from + f * (to - from)
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Compiled;

    fn example1() -> Compiled {
        Compiled::from_source("smd.vib", include_str!("../../examples/spring_mass_damper.vib")).expect("compiles")
    }

    /// m x'' + c x' + k x = f with m = 10, c = 100, k = 1000, cut at the
    /// force input: A = [[0, 1], [−k/m, −c/m]], B = [0, 1/m], C = [1, 0].
    #[test]
    fn example1_linearizes_to_the_textbook_state_space() {
        let c = example1();
        let lin = linearize(
            &c.model,
            &["force.f".into()],
            &["mass.s".into(), "mass.v".into(), "springDamper.f".into()],
            OperatingPoint::Start,
            &c.experiment(),
        )
        .expect("linearizes");
        assert_eq!(lin.states, ["mass.s", "mass.v"]);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12 * (1.0 + b.abs());
        let a = [[0.0, 1.0], [-100.0, -10.0]];
        for (i, row) in a.iter().enumerate() {
            for (j, aij) in row.iter().enumerate() {
                assert!(close(lin.a[(i, j)], *aij), "A[{i}][{j}] = {}", lin.a[(i, j)]);
            }
        }
        assert!(close(lin.b[(0, 0)], 0.0) && close(lin.b[(1, 0)], 0.1));
        assert!(close(lin.c[(0, 0)], 1.0) && close(lin.c[(0, 1)], 0.0) && close(lin.c[(1, 1)], 1.0));
        // The spring-damper force k s + c v is an observed variable.
        assert!(close(lin.c[(2, 0)], 1000.0) && close(lin.c[(2, 1)], 100.0) && close(lin.d[(2, 0)], 0.0));
        assert_eq!(lin.point, [0.01, 0.01], "the fixed start values");
        let modes = modes(&lin).expect("modes");
        assert_eq!(modes.len(), 1);
        assert!(close(modes[0].omega_n, 10.0) && close(modes[0].zeta.unwrap(), 0.5), "{:?}", modes[0]);
        assert!(close(modes[0].omega_d, 10.0 * 0.75f64.sqrt()));
        assert_eq!(modes[0].shape, [("mass.s".to_string(), 1.0)]);
        // At a time of a simulation: the state there (the closed form), the
        // same A (the model is linear).
        let at1 =
            linearize(&c.model, &["force.f".into()], &["mass.s".into()], OperatingPoint::Time(1.0), &c.experiment())
                .expect("linearizes");
        assert_eq!(at1.time, 1.0);
        assert!((at1.point[0] - crate::tests::example1_closed_form()(1.0)).abs() < 2e-5, "{:?}", at1.point);
        assert!(close(at1.a[(1, 0)], -100.0) && close(at1.a[(1, 1)], -10.0));
        // A parameter as input: ∂v′/∂k = −s/m at the start point s = 0.01;
        // the spring force k s + c v changes by s per unit k.
        let lin = linearize(
            &c.model,
            &["springDamper.c".into()],
            &["springDamper.f".into()],
            OperatingPoint::Start,
            &c.experiment(),
        )
        .expect("linearizes");
        assert!(close(lin.b[(0, 0)], 0.0) && close(lin.b[(1, 0)], -0.01 / 10.0), "B = {:?}", lin.b);
        assert!(close(lin.d[(0, 0)], 0.01), "D = {:?}", lin.d);
    }

    /// The seed's Eq. 19 and phase: X·k/F0 = 1/√((1−r²)² + (2ζr)²) and
    /// θ = atan2(2ζr, 1 − r²) (the response lags by θ), at many r for
    /// several ζ; the peak at r = √(1 − 2ζ²) for ζ < 1/√2 and none above.
    #[test]
    fn sdof_frequency_response_follows_the_seed_formulas() {
        let c = example1();
        let d = c.parameter("springDamper.d").expect("settable");
        let (k, m) = (1000.0f64, 10.0f64);
        let wn = (k / m).sqrt();
        for zeta in [0.05, 0.2, 0.5, 0.7, 0.8, 1.5] {
            let mut exp = c.experiment();
            exp.parameters = vec![(d, 2.0 * zeta * (k * m).sqrt())];
            let lin = linearize(&c.model, &["force.f".into()], &["mass.s".into()], OperatingPoint::Start, &exp)
                .expect("linearizes");
            let omegas = grid(0.05 * wn, 5.0 * wn, 400, true);
            let g = frequency_response(&lin, 0, 0, &omegas);
            let phase = unwrapped_phase(&g);
            for (j, w) in omegas.iter().enumerate() {
                let r = w / wn;
                let normalized = 1.0 / ((1.0 - r * r).powi(2) + (2.0 * zeta * r).powi(2)).sqrt();
                assert!((g[j].norm() * k - normalized).abs() < 1e-9 * normalized, "ζ = {zeta}, r = {r}");
                let theta = (2.0 * zeta * r).atan2(1.0 - r * r);
                assert!((phase[j] + theta).abs() < 1e-9, "ζ = {zeta}, r = {r}: phase {} against −{theta}", phase[j]);
            }
            assert!(phase[0] > -0.2, "from near 0");
            if zeta <= 0.5 {
                assert!(*phase.last().unwrap() < -2.9, "to near −π");
            }
            let p = peaks(&lin, 0, 0, &omegas, &g);
            if zeta < 1.0 / 2f64.sqrt() {
                assert_eq!(p.len(), 1, "ζ = {zeta}");
                let r_peak = (1.0 - 2.0 * zeta * zeta).sqrt();
                assert!(
                    (p[0].omega / wn - r_peak).abs() < 1e-9,
                    "ζ = {zeta}: peak at r = {} against {r_peak}",
                    p[0].omega / wn
                );
                let top = 1.0 / (2.0 * zeta * (1.0 - zeta * zeta).sqrt());
                assert!((p[0].magnitude * k - top).abs() < 1e-9 * top);
            } else {
                assert!(p.is_empty(), "ζ = {zeta}: no resonance peak, found {p:?}");
            }
        }
    }

    /// A chain of masses m_i joined to a wall and to each other by springs
    /// k_i and dampers d_i = β k_i (so C = β K): the natural frequencies
    /// and mode shapes are those of K v = ω² M v, solved here by nalgebra,
    /// and the damping ratios ζ_i = β ω_i / 2.
    #[test]
    fn chains_match_the_analytic_eigenproblem() {
        let cases: [(Vec<f64>, Vec<f64>); 2] =
            [(vec![1.0, 2.0], vec![100.0, 50.0]), (vec![1.0, 1.5, 0.5], vec![200.0, 80.0, 120.0])];
        for (masses, springs) in cases {
            let beta = 0.002;
            let n = masses.len();
            let mut src = String::from("model Chain\n  import Translational.*;\n  Fixed wall;\n");
            for i in 0..n {
                src += &format!(
                    "  Mass m{i}(m = {}, s(start = 0, fixed = true), v(start = 0, fixed = true));\n",
                    masses[i]
                );
                src += &format!("  SpringDamper k{i}(c = {}, d = {});\n", springs[i], beta * springs[i]);
            }
            src += "equation\n  connect(wall.flange, k0.flange_a);\n";
            for i in 0..n {
                src += &format!("  connect(k{i}.flange_b, m{i}.flange_a);\n");
                if i + 1 < n {
                    src += &format!("  connect(m{i}.flange_b, k{}.flange_a);\n", i + 1);
                }
            }
            src += "end Chain;\n";
            let c = Compiled::from_source("chain.vib", &src).expect("compiles");
            let lin = linearize(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
            let found = modes(&lin).expect("modes");
            assert_eq!(found.len(), n);
            // K (springs k_i from mass i−1 to mass i), M; M^(−1/2) K M^(−1/2).
            let mut kmat = nalgebra::DMatrix::<f64>::zeros(n, n);
            for i in 0..n {
                kmat[(i, i)] += springs[i];
                if i + 1 < n {
                    kmat[(i, i)] += springs[i + 1];
                    kmat[(i, i + 1)] -= springs[i + 1];
                    kmat[(i + 1, i)] -= springs[i + 1];
                }
            }
            let mh = nalgebra::DMatrix::from_fn(n, n, |i, j| if i == j { 1.0 / masses[i].sqrt() } else { 0.0 });
            let eig = (&mh * &kmat * &mh).symmetric_eigen();
            let mut order: Vec<usize> = (0..n).collect();
            order.sort_by(|a, b| eig.eigenvalues[*a].total_cmp(&eig.eigenvalues[*b]));
            for (mode, &e) in found.iter().zip(&order) {
                let w = eig.eigenvalues[e].sqrt();
                assert!((mode.omega_n - w).abs() < 1e-8 * w, "ω = {} against {w}", mode.omega_n);
                assert!(
                    (mode.zeta.unwrap() - beta * w / 2.0).abs() < 1e-9,
                    "ζ = {:?} against {}",
                    mode.zeta,
                    beta * w / 2.0
                );
                // The mode shape v = M^(−1/2) u, scaled like vibc's (largest entry 1).
                let v: Vec<f64> = (0..n).map(|i| eig.eigenvectors[(i, e)] / masses[i].sqrt()).collect();
                let big = (0..n).max_by(|a, b| v[*a].abs().total_cmp(&v[*b].abs())).unwrap();
                for i in 0..n {
                    let (name, x) = &mode.shape[i];
                    assert_eq!(name, &format!("m{i}.s"));
                    assert!((x - v[i] / v[big]).abs() < 1e-6, "shape {i}: {x} against {}", v[i] / v[big]);
                }
            }
        }
    }

    /// A mass on a spring under a constant force: the steady operating
    /// point is the static deflection F/k; a free mass is a rigid-body mode.
    #[test]
    fn steady_operating_points_and_rigid_body_modes() {
        let src = "model Hang\n  import Translational.*;\n  Fixed wall;\n  Spring spring(c = 200);\n  Mass mass(m = 2, s(start = 0, fixed = true), v(start = 0, fixed = true));\n  ConstantForce load(f_constant = 30);\nequation\n  connect(wall.flange, spring.flange_a);\n  connect(spring.flange_b, mass.flange_a);\n  connect(mass.flange_b, load.flange);\nend Hang;\n";
        let c = Compiled::from_source("hang.vib", src).expect("compiles");
        let lin =
            linearize(&c.model, &[], &["mass.s".into()], OperatingPoint::Steady, &c.experiment()).expect("linearizes");
        assert!((lin.point[0] - 30.0 / 200.0).abs() < 1e-12, "static deflection F/k: {:?}", lin.point);
        let m = modes(&lin).unwrap();
        assert!((m[0].omega_n - 10.0).abs() < 1e-10 && m[0].zeta.unwrap().abs() < 1e-12);
        let free = "model Free\n  import Translational.*;\n  Mass mass(m = 2, s(start = 0, fixed = true), v(start = 0, fixed = true));\n  Force push;\n  Blocks.Constant none(k = 1);\nequation\n  connect(mass.flange_b, push.flange);\n  connect(none.y, push.f);\nend Free;\n";
        let c = Compiled::from_source("free.vib", free).expect("compiles");
        let lin = linearize(&c.model, &["push.f".into()], &["mass.s".into()], OperatingPoint::Start, &c.experiment())
            .expect("linearizes");
        let m = modes(&lin).unwrap();
        assert_eq!(m.len(), 1, "one free body, one rigid-body mode (a double, defective zero): {m:?}");
        assert_eq!(m[0].kind, ModeKind::RigidBody);
        // 1/(m (jω)²): |G| = 1/(m ω²), with a defective A (a double zero).
        let g = frequency_response(&lin, 0, 0, &[2.0]);
        assert!((g[0].norm() - 1.0 / (2.0 * 4.0)).abs() < 1e-12);
        // Bad inputs are errors, not panics.
        assert!(linearize(&c.model, &["mass.s".into()], &[], OperatingPoint::Start, &c.experiment())
            .unwrap_err()
            .to_string()
            .contains("neither an input nor a parameter"));
        assert!(linearize(&c.model, &["push.q".into()], &[], OperatingPoint::Start, &c.experiment())
            .unwrap_err()
            .to_string()
            .contains("did you mean"));
        assert!(linearize(&c.model, &[], &[], OperatingPoint::Steady, &c.experiment())
            .unwrap_err()
            .to_string()
            .contains("equilibrium"));
    }

    /// The seed's Example 2 about its equilibrium (the moment cut, so zero):
    /// for small angles I θ'' + d a² θ' + (m g L + c a²) θ = M with the
    /// point mass m = 2 kg at L = 0.5 m (I = m L²) and the spring-damper
    /// (c = d = 20) at a = 0.25 m, so ω_n = √((m g L + c a²)/I) and
    /// ζ = d a² / (2 √((m g L + c a²) I)) — 4.703 rad/s and 0.2658, where
    /// the seed writes 0.1329. Example 3's tower: ω_n = √(k/m) with
    /// k = 3EI/h³ of the tube and m the moving mass, ζ = 2 % as assumed.
    #[test]
    fn the_seeds_pendulum_and_tower_modes() {
        let c = Compiled::from_source("p.vib", include_str!("../../examples/spring_pendulum.vib")).expect("compiles");
        // The equilibrium of the undriven pendulum: the drive's amplitude 0.
        let mut undriven = c.experiment();
        undriven.parameters = vec![(c.parameter("source.amplitude").unwrap(), 0.0)];
        let lin =
            linearize(&c.model, &["moment.tau".into()], &["revolute.phi".into()], OperatingPoint::Steady, &undriven)
                .expect("linearizes");
        assert!(lin.point[0].abs() < 1e-12, "hanging straight down: {:?}", lin.point);
        let (m, g, l, a, k, d) = (2.0f64, 9.81f64, 0.5f64, 0.25f64, 20.0f64, 20.0f64);
        let (inertia, stiffness, damping) = (m * l * l, m * g * l + k * a * a, d * a * a);
        let wn = (stiffness / inertia).sqrt();
        let zeta = damping / (2.0 * (stiffness * inertia).sqrt());
        let found = modes(&lin).unwrap();
        assert_eq!(found.len(), 1);
        assert!((found[0].omega_n - wn).abs() < 1e-9 * wn, "{} against {wn}", found[0].omega_n);
        assert!((found[0].zeta.unwrap() - zeta).abs() < 1e-9, "{:?} against {zeta}", found[0].zeta);
        assert!((zeta - 0.2658).abs() < 1e-4 && (wn - 4.7032).abs() < 1e-4);
        // The resonance of the angle's steady-state amplitude, at ω_n √(1 − 2ζ²).
        let omegas = grid(1.0, 10.0, 200, true);
        let gain = frequency_response(&lin, 0, 0, &omegas);
        let p = peaks(&lin, 0, 0, &omegas, &gain);
        assert!((p[0].omega - wn * (1.0 - 2.0 * zeta * zeta).sqrt()).abs() < 1e-6, "{:?}", p[0]);

        let c = Compiled::from_source("t.vib", include_str!("../../examples/wind_turbine.vib")).expect("compiles");
        let lin = linearize(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
        let (h, d_o, d_i, e, rho) = (10.0f64, 0.2f64, 0.15f64, 2e11f64, 7800.0f64);
        let area_moment = std::f64::consts::PI / 64.0 * (d_o.powi(4) - d_i.powi(4));
        let k_tip = 3.0 * e * area_moment / h.powi(3);
        let m_tower = rho * h * std::f64::consts::PI * (d_o * d_o - d_i * d_i) / 4.0;
        let moving = m_tower / 3.0 + 500.0 + 10.0 + 10.0 + 9.9;
        let tower = modes(&lin).unwrap().into_iter().find(|m| m.kind == ModeKind::Oscillatory).expect("the tower mode");
        assert!(
            (tower.omega_n - (k_tip / moving).sqrt()).abs() < 1e-9 * tower.omega_n,
            "{} against {}",
            tower.omega_n,
            (k_tip / moving).sqrt()
        );
        assert!((tower.zeta.unwrap() - 0.02).abs() < 1e-9);
        assert_eq!(tower.shape[0], ("tower.s".to_string(), 1.0));
    }

    /// Small drives: the nonlinear pendulum's simulated steady-state
    /// amplitude follows the linear |G(jω)| (within 1 %), and the largest
    /// lies at the grid frequency nearest the linear resonance peak.
    #[test]
    fn the_pendulums_simulated_resonance_agrees_with_the_linear_peak() {
        let c = Compiled::from_source("p.vib", include_str!("../../examples/spring_pendulum.vib")).expect("compiles");
        let mut undriven = c.experiment();
        undriven.parameters = vec![(c.parameter("source.amplitude").unwrap(), 0.0)];
        let lin =
            linearize(&c.model, &["moment.tau".into()], &["revolute.phi".into()], OperatingPoint::Steady, &undriven)
                .expect("linearizes");
        let response = Response::new(&lin, 0, 0);
        let omegas = grid(1.0, 10.0, 200, true);
        let linear_peak = peaks(&lin, 0, 0, &omegas, &frequency_response(&lin, 0, 0, &omegas))[0].omega;
        let (f, amplitude) = (c.parameter("source.f").unwrap(), c.parameter("source.amplitude").unwrap());
        let mut sim = c.simulator();
        let drive = 0.1;
        let mut best = (0.0, 0.0);
        for k in 0..13 {
            let w = 3.8 + 0.1 * k as f64;
            let mut exp = c.experiment();
            exp.stop = 14.0;
            exp.interval = 0.002;
            exp.variables = Some(vec!["revolute.phi".into()]);
            exp.parameters = vec![(f, w / (2.0 * std::f64::consts::PI)), (amplitude, drive)];
            let r = sim.run(&exp, &mut |_| {}).expect("simulates");
            let phi = r.column("revolute.phi").unwrap();
            let tail: Vec<f64> = r.times.iter().zip(&phi).filter(|(t, _)| **t >= 8.0).map(|(_, p)| *p).collect();
            let simulated = (tail.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                - tail.iter().cloned().fold(f64::INFINITY, f64::min))
                / 2.0;
            let linear = drive * response.at(w).norm();
            assert!((simulated - linear).abs() < 0.01 * linear, "ω = {w}: simulated {simulated}, linear {linear}");
            if simulated > best.1 {
                best = (w, simulated);
            }
        }
        assert!(
            (best.0 - linear_peak).abs() <= 0.05 + 1e-9,
            "simulated peak at {} rad/s, linear at {linear_peak}",
            best.0
        );
    }

    /// The seed's damping comparison: three independent oscillators with
    /// k = 16, m = 1 and ζ = 0.05, 1.5, 5. Each over-damped one is one mode
    /// (its two real eigenvalues paired by their common shape) with its ζ;
    /// all have ω_n = 4.
    #[test]
    fn overdamped_degrees_of_freedom_are_one_mode_each() {
        let c =
            Compiled::from_source("d.vib", include_str!("../../examples/damping_comparison.vib")).expect("compiles");
        let lin = linearize(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
        let found = modes(&lin).unwrap();
        assert_eq!(found.len(), 3, "{found:?}");
        let mut zetas: Vec<f64> = found.iter().map(|m| m.zeta.unwrap()).collect();
        zetas.sort_by(f64::total_cmp);
        for (z, expected) in zetas.iter().zip([0.05, 1.5, 5.0]) {
            assert!((z - expected).abs() < 1e-9, "ζ = {z} against {expected}");
        }
        assert!(found.iter().all(|m| (m.omega_n - 4.0).abs() < 1e-9));
        assert_eq!(found.iter().filter(|m| m.kind == ModeKind::Overdamped).count(), 2);
    }

    /// A chain too large for per-frequency dense solves uses the sparse
    /// linearized DAE; it agrees with the direct solve of the state space.
    #[test]
    fn sparse_and_dense_frequency_responses_agree() {
        let c = Compiled::from_source_with(
            "chain.vib",
            include_str!("../../examples/mass_chain.vib"),
            &vib_compiler::Options { model: None, overrides: vec!["N=40".into()] },
        )
        .expect("compiles");
        let lin = linearize(&c.model, &["pull.f".into()], &["m[40].s".into()], OperatingPoint::Start, &c.experiment())
            .expect("linearizes");
        assert_eq!(lin.a.nrows(), 80);
        let omegas = grid(0.5, 60.0, 50, true);
        let response = Response::new(&lin, 0, 0);
        assert!(response.sparse.is_some(), "the sparse form is used");
        let modal: Vec<c64> = omegas.iter().map(|w| response.at(*w)).collect();
        let mut direct = lin.clone();
        direct.a = lin.a.clone();
        for (k, w) in omegas.iter().enumerate() {
            let small = frequency_response_direct(&direct, 0, 0, *w);
            assert!((modal[k] - small).norm() < 1e-8 * small.norm(), "ω = {w}");
        }
    }

    fn frequency_response_direct(lin: &Linear, i: usize, o: usize, w: f64) -> c64 {
        use faer::linalg::solvers::Solve;
        let ns = lin.a.nrows();
        let m = Mat::<c64>::from_fn(ns, ns, |r, c| c64::new(-lin.a[(r, c)], if r == c { w } else { 0.0 }));
        let b = Mat::<c64>::from_fn(ns, 1, |r, _| c64::new(lin.b[(r, i)], 0.0));
        let x = m.partial_piv_lu().solve(&b);
        (0..ns).map(|k| c64::new(lin.c[(o, k)], 0.0) * x[(k, 0)]).fold(c64::new(lin.d[(o, i)], 0.0), |a, v| a + v)
    }

    /// G(jω) from the sparse linearized DAE, whatever the model's size.
    fn frequency_response_sparse(lin: &Linear, i: usize, o: usize, w: f64) -> c64 {
        let mut lu = PencilLu::new(&lin.pencil).expect("a matching");
        sparse_at(&mut lu, &lin.pencil, i, o, w).expect("solvable")
    }

    /// A mass m on a spring-damper (k, c) whose base is moved by a
    /// prescribed position y (the damper sees der(y)): the transmissibility
    /// X/Y = (k + jcω)/(k − mω² + jcω), |X/Y| = √((1 + (2ζr)²)/((1 − r²)² + (2ζr)²)).
    fn base_excited(m: f64, k: f64, c: f64) -> Compiled {
        let src = format!(
            "model Base\n  import Translational.*;\n  Position base;\n  SpringDamper mount(c = {k}, d = {c});\n  Mass mass(m = {m}, s(start = 0, fixed = true), v(start = 0, fixed = true));\n  Blocks.SineSource shaker(amplitude = 0.001, f = 3);\nequation\n  connect(shaker.y, base.s_ref);\n  connect(base.flange, mount.flange_a);\n  connect(mount.flange_b, mass.flange_a);\nend Base;\n"
        );
        Compiled::from_source("base.vib", &src).expect("compiles")
    }

    /// The base-excited oscillator's transmissibility, through the
    /// frequency response (dense and sparse) and through linearize's
    /// A, B, C, D (the states shifted by the input), within 1e-9 relative
    /// over 0.1–10 ω_n; the acceleration, which depends on der(y) itself,
    /// has no state-space form (an error that says so) but its response
    /// −ω² X/Y is exact, and so is the base velocity's, jω.
    #[test]
    fn base_excitation_through_a_damper_gives_the_transmissibility() {
        let (m, k) = (2.0f64, 800.0f64);
        let wn = (k / m).sqrt();
        for zeta in [0.05, 0.3, 1.2] {
            let c = 2.0 * zeta * (k * m).sqrt();
            let model = base_excited(m, k, c);
            let outputs = ["mass.s".to_string(), "mass.a".to_string(), "base.v".to_string()];
            let lin = linearize_sparse(
                &model.model,
                &["base.s_ref".into()],
                &outputs,
                OperatingPoint::Start,
                &model.experiment(),
            )
            .expect("linearizes");
            assert!(!lin.improper.is_empty(), "the acceleration depends on der(y)");
            let space = linearize(
                &model.model,
                &["base.s_ref".into()],
                &["mass.s".into(), "mass.v".into()],
                OperatingPoint::Start,
                &model.experiment(),
            )
            .expect("a state-space model");
            assert_eq!(space.shift.len(), 1, "x̃ = x − M₁ y");
            let omegas = grid(0.1 * wn, 10.0 * wn, 300, true);
            let g = frequency_response(&lin, 0, 0, &omegas);
            for (j, &w) in omegas.iter().enumerate() {
                let r = w / wn;
                let exact = c64::new(k, c * w) / c64::new(k - m * w * w, c * w);
                let magnitude =
                    ((1.0 + (2.0 * zeta * r).powi(2)) / ((1.0 - r * r).powi(2) + (2.0 * zeta * r).powi(2))).sqrt();
                assert!((exact.norm() - magnitude).abs() < 1e-12 * magnitude, "the closed forms agree");
                assert!(
                    (g[j].norm() - magnitude).abs() < 1e-9 * magnitude,
                    "ζ = {zeta}, r = {r}: |X/Y| = {} against {magnitude}",
                    g[j].norm()
                );
                assert!((g[j] - exact).norm() < 1e-9 * magnitude, "ζ = {zeta}, r = {r}: the phase too");
                let sparse = frequency_response_sparse(&lin, 0, 0, w);
                assert!(
                    (sparse - exact).norm() < 1e-9 * magnitude,
                    "sparse, ζ = {zeta}, r = {r}: {sparse} against {exact}"
                );
                let state_space = frequency_response_direct(&space, 0, 0, w);
                assert!(
                    (state_space - exact).norm() < 1e-9 * magnitude,
                    "A, B, C, D, ζ = {zeta}, r = {r}: {state_space} against {exact}"
                );
                // The velocity of the mass is jω X.
                let velocity = frequency_response_direct(&space, 0, 1, w);
                assert!((velocity - c64::new(0.0, w) * exact).norm() < 1e-9 * w * magnitude, "v, ζ = {zeta}, r = {r}");
                let acceleration = Response::new(&lin, 0, 1).at(w);
                assert!(
                    (acceleration + w * w * exact).norm() < 1e-9 * w * w * magnitude,
                    "a, ζ = {zeta}, r = {r}: {acceleration}"
                );
                let sparse_acceleration = frequency_response_sparse(&lin, 0, 1, w);
                assert!(
                    (sparse_acceleration + w * w * exact).norm() < 1e-9 * w * w * magnitude,
                    "sparse a, ζ = {zeta}, r = {r}"
                );
                let base_velocity = Response::new(&lin, 0, 2).at(w);
                assert!((base_velocity - c64::new(0.0, w)).norm() < 1e-12 * w, "der(y) = jω y: {base_velocity}");
            }
            let refused = linearize(
                &model.model,
                &["base.s_ref".into()],
                &["mass.a".into()],
                OperatingPoint::Start,
                &model.experiment(),
            )
            .unwrap_err()
            .to_string();
            assert!(
                refused.contains("`mass.a` depends directly on the 1st derivative of the input `base.s_ref`")
                    && refused.contains("no state-space form"),
                "{refused}"
            );
        }
    }

    /// A quarter car: sprung mass m_s on the suspension (k_s, c_s) over
    /// the unsprung mass m_u, which stands on the tyre (k_t, c_t) on the
    /// road's position y. With s = jω,
    /// [m_s s² + c_s s + k_s, −(c_s s + k_s); −(c_s s + k_s), m_u s² + (c_s + c_t) s + k_s + k_t] [X_s; X_u] = [0; (c_t s + k_t) Y],
    /// solved here by Cramer's rule in complex arithmetic.
    #[test]
    fn a_quarter_car_on_a_damped_tyre_follows_its_closed_form() {
        let (ms, mu, ks, cs, kt, ct) = (300.0f64, 40.0f64, 2.0e4f64, 1.5e3f64, 1.8e5f64, 250.0f64);
        let src = format!(
            "model QuarterCar\n  import Translational.*;\n  Position road;\n  SpringDamper tyre(c = {kt}, d = {ct});\n  Mass wheel(m = {mu}, s(start = 0, fixed = true), v(start = 0, fixed = true));\n  SpringDamper suspension(c = {ks}, d = {cs});\n  Mass body(m = {ms}, s(start = 0, fixed = true), v(start = 0, fixed = true));\n  Blocks.SineSource bumps(amplitude = 0.01, f = 1);\nequation\n  connect(bumps.y, road.s_ref);\n  connect(road.flange, tyre.flange_a);\n  connect(tyre.flange_b, wheel.flange_a);\n  connect(wheel.flange_b, suspension.flange_a);\n  connect(suspension.flange_b, body.flange_a);\nend QuarterCar;\n"
        );
        let model = Compiled::from_source("quarter.vib", &src).expect("compiles");
        let outputs = ["body.s".to_string(), "wheel.s".to_string()];
        let lin = linearize(&model.model, &["road.s_ref".into()], &outputs, OperatingPoint::Start, &model.experiment())
            .expect("a state-space model");
        assert_eq!(lin.shift.len(), 1);
        let exact = |w: f64| {
            let s = c64::new(0.0, w);
            let a11 = s * s * ms + s * cs + ks;
            let a12 = -(s * cs + ks);
            let a22 = s * s * mu + s * (cs + ct) + ks + kt;
            let f = s * ct + kt;
            let det = a11 * a22 - a12 * a12;
            (-a12 * f / det, a11 * f / det)
        };
        let body_mode = (ks / ms).sqrt();
        let wheel_hop = ((ks + kt) / mu).sqrt();
        for w in grid(0.1 * body_mode, 10.0 * wheel_hop, 400, true) {
            let (xs, xu) = exact(w);
            for (o, x) in [(0usize, xs), (1usize, xu)] {
                let dense = Response::new(&lin, 0, o).at(w);
                let sparse = frequency_response_sparse(&lin, 0, o, w);
                let direct = frequency_response_direct(&lin, 0, o, w);
                for (how, g) in [("freqresp", dense), ("sparse", sparse), ("A, B, C, D", direct)] {
                    assert!((g - x).norm() < 1e-9 * x.norm(), "{how}, {} at ω = {w}: {g} against {x}", outputs[o]);
                }
            }
        }
    }

    /// The seed's pendulum with its drive cut but not switched off: the
    /// moment is held at the driver's value at t = 0, 10·cos(0) = 10 N·m, a
    /// deflected equilibrium, and a W0501 warning says so; held at 0 by
    /// choice, the equilibrium hangs straight down and the resonance is at
    /// ω_n √(1 − 2ζ²) of the closed form (see the test above). Given a
    /// value without being an analysed input, the moment is cut and held
    /// all the same (what `vibc modes --input-value` does).
    #[test]
    fn the_operating_point_shows_a_frozen_drive_and_takes_a_chosen_value() {
        let c = Compiled::from_source("p.vib", include_str!("../../examples/spring_pendulum.vib")).expect("compiles");
        let exp = c.experiment();
        let frozen =
            linearize(&c.model, &["moment.tau".into()], &["revolute.phi".into()], OperatingPoint::Steady, &exp)
                .expect("linearizes");
        assert_eq!(frozen.held.len(), 1);
        assert_eq!(frozen.held[0].name, "moment.tau");
        assert!((frozen.held[0].value - 10.0).abs() < 1e-9, "{:?}", frozen.held);
        assert_eq!(frozen.held[0].by, HeldBy::Driver { driver: "source.y".into(), varies: true });
        assert!(
            frozen
                .warnings
                .iter()
                .any(|w| w.code == "W0501" && w.message.contains("moment.tau") && w.message.contains("source.y")),
            "{:?}",
            frozen.warnings
        );
        assert!(frozen.point[0].abs() > 0.1, "deflected by 10 N·m: {:?}", frozen.point);
        assert_eq!(frozen.moved().len(), 1, "the angle moved from its start: {:?}", frozen.moved());
        let json = frozen.operating_point_json();
        assert_eq!(json["inputs"][0]["frozen"], true);
        assert_eq!(json["inputs"][0]["driver"], "source.y");
        assert_eq!(json["warnings"][0]["code"], "W0501");
        let (m, g, l, a, k, d) = (2.0f64, 9.81f64, 0.5f64, 0.25f64, 20.0f64, 20.0f64);
        let (inertia, stiffness, damping) = (m * l * l, m * g * l + k * a * a, d * a * a);
        let wn = (stiffness / inertia).sqrt();
        let zeta = damping / (2.0 * (stiffness * inertia).sqrt());
        let options = Options { input_values: vec![("moment.tau".into(), 0.0)], ..Options::default() };
        let chosen = linearize_with(
            &c.model,
            &["moment.tau".into()],
            &["revolute.phi".into()],
            OperatingPoint::Steady,
            &exp,
            &options,
        )
        .expect("linearizes");
        assert!(chosen.point[0].abs() < 1e-12, "hanging straight down: {:?}", chosen.point);
        assert_eq!(chosen.held, [Held { name: "moment.tau".into(), value: 0.0, by: HeldBy::Chosen, analysed: true }]);
        assert!(chosen.warnings.is_empty(), "{:?}", chosen.warnings);
        let omegas = grid(1.0, 10.0, 200, true);
        let gain = frequency_response(&chosen, 0, 0, &omegas);
        let p = peaks(&chosen, 0, 0, &omegas, &gain);
        assert!((p[0].omega - wn * (1.0 - 2.0 * zeta * zeta).sqrt()).abs() < 1e-6, "{:?}", p[0]);
        // The frozen point's resonance is elsewhere: the silent error this fixes.
        let q = peaks(&frozen, 0, 0, &omegas, &frequency_response(&frozen, 0, 0, &omegas));
        assert!((q[0].omega - p[0].omega).abs() > 0.5, "{:?} against {:?}", q[0], p[0]);
        // Held without being an input: the modes about the undriven equilibrium.
        let held = linearize_with(&c.model, &[], &[], OperatingPoint::Steady, &exp, &options).expect("linearizes");
        assert!(held.point[0].abs() < 1e-12 && held.held[0].by == HeldBy::Chosen && !held.held[0].analysed);
        assert!((modes(&held).unwrap()[0].omega_n - wn).abs() < 1e-9 * wn);
        // Not cut: the drive inside the model is frozen too, and said so.
        let inside =
            linearize_with(&c.model, &[], &[], OperatingPoint::Steady, &exp, &Options::default()).expect("linearizes");
        assert!(inside.point[0].abs() > 0.1);
        assert_eq!(inside.held.len(), 1);
        assert!((inside.held[0].value - 10.0).abs() < 1e-9 && !inside.held[0].analysed, "{:?}", inside.held);
        assert!(
            inside.warnings.iter().any(|w| w.code == "W0501" && w.message.contains("moment.tau")),
            "{:?}",
            inside.warnings
        );
        // Example 1 is linear: its frozen drive (100 cos ωt, 100 at t = 0)
        // is shown but changes nothing, so no warning.
        let e1 = example1();
        let lin =
            linearize(&e1.model, &["force.f".into()], &["mass.s".into()], OperatingPoint::Steady, &e1.experiment())
                .expect("linearizes");
        assert!(!lin.depends_on_point && lin.warnings.is_empty(), "{:?}", lin.warnings);
        assert_eq!(lin.held[0].by, HeldBy::Driver { driver: "source.y".into(), varies: true });
        assert!(
            (lin.held[0].value - 100.0).abs() < 1e-9 && (lin.point[0] - 0.1).abs() < 1e-12,
            "F/k = 0.1 m: {:?} {:?}",
            lin.held,
            lin.point
        );
        assert!(frozen.depends_on_point);
        // A parameter is not an input value; a value must be finite.
        let bad = Options { input_values: vec![("k".into(), 1.0)], ..Options::default() };
        assert!(linearize_with(&c.model, &[], &[], OperatingPoint::Start, &exp, &bad)
            .unwrap_err()
            .to_string()
            .contains("is a parameter"));
        let bad = Options { input_values: vec![("moment.tau".into(), f64::NAN)], ..Options::default() };
        assert!(linearize_with(&c.model, &[], &[], OperatingPoint::Start, &exp, &bad)
            .unwrap_err()
            .to_string()
            .contains("not finite"));
    }

    /// Two inertias on a shaft (a spring-damper), nothing to ground: the
    /// free rotation is one rigid-body mode whatever the scale (the
    /// eigensolver returns the defective double zero as ±√(ε‖A‖), which
    /// was printed as an "overdamped" and an "unstable" mode), and the
    /// elastic mode has ω_n² = c (J₁ + J₂)/(J₁ J₂), ζ = d/(2√(c J_eff)),
    /// J_eff = J₁J₂/(J₁ + J₂); by the sparse iteration too.
    #[test]
    fn a_free_drivetrain_has_one_rigid_body_mode() {
        for (j1, j2, c, d) in [
            (0.1f64, 2.0f64, 1e5f64, 0.5f64),
            (1.0, 2.0, 1e3, 20.0),
            (1.0, 2.0, 1e5, 0.5),
            (5.0, 2.0, 10.0, 0.5),
            (0.1, 2.0, 10.0, 20.0),
            (1.0, 1.0, 100.0, 5.0),
        ] {
            let src = format!(
                "model Drive\n  import Rotational.*;\n  Inertia motor(J = {j1}, phi(start = 0, fixed = true), w(start = 0, fixed = true));\n  SpringDamper shaft(c = {c}, d = {d});\n  Inertia load(J = {j2}, phi(start = 0, fixed = true), w(start = 0, fixed = true));\nequation\n  connect(motor.flange_b, shaft.flange_a);\n  connect(shaft.flange_b, load.flange_a);\nend Drive;\n"
            );
            let model = Compiled::from_source("drive.vib", &src).expect("compiles");
            let lin =
                linearize(&model.model, &[], &[], OperatingPoint::Start, &model.experiment()).expect("linearizes");
            let j_eff = j1 * j2 / (j1 + j2);
            let wn = (c / j_eff).sqrt();
            let zeta = d / (2.0 * (c * j_eff).sqrt());
            let dense = modes(&lin).unwrap();
            let sparse = crate::modal::lowest_modes(&lin, 2).unwrap();
            for found in [dense, sparse] {
                assert_eq!(found.len(), 2, "J = {j1}, {j2}, c = {c}, d = {d}: {found:?}");
                assert_eq!(found[0].kind, ModeKind::RigidBody, "J = {j1}, {j2}, c = {c}, d = {d}: {found:?}");
                assert!(
                    found[0].shape.iter().all(|(_, x)| (x - 1.0).abs() < 1e-9),
                    "both turn together: {:?}",
                    found[0].shape
                );
                assert!((found[1].omega_n - wn).abs() < 1e-9 * wn, "ω_n = {} against {wn}", found[1].omega_n);
                assert!((found[1].zeta.unwrap() - zeta).abs() < 1e-9, "ζ = {:?} against {zeta}", found[1].zeta);
            }
        }
    }
}
