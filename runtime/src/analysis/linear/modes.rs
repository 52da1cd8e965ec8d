//! The modes of a linear model: eigenvalues and eigenvectors of its A,
//! classified (oscillatory, overdamped, rigid-body, unstable) relative to
//! the spectrum's scale.
//!
//! In: a [`Linear`] with its dense A (or, through [`classify`], the
//! eigenpairs `crate::modal` found). Out: [`Mode`]s sorted by ω_n, shapes on
//! the position states. Must not: factorize the sparse pencil (that is
//! `crate::modal`'s).

use super::*;

/// What kind of motion a mode is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModeKind {
    /// A damped oscillation (a complex pair of eigenvalues).
    Oscillatory,
    /// A real, decaying eigenvalue: over-damped (or first-order) motion.
    Overdamped,
    /// A zero eigenvalue: a free rigid-body motion (or an integrator).
    RigidBody,
    /// A real eigenvalue with a positive real part.
    Unstable,
}

impl ModeKind {
    pub fn name(self) -> &'static str {
        match self {
            ModeKind::Oscillatory => "oscillatory",
            ModeKind::Overdamped => "overdamped",
            ModeKind::RigidBody => "rigid-body",
            ModeKind::Unstable => "unstable",
        }
    }
}

/// One mode of the linear model.
#[derive(Clone, Debug)]
pub struct Mode {
    pub kind: ModeKind,
    /// The eigenvalue λ (the one with Im λ ≥ 0 of a pair).
    pub eigenvalue: c64,
    /// Undamped natural frequency |λ| (rad/s), and in Hz.
    pub omega_n: f64,
    pub freq_hz: f64,
    /// Damped frequency |Im λ| (rad/s).
    pub omega_d: f64,
    /// Damping ratio −Re λ / |λ| (for an oscillatory pair; for two real
    /// eigenvalues of one degree of freedom, from their product and sum).
    pub zeta: Option<f64>,
    /// The eigenvector on the position states (velocities left out),
    /// scaled so that its largest entry is 1 — of entries equal to within
    /// 1e-6 of the largest, the first in state order, so that the sign
    /// does not depend on rounding (the others may read 1 + 1e-6).
    pub shape: Vec<(String, f64)>,
}

/// How close to the largest entry of a mode shape an earlier entry must
/// be to be the one scaled to 1 (relative).
const SHAPE_TIE: f64 = 1e-6;

/// The modes of `lin`, sorted by ω_n.
pub fn modes(lin: &Linear) -> Result<Vec<Mode>, Error> {
    let ns = lin.a.nrows();
    if ns == 0 {
        return Ok(Vec::new());
    }
    let evd = lin.a.eigen().map_err(|e| AnalysisError::Eigen(format!("{e:?}")))?;
    let (u, s) = (evd.U(), evd.S());
    let lambdas: Vec<c64> = (0..ns).map(|i| s[i]).collect();
    let vectors: Vec<Vec<c64>> = (0..ns).map(|i| (0..ns).map(|k| u[(k, i)]).collect()).collect();
    let spectrum = lambdas.iter().map(|l| l.norm()).fold(0.0, f64::max);
    Ok(classify(lin, &lambdas, &vectors, spectrum))
}

/// |λ| below this fraction of the spectrum's scale is a rigid-body mode
/// (λ = 0): a free body's double zero eigenvalue is defective, and comes
/// out of the eigensolver as ±√(ε‖A‖) ≈ 1e-8·|λ_max| or more, real or
/// imaginary; a mode that slow is indistinguishable from rigid motion in
/// double precision anyway.
pub const RIGID_BODY_TOLERANCE: f64 = 1e-6;

/// Modes from eigenvalues and their eigenvectors on the states (all of
/// them, or those nearest a shift), sorted by ω_n. `spectrum` is the
/// spectrum's scale (rad/s: the largest |λ|, or the model's frequency
/// scale), relative to which λ is rigid-body, real or complex.
pub(crate) fn classify(lin: &Linear, lambdas: &[c64], vectors: &[Vec<c64>], spectrum: f64) -> Vec<Mode> {
    let ns = lin.states.len();
    let scale = spectrum;
    // Position states: those that are not the velocity of another state.
    let positions: Vec<usize> = (0..ns).filter(|k| lin.velocity_of[*k].is_none()).collect();
    let shape_of = |i: usize| -> Vec<(String, f64)> {
        let v = &vectors[i];
        let pick: Vec<usize> = if positions.is_empty() { (0..ns).collect() } else { positions.clone() };
        // The first entry within 1e-6 of the largest, not the largest: a
        // symmetric structure's shape has equal entries (a uniform chain's
        // lobes nearly so), and which of them rounding makes largest would
        // set the sign, so that it flipped between solvers and versions.
        let largest = pick.iter().map(|k| v[*k].norm()).fold(0.0f64, f64::max);
        let big = pick.iter().copied().find(|k| v[*k].norm() >= (1.0 - SHAPE_TIE) * largest).unwrap_or(0);
        let r = v[big];
        let rn = r.norm();
        pick.iter().map(|k| (lin.states[*k].clone(), if rn > 0.0 { (v[*k] / r).re } else { 0.0 })).collect()
    };
    let mut out = Vec::new();
    let mut real: Vec<(usize, f64)> = Vec::new();
    let mut rigid: Vec<usize> = Vec::new();
    for (i, l) in lambdas.iter().enumerate() {
        let tol = 1e-9 * scale;
        if l.norm() <= RIGID_BODY_TOLERANCE * scale {
            rigid.push(i);
        } else if l.im.abs() > tol {
            if l.im > 0.0 {
                let wn = l.norm();
                out.push(Mode {
                    kind: ModeKind::Oscillatory,
                    eigenvalue: *l,
                    omega_n: wn,
                    freq_hz: wn / (2.0 * std::f64::consts::PI),
                    omega_d: l.im,
                    zeta: Some(-l.re / wn),
                    shape: shape_of(i),
                });
            }
        } else {
            real.push((i, l.re));
        }
    }
    // Two decaying real eigenvalues whose eigenvectors have the same shape
    // on the positions belong to one over-damped degree of freedom (its
    // displacement and velocity decay together): one mode, with
    // ω_n = √(λ₁λ₂) and ζ = −(λ₁ + λ₂)/(2ω_n). Others stay single.
    let unit = |i: usize| -> Vec<f64> {
        let v: Vec<f64> = shape_of(i).into_iter().map(|(_, x)| x).collect();
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.into_iter().map(|x| if norm > 0.0 { x / norm } else { 0.0 }).collect()
    };
    // (1e-6: eigenvectors from the sparse iteration are that accurate;
    // distinct shapes are far from parallel.)
    let parallel = |i: usize, j: usize| {
        let (u, w) = (unit(i), unit(j));
        u.iter().zip(&w).map(|(x, y)| x * y).sum::<f64>().abs() > 1.0 - 1e-6
    };
    // A free body's position and velocity share the double eigenvalue 0
    // (a defective pair with one shape): one rigid-body mode.
    let mut seen: Vec<usize> = Vec::new();
    for &i in &rigid {
        if seen.iter().any(|&j| parallel(i, j)) {
            continue;
        }
        seen.push(i);
        out.push(Mode {
            kind: ModeKind::RigidBody,
            eigenvalue: c64::new(0.0, 0.0),
            omega_n: 0.0,
            freq_hz: 0.0,
            omega_d: 0.0,
            zeta: None,
            shape: shape_of(i),
        });
    }
    let mut used = vec![false; real.len()];
    for a in 0..real.len() {
        if used[a] {
            continue;
        }
        used[a] = true;
        let (i, l1) = real[a];
        let partner =
            (a + 1..real.len()).find(|b| !used[*b] && l1 < 0.0 && real[*b].1 < 0.0 && parallel(i, real[*b].0));
        match partner {
            Some(b) => {
                used[b] = true;
                let l2 = real[b].1;
                let wn = (l1 * l2).sqrt();
                out.push(Mode {
                    kind: ModeKind::Overdamped,
                    eigenvalue: c64::new(l1.max(l2), 0.0),
                    omega_n: wn,
                    freq_hz: wn / (2.0 * std::f64::consts::PI),
                    omega_d: 0.0,
                    zeta: Some(-(l1 + l2) / (2.0 * wn)),
                    shape: shape_of(i),
                });
            }
            None => {
                let kind = if l1 < 0.0 { ModeKind::Overdamped } else { ModeKind::Unstable };
                out.push(Mode {
                    kind,
                    eigenvalue: c64::new(l1, 0.0),
                    omega_n: l1.abs(),
                    freq_hz: l1.abs() / (2.0 * std::f64::consts::PI),
                    omega_d: 0.0,
                    zeta: None,
                    shape: shape_of(i),
                });
            }
        }
    }
    // −0 prints as "−0": an undamped mode has ζ = 0.
    for m in &mut out {
        if let Some(z) = &mut m.zeta {
            if z.abs() < 1e-12 {
                *z = 0.0;
            }
        }
    }
    out.sort_by(|a, b| a.omega_n.total_cmp(&b.omega_n));
    out
}
