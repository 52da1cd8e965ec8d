//! Modifiers after name resolution: a tree of `name -> modifier` with
//! bindings that remember the instance they must be evaluated in.
//! Merging follows Modelica: the outer modifier wins over the inner one.

use super::classes::ClassId;
use super::InstId;
use crate::diagnostic::{Diagnostic, Span};
use crate::syntax::ast::{Expr, Ident, ModElement, Modification};

/// A binding expression and the instance whose names it refers to.
#[derive(Clone, Debug)]
pub struct Binding<'a> {
    pub expr: &'a Expr,
    pub scope: InstId,
    /// What to take from the expression's value, outermost first: element
    /// indices (1-based) of an array (a modifier on an array component
    /// without `each` is split over the elements), and fields of a record
    /// (a record's binding is split over its components).
    pub select: Vec<Step>,
    /// Given by a `final` modifier: no one may change it, not even at run
    /// time.
    pub is_final: bool,
}

/// One step of a binding's selection.
#[derive(Clone, Debug, PartialEq)]
pub enum Step {
    /// Element `i` (1-based) of an array.
    Index(usize),
    /// The field of a record.
    Field(String),
    /// Output `k` (from 0) of a call with several outputs: the binding
    /// `(a, b) = f(x)` gives `b` from an initial equation
    /// (`initial_parameters`). Only first.
    Output(usize),
}

#[derive(Clone, Debug, Default)]
pub struct Mod<'a> {
    pub binding: Option<Binding<'a>>,
    pub items: Vec<ModItem<'a>>,
}

#[derive(Clone, Debug)]
pub struct ModItem<'a> {
    pub name: &'a Ident,
    pub each: bool,
    pub is_final: bool,
    pub span: Span,
    pub m: Mod<'a>,
    /// `redeclare` (or `replaceable`) in the modifier: the new element.
    pub redeclare: Option<Redecl<'a>>,
}

/// The element a modifier redeclares (`redeclare model M = N`,
/// `redeclare Real x = 1`), with where it was written: its names are
/// looked up in class `lexical`, its bindings in instance `scope`. For a
/// component, the item's `m` already holds the new declaration's modifier.
#[derive(Clone, Copy, Debug)]
pub struct Redecl<'a> {
    pub element: &'a ModElement,
    pub lexical: Option<ClassId>,
    pub scope: InstId,
    pub span: Span,
}

/// The modifier item for `name` among `items`.
pub fn item<'m, 'a>(items: &'m [ModItem<'a>], name: &str) -> Option<&'m ModItem<'a>> {
    items.iter().find(|i| i.name.name == name)
}

impl<'a> Mod<'a> {
    pub fn is_empty(&self) -> bool {
        self.binding.is_none() && self.items.is_empty()
    }

    /// Converts a modification as written in class `lexical` into a tree;
    /// dotted names (`s.start = 1`) become nested items, repeated names
    /// are merged.
    pub fn from_ast(
        m: Option<&'a Modification>,
        scope: InstId,
        lexical: Option<ClassId>,
        diags: &mut Vec<Diagnostic>,
    ) -> Mod<'a> {
        let Some(m) = m else { return Mod::default() };
        let mut out = Mod {
            binding: m.binding.as_ref().map(|e| Binding { expr: e, scope, select: Vec::new(), is_final: false }),
            items: Vec::with_capacity(m.args.len()),
        };
        for arg in &m.args {
            if let Some(element) = arg.element.as_deref() {
                // `redeclare Real x = 1`: the item's modifier is the new
                // declaration's; `redeclare model M = N`: none.
                let inner = match element {
                    ModElement::Component(c) => Mod::from_ast(c.modification.as_ref(), scope, lexical, diags),
                    ModElement::Class(_) => Mod::default(),
                };
                let redeclare = Some(Redecl { element, lexical, scope, span: arg.span });
                let name = &arg.name.parts[0];
                let item =
                    ModItem { name, each: arg.each, is_final: arg.is_final, span: arg.span, m: inner, redeclare };
                out.add_item(item, diags);
                continue;
            }
            let mut inner = Mod::from_ast(arg.modification.as_ref(), scope, lexical, diags);
            // `a.b.c = v` is `a(b(c = v))`.
            for part in arg.name.parts[1..].iter().rev() {
                inner = Mod {
                    binding: None,
                    items: vec![ModItem {
                        name: part,
                        each: false,
                        is_final: arg.is_final,
                        span: arg.span,
                        m: inner,
                        redeclare: None,
                    }],
                };
            }
            let item = ModItem {
                name: &arg.name.parts[0],
                each: arg.each,
                is_final: arg.is_final,
                span: arg.span,
                m: inner,
                redeclare: None,
            };
            out.add_item(item, diags);
        }
        out
    }

    fn add_item(&mut self, item: ModItem<'a>, diags: &mut Vec<Diagnostic>) {
        if let Some(existing) = self.items.iter_mut().find(|i| i.name.name == item.name.name) {
            if existing.m.binding.is_some() && item.m.binding.is_some() {
                diags.push(
                    Diagnostic::error("E0204", format!("`{}` is modified twice", item.name.name))
                        .at(item.span, "modified again here")
                        .also(existing.span, "first modified here"),
                );
                return;
            }
            let taken = std::mem::take(&mut existing.m);
            existing.m = merge_same_level(taken, item.m, diags);
            existing.each |= item.each;
            existing.is_final |= item.is_final;
            existing.redeclare = item.redeclare.or(existing.redeclare);
        } else {
            self.items.push(item);
        }
    }

    /// This modifier without its class redeclarations (`redeclare model M
    /// = N`), which name classes, not elements.
    pub fn without_classes(&self) -> Mod<'a> {
        let items = self
            .items
            .iter()
            .filter(|i| !matches!(i.redeclare, Some(Redecl { element: ModElement::Class(_), .. })))
            .cloned()
            .collect();
        Mod { binding: self.binding.clone(), items }
    }

    pub fn item(&self, name: &str) -> Option<&ModItem<'a>> {
        item(&self.items, name)
    }

    /// The modifier for element `name`, or empty.
    pub fn child(&self, name: &str) -> Mod<'a> {
        self.item(name)
            .map(|i| {
                let mut m = i.m.clone();
                if let (true, Some(b)) = (i.is_final, &mut m.binding) {
                    b.is_final = true;
                }
                m
            })
            .unwrap_or_default()
    }

    /// The modifier of field `name` of a record whose modifier this is:
    /// the record's binding, if any, split over its fields (and winning
    /// over a field's own), then the item for `name`.
    pub fn field(&self, name: &str) -> Mod<'a> {
        let mut m = self.child(name);
        if let Some(b) = &self.binding {
            let mut b = b.clone();
            b.select.push(Step::Field(name.to_string()));
            m.binding = Some(b);
        }
        m
    }

    /// The part of this modifier that applies to element `i` (1-based) of
    /// an array: bindings not marked `each` select their i-th element.
    pub fn select(&self, i: usize) -> Mod<'a> {
        let binding = self.binding.as_ref().map(|b| {
            let mut b = b.clone();
            b.select.push(Step::Index(i));
            b
        });
        let items = self
            .items
            .iter()
            .map(|it| ModItem { m: if it.each { it.m.clone() } else { it.m.select(i) }, ..it.clone() })
            .collect();
        Mod { binding, items }
    }
}

/// Two modifiers written side by side in one modification list.
fn merge_same_level<'a>(a: Mod<'a>, b: Mod<'a>, diags: &mut Vec<Diagnostic>) -> Mod<'a> {
    let mut out = a;
    if b.binding.is_some() {
        out.binding = b.binding;
    }
    for item in b.items {
        out.add_item(item, diags);
    }
    out
}

/// `outer` applied over `inner`: outer bindings and attributes win. Reports
/// an attempt to change an element declared `final`.
pub fn merge<'a>(outer: Mod<'a>, inner: Mod<'a>, diags: &mut Vec<Diagnostic>) -> Mod<'a> {
    if outer.is_empty() {
        return inner;
    }
    if inner.is_empty() {
        return outer;
    }
    let mut out = inner;
    if outer.binding.is_some() {
        out.binding = outer.binding;
    }
    for o in outer.items {
        match out.items.iter_mut().find(|i| i.name.name == o.name.name) {
            Some(existing) => {
                if existing.is_final {
                    diags.push(
                        Diagnostic::error("E0212", format!("`{}` is final and cannot be modified", o.name.name))
                            .at(o.span, "modified here")
                            .also(existing.span, "declared final here"),
                    );
                    continue;
                }
                let inner_m = std::mem::take(&mut existing.m);
                if o.redeclare.is_some() {
                    // A redeclaration replaces the element: the inner
                    // modifiers were for the old declaration.
                    existing.m = o.m;
                    existing.redeclare = o.redeclare;
                } else {
                    existing.m = merge(o.m, inner_m, diags);
                }
                existing.each |= o.each;
                existing.span = o.span;
            }
            None => out.items.push(o),
        }
    }
    out
}
