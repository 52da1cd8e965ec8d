//! Builds the AST from pest's parse tree. The grammar guarantees the shape of
//! each pair, so this code only walks children; the few checks the grammar
//! cannot express (matching `end` names, number ranges) become diagnostics.

use super::ast::*;
use super::Rule;
use crate::diagnostic::{Diagnostic, FileId, Span};
use pest::iterators::Pair;

pub(super) struct Builder<'d> {
    pub file: FileId,
    /// Offset of the parsed slice in the file.
    pub base: usize,
    pub diags: &'d mut Vec<Diagnostic>,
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
    )
}

impl<'d> Builder<'d> {
    fn span(&self, p: &P<'_>) -> Span {
        let s = p.as_span();
        Span::new(self.file, self.base + s.start(), self.base + s.end())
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
        let def = kids(top).find(|c| c.as_rule() == Rule::class_definition)?;
        Some(self.class_definition(def))
    }

    fn class_definition(&mut self, p: P<'_>) -> ClassDef {
        let span = self.span(&p);
        let mut partial = false;
        let mut kind = ClassKind::Model;
        let mut spec = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::kw_partial => partial = true,
                Rule::class_prefix => kind = class_kind(c.as_str()),
                Rule::class_specifier => spec = c.into_inner().next(),
                _ => {}
            }
        }
        let spec = spec.expect("class specifier");
        match spec.as_rule() {
            Rule::short_class_specifier => self.short_class(spec, kind, partial, span),
            _ => self.long_class(spec, kind, partial, span),
        }
    }

    fn long_class(&mut self, p: P<'_>, kind: ClassKind, partial: bool, span: Span) -> ClassDef {
        let mut it = kids(p);
        let name = self.ident(it.next().expect("class name"));
        let doc = self.string_comment(it.next().expect("string comment"));
        let composition = self.composition(it.next().expect("composition"));
        let end_name = self.ident(it.next().expect("end name"));
        if end_name.name != name.name {
            self.diags.push(
                Diagnostic::error("E0105", format!("`end {}` closes class `{}`", end_name.name, name.name))
                    .at(end_name.span, format!("expected `end {};`", name.name))
                    .also(name.span, "class opened here")
                    .hint(format!("write `end {};`", name.name)),
            );
        }
        ClassDef { name, kind, partial, doc, body: ClassBody::Long(composition), span }
    }

    fn short_class(&mut self, p: P<'_>, kind: ClassKind, partial: bool, span: Span) -> ClassDef {
        let mut name = None;
        let mut causality = Causality::None;
        let mut base = None;
        let mut subscripts = Vec::new();
        let mut modification = None;
        let mut doc = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::IDENT => name = Some(self.ident(c)),
                Rule::base_prefix => {
                    for k in c.into_inner() {
                        causality = match k.as_rule() {
                            Rule::kw_input => Causality::Input,
                            _ => Causality::Output,
                        };
                    }
                }
                Rule::type_specifier => base = Some(self.name(c.into_inner().next().expect("name"))),
                Rule::array_subscripts => subscripts = self.subscripts(c),
                Rule::class_modification => modification = Some(self.class_modification(c, None)),
                Rule::comment => doc = self.comment(c),
                _ => {}
            }
        }
        ClassDef {
            name: name.expect("short class name"),
            kind,
            partial,
            doc,
            body: ClassBody::Short(ShortClass { causality, base: base.expect("base"), subscripts, modification }),
            span,
        }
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

    fn element_list(&mut self, p: P<'_>, protected: bool, comp: &mut Composition) {
        for e in kids(p) {
            let mut is_final = false;
            for inner in kids(e) {
                match inner.as_rule() {
                    Rule::kw_final => is_final = true,
                    Rule::import_clause => {
                        let i = self.import(inner);
                        comp.elements.push(Element::Import(i));
                    }
                    Rule::extends_clause => {
                        let x = self.extends(inner, protected);
                        comp.elements.push(Element::Extends(x));
                    }
                    Rule::class_definition => {
                        let c = self.class_definition(inner);
                        comp.elements.push(Element::Class(c));
                    }
                    Rule::component_clause => self.component_clause(inner, protected, is_final, comp),
                    _ => {}
                }
            }
        }
    }

    fn import(&mut self, p: P<'_>) -> Import {
        let span = self.span(&p);
        let spec = kids(p).find(|c| c.as_rule() != Rule::comment).expect("import spec");
        let kind = match spec.as_rule() {
            Rule::import_alias => {
                let mut it = kids(spec);
                let alias = self.ident(it.next().expect("alias"));
                ImportKind::Alias(alias, self.name(it.next().expect("name")))
            }
            Rule::import_wildcard => ImportKind::Wildcard(self.name(kids(spec).next().expect("name"))),
            _ => ImportKind::Single(self.name(kids(spec).next().expect("name"))),
        };
        Import { kind, span }
    }

    fn extends(&mut self, p: P<'_>, protected: bool) -> Extends {
        let span = self.span(&p);
        let mut base = None;
        let mut modification = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::type_specifier => base = Some(self.name(c.into_inner().next().expect("name"))),
                Rule::class_modification => modification = Some(self.class_modification(c, None)),
                _ => {}
            }
        }
        Extends { base: base.expect("extends base"), modification, protected, span }
    }

    fn component_clause(&mut self, p: P<'_>, protected: bool, is_final: bool, comp: &mut Composition) {
        let mut prefixes = Prefixes::default();
        let mut type_name = None;
        let mut type_subscripts = Vec::new();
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
                Rule::type_specifier => type_name = Some(self.name(c.into_inner().next().expect("name"))),
                Rule::array_subscripts => type_subscripts = self.subscripts(c),
                Rule::component_list => {
                    let type_name = type_name.clone().expect("type before components");
                    for decl in kids(c) {
                        let mut comp_decl =
                            self.component_declaration(decl, prefixes, &type_name, &type_subscripts, protected);
                        comp_decl.is_final = is_final;
                        comp.elements.push(Element::Component(comp_decl));
                    }
                }
                _ => {}
            }
        }
    }

    fn component_declaration(
        &mut self,
        p: P<'_>,
        prefixes: Prefixes,
        type_name: &Name,
        type_subscripts: &[Subscript],
        protected: bool,
    ) -> Component {
        let span = self.span(&p);
        let mut name = None;
        let mut subscripts = Vec::new();
        let mut modification = None;
        let mut doc = None;
        for c in kids(p) {
            match c.as_rule() {
                Rule::IDENT => name = Some(self.ident(c)),
                Rule::array_subscripts => subscripts = self.subscripts(c),
                Rule::modification => modification = Some(self.modification(c)),
                Rule::comment => doc = self.comment(c),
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
            protected,
            is_final: false,
            span,
        }
    }

    fn name(&mut self, p: P<'_>) -> Name {
        let span = self.span(&p);
        let parts = p.into_inner().filter(|c| c.as_rule() == Rule::IDENT).map(|c| self.ident(c)).collect();
        Name { parts, span }
    }

    fn modification(&mut self, p: P<'_>) -> Modification {
        let span = self.span(&p);
        let mut m = Modification { args: Vec::new(), binding: None, span };
        for c in kids(p) {
            match c.as_rule() {
                Rule::class_modification => m.args = self.class_modification(c, None).args,
                Rule::expression => m.binding = Some(self.expression(c)),
                _ => {}
            }
        }
        m
    }

    fn class_modification(&mut self, p: P<'_>, binding: Option<Expr>) -> Modification {
        let span = self.span(&p);
        let mut args = Vec::new();
        for a in kids(p) {
            args.push(self.argument(a));
        }
        Modification { args, binding, span }
    }

    fn argument(&mut self, p: P<'_>) -> ModArg {
        let span = self.span(&p);
        let mut arg =
            ModArg { each: false, is_final: false, name: Name { parts: Vec::new(), span }, modification: None, span };
        for c in kids(p) {
            match c.as_rule() {
                Rule::kw_each => arg.each = true,
                Rule::kw_final => arg.is_final = true,
                Rule::name => arg.name = self.name(c),
                Rule::modification => arg.modification = Some(self.modification(c)),
                _ => {}
            }
        }
        arg
    }

    fn annotation(&mut self, p: P<'_>) -> Modification {
        let cm = kids(p).find(|c| c.as_rule() == Rule::class_modification).expect("annotation body");
        self.class_modification(cm, None)
    }

    fn comment(&mut self, p: P<'_>) -> Option<String> {
        let mut doc = None;
        for c in kids(p) {
            if c.as_rule() == Rule::string_comment {
                doc = self.string_comment(c);
            }
        }
        doc
    }

    fn string_comment(&mut self, p: P<'_>) -> Option<String> {
        let mut out: Option<String> = None;
        for s in p.into_inner() {
            if s.as_rule() == Rule::STRING {
                let text = unescape(s.into_inner().next().map_or("", |i| i.as_str()));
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
                        Rule::for_indices => {
                            for fi in kids(c) {
                                let mut it = kids(fi);
                                let id = self.ident(it.next().expect("loop variable"));
                                let range = it.next().map(|e| self.expression(e));
                                indices.push((id, range));
                            }
                        }
                        Rule::equation => eqs.push(self.equation(c)),
                        _ => {}
                    }
                }
                EquationKind::For { indices, body: eqs }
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
            Rule::STRING => ExprKind::String(unescape(inner.into_inner().next().map_or("", |i| i.as_str()))),
            Rule::kw_true => ExprKind::Bool(true),
            Rule::kw_false => ExprKind::Bool(false),
            Rule::function_call => return self.function_call(inner),
            Rule::component_reference => ExprKind::Ref(self.component_reference(inner)),
            Rule::paren_expression => {
                let mut items: Vec<Expr> = kids(inner).map(|e| self.expression(e)).collect();
                if items.len() == 1 {
                    let mut e = items.pop().expect("one");
                    e.span = span;
                    return e;
                }
                ExprKind::Tuple(items)
            }
            Rule::array_constructor => ExprKind::Array(kids(inner).map(|e| self.expression(e)).collect()),
            r => unreachable!("primary {r:?}"),
        };
        Expr { kind, span }
    }

    fn function_call(&mut self, p: P<'_>) -> Expr {
        let span = self.span(&p);
        let mut it = kids(p);
        let head = it.next().expect("function name");
        let func = match head.as_rule() {
            Rule::func_keyword => {
                let id = self.ident(head);
                Name { span: id.span, parts: vec![id] }
            }
            _ => self.name(head),
        };
        let mut args = Vec::new();
        let mut named = Vec::new();
        if let Some(arglist) = it.next() {
            for a in kids(arglist) {
                let a = a.into_inner().next().expect("argument");
                match a.as_rule() {
                    Rule::named_argument => {
                        let mut ni = kids(a);
                        let id = self.ident(ni.next().expect("arg name"));
                        let e = self.expression(ni.next().expect("arg value"));
                        named.push((id, e));
                    }
                    _ => args.push(self.expression(a)),
                }
            }
        }
        Expr { kind: ExprKind::Call { func, args, named }, span }
    }

    fn component_reference(&mut self, p: P<'_>) -> ComponentRef {
        let span = self.span(&p);
        let mut parts = Vec::new();
        for rp in kids(p) {
            let mut it = kids(rp);
            let ident = self.ident(it.next().expect("ref ident"));
            let subscripts = it.next().map(|s| self.subscripts(s)).unwrap_or_default();
            parts.push(RefPart { ident, subscripts });
        }
        ComponentRef { parts, span }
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

fn class_kind(prefix: &str) -> ClassKind {
    let last = prefix.split_whitespace().last().unwrap_or(prefix);
    match last {
        "package" => ClassKind::Package,
        "model" => ClassKind::Model,
        "block" => ClassKind::Block,
        "connector" => ClassKind::Connector,
        "type" => ClassKind::Type,
        "record" => ClassKind::Record,
        _ => ClassKind::Class,
    }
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
