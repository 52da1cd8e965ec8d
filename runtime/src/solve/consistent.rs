//! Consistent values at an output time: the algebraic part solved from
//! the interpolated states.
//!
//! In: the tape of a run (its residual and Jacobian programs), the time, the
//! states x as IDA interpolates them between its steps, and IDA's
//! interpolated (x′, z) as a first guess, with the run's tolerances
//! ([`Tolerances`]). Out: (x′, z) solved from
//! `F(t, x, x′, z) = 0` by Newton's method, in place; or an error, the
//! guess then left as it was.
//!
//! Why: IDA controls the error of the differential states only (the
//! algebraic unknowns are out of its error test, see
//! [`crate::ida::Options::suppress_algebraic_error`]), and its
//! interpolating polynomial between two long steps is accurate for the
//! states but not for an algebraic unknown that depends on them
//! nonlinearly: on a crank-slider driven at constant speed (one trivial
//! state, long steps) the slider's interpolated position was off by
//! 2 mm on a 100 mm stroke at `Tolerance = 1e-9`. Solving the algebraic
//! part again from the states makes every written value as accurate as
//! the states themselves (ARCHITECTURE.md, "values at output times").
//!
//! Must not: change the states, or any of IDA's own memory (the vectors
//! it returns are the caller's).

use crate::solve::min_norm::MinNorm;
use crate::solve::sparse::SparseFactor;
use crate::solve::tape::Tape;

/// Up to this many unknowns the LU is dense (a sparse solve's fixed cost
/// dominates a small one); as IDA's own dense limit.
const DENSE_LIMIT: usize = 64;

/// A dense factorization: an LU, or for a singular matrix its minimum-norm
/// solver.
enum DenseFactor {
    Lu(nalgebra::LU<f64, nalgebra::Dyn, nalgebra::Dyn>),
    MinNorm(MinNorm),
}

/// The factorization of ∂F/∂(x′, z): dense for small systems, sparse (the
/// runtime's one sparse LU) for large ones.
enum Lu {
    Dense { n: usize, lu: Option<Box<DenseFactor>> },
    Sparse(Box<SparseFactor>),
}

impl Lu {
    fn is_factored(&self) -> bool {
        match self {
            Lu::Dense { lu, .. } => lu.is_some(),
            Lu::Sparse(f) => f.is_factored(),
        }
    }

    /// Assembles from (row, column, value) entries and factorizes; false if
    /// singular.
    fn factorize(&mut self, entries: impl Iterator<Item = (usize, usize, f64)>) -> bool {
        match self {
            Lu::Dense { n, lu } => {
                let mut m = nalgebra::DMatrix::<f64>::zeros(*n, *n);
                for (r, c, v) in entries {
                    if r < *n && c < *n {
                        m[(r, c)] += v;
                    }
                }
                let f = m.clone().lu();
                *lu = if f.is_invertible() {
                    Some(Box::new(DenseFactor::Lu(f)))
                } else {
                    // Stuck friction sharing a load: see `min_norm`.
                    MinNorm::new(m).map(|f| Box::new(DenseFactor::MinNorm(f)))
                };
                lu.is_some()
            }
            Lu::Sparse(f) => f
                .factorize(|out| {
                    for (r, c, v) in entries {
                        out(r, c, v);
                    }
                })
                .is_ok(),
        }
    }

    /// The minimum-norm solver, when the factorized matrix is singular.
    fn min_norm(&self) -> Option<&MinNorm> {
        match self {
            Lu::Dense { lu: Some(lu), .. } => match lu.as_ref() {
                DenseFactor::MinNorm(f) => Some(f),
                DenseFactor::Lu(_) => None,
            },
            Lu::Dense { lu: None, .. } => None,
            Lu::Sparse(f) => f.min_norm(),
        }
    }

    /// Solves into `x`; false if not factored or not finite.
    fn solve(&mut self, b: &[f64], x: &mut [f64]) -> bool {
        match self {
            Lu::Dense { lu: Some(lu), .. } => match lu.as_ref() {
                DenseFactor::Lu(lu) => {
                    let mut v = nalgebra::DVectorViewMut::from_slice(x, b.len());
                    v.copy_from_slice(b);
                    lu.solve_mut(&mut v) && x.iter().all(|v| v.is_finite())
                }
                DenseFactor::MinNorm(f) => f.solve(b, x),
            },
            Lu::Dense { lu: None, .. } => false,
            Lu::Sparse(f) => f.solve(b, x),
        }
    }
}

/// Newton's convergence test per unknown: |step| ≤ FRACTION·(rtol·|w| +
/// atol), a thousandth of what IDA allows the states.
const FRACTION: f64 = 1e-3;
/// A Newton step that has stopped shrinking quadratically is rounding
/// noise: accepted if still within IDA's own tolerance (FRACTION × this = 1).
const ROUNDING_FLOOR: f64 = 1e3;
/// Iterations with the factorization of an earlier output point.
const CHORD_ITERATIONS: usize = 4;
/// Iterations of Newton's method proper (a factorization each).
const NEWTON_ITERATIONS: usize = 10;

/// Solves for (x′, z) at given (t, x); the factorization of ∂F/∂(x′, z)
/// is kept from one output point to the next while it still converges.
pub(crate) struct Projector {
    ns: usize,
    /// ∂F/∂w for w = (x′, z): (row, column of w, register on the tape).
    jacobian: Vec<(usize, usize, u32)>,
    residuals: Vec<u32>,
    /// The program numbers of the residuals and of the Jacobian on the tape.
    programs: (usize, usize),
    lu: Lu,
    /// Is ∂F/∂(x′, z) a constant matrix on this run's tape (F affine in
    /// x′ and z, as for masses, springs and dampers)? Then it is factorized
    /// once and one Newton step is the solution. Decided at the first
    /// projection.
    affine: Option<bool>,
    r: Vec<f64>,
    dw: Vec<f64>,
    /// Solves done (for the statistics) and Newton iterations in all.
    pub solves: usize,
    pub iterations: usize,
}

/// A run's tolerances, which weigh Newton's steps as IDA weighs errors:
/// relative, and absolute per unknown of y.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Tolerances<'a> {
    pub rtol: f64,
    pub atol: &'a [f64],
}

/// How a solve settles what a singular ∂F/∂(x′, z) leaves undetermined
/// (friction elements stuck together on one load: the split of their
/// holding torques, see [`crate::solve::min_norm`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Split {
    /// As the guess has it: Newton's minimum-norm steps change nothing
    /// along the undetermined directions, so a split found at an event is
    /// carried along continuously between events (output times, the
    /// location of a crossing).
    Kept,
    /// Afresh: the minimum-norm solution, whatever the guess — at an
    /// event, where the discrete state changed and the split of the
    /// moment before has no claim. The same state gives the same split,
    /// however the solver got there (Dymola, whose results are MSL's
    /// references, logs the same choice: "Simulation continues with
    /// minimum norm solution", MSL issue #1121).
    Least,
}

/// Newton gave up: the Jacobian was singular, a value not finite, or the
/// iteration did not converge.
#[derive(Debug)]
pub(crate) struct NotConsistent;

impl Projector {
    /// For a run's residual registers and IDA Jacobian entries (row,
    /// column, register, is it the y′ part?), the residuals and Jacobian
    /// being programs `programs` of the tape; `matching` puts each
    /// equation's own unknown on the diagonal.
    pub(crate) fn new(
        ns: usize,
        residuals: &[u32],
        ida_jacobian: &[(usize, usize, u32, bool)],
        programs: (usize, usize),
        matching: Vec<usize>,
    ) -> Projector {
        // Column k < ns of ∂F/∂w is ∂F/∂x′_k; column k ≥ ns is ∂F/∂z_k.
        let jacobian = ida_jacobian.iter().filter(|j| j.3 == (j.1 < ns)).map(|j| (j.0, j.1, j.2)).collect();
        let n = residuals.len();
        Projector {
            ns,
            jacobian,
            residuals: residuals.to_vec(),
            programs,
            lu: if n <= DENSE_LIMIT {
                Lu::Dense { n, lu: None }
            } else {
                Lu::Sparse(Box::new(SparseFactor::new(n, Some(matching))))
            },
            affine: None,
            r: vec![0.0; n],
            dw: vec![0.0; n],
            solves: 0,
            iterations: 0,
        }
    }

    /// Replaces the guess of (x′, z) in `y[ns..]`, `yp[..ns]` by the
    /// solution of F = 0 at (t, x = y[..ns]), to the run's tolerances;
    /// what a singular system leaves undetermined stays as the guess has
    /// it ([`Split::Kept`]).
    pub(crate) fn project(
        &mut self,
        tape: &mut Tape,
        t: f64,
        y: &mut [f64],
        yp: &mut [f64],
        tol: Tolerances<'_>,
    ) -> Result<(), NotConsistent> {
        self.solve(tape, t, y, yp, tol, Split::Kept)
    }

    /// [`Projector::project`] at an event: what a singular system leaves
    /// undetermined is settled afresh ([`Split::Least`]).
    pub(crate) fn project_afresh(
        &mut self,
        tape: &mut Tape,
        t: f64,
        y: &mut [f64],
        yp: &mut [f64],
        tol: Tolerances<'_>,
    ) -> Result<(), NotConsistent> {
        self.solve(tape, t, y, yp, tol, Split::Least)
    }

    #[allow(clippy::too_many_arguments)]
    fn solve(
        &mut self,
        tape: &mut Tape,
        t: f64,
        y: &mut [f64],
        yp: &mut [f64],
        tol: Tolerances<'_>,
        split: Split,
    ) -> Result<(), NotConsistent> {
        if self.r.is_empty() {
            return Ok(());
        }
        self.solves += 1;
        let affine = *self.affine.get_or_insert_with(|| self.jacobian.iter().all(|j| tape.is_constant(j.2)));
        if affine {
            return self.affine_step(tape, t, y, yp, split);
        }
        let guess: Vec<f64> = self.unknowns(y, yp);
        // A factorization from before an event may be regular where the
        // system now is singular: it would converge to some solution, not
        // the one of least norm.
        let chord = self.lu.is_factored() && split == Split::Kept;
        if chord && self.iterate(tape, t, y, yp, tol, false, split).is_ok() {
            return Ok(());
        }
        self.set_unknowns(&guess, y, yp);
        match self.iterate(tape, t, y, yp, tol, true, split) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.set_unknowns(&guess, y, yp);
                Err(e)
            }
        }
    }

    /// F affine in w with a constant ∂F/∂w: w − ∂F/∂w⁻¹ F(w) is the
    /// solution (to rounding), whatever the guess.
    fn affine_step(
        &mut self,
        tape: &mut Tape,
        t: f64,
        y: &mut [f64],
        yp: &mut [f64],
        split: Split,
    ) -> Result<(), NotConsistent> {
        if !self.lu.is_factored() && !self.factorize(tape, t, y, yp) {
            return Err(NotConsistent);
        }
        self.iterations += 1;
        self.newton_step(tape, t, y, yp)?;
        if split == Split::Least {
            self.aim_at_least_norm(y, yp);
        }
        let ns = self.ns;
        for (k, d) in self.dw.iter().enumerate() {
            let w = if k < ns { &mut yp[k] } else { &mut y[k] };
            *w -= d;
        }
        Ok(())
    }

    /// With a singular factorization: Newton's step in `dw` also takes away
    /// the current iterate's part along the null space, so that the step
    /// lands on the minimum-norm solution ([`Split::Least`]).
    fn aim_at_least_norm(&mut self, y: &[f64], yp: &[f64]) {
        if let Some(f) = self.lu.min_norm() {
            f.add_null_component(&self.unknowns(y, yp), &mut self.dw);
        }
    }

    /// Newton's iteration from the current guess: with the factorization
    /// as it is (`fresh` false, the chord method) or with a new one at
    /// every iterate.
    #[allow(clippy::too_many_arguments)]
    fn iterate(
        &mut self,
        tape: &mut Tape,
        t: f64,
        y: &mut [f64],
        yp: &mut [f64],
        tol: Tolerances<'_>,
        fresh: bool,
        split: Split,
    ) -> Result<(), NotConsistent> {
        let limit = if fresh { NEWTON_ITERATIONS } else { CHORD_ITERATIONS };
        let mut previous = f64::NAN;
        for k in 0..limit {
            self.iterations += 1;
            if fresh && !self.factorize(tape, t, y, yp) {
                return Err(NotConsistent);
            }
            self.newton_step(tape, t, y, yp)?;
            if split == Split::Least {
                self.aim_at_least_norm(y, yp);
            }
            let norm = self.apply_step(y, yp, tol);
            if !norm.is_finite() {
                return Err(NotConsistent);
            }
            let rate = norm / previous;
            let converged = norm <= 1.0
                || (k > 0 && rate < 1.0 && norm * rate / (1.0 - rate) <= 1.0)
                || (fresh && k > 0 && rate >= 0.5 && norm <= ROUNDING_FLOOR);
            if converged {
                return Ok(());
            }
            if !fresh && k > 0 && rate > 0.5 {
                return Err(NotConsistent);
            }
            previous = norm;
        }
        Err(NotConsistent)
    }

    /// The residuals at the current iterate, and Newton's step for them in
    /// `dw` (with the current factorization); an error if either is not
    /// finite.
    fn newton_step(&mut self, tape: &mut Tape, t: f64, y: &[f64], yp: &[f64]) -> Result<(), NotConsistent> {
        tape.run_program(self.programs.0, t, y, yp);
        for (ri, reg) in self.r.iter_mut().zip(&self.residuals) {
            *ri = tape.reg(*reg);
        }
        if self.r.iter().any(|v| !v.is_finite()) || !self.lu.solve(&self.r, &mut self.dw) {
            return Err(NotConsistent);
        }
        Ok(())
    }

    /// Evaluates ∂F/∂(x′, z) at the current iterate and factorizes it.
    fn factorize(&mut self, tape: &mut Tape, t: f64, y: &[f64], yp: &[f64]) -> bool {
        tape.run_program(self.programs.1, t, y, yp);
        let tape = &*tape;
        self.lu.factorize(self.jacobian.iter().map(|&(row, col, reg)| (row, col, tape.reg(reg))))
    }

    /// w ← w − dw; the step's max norm, weighted by FRACTION·(rtol·|w| +
    /// atol).
    fn apply_step(&mut self, y: &mut [f64], yp: &mut [f64], tol: Tolerances<'_>) -> f64 {
        let Tolerances { rtol, atol } = tol;
        let ns = self.ns;
        let mut norm = 0.0f64;
        for (k, d) in self.dw.iter().enumerate() {
            let w = if k < ns { &mut yp[k] } else { &mut y[k] };
            *w -= d;
            let scale = FRACTION * (rtol * w.abs() + atol.get(k).copied().unwrap_or(1e-8));
            let scaled = d.abs() / scale;
            // NaN wins, so that a non-finite step is seen.
            if scaled > norm || scaled.is_nan() {
                norm = scaled;
            }
        }
        norm
    }

    fn unknowns(&self, y: &[f64], yp: &[f64]) -> Vec<f64> {
        yp[..self.ns].iter().chain(&y[self.ns..]).copied().collect()
    }

    fn set_unknowns(&self, w: &[f64], y: &mut [f64], yp: &mut [f64]) {
        let ns = self.ns;
        yp[..ns].copy_from_slice(&w[..ns]);
        y[ns..].copy_from_slice(&w[ns..]);
    }
}
