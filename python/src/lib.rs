//! `vibc._vibc`: the native half of the Python package (PyO3). It
//! compiles models and simulates them with the GIL released; the Python
//! half (`python/vibc/__init__.py`) wraps its plain results into `Model`,
//! `Result` and the exceptions, and documents the API.
//!
//! In: Python calls (a path, a class name or source text; parameter and
//! start values by name). Out: a compiled model object; simulation results
//! as NumPy arrays (one 2-D array, row per output time, that columns view
//! without copying); diagnostics as data and as the command line's text.
//!
//! Must not: hold the GIL while compiling or simulating; panic into Python
//! (errors are exceptions); change what a model means (the compiler and
//! runtime decide; this only converts).

#[path = "../../src/diagnostics_text.rs"]
mod diagnostics_text;

use numpy::{PyArray1, PyArrayMethods};
use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use pyo3::IntoPyObjectExt;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use vib_compiler::{Compilation, FlatModel, ScalarType, Variability};
use vib_runtime::linear::{self, OperatingPoint};
use vib_runtime::parameters::{self, NotSettable, StartNotSettable};
use vib_runtime::{Compiled, Experiment, Simulator};

pyo3::create_exception!(_vibc, CompileError, PyException, "A model did not compile: its diagnostics.");
pyo3::create_exception!(_vibc, ParameterError, PyValueError, "A parameter or start value that cannot be set so.");

/// How many models this process compiled (for tests: setting values must
/// not compile again).
static COMPILES: AtomicU64 = AtomicU64::new(0);

/// How many runs and sweeps Ctrl-C stopped (for tests: that it was the
/// native call that stopped, not Python after it returned).
static INTERRUPTS: AtomicU64 = AtomicU64::new(0);

/// The compiler recurses on nesting depth: it runs on a thread with a
/// large stack, as on the command line.
const STACK_SIZE: usize = 1 << 30;

self_cell::self_cell!(
    /// A compiled model and the simulators lowered from it, reused run
    /// after run (one per thread that simulates at once).
    struct Lowered {
        owner: Arc<Compiled>,
        #[not_covariant]
        dependent: Pool,
    }
);

/// Idle simulators of one model.
struct Pool<'m>(Mutex<Vec<Simulator<'m>>>);

/// A compiled model.
#[pyclass(frozen, module = "vibc._vibc")]
struct Model {
    lowered: Lowered,
}

/// What `compile` takes: a file, a class of a library, or source text.
fn compilation(source: &str, model: Option<String>, set: Vec<String>, lib: Vec<String>) -> Compilation {
    let modelicapath = std::env::var("MODELICAPATH").ok();
    let libs: Vec<std::path::PathBuf> = lib.iter().map(std::path::PathBuf::from).collect();
    let opts = vib_compiler::Options {
        model,
        overrides: set,
        library_path: vib_compiler::LibraryPath::new(&libs, modelicapath.as_deref()),
    };
    let path = std::path::Path::new(source);
    let one_line = !source.contains('\n');
    let ident = |p: &str| {
        p.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
    };
    if one_line && path.is_file() {
        vib_compiler::compile_path(path, &opts)
    } else if one_line && source.contains('.') && source.split('.').all(ident) && !source.ends_with(".vib") {
        vib_compiler::compile_class(source, &vib_compiler::Options { model: None, ..opts })
    } else if one_line && (source.ends_with(".vib") || source.ends_with(".mo")) {
        // A file name that is not there: the compiler's E0001 says so.
        vib_compiler::compile_path(path, &opts)
    } else {
        vib_compiler::compile_bytes("<string>", source.as_bytes(), &opts)
    }
}

/// One diagnostic as fields (code, message, hint, file, line, column).
type DiagnosticFields = BTreeMap<&'static str, Option<String>>;

/// Why a model did not compile: the command line's text, and every error
/// as fields.
type Failure = (String, Vec<DiagnosticFields>);

/// Compiles on a thread with the compiler's stack; the compiled model, or
/// why not.
fn compile_off_thread(
    source: String,
    model: Option<String>,
    set: Vec<String>,
    lib: Vec<String>,
) -> Result<Compiled, Failure> {
    let run = move || {
        COMPILES.fetch_add(1, Ordering::Relaxed);
        let c = compilation(&source, model, set, lib);
        let as_data = |c: &Compilation| {
            c.diagnostics
                .iter()
                .filter(|d| d.is_error())
                .map(|d| {
                    let at = d.labels.iter().find(|l| l.primary).or(d.labels.first()).map(|l| {
                        let f = c.sources.get(l.span.file);
                        (f.name.clone(), f.line_col(l.span.start))
                    });
                    BTreeMap::from([
                        ("code", Some(d.code.to_string())),
                        ("message", Some(d.message.clone())),
                        ("hint", d.hint.clone()),
                        ("file", at.as_ref().map(|a| a.0.clone())),
                        ("line", at.as_ref().map(|a| a.1 .0.to_string())),
                        ("column", at.as_ref().map(|a| a.1 .1.to_string())),
                    ])
                })
                .collect::<Vec<_>>()
        };
        match Compiled::from_compilation(&c, "<model>") {
            Ok(compiled) => Ok(compiled),
            Err(e) => {
                let errors: Vec<_> = c.diagnostics.iter().filter(|d| d.is_error()).cloned().collect();
                let text =
                    if errors.is_empty() { e.to_string() } else { diagnostics_text::to_text(&c.sources, &errors) };
                Err((text, as_data(&c)))
            }
        }
    };
    match std::thread::Builder::new().stack_size(STACK_SIZE).spawn(run).map(|h| h.join()) {
        Ok(Ok(r)) => r,
        _ => Err((
            "vibc: internal error while compiling (this is a bug; please report it with the model)".into(),
            vec![],
        )),
    }
}

fn lower(compiled: Compiled) -> Model {
    Model { lowered: Lowered::new(Arc::new(compiled), |_| Pool(Mutex::new(Vec::new()))) }
}

/// `vibc.compile`'s native part: raises `CompileError(text, diagnostics)`.
#[pyfunction]
#[pyo3(signature = (source, model=None, set=None, lib=None))]
fn compile(
    py: Python<'_>,
    source: String,
    model: Option<String>,
    set: Option<Vec<String>>,
    lib: Option<Vec<String>>,
) -> PyResult<Model> {
    let (set, lib) = (set.unwrap_or_default(), lib.unwrap_or_default());
    match py.detach(move || compile_off_thread(source, model, set, lib)) {
        Ok(c) => Ok(lower(c)),
        Err((text, diagnostics)) => {
            let list = PyList::empty(py);
            for d in diagnostics {
                let dict = PyDict::new(py);
                for (k, v) in d {
                    let v: Option<Py<PyAny>> = match (k, v) {
                        ("line" | "column", Some(n)) => Some(n.parse::<u64>().unwrap_or(0).into_py_any(py)?),
                        (_, Some(s)) => Some(s.into_py_any(py)?),
                        (_, None) => None,
                    };
                    dict.set_item(k, v)?;
                }
                list.append(dict)?;
            }
            Err(CompileError::new_err((text, list.unbind())))
        }
    }
}

/// A model saved by `Model.to_json` (what pickling stores).
#[pyfunction]
fn from_json(py: Python<'_>, text: String) -> PyResult<Model> {
    py.detach(move || Compiled::from_json(&text)).map(lower).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// How many models this process compiled.
#[pyfunction]
fn compile_count() -> u64 {
    COMPILES.load(Ordering::Relaxed)
}

/// How many runs and sweeps Ctrl-C stopped in this process.
#[pyfunction]
fn interrupt_count() -> u64 {
    INTERRUPTS.load(Ordering::Relaxed)
}

fn unit_and_doc(v: &vib_compiler::FlatVar) -> (Option<String>, Option<String>) {
    (v.unit.as_deref().map(String::from), v.doc.as_deref().map(String::from))
}

/// One dict per item, for the Python half to wrap.
fn dicts<'py>(py: Python<'py>, rows: Vec<Vec<(&'static str, Py<PyAny>)>>) -> PyResult<Bound<'py, PyList>> {
    let list = PyList::empty(py);
    for row in rows {
        let d = PyDict::new(py);
        for (k, v) in row {
            d.set_item(k, v)?;
        }
        list.append(d)?;
    }
    Ok(list)
}

fn obj<'py, T: IntoPyObject<'py>>(py: Python<'py>, x: T) -> PyResult<Py<PyAny>> {
    x.into_py_any(py)
}

#[pymethods]
impl Model {
    /// The model's (class) name.
    #[getter]
    fn name(&self) -> String {
        self.lowered.borrow_owner().model.name.clone()
    }

    /// Every parameter that is not protected: name, type, value, unit,
    /// min, max, description, and whether it is structural.
    #[getter]
    fn parameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let model = &self.lowered.borrow_owner().model;
        let mut rows = Vec::new();
        for v in model.variables.iter().filter(|v| v.variability == Variability::Parameter && !v.protected) {
            let (unit, doc) = unit_and_doc(v);
            rows.push(vec![
                ("name", obj(py, &v.name)?),
                ("type", obj(py, type_name(v.ty))?),
                ("value", obj(py, v.value)?),
                ("unit", obj(py, unit)?),
                ("min", obj(py, v.min())?),
                ("max", obj(py, v.max())?),
                ("description", obj(py, doc)?),
                ("structural", obj(py, v.structural)?),
            ]);
        }
        dicts(py, rows)
    }

    /// Every variable that is not a parameter and not protected: name,
    /// unit, description, and whether it is a state.
    #[getter]
    fn variables<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let c = self.lowered.borrow_owner();
        let states: std::collections::HashSet<&str> =
            c.system.states.iter().map(|s| c.model.var(s.var).name.as_str()).collect();
        let mut rows = Vec::new();
        for v in c
            .model
            .variables
            .iter()
            .filter(|v| !matches!(v.variability, Variability::Parameter | Variability::Constant) && !v.protected)
        {
            let (unit, doc) = unit_and_doc(v);
            rows.push(vec![
                ("name", obj(py, &v.name)?),
                ("type", obj(py, type_name(v.ty))?),
                ("unit", obj(py, unit)?),
                ("description", obj(py, doc)?),
                ("state", obj(py, states.contains(v.name.as_str()))?),
            ]);
        }
        dicts(py, rows)
    }

    /// The states the integrator solves for, in its order.
    #[getter]
    fn states(&self) -> Vec<String> {
        let c = self.lowered.borrow_owner();
        c.system.states.iter().map(|s| c.model.var(s.var).name.clone()).collect()
    }

    /// The model's experiment: start, stop, interval, tolerance.
    #[getter]
    fn experiment(&self) -> (f64, f64, f64, f64) {
        let e = self.lowered.borrow_owner().experiment();
        (e.start, e.stop, e.interval, e.solver.rtol)
    }

    /// Writes the model as an FMU to `path` (`kind`: `me`, `cs` or
    /// `both`), with `library` (libvib_fmu.so) as its binary.
    fn export_fmu(&self, py: Python<'_>, path: String, kind: String, library: String) -> PyResult<()> {
        let kind: vib_fmu::FmuKind = kind.parse().map_err(|e| PyValueError::new_err(format!("kind must be {e}")))?;
        let c = self.lowered.borrow_owner();
        py.detach(|| vib_fmu::write_fmu(c, std::path::Path::new(&path), kind, std::path::Path::new(&library)))
            .map_err(PyValueError::new_err)
    }

    /// The compiled model as JSON (what pickling stores).
    fn to_json(&self, py: Python<'_>) -> String {
        let c = self.lowered.borrow_owner().clone();
        py.detach(move || c.to_json())
    }

    /// Simulates; returns `(time, names, values, error)`: the output
    /// times, the variables' names, a 2-D array (a row per time) and
    /// `None`, or for a run that failed what it computed and
    /// `(code, message, time, text)`.
    #[pyo3(signature = (stop_time=None, interval=None, tol=None, atol=None, params=None, starts=None, vars=None))]
    // Python's keyword arguments fix the signature (the CLI's options).
    #[allow(clippy::too_many_arguments)]
    fn simulate<'py>(
        &self,
        py: Python<'py>,
        stop_time: Option<f64>,
        interval: Option<f64>,
        tol: Option<f64>,
        atol: Option<f64>,
        params: Option<BTreeMap<String, f64>>,
        starts: Option<BTreeMap<String, f64>>,
        vars: Option<Vec<String>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let c = self.lowered.borrow_owner();
        let mut exp = self.run_experiment((stop_time, interval), (tol, atol), params, starts)?;
        if let Some(vars) = &vars {
            for v in vars {
                if !c.model.variables.iter().any(|x| &x.name == v) {
                    let hint =
                        vib_compiler::diagnostic::did_you_mean(v, c.model.variables.iter().map(|x| x.name.as_str()))
                            .map(|b| format!("; did you mean `{b}`?"))
                            .unwrap_or_default();
                    return Err(pyo3::exceptions::PyKeyError::new_err(format!(
                        "the model has no variable `{v}`{hint}"
                    )));
                }
            }
            exp.variables = Some(vars.clone());
        }
        let cancel = vib_runtime::CancelToken::new();
        exp.cancel = Some(cancel.clone());
        let mut interrupted: Option<PyErr> = None;
        let (results, failure) = py.detach(|| {
            self.with_simulator(|sim| {
                // Ctrl-C (a Jupyter interrupt): looked at after an output
                // point, at most every 0.1 s, with the GIL taken back for
                // that moment (Python runs signal handlers on the main
                // thread only, so this is the thread to look from).
                let mut last = std::time::Instant::now();
                let mut watch = |_: f64| {
                    if interrupted.is_none() && last.elapsed() >= std::time::Duration::from_millis(100) {
                        last = std::time::Instant::now();
                        if let Err(e) = Python::attach(|py| py.check_signals()) {
                            cancel.cancel();
                            INTERRUPTS.fetch_add(1, Ordering::Relaxed);
                            interrupted = Some(e);
                        }
                    }
                };
                match sim.run(&exp, &mut watch) {
                    Ok(r) => (r, None),
                    Err(f) => (f.partial, Some(f.error)),
                }
            })
        });
        if let Some(e) = interrupted {
            return Err(e);
        }
        let results = match &vars {
            Some(v) => results.select(v),
            None => results,
        };
        let (rows, cols) = (results.times.len(), results.names.len());
        let flat: Vec<f64> = results.rows().flat_map(|r| r.iter().copied()).collect();
        let values = PyArray1::from_vec(py, flat).reshape([rows, cols])?;
        let time = PyArray1::from_vec(py, results.times.clone());
        let error = failure.map(|e| run_error_fields(&e));
        (time, results.names, values, error).into_pyobject(py).map(|b| b.into_any())
    }

    /// Runs the grid points `first..last` (default all) of the Cartesian
    /// product of `grid` (pairs of a parameter or `x.start` name and its
    /// values; the first varies slowest) on `threads` threads (default one
    /// per core), with the GIL released; each run reduced to `metrics`.
    /// Returns `(parameters, metrics, errors, warnings)`: two 2-D arrays
    /// (a row per run), a list of `None` or the run's error, and a list of
    /// lists of warnings; Ctrl-C stops the runs and raises
    /// `KeyboardInterrupt`. `progress(done)` is called on this thread
    /// about every 0.1 s.
    #[pyo3(signature = (grid, metrics, first=0, last=None, threads=None, stop_time=None, interval=None, tol=None, atol=None, params=None, starts=None, progress=None))]
    // Python's keyword arguments fix the signature (the CLI's options).
    #[allow(clippy::too_many_arguments)]
    fn sweep<'py>(
        &self,
        py: Python<'py>,
        grid: Vec<(String, Vec<f64>)>,
        metrics: Vec<String>,
        first: usize,
        last: Option<usize>,
        threads: Option<usize>,
        stop_time: Option<f64>,
        interval: Option<f64>,
        tol: Option<f64>,
        atol: Option<f64>,
        params: Option<BTreeMap<String, f64>>,
        starts: Option<BTreeMap<String, f64>>,
        progress: Option<Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        use vib_runtime::sweep::{Grid, Metric, Parameter, Sweep};
        let c = self.lowered.borrow_owner();
        let mut exp = self.run_experiment((stop_time, interval), (tol, atol), params, starts)?;
        let cancel = vib_runtime::CancelToken::new();
        exp.cancel = Some(cancel.clone());
        let grid = if grid.is_empty() {
            Grid::single()
        } else {
            Grid::new(grid.into_iter().map(|(name, values)| Parameter { name, values }).collect())
                .map_err(analysis_error)?
        };
        let metrics = metrics
            .iter()
            .map(|m| Metric::parse(m).map_err(|e| PyValueError::new_err(e.to_string())))
            .collect::<PyResult<Vec<_>>>()?;
        let sweep = Sweep::new(c, exp, grid, metrics).map_err(analysis_error)?;
        let runs = sweep.grid().len();
        let range = first.min(runs)..last.unwrap_or(runs).clamp(first.min(runs), runs);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.unwrap_or(0))
            .build()
            .map_err(|e| PyException::new_err(format!("cannot start the worker threads: {e}")))?;
        let done = std::sync::atomic::AtomicUsize::new(0);
        let step = || {
            done.fetch_add(1, Ordering::Relaxed);
        };
        let ended = (Mutex::new(false), std::sync::Condvar::new());
        let mut interrupted = None;
        let table = std::thread::scope(|scope| {
            let worker = scope.spawn(|| {
                let table = pool.install(|| sweep.run_range(range.clone(), &step));
                *ended.0.lock().unwrap_or_else(|p| p.into_inner()) = true;
                ended.1.notify_all();
                table
            });
            // This thread (the one that called, the main thread in a
            // script) waits with the GIL released, and looks at Ctrl-C and
            // reports progress between waits.
            loop {
                let finished = py.detach(|| {
                    let flag = ended.0.lock().unwrap_or_else(|p| p.into_inner());
                    let wait = std::time::Duration::from_millis(100);
                    let (flag, _) = ended.1.wait_timeout_while(flag, wait, |f| !*f).unwrap_or_else(|p| p.into_inner());
                    *flag
                });
                if interrupted.is_none() {
                    if let Err(e) = py.check_signals() {
                        cancel.cancel();
                        INTERRUPTS.fetch_add(1, Ordering::Relaxed);
                        interrupted = Some(e);
                    }
                }
                if let Some(p) = &progress {
                    if let Err(e) = p.call1((done.load(Ordering::Relaxed),)) {
                        cancel.cancel();
                        interrupted.get_or_insert(e);
                    }
                }
                if finished {
                    break;
                }
            }
            worker.join()
        })
        .map_err(|_| PyException::new_err("vibc: internal error in a sweep (this is a bug; please report it)"))?;
        if let Some(e) = interrupted {
            return Err(e);
        }
        let (p, m) = (table.parameters.len(), table.metrics.len());
        let n = table.rows.len();
        let values: Vec<f64> = table.rows.iter().flat_map(|r| r.parameters.iter().copied()).collect();
        let results: Vec<f64> = table.rows.iter().flat_map(|r| r.metrics.iter().copied()).collect();
        let errors: Vec<Option<String>> = table.rows.iter().map(|r| r.error.clone()).collect();
        let warnings: Vec<Vec<String>> = table.rows.iter().map(|r| r.warnings.clone()).collect();
        let values = PyArray1::from_vec(py, values).reshape([n, p])?;
        let results = PyArray1::from_vec(py, results).reshape([n, m])?;
        (values, results, errors, warnings).into_pyobject(py).map(|b| b.into_any())
    }

    /// Starts a session from consistent initial values: a simulation that
    /// the caller advances (and whose top-level inputs it sets) as it goes.
    #[pyo3(signature = (stop_time=None, tol=None, atol=None, params=None, starts=None))]
    // Python's keyword arguments fix the signature (the CLI's options).
    #[allow(clippy::too_many_arguments)]
    fn session(
        &self,
        py: Python<'_>,
        stop_time: Option<f64>,
        tol: Option<f64>,
        atol: Option<f64>,
        params: Option<BTreeMap<String, f64>>,
        starts: Option<BTreeMap<String, f64>>,
    ) -> PyResult<Session> {
        let c = self.lowered.borrow_owner();
        let exp = self.run_experiment((stop_time, None), (tol, atol), params, starts)?;
        let started = py.detach(|| self.with_simulator(|sim| sim.start(&exp)));
        let session = started.map_err(|f| run_error(&f.error))?;
        let vars = &c.model.variables;
        let inputs = (0..vars.len())
            .filter(|i| vars[*i].external_input)
            .map(|i| (vars[i].name.clone(), vib_compiler::VarId(i as u32)))
            .collect();
        Ok(Session { inner: Mutex::new(session), inputs })
    }

    /// `x' = A x + B u, y = C x + D u` about `at`: a dict with `A`, `B`,
    /// `C`, `D` (NumPy arrays), `states`, `inputs`, `outputs`, `time`.
    #[pyo3(signature = (inputs, outputs, at=None, input_values=None, params=None, starts=None))]
    // Python's keyword arguments fix the signature (the CLI's options).
    #[allow(clippy::too_many_arguments)]
    fn linearize<'py>(
        &self,
        py: Python<'py>,
        inputs: Vec<String>,
        outputs: Vec<String>,
        at: Option<Bound<'py, PyAny>>,
        input_values: Option<BTreeMap<String, f64>>,
        params: Option<BTreeMap<String, f64>>,
        starts: Option<BTreeMap<String, f64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let exp = self.experiment_with(params, starts)?;
        let lin = self.linear(py, (inputs, outputs), at, input_values, (exp, true))?;
        let d = PyDict::new(py);
        for (k, m) in [("A", &lin.a), ("B", &lin.b), ("C", &lin.c), ("D", &lin.d)] {
            d.set_item(k, matrix(py, m)?)?;
        }
        d.set_item("states", &lin.states)?;
        d.set_item("inputs", &lin.inputs)?;
        d.set_item("outputs", &lin.outputs)?;
        d.set_item("time", lin.time)?;
        Ok(d)
    }

    /// The modes about `at`, lowest first: dicts of `omega_n`, `freq_hz`,
    /// `omega_d`, `zeta`, `kind`, `eigenvalue` (complex) and `shape` (the
    /// position states' entries, largest 1).
    #[pyo3(signature = (at=None, count=None, near=None, input_values=None, params=None, starts=None))]
    // Python's keyword arguments fix the signature (the CLI's options).
    #[allow(clippy::too_many_arguments)]
    fn modes<'py>(
        &self,
        py: Python<'py>,
        at: Option<Bound<'py, PyAny>>,
        count: Option<usize>,
        near: Option<f64>,
        input_values: Option<BTreeMap<String, f64>>,
        params: Option<BTreeMap<String, f64>>,
        starts: Option<BTreeMap<String, f64>>,
    ) -> PyResult<Bound<'py, PyList>> {
        let exp = self.experiment_with(params, starts)?;
        let lin = self.linear(py, (Vec::new(), Vec::new()), at, input_values, (exp, false))?;
        let found = py.detach(|| vib_runtime::modal::modes_of(&lin, count, near));
        let modes = found.map_err(analysis_error)?;
        let list = PyList::empty(py);
        for m in modes {
            let d = PyDict::new(py);
            d.set_item("omega_n", m.omega_n)?;
            d.set_item("freq_hz", m.freq_hz)?;
            d.set_item("omega_d", m.omega_d)?;
            d.set_item("zeta", m.zeta)?;
            d.set_item("kind", m.kind.name())?;
            d.set_item("eigenvalue", (m.eigenvalue.re, m.eigenvalue.im))?;
            d.set_item("shape", m.shape.into_iter().collect::<BTreeMap<_, _>>())?;
            list.append(d)?;
        }
        Ok(list)
    }

    /// G(jω) from `input` to `output` at `omega` (rad/s): the real and
    /// imaginary parts, as two NumPy arrays.
    #[pyo3(signature = (input, output, omega, at=None, input_values=None, params=None, starts=None))]
    // Python's keyword arguments fix the signature (the CLI's options).
    #[allow(clippy::too_many_arguments)]
    fn freqresp<'py>(
        &self,
        py: Python<'py>,
        input: String,
        output: String,
        omega: Vec<f64>,
        at: Option<Bound<'py, PyAny>>,
        input_values: Option<BTreeMap<String, f64>>,
        params: Option<BTreeMap<String, f64>>,
        starts: Option<BTreeMap<String, f64>>,
    ) -> PyResult<Complex<'py>> {
        if omega.iter().any(|w| !w.is_finite() || *w < 0.0) {
            return Err(PyValueError::new_err("omega must be finite frequencies in rad/s, not negative"));
        }
        let exp = self.experiment_with(params, starts)?;
        let lin = self.linear(py, (vec![input], vec![output]), at, input_values, (exp, false))?;
        let g = py.detach(|| linear::frequency_response(&lin, 0, 0, &omega));
        let re: Vec<f64> = g.iter().map(|z| z.re).collect();
        let im: Vec<f64> = g.iter().map(|z| z.im).collect();
        Ok((PyArray1::from_vec(py, re), PyArray1::from_vec(py, im)))
    }
}

impl Model {
    /// Runs `f` with an idle simulator of this model (lowered now if all
    /// are busy), returned to the pool afterwards.
    fn with_simulator<R>(&self, f: impl FnOnce(&mut Simulator<'_>) -> R) -> R {
        self.lowered.with_dependent(|c, pool| {
            let idle = pool.0.lock().unwrap_or_else(|p| p.into_inner()).pop();
            let mut sim = idle.unwrap_or_else(|| Simulator::new(&c.model, c.system.clone()));
            let r = f(&mut sim);
            pool.0.lock().unwrap_or_else(|p| p.into_inner()).push(sim);
            r
        })
    }

    /// The experiment of a run: the model's, with the call's stop time and
    /// interval, tolerances, parameter and start values, each checked.
    fn run_experiment(
        &self,
        (stop, interval): (Option<f64>, Option<f64>),
        (tol, atol): (Option<f64>, Option<f64>),
        params: Option<BTreeMap<String, f64>>,
        starts: Option<BTreeMap<String, f64>>,
    ) -> PyResult<Experiment> {
        timed(self.lowered.borrow_owner(), self.experiment_with(params, starts)?, (stop, interval), (tol, atol))
    }

    /// The experiment with the call's parameter and start values, checked.
    fn experiment_with(
        &self,
        params: Option<BTreeMap<String, f64>>,
        starts: Option<BTreeMap<String, f64>>,
    ) -> PyResult<Experiment> {
        let c = self.lowered.borrow_owner();
        let mut exp = c.experiment();
        for (name, x) in params.unwrap_or_default() {
            let v = parameters::settable(&c.model, &name).map_err(|e| not_settable(&c.model, &name, e))?;
            parameters::check_value(&c.model, v, x).map_err(|e| ParameterError::new_err(e.to_string()))?;
            parameters::check_bounds(&c.model, v, x).map_err(|e| ParameterError::new_err(e.to_string()))?;
            exp.parameters.push((v, x));
        }
        for (name, x) in starts.unwrap_or_default() {
            let (v, _) = parameters::start_role(&c.model, &c.system, &name)
                .map_err(|e| start_not_settable(&c.model, &name, e))?;
            if !x.is_finite() {
                return Err(ParameterError::new_err(format!("the start value of `{name}` must be finite (it is {x})")));
            }
            exp.starts.push((v, x));
        }
        Ok(exp)
    }

    /// Linearizes with the GIL released; `at` is `start` (the default),
    /// `steady` or a time; the inputs in `input_values` are held there;
    /// the dense state-space form when `state_space`.
    fn linear(
        &self,
        py: Python<'_>,
        io: (Vec<String>, Vec<String>),
        at: Option<Bound<'_, PyAny>>,
        input_values: Option<BTreeMap<String, f64>>,
        (exp, state_space): (Experiment, bool),
    ) -> PyResult<linear::Linear> {
        let at: OperatingPoint = match at {
            None => OperatingPoint::Start,
            Some(at) => match at.extract::<f64>() {
                Ok(t) => OperatingPoint::Time(t),
                Err(_) => at
                    .extract::<String>()?
                    .parse()
                    .map_err(|e: vib_runtime::Error| PyValueError::new_err(e.to_string()))?,
            },
        };
        let options =
            linear::Options { input_values: input_values.unwrap_or_default().into_iter().collect(), state_space };
        let c = self.lowered.borrow_owner();
        py.detach(|| {
            linear::linearize_reduced(
                &c.model,
                std::borrow::Cow::Borrowed(&c.system),
                (&io.0, &io.1),
                at,
                &exp,
                &options,
            )
        })
        .map_err(analysis_error)
    }
}

/// A simulation in progress (`Model.session`), advanced from Python.
#[pyclass(frozen, module = "vibc._vibc")]
struct Session {
    inner: Mutex<vib_runtime::Session>,
    /// The model's top-level inputs, by name.
    inputs: Vec<(String, vib_compiler::VarId)>,
}

pyo3::create_exception!(_vibc, RunError, PyException, "A run that stopped: (code, message, time, text).");

/// A run's error as `RunError((code, message, time, text))`, which the
/// Python half raises as `SimulationError`.
fn run_error(e: &vib_runtime::report::RunError) -> PyErr {
    RunError::new_err(run_error_fields(e))
}

/// A run's error as `(code, message, time, text)`, the text as the
/// command line prints it.
fn run_error_fields(e: &vib_runtime::report::RunError) -> (String, String, f64, String) {
    let text = format!("error[{}]: {}", e.code(), e.diagnostic.message)
        + &e.diagnostic.hint.as_ref().map(|h| format!("\n  = help: {h}")).unwrap_or_default();
    (e.code().to_string(), e.diagnostic.message.clone(), e.time, text)
}

impl Session {
    fn lock(&self) -> std::sync::MutexGuard<'_, vib_runtime::Session> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

#[pymethods]
impl Session {
    /// The current time.
    #[getter]
    fn time(&self) -> f64 {
        self.lock().time()
    }

    /// The stop time (never passed).
    #[getter]
    fn stop_time(&self) -> f64 {
        self.lock().stop_time()
    }

    /// The recorded variables' names.
    #[getter]
    fn names(&self) -> Vec<String> {
        self.lock().names().to_vec()
    }

    /// The model's top-level inputs' names.
    #[getter]
    fn inputs(&self) -> Vec<String> {
        self.inputs.iter().map(|(n, _)| n.clone()).collect()
    }

    /// The recorded variables' values at the current time, in `names`' order.
    fn values<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let values = self.lock().values();
        PyArray1::from_vec(py, values)
    }

    /// The current value of top-level input `name`.
    fn input(&self, name: &str) -> PyResult<f64> {
        let id = self.input_id(name)?;
        Ok(self.lock().input(id).unwrap_or(f64::NAN))
    }

    /// Sets top-level input `name` to `value` from now on (held until set
    /// again; the integration restarts here, as at an event).
    fn set_input(&self, py: Python<'_>, name: &str, value: f64) -> PyResult<()> {
        let id = self.input_id(name)?;
        py.detach(|| self.lock().set_input(id, value)).map_err(|e| match e {
            vib_runtime::Error::Run(r) => run_error(&r),
            e => ParameterError::new_err(format!("`{name}`: {e}")),
        })
    }

    /// Integrates to `t` (at most the stop time), with the GIL released,
    /// handling events on the way. On failure the session stays at the
    /// last time reached.
    fn advance_to(&self, py: Python<'_>, t: f64) -> PyResult<()> {
        if !t.is_finite() {
            return Err(PyValueError::new_err(format!("the time to advance to must be finite (it is {t})")));
        }
        py.detach(|| self.lock().advance_to(t)).map_err(|e| run_error(&e))
    }
}

impl Session {
    fn input_id(&self, name: &str) -> PyResult<vib_compiler::VarId> {
        self.inputs.iter().find(|(n, _)| n == name).map(|(_, v)| *v).ok_or_else(|| {
            let known: Vec<&str> = self.inputs.iter().map(|(n, _)| n.as_str()).collect();
            ParameterError::new_err(format!(
                "`{name}` is not an input of the model (its inputs: {})",
                if known.is_empty() { "none".to_string() } else { known.join(", ") }
            ))
        })
    }
}

/// A runtime error of an analysis as a Python exception: names and values
/// as `ParameterError`, the rest (singular, no equilibrium) as `ValueError`.
fn analysis_error(e: vib_runtime::Error) -> PyErr {
    use vib_runtime::error::SweepError;
    match e {
        vib_runtime::Error::Name(_)
        | vib_runtime::Error::Invalid(_)
        | vib_runtime::Error::Sweep(SweepError::Parameter { .. }) => ParameterError::new_err(e.to_string()),
        e => PyValueError::new_err(e.to_string()),
    }
}

/// Complex values as their real and imaginary parts.
type Complex<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>);

/// A dense matrix as a 2-D NumPy array.
fn matrix<'py>(py: Python<'py>, m: &linear::Mat<f64>) -> PyResult<Bound<'py, PyAny>> {
    let (r, c) = (m.nrows(), m.ncols());
    let flat: Vec<f64> = (0..r).flat_map(|i| (0..c).map(move |j| (i, j))).map(|(i, j)| m[(i, j)]).collect();
    Ok(PyArray1::from_vec(py, flat).reshape([r, c])?.into_any())
}

fn type_name(ty: ScalarType) -> &'static str {
    match ty {
        ScalarType::Real => "Real",
        ScalarType::Integer => "Integer",
        ScalarType::Boolean => "Boolean",
        _ => "String",
    }
}

/// `exp` with the call's stop time, interval and tolerances, checked as
/// `vibc run` checks its options.
fn timed(
    c: &Compiled,
    mut exp: Experiment,
    (stop, interval): (Option<f64>, Option<f64>),
    (tol, atol): (Option<f64>, Option<f64>),
) -> PyResult<Experiment> {
    if let Some(t) = stop {
        exp.stop = t;
        exp.interval = Experiment::default_interval(&c.model, exp.start, exp.stop);
    }
    if let Some(dt) = interval {
        exp.interval = dt;
    }
    if let Some(r) = tol {
        exp.solver.rtol = r;
    }
    if let Some(a) = atol {
        exp.solver.atol = a;
    }
    let points = (exp.stop - exp.start) / exp.interval;
    if !(exp.stop > exp.start && exp.interval > 0.0 && points.is_finite() && points <= 1e8) {
        return Err(PyValueError::new_err(format!(
            "the stop time must be after the start time ({}) and the interval positive, for at most 10^8 points (stop_time = {}, interval = {})",
            exp.start, exp.stop, exp.interval
        )));
    }
    let (rtol, atol) = (exp.solver.rtol, exp.solver.atol);
    if !(rtol > 0.0 && rtol < 1.0 && atol > 0.0 && atol.is_finite()) {
        return Err(PyValueError::new_err("tol must be between 0 and 1 and atol positive"));
    }
    Ok(exp)
}

fn not_settable(model: &FlatModel, name: &str, e: NotSettable) -> PyErr {
    let hint = match e {
        NotSettable::Structural => format!("; compile again with it: vibc.compile(…, set={{\"{name}\": …}})"),
        NotSettable::Unknown => {
            vib_compiler::diagnostic::did_you_mean(name, model.variables.iter().map(|v| v.name.as_str()))
                .map(|b| format!("; did you mean `{b}`?"))
                .unwrap_or_default()
        }
        _ => String::new(),
    };
    ParameterError::new_err(format!("`{name}` cannot be set when simulating: {e}{hint}"))
}

fn start_not_settable(_model: &FlatModel, name: &str, e: StartNotSettable) -> PyErr {
    ParameterError::new_err(format!("the start value of `{name}` cannot be set: {e}"))
}

#[pymodule]
fn _vibc(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Model>()?;
    m.add_class::<Session>()?;
    m.add_function(wrap_pyfunction!(compile, m)?)?;
    m.add_function(wrap_pyfunction!(from_json, m)?)?;
    m.add_function(wrap_pyfunction!(compile_count, m)?)?;
    m.add_function(wrap_pyfunction!(interrupt_count, m)?)?;
    m.add("CompileError", m.py().get_type::<CompileError>())?;
    m.add("ParameterError", m.py().get_type::<ParameterError>())?;
    m.add("RunError", m.py().get_type::<RunError>())?;
    Ok(())
}
