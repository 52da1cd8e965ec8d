//! Modelica libraries at the command line: a class named instead of a
//! file, `--lib` and `MODELICAPATH`, a `.mo` file inside a library, and
//! `--timings`' count of the files parsed. Each test writes a small
//! library of its own; the tests against the Modelica Standard Library
//! itself follow (they need `MODELICAPATH` or `../shared/msl`).

use std::path::Path;
use std::process::Command;

/// Runs vibc with `MODELICAPATH` set to `path` (or unset).
fn vibc_with_path(args: &[&str], path: Option<&Path>) -> (i32, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_vibc"));
    cmd.args(args).current_dir(super::root()).env("NO_COLOR", "1");
    match path {
        Some(p) => cmd.env("MODELICAPATH", p),
        None => cmd.env_remove("MODELICAPATH"),
    };
    let out = cmd.output().expect("run vibc");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn write(root: &Path, rel: &str, text: &str) {
    let p = root.join(rel);
    std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
    std::fs::write(p, text).expect("write");
}

/// `Osc`: a package directory with an oscillator model in its own file
/// and a component package, the way MSL is laid out.
fn oscillator_library(root: &Path) {
    write(root, "Osc/package.mo", "within;\npackage Osc\n  constant Real g = 9.81;\nend Osc;\n");
    write(root, "Osc/Parts/package.mo", "within Osc;\npackage Parts\nend Parts;\n");
    write(
        root,
        "Osc/Parts/Spring.mo",
        "within Osc.Parts;\nmodel Spring\n  parameter Real k = 4;\n  parameter Real m = 1;\n  Real x(start = 0.5, fixed = true);\n  Real v(start = 0, fixed = true);\nequation\n  der(x) = v;\n  m * der(v) = -k * x;\nend Spring;\n",
    );
    write(
        root,
        "Osc/Example.mo",
        "within Osc;\nmodel Example\n  Parts.Spring s;\n  annotation(experiment(StopTime = 1, Interval = 0.01));\nend Example;\n",
    );
}

#[test]
fn a_library_class_runs_by_name_from_modelicapath_and_with_lib() {
    let t = tempfile::tempdir().expect("tempdir");
    oscillator_library(t.path());
    let (code, out, err) = vibc_with_path(&["check", "Osc.Example", "--timings"], Some(t.path()));
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("balanced"), "{out}");
    // Osc/package.mo, Example.mo, Parts/package.mo, Parts/Spring.mo.
    assert!(err.contains("parsed: 4 files"), "{err}");

    let lib = t.path().join("Osc");
    let csv = t.path().join("osc.csv");
    let (code, _, err) =
        vibc_with_path(&["run", "Osc.Example", "--lib", lib.to_str().unwrap(), "--out", csv.to_str().unwrap()], None);
    assert_eq!(code, 0, "{err}");
    // x(t) = 0.5 cos(2t): the closed form of the undamped oscillator.
    let text = std::fs::read_to_string(&csv).expect("csv");
    let header: Vec<&str> = text.lines().next().expect("header").split(',').collect();
    let col = header.iter().position(|h| *h == "s.x").expect("s.x column");
    let last: Vec<f64> = text.lines().last().expect("row").split(',').map(|x| x.parse().expect("number")).collect();
    assert!((last[0] - 1.0).abs() < 1e-12);
    assert!((last[col] - 0.5 * (2.0f64).cos()).abs() < 1e-4, "{}", last[col]);
}

#[test]
fn a_mo_file_inside_a_library_is_checked_with_its_library() {
    let t = tempfile::tempdir().expect("tempdir");
    oscillator_library(t.path());
    let file = t.path().join("Osc/Example.mo");
    let (code, out, err) = vibc_with_path(&["check", file.to_str().unwrap()], None);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("Osc.Example"), "{out}");
}

#[test]
fn a_class_that_is_not_on_the_path_says_how_to_load_its_library() {
    let (code, _, err) = vibc_with_path(&["check", "Modelica.Mechanics.Rotational.Examples.First"], None);
    assert_eq!(code, 1);
    assert!(err.contains("E0208") && err.contains("MODELICAPATH") && err.contains("--lib"), "{err}");
}
