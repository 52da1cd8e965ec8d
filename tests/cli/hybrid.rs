//! Hybrid models at the command line: `vibc check` counts
//! `when`-equations, discrete variables, `pre` and algorithm sections and
//! says whether the model is balanced; `vibc run` simulates `when`, `pre`,
//! `edge`, `change`, `reinit`, `terminate` and `initial()` with the event
//! iteration (issue 16), checked against closed forms derived in the tests
//! (a bouncing ball, stick-slip on a belt), with its event log
//! (`--events`); algorithm sections stop with E0310 (not supported yet),
//! and the analyses hold the discrete state at the operating time (W0505).

use super::vibc;
use std::path::Path;

/// A ball that counts its bounces; by hand: unknowns h, v, vImpact, n
/// (4), equations der(h), der(v) and the when equation's two (4).
const BOUNCE: &str = "model Bounce
  parameter Real e = 0.8;
  Real h(start = 1, fixed = true);
  Real v(start = 0, fixed = true);
  discrete Real vImpact(start = 0);
  Integer n(start = 0);
equation
  der(h) = v;
  der(v) = -9.81;
  when h < 0 then
    vImpact = pre(v);
    n = pre(n) + 1;
    reinit(v, -e*pre(v));
  end when;
end Bounce;
";

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write model");
    p.to_str().expect("UTF-8 path").to_string()
}

#[test]
fn check_counts_a_when_equation_and_says_balanced() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = write(dir.path(), "bounce.vib", BOUNCE);
    let (code, out, err) = vibc(&["check", &file]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("5 scalar variables (4 unknowns, 1 parameter); 4 equations for 4 unknowns")
            && out.contains("The model is balanced."),
        "{out}"
    );
}

/// A ball dropped from h0 = 1 m onto a floor with restitution e: the
/// `when` on `h < 0` reverses the velocity (`reinit`), another records
/// each apex (where `v` becomes negative).
const BALL: &str = "model Ball
  parameter Real g = 9.81;
  parameter Real e = 0.8 \"restitution\";
  Real h(start = 1, fixed = true);
  Real v(start = 0, fixed = true);
  Integer n(start = 0) \"bounces\";
  discrete Real apex(start = 0);
equation
  der(h) = v;
  der(v) = -g;
  when h < 0 then
    reinit(v, -e*pre(v));
    n = pre(n) + 1;
  end when;
  when v < 0 then
    apex = h;
  end when;
  annotation(experiment(StopTime = 3, Tolerance = 1e-10));
end Ball;
";

/// `vibc run` of `text` (written to `dir/name`) with its results and its
/// event log in `dir`: the summary, the CSV and the log. The run must
/// succeed.
fn run_logged(dir: &Path, name: &str, text: &str) -> (String, std::path::PathBuf, std::path::PathBuf) {
    let file = write(dir, name, text);
    let (csv, log) = (dir.join("results.csv"), dir.join("events.json"));
    let paths = [csv.to_str().expect("path"), log.to_str().expect("path")];
    let (code, out, err) = vibc(&["run", &file, "--out", paths[0], "--events", paths[1], "--no-plot"]);
    assert_eq!(code, 0, "{err}");
    (out, csv, log)
}

/// The event log of a run: (time, fired conditions, changed variables as
/// (name, before, after)).
type Event = (f64, Vec<String>, Vec<(String, f64, f64)>);

fn event_log(path: &Path) -> Vec<Event> {
    let text = std::fs::read_to_string(path).expect("event log");
    let json: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    let events = json.as_array().expect("an array of events");
    events
        .iter()
        .map(|e| {
            let fired = e["fired"].as_array().expect("fired").iter().map(|c| c.as_str().unwrap_or("").to_string());
            let changed = e["changed"].as_array().expect("changed").iter().map(|c| {
                let name = c[0].as_str().expect("name").to_string();
                (name, c[1].as_f64().unwrap_or(f64::NAN), c[2].as_f64().unwrap_or(f64::NAN))
            });
            (e["time"].as_f64().expect("time"), fired.collect(), changed.collect())
        })
        .collect()
}

/// Free fall between impacts, derived here: the first impact at
/// t1 = √(2h0/g) with speed v1 = √(2 g h0); bounce n leaves at eⁿ·v1, so
/// it lasts 2eⁿv1/g and its apex is e²ⁿ·h0.
#[test]
fn a_bouncing_ball_matches_free_fall_between_impacts() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (out, csv, log) = run_logged(dir.path(), "ball.vib", BALL);
    assert!(out.contains("events)"), "the summary counts the events: {out}");
    let (g, e, h0) = (9.81f64, 0.8f64, 1.0f64);
    let v1 = (2.0 * g * h0).sqrt();
    let events = event_log(&log);
    let impacts: Vec<&Event> = events.iter().filter(|ev| ev.1.iter().any(|c| c == "h < 0")).collect();
    let apexes: Vec<&Event> = events.iter().filter(|ev| ev.1.iter().any(|c| c == "v < 0")).collect();
    assert!(impacts.len() >= 5 && apexes.len() >= 6, "{events:?}");
    let mut t_impact = (2.0 * h0 / g).sqrt();
    for (n, ev) in impacts.iter().take(5).enumerate() {
        assert!((ev.0 - t_impact).abs() < 1e-8, "impact {}: at {} s, expected {t_impact}", n + 1, ev.0);
        // The velocity reverses: -e times the speed it arrived with.
        let arrives = -e.powi(n as i32) * v1;
        let dv = ev.2.iter().find(|c| c.0 == "v").expect("v changes");
        assert!((dv.1 - arrives).abs() < 1e-7 && (dv.2 + e * arrives).abs() < 1e-7, "impact {}: {dv:?}", n + 1);
        let dn = ev.2.iter().find(|c| c.0 == "n").expect("n counts");
        assert_eq!((dn.1, dn.2), (n as f64, n as f64 + 1.0));
        t_impact += 2.0 * e.powi(n as i32 + 1) * v1 / g;
    }
    // The first apex is the drop itself, at the start (`v < 0` just after
    // t = 0, where v = 0); then e^(2n)·h0.
    assert_eq!(apexes[0].0, 0.0, "{:?}", apexes[0]);
    for (n, ev) in apexes.iter().take(6).enumerate() {
        let apex = ev.2.iter().find(|c| c.0 == "apex").map(|c| c.2).unwrap_or(f64::NAN);
        let expected = e.powi(2 * n as i32) * h0;
        assert!(((apex - expected) / expected).abs() < 1e-8, "apex {n}: {apex}, expected {expected}");
    }
    // Two rows at each impact, both at its time: just before (h at the
    // floor, falling) and just after (rising).
    let (names, rows) = super::table(&csv);
    let col = |n: &str| names.iter().position(|x| x == n).expect(n);
    let (t, v) = (col("time"), col("v"));
    let at_first: Vec<&Vec<f64>> = rows.iter().filter(|r| r[t] == impacts[0].0).collect();
    assert_eq!(at_first.len(), 2, "two rows at the first impact");
    assert!((at_first[0][v] + v1).abs() < 1e-7 && (at_first[1][v] - e * v1).abs() < 1e-7, "{at_first:?}");
    assert!(rows.windows(2).all(|w| w[1][t] >= w[0][t]), "times never go back");
}

/// Running into the Zeno point (t* = t1 + (2v1/g)·e/(1 − e) ≈ 4.0637 s)
/// stops with E0509 and the results so far, instead of letting the ball
/// fall through the floor once the bounces are too short to see.
#[test]
fn a_bouncing_ball_stops_at_its_zeno_point_with_e0509() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = write(dir.path(), "ball.vib", BALL);
    let csv = dir.path().join("ball.csv");
    let (code, _, err) = vibc(&["run", &file, "--out", csv.to_str().expect("path"), "--no-plot", "--stop-time", "6"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0509]: Zeno behaviour at t = 4.06"), "{err}");
    let (g, e) = (9.81f64, 0.8f64);
    let v1 = (2.0 * g).sqrt();
    let zeno = (2.0 / g).sqrt() + 2.0 * v1 / g * e / (1.0 - e);
    let near = err.split("accumulate near t = ").nth(1).and_then(|s| s.split_whitespace().next()).expect("a time");
    let near: f64 = near.parse().expect("a number");
    assert!((near - zeno).abs() < 1e-5, "{near} vs {zeno}");
    let (names, rows) = super::table(&csv);
    let h = names.iter().position(|n| n == "h").expect("h");
    assert!(rows.iter().all(|r| r[h] > -1e-6), "never below the floor");
    assert!(rows.last().expect("rows")[0] < zeno, "the results stop before the Zeno point");
}

/// A mass on a belt moving at vb, tied to the wall by a spring k, with
/// Coulomb friction (static Fs above kinetic Fk), written with a mode
/// Integer, `pre` and start flags as MSL's friction elements are (the
/// mode and the acceleration depend on each other: the event iteration
/// solves them). Derived here: stuck until k·x = Fs (t = Fs/(k·vb)), then
/// a slip about x_k = Fk/k, x − x_k = A·cos ωτ + (vb/ω)·sin ωτ with
/// A = (Fs − Fk)/k, until the speed is vb again at ωτ = 2π − 2·atan(Aω/vb)
/// (where x = x_k − A); stuck again for 2A/vb; and so on.
#[test]
fn stick_slip_on_a_belt_matches_the_piecewise_closed_form() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (_, csv, log) = run_logged(dir.path(), "belt.vib", BELT);
    let (exact, t_break, slip, period) = belt_closed_form();
    let (names, rows) = super::table(&csv);
    let (t, x) = (0, names.iter().position(|n| n == "x").expect("x"));
    let worst = rows.iter().map(|r| (r[x] - exact(r[t])).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-6, "position off by {worst} m");
    // The switching times: the mode goes 0 → −1 at each breakaway and
    // back to 0 where the mass moves with the belt again.
    let events = event_log(&log);
    let switches: Vec<(f64, f64)> =
        events.iter().filter_map(|e| e.2.iter().find(|c| c.0 == "mode").map(|c| (e.0, c.2))).collect();
    let mut expected = Vec::new();
    let mut tb = t_break;
    while tb < 5.0 {
        expected.push((tb, -1.0));
        if tb + slip < 5.0 {
            expected.push((tb + slip, 0.0));
        }
        tb += period;
    }
    assert_eq!(switches.len(), expected.len(), "{switches:?} vs {expected:?}");
    for (got, want) in switches.iter().zip(&expected) {
        assert!((got.0 - want.0).abs() < 1e-6 && got.1 == want.1, "{got:?} vs {want:?}");
    }
}

/// The belt model (`tests/fmu/stick_slip.vib`, which the FMU tests export too).
const BELT: &str = include_str!("../fmu/stick_slip.vib");

/// `terminate` ends the run successfully where its `when` fires, with its
/// message; `when initial()` fires at the start; `edge` and `change`.
#[test]
fn terminate_initial_edge_and_change() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = write(
        dir.path(),
        "t.vib",
        "model T
  Real x(start = 0, fixed = true);
  discrete Real x0(start = -1);
  Boolean high(start = false);
  Integer rises(start = 0);
  Integer changes(start = 0);
equation
  der(x) = 1;
  high = x > 0.25;
  when initial() then
    x0 = x + 10;
  end when;
  when edge(high) then
    rises = pre(rises) + 1;
  end when;
  when change(high) then
    changes = pre(changes) + 1;
  end when;
  when x > 0.5 then
    terminate(\"x reached 0.5\");
  end when;
  annotation(experiment(StopTime = 2));
end T;
",
    );
    let csv = dir.path().join("t.csv");
    let (code, out, err) = vibc(&["run", &file, "--out", csv.to_str().expect("path"), "--no-plot"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("terminated at t = 0.5"), "{out}");
    assert!(out.contains("x reached 0.5"), "{out}");
    let (names, rows) = super::table(&csv);
    let col = |n: &str| names.iter().position(|x| x == n).expect(n);
    let last = rows.last().expect("rows");
    assert!((last[0] - 0.5).abs() < 1e-9, "the last row is at the terminate: {last:?}");
    assert!((last[col("x")] - 0.5).abs() < 1e-6);
    assert_eq!(last[col("x0")], 10.0, "`when initial()` fired at the start");
    assert_eq!((last[col("rises")], last[col("changes")]), (1.0, 1.0));
    assert_eq!(rows[0][col("x0")], 10.0);
}

/// A `reinit` of a variable that is not a state, a discrete variable that
/// never settles at an event, an `assert` inside a `when` that fails, and
/// the analyses (not yet for events).
#[test]
fn hybrid_errors_are_diagnosed() {
    let dir = tempfile::tempdir().expect("temp dir");
    let not_state = write(
        dir.path(),
        "ns.vib",
        "model NS
  Real x(start = 0, fixed = true);
  Real y;
equation
  der(x) = 1;
  y = 2*x;
  when x > 1 then
    reinit(y, 0);
  end when;
end NS;
",
    );
    let (code, _, err) = vibc(&["run", &not_state]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0315]: `reinit(y, …)`: `y` is not a state"), "{err}");
    assert!(err.contains("ns.vib:8:5"), "{err}");
    let flip = write(
        dir.path(),
        "flip.vib",
        "model Flip
  Real x(start = 0, fixed = true);
  Boolean b(start = false);
equation
  der(x) = 1;
  b = not pre(b);
end Flip;
",
    );
    let (code, _, err) = vibc(&["run", &flip, "--no-plot", "--out", dir.path().join("f.csv").to_str().expect("path")]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0508]: the event iteration at t = 0 did not settle after 100 rounds"), "{err}");
    assert!(err.contains("still changing: b"), "{err}");
    let asserting = write(
        dir.path(),
        "assert.vib",
        "model A
  Real x(start = 0, fixed = true);
equation
  der(x) = 1;
  when x > 0.5 then
    assert(x < 0.4, \"x went past 0.4\");
  end when;
end A;
",
    );
    let out = dir.path().join("a.csv");
    let (code, _, err) = vibc(&["run", &asserting, "--no-plot", "--out", out.to_str().expect("path")]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0507]: assertion failed at t = 0.5") && err.contains("x went past 0.4"), "{err}");
    assert!(err.contains("assert.vib:6:5"), "points at the assert: {err}");
    let (_, rows) = super::table(&out);
    assert!(rows.last().is_some_and(|r| r[0] <= 0.5 + 1e-9), "the rows up to the event are kept");
}

/// The analyses hold the discrete state at its values at the operating
/// time, and say so (W0505): at t = 1 the ball has bounced once (at
/// √(2/g) = 0.45 s) and its last apex was e²·h0 = 0.64 m; in free flight
/// A = [[0, 1], [0, 0]].
#[test]
fn the_analyses_hold_the_discrete_state_at_the_operating_time() {
    let dir = tempfile::tempdir().expect("temp dir");
    let ball = write(dir.path(), "ball.vib", BALL);
    let (code, out, err) = vibc(&["linearize", &ball, "--at", "1", "--json"]);
    assert_eq!(code, 0, "{err}");
    let json: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let w = json["operating_point"]["warnings"]
        .as_array()
        .expect("warnings")
        .iter()
        .find(|w| w["code"] == "W0505")
        .expect("W0505");
    let message = w["message"].as_str().expect("message");
    assert!(message.contains("n = 1") && message.contains("apex = 0.6399999"), "{message}");
    let a = &json["A"];
    let entry = |i: usize, j: usize| a[i][j].as_f64().expect("a number");
    assert_eq!((entry(0, 0), entry(0, 1), entry(1, 0), entry(1, 1)), (0.0, 1.0, 0.0, 0.0), "{a}");
    let (code, _, err) = vibc(&["modes", &ball]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning[W0505]") && err.contains("n = 0, apex = 1"), "{err}");
}

/// An algorithm section counts one equation per variable it assigns and
/// runs as their values after the section (symbolic execution): here
/// y = 2x + 1 and z = −y, so der(x) = 1 − 0.1z = 1.1 + 0.2x and, derived
/// by hand, x = 5.5(e^(0.2t) − 1).
#[test]
fn an_algorithm_counts_its_assignments_and_runs_as_their_final_values() {
    let dir = tempfile::tempdir().expect("temp dir");
    // Unknowns x, y, z; equations der(x) and the algorithm's y and z.
    let file = write(
        dir.path(),
        "alg.vib",
        "model Alg
  Real x(start = 0, fixed = true);
  Real y;
  Real z;
algorithm
  y := 2*x;
  y := y + 1;
  z := -y;
equation
  der(x) = 1 - 0.1*z;
  annotation(experiment(StopTime = 2, Interval = 0.1, Tolerance = 1e-10));
end Alg;
",
    );
    let (code, out, err) = vibc(&["check", &file]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("3 equations for 3 unknowns"), "{out}");
    let csv = dir.path().join("alg.csv");
    let (code, _, err) = vibc(&["run", &file, "--no-plot", "--out", csv.to_str().expect("path")]);
    assert_eq!(code, 0, "{err}");
    let (names, rows) = super::table(&csv);
    let col = |n: &str| names.iter().position(|x| x == n).expect(n);
    for r in &rows {
        let x = 5.5 * ((0.2 * r[0]).exp() - 1.0);
        // (IDA's absolute tolerance stays at its default, 1e-8.)
        assert!((r[col("x")] - x).abs() < 2e-7, "{r:?} against x = {x}");
        assert!((r[col("z")] + 2.0 * r[col("x")] + 1.0).abs() < 1e-12, "{r:?}");
    }
}

/// `if` and `for` statements, a `when` statement with `elsewhen`, an
/// `assert` and an `initial algorithm`, each lowered to what it means:
/// a saturated, sign-switched gain (`if`), a sum (`for`), a counter of
/// upward crossings of sin(2πt) through 0.5 and of downward ones
/// through −0.5 (`when`/`elsewhen`, each leaving the other's variable at
/// its `pre`), and a start value computed by the initial algorithm.
/// Derived here: sin(2πt) = 0.5 rises through it at t = 1/12 + k and
/// −0.5 falls through it at t = 7/12 + k.
#[test]
fn if_for_when_and_initial_algorithm_statements_are_lowered() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = write(
        dir.path(),
        "stmts.vib",
        "model Stmts
  parameter Real k = 3;
  Real u;
  Real y \"k·u, within ±2\";
  Real s \"1 + 2 + 3 times u\";
  Integer up(start = 0, fixed = true);
  Integer down(start = 0, fixed = true);
  Real x(fixed = false);
initial algorithm
  x := 2*k;
algorithm
  y := k*u;
  if y > 2 then
    y := 2;
  elseif y < -2 then
    y := -2;
  end if;
  s := 0;
  for i in 1:3 loop
    s := s + i*u;
  end for;
  when u > 0.5 then
    up := up + 1;
  elsewhen u < -0.5 then
    down := down + 1;
  end when;
  assert(s < 7, \"s stays below 7\");
equation
  u = sin(2*pi*time);
  der(x) = 0;
  annotation(experiment(StopTime = 2.7, Interval = 0.01, Tolerance = 1e-10));
end Stmts;
",
    );
    let (_, csv, log) = run_logged(dir.path(), "stmts.vib", &std::fs::read_to_string(&file).expect("model"));
    let (names, rows) = super::table(&csv);
    let col = |n: &str| names.iter().position(|x| x == n).expect(n);
    for r in &rows {
        let u = (2.0 * std::f64::consts::PI * r[0]).sin();
        assert!((r[col("y")] - (3.0 * u).clamp(-2.0, 2.0)).abs() < 1e-9, "{r:?}");
        assert!((r[col("s")] - 6.0 * u).abs() < 1e-9, "{r:?}");
        assert_eq!(r[col("x")], 6.0, "the initial algorithm's x = 2k");
    }
    // The counters change only at their crossings, each by one.
    let events = event_log(&log);
    let ups: Vec<f64> = events.iter().filter(|e| e.2.iter().any(|c| c.0 == "up")).map(|e| e.0).collect();
    let downs: Vec<f64> = events.iter().filter(|e| e.2.iter().any(|c| c.0 == "down")).map(|e| e.0).collect();
    let expect_ups = [1.0 / 12.0, 1.0 + 1.0 / 12.0, 2.0 + 1.0 / 12.0];
    let expect_downs = [7.0 / 12.0, 1.0 + 7.0 / 12.0, 2.0 + 7.0 / 12.0];
    assert_eq!(ups.len(), 3, "{ups:?}");
    assert_eq!(downs.len(), 3, "{downs:?}");
    for (got, want) in ups.iter().zip(expect_ups).chain(downs.iter().zip(expect_downs)) {
        assert!((got - want).abs() < 1e-8, "{got} vs {want}");
    }
    let last = rows.last().expect("rows");
    assert_eq!((last[col("up")], last[col("down")]), (3.0, 3.0));
}

/// What the lowering cannot handle yet stays an algorithm section, and a
/// run names the construct (E0310) instead of computing something else.
#[test]
fn an_algorithm_with_a_while_loop_is_refused_by_name() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = write(
        dir.path(),
        "while.vib",
        "model W
  Real x(start = 1, fixed = true);
  Real y;
algorithm
  y := 0;
  while y < x loop
    y := y + 0.5;
  end while;
equation
  der(x) = -y;
end W;
",
    );
    let (code, _, err) = vibc(&["run", &file, "--no-plot"]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("E0310")
            && err.contains(
                "a `while` loop whose condition varies at run time in an `algorithm` section is not supported yet"
            ),
        "{err}"
    );
    assert!(err.contains("while.vib:6:3"), "points at the loop: {err}");
}

#[test]
fn branches_assigning_different_variables_fail_the_check_with_e0315() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = write(
        dir.path(),
        "bad.vib",
        "model Bad
  Real x(start = 0, fixed = true);
  discrete Real a;
  discrete Real b;
equation
  der(x) = 1;
  when x > 1 then
    a = 1;
    b = 2;
  elsewhen x > 2 then
    a = 3;
  end when;
end Bad;
",
    );
    let (code, _, err) = vibc(&["check", &file]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0315]: the branches of a `when` equation must assign the same variables"), "{err}");
    assert!(err.contains("this branch assigns `a`"), "{err}");
}

/// The belt's closed form (see the stick-slip test): the position at t,
/// the breakaway time, the slip's duration and the period.
pub(super) fn belt_closed_form() -> (impl Fn(f64) -> f64, f64, f64, f64) {
    let (m, k, vb, fs, fk) = (1.0f64, 10.0f64, 0.1f64, 1.0f64, 0.7f64);
    let w = (k / m).sqrt();
    let (xs, xk) = (fs / k, fk / k);
    let a = xs - xk;
    let slip = (2.0 * std::f64::consts::PI - 2.0 * (a * w / vb).atan()) / w;
    let period = slip + 2.0 * a / vb;
    let t_break = xs / vb;
    let exact = move |t: f64| {
        if t <= t_break {
            return vb * t;
        }
        let tau = (t - t_break) % period;
        if tau < slip {
            xk + a * (w * tau).cos() + vb / w * (w * tau).sin()
        } else {
            xk - a + vb * (tau - slip)
        }
    };
    (exact, t_break, slip, period)
}
