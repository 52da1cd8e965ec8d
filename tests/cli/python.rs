//! The `vibc` Python package (`python/`): its native module built as the
//! workspace builds it (the dev profile, the workspace's features, into
//! `target/`), installed into the project's Python environment as an
//! editable package, and its pytest suite (`python/tests/`) run there.
//!
//! Not `maturin develop`: it builds PyO3 with an environment of its own
//! (`PYO3_CONFIG_FILE`), so every `make test` would rebuild PyO3 twice,
//! and it writes the module into the source tree. Here `target/python/vibc`
//! holds links to the package's files and to `target/<profile>/lib_vibc.so`,
//! and a `.pth` file in the environment puts `target/python` on its path.
//! (`pip install ./python` builds a wheel with maturin, for users.)
//!
//! In: `python/` and `target/venv` (tests/requirements.txt pins pytest,
//! NumPy, pandas, matplotlib, Dask, tqdm, python-control and the notebook
//! runner). Out: one test that fails with pytest's report.
//!
//! Must not: build in release (the benchmarks do), or write outside
//! `target/`.

use super::root;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The package's native module, built with the same command as the FMU
/// tests' fixture (so nothing is built twice), and staged for import.
fn staged_package(venv: &Path) -> PathBuf {
    let status = Command::new(env!("CARGO"))
        .args(["build", "--quiet", "--workspace", "--lib", "--tests"])
        .current_dir(root())
        .status()
        .expect("cargo");
    assert!(status.success(), "building the workspace's libraries failed");
    let profile_dir = Path::new(env!("CARGO_BIN_EXE_vibc")).parent().expect("target/<profile>").to_path_buf();
    let stage = root().join("target/python");
    let package = stage.join("vibc");
    let _ = std::fs::remove_dir_all(&package);
    std::fs::create_dir_all(&package).expect("target/python/vibc");
    for entry in std::fs::read_dir(root().join("python/vibc")).expect("python/vibc") {
        let path = entry.expect("an entry").path();
        let name = path.file_name().expect("a name").to_owned();
        let is_source = path.extension().is_some_and(|e| e == "py" || e == "pyi") || name == "py.typed";
        if is_source {
            std::os::unix::fs::symlink(&path, package.join(name)).expect("link");
        }
    }
    std::os::unix::fs::symlink(profile_dir.join("lib_vibc.so"), package.join("_vibc.abi3.so")).expect("link");
    // What `Model.export_fmu` packs, found next to the native module.
    std::os::unix::fs::symlink(profile_dir.join("libvib_fmu.so"), package.join("libvib_fmu.so")).expect("link");
    let purelib = Command::new(venv.join("bin/python"))
        .args(["-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
        .output()
        .expect("python");
    let site = PathBuf::from(String::from_utf8_lossy(&purelib.stdout).trim());
    std::fs::write(site.join("vibc-dev.pth"), format!("{}\n", stage.display())).expect("write the .pth");
    stage
}

#[test]
fn the_python_package_builds_and_passes_its_tests() {
    let venv = super::python_venv();
    staged_package(&venv);
    // pytest's temporary directories (an exported FMU and what FMPy
    // extracts of it: 34 MB a run) and Dask's scratch space go into a
    // directory removed when the test ends, not into /tmp for good.
    let scratch = tempfile::tempdir().expect("a scratch directory");
    let basetemp = scratch.path().join("pytest");
    let tests = Command::new(venv.join("bin/python"))
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider", "--basetemp"])
        .arg(&basetemp)
        .arg("python/tests")
        .current_dir(root())
        .env("TMPDIR", scratch.path())
        .env("MPLBACKEND", "Agg")
        .env("VIBC_BIN", env!("CARGO_BIN_EXE_vibc"))
        .output()
        .expect("run pytest");
    let report = String::from_utf8_lossy(&tests.stdout);
    eprintln!("{report}");
    assert!(tests.status.success(), "pytest failed:\n{report}{}", String::from_utf8_lossy(&tests.stderr));
}
