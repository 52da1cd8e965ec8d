//! Builds the AST from pest's parse tree.
//!
//! In: a pair of a rule of `vib.pest`. Out: the AST node, with spans offset
//! by `base` into the file. The grammar guarantees the shape of each pair,
//! so this code only walks children; the few checks the grammar cannot
//! express (matching `end` names, number ranges, an expression standing as
//! an equation) become diagnostics. Must not: resolve names or judge
//! whether a construct is supported (that is for the later stages).

use super::ast::*;
use super::Rule;
use crate::diagnostic::{Diagnostic, FileId, Span};
use pest::iterators::Pair;

pub(super) struct Builder<'d> {
    pub file: FileId,
    /// Offset of the parsed slice in the file.
    pub base: usize,
    pub diags: &'d mut Vec<Diagnostic>,
    /// Whitespace and comment runs of the text, in file offsets (see
    /// `syntax::trivia_runs`).
    pub trivia: &'d [(usize, usize)],
}

type P<'i> = Pair<'i, Rule>;

/// Children of a pair without the keyword and punctuation tokens.
fn kids(p: P<'_>) -> impl Iterator<Item = P<'_>> {
    p.into_inner().filter(|c| !is_token(c.as_rule()))
}

fn is_token(r: Rule) -> bool {
    use Rule::*;
    matches!(
        r,
        semi | equals
            | assign
            | EOI
            | kw_end
            | kw_within
            | kw_import
            | kw_extends
            | kw_connect
            | kw_for
            | kw_loop
            | kw_in
            | kw_if
            | kw_then
            | kw_elseif
            | kw_else
            | kw_equation
            | kw_initial
            | kw_annotation
            | kw_public
            | kw_protected
            | kw_algorithm
            | kw_when
            | kw_elsewhen
            | kw_while
            | kw_external
            | kw_constrainedby
            | kw_enumeration
            | kw_der
            | kw_replaceable
            | kw_function
    )
}

/// The element prefixes written before a class or component.
#[derive(Default, Clone, Copy)]
struct ElementPrefixes {
    is_final: bool,
    redeclare: bool,
    replaceable: bool,
    inner: bool,
    outer: bool,
}

impl<'d> Builder<'d> {
    /// The span of a pair, without the whitespace and comments pest may
    /// have taken in at its end.
    fn span(&self, p: &P<'_>) -> Span {
        let s = p.as_span();
        let (start, mut end) = (self.base + s.start(), self.base + s.end());
        if let Ok(k) = self.trivia.binary_search_by_key(&end, |&(_, e)| e) {
            end = self.trivia[k].0.max(start);
        }
        Span::new(self.file, start, end)
    }

    fn ident(&self, p: P<'_>) -> Ident {
        Ident { name: p.as_str().to_string(), span: self.span(&p) }
    }

    pub fn expression_pub(&mut self, p: P<'_>) -> Expr {
        self.expression(p)
    }

    pub fn name_pub(&mut self, p: P<'_>) -> Name {
        self.name(p)
    }

    pub fn within(&mut self, p: P<'_>) -> Option<Name> {
        kids(p).find(|c| c.as_rule() == Rule::name).map(|n| self.name(n))
    }

    pub fn top_class_item(&mut self, p: P<'_>) -> Option<ClassDef> {
        let top = kids(p).find(|c| c.as_rule() == Rule::top_class)?;
        let mut is_final = false;
        let mut def = None;
        for c in kids(top) {
            match c.as_rule() {
                Rule::kw_final => is_final = true,
                Rule::class_definition => def = Some(self.class_definition(c)),
                _ => {}
            }
        }
        let mut def = def?;
        def.is_final = is_final;
        Some(def)
    }

    fn class_definition(&mut self, p: P<'_>) -> ClassDef {
        let span = self.span(&p);
        let mut partial = false;
        let mut encapsulated = false;
        let mut kind = ClassKind::Model;
        let mut purity = Purity::Unspecified;
        let mut spec = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::kw_partial => partial = true,
                Rule::kw_encapsulated => encapsulated = true,
                Rule::class_prefix => (kind, purity) = class_kind(c),
                Rule::class_specifier => spec = c.into_inner().next(),
                _ => {}
            }
        }
        let spec = spec.expect("class specifier");
        let (name, doc, body) = match spec.as_rule() {
            Rule::short_class_specifier => self.short_class(spec),
            Rule::der_class_specifier => self.der_class(spec),
            Rule::extends_class_specifier => self.extends_class(spec),
            _ => self.long_class(spec),
        };
        ClassDef {
            name,
            kind,
            partial,
            doc,
            body,
            span,
            encapsulated,
            purity,
            is_final: false,
            redeclare: false,
            replaceable: false,
            inner: false,
            outer: false,
            constrainedby: None,
        }
    }

    /// `short_class_definition` of a modifier: `[partial] prefix short-spec`.
    fn short_class_definition(&mut self, p: P<'_>) -> ClassDef {
        let span = self.span(&p);
        let mut partial = false;
        let mut kind = ClassKind::Model;
        let mut purity = Purity::Unspecified;
        let mut parts = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::kw_partial => partial = true,
                Rule::class_prefix => (kind, purity) = class_kind(c),
                Rule::short_class_specifier => parts = Some(self.short_class(c)),
                _ => {}
            }
        }
        let (name, doc, body) = parts.expect("short class specifier");
        ClassDef {
            name,
            kind,
            partial,
            doc,
            body,
            span,
            encapsulated: false,
            purity,
            is_final: false,
            redeclare: false,
            replaceable: false,
            inner: false,
            outer: false,
            constrainedby: None,
        }
    }

    fn check_end_name(&mut self, name: &Ident, end_name: &Ident) {
        if end_name.name != name.name {
            self.diags.push(
                Diagnostic::error("E0105", format!("`end {}` closes class `{}`", end_name.name, name.name))
                    .at(end_name.span, format!("expected `end {};`", name.name))
                    .also(name.span, "class opened here")
                    .hint(format!("write `end {};`", name.name)),
            );
        }
    }

    fn long_class(&mut self, p: P<'_>) -> (Ident, Option<String>, ClassBody) {
        let mut it = kids(p);
        let name = self.ident(it.next().expect("class name"));
        let doc = self.string_comment(it.next().expect("string comment"));
        let composition = self.composition(it.next().expect("composition"));
        let end_name = self.ident(it.next().expect("end name"));
        self.check_end_name(&name, &end_name);
        (name, doc, ClassBody::Long(composition))
    }

    fn extends_class(&mut self, p: P<'_>) -> (Ident, Option<String>, ClassBody) {
        let mut name = None;
        let mut modification = None;
        let mut doc = None;
        let mut composition = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::IDENT if name.is_none() => name = Some(self.ident(c)),
                Rule::IDENT => {
                    let end_name = self.ident(c);
                    if let Some(n) = &name {
                        self.check_end_name(n, &end_name);
                    }
                }
                Rule::class_modification => modification = Some(self.class_modification(c)),
                Rule::string_comment => doc = self.string_comment(c),
                Rule::composition => composition = Some(self.composition(c)),
                _ => {}
            }
        }
        let body = ClassBody::Extends(ExtendsClass { modification, composition: composition.unwrap_or_default() });
        (name.expect("class name"), doc, body)
    }

    fn short_class(&mut self, p: P<'_>) -> (Ident, Option<String>, ClassBody) {
        let mut it = kids(p);
        let name = self.ident(it.next().expect("short class name"));
        let rhs = it.next().expect("short class body");
        if rhs.as_rule() == Rule::enumeration_body {
            let mut literals = Vec::new();
            let mut open = false;
            let mut doc = None;
            for c in kids(rhs) {
                match c.as_rule() {
                    Rule::enum_colon => open = true,
                    Rule::enum_list => {
                        for lit in kids(c) {
                            let mut li = kids(lit);
                            let name = self.ident(li.next().expect("literal name"));
                            let doc = li.next().and_then(|cm| self.comment(cm).0);
                            literals.push(EnumLiteral { name, doc });
                        }
                    }
                    Rule::comment => doc = self.comment(c).0,
                    _ => {}
                }
            }
            return (name, doc, ClassBody::Enumeration { literals, open });
        }
        let mut causality = Causality::None;
        let mut base = None;
        let mut subscripts = Vec::new();
        let mut modification = None;
        let mut doc = None;
        for c in kids(rhs) {
            match c.as_rule() {
                Rule::base_prefix => {
                    for k in c.into_inner() {
                        causality = match k.as_rule() {
                            Rule::kw_input => Causality::Input,
                            _ => Causality::Output,
                        };
                    }
                }
                Rule::type_specifier => base = Some(self.type_specifier(c)),
                Rule::array_subscripts => subscripts = self.subscripts(c),
                Rule::class_modification => modification = Some(self.class_modification(c)),
                Rule::comment => doc = self.comment(c).0,
                _ => {}
            }
        }
        let body = ClassBody::Short(ShortClass { causality, base: base.expect("base"), subscripts, modification });
        (name, doc, body)
    }

    fn der_class(&mut self, p: P<'_>) -> (Ident, Option<String>, ClassBody) {
        let mut name = None;
        let mut function = None;
        let mut wrt = Vec::new();
        let mut doc = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::IDENT if name.is_none() => name = Some(self.ident(c)),
                Rule::IDENT => wrt.push(self.ident(c)),
                Rule::type_specifier => function = Some(self.type_specifier(c)),
                Rule::comment => doc = self.comment(c).0,
                _ => {}
            }
        }
        (name.expect("class name"), doc, ClassBody::Der { function: function.expect("function"), wrt })
    }

    fn composition(&mut self, p: P<'_>) -> Composition {
        let mut comp = Composition::default();
        for c in kids(p) {
            match c.as_rule() {
                Rule::element_list => self.element_list(c, false, &mut comp),
                Rule::public_section => {
                    for l in kids(c) {
                        self.element_list(l, false, &mut comp);
                    }
                }
                Rule::protected_section => {
                    for l in kids(c) {
                        self.element_list(l, true, &mut comp);
                    }
                }
                Rule::equation_section => {
                    for e in kids(c) {
                        let eq = self.equation(e);
                        comp.equations.push(eq);
                    }
                }
                Rule::initial_equation_section => {
                    for e in kids(c) {
                        let eq = self.equation(e);
                        comp.initial_equations.push(eq);
                    }
                }
                Rule::algorithm_section => {
                    let a = self.algorithm(c);
                    comp.algorithms.push(a);
                }
                Rule::initial_algorithm_section => {
                    let a = self.algorithm(c);
                    comp.initial_algorithms.push(a);
                }
                Rule::external_clause => comp.external = Some(self.external(c)),
                Rule::annotation_item => {
                    if let Some(a) = kids(c).next() {
                        let m = self.annotation(a);
                        comp.annotations.push(m);
                    }
                }
                _ => {}
            }
        }
        comp
    }

    fn algorithm(&mut self, p: P<'_>) -> Algorithm {
        let span = self.span(&p);
        let statements = kids(p).map(|s| self.statement(s)).collect();
        Algorithm { statements, span }
    }

    fn external(&mut self, p: P<'_>) -> External {
        let span = self.span(&p);
        let mut ext = External { language: None, call: None, annotation: None, span };
        for c in kids(p) {
            match c.as_rule() {
                Rule::language_specification => {
                    ext.language = c.into_inner().next().map(|s| self.string_literal(s));
                }
                Rule::external_function_call => {
                    let mut output = None;
                    let mut function = None;
                    let mut args = Vec::new();
                    for k in kids(c) {
                        match k.as_rule() {
                            Rule::component_reference => output = Some(self.component_reference(k)),
                            Rule::IDENT => function = Some(self.ident(k)),
                            Rule::expression => args.push(self.expression(k)),
                            _ => {}
                        }
                    }
                    ext.call = Some(ExternalCall { output, function: function.expect("external function"), args });
                }
                Rule::annotation => ext.annotation = Some(self.annotation(c)),
                _ => {}
            }
        }
        ext
    }

    fn element_list(&mut self, p: P<'_>, protected: bool, comp: &mut Composition) {
        for e in kids(p) {
            let mut pre = ElementPrefixes::default();
            for inner in kids(e) {
                match inner.as_rule() {
                    Rule::kw_final => pre.is_final = true,
                    Rule::kw_redeclare => pre.redeclare = true,
                    Rule::kw_inner => pre.inner = true,
                    Rule::kw_outer => pre.outer = true,
                    Rule::import_clause => self.import(inner, comp),
                    Rule::extends_clause => {
                        let x = self.extends(inner, protected);
                        comp.elements.push(Element::Extends(x));
                    }
                    Rule::class_definition => {
                        let c = self.class_definition(inner);
                        comp.elements.push(Element::Class(with_class_prefixes(c, pre, None)));
                    }
                    Rule::component_clause => {
                        for c in self.component_clause(inner, protected, pre, None) {
                            comp.elements.push(Element::Component(c));
                        }
                    }
                    Rule::replaceable_element => {
                        pre.replaceable = true;
                        let mut constraint = None;
                        let mut body = None;
                        for k in kids(inner) {
                            match k.as_rule() {
                                Rule::constraining_clause => constraint = Some(self.constraining_clause(k)),
                                Rule::comment => {
                                    if let Some(cc) = constraint.as_mut() {
                                        let (doc, ann) = self.comment(k);
                                        cc.doc = doc;
                                        cc.annotation = ann;
                                    }
                                }
                                _ => body = Some(k),
                            }
                        }
                        let body = body.expect("replaceable element");
                        if body.as_rule() == Rule::class_definition {
                            let c = self.class_definition(body);
                            comp.elements.push(Element::Class(with_class_prefixes(c, pre, constraint)));
                        } else {
                            for c in self.component_clause(body, protected, pre, constraint.as_ref()) {
                                comp.elements.push(Element::Component(c));
                            }
                        }
                    }
                    _ => {}
                }
            }
        }
    }

    fn import(&mut self, p: P<'_>, comp: &mut Composition) {
        let span = self.span(&p);
        let spec = kids(p).find(|c| c.as_rule() != Rule::comment).expect("import spec");
        let kind = match spec.as_rule() {
            Rule::import_alias => {
                let mut it = kids(spec);
                let alias = self.ident(it.next().expect("alias"));
                ImportKind::Alias(alias, self.name(it.next().expect("name")))
            }
            Rule::import_multiple => {
                let mut it = kids(spec);
                let prefix = self.name(it.next().expect("name"));
                for id in it {
                    let id = self.ident(id);
                    let mut n = prefix.clone();
                    n.span = prefix.span.to(id.span);
                    n.parts.push(id);
                    comp.elements.push(Element::Import(Import { kind: ImportKind::Single(n), span }));
                }
                return;
            }
            Rule::import_wildcard => ImportKind::Wildcard(self.name(kids(spec).next().expect("name"))),
            _ => ImportKind::Single(self.name(kids(spec).next().expect("name"))),
        };
        comp.elements.push(Element::Import(Import { kind, span }));
    }

    fn extends(&mut self, p: P<'_>, protected: bool) -> Extends {
        let span = self.span(&p);
        let mut base = None;
        let mut modification = None;
        let mut annotation = None;
        let mut breaks = Vec::new();
        for c in kids(p) {
            match c.as_rule() {
                Rule::type_specifier => base = Some(self.type_specifier(c)),
                Rule::extends_modification => {
                    let mspan = self.span(&c);
                    let mut args = Vec::new();
                    for a in kids(c) {
                        let a = a.into_inner().next().expect("extends argument");
                        if a.as_rule() == Rule::inheritance_modification {
                            let bspan = self.span(&a);
                            let target = kids(a).find(|k| k.as_rule() != Rule::kw_break).expect("break target");
                            let kind = if target.as_rule() == Rule::connect_clause {
                                let mut it = kids(target);
                                let x = self.component_reference(it.next().expect("connect a"));
                                let y = self.component_reference(it.next().expect("connect b"));
                                BreakKind::Connect(x, y)
                            } else {
                                BreakKind::Element(self.ident(target))
                            };
                            breaks.push(InheritanceBreak { kind, span: bspan });
                        } else {
                            args.push(self.argument(a));
                        }
                    }
                    modification = Some(Modification { args, binding: None, span: mspan });
                }
                Rule::annotation => annotation = Some(self.annotation(c)),
                _ => {}
            }
        }
        Extends { base: base.expect("extends base"), modification, protected, span, annotation, breaks }
    }

    fn constraining_clause(&mut self, p: P<'_>) -> ConstrainingClause {
        let span = self.span(&p);
        let mut base = None;
        let mut modification = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::type_specifier => base = Some(self.type_specifier(c)),
                Rule::class_modification => modification = Some(self.class_modification(c)),
                _ => {}
            }
        }
        ConstrainingClause { base: base.expect("constraining type"), modification, doc: None, annotation: None, span }
    }

    /// A component clause (or `component_clause1` of a modifier): one
    /// component per declared name.
    fn component_clause(
        &mut self,
        p: P<'_>,
        protected: bool,
        pre: ElementPrefixes,
        constraint: Option<&ConstrainingClause>,
    ) -> Vec<Component> {
        let mut prefixes = Prefixes::default();
        let mut type_name = None;
        let mut type_subscripts = Vec::new();
        let mut out = Vec::new();
        for c in kids(p) {
            match c.as_rule() {
                Rule::type_prefix => {
                    for k in c.into_inner() {
                        match k.as_rule() {
                            Rule::kw_flow => prefixes.flow = true,
                            Rule::kw_stream => prefixes.stream = true,
                            Rule::kw_discrete => prefixes.variability = Variability::Discrete,
                            Rule::kw_parameter => prefixes.variability = Variability::Parameter,
                            Rule::kw_constant => prefixes.variability = Variability::Constant,
                            Rule::kw_input => prefixes.causality = Causality::Input,
                            Rule::kw_output => prefixes.causality = Causality::Output,
                            _ => {}
                        }
                    }
                }
                Rule::type_specifier => type_name = Some(self.type_specifier(c)),
                Rule::array_subscripts => type_subscripts = self.subscripts(c),
                Rule::component_list | Rule::component_declaration1 => {
                    let type_name = type_name.clone().expect("type before components");
                    let decls: Vec<P<'_>> =
                        if c.as_rule() == Rule::component_list { kids(c).collect() } else { vec![c] };
                    for decl in decls {
                        let mut comp = self.component_declaration(decl, prefixes, &type_name, &type_subscripts);
                        comp.protected = protected;
                        comp.is_final = pre.is_final;
                        comp.redeclare = pre.redeclare;
                        comp.replaceable = pre.replaceable;
                        comp.inner = pre.inner;
                        comp.outer = pre.outer;
                        comp.constrainedby = constraint.cloned();
                        out.push(comp);
                    }
                }
                _ => {}
            }
        }
        out
    }

    fn component_declaration(
        &mut self,
        p: P<'_>,
        prefixes: Prefixes,
        type_name: &Name,
        type_subscripts: &[Subscript],
    ) -> Component {
        let span = self.span(&p);
        let mut name = None;
        let mut subscripts = Vec::new();
        let mut modification = None;
        let mut doc = None;
        let mut annotation = None;
        let mut condition = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::IDENT => name = Some(self.ident(c)),
                Rule::array_subscripts => subscripts = self.subscripts(c),
                Rule::modification => modification = Some(self.modification(c)),
                Rule::condition_attribute => {
                    condition = kids(c).next().map(|e| self.expression(e));
                }
                Rule::comment => (doc, annotation) = self.comment(c),
                _ => {}
            }
        }
        Component {
            prefixes,
            type_name: type_name.clone(),
            type_subscripts: type_subscripts.to_vec(),
            name: name.expect("component name"),
            subscripts,
            modification,
            doc,
            protected: false,
            is_final: false,
            span,
            condition,
            inner: false,
            outer: false,
            replaceable: false,
            redeclare: false,
            constrainedby: None,
            annotation,
        }
    }

    fn name(&mut self, p: P<'_>) -> Name {
        let span = self.span(&p);
        let parts = p.into_inner().filter(|c| c.as_rule() == Rule::IDENT).map(|c| self.ident(c)).collect();
        Name { parts, span, global: false }
    }

    /// `[.] name`.
    fn type_specifier(&mut self, p: P<'_>) -> Name {
        let span = self.span(&p);
        let mut global = false;
        let mut out = None;
        for c in p.into_inner() {
            match c.as_rule() {
                Rule::global_dot => global = true,
                Rule::name => out = Some(self.name(c)),
                _ => {}
            }
        }
        let mut n = out.expect("name");
        n.global = global;
        n.span = span;
        n
    }

    fn modification(&mut self, p: P<'_>) -> Modification {
        let span = self.span(&p);
        let mut m = Modification { args: Vec::new(), binding: None, span };
        for c in kids(p) {
            match c.as_rule() {
                Rule::class_modification => m.args = self.class_modification(c).args,
                Rule::modification_expression => {
                    let inner = c.into_inner().next().expect("modification expression");
                    m.binding = Some(match inner.as_rule() {
                        Rule::kw_break => Expr { kind: ExprKind::Break, span: self.span(&inner) },
                        _ => self.expression(inner),
                    });
                }
                _ => {}
            }
        }
        m
    }

    fn class_modification(&mut self, p: P<'_>) -> Modification {
        let span = self.span(&p);
        let mut args = Vec::new();
        for a in kids(p) {
            args.push(self.argument(a));
        }
        Modification { args, binding: None, span }
    }

    fn argument(&mut self, p: P<'_>) -> ModArg {
        let span = self.span(&p);
        let mut arg = ModArg {
            each: false,
            is_final: false,
            name: Name { parts: Vec::new(), span, global: false },
            modification: None,
            span,
            redeclare: false,
            replaceable: false,
            element: None,
            constrainedby: None,
        };
        let inner = p.into_inner().next().expect("argument body");
        for c in kids(inner) {
            match c.as_rule() {
                Rule::kw_each => arg.each = true,
                Rule::kw_final => arg.is_final = true,
                Rule::kw_redeclare => arg.redeclare = true,
                Rule::element_modification => {
                    for k in kids(c) {
                        match k.as_rule() {
                            Rule::name => arg.name = self.name(k),
                            Rule::modification => arg.modification = Some(self.modification(k)),
                            _ => {}
                        }
                    }
                }
                Rule::element_replaceable => {
                    arg.replaceable = true;
                    for k in kids(c) {
                        match k.as_rule() {
                            Rule::constraining_clause => arg.constrainedby = Some(self.constraining_clause(k)),
                            _ => self.mod_element(k, &mut arg),
                        }
                    }
                }
                Rule::short_class_definition | Rule::component_clause1 => self.mod_element(c, &mut arg),
                _ => {}
            }
        }
        arg
    }

    /// The class or component of a redeclaration or replaceable modifier.
    fn mod_element(&mut self, p: P<'_>, arg: &mut ModArg) {
        let pre = ElementPrefixes {
            is_final: arg.is_final,
            redeclare: arg.redeclare,
            replaceable: arg.replaceable,
            inner: false,
            outer: false,
        };
        let element = match p.as_rule() {
            Rule::short_class_definition => {
                let c = self.short_class_definition(p);
                ModElement::Class(with_class_prefixes(c, pre, arg.constrainedby.clone()))
            }
            _ => {
                let Some(c) = self.component_clause(p, false, pre, arg.constrainedby.as_ref()).pop() else { return };
                ModElement::Component(c)
            }
        };
        let id = match &element {
            ModElement::Class(c) => c.name.clone(),
            ModElement::Component(c) => c.name.clone(),
        };
        arg.name = Name { span: id.span, parts: vec![id], global: false };
        arg.element = Some(Box::new(element));
    }

    fn annotation(&mut self, p: P<'_>) -> Modification {
        let cm = kids(p).find(|c| c.as_rule() == Rule::class_modification).expect("annotation body");
        self.class_modification(cm)
    }

    /// A description: the string and the annotation.
    fn comment(&mut self, p: P<'_>) -> (Option<String>, Option<Modification>) {
        let mut doc = None;
        let mut annotation = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::string_comment => doc = self.string_comment(c),
                Rule::annotation => annotation = Some(self.annotation(c)),
                _ => {}
            }
        }
        (doc, annotation)
    }

    fn string_literal(&mut self, s: P<'_>) -> String {
        unescape(s.into_inner().next().map_or("", |i| i.as_str()))
    }

    fn string_comment(&mut self, p: P<'_>) -> Option<String> {
        let mut out: Option<String> = None;
        for s in p.into_inner() {
            if s.as_rule() == Rule::STRING {
                let text = self.string_literal(s);
                out = Some(out.unwrap_or_default() + &text);
            }
        }
        out
    }

    // ------------------------------------------------------------ equations

    fn equation(&mut self, p: P<'_>) -> Equation {
        let span = self.span(&p);
        let body = kids(p).find(|c| c.as_rule() != Rule::comment).expect("equation body");
        let kind = match body.as_rule() {
            Rule::connect_clause => {
                let mut it = kids(body);
                let a = self.component_reference(it.next().expect("connect a"));
                let b = self.component_reference(it.next().expect("connect b"));
                EquationKind::Connect { a, b }
            }
            Rule::for_equation => {
                let mut indices = Vec::new();
                let mut eqs = Vec::new();
                for c in kids(body) {
                    match c.as_rule() {
                        Rule::for_indices => indices = self.for_indices(c),
                        Rule::equation => eqs.push(self.equation(c)),
                        _ => {}
                    }
                }
                EquationKind::For { indices, body: eqs }
            }
            Rule::when_equation => {
                let mut branches = Vec::new();
                let mut cond: Option<Expr> = None;
                for c in kids(body) {
                    match c.as_rule() {
                        Rule::expression => cond = Some(self.expression(c)),
                        Rule::equation_block => {
                            let eqs: Vec<Equation> = kids(c).map(|e| self.equation(e)).collect();
                            if let Some(cnd) = cond.take() {
                                branches.push((cnd, eqs));
                            }
                        }
                        _ => {}
                    }
                }
                EquationKind::When { branches }
            }
            Rule::if_equation => {
                let mut branches = Vec::new();
                let mut otherwise = Vec::new();
                let mut cond: Option<Expr> = None;
                for c in kids(body) {
                    match c.as_rule() {
                        Rule::expression => cond = Some(self.expression(c)),
                        Rule::equation_block => {
                            let eqs: Vec<Equation> = kids(c).map(|e| self.equation(e)).collect();
                            match cond.take() {
                                Some(cnd) => branches.push((cnd, eqs)),
                                None => otherwise = eqs,
                            }
                        }
                        _ => {}
                    }
                }
                EquationKind::If { branches, otherwise }
            }
            _ => {
                let mut it = kids(body);
                let lhs = self.simple_expression(it.next().expect("lhs"));
                match it.next() {
                    Some(rhs) => EquationKind::Simple { lhs, rhs: self.expression(rhs) },
                    None if matches!(lhs.kind, ExprKind::Call { .. }) => EquationKind::Call(lhs),
                    None => {
                        self.diags.push(
                            Diagnostic::error("E0101", "syntax error: an expression alone is not an equation")
                                .at(lhs.span, "expected `=` and a right-hand side after this")
                                .hint("write `lhs = rhs;`"),
                        );
                        EquationKind::Call(lhs)
                    }
                }
            }
        };
        Equation { kind, span }
    }

    fn for_indices(&mut self, p: P<'_>) -> Vec<(Ident, Option<Expr>)> {
        let mut indices = Vec::new();
        for fi in kids(p) {
            let mut it = kids(fi);
            let id = self.ident(it.next().expect("loop variable"));
            let range = it.next().map(|e| self.expression(e));
            indices.push((id, range));
        }
        indices
    }

    // ----------------------------------------------------------- statements

    fn statement(&mut self, p: P<'_>) -> Statement {
        let span = self.span(&p);
        let body = kids(p).find(|c| c.as_rule() != Rule::comment).expect("statement body");
        let kind = match body.as_rule() {
            Rule::kw_break => StatementKind::Break,
            Rule::kw_return => StatementKind::Return,
            Rule::assign_or_call => {
                let mut it = kids(body);
                let target = it.next().expect("reference");
                let target_span = self.span(&target);
                let cref = self.component_reference(target);
                let rest = it.next().expect("assignment or arguments");
                match rest.as_rule() {
                    Rule::function_call_args => {
                        let cspan = target_span.to(self.span(&rest));
                        StatementKind::Call(self.call_from(cref, rest, cspan))
                    }
                    _ => StatementKind::Assign { lhs: cref, rhs: self.expression(rest) },
                }
            }
            Rule::tuple_assignment => {
                let mut outputs = Vec::new();
                let mut cref = None;
                let mut call = None;
                for c in kids(body) {
                    match c.as_rule() {
                        Rule::output_expression_list => outputs = self.output_expression_list(c),
                        Rule::component_reference => cref = Some(c),
                        Rule::function_call_args => {
                            let head = cref.take().expect("function name");
                            let cspan = self.span(&head).to(self.span(&c));
                            let r = self.component_reference(head);
                            call = Some(self.call_from(r, c, cspan));
                        }
                        _ => {}
                    }
                }
                StatementKind::TupleAssign { outputs, call: call.expect("call") }
            }
            Rule::if_statement => {
                let mut branches = Vec::new();
                let mut otherwise = Vec::new();
                let mut cond: Option<Expr> = None;
                for c in kids(body) {
                    match c.as_rule() {
                        Rule::expression => cond = Some(self.expression(c)),
                        Rule::statement_block => {
                            let ss = self.statement_block(c);
                            match cond.take() {
                                Some(cnd) => branches.push((cnd, ss)),
                                None => otherwise = ss,
                            }
                        }
                        _ => {}
                    }
                }
                StatementKind::If { branches, otherwise }
            }
            Rule::when_statement => {
                let mut branches = Vec::new();
                let mut cond: Option<Expr> = None;
                for c in kids(body) {
                    match c.as_rule() {
                        Rule::expression => cond = Some(self.expression(c)),
                        Rule::statement_block => {
                            let ss = self.statement_block(c);
                            if let Some(cnd) = cond.take() {
                                branches.push((cnd, ss));
                            }
                        }
                        _ => {}
                    }
                }
                StatementKind::When { branches }
            }
            Rule::for_statement => {
                let mut indices = Vec::new();
                let mut stmts = Vec::new();
                for c in kids(body) {
                    match c.as_rule() {
                        Rule::for_indices => indices = self.for_indices(c),
                        Rule::statement_block => stmts = self.statement_block(c),
                        _ => {}
                    }
                }
                StatementKind::For { indices, body: stmts }
            }
            _ => {
                // while_statement
                let mut condition = None;
                let mut stmts = Vec::new();
                for c in kids(body) {
                    match c.as_rule() {
                        Rule::expression => condition = Some(self.expression(c)),
                        Rule::statement_block => stmts = self.statement_block(c),
                        _ => {}
                    }
                }
                StatementKind::While { condition: condition.expect("while condition"), body: stmts }
            }
        };
        Statement { kind, span }
    }

    fn statement_block(&mut self, p: P<'_>) -> Vec<Statement> {
        kids(p).map(|s| self.statement(s)).collect()
    }

    // ---------------------------------------------------------- expressions

    fn expression(&mut self, p: P<'_>) -> Expr {
        let inner = p.into_inner().next().expect("expression body");
        match inner.as_rule() {
            Rule::if_expression => self.if_expression(inner),
            _ => self.simple_expression(inner),
        }
    }

    fn if_expression(&mut self, p: P<'_>) -> Expr {
        let span = self.span(&p);
        let exprs: Vec<Expr> = kids(p).map(|e| self.expression(e)).collect();
        let mut it = exprs.into_iter();
        let mut branches = Vec::new();
        let mut rest: Vec<Expr> = Vec::new();
        while let Some(e) = it.next() {
            match it.next() {
                Some(then) => branches.push((e, then)),
                None => rest.push(e),
            }
        }
        let otherwise = Box::new(rest.pop().expect("else branch"));
        Expr { kind: ExprKind::If { branches, otherwise }, span }
    }

    fn simple_expression(&mut self, p: P<'_>) -> Expr {
        let span = self.span(&p);
        let mut parts: Vec<Expr> = kids(p).map(|c| self.logical(c)).collect();
        match parts.len() {
            1 => parts.pop().expect("one"),
            2 => {
                let stop = parts.pop().expect("stop");
                let start = parts.pop().expect("start");
                Expr { kind: ExprKind::Range { start: Box::new(start), step: None, stop: Box::new(stop) }, span }
            }
            _ => {
                let stop = parts.pop().expect("stop");
                let step = parts.pop().expect("step");
                let start = parts.pop().expect("start");
                Expr {
                    kind: ExprKind::Range { start: Box::new(start), step: Some(Box::new(step)), stop: Box::new(stop) },
                    span,
                }
            }
        }
    }

    /// logical_expression, logical_term: left-associative chains.
    fn logical(&mut self, p: P<'_>) -> Expr {
        match p.as_rule() {
            Rule::logical_expression | Rule::logical_term => self.chain(p),
            Rule::logical_factor => {
                let span = self.span(&p);
                let mut negate = false;
                let mut operand = None;
                for c in p.into_inner() {
                    match c.as_rule() {
                        Rule::op_not => negate = true,
                        _ => operand = Some(self.relation(c)),
                    }
                }
                let operand = operand.expect("relation");
                if negate {
                    Expr { kind: ExprKind::Unary { op: UnOp::Not, operand: Box::new(operand) }, span }
                } else {
                    operand
                }
            }
            _ => self.relation(p),
        }
    }

    /// Folds `a op b op c` left to right, without recursion on chain length.
    fn chain(&mut self, p: P<'_>) -> Expr {
        let mut acc: Option<Expr> = None;
        let mut op: Option<BinOp> = None;
        let mut leading_minus: Option<(UnOp, Span)> = None;
        for c in p.into_inner() {
            match c.as_rule() {
                Rule::op_or => op = Some(BinOp::Or),
                Rule::op_and => op = Some(BinOp::And),
                Rule::add_op | Rule::mul_op | Rule::pow_op | Rule::rel_op => {
                    let o = bin_op(c.as_str());
                    if acc.is_none() {
                        let un = if o == BinOp::Sub { UnOp::Neg } else { UnOp::Plus };
                        leading_minus = Some((un, self.span(&c)));
                    } else {
                        op = Some(o);
                    }
                }
                _ => {
                    let mut operand = self.operand(c);
                    if acc.is_none() {
                        if let Some((un, s)) = leading_minus.take() {
                            // Unary minus binds looser than `*` and `^` (as in
                            // Modelica): `-a*b` is `-(a*b)`. The grammar puts the
                            // sign before the first term, so it wraps only that term.
                            let span = s.to(operand.span);
                            operand = Expr { kind: ExprKind::Unary { op: un, operand: Box::new(operand) }, span };
                        }
                        acc = Some(operand);
                    } else {
                        let lhs = acc.take().expect("lhs");
                        let span = lhs.span.to(operand.span);
                        let o = op.take().expect("operator");
                        acc = Some(Expr {
                            kind: ExprKind::Binary { op: o, lhs: Box::new(lhs), rhs: Box::new(operand) },
                            span,
                        });
                    }
                }
            }
        }
        acc.expect("chain operand")
    }

    fn operand(&mut self, p: P<'_>) -> Expr {
        match p.as_rule() {
            Rule::logical_term | Rule::logical_factor | Rule::logical_expression => self.logical(p),
            Rule::relation | Rule::arithmetic_expression | Rule::term | Rule::factor => self.chain(p),
            Rule::primary => self.primary(p),
            _ => self.chain(p),
        }
    }

    fn relation(&mut self, p: P<'_>) -> Expr {
        self.chain(p)
    }

    fn primary(&mut self, p: P<'_>) -> Expr {
        let span = self.span(&p);
        let inner = p.into_inner().next().expect("primary body");
        let kind = match inner.as_rule() {
            Rule::UNSIGNED_NUMBER => {
                let text = inner.as_str();
                let integer = !text.contains(['.', 'e', 'E']);
                let value: f64 = text.parse().unwrap_or(f64::NAN);
                if !value.is_finite() {
                    self.diags.push(
                        Diagnostic::error("E0106", format!("number `{text}` is out of range"))
                            .at(span, "does not fit a 64-bit float"),
                    );
                }
                ExprKind::Number { value, integer }
            }
            Rule::STRING => ExprKind::String(self.string_literal(inner)),
            Rule::kw_true => ExprKind::Bool(true),
            Rule::kw_false => ExprKind::Bool(false),
            Rule::keyword_call => {
                let mut it = kids(inner);
                let id = self.ident(it.next().expect("keyword"));
                let func = Name { span: id.span, parts: vec![id], global: false };
                let args = it.next().expect("arguments");
                return self.call_args(func, args, span);
            }
            Rule::ref_or_call => {
                let mut it = kids(inner);
                let cref = self.component_reference(it.next().expect("reference"));
                match it.next() {
                    Some(args) => return self.call_from(cref, args, span),
                    None => ExprKind::Ref(cref),
                }
            }
            Rule::paren_expression => {
                let mut items = Vec::new();
                let mut subs = None;
                for c in kids(inner) {
                    match c.as_rule() {
                        Rule::output_expression_list => items = self.output_expression_list(c),
                        _ => subs = Some(self.subscripts(c)),
                    }
                }
                let base = if items.len() == 1 && items[0].is_some() {
                    let mut e = items.pop().flatten().expect("one");
                    e.span = span;
                    e
                } else if items.len() == 1 {
                    Expr { kind: ExprKind::Tuple(Vec::new()), span }
                } else {
                    Expr { kind: ExprKind::Tuple(items), span }
                };
                match subs {
                    None => return base,
                    Some(subscripts) => ExprKind::Index { base: Box::new(base), subscripts },
                }
            }
            Rule::array_constructor => {
                let mut items = Vec::new();
                let mut indices = None;
                for c in kids(inner) {
                    match c.as_rule() {
                        Rule::for_clause => indices = Some(self.for_clause(c)),
                        _ => items.push(self.expression(c)),
                    }
                }
                match (indices, items.pop()) {
                    (Some(indices), Some(body)) => ExprKind::Comprehension { body: Box::new(body), indices },
                    (_, last) => {
                        items.extend(last);
                        ExprKind::Array(items)
                    }
                }
            }
            Rule::matrix_constructor => {
                ExprKind::Matrix(kids(inner).map(|row| kids(row).map(|e| self.expression(e)).collect()).collect())
            }
            Rule::end_expression => ExprKind::End,
            r => unreachable!("primary {r:?}"),
        };
        Expr { kind, span }
    }

    fn for_clause(&mut self, p: P<'_>) -> Vec<(Ident, Option<Expr>)> {
        let fi = kids(p).next().expect("for indices");
        self.for_indices(fi)
    }

    fn output_expression_list(&mut self, p: P<'_>) -> Vec<Option<Expr>> {
        kids(p).map(|slot| kids(slot).next().map(|e| self.expression(e))).collect()
    }

    /// A call through a component reference: the function's name is the
    /// reference's identifiers. A subscripted reference (`a[1].f(x)`) is
    /// valid syntax but names no function vibc can call.
    fn call_from(&mut self, cref: ComponentRef, args: P<'_>, span: Span) -> Expr {
        if let Some(p) = cref.parts.iter().find(|p| !p.subscripts.is_empty()) {
            self.diags.push(
                Diagnostic::error("E0310", "calling a function through a subscripted component is not supported yet")
                    .at(p.ident.span, "subscripted here"),
            );
        }
        let func =
            Name { parts: cref.parts.into_iter().map(|p| p.ident).collect(), span: cref.span, global: cref.global };
        self.call_args(func, args, span)
    }

    /// The arguments of a call (`function_call_args`).
    fn call_args(&mut self, func: Name, p: P<'_>, span: Span) -> Expr {
        let mut args: Vec<Expr> = Vec::new();
        let mut named: Vec<(Ident, Expr)> = Vec::new();
        if let Some(list) = kids(p).next() {
            for a in kids(list) {
                match a.as_rule() {
                    Rule::for_clause => {
                        // A reduction: its body is the one positional argument.
                        let indices = self.for_clause(a);
                        match args.pop() {
                            Some(body) => {
                                let cspan = body.span.to(span_end(&indices).unwrap_or(body.span));
                                args.push(Expr {
                                    kind: ExprKind::Comprehension { body: Box::new(body), indices },
                                    span: cspan,
                                });
                            }
                            None => {
                                let at = named.last().map_or(span, |(n, _)| n.span);
                                self.diags.push(
                                    Diagnostic::error("E0101", "syntax error: a named argument cannot be iterated")
                                        .at(at, "expected an expression before `for`"),
                                );
                            }
                        }
                    }
                    _ => {
                        let a = a.into_inner().next().expect("argument");
                        match a.as_rule() {
                            Rule::named_argument => {
                                let mut ni = kids(a);
                                let id = self.ident(ni.next().expect("arg name"));
                                let e = self.argument_value(ni.next().expect("arg value"));
                                named.push((id, e));
                            }
                            _ => args.push(self.argument_value(a)),
                        }
                    }
                }
            }
        }
        Expr { kind: ExprKind::Call { func, args, named }, span }
    }

    /// An expression or a function partial application.
    fn argument_value(&mut self, p: P<'_>) -> Expr {
        if p.as_rule() != Rule::function_partial_application {
            return self.expression(p);
        }
        let span = self.span(&p);
        let mut func = None;
        let mut named = Vec::new();
        for c in kids(p) {
            match c.as_rule() {
                Rule::type_specifier => func = Some(self.type_specifier(c)),
                Rule::named_argument => {
                    let mut ni = kids(c);
                    let id = self.ident(ni.next().expect("arg name"));
                    let e = self.argument_value(ni.next().expect("arg value"));
                    named.push((id, e));
                }
                _ => {}
            }
        }
        Expr { kind: ExprKind::FunctionPartial { func: func.expect("function name"), named }, span }
    }

    fn component_reference(&mut self, p: P<'_>) -> ComponentRef {
        let span = self.span(&p);
        let mut parts = Vec::new();
        let mut global = false;
        for rp in kids(p) {
            if rp.as_rule() == Rule::global_dot {
                global = true;
                continue;
            }
            let mut it = kids(rp);
            let ident = self.ident(it.next().expect("ref ident"));
            let subscripts = it.next().map(|s| self.subscripts(s)).unwrap_or_default();
            parts.push(RefPart { ident, subscripts });
        }
        ComponentRef { parts, span, global }
    }

    fn subscripts(&mut self, p: P<'_>) -> Vec<Subscript> {
        kids(p)
            .map(|s| {
                let inner = s.into_inner().next().expect("subscript");
                match inner.as_rule() {
                    Rule::colon_subscript => Subscript::Colon(self.span(&inner)),
                    _ => Subscript::Expr(self.expression(inner)),
                }
            })
            .collect()
    }
}

fn class_kind(p: P<'_>) -> (ClassKind, Purity) {
    let mut purity = Purity::Unspecified;
    let mut words = Vec::new();
    for k in p.into_inner() {
        match k.as_rule() {
            Rule::kw_pure => purity = Purity::Pure,
            Rule::kw_impure => purity = Purity::Impure,
            r => words.push(r),
        }
    }
    let kind = match words[..] {
        [Rule::kw_operator, Rule::kw_record] => ClassKind::OperatorRecord,
        [Rule::kw_operator, Rule::kw_function] => ClassKind::OperatorFunction,
        [Rule::kw_expandable, Rule::kw_connector] => ClassKind::ExpandableConnector,
        [Rule::kw_operator] => ClassKind::Operator,
        [Rule::kw_function] => ClassKind::Function,
        [Rule::kw_package] => ClassKind::Package,
        [Rule::kw_model] => ClassKind::Model,
        [Rule::kw_block] => ClassKind::Block,
        [Rule::kw_connector] => ClassKind::Connector,
        [Rule::kw_type] => ClassKind::Type,
        [Rule::kw_record] => ClassKind::Record,
        _ => ClassKind::Class,
    };
    (kind, purity)
}

/// Gives a class the element prefixes written before it.
fn with_class_prefixes(mut c: ClassDef, pre: ElementPrefixes, constraint: Option<ConstrainingClause>) -> ClassDef {
    c.is_final = pre.is_final;
    c.redeclare = pre.redeclare;
    c.replaceable = pre.replaceable;
    c.inner = pre.inner;
    c.outer = pre.outer;
    c.constrainedby = constraint;
    c
}

/// The end of the last range of a list of `for` indices.
fn span_end(indices: &[(Ident, Option<Expr>)]) -> Option<Span> {
    let (id, range) = indices.last()?;
    Some(range.as_ref().map_or(id.span, |r| r.span))
}

fn bin_op(s: &str) -> BinOp {
    match s {
        ".*" => return BinOp::ElemMul,
        "./" => return BinOp::ElemDiv,
        ".^" => return BinOp::ElemPow,
        _ => {}
    }
    match s.trim_start_matches('.') {
        "+" => BinOp::Add,
        "-" => BinOp::Sub,
        "*" => BinOp::Mul,
        "/" => BinOp::Div,
        "^" => BinOp::Pow,
        "<" => BinOp::Lt,
        "<=" => BinOp::Le,
        ">" => BinOp::Gt,
        ">=" => BinOp::Ge,
        "==" => BinOp::Eq,
        _ => BinOp::Ne,
    }
}

fn unescape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c == '\\' {
            // Modelica's escapes: \' \" \? \\ \a \b \f \n \r \t \v
            match chars.next() {
                Some('n') => out.push('\n'),
                Some('t') => out.push('\t'),
                Some('r') => out.push('\r'),
                Some('a') => out.push('\u{07}'),
                Some('b') => out.push('\u{08}'),
                Some('f') => out.push('\u{0C}'),
                Some('v') => out.push('\u{0B}'),
                Some(other) => out.push(other),
                None => {}
            }
        } else {
            out.push(c);
        }
    }
    out
}
