//! Records at the command line: a model of rotations written with
//! records (record functions, record equations, record bindings and a
//! record inside a connector), simulated and checked against the closed
//! form derived by hand.

use super::{table, vibc};
use std::path::Path;

const MODELS: &str = r#"
record Rot2 "a planar rotation: T = [cos, sin; -sin, cos], w its angular velocity"
  Real T[2,2];
  Real w;
end Rot2;
function planar
  input Real phi;
  input Real w = 0;
  output Rot2 R;
algorithm
  R := Rot2(T = [cos(phi), sin(phi); -sin(phi), cos(phi)], w = w);
end planar;
function compose "the rotation R2 after R1"
  input Rot2 R1;
  input Rot2 R2;
  output Rot2 R;
algorithm
  R := Rot2(T = R2.T*R1.T, w = R1.w + R2.w);
end compose;
function resolve1 "a vector in frame 2 resolved in frame 1"
  input Rot2 R;
  input Real v2[2];
  output Real v1[2];
algorithm
  v1 := transpose(R.T)*v2;
end resolve1;
connector Frame
  Rot2 R;
  flow Real t;
end Frame;
model Joint "frame_b turned by phi against frame_a"
  Frame frame_a;
  Frame frame_b;
  Real phi;
equation
  frame_b.R = compose(frame_a.R, planar(phi, der(phi)));
  frame_a.t = frame_b.t;
end Joint;
model Ground
  parameter Rot2 R0 = planar(0.3);
  Frame frame_b;
equation
  frame_b.R = R0;
end Ground;
model Tip
  Frame frame_a;
  Real r[2] "the tip's axis, resolved in the world";
equation
  frame_a.t = 0;
  r = resolve1(frame_a.R, {1, 0});
end Tip;
function rotateInSteps "rotation by phi in n steps: a loop, so called at run time, not inlined"
  input Real phi;
  input Real w;
  input Integer n = 4;
  output Rot2 R;
protected
  Real c;
  Real s;
algorithm
  R := Rot2(T = identity(2), w = w);
  for i in 1:n loop
    c := cos(phi/n);
    s := sin(phi/n);
    R.T := [c, s; -s, c]*R.T;
  end for;
end rotateInSteps;
function angleOf "the angle of a rotation (a loop: called at run time)"
  input Rot2 R;
  output Real a;
algorithm
  a := 0;
  for i in 1:1 loop
    a := atan2(R.T[1, 2], R.T[1, 1]);
  end for;
end angleOf;
model RunTime "records into and out of functions called at run time: a = phi = 0.2 + t"
  Real phi(start = 0.2, fixed = true);
  Rot2 R;
  Real a;
equation
  der(phi) = 1;
  R = rotateInSteps(phi, der(phi));
  a = angleOf(R);
  annotation(experiment(StopTime = 2, Interval = 0.1));
end RunTime;
model TwoJoints "ground at 0.3 rad, joints turning at 1 and 2 rad/s from 0 and 0.5 rad"
  Ground ground;
  Joint j1(phi(start = 0, fixed = true));
  Joint j2(phi(start = 0.5, fixed = true));
  Tip tip;
equation
  der(j1.phi) = 1;
  der(j2.phi) = 2;
  connect(ground.frame_b, j1.frame_a);
  connect(j1.frame_b, j2.frame_a);
  connect(j2.frame_b, tip.frame_a);
  annotation(experiment(StopTime = 2, Interval = 0.1));
end TwoJoints;
"#;

/// Runs `model` of MODELS (tolerance 1e-9); the results file, in a folder
/// that lives as long as the first value.
fn run(model: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let t = tempfile::tempdir().expect("tempdir");
    let file = t.path().join("records.vib");
    std::fs::write(&file, MODELS).expect("write");
    let out = t.path().join(format!("{model}.csv"));
    let (code, _, err) = vibc(&[
        "run",
        file.to_str().expect("utf-8"),
        "--model",
        model,
        "--out",
        out.to_str().expect("utf-8"),
        "--no-plot",
        "--tol",
        "1e-9",
    ]);
    assert_eq!(code, 0, "{model}: {err}");
    (t, out)
}

/// The column `name` of a results file, as (time, value) rows.
fn column(csv: &Path, name: &str) -> Vec<(f64, f64)> {
    let (header, rows) = table(csv);
    let i = header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no {name} in {header:?}"));
    rows.iter().map(|r| (r[0], r[i])).collect()
}

/// The tip's frame is turned by θ(t) = 0.3 + t + (0.5 + 2t): its rotation
/// matrix is [cos θ, sin θ; −sin θ, cos θ], its angular velocity 3 rad/s,
/// and its axis in the world {cos θ, sin θ}.
#[test]
fn rotations_written_with_records_compose_as_the_closed_form_says() {
    let (_dir, out) = run("TwoJoints");
    let theta = |t: f64| 0.8 + 3.0 * t;
    let checks: [(&str, &dyn Fn(f64) -> f64); 6] = [
        ("tip.frame_a.R.T[1,1]", &|t| theta(t).cos()),
        ("tip.frame_a.R.T[1,2]", &|t| theta(t).sin()),
        ("tip.frame_a.R.T[2,1]", &|t| -theta(t).sin()),
        ("tip.frame_a.R.w", &|_| 3.0),
        ("tip.r[1]", &|t| theta(t).cos()),
        ("tip.r[2]", &|t| theta(t).sin()),
    ];
    for (name, exact) in checks {
        let rows = column(&out, name);
        assert_eq!(rows.len(), 21, "{name}");
        for (time, v) in rows {
            assert!((v - exact(time)).abs() < 1e-6, "{name}({time}) = {v}, expected {}", exact(time));
        }
    }
}

/// Records passed to and returned from functions the interpreter runs
/// during the simulation (their loops keep them from being inlined): the
/// rotation built in four steps is rot(φ), and its angle read back is φ.
#[test]
fn records_pass_through_functions_called_at_run_time() {
    let (_dir, out) = run("RunTime");
    let phi = |t: f64| 0.2 + t;
    let checks: [(&str, &dyn Fn(f64) -> f64); 5] = [
        ("R.T[1,1]", &|t| phi(t).cos()),
        ("R.T[1,2]", &|t| phi(t).sin()),
        ("R.T[2,1]", &|t| -phi(t).sin()),
        ("R.w", &|_| 1.0),
        ("a", &phi),
    ];
    for (name, exact) in checks {
        for (time, v) in column(&out, name) {
            assert!((v - exact(time)).abs() < 1e-6, "{name}({time}) = {v}, expected {}", exact(time));
        }
    }
}
