//! Issue 12 at the command line: no silent wrong answers, no lost work.
//! Bad output paths fail before anything is computed; values that are not
//! finite, bounds and asserts fail or warn with their codes; parameter
//! values set at run time are checked; SIGINT and SIGTERM keep what was
//! computed; CSV numbers are shortest round-trip decimals.

use super::{root, vibc};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A scratch directory of this test, removed when it is dropped (a failed
/// test's too).
fn scratch() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Every kind of bad path is refused at once (exit 2, E0506) — tests run
/// as root, so none of these relies on permission bits — and nothing is
/// simulated or written.
#[test]
fn bad_output_paths_fail_before_the_run() {
    let scratch = scratch();
    let dir = scratch.path().to_path_buf();
    let file = dir.join("plain.csv");
    std::fs::write(&file, "keep").unwrap();
    let model = "examples/spring_mass_damper.vib";
    let cases: [(Vec<String>, &str); 6] = [
        (vec!["--out".into(), s(&dir.join("missing/r.csv")).into()], "does not exist"),
        (vec!["--out".into(), s(&file.join("r.csv")).into()], "is a file, not a directory"),
        (vec!["--out".into(), s(&dir).to_string() + "/"], "must end in .csv or .json"),
        (vec!["--out".into(), s(&dir.join("r.xlsx")).into()], "must end in .csv or .json (it has `.xlsx`)"),
        (vec!["--plot".into(), s(&dir.join("missing/p.svg")).into()], "does not exist"),
        (vec!["--plot".into(), s(&dir.join("p.pdf")).into()], "must end in .svg or .png"),
    ];
    for (extra, why) in &cases {
        let mut args: Vec<&str> = vec!["run", model, "--stop-time", "1e6"];
        args.extend(extra.iter().map(|a| a.as_str()));
        let started = Instant::now();
        let (code, out, err) = vibc(&args);
        assert_eq!(code, 2, "{extra:?}: {err}");
        assert!(err.contains("error[E0506]") && err.contains(why), "{extra:?}: {err}");
        assert!(out.is_empty(), "nothing was simulated: {out}");
        // A run to 1e6 s would take minutes; the check comes first.
        assert!(started.elapsed() < Duration::from_secs(60), "{extra:?} was not refused at once");
    }
    let sub = dir.join("table.csv");
    std::fs::create_dir_all(&sub).unwrap();
    let (code, _, err) =
        vibc(&["sweep", model, "--param", "source.f=1,2", "--metric", "max(mass.s)", "--out", s(&sub)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("is a directory"), "{err}");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep");
}

/// A plot that cannot be drawn is an error (exit 1) and the CSV is still
/// written; `--no-plot` draws none. (`/dev/full` refuses every write, for
/// root too.)
#[test]
fn a_failed_plot_is_an_error_and_no_plot_draws_none() {
    let scratch = scratch();
    let dir = scratch.path().to_path_buf();
    let full = dir.join("full.svg");
    std::os::unix::fs::symlink("/dev/full", &full).unwrap();
    let out = dir.join("r.csv");
    let (code, stdout, err) = vibc(&["run", "examples/spring_mass_damper.vib", "--out", s(&out), "--plot", s(&full)]);
    assert_eq!(code, 1, "{stdout}{err}");
    assert!(err.contains("cannot draw"), "{err}");
    assert!(std::fs::read_to_string(&out).unwrap().lines().count() == 1002, "the results are written");
    let out = dir.join("quiet.csv");
    let (code, stdout, err) = vibc(&["run", "examples/spring_mass_damper.vib", "--out", s(&out), "--no-plot"]);
    assert_eq!(code, 0, "{err}");
    assert!(!stdout.contains("plotted"), "{stdout}");
    assert!(
        !root().join("SpringMassDamper.svg").exists()
            || std::fs::metadata(root().join("SpringMassDamper.svg")).unwrap().modified().unwrap().elapsed().unwrap()
                > Duration::from_secs(5)
    );
}

/// `y = sqrt(x)` after x crosses zero: exit 1, E0501 naming `y`, the time
/// and the equation; the rows up to the last finite point are kept and
/// agree with the closed form x = 0.01 cos(10 t).
#[test]
fn values_that_are_not_finite_fail_the_run() {
    let scratch = scratch();
    let dir = scratch.path().to_path_buf();
    let model = dir.join("root.vib");
    std::fs::write(
        &model,
        r#"model Root
  import Translational.*;
  Fixed wall;
  Spring spring(c = 100);
  Mass mass(m = 1, s(start = 0.01, fixed = true), v(start = 0, fixed = true));
  Real y "the square root of the position";
equation
  connect(wall.flange, spring.flange_a);
  connect(spring.flange_b, mass.flange_a);
  y = sqrt(mass.s);
  annotation(experiment(StopTime = 1, Interval = 0.01));
end Root;
"#,
    )
    .unwrap();
    let out = dir.join("root.csv");
    let (code, _, err) = vibc(&["run", s(&model), "--out", s(&out), "--vars", " mass.s , y ", "--no-plot"]);
    assert_eq!(code, 1, "{err}");
    // x = 0.01 cos(10 t) crosses zero at t = π/20 = 0.157.
    assert!(err.contains("error[E0501]: `y` is NaN at t = 0.16"), "{err}");
    assert!(err.contains("y = sqrt(mass.s);"), "the equation is shown: {err}");
    let rows: Vec<Vec<f64>> = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 16, "t = 0 … 0.15, the last finite point");
    for r in &rows {
        let x = 0.01 * (10.0 * r[0]).cos();
        assert!((r[1] - x).abs() < 1e-7 && (r[2] - x.sqrt()).abs() < 1e-5, "{r:?}");
    }
    // Used in an equation of motion, the square root fails the solver at
    // the same crossing: the run names the variable that became NaN.
    std::fs::write(
        &model,
        r#"model Root2
  import Translational.*;
  Fixed wall;
  Spring spring(c = 100);
  Mass mass(m = 1, s(start = 0.01, fixed = true), v(start = 0, fixed = true));
  Force push;
equation
  connect(wall.flange, spring.flange_a);
  connect(spring.flange_b, mass.flange_a);
  connect(mass.flange_b, push.flange);
  push.f = sqrt(mass.s);
  annotation(experiment(StopTime = 1, Interval = 0.01));
end Root2;
"#,
    )
    .unwrap();
    let (code, _, err) = vibc(&["run", s(&model), "--out", s(&out), "--no-plot"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0501]: `push.f` became NaN at t = 0.1"), "{err}");
    assert!(err.contains("push.f = sqrt(mass.s);"), "{err}");
}

/// Parameters set at run time are checked as `vibc check` checks compiled
/// values (E0308): bounds, also of parameters computed from them, and
/// asserts on parameters, which no longer make them structural. A
/// parameter that makes the initialization singular is named (E0502).
#[test]
fn run_time_parameter_values_are_checked() {
    let (code, _, err) = vibc(&["run", "examples/spring_mass_damper.vib", "--set", "springDamper.d=-5", "--no-plot"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0308]: parameter `springDamper.d` = -5 violates min = 0"), "{err}");
    let (code, _, err) = vibc(&["run", "examples/spring_mass_damper.vib", "--set", "mass.m=-1", "--no-plot"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("`mass.m` = -1 violates min = 0"), "{err}");
    let (code, _, err) = vibc(&["run", "examples/spring_mass_damper.vib", "--set", "mass.m=0", "--no-plot"]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("error[E0502]") && err.contains("`mass.m` = 0") && err.contains("m*a = flange_a.f + flange_b.f;"),
        "{err}"
    );
    // The wind turbine's Ramp asserts duration > 0: run-time settable now,
    // and checked.
    let (code, _, err) =
        vibc(&["run", "examples/wind_turbine.vib", "--set", "speed.duration=0", "--stop-time", "1", "--no-plot"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0308]: assertion failed for the parameter values of this run: the duration of a Ramp must be positive"), "{err}");
    // In a sweep, each run's values are checked: a bad one is that row's error.
    let scratch = scratch();
    let dir = scratch.path().to_path_buf();
    let table = dir.join("t.csv");
    let (code, _, err) = vibc(&[
        "sweep",
        "examples/spring_mass_damper.vib",
        "--param",
        "springDamper.d=50,-5",
        "--metric",
        "max(mass.s)",
        "--out",
        s(&table),
        "--plot",
        s(&dir.join("t.svg")),
    ]);
    assert_eq!(code, 1, "{err}");
    let text = std::fs::read_to_string(&table).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[1].starts_with("50,") && lines[1].ends_with(','), "{text}");
    assert!(lines[2].starts_with("-5,NaN,") && lines[2].contains("E0308"), "{text}");
}

/// A variable with `min`/`max` that leaves them: a warning with the
/// variable, the time and the value (W0503), or with `--strict-bounds` an
/// error that stops the run there (E0503). x = 0.01 cos(10 t) goes below
/// zero at t = π/20.
#[test]
fn bounds_are_watched_during_the_run() {
    let scratch = scratch();
    let dir = scratch.path().to_path_buf();
    let model = dir.join("b.vib");
    std::fs::write(
        &model,
        r#"model Bounded
  import Translational.*;
  Fixed wall;
  Spring spring(c = 100);
  Mass mass(m = 1, s(start = 0.01, fixed = true, min = 0), v(start = 0, fixed = true));
  annotation(experiment(StopTime = 1, Interval = 0.01));
end Bounded;
"#,
    )
    .unwrap();
    std::fs::write(&model, std::fs::read_to_string(&model).unwrap().replace("  annotation", "equation\n  connect(wall.flange, spring.flange_a);\n  connect(spring.flange_b, mass.flange_a);\n  annotation")).unwrap();
    let out = dir.join("b.csv");
    let (code, _, err) = vibc(&["run", s(&model), "--out", s(&out), "--no-plot"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning[W0503]: `mass.s` left its bounds (min = 0): -0.00"), "{err}");
    // x = 0.01 cos(10 t) is −0.01 at t = π/10 and 3π/10 (0.31 and 0.94).
    assert!(err.contains("at t = 0.16 first, -0.0099"), "{err}");
    assert!(err.contains("at t = 0.31 at worst") || err.contains("at t = 0.9400000000000001 at worst"), "{err}");
    let (code, _, err) = vibc(&["run", s(&model), "--out", s(&out), "--no-plot", "--strict-bounds"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0503]: `mass.s` = -0.00") && err.contains("at t = 0.16 violates min = 0"), "{err}");
    assert_eq!(
        std::fs::read_to_string(&out).unwrap().lines().count(),
        1 + 17,
        "rows up to the violation, t = 0 … 0.16"
    );
}

/// An assert on variables is checked at the output points: the run stops
/// with E0507 and its message.
#[test]
fn asserts_on_variables_stop_the_run() {
    let scratch = scratch();
    let dir = scratch.path().to_path_buf();
    let model = dir.join("a.vib");
    std::fs::write(
        &model,
        r#"model Watched
  import Translational.*;
  Fixed wall;
  Spring spring(c = 100);
  Mass mass(m = 1, s(start = 0.01, fixed = true), v(start = 0, fixed = true));
equation
  connect(wall.flange, spring.flange_a);
  connect(spring.flange_b, mass.flange_a);
  assert(mass.s > -0.005, "the mass hits the stop");
  annotation(experiment(StopTime = 1, Interval = 0.01));
end Watched;
"#,
    )
    .unwrap();
    let out = dir.join("a.csv");
    let (code, _, err) = vibc(&["run", s(&model), "--out", s(&out), "--no-plot"]);
    assert_eq!(code, 1, "{err}");
    // 0.01 cos(10 t) = −0.005 at t = 2π/30 = 0.209.
    assert!(err.contains("error[E0507]: assertion failed at t = 0.21: the mass hits the stop"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 1 + 22, "t = 0 … 0.21 are written");
}

/// CSV numbers are the shortest decimals that read back exactly, with an
/// exponent where that is shorter.
#[test]
fn csv_numbers_are_shortest_round_trip() {
    let scratch = scratch();
    let dir = scratch.path().to_path_buf();
    let model = dir.join("n.vib");
    std::fs::write(
        &model,
        r#"model Numbers
  Real tiny;
  Real huge;
  Real tenth;
  Real third;
equation
  tiny = 1e-300;
  huge = 2.5e20;
  tenth = 0.1;
  third = 1/3 + 0*time;
  annotation(experiment(StopTime = 1, Interval = 0.5));
end Numbers;
"#,
    )
    .unwrap();
    let out = dir.join("n.csv");
    let (code, _, err) = vibc(&["run", s(&model), "--out", s(&out), "--no-plot"]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&out).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "time,tiny,huge,tenth,third");
    assert_eq!(lines[1], format!("0,1e-300,2.5e20,0.1,{}", 1.0f64 / 3.0));
    assert!(lines[2].starts_with("0.5,"));
    for field in lines[1..].iter().flat_map(|l| l.split(',')) {
        let x: f64 = field.parse().unwrap();
        assert!(
            field.len() <= format!("{x}").len() && field.len() <= format!("{x:e}").len(),
            "{field} is the shorter form"
        );
    }
}

/// Starts `vibc` in the repository root with piped output.
fn spawn(args: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_vibc"))
        .args(args)
        .current_dir(root())
        .env("NO_COLOR", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start vibc")
}

/// Standard error of a child, line by line, on a channel (the reader
/// thread ends with the stream).
fn stderr_lines(child: &mut std::process::Child) -> std::sync::mpsc::Receiver<String> {
    use std::io::BufRead;
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// Waits (at most `limit`) for a line containing `wanted`; what was read.
fn wait_for_line(lines: &std::sync::mpsc::Receiver<String>, wanted: &str, limit: Duration) -> Option<String> {
    let deadline = Instant::now() + limit;
    let mut seen = String::new();
    while let Ok(line) = lines.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
        seen += &line;
        seen.push('\n');
        if line.contains(wanted) {
            return Some(seen);
        }
    }
    None
}

/// Waits for the child to exit (at most `limit`, else kills it and fails).
fn wait_for(child: &mut std::process::Child, limit: Duration) -> i32 {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status.code().unwrap_or(-1);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("vibc did not stop within {limit:?} of the signal");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// SIGINT and SIGTERM during a run that would take far longer than 30 s
/// (Example 1 to t = 10⁶ s): the integration stops, the rows so far are
/// written and are Example 1's closed form, the message says the results
/// are incomplete, and the exit code is 130 or 143. A run whose estimated
/// output exceeds 100 MB warns before it starts (W0504).
#[test]
fn signals_stop_a_run_and_keep_what_it_computed() {
    let scratch = scratch();
    let dir = scratch.path().to_path_buf();
    for (signal, code) in [("INT", 130), ("TERM", 143)] {
        let out = dir.join(format!("{signal}.csv"));
        let mut child = spawn(&[
            "run",
            "examples/spring_mass_damper.vib",
            "--stop-time",
            "1e6",
            "--interval",
            "0.01",
            "--out",
            s(&out),
            "--no-plot",
            "--progress",
        ]);
        let lines = stderr_lines(&mut child);
        let before = wait_for_line(&lines, "progress:", Duration::from_secs(120));
        let Some(before) = before else {
            let _ = child.kill();
            panic!("no progress line within 120 s");
        };
        assert!(
            before.contains("warning[W0504]") && before.contains("--vars"),
            "the large output is announced first: {before}"
        );
        let status = Command::new("kill").args([&format!("-{signal}"), &child.id().to_string()]).status().unwrap();
        assert!(status.success());
        assert_eq!(wait_for(&mut child, Duration::from_secs(60)), code, "SIG{signal}");
        let rest: String = lines.iter().collect::<Vec<_>>().join("\n");
        assert!(rest.contains("error[E0504]: interrupted") && rest.contains("(incomplete)"), "{rest}");
        let mut stdout = String::new();
        std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut stdout).unwrap();
        assert!(stdout.contains("incomplete"), "{stdout}");
        let csv = std::fs::read_to_string(&out).expect("the rows so far are written");
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let k = header.iter().position(|h| *h == "mass.s").unwrap();
        let rows: Vec<Vec<f64>> =
            csv.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
        assert!(rows.len() > 10, "{} rows", rows.len());
        let exact = super::example1(1000.0, 0.01, 0.01);
        for r in &rows {
            assert!((r[k] - exact(r[0])).abs() < 1e-4, "t = {}: {} against {}", r[0], r[k], exact(r[0]));
        }
        assert!(rows.last().unwrap()[0] < 1e6);
    }
    // A sweep stops too: the runs that finished are written.
    let out = dir.join("sweep.csv");
    let mut child = spawn(&[
        "sweep",
        "examples/spring_mass_damper.vib",
        "--param",
        "source.f=0.1:3:400",
        "--stop-time",
        "200",
        "--metric",
        "max(mass.s)",
        "--threads",
        "1",
        "--out",
        s(&out),
        "--plot",
        s(&dir.join("sweep.svg")),
        "--progress",
    ]);
    let lines = stderr_lines(&mut child);
    if wait_for_line(&lines, "progress:", Duration::from_secs(120)).is_none() {
        let _ = child.kill();
        panic!("no progress line from the sweep within 120 s");
    }
    Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert_eq!(wait_for(&mut child, Duration::from_secs(60)), 130);
    let rest: String = lines.iter().collect::<Vec<_>>().join("\n");
    assert!(rest.contains("the sweep was interrupted"), "{rest}");
    let table = std::fs::read_to_string(&out).unwrap();
    let done = table.lines().count() - 1;
    assert!((1..400).contains(&done), "{done} rows");
    assert!(table.lines().skip(1).all(|l| l.ends_with(',')), "only finished runs, without errors: {table}");
}

/// `vibc --help` lists the exit codes.
#[test]
fn help_lists_the_exit_codes() {
    let (code, out, _) = vibc(&["--help"]);
    assert_eq!(code, 0);
    for c in ["0 ", "1 ", "2 ", "130", "143"] {
        assert!(out.contains(&format!("  {c}")), "{c}: {out}");
    }
}

/// CSV is written as the run goes, JSON at its end: both paths draw the
/// same plot and carry the same numbers — for a model without states
/// (whose plot falls back to its first variables) and for the pendulum.
#[test]
fn streamed_csv_and_json_give_the_same_run_and_plot() {
    let scratch = scratch();
    let dir = scratch.path().to_path_buf();
    let stateless = dir.join("w.vib");
    std::fs::write(&stateless, "model Wave\n  Real y = sin(6*time);\n  Real z = cos(6*time);\nend Wave;\n").unwrap();
    let pendulum = root().join("examples/spring_pendulum.vib");
    for model in [stateless, pendulum] {
        let run = |out: &str, svg: &str| {
            let (out, svg) = (dir.join(out), dir.join(svg));
            let (code, _, err) = vibc(&["run", s(&model), "--out", s(&out), "--plot", s(&svg)]);
            assert_eq!(code, 0, "{err}");
            (std::fs::read_to_string(&out).unwrap(), std::fs::read_to_string(&svg).unwrap())
        };
        let (csv, streamed_svg) = run("a.csv", "a.svg");
        let (json, json_svg) = run("a.json", "b.svg");
        assert_eq!(streamed_svg, json_svg, "{}: the plots differ", model.display());
        let json: serde_json::Value = serde_json::from_str(&json).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        let names: Vec<&str> = lines[0].split(',').skip(1).collect();
        let times = json["time"].as_array().unwrap();
        assert_eq!(lines.len() - 1, times.len());
        for (i, line) in lines[1..].iter().enumerate() {
            let fields: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            assert_eq!(fields[0], times[i].as_f64().unwrap());
            for (name, x) in names.iter().zip(&fields[1..]) {
                assert_eq!(*x, json["variables"][*name][i].as_f64().unwrap(), "{name} at row {i}");
            }
        }
    }
}
