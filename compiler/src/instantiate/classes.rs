//! The class table: every class the compilation has seen, with its lexical
//! parent, and name lookup as Modelica does it (enclosing scopes outwards,
//! imports, then the global scope).
//!
//! In: the parsed user file, the embedded vibc library, and a
//! [`LibraryPath`] of Modelica libraries on disk. Out: [`ClassId`]s and
//! lookups. Libraries are loaded lazily: a class stored in its own file
//! (or a package directory's `package.mo`) is read and parsed the first
//! time a name inside it is looked up; the files read, their diagnostics
//! and their source texts are collected here and handed back with
//! [`Classes::finish`]. Must not: instantiate, or read any file that no
//! lookup asked for.
//!
//! The global scope is, in order: the top-level classes of the user's
//! file, the libraries of the path (`Modelica`, a user's own), and last
//! vibc's own library (`Translational`, `Rotational`, `Blocks`,
//! `Multibody`). vibc's library is visible only from the user's file and
//! from itself, never from inside a Modelica library, so that it cannot
//! shadow a class of MSL.

use crate::diagnostic::{did_you_mean, Diagnostic, FileId, SourceMap, Span};
use crate::library::{self, LibraryPath, Location};
use crate::syntax;
use crate::syntax::ast::*;
use std::cell::{Cell, RefCell};
use std::collections::HashMap;

#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ClassId(pub u32);

/// The built-in scalar types.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, serde::Serialize)]
pub enum Builtin {
    Real,
    Integer,
    Boolean,
    String,
    /// An enumeration type: the built-in `StateSelect` and
    /// `AssertionLevel`. Its values are compile-time literals; a parameter
    /// of such a type is structural and not a flat variable.
    Enumeration,
}

/// The built-in enumeration types and their literals.
pub const BUILTIN_ENUMERATIONS: &[(&str, &[&str])] =
    &[("StateSelect", &["never", "avoid", "default", "prefer", "always"]), ("AssertionLevel", &["error", "warning"])];

impl Builtin {
    pub fn name(self) -> &'static str {
        match self {
            Builtin::Real => "Real",
            Builtin::Integer => "Integer",
            Builtin::Boolean => "Boolean",
            Builtin::String => "String",
            Builtin::Enumeration => "enumeration",
        }
    }
    fn from_name(s: &str) -> Option<Builtin> {
        Some(match s {
            "Real" => Builtin::Real,
            "Integer" => Builtin::Integer,
            "Boolean" => Builtin::Boolean,
            "String" => Builtin::String,
            name if BUILTIN_ENUMERATIONS.iter().any(|(n, _)| *n == name) => Builtin::Enumeration,
            _ => return None,
        })
    }
}

/// What a type name resolves to.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum ClassRef {
    Builtin(Builtin),
    Class(ClassId),
}

/// Where a class comes from; decides what its scope can see.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Origin {
    /// The file given to the compiler.
    User,
    /// vibc's own library, embedded in the binary.
    Vibc,
    /// A Modelica library from the library path.
    Library,
}

pub struct ClassEntry<'a> {
    pub def: &'a ClassDef,
    pub parent: Option<ClassId>,
    pub full_name: String,
    pub file: FileId,
    pub origin: Origin,
    /// Nested classes by name, in declaration (or `package.order`) order;
    /// those stored in files of their own are loaded on first lookup.
    nested: RefCell<Vec<(String, Slot)>>,
}

/// A class known by name, loaded or not yet.
#[derive(Clone, Debug)]
enum Slot {
    Loaded(ClassId),
    OnDisk(Location),
    /// vibc's library file with this index in `stdlib::FILES`.
    Embedded(usize),
    /// A class of one of vibc's library packages, loaded as `FileId`:
    /// its tree as `build.rs` encoded it, decoded on first lookup.
    EmbeddedClass(FileId, &'static [u8]),
    /// Loading failed (reported once).
    Broken,
}

/// Owns the parsed files and the class entries for the lifetime of a
/// compilation; [`Classes`] borrows it, so entries can be added while
/// earlier ones are in use.
#[derive(Default)]
pub struct Store<'a> {
    asts: typed_arena::Arena<StoredDefinition>,
    entries: typed_arena::Arena<ClassEntry<'a>>,
}

/// How much of the libraries a compilation read.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct LoadStats {
    /// Files loaded: read and parsed (the user's file, library files), or
    /// for vibc's own library, its tree decoded (parsed at build time).
    pub files: usize,
    pub bytes: usize,
    /// Library classes loaded (vibc's and the libraries', nested ones
    /// included): vibc's own are decoded one by one, when first named.
    pub classes: usize,
}

/// Class lookups already answered: (scope, global, dotted name) → result.
type LookupCache = RefCell<HashMap<(Option<ClassId>, bool, String), Option<ClassRef>>>;

pub struct Classes<'a> {
    store: &'a Store<'a>,
    entries: RefCell<Vec<&'a ClassEntry<'a>>>,
    /// Top-level classes of the user's file(s).
    user_roots: Vec<(String, ClassId)>,
    /// Top-level classes found on the library path (`None`: not there).
    library_roots: RefCell<HashMap<String, Option<ClassId>>>,
    /// vibc's own library.
    vibc_roots: RefCell<Vec<(String, Slot)>>,
    path: LibraryPath,
    /// Versions asked for by `uses` annotations of the user's classes.
    uses: HashMap<String, String>,
    sources: RefCell<SourceMap>,
    diags: RefCell<Vec<Diagnostic>>,
    stats: Cell<LoadStats>,
    cache: LookupCache,
    /// Classes defined in modifiers (`redeclare model M = N`), registered
    /// once each, by the address of their definition.
    local: RefCell<HashMap<usize, ClassId>>,
    /// Classes whose base classes are being looked up: their inherited
    /// classes are not visible meanwhile (the names of base classes are
    /// looked up without them, Modelica §7.1).
    expanding: RefCell<Vec<ClassId>>,
}

impl<'a> Classes<'a> {
    /// A class table over `sources` (which already holds the user's file),
    /// searching `path` for libraries.
    pub fn new(store: &'a Store<'a>, sources: SourceMap, path: LibraryPath) -> Classes<'a> {
        let vibc_roots = crate::stdlib::FILES
            .iter()
            .enumerate()
            .map(|(i, (name, _, _, _))| {
                let stem = name.rsplit('/').next().unwrap_or(name).trim_end_matches(".vib").to_string();
                (stem, Slot::Embedded(i))
            })
            .collect();
        Classes {
            store,
            entries: RefCell::new(Vec::new()),
            user_roots: Vec::new(),
            library_roots: RefCell::new(HashMap::new()),
            vibc_roots: RefCell::new(vibc_roots),
            path,
            uses: HashMap::new(),
            sources: RefCell::new(sources),
            diags: RefCell::new(Vec::new()),
            stats: Cell::new(LoadStats::default()),
            cache: RefCell::new(HashMap::new()),
            local: RefCell::new(HashMap::new()),
            expanding: RefCell::new(Vec::new()),
        }
    }

    /// Registers a class defined in a modifier (`redeclare model M = N`)
    /// as if it were nested in `parent`, the class where the modifier is
    /// written; the same definition always gives the same class.
    pub fn add_local(&self, def: &'a ClassDef, parent: ClassId) -> ClassId {
        let key = def as *const ClassDef as usize;
        if let Some(c) = self.local.borrow().get(&key) {
            return *c;
        }
        let entry = self.get(parent);
        let id = self.add_class(def, Some(parent), entry.file, entry.origin);
        self.local.borrow_mut().insert(key, id);
        id
    }

    /// The class `name` that `class` inherits from one of its base
    /// classes (not one it defines itself), as a member of that base.
    pub fn inherited_class(&self, class: ClassId, name: &str) -> Option<ClassId> {
        self.inherited_class_in(class, name, 0)
    }

    fn inherited_class_in(&self, class: ClassId, name: &str, depth: usize) -> Option<ClassId> {
        if depth > 32 || self.expanding.borrow().contains(&class) {
            return None;
        }
        let comp = self.def(class).body.composition()?;
        self.expanding.borrow_mut().push(class);
        let mut found = None;
        for el in &comp.elements {
            let Element::Extends(x) = el else { continue };
            // The cached lookup: every class's bases are looked up once.
            let Ok(ClassRef::Class(base)) = self.lookup(Some(class), &x.base) else { continue };
            let Some(base) = self.long_class(base) else { continue };
            found = self.nested(base, name).or_else(|| self.inherited_class_in(base, name, depth + 1));
            if found.is_some() {
                break;
            }
        }
        self.expanding.borrow_mut().pop();
        found
    }

    /// The class `name` of `class`: one it defines, else one it inherits.
    pub fn member_class(&self, class: ClassId, name: &str) -> Option<ClassId> {
        let class = self.long_class(class).unwrap_or(class);
        self.nested(class, name).or_else(|| self.inherited_class(class, name))
    }

    /// The long class behind short class definitions (`package M = P;`),
    /// followed by plain lookup; a `class extends` counts as long.
    pub fn long_class(&self, class: ClassId) -> Option<ClassId> {
        let mut c = class;
        for _ in 0..32 {
            match &self.def(c).body {
                ClassBody::Short(s) => match self.find_name(self.get(c).parent, &s.base)? {
                    ClassRef::Class(next) => c = next,
                    ClassRef::Builtin(_) => return None,
                },
                ClassBody::Long(_) | ClassBody::Extends(_) => return Some(c),
                _ => return None,
            }
        }
        None
    }

    /// Registers the classes of the user's parsed file; reports duplicate
    /// names. Reads their `uses` annotations.
    pub fn add_user_file(&mut self, file: FileId, def: StoredDefinition) -> &'a StoredDefinition {
        let def: &'a StoredDefinition = self.store.asts.alloc(def);
        for class in &def.classes {
            let id = self.add_class(class, None, file, Origin::User);
            if let Some((_, prev)) = self.user_roots.iter().find(|(n, _)| *n == class.name.name) {
                let prev_span = self.get(*prev).def.name.span;
                self.report(duplicate_class(class, prev_span));
            } else {
                self.user_roots.push((class.name.name.clone(), id));
            }
            for (lib, version) in uses_annotation(class) {
                self.uses.entry(lib).or_insert(version);
            }
        }
        def
    }

    /// Does the text of some file loaded so far (the user's, a library's,
    /// vibc's own, the `--set` values) contain `word`? A cheap, safe test
    /// for a pass that only a model using some builtin needs.
    pub fn some_source_contains(&self, word: &str) -> bool {
        self.sources.borrow().files().any(|(_, f)| f.text.contains(word))
    }

    /// Counts a file parsed outside the table (the user's).
    pub fn count_parsed(&self, bytes: usize) {
        let mut s = self.stats.get();
        s.files += 1;
        s.bytes += bytes;
        self.stats.set(s);
    }

    fn report(&self, d: Diagnostic) {
        self.diags.borrow_mut().push(d);
    }

    /// Diagnostics of the files loaded so far (syntax errors, misplaced
    /// classes), moved into `diags`.
    pub fn drain_diagnostics(&self, diags: &mut Vec<Diagnostic>) {
        diags.append(&mut self.diags.borrow_mut());
    }

    /// The source texts of every file read, and how much was read.
    pub fn finish(&self) -> (SourceMap, LoadStats) {
        (std::mem::take(&mut *self.sources.borrow_mut()), self.stats.get())
    }

    pub fn stats(&self) -> LoadStats {
        self.stats.get()
    }

    /// Adds a pseudo-file (the `--set` overrides) to the sources.
    pub fn add_source(&self, name: &str, text: String) -> FileId {
        self.sources.borrow_mut().add(name, text)
    }

    /// The name (for a file read from disk, its path) of a source file.
    pub fn source_name(&self, file: FileId) -> String {
        self.sources.borrow().get(file).name.clone()
    }

    pub fn source_text(&self, file: FileId) -> String {
        self.sources.borrow().get(file).text.clone()
    }

    fn add_class(&self, def: &'a ClassDef, parent: Option<ClassId>, file: FileId, origin: Origin) -> ClassId {
        let full_name = match parent {
            Some(p) => format!("{}.{}", self.get(p).full_name, def.name.name),
            None => def.name.name.clone(),
        };
        if origin != Origin::User {
            let mut s = self.stats.get();
            s.classes += 1;
            self.stats.set(s);
        }
        let entry: &'a ClassEntry<'a> = self.store.entries.alloc(ClassEntry {
            def,
            parent,
            full_name,
            file,
            origin,
            nested: RefCell::new(Vec::new()),
        });
        let id = {
            let mut entries = self.entries.borrow_mut();
            entries.push(entry);
            ClassId(entries.len() as u32 - 1)
        };
        if let Some(comp) = def.body.composition() {
            let mut nested: Vec<(String, Slot)> = Vec::new();
            for el in &comp.elements {
                if let Element::Class(c) = el {
                    let cid = self.add_class(c, Some(id), file, origin);
                    if let Some((_, Slot::Loaded(prev))) = nested.iter().find(|(n, _)| *n == c.name.name) {
                        self.report(duplicate_class(c, self.get(*prev).def.name.span));
                    } else {
                        nested.push((c.name.name.clone(), Slot::Loaded(cid)));
                    }
                }
            }
            *entry.nested.borrow_mut() = nested;
        }
        id
    }

    /// Reads and registers the class stored at `loc`, named `name`, inside
    /// `parent` (`None`: a top-level class of a library). Checks the
    /// file's `within` clause and that it defines exactly that class.
    fn load(&self, loc: &Location, name: &str, parent: Option<ClassId>, origin: Origin) -> Option<ClassId> {
        let path = loc.file();
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) => {
                self.report(
                    Diagnostic::error("E0214", format!("cannot read `{}`: {e}", path.display()))
                        .hint("check the library's files and permissions"),
                );
                return None;
            }
        };
        self.count_parsed(text.len());
        let file = self.sources.borrow_mut().add(path.display().to_string(), text);
        let mut diags = Vec::new();
        let def = {
            let sources = self.sources.borrow();
            syntax::parse(file, &sources.get(file).text, &mut diags)
        };
        let syntax_errors = !diags.is_empty();
        for d in diags {
            self.report(d);
        }
        let def: &'a StoredDefinition = self.store.asts.alloc(def);
        let expected_within = parent.map(|p| self.get(p).full_name.clone()).unwrap_or_default();
        let within = def.within.as_ref().map(|w| w.dotted()).unwrap_or_default();
        if within != expected_within && !syntax_errors {
            let at = def.within.as_ref().map_or(Span::new(file, 0, 0), |w| w.span);
            self.report(
                Diagnostic::error(
                    "E0214",
                    format!("`{}` says `within {within};` but is stored in `{expected_within}`", path.display()),
                )
                .at(at, "does not match the folder")
                .hint(format!(
                    "a class stored in the folder of `{expected_within}` starts with `within {expected_within};`"
                )),
            );
        }
        let Some(class) = def.classes.iter().find(|c| c.name.name == name) else {
            if syntax_errors {
                // The class did not parse; the syntax error says why.
                return None;
            }
            let found: Vec<&str> = def.classes.iter().map(|c| c.name.name.as_str()).collect();
            self.report(
                Diagnostic::error("E0214", format!("`{}` should define the class `{name}`", path.display()))
                    .at(Span::new(file, 0, 0), "defines no class of that name")
                    .note(if found.is_empty() {
                        "it defines no class".to_string()
                    } else {
                        format!("it defines {}", found.join(", "))
                    })
                    .hint(format!("a library file is named after the one class it defines: `{name}.mo`")),
            );
            return None;
        };
        let id = self.add_class(class, parent, file, origin);
        if let Location::Dir(dir) = loc {
            let entry = self.get(id);
            let mut nested = entry.nested.borrow_mut();
            let order = library::package_order(dir);
            for (child, child_loc) in library::children(dir, &order) {
                if let Some((_, Slot::Loaded(inline))) = nested.iter().find(|(n, _)| *n == child) {
                    let prev = self.get(*inline).def.name.span;
                    self.report(
                        Diagnostic::error("E0204", format!("class `{child}` is defined twice"))
                            .at(prev, "defined here")
                            .note(format!("and stored in `{}`", child_loc.file().display()))
                            .hint("remove one of the two"),
                    );
                    continue;
                }
                nested.push((child, Slot::OnDisk(child_loc)));
            }
            // `package.order` may interleave inline classes and files.
            if !order.is_empty() {
                nested.sort_by_key(|(n, _)| order.iter().position(|o| o == n).unwrap_or(usize::MAX));
            }
        }
        Some(id)
    }

    /// The class behind a slot, loading it if needed.
    fn resolve_slot(&self, slot: &Slot, name: &str, parent: Option<ClassId>, origin: Origin) -> Slot {
        match slot {
            Slot::Loaded(_) | Slot::Broken => slot.clone(),
            Slot::OnDisk(loc) => self.load(loc, name, parent, origin).map_or(Slot::Broken, Slot::Loaded),
            Slot::Embedded(i) => {
                let (fname, text, tree, classes) = crate::stdlib::FILES[*i];
                self.count_parsed(text.len());
                let file = self.sources.borrow_mut().add(fname, text);
                let mut diags = Vec::new();
                // Parsed at build time; the text only if it did not parse.
                let decoded = tree.and_then(|bytes| syntax::decode(bytes, file));
                let split = decoded.is_some();
                let def = decoded.unwrap_or_else(|| syntax::parse(file, text, &mut diags));
                for d in diags {
                    self.report(d);
                }
                let def: &'a StoredDefinition = self.store.asts.alloc(def);
                let Some(c) = def.classes.iter().find(|c| c.name.name == name) else { return Slot::Broken };
                let id = self.add_class(c, None, file, Origin::Vibc);
                // The package's own classes, which build.rs took out of
                // its tree: known by name now, decoded when first named.
                if split {
                    let lazy = classes.iter().map(|(n, bytes)| (n.to_string(), Slot::EmbeddedClass(file, bytes)));
                    self.get(id).nested.borrow_mut().extend(lazy);
                }
                Slot::Loaded(id)
            }
            Slot::EmbeddedClass(file, bytes) => {
                // build.rs wrote these bytes from a clean parse, and a test
                // decodes every one: a failure here is a broken build, and
                // the lookup reports the class unknown.
                let Some(def) = syntax::decode(bytes, *file) else { return Slot::Broken };
                let def: &'a StoredDefinition = self.store.asts.alloc(def);
                match def.classes.first() {
                    Some(c) => Slot::Loaded(self.add_class(c, parent, *file, origin)),
                    None => Slot::Broken,
                }
            }
        }
    }

    pub fn get(&self, id: ClassId) -> &'a ClassEntry<'a> {
        self.entries.borrow()[id.0 as usize]
    }

    pub fn def(&self, id: ClassId) -> &'a ClassDef {
        self.get(id).def
    }

    pub fn full_name(&self, id: ClassId) -> &'a str {
        &self.get(id).full_name
    }

    /// The names of the classes nested in `id` (without loading them).
    pub fn nested_names(&self, id: ClassId) -> Vec<String> {
        self.get(id).nested.borrow().iter().map(|(n, _)| n.clone()).collect()
    }

    /// The class `name` directly inside `id`, loaded on first use.
    fn nested(&self, id: ClassId, name: &str) -> Option<ClassId> {
        let entry = self.get(id);
        let slot = entry.nested.borrow().iter().find(|(n, _)| n == name).map(|(_, s)| s.clone())?;
        if let Slot::Loaded(c) = slot {
            return Some(c);
        }
        let resolved = self.resolve_slot(&slot, name, Some(id), entry.origin);
        if let Some(s) = entry.nested.borrow_mut().iter_mut().find(|(n, _)| n == name) {
            s.1 = resolved.clone();
        }
        match resolved {
            Slot::Loaded(c) => Some(c),
            _ => None,
        }
    }

    /// Does `id` have a nested class `name` (loaded or not)?
    pub fn has_nested(&self, id: ClassId, name: &str) -> bool {
        self.get(id).nested.borrow().iter().any(|(n, _)| n == name)
    }

    /// Looks up a dotted name without building a diagnostic (`None`: not a
    /// class).
    pub fn find(&self, scope: Option<ClassId>, parts: &[&str]) -> Option<ClassRef> {
        let (first, rest) = parts.split_first()?;
        if rest.is_empty() {
            if let Some(b) = Builtin::from_name(first) {
                return Some(ClassRef::Builtin(b));
            }
        }
        let mut cur = self.lookup_first(scope, first)?;
        for p in rest {
            cur = self.nested(cur, p).or_else(|| self.member_class(cur, p))?;
        }
        Some(ClassRef::Class(cur))
    }

    /// [`Classes::find`] for a name as written (a global name `.A.B` from
    /// the top level).
    pub fn find_name(&self, scope: Option<ClassId>, name: &Name) -> Option<ClassRef> {
        if name.global {
            return self.global_from(scope, name).map(ClassRef::Class);
        }
        let parts: Vec<&str> = name.parts.iter().map(|p| p.name.as_str()).collect();
        self.find(scope, &parts)
    }

    /// The component `name` declared in `class` or inherited from one of
    /// its bases, with the class that declares it (its lexical scope).
    pub fn element(&self, class: ClassId, name: &str) -> Option<(&'a Component, ClassId)> {
        self.element_in(class, name, 0)
    }

    fn element_in(&self, class: ClassId, name: &str, depth: usize) -> Option<(&'a Component, ClassId)> {
        let class = self.long_class(class)?;
        let comp = self.def(class).body.composition()?;
        for el in &comp.elements {
            if let Element::Component(c) = el {
                if c.name.name == name {
                    return Some((c, class));
                }
            }
        }
        if depth > 32 {
            return None;
        }
        for el in &comp.elements {
            if let Element::Extends(x) = el {
                if let Some(ClassRef::Class(base)) = self.find_name(Some(class), &x.base) {
                    if let Some(found) = self.element_in(base, name, depth + 1) {
                        return Some(found);
                    }
                }
            }
        }
        None
    }

    /// A constant that an import of `class` makes visible as `name`
    /// (`import Modelica.Constants.pi;`, `import Modelica.Constants.*;`):
    /// the class that declares it and its name there.
    pub fn imported_constant(&self, class: ClassId, name: &str) -> Option<(ClassId, String)> {
        let ClassBody::Long(comp) = &self.def(class).body else { return None };
        for el in &comp.elements {
            let Element::Import(imp) = el else { continue };
            let (pkg_parts, constant): (Vec<&str>, &str) = match &imp.kind {
                ImportKind::Single(n) if n.parts.last().is_some_and(|p| p.name == name) => {
                    (n.parts[..n.parts.len() - 1].iter().map(|p| p.name.as_str()).collect(), name)
                }
                ImportKind::Alias(a, n) if a.name == name && n.parts.len() > 1 => {
                    let last = n.parts.last().map(|p| p.name.as_str()).unwrap_or("");
                    (n.parts[..n.parts.len() - 1].iter().map(|p| p.name.as_str()).collect(), last)
                }
                ImportKind::Wildcard(n) => (n.parts.iter().map(|p| p.name.as_str()).collect(), name),
                _ => continue,
            };
            if pkg_parts.is_empty() {
                continue;
            }
            let name_of = Name {
                parts: pkg_parts.iter().map(|p| Ident { name: p.to_string(), span: imp.span }).collect(),
                span: imp.span,
                global: true,
            };
            if let Some(pkg) = self.global_from(Some(class), &name_of) {
                if self.element(pkg, constant).is_some() {
                    return Some((pkg, constant.to_string()));
                }
            }
        }
        None
    }

    /// The built-in type behind a type name (through short classes such as
    /// `type Length = Real(unit = "m")`), if it is one.
    pub fn builtin_type(&self, scope: ClassId, type_name: &Name) -> Option<Builtin> {
        let mut r = self.find_name(Some(scope), type_name)?;
        for _ in 0..32 {
            match r {
                ClassRef::Builtin(b) => return Some(b),
                ClassRef::Class(c) => match &self.def(c).body {
                    ClassBody::Short(s) => r = self.find_name(self.get(c).parent, &s.base)?,
                    ClassBody::Long(comp) => r = self.find_name(Some(c), &extends_builtin_only(comp)?.base)?,
                    _ => return None,
                },
            }
        }
        None
    }

    /// The sizes a type name brings with it (`type Axis = Real[3]`, or a
    /// type extending such a type), outermost first; empty for a scalar
    /// type or a class.
    pub fn type_dims(&self, scope: ClassId, type_name: &Name) -> Vec<&'a Subscript> {
        let mut out = Vec::new();
        let Some(mut r) = self.find_name(Some(scope), type_name) else { return out };
        for _ in 0..32 {
            let ClassRef::Class(c) = r else { break };
            let next = match &self.def(c).body {
                ClassBody::Short(s) => {
                    out.extend(s.subscripts.iter());
                    self.find_name(self.get(c).parent, &s.base)
                }
                ClassBody::Long(comp) => extends_builtin_only(comp).and_then(|x| self.find_name(Some(c), &x.base)),
                _ => None,
            };
            match next {
                Some(n) => r = n,
                None => break,
            }
        }
        out
    }

    /// The enumeration type behind a class (through short classes such as
    /// `type T = Other;`), with its literals.
    pub fn enumeration(&self, class: ClassId) -> Option<(ClassId, &'a [EnumLiteral])> {
        let mut c = class;
        for _ in 0..32 {
            match &self.def(c).body {
                ClassBody::Enumeration { literals, .. } => return Some((c, literals)),
                ClassBody::Short(s) => match self.find_name(self.get(c).parent, &s.base)? {
                    ClassRef::Class(next) => c = next,
                    ClassRef::Builtin(_) => return None,
                },
                _ => return None,
            }
        }
        None
    }

    /// A top-level class of the user's file.
    pub fn user_root(&self, name: &str) -> Option<ClassId> {
        self.user_roots.iter().find(|(n, _)| n == name).map(|(_, c)| *c)
    }

    /// Every class of the user's file, by full name (for suggestions).
    pub fn user_class_names(&self) -> Vec<String> {
        self.entries.borrow().iter().filter(|e| e.origin == Origin::User).map(|e| e.full_name.clone()).collect()
    }

    /// A top-level class of a library on the path.
    fn library_root(&self, name: &str) -> Option<ClassId> {
        if let Some(found) = self.library_roots.borrow().get(name) {
            return *found;
        }
        let found = self
            .path
            .find(name, self.uses.get(name).map(|s| s.as_str()))
            .and_then(|loc| self.load(&loc, name, None, Origin::Library));
        self.library_roots.borrow_mut().insert(name.to_string(), found);
        found
    }

    /// A top-level package of vibc's own library.
    fn vibc_root(&self, name: &str) -> Option<ClassId> {
        let slot = self.vibc_roots.borrow().iter().find(|(n, _)| n == name).map(|(_, s)| s.clone())?;
        let resolved = self.resolve_slot(&slot, name, None, Origin::Vibc);
        if let Some(s) = self.vibc_roots.borrow_mut().iter_mut().find(|(n, _)| n == name) {
            s.1 = resolved.clone();
        }
        match resolved {
            Slot::Loaded(c) => Some(c),
            _ => None,
        }
    }

    /// A top-level name in the global scope as seen from `scope`.
    fn root(&self, scope: Option<ClassId>, name: &str) -> Option<ClassId> {
        self.user_root(name).or_else(|| self.library_root(name)).or_else(|| {
            let sees_vibc = scope.is_none_or(|s| self.get(s).origin != Origin::Library);
            if sees_vibc {
                self.vibc_root(name)
            } else {
                None
            }
        })
    }

    /// Looks up a dotted class name as seen from inside class `scope`
    /// (`None`: the top level).
    pub fn lookup(&self, scope: Option<ClassId>, name: &Name) -> Result<ClassRef, Diagnostic> {
        // `.A` and `A` are different names in the same scope.
        let key = (scope, name.global, name.dotted());
        if let Some(Some(r)) = self.cache.borrow().get(&key) {
            return Ok(*r);
        }
        let result = self.lookup_uncached(scope, name);
        self.cache.borrow_mut().insert(key, result.as_ref().ok().copied());
        result
    }

    fn lookup_uncached(&self, scope: Option<ClassId>, name: &Name) -> Result<ClassRef, Diagnostic> {
        let first = &name.parts[0];
        if name.parts.len() == 1 {
            if let Some(b) = Builtin::from_name(&first.name) {
                return Ok(ClassRef::Builtin(b));
            }
        }
        let start = if name.global { self.root(scope, &first.name) } else { self.lookup_first(scope, &first.name) };
        let Some(mut current) = start else {
            return Err(self.unknown_class(scope, name, 0));
        };
        for (i, part) in name.parts.iter().enumerate().skip(1) {
            match self.nested(current, &part.name).or_else(|| self.member_class(current, &part.name)) {
                Some(c) => current = c,
                None => return Err(self.unknown_class(scope, name, i)),
            }
        }
        Ok(ClassRef::Class(current))
    }

    /// The class the first identifier of a name denotes in `scope`.
    fn lookup_first(&self, scope: Option<ClassId>, first: &str) -> Option<ClassId> {
        let mut s = scope;
        while let Some(c) = s {
            let entry = self.get(c);
            if entry.def.name.name == first && entry.parent.is_none() {
                return Some(c);
            }
            if let Some(n) = self.nested(c, first) {
                return Some(n);
            }
            if let Some(n) = self.inherited_class(c, first) {
                return Some(n);
            }
            if let Some(n) = self.via_imports(c, first) {
                return Some(n);
            }
            if entry.def.encapsulated {
                // An encapsulated class sees outside only through its
                // imports (and the built-in types, found before this).
                return None;
            }
            s = entry.parent;
        }
        self.root(scope, first)
    }

    fn via_imports(&self, c: ClassId, first: &str) -> Option<ClassId> {
        let ClassBody::Long(comp) = &self.def(c).body else { return None };
        for el in &comp.elements {
            let Element::Import(imp) = el else { continue };
            match &imp.kind {
                ImportKind::Single(n) if n.parts.last().map(|p| p.name.as_str()) == Some(first) => {
                    return self.global_from(Some(c), n);
                }
                ImportKind::Alias(alias, n) if alias.name == first => return self.global_from(Some(c), n),
                ImportKind::Wildcard(n) => {
                    if let Some(pkg) = self.global_from(Some(c), n) {
                        if let Some(found) = self.nested(pkg, first) {
                            return Some(found);
                        }
                    }
                }
                _ => {}
            }
        }
        None
    }

    /// A fully qualified name, looked up from the top level.
    pub fn global(&self, n: &Name) -> Option<ClassId> {
        self.global_from(None, n)
    }

    /// A fully qualified name, looked up in the global scope as `scope`
    /// sees it (a library class does not see vibc's library).
    fn global_from(&self, scope: Option<ClassId>, n: &Name) -> Option<ClassId> {
        let mut cur = self.root(scope, &n.parts[0].name)?;
        for p in &n.parts[1..] {
            cur = self.nested(cur, &p.name)?;
        }
        Some(cur)
    }

    /// Does an import name an existing class, or a constant of one
    /// (`import Modelica.Constants.pi;`)?
    fn import_exists(&self, scope: ClassId, n: &Name) -> bool {
        if self.global_from(Some(scope), n).is_some() {
            return true;
        }
        let [prefix @ .., last] = &n.parts[..] else { return false };
        if prefix.is_empty() {
            return false;
        }
        let container = Name { parts: prefix.to_vec(), span: n.span, global: true };
        let Some(pkg) = self.global_from(Some(scope), &container) else { return false };
        let ClassBody::Long(comp) = &self.def(pkg).body else { return false };
        comp.elements.iter().any(|e| matches!(e, Element::Component(c) if c.name.name == last.name))
    }

    /// Checks that every import of the user's classes names an existing
    /// class or constant (library classes are checked when used).
    pub fn check_imports(&self, diags: &mut Vec<Diagnostic>) {
        let users: Vec<(ClassId, &'a ClassEntry<'a>)> = self
            .entries
            .borrow()
            .iter()
            .enumerate()
            .filter(|(_, e)| e.origin == Origin::User)
            .map(|(i, e)| (ClassId(i as u32), *e))
            .collect();
        for (id, e) in users {
            let ClassBody::Long(comp) = &e.def.body else { continue };
            for el in &comp.elements {
                let Element::Import(imp) = el else { continue };
                let n = match &imp.kind {
                    ImportKind::Single(n) | ImportKind::Wildcard(n) | ImportKind::Alias(_, n) => n,
                };
                if !self.import_exists(id, n) {
                    let mut d = self.unknown_class(Some(id), n, self.known_prefix(Some(id), n));
                    d.code = "E0207";
                    d.message = format!("unknown class `{}` in import", n.dotted());
                    diags.push(d);
                }
            }
        }
    }

    fn known_prefix(&self, scope: Option<ClassId>, n: &Name) -> usize {
        let Some(mut cur) = self.root(scope, &n.parts[0].name) else { return 0 };
        for (i, p) in n.parts.iter().enumerate().skip(1) {
            match self.nested(cur, &p.name) {
                Some(c) => cur = c,
                None => return i,
            }
        }
        n.parts.len()
    }

    fn unknown_class(&self, scope: Option<ClassId>, name: &Name, failed_at: usize) -> Diagnostic {
        let part = &name.parts[failed_at.min(name.parts.len() - 1)];
        let prefix: Vec<&str> = name.parts[..failed_at].iter().map(|p| p.name.as_str()).collect();
        let candidates: Vec<String> = if failed_at == 0 {
            self.visible_names(scope)
        } else {
            let container = Name { parts: name.parts[..failed_at].to_vec(), span: name.span, global: name.global };
            match self.lookup_uncached(scope, &container) {
                Ok(ClassRef::Class(c)) => self.nested_names(c),
                _ => Vec::new(),
            }
        };
        let mut d = Diagnostic::error("E0201", format!("unknown class `{}`", name.dotted())).at(
            part.span,
            if failed_at == 0 {
                "not found".to_string()
            } else {
                format!("no class `{}` in `{}`", part.name, prefix.join("."))
            },
        );
        // A library that is not loaded, unless the name is a near miss of
        // one that is visible (`Translatonal.Mass`). Inside a library a
        // missing name is the library's own problem.
        let user_scope = scope.is_none_or(|s| self.get(s).origin != Origin::Library);
        if failed_at == 0 && name.parts.len() > 1 && user_scope {
            let near = did_you_mean(&part.name, candidates.iter().map(|s| s.as_str()));
            if let (None, Some(hint)) = (near, self.library_hint(&part.name)) {
                return d.hint(hint);
            }
        }
        if failed_at > 0 {
            if let Some(why) = self.broken_nested(scope, name, failed_at) {
                return d.note(why);
            }
        }
        // A class of vibc's library used without its package name.
        let sees_vibc = scope.is_none_or(|s| self.get(s).origin != Origin::Library);
        let library_hits: Vec<String> = if failed_at == 0 && sees_vibc {
            let packages: Vec<String> = self.vibc_roots.borrow().iter().map(|(n, _)| n.clone()).collect();
            packages
                .iter()
                .filter_map(|pkg| {
                    let p = self.vibc_root(pkg)?;
                    self.nested(p, &part.name).map(|_| format!("{pkg}.{}", part.name))
                })
                .collect()
        } else {
            Vec::new()
        };
        if let [h] = &library_hits[..] {
            let pkg = h.split('.').next().unwrap_or("");
            d = d.hint(format!("did you mean `{h}`? (or add `import {pkg}.*;`)"));
        } else if !library_hits.is_empty() {
            // The same name in several packages (`Spring`): name them all.
            let list: Vec<String> = library_hits.iter().map(|h| format!("`{h}`")).collect();
            d = d.hint(format!("did you mean one of {}? (or import the package you mean)", list.join(", ")));
        } else if let Some(best) = did_you_mean(&part.name, candidates.iter().map(|s| s.as_str())) {
            let mut full: Vec<&str> = prefix.clone();
            full.push(&best);
            let rest: Vec<&str> = name.parts[failed_at + 1..].iter().map(|p| p.name.as_str()).collect();
            full.extend(rest);
            d = d.hint(format!("did you mean `{}`?", full.join(".")));
        }
        d
    }

    /// Why `name.parts[failed_at]` is missing although its container
    /// lists it: its file could not be loaded (reported already).
    fn broken_nested(&self, scope: Option<ClassId>, name: &Name, failed_at: usize) -> Option<String> {
        let container = Name { parts: name.parts[..failed_at].to_vec(), span: name.span, global: name.global };
        let Ok(ClassRef::Class(c)) = self.lookup_uncached(scope, &container) else { return None };
        let broken = self
            .get(c)
            .nested
            .borrow()
            .iter()
            .any(|(n, s)| *n == name.parts[failed_at].name && matches!(s, Slot::Broken));
        broken.then(|| {
            format!(
                "`{}` is in the library but could not be loaded: see the errors about its file",
                name.parts[failed_at].name
            )
        })
    }

    /// The hint for a top-level library that is not on the path.
    fn library_hint(&self, root: &str) -> Option<String> {
        let known_library = matches!(root, "Modelica" | "ModelicaServices" | "Complex");
        if !known_library && !root.starts_with(|c: char| c.is_ascii_uppercase()) {
            return None;
        }
        let where_ = if self.path.is_empty() {
            "no library path is set".to_string()
        } else {
            format!("searched: {}", self.path.describe())
        };
        Some(if known_library {
            format!(
                "`{root}` is part of the Modelica Standard Library, which is not loaded ({where_}); \
                 set MODELICAPATH to the folder that contains `Modelica` (for example \
                 `export MODELICAPATH=/usr/lib/omlibrary`), or pass `--lib <that folder>`"
            )
        } else {
            format!(
                "no library `{root}` was found ({where_}); add the folder that contains it to \
                 MODELICAPATH, or pass `--lib <folder>`"
            )
        })
    }

    /// Names visible from a scope, for suggestions.
    fn visible_names(&self, scope: Option<ClassId>) -> Vec<String> {
        let mut out = vec!["Real".to_string(), "Integer".to_string(), "Boolean".to_string(), "String".to_string()];
        let mut s = scope;
        while let Some(c) = s {
            out.extend(self.nested_names(c));
            if let ClassBody::Long(comp) = &self.def(c).body {
                for el in &comp.elements {
                    if let Element::Import(imp) = el {
                        match &imp.kind {
                            ImportKind::Wildcard(n) => {
                                if let Some(p) = self.global_from(Some(c), n) {
                                    out.extend(self.nested_names(p));
                                }
                            }
                            ImportKind::Single(n) => out.extend(n.parts.last().map(|p| p.name.clone())),
                            ImportKind::Alias(a, _) => out.push(a.name.clone()),
                        }
                    }
                }
            }
            s = self.get(c).parent;
        }
        out.extend(self.user_roots.iter().map(|(n, _)| n.clone()));
        out.extend(self.library_roots.borrow().iter().filter(|(_, c)| c.is_some()).map(|(n, _)| n.clone()));
        if scope.is_none_or(|s| self.get(s).origin != Origin::Library) {
            out.extend(self.vibc_roots.borrow().iter().map(|(n, _)| n.clone()));
        }
        out
    }
}

/// `annotation(uses(Modelica(version = "4.0.0")))` of a class: the
/// libraries and versions it asks for.
fn uses_annotation(class: &ClassDef) -> Vec<(String, String)> {
    let ClassBody::Long(comp) = &class.body else { return Vec::new() };
    let mut out = Vec::new();
    for ann in &comp.annotations {
        for arg in ann.args.iter().filter(|a| a.name.dotted() == "uses") {
            let Some(m) = &arg.modification else { continue };
            for lib in &m.args {
                let version = lib.modification.as_ref().and_then(|m| {
                    m.args.iter().find(|a| a.name.dotted() == "version").and_then(|v| {
                        match v.modification.as_ref().and_then(|m| m.binding.as_ref()).map(|e| &e.kind) {
                            Some(ExprKind::String(s)) => Some(s.clone()),
                            _ => None,
                        }
                    })
                });
                if let Some(v) = version {
                    out.push((lib.name.dotted(), v));
                }
            }
        }
    }
    out
}

fn duplicate_class(class: &ClassDef, prev: Span) -> Diagnostic {
    Diagnostic::error("E0204", format!("class `{}` is defined twice", class.name.name))
        .at(class.name.span, "defined again here")
        .also(prev, "first defined here")
        .hint("rename one of the two classes")
}

/// The single `extends` of a long class that declares nothing else (no
/// components, equations or algorithms; nested classes such as MSL's
/// `equalityConstraint` functions aside): `type T extends Real; end T;`.
/// Whether its base is a built-in type is for the caller to look up.
pub fn extends_builtin_only(comp: &Composition) -> Option<&Extends> {
    let mut found = None;
    for el in &comp.elements {
        match el {
            Element::Extends(x) if found.is_none() => found = Some(x),
            Element::Import(_) | Element::Class(_) => {}
            _ => return None,
        }
    }
    if !comp.equations.is_empty() || !comp.algorithms.is_empty() {
        return None;
    }
    found
}
