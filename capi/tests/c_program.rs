//! The C example (`examples/c/simulate.c`) compiled with the system C
//! compiler against `libvib.so` and run: its numbers against the closed
//! form of the seed's Example 1 with k = 2000 (from the model's initial
//! values and from others set through the API), and its error reports;
//! every function of the header compiled through it and called
//! (`c_program/every_function.c`); and the header itself checked against
//! what cbindgen generates (`c_program/header.rs`).

use std::path::PathBuf;
use std::process::Command;

#[path = "c_program/header.rs"]
mod header;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// target/<profile>/, where cargo put libvib.so next to the test's deps/.
fn library_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    exe.parent().and_then(|d| d.parent()).expect("target/<profile>").to_path_buf()
}

/// The seed's Example 1 with stiffness k from x(0) = x0, x'(0) = v0:
/// vib-testkit's closed form.
fn closed_form(k: f64, x0: f64, v0: f64) -> impl Fn(f64) -> f64 {
    use vib_testkit::{SingleDof, EXAMPLE1, EXAMPLE1_F0, EXAMPLE1_OMEGA};
    SingleDof { k, ..EXAMPLE1 }.harmonic_response(EXAMPLE1_F0, EXAMPLE1_OMEGA, x0, v0)
}

/// Builds `libvib.so` of this profile: `cargo test` builds the crate as an
/// rlib for the tests, not its cdylib. With the same selection of targets
/// as `cargo test --workspace` (libraries and tests, so the same features),
/// everything is already built and only the library is linked.
fn build_library(lib: &std::path::Path) {
    let mut cargo = Command::new(env!("CARGO"));
    cargo.args(["build", "--quiet", "--workspace", "--lib", "--tests"]).current_dir(root());
    if lib.ends_with("release") {
        cargo.arg("--release");
    }
    let status = cargo.status().expect("cargo");
    assert!(status.success(), "cargo build -p vib-capi failed");
}

/// Compiles and links the C program `source` against the header and
/// `libvib.so` in `lib`, warnings as errors.
fn compile(source: &std::path::Path, lib: &std::path::Path, exe: &std::path::Path) {
    let status = Command::new(std::env::var("CC").unwrap_or_else(|_| "cc".into()))
        .arg(source)
        .arg("-Wall")
        .arg("-Werror")
        .arg(format!("-I{}", root().join("capi/include").display()))
        .arg(format!("-L{}", lib.display()))
        .arg("-lvib")
        .arg(format!("-Wl,-rpath,{}", lib.display()))
        .arg("-o")
        .arg(exe)
        .status()
        .expect("a C compiler");
    assert!(status.success(), "cc failed on {}", source.display());
}

/// The `vib_…` functions a C source names (declares or calls): every
/// such identifier followed by `(`, outside comments.
fn functions_named(source: &str) -> std::collections::BTreeSet<String> {
    let code = vib_testkit::c_source::without_comments(source);
    let mut names = std::collections::BTreeSet::new();
    for (i, _) in code.match_indices("vib_") {
        if i > 0 && code[..i].ends_with(|c: char| c.is_alphanumeric() || c == '_') {
            continue;
        }
        let name: String = code[i..].chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        if code[i + name.len()..].trim_start().starts_with('(') {
            names.insert(name);
        }
    }
    names
}

/// `capi/tests/c_program/every_function.c` calls every function the
/// header declares, so each is compiled through the header and linked
/// against `libvib.so`; called with NULL handles, each returns its failure
/// value with the reason in `vib_last_error` ("the model handle is NULL",
/// …), and the free functions do nothing.
#[test]
fn every_function_compiles_through_the_header_and_refuses_null_handles() {
    let declared = functions_named(&std::fs::read_to_string(root().join("capi/include/vib.h")).expect("vib.h"));
    assert!(declared.len() > 30, "only {} functions found in vib.h: {declared:?}", declared.len());
    let source = root().join("capi/tests/c_program/every_function.c");
    let called = functions_named(&std::fs::read_to_string(&source).expect("every_function.c"));
    let missing: Vec<&String> = declared.difference(&called).collect();
    assert!(missing.is_empty(), "functions of vib.h that every_function.c does not call: {missing:?}");
    let lib = library_dir();
    build_library(&lib);
    let exe = std::env::temp_dir().join(format!("vib-c-every-function-{}", std::process::id()));
    compile(&source, &lib, &exe);
    let out = Command::new(&exe).output().expect("runs");
    std::fs::remove_file(&exe).ok();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let mut reported = std::collections::BTreeSet::new();
    for line in stdout.lines() {
        let mut fields = line.splitn(3, ' ');
        let (name, result, error) = (fields.next().unwrap(), fields.next().unwrap_or(""), fields.next().unwrap_or(""));
        reported.insert(name.to_string());
        let expected_error = if name.ends_with("_free") || name == "vib_last_error" {
            "-"
        } else if name == "vib_model_compile" || name == "vib_last_error_kind" {
            "the source is NULL"
        } else if name == "vib_model_from_json" {
            "the JSON is NULL"
        } else if name.starts_with("vib_session_") && name != "vib_session_start" {
            "the session handle is NULL"
        } else if name.starts_with("vib_results_") {
            "the results handle is NULL"
        } else {
            "the model handle is NULL"
        };
        assert_eq!(error, expected_error, "{line}");
        let expected_result = match name {
            "vib_last_error" => "pointer",
            // Called right after vib_model_compile(NULL, NULL).
            "vib_last_error_kind" => "VIB_ERROR_ARGUMENT",
            _ if name.ends_with("_free") => "void",
            _ => result,
        };
        assert_eq!(result, expected_result, "{line}");
        assert!(
            ["NULL", "VIB_ERROR", "0", "NaN", "-1", "void", "pointer", "VIB_ERROR_ARGUMENT"].contains(&result),
            "{line}"
        );
        assert!(result != "pointer" || name == "vib_last_error", "{line}: a handle or string for a NULL handle");
    }
    let unreported: Vec<&String> = declared.difference(&reported).collect();
    assert!(unreported.is_empty(), "not called: {unreported:?}\n{stdout}");
}

#[test]
fn the_c_example_compiles_runs_and_reports_errors() {
    let lib = library_dir();
    build_library(&lib);
    assert!(lib.join("libvib.so").exists(), "libvib.so in {}", lib.display());
    let exe = std::env::temp_dir().join(format!("vib-c-example-{}", std::process::id()));
    compile(&root().join("examples/c/simulate.c"), &lib, &exe);
    let out = Command::new(&exe).arg(root().join("examples/spring_mass_damper.vib")).output().expect("runs");
    std::fs::remove_file(&exe).ok();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("k 2000\n"), "{stdout}");
    // The parameters that can change at run time, listed by the library:
    // the stiffness, the mass and the drive among them.
    let parameters: Vec<&str> = stdout.lines().filter_map(|l| l.strip_prefix("parameter ")).collect();
    assert!(
        parameters.contains(&"springDamper.c")
            && parameters.contains(&"mass.m")
            && parameters.contains(&"source.amplitude"),
        "{parameters:?}"
    );
    let exact = closed_form(2000.0, 0.01, 0.01);
    let points = pairs(&stdout, "x ");
    assert_eq!(points.len(), 21, "t = 0, 0.5, …, 10");
    for (t, x) in points {
        assert!((x - exact(t)).abs() < 1e-6, "x({t}) = {x}, closed form {}", exact(t));
    }
    let steps = pairs(&stdout, "step ");
    assert_eq!(steps.iter().map(|s| s.0).collect::<Vec<_>>(), [2.0, 4.0, 6.0, 8.0, 10.0], "stepped 0.25 s at a time");
    for (t, x) in steps {
        assert!((x - exact(t)).abs() < 1e-6, "stepped x({t}) = {x}, closed form {}", exact(t));
    }
    assert!(stdout.contains("start -0.02\n"), "{stdout}");
    let restarted = closed_form(2000.0, -0.02, 0.5);
    let points = pairs(&stdout, "restarted ");
    assert_eq!(points.len(), 21);
    assert_eq!(points[0], (0.0, -0.02), "the initial value set");
    for (t, x) in points {
        assert!((x - restarted(t)).abs() < 1e-6, "restarted x({t}) = {x}, closed form {}", restarted(t));
    }
    assert!(stdout.contains("reloaded yes"), "{stdout}");
    assert!(stdout.contains("start of a parameter -1: the start value of `springDamper.c`: a parameter or constant: set its value, not its start value"), "{stdout}");
    assert!(stdout.contains("null -1: the model handle is NULL"), "{stdout}");
    assert!(stdout.contains("unknown -1: `springDamper.q`: the model has no variable of that name"), "{stdout}");
    assert!(stdout.contains("freed -1: not a live model handle"), "{stdout}");
    assert!(stdout.contains("bad source NULL: bad.vib:2:3: error[E0201]"), "{stdout}");
}

/// The "PREFIX t x" lines of the example's output.
fn pairs(stdout: &str, prefix: &str) -> Vec<(f64, f64)> {
    stdout
        .lines()
        .filter_map(|l| l.strip_prefix(prefix))
        .map(|l| {
            let mut it = l.split(' ').map(|v| v.parse::<f64>().unwrap());
            (it.next().unwrap(), it.next().unwrap())
        })
        .collect()
}
