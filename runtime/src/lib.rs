//! vib-runtime: simulation and analysis of a compiled model.
//!
//! In: a [`ReducedSystem`](vib_compiler::ReducedSystem)
//! (the compiler's index-1 output IR) and its flat model's values. Out:
//! [`Results`] at the output times, every user-visible variable included,
//! and solver statistics, or, when a run fails, what was computed up to
//! the failure and why ([`RunError`]); linear models, modes and frequency
//! responses; sweep tables. Must not: see the AST, or compile (a
//! structural sweep compiles through its caller's callback; cutting an
//! input re-runs the compiler's structural stages through its public API).
//!
//! # The map
//!
//! The folders are the roles; the crate root re-exports the API boundary
//! by short paths ([`Compiled`], [`Simulator`], [`Session`], [`Results`],
//! [`Experiment`], the solver [`Options`], the [`parameters`] types,
//! [`Exchange`], [`RunError`], [`Error`]) and the modules [`simulate`],
//! [`events`], [`exchange`], [`ida`], [`report`], [`linear`] and [`modal`]
//! by their old paths.
//!
//! | module | role |
//! | --- | --- |
//! | [`compiled`] | [`Compiled`]: a flat model and its reduced system, from source or JSON — the embedding API |
//! | [`parameters`] | run-time values: which parameters and start values can change, their evaluation |
//! | [`error`] | [`Error`], why a request could not be carried out |
//! | [`solve`] | lowering and running: [`simulate`] (`Simulator`, runs, sessions), [`events`] (the event iteration of hybrid models, the event log), [`exchange`] (Model Exchange), [`ida`] (the public low-level IDA wrapper), [`report`] (run-time diagnostics: [`RunError`], warnings); inside the crate the register `tape`, the `sparse` LU, the `init`ialization, `consistent` output values, `watch` (bounds, asserts) |
//! | [`analysis`] | vibration analysis: [`linear`] (linearization, dense modes, frequency response), [`modal`] (the lowest modes by shift-invert Arnoldi) |
//! | [`sweep`] | parameter grids run in parallel: grid, metric, runner, table |
//! | [`external`] | external C code: built with the system C compiler into the cache, loaded, called; external objects |
//!
//! The rule (which module may import which): `external` imports nothing
//! of the crate; `parameters` imports only `error`; `solve` imports
//! `external`, `parameters` and `error`; `analysis` imports
//! `solve` and `error`; `compiled` imports `solve`, `parameters` and
//! `error`; `sweep` imports `compiled`, `solve`, `parameters` and `error`.
//! The one edge back: `error` imports `solve::report`, since
//! [`Error::Run`] wraps a [`RunError`].
//!
//! Stages: [`Simulator::new`] lowers the reduced system once (the symbolic
//! Jacobian, a register tape with parameter values left open, the
//! initialization plan); [`Simulator::run`] fills in the run's parameter
//! and start values, solves the initialization block by block, and
//! integrates with SUNDIALS IDA (vendored SUNDIALS 7, static) — dense LU
//! up to 64 unknowns, above that the sparse LU on faer. Events: relations
//! are IDA root functions, held between events; in a model with `when`s
//! or `pre` each event runs the event iteration ([`events`]).
//!
//! ```
//! let compiled = vib_runtime::Compiled::from_source(
//!     "smd.vib",
//!     include_str!("../../examples/spring_mass_damper.vib"),
//! ).expect("compiles");
//! let results = compiled.simulate(&compiled.experiment()).expect("simulates");
//! assert_eq!(results.times.len(), 1001);
//! ```

pub mod analysis;
pub mod compiled;
pub mod error;
pub mod external;
pub mod parameters;
pub mod solve;
pub mod sweep;

// The modules' short paths (those from before the folders).
pub use analysis::{linear, modal};
pub use solve::{events, exchange, ida, report, simulate};

// The API boundary.
pub use compiled::{CompileError, Compiled};
pub use error::{Error, Result};
pub use parameters::{NotASetting, NotSettable, Setting, StartNotSettable, StartRole, StartRoles, Values};
pub use report::RunError;
pub use solve::exchange::Exchange;
pub use solve::ida::{Options, Stats};
pub use solve::simulate::{run_once, CancelToken, Experiment, Failure, Results, Session, Simulator};

#[cfg(test)]
mod library_hybrid_tests;
#[cfg(test)]
mod library_tests;
#[cfg(test)]
mod scaling_tests;
/// The unit tests count each thread's allocations (`scaling_tests`).
#[cfg(test)]
#[global_allocator]
static ALLOCATOR: scaling_tests::Counting = scaling_tests::Counting;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod trust_tests;
