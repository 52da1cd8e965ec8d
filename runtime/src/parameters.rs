//! Parameter values at run time: a compiled model simulated with other
//! values of its non-structural parameters, without compiling again.
//!
//! In: the flat model (bindings and start expressions, kept as flat
//! expressions) and the overrides. Out: the value of every parameter and
//! the start value of every variable, the bindings of the parameters not
//! overridden evaluated again (so `k = 3*E*I/L^3` follows a new `L`).
//! Structural parameters (array sizes, loop ranges, …) cannot change here;
//! [`settable`] says which can. Start values can be overridden too
//! ([`start_role`] says what a variable's start value does): the
//! initialization refers to each start value, not to a number compiled in.

use crate::error::{Error, InvalidValue};
use vib_compiler::symbolic::each_child;
use vib_compiler::{ExprId, ExprPool, FExpr, FlatModel, Node, ReducedSystem, ScalarType, Sym, VarId, Variability};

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
    let id = VarId(i as u32);
    settable_id(model, id).map(|_| id)
}

/// Can variable `id` change at run time?
pub fn settable_id(model: &FlatModel, id: VarId) -> Result<(), NotSettable> {
    let v = model.var(id);
    match v.variability {
        Variability::Constant => Err(NotSettable::Constant),
        Variability::Parameter if v.structural => Err(NotSettable::Structural),
        Variability::Parameter if v.value.is_some() => Ok(()),
        _ => Err(NotSettable::NotAParameter),
    }
}

/// What a variable's start value does in the initialization.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StartRole {
    /// It is the variable's initial value (`fixed = true`, or a state the
    /// compiler fixed at its start value).
    Initial,
    /// It is the first guess of the initialization's Newton iteration.
    Guess,
    /// It is the value of a top-level input (until a session sets another).
    Input,
}

/// Why a start value cannot be set.
#[derive(Clone, Debug, PartialEq)]
pub enum StartNotSettable {
    Unknown,
    /// Parameters and constants have values, not start values.
    NotAVariable,
    /// The initialization does not read it (the variable is always a known
    /// constant, say, or an alias of one).
    Unused,
}

impl std::fmt::Display for StartNotSettable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StartNotSettable::Unknown => "the model has no variable of that name",
            StartNotSettable::NotAVariable => "a parameter or constant: set its value, not its start value",
            StartNotSettable::Unused => "its start value is not used: the initialization does not solve for it",
        })
    }
}

impl std::error::Error for StartNotSettable {}

/// Can the start value of `name` be set, and what does it do? Returns the
/// variable's id and its role.
pub fn start_role(model: &FlatModel, sys: &ReducedSystem, name: &str) -> Result<(VarId, StartRole), StartNotSettable> {
    let i = model.variables.iter().position(|v| v.name == name).ok_or(StartNotSettable::Unknown)?;
    let id = VarId(i as u32);
    StartRoles::of(sys).role(model, id).map(|r| (id, r))
}

/// What every start value does, worked out once: for callers that ask
/// about many variables (an FMU's model description asks about all).
pub struct StartRoles {
    initial: rustc_hash::FxHashSet<VarId>,
    guesses: rustc_hash::FxHashSet<VarId>,
}

impl StartRoles {
    pub fn of(sys: &ReducedSystem) -> StartRoles {
        StartRoles {
            initial: initial_values(sys).into_iter().collect(),
            guesses: sys.initialization.unknowns.iter().filter(|s| s.order == 0).map(|s| s.var).collect(),
        }
    }

    /// The role of variable `id`'s start value (see [`start_role`]).
    pub fn role(&self, model: &FlatModel, id: VarId) -> Result<StartRole, StartNotSettable> {
        let v = model.var(id);
        if matches!(v.variability, Variability::Parameter | Variability::Constant) {
            return Err(StartNotSettable::NotAVariable);
        }
        if v.external_input {
            return Ok(StartRole::Input);
        }
        if self.initial.contains(&id) {
            return Ok(StartRole::Initial);
        }
        if self.guesses.contains(&id) {
            return Ok(StartRole::Guess);
        }
        Err(StartNotSettable::Unused)
    }
}

/// The variables whose start value is an initial value: those the
/// initialization's conditions refer to.
pub fn initial_values(sys: &ReducedSystem) -> Vec<VarId> {
    let mut out = Vec::new();
    let mut seen = rustc_hash::FxHashSet::default();
    let mut stack: Vec<ExprId> = sys.initialization.equations.iter().map(|(e, _)| *e).collect();
    while let Some(e) = stack.pop() {
        if !seen.insert(e) {
            continue;
        }
        match sys.pool.node(e) {
            Node::Start(v) => out.push(*v),
            n => each_child(n, |c| stack.push(c)),
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// What a run-time setting `NAME=VALUE` changes: a parameter's value, or
/// (for `NAME` = `x.start`) the start value of variable `x`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Setting {
    Parameter(VarId),
    Start(VarId, StartRole),
}

/// Why a setting cannot be made at run time.
#[derive(Clone, Debug, PartialEq)]
pub enum NotASetting {
    Parameter(NotSettable),
    Start(StartNotSettable),
}

impl std::fmt::Display for NotASetting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NotASetting::Parameter(e) => e.fmt(f),
            NotASetting::Start(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for NotASetting {}

/// Resolves `name` as a setting: a parameter, or `x.start` for a variable
/// `x` (a variable's own name comes first: no variable is called `start`
/// in the standard library, but a user's might be).
pub fn setting(model: &FlatModel, sys: &ReducedSystem, name: &str) -> Result<Setting, NotASetting> {
    match start_of(model, name) {
        Some(var) => start_role(model, sys, var).map(|(id, role)| Setting::Start(id, role)).map_err(NotASetting::Start),
        None => settable(model, name).map(Setting::Parameter).map_err(NotASetting::Parameter),
    }
}

/// The variable `x` when `name` is `x.start` (and no variable is called
/// `name` itself): a start-value setting, whose role only the reduced
/// system tells ([`start_role`]). `None`: `name` can only be a parameter,
/// which the flat model alone tells ([`settable`]).
pub fn start_of<'n>(model: &FlatModel, name: &'n str) -> Option<&'n str> {
    let exists = |n: &str| model.variables.iter().any(|v| v.name == n);
    name.strip_suffix(".start").filter(|var| !exists(name) && exists(var))
}

/// Values by variable: an experiment's parameter or start overrides.
pub type Overrides = Vec<(VarId, f64)>;

/// Splits settings into an experiment's parameter and start overrides.
pub fn split(settings: &[(Setting, f64)]) -> (Overrides, Overrides) {
    let mut parameters = Vec::new();
    let mut starts = Vec::new();
    for (s, x) in settings {
        match s {
            Setting::Parameter(v) => parameters.push((*v, *x)),
            Setting::Start(v, _) => starts.push((*v, *x)),
        }
    }
    (parameters, starts)
}

/// Is `x` a value of parameter `v`'s type? Integers must be whole numbers
/// and Booleans 0 or 1 (the run-time form of false and true).
pub fn check_value(model: &FlatModel, v: VarId, x: f64) -> Result<(), Error> {
    let var = model.var(v);
    let name = var.name.clone();
    match var.ty {
        _ if !x.is_finite() => Err(InvalidValue::Parameter { name }.into()),
        ScalarType::Integer if x.fract() != 0.0 || x.abs() > 2f64.powi(53) => {
            Err(InvalidValue::NotWhole { name, value: x }.into())
        }
        ScalarType::Boolean if x != 0.0 && x != 1.0 => Err(InvalidValue::NotBoolean { name, value: x }.into()),
        _ => Ok(()),
    }
}

/// Is `x` within parameter `v`'s own `min`/`max`? (The bounds of the
/// parameters computed from it, and the asserts on parameters, are checked
/// when a run starts.) The message is E0308's, as `vibc check` gives it.
pub fn check_bounds(model: &FlatModel, v: VarId, x: f64) -> Result<(), Error> {
    let var = model.var(v);
    let name = var.name.clone();
    match (var.min(), var.max()) {
        (Some(min), _) if x < min => Err(InvalidValue::BelowMin { name, value: x, min }.into()),
        (_, Some(max)) if x > max => Err(InvalidValue::AboveMax { name, value: x, max }.into()),
        _ => Ok(()),
    }
}

/// Evaluates every parameter (overrides first, then bindings in dependency
/// order) and every start value (`starts` first, then start expressions).
pub fn evaluate(model: &FlatModel, pool: &mut ExprPool, overrides: &[(VarId, f64)], starts: &[(VarId, f64)]) -> Values {
    let mut values = evaluate_parameters(model, pool, overrides);
    for (v, x) in starts {
        values.start[v.0 as usize] = *x;
    }
    values
}

fn evaluate_parameters(model: &FlatModel, pool: &mut ExprPool, overrides: &[(VarId, f64)]) -> Values {
    let n = model.variables.len();
    if overrides.is_empty() {
        // The compiler's values.
        let is_param =
            |v: &vib_compiler::FlatVar| matches!(v.variability, Variability::Parameter | Variability::Constant);
        return Values {
            value: model
                .variables
                .iter()
                .map(|v| if is_param(v) { v.value.unwrap_or(f64::NAN) } else { f64::NAN })
                .collect(),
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
