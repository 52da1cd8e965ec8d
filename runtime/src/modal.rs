//! The lowest modes of a large model without its dense state-space form:
//! shift-invert Arnoldi on the sparse linearized DAE.
//!
//! In: a [`Linear`] with its [`crate::linear::Pencil`] (`F_x + λ F_x′` on the states,
//! `F_z` on the algebraic unknowns) and how many modes. Out: the modes
//! nearest the shift, as [`crate::linear::modes`] reports them (ω_n, ζ, kind,
//! shape), sorted by ω_n. The dense eigendecomposition of A costs O(n³)
//! (10–20 s at 2,000 states); this costs one sparse LU and a few hundred
//! sparse solves. This layer must not form A: a free mode of the pencil
//! `(J + λE) w = 0` is found from the operator `T = −(J + σE)⁻¹ E`, whose
//! eigenvalues `θ = 1/(λ − σ)` are largest for the λ nearest σ, and whose
//! algebraic (infinite) eigenvalues are θ = 0 and stay out of the way.
//!
//! The Krylov basis grows (with twice-repeated Gram–Schmidt) until the
//! wanted Ritz values have residuals below 1e-10 |θ|, or the basis spans
//! the whole space; there is no restart, so memory is the basis, n × m.

use crate::linear::{classify, Linear, Mode, PencilLu};
use faer::c64;

/// The relative residual at which a Ritz pair is accepted.
const TOLERANCE: f64 = 1e-10;
/// ... and when the basis reached its cap.
const LOOSE_TOLERANCE: f64 = 1e-6;

/// The `count` lowest modes of `lin` (nearest λ = 0), from its sparse
/// pencil. Fewer come back only if the model has fewer, or if the
/// iteration stopped before they converged (its basis is capped at
/// `20·count + 100` vectors).
pub fn lowest_modes(lin: &Linear, count: usize) -> Result<Vec<Mode>, String> {
    modes_near(lin, count, 0.0)
}

/// The `count` modes whose natural frequencies are nearest `near` rad/s
/// (the shift is σ = j·near, so the iteration converges to the modes
/// around it however high it is), sorted by ω_n. `near = 0` gives the
/// lowest modes.
pub fn modes_near(lin: &Linear, count: usize, near: f64) -> Result<Vec<Mode>, String> {
    let ns = lin.states.len();
    if count == 0 || ns == 0 {
        return Ok(Vec::new());
    }
    if !(near.is_finite() && near >= 0.0) {
        return Err(format!("the frequency to look near must be finite and not negative (it is {near})"));
    }
    let lu = PencilLu::new(&lin.pencil).ok_or("the linearized system has no perfect matching: its modes cannot be computed")?;
    let n = lu.size();
    let (sigma, lu) = factor_near(lu, lin, near)?;
    let mut op = Operator { lin, lu };
    // A mode is a pair of eigenvalues (or one, for a first-order state):
    // two per mode, and a pair more so that a pair is not cut in half.
    let want = (2 * count + 2).min(ns);
    let ritz = arnoldi(&mut op, want, n.min(20 * count + 100));
    let (lambdas, vectors): (Vec<c64>, Vec<Vec<c64>>) =
        ritz.into_iter().filter(|(theta, _)| theta.norm() > 0.0).map(|(theta, v)| (sigma + c64::new(1.0, 0.0) / theta, v[..ns].to_vec())).unzip();
    Ok(nearest(classify(lin, &lambdas, &vectors), count, near))
}

/// The `count` modes with ω_n nearest `near`, sorted by ω_n.
pub fn nearest(mut modes: Vec<Mode>, count: usize, near: f64) -> Vec<Mode> {
    modes.sort_by(|a, b| (a.omega_n - near).abs().total_cmp(&(b.omega_n - near).abs()));
    modes.truncate(count);
    modes.sort_by(|a, b| a.omega_n.total_cmp(&b.omega_n));
    modes
}

/// `J + σE` factorized at σ = j·near, or slightly off it when that is
/// singular (a rigid-body mode or an integrator has λ = 0 exactly; an
/// undamped mode at `near` has λ = j·near).
fn factor_near(mut lu: PencilLu, lin: &Linear, near: f64) -> Result<(c64, PencilLu), String> {
    // The shifts off it scale with the pencil's entries, so that they
    // are small against every mode's |λ| but not below rounding.
    let big = lin.pencil.entries.iter().map(|e| e.2.abs().max(e.3.abs())).fold(0.0, f64::max).max(1.0);
    let delta = 1e-6 * big.sqrt().max(near);
    for sigma in [c64::new(0.0, near), c64::new(-delta, near), c64::new(delta, near + delta)] {
        let ones = vec![c64::new(1.0, 0.0); lu.size()];
        let mut probe = vec![c64::new(0.0, 0.0); lu.size()];
        if lu.factor_at(&lin.pencil, sigma) && lu.solve(&ones, &mut probe) {
            return Ok((sigma, lu));
        }
    }
    Err("the linearized system is singular at every shift tried: its modes cannot be computed".into())
}

/// `T = −(J + σE)⁻¹ E`.
struct Operator<'a> {
    lin: &'a Linear,
    lu: PencilLu,
}

impl Operator<'_> {
    /// T v (NaN where the factorization fails to solve).
    fn apply(&mut self, v: &[c64]) -> Vec<c64> {
        let n = self.lu.size();
        let mut b = vec![c64::new(0.0, 0.0); n];
        for &(r, c, _, e) in &self.lin.pencil.entries {
            if e != 0.0 {
                b[r] -= v[c] * e;
            }
        }
        let mut x = vec![c64::new(0.0, 0.0); n];
        if !self.lu.solve(&b, &mut x) {
            x.iter_mut().for_each(|v| *v = c64::new(f64::NAN, 0.0));
        }
        x
    }
}

fn dot(a: &[c64], b: &[c64]) -> c64 {
    a.iter().zip(b).map(|(x, y)| x.conj() * y).sum()
}

fn norm(a: &[c64]) -> f64 {
    a.iter().map(|x| x.norm_sqr()).sum::<f64>().sqrt()
}

/// Arnoldi on `op` until the `want` largest Ritz values have converged (or
/// `max_basis` vectors): returns them with their Ritz vectors.
fn arnoldi(op: &mut Operator, want: usize, max_basis: usize) -> Vec<(c64, Vec<c64>)> {
    let n = op.lu.size();
    // A start vector in T's range: T applied to a fixed, generic vector
    // has no component along the algebraic (infinite) eigenvectors.
    let generic: Vec<c64> = (0..n).map(|i| c64::new(1.0 + 0.5 * ((i as f64) * 0.7548776662).fract(), 0.0)).collect();
    let mut v0 = op.apply(&generic);
    let n0 = norm(&v0);
    if !(n0 > 0.0 && n0.is_finite()) {
        return Vec::new();
    }
    v0.iter_mut().for_each(|x| *x /= n0);
    let mut basis = vec![v0];
    // h[j] is column j of the Hessenberg matrix (length j + 2).
    let mut h: Vec<Vec<c64>> = Vec::new();
    loop {
        let j = basis.len() - 1;
        let mut w = op.apply(&basis[j]);
        let mut col = vec![c64::new(0.0, 0.0); j + 2];
        for _ in 0..2 {
            for (i, b) in basis.iter().enumerate() {
                let c = dot(b, &w);
                col[i] += c;
                w.iter_mut().zip(b).for_each(|(x, y)| *x -= c * y);
            }
        }
        let beta = norm(&w);
        let scale = col.iter().map(|x| x.norm()).fold(beta, f64::max);
        col[j + 1] = c64::new(beta, 0.0);
        h.push(col);
        let m = basis.len();
        let exhausted = beta.is_nan() || beta <= 1e-13 * scale || m >= max_basis || m >= n;
        if exhausted || (m >= want + 10 && m % 10 == 0) {
            let ritz = ritz_pairs(&h, m, want);
            let done = ritz.iter().all(|(theta, _, residual)| *residual <= TOLERANCE * theta.norm());
            if done || exhausted {
                // An invariant subspace (β ≈ 0) is exact. A basis that hit
                // its cap keeps the pairs that are nearly converged: a
                // defective eigenvalue (a free body's double λ = 0)
                // converges only to about √ε.
                let invariant = beta <= 1e-13 * scale;
                let accept = |theta: &c64, residual: f64| invariant || residual <= if done { TOLERANCE } else { LOOSE_TOLERANCE } * theta.norm();
                return ritz.into_iter().filter(|(theta, _, r)| accept(theta, *r)).map(|(theta, s, _)| (theta, combine(&basis, &s))).collect();
            }
        }
        w.iter_mut().for_each(|x| *x /= beta);
        basis.push(w);
    }
}

/// The `want` Ritz values of largest modulus of the m × m Hessenberg
/// matrix, with their coefficient vectors and residual estimates
/// |h(m+1, m)| |s(m)| (s normalized).
fn ritz_pairs(h: &[Vec<c64>], m: usize, want: usize) -> Vec<(c64, Vec<c64>, f64)> {
    let hm = faer::Mat::<c64>::from_fn(m, m, |r, c| if r < h[c].len() { h[c][r] } else { c64::new(0.0, 0.0) });
    let Ok(evd) = hm.eigen() else { return Vec::new() };
    let (u, s) = (evd.U(), evd.S());
    let beta = h[m - 1][m].norm();
    let mut pairs: Vec<(c64, Vec<c64>, f64)> = (0..m)
        .map(|i| {
            let v: Vec<c64> = (0..m).map(|k| u[(k, i)]).collect();
            let nv = norm(&v).max(f64::MIN_POSITIVE);
            (s[i], v.iter().map(|x| x / nv).collect::<Vec<_>>(), beta * (v[m - 1].norm() / nv))
        })
        .collect();
    pairs.sort_by(|a, b| b.0.norm().total_cmp(&a.0.norm()));
    pairs.truncate(want);
    pairs
}

/// `V s`.
fn combine(basis: &[Vec<c64>], s: &[c64]) -> Vec<c64> {
    let mut y = vec![c64::new(0.0, 0.0); basis[0].len()];
    for (b, c) in basis.iter().zip(s) {
        y.iter_mut().zip(b).for_each(|(x, v)| *x += c * v);
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::{self, linearize, linearize_sparse, ModeKind, OperatingPoint};
    use crate::Compiled;

    fn chain(n: usize, damping: f64) -> Compiled {
        Compiled::from_source_with(
            "chain.vib",
            include_str!("../../examples/mass_chain.vib"),
            &vib_compiler::Options { model: None, overrides: vec![format!("N={n}"), format!("damping={damping}")] },
        )
        .expect("compiles")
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
            // scaled to a largest entry of ±1 (which of several nearly
            // equal entries is largest is rounding: compare up to sign).
            let exact = |i: usize| ((2 * j + 1) as f64 * std::f64::consts::PI * i as f64 / (2 * n + 1) as f64).sin();
            let big = (1..=n).map(|i| exact(i).abs()).fold(0.0f64, f64::max);
            let sign = m.shape.iter().enumerate().map(|(i, (_, x))| x * exact(i + 1)).sum::<f64>().signum();
            for (i, (name, x)) in m.shape.iter().enumerate() {
                assert_eq!(name, &format!("m[{}].s", i + 1));
                let e = sign * exact(i + 1) / big;
                assert!((x - e).abs() < 1e-6, "mode {} at mass {}: {x} against {e}", j + 1, i + 1);
            }
        }
    }

    /// Modes far up the spectrum, found by shifting to them: the three
    /// nearest 20 rad/s of the 500-mass chain are ω_j of the closed form
    /// for the three j whose ω_j are nearest 20 rad/s.
    #[test]
    fn modes_near_a_frequency_are_the_closed_forms_nearest_it() {
        let (n, k) = (500usize, 1000.0f64);
        let c = chain(n, 0.5);
        let lin = linearize_sparse(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
        let omega = |j: usize| 2.0 * k.sqrt() * ((2 * j - 1) as f64 * std::f64::consts::PI / (2.0 * (2 * n + 1) as f64)).sin();
        let mut by_distance: Vec<usize> = (1..=n).collect();
        by_distance.sort_by(|a, b| (omega(*a) - 20.0).abs().total_cmp(&(omega(*b) - 20.0).abs()));
        let mut expected: Vec<f64> = by_distance[..3].iter().map(|j| omega(*j)).collect();
        expected.sort_by(f64::total_cmp);
        assert!(expected[0] > 19.0 && expected[2] < 21.0, "{expected:?}");
        let modes = modes_near(&lin, 3, 20.0).expect("modes");
        assert_eq!(modes.len(), 3);
        for (m, w) in modes.iter().zip(&expected) {
            assert!((m.omega_n - w).abs() < 1e-8 * w, "ω = {} against {w}", m.omega_n);
            assert_eq!(m.kind, ModeKind::Oscillatory);
        }
        assert!(modes_near(&lin, 3, -1.0).is_err());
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
            "model Free\n  import Translational.*;\n  Fixed wall;\n  Spring spring(c = 100);\n  Mass a(m = 1, s(start = 0, fixed = true), v(start = 0, fixed = true));\n  Mass b(m = 1);\n  Mass loose(m = 2, s(start = 0, fixed = true), v(start = 0, fixed = true));\nequation\n  connect(wall.flange, spring.flange_a);\n  connect(spring.flange_b, a.flange_a);\n  connect(a.flange_b, b.flange_a);\nend Free;\n",
        )
        .expect("compiles");
        let lin = linearize_sparse(&free.model, &[], &[], OperatingPoint::Start, &free.experiment()).expect("linearizes");
        let modes = lowest_modes(&lin, 2).expect("modes");
        assert_eq!(modes[0].kind, ModeKind::RigidBody, "{modes:?}");
        // a and b move together on the spring: ω = √(100/2).
        assert!((modes[1].omega_n - 50f64.sqrt()).abs() < 1e-8, "{modes:?}");
    }
}
