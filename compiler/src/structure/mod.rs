//! Structural analysis of equation systems: matching and the
//! Dulmage–Mendelsohn parts (the balance check), alias elimination,
//! Pantelides, dummy derivatives, BLT with tearing, and explicit
//! elimination of the unknowns that BLT gives explicitly; `reduced` runs
//! them in that order and builds the runtime's input IR.

pub mod blt;
pub mod dae;
pub mod dummy;
pub mod matching;
pub mod observed;
pub mod pantelides;
pub mod position;
pub mod reduced;

pub use position::{Positions, SymbolPosition};

#[cfg(test)]
mod tests;
