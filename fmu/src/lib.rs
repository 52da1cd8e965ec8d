//! vib-fmu: the shared library inside a vibc FMU (FMI 2.0 Model Exchange
//! and Co-Simulation).
//!
//! In: fmi2 calls from an FMI importer (a co-simulation master), and the
//! compiled model the exporter put in the FMU's `resources/model.json`.
//! Out: FMI statuses, values by value reference, and messages through the
//! importer's logger. The same crate describes the model
//! (`model_description`), so the XML and the library agree on value
//! references. This layer must not let a panic cross the FFI boundary, must
//! not trust an instance pointer it did not hand out, and must not do
//! numerics of its own: it drives `vib_runtime`'s `Session`.
//!
//! Co-Simulation advances a `Session` (IDA inside `fmi2DoStep`). Model
//! Exchange presents the states and their derivatives through an
//! `exchange::Exchange`, which solves the rest of the system for the
//! importer's (t, x) on the runtime's tape. Every relation outside
//! `noEvent` is an event indicator (`lhs − rhs`; as many as the model
//! description's `numberOfEventIndicators`, both counted from the tape's
//! relations). Between events the relations hold the values they took at
//! the last one, so what the importer integrates is smooth and an
//! indicator's sign change marks a switch still to come; in
//! fmi2NewDiscreteStates they take their values at the current point, and
//! `newDiscreteStatesNeeded` asks the importer to call again while that
//! changes one (event iteration); fmi2CompletedIntegratorStep switches
//! nothing. The instance follows FMI 2's Event / Continuous-Time modes.
//! Top-level inputs are set at any time (held until set again), parameters
//! and start values before initialization ends; `description.rs` says
//! which value reference is what. Model Exchange's directional
//! derivatives are analytic with respect to the states (the Exchange's
//! Jacobian), by central differences otherwise. String variables and FMU
//! states return `fmi2Error` with a message.

use std::collections::HashSet;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Mutex;
use vib_compiler::flatten::flat::{ScalarType, VarId};
use vib_runtime::exchange::Exchange;
use vib_runtime::simulate::Session;
use vib_runtime::Compiled;

pub type Status = c_int;
pub const OK: Status = 0;
pub const WARNING: Status = 1;
pub const DISCARD: Status = 2;
pub const ERROR: Status = 3;
pub const FATAL: Status = 4;

mod description;
pub use description::*;

// ------------------------------------------------------------------ instances

type Logger = unsafe extern "C" fn(*mut c_void, *const c_char, Status, *const c_char, *const c_char, ...);

#[repr(C)]
pub struct CallbackFunctions {
    logger: Option<Logger>,
    allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    free_memory: Option<unsafe extern "C" fn(*mut c_void)>,
    step_finished: Option<unsafe extern "C" fn(*mut c_void, Status)>,
    component_environment: *mut c_void,
}

/// Where a Model Exchange instance is in FMI 2's state machine once
/// initialized.
#[derive(Clone, Copy, Debug, PartialEq)]
enum MeMode {
    Event,
    Continuous,
}

impl MeMode {
    fn name(self) -> &'static str {
        match self {
            MeMode::Event => "Event Mode",
            MeMode::Continuous => "Continuous-Time Mode",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Stage {
    Instantiated,
    Initializing,
    Stepping,
    Terminated,
    Failed,
}

pub struct Instance {
    name: CString,
    logger: Option<Logger>,
    environment: *mut c_void,
    compiled: Compiled,
    vars: Vec<FmuVar>,
    parameters: Vec<(VarId, f64)>,
    /// Start values set before initialization.
    starts: Vec<(VarId, f64)>,
    start: f64,
    stop: Option<f64>,
    tolerance: Option<f64>,
    session: Option<Session>,
    /// The recorded variables at the session's current time.
    current: Vec<f64>,
    stage: Stage,
    /// Model Exchange: the model as an ODE in its states, with its time,
    /// states and held relations.
    me: bool,
    exchange: Option<Exchange>,
    /// Model Exchange: Event Mode or Continuous-Time Mode.
    me_mode: MeMode,
}

static LIVE: Mutex<Option<HashSet<usize>>> = Mutex::new(None);

fn live(p: *mut c_void) -> bool {
    !p.is_null() && LIVE.lock().map(|l| l.as_ref().is_some_and(|s| s.contains(&(p as usize)))).unwrap_or(false)
}

impl Instance {
    fn log(&self, status: Status, message: &str) {
        if let Some(logger) = self.logger {
            let m = CString::new(message.replace('\0', " ")).unwrap_or_default();
            let category = CString::new(if status >= ERROR { "logStatusError" } else { "logAll" }).unwrap_or_default();
            // SAFETY: the importer's logger, called as FMI specifies, with a
            // "%s" format so the message is never read as a format.
            unsafe {
                logger(self.environment, self.name.as_ptr(), status, category.as_ptr(), c"%s".as_ptr(), m.as_ptr())
            };
        }
    }

    fn fail(&mut self, message: &str) -> Status {
        self.log(ERROR, message);
        ERROR
    }

    fn refresh(&mut self) {
        if let Some(s) = &mut self.session {
            self.current = s.values();
        }
    }
}

/// Runs `f` on a live instance, catching panics.
fn with(c: *mut c_void, f: impl FnOnce(&mut Instance) -> Status) -> Status {
    if !live(c) {
        return ERROR;
    }
    // SAFETY: registered by fmi2Instantiate and not yet freed.
    let inst = unsafe { &mut *(c as *mut Instance) };
    match catch_unwind(AssertUnwindSafe(|| f(inst))) {
        Ok(s) => s,
        Err(_) => {
            inst.stage = Stage::Failed;
            inst.log(FATAL, "internal error in vibc (a bug; please report it)");
            FATAL
        }
    }
}

fn cstr<'a>(p: *const c_char) -> Option<&'a str> {
    // SAFETY: FMI passes NUL-terminated strings (or NULL).
    (!p.is_null()).then(|| unsafe { CStr::from_ptr(p) }.to_str().ok()).flatten()
}

/// Reads `resources/model.json` from the resource location (a `file://`
/// URI); what is odd about the location but not fatal goes to `warn`.
fn load(resource_location: &str, warn: &dyn Fn(&str)) -> Result<Compiled, String> {
    let path = resource_location.strip_prefix("file://").unwrap_or(resource_location);
    let path = path.strip_prefix("file:").unwrap_or(path);
    // file:///abs or file:/abs
    let path = path.strip_prefix("localhost").unwrap_or(path);
    let path = if path.starts_with('/') { path.to_string() } else { format!("/{}", path.trim_start_matches('/')) };
    let (bytes, bad_escape) = percent_decode(&path);
    if bad_escape {
        warn(&format!("the resource location `{resource_location}` has a `%` that is not followed by two hexadecimal digits; it is read as a plain `%`"));
    }
    let file = path_from_bytes(bytes).join("model.json");
    let text = std::fs::read_to_string(&file).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    Ok(Compiled::from_json(&text)?)
}

/// Decodes the `%XX` escapes of a URI path into bytes (a Unix path is
/// bytes, not necessarily UTF-8). A `%` without two hexadecimal digits
/// after it stays as written (and the second value says there was one).
fn percent_decode(s: &str) -> (Vec<u8>, bool) {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut bad = false;
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = |k: usize| b.get(k).and_then(|c| (*c as char).to_digit(16));
            if let (Some(hi), Some(lo)) = (hex(i + 1), hex(i + 2)) {
                out.push((hi * 16 + lo) as u8);
                i += 3;
                continue;
            }
            bad = true;
        }
        out.push(b[i]);
        i += 1;
    }
    (out, bad)
}

#[cfg(unix)]
fn path_from_bytes(bytes: Vec<u8>) -> std::path::PathBuf {
    use std::os::unix::ffi::OsStringExt;
    std::ffi::OsString::from_vec(bytes).into()
}

#[cfg(not(unix))]
fn path_from_bytes(bytes: Vec<u8>) -> std::path::PathBuf {
    String::from_utf8_lossy(&bytes).into_owned().into()
}

// ------------------------------------------------------------------ fmi2 functions

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

/// # Safety
/// FMI's contract: valid strings and a valid callback structure.
#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instance_name: *const c_char,
    fmu_type: c_int,
    fmu_guid: *const c_char,
    resource_location: *const c_char,
    functions: *const CallbackFunctions,
    _visible: c_int,
    logging_on: c_int,
) -> *mut c_void {
    let result = catch_unwind(AssertUnwindSafe(|| {
        let name = CString::new(cstr(instance_name).unwrap_or("vibc")).unwrap_or_default();
        let (logger, environment) = if functions.is_null() {
            (None, std::ptr::null_mut())
        } else {
            // SAFETY: not NULL, so by FMI's contract (this function's
            // `# Safety`) a valid fmi2CallbackFunctions; two fields are copied.
            unsafe { ((*functions).logger, (*functions).component_environment) }
        };
        let log = |status: Status, m: &str| {
            if let Some(l) = logger {
                let m = CString::new(m.replace('\0', " ")).unwrap_or_default();
                let category = if status >= ERROR { c"logStatusError" } else { c"logStatusWarning" };
                // SAFETY: as in `Instance::log`.
                unsafe { l(environment, name.as_ptr(), status, category.as_ptr(), c"%s".as_ptr(), m.as_ptr()) };
            }
        };
        let report = |m: &str| log(ERROR, m);
        let _ = logging_on;
        if fmu_type != 0 && fmu_type != 1 {
            report("unknown FMU type");
            return std::ptr::null_mut();
        }
        let compiled = match cstr(resource_location)
            .ok_or_else(|| "no resource location".to_string())
            .and_then(|location| load(location, &|m| log(WARNING, m)))
        {
            Ok(c) => c,
            Err(e) => {
                report(&e);
                return std::ptr::null_mut();
            }
        };
        if cstr(fmu_guid) != Some(&guid(&compiled.to_json())) {
            report("the GUID does not match this FMU's model");
            return std::ptr::null_mut();
        }
        let vars = variables(&compiled);
        if fmu_type == 0 && !supports_model_exchange(&compiled, &vars) {
            report("this model cannot be exported for Model Exchange (a state is not a variable)");
            return std::ptr::null_mut();
        }
        let inst = Box::new(Instance {
            name: name.clone(),
            logger,
            environment,
            compiled,
            vars,
            parameters: Vec::new(),
            starts: Vec::new(),
            start: 0.0,
            stop: None,
            tolerance: None,
            session: None,
            current: Vec::new(),
            stage: Stage::Instantiated,
            me: fmu_type == 0,
            exchange: None,
            me_mode: MeMode::Event,
        });
        let p = Box::into_raw(inst) as *mut c_void;
        if let Ok(mut l) = LIVE.lock() {
            l.get_or_insert_with(HashSet::new).insert(p as usize);
        }
        p
    }));
    result.unwrap_or(std::ptr::null_mut())
}

#[no_mangle]
pub extern "C" fn fmi2FreeInstance(c: *mut c_void) {
    let removed = LIVE.lock().map(|mut l| l.as_mut().is_some_and(|s| s.remove(&(c as usize)))).unwrap_or(false);
    if removed {
        // SAFETY: from Box::into_raw in fmi2Instantiate, removed once.
        let _ = catch_unwind(AssertUnwindSafe(|| drop(unsafe { Box::from_raw(c as *mut Instance) })));
    }
}

#[no_mangle]
pub extern "C" fn fmi2SetDebugLogging(
    c: *mut c_void,
    _on: c_int,
    _n: usize,
    _categories: *const *const c_char,
) -> Status {
    with(c, |_| OK)
}

#[no_mangle]
pub extern "C" fn fmi2SetupExperiment(
    c: *mut c_void,
    tolerance_defined: c_int,
    tolerance: f64,
    start: f64,
    stop_defined: c_int,
    stop: f64,
) -> Status {
    with(c, |i| {
        if i.stage != Stage::Instantiated {
            return i.fail("fmi2SetupExperiment is only allowed before initialization");
        }
        if !start.is_finite() || (stop_defined != 0 && !stop.is_finite()) {
            return i
                .fail(&format!("fmi2SetupExperiment: the start time {start} and the stop time {stop} must be finite"));
        }
        i.start = start;
        i.stop = (stop_defined != 0).then_some(stop);
        i.tolerance = (tolerance_defined != 0 && tolerance > 0.0 && tolerance < 1.0).then_some(tolerance);
        OK
    })
}

#[no_mangle]
pub extern "C" fn fmi2EnterInitializationMode(c: *mut c_void) -> Status {
    with(c, |i| {
        if i.stage != Stage::Instantiated {
            return i.fail("fmi2EnterInitializationMode: not in the instantiated state");
        }
        i.stage = Stage::Initializing;
        OK
    })
}

#[no_mangle]
pub extern "C" fn fmi2ExitInitializationMode(c: *mut c_void) -> Status {
    with(c, |i| {
        if i.stage != Stage::Initializing {
            return i.fail("fmi2ExitInitializationMode: not in initialization mode");
        }
        let mut exp = i.compiled.experiment();
        exp.start = i.start;
        // Without a stop time the run is open-ended.
        exp.stop = i.stop.unwrap_or(f64::MAX / 4.0);
        exp.interval = (exp.stop - exp.start).min(1e300);
        if let Some(t) = i.tolerance {
            exp.solver.rtol = t;
        }
        exp.parameters = i.parameters.clone();
        exp.starts = i.starts.clone();
        if i.me {
            return match Exchange::new(&mut i.compiled.simulator(), &exp) {
                Ok(x) => {
                    i.exchange = Some(x);
                    // FMI 2: initialization ends in Event Mode.
                    i.me_mode = MeMode::Event;
                    i.stage = Stage::Stepping;
                    OK
                }
                Err(e) => {
                    i.stage = Stage::Failed;
                    i.fail(&format!("initialization failed: {e}"))
                }
            };
        }
        match i.compiled.simulator().start(&exp) {
            Ok(s) => {
                i.session = Some(s);
                i.refresh();
                i.stage = Stage::Stepping;
                OK
            }
            Err(f) => {
                i.stage = Stage::Failed;
                i.fail(&format!("initialization failed: {f}"))
            }
        }
    })
}

#[no_mangle]
pub extern "C" fn fmi2Terminate(c: *mut c_void) -> Status {
    with(c, |i| {
        i.stage = Stage::Terminated;
        OK
    })
}

#[no_mangle]
pub extern "C" fn fmi2Reset(c: *mut c_void) -> Status {
    with(c, |i| {
        i.session = None;
        i.exchange = None;
        i.parameters.clear();
        i.starts.clear();
        i.current.clear();
        i.stage = Stage::Instantiated;
        OK
    })
}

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
                let now = if self.me {
                    self.exchange.as_ref().and_then(|e| e.input(*id))
                } else {
                    self.session.as_ref().and_then(|s| s.input(*id))
                };
                now.ok_or_else(|| format!("`{}` has no value (the instance is not running)", var.name))
            }
            Kind::Variable(_, Some(s)) if before_init => {
                Ok(self.starts.iter().find(|(v, _)| *v == s.var).map_or(s.value, |v| v.1))
            }
            _ if self.me => {
                let ex = self
                    .exchange
                    .as_mut()
                    .ok_or_else(|| format!("`{}` has no value before initialization ends", var.name))?;
                let got = match &var.kind {
                    Kind::Derivative(k, _) => ex.derivatives()?.get(*k).copied(),
                    // The Exchange's values are in the recorded columns' order.
                    Kind::Variable(col, _) => ex.values()?.get(*col).copied(),
                    _ => None,
                };
                got.ok_or_else(|| format!("`{}` cannot be evaluated", var.name))
            }
            Kind::Variable(col, _) => self
                .current
                .get(*col)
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
            let fmt = vib_compiler::flatten::flat::fmt_num;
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
                if self.me {
                    self.exchange.as_mut().ok_or("not initialized")?.set_input(*id, x).map_err(String::from)
                } else {
                    self.session.as_mut().ok_or("not initialized")?.set_input(*id, x)?;
                    self.refresh();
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

#[no_mangle]
pub extern "C" fn fmi2DoStep(c: *mut c_void, current: f64, step: f64, _no_set_prior: c_int) -> Status {
    with(c, |i| {
        if i.stage != Stage::Stepping {
            return i.fail("fmi2DoStep: not initialized (or terminated)");
        }
        let Some(s) = &mut i.session else { return i.fail("fmi2DoStep: no simulation") };
        if !current.is_finite() || (current - s.time()).abs() > 1e-9 * (1.0 + current.abs()) {
            let t = s.time();
            return i.fail(&format!("fmi2DoStep: the communication point {current} is not the FMU's time {t}"));
        }
        if !(step > 0.0 && step.is_finite()) {
            return i.fail("fmi2DoStep: the step must be positive");
        }
        match s.advance_to(current + step) {
            Ok(()) => {
                i.refresh();
                OK
            }
            Err(e) => {
                i.refresh();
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
            let t = i.session.as_ref().map(|s| s.time()).unwrap_or(i.start);
            // SAFETY: checked non-NULL.
            unsafe { *value = t };
            return OK;
        }
        DISCARD
    })
}

// ------------------------------------------------------------ Model Exchange

fn me_only(i: &mut Instance, what: &str) -> Option<Status> {
    if !i.me {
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
    if i.me_mode != mode {
        let hint = match mode {
            MeMode::Event => "call fmi2EnterEventMode first",
            MeMode::Continuous => "call fmi2EnterContinuousTimeMode first",
        };
        return Some(i.fail(&format!("{what} is not allowed in {}; {hint}", i.me_mode.name())));
    }
    None
}

#[no_mangle]
pub extern "C" fn fmi2EnterEventMode(c: *mut c_void) -> Status {
    with(c, |i| {
        if let Some(s) = me_in(i, "fmi2EnterEventMode", MeMode::Continuous) {
            return s;
        }
        i.me_mode = MeMode::Event;
        OK
    })
}

#[no_mangle]
pub extern "C" fn fmi2EnterContinuousTimeMode(c: *mut c_void) -> Status {
    with(c, |i| {
        if let Some(s) = me_in(i, "fmi2EnterContinuousTimeMode", MeMode::Event) {
            return s;
        }
        i.me_mode = MeMode::Continuous;
        OK
    })
}

/// fmi2EventInfo.
#[repr(C)]
pub struct EventInfo {
    new_discrete_states_needed: c_int,
    terminate_simulation: c_int,
    nominals_changed: c_int,
    values_changed: c_int,
    next_event_time_defined: c_int,
    next_event_time: f64,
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
        // the importer calls again (event iteration). No discrete states,
        // the states do not jump, no time events announced.
        let changed = match i.exchange.as_mut().map(|x| x.event_update()) {
            Some(Ok(changed)) => changed,
            Some(Err(e)) => return i.fail(&format!("fmi2NewDiscreteStates: {e}")),
            None => return i.fail("fmi2NewDiscreteStates: not initialized"),
        };
        // SAFETY: checked non-NULL.
        unsafe {
            *info = EventInfo {
                new_discrete_states_needed: changed as c_int,
                terminate_simulation: 0,
                nominals_changed: 0,
                values_changed: 0,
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
        if !i.me {
            return i.fail("fmi2SetTime is a Model Exchange function");
        }
        // Before initialization the start time is fmi2SetupExperiment's.
        match i.exchange.as_mut().map(|x| x.set_time(t)) {
            Some(Err(e)) => i.fail(&format!("fmi2SetTime: {e}")),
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
        match i.exchange.as_mut().map(|ex| ex.set_states(states)) {
            Some(Ok(())) => OK,
            Some(Err(e)) => i.fail(&format!("fmi2SetContinuousStates: {e}")),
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
    get: fn(&mut Exchange) -> Result<&[f64], String>,
) -> Status {
    with(c, |i| {
        if let Some(s) = me_only(i, what) {
            return s;
        }
        let Some(ex) = i.exchange.as_mut() else { return i.fail(&format!("{what}: not initialized")) };
        let copied = get(ex).and_then(|v| {
            if n != v.len() || (n > 0 && out.is_null()) {
                return Err(format!("{n} values asked for, the model has {}", v.len()));
            }
            for (k, x) in v.iter().enumerate() {
                // SAFETY: n values, checked non-NULL.
                unsafe { *out.add(k) = *x };
            }
            Ok(())
        });
        match copied {
            Ok(()) => OK,
            Err(e) => i.fail(&format!("{what}: {e}")),
        }
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetDerivatives(c: *mut c_void, dx: *mut f64, n: usize) -> Status {
    copy_out(c, "fmi2GetDerivatives", dx, n, |x| x.derivatives().map_err(String::from))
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
    copy_out(c, "fmi2GetEventIndicators", z, n, |x| x.event_indicators().map_err(String::from))
}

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
    let mut ex = i.exchange.take().ok_or("not initialized")?;
    let result = directional_on(i, &mut ex, unknown, known, seeds);
    i.exchange = Some(ex);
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

macro_rules! unsupported {
    ($($name:ident($($arg:ident: $ty:ty),*)),* $(,)?) => {
        $(
            /// Not supported by vibc's FMUs yet: fmi2Error, with a message.
            #[no_mangle]
            pub extern "C" fn $name(c: *mut c_void, $($arg: $ty),*) -> Status {
                $(let _ = $arg;)*
                with(c, |i| i.fail(concat!(stringify!($name), " is not supported by this FMU")))
            }
        )*
    };
}

unsupported!(
    fmi2GetString(vr: *const u32, n: usize, v: *mut *const c_char),
    fmi2SetString(vr: *const u32, n: usize, v: *const *const c_char),
    fmi2GetFMUstate(s: *mut *mut c_void),
    fmi2SetFMUstate(s: *mut c_void),
    fmi2FreeFMUstate(s: *mut *mut c_void),
    fmi2SerializedFMUstateSize(s: *mut c_void, size: *mut usize),
    fmi2SerializeFMUstate(s: *mut c_void, bytes: *mut c_char, size: usize),
    fmi2DeSerializeFMUstate(bytes: *const c_char, size: usize, s: *mut *mut c_void),
    fmi2SetRealInputDerivatives(vr: *const u32, n: usize, order: *const c_int, v: *const f64),
    fmi2GetRealOutputDerivatives(vr: *const u32, n: usize, order: *const c_int, v: *mut f64),
    fmi2CancelStep(),
    fmi2GetStatus(kind: c_int, v: *mut c_int),
    fmi2GetIntegerStatus(kind: c_int, v: *mut c_int),
    fmi2GetBooleanStatus(kind: c_int, v: *mut c_int),
    fmi2GetStringStatus(kind: c_int, v: *mut *const c_char),
);

#[cfg(test)]
mod tests {
    use super::*;
    use vib_runtime::parameters::StartRole;

    /// Resource locations as importers pass them: file:///, file:/ and
    /// percent-encoded paths.
    #[test]
    fn resource_locations_are_decoded() {
        let quiet = |m: &str| panic!("unexpected warning: {m}");
        assert_eq!(percent_decode("/tmp/a%20b/resources"), (b"/tmp/a b/resources".to_vec(), false));
        assert_eq!(percent_decode("/x%2"), (b"/x%2".to_vec(), true), "a truncated escape stays as it is");
        assert_eq!(
            percent_decode("/%a\u{e9}/%C3%A9"),
            ("/%a\u{e9}/\u{e9}".as_bytes().to_vec(), true),
            "`%a` before a non-ASCII character"
        );
        assert_eq!(percent_decode("/%FF"), (vec![b'/', 0xff], false), "an escape for a byte that is not UTF-8");
        for location in
            ["file:///nonexistent/resources", "file:/nonexistent/resources", "file://localhost/nonexistent/resources"]
        {
            let error = load(location, &quiet).err().unwrap();
            assert!(error.starts_with("cannot read /nonexistent/resources/model.json"), "{location}: {error}");
        }
        assert_eq!(WARNING, 1);
    }

    thread_local! {
        static MESSAGES: std::cell::RefCell<Vec<String>> = const { std::cell::RefCell::new(Vec::new()) };
    }

    /// A logger for the tests. FMI's logger is variadic, which stable Rust
    /// cannot define; this one takes the one argument vibc ever passes (the
    /// message for the "%s" format), which the x86-64 and AArch64 calling
    /// conventions pass exactly as for a variadic call.
    unsafe extern "C" fn record(
        _env: *mut c_void,
        _name: *const c_char,
        status: Status,
        _cat: *const c_char,
        _fmt: *const c_char,
        message: *const c_char,
    ) {
        // SAFETY: vibc calls the logger only with the "%s" format and a
        // message from `CString::as_ptr`, live through the call.
        let m = unsafe { CStr::from_ptr(message) }.to_string_lossy().into_owned();
        MESSAGES.with(|v| v.borrow_mut().push(format!("{status}: {m}")));
    }

    fn last_message() -> String {
        MESSAGES.with(|v| v.borrow().last().cloned().unwrap_or_default())
    }

    // The fmi2 calls the tests make, as safe functions: each passes
    // pointers to its own arguments, which live through the call. The
    // instance pointer needs no promise: `with` looks it up before use.

    fn get_real(c: *mut c_void, vr: u32, value: &mut f64) -> Status {
        // SAFETY: n = 1: one value reference and one writable double.
        unsafe { fmi2GetReal(c, &vr, 1, value) }
    }

    fn set_real(c: *mut c_void, vr: u32, value: f64) -> Status {
        // SAFETY: n = 1: one value reference and one double.
        unsafe { fmi2SetReal(c, &vr, 1, &value) }
    }

    fn get_integer(c: *mut c_void, vr: u32, value: &mut c_int) -> Status {
        // SAFETY: n = 1: one value reference and one writable int.
        unsafe { fmi2GetInteger(c, &vr, 1, value) }
    }

    fn set_integer(c: *mut c_void, vr: u32, value: c_int) -> Status {
        // SAFETY: n = 1: one value reference and one int.
        unsafe { fmi2SetInteger(c, &vr, 1, &value) }
    }

    fn get_boolean(c: *mut c_void, vr: u32, value: &mut c_int) -> Status {
        // SAFETY: n = 1: one value reference and one writable fmi2Boolean.
        unsafe { fmi2GetBoolean(c, &vr, 1, value) }
    }

    fn set_boolean(c: *mut c_void, vr: u32, value: c_int) -> Status {
        // SAFETY: n = 1: one value reference and one fmi2Boolean.
        unsafe { fmi2SetBoolean(c, &vr, 1, &value) }
    }

    fn set_states(c: *mut c_void, x: &[f64]) -> Status {
        // SAFETY: the slice's pointer with its own length.
        unsafe { fmi2SetContinuousStates(c, x.as_ptr(), x.len()) }
    }

    fn new_discrete_states(c: *mut c_void, info: &mut EventInfo) -> Status {
        // SAFETY: a writable fmi2EventInfo.
        unsafe { fmi2NewDiscreteStates(c, info) }
    }

    fn completed_step(c: *mut c_void, enter: &mut c_int, terminate: &mut c_int) -> Status {
        // SAFETY: two writable flags.
        unsafe { fmi2CompletedIntegratorStep(c, 1, enter, terminate) }
    }

    /// A model written to a resources folder of its own, the GUID and
    /// resource location an importer would pass, and callbacks with the
    /// recording logger.
    struct Unpacked {
        dir: std::path::PathBuf,
        compiled: Compiled,
        guid: CString,
        location: CString,
        callbacks: CallbackFunctions,
    }

    impl Unpacked {
        fn new(tag: &str, src: &str) -> Unpacked {
            let dir = std::env::temp_dir().join(format!("vib-fmu-{tag}-{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let compiled = Compiled::from_source(&format!("{tag}.vib"), src).unwrap();
            std::fs::write(dir.join("model.json"), compiled.to_json()).unwrap();
            let guid = CString::new(guid(&compiled.to_json())).unwrap();
            let location = CString::new(format!("file://{}", dir.display())).unwrap();
            // SAFETY: the signature differs only in the variadic tail; see `record`.
            let logger: Logger = unsafe {
                std::mem::transmute(
                    record
                        as unsafe extern "C" fn(
                            *mut c_void,
                            *const c_char,
                            Status,
                            *const c_char,
                            *const c_char,
                            *const c_char,
                        ),
                )
            };
            let callbacks = CallbackFunctions {
                logger: Some(logger),
                allocate_memory: None,
                free_memory: None,
                step_finished: None,
                component_environment: std::ptr::null_mut(),
            };
            Unpacked { dir, compiled, guid, location, callbacks }
        }

        /// A Co-Simulation (`fmu_type` 1) or Model Exchange (0) instance.
        fn instantiate(&self, fmu_type: c_int) -> *mut c_void {
            // SAFETY: valid strings and callbacks that outlive the instance.
            unsafe {
                fmi2Instantiate(
                    c"unit".as_ptr(),
                    fmu_type,
                    self.guid.as_ptr(),
                    self.location.as_ptr(),
                    &self.callbacks,
                    0,
                    0,
                )
            }
        }

        fn vr(&self, name: &str) -> u32 {
            variables(&self.compiled)
                .iter()
                .position(|v| v.name == name)
                .unwrap_or_else(|| panic!("no FMU variable {name}")) as u32
        }
    }

    impl Drop for Unpacked {
        fn drop(&mut self) {
            std::fs::remove_dir_all(&self.dir).ok();
        }
    }

    /// A resource location with a bad escape (`%a` before a non-ASCII
    /// character) is read with the `%` as written, and the importer is told
    /// so through the logger, then why the model could not be read; a
    /// percent-encoded byte that is not UTF-8 names its directory exactly.
    #[test]
    fn odd_resource_locations_are_logged() {
        let fmu =
            Unpacked::new("escapes", "model E\n  Real x(start = 1, fixed = true);\nequation\n  der(x) = -x;\nend E;\n");
        let location = CString::new(format!("{}/%a\u{e9}", fmu.location.to_str().unwrap())).unwrap();
        // SAFETY: valid strings and callbacks.
        let c =
            unsafe { fmi2Instantiate(c"unit".as_ptr(), 1, fmu.guid.as_ptr(), location.as_ptr(), &fmu.callbacks, 0, 0) };
        assert!(c.is_null(), "there is no such directory");
        let messages = MESSAGES.with(|v| v.borrow().clone());
        let n = messages.len();
        assert!(n >= 2, "{messages:?}");
        assert!(
            messages[n - 2].starts_with("1: the resource location")
                && messages[n - 2].contains("not followed by two hexadecimal digits"),
            "{messages:?}"
        );
        assert!(
            messages[n - 1].starts_with("3: cannot read") && messages[n - 1].contains("/%a\u{e9}/model.json"),
            "{messages:?}"
        );
        // A directory whose name is the byte 0xFF (not UTF-8), percent-encoded.
        let odd = {
            use std::os::unix::ffi::OsStrExt;
            fmu.dir.join(std::ffi::OsStr::from_bytes(b"\xff"))
        };
        std::fs::create_dir_all(&odd).unwrap();
        std::fs::write(odd.join("model.json"), fmu.compiled.to_json()).unwrap();
        let location = CString::new(format!("{}/%FF", fmu.location.to_str().unwrap())).unwrap();
        // SAFETY: as above.
        let c =
            unsafe { fmi2Instantiate(c"unit".as_ptr(), 1, fmu.guid.as_ptr(), location.as_ptr(), &fmu.callbacks, 0, 0) };
        assert!(!c.is_null(), "{}", last_message());
        fmi2FreeInstance(c);
    }

    /// Bad calls return fmi2Error with a message through the logger:
    /// unknown value references, setting computed variables, calls in the
    /// wrong state, a wrong GUID, a model that fails to initialize.
    #[test]
    fn bad_calls_are_errors_with_messages() {
        let src = "model Bad\n  parameter Real a = 1;\n  Real x(start = 1, fixed = true);\n  Real y = 2*x;\nequation\n  der(x) = -x/a;\nend Bad;\n";
        let fmu = Unpacked::new("bad", src);
        // SAFETY: valid strings and callbacks.
        let wrong = unsafe {
            fmi2Instantiate(c"unit".as_ptr(), 1, c"{nope}".as_ptr(), fmu.location.as_ptr(), &fmu.callbacks, 0, 0)
        };
        assert!(wrong.is_null());
        assert!(last_message().contains("GUID does not match"), "{}", last_message());
        let c = fmu.instantiate(1);
        assert!(!c.is_null());
        assert_eq!(fmi2DoStep(c, 0.0, 0.1, 0), ERROR);
        assert!(last_message().contains("not initialized"));
        let mut v = 0.0;
        assert_eq!(get_real(c, 999, &mut v), ERROR);
        assert!(last_message().contains("unknown value reference 999"));
        let (x, y, a) = (fmu.vr("x"), fmu.vr("y"), fmu.vr("a"));
        assert_eq!(set_real(c, y, 2.0), ERROR);
        assert!(last_message().contains("`y` is computed by the model"), "{}", last_message());
        assert_eq!(set_real(c, x, f64::NAN), ERROR);
        assert!(last_message().contains("not finite"), "{}", last_message());
        // a = 0 makes der(x) = −x/0: initialization fails, with a reason.
        assert_eq!(set_real(c, a, 0.0), OK);
        assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 1, 1.0), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), ERROR);
        assert!(last_message().contains("initialization failed"), "{}", last_message());
        assert_eq!(fmi2DoStep(c, 0.0, 0.1, 0), ERROR);
        // Reset, a good value, and it runs: x(1) = e^−1 with a = 1.
        assert_eq!(fmi2Reset(c), OK);
        assert_eq!(fmi2SetupExperiment(c, 1, 1e-9, 0.0, 1, 1.0), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), OK);
        assert_eq!(set_real(c, a, 5.0), ERROR, "a fixed parameter after initialization");
        assert_eq!(fmi2DoStep(c, 0.0, 1.0, 0), OK);
        assert_eq!(get_real(c, x, &mut v), OK);
        assert!((v - (-1.0f64).exp()).abs() < 1e-6, "{v}");
        assert_eq!(fmi2DoStep(c, 0.5, 0.1, 0), ERROR, "a communication point that is not the FMU's time");
        assert_eq!(set_real(c, x, 2.0), ERROR, "a start value after initialization");
        assert!(last_message().contains("before initialization ends"), "{}", last_message());
        assert_eq!(fmi2SetTime(c, 0.0), ERROR, "a Model Exchange call on a Co-Simulation instance");
        fmi2FreeInstance(c);
        assert_eq!(fmi2DoStep(c, 1.0, 0.1, 0), ERROR, "a freed instance");
    }

    /// fmi2SetReal checks a parameter's bounds at once (fmi2Error, E0308
    /// in the log), and the model description carries `min`, `max` and
    /// `nominal`; the nominals are the Model Exchange states' nominals.
    #[test]
    fn bounds_and_nominals() {
        let src = "model Bounded\n  parameter Real a(min = 0.5, max = 4) = 1;\n  Real x(start = 1, fixed = true, nominal = 1e-3);\nequation\n  der(x) = -x/a;\nend Bounded;\n";
        let fmu = Unpacked::new("bounded", src);
        let xml = model_description(&fmu.compiled, "Bounded", "{g}", true, true);
        assert!(xml.contains(r#"<Real start="1.0" min="0.5" max="4.0"/>"#), "{xml}");
        assert!(xml.contains(r#"nominal="0.001""#), "{xml}");
        let c = fmu.instantiate(1);
        let a = fmu.vr("a");
        assert_eq!(set_real(c, a, 0.1), ERROR);
        assert!(last_message().contains("E0308: `a` = 0.1 violates min = 0.5"), "{}", last_message());
        assert_eq!(set_real(c, a, 5.0), ERROR);
        assert!(last_message().contains("violates max = 4"), "{}", last_message());
        assert_eq!(set_real(c, a, 2.0), OK);
        // Times IDA cannot step through (a random call sequence once hung in
        // IDA's root finding at t = 4.5e307) are errors, not hangs.
        assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 1, f64::INFINITY), ERROR);
        assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 1, 4.4942328371557893e307), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), ERROR);
        assert!(last_message().contains("within ±1e100 s"), "{}", last_message());
        assert_eq!(fmi2Reset(c), OK);
        assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 1, 1.0), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), OK);
        assert_eq!(fmi2DoStep(c, f64::INFINITY, 1e300, 1), ERROR);
        assert_eq!(fmi2DoStep(c, 0.0, 0.5, 1), OK);
        fmi2FreeInstance(c);
        let me = fmu.instantiate(0);
        assert_eq!(fmi2SetupExperiment(me, 0, 0.0, 0.0, 1, 1.0), OK);
        assert_eq!(fmi2EnterInitializationMode(me), OK);
        assert_eq!(fmi2ExitInitializationMode(me), OK);
        let mut nominal = 0.0;
        assert_eq!(fmi2GetNominalsOfContinuousStates(me, &mut nominal, 1), OK);
        assert_eq!(nominal, 1e-3);
        fmi2FreeInstance(me);
    }

    /// Integer and Boolean parameters and variables through fmi2Get/Set
    /// Integer/Boolean, a structural parameter as a calculated parameter, a
    /// constant, and a start value set before initialization: with gain =
    /// 3 and x(0) = 2, x = 2 e^(−3t); `late` = time > 0.5, `count` = n once
    /// late. Types are checked.
    #[test]
    fn integers_booleans_and_start_values() {
        let src = "model B\n  parameter Integer n = 3;\n  parameter Boolean on = true;\n  parameter Integer gain = 2;\n  parameter Integer m = 2;\n  constant Real g = 9.81;\n  Boolean late = time > 0.5;\n  Integer count = if late then n else 0;\n  Real x(start = 1, fixed = true);\n  Real y[m];\nequation\n  der(x) = if on then -gain*x else 0;\n  for i in 1:m loop\n    y[i] = i*x;\n  end for;\nend B;\n";
        let fmu = Unpacked::new("types", src);
        let kinds: Vec<(String, ScalarType, Kind)> =
            variables(&fmu.compiled).into_iter().map(|v| (v.name, v.ty, v.kind)).collect();
        let kind = |name: &str| kinds.iter().find(|k| k.0 == name).map(|k| (k.1, k.2.clone())).unwrap();
        assert_eq!(kind("m"), (ScalarType::Integer, Kind::Calculated(2.0)), "m sizes y: structural");
        assert_eq!(kind("g"), (ScalarType::Real, Kind::Constant(9.81)));
        assert!(matches!(kind("n"), (ScalarType::Integer, Kind::Parameter(_, 3.0))));
        assert!(matches!(kind("on"), (ScalarType::Boolean, Kind::Parameter(_, 1.0))));
        assert!(matches!(kind("late"), (ScalarType::Boolean, Kind::Variable(_, None))));
        assert!(matches!(
            kind("x"),
            (ScalarType::Real, Kind::Variable(_, Some(Start { value: 1.0, role: StartRole::Initial, .. })))
        ));
        let c = fmu.instantiate(1);
        let (n, on, gain, m, g, late, count, x) =
            ["n", "on", "gain", "m", "g", "late", "count", "x"].map(|v| fmu.vr(v)).into();
        let (mut i, mut b, mut r) = (0, 0, 0.0);
        assert_eq!(get_integer(c, n, &mut i), OK);
        assert_eq!(i, 3);
        assert_eq!(get_real(c, x, &mut r), OK, "a start value before initialization");
        assert_eq!(r, 1.0);
        assert_eq!(set_integer(c, gain, 3), OK);
        assert_eq!(set_boolean(c, on, 1), OK);
        assert_eq!(set_real(c, x, 2.0), OK);
        assert_eq!(get_real(c, x, &mut r), OK);
        assert_eq!(r, 2.0, "the start value set");
        assert_eq!(get_real(c, late, &mut r), ERROR);
        assert!(
            last_message().contains("`late` (value reference") && last_message().contains("is a Boolean, not a Real"),
            "{}",
            last_message()
        );
        assert_eq!(set_integer(c, m, 4), ERROR);
        assert!(last_message().contains("structural parameter"), "{}", last_message());
        assert_eq!(set_real(c, g, 1.0), ERROR);
        assert!(last_message().contains("`g` is a constant"), "{}", last_message());
        assert_eq!(fmi2SetupExperiment(c, 1, 1e-9, 0.0, 1, 1.0), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), OK);
        assert_eq!(fmi2DoStep(c, 0.0, 0.25, 0), OK);
        assert_eq!(get_boolean(c, late, &mut b), OK);
        assert_eq!(get_integer(c, count, &mut i), OK);
        assert_eq!((b, i), (0, 0), "t = 0.25: not late yet");
        assert_eq!(fmi2DoStep(c, 0.25, 0.75, 0), OK);
        assert_eq!(get_boolean(c, late, &mut b), OK);
        assert_eq!(get_integer(c, count, &mut i), OK);
        assert_eq!((b, i), (1, 3), "t = 1: late, count = n");
        assert_eq!(get_real(c, x, &mut r), OK);
        assert!((r - 2.0 * (-3.0f64).exp()).abs() < 1e-6, "x(1) = 2 e^-3, got {r}");
        assert_eq!(get_integer(c, m, &mut i), OK);
        assert_eq!(i, 2);
        let xml = model_description(&fmu.compiled, "B", "{g}", true, true);
        for line in [
            r#"name="m" valueReference="#,
            r#"causality="calculatedParameter" variability="fixed" initial="calculated""#,
            r#"<Integer start="3"/>"#,
            r#"<Boolean start="true"/>"#,
            r#"causality="local" variability="constant" initial="exact""#,
            r#"causality="local" variability="discrete">"#,
            r#"<Real start="1.0"/>"#,
        ] {
            assert!(xml.contains(line), "{line} in\n{xml}");
        }
        fmi2FreeInstance(c);
    }

    /// Model Exchange through the fmi2 calls, as an importer makes them:
    /// `der(x) = if x > 0.5 then -r else r`. The relation holds between
    /// events while its indicator changes sign; fmi2NewDiscreteStates
    /// switches it and asks to be called again, until nothing changes.
    /// The description's numberOfEventIndicators is what the library gives.
    #[test]
    fn model_exchange_holds_relations_until_an_event() {
        let src = "model Held\n  parameter Real r = 1;\n  Real x(start = 0, fixed = true);\n  Real y;\nequation\n  der(x) = if x > 0.5 then -r else r;\n  y = 2*der(x);\nend Held;\n";
        let fmu = Unpacked::new("me", src);
        let compiled = &fmu.compiled;
        let xml = model_description(compiled, "Held", "{g}", true, false);
        assert!(xml.contains("numberOfEventIndicators=\"1\""), "{xml}");
        let c = fmu.instantiate(0);
        assert!(!c.is_null());
        let vars = variables(compiled);
        let vr = |name: &str| vars.iter().position(|v| v.name == name).unwrap() as u32;
        assert_eq!(set_real(c, vr("r"), 2.0), OK);
        assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), OK);
        let mut info = EventInfo {
            new_discrete_states_needed: 1,
            terminate_simulation: 1,
            nominals_changed: 1,
            values_changed: 1,
            next_event_time_defined: 1,
            next_event_time: 0.0,
        };
        assert_eq!(new_discrete_states(c, &mut info), OK);
        assert_eq!(
            (info.new_discrete_states_needed, info.values_changed, info.terminate_simulation),
            (0, 0, 0),
            "consistent at the start"
        );
        assert_eq!(fmi2EnterContinuousTimeMode(c), OK);
        let (mut dx, mut z, mut v) = (0.0, 0.0, 0.0);
        assert_eq!(fmi2GetDerivatives(c, &mut dx, 1), OK);
        assert_eq!(dx, 2.0, "r = 2 from fmi2SetReal");
        // The importer integrates past x = 0.5 (x = 0.6 at t = 0.3).
        assert_eq!(fmi2SetTime(c, 0.3), OK);
        assert_eq!(set_states(c, &[0.6]), OK);
        let (mut enter, mut terminate) = (1, 1);
        assert_eq!(completed_step(c, &mut enter, &mut terminate), OK);
        assert_eq!((enter, terminate), (0, 0));
        assert_eq!(fmi2GetDerivatives(c, &mut dx, 1), OK);
        assert_eq!(dx, 2.0, "held until the event");
        assert_eq!(get_real(c, vr("y"), &mut v), OK);
        assert_eq!(v, 4.0);
        assert_eq!(fmi2GetEventIndicators(c, &mut z, 1), OK);
        assert!((z - 0.1).abs() < 1e-15, "x − 0.5 has changed sign: {z}");
        assert_eq!(fmi2GetEventIndicators(c, &mut z, 2), ERROR, "as many indicators as the description says");
        assert!(last_message().contains("2 values asked for, the model has 1"), "{}", last_message());
        // FMI's state machine: an event iteration only in Event Mode, an
        // integrator step and new states only in Continuous-Time Mode.
        assert_eq!(new_discrete_states(c, &mut info), ERROR);
        assert!(
            last_message().contains("not allowed in Continuous-Time Mode; call fmi2EnterEventMode first"),
            "{}",
            last_message()
        );
        assert_eq!(fmi2EnterContinuousTimeMode(c), ERROR, "already there");
        assert_eq!(fmi2EnterEventMode(c), OK);
        assert_eq!(completed_step(c, &mut enter, &mut terminate), ERROR);
        assert!(
            last_message().contains("not allowed in Event Mode; call fmi2EnterContinuousTimeMode first"),
            "{}",
            last_message()
        );
        assert_eq!(set_states(c, &[0.6]), ERROR);
        assert_eq!(fmi2EnterEventMode(c), ERROR, "already there");
        assert_eq!(new_discrete_states(c, &mut info), OK);
        assert_eq!(info.new_discrete_states_needed, 1, "the relation switched: iterate");
        assert_eq!(new_discrete_states(c, &mut info), OK);
        assert_eq!(info.new_discrete_states_needed, 0, "nothing more to switch");
        assert_eq!(fmi2EnterContinuousTimeMode(c), OK);
        assert_eq!(fmi2GetDerivatives(c, &mut dx, 1), OK);
        assert_eq!(dx, -2.0);
        assert_eq!(get_real(c, vr("der(x)"), &mut v), OK);
        assert_eq!(v, -2.0);
        assert_eq!(set_states(c, &[0.1, 0.2]), ERROR);
        assert!(last_message().contains("2 states given, the model has 1"), "{}", last_message());
        assert_eq!(set_states(c, &[f64::NAN]), ERROR);
        assert!(last_message().contains("`x` is given as NaN"), "{}", last_message());
        fmi2FreeInstance(c);
    }

    /// m x'' + d x' + c x = F from rest (m = 1, d = 10, c = 100): the step
    /// response (F/c)(1 − e^(−5t)(cos ω_d t + sin ω_d t/√3)), ω_d = 5√3.
    fn step_response(force: f64, t: f64) -> f64 {
        let wd = 5.0 * 3f64.sqrt();
        if t <= 0.0 {
            0.0
        } else {
            force / 100.0 * (1.0 - (-5.0 * t).exp() * ((wd * t).cos() + (wd * t).sin() / 3f64.sqrt()))
        }
    }

    /// A top-level input set by the master between steps (Co-Simulation)
    /// or at any time (Model Exchange), and a top-level output: the force
    /// is 1 N (its start value) until t = 1 and 3 N after, so y is a 1 N
    /// step at 0 plus a 2 N step at 1. The model description gives the
    /// input and output causalities and lists the output.
    #[test]
    fn inputs_and_outputs() {
        let fmu = Unpacked::new("driven", include_str!("../../tests/models/driven.vib"));
        let xml = model_description(&fmu.compiled, "Driven", "{g}", true, true);
        let (u, y) = (fmu.vr("u"), fmu.vr("y"));
        for line in [
            format!(
                r#"name="u" valueReference="{u}" causality="input" variability="continuous" description="the driving force">"#
            ),
            r#"<Real start="1.0" unit="N"/>"#.to_string(),
            format!(r#"name="y" valueReference="{y}" causality="output" variability="continuous""#),
            format!("<Outputs>\n      <Unknown index=\"{}\"/>\n    </Outputs>", y + 1),
        ] {
            assert!(xml.contains(&line), "{line} in\n{xml}");
        }
        let c = fmu.instantiate(1);
        let (mut r, mut t) = (0.0, 0.0);
        assert_eq!(get_real(c, u, &mut r), OK);
        assert_eq!(r, 1.0, "the input's start value");
        assert_eq!(fmi2SetupExperiment(c, 1, 1e-9, 0.0, 1, 2.0), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), OK);
        for i in 0..20 {
            if i == 10 {
                assert_eq!(set_real(c, u, 3.0), OK);
            }
            assert_eq!(fmi2DoStep(c, t, 0.1, 1), OK);
            t = 0.1 * (i + 1) as f64;
            assert_eq!(get_real(c, y, &mut r), OK);
            let exact = step_response(1.0, t) + step_response(2.0, t - 1.0);
            assert!((r - exact).abs() < 1e-7, "y({t}) = {r} against {exact}");
        }
        assert_eq!(get_real(c, u, &mut r), OK);
        assert_eq!(r, 3.0);
        assert_eq!(set_real(c, y, 1.0), ERROR, "an output is computed");
        fmi2FreeInstance(c);
        // Model Exchange: the derivative of v follows the input at once.
        let c = fmu.instantiate(0);
        assert_eq!(set_real(c, u, 2.0), OK, "before initialization: its start value");
        assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), OK);
        let v = fmu.vr("mass.v");
        let dv =
            variables(&fmu.compiled).iter().position(|x| matches!(x.kind, Kind::Derivative(_, s) if s == v)).unwrap()
                as u32;
        for (force, expected) in [(None, 2.0), (Some(-4.0), -4.0)] {
            if let Some(f) = force {
                assert_eq!(set_real(c, u, f), OK);
            }
            assert_eq!(get_real(c, dv, &mut r), OK);
            assert_eq!(r, expected, "a = u at rest");
        }
        fmi2FreeInstance(c);
    }

    /// One fmi2 call of a random sequence: which, and its numbers.
    #[derive(Clone, Debug)]
    enum Call {
        Setup(f64, f64),
        EnterInit,
        ExitInit,
        DoStep(f64, f64),
        SetReal(u32, f64),
        GetReal(u32),
        SetInteger(u32, i32),
        GetBoolean(u32),
        SetTime(f64),
        SetStates(Vec<f64>),
        Derivatives(usize),
        Indicators(usize),
        NewDiscreteStates,
        Completed,
        Terminate,
        Reset,
    }

    fn call() -> impl proptest::strategy::Strategy<Value = Call> {
        use proptest::prelude::*;
        let number =
            prop_oneof![-10.0..10.0f64, Just(0.0), Just(f64::NAN), Just(f64::INFINITY), Just(1e300), Just(-1e-300)];
        prop_oneof![
            (number.clone(), number.clone()).prop_map(|(a, b)| Call::Setup(a, b)),
            Just(Call::EnterInit),
            Just(Call::ExitInit),
            (number.clone(), number.clone()).prop_map(|(a, b)| Call::DoStep(a, b)),
            (0..40u32, number.clone()).prop_map(|(r, x)| Call::SetReal(r, x)),
            (0..40u32).prop_map(Call::GetReal),
            (0..40u32, any::<i32>()).prop_map(|(r, x)| Call::SetInteger(r, x)),
            (0..40u32).prop_map(Call::GetBoolean),
            number.clone().prop_map(Call::SetTime),
            proptest::collection::vec(number, 0..4).prop_map(Call::SetStates),
            (0..4usize).prop_map(Call::Derivatives),
            (0..4usize).prop_map(Call::Indicators),
            Just(Call::NewDiscreteStates),
            Just(Call::Completed),
            Just(Call::Terminate),
            Just(Call::Reset),
        ]
    }

    /// Any sequence of fmi2 calls, in any state, with any numbers (NaN,
    /// huge, out-of-range value references, wrong sizes), on Model Exchange
    /// and Co-Simulation instances of models with an event, an input, and
    /// Integer/Boolean variables, returns a status — never fmi2Fatal, which
    /// is what a panic inside the library becomes.
    #[test]
    fn random_call_sequences_never_panic() {
        use proptest::prelude::*;
        let models = [
            Unpacked::new("fuzz-step", "model S\n  Real x(start = 0, fixed = true);\n  Blocks.Step step(height = 2, startTime = 0.35);\n  Boolean on = x > 0.5;\n  Integer n = if on then 2 else 1;\nequation\n  der(x) = -x + step.y;\nend S;\n"),
            Unpacked::new("fuzz-driven", include_str!("../../tests/models/driven.vib")),
        ];
        let config = ProptestConfig { cases: 96, failure_persistence: None, ..ProptestConfig::default() };
        proptest!(config, |(model in 0..2usize, fmu_type in 0..2i32, initialized in any::<bool>(), calls in proptest::collection::vec(call(), 1..25))| {
            let c = models[model].instantiate(fmu_type);
            prop_assert!(!c.is_null());
            // Half the sequences start from an initialized instance, where
            // most of the functions do their work.
            let start = [Call::Setup(0.0, 1.0), Call::EnterInit, Call::ExitInit];
            let calls: Vec<Call> = if initialized { start.into_iter().chain(calls).collect() } else { calls };
            for k in &calls {
                let (mut r, mut i, mut info) = (0.0, 0, EventInfo { new_discrete_states_needed: 0, terminate_simulation: 0, nominals_changed: 0, values_changed: 0, next_event_time_defined: 0, next_event_time: 0.0 });
                let mut buf = vec![0.0; 4];
                let (mut enter, mut stop) = (0, 0);
                // SAFETY: every pointer is to a live local of the right size
                // (the lengths passed are those of `buf`'s prefix).
                let status = unsafe {
                    match k {
                        Call::Setup(a, b) => fmi2SetupExperiment(c, 1, 1e-6, *a, 1, *b),
                        Call::EnterInit => fmi2EnterInitializationMode(c),
                        Call::ExitInit => fmi2ExitInitializationMode(c),
                        Call::DoStep(t, h) => fmi2DoStep(c, *t, *h, 1),
                        Call::SetReal(vr, x) => fmi2SetReal(c, vr, 1, x),
                        Call::GetReal(vr) => fmi2GetReal(c, vr, 1, &mut r),
                        Call::SetInteger(vr, x) => fmi2SetInteger(c, vr, 1, x),
                        Call::GetBoolean(vr) => fmi2GetBoolean(c, vr, 1, &mut i),
                        Call::SetTime(t) => fmi2SetTime(c, *t),
                        Call::SetStates(x) => fmi2SetContinuousStates(c, x.as_ptr(), x.len()),
                        Call::Derivatives(n) => fmi2GetDerivatives(c, buf.as_mut_ptr(), *n),
                        Call::Indicators(n) => fmi2GetEventIndicators(c, buf.as_mut_ptr(), *n),
                        Call::NewDiscreteStates => fmi2NewDiscreteStates(c, &mut info),
                        Call::Completed => fmi2CompletedIntegratorStep(c, 1, &mut enter, &mut stop),
                        Call::Terminate => fmi2Terminate(c),
                        Call::Reset => fmi2Reset(c),
                    }
                };
                prop_assert!(matches!(status, OK | WARNING | DISCARD | ERROR), "{k:?} gave {status} after {calls:?}: {}", last_message());
            }
            fmi2FreeInstance(c);
        });
    }

    /// Directional derivatives in Model Exchange. Example 1 (m x'' + c x' +
    /// k x = F): ∂(x′, v′)/∂x = (0, −k/m) and ∂(x′, v′)/∂v = (1, −c/m),
    /// analytic; the spring-damper's force k s + d v, an observed variable,
    /// has ∂/∂s = k (by central differences). The driven mass: ∂v′/∂u =
    /// 1/m, with respect to its input. A parameter is no known.
    #[test]
    fn directional_derivatives() {
        let fmu = Unpacked::new("dd", include_str!("../../examples/spring_mass_damper.vib"));
        assert!(model_description(&fmu.compiled, "DD", "{g}", true, false)
            .contains(r#"providesDirectionalDerivative="true""#));
        let c = fmu.instantiate(0);
        assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), OK);
        let vars = variables(&fmu.compiled);
        let der = |state: &str| {
            vars.iter().position(|v| matches!(v.kind, Kind::Derivative(_, s) if s == fmu.vr(state))).unwrap() as u32
        };
        let unknowns = [der("mass.s"), der("mass.v")];
        let (m, cd, k) = (10.0, 100.0, 1000.0);
        let mut out = [0.0; 2];
        for (known, expected) in [("mass.s", [0.0, -k / m]), ("mass.v", [1.0, -cd / m])] {
            assert_eq!(
                // SAFETY: two unknowns in and out, one known and its seed.
                unsafe {
                    fmi2GetDirectionalDerivative(c, unknowns.as_ptr(), 2, &fmu.vr(known), 1, &1.0, out.as_mut_ptr())
                },
                OK,
                "{}",
                last_message()
            );
            assert!(
                (out[0] - expected[0]).abs() < 1e-12 && (out[1] - expected[1]).abs() < 1e-12,
                "∂/∂{known}: {out:?} against {expected:?}"
            );
        }
        let mut f = 0.0;
        assert_eq!(
            // SAFETY: one unknown, one known, one seed, one writable double.
            unsafe {
                fmi2GetDirectionalDerivative(c, &fmu.vr("springDamper.f"), 1, &fmu.vr("mass.s"), 1, &2.0, &mut f)
            },
            OK,
            "{}",
            last_message()
        );
        assert!((f - 2.0 * k).abs() < 1e-5 * k, "∂f/∂s along 2: {f} against {}", 2.0 * k);
        assert_eq!(
            // SAFETY: two unknowns in and out, one known and its seed.
            unsafe {
                fmi2GetDirectionalDerivative(
                    c,
                    unknowns.as_ptr(),
                    2,
                    &fmu.vr("springDamper.c"),
                    1,
                    &1.0,
                    out.as_mut_ptr(),
                )
            },
            ERROR
        );
        assert!(last_message().contains("neither a state nor an input"), "{}", last_message());
        // The derivatives are where they were: the differences restored the point.
        let mut dx = [0.0; 2];
        assert_eq!(fmi2GetDerivatives(c, dx.as_mut_ptr(), 2), OK);
        fmi2FreeInstance(c);
        let driven = Unpacked::new("dd-driven", include_str!("../../tests/models/driven.vib"));
        let c = driven.instantiate(0);
        assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), OK);
        let vars = variables(&driven.compiled);
        let dv = vars.iter().position(|v| matches!(v.kind, Kind::Derivative(_, s) if s == driven.vr("mass.v"))).unwrap()
            as u32;
        let mut a = 0.0;
        assert_eq!(
            // SAFETY: one unknown, one known, one seed, one writable double.
            unsafe { fmi2GetDirectionalDerivative(c, &dv, 1, &driven.vr("u"), 1, &1.0, &mut a) },
            OK,
            "{}",
            last_message()
        );
        assert!((a - 1.0).abs() < 1e-6, "∂v′/∂u = 1/m: {a}");
        let mut u = 0.0;
        assert_eq!(get_real(c, driven.vr("u"), &mut u), OK);
        assert_eq!(u, 1.0, "the input is restored after the differences");
        fmi2FreeInstance(c);
    }

    /// The GUID changes with the model and is in the 8-4-4-4-12 form.
    #[test]
    fn guids_follow_the_model() {
        let (a, b) = (guid("{\"a\":1}"), guid("{\"a\":2}"));
        assert_ne!(a, b);
        assert_eq!(a.len(), 38);
        assert_eq!(a.matches('-').count(), 4);
    }
}
