//! The sweep itself: the request checked against the model, then every
//! grid point run in parallel (rayon), structural values compiled again
//! once per combination.
//!
//! In: a [`Compiled`] model, an [`Experiment`], a [`Grid`] and the
//! [`Metric`]s. Out: a [`Table`], rows in grid order. Must not: compile
//! except through the caller's [`Recompile`], or print.

use super::{Grid, Metric, Row, Table};
use crate::compiled::{CompileError, Compiled};
use crate::error::{Error, SweepError};
use crate::parameters::{NotASetting, NotSettable, Setting};
use crate::simulate::{Experiment, Simulator};
use rayon::prelude::*;
use std::cell::RefCell;
use std::sync::Mutex;
use thread_local::ThreadLocal;
use vib_compiler::diagnostic::did_you_mean;
use vib_compiler::{VarId, Variability};

/// The column of a metric on `time`, which every run has.
const TIME: usize = usize::MAX;

/// Compiles the model again with compile-time overrides (`NAME=VALUE`, the
/// structural parameters of one grid point), for a sweep over structural
/// parameters; the caller adds whatever else it compiled with.
pub type Recompile<'r> = dyn Fn(&[String]) -> Result<Compiled, CompileError> + Sync + 'r;

/// What one grid parameter changes.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Axis {
    /// A parameter or a start value, at run time.
    RunTime(Setting),
    /// A structural parameter: the model is compiled again.
    Structural,
}

/// The models compiled for the structural parameters' values seen so far
/// (by their bits), each compiled once by whichever worker needs it first.
type Recompiled =
    Mutex<rustc_hash::FxHashMap<Vec<u64>, std::sync::Arc<std::sync::OnceLock<Result<Compiled, CompileError>>>>>;

/// A checked sweep, ready to run.
pub struct Sweep<'c> {
    compiled: &'c Compiled,
    experiment: Experiment,
    grid: Grid,
    /// What each grid parameter changes.
    axes: Vec<Axis>,
    recompile: Option<&'c Recompile<'c>>,
    recompiled: Recompiled,
    metrics: Vec<Metric>,
    /// The variable each metric reads, as an index into `variables`
    /// ([`TIME`] for `time`).
    columns: Vec<usize>,
    variables: Vec<String>,
    /// A lowered simulator kept between runs (the one `new` lowered to
    /// find the recordable variables, at first).
    spare: Mutex<Option<Simulator<'c>>>,
}

impl<'c> Sweep<'c> {
    /// Checks the sweep: every grid parameter can change at run time and is
    /// not also in `experiment.parameters`, every metric's variable is
    /// recorded by a simulation, every window fits in the run.
    pub fn new(
        compiled: &'c Compiled,
        experiment: Experiment,
        grid: Grid,
        metrics: Vec<Metric>,
    ) -> Result<Sweep<'c>, Error> {
        Sweep::build(compiled, experiment, grid, metrics, None)
    }

    /// As [`Sweep::new`], and structural parameters may be swept too: for
    /// each combination of their values, `recompile` compiles the model
    /// once (in the worker that needs it first), and the runs of that
    /// combination use it. The other settings are resolved by name in each
    /// model so compiled.
    pub fn with_recompile(
        compiled: &'c Compiled,
        experiment: Experiment,
        grid: Grid,
        metrics: Vec<Metric>,
        recompile: &'c Recompile<'c>,
    ) -> Result<Sweep<'c>, Error> {
        Sweep::build(compiled, experiment, grid, metrics, Some(recompile))
    }

    fn build(
        compiled: &'c Compiled,
        mut experiment: Experiment,
        grid: Grid,
        metrics: Vec<Metric>,
        recompile: Option<&'c Recompile<'c>>,
    ) -> Result<Sweep<'c>, Error> {
        let model = &compiled.model;
        let names = || model.variables.iter().map(|v| v.name.as_str());
        let parameter_names = || {
            model
                .variables
                .iter()
                .filter(|v| v.variability == Variability::Parameter && !v.structural)
                .map(|v| v.name.as_str())
        };
        let mut axes = Vec::new();
        for p in &grid.parameters {
            let structural = model
                .variables
                .iter()
                .any(|v| v.name == p.name && v.variability == Variability::Parameter && v.structural);
            if structural && recompile.is_some() {
                axes.push(Axis::Structural);
                continue;
            }
            let id = crate::parameters::setting(model, &compiled.system, &p.name).map_err(|e| {
                let e = match e {
                    NotASetting::Start(e) => {
                        let why = format!("the start value of `{}`: {e}", p.name.trim_end_matches(".start"));
                        return SweepError::Parameter { name: p.name.clone(), why };
                    }
                    NotASetting::Parameter(e) => e,
                };
                let what = match e {
                    NotSettable::Unknown => {
                        let hint = did_you_mean(&p.name, parameter_names()).map(|b| format!("; did you mean `{b}`?")).unwrap_or_default();
                        format!("the model has no parameter `{}`{hint}", p.name)
                    }
                    NotSettable::NotAParameter => format!("`{}` is not a parameter (a sweep varies parameters)", p.name),
                    NotSettable::Constant => format!("`{}` is a constant; it cannot be swept", p.name),
                    NotSettable::Structural => format!(
                        "`{}` is a structural (or final) parameter: its value shaped the compiled model (`Sweep::with_recompile` compiles it again per value)",
                        p.name
                    ),
                };
                SweepError::Parameter { name: p.name.clone(), why: what }
            })?;
            let also_set = match id {
                Setting::Parameter(v) => experiment.parameters.iter().any(|(w, _)| *w == v),
                Setting::Start(v, _) => experiment.starts.iter().any(|(w, _)| *w == v),
            };
            if also_set {
                let why = "the parameter is also set (--set); give it once".to_string();
                return Err(SweepError::Parameter { name: p.name.clone(), why }.into());
            }
            if let Setting::Parameter(v) = id {
                for x in &p.values {
                    crate::parameters::check_value(model, v, *x)
                        .map_err(|e| SweepError::Parameter { name: p.name.clone(), why: e.to_string() })?;
                }
            }
            axes.push(Axis::RunTime(id));
        }
        if metrics.is_empty() {
            return Err(SweepError::NoMetrics.into());
        }
        // The variables a run can record: every variable that is not a parameter.
        let simulator = compiled.simulator();
        let recordable: rustc_hash::FxHashSet<&str> = simulator.variable_names().collect();
        let span = experiment.stop - experiment.start;
        let mut variables: Vec<String> = Vec::new();
        let mut columns = Vec::new();
        for m in &metrics {
            let v = m.signal.variable();
            if v == "time" {
                columns.push(TIME);
                continue;
            }
            if !recordable.contains(v) {
                let why = if names().any(|n| n == v) {
                    format!("`{v}` is a parameter or constant, not a variable that changes in time")
                } else {
                    let hint = did_you_mean(v, recordable.iter().copied())
                        .map(|b| format!("; did you mean `{b}`?"))
                        .unwrap_or_default();
                    format!("the model has no variable `{v}`{hint}")
                };
                return Err(SweepError::Metric { metric: m.to_string(), why }.into());
            }
            if let Some(w) = m.window {
                if w > span * (1.0 + 1e-12) {
                    let why = format!(
                        "the window of {w} s is longer than the run ({} to {} s)",
                        experiment.start, experiment.stop
                    );
                    return Err(SweepError::Metric { metric: m.to_string(), why }.into());
                }
            }
            let k = match variables.iter().position(|x| x == v) {
                Some(k) => k,
                None => {
                    variables.push(v.to_string());
                    variables.len() - 1
                }
            };
            columns.push(k);
        }
        experiment.variables = Some(variables.clone());
        let recompiled = Mutex::new(rustc_hash::FxHashMap::default());
        Ok(Sweep {
            compiled,
            experiment,
            grid,
            axes,
            recompile,
            recompiled,
            metrics,
            columns,
            variables,
            spare: Mutex::new(Some(simulator)),
        })
    }

    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    pub fn metrics(&self) -> &[Metric] {
        &self.metrics
    }

    /// Runs grid point `i` with `simulator` (lowered from the same model).
    /// A panic inside the run (a bug) becomes that run's error, and the
    /// simulator is lowered again.
    pub fn run_point(&self, simulator: &mut Simulator<'c>, i: usize) -> Row {
        let parameters = self.grid.point(i);
        if self.axes.contains(&Axis::Structural) {
            return self.run_recompiled(parameters);
        }
        let mut exp = self.experiment.clone();
        let settings: Vec<(Setting, f64)> = self
            .axes
            .iter()
            .zip(&parameters)
            .filter_map(|(a, x)| if let Axis::RunTime(s) = a { Some((*s, *x)) } else { None })
            .collect();
        let (values, starts) = crate::parameters::split(&settings);
        exp.parameters.extend(values);
        exp.starts.extend(starts);
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| simulator.run(&exp, &mut |_| {})));
        let outcome = match outcome {
            Ok(o) => o,
            Err(panic) => {
                *simulator = self.compiled.simulator();
                let what = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()));
                let error = format!("internal error in the simulation (a bug in vibc): {}", what.unwrap_or_default());
                return Row {
                    parameters,
                    metrics: vec![f64::NAN; self.metrics.len()],
                    error: Some(error),
                    warnings: Vec::new(),
                };
            }
        };
        self.row(parameters, outcome)
    }

    /// A run's row: its metrics, or its error.
    fn row(
        &self,
        parameters: Vec<f64>,
        outcome: Result<crate::simulate::Results, Box<crate::simulate::Failure>>,
    ) -> Row {
        match outcome {
            Ok(r) => {
                let cols: Vec<Vec<f64>> = self.variables.iter().map(|v| r.column(v).unwrap_or_default()).collect();
                let metrics = self
                    .metrics
                    .iter()
                    .zip(&self.columns)
                    .map(|(m, k)| m.evaluate(&r.times, if *k == TIME { &r.times } else { &cols[*k] }))
                    .collect();
                // A variable outside its bounds makes the run's metrics
                // meaningless: that row's error.
                if let Some(w) = r.warnings.iter().find(|w| w.code == crate::report::BOUND_WARNING) {
                    return Row {
                        parameters,
                        metrics: vec![f64::NAN; self.metrics.len()],
                        error: Some(crate::report::one_line(w)),
                        warnings: Vec::new(),
                    };
                }
                let warnings = r.warnings.iter().map(crate::report::one_line).collect();
                Row { parameters, metrics, error: None, warnings }
            }
            Err(f) => Row {
                parameters,
                metrics: vec![f64::NAN; self.metrics.len()],
                error: Some(f.to_string()),
                warnings: Vec::new(),
            },
        }
    }

    /// A grid point with structural parameters: the model compiled for
    /// their values (once per combination), the other settings and the
    /// base experiment's resolved by name in it, one run.
    fn run_recompiled(&self, parameters: Vec<f64>) -> Row {
        let failed = |error: String, parameters: Vec<f64>| Row {
            parameters,
            metrics: vec![f64::NAN; self.metrics.len()],
            error: Some(error),
            warnings: Vec::new(),
        };
        let Some(recompile) = self.recompile else {
            return failed("a structural parameter needs the model compiled again".into(), parameters);
        };
        let mut key = Vec::new();
        let mut overrides = Vec::new();
        for ((p, axis), x) in self.grid.parameters.iter().zip(&self.axes).zip(&parameters) {
            if *axis == Axis::Structural {
                key.push(x.to_bits());
                overrides.push(format!("{}={}", p.name, fmt_override(*x)));
            }
        }
        let cell = match self.recompiled.lock() {
            Ok(mut map) => map.entry(key).or_default().clone(),
            Err(_) => return failed("internal error: the compiled models' cache is poisoned".into(), parameters),
        };
        let compiled = match cell.get_or_init(|| recompile(&overrides)) {
            Ok(c) => c,
            Err(e) => return failed(format!("compiling with {}: {e}", overrides.join(", ")), parameters),
        };
        let exp = match self.experiment_for(compiled, &parameters) {
            Ok(e) => e,
            Err(e) => return failed(e.to_string(), parameters),
        };
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| compiled.simulate(&exp)));
        match outcome {
            Ok(outcome) => self.row(parameters, outcome),
            Err(_) => failed("internal error in the simulation (a bug in vibc)".into(), parameters),
        }
    }

    /// The experiment of a grid point in a model compiled again: the base
    /// experiment's parameter and start values and the grid's run-time
    /// settings, by name.
    fn experiment_for(&self, compiled: &Compiled, point: &[f64]) -> Result<Experiment, Error> {
        let base = &self.compiled.model;
        let mut exp = self.experiment.clone();
        let by_name = |v: VarId| base.var(v).name.clone();
        let mut settings: Vec<(String, f64)> =
            self.experiment.parameters.iter().map(|(v, x)| (by_name(*v), *x)).collect();
        settings.extend(self.experiment.starts.iter().map(|(v, x)| (format!("{}.start", by_name(*v)), *x)));
        for ((p, axis), x) in self.grid.parameters.iter().zip(&self.axes).zip(point) {
            if *axis != Axis::Structural {
                settings.push((p.name.clone(), *x));
            }
        }
        let mut resolved = Vec::new();
        for (name, x) in settings {
            let s = crate::parameters::setting(&compiled.model, &compiled.system, &name)
                .map_err(|e| SweepError::Recompiled { name: name.clone(), why: e.to_string() })?;
            resolved.push((s, x));
        }
        (exp.parameters, exp.starts) = crate::parameters::split(&resolved);
        Ok(exp)
    }

    /// Runs every grid point in the current rayon thread pool (each worker
    /// thread lowers its own [`Simulator`] once and reuses it), calling
    /// `progress()` after each run. The rows are in grid order.
    pub fn run(&self, progress: &(dyn Fn() + Sync)) -> Table {
        self.run_range(0..self.grid.len(), progress)
    }

    /// Runs the grid points `range` (a slice of the grid: a [`Shard`] of
    /// a job array, a batch of a distributed sweep) as [`Sweep::run`]
    /// runs them all: the table's rows are those points, in grid order,
    /// its `first` is `range.start` and its `runs` is the range's length.
    /// A range past the grid's end is cut at the end.
    ///
    /// [`Shard`]: super::Shard
    pub fn run_range(&self, range: std::ops::Range<usize>, progress: &(dyn Fn() + Sync)) -> Table {
        let range = range.start.min(self.grid.len())..range.end.min(self.grid.len());
        // Each worker thread's simulator. A run takes it out of the cell and
        // puts it back, so that a task the thread starts while waiting
        // inside a run (work stealing) lowers its own rather than sharing.
        let simulators: ThreadLocal<RefCell<Option<Simulator<'c>>>> = ThreadLocal::new();
        let rows = range
            .clone()
            .into_par_iter()
            .map(|i| {
                if self.cancelled() {
                    return None;
                }
                // The first worker to start takes the spare one.
                let cell = simulators.get_or(|| RefCell::new(self.spare.lock().ok().and_then(|mut s| s.take())));
                let taken = cell.borrow_mut().take();
                let mut sim = taken.unwrap_or_else(|| self.compiled.simulator());
                let row = self.run_point(&mut sim, i);
                *cell.borrow_mut() = Some(sim);
                progress();
                self.kept(row)
            })
            .collect::<Vec<Option<Row>>>()
            .into_iter()
            .flatten()
            .collect();
        if let Some(sim) = simulators.into_iter().find_map(RefCell::into_inner) {
            if let Ok(mut spare) = self.spare.lock() {
                *spare = Some(sim);
            }
        }
        self.table(rows, range)
    }

    /// Runs every grid point one after the other on this thread, with one
    /// simulator.
    pub fn run_sequential(&self) -> Table {
        let spare = self.spare.lock().ok().and_then(|mut s| s.take());
        let mut sim = spare.unwrap_or_else(|| self.compiled.simulator());
        let rows = (0..self.grid.len())
            .take_while(|_| !self.cancelled())
            .filter_map(|i| self.kept(self.run_point(&mut sim, i)))
            .collect();
        if let Ok(mut spare) = self.spare.lock() {
            *spare = Some(sim);
        }
        self.table(rows, 0..self.grid.len())
    }

    fn table(&self, rows: Vec<Row>, range: std::ops::Range<usize>) -> Table {
        Table {
            parameters: self.grid.names(),
            metrics: self.metrics.iter().map(|m| m.to_string()).collect(),
            rows,
            first: range.start,
            runs: range.len(),
        }
    }

    /// The experiment every run starts from (the grid's values are added
    /// to it), with the recorded variables the metrics need.
    pub fn experiment(&self) -> &Experiment {
        &self.experiment
    }

    /// The model swept.
    pub fn compiled(&self) -> &'c Compiled {
        self.compiled
    }

    /// Has the sweep been asked to stop (its experiment's token)?
    fn cancelled(&self) -> bool {
        self.experiment.cancel.as_ref().is_some_and(|c| c.is_cancelled())
    }

    /// A row to keep: once the sweep is cancelled, a run that failed may
    /// have been stopped by it, and is left out with those never started.
    fn kept(&self, row: Row) -> Option<Row> {
        (row.error.is_none() || !self.cancelled()).then_some(row)
    }
}

/// A structural parameter's value as a compile-time override: whole numbers
/// without a decimal point (an Integer parameter takes no `3.0`).
fn fmt_override(x: f64) -> String {
    if x.fract() == 0.0 && x.abs() < 1e15 {
        format!("{}", x as i64)
    } else {
        format!("{x:?}")
    }
}
