//! Structural analysis of equation systems. For now: maximum matching and
//! the Dulmage–Mendelsohn parts, used by the balance check of `flatten`.
//! Index reduction and BLT sorting build on this module.

pub mod blt;
pub mod dae;
pub mod dummy;
pub mod matching;
pub mod pantelides;
pub mod reduced;

#[cfg(test)]
mod tests;
