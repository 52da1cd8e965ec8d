//! fmi2Get/Set Real, Integer and Boolean: the value of a variable by its
//! value reference, and what may be set when (parameters and start values
//! before initialization ends, top-level inputs at any time, the rest
//! never). String variables are not exported (fmi2Get/SetString return
//! fmi2Error).
//!
//! In: value references and the importer's arrays. Out: values and
//! statuses, messages through the logger. Must not: read or write past the
//! `n` elements the importer passes, or set what the model computes.

use crate::description::{FmuVar, Kind};
use crate::ffi::{unsupported, Status, OK};
use crate::instance::{with, Engine, Instance, Stage};
use std::ffi::{c_char, c_int, c_void};
use vib_compiler::ScalarType;

impl Instance {
    /// The value of `var` now (Integers and Booleans as numbers).
    fn value_of(&mut self, var: &FmuVar) -> Result<f64, String> {
        let before_init = matches!(self.stage, Stage::Instantiated | Stage::Initializing);
        match &var.kind {
            Kind::Parameter(id, default) => Ok(self.parameters.iter().find(|(p, _)| p == id).map_or(*default, |p| p.1)),
            Kind::Calculated(x) | Kind::Constant(x) => Ok(*x),
            Kind::Input(id, default) if before_init => {
                Ok(self.starts.iter().find(|(v, _)| v == id).map_or(*default, |v| v.1))
            }
            Kind::Input(id, _) => {
                let now = match &self.engine {
                    Engine::Me(run) => run.as_ref().and_then(|m| m.exchange.input(*id)),
                    Engine::Cs(run) => run.as_ref().and_then(|c| c.session.input(*id)),
                };
                now.ok_or_else(|| format!("`{}` has no value (the instance is not running)", var.name))
            }
            Kind::Variable(_, Some(s)) if before_init => {
                Ok(self.starts.iter().find(|(v, _)| *v == s.var).map_or(s.value, |v| v.1))
            }
            _ if self.is_me() => {
                let ex =
                    self.exchange().ok_or_else(|| format!("`{}` has no value before initialization ends", var.name))?;
                let got = match &var.kind {
                    Kind::Derivative(k, _) => ex.derivatives()?.get(*k).copied(),
                    // The Exchange's values are in the recorded columns' order.
                    Kind::Variable(col, _) => ex.values()?.get(*col).copied(),
                    _ => None,
                };
                got.ok_or_else(|| format!("`{}` cannot be evaluated", var.name))
            }
            Kind::Variable(col, _) => self
                .cs()
                .and_then(|run| run.current.get(*col))
                .copied()
                .ok_or_else(|| format!("`{}` has no value before initialization ends", var.name)),
            Kind::Derivative(..) => Err("derivatives are Model Exchange variables".into()),
        }
    }

    /// Sets `var` to `x` (allowed for parameters and start values, before
    /// initialization ends).
    fn set_value(&mut self, var: &FmuVar, x: f64) -> Result<(), String> {
        let before_init = matches!(self.stage, Stage::Instantiated | Stage::Initializing);
        if !x.is_finite() {
            return Err(format!("the value for `{}` is not finite", var.name));
        }
        // A parameter's or input's own bounds, as `vibc check` checks them
        // (those of the parameters computed from it, and the asserts on
        // parameters, when the instance initializes).
        if matches!(var.kind, Kind::Parameter(..) | Kind::Input(..)) {
            let fmt = vib_compiler::fmt::fmt_num;
            if let Some(lo) = var.min.filter(|lo| x < *lo) {
                return Err(format!("E0308: `{}` = {} violates min = {}", var.name, fmt(x), fmt(lo)));
            }
            if let Some(hi) = var.max.filter(|hi| x > *hi) {
                return Err(format!("E0308: `{}` = {} violates max = {}", var.name, fmt(x), fmt(hi)));
            }
        }
        match &var.kind {
            Kind::Parameter(id, _) if before_init => {
                self.parameters.retain(|(p, _)| p != id);
                self.parameters.push((*id, x));
                Ok(())
            }
            Kind::Parameter(..) => Err(format!("`{}` is a fixed parameter: set it before initialization", var.name)),
            Kind::Variable(_, Some(s)) if before_init => {
                self.starts.retain(|(v, _)| *v != s.var);
                self.starts.push((s.var, x));
                Ok(())
            }
            Kind::Variable(_, Some(_)) => Err(format!("`{}`: its start value can only be set before initialization ends", var.name)),
            Kind::Input(id, _) if before_init => {
                self.starts.retain(|(v, _)| v != id);
                self.starts.push((*id, x));
                Ok(())
            }
            Kind::Input(id, _) if self.stage == Stage::Stepping => {
                if self.is_me() {
                    self.exchange().ok_or("not initialized")?.set_input(*id, x).map_err(String::from)
                } else {
                    let run = self.cs().ok_or("not initialized")?;
                    run.session.set_input(*id, x)?;
                    run.refresh();
                    Ok(())
                }
            }
            Kind::Input(..) => Err(format!("`{}`: the instance has terminated or failed", var.name)),
            Kind::Calculated(_) => Err(format!("`{}` is a structural parameter (it shaped the compiled model): export the FMU again with another value", var.name)),
            Kind::Constant(_) => Err(format!("`{}` is a constant", var.name)),
            Kind::Variable(_, None) | Kind::Derivative(..) => Err(format!("`{}` is computed by the model and cannot be set", var.name)),
        }
    }

    /// The variable behind value reference `r`, if it has type `ty`.
    fn typed_var(&self, r: u32, ty: ScalarType) -> Result<FmuVar, String> {
        let var = self.vars.get(r as usize).ok_or_else(|| format!("unknown value reference {r}"))?;
        if var.ty != ty {
            return Err(format!(
                "`{}` (value reference {r}) is {}, not {}",
                var.name,
                type_name(var.ty),
                type_name(ty)
            ));
        }
        Ok(var.clone())
    }
}

fn type_name(ty: ScalarType) -> &'static str {
    match ty {
        ScalarType::Real => "a Real",
        ScalarType::Integer => "an Integer",
        ScalarType::Boolean => "a Boolean",
        ScalarType::String => "a String",
    }
}

/// fmi2Get<Type>: `n` values of type `ty` by value reference (`vr`, from
/// an fmi2Get function, which FMI's contract gives `n` elements), each
/// handed to `write(k, value)` for k < n; `write` is None where the
/// importer's array of values is NULL.
fn get_values(
    c: *mut c_void,
    what: &str,
    ty: ScalarType,
    vr: *const u32,
    n: usize,
    write: Option<impl Fn(usize, f64)>,
) -> Status {
    with(c, |i| {
        if n == 0 {
            return OK;
        }
        let Some(write) = write.filter(|_| !vr.is_null()) else {
            return i.fail(&format!("{what}: NULL array"));
        };
        for k in 0..n {
            // SAFETY: k < n, and `vr` is not NULL: FMI's contract gives it
            // n elements.
            let r = unsafe { *vr.add(k) };
            match i.typed_var(r, ty).and_then(|var| i.value_of(&var)) {
                Ok(x) => write(k, x),
                Err(e) => return i.fail(&format!("{what}: {e}")),
            }
        }
        OK
    })
}

/// fmi2Set<Type>: `n` values of type `ty` by value reference (`vr`, as in
/// [`get_values`]), value `k` given by `read(k)` for k < n; `read` is None
/// where the importer's array of values is NULL.
fn set_values(
    c: *mut c_void,
    what: &str,
    ty: ScalarType,
    vr: *const u32,
    n: usize,
    read: Option<impl Fn(usize) -> f64>,
) -> Status {
    with(c, |i| {
        if n == 0 {
            return OK;
        }
        let Some(read) = read.filter(|_| !vr.is_null()) else {
            return i.fail(&format!("{what}: NULL array"));
        };
        for k in 0..n {
            // SAFETY: as in `get_values`.
            let r = unsafe { *vr.add(k) };
            if let Err(e) = i.typed_var(r, ty).and_then(|var| i.set_value(&var, read(k))) {
                return i.fail(&format!("{what}: {e}"));
            }
        }
        OK
    })
}

/// # Safety
/// FMI's contract: `vr` and `value` point to `n` elements.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(c: *mut c_void, vr: *const u32, n: usize, value: *mut f64) -> Status {
    // SAFETY: `get_values` calls this only with k < n, and only when `value`
    // is not NULL: FMI's contract gives it n writable elements.
    let write = |k: usize, x: f64| unsafe { *value.add(k) = x };
    get_values(c, "fmi2GetReal", ScalarType::Real, vr, n, (!value.is_null()).then_some(write))
}

/// # Safety
/// FMI's contract: `vr` and `value` point to `n` elements.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetInteger(c: *mut c_void, vr: *const u32, n: usize, value: *mut c_int) -> Status {
    // SAFETY: as in fmi2GetReal.
    let write = |k: usize, x: f64| unsafe { *value.add(k) = x.round() as c_int };
    get_values(c, "fmi2GetInteger", ScalarType::Integer, vr, n, (!value.is_null()).then_some(write))
}

/// # Safety
/// FMI's contract: `vr` and `value` point to `n` elements.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetBoolean(c: *mut c_void, vr: *const u32, n: usize, value: *mut c_int) -> Status {
    // SAFETY: as in fmi2GetReal.
    let write = |k: usize, x: f64| unsafe { *value.add(k) = (x != 0.0) as c_int };
    get_values(c, "fmi2GetBoolean", ScalarType::Boolean, vr, n, (!value.is_null()).then_some(write))
}

/// # Safety
/// FMI's contract: `vr` and `value` point to `n` elements.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(c: *mut c_void, vr: *const u32, n: usize, value: *const f64) -> Status {
    // SAFETY: `set_values` calls this only with k < n, and only when `value`
    // is not NULL: FMI's contract gives it n elements.
    let read = |k: usize| unsafe { *value.add(k) };
    set_values(c, "fmi2SetReal", ScalarType::Real, vr, n, (!value.is_null()).then_some(read))
}

/// # Safety
/// FMI's contract: `vr` and `value` point to `n` elements.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetInteger(c: *mut c_void, vr: *const u32, n: usize, value: *const c_int) -> Status {
    // SAFETY: as in fmi2SetReal.
    let read = |k: usize| unsafe { *value.add(k) } as f64;
    set_values(c, "fmi2SetInteger", ScalarType::Integer, vr, n, (!value.is_null()).then_some(read))
}

/// # Safety
/// FMI's contract: `vr` and `value` point to `n` elements.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetBoolean(c: *mut c_void, vr: *const u32, n: usize, value: *const c_int) -> Status {
    // SAFETY: as in fmi2SetReal.
    let read = |k: usize| (unsafe { *value.add(k) } != 0) as i32 as f64;
    set_values(c, "fmi2SetBoolean", ScalarType::Boolean, vr, n, (!value.is_null()).then_some(read))
}

unsupported!(
    fmi2GetString(vr: *const u32, n: usize, v: *mut *const c_char),
    fmi2SetString(vr: *const u32, n: usize, v: *const *const c_char),
);
