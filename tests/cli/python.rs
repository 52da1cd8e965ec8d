//! The `vibc` Python package (`python/`): built by maturin in the dev
//! profile into the workspace's `target/` and installed (editable) into
//! the project's Python environment, then its pytest suite
//! (`python/tests/`) run there.
//!
//! In: `python/` and `target/venv` (tests/requirements.txt pins maturin,
//! pytest, NumPy, pandas and matplotlib). Out: one test that fails with
//! pytest's report.
//!
//! Must not: build in release (the benchmarks do), or install anything
//! outside `target/`.

use super::root;
use std::process::Command;

#[test]
fn the_python_package_builds_and_passes_its_tests() {
    let venv = super::python_venv();
    let built = Command::new(venv.join("bin/maturin"))
        .args(["develop", "--quiet"])
        .current_dir(root().join("python"))
        .env("VIRTUAL_ENV", &venv)
        .env("CARGO_TARGET_DIR", root().join("target"))
        .output()
        .expect("run maturin");
    assert!(
        built.status.success(),
        "maturin develop failed:\n{}{}",
        String::from_utf8_lossy(&built.stdout),
        String::from_utf8_lossy(&built.stderr)
    );
    let tests = Command::new(venv.join("bin/python"))
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider", "python/tests"])
        .current_dir(root())
        .env("MPLBACKEND", "Agg")
        .env("VIBC_BIN", env!("CARGO_BIN_EXE_vibc"))
        .output()
        .expect("run pytest");
    let report = String::from_utf8_lossy(&tests.stdout);
    eprintln!("{report}");
    assert!(tests.status.success(), "pytest failed:\n{report}{}", String::from_utf8_lossy(&tests.stderr));
}
