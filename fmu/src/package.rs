//! An FMU file: a compiled model packed as FMI 2.0 wants it, for `vibc
//! export-fmu` and the Python package's `Model.export_fmu`.
//!
//! In: a compiled model, the kind, and this crate's own shared library
//! (`libvib_fmu.so`, built with the same vibc). Out: the zip, holding
//! `modelDescription.xml` (from [`crate::model_description`], so value
//! references agree with the library), the library as
//! `binaries/linux64/<modelIdentifier>.so`, and the compiled model as
//! `resources/model.json`. Must not: pack a model the library cannot run
//! (external C code; Model Exchange of a state that is no variable): it
//! refuses with the reason. No C compiler is involved.

use crate::FmuKind;
use std::io::Write;
use std::path::Path;
use vib_runtime::Compiled;

/// A model identifier: the model's name as a C identifier.
pub fn identifier(name: &str) -> String {
    let mut id: String = name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect();
    if id.is_empty() || id.starts_with(|c: char| c.is_ascii_digit()) {
        id.insert(0, '_');
    }
    id
}

/// Writes the FMU of `compiled` to `out`, with `library` (a
/// `libvib_fmu.so` built with this vibc) as its binary.
pub fn write_fmu(compiled: &Compiled, out: &Path, kind: FmuKind, library: &Path) -> Result<(), String> {
    if let Some(f) = compiled.system.pool.functions.functions.iter().find(|f| f.external.is_some()) {
        let c = f.external.as_ref().map_or("", |x| x.c_name.as_str());
        return Err(format!(
            "this model calls external C code (`{}`, C `{c}`), which vibc does not pack into FMUs yet: \
             simulate it with `vibc run`, or from the C API",
            f.name
        ));
    }
    if kind.model_exchange() && !crate::supports_model_exchange(compiled, &crate::variables(compiled)) {
        return Err("this model cannot be exported for Model Exchange: one of its states is not a variable".into());
    }
    let lib =
        std::fs::read(library).map_err(|e| format!("cannot read the FMU library `{}`: {e}", library.display()))?;
    let json = compiled.to_json();
    let guid = crate::guid(&json);
    let id = identifier(&compiled.model.name);
    let description = crate::model_description(compiled, &id, &guid, kind);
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
