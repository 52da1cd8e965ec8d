//! Building a model's external C code into a shared library, cached.
//!
//! In: the generated C interface of a model (`shim.rs`) and the
//! `Library`/`IncludeDirectory`/`LibraryDirectory` annotations of its
//! external functions. Out: the path of a shared library in the cache
//! (`$VIBC_CACHE_DIR`, else `$XDG_CACHE_HOME/vibc`, else
//! `~/.cache/vibc`), built with the system C compiler (`$CC`, else `cc`)
//! when it is not there: each library source is compiled once into an
//! object (`obj/<hash>.o`, keyed by the compiler, its flags, the source
//! and the headers beside it), the model's library linked from them
//! (`lib/<hash>.so`, keyed by everything it is made of). Files are
//! written under a temporary name and renamed, so processes that build
//! at the same time do not see half a file.
//!
//! A `Library` name `L` is, in this order: a prebuilt `libL.so` or
//! `libL.a` in the `LibraryDirectory` (or its `linux64` folder), linked
//! as it is; the C sources of `L` in the `IncludeDirectory`: `L.c`, the
//! `*.c` of a folder `L` (zlib), and for the Modelica Standard Library
//! the files its `Resources/C-Sources/readme.txt` lists for `L`; or a
//! system library (`-lL`) when neither exists (`lapack`, `m`).
//!
//! Must not: write anywhere but the cache; build twice what the cache
//! holds.

use super::{error, ExternalError};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The cache an embedding application chose ([`use_cache_dir`]).
fn chosen() -> &'static std::sync::Mutex<Option<PathBuf>> {
    static CHOSEN: OnceLock<std::sync::Mutex<Option<PathBuf>>> = OnceLock::new();
    CHOSEN.get_or_init(Default::default)
}

/// Keeps built code in `dir` from now on in this process, whatever the
/// environment says (for embedding applications and tests).
pub fn use_cache_dir(dir: PathBuf) {
    *chosen().lock().unwrap_or_else(|e| e.into_inner()) = Some(dir);
}

/// Where built code is kept: the directory [`use_cache_dir`] chose, else
/// `$VIBC_CACHE_DIR`, else `$XDG_CACHE_HOME/vibc`, else `~/.cache/vibc`.
pub fn cache_dir() -> PathBuf {
    if let Some(d) = chosen().lock().unwrap_or_else(|e| e.into_inner()).clone() {
        return d;
    }
    let from = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from);
    from("VIBC_CACHE_DIR")
        .or_else(|| from("XDG_CACHE_HOME").map(|d| d.join("vibc")))
        .or_else(|| from("HOME").map(|h| h.join(".cache").join("vibc")))
        .unwrap_or_else(|| std::env::temp_dir().join("vibc-cache"))
}

/// The C compiler and what identifies it (its `--version` output).
fn compiler() -> Result<&'static (String, String), ExternalError> {
    static CC: OnceLock<Result<(String, String), ExternalError>> = OnceLock::new();
    CC.get_or_init(|| {
        let cc = std::env::var("CC").ok().filter(|c| !c.is_empty()).unwrap_or_else(|| "cc".into());
        let out = Command::new(&cc).arg("--version").output().map_err(|e| {
            error(format!(
                "the C compiler `{cc}` could not be run ({e}): external C code needs one (install gcc, or set CC)"
            ))
        })?;
        Ok((cc, String::from_utf8_lossy(&out.stdout).into_owned()))
    })
    .as_ref()
    .map_err(Clone::clone)
}

/// The flags every object is compiled with.
const CFLAGS: &[&str] = &["-O2", "-fPIC", "-w", "-std=gnu11"];

/// What the model's library is made of.
#[derive(Debug, Default)]
pub struct Recipe {
    /// C sources of the libraries, with the include directories and
    /// defines each needs.
    pub sources: Vec<Source>,
    /// Prebuilt libraries and system libraries: linker arguments.
    pub link: Vec<String>,
    /// Include directories of the generated interface.
    pub includes: Vec<PathBuf>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Source {
    pub file: PathBuf,
    pub includes: Vec<PathBuf>,
    pub defines: Vec<String>,
}

/// The C sources of the Modelica Standard Library's libraries, as its
/// `Resources/C-Sources/readme.txt` lists them (besides `L.c` itself),
/// with the defines its build projects give them (the dummy `usertab`,
/// which a user's own `usertab` overrides, is a weak symbol).
fn msl_sources(library: &str) -> &'static [(&'static str, &'static [&'static str])] {
    match library {
        "ModelicaExternalC" => &[
            ("ModelicaFFT.c", &[]),
            ("ModelicaInternal.c", &[]),
            ("ModelicaRandom.c", &[]),
            ("ModelicaStrings.c", &[]),
        ],
        "ModelicaStandardTables" => &[("ModelicaStandardTablesUsertab.c", &["DUMMY_FUNCTION_USERTAB"])],
        "ModelicaMatIO" => &[("snprintf.c", &[])],
        _ => &[],
    }
}

impl Recipe {
    /// Adds library `name` of a function whose annotations give these
    /// directories.
    pub fn add_library(&mut self, name: &str, include_dir: Option<&Path>, library_dir: Option<&Path>) {
        if let Some(dir) = library_dir {
            for d in [dir.join("linux64"), dir.to_path_buf()] {
                for file in [format!("lib{name}.so"), format!("lib{name}.a")] {
                    let p = d.join(&file);
                    if p.is_file() {
                        let arg = p.to_string_lossy().into_owned();
                        if !self.link.contains(&arg) {
                            self.link.push(arg);
                        }
                        return;
                    }
                }
            }
        }
        let mut files: Vec<(PathBuf, &[&str])> = Vec::new();
        if let Some(dir) = include_dir {
            let own = dir.join(format!("{name}.c"));
            if own.is_file() {
                files.push((own, &[]));
            }
            for (extra, defines) in msl_sources(name) {
                let p = dir.join(extra);
                if p.is_file() {
                    files.push((p, defines));
                }
            }
            let folder = dir.join(name);
            if folder.is_dir() {
                let mut cs: Vec<PathBuf> = std::fs::read_dir(&folder)
                    .into_iter()
                    .flatten()
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| p.extension().is_some_and(|x| x == "c"))
                    .collect();
                cs.sort();
                files.extend(cs.into_iter().map(|c| (c, &[][..])));
            }
        }
        if files.is_empty() {
            let arg = format!("-l{name}");
            if !self.link.contains(&arg) {
                self.link.push(arg);
            }
            return;
        }
        let dir = include_dir.map(Path::to_path_buf);
        for (file, defines) in files {
            if self.sources.iter().any(|s| s.file == file) {
                continue;
            }
            let mut includes: Vec<PathBuf> = dir.iter().cloned().collect();
            if let Some(parent) = file.parent().filter(|p| Some(*p) != dir.as_deref()) {
                includes.push(parent.to_path_buf());
            }
            let defines = defines.iter().map(|d| d.to_string()).collect();
            self.sources.push(Source { file, includes, defines });
        }
    }

    /// MSL's MAT-file reader reads compressed (v7) files when zlib is
    /// there: with zlib among the sources, it is compiled with
    /// `HAVE_ZLIB=1` and zlib's headers.
    pub fn finish(&mut self) {
        let zlib: Option<PathBuf> = self
            .sources
            .iter()
            .find(|s| s.file.parent().is_some_and(|p| p.ends_with("zlib")))
            .and_then(|s| s.file.parent().map(Path::to_path_buf));
        if let Some(z) = zlib {
            for s in &mut self.sources {
                if s.file.file_name().is_some_and(|n| n == "ModelicaMatIO.c") {
                    s.defines.push("HAVE_ZLIB=1".into());
                    s.includes.push(z.clone());
                }
            }
        }
    }
}

fn hex(d: impl AsRef<[u8]>) -> String {
    d.as_ref().iter().map(|b| format!("{b:02x}")).collect()
}

/// The files of `dirs` a compilation may read: their headers (with
/// `sources`, their C files too: an `Include` annotation may include a
/// `.c` file), by name and content, sorted.
fn hash_files(dirs: &[&Path], h: &mut Sha256, sources: bool) {
    let mut dirs = dirs.to_vec();
    dirs.sort();
    dirs.dedup();
    for d in dirs {
        let mut files: Vec<PathBuf> = std::fs::read_dir(d)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "h" || (sources && x == "c")))
            .collect();
        files.sort();
        for f in files {
            h.update(f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
            h.update(std::fs::read(&f).unwrap_or_default());
        }
    }
}

/// Runs the compiler; its messages on failure.
fn run(cmd: &mut Command, what: &str) -> Result<(), ExternalError> {
    let out = cmd.output().map_err(|e| error(format!("{what}: the C compiler could not be run: {e}")))?;
    if out.status.success() {
        return Ok(());
    }
    let text = String::from_utf8_lossy(&out.stderr);
    let shown: Vec<&str> =
        text.lines().filter(|l| l.contains("error") || l.contains("undefined reference")).take(12).collect();
    let shown = if shown.is_empty() { text.lines().take(12).collect() } else { shown };
    Err(error(format!("{what} failed:\n{}", shown.join("\n"))))
}

/// Writes through a temporary file and a rename.
fn publish(built: &Path, target: &Path) -> Result<(), ExternalError> {
    std::fs::rename(built, target).map_err(|e| error(format!("cannot move {} into the cache: {e}", built.display())))
}

fn temp_name(target: &Path) -> PathBuf {
    static COUNT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = COUNT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    target.with_extension(format!("tmp{}-{n}", std::process::id()))
}

/// An object of the cache: `source` compiled.
fn object(cache: &Path, cc: &(String, String), source: &Source) -> Result<PathBuf, ExternalError> {
    let text = std::fs::read(&source.file).map_err(|e| error(format!("cannot read {}: {e}", source.file.display())))?;
    let mut h = Sha256::new();
    h.update(&cc.1);
    h.update(CFLAGS.join(" "));
    h.update(source.defines.join(" "));
    h.update(&text);
    // The headers beside it and in its include directories.
    let dirs: Vec<&Path> = source.includes.iter().map(PathBuf::as_path).chain(source.file.parent()).collect();
    hash_files(&dirs, &mut h, false);
    let target = cache.join("obj").join(format!("{}.o", hex(h.finalize())));
    if target.is_file() {
        return Ok(target);
    }
    let tmp = temp_name(&target);
    let mut cmd = Command::new(&cc.0);
    cmd.args(CFLAGS).arg("-c").arg(&source.file).arg("-o").arg(&tmp);
    for i in &source.includes {
        cmd.arg("-I").arg(i);
    }
    for d in &source.defines {
        cmd.arg(format!("-D{d}"));
    }
    run(&mut cmd, &format!("compiling {}", source.file.display()))?;
    publish(&tmp, &target)?;
    Ok(target)
}

/// The shared library of a model: `interface` (the generated C) with
/// vibc's utilities and the recipe's libraries. Returns its path.
pub fn library(interface: &str, recipe: &Recipe) -> Result<PathBuf, ExternalError> {
    let cc = compiler()?;
    let cache = cache_dir();
    for d in ["obj", "lib", "src"] {
        std::fs::create_dir_all(cache.join(d))
            .map_err(|e| error(format!("cannot create the cache directory {}: {e}", cache.join(d).display())))?;
    }
    // vibc's own C, kept in the cache for the compiler to read.
    let own = cache.join("src").join(hex(Sha256::digest(format!("{UTILITIES}{UTILITIES_H}"))));
    std::fs::create_dir_all(&own).map_err(|e| error(format!("cannot create {}: {e}", own.display())))?;
    for (name, text) in [("vibc_utilities.c", UTILITIES), ("ModelicaUtilities.h", UTILITIES_H)] {
        let p = own.join(name);
        if !p.is_file() {
            let tmp = temp_name(&p);
            std::fs::write(&tmp, text).map_err(|e| error(format!("cannot write {}: {e}", tmp.display())))?;
            publish(&tmp, &p)?;
        }
    }
    // Two at a time: the machine's cores, without starving the run.
    let objects: Vec<Result<PathBuf, ExternalError>> = {
        let chunks: Vec<&[Source]> = recipe.sources.chunks(recipe.sources.len().div_ceil(2).max(1)).collect();
        std::thread::scope(|s| {
            let handles: Vec<_> = chunks
                .iter()
                .map(|chunk| s.spawn(|| chunk.iter().map(|src| object(&cache, cc, src)).collect::<Vec<_>>()))
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().unwrap_or_else(|_| vec![Err(error("a compile thread panicked"))]))
                .collect()
        })
    };
    let objects: Vec<PathBuf> = objects.into_iter().collect::<Result<_, _>>()?;
    let mut h = Sha256::new();
    h.update(&cc.1);
    h.update(interface);
    h.update(UTILITIES);
    h.update(UTILITIES_H);
    for i in &recipe.includes {
        h.update(i.to_string_lossy().as_bytes());
    }
    hash_files(&recipe.includes.iter().map(PathBuf::as_path).collect::<Vec<_>>(), &mut h, true);
    for o in &objects {
        h.update(o.to_string_lossy().as_bytes());
    }
    for l in &recipe.link {
        h.update(l);
    }
    let key = hex(h.finalize());
    let target = cache.join("lib").join(format!("{key}.so"));
    if target.is_file() {
        return Ok(target);
    }
    let shim = cache.join("src").join(format!("{key}.c"));
    std::fs::write(&shim, interface).map_err(|e| error(format!("cannot write {}: {e}", shim.display())))?;
    let tmp = temp_name(&target);
    let mut cmd = Command::new(&cc.0);
    // `-z defs`: a C function defined nowhere is the linker's error, by name.
    cmd.args(["-O1", "-fPIC", "-shared", "-std=gnu11", "-Wl,-z,defs"])
        .arg("-o")
        .arg(&tmp)
        .arg(&shim)
        .arg(own.join("vibc_utilities.c"));
    for i in &recipe.includes {
        cmd.arg("-I").arg(i);
    }
    cmd.arg("-I").arg(&own);
    cmd.args(&objects).args(&recipe.link).arg("-lm");
    run(&mut cmd, "compiling the model's external C code")?;
    publish(&tmp, &target)?;
    Ok(target)
}

/// vibc's `ModelicaUtilities.h` functions, compiled into every library.
pub const UTILITIES: &str = include_str!("vibc_utilities.c");
/// The header the generated code and user code without one include.
pub const UTILITIES_H: &str = include_str!("ModelicaUtilities.h");
