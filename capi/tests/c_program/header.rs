//! The committed `capi/include/vib.h` is what cbindgen makes of
//! `capi/src/lib.rs` with `capi/cbindgen.toml`, as rustls-ffi checks its
//! header: on a difference the test fails and says how to write it again
//! (`VIB_BLESS=1`, which makes the test write the header instead).
//!
//! In: the C API's source and cbindgen's configuration. Out: the header's
//! check, or with VIB_BLESS=1 the header written. Must-not: write the
//! header unless asked to.

use std::path::PathBuf;

fn capi() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// vib.h as cbindgen generates it now.
pub fn generated() -> String {
    let config = cbindgen::Config::from_file(capi().join("cbindgen.toml")).expect("capi/cbindgen.toml");
    let bindings = cbindgen::Builder::new()
        .with_config(config)
        .with_src(capi().join("src/lib.rs"))
        .generate()
        .expect("cbindgen reads capi/src/lib.rs");
    let mut out = Vec::new();
    bindings.write(&mut out);
    String::from_utf8(out).expect("the header is UTF-8")
}

#[test]
fn the_header_is_generated_from_the_source() {
    let path = capi().join("include/vib.h");
    let fresh = generated();
    if std::env::var_os("VIB_BLESS").is_some_and(|v| v == "1") {
        std::fs::write(&path, &fresh).expect("write capi/include/vib.h");
        return;
    }
    let committed = std::fs::read_to_string(&path).expect("capi/include/vib.h");
    if committed != fresh {
        let line = committed.lines().zip(fresh.lines()).position(|(a, b)| a != b).unwrap_or(0) + 1;
        panic!(
            "capi/include/vib.h is not what cbindgen makes of capi/src/lib.rs (first difference at line {line}: \
             {:?} committed, {:?} generated); write it again with\n  \
             VIB_BLESS=1 cargo test -p vib-capi --test c_program header::\nand commit it",
            committed.lines().nth(line - 1).unwrap_or(""),
            fresh.lines().nth(line - 1).unwrap_or("")
        );
    }
}
