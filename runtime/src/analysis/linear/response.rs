//! Frequency response: G(jω) of one input and one output, from the dense
//! state space or, above 64 states, the sparse pencil factorized per
//! frequency; its peaks and unwrapped phase, and frequency grids.
//!
//! In: a [`Linear`]. Out: G(jω) values, [`Peak`]s. Must not: linearize
//! (the [`Linear`] is given).

use super::*;

/// G(jω) for input `i` and output `o`: `C (jωI − A)⁻¹ B + D` (plus
/// `Σ_k P_k (jω)^k` where the output depends on the input's derivatives,
/// [`Linear::improper`]), prepared once and evaluated at any ω. Up to 64
/// states the dense complex system is solved at each frequency (A, B, C, D
/// of the shifted states when derivatives of the input enter: the same
/// G); above, the sparse linearized DAE itself, where the input's k-th
/// derivative is (jω)^k·u,
/// (`Pencil`) is factorized at each frequency, with its rows permuted by
/// the BLT matching and a fill-reducing order computed once — the cost per
/// frequency grows with the model's non-zeros, not with n³.
pub struct Response<'a> {
    lin: &'a Linear,
    i: usize,
    o: usize,
    pub(super) sparse: Option<std::cell::RefCell<PencilLu>>,
}

impl<'a> Response<'a> {
    pub fn new(lin: &'a Linear, i: usize, o: usize) -> Response<'a> {
        let dense = lin.a.nrows() == lin.states.len();
        let sparse = if lin.states.len() > 64 || !dense {
            PencilLu::new(&lin.pencil).map(std::cell::RefCell::new)
        } else {
            None
        };
        Response { lin, i, o, sparse }
    }

    /// G(jω) (NaN if it cannot be computed there).
    pub fn at(&self, w: f64) -> c64 {
        let lin = self.lin;
        if let Some(lu) = &self.sparse {
            if let Some(g) = sparse_at(&mut lu.borrow_mut(), &lin.pencil, self.i, self.o, w) {
                return g;
            }
        }
        let ns = lin.a.nrows();
        if ns != lin.states.len() || lin.d.nrows() <= self.o || lin.d.ncols() <= self.i {
            return c64::new(f64::NAN, f64::NAN);
        }
        // D plus the improper part Σ_k P_k (jω)^k (zero for a proper output).
        let jw = c64::new(0.0, w);
        let d = lin
            .improper
            .iter()
            .zip(1..)
            .fold(c64::new(lin.d[(self.o, self.i)], 0.0), |acc, (p, k)| acc + jw.powi(k) * p[(self.o, self.i)]);
        if ns == 0 {
            return d;
        }
        use faer::linalg::solvers::Solve;
        let m = Mat::<c64>::from_fn(ns, ns, |r, c| c64::new(-lin.a[(r, c)], if r == c { w } else { 0.0 }));
        let b = Mat::<c64>::from_fn(ns, 1, |r, _| c64::new(lin.b[(r, self.i)], 0.0));
        let x = m.partial_piv_lu().solve(&b);
        (0..ns).map(|k| c64::new(lin.c[(self.o, k)], 0.0) * x[(k, 0)]).fold(d, |acc, v| acc + v)
    }
}

/// G(jω) at each of `omegas` (see [`Response`]).
pub fn frequency_response(lin: &Linear, i: usize, o: usize, omegas: &[f64]) -> Vec<c64> {
    let r = Response::new(lin, i, o);
    omegas.iter().map(|w| r.at(*w)).collect()
}

pub(super) fn sparse_at(lu: &mut PencilLu, p: &Pencil, i: usize, o: usize, w: f64) -> Option<c64> {
    if !lu.factor_at(p, c64::new(0.0, w)) {
        return None;
    }
    // An input's k-th derivative is (jω)^k times it.
    let jw = c64::new(0.0, w);
    let mut b = vec![c64::new(0.0, 0.0); lu.size()];
    for &(r, k, v) in &p.inputs[i] {
        b[r] -= jw.powi(k as i32) * v;
    }
    let mut x = vec![c64::new(0.0, 0.0); lu.size()];
    if !lu.solve(&b, &mut x) {
        return None;
    }
    let (g_cols, g_u) = &p.outputs[o];
    let mut y = g_u[i].iter().fold(c64::new(0.0, 0.0), |acc, &(k, g)| acc + jw.powi(k as i32) * g);
    for &(c, g, gp) in g_cols {
        y += x[c] * c64::new(g, w * gp);
    }
    y.re.is_finite().then_some(y)
}

/// The pencil `F_x + s F_x′ | F_z` factorized at a complex `s`
/// ([`SparseFactor`]: rows in the BLT matching's order, columns in a
/// fill-reducing order found at the first factorization and kept, since
/// the pattern does not depend on `s`).
pub(crate) struct PencilLu {
    factor: SparseFactor<c64>,
}

impl PencilLu {
    /// `None` if the pencil has no perfect matching to order its rows by.
    pub(crate) fn new(p: &Pencil) -> Option<PencilLu> {
        let n = p.matching.len();
        let mut seen = vec![false; n];
        if n == 0 || !p.matching.iter().all(|&c| c < n && !std::mem::replace(&mut seen[c], true)) {
            return None;
        }
        Some(PencilLu { factor: SparseFactor::new(n, Some(p.matching.clone())) })
    }

    /// The pencil's size (states and algebraic unknowns).
    pub(crate) fn size(&self) -> usize {
        self.factor.size()
    }

    /// Factorizes `F_x + s F_x′ | F_z`; false if it is singular there.
    pub(crate) fn factor_at(&mut self, p: &Pencil, s: c64) -> bool {
        self.factor
            .factorize(|add| {
                for &(r, c, a, b) in &p.entries {
                    add(r, c, c64::new(a, 0.0) + s * b);
                }
            })
            .is_ok()
    }

    /// Solves with the last factorization: `b` by row (residual), `x` by
    /// column (states, then algebraic unknowns); false if not finite.
    pub(crate) fn solve(&mut self, b: &[c64], x: &mut [c64]) -> bool {
        self.factor.solve(b, x)
    }
}

/// A peak of |G(jω)|.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Peak {
    pub omega: f64,
    pub magnitude: f64,
    pub phase: f64,
}

/// The local maxima of |G| on the grid, each refined between its
/// neighbours to where the slope of |G|² vanishes (about 1e-11 relative in
/// ω); largest first. End points are not peaks.
pub fn peaks(lin: &Linear, i: usize, o: usize, omegas: &[f64], g: &[c64]) -> Vec<Peak> {
    let response = Response::new(lin, i, o);
    let mag: Vec<f64> = g.iter().map(|z| z.norm()).collect();
    let unwrapped = unwrapped_phase(g);
    let mut out = Vec::new();
    for k in 1..mag.len().saturating_sub(1) {
        if mag[k] > mag[k - 1] && mag[k] >= mag[k + 1] {
            // The root of d|G|²/dω (central differences, h = 1e-5 ω) by
            // bisection between the neighbours: where |G| is flat at its top,
            // its slope still has a clear sign, so ω comes out to ~1e-11
            // relative rather than the √ε of maximizing |G| itself.
            let slope = |w: f64| {
                let h = 1e-5 * w.abs().max(1e-300);
                response.at(w + h).norm_sqr() - response.at(w - h).norm_sqr()
            };
            let (mut a, mut b) = (omegas[k - 1], omegas[k + 1]);
            for _ in 0..200 {
                let m = 0.5 * (a + b);
                if (b - a) <= 1e-13 * m.abs() || m == a || m == b {
                    break;
                }
                if slope(m) > 0.0 {
                    a = m;
                } else {
                    b = m;
                }
            }
            let w = 0.5 * (a + b);
            let z = response.at(w);
            // The phase continued from the nearest grid point.
            let phase = unwrap_near(z.arg(), unwrapped[k]);
            out.push(Peak { omega: w, magnitude: z.norm(), phase });
        }
    }
    out.sort_by(|a, b| b.magnitude.total_cmp(&a.magnitude));
    out
}

/// The phase of each point, unwrapped along the curve (no jumps of 2π),
/// starting in (−π, π].
pub fn unwrapped_phase(g: &[c64]) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::with_capacity(g.len());
    for z in g {
        let p = z.arg();
        out.push(match out.last() {
            Some(prev) => unwrap_near(p, *prev),
            None => p,
        });
    }
    out
}

fn unwrap_near(p: f64, near: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    p + two_pi * ((near - p) / two_pi).round()
}

/// `points` frequencies from `from` to `to`, logarithmically spaced (or
/// linearly).
pub fn grid(from: f64, to: f64, points: usize, log: bool) -> Vec<f64> {
    let n = points.max(2);
    (0..n)
        .map(|k| {
            let f = k as f64 / (n - 1) as f64;
            if log {
                (from.ln() + f * (to.ln() - from.ln())).exp()
            } else {
                from + f * (to - from)
            }
        })
        .collect()
}
