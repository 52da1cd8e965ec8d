//! Numerical tests of the library's hybrid components (issue 16): the
//! friction elements that stick (`Clutch`, `Brake`, `Friction`,
//! `OneWayClutch`, `LossyGear`), the contacts (`ElastoBacklash`,
//! `ElastoGap`, `MassWithStops`), the transmissions and sensors
//! (`IdealGear`, `IdealGearR2T`, `IdealRollingWheel`, `PowerSensor`, the
//! relative sensors) and the sources with events (`Pulse`, `Trapezoid`,
//! `Chirp`, `NormalNoise`/`BandLimitedNoise`, whose statistics are checked
//! against theory).
//! Every expected value — switching times, speeds, forces — is derived
//! here from a closed form, a conservation law or an independent
//! integration, never copied from the program's output.

use crate::simulate::Results;
use crate::solve::events::EventRecord;
use std::f64::consts::PI;

/// Simulates with the event log kept and the tolerance given.
fn run_logged(src: &str, tolerance: f64) -> Results {
    crate::tests::run_configured(src, &[], |exp| {
        exp.log_events = true;
        exp.solver.rtol = tolerance;
        exp.solver.atol = tolerance;
    })
}

fn col(r: &Results, name: &str) -> Vec<f64> {
    r.column(name).unwrap_or_else(|| panic!("no column {name}"))
}

/// The largest |column(t) − want(t)| over the output rows whose time is
/// not within 1e-9 s of one of `skip` (the two rows at a switching time
/// hold the values before and after it), and the time where it is.
fn max_err_away_from(r: &Results, name: &str, skip: &[f64], want: impl Fn(f64) -> f64) -> (f64, f64) {
    let c = col(r, name);
    r.times
        .iter()
        .zip(&c)
        .filter(|(t, _)| skip.iter().all(|s| (*t - s).abs() > 1e-9))
        .map(|(t, v)| ((v - want(*t)).abs(), *t))
        .fold((0.0, f64::NAN), |a, b| if b.0 > a.0 { b } else { a })
}

fn assert_close(r: &Results, name: &str, tol: f64, skip: &[f64], want: impl Fn(f64) -> f64) {
    let (e, t) = max_err_away_from(r, name, skip, want);
    assert!(e < tol, "{name}: largest deviation {e} at t = {t} (tolerance {tol})");
}

/// The times of the events at which `var` changed to `to`.
fn switches(log: &[EventRecord], var: &str, to: f64) -> Vec<f64> {
    log.iter().filter(|e| e.changed.iter().any(|c| c.0 == var && c.2 == to)).map(|e| e.time).collect()
}

/// The times at which `{element}` broke away forward: its start flag rose
/// or its mode went to 1 (in one event when the speed leaves 0 at once).
fn breakaways(log: &[EventRecord], element: &str) -> Vec<f64> {
    let (flag, mode) = (format!("{element}.startForward"), format!("{element}.mode"));
    log.iter()
        .filter(|e| e.changed.iter().any(|c| (c.0 == flag || (c.0 == mode && c.1 == 0.0)) && c.2 == 1.0))
        .map(|e| e.time)
        .collect()
}

/// The time of the event nearest to `t` (any cause).
fn nearest_event(log: &[EventRecord], t: f64) -> f64 {
    log.iter().map(|e| e.time).min_by(|a, b| (a - t).abs().total_cmp(&(b - t).abs())).expect("an event")
}

// ------------------------------------------------------------- friction

/// Two inertias and a clutch pressed at t = 0.5 s (the lock-up test; the
/// sweep tests sweep it too).
pub(crate) const CLUTCH_LOCK_UP: &str = r#"model ClutchLockUp
  Rotational.Inertia J1(J = 1, w(start = 10, fixed = true), phi(start = 0, fixed = true));
  Rotational.Inertia J2(J = 2, w(start = 0, fixed = true), phi(start = 0, fixed = true));
  Rotational.Clutch clutch(mu_kinetic = 0.3, mu_static = 0.4, cgeo = 0.1, fn_max = 100);
  Blocks.Step press(startTime = 0.5);
equation
  connect(J1.flange_b, clutch.flange_a);
  connect(clutch.flange_b, J2.flange_a);
  connect(press.y, clutch.f_normalized);
  annotation(experiment(StopTime = 4, Interval = 0.01, Tolerance = 1e-8));
end ClutchLockUp;
"#;

/// Two inertias, J1 = 1 at 10 rad/s and J2 = 2 at rest, joined by a
/// clutch that a step presses at t0 = 0.5 s with the friction torque
/// T = cgeo·μk·fn = 0.1·0.3·100 = 3 N·m. Derived here: the relative speed
/// falls at T(1/J1 + 1/J2) = 4.5 rad/s², so the clutch locks at
/// t0 + 10/4.5 s, at the common speed of equal momentum, (J1·10)/(J1 + J2);
/// with no torque outside it stays locked (0 < μs·cgeo·fn).
#[test]
fn a_clutch_locks_at_the_time_and_speed_of_momentum_and_friction_torque() {
    let src = CLUTCH_LOCK_UP;
    let r = run_logged(src, 1e-8);
    let (j1, j2, w0, t0, torque) = (1.0, 2.0, 10.0, 0.5, 0.1 * 0.3 * 100.0);
    let t_lock = t0 + w0 / (torque * (1.0 / j1 + 1.0 / j2));
    let w_common = j1 * w0 / (j1 + j2);
    let locks = switches(&r.event_log, "clutch.mode", 0.0);
    assert_eq!(locks.len(), 1, "{:?}", r.event_log);
    assert!((locks[0] - t_lock).abs() < 1e-8, "locks at {}, expected {t_lock}", locks[0]);
    let w1 = move |t: f64| {
        if t < t0 {
            w0
        } else if t < t_lock {
            w0 - torque / j1 * (t - t0)
        } else {
            w_common
        }
    };
    let w2 = move |t: f64| {
        if t < t0 {
            0.0
        } else if t < t_lock {
            torque / j2 * (t - t0)
        } else {
            w_common
        }
    };
    assert_close(&r, "J1.w", 1e-6, &[t0, t_lock], w1);
    assert_close(&r, "J2.w", 1e-6, &[t0, t_lock], w2);
    // The clutch only moves momentum from one inertia to the other.
    let momentum = col(&r, "J1.w").iter().zip(col(&r, "J2.w")).map(|(a, b)| j1 * a + j2 * b).collect::<Vec<_>>();
    assert!(momentum.iter().all(|p| (p - j1 * w0).abs() < 1e-6), "momentum: {momentum:?}");
    // Slipping backward (flange_b slower), the clutch torque is −T.
    assert_close(&r, "clutch.tau", 1e-6, &[t0, t_lock], |t| if t > t0 && t < t_lock { -torque } else { 0.0 });
}

/// An inertia J = 1 at 10 rad/s, braked from t = 1 s with the kinetic
/// torque Tk = cgeo·μk·fn = 5 N·m (static Ts = 6 N·m): it stops at
/// 1 + J·10/Tk = 3 s and stays stopped. From t = 5 s a torque ramps up at
/// 2 N·m/s; the brake holds until it reaches Ts (t = 8 s), then the
/// inertia turns with J·ẇ = 2(t − 5) − Tk: w = (t − 5)² − 9 − 5(t − 8).
#[test]
fn a_brake_stops_an_inertia_and_holds_it_until_the_torque_breaks_it_away() {
    let src = r#"model BrakeHold
  Rotational.Inertia J(J = 1, w(start = 10, fixed = true), phi(start = 0, fixed = true));
  Rotational.Brake brake(mu_kinetic = 0.5, mu_static = 0.6, cgeo = 0.1, fn_max = 100);
  Rotational.Torque drive;
  Blocks.Step press(startTime = 1);
  Blocks.Ramp ramp(height = 20, duration = 10, startTime = 5);
equation
  connect(drive.flange, J.flange_a);
  connect(J.flange_b, brake.flange_a);
  connect(press.y, brake.f_normalized);
  connect(ramp.y, drive.tau);
  annotation(experiment(StopTime = 10, Interval = 0.01, Tolerance = 1e-8));
end BrakeHold;
"#;
    let r = run_logged(src, 1e-8);
    let stops = switches(&r.event_log, "brake.mode", 0.0);
    // Breaking away is the start flag's rising edge (the mode follows once
    // the speed has left 0, within IDA's next step).
    let away = breakaways(&r.event_log, "brake");
    assert!(stops.len() == 1 && (stops[0] - 3.0).abs() < 1e-8, "stops at {stops:?}");
    assert!(!away.is_empty() && (away[0] - 8.0).abs() < 1e-8, "breaks away at {away:?}");
    let w = |t: f64| {
        if t < 1.0 {
            10.0
        } else if t < 3.0 {
            10.0 - 5.0 * (t - 1.0)
        } else if t < 8.0 {
            0.0
        } else {
            (t - 5.0).powi(2) - 9.0 - 5.0 * (t - 8.0)
        }
    };
    assert_close(&r, "J.w", 1e-6, &[1.0, 3.0, 8.0], w);
    // While stuck, the brake holds the driving torque exactly.
    let (t, tau, drive) = (&r.times, col(&r, "brake.tau"), col(&r, "ramp.y"));
    for i in 0..t.len() {
        if t[i] > 5.0 + 1e-6 && t[i] < 8.0 - 1e-6 {
            assert!((tau[i] - drive[i]).abs() < 1e-6, "t = {}: holds {} against {}", t[i], tau[i], drive[i]);
        }
    }
}

/// A bearing (`Friction` to the housing) with Coulomb 1.5 N·m, Stribeck
/// 0.5 N·m decaying over 0.2 rad/s, viscous 0.1 N·m·s/rad and breakaway
/// 2.2 N·m, under the torque 3·sin t on an inertia J = 1. Stuck until
/// 3 sin t = 2.2; then J·ẇ = 3 sin t − 1.5 − 0.5·exp(−w/0.2) − 0.1·w,
/// integrated here (RK4, fixed step) until w is 0 again, where the torque
/// is within the breakaway, so it sticks; the torque is odd in t − π, so
/// the backward half is the forward one mirrored, π later.
#[test]
fn a_friction_with_stribeck_sticks_and_slips_as_an_independent_integration() {
    let src = r#"model Bearing
  Rotational.Fixed housing;
  Rotational.Friction bearing(tau_coulomb = 1.5, tau_stribeck = 0.5, w_stribeck = 0.2, d = 0.1, tau_static = 2.2);
  Rotational.Inertia J(J = 1, w(start = 0, fixed = true), phi(start = 0, fixed = true));
  Rotational.Torque drive;
  Blocks.SineSource torque(amplitude = 3, f = 1/(2*pi));
equation
  connect(housing.flange, bearing.flange_a);
  connect(bearing.flange_b, J.flange_a);
  connect(drive.flange, J.flange_b);
  connect(torque.y, drive.tau);
  annotation(experiment(StopTime = 7, Interval = 0.01, Tolerance = 1e-9));
end Bearing;
"#;
    let r = run_logged(src, 1e-9);
    let f = |t: f64, w: f64| 3.0 * t.sin() - 1.5 - 0.5 * (-w / 0.2).exp() - 0.1 * w;
    let t_break = (2.2f64 / 3.0).asin();
    // RK4 from the breakaway with step h, until w < 0: the slip phase
    // sampled every h and the sticking time (linear between the steps).
    let h = 1e-5;
    let (mut t, mut w, mut slip) = (t_break, 0.0f64, vec![(t_break, 0.0)]);
    let t_stick = loop {
        let k1 = f(t, w);
        let k2 = f(t + h / 2.0, w + h / 2.0 * k1);
        let k3 = f(t + h / 2.0, w + h / 2.0 * k2);
        let k4 = f(t + h, w + h * k3);
        let next = w + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        if next < 0.0 && t > t_break + 0.1 {
            break t + h * w / (w - next);
        }
        (t, w) = (t + h, next);
        slip.push((t, w));
    };
    slip.push((t_stick, 0.0));
    assert!(t_stick < PI + t_break && (3.0 * t_stick.sin()).abs() < 2.2, "the reference sticks at {t_stick}");
    assert!(PI + t_stick < 7.0 && 2.0 * PI + t_break > 7.0, "the run ends stuck, before the next breakaway");
    let slipping = |t: f64| -> f64 {
        let i = ((t - t_break) / h).floor() as usize;
        match (slip.get(i), slip.get(i + 1)) {
            (Some(a), Some(b)) => a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0),
            _ => 0.0,
        }
    };
    let exact = |t: f64| {
        if t < t_break || (t > t_stick && t < PI + t_break) || t > PI + t_stick {
            0.0
        } else if t <= t_stick {
            slipping(t)
        } else {
            -slipping(t - PI)
        }
    };
    let switching = [t_break, t_stick, PI + t_break, PI + t_stick];
    assert_close(&r, "J.w", 2e-6, &switching, exact);
    let forward = breakaways(&r.event_log, "bearing");
    let stuck = switches(&r.event_log, "bearing.mode", 0.0);
    let backward: Vec<f64> = r
        .event_log
        .iter()
        .filter(|e| {
            e.changed.iter().any(|c| {
                (c.0 == "bearing.startBackward" || (c.0 == "bearing.mode" && c.1 == 0.0)) && c.2 == -1.0
                    || c.0 == "bearing.startBackward" && c.2 == 1.0
            })
        })
        .map(|e| e.time)
        .collect();
    assert!(forward.len() == 1 && (forward[0] - t_break).abs() < 1e-6, "forward at {forward:?}, expected {t_break}");
    assert!(backward.len() == 1 && (backward[0] - PI - t_break).abs() < 1e-6, "backward at {backward:?}");
    // The mode goes to 0 at the start (stuck) and at both sticking times.
    let sticks: Vec<f64> = stuck.into_iter().filter(|t| *t > 0.0).collect();
    assert_eq!(sticks.len(), 2, "{sticks:?}");
    assert!((sticks[0] - t_stick).abs() < 1e-6 && (sticks[1] - PI - t_stick).abs() < 1e-6, "{sticks:?} vs {t_stick}");
}

/// A mass m = 2 held by a translational `Friction` to the housing
/// (Coulomb 3 N, breakaway 4 N), pushed by a force ramping at 1 N/s:
/// stuck until t = 4 s, then m·v̇ = t − 3, so v = ((t − 3)² − 1)/(2m).
#[test]
fn a_translational_friction_holds_to_its_breakaway_force_then_slips() {
    let src = r#"model Slide
  Translational.Fixed wall;
  Translational.Friction friction(f_coulomb = 3, f_static = 4);
  Translational.Mass mass(m = 2, s(start = 0, fixed = true), v(start = 0, fixed = true));
  Translational.Force push;
  Blocks.Ramp ramp(height = 10, duration = 10);
equation
  connect(wall.flange, friction.flange_a);
  connect(friction.flange_b, mass.flange_a);
  connect(push.flange, mass.flange_b);
  connect(ramp.y, push.f);
  annotation(experiment(StopTime = 6, Interval = 0.01, Tolerance = 1e-8));
end Slide;
"#;
    let r = run_logged(src, 1e-8);
    let away = breakaways(&r.event_log, "friction");
    assert!(away.len() == 1 && (away[0] - 4.0).abs() < 1e-8, "{away:?}");
    assert_close(&r, "mass.v", 1e-6, &[4.0], |t| if t < 4.0 { 0.0 } else { ((t - 3.0).powi(2) - 1.0) / 4.0 });
    // The force on the friction at flange_b: the push while stuck, then
    // the Coulomb force.
    assert_close(&r, "friction.f", 1e-6, &[4.0], |t| if t < 4.0 { t } else { 3.0 });
}

/// Two `Friction`s hold one mass (m = 2) to the housing, 3 N and 1 N, each
/// as strong stuck as slipping, pushed by a force ramping at 1 N/s. While
/// the mass rests, the equations fix the sum of their forces (the push)
/// and not its split: the Newton systems are singular, and vibc takes the
/// split of least norm (`solve/min_norm.rs`). Derived here: Coulomb
/// friction holds while some split within the limits exists, so the mass
/// rests until the push reaches 3 + 1 = 4 N at t = 4 s; then
/// m·v̇ = t − 4, v = (t − 4)²/(2m). The forces' sum is the push while the
/// mass rests, and 4 N while it slides. The split: the two elements enter
/// the equations alike, so the least-norm split is half the push each
/// until the weak one reaches its 1 N at t = 2 s; it then holds its limit
/// (breaking away at zero acceleration: the strong one still holds the
/// mass), and the strong one takes the rest, t − 1, up to its 3 N.
#[test]
fn two_frictions_stuck_on_one_mass_share_its_load_and_break_away_at_their_sum() {
    let src = r#"model TwoFrictions
  Translational.Fixed wall;
  Translational.Friction strong(f_coulomb = 3, f_static = 3);
  Translational.Friction weak(f_coulomb = 1, f_static = 1);
  Translational.Mass mass(m = 2, s(start = 0, fixed = true), v(start = 0, fixed = true));
  Translational.Force push;
  Blocks.Ramp ramp(height = 10, duration = 10);
equation
  connect(wall.flange, strong.flange_a);
  connect(wall.flange, weak.flange_a);
  connect(strong.flange_b, mass.flange_a);
  connect(weak.flange_b, mass.flange_a);
  connect(push.flange, mass.flange_b);
  connect(ramp.y, push.f);
  annotation(experiment(StopTime = 6, Interval = 0.01, Tolerance = 1e-8));
end TwoFrictions;
"#;
    let r = run_logged(src, 1e-8);
    assert_close(&r, "mass.v", 1e-6, &[4.0], |t| if t < 4.0 { 0.0 } else { (t - 4.0).powi(2) / 4.0 });
    let (strong, weak) = (col(&r, "strong.f"), col(&r, "weak.f"));
    for ((t, a), b) in r.times.iter().zip(&strong).zip(&weak) {
        if (t - 4.0).abs() > 1e-6 {
            let want = if *t < 4.0 { *t } else { 4.0 };
            assert!((a + b - want).abs() < 1e-6, "t = {t}: {a} + {b} != {want}");
            // Within the run's relative tolerance (1e-8) of the limits.
            assert!(*a <= 3.0 * (1.0 + 1e-8) && *b <= 1.0 + 1e-8, "t = {t}: a force beyond its limit: {a}, {b}");
        }
        if *t < 4.0 - 1e-6 && (t - 2.0).abs() > 1e-6 {
            let weak_share = (t / 2.0).min(1.0);
            assert!((b - weak_share).abs() < 1e-6, "t = {t}: the weak one holds {b}, not {weak_share}");
        }
    }
    // The last to break away lets the mass go, at the sum of the limits
    // (which one goes first depends on the split, not the motion; the
    // mode follows once the speed leaves zero).
    let first = |element: &str| breakaways(&r.event_log, element).into_iter().fold(f64::INFINITY, f64::min);
    let last = first("strong").max(first("weak"));
    assert!((last - 4.0).abs() < 1e-8, "{last}: {:?}", r.event_log);
}

/// Two frictions (3 N and 1 N) and the mass (m = 2, sliding at 2 m/s) they
/// stop, with nothing pushing it (also run through Model Exchange:
/// `solve/exchange.rs`).
pub(crate) const TWO_FRICTIONS_COAST: &str = r#"model TwoFrictionsCoast
  Translational.Fixed wall;
  Translational.Friction strong(f_coulomb = 3, f_static = 3);
  Translational.Friction weak(f_coulomb = 1, f_static = 1);
  Translational.Mass mass(m = 2, s(start = 0, fixed = true), v(start = 2, fixed = true));
equation
  connect(wall.flange, strong.flange_a);
  connect(wall.flange, weak.flange_a);
  connect(strong.flange_b, mass.flange_a);
  connect(weak.flange_b, mass.flange_a);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-8));
end TwoFrictionsCoast;
"#;

/// The same two `Friction`s (3 N and 1 N) stop a mass (m = 2) that slides
/// at 2 m/s with nothing pushing it. Derived here: while it slides both
/// brake it, m·v̇ = −4, so v = 2 − 2t, and it stops at t = 1 s after
/// v0²/(2·2) = 1 m. Then nothing loads it, and friction that holds an
/// unloaded body holds it with no force: both forces are zero. (At the
/// stop the equations fix only their sum, zero; the split nearest the
/// forces of the moment before, 3 N and 1 N, would leave 1 N and −1 N
/// pulling against each other for ever. The split is taken afresh at the
/// event, `solve/min_norm.rs`.)
#[test]
fn two_frictions_that_stop_an_unloaded_mass_then_hold_it_with_no_force() {
    let r = run_logged(TWO_FRICTIONS_COAST, 1e-8);
    assert_close(&r, "mass.v", 1e-6, &[1.0], |t| (2.0 - 2.0 * t).max(0.0));
    assert_close(&r, "mass.s", 1e-6, &[1.0], |t| if t < 1.0 { 2.0 * t - t * t } else { 1.0 });
    let (strong, weak) = (col(&r, "strong.f"), col(&r, "weak.f"));
    for ((t, a), b) in r.times.iter().zip(&strong).zip(&weak) {
        if *t > 1.0 + 1e-6 {
            assert!(a.abs() < 1e-9 && b.abs() < 1e-9, "t = {t}: the resting mass is held by {a} N and {b} N");
        }
    }
}

/// J1 = 1 drives J2 = 3 through a one-way clutch (J2 may overrun J1).
/// The torque on J1 is 4 N·m until t = 1, −2 until t = 2, then 6.
/// Derived here: locked, both accelerate at 4/(J1 + J2) = 1 (w = t); at
/// t = 1 the clutch would have to pull J2 back, so J2 coasts at 1 rad/s
/// while J1 slows at 2 rad/s² (to −1 at t = 2) and then speeds up at 6;
/// it catches J2 at t = 2 + 2/6 and the two go on together at 6/4.
#[test]
fn a_one_way_clutch_overruns_and_locks_again_where_the_speeds_meet() {
    let src = r#"model Freewheel
  Rotational.Inertia J1(J = 1, w(start = 0, fixed = true), phi(start = 0, fixed = true));
  Rotational.Inertia J2(J = 3, w(start = 0, fixed = true), phi(start = 0, fixed = true));
  Rotational.OneWayClutch freewheel;
  Rotational.Torque drive;
  Blocks.Step release(offset = 4, height = -6, startTime = 1);
  Blocks.Step catchUp(height = 8, startTime = 2);
  Blocks.Add torque;
equation
  connect(drive.flange, J1.flange_a);
  connect(J1.flange_b, freewheel.flange_a);
  connect(freewheel.flange_b, J2.flange_a);
  connect(release.y, torque.u1);
  connect(catchUp.y, torque.u2);
  connect(torque.y, drive.tau);
  annotation(experiment(StopTime = 3, Interval = 0.01, Tolerance = 1e-8));
end Freewheel;
"#;
    let r = run_logged(src, 1e-8);
    let t_meet = 2.0 + 2.0 / 6.0;
    let frees = switches(&r.event_log, "freewheel.mode", 1.0);
    let locks = switches(&r.event_log, "freewheel.mode", 0.0);
    assert!(frees.len() == 1 && (frees[0] - 1.0).abs() < 1e-9, "overruns at {frees:?}");
    assert!(locks.len() == 1 && (locks[0] - t_meet).abs() < 1e-8, "locks at {locks:?}, expected {t_meet}");
    let w1 = |t: f64| {
        if t < 1.0 {
            t
        } else if t < 2.0 {
            1.0 - 2.0 * (t - 1.0)
        } else if t < t_meet {
            -1.0 + 6.0 * (t - 2.0)
        } else {
            1.0 + 1.5 * (t - t_meet)
        }
    };
    let w2 = |t: f64| {
        if t < 1.0 {
            t
        } else if t < t_meet {
            1.0
        } else {
            1.0 + 1.5 * (t - t_meet)
        }
    };
    assert_close(&r, "J1.w", 1e-6, &[1.0, 2.0, t_meet], w1);
    assert_close(&r, "J2.w", 1e-6, &[1.0, 2.0, t_meet], w2);
    // Locked, the clutch pushes J2 forward: τ = −J2·(common acceleration).
    assert_close(&r, "freewheel.tau", 1e-6, &[1.0, 2.0, t_meet], |t| {
        if t < 1.0 {
            -3.0
        } else if t < t_meet {
            0.0
        } else {
            -4.5
        }
    });
}

// ------------------------------------------------------------- contacts

/// J1 = 1 at 1 rad/s turns towards J2 = 2 at rest through a backlash of
/// b = 0.1 rad (centred) with contact stiffness c = 10⁴ N·m/rad. Derived
/// here: contact at t_c = (b/2)/1; during contact the overlap is a
/// harmonic oscillator of the reduced inertia μ = J1·J2/(J1 + J2),
/// x = −(1/Ω)·sin Ω(t − t_c) with Ω = √(c/μ), for half a period; the
/// flanges separate with the velocities of an elastic collision,
/// (J1 − J2)/(J1 + J2) and 2·J1/(J1 + J2), and cross the gap b in b/1 s.
#[test]
fn a_backlash_contact_lasts_half_a_period_and_separates_elastically() {
    let src = r#"model Backlash
  Rotational.Inertia J1(J = 1, w(start = 1, fixed = true), phi(start = 0, fixed = true));
  Rotational.Inertia J2(J = 2, w(start = 0, fixed = true), phi(start = 0, fixed = true));
  Rotational.ElastoBacklash gap(c = 1e4, b = 0.1);
  Rotational.RelAngleSensor angle;
equation
  connect(J2.flange_b, gap.flange_a);
  connect(gap.flange_b, J1.flange_a);
  connect(J2.flange_b, angle.flange_a);
  connect(J1.flange_a, angle.flange_b);
  annotation(experiment(StopTime = 0.17, Interval = 0.001, Tolerance = 1e-10));
end Backlash;
"#;
    let r = run_logged(src, 1e-10);
    let (j1, j2, c, b) = (1.0f64, 2.0f64, 1e4f64, 0.1f64);
    let omega = (c * (j1 + j2) / (j1 * j2)).sqrt();
    let t_c = b / 2.0;
    let t_s = t_c + PI / omega;
    let t_next = t_s + b;
    assert!((nearest_event(&r.event_log, t_c) - t_c).abs() < 1e-9, "contact: {:?}", r.event_log);
    assert!((nearest_event(&r.event_log, t_s) - t_s).abs() < 1e-8, "separation: {:?}", r.event_log);
    assert!(t_next > 0.17, "the run (to 0.17 s) ends before the contact on the other side");
    let skip = [t_c, t_s];
    // gap.phi_rel = J1.phi − J2.phi: it grows from 0 at 1 rad/s.
    assert_close(&r, "gap.tau", 1e-5, &skip, |t| {
        if t > t_c && t < t_s {
            c * (1.0 / omega) * (omega * (t - t_c)).sin()
        } else {
            0.0
        }
    });
    let (w1, w2) = ((j1 - j2) / (j1 + j2), 2.0 * j1 / (j1 + j2));
    let (t, v1, v2) = (&r.times, col(&r, "J1.w"), col(&r, "J2.w"));
    for i in 0..t.len() {
        if t[i] > t_s + 1e-6 && t[i] < t_next - 1e-6 {
            assert!((v1[i] - w1).abs() < 1e-7 && (v2[i] - w2).abs() < 1e-7, "t = {}: {} {}", t[i], v1[i], v2[i]);
        }
    }
    // The sensor reads the same relative angle as the backlash.
    let (s, g) = (col(&r, "angle.phi_rel"), col(&r, "gap.phi_rel"));
    assert!(s.iter().zip(&g).all(|(a, b)| (a - b).abs() < 1e-12));
}

/// A two-inertia drive with an `IdealBacklash` (J_a = 1 driven, J_b = 2
/// free, b = 0.2 rad, from the middle of the play at rest, plastic flanks):
/// the torque on J_a is 1 N·m until t = 1, then −1. Derived here:
/// J_a alone turns φ_a = t²/2 until the lower flank, φ_rel = −b/2, at
/// t₁ = √b; the impact shares its momentum, w = J_a·t₁/(J_a + J_b), and
/// the two go on together (contact = −1) at 1/3 rad/s², to w = 1/3 at
/// t = 1 (all the impulse, 1 N·m·s, in 3 kg·m²). At t = 1 the reversed
/// torque would pull the flanks apart (the torque holding them,
/// (J_b·τ_a − J_a·τ_b)/(J_a + J_b) = −2/3, changes sign): they separate,
/// J_b coasts at 1/3, J_a slows at 1 rad/s², and the play closes on the
/// other flank at t₂ = 1 + √(2b), where momentum is shared again.
#[test]
fn an_ideal_backlash_closes_separates_and_closes_on_the_other_flank_as_its_momentum_says() {
    let src = r#"model Drive
  Rotational.IdealBacklash gear(J_a = 1, J_b = 2, b = 0.2,
    phi_a(start = 0, fixed = true), w_a(start = 0, fixed = true),
    phi_b(start = 0, fixed = true), w_b(start = 0, fixed = true));
  Rotational.Torque motor;
  Blocks.Step torque(height = -2, offset = 1, startTime = 1);
equation
  connect(torque.y, motor.tau);
  connect(motor.flange, gear.flange_a);
  annotation(experiment(StopTime = 2.5, Interval = 0.01, Tolerance = 1e-10));
end Drive;
"#;
    let r = run_logged(src, 1e-10);
    let (ja, jb, b) = (1.0f64, 2.0f64, 0.2f64);
    let t1 = b.sqrt();
    let w1 = ja * t1 / (ja + jb);
    let t2 = 1.0 + (2.0 * b).sqrt();
    let (wa2, wb2) = (1.0 / 3.0 - (t2 - 1.0), 1.0 / 3.0);
    let w2 = (ja * wa2 + jb * wb2) / (ja + jb);
    let closes = |to: f64| switches(&r.event_log, "gear.contact", to);
    assert!(closes(-1.0).len() == 1 && (closes(-1.0)[0] - t1).abs() < 1e-8, "{:?}", closes(-1.0));
    assert!(closes(1.0).len() == 1 && (closes(1.0)[0] - t2).abs() < 1e-8, "{:?}", closes(1.0));
    let opens = closes(0.0);
    assert!(opens.len() == 1 && (opens[0] - 1.0).abs() < 1e-9, "{opens:?}");
    let skip = [t1, 1.0, t2];
    assert_close(&r, "gear.w_a", 1e-7, &skip, |t| {
        if t < t1 {
            t
        } else if t < 1.0 {
            w1 + (t - t1) / 3.0
        } else if t < t2 {
            1.0 / 3.0 - (t - 1.0)
        } else {
            w2 - (t - t2) / 3.0
        }
    });
    assert_close(&r, "gear.w_b", 1e-7, &skip, |t| {
        if t < t1 {
            0.0
        } else if t < 1.0 {
            w1 + (t - t1) / 3.0
        } else if t < t2 {
            1.0 / 3.0
        } else {
            w2 - (t - t2) / 3.0
        }
    });
    // The play is never exceeded, and it is closed exactly while in contact.
    let (phi, contact) = (col(&r, "gear.phi_rel"), col(&r, "gear.contact"));
    for ((t, p), c) in r.times.iter().zip(&phi).zip(&contact) {
        assert!(p.abs() <= b / 2.0 + 1e-9, "t = {t}: phi_rel = {p}");
        if *c != 0.0 {
            assert!((p - c * b / 2.0).abs() < 1e-8, "t = {t}: phi_rel = {p} in contact {c}");
        }
    }
}

/// Bouncing flanks: J_a = 1 pushed by 1 N·m against J_b = 2 (free), b = 0.2
/// rad, restitution e = 0.5. Derived here: the first impact at t₁ = √b with
/// relative speed t₁; every rebound leaves at e times the speed it came in
/// with, and under the relative acceleration −1 rad/s² (J_b feels nothing
/// while free) returns after twice that speed: impact k + 1 follows
/// impact k after 2·eᵏ·t₁. Once a rebound would be slower than w_rest =
/// 1e-3 rad/s the flanks stay together — the documented end of the Zeno
/// sequence, not a hang — and from then on the two turn as one with all
/// the impulse given: w = t/(J_a + J_b).
#[test]
fn ideal_backlash_bounces_shrink_by_the_restitution_and_come_to_rest() {
    let src = r#"model Bounce
  Rotational.IdealBacklash gear(J_a = 1, J_b = 2, b = 0.2, e = 0.5,
    phi_a(start = 0, fixed = true), w_a(start = 0, fixed = true),
    phi_b(start = 0, fixed = true), w_b(start = 0, fixed = true));
  Rotational.ConstantTorque motor(tau_constant = 1);
equation
  connect(motor.flange, gear.flange_a);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-10));
end Bounce;
"#;
    let r = run_logged(src, 1e-10);
    let (b, e, w_rest) = (0.2f64, 0.5f64, 1e-3f64);
    let t1 = b.sqrt();
    // Impact times and incoming relative speeds until the flanks rest.
    let mut impacts = vec![t1];
    let mut speed = t1;
    while e * speed >= w_rest {
        let next = impacts.last().copied().unwrap_or(0.0) + 2.0 * e * speed;
        impacts.push(next);
        speed *= e;
    }
    let rest = *impacts.last().expect("an impact");
    let logged: Vec<f64> =
        r.event_log.iter().filter(|ev| ev.changed.iter().any(|c| c.0 == "gear.w_a")).map(|ev| ev.time).collect();
    assert_eq!(logged.len(), impacts.len(), "{logged:?} vs {impacts:?}");
    for (k, (got, want)) in logged.iter().zip(&impacts).enumerate().take(5) {
        assert!((got - want).abs() < 1e-8, "impact {k}: {got} vs {want}");
    }
    let rests = switches(&r.event_log, "gear.contact", -1.0);
    assert!(rests.len() == 1 && (rests[0] - rest).abs() < 1e-6, "{rests:?} vs {rest}");
    let (wa, wb) = (col(&r, "gear.w_a"), col(&r, "gear.w_b"));
    let after: Vec<usize> = (0..r.times.len()).filter(|i| r.times[*i] > rest + 1e-6).collect();
    assert!(after.len() > 50, "the run goes on after the flanks rest");
    for i in after {
        let t = r.times[i];
        assert!((wa[i] - t / 3.0).abs() < 1e-7 && (wb[i] - t / 3.0).abs() < 1e-7, "t = {t}: {} {}", wa[i], wb[i]);
    }
}
/// A mass m = 1 at 1 m/s towards a wall 0.1 m away, with an `ElastoGap`
/// (c = 10⁴ N/m, d = 20 N·s/m). Derived here: contact at 0.1 s; then the
/// damped oscillator x'' + 20x' + 10⁴x = 0 from x = 0, x' = −1, until the
/// contact force c·x + d·x' would pull (it is 0 there, found here by
/// bisection), with x still below 0; the mass leaves at that speed.
#[test]
fn an_elasto_gap_pushes_but_never_pulls_a_mass_off_the_wall() {
    let src = r#"model Wall
  Translational.Fixed wall;
  Translational.ElastoGap gap(c = 1e4, d = 20);
  Translational.Mass mass(m = 1, s(start = 0.1, fixed = true), v(start = -1, fixed = true));
equation
  connect(wall.flange, gap.flange_a);
  connect(gap.flange_b, mass.flange_a);
  annotation(experiment(StopTime = 0.3, Interval = 0.001, Tolerance = 1e-10));
end Wall;
"#;
    let r = run_logged(src, 1e-10);
    let (c, d, m, t_c) = (1e4f64, 20.0f64, 1.0f64, 0.1f64);
    let (sigma, wn) = (d / (2.0 * m), (c / m).sqrt());
    let wd = (wn * wn - sigma * sigma).sqrt();
    // x(τ) = −(1/ωd)·e^(−στ)·sin ωd τ from x = 0, x' = −1.
    let x = |tau: f64| -(-sigma * tau).exp() * (wd * tau).sin() / wd;
    let v = |tau: f64| -(-sigma * tau).exp() * ((wd * tau).cos() - sigma / wd * (wd * tau).sin());
    let force = |tau: f64| c * x(tau) + d * v(tau);
    // The force starts at −d (pushing) and first reaches 0 within half a
    // damped period: bisection on [small, π/ωd].
    let (mut lo, mut hi) = (1e-6, PI / wd);
    assert!(force(lo) < 0.0 && force(hi) > 0.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if force(mid) < 0.0 {
            lo = mid
        } else {
            hi = mid
        }
    }
    let (tau_sep, x_sep) = (lo, x(lo));
    assert!(x_sep < 0.0, "the mass leaves while still pressed in");
    let v_sep = v(tau_sep);
    let t_sep = t_c + tau_sep;
    assert!((nearest_event(&r.event_log, t_sep) - t_sep).abs() < 1e-8, "separation at {t_sep}: {:?}", r.event_log);
    let exact = |t: f64| {
        if t < t_c {
            0.1 - t
        } else if t < t_sep {
            x(t - t_c)
        } else {
            x_sep + v_sep * (t - t_sep)
        }
    };
    assert_close(&r, "mass.s", 1e-8, &[t_c, t_sep], exact);
}

/// A mass pushed by 2 N towards the upper of two stops (smax = 0.5 m,
/// smin = −1 m) with restitution e = 0.5. Derived here as the bouncing
/// ball: first impact at t1 = √(2·0.5/2) with speed v1 = 2·t1, the k-th
/// rebound leaves at eᵏ·v1 and lasts 2eᵏv1/2; at the first impact whose
/// rebound would be slower than v_rest = 0.01 (k = 8) the mass rests at
/// the stop. At t = 5 s the force reverses: the mass leaves the stop with
/// s = 0.5 − (t − 5)² and hits the lower stop at 5 + √1.5 s.
#[test]
fn a_mass_with_stops_rebounds_comes_to_rest_and_leaves_when_pulled() {
    let src = r#"model Stops
  Translational.MassWithStops mass(m = 1, smax = 0.5, smin = -1, e = 0.5, v_rest = 0.01, s(start = 0, fixed = true), v(start = 0, fixed = true));
  Translational.Force push;
  Blocks.Step reverse(offset = 2, height = -4, startTime = 5);
equation
  connect(push.flange, mass.flange_b);
  connect(reverse.y, push.f);
  annotation(experiment(StopTime = 6.5, Interval = 0.01, Tolerance = 1e-10));
end Stops;
"#;
    let r = run_logged(src, 1e-10);
    let (a, e) = (2.0f64, 0.5f64);
    let t1 = (2.0 * 0.5 / a).sqrt();
    let v1 = a * t1;
    let mut expected = vec![t1];
    for k in 1..8 {
        let last = *expected.last().expect("an impact");
        expected.push(last + 2.0 * e.powi(k) * v1 / a);
    }
    let t_rest = *expected.last().expect("the resting impact");
    assert!(e.powi(8) * v1 < 0.01 && e.powi(7) * v1 > 0.01, "the 8th impact is the first to rest");
    let upper: Vec<f64> = r
        .event_log
        .iter()
        .filter(|ev| ev.changed.iter().any(|c| c.0 == "mass.v") && ev.time < 5.0)
        .map(|ev| ev.time)
        .collect();
    assert_eq!(upper.len(), 8, "{upper:?}");
    for (got, want) in upper.iter().zip(&expected) {
        assert!((got - want).abs() < 1e-8, "impact at {got}, expected {want}");
    }
    let rests = switches(&r.event_log, "mass.resting", 1.0);
    assert!(rests.len() == 1 && (rests[0] - t_rest).abs() < 1e-8, "rests at {rests:?}, expected {t_rest}");
    let leaves = switches(&r.event_log, "mass.resting", 0.0);
    assert!(leaves.len() == 1 && (leaves[0] - 5.0).abs() < 1e-9, "leaves at {leaves:?}");
    let t_low = 5.0 + 1.5f64.sqrt();
    assert!((nearest_event(&r.event_log, t_low) - t_low).abs() < 1e-8, "lower stop at {t_low}: {:?}", r.event_log);
    // At rest the mass stays at the stop and the stop holds the 2 N.
    let (t, s, v, f) = (&r.times, col(&r, "mass.s"), col(&r, "mass.v"), col(&r, "mass.f_stop"));
    for i in 0..t.len() {
        if t[i] > t_rest + 1e-6 && t[i] < 5.0 - 1e-6 {
            assert!((s[i] - 0.5).abs() < 1e-8 && v[i] == 0.0 && (f[i] + 2.0).abs() < 1e-9, "t = {}", t[i]);
        }
        if t[i] > 5.0 + 1e-6 && t[i] < t_low - 1e-6 {
            let want = 0.5 - (t[i] - 5.0).powi(2);
            assert!((s[i] - want).abs() < 1e-7, "t = {}: s = {} vs {want}", t[i], s[i]);
        }
        assert!(s[i] < 0.5 + 1e-7 && s[i] > -1.0 - 1e-7, "t = {}: s = {} leaves the stops", t[i], s[i]);
    }
}

// ------------------------------------------------- transmissions, sensors

/// Three drives from rest, each a constant torque on an inertia coupled
/// to a second body, so each turns as one equivalent inertia (derived
/// from the kinetic energy): an `IdealGear` of ratio 3 to J2 = 9
/// (J = 1 + 9/3² = 2), a rack of ratio 10 rad/m to m = 50 kg
/// (J = 0.5 + 50/10² = 1), and a wheel of radius 0.5 m carrying 1.6 kg
/// (J = 0.1 + 1.6·0.5² = 0.5). The power sensor reads T·w, and its
/// integral is the kinetic energy ½·J·w².
#[test]
fn gears_rack_and_wheel_move_as_their_equivalent_inertia() {
    let src = r#"model Transmissions
  Rotational.ConstantTorque t1(tau_constant = 2);
  Rotational.PowerSensor power;
  Blocks.Integrator energy;
  Rotational.Inertia J1(J = 1, phi(start = 0, fixed = true), w(start = 0, fixed = true));
  Rotational.IdealGear gear(ratio = 3);
  Rotational.Inertia J2(J = 9);
  Rotational.RelAngleSensor relAngle;
  Rotational.RelSpeedSensor relSpeed;
  Rotational.ConstantTorque t2(tau_constant = 2);
  Rotational.Inertia pinion(J = 0.5, phi(start = 0, fixed = true), w(start = 0, fixed = true));
  Rotational.IdealGearR2T rack(ratio = 10);
  Translational.PowerSensor rackPower;
  Translational.Mass load(m = 50);
  Translational.Fixed ground;
  Translational.RelPositionSensor relPosition;
  Translational.RelSpeedSensor relVelocity;
  Rotational.ConstantTorque t3(tau_constant = 1);
  Rotational.Inertia axle(J = 0.1, phi(start = 0, fixed = true), w(start = 0, fixed = true));
  Rotational.IdealRollingWheel wheel(radius = 0.5);
  Translational.Mass cart(m = 1.6);
equation
  connect(t1.flange, power.flange_a);
  connect(power.flange_b, J1.flange_a);
  connect(power.power, energy.u);
  connect(J1.flange_b, gear.flange_a);
  connect(gear.flange_b, J2.flange_a);
  connect(J1.flange_b, relAngle.flange_a);
  connect(J2.flange_a, relAngle.flange_b);
  connect(J1.flange_b, relSpeed.flange_a);
  connect(J2.flange_a, relSpeed.flange_b);
  connect(t2.flange, pinion.flange_a);
  connect(pinion.flange_b, rack.flangeR);
  connect(rack.flangeT, rackPower.flange_a);
  connect(rackPower.flange_b, load.flange_a);
  connect(ground.flange, relPosition.flange_a);
  connect(load.flange_a, relPosition.flange_b);
  connect(ground.flange, relVelocity.flange_a);
  connect(load.flange_a, relVelocity.flange_b);
  connect(t3.flange, axle.flange_a);
  connect(axle.flange_b, wheel.flangeR);
  connect(wheel.flangeT, cart.flange_a);
  annotation(experiment(StopTime = 2, Interval = 0.01, Tolerance = 1e-8));
end Transmissions;
"#;
    let r = crate::tests::run_configured(src, &[], |_| {});
    // Gear: J = 2, so w1 = t, w2 = t/3.
    assert_close(&r, "J1.w", 1e-7, &[], |t| t);
    assert_close(&r, "J2.w", 1e-7, &[], |t| t / 3.0);
    assert_close(&r, "relAngle.phi_rel", 1e-7, &[], |t| t * t / 6.0 - t * t / 2.0);
    assert_close(&r, "relSpeed.w_rel", 1e-7, &[], |t| t / 3.0 - t);
    assert_close(&r, "power.power", 1e-7, &[], |t| 2.0 * t);
    assert_close(&r, "energy.y", 1e-6, &[], |t| 0.5 * 2.0 * t * t);
    // Rack: J = 1, pinion w = 2t; the rack moves 1/10 m per rad.
    assert_close(&r, "pinion.w", 1e-7, &[], |t| 2.0 * t);
    assert_close(&r, "load.v", 1e-7, &[], |t| 0.2 * t);
    assert_close(&r, "relPosition.s_rel", 1e-7, &[], |t| 0.1 * t * t);
    assert_close(&r, "relVelocity.v_rel", 1e-7, &[], |t| 0.2 * t);
    // The rack's power goes into the load's kinetic energy: m·a·v.
    assert_close(&r, "rackPower.power", 1e-6, &[], |t| 50.0 * 0.2 * 0.2 * t);
    // Wheel: J = 0.5, axle w = 2t, cart v = 0.5·w = t.
    assert_close(&r, "axle.w", 1e-7, &[], |t| 2.0 * t);
    assert_close(&r, "cart.v", 1e-7, &[], |t| t);
}

// ------------------------------------------------------------- sources

/// `Pulse`, `Trapezoid` and `Chirp` against their definitions, sampled
/// at the output times (the rows at a switching time are skipped: they
/// hold the values on both sides); the pulse's edges are events at their
/// exact times, and its integral (an `Integrator`) is the area derived
/// here.
#[test]
fn pulse_trapezoid_and_chirp_follow_their_definitions() {
    let src = r#"model Sources
  Blocks.Pulse pulse(amplitude = 2, width = 30, period = 0.5, offset = 1, startTime = 0.2);
  Blocks.Trapezoid trapezoid(amplitude = 3, rising = 0.1, width = 0.2, falling = 0.05, period = 0.5, offset = -1, startTime = 0.1);
  Blocks.Chirp chirp(amplitude = 1.5, f_start = 1, f_end = 5, duration = 2, startTime = 0.5);
  Blocks.Integrator area;
equation
  connect(pulse.y, area.u);
  annotation(experiment(StopTime = 3.1, Interval = 0.01, Tolerance = 1e-10));
end Sources;
"#;
    let r = run_logged(src, 1e-10);
    let pulse = |t: f64| {
        if t < 0.2 {
            1.0
        } else {
            let phase = (t - 0.2) % 0.5;
            if phase < 0.15 {
                3.0
            } else {
                1.0
            }
        }
    };
    let edges: Vec<f64> = (0..6).flat_map(|k| [0.2 + 0.5 * k as f64, 0.35 + 0.5 * k as f64]).collect();
    assert_close(&r, "pulse.y", 1e-12, &edges, pulse);
    for t in &edges {
        assert!((nearest_event(&r.event_log, *t) - t).abs() < 1e-9, "an edge at {t}: {:?}", r.event_log);
    }
    // ∫pulse: 1 per second, plus 2·0.15 per completed pulse, plus the part
    // of the current one.
    assert_close(&r, "area.y", 1e-7, &[], |t| {
        let base = t;
        if t < 0.2 {
            return base;
        }
        let k = ((t - 0.2) / 0.5).floor();
        let phase = t - 0.2 - 0.5 * k;
        base + 2.0 * (0.15 * k + phase.min(0.15))
    });
    let trapezoid = |t: f64| {
        if t < 0.1 {
            return -1.0;
        }
        let p = (t - 0.1) % 0.5;
        -1.0 + if p < 0.1 {
            3.0 * p / 0.1
        } else if p < 0.3 {
            3.0
        } else if p < 0.35 {
            3.0 * (0.35 - p) / 0.05
        } else {
            0.0
        }
    };
    let corners: Vec<f64> = (0..7).flat_map(|k| [0.1, 0.2, 0.4, 0.45].map(|c| c + 0.5 * k as f64)).collect();
    assert_close(&r, "trapezoid.y", 1e-9, &corners, trapezoid);
    // The chirp's phase: 2π(f0·τ + (f1 − f0)·τ²/(2T)) over the sweep, then
    // at f1; its frequency rises linearly.
    let chirp = |t: f64| {
        if t < 0.5 {
            return 0.0;
        }
        let tau = (t - 0.5).min(2.0);
        1.5 * (2.0 * PI * (tau + 4.0 * tau * tau / 4.0 + 5.0 * (t - 0.5 - tau))).sin()
    };
    assert_close(&r, "chirp.y", 1e-9, &[0.5], chirp);
    assert_close(&r, "chirp.f", 1e-12, &[0.5], |t| if t < 0.5 { 0.0 } else { 1.0 + 2.0 * (t - 0.5).min(2.0) });
}

/// A lossy gear (ratio i = 2, mesh efficiencies η₁ = 0.8 driving from
/// flange_a and η₂ = 0.7 from flange_b, bearing friction 0.4 and 0.5 N·m)
/// between J1 = 0.5 and J2 = 2, by hand: stuck, J1 at rest passes the
/// drive torque T = 2t to the gear, which breaks away when η₁T exceeds
/// τ_bf1 (t_b = 0.25 s); rolling forward, J1·a = T − τ_a and J2·a/i² =
/// η₁τ_a − τ_bf1 give a = (T − τ_bf1/η₁)/(J1 + J2/(η₁i²)), so w =
/// k(t − t_b)²/(2·J_eff). With T = 0 from t = 1, J1 still drives the
/// gear (τ_a = −J1·a > 0: the first quadrant, checked here), a =
/// −τ_bf1/(J2/i² + η₁J1) until it stops, and it stays stuck. From t = 3 a
/// torque of −1.5 N·m on J2 drives backward through the second mesh
/// efficiency: J2·a/i = T2 + i·(τ_a/η₂ + τ_bf2) gives a = (T2 + i·τ_bf2)/(J2/i + i·J1/η₂), with
/// τ_a = −J1·a > 0 (the fourth quadrant, checked).
#[test]
fn a_lossy_gear_sticks_breaks_away_and_rolls_with_its_efficiencies() {
    let src = r#"model LossyGearDrive
  Rotational.Torque drive;
  Rotational.Torque load;
  Blocks.Step loadTorque(height = -1.5, startTime = 3);
  Rotational.Inertia J1(J = 0.5, phi(start = 0, fixed = true), w(start = 0, fixed = true));
  Rotational.LossyGear gear(ratio = 2, eta_mf1 = 0.8, eta_mf2 = 0.7, tau_bf1 = 0.4, tau_bf2 = 0.5);
  Rotational.Inertia J2(J = 2);
equation
  drive.tau = if time < 1 then 2*time else 0;
  connect(loadTorque.y, load.tau);
  connect(drive.flange, J1.flange_a);
  connect(J1.flange_b, gear.flange_a);
  connect(gear.flange_b, J2.flange_a);
  connect(load.flange, J2.flange_b);
  annotation(experiment(StopTime = 4, Interval = 0.01, Tolerance = 1e-8));
end LossyGearDrive;
"#;
    let r = run_logged(src, 1e-8);
    let (j1, j2, i, eta1, eta2, bf1, bf2, k): (f64, f64, f64, f64, f64, f64, f64, f64) =
        (0.5, 2.0, 2.0, 0.8, 0.7, 0.4, 0.5, 2.0);
    let tau_bf_a = (bf1 - bf2) / (eta1 - 1.0 / eta2);
    let t_b = bf1 / (eta1 * k);
    let j_eff = j1 + j2 / (eta1 * i * i);
    let w_1 = k * (1.0 - t_b).powi(2) / (2.0 * j_eff);
    let a_down = -bf1 / (j2 / (i * i) + eta1 * j1);
    assert!(-j1 * a_down - tau_bf_a > 0.0, "J1 drives while it slows down: the first quadrant");
    let t_stop = 1.0 - w_1 / a_down;
    let a_back = (-1.5 + i * bf2) / (j2 / i + i * j1 / eta2);
    assert!(-j1 * a_back + tau_bf_a > 0.0, "the fourth quadrant while J2 drives backward");
    let w = |t: f64| {
        if t <= t_b {
            0.0
        } else if t <= 1.0 {
            k * (t - t_b).powi(2) / (2.0 * j_eff)
        } else if t <= t_stop {
            w_1 + a_down * (t - 1.0)
        } else if t <= 3.0 {
            0.0
        } else {
            a_back * (t - 3.0)
        }
    };
    assert_close(&r, "J1.w", 1e-6, &[t_b, 1.0, t_stop, 3.0], w);
    assert_close(&r, "J2.w", 1e-6, &[t_b, 1.0, t_stop, 3.0], |t| w(t) / i);
    assert!((breakaways(&r.event_log, "gear")[0] - t_b).abs() < 1e-8, "{:?}", r.event_log);
    let stuck = switches(&r.event_log, "gear.mode", 0.0);
    assert!(stuck.iter().any(|t| (t - t_stop).abs() < 1e-6), "stuck at {t_stop}: {stuck:?}");
    assert_eq!(switches(&r.event_log, "gear.mode", -1.0), [3.0], "rolling backward at once");
}

// ---------------------------------------------------------------- noise

/// Band-limited noise (bandwidth 50 Hz: a value every 0.01 s; noise power
/// 0.02 per Hz: variance 2) driving a first-order lag; the sweep test
/// runs it too.
pub(crate) const NOISE: &str = r#"model Noise
  Blocks.BandLimitedNoise noise(bandwidth = 50, noisePower = 0.02, seed = 1);
  Real x(start = 0, fixed = true);
equation
  0.05*der(x) = noise.y - x;
  annotation(experiment(StopTime = 81.915, Interval = 0.01));
end Noise;
"#;

/// The values the noise took, in order: the value after each event.
fn noise_values(seed: i64) -> Vec<f64> {
    let r = crate::tests::run_configured(NOISE, &[&format!("noise.seed={seed}")], |exp| exp.log_events = true);
    let values: Vec<f64> =
        r.event_log.iter().filter_map(|e| e.changed.iter().find(|c| c.0 == "noise.value").map(|c| c.2)).collect();
    assert_eq!(values.len(), 8192, "seed {seed}: a value every 0.01 s from 0 to 81.91");
    values
}

/// The mean of the periodogram Ts/L·|Σ y_k e^(−2πi jk/L)|² over segments
/// of L samples, for the bins j in `bins`.
fn mean_periodogram(y: &[f64], ts: f64, l: usize, bins: std::ops::RangeInclusive<usize>) -> (f64, usize) {
    let mut sum = 0.0;
    let mut count = 0;
    for segment in y.chunks_exact(l) {
        for j in bins.clone() {
            let (mut re, mut im) = (0.0, 0.0);
            for (k, v) in segment.iter().enumerate() {
                let phase = -2.0 * PI * (j * k) as f64 / l as f64;
                re += v * phase.cos();
                im += v * phase.sin();
            }
            sum += ts / l as f64 * (re * re + im * im);
            count += 1;
        }
    }
    (sum / count as f64, count)
}

/// A seeded Gaussian sequence held for 0.01 s: over four seeds, the mean,
/// the variance (σ² = noisePower/Ts = 2), the lag-one correlation and the
/// spectral density (noisePower = 0.02 per Hz, flat in four bands up to
/// 50 Hz) are each within 5 standard errors of theory, derived here; the
/// seeds give different signals, and one seed gives the same bits in two
/// runs on two threads at once.
#[test]
fn band_limited_noise_has_the_statistics_and_spectrum_of_its_parameters() {
    let (ts, variance, n) = (0.01, 2.0, 8192.0);
    let seeds = [1, 2, 3, 12345];
    let sequences: Vec<Vec<f64>> = seeds.iter().map(|s| noise_values(*s)).collect();
    for (seed, y) in seeds.iter().zip(&sequences) {
        let mean = y.iter().sum::<f64>() / n;
        assert!(mean.abs() < 5.0 * (variance / n).sqrt(), "seed {seed}: mean {mean}");
        let var = y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
        assert!((var - variance).abs() < 5.0 * variance * (2.0 / n).sqrt(), "seed {seed}: variance {var}");
        let lag1 = y.windows(2).map(|w| (w[0] - mean) * (w[1] - mean)).sum::<f64>() / (n - 1.0) / var;
        assert!(lag1.abs() < 5.0 / n.sqrt(), "seed {seed}: lag-one correlation {lag1}");
        for band in [1..=32, 33..=64, 65..=96, 97..=127] {
            let (psd, count) = mean_periodogram(y, ts, 256, band.clone());
            // Each bin is 0.02·χ²₂/2: its mean is 0.02, its deviation 0.02.
            let se = 0.02 / (count as f64).sqrt();
            assert!((psd - 0.02).abs() < 5.0 * se, "seed {seed}, bins {band:?}: density {psd} per Hz");
        }
    }
    for (i, a) in sequences.iter().enumerate() {
        for b in &sequences[i + 1..] {
            assert_ne!(a[..10], b[..10], "two seeds give different signals");
        }
    }
    let twice = std::thread::scope(|s| {
        let runs: Vec<_> = (0..2).map(|_| s.spawn(|| noise_values(3))).collect();
        runs.into_iter().map(|h| h.join().expect("a run")).collect::<Vec<_>>()
    });
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
    assert_eq!(bits(&twice[0]), bits(&sequences[2]), "seed 3 on a thread");
    assert_eq!(bits(&twice[1]), bits(&sequences[2]), "seed 3 on another thread");
}
