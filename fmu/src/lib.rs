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
//! changes one (event iteration). A model with `when`s and `pre` runs its
//! whole event iteration (§8.6) in one fmi2NewDiscreteStates: its
//! `reinit`s set `valuesOfContinuousStatesChanged`, a `terminate` sets
//! `terminateSimulation`. fmi2CompletedIntegratorStep switches nothing. The instance follows FMI 2's Event / Continuous-Time modes.
//! Top-level inputs are set at any time (held until set again), parameters
//! and start values before initialization ends; `description.rs` says
//! which value reference is what. Model Exchange's directional
//! derivatives are analytic with respect to the states (the Exchange's
//! Jacobian), by central differences otherwise. String variables and FMU
//! states return `fmi2Error` with a message.

//!
//! One file per role, as rust-fmi's exporter has them: `ffi` (the C types
//! and status codes), `instance` (the registry of live instances and the
//! life cycle), `get_set` (values by value reference), `co_simulation`,
//! `model_exchange`, `directional` (directional derivatives) and
//! `description` (the variables and `modelDescription.xml`); and `package`,
//! which packs the FMU file itself (for the exporters).

mod co_simulation;
mod description;
mod directional;
mod ffi;
mod get_set;
mod instance;
mod model_exchange;
mod package;
#[cfg(test)]
mod tests;

pub use co_simulation::*;
pub use description::*;
pub use directional::*;
pub use ffi::*;
pub use get_set::*;
pub use instance::*;
pub use model_exchange::*;
pub use package::*;
