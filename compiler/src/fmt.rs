//! Formatting of numbers for everything the compiler and the runtime print.
//!
//! In: an `f64`. Out: the shortest text that reads back as the same number
//! (`fmt_num`), as flat models, reduced systems, expressions and messages
//! show it. Must not: depend on any other module of the crate (it is a
//! leaf that every stage may use).

/// Shortest text that reads back as the same number.
pub fn fmt_num(x: f64) -> String {
    if x == 0.0 {
        return "0".into();
    }
    let a = x.abs();
    if (1e-4..1e15).contains(&a) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}
