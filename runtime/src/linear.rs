//! Vibration analysis on the compiled model: linearization, modal analysis
//! and frequency response.
//!
//! In: a flat model, the names of its inputs (input connector variables,
//! cut from what drives them, or parameters) and outputs (any variable),
//! and an operating point. Out: the state-space matrices A, B, C, D of
//! `x' = A x + B u, y = C x + D u` about that point, computed from the
//! analytic Jacobian of the reduced index-1 system: with w = (x', z) the
//! unknowns the integrator solves for, `F_w dw = −(F_x dx + F_u du)`, so
//! `A` and `B` are the x′ rows of `−F_w⁻¹ [F_x F_u]`, and an output
//! `y = g(x, w, u)` gives `C = g_x + g_w W_x`, `D = g_u + g_w W_u`.
//! Then the modes (eigenvalues and eigenvectors of A) and G(jω).

use crate::simulate::{Experiment, Simulator};
use crate::sparse::SparseFactor;
pub use faer::{c64, Mat};
use vib_compiler::flatten::flat::{FExpr, FlatModel, OriginKind, VarId, Variability};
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
    type Err = String;
    fn from_str(s: &str) -> Result<OperatingPoint, String> {
        match s {
            "start" => Ok(OperatingPoint::Start),
            "steady" => Ok(OperatingPoint::Steady),
            t => t.parse::<f64>().ok().filter(|x| x.is_finite()).map(OperatingPoint::Time).ok_or_else(|| format!("`{t}` is not `start`, `steady` or a time")),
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
    /// The time of the operating point, and the states' values there.
    pub time: f64,
    pub point: Vec<f64>,
    /// For each state, the state it is the derivative of (`v` of `s` when
    /// `der(s) = v`), so that mode shapes can show positions only.
    pub velocity_of: Vec<Option<usize>>,
    /// The linearized DAE itself, sparse: what large frequency responses
    /// solve instead of forming (jωI − A)⁻¹.
    pub pencil: Pencil,
}

/// The linearized reduced system `F_x X + jω F_x′ X + F_z Z = −F_u U`
/// (rows: the residuals in BLT order; columns: the states, then the
/// algebraic unknowns) and each output's `g_x X + jω g_x′ X + g_z Z + g_u U`.
#[derive(Clone, Debug, Default)]
pub struct Pencil {
    /// (row, column, F_x, F_x′) for state columns; (row, column, F_z, 0)
    /// for algebraic ones.
    pub entries: Vec<(usize, usize, f64, f64)>,
    /// Per input: (row, ∂F/∂u).
    pub inputs: Vec<Vec<(usize, f64)>>,
    /// Per output: (column, ∂g/∂x or ∂g/∂z, ∂g/∂x′) and per input ∂g/∂u.
    pub outputs: Vec<PencilOutput>,
    /// The column each row is solved for (the BLT matching).
    pub matching: Vec<usize>,
}

/// One output's row of the pencil: (column, ∂g/∂x or ∂g/∂z, ∂g/∂x′) for
/// the columns it depends on, and ∂g/∂u per input.
pub type PencilOutput = (Vec<(usize, f64, f64)>, Vec<f64>);

/// Linearizes `model` about `at`; `exp` gives the start time and parameter
/// values.
pub fn linearize(model: &FlatModel, inputs: &[String], outputs: &[String], at: OperatingPoint, exp: &Experiment) -> Result<Linear, String> {
    linearize_with(model, inputs, outputs, at, exp, true)
}

/// As [`linearize`], but above 64 states only the sparse [`Pencil`] is
/// built (A, B, C, D are left empty): what a frequency response of a large
/// model needs, without the O(n³) dense state-space form.
pub fn linearize_sparse(model: &FlatModel, inputs: &[String], outputs: &[String], at: OperatingPoint, exp: &Experiment) -> Result<Linear, String> {
    linearize_with(model, inputs, outputs, at, exp, false)
}

fn linearize_with(model: &FlatModel, inputs: &[String], outputs: &[String], at: OperatingPoint, exp: &Experiment, dense: bool) -> Result<Linear, String> {
    let (cut, input_vars) = cut_inputs(model, inputs)?;
    let mut warnings = Vec::new();
    let sys = reduce_model(&cut, &mut warnings).map_err(|d| d.message)?;
    let mut sim = Simulator::new(&cut, sys.clone());
    // The cut model's parameter and start values, and its initial point.
    let (mut values, mut y, mut yp) = sim.initial_point(exp).map_err(|e| e.to_string())?;
    let mut sys = sys;
    let ns = sys.states.len();
    let states: Vec<String> = sys.states.iter().map(|s| sys.sym_name(*s)).collect();
    let lin = Jacobians::new(&mut sys, &input_vars);
    // The operating point is the model's own, with its inputs driven as
    // they are: simulate the model as written to the chosen time (an
    // instant for `start` and `steady`), and take the states and the cut
    // inputs' values there.
    let time = match at {
        OperatingPoint::Time(t) if t < exp.start => return Err(format!("the operating time {t} is before the start time {}", exp.start)),
        OperatingPoint::Time(t) => t,
        _ => exp.start,
    };
    let driven: Vec<usize> = input_vars.iter().map(|v| v.0 as usize).filter(|i| !matches!(model.variables[*i].variability, Variability::Parameter | Variability::Constant)).collect();
    if !driven.is_empty() || time > exp.start {
        let sys0 = reduce_model(model, &mut warnings).map_err(|d| d.message)?;
        let mut run = exp.clone();
        run.stop = if time > exp.start { time } else { exp.start + 1e-9 * (1.0 + exp.start.abs()) };
        run.interval = run.stop - exp.start;
        let wanted: Vec<String> = states.iter().cloned().chain(driven.iter().map(|i| model.variables[*i].name.clone())).collect();
        run.variables = Some(wanted);
        let r = Simulator::new(model, sys0).run(&run, &mut |_| {}).map_err(|f| f.to_string())?;
        let row = if time > exp.start { r.times.len().saturating_sub(1) } else { 0 };
        let pick = |name: &str| r.names.iter().position(|n| n == name).map(|j| r.row(row)[j]);
        for (k, name) in states.iter().enumerate() {
            if let Some(v) = pick(name) {
                y[k] = v;
            }
        }
        for i in &driven {
            if let Some(v) = pick(&model.variables[*i].name) {
                values[*i] = v;
            }
        }
        lin.solve_unknowns(&sys, &values, time, &mut y, &mut yp, false)?;
    }
    if at == OperatingPoint::Steady {
        yp[..ns].iter_mut().for_each(|v| *v = 0.0);
        lin.solve_unknowns(&sys, &values, time, &mut y, &mut yp, true)?;
    }
    let n = ns + sys.algebraic.len();
    let eval = |pool: &vib_compiler::symbolic::ExprPool, e: ExprId| pool.eval(e, &|s| lin.value(s, &values, &y, &yp), time);
    // F_w W = −[F_x F_u].
    let nu = input_vars.len();
    let dense = dense || ns <= 64;
    let (dn, dm) = if dense { (n, ns + nu) } else { (0, 0) };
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
    for &(row, col, e) in &lin.f_xu {
        let v = eval(&sys.pool, e);
        if dense {
            rhs[(row, col)] -= v;
        }
        if col < ns {
            pencil.entries.push((row, col, v, 0.0));
        } else {
            pencil.inputs[col - ns].push((row, v));
        }
    }
    pencil.matching = sys.matching();
    let w = if n == 0 || !dense {
        // (Nothing dense for a large model: an n × n zero matrix alone
        // would be 800 MB at 10,000 states.)
        Mat::<f64>::zeros(0, if dense { ns + nu } else { 0 })
    } else {
        use faer::linalg::solvers::Solve;
        fw.partial_piv_lu().solve(&rhs)
    };
    if (0..w.nrows()).any(|i| (0..w.ncols()).any(|j| !w[(i, j)].is_finite())) {
        return Err("the system is singular at the operating point: it cannot be linearized there".into());
    }
    let (da, db) = if dense { (ns, nu) } else { (0, 0) };
    let a = Mat::from_fn(da, da, |i, j| w[(i, j)]);
    let b = Mat::from_fn(da, db, |i, j| w[(i, ns + j)]);
    // Outputs.
    let mut c = Mat::<f64>::zeros(if dense { outputs.len() } else { 0 }, da);
    let mut d = Mat::<f64>::zeros(if dense { outputs.len() } else { 0 }, db);
    for (k, name) in outputs.iter().enumerate() {
        let e = output_expr(&mut sys, name)?;
        let (mut g_cols, mut g_u) = (Vec::new(), vec![0.0; nu]);
        for s in sys.pool.symbols(e) {
            let de = sys.pool.diff(e, s);
            let g = eval(&sys.pool, de);
            match lin.column(s) {
                Some(Column::State(i)) => g_cols.push((i, g, 0.0)),
                Some(Column::Unknown(j)) if j < ns => g_cols.push((j, 0.0, g)),
                Some(Column::Unknown(j)) => g_cols.push((j, g, 0.0)),
                Some(Column::Input(i)) => g_u[i] += g,
                None => {}
            }
            match lin.column(s) {
                _ if !dense => {}
                Some(Column::State(i)) => c[(k, i)] += g,
                Some(Column::Unknown(j)) => {
                    for i in 0..ns {
                        c[(k, i)] += g * w[(j, i)];
                    }
                    for i in 0..nu {
                        d[(k, i)] += g * w[(j, ns + i)];
                    }
                }
                Some(Column::Input(i)) => d[(k, i)] += g,
                None => {}
            }
        }
        pencil.outputs.push((g_cols, g_u));
    }
    let velocity_of = velocities(&sys);
    Ok(Linear { states, inputs: inputs.to_vec(), outputs: outputs.to_vec(), a, b, c, d, time, point: y[..ns].to_vec(), velocity_of, pencil })
}

/// The model with each input connector variable among `inputs` cut from
/// what drives it (its connection equation removed, the variable made an
/// input of the model); parameters stay. Returns the input variables.
fn cut_inputs(model: &FlatModel, inputs: &[String]) -> Result<(FlatModel, Vec<VarId>), String> {
    let mut cut = model.clone();
    let mut vars = Vec::new();
    for name in inputs {
        let Some(i) = cut.variables.iter().position(|v| &v.name == name) else {
            let names = cut.variables.iter().map(|v| v.name.as_str());
            let hint = vib_compiler::diagnostic::did_you_mean(name, names).map(|b| format!("; did you mean `{b}`?")).unwrap_or_default();
            return Err(format!("the model has no variable `{name}`{hint}"));
        };
        let id = VarId(i as u32);
        vars.push(id);
        let v = &cut.variables[i];
        if matches!(v.variability, Variability::Parameter | Variability::Constant) || v.external_input {
            continue;
        }
        if v.causality != vib_compiler::flatten::flat::Causality::Input {
            return Err(format!("`{name}` is neither an input nor a parameter: inputs are input connector variables (such as a Force's `f`) or parameters"));
        }
        let is_v = |e: &FExpr| matches!(e, FExpr::Var(x) if *x == id);
        let before = cut.equations.len();
        cut.equations.retain(|eq| !(matches!(eq.origin.kind, OriginKind::Connection { .. }) && (is_v(&eq.lhs) || is_v(&eq.rhs))));
        if cut.equations.len() + 1 != before {
            return Err(format!("`{name}` is driven by {} connections; an input to cut has one", before - cut.equations.len()));
        }
        cut.variables[i].external_input = true;
    }
    Ok((cut, vars))
}

enum Column {
    State(usize),
    /// Index into w = (x′, z).
    Unknown(usize),
    Input(usize),
}

/// The symbolic Jacobian entries of the residuals: F_w (w = x′, z) and
/// [F_x F_u], as (row, column, expression).
struct Jacobians {
    ns: usize,
    f_w: Vec<(usize, usize, ExprId)>,
    f_xu: Vec<(usize, usize, ExprId)>,
    /// F_x and F_z for the steady-state solve: (row, column in (x, z)).
    f_xz: Vec<(usize, usize, ExprId)>,
    residuals: Vec<ExprId>,
    where_is: rustc_hash::FxHashMap<Sym, (u8, usize)>,
}

impl Jacobians {
    fn new(sys: &mut ReducedSystem, inputs: &[VarId]) -> Jacobians {
        let ns = sys.states.len();
        let mut where_is = rustc_hash::FxHashMap::default();
        for (k, s) in sys.states.iter().enumerate() {
            where_is.insert(*s, (0u8, k));
            where_is.insert(s.der(), (1u8, k));
        }
        for (j, s) in sys.algebraic.iter().enumerate() {
            where_is.insert(*s, (2u8, j));
        }
        for (i, v) in inputs.iter().enumerate() {
            where_is.entry(Sym::new(*v)).or_insert((3u8, i));
        }
        let residuals: Vec<ExprId> = sys.equations.iter().map(|e| e.residual).collect();
        let (mut f_w, mut f_xu, mut f_xz) = (Vec::new(), Vec::new(), Vec::new());
        for (row, &r) in residuals.iter().enumerate() {
            for s in sys.pool.symbols(r) {
                let Some(&(kind, k)) = where_is.get(&s) else { continue };
                let d = sys.pool.diff(r, s);
                if sys.pool.as_const(d) == Some(0.0) {
                    continue;
                }
                match kind {
                    0 => {
                        f_xu.push((row, k, d));
                        f_xz.push((row, k, d));
                    }
                    1 => f_w.push((row, k, d)),
                    2 => {
                        f_w.push((row, ns + k, d));
                        f_xz.push((row, ns + k, d));
                    }
                    _ => f_xu.push((row, ns + k, d)),
                }
            }
        }
        Jacobians { ns, f_w, f_xu, f_xz, residuals, where_is }
    }

    fn column(&self, s: Sym) -> Option<Column> {
        match self.where_is.get(&s)? {
            (0, k) => Some(Column::State(*k)),
            (1, k) => Some(Column::Unknown(*k)),
            (2, j) => Some(Column::Unknown(self.ns + j)),
            (_, i) => Some(Column::Input(*i)),
        }
    }

    fn value(&self, s: Sym, values: &[f64], y: &[f64], yp: &[f64]) -> f64 {
        match self.where_is.get(&s) {
            Some((0, k)) => y[*k],
            Some((1, k)) => yp[*k],
            Some((2, j)) => y[self.ns + j],
            _ if s.order == 0 => values.get(s.var.0 as usize).copied().unwrap_or(f64::NAN),
            _ => 0.0,
        }
    }

    /// Newton's method on the residuals: for the unknowns w = (x′, z) at
    /// the given states, or (`steady`) for the states and z with x′ = 0.
    fn solve_unknowns(&self, sys: &ReducedSystem, values: &[f64], t: f64, y: &mut [f64], yp: &mut [f64], steady: bool) -> Result<(), String> {
        use faer::linalg::solvers::Solve;
        let n = self.residuals.len();
        let ns = self.ns;
        let entries = if steady { &self.f_xz } else { &self.f_w };
        for _ in 0..50 {
            let r: Vec<f64> = self.residuals.iter().map(|e| sys.pool.eval(*e, &|s| self.value(s, values, y, yp), t)).collect();
            let norm = r.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if !norm.is_finite() {
                return Err("the residuals are not finite at the operating point".into());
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
                    return Err(if steady { "no equilibrium found: the steady-state system is singular (a free rigid-body motion?)".into() } else { "the system is singular at the operating point".into() });
                }
                match (col < ns, steady) {
                    (true, false) => yp[col] += dv,
                    (true, true) => y[col] += dv,
                    (false, _) => y[col] += dv,
                }
            }
        }
        Err(if steady { "no equilibrium found: Newton's method did not converge".into() } else { "the unknowns at the operating point did not converge".into() })
    }
}

/// The expression of a variable in the reduced system.
fn output_expr(sys: &mut ReducedSystem, name: &str) -> Result<ExprId, String> {
    let Some(i) = sys.outputs.iter().position(|(n, _)| n == name) else {
        // Suggest a variable rather than a parameter.
        let variables = sys.outputs.iter().filter(|(_, o)| !matches!(o, Output::Parameter(_))).map(|(n, _)| n.as_str());
        let hint = vib_compiler::diagnostic::did_you_mean(name, variables).map(|b| format!("; did you mean `{b}`?")).unwrap_or_default();
        return Err(format!("the model has no variable `{name}`{hint}"));
    };
    let (sign, out) = match &sys.outputs[i].1 {
        Output::Alias { sign, of } => (*sign, sys.outputs[of.0 as usize].1.clone()),
        o => (1.0, o.clone()),
    };
    let e = match out {
        Output::State(k) => sys.pool.sym(sys.states[k]),
        Output::Algebraic(j) => sys.pool.sym(sys.algebraic[j]),
        Output::Known(e) | Output::Observed(e) => e,
        Output::Parameter(_) => sys.pool.var(VarId(i as u32)),
        Output::Alias { .. } => return Err(format!("`{name}` is an alias of an alias (not expected)")),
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
            if let (Some(&k), Some(&j)) = (index.get(&x), index.get(&Sym { var: d.var, order: d.order.saturating_sub(1) })) {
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
pub fn modes(lin: &Linear) -> Result<Vec<Mode>, String> {
    let ns = lin.a.nrows();
    if ns == 0 {
        return Ok(Vec::new());
    }
    let evd = lin.a.eigen().map_err(|e| format!("the eigenvalue problem failed: {e:?}"))?;
    let (u, s) = (evd.U(), evd.S());
    let lambdas: Vec<c64> = (0..ns).map(|i| s[i]).collect();
    let vectors: Vec<Vec<c64>> = (0..ns).map(|i| (0..ns).map(|k| u[(k, i)]).collect()).collect();
    Ok(classify(lin, &lambdas, &vectors))
}

/// Modes from eigenvalues and their eigenvectors on the states (all of
/// them, or those nearest a shift), sorted by ω_n.
pub(crate) fn classify(lin: &Linear, lambdas: &[c64], vectors: &[Vec<c64>]) -> Vec<Mode> {
    let ns = lin.states.len();
    let scale = lambdas.iter().map(|l| l.norm()).fold(0.0, f64::max).max(1.0);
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
        if l.im.abs() > tol {
            if l.im > 0.0 {
                let wn = l.norm();
                out.push(Mode { kind: ModeKind::Oscillatory, eigenvalue: *l, omega_n: wn, freq_hz: wn / (2.0 * std::f64::consts::PI), omega_d: l.im, zeta: Some(-l.re / wn), shape: shape_of(i) });
            }
        } else if l.re.abs() <= tol {
            rigid.push(i);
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
        out.push(Mode { kind: ModeKind::RigidBody, eigenvalue: c64::new(0.0, 0.0), omega_n: 0.0, freq_hz: 0.0, omega_d: 0.0, zeta: None, shape: shape_of(i) });
    }
    let mut used = vec![false; real.len()];
    for a in 0..real.len() {
        if used[a] {
            continue;
        }
        used[a] = true;
        let (i, l1) = real[a];
        let partner = (a + 1..real.len()).find(|b| !used[*b] && l1 < 0.0 && real[*b].1 < 0.0 && parallel(i, real[*b].0));
        match partner {
            Some(b) => {
                used[b] = true;
                let l2 = real[b].1;
                let wn = (l1 * l2).sqrt();
                out.push(Mode { kind: ModeKind::Overdamped, eigenvalue: c64::new(l1.max(l2), 0.0), omega_n: wn, freq_hz: wn / (2.0 * std::f64::consts::PI), omega_d: 0.0, zeta: Some(-(l1 + l2) / (2.0 * wn)), shape: shape_of(i) });
            }
            None => {
                let kind = if l1 < 0.0 { ModeKind::Overdamped } else { ModeKind::Unstable };
                out.push(Mode { kind, eigenvalue: c64::new(l1, 0.0), omega_n: l1.abs(), freq_hz: l1.abs() / (2.0 * std::f64::consts::PI), omega_d: 0.0, zeta: None, shape: shape_of(i) });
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

/// G(jω) for input `i` and output `o`: `C (jωI − A)⁻¹ B + D`, prepared
/// once and evaluated at any ω. Up to 64 states the dense complex system
/// is solved at each frequency; above, the sparse linearized DAE itself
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
        let sparse = if lin.states.len() > 64 || !dense { PencilLu::new(&lin.pencil).map(std::cell::RefCell::new) } else { None };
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
        let d = c64::new(lin.d[(self.o, self.i)], 0.0);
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
    let mut b = vec![c64::new(0.0, 0.0); lu.size()];
    for &(r, v) in &p.inputs[i] {
        b[r] -= c64::new(v, 0.0);
    }
    let mut x = vec![c64::new(0.0, 0.0); lu.size()];
    if !lu.solve(&b, &mut x) {
        return None;
    }
    let (g_cols, g_u) = &p.outputs[o];
    let mut y = c64::new(g_u[i], 0.0);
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
        let lin = linearize(&c.model, &["force.f".into()], &["mass.s".into(), "mass.v".into(), "springDamper.f".into()], OperatingPoint::Start, &c.experiment()).expect("linearizes");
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
        let at1 = linearize(&c.model, &["force.f".into()], &["mass.s".into()], OperatingPoint::Time(1.0), &c.experiment()).expect("linearizes");
        assert_eq!(at1.time, 1.0);
        assert!((at1.point[0] - crate::tests::example1_closed_form()(1.0)).abs() < 2e-5, "{:?}", at1.point);
        assert!(close(at1.a[(1, 0)], -100.0) && close(at1.a[(1, 1)], -10.0));
        // A parameter as input: ∂v′/∂k = −s/m at the start point s = 0.01;
        // the spring force k s + c v changes by s per unit k.
        let lin = linearize(&c.model, &["springDamper.c".into()], &["springDamper.f".into()], OperatingPoint::Start, &c.experiment()).expect("linearizes");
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
            let lin = linearize(&c.model, &["force.f".into()], &["mass.s".into()], OperatingPoint::Start, &exp).expect("linearizes");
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
                assert!((p[0].omega / wn - r_peak).abs() < 1e-9, "ζ = {zeta}: peak at r = {} against {r_peak}", p[0].omega / wn);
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
        let cases: [(Vec<f64>, Vec<f64>); 2] = [(vec![1.0, 2.0], vec![100.0, 50.0]), (vec![1.0, 1.5, 0.5], vec![200.0, 80.0, 120.0])];
        for (masses, springs) in cases {
            let beta = 0.002;
            let n = masses.len();
            let mut src = String::from("model Chain\n  import Translational.*;\n  Fixed wall;\n");
            for i in 0..n {
                src += &format!("  Mass m{i}(m = {}, s(start = 0, fixed = true), v(start = 0, fixed = true));\n", masses[i]);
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
                assert!((mode.zeta.unwrap() - beta * w / 2.0).abs() < 1e-9, "ζ = {:?} against {}", mode.zeta, beta * w / 2.0);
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
        let lin = linearize(&c.model, &[], &["mass.s".into()], OperatingPoint::Steady, &c.experiment()).expect("linearizes");
        assert!((lin.point[0] - 30.0 / 200.0).abs() < 1e-12, "static deflection F/k: {:?}", lin.point);
        let m = modes(&lin).unwrap();
        assert!((m[0].omega_n - 10.0).abs() < 1e-10 && m[0].zeta.unwrap().abs() < 1e-12);
        let free = "model Free\n  import Translational.*;\n  Mass mass(m = 2, s(start = 0, fixed = true), v(start = 0, fixed = true));\n  Force push;\n  Blocks.Constant none(k = 1);\nequation\n  connect(mass.flange_b, push.flange);\n  connect(none.y, push.f);\nend Free;\n";
        let c = Compiled::from_source("free.vib", free).expect("compiles");
        let lin = linearize(&c.model, &["push.f".into()], &["mass.s".into()], OperatingPoint::Start, &c.experiment()).expect("linearizes");
        let m = modes(&lin).unwrap();
        assert_eq!(m.len(), 1, "one free body, one rigid-body mode (a double, defective zero): {m:?}");
        assert_eq!(m[0].kind, ModeKind::RigidBody);
        // 1/(m (jω)²): |G| = 1/(m ω²), with a defective A (a double zero).
        let g = frequency_response(&lin, 0, 0, &[2.0]);
        assert!((g[0].norm() - 1.0 / (2.0 * 4.0)).abs() < 1e-12);
        // Bad inputs are errors, not panics.
        assert!(linearize(&c.model, &["mass.s".into()], &[], OperatingPoint::Start, &c.experiment()).unwrap_err().contains("neither an input nor a parameter"));
        assert!(linearize(&c.model, &["push.q".into()], &[], OperatingPoint::Start, &c.experiment()).unwrap_err().contains("did you mean"));
        assert!(linearize(&c.model, &[], &[], OperatingPoint::Steady, &c.experiment()).unwrap_err().contains("equilibrium"));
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
        let lin = linearize(&c.model, &["moment.tau".into()], &["revolute.phi".into()], OperatingPoint::Steady, &undriven).expect("linearizes");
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
        assert!((tower.omega_n - (k_tip / moving).sqrt()).abs() < 1e-9 * tower.omega_n, "{} against {}", tower.omega_n, (k_tip / moving).sqrt());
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
        let lin = linearize(&c.model, &["moment.tau".into()], &["revolute.phi".into()], OperatingPoint::Steady, &undriven).expect("linearizes");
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
            let simulated = (tail.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - tail.iter().cloned().fold(f64::INFINITY, f64::min)) / 2.0;
            let linear = drive * response.at(w).norm();
            assert!((simulated - linear).abs() < 0.01 * linear, "ω = {w}: simulated {simulated}, linear {linear}");
            if simulated > best.1 {
                best = (w, simulated);
            }
        }
        assert!((best.0 - linear_peak).abs() <= 0.05 + 1e-9, "simulated peak at {} rad/s, linear at {linear_peak}", best.0);
    }

    /// The seed's damping comparison: three independent oscillators with
    /// k = 16, m = 1 and ζ = 0.05, 1.5, 5. Each over-damped one is one mode
    /// (its two real eigenvalues paired by their common shape) with its ζ;
    /// all have ω_n = 4.
    #[test]
    fn overdamped_degrees_of_freedom_are_one_mode_each() {
        let c = Compiled::from_source("d.vib", include_str!("../../examples/damping_comparison.vib")).expect("compiles");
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
        let lin = linearize(&c.model, &["pull.f".into()], &["m[40].s".into()], OperatingPoint::Start, &c.experiment()).expect("linearizes");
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
}
