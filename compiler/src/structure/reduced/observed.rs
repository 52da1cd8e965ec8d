//! Explicit elimination: algebraic unknowns that a scalar BLT block gives
//! explicitly become *observed* variables, computed from the remaining
//! unknowns instead of being solved for by the integrator.
//!
//! In: the sorted equations and blocks of the reduced system. Out: the same
//! system without those equations and unknowns (the rest with the
//! eliminated ones substituted), and the expression of each eliminated
//! unknown. This is what ModelingToolkit's `structural_simplify` leaves as
//! "observed" equations and what OpenModelica's causalization does for
//! ODE-like models: a chain of N masses keeps its 2N states as the
//! integrator's unknowns instead of 11N, and the Jacobian it factorizes is
//! the mechanical one, not a long triangular chain of definitions.
//!
//! An unknown is eliminated only when its equation is linear in it with a
//! coefficient that cannot vanish during a run: a non-zero number, or a
//! non-zero expression of parameters. Anything else (nonlinear equations,
//! coefficients that depend on unknowns or time) stays implicit, where
//! IDA's Newton iteration solves it.
//!
//! A state derivative that its equation gives in states alone
//! (`der(s) = v`, no condition in it) is not eliminated — it is IDA's
//! unknown — but every later equation and definition reads the expression
//! instead (`Eliminated::derivatives`, which the discrete part reads too).
//!
//! Inside a torn algebraic loop the same holds for the equations the
//! tearing solved one unknown at a time (in the block's causal order, from
//! the tearing variables): those unknowns are eliminated too, and the
//! loop's residual equations, with them substituted, remain in the tearing
//! variables alone. A planar pendulum's loop of 22 unknowns becomes one
//! equation in one unknown, as one would write it by hand.

use super::ir::{ReducedBlock, ReducedEquation, Unknown};
use crate::flatten::flat::{FlatModel, Origin, Variability};
use crate::symbolic::{ExprId, ExprPool, Sym};
use rustc_hash::FxHashMap as HashMap;

/// Eliminated definitions nest at most this deep: a long chain of
/// definitions (a thousand gains in series) keeps every 32nd as an
/// unknown, so that expressions stay shallow for the recursive symbolic
/// algorithms and the Jacobian stays cheap to differentiate.
const MAX_NESTING: usize = 32;

/// The outcome: the unknowns given explicitly, in BLT order, each with its
/// expression in terms of the remaining unknowns, states and derivatives.
pub struct Eliminated {
    pub observed: Vec<(Sym, ExprId)>,
    /// State derivatives that an equation gives in states alone
    /// (`der(s) = v`), each with that expression: the other equations and
    /// the definitions read it instead of the derivative (see
    /// `explicit_derivative`).
    pub derivatives: Vec<(Sym, ExprId)>,
    /// The origin of each observed definition: the equation it was solved
    /// from (run-time errors about the variable point there).
    pub origins: Vec<Origin>,
    /// The observed unknowns solved with a coefficient that is an
    /// expression of parameters (`q*k = s`), each with its equation as
    /// written (the observed unknowns before it substituted): the
    /// initialization keeps them as unknowns, so that a coefficient that
    /// is zero at run time makes a singular equation, named (E0502), not
    /// a value that is not finite.
    pub parametric: Vec<(Sym, ExprId)>,
}

/// Eliminates what can be eliminated from `equations` / `blocks` (BLT
/// order, block ranges into `equations`) and `algebraic`, renumbering the
/// algebraic unknowns that remain.
pub fn eliminate(
    model: &FlatModel,
    pool: &mut ExprPool,
    equations: &mut Vec<ReducedEquation>,
    blocks: &mut Vec<ReducedBlock>,
    states: &[Sym],
    algebraic: &mut Vec<Sym>,
) -> Eliminated {
    let is_state: rustc_hash::FxHashSet<Sym> = states.iter().copied().collect();
    let mut derivatives = Vec::new();
    let mut by: HashMap<Sym, ExprId> = HashMap::default();
    // How many eliminated definitions are nested in each one.
    let mut depth: HashMap<Sym, usize> = HashMap::default();
    let mut observed = Vec::new();
    let mut origins = Vec::new();
    let mut parametric = Vec::new();
    let mut removed_eq = vec![false; equations.len()];
    for b in blocks.iter() {
        let scalar = b.unknowns.len() == 1 && b.tearing.is_empty();
        // A torn loop's unknowns that later equations of it solve: what an
        // eliminated definition must not refer to (the causal order of the
        // tearing guarantees it; this keeps any other order safe).
        let mut later: rustc_hash::FxHashSet<Sym> = if b.tearing.is_empty() {
            Default::default()
        } else {
            b.unknowns
                .iter()
                .filter(|u| !b.tearing.contains(u))
                .filter_map(|u| if let Unknown::Algebraic(j) = u { Some(algebraic[*j]) } else { None })
                .collect()
        };
        for e in b.equations.clone() {
            let original = equations[e].residual;
            let solves = equations[e].solves;
            let target = match solves {
                Unknown::Algebraic(j) if scalar || (!b.tearing.is_empty() && !b.tearing.contains(&solves)) => Some(j),
                _ => None,
            };
            if let Some(j) = target {
                let x = algebraic[j];
                later.remove(&x);
                // Solve the equation as written (small), then substitute:
                // the eliminated unknowns it mentions come from earlier
                // blocks and cannot contain `x`.
                let level = 1 + pool.symbols(original).iter().filter_map(|s| depth.get(s)).max().copied().unwrap_or(0);
                if let (true, Some((solution, coefficient))) = (level <= MAX_NESTING, pool.solve_linear(original, x)) {
                    let value = substitute(pool, solution, &by);
                    let causal = later.is_empty() || !pool.symbols(value).iter().any(|s| later.contains(s));
                    if causal && coefficient_is_safe(model, pool, coefficient) {
                        if pool.as_const(coefficient).is_none() {
                            parametric.push((x, substitute(pool, original, &by)));
                        }
                        by.insert(x, value);
                        depth.insert(x, level);
                        observed.push((x, value));
                        origins.push(equations[e].origin.clone());
                        removed_eq[e] = true;
                        continue;
                    }
                }
            }
            equations[e].residual = substitute(pool, original, &by);
            if let (true, Unknown::StateDerivative(k)) = (scalar, solves) {
                let dx = states[k].der();
                if let Some(value) = explicit_derivative(model, pool, equations[e].residual, dx, &is_state) {
                    by.insert(dx, value);
                    depth.insert(dx, 1);
                    derivatives.push((dx, value));
                }
            }
        }
    }
    if observed.is_empty() {
        return Eliminated { observed, origins, derivatives, parametric };
    }
    // Renumber what remains.
    let mut new_index = vec![None; algebraic.len()];
    let mut kept = Vec::new();
    for (j, s) in algebraic.iter().enumerate() {
        if !by.contains_key(s) {
            new_index[j] = Some(kept.len());
            kept.push(*s);
        }
    }
    let renumber = |u: Unknown| match u {
        Unknown::Algebraic(j) => new_index[j].map(Unknown::Algebraic),
        d => Some(d),
    };
    let mut new_equations = Vec::with_capacity(equations.len() - observed.len());
    let mut new_blocks = Vec::with_capacity(blocks.len());
    for b in blocks.iter() {
        let start = new_equations.len();
        for e in b.equations.clone() {
            if !removed_eq[e] {
                let mut eq = equations[e].clone();
                eq.solves = renumber(eq.solves).expect("a kept equation solves a kept unknown");
                new_equations.push(eq);
            }
        }
        if new_equations.len() > start {
            let unknowns: Vec<Unknown> = b.unknowns.iter().filter_map(|u| renumber(*u)).collect();
            let mut tearing: Vec<Unknown> = b.tearing.iter().filter_map(|u| renumber(*u)).collect();
            // Only the tearing variables left: a plain block in them.
            if tearing.len() == unknowns.len() {
                tearing.clear();
            }
            new_blocks.push(ReducedBlock { equations: start..new_equations.len(), unknowns, tearing });
        }
    }
    *equations = new_equations;
    *blocks = new_blocks;
    *algebraic = kept;
    Eliminated { observed, origins, derivatives, parametric }
}

/// The value of a state derivative `dx` from its equation, when the
/// equation gives it in states, parameters and time alone — `der(s) = v`
/// with `v` a state. The equation itself stays (it is the integrator's
/// equation for `der(s)`), but everything else reads `v`: the two are
/// equal on the solution, and not during the integrator's Newton
/// iteration, where `der(s)` is the predictor's derivative of the
/// position history. A friction table evaluated at that derivative is
/// evaluated in another segment than the velocity's (MSL's
/// Translational.Friction: its Jacobian's slope is the neighbour
/// segment's, and the corrector stalls at every step size), and every
/// equation that reads a velocity would otherwise couple to `der(s)`.
fn explicit_derivative(
    model: &FlatModel,
    pool: &mut ExprPool,
    residual: ExprId,
    dx: Sym,
    is_state: &rustc_hash::FxHashSet<Sym>,
) -> Option<ExprId> {
    let (solution, coefficient) = pool.solve_linear(residual, dx)?;
    // A switching definition (`der(x) = if x > 0.5 then -1 else 1`) stays
    // where it is: read elsewhere, its relations would be copied into
    // other relations, and the event iteration would see them switch
    // together rather than in their order.
    if !coefficient_is_safe(model, pool, coefficient) || pool.contains_condition(solution) {
        return None;
    }
    let in_states = pool.symbols(solution).iter().all(|s| {
        let v = model.var(s.var);
        is_state.contains(s)
            || (s.order == 0 && matches!(v.variability, Variability::Parameter | Variability::Constant))
    });
    in_states.then_some(solution)
}

/// `e` with every eliminated unknown replaced by its expression.
pub(super) fn substitute(pool: &mut ExprPool, e: ExprId, by: &HashMap<Sym, ExprId>) -> ExprId {
    if by.is_empty() || !pool.symbols(e).iter().any(|s| by.contains_key(s)) {
        return e;
    }
    pool.substitute_map(e, by)
}

/// A coefficient that cannot become zero during a run: a non-zero number,
/// or an expression of parameters and constants that is non-zero at their
/// compile-time values (a parameter set to zero at run time makes the
/// residual non-finite, which the runtime reports).
fn coefficient_is_safe(model: &FlatModel, pool: &ExprPool, a: ExprId) -> bool {
    if let Some(c) = pool.as_const(a) {
        return c != 0.0 && c.is_finite();
    }
    if pool.contains_time(a) || pool.contains_initial(a) {
        return false;
    }
    let symbols = pool.symbols(a);
    let parametric = symbols.iter().all(|s| {
        let v = model.var(s.var);
        s.order == 0 && matches!(v.variability, Variability::Parameter | Variability::Constant) && v.value.is_some()
    });
    if !parametric {
        return false;
    }
    let value = pool.eval(a, &|s| model.var(s.var).value.unwrap_or(f64::NAN), 0.0);
    value.is_finite() && value != 0.0
}
