//! A sparse direct `SUNLinearSolver`, written in Rust on faer's sparse LU,
//! so that large models need no system SuiteSparse. Its factorization
//! ([`SparseFactor`]: triplets in, LU out, solves; real or complex) stands
//! on its own: Model Exchange ([`crate::exchange`]) uses it too, and so do
//! the frequency response and the modes of large models (complex, on the
//! linearized system's pencil).
//!
//! It is a *matrix-embedded* solver: IDA hands it no matrix and never calls
//! its setup, so the solver decides itself when to refactorize. When it
//! does, it asks IDA for the current t, y, y′ and cj, has the problem write
//! the Jacobian dF/dy + cj·dF/dy′ as triplets into a fixed pattern, and
//! factorizes it, reusing the fill-reducing order (the pattern only
//! grows).
//!
//! Fill-in: the rows are permuted by the compiler's BLT matching, so that
//! the entry of each equation for the unknown it solves sits on the
//! diagonal, and the columns (symmetrically) by AMD on A + Aᵀ; faer's
//! simplicial LU then pivots on the diagonal almost always. On a chain of
//! masses this gives no fill at all: nnz(L + U) ≈ nnz(A), where COLAMD
//! with free partial pivoting gave 50× more and made large runs quadratic.
//!
//! Between factorizations it is a modified Newton method, as IDA's
//! own direct solvers are: it refactorizes when cj has moved by more than
//! 25 %, after 20 solves, or after a failed solve, and scales each solution
//! by 2/(1 + cj/cj₀) for a factorization made at cj₀ (IDA's own correction).

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::perm::PermRef;
use faer::sparse::linalg::amd;
use faer::sparse::linalg::lu::simplicial::{self, SimplicialLu};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, Par};
use std::os::raw::{c_int, c_void};
use sundials_sys as sun;

/// Writes the Jacobian at (t, cj, y, y′) as (row, column, value) triplets.
pub type JacobianFn = dyn FnMut(f64, f64, &[f64], &[f64], &mut dyn FnMut(usize, usize, f64));

/// The numbers a [`SparseFactor`] works in: `f64` (IDA's Jacobian, Model
/// Exchange) and `c64` (the pencil `F_x + s F_x′` at a complex `s`).
pub trait Scalar: faer::traits::ComplexField + Copy + std::ops::AddAssign {
    fn zero() -> Self;
    fn finite(&self) -> bool;
    /// The value as a real number, for the minimum-norm fallback of a
    /// singular matrix (real systems only: `None` for complex ones).
    fn real(self) -> Option<f64>;
    fn from_real(x: f64) -> Self;
}

impl Scalar for f64 {
    fn zero() -> f64 {
        0.0
    }
    fn finite(&self) -> bool {
        self.is_finite()
    }
    fn real(self) -> Option<f64> {
        Some(self)
    }
    fn from_real(x: f64) -> f64 {
        x
    }
}

impl Scalar for faer::c64 {
    fn zero() -> faer::c64 {
        faer::c64::new(0.0, 0.0)
    }
    fn finite(&self) -> bool {
        self.re.is_finite() && self.im.is_finite()
    }
    fn real(self) -> Option<f64> {
        None
    }
    fn from_real(x: f64) -> faer::c64 {
        faer::c64::new(x, 0.0)
    }
}

/// A sparse LU of a square matrix assembled from triplets, for any caller
/// that needs repeated factorizations of one changing matrix (IDA's
/// Jacobian through [`SparseLu`]; Model Exchange's ∂F/∂(x′, z) in
/// [`crate::exchange`]). Rows are permuted by a matching so that the
/// matched entries form the diagonal, columns by AMD, computed once per
/// pattern (the pattern only grows).
pub struct SparseFactor<T: Scalar = f64> {
    n: usize,
    /// `row_to[r]`: where row r goes in the factorized matrix, so that
    /// the matched entries form the diagonal (identity without a matching).
    row_to: Vec<usize>,
    /// Position of each (row, column) in the value array, from the first setup.
    slot: rustc_hash::FxHashMap<(usize, usize), usize>,
    /// The slot of the k-th entry of the last assembly: callers give the
    /// entries in the same order every time, so a comparison replaces the
    /// hash lookup.
    order: Vec<usize>,
    pattern: Vec<(usize, usize)>,
    values: Vec<T>,
    /// The fill-reducing column order (forward, inverse), once per pattern.
    col_perm: Option<(Vec<usize>, Vec<usize>)>,
    /// Pattern size when `col_perm` was computed.
    symbolic_len: usize,
    numeric: SimplicialLu<usize, T>,
    row_perm: (Vec<usize>, Vec<usize>),
    /// Is `numeric` (or `min_norm`) a valid factorization of the current
    /// pattern?
    factored: bool,
    /// For a singular real matrix: its minimum-norm solver
    /// ([`crate::solve::min_norm`]), used instead of `numeric`.
    min_norm: Option<crate::solve::min_norm::MinNorm>,
    /// Workspace for factorizing and solving.
    scratch: MemBuffer,
}

/// Why a factorization failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FactorError {
    /// The triplets do not form a matrix, or the ordering failed: not
    /// recoverable by trying again at another point.
    Invalid,
    /// The matrix is singular here (perhaps not at another point).
    Singular,
}

impl<T: Scalar> SparseFactor<T> {
    /// A factorization of an `n × n` matrix; `matching[r]` is the column
    /// row r is matched to, if known (a perfect matching, as BLT gives).
    pub fn new(n: usize, matching: Option<Vec<usize>>) -> SparseFactor<T> {
        let row_to = match matching {
            Some(m) if is_permutation(&m, n) => m,
            _ => (0..n).collect(),
        };
        SparseFactor {
            n,
            row_to,
            slot: rustc_hash::FxHashMap::default(),
            order: Vec::new(),
            pattern: Vec::new(),
            values: Vec::new(),
            col_perm: None,
            symbolic_len: 0,
            numeric: SimplicialLu::new(),
            row_perm: (vec![0; n], vec![0; n]),
            factored: false,
            min_norm: None,
            scratch: MemBuffer::new(StackReq::empty()),
        }
    }

    /// The matrix's size n.
    pub fn size(&self) -> usize {
        self.n
    }

    /// Is there a valid factorization to solve with?
    pub fn is_factored(&self) -> bool {
        self.factored
    }

    /// Assembles the matrix — `entries` calls its argument once per
    /// (row, column, value), repeated positions adding up — and factorizes it.
    pub fn factorize(&mut self, entries: impl FnOnce(&mut dyn FnMut(usize, usize, T))) -> Result<(), FactorError> {
        self.factored = false;
        self.min_norm = None;
        self.values.iter_mut().for_each(|v| *v = T::zero());
        let (n, slot, order, pattern, values, row_to) =
            (self.n, &mut self.slot, &mut self.order, &mut self.pattern, &mut self.values, &self.row_to);
        let mut call = 0;
        entries(&mut |r, c, v| {
            // An entry outside the matrix is a caller's bug; leave it out
            // rather than index out of range (the factorization then fails
            // or is of the rest).
            let (Some(&r), true) = (row_to.get(r), c < n) else { return };
            let k = match order.get(call) {
                Some(&k) if pattern[k] == (r, c) => k,
                _ => {
                    let k = *slot.entry((r, c)).or_insert_with(|| {
                        pattern.push((r, c));
                        values.push(T::zero());
                        pattern.len() - 1
                    });
                    order.truncate(call);
                    order.push(k);
                    k
                }
            };
            call += 1;
            values[k] += v;
        });
        // The diagonal is always in the pattern, so that pivoting has room.
        for i in 0..self.n {
            if !self.slot.contains_key(&(i, i)) {
                self.slot.insert((i, i), self.pattern.len());
                self.pattern.push((i, i));
                self.values.push(T::zero());
            }
        }
        let triplets: Vec<Triplet<usize, usize, T>> =
            self.pattern.iter().zip(&self.values).map(|(&(r, c), &v)| Triplet::new(r, c, v)).collect();
        let mat = SparseColMat::<usize, T>::try_new_from_triplets(self.n, self.n, &triplets)
            .map_err(|_| FactorError::Invalid)?;
        // The pattern only grows when a new entry shows up (an `if` branch
        // taken for the first time); then the column order is redone.
        if self.col_perm.is_none() || self.symbolic_len != self.pattern.len() {
            let (n, nnz) = (self.n, self.pattern.len());
            let mut fwd = vec![0usize; n];
            let mut inv = vec![0usize; n];
            // A symmetric fill-reducing order (AMD on A + Aᵀ), applied to
            // columns; with the matched entries on the diagonal, partial
            // pivoting mostly keeps them, and the order stays symmetric.
            let mut mem = MemBuffer::new(amd::order_scratch::<usize>(n, nnz));
            if amd::order(&mut fwd, &mut inv, mat.symbolic(), amd::Control::default(), MemStack::new(&mut mem)).is_err()
            {
                return Err(FactorError::Invalid);
            }
            self.scratch = MemBuffer::new(StackReq::any_of(&[
                simplicial::factorize_simplicial_numeric_lu_scratch::<usize, T>(n, n),
                simplicial::solve_in_place_scratch::<usize, T>(n, 1, Par::Seq),
            ]));
            self.col_perm = Some((fwd, inv));
            self.symbolic_len = self.pattern.len();
        }
        let Some((fwd, inv)) = &self.col_perm else { return Err(FactorError::Invalid) };
        let col_perm = PermRef::new_checked(fwd, inv, self.n);
        let stack = MemStack::new(&mut self.scratch);
        let (rf, ri) = (&mut self.row_perm.0, &mut self.row_perm.1);
        if simplicial::factorize_simplicial_numeric_lu(rf, ri, &mut self.numeric, mat.as_ref(), col_perm, stack)
            .is_err()
        {
            // Stuck friction sharing a load makes a consistent system with
            // many solutions: take the one of least norm, if small enough.
            self.min_norm = self.dense_min_norm();
            if self.min_norm.is_none() {
                return Err(FactorError::Singular);
            }
        }
        self.factored = true;
        Ok(())
    }

    /// The minimum-norm solver in use, when the last factorized matrix was
    /// singular (its columns are the unknowns' own order).
    pub fn min_norm(&self) -> Option<&crate::solve::min_norm::MinNorm> {
        self.min_norm.as_ref().filter(|_| self.factored)
    }

    /// The minimum-norm solver of the assembled (row-permuted) matrix, for
    /// a real one of at most [`crate::solve::min_norm::MAX_SIZE`] rows.
    fn dense_min_norm(&self) -> Option<crate::solve::min_norm::MinNorm> {
        if self.n > crate::solve::min_norm::MAX_SIZE {
            return None;
        }
        let mut a = nalgebra::DMatrix::<f64>::zeros(self.n, self.n);
        for (&(r, c), v) in self.pattern.iter().zip(&self.values) {
            a[(r, c)] += v.real()?;
        }
        crate::solve::min_norm::MinNorm::new(a)
    }

    /// Solves A x = b with the last factorization; false if there is none
    /// or the solution is not finite (a numerically singular matrix).
    pub fn solve(&mut self, b: &[T], x: &mut [T]) -> bool {
        if self.col_perm.is_none() || !self.factored || b.len() != self.n || x.len() != self.n {
            return false;
        }
        if self.min_norm.is_none() {
            if self.solve_lu(b, x) {
                return true;
            }
            // A zero pivot that the LU did not flag: a singular matrix,
            // solved as one.
            self.min_norm = self.dense_min_norm();
        }
        if let Some(f) = &self.min_norm {
            let mut permuted = vec![0.0; self.n];
            for (r, v) in b.iter().enumerate() {
                permuted[self.row_to[r]] = match v.real() {
                    Some(v) => v,
                    None => return false,
                };
            }
            let mut out = vec![0.0; self.n];
            let ok = f.solve(&permuted, &mut out);
            for (xi, v) in x.iter_mut().zip(out) {
                *xi = T::from_real(v);
            }
            return ok;
        }
        false
    }

    /// The LU's solution; false if not finite.
    fn solve_lu(&mut self, b: &[T], x: &mut [T]) -> bool {
        let Some((fwd, inv)) = &self.col_perm else { return false };
        for (r, v) in b.iter().enumerate() {
            x[self.row_to[r]] = *v;
        }
        let col = faer::MatMut::from_column_major_slice_mut(x, self.n, 1);
        let stack = MemStack::new(&mut self.scratch);
        let row_perm = PermRef::new_checked(&self.row_perm.0, &self.row_perm.1, self.n);
        let col_perm = PermRef::new_checked(fwd, inv, self.n);
        self.numeric.solve_in_place_with_conj(row_perm, col_perm, Conj::No, col, Par::Seq, stack);
        x.iter().all(|v| v.finite())
    }
}

/// IDA's linear solver: a [`SparseFactor`] of dF/dy + cj·dF/dy′,
/// refactorized when it has gone stale.
pub struct SparseLu {
    ida_mem: *mut c_void,
    jacobian: Box<JacobianFn>,
    factor: SparseFactor,
    last_flag: c_int,
    /// cj of the current factorization, and solves since it was made.
    cj_factored: f64,
    solves_since: usize,
    /// Jacobian evaluations and factorizations since the solver was made.
    factorizations: usize,
}

impl SparseLu {
    /// A solver for `n` unknowns; `matching[r]` is the unknown residual r
    /// is solved for, if known (a perfect matching, as BLT gives).
    pub fn new(n: usize, jacobian: Box<JacobianFn>, matching: Option<Vec<usize>>) -> SparseLu {
        SparseLu {
            ida_mem: std::ptr::null_mut(),
            jacobian,
            factor: SparseFactor::new(n, matching),
            last_flag: 0,
            cj_factored: 0.0,
            solves_since: 0,
            factorizations: 0,
        }
    }

    /// Assembles and factorizes the Jacobian at IDA's current point.
    fn setup(&mut self) -> c_int {
        let n = self.factor.n;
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
                std::slice::from_raw_parts(sun::N_VGetArrayPointer(y), n),
                std::slice::from_raw_parts(sun::N_VGetArrayPointer(yp), n),
            )
        };
        let jacobian = &mut self.jacobian;
        match self.factor.factorize(|out| jacobian(t, cj, ys, yps, out)) {
            Ok(()) => {
                self.factorizations += 1;
                self.cj_factored = cj;
                self.solves_since = 0;
                0
            }
            Err(FactorError::Invalid) => -1,
            // A singular matrix: recoverable, IDA retries with a smaller step.
            Err(FactorError::Singular) => 1,
        }
    }

    fn solve(&mut self, x: &mut [f64], b: &[f64]) -> c_int {
        let mut cj = 0.0;
        // SAFETY: ida_mem is the live IDA instance this solver is attached to.
        unsafe { sun::IDAGetCurrentCj(self.ida_mem, &mut cj) };
        let stale = !self.factor.is_factored()
            || self.last_flag != 0
            || self.solves_since >= 20
            || (cj / self.cj_factored - 1.0).abs() > 0.25;
        if stale {
            let flag = self.setup();
            if flag != 0 {
                return flag;
            }
        }
        let finite = self.factor.solve(b, x);
        let ratio = cj / self.cj_factored;
        if (ratio - 1.0).abs() > 1e-12 {
            let scale = 2.0 / (1.0 + ratio);
            x.iter_mut().for_each(|v| *v *= scale);
        }
        self.solves_since += 1;
        if finite {
            0
        } else {
            1
        }
    }
}

fn is_permutation(m: &[usize], n: usize) -> bool {
    let mut seen = vec![false; n];
    m.len() == n && m.iter().all(|&c| c < n && !std::mem::replace(&mut seen[c], true))
}

/// The [`SparseLu`] behind a solver made by [`new_linear_solver`].
///
/// # Safety
/// `s` must come from [`new_linear_solver`] and not be freed yet, and
/// nothing else may borrow its content while the result is used. SUNDIALS
/// calls the callbacks below one at a time on the thread that runs IDA,
/// never one inside another; [`factorizations`] and [`attach`] are called
/// by `Ida` between IDA calls.
unsafe fn content<'a>(s: sun::SUNLinearSolver) -> &'a mut SparseLu {
    // SAFETY: by the contract above, `s` is live and its content is the
    // `Box<SparseLu>` that `new_linear_solver` leaked into it (only `free`
    // releases it), borrowed by no one else now.
    unsafe { &mut *((*s).content as *mut SparseLu) }
}

// The callbacks of the solver's ops table. SUNDIALS calls each with the
// solver whose table holds it, which `new_linear_solver` made.

unsafe extern "C" fn gettype(_s: sun::SUNLinearSolver) -> sun::SUNLinearSolver_Type {
    sun::SUNLinearSolver_Type_SUNLINEARSOLVER_MATRIX_EMBEDDED
}

unsafe extern "C" fn initialize(_s: sun::SUNLinearSolver) -> sun::SUNErrCode {
    0
}

unsafe extern "C" fn setup(s: sun::SUNLinearSolver, _a: sun::SUNMatrix) -> c_int {
    // SAFETY: `s` is the solver this callback belongs to (from
    // `new_linear_solver`, live while IDA uses it); IDA runs no other
    // callback of it meanwhile.
    let c = unsafe { content(s) };
    c.last_flag = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| c.setup())).unwrap_or(-1);
    c.last_flag
}

unsafe extern "C" fn solve(
    s: sun::SUNLinearSolver,
    _a: sun::SUNMatrix,
    x: sun::N_Vector,
    b: sun::N_Vector,
    _tol: f64,
) -> c_int {
    // SAFETY: as in `setup`.
    let c = unsafe { content(s) };
    let n = c.factor.n;
    // SAFETY: IDA passes its right-hand side `b` and its solution vector
    // `x`, serial vectors cloned from the problem's own, which `Ida::new`
    // makes with N_VNew_Serial(n) for the n unknowns this solver was made
    // for. `b` is copied out before `x` is borrowed mutably, so the two
    // slices never overlap in time even if IDA passed one vector twice.
    let bcopy = unsafe { std::slice::from_raw_parts(sun::N_VGetArrayPointer(b), n) }.to_vec();
    // SAFETY: as above; `x` is IDA's, not borrowed elsewhere during the call.
    let xs = unsafe { std::slice::from_raw_parts_mut(sun::N_VGetArrayPointer(x), n) };
    c.last_flag = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| c.solve(xs, &bcopy))).unwrap_or(-1);
    c.last_flag
}

unsafe extern "C" fn lastflag(s: sun::SUNLinearSolver) -> sun::sunindextype {
    // SAFETY: as in `setup`.
    unsafe { content(s) }.last_flag as sun::sunindextype
}

unsafe extern "C" fn free(s: sun::SUNLinearSolver) -> sun::SUNErrCode {
    if s.is_null() {
        return 0;
    }
    // SAFETY: SUNLinSolFree calls this once, from `Ida::drop`, for a
    // solver `new_linear_solver` made: its content, if not NULL, is the
    // `Box<SparseLu>` leaked there, dropped here exactly once (the pointer
    // is cleared); SUNLinSolFreeEmpty then frees the ops table and the
    // solver that SUNLinSolNewEmpty allocated, after which nothing uses `s`.
    unsafe {
        if !(*s).content.is_null() {
            drop(Box::from_raw((*s).content as *mut SparseLu));
            (*s).content = std::ptr::null_mut();
        }
        sun::SUNLinSolFreeEmpty(s);
    }
    0
}

/// Wraps a [`SparseLu`] as a SUNDIALS linear solver. The solver owns it
/// and frees it in `SUNLinSolFree`.
///
/// # Safety
/// `ctx` must be a live SUNContext.
pub unsafe fn new_linear_solver(ctx: sun::SUNContext, solver: SparseLu) -> sun::SUNLinearSolver {
    // SAFETY: `ctx` is live (the caller's contract).
    let s = unsafe { sun::SUNLinSolNewEmpty(ctx) };
    if s.is_null() {
        return s;
    }
    // SAFETY: a non-NULL solver from SUNLinSolNewEmpty is ours, with the
    // ops table it allocated (every entry set to NULL before it returned)
    // and no content: we fill in our callbacks and give it the boxed
    // solver, which `free` takes back.
    unsafe {
        let ops = (*s).ops;
        (*ops).gettype = Some(gettype);
        (*ops).initialize = Some(initialize);
        (*ops).setup = Some(setup);
        (*ops).solve = Some(solve);
        (*ops).lastflag = Some(lastflag);
        (*ops).free = Some(free);
        (*s).content = Box::into_raw(Box::new(solver)) as *mut c_void;
    }
    s
}

/// Jacobian evaluations (each followed by a factorization) so far.
///
/// # Safety
/// `s` must come from [`new_linear_solver`], not be freed, and not be in
/// use by IDA (no IDA call is running).
pub unsafe fn factorizations(s: sun::SUNLinearSolver) -> usize {
    // SAFETY: the caller's contract is `content`'s.
    unsafe { content(s) }.factorizations
}

/// Tells the solver which IDA instance to ask for the current point.
///
/// # Safety
/// `s` must come from [`new_linear_solver`], not be freed, and not be in
/// use by IDA; `ida_mem` must outlive it.
pub unsafe fn attach(s: sun::SUNLinearSolver, ida_mem: *mut c_void) {
    // SAFETY: the caller's contract is `content`'s.
    unsafe { content(s) }.ida_mem = ida_mem;
}
