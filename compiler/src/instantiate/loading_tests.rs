//! Loading Modelica libraries from disk: the folder layout, lazy loading,
//! `within` checks, versions, the file-inside-a-library entry point, and
//! the rule that vibc's own library is invisible from inside a library.
//! Each test writes a small library of its own into a scratch folder.

use crate::{compile_bytes, compile_class, compile_path, Compilation, LibraryPath, Options};
use std::path::Path;

fn write(root: &Path, rel: &str, text: &str) {
    let p = root.join(rel);
    std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
    std::fs::write(p, text).expect("write");
}

/// A library `Lib`: a package directory with `package.order`, a nested
/// package directory, single-file classes, and a file that does not parse
/// (which no test model uses, so it must never be read).
fn library(root: &Path) {
    write(root, "Lib/package.mo", "within;\npackage Lib\n  constant Real g = 9.81;\n  model Inline\n    Real x(start = 1, fixed = true);\n  equation\n    der(x) = -x;\n  end Inline;\nend Lib;\n");
    write(root, "Lib/package.order", "Components\nInline\nExamples\nBroken\n");
    write(root, "Lib/Components/package.mo", "within Lib;\npackage Components\nend Components;\n");
    write(
        root,
        "Lib/Components/Decay.mo",
        "within Lib.Components;\nmodel Decay\n  parameter Real k = 2;\n  Real x(start = 1, fixed = true);\nequation\n  der(x) = -k * x;\nend Decay;\n",
    );
    write(root, "Lib/Examples/package.mo", "within Lib;\npackage Examples\nend Examples;\n");
    write(
        root,
        "Lib/Examples/Twice.mo",
        "within Lib.Examples;\nmodel Twice\n  Lib.Components.Decay a;\n  Components.Decay b(k = 3);\nend Twice;\n",
    );
    write(root, "Lib/Broken.mo", "within Lib;\nmodel Broken\n  this is not Modelica\nend Broken;\n");
}

fn opts_with(path: LibraryPath) -> Options {
    Options { library_path: path, ..Default::default() }
}

fn errors(c: &Compilation) -> Vec<String> {
    c.diagnostics.iter().filter(|d| d.is_error()).map(|d| format!("{} {}", d.code, d.message)).collect()
}

fn modelicapath(root: &Path) -> LibraryPath {
    LibraryPath::new(&[], Some(&root.display().to_string()))
}

#[test]
fn a_class_is_compiled_by_name_and_only_the_files_it_needs_are_read() {
    let t = tempfile::tempdir().expect("tempdir");
    library(t.path());
    let c = compile_class("Lib.Examples.Twice", &opts_with(modelicapath(t.path())));
    assert!(errors(&c).is_empty(), "{:#?}", errors(&c));
    let m = c.model.expect("model");
    let names: Vec<&str> = m.variables.iter().map(|v| v.name.as_str()).collect();
    for n in ["a.k", "a.x", "b.k", "b.x"] {
        assert!(names.contains(&n), "{n} in {names:?}");
    }
    // Lib/package.mo, Examples/package.mo, Twice.mo, Components/package.mo,
    // Decay.mo; never Broken.mo (it would be a syntax error).
    assert_eq!(
        c.loaded.files,
        5,
        "files read: {:?}",
        c.sources.files().map(|(_, f)| f.name.clone()).collect::<Vec<_>>()
    );
}

/// vibc's own library is decoded class by class: Example 1 loads the two
/// packages it names and the classes it uses (with what they extend and
/// the connectors), not every class of their files.
#[test]
fn only_the_classes_of_vibc_library_a_model_uses_are_loaded() {
    let src = include_str!("../../../examples/spring_mass_damper.vib");
    let c = compile_bytes("smd.vib", src.as_bytes(), &Options::default());
    assert!(errors(&c).is_empty() && c.balanced, "{:#?}", errors(&c));
    let in_files: usize = crate::stdlib::FILES.iter().map(|(_, _, _, classes)| 1 + classes.len()).sum();
    let used = ["Fixed", "SpringDamper", "Mass", "Force", "SineSource"];
    assert!(
        c.loaded.classes > used.len() + 2 && 3 * c.loaded.classes < in_files,
        "{} of the library's {in_files} classes loaded",
        c.loaded.classes
    );
    let m = c.model.expect("model");
    assert!(m.variables.iter().any(|v| v.name == "mass.flange_a.s"), "the connectors were loaded");
}

#[test]
fn inline_classes_of_a_package_file_and_package_constants_in_names_are_found() {
    let t = tempfile::tempdir().expect("tempdir");
    library(t.path());
    let c = compile_class("Lib.Inline", &opts_with(modelicapath(t.path())));
    assert!(errors(&c).is_empty(), "{:#?}", errors(&c));
    assert_eq!(c.loaded.files, 1);
}

#[test]
fn a_file_inside_a_library_is_compiled_with_its_library() {
    let t = tempfile::tempdir().expect("tempdir");
    library(t.path());
    // No library path at all: the root is found by walking up the folders
    // that hold a package.mo.
    let c = compile_path(&t.path().join("Lib/Examples/Twice.mo"), &Options::default());
    assert!(errors(&c).is_empty(), "{:#?}", errors(&c));
    assert_eq!(c.model.expect("model").name, "Lib.Examples.Twice");
}

#[test]
fn a_user_file_uses_a_library_from_the_path() {
    let t = tempfile::tempdir().expect("tempdir");
    library(t.path());
    let src = "model Use\n  import Lib.Components.Decay;\n  Decay d(k = 5);\n  Real y = Lib.g * d.x;\nend Use;\n";
    let c = compile_bytes("use.vib", src.as_bytes(), &opts_with(modelicapath(t.path())));
    assert!(errors(&c).is_empty(), "{:#?}", errors(&c));
    // vibc's own library is still there for the user's file.
    let src = "model Both\n  Lib.Components.Decay d;\n  Translational.Mass m(m = 1);\nend Both;\n";
    let c = compile_bytes("both.vib", src.as_bytes(), &opts_with(modelicapath(t.path())));
    let errs = errors(&c);
    assert!(!errs.iter().any(|e| e.starts_with("E0201")), "{errs:#?}");
}

#[test]
fn vibc_library_is_invisible_from_inside_a_library() {
    let t = tempfile::tempdir().expect("tempdir");
    write(
        t.path(),
        "Shadow/package.mo",
        "within;\npackage Shadow\n  model M\n    Translational.Mass m(m = 1);\n  end M;\nend Shadow;\n",
    );
    let c = compile_class("Shadow.M", &opts_with(modelicapath(t.path())));
    let errs = errors(&c);
    assert!(errs.iter().any(|e| e.starts_with("E0201") && e.contains("Translational.Mass")), "{errs:#?}");
}

#[test]
fn a_misplaced_or_misnamed_file_is_e0214() {
    let t = tempfile::tempdir().expect("tempdir");
    write(t.path(), "P/package.mo", "within;\npackage P\nend P;\n");
    write(t.path(), "P/Wrong.mo", "within Q;\nmodel Wrong\n  Real x = 1;\nend Wrong;\n");
    write(t.path(), "P/Named.mo", "within P;\nmodel Other\n  Real x = 1;\nend Other;\n");
    let c = compile_class("P.Wrong", &opts_with(modelicapath(t.path())));
    let errs = errors(&c);
    assert!(errs.iter().any(|e| e.starts_with("E0214") && e.contains("within Q")), "{errs:#?}");
    let c = compile_class("P.Named", &opts_with(modelicapath(t.path())));
    let errs = errors(&c);
    assert!(errs.iter().any(|e| e.starts_with("E0214") && e.contains("should define the class `Named`")), "{errs:#?}");
}

#[test]
fn versions_follow_the_uses_annotation() {
    let t = tempfile::tempdir().expect("tempdir");
    for v in ["1.0", "2.0"] {
        write(
            t.path(),
            &format!("V {v}/package.mo"),
            &format!("within;\npackage V\n  constant Real version = {v};\nend V;\n"),
        );
    }
    let path = modelicapath(t.path());
    let value = |src: &str| -> f64 {
        let c = compile_bytes("v.vib", src.as_bytes(), &opts_with(path.clone()));
        assert!(errors(&c).is_empty(), "{:#?}", errors(&c));
        let m = c.model.expect("model");
        m.variables.iter().find(|v| v.name == "x").and_then(|v| v.value).expect("x has a value")
    };
    // Without `uses`, the highest version; with it, the one asked for.
    assert_eq!(value("model A\n  parameter Real x = V.version;\nend A;\n"), 2.0);
    assert_eq!(
        value("model B\n  parameter Real x = V.version;\n  annotation(uses(V(version = \"1.0\")));\nend B;\n"),
        1.0
    );
}

#[test]
fn a_single_file_library_is_loaded_with_lib() {
    let t = tempfile::tempdir().expect("tempdir");
    write(t.path(), "One.mo", "package One\n  model M\n    Real x(start = 2, fixed = true);\n  equation\n    der(x) = 1;\n  end M;\nend One;\n");
    let path = LibraryPath::new(&[t.path().join("One.mo")], None);
    let c = compile_class("One.M", &opts_with(path));
    assert!(errors(&c).is_empty(), "{:#?}", errors(&c));
}

#[test]
fn a_lib_that_does_not_exist_is_an_error() {
    let path = LibraryPath::new(&[std::path::PathBuf::from("/no/such/library")], None);
    let c = compile_bytes("m.vib", b"model M\n  Real x = 1;\nend M;\n", &opts_with(path));
    let errs = errors(&c);
    assert!(errs.iter().any(|e| e.starts_with("E0214") && e.contains("/no/such/library")), "{errs:#?}");
}

#[test]
fn a_missing_standard_library_says_how_to_load_it() {
    let src = "model M\n  Modelica.Mechanics.Translational.Components.Mass m;\nend M;\n";
    let c = compile_bytes("m.vib", src.as_bytes(), &Options::default());
    let d = c.diagnostics.iter().find(|d| d.code == "E0201").expect("E0201");
    let hint = d.hint.as_deref().unwrap_or("");
    assert!(hint.contains("MODELICAPATH") && hint.contains("--lib"), "{hint}");
    let c = compile_class("Modelica.Mechanics.Rotational.Examples.First", &Options::default());
    let d = c.diagnostics.iter().find(|d| d.code == "E0208").expect("E0208");
    assert!(d.hint.as_deref().unwrap_or("").contains("MODELICAPATH"), "{:?}", d.hint);
}
