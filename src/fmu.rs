//! `vibc export-fmu`: a compiled model as an FMI 2.0 FMU (Model Exchange,
//! Co-Simulation, or both).
//!
//! The zip holds `modelDescription.xml` (from `vib_fmu::model_description`,
//! so value references agree with the library), the prebuilt
//! `libvib_fmu.so` (found next to the vibc binary) as
//! `binaries/linux64/<modelIdentifier>.so`, and the compiled model as
//! `resources/model.json`. No C compiler is involved.

use std::io::Write;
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

/// A model identifier: the model's name as a C identifier.
fn identifier(name: &str) -> String {
    let mut id: String = name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect();
    if id.is_empty() || id.starts_with(|c: char| c.is_ascii_digit()) {
        id.insert(0, '_');
    }
    id
}

/// Writes the FMU of `compiled` to `out`.
pub fn export(compiled: &vib_runtime::Compiled, out: &Path, kind: vib_fmu::FmuKind) -> Result<(), String> {
    if let Some(f) = compiled.system.pool.functions.functions.iter().find(|f| f.external.is_some()) {
        let c = f.external.as_ref().map_or("", |x| x.c_name.as_str());
        return Err(format!(
            "this model calls external C code (`{}`, C `{c}`), which vibc does not pack into FMUs yet: \
             simulate it with `vibc run`, or from the C API",
            f.name
        ));
    }
    if kind.model_exchange() && !vib_fmu::supports_model_exchange(compiled, &vib_fmu::variables(compiled)) {
        return Err("this model cannot be exported for Model Exchange: one of its states is not a variable".into());
    }
    let lib = std::fs::read(library()?).map_err(|e| format!("cannot read the FMU library: {e}"))?;
    let json = compiled.to_json();
    let guid = vib_fmu::guid(&json);
    let id = identifier(&compiled.model.name);
    let description = vib_fmu::model_description(compiled, &id, &guid, kind);
    let file = std::fs::File::create(out).map_err(|e| format!("cannot write `{}`: {e}", out.display()))?;
    let mut zip = zip::ZipWriter::new(file);
    let options = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    let add = |zip: &mut zip::ZipWriter<std::fs::File>, name: &str, bytes: &[u8]| -> Result<(), String> {
        zip.start_file(name, options).map_err(|e| e.to_string())?;
        zip.write_all(bytes).map_err(|e| e.to_string())
    };
    add(&mut zip, "modelDescription.xml", description.as_bytes())?;
    add(&mut zip, &format!("binaries/linux64/{id}.so"), &lib)?;
    add(&mut zip, "resources/model.json", json.as_bytes())?;
    zip.finish().map_err(|e| e.to_string())?;
    Ok(())
}
