//! `reduce_model`: the structural pipeline from a flat model to the
//! reduced system.
//!
//! In: a balanced [`FlatModel`]. Out: a [`ReducedSystem`]. Pipeline:
//! alias elimination → Pantelides (with the `prefer` velocities of a model
//! with `reinit` as potential states, see `preferred_velocities`) →
//! dummy derivatives → matching and BLT
//! with tearing → the initialization system (`init.rs`) → explicit
//! elimination (`observed.rs`), and the initialization over the unknowns
//! that remain (`init::over_the_integration`) → the Jacobian's pattern and the output
//! map, and the discrete part (`discrete.rs`: the `when`-equations). A
//! model with an algorithm section that flattening could not lower (a
//! `while` whose condition varies at run time) is refused first, with
//! E0310: counted by the balance check, not simulated yet.
//! Must not:
//! evaluate the model numerically (state selection's start-value Jacobian
//! entries aside, in `dummy`).

use super::init::initialization;
use super::ir::{Output, ReducedBlock, ReducedEquation, ReducedSystem, Unknown};
use crate::diagnostic::Diagnostic;
use crate::diagnostic::Span;
use crate::flatten::flat::{FlatEquation, FlatModel, VarId, Variability};
use crate::graph::blt::{self, Block};
use crate::graph::matching::{maximum_matching, overdetermined, Incidence};
use crate::structure::dae::{Alias, Dae};
use crate::structure::dummy::{select_states, StateSelection};
use crate::structure::pantelides::{reduce_with_potential_states, IndexReduced};
use crate::symbolic::{ExprId, ExprPool, Sym};
use rustc_hash::FxHashMap as HashMap;

thread_local! {
    /// How many times this thread ran [`reduce_model`]: tests check that
    /// an analysis does not reduce a model it was given reduced.
    static REDUCTIONS: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

/// How many times this thread ran [`reduce_model`] (per thread, so that
/// tests running at once do not count each other's).
pub fn reductions_on_this_thread() -> usize {
    REDUCTIONS.with(|r| r.get())
}

/// Runs the structural pipeline. Warnings (added start values) are pushed
/// to `diags` too.
pub fn reduce_model(model: &FlatModel, diags: &mut Vec<Diagnostic>) -> Result<ReducedSystem, Diagnostic> {
    reduce(model, FlatEquations::Borrowed(&model.equations), diags)
}

/// [`reduce_model`] for a caller done with the flat equations once the
/// model is reduced (a simulation: the reduced system keeps each
/// equation's origin): they are taken out of `model` and dropped as soon
/// as the reduction has read them, before its memory peaks (the chain of
/// 10,000 masses: 140,000 equations, about 35 MB). `model` is left with
/// no equations, whatever the outcome.
pub fn reduce_model_dropping_equations(
    model: &mut FlatModel,
    diags: &mut Vec<Diagnostic>,
) -> Result<ReducedSystem, Diagnostic> {
    let equations = std::mem::take(&mut model.equations);
    reduce(model, FlatEquations::Owned(equations), diags)
}

/// The flat equations a reduction reads: the model's own, or taken out
/// of it to be dropped early ([`FlatEquations::release`]).
enum FlatEquations<'m> {
    Borrowed(&'m [FlatEquation]),
    Owned(Vec<FlatEquation>),
}

impl FlatEquations<'_> {
    fn get(&self) -> &[FlatEquation] {
        match self {
            FlatEquations::Borrowed(e) => e,
            FlatEquations::Owned(e) => e,
        }
    }

    /// Drops owned equations; borrowed ones stay with their model.
    fn release(&mut self) {
        if let FlatEquations::Owned(e) = self {
            *e = Vec::new();
        }
    }
}

fn reduce(
    model: &FlatModel,
    mut flat: FlatEquations<'_>,
    diags: &mut Vec<Diagnostic>,
) -> Result<ReducedSystem, Diagnostic> {
    REDUCTIONS.with(|r| r.set(r.get() + 1));
    if let Some((what, span)) = model.first_hybrid() {
        return Err(Diagnostic::error("E0310", format!("{what} not supported yet in simulation"))
            .at(span, "a hybrid construct")
            .note("`vibc check` counts it for the balance check, but nothing that needs the reduced system (run, linearize, modes, freqresp, sweep, export-fmu, sessions) can handle it")
            .hint("`when`-equations, `pre`, `edge`, `change` and `reinit` are simulated; algorithm sections and `sample` are coming: until then, only `vibc check` and `vibc flatten` accept this model"));
    }
    let dae = Dae::from_equations(model, flat.get());
    let eliminated = flat.get().len() - dae.equations.len();
    // Where to point if a function called at run time cannot be
    // differentiated (found now: the equations may be gone by then).
    let call_span = if dae.pool.sites.is_empty() { None } else { first_run_time_call(flat.get()) };
    let potential = preferred_velocities(model, &dae);
    if potential.is_empty() {
        flat.release();
    }
    let (ir, sel) = match reduce_and_select(model, dae, &potential) {
        Ok(done) => done,
        // Honouring the preference needs more differentiation than the
        // model allows: choose among the states it writes `der` of.
        Err(_) if !potential.is_empty() => reduce_and_select(model, Dae::from_equations(model, flat.get()), &[])?,
        Err(e) => return Err(e),
    };
    flat.release();

    // Unknowns: everything but the states; a state's derivative is its
    // own kind of unknown.
    let states: Vec<Sym> = sel.states.iter().map(|i| ir.vars[*i]).collect();
    let mut slot: Vec<Option<Unknown>> = vec![None; ir.vars.len()];
    let mut state_of: Vec<Option<usize>> = vec![None; ir.vars.len()];
    for (k, &i) in sel.states.iter().enumerate() {
        state_of[i] = Some(k);
        let d = ir.var_diff[i].expect("a state has a derivative");
        slot[d] = Some(Unknown::StateDerivative(k));
    }
    let mut algebraic = Vec::new();
    let mut dummy_derivatives = Vec::new();
    for i in 0..ir.vars.len() {
        if state_of[i].is_some() || slot[i].is_some() {
            continue;
        }
        slot[i] = Some(Unknown::Algebraic(algebraic.len()));
        algebraic.push(ir.vars[i]);
        if sel.dummy[i] {
            dummy_derivatives.push(ir.vars[i]);
        }
    }
    let n_unknowns = states.len() + algebraic.len();
    let col = |u: Unknown| match u {
        Unknown::StateDerivative(k) => k,
        Unknown::Algebraic(j) => states.len() + j,
    };
    let n_eq = ir.dae.equations.len();
    if n_eq != n_unknowns {
        return Err(Diagnostic::error(
            "E0405",
            format!("after index reduction there are {n_eq} equations for {n_unknowns} unknowns"),
        )
        .hint("this is a structural problem of the model; `vibc check` names the culprits"));
    }
    // Match equations to unknowns (states known) and sort.
    let eq_vars: Vec<Vec<u32>> = ir
        .incidence
        .iter()
        .map(|r| {
            let mut c: Vec<u32> =
                r.iter().filter(|v| state_of[**v].is_none()).map(|v| col(slot[*v].expect("slot")) as u32).collect();
            c.sort_unstable();
            c.dedup();
            c
        })
        .collect();
    let inc = Incidence { n_vars: n_unknowns, eq_vars };
    let m = maximum_matching(&inc);
    if m.size() < n_eq {
        let (eqs, _) = overdetermined(&inc, &m);
        let mut d = Diagnostic::error("E0405", "the index-reduced system is structurally singular");
        for e in eqs.iter().take(6) {
            d = d.also(ir.dae.equations[*e as usize].origin.span, "involved");
        }
        return Err(d.hint("check that no two components fix the same position"));
    }
    let eq_of: Vec<usize> = m.var_to_eq.iter().map(|e| e.expect("perfect matching") as usize).collect();
    let blocks = blt::sort(&inc.eq_vars, &eq_of);
    let unknown_of_col = |c: usize| {
        if c < states.len() {
            Unknown::StateDerivative(c)
        } else {
            Unknown::Algebraic(c - states.len())
        }
    };
    let mut equations = Vec::with_capacity(n_eq);
    let mut reduced_blocks = Vec::with_capacity(blocks.len());
    for Block { equations: beqs, unknowns, tearing, .. } in &blocks {
        let start = equations.len();
        for (k, &e) in beqs.iter().enumerate() {
            let eq = &ir.dae.equations[e];
            let solves =
                unknown_of_col(unknowns.get(k).copied().unwrap_or_else(|| m.eq_to_var[e].expect("matched") as usize));
            equations.push(ReducedEquation {
                residual: eq.residual,
                origin: eq.origin.clone(),
                differentiated: eq.differentiated,
                solves,
            });
        }
        reduced_blocks.push(ReducedBlock {
            equations: start..equations.len(),
            unknowns: unknowns.iter().map(|c| unknown_of_col(*c)).collect(),
            tearing: tearing.iter().map(|c| unknown_of_col(*c)).collect(),
        });
    }
    // The matching, the sort and index reduction's structures are done
    // with: from here on only the DAE is read. Dropped before the
    // initialization and the elimination add to the pool, they no longer
    // lift the reduction's peak above the front end's (the 2,000-mass
    // chain: 43.5 → 31.9 MB with the initialization taking the DAE's
    // equations, against the front end's 39.1; scaling_tests).
    drop((inc, m, blocks, slot, state_of, sel));
    let index = ir.index;
    let mut dae = ir.into_dae();
    // The initialization is decided on the whole system (balance,
    // redundant conditions, free states), then solved over the
    // integration's unknowns: the observed ones follow from them.
    let initialization = initialization(model, &mut dae, &states, &algebraic, diags)?;
    let eliminated_unknowns =
        super::observed::eliminate(model, &mut dae.pool, &mut equations, &mut reduced_blocks, &states, &mut algebraic);
    let initialization = super::init::over_the_integration(
        &mut dae.pool,
        initialization,
        &equations,
        &eliminated_unknowns,
        (&states, &algebraic),
    );
    let jacobian = jacobian_pattern(&dae.pool, &equations, &states, &algebraic);
    let cx = super::discrete::Context {
        model,
        aliases: &dae.aliases,
        varies: &dae.varies,
        states: &states,
        observed: &eliminated_unknowns.observed,
        derivatives: &eliminated_unknowns.derivatives,
    };
    let discrete = super::discrete::discrete(&cx, &mut dae.pool)?;

    functions_differentiable(call_span, &mut dae.pool)?;

    let names: Vec<String> = model.variables.iter().map(|v| v.name.clone()).collect();
    let outputs = outputs(model, &dae, &states, &algebraic, &eliminated_unknowns.observed);
    let mut sys = ReducedSystem {
        name: model.name.clone(),
        pool: std::mem::take(&mut dae.pool),
        names,
        states,
        algebraic,
        dummy_derivatives,
        equations,
        blocks: reduced_blocks,
        index,
        jacobian,
        outputs,
        initialization,
        eliminated_equations: eliminated,
        observed: eliminated_unknowns.observed,
        observed_origins: eliminated_unknowns.origins,
        discrete,
    };
    sys.compact_pool();
    Ok(sys)
}

/// Non-zeros of dF/dy + cj·dF/dy′, columns `[states…, algebraic…]`.
fn jacobian_pattern(
    pool: &ExprPool,
    equations: &[ReducedEquation],
    states: &[Sym],
    algebraic: &[Sym],
) -> Vec<(u32, u32)> {
    let mut column: HashMap<Sym, u32> = HashMap::default();
    for (k, s) in states.iter().enumerate() {
        column.insert(*s, k as u32);
        column.insert(s.der(), k as u32);
    }
    for (j, s) in algebraic.iter().enumerate() {
        column.insert(*s, (states.len() + j) as u32);
    }
    let mut jacobian = Vec::new();
    for (row, eq) in equations.iter().enumerate() {
        let mut cols: Vec<u32> = pool.symbols(eq.residual).iter().filter_map(|s| column.get(s).copied()).collect();
        cols.sort_unstable();
        cols.dedup();
        jacobian.extend(cols.into_iter().map(|c| (row as u32, c)));
    }
    jacobian
}

fn outputs(model: &FlatModel, dae: &Dae, states: &[Sym], algebraic: &[Sym], observed: &[(Sym, ExprId)]) -> Vec<Output> {
    let mut where_is: HashMap<VarId, Output> = HashMap::default();
    for (s, e) in observed {
        if s.order == 0 {
            where_is.insert(s.var, Output::Observed(*e));
        }
    }
    for (k, s) in states.iter().enumerate() {
        if s.order == 0 {
            where_is.insert(s.var, Output::State(k));
        }
    }
    for (k, s) in algebraic.iter().enumerate() {
        if s.order == 0 {
            where_is.entry(s.var).or_insert(Output::Algebraic(k));
        }
    }
    model
        .variables
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let id = VarId(i as u32);
            let out = if matches!(v.variability, Variability::Parameter | Variability::Constant) || !v.is_unknown() {
                Output::Parameter(v.value)
            } else if dae.held[i] {
                Output::Held
            } else {
                match &dae.aliases[i] {
                    Some(Alias::Var { sign, rep }) => Output::Alias { sign: *sign, of: *rep },
                    Some(Alias::Known(e)) => Output::Known(*e),
                    None => where_is.get(&id).cloned().unwrap_or(Output::Parameter(None)),
                }
            };
            out
        })
        .collect()
}

/// The derivative of every function called at run time, built now (the
/// runtime's Jacobian calls them; index reduction may have built some
/// already): a function that cannot be differentiated is an error here,
/// not a NaN in a Jacobian during the run.
fn functions_differentiable(call_span: Option<Span>, pool: &mut ExprPool) -> Result<(), Diagnostic> {
    let mut why = pool.underivable.first().cloned();
    let mut k = 0;
    while why.is_none() && k < pool.sites.len() {
        let func = pool.sites[k].func;
        if let Err(w) = crate::function::derivative::derivative(&mut pool.functions, func, false) {
            why = Some(w);
        }
        k += 1;
    }
    let Some(why) = why else { return Ok(()) };
    let mut d = Diagnostic::error("E0310", format!("differentiating a function called during the simulation: {why}"))
        .hint("give the function a derivative with `annotation(derivative = f_der)`, or write it with operators vibc can differentiate");
    if let Some(span) = call_span {
        d = d.at(span, "a call of a function that cannot be differentiated");
    }
    Err(d)
}

/// The first flat equation that calls a function at run time.
fn first_run_time_call(equations: &[FlatEquation]) -> Option<Span> {
    let calls = |eq: &FlatEquation| {
        let mut calls = false;
        for side in [&eq.lhs, &eq.rhs] {
            side.visit(&mut |e| calls |= matches!(e, crate::flatten::flat::FExpr::FnCall(_)));
        }
        calls
    };
    equations.iter().find(|eq| calls(eq)).map(|eq| eq.origin.span)
}

/// Index reduction, then state selection, with `potential` velocities
/// among the candidates (see [`preferred_velocities`]).
fn reduce_and_select(
    model: &FlatModel,
    dae: Dae,
    potential: &[VarId],
) -> Result<(IndexReduced, StateSelection), Diagnostic> {
    let mut ir = reduce_with_potential_states(dae, potential)?;
    let sel = select_states(model, &mut ir)?;
    // A state whose derivative is itself a state (x and der(x) both kept)
    // would need an extra identity equation; the selection rules avoid it
    // when the model has a velocity variable, so report the rest plainly
    // (with potential velocities, the caller tries again without them).
    let mut is_state = vec![false; ir.vars.len()];
    sel.states.iter().for_each(|i| is_state[*i] = true);
    if let Some(&i) = sel.states.iter().find(|i| ir.var_diff[**i].is_some_and(|d| is_state[d])) {
        let name = &model.var(ir.vars[i].var).name;
        return Err(Diagnostic::error(
            "E0405",
            format!("state selection kept both `{name}` and its derivative as states, which is not supported yet"),
        )
        .hint(format!("introduce a velocity variable `v = der({name})` with `stateSelect = StateSelect.prefer`")));
    }
    Ok((ir, sel))
}

/// Velocities the model asks to keep as states that, as written, can
/// never be one: a variable `v` with `stateSelect = prefer` or `always`,
/// defined by an equation in `v` and `der(x)` alone (`v = der(x)`), whose
/// own derivative the model never writes (MSL's relative velocities
/// `v_rel = der(s_rel)` of its springs and dampers). Index reduction
/// treats them as differentiated, so that `v` competes with the other
/// velocities of its mechanism, and a `prefer` beats a `default`.
///
/// Only for models with `reinit`: the choice of states changes nothing
/// else in the solution, but what a `reinit` of one state leaves unchanged
/// is the other states — a stop that zeroes a mass's speed keeps the
/// spring's relative velocity across it, not its neighbour's speed, when
/// the spring's is the preferred state (as Dymola and OpenModelica
/// choose, and MSL's reference results show). Elsewhere the extra
/// differentiations would only cost compile time.
fn preferred_velocities(model: &FlatModel, dae: &Dae) -> Vec<VarId> {
    use crate::flatten::flat::{FlatStatementKind, StateSelect};
    let reinit = model
        .whens
        .iter()
        .flat_map(|w| &w.branches)
        .flat_map(|b| &b.actions)
        .any(|a| matches!(a.kind, FlatStatementKind::Reinit { .. }));
    if !reinit {
        return Vec::new();
    }
    let unknown = |s: &Sym| dae.unknown[s.var.0 as usize] && dae.aliases[s.var.0 as usize].is_none();
    let per_equation: Vec<Vec<Sym>> =
        dae.equations.iter().map(|e| dae.pool.symbols(e.residual).into_iter().filter(unknown).collect()).collect();
    let mut differentiated = vec![false; model.variables.len()];
    for s in per_equation.iter().flatten().filter(|s| s.order > 0) {
        differentiated[s.var.0 as usize] = true;
    }
    let mut out: Vec<VarId> = Vec::new();
    for syms in &per_equation {
        let [a, b] = syms[..] else { continue };
        let (v, x) = if a.order == 0 { (a, b) } else { (b, a) };
        let preferred = model.var(v.var).state_select >= StateSelect::Prefer;
        let candidate = v.order == 0 && x.order == 1 && v.var != x.var && preferred;
        if candidate && !differentiated[v.var.0 as usize] && !out.contains(&v.var) {
            out.push(v.var);
        }
    }
    out
}
