//! Hybrid constructs at the command line (issue 15): `vibc check` counts
//! `when`-equations, discrete variables, `pre` and algorithm sections and
//! says whether the model is balanced; `vibc run`, `flatten --stage
//! reduced` and the analysis commands stop with E0310 at the construct,
//! exit code 1, and write no results.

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

#[test]
fn run_and_the_commands_that_simulate_stop_with_e0310_at_the_construct() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = write(dir.path(), "bounce.vib", BOUNCE);
    let csv = dir.path().join("out.csv");
    let (code, _, err) = vibc(&["run", &file, "--out", csv.to_str().expect("path")]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0310]: `when` equations are not supported yet in simulation"), "{err}");
    assert!(err.contains("bounce.vib:10:3"), "points at the when equation: {err}");
    assert!(err.contains("hybrid support"), "the hint names what is coming: {err}");
    assert!(!csv.exists(), "no results are written");
    for args in [&["flatten", "--stage", "reduced"][..], &["modes"][..]] {
        let mut all = args.to_vec();
        all.push(&file);
        let (code, _, err) = vibc(&all);
        assert_ne!(code, 0, "{args:?}: {err}");
        assert!(err.contains("E0310") && err.contains("not supported yet in simulation"), "{args:?}: {err}");
    }
}

#[test]
fn an_algorithm_counts_two_equations_and_a_run_names_it() {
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
end Alg;
",
    );
    let (code, out, err) = vibc(&["check", &file]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("3 equations for 3 unknowns"), "{out}");
    let (code, _, err) = vibc(&["run", &file]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("`algorithm` sections are not supported yet in simulation"), "{err}");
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
