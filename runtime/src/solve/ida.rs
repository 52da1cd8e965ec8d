//! A safe wrapper around SUNDIALS IDA (vendored SUNDIALS 7, static).
//!
//! This is the runtime's low-level layer, public for those who integrate
//! a DAE of their own with IDA (the hand-written-IDA baseline in
//! `runtime/examples/baseline.rs` does): a model is simulated through
//! [`crate::Compiled`] or [`crate::simulate::Simulator`], which build the
//! [`DaeProblem`] from the compiled model. [`Options`] (tolerances, step
//! limits) and [`Stats`] are what those APIs take and report.
//!
//! The problem (residual, Jacobian, which unknowns are differential) is a
//! [`DaeProblem`]; [`Ida`] owns every SUNDIALS object it creates and frees
//! them in `Drop`. Errors from IDA become [`IdaError`]s carrying IDA's flag
//! name and the time. Callbacks never unwind into C: a panic inside the
//! problem is caught and reported as an unrecoverable failure.

use std::ffi::CStr;
use std::os::raw::{c_int, c_long, c_void};
use std::panic::{catch_unwind, AssertUnwindSafe};
use sundials_sys as sun;

/// A DAE `F(t, y, y') = 0` for IDA.
pub trait DaeProblem {
    fn size(&self) -> usize;
    /// Which unknowns are differential (their derivative appears).
    fn differential(&self) -> Vec<bool>;
    /// Writes `F(t, y, y')` to `r`. Returns false if a value is not finite
    /// (IDA then retries with a smaller step).
    fn residual(&mut self, t: f64, y: &[f64], yp: &[f64], r: &mut [f64]) -> bool;
    /// Writes `dF/dy + cj·dF/dy'` as (row, column, value) triples, each
    /// index below [`DaeProblem::size`] (one out of range is a bug, reported
    /// as a failure of the run).
    fn jacobian(&mut self, t: f64, cj: f64, y: &[f64], yp: &[f64], out: &mut dyn FnMut(usize, usize, f64));
    /// How many root functions (event indicators) the problem has.
    fn n_roots(&self) -> usize {
        0
    }
    /// Writes the root functions at (t, y, y').
    fn roots(&mut self, _t: f64, _y: &[f64], _yp: &[f64], _g: &mut [f64]) {}
    /// For each residual, the unknown it is matched to (solved for) in the
    /// compiler's BLT, if known: the sparse solver puts these entries on
    /// the diagonal, where pivoting keeps them and fill-in stays small.
    fn matching(&self) -> Option<Vec<usize>> {
        None
    }
    /// Each unknown's nominal magnitude, where the model gives one: its
    /// absolute tolerance is then `rtol·|nominal|` instead of
    /// [`Options::atol`] (see [`absolute_tolerances`]).
    fn nominals(&self) -> Vec<Option<f64>> {
        Vec::new()
    }
    /// Has the run been asked to stop? Checked before every residual
    /// evaluation (an atomic load), which then fails unrecoverably, so
    /// that IDA returns at once even inside a long step.
    fn cancelled(&self) -> bool {
        false
    }
}

/// The absolute tolerance of each unknown: `rtol·|nominal|` where the
/// problem gives a nominal value, else `opts.atol`.
pub fn absolute_tolerances(nominals: &[Option<f64>], n: usize, opts: &Options) -> Vec<f64> {
    (0..n)
        .map(|i| match nominals.get(i).copied().flatten() {
            Some(nom) if nom.is_finite() && nom != 0.0 => opts.rtol * nom.abs(),
            _ => opts.atol,
        })
        .collect()
}

/// What an integration call ended with.
#[derive(Clone, Debug, PartialEq)]
pub enum Reached {
    /// The requested output time.
    Time(f64),
    /// A root of the event indicators: for each, 0 (none), +1 (rising) or
    /// −1 (falling).
    Root(f64, Vec<i32>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct IdaError {
    /// IDA's name for the failure, e.g. `IDA_CONV_FAIL`.
    pub flag: String,
    pub time: f64,
    pub during: &'static str,
    /// The unknowns that dominated the last error estimate, by name, with
    /// their weighted local error (filled in by the simulation).
    pub culprits: Vec<(String, f64)>,
}

impl std::fmt::Display for IdaError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "IDA failed during {} at t = {}: {}", self.during, self.time, self.flag)?;
        if !self.culprits.is_empty() {
            let list: Vec<String> = self.culprits.iter().map(|(n, x)| format!("{n} ({x:.3e})")).collect();
            write!(f, "; largest weighted local errors: {}", list.join(", "))?;
        }
        Ok(())
    }
}

impl std::error::Error for IdaError {}

/// Solver options; every one documents its default.
#[derive(Clone, Debug)]
pub struct Options {
    /// Relative tolerance (default 1e-6, or the experiment's Tolerance).
    pub rtol: f64,
    /// Absolute tolerance of the unknowns whose variables have no
    /// `nominal` (default 1e-8, or `--atol`); an unknown with a nominal
    /// value gets `rtol·|nominal|` ([`absolute_tolerances`]).
    pub atol: f64,
    /// Maximum internal steps between two outputs (default 100,000).
    pub max_steps: i64,
    /// Systems with more unknowns than this use the sparse LU (faer)
    /// instead of the dense one (default 64).
    pub dense_limit: usize,
    /// Use the runtime's own LU at every size (default false; runs of
    /// hybrid models turn it on): where the iteration matrix is singular
    /// it falls back to the minimum-norm solution, which friction
    /// elements stuck together on one load need (`solve/min_norm.rs`);
    /// SUNDIALS' dense LU fails there.
    pub min_norm_fallback: bool,
    /// Leave the algebraic unknowns out of the local error test (default
    /// true). After index reduction they include dummy derivatives —
    /// accelerations and forces that the constraints determine exactly —
    /// and testing their error makes IDA take tiny steps and fail
    /// (measured on the Cartesian pendulum: it fails within 5 s with the
    /// test, runs 20 s in 2,948 steps without).
    pub suppress_algebraic_error: bool,
    /// At output times between IDA's steps, solve the algebraic unknowns
    /// and the derivatives from the interpolated states (default true):
    /// every written value is then as accurate as the states. False keeps
    /// IDA's interpolation of them, which is cheaper and can be far off
    /// for algebraic unknowns that depend nonlinearly on the states (see
    /// `runtime/src/solve/consistent.rs`).
    pub consistent_outputs: bool,
}

impl Default for Options {
    fn default() -> Options {
        Options {
            rtol: 1e-6,
            atol: 1e-8,
            max_steps: 100_000,
            dense_limit: 64,
            min_norm_fallback: false,
            suppress_algebraic_error: true,
            consistent_outputs: true,
        }
    }
}

/// Solver statistics.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    pub steps: i64,
    pub residual_evals: i64,
    pub jacobian_evals: i64,
    pub error_test_failures: i64,
    pub convergence_failures: i64,
}

struct UserData<P> {
    problem: P,
    panicked: bool,
    /// The problem's size and number of root functions when IDA was set
    /// up: the lengths of the vectors and arrays IDA hands the callbacks.
    n: usize,
    n_roots: usize,
}

pub struct Ida<P: DaeProblem + 'static> {
    ctx: sun::SUNContext,
    mem: *mut c_void,
    y: sun::N_Vector,
    yp: sun::N_Vector,
    id: sun::N_Vector,
    mat: sun::SUNMatrix,
    ls: sun::SUNLinearSolver,
    data: Box<UserData<P>>,
    n: usize,
    t: f64,
    /// Counters of the runs before the last restart (IDAReInit zeroes
    /// IDA's own).
    earlier: Stats,
}

// SAFETY: every SUNDIALS object behind these pointers (the context, IDA's
// memory, the vectors, the matrix and the linear solver) was created by
// this `Ida` for it alone and is freed by its `Drop`, and the user data is
// the owned `Box`; SUNDIALS keeps no thread-local state for them (serial
// vectors, a context without a profiler or MPI communicator), so moving
// the whole to another thread, which then has it alone, is sound (a
// Python session advanced with the GIL released). Not `Sync`: IDA's calls
// mutate all of it.
unsafe impl<P: DaeProblem + Send + 'static> Send for Ida<P> {}

/// The values of a serial N_Vector.
///
/// # Safety
/// `v` must be a live serial N_Vector of length `n`, not written through
/// any other path while the slice is used.
unsafe fn slice<'a>(v: sun::N_Vector, n: usize) -> &'a [f64] {
    // SAFETY: the caller's contract: N_VGetArrayPointer of a serial vector
    // is its data array of `n` doubles.
    unsafe { std::slice::from_raw_parts(sun::N_VGetArrayPointer(v), n) }
}

/// The values of a serial N_Vector, writable.
///
/// # Safety
/// As [`slice`], and no other reference to `v`'s data may be alive while
/// this one is used.
unsafe fn slice_mut<'a>(v: sun::N_Vector, n: usize) -> &'a mut [f64] {
    // SAFETY: as in `slice`; the caller guarantees the access is exclusive.
    unsafe { std::slice::from_raw_parts_mut(sun::N_VGetArrayPointer(v), n) }
}

/// The user data IDA passes to a callback.
///
/// # Safety
/// `user` must be the pointer `Ida::new` gave IDASetUserData, and no other
/// reference to the data may be alive while the result is used.
unsafe fn user_data<'a, P>(user: *mut c_void) -> &'a mut UserData<P> {
    // SAFETY: the caller's contract: `user` points to the `UserData<P>` in
    // the `Box` that the `Ida` owns, which outlives the IDA instance (Drop
    // frees IDA first), and IDA runs one callback at a time, while no
    // method of the `Ida` holds a reference to the data.
    unsafe { &mut *(user as *mut UserData<P>) }
}

unsafe extern "C" fn residual_cb<P: DaeProblem>(
    t: f64,
    y: sun::N_Vector,
    yp: sun::N_Vector,
    r: sun::N_Vector,
    user: *mut c_void,
) -> c_int {
    // SAFETY: IDA passes the user data `Ida::new` registered.
    let data = unsafe { user_data::<P>(user) };
    if data.problem.cancelled() {
        return -1;
    }
    let n = data.n;
    // SAFETY: IDA's current y, y′ and the residual it asks for are three
    // distinct serial vectors of the n unknowns it was set up with; it
    // reads none of them until the callback returns.
    let (y, yp, r) = unsafe { (slice(y, n), slice(yp, n), slice_mut(r, n)) };
    let result = catch_unwind(AssertUnwindSafe(|| data.problem.residual(t, y, yp, r)));
    match result {
        Ok(true) => 0,
        Ok(false) => 1,
        Err(_) => {
            data.panicked = true;
            -1
        }
    }
}

// The signature is SUNDIALS' IDALsJacFn, which IDASetJacFn takes.
#[allow(clippy::too_many_arguments)]
unsafe extern "C" fn jacobian_cb<P: DaeProblem>(
    t: f64,
    cj: f64,
    y: sun::N_Vector,
    yp: sun::N_Vector,
    _r: sun::N_Vector,
    jac: sun::SUNMatrix,
    user: *mut c_void,
    _t1: sun::N_Vector,
    _t2: sun::N_Vector,
    _t3: sun::N_Vector,
) -> c_int {
    // SAFETY: IDA passes the user data `Ida::new` registered.
    let data = unsafe { user_data::<P>(user) };
    let n = data.n;
    // SAFETY: `jac` is the dense n×n matrix `Ida::new` gave
    // IDASetLinearSolver, which IDA hands to this callback to fill; y and
    // y′ are its current serial vectors of length n, not written during
    // the call.
    let (y, yp) = unsafe {
        sun::SUNMatZero(jac);
        (slice(y, n), slice(yp, n))
    };
    let result = catch_unwind(AssertUnwindSafe(|| {
        data.problem.jacobian(t, cj, y, yp, &mut |row, col, v| {
            // An index out of range is a bug in the problem: the panic is
            // caught and the run fails, instead of writing out of bounds.
            assert!(row < n && col < n, "Jacobian entry ({row}, {col}) outside the {n}×{n} matrix");
            // SAFETY: `jac` is the dense n×n matrix above, stored by
            // columns; column `col` < n has n entries and `row` < n.
            unsafe {
                let column = sun::SUNDenseMatrix_Column(jac, col as i64);
                *column.add(row) += v;
            }
        })
    }));
    match result {
        Ok(()) => 0,
        Err(_) => {
            data.panicked = true;
            -1
        }
    }
}

unsafe extern "C" fn roots_cb<P: DaeProblem>(
    t: f64,
    y: sun::N_Vector,
    yp: sun::N_Vector,
    g: *mut f64,
    user: *mut c_void,
) -> c_int {
    // SAFETY: IDA passes the user data `Ida::new` registered.
    let data = unsafe { user_data::<P>(user) };
    let (n, nr) = (data.n, data.n_roots);
    // SAFETY: `g` is IDA's array of the nr root values that IDARootInit
    // was given (`n_roots` is that number); y and y′ are its current
    // serial vectors of length n, not written during the call.
    let (y, yp, out) = unsafe { (slice(y, n), slice(yp, n), std::slice::from_raw_parts_mut(g, nr)) };
    match catch_unwind(AssertUnwindSafe(|| data.problem.roots(t, y, yp, out))) {
        Ok(()) => 0,
        Err(_) => {
            data.panicked = true;
            -1
        }
    }
}

fn flag_name(flag: c_int) -> String {
    // SAFETY: IDAGetReturnFlagName returns a malloc'ed C string.
    unsafe {
        let p = sun::IDAGetReturnFlagName(flag as c_long);
        if p.is_null() {
            return format!("IDA flag {flag}");
        }
        let s = CStr::from_ptr(p).to_string_lossy().into_owned();
        libc_free(p as *mut c_void);
        s
    }
}

extern "C" {
    #[link_name = "free"]
    fn libc_free(p: *mut c_void);
}

impl<P: DaeProblem + 'static> Ida<P> {
    /// Sets up IDA with a dense direct linear solver and the problem's
    /// analytic Jacobian. `y0`, `yp0` are initial guesses.
    pub fn new(problem: P, t0: f64, y0: &[f64], yp0: &[f64], opts: &Options) -> Result<Ida<P>, IdaError> {
        let n = problem.size();
        let fail = |during: &'static str, flag: c_int| IdaError {
            flag: flag_name(flag),
            time: t0,
            during,
            culprits: Vec::new(),
        };
        let differential = problem.differential();
        let n_roots = problem.n_roots();
        let mut ida = Ida {
            ctx: std::ptr::null_mut(),
            mem: std::ptr::null_mut(),
            y: std::ptr::null_mut(),
            yp: std::ptr::null_mut(),
            id: std::ptr::null_mut(),
            mat: std::ptr::null_mut(),
            ls: std::ptr::null_mut(),
            data: Box::new(UserData { problem, panicked: false, n, n_roots }),
            n,
            t: t0,
            earlier: Stats::default(),
        };
        // SAFETY: every object is created here, checked for null, and owned
        // by `ida`, whose Drop frees what was created even on early return.
        unsafe {
            if sun::SUNContext_Create(0, &mut ida.ctx) != 0 || ida.ctx.is_null() {
                return Err(fail("setup (SUNContext)", -1));
            }
            // Failures come back as IdaError; SUNDIALS need not print them.
            // Nor its warnings ("poor iterative algorithm performance"
            // after a run of step failures): not actionable, and `--stats`
            // counts the failures they are about.
            if std::env::var_os("VIBC_SUNDIALS_ERRORS").is_none() {
                sun::SUNContext_ClearErrHandlers(ida.ctx);
                let mut logger: sun::SUNLogger = std::ptr::null_mut();
                if sun::SUNContext_GetLogger(ida.ctx, &mut logger) == 0 && !logger.is_null() {
                    // (An empty name leaves the default, standard error.)
                    sun::SUNLogger_SetWarningFilename(logger, c"/dev/null".as_ptr());
                }
            }
            ida.y = sun::N_VNew_Serial(n as i64, ida.ctx);
            ida.yp = sun::N_VNew_Serial(n as i64, ida.ctx);
            ida.id = sun::N_VNew_Serial(n as i64, ida.ctx);
            if ida.y.is_null() || ida.yp.is_null() || ida.id.is_null() {
                return Err(fail("setup (vectors)", -1));
            }
            slice_mut(ida.y, n).copy_from_slice(y0);
            slice_mut(ida.yp, n).copy_from_slice(yp0);
            for (d, x) in slice_mut(ida.id, n).iter_mut().zip(&differential) {
                *d = if *x { 1.0 } else { 0.0 };
            }
            ida.mem = sun::IDACreate(ida.ctx);
            if ida.mem.is_null() {
                return Err(fail("setup (IDACreate)", -1));
            }
            let check = |flag: c_int, during: &'static str| if flag < 0 { Err(fail(during, flag)) } else { Ok(()) };
            check(sun::IDAInit(ida.mem, Some(residual_cb::<P>), t0, ida.y, ida.yp), "IDAInit")?;
            let atol = absolute_tolerances(&ida.data.problem.nominals(), n, opts);
            if atol.iter().all(|a| *a == opts.atol) {
                check(sun::IDASStolerances(ida.mem, opts.rtol, opts.atol), "IDASStolerances")?;
            } else {
                let v = sun::N_VNew_Serial(n as i64, ida.ctx);
                if v.is_null() {
                    return Err(fail("setup (vectors)", -1));
                }
                slice_mut(v, n).copy_from_slice(&atol);
                // IDA copies the vector; it is ours to free.
                let flag = sun::IDASVtolerances(ida.mem, opts.rtol, v);
                sun::N_VDestroy(v);
                check(flag, "IDASVtolerances")?;
            }
            let user = &mut *ida.data as *mut UserData<P> as *mut c_void;
            check(sun::IDASetUserData(ida.mem, user), "IDASetUserData")?;
            if n > opts.dense_limit || opts.min_norm_fallback {
                // Sparse: our own solver on faer, fed by the analytic Jacobian.
                let data: *mut UserData<P> = &mut *ida.data;
                let jac =
                    Box::new(move |t: f64, cj: f64, y: &[f64], yp: &[f64], out: &mut dyn FnMut(usize, usize, f64)| {
                        // SAFETY: the user data lives in a Box owned by the Ida,
                        // which frees the linear solver before it; the solver
                        // calls this from its own callbacks, when no residual
                        // or root callback holds the data.
                        // (This closure is inside `new`'s unsafe block.)
                        (*data).problem.jacobian(t, cj, y, yp, out)
                    });
                let matching = ida.data.problem.matching();
                ida.ls = crate::solve::sparse::new_linear_solver(
                    ida.ctx,
                    crate::solve::sparse::SparseLu::new(n, jac, matching),
                );
                if ida.ls.is_null() {
                    return Err(fail("setup (sparse solver)", -1));
                }
                check(sun::IDASetLinearSolver(ida.mem, ida.ls, std::ptr::null_mut()), "IDASetLinearSolver")?;
                crate::solve::sparse::attach(ida.ls, ida.mem);
            } else {
                ida.mat = sun::SUNDenseMatrix(n as i64, n as i64, ida.ctx);
                ida.ls = sun::SUNLinSol_Dense(ida.y, ida.mat, ida.ctx);
                if ida.mat.is_null() || ida.ls.is_null() {
                    return Err(fail("setup (dense solver)", -1));
                }
                check(sun::IDASetLinearSolver(ida.mem, ida.ls, ida.mat), "IDASetLinearSolver")?;
                check(sun::IDASetJacFn(ida.mem, Some(jacobian_cb::<P>)), "IDASetJacFn")?;
            }
            check(sun::IDASetId(ida.mem, ida.id), "IDASetId")?;
            if opts.suppress_algebraic_error {
                check(sun::IDASetSuppressAlg(ida.mem, 1), "IDASetSuppressAlg")?;
            }
            check(sun::IDASetMaxNumSteps(ida.mem, opts.max_steps as c_long), "IDASetMaxNumSteps")?;
            let nr = ida.data.n_roots;
            if nr > 0 {
                check(sun::IDARootInit(ida.mem, nr as c_int, Some(roots_cb::<P>)), "IDARootInit")?;
                sun::IDASetNoInactiveRootWarn(ida.mem);
            }
        }
        Ok(ida)
    }

    /// Computes consistent algebraic unknowns and derivatives for the given
    /// differential unknowns (IDA_YA_YDP_INIT).
    pub fn consistent_start(&mut self, tout1: f64) -> Result<(), IdaError> {
        // SAFETY: mem is a live IDA instance.
        let flag = unsafe { sun::IDACalcIC(self.mem, sun::IDA_YA_YDP_INIT, tout1) };
        self.result(flag, "consistent initialization")?;
        // SAFETY: after IDACalcIC, IDAGetConsistentIC copies into y, yp.
        unsafe { sun::IDAGetConsistentIC(self.mem, self.y, self.yp) };
        Ok(())
    }

    /// IDA will not step past `t` (the end of the run, or later an event).
    pub fn set_stop_time(&mut self, t: f64) {
        // SAFETY: mem is a live IDA instance.
        unsafe { sun::IDASetStopTime(self.mem, t) };
    }

    /// Integrates to `tout`; values between internal steps are IDA's
    /// interpolation, so output points do not shorten the steps.
    pub fn solve_to(&mut self, tout: f64) -> Result<Reached, IdaError> {
        self.advance(tout, sun::IDA_NORMAL)
    }

    /// Takes one internal step towards `tout` (never past the stop time).
    pub fn step_towards(&mut self, tout: f64) -> Result<Reached, IdaError> {
        self.advance(tout, sun::IDA_ONE_STEP)
    }

    fn advance(&mut self, tout: f64, mode: c_int) -> Result<Reached, IdaError> {
        let mut tret = self.t;
        // SAFETY: mem, y and yp are live and owned by self.
        let flag = unsafe { sun::IDASolve(self.mem, tout, &mut tret, self.y, self.yp, mode) };
        self.t = tret;
        self.result(flag, "integration")?;
        if flag == sun::IDA_ROOT_RETURN {
            let mut info = vec![0 as c_int; self.data.n_roots];
            // SAFETY: info has one entry per root function IDARootInit was given.
            unsafe { sun::IDAGetRootInfo(self.mem, info.as_mut_ptr()) };
            return Ok(Reached::Root(tret, info));
        }
        Ok(Reached::Time(tret))
    }

    /// Restarts the integration at the current time from the current
    /// values, which the caller made consistent.
    pub fn reinit(&mut self) -> Result<(), IdaError> {
        self.earlier = self.stats();
        // SAFETY: mem, y and yp are live and owned by self.
        let flag = unsafe { sun::IDAReInit(self.mem, self.t, self.y, self.yp) };
        self.result(flag, "restart after an event")
    }

    /// Restarts the integration at the current time from the current
    /// values (after an event changed the equations), and makes the
    /// algebraic unknowns and derivatives consistent again.
    pub fn restart(&mut self, tout1: f64) -> Result<(), IdaError> {
        self.earlier = self.stats();
        // SAFETY: mem, y and yp are live and owned by self.
        let flag = unsafe { sun::IDAReInit(self.mem, self.t, self.y, self.yp) };
        self.result(flag, "restart after an event")?;
        self.consistent_start(tout1)
    }

    fn result(&self, flag: c_int, during: &'static str) -> Result<(), IdaError> {
        if self.data.panicked {
            return Err(IdaError {
                flag: "a panic inside the model evaluation (a bug)".into(),
                time: self.t,
                during,
                culprits: Vec::new(),
            });
        }
        if flag < 0 {
            return Err(IdaError { flag: flag_name(flag), time: self.t, during, culprits: Vec::new() });
        }
        Ok(())
    }

    /// The unknowns that weigh most in IDA's last error estimate
    /// (|local error| × error weight), largest first: where a failure
    /// comes from.
    pub fn worst_unknowns(&self, count: usize) -> Vec<(usize, f64)> {
        // SAFETY: temporary vectors of the solver's length, freed below.
        unsafe {
            let w = sun::N_VNew_Serial(self.n as i64, self.ctx);
            let e = sun::N_VNew_Serial(self.n as i64, self.ctx);
            if w.is_null() || e.is_null() {
                return Vec::new();
            }
            sun::IDAGetErrWeights(self.mem, w);
            sun::IDAGetEstLocalErrors(self.mem, e);
            // w and e were made above with length n and are freed below,
            // after the last use of the slices.
            let (ws, es) = (slice(w, self.n), slice(e, self.n));
            let mut v: Vec<(usize, f64)> =
                (0..self.n).map(|i| (i, (ws[i] * es[i]).abs())).filter(|(_, x)| x.is_finite()).collect();
            v.sort_by(|a, b| b.1.total_cmp(&a.1));
            v.truncate(count);
            sun::N_VDestroy(w);
            sun::N_VDestroy(e);
            v
        }
    }

    /// The interval of IDA's last internal step, (t_n − h, t_n): where
    /// its interpolation is valid.
    pub fn last_step(&self) -> (f64, f64) {
        let (mut tn, mut h) = (self.t, 0.0);
        // SAFETY: mem is a live IDA instance; both outputs are plain reals.
        unsafe {
            sun::IDAGetCurrentTime(self.mem, &mut tn);
            sun::IDAGetLastStep(self.mem, &mut h);
        }
        (tn - h, tn)
    }

    /// IDA's interpolated y and y′ at `t` (within [`Ida::last_step`]) into
    /// `y`, `yp` (length n). False when IDA refuses the time.
    pub fn interpolate(&self, t: f64, y: &mut [f64], yp: &mut [f64]) -> bool {
        // SAFETY: temporary vectors of the solver's length, copied out and
        // freed below.
        unsafe {
            let (a, b) = (sun::N_VNew_Serial(self.n as i64, self.ctx), sun::N_VNew_Serial(self.n as i64, self.ctx));
            if a.is_null() || b.is_null() {
                return false;
            }
            let ok = sun::IDAGetDky(self.mem, t, 0, a) == 0 && sun::IDAGetDky(self.mem, t, 1, b) == 0;
            if ok {
                y.copy_from_slice(slice(a, self.n));
                yp.copy_from_slice(slice(b, self.n));
            }
            sun::N_VDestroy(a);
            sun::N_VDestroy(b);
            ok
        }
    }

    /// Moves the current point to `t` with the values `y`, `y′` (an event
    /// located earlier than IDA's root): the caller restarts from there.
    pub fn move_to(&mut self, t: f64, y: &[f64], yp: &[f64]) {
        self.t = t;
        // SAFETY: as in `problem_at_mut`.
        let (ys, yps) = unsafe { (slice_mut(self.y, self.n), slice_mut(self.yp, self.n)) };
        ys.copy_from_slice(y);
        yps.copy_from_slice(yp);
    }

    pub fn y(&self) -> &[f64] {
        // SAFETY: `y` is the serial vector of length n that `new` made and
        // `Drop` frees; IDA writes it only inside calls that take `&mut
        // self`, which this borrow of self excludes while the slice lives.
        unsafe { slice(self.y, self.n) }
    }

    /// The problem with the current t and mutable y, y′: for replacing
    /// the interpolated values at an output time by consistent ones
    /// (IDA reads neither vector back: its history is its own).
    pub fn problem_at_mut(&mut self) -> (&mut P, f64, &mut [f64], &mut [f64]) {
        // SAFETY: as in `y`; the two vectors are distinct, and `&mut self`
        // makes these the only references to them.
        let (y, yp) = unsafe { (slice_mut(self.y, self.n), slice_mut(self.yp, self.n)) };
        (&mut self.data.problem, self.t, y, yp)
    }

    pub fn yp(&self) -> &[f64] {
        // SAFETY: as in `y`.
        unsafe { slice(self.yp, self.n) }
    }

    pub fn time(&self) -> f64 {
        self.t
    }

    pub fn problem(&mut self) -> &mut P {
        &mut self.data.problem
    }

    pub fn problem_ref(&self) -> &P {
        &self.data.problem
    }

    /// The problem together with the current t, y and y′ (no copies).
    pub fn problem_at(&mut self) -> (&mut P, f64, &[f64], &[f64]) {
        // SAFETY: as in `y`.
        let (y, yp) = unsafe { (slice(self.y, self.n), slice(self.yp, self.n)) };
        (&mut self.data.problem, self.t, y, yp)
    }

    // `c_long` is 32 bits on some platforms: the conversions are not useless there.
    #[allow(clippy::useless_conversion)]
    pub fn stats(&self) -> Stats {
        let mut s = Stats::default();
        let (mut a, mut b, mut c, mut d, mut e): (c_long, c_long, c_long, c_long, c_long) = (0, 0, 0, 0, 0);
        // SAFETY: mem is live; the getters only write their out-parameter.
        unsafe {
            sun::IDAGetNumSteps(self.mem, &mut a);
            sun::IDAGetNumResEvals(self.mem, &mut b);
            sun::IDAGetNumJacEvals(self.mem, &mut c);
            sun::IDAGetNumErrTestFails(self.mem, &mut d);
            sun::IDAGetNumNonlinSolvConvFails(self.mem, &mut e);
        }
        if !self.ls.is_null() && self.mat.is_null() {
            // The sparse solver counts its own factorizations.
            // SAFETY: a matrix-embedded `ls` is always ours (see `new`).
            c = unsafe { crate::solve::sparse::factorizations(self.ls) } as c_long;
        }
        let e0 = &self.earlier;
        s.steps = e0.steps + i64::from(a);
        s.residual_evals = e0.residual_evals + i64::from(b);
        s.jacobian_evals = if self.mat.is_null() { i64::from(c) } else { e0.jacobian_evals + i64::from(c) };
        s.error_test_failures = e0.error_test_failures + i64::from(d);
        s.convergence_failures = e0.convergence_failures + i64::from(e);
        s
    }
}

impl<P: DaeProblem + 'static> Drop for Ida<P> {
    fn drop(&mut self) {
        // SAFETY: each pointer is either null or owned by self and freed once.
        unsafe {
            if !self.mem.is_null() {
                sun::IDAFree(&mut self.mem);
            }
            if !self.ls.is_null() {
                sun::SUNLinSolFree(self.ls);
            }
            if !self.mat.is_null() {
                sun::SUNMatDestroy(self.mat);
            }
            for v in [self.y, self.yp, self.id] {
                if !v.is_null() {
                    sun::N_VDestroy(v);
                }
            }
            if !self.ctx.is_null() {
                sun::SUNContext_Free(&mut self.ctx);
            }
        }
    }
}
