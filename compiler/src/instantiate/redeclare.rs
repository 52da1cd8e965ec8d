//! Redeclared classes: which class replaces a replaceable one in which
//! part of the instance tree, and class lookup that sees the replacement.
//!
//! In: the redeclarations instantiation meets (`c(redeclare model G = H)`,
//! `extends B(redeclare package M = P)`, an element `redeclare model G =
//! H;` or `redeclare model extends G ... end G;` of a class), each
//! recorded on the model instance it applies to. Out: for a class name
//! written in class `lexical` and used in instance `at`, the class it
//! denotes there: the lexical lookup's class, replaced by the nearest
//! redeclaration of it on `at` or an enclosing instance, and so on for
//! each further part of a dotted name (`Medium.T`, `Medium.BaseProperties`).
//! The evaluator uses the same lookup for class constants. Must not: look
//! at modifiers or instantiate anything; plain lexical lookup stays in
//! `classes.rs`.

use super::classes::{ClassId, ClassRef, Classes};
use super::{InstId, Instance};
use crate::diagnostic::{Diagnostic, Span};
use crate::syntax::ast::{ClassBody, Element, Name};
use std::collections::HashMap;

/// One redeclaration of a class on an instance.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Replacement {
    /// The replaceable class, as lexical lookup finds it.
    pub original: ClassId,
    /// The class that replaces it (a short class `G = H(...)`, a long
    /// one, or a `class extends`).
    pub class: ClassId,
    /// The instance whose redeclarations the replacement's own names see
    /// (where the redeclaration was written).
    pub scope: InstId,
}

/// The redeclarations of the whole instance tree.
#[derive(Default, Debug)]
pub struct Redeclared {
    by_inst: HashMap<InstId, Vec<Replacement>>,
}

/// A class and the instance whose redeclarations its names see.
pub type Seen = (ClassId, InstId);

const MAX_CHAIN: usize = 32;

impl Redeclared {
    /// Records a redeclaration on instance `at`, unless one of the same
    /// class is there already (an outer one, recorded first, wins).
    pub fn record(&mut self, at: InstId, r: Replacement) -> bool {
        let list = self.by_inst.entry(at).or_default();
        if list.iter().any(|x| x.original == r.original) {
            return false;
        }
        list.push(r);
        true
    }

    /// Is a redeclaration of `original` recorded on `at` itself?
    pub fn has(&self, at: InstId, original: ClassId) -> bool {
        self.by_inst.get(&at).is_some_and(|l| l.iter().any(|x| x.original == original))
    }

    /// The nearest redeclaration of `original`, from `at` outwards.
    fn replacement(&self, nodes: &[Instance<'_>], at: InstId, original: ClassId) -> Option<Replacement> {
        let mut cur = Some(at);
        while let Some(i) = cur {
            if let Some(r) = self.by_inst.get(&i).and_then(|l| l.iter().find(|x| x.original == original)) {
                return Some(*r);
            }
            cur = nodes.get(i.0 as usize).and_then(|n| n.parent);
        }
        None
    }

    /// Class `c` as instance `at` sees it: replaced, as often as it is
    /// redeclared (a redeclaration may itself be redeclared further out).
    pub fn resolve(&self, nodes: &[Instance<'_>], at: InstId, c: ClassId) -> Seen {
        let (mut c, mut ctx) = (c, at);
        if self.by_inst.is_empty() {
            return (c, ctx);
        }
        for _ in 0..MAX_CHAIN {
            match self.replacement(nodes, ctx, c) {
                Some(r) if r.class != c => {
                    c = r.class;
                    ctx = r.scope;
                }
                _ => break,
            }
        }
        (c, ctx)
    }

    /// The long class behind `c` (through short class definitions, each
    /// base looked up with the redeclarations `ctx` sees).
    pub fn long_class(&self, classes: &Classes<'_>, nodes: &[Instance<'_>], c: ClassId, ctx: InstId) -> Option<Seen> {
        let (mut c, mut ctx) = (c, ctx);
        for _ in 0..MAX_CHAIN {
            match &classes.def(c).body {
                ClassBody::Long(_) | ClassBody::Extends(_) => return Some((c, ctx)),
                ClassBody::Short(s) => {
                    let parent = classes.get(c).parent;
                    let next = match self.find(classes, nodes, ctx, parent, &s.base) {
                        Some(Ok((ClassRef::Class(n), nctx))) => (n, nctx),
                        Some(_) => return None,
                        None => match classes.find_name(parent, &s.base)? {
                            ClassRef::Class(n) => self.resolve(nodes, ctx, n),
                            ClassRef::Builtin(_) => return None,
                        },
                    };
                    (c, ctx) = next;
                }
                _ => return None,
            }
        }
        None
    }

    /// The class a type name written in class `lexical` denotes in
    /// instance `at`, when a redeclaration changes it; `None` when none
    /// does (the plain lookup's answer stands).
    pub fn find(
        &self,
        classes: &Classes<'_>,
        nodes: &[Instance<'_>],
        at: InstId,
        lexical: Option<ClassId>,
        name: &Name,
    ) -> Option<Result<(ClassRef, InstId), Diagnostic>> {
        if self.by_inst.is_empty() || name.global {
            return None;
        }
        let Some(ClassRef::Class(first)) = classes.find(lexical, &[name.parts[0].name.as_str()]) else {
            return None;
        };
        let (mut cur, mut ctx) = self.resolve(nodes, at, first);
        let mut replaced = cur != first;
        for part in &name.parts[1..] {
            let Some((long, lctx)) = self.long_class(classes, nodes, cur, ctx) else {
                return replaced.then(|| Err(no_member(classes, cur, &part.name, part.span)));
            };
            let Some(member) = classes.member_class(long, &part.name) else {
                return replaced.then(|| Err(no_member(classes, long, &part.name, part.span)));
            };
            let (next, nctx) = self.resolve(nodes, lctx, member);
            replaced |= next != member || long != cur;
            (cur, ctx) = (next, nctx);
        }
        replaced.then_some(Ok((ClassRef::Class(cur), ctx)))
    }
}

fn no_member(classes: &Classes<'_>, class: ClassId, name: &str, span: Span) -> Diagnostic {
    Diagnostic::error("E0201", format!("unknown class `{name}` in `{}`", classes.full_name(class)))
        .at(span, format!("no class `{name}` in the redeclared `{}`", classes.full_name(class)))
        .hint("the class that replaces a replaceable one must define the classes used from it")
}

/// The names of the components a long class declares or inherits.
pub fn component_names(classes: &Classes<'_>, class: ClassId) -> Vec<String> {
    let mut out = Vec::new();
    component_names_in(classes, class, &mut out, 0);
    out
}

fn component_names_in(classes: &Classes<'_>, class: ClassId, out: &mut Vec<String>, depth: usize) {
    if depth > MAX_CHAIN {
        return;
    }
    let Some(class) = classes.long_class(class) else { return };
    let def = classes.def(class);
    if let ClassBody::Extends(_) = def.body {
        if let Some(base) = classes.get(class).parent.and_then(|p| classes.inherited_class(p, &def.name.name)) {
            component_names_in(classes, base, out, depth + 1);
        }
    }
    let Some(comp) = def.body.composition() else { return };
    for el in &comp.elements {
        match el {
            Element::Component(c) if !out.contains(&c.name.name) => out.push(c.name.name.clone()),
            Element::Extends(x) => {
                if let Some(ClassRef::Class(b)) = classes.find_name(Some(class), &x.base) {
                    component_names_in(classes, b, out, depth + 1);
                }
            }
            _ => {}
        }
    }
}
