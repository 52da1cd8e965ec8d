//! Consistent initialization: the compiler's initialization system (the
//! DAE's equations, `fixed = true` start values, initial equations, and the
//! start values it added for free states) solved for every unknown at the
//! start time — states, their derivatives and the algebraic unknowns.
//!
//! The system is matched and sorted into blocks (the compiler's BLT), and
//! each block is solved in turn by Newton's method with the analytic
//! Jacobian and step halving, from the start values as guesses. Blocks keep
//! it cheap on large models, where nearly every block is one equation.

use crate::report::{self, RunError};
use crate::solve::lists::Lists;
use crate::solve::tape::{Source, Tape};
use vib_compiler::fmt::fmt_num;
use vib_compiler::graph::blt;
use vib_compiler::graph::matching::{maximum_matching, Incidence};
use vib_compiler::{ExprId, FlatModel, ReducedSystem, Sym, Variability};

/// The model a run initializes: the flat model (names, variabilities), its
/// reduced system (the initialization's equations) and the value a tape
/// loads for every flat variable (a parameter's value, else its start
/// value).
#[derive(Clone, Copy)]
pub struct RunModel<'a> {
    pub model: &'a FlatModel,
    pub sys: &'a ReducedSystem,
    pub values: &'a [f64],
}

/// The initialization system prepared once per compiled model: its
/// unknowns, residuals and Jacobian entries, the BLT blocks, and a tape
/// template with one program per block (a block's Newton iteration
/// evaluates only its own residuals and derivatives: linear in the model's
/// size overall, where evaluating everything per block would be quadratic).
pub struct InitPlan {
    /// The initialization's own unknown vector `u`: every symbol it solves
    /// for (the integration's unknowns and the states' derivatives; the
    /// compiler substituted the observed variables, which the outputs
    /// compute from these).
    cols: Vec<Sym>,
    /// Where each of them lives in IDA's vectors, if it does.
    to_ida: Vec<Source>,
    residuals: Vec<u32>,
    /// Per equation: (column, register of ∂residual/∂u[column]).
    jac: Lists<(u32, u32)>,
    /// Per BLT block, in solving order: its equations, and its unknowns
    /// (columns of `u`).
    block_equations: Lists<u32>,
    block_unknowns: Lists<u32>,
    template: Tape,
    /// A structural problem found while preparing (reported by `solve`).
    problem: Option<String>,
}

impl InitPlan {
    /// Prepares the initialization of `sys`; `source` says where IDA keeps
    /// each symbol (and `Source::Var` for values given per run).
    pub fn new(sys: &mut ReducedSystem, source: &dyn Fn(Sym) -> Source) -> InitPlan {
        let cols: Vec<Sym> = sys.initialization.unknowns.clone();
        let col_of: rustc_hash::FxHashMap<Sym, usize> = cols.iter().enumerate().map(|(i, s)| (*s, i)).collect();
        let init_source = |s: Sym| match col_of.get(&s) {
            Some(&i) => Source::Y(i),
            None => source(s),
        };
        let residuals: Vec<ExprId> = sys.initialization.equations.iter().map(|(e, _)| *e).collect();
        // Each structure is dropped as soon as the next is made from it: on
        // a large model this plan is where the lowering's memory peaks.
        let mut rows: Vec<Vec<u32>> = Vec::with_capacity(residuals.len());
        let mut jac: Lists<(u32, ExprId)> = Lists::default();
        let mut entries = Vec::new();
        let mut wrt = Vec::new();
        for &r in &residuals {
            let mut row = Vec::new();
            wrt.clear();
            for s in sys.pool.symbols(r) {
                if let Some(&c) = col_of.get(&s) {
                    row.push(c as u32);
                    wrt.push(s);
                }
            }
            for (d, &c) in sys.pool.partials(r, &wrt).into_iter().zip(&row) {
                if sys.pool.as_const(d) != Some(0.0) {
                    entries.push((c, d));
                }
            }
            row.sort_unstable();
            row.dedup();
            rows.push(row);
            jac.push(entries.drain(..));
        }
        let to_ida = cols.iter().map(|s| source(*s)).collect();
        let empty = |problem: String| InitPlan {
            cols: cols.clone(),
            to_ida: Vec::new(),
            residuals: Vec::new(),
            jac: Lists::default(),
            block_equations: Lists::default(),
            block_unknowns: Lists::default(),
            template: Tape::template(&sys.pool, &[], &init_source),
            problem: Some(problem),
        };
        if rows.len() != cols.len() {
            return empty(format!("{} initial conditions for {} unknowns", rows.len(), cols.len()));
        }
        let n_rows = rows.len();
        let inc = Incidence { n_vars: cols.len(), eq_vars: rows };
        let m = maximum_matching(&inc);
        if m.size() < n_rows {
            return empty("the initialization system is structurally singular".into());
        }
        let eq_of: Vec<usize> = m.var_to_eq.iter().map(|e| e.expect("perfect") as usize).collect();
        drop(m);
        let blocks = blt::sort(&inc.eq_vars, &eq_of);
        drop(inc);
        let block_equations: Lists<u32> = blocks.iter().map(|b| b.equations.iter().map(|e| *e as u32)).collect();
        let block_unknowns = blocks.iter().map(|b| b.unknowns.iter().map(|u| *u as u32)).collect();
        drop(blocks);
        // Each block's roots (its residuals and their derivatives), one
        // array for all.
        let mut roots: Lists<ExprId> = Lists::default();
        for eqs in block_equations.iter() {
            roots.push(eqs.iter().flat_map(|e| {
                std::iter::once(residuals[*e as usize]).chain(jac.get(*e as usize).iter().map(|(_, d)| *d))
            }));
        }
        let template = Tape::template(&sys.pool, &roots.iter().collect::<Vec<_>>(), &init_source);
        drop(roots);
        let residuals = residuals.iter().map(|e| template.slot(*e)).collect();
        let jac = jac.iter().map(|es| es.iter().map(|(c, d)| (*c, template.slot(*d)))).collect();
        InitPlan { cols, to_ida, residuals, jac, block_equations, block_unknowns, template, problem: None }
    }

    /// Solves the initialization at time `t` with the run's values
    /// (parameters, start values) and start values as first guesses; on
    /// success `y`, `yp` are consistent.
    /// A block that cannot be solved is error E0502, naming its equations
    /// (the first as the label) and the parameters in them.
    pub fn solve(
        &self,
        run: RunModel<'_>,
        start: &[f64],
        t: f64,
        y: &mut [f64],
        yp: &mut [f64],
    ) -> Result<(), RunError> {
        self.fails_to_start(t)?;
        // Relations are evaluated, not held, during initialization.
        let tape = self.template.specialize(run.values, f64::NEG_INFINITY, None);
        self.solve_on(tape, run, start, t, (y, yp))
    }

    /// [`InitPlan::solve`] for a plan used once: its tape template is made
    /// runnable in place instead of copied (on a large model the template
    /// and its copy, with the lowered model, were the run's memory peak).
    pub fn solve_once(
        mut self,
        run: RunModel<'_>,
        start: &[f64],
        t: f64,
        y: &mut [f64],
        yp: &mut [f64],
    ) -> Result<(), RunError> {
        self.fails_to_start(t)?;
        let empty = Tape::template(&vib_compiler::ExprPool::new(), &[], &|s: Sym| Source::Var(s.var));
        let tape = std::mem::replace(&mut self.template, empty).into_specialized(run.values, f64::NEG_INFINITY);
        self.solve_on(tape, run, start, t, (y, yp))
    }

    /// The structural problem found while preparing, as the error of any
    /// attempt to solve.
    fn fails_to_start(&self, t: f64) -> Result<(), RunError> {
        match &self.problem {
            Some(p) => Err(RunError::new(report::SINGULAR_START, t, format!("the initialization failed: {p}"))),
            None => Ok(()),
        }
    }

    /// Solves the blocks in order on `tape`, the plan's template made
    /// runnable with the run's values.
    fn solve_on(
        &self,
        mut tape: Tape,
        run: RunModel<'_>,
        start: &[f64],
        t: f64,
        (y, yp): (&mut [f64], &mut [f64]),
    ) -> Result<(), RunError> {
        let RunModel { sys, .. } = run;
        let (cols, residuals, jac) = (&self.cols, &self.residuals, &self.jac);
        tape.set_initial(true);
        let mut u: Vec<f64> = cols.iter().map(|s| if s.order == 0 { start[s.var.0 as usize] } else { 0.0 }).collect();
        let none: Vec<f64> = Vec::new();
        for (program, (eqs, unknowns)) in self.block_equations.iter().zip(self.block_unknowns.iter()).enumerate() {
            let k = eqs.len();
            let residual_norm = |tape: &mut Tape, u: &[f64]| -> f64 {
                tape.run_program(program, t, u, &none);
                eqs.iter().map(|e| tape.reg(residuals[*e as usize]).abs()).fold(0.0, f64::max)
            };
            let mut current = residual_norm(&mut tape, &u);
            let mut singular = false;
            for _ in 0..60 {
                if current <= 1e-11 {
                    break;
                }
                let mut jm = nalgebra::DMatrix::<f64>::zeros(k, k);
                for (a, e) in eqs.iter().enumerate() {
                    for (c, d) in jac.get(*e as usize) {
                        if let Some(bpos) = unknowns.iter().position(|u| u == c) {
                            jm[(a, bpos)] += tape.reg(*d);
                        }
                    }
                }
                let rhs = nalgebra::DVector::from_iterator(k, eqs.iter().map(|e| -tape.reg(residuals[*e as usize])));
                let lu_step = jm.clone().lu().solve(&rhs).filter(|s| s.iter().all(|x| x.is_finite()));
                // Singular: stuck friction elements sharing one load have
                // a consistent system with many solutions; the step of
                // least norm finds one (the residual test below says
                // whether it did).
                singular |= lu_step.is_none();
                let Some(step) = lu_step.or_else(|| min_norm_step(jm, &rhs)) else {
                    break;
                };
                let mut scale = 1.0;
                loop {
                    for (bpos, c) in unknowns.iter().enumerate() {
                        u[*c as usize] += scale * step[bpos];
                    }
                    let next = residual_norm(&mut tape, &u);
                    if next.is_finite() && (next < current || scale < 1e-4) {
                        current = next;
                        break;
                    }
                    for (bpos, c) in unknowns.iter().enumerate() {
                        u[*c as usize] -= scale * step[bpos];
                    }
                    // Restore the tape's values at the accepted point.
                    residual_norm(&mut tape, &u);
                    scale *= 0.5;
                }
            }
            if !current.is_finite() || current > 1e-8 {
                let names: Vec<String> = unknowns.iter().map(|c| sys.sym_name(cols[*c as usize])).collect();
                // A singular block that no least-norm step could solve:
                // named as singular, the cause to look for.
                let why = if !current.is_finite() {
                    "are not finite at the start values".to_string()
                } else if singular {
                    "are singular: they do not determine these unknowns".to_string()
                } else {
                    format!("did not converge (residual {current:e})")
                };
                return Err(block_failure(run, eqs, &names, &why, t));
            }
        }
        // Hand IDA its part.
        for (to, value) in self.to_ida.iter().zip(&u) {
            match to {
                Source::Y(i) => y[*i] = *value,
                Source::Yp(i) => yp[*i] = *value,
                Source::Value(_) | Source::Var(_) => {}
            }
        }
        Ok(())
    }
}

/// The minimum-norm solution of a singular Newton system (see
/// [`crate::solve::min_norm`]).
fn min_norm_step(jm: nalgebra::DMatrix<f64>, rhs: &nalgebra::DVector<f64>) -> Option<nalgebra::DVector<f64>> {
    let f = crate::solve::min_norm::MinNorm::new(jm)?;
    let mut x = vec![0.0; rhs.len()];
    f.solve(rhs.as_slice(), &mut x).then(|| nalgebra::DVector::from_vec(x))
}

/// E0502 for a block of the initialization that cannot be solved: its
/// equations (the first as the label), the unknowns, and the parameters in
/// the equations with their values — those that are zero first, since a
/// parameter that is zero at run time (a mass `m = 0`, a divisor) is the
/// usual cause.
fn block_failure(run: RunModel<'_>, eqs: &[u32], names: &[String], why: &str, t: f64) -> RunError {
    let RunModel { model, sys, values } = run;
    let mut parameters: Vec<(String, f64)> = Vec::new();
    for &e in eqs {
        let Some((residual, _)) = sys.initialization.equations.get(e as usize) else { continue };
        for s in sys.pool.symbols(*residual) {
            let v = model.var(s.var);
            if s.order == 0
                && matches!(v.variability, Variability::Parameter)
                && !parameters.iter().any(|(n, _)| n == &v.name)
            {
                parameters.push((v.name.clone(), values.get(s.var.0 as usize).copied().unwrap_or(f64::NAN)));
            }
        }
    }
    parameters.sort_by_key(|(_, x)| *x != 0.0);
    let list = |ps: &[(String, f64)]| {
        ps.iter().map(|(n, x)| format!("`{n}` = {}", fmt_num(*x))).collect::<Vec<_>>().join(", ")
    };
    let mut err = RunError::new(
        report::SINGULAR_START,
        t,
        format!("the initialization failed: the equations for {} {why}", report::name_list(names, 4)),
    );
    if let Some((_, origin)) = eqs.first().and_then(|e| sys.initialization.equations.get(*e as usize)) {
        let what = match &origin.kind {
            vib_compiler::OriginKind::Equation { component, .. } if !component.is_empty() => {
                format!("this equation (in `{component}`)")
            }
            _ => "this equation".to_string(),
        };
        err = err.at(Some(origin.span), what);
    }
    if eqs.len() > 1 {
        err = err.note(format!("{} equations are solved together here", eqs.len()));
    }
    if !parameters.is_empty() {
        err = err.note(format!("the parameters in them: {}", list(&parameters[..parameters.len().min(6)])));
    }
    if parameters.iter().any(|(_, x)| *x == 0.0) {
        err = err.hint("a parameter that is zero here makes the equations singular (a mass or inertia of 0, a division by 0): give it another value");
    }
    err
}
