//! The FMI 2 C types the library's functions take and return, as
//! `fmi2FunctionTypes.h` and `fmi2TypesPlatform.h` declare them (status
//! codes, the importer's callbacks, the event info), the two functions
//! that describe the platform, and the macro that exports a function
//! vibc does not support.
//!
//! In: nothing but the standard's declarations. Out: `#[repr(C)]` types and
//! constants for the other modules. Must not: hold state or logic; a type
//! here must keep the C layout the standard documents.

use std::ffi::{c_char, c_int, c_void};

pub type Status = c_int;
pub const OK: Status = 0;
pub const WARNING: Status = 1;
pub const DISCARD: Status = 2;
pub const ERROR: Status = 3;
pub const FATAL: Status = 4;

pub(crate) type Logger = unsafe extern "C" fn(*mut c_void, *const c_char, Status, *const c_char, *const c_char, ...);

#[repr(C)]
pub struct CallbackFunctions {
    pub(crate) logger: Option<Logger>,
    pub(crate) allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    pub(crate) free_memory: Option<unsafe extern "C" fn(*mut c_void)>,
    pub(crate) step_finished: Option<unsafe extern "C" fn(*mut c_void, Status)>,
    pub(crate) component_environment: *mut c_void,
}

/// fmi2EventInfo.
#[repr(C)]
pub struct EventInfo {
    pub(crate) new_discrete_states_needed: c_int,
    pub(crate) terminate_simulation: c_int,
    pub(crate) nominals_changed: c_int,
    pub(crate) values_changed: c_int,
    pub(crate) next_event_time_defined: c_int,
    pub(crate) next_event_time: f64,
}

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

/// Exports fmi2 functions vibc does not support: each returns fmi2Error
/// with a message (through the instance's logger).
macro_rules! unsupported {
    ($($name:ident($($arg:ident: $ty:ty),*)),* $(,)?) => {
        $(
            /// Not supported by vibc's FMUs yet: fmi2Error, with a message.
            #[no_mangle]
            pub extern "C" fn $name(c: *mut std::ffi::c_void, $($arg: $ty),*) -> $crate::ffi::Status {
                $(let _ = $arg;)*
                $crate::instance::with(c, |i| i.fail(concat!(stringify!($name), " is not supported by this FMU")))
            }
        )*
    };
}
pub(crate) use unsupported;
