//! Vibration analysis of the compiled model: linearization about an
//! operating point, modes, frequency responses, and the lowest modes of
//! large models by shift-invert Arnoldi.
//!
//! In: a flat model, inputs, outputs, an operating point and an
//! experiment. Out: [`linear::Linear`] (state space and sparse pencil),
//! [`linear::Mode`]s, G(jω). [`linear`] linearizes and gives the dense
//! modes and frequency responses; [`modal`] the modes of the sparse
//! pencil.
//!
//! Must not: print, or integrate itself (an operating point at a time
//! comes from a simulation through `crate::simulate`).

pub mod linear;
pub mod modal;
