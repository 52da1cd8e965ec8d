//! The reduced index-1 system: the output IR of the structural stages and
//! everything the runtime needs, and the pipeline that builds it.
//!
//! In: a balanced [`FlatModel`](crate::flatten::flat::FlatModel). Out: a
//! [`ReducedSystem`] — states and their derivatives, algebraic unknowns
//! (dummy derivatives among them), residual equations in BLT order with
//! their blocks and tearing variables, the Jacobian's sparsity, the
//! initialization system, and how every user-visible name is computed
//! (including eliminated aliases). Pipeline: alias elimination →
//! Pantelides → dummy derivatives → BLT. Must not: evaluate the model
//! numerically, except where `dummy` and `init` say so.
//!
//! Files: `ir.rs` (the types, `check`, text and JSON), `init.rs` (the
//! initialization system), `observed.rs` (explicit elimination), and
//! `discrete.rs` (the `when`-equations, over the reduced system's
//! unknowns) and `reduce.rs` (`reduce_model`). Within this module `ir` is
//! at the bottom; `observed`, `init` and `discrete` use it; `reduce` uses
//! all four.

mod discrete;
mod init;
pub mod ir;
pub mod observed;
mod reduce;

#[cfg(test)]
pub(crate) use init::summarize_names;
pub use ir::{
    Discrete, Initialization, InitializationStats, Output, ReducedBlock, ReducedBranch, ReducedEquation, ReducedSystem,
    ReducedWhen, Unknown, WhenAction,
};
pub use reduce::{reduce_model, reduce_model_dropping_equations, reductions_on_this_thread};
