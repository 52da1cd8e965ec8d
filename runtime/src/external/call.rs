//! Calling the loaded C code: values laid out as C expects them, the
//! generated `vibc_call_N` called, outputs read back.
//!
//! In: a table's external functions and the interpreter's argument
//! values. Out: [`Loaded`], the table's [`ExternalCalls`]: per call, each
//! argument in a buffer of its C type (arrays row-major, strings as
//! NUL-terminated copies, external objects as the pointers their handles
//! stand for), the outputs and the return value written back into the
//! values, strings the C code allocated copied and freed. A
//! `ModelicaError` is the call's `Err`, with its message.
//!
//! Must not: pass a pointer of a destroyed object, or read an output
//! buffer as anything but its declared type.

use super::{build, error, pointer, register, shim, ExternalError};
use std::collections::HashMap;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock};
use vib_compiler::function::{ExternalArg, ExternalCalls, FnId, Function, FunctionTable, LocalKind, ScalarType};
use vib_compiler::Value;

type CallFn = unsafe extern "C" fn(*mut *mut c_void, *mut c_void) -> c_int;
type MessageFn = unsafe extern "C" fn() -> *const c_char;
type FreeFn = unsafe extern "C" fn();
type Reporter = unsafe extern "C" fn(c_int, *const c_char);
type SetReporterFn = unsafe extern "C" fn(Reporter);

/// The C code of one function table, loaded.
pub struct Loaded {
    /// Keeps the library mapped (never closed: objects may outlive a table).
    _library: Arc<libloading::Library>,
    /// The generated call of each function of the table (by `FnId`).
    calls: Vec<Option<CallFn>>,
    message: MessageFn,
    free_strings: FreeFn,
}

impl std::fmt::Debug for Loaded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Loaded({} external functions)", self.calls.iter().flatten().count())
    }
}

/// How external code's messages and warnings reach the user.
unsafe extern "C" fn report(kind: c_int, text: *const c_char) {
    let text = if text.is_null() {
        String::new()
    } else {
        // SAFETY: the C code passes a NUL-terminated string it owns for the call.
        unsafe { CStr::from_ptr(text) }.to_string_lossy().into_owned()
    };
    let what = match kind {
        0 => "message",
        1 => "warning",
        _ => "error",
    };
    eprintln!("vibc: {what} from external C code: {}", text.trim_end());
}

/// Libraries loaded by this process, by path: each is opened once.
fn opened(path: &PathBuf) -> Result<Arc<libloading::Library>, ExternalError> {
    static OPEN: OnceLock<Mutex<HashMap<PathBuf, Arc<libloading::Library>>>> = OnceLock::new();
    let mut open = OPEN.get_or_init(Default::default).lock().unwrap_or_else(|e| e.into_inner());
    if let Some(l) = open.get(path) {
        return Ok(l.clone());
    }
    let flags = libloading::os::unix::RTLD_NOW | libloading::os::unix::RTLD_LOCAL;
    // SAFETY: the library is one vibc built from the model's C code; its
    // initialisers are the libraries' own (MSL's tables set up a mutex).
    let lib = unsafe { libloading::os::unix::Library::open(Some(path), flags) }
        .map_err(|e| error(format!("cannot load the model's external C code {}: {e}", path.display())))?;
    let lib = Arc::new(libloading::Library::from(lib));
    open.insert(path.clone(), lib.clone());
    Ok(lib)
}

fn symbol<T: Copy>(lib: &libloading::Library, name: &str) -> Result<T, ExternalError> {
    // SAFETY: every symbol asked for is one the generated interface or
    // vibc_utilities.c defines with the type `T` it is read as.
    let s = unsafe { lib.get::<T>(name.as_bytes()) }.map_err(|e| error(format!("`{name}` is missing: {e}")))?;
    Ok(*s)
}

impl Loaded {
    /// Builds (or finds) and loads the C code of `table`.
    pub fn load(table: &FunctionTable) -> Result<Arc<dyn ExternalCalls>, ExternalError> {
        let mut recipe = build::Recipe::default();
        for x in table.functions.iter().filter_map(|f| f.external.as_ref()).filter(|x| x.unsupported.is_none()) {
            let inc = x.include_directory.as_deref().map(std::path::Path::new);
            let lib = x.library_directory.as_deref().map(std::path::Path::new);
            if let Some(d) = inc {
                if !recipe.includes.iter().any(|i| i == d) {
                    recipe.includes.push(d.to_path_buf());
                }
            }
            for name in &x.libraries {
                recipe.add_library(name, inc, lib);
            }
        }
        recipe.finish();
        let path = build::library(&shim::interface(table), &recipe)?;
        let library = opened(&path)?;
        let set_reporter: SetReporterFn = symbol(&library, "vibc_set_reporter")?;
        // SAFETY: `report` has the reporter's C signature and lives as long as the process.
        unsafe { set_reporter(report) };
        let mut calls = Vec::with_capacity(table.functions.len());
        for (id, f) in table.functions.iter().enumerate() {
            calls.push(match &f.external {
                Some(x) if x.unsupported.is_none() => Some(symbol::<CallFn>(&library, &format!("vibc_call_{id}"))?),
                _ => None,
            });
        }
        Ok(Arc::new(Loaded {
            message: symbol(&library, "vibc_error_message")?,
            free_strings: symbol(&library, "vibc_free_strings")?,
            _library: library,
            calls,
        }))
    }
}

/// One C argument's storage.
enum Buf {
    Real(Vec<f64>),
    Int(Vec<c_int>),
    /// The pointers, and the copies they point into (kept alive here).
    Str(Vec<*const c_char>, #[allow(dead_code)] Vec<CString>),
    Ptr(Vec<*mut c_void>),
    Size(Vec<usize>),
}

impl Buf {
    fn address(&mut self) -> *mut c_void {
        match self {
            Buf::Real(v) => v.as_mut_ptr().cast(),
            Buf::Int(v) => v.as_mut_ptr().cast(),
            Buf::Str(v, _) => v.as_mut_ptr().cast(),
            Buf::Ptr(v) => v.as_mut_ptr().cast(),
            Buf::Size(v) => v.as_mut_ptr().cast(),
        }
    }
}

/// The scalars of a value, row-major.
fn leaves<'v>(v: &'v Value, out: &mut Vec<&'v Value>) {
    match v {
        Value::Array(items) => items.iter().for_each(|i| leaves(i, out)),
        other => out.push(other),
    }
}

/// A value's scalars in a buffer of type `ty`.
fn lay_out(v: &Value, ty: ScalarType) -> Result<Buf, String> {
    let mut xs = Vec::new();
    leaves(v, &mut xs);
    let number = |x: &Value| -> Result<f64, String> {
        match x {
            Value::Real(r) => Ok(*r),
            Value::Int(n) => Ok(*n as f64),
            Value::Bool(b) => Ok(f64::from(u8::from(*b))),
            Value::Enum(e) => Ok(e.index as f64),
            other => Err(format!("{} where a number is declared", other.type_name())),
        }
    };
    Ok(match ty {
        ScalarType::Real => Buf::Real(xs.iter().map(|x| number(x)).collect::<Result<_, _>>()?),
        ScalarType::Integer | ScalarType::Boolean | ScalarType::Enumeration | ScalarType::Record(_) => {
            Buf::Int(xs.iter().map(|x| number(x).map(|n| n as c_int)).collect::<Result<_, _>>()?)
        }
        ScalarType::String => {
            let mut owned = Vec::with_capacity(xs.len());
            for x in &xs {
                let s = match x {
                    Value::Str(s) => s.clone(),
                    other => return Err(format!("{} where a String is declared", other.type_name())),
                };
                owned.push(CString::new(s).map_err(|_| "a String with a NUL character".to_string())?);
            }
            Buf::Str(owned.iter().map(|c| c.as_ptr()).collect(), owned)
        }
        ScalarType::Object => Buf::Ptr(
            xs.iter()
                .map(|x| match x {
                    Value::Int(0) => Ok(std::ptr::null_mut()),
                    Value::Int(h) => pointer(*h)
                        .map(|p| p as *mut c_void)
                        .ok_or_else(|| format!("the external object {h} does not exist (any more)")),
                    other => Err(format!("{} where an external object is declared", other.type_name())),
                })
                .collect::<Result<_, _>>()?,
        ),
    })
}

/// Writes a buffer back into the value it was laid out from.
fn read_back(v: &mut Value, buf: &Buf, at: &mut usize) {
    if let Value::Array(items) = v {
        items.iter_mut().for_each(|i| read_back(i, buf, at));
        return;
    }
    let k = *at;
    *at += 1;
    *v = match (buf, &*v) {
        (Buf::Real(xs), _) => Value::Real(xs[k]),
        (Buf::Int(xs), Value::Bool(_)) => Value::Bool(xs[k] != 0),
        (Buf::Int(xs), _) => Value::Int(i64::from(xs[k])),
        (Buf::Str(ps, _), _) => Value::Str(if ps[k].is_null() {
            String::new()
        } else {
            // SAFETY: the C code stored a NUL-terminated string (its own
            // constant, or one from ModelicaAllocateString, freed after this).
            unsafe { CStr::from_ptr(ps[k]) }.to_string_lossy().into_owned()
        }),
        (Buf::Ptr(ps), _) => Value::Int(if ps[k].is_null() { 0 } else { register(ps[k] as usize) }),
        (Buf::Size(xs), _) => Value::Int(xs[k] as i64),
    };
}

impl ExternalCalls for Loaded {
    fn call(&self, id: FnId, f: &Function, args: &mut [Value], ret: Option<&mut Value>) -> Result<(), String> {
        let (Some(x), Some(Some(call))) = (&f.external, self.calls.get(id.0 as usize)) else {
            return Err(format!("`{}` has no C code loaded", f.name));
        };
        let mut bufs = Vec::with_capacity(args.len());
        for (a, v) in x.args.iter().zip(args.iter()) {
            bufs.push(match *a {
                ExternalArg::Local(s) => lay_out(v, f.locals[s as usize].ty)?,
                ExternalArg::Value { ty, .. } => lay_out(v, ty)?,
                ExternalArg::Size { .. } => Buf::Size(vec![match v {
                    Value::Int(n) => *n as usize,
                    _ => 0,
                }]),
            });
        }
        let ret_ty = x.returns.map(|s| f.locals[s as usize].ty);
        let mut ret_buf = match (&ret, ret_ty) {
            (Some(v), Some(ty)) => Some(match ty {
                // A returned object is new: nothing to look up.
                ScalarType::Object => Buf::Ptr(vec![std::ptr::null_mut()]),
                _ => lay_out(v, ty)?,
            }),
            _ => None,
        };
        let mut addresses: Vec<*mut c_void> = bufs.iter_mut().map(Buf::address).collect();
        let r = ret_buf.as_mut().map_or(std::ptr::null_mut(), Buf::address);
        // SAFETY: `call` is the generated vibc_call_N of this function: it
        // reads each `a[k]` as the C type its buffer was laid out with, and
        // writes outputs within the buffers' lengths (their declared sizes).
        let status = unsafe { call(addresses.as_mut_ptr(), r) };
        let outcome = if status != 0 {
            // SAFETY: vibc_error_message returns the thread's NUL-terminated message buffer.
            let m = unsafe { CStr::from_ptr((self.message)()) }.to_string_lossy().into_owned();
            Err(if m.is_empty() { "ModelicaError".to_string() } else { m })
        } else {
            for ((a, v), buf) in x.args.iter().zip(args.iter_mut()).zip(&bufs) {
                if let ExternalArg::Local(s) = *a {
                    if f.locals[s as usize].kind != LocalKind::Input {
                        read_back(v, buf, &mut 0);
                    }
                }
            }
            if let (Some(v), Some(buf)) = (ret, &ret_buf) {
                read_back(v, buf, &mut 0);
            }
            Ok(())
        };
        // SAFETY: frees the strings the C code allocated during this call,
        // after their contents were copied above.
        unsafe { (self.free_strings)() };
        outcome
    }
}
