//! Graph algorithms on equation systems, with no knowledge of equations:
//! a system is an incidence (for each equation, the unknowns in it, as
//! indices).
//!
//! In: incidences and matchings. Out: `matching` — maximum bipartite
//! matchings (Hopcroft–Karp), the Dulmage–Mendelsohn parts of an imperfect
//! one, and a matching that grows one equation at a time
//! (`GrowingMatching`); `blt` — block-lower-triangular order (Tarjan's
//! strongly connected components) and greedy tearing of the algebraic
//! loops. `flatten` (the balance check), `structure` and the runtime's
//! initialization all use them. Must not: import any other module of the
//! crate (this is a leaf), or recurse to a depth that grows with the model.

pub mod blt;
pub mod matching;
