//! The files a command writes: checked before any work is done, so that a
//! simple mistake in a path never costs a finished run.
//!
//! In: the paths given on the command line (or the defaults) and the kinds
//! each may be. Out: `Ok` or an error message (E0506) saying what is wrong
//! with the path: an unknown extension, a missing directory, a path under a
//! regular file, a directory given as the file, a file that cannot be
//! opened for writing. A path that can be written is left as it was (a
//! file the check created to try is removed again).
//!
//! Must not: write anything that stays, or decide exit codes (the command
//! does: a bad path is a usage error, exit 2).

use std::path::Path;

/// Can `path` be written as one of `kinds` (extensions, lower case)?
/// `what` names the option in messages (`--out`).
pub fn check(path: &Path, kinds: &[&str], what: &str) -> Result<(), String> {
    let shown = path.display();
    let ext = crate::plot::extension(path);
    if !ext.as_deref().is_some_and(|e| kinds.contains(&e)) {
        let list = kinds.iter().map(|k| format!(".{k}")).collect::<Vec<_>>().join(" or ");
        let got = ext.map(|e| format!("`.{e}`")).unwrap_or_else(|| "no extension".into());
        return Err(format!("{what} `{shown}`: the file must end in {list} (it has {got})"));
    }
    if path.is_dir() {
        return Err(format!("{what} `{shown}` is a directory; give a file name"));
    }
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    // A parent that is a regular file (or a file on the way to it).
    if let Some(file) = parent.ancestors().find(|a| !a.as_os_str().is_empty() && a.is_file()) {
        return Err(format!("{what} `{shown}`: `{}` is a file, not a directory", file.display()));
    }
    if !parent.is_dir() {
        return Err(format!("{what} `{shown}`: the directory `{}` does not exist", parent.display()));
    }
    let existed = path.exists();
    match std::fs::OpenOptions::new().write(true).create(true).truncate(false).open(path) {
        Ok(_) => {
            if !existed {
                let _ = std::fs::remove_file(path);
            }
            Ok(())
        }
        Err(e) => Err(format!("{what} `{shown}` cannot be written: {e}")),
    }
}

/// About how many bytes a CSV of `points` rows and `columns` variables
/// takes (a shortest round-trip double is up to 24 characters; 18 is
/// typical of simulation output).
pub fn estimated_csv_bytes(points: f64, columns: usize) -> f64 {
    points * (columns as f64 + 1.0) * 19.0
}

/// The size above which a run warns before it starts (W0504).
pub const LARGE_OUTPUT: f64 = 100e6;

#[cfg(test)]
mod tests {
    use super::*;

    /// Each kind of bad path fails for root too (permission bits do not
    /// stop root's writes), and leaves nothing behind.
    #[test]
    fn bad_paths_are_refused_before_anything_is_written() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path().to_path_buf();
        let file = dir.join("a.csv");
        std::fs::write(&file, "x").unwrap();
        let cases = [
            (dir.join("missing/r.csv"), "does not exist"),
            (file.join("r.csv"), "is a file, not a directory"),
            (dir.join("r.xlsx"), "must end in .csv or .json"),
            (dir.join("r"), "no extension"),
        ];
        for (path, why) in &cases {
            let e = check(path, &["csv", "json"], "--out").expect_err(&path.display().to_string());
            assert!(e.contains(why), "{}: {e}", path.display());
        }
        let sub = dir.join("sub.csv");
        std::fs::create_dir_all(&sub).unwrap();
        assert!(check(&sub, &["csv"], "--out").unwrap_err().contains("is a directory"));
        let fresh = dir.join("fresh.json");
        assert!(check(&fresh, &["csv", "json"], "--out").is_ok());
        assert!(!fresh.exists(), "the check leaves no file behind");
        assert!(check(&file, &["csv"], "--out").is_ok());
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "x", "an existing file is not truncated by the check");
    }
}
