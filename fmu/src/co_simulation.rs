//! Co-Simulation: fmi2DoStep advances the instance's `Session` (IDA) to
//! the next communication point; fmi2GetRealStatus reports the last
//! successful time. The other Co-Simulation functions (input derivatives,
//! asynchronous steps, status queries but one) are not supported.
//!
//! In: communication points and step sizes. Out: statuses, the recorded
//! values refreshed after each step. Must not: step an instance that is
//! not initialized, or from a point that is not the FMU's time.

use crate::ffi::{unsupported, Status, DISCARD, OK};
use crate::instance::{with, Stage};
use std::ffi::{c_char, c_int, c_void};

#[no_mangle]
pub extern "C" fn fmi2DoStep(c: *mut c_void, current: f64, step: f64, _no_set_prior: c_int) -> Status {
    with(c, |i| {
        if i.stage != Stage::Stepping {
            return i.fail("fmi2DoStep: not initialized (or terminated)");
        }
        let Some(run) = i.cs() else { return i.fail("fmi2DoStep: no simulation") };
        let s = &mut run.session;
        if !current.is_finite() || (current - s.time()).abs() > 1e-9 * (1.0 + current.abs()) {
            let t = s.time();
            return i.fail(&format!("fmi2DoStep: the communication point {current} is not the FMU's time {t}"));
        }
        if !(step > 0.0 && step.is_finite()) {
            return i.fail("fmi2DoStep: the step must be positive");
        }
        let advanced = s.advance_to(current + step);
        run.refresh();
        match advanced {
            Ok(()) => OK,
            Err(e) => {
                i.stage = Stage::Failed;
                i.fail(&format!("fmi2DoStep: {e}"))
            }
        }
    })
}

/// # Safety
/// FMI's contract.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(c: *mut c_void, kind: c_int, value: *mut f64) -> Status {
    with(c, |i| {
        // fmi2LastSuccessfulTime = 2
        if kind == 2 && !value.is_null() {
            let start = i.start;
            let t = i.cs().map(|run| run.session.time()).unwrap_or(start);
            // SAFETY: checked non-NULL.
            unsafe { *value = t };
            return OK;
        }
        DISCARD
    })
}

unsupported!(
    fmi2SetRealInputDerivatives(vr: *const u32, n: usize, order: *const c_int, v: *const f64),
    fmi2GetRealOutputDerivatives(vr: *const u32, n: usize, order: *const c_int, v: *mut f64),
    fmi2CancelStep(),
    fmi2GetStatus(kind: c_int, v: *mut c_int),
    fmi2GetIntegerStatus(kind: c_int, v: *mut c_int),
    fmi2GetBooleanStatus(kind: c_int, v: *mut c_int),
    fmi2GetStringStatus(kind: c_int, v: *mut *const c_char),
);
