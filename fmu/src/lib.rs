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
//! nothing. FMU states and directional derivatives return `fmi2Error` with
//! a message.

use std::collections::HashSet;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Mutex;
use vib_compiler::flatten::flat::{ScalarType, VarId, Variability};
use vib_runtime::exchange::Exchange;
use vib_runtime::simulate::Session;
use vib_runtime::Compiled;

pub type Status = c_int;
pub const OK: Status = 0;
pub const WARNING: Status = 1;
pub const DISCARD: Status = 2;
pub const ERROR: Status = 3;
pub const FATAL: Status = 4;

/// What a value reference stands for.
#[derive(Clone, Debug, PartialEq)]
pub enum Kind {
    /// A parameter that can be set before initialization (its value).
    Parameter(VarId, f64),
    /// A recorded variable: its column in the simulation's results.
    Variable(usize),
    /// The derivative of state `k` (Model Exchange), with the value
    /// reference of the state.
    Derivative(usize, u32),
}

/// A variable of the FMU, value reference = its index.
#[derive(Clone, Debug)]
pub struct FmuVar {
    pub name: String,
    pub kind: Kind,
    pub unit: Option<String>,
    pub description: Option<String>,
}

/// The FMU's variables: the settable parameters, then every recorded
/// variable (Reals; Integer and Boolean parameters are not exported yet).
pub fn variables(c: &Compiled) -> Vec<FmuVar> {
    let m = &c.model;
    let mut out = Vec::new();
    let describe = |i: usize| (m.variables[i].unit.as_deref().map(String::from), m.variables[i].doc.as_deref().map(String::from));
    for (i, v) in m.variables.iter().enumerate() {
        if v.ty == ScalarType::Real && v.variability == Variability::Parameter && c.parameter(&v.name).is_ok() {
            let (unit, description) = describe(i);
            out.push(FmuVar { name: v.name.clone(), kind: Kind::Parameter(VarId(i as u32), v.value.unwrap_or(0.0)), unit, description });
        }
    }
    let sim = c.simulator();
    for (k, name) in sim.variable_names().enumerate() {
        let i = m.variables.iter().position(|v| v.name == name);
        if i.is_some_and(|i| m.variables[i].ty != ScalarType::Real) {
            continue;
        }
        let (unit, description) = i.map(describe).unwrap_or((None, None));
        out.push(FmuVar { name: name.to_string(), kind: Kind::Variable(k), unit, description });
    }
    // The states' derivatives, for Model Exchange.
    for (k, s) in c.system.states.iter().enumerate() {
        let name = c.system.sym_name(*s);
        if let Some(vr) = out.iter().position(|v| v.name == name) {
            out.push(FmuVar { name: format!("der({name})"), kind: Kind::Derivative(k, vr as u32), unit: None, description: None });
        }
    }
    out
}

/// Can the model be exported for Model Exchange (every state a variable)?
pub fn supports_model_exchange(c: &Compiled) -> bool {
    variables(c).iter().filter(|v| matches!(v.kind, Kind::Derivative(..))).count() == c.system.states.len()
}

/// A stable GUID for a compiled model (from its JSON).
pub fn guid(model_json: &str) -> String {
    // FNV-1a, twice with different seeds, as 32 hex digits.
    let hash = |seed: u64| model_json.bytes().fold(seed, |h, b| (h ^ b as u64).wrapping_mul(0x100000001b3));
    let (a, b) = (hash(0xcbf29ce484222325), hash(0x84222325cbf29ce4));
    format!("{{{:08x}-{:04x}-{:04x}-{:04x}-{:012x}}}", a >> 32, (a >> 16) & 0xffff, a & 0xffff, b >> 48, b & 0xffff_ffff_ffff)
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// `modelDescription.xml`, with the Model Exchange and/or Co-Simulation
/// interface.
pub fn model_description(c: &Compiled, model_identifier: &str, guid: &str, me: bool, cs: bool) -> String {
    let exp = c.experiment();
    let me = me && supports_model_exchange(c);
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    x += &format!(
        "<fmiModelDescription fmiVersion=\"2.0\" modelName=\"{}\" guid=\"{guid}\" description=\"{}\" generationTool=\"vibc {}\" variableNamingConvention=\"structured\" numberOfEventIndicators=\"{}\">\n",
        xml_escape(&c.model.name),
        xml_escape(c.model.doc.as_deref().unwrap_or("")),
        env!("CARGO_PKG_VERSION"),
        if me { Exchange::indicator_count(&c.simulator()) } else { 0 }
    );
    let vars = variables(c);
    if me {
        x += &format!("  <ModelExchange modelIdentifier=\"{}\" canNotUseMemoryManagementFunctions=\"true\"/>\n", xml_escape(model_identifier));
    }
    if cs {
        x += &format!("  <CoSimulation modelIdentifier=\"{}\" canHandleVariableCommunicationStepSize=\"true\" canBeInstantiatedOnlyOncePerProcess=\"false\" canNotUseMemoryManagementFunctions=\"true\"/>\n", xml_escape(model_identifier));
    }
    let mut units: Vec<&str> = vars.iter().filter_map(|v| v.unit.as_deref()).collect();
    units.sort_unstable();
    units.dedup();
    if !units.is_empty() {
        x += "  <UnitDefinitions>\n";
        for u in units {
            x += &format!("    <Unit name=\"{}\"/>\n", xml_escape(u));
        }
        x += "  </UnitDefinitions>\n";
    }
    x += &format!("  <DefaultExperiment startTime=\"{}\" stopTime=\"{}\" tolerance=\"{}\" stepSize=\"{}\"/>\n", exp.start, exp.stop, exp.solver.rtol, exp.interval);
    x += "  <ModelVariables>\n";
    for (vr, v) in vars.iter().enumerate() {
        let desc = v.description.as_ref().map(|d| format!(" description=\"{}\"", xml_escape(d))).unwrap_or_default();
        let unit = v.unit.as_ref().map(|u| format!(" unit=\"{}\"", xml_escape(u))).unwrap_or_default();
        match &v.kind {
            Kind::Parameter(_, start) => {
                x += &format!("    <ScalarVariable name=\"{}\" valueReference=\"{vr}\" causality=\"parameter\" variability=\"fixed\" initial=\"exact\"{desc}>\n      <Real start=\"{start:?}\"{unit}/>\n    </ScalarVariable>\n", xml_escape(&v.name));
            }
            Kind::Variable(_) => {
                x += &format!("    <ScalarVariable name=\"{}\" valueReference=\"{vr}\" causality=\"local\" variability=\"continuous\"{desc}>\n      <Real{unit}/>\n    </ScalarVariable>\n", xml_escape(&v.name));
            }
            Kind::Derivative(_, state) => {
                x += &format!("    <ScalarVariable name=\"{}\" valueReference=\"{vr}\" causality=\"local\" variability=\"continuous\">\n      <Real derivative=\"{}\"/>\n    </ScalarVariable>\n", xml_escape(&v.name), state + 1);
            }
        }
    }
    x += "  </ModelVariables>\n  <ModelStructure>\n";
    let derivatives: Vec<usize> = vars.iter().enumerate().filter(|(_, v)| matches!(v.kind, Kind::Derivative(..))).map(|(i, _)| i + 1).collect();
    if !derivatives.is_empty() && me {
        x += "    <Derivatives>\n";
        for i in &derivatives {
            x += &format!("      <Unknown index=\"{i}\"/>\n");
        }
        x += "    </Derivatives>\n    <InitialUnknowns>\n";
        // The states (no start: calculated at initialization) and their
        // derivatives, in index order.
        let mut initial: Vec<usize> = vars.iter().filter_map(|v| if let Kind::Derivative(_, s) = v.kind { Some(s as usize + 1) } else { None }).collect();
        initial.extend(&derivatives);
        initial.sort_unstable();
        for i in initial {
            x += &format!("      <Unknown index=\"{i}\"/>\n");
        }
        x += "    </InitialUnknowns>\n";
    }
    x += "  </ModelStructure>\n</fmiModelDescription>\n";
    x
}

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
            unsafe { logger(self.environment, self.name.as_ptr(), status, category.as_ptr(), c"%s".as_ptr(), m.as_ptr()) };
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

/// Reads `resources/model.json` from the resource location (a `file://` URI).
fn load(resource_location: &str) -> Result<Compiled, String> {
    let path = resource_location.strip_prefix("file://").unwrap_or(resource_location);
    // file:///abs or file:/abs
    let path = path.strip_prefix("localhost").unwrap_or(path);
    let path = if path.starts_with('/') { path.to_string() } else { format!("/{}", path.trim_start_matches('/')) };
    let path = percent_decode(&path);
    let file = std::path::Path::new(&path).join("model.json");
    let text = std::fs::read_to_string(&file).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    Compiled::from_json(&text)
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 2 < b.len() {
            if let Ok(v) = u8::from_str_radix(&s[i + 1..i + 3], 16) {
                out.push(v);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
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
        // SAFETY: FMI passes a valid callback structure (or NULL).
        let (logger, environment) = if functions.is_null() { (None, std::ptr::null_mut()) } else { unsafe { ((*functions).logger, (*functions).component_environment) } };
        let report = |m: &str| {
            if let Some(l) = logger {
                let m = CString::new(m.replace('\0', " ")).unwrap_or_default();
                // SAFETY: as in `Instance::log`.
                unsafe { l(environment, name.as_ptr(), ERROR, c"logStatusError".as_ptr(), c"%s".as_ptr(), m.as_ptr()) };
            }
        };
        let _ = logging_on;
        if fmu_type != 0 && fmu_type != 1 {
            report("unknown FMU type");
            return std::ptr::null_mut();
        }
        let compiled = match cstr(resource_location).ok_or_else(|| "no resource location".to_string()).and_then(load) {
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
        if fmu_type == 0 && !supports_model_exchange(&compiled) {
            report("this model cannot be exported for Model Exchange (a state is not a variable)");
            return std::ptr::null_mut();
        }
        let vars = variables(&compiled);
        let inst = Box::new(Instance {
            name: name.clone(),
            logger,
            environment,
            compiled,
            vars,
            parameters: Vec::new(),
            start: 0.0,
            stop: None,
            tolerance: None,
            session: None,
            current: Vec::new(),
            stage: Stage::Instantiated,
            me: fmu_type == 0,
            exchange: None,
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
pub extern "C" fn fmi2SetDebugLogging(c: *mut c_void, _on: c_int, _n: usize, _categories: *const *const c_char) -> Status {
    with(c, |_| OK)
}

#[no_mangle]
pub extern "C" fn fmi2SetupExperiment(c: *mut c_void, tolerance_defined: c_int, tolerance: f64, start: f64, stop_defined: c_int, stop: f64) -> Status {
    with(c, |i| {
        if i.stage != Stage::Instantiated {
            return i.fail("fmi2SetupExperiment is only allowed before initialization");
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
        if i.me {
            return match Exchange::new(&mut i.compiled.simulator(), &exp) {
                Ok(x) => {
                    i.exchange = Some(x);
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
        i.current.clear();
        i.stage = Stage::Instantiated;
        OK
    })
}

/// # Safety
/// FMI's contract: `vr` and `value` point to `n` elements.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(c: *mut c_void, vr: *const u32, n: usize, value: *mut f64) -> Status {
    with(c, |i| {
        if n > 0 && (vr.is_null() || value.is_null()) {
            return i.fail("fmi2GetReal: NULL array");
        }
        for k in 0..n {
            // SAFETY: n elements, checked non-NULL.
            let r = unsafe { *vr.add(k) } as usize;
            let Some(var) = i.vars.get(r).cloned() else { return i.fail(&format!("fmi2GetReal: unknown value reference {r}")) };
            let x = match &var.kind {
                Kind::Parameter(id, start) => i.parameters.iter().find(|(p, _)| p == id).map(|p| p.1).unwrap_or(*start),
                _ if i.me => {
                    let Some(ex) = &mut i.exchange else { return i.fail(&format!("fmi2GetReal: `{}` has no value before initialization ends", var.name)) };
                    let got = match &var.kind {
                        Kind::Derivative(k, _) => ex.derivatives().map(|d| d.get(*k).copied()),
                        // The Exchange's values are in the recorded columns' order.
                        Kind::Variable(col) => ex.values().map(|v| v.get(*col).copied()),
                        Kind::Parameter(..) => Ok(None),
                    };
                    match got {
                        Ok(Some(x)) => x,
                        Ok(None) => return i.fail(&format!("fmi2GetReal: `{}` cannot be evaluated", var.name)),
                        Err(e) => return i.fail(&format!("fmi2GetReal: {e}")),
                    }
                }
                Kind::Variable(col) => match i.current.get(*col) {
                    Some(x) => *x,
                    None => return i.fail(&format!("fmi2GetReal: `{}` has no value before initialization ends", var.name)),
                },
                Kind::Derivative(..) => return i.fail("fmi2GetReal: derivatives are Model Exchange variables"),
            };
            // SAFETY: as above.
            unsafe { *value.add(k) = x };
        }
        OK
    })
}

/// # Safety
/// FMI's contract: `vr` and `value` point to `n` elements.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(c: *mut c_void, vr: *const u32, n: usize, value: *const f64) -> Status {
    with(c, |i| {
        if n > 0 && (vr.is_null() || value.is_null()) {
            return i.fail("fmi2SetReal: NULL array");
        }
        for k in 0..n {
            // SAFETY: n elements, checked non-NULL.
            let (r, x) = unsafe { (*vr.add(k) as usize, *value.add(k)) };
            let Some(var) = i.vars.get(r).cloned() else { return i.fail(&format!("fmi2SetReal: unknown value reference {r}")) };
            match var.kind {
                Kind::Parameter(id, _) if matches!(i.stage, Stage::Instantiated | Stage::Initializing) => {
                    if !x.is_finite() {
                        return i.fail(&format!("fmi2SetReal: the value for `{}` is not finite", var.name));
                    }
                    i.parameters.retain(|(p, _)| *p != id);
                    i.parameters.push((id, x));
                }
                Kind::Parameter(..) => return i.fail(&format!("fmi2SetReal: `{}` is a fixed parameter: set it before initialization", var.name)),
                Kind::Variable(_) | Kind::Derivative(..) => return i.fail(&format!("fmi2SetReal: `{}` is computed by the model and cannot be set", var.name)),
            }
        }
        OK
    })
}

#[no_mangle]
pub extern "C" fn fmi2DoStep(c: *mut c_void, current: f64, step: f64, _no_set_prior: c_int) -> Status {
    with(c, |i| {
        if i.stage != Stage::Stepping {
            return i.fail("fmi2DoStep: not initialized (or terminated)");
        }
        let Some(s) = &mut i.session else { return i.fail("fmi2DoStep: no simulation") };
        if (current - s.time()).abs() > 1e-9 * (1.0 + current.abs()) {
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

#[no_mangle]
pub extern "C" fn fmi2EnterEventMode(c: *mut c_void) -> Status {
    with(c, |i| me_only(i, "fmi2EnterEventMode").unwrap_or(OK))
}

#[no_mangle]
pub extern "C" fn fmi2EnterContinuousTimeMode(c: *mut c_void) -> Status {
    with(c, |i| me_only(i, "fmi2EnterContinuousTimeMode").unwrap_or(OK))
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
        if let Some(s) = me_only(i, "fmi2NewDiscreteStates") {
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
        unsafe { *info = EventInfo { new_discrete_states_needed: changed as c_int, terminate_simulation: 0, nominals_changed: 0, values_changed: 0, next_event_time_defined: 0, next_event_time: 0.0 } };
        OK
    })
}

/// # Safety
/// FMI's contract.
#[no_mangle]
pub unsafe extern "C" fn fmi2CompletedIntegratorStep(c: *mut c_void, _no_set: c_int, enter_event: *mut c_int, terminate: *mut c_int) -> Status {
    with(c, |i| {
        if let Some(s) = me_only(i, "fmi2CompletedIntegratorStep") {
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
        if let Some(s) = me_only(i, "fmi2SetContinuousStates") {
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
fn copy_out(c: *mut c_void, what: &str, out: *mut f64, n: usize, get: fn(&mut Exchange) -> Result<&[f64], String>) -> Status {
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
    fmi2GetInteger(vr: *const u32, n: usize, v: *mut c_int),
    fmi2GetBoolean(vr: *const u32, n: usize, v: *mut c_int),
    fmi2GetString(vr: *const u32, n: usize, v: *mut *const c_char),
    fmi2SetInteger(vr: *const u32, n: usize, v: *const c_int),
    fmi2SetBoolean(vr: *const u32, n: usize, v: *const c_int),
    fmi2SetString(vr: *const u32, n: usize, v: *const *const c_char),
    fmi2GetFMUstate(s: *mut *mut c_void),
    fmi2SetFMUstate(s: *mut c_void),
    fmi2FreeFMUstate(s: *mut *mut c_void),
    fmi2SerializedFMUstateSize(s: *mut c_void, size: *mut usize),
    fmi2SerializeFMUstate(s: *mut c_void, bytes: *mut c_char, size: usize),
    fmi2DeSerializeFMUstate(bytes: *const c_char, size: usize, s: *mut *mut c_void),
    fmi2GetDirectionalDerivative(u: *const u32, nu: usize, z: *const u32, nz: usize, dv: *const f64, dz: *mut f64),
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

    /// Resource locations as importers pass them: file:///, file:/ and
    /// percent-encoded paths.
    #[test]
    fn resource_locations_are_decoded() {
        assert_eq!(percent_decode("/tmp/a%20b/resources"), "/tmp/a b/resources");
        assert_eq!(percent_decode("/x%2"), "/x%2", "a truncated escape stays as it is");
        assert!(load("file:///nonexistent/resources").err().unwrap().contains("cannot read /nonexistent/resources/model.json"));
        assert!(load("file:/nonexistent/resources").err().unwrap().contains("/nonexistent/resources/model.json"));
        assert_eq!(WARNING, 1);
    }

    thread_local! {
        static MESSAGES: std::cell::RefCell<Vec<String>> = const { std::cell::RefCell::new(Vec::new()) };
    }

    /// A logger for the tests. FMI's logger is variadic, which stable Rust
    /// cannot define; this one takes the one argument vibc ever passes (the
    /// message for the "%s" format), which the x86-64 and AArch64 calling
    /// conventions pass exactly as for a variadic call.
    unsafe extern "C" fn record(_env: *mut c_void, _name: *const c_char, status: Status, _cat: *const c_char, _fmt: *const c_char, message: *const c_char) {
        let m = unsafe { CStr::from_ptr(message) }.to_string_lossy().into_owned();
        MESSAGES.with(|v| v.borrow_mut().push(format!("{status}: {m}")));
    }

    fn last_message() -> String {
        MESSAGES.with(|v| v.borrow().last().cloned().unwrap_or_default())
    }

    /// Bad calls return fmi2Error with a message through the logger:
    /// unknown value references, setting computed variables, calls in the
    /// wrong state, a wrong GUID, a model that fails to initialize.
    #[test]
    fn bad_calls_are_errors_with_messages() {
        let dir = std::env::temp_dir().join(format!("vib-fmu-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let src = "model Bad\n  parameter Real a = 1;\n  Real x(start = 1, fixed = true);\nequation\n  der(x) = -x/a;\nend Bad;\n";
        let compiled = Compiled::from_source("bad.vib", src).unwrap();
        std::fs::write(dir.join("model.json"), compiled.to_json()).unwrap();
        let g = CString::new(guid(&compiled.to_json())).unwrap();
        let location = CString::new(format!("file://{}", dir.display())).unwrap();
        // SAFETY: the signature differs only in the variadic tail; see `record`.
        let logger: Logger = unsafe { std::mem::transmute(record as unsafe extern "C" fn(*mut c_void, *const c_char, Status, *const c_char, *const c_char, *const c_char)) };
        let callbacks = CallbackFunctions { logger: Some(logger), allocate_memory: None, free_memory: None, step_finished: None, component_environment: std::ptr::null_mut() };
        let name = c"unit";
        let wrong = unsafe { fmi2Instantiate(name.as_ptr(), 1, c"{nope}".as_ptr(), location.as_ptr(), &callbacks, 0, 0) };
        assert!(wrong.is_null());
        assert!(last_message().contains("GUID does not match"), "{}", last_message());
        let c = unsafe { fmi2Instantiate(name.as_ptr(), 1, g.as_ptr(), location.as_ptr(), &callbacks, 0, 0) };
        assert!(!c.is_null());
        assert_eq!(fmi2DoStep(c, 0.0, 0.1, 0), ERROR);
        assert!(last_message().contains("not initialized"));
        let mut v = 0.0;
        assert_eq!(unsafe { fmi2GetReal(c, &999, 1, &mut v) }, ERROR);
        assert!(last_message().contains("unknown value reference 999"));
        let vars = variables(&compiled);
        let x = vars.iter().position(|v| v.name == "x").unwrap() as u32;
        let a = vars.iter().position(|v| v.name == "a").unwrap() as u32;
        assert_eq!(unsafe { fmi2SetReal(c, &x, 1, &2.0) }, ERROR);
        assert!(last_message().contains("computed by the model"));
        // a = 0 makes der(x) = −x/0: initialization fails, with a reason.
        assert_eq!(unsafe { fmi2SetReal(c, &a, 1, &0.0) }, OK);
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
        assert_eq!(unsafe { fmi2SetReal(c, &a, 1, &5.0) }, ERROR, "a fixed parameter after initialization");
        assert_eq!(fmi2DoStep(c, 0.0, 1.0, 0), OK);
        assert_eq!(unsafe { fmi2GetReal(c, &x, 1, &mut v) }, OK);
        assert!((v - (-1.0f64).exp()).abs() < 1e-6, "{v}");
        assert_eq!(fmi2DoStep(c, 0.5, 0.1, 0), ERROR, "a communication point that is not the FMU's time");
        assert_eq!(fmi2SetTime(c, 0.0), ERROR, "a Model Exchange call on a Co-Simulation instance");
        fmi2FreeInstance(c);
        assert_eq!(fmi2DoStep(c, 1.0, 0.1, 0), ERROR, "a freed instance");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// Model Exchange through the fmi2 calls, as an importer makes them:
    /// `der(x) = if x > 0.5 then -r else r`. The relation holds between
    /// events while its indicator changes sign; fmi2NewDiscreteStates
    /// switches it and asks to be called again, until nothing changes.
    /// The description's numberOfEventIndicators is what the library gives.
    #[test]
    fn model_exchange_holds_relations_until_an_event() {
        let dir = std::env::temp_dir().join(format!("vib-fmu-me-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let src = "model Held\n  parameter Real r = 1;\n  Real x(start = 0, fixed = true);\n  Real y;\nequation\n  der(x) = if x > 0.5 then -r else r;\n  y = 2*der(x);\nend Held;\n";
        let compiled = Compiled::from_source("held.vib", src).unwrap();
        let xml = model_description(&compiled, "Held", "{g}", true, false);
        assert!(xml.contains("numberOfEventIndicators=\"1\""), "{xml}");
        std::fs::write(dir.join("model.json"), compiled.to_json()).unwrap();
        let g = CString::new(guid(&compiled.to_json())).unwrap();
        let location = CString::new(format!("file://{}", dir.display())).unwrap();
        // SAFETY: the signature differs only in the variadic tail; see `record`.
        let logger: Logger = unsafe { std::mem::transmute(record as unsafe extern "C" fn(*mut c_void, *const c_char, Status, *const c_char, *const c_char, *const c_char)) };
        let callbacks = CallbackFunctions { logger: Some(logger), allocate_memory: None, free_memory: None, step_finished: None, component_environment: std::ptr::null_mut() };
        let c = unsafe { fmi2Instantiate(c"me".as_ptr(), 0, g.as_ptr(), location.as_ptr(), &callbacks, 0, 0) };
        assert!(!c.is_null());
        let vars = variables(&compiled);
        let vr = |name: &str| vars.iter().position(|v| v.name == name).unwrap() as u32;
        assert_eq!(unsafe { fmi2SetReal(c, &vr("r"), 1, &2.0) }, OK);
        assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), OK);
        assert_eq!(fmi2EnterInitializationMode(c), OK);
        assert_eq!(fmi2ExitInitializationMode(c), OK);
        let mut info = EventInfo { new_discrete_states_needed: 1, terminate_simulation: 1, nominals_changed: 1, values_changed: 1, next_event_time_defined: 1, next_event_time: 0.0 };
        assert_eq!(unsafe { fmi2NewDiscreteStates(c, &mut info) }, OK);
        assert_eq!((info.new_discrete_states_needed, info.values_changed, info.terminate_simulation), (0, 0, 0), "consistent at the start");
        assert_eq!(fmi2EnterContinuousTimeMode(c), OK);
        let (mut dx, mut z, mut v) = (0.0, 0.0, 0.0);
        assert_eq!(fmi2GetDerivatives(c, &mut dx, 1), OK);
        assert_eq!(dx, 2.0, "r = 2 from fmi2SetReal");
        // The importer integrates past x = 0.5 (x = 0.6 at t = 0.3).
        assert_eq!(fmi2SetTime(c, 0.3), OK);
        assert_eq!(unsafe { fmi2SetContinuousStates(c, &0.6, 1) }, OK);
        let (mut enter, mut terminate) = (1, 1);
        assert_eq!(unsafe { fmi2CompletedIntegratorStep(c, 1, &mut enter, &mut terminate) }, OK);
        assert_eq!((enter, terminate), (0, 0));
        assert_eq!(fmi2GetDerivatives(c, &mut dx, 1), OK);
        assert_eq!(dx, 2.0, "held until the event");
        assert_eq!(unsafe { fmi2GetReal(c, &vr("y"), 1, &mut v) }, OK);
        assert_eq!(v, 4.0);
        assert_eq!(fmi2GetEventIndicators(c, &mut z, 1), OK);
        assert!((z - 0.1).abs() < 1e-15, "x − 0.5 has changed sign: {z}");
        assert_eq!(fmi2GetEventIndicators(c, &mut z, 2), ERROR, "as many indicators as the description says");
        assert!(last_message().contains("2 values asked for, the model has 1"), "{}", last_message());
        assert_eq!(fmi2EnterEventMode(c), OK);
        assert_eq!(unsafe { fmi2NewDiscreteStates(c, &mut info) }, OK);
        assert_eq!(info.new_discrete_states_needed, 1, "the relation switched: iterate");
        assert_eq!(unsafe { fmi2NewDiscreteStates(c, &mut info) }, OK);
        assert_eq!(info.new_discrete_states_needed, 0, "nothing more to switch");
        assert_eq!(fmi2EnterContinuousTimeMode(c), OK);
        assert_eq!(fmi2GetDerivatives(c, &mut dx, 1), OK);
        assert_eq!(dx, -2.0);
        assert_eq!(unsafe { fmi2GetReal(c, &vr("der(x)"), 1, &mut v) }, OK);
        assert_eq!(v, -2.0);
        assert_eq!(unsafe { fmi2SetContinuousStates(c, [0.1, 0.2].as_ptr(), 2) }, ERROR);
        assert!(last_message().contains("2 states given, the model has 1"), "{}", last_message());
        assert_eq!(unsafe { fmi2SetContinuousStates(c, &f64::NAN, 1) }, ERROR);
        assert!(last_message().contains("`x` is given as NaN"), "{}", last_message());
        fmi2FreeInstance(c);
        std::fs::remove_dir_all(&dir).ok();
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
