//! `inner`/`outer` and `replaceable`/`redeclare` at the command line:
//! simulated results against closed forms derived by hand, the warning
//! for a default inner component, and the rendered errors.

use super::{table, vibc};
use std::path::Path;

const MODELS: &str = r#"
model World
  parameter Real g = 9.81;
end World;
model Body
  outer World world;
  Real v(start = 0, fixed = true);
equation
  der(v) = world.g;
end Body;
model Mid
  Body b;
end Mid;
model Fall "v = g t with the inner world's g = 3, two levels up"
  Mid mid;
  inner World world(g = 3);
  annotation(experiment(StopTime = 2, Interval = 0.5));
end Fall;
model DefaultFall "no inner world: the default one, g = 9.81"
  Mid mid;
  annotation(experiment(StopTime = 2, Interval = 0.5));
end DefaultFall;
partial model PWorld
  parameter Real g = 1;
end PWorld;
model PBody
  outer PWorld world;
end PBody;
model NoDefault
  PBody b;
end NoDefault;
model Spring
  parameter Real k = 1;
  Real f;
  Real x;
equation
  f = k * x;
end Spring;
model StiffSpring
  extends Spring(k = 4);
end StiffSpring;
model Osc "x'' = -(k/m) x, x(0) = 1: x = cos(sqrt(k/m) t), period 2 pi sqrt(m/k)"
  replaceable Spring s constrainedby Spring;
  parameter Real m = 1;
  Real v(start = 0, fixed = true);
  Real x(start = 1, fixed = true);
equation
  s.x = x;
  der(x) = v;
  m * der(v) = -s.f;
end Osc;
model Soft
  Osc o;
  annotation(experiment(StopTime = 6.283185307179586, Interval = 0.01));
end Soft;
model Stiff
  Osc o(redeclare StiffSpring s);
  annotation(experiment(StopTime = 6.283185307179586, Interval = 0.01));
end Stiff;
model NotSpring
  parameter Real k = 1;
end NotSpring;
model Misfit
  Osc o(redeclare NotSpring s);
end Misfit;
"#;

fn write_models(dir: &Path) -> String {
    let p = dir.join("redeclare.vib");
    std::fs::write(&p, MODELS).expect("write");
    p.to_string_lossy().into_owned()
}

/// The column `name` of a results file, as (time, value) rows.
fn column(csv: &Path, name: &str) -> Vec<(f64, f64)> {
    let (header, rows) = table(csv);
    let i = header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no {name} in {header:?}"));
    rows.iter().map(|r| (r[0], r[i])).collect()
}

fn run(file: &str, model: &str, out: &Path) -> String {
    let (code, _, err) =
        vibc(&["run", file, "--model", model, "--out", out.to_str().unwrap(), "--no-plot", "--tol", "1e-9"]);
    assert_eq!(code, 0, "{err}");
    err
}

#[test]
fn an_outer_world_two_levels_up_gives_its_gravity() {
    let t = tempfile::tempdir().expect("tempdir");
    let file = write_models(t.path());
    let out = t.path().join("fall.csv");
    let err = run(&file, "Fall", &out);
    assert!(!err.contains("W0202"), "{err}");
    for (time, v) in column(&out, "mid.b.v") {
        assert!((v - 3.0 * time).abs() < 1e-6, "v({time}) = {v}, expected {}", 3.0 * time);
    }
}

#[test]
fn a_missing_inner_is_a_default_one_with_a_warning_or_an_error_for_a_partial_class() {
    let t = tempfile::tempdir().expect("tempdir");
    let file = write_models(t.path());
    let out = t.path().join("default.csv");
    let err = run(&file, "DefaultFall", &out);
    assert!(err.contains("warning[W0202]"), "{err}");
    let last = *column(&out, "mid.b.v").last().expect("rows");
    assert!((last.1 - 9.81 * 2.0).abs() < 1e-6, "{last:?}");

    let (code, _, err) = vibc(&["check", &file, "--model", "NoDefault"]);
    assert_eq!(code, 1);
    assert!(err.contains("error[E0215]") && err.contains("partial"), "{err}");
}

#[test]
fn a_redeclared_spring_changes_the_period_of_the_oscillator() {
    let t = tempfile::tempdir().expect("tempdir");
    let file = write_models(t.path());
    // k = 1, m = 1: x = cos(t); k = 4: x = cos(2t), period π instead of 2π.
    for (model, k) in [("Soft", 1.0_f64), ("Stiff", 4.0)] {
        let out = t.path().join(format!("{model}.csv"));
        run(&file, model, &out);
        let rows = column(&out, "o.x");
        for &(time, x) in &rows {
            let exact = (k.sqrt() * time).cos();
            assert!((x - exact).abs() < 1e-4, "{model}: x({time}) = {x}, expected {exact}");
        }
        // Upward zero crossings: one per period.
        let crossings: Vec<f64> = rows.windows(2).filter(|w| w[0].1 < 0.0 && w[1].1 >= 0.0).map(|w| w[1].0).collect();
        let period = 2.0 * std::f64::consts::PI / k.sqrt();
        assert_eq!(crossings.len(), (2.0 * std::f64::consts::PI / period).round() as usize, "{model}: {crossings:?}");
    }
}

#[test]
fn a_redeclaration_that_breaks_the_constraining_type_is_an_error() {
    let t = tempfile::tempdir().expect("tempdir");
    let file = write_models(t.path());
    let (code, _, err) = vibc(&["check", &file, "--model", "Misfit"]);
    assert_eq!(code, 1);
    assert!(err.contains("error[E0216]"), "{err}");
    assert!(err.contains("`NotSpring` does not fit the constraining type `Spring`: it has no `f`, `x`"), "{err}");
    assert!(err.contains("help:"), "{err}");
}
