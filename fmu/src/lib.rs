//! vib-fmu: the shared library inside a vibc FMU (FMI 2.0 Co-Simulation).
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
//! Model Exchange is not provided yet: its functions exist (the standard's
//! full set is exported) and return `fmi2Error` with a logged message.

use std::collections::HashSet;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Mutex;
use vib_compiler::flatten::flat::{ScalarType, VarId, Variability};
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
    out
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

/// `modelDescription.xml` for a Co-Simulation FMU.
pub fn model_description(c: &Compiled, model_identifier: &str, guid: &str) -> String {
    let exp = c.experiment();
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    x += &format!(
        "<fmiModelDescription fmiVersion=\"2.0\" modelName=\"{}\" guid=\"{guid}\" description=\"{}\" generationTool=\"vibc {}\" variableNamingConvention=\"structured\" numberOfEventIndicators=\"0\">\n",
        xml_escape(&c.model.name),
        xml_escape(c.model.doc.as_deref().unwrap_or("")),
        env!("CARGO_PKG_VERSION")
    );
    x += &format!("  <CoSimulation modelIdentifier=\"{}\" canHandleVariableCommunicationStepSize=\"true\" canBeInstantiatedOnlyOncePerProcess=\"false\" canNotUseMemoryManagementFunctions=\"true\"/>\n", xml_escape(model_identifier));
    let vars = variables(c);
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
        }
    }
    x += "  </ModelVariables>\n  <ModelStructure>\n  </ModelStructure>\n</fmiModelDescription>\n";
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
        if fmu_type != 1 {
            report("this FMU supports Co-Simulation only (Model Exchange is not implemented yet)");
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
            let Some(var) = i.vars.get(r) else { return i.fail(&format!("fmi2GetReal: unknown value reference {r}")) };
            let x = match &var.kind {
                Kind::Parameter(id, start) => i.parameters.iter().find(|(p, _)| p == id).map(|p| p.1).unwrap_or(*start),
                Kind::Variable(col) => match i.current.get(*col) {
                    Some(x) => *x,
                    None => return i.fail(&format!("fmi2GetReal: `{}` has no value before initialization ends", var.name)),
                },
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
                Kind::Variable(_) => return i.fail(&format!("fmi2SetReal: `{}` is computed by the model and cannot be set", var.name)),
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
    fmi2EnterEventMode(),
    fmi2NewDiscreteStates(info: *mut c_void),
    fmi2EnterContinuousTimeMode(),
    fmi2CompletedIntegratorStep(no_set: c_int, enter_event: *mut c_int, terminate: *mut c_int),
    fmi2SetTime(t: f64),
    fmi2SetContinuousStates(x: *const f64, n: usize),
    fmi2GetDerivatives(dx: *mut f64, n: usize),
    fmi2GetEventIndicators(z: *mut f64, n: usize),
    fmi2GetContinuousStates(x: *mut f64, n: usize),
    fmi2GetNominalsOfContinuousStates(x: *mut f64, n: usize),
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

    /// The GUID changes with the model and is in the 8-4-4-4-12 form.
    #[test]
    fn guids_follow_the_model() {
        let (a, b) = (guid("{\"a\":1}"), guid("{\"a\":2}"));
        assert_ne!(a, b);
        assert_eq!(a.len(), 38);
        assert_eq!(a.matches('-').count(), 4);
    }
}
