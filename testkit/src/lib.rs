//! Reference problems with known solutions, shared by the tests of every
//! crate (as diffsol keeps its `test_models/`): closed forms derived here
//! by hand from the equations of motion, never from vibc's output. And
//! [`c_source`], the little C reading that two test binaries (the C API's
//! and the tidy test) share.
//!
//! In: a problem's physical parameters. Out: its exact solution as a
//! function of time, and the constants a test compares with (natural
//! frequency, damping ratio, steady-state amplitude and phase).
//!
//! Must not: depend on any vibc crate (an oracle that shares code with the
//! thing it checks is no oracle); be a dependency of anything but tests.

/// A single degree of freedom: `m x'' + c x' + k x = f(t)`, under-damped
/// (ζ < 1), which every reference model here is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SingleDof {
    /// Mass, kg.
    pub m: f64,
    /// Viscous damping, N·s/m.
    pub c: f64,
    /// Stiffness, N/m.
    pub k: f64,
}

/// The seed's Example 1 (`examples/spring_mass_damper.vib`): m = 10 kg,
/// c = 100 N·s/m, k = 1000 N/m.
pub const EXAMPLE1: SingleDof = SingleDof { m: 10.0, c: 100.0, k: 1000.0 };
/// Example 1's force F0 cos ωt: F0 = 100 N.
pub const EXAMPLE1_F0: f64 = 100.0;
/// Example 1's forcing frequency ω = 8.16 rad/s.
pub const EXAMPLE1_OMEGA: f64 = 8.16;
/// Example 1's initial position x(0) = 0.01 m and velocity v(0) = 0.01 m/s.
pub const EXAMPLE1_START: (f64, f64) = (0.01, 0.01);

/// `tests/models/driven.vib`: m = 1 kg, d = 10 N·s/m, c = 100 N/m, driven
/// by its top-level input force (ζ = 0.5).
pub const DRIVEN: SingleDof = SingleDof { m: 1.0, c: 10.0, k: 100.0 };

impl SingleDof {
    /// The undamped natural frequency ω_n = √(k/m).
    pub fn omega_n(&self) -> f64 {
        (self.k / self.m).sqrt()
    }

    /// The damping ratio ζ = c/(2√(km)).
    pub fn zeta(&self) -> f64 {
        self.c / (2.0 * (self.k * self.m).sqrt())
    }

    /// The damped natural frequency ω_d = ω_n√(1 − ζ²).
    pub fn omega_d(&self) -> f64 {
        self.omega_n() * (1.0 - self.zeta().powi(2)).sqrt()
    }

    /// The steady state X cos(ωt − θ) under F0 cos ωt:
    /// X = (F0/m)/√((ω_n² − ω²)² + (2ζω_nω)²), θ = atan2(2ζω_nω, ω_n² − ω²)
    /// (the seed's Eqs. 15–16). Returns (X, θ).
    pub fn steady_state(&self, f0: f64, w: f64) -> (f64, f64) {
        let (wn, zeta) = (self.omega_n(), self.zeta());
        let amp = (f0 / self.m) / ((wn * wn - w * w).powi(2) + (2.0 * zeta * wn * w).powi(2)).sqrt();
        (amp, (2.0 * zeta * wn * w).atan2(wn * wn - w * w))
    }

    /// The total response to F0 cos ωt from x(0) = x0, x'(0) = v0: the
    /// decaying homogeneous part e^(−ζω_n t)(C1 cos ω_d t + C2 sin ω_d t)
    /// plus the steady state, with C1, C2 from the initial values (the
    /// seed's Eq. 14 with Eqs. 15–18).
    pub fn harmonic_response(&self, f0: f64, w: f64, x0: f64, v0: f64) -> impl Fn(f64) -> f64 {
        let (wn, zeta, wd) = (self.omega_n(), self.zeta(), self.omega_d());
        let (amp, theta) = self.steady_state(f0, w);
        let c1 = x0 - amp * theta.cos();
        let c2 = (v0 + zeta * wn * c1 - amp * w * theta.sin()) / wd;
        move |t: f64| (-zeta * wn * t).exp() * (c1 * (wd * t).cos() + c2 * (wd * t).sin()) + amp * (w * t - theta).cos()
    }

    /// The response to a force step of `force` at t = 0 from rest:
    /// (F/k)(1 − e^(−ζω_n t)(cos ω_d t + ζ/√(1 − ζ²) sin ω_d t)), and 0
    /// for t ≤ 0, so that responses to steps at other times superpose.
    pub fn step_response(&self, force: f64) -> impl Fn(f64) -> f64 {
        let (wn, zeta, wd, k) = (self.omega_n(), self.zeta(), self.omega_d(), self.k);
        move |t: f64| {
            if t <= 0.0 {
                0.0
            } else {
                force / k
                    * (1.0
                        - (-zeta * wn * t).exp()
                            * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin()))
            }
        }
    }
}

/// Example 1's total response from its own initial values.
pub fn example1() -> impl Fn(f64) -> f64 {
    let (x0, v0) = EXAMPLE1_START;
    EXAMPLE1.harmonic_response(EXAMPLE1_F0, EXAMPLE1_OMEGA, x0, v0)
}

/// Reading C source as text, for tests that check a header or a C file.
pub mod c_source {
    /// C source without its comments (`/* … */` becomes a space, `// …`
    /// ends at the line's end).
    pub fn without_comments(source: &str) -> String {
        let mut out = String::new();
        let mut rest = source;
        while !rest.is_empty() {
            if let Some(after) = rest.strip_prefix("/*") {
                rest = after.split_once("*/").map_or("", |(_, r)| r);
                out.push(' ');
            } else if let Some(after) = rest.strip_prefix("//") {
                rest = after.split_once('\n').map_or("", |(_, r)| r);
                out.push('\n');
            } else {
                let c = rest.chars().next().unwrap_or(' ');
                out.push(c);
                rest = &rest[c.len_utf8()..];
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The residual of m x'' + c x' + k x − f(t) by central differences,
    /// relative to the force scale.
    fn residual(p: SingleDof, x: &dyn Fn(f64) -> f64, f: &dyn Fn(f64) -> f64, t: f64) -> f64 {
        let h = 1e-4;
        let (xm, x0, xp) = (x(t - h), x(t), x(t + h));
        let (v, a) = ((xp - xm) / (2.0 * h), (xp - 2.0 * x0 + xm) / (h * h));
        p.m * a + p.c * v + p.k * x0 - f(t)
    }

    #[test]
    fn the_harmonic_response_solves_the_equation_and_starts_where_asked() {
        for (p, f0, w, x0, v0) in [(EXAMPLE1, EXAMPLE1_F0, EXAMPLE1_OMEGA, 0.01, 0.01), (DRIVEN, 3.0, 2.0, -0.2, 1.5)] {
            let x = p.harmonic_response(f0, w, x0, v0);
            let force = |t: f64| f0 * (w * t).cos();
            for k in 1..200 {
                let t = 0.013 * k as f64;
                assert!(residual(p, &x, &force, t).abs() < 1e-4 * f0, "t = {t}");
            }
            let h = 1e-6;
            assert!((x(0.0) - x0).abs() < 1e-12);
            assert!(((x(h) - x(-h)) / (2.0 * h) - v0).abs() < 1e-6);
        }
    }

    #[test]
    fn the_step_response_solves_the_equation_from_rest_and_settles_at_f_over_k() {
        let x = DRIVEN.step_response(2.0);
        let force = |_: f64| 2.0;
        for k in 1..200 {
            let t = 0.011 * k as f64;
            assert!(residual(DRIVEN, &x, &force, t).abs() < 1e-4, "t = {t}");
        }
        assert_eq!(x(0.0), 0.0);
        assert!(x(1e-4).abs() < 1e-7, "starts at rest");
        assert!((x(50.0) - 2.0 / DRIVEN.k).abs() < 1e-12, "settles at F/k");
    }

    #[test]
    fn c_comments_are_removed_and_code_kept() {
        let c = "int a; /* f(x); */ int b(void); // g(y);\nint c;";
        assert_eq!(c_source::without_comments(c), "int a;   int b(void); \nint c;");
    }

    #[test]
    fn example1_constants_are_the_seeds() {
        // ω_n = 10 rad/s, ζ = 0.5 (the seed's Example 1).
        assert!((EXAMPLE1.omega_n() - 10.0).abs() < 1e-12);
        assert!((EXAMPLE1.zeta() - 0.5).abs() < 1e-12);
        assert!((DRIVEN.zeta() - 0.5).abs() < 1e-12);
    }
}
