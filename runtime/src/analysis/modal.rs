//! The lowest modes of a large model without its dense state-space form:
//! shift-invert Krylov–Schur on the sparse linearized DAE.
//!
//! In: a [`Linear`] with its [`crate::linear::Pencil`] (`F_x + λ F_x′` on
//! the states, `F_z` on the algebraic unknowns) and how many modes. Out:
//! the modes nearest the shift, as [`crate::linear::modes`] reports them
//! (ω_n, ζ, kind, shape), sorted by ω_n, and what finding them cost
//! ([`ModalStats`]: solves, restarts, basis size). The dense
//! eigendecomposition of A costs O(n³) (10–20 s at 2,000 states); this
//! costs one sparse LU and some hundred sparse solves. This layer must not
//! form A: a free mode of the pencil `(J + λE) w = 0` is found from the
//! operator `T = −(J + σE)⁻¹ E`, whose eigenvalues `θ = 1/(λ − σ)` are
//! largest for the λ nearest σ. E is zero on the algebraic columns, so T
//! depends on the states only: the iteration runs on the states (the
//! algebraic unknowns, forces of the size of k·x, would otherwise swamp
//! the vectors and their convergence), and the algebraic (infinite)
//! eigenvalues do not occur.
//!
//! The shift and the tolerances are relative to the model's own frequency
//! scale (from the pencil, as √(k/m)), so that the work does not depend on
//! the units or the stiffness scale. Krylov–Schur (Stewart 2001): expand
//! the basis to m vectors by Arnoldi (twice-repeated Gram–Schmidt), take
//! the Schur form of the m × m projection ordered by |θ|, and when the
//! wanted part has not converged (the partial Schur form's residual above
//! 1e-10 |θ| of its smallest wanted θ), keep its leading Schur vectors and
//! expand again: memory stays m vectors of the state dimension, m =
//! max(2·wanted, wanted + 30), and one small Schur decomposition per
//! restart. The basis is one matrix, so that Gram–Schmidt and a restart's
//! recombination are faer's matrix products (sequential: no threads), and
//! it is real as long as its vectors are (a real shift, until the first
//! restart): Gram–Schmidt is bound by reading the basis from memory.

use crate::error::{AnalysisError, Error, InvalidValue};
use crate::linear::{classify, Linear, Mode, PencilLu};
use faer::linalg::matmul::matmul;
use faer::{c64, Accum, Mat, MatMut, MatRef, Par};
use nalgebra::DMatrix;

/// The relative residual at which the wanted partial Schur form is accepted.
const TOLERANCE: f64 = 1e-10;
/// ... and at which a Ritz pair is kept when the restarts ran out (a
/// defective eigenvalue, a free body's double λ = 0, converges as a pair
/// only to about √ε).
const LOOSE_TOLERANCE: f64 = 1e-6;
/// Restarts before the iteration stops with the pairs that did converge.
const MAX_RESTARTS: usize = 300;

/// What an iteration did: the same for the same model in other units or
/// at another stiffness scale.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ModalStats {
    /// Applications of the operator (one sparse solve each).
    pub solves: usize,
    /// Krylov–Schur restarts.
    pub restarts: usize,
    /// The largest number of basis vectors held.
    pub basis: usize,
}

/// How many modes [`modes_of`] finds by default of a model too large for
/// the dense eigendecomposition.
pub const DEFAULT_SPARSE_MODES: usize = 20;
/// How many modes [`modes_of`] finds by default near a frequency.
pub const DEFAULT_NEAR_MODES: usize = 10;

/// The modes as `vibc modes` finds them (and `vibc serve`, the Python
/// package): when `lin` has its dense A (up to 64 states), from its
/// eigendecomposition, every mode unless `count` says otherwise; above,
/// the [`DEFAULT_SPARSE_MODES`] lowest by shift-invert Arnoldi on the
/// sparse pencil; with `near` (rad/s), the `count` (default
/// [`DEFAULT_NEAR_MODES`]) nearest it. Sorted by ω_n.
pub fn modes_of(lin: &Linear, count: Option<usize>, near: Option<f64>) -> Result<Vec<Mode>, Error> {
    if let Some(w) = near.filter(|w| !(w.is_finite() && *w >= 0.0)) {
        return Err(InvalidValue::Near(w).into());
    }
    let dense = lin.a.nrows() == lin.states.len();
    let count = count.unwrap_or(match (near, dense) {
        (Some(_), _) => DEFAULT_NEAR_MODES,
        (None, true) => usize::MAX,
        (None, false) => DEFAULT_SPARSE_MODES,
    });
    let w = near.unwrap_or(0.0);
    if dense {
        crate::linear::modes(lin).map(|m| nearest(m, count, w))
    } else {
        modes_near(lin, count, w)
    }
}

/// The `count` lowest modes of `lin` (nearest λ = 0), from its sparse
/// pencil. Fewer come back only if the model has fewer, or if the
/// iteration stopped before they converged.
pub fn lowest_modes(lin: &Linear, count: usize) -> Result<Vec<Mode>, Error> {
    modes_near(lin, count, 0.0)
}

/// The `count` modes whose natural frequencies are nearest `near` rad/s
/// (the shift is σ = j·near, so the iteration converges to the modes
/// around it however high it is), sorted by ω_n. `near = 0` gives the
/// lowest modes.
pub fn modes_near(lin: &Linear, count: usize, near: f64) -> Result<Vec<Mode>, Error> {
    modes_near_counted(lin, count, near).map(|(m, _)| m)
}

/// As [`modes_near`], with what the iteration cost.
pub fn modes_near_counted(lin: &Linear, count: usize, near: f64) -> Result<(Vec<Mode>, ModalStats), Error> {
    modes_near_in_basis(lin, count, near, None)
}

/// As [`modes_near_counted`], with at most `basis` vectors (default
/// max(2w, w + 30) for the w wanted eigenvalues).
fn modes_near_in_basis(
    lin: &Linear,
    count: usize,
    near: f64,
    basis: Option<usize>,
) -> Result<(Vec<Mode>, ModalStats), Error> {
    let ns = lin.states.len();
    if count == 0 || ns == 0 {
        return Ok((Vec::new(), ModalStats::default()));
    }
    if !(near.is_finite() && near >= 0.0) {
        return Err(InvalidValue::Near(near).into());
    }
    let lu = PencilLu::new(&lin.pencil).ok_or(AnalysisError::NoMatching)?;
    let scale = frequency_scale(lin);
    let (sigma, lu) = factor_near(lu, lin, near, scale)?;
    let mut op = Operator { lin, lu, ns, solves: 0 };
    // A mode is a pair of eigenvalues (or one, for a first-order state):
    // two per mode, and a pair more so that a pair is not cut in half.
    let want = (2 * count + 2).min(ns);
    let basis = ns.min(basis.unwrap_or((2 * want).max(want + 30))).max(want.min(ns));
    let (ritz, mut stats) = krylov_schur(&mut op, want, basis);
    stats.solves = op.solves;
    let (lambdas, vectors): (Vec<c64>, Vec<Vec<c64>>) = ritz
        .into_iter()
        .filter(|(theta, _)| theta.norm() > 0.0)
        .map(|(theta, v)| (sigma + c64::new(1.0, 0.0) / theta, v))
        .unzip();
    // Rigid-body modes are told from slow ones relative to the spectrum:
    // the model's frequency scale, or the fastest mode found.
    let spectrum = lambdas.iter().map(|l| l.norm()).fold(scale, f64::max);
    Ok((nearest(classify(lin, &lambdas, &vectors, spectrum), count, near), stats))
}

/// The `count` modes with ω_n nearest `near`, sorted by ω_n.
pub fn nearest(mut modes: Vec<Mode>, count: usize, near: f64) -> Vec<Mode> {
    modes.sort_by(|a, b| (a.omega_n - near).abs().total_cmp(&(b.omega_n - near).abs()));
    modes.truncate(count);
    modes.sort_by(|a, b| a.omega_n.total_cmp(&b.omega_n));
    modes
}

/// A frequency of the model's own scale (rad/s), near the top of its
/// spectrum: the largest over the residuals of √(max |F_x| / max |F_x′|) in
/// the row, as √(k/m) is for a mass's equation of motion (a Gershgorin-like
/// bound). It scales with the spectrum (√k for a chain of springs k), so
/// shifts and tolerances relative to it make the same iteration at any
/// scale and in any units.
fn frequency_scale(lin: &Linear) -> f64 {
    let ns = lin.states.len();
    let rows = lin.pencil.matching.len();
    let (mut fx, mut fxp) = (vec![0.0f64; rows], vec![0.0f64; rows]);
    for &(r, c, a, b) in &lin.pencil.entries {
        if c < ns && r < rows {
            fx[r] = fx[r].max(a.abs());
            fxp[r] = fxp[r].max(b.abs());
        }
    }
    let s = fx.iter().zip(&fxp).filter(|(_, b)| **b > 0.0).map(|(a, b)| a / b).fold(0.0f64, f64::max).sqrt();
    if s.is_finite() && s > 0.0 {
        s
    } else {
        1.0
    }
}

/// `J + σE` factorized at σ = j·near, or slightly off it when that is
/// (nearly) singular: a rigid-body mode or an integrator has λ = 0
/// exactly, an undamped mode at `near` has λ = j·near, and rounding can
/// leave such a factorization with a tiny pivot instead of failing. Near
/// an eigenvalue at distance d, solutions grow like 1/d: a solve at σ far
/// larger (10⁶×) than at δ off it means σ is an eigenvalue.
fn factor_near(mut lu: PencilLu, lin: &Linear, near: f64, scale: f64) -> Result<(c64, PencilLu), AnalysisError> {
    // Off by a hundredth of the model's frequency scale: small against the
    // spectrum, and not so small that a rigid body's θ = 1/δ swamps the
    // other modes in the basis: a free body's double λ = 0 is defective,
    // so T has a part of size 1/δ² there, and the others' components are
    // computed to about ε/δ² (at δ = 1e-4 of the scale, a drivetrain's
    // elastic ω came out 3e-8 off).
    let delta = 1e-2 * scale.max(near);
    let candidates = [c64::new(0.0, near), c64::new(-delta, near), c64::new(delta, near + delta)];
    let size_at = |lu: &mut PencilLu, sigma: c64| -> Option<f64> {
        let ones = vec![c64::new(1.0, 0.0); lu.size()];
        let mut probe = vec![c64::new(0.0, 0.0); lu.size()];
        (lu.factor_at(&lin.pencil, sigma) && lu.solve(&ones, &mut probe))
            .then(|| norm(&probe))
            .filter(|x| x.is_finite())
    };
    let at = size_at(&mut lu, candidates[0]);
    let off = size_at(&mut lu, candidates[1]);
    match (at, off) {
        (Some(a), Some(b)) if a <= 1e6 * b => {
            size_at(&mut lu, candidates[0]);
            Ok((candidates[0], lu))
        }
        (Some(_), None) => {
            size_at(&mut lu, candidates[0]);
            Ok((candidates[0], lu))
        }
        (_, Some(_)) => Ok((candidates[1], lu)),
        _ => match size_at(&mut lu, candidates[2]) {
            Some(_) => Ok((candidates[2], lu)),
            None => Err(AnalysisError::SingularShifts),
        },
    }
}

/// `T = −(J + σE)⁻¹ E` on the states: E is zero on the algebraic
/// columns, so T w depends on w's states only, and its states are what
/// the iteration needs.
struct Operator<'a> {
    lin: &'a Linear,
    lu: PencilLu,
    ns: usize,
    solves: usize,
}

impl Operator<'_> {
    /// The states of T v for states v (NaN where the solve fails).
    fn apply(&mut self, v: &[c64]) -> Vec<c64> {
        let n = self.lu.size();
        let mut b = vec![c64::new(0.0, 0.0); n];
        for &(r, c, _, e) in &self.lin.pencil.entries {
            if e != 0.0 && c < self.ns {
                b[r] -= v[c] * e;
            }
        }
        let mut x = vec![c64::new(0.0, 0.0); n];
        self.solves += 1;
        if !self.lu.solve(&b, &mut x) {
            x.iter_mut().for_each(|v| *v = c64::new(f64::NAN, 0.0));
        }
        x.truncate(self.ns);
        x
    }
}

fn norm(a: &[c64]) -> f64 {
    a.iter().map(|x| x.norm_sqr()).sum::<f64>().sqrt()
}

const ONE: c64 = c64::new(1.0, 0.0);

/// The Krylov basis: the columns of one `n × (m + 1)` matrix, of which
/// the first `len` are in use. Orthogonalizing against all of them and
/// recombining them at a restart are then matrix products (faer's,
/// vectorized, on this thread: `Par::Seq`). Gram–Schmidt reads the whole
/// basis four times per new vector, and a basis of 20,000 states does not
/// fit in the caches: it is bound by memory traffic, which the real form
/// halves.
struct Basis {
    v: Columns,
    len: usize,
}

/// Real while every vector is: a real shift's operator is real, and so is
/// its Arnoldi basis from a real start vector, until a restart recombines
/// it with the (complex) Schur vectors of the projection.
enum Columns {
    Real(Mat<f64>),
    Complex(Mat<c64>),
}

/// `w` as an `n × 1` real matrix, or `n × 2` (real and imaginary parts)
/// when it is complex.
fn split(w: &[c64]) -> Mat<f64> {
    let parts = if w.iter().all(|x| x.im == 0.0) { 1 } else { 2 };
    Mat::from_fn(w.len(), parts, |i, j| if j == 0 { w[i].re } else { w[i].im })
}

/// The complex vector of `split`'s columns.
fn join(parts: MatRef<'_, f64>) -> Vec<c64> {
    (0..parts.nrows()).map(|i| c64::new(parts[(i, 0)], if parts.ncols() > 1 { parts[(i, 1)] } else { 0.0 })).collect()
}

impl Basis {
    fn new(n: usize, m: usize) -> Basis {
        Basis { v: Columns::Real(Mat::zeros(n, m + 1)), len: 0 }
    }

    fn column(&self, j: usize) -> Vec<c64> {
        match &self.v {
            Columns::Real(r) => r.col_as_slice(j).iter().map(|x| c64::new(*x, 0.0)).collect(),
            Columns::Complex(c) => c.col_as_slice(j).to_vec(),
        }
    }

    fn make_complex(&mut self) {
        if let Columns::Real(r) = &self.v {
            self.v = Columns::Complex(Mat::from_fn(r.nrows(), r.ncols(), |i, j| c64::new(r[(i, j)], 0.0)));
        }
    }

    fn push(&mut self, w: &[c64]) {
        if w.iter().any(|x| x.im != 0.0) {
            self.make_complex();
        }
        let len = self.len;
        match &mut self.v {
            Columns::Real(r) => r.col_as_slice_mut(len).iter_mut().zip(w).for_each(|(r, w)| *r = w.re),
            Columns::Complex(c) => c.col_as_slice_mut(len).copy_from_slice(w),
        }
        self.len += 1;
    }

    /// Removes from `w` its components along the basis, twice (classical
    /// Gram–Schmidt repeated: as stable as the modified form with
    /// reorthogonalization, and two matrix–vector products a pass instead
    /// of a pass over `w` per column), adding the coefficients to `h`.
    /// Always twice: in shift-invert the first pass cancels most of `w`
    /// (three times in four on the mass chain, by the 1/√2 test of Daniel,
    /// Gragg, Kaufman and Stewart), so a test would save little.
    fn orthogonalize(&self, w: &mut [c64], h: &mut [c64]) {
        let n = w.len();
        match &self.v {
            Columns::Real(r) => {
                let used = r.subcols(0, self.len);
                let mut parts = split(w);
                let mut c = Mat::<f64>::zeros(self.len, parts.ncols());
                for _ in 0..2 {
                    matmul(c.as_mut(), Accum::Replace, used.transpose(), parts.as_ref(), 1.0, Par::Seq);
                    matmul(parts.as_mut(), Accum::Add, used, c.as_ref(), -1.0, Par::Seq);
                    h.iter_mut().zip(join(c.as_ref())).for_each(|(h, c)| *h += c);
                }
                w.copy_from_slice(&join(parts.as_ref()));
            }
            Columns::Complex(v) => {
                let used = v.subcols(0, self.len);
                let mut c = Mat::<c64>::zeros(self.len, 1);
                for _ in 0..2 {
                    let wv = MatRef::from_column_major_slice(w, n, 1);
                    matmul(c.as_mut(), Accum::Replace, used.adjoint(), wv, ONE, Par::Seq);
                    matmul(MatMut::from_column_major_slice_mut(w, n, 1), Accum::Add, used, c.as_ref(), -ONE, Par::Seq);
                    h.iter_mut().zip(c.col_as_slice(0)).for_each(|(h, c)| *h += c);
                }
            }
        }
    }

    /// `V coefficients`: one vector from the first `coefficients.len()`
    /// columns.
    fn combine(&self, coefficients: &[c64]) -> Vec<c64> {
        let k = coefficients.len();
        match &self.v {
            Columns::Real(r) => {
                let c = split(coefficients);
                let mut y = Mat::<f64>::zeros(r.nrows(), c.ncols());
                matmul(y.as_mut(), Accum::Replace, r.subcols(0, k), c.as_ref(), 1.0, Par::Seq);
                join(y.as_ref())
            }
            Columns::Complex(v) => {
                let n = v.nrows();
                let mut y = vec![c64::new(0.0, 0.0); n];
                let c = MatRef::from_column_major_slice(coefficients, k, 1);
                let out = MatMut::from_column_major_slice_mut(&mut y, n, 1);
                matmul(out, Accum::Replace, v.subcols(0, k), c, ONE, Par::Seq);
                y
            }
        }
    }

    /// Replaces the first `q.ncols()` columns by `V q` (V: the first
    /// `q.nrows()` columns) and puts the old column `q.nrows()` after
    /// them: a restart's kept Schur vectors and residual vector.
    fn restart(&mut self, q: MatRef<'_, c64>) {
        let (k, keep) = (q.nrows(), q.ncols());
        let residual = self.column(k);
        let kept: Mat<c64> = match &self.v {
            Columns::Real(r) => {
                let parts =
                    Mat::<f64>::from_fn(k, 2 * keep, |i, j| if j < keep { q[(i, j)].re } else { q[(i, j - keep)].im });
                let mut y = Mat::<f64>::zeros(r.nrows(), 2 * keep);
                matmul(y.as_mut(), Accum::Replace, r.subcols(0, k), parts.as_ref(), 1.0, Par::Seq);
                Mat::from_fn(r.nrows(), keep, |i, j| c64::new(y[(i, j)], y[(i, j + keep)]))
            }
            Columns::Complex(v) => {
                let mut y = Mat::<c64>::zeros(v.nrows(), keep);
                matmul(y.as_mut(), Accum::Replace, v.subcols(0, k), q, ONE, Par::Seq);
                y
            }
        };
        self.make_complex();
        if let Columns::Complex(v) = &mut self.v {
            v.subcols_mut(0, keep).copy_from(&kept);
            v.col_as_slice_mut(keep).copy_from_slice(&residual);
        }
        self.len = keep + 1;
    }
}

/// Krylov–Schur on `op` for its `want` eigenvalues of largest modulus,
/// with at most `m` basis vectors: the converged ones with their vectors
/// (on the states), and the counters (solves are the operator's).
fn krylov_schur(op: &mut Operator, want: usize, m: usize) -> (Vec<(c64, Vec<c64>)>, ModalStats) {
    let n = op.ns;
    let mut stats = ModalStats::default();
    // A start vector in T's range: T applied to a fixed, generic vector.
    let generic: Vec<c64> = (0..n).map(|i| c64::new(1.0 + 0.5 * ((i as f64) * 0.7548776662).fract(), 0.0)).collect();
    let mut v0 = op.apply(&generic);
    let n0 = norm(&v0);
    if !(n0 > 0.0 && n0.is_finite()) {
        return (Vec::new(), stats);
    }
    v0.iter_mut().for_each(|x| *x /= n0);
    let mut basis = Basis::new(n, m);
    basis.push(&v0);
    // The Krylov decomposition T V_k = V_k H_k + v_k h_k^T: rows 0..k of
    // column j hold T v_j's coefficients on the basis, row k the residual.
    let mut h = DMatrix::<c64>::zeros(m + 1, m);
    let mut k = 0usize;
    loop {
        let mut invariant = false;
        while k < m {
            let mut w = op.apply(&basis.column(k));
            if w.iter().any(|x| !(x.re.is_finite() && x.im.is_finite())) {
                return (Vec::new(), stats);
            }
            let mut coefficients = vec![c64::new(0.0, 0.0); basis.len];
            basis.orthogonalize(&mut w, &mut coefficients);
            for (i, c) in coefficients.iter().enumerate() {
                h[(i, k)] += c;
            }
            let beta = norm(&w);
            h[(k + 1, k)] = c64::new(beta, 0.0);
            let column = (0..=k).map(|i| h[(i, k)].norm()).fold(beta, f64::max);
            k += 1;
            // An invariant subspace (β ≈ 0, or the whole space) is exact.
            if beta <= 1e-13 * column || k == n {
                invariant = true;
                break;
            }
            w.iter_mut().for_each(|x| *x /= beta);
            basis.push(&w);
        }
        stats.basis = stats.basis.max(basis.len);
        let Some((q, s)) = sorted_schur(&h.view((0, 0), (k, k)).into_owned()) else { return (Vec::new(), stats) };
        // The residual row in the Schur basis.
        let b: Vec<c64> = if invariant {
            vec![c64::new(0.0, 0.0); k]
        } else {
            (0..k).map(|j| (0..k).map(|i| h[(k, i)] * q[(i, j)]).sum()).collect()
        };
        // The wanted block, not cutting a conjugate pair in half (T is real
        // when σ is: its eigenvalues come in pairs of one modulus).
        let mut wanted = want.min(k);
        if wanted < k
            && (s[(wanted, wanted)] - s[(wanted - 1, wanted - 1)].conj()).norm()
                <= 1e-6 * s[(wanted - 1, wanted - 1)].norm()
        {
            wanted += 1;
        }
        let smallest = s[(wanted - 1, wanted - 1)].norm();
        let residual = norm(&b[..wanted]);
        let done = invariant || residual <= TOLERANCE * smallest;
        if done || stats.restarts >= MAX_RESTARTS || wanted + 1 >= k {
            return (ritz_pairs(&basis, &q, &s, &b, wanted, done), stats);
        }
        // Restart: keep the leading Schur vectors (the wanted ones and as
        // many again of the next), and the residual vector after them.
        let keep = ((wanted + m) / 2).clamp(wanted, k - 1);
        let q_kept = Mat::<c64>::from_fn(k, keep, |i, j| q[(i, j)]);
        basis.restart(q_kept.as_ref());
        h.fill(c64::new(0.0, 0.0));
        for j in 0..keep {
            for i in 0..=j {
                h[(i, j)] = s[(i, j)];
            }
            h[(keep, j)] = b[j];
        }
        k = keep;
        stats.restarts += 1;
    }
}

/// The Schur form `H = Q S Q*` with |S_jj| decreasing down the diagonal
/// (None if it cannot be computed).
fn sorted_schur(hm: &DMatrix<c64>) -> Option<(DMatrix<c64>, DMatrix<c64>)> {
    let k = hm.nrows();
    if hm.iter().any(|x| !(x.re.is_finite() && x.im.is_finite())) {
        return None;
    }
    let (mut q, mut s) = nalgebra::Schur::try_new(hm.clone(), f64::EPSILON, 100 * k.max(10))?.unpack();
    let big = s.iter().map(|x| x.norm()).fold(0.0, f64::max);
    for j in 0..k {
        for i in j + 1..k {
            if s[(i, j)].norm() > 1e-8 * big {
                return None;
            }
            s[(i, j)] = c64::new(0.0, 0.0);
        }
    }
    // Bubble the largest |θ| up, by swaps of neighbours.
    for top in 0..k {
        for j in (top..k - 1).rev() {
            if s[(j + 1, j + 1)].norm() > s[(j, j)].norm() {
                swap_schur(&mut s, &mut q, j);
            }
        }
    }
    Some((q, s))
}

/// Swaps the diagonal entries j and j + 1 of the triangular `s` by a
/// unitary rotation G (`s ← G* s G`, `q ← q G`) whose first column is the
/// 2 × 2 block's eigenvector for its second eigenvalue.
fn swap_schur(s: &mut DMatrix<c64>, q: &mut DMatrix<c64>, j: usize) {
    let k = s.nrows();
    let (a, b, c) = (s[(j, j)], s[(j + 1, j + 1)], s[(j, j + 1)]);
    let (x, y) = (c, b - a);
    let r = (x.norm_sqr() + y.norm_sqr()).sqrt();
    if r == 0.0 {
        return;
    }
    let (cs, sn) = (x / r, y / r);
    let rotate_columns = |m: &mut DMatrix<c64>, rows: usize| {
        for i in 0..rows {
            let (p, t) = (m[(i, j)], m[(i, j + 1)]);
            m[(i, j)] = p * cs + t * sn;
            m[(i, j + 1)] = -p * sn.conj() + t * cs.conj();
        }
    };
    rotate_columns(s, j + 2);
    rotate_columns(q, k);
    for col in j..k {
        let (p, t) = (s[(j, col)], s[(j + 1, col)]);
        s[(j, col)] = cs.conj() * p + sn.conj() * t;
        s[(j + 1, col)] = -sn * p + cs * t;
    }
    s[(j + 1, j)] = c64::new(0.0, 0.0);
}

/// The Ritz pairs of the first `wanted` Schur values: θ = S_ii with the
/// vector V Q x for the eigenvector x of S. All of them when the partial
/// Schur form converged; otherwise those whose own residual |b·x| is
/// below the loose tolerance.
fn ritz_pairs(
    basis: &Basis,
    q: &DMatrix<c64>,
    s: &DMatrix<c64>,
    b: &[c64],
    wanted: usize,
    converged: bool,
) -> Vec<(c64, Vec<c64>)> {
    let k = s.nrows();
    let big = s.iter().map(|x| x.norm()).fold(f64::MIN_POSITIVE, f64::max);
    let mut out = Vec::new();
    for i in 0..wanted.min(k) {
        let theta = s[(i, i)];
        // (S − θ I) x = 0 with x_i = 1, by back substitution; a near-equal
        // diagonal entry (a defective pair) is kept off zero, as LAPACK does.
        let mut x = vec![c64::new(0.0, 0.0); k];
        x[i] = c64::new(1.0, 0.0);
        for r in (0..i).rev() {
            let sum: c64 = (r + 1..=i).map(|c| s[(r, c)] * x[c]).sum();
            let mut den = s[(r, r)] - theta;
            if den.norm() < f64::EPSILON * big {
                den = c64::new(f64::EPSILON * big, 0.0);
            }
            x[r] = -sum / den;
        }
        let nx = norm(&x);
        let own: f64 = (0..=i).map(|c| b[c] * x[c]).sum::<c64>().norm() / nx;
        if !converged && own > LOOSE_TOLERANCE * theta.norm() {
            continue;
        }
        let coefficients: Vec<c64> = (0..k).map(|r| (0..=i).map(|c| q[(r, c)] * x[c]).sum::<c64>() / nx).collect();
        out.push((theta, basis.combine(&coefficients)));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::{self, linearize, linearize_sparse, ModeKind, OperatingPoint};
    use crate::Compiled;

    fn chain(n: usize, damping: f64) -> Compiled {
        chain_with(n, damping, 1000.0)
    }

    fn chain_with(n: usize, damping: f64, k: f64) -> Compiled {
        Compiled::from_source_with(
            "chain.vib",
            include_str!("../../../examples/mass_chain.vib"),
            &vib_compiler::Options {
                model: None,
                overrides: vec![format!("N={n}"), format!("damping={damping}"), format!("k={k}")],
                ..Default::default()
            },
        )
        .expect("compiles")
    }

    /// The iteration does the same work whatever the stiffness scale: the
    /// 1,000-mass chain's 20 lowest modes with k = 1e3 and k = 1e7 N/m
    /// (the spectrum 100× higher, the damping ratios 100× smaller) take
    /// the same solves and restarts within 1.5× (the solver before
    /// Krylov–Schur on the states grew its basis to its cap of 500 vectors
    /// at k = 1e7, 501 solves against 101 at k = 1e3), with a bounded
    /// basis, and both give the closed form
    /// ω_j = 2√k sin((2j − 1)π/(2(2N + 1))), ζ_j = d ω_j/(2k).
    #[test]
    fn the_work_does_not_depend_on_the_stiffness_scale() {
        let (n, d, count) = (1000usize, 5.0f64, 20usize);
        let mut work = Vec::new();
        for k in [1e3f64, 1e7f64] {
            let c = chain_with(n, d, k);
            let lin = linearize_sparse(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
            let (modes, stats) = modes_near_counted(&lin, count, 0.0).expect("modes");
            assert_eq!(modes.len(), count, "k = {k}");
            for (j, m) in modes.iter().enumerate() {
                let wj =
                    2.0 * k.sqrt() * ((2 * j + 1) as f64 * std::f64::consts::PI / (2.0 * (2 * n + 1) as f64)).sin();
                assert!((m.omega_n - wj).abs() < 1e-8 * wj, "k = {k}, mode {}: ω = {} against {wj}", j + 1, m.omega_n);
                let zeta = d * wj / (2.0 * k);
                assert!(
                    (m.zeta.unwrap() - zeta).abs() < 1e-8 * zeta.max(1e-3),
                    "k = {k}, mode {}: ζ = {:?} against {zeta}",
                    j + 1,
                    m.zeta
                );
            }
            assert!(stats.solves > 0 && stats.basis <= 2 * (2 * count + 2) + 1, "k = {k}: {stats:?}");
            work.push(stats);
        }
        let (low, high) = (work[0], work[1]);
        assert!(
            high.solves as f64 <= 1.5 * low.solves as f64,
            "solves: {} at k = 1e7 against {} at k = 1e3",
            high.solves,
            low.solves
        );
        assert!(
            high.restarts as f64 <= 1.5 * low.restarts as f64,
            "restarts: {} at k = 1e7 against {} at k = 1e3",
            high.restarts,
            low.restarts
        );
    }

    /// A fixed–free chain of N unit masses and springs k has, undamped,
    /// ω_j = 2√k sin((2j − 1)π / (2(2N + 1))) (the classical result for a
    /// discrete string fixed at one end); with dampers d the damping ratio
    /// of mode j is ζ_j = d ω_j / (2k) (damping proportional to stiffness).
    #[test]
    fn the_lowest_modes_of_a_long_chain_follow_the_closed_form() {
        let (n, k, d) = (500usize, 1000.0f64, 0.5f64);
        let c = chain(n, d);
        let lin = linearize_sparse(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
        assert_eq!(lin.states.len(), 2 * n);
        assert_eq!(lin.a.nrows(), 0, "no dense form above 64 states");
        let modes = lowest_modes(&lin, 12).expect("modes");
        assert_eq!(modes.len(), 12);
        for (j, m) in modes.iter().enumerate() {
            let wj = 2.0 * k.sqrt() * ((2 * j + 1) as f64 * std::f64::consts::PI / (2.0 * (2 * n + 1) as f64)).sin();
            assert!((m.omega_n - wj).abs() < 1e-8 * wj, "mode {}: ω = {} against {wj}", j + 1, m.omega_n);
            let zeta = d * wj / (2.0 * k);
            assert!((m.zeta.unwrap() - zeta).abs() < 1e-8, "mode {}: ζ = {:?} against {zeta}", j + 1, m.zeta);
            assert_eq!(m.kind, ModeKind::Oscillatory);
            // Mode j's shape is sin((2j − 1)πi/(2N + 1)) over the masses,
            // scaled to 1 at the first entry within 1e-6 of the largest
            // (the lobes are of nearly equal height: with the largest
            // one, rounding chose the sign).
            let exact = |i: usize| ((2 * j + 1) as f64 * std::f64::consts::PI * i as f64 / (2 * n + 1) as f64).sin();
            let big = (1..=n).map(|i| exact(i).abs()).fold(0.0f64, f64::max);
            let first = (1..=n).find(|i| exact(*i).abs() >= (1.0 - 1e-6) * big).expect("a largest entry");
            let sign = exact(first).signum();
            for (i, (name, x)) in m.shape.iter().enumerate() {
                assert_eq!(name, &format!("m[{}].s", i + 1));
                let e = sign * exact(i + 1) / big;
                assert!((x - e).abs() < 1e-6, "mode {} at mass {}: {x} against {e}", j + 1, i + 1);
            }
        }
    }

    /// The `count` natural frequencies of the fixed–free chain of `n` unit
    /// masses and springs `k` nearest `near`, ω_j = 2√k sin((2j − 1)π /
    /// (2(2n + 1))), sorted.
    fn closed_forms_nearest(n: usize, k: f64, near: f64, count: usize) -> Vec<f64> {
        let omega =
            |j: usize| 2.0 * k.sqrt() * ((2 * j - 1) as f64 * std::f64::consts::PI / (2.0 * (2 * n + 1) as f64)).sin();
        let mut by_distance: Vec<usize> = (1..=n).collect();
        by_distance.sort_by(|a, b| (omega(*a) - near).abs().total_cmp(&(omega(*b) - near).abs()));
        let mut nearest: Vec<f64> = by_distance[..count].iter().map(|j| omega(*j)).collect();
        nearest.sort_by(f64::total_cmp);
        nearest
    }

    /// Modes far up the spectrum, found by shifting to them: the three
    /// nearest 20 rad/s of the 500-mass chain are ω_j of the closed form
    /// for the three j whose ω_j are nearest 20 rad/s.
    #[test]
    fn modes_near_a_frequency_are_the_closed_forms_nearest_it() {
        let (n, k) = (500usize, 1000.0f64);
        let c = chain(n, 0.5);
        let lin = linearize_sparse(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
        let expected = closed_forms_nearest(n, k, 20.0, 3);
        assert!(expected[0] > 19.0 && expected[2] < 21.0, "{expected:?}");
        let modes = modes_near(&lin, 3, 20.0).expect("modes");
        assert_eq!(modes.len(), 3);
        for (m, w) in modes.iter().zip(&expected) {
            assert!((m.omega_n - w).abs() < 1e-8 * w, "ω = {} against {w}", m.omega_n);
            assert_eq!(m.kind, ModeKind::Oscillatory);
        }
        assert!(modes_near(&lin, 3, -1.0).is_err());
    }

    /// A basis barely larger than the wanted part makes the iteration
    /// restart again and again — from the real basis of the shift 0 to
    /// complex Schur vectors, and in complex arithmetic throughout for a
    /// shift j·20 rad/s — and it still converges to the closed form (the
    /// 300-mass chain's ω_j as in the test above).
    #[test]
    fn many_restarts_of_a_small_basis_reach_the_closed_form_from_real_and_complex_shifts() {
        let (n, k) = (300usize, 1000.0f64);
        let c = chain(n, 0.5);
        let lin = linearize_sparse(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
        for (near, count) in [(0.0, 4usize), (20.0, 3)] {
            let want = 2 * count + 2;
            let (modes, stats) = modes_near_in_basis(&lin, count, near, Some(want + 6)).expect("modes");
            assert!(stats.restarts >= 3 && stats.basis <= want + 7, "near {near}: {stats:?}");
            let expected = closed_forms_nearest(n, k, near, count);
            assert_eq!(modes.len(), count, "near {near}");
            for (m, w) in modes.iter().zip(&expected) {
                assert!((m.omega_n - w).abs() < 1e-8 * w, "near {near}: ω = {} against {w}", m.omega_n);
            }
        }
    }

    /// On a model small enough for both, the sparse iteration finds the
    /// dense eigendecomposition's lowest modes; a free mass (a rigid-body
    /// mode, λ = 0: the pencil is singular at the shift 0) is found too.
    #[test]
    fn sparse_modes_agree_with_dense_ones_and_find_rigid_bodies() {
        let c = chain(30, 5.0);
        let lin = linearize(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
        let dense = linear::modes(&lin).expect("dense");
        let sparse = lowest_modes(&lin, 8).expect("sparse");
        assert_eq!(sparse.len(), 8);
        for (a, b) in sparse.iter().zip(&dense) {
            assert!((a.omega_n - b.omega_n).abs() < 1e-9 * b.omega_n, "{} against {}", a.omega_n, b.omega_n);
            assert!((a.zeta.unwrap() - b.zeta.unwrap()).abs() < 1e-9);
        }
        // Every mode at once: the basis spans the whole space.
        let all = lowest_modes(&lin, 30).expect("all");
        assert_eq!(all.len(), 30);
        assert!((all[29].omega_n - dense[29].omega_n).abs() < 1e-8 * dense[29].omega_n);
        let free = Compiled::from_source(
            "free.vib",
            r#"model Free
  import Translational.*;
  Fixed wall;
  Spring spring(c = 100);
  Mass a(m = 1, s(start = 0, fixed = true), v(start = 0, fixed = true));
  Mass b(m = 1);
  Mass loose(m = 2, s(start = 0, fixed = true), v(start = 0, fixed = true));
equation
  connect(wall.flange, spring.flange_a);
  connect(spring.flange_b, a.flange_a);
  connect(a.flange_b, b.flange_a);
end Free;
"#,
        )
        .expect("compiles");
        let lin =
            linearize_sparse(&free.model, &[], &[], OperatingPoint::Start, &free.experiment()).expect("linearizes");
        let modes = lowest_modes(&lin, 2).expect("modes");
        assert_eq!(modes[0].kind, ModeKind::RigidBody, "{modes:?}");
        // a and b move together on the spring: ω = √(100/2).
        assert!((modes[1].omega_n - 50f64.sqrt()).abs() < 1e-8, "{modes:?}");
    }
}
