//! vibc's FMUs checked by FMPy, an independent FMI 2.0 implementation:
//! `fmpy validate` accepts each FMU, and `fmpy simulate` of both
//! interfaces (Model Exchange with FMPy's CVode, Co-Simulation with vibc's
//! IDA inside) follows closed forms derived here and `vibc run` to the
//! solvers' tolerance.
//!
//! In: the example models and `tests/fmu/*.vib`; FMPy from PyPI in
//! the project's Python environment `target/venv` (made on first use from
//! `tests/requirements.txt`). Out: one test per scenario, so
//! one failure does not hide the others. They share one fixture — the FMU
//! library built, FMPy installed and the seed's Example 1 exported once,
//! under cargo's `CARGO_TARGET_TMPDIR` — and write their own files into a
//! `tempfile` directory that is removed when the test ends.
//!
//! Must not: depend on another test's files, or leave files in the
//! system's temporary directory.

use super::{example1, root, table, time_series, vibc};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// What every FMPy test needs, made once per test process.
struct Fixture {
    /// The `fmpy` command.
    fmpy: PathBuf,
    /// The seed's Example 1 as an FMU (both interfaces), validated.
    example1: PathBuf,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        // The FMU library is linked next to vibc (cargo test builds it as an rlib).
        let status = Command::new(env!("CARGO"))
            .args(["build", "--quiet", "--workspace", "--lib", "--tests"])
            .current_dir(root())
            .status()
            .expect("cargo");
        assert!(status.success());
        let fmpy = fmpy();
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fmpy");
        std::fs::create_dir_all(&dir).expect("CARGO_TARGET_TMPDIR");
        let example1 = dir.join("SpringMassDamper.fmu");
        export_validated(&fmpy, "examples/spring_mass_damper.vib", &example1);
        Fixture { fmpy, example1 }
    })
}

/// A directory of this test's own, removed when it is dropped.
fn scratch() -> tempfile::TempDir {
    tempfile::tempdir().expect("a temporary directory")
}

/// The seed's Example 1: with its own values, with a parameter and with
/// start values set through fmi2SetReal, both interfaces follow the closed
/// form and `vibc run`.
#[test]
fn example1_follows_the_closed_form_with_parameters_and_starts() {
    let Fixture { fmpy, example1: fmu } = fixture();
    let scratch = scratch();
    let dir = scratch.path();
    // (label, fmpy's --start-values, vibc run's --set, k, x0, v0)
    type Case<'a> = (&'a str, &'a [&'a str], &'a [&'a str], f64, f64, f64);
    let cases: [Case; 3] = [
        ("default", &[], &[], 1000.0, 0.01, 0.01),
        ("parameter", &["springDamper.c", "2000"], &["springDamper.c=2000"], 2000.0, 0.01, 0.01),
        (
            "start",
            &["mass.s", "-0.02", "mass.v", "0.5"],
            &["mass.s.start=-0.02", "mass.v.start=0.5"],
            1000.0,
            -0.02,
            0.5,
        ),
    ];
    for (label, start_values, set, k, x0, v0) in cases {
        // vibc's own run of the same case, at the same points and tolerance.
        let own = vibc_run(dir, label, "examples/spring_mass_damper.vib", "0.25", "mass.s", set);
        let exact = example1(k, x0, v0);
        for interface in ["CoSimulation", "ModelExchange"] {
            let csv = dir.join(format!("{label}-{interface}.csv"));
            let mut args = vec!["--stop-time", "10", "--output-interval", "0.25", "--output-variables", "mass.s"];
            if !start_values.is_empty() {
                args.push("--start-values");
                args.extend(start_values);
            }
            fmpy_simulate(fmpy, fmu, interface, &args, &csv, dir);
            let rows = time_series(&csv);
            assert_eq!(rows.len(), 41, "t = 0, 0.25, …, 10");
            assert_eq!(own.len(), 41);
            for ((t, x), (t_own, x_own)) in rows.into_iter().zip(own.iter().copied()) {
                assert!((t - t_own).abs() < 1e-12);
                assert!((x - exact(t)).abs() < 1e-6, "{label}, {interface}: x({t}) = {x}, closed form {}", exact(t));
                assert!((x - x_own).abs() < 1e-6, "{label}, {interface}: x({t}) = {x}, vibc run {x_own}");
            }
        }
    }
}

/// A model with an event (a step at t = 0.35): x' = −x + 2·step, so
/// x = 2(1 − e^−(t − 0.35)) after the step; FMPy's communication points
/// (every 0.1 s) do not hit the event, which the FMU handles inside.
#[test]
fn an_event_between_communication_points_is_handled_inside() {
    let fmpy = &fixture().fmpy;
    let scratch = scratch();
    let dir = scratch.path();
    let model = root().join("tests/fmu/step_response.vib");
    let step_fmu = dir.join("StepResponse.fmu");
    export_validated(fmpy, model.to_str().unwrap(), &step_fmu);
    let own = vibc_run(dir, "step", model.to_str().unwrap(), "0.1", "x", &[]);
    assert_eq!(own.len(), 21);
    for interface in ["CoSimulation", "ModelExchange"] {
        let csv = dir.join(format!("step-{interface}.csv"));
        fmpy_simulate(
            fmpy,
            &step_fmu,
            interface,
            &["--stop-time", "2", "--output-interval", "0.1", "--output-variables", "x"],
            &csv,
            dir,
        );
        let rows = time_series(&csv);
        if interface == "ModelExchange" {
            // The relation is an event indicator: FMPy stops at the step
            // and records it (before and after), besides the 21 points.
            assert!(rows.iter().filter(|r| (r.0 - 0.35).abs() < 1e-9).count() >= 2, "an event at t = 0.35: {rows:?}");
        } else {
            assert_eq!(rows.len(), 21);
        }
        for (t, x) in rows {
            let exact = if t <= 0.35 { 0.0 } else { 2.0 * (1.0 - (-(t - 0.35f64)).exp()) };
            assert!((x - exact).abs() < 1e-6, "{interface}: x({t}) = {x}, exact {exact}");
            if let Some((_, x_own)) = own.iter().find(|(t_own, _)| (t_own - t).abs() < 1e-12) {
                assert!((x - x_own).abs() < 1e-6, "{interface}: x({t}) = {x}, vibc run {x_own}");
            }
        }
    }
}

/// Integer and Boolean parameters and variables, a structural parameter,
/// a constant and a start value: gain = 3 and x(0) = 2 set through
/// fmi2SetInteger and fmi2SetReal give x = 2 e^(−3t); `late` = time > 0.5
/// and `count` = n once late.
#[test]
fn integer_and_boolean_variables_get_and_set() {
    let fmpy = &fixture().fmpy;
    let scratch = scratch();
    let dir = scratch.path();
    let model = root().join("tests/fmu/types.vib");
    let types_fmu = dir.join("Types.fmu");
    export_validated(fmpy, model.to_str().unwrap(), &types_fmu);
    for interface in ["CoSimulation", "ModelExchange"] {
        let csv = dir.join(format!("types-{interface}.csv"));
        let args = [
            "--stop-time",
            "1",
            "--output-interval",
            "0.125",
            "--start-values",
            "gain",
            "3",
            "x",
            "2",
            "--output-variables",
            "x",
            "late",
            "count",
            "m",
        ];
        fmpy_simulate(fmpy, &types_fmu, interface, &args, &csv, dir);
        let (header, rows) = table(&csv);
        let col = |name: &str| header.iter().position(|h| h == name).unwrap_or_else(|| panic!("{name} in {header:?}"));
        let (xc, latec, countc, mc) = (col("x"), col("late"), col("count"), col("m"));
        assert!(rows.len() >= 9, "{rows:?}");
        for r in rows {
            let (t, x, late, count, m) = (r[0], r[xc], r[latec], r[countc], r[mc]);
            assert!((x - 2.0 * (-3.0 * t).exp()).abs() < 1e-6, "{interface}: x({t}) = {x}");
            if (t - 0.5).abs() > 1e-9 {
                assert_eq!(late, (t > 0.5) as i32 as f64, "{interface}: late at {t}");
                assert_eq!(count, if t > 0.5 { 3.0 } else { 0.0 }, "{interface}: count at {t}");
            }
            assert_eq!(m, 2.0);
        }
    }
}

/// A top-level input driven from a CSV file by FMPy (1 N, then 3 N from
/// t = 1) and a top-level output: y is a 1 N step response plus a 2 N
/// one from t = 1 (m = 1, d = 10, c = 100: ζ = 0.5; vib-testkit).
#[test]
fn a_top_level_input_is_driven_by_the_importer() {
    let fmpy = &fixture().fmpy;
    let scratch = scratch();
    let dir = scratch.path();
    let driven_fmu = dir.join("Driven.fmu");
    export_validated(fmpy, "tests/models/driven.vib", &driven_fmu);
    let input = dir.join("u.csv");
    std::fs::write(&input, "\"time\",\"u\"\n0,1\n1,1\n1,3\n2,3\n").unwrap();
    // The driven model is vib-testkit's DRIVEN single degree of freedom.
    let (one, two) = (vib_testkit::DRIVEN.step_response(1.0), vib_testkit::DRIVEN.step_response(2.0));
    for interface in ["CoSimulation", "ModelExchange"] {
        let csv = dir.join(format!("driven-{interface}.csv"));
        fmpy_simulate(
            fmpy,
            &driven_fmu,
            interface,
            &["--output-interval", "0.25", "--output-variables", "y", "--input-file", input.to_str().unwrap()],
            &csv,
            dir,
        );
        let rows = time_series(&csv);
        assert!(rows.len() >= 9, "{rows:?}");
        for (t, y) in rows {
            let exact = one(t) + two(t - 1.0);
            assert!((y - exact).abs() < 1e-6, "{interface}: y({t}) = {y}, exact {exact}");
        }
    }
}

/// The seed's Example 2, a planar multibody pendulum (index 3, reduced
/// to one equation in φ″): both interfaces against `vibc run` at the
/// same tolerance.
#[test]
fn the_index_3_pendulum_matches_vibc_run() {
    let fmpy = &fixture().fmpy;
    let scratch = scratch();
    let dir = scratch.path();
    let pendulum_fmu = dir.join("SpringPendulum.fmu");
    export_validated(fmpy, "examples/spring_pendulum.vib", &pendulum_fmu);
    let own = vibc_run(dir, "pendulum", "examples/spring_pendulum.vib", "0.05", "revolute.phi", &[]);
    for interface in ["CoSimulation", "ModelExchange"] {
        let csv = dir.join(format!("pendulum-{interface}.csv"));
        fmpy_simulate(
            fmpy,
            &pendulum_fmu,
            interface,
            &["--output-interval", "0.05", "--output-variables", "revolute.phi"],
            &csv,
            dir,
        );
        let rows = time_series(&csv);
        let mut compared = 0;
        for (t, phi) in rows {
            if let Some((_, phi_own)) = own.iter().find(|(t_own, _)| (t_own - t).abs() < 1e-9) {
                assert!((phi - phi_own).abs() < 1e-6, "{interface}: φ({t}) = {phi}, vibc run {phi_own}");
                compared += 1;
            }
        }
        assert_eq!(compared, own.len(), "{interface}: every point of the run");
    }
}

/// The Python example of docs/embedding.md, with the venv's Python: k =
/// 2000 and x(0) = −0.02 set through FMPy's start values.
#[test]
fn the_documented_python_example_runs() {
    let Fixture { fmpy, example1: fmu } = fixture();
    let scratch = scratch();
    let dir = scratch.path();
    let python = fmpy.with_file_name("python");
    let out = Command::new(&python)
        .arg(root().join("examples/python/simulate_fmu.py"))
        .arg(fmu)
        .current_dir(dir)
        .env("TMPDIR", dir)
        .output()
        .expect("python");
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let exact = example1(2000.0, -0.02, 0.01);
    let mut printed = 0;
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let fields: Vec<&str> = line.split(' ').collect();
        let (t, x): (f64, f64) = (fields[1].parse().unwrap(), fields[2].parse().unwrap());
        assert!((x - exact(t)).abs() < 1e-6, "{line}: closed form {}", exact(t));
        printed += 1;
    }
    assert_eq!(printed, 42, "21 points from each interface");
}

/// One interface only: the other is not in the model description.
#[test]
fn a_co_simulation_only_fmu_has_no_model_exchange() {
    let fmpy = &fixture().fmpy;
    let scratch = scratch();
    let dir = scratch.path();
    let fmu = dir.join("SpringMassDamper.fmu");
    let cs_only = dir.join("cs.fmu");
    let (code, _, err) =
        vibc(&["export-fmu", "examples/spring_mass_damper.vib", "-o", cs_only.to_str().unwrap(), "--kind", "cs"]);
    assert_eq!(code, 0, "{err}");
    let s = std::process::Command::new(fmpy)
        .arg("simulate")
        .arg(&cs_only)
        .args(["--interface-type", "ModelExchange"])
        .current_dir(dir)
        // FMPy extracts the FMU into a temporary folder that it leaves
        // behind when it fails (as here): in the scratch folder, removed.
        .env("TMPDIR", dir)
        .output()
        .expect("fmpy");
    assert!(!s.status.success(), "a Co-Simulation-only FMU has no Model Exchange");
    let (code, _, err) =
        vibc(&["export-fmu", "examples/spring_mass_damper.vib", "-o", fmu.to_str().unwrap(), "--kind", "xx"]);
    assert_eq!(code, 2);
    assert!(err.contains("[possible values: cs, me, both]"), "{err}");
}

/// A hybrid model (stick-slip on a belt, MSL's friction formulation with a
/// mode Integer and `pre`) as an FMU of both interfaces: vibc's event
/// iteration runs inside `fmi2DoStep` (Co-Simulation) and inside
/// `fmi2NewDiscreteStates` at the events FMPy's integrator finds from the
/// event indicators (Model Exchange); both results follow the piecewise
/// closed form of `hybrid::belt_closed_form`.
#[test]
fn a_stick_slip_model_runs_through_its_sticking_phases_in_both_interfaces() {
    let fmpy = &fixture().fmpy;
    let scratch = scratch();
    let dir = scratch.path();
    let model = root().join("tests/fmu/stick_slip.vib");
    let fmu = dir.join("Belt.fmu");
    let err = export_validated(fmpy, model.to_str().unwrap(), &fmu);
    assert!(!err.contains("Co-Simulation only"), "both interfaces: {err}");
    let (exact, ..) = super::hybrid::belt_closed_form();
    for interface in ["CoSimulation", "ModelExchange"] {
        let csv = dir.join(format!("belt-{interface}.csv"));
        let args = ["--stop-time", "5", "--output-interval", "0.01", "--output-variables", "x"];
        fmpy_simulate(fmpy, &fmu, interface, &args, &csv, dir);
        let rows = time_series(&csv);
        // Model Exchange also records the events (a row before and after).
        assert!(rows.len() >= 501, "{interface}: {} rows", rows.len());
        let worst = rows.iter().map(|(t, x)| (x - exact(*t)).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-6, "{interface}: x off the closed form by {worst} m");
    }
}

/// A seeded noise source (`sample` ticks every 0.01 s, events for the
/// importer) gives the same values, bit for bit, through FMPy's Model
/// Exchange and Co-Simulation as `vibc run`; and the lag it drives follows
/// the exact solution for a piecewise-constant input, x(k+1) = y(k) +
/// (x(k) − y(k))·e^(−0.01/0.05), from those values.
#[test]
fn a_seeded_noise_source_is_the_same_through_both_interfaces() {
    let fmpy = &fixture().fmpy;
    let scratch = scratch();
    let dir = scratch.path();
    let model = root().join("tests/fmu/noise.vib");
    let fmu = dir.join("NoiseLag.fmu");
    export_validated(fmpy, model.to_str().unwrap(), &fmu);
    // The held values, read at the middle of each sample period.
    let held = |rows: &[Vec<f64>]| -> Vec<(f64, u64)> {
        let mid = |t: f64| ((t / 0.005).round() as i64) % 2 == 1 && ((t / 0.005) - (t / 0.005).round()).abs() < 1e-6;
        rows.iter().filter(|r| mid(r[0])).map(|r| (r[0], r[1].to_bits())).collect()
    };
    let csv = dir.join("noise-vibc.csv");
    let (code, out, err) =
        vibc(&["run", model.to_str().unwrap(), "--vars", "noise.y,x", "--out", csv.to_str().unwrap(), "--no-plot"]);
    assert_eq!(code, 0, "{out}{err}");
    let ours = held(&table(&csv).1);
    assert_eq!(ours.len(), 100, "a value in each of the 100 periods");
    for interface in ["ModelExchange", "CoSimulation"] {
        let csv = dir.join(format!("noise-{interface}.csv"));
        let args = ["--stop-time", "1", "--output-interval", "0.005", "--output-variables", "noise.y", "x"];
        fmpy_simulate(fmpy, &fmu, interface, &args, &csv, dir);
        let (_, rows) = table(&csv);
        assert_eq!(held(&rows), ours, "{interface}: the same noise, bit for bit");
        // The lag at the ticks k·0.01, from the held values alone.
        let phi = (-0.01f64 / 0.05).exp();
        let mut x = 0.0;
        for (k, (_, y)) in ours.iter().enumerate().take(99) {
            x = f64::from_bits(*y) + (x - f64::from_bits(*y)) * phi;
            let t = 0.01 * (k + 1) as f64;
            let row = rows.iter().rev().find(|r| (r[0] - t).abs() < 1e-9).expect("a row at the tick");
            assert!((row[2] - x).abs() < 1e-6, "{interface}: x({t}) = {} against {x}", row[2]);
        }
    }
}

/// `vibc run MODEL` at rtol 1e-9 every `interval` seconds with `--set`s,
/// recording `variable` (into `dir`, files named by `label`): its time
/// series, for comparing with FMPy's.
fn vibc_run(dir: &Path, label: &str, model: &str, interval: &str, variable: &str, set: &[&str]) -> Vec<(f64, f64)> {
    let (csv, plot) = (dir.join(format!("{label}-vibc.csv")), dir.join(format!("{label}.svg")));
    let mut args = vec!["run", model, "--interval", interval, "--tol", "1e-9", "--vars", variable];
    args.extend(["--out", csv.to_str().unwrap(), "--plot", plot.to_str().unwrap()]);
    for s in set {
        args.extend(["--set", s]);
    }
    let (code, out, err) = vibc(&args);
    assert_eq!(code, 0, "{out}{err}");
    time_series(&csv)
}

/// Exports `model` as `fmu` and checks that `fmpy validate` accepts it;
/// what the export printed to standard error (its notes).
fn export_validated(fmpy: &Path, model: &str, fmu: &Path) -> String {
    let (code, out, err) = vibc(&["export-fmu", model, "-o", fmu.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}");
    let v = Command::new(fmpy).arg("validate").arg(fmu).output().expect("fmpy validate");
    assert!(
        v.status.success(),
        "fmpy validate {}: {}{}",
        fmu.display(),
        String::from_utf8_lossy(&v.stdout),
        String::from_utf8_lossy(&v.stderr)
    );
    err
}

/// `fmpy simulate FMU --interface-type INTERFACE ARGS… --output-file CSV`
/// at rtol 1e-9, in `dir`; fails the test if FMPy does.
fn fmpy_simulate(fmpy: &Path, fmu: &Path, interface: &str, args: &[&str], csv: &Path, dir: &Path) {
    let s = Command::new(fmpy)
        .arg("simulate")
        .arg(fmu)
        .args(["--interface-type", interface, "--relative-tolerance", "1e-9"])
        .args(args)
        .arg("--output-file")
        .arg(csv)
        .current_dir(dir)
        .env("TMPDIR", dir)
        .output()
        .expect("fmpy simulate");
    assert!(
        s.status.success(),
        "fmpy simulate {} ({interface}): {}{}",
        fmu.display(),
        String::from_utf8_lossy(&s.stdout),
        String::from_utf8_lossy(&s.stderr)
    );
}

/// The `fmpy` command, in the project's Python environment.
pub(super) fn fmpy() -> PathBuf {
    super::python_venv().join("bin/fmpy")
}

/// A class of MSL, named instead of a file, exported and run by FMPy
/// (Co-Simulation): it follows the Modelica Association's reference
/// result within the comparison's tolerance.
#[test]
fn an_msl_class_exports_as_an_fmu_that_matches_its_reference() {
    use super::modelica::{compare, msl, read_reference, vibc_with_path, OSCILLATOR};
    let Some(msl) = msl() else { return };
    let f = fixture();
    let dir = scratch();
    let fmu = dir.path().join("Oscillator.fmu");
    let (code, out, err) = vibc_with_path(&["export-fmu", OSCILLATOR, "-o", fmu.to_str().unwrap()], Some(&msl));
    assert_eq!(code, 0, "{out}{err}");
    let v = Command::new(&f.fmpy).arg("validate").arg(&fmu).output().expect("fmpy validate");
    assert!(v.status.success(), "{}{}", String::from_utf8_lossy(&v.stdout), String::from_utf8_lossy(&v.stderr));
    let reference_dir =
        msl.parent().expect("parent").join("msl-reference/Modelica/Mechanics/Translational/Examples/Oscillator");
    let reference = read_reference(&reference_dir, OSCILLATOR);
    let csv = dir.path().join("fmpy.csv");
    let interval = reference.interval.to_string();
    let mut args = vec!["--stop-time", "1", "--output-interval", &interval, "--output-variables"];
    args.extend(reference.signals.iter().map(|s| s.as_str()));
    fmpy_simulate(&f.fmpy, &fmu, "CoSimulation", &args, &csv, dir.path());
    let (header, rows) = table(&csv);
    let time: Vec<f64> = rows.iter().map(|r| r[0]).collect();
    for (k, signal) in reference.signals.iter().enumerate() {
        let col = header.iter().position(|h| h == signal).unwrap_or_else(|| panic!("{signal} in {header:?}"));
        let values: Vec<f64> = rows.iter().map(|r| r[col]).collect();
        compare(&reference, k, &time, &values).unwrap_or_else(|why| panic!("{why}"));
    }
}
