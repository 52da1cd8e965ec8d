//! Structural analysis of the flat model: alias elimination, Pantelides,
//! dummy derivatives, then BLT with tearing and explicit elimination of the
//! unknowns that BLT gives explicitly; `reduced` runs them in that order
//! and builds the runtime's input IR. The graph algorithms (matching,
//! Dulmage–Mendelsohn, BLT, tearing) are `crate::graph`'s.

pub mod dae;
pub mod dummy;
pub mod pantelides;
pub mod position;
pub mod reduced;

pub use position::{Positions, SymbolPosition};

#[cfg(test)]
mod tests;
