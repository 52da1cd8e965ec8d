//! Libraries on disk, as the Modelica specification (§13.4) lays them out.
//!
//! In: the directories of `MODELICAPATH` and the `--lib` arguments. Out:
//! where a top-level class lives ([`Location`]: a `.mo` file, or a package
//! directory holding `package.mo`), the children of a package directory in
//! their `package.order` order, and the library root of a file inside a
//! library. Must not: parse, resolve names, or write anything (libraries
//! are often read-only).

use std::path::{Path, PathBuf};

/// Where a class is stored.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Location {
    /// A file that defines one class (`Name.mo`).
    File(PathBuf),
    /// A directory with `package.mo` that defines the package and may hold
    /// more classes as files and subdirectories.
    Dir(PathBuf),
}

impl Location {
    /// The file to parse for this class.
    pub fn file(&self) -> PathBuf {
        match self {
            Location::File(f) => f.clone(),
            Location::Dir(d) => d.join("package.mo"),
        }
    }
}

/// The places libraries are searched, in order: the libraries given one by
/// one (`--lib DIR`, `--lib FILE.mo`), then the directories that contain
/// libraries (`--lib` directories without `package.mo`, then the entries of
/// `MODELICAPATH`).
#[derive(Clone, Debug, Default)]
pub struct LibraryPath {
    /// Top-level name → where it is.
    pub libraries: Vec<(String, Location)>,
    /// Directories whose entries are libraries.
    pub roots: Vec<PathBuf>,
    /// `--lib` arguments that name nothing on disk (an error for the
    /// compilation to report; `MODELICAPATH` entries that do not exist are
    /// skipped silently, as other tools do).
    pub missing: Vec<PathBuf>,
}

impl LibraryPath {
    /// The search path from `--lib` arguments and the value of
    /// `MODELICAPATH` (colon-separated; empty entries are skipped).
    pub fn new(libs: &[PathBuf], modelicapath: Option<&str>) -> LibraryPath {
        let mut path = LibraryPath::default();
        for lib in libs {
            path.add_lib(lib);
        }
        for entry in modelicapath.unwrap_or("").split(':').filter(|e| !e.is_empty()) {
            path.roots.push(PathBuf::from(entry));
        }
        path
    }

    /// Adds one `--lib` argument: a library directory, a library file, or
    /// a directory of libraries.
    pub fn add_lib(&mut self, lib: &Path) {
        if !lib.exists() {
            self.missing.push(lib.to_path_buf());
        } else if lib.is_dir() && lib.join("package.mo").is_file() {
            if let Some(name) = lib.file_name().map(|n| unversioned(&n.to_string_lossy()).0.to_string()) {
                self.libraries.push((name, Location::Dir(lib.to_path_buf())));
            }
        } else if lib.extension().is_some_and(|e| e == "mo") {
            if let Some(stem) = lib.file_stem() {
                let name = unversioned(&stem.to_string_lossy()).0.to_string();
                self.libraries.push((name, Location::File(lib.to_path_buf())));
            }
        } else {
            self.roots.push(lib.to_path_buf());
        }
    }

    /// Puts a directory of libraries first (the root of the library a
    /// compiled file belongs to).
    pub fn prepend_root(&mut self, dir: PathBuf) {
        self.roots.insert(0, dir);
    }

    /// Where the top-level class `name` is, preferring `version` (from a
    /// `uses` annotation) when given: first a library given by itself,
    /// then in each root `Name VERSION` or `Name`, then (no version asked
    /// for, or not found) `Name`, then the highest `Name X.Y.Z`.
    pub fn find(&self, name: &str, version: Option<&str>) -> Option<Location> {
        if let Some((_, loc)) = self.libraries.iter().find(|(n, _)| n == name) {
            return Some(loc.clone());
        }
        if let Some(v) = version {
            for root in &self.roots {
                if let Some(loc) = entry(root, &format!("{name} {v}")) {
                    return Some(loc);
                }
            }
        }
        for root in &self.roots {
            if let Some(loc) = entry(root, name) {
                return Some(loc);
            }
        }
        let mut best: Option<(Vec<u64>, Location)> = None;
        for root in &self.roots {
            let Ok(dir) = std::fs::read_dir(root) else { continue };
            for e in dir.flatten() {
                let file = e.file_name().to_string_lossy().into_owned();
                let stem = file.strip_suffix(".mo").unwrap_or(&file);
                let (base, ver) = unversioned(stem);
                let Some(ver) = ver.filter(|_| base == name) else { continue };
                let Some(loc) = entry(root, stem) else { continue };
                let key = version_key(ver);
                if best.as_ref().is_none_or(|(k, _)| key > *k) {
                    best = Some((key, loc));
                }
            }
        }
        best.map(|(_, loc)| loc)
    }

    /// Every place searched, for the error that says a class was not found.
    pub fn describe(&self) -> String {
        let mut parts: Vec<String> = self.libraries.iter().map(|(_, l)| l.file().display().to_string()).collect();
        parts.extend(self.roots.iter().map(|r| r.display().to_string()));
        parts.join(", ")
    }

    pub fn is_empty(&self) -> bool {
        self.libraries.is_empty() && self.roots.is_empty()
    }
}

/// `root/name/package.mo` or `root/name.mo`.
fn entry(root: &Path, name: &str) -> Option<Location> {
    let dir = root.join(name);
    if dir.join("package.mo").is_file() {
        return Some(Location::Dir(dir));
    }
    let file = root.join(format!("{name}.mo"));
    file.is_file().then_some(Location::File(file))
}

/// `"Modelica 4.0.0"` → (`"Modelica"`, `Some("4.0.0")`).
pub fn unversioned(s: &str) -> (&str, Option<&str>) {
    match s.split_once(' ') {
        Some((name, v)) if !v.is_empty() => (name, Some(v.trim())),
        _ => (s, None),
    }
}

/// `"4.0.10"` → `[4, 0, 10]`, so versions compare numerically.
fn version_key(v: &str) -> Vec<u64> {
    v.split(['.', '-', '+']).map(|p| p.parse::<u64>().unwrap_or(0)).collect()
}

/// The classes stored in a package directory besides `package.mo`: each
/// `Name.mo` file and each subdirectory with a `package.mo`, in `order`
/// (the directory's [`package_order`]; names it does not list follow,
/// sorted).
pub fn children(dir: &Path, order: &[String]) -> Vec<(String, Location)> {
    let mut found: Vec<(String, Location)> = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let path = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if path.is_dir() {
                if path.join("package.mo").is_file() {
                    found.push((name, Location::Dir(path)));
                }
            } else if let Some(stem) = name.strip_suffix(".mo") {
                if stem != "package" {
                    found.push((stem.to_string(), Location::File(path)));
                }
            }
        }
    }
    found.sort_by(|a, b| a.0.cmp(&b.0));
    found.sort_by_key(|(n, _)| order.iter().position(|o| o == n).unwrap_or(usize::MAX));
    found
}

/// The names listed in `dir/package.order`, one per line.
pub fn package_order(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("package.order"))
        .map(|t| t.lines().map(|l| l.trim().to_string()).filter(|l| !l.is_empty()).collect())
        .unwrap_or_default()
}

/// For a file inside a library (its directory holds a `package.mo`, and so
/// on upwards), the directory that holds the library and the full name of
/// the class the file defines: for `…/msl/Modelica/Mechanics/Rotational/
/// Examples/First.mo`, (`…/msl`, `Modelica.Mechanics.Rotational.Examples.First`).
/// `None` for a file that is not in a package directory.
pub fn library_root_of(file: &Path) -> Option<(PathBuf, String)> {
    let file = std::fs::canonicalize(file).ok()?;
    let (top, _) = top_package_dir(&file)?;
    let root = top.parent()?.to_path_buf();
    let mut names: Vec<String> = file
        .parent()?
        .strip_prefix(&root)
        .ok()?
        .iter()
        .map(|c| unversioned(&c.to_string_lossy()).0.to_string())
        .collect();
    let stem = file.file_stem()?.to_string_lossy().into_owned();
    if stem != "package" {
        names.push(stem);
    }
    Some((root, names.join(".")))
}

/// The directory of the top-level package that `file` belongs to, and
/// that package's name (`…/msl/Modelica`, `Modelica`); `None` for a file
/// outside a package directory.
pub fn top_package_dir(file: &Path) -> Option<(PathBuf, String)> {
    let file = std::fs::canonicalize(file).ok()?;
    let mut dir = file.parent()?.to_path_buf();
    if !dir.join("package.mo").is_file() {
        return None;
    }
    while dir.parent().is_some_and(|p| p.join("package.mo").is_file()) {
        dir = dir.parent()?.to_path_buf();
    }
    let name = unversioned(&dir.file_name()?.to_string_lossy()).0.to_string();
    Some((dir, name))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(p: &Path) {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, "").unwrap();
    }

    #[test]
    fn versions_are_split_and_compared_numerically() {
        assert_eq!(unversioned("Modelica 4.0.0"), ("Modelica", Some("4.0.0")));
        assert_eq!(unversioned("Modelica"), ("Modelica", None));
        assert!(version_key("4.0.10") > version_key("4.0.9"));
    }

    #[test]
    fn find_prefers_the_asked_version_then_unversioned_then_the_highest() {
        let t = tempfile::tempdir().unwrap();
        let root = t.path();
        touch(&root.join("Lib 1.2.0/package.mo"));
        touch(&root.join("Lib 1.10.0/package.mo"));
        let path = LibraryPath::new(&[], Some(&root.display().to_string()));
        assert_eq!(path.find("Lib", None), Some(Location::Dir(root.join("Lib 1.10.0"))));
        assert_eq!(path.find("Lib", Some("1.2.0")), Some(Location::Dir(root.join("Lib 1.2.0"))));
        touch(&root.join("Lib.mo"));
        assert_eq!(path.find("Lib", None), Some(Location::File(root.join("Lib.mo"))));
        assert_eq!(path.find("Other", None), None);
    }

    #[test]
    fn children_follow_package_order_then_sorted() {
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("P");
        touch(&p.join("package.mo"));
        touch(&p.join("B.mo"));
        touch(&p.join("A.mo"));
        touch(&p.join("Sub/package.mo"));
        touch(&p.join("NotAPackage/x.mo"));
        std::fs::write(p.join("package.order"), "Sub\nInline\nB\n").unwrap();
        let names: Vec<String> = children(&p, &package_order(&p)).into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, ["Sub", "B", "A"]);
    }

    #[test]
    fn a_file_in_a_library_knows_its_root_and_full_name() {
        let t = tempfile::tempdir().unwrap();
        let root = t.path().canonicalize().unwrap();
        touch(&root.join("Lib 2.0/package.mo"));
        touch(&root.join("Lib 2.0/Sub/package.mo"));
        touch(&root.join("Lib 2.0/Sub/M.mo"));
        touch(&root.join("loose.mo"));
        assert_eq!(library_root_of(&root.join("Lib 2.0/Sub/M.mo")), Some((root.clone(), "Lib.Sub.M".to_string())));
        assert_eq!(library_root_of(&root.join("Lib 2.0/Sub/package.mo")), Some((root.clone(), "Lib.Sub".to_string())));
        assert_eq!(library_root_of(&root.join("loose.mo")), None);
    }
}
