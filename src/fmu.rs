//! `vibc export-fmu`: a compiled model as an FMI 2.0 FMU (Model Exchange,
//! Co-Simulation, or both), written by `vib_fmu::write_fmu` with the
//! prebuilt `libvib_fmu.so` found next to the vibc binary.

use std::path::{Path, PathBuf};

/// The FMU library built with this vibc.
fn library() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot find the vibc binary: {e}"))?;
    let dir = exe.parent().ok_or("the vibc binary has no directory")?;
    for candidate in [dir.join("libvib_fmu.so"), dir.join("../libvib_fmu.so"), dir.join("../lib/libvib_fmu.so")] {
        if candidate.exists() {
            return Ok(candidate);
        }
    }
    Err(format!("the FMU library libvib_fmu.so is not next to vibc ({}); `cargo build --release` (or `make run`) builds it there", dir.display()))
}

/// Writes the FMU of `compiled` to `out`.
pub fn export(compiled: &vib_runtime::Compiled, out: &Path, kind: vib_fmu::FmuKind) -> Result<(), String> {
    vib_fmu::write_fmu(compiled, out, kind, &library()?)
}
