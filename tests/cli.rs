//! End-to-end tests of the `vibc` command line: golden flat models,
//! rendered diagnostics for every error kind, exit codes and options.
//!
//! Snapshots live in `tests/snapshots/`; after a deliberate change, review
//! and update them with `make snapshots` (INSTA_UPDATE=always).
//!
//! Modules share the binary: `trust` (issue 12 at the command line),
//! `fmpy` (vibc's FMUs checked by FMPy, an independent FMI implementation),
//! `modelica` (libraries from MODELICAPATH and `--lib`, and MSL's examples),
//! `redeclare` (inner/outer and redeclarations, simulated) and `tidy`,
//! the repository's own rules (contracts, lints, the C header, documented
//! codes), checked on its sources.

use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "cli/trust.rs"]
mod trust;

#[path = "cli/hybrid.rs"]
mod hybrid;

#[path = "cli/tidy.rs"]
mod tidy;

#[path = "cli/fmpy.rs"]
mod fmpy;

#[path = "cli/modelica.rs"]
mod modelica;

#[path = "cli/redeclare.rs"]
mod redeclare;

#[path = "cli/records.rs"]
mod records;

#[path = "cli/external.rs"]
mod external;

#[path = "cli/serve.rs"]
mod serve;

#[path = "cli/python.rs"]
mod python;

#[path = "cli/shards.rs"]
mod shards;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Runs vibc in the repository root; returns (exit code, stdout, stderr).
fn vibc(args: &[&str]) -> (i32, String, String) {
    vibc_in(&root(), args)
}

/// Runs vibc in `dir`; returns (exit code, stdout, stderr).
fn vibc_in(dir: &Path, args: &[&str]) -> (i32, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_vibc"));
    cmd.args(args).current_dir(dir).env("NO_COLOR", "1");
    with_test_cache(&mut cmd);
    let out = cmd.output().expect("run vibc");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Points vibc's cache of compiled C code (`$XDG_CACHE_HOME/vibc`) into
/// `target/`: a fresh clone compiles it cold, as a new user's first run.
/// The project's one Python environment, `target/venv`, with the pinned
/// packages of `tests/requirements.txt` (FMPy, Playwright): made on first
/// use, and again when that file changes; one per test process.
fn python_venv() -> PathBuf {
    static VENV: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    VENV.get_or_init(|| {
        let venv = root().join("target/venv");
        let wanted = std::fs::read_to_string(root().join("tests/requirements.txt")).expect("tests/requirements.txt");
        let installed = venv.join("requirements.installed");
        if std::fs::read_to_string(&installed).ok().as_deref() == Some(wanted.as_str()) {
            return venv;
        }
        if !venv.join("bin/python").exists() {
            let ok = Command::new("python3").args(["-m", "venv"]).arg(&venv).status().is_ok_and(|s| s.success());
            assert!(ok, "python3 -m venv failed (make deps installs python3-venv)");
        }
        let ok = Command::new(venv.join("bin/pip"))
            .args(["install", "--quiet", "--disable-pip-version-check", "-r"])
            .arg(root().join("tests/requirements.txt"))
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "pip install -r tests/requirements.txt failed (PyPI must be reachable)");
        std::fs::write(&installed, &wanted).expect("write target/venv/requirements.installed");
        venv
    })
    .clone()
}

fn with_test_cache(cmd: &mut Command) {
    cmd.env("XDG_CACHE_HOME", root().join("target").join("test-cache")).env_remove("VIBC_CACHE_DIR");
}

fn write_file(dir: &Path, rel: &str, text: &str) {
    let p = dir.join(rel);
    std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
    std::fs::write(p, text).expect("write");
}

/// A path relative to the repository root, with forward slashes.
fn rel(path: &Path) -> String {
    path.strip_prefix(root()).expect("inside the repository").to_string_lossy().replace('\\', "/")
}

#[test]
fn rendered_diagnostics() {
    insta::glob!("errors/*.vib", |path| {
        let (code, out, err) = vibc(&["check", &rel(path)]);
        assert_eq!(code, 1, "check must fail on {}", path.display());
        assert!(out.is_empty(), "nothing on stdout for a failing check");
        assert!(err.contains("error["), "an error diagnostic is printed");
        insta::assert_snapshot!(err);
    });
}

#[test]
fn rendered_io_errors() {
    let (code, _, err) = vibc(&["check", "tests/errors/does_not_exist.vib"]);
    assert_eq!(code, 1);
    insta::assert_snapshot!("missing_file", err);
    let (code, _, err) = vibc(&["check", "tests/errors"]);
    assert_eq!(code, 1);
    insta::assert_snapshot!("directory", err);
}

#[test]
fn golden_flat_models() {
    insta::glob!("models/*.vib", |path| {
        let (code, out, err) = vibc(&["flatten", &rel(path)]);
        assert_eq!(code, 0, "{err}");
        assert!(err.is_empty(), "{err}");
        insta::assert_snapshot!(out);
    });
}

#[test]
fn golden_examples() {
    insta::glob!(root().join("examples"), "*.vib", |path| {
        let (code, out, err) = vibc(&["flatten", &rel(path)]);
        assert_eq!(code, 0, "{err}");
        insta::assert_snapshot!(out);
        let (code, out, _) = vibc(&["check", &rel(path)]);
        assert_eq!(code, 0);
        assert!(out.contains("The model is balanced."), "{out}");
    });
}

#[test]
fn golden_reduced_systems() {
    insta::glob!("reduced/*.vib", |path| {
        let (code, out, err) = vibc(&["flatten", "--stage", "reduced", &rel(path)]);
        assert_eq!(code, 0, "{err}");
        insta::assert_snapshot!(out);
    });
    let (code, out, err) = vibc(&["flatten", "--stage", "reduced", "examples/spring_mass_damper.vib"]);
    assert_eq!(code, 0, "{err}");
    insta::assert_snapshot!("reduced_spring_mass_damper", out);
}

#[test]
fn reduced_json_has_the_documented_keys() {
    let (code, out, err) = vibc(&["flatten", "--stage", "reduced", "--json", "tests/reduced/cartesian_pendulum.vib"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("valid JSON");
    assert_eq!(v["index"], 3);
    assert_eq!(v["states"], serde_json::json!(["x", "vx"]));
    assert_eq!(v["dummy_derivatives"].as_array().map(|a| a.len()), Some(4));
    // Nine equations for nine unknowns; `vy = der(y)` gives vy explicitly,
    // and inside the torn loop `m der(vy) = −λ y − m g` gives der(vy) and
    // `der(der(x)) = der(vx)` gives der(der(x)): all three leave the
    // integrator's system as observed variables.
    assert_eq!(v["equations"].as_array().map(|a| a.len()), Some(6));
    let algebraic = v["algebraic"].as_array().expect("algebraic");
    assert_eq!(algebraic.len(), 4);
    assert_eq!(
        v["observed"],
        serde_json::json!([{"name": "vy", "value": "der(y)"}, {"name": "der(vy)", "value": "(-lambda*y - m*g)/m"}, {"name": "der(der(x))", "value": "der(vx)"}])
    );
    let blocks = v["blocks"].as_array().expect("blocks");
    let sizes: usize = blocks.iter().map(|b| b["size"].as_u64().unwrap() as usize).sum();
    assert_eq!(sizes, 6, "blocks cover every equation");
    // The constraint appears differentiated 0, 1 and 2 times.
    let mut diffs: Vec<u64> =
        v["equations"].as_array().unwrap().iter().map(|e| e["differentiated"].as_u64().unwrap()).collect();
    diffs.sort_unstable();
    assert_eq!(diffs, [0, 0, 0, 1, 1, 2]);
    // Every name stays available, eliminated aliases included.
    let (_, out, _) = vibc(&["flatten", "--stage", "reduced", "--json", "examples/spring_mass_damper.vib"]);
    let v: serde_json::Value = serde_json::from_str(&out).expect("valid JSON");
    let outputs = v["outputs"].as_array().expect("outputs");
    let find = |n: &str| outputs.iter().find(|o| o["name"] == n).unwrap_or_else(|| panic!("{n}")).clone();
    assert_eq!(find("mass.s")["state"], "mass.s");
    assert_eq!(find("mass.flange_a.s")["alias_of"], "springDamper.flange_b.s");
    assert_eq!(find("springDamper.flange_b.f")["sign"], 1.0);
    assert!(find("fixed.flange.s")["known"].is_string());
}

#[test]
fn run_writes_csv_and_a_failed_run_keeps_what_it_computed() {
    let scratch = tempfile::tempdir().expect("temp dir");
    let dir = scratch.path().to_path_buf();
    let out = dir.join("smd.csv");
    let svg = dir.join("smd.svg");
    let (code, stdout, err) = vibc(&[
        "run",
        "examples/spring_mass_damper.vib",
        "--out",
        out.to_str().unwrap(),
        "--plot",
        svg.to_str().unwrap(),
        "--stats",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("1001 points") && stdout.contains("steps "), "{stdout}");
    let picture = std::fs::read_to_string(&svg).expect("plot written");
    assert!(
        picture.starts_with("<svg") && picture.contains("time [s]") && picture.contains("mass.s [m]"),
        "axis and legend labels: {}",
        &picture[..picture.len().min(300)]
    );
    let csv = std::fs::read_to_string(&out).expect("csv written");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "time");
    assert!(header.contains(&"mass.s") && header.contains(&"springDamper.flange_b.f"), "aliases are columns too");
    let last: Vec<f64> = csv.lines().last().unwrap().split(',').map(|v| v.parse().unwrap()).collect();
    assert_eq!(last[0], 10.0, "the stop time is an output point");
    // x' = x², x(0) = 1 reaches infinity at t = 1: the run fails there
    // (E0501: x and its derivative overflow), and the results up to the
    // failure are written.
    let model = dir.join("blowup.vib");
    std::fs::write(
        &model,
        r#"model Blowup
  Real x(start = 1, fixed = true);
equation
  der(x) = x^2;
  annotation(experiment(StopTime = 2, Interval = 0.1));
end Blowup;
"#,
    )
    .unwrap();
    let out = dir.join("blowup.csv");
    let (code, _, err) = vibc(&[
        "run",
        model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--plot",
        dir.join("b.svg").to_str().unwrap(),
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("error[E0501]: the equation solved for `der(x)` is not finite at t = 0.99"), "{err}");
    assert!(err.contains("der(x) = x^2;") && err.contains("blowup.csv` (incomplete)"), "the equation is shown: {err}");
    let csv = std::fs::read_to_string(&out).expect("partial results written");
    let rows: Vec<Vec<f64>> = csv.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 10, "t = 0, 0.1, …, 0.9");
    // The global error of IDA's rtol = 1e-6 grows as the solution blows up
    // (measured: 1.5e-4 relative at t = 0.9).
    for r in &rows {
        assert!((r[1] - 1.0 / (1.0 - r[0])).abs() < 1e-3 * r[1], "x = 1/(1 - t) at t = {}", r[0]);
    }
    // JSON by the extension, with a chosen set of variables.
    let out = dir.join("smd.json");
    let (code, _, err) = vibc(&[
        "run",
        "examples/spring_mass_damper.vib",
        "--vars",
        "mass.s,force.f",
        "--out",
        out.to_str().unwrap(),
        "--plot",
        svg.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).expect("valid JSON");
    let vars = v["variables"].as_object().expect("variables");
    assert_eq!(vars.keys().collect::<Vec<_>>(), ["force.f", "mass.s"]);
    assert_eq!(v["time"].as_array().unwrap().len(), 1001);
    assert_eq!(vars["mass.s"][0], 0.01, "the fixed start value");
    assert!(v["stats"]["steps"].as_u64().unwrap() > 0);
    let (code, _, err) =
        vibc(&["run", "examples/spring_mass_damper.vib", "--vars", "mass.q", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("no variable `mass.q`") && err.contains("did you mean"), "{err}");
    // PNG by the extension; other extensions are refused before the run.
    let png = dir.join("smd.png");
    let (code, _, err) = vibc(&[
        "run",
        "examples/spring_mass_damper.vib",
        "--vars",
        "mass.s",
        "--out",
        out.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let bytes = std::fs::read(&png).expect("png written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "a PNG file");
    assert!(bytes.len() > 10_000, "a 960×540 plot with text, not a blank image: {} bytes", bytes.len());
    let (code, _, err) = vibc(&[
        "run",
        "examples/spring_mass_damper.vib",
        "--out",
        out.to_str().unwrap(),
        "--plot",
        dir.join("p.jpg").to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains(".svg or .png"), "{err}");
    // The experiment can be changed from the command line.
    let (code, stdout, err) = vibc(&[
        "run",
        "examples/spring_mass_damper.vib",
        "--stop-time",
        "2",
        "--interval",
        "0.5",
        "--out",
        out.to_str().unwrap(),
        "--plot",
        svg.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("5 points, t = 0 to 2"), "{stdout}");
    let (code, _, err) =
        vibc(&["run", "examples/spring_mass_damper.vib", "--stop-time", "-1", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("must be after the start time"), "{err}");
}

#[test]
fn check_prints_a_summary() {
    let (code, out, err) = vibc(&["check", "examples/spring_mass_damper.vib"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        out.trim(),
        "Model `SpringMassDamper` (examples/spring_mass_damper.vib): 31 scalar variables (20 unknowns, 11 parameters); \
         20 equations for 20 unknowns, no initial equations; 3 variables appear differentiated. The model is balanced."
    );
}

/// `--timings` lists every stage a command runs, each once, in order:
/// the front end's for `check`, and the structural stages' too for a
/// command that needs the reduced system.
#[test]
fn timings_list_the_stages_each_command_runs() {
    let stages = |err: &str| -> Vec<String> {
        err.lines()
            .filter(|l| l.trim_end().ends_with(" ms"))
            .filter_map(|l| l.split(':').next())
            .map(|s| s.trim().to_string())
            .collect()
    };
    let (code, _, err) = vibc(&["check", "examples/spring_mass_damper.vib", "--timings"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(stages(&err), ["parse", "instantiate", "flatten", "balance"], "{err}");
    let (code, _, err) = vibc(&["flatten", "examples/spring_mass_damper.vib", "--stage", "reduced", "--timings"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(stages(&err), ["parse", "instantiate", "flatten", "balance", "reduce"], "{err}");
    // `run --set`: a run-time parameter compiles once; a structural one
    // (an array's size) compiles the model with its own values only to
    // tell so, and reduces only the model with the new size.
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("chain.csv");
    let front = ["parse", "instantiate", "flatten", "balance"];
    for (set, compiles) in [("k=500", 1), ("N=3", 2)] {
        let args = ["run", "examples/mass_chain.vib", "--set", set, "--timings", "--no-plot", "--out"];
        let (code, _, err) = vibc(&[&args[..], &[out.to_str().expect("path")]].concat());
        assert_eq!(code, 0, "{err}");
        let expected: Vec<&str> = front.iter().cycle().take(4 * compiles).copied().chain(["reduce"]).collect();
        assert_eq!(stages(&err), expected, "--set {set}: {err}");
    }
    // A sweep of a structural parameter compiles once per value: the
    // model itself (reduced), then each value's front end.
    let sweep_out = dir.path().join("sweep.csv");
    let sweep = ["sweep", "examples/mass_chain.vib", "--param", "N=2,3", "--metric", "max(m[1].s)", "--timings"];
    let plot = dir.path().join("sweep.svg");
    let paths = ["--out", sweep_out.to_str().expect("path"), "--plot", plot.to_str().expect("path")];
    let (code, _, err) = vibc(&[&sweep[..], &paths[..]].concat());
    assert_eq!(code, 0, "{err}");
    let expected: Vec<&str> = front.iter().copied().chain(["reduce"]).chain(front).chain(front).collect();
    assert_eq!(stages(&err), expected, "sweep: {err}");
}
#[test]
fn flatten_json_has_the_documented_keys() {
    let (code, out, err) = vibc(&["flatten", "--json", "examples/spring_mass_damper.vib"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("valid JSON");
    assert_eq!(v["model"], "SpringMassDamper");
    let vars = v["variables"].as_array().expect("variables");
    let eqs = v["equations"].as_array().expect("equations");
    assert_eq!(vars.len(), 31);
    assert_eq!(eqs.len(), 20);
    assert_eq!(v["summary"]["unknowns"], 20);
    let find = |n: &str| vars.iter().find(|x| x["name"] == n).unwrap_or_else(|| panic!("{n}"));
    let s = find("mass.s");
    assert_eq!(s["variability"], "continuous");
    assert_eq!(s["start"], 0.01);
    assert_eq!(s["fixed"], true);
    assert_eq!(s["unit"], "m");
    assert_eq!(s["stateSelect"], "prefer");
    let c = find("springDamper.c");
    assert_eq!(c["variability"], "parameter");
    assert_eq!(c["value"], 1000.0);
    assert_eq!(c["fixed"], true);
    assert_eq!(find("force.f")["causality"], "input");
    for e in eqs {
        assert!(e["text"].is_string() && e["origin"]["kind"].is_string() && e["origin"]["location"]["line"].is_u64());
    }
    assert_eq!(v["experiment"]["StopTime"], 10.0);
}

#[test]
fn set_overrides_a_parameter_without_editing_the_file() {
    let (code, out, _) = vibc(&["flatten", "examples/spring_mass_damper.vib", "--set", "springDamper.c=2000"]);
    assert_eq!(code, 0);
    assert!(out.contains("parameter Real springDamper.c(unit = \"N/m\", min = 0) = 2000"), "{out}");
    let (code, out, _) = vibc(&["check", "examples/mass_chain.vib", "--set", "N=25"]);
    assert_eq!(code, 0);
    // 14 unknowns per mass and spring-damper pair, 6 for the ends (see the
    // compiler's hand count).
    assert!(out.contains(&format!("{} equations for {} unknowns", 14 * 25 + 6, 14 * 25 + 6)), "{out}");
}

#[test]
fn bad_set_and_model_options() {
    let (code, _, err) = vibc(&["check", "examples/spring_mass_damper.vib", "--set", "springDamper.cc=1"]);
    assert_eq!(code, 1);
    assert!(err.contains("E0203") && err.contains("--set:1:1"), "{err}");
    let (code, _, err) = vibc(&["check", "examples/spring_mass_damper.vib", "--set", "mass.s=1"]);
    assert_eq!(code, 1);
    assert!(err.contains("E0309") && err.contains("mass.s.start"), "{err}");
    let (code, _, err) = vibc(&["check", "examples/spring_mass_damper.vib", "--model", "SpringMassDampr"]);
    assert_eq!(code, 1);
    assert!(err.contains("E0208") && err.contains("did you mean `SpringMassDamper`"), "{err}");
}

#[test]
fn unreadable_inputs_are_diagnosed() {
    let scratch = tempfile::tempdir().expect("temp dir");
    let dir = scratch.path().to_path_buf();
    let bin = dir.join("model.vib");
    std::fs::write(&bin, [0x7f, b'E', b'L', b'F', 2, 1, 1, 0, 0xff, 0xfe, 0]).expect("write");
    let latin1 = dir.join("latin1.vib");
    std::fs::write(&latin1, b"model M \"caf\xe9\" Real x = 1; end M;").expect("write");
    let deep = dir.join("deep.vib");
    let depth = 50_000;
    std::fs::write(&deep, format!("model M Real x = {}1{}; end M;", "(".repeat(depth), ")".repeat(depth)))
        .expect("write");

    let cases: &[(&str, &str)] = &[
        (bin.to_str().expect("utf-8 path"), "E0002"),
        (latin1.to_str().expect("utf-8 path"), "E0002"),
        (deep.to_str().expect("utf-8 path"), "E0104"),
        ("no/such/model.vib", "E0001"),
        (dir.to_str().expect("utf-8 path"), "E0001"),
    ];
    for (path, want) in cases {
        let (code, out, err) = vibc(&["check", path]);
        assert_eq!(code, 1, "{path}: {err}");
        assert!(out.is_empty());
        assert!(err.contains(&format!("error[{want}]")), "{path}: {err}");
    }
    let (_, _, err) = vibc(&["check", latin1.to_str().expect("utf-8 path")]);
    assert!(err.contains("latin1.vib:1:13"), "points at the invalid byte: {err}");
}

#[test]
fn usage_errors_exit_with_2() {
    let (code, _, err) = vibc(&["frobnicate"]);
    assert_eq!(code, 2, "{err}");
    let (code, _, _) = vibc(&["check"]);
    assert_eq!(code, 2);
}

/// `--kind`, `--fmi` and `--at` are parsed by clap: a bad value is a usage
/// error (exit 2) that names the option and, for the enumerations, lists
/// the values it takes — before anything is compiled (the model file does
/// not exist, which would otherwise be the error).
#[test]
fn enumerated_options_are_checked_before_compiling() {
    let missing = "no/such/model.vib";
    let cases: [(&[&str], &[&str]); 4] = [
        (
            &["export-fmu", missing, "-o", "x.fmu", "--kind", "xx"],
            &["invalid value 'xx' for '--kind <KIND>'", "[possible values: cs, me, both]"],
        ),
        (
            &["export-fmu", missing, "-o", "x.fmu", "--fmi", "3"],
            &["invalid value '3' for '--fmi <FMI>'", "[possible values: 2]"],
        ),
        (
            &["modes", missing, "--at", "later"],
            &["'--at <start|steady|T>'", "`later` is not `start`, `steady` or a time"],
        ),
        (
            &["linearize", missing, "--at", "inf"],
            &["'--at <start|steady|T>'", "`inf` is not `start`, `steady` or a time"],
        ),
    ];
    for (args, expected) in cases {
        let (code, out, err) = vibc(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(out.is_empty(), "{args:?}: {out}");
        for e in expected {
            assert!(err.contains(e), "{args:?}: expected `{e}` in\n{err}");
        }
        assert!(!err.contains("no/such"), "{args:?}: nothing is read before the options are checked: {err}");
    }
    // The values clap lists are the ones that work: `--kind cs` and `--fmi 2`
    // get past the options to the missing file.
    let (code, _, err) = vibc(&["export-fmu", missing, "-o", "x.fmu", "--kind", "cs", "--fmi", "2"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("no/such/model.vib"), "{err}");
}

/// The top-level keys of a pretty-printed JSON object, in the order written.
fn top_level_keys(json: &str) -> Vec<String> {
    json.lines()
        .filter_map(|l| l.strip_prefix("  \"").filter(|_| !l.starts_with("   ")))
        .filter_map(|l| l.split_once("\":").map(|(k, _)| k.to_string()))
        .collect()
}

/// The text form of A: Example 1's rows are 0, 1 and −k/m, −c/m (a zero
/// that the solve computes as −0.0 prints as 0, not "-0.000000e0").
#[test]
fn linearize_prints_example_1s_state_matrix() {
    let (code, out, err) = vibc(&["linearize", "examples/spring_mass_damper.vib"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("\n  mass.s     0.000000e0     1.000000e0\n"), "{out}");
    assert!(out.contains("\n  mass.v    -1.000000e2    -1.000000e1\n"), "{out}");
    assert!(!out.contains("-0.000000e0"), "{out}");
}

/// A large A is written as it is made (its text, 5 MB here, in pieces;
/// its JSON without a copy): whole, in order, and the chain's closed form
/// — m v_i′ = k (s_{i−1} − 2 s_i + s_{i+1}) + d (v_{i−1} − 2 v_i + v_{i+1})
/// with k = 1000, d = 5, m = 1 — in text and JSON alike.
#[test]
fn a_large_state_matrix_is_written_whole() {
    let n = 300;
    let set = format!("N={n}");
    let (code, text, err) = vibc(&["linearize", "examples/mass_chain.vib", "--set", &set]);
    assert_eq!(code, 0, "{err}");
    let (code, json, err) = vibc(&["linearize", "examples/mass_chain.vib", "--set", &set, "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&json).expect("JSON");
    let states: Vec<&str> = v["states"].as_array().unwrap().iter().map(|s| s.as_str().unwrap()).collect();
    assert_eq!(states.len(), 2 * n);
    let at = |name: &str| states.iter().position(|s| *s == name).unwrap();
    let a_json: Vec<Vec<f64>> = serde_json::from_value(v["A"].clone()).expect("rows");
    let header = format!("A ({} × {}):\n", 2 * n, 2 * n);
    let start = text.find(&header).expect("A's header") + header.len();
    let a_text: Vec<Vec<f64>> = text[start..]
        .lines()
        .skip(1)
        .take(2 * n)
        .map(|l| l.split_whitespace().skip(1).map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(a_text.len(), 2 * n);
    assert!(text[start..].lines().nth(2 * n + 1).unwrap().starts_with("B ("), "A ends where B begins");
    let (k, d) = (1000.0, 5.0);
    for i in 2..n {
        let row = at(&format!("m[{i}].v"));
        let mut expected = vec![0.0; 2 * n];
        for (j, c) in [(i - 1, 1.0), (i, -2.0), (i + 1, 1.0)] {
            expected[at(&format!("m[{j}].s"))] = c * k;
            expected[at(&format!("m[{j}].v"))] = c * d;
        }
        for (col, x) in expected.iter().enumerate() {
            let (t, j) = (a_text[row][col], a_json[row][col]);
            assert!((j - x).abs() < 1e-9 * k, "A[{row}][{col}] = {j} against {x}");
            assert!((t - x).abs() <= 1e-6 * x.abs(), "text A[{row}][{col}] = {t} against {x}");
        }
    }
}

/// The command line's JSON is written from typed views, keys in the order
/// docs/language.md lists them (`run --out F.json`, `linearize`, `modes`,
/// `freqresp --json`; a mode's keys too), not in alphabetical order.
#[test]
fn json_outputs_keep_the_documented_key_order() {
    let scratch = tempfile::tempdir().expect("temp dir");
    let dir = scratch.path().to_path_buf();
    let out = dir.join("r.json");
    let smd = "examples/spring_mass_damper.vib";
    let (code, _, err) = vibc(&["run", smd, "--out", out.to_str().unwrap(), "--no-plot", "--stop-time", "0.1"]);
    assert_eq!(code, 0, "{err}");
    let results = std::fs::read_to_string(&out).unwrap();
    assert_eq!(top_level_keys(&results), ["model", "time", "variables", "stats"]);
    let stats = &results[results.find("\"stats\"").unwrap()..];
    let stat_keys: Vec<&str> = ["steps", "residual_evals", "jacobian_evals", "events", "wall_time_s"]
        .into_iter()
        .filter(|k| stats.contains(&format!("\"{k}\"")))
        .collect();
    assert_eq!(stat_keys.len(), 5, "{stats}");
    let (_, lin, err) = vibc(&["linearize", smd, "--input", "force.f", "--output", "mass.s", "--json"]);
    let expected = ["states", "inputs", "outputs", "time", "operating_point", "A", "B", "C", "D", "shift"];
    assert_eq!(top_level_keys(&lin), expected, "{err}");
    let (_, modes, err) = vibc(&["modes", smd, "--json"]);
    assert_eq!(top_level_keys(&modes), ["states", "time", "operating_point", "method", "near", "modes"], "{err}");
    let mode_keys: Vec<usize> = ["omega_n", "freq_hz", "omega_d", "zeta", "kind", "eigenvalue", "shape"]
        .iter()
        .map(|k| modes.find(&format!("\"{k}\":")).unwrap_or_else(|| panic!("{k} in {modes}")))
        .collect();
    assert!(mode_keys.windows(2).all(|w| w[0] < w[1]), "a mode's keys in the documented order: {modes}");
    let (_, g, err) = vibc(&["freqresp", smd, "--input", "force.f", "--output", "mass.s", "--points", "5", "--json"]);
    let expected = ["input", "output", "omega", "magnitude", "phase", "peaks", "operating_point"];
    assert_eq!(top_level_keys(&g), expected, "{err}");
    // The operating point's own keys, and those of a held input.
    let point = &g[g.find("\"operating_point\"").unwrap()..];
    let in_order = |text: &str, keys: &[&str]| {
        let at: Vec<usize> =
            keys.iter().map(|k| text.find(&format!("\"{k}\":")).unwrap_or_else(|| panic!("{k} in {text}"))).collect();
        at.windows(2).all(|w| w[0] < w[1])
    };
    assert!(in_order(point, &["at", "time", "inputs", "states", "moved", "warnings"]), "{point}");
    assert!(in_order(point, &["name", "value", "source", "driver", "frozen", "analysed"]), "{point}");
    // A sweep's table, and its rows.
    let table = dir.join("sweep.json");
    let (code, _, err) = vibc(&[
        "sweep",
        smd,
        "--param",
        "springDamper.c=900,1100",
        "--metric",
        "max(mass.s)",
        "--stop-time",
        "0.2",
        "--out",
        table.to_str().unwrap(),
        "--plot",
        dir.join("sweep.svg").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let table = std::fs::read_to_string(&table).unwrap();
    assert_eq!(top_level_keys(&table), ["model", "parameters", "metrics", "rows"]);
    let rows = &table[table.find("\"rows\"").unwrap()..];
    assert!(in_order(rows, &["parameters", "metrics", "error"]), "{rows}");
    // The compiler's JSON: the flat model (a variable's keys too) and the reduced system.
    let (_, flat, err) = vibc(&["flatten", smd, "--json"]);
    let expected = ["model", "doc", "summary", "variables", "equations", "initial_equations", "asserts", "experiment"];
    assert_eq!(top_level_keys(&flat), expected, "{err}");
    let variable = &flat[flat.find("\"variables\"").unwrap()..];
    let keys = ["name", "type", "variability", "causality", "flow", "input", "protected", "fixed", "stateSelect"];
    assert!(in_order(variable, &keys), "{variable}");
    let (_, reduced, err) = vibc(&["flatten", smd, "--stage", "reduced", "--json"]);
    let expected = [
        "model",
        "index",
        "states",
        "algebraic",
        "dummy_derivatives",
        "equations",
        "blocks",
        "jacobian_nonzeros",
        "observed",
        "outputs",
        "initialization",
    ];
    assert_eq!(top_level_keys(&reduced), expected, "{err}");
}

#[test]
fn linearize_modes_and_freqresp() {
    let scratch = tempfile::tempdir().expect("temp dir");
    let dir = scratch.path().to_path_buf();
    // Example 1: A = [[0, 1], [−k/m, −c/m]] with k = 1000, c = 100, m = 10.
    let (code, out, err) =
        vibc(&["linearize", "examples/spring_mass_damper.vib", "--input", "force.f", "--output", "mass.s", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(v["states"], serde_json::json!(["mass.s", "mass.v"]));
    let matrix = |k: &str| -> Vec<Vec<f64>> { serde_json::from_value(v[k].clone()).expect("a matrix") };
    let near = |a: Vec<Vec<f64>>, b: &[&[f64]]| {
        a.len() == b.len()
            && a.iter().zip(b).all(|(x, y)| {
                x.len() == y.len() && x.iter().zip(*y).all(|(p, q)| (p - q).abs() <= 1e-12 * (1.0 + q.abs()))
            })
    };
    assert!(near(matrix("A"), &[&[0.0, 1.0], &[-100.0, -10.0]]), "{}", v["A"]);
    assert!(near(matrix("B"), &[&[0.0], &[0.1]]), "{}", v["B"]);
    assert!(near(matrix("C"), &[&[1.0, 0.0]]) && near(matrix("D"), &[&[0.0]]));
    // ω_n = √(k/m) = 10 rad/s, ζ = c/(2√(km)) = 0.5.
    let (code, out, err) = vibc(&[
        "modes",
        "examples/spring_mass_damper.vib",
        "--json",
        "--plot",
        dir.join("modes.svg").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let m = &v["modes"][0];
    assert!(
        (m["omega_n"].as_f64().unwrap() - 10.0).abs() < 1e-9 && (m["zeta"].as_f64().unwrap() - 0.5).abs() < 1e-9,
        "{m}"
    );
    assert!((m["freq_hz"].as_f64().unwrap() - 10.0 / (2.0 * std::f64::consts::PI)).abs() < 1e-9);
    assert_eq!(m["shape"]["mass.s"], 1.0);
    assert!(std::fs::read_to_string(dir.join("modes.svg")).unwrap().contains("ζ = 0.5000"));
    // A chain of 100 unit masses and springs k = 1000 (200 states: the
    // sparse iteration): ω_j = 2√k sin((2j − 1)π/(2(2N + 1))), fixed–free.
    let (code, out, err) =
        vibc(&["modes", "examples/mass_chain.vib", "--set", "N=100", "--set", "damping=0", "--count", "3", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!((v["states"].as_u64(), v["method"].as_str()), (Some(200), Some("shift-invert Arnoldi")));
    let found = v["modes"].as_array().expect("modes");
    assert_eq!(found.len(), 3);
    for (j, m) in found.iter().enumerate() {
        let w = 2.0 * 1000f64.sqrt() * ((2 * j + 1) as f64 * std::f64::consts::PI / 402.0).sin();
        assert!((m["omega_n"].as_f64().unwrap() - w).abs() < 1e-8 * w, "mode {}: {m} against {w}", j + 1);
        assert_eq!(m["zeta"].as_f64(), Some(0.0), "undamped");
    }
    // The two nearest 30 rad/s, by the same closed form.
    let (code, out, err) = vibc(&[
        "modes",
        "examples/mass_chain.vib",
        "--set",
        "N=100",
        "--set",
        "damping=0",
        "--near",
        "30",
        "--count",
        "2",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let omega = |j: usize| 2.0 * 1000f64.sqrt() * ((2 * j - 1) as f64 * std::f64::consts::PI / 402.0).sin();
    let mut nearest: Vec<f64> = (1..=100).map(omega).collect();
    nearest.sort_by(|a, b| (a - 30.0).abs().total_cmp(&(b - 30.0).abs()));
    nearest.truncate(2);
    nearest.sort_by(f64::total_cmp);
    let found = v["modes"].as_array().expect("modes");
    assert_eq!(found.len(), 2);
    for (m, w) in found.iter().zip(&nearest) {
        assert!((m["omega_n"].as_f64().unwrap() - w).abs() < 1e-8 * w, "{m} against {w}");
    }
    let (code, out, err) = vibc(&["modes", "examples/mass_chain.vib", "--set", "N=100", "--count", "2"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.starts_with("the 2 lowest modes of 200 states (shift-invert Arnoldi"), "{out}");
    assert!(
        out.contains("m[12].s") && !out.contains("m[13].s") && out.contains("… (88 more; --json gives them all)"),
        "{out}"
    );
    // The peak of 1/(k − mω² + jcω) at ω_n √(1 − 2ζ²), |G| = 1/(2ζk√(1 − ζ²)).
    let csv = dir.join("fr.csv");
    let (code, out, err) = vibc(&[
        "freqresp",
        "examples/spring_mass_damper.vib",
        "--input",
        "force.f",
        "--output",
        "mass.s",
        "--from",
        "1",
        "--to",
        "100",
        "--points",
        "300",
        "--out",
        csv.to_str().unwrap(),
        "--plot",
        dir.join("bode.png").to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let peak = &v["peaks"][0];
    assert!((peak["omega"].as_f64().unwrap() - 10.0 * 0.5f64.sqrt()).abs() < 1e-9, "{peak}");
    assert!((peak["magnitude"].as_f64().unwrap() - 1.0 / (1000.0 * 0.75f64.sqrt())).abs() < 1e-12);
    assert_eq!(v["omega"].as_array().unwrap().len(), 300);
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().next(), Some("omega,magnitude,phase"));
    assert_eq!(text.lines().count(), 301);
    assert_eq!(&std::fs::read(dir.join("bode.png")).unwrap()[..4], b"\x89PNG");
    // Bad requests: exit 1 with a reason, or 2 for the command line.
    let (code, _, err) = vibc(&["linearize", "examples/spring_mass_damper.vib", "--input", "mass.s"]);
    assert_eq!(code, 1);
    assert!(err.contains("neither an input nor a parameter"), "{err}");
    let (code, _, err) =
        vibc(&["freqresp", "examples/spring_mass_damper.vib", "--input", "force.f", "--output", "mass.q"]);
    assert_eq!(code, 1);
    assert!(err.contains("did you mean `mass.s`"), "{err}");
    let (code, _, err) = vibc(&["modes", "examples/spring_mass_damper.vib", "--at", "later"]);
    assert_eq!(code, 2);
    assert!(err.contains("`later` is not `start`, `steady` or a time"), "{err}");
    let (code, _, _) = vibc(&[
        "freqresp",
        "examples/spring_mass_damper.vib",
        "--input",
        "force.f",
        "--output",
        "mass.s",
        "--from",
        "5",
        "--to",
        "1",
    ]);
    assert_eq!(code, 2);
}

/// The operating point is shown on every linearization command. The seed's
/// pendulum is driven by 10·cos(4πt): `--at steady` holds the cut moment at
/// its driver's value at t = 0, 10 N·m, about a deflected equilibrium, and
/// says so (W0501, in text and JSON); `--input-value moment.tau=0` gives the
/// undeflected one, whose resonance is at ω_n √(1 − 2ζ²) of the
/// small-angle closed form I θ'' + d a² θ' + (m g L + c a²) θ = M (point
/// mass m = 2 kg at L = 0.5 m, spring-damper c = d = 20 at a = 0.25 m).
#[test]
fn linearization_commands_show_the_operating_point() {
    let (m, g, l, a, k, d) = (2.0f64, 9.81f64, 0.5f64, 0.25f64, 20.0f64, 20.0f64);
    let (inertia, stiffness, damping) = (m * l * l, m * g * l + k * a * a, d * a * a);
    let wn = (stiffness / inertia).sqrt();
    let zeta = damping / (2.0 * (stiffness * inertia).sqrt());
    let freqresp = [
        "freqresp",
        "examples/spring_pendulum.vib",
        "--input",
        "moment.tau",
        "--output",
        "revolute.phi",
        "--at",
        "steady",
        "--from",
        "1",
        "--to",
        "10",
    ];
    let (code, out, err) = vibc(&freqresp);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning[W0501]: the input `moment.tau` is driven by `source.y`, which varies with time: it is held at its value at t = 0, 10"), "{err}");
    assert!(err.contains("--input-value moment.tau=V"), "{err}");
    assert!(
        out.contains("operating point: t = 0, an equilibrium")
            && out.contains("input moment.tau = 10 (`source.y` at t = 0, which varies with time: frozen there)"),
        "{out}"
    );
    assert!(out.contains("moved revolute.phi = "), "{out}");
    let (code, out, err) = vibc(&[&freqresp[..], &["--json"]].concat());
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning[W0501]"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let point = &v["operating_point"];
    assert_eq!((point["at"].as_str(), point["time"].as_f64()), (Some("steady"), Some(0.0)), "{point}");
    assert_eq!(point["inputs"][0]["name"], "moment.tau");
    assert!((point["inputs"][0]["value"].as_f64().unwrap() - 10.0).abs() < 1e-9, "{point}");
    assert_eq!(
        (
            point["inputs"][0]["source"].as_str(),
            point["inputs"][0]["driver"].as_str(),
            point["inputs"][0]["frozen"].as_bool()
        ),
        (Some("driver"), Some("source.y"), Some(true))
    );
    assert_eq!(point["warnings"][0]["code"], "W0501");
    let deflected = point["moved"]["revolute.phi"]["value"].as_f64().expect("the angle moved");
    assert!(deflected > 0.1 && point["moved"]["revolute.phi"]["start"].as_f64() == Some(0.175), "{point}");
    let frozen_peak = v["peaks"][0]["omega"].as_f64().unwrap();
    // Held at zero by choice: no warning, hanging straight down, the closed form's resonance.
    let (code, out, err) = vibc(&[&freqresp[..], &["--input-value", "moment.tau=0", "--json"]].concat());
    assert_eq!(code, 0, "{err}");
    assert!(!err.contains("W0501"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let point = &v["operating_point"];
    assert_eq!(
        (point["inputs"][0]["source"].as_str(), point["inputs"][0]["value"].as_f64()),
        (Some("chosen"), Some(0.0)),
        "{point}"
    );
    assert!(point["states"]["revolute.phi"].as_f64().unwrap().abs() < 1e-12, "{point}");
    let peak = v["peaks"][0]["omega"].as_f64().unwrap();
    assert!(
        (peak - wn * (1.0 - 2.0 * zeta * zeta).sqrt()).abs() < 1e-6,
        "{peak} against {}",
        wn * (1.0 - 2.0 * zeta * zeta).sqrt()
    );
    assert!((frozen_peak - peak).abs() > 0.5, "the frozen drive moved the resonance: {frozen_peak} against {peak}");
    // `modes` freezes the drive inside the model; --input-value cuts it and holds it.
    let (code, out, err) = vibc(&["modes", "examples/spring_pendulum.vib", "--at", "steady"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning[W0501]: `moment.tau` is driven by `source.y`"), "{err}");
    assert!(out.contains("held  moment.tau = 10 (`source.y` at t = 0, which varies with time: frozen there)"), "{out}");
    let (code, out, err) =
        vibc(&["modes", "examples/spring_pendulum.vib", "--at", "steady", "--input-value", "moment.tau=0", "--json"]);
    assert_eq!(code, 0, "{err}");
    assert!(!err.contains("W0501"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let mode = &v["modes"][0];
    assert!(
        (mode["omega_n"].as_f64().unwrap() - wn).abs() < 1e-9 * wn
            && (mode["zeta"].as_f64().unwrap() - zeta).abs() < 1e-9,
        "{mode}"
    );
    assert_eq!(v["operating_point"]["inputs"][0]["analysed"], false);
    // `linearize` shows it too, in text and JSON.
    let (code, out, err) = vibc(&[
        "linearize",
        "examples/spring_pendulum.vib",
        "--input",
        "moment.tau",
        "--output",
        "revolute.phi",
        "--at",
        "steady",
        "--input-value",
        "moment.tau=0",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("input moment.tau = 0 (chosen by --input-value)"), "{out}");
    let (code, out, err) = vibc(&[
        "linearize",
        "examples/spring_pendulum.vib",
        "--input",
        "moment.tau",
        "--output",
        "revolute.phi",
        "--at",
        "steady",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning[W0501]"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(v["operating_point"]["inputs"][0]["frozen"], true);
    // A value that is not NAME=NUMBER is a usage error.
    let (code, _, err) = vibc(&["modes", "examples/spring_pendulum.vib", "--input-value", "moment.tau"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("is not NAME=VALUE"), "{err}");
}

/// A base moved through a spring-damper (the damper sees der(y)):
/// `linearize` gives a state-space model of the shifted states
/// x̃ = x − M₁ y whose response is the transmissibility
/// (k + jcω)/(k − mω² + jcω), here with k = 100, c = 2, m = 1 from r = 0.1
/// to 10 (dropping der(y) made it k/(k − mω² + jcω), 55 % low at r = 10
/// with ζ = 0.1); the acceleration, which
/// depends on der(y) itself, has no state-space form (exit 1, with why),
/// and `freqresp` gives its response −ω² X/Y.
#[test]
fn base_excitation_linearizes_with_the_input_derivative() {
    let scratch = tempfile::tempdir().expect("temp dir");
    let dir = scratch.path().to_path_buf();
    let file = dir.join("base.vib");
    std::fs::write(
        &file,
        r#"model Base
  import Translational.*;
  Position base;
  SpringDamper mount(c = 100, d = 2);
  Mass mass(m = 1, s(start = 0, fixed = true), v(start = 0, fixed = true));
  Blocks.SineSource road(amplitude = 0.01, f = 1);
equation
  connect(road.y, base.s_ref);
  connect(base.flange, mount.flange_a);
  connect(mount.flange_b, mass.flange_a);
end Base;
"#,
    )
    .unwrap();
    let path = file.to_str().unwrap();
    let (code, out, err) = vibc(&["linearize", path, "--input", "base.s_ref", "--output", "mass.s", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let matrix = |m: &serde_json::Value| -> Vec<Vec<f64>> { serde_json::from_value(m.clone()).expect("a matrix") };
    let (a, b, c, d) = (matrix(&v["A"]), matrix(&v["B"]), matrix(&v["C"]), matrix(&v["D"]));
    assert_eq!(matrix(&v["shift"][0]), [[0.0], [2.0]], "M₁ = [0, c/m]");
    // G(jω) = C (jωI − A)⁻¹ B + D, by hand for 2 × 2.
    let (k, cd, m) = (100.0f64, 2.0f64, 1.0f64);
    for r in [0.1f64, 1.0, 3.0, 10.0] {
        let w = r * (k / m).sqrt();
        // (jωI − A) x = B, a complex 2 × 2 solve by Cramer's rule ((re, im) pairs).
        let (m00, m01, m10, m11) = ((-a[0][0], w), (-a[0][1], 0.0), (-a[1][0], 0.0), (-a[1][1], w));
        let mul = |x: (f64, f64), y: (f64, f64)| (x.0 * y.0 - x.1 * y.1, x.0 * y.1 + x.1 * y.0);
        let sub = |x: (f64, f64), y: (f64, f64)| (x.0 - y.0, x.1 - y.1);
        let div = |x: (f64, f64), y: (f64, f64)| {
            let n = y.0 * y.0 + y.1 * y.1;
            ((x.0 * y.0 + x.1 * y.1) / n, (x.1 * y.0 - x.0 * y.1) / n)
        };
        let det = sub(mul(m00, m11), mul(m01, m10));
        let x0 = div(sub(mul(m11, (b[0][0], 0.0)), mul(m01, (b[1][0], 0.0))), det);
        let x1 = div(sub(mul(m00, (b[1][0], 0.0)), mul(m10, (b[0][0], 0.0))), det);
        let g = (c[0][0] * x0.0 + c[0][1] * x1.0 + d[0][0], c[0][0] * x0.1 + c[0][1] * x1.1);
        let exact = div((k, cd * w), (k - m * w * w, cd * w));
        let size = (exact.0 * exact.0 + exact.1 * exact.1).sqrt();
        assert!(
            ((g.0 - exact.0).powi(2) + (g.1 - exact.1).powi(2)).sqrt() < 1e-9 * size,
            "r = {r}: {g:?} against {exact:?}"
        );
    }
    let (code, _, err) = vibc(&["linearize", path, "--input", "base.s_ref", "--output", "mass.a"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("`mass.a` depends directly on the 1st derivative of the input `base.s_ref`")
            && err.contains("no state-space form"),
        "{err}"
    );
    let (code, out, err) = vibc(&[
        "freqresp",
        path,
        "--input",
        "base.s_ref",
        "--output",
        "mass.a",
        "--from",
        "30",
        "--to",
        "30.000001",
        "--points",
        "2",
        "--linear",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let w = 30.0f64;
    let exact = w * w * ((k * k + (cd * w).powi(2)) / ((k - m * w * w).powi(2) + (cd * w).powi(2))).sqrt();
    assert!(
        (v["magnitude"][0].as_f64().unwrap() - exact).abs() < 1e-9 * exact,
        "{} against {exact}",
        v["magnitude"][0]
    );
}

/// `vibc sweep` over the drive frequency of the seed's Example 1: the
/// steady-state amplitude against the closed form
/// X = F0/√((k − mω²)² + (cω)²), derived here (x = X cos(ωt − θ) in
/// m x'' + c x' + k x = F0 cos ωt); and an unknown variable in a metric.
#[test]
fn sweep_example1_amplitude_and_errors() {
    let scratch = tempfile::tempdir().expect("temp dir");
    let dir = scratch.path().to_path_buf();
    let csv = dir.join("sweep.csv");
    let svg = dir.join("sweep.svg");
    let (code, out, err) = vibc(&[
        "sweep",
        "examples/spring_mass_damper.vib",
        "--param",
        "source.f=0.5:2.5:3",
        "--metric",
        "amplitude(mass.s, 3)",
        "--metric",
        "final(time)",
        "--tol",
        "1e-8",
        "--threads",
        "2",
        "--out",
        csv.to_str().expect("utf-8 path"),
        "--plot",
        svg.to_str().expect("utf-8 path"),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("3 runs"), "{out}");
    let text = std::fs::read_to_string(&csv).expect("the table is written");
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "source.f,\"amplitude(mass.s, 3)\",final(time),error");
    assert_eq!(lines.len(), 4, "{text}");
    let (m, c, k, f0) = (10.0f64, 100.0f64, 1000.0f64, 100.0f64);
    for (line, f) in lines[1..].iter().zip([0.5f64, 1.5, 2.5]) {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), 4, "{line}");
        assert_eq!(fields[0].parse::<f64>().unwrap(), f);
        let w = 2.0 * std::f64::consts::PI * f;
        let x = f0 / ((k - m * w * w).powi(2) + (c * w).powi(2)).sqrt();
        let got: f64 = fields[1].parse().unwrap();
        assert!((got - x).abs() < 1e-5 * x, "f = {f} Hz: amplitude {got}, closed form {x}");
        assert_eq!(fields[2].parse::<f64>().unwrap(), 10.0, "the run ends at the StopTime");
        assert_eq!(fields[3], "", "no error");
    }
    assert!(std::fs::read_to_string(&svg).expect("the plot is drawn").contains("<svg"));

    // The same as JSON, with a second parameter (a line per value in the plot).
    let json = dir.join("sweep.json");
    let sweep_json = |args: &[&str]| -> serde_json::Value {
        let mut all = vec!["sweep"];
        all.extend(args);
        all.extend(["--out", json.to_str().expect("utf-8 path"), "--plot", svg.to_str().expect("utf-8 path")]);
        let (code, out, err) = vibc(&all);
        assert_eq!(code, 0, "{out}{err}");
        serde_json::from_str(&std::fs::read_to_string(&json).expect("written")).expect("JSON")
    };
    let v = sweep_json(&[
        "examples/spring_mass_damper.vib",
        "--param",
        "source.f=0.5,2.5",
        "--param",
        "springDamper.d=100,200",
        "--metric",
        "amplitude(mass.s, 3)",
    ]);
    assert_eq!(v["model"], "SpringMassDamper");
    assert_eq!(v["parameters"], serde_json::json!(["source.f", "springDamper.d"]));
    assert_eq!(v["metrics"], serde_json::json!(["amplitude(mass.s, 3)"]));
    let rows = v["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 4);
    for (row, (f, d)) in rows.iter().zip([(0.5f64, 100.0f64), (0.5, 200.0), (2.5, 100.0), (2.5, 200.0)]) {
        assert_eq!(row["parameters"], serde_json::json!([f, d]));
        assert!(row["error"].is_null());
        let w = 2.0 * std::f64::consts::PI * f;
        let x = f0 / ((k - m * w * w).powi(2) + (d * w).powi(2)).sqrt();
        let got = row["metrics"][0].as_f64().expect("a number");
        assert!((got - x).abs() < 1e-4 * x, "f = {f} Hz, d = {d}: {got} against {x}");
    }

    // Start values are swept too: x(0.3) from x(0) = −0.02 and 0.03.
    let v = sweep_json(&[
        "examples/spring_mass_damper.vib",
        "--param",
        "mass.s.start=-0.02,0.03",
        "--metric",
        "final(mass.s)",
        "--stop-time",
        "0.3",
        "--tol",
        "1e-9",
    ]);
    for (row, x0) in v["rows"].as_array().expect("rows").iter().zip([-0.02, 0.03]) {
        let exact = example1(1000.0, x0, 0.01)(0.3);
        let got = row["metrics"][0].as_f64().expect("a number");
        assert!((got - exact).abs() < 1e-6, "x0 = {x0}: x(0.3) = {got}, closed form {exact}");
    }
    let (code, _, err) = vibc(&[
        "sweep",
        "examples/spring_mass_damper.vib",
        "--param",
        "springDamper.c.start=1,2",
        "--metric",
        "max(mass.s)",
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("the start value of `springDamper.c`: a parameter or constant"), "{err}");

    // A structural parameter, the number of masses, compiled again per
    // value: heavily damped, the chain settles to its static deflection,
    // the end N·F/k (F = 10 N, k = 1000 N/m).
    let v = sweep_json(&[
        "examples/mass_chain.vib",
        "--set",
        "damping=200",
        "--param",
        "N=1,2,4",
        "--metric",
        "final(pull.flange.s)",
        "--tol",
        "1e-8",
    ]);
    for (row, n) in v["rows"].as_array().expect("rows").iter().zip([1.0, 2.0, 4.0]) {
        let got = row["metrics"][0].as_f64().expect("a number");
        assert!((got - n * 0.01).abs() < 1e-6, "N = {n}: the end at {got}, statics {}", n * 0.01);
    }
    let (code, _, err) =
        vibc(&["sweep", "examples/mass_chain.vib", "--set", "N=3", "--param", "N=1,2", "--metric", "max(m[1].s)"]);
    assert_eq!(code, 1);
    assert!(err.contains("--param N: the parameter is also set (--set)"), "{err}");

    // An unknown variable: exit 1 before any run, with a suggestion.
    let (code, _, err) =
        vibc(&["sweep", "examples/spring_mass_damper.vib", "--param", "source.f=1,2", "--metric", "max(mass.z)"]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("--metric `max(mass.z)`")
            && err.contains("no variable `mass.z`")
            && err.contains("did you mean `mass.s`"),
        "{err}"
    );
    // A malformed metric is a command-line error.
    let (code, _, err) =
        vibc(&["sweep", "examples/spring_mass_damper.vib", "--param", "source.f=1,2", "--metric", "max(mass.s"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("expected `)`"), "{err}");
}

/// (time, value) rows of a two-column CSV with a header (FMPy's output).
fn time_series(csv: &Path) -> Vec<(f64, f64)> {
    table(csv).1.into_iter().map(|r| (r[0], r[1])).collect()
}

/// The header and every row of a CSV file (booleans as 0 and 1).
fn table(csv: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(csv).expect("results");
    // Names with commas (`"m.T[1,2]"`) are quoted.
    let mut header = Vec::new();
    let (mut field, mut quoted) = (String::new(), false);
    for ch in text.lines().next().unwrap_or("").chars() {
        match ch {
            '"' => quoted = !quoted,
            ',' if !quoted => header.push(std::mem::take(&mut field).trim().to_string()),
            c => field.push(c),
        }
    }
    header.push(field.trim().to_string());
    let number = |v: &str| match v.trim().trim_matches('"') {
        "True" | "true" => 1.0,
        "False" | "false" => 0.0,
        v => v.parse::<f64>().unwrap_or_else(|_| panic!("a number: {v}")),
    };
    (header, text.lines().skip(1).map(|l| l.split(',').map(number).collect()).collect())
}

/// The seed's Example 1 with stiffness k from x(0) = x0, x'(0) = v0: the
/// closed form of vib-testkit.
fn example1(k: f64, x0: f64, v0: f64) -> impl Fn(f64) -> f64 {
    use vib_testkit::{SingleDof, EXAMPLE1, EXAMPLE1_F0, EXAMPLE1_OMEGA};
    SingleDof { k, ..EXAMPLE1 }.harmonic_response(EXAMPLE1_F0, EXAMPLE1_OMEGA, x0, v0)
}

/// The default build (`cargo build` with no package chosen, as `make run`
/// does in release) puts libvib_fmu.so and libvib.so next to vibc, which is
/// where `vibc export-fmu` looks for the FMU library, and the FMU it writes
/// holds that very library. The build is asked for the library and test
/// targets of the default packages: the package selection is what is under
/// test, and with the test targets the features are those of `cargo test
/// --workspace`, so nothing is built again; cargo lists every artifact,
/// fresh or not.
#[test]
fn the_default_build_puts_the_fmu_library_next_to_vibc() {
    let vibc_dir =
        Path::new(env!("CARGO_BIN_EXE_vibc")).parent().expect("target/<profile>").canonicalize().expect("exists");
    let mut cargo = Command::new(env!("CARGO"));
    cargo.args(["build", "--quiet", "--message-format=json", "--lib", "--tests"]).current_dir(root());
    if vibc_dir.ends_with("release") {
        cargo.arg("--release");
    }
    let out = cargo.output().expect("cargo");
    assert!(out.status.success(), "the default build failed: {}", String::from_utf8_lossy(&out.stderr));
    let built: Vec<PathBuf> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|m| m["reason"] == "compiler-artifact")
        .flat_map(|m| m["filenames"].as_array().cloned().unwrap_or_default())
        .filter_map(|f| f.as_str().and_then(|f| Path::new(f).canonicalize().ok()))
        .collect();
    for library in ["libvib_fmu.so", "libvib.so"] {
        assert!(
            built.contains(&vibc_dir.join(library)),
            "the default build does not put {library} in {}: {built:?}",
            vibc_dir.display()
        );
    }
    let scratch = tempfile::tempdir().expect("temp dir");
    let dir = scratch.path().to_path_buf();
    let fmu = dir.join("SpringMassDamper.fmu");
    let (code, out, err) = vibc(&["export-fmu", "examples/spring_mass_damper.vib", "-o", fmu.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}");
    let mut zip = zip::ZipArchive::new(std::fs::File::open(&fmu).expect("the FMU")).expect("a zip");
    let mut inside = Vec::new();
    std::io::Read::read_to_end(
        &mut zip.by_name("binaries/linux64/SpringMassDamper.so").expect("the FMU's library"),
        &mut inside,
    )
    .expect("read");
    assert!(
        inside == std::fs::read(vibc_dir.join("libvib_fmu.so")).expect("libvib_fmu.so"),
        "the FMU holds the library next to vibc"
    );
}

/// A malformed `--metric` is E0311, rendered with the metric's text and a
/// caret under the offending token (the compiler's parser gives the span):
/// here the `;` at column 11, and the end of an unclosed call.
#[test]
fn sweep_metric_errors_point_at_the_token() {
    let (code, _, err) =
        vibc(&["sweep", "examples/spring_mass_damper.vib", "--param", "source.f=1,2", "--metric", "max(mass.s; 2)"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("error[E0311]: --metric `max(mass.s; 2)`: unexpected `;`"), "{err}");
    assert!(err.contains("--metric:1:11"), "{err}");
    assert!(err.contains("1 │ max(mass.s; 2)\n  │           ^ here"), "{err}");
    let (code, _, err) = vibc(&[
        "sweep",
        "examples/spring_mass_damper.vib",
        "--param",
        "source.f=1,2",
        "--metric",
        "max(mass.s)",
        "--metric",
        "amplitude(abs(mass.s)",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--metric:1:22"), "the second metric's own pseudo-file, at its end: {err}");
    assert!(err.contains("expected `)` or `, T`"), "{err}");
}

/// `--set` reaches elements of matrices and of arrays: with M = [2 1; 1 3]
/// and x(0) = {1, 2}, x(1) = exp(−M) x(0), computed here from M's
/// eigen-decomposition (λ = (5 ± √5)/2).
#[test]
fn set_reaches_matrix_elements() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("m.csv");
    let (code, _, err) = vibc(&[
        "run",
        "tests/models/matrix_ode.vib",
        "--set",
        "M[1,2]=1",
        "--set",
        "x[2].start=2",
        "--no-plot",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&out).expect("csv");
    let last: Vec<f64> = text.lines().last().expect("rows").split(',').map(|x| x.parse().expect("number")).collect();
    let (l1, l2) = ((5.0 + 5f64.sqrt()) / 2.0, (5.0 - 5f64.sqrt()) / 2.0);
    // Eigenvectors of [2 1; 1 3]: (1, λ − 2), normalised.
    let v = |l: f64| {
        let n = (1.0 + (l - 2.0) * (l - 2.0)).sqrt();
        (1.0 / n, (l - 2.0) / n)
    };
    let (v1, v2) = (v(l1), v(l2));
    let (c1, c2) = (v1.0 + 2.0 * v1.1, v2.0 + 2.0 * v2.1);
    let exact = [c1 * (-l1).exp() * v1.0 + c2 * (-l2).exp() * v2.0, c1 * (-l1).exp() * v1.1 + c2 * (-l2).exp() * v2.1];
    assert!((last[1] - exact[0]).abs() < 1e-5 && (last[2] - exact[1]).abs() < 1e-5, "{last:?} vs {exact:?}");
}
