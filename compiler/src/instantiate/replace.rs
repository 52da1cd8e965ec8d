//! Applying redeclarations while a model instance is built.
//!
//! In: a model instance, its class and the modifier it gets. Out: the
//! classes redeclared for it recorded in the evaluator's
//! [`Redeclared`](super::redeclare::Redeclared) table (from the outer
//! modifier, from the class's `extends` modifiers, from its `redeclare`
//! class elements and `class extends`), outer ones first so that they
//! win; redeclared components as the declarations to instantiate
//! (`c(redeclare C x)`, `extends B(redeclare C x)`, an element `redeclare
//! C x;`), with the constraining clause's modifiers. Checks that the
//! redeclared element is replaceable and that the new class has every
//! component the constraining type declares (E0216). Must not:
//! instantiate anything itself, or change how names are looked up
//! (`redeclare.rs` does).

use super::classes::{ClassId, ClassRef};
use super::modification::{merge, Mod, Redecl};
use super::redeclare::{component_names, Replacement};
use super::{Collected, InstId, Instantiator};
use crate::diagnostic::{Diagnostic, Span};
use crate::syntax::ast::*;

impl<'a> Instantiator<'a, '_, '_> {
    /// Records the classes the outer modifier `m` of instance `node` (of
    /// class `class`) redeclares; gives `m` without them.
    pub(super) fn redeclare_classes(&mut self, node: InstId, class: ClassId, m: Mod<'a>) -> Mod<'a> {
        for item in &m.items {
            let Some(r @ Redecl { element: ModElement::Class(def), .. }) = item.redeclare else { continue };
            self.redeclare_class_by_mod(node, class, def, r);
        }
        m.without_classes()
    }

    /// `redeclare model G = H` in a modifier of a component of class
    /// `class` (or of an `extends` of it).
    fn redeclare_class_by_mod(&mut self, node: InstId, class: ClassId, def: &'a ClassDef, r: Redecl<'a>) {
        let Some(original) = self.classes.member_class(class, &def.name.name) else {
            let d = Diagnostic::error(
                "E0203",
                format!("`{}` has no class `{}` to redeclare", self.classes.full_name(class), def.name.name),
            )
            .at(def.name.span, "no such class")
            .hint("only a replaceable class of the modified class can be redeclared");
            self.unsupported(d);
            return;
        };
        let lexical = r.lexical.unwrap_or(class);
        let replacement = self.classes.add_local(def, lexical);
        self.record_class(node, original, Replacement { original, class: replacement, scope: r.scope }, r.span);
    }

    /// Records a class redeclaration (unless an outer one was recorded)
    /// and checks it against the replaceable class.
    fn record_class(&mut self, node: InstId, original: ClassId, r: Replacement, at: Span) {
        if !self.eval.redeclared.record(node, r) {
            return;
        }
        let odef = self.classes.def(original);
        if !odef.replaceable && !odef.redeclare {
            let d = Diagnostic::error(
                "E0216",
                format!("`{}` is not replaceable and cannot be redeclared", self.classes.full_name(original)),
            )
            .at(at, "redeclared here")
            .also(odef.name.span, "declared without `replaceable`")
            .hint("declare it `replaceable`");
            self.unsupported(d);
            return;
        }
        if let ClassBody::Extends(_) = self.classes.def(r.class).body {
            // A `class extends` has everything of the class it extends.
            return;
        }
        let constraining = match &odef.constrainedby {
            Some(cc) => self.classes.find_name(self.classes.get(original).parent, &cc.base),
            None => Some(ClassRef::Class(original)),
        };
        let new = self.eval.redeclared.long_class(self.classes, &self.nodes, r.class, r.scope);
        if let (Some(ClassRef::Class(k)), Some((new, _))) = (constraining, new) {
            self.check_constraint(k, new, at);
        }
    }

    /// E0216 when class `new` lacks a component that the constraining
    /// class `constraining` declares.
    fn check_constraint(&mut self, constraining: ClassId, new: ClassId, at: Span) {
        let have = component_names(self.classes, new);
        let missing: Vec<String> =
            component_names(self.classes, constraining).into_iter().filter(|n| !have.contains(n)).collect();
        if missing.is_empty() {
            return;
        }
        let list: Vec<String> = missing.iter().map(|n| format!("`{n}`")).collect();
        let d = Diagnostic::error(
            "E0216",
            format!(
                "`{}` does not fit the constraining type `{}`: it has no {}",
                self.classes.full_name(new),
                self.classes.full_name(constraining),
                list.join(", ")
            ),
        )
        .at(at, "redeclared here")
        .hint(format!(
            "a redeclared class must have every component of `{}`; extend it",
            self.classes.full_name(constraining)
        ));
        self.unsupported(d);
    }

    /// The redeclarations class `class` makes itself, recorded on `node`
    /// before its bases are collected: `redeclare model G = H;` and
    /// `redeclare model extends G ... end G;` elements, and class
    /// redeclarations in its `extends` modifiers.
    pub(super) fn redeclare_in_class(&mut self, node: InstId, class: ClassId, comp: &'a Composition) {
        for el in &comp.elements {
            match el {
                Element::Class(c) if c.redeclare || matches!(c.body, ClassBody::Extends(_)) => {
                    let own = self.classes.member_class(class, &c.name.name);
                    match (self.classes.inherited_class(class, &c.name.name), own) {
                        (Some(original), Some(own)) => {
                            let r = Replacement { original, class: own, scope: node };
                            self.record_class(node, original, r, c.name.span);
                        }
                        _ => {
                            let d = Diagnostic::error(
                                "E0203",
                                format!(
                                    "`{}` redeclares the class `{}`, but inherits no class of that name",
                                    self.classes.full_name(class),
                                    c.name.name
                                ),
                            )
                            .at(c.name.span, "nothing to redeclare")
                            .hint("a class can redeclare only a replaceable class of one of its base classes");
                            self.unsupported(d);
                        }
                    }
                }
                Element::Extends(x) => {
                    let Some(m) = &x.modification else { continue };
                    if !m.args.iter().any(|a| matches!(a.element.as_deref(), Some(ModElement::Class(_)))) {
                        continue;
                    }
                    let Ok((base, _)) = self.lookup(node, Some(class), &x.base) else { continue };
                    let ClassRef::Class(base) = base else { continue };
                    let Some(base) = self.classes.long_class(base) else { continue };
                    for arg in &m.args {
                        let Some(element @ ModElement::Class(def)) = arg.element.as_deref() else { continue };
                        let r = Redecl { element, lexical: Some(class), scope: node, span: arg.span };
                        self.redeclare_class_by_mod(node, base, def, r);
                    }
                }
                _ => {}
            }
        }
    }

    /// The class a `class extends G` (class `class`) extends: the class
    /// `G` its enclosing class inherits.
    pub(super) fn class_extends_base(&mut self, class: ClassId, stack: &[ClassId]) -> Option<ClassId> {
        let def = self.classes.def(class);
        let base = self
            .classes
            .get(class)
            .parent
            .and_then(|p| self.classes.inherited_class(p, &def.name.name))
            .and_then(|b| self.classes.long_class(b));
        match base {
            Some(b) if !stack.contains(&b) && b != class => Some(b),
            Some(_) => None,
            None => {
                let d = Diagnostic::error(
                    "E0203",
                    format!("`class extends {}`: no base class defines a class of that name", def.name.name),
                )
                .at(def.name.span, "nothing to extend")
                .hint("`class extends G` extends the replaceable class `G` of a base class of the enclosing class");
                self.unsupported(d);
                None
            }
        }
    }

    /// A component redeclared by a modifier: the new declaration `r`, its
    /// modifier `m` (the new declaration's, with any outer ones), and the
    /// constraining clause's modifiers of the old declaration `old`.
    pub(super) fn redeclare_component(
        &mut self,
        node: InstId,
        old: Collected<'a>,
        r: Redecl<'a>,
        m: Mod<'a>,
    ) -> Collected<'a> {
        let ModElement::Component(new) = r.element else {
            let d = Diagnostic::error("E0216", format!("`{}` is a component, not a class", old.comp.name.name))
                .at(r.span, "redeclared as a class")
                .also(old.comp.name.span, "declared here");
            self.unsupported(d);
            return old;
        };
        let lexical = r.lexical.unwrap_or(old.lexical);
        self.replace_component(node, old, (new, lexical), m, r.span)
    }

    fn replace_component(
        &mut self,
        node: InstId,
        old: Collected<'a>,
        (new, lexical): (&'a Component, ClassId),
        m: Mod<'a>,
        at: Span,
    ) -> Collected<'a> {
        if !old.comp.replaceable && !old.comp.redeclare {
            let d = Diagnostic::error(
                "E0216",
                format!("`{}` is not replaceable and cannot be redeclared", old.comp.name.name),
            )
            .at(at, "redeclared here")
            .also(old.comp.name.span, "declared without `replaceable`")
            .hint("declare it `replaceable`");
            self.unsupported(d);
        }
        let (constraining, cons_mod) = match &old.comp.constrainedby {
            Some(cc) => (&cc.base, Mod::from_ast(cc.modification.as_ref(), node, Some(old.lexical), self.diags)),
            None => (&old.comp.type_name, Mod::default()),
        };
        let cons = self.lookup(node, Some(old.lexical), constraining).ok().map(|(r, ctx)| self.long_ref(r, ctx));
        let now = self.lookup(node, Some(lexical), &new.type_name).ok().map(|(r, ctx)| self.long_ref(r, ctx));
        match (cons, now) {
            (Some(ClassRef::Class(k)), Some(ClassRef::Class(n))) => self.check_constraint(k, n, at),
            (Some(ClassRef::Builtin(a)), Some(ClassRef::Class(n))) => {
                let d = Diagnostic::error(
                    "E0216",
                    format!(
                        "`{}` does not fit the constraining type `{}` of `{}`",
                        self.classes.full_name(n),
                        a.name(),
                        old.comp.name.name
                    ),
                )
                .at(at, "redeclared here")
                .hint(format!("redeclare it with a type derived from `{}`", a.name()));
                self.unsupported(d);
            }
            _ => {}
        }
        let m = merge(m, cons_mod, self.diags);
        Collected { comp: new, lexical, m, is_final: old.is_final }
    }

    /// A class reference through short class definitions to its long
    /// class (built-in types stay).
    fn long_ref(&self, r: ClassRef, ctx: InstId) -> ClassRef {
        match r {
            ClassRef::Class(c) => match self.eval.redeclared.long_class(self.classes, &self.nodes, c, ctx) {
                Some((k, _)) => ClassRef::Class(k),
                None => r,
            },
            b => b,
        }
    }

    /// `redeclare C x(...);` elements of class `class`: each replaces the
    /// component `x` inherited from a base (collected into `inherited`).
    pub(super) fn redeclare_elements(
        &mut self,
        node: InstId,
        class: ClassId,
        comp: &'a Composition,
        ext: &Mod<'a>,
        inherited: &mut [Collected<'a>],
    ) {
        for el in &comp.elements {
            let Element::Component(c) = el else { continue };
            if !c.redeclare {
                continue;
            }
            let Some(j) = inherited.iter().position(|it| it.comp.name.name == c.name.name) else {
                let d = Diagnostic::error(
                    "E0203",
                    format!(
                        "`{}` redeclares `{}`, but inherits no component of that name",
                        self.classes.full_name(class),
                        c.name.name
                    ),
                )
                .at(c.name.span, "nothing to redeclare")
                .hint("a class can redeclare only a replaceable component of one of its base classes");
                self.unsupported(d);
                continue;
            };
            let own = Mod::from_ast(c.modification.as_ref(), node, Some(class), self.diags);
            let m = merge(ext.child(&c.name.name), own, self.diags);
            let old = Collected {
                comp: inherited[j].comp,
                lexical: inherited[j].lexical,
                m: Mod::default(),
                is_final: inherited[j].is_final,
            };
            inherited[j] = self.replace_component(node, old, (c, class), m, c.name.span);
        }
    }
}
