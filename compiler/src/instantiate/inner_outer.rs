//! `inner` and `outer` components (Modelica §5.4).
//!
//! In: a component being instantiated in a model instance. Out: for an
//! `outer` component, an [`InstKind::Outer`] node that stands for the
//! nearest `inner` component of the same name in an enclosing instance
//! (references through it reach the inner one: `child_by_name`); when
//! there is none, a default inner component added at the top level (its
//! declaration without modifiers, warning W0202), or E0215 when its class
//! is partial. `inner outer` components are instantiated as `inner` ones:
//! the components inside see them, and so does their own class (the
//! specification lets the latter see the outer one). Must not: give the
//! outer component variables or equations of its own.

use super::classes::ClassRef;
use super::modification::Mod;
use super::{Collected, InstId, InstKind, Instance, Instantiator};
use crate::diagnostic::Diagnostic;

impl<'a> Instantiator<'a, '_, '_> {
    /// Instantiates one declared component: an `outer` one refers to its
    /// `inner`, any other is created.
    pub(super) fn component(&mut self, parent: InstId, c: Collected<'a>, depth: usize) -> InstId {
        if c.comp.outer && !c.comp.inner {
            return self.outer_component(parent, c, depth);
        }
        self.declared_component(parent, c, depth)
    }

    fn outer_component(&mut self, parent: InstId, c: Collected<'a>, depth: usize) -> InstId {
        let comp = c.comp;
        let name = comp.name.name.as_str();
        if !c.m.is_empty() {
            // They would be silently dropped: the inner component is the
            // one that exists (specification 5.4).
            self.diags.push(
                Diagnostic::error("E0306", format!("the outer component `{name}` cannot be modified"))
                    .at(comp.modification.as_ref().map_or(comp.name.span, |m| m.span), "modifier of an outer component")
                    .hint(format!("modify the `inner {name}` declaration instead")),
            );
        }
        let inner = match self.find_inner(parent, name) {
            Some(i) => Some(i),
            None => self.default_inner(parent, c, depth),
        };
        let (kind, connector) = match inner {
            Some(inner) => (InstKind::Outer { inner }, self.nodes[inner.0 as usize].connector),
            None => (InstKind::Error, false),
        };
        self.push(Instance {
            name: name.to_string(),
            parent: Some(parent),
            kind,
            children: Vec::new(),
            decl: Some(comp),
            prefixes: comp.prefixes,
            connector,
            protected: comp.protected,
            span: comp.name.span,
        })
    }

    /// The nearest `inner` component named `name` above the instance
    /// `parent` (the instance that declares the `outer` one).
    fn find_inner(&self, parent: InstId, name: &str) -> Option<InstId> {
        let mut cur = self.nodes[parent.0 as usize].parent;
        while let Some(a) = cur {
            let node = &self.nodes[a.0 as usize];
            let found = node.children.iter().copied().find(|ch| {
                let n = &self.nodes[ch.0 as usize];
                n.name == name && n.decl.is_some_and(|d| d.inner)
            });
            if found.is_some() {
                return found;
            }
            if node.parent.is_none() {
                return self.default_inners.iter().copied().find(|d| self.nodes[d.0 as usize].name == name);
            }
            cur = node.parent;
        }
        // The outer component is declared by the model itself.
        self.default_inners.iter().copied().find(|d| self.nodes[d.0 as usize].name == name)
    }

    /// Adds the default `inner` component for an `outer` one that has
    /// none: its declaration, without modifiers, at the top level (W0202);
    /// `None` (E0215) when its class is partial.
    fn default_inner(&mut self, parent: InstId, c: Collected<'a>, depth: usize) -> Option<InstId> {
        let comp = c.comp;
        let ty = comp.type_name.dotted();
        let class = match self.lookup(parent, Some(c.lexical), &comp.type_name) {
            Ok((ClassRef::Class(k), ctx)) => {
                self.eval.redeclared.long_class(self.classes, &self.nodes, k, ctx).map(|(k, _)| k).or(Some(k))
            }
            Ok((ClassRef::Builtin(_), _)) => None,
            Err(d) => {
                self.diags.push(d);
                return None;
            }
        };
        if let Some(k) = class.filter(|k| self.classes.def(*k).partial) {
            let d = Diagnostic::error(
                "E0215",
                format!(
                    "no `inner` component for `outer {ty} {}`, and `{}` is partial, so no default can be made",
                    comp.name.name,
                    self.classes.full_name(k)
                ),
            )
            .at(comp.name.span, "outer component without an inner one")
            .also(self.classes.def(k).name.span, "partial class")
            .hint(format!(
                "declare `inner <a complete class> {}` in the model, or in a component that encloses this one",
                comp.name.name
            ));
            self.unsupported(d);
            return None;
        }
        let root = InstId(0);
        let d = Diagnostic::warning(
            "W0202",
            format!("no `inner` component for `outer {ty} {}`: a default one is added to the model", comp.name.name),
        )
        .at(comp.name.span, "outer component without an inner one")
        .hint(format!("declare `inner {ty} {};` in the model to choose its parameters", comp.name.name));
        self.unsupported(d);
        let collected = Collected { comp, lexical: c.lexical, m: Mod::default(), is_final: None };
        let id = self.declared_component(root, collected, depth.min(1));
        self.default_inners.push(id);
        Some(id)
    }
}
