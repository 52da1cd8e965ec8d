//! Modelica libraries at the command line: a class named instead of a
//! file, `--lib` and `MODELICAPATH`, a `.mo` file inside a library, and
//! `--timings`' count of the files parsed. Each test writes a small
//! library of its own; the tests against the Modelica Standard Library
//! itself follow (they need `MODELICAPATH` or `../shared/msl`).

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

/// Runs vibc with `MODELICAPATH` set to `path` (or unset).
pub(super) fn vibc_with_path(args: &[&str], path: Option<&Path>) -> (i32, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_vibc"));
    cmd.args(args).current_dir(super::root()).env("NO_COLOR", "1");
    super::with_test_cache(&mut cmd);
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
    assert!(err.contains("loaded: 4 files"), "{err}");

    let lib = t.path().join("Osc");
    let csv = t.path().join("osc.csv");
    let (code, _, err) = vibc_with_path(
        &["run", "Osc.Example", "--lib", lib.to_str().unwrap(), "--out", csv.to_str().unwrap(), "--no-plot"],
        None,
    );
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

// ------------------------------------------------------------------ MSL

/// The folder that holds MSL's `Modelica/`: an entry of `MODELICAPATH`,
/// else `../shared/msl` beside the repository. `None` (the tests say that
/// they skipped) when neither has it; with `CI=true` that is a failure.
pub(super) fn msl() -> Option<std::path::PathBuf> {
    let from_env = std::env::var("MODELICAPATH")
        .ok()
        .into_iter()
        .flat_map(|p| p.split(':').filter(|e| !e.is_empty()).map(std::path::PathBuf::from).collect::<Vec<_>>());
    let beside = super::root().join("../shared/msl");
    let found = from_env.chain([beside]).find(|d| d.join("Modelica/package.mo").is_file());
    if found.is_none() {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true: MSL is needed (set MODELICAPATH, or put it at ../shared/msl)"
        );
        eprintln!("skipped: MSL not found (set MODELICAPATH to the folder that contains Modelica/)");
    }
    found.map(|d| d.canonicalize().unwrap_or(d))
}

/// MSL's Mechanics examples, and how far vibc takes each one today: the
/// test fails when an example falls below its row (and says when one
/// rises above it, so the table can be raised).
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Reached {
    /// Compiling stops with E0310 ("not supported yet") and no other error.
    NotSupportedYet,
    /// Checks: balanced, no errors.
    Checked,
    /// Simulates to the reference's StopTime.
    Simulated,
    /// Every comparison signal is inside the tube around the reference.
    Matched,
}

/// Where each example is expected to get: every one with a reference
/// matches it (LossyGearDemo2's modes, where two elements stuck together
/// leave the split of their load open, with the least-norm split taken
/// afresh at each event, `solve/min_norm.rs`); Rotational HeatLosses has
/// no reference, and Vehicle runs MSL's tables in their C code
/// (`CombiTimeTable`).
const EXAMPLES: &[(&str, Reached)] = &[
    ("Translational.Examples.SignConvention", Reached::Matched),
    ("Translational.Examples.InitialConditions", Reached::Matched),
    ("Translational.Examples.WhyArrows", Reached::Matched),
    ("Translational.Examples.Accelerate", Reached::Matched),
    ("Translational.Examples.Damper", Reached::Matched),
    ("Translational.Examples.Oscillator", Reached::Matched),
    ("Translational.Examples.Sensors", Reached::Matched),
    ("Translational.Examples.PreLoad", Reached::Matched),
    ("Translational.Examples.ElastoGap", Reached::Matched),
    ("Rotational.Examples.First", Reached::Matched),
    ("Rotational.Examples.FirstGrounded", Reached::Matched),
    ("Rotational.Examples.ElasticBearing", Reached::Matched),
    ("Rotational.Examples.RollingWheel", Reached::Matched),
    ("Translational.Examples.Brake", Reached::Matched),
    ("Translational.Examples.EddyCurrentBrake", Reached::Matched),
    ("Translational.Examples.Friction", Reached::Matched),
    ("Translational.Examples.GenerationOfFMUs", Reached::Matched),
    ("Translational.Examples.HeatLosses", Reached::Matched),
    ("Translational.Examples.Vehicle", Reached::Matched),
    ("Rotational.Examples.Backlash", Reached::Matched),
    ("Rotational.Examples.CoupledClutches", Reached::Matched),
    ("Rotational.Examples.EddyCurrentBrake", Reached::Matched),
    ("Rotational.Examples.Friction", Reached::Matched),
    ("Rotational.Examples.GenerationOfFMUs", Reached::Matched),
    ("Rotational.Examples.HeatLosses", Reached::Simulated),
    ("Rotational.Examples.LossyGearDemo1", Reached::Matched),
    ("Rotational.Examples.LossyGearDemo2", Reached::Matched),
    ("Rotational.Examples.LossyGearDemo3", Reached::Matched),
    ("Rotational.Examples.OneWayClutch", Reached::Matched),
    ("Rotational.Examples.OneWayClutchDisengaged", Reached::Matched),
    ("Rotational.Examples.SimpleGearShift", Reached::Matched),
];

/// The one tolerance of the comparison: each signal within this fraction
/// of its range over the run (the range floored at 1e-10/RELATIVE for a
/// constant signal), on the reference's output grid.
const RELATIVE: f64 = 5e-3;
const FLOOR: f64 = 1e-10;

/// A reference result: the signals' names and columns, and the
/// experiment of its `creation.txt`.
pub(super) struct Reference {
    pub(super) signals: Vec<String>,
    pub(super) time: Vec<f64>,
    pub(super) columns: Vec<Vec<f64>>,
    pub(super) stop: f64,
    pub(super) interval: f64,
    pub(super) tolerance: f64,
}

pub(super) fn read_reference(dir: &Path, example: &str) -> Reference {
    let short = example.rsplit('.').next().expect("name");
    let creation = std::fs::read_to_string(dir.join("creation.txt")).expect("creation.txt");
    let setting = |key: &str| -> f64 {
        let line = creation.lines().find(|l| l.starts_with(&format!("{key}="))).expect(key);
        line[key.len() + 1..].split("//").next().expect("value").trim().parse().expect("a number")
    };
    let signals: Vec<String> = std::fs::read_to_string(dir.join("comparisonSignals.txt"))
        .expect("comparisonSignals.txt")
        .lines()
        .map(|l| l.trim().to_string())
        .filter(|l| !l.is_empty() && l != "time")
        .collect();
    let csv = std::fs::read_to_string(dir.join(format!("{short}.csv"))).expect("reference csv");
    let mut lines = csv.lines();
    let header: Vec<String> =
        lines.next().expect("header").split(',').map(|h| h.trim().trim_matches('"').to_string()).collect();
    let index: Vec<usize> =
        signals.iter().map(|s| header.iter().position(|h| h == s).expect("signal in the csv")).collect();
    let mut time = Vec::new();
    let mut columns = vec![Vec::new(); signals.len()];
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let row: Vec<f64> = line.split(',').map(|x| x.trim().parse().expect("number")).collect();
        time.push(row[0]);
        for (c, &i) in columns.iter_mut().zip(&index) {
            c.push(row[i]);
        }
    }
    Reference {
        signals,
        time,
        columns,
        stop: setting("StopTime"),
        interval: setting("Interval"),
        tolerance: setting("Tolerance"),
    }
}

/// vibc's result, linearly interpolated at `t`; at a time where vibc has
/// two rows (an event: the values before and after it), the row after,
/// the values the integration goes on from (at the start, the reference's
/// single row is the one the integration starts from too).
fn at(time: &[f64], values: &[f64], t: f64) -> f64 {
    let i = time.partition_point(|x| *x < t).min(time.len() - 1);
    if time[i] == t {
        return values[time.partition_point(|x| *x <= t) - 1];
    }
    if i == 0 || t > time[time.len() - 1] {
        return values[i];
    }
    let (t0, t1) = (time[i - 1], time[i]);
    let w = (t - t0) / (t1 - t0);
    values[i - 1] * (1.0 - w) + values[i] * w
}

/// Compares one signal on the reference's output grid (its rows at
/// multiples of the interval): each value within the tolerance of vibc's
/// at that time. Within one output interval of an event (a time the
/// reference repeats, for the values before and after it) the comparison
/// is a tube: the reference value must lie within the tolerance of the
/// range vibc's result spans over a window one interval wide on each side,
/// so that an event that vibc places a step apart still matches. Rows at
/// event times off the grid mark events and are not compared themselves.
pub(super) fn compare(reference: &Reference, k: usize, time: &[f64], values: &[f64]) -> Result<(), String> {
    let column = &reference.columns[k];
    let lo = column.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = column.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let tol = (RELATIVE * (hi - lo)).max(FLOOR);
    let dt = reference.interval;
    let events: Vec<f64> = reference.time.windows(2).filter(|w| w[0] == w[1]).map(|w| w[0]).collect();
    for (&t, &y) in reference.time.iter().zip(column) {
        let on_grid = ((t / dt) - (t / dt).round()).abs() < 1e-6;
        if !on_grid {
            continue;
        }
        let near_event = events.iter().any(|e| (t - e).abs() <= dt * (1.0 + 1e-9));
        let ok = if near_event {
            let mut window = vec![at(time, values, t - dt), at(time, values, t), at(time, values, t + dt)];
            let first = time.partition_point(|x| *x < t - dt);
            window.extend(time.iter().zip(values).skip(first).take_while(|(x, _)| **x <= t + dt).map(|(_, v)| *v));
            let wlo = window.iter().copied().fold(f64::INFINITY, f64::min);
            let whi = window.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            y >= wlo - tol && y <= whi + tol
        } else {
            (at(time, values, t) - y).abs() <= tol
        };
        if !ok {
            return Err(format!(
                "{} at t = {t}: reference {y}, vibc {} (tolerance {tol:.3e}{})",
                reference.signals[k],
                at(time, values, t),
                if near_event { ", near an event" } else { "" }
            ));
        }
    }
    Ok(())
}

/// How far vibc takes one example, and why it stopped there.
fn reach(msl: &Path, reference_root: &Path, example: &str, scratch: &Path) -> (Reached, String) {
    let class = format!("Modelica.Mechanics.{example}");
    let (code, _, err) = vibc_with_path(&["check", &class], Some(msl));
    let codes: Vec<&str> =
        err.lines().filter_map(|l| l.strip_prefix("error[")).filter_map(|l| l.split(']').next()).collect();
    if code != 0 {
        let only_not_yet = !codes.is_empty() && codes.iter().all(|c| *c == "E0310");
        let first = err.lines().find(|l| l.starts_with("error")).unwrap_or("").to_string();
        return if only_not_yet {
            (Reached::NotSupportedYet, first)
        } else {
            (Reached::NotSupportedYet, format!("FAILS: {first}"))
        };
    }
    let dir = reference_root.join(example.replace('.', "/"));
    let short = example.rsplit('.').next().expect("name");
    if !dir.join(format!("{short}.csv")).is_file() {
        // No reference result (Rotational HeatLosses has none): run with
        // the model's own experiment; simulating is as far as it can get.
        let csv = scratch.join(format!("{}.csv", example.replace('.', "_")));
        let (code, _, err) =
            vibc_with_path(&["run", &class, "--no-plot", "--out", csv.to_str().expect("utf-8")], Some(msl));
        return if code == 0 {
            (Reached::Simulated, "no reference result to compare with".to_string())
        } else {
            (Reached::Checked, err.lines().find(|l| l.starts_with("error")).unwrap_or("run failed").to_string())
        };
    }
    let reference = read_reference(&dir, example);
    let csv = scratch.join(format!("{}.csv", example.replace('.', "_")));
    let vars = reference.signals.join(",");
    let (stop, interval, tol) =
        (reference.stop.to_string(), reference.interval.to_string(), reference.tolerance.to_string());
    let (code, _, err) = vibc_with_path(
        &[
            "run",
            &class,
            "--stop-time",
            &stop,
            "--interval",
            &interval,
            "--tol",
            &tol,
            "--vars",
            &vars,
            "--no-plot",
            "--out",
            csv.to_str().expect("utf-8"),
        ],
        Some(msl),
    );
    if code != 0 {
        return (Reached::Checked, err.lines().find(|l| l.starts_with("error")).unwrap_or("run failed").to_string());
    }
    let text = std::fs::read_to_string(&csv).expect("result csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|x| x.parse().unwrap_or(f64::NAN)).collect()).collect();
    let time: Vec<f64> = rows.iter().map(|r| r[0]).collect();
    for (k, signal) in reference.signals.iter().enumerate() {
        let Some(col) = header.iter().position(|h| h == signal) else {
            return (Reached::Simulated, format!("{signal} is not in vibc's output"));
        };
        let values: Vec<f64> = rows.iter().map(|r| r[col]).collect();
        if let Err(why) = compare(&reference, k, &time, &values) {
            return (Reached::Simulated, why);
        }
    }
    (Reached::Matched, String::new())
}

#[test]
fn msl_mechanics_examples_reach_their_expected_stage() {
    let Some(msl) = msl() else { return };
    let reference_root = msl.parent().expect("parent").join("msl-reference/Modelica/Mechanics");
    assert!(reference_root.is_dir(), "no reference results at {}", reference_root.display());
    let scratch = tempfile::tempdir().expect("tempdir");
    let mut failures = Vec::new();
    let mut table = String::from("\nMSL Mechanics examples:\n");
    for &(example, expected) in EXAMPLES {
        let (reached, why) = reach(&msl, &reference_root, example, scratch.path());
        table.push_str(&format!("  {example:45} {reached:?} {why}\n"));
        let wrong_failure = reached == Reached::NotSupportedYet && why.starts_with("FAILS");
        if reached < expected || wrong_failure {
            failures.push(format!("{example}: expected {expected:?}, reached {reached:?}: {why}"));
        } else if reached > expected {
            eprintln!("{example} now reaches {reached:?} (expected {expected:?}): raise its row in EXAMPLES");
        }
    }
    eprintln!("{table}");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn the_comparison_tube_accepts_an_event_one_interval_late_and_rejects_a_wrong_value() {
    // A step at t = 0.5 that the reference shows as two rows at one time,
    // and an event row off the grid at t = 0.6 (not compared itself).
    let reference = Reference {
        signals: vec!["y".into()],
        time: vec![0.0, 0.25, 0.5, 0.5, 0.6, 0.6, 0.75, 1.0, 1.25, 1.5],
        columns: vec![vec![0.0, 0.0, 0.0, 1.0, 7.0, 1.0, 1.0, 1.0, 1.0, 1.0]],
        stop: 1.5,
        interval: 0.25,
        tolerance: 1e-6,
    };
    let time = [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5];
    let good = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0];
    // The step lands one output point late: inside the tube around it.
    assert!(compare(&reference, 0, &time, &good).is_ok());
    // Away from events, a value off by 1 % of the range is outside.
    assert!(compare(&reference, 0, &time, &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.07]).is_err());
    // Within 0.5 % of the range (7): inside.
    assert!(compare(&reference, 0, &time, &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.03]).is_ok());
    // Away from events there is no time tube: a step two intervals late
    // (at 1.0, where the reference is 1 and vibc still 0) is outside.
    assert!(compare(&reference, 0, &time, &[0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]).is_err());
}

/// The MSL example the tests of the other commands use: two 1-DOF
/// oscillators (m = 1 kg, c = 10⁴ N/m; the second with d = 10 N·s/m).
pub(super) const OSCILLATOR: &str = "Modelica.Mechanics.Translational.Examples.Oscillator";

#[test]
fn msl_loading_is_lazy_for_oscillator() {
    let Some(msl) = msl() else { return };
    let (code, _, err) = vibc_with_path(&["check", OSCILLATOR, "--timings"], Some(&msl));
    assert_eq!(code, 0, "{err}");
    let files: usize = err
        .lines()
        .find_map(|l| l.trim().strip_prefix("loaded: "))
        .and_then(|l| l.split(' ').next())
        .and_then(|n| n.parse().ok())
        .expect("the count of files loaded");
    // MSL has 2,509 files; the oscillator needs its own, its components'
    // and their interfaces', the units and the icons: about 35.
    assert!((10..=60).contains(&files), "{files} files parsed");
}

#[test]
fn an_msl_class_linearizes_and_has_the_modes_of_its_closed_form() {
    let Some(msl) = msl() else { return };
    let (code, out, err) =
        vibc_with_path(&["linearize", OSCILLATOR, "--input", "force1.f", "--output", "mass1.s", "--json"], Some(&msl));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let states: Vec<String> = serde_json::from_value(v["states"].clone()).expect("states");
    let a: Vec<Vec<f64>> = serde_json::from_value(v["A"].clone()).expect("A");
    let b: Vec<Vec<f64>> = serde_json::from_value(v["B"].clone()).expect("B");
    let (s, vel) = (
        states.iter().position(|x| x == "mass1.s").expect("mass1.s is a state"),
        states.iter().position(|x| x == "mass1.v").expect("mass1.v is a state"),
    );
    // s' = v, v' = (-c s + f)/m with c = 10⁴, m = 1.
    assert!((a[s][vel] - 1.0).abs() < 1e-12 && (a[vel][s] + 1e4).abs() < 1e-8, "{a:?}");
    assert!((b[vel][0] - 1.0).abs() < 1e-12 && b[s][0].abs() < 1e-12, "{b:?}");

    let (code, out, err) = vibc_with_path(&["modes", OSCILLATOR, "--json"], Some(&msl));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let mut zetas: Vec<f64> = v["modes"]
        .as_array()
        .expect("modes")
        .iter()
        .map(|m| {
            // ω_n = √(c/m) = 100 rad/s for both.
            assert!((m["omega_n"].as_f64().expect("omega_n") - 100.0).abs() < 1e-6, "{m}");
            m["zeta"].as_f64().expect("zeta")
        })
        .collect();
    zetas.sort_by(f64::total_cmp);
    // ζ = 0 undamped, and d/(2√(cm)) = 10/200 = 0.05.
    assert_eq!(zetas.len(), 2);
    assert!(zetas[0].abs() < 1e-9 && (zetas[1] - 0.05).abs() < 1e-9, "{zetas:?}");
}

#[test]
fn msl_constants_have_their_values_in_a_users_model() {
    let Some(msl) = msl() else { return };
    let t = tempfile::tempdir().expect("tempdir");
    let model = t.path().join("constants.vib");
    write(
        t.path(),
        "constants.vib",
        "model Constants\n  import Modelica.Constants.g_n;\n  parameter Real g = g_n;\n  parameter Real p = Modelica.Constants.pi;\n  parameter Real e = Modelica.Constants.e;\n  parameter Real eps = Modelica.Constants.eps;\n  parameter Real big = Modelica.Constants.inf;\n  parameter Real d2r = Modelica.Constants.D2R;\nend Constants;\n",
    );
    let (code, out, err) = vibc_with_path(&["flatten", model.to_str().expect("utf-8"), "--json"], Some(&msl));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let value = |name: &str| -> f64 {
        v["variables"]
            .as_array()
            .expect("variables")
            .iter()
            .find(|x| x["name"] == name)
            .and_then(|x| x["value"].as_f64())
            .unwrap_or_else(|| panic!("{name} has a value"))
    };
    assert_eq!(value("g"), 9.80665, "standard gravity (CGPM 1901)");
    assert!((value("p") - std::f64::consts::PI).abs() < 1e-15);
    assert!((value("e") - std::f64::consts::E).abs() < 1e-15);
    assert!((value("d2r") - std::f64::consts::PI / 180.0).abs() < 1e-17);
    assert!(value("eps") > 0.0 && value("eps") < 1e-12);
    assert!(value("big") > 1e50);
}

#[test]
fn the_readme_table_of_msl_results_is_the_tested_one() {
    let readme = std::fs::read_to_string(super::root().join("README.md")).expect("README.md");
    let rows: Vec<(String, String)> = readme
        .lines()
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(|c| c.trim()).collect();
            let name = cells.get(1)?.strip_prefix('`')?.strip_suffix('`')?;
            // The Mechanics table (the examples beyond mechanics have a table of their own).
            let mechanics = name.starts_with("Translational.Examples.") || name.starts_with("Rotational.Examples.");
            (mechanics && cells.len() >= 4).then(|| (name.to_string(), cells[2].to_string()))
        })
        .collect();
    let expected: Vec<(String, String)> = EXAMPLES
        .iter()
        .map(|(name, reached)| {
            let stage = match reached {
                Reached::Matched => "matched",
                Reached::Simulated => "simulated",
                Reached::Checked => "checked",
                Reached::NotSupportedYet => "not supported yet",
            };
            (name.to_string(), stage.to_string())
        })
        .collect();
    assert_eq!(rows, expected, "README.md's MSL table and EXAMPLES in tests/cli/modelica.rs differ");
}

/// The language is not tuned to mechanics: MSL's electrical examples with
/// op-amps, transistors and replaceable sources, and MultiBody's pendulums
/// (inner/outer `world`, records of orientation, overdetermined frame
/// connectors, 3-D frame arrays), and the Blocks filter whose
/// coefficients are parameters computed by initial equations, check
/// balanced.
#[test]
fn msl_examples_beyond_mechanics_check() {
    let Some(msl) = msl() else { return };
    for example in [
        "Modelica.Electrical.Analog.Examples.CauerLowPassOPV",
        "Modelica.Electrical.Analog.Examples.DifferenceAmplifier",
        "Modelica.Mechanics.MultiBody.Examples.Elementary.Pendulum",
        "Modelica.Mechanics.MultiBody.Examples.Elementary.DoublePendulum",
        "Modelica.Blocks.Examples.FilterWithDifferentiation",
    ] {
        let (code, out, err) = vibc_with_path(&["check", example], Some(&msl));
        assert_eq!(code, 0, "{example}: {err}");
        assert!(out.contains("The model is balanced."), "{example}: {out}");
    }
}

/// Runs an MSL example and returns its results by column name.
fn run_msl(msl: &Path, example: &str, extra: &[&str]) -> HashMap<String, Vec<f64>> {
    let scratch = tempfile::tempdir().expect("tempdir");
    let csv = scratch.path().join("out.csv");
    let mut args = vec!["run", example, "--no-plot", "--out", csv.to_str().expect("utf-8")];
    args.extend_from_slice(extra);
    let (code, _, err) = vibc_with_path(&args, Some(msl));
    assert_eq!(code, 0, "{example}: {err}");
    let (header, rows) = super::table(&csv);
    header.iter().enumerate().map(|(k, h)| (h.clone(), rows.iter().map(|r| r[k]).collect())).collect()
}

/// The Cauer filter built with five ideal op-amps and negative resistors
/// (CauerLowPassOPV) simulates the passive LC ladder (CauerLowPassAnalog):
/// the two circuits' step responses agree at every output point, and
/// settle at the ladder's DC gain, R_L/(R_s + R_L) = 1/2 (inductors short,
/// capacitors open).
#[test]
fn msl_cauer_filter_with_op_amps_matches_the_passive_ladder() {
    let Some(msl) = msl() else { return };
    let opv = run_msl(&msl, "Modelica.Electrical.Analog.Examples.CauerLowPassOPV", &["--tol", "1e-8"]);
    let ladder = run_msl(&msl, "Modelica.Electrical.Analog.Examples.CauerLowPassAnalog", &["--tol", "1e-8"]);
    let (a, b) = (&opv["Op5.out.v"], &ladder["R2.p.v"]);
    assert_eq!(opv["time"], ladder["time"]);
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() < 1e-4, "t = {}: op-amp filter {x}, ladder {y}", opv["time"][k]);
    }
    let last = *a.last().expect("rows");
    assert!((last - 0.5).abs() < 2e-3, "settles at the DC gain 1/2: {last}");
    assert!(a.iter().any(|&v| v > 0.55), "the Cauer step response overshoots");
}

/// The difference amplifier at rest (its input V1 has died away by
/// t = 1 s): the two halves of the differential pair are equal, so the
/// outputs are equal, and the power the sources deliver is the power
/// the resistors and transistors dissipate (the capacitors carry no
/// current).
#[test]
fn msl_difference_amplifier_at_rest_is_symmetric_and_balances_its_power() {
    let Some(msl) = msl() else { return };
    let r = run_msl(&msl, "Modelica.Electrical.Analog.Examples.DifferenceAmplifier", &[]);
    let last = |name: &str| *r.get(name).unwrap_or_else(|| panic!("no {name}")).last().expect("rows");
    assert_eq!(last("time"), 1.0);
    let (out1, out2) = (last("R2.n.v"), last("R4.n.v"));
    assert!((out1 - out2).abs() < 1e-9 * out1.abs(), "{out1} and {out2}");
    let delivered: f64 = ["V1", "V2", "I1"].iter().map(|s| -last(&format!("{s}.v")) * last(&format!("{s}.i"))).sum();
    let dissipated: f64 = r.keys().filter(|k| k.ends_with(".LossPower")).map(|k| last(k)).sum();
    assert!(delivered > 1.0, "the supply delivers power: {delivered}");
    assert!((delivered - dissipated).abs() < 1e-9 * delivered, "delivered {delivered}, dissipated {dissipated}");
}

/// MultiBody's pendulum with its damper set to zero keeps its energy:
/// m g y + ½ (I₃₃ + m r²) ω² with m = 1 kg, r = 0.5 m (the body's centre of
/// mass on the rod), I₃₃ = 0.001 kg m² and g = 9.80665 m/s² (MSL's
/// defaults), y = r sin φ. Released horizontal, it swings to the other
/// horizontal, φ = −π.
#[test]
fn msl_pendulum_without_damping_keeps_its_energy() {
    let Some(msl) = msl() else { return };
    let r = run_msl(
        &msl,
        "Modelica.Mechanics.MultiBody.Examples.Elementary.Pendulum",
        &["--set", "damper.d=0", "--tol", "1e-8"],
    );
    let (m, l, i33, g) = (1.0, 0.5, 0.001, 9.80665);
    let energy: Vec<f64> = r["rev.phi"]
        .iter()
        .zip(&r["rev.w"])
        .map(|(phi, w)| m * g * l * phi.sin() + 0.5 * (i33 + m * l * l) * w * w)
        .collect();
    for (k, e) in energy.iter().enumerate() {
        assert!(e.abs() < 1e-4, "t = {}: energy {e} J, 0 at the start", r["time"][k]);
    }
    let lowest = r["rev.phi"].iter().cloned().fold(f64::INFINITY, f64::min);
    assert!((lowest + std::f64::consts::PI).abs() < 1e-3, "swings to −π: {lowest}");
}

/// The double pendulum without damping keeps its energy too. Each arm is a
/// `BodyBox` 0.5 m long, 0.06 m wide and high, of steel (7700 kg/m³):
/// m = 7700·0.5·0.06² = 13.86 kg, its centre of mass 0.25 m along the arm,
/// I_zz = m (0.5² + 0.06²)/12 about it. The energy is summed from the
/// arms' frames as simulated (position, orientation, velocity, angular
/// velocity): Σ m g y_c + ½ m |v_c|² + ½ I_zz ω².
#[test]
fn msl_double_pendulum_without_damping_keeps_its_energy() {
    let Some(msl) = msl() else { return };
    let r = run_msl(
        &msl,
        "Modelica.Mechanics.MultiBody.Examples.Elementary.DoublePendulum",
        &["--set", "damper.d=0", "--tol", "1e-8"],
    );
    let m = 7700.0 * 0.5 * 0.06 * 0.06;
    let izz = m * (0.5_f64.powi(2) + 0.06_f64.powi(2)) / 12.0;
    let g = 9.80665;
    let rows = r["time"].len();
    let col = |name: String| r.get(&name).unwrap_or_else(|| panic!("no {name}")).clone();
    let mut energy = vec![0.0; rows];
    for arm in ["boxBody1", "boxBody2"] {
        // The centre of mass in the world: r_0 + Tᵀ {0.25, 0, 0}.
        let (t11, t12) = (col(format!("{arm}.frame_a.R.T[1,1]")), col(format!("{arm}.frame_a.R.T[1,2]")));
        let (y0, vx, vy) =
            (col(format!("{arm}.body.r_0[2]")), col(format!("{arm}.body.v_0[1]")), col(format!("{arm}.body.v_0[2]")));
        let w = col(format!("{arm}.body.w_a[3]"));
        for k in 0..rows {
            let (cx, cy) = (0.25 * t11[k], 0.25 * t12[k]);
            let (vcx, vcy) = (vx[k] - w[k] * cy, vy[k] + w[k] * cx);
            energy[k] += m * g * (y0[k] + cy) + 0.5 * m * (vcx * vcx + vcy * vcy) + 0.5 * izz * w[k] * w[k];
        }
    }
    assert!(r["revolute2.phi"].iter().any(|p| p.abs() > 1.0), "the second arm swings");
    for (k, e) in energy.iter().enumerate() {
        assert!((e - energy[0]).abs() < 1e-3, "t = {}: energy {e} J, {} J at the start", r["time"][k], energy[0]);
    }
}

/// MSL's Bessel filter of order 3, whose coefficients are parameters
/// computed by initial equations (`fixed = false`): its step response
/// (a step of 1 on an offset of 0.1 at t = 0.1 s) starts at rest, settles
/// at the DC gain 1 and overshoots by 0.75 %, the textbook overshoot of a
/// third-order Bessel filter; the `Der` block after it is its derivative
/// (integrated by the trapezoidal rule, it gives the output's change).
#[test]
fn msl_bessel_filter_computes_its_coefficients_and_has_the_bessel_overshoot() {
    let Some(msl) = msl() else { return };
    let r = run_msl(&msl, "Modelica.Blocks.Examples.FilterWithDifferentiation", &["--tol", "1e-8"]);
    let (t, y, dy) = (&r["time"], &r["Bessel.y"], &r["der1.y"]);
    assert!((y[0] - 0.1).abs() < 1e-9, "at rest before the step: {}", y[0]);
    let last = *y.last().expect("rows");
    assert!((last - 1.1).abs() < 1e-4, "settles at 1.1: {last}");
    let overshoot = (y.iter().cloned().fold(f64::MIN, f64::max) - 1.1) / 1.0;
    assert!((overshoot - 0.0075).abs() < 3e-4, "overshoot {overshoot}");
    let integral: f64 = (1..t.len()).map(|k| (t[k] - t[k - 1]) * (dy[k] + dy[k - 1]) / 2.0).sum();
    assert!((integral - (last - y[0])).abs() < 1e-3, "∫ der(y) dt = {integral}, Δy = {}", last - y[0]);
}

/// MSL's `CombiTimeTable` reading its table from a file in MSL's text
/// format (through MSL's own C code, `ModelicaStandardTables.c` and
/// `ModelicaIO.c`), linear segments between the points and the last
/// value held after them: checked against the interpolation done here.
#[test]
fn an_msl_time_table_is_read_from_a_text_file() {
    let Some(msl) = msl() else { return };
    let t = tempfile::tempdir().expect("tempdir");
    let points = [(0.0, 1.0), (0.5, 3.0), (1.0, -1.0), (2.0, 0.5)];
    let mut file = String::from("#1\n# a measured record\ndouble record(4,2)\n");
    for (x, y) in points {
        file.push_str(&format!("{x} {y}\n"));
    }
    write(t.path(), "record.txt", &file);
    let table = t.path().join("record.txt");
    let model = format!(
        "model FromFile
           Modelica.Blocks.Sources.CombiTimeTable source(tableOnFile = true, tableName = \"record\",
             fileName = \"{}\", extrapolation = Modelica.Blocks.Types.Extrapolation.HoldLastPoint);
           Real y = source.y[1];
           annotation(experiment(StopTime = 3, Interval = 0.05));
         end FromFile;",
        table.display()
    );
    write(t.path(), "FromFile.vib", &model);
    let out = t.path().join("out.csv");
    let (code, _, err) = vibc_with_path(
        &[
            "run",
            t.path().join("FromFile.vib").to_str().unwrap(),
            "--no-plot",
            "--vars",
            "y",
            "--out",
            out.to_str().unwrap(),
        ],
        Some(&msl),
    );
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&out).expect("results");
    let rows: Vec<(f64, f64)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let mut it = l.split(',').map(|x| x.parse::<f64>().expect("a number"));
            (it.next().expect("time"), it.next().expect("y"))
        })
        .collect();
    let expected = |t: f64| -> f64 {
        let last = points[points.len() - 1];
        if t >= last.0 {
            return last.1;
        }
        let k = points.windows(2).position(|w| t < w[1].0).expect("a segment");
        let ((x0, y0), (x1, y1)) = (points[k], points[k + 1]);
        y0 + (y1 - y0) * (t - x0) / (x1 - x0)
    };
    assert!(rows.len() > 60, "{} rows", rows.len());
    for (time, y) in rows {
        assert!((y - expected(time)).abs() < 1e-9, "y at {time}: {y}, the table gives {}", expected(time));
    }
}

/// vibc's own tables (`Blocks.TimeTable`, `Blocks.Table1D`) against MSL's
/// (`CombiTimeTable`, `CombiTable1Ds`, run in MSL's C code) in one model:
/// every smoothness and extrapolation both have, a table that starts
/// after 0 and has a jump, a start time with an offset, tables read from
/// a file in MSL's text format and from a CSV file; each pair of outputs
/// equal at every row (the rows before and after each event included).
#[test]
fn vibc_tables_reproduce_msl_tables() {
    let Some(msl) = msl() else { return };
    let t = tempfile::tempdir().expect("tempdir");
    let rows = [(0.2, 1.0), (0.5, 3.0), (1.0, -1.0), (1.0, 2.0), (2.0, 0.5)];
    let matrix: Vec<String> = rows.iter().map(|(x, y)| format!("{x}, {y}")).collect();
    let matrix = format!("[{}]", matrix.join("; "));
    // A 1-D table's abscissae increase strictly (MSL refuses a jump).
    let lookup = "[0.2, 1; 0.5, 3; 1, -1; 2, 0.5]";
    let mut text = format!("#1\ndouble tab({}, 2)\n", rows.len());
    let mut csv = String::from("time, value\n");
    for (x, y) in rows {
        text.push_str(&format!("{x} {y}\n"));
        csv.push_str(&format!("{x}, {y}\n"));
    }
    write(t.path(), "tab.txt", &text);
    write(t.path(), "tab.csv", &csv);
    let (txt, csv) = (t.path().join("tab.txt"), t.path().join("tab.csv"));
    let msl_s = |s: usize| ["LinearSegments", "ConstantSegments"][s - 1];
    let msl_e = |e: usize| ["HoldLastPoint", "LastTwoPoints", "Periodic"][e - 1];
    let mut parts = Vec::new();
    let mut pairs = Vec::new();
    for s in 1..=2 {
        for e in 1..=3 {
            let name = format!("s{s}e{e}");
            let shifted = s == 1 && e == 2;
            let (start, offset) = if shifted { (0.3, 0.5) } else { (0.0, 0.0) };
            parts.push(format!(
                "Modelica.Blocks.Sources.CombiTimeTable m{name}(table = {matrix}, \
                 smoothness = Modelica.Blocks.Types.Smoothness.{}, \
                 extrapolation = Modelica.Blocks.Types.Extrapolation.{}, startTime = {start}, offset = {{{offset}}});\n\
                 Blocks.TimeTable v{name}(table = {matrix}, smoothness = {s}, extrapolation = {e}, startTime = {start}, offset = {offset});",
                msl_s(s),
                msl_e(e)
            ));
            pairs.push((format!("m{name}.y[1]"), format!("v{name}.y")));
            if e < 3 {
                parts.push(format!(
                    "Modelica.Blocks.Tables.CombiTable1Ds ml{name}(table = {lookup}, \
                     smoothness = Modelica.Blocks.Types.Smoothness.{}, \
                     extrapolation = Modelica.Blocks.Types.Extrapolation.{}, u = 2*time - 1);\n\
                     Blocks.Table1D vl{name}(table = {lookup}, smoothness = {s}, extrapolation = {e}, u = 2*time - 1);",
                    msl_s(s),
                    msl_e(e)
                ));
                pairs.push((format!("ml{name}.y[1]"), format!("vl{name}.y")));
            }
        }
    }
    parts.push(format!(
        "Modelica.Blocks.Sources.CombiTimeTable mfile(tableOnFile = true, tableName = \"tab\", fileName = \"{}\");\n\
         Blocks.TimeTable vtext(table = Blocks.readTable(\"{}\", \"tab\"));\n\
         Blocks.TimeTable vcsv(table = Blocks.readTable(\"{}\"));",
        txt.display(),
        txt.display(),
        csv.display()
    ));
    pairs.push(("mfile.y[1]".into(), "vtext.y".into()));
    pairs.push(("mfile.y[1]".into(), "vcsv.y".into()));
    let model = format!(
        "model Tables\n{}\n  annotation(experiment(StopTime = 5, Interval = 0.05));\nend Tables;\n",
        parts.join("\n")
    );
    write(t.path(), "Tables.vib", &model);
    let vars: Vec<&str> = pairs.iter().flat_map(|(a, b)| [a.as_str(), b.as_str()]).collect();
    let out = t.path().join("out.csv");
    let (code, _, err) = vibc_with_path(
        &[
            "run",
            t.path().join("Tables.vib").to_str().unwrap(),
            "--no-plot",
            "--vars",
            &vars.join(","),
            "--out",
            out.to_str().unwrap(),
        ],
        Some(&msl),
    );
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&out).expect("results");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap_or_else(|| panic!("no {n}"));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|x| x.parse().expect("a number")).collect()).collect();
    assert!(rows.len() > 100, "{} rows", rows.len());
    for (a, b) in &pairs {
        let (i, j) = (col(a), col(b));
        let moving = rows.iter().any(|r| (r[i] - rows[0][i]).abs() > 0.1);
        assert!(moving, "{a} varies");
        for r in &rows {
            assert!((r[i] - r[j]).abs() < 1e-12, "at t = {}: {a} = {}, {b} = {}", r[0], r[i], r[j]);
        }
    }
}
