//! Embeds the `.vib` standard library (`../stdlib/*.vib`) into the
//! compiler, so that `vibc` works from any directory.

use std::path::Path;

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../stdlib");
    println!("cargo:rerun-if-changed={}", dir.display());
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("stdlib directory next to compiler/")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "vib"))
        .collect();
    files.sort();
    let mut out = String::from("/// The standard library: (display name, source text), sorted by name.\npub static FILES: &[(&str, &str)] = &[\n");
    for f in &files {
        println!("cargo:rerun-if-changed={}", f.display());
        let name = f.file_name().expect("file name").to_string_lossy();
        let abs = f.canonicalize().expect("stdlib file path");
        out.push_str(&format!("    (\"stdlib/{name}\", include_str!({:?})),\n", abs.display().to_string()));
    }
    out.push_str("];\n");
    let dest = Path::new(&std::env::var("OUT_DIR").expect("OUT_DIR")).join("stdlib_files.rs");
    std::fs::write(dest, out).expect("write stdlib_files.rs");
}
