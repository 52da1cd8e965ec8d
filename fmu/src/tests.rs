//! The library's unit tests: fmi2 calls as an importer makes them, on
//! models written to a resources folder of their own, with a logger that
//! records the messages.
//!
//! In: small models and the reference problems' closed forms. Out:
//! assertions on statuses, values and messages. Must not: depend on the
//! order the tests run in (each unpacks its own model).

use crate::ffi::Logger;
use crate::instance::{load, percent_decode};
use crate::*;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use vib_compiler::ScalarType;
use vib_runtime::{Compiled, StartRole};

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
    /// The category of each message, in order.
    static CATEGORIES: std::cell::RefCell<Vec<String>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A logger for the tests. FMI's logger is variadic, which stable Rust
/// cannot define; this one takes the one argument vibc ever passes (the
/// message for the "%s" format), which the x86-64 and AArch64 calling
/// conventions pass exactly as for a variadic call.
unsafe extern "C" fn record(
    _env: *mut c_void,
    _name: *const c_char,
    status: Status,
    category: *const c_char,
    _fmt: *const c_char,
    message: *const c_char,
) {
    // SAFETY: vibc calls the logger only with the "%s" format and a
    // message and a category from `CString::as_ptr` or C literals, live
    // through the call.
    let (m, c) = unsafe { (CStr::from_ptr(message), CStr::from_ptr(category)) };
    let (m, c) = (m.to_string_lossy().into_owned(), c.to_string_lossy().into_owned());
    CATEGORIES.with(|v| v.borrow_mut().push(c));
    MESSAGES.with(|v| v.borrow_mut().push(format!("{status}: {m}")));
}

fn last_message() -> String {
    MESSAGES.with(|v| v.borrow().last().cloned().unwrap_or_default())
}

fn last_category() -> String {
    CATEGORIES.with(|v| v.borrow().last().cloned().unwrap_or_default())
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

/// An event info with every flag set, for a call that must clear the ones
/// it does not mean.
fn flags_set() -> EventInfo {
    EventInfo {
        new_discrete_states_needed: 1,
        terminate_simulation: 1,
        nominals_changed: 1,
        values_changed: 1,
        next_event_time_defined: 1,
        next_event_time: 0.0,
    }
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
    let c = unsafe { fmi2Instantiate(c"unit".as_ptr(), 1, fmu.guid.as_ptr(), location.as_ptr(), &fmu.callbacks, 0, 0) };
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
    let c = unsafe { fmi2Instantiate(c"unit".as_ptr(), 1, fmu.guid.as_ptr(), location.as_ptr(), &fmu.callbacks, 0, 0) };
    assert!(!c.is_null(), "{}", last_message());
    fmi2FreeInstance(c);
}

/// Bad calls return fmi2Error with a message through the logger:
/// unknown value references, setting computed variables, calls in the
/// wrong state, a wrong GUID, a model that fails to initialize.
#[test]
fn bad_calls_are_errors_with_messages() {
    let src = r#"model Bad
  parameter Real a = 1;
  Real x(start = 1, fixed = true);
  Real y = 2*x;
equation
  der(x) = -x/a;
end Bad;
"#;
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
    let src = r#"model Bounded
  parameter Real a(min = 0.5, max = 4) = 1;
  Real x(start = 1, fixed = true, nominal = 1e-3);
equation
  der(x) = -x/a;
end Bounded;
"#;
    let fmu = Unpacked::new("bounded", src);
    let xml = model_description(&fmu.compiled, "Bounded", "{g}", FmuKind::Both);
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
    let src = r#"model B
  parameter Integer n = 3;
  parameter Boolean on = true;
  parameter Integer gain = 2;
  parameter Integer m = 2;
  constant Real g = 9.81;
  Boolean late = time > 0.5;
  Integer count = if late then n else 0;
  Real x(start = 1, fixed = true);
  Real y[m];
equation
  der(x) = if on then -gain*x else 0;
  for i in 1:m loop
    y[i] = i*x;
  end for;
end B;
"#;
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
    let xml = model_description(&fmu.compiled, "B", "{g}", FmuKind::Both);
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
/// States at which the model has no solution — z² = x with x < 0, a
/// function outside its domain there — are fmi2Discard, logged as
/// logStatusDiscard: FMI's request for a smaller step, not the end of the
/// instance, which computes again at good states; a name the model does not
/// have stays fmi2Error (logStatusError).
#[test]
fn states_without_a_solution_are_discarded_not_errors() {
    let src = "model Root\n  Real x(start = 1, fixed = true);\n  Real z(start = 1);\nequation\n  der(x) = -z;\n  z^2 = x;\nend Root;\n";
    let fmu = Unpacked::new("discard", src);
    let c = fmu.instantiate(0);
    assert!(!c.is_null());
    assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), OK);
    assert_eq!(fmi2EnterInitializationMode(c), OK);
    assert_eq!(fmi2ExitInitializationMode(c), OK);
    let mut info = EventInfo {
        new_discrete_states_needed: 0,
        terminate_simulation: 0,
        nominals_changed: 0,
        values_changed: 0,
        next_event_time_defined: 0,
        next_event_time: 0.0,
    };
    assert_eq!(new_discrete_states(c, &mut info), OK);
    assert_eq!(fmi2EnterContinuousTimeMode(c), OK);
    let mut dx = [0.0];
    // One derivative, into a live array of one.
    let derivatives = |dx: &mut [f64; 1]| fmi2GetDerivatives(c, dx.as_mut_ptr(), 1);
    assert_eq!(set_states(c, &[-1.0]), OK);
    let status = derivatives(&mut dx);
    assert_eq!(status, DISCARD, "{}", last_message());
    assert_eq!(last_category(), "logStatusDiscard", "{}", last_message());
    assert!(last_message().contains("fmi2GetDerivatives"), "{}", last_message());
    // At good states again, it computes: x = 4 gives z = ±2, der(x) = −z.
    assert_eq!(set_states(c, &[4.0]), OK);
    assert_eq!(derivatives(&mut dx), OK, "{}", last_message());
    assert!((dx[0].abs() - 2.0).abs() < 1e-8, "der(x) = {}", dx[0]);
    let mut v = 0.0;
    assert_eq!(get_real(c, 999, &mut v), ERROR);
    assert_eq!(last_category(), "logStatusError");
    fmi2FreeInstance(c);
}

/// A model with `when`s through Model Exchange's calls: a ball dropped
/// from 1 m, `reinit(v, -e*pre(v))` at the floor, `terminate` at the
/// second impact. The importer (here) puts the ball just below the floor
/// with v = −4; fmi2NewDiscreteStates runs the whole event iteration in
/// one call: the velocity jumps to 0.8·4 (valuesOfContinuousStatesChanged,
/// read back with fmi2GetContinuousStates), the Integer counts it, and
/// nothing more is needed; at the second impact `terminateSimulation`.
#[test]
fn model_exchange_runs_the_when_equations_at_an_event() {
    let src = "model Ball\n  parameter Real e = 0.8;\n  Real h(start = 1, fixed = true);\n  Real v(start = 0, fixed = true);\n  Integer n(start = 0, fixed = true);\nequation\n  der(h) = v;\n  der(v) = -9.81;\n  when h < 0 then\n    reinit(v, -e*pre(v));\n    n = pre(n) + 1;\n  end when;\n  when n >= 2 then\n    terminate(\"two bounces\");\n  end when;\nend Ball;\n";
    let fmu = Unpacked::new("ball", src);
    let compiled = &fmu.compiled;
    let vars = variables(compiled);
    let vr = |name: &str| vars.iter().position(|v| v.name == name).unwrap() as u32;
    let c = fmu.instantiate(0);
    assert!(!c.is_null());
    assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), OK);
    assert_eq!(fmi2EnterInitializationMode(c), OK);
    assert_eq!(fmi2ExitInitializationMode(c), OK);
    let mut info = flags_set();
    assert_eq!(new_discrete_states(c, &mut info), OK);
    assert_eq!((info.new_discrete_states_needed, info.values_changed, info.terminate_simulation), (0, 0, 0));
    assert_eq!(fmi2EnterContinuousTimeMode(c), OK);
    let names =
        vib_runtime::Exchange::new(&mut compiled.simulator(), &compiled.experiment()).unwrap().state_names().to_vec();
    let (ih, iv) = (names.iter().position(|n| n == "h").unwrap(), names.iter().position(|n| n == "v").unwrap());
    for (bounce, t) in [(1, 0.45), (2, 1.2)] {
        let mut x = [0.0; 2];
        (x[ih], x[iv]) = (-1e-9, -4.0);
        assert_eq!(fmi2SetTime(c, t), OK);
        assert_eq!(set_states(c, &x), OK);
        // Two indicators: `h < 0` and `n >= 2` (n is held, but its
        // relation is one too).
        let mut z = [0.0; 2];
        assert_eq!(fmi2GetEventIndicators(c, z.as_mut_ptr(), 2), OK, "{}", last_message());
        assert!(z.contains(&-1e-9), "h has crossed the floor: {z:?}");
        assert_eq!(fmi2EnterEventMode(c), OK, "{}", last_message());
        assert_eq!(new_discrete_states(c, &mut info), OK, "{}", last_message());
        assert_eq!(info.new_discrete_states_needed, 0, "one call runs the whole iteration");
        assert_eq!(info.values_changed, 1, "the reinit made the states jump");
        assert_eq!(info.terminate_simulation, (bounce == 2) as c_int);
        let mut after = [0.0; 2];
        assert_eq!(fmi2GetContinuousStates(c, after.as_mut_ptr(), 2), OK);
        assert!((after[iv] - 3.2).abs() < 1e-12 && after[ih] == -1e-9, "{after:?}");
        let mut n: c_int = 0;
        assert_eq!(get_integer(c, vr("n"), &mut n), OK);
        assert_eq!(n, bounce);
        assert_eq!(fmi2EnterContinuousTimeMode(c), OK);
        // The ball rises through the floor again: the indicator's sign
        // change is an event that switches the relation back and sets no
        // state.
        (x[ih], x[iv]) = (0.5, 1.0);
        assert_eq!(fmi2SetTime(c, t + 0.3), OK);
        assert_eq!(set_states(c, &x), OK);
        assert_eq!(fmi2EnterEventMode(c), OK);
        assert_eq!(new_discrete_states(c, &mut info), OK, "{}", last_message());
        assert_eq!((info.new_discrete_states_needed, info.values_changed), (0, 0));
        assert_eq!(fmi2EnterContinuousTimeMode(c), OK);
    }
    fmi2FreeInstance(c);
}

#[test]
fn model_exchange_holds_relations_until_an_event() {
    let src = r#"model Held
  parameter Real r = 1;
  Real x(start = 0, fixed = true);
  Real y;
equation
  der(x) = if x > 0.5 then -r else r;
  y = 2*der(x);
end Held;
"#;
    let fmu = Unpacked::new("me", src);
    let compiled = &fmu.compiled;
    let xml = model_description(compiled, "Held", "{g}", FmuKind::ModelExchange);
    assert!(xml.contains("numberOfEventIndicators=\"1\""), "{xml}");
    let c = fmu.instantiate(0);
    assert!(!c.is_null());
    let vars = variables(compiled);
    let vr = |name: &str| vars.iter().position(|v| v.name == name).unwrap() as u32;
    assert_eq!(set_real(c, vr("r"), 2.0), OK);
    assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), OK);
    assert_eq!(fmi2EnterInitializationMode(c), OK);
    assert_eq!(fmi2ExitInitializationMode(c), OK);
    let mut info = flags_set();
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

/// m x'' + d x' + c x = F from rest (m = 1, d = 10, c = 100: the driven
/// model): vib-testkit's step response.
fn step_response(force: f64, t: f64) -> f64 {
    vib_testkit::DRIVEN.step_response(force)(t)
}

/// A top-level input set by the master between steps (Co-Simulation)
/// or at any time (Model Exchange), and a top-level output: the force
/// is 1 N (its start value) until t = 1 and 3 N after, so y is a 1 N
/// step at 0 plus a 2 N step at 1. The model description gives the
/// input and output causalities and lists the output.
#[test]
fn inputs_and_outputs() {
    let fmu = Unpacked::new("driven", include_str!("../../tests/models/driven.vib"));
    let xml = model_description(&fmu.compiled, "Driven", "{g}", FmuKind::Both);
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
    let dv = variables(&fmu.compiled).iter().position(|x| matches!(x.kind, Kind::Derivative(_, s) if s == v)).unwrap()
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
        Unpacked::new(
            "fuzz-step",
            r#"model S
  Real x(start = 0, fixed = true);
  Blocks.Step step(height = 2, startTime = 0.35);
  Boolean on = x > 0.5;
  Integer n = if on then 2 else 1;
equation
  der(x) = -x + step.y;
end S;
"#,
        ),
        Unpacked::new("fuzz-driven", include_str!("../../tests/models/driven.vib")),
    ];
    let config = ProptestConfig { cases: 96, ..ProptestConfig::default() };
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
    assert!(model_description(&fmu.compiled, "DD", "{g}", FmuKind::ModelExchange)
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
            unsafe { fmi2GetDirectionalDerivative(c, unknowns.as_ptr(), 2, &fmu.vr(known), 1, &1.0, out.as_mut_ptr()) },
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
        unsafe { fmi2GetDirectionalDerivative(c, &fmu.vr("springDamper.f"), 1, &fmu.vr("mass.s"), 1, &2.0, &mut f) },
        OK,
        "{}",
        last_message()
    );
    assert!((f - 2.0 * k).abs() < 1e-5 * k, "∂f/∂s along 2: {f} against {}", 2.0 * k);
    assert_eq!(
        // SAFETY: two unknowns in and out, one known and its seed.
        unsafe {
            fmi2GetDirectionalDerivative(c, unknowns.as_ptr(), 2, &fmu.vr("springDamper.c"), 1, &1.0, out.as_mut_ptr())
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
    let dv =
        vars.iter().position(|v| matches!(v.kind, Kind::Derivative(_, s) if s == driven.vr("mass.v"))).unwrap() as u32;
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

/// Control characters in the model's texts (its description, a variable's
/// description and unit) give well-formed XML 1.0: those XML cannot
/// represent become U+FFFD, tab, line feed and carriage return character
/// references that a reader gives back as they were; the rest of the
/// markup characters are escaped as before. The document parses with
/// quick-xml, and every character in it is one XML 1.0 allows (§2.2).
#[test]
fn control_characters_in_the_description_give_well_formed_xml() {
    let fmu = Unpacked::new("controls", include_str!("../../tests/models/driven.vib"));
    let mut compiled = Compiled::from_json(&fmu.compiled.to_json()).unwrap();
    compiled.model.doc = Some("bell\u{1}\u{7} & <tab>\there\nnext\r\u{ffff}".into());
    let u = compiled.model.variables.iter_mut().find(|v| v.name == "u").unwrap();
    u.doc = Some("the \"driving\" force\u{1b}[31m".into());
    u.unit = Some("N\u{0}".into());
    let xml = model_description(&compiled, "Controls", "{g}", FmuKind::Both);
    let bad: Vec<char> = xml.chars().filter(|c| !crate::description::is_xml_char(*c)).collect();
    assert!(bad.is_empty(), "characters XML 1.0 does not allow: {bad:?}");
    let mut reader = quick_xml::Reader::from_str(&xml);
    let mut attributes = std::collections::HashMap::new();
    loop {
        match reader.read_event().expect("well-formed XML") {
            quick_xml::events::Event::Eof => break,
            quick_xml::events::Event::Start(e) | quick_xml::events::Event::Empty(e) => {
                let tag = e.name().as_ref().to_string();
                let attrs: Vec<(String, String)> = e
                    .attributes()
                    .map(|a| {
                        let a = a.expect("a well-formed attribute");
                        let key = a.key.as_ref().to_string();
                        (
                            key,
                            a.normalized_value(quick_xml::XmlVersion::Explicit1_0)
                                .expect("valid references")
                                .into_owned(),
                        )
                    })
                    .collect();
                let name = attrs.iter().find(|(k, _)| k == "name").map(|(_, v)| v.clone()).unwrap_or_default();
                for (k, v) in attrs {
                    attributes.insert(format!("{tag}[{name}].{k}"), v);
                }
            }
            _ => {}
        }
    }
    assert_eq!(
        attributes["fmiModelDescription[].description"], "bell\u{fffd}\u{fffd} & <tab>\there\nnext\r\u{fffd}",
        "{xml}"
    );
    assert_eq!(attributes["ScalarVariable[u].description"], "the \"driving\" force\u{fffd}[31m");
    assert_eq!(attributes["Unit[N\u{fffd}].name"], "N\u{fffd}");
    let written = "description=\"bell\u{fffd}\u{fffd} &amp; &lt;tab&gt;&#9;here&#10;next&#13;\u{fffd}\"";
    assert!(xml.contains(written), "{xml}");
}

/// `--kind`'s spellings, read and written back; anything else is an
/// error that lists them.
#[test]
fn fmu_kinds_are_read_from_their_spellings() {
    for (text, kind, me, cs) in [
        ("me", FmuKind::ModelExchange, true, false),
        ("cs", FmuKind::CoSimulation, false, true),
        ("both", FmuKind::Both, true, true),
    ] {
        assert_eq!(text.parse::<FmuKind>(), Ok(kind));
        assert_eq!(kind.to_string(), text);
        assert_eq!((kind.model_exchange(), kind.co_simulation()), (me, cs), "{kind:?}");
    }
    assert_eq!("ME".parse::<FmuKind>(), Err("`cs`, `me` or `both`".to_string()));
    assert_eq!(FmuKind::Both.interfaces(), "Model Exchange and Co-Simulation");
}

/// The GUID changes with the model and is in the 8-4-4-4-12 form.
#[test]
fn guids_follow_the_model() {
    let (a, b) = (guid("{\"a\":1}"), guid("{\"a\":2}"));
    assert_ne!(a, b);
    assert_eq!(a.len(), 38);
    assert_eq!(a.matches('-').count(), 4);
}
