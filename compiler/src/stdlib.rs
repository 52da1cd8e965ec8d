//! The standard component library, written in `.vib` (see `stdlib/`) and
//! embedded at build time by `build.rs`.

include!(concat!(env!("OUT_DIR"), "/stdlib_files.rs"));
