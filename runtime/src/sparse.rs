//! A sparse direct `SUNLinearSolver`, written in Rust on faer's sparse LU,
//! so that large models need no system SuiteSparse.
//!
//! It is a *matrix-embedded* solver: IDA hands it no matrix and never calls
//! its setup, so the solver decides itself when to refactorize. When it
//! does, it asks IDA for the current t, y, y′ and cj, has the problem write
//! the Jacobian dF/dy + cj·dF/dy′ as triplets into a fixed pattern, and
//! factorizes it, reusing the symbolic factorization (the pattern only
//! grows). Between factorizations it is a modified Newton method, as IDA's
//! own direct solvers are: it refactorizes when cj has moved by more than
//! 25 %, after 20 solves, or after a failed solve, and scales each solution
//! by 2/(1 + cj/cj₀) for a factorization made at cj₀ (IDA's own correction).

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Lu, SymbolicLu};
use faer::sparse::{SparseColMat, Triplet};
use std::os::raw::{c_int, c_void};
use sundials_sys as sun;

/// Writes the Jacobian at (t, cj, y, y′) as (row, column, value) triplets.
pub type JacobianFn = dyn FnMut(f64, f64, &[f64], &[f64], &mut dyn FnMut(usize, usize, f64));

pub struct SparseLu {
    n: usize,
    ida_mem: *mut c_void,
    jacobian: Box<JacobianFn>,
    /// Position of each (row, column) in the value array, from the first setup.
    slot: rustc_hash::FxHashMap<(usize, usize), usize>,
    pattern: Vec<(usize, usize)>,
    values: Vec<f64>,
    symbolic: Option<SymbolicLu<usize>>,
    /// Pattern size when `symbolic` was computed.
    symbolic_len: usize,
    lu: Option<Lu<usize, f64>>,
    last_flag: c_int,
    /// cj of the current factorization, and solves since it was made.
    cj_factored: f64,
    solves_since: usize,
}

impl SparseLu {
    pub fn new(n: usize, jacobian: Box<JacobianFn>) -> SparseLu {
        SparseLu {
            n,
            ida_mem: std::ptr::null_mut(),
            jacobian,
            slot: rustc_hash::FxHashMap::default(),
            pattern: Vec::new(),
            values: Vec::new(),
            symbolic: None,
            symbolic_len: 0,
            lu: None,
            last_flag: 0,
            cj_factored: 0.0,
            solves_since: 0,
        }
    }

    /// Assembles and factorizes the Jacobian at IDA's current point.
    fn setup(&mut self) -> c_int {
        let (mut t, mut cj) = (0.0, 0.0);
        let (mut y, mut yp): (sun::N_Vector, sun::N_Vector) = (std::ptr::null_mut(), std::ptr::null_mut());
        // SAFETY: ida_mem is the live IDA instance this solver is attached to.
        unsafe {
            sun::IDAGetCurrentTime(self.ida_mem, &mut t);
            sun::IDAGetCurrentCj(self.ida_mem, &mut cj);
            sun::IDAGetCurrentY(self.ida_mem, &mut y);
            sun::IDAGetCurrentYp(self.ida_mem, &mut yp);
        }
        if y.is_null() || yp.is_null() {
            return -1;
        }
        // SAFETY: serial vectors of length n owned by IDA.
        let (ys, yps) = unsafe {
            (
                std::slice::from_raw_parts(sun::N_VGetArrayPointer(y), self.n),
                std::slice::from_raw_parts(sun::N_VGetArrayPointer(yp), self.n),
            )
        };
        self.values.iter_mut().for_each(|v| *v = 0.0);
        let (slot, pattern, values) = (&mut self.slot, &mut self.pattern, &mut self.values);
        (self.jacobian)(t, cj, ys, yps, &mut |r, c, v| {
            let k = *slot.entry((r, c)).or_insert_with(|| {
                pattern.push((r, c));
                values.push(0.0);
                pattern.len() - 1
            });
            values[k] += v;
        });
        // The diagonal is always in the pattern, so that pivoting has room.
        for i in 0..self.n {
            if !self.slot.contains_key(&(i, i)) {
                self.slot.insert((i, i), self.pattern.len());
                self.pattern.push((i, i));
                self.values.push(0.0);
            }
        }
        let triplets: Vec<Triplet<usize, usize, f64>> =
            self.pattern.iter().zip(&self.values).map(|(&(r, c), &v)| Triplet::new(r, c, v)).collect();
        let Ok(mat) = SparseColMat::<usize, f64>::try_new_from_triplets(self.n, self.n, &triplets) else { return -1 };
        // The pattern only grows when a new entry shows up (an `if` branch
        // taken for the first time); then the symbolic factorization is redone.
        if self.symbolic.is_none() || self.symbolic_len != self.pattern.len() {
            match SymbolicLu::try_new(mat.symbolic()) {
                Ok(s) => {
                    self.symbolic = Some(s);
                    self.symbolic_len = self.pattern.len();
                }
                Err(_) => return -1,
            }
        }
        match Lu::try_new_with_symbolic(self.symbolic.clone().expect("symbolic"), mat.as_ref()) {
            Ok(lu) => {
                self.lu = Some(lu);
                self.cj_factored = cj;
                self.solves_since = 0;
                0
            }
            // A singular matrix: recoverable, IDA retries with a smaller step.
            Err(_) => 1,
        }
    }

    fn solve(&mut self, x: &mut [f64], b: &[f64]) -> c_int {
        let mut cj = 0.0;
        // SAFETY: ida_mem is the live IDA instance this solver is attached to.
        unsafe { sun::IDAGetCurrentCj(self.ida_mem, &mut cj) };
        let stale = self.lu.is_none()
            || self.last_flag != 0
            || self.solves_since >= 20
            || (cj / self.cj_factored - 1.0).abs() > 0.25;
        if stale {
            let flag = self.setup();
            if flag != 0 {
                return flag;
            }
        }
        let Some(lu) = &self.lu else { return -1 };
        x.copy_from_slice(b);
        let mut col = faer::MatMut::from_column_major_slice_mut(x, self.n, 1);
        lu.solve_in_place(col.as_mut());
        let ratio = cj / self.cj_factored;
        if (ratio - 1.0).abs() > 1e-12 {
            let scale = 2.0 / (1.0 + ratio);
            x.iter_mut().for_each(|v| *v *= scale);
        }
        self.solves_since += 1;
        if x.iter().all(|v| v.is_finite()) {
            0
        } else {
            1
        }
    }
}

unsafe fn content(s: sun::SUNLinearSolver) -> &'static mut SparseLu {
    &mut *((*s).content as *mut SparseLu)
}

unsafe extern "C" fn gettype(_s: sun::SUNLinearSolver) -> sun::SUNLinearSolver_Type {
    sun::SUNLinearSolver_Type_SUNLINEARSOLVER_MATRIX_EMBEDDED
}

unsafe extern "C" fn initialize(_s: sun::SUNLinearSolver) -> sun::SUNErrCode {
    0
}

unsafe extern "C" fn setup(s: sun::SUNLinearSolver, _a: sun::SUNMatrix) -> c_int {
    let c = content(s);
    c.last_flag = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| c.setup())).unwrap_or(-1);
    c.last_flag
}

unsafe extern "C" fn solve(s: sun::SUNLinearSolver, _a: sun::SUNMatrix, x: sun::N_Vector, b: sun::N_Vector, _tol: f64) -> c_int {
    let c = content(s);
    let n = c.n;
    let xs = std::slice::from_raw_parts_mut(sun::N_VGetArrayPointer(x), n);
    let bs = std::slice::from_raw_parts(sun::N_VGetArrayPointer(b), n);
    let bcopy = bs.to_vec();
    c.last_flag = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| c.solve(xs, &bcopy))).unwrap_or(-1);
    c.last_flag
}

unsafe extern "C" fn lastflag(s: sun::SUNLinearSolver) -> sun::sunindextype {
    content(s).last_flag as sun::sunindextype
}

unsafe extern "C" fn free(s: sun::SUNLinearSolver) -> sun::SUNErrCode {
    if s.is_null() {
        return 0;
    }
    if !(*s).content.is_null() {
        drop(Box::from_raw((*s).content as *mut SparseLu));
        (*s).content = std::ptr::null_mut();
    }
    sun::SUNLinSolFreeEmpty(s);
    0
}

/// Wraps a [`SparseLu`] as a SUNDIALS linear solver. The solver owns it
/// and frees it in `SUNLinSolFree`.
///
/// # Safety
/// `ctx` must be a live SUNContext.
pub unsafe fn new_linear_solver(ctx: sun::SUNContext, solver: SparseLu) -> sun::SUNLinearSolver {
    let s = sun::SUNLinSolNewEmpty(ctx);
    if s.is_null() {
        return s;
    }
    let ops = (*s).ops;
    (*ops).gettype = Some(gettype);
    (*ops).initialize = Some(initialize);
    (*ops).setup = Some(setup);
    (*ops).solve = Some(solve);
    (*ops).lastflag = Some(lastflag);
    (*ops).free = Some(free);
    (*s).content = Box::into_raw(Box::new(solver)) as *mut c_void;
    s
}

/// Tells the solver which IDA instance to ask for the current point.
///
/// # Safety
/// `s` must come from [`new_linear_solver`]; `ida_mem` must outlive it.
pub unsafe fn attach(s: sun::SUNLinearSolver, ida_mem: *mut c_void) {
    content(s).ida_mem = ida_mem;
}
