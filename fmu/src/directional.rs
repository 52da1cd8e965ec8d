//! Model Exchange's directional derivatives (fmi2GetDirectionalDerivative):
//! analytic with respect to the states (the Exchange's Jacobian), by
//! central differences along the seed otherwise (inputs among the knowns,
//! observed variables among the unknowns).
//!
//! In: the unknowns' and knowns' value references and the seed. Out: the
//! derivatives along the seed. Must not: leave the Exchange moved (the
//! differences restore its states and inputs), or accept a known that is
//! neither a state nor an input.

use crate::description::Kind;
use crate::ffi::{Status, OK};
use crate::instance::{with, Engine, Instance};
use crate::model_exchange::me_only;
use std::ffi::c_void;
use vib_compiler::VarId;
use vib_runtime::Exchange;

/// A known of a directional derivative: a state (with the sign of the
/// variable that names it) or a top-level input.
enum Known {
    State(usize, f64),
    Input(VarId),
}

/// What the importer asks for, resolved: the knowns with their seeds.
fn directional_knowns(i: &Instance, ex: &Exchange, refs: &[u32], seeds: &[f64]) -> Result<Vec<(Known, f64)>, String> {
    refs.iter()
        .zip(seeds)
        .map(|(&r, &d)| {
            let var = i.vars.get(r as usize).ok_or_else(|| format!("unknown value reference {r}"))?;
            let known = match &var.kind {
                Kind::Variable(col, _) => ex.state_of_variable(*col).map(|(s, sign)| Known::State(s, sign)),
                Kind::Input(v, _) => Some(Known::Input(*v)),
                _ => None,
            };
            known.map(|k| (k, d)).ok_or_else(|| {
                format!(
                    "`{}` is neither a state nor an input: directional derivatives are with respect to those",
                    var.name
                )
            })
        })
        .collect()
}

/// The unknowns' values at the Exchange's point (derivatives, variables,
/// or a parameter's fixed value).
fn unknown_values(i: &Instance, ex: &mut Exchange, refs: &[u32]) -> Result<Vec<f64>, String> {
    let derivatives = ex.derivatives()?.to_vec();
    let values = ex.values()?.to_vec();
    refs.iter()
        .map(|&r| {
            let var = i.vars.get(r as usize).ok_or_else(|| format!("unknown value reference {r}"))?;
            match &var.kind {
                Kind::Derivative(k, _) => derivatives.get(*k).copied(),
                Kind::Variable(col, _) => values.get(*col).copied(),
                Kind::Parameter(..) | Kind::Calculated(_) | Kind::Constant(_) | Kind::Input(..) => Some(0.0),
            }
            .ok_or_else(|| format!("`{}` cannot be evaluated", var.name))
        })
        .collect()
}

/// Model Exchange's directional derivatives: analytic when the knowns are
/// states and every unknown is a derivative or an unknown of the system
/// (−(∂F/∂w)⁻¹ (∂F/∂x) dx from the tape's Jacobian); otherwise (inputs
/// among the knowns, observed variables among the unknowns) by a central
/// difference along the seed direction.
fn directional(i: &mut Instance, unknown: &[u32], known: &[u32], seeds: &[f64]) -> Result<Vec<f64>, String> {
    let Engine::Me(run) = &mut i.engine else { return Err("not initialized".into()) };
    let mut m = run.take().ok_or("not initialized")?;
    let result = directional_on(i, &mut m.exchange, unknown, known, seeds);
    i.engine = Engine::Me(Some(m));
    result
}

fn directional_on(
    i: &Instance,
    ex: &mut Exchange,
    unknown: &[u32],
    known: &[u32],
    seeds: &[f64],
) -> Result<Vec<f64>, String> {
    let knowns = directional_knowns(i, ex, known, seeds)?;
    let ns = ex.states().len();
    let mut dx = vec![0.0; ns];
    let mut analytic = true;
    for (k, d) in &knowns {
        match k {
            Known::State(s, sign) => dx[*s] += sign * d,
            Known::Input(_) => analytic = false,
        }
    }
    if analytic {
        let dw = ex.directional_derivatives(&dx)?;
        let exact: Option<Vec<f64>> = unknown
            .iter()
            .map(|&r| match &i.vars.get(r as usize)?.kind {
                Kind::Derivative(k, _) => dw.get(*k).copied(),
                Kind::Variable(col, _) => ex.variable_derivative(*col, &dx, &dw),
                Kind::Parameter(..) | Kind::Calculated(_) | Kind::Constant(_) | Kind::Input(..) => Some(0.0),
            })
            .collect();
        if let Some(d) = exact {
            return Ok(d);
        }
    }
    // Central differences along the seed: states x ± h dx, inputs u ± h du.
    let x0 = ex.states().to_vec();
    let inputs: Vec<(VarId, f64, f64)> = knowns
        .iter()
        .filter_map(|(k, d)| if let Known::Input(v) = k { ex.input(*v).map(|u| (*v, u, *d)) } else { None })
        .collect();
    let scale = x0.iter().chain(inputs.iter().map(|(_, u, _)| u)).fold(1.0f64, |m, v| m.max(v.abs()));
    let h = 1e-6 * scale;
    let at = |sign: f64, ex: &mut Exchange| -> Result<Vec<f64>, String> {
        let x: Vec<f64> = x0.iter().zip(&dx).map(|(x, d)| x + sign * h * d).collect();
        ex.set_states(&x)?;
        for (v, u, d) in &inputs {
            ex.set_input(*v, u + sign * h * d)?;
        }
        unknown_values(i, ex, unknown)
    };
    let plus = at(1.0, ex);
    let minus = at(-1.0, ex);
    ex.set_states(&x0)?;
    for (v, u, _) in &inputs {
        ex.set_input(*v, *u)?;
    }
    let (plus, minus) = (plus?, minus?);
    Ok(plus.iter().zip(&minus).map(|(p, m)| (p - m) / (2.0 * h)).collect())
}

/// # Safety
/// FMI's contract: the reference arrays hold `n_unknown` / `n_known`
/// entries, `dv_known` `n_known` and `dv_unknown` `n_unknown` doubles.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetDirectionalDerivative(
    c: *mut c_void,
    v_unknown: *const u32,
    n_unknown: usize,
    v_known: *const u32,
    n_known: usize,
    dv_known: *const f64,
    dv_unknown: *mut f64,
) -> Status {
    with(c, |i| {
        let what = "fmi2GetDirectionalDerivative";
        if let Some(s) = me_only(i, what) {
            return s;
        }
        if (n_unknown > 0 && (v_unknown.is_null() || dv_unknown.is_null()))
            || (n_known > 0 && (v_known.is_null() || dv_known.is_null()))
        {
            return i.fail(&format!("{what}: NULL array"));
        }
        let slice = |p: *const u32, n: usize| {
            if n == 0 {
                Vec::new()
            } else {
                // SAFETY: `p` is one of the two reference arrays, not NULL
                // when n > 0 (checked above), with the n entries FMI's
                // contract (this function's `# Safety`) gives it.
                unsafe { std::slice::from_raw_parts(p, n) }.to_vec()
            }
        };
        let (unknown, known) = (slice(v_unknown, n_unknown), slice(v_known, n_known));
        let seeds: Vec<f64> = if n_known == 0 {
            Vec::new()
        } else {
            // SAFETY: as above: `dv_known` holds n_known doubles, not NULL.
            unsafe { std::slice::from_raw_parts(dv_known, n_known) }.to_vec()
        };
        match directional(i, &unknown, &known, &seeds) {
            Ok(d) => {
                for (k, v) in d.iter().enumerate() {
                    // SAFETY: n_unknown writable doubles.
                    unsafe { *dv_unknown.add(k) = *v };
                }
                OK
            }
            Err(e) => i.fail(&format!("{what}: {e}")),
        }
    })
}
