//! vib-runtime: simulation of a compiled model.
//!
//! In: a [`ReducedSystem`](vib_compiler::structure::reduced::ReducedSystem)
//! (the compiler's index-1 output IR) and the flat model's start values.
//! Out: [`simulate::Results`] at the output times, every user-visible
//! variable included, and solver statistics; or, when IDA fails, what was
//! computed up to the failure and why. This layer must never see the AST.
//!
//! Stages: [`simulate::Simulator::new`] lowers the reduced system once
//! (the symbolic Jacobian, a register `tape` with parameter values left
//! open, the `init` plan); [`simulate::Simulator::run`] fills in the
//! run's parameter and start values ([`parameters`]), solves the initialization
//! block by block, and integrates with SUNDIALS IDA ([`ida`]; vendored
//! SUNDIALS 7, static) — dense LU up to 64 unknowns, above that the
//! `sparse` LU on faer. Events: relations are IDA root functions, held
//! between events. [`exchange::Exchange`] evaluates the same tape for an
//! FMU's Model Exchange (the importer integrates; relations held between
//! events, switched by event iteration). [`linear`] and [`modal`] are the
//! vibration analyses (state space, modes, frequency responses; the
//! lowest modes of large models by shift-invert Arnoldi), [`sweep`] runs
//! parameter grids in parallel. [`Compiled`] bundles a flat
//! model and its reduced system for embedding: compile once, simulate many
//! times, save and load as JSON.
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
pub mod parameters;
pub mod report;
pub mod solve;
pub mod sweep;

// The modules' short paths (those from before the folders).
pub use analysis::{linear, modal};
pub(crate) use solve::{consistent, init, sparse, tape, watch};
pub use solve::{exchange, ida, simulate};

pub use compiled::{CompileError, Compiled};
pub use error::{Error, Result};

#[cfg(test)]
mod library_tests;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod trust_tests;
