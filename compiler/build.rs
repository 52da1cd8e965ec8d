//! Embeds the `.vib` standard library (`../stdlib/*.vib`) into the
//! compiler, so that `vibc` works from any directory: each file's text (for
//! diagnostics) and its syntax tree, parsed here with the compiler's own
//! syntax module (included by path below) and serialized with
//! `syntax::encode`, so that a compilation loads the tree instead of parsing
//! the text (issue 20: parsing the library was 40 % of a small model's
//! whole `vibc run`). A file that does not parse cleanly gets no tree: the
//! compiler then parses its text and reports the errors as for any file.

// The build script uses only `syntax::parse` and `syntax::encode` of the
// modules it includes; the rest is the compiler's.
#![allow(dead_code)]

#[path = "src/diagnostic.rs"]
mod diagnostic;
#[path = "src/syntax/mod.rs"]
mod syntax;

use std::path::Path;

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../stdlib");
    println!("cargo:rerun-if-changed={}", dir.display());
    for module in ["src/syntax", "src/diagnostic.rs"] {
        println!("cargo:rerun-if-changed={}", Path::new(env!("CARGO_MANIFEST_DIR")).join(module).display());
    }
    let out_dir = std::env::var("OUT_DIR").expect("OUT_DIR");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("stdlib directory next to compiler/")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "vib"))
        .collect();
    files.sort();
    let mut out = String::from(
        "/// The standard library: (display name, source text, its syntax tree as\n\
         /// `syntax::encode` wrote it, if it parsed cleanly), sorted by name.\n\
         pub static FILES: &[(&str, &str, Option<&[u8]>)] = &[\n",
    );
    for f in &files {
        println!("cargo:rerun-if-changed={}", f.display());
        let name = f.file_name().expect("file name").to_string_lossy();
        let abs = f.canonicalize().expect("stdlib file path");
        let text = std::fs::read_to_string(f).expect("stdlib file is UTF-8 text");
        let mut diags = Vec::new();
        let def = syntax::parse(diagnostic::FileId(0), &text, &mut diags);
        let tree = if diags.is_empty() {
            let path = Path::new(&out_dir).join(format!("{name}.ast"));
            std::fs::write(&path, syntax::encode(&def)).expect("write the syntax tree");
            format!("Some(include_bytes!({:?}))", path.display().to_string())
        } else {
            "None".to_string()
        };
        out.push_str(&format!("    (\"stdlib/{name}\", include_str!({:?}), {tree}),\n", abs.display().to_string()));
    }
    out.push_str("];\n");
    let dest = Path::new(&out_dir).join("stdlib_files.rs");
    std::fs::write(dest, out).expect("write stdlib_files.rs");
}
