//! External C code through the embedding API: a compiled model saved as
//! JSON names its C interface and where the code is, and a process that
//! loads the JSON with an empty cache builds the library from the sources
//! again. The cache is a fresh folder under `target/`.

use crate::compiled::Compiled;

const C_CODE: &str = "double cube(double x) { return x * x * x; }\n";

const MODEL: &str = r##"
model Cubic
  function cube
    input Real x;
    output Real y;
  external "C" y = cube(x) annotation(Include = "#include \"cube.c\"");
  end cube;
  Real w(start = 1, fixed = true);
equation
  der(w) = -cube(w);
  annotation(experiment(StopTime = 2, Interval = 0.25, Tolerance = 1e-10));
end Cubic;
"##;

#[test]
fn a_model_saved_as_json_rebuilds_its_c_code_from_the_sources_into_an_empty_cache() {
    let sources = tempfile::tempdir().expect("tempdir");
    std::fs::write(sources.path().join("cube.c"), C_CODE).expect("write");
    let file = sources.path().join("Cubic.vib");
    std::fs::write(&file, MODEL).expect("write");
    let compiled = Compiled::from_source(file.to_str().expect("utf-8"), MODEL).expect("compiles");
    let json = compiled.to_json();
    assert!(json.contains("\"c_name\":\"cube\""), "the JSON names the C function");
    let cache = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/test-cache/runtime-json");
    let _ = std::fs::remove_dir_all(&cache);
    super::use_cache_dir(cache.clone());
    let loaded = Compiled::from_json(&json).expect("loads");
    let results = loaded.simulate(&loaded.experiment()).expect("runs");
    let built: Vec<_> = std::fs::read_dir(cache.join("lib")).expect("the cache has a lib folder").flatten().collect();
    assert_eq!(built.len(), 1, "one library built: {built:?}");
    let w = results.column("w").expect("w");
    for (t, x) in results.times.iter().zip(w) {
        // der(w) = −w³, w(0) = 1: w = 1/√(1 + 2t).
        assert!((x - 1.0 / (1.0 + 2.0 * t).sqrt()).abs() < 1e-7, "w at {t}: {x}");
    }
}
