//! The FMI 2 C types the library's functions take and return, as
//! `fmi2FunctionTypes.h` and `fmi2TypesPlatform.h` declare them (status
//! codes, the importer's callbacks, the event info), the two functions
//! that describe the platform, and the macro that exports a function
//! vibc does not support.
//!
//! In: nothing but the standard's declarations. Out: `#[repr(C)]` types and
//! constants for the other modules. Must not: hold state or logic; a type
//! here must keep the C layout the standard documents (the `layout` tests
//! below check sizes, alignments, offsets and every exported prototype).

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

/// The declarations above against FMI 2.0.x's headers, derived here from
/// what the standard declares and C's layout rules (a field at the next
/// multiple of its alignment, the size a multiple of the largest
/// alignment), and every exported function against its prototype in
/// `fmi2FunctionTypes.h`, spelled with the standard's type names.
#[cfg(test)]
mod layout {
    #![allow(non_camel_case_types)]
    use super::*;
    use crate::*;
    use std::ffi::c_uint;
    use std::mem::{align_of, offset_of, size_of};

    // fmi2TypesPlatform.h ("default"): fmi2Component,
    // fmi2ComponentEnvironment and fmi2FMUstate are `void*`;
    // fmi2ValueReference is `unsigned int`; fmi2Real `double`; fmi2Integer
    // and fmi2Boolean `int`; fmi2Char and fmi2Byte `char`; fmi2String
    // `const fmi2Char*`.
    type fmi2Component = *mut c_void;
    type fmi2ComponentEnvironment = *mut c_void;
    type fmi2FMUstate = *mut c_void;
    type fmi2ValueReference = c_uint;
    type fmi2Real = f64;
    type fmi2Integer = c_int;
    type fmi2Boolean = c_int;
    type fmi2Byte = c_char;
    type fmi2String = *const c_char;
    // fmi2FunctionTypes.h: fmi2Status, fmi2Type and fmi2StatusKind are C
    // enums, which are `int` on the platforms vibc builds for.
    type fmi2Status = c_int;
    type fmi2Type = c_int;
    type fmi2StatusKind = c_int;

    fn round_up(offset: usize, align: usize) -> usize {
        offset.div_ceil(align) * align
    }

    /// `typedef struct { fmi2CallbackLogger logger;
    /// fmi2CallbackAllocateMemory allocateMemory; fmi2CallbackFreeMemory
    /// freeMemory; fmi2StepFinished stepFinished; fmi2ComponentEnvironment
    /// componentEnvironment; } fmi2CallbackFunctions;` — four function
    /// pointers and a `void*`: five pointers.
    #[test]
    fn callback_functions_are_five_pointers() {
        let p = size_of::<*const c_void>();
        assert_eq!(size_of::<Option<Logger>>(), p, "a nullable function pointer is a pointer");
        assert_eq!(size_of::<fmi2ComponentEnvironment>(), p);
        let offsets = [
            offset_of!(CallbackFunctions, logger),
            offset_of!(CallbackFunctions, allocate_memory),
            offset_of!(CallbackFunctions, free_memory),
            offset_of!(CallbackFunctions, step_finished),
            offset_of!(CallbackFunctions, component_environment),
        ];
        assert_eq!(offsets, [0, p, 2 * p, 3 * p, 4 * p]);
        assert_eq!(size_of::<CallbackFunctions>(), 5 * p);
        assert_eq!(align_of::<CallbackFunctions>(), align_of::<*const c_void>());
        // The callbacks' own prototypes: `void* (*)(size_t nobj, size_t
        // size)`, `void (*)(void* obj)`, `void (*)(fmi2ComponentEnvironment,
        // fmi2Status)`.
        let callbacks = CallbackFunctions {
            logger: None,
            allocate_memory: None::<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
            free_memory: None::<unsafe extern "C" fn(*mut c_void)>,
            step_finished: None::<unsafe extern "C" fn(fmi2ComponentEnvironment, fmi2Status)>,
            component_environment: std::ptr::null_mut(),
        };
        assert!(callbacks.logger.is_none() && callbacks.component_environment.is_null());
    }

    /// `typedef struct { fmi2Boolean newDiscreteStatesNeeded; fmi2Boolean
    /// terminateSimulation; fmi2Boolean nominalsOfContinuousStatesChanged;
    /// fmi2Boolean valuesOfContinuousStatesChanged; fmi2Boolean
    /// nextEventTimeDefined; fmi2Real nextEventTime; } fmi2EventInfo;` —
    /// five `int`s, then a `double` at the next multiple of its alignment.
    #[test]
    fn event_info_is_five_booleans_and_a_real() {
        let (b, r) = (size_of::<fmi2Boolean>(), size_of::<fmi2Real>());
        let offsets = [
            offset_of!(EventInfo, new_discrete_states_needed),
            offset_of!(EventInfo, terminate_simulation),
            offset_of!(EventInfo, nominals_changed),
            offset_of!(EventInfo, values_changed),
            offset_of!(EventInfo, next_event_time_defined),
        ];
        assert_eq!(offsets, [0, b, 2 * b, 3 * b, 4 * b]);
        let real_at = round_up(5 * b, align_of::<fmi2Real>());
        assert_eq!(offset_of!(EventInfo, next_event_time), real_at);
        let align = align_of::<fmi2Boolean>().max(align_of::<fmi2Real>());
        assert_eq!(align_of::<EventInfo>(), align);
        assert_eq!(size_of::<EventInfo>(), round_up(real_at + r, align));
        // The fields' own types.
        let info = EventInfo {
            new_discrete_states_needed: 0 as fmi2Boolean,
            terminate_simulation: 0 as fmi2Boolean,
            nominals_changed: 0 as fmi2Boolean,
            values_changed: 0 as fmi2Boolean,
            next_event_time_defined: 0 as fmi2Boolean,
            next_event_time: 0.0 as fmi2Real,
        };
        assert_eq!(info.next_event_time, 0.0);
    }

    /// `typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error,
    /// fmi2Fatal, fmi2Pending } fmi2Status;` and the platform's name.
    #[test]
    fn statuses_and_platform() {
        assert_eq!(size_of::<Status>(), size_of::<fmi2Status>());
        assert_eq!([OK, WARNING, DISCARD, ERROR, FATAL], [0, 1, 2, 3, 4]);
        // SAFETY: static NUL-terminated strings.
        let (platform, version) =
            unsafe { (std::ffi::CStr::from_ptr(fmi2GetTypesPlatform()), std::ffi::CStr::from_ptr(fmi2GetVersion())) };
        assert_eq!((platform.to_str(), version.to_str()), (Ok("default"), Ok("2.0")));
    }

    /// Every function of fmi2FunctionTypes.h (44: both interfaces) has the
    /// standard's prototype: each coerces to the function pointer type
    /// spelled with the standard's types, or the test does not compile.
    #[test]
    fn exported_functions_have_the_standards_prototypes() {
        type C = fmi2Component;
        type Vr = *const fmi2ValueReference;
        let common: [(&str, usize); 10] = [
            ("fmi2GetTypesPlatform", fmi2GetTypesPlatform as unsafe extern "C" fn() -> *const c_char as usize),
            ("fmi2GetVersion", fmi2GetVersion as unsafe extern "C" fn() -> *const c_char as usize),
            (
                "fmi2SetDebugLogging",
                fmi2SetDebugLogging as unsafe extern "C" fn(C, fmi2Boolean, usize, *const fmi2String) -> fmi2Status
                    as usize,
            ),
            (
                "fmi2Instantiate",
                fmi2Instantiate
                    as unsafe extern "C" fn(
                        fmi2String,
                        fmi2Type,
                        fmi2String,
                        fmi2String,
                        *const CallbackFunctions,
                        fmi2Boolean,
                        fmi2Boolean,
                    ) -> fmi2Component as usize,
            ),
            ("fmi2FreeInstance", fmi2FreeInstance as unsafe extern "C" fn(C) as usize),
            (
                "fmi2SetupExperiment",
                fmi2SetupExperiment
                    as unsafe extern "C" fn(C, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real) -> fmi2Status
                    as usize,
            ),
            (
                "fmi2EnterInitializationMode",
                fmi2EnterInitializationMode as unsafe extern "C" fn(C) -> fmi2Status as usize,
            ),
            (
                "fmi2ExitInitializationMode",
                fmi2ExitInitializationMode as unsafe extern "C" fn(C) -> fmi2Status as usize,
            ),
            ("fmi2Terminate", fmi2Terminate as unsafe extern "C" fn(C) -> fmi2Status as usize),
            ("fmi2Reset", fmi2Reset as unsafe extern "C" fn(C) -> fmi2Status as usize),
        ];
        let get_set: [(&str, usize); 8] = [
            ("fmi2GetReal", fmi2GetReal as unsafe extern "C" fn(C, Vr, usize, *mut fmi2Real) -> fmi2Status as usize),
            (
                "fmi2GetInteger",
                fmi2GetInteger as unsafe extern "C" fn(C, Vr, usize, *mut fmi2Integer) -> fmi2Status as usize,
            ),
            (
                "fmi2GetBoolean",
                fmi2GetBoolean as unsafe extern "C" fn(C, Vr, usize, *mut fmi2Boolean) -> fmi2Status as usize,
            ),
            (
                "fmi2GetString",
                fmi2GetString as unsafe extern "C" fn(C, Vr, usize, *mut fmi2String) -> fmi2Status as usize,
            ),
            ("fmi2SetReal", fmi2SetReal as unsafe extern "C" fn(C, Vr, usize, *const fmi2Real) -> fmi2Status as usize),
            (
                "fmi2SetInteger",
                fmi2SetInteger as unsafe extern "C" fn(C, Vr, usize, *const fmi2Integer) -> fmi2Status as usize,
            ),
            (
                "fmi2SetBoolean",
                fmi2SetBoolean as unsafe extern "C" fn(C, Vr, usize, *const fmi2Boolean) -> fmi2Status as usize,
            ),
            (
                "fmi2SetString",
                fmi2SetString as unsafe extern "C" fn(C, Vr, usize, *const fmi2String) -> fmi2Status as usize,
            ),
        ];
        let states: [(&str, usize); 7] = [
            ("fmi2GetFMUstate", fmi2GetFMUstate as unsafe extern "C" fn(C, *mut fmi2FMUstate) -> fmi2Status as usize),
            ("fmi2SetFMUstate", fmi2SetFMUstate as unsafe extern "C" fn(C, fmi2FMUstate) -> fmi2Status as usize),
            ("fmi2FreeFMUstate", fmi2FreeFMUstate as unsafe extern "C" fn(C, *mut fmi2FMUstate) -> fmi2Status as usize),
            (
                "fmi2SerializedFMUstateSize",
                fmi2SerializedFMUstateSize as unsafe extern "C" fn(C, fmi2FMUstate, *mut usize) -> fmi2Status as usize,
            ),
            (
                "fmi2SerializeFMUstate",
                fmi2SerializeFMUstate as unsafe extern "C" fn(C, fmi2FMUstate, *mut fmi2Byte, usize) -> fmi2Status
                    as usize,
            ),
            (
                "fmi2DeSerializeFMUstate",
                fmi2DeSerializeFMUstate
                    as unsafe extern "C" fn(C, *const fmi2Byte, usize, *mut fmi2FMUstate) -> fmi2Status
                    as usize,
            ),
            (
                "fmi2GetDirectionalDerivative",
                fmi2GetDirectionalDerivative
                    as unsafe extern "C" fn(C, Vr, usize, Vr, usize, *const fmi2Real, *mut fmi2Real) -> fmi2Status
                    as usize,
            ),
        ];
        let model_exchange: [(&str, usize); 10] = [
            ("fmi2EnterEventMode", fmi2EnterEventMode as unsafe extern "C" fn(C) -> fmi2Status as usize),
            (
                "fmi2NewDiscreteStates",
                fmi2NewDiscreteStates as unsafe extern "C" fn(C, *mut EventInfo) -> fmi2Status as usize,
            ),
            (
                "fmi2EnterContinuousTimeMode",
                fmi2EnterContinuousTimeMode as unsafe extern "C" fn(C) -> fmi2Status as usize,
            ),
            (
                "fmi2CompletedIntegratorStep",
                fmi2CompletedIntegratorStep
                    as unsafe extern "C" fn(C, fmi2Boolean, *mut fmi2Boolean, *mut fmi2Boolean) -> fmi2Status
                    as usize,
            ),
            ("fmi2SetTime", fmi2SetTime as unsafe extern "C" fn(C, fmi2Real) -> fmi2Status as usize),
            (
                "fmi2SetContinuousStates",
                fmi2SetContinuousStates as unsafe extern "C" fn(C, *const fmi2Real, usize) -> fmi2Status as usize,
            ),
            (
                "fmi2GetDerivatives",
                fmi2GetDerivatives as unsafe extern "C" fn(C, *mut fmi2Real, usize) -> fmi2Status as usize,
            ),
            (
                "fmi2GetEventIndicators",
                fmi2GetEventIndicators as unsafe extern "C" fn(C, *mut fmi2Real, usize) -> fmi2Status as usize,
            ),
            (
                "fmi2GetContinuousStates",
                fmi2GetContinuousStates as unsafe extern "C" fn(C, *mut fmi2Real, usize) -> fmi2Status as usize,
            ),
            (
                "fmi2GetNominalsOfContinuousStates",
                fmi2GetNominalsOfContinuousStates as unsafe extern "C" fn(C, *mut fmi2Real, usize) -> fmi2Status
                    as usize,
            ),
        ];
        let co_simulation: [(&str, usize); 9] = [
            (
                "fmi2SetRealInputDerivatives",
                fmi2SetRealInputDerivatives
                    as unsafe extern "C" fn(C, Vr, usize, *const fmi2Integer, *const fmi2Real) -> fmi2Status
                    as usize,
            ),
            (
                "fmi2GetRealOutputDerivatives",
                fmi2GetRealOutputDerivatives
                    as unsafe extern "C" fn(C, Vr, usize, *const fmi2Integer, *mut fmi2Real) -> fmi2Status
                    as usize,
            ),
            (
                "fmi2DoStep",
                fmi2DoStep as unsafe extern "C" fn(C, fmi2Real, fmi2Real, fmi2Boolean) -> fmi2Status as usize,
            ),
            ("fmi2CancelStep", fmi2CancelStep as unsafe extern "C" fn(C) -> fmi2Status as usize),
            (
                "fmi2GetStatus",
                fmi2GetStatus as unsafe extern "C" fn(C, fmi2StatusKind, *mut fmi2Status) -> fmi2Status as usize,
            ),
            (
                "fmi2GetRealStatus",
                fmi2GetRealStatus as unsafe extern "C" fn(C, fmi2StatusKind, *mut fmi2Real) -> fmi2Status as usize,
            ),
            (
                "fmi2GetIntegerStatus",
                fmi2GetIntegerStatus as unsafe extern "C" fn(C, fmi2StatusKind, *mut fmi2Integer) -> fmi2Status
                    as usize,
            ),
            (
                "fmi2GetBooleanStatus",
                fmi2GetBooleanStatus as unsafe extern "C" fn(C, fmi2StatusKind, *mut fmi2Boolean) -> fmi2Status
                    as usize,
            ),
            (
                "fmi2GetStringStatus",
                fmi2GetStringStatus as unsafe extern "C" fn(C, fmi2StatusKind, *mut fmi2String) -> fmi2Status as usize,
            ),
        ];
        let all: Vec<(&str, usize)> = [&common[..], &get_set, &states, &model_exchange, &co_simulation].concat();
        assert_eq!(all.len(), 44);
        let names: std::collections::HashSet<&str> = all.iter().map(|f| f.0).collect();
        assert_eq!(names.len(), 44, "each function once");
        assert!(all.iter().all(|f| f.1 != 0));
    }
}
