//! Parameter values at run time: a compiled model simulated with other
//! values of its non-structural parameters, without compiling again.
//!
//! In: the flat model (bindings and start expressions, kept as flat
//! expressions) and the overrides. Out: the value of every parameter and
//! the start value of every variable, the bindings of the parameters not
//! overridden evaluated again (so `k = 3*E*I/L^3` follows a new `L`).
//! Structural parameters (array sizes, loop ranges, …) cannot change here;
//! [`settable`] says which can.

use vib_compiler::flatten::flat::{FExpr, FlatModel, VarId, Variability};
use vib_compiler::symbolic::{ExprPool, Sym};

/// The values a simulation uses.
#[derive(Clone, Debug)]
pub struct Values {
    /// Parameters and constants: their value (index: `VarId`); other
    /// variables: NaN.
    pub value: Vec<f64>,
    /// Start values (0 where none is given).
    pub start: Vec<f64>,
}

/// Why a parameter cannot be set at run time.
#[derive(Clone, Debug, PartialEq)]
pub enum NotSettable {
    Unknown,
    NotAParameter,
    Constant,
    /// Its value shaped the model; compile again with the new value.
    Structural,
}

impl std::fmt::Display for NotSettable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            NotSettable::Unknown => "the model has no variable of that name",
            NotSettable::NotAParameter => "not a parameter",
            NotSettable::Constant => "a constant",
            NotSettable::Structural => "a structural (or final) parameter: compile again with the new value",
        })
    }
}

impl std::error::Error for NotSettable {}

/// Can `name` change at run time? Returns its id if so.
pub fn settable(model: &FlatModel, name: &str) -> Result<VarId, NotSettable> {
    let i = model.variables.iter().position(|v| v.name == name).ok_or(NotSettable::Unknown)?;
    let v = &model.variables[i];
    match v.variability {
        Variability::Constant => Err(NotSettable::Constant),
        Variability::Parameter if v.structural => Err(NotSettable::Structural),
        Variability::Parameter if v.value.is_some() => Ok(VarId(i as u32)),
        _ => Err(NotSettable::NotAParameter),
    }
}

/// Evaluates every parameter (overrides first, then bindings in dependency
/// order) and every start value.
pub fn evaluate(model: &FlatModel, pool: &mut ExprPool, overrides: &[(VarId, f64)]) -> Values {
    let n = model.variables.len();
    if overrides.is_empty() {
        // The compiler's values.
        let is_param = |v: &vib_compiler::flatten::flat::FlatVar| matches!(v.variability, Variability::Parameter | Variability::Constant);
        return Values {
            value: model.variables.iter().map(|v| if is_param(v) { v.value.unwrap_or(f64::NAN) } else { f64::NAN }).collect(),
            start: model.variables.iter().map(|v| v.start_value.unwrap_or(0.0)).collect(),
        };
    }
    let mut value: Vec<Option<f64>> = vec![None; n];
    for (v, x) in overrides {
        value[v.0 as usize] = Some(*x);
    }
    for i in 0..n {
        resolve(model, pool, VarId(i as u32), &mut value);
    }
    let value: Vec<f64> = value.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect();
    let start = model
        .variables
        .iter()
        .map(|v| match &v.start {
            Some(e) => eval_flat(pool, e, &|d| value[d.0 as usize]),
            _ => v.start_value.unwrap_or(0.0),
        })
        .collect();
    Values { value, start }
}

/// Fills in the value of parameter `root` and of everything its binding
/// needs, depth first without recursion (chains of parameters can be long).
fn resolve(model: &FlatModel, pool: &mut ExprPool, root: VarId, value: &mut [Option<f64>]) {
    let is_param = |v: VarId| matches!(model.var(v).variability, Variability::Parameter | Variability::Constant);
    if value[root.0 as usize].is_some() || !is_param(root) {
        return;
    }
    let mut stack = vec![(root, false)];
    while let Some((v, expanded)) = stack.pop() {
        if value[v.0 as usize].is_some() {
            continue;
        }
        let var = model.var(v);
        let Some(binding) = &var.binding else {
            value[v.0 as usize] = Some(var.value.unwrap_or(f64::NAN));
            continue;
        };
        if expanded {
            let x = eval_flat(pool, binding, &|d| value[d.0 as usize].unwrap_or(f64::NAN));
            value[v.0 as usize] = Some(x);
            continue;
        }
        stack.push((v, true));
        // The compiler rejected cycles, so this terminates.
        binding.for_each_var(&mut |d| {
            if value[d.0 as usize].is_none() && is_param(d) {
                stack.push((d, false));
            }
        });
    }
}

fn eval_flat(pool: &mut ExprPool, e: &FExpr, value: &dyn Fn(VarId) -> f64) -> f64 {
    let id = pool.from_flat(e, &|_: Sym| false);
    pool.eval(id, &|s: Sym| value(s.var), 0.0)
}
