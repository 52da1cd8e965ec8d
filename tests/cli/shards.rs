//! `vibc sweep --shard K/N` and `--merge`: the slices of a grid, each run
//! by its own process as a job array would, joined into the table the
//! whole sweep writes, to the byte; and the merges that must be refused
//! (a slice of another model, grid or experiment, a slice missing).

use super::vibc_in;

#[test]
fn slices_run_apart_merge_into_the_whole_sweep() {
    let scratch = tempfile::tempdir().expect("temp dir");
    // The model is given relative to the repository: run in a folder of it.
    let dir = scratch.path().join("run");
    std::fs::create_dir(&dir).expect("folder");
    let example = super::root().join("examples/spring_mass_damper.vib");
    let example = example.to_str().expect("utf-8 path");
    let sweep = |extra: &[&str]| {
        let mut args = vec![
            "sweep",
            example,
            "--param",
            "springDamper.c=600:1400:9",
            "--param",
            "springDamper.d=80,120",
            "--metric",
            "amplitude(mass.s, 3)",
            "--stop-time",
            "30",
        ];
        args.extend(extra);
        vibc_in(&dir, &args)
    };
    let (code, out, err) = sweep(&["--out", "whole.csv", "--plot", "whole.svg"]);
    assert_eq!(code, 0, "{out}{err}");
    for k in 1..=4 {
        let (shard, out) = (format!("{k}/4"), format!("part{k}.json"));
        let (code, stdout, err) = sweep(&["--shard", &shard, "--out", &out]);
        assert_eq!(code, 0, "{stdout}{err}");
        assert!(stdout.contains(&format!("slice {k}/4 of the grid")), "{stdout}");
    }
    let merge = |files: &[&str]| {
        let mut args = vec!["sweep", "--merge"];
        args.extend(files);
        args.extend(["--out", "merged.csv", "--plot", "merged.svg"]);
        vibc_in(&dir, &args)
    };
    let (code, out, err) = merge(&["part3.json", "part1.json", "part4.json", "part2.json"]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("18 runs merged from 4 slices"), "{out}");
    let whole = std::fs::read_to_string(dir.join("whole.csv")).expect("written");
    let merged = std::fs::read_to_string(dir.join("merged.csv")).expect("written");
    assert_eq!(merged, whole, "the merged table is the whole sweep's");
    assert!(std::fs::read_to_string(dir.join("merged.svg")).expect("drawn").contains("<svg"));
    // And it is right: each row's amplitude against the closed form.
    for line in merged.lines().skip(1) {
        let f: Vec<f64> = line.split(',').take(3).map(|x| x.parse().expect("a number")).collect();
        let (k, d, x) = (f[0], f[1], f[2]);
        let closed = amplitude_with(k, d);
        assert!((x - closed).abs() < 1e-4 * closed, "k = {k}, d = {d}: {x} against {closed}");
    }

    // Slices of another model (an edited copy), another experiment (a
    // run-time value set, a tolerance), or missing.
    let source = std::fs::read_to_string(example).expect("the example");
    let heavier = dir.join("heavier.vib");
    std::fs::write(&heavier, source.replace("mass(m = 10", "mass(m = 11")).expect("written");
    let mut args: Vec<&str> = vec!["sweep", heavier.to_str().expect("utf-8 path")];
    args.extend(["--param", "springDamper.c=600:1400:9", "--param", "springDamper.d=80,120"]);
    args.extend(["--metric", "amplitude(mass.s, 3)", "--stop-time", "30", "--shard", "4/4", "--out", "heavier.json"]);
    let (code, _, err) = vibc_in(&dir, &args);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = merge(&["part1.json", "part2.json", "part3.json", "heavier.json"]);
    assert_eq!(code, 1);
    assert!(err.contains("`heavier.json` is a slice of a sweep of another model"), "{err}");
    for (name, extra) in [("tighter.json", ["--tol", "1e-9"]), ("set.json", ["--set", "mass.m=11"])] {
        let (code, _, err) = sweep(&["--shard", "4/4", "--out", name, extra[0], extra[1]]);
        assert_eq!(code, 0, "{err}");
        let (code, _, err) = merge(&["part1.json", "part2.json", "part3.json", name]);
        assert_eq!(code, 1);
        assert!(err.contains(&format!("`{name}` is a slice of another grid than `part1.json`")), "{err}");
    }
    let (code, _, err) = merge(&["part1.json", "part2.json", "part4.json"]);
    assert_eq!(code, 1);
    assert!(err.contains("the slice 3/4 is missing"), "{err}");
    // A slice is JSON (it carries the fingerprints).
    let (code, _, err) = sweep(&["--shard", "1/4", "--out", "part1.csv"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("a slice is written as JSON"), "{err}");
}

/// The steady amplitude of Example 1 (m = 10, F0 = 100, ω = 8.16) with
/// stiffness k and damping d, derived here: x = X cos(ωt − θ) in
/// m x'' + d x' + k x = F0 cos ωt gives X = F0/√((k − mω²)² + (dω)²).
fn amplitude_with(k: f64, d: f64) -> f64 {
    let (m, f0, w) = (10.0f64, 100.0f64, 8.16f64);
    f0 / ((k - m * w * w).powi(2) + (d * w).powi(2)).sqrt()
}
