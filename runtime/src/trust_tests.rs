//! Results a user can trust (issue 12): values at output times as accurate
//! as the tolerance promises, absolute tolerances from `nominal`, values
//! that are not finite, bounds and asserts on run-time values, and runs
//! that are stopped. Every expected value is derived here — closed forms of
//! the mechanisms, computed independently of vibc.

use crate::report;
use crate::simulate::Results;
use crate::Compiled;

fn compile(src: &str) -> Compiled {
    Compiled::from_source("t.vib", src).unwrap_or_else(|e| panic!("{e}"))
}

fn column(r: &Results, name: &str) -> Vec<f64> {
    r.column(name).unwrap_or_else(|| panic!("no column {name}"))
}

/// A crank-slider driven at constant speed ω: crank r, connecting rod L,
/// the slider on the crank's axis. Its one state (the crank angle) is
/// trivial, so IDA takes long steps; the slider is an algebraic unknown.
const CRANK_SLIDER: &str = r#"
model CrankSlider
  import Multibody.*;
  parameter Real r(unit = "m") = 0.05 "crank radius (stroke 2r = 100 mm)";
  parameter Real L(unit = "m") = 0.2 "connecting rod length";
  parameter Real omega(unit = "rad/s") = 10 "crank speed";
  FixedFrame world;
  Revolute crank;
  Rotational.Speed drive(phi(start = 0, fixed = true));
  Blocks.Constant speed(k = omega);
  RigidBodyFrame crankArm(r = {r, 0});
  Revolute pin;
  RigidBodyFrame rod(r = {L, 0});
  Revolute wrist;
  Prismatic slider(s(start = r + L));
  RigidBody body(m = 1, I = 0.001, g = 0);
equation
  connect(speed.y, drive.w_ref);
  connect(drive.flange, crank.flange_a);
  connect(world.frame_b, crank.frame_a);
  connect(crank.frame_b, crankArm.frame_a);
  connect(crankArm.frame_b, pin.frame_a);
  connect(pin.frame_b, rod.frame_a);
  connect(rod.frame_b, wrist.frame_a);
  connect(world.frame_b, slider.frame_a);
  connect(slider.frame_b, wrist.frame_b);
  connect(slider.frame_b, body.frame_a);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-9));
end CrankSlider;
"#;

/// The slider's kinematics: with φ = ωt and q = L² − r² sin²φ,
/// x = r cos φ + √q and, differentiating twice (S = r² sin φ cos φ,
/// dq/dt = −2ωS),
/// x'' = −rω² cos φ − ω (r²ω cos 2φ / √q + ω S² / q^(3/2)).
fn crank_slider_exact(r: f64, l: f64, w: f64, t: f64) -> (f64, f64) {
    let phi = w * t;
    let q = l * l - (r * phi.sin()).powi(2);
    let s = r * r * phi.sin() * phi.cos();
    let x = r * phi.cos() + q.sqrt();
    let a = -r * w * w * phi.cos() - w * (r * r * w * (2.0 * phi).cos() / q.sqrt() + w * s * s / q.powf(1.5));
    (x, a)
}

/// Item 1: every written value, not only the states, is as accurate as the
/// tolerance: the slider's position within 1e-6 of the stroke and its
/// acceleration within 1e-6 of its peak at every output point (IDA's
/// interpolation between its long steps was 2 mm off on the 100 mm stroke).
#[test]
fn algebraic_values_at_output_times_are_as_accurate_as_the_states() {
    let c = compile(CRANK_SLIDER);
    assert_eq!(c.system.states.len(), 1, "the crank angle is the only state");
    let r = c.simulate(&c.experiment()).unwrap_or_else(|f| panic!("{}", f.error));
    assert_eq!(r.times.len(), 201);
    let (s, a) = (column(&r, "slider.s"), column(&r, "slider.a"));
    let (rc, l, w) = (0.05, 0.2, 10.0);
    let peak = (0..2000).map(|k| crank_slider_exact(rc, l, w, k as f64 * 1e-3).1.abs()).fold(0.0, f64::max);
    let (mut worst_s, mut worst_a) = (0.0f64, 0.0f64);
    for (k, t) in r.times.iter().enumerate() {
        let (x, acc) = crank_slider_exact(rc, l, w, *t);
        worst_s = worst_s.max((s[k] - x).abs());
        worst_a = worst_a.max((a[k] - acc).abs());
    }
    assert!(worst_s < 1e-6 * 2.0 * rc, "slider position off by {worst_s} m on a {} m stroke", 2.0 * rc);
    assert!(worst_a < 1e-6 * peak, "slider acceleration off by {worst_a} (peak {peak})");
    assert!(r.stats.steps < 1000, "the steps stay long: {} steps for 201 output points", r.stats.steps);
}

/// A mass on a spring-damper whose base is shaken by `amplitude`·sin ωt,
/// with `nominal` on the mass's position and velocity when given.
fn base_excited(amplitude: f64, nominal: Option<f64>) -> String {
    let nom = nominal.map(|n| format!(", s(nominal = {n:e}), v(nominal = {:e})", 10.0 * n)).unwrap_or_default();
    format!(
        r#"
model BaseExcited
  import Translational.*;
  parameter Real w(unit = "rad/s") = 15 "drive frequency";
  Position base;
  Blocks.SineSource shake(amplitude = {amplitude:e}, f = w/(2*pi));
  SpringDamper mount(c = 1000, d = 20);
  Mass mass(m = 10{nom});
equation
  connect(shake.y, base.s_ref);
  connect(base.flange, mount.flange_a);
  connect(mount.flange_b, mass.flange_a);
  annotation(experiment(StopTime = 40, Interval = 0.01));
end BaseExcited;
"#
    )
}

/// The amplitude of the ω-component of `x` over t ≥ `from`: a least-squares
/// fit of a + b cos ωt + c sin ωt (exact for a steady sinusoid).
fn amplitude_at(r: &Results, name: &str, w: f64, from: f64) -> f64 {
    let x = column(r, name);
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut v = nalgebra::Vector3::<f64>::zeros();
    for (t, xi) in r.times.iter().zip(&x).filter(|(t, _)| **t >= from) {
        let basis = nalgebra::Vector3::new(1.0, (w * t).cos(), (w * t).sin());
        m += basis * basis.transpose();
        v += basis * *xi;
    }
    let c = m.lu().solve(&v).expect("a well-posed fit");
    (c[1] * c[1] + c[2] * c[2]).sqrt()
}

/// The transmissibility of base excitation:
/// |X/Y| = √((1 + (2ζr)²) / ((1 − r²)² + (2ζr)²)).
fn transmissibility(k: f64, d: f64, m: f64, w: f64) -> f64 {
    let wn = (k / m).sqrt();
    let zeta = d / (2.0 * (k * m).sqrt());
    let r = w / wn;
    ((1.0 + (2.0 * zeta * r).powi(2)) / ((1.0 - r * r).powi(2) + (2.0 * zeta * r).powi(2))).sqrt()
}

/// Item 2: with `nominal` of the size of the motion, a base shaken by
/// 10 nm gives the same amplitude ratio as one shaken by 1 mm, both the
/// closed form's; without it the 10 nm run is either accurate or warned
/// about (W0502, naming the state).
#[test]
fn nominal_values_set_the_absolute_tolerance_of_small_motions() {
    let w = 15.0;
    let expected = transmissibility(1000.0, 20.0, 10.0, w);
    let ratio = |amplitude: f64, nominal: Option<f64>| {
        let c = compile(&base_excited(amplitude, nominal));
        let r = c.simulate(&c.experiment()).unwrap_or_else(|f| panic!("{}", f.error));
        // The transient decays as e^(−ζωn t) = e^(−t): gone after 30 s.
        (amplitude_at(&r, "mass.s", w, 30.0) / amplitude, r)
    };
    let (large, r) = ratio(1e-3, None);
    assert!((large - expected).abs() < 1e-4 * expected, "1 mm: {large} against {expected}");
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    let (tiny, r) = ratio(1e-8, Some(1e-8));
    assert!((tiny - expected).abs() < 1e-4 * expected, "10 nm with nominal 1e-8: {tiny} against {expected}");
    assert!((tiny - large).abs() < 1e-4 * large, "10 nm and 1 mm agree: {tiny}, {large}");
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    let (unscaled, r) = ratio(1e-8, None);
    let warned = r.warnings.iter().any(|d| d.code == report::SMALL_MOTION && d.message.contains("`mass.s`"));
    assert!(
        (unscaled - expected).abs() < 1e-3 * expected || warned,
        "10 nm without nominal: {unscaled} against {expected}, and no warning: {:?}",
        r.warnings
    );
    assert!(warned, "the default atol 1e-8 does not resolve a 20 nm motion: W0502 expected");
}

/// An alias set takes the smallest nominal among its members, and
/// `--atol` (Options::atol) is the absolute tolerance of unknowns
/// without one.
#[test]
fn absolute_tolerances_come_from_nominals_and_options() {
    let c = compile(&base_excited(1e-3, Some(1e-6)));
    let mut exp = c.experiment();
    exp.solver.rtol = 1e-6;
    exp.solver.atol = 1e-10;
    let tolerances = c.simulator().absolute_tolerances(&exp.solver);
    let names: Vec<&str> = tolerances.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["mass.s", "mass.v"]);
    for (name, a) in &tolerances {
        let want = match name.as_str() {
            "mass.s" => 1e-6 * 1e-6,
            "mass.v" => 1e-6 * 1e-5,
            _ => 1e-10,
        };
        assert!((a - want).abs() < 1e-9 * want, "{name}: atol {a}, expected {want}");
    }
    // `x = mass.s` makes `x` an alias of `mass.s`: the smaller nominal of
    // the two is the unknown's.
    let src = base_excited(1e-3, Some(1e-6)).replace("equation\n", "  Real x(nominal = 1e-9) = mass.s;\nequation\n");
    let c = compile(&src);
    let tolerances = c.simulator().absolute_tolerances(&exp.solver);
    assert_eq!(tolerances[0].0, "mass.s");
    assert!((tolerances[0].1 - 1e-6 * 1e-9).abs() < 1e-24, "{tolerances:?}");
    assert!((tolerances[1].1 - 1e-6 * 1e-5).abs() < 1e-20, "the velocity keeps its own: {tolerances:?}");
}

/// Item 6 through the Rust API: a parameter that is 0 at run time makes
/// the initialization singular, and the error names the equation and the
/// parameter (E0502); a value that becomes NaN is E0501 with the
/// variable, and the rows before it are kept — x = 0.01 cos(10 t) from
/// the closed form, up to where it crosses zero at t = π/20.
#[test]
fn singular_starts_and_values_that_are_not_finite_are_named() {
    let src = r#"model Div
  import Translational.*;
  parameter Real k = 2 "a divisor";
  Fixed wall;
  Spring spring(c = 100);
  Mass mass(m = 1, s(start = 0.01, fixed = true), v(start = 0, fixed = true));
  Real q;
  Real root;
equation
  connect(wall.flange, spring.flange_a);
  connect(spring.flange_b, mass.flange_a);
  q*k = mass.s;
  root = sqrt(mass.s);
end Div;
"#;
    let c = compile(src);
    let mut exp = c.experiment();
    exp.parameters = vec![(c.parameter("k").unwrap(), 0.0)];
    let f = c.simulate(&exp).expect_err("k = 0 is singular");
    assert_eq!(f.error.code(), report::SINGULAR_START);
    assert!(f.error.diagnostic.message.contains("the equations for `q` are singular"), "{}", f.error);
    assert!(f.error.diagnostic.notes.iter().any(|n| n.contains("`k` = 0")), "{:?}", f.error.diagnostic.notes);
    assert_eq!(f.error.diagnostic.labels.len(), 1, "the equation is pointed at");
    assert!(f.partial.times.is_empty());
    let mut exp = c.experiment();
    exp.interval = 0.01;
    let f = c.simulate(&exp).expect_err("sqrt of a negative position");
    assert_eq!(f.error.code(), report::NOT_FINITE);
    assert!(f.error.diagnostic.message.starts_with("`root` is NaN at t = 0.16"), "{}", f.error);
    let s = column(&f.partial, "mass.s");
    assert_eq!(s.len(), 16, "t = 0 … 0.15");
    for (t, x) in f.partial.times.iter().zip(&s) {
        assert!((x - 0.01 * (10.0 * t).cos()).abs() < 1e-6, "t = {t}: {x}");
    }
}

/// Item 9 through the Rust API: a cancelled token stops a run (E0504)
/// with what it computed, and a session honours it at its next advance.
#[test]
fn a_cancelled_run_keeps_its_rows() {
    let c = compile(include_str!("../../examples/spring_mass_damper.vib"));
    let token = crate::simulate::CancelToken::new();
    let mut exp = c.experiment();
    exp.cancel = Some(token.clone());
    let mut session = c.simulator().start(&exp).expect("starts");
    session.advance_to(1.0).expect("runs");
    token.cancel();
    let e = session.advance_to(2.0).expect_err("cancelled");
    assert!(e.is_interrupt() && e.code() == report::INTERRUPTED, "{e}");
    assert_eq!(session.time(), 1.0, "it stopped where it was");
    // A run cancelled from another thread while it integrates.
    let token = crate::simulate::CancelToken::new();
    let mut exp = c.experiment();
    exp.stop = 1e6;
    exp.variables = Some(vec!["mass.s".into()]);
    exp.cancel = Some(token.clone());
    let stopper = std::thread::spawn(move || {
        std::thread::sleep(std::time::Duration::from_millis(300));
        token.cancel();
    });
    let f = c.simulate(&exp).expect_err("cancelled");
    stopper.join().unwrap();
    assert!(f.error.is_interrupt(), "{}", f.error);
    assert!(f.partial.times.len() > 1 && *f.partial.times.last().unwrap() < 1e6);
}

/// Output points whose consistent solve failed (their algebraic part left
/// as IDA's interpolation) are counted and reported once, as W0506 with
/// how many and the first time; a run without such points has no W0506.
#[test]
fn interpolated_output_points_are_one_warning_with_the_count_and_first_time() {
    use crate::solve::watch::{Checks, Watch};
    let checks = Checks::default();
    let names = ["x".to_string()];
    let mut clean = Watch::new(1, &checks);
    clean.states(&[0.0]);
    clean.states(&[1.0]);
    assert!(clean.warnings(&checks, &names, 1e-6, &[1e-8]).iter().all(|d| d.code != report::INTERPOLATED));
    let mut watch = clean.clone();
    watch.interpolated(0.5);
    watch.interpolated(0.75);
    let warnings = watch.warnings(&checks, &names, 1e-6, &[1e-8]);
    let w506: Vec<_> = warnings.iter().filter(|d| d.code == "W0506").collect();
    assert_eq!(w506.len(), 1, "{warnings:?}");
    assert!(w506[0].message.starts_with("at 2 output points (the first at t = 0.5)"), "{}", w506[0].message);
}
