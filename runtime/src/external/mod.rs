//! External C code: the `external "C"` functions and external objects of
//! a model, compiled, loaded and called.
//!
//! In: a [`FunctionTable`] whose functions carry an
//! [`External`](vib_compiler::function::External) interface (the C name,
//! how the locals map onto the C arguments, the `Include`, `Library`,
//! `IncludeDirectory` and `LibraryDirectory` annotations), and the flat
//! model's [`FlatObject`]s. Out: the table with its
//! [`externals`](FunctionTable::externals) attached ([`attach`]): a
//! shared library built from the model's C interface (one generated
//! `vibc_call_N` per external function, `shim.rs`), vibc's
//! `ModelicaUtilities.h` (`vibc_utilities.c`) and the libraries' C
//! sources, cached under the user's cache directory (`build.rs`), loaded
//! once per process and called through uniform C signatures (`call.rs`);
//! and [`Objects`], a run's external objects, constructed in declaration
//! order and destroyed in reverse order when dropped.
//!
//! Must not: write into a library's folder (sources are read where they
//! are, everything built goes to the cache); let `ModelicaError` unwind
//! through Rust (the generated C function catches it with `setjmp` and
//! returns its message); hand external code a pointer of an object that
//! was destroyed (handles are checked against the live objects).

mod build;
mod call;
mod shim;

use std::sync::{Arc, OnceLock, RwLock};
use vib_compiler::function::FunctionTable;
use vib_compiler::{FlatObject, VarId};

pub use build::{cache_dir, use_cache_dir};

/// Why the external code of a model cannot be used.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExternalError {
    pub message: String,
}

impl std::fmt::Display for ExternalError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for ExternalError {}

fn error(message: impl Into<String>) -> ExternalError {
    ExternalError { message: message.into() }
}

/// Does the table call C code?
pub fn needs_code(functions: &FunctionTable) -> bool {
    functions.functions.iter().any(|f| f.external.is_some())
}

/// Builds (or finds in the cache) and loads the C code of the table's
/// external functions, and attaches it to the table. A table without
/// external functions, or with its code attached already, is left as is.
pub fn attach(functions: &mut FunctionTable) -> Result<(), ExternalError> {
    if functions.externals.is_some() || !needs_code(functions) {
        return Ok(());
    }
    let loaded = call::Loaded::load(functions)?;
    functions.externals = Some(loaded);
    Ok(())
}

/// The live external objects of the process: a handle (the value of an
/// object's variable, from 1) is an index into `live`, so a stale or
/// forged handle is refused instead of reaching C code; `free` are the
/// slots later objects reuse.
#[derive(Default)]
struct Live {
    live: Vec<Option<usize>>,
    free: Vec<usize>,
}

fn live() -> &'static RwLock<Live> {
    static LIVE: OnceLock<RwLock<Live>> = OnceLock::new();
    LIVE.get_or_init(Default::default)
}

/// Registers an object's pointer; its handle.
fn register(pointer: usize) -> i64 {
    let mut l = live().write().unwrap_or_else(|e| e.into_inner());
    let slot = match l.free.pop() {
        Some(s) => {
            l.live[s] = Some(pointer);
            s
        }
        None => {
            l.live.push(Some(pointer));
            l.live.len() - 1
        }
    };
    slot as i64 + 1
}

/// The pointer of a live object.
fn pointer(handle: i64) -> Option<usize> {
    let l = live().read().unwrap_or_else(|e| e.into_inner());
    usize::try_from(handle - 1).ok().and_then(|s| l.live.get(s).copied().flatten())
}

fn unregister(handle: i64) {
    if let Ok(s) = usize::try_from(handle - 1) {
        let mut l = live().write().unwrap_or_else(|e| e.into_inner());
        if let Some(slot @ Some(_)) = l.live.get_mut(s) {
            *slot = None;
            l.free.push(s);
        }
    }
}

/// A run's external objects: made by [`Objects::construct`], each
/// destroyed (its class's `destructor` called) when this is dropped, the
/// last made first.
#[derive(Debug)]
pub struct Objects {
    functions: Arc<FunctionTable>,
    made: Vec<(i64, Option<vib_compiler::function::FnId>)>,
    /// Each object's variable and handle, in declaration order.
    pub handles: Vec<(VarId, f64)>,
}

impl Objects {
    /// Calls each object's constructor, in declaration order. On a
    /// failure the objects made so far are destroyed again.
    pub fn construct(functions: &FunctionTable, objects: &[FlatObject]) -> Result<Objects, ExternalError> {
        let functions = Arc::new(functions.clone());
        let mut made = Objects { functions: functions.clone(), made: Vec::new(), handles: Vec::new() };
        for o in objects {
            let f = functions.get(o.constructor);
            let out = vib_compiler::function::interp::call(&functions, o.constructor, o.args.clone())
                .map_err(|e| error(format!("constructing the external object ({}): {}", f.name, e.message)))?;
            let handle = match out.0.first() {
                Some(vib_compiler::Value::Int(h)) if *h > 0 => *h,
                _ => return Err(error(format!("`{}` returned no external object", f.name))),
            };
            made.made.push((handle, o.destructor));
            made.handles.push((o.var, handle as f64));
        }
        Ok(made)
    }
}

impl Drop for Objects {
    fn drop(&mut self) {
        for (handle, destructor) in self.made.drain(..).rev() {
            if let Some(d) = destructor {
                let args = vec![Some(vib_compiler::Value::Int(handle))];
                if let Err(e) = vib_compiler::function::interp::call(&self.functions, d, args) {
                    eprintln!("vibc: warning: destroying an external object: {}", e.message);
                }
            }
            unregister(handle);
        }
    }
}

#[cfg(test)]
mod tests;
