//! Numerical tests of the component library (`stdlib/*.vib`) and of the
//! seed's examples (`examples/*.vib`). Every expected value is derived here,
//! from a closed form or an independent integration, never copied from the
//! program's output.

use crate::simulate::{simulate, Experiment, Results};
use std::f64::consts::PI;
use vib_compiler::{compile_bytes, Options};

fn run(src: &str) -> Results {
    run_with(src, &[], None)
}

/// Simulates with `--set` overrides and, if given, a dense/sparse limit.
fn run_with(src: &str, overrides: &[&str], dense_limit: Option<usize>) -> Results {
    run_opts(src, overrides, dense_limit, true)
}

/// A model without states (all motion prescribed) needs its algebraic
/// unknowns in IDA's error test: otherwise nothing limits the step, and the
/// outputs between IDA's steps are interpolated far from the solution (see
/// `a_model_without_states_is_output_accurately`).
fn run_all_algebraic(src: &str) -> Results {
    run_opts(src, &[], None, false)
}

fn run_opts(src: &str, overrides: &[&str], dense_limit: Option<usize>, suppress_algebraic_error: bool) -> Results {
    crate::tests::run_configured(src, overrides, |exp| {
        if let Some(l) = dense_limit {
            exp.solver.dense_limit = l;
        }
        exp.solver.suppress_algebraic_error = suppress_algebraic_error;
    })
}

/// Compiles a model and returns whether it is balanced, and the message and
/// hint of each diagnostic.
fn check(src: &str) -> (bool, Vec<String>) {
    let c = compile_bytes("t.vib", src.as_bytes(), &Options { model: None, overrides: vec![], ..Default::default() });
    (
        c.balanced,
        c.diagnostics.iter().map(|d| format!("{} / {}", d.message, d.hint.clone().unwrap_or_default())).collect(),
    )
}

fn col(r: &Results, name: &str) -> Vec<f64> {
    r.column(name).unwrap_or_else(|| panic!("no column {name}"))
}

/// The largest |column(t) - want(t)| over the output times.
fn max_err(r: &Results, name: &str, want: impl Fn(f64) -> f64) -> f64 {
    let c = col(r, name);
    r.times.iter().zip(&c).map(|(t, v)| (v - want(*t)).abs()).fold(0.0, f64::max)
}

fn assert_close(r: &Results, name: &str, tol: f64, want: impl Fn(f64) -> f64) {
    let e = max_err(r, name, want);
    assert!(e < tol, "{name}: largest deviation {e} (tolerance {tol})");
}

/// Free response of x'' + 2σx' + ωn²(x - xe) = 0 from (x0, v0) at τ = 0, for
/// an underdamped system (σ < ωn): position and velocity at τ.
fn damped(x0: f64, v0: f64, xe: f64, sigma: f64, wn: f64, tau: f64) -> (f64, f64) {
    let wd = (wn * wn - sigma * sigma).sqrt();
    let a = x0 - xe;
    let b = (v0 + sigma * a) / wd;
    let e = (-sigma * tau).exp();
    let (c, s) = ((wd * tau).cos(), (wd * tau).sin());
    let x = xe + e * (a * c + b * s);
    let v = e * (-sigma * (a * c + b * s) + (-a * wd * s + b * wd * c));
    (x, v)
}

/// A classical fourth-order Runge–Kutta integration of y' = f(t, y) with a
/// fixed step, sampled at the given times.
fn rk4<const N: usize>(f: impl Fn(f64, &[f64; N]) -> [f64; N], y0: [f64; N], times: &[f64], h: f64) -> Vec<[f64; N]> {
    let mut out = Vec::with_capacity(times.len());
    let (mut t, mut y) = (times[0], y0);
    for &target in times {
        while t < target - 1e-12 {
            let dt = h.min(target - t);
            let k1 = f(t, &y);
            let mut tmp = y;
            for i in 0..N {
                tmp[i] = y[i] + 0.5 * dt * k1[i];
            }
            let k2 = f(t + 0.5 * dt, &tmp);
            for i in 0..N {
                tmp[i] = y[i] + 0.5 * dt * k2[i];
            }
            let k3 = f(t + 0.5 * dt, &tmp);
            for i in 0..N {
                tmp[i] = y[i] + dt * k3[i];
            }
            let k4 = f(t + dt, &tmp);
            for i in 0..N {
                y[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            t += dt;
        }
        out.push(y);
    }
    out
}

// ------------------------------------------------------- models without states

/// A model with no states: `y = sin(2πt)` output every 0.01 s. The
/// compiler gives y explicitly, so nothing is integrated and y is exact.
#[test]
fn a_model_without_states_is_output_accurately() {
    let src = r#"model NoStates
  Real y;
equation
  y = sin(2*pi*time);
  annotation(experiment(StopTime = 2, Interval = 0.01));
end NoStates;
"#;
    let r = run(src);
    assert_eq!(r.times.len(), 201);
    assert_close(&r, "y", 1e-12, |t| (2.0 * PI * t).sin());
}

/// No states, but an implicit (nonlinear) algebraic unknown: y³ + y =
/// sin(2πt). IDA integrates it; with no states the algebraic unknown must
/// stay in the error test, or IDA strides past the output points and
/// interpolates (y(0.2) came out 0.863 instead of 0.951 before).
#[test]
fn a_model_without_states_with_an_implicit_unknown() {
    let src = r#"model Cubic
  Real y;
equation
  y^3 + y = sin(2*pi*time);
  annotation(experiment(StopTime = 2, Interval = 0.01));
end Cubic;
"#;
    let r = run(src);
    // The real root of y³ + y − s, by Newton's method, here in the test.
    let root = |s: f64| {
        let mut y = s;
        for _ in 0..50 {
            y -= (y * y * y + y - s) / (3.0 * y * y + 1.0);
        }
        y
    };
    assert_close(&r, "y", 1e-4, |t| root((2.0 * PI * t).sin()));
}

/// The workaround the library tests use for prescribed motion (algebraic
/// unknowns in the error test) gives the same answer.
#[test]
fn a_model_without_states_with_algebraic_error_test() {
    let src = r#"model NoStates
  Real y;
equation
  y = sin(2*pi*time);
  annotation(experiment(StopTime = 2, Interval = 0.01));
end NoStates;
"#;
    let r = run_all_algebraic(src);
    assert_close(&r, "y", 1e-4, |t| (2.0 * PI * t).sin());
}

// ---------------------------------------------------------------- Blocks

/// Every new block against its formula: a ramp (with offset and start time)
/// feeds a gain, a sum, a product, a feedback and an integrator; a cosine
/// is the other operand.
#[test]
fn blocks_follow_their_formulas() {
    let r = run(r#"
model B
  Blocks.Ramp ramp(height = 2, duration = 1, offset = 0.5, startTime = 0.2);
  Blocks.CosineSource cs(amplitude = 2, f = 0.5, phase = 0.3, offset = -0.1, startTime = 0.1);
  Blocks.Gain gain(k = 3);
  Blocks.Add add(k1 = 2, k2 = -1);
  Blocks.Add sum "default gains 1";
  Blocks.Product prod;
  Blocks.Feedback fb;
  Blocks.Integrator integ(k = 2, y_start = 1);
  Blocks.Integrator plain;
equation
  connect(ramp.y, gain.u);
  connect(ramp.y, add.u1);
  connect(cs.y, add.u2);
  connect(ramp.y, sum.u1);
  connect(cs.y, sum.u2);
  connect(ramp.y, prod.u1);
  connect(cs.y, prod.u2);
  connect(gain.y, fb.u1);
  connect(cs.y, fb.u2);
  connect(ramp.y, integ.u);
  connect(cs.y, plain.u);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-9));
end B;
"#);
    let ramp = |t: f64| {
        0.5 + if t < 0.2 {
            0.0
        } else if t < 1.2 {
            2.0 * (t - 0.2)
        } else {
            2.0
        }
    };
    let w = 2.0 * PI * 0.5;
    let cs = |t: f64| -0.1 + if t < 0.1 { 0.0 } else { 2.0 * (w * (t - 0.1) + 0.3).cos() };
    // ∫ramp from 0 to t and ∫cs from 0 to t, by hand.
    let int_ramp = |t: f64| {
        0.5 * t
            + if t < 0.2 {
                0.0
            } else if t < 1.2 {
                (t - 0.2).powi(2)
            } else {
                1.0 + 2.0 * (t - 1.2)
            }
    };
    let int_cs = |t: f64| -0.1 * t + if t < 0.1 { 0.0 } else { 2.0 / w * ((w * (t - 0.1) + 0.3).sin() - 0.3f64.sin()) };
    // Algebraic outputs are IDA's interpolation between its steps.
    assert_close(&r, "ramp.y", 1e-6, ramp);
    assert_close(&r, "cs.y", 1e-6, cs);
    assert_close(&r, "gain.y", 1e-6, |t| 3.0 * ramp(t));
    assert_close(&r, "add.y", 1e-6, |t| 2.0 * ramp(t) - cs(t));
    assert_close(&r, "sum.y", 1e-6, |t| ramp(t) + cs(t));
    assert_close(&r, "prod.y", 1e-6, |t| ramp(t) * cs(t));
    assert_close(&r, "fb.y", 1e-6, |t| 3.0 * ramp(t) - cs(t));
    assert_close(&r, "integ.y", 1e-6, |t| 1.0 + 2.0 * int_ramp(t));
    assert_close(&r, "plain.y", 1e-6, int_cs);
    // Ramp: two corners; cosine: one start; all exact events.
    assert_eq!(r.events, 3);
}

// --------------------------------------------------------- Translational

/// Position drives a mass through a force sensor: the mass follows
/// s_ref = 0.1 sin(2πt) exactly, the sensors read back position, speed and
/// acceleration, and the force sensor reads m·a.
#[test]
fn translational_position_source_and_sensors() {
    let r = run_all_algebraic(
        r#"
model T
  import Translational.*;
  Position pos;
  Blocks.SineSource sine(amplitude = 0.1, f = 1);
  Mass mass(m = 2, L = 0.2);
  ForceSensor fs;
  SpeedSensor vs;
  PositionSensor ps;
  AccSensor acc;
equation
  connect(sine.y, pos.s_ref);
  connect(pos.flange, fs.flange_a);
  connect(fs.flange_b, mass.flange_a);
  connect(mass.flange_b, vs.flange);
  connect(mass.flange_b, ps.flange);
  connect(mass.flange_b, acc.flange);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-8));
end T;
"#,
    );
    let w = 2.0 * PI;
    assert_close(&r, "mass.s", 1e-9, |t| 0.1 * (w * t).sin() + 0.1);
    assert_close(&r, "ps.s", 1e-9, |t| 0.1 * (w * t).sin() + 0.2);
    assert_close(&r, "vs.v", 1e-6, |t| 0.1 * w * (w * t).cos());
    assert_close(&r, "pos.v", 1e-6, |t| 0.1 * w * (w * t).cos());
    assert_close(&r, "acc.a", 1e-5, |t| -0.1 * w * w * (w * t).sin());
    // The sensor reads the cut force on its flange_a, which here pushes the mass.
    assert_close(&r, "fs.f", 1e-5, |t| -2.0 * 0.1 * w * w * (w * t).sin());
    // The sensors take no force.
    assert_close(&r, "mass.flange_b.f", 1e-12, |_| 0.0);
}

/// Speed (ramp reference) and Accelerate (constant reference) sources:
/// the flange positions are the integrals, and the force that accelerates a
/// 1 kg mass at 3 m/s² is 3 N.
#[test]
fn translational_speed_and_accelerate_sources() {
    let r = run(r#"
model T2
  import Translational.*;
  Speed sp(s(start = 0.5, fixed = true));
  Blocks.Ramp r(height = 2, duration = 1);
  Mass mass(m = 4);
  Accelerate ac(s(start = 1, fixed = true), v(start = -1, fixed = true));
  Blocks.Constant k(k = 3);
  Mass m2(m = 1);
equation
  connect(r.y, sp.v_ref);
  connect(sp.flange, mass.flange_a);
  connect(k.y, ac.a_ref);
  connect(ac.flange, m2.flange_a);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-8));
end T2;
"#);
    let s = |t: f64| 0.5 + if t < 1.0 { t * t } else { 1.0 + 2.0 * (t - 1.0) };
    assert_close(&r, "sp.s", 1e-6, s);
    assert_close(&r, "mass.s", 1e-6, s);
    assert_close(&r, "mass.v", 1e-6, |t| if t < 1.0 { 2.0 * t } else { 2.0 });
    assert_close(&r, "m2.s", 1e-6, |t| 1.0 - t + 1.5 * t * t);
    assert_close(&r, "m2.v", 1e-6, |t| -1.0 + 3.0 * t);
    assert_close(&r, "ac.flange.f", 1e-6, |_| -3.0);
    // The speed source pushes the 4 kg mass at 2 m/s² during the ramp, then not at all.
    let f = col(&r, "sp.flange.f");
    for (t, f) in r.times.iter().zip(&f) {
        if (*t - 1.0).abs() > 0.02 {
            let want = if *t < 1.0 { -8.0 } else { 0.0 };
            assert!((f - want).abs() < 1e-4, "sp.flange.f({t}) = {f}, want {want}");
        }
    }
}

/// A Mass-Spring driven through a ForceSensor by a ConstantForce: the
/// sensor's unconnected twin reads zero, and the oscillation is the SDOF
/// closed form about the static deflection F/c.
#[test]
fn translational_unconnected_sensor_reads_zero_and_constant_force() {
    let r = run(r#"
model T3
  import Translational.*;
  Fixed wall;
  Spring spring(c = 400, s_rel0 = 0.1);
  Mass mass(m = 1, s(start = 0.1, fixed = true), v(start = 0, fixed = true));
  ForceSensor loose "flange_b left unconnected";
  ConstantForce push(f_constant = 20);
equation
  connect(wall.flange, spring.flange_a);
  connect(spring.flange_b, mass.flange_a);
  connect(mass.flange_b, push.flange);
  connect(mass.flange_a, loose.flange_a);
  annotation(experiment(StopTime = 1, Interval = 0.01, Tolerance = 1e-9));
end T3;
"#);
    assert_close(&r, "loose.f", 1e-9, |_| 0.0);
    // x'' = -400 (x - 0.1) + 20: equilibrium 0.15, ωn = 20.
    assert_close(&r, "mass.s", 1e-6, |t| damped(0.1, 0.0, 0.15, 0.0, 20.0, t).0);
    assert_close(&r, "loose.flange_b.s", 1e-6, |t| damped(0.1, 0.0, 0.15, 0.0, 20.0, t).0);
}

// ------------------------------------------------------------ Rotational

/// Inertia on a rotational SpringDamper to a Fixed, released from 0.1 rad
/// and hit by a 1 N·m torque step at 0.5 s: the damped oscillator closed
/// form, piecewise; the angle and speed sensors read it back.
#[test]
fn rotational_inertia_spring_damper_matches_the_closed_form() {
    let r = run(r#"
model R
  import Rotational.*;
  Fixed fixed(phi0 = 0.02);
  SpringDamper sd(c = 100, d = 2, phi_rel0 = -0.02);
  Inertia inertia(J = 0.5, phi(start = 0.1, fixed = true), w(start = 0, fixed = true));
  Torque torque;
  Blocks.Step step(height = 1, startTime = 0.5);
  AngleSensor as;
  SpeedSensor ws;
equation
  connect(fixed.flange, sd.flange_a);
  connect(sd.flange_b, inertia.flange_a);
  connect(inertia.flange_b, torque.flange);
  connect(step.y, torque.tau);
  connect(inertia.flange_b, as.flange);
  connect(inertia.flange_b, ws.flange);
  annotation(experiment(StopTime = 3, Interval = 0.01, Tolerance = 1e-9));
end R;
"#);
    // J φ'' + d φ' + c (φ - φ0 - φrel0) = τ: σ = d/(2J), ωn = √(c/J); the
    // spring is relaxed at φ = 0.02 - 0.02 = 0.
    let (sigma, wn) = (2.0 / (2.0 * 0.5), (100.0f64 / 0.5).sqrt());
    let (x1, v1) = damped(0.1, 0.0, 0.0, sigma, wn, 0.5);
    let exact = |t: f64| {
        if t <= 0.5 {
            damped(0.1, 0.0, 0.0, sigma, wn, t)
        } else {
            damped(x1, v1, 1.0 / 100.0, sigma, wn, t - 0.5)
        }
    };
    assert_close(&r, "inertia.phi", 2e-6, |t| exact(t).0);
    assert_close(&r, "as.phi", 2e-6, |t| exact(t).0);
    assert_close(&r, "ws.w", 1e-4, |t| exact(t).1);
    assert_close(&r, "sd.tau", 1e-3, |t| 100.0 * exact(t).0 + 2.0 * exact(t).1);
    assert_eq!(r.events, 1);
}

/// A Speed source turns an inertia at 2 rad/s against a damper to the
/// housing, through a TorqueSensor, which reads d·w; a Position source
/// moves a spring whose other flange is free (no torque, so it follows);
/// an Accelerate source spins an inertia, needing J·a.
#[test]
fn rotational_sources_and_torque_sensor() {
    let r = run_all_algebraic(
        r#"
model R2
  import Rotational.*;
  Speed speed(phi(start = 0.3, fixed = true));
  Blocks.Constant w(k = 2);
  TorqueSensor ts;
  Inertia i2(J = 1);
  Damper damper(d = 3);
  Fixed f2;
  Position position;
  Blocks.SineSource s(f = 1, amplitude = 0.4);
  Spring sp(c = 5);
  Accelerate acc(phi(fixed = true), w(start = 1, fixed = true));
  Blocks.Constant a(k = -0.5);
  Inertia i3(J = 4);
  ConstantTorque extra(tau_constant = 1);
equation
  connect(w.y, speed.w_ref);
  connect(speed.flange, ts.flange_a);
  connect(ts.flange_b, i2.flange_a);
  connect(i2.flange_b, damper.flange_a);
  connect(damper.flange_b, f2.flange);
  connect(s.y, position.phi_ref);
  connect(position.flange, sp.flange_a);
  connect(a.y, acc.a_ref);
  connect(acc.flange, i3.flange_a);
  connect(i3.flange_b, extra.flange);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-8));
end R2;
"#,
    );
    assert_close(&r, "i2.phi", 1e-7, |t| 0.3 + 2.0 * t);
    assert_close(&r, "i2.w", 1e-7, |_| 2.0);
    assert_close(&r, "ts.tau", 1e-6, |_| 6.0);
    assert_close(&r, "damper.tau", 1e-6, |_| -6.0);
    let ww = 2.0 * PI;
    assert_close(&r, "position.w", 1e-6, |t| 0.4 * ww * (ww * t).cos());
    assert_close(&r, "sp.flange_b.phi", 1e-8, |t| 0.4 * (ww * t).sin());
    assert_close(&r, "sp.tau", 1e-9, |_| 0.0);
    assert_close(&r, "i3.phi", 1e-6, |t| t - 0.25 * t * t);
    // J a = τ_source + 1 → the source's flange takes -(J a - 1) = 3.
    assert_close(&r, "acc.flange.tau", 1e-6, |_| 3.0);
}

// ------------------------------------------------------------- Multibody

/// A pendulum: FixedFrame, Revolute (flange left unconnected: no torque),
/// a massless rod (RigidBodyFrame), a RigidBody. Its angle against the
/// angle-form ODE (m L² + I) θ'' = -m g L sin θ, integrated here by RK4; the
/// rod is r = {0.6, -0.8} (1 m, turned), so the revolute's angle is θ - θ_r
/// with θ_r = atan2(0.6, 0.8) the rod's own angle from the downward vertical.
/// Run with I = 0 (a point mass on a massless chain) and with I = 0.3.
#[test]
fn multibody_revolute_pendulum_matches_the_angle_ode() {
    let src = r#"
model P
  import Multibody.*;
  parameter Real inertia = 0;
  FixedFrame ground(r = {0.2, 1});
  Revolute rev(phi(start = 0.5, fixed = true), w(start = 0, fixed = true));
  RigidBodyFrame rod(r = {0.6, -0.8});
  RigidBody body(m = 2, I = inertia);
  AbsolutePosition pos;
  AbsoluteAngle angle;
equation
  connect(ground.frame_b, rev.frame_a);
  connect(rev.frame_b, rod.frame_a);
  connect(rod.frame_b, body.frame_a);
  connect(rod.frame_b, pos.frame_a);
  connect(rod.frame_b, angle.frame_a);
  annotation(experiment(StopTime = 5, Interval = 0.01, Tolerance = 1e-9));
end P;
"#;
    let theta_r = 0.6f64.atan2(0.8);
    for inertia in [0.0, 0.3] {
        let r = run_with(src, &[&format!("inertia={inertia}")], None);
        let (m, l, g) = (2.0, 1.0, 9.81);
        let jp = m * l * l + inertia;
        let sol = rk4(|_, y: &[f64; 2]| [y[1], -m * g * l * y[0].sin() / jp], [0.5 + theta_r, 0.0], &r.times, 1e-4);
        let phi = col(&r, "rev.phi");
        let worst = phi.iter().zip(&sol).map(|(p, y)| (p + theta_r - y[0]).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-5, "I = {inertia}: the revolute's angle is off the ODE by {worst}");
        let w = col(&r, "rev.w");
        let worst_w = w.iter().zip(&sol).map(|(p, y)| (p - y[1]).abs()).fold(0.0, f64::max);
        assert!(worst_w < 1e-4, "I = {inertia}: speed off by {worst_w}");
        // The body and the sensors are where the rod puts them.
        for (k, y) in sol.iter().enumerate() {
            let (bx, by) = (0.2 + l * y[0].sin(), 1.0 - l * y[0].cos());
            for (nx, ny) in [("body.x", "body.y"), ("pos.x", "pos.y")] {
                let (x, yy) = (col(&r, nx)[k], col(&r, ny)[k]);
                assert!(
                    (x - bx).abs() < 1e-5 && (yy - by).abs() < 1e-5,
                    "{nx}, {ny} at t = {}: ({x}, {yy}), want ({bx}, {by})",
                    r.times[k]
                );
            }
        }
        assert_close(&r, "angle.phi", 1e-5, |t| {
            let k = r.times.iter().position(|x| *x == t).unwrap();
            sol[k][0] - theta_r
        });
        // The drive flange is unconnected: no torque, and it turns with the joint.
        assert_close(&r, "rev.flange_a.tau", 1e-12, |_| 0.0);
        let fphi = col(&r, "rev.flange_a.phi");
        assert!(fphi.iter().zip(&phi).all(|(a, b)| (a - b).abs() < 1e-9));
        // The pivot carries the weight plus the centripetal force: at the bottom
        // of the swing (θ = 0) |f| = m g + m L w².
        let (fx, fy) = (col(&r, "ground.frame_b.fx"), col(&r, "ground.frame_b.fy"));
        let k = (0..sol.len()).min_by(|a, b| sol[*a][0].abs().total_cmp(&sol[*b][0].abs())).unwrap();
        let want = m * g + m * l * sol[k][1] * sol[k][1];
        let got = (fx[k] * fx[k] + fy[k] * fy[k]).sqrt();
        assert!((got - want).abs() < 0.05 * want, "pivot force {got} near the bottom, want about {want}");
    }
}

/// The Revolute's drive flange, MSL-like: a Rotational.Torque on it turns
/// frame_b (and the body on it) positively, and a Rotational.Inertia on it
/// adds its inertia: θ'' = τ/(J + I + m L²), no gravity (g = 0).
#[test]
fn multibody_revolute_driven_through_its_flange() {
    let r = run(r#"
model D
  import Multibody.*;
  FixedFrame ground;
  Revolute rev(phi(start = 0, fixed = true), w(start = 0.5, fixed = true));
  RigidBodyFrame arm(r = {0.5, 0});
  RigidBody body(m = 4, I = 0.2, g = 0);
  Rotational.Torque torque;
  Rotational.Inertia rotor(J = 0.8);
  Blocks.Constant tau(k = 3);
equation
  connect(ground.frame_b, rev.frame_a);
  connect(rev.frame_b, arm.frame_a);
  connect(arm.frame_b, body.frame_a);
  connect(tau.y, torque.tau);
  connect(torque.flange, rotor.flange_a);
  connect(rotor.flange_b, rev.flange_a);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-9));
end D;
"#);
    let alpha = 3.0 / (0.8 + 0.2 + 4.0 * 0.25);
    assert_close(&r, "rev.phi", 1e-6, |t| 0.5 * t + 0.5 * alpha * t * t);
    assert_close(&r, "rotor.phi", 1e-6, |t| 0.5 * t + 0.5 * alpha * t * t);
    assert_close(&r, "body.phi", 1e-6, |t| 0.5 * t + 0.5 * alpha * t * t);
    // The torque that reaches the joint drives the body's inertia and its mass on the arm.
    assert_close(&r, "rev.flange_a.tau", 1e-5, |_| alpha * (0.2 + 1.0));
}

/// A Prismatic joint with a Translational spring on its drive flange (the
/// other end on a Translational.Fixed, the joint's housing): the SDOF
/// formula. The axis e = {1, 0} in a frame turned by π/2 is the world's y
/// axis, so gravity shifts the equilibrium by -m g/c.
#[test]
fn multibody_prismatic_with_a_spring_is_an_sdof_oscillator() {
    let r = run(r#"
model S
  import Multibody.*;
  FixedFrame ground(r = {1, 2}, phi = pi/2);
  Prismatic slider(e = {2, 0}, s(start = 0.1, fixed = true), v(start = 0, fixed = true));
  RigidBody body(m = 0.5, I = 0.01);
  Translational.Fixed housing;
  Translational.Spring spring(c = 50);
  Prismatic horizontal(s(start = 0, fixed = true), v(start = 1, fixed = true)) "world x axis, no spring";
  RigidBody puck(m = 1, I = 0.1);
equation
  connect(ground.frame_b, slider.frame_a);
  connect(slider.frame_b, body.frame_a);
  connect(housing.flange, spring.flange_a);
  connect(spring.flange_b, slider.flange_a);
  connect(ground.frame_b, horizontal.frame_a);
  connect(horizontal.frame_b, puck.frame_a);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-9));
end S;
"#);
    let (m, c, g): (f64, f64, f64) = (0.5, 50.0, 9.81);
    let wn = (c / m).sqrt();
    let se = -m * g / c;
    assert_close(&r, "slider.s", 1e-6, |t| damped(0.1, 0.0, se, 0.0, wn, t).0);
    assert_close(&r, "body.y", 1e-6, |t| 2.0 + damped(0.1, 0.0, se, 0.0, wn, t).0);
    assert_close(&r, "body.x", 1e-9, |_| 1.0);
    assert_close(&r, "spring.f", 1e-4, |t| c * damped(0.1, 0.0, se, 0.0, wn, t).0);
    // Default axis {1, 0} of a frame turned by π/2 is the world y axis too:
    // the puck falls freely along it (the drive flange is unconnected).
    assert_close(&r, "horizontal.s", 1e-6, |t| t - 0.5 * g * t * t);
    assert_close(&r, "puck.x", 1e-9, |_| 1.0);
    assert_close(&r, "horizontal.flange_a.f", 1e-12, |_| 0.0);
}

/// A free RigidBody hanging from a fixed point on an undamped TSDA (a 2-D
/// elastic pendulum): its energy ½m v² + ½I w² + m g y + ½c (s - s0)² is
/// conserved, and the TSDA length is the distance.
#[test]
fn multibody_tsda_conserves_energy_without_damping() {
    let r = run(r#"
model E
  import Multibody.*;
  FixedFrame top(r = {0, 1});
  TSDA spring(c = 100, s_unstretched = 0.5);
  RigidBody body(m = 1, I = 0.05, x(start = 0.3, fixed = true), y(start = 0.2, fixed = true), phi(start = 0, fixed = true),
                 vx(start = 0, fixed = true), vy(start = 0.5, fixed = true), w(start = 2, fixed = true));
equation
  connect(top.frame_b, spring.frame_a);
  connect(spring.frame_b, body.frame_a);
  annotation(experiment(StopTime = 5, Interval = 0.01, Tolerance = 1e-9));
end E;
"#);
    let (x, y, vx, vy, w, s) = (
        col(&r, "body.x"),
        col(&r, "body.y"),
        col(&r, "body.vx"),
        col(&r, "body.vy"),
        col(&r, "body.w"),
        col(&r, "spring.s"),
    );
    let energy = |k: usize| {
        0.5 * (vx[k] * vx[k] + vy[k] * vy[k])
            + 0.5 * 0.05 * w[k] * w[k]
            + 9.81 * y[k]
            + 0.5 * 100.0 * (s[k] - 0.5).powi(2)
    };
    let d0 = (0.3f64 * 0.3 + 0.8 * 0.8).sqrt();
    let e0 = 0.5 * 0.25 + 0.5 * 0.05 * 4.0 + 9.81 * 0.2 + 50.0 * (d0 - 0.5).powi(2);
    assert!((energy(0) - e0).abs() < 1e-9, "initial energy {} vs {e0}", energy(0));
    let drift = (0..r.times.len()).map(|k| (energy(k) - e0).abs()).fold(0.0, f64::max);
    assert!(drift < 1e-4, "energy drift {drift}");
    for k in 0..r.times.len() {
        let d = (x[k] * x[k] + (y[k] - 1.0).powi(2)).sqrt();
        assert!((s[k] - d).abs() < 1e-7, "spring.s is the distance");
    }
    // The TSDA applies no torque: the body spins at a constant rate.
    assert_close(&r, "body.w", 1e-6, |_| 2.0);
    assert_close(&r, "body.phi", 1e-6, |t| 2.0 * t);
    // It moves: released at 0.854 m, it swings through the static length
    // 0.5 + m g/c = 0.598 m.
    assert!(s.iter().any(|v| *v < 0.598));
}

/// AppliedWorldForce and AppliedWorldMoment on a free body: a parabola and
/// a constant angular acceleration; the velocity sensor reads them back.
#[test]
fn multibody_applied_world_force_and_moment() {
    let r = run(r#"
model F
  import Multibody.*;
  RigidBody body(m = 2, I = 0.5, x(start = 0, fixed = true), y(start = 0, fixed = true), phi(start = 0, fixed = true),
                 vx(start = 1, fixed = true), vy(start = 0, fixed = true), w(start = 0, fixed = true));
  AppliedWorldForce force;
  AppliedWorldMoment moment;
  Blocks.Constant fx(k = 4);
  Blocks.Constant fy(k = 19.62);
  Blocks.Ramp tau(height = 1, duration = 1);
  AbsoluteVelocity vel;
equation
  connect(fx.y, force.fx);
  connect(fy.y, force.fy);
  connect(tau.y, moment.tau);
  connect(force.frame_b, body.frame_a);
  connect(moment.frame_b, body.frame_a);
  connect(vel.frame_a, body.frame_a);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-9));
end F;
"#);
    // fy balances the weight 2*9.81; fx accelerates at 2 m/s².
    assert_close(&r, "body.x", 1e-6, |t| t + t * t);
    assert_close(&r, "body.y", 1e-6, |_| 0.0);
    assert_close(&r, "vel.vx", 1e-5, |t| 1.0 + 2.0 * t);
    assert_close(&r, "vel.vy", 1e-5, |_| 0.0);
    // I w' = τ = t (t < 1), then 1.
    let w = |t: f64| if t < 1.0 { t * t / (2.0 * 0.5) } else { 1.0 + (t - 1.0) / 0.5 };
    assert_close(&r, "body.w", 1e-6, w);
    assert_close(&r, "vel.w", 1e-5, w);
}

/// The joints' drive flanges with compliant and prescribed elements: a
/// torsion spring from a Rotational.Fixed to a Revolute's flange (no
/// gravity) is an SDOF oscillator θ'' = -c θ/(I + m L²); a Translational
/// Position source on a Prismatic's flange moves the slider exactly, and
/// the force it needs is m·s'' (the slider is horizontal, g acts across it).
/// A RigidBodyFrame whose frame_b is left unconnected changes nothing.
#[test]
fn multibody_joint_flanges_with_springs_and_prescribed_motion() {
    let r = run(r#"
model J
  import Multibody.*;
  FixedFrame ground;
  Revolute rev(phi(start = 0.3, fixed = true), w(start = 0, fixed = true));
  RigidBodyFrame arm(r = {0.5, 0});
  RigidBodyFrame dangling(r = {3, 4}) "frame_b unconnected";
  RigidBody body(m = 2, I = 0.1, g = 0);
  Rotational.Fixed housing;
  Rotational.Spring torsion(c = 12);
  Prismatic slider(s(start = 0.2));
  RigidBody cart(m = 3, I = 0.2);
  Translational.Position drive;
  Blocks.SineSource motion(amplitude = 0.1, f = 0.5, offset = 0.2, phase = pi/2);
equation
  connect(ground.frame_b, rev.frame_a);
  connect(rev.frame_b, arm.frame_a);
  connect(rev.frame_b, dangling.frame_a);
  connect(arm.frame_b, body.frame_a);
  connect(housing.flange, torsion.flange_a);
  connect(torsion.flange_b, rev.flange_a);
  connect(ground.frame_b, slider.frame_a);
  connect(slider.frame_b, cart.frame_a);
  connect(motion.y, drive.s_ref);
  connect(drive.flange, slider.flange_a);
  annotation(experiment(StopTime = 3, Interval = 0.01, Tolerance = 1e-9));
end J;
"#);
    let wn = (12.0f64 / (0.1 + 2.0 * 0.25)).sqrt();
    assert_close(&r, "rev.phi", 1e-6, |t| 0.3 * (wn * t).cos());
    assert_close(&r, "torsion.tau", 1e-5, |t| 12.0 * 0.3 * (wn * t).cos());
    assert_close(&r, "dangling.frame_b.fx", 1e-12, |_| 0.0);
    let w = PI;
    assert_close(&r, "slider.s", 1e-6, |t| 0.2 + 0.1 * (w * t).cos());
    assert_close(&r, "cart.x", 1e-6, |t| 0.2 + 0.1 * (w * t).cos());
    // The source's flange takes -(force on the slider) = m·s''.
    assert_close(&r, "drive.flange.f", 1e-4, |t| 3.0 * 0.1 * w * w * (w * t).cos());
    // The ground holds the slider, and the cart's weight, up.
    assert_close(&r, "slider.frame_a.fy", 1e-5, |_| 3.0 * 9.81);
}

/// Rotational.Position drives an Inertia through a TorqueSensor: the
/// angle is exactly φ_ref = 0.2 sin(3t), and the sensor reads J·φ_ref''.
#[test]
fn rotational_position_source_drives_an_inertia() {
    let r = run_all_algebraic(
        r#"
model RP
  import Rotational.*;
  Position pos;
  Blocks.SineSource ref(amplitude = 0.2, f = 3/(2*pi));
  TorqueSensor ts;
  Inertia inertia(J = 0.7);
equation
  connect(ref.y, pos.phi_ref);
  connect(pos.flange, ts.flange_a);
  connect(ts.flange_b, inertia.flange_a);
  annotation(experiment(StopTime = 3, Interval = 0.01, Tolerance = 1e-8));
end RP;
"#,
    );
    assert_close(&r, "inertia.phi", 1e-7, |t| 0.2 * (3.0 * t).sin());
    assert_close(&r, "inertia.w", 1e-5, |t| 0.6 * (3.0 * t).cos());
    assert_close(&r, "ts.tau", 1e-4, |t| -0.7 * 1.8 * (3.0 * t).sin());
}

/// A double pendulum (two Revolutes in series, the second body a point
/// mass): chaotic, but its energy ½Σm v² + ½I w² + Σ m g y is conserved,
/// and the bodies stay at their rods' lengths.
#[test]
fn multibody_double_pendulum_conserves_energy() {
    let r = run(r#"
model DoublePendulum
  import Multibody.*;
  FixedFrame ground;
  Revolute j1(phi(start = 1.2, fixed = true), w(start = 0, fixed = true));
  RigidBodyFrame rod1(r = {0, -1});
  RigidBody b1(m = 1, I = 0.05);
  Revolute j2(phi(start = -0.5, fixed = true), w(start = 1, fixed = true));
  RigidBodyFrame rod2(r = {0, -0.7});
  RigidBody b2(m = 0.5, I = 0);
equation
  connect(ground.frame_b, j1.frame_a);
  connect(j1.frame_b, rod1.frame_a);
  connect(rod1.frame_b, b1.frame_a);
  connect(rod1.frame_b, j2.frame_a);
  connect(j2.frame_b, rod2.frame_a);
  connect(rod2.frame_b, b2.frame_a);
  annotation(experiment(StopTime = 10, Interval = 0.01, Tolerance = 1e-9));
end DoublePendulum;
"#);
    let c: Vec<Vec<f64>> = ["b1.vx", "b1.vy", "b1.w", "b1.y", "b2.vx", "b2.vy", "b2.y", "b1.x", "b2.x"]
        .iter()
        .map(|n| col(&r, n))
        .collect();
    let energy = |k: usize| {
        0.5 * (c[0][k].powi(2) + c[1][k].powi(2))
            + 0.5 * 0.05 * c[2][k].powi(2)
            + 9.81 * c[3][k]
            + 0.25 * (c[4][k].powi(2) + c[5][k].powi(2))
            + 0.5 * 9.81 * c[6][k]
    };
    // At the start: b1 at rest at angle 1.2; b2 moves with w = 1 relative, 0.7 m from b1.
    let (th1, th2) = (1.2f64, 0.7f64);
    let e0 = 9.81 * -th1.cos() + 0.25 * 0.49 + 0.5 * 9.81 * (-th1.cos() - 0.7 * th2.cos());
    assert!((energy(0) - e0).abs() < 1e-8, "{} vs {e0}", energy(0));
    let drift = (0..r.times.len()).map(|k| (energy(k) - e0).abs()).fold(0.0, f64::max);
    assert!(drift < 1e-4, "energy drift {drift}");
    for (k, t) in r.times.iter().enumerate() {
        let l2 = ((c[8][k] - c[7][k]).powi(2) + (c[6][k] - c[3][k]).powi(2)).sqrt();
        assert!((l2 - 0.7).abs() < 1e-5 && (c[7][k].hypot(c[3][k]) - 1.0).abs() < 1e-5, "rod lengths at t = {t}");
    }
}

/// As documented in docs/library.md: a source whose input is left open is
/// under-determined, and the message names the input; a free point mass
/// (RigidBody with I = 0, no joint) is structurally balanced but nothing
/// fixes its angle, so the simulation fails at the start.
#[test]
fn open_inputs_and_free_point_masses_are_reported() {
    let (balanced, messages) = check(
        r#"model Open
  Translational.Position pos;
  Translational.Mass mass(m = 1);
equation
  connect(pos.flange, mass.flange_a);
end Open;
"#,
    );
    assert!(!balanced);
    assert!(
        messages
            .iter()
            .any(|m| m.contains("under-determined") && m.contains("`pos.s_ref` is an input that nothing drives")),
        "{messages:?}"
    );
    let src = "model Free\n  Multibody.RigidBody body(m = 1, I = 0);\nend Free;\n";
    let (balanced, _) = check(src);
    assert!(balanced, "0*z = t still names z");
    let c = compile_bytes("t.vib", src.as_bytes(), &Options::default());
    let model = c.model.expect("model");
    let sys = vib_compiler::reduce_model(&model, &mut Vec::new()).expect("reduces");
    assert!(simulate(&model, sys, &Experiment::of(&model)).is_err(), "a free point mass cannot be simulated");
}

// -------------------------------------------------------------- examples

/// Example 2, the spring-pendulum, against an independent integration of its
/// exact (large-angle) equation of motion: the spring-damper runs from the
/// anchor A = (-l/2, -l/2) to the rod's midpoint P = (l/2)(sin θ, -cos θ), and
/// m l² θ'' = -m g l sin θ + P × F_spring + 10 cos(4πt). Then the maximum
/// angle against the small-angle closed form (with the damping ratio
/// computed correctly, see the README): about 0.285 rad at 0.18 s.
#[test]
fn example2_spring_pendulum() {
    let r = run(include_str!("../../examples/spring_pendulum.vib"));
    let (m, l, k, c, g) = (2.0f64, 0.5f64, 20.0f64, 20.0f64, 9.81f64);
    let h = l / 2.0;
    let rhs = |t: f64, y: &[f64; 2]| {
        let (th, w) = (y[0], y[1]);
        let (px, py) = (h * th.sin(), -h * th.cos());
        let (vx, vy) = (h * w * th.cos(), h * w * th.sin());
        let (dx, dy) = (px + h, py + h);
        let s = (dx * dx + dy * dy).sqrt();
        let sdot = (dx * vx + dy * vy) / s;
        let f = k * (s - h) + c * sdot;
        let (fx, fy) = (-f * dx / s, -f * dy / s);
        let torque = px * fy - py * fx - m * g * l * th.sin() + 10.0 * (4.0 * PI * t).cos();
        [w, torque / (m * l * l)]
    };
    let sol = rk4(rhs, [0.175, 0.0], &r.times, 1e-4);
    let phi = col(&r, "revolute.phi");
    let worst = phi.iter().zip(&sol).map(|(p, y)| (p - y[0]).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-5, "the pendulum's angle is off its equation of motion by {worst}");
    assert_eq!(*r.times.last().unwrap(), 10.0);
    // Maximum angle and when.
    let (kmax, pmax) =
        phi.iter().enumerate().fold((0, 0.0f64), |b, (k, p)| if p.abs() > b.1.abs() { (k, *p) } else { b });
    let tmax = r.times[kmax];
    // Small-angle closed form: θ'' + 2ζωn θ' + ωn² θ = (10/(m l²)) cos(ωt).
    let wn = ((k / 4.0 + m * g / l) / m).sqrt();
    let zeta = (c / (4.0 * m)) / (2.0 * wn);
    assert!((wn - 4.7032).abs() < 1e-3 && (zeta - 0.26578).abs() < 1e-4);
    let w = 4.0 * PI;
    let f0 = 10.0 / (m * l * l);
    let x = f0 / ((wn * wn - w * w).powi(2) + (2.0 * zeta * wn * w).powi(2)).sqrt();
    let th = (2.0 * zeta * wn * w).atan2(wn * wn - w * w);
    let wd = wn * (1.0 - zeta * zeta).sqrt();
    let a = 0.175 - x * th.cos();
    let b = (zeta * wn * a - w * x * th.sin()) / wd;
    let lin = |t: f64| (-zeta * wn * t).exp() * (a * (wd * t).cos() + b * (wd * t).sin()) + x * (w * t - th).cos();
    let (tl, pl) = (0..100_000).map(|i| i as f64 * 1e-4).map(|t| (t, lin(t))).fold((0.0, 0.0f64), |b, p| {
        if p.1.abs() > b.1.abs() {
            p
        } else {
            b
        }
    });
    assert!((pmax - pl).abs() < 0.01, "max angle {pmax} rad vs small-angle {pl}");
    assert!((tmax - tl).abs() < 0.01, "at {tmax} s vs small-angle {tl} s");
    assert!(pmax > 0.28 && pmax < 0.29 && tmax > 0.17 && tmax < 0.19, "about 0.285 rad at 0.18 s: {pmax} at {tmax}");
}

/// The exact response of x'' + 2ζωn x' + ωn² x = f0 cos(ωt) from (x0, v0),
/// for ζ < 1 and ζ > 1, derived here: the steady state X cos(ωt - θ) plus the
/// homogeneous solution fitted to the initial conditions.
fn forced_exact(zeta: f64, wn: f64, f0: f64, w: f64, x0: f64, v0: f64) -> impl Fn(f64) -> (f64, f64) {
    let x = f0 / ((wn * wn - w * w).powi(2) + (2.0 * zeta * wn * w).powi(2)).sqrt();
    let th = (2.0 * zeta * wn * w).atan2(wn * wn - w * w);
    let (a, b) = (x0 - x * th.cos(), v0 - w * x * th.sin());
    move |t: f64| {
        let ss = x * (w * t - th).cos();
        let h = if zeta < 1.0 {
            let wd = wn * (1.0 - zeta * zeta).sqrt();
            (-zeta * wn * t).exp() * (a * (wd * t).cos() + (b + zeta * wn * a) / wd * (wd * t).sin())
        } else {
            let q = wn * (zeta * zeta - 1.0).sqrt();
            let (r1, r2) = (-zeta * wn + q, -zeta * wn - q);
            // c1 + c2 = a, r1 c1 + r2 c2 = b
            let c1 = (b - r2 * a) / (r1 - r2);
            let c2 = a - c1;
            c1 * (r1 * t).exp() + c2 * (r2 * t).exp()
        };
        (ss + h, ss)
    }
}

/// The damping comparison: each oscillator against its exact total
/// response, the model's x_ss against X cos(ωt - θ), and the total response
/// merging into the steady state.
#[test]
fn damping_comparison_matches_the_exact_solutions() {
    let r = run(include_str!("../../examples/damping_comparison.vib"));
    let (k, m, f0, w, x0): (f64, f64, f64, f64, f64) = (16.0, 1.0, 10.0, 2.0, 0.5);
    let wn = (k / m).sqrt();
    for (name, zeta) in [("zeta005", 0.05), ("zeta15", 1.5), ("zeta5", 5.0)] {
        let exact = forced_exact(zeta, wn, f0 / m, w, x0, 0.0);
        assert_close(&r, &format!("{name}.mass.s"), 5e-5, |t| exact(t).0);
        assert_close(&r, &format!("{name}.x_ss"), 1e-5, |t| exact(t).1);
        // Late in the run the transient has died out: its slowest envelope
        // (ζ = 0.05) is 0.33·e^(-0.2 t), 0.009 m after 18 s.
        let (s, ss) = (col(&r, &format!("{name}.mass.s")), col(&r, &format!("{name}.x_ss")));
        let late = r
            .times
            .iter()
            .zip(s.iter().zip(&ss))
            .filter(|(t, _)| **t > 18.0)
            .map(|(_, (a, b))| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(late < 1e-2, "{name}: total and steady-state response have merged by 18 s ({late})");
    }
    // ζ = 0.05: X = f0/√((16-4)² + (0.4·2)²) = 10/12.0266 = 0.8315 m.
    let amp = col(&r, "zeta005.x_ss").iter().fold(0.0f64, |a, b| a.max(b.abs()));
    assert!((amp - 10.0 / (144.0f64 + 0.64).sqrt()).abs() < 1e-4, "{amp}");
}

/// Example 3, the wind turbine, for h = 10 m and h = 5 m. Independently of
/// the model: the tower data give k = 3EI/h³ and the moving mass M; the
/// tip's equation of motion is the SDOF M s'' + d s' + k s =
/// r Σ mᵢ (ω² cos(φ + αᵢ) + ω' sin(φ + αᵢ)) with the hub angle φ = ∫ω of the ramp, integrated here by
/// RK4 and compared with the whole multibody model. The largest deflection
/// occurs as the rotor speed passes √(k/M).
#[test]
fn example3_wind_turbine_peaks_at_the_tower_natural_frequency() {
    // The ramp passes the natural frequency at 300 s; run to 400 s.
    let src = include_str!("../../examples/wind_turbine.vib")
        .replace("StopTime = 600, Interval = 0.02", "StopTime = 400, Interval = 0.02");
    for h in [10.0f64, 5.0] {
        let r = run_with(&src, &[&format!("h={h}")], None);
        let (d_o, d_i, e, rho): (f64, f64, f64, f64) = (0.2, 0.15, 2e11, 7800.0);
        let i_area = PI / 64.0 * (d_o.powi(4) - d_i.powi(4));
        let k = 3.0 * e * i_area / h.powi(3);
        let m_tower = rho * h * PI * (d_o * d_o - d_i * d_i) / 4.0;
        let masses = [10.0, 10.0, 9.9];
        let big_m = m_tower / 3.0 + 500.0 + masses.iter().sum::<f64>();
        let wn = (k / big_m).sqrt();
        if h == 10.0 {
            assert!(
                (k - 32_213.0).abs() < 1.0 && (m_tower - 1072.1).abs() < 0.1 && (wn - 6.0253).abs() < 1e-3,
                "k {k}, m_tower {m_tower}, wn {wn}"
            );
        } else {
            assert!((wn - 19.071).abs() < 1e-2, "wn {wn}");
        }
        let d = 2.0 * 0.02 * (k * big_m).sqrt();
        let (w_end, t_ramp, rb) = (2.0 * wn, 600.0, 2.0f64.sqrt());
        let alphas = [0.0, 2.0 * PI / 3.0, 4.0 * PI / 3.0];
        let force = |t: f64| {
            let (w, dw, phi) = (w_end * t / t_ramp, w_end / t_ramp, w_end * t * t / (2.0 * t_ramp));
            (0..3)
                .map(|i| rb * masses[i] * (w * w * (phi + alphas[i]).cos() + dw * (phi + alphas[i]).sin()))
                .sum::<f64>()
        };
        let sol = rk4(|t, y: &[f64; 2]| [y[1], (force(t) - d * y[1] - k * y[0]) / big_m], [0.0, 0.0], &r.times, 5e-4);
        let s = col(&r, "tower.s");
        let peak_ref = sol.iter().fold(0.0f64, |a, y| a.max(y[0].abs()));
        let worst = s.iter().zip(&sol).map(|(a, y)| (a - y[0]).abs()).fold(0.0, f64::max);
        assert!(worst < 0.01 * peak_ref, "h = {h}: tower deflection off the SDOF by {worst} (peak {peak_ref})");
        // The peak, and the rotor speed when it occurs.
        let kmax = (0..s.len()).max_by(|a, b| s[*a].abs().total_cmp(&s[*b].abs())).unwrap();
        let w_at_peak = col(&r, "hub.w")[kmax];
        assert!((w_at_peak - w_end * r.times[kmax] / t_ramp).abs() < 1e-6, "the hub turns at the ramp's speed");
        assert!((w_at_peak / wn - 1.0).abs() < 0.05, "h = {h}: peak at {w_at_peak} rad/s, natural frequency {wn}");
        // Below the steady-state resonance amplitude m_e r/(2ζM), 0.1·√2/(2·0.02·M).
        let x_res = 0.1 * rb / (2.0 * 0.02 * big_m);
        assert!(
            s[kmax].abs() < x_res && s[kmax].abs() > 0.7 * x_res,
            "h = {h}: peak {} m vs resonance amplitude {x_res} m",
            s[kmax]
        );
        eprintln!(
            "h = {h}: k = {k:.1} N/m, M = {big_m:.1} kg, wn = {wn:.3} rad/s; peak {:.3} mm at {:.3} rad/s (t = {} s)",
            s[kmax].abs() * 1e3,
            w_at_peak,
            r.times[kmax]
        );
    }
}

/// Example 1 runs end to end and settles on the seed's steady state
/// 0.1134089965·cos(8.16 t − 1.182135612): with ζωn = 5 s⁻¹ the transient is
/// below 1e-7 m after 3 s.
#[test]
fn example1_settles_on_the_seed_steady_state() {
    let r = run(include_str!("../../examples/spring_mass_damper.vib"));
    let s = col(&r, "mass.s");
    let late = r
        .times
        .iter()
        .zip(&s)
        .filter(|(t, _)| **t >= 3.0)
        .map(|(t, x)| (x - 0.1134089965 * (8.16 * t - 1.182135612).cos()).abs())
        .fold(0.0, f64::max);
    assert!(late < 1e-5, "steady state off by {late}");
    let amp = r.times.iter().zip(&s).filter(|(t, _)| **t >= 5.0).fold(0.0f64, |a, (_, x)| a.max(x.abs()));
    assert!((amp - 0.1134089965).abs() < 1e-4, "amplitude {amp}");
}
