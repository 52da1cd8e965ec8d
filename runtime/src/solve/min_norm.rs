//! Minimum-norm solutions of singular but consistent linear systems.
//!
//! In: a square matrix that an LU factorization found singular, and right
//! sides. Out: for each right side, the solution of smallest norm (in
//! equilibrated units) of the least-squares problem — the exact solution
//! when the system is consistent, which the caller's Newton iteration
//! checks through its residuals, as it does for any step; and, for a
//! point, its part along the null space removed
//! ([`MinNorm::add_null_component`]), which turns Newton's iterate into
//! the minimum-norm solution of the nonlinear system.
//!
//! Why: friction elements that are stuck together on one rigid group
//! (MSL's LossyGearDemo2: a gear's loss friction and a bearing friction
//! on the same shaft, both holding it; Rotational.HeatLosses: a lossy gear,
//! a clutch, a one-way clutch and a brake all stuck at the start) hold it
//! with torques whose sum the equations determine and whose split they do
//! not. The motion is unique; the Jacobian is singular in the direction of
//! the split. MSL's documentation asks a simulator to handle it ("If both
//! friction models are stuck, there is no unique solution. Still a
//! reliable Modelica simulator should be able to handle this situation").
//! vibc takes the split of least norm — the holding torque shared out as
//! evenly as the geometry allows — afresh at every event (the solve of
//! the event iteration removes the null-space part of its solution:
//! `consistent::Split::Least`), so that the same state and discrete
//! configuration give the same split whichever way the solver got there
//! (Dymola, whose results are MSL's references, logs the same choice:
//! "Simulation continues with minimum norm solution", MSL issue #1121).
//! If that split puts an element beyond its limit, the event iteration
//! lets it break away at the limit and the others take the rest. Between
//! events the split is carried along as the load changes (a minimum-norm
//! Newton correction has no component along it: `Split::Kept`), so that
//! holding torques are continuous in time.
//!
//! How: rows and columns are equilibrated (each scaled by its largest
//! entry), the scaled matrix is decomposed by SVD, and singular values
//! below [`RELATIVE_RANK`] of the largest count as zero. An inconsistent
//! system (a genuine structural error) gets a least-squares step whose
//! residual does not vanish: the caller's iteration fails as it would
//! have, and says so.
//!
//! Must not: be used for regular systems (an LU is cheaper and exact), or
//! for systems larger than [`MAX_SIZE`] (dense SVD is cubic).

use nalgebra::{DMatrix, DVector};

/// Singular values below this fraction of the largest (after
/// equilibration) are taken as zero: well above rounding (≈ n·ε), well
/// below the conditioning of any mechanism a model describes.
pub const RELATIVE_RANK: f64 = 1e-10;

/// Largest system solved this way.
pub const MAX_SIZE: usize = 400;

/// A right side whose part outside the matrix's range (along the
/// discarded singular directions) exceeds this fraction of it is
/// inconsistent: no step solves it, and [`MinNorm::solve`] says so rather
/// than return the least-squares step. Otherwise a Newton iteration whose
/// test is the step's size would stop at a point that only minimizes its
/// residual (`z² = x` at x < 0 stops at z = 0) and call it a solution.
pub const INCONSISTENT: f64 = 1e-8;

/// A column- and row-equilibrated SVD, ready to solve.
pub struct MinNorm {
    row_scale: Vec<f64>,
    col_scale: Vec<f64>,
    u_t: DMatrix<f64>,
    /// Reciprocal singular values, zero for the discarded ones.
    inverse: Vec<f64>,
    v: DMatrix<f64>,
}

impl MinNorm {
    /// Decomposes `a`; `None` if it is too large, empty or not finite.
    pub fn new(mut a: DMatrix<f64>) -> Option<MinNorm> {
        let (n, m) = a.shape();
        if n == 0 || n != m || n > MAX_SIZE || a.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let row_scale: Vec<f64> = (0..n).map(|i| reciprocal(a.row(i).amax())).collect();
        for (i, s) in row_scale.iter().enumerate() {
            a.row_mut(i).scale_mut(*s);
        }
        let col_scale: Vec<f64> = (0..n).map(|j| reciprocal(a.column(j).amax())).collect();
        for (j, s) in col_scale.iter().enumerate() {
            a.column_mut(j).scale_mut(*s);
        }
        let svd = a.svd(true, true);
        let (u, v_t) = (svd.u?, svd.v_t?);
        let largest = svd.singular_values.max();
        let cut = RELATIVE_RANK * largest;
        let inverse: Vec<f64> = svd.singular_values.iter().map(|s| if *s > cut { 1.0 / s } else { 0.0 }).collect();
        Some(MinNorm { row_scale, col_scale, u_t: u.transpose(), inverse, v: v_t.transpose() })
    }

    /// How many singular values were taken as zero.
    #[cfg(test)]
    fn deficiency(&self) -> usize {
        self.inverse.iter().filter(|x| **x == 0.0).count()
    }

    /// Adds to `step` the part of `x` along the matrix's null space (in
    /// equilibrated units), so that `x − step` has none: of all the points
    /// that differ from `x − step` by a null vector, the one of least norm.
    /// Added to a Newton step A⁺F (which has no such part), it makes the
    /// new iterate the minimum-norm *solution* rather than the solution
    /// nearest the guess (the minimum-norm *step*).
    pub fn add_null_component(&self, x: &[f64], step: &mut [f64]) {
        let n = self.inverse.len();
        if x.len() != n || step.len() != n {
            return;
        }
        let y = DVector::from_iterator(n, x.iter().zip(&self.col_scale).map(|(x, s)| x / s));
        let mut null = DVector::zeros(n);
        for (k, _) in self.inverse.iter().enumerate().filter(|(_, w)| **w == 0.0) {
            let v = self.v.column(k);
            null.axpy(v.dot(&y), &v, 1.0);
        }
        for ((d, p), s) in step.iter_mut().zip(null.iter()).zip(&self.col_scale) {
            *d += p * s;
        }
    }

    /// x = A⁺ b (in equilibrated units); false if not finite, or if the
    /// system is inconsistent (see [`INCONSISTENT`]).
    pub fn solve(&self, b: &[f64], x: &mut [f64]) -> bool {
        let n = self.inverse.len();
        if b.len() != n || x.len() != n {
            return false;
        }
        let scaled = DVector::from_iterator(n, b.iter().zip(&self.row_scale).map(|(b, s)| b * s));
        let mut c = &self.u_t * scaled;
        let whole = c.norm();
        let outside =
            c.iter().zip(&self.inverse).filter(|(_, w)| **w == 0.0).map(|(ci, _)| ci * ci).sum::<f64>().sqrt();
        if outside > INCONSISTENT * whole {
            return false;
        }
        for (ci, w) in c.iter_mut().zip(&self.inverse) {
            *ci *= w;
        }
        let y = &self.v * c;
        for ((xi, yi), s) in x.iter_mut().zip(y.iter()).zip(&self.col_scale) {
            *xi = yi * s;
        }
        x.iter().all(|v| v.is_finite())
    }
}

/// 1/v for a scale factor; 1 for an empty row or column (left as it is).
fn reciprocal(v: f64) -> f64 {
    if v > 0.0 && v.is_finite() {
        1.0 / v
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two stuck elements holding one body: τ₁ + τ₂ = T, and the body's
    /// equation m·a = 0 (a = 0). The minimum-norm split is T/2 each.
    #[test]
    fn parallel_holding_torques_share_the_load_evenly() {
        let a = DMatrix::from_row_slice(3, 3, &[1.0, 1.0, 0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
        let f = MinNorm::new(a.clone()).expect("small");
        assert_eq!(f.deficiency(), 1);
        let b = [3.0, 0.0, 6.0];
        let mut x = [0.0; 3];
        assert!(f.solve(&b, &mut x));
        assert!((x[0] - 1.5).abs() < 1e-12 && (x[1] - 1.5).abs() < 1e-12 && x[2].abs() < 1e-12, "{x:?}");
        // The residual of the solution vanishes: the system is consistent.
        let r = &a * DVector::from_column_slice(&x) - DVector::from_column_slice(&b);
        assert!(r.amax() < 1e-12);
    }

    /// Taking away the null-space part turns any solution into the one of
    /// least norm, whichever it was: (3, 0, 0), (0, 3, 0) and (−7, 10, 0)
    /// all solve the parallel holding system above, and all become
    /// (1.5, 1.5, 0); a step that was already there is kept.
    #[test]
    fn the_null_component_leads_any_solution_to_the_least_norm_one() {
        let a = DMatrix::from_row_slice(3, 3, &[1.0, 1.0, 0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
        let f = MinNorm::new(a).expect("small");
        for start in [[3.0, 0.0, 0.0], [0.0, 3.0, 0.0], [-7.0, 10.0, 0.0]] {
            let mut step = [0.0, 0.0, 0.25];
            f.add_null_component(&start, &mut step);
            let x: Vec<f64> = start.iter().zip(&step).map(|(x, d)| x - d).collect();
            assert!((x[0] - 1.5).abs() < 1e-12 && (x[1] - 1.5).abs() < 1e-12, "{start:?} → {x:?}");
            assert!((x[2] + 0.25).abs() < 1e-12, "the step's own part is kept: {x:?}");
        }
    }

    /// An inconsistent right side has no solution, and `solve` says so
    /// (a consistent one of the same matrix is solved).
    #[test]
    fn an_inconsistent_system_is_refused() {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]);
        let f = MinNorm::new(a.clone()).expect("small");
        let mut x = [0.0; 2];
        assert!(!f.solve(&[1.0, 3.0], &mut x));
        assert!(f.solve(&[2.0, 2.0], &mut x));
        assert!((x[0] - 1.0).abs() < 1e-12 && (x[1] - 1.0).abs() < 1e-12, "{x:?}");
        // A zero matrix: only a zero right side is consistent.
        let zero = MinNorm::new(DMatrix::zeros(1, 1)).expect("small");
        assert!(!zero.solve(&[1.0], &mut x[..1]) && zero.solve(&[0.0], &mut x[..1]));
    }

    /// A regular system is solved exactly, whatever its scaling.
    #[test]
    fn a_regular_badly_scaled_system_is_solved_exactly() {
        let a = DMatrix::from_row_slice(2, 2, &[1e8, 1.0, 0.0, 1e-6]);
        let f = MinNorm::new(a.clone()).expect("small");
        assert_eq!(f.deficiency(), 0);
        let (b, mut x) = ([1e8 + 2.0, 2e-6], [0.0; 2]);
        assert!(f.solve(&b, &mut x));
        assert!((x[0] - 1.0).abs() < 1e-9 && (x[1] - 2.0).abs() < 1e-9, "{x:?}");
    }
}
