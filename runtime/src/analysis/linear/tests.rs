//! The linear analyses' tests.
//!
//! In: the example models and small models written here. Out: state
//! spaces, modes and frequency responses checked against closed forms
//! derived in each test. Must not: take expected values from the code
//! under test.

use super::response::sparse_at;
use super::*;
use crate::Compiled;
use std::borrow::Cow;

fn example1() -> Compiled {
    Compiled::from_source("smd.vib", include_str!("../../../../examples/spring_mass_damper.vib")).expect("compiles")
}

/// m x'' + c x' + k x = f with m = 10, c = 100, k = 1000, cut at the
/// force input: A = [[0, 1], [−k/m, −c/m]], B = [0, 1/m], C = [1, 0].
#[test]
fn example1_linearizes_to_the_textbook_state_space() {
    let c = example1();
    let lin = linearize(
        &c.model,
        &["force.f".into()],
        &["mass.s".into(), "mass.v".into(), "springDamper.f".into(), "mass.a".into()],
        OperatingPoint::Start,
        &c.experiment(),
    )
    .expect("linearizes");
    assert_eq!(lin.states, ["mass.s", "mass.v"]);
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12 * (1.0 + b.abs());
    let a = [[0.0, 1.0], [-100.0, -10.0]];
    for (i, row) in a.iter().enumerate() {
        for (j, aij) in row.iter().enumerate() {
            assert!(close(lin.a[(i, j)], *aij), "A[{i}][{j}] = {}", lin.a[(i, j)]);
        }
    }
    assert!(close(lin.b[(0, 0)], 0.0) && close(lin.b[(1, 0)], 0.1));
    // Zeros are +0.0 (a solve makes −0.0 of them, which would print `-0`).
    assert!(lin.a[(0, 0)].to_bits() == 0 && lin.b[(0, 0)].to_bits() == 0 && lin.c[(0, 1)].to_bits() == 0);
    assert!(close(lin.c[(0, 0)], 1.0) && close(lin.c[(0, 1)], 0.0) && close(lin.c[(1, 1)], 1.0));
    // The spring-damper force k s + c v is an observed variable.
    assert!(close(lin.c[(2, 0)], 1000.0) && close(lin.c[(2, 1)], 100.0) && close(lin.d[(2, 0)], 0.0));
    // The acceleration a = (f − k s − c v)/m is an unknown of the DAE (the
    // derivative of a state): C and D read it from W's row of der(v).
    assert!(close(lin.c[(3, 0)], -100.0) && close(lin.c[(3, 1)], -10.0) && close(lin.d[(3, 0)], 0.1));
    assert_eq!(lin.point, [0.01, 0.01], "the fixed start values");
    let modes = modes(&lin).expect("modes");
    assert_eq!(modes.len(), 1);
    assert!(close(modes[0].omega_n, 10.0) && close(modes[0].zeta.unwrap(), 0.5), "{:?}", modes[0]);
    assert!(close(modes[0].omega_d, 10.0 * 0.75f64.sqrt()));
    assert_eq!(modes[0].shape, [("mass.s".to_string(), 1.0)]);
    // At a time of a simulation: the state there (the closed form), the
    // same A (the model is linear).
    let at1 = linearize(&c.model, &["force.f".into()], &["mass.s".into()], OperatingPoint::Time(1.0), &c.experiment())
        .expect("linearizes");
    assert_eq!(at1.time, 1.0);
    assert!((at1.point[0] - crate::tests::example1_closed_form()(1.0)).abs() < 2e-5, "{:?}", at1.point);
    assert!(close(at1.a[(1, 0)], -100.0) && close(at1.a[(1, 1)], -10.0));
    // A parameter as input: ∂v′/∂k = −s/m at the start point s = 0.01;
    // the spring force k s + c v changes by s per unit k.
    let lin = linearize(
        &c.model,
        &["springDamper.c".into()],
        &["springDamper.f".into()],
        OperatingPoint::Start,
        &c.experiment(),
    )
    .expect("linearizes");
    assert!(close(lin.b[(0, 0)], 0.0) && close(lin.b[(1, 0)], -0.01 / 10.0), "B = {:?}", lin.b);
    assert!(close(lin.d[(0, 0)], 0.01), "D = {:?}", lin.d);
}

/// W = F_w⁻¹ R, from the sparse LU: against Cramer's rule on a 2 × 2
/// system, only on the rows asked for; a singular F_w is refused (the
/// factorization's least-norm solution, which a simulation of stuck
/// friction takes, is no linearization).
#[test]
fn w_is_solved_by_column_and_a_singular_system_refused() {
    // F_w = [[2, 1], [1, 3]] (det 5), R = [[1, 0], [0, 1]] with one
    // extra column [4, −2]: W = F_w⁻¹ R.
    let fw = [(0, 0, 2.0), (0, 1, 1.0), (1, 0, 1.0), (1, 1, 3.0)];
    let rhs = vec![vec![(0, 1.0)], vec![(1, 1.0)], vec![(0, 4.0), (1, -2.0)]];
    let inverse = [[3.0 / 5.0, -1.0 / 5.0], [-1.0 / 5.0, 2.0 / 5.0]];
    let w = super::linearize::solve_columns(2, &fw, vec![0, 1], &rhs, &[1, 0]).expect("regular");
    assert_eq!((w.nrows(), w.ncols()), (2, 3));
    for (k, row) in [1, 0].into_iter().enumerate() {
        let exact = [inverse[row][0], inverse[row][1], 4.0 * inverse[row][0] - 2.0 * inverse[row][1]];
        for (col, x) in exact.into_iter().enumerate() {
            assert!((w[(k, col)] - x).abs() < 1e-15, "W[{row}][{col}] = {} against {x}", w[(k, col)]);
        }
    }
    // Singular, with right-hand sides outside its range and (the one a
    // least-norm solver would answer) inside it.
    let singular = [(0, 0, 1.0), (0, 1, 2.0), (1, 0, 2.0), (1, 1, 4.0)];
    for rhs in [rhs, vec![vec![(0, 1.0), (1, 2.0)]]] {
        let refused = super::linearize::solve_columns(2, &singular, vec![0, 1], &rhs, &[0, 1]);
        assert_eq!(refused.unwrap_err(), AnalysisError::Singular, "{rhs:?}");
    }
}

/// The seed's Eq. 19 and phase: X·k/F0 = 1/√((1−r²)² + (2ζr)²) and
/// θ = atan2(2ζr, 1 − r²) (the response lags by θ), at many r for
/// several ζ; the peak at r = √(1 − 2ζ²) for ζ < 1/√2 and none above.
#[test]
fn sdof_frequency_response_follows_the_seed_formulas() {
    let c = example1();
    let d = c.parameter("springDamper.d").expect("settable");
    let (k, m) = (1000.0f64, 10.0f64);
    let wn = (k / m).sqrt();
    for zeta in [0.05, 0.2, 0.5, 0.7, 0.8, 1.5] {
        let mut exp = c.experiment();
        exp.parameters = vec![(d, 2.0 * zeta * (k * m).sqrt())];
        let lin = linearize(&c.model, &["force.f".into()], &["mass.s".into()], OperatingPoint::Start, &exp)
            .expect("linearizes");
        let omegas = grid(0.05 * wn, 5.0 * wn, 400, true);
        let g = frequency_response(&lin, 0, 0, &omegas);
        let phase = unwrapped_phase(&g);
        for (j, w) in omegas.iter().enumerate() {
            let r = w / wn;
            let normalized = 1.0 / ((1.0 - r * r).powi(2) + (2.0 * zeta * r).powi(2)).sqrt();
            assert!((g[j].norm() * k - normalized).abs() < 1e-9 * normalized, "ζ = {zeta}, r = {r}");
            let theta = (2.0 * zeta * r).atan2(1.0 - r * r);
            assert!((phase[j] + theta).abs() < 1e-9, "ζ = {zeta}, r = {r}: phase {} against −{theta}", phase[j]);
        }
        assert!(phase[0] > -0.2, "from near 0");
        if zeta <= 0.5 {
            assert!(*phase.last().unwrap() < -2.9, "to near −π");
        }
        let p = peaks(&lin, 0, 0, &omegas, &g);
        if zeta < 1.0 / 2f64.sqrt() {
            assert_eq!(p.len(), 1, "ζ = {zeta}");
            let r_peak = (1.0 - 2.0 * zeta * zeta).sqrt();
            assert!(
                (p[0].omega / wn - r_peak).abs() < 1e-9,
                "ζ = {zeta}: peak at r = {} against {r_peak}",
                p[0].omega / wn
            );
            let top = 1.0 / (2.0 * zeta * (1.0 - zeta * zeta).sqrt());
            assert!((p[0].magnitude * k - top).abs() < 1e-9 * top);
        } else {
            assert!(p.is_empty(), "ζ = {zeta}: no resonance peak, found {p:?}");
        }
    }
}

/// A chain of masses m_i joined to a wall and to each other by springs
/// k_i and dampers d_i = β k_i (so C = β K): the natural frequencies
/// and mode shapes are those of K v = ω² M v, solved here by nalgebra,
/// and the damping ratios ζ_i = β ω_i / 2.
#[test]
fn chains_match_the_analytic_eigenproblem() {
    let cases: [(Vec<f64>, Vec<f64>); 2] =
        [(vec![1.0, 2.0], vec![100.0, 50.0]), (vec![1.0, 1.5, 0.5], vec![200.0, 80.0, 120.0])];
    for (masses, springs) in cases {
        let beta = 0.002;
        let n = masses.len();
        let mut src = String::from("model Chain\n  import Translational.*;\n  Fixed wall;\n");
        for i in 0..n {
            src +=
                &format!("  Mass m{i}(m = {}, s(start = 0, fixed = true), v(start = 0, fixed = true));\n", masses[i]);
            src += &format!("  SpringDamper k{i}(c = {}, d = {});\n", springs[i], beta * springs[i]);
        }
        src += "equation\n  connect(wall.flange, k0.flange_a);\n";
        for i in 0..n {
            src += &format!("  connect(k{i}.flange_b, m{i}.flange_a);\n");
            if i + 1 < n {
                src += &format!("  connect(m{i}.flange_b, k{}.flange_a);\n", i + 1);
            }
        }
        src += "end Chain;\n";
        let c = Compiled::from_source("chain.vib", &src).expect("compiles");
        let lin = linearize(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
        let found = modes(&lin).expect("modes");
        assert_eq!(found.len(), n);
        // K (springs k_i from mass i−1 to mass i), M; M^(−1/2) K M^(−1/2).
        let mut kmat = nalgebra::DMatrix::<f64>::zeros(n, n);
        for i in 0..n {
            kmat[(i, i)] += springs[i];
            if i + 1 < n {
                kmat[(i, i)] += springs[i + 1];
                kmat[(i, i + 1)] -= springs[i + 1];
                kmat[(i + 1, i)] -= springs[i + 1];
            }
        }
        let mh = nalgebra::DMatrix::from_fn(n, n, |i, j| if i == j { 1.0 / masses[i].sqrt() } else { 0.0 });
        let eig = (&mh * &kmat * &mh).symmetric_eigen();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|a, b| eig.eigenvalues[*a].total_cmp(&eig.eigenvalues[*b]));
        for (mode, &e) in found.iter().zip(&order) {
            let w = eig.eigenvalues[e].sqrt();
            assert!((mode.omega_n - w).abs() < 1e-8 * w, "ω = {} against {w}", mode.omega_n);
            assert!(
                (mode.zeta.unwrap() - beta * w / 2.0).abs() < 1e-9,
                "ζ = {:?} against {}",
                mode.zeta,
                beta * w / 2.0
            );
            // The mode shape v = M^(−1/2) u, scaled like vibc's (largest entry 1).
            let v: Vec<f64> = (0..n).map(|i| eig.eigenvectors[(i, e)] / masses[i].sqrt()).collect();
            let big = (0..n).max_by(|a, b| v[*a].abs().total_cmp(&v[*b].abs())).unwrap();
            for i in 0..n {
                let (name, x) = &mode.shape[i];
                assert_eq!(name, &format!("m{i}.s"));
                assert!((x - v[i] / v[big]).abs() < 1e-6, "shape {i}: {x} against {}", v[i] / v[big]);
            }
        }
    }
}

/// A mass on a spring under a constant force: the steady operating
/// point is the static deflection F/k; a free mass is a rigid-body mode.
#[test]
fn steady_operating_points_and_rigid_body_modes() {
    let src = r#"model Hang
  import Translational.*;
  Fixed wall;
  Spring spring(c = 200);
  Mass mass(m = 2, s(start = 0, fixed = true), v(start = 0, fixed = true));
  ConstantForce load(f_constant = 30);
equation
  connect(wall.flange, spring.flange_a);
  connect(spring.flange_b, mass.flange_a);
  connect(mass.flange_b, load.flange);
end Hang;
"#;
    let c = Compiled::from_source("hang.vib", src).expect("compiles");
    let lin =
        linearize(&c.model, &[], &["mass.s".into()], OperatingPoint::Steady, &c.experiment()).expect("linearizes");
    assert!((lin.point[0] - 30.0 / 200.0).abs() < 1e-12, "static deflection F/k: {:?}", lin.point);
    let m = modes(&lin).unwrap();
    assert!((m[0].omega_n - 10.0).abs() < 1e-10 && m[0].zeta.unwrap().abs() < 1e-12);
    let free = r#"model Free
  import Translational.*;
  Mass mass(m = 2, s(start = 0, fixed = true), v(start = 0, fixed = true));
  Force push;
  Blocks.Constant none(k = 1);
equation
  connect(mass.flange_b, push.flange);
  connect(none.y, push.f);
end Free;
"#;
    let c = Compiled::from_source("free.vib", free).expect("compiles");
    let lin = linearize(&c.model, &["push.f".into()], &["mass.s".into()], OperatingPoint::Start, &c.experiment())
        .expect("linearizes");
    let m = modes(&lin).unwrap();
    assert_eq!(m.len(), 1, "one free body, one rigid-body mode (a double, defective zero): {m:?}");
    assert_eq!(m[0].kind, ModeKind::RigidBody);
    // 1/(m (jω)²): |G| = 1/(m ω²), with a defective A (a double zero).
    let g = frequency_response(&lin, 0, 0, &[2.0]);
    assert!((g[0].norm() - 1.0 / (2.0 * 4.0)).abs() < 1e-12);
    // Bad inputs are errors, not panics.
    assert!(linearize(&c.model, &["mass.s".into()], &[], OperatingPoint::Start, &c.experiment())
        .unwrap_err()
        .to_string()
        .contains("neither an input nor a parameter"));
    assert!(linearize(&c.model, &["push.q".into()], &[], OperatingPoint::Start, &c.experiment())
        .unwrap_err()
        .to_string()
        .contains("did you mean"));
    assert!(linearize(&c.model, &[], &[], OperatingPoint::Steady, &c.experiment())
        .unwrap_err()
        .to_string()
        .contains("equilibrium"));
}

/// The seed's Example 2 about its equilibrium (the moment cut, so zero):
/// for small angles I θ'' + d a² θ' + (m g L + c a²) θ = M with the
/// point mass m = 2 kg at L = 0.5 m (I = m L²) and the spring-damper
/// (c = d = 20) at a = 0.25 m, so ω_n = √((m g L + c a²)/I) and
/// ζ = d a² / (2 √((m g L + c a²) I)) — 4.703 rad/s and 0.2658, where
/// the seed writes 0.1329. Example 3's tower: ω_n = √(k/m) with
/// k = 3EI/h³ of the tube and m the moving mass, ζ = 2 % as assumed.
#[test]
fn the_seeds_pendulum_and_tower_modes() {
    let c = Compiled::from_source("p.vib", include_str!("../../../../examples/spring_pendulum.vib")).expect("compiles");
    // The equilibrium of the undriven pendulum: the drive's amplitude 0.
    let mut undriven = c.experiment();
    undriven.parameters = vec![(c.parameter("source.amplitude").unwrap(), 0.0)];
    let lin = linearize(&c.model, &["moment.tau".into()], &["revolute.phi".into()], OperatingPoint::Steady, &undriven)
        .expect("linearizes");
    assert!(lin.point[0].abs() < 1e-12, "hanging straight down: {:?}", lin.point);
    let (m, g, l, a, k, d) = (2.0f64, 9.81f64, 0.5f64, 0.25f64, 20.0f64, 20.0f64);
    let (inertia, stiffness, damping) = (m * l * l, m * g * l + k * a * a, d * a * a);
    let wn = (stiffness / inertia).sqrt();
    let zeta = damping / (2.0 * (stiffness * inertia).sqrt());
    let found = modes(&lin).unwrap();
    assert_eq!(found.len(), 1);
    assert!((found[0].omega_n - wn).abs() < 1e-9 * wn, "{} against {wn}", found[0].omega_n);
    assert!((found[0].zeta.unwrap() - zeta).abs() < 1e-9, "{:?} against {zeta}", found[0].zeta);
    assert!((zeta - 0.2658).abs() < 1e-4 && (wn - 4.7032).abs() < 1e-4);
    // The resonance of the angle's steady-state amplitude, at ω_n √(1 − 2ζ²).
    let omegas = grid(1.0, 10.0, 200, true);
    let gain = frequency_response(&lin, 0, 0, &omegas);
    let p = peaks(&lin, 0, 0, &omegas, &gain);
    assert!((p[0].omega - wn * (1.0 - 2.0 * zeta * zeta).sqrt()).abs() < 1e-6, "{:?}", p[0]);

    let c = Compiled::from_source("t.vib", include_str!("../../../../examples/wind_turbine.vib")).expect("compiles");
    let lin = linearize(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
    let (h, d_o, d_i, e, rho) = (10.0f64, 0.2f64, 0.15f64, 2e11f64, 7800.0f64);
    let area_moment = std::f64::consts::PI / 64.0 * (d_o.powi(4) - d_i.powi(4));
    let k_tip = 3.0 * e * area_moment / h.powi(3);
    let m_tower = rho * h * std::f64::consts::PI * (d_o * d_o - d_i * d_i) / 4.0;
    let moving = m_tower / 3.0 + 500.0 + 10.0 + 10.0 + 9.9;
    let tower = modes(&lin).unwrap().into_iter().find(|m| m.kind == ModeKind::Oscillatory).expect("the tower mode");
    assert!(
        (tower.omega_n - (k_tip / moving).sqrt()).abs() < 1e-9 * tower.omega_n,
        "{} against {}",
        tower.omega_n,
        (k_tip / moving).sqrt()
    );
    assert!((tower.zeta.unwrap() - 0.02).abs() < 1e-9);
    assert_eq!(tower.shape[0], ("tower.s".to_string(), 1.0));
}

/// Small drives: the nonlinear pendulum's simulated steady-state
/// amplitude follows the linear |G(jω)| (within 1 %), and the largest
/// lies at the grid frequency nearest the linear resonance peak.
#[test]
fn the_pendulums_simulated_resonance_agrees_with_the_linear_peak() {
    let c = Compiled::from_source("p.vib", include_str!("../../../../examples/spring_pendulum.vib")).expect("compiles");
    let mut undriven = c.experiment();
    undriven.parameters = vec![(c.parameter("source.amplitude").unwrap(), 0.0)];
    let lin = linearize(&c.model, &["moment.tau".into()], &["revolute.phi".into()], OperatingPoint::Steady, &undriven)
        .expect("linearizes");
    let response = Response::new(&lin, 0, 0);
    let omegas = grid(1.0, 10.0, 200, true);
    let linear_peak = peaks(&lin, 0, 0, &omegas, &frequency_response(&lin, 0, 0, &omegas))[0].omega;
    let (f, amplitude) = (c.parameter("source.f").unwrap(), c.parameter("source.amplitude").unwrap());
    let mut sim = c.simulator();
    let drive = 0.1;
    let mut best = (0.0, 0.0);
    for k in 0..13 {
        let w = 3.8 + 0.1 * k as f64;
        let mut exp = c.experiment();
        exp.stop = 14.0;
        exp.interval = 0.002;
        exp.variables = Some(vec!["revolute.phi".into()]);
        exp.parameters = vec![(f, w / (2.0 * std::f64::consts::PI)), (amplitude, drive)];
        let r = sim.run(&exp, &mut |_| {}).expect("simulates");
        let phi = r.column("revolute.phi").unwrap();
        let tail: Vec<f64> = r.times.iter().zip(&phi).filter(|(t, _)| **t >= 8.0).map(|(_, p)| *p).collect();
        let simulated = (tail.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - tail.iter().cloned().fold(f64::INFINITY, f64::min))
            / 2.0;
        let linear = drive * response.at(w).norm();
        assert!((simulated - linear).abs() < 0.01 * linear, "ω = {w}: simulated {simulated}, linear {linear}");
        if simulated > best.1 {
            best = (w, simulated);
        }
    }
    assert!((best.0 - linear_peak).abs() <= 0.05 + 1e-9, "simulated peak at {} rad/s, linear at {linear_peak}", best.0);
}

/// The seed's damping comparison: three independent oscillators with
/// k = 16, m = 1 and ζ = 0.05, 1.5, 5. Each over-damped one is one mode
/// (its two real eigenvalues paired by their common shape) with its ζ;
/// all have ω_n = 4.
#[test]
fn overdamped_degrees_of_freedom_are_one_mode_each() {
    let c =
        Compiled::from_source("d.vib", include_str!("../../../../examples/damping_comparison.vib")).expect("compiles");
    let lin = linearize(&c.model, &[], &[], OperatingPoint::Start, &c.experiment()).expect("linearizes");
    let found = modes(&lin).unwrap();
    assert_eq!(found.len(), 3, "{found:?}");
    let mut zetas: Vec<f64> = found.iter().map(|m| m.zeta.unwrap()).collect();
    zetas.sort_by(f64::total_cmp);
    for (z, expected) in zetas.iter().zip([0.05, 1.5, 5.0]) {
        assert!((z - expected).abs() < 1e-9, "ζ = {z} against {expected}");
    }
    assert!(found.iter().all(|m| (m.omega_n - 4.0).abs() < 1e-9));
    assert_eq!(found.iter().filter(|m| m.kind == ModeKind::Overdamped).count(), 2);
}

/// A chain too large for per-frequency dense solves uses the sparse
/// linearized DAE; it agrees with the direct solve of the state space.
#[test]
fn sparse_and_dense_frequency_responses_agree() {
    let c = Compiled::from_source_with(
        "chain.vib",
        include_str!("../../../../examples/mass_chain.vib"),
        &vib_compiler::Options { model: None, overrides: vec!["N=40".into()], ..Default::default() },
    )
    .expect("compiles");
    let lin = linearize(&c.model, &["pull.f".into()], &["m[40].s".into()], OperatingPoint::Start, &c.experiment())
        .expect("linearizes");
    assert_eq!(lin.a.nrows(), 80);
    let omegas = grid(0.5, 60.0, 50, true);
    let response = Response::new(&lin, 0, 0);
    assert!(response.sparse.is_some(), "the sparse form is used");
    let modal: Vec<c64> = omegas.iter().map(|w| response.at(*w)).collect();
    let mut direct = lin.clone();
    direct.a = lin.a.clone();
    for (k, w) in omegas.iter().enumerate() {
        let small = frequency_response_direct(&direct, 0, 0, *w);
        assert!((modal[k] - small).norm() < 1e-8 * small.norm(), "ω = {w}");
    }
}

fn frequency_response_direct(lin: &Linear, i: usize, o: usize, w: f64) -> c64 {
    use faer::linalg::solvers::Solve;
    let ns = lin.a.nrows();
    let m = Mat::<c64>::from_fn(ns, ns, |r, c| c64::new(-lin.a[(r, c)], if r == c { w } else { 0.0 }));
    let b = Mat::<c64>::from_fn(ns, 1, |r, _| c64::new(lin.b[(r, i)], 0.0));
    let x = m.partial_piv_lu().solve(&b);
    (0..ns).map(|k| c64::new(lin.c[(o, k)], 0.0) * x[(k, 0)]).fold(c64::new(lin.d[(o, i)], 0.0), |a, v| a + v)
}

/// G(jω) from the sparse linearized DAE, whatever the model's size.
fn frequency_response_sparse(lin: &Linear, i: usize, o: usize, w: f64) -> c64 {
    let mut lu = PencilLu::new(&lin.pencil).expect("a matching");
    sparse_at(&mut lu, &lin.pencil, i, o, w).expect("solvable")
}

/// A mass m on a spring-damper (k, c) whose base is moved by a
/// prescribed position y (the damper sees der(y)): the transmissibility
/// X/Y = (k + jcω)/(k − mω² + jcω), |X/Y| = √((1 + (2ζr)²)/((1 − r²)² + (2ζr)²)).
fn base_excited(m: f64, k: f64, c: f64) -> Compiled {
    let src = format!(
        r#"model Base
  import Translational.*;
  Position base;
  SpringDamper mount(c = {k}, d = {c});
  Mass mass(m = {m}, s(start = 0, fixed = true), v(start = 0, fixed = true));
  Blocks.SineSource shaker(amplitude = 0.001, f = 3);
equation
  connect(shaker.y, base.s_ref);
  connect(base.flange, mount.flange_a);
  connect(mount.flange_b, mass.flange_a);
end Base;
"#
    );
    Compiled::from_source("base.vib", &src).expect("compiles")
}

/// The base-excited oscillator's transmissibility, through the
/// frequency response (dense and sparse) and through linearize's
/// A, B, C, D (the states shifted by the input), within 1e-9 relative
/// over 0.1–10 ω_n; the acceleration, which depends on der(y) itself,
/// has no state-space form (an error that says so) but its response
/// −ω² X/Y is exact, and so is the base velocity's, jω.
#[test]
fn base_excitation_through_a_damper_gives_the_transmissibility() {
    let (m, k) = (2.0f64, 800.0f64);
    let wn = (k / m).sqrt();
    for zeta in [0.05, 0.3, 1.2] {
        let c = 2.0 * zeta * (k * m).sqrt();
        let model = base_excited(m, k, c);
        let outputs = ["mass.s".to_string(), "mass.a".to_string(), "base.v".to_string()];
        let lin = linearize_sparse(
            &model.model,
            &["base.s_ref".into()],
            &outputs,
            OperatingPoint::Start,
            &model.experiment(),
        )
        .expect("linearizes");
        assert!(!lin.improper.is_empty(), "the acceleration depends on der(y)");
        let space = linearize(
            &model.model,
            &["base.s_ref".into()],
            &["mass.s".into(), "mass.v".into()],
            OperatingPoint::Start,
            &model.experiment(),
        )
        .expect("a state-space model");
        assert_eq!(space.shift.len(), 1, "x̃ = x − M₁ y");
        let omegas = grid(0.1 * wn, 10.0 * wn, 300, true);
        let g = frequency_response(&lin, 0, 0, &omegas);
        for (j, &w) in omegas.iter().enumerate() {
            let r = w / wn;
            let exact = c64::new(k, c * w) / c64::new(k - m * w * w, c * w);
            let magnitude =
                ((1.0 + (2.0 * zeta * r).powi(2)) / ((1.0 - r * r).powi(2) + (2.0 * zeta * r).powi(2))).sqrt();
            assert!((exact.norm() - magnitude).abs() < 1e-12 * magnitude, "the closed forms agree");
            assert!(
                (g[j].norm() - magnitude).abs() < 1e-9 * magnitude,
                "ζ = {zeta}, r = {r}: |X/Y| = {} against {magnitude}",
                g[j].norm()
            );
            assert!((g[j] - exact).norm() < 1e-9 * magnitude, "ζ = {zeta}, r = {r}: the phase too");
            let sparse = frequency_response_sparse(&lin, 0, 0, w);
            assert!(
                (sparse - exact).norm() < 1e-9 * magnitude,
                "sparse, ζ = {zeta}, r = {r}: {sparse} against {exact}"
            );
            let state_space = frequency_response_direct(&space, 0, 0, w);
            assert!(
                (state_space - exact).norm() < 1e-9 * magnitude,
                "A, B, C, D, ζ = {zeta}, r = {r}: {state_space} against {exact}"
            );
            // The velocity of the mass is jω X.
            let velocity = frequency_response_direct(&space, 0, 1, w);
            assert!((velocity - c64::new(0.0, w) * exact).norm() < 1e-9 * w * magnitude, "v, ζ = {zeta}, r = {r}");
            let acceleration = Response::new(&lin, 0, 1).at(w);
            assert!(
                (acceleration + w * w * exact).norm() < 1e-9 * w * w * magnitude,
                "a, ζ = {zeta}, r = {r}: {acceleration}"
            );
            let sparse_acceleration = frequency_response_sparse(&lin, 0, 1, w);
            assert!(
                (sparse_acceleration + w * w * exact).norm() < 1e-9 * w * w * magnitude,
                "sparse a, ζ = {zeta}, r = {r}"
            );
            let base_velocity = Response::new(&lin, 0, 2).at(w);
            assert!((base_velocity - c64::new(0.0, w)).norm() < 1e-12 * w, "der(y) = jω y: {base_velocity}");
        }
        let refused = linearize(
            &model.model,
            &["base.s_ref".into()],
            &["mass.a".into()],
            OperatingPoint::Start,
            &model.experiment(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            refused.contains("`mass.a` depends directly on the 1st derivative of the input `base.s_ref`")
                && refused.contains("no state-space form"),
            "{refused}"
        );
    }
}

/// A quarter car: sprung mass m_s on the suspension (k_s, c_s) over
/// the unsprung mass m_u, which stands on the tyre (k_t, c_t) on the
/// road's position y. With s = jω,
/// [m_s s² + c_s s + k_s, −(c_s s + k_s); −(c_s s + k_s), m_u s² + (c_s + c_t) s + k_s + k_t] [X_s; X_u] = [0; (c_t s + k_t) Y],
/// solved here by Cramer's rule in complex arithmetic.
#[test]
fn a_quarter_car_on_a_damped_tyre_follows_its_closed_form() {
    let (ms, mu, ks, cs, kt, ct) = (300.0f64, 40.0f64, 2.0e4f64, 1.5e3f64, 1.8e5f64, 250.0f64);
    let src = format!(
        r#"model QuarterCar
  import Translational.*;
  Position road;
  SpringDamper tyre(c = {kt}, d = {ct});
  Mass wheel(m = {mu}, s(start = 0, fixed = true), v(start = 0, fixed = true));
  SpringDamper suspension(c = {ks}, d = {cs});
  Mass body(m = {ms}, s(start = 0, fixed = true), v(start = 0, fixed = true));
  Blocks.SineSource bumps(amplitude = 0.01, f = 1);
equation
  connect(bumps.y, road.s_ref);
  connect(road.flange, tyre.flange_a);
  connect(tyre.flange_b, wheel.flange_a);
  connect(wheel.flange_b, suspension.flange_a);
  connect(suspension.flange_b, body.flange_a);
end QuarterCar;
"#
    );
    let model = Compiled::from_source("quarter.vib", &src).expect("compiles");
    let outputs = ["body.s".to_string(), "wheel.s".to_string()];
    let lin = linearize(&model.model, &["road.s_ref".into()], &outputs, OperatingPoint::Start, &model.experiment())
        .expect("a state-space model");
    assert_eq!(lin.shift.len(), 1);
    let exact = |w: f64| {
        let s = c64::new(0.0, w);
        let a11 = s * s * ms + s * cs + ks;
        let a12 = -(s * cs + ks);
        let a22 = s * s * mu + s * (cs + ct) + ks + kt;
        let f = s * ct + kt;
        let det = a11 * a22 - a12 * a12;
        (-a12 * f / det, a11 * f / det)
    };
    let body_mode = (ks / ms).sqrt();
    let wheel_hop = ((ks + kt) / mu).sqrt();
    for w in grid(0.1 * body_mode, 10.0 * wheel_hop, 400, true) {
        let (xs, xu) = exact(w);
        for (o, x) in [(0usize, xs), (1usize, xu)] {
            let dense = Response::new(&lin, 0, o).at(w);
            let sparse = frequency_response_sparse(&lin, 0, o, w);
            let direct = frequency_response_direct(&lin, 0, o, w);
            for (how, g) in [("freqresp", dense), ("sparse", sparse), ("A, B, C, D", direct)] {
                assert!((g - x).norm() < 1e-9 * x.norm(), "{how}, {} at ω = {w}: {g} against {x}", outputs[o]);
            }
        }
    }
}

/// The seed's pendulum with its drive cut but not switched off: the
/// moment is held at the driver's value at t = 0, 10·cos(0) = 10 N·m, a
/// deflected equilibrium, and a W0501 warning says so; held at 0 by
/// choice, the equilibrium hangs straight down and the resonance is at
/// ω_n √(1 − 2ζ²) of the closed form (see the test above). Given a
/// value without being an analysed input, the moment is cut and held
/// all the same (what `vibc modes --input-value` does).
#[test]
fn the_operating_point_shows_a_frozen_drive_and_takes_a_chosen_value() {
    let c = Compiled::from_source("p.vib", include_str!("../../../../examples/spring_pendulum.vib")).expect("compiles");
    let exp = c.experiment();
    let frozen = linearize(&c.model, &["moment.tau".into()], &["revolute.phi".into()], OperatingPoint::Steady, &exp)
        .expect("linearizes");
    assert_eq!(frozen.held.len(), 1);
    assert_eq!(frozen.held[0].name, "moment.tau");
    assert!((frozen.held[0].value - 10.0).abs() < 1e-9, "{:?}", frozen.held);
    assert_eq!(frozen.held[0].by, HeldBy::Driver { driver: "source.y".into(), varies: true });
    assert!(
        frozen
            .warnings
            .iter()
            .any(|w| w.code == "W0501" && w.message.contains("moment.tau") && w.message.contains("source.y")),
        "{:?}",
        frozen.warnings
    );
    assert!(frozen.point[0].abs() > 0.1, "deflected by 10 N·m: {:?}", frozen.point);
    assert_eq!(frozen.moved().len(), 1, "the angle moved from its start: {:?}", frozen.moved());
    let json = frozen.operating_point_json();
    assert_eq!(json["inputs"][0]["frozen"], true);
    assert_eq!(json["inputs"][0]["driver"], "source.y");
    assert_eq!(json["warnings"][0]["code"], "W0501");
    let (m, g, l, a, k, d) = (2.0f64, 9.81f64, 0.5f64, 0.25f64, 20.0f64, 20.0f64);
    let (inertia, stiffness, damping) = (m * l * l, m * g * l + k * a * a, d * a * a);
    let wn = (stiffness / inertia).sqrt();
    let zeta = damping / (2.0 * (stiffness * inertia).sqrt());
    let options = Options { input_values: vec![("moment.tau".into(), 0.0)], ..Options::default() };
    let chosen = linearize_with(
        &c.model,
        &["moment.tau".into()],
        &["revolute.phi".into()],
        OperatingPoint::Steady,
        &exp,
        &options,
    )
    .expect("linearizes");
    assert!(chosen.point[0].abs() < 1e-12, "hanging straight down: {:?}", chosen.point);
    assert_eq!(chosen.held, [Held { name: "moment.tau".into(), value: 0.0, by: HeldBy::Chosen, analysed: true }]);
    assert!(chosen.warnings.is_empty(), "{:?}", chosen.warnings);
    let omegas = grid(1.0, 10.0, 200, true);
    let gain = frequency_response(&chosen, 0, 0, &omegas);
    let p = peaks(&chosen, 0, 0, &omegas, &gain);
    assert!((p[0].omega - wn * (1.0 - 2.0 * zeta * zeta).sqrt()).abs() < 1e-6, "{:?}", p[0]);
    // The frozen point's resonance is elsewhere: the silent error this fixes.
    let q = peaks(&frozen, 0, 0, &omegas, &frequency_response(&frozen, 0, 0, &omegas));
    assert!((q[0].omega - p[0].omega).abs() > 0.5, "{:?} against {:?}", q[0], p[0]);
    // Held without being an input: the modes about the undriven equilibrium.
    let held = linearize_with(&c.model, &[], &[], OperatingPoint::Steady, &exp, &options).expect("linearizes");
    assert!(held.point[0].abs() < 1e-12 && held.held[0].by == HeldBy::Chosen && !held.held[0].analysed);
    assert!((modes(&held).unwrap()[0].omega_n - wn).abs() < 1e-9 * wn);
    // Not cut: the drive inside the model is frozen too, and said so.
    let inside =
        linearize_with(&c.model, &[], &[], OperatingPoint::Steady, &exp, &Options::default()).expect("linearizes");
    assert!(inside.point[0].abs() > 0.1);
    assert_eq!(inside.held.len(), 1);
    assert!((inside.held[0].value - 10.0).abs() < 1e-9 && !inside.held[0].analysed, "{:?}", inside.held);
    assert!(
        inside.warnings.iter().any(|w| w.code == "W0501" && w.message.contains("moment.tau")),
        "{:?}",
        inside.warnings
    );
    // Example 1 is linear: its frozen drive (100 cos ωt, 100 at t = 0)
    // is shown but changes nothing, so no warning.
    let e1 = example1();
    let lin = linearize(&e1.model, &["force.f".into()], &["mass.s".into()], OperatingPoint::Steady, &e1.experiment())
        .expect("linearizes");
    assert!(!lin.depends_on_point && lin.warnings.is_empty(), "{:?}", lin.warnings);
    assert_eq!(lin.held[0].by, HeldBy::Driver { driver: "source.y".into(), varies: true });
    assert!(
        (lin.held[0].value - 100.0).abs() < 1e-9 && (lin.point[0] - 0.1).abs() < 1e-12,
        "F/k = 0.1 m: {:?} {:?}",
        lin.held,
        lin.point
    );
    assert!(frozen.depends_on_point);
    // A parameter is not an input value; a value must be finite.
    let bad = Options { input_values: vec![("k".into(), 1.0)], ..Options::default() };
    assert!(linearize_with(&c.model, &[], &[], OperatingPoint::Start, &exp, &bad)
        .unwrap_err()
        .to_string()
        .contains("is a parameter"));
    let bad = Options { input_values: vec![("moment.tau".into(), f64::NAN)], ..Options::default() };
    assert!(linearize_with(&c.model, &[], &[], OperatingPoint::Start, &exp, &bad)
        .unwrap_err()
        .to_string()
        .contains("not finite"));
}

/// Two inertias on a shaft (a spring-damper), nothing to ground: the
/// free rotation is one rigid-body mode whatever the scale (the
/// eigensolver returns the defective double zero as ±√(ε‖A‖), which
/// was printed as an "overdamped" and an "unstable" mode), and the
/// elastic mode has ω_n² = c (J₁ + J₂)/(J₁ J₂), ζ = d/(2√(c J_eff)),
/// J_eff = J₁J₂/(J₁ + J₂); by the sparse iteration too.
#[test]
fn a_free_drivetrain_has_one_rigid_body_mode() {
    for (j1, j2, c, d) in [
        (0.1f64, 2.0f64, 1e5f64, 0.5f64),
        (1.0, 2.0, 1e3, 20.0),
        (1.0, 2.0, 1e5, 0.5),
        (5.0, 2.0, 10.0, 0.5),
        (0.1, 2.0, 10.0, 20.0),
        (1.0, 1.0, 100.0, 5.0),
    ] {
        let src = format!(
            r#"model Drive
  import Rotational.*;
  Inertia motor(J = {j1}, phi(start = 0, fixed = true), w(start = 0, fixed = true));
  SpringDamper shaft(c = {c}, d = {d});
  Inertia load(J = {j2}, phi(start = 0, fixed = true), w(start = 0, fixed = true));
equation
  connect(motor.flange_b, shaft.flange_a);
  connect(shaft.flange_b, load.flange_a);
end Drive;
"#
        );
        let model = Compiled::from_source("drive.vib", &src).expect("compiles");
        let lin = linearize(&model.model, &[], &[], OperatingPoint::Start, &model.experiment()).expect("linearizes");
        let j_eff = j1 * j2 / (j1 + j2);
        let wn = (c / j_eff).sqrt();
        let zeta = d / (2.0 * (c * j_eff).sqrt());
        let dense = modes(&lin).unwrap();
        let sparse = crate::modal::lowest_modes(&lin, 2).unwrap();
        for found in [dense, sparse] {
            assert_eq!(found.len(), 2, "J = {j1}, {j2}, c = {c}, d = {d}: {found:?}");
            assert_eq!(found[0].kind, ModeKind::RigidBody, "J = {j1}, {j2}, c = {c}, d = {d}: {found:?}");
            assert!(
                found[0].shape.iter().all(|(_, x)| (x - 1.0).abs() < 1e-9),
                "both turn together: {:?}",
                found[0].shape
            );
            assert!((found[1].omega_n - wn).abs() < 1e-9 * wn, "ω_n = {} against {wn}", found[1].omega_n);
            assert!((found[1].zeta.unwrap() - zeta).abs() < 1e-9, "ζ = {:?} against {zeta}", found[1].zeta);
        }
    }
}

/// A model with events is linearized in its discrete state at the
/// operating time, held (W0505 lists it). Two inertias on springs to the
/// housing, J1 = 1 with k1 = 100 and J2 = 4 with k2 = 100, joined by a
/// clutch. Open (no normal force): two independent oscillators,
/// ω = √(k1/J1) = 10 and √(k2/J2) = 5 rad/s. Pressed from the start at
/// rest, it is stuck: one rigid body, ω = √((k1 + k2)/(J1 + J2)) = √40,
/// and the relative motion's double zero (a_rel = 0 while locked).
#[test]
fn a_clutch_is_linearized_in_the_state_it_is_in() {
    let src = |press: f64| {
        format!(
            "model Coupled
  Rotational.Fixed housing;
  Rotational.Spring k1(c = 100);
  Rotational.Spring k2(c = 100);
  Rotational.Inertia J1(J = 1, phi(start = 0.01, fixed = true), w(start = 0, fixed = true));
  Rotational.Inertia J2(J = 4, phi(start = 0, fixed = true), w(start = 0, fixed = true));
  Rotational.Clutch clutch(mu_kinetic = 0.5, mu_static = 0.6, fn_max = 1000);
  Blocks.Constant press(k = {press});
equation
  connect(housing.flange, k1.flange_a);
  connect(k1.flange_b, J1.flange_a);
  connect(housing.flange, k2.flange_a);
  connect(k2.flange_b, J2.flange_a);
  connect(J1.flange_b, clutch.flange_a);
  connect(clutch.flange_b, J2.flange_b);
  connect(press.y, clutch.f_normalized);
end Coupled;
"
        )
    };
    let frequencies = |press: f64| {
        let c = Compiled::from_source("coupled.vib", &src(press)).expect("compiles");
        let lin =
            linearize(&c.model, &[], &["J1.phi".into()], OperatingPoint::Start, &c.experiment()).expect("linearizes");
        let warning = lin.warnings.iter().find(|w| w.code == "W0505").expect("W0505 says the discrete state is held");
        let mode = if press > 0.0 { "clutch.mode = 0" } else { "clutch.mode = 2" };
        assert!(warning.message.contains(mode), "{}", warning.message);
        let mut w: Vec<f64> =
            modes(&lin).unwrap().iter().filter(|m| m.kind == ModeKind::Oscillatory).map(|m| m.omega_n).collect();
        w.sort_by(f64::total_cmp);
        w
    };
    let open = frequencies(0.0);
    assert!(open.len() == 2 && (open[0] - 5.0).abs() < 1e-9 && (open[1] - 10.0).abs() < 1e-9, "{open:?}");
    let stuck = frequencies(1.0);
    assert!(stuck.len() == 1 && (stuck[0] - 40f64.sqrt()).abs() < 1e-9, "{stuck:?}");
}

/// Given the reduced system, an analysis with nothing to cut (the modes)
/// does not reduce the model again, and gives the matrices of a
/// linearization that reduces on its own, to the bit; with an input cut it
/// reduces only the cut model (the operating point's run uses the
/// system given). Example 1's A: [[0, 1], [−k/m, −c/m]].
#[test]
fn a_reduced_system_given_is_not_reduced_again() {
    let c = example1();
    let options = Options::default();
    let count = vib_compiler::reductions_on_this_thread;
    let before = count();
    let own = linearize_with(&c.model, &[], &[], OperatingPoint::Start, &c.experiment(), &options).expect("linearizes");
    assert_eq!(count() - before, 1, "linearize_with reduces the model itself");
    let before = count();
    let given = linearize_reduced(
        &c.model,
        Cow::Borrowed(&c.system),
        (&[], &[]),
        OperatingPoint::Start,
        &c.experiment(),
        &options,
    )
    .expect("linearizes");
    assert_eq!(count(), before, "nothing to cut: the system given is linearized");
    assert_eq!(own.states, given.states);
    let dense = |l: &Linear| crate::modal::modes_of(l, None, None).expect("modes");
    let (a, b) = (dense(&own), dense(&given));
    assert_eq!(a.len(), 1);
    assert_eq!(a[0].omega_n.to_bits(), b[0].omega_n.to_bits());
    assert!((a[0].omega_n - 10.0).abs() < 1e-12 && (a[0].zeta.expect("oscillatory") - 0.5).abs() < 1e-12);
    // Given to own, at a time the model is simulated to: the same
    // linearization as of a borrowed system, and still no reduction.
    let at_one = |system| {
        linearize_reduced(&c.model, system, (&[], &[]), OperatingPoint::Time(1.0), &c.experiment(), &options)
            .expect("linearizes")
    };
    let before = count();
    let (owned, borrowed) = (at_one(Cow::Owned(c.system.clone())), at_one(Cow::Borrowed(&c.system)));
    assert_eq!(count(), before, "the system given is linearized and simulated, not reduced again");
    assert_eq!(owned.states, borrowed.states);
    let (o, b) = (dense(&owned), dense(&borrowed));
    assert_eq!(
        (o[0].omega_n.to_bits(), o[0].zeta.map(f64::to_bits)),
        (b[0].omega_n.to_bits(), b[0].zeta.map(f64::to_bits))
    );
    let before = count();
    let cut = linearize_reduced(
        &c.model,
        Cow::Borrowed(&c.system),
        (&["force.f".into()], &["mass.s".into()]),
        OperatingPoint::Time(1.0),
        &c.experiment(),
        &Options { state_space: true, ..Options::default() },
    )
    .expect("linearizes");
    assert_eq!(count() - before, 1, "only the cut model is reduced");
    assert!((cut.b[(1, 0)] - 0.1).abs() < 1e-12);
}
