//! State selection by the dummy-derivative method (Mattsson & Söderlind,
//! 1993), static: the choice is made once, at the start values.
//!
//! In: an [`IndexReduced`] system. Out: [`StateSelection`] — which
//! derivative symbols are *dummy* (become algebraic unknowns) and hence
//! which symbols are the states.
//!
//! The equations differentiated by Pantelides form chains `e, e', e'', …`.
//! Level `i` holds the chain members `i - 1` steps below each chain's top.
//! At every level, as many derivatives as the level has equations are made
//! dummy, such that the level's Jacobian with respect to them is
//! structurally regular, and the dummies of level `i + 1` are the
//! antiderivatives of dummies of level `i` (the method's consistency rule).
//!
//! The levels are decided from the bottom (the least differentiated
//! equations) up: the derivative of a dummy is a dummy at the level above,
//! and the remaining choices at a level are made in this order:
//! 1. `stateSelect`: `never` first, then `avoid`, `default`, `prefer`;
//!    `always` is never made dummy unless nothing else fits;
//! 2. higher derivatives first: the derivatives that index reduction
//!    introduced become dummies, so the states are the model's own
//!    variables (`w` rather than `der(phi)` when `w = der(phi)`); then a
//!    velocity that only index reduction made a potential state
//!    (`v = der(s)` without `der(v)`, see
//!    `reduced::reduce::preferred_velocities`): it wins over a lower
//!    `stateSelect` only, and a tie keeps the variables the model
//!    differentiates itself;
//! 3. variables without `fixed = true` first, so that the states are
//!    the variables whose start the model fixes;
//! 4. the largest |∂e/∂v| at the start values first (the candidate the
//!    equations determine best becomes dummy, so the states left are the
//!    well-conditioned coordinates where the model starts — for a
//!    Cartesian pendulum released at 37° from the bottom that keeps `x`
//!    and its velocity, regular over the whole swing);
//! 5. declaration order.
//!
//! The derivative of a dummy stays paired with the derivative of its
//! equation (it is locked there while the rest of the level is matched).
//!
//! Dynamic state selection (switching states during a run) is not done.

use super::pantelides::IndexReduced;
use crate::diagnostic::Diagnostic;
use crate::flatten::flat::{FlatModel, StateSelect};
use crate::symbolic::Sym;

/// The order in which candidates become dummies: smaller first.
type DummyRank = (StateSelect, std::cmp::Reverse<u8>, bool, bool, std::cmp::Reverse<u64>, u32);

pub struct StateSelection {
    /// For each symbol of the index-reduced system: is it a dummy
    /// derivative (an algebraic unknown from now on)?
    pub dummy: Vec<bool>,
    /// The states: symbols whose derivative is a true (non-dummy)
    /// derivative, in declaration order.
    pub states: Vec<usize>,
}

/// Chooses the dummy derivatives and the states.
pub fn select_states(model: &FlatModel, r: &mut IndexReduced) -> Result<StateSelection, Diagnostic> {
    let n_eq = r.dae.equations.len();
    let mut parent = vec![None; n_eq];
    for (e, d) in r.eq_diff.iter().enumerate() {
        if let Some(d) = d {
            parent[*d] = Some(e);
        }
    }
    // Level 1: the top equations that are derivatives; level i + 1: their
    // parents that are derivatives themselves.
    let mut levels: Vec<Vec<usize>> = Vec::new();
    let mut current: Vec<usize> =
        (0..n_eq).filter(|e| r.eq_diff[*e].is_none() && r.dae.equations[*e].differentiated > 0).collect();
    while !current.is_empty() {
        let next: Vec<usize> =
            current.iter().filter_map(|e| parent[*e]).filter(|p| r.dae.equations[*p].differentiated > 0).collect();
        levels.push(current);
        current = next;
    }
    let mut antider = vec![None; r.vars.len()];
    for (i, d) in r.var_diff.iter().enumerate() {
        if let Some(d) = d {
            antider[*d] = Some(i);
        }
    }
    // Candidates at level i: the (i-1)-th antiderivatives of the highest
    // derivatives, if they are still derivatives (order ≥ 1).
    let mut candidates: Vec<Vec<usize>> = Vec::with_capacity(levels.len());
    let mut cand: Vec<usize> = (0..r.vars.len()).filter(|i| r.var_diff[*i].is_none() && r.vars[*i].order > 0).collect();
    for _ in 0..levels.len() {
        candidates.push(cand.clone());
        cand = cand.iter().filter_map(|v| antider[*v]).filter(|v| r.vars[*v].order > 0).collect();
    }

    let mut dummy = vec![false; r.vars.len()];
    // Chosen at the level below: (dummy symbol, its equation there).
    let mut below: Vec<(usize, usize)> = Vec::new();
    for lvl in (0..levels.len()).rev() {
        let eqs = &levels[lvl];
        let mut pos_of_eq: rustc_hash::FxHashMap<usize, usize> = rustc_hash::FxHashMap::default();
        for (k, e) in eqs.iter().enumerate() {
            pos_of_eq.insert(*e, k);
        }
        let is_cand: rustc_hash::FxHashSet<usize> = candidates[lvl].iter().copied().collect();
        // Candidate → positions of the level's equations containing it.
        let mut var_eqs: rustc_hash::FxHashMap<usize, Vec<usize>> = rustc_hash::FxHashMap::default();
        for (k, e) in eqs.iter().enumerate() {
            for v in &r.incidence[*e] {
                if is_cand.contains(v) {
                    var_eqs.entry(*v).or_default().push(k);
                }
            }
        }
        // eq position → matched symbol, symbol → eq position.
        let mut eq_match: Vec<Option<usize>> = vec![None; eqs.len()];
        let mut var_match: rustc_hash::FxHashMap<usize, usize> = rustc_hash::FxHashMap::default();
        // Forced: the derivative of a dummy below, matched to the
        // derivative of its equation, and locked there.
        let mut seen = vec![0u32; eqs.len()];
        const LOCKED: u32 = u32::MAX;
        for &(v, e) in &below {
            let (Some(dv), Some(de)) = (r.var_diff[v], r.eq_diff[e]) else { continue };
            if let Some(&k) = pos_of_eq.get(&de) {
                if eq_match[k].is_none() && is_cand.contains(&dv) {
                    eq_match[k] = Some(dv);
                    var_match.insert(dv, k);
                    seen[k] = LOCKED;
                }
            }
        }
        // The rest by priority, each kept only if the matching grows.
        let mut order: Vec<usize> = candidates[lvl].iter().copied().filter(|v| !var_match.contains_key(v)).collect();
        let weight: Vec<(usize, DummyRank)> = order
            .iter()
            .map(|&v| {
                let s = r.vars[v];
                let ks = var_eqs.get(&v).cloned().unwrap_or_default();
                let pivot = ks.iter().map(|k| start_jacobian(model, r, eqs[*k], s)).fold(0.0f64, f64::max);
                let fv = model.var(s.var);
                (
                    v,
                    (
                        fv.state_select,
                        std::cmp::Reverse(s.order),
                        !r.potential[s.var.0 as usize],
                        fv.fixed == Some(true),
                        std::cmp::Reverse(pivot.to_bits()),
                        s.var.0,
                    ),
                )
            })
            .collect();
        let mut weight = weight;
        weight.sort_by_key(|w| w.1);
        order = weight.into_iter().map(|(v, _)| v).collect();
        let mut stamp = 0u32;
        for v in order {
            if var_match.len() == eqs.len() {
                break;
            }
            stamp += 1;
            augment_from_var(v, &var_eqs, &mut eq_match, &mut var_match, &mut seen, stamp);
        }
        if var_match.len() < eqs.len() {
            let e = eqs[eq_match.iter().position(|m| m.is_none()).unwrap_or(0)];
            return Err(Diagnostic::error(
                "E0405",
                "no consistent choice of states: the differentiated equations are structurally singular",
            )
            .at(r.dae.equations[e].origin.span, "this equation cannot be matched to a derivative")
            .hint("the model over-constrains some positions; check for components fixed twice"));
        }
        below.clear();
        for (k, m) in eq_match.iter().enumerate() {
            let v = m.expect("complete");
            dummy[v] = true;
            below.push((v, eqs[k]));
        }
    }
    // States: symbols with a derivative that is not dummy.
    let mut states: Vec<usize> =
        (0..r.vars.len()).filter(|i| matches!(r.var_diff[*i], Some(d) if !dummy[d]) && !dummy[*i]).collect();
    states.sort_by_key(|i| (r.vars[*i].var, r.vars[*i].order));
    Ok(StateSelection { dummy, states })
}

/// |∂e/∂s| at the start values (order-0 symbols at their start value,
/// derivatives at zero).
fn start_jacobian(model: &FlatModel, r: &mut IndexReduced, e: usize, s: Sym) -> f64 {
    let d = r.dae.pool.diff(r.dae.equations[e].residual, s);
    let value = |t: Sym| {
        let v = model.var(t.var);
        if t.order > 0 {
            0.0
        } else {
            v.value.or(v.start_value).unwrap_or(0.0)
        }
    };
    let t0 = model.experiment.start_time.unwrap_or(0.0);
    let x = r.dae.pool.eval(d, &value, t0).abs();
    if x.is_finite() {
        x
    } else {
        0.0
    }
}

/// Augmenting path from a new symbol `v` into the level's equations
/// (positions); `seen` marks the equations visited in this search.
fn augment_from_var(
    v: usize,
    var_eqs: &rustc_hash::FxHashMap<usize, Vec<usize>>,
    eq_match: &mut [Option<usize>],
    var_match: &mut rustc_hash::FxHashMap<usize, usize>,
    seen: &mut [u32],
    stamp: u32,
) -> bool {
    let Some(ks) = var_eqs.get(&v) else { return false };
    for &k in ks {
        if seen[k] == stamp || seen[k] == u32::MAX {
            continue;
        }
        seen[k] = stamp;
        let free = match eq_match[k] {
            None => true,
            // Move the symbol matched here to another equation, if it can go.
            Some(w) => augment_from_var(w, var_eqs, eq_match, var_match, seen, stamp),
        };
        if free {
            eq_match[k] = Some(v);
            var_match.insert(v, k);
            return true;
        }
    }
    false
}
