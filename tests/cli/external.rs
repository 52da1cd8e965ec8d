//! External C functions and external objects, end to end: a model and
//! its C code written to a temporary folder, compiled by vibc with the
//! system C compiler into the test cache (`target/test-cache`, cold on a
//! fresh clone), run, and checked against closed forms the tests derive.

use super::{vibc_in, write_file};
use std::path::Path;

/// Reads a CSV that `vibc run` wrote: the header and the rows.
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).expect("the results were written");
    let mut lines = text.lines();
    let header = lines.next().expect("a header").split(',').map(str::to_string).collect();
    let rows = lines.map(|l| l.split(',').map(|x| x.parse().unwrap_or(f64::NAN)).collect()).collect();
    (header, rows)
}

fn column(header: &[String], name: &str) -> usize {
    header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name} in {header:?}"))
}

const C_CODE: &str = r##"
#include <stdio.h>
#include <string.h>
#include "ModelicaUtilities.h"

/* Scalars, an array with its size, a string. */
double weighted(double k, const double* w, int n, const char* label) {
    double s = 0;
    int i;
    for (i = 0; i < n; i++) s += w[i];
    return k * s + (double)strlen(label);
}

/* An array output. */
void scaled(const double* x, size_t n, double a, double* y) {
    size_t i;
    for (i = 0; i < n; i++) y[i] = a * x[i];
}

/* The default call: inputs, each array followed by its size. */
double dot(const double* a, size_t na, const double* b, size_t nb) {
    double s = 0;
    size_t i;
    for (i = 0; i < na && i < nb; i++) s += a[i] * b[i];
    return s;
}

/* A string made with ModelicaAllocateString, returned. */
const char* greeting(const char* name) {
    char* s = ModelicaAllocateString(strlen(name) + 6);
    sprintf(s, "hello %s", name);
    return s;
}

int count(const char* s) { return (int)strlen(s); }

/* Of an unknown: the Jacobian differentiates it through the C code. */
double cube(double x) { return x * x * x; }

/* Fails above 0.5 through ModelicaFormatError, which must not return. */
double checked(double x) {
    if (x > 0.5) ModelicaFormatError("x = %g is above the limit 0.5", x);
    return x;
}
"##;

const MODEL: &str = r##"
model Ext "external C functions with scalar, array and string arguments"
  function weighted
    input Real k;
    input Real w[:];
    input String label;
    output Real y;
  external "C" y = weighted(k, w, size(w, 1), label) annotation(Include = "#include \"ext.c\"");
  end weighted;
  function scaled
    input Real x[:];
    input Real a;
    output Real y[size(x, 1)];
  external "C" scaled(x, size(x, 1), a, y) annotation(Include = "#include \"ext.c\"");
  end scaled;
  function dot
    input Real a[:];
    input Real b[size(a, 1)];
    output Real y;
  external "C" annotation(Include = "#include \"ext.c\"");
  end dot;
  function greeting
    input String name;
    output String s;
  external "C" s = greeting(name) annotation(Include = "#include \"ext.c\"");
  end greeting;
  function count
    input String s;
    output Integer n;
  external "C" n = count(s) annotation(Include = "#include \"ext.c\"");
  end count;
  function cube
    input Real x;
    output Real y;
  external "C" y = cube(x) annotation(Include = "#include \"ext.c\"");
  end cube;
  function labelled "a Modelica function passing a string through C and back"
    input Real k;
    output Real y;
  algorithm
    y := weighted(k, {1, 2, 3}, "abcd") + count(greeting("vib"));
  end labelled;
  Real z(start = 0, fixed = true);
  Real u(start = 0, fixed = true);
  Real v;
  Real w(start = 1, fixed = true);
equation
  der(z) = labelled(time);
  der(w) = -cube(w);
  der(u) = dot({1, 2}, {time, 3});
  v = sum(scaled({1, 2, 3}, time));
  annotation(experiment(StopTime = 1, Interval = 0.125));
end Ext;
"##;

#[test]
fn a_c_function_with_scalar_array_and_string_arguments_is_called() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_file(dir.path(), "ext.c", C_CODE);
    write_file(dir.path(), "Ext.vib", MODEL);
    let out = dir.path().join("ext.csv");
    let (code, _, err) =
        vibc_in(dir.path(), &["run", "Ext.vib", "--no-plot", "--tol", "1e-10", "--out", out.to_str().expect("utf-8")]);
    assert_eq!(code, 0, "{err}");
    let (header, rows) = read_csv(&out);
    let (z, u, v) = (column(&header, "z"), column(&header, "u"), column(&header, "v"));
    let w = column(&header, "w");
    for row in &rows {
        let t = row[0];
        // der(z) = 6t + 4 + len("hello vib") = 6t + 13.
        assert!((row[z] - (3.0 * t * t + 13.0 * t)).abs() < 1e-7, "z at {t}: {}", row[z]);
        // der(u) = t + 6.
        assert!((row[u] - (t * t / 2.0 + 6.0 * t)).abs() < 1e-7, "u at {t}: {}", row[u]);
        // v = (1 + 2 + 3)·t.
        assert!((row[v] - 6.0 * t).abs() < 1e-12, "v at {t}: {}", row[v]);
        // der(w) = −w³, w(0) = 1: w = 1/√(1 + 2t).
        assert!((row[w] - 1.0 / (1.0 + 2.0 * t).sqrt()).abs() < 1e-7, "w at {t}: {}", row[w]);
    }
    assert_eq!(rows.last().map(|r| r[0]), Some(1.0), "the run reached its stop time");
}

#[test]
fn modelica_error_in_c_code_is_a_clear_diagnostic_and_the_rows_so_far_are_written() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_file(dir.path(), "ext.c", C_CODE);
    write_file(
        dir.path(),
        "Fails.vib",
        r##"
model Fails
  function checked
    input Real x;
    output Real y;
  external "C" y = checked(x) annotation(Include = "#include \"ext.c\"");
  end checked;
  Real z(start = 0, fixed = true);
equation
  der(z) = checked(time);
  annotation(experiment(StopTime = 1, Interval = 0.125));
end Fails;
"##,
    );
    let out = dir.path().join("fails.csv");
    let (code, _, err) = vibc_in(dir.path(), &["run", "Fails.vib", "--no-plot", "--out", out.to_str().expect("utf-8")]);
    // A run that stops (exit 1), not a process killed by abort (which
    // `Command` reports as no exit code).
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("is above the limit 0.5"), "the C code's message: {err}");
    assert!(err.contains("checked"), "the function is named: {err}");
    assert!(err.contains("t = 0.5"), "the time is given: {err}");
    let (header, rows) = read_csv(&out);
    let z = column(&header, "z");
    assert!(rows.len() >= 5, "the rows up to t = 0.5 are written: {}", rows.len());
    for row in &rows {
        assert!(row[0] <= 0.5 + 1e-9);
        assert!((row[z] - row[0] * row[0] / 2.0).abs() < 1e-5, "z = t²/2 at {}: {}", row[0], row[z]);
    }
}

#[test]
fn an_external_objects_constructor_and_destructor_run_once_each_in_order() {
    let dir = tempfile::tempdir().expect("tempdir");
    let log = dir.path().join("log.txt");
    write_file(
        dir.path(),
        "ramp.c",
        r##"
#include <stdio.h>
#include <stdlib.h>
#include "ModelicaUtilities.h"
typedef struct { double slope; char log[1024]; } Ramp;
void* ramp_open(const char* log, double slope) {
    Ramp* r = malloc(sizeof *r);
    FILE* f;
    r->slope = slope;
    snprintf(r->log, sizeof r->log, "%s", log);
    f = fopen(r->log, "a");
    fprintf(f, "open %g\n", slope);
    fclose(f);
    return r;
}
double ramp_value(void* p, double t) { return ((Ramp*)p)->slope * t; }
void ramp_close(void* p) {
    Ramp* r = p;
    FILE* f = fopen(r->log, "a");
    fprintf(f, "close %g\n", r->slope);
    fclose(f);
    free(r);
}
"##,
    );
    let model = r##"
model Objects
  class Ramp
    extends ExternalObject;
    function constructor
      input String log;
      input Real slope;
      output Ramp r;
    external "C" r = ramp_open(log, slope) annotation(Include = "#include \"ramp.c\"");
    end constructor;
    function destructor
      input Ramp r;
    external "C" ramp_close(r) annotation(Include = "#include \"ramp.c\"");
    end destructor;
  end Ramp;
  function value
    input Ramp r;
    input Real t;
    output Real y;
  external "C" y = ramp_value(r, t) annotation(Include = "#include \"ramp.c\"");
  end value;
  parameter Ramp first = Ramp("LOG", 2);
  parameter Ramp second = Ramp("LOG", 3);
  Real y1 = value(first, time);
  Real y2 = value(second, time);
  annotation(experiment(StopTime = 1, Interval = 0.25));
end Objects;
"##
    .replace("LOG", log.to_str().expect("utf-8"));
    write_file(dir.path(), "Objects.vib", &model);
    let out = dir.path().join("objects.csv");
    let (code, _, err) =
        vibc_in(dir.path(), &["run", "Objects.vib", "--no-plot", "--out", out.to_str().expect("utf-8")]);
    assert_eq!(code, 0, "{err}");
    let (header, rows) = read_csv(&out);
    let (y1, y2) = (column(&header, "y1"), column(&header, "y2"));
    for row in &rows {
        assert!((row[y1] - 2.0 * row[0]).abs() < 1e-12 && (row[y2] - 3.0 * row[0]).abs() < 1e-12, "{row:?}");
    }
    let seen = std::fs::read_to_string(&log).expect("the constructor wrote the log");
    // Made in declaration order, destroyed in reverse order, once each.
    assert_eq!(seen, "open 2\nopen 3\nclose 3\nclose 2\n");
}

#[test]
fn c_code_that_does_not_build_is_e0510_with_the_compilers_message_and_nothing_is_computed() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_file(dir.path(), "broken.c", "double broken(double x) { return x +; }\n");
    let model = |c_file: &str, c_name: &str| {
        format!(
            "model Broken
               function f input Real x; output Real y;
               external \"C\" y = {c_name}(x) annotation(Include = \"#include \\\"{c_file}\\\"\");
               end f;
               Real z(start = 0, fixed = true);
             equation
               der(z) = f(time);
             end Broken;"
        )
    };
    write_file(dir.path(), "Broken.vib", &model("broken.c", "broken"));
    let (code, _, err) = vibc_in(dir.path(), &["run", "Broken.vib", "--no-plot", "--out", "b.csv"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0510]"), "{err}");
    assert!(err.contains("broken.c") && err.contains("error"), "the C compiler's message: {err}");
    // A C function that is declared but defined nowhere: the library does
    // not load, and says which symbol is missing.
    write_file(dir.path(), "fine.c", "double fine(double x) { return x; }\n");
    write_file(dir.path(), "Missing.vib", &model("fine.c", "nowhere").replace("Broken", "Missing"));
    let (code, _, err) = vibc_in(dir.path(), &["run", "Missing.vib", "--no-plot", "--out", "m.csv"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("error[E0510]") && err.contains("nowhere"), "{err}");
}

#[test]
fn export_fmu_refuses_a_model_with_external_code_and_names_the_function() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_file(dir.path(), "ext.c", C_CODE);
    write_file(
        dir.path(),
        "Cube.vib",
        "model Cube
           function cube input Real x; output Real y;
           external \"C\" y = cube(x) annotation(Include = \"#include \\\"ext.c\\\"\");
           end cube;
           Real w(start = 1, fixed = true);
         equation
           der(w) = -cube(w);
         end Cube;",
    );
    let (code, _, err) = vibc_in(dir.path(), &["export-fmu", "Cube.vib", "-o", "cube.fmu"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("external C code") && err.contains("Cube.cube"), "{err}");
    assert!(!dir.path().join("cube.fmu").exists(), "no FMU is written");
}

#[test]
fn a_c_function_vibc_cannot_call_yet_checks_and_a_run_that_calls_it_says_why() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_file(
        dir.path(),
        "Rec.vib",
        "model Rec
           record R Real a; Real b; end R;
           function f input R r; output Real y; external \"C\" y = f(r); end f;
           Real z = f(R(time, 1));
         end Rec;",
    );
    let (code, _, err) = vibc_in(dir.path(), &["check", "Rec.vib"]);
    assert_eq!(code, 0, "the model checks: {err}");
    let (code, _, err) = vibc_in(dir.path(), &["run", "Rec.vib", "--no-plot", "--out", "r.csv"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("cannot be called") && err.contains("a record (`r`)"), "{err}");
}
