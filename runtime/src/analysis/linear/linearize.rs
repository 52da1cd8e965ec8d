//! Linearization: the model's inputs cut, the reduced system's analytic
//! Jacobian at the operating point, the state-space form.
//!
//! In: a flat model, the inputs to cut and the outputs, an operating point
//! and [`Options`]. Out: a [`Linear`] (dense A, B, C, D where asked for or
//! small, and always the sparse [`Pencil`]), the held inputs and W0501
//! warnings. Must not: print, or integrate itself (the operating point at a
//! time comes from `Simulator::run`).

use super::*;
use std::borrow::Cow;
use vib_compiler::{Positions, SymbolPosition};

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
    linearize_known(model, None, (inputs, outputs), at, exp, options)
}

/// As [`linearize_with`], given `reduced`, the model's reduced system as
/// the caller has it already (the command line reduced it to check the
/// model): the operating point's simulation uses it, and with nothing cut
/// (no inputs, no input values: `vibc modes`) it is the system linearized,
/// so the model is not reduced again. Given owned (`Cow::Owned`), the
/// system is linearized without a copy of it.
pub fn linearize_reduced(
    model: &FlatModel,
    reduced: Cow<'_, ReducedSystem>,
    (inputs, outputs): (&[String], &[String]),
    at: OperatingPoint,
    exp: &Experiment,
    options: &Options,
) -> Result<Linear, Error> {
    linearize_known(model, Some(reduced), (inputs, outputs), at, exp, options)
}

fn linearize_known(
    model: &FlatModel,
    known: Option<Cow<'_, ReducedSystem>>,
    (inputs, outputs): (&[String], &[String]),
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
    // The operating time, and which inputs the model drives itself.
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
    // The system linearized, and the uncut one if the model is simulated
    // to the operating point (below); a system given to own is not copied
    // when it is the one linearized.
    let (sys, mut known) = match known {
        Some(reduced) if cut_names.is_empty() => match reduced {
            Cow::Owned(r) => (r, None),
            Cow::Borrowed(r) => (r.clone(), Some(Cow::Borrowed(r))),
        },
        known => (reduce_model(&cut, &mut warnings).map_err(|d| AnalysisError::Reduce(d.message))?, known),
    };
    // The cut model's parameter and start values (a chosen input value is
    // the input's start), and its initial point: of a continuous model
    // from its initialization alone, else from a simulator, which is lent
    // the system and gives it back (a large model's system is its largest
    // structure; the lowering only adds expressions to its pool).
    let mut cut_exp = exp.clone();
    cut_exp.starts.extend(cut_vars.iter().filter_map(|&id| chosen(id).map(|x| (id, x))));
    let mut sys = sys;
    let (hybrid, held_vars, (mut values, mut y, mut yp)) =
        match crate::solve::simulate::initial_point_only(&cut, &mut sys, &cut_exp) {
            Some(point) => (false, Vec::new(), point?),
            None => {
                let mut sim = Simulator::new(&cut, sys);
                // A model with events of its own is linearized in the
                // discrete state it is in at the operating time (what a
                // simulation to there gives), held.
                let hybrid = sim.is_hybrid();
                let held_vars: Vec<VarId> = if hybrid { sim.event_plan().held.clone() } else { Vec::new() };
                let point = sim.initial_point(&cut_exp)?;
                sys = sim.into_system();
                (hybrid, held_vars, point)
            }
        };
    let runs_to_the_point = hybrid || !driven.is_empty() || time > exp.start;
    if runs_to_the_point && known.is_none() && cut_names.is_empty() {
        // Nothing was cut, so the system linearized (given to own, or
        // reduced here) is the uncut one: the run takes a copy of it from
        // before the Jacobians add to it, instead of reducing again.
        known = Some(Cow::Owned(sys.clone()));
    }
    let ns = sys.states.len();
    let states: Vec<String> = sys.states.iter().map(|s| sys.sym_name(*s)).collect();
    let lin = Jacobians::new(&mut sys, input_vars);
    let mut start = y[..ns].to_vec();
    // The operating point is the model's own, with its inputs driven as
    // they are: simulate the model as written to the chosen time (an
    // instant for `start` and `steady`), and take the states and the cut
    // inputs' values there (unless a value was chosen).
    let mut uncut: Option<ReducedSystem> = None;
    if runs_to_the_point {
        let sys0 = match known {
            Some(reduced) => reduced.into_owned(),
            None => reduce_model(model, &mut warnings).map_err(|d| AnalysisError::Reduce(d.message))?,
        };
        let mut run = exp.clone();
        run.stop = if time > exp.start { time } else { exp.start + 1e-9 * (1.0 + exp.start.abs()) };
        run.interval = run.stop - exp.start;
        // The discrete state too (the held variables, and the algebraic
        // unknowns, among them the discrete ones, as the first guess).
        // (A derivative unknown, `der(x)`, is no variable of the results.)
        let algebraic: Vec<Option<String>> =
            sys.algebraic.iter().map(|s| (s.order == 0).then(|| sys.sym_name(*s))).collect();
        let wanted: Vec<String> = states
            .iter()
            .cloned()
            .chain(driven.iter().map(|i| model.variables[*i].name.clone()))
            .chain(held_vars.iter().map(|v| model.variables[v.0 as usize].name.clone()))
            .chain(algebraic.iter().flatten().cloned())
            .collect();
        run.variables = Some(wanted);
        let mut to_the_point = Simulator::new(model, sys0);
        let r = to_the_point
            .run(&run, &mut |_| {})
            .map_err(|f| Error::Simulation { error: f.error, computed: f.partial.times.len() })?;
        let sys0 = to_the_point.into_system();
        // At the start, the last row at the start time: after the events
        // of the initialization, where a hybrid model has two rows.
        let row = if time > exp.start {
            r.times.len().saturating_sub(1)
        } else {
            r.times.iter().rposition(|t| *t == r.times[0]).unwrap_or(0)
        };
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
        for v in &held_vars {
            if let Some(x) = pick(&model.variables[v.0 as usize].name) {
                values[v.0 as usize] = x;
            }
        }
        for (j, name) in algebraic.iter().enumerate() {
            if let Some(x) = name.as_deref().and_then(pick) {
                y[ns + j] = x;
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
    let eval = |pool: &vib_compiler::ExprPool, e: ExprId| pool.eval(e, &|s| lin.value(s, &values, &y, &yp), time);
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
    let dm = if dense { ns + ucols.len() } else { 0 };
    // The right-hand sides' entries, by column.
    let mut rhs: Vec<Vec<(usize, f64)>> = vec![Vec::new(); dm];
    let mut pencil = Pencil { inputs: vec![Vec::new(); nu], ..Pencil::default() };
    let mut fw = Vec::with_capacity(if dense { lin.f_w.len() } else { 0 });
    for &(row, col, e) in &lin.f_w {
        let v = eval(&sys.pool, e);
        if dense {
            fw.push((row, col, v));
        }
        pencil.entries.push(if col < ns { (row, col, 0.0, v) } else { (row, col, v, 0.0) });
    }
    for &(row, col, e) in &lin.f_x {
        let v = eval(&sys.pool, e);
        if dense {
            rhs[col].push((row, -v));
        }
        pencil.entries.push((row, col, v, 0.0));
    }
    for &(row, i, k, e) in &lin.f_u {
        let v = eval(&sys.pool, e);
        if dense {
            rhs[ns + ucol(i, k)].push((row, -v));
        }
        pencil.inputs[i].push((row, k, v));
    }
    pencil.matching = sys.matching();
    // The outputs, and the rows of W they read (those of the unknowns of
    // w they depend on), besides the states' rows that A and B are.
    let mut output_exprs = Vec::with_capacity(outputs.len());
    for name in outputs {
        output_exprs.push(output_expr(&mut sys, name)?);
    }
    let mut w_row: Vec<Option<usize>> = (0..n).map(|r| (r < ns).then_some(r)).collect();
    let mut kept: Vec<usize> = (0..ns.min(n)).collect();
    if dense {
        for &e in &output_exprs {
            for s in sys.pool.symbols(e) {
                let row = match lin.positions.get(s) {
                    SymbolPosition::Derivative(j) => j,
                    SymbolPosition::Algebraic(j) => ns + j,
                    _ => continue,
                };
                if w_row[row].is_none() {
                    w_row[row] = Some(kept.len());
                    kept.push(row);
                }
            }
        }
    }
    let w = if n == 0 || !dense {
        // (Nothing dense for a large model unless asked for: its A alone
        // would be 800 MB at 10,000 states.)
        Mat::<f64>::zeros(0, dm)
    } else {
        solve_columns(n, &fw, pencil.matching.clone(), &rhs, &kept)?
    };
    let da = if dense { ns } else { 0 };
    // A is W's leading block: W itself when that is all of it (no inputs,
    // no outputs past the states' rows), else a copy.
    let (a, w) =
        if (w.nrows(), w.ncols()) == (da, da) { (w, None) } else { (Mat::from_fn(da, da, |i, j| w[(i, j)]), Some(w)) };
    let w_at = |r: usize, c: usize| w.as_ref().map_or_else(|| a[(r, c)], |w| w[(r, c)]);
    // B_k, D_k per input derivative order k (D_k may reach orders the
    // residuals do not, when an output is an input's derivative).
    let mut b_k: Vec<Mat<f64>> = Vec::new();
    let mut d_k: Vec<Mat<f64>> = Vec::new();
    let ny = if dense { outputs.len() } else { 0 };
    let nb = if dense { nu } else { 0 };
    for &(i, k) in &ucols {
        grow(&mut b_k, k, da, nb);
        for r in 0..da {
            b_k[k as usize][(r, i)] = w_at(r, ns + ucol(i, k));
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
    for (o, &e) in output_exprs.iter().enumerate() {
        let (mut g_cols, mut g_u) = (Vec::new(), vec![Vec::new(); nu]);
        for s in sys.pool.symbols(e) {
            let de = sys.pool.diff(e, s);
            depends_on_point |= !constant_at_every_point(model, &sys.pool, de);
            let g = eval(&sys.pool, de);
            let row = match (lin.positions.get(s), lin.input(s)) {
                (SymbolPosition::State(i), _) => {
                    g_cols.push((i, g, 0.0));
                    if dense {
                        c[(o, i)] += g;
                    }
                    None
                }
                (SymbolPosition::Derivative(j), _) => {
                    g_cols.push((j, 0.0, g));
                    Some(j)
                }
                (SymbolPosition::Algebraic(j), _) => {
                    g_cols.push((ns + j, g, 0.0));
                    Some(ns + j)
                }
                (SymbolPosition::Known, Some((index, order))) => {
                    g_u[index].push((order, g));
                    if dense {
                        grow(&mut d_k, order, ny, nb);
                        d_k[order as usize][(o, index)] += g;
                    }
                    None
                }
                (SymbolPosition::Known, None) => None,
            };
            // An unknown of w: through W's row, on the states and inputs.
            if let (Some(j), true) = (row.and_then(|j| w_row[j]), dense) {
                for i in 0..ns {
                    c[(o, i)] += g * w_at(j, i);
                }
                for &(i, k) in &ucols {
                    grow(&mut d_k, k, ny, nb);
                    d_k[k as usize][(o, i)] += g * w_at(j, ns + ucol(i, k));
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
        a: positive_zeros(a),
        b: positive_zeros(realized.b),
        c: positive_zeros(c),
        d: positive_zeros(realized.d),
        shift: realized.shift.into_iter().map(positive_zeros).collect(),
        improper: realized.improper.into_iter().map(positive_zeros).collect(),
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
    if hybrid {
        // The discrete variables' values at the point (the held ones, and
        // the discrete unknowns, most of them observed).
        let mut shown = Vec::new();
        let mut held = vec![false; cut.variables.len()];
        held_vars.iter().for_each(|h| held[h.0 as usize] = true);
        for (i, v) in cut.variables.iter().enumerate() {
            if !(v.is_discrete() || held[i]) || matches!(v.variability, Variability::Parameter | Variability::Constant)
            {
                continue;
            }
            if let Ok(e) = output_expr(&mut sys, &v.name) {
                shown.push(format!("{} = {}", v.name, eval(&sys.pool, e)));
            }
        }
        out.warnings.push(discrete_state_warning(&shown, time));
    }
    Ok(out)
}

/// W0505: a model with events is linearized in its discrete state at the
/// operating time, held: `shown` are the variables `when`s assign and the
/// discrete unknowns (Integer, Boolean, `discrete`), with their values.
fn discrete_state_warning(shown: &[String], time: f64) -> Warning {
    Warning {
        code: "W0505",
        message: format!(
            "the model has events of its own: it is linearized in its discrete state at t = {time}, held ({}); another state (a clutch locked instead of slipping) is another linear model",
            if shown.is_empty() { "no discrete variables".to_string() } else { shown.join(", ") }
        ),
        hint: "choose the operating time (`--at T`) where the model is in the state to analyse".to_string(),
    }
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
fn constant_at_every_point(model: &FlatModel, pool: &vib_compiler::ExprPool, e: ExprId) -> bool {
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

/// W = F_w⁻¹ R on the rows `kept` (in that order), R given by its columns'
/// entries: one sparse LU of F_w (of `n × n`, from its entries and the
/// matching that puts the entry each equation solves for on the diagonal)
/// and a solve per column. A dense F_w was 0.9 GB, and its LU O(n³), at
/// 2,000 masses; W itself is only kept where A, B, C and D read it.
pub(super) fn solve_columns(
    n: usize,
    fw: &[(usize, usize, f64)],
    matching: Vec<usize>,
    rhs: &[Vec<(usize, f64)>],
    kept: &[usize],
) -> Result<Mat<f64>, AnalysisError> {
    let mut lu = SparseFactor::<f64>::new(n, Some(matching));
    lu.factorize(|add| fw.iter().for_each(|&(r, c, v)| add(r, c, v))).map_err(|_| AnalysisError::Singular)?;
    let mut w = Mat::<f64>::zeros(kept.len(), rhs.len());
    let (mut b, mut x) = (vec![0.0; n], vec![0.0; n]);
    for (col, entries) in rhs.iter().enumerate() {
        b.iter_mut().for_each(|v| *v = 0.0);
        for &(r, v) in entries {
            b[r] += v;
        }
        // (A singular F_w has no W: the factorization's least-norm answer,
        // right for stuck friction in a simulation, is not one here.)
        if !lu.solve(&b, &mut x) || lu.min_norm().is_some() {
            return Err(AnalysisError::Singular);
        }
        for (k, &r) in kept.iter().enumerate() {
            w[(k, col)] = x[r];
        }
    }
    Ok(w)
}

/// `m` with its zeros +0.0: a solve makes −0.0 of a zero right-hand side,
/// which every reader of the matrices (the text, JSON, Python) would show
/// as `-0`.
fn positive_zeros(mut m: Mat<f64>) -> Mat<f64> {
    for j in 0..m.ncols() {
        m.col_as_slice_mut(j).iter_mut().for_each(|x| *x += 0.0);
    }
    m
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
type CutModel<'m> = (Cow<'m, FlatModel>, Vec<VarId>, Vec<Option<String>>);

/// The model with each input connector variable among `inputs` cut from
/// what drives it (its connection equation removed, the variable made an
/// input of the model); parameters stay. Returns the input variables and,
/// for each cut one, what drove it (the other side of the connection).
/// With nothing to cut, the model itself (no copy: it is the largest
/// structure a linearization holds).
fn cut_inputs<'m>(model: &'m FlatModel, inputs: &[String]) -> Result<CutModel<'m>, Error> {
    if inputs.is_empty() {
        return Ok((Cow::Borrowed(model), Vec::new(), Vec::new()));
    }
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
    Ok((Cow::Owned(cut), vars, drivers))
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
    /// Where each symbol sits: a state (a column of F_x), a state's
    /// derivative (of F_w: w = (x′, z)), an algebraic unknown (column
    /// ns + j of F_w), or known; a known one may be an input's derivative.
    positions: Positions,
    /// Each cut input's variable and its index among the inputs.
    inputs: rustc_hash::FxHashMap<VarId, usize>,
}

impl Jacobians {
    fn new(sys: &mut ReducedSystem, inputs: &[VarId]) -> Jacobians {
        let ns = sys.states.len();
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
            positions: sys.positions(),
            inputs: input_index,
        };
        lin.residuals = sys.equations.iter().map(|e| e.residual).collect();
        let (mut wrt, mut at) = (Vec::new(), Vec::new());
        for row in 0..lin.residuals.len() {
            let r = lin.residuals[row];
            wrt.clear();
            at.clear();
            for s in sys.pool.symbols(r) {
                let (position, input) = (lin.positions.get(s), lin.input(s));
                if (position, input) != (SymbolPosition::Known, None) {
                    wrt.push(s);
                    at.push((position, input));
                }
            }
            for (d, &(position, input)) in sys.pool.partials(r, &wrt).into_iter().zip(&at) {
                if sys.pool.as_const(d) == Some(0.0) {
                    continue;
                }
                match (position, input) {
                    (SymbolPosition::State(k), _) => {
                        lin.f_x.push((row, k, d));
                        lin.f_xz.push((row, k, d));
                    }
                    (SymbolPosition::Derivative(k), _) => lin.f_w.push((row, k, d)),
                    (SymbolPosition::Algebraic(j), _) => {
                        lin.f_w.push((row, ns + j, d));
                        lin.f_xz.push((row, ns + j, d));
                    }
                    (SymbolPosition::Known, Some((index, order))) => lin.f_u.push((row, index, order, d)),
                    (SymbolPosition::Known, None) => {}
                }
            }
        }
        lin
    }

    /// The input `s` is a derivative of, as (input, order), if it is one
    /// (a known symbol: an unknown's position comes first).
    fn input(&self, s: Sym) -> Option<(usize, u8)> {
        self.inputs.get(&s.var).map(|&index| (index, s.order))
    }

    /// A symbol's value at the operating point; a held input's derivatives
    /// are zero.
    fn value(&self, s: Sym, values: &[f64], y: &[f64], yp: &[f64]) -> f64 {
        match self.positions.get(s) {
            SymbolPosition::State(k) => y[k],
            SymbolPosition::Derivative(k) => yp[k],
            SymbolPosition::Algebraic(j) => y[self.ns + j],
            SymbolPosition::Known if s.order == 0 => values.get(s.var.0 as usize).copied().unwrap_or(f64::NAN),
            SymbolPosition::Known => 0.0,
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
    let Some(i) = sys.names.iter().position(|n| n == name) else {
        // Suggest a variable rather than a parameter.
        let variables = sys
            .outputs
            .iter()
            .zip(&sys.names)
            .filter(|(o, _)| !matches!(o, Output::Parameter(_)))
            .map(|(_, n)| n.as_str());
        let suggestion = vib_compiler::diagnostic::did_you_mean(name, variables);
        return Err(NameError::UnknownVariable { name: name.to_string(), suggestion });
    };
    let (sign, at, out) = match &sys.outputs[i] {
        Output::Alias { sign, of } => (*sign, of.0 as usize, sys.outputs[of.0 as usize].clone()),
        o => (1.0, i, o.clone()),
    };
    let e = match out {
        Output::State(k) => sys.pool.sym(sys.states[k]),
        Output::Algebraic(j) => sys.pool.sym(sys.algebraic[j]),
        Output::Known(e) | Output::Observed(e) => e,
        Output::Parameter(_) | Output::Held => sys.pool.var(VarId(at as u32)),
        Output::Alias { .. } => return Err(NameError::AliasOfAlias { name: name.to_string() }),
    };
    let s = sys.pool.constant(sign);
    Ok(sys.pool.mul(s, e))
}

/// `der(x_j) = x_k` equations: state k is the velocity of state j.
fn velocities(sys: &ReducedSystem) -> Vec<Option<usize>> {
    let ns = sys.states.len();
    let mut of = vec![None; ns];
    let positions = sys.positions();
    for eq in &sys.equations {
        let syms = sys.pool.symbols(eq.residual);
        if let [a, b] = syms[..] {
            let (x, d) = if a.order == 0 { (a, b) } else { (b, a) };
            if let (SymbolPosition::State(k), SymbolPosition::State(j)) =
                (positions.get(x), positions.get(Sym { var: d.var, order: d.order.saturating_sub(1) }))
            {
                if d.order >= 1 && k != j && of[k].is_none() {
                    of[k] = Some(j);
                }
            }
        }
    }
    of
}
