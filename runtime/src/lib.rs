//! vib-runtime: simulation of a compiled model.
//!
//! In: a [`ReducedSystem`](vib_compiler::structure::reduced::ReducedSystem)
//! (the compiler's index-1 output IR) and the flat model's start values.
//! Out: [`simulate::Results`] at the output times, every user-visible
//! variable included, and solver statistics; or, when IDA fails, what was
//! computed up to the failure and why. This layer must never see the AST.
//!
//! First step of the runtime issue: residuals and the analytic Jacobian on a
//! register tape, SUNDIALS IDA (vendored SUNDIALS 7, static) with a dense
//! direct solver, the initialization system solved block by block by
//! Newton's method, events (relations as root functions, held between
//! events), fixed-interval output. Still to come: the sparse solver on faer,
//! `--set` at run time without recompiling, JSON output, plots, progress
//! bars.

pub mod ida;
pub mod init;
pub mod parameters;
pub mod simulate;
pub mod sparse;
pub mod tape;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod library_tests;
