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
//! algebraic loops, coefficients that depend on unknowns or time) stays
//! implicit, where IDA's Newton iteration solves it.

use super::reduced::{ReducedBlock, ReducedEquation, Unknown};
use crate::flatten::flat::{FlatModel, Variability};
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
}

/// Eliminates what can be eliminated from `equations` / `blocks` (BLT
/// order, block ranges into `equations`) and `algebraic`, renumbering the
/// algebraic unknowns that remain.
pub fn eliminate(
    model: &FlatModel,
    pool: &mut ExprPool,
    equations: &mut Vec<ReducedEquation>,
    blocks: &mut Vec<ReducedBlock>,
    algebraic: &mut Vec<Sym>,
) -> Eliminated {
    let mut by: HashMap<Sym, ExprId> = HashMap::default();
    // How many eliminated definitions are nested in each one.
    let mut depth: HashMap<Sym, usize> = HashMap::default();
    let mut observed = Vec::new();
    let mut removed_eq = vec![false; equations.len()];
    for b in blocks.iter() {
        let scalar = b.unknowns.len() == 1 && b.tearing.is_empty();
        for e in b.equations.clone() {
            let original = equations[e].residual;
            if let (true, Unknown::Algebraic(j)) = (scalar, b.unknowns[0]) {
                let x = algebraic[j];
                // Solve the equation as written (small), then substitute:
                // the eliminated unknowns it mentions come from earlier
                // blocks and cannot contain `x`.
                let level = 1 + pool.symbols(original).iter().filter_map(|s| depth.get(s)).max().copied().unwrap_or(0);
                if let (true, Some((solution, coefficient))) = (level <= MAX_NESTING, pool.solve_linear(original, x)) {
                    if coefficient_is_safe(model, pool, coefficient) {
                        let value = substitute(pool, solution, &by);
                        by.insert(x, value);
                        depth.insert(x, level);
                        observed.push((x, value));
                        removed_eq[e] = true;
                        continue;
                    }
                }
            }
            equations[e].residual = substitute(pool, original, &by);
        }
    }
    if observed.is_empty() {
        return Eliminated { observed };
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
            new_blocks.push(ReducedBlock {
                equations: start..new_equations.len(),
                unknowns: b.unknowns.iter().filter_map(|u| renumber(*u)).collect(),
                tearing: b.tearing.iter().filter_map(|u| renumber(*u)).collect(),
            });
        }
    }
    *equations = new_equations;
    *blocks = new_blocks;
    *algebraic = kept;
    Eliminated { observed }
}

/// `e` with every eliminated unknown replaced by its expression.
fn substitute(pool: &mut ExprPool, e: ExprId, by: &HashMap<Sym, ExprId>) -> ExprId {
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
    if pool.contains_time(a) {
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
