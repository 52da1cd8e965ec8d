//! Embeds the `.vib` standard library (`../stdlib/*.vib`) into the
//! compiler, so that `vibc` works from any directory: each file's text (for
//! diagnostics) and its syntax tree, parsed here with the compiler's own
//! syntax module (included by path below) and serialized with
//! `syntax::encode`, so that a compilation loads the tree instead of parsing
//! the text (issue 20: parsing the library was 40 % of a small model's
//! whole `vibc run`). The classes of a file's package are encoded each on
//! its own, apart from the package's tree, and decoded when a compilation
//! first names them. A file that does not parse cleanly gets no tree: the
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
        "/// The standard library, sorted by name: (display name, source text,\n\
         /// its syntax tree as `syntax::encode` wrote it if it parsed cleanly,\n\
         /// that tree's package's own classes). The package's classes are\n\
         /// taken out of its tree and encoded each on its own (name, tree of\n\
         /// that one class), so that a compilation decodes only those it uses.\n\
         pub static FILES: &[LibraryFile] = &[\n",
    );
    for f in &files {
        println!("cargo:rerun-if-changed={}", f.display());
        let name = f.file_name().expect("file name").to_string_lossy();
        let abs = f.canonicalize().expect("stdlib file path");
        let text = std::fs::read_to_string(f).expect("stdlib file is UTF-8 text");
        let mut diags = Vec::new();
        let mut def = syntax::parse(diagnostic::FileId(0), &text, &mut diags);
        let (tree, classes) = if diags.is_empty() {
            let classes = take_classes(&mut def);
            let mut listed = String::from("&[");
            for (k, class) in classes.into_iter().enumerate() {
                let class_name = class.name.name.clone();
                let one = syntax::ast::StoredDefinition { within: None, classes: vec![class] };
                let path = Path::new(&out_dir).join(format!("{name}.{k}.ast"));
                std::fs::write(&path, syntax::encode(&one)).expect("write a class's syntax tree");
                listed.push_str(&format!("({class_name:?}, include_bytes!({:?})), ", path.display().to_string()));
            }
            listed.push(']');
            let path = Path::new(&out_dir).join(format!("{name}.ast"));
            std::fs::write(&path, syntax::encode(&def)).expect("write the syntax tree");
            (format!("Some(include_bytes!({:?}))", path.display().to_string()), listed)
        } else {
            ("None".to_string(), "&[]".to_string())
        };
        out.push_str(&format!(
            "    (\"stdlib/{name}\", include_str!({:?}), {tree}, {classes}),\n",
            abs.display().to_string()
        ));
    }
    out.push_str("];\n");
    let dest = Path::new(&out_dir).join("stdlib_files.rs");
    std::fs::write(dest, out).expect("write stdlib_files.rs");
}

/// Takes the classes out of the file's package (its one top-level class),
/// in their order; a file of another shape keeps them all.
fn take_classes(def: &mut syntax::ast::StoredDefinition) -> Vec<syntax::ast::ClassDef> {
    let [package] = &mut def.classes[..] else { return Vec::new() };
    let syntax::ast::ClassBody::Long(body) = &mut package.body else { return Vec::new() };
    let (classes, rest): (Vec<_>, Vec<_>) =
        std::mem::take(&mut body.elements).into_iter().partition(|e| matches!(e, syntax::ast::Element::Class(_)));
    body.elements = rest;
    classes
        .into_iter()
        .filter_map(|e| match e {
            syntax::ast::Element::Class(c) => Some(c),
            _ => None,
        })
        .collect()
}
