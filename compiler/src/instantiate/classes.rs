//! The class table: every class of the user's file and of the standard
//! library, with its lexical parent, and name lookup as Modelica does it
//! (enclosing scopes outwards, then imports, then the top level).

use crate::diagnostic::{did_you_mean, Diagnostic, FileId, Span};
use crate::syntax::ast::*;
use std::cell::RefCell;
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
}

impl Builtin {
    pub fn name(self) -> &'static str {
        match self {
            Builtin::Real => "Real",
            Builtin::Integer => "Integer",
            Builtin::Boolean => "Boolean",
            Builtin::String => "String",
        }
    }
    fn from_name(s: &str) -> Option<Builtin> {
        Some(match s {
            "Real" => Builtin::Real,
            "Integer" => Builtin::Integer,
            "Boolean" => Builtin::Boolean,
            "String" => Builtin::String,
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

pub struct ClassEntry<'a> {
    pub def: &'a ClassDef,
    pub parent: Option<ClassId>,
    pub full_name: String,
    pub file: FileId,
    /// Nested classes by name, in declaration order.
    pub nested: Vec<(&'a str, ClassId)>,
    pub from_stdlib: bool,
}

/// Class lookups already answered: (scope, dotted name) → result.
type LookupCache = RefCell<HashMap<(Option<ClassId>, String), Option<ClassRef>>>;

#[derive(Default)]
pub struct Classes<'a> {
    pub entries: Vec<ClassEntry<'a>>,
    /// Top-level classes of the user's file(s).
    pub user_roots: Vec<(&'a str, ClassId)>,
    /// Top-level classes of the standard library.
    pub stdlib_roots: Vec<(&'a str, ClassId)>,
    cache: LookupCache,
}

impl<'a> Classes<'a> {
    pub fn new() -> Classes<'a> {
        Classes::default()
    }

    /// Registers every class of a parsed file; reports duplicate names.
    pub fn add_file(&mut self, file: FileId, def: &'a StoredDefinition, stdlib: bool, diags: &mut Vec<Diagnostic>) {
        for class in &def.classes {
            let id = self.add_class(class, None, file, stdlib, diags);
            let roots = if stdlib { &mut self.stdlib_roots } else { &mut self.user_roots };
            if let Some((_, prev)) = roots.iter().find(|(n, _)| *n == class.name.name) {
                let prev_span = self.entries[prev.0 as usize].def.name.span;
                diags.push(duplicate_class(class, prev_span));
            } else {
                let roots = if stdlib { &mut self.stdlib_roots } else { &mut self.user_roots };
                roots.push((&class.name.name, id));
            }
        }
    }

    fn add_class(
        &mut self,
        def: &'a ClassDef,
        parent: Option<ClassId>,
        file: FileId,
        stdlib: bool,
        diags: &mut Vec<Diagnostic>,
    ) -> ClassId {
        let id = ClassId(self.entries.len() as u32);
        let full_name = match parent {
            Some(p) => format!("{}.{}", self.entries[p.0 as usize].full_name, def.name.name),
            None => def.name.name.clone(),
        };
        self.entries.push(ClassEntry { def, parent, full_name, file, nested: Vec::new(), from_stdlib: stdlib });
        if let ClassBody::Long(comp) = &def.body {
            let mut nested: Vec<(&'a str, ClassId)> = Vec::new();
            for el in &comp.elements {
                if let Element::Class(c) = el {
                    let cid = self.add_class(c, Some(id), file, stdlib, diags);
                    if let Some((_, prev)) = nested.iter().find(|(n, _)| *n == c.name.name) {
                        diags.push(duplicate_class(c, self.entries[prev.0 as usize].def.name.span));
                    } else {
                        nested.push((&c.name.name, cid));
                    }
                }
            }
            self.entries[id.0 as usize].nested = nested;
        }
        id
    }

    pub fn get(&self, id: ClassId) -> &ClassEntry<'a> {
        &self.entries[id.0 as usize]
    }

    pub fn def(&self, id: ClassId) -> &'a ClassDef {
        self.entries[id.0 as usize].def
    }

    pub fn full_name(&self, id: ClassId) -> &str {
        &self.entries[id.0 as usize].full_name
    }

    fn nested(&self, id: ClassId, name: &str) -> Option<ClassId> {
        self.get(id).nested.iter().find(|(n, _)| *n == name).map(|(_, c)| *c)
    }

    fn root(&self, name: &str) -> Option<ClassId> {
        self.user_roots.iter().chain(self.stdlib_roots.iter()).find(|(n, _)| *n == name).map(|(_, c)| *c)
    }

    /// Looks up a dotted class name as seen from inside class `scope`
    /// (`None`: the top level).
    pub fn lookup(&self, scope: Option<ClassId>, name: &Name) -> Result<ClassRef, Diagnostic> {
        let key = (scope, name.dotted());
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
        let Some(mut current) = self.lookup_first(scope, &first.name) else {
            return Err(self.unknown_class(scope, name, 0));
        };
        for (i, part) in name.parts.iter().enumerate().skip(1) {
            match self.nested(current, &part.name) {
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
            if self.def(c).name.name == first && self.get(c).parent.is_none() {
                return Some(c);
            }
            if let Some(n) = self.nested(c, first) {
                return Some(n);
            }
            if let Some(n) = self.via_imports(c, first) {
                return Some(n);
            }
            s = self.get(c).parent;
        }
        self.root(first)
    }

    fn via_imports(&self, c: ClassId, first: &str) -> Option<ClassId> {
        let ClassBody::Long(comp) = &self.def(c).body else { return None };
        for el in &comp.elements {
            let Element::Import(imp) = el else { continue };
            match &imp.kind {
                ImportKind::Single(n) if n.parts.last().map(|p| p.name.as_str()) == Some(first) => {
                    return self.global(n);
                }
                ImportKind::Alias(alias, n) if alias.name == first => return self.global(n),
                ImportKind::Wildcard(n) => {
                    if let Some(pkg) = self.global(n) {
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
        let mut cur = self.root(&n.parts[0].name)?;
        for p in &n.parts[1..] {
            cur = self.nested(cur, &p.name)?;
        }
        Some(cur)
    }

    /// Checks that every import of every class names an existing class.
    pub fn check_imports(&self, diags: &mut Vec<Diagnostic>) {
        for e in &self.entries {
            let ClassBody::Long(comp) = &e.def.body else { continue };
            for el in &comp.elements {
                let Element::Import(imp) = el else { continue };
                let n = match &imp.kind {
                    ImportKind::Single(n) | ImportKind::Wildcard(n) | ImportKind::Alias(_, n) => n,
                };
                if self.global(n).is_none() {
                    let mut d = self.unknown_class(None, n, self.known_prefix(n));
                    d.code = "E0207";
                    d.message = format!("unknown class `{}` in import", n.dotted());
                    diags.push(d);
                }
            }
        }
    }

    fn known_prefix(&self, n: &Name) -> usize {
        let Some(mut cur) = self.root(&n.parts[0].name) else { return 0 };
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
                Ok(ClassRef::Class(c)) => self.get(c).nested.iter().map(|(n, _)| n.to_string()).collect(),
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
        // A class of a library package used without its package name.
        let library_hits: Vec<String> = if failed_at == 0 {
            self.stdlib_roots
                .iter()
                .filter_map(|(pkg, p)| self.nested(*p, &part.name).map(|_| format!("{pkg}.{}", part.name)))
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

    /// Names visible from a scope, for suggestions.
    fn visible_names(&self, scope: Option<ClassId>) -> Vec<String> {
        let mut out = vec!["Real".to_string(), "Integer".to_string(), "Boolean".to_string(), "String".to_string()];
        let mut s = scope;
        while let Some(c) = s {
            out.extend(self.get(c).nested.iter().map(|(n, _)| n.to_string()));
            if let ClassBody::Long(comp) = &self.def(c).body {
                for el in &comp.elements {
                    if let Element::Import(imp) = el {
                        match &imp.kind {
                            ImportKind::Wildcard(n) => {
                                if let Some(p) = self.global(n) {
                                    out.extend(self.get(p).nested.iter().map(|(n, _)| n.to_string()));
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
        out.extend(self.user_roots.iter().chain(self.stdlib_roots.iter()).map(|(n, _)| n.to_string()));
        out
    }
}

fn duplicate_class(class: &ClassDef, prev: Span) -> Diagnostic {
    Diagnostic::error("E0204", format!("class `{}` is defined twice", class.name.name))
        .at(class.name.span, "defined again here")
        .also(prev, "first defined here")
        .hint("rename one of the two classes")
}
