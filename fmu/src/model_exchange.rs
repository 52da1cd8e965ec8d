//! Model Exchange: the instance's `Exchange` presents the model as an ODE
//! in its states. The importer sets the time and the states, reads the
//! derivatives and the event indicators (every relation outside
//! `noEvent`, `lhs − rhs`), and moves between FMI 2's Event Mode and
//! Continuous-Time Mode; fmi2NewDiscreteStates lets the held relations
//! take their values (event iteration; for a model with `when`s the whole
//! iteration, with its `reinit`s and `terminate`),
//! fmi2CompletedIntegratorStep switches nothing.
//!
//! In: times, states and mode changes from the importer. Out: derivatives,
//! states, nominals, event indicators, event info. Must not: accept a call
//! in the wrong mode (the message names the call to make first), or write
//! more values than the importer's array holds.

use crate::ffi::{EventInfo, Status, OK};
use crate::instance::{with, Instance, MeMode, Stage};
use std::ffi::{c_int, c_void};
use vib_runtime::Exchange;

pub(crate) fn me_only(i: &mut Instance, what: &str) -> Option<Status> {
    if !i.is_me() {
        return Some(i.fail(&format!("{what} is a Model Exchange function; this instance is Co-Simulation")));
    }
    if i.stage != Stage::Stepping {
        return Some(i.fail(&format!("{what}: not initialized (or terminated)")));
    }
    None
}

/// As [`me_only`], and in Model Exchange's `mode` (FMI 2's state machine:
/// Event Mode after initialization and after fmi2EnterEventMode,
/// Continuous-Time Mode after fmi2EnterContinuousTimeMode).
fn me_in(i: &mut Instance, what: &str, mode: MeMode) -> Option<Status> {
    if let Some(s) = me_only(i, what) {
        return Some(s);
    }
    let Some(now) = i.me().map(|m| m.mode) else { return Some(i.fail(&format!("{what}: not initialized"))) };
    if now != mode {
        let hint = match mode {
            MeMode::Event => "call fmi2EnterEventMode first",
            MeMode::Continuous => "call fmi2EnterContinuousTimeMode first",
        };
        return Some(i.fail(&format!("{what} is not allowed in {}; {hint}", now.name())));
    }
    None
}

/// Moves an initialized Model Exchange instance (checked by [`me_in`]) to
/// `mode`.
fn set_mode(i: &mut Instance, mode: MeMode) -> Status {
    if let Some(m) = i.me() {
        m.mode = mode;
    }
    OK
}

#[no_mangle]
pub extern "C" fn fmi2EnterEventMode(c: *mut c_void) -> Status {
    with(c, |i| {
        if let Some(s) = me_in(i, "fmi2EnterEventMode", MeMode::Continuous) {
            return s;
        }
        set_mode(i, MeMode::Event)
    })
}

#[no_mangle]
pub extern "C" fn fmi2EnterContinuousTimeMode(c: *mut c_void) -> Status {
    with(c, |i| {
        if let Some(s) = me_in(i, "fmi2EnterContinuousTimeMode", MeMode::Event) {
            return s;
        }
        set_mode(i, MeMode::Continuous)
    })
}

/// # Safety
/// FMI's contract: `info` points to an fmi2EventInfo.
#[no_mangle]
pub unsafe extern "C" fn fmi2NewDiscreteStates(c: *mut c_void, info: *mut EventInfo) -> Status {
    with(c, |i| {
        if let Some(s) = me_in(i, "fmi2NewDiscreteStates", MeMode::Event) {
            return s;
        }
        if info.is_null() {
            return i.fail("fmi2NewDiscreteStates: NULL event info");
        }
        // The relations take their values here; while that changes one,
        // the importer calls again (event iteration). A model with `when`s
        // runs its whole event iteration in one call: its `reinit`s make
        // the states jump, and a `terminate` ends the simulation. No time
        // events are announced.
        let update = i.exchange().map(|x| x.event_update().map(|c| (c, x.states_changed(), x.terminated().is_some())));
        let (changed, jumped, terminate) = match update {
            Some(Ok(u)) => u,
            Some(Err(e)) => return i.fail_on("fmi2NewDiscreteStates", &e),
            None => return i.fail("fmi2NewDiscreteStates: not initialized"),
        };
        // SAFETY: checked non-NULL.
        unsafe {
            *info = EventInfo {
                new_discrete_states_needed: changed as c_int,
                terminate_simulation: terminate as c_int,
                nominals_changed: 0,
                values_changed: jumped as c_int,
                next_event_time_defined: 0,
                next_event_time: 0.0,
            }
        };
        OK
    })
}

/// # Safety
/// FMI's contract.
#[no_mangle]
pub unsafe extern "C" fn fmi2CompletedIntegratorStep(
    c: *mut c_void,
    _no_set: c_int,
    enter_event: *mut c_int,
    terminate: *mut c_int,
) -> Status {
    with(c, |i| {
        if let Some(s) = me_in(i, "fmi2CompletedIntegratorStep", MeMode::Continuous) {
            return s;
        }
        // Nothing switches after a step: the relations stay held until the
        // importer finds an indicator's sign change and enters event mode.
        // SAFETY: FMI passes writable flags (checked non-NULL).
        unsafe {
            if !enter_event.is_null() {
                *enter_event = 0;
            }
            if !terminate.is_null() {
                *terminate = 0;
            }
        }
        OK
    })
}

#[no_mangle]
pub extern "C" fn fmi2SetTime(c: *mut c_void, t: f64) -> Status {
    with(c, |i| {
        if !i.is_me() {
            return i.fail("fmi2SetTime is a Model Exchange function");
        }
        // Before initialization the start time is fmi2SetupExperiment's.
        match i.exchange().map(|x| x.set_time(t)) {
            Some(Err(e)) => i.fail_on("fmi2SetTime", &e),
            _ => OK,
        }
    })
}

/// # Safety
/// FMI's contract: `x` points to `n` values.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetContinuousStates(c: *mut c_void, x: *const f64, n: usize) -> Status {
    with(c, |i| {
        if let Some(s) = me_in(i, "fmi2SetContinuousStates", MeMode::Continuous) {
            return s;
        }
        if n > 0 && x.is_null() {
            return i.fail("fmi2SetContinuousStates: NULL array");
        }
        // SAFETY: n values, checked non-NULL.
        let states = if n == 0 { &[][..] } else { unsafe { std::slice::from_raw_parts(x, n) } };
        match i.exchange().map(|ex| ex.set_states(states)) {
            Some(Ok(())) => OK,
            Some(Err(e)) => i.fail_on("fmi2SetContinuousStates", &e),
            None => i.fail("fmi2SetContinuousStates: not initialized"),
        }
    })
}

/// Copies the `n` values `get` reads off the Exchange into `out`.
fn copy_out(
    c: *mut c_void,
    what: &str,
    out: *mut f64,
    n: usize,
    get: fn(&mut Exchange) -> Result<&[f64], vib_runtime::Error>,
) -> Status {
    with(c, |i| {
        if let Some(s) = me_only(i, what) {
            return s;
        }
        let Some(ex) = i.exchange() else { return i.fail(&format!("{what}: not initialized")) };
        let v = match get(ex) {
            Ok(v) => v,
            Err(e) => return i.fail_on(what, &e),
        };
        if n != v.len() || (n > 0 && out.is_null()) {
            let message = format!("{what}: {n} values asked for, the model has {}", v.len());
            return i.fail(&message);
        }
        for (k, x) in v.iter().enumerate() {
            // SAFETY: n values, checked non-NULL.
            unsafe { *out.add(k) = *x };
        }
        OK
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetDerivatives(c: *mut c_void, dx: *mut f64, n: usize) -> Status {
    copy_out(c, "fmi2GetDerivatives", dx, n, |x| x.derivatives())
}

#[no_mangle]
pub extern "C" fn fmi2GetContinuousStates(c: *mut c_void, x: *mut f64, n: usize) -> Status {
    copy_out(c, "fmi2GetContinuousStates", x, n, |x| Ok(x.states()))
}

#[no_mangle]
pub extern "C" fn fmi2GetNominalsOfContinuousStates(c: *mut c_void, x: *mut f64, n: usize) -> Status {
    copy_out(c, "fmi2GetNominalsOfContinuousStates", x, n, |x| Ok(x.nominals()))
}

#[no_mangle]
pub extern "C" fn fmi2GetEventIndicators(c: *mut c_void, z: *mut f64, n: usize) -> Status {
    copy_out(c, "fmi2GetEventIndicators", z, n, |x| x.event_indicators())
}
