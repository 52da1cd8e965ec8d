//! Reference problems with known solutions drive the numerical tests.

use crate::simulate::{simulate, Experiment};
use vib_compiler::{compile_bytes, Options};

fn run(src: &str) -> crate::simulate::Results {
    run_with(src, &[], None)
}

/// Simulates with `--set` overrides and, if given, a dense/sparse limit.
fn run_with(src: &str, overrides: &[&str], dense_limit: Option<usize>) -> crate::simulate::Results {
    run_configured(src, overrides, |exp| {
        if let Some(l) = dense_limit {
            exp.solver.dense_limit = l;
        }
    })
}

/// Compiles (with `--set` overrides), checks the balance, lets `configure`
/// adjust the model's experiment, and simulates; the tests' common harness.
pub(crate) fn run_configured(
    src: &str,
    overrides: &[&str],
    configure: impl FnOnce(&mut Experiment),
) -> crate::simulate::Results {
    let opts =
        Options { model: None, overrides: overrides.iter().map(|s| s.to_string()).collect(), ..Default::default() };
    let c = compile_bytes("t.vib", src.as_bytes(), &opts);
    assert!(c.balanced, "{:?}", c.diagnostics.iter().map(|d| &d.message).collect::<Vec<_>>());
    let model = c.model.expect("model");
    let sys = vib_compiler::reduce_model(&model, &mut Vec::new()).expect("reduces");
    let mut exp = Experiment::of(&model);
    configure(&mut exp);
    simulate(&model, sys, &exp).unwrap_or_else(|f| panic!("{}", f.error))
}

/// The seed's Example 1: m x'' + c x' + k x = F0 cos(ω t) with
/// m = 10, c = 100, k = 1000, F0 = 100, ω = 8.16, x(0) = 0.01, v(0) = 0.01.
/// The closed form is derived here, independently of the model.
#[test]
fn example1_matches_the_closed_form() {
    let r = run(include_str!("../../examples/spring_mass_damper.vib"));
    let (amp, theta) = example1_steady_state();
    // The seed's steady state: 0.1134089965·cos(8.16 t − 1.182135612).
    assert!((amp - 0.1134089965).abs() < 1e-9 && (theta - 1.182135612).abs() < 1e-9);
    let exact = example1_closed_form();
    let w = 8.16;
    let s = r.column("mass.s").expect("mass.s");
    assert_eq!(r.times.len(), 1001, "output every 0.01 s from 0 to 10, both ends included");
    assert_eq!(*r.times.last().unwrap(), 10.0);
    let worst = r.times.iter().zip(&s).map(|(t, x)| (x - exact(*t)).abs()).fold(0.0, f64::max);
    assert!(worst < 2e-5, "largest deviation from the closed form: {worst}");
    // Aliases are outputs too: the mass's flanges move with it.
    let flange = r.column("mass.flange_b.s").unwrap();
    // An algebraic unknown is as accurate as IDA's Newton iteration.
    assert!(flange.iter().zip(&s).all(|(a, b)| (a - b).abs() < 1e-7), "L = 0: the flange is at the mass");
    let f = r.column("force.f").unwrap();
    // An algebraic unknown is as accurate as IDA's Newton iteration (rtol 1e-6).
    let force_error = r.times.iter().zip(&f).map(|(t, fv)| (fv - 100.0 * (w * t).cos()).abs()).fold(0.0, f64::max);
    assert!(force_error < 1e-3, "the force is F0 cos(ω t): off by {force_error}");
    assert!(r.stats.steps > 0 && r.stats.jacobian_evals > 0);
}

/// At a tolerance of 1e-9, Example 1 is within 1e-6 of the closed form
/// over 0–10 s (the runtime issue's accuracy requirement).
#[test]
fn example1_is_within_1e_6_at_tolerance_1e_9() {
    let src = include_str!("../../examples/spring_mass_damper.vib")
        .replace("Interval = 0.01", "Interval = 0.01, Tolerance = 1e-9");
    let r = run(&src);
    let exact = example1_closed_form();
    let s = r.column("mass.s").expect("mass.s");
    let worst = r.times.iter().zip(&s).map(|(t, x)| (x - exact(*t)).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-6, "largest deviation from the closed form at rtol 1e-9: {worst}");
}

/// The seed's total solution of Example 1 (Eq. 14 with the constants of
/// Eqs. 15–18): vib-testkit's closed form.
pub(crate) fn example1_closed_form() -> impl Fn(f64) -> f64 {
    vib_testkit::example1()
}

/// Example 1's total solution from other initial values x(0) = x0, v(0) = v0.
fn example1_closed_form_from(x0: f64, v0: f64) -> impl Fn(f64) -> f64 {
    use vib_testkit::{EXAMPLE1, EXAMPLE1_F0, EXAMPLE1_OMEGA};
    EXAMPLE1.harmonic_response(EXAMPLE1_F0, EXAMPLE1_OMEGA, x0, v0)
}

/// Example 1's steady state X cos(ωt − θ) (the seed's Eqs. 15–16).
fn example1_steady_state() -> (f64, f64) {
    vib_testkit::EXAMPLE1.steady_state(vib_testkit::EXAMPLE1_F0, vib_testkit::EXAMPLE1_OMEGA)
}

/// Parameters change at run time without compiling again: one compiled
/// model, simulated with other values of k (which a dependent parameter
/// follows) and of a start value's parameter, matches x = x0·e^(−k₂t)
/// with k₂ = 2k. The array size is structural and cannot be set.
#[test]
fn parameters_change_at_run_time() {
    let src = r#"model P
  parameter Integer n = 2;
  parameter Real k = 1;
  parameter Real k2 = 2*k;
  parameter Real x0 = 1;
  Real x[n](each start = x0, each fixed = true);
equation
  for i in 1:n loop
    der(x[i]) = -k2*x[i];
  end for;
  annotation(experiment(StopTime = 1));
end P;
"#;
    let c = compile_bytes("p.vib", src.as_bytes(), &Options::default());
    let model = c.model.expect("model");
    let sys = vib_compiler::reduce_model(&model, &mut Vec::new()).expect("reduces");
    use crate::parameters::{settable, NotSettable};
    assert_eq!(settable(&model, "n"), Err(NotSettable::Structural));
    assert_eq!(settable(&model, "nope"), Err(NotSettable::Unknown));
    assert_eq!(settable(&model, "x[1]"), Err(NotSettable::NotAParameter));
    let (k, x0) = (settable(&model, "k").expect("k"), settable(&model, "x0").expect("x0"));
    let n = vib_compiler::VarId(model.variables.iter().position(|v| v.name == "n").unwrap() as u32);
    assert!(crate::parameters::check_value(&model, n, 3.0).is_ok());
    assert!(crate::parameters::check_value(&model, n, 2.5).unwrap_err().to_string().contains("not a whole number"));
    assert!(crate::parameters::check_value(&model, k, f64::INFINITY).unwrap_err().to_string().contains("not finite"));
    for (kv, x0v) in [(1.0, 1.0), (3.0, 2.0), (0.5, -1.0)] {
        let mut exp = Experiment::of(&model);
        exp.parameters = vec![(k, kv), (x0, x0v)];
        let r = simulate(&model, sys.clone(), &exp).unwrap_or_else(|f| panic!("{}", f.error));
        let x = r.column("x[2]").expect("x[2]");
        let worst = r.times.iter().zip(&x).map(|(t, v)| (v - x0v * (-2.0 * kv * t).exp()).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-5, "k = {kv}, x0 = {x0v}: off by {worst}");
    }
}

/// Start values change at run time without compiling again: Example 1
/// from other initial values matches its closed form from them; a state
/// the model leaves free starts where it is set; an algebraic unknown's
/// start value is the first guess, and picks the root of z² = 4. What
/// cannot be set says why.
#[test]
fn start_values_change_at_run_time() {
    use crate::parameters::{setting, start_role, NotASetting, Setting, StartNotSettable, StartRole};
    let c = crate::Compiled::from_source("e1.vib", include_str!("../../examples/spring_mass_damper.vib"))
        .expect("compiles");
    let (s, v) = (c.start_value("mass.s").expect("mass.s"), c.start_value("mass.v").expect("mass.v"));
    assert_eq!((s.1, v.1), (StartRole::Initial, StartRole::Initial), "fixed = true: initial values");
    let sim = &mut c.simulator();
    for (x0, v0) in [(0.01, 0.01), (-0.05, 0.0), (0.0, 2.0)] {
        let mut exp = c.experiment();
        exp.solver.rtol = 1e-9;
        exp.starts = vec![(s.0, x0), (v.0, v0)];
        let r = sim.run(&exp, &mut |_| {}).unwrap_or_else(|f| panic!("{}", f.error));
        let exact = example1_closed_form_from(x0, v0);
        let x = r.column("mass.s").unwrap();
        let worst = r.times.iter().zip(&x).map(|(t, x)| (x - exact(*t)).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-6, "x0 = {x0}, v0 = {v0}: off by {worst}");
    }
    assert_eq!(c.start_value("springDamper.c"), Err(StartNotSettable::NotAVariable));
    assert_eq!(c.start_value("mass.q"), Err(StartNotSettable::Unknown));
    // The wall's position is always 0: nothing solves for it.
    assert_eq!(c.start_value("fixed.flange.s"), Err(StartNotSettable::Unused));
    assert_eq!(setting(&c.model, &c.system, "mass.s.start"), Ok(Setting::Start(s.0, StartRole::Initial)));
    assert!(
        matches!(setting(&c.model, &c.system, "mass.q.start"), Err(NotASetting::Parameter(_))),
        "no variable mass.q"
    );

    let free = crate::Compiled::from_source(
        "free.vib",
        r#"model Free
  Real x(start = 1);
  Real z(start = -1);
equation
  der(x) = -x;
  z*z = 4 + 0*x;
  annotation(experiment(StopTime = 1));
end Free;
"#,
    )
    .expect("compiles");
    let (x, z) = (
        start_role(&free.model, &free.system, "x").expect("x"),
        start_role(&free.model, &free.system, "z").expect("z"),
    );
    assert_eq!(
        (x.1, z.1),
        (StartRole::Initial, StartRole::Guess),
        "a free state's start is its initial value; z's is a guess"
    );
    let sim = &mut free.simulator();
    for (x0, guess, root) in [(1.0, -1.0, -2.0), (3.0, 1.5, 2.0)] {
        let mut exp = free.experiment();
        exp.starts = vec![(x.0, x0), (z.0, guess)];
        let r = sim.run(&exp, &mut |_| {}).unwrap_or_else(|f| panic!("{}", f.error));
        let (xs, zs) = (r.column("x").unwrap(), r.column("z").unwrap());
        let worst = r.times.iter().zip(&xs).map(|(t, v)| (v - x0 * (-t).exp()).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-5, "x = {x0} e^-t: off by {worst}");
        assert!(zs.iter().all(|v| (v - root).abs() < 1e-9), "from the guess {guess}, z stays at the root {root}");
    }
}

/// The step response of m x'' + d x' + c x = F from rest, 0 before t = 0
/// (library names: d the damping, c the stiffness): vib-testkit's.
pub(crate) fn step_response(m: f64, d: f64, c: f64, force: f64) -> impl Fn(f64) -> f64 {
    vib_testkit::SingleDof { m, c: d, k: c }.step_response(force)
}

/// A session's input changes as it goes: the force is 1 N until t = 1
/// and 3 N after, so the response is the sum of a 1 N step at 0 and a
/// 2 N step at 1 (superposition); set before the start, it is the start
/// value. Only inputs can be set this way.
#[test]
fn inputs_change_during_a_session() {
    let c =
        crate::Compiled::from_source("driven.vib", include_str!("../../tests/models/driven.vib")).expect("compiles");
    let u = vib_compiler::VarId(c.model.variables.iter().position(|v| v.name == "u").unwrap() as u32);
    let mut exp = c.experiment();
    exp.solver.rtol = 1e-9;
    let mut sim = c.simulator();
    let mut session = sim.start(&exp).expect("starts");
    let k = session.names().iter().position(|n| n == "y").unwrap();
    let (first, second) = (step_response(1.0, 10.0, 100.0, 1.0), step_response(1.0, 10.0, 100.0, 2.0));
    assert_eq!(session.input(u), Some(1.0), "the start value");
    for i in 1..=20 {
        let t = 0.1 * i as f64;
        if i == 11 {
            session.set_input(u, 3.0).expect("an input");
        }
        session.advance_to(t).expect("advances");
        let exact = first(t) + second(t - 1.0);
        assert!((session.values()[k] - exact).abs() < 1e-7, "y({t}) = {} against {exact}", session.values()[k]);
    }
    assert_eq!(session.input(u), Some(3.0));
    let s = vib_compiler::VarId(c.model.variables.iter().position(|v| v.name == "mass.s").unwrap() as u32);
    assert!(session.set_input(s, 1.0).unwrap_err().to_string().contains("not an input"));
    assert!(session.set_input(u, f64::NAN).unwrap_err().to_string().contains("not finite"));
    // Given as a start value, the input is constant from the start.
    assert_eq!(c.start_value("u"), Ok((u, crate::parameters::StartRole::Input)));
    exp.starts = vec![(u, 2.0)];
    let r = sim.run(&exp, &mut |_| {}).expect("runs");
    let y = r.column("y").unwrap();
    let exact = step_response(1.0, 10.0, 100.0, 2.0);
    assert!(r.times.iter().zip(&y).all(|(t, v)| (v - exact(*t)).abs() < 1e-7));
}

/// The Cartesian pendulum conserves energy; with x, vx as states released
/// at 37° it swings through the bottom, back and forth, for 20 s (about
/// ten periods).
#[test]
fn cartesian_pendulum_conserves_energy_through_the_bottom() {
    let src = include_str!("../../tests/reduced/cartesian_pendulum.vib")
        .replace("StopTime = 5", "StopTime = 20, Tolerance = 1e-8");
    let r = run(&src);
    let (x, y, vx, vy) =
        (r.column("x").unwrap(), r.column("y").unwrap(), r.column("vx").unwrap(), r.column("vy").unwrap());
    let energy = |i: usize| 0.5 * (vx[i] * vx[i] + vy[i] * vy[i]) + 9.81 * y[i];
    let e0 = energy(0);
    assert!((e0 - 9.81 * -0.8).abs() < 1e-9, "released at rest at y = -0.8");
    let drift = (0..r.times.len()).map(|i| (energy(i) - e0).abs()).fold(0.0, f64::max);
    assert!(drift < 1e-4, "energy drift {drift}");
    assert_eq!(*r.times.last().unwrap(), 20.0);
    let length = (0..r.times.len()).map(|i| (x[i] * x[i] + y[i] * y[i] - 1.0).abs()).fold(0.0, f64::max);
    assert!(length < 1e-6, "the rod stays 1 m long: {length}");
    assert!(x.iter().any(|v| *v < -0.59) && x.iter().any(|v| *v > 0.59), "it swings from side to side, amplitude 0.6");
    // The same motion as the angle-form ODE θ'' = -(g/L) sin θ from
    // θ0 = atan2(0.6, 0.8), θ'0 = 0, integrated here by RK4: x = L sin θ.
    let theta = rk4_pendulum(0.6f64.atan2(0.8), 9.81, &r.times, 1e-4);
    let worst = x.iter().zip(&theta).map(|(x, th)| (x - th.sin()).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-4, "x against L sin θ from the angle ODE: {worst}");
}

/// θ'' = -(g/L) sin θ (L = 1) from rest at θ0, by classical RK4 with step
/// `h`, sampled at `times` (which must be increasing from 0).
fn rk4_pendulum(theta0: f64, g: f64, times: &[f64], h: f64) -> Vec<f64> {
    let f = |th: f64, w: f64| (w, -g * th.sin());
    let (mut t, mut th, mut w) = (0.0f64, theta0, 0.0f64);
    let mut out = Vec::with_capacity(times.len());
    for &target in times {
        while t < target - 1e-12 {
            let dt = h.min(target - t);
            let k1 = f(th, w);
            let k2 = f(th + 0.5 * dt * k1.0, w + 0.5 * dt * k1.1);
            let k3 = f(th + 0.5 * dt * k2.0, w + 0.5 * dt * k2.1);
            let k4 = f(th + dt * k3.0, w + dt * k3.1);
            th += dt / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0);
            w += dt / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1);
            t += dt;
        }
        out.push(th);
    }
    out
}

/// The joint-coordinate pendulum with a rotating body (I = 0.1) conserves
/// its energy ½m(vx² + vy²) + ½I·wb² + m·g·y, and its states are the
/// joint's.
#[test]
fn joint_pendulum_conserves_energy() {
    let src = include_str!("../../tests/reduced/joint_pendulum.vib").replace(
        "end JointPendulum;",
        "  annotation(experiment(StopTime = 10, Tolerance = 1e-8));\nend JointPendulum;",
    );
    let r = run(&src);
    let col = |n: &str| r.column(n).unwrap_or_else(|| panic!("{n}"));
    let (vx, vy, wb, y, phi) = (col("vx"), col("vy"), col("wb"), col("y"), col("phi"));
    let energy = |i: usize| 0.5 * (vx[i] * vx[i] + vy[i] * vy[i]) + 0.5 * 0.1 * wb[i] * wb[i] + 9.81 * y[i];
    let e0 = energy(0);
    assert!((e0 - 9.81 * -(0.6435f64).cos()).abs() < 1e-9);
    let drift = (0..r.times.len()).map(|i| (energy(i) - e0).abs()).fold(0.0, f64::max);
    assert!(drift < 1e-4, "energy drift {drift}");
    assert!(phi.iter().any(|p| *p < -0.64), "swings to the other side");
}

/// Initial equations are honoured: x(0) = 2 and v(0) = 0 give x = 2 cos t;
/// a steady-state start der(y) = 0 for der(y) = 1 - y gives y ≡ 1.
#[test]
fn initial_equations_set_the_start() {
    let r = run(r#"
model Init
  Real x(start = 0);
  Real v;
  Real y(start = 5);
initial equation
  x = 2;
  v = 0;
  der(y) = 0;
equation
  der(x) = v;
  der(v) = -x;
  der(y) = 1 - y;
  annotation(experiment(StopTime = 6.283185307179586, Tolerance = 1e-9));
end Init;
"#);
    let (x, y) = (r.column("x").unwrap(), r.column("y").unwrap());
    let worst = r.times.iter().zip(&x).map(|(t, v)| (v - 2.0 * t.cos()).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-5, "x = 2 cos t: off by {worst}");
    assert!(y.iter().all(|v| (v - 1.0).abs() < 1e-9), "y stays at its steady state 1");
}

/// A step at t = 0.5 is an event: x' = 2·step(t - 0.5) integrates to
/// x = 2·max(0, t - 0.5) exactly, and a sine that starts at t = 0.3 to
/// (A/ω)(1 - cos ω(t - 0.3)).
#[test]
fn sources_switch_exactly_at_their_start_times() {
    let r = run(r#"
model Sources
  Blocks.Step step(height = 2, startTime = 0.5);
  Blocks.SineSource sine(amplitude = 3, f = 2, startTime = 0.3);
  Real x(start = 0, fixed = true);
  Real z(start = 0, fixed = true);
equation
  der(x) = step.y;
  der(z) = sine.y;
  annotation(experiment(StopTime = 1, Interval = 0.1, Tolerance = 1e-8));
end Sources;
"#);
    assert_eq!(r.events, 2, "one event per source");
    let w = 2.0 * std::f64::consts::PI * 2.0;
    for (k, t) in r.times.iter().enumerate() {
        let x = r.column("x").unwrap()[k];
        let z = r.column("z").unwrap()[k];
        let want_x = 2.0 * (t - 0.5).max(0.0);
        let want_z = if *t < 0.3 { 0.0 } else { 3.0 / w * (1.0 - (w * (t - 0.3)).cos()) };
        assert!((x - want_x).abs() < 1e-7, "x({t}) = {x}, want {want_x}");
        assert!((z - want_z).abs() < 1e-6, "z({t}) = {z}, want {want_z}");
    }
}

/// The sparse LU (faer, our SUNLinearSolver) and SUNDIALS' dense LU give
/// the same trajectories on a chain of 8 masses (118 unknowns).
#[test]
fn sparse_and_dense_solvers_agree() {
    // At a tight tolerance both must be close to the one exact solution.
    let src = include_str!("../../examples/mass_chain.vib")
        .replace("StopTime = 5, Interval = 0.01", "StopTime = 2, Interval = 0.01, Tolerance = 1e-10");
    let dense = run_with(&src, &["N=8"], Some(usize::MAX));
    let sparse = run_with(&src, &["N=8"], Some(0));
    assert_eq!(dense.names, sparse.names);
    assert_eq!(dense.times, sparse.times);
    // The states (positions and velocities) are what IDA's error test
    // controls; accelerations and forces are algebraic, as accurate as the
    // Newton iteration and IDA's derivative approximation.
    let mut worst = 0.0f64;
    for (k, name) in dense.names.iter().enumerate() {
        if !(name.starts_with("m[") && (name.ends_with("].s") || name.ends_with("].v"))) {
            continue;
        }
        for (a, b) in dense.rows().zip(sparse.rows()) {
            worst = worst.max((a[k] - b[k]).abs() / (1.0 + a[k].abs()));
        }
    }
    assert!(worst < 1e-6, "dense and sparse differ by {worst}");
    // The chain moves: the last mass is pulled by the step.
    let last = dense.column("m[8].s").unwrap();
    assert!(last.last().unwrap() > &0.01);
}

/// A compiled model survives JSON, simulates the same after loading, and
/// a damaged file is refused with a reason instead of crashing the runtime.
#[test]
fn compiled_models_save_load_and_refuse_damaged_files() {
    let compiled = crate::Compiled::from_source("smd.vib", include_str!("../../examples/spring_mass_damper.vib"))
        .expect("compiles");
    let exp = compiled.experiment();
    let before = compiled.simulate(&exp).expect("simulates");
    let saved = compiled.to_json();
    let loaded = crate::Compiled::from_json(&saved).expect("loads");
    let after = loaded.simulate(&exp).expect("simulates");
    assert_eq!(before.names, after.names);
    assert!(before.rows().zip(after.rows()).all(|(a, b)| a == b), "the same numbers, bit for bit");
    // Every attribute of every variable survives, the out-of-line ones
    // (`min` of the mass, say) too.
    assert!(compiled.model.variables.iter().any(|v| v.min() == Some(0.0)), "the stdlib's masses have min = 0");
    for (a, b) in compiled.model.variables.iter().zip(&loaded.model.variables) {
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }
    // Damaged: an equation pointing past the expression pool.
    let mut v: serde_json::Value = serde_json::from_str(&saved).unwrap();
    v["system"]["equations"][0]["residual"] = serde_json::json!(1_000_000);
    let err = crate::Compiled::from_json(&v.to_string()).err().expect("refused").to_string();
    assert!(err.contains("out of range"), "{err}");
    // Damaged: a pool node referring forwards.
    let mut v: serde_json::Value = serde_json::from_str(&saved).unwrap();
    v["system"]["pool"]["nodes"][0] = serde_json::json!({"Neg": 5});
    let err = crate::Compiled::from_json(&v.to_string()).err().expect("refused").to_string();
    assert!(err.contains("later expression"), "{err}");
    assert!(crate::Compiled::from_json("{").err().unwrap().to_string().contains("not a compiled vibc model"));
    // Errors in the source come back as located messages.
    let err = crate::Compiled::from_source("bad.vib", "model M\n  Reall x;\nend M;\n").err().expect("does not compile");
    assert!(err.messages[0].starts_with("bad.vib:2:3: error[E0201]"), "{err}");
}

/// A saved model says which format it is in and which vibc wrote it; a
/// file in another format — one from before formats were numbered, or a
/// later one — is refused with a message that names both formats and says
/// what to do, before its model is read.
#[test]
fn saved_models_carry_their_format_and_other_formats_are_refused() {
    let compiled = crate::Compiled::from_source("smd.vib", include_str!("../../examples/spring_mass_damper.vib"))
        .expect("compiles");
    let saved: serde_json::Value = serde_json::from_str(&compiled.to_json()).unwrap();
    assert_eq!(saved["format"], serde_json::json!(crate::compiled::FORMAT));
    assert_eq!(saved["vibc"], serde_json::json!(env!("CARGO_PKG_VERSION")));
    assert!(saved["model"].is_object() && saved["system"].is_object());
    // Before formats: the model and the system alone.
    let old = serde_json::json!({ "model": saved["model"], "system": saved["system"] }).to_string();
    let err = crate::Compiled::from_json(&old).err().expect("refused");
    assert!(matches!(err, crate::Error::Model(crate::error::ModelError::Format { found: None, .. })), "{err:?}");
    let text = err.to_string();
    assert!(text.contains("no numbered format") && text.contains("compile the model again"), "{text}");
    // Format 2, whose reduced outputs carried their names, and format 3,
    // whose variables carried `min` and `max` inline (this reader would
    // have dropped them): refused by number, not misread.
    for earlier in [2, 3] {
        let file = serde_json::json!({ "format": earlier, "vibc": "0.1.0", "model": saved["model"], "system": saved["system"] });
        let err = crate::Compiled::from_json(&file.to_string()).err().expect("refused");
        assert!(
            matches!(err, crate::Error::Model(crate::error::ModelError::Format { found: Some(f), .. }) if f == earlier),
            "{err:?}"
        );
    }
    // A later format whose model this vibc could not read at all.
    let later = serde_json::json!({ "format": 99, "vibc": "9.0.0", "model": 17, "system": [] }).to_string();
    let text = crate::Compiled::from_json(&later).err().expect("refused").to_string();
    assert!(text.contains("format 99 (saved by vibc 9.0.0)"), "{text}");
    assert!(text.contains(&format!("reads format {}", crate::compiled::FORMAT)), "{text}");
}

/// With `every_step`, the results are IDA's own steps: one row per step
/// (the start included), times strictly increasing up to the stop time,
/// each on the closed form of Example 1.
#[test]
fn every_internal_step_can_be_recorded() {
    let compiled = crate::Compiled::from_source("smd.vib", include_str!("../../examples/spring_mass_damper.vib"))
        .expect("compiles");
    let mut exp = compiled.experiment();
    exp.every_step = true;
    let r = compiled.simulate(&exp).expect("simulates");
    assert_eq!(r.times.len() as i64, r.stats.steps + 1, "the start and every step");
    assert!(r.times.windows(2).all(|w| w[1] > w[0]));
    assert_eq!(*r.times.last().unwrap(), 10.0);
    let exact = example1_closed_form();
    let s = r.column("mass.s").unwrap();
    let worst = r.times.iter().zip(&s).map(|(t, x)| (x - exact(*t)).abs()).fold(0.0, f64::max);
    assert!(worst < 2e-5, "{worst}");
}

/// A session advanced by its owner in uneven steps, through the step
/// source's event, gives what a run gives at the same times.
#[test]
fn sessions_advance_like_runs() {
    let src = r#"model S
  Real x(start = 0, fixed = true);
  Blocks.Step step(height = 2, startTime = 0.35);
equation
  der(x) = -x + step.y;
  annotation(experiment(StopTime = 1, Interval = 0.05));
end S;
"#;
    let compiled = crate::Compiled::from_source("s.vib", src).expect("compiles");
    let exp = compiled.experiment();
    let mut sim = compiled.simulator();
    let run = sim.run(&exp, &mut |_| {}).expect("runs");
    let mut session = sim.start(&exp).expect("starts");
    let k = session.names().iter().position(|n| n == "x").unwrap();
    let mut t = 0.0;
    for (i, dt) in [0.05, 0.2, 0.05, 0.3, 0.1, 0.3].iter().enumerate() {
        t += dt;
        session.advance_to(t).expect("advances");
        assert!((session.time() - t).abs() < 1e-12, "step {i}");
        // x = 2(1 − e^−(t − 0.35)) after the step, 0 before.
        let exact = if t <= 0.35 { 0.0 } else { 2.0 * (1.0 - (-(t - 0.35f64)).exp()) };
        assert!((session.values()[k] - exact).abs() < 1e-5, "x({t}) = {} against {exact}", session.values()[k]);
        if let Some(j) = run.times.iter().position(|rt| (rt - t).abs() < 1e-12) {
            assert!((session.values()[k] - run.row(j)[k]).abs() < 1e-6);
        }
    }
    assert_eq!(session.events, 1, "the step switched once");
    // Past the stop time: it stops there.
    session.advance_to(5.0).expect("advances");
    assert_eq!(session.time(), 1.0);
}

/// `initial()` holds while the initial conditions are solved: here it
/// changes the rate only then (k = 100 at the start, 2 after), so the run
/// follows x = e^(−2t), and the integration starts from a consistent point.
#[test]
fn initial_is_true_only_while_initializing() {
    let r = run("model I
           Real x(start = 1, fixed = true);
           Real k;
           Real y = if initial() then -1 else 1;
           Real z; // keeps the value y had at the initialization
         initial equation
           z = y;
         equation
           der(z) = 0;
           if initial() then
             k = 100;
           else
             k = 2;
           end if;
           der(x) = -k * x;
           annotation(experiment(StopTime = 1, Interval = 0.1));
         end I;");
    let x = r.column("x").expect("x");
    let k = r.column("k").expect("k");
    let y = r.column("y").expect("y");
    for (i, t) in r.times.iter().enumerate().skip(1) {
        assert!((x[i] - (-2.0 * t).exp()).abs() < 1e-5, "x({t}) = {}", x[i]);
        assert_eq!((k[i], y[i]), (2.0, 1.0), "at t = {t}");
    }
    // initial() was true when the initial equation z = y was solved.
    assert!(r.column("z").expect("z").iter().all(|z| *z == -1.0), "{:?}", r.column("z"));
}

/// An `if`-equation whose condition varies: u = 1 before t = 0.5, −1 after
/// (an event at the switch), so x = t, then 1 − t.
#[test]
fn an_if_equation_with_a_varying_condition_switches_at_its_event() {
    let r = run("model S
           Real x(start = 0, fixed = true);
           Real u;
         equation
           der(x) = u;
           if time < 0.5 then
             u = 1;
           else
             u = -1;
           end if;
           annotation(experiment(StopTime = 1, Interval = 0.05));
         end S;");
    let x = r.column("x").expect("x");
    for (i, t) in r.times.iter().enumerate() {
        let exact = if *t <= 0.5 { *t } else { 1.0 - t };
        assert!((x[i] - exact).abs() < 1e-6, "x({t}) = {}, expected {exact}", x[i]);
    }
}

/// `sample(start, interval)` is true at the events start + i·interval,
/// i = 0, 1, … (the ticks before the start skipped, one at the start
/// firing right after the initialization), and false at every output row
/// (it is true only during the event's iteration). Two samples that tick
/// together fire in one event. Counted here from the definition.
#[test]
fn sample_ticks_at_start_plus_multiples_of_its_interval() {
    let r = crate::tests::run_configured(
        "model S
           parameter Real T = 0.25;
           Integer n(start = 0, fixed = true);
           Integer m(start = 0, fixed = true);
           discrete Real tn(start = -1, fixed = true);
           discrete Real held(start = 0, fixed = true);
           Boolean trig;
           Real x(start = 1, fixed = true);
         equation
           der(x) = -x;
           trig = sample(0, T);
           when trig then
             n = pre(n) + 1;
             tn = time;
             held = x;
           end when;
           when sample(-0.1, 0.3) then
             m = pre(m) + 1;
           end when;
           annotation(experiment(StopTime = 2, Interval = 0.01));
         end S;",
        &[],
        |exp| exp.log_events = true,
    );
    let (t_, n, m) = (0.25, r.column("n").expect("n"), r.column("m").expect("m"));
    let (tn, held, trig) =
        (r.column("tn").expect("tn"), r.column("held").expect("held"), r.column("trig").expect("trig"));
    let ticks_n: Vec<f64> = (0..=8).map(|i| i as f64 * t_).collect();
    let ticks_m: Vec<f64> = (1..=7).map(|i| -0.1 + 0.3 * i as f64).collect();
    for (i, t) in r.times.iter().enumerate() {
        assert_eq!(trig[i], 0.0, "sample is false between events (t = {t})");
        if ticks_n.iter().chain(&ticks_m).any(|k| (t - k).abs() < 1e-9) {
            continue; // the two rows of an event: before and after
        }
        let (want_n, want_m) = ((t / t_).floor() + 1.0, ((t + 0.1) / 0.3).floor());
        assert_eq!((n[i], m[i]), (want_n, want_m), "ticks up to t = {t}");
        let last = (t / t_).floor() * t_;
        assert!((tn[i] - last).abs() < 1e-12, "the last tick before {t}: {} (want {last})", tn[i]);
        assert!((held[i] - (-last).exp()).abs() < 1e-5, "x at the last tick before {t}");
    }
    let times = |var: &str| -> Vec<f64> {
        r.event_log.iter().filter(|e| e.changed.iter().any(|c| c.0 == var)).map(|e| e.time).collect()
    };
    let (at_n, at_m) = (times("n"), times("m"));
    assert_eq!((at_n.len(), at_m.len()), (ticks_n.len(), ticks_m.len()), "{at_n:?} {at_m:?}");
    for (got, want) in at_n.iter().zip(&ticks_n).chain(at_m.iter().zip(&ticks_m)) {
        assert!((got - want).abs() < 1e-12, "a tick at {got}, want {want}");
    }
    // t = 0.5 and 2.0 are ticks of both: one event each.
    let both: Vec<f64> = at_n.iter().filter(|t| at_m.contains(t)).copied().collect();
    assert_eq!(both.len(), 2, "{both:?}");
}

/// A model with events and no state runs (IDA integrates a placeholder
/// state, `der(p) = 0`, for its clock): a counter of `sample(0, 0.1)`
/// ticks counts them at every row, and a band-limited noise source alone
/// gives the signal it gives beside a state (the same seed, the same
/// numbers at every row).
#[test]
fn a_model_with_events_and_no_state_runs_on_a_placeholder() {
    let r = run("model Counter
           Integer k(start = 0, fixed = true);
           discrete Real last(start = -1, fixed = true);
         equation
           when sample(0, 0.1) then
             k = pre(k) + 1;
             last = time;
           end when;
           annotation(experiment(StopTime = 1, Interval = 0.05));
         end Counter;");
    let (k, last) = (r.column("k").expect("k"), r.column("last").expect("last"));
    let ticks: Vec<f64> = (0..=10).map(|i| i as f64 * 0.1).collect();
    let mut compared = 0;
    for (i, t) in r.times.iter().enumerate() {
        if ticks.iter().any(|x| (t - x).abs() < 1e-9) {
            continue; // the rows before and after a tick
        }
        let want = (t / 0.1).floor();
        assert_eq!(k[i], want + 1.0, "ticks up to t = {t}");
        assert!((last[i] - want * 0.1).abs() < 1e-12, "the last tick before t = {t}: {}", last[i]);
        compared += 1;
    }
    assert_eq!(compared, 10, "the rows between the ticks");
    assert_eq!(*k.last().expect("rows"), 11.0, "the tick at the stop time");
    let noise = |with_state: &str| {
        let r = run(&format!(
            "model N
               Blocks.BandLimitedNoise noise(bandwidth = 50, noisePower = 0.02);
               {with_state}
               annotation(experiment(StopTime = 1, Interval = 0.01));
             end N;"
        ));
        (r.times.clone(), r.column("noise.y").expect("noise.y"))
    };
    let alone = noise("");
    let beside = noise("Real x(start = 0, fixed = true);\n equation\n der(x) = noise.y - x;");
    assert_eq!(alone.0, beside.0, "the same rows");
    assert_eq!(alone.1, beside.1, "the same signal");
    assert!(alone.1.iter().any(|v| *v != 0.0), "a signal");
}

/// A `sample` whose interval is not positive stops the run before it
/// starts, with the assert the lowering adds (on parameters: E0308).
#[test]
fn a_sample_interval_that_is_not_positive_is_an_error() {
    let src = "model Z\n  Integer n(start = 0, fixed = true);\nequation\n  when sample(0, 0) then\n    n = pre(n) + 1;\n  end when;\nend Z;\n";
    let c = compile_bytes("z.vib", src.as_bytes(), &Options::default());
    let model = c.model.expect("model");
    let sys = vib_compiler::reduce_model(&model, &mut Vec::new()).expect("reduces");
    let failure = simulate(&model, sys, &Experiment::of(&model)).expect_err("refused");
    assert_eq!(failure.error.code(), "E0308");
    assert!(
        failure.error.to_string().contains("interval of `sample(start, interval)` must be positive"),
        "{}",
        failure.error
    );
}

/// A warning-level assert on variables: the run goes on to the end and
/// W0507 says when the condition first became false (x = t passes 0.5).
#[test]
fn a_warning_level_assert_is_a_warning_and_the_run_goes_on() {
    let r = run("model W
           Real x = time;
         equation
           assert(x < 0.5, \"x passed 0.5\", level = AssertionLevel.warning);
           annotation(experiment(StopTime = 1, Interval = 0.1));
         end W;");
    assert_eq!(*r.times.last().expect("rows"), 1.0);
    let w = r.warnings.iter().find(|d| d.code == "W0507").expect("W0507");
    assert!(w.message.contains("x passed 0.5") && w.message.contains("t = 0.5"), "{}", w.message);
    // The same assert at the error level stops the run there.
    let opts = Options::default();
    let src = "model E\n  Real x = time;\nequation\n  assert(x < 0.5, \"x passed 0.5\");\n  annotation(experiment(StopTime = 1, Interval = 0.1));\nend E;\n";
    let c = compile_bytes("e.vib", src.as_bytes(), &opts);
    let model = c.model.expect("model");
    let sys = vib_compiler::reduce_model(&model, &mut Vec::new()).expect("reduces");
    let failure = simulate(&model, sys, &Experiment::of(&model)).expect_err("the assert stops the run");
    assert_eq!(failure.error.code(), "E0507");
}

/// `terminal()` is false until the run reaches its stop time, then true:
/// the last row is solved again with it (an algebraic unknown, z, and an
/// observed one, y, both change there; the states do not).
#[test]
fn terminal_is_true_only_at_the_end() {
    let r = run("model T
           Real x(start = 0, fixed = true);
           Real y = if terminal() then 1 else 0;
           Real z;
         equation
           der(x) = 1;
           z = if terminal() then 2 * x else x;
           annotation(experiment(StopTime = 1, Interval = 0.25));
         end T;");
    let (x, y, z) = (r.column("x").expect("x"), r.column("y").expect("y"), r.column("z").expect("z"));
    let last = r.times.len() - 1;
    assert_eq!(r.times.len(), 5, "one row per output point, the last one replaced");
    for i in 0..last {
        assert_eq!(y[i], 0.0);
        assert!((z[i] - x[i]).abs() < 1e-9, "z({}) = {}", r.times[i], z[i]);
    }
    assert!(
        (x[last] - 1.0).abs() < 1e-6 && y[last] == 1.0 && (z[last] - 2.0).abs() < 1e-6,
        "{} {} {}",
        x[last],
        y[last],
        z[last]
    );
}

/// A matrix ODE x' = −M x, M = [2 0; 1 3], x(0) = {1, 1}: x₁ = e^(−2t),
/// x₂ = −e^(−2t) + 2 e^(−3t) (derived by hand: x₂' + 3x₂ = −e^(−2t)); and
/// z' = rate(z) through a straight-line function (inlined) whose default
/// rate is a package constant: z = e^(−1.5t).
#[test]
fn matrix_equations_and_inlined_functions_match_their_closed_forms() {
    let r = run("package P
           constant Real k0 = 1.5;
           function rate
             input Real x;
             input Real k = k0;
             output Real y;
           algorithm
             y := -k*x;
           end rate;
         end P;
         model A
           parameter Real M[2, 2] = [2, 0; 1, 3];
           Real x[2](each start = 1, each fixed = true);
           Real z(start = 1, fixed = true);
         equation
           der(x) = -M*x;
           der(z) = P.rate(z);
           annotation(experiment(StopTime = 1, Interval = 0.1));
         end A;");
    let (x1, x2, z) = (r.column("x[1]").expect("x1"), r.column("x[2]").expect("x2"), r.column("z").expect("z"));
    for (i, t) in r.times.iter().enumerate() {
        let e2 = (-2.0 * t).exp();
        assert!((x1[i] - e2).abs() < 1e-5, "x1({t}) = {}", x1[i]);
        assert!((x2[i] - (-e2 + 2.0 * (-3.0 * t).exp())).abs() < 1e-5, "x2({t}) = {}", x2[i]);
        assert!((z[i] - (-1.5 * t).exp()).abs() < 1e-5, "z({t}) = {}", z[i]);
    }
}

/// A function with a loop runs on the tape, and its derivative (built
/// from the body) drives the Newton iterations: z' = −decay(z) with
/// decay(z) = Σᵢ₌₁ⁿ z/n = z through a `while` loop, so z = e^(−t); and
/// x' = −g(x) with g(x) = x³ computed by a `for` loop (x(0) = 1:
/// x = 1/√(1 + 2t)).
#[test]
fn run_time_function_calls_match_their_closed_forms() {
    let r = run("function decay
           input Real z;
           input Integer n = 4;
           output Real y = 0;
         protected
           Integer i = 0;
         algorithm
           while i < n loop
             i := i + 1;
             y := y + z/n;
           end while;
         end decay;
         function cube
           input Real x;
           output Real y = 1;
         algorithm
           for k in 1:3 loop
             y := y*x;
           end for;
         end cube;
         model M
           Real z(start = 1, fixed = true);
           Real x(start = 1, fixed = true);
           Real w;
         equation
           der(z) = -decay(z);
           der(x) = -cube(x);
           w + cube(w) = 2;
           annotation(experiment(StopTime = 1, Interval = 0.1));
         end M;");
    let (z, x, w) = (r.column("z").expect("z"), r.column("x").expect("x"), r.column("w").expect("w"));
    for (i, t) in r.times.iter().enumerate() {
        assert!((z[i] - (-t).exp()).abs() < 1e-5, "z({t}) = {}", z[i]);
        assert!((x[i] - 1.0 / (1.0 + 2.0 * t).sqrt()).abs() < 1e-5, "x({t}) = {}", x[i]);
        // w + w³ = 2 has the one real root w = 1 (an algebraic loop
        // through the call, solved by Newton with the call's derivative).
        assert!((w[i] - 1.0).abs() < 1e-8, "w({t}) = {}", w[i]);
    }
}

/// A function that fails during the run (its assert) stops the run with
/// the function's message and arguments; the rows before are kept.
#[test]
fn a_function_failing_at_run_time_names_itself_and_its_arguments() {
    let src = "function root
           input Real x;
           output Real y;
         algorithm
           assert(x >= 0, \"root of a negative number\");
           y := sqrt(x);
           for i in 1:1 loop
             y := y;
           end for;
         end root;
         model M
           Real x(start = 1, fixed = true);
           Real y;
         equation
           der(x) = -1;
           y = root(x);
           annotation(experiment(StopTime = 2, Interval = 0.1));
         end M;";
    let opts = Options::default();
    let c = compile_bytes("t.vib", src.as_bytes(), &opts);
    let model = c.model.expect("model");
    let sys = vib_compiler::reduce_model(&model, &mut Vec::new()).expect("reduces");
    let exp = Experiment::of(&model);
    let Err(f) = simulate(&model, sys, &exp) else { panic!("x < 0 after t = 1 must fail the run") };
    let d = &f.error.diagnostic;
    assert!(
        d.message.contains("the function `root` failed: assertion failed: root of a negative number"),
        "{}",
        d.message
    );
    assert!(d.notes.iter().any(|n| n.starts_with("in root(x = -")), "{:?}", d.notes);
    // x = 1 − t: the run gets to t = 1 and not much beyond.
    let last = *f.partial.times.last().expect("rows before the failure");
    assert!((0.9..=1.1).contains(&last), "stopped at {last}");
}

/// A session of a hybrid model whose input is set as it goes (what the C
/// API and a co-simulation FMU do): setting the input is an event, so the
/// `when` on `u > 0.5` fires when the input rises past 0.5, not when it
/// stays above or falls. Between the changes, x integrates the held
/// level: x(4) = 2·1 + 2·1 + 1·1 = 5 by hand.
#[test]
fn setting_an_input_of_a_hybrid_model_is_an_event() {
    let src = "model Latch
  input Real u(start = 0);
  Real x(start = 0, fixed = true);
  discrete Real level(start = 0);
  Integer count(start = 0);
equation
  der(x) = level;
  when u > 0.5 then
    level = u;
    count = pre(count) + 1;
  end when;
  annotation(experiment(StopTime = 4));
end Latch;
";
    let c = crate::Compiled::from_source("latch.vib", src).expect("compiles");
    let id = |n: &str| vib_compiler::VarId(c.model.variables.iter().position(|v| v.name == n).unwrap() as u32);
    let u = id("u");
    let mut exp = c.experiment();
    exp.solver.rtol = 1e-9;
    let mut sim = c.simulator();
    assert!(sim.is_hybrid());
    let mut session = sim.start(&exp).expect("starts");
    let col = |s: &crate::Session, n: &str| s.names().iter().position(|m| m == n).unwrap();
    let (x, level, count) = (col(&session, "x"), col(&session, "level"), col(&session, "count"));
    let at = |session: &mut crate::Session, t: f64| {
        session.advance_to(t).expect("advances");
        let v = session.values();
        (v[x], v[level], v[count])
    };
    assert_eq!(at(&mut session, 1.0), (0.0, 0.0, 0.0));
    session.set_input(u, 2.0).expect("an input");
    let (x2, l2, n2) = at(&mut session, 2.0);
    assert!((x2 - 2.0).abs() < 1e-7 && l2 == 2.0 && n2 == 1.0, "{x2} {l2} {n2}");
    session.set_input(u, 3.0).expect("an input");
    session.set_input(u, 0.0).expect("an input");
    let (x3, l3, n3) = at(&mut session, 3.0);
    assert!(
        (x3 - 4.0).abs() < 1e-7 && l3 == 2.0 && n3 == 1.0,
        "staying above or falling fires nothing: {x3} {l3} {n3}"
    );
    session.set_input(u, 1.0).expect("an input");
    let (x4, l4, n4) = at(&mut session, 4.0);
    assert!((x4 - 5.0).abs() < 1e-7 && l4 == 1.0 && n4 == 2.0, "{x4} {l4} {n4}");
}

/// The CSV's number formatter gives what Rust's formatting twice gives
/// (`{x}` and `{x:e}`, the shorter), over a million random bit patterns,
/// decimals of every magnitude, and the special values — except where
/// the exact value lies halfway between two shortest decimals: Rust
/// rounds the last digit up, zmij to even. There the two must have the
/// same length, differ in the last digit only, and both read back to `x`.
#[test]
fn numbers_are_formatted_as_the_two_formattings_give() {
    let shortest_by_two = |x: f64| {
        let plain = format!("{x}");
        let exp = format!("{x:e}");
        if x.is_finite() && exp.len() < plain.len() {
            exp
        } else {
            plain
        }
    };
    let mut line = String::new();
    let mut ties = 0;
    let mut checked = 0;
    let mut check = |x: f64| {
        line.clear();
        line.push_str("prefix,");
        crate::simulate::push_shortest(&mut line, x);
        let (ours, rusts) = (&line[7..], shortest_by_two(x));
        assert_eq!(crate::simulate::shortest(x), ours);
        checked += 1;
        if ours != rusts {
            let last_digit = |s: &str| s.rfind(|c: char| c.is_ascii_digit() && c != '0').unwrap_or(0);
            let at = last_digit(&rusts);
            assert!(
                ours.len() == rusts.len() && ours[..at] == rusts[..at] && ours[at + 1..] == rusts[at + 1..],
                "{x:?}: {ours} against {rusts}"
            );
            assert_eq!(ours.parse::<f64>().map(f64::to_bits), Ok(x.to_bits()), "{ours} does not read back");
            ties += 1;
        }
    };
    let mut bits: u64 = 0x2545_f491_4f6c_dd1d;
    for _ in 0..1_000_000 {
        bits ^= bits << 13;
        bits ^= bits >> 7;
        bits ^= bits << 17;
        check(f64::from_bits(bits));
    }
    for e in -320..=310 {
        for m in [1.0, 1.5, 2.5, 9.999999999999999, 1.2345678901234567, 7.0] {
            let x: f64 = format!("{m}e{e}").parse().unwrap();
            check(x);
            check(-x);
        }
    }
    for x in [
        0.0,
        -0.0,
        1.0,
        10.0,
        100.0,
        0.1,
        0.01,
        123456.0,
        1e15,
        1e16,
        1e17,
        1e21,
        1e-5,
        1e-7,
        f64::MAX,
        f64::MIN_POSITIVE,
        5e-324,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ] {
        check(x);
    }
    // Ties need 17 digits and an exact value ending in 5 at the 18th.
    assert!(ties * 1000 < checked, "{ties} of {checked} differ from Rust's digits");
}

/// The initial point found from the initialization alone
/// (`initial_point_only`, what `linearize` and `modes` use for a model
/// without events of its own) is the simulator's, to the bit: for the
/// examples, one of them with a parameter and a start value changed at
/// run time, and a nonlinear pendulum started at rest by an initial
/// equation (its initialization a Newton iteration). A model with a
/// `when`-equation gets none: its initial point needs the simulator.
#[test]
fn the_initial_point_without_a_simulator_is_the_simulators() {
    let hanging = r#"model Hanging
  parameter Real L = 0.5;
  parameter Real g = 9.81;
  Real phi(start = 0.3);
  Real w;
  Real x;
  Real y;
initial equation
  der(w) = 0;
  der(phi) = 0.2;
equation
  x = L * sin(phi);
  y = -L * cos(phi);
  der(phi) = w;
  der(w) = -g / L * sin(phi) - 0.4 * w + 1.0;
end Hanging;
"#;
    let models = [
        ("smd.vib", include_str!("../../examples/spring_mass_damper.vib")),
        ("pendulum.vib", include_str!("../../examples/spring_pendulum.vib")),
        ("chain.vib", include_str!("../../examples/mass_chain.vib")),
        ("turbine.vib", include_str!("../../examples/wind_turbine.vib")),
        ("damping.vib", include_str!("../../examples/damping_comparison.vib")),
        ("hanging.vib", hanging),
    ];
    for (name, src) in models {
        let c = crate::Compiled::from_source(name, src).unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut exp = c.experiment();
        if name == "smd.vib" {
            exp.parameters.push((c.parameter("springDamper.c").expect("a parameter"), 1500.0));
            exp.starts.push((c.start_value("mass.s").expect("a start value").0, -0.02));
        }
        let full = c.simulator().initial_point(&exp).unwrap_or_else(|e| panic!("{name}: {e:?}"));
        let mut sys = c.system.clone();
        let light = crate::solve::simulate::initial_point_only(&c.model, &mut sys, &exp)
            .unwrap_or_else(|| panic!("{name}: a continuous model"))
            .unwrap_or_else(|e| panic!("{name}: {e:?}"));
        assert!(full.1.iter().chain(&full.2).all(|x| x.is_finite()), "{name}: {full:?}");
        assert_eq!(full, light, "{name}");
    }
    let when = r#"model Counter
  Real x(start = 0, fixed = true);
  discrete Integer n(start = 0, fixed = true);
equation
  der(x) = 1;
  when x > 0.5 then
    n = pre(n) + 1;
  end when;
end Counter;
"#;
    let c = crate::Compiled::from_source("counter.vib", when).expect("compiles");
    let mut sys = c.system.clone();
    assert!(crate::solve::simulate::initial_point_only(&c.model, &mut sys, &c.experiment()).is_none());
}
