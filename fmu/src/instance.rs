//! The instance registry and FMI 2's common functions: `Instance` (one
//! fmi2Component) with its `Engine` (a Co-Simulation `Session` or a Model
//! Exchange `Exchange` and its mode, once initialized), the set of live
//! instances, `with` (runs an fmi2 call
//! on a live instance, catching panics), loading the model from the
//! resource location, and the life cycle: instantiate, free, set up,
//! initialize, terminate, reset (and the FMU-state functions, which are
//! not supported).
//!
//! In: fmi2 calls with an instance pointer and the resource location.
//! Out: instances, statuses and messages through the importer's logger.
//! Must not: dereference an instance pointer it did not hand out (every
//! call looks it up in the registry first), let a panic cross the FFI
//! boundary, or do numerics of its own (initialization starts a `Session`
//! or builds an `Exchange`).

use crate::description::{guid, supports_model_exchange, variables, FmuVar};
use crate::ffi::{unsupported, CallbackFunctions, Logger, Status, DISCARD, ERROR, FATAL, OK, WARNING};
use std::collections::HashSet;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Mutex;
use vib_compiler::VarId;
use vib_runtime::{Compiled, Exchange, Session};

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Stage {
    Instantiated,
    Initializing,
    Stepping,
    Terminated,
    Failed,
}

pub struct Instance {
    pub(crate) name: CString,
    pub(crate) logger: Option<Logger>,
    pub(crate) environment: *mut c_void,
    pub(crate) compiled: Compiled,
    pub(crate) vars: Vec<FmuVar>,
    pub(crate) parameters: Vec<(VarId, f64)>,
    /// Start values set before initialization.
    pub(crate) starts: Vec<(VarId, f64)>,
    pub(crate) start: f64,
    pub(crate) stop: Option<f64>,
    pub(crate) tolerance: Option<f64>,
    pub(crate) stage: Stage,
    /// What runs the model: Co-Simulation or Model Exchange.
    pub(crate) engine: Engine,
}

/// What runs an instance's model. The interface is fixed by fmi2Instantiate
/// (its FMU type); what runs exists once initialization has ended (None
/// before, after a failed initialization and after fmi2Reset).
pub(crate) enum Engine {
    /// Co-Simulation: IDA in a `Session`, which fmi2DoStep advances.
    Cs(Option<Box<CoSimulation>>),
    /// Model Exchange: the model as an ODE in its states, which the
    /// importer integrates. (Both boxed: an instance is mostly the engine.)
    Me(Option<Box<ModelExchange>>),
}

/// An initialized Co-Simulation instance.
pub(crate) struct CoSimulation {
    pub(crate) session: Session,
    /// The recorded variables at the session's current time.
    pub(crate) current: Vec<f64>,
}

impl CoSimulation {
    pub(crate) fn new(mut session: Session) -> CoSimulation {
        let current = session.values();
        CoSimulation { session, current }
    }

    /// Reads the recorded variables at the session's current time again.
    pub(crate) fn refresh(&mut self) {
        self.current = self.session.values();
    }
}

/// Where a Model Exchange instance is in FMI 2's state machine once
/// initialized.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum MeMode {
    Event,
    Continuous,
}

impl MeMode {
    pub(crate) fn name(self) -> &'static str {
        match self {
            MeMode::Event => "Event Mode",
            MeMode::Continuous => "Continuous-Time Mode",
        }
    }
}

/// An initialized Model Exchange instance.
pub(crate) struct ModelExchange {
    /// The model's time, states and held relations.
    pub(crate) exchange: Exchange,
    /// Event Mode or Continuous-Time Mode.
    pub(crate) mode: MeMode,
}

static LIVE: Mutex<Option<HashSet<usize>>> = Mutex::new(None);

fn live(p: *mut c_void) -> bool {
    !p.is_null() && LIVE.lock().map(|l| l.as_ref().is_some_and(|s| s.contains(&(p as usize)))).unwrap_or(false)
}

/// The FMI status of a runtime error: a Model Exchange request the model
/// cannot solve at the importer's (t, x) — a singular Jacobian, Newton's
/// method not converging, a residual that is not finite: a function
/// outside its domain there — is fmi2Discard, which FMI 2.0 (§3.2.3) asks
/// the importer to answer with a smaller step; every other error (a name,
/// a value, a run that stopped, an event iteration that does not settle)
/// is fmi2Error.
pub(crate) fn status_of(e: &vib_runtime::Error) -> Status {
    use vib_runtime::error::ExchangeError as X;
    match e {
        vib_runtime::Error::Exchange(X::Singular { .. } | X::Unsolved { .. } | X::Residual { .. }) => DISCARD,
        _ => ERROR,
    }
}

impl Instance {
    pub(crate) fn log(&self, status: Status, message: &str) {
        if let Some(logger) = self.logger {
            let m = CString::new(message.replace('\0', " ")).unwrap_or_default();
            let category = CString::new(match status {
                DISCARD => "logStatusDiscard",
                s if s >= ERROR => "logStatusError",
                _ => "logAll",
            })
            .unwrap_or_default();
            // SAFETY: the importer's logger, called as FMI specifies, with a
            // "%s" format so the message is never read as a format.
            unsafe {
                logger(self.environment, self.name.as_ptr(), status, category.as_ptr(), c"%s".as_ptr(), m.as_ptr())
            };
        }
    }

    pub(crate) fn fail(&mut self, message: &str) -> Status {
        self.log(ERROR, message);
        ERROR
    }

    /// Fails `what` for the runtime's error `e`, with its status
    /// ([`status_of`]) and message, logged under the status's category.
    pub(crate) fn fail_on(&mut self, what: &str, e: &vib_runtime::Error) -> Status {
        let status = status_of(e);
        self.log(status, &format!("{what}: {e}"));
        status
    }

    /// Instantiated for Model Exchange.
    pub(crate) fn is_me(&self) -> bool {
        matches!(self.engine, Engine::Me(_))
    }

    /// The running Co-Simulation, if initialized.
    pub(crate) fn cs(&mut self) -> Option<&mut CoSimulation> {
        if let Engine::Cs(run) = &mut self.engine {
            run.as_deref_mut()
        } else {
            None
        }
    }

    /// The running Model Exchange, if initialized.
    pub(crate) fn me(&mut self) -> Option<&mut ModelExchange> {
        if let Engine::Me(run) = &mut self.engine {
            run.as_deref_mut()
        } else {
            None
        }
    }

    /// The Exchange of an initialized Model Exchange instance.
    pub(crate) fn exchange(&mut self) -> Option<&mut Exchange> {
        self.me().map(|m| &mut m.exchange)
    }
}

/// Runs `f` on a live instance, catching panics.
pub(crate) fn with(c: *mut c_void, f: impl FnOnce(&mut Instance) -> Status) -> Status {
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

pub(crate) fn cstr<'a>(p: *const c_char) -> Option<&'a str> {
    // SAFETY: FMI passes NUL-terminated strings (or NULL).
    (!p.is_null()).then(|| unsafe { CStr::from_ptr(p) }.to_str().ok()).flatten()
}

/// Reads `resources/model.json` from the resource location (a `file://`
/// URI); what is odd about the location but not fatal goes to `warn`.
pub(crate) fn load(resource_location: &str, warn: &dyn Fn(&str)) -> Result<Compiled, String> {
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
pub(crate) fn percent_decode(s: &str) -> (Vec<u8>, bool) {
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
            stage: Stage::Instantiated,
            engine: if fmu_type == 0 { Engine::Me(None) } else { Engine::Cs(None) },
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
        if i.is_me() {
            return match Exchange::new(&mut i.compiled.simulator(), &exp) {
                Ok(exchange) => {
                    // FMI 2: initialization ends in Event Mode.
                    i.engine = Engine::Me(Some(Box::new(ModelExchange { exchange, mode: MeMode::Event })));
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
                i.engine = Engine::Cs(Some(Box::new(CoSimulation::new(s))));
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
        i.engine = if i.is_me() { Engine::Me(None) } else { Engine::Cs(None) };
        i.parameters.clear();
        i.starts.clear();
        i.stage = Stage::Instantiated;
        OK
    })
}

unsupported!(
    fmi2GetFMUstate(s: *mut *mut c_void),
    fmi2SetFMUstate(s: *mut c_void),
    fmi2FreeFMUstate(s: *mut *mut c_void),
    fmi2SerializedFMUstateSize(s: *mut c_void, size: *mut usize),
    fmi2SerializeFMUstate(s: *mut c_void, bytes: *mut c_char, size: usize),
    fmi2DeSerializeFMUstate(bytes: *const c_char, size: usize, s: *mut *mut c_void),
);
