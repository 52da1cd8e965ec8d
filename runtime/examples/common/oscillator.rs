//! Seed Example 1 hand-written for IDA: the residual and Jacobian that the
//! baselines (`baseline.rs`, `baseline_process.rs`) compare vibc with.
//!
//! In: the spring-mass-damper's parameters. Out: a [`DaeProblem`]. Must
//! not: depend on the compiler (the baselines measure what compiling
//! costs).

use vib_runtime::ida::DaeProblem;

/// m x'' + c x' + k x = F0 cos(ω t), as y = [x, v]:
/// F = [v − x', (F0 cos(ω t) − c v − k x)/m − v'].
pub struct Oscillator {
    pub m: f64,
    pub c: f64,
    pub k: f64,
    pub f0: f64,
    pub w: f64,
}

impl DaeProblem for Oscillator {
    fn size(&self) -> usize {
        2
    }
    fn differential(&self) -> Vec<bool> {
        vec![true, true]
    }
    fn residual(&mut self, t: f64, y: &[f64], yp: &[f64], r: &mut [f64]) -> bool {
        r[0] = y[1] - yp[0];
        r[1] = (self.f0 * (self.w * t).cos() - self.c * y[1] - self.k * y[0]) / self.m - yp[1];
        true
    }
    fn jacobian(&mut self, _t: f64, cj: f64, _y: &[f64], _yp: &[f64], out: &mut dyn FnMut(usize, usize, f64)) {
        out(0, 0, -cj);
        out(0, 1, 1.0);
        out(1, 0, -self.k / self.m);
        out(1, 1, -self.c / self.m - cj);
    }
}
