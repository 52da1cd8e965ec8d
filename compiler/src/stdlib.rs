//! The standard component library, written in `.vib` (see `stdlib/`) and
//! embedded at build time by `build.rs`.

/// One class of a library package, apart: (its name, the syntax tree of
/// a file holding only that class, as `syntax::encode` wrote it).
pub type ClassTree = (&'static str, &'static [u8]);

/// One file of the library: (display name, source text, the tree of its
/// package without the package's classes, those classes).
pub type LibraryFile = (&'static str, &'static str, Option<&'static [u8]>, &'static [ClassTree]);

include!(concat!(env!("OUT_DIR"), "/stdlib_files.rs"));
