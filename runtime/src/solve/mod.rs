//! Solving the compiled model: lowering it once, initializing and
//! integrating it with SUNDIALS IDA per run, or evaluating it for an
//! importer that integrates (Model Exchange).
//!
//! In: a `ReducedSystem` and its flat model, an experiment's values. Out:
//! [`simulate::Results`] and solver statistics, or a [`simulate::Session`]
//! advanced by its caller, or an [`exchange::Exchange`]; on failure a
//! [`report::RunError`].
//!
//! The parts: [`simulate`] (the `Simulator`, runs, sessions, output
//! values), [`exchange`] (Model Exchange), [`ida`] (the safe IDA wrapper,
//! public as the low-level layer), [`report`] (run-time diagnostics: why a
//! run stopped, what it warns about), and inside the crate `tape` (the
//! register tape), `sparse` (the sparse LU and its `SUNLinearSolver`),
//! `init` (the block-by-block initialization), `lists` (many short lists
//! in one array), `min_norm` (minimum-norm
//! solutions where stuck friction makes the Newton system singular), `consistent` (consistent
//! values at output points) and `watch` (bounds, asserts, places of
//! equations for reports); [`events`] is the event iteration of hybrid
//! models (`when`, `pre`, `reinit`), public for its event log.
//!
//! Must not: see the AST, compile anything, or render diagnostics.

pub(crate) mod consistent;
pub mod events;
pub mod exchange;
pub mod ida;
pub(crate) mod init;
pub(crate) mod lists;
pub(crate) mod min_norm;
pub mod report;
pub mod simulate;
pub(crate) mod sparse;
pub(crate) mod tape;
pub(crate) mod watch;
