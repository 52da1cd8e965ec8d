//! vib-capi: the vibc runtime as a C library (`libvib.so`, header
//! `capi/include/vib.h`, generated from this file by cbindgen with
//! `capi/cbindgen.toml`: the doc comments of the exported items are the
//! header's documentation, so they are written for C callers).
//!
//! In: C calls with opaque handles and C strings. Out: status codes,
//! handles, numbers, and a per-thread error message. This layer must not
//! let a panic cross the FFI boundary (every entry point catches it), must
//! not trust a pointer it did not hand out (handles are registered with
//! their kind — model, session, results — and never reused; a handle of
//! another kind, a freed or a foreign one is an error, not a dereference),
//! and must not own any logic of its own beyond translating to
//! `vib_runtime::Compiled`.

use std::cell::RefCell;
use std::collections::{HashMap, HashSet};
use std::ffi::{c_char, c_int, c_long, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Mutex;
use vib_compiler::VarId;
use vib_runtime::{Compiled, Results};

/// A compiled model with the parameter and start values set through the API.
pub struct VibModel {
    compiled: Compiled,
    names: Vec<CString>,
    /// The parameters `vib_model_set_parameter` accepts, in the model's order.
    parameter_names: Vec<CString>,
    parameters: Vec<(VarId, f64)>,
    starts: Vec<(VarId, f64)>,
    /// The absolute tolerance of unknowns without a `nominal` (None: the
    /// runtime's default, 1e-8).
    atol: Option<f64>,
}

/// A simulation the caller advances step by step.
pub struct VibSession {
    session: vib_runtime::Session,
    /// The model's top-level inputs by name.
    inputs: Vec<(String, VarId)>,
}

/// One simulation's output.
pub struct VibResults {
    results: Results,
    names: Vec<CString>,
    /// The run's warnings, one line each (`W0502: …`).
    warnings: Vec<CString>,
}

/// The status code of success.
pub const VIB_OK: c_int = 0;
/// The status code of failure; `vib_last_error` says why and
/// `vib_last_error_kind` what kind of failure it was.
pub const VIB_ERROR: c_int = -1;

/// `vib_last_error_kind`: the last call on this thread succeeded (or none
/// was made).
pub const VIB_ERROR_NONE: c_int = 0;
/// `vib_last_error_kind`: an argument the call cannot use: a NULL, freed or
/// wrong-kind handle, a NULL output pointer, a string that is not UTF-8.
/// The caller's mistake; nothing was changed.
pub const VIB_ERROR_ARGUMENT: c_int = 1;
/// `vib_last_error_kind`: the model itself: its source does not compile
/// (the message has one `file:line:column: error[CODE]: …` line per
/// error), or its JSON is not a compiled model, is in another format
/// (compile it again), or is inconsistent.
pub const VIB_ERROR_MODEL: c_int = 2;
/// `vib_last_error_kind`: a name the model does not have, or one that is
/// not what the call needs (a parameter, an input, a settable start
/// value), or an index or column out of range.
pub const VIB_ERROR_NAME: c_int = 3;
/// `vib_last_error_kind`: a value out of range or not finite: a parameter
/// outside its `min`/`max` (E0308), a start value, times, a tolerance, an
/// output interval, a frequency.
pub const VIB_ERROR_VALUE: c_int = 4;
/// `vib_last_error_kind`: a linearization or modal analysis the model does
/// not admit at that point (singular, not converging, no state-space form).
pub const VIB_ERROR_ANALYSIS: c_int = 5;
/// `vib_last_error_kind`: a run stopped; the message starts with its code
/// (`E0501`…`E0507`) and says when. A session that failed cannot advance.
pub const VIB_ERROR_RUN: c_int = 6;
/// `vib_last_error_kind`: a bug in vibc, caught at the API's boundary
/// (please report it with the model).
pub const VIB_ERROR_INTERNAL: c_int = 7;

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
    static LAST_ERROR_KIND: std::cell::Cell<c_int> = const { std::cell::Cell::new(VIB_ERROR_NONE) };
}

/// Why a call failed: one of the `VIB_ERROR_*` kinds and the message.
#[derive(Debug)]
struct CallError {
    kind: c_int,
    message: String,
}

type CallResult<T> = Result<T, CallError>;

impl CallError {
    fn new(kind: c_int, message: impl Into<String>) -> CallError {
        CallError { kind, message: message.into() }
    }

    /// The same kind, with `prefix` before the message.
    fn context(self, prefix: &str) -> CallError {
        CallError { kind: self.kind, message: format!("{prefix}{}", self.message) }
    }
}

/// An argument check's message (a NULL or wrong handle or pointer, a bad
/// string).
impl From<String> for CallError {
    fn from(message: String) -> CallError {
        CallError::new(VIB_ERROR_ARGUMENT, message)
    }
}

impl From<&str> for CallError {
    fn from(message: &str) -> CallError {
        CallError::new(VIB_ERROR_ARGUMENT, message)
    }
}

/// The runtime's errors by variant: the mapping vib.h documents.
impl From<vib_runtime::Error> for CallError {
    fn from(e: vib_runtime::Error) -> CallError {
        use vib_runtime::Error as E;
        let kind = match &e {
            E::Model(_) => VIB_ERROR_MODEL,
            E::Name(_) => VIB_ERROR_NAME,
            E::Invalid(_) | E::Sweep(_) => VIB_ERROR_VALUE,
            E::Analysis(_) => VIB_ERROR_ANALYSIS,
            E::Run(r) | E::Simulation { error: r, .. } => run_kind(r),
            E::Exchange(_) => VIB_ERROR_RUN,
            _ => VIB_ERROR_INTERNAL,
        };
        CallError::new(kind, e.to_string())
    }
}

impl From<vib_runtime::CompileError> for CallError {
    fn from(e: vib_runtime::CompileError) -> CallError {
        CallError::new(VIB_ERROR_MODEL, e.to_string())
    }
}

/// A run that stopped; one refused at its start because a parameter's
/// value violates its bounds (E0308) is a value error.
fn run_kind(e: &vib_runtime::RunError) -> c_int {
    if e.diagnostic.code == "E0308" {
        VIB_ERROR_VALUE
    } else {
        VIB_ERROR_RUN
    }
}

impl From<vib_runtime::RunError> for CallError {
    fn from(e: vib_runtime::RunError) -> CallError {
        CallError::new(run_kind(&e), e.to_string())
    }
}

impl From<Box<vib_runtime::Failure>> for CallError {
    fn from(f: Box<vib_runtime::Failure>) -> CallError {
        CallError::new(run_kind(&f.error), f.to_string())
    }
}

/// A parameter that is not one, or not settable without compiling again.
impl From<vib_runtime::NotSettable> for CallError {
    fn from(e: vib_runtime::NotSettable) -> CallError {
        CallError::new(VIB_ERROR_NAME, e.to_string())
    }
}

/// A start value that is not one the initialization uses.
impl From<vib_runtime::StartNotSettable> for CallError {
    fn from(e: vib_runtime::StartNotSettable) -> CallError {
        CallError::new(VIB_ERROR_NAME, e.to_string())
    }
}

/// A name the model does not have, or not of the kind needed.
fn name_error(message: String) -> CallError {
    CallError::new(VIB_ERROR_NAME, message)
}

/// A value out of range or not finite.
fn value_error(message: String) -> CallError {
    CallError::new(VIB_ERROR_VALUE, message)
}

/// What a handle stands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Model,
    Session,
    Results,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Model => "model",
            Kind::Session => "session",
            Kind::Results => "results",
        }
    }
}

/// The types behind the opaque handles, each with its kind.
trait Handle {
    const KIND: Kind;
}
impl Handle for VibModel {
    const KIND: Kind = Kind::Model;
}
impl Handle for VibSession {
    const KIND: Kind = Kind::Session;
}
impl Handle for VibResults {
    const KIND: Kind = Kind::Results;
}

/// Everything the library has handed out and not yet freed.
///
/// A handle is a number, never reused, that stands for one object of one
/// kind: a handle of another kind, a freed handle (even once its memory
/// holds a new object) or a made-up one is found out by the lookup, not
/// dereferenced. Strings are the exception, because C reads them: they are
/// handed out as their addresses, and registered as strings.
#[derive(Default)]
struct Registry {
    /// Handle → its kind and the address of its object.
    handles: HashMap<usize, (Kind, usize)>,
    /// Addresses of the strings handed out.
    strings: HashSet<usize>,
    /// Handles handed out so far.
    issued: usize,
}

static REGISTRY: Mutex<Option<Registry>> = Mutex::new(None);

fn registry<R>(f: impl FnOnce(&mut Registry) -> R) -> R {
    // A panic never happens while the lock is held, but a poisoned lock
    // would still hold a consistent registry.
    let mut guard = REGISTRY.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    f(guard.get_or_insert_with(Registry::default))
}

impl Registry {
    /// Why `p` is not a live handle of kind `want`.
    fn mismatch(&self, p: usize, want: Kind) -> String {
        let want = want.name();
        match self.handles.get(&p) {
            Some((kind, _)) => format!("a {} handle was passed where a {want} handle is expected", kind.name()),
            None if self.strings.contains(&p) => {
                format!("a string returned by vibc was passed where a {want} handle is expected")
            }
            None => format!("not a live {want} handle (freed, or not returned by vibc)"),
        }
    }
}

/// Hands out a new handle for `b`.
fn register<T: Handle>(b: Box<T>) -> *mut T {
    let address = Box::into_raw(b) as usize;
    registry(|r| {
        r.issued += 1;
        // Multiples of 16, so that a handle looks like an aligned pointer
        // to debuggers and never equals NULL.
        let handle = r.issued * 16;
        r.handles.insert(handle, (T::KIND, address));
        handle as *mut T
    })
}

/// The object behind a live handle of `T`'s kind.
fn lookup<T: Handle>(p: *const T) -> CallResult<*mut T> {
    if p.is_null() {
        return Err(format!("the {} handle is NULL", T::KIND.name()).into());
    }
    registry(|r| match r.handles.get(&(p as usize)) {
        Some((kind, address)) if *kind == T::KIND => Ok(*address as *mut T),
        _ => Err(r.mismatch(p as usize, T::KIND).into()),
    })
}

/// Takes a live handle of `T`'s kind out of the registry (NULL: nothing).
fn unregister<T: Handle>(p: *mut T) -> Result<Option<Box<T>>, String> {
    if p.is_null() {
        return Ok(None);
    }
    let address = registry(|r| match r.handles.get(&(p as usize)) {
        Some((kind, _)) if *kind == T::KIND => Ok(r.handles.remove(&(p as usize)).map(|(_, a)| a)),
        _ => Err(r.mismatch(p as usize, T::KIND)),
    })?;
    // SAFETY: the address came from `Box::into_raw` in `register` for a `T`
    // (the kind says so) and left the registry exactly once, here.
    Ok(address.map(|a| unsafe { Box::from_raw(a as *mut T) }))
}

fn set_error(error: CallError) {
    let m = CString::new(error.message.replace('\0', " ")).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = m);
    LAST_ERROR_KIND.with(|k| k.set(error.kind));
}

fn clear_error() {
    LAST_ERROR.with(|e| *e.borrow_mut() = CString::default());
    LAST_ERROR_KIND.with(|k| k.set(VIB_ERROR_NONE));
}

/// Runs `f`, turning a panic into an error with `fallback` returned.
fn guard<R>(fallback: R, f: impl FnOnce() -> CallResult<R>) -> R {
    clear_error();
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(r)) => r,
        Ok(Err(error)) => {
            set_error(error);
            fallback
        }
        Err(_) => {
            set_error(CallError::new(VIB_ERROR_INTERNAL, "internal error in vibc (a bug; please report it)"));
            fallback
        }
    }
}

/// A C string argument as UTF-8.
fn text<'a>(s: *const c_char, what: &str) -> CallResult<&'a str> {
    if s.is_null() {
        return Err(format!("{what} is NULL").into());
    }
    // SAFETY: the caller passes a NUL-terminated string (the documented contract).
    unsafe { CStr::from_ptr(s) }.to_str().map_err(|_| format!("{what} is not UTF-8").into())
}

fn model_ref<'a>(m: *const VibModel) -> CallResult<&'a VibModel> {
    // SAFETY: a live model handle: its object is a VibModel we allocated.
    Ok(unsafe { &*lookup(m)? })
}

fn model_mut<'a>(m: *mut VibModel) -> CallResult<&'a mut VibModel> {
    // SAFETY: as above; the C API is not for concurrent use of one handle.
    Ok(unsafe { &mut *lookup(m)? })
}

fn results_ref<'a>(r: *const VibResults) -> CallResult<&'a VibResults> {
    // SAFETY: a live results handle: its object is VibResults we allocated.
    Ok(unsafe { &*lookup(r)? })
}

fn wrap(compiled: Compiled) -> *mut VibModel {
    let names = compiled.simulator().variable_names().map(|n| CString::new(n).unwrap_or_default()).collect();
    let vars = &compiled.model.variables;
    let parameter_names = (0..vars.len())
        .filter(|i| vib_runtime::parameters::settable_id(&compiled.model, VarId(*i as u32)).is_ok())
        .map(|i| CString::new(vars[i].name.as_str()).unwrap_or_default())
        .collect();
    register(Box::new(VibModel {
        compiled,
        names,
        parameter_names,
        parameters: Vec::new(),
        starts: Vec::new(),
        atol: None,
    }))
}

/// The last error on this thread, or "" if none. Never NULL; valid until
/// the next call on this thread.
#[no_mangle]
pub extern "C" fn vib_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// The kind of the last error on this thread: `VIB_ERROR_NONE` after a
/// call that succeeded, else one of `VIB_ERROR_ARGUMENT`, `_MODEL`,
/// `_NAME`, `_VALUE`, `_ANALYSIS`, `_RUN`, `_INTERNAL` (see each). Set by
/// every call, as `vib_last_error` is.
#[no_mangle]
pub extern "C" fn vib_last_error_kind() -> c_int {
    LAST_ERROR_KIND.with(|k| k.get())
}

/// Compiles `.vib` source text (`file_name` is used in messages; NULL:
/// `model.vib`). NULL on error.
#[no_mangle]
pub extern "C" fn vib_model_compile(source: *const c_char, file_name: *const c_char) -> *mut VibModel {
    guard(std::ptr::null_mut(), || {
        let src = text(source, "the source")?;
        let name = if file_name.is_null() { "model.vib" } else { text(file_name, "the file name")? };
        Ok(wrap(Compiled::from_source(name, src)?))
    })
}

/// Loads a model saved by `vib_model_to_json` (checked). NULL on error.
#[no_mangle]
pub extern "C" fn vib_model_from_json(json: *const c_char) -> *mut VibModel {
    guard(std::ptr::null_mut(), || Ok(wrap(Compiled::from_json(text(json, "the JSON")?)?)))
}

/// The compiled model as JSON (free with `vib_string_free`). NULL on error.
#[no_mangle]
pub extern "C" fn vib_model_to_json(model: *const VibModel) -> *mut c_char {
    guard(std::ptr::null_mut(), || {
        let m = model_ref(model)?;
        let s = CString::new(m.compiled.to_json()).map_err(|_| "the JSON contains a NUL byte".to_string())?;
        let p = s.into_raw();
        registry(|r| r.strings.insert(p as usize));
        Ok(p)
    })
}

/// Frees a string the library returned as `char *` (`vib_model_to_json`,
/// `vib_model_operating_point`); NULL is a no-op.
// Not `unsafe`: the pointer is dereferenced only if the library handed it
// out and has not freed it (it is looked up in the registry first).
#[allow(clippy::not_unsafe_ptr_arg_deref)]
#[no_mangle]
pub extern "C" fn vib_string_free(s: *mut c_char) {
    guard((), || {
        if s.is_null() {
            return Ok(());
        }
        registry(|r| {
            if r.strings.remove(&(s as usize)) {
                return Ok(());
            }
            Err(match r.handles.get(&(s as usize)) {
                Some((kind, _)) => format!("a {} handle was passed to vib_string_free", kind.name()),
                None => "not a live string returned by vibc (freed, or not from vibc)".to_string(),
            })
        })?;
        // SAFETY: `s` came from `CString::into_raw` in `vib_model_to_json`
        // and was registered; it is released exactly once, here.
        drop(unsafe { CString::from_raw(s) });
        Ok(())
    })
}

/// Frees a model; NULL is a no-op.
#[no_mangle]
pub extern "C" fn vib_model_free(model: *mut VibModel) {
    guard((), || {
        drop(unregister(model)?);
        Ok(())
    })
}

/// How many variables a simulation records (0 for an invalid handle).
#[no_mangle]
pub extern "C" fn vib_model_variable_count(model: *const VibModel) -> usize {
    guard(0, || Ok(model_ref(model)?.names.len()))
}

/// The name of recorded variable `index`, in the order a simulation
/// records them (borrowed: valid while the model lives), or NULL.
#[no_mangle]
pub extern "C" fn vib_model_variable_name(model: *const VibModel, index: usize) -> *const c_char {
    guard(std::ptr::null(), || {
        let m = model_ref(model)?;
        m.names
            .get(index)
            .map(|n| n.as_ptr())
            .ok_or_else(|| name_error(format!("variable index {index} is out of range ({} variables)", m.names.len())))
    })
}

/// How many parameters can change at run time, without compiling again
/// (the non-structural ones; 0 for an invalid handle).
#[no_mangle]
pub extern "C" fn vib_model_parameter_count(model: *const VibModel) -> usize {
    guard(0, || Ok(model_ref(model)?.parameter_names.len()))
}

/// The name of run-time parameter `index` (borrowed: valid while the
/// model lives), or NULL.
#[no_mangle]
pub extern "C" fn vib_model_parameter_name(model: *const VibModel, index: usize) -> *const c_char {
    guard(std::ptr::null(), || {
        let m = model_ref(model)?;
        m.parameter_names.get(index).map(|n| n.as_ptr()).ok_or_else(|| {
            name_error(format!("parameter index {index} is out of range ({} parameters)", m.parameter_names.len()))
        })
    })
}

/// Sets a non-structural parameter's value for the following simulations,
/// without compiling again (its bounds are checked at once, E0308).
#[no_mangle]
pub extern "C" fn vib_model_set_parameter(model: *mut VibModel, name: *const c_char, value: f64) -> c_int {
    guard(VIB_ERROR, || {
        let m = model_mut(model)?;
        let name = text(name, "the parameter name")?;
        if !value.is_finite() {
            return Err(value_error(format!("the value for `{name}` is not finite")));
        }
        let id = m.compiled.parameter(name).map_err(|e| CallError::from(e).context(&format!("`{name}`: ")))?;
        vib_runtime::parameters::check_value(&m.compiled.model, id, value)?;
        vib_runtime::parameters::check_bounds(&m.compiled.model, id, value)?;
        m.parameters.retain(|(v, _)| *v != id);
        m.parameters.push((id, value));
        Ok(VIB_OK)
    })
}

/// Sets the absolute tolerance of the following simulations for the
/// unknowns whose variables have no `nominal` (those with one get
/// rtol·|nominal|); 0 restores the default (1e-8).
#[no_mangle]
pub extern "C" fn vib_model_set_absolute_tolerance(model: *mut VibModel, atol: f64) -> c_int {
    guard(VIB_ERROR, || {
        let m = model_mut(model)?;
        if !(atol >= 0.0 && atol.is_finite()) {
            return Err(value_error(format!(
                "the absolute tolerance must be positive, or 0 for the default (it is {atol})"
            )));
        }
        m.atol = (atol > 0.0).then_some(atol);
        Ok(VIB_OK)
    })
}

/// The value a simulation would use for a parameter (of any parameter,
/// structural or not).
///
/// # Safety
/// `value` is NULL (an error) or points to a writable double.
#[no_mangle]
pub unsafe extern "C" fn vib_model_get_parameter(
    model: *const VibModel,
    name: *const c_char,
    value: *mut f64,
) -> c_int {
    guard(VIB_ERROR, || {
        let m = model_ref(model)?;
        let name = text(name, "the parameter name")?;
        if value.is_null() {
            return Err("the output pointer is NULL".into());
        }
        let vars = &m.compiled.model.variables;
        let i = vars
            .iter()
            .position(|v| v.name == name)
            .ok_or_else(|| name_error(format!("the model has no variable `{name}`")))?;
        let x = m.values().value[i];
        if x.is_nan() {
            return Err(name_error(format!("`{name}` is not a parameter")));
        }
        // SAFETY: checked non-NULL; the caller passes a writable double.
        unsafe { *value = x };
        Ok(VIB_OK)
    })
}

/// Sets the start value of a variable for the following simulations,
/// without compiling again. It is the variable's initial value when the
/// initialization fixes it there (`fixed = true`, or a state), else the
/// first guess of the initialization's iteration. A start value the
/// initialization does not use (a parameter's, or that of a variable that
/// is always a known constant) is an error.
#[no_mangle]
pub extern "C" fn vib_model_set_start(model: *mut VibModel, name: *const c_char, value: f64) -> c_int {
    guard(VIB_ERROR, || {
        let m = model_mut(model)?;
        let name = text(name, "the variable name")?;
        if !value.is_finite() {
            return Err(value_error(format!("the start value for `{name}` is not finite")));
        }
        let (id, _) = m
            .compiled
            .start_value(name)
            .map_err(|e| CallError::from(e).context(&format!("the start value of `{name}`: ")))?;
        m.starts.retain(|(v, _)| *v != id);
        m.starts.push((id, value));
        Ok(VIB_OK)
    })
}

/// The start value a simulation would use for a variable (set, or the
/// model's, evaluated with the parameters set).
///
/// # Safety
/// `value` is NULL (an error) or points to a writable double.
#[no_mangle]
pub unsafe extern "C" fn vib_model_get_start(model: *const VibModel, name: *const c_char, value: *mut f64) -> c_int {
    guard(VIB_ERROR, || {
        let m = model_ref(model)?;
        let name = text(name, "the variable name")?;
        if value.is_null() {
            return Err("the output pointer is NULL".into());
        }
        let (id, _) = m
            .compiled
            .start_value(name)
            .map_err(|e| CallError::from(e).context(&format!("the start value of `{name}`: ")))?;
        let x = m.values().start[id.0 as usize];
        // SAFETY: checked non-NULL; the caller passes a writable double.
        unsafe { *value = x };
        Ok(VIB_OK)
    })
}

impl VibModel {
    /// The parameter and start values a simulation would use.
    fn values(&self) -> vib_runtime::Values {
        let mut pool = self.compiled.system.pool.clone();
        vib_runtime::parameters::evaluate(&self.compiled.model, &mut pool, &self.parameters, &self.starts)
    }

    /// The model's experiment with the values set through the API: the
    /// operating point of the analyses.
    fn analysis_experiment(&self) -> vib_runtime::Experiment {
        let mut exp = self.compiled.experiment();
        exp.parameters = self.parameters.clone();
        exp.starts = self.starts.clone();
        exp
    }

    /// The experiment from `t0` to `t1`, output every `dt`, at `rtol` (0:
    /// the model's), with the values set through the API.
    fn experiment(&self, t0: f64, t1: f64, dt: f64, rtol: f64) -> CallResult<vib_runtime::Experiment> {
        if !(t0.is_finite() && t1.is_finite() && t1 > t0) {
            return Err(value_error(format!("the stop time ({t1}) must be after the start time ({t0})")));
        }
        if !(rtol == 0.0 || (rtol > 0.0 && rtol < 1.0)) {
            return Err(value_error(format!(
                "the tolerance must be 0 (the model's) or between 0 and 1 (it is {rtol})"
            )));
        }
        let mut exp = self.compiled.experiment();
        (exp.start, exp.stop, exp.interval) = (t0, t1, dt);
        if rtol > 0.0 {
            exp.solver.rtol = rtol;
        }
        if let Some(atol) = self.atol {
            exp.solver.atol = atol;
        }
        exp.parameters = self.parameters.clone();
        exp.starts = self.starts.clone();
        Ok(exp)
    }
}

/// The `count` lowest modes of the model linearized at its initial point
/// (with the parameter and start values set): undamped natural
/// frequencies ω_n (rad/s) and damping ratios ζ (NaN where a mode has
/// none: rigid-body, unstable), sorted by ω_n. `*found` is how many were
/// written (fewer if the model has fewer).
///
/// # Safety
/// `omega_n` and `zeta` point to `count` writable doubles (or are NULL
/// with `count` 0), `found` to a writable `size_t`.
#[no_mangle]
pub unsafe extern "C" fn vib_model_modes(
    model: *mut VibModel,
    count: usize,
    omega_n: *mut f64,
    zeta: *mut f64,
    found: *mut usize,
) -> c_int {
    guard(VIB_ERROR, || {
        let m = model_mut(model)?;
        if found.is_null() || (count > 0 && (omega_n.is_null() || zeta.is_null())) {
            return Err("an output pointer is NULL".into());
        }
        let exp = m.analysis_experiment();
        let lin = vib_runtime::linear::linearize_sparse(
            &m.compiled.model,
            &[],
            &[],
            vib_runtime::linear::OperatingPoint::Start,
            &exp,
        )?;
        let modes = if lin.a.nrows() == lin.states.len() {
            vib_runtime::linear::modes(&lin)?
        } else {
            vib_runtime::modal::lowest_modes(&lin, count)?
        };
        let n = modes.len().min(count);
        for (k, mode) in modes.iter().take(n).enumerate() {
            // SAFETY: k < count, the caller's arrays hold count doubles.
            unsafe {
                *omega_n.add(k) = mode.omega_n;
                *zeta.add(k) = mode.zeta.unwrap_or(f64::NAN);
            }
        }
        // SAFETY: checked non-NULL.
        unsafe { *found = n };
        Ok(VIB_OK)
    })
}

/// The frequency response G(jω) from `input` (an input connector
/// variable, cut from what drives it, or a parameter) to `output` (any
/// variable) at the model's initial point, at `n` frequencies `omegas`
/// (rad/s): real and imaginary parts.
///
/// # Safety
/// `omegas`, `re` and `im` point to `n` doubles (`re`, `im` writable).
#[no_mangle]
pub unsafe extern "C" fn vib_model_freqresp(
    model: *mut VibModel,
    input: *const c_char,
    output: *const c_char,
    n: usize,
    omegas: *const f64,
    re: *mut f64,
    im: *mut f64,
) -> c_int {
    guard(VIB_ERROR, || {
        let m = model_mut(model)?;
        let (input, output) = (text(input, "the input name")?, text(output, "the output name")?);
        if n > 0 && (omegas.is_null() || re.is_null() || im.is_null()) {
            return Err("an array pointer is NULL".into());
        }
        // SAFETY: n doubles, checked non-NULL.
        let w: Vec<f64> = (0..n).map(|k| unsafe { *omegas.add(k) }).collect();
        if let Some(bad) = w.iter().find(|x| !x.is_finite()) {
            return Err(value_error(format!("the frequency {bad} is not finite")));
        }
        let exp = m.analysis_experiment();
        let lin = vib_runtime::linear::linearize_sparse(
            &m.compiled.model,
            &[input.to_string()],
            &[output.to_string()],
            vib_runtime::linear::OperatingPoint::Start,
            &exp,
        )?;
        for (k, g) in vib_runtime::linear::frequency_response(&lin, 0, 0, &w).into_iter().enumerate() {
            // SAFETY: k < n, the caller's arrays hold n doubles.
            unsafe {
                *re.add(k) = g.re;
                *im.add(k) = g.im;
            }
        }
        Ok(VIB_OK)
    })
}

/// The operating point that `vib_model_modes` (`input` NULL) or
/// `vib_model_freqresp` (`input` its input) linearizes about, as JSON
/// (free with `vib_string_free`): `{"at", "time", "inputs": [{"name",
/// "value", "source", "driver", "frozen", "analysed"}], "states",
/// "moved", "warnings": [{"code", "message", "hint"}]}`. It is the model's
/// initial point; a cut input is held at its driver's value at the start
/// time, and a driver that varies with time is frozen there (`frozen`),
/// with a W0501 warning when that changes the result (a nonlinear model).
/// NULL on error.
#[no_mangle]
pub extern "C" fn vib_model_operating_point(model: *mut VibModel, input: *const c_char) -> *mut c_char {
    guard(std::ptr::null_mut(), || {
        let m = model_mut(model)?;
        let inputs: Vec<String> =
            if input.is_null() { Vec::new() } else { vec![text(input, "the input name")?.to_string()] };
        let exp = m.analysis_experiment();
        let lin = vib_runtime::linear::linearize_sparse(
            &m.compiled.model,
            &inputs,
            &[],
            vib_runtime::linear::OperatingPoint::Start,
            &exp,
        )?;
        let s = CString::new(serde_json::to_string(&lin.operating_point_view()).unwrap_or_default())
            .map_err(|_| "the JSON contains a NUL byte".to_string())?;
        let p = s.into_raw();
        registry(|r| r.strings.insert(p as usize));
        Ok(p)
    })
}

/// Simulates from `t0` to `t1` with output every `dt` (`rtol`: the
/// relative tolerance, 0 for the model's). NULL on failure;
/// `vib_last_error` says why.
#[no_mangle]
pub extern "C" fn vib_simulate(model: *mut VibModel, t0: f64, t1: f64, dt: f64, rtol: f64) -> *mut VibResults {
    guard(std::ptr::null_mut(), || {
        let m = model_mut(model)?;
        if !(dt.is_finite() && dt > 0.0 && (t1 - t0) / dt <= 1e8) {
            return Err(value_error(format!(
                "the output interval must be positive and give at most 10^8 points (it is {dt})"
            )));
        }
        let exp = m.experiment(t0, t1, dt, rtol)?;
        let results = m.compiled.simulate(&exp)?;
        let names = results.names.iter().map(|n| CString::new(n.as_str()).unwrap_or_default()).collect();
        let warnings = results
            .warnings
            .iter()
            .map(|w| CString::new(vib_runtime::report::one_line(w)).unwrap_or_default())
            .collect();
        Ok(register(Box::new(VibResults { results, names, warnings })))
    })
}

/// Starts a simulation from `t0` (consistent initial values) that
/// `vib_session_advance` moves forward, up to `t1` (`rtol` as for
/// `vib_simulate`). NULL on failure.
#[no_mangle]
pub extern "C" fn vib_session_start(model: *mut VibModel, t0: f64, t1: f64, rtol: f64) -> *mut VibSession {
    guard(std::ptr::null_mut(), || {
        let m = model_mut(model)?;
        let exp = m.experiment(t0, t1, t1 - t0, rtol)?;
        let session = m.compiled.simulator().start(&exp)?;
        let vars = &m.compiled.model.variables;
        let inputs = (0..vars.len())
            .filter(|i| vars[*i].external_input)
            .map(|i| (vars[i].name.clone(), VarId(i as u32)))
            .collect();
        Ok(register(Box::new(VibSession { session, inputs })))
    })
}

fn session_mut<'a>(s: *mut VibSession) -> CallResult<&'a mut VibSession> {
    // SAFETY: a live session handle: its object is a VibSession we allocated.
    Ok(unsafe { &mut *lookup(s)? })
}

/// Integrates to `t`, any later time up to the stop time (events are
/// handled on the way).
#[no_mangle]
pub extern "C" fn vib_session_advance(session: *mut VibSession, t: f64) -> c_int {
    guard(VIB_ERROR, || {
        let s = session_mut(session)?;
        if !t.is_finite() {
            return Err(value_error("the time is not finite".to_string()));
        }
        s.session.advance_to(t)?;
        Ok(VIB_OK)
    })
}

/// Sets a top-level `input` of the model from the session's current time
/// on (held until set again; the integration restarts there).
#[no_mangle]
pub extern "C" fn vib_session_set_input(session: *mut VibSession, name: *const c_char, value: f64) -> c_int {
    guard(VIB_ERROR, || {
        let s = session_mut(session)?;
        let name = text(name, "the input name")?;
        let Some(&(_, id)) = s.inputs.iter().find(|(n, _)| n == name) else {
            let known: Vec<&str> = s.inputs.iter().map(|(n, _)| n.as_str()).collect();
            return Err(name_error(format!(
                "`{name}` is not an input of the model (its inputs: {})",
                if known.is_empty() { "none".to_string() } else { known.join(", ") }
            )));
        };
        s.session.set_input(id, value).map_err(|e| CallError::from(e).context(&format!("`{name}`: ")))?;
        Ok(VIB_OK)
    })
}

/// The session's current time (NaN for an invalid handle).
#[no_mangle]
pub extern "C" fn vib_session_time(session: *mut VibSession) -> f64 {
    guard(f64::NAN, || Ok(session_mut(session)?.session.time()))
}

/// The value of a variable at the session's current time.
///
/// # Safety
/// `value` is NULL (an error) or points to a writable double.
#[no_mangle]
pub unsafe extern "C" fn vib_session_get(session: *mut VibSession, name: *const c_char, value: *mut f64) -> c_int {
    guard(VIB_ERROR, || {
        let s = session_mut(session)?;
        let name = text(name, "the variable name")?;
        if value.is_null() {
            return Err("the output pointer is NULL".into());
        }
        let k = s
            .session
            .names()
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| name_error(format!("no variable `{name}`")))?;
        let x = s.session.values()[k];
        // SAFETY: checked non-NULL; the caller passes a writable double.
        unsafe { *value = x };
        Ok(VIB_OK)
    })
}

/// Frees a session; NULL is a no-op.
#[no_mangle]
pub extern "C" fn vib_session_free(session: *mut VibSession) {
    guard((), || {
        drop(unregister(session)?);
        Ok(())
    })
}

/// Frees results; NULL is a no-op.
#[no_mangle]
pub extern "C" fn vib_results_free(results: *mut VibResults) {
    guard((), || {
        drop(unregister(results)?);
        Ok(())
    })
}

/// The number of output points (0 for an invalid handle).
#[no_mangle]
pub extern "C" fn vib_results_rows(results: *const VibResults) -> usize {
    guard(0, || results_ref(results).map(|r| r.results.times.len()))
}

/// The number of recorded variables (0 for an invalid handle).
#[no_mangle]
pub extern "C" fn vib_results_columns(results: *const VibResults) -> usize {
    guard(0, || results_ref(results).map(|r| r.names.len()))
}

/// The name of a column (borrowed: valid while the results live), or NULL.
#[no_mangle]
pub extern "C" fn vib_results_name(results: *const VibResults, column: usize) -> *const c_char {
    guard(std::ptr::null(), || {
        let r = results_ref(results)?;
        r.names.get(column).map(|n| n.as_ptr()).ok_or_else(|| name_error(format!("column {column} is out of range")))
    })
}

/// The time of an output point, or NaN for an index out of range.
#[no_mangle]
pub extern "C" fn vib_results_time(results: *const VibResults, row: usize) -> f64 {
    guard(f64::NAN, || {
        let r = results_ref(results)?;
        r.results.times.get(row).copied().ok_or_else(|| name_error(format!("row {row} is out of range")))
    })
}

/// The value of `column` at output point `row`, or NaN for an index out
/// of range.
#[no_mangle]
pub extern "C" fn vib_results_value(results: *const VibResults, row: usize, column: usize) -> f64 {
    guard(f64::NAN, || {
        let r = results_ref(results)?;
        if row >= r.results.times.len() || column >= r.names.len() {
            return Err(name_error(format!("({row}, {column}) is out of range")));
        }
        Ok(r.results.row(row)[column])
    })
}

/// The index of a column by name, or −1.
#[no_mangle]
pub extern "C" fn vib_results_find(results: *const VibResults, name: *const c_char) -> c_long {
    guard(-1, || {
        let r = results_ref(results)?;
        let name = text(name, "the name")?;
        r.results
            .names
            .iter()
            .position(|n| n == name)
            .map(|k| k as c_long)
            .ok_or_else(|| name_error(format!("no column `{name}`")))
    })
}

/// How many warnings the run gave (W05xx: a bound left, a motion too
/// small for the tolerances, …); 0 for a bad handle.
#[no_mangle]
pub extern "C" fn vib_results_warning_count(results: *const VibResults) -> usize {
    guard(0, || Ok(results_ref(results)?.warnings.len()))
}

/// Warning `index` as one line (`W0502: …`), borrowed: valid while the
/// results live; NULL if out of range.
#[no_mangle]
pub extern "C" fn vib_results_warning(results: *const VibResults, index: usize) -> *const c_char {
    guard(std::ptr::null(), || {
        let r = results_ref(results)?;
        r.warnings
            .get(index)
            .map(|w| w.as_ptr())
            .ok_or_else(|| name_error(format!("warning {index} of {}", r.warnings.len())))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::c_void;

    fn last_error() -> String {
        // SAFETY: vib_last_error never returns NULL: it points to this
        // thread's current message (empty if none), a CString the library
        // keeps until the next call on this thread, which is after the copy.
        unsafe { CStr::from_ptr(vib_last_error()) }.to_string_lossy().into_owned()
    }

    /// Every failure says what kind it was (`vib_last_error_kind`), as
    /// vib.h documents the mapping of the runtime's errors; a call that
    /// succeeds clears it.
    #[test]
    fn each_failure_has_its_kind() {
        let src = CString::new(
            r#"model Smd
  import Translational.*;
  parameter Real k(min = 0) = 1000;
  Fixed wall;
  Spring spring(c = k);
  Mass mass(m = 1, s(start = 0.01, fixed = true), v(start = 0, fixed = true));
equation
  connect(wall.flange, spring.flange_a);
  connect(spring.flange_b, mass.flange_a);
end Smd;
"#,
        )
        .unwrap();
        let model = vib_model_compile(src.as_ptr(), std::ptr::null());
        assert!(!model.is_null(), "{}", last_error());
        assert_eq!(vib_last_error_kind(), VIB_ERROR_NONE);
        let kind_after = |status: c_int| {
            assert_eq!(status, VIB_ERROR, "the call fails");
            vib_last_error_kind()
        };
        assert_eq!(kind_after(vib_session_advance(std::ptr::null_mut(), 1.0)), VIB_ERROR_ARGUMENT);
        assert_eq!(kind_after(vib_model_set_parameter(model, c"nope".as_ptr(), 1.0)), VIB_ERROR_NAME);
        assert!(last_error().starts_with("`nope`: "), "{}", last_error());
        assert_eq!(kind_after(vib_model_set_parameter(model, c"k".as_ptr(), -1.0)), VIB_ERROR_VALUE);
        assert_eq!(kind_after(vib_model_set_parameter(model, c"k".as_ptr(), f64::NAN)), VIB_ERROR_VALUE);
        assert!(vib_simulate(model, 0.0, 1.0, -0.1, 0.0).is_null());
        assert_eq!(vib_last_error_kind(), VIB_ERROR_VALUE);
        assert_eq!(vib_model_set_parameter(model, c"k".as_ptr(), 2000.0), VIB_OK);
        assert_eq!(vib_last_error_kind(), VIB_ERROR_NONE, "a call that succeeds clears the kind");
        let bad = CString::new("model M\n  Reall x;\nend M;\n").unwrap();
        assert!(vib_model_compile(bad.as_ptr(), std::ptr::null()).is_null());
        assert_eq!(vib_last_error_kind(), VIB_ERROR_MODEL);
        assert!(vib_model_from_json(c"{".as_ptr()).is_null());
        assert_eq!(vib_last_error_kind(), VIB_ERROR_MODEL);
        // A run that stops: x' = x², which leaves every number at t = 1.
        let blowup =
            CString::new("model B\n  Real x(start = 1, fixed = true);\nequation\n  der(x) = x^2;\nend B;\n").unwrap();
        let b = vib_model_compile(blowup.as_ptr(), std::ptr::null());
        assert!(!b.is_null(), "{}", last_error());
        assert!(vib_simulate(b, 0.0, 2.0, 0.1, 0.0).is_null());
        assert_eq!(vib_last_error_kind(), VIB_ERROR_RUN, "{}", last_error());
        assert!(last_error().starts_with("E05"), "{}", last_error());
        vib_model_free(b);
        vib_model_free(model);
    }

    /// Parameter values set through the C API are checked as `vibc check`
    /// checks them: a parameter's own bounds when it is set, those of the
    /// parameters computed from it when a simulation starts (E0308).
    /// Warnings reach C too: a 20 nm motion at the default absolute
    /// tolerance is W0502, which `vib_model_set_absolute_tolerance` cures.
    #[test]
    fn parameter_checks_tolerances_and_warnings() {
        let src = CString::new(
            r#"model Shaken
  import Translational.*;
  parameter Real k(min = 0) = 1000;
  parameter Real soft(min = 0) = 2000 - k;
  Position base;
  Blocks.SineSource shake(amplitude = 1e-8, f = 15/(2*pi));
  SpringDamper mount(c = soft, d = 20);
  Mass mass(m = 10);
equation
  connect(shake.y, base.s_ref);
  connect(base.flange, mount.flange_a);
  connect(mount.flange_b, mass.flange_a);
end Shaken;
"#,
        )
        .unwrap();
        let model = vib_model_compile(src.as_ptr(), std::ptr::null());
        assert!(!model.is_null(), "{}", last_error());
        assert_eq!(vib_model_set_parameter(model, c"k".as_ptr(), -1.0), VIB_ERROR);
        assert_eq!(last_error(), "E0308: parameter `k` = -1 violates min = 0");
        assert_eq!(vib_model_set_parameter(model, c"k".as_ptr(), 3000.0), VIB_OK, "k itself is within its bounds");
        assert!(vib_simulate(model, 0.0, 1.0, 0.1, 0.0).is_null());
        assert!(last_error().starts_with("E0308: parameter `soft` = -1000 violates min = 0"), "{}", last_error());
        assert_eq!(vib_model_set_parameter(model, c"k".as_ptr(), 1000.0), VIB_OK);
        let results = vib_simulate(model, 0.0, 2.0, 0.01, 0.0);
        assert!(!results.is_null(), "{}", last_error());
        assert_eq!(vib_results_warning_count(results), 1);
        // SAFETY: warning 0 exists (the count is 1), so the pointer is not
        // NULL: a NUL-terminated string owned by `results`, still live.
        let w = unsafe { CStr::from_ptr(vib_results_warning(results, 0)) }.to_string_lossy().into_owned();
        assert!(w.starts_with("W0502: the motion of `mass.s`"), "{w}");
        assert!(vib_results_warning(results, 1).is_null());
        vib_results_free(results);
        assert_eq!(vib_model_set_absolute_tolerance(model, -1.0), VIB_ERROR);
        assert_eq!(vib_model_set_absolute_tolerance(model, 1e-16), VIB_OK);
        let results = vib_simulate(model, 0.0, 2.0, 0.01, 0.0);
        assert!(!results.is_null(), "{}", last_error());
        assert_eq!(vib_results_warning_count(results), 0, "resolved at atol = 1e-16");
        vib_results_free(results);
        vib_model_free(model);
    }

    /// A session's input set through the C API: 1 N (its start value) until
    /// t = 1, 3 N after; y follows a 1 N step at 0 plus a 2 N step at 1
    /// (m = 1, d = 10, c = 100, derived here). Unknown inputs are errors.
    #[test]
    fn session_inputs() {
        let src = CString::new(include_str!("../../tests/models/driven.vib")).unwrap();
        let model = vib_model_compile(src.as_ptr(), std::ptr::null());
        assert!(!model.is_null(), "{}", last_error());
        let session = vib_session_start(model, 0.0, 2.0, 1e-9);
        assert!(!session.is_null());
        // The driven model's step response (vib-testkit).
        let step = |force: f64, t: f64| vib_testkit::DRIVEN.step_response(force)(t);
        for i in 1..=8 {
            let t = 0.25 * i as f64;
            if i == 5 {
                assert_eq!(vib_session_set_input(session, c"u".as_ptr(), 3.0), VIB_OK);
            }
            assert_eq!(vib_session_advance(session, t), VIB_OK);
            let mut y = 0.0;
            // SAFETY: a writable local.
            assert_eq!(unsafe { vib_session_get(session, c"y".as_ptr(), &mut y) }, VIB_OK);
            let exact = step(1.0, t) + step(2.0, t - 1.0);
            assert!((y - exact).abs() < 1e-7, "y({t}) = {y} against {exact}");
        }
        assert_eq!(vib_session_set_input(session, c"mass.s".as_ptr(), 1.0), VIB_ERROR);
        let message = last_error();
        assert_eq!(message, "`mass.s` is not an input of the model (its inputs: u)");
        vib_session_free(session);
        vib_model_free(model);
    }

    /// A session of a model with events through the C API: a ball dropped
    /// from 1 m, restitution 0.8, `terminate` at the third impact. Derived
    /// here: impacts at t1 = √(2/g), then 2·0.8ⁿ·v1/g apart (v1 = g·t1);
    /// between them free flight. After the `terminate` the session stays
    /// at its time, and advancing further does not move it.
    #[test]
    fn a_session_with_events() {
        let src = CString::new(
            "model Ball\n  Real h(start = 1, fixed = true);\n  Real v(start = 0, fixed = true);\n  Integer n(start = 0, fixed = true);\nequation\n  der(h) = v;\n  der(v) = -9.81;\n  when h < 0 then\n    reinit(v, -0.8*pre(v));\n    n = pre(n) + 1;\n  end when;\n  when n >= 3 then\n    terminate(\"three bounces\");\n  end when;\nend Ball;\n",
        )
        .unwrap();
        let model = vib_model_compile(src.as_ptr(), std::ptr::null());
        assert!(!model.is_null(), "{}", last_error());
        let session = vib_session_start(model, 0.0, 3.0, 1e-10);
        assert!(!session.is_null(), "{}", last_error());
        let (g, e) = (9.81f64, 0.8f64);
        let t1 = (2.0 / g).sqrt();
        let v1 = g * t1;
        let impacts: Vec<f64> = (0..3)
            .scan(t1, |t, k| {
                let now = *t;
                *t += 2.0 * e.powi(k + 1) * v1 / g;
                Some(now)
            })
            .collect();
        // Height and bounce count at t, from the impacts.
        let exact = |t: f64| {
            let k = impacts.iter().filter(|ti| **ti <= t).count();
            if k == 0 {
                (1.0 - 0.5 * g * t * t, 0.0)
            } else {
                let (ti, up) = (impacts[k - 1], e.powi(k as i32) * v1);
                let s = t - ti;
                (up * s - 0.5 * g * s * s, k as f64)
            }
        };
        let get = |name: &std::ffi::CStr| {
            let mut x = f64::NAN;
            // SAFETY: a writable local.
            assert_eq!(unsafe { vib_session_get(session, name.as_ptr(), &mut x) }, VIB_OK, "{}", last_error());
            x
        };
        for t in [0.3, 0.8, 1.5] {
            assert_eq!(vib_session_advance(session, t), VIB_OK, "{}", last_error());
            let (h, n) = exact(t);
            assert!((get(c"h") - h).abs() < 1e-7 && get(c"n") == n, "t = {t}: h = {}, n = {}", get(c"h"), get(c"n"));
        }
        assert_eq!(vib_session_advance(session, 2.5), VIB_OK, "{}", last_error());
        let at = vib_session_time(session);
        assert!((at - impacts[2]).abs() < 1e-8, "terminated at {at}, the third impact is at {}", impacts[2]);
        assert_eq!(get(c"n"), 3.0);
        assert_eq!(vib_session_advance(session, 2.9), VIB_OK);
        assert_eq!(vib_session_time(session), at, "a terminated session stays where it ended");
        vib_session_free(session);
        vib_model_free(model);
    }

    /// One C API call of a random sequence.
    #[derive(Clone, Debug)]
    enum Call {
        SetParameter(usize, f64),
        SetStart(usize, f64),
        GetStart(usize),
        Simulate(f64, f64, f64, f64),
        Start(f64, f64),
        Advance(f64),
        SetInput(usize, f64),
        Get(usize),
        Results(usize, usize),
        Modes(usize),
        FreeSession,
        FreeResults,
        ToJson,
        FreeString,
        /// A handle from one slot passed to an entry point of another kind.
        Mixed(Slot, Api),
    }

    /// Where a handle of the test comes from.
    #[derive(Clone, Copy, Debug, PartialEq)]
    enum Slot {
        Model,
        Session,
        Results,
        String,
        /// A model handle freed at the start, whose memory later objects may reuse.
        FreedModel,
        /// An address vibc never handed out.
        Foreign,
    }

    /// An entry point, by the kind of handle it takes.
    #[derive(Clone, Copy, Debug, PartialEq)]
    enum Api {
        ModelVariableCount,
        ModelSetAbsoluteTolerance,
        ModelFree,
        SessionTime,
        SessionFree,
        ResultsRows,
        ResultsWarningCount,
        ResultsFree,
        StringFree,
    }

    impl Api {
        fn kind(self) -> &'static str {
            match self {
                Api::ModelVariableCount | Api::ModelSetAbsoluteTolerance | Api::ModelFree => "model",
                Api::SessionTime | Api::SessionFree => "session",
                Api::ResultsRows | Api::ResultsWarningCount | Api::ResultsFree => "results",
                Api::StringFree => "string",
            }
        }
    }

    /// The handles of one random sequence.
    struct Handles {
        model: *mut VibModel,
        session: *mut VibSession,
        results: *mut VibResults,
        json: *mut c_char,
        freed_model: *mut VibModel,
        foreign: *mut u64,
    }

    impl Handles {
        fn pointer(&self, slot: Slot) -> *mut c_void {
            match slot {
                Slot::Model => self.model.cast(),
                Slot::Session => self.session.cast(),
                Slot::Results => self.results.cast(),
                Slot::String => self.json.cast(),
                Slot::FreedModel => self.freed_model.cast(),
                Slot::Foreign => self.foreign.cast(),
            }
        }

        /// The message the C API must give for the handle in `slot` passed
        /// to `api`, worked out from what the slot holds.
        fn expected_error(&self, slot: Slot, api: Api) -> String {
            let holds = match slot {
                Slot::Model | Slot::FreedModel => "model",
                Slot::Session => "session",
                Slot::Results => "results",
                Slot::String => "string",
                Slot::Foreign => "",
            };
            let live = slot != Slot::FreedModel && slot != Slot::Foreign;
            match (api, live) {
                (Api::StringFree, true) => format!("a {holds} handle was passed to vib_string_free"),
                (Api::StringFree, false) => "not a live string returned by vibc (freed, or not from vibc)".to_string(),
                (_, true) if holds == "string" => {
                    format!("a string returned by vibc was passed where a {} handle is expected", api.kind())
                }
                (_, true) => format!("a {holds} handle was passed where a {} handle is expected", api.kind()),
                (_, false) => format!("not a live {} handle (freed, or not returned by vibc)", api.kind()),
            }
        }
    }

    /// Calls `api` with `p` (of whatever kind); true if it reported an error.
    fn call_with(api: Api, p: *mut c_void) -> bool {
        match api {
            Api::ModelVariableCount => vib_model_variable_count(p.cast()) == 0,
            Api::ModelFree => {
                vib_model_free(p.cast());
                true
            }
            Api::SessionTime => vib_session_time(p.cast()).is_nan(),
            Api::SessionFree => {
                vib_session_free(p.cast());
                true
            }
            Api::ResultsRows => vib_results_rows(p.cast()) == 0,
            Api::ResultsWarningCount => vib_results_warning_count(p.cast()) == 0,
            Api::ModelSetAbsoluteTolerance => vib_model_set_absolute_tolerance(p.cast(), 1e-9) == VIB_ERROR,
            Api::ResultsFree => {
                vib_results_free(p.cast());
                true
            }
            Api::StringFree => {
                vib_string_free(p.cast());
                true
            }
        }
    }

    const NAMES: [&str; 6] = ["springDamper.c", "mass.s", "mass.v", "u", "nope", "sd.c"];

    fn call() -> impl proptest::strategy::Strategy<Value = Call> {
        use proptest::prelude::*;
        let number =
            prop_oneof![-5.0..5.0f64, Just(0.0), Just(f64::NAN), Just(f64::INFINITY), Just(1e300), Just(1e-300)];
        let name = 0..NAMES.len();
        prop_oneof![
            (name.clone(), number.clone()).prop_map(|(n, x)| Call::SetParameter(n, x)),
            (name.clone(), number.clone()).prop_map(|(n, x)| Call::SetStart(n, x)),
            name.clone().prop_map(Call::GetStart),
            (number.clone(), number.clone(), number.clone(), number.clone())
                .prop_map(|(a, b, c, d)| Call::Simulate(a, b, c, d)),
            (number.clone(), number.clone()).prop_map(|(a, b)| Call::Start(a, b)),
            number.clone().prop_map(Call::Advance),
            (name.clone(), number).prop_map(|(n, x)| Call::SetInput(n, x)),
            name.prop_map(Call::Get),
            (0..30usize, 0..30usize).prop_map(|(r, c)| Call::Results(r, c)),
            (0..4usize).prop_map(Call::Modes),
            Just(Call::FreeSession),
            Just(Call::FreeResults),
            Just(Call::ToJson),
            Just(Call::FreeString),
            (
                prop_oneof![
                    Just(Slot::Model),
                    Just(Slot::Session),
                    Just(Slot::Results),
                    Just(Slot::String),
                    Just(Slot::FreedModel),
                    Just(Slot::Foreign)
                ],
                prop_oneof![
                    Just(Api::ModelVariableCount),
                    Just(Api::ModelSetAbsoluteTolerance),
                    Just(Api::ModelFree),
                    Just(Api::SessionTime),
                    Just(Api::SessionFree),
                    Just(Api::ResultsRows),
                    Just(Api::ResultsWarningCount),
                    Just(Api::ResultsFree),
                    Just(Api::StringFree)
                ]
            )
                .prop_map(|(slot, api)| Call::Mixed(slot, api)),
        ]
    }

    /// Any sequence of C API calls with any numbers (NaN, huge, negative
    /// times), unknown names, out-of-range indices, freed and NULL handles,
    /// on Example 1 and on a model with an input, never panics: no call
    /// leaves the internal-error message a caught panic becomes. Handles of
    /// every kind are passed where another kind is expected, and freed and
    /// foreign ones too (a freed model's memory may hold a later session or
    /// results): each is an error naming what was passed, and leaves the
    /// handle as it was (they are all freed at the end without an error).
    #[test]
    fn random_call_sequences_never_panic() {
        use proptest::prelude::*;
        let sources = [
            CString::new(include_str!("../../examples/spring_mass_damper.vib")).unwrap(),
            CString::new(include_str!("../../tests/models/driven.vib")).unwrap(),
        ];
        let config = ProptestConfig { cases: 48, ..ProptestConfig::default() };
        proptest!(config, |(which in 0..2usize, calls in proptest::collection::vec(call(), 1..20))| {
            let freed_model = vib_model_compile(sources[which].as_ptr(), std::ptr::null());
            vib_model_free(freed_model);
            let model = vib_model_compile(sources[which].as_ptr(), std::ptr::null());
            prop_assert!(!model.is_null());
            let mut foreign = 7u64;
            let mut h = Handles {
                model,
                session: vib_session_start(model, 0.0, 1.0, 0.0),
                results: vib_simulate(model, 0.0, 1.0, 0.1, 0.0),
                json: vib_model_to_json(model),
                freed_model,
                foreign: &mut foreign,
            };
            prop_assert!(!h.session.is_null() && !h.results.is_null() && !h.json.is_null());
            let names: Vec<CString> = NAMES.iter().map(|n| CString::new(*n).unwrap()).collect();
            for k in &calls {
                let (mut x, mut found) = (0.0, 0usize);
                let (mut w, mut z) = ([0.0; 4], [0.0; 4]);
                // SAFETY: every out pointer is a live local of the right size.
                unsafe {
                    match k {
                        Call::SetParameter(n, v) => { vib_model_set_parameter(model, names[*n].as_ptr(), *v); }
                        Call::SetStart(n, v) => { vib_model_set_start(model, names[*n].as_ptr(), *v); }
                        Call::GetStart(n) => { vib_model_get_start(model, names[*n].as_ptr(), &mut x); }
                        Call::Simulate(a, b, c, d) => {
                            // Keep the runs short: at most 10^4 output points.
                            if (b - a).abs() / c.abs().max(1e-300) <= 1e4 {
                                vib_results_free(h.results);
                                h.results = vib_simulate(model, *a, *b, *c, *d);
                            }
                        }
                        Call::Start(a, b) => {
                            vib_session_free(h.session);
                            h.session = vib_session_start(model, *a, *b, 0.0);
                        }
                        Call::Advance(t) => { vib_session_advance(h.session, *t); }
                        Call::SetInput(n, v) => { vib_session_set_input(h.session, names[*n].as_ptr(), *v); }
                        Call::Get(n) => { vib_session_get(h.session, names[*n].as_ptr(), &mut x); }
                        Call::Results(r, c) => {
                            vib_results_value(h.results, *r, *c);
                            vib_results_time(h.results, *r);
                            vib_results_name(h.results, *c);
                        }
                        Call::Modes(n) => { vib_model_modes(model, *n, w.as_mut_ptr(), z.as_mut_ptr(), &mut found); }
                        Call::FreeSession => {
                            vib_session_free(h.session);
                            h.session = std::ptr::null_mut();
                        }
                        Call::FreeResults => {
                            vib_results_free(h.results);
                            h.results = std::ptr::null_mut();
                        }
                        Call::ToJson => {
                            vib_string_free(h.json);
                            h.json = vib_model_to_json(model);
                        }
                        Call::FreeString => {
                            vib_string_free(h.json);
                            h.json = std::ptr::null_mut();
                        }
                        Call::Mixed(slot, api) => {
                            let p = h.pointer(*slot);
                            let same_kind = matches!((slot, api.kind()), (Slot::Model, "model") | (Slot::Session, "session") | (Slot::Results, "results") | (Slot::String, "string"));
                            // Right-kind calls are the rest of the sequence; NULL is covered there too.
                            if !same_kind && !p.is_null() {
                                prop_assert!(call_with(*api, p), "{api:?} accepted a {slot:?} handle");
                                let message = CStr::from_ptr(vib_last_error()).to_string_lossy().into_owned();
                                prop_assert_eq!(message, h.expected_error(*slot, *api), "{:?} given a {:?} handle", api, slot);
                            }
                        }
                    }
                }
                let message = last_error();
                prop_assert!(!message.contains("internal error"), "{k:?}: {message} after {calls:?}");
            }
            // Every handle still live is freed without an error: no wrong-kind call took it.
            vib_session_free(h.session);
            prop_assert_eq!(last_error(), "");
            vib_results_free(h.results);
            prop_assert_eq!(last_error(), "");
            vib_string_free(h.json);
            prop_assert_eq!(last_error(), "");
            vib_model_free(model);
            prop_assert_eq!(last_error(), "");
        });
    }

    /// A freed handle stays invalid when a new object of the same kind
    /// takes its memory: the new model works through its own handle, the
    /// old one is an error (not a silent alias of the new model).
    #[test]
    fn freed_handles_stay_invalid_when_their_memory_is_reused() {
        let src = CString::new(include_str!("../../examples/spring_mass_damper.vib")).unwrap();
        let old = vib_model_compile(src.as_ptr(), std::ptr::null());
        let old_count = vib_model_variable_count(old);
        assert!(old_count > 0);
        vib_model_free(old);
        let new = vib_model_compile(src.as_ptr(), std::ptr::null());
        assert_eq!(vib_model_variable_count(new), old_count);
        assert_eq!(vib_model_variable_count(old), 0);
        let message = last_error();
        assert_eq!(message, "not a live model handle (freed, or not returned by vibc)");
        vib_model_free(old);
        assert_eq!(
            vib_model_variable_count(new),
            old_count,
            "freeing the stale handle again did not free the new model"
        );
        vib_model_free(new);
    }

    /// Example 1's mode and frequency response through the C API, against
    /// m x'' + c x' + k x = F: ω_n = √(k/m), ζ = c/(2√(km)), and
    /// G(jω) = 1/(k − mω² + jcω), derived here, with k set to 2000.
    #[test]
    fn modes_and_frequency_responses() {
        let src = CString::new(include_str!("../../examples/spring_mass_damper.vib")).unwrap();
        let model = vib_model_compile(src.as_ptr(), std::ptr::null());
        assert_eq!(vib_model_set_parameter(model, c"springDamper.c".as_ptr(), 2000.0), VIB_OK);
        let (m, c, k) = (10.0f64, 100.0f64, 2000.0f64);
        let (mut w, mut z, mut found) = ([0.0; 3], [0.0; 3], 0usize);
        // SAFETY: three writable doubles each, a writable size_t.
        assert_eq!(unsafe { vib_model_modes(model, 3, w.as_mut_ptr(), z.as_mut_ptr(), &mut found) }, VIB_OK);
        assert_eq!(found, 1, "one degree of freedom");
        assert!(
            (w[0] - (k / m).sqrt()).abs() < 1e-9 && (z[0] - c / (2.0 * (k * m).sqrt())).abs() < 1e-12,
            "{w:?} {z:?}"
        );
        let omegas = [1.0, 10.0, (k / m).sqrt(), 50.0];
        let (mut re, mut im) = ([0.0; 4], [0.0; 4]);
        assert_eq!(
            // SAFETY: `omegas`, `re` and `im` hold the 4 doubles passed as n.
            unsafe {
                vib_model_freqresp(
                    model,
                    c"force.f".as_ptr(),
                    c"mass.s".as_ptr(),
                    4,
                    omegas.as_ptr(),
                    re.as_mut_ptr(),
                    im.as_mut_ptr(),
                )
            },
            VIB_OK
        );
        for (i, wi) in omegas.iter().enumerate() {
            let (a, b) = (k - m * wi * wi, c * wi);
            let (gr, gi) = (a / (a * a + b * b), -b / (a * a + b * b));
            assert!(
                (re[i] - gr).abs() < 1e-12 && (im[i] - gi).abs() < 1e-12,
                "ω = {wi}: {} + {}j against {gr} + {gi}j",
                re[i],
                im[i]
            );
        }
        assert_eq!(
            // SAFETY: as above.
            unsafe {
                vib_model_freqresp(
                    model,
                    c"mass.s".as_ptr(),
                    c"mass.s".as_ptr(),
                    4,
                    omegas.as_ptr(),
                    re.as_mut_ptr(),
                    im.as_mut_ptr(),
                )
            },
            VIB_ERROR
        );
        assert!(last_error().contains("neither an input nor a parameter"));
        assert_eq!(
            // SAFETY: the NULL array is refused before anything is written;
            // `z` holds 3 doubles and `found` is a writable local.
            unsafe { vib_model_modes(model, 3, std::ptr::null_mut(), z.as_mut_ptr(), &mut found) },
            VIB_ERROR,
            "a NULL array"
        );
        vib_model_free(model);
    }

    /// The operating point of the analyses, as JSON: the seed's pendulum
    /// is driven by 10·cos(4πt), so at its initial point the cut moment is
    /// held at 10 N·m, frozen, and the model is nonlinear: W0501. Example 1
    /// is linear: its drive (100 cos ωt) is frozen at 100 but changes
    /// nothing, so no warning.
    #[test]
    fn the_analyses_report_their_operating_point() {
        let src = CString::new(include_str!("../../examples/spring_pendulum.vib")).unwrap();
        let model = vib_model_compile(src.as_ptr(), std::ptr::null());
        for input in [c"moment.tau".as_ptr(), std::ptr::null()] {
            let p = vib_model_operating_point(model, input);
            assert!(!p.is_null(), "{}", last_error());
            // SAFETY: a NUL-terminated string from the library.
            let v: serde_json::Value =
                serde_json::from_str(&unsafe { CStr::from_ptr(p) }.to_string_lossy()).expect("JSON");
            vib_string_free(p);
            assert_eq!((v["at"].as_str(), v["time"].as_f64()), (Some("start"), Some(0.0)), "{v}");
            let held = &v["inputs"][0];
            assert_eq!(
                (held["name"].as_str(), held["frozen"].as_bool(), held["analysed"].as_bool()),
                (Some("moment.tau"), Some(true), Some(!input.is_null())),
                "{v}"
            );
            assert!((held["value"].as_f64().unwrap() - 10.0).abs() < 1e-9, "{v}");
            assert_eq!(v["warnings"][0]["code"], "W0501", "{v}");
            assert_eq!(v["states"]["revolute.phi"], 0.175);
        }
        vib_model_free(model);
        let src = CString::new(include_str!("../../examples/spring_mass_damper.vib")).unwrap();
        let model = vib_model_compile(src.as_ptr(), std::ptr::null());
        let p = vib_model_operating_point(model, c"force.f".as_ptr());
        // SAFETY: as above.
        let v: serde_json::Value = serde_json::from_str(&unsafe { CStr::from_ptr(p) }.to_string_lossy()).expect("JSON");
        vib_string_free(p);
        assert!(
            (v["inputs"][0]["value"].as_f64().unwrap() - 100.0).abs() < 1e-9 && v["inputs"][0]["frozen"] == true,
            "{v}"
        );
        assert_eq!(v["warnings"], serde_json::json!([]));
        assert!(vib_model_operating_point(model, c"mass.q".as_ptr()).is_null());
        assert!(last_error().contains("the model has no variable `mass.q`"));
        assert!(vib_model_operating_point(std::ptr::null_mut(), std::ptr::null()).is_null());
        vib_model_free(model);
    }
}
