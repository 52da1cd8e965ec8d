//! Parameter sweeps by simulation: one compiled model run over a grid of
//! parameter values, in parallel (rayon), each run reduced to a few numbers
//! (metrics such as `max(abs(mass.s))` or `amplitude(mass.s, 3)`).
//!
//! In: a [`Compiled`](crate::Compiled) model, an
//! [`Experiment`](crate::simulate::Experiment) (the base of every run), a
//! [`Grid`] of non-structural parameters (or start values, `x.start`) and
//! the [`Metric`]s. Out: one [`Row`] per grid point, in grid order
//! whatever the scheduling; a run that fails gives NaN metrics and its
//! error text, and the sweep goes on.
//!
//! Everything that can be wrong with the request (unknown or structural
//! parameters, unknown variables, malformed metrics, windows longer than
//! the run) is reported by [`Sweep::new`], before any run starts.
//!
//! ```
//! use vib_runtime::{sweep, Compiled};
//!
//! let compiled = Compiled::from_source(
//!     "decay.vib",
//!     "model Decay parameter Real k = 1; Real x(start = 1, fixed = true); \
//!      equation der(x) = -k*x; annotation(experiment(StopTime = 1)); end Decay;",
//! ).expect("compiles");
//! let grid = sweep::Grid::parse(&["k=1:3:3"]).expect("a grid");
//! let metrics = vec![sweep::Metric::parse("final(x)").expect("a metric")];
//! let s = sweep::Sweep::new(&compiled, compiled.experiment(), grid, metrics).expect("checked");
//! let table = s.run(&|| {});
//! for (row, k) in table.rows.iter().zip([1.0f64, 2.0, 3.0]) {
//!     assert!((row.metrics[0] - (-k).exp()).abs() < 1e-5);
//! }
//! ```

mod grid;
mod metric;
mod runner;
mod shard;
mod table;
#[cfg(test)]
mod tests;

pub use grid::{Grid, Parameter, MAX_RUNS};
pub use metric::{Metric, Signal, Statistic, METRIC_SYNTAX};
pub use runner::{Recompile, Sweep};
pub use shard::{merge, Fingerprint, Shard, ShardFile, ShardInfo, ShardRow};
pub use table::{Row, Table};
