//! Syntax: source text in, an AST plus diagnostics out. This stage never
//! fails: a file with errors still yields every top-level class that parsed.
//!
//! In: the text of one file. Out: a `StoredDefinition` with every construct
//! of Modelica 3.6 (appendix A of the specification) as an AST node, and
//! syntax diagnostics (E0101–E0106). Must not: resolve names, look at other
//! files, panic, or reject valid Modelica: whether a construct is supported
//! is for the later stages to say (E0310). Parsing is done with the pest
//! grammar in `vib.pest`, one top-level class at a time so that a syntax
//! error in one class does not hide errors in the next; a lexical prescan
//! bounds bracket nesting first. A tree also round-trips through bytes
//! (`encode`, `decode`): `build.rs` includes this module to parse vibc's
//! own library when vibc is built.

pub mod ast;
mod build;

use crate::diagnostic::{Diagnostic, FileId, Span};
use ast::StoredDefinition;
use pest::Parser;

#[derive(pest_derive::Parser)]
#[grammar = "syntax/vib.pest"]
pub(crate) struct VibParser;

/// Brackets nested deeper than this are rejected before parsing, so that no
/// input can exhaust the parser's stack. Real models stay below 20.
pub const MAX_NESTING: usize = 256;

/// Parses one source file. Always returns a tree; errors go to `diags`.
pub fn parse(file: FileId, text: &str, diags: &mut Vec<Diagnostic>) -> StoredDefinition {
    if let Some(d) = prescan(file, text) {
        diags.push(d);
        return StoredDefinition::default();
    }
    let mut def = StoredDefinition::default();
    let trivia = trivia_runs(text);
    let mut pos = skip_trivia(text, 0);
    if text[pos..].starts_with("within") {
        match VibParser::parse(Rule::within_clause, &text[pos..]) {
            Ok(mut pairs) => {
                let pair = pairs.next().expect("within clause");
                let end = pos + pair.as_span().end();
                def.within = build::Builder { file, base: pos, diags, trivia: &trivia }.within(pair);
                pos = end;
            }
            Err(e) => {
                let err_pos = error_offset(&e);
                diags.push(syntax_error(file, text, pos, e));
                pos = recovery_point(text, pos + err_pos);
            }
        }
    }
    loop {
        pos = skip_trivia(text, pos);
        if pos >= text.len() {
            break;
        }
        match VibParser::parse(Rule::top_class_item, &text[pos..]) {
            Ok(mut pairs) => {
                let item = pairs.next().expect("top class item");
                let end = pos + item.as_span().end();
                let mut b = build::Builder { file, base: pos, diags, trivia: &trivia };
                if let Some(class) = b.top_class_item(item) {
                    def.classes.push(class);
                }
                pos = end;
            }
            Err(e) => {
                let err_pos = error_offset(&e);
                diags.push(syntax_error(file, text, pos, e));
                pos = recovery_point(text, pos + err_pos).max(pos + 1);
            }
        }
    }
    def
}

/// Offset in the parsed slice where pest gave up.
fn error_offset(e: &pest::error::Error<Rule>) -> usize {
    match e.location {
        pest::error::InputLocation::Pos(p) => p,
        pest::error::InputLocation::Span((s, _)) => s,
    }
}

/// Words that open a top-level class at the start of a line: a class
/// keyword or a prefix that may stand before one.
const CLASS_OPENERS: &[&str] = &[
    "model ",
    "package ",
    "partial ",
    "block ",
    "connector ",
    "type ",
    "record ",
    "class ",
    "function ",
    "operator ",
    "encapsulated ",
    "expandable ",
    "impure ",
    "pure ",
    "redeclare ",
    "replaceable ",
    "final ",
];

/// Where to resume after a syntax error: after the next line that closes a
/// top-level class (`end Name;` at column 0), or at the next line that opens
/// one, whichever comes first. Always past the line of the error.
fn recovery_point(text: &str, from: usize) -> usize {
    let from = from.min(text.len());
    let line_end = |start: usize| text[start..].find('\n').map_or(text.len(), |i| start + i + 1);
    let opens = |line: &str| CLASS_OPENERS.iter().any(|k| line.starts_with(k));
    let error_line = text[..from].rfind('\n').map_or(0, |i| i + 1);
    let mut start = line_end(error_line);
    if text[error_line..].starts_with("end ") {
        return start;
    }
    while start < text.len() {
        let end = line_end(start);
        let line = &text[start..end];
        if opens(line) {
            return start;
        }
        if line.starts_with("end ") {
            return end;
        }
        start = end;
    }
    text.len()
}

/// Skips whitespace and comments; stops at anything else.
fn skip_trivia(text: &str, mut pos: usize) -> usize {
    let bytes = text.as_bytes();
    loop {
        while pos < bytes.len() && (bytes[pos] as char).is_ascii_whitespace() {
            pos += 1;
        }
        if text[pos..].starts_with('\u{FEFF}') {
            pos += 3;
        } else if text[pos..].starts_with("//") {
            pos = text[pos..].find('\n').map_or(text.len(), |i| pos + i + 1);
        } else if text[pos..].starts_with("/*") {
            pos = text[pos + 2..].find("*/").map_or(text.len(), |i| pos + 2 + i + 2);
        } else {
            return pos;
        }
    }
}

/// The runs of whitespace and comments between tokens, as `(start, end)`
/// byte offsets in increasing order. pest's span of a rule that ends in an
/// optional part (`a ~ b?`) includes the whitespace skipped before trying
/// `b`; the builder cuts such a span back to the end of its last token.
fn trivia_runs(text: &str) -> Vec<(usize, usize)> {
    let bytes = text.as_bytes();
    let mut runs = Vec::new();
    let mut i = 0;
    let trivia_at = |i: usize| {
        bytes[i].is_ascii_whitespace()
            || text[i..].starts_with('\u{FEFF}')
            || (bytes[i] == b'/' && matches!(bytes.get(i + 1), Some(b'/' | b'*')))
    };
    while i < bytes.len() {
        if trivia_at(i) {
            let start = i;
            while i < bytes.len() && trivia_at(i) {
                if bytes[i] == b'/' && bytes[i + 1] == b'/' {
                    i = text[i..].find('\n').map_or(bytes.len(), |n| i + n);
                } else if bytes[i] == b'/' {
                    i = text[i + 2..].find("*/").map_or(bytes.len(), |n| i + 2 + n + 2);
                } else if bytes[i] == 0xEF {
                    i += 3;
                } else {
                    i += 1;
                }
            }
            runs.push((start, i));
            continue;
        }
        match bytes[i] {
            // Strings and quoted identifiers hold no trivia.
            q @ (b'"' | b'\'') => {
                i += 1;
                while i < bytes.len() && bytes[i] != q && !(q == b'\'' && bytes[i] == b'\n') {
                    i += if bytes[i] == b'\\' { 2 } else { 1 };
                }
                i += 1;
            }
            _ => i += 1,
        }
    }
    runs
}

/// A cheap lexical pass before pest: finds unterminated comments and
/// strings, and brackets nested too deeply, which would otherwise give a
/// confusing parse error or exhaust the stack.
fn prescan(file: FileId, text: &str) -> Option<Diagnostic> {
    let bytes = text.as_bytes();
    let mut stack: Vec<usize> = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        match bytes[i] {
            b'/' if bytes.get(i + 1) == Some(&b'/') => {
                i = text[i..].find('\n').map_or(bytes.len(), |n| i + n);
            }
            b'/' if bytes.get(i + 1) == Some(&b'*') => match text[i + 2..].find("*/") {
                Some(n) => i += 2 + n + 2,
                None => {
                    return Some(
                        Diagnostic::error("E0102", "unterminated block comment")
                            .at(Span::new(file, i, i + 2), "this comment is never closed")
                            .hint("close the comment with `*/`"),
                    )
                }
            },
            b'"' => {
                let start = i;
                i += 1;
                loop {
                    match bytes.get(i) {
                        None => {
                            return Some(
                                Diagnostic::error("E0103", "unterminated string")
                                    .at(Span::new(file, start, start + 1), "this string is never closed")
                                    .hint("close the string with `\"`"),
                            )
                        }
                        Some(b'\\') => i += 2,
                        Some(b'"') => {
                            i += 1;
                            break;
                        }
                        Some(_) => i += 1,
                    }
                }
                continue;
            }
            // A quoted identifier may hold brackets and `"`; it ends at
            // the next unescaped `'` on the same line.
            b'\'' => {
                let mut j = i + 1;
                while j < bytes.len() && bytes[j] != b'\'' && bytes[j] != b'\n' {
                    j += if bytes[j] == b'\\' { 2 } else { 1 };
                }
                if bytes.get(j) == Some(&b'\'') {
                    i = j;
                }
            }
            b'(' | b'[' | b'{' => {
                stack.push(i);
                if stack.len() > MAX_NESTING {
                    return Some(
                        Diagnostic::error("E0104", format!("brackets nested more than {MAX_NESTING} deep"))
                            .at(Span::new(file, i, i + 1), "nesting limit reached here")
                            .hint("split the expression into intermediate variables"),
                    );
                }
            }
            b')' | b']' | b'}' => {
                stack.pop();
            }
            _ => {}
        }
        i += 1;
    }
    None
}

/// Converts a pest error into a diagnostic; `base` is where the parsed slice
/// starts in the file.
fn syntax_error(file: FileId, text: &str, base: usize, e: pest::error::Error<Rule>) -> Diagnostic {
    let at = (base + error_offset(&e)).min(text.len());
    let found = token_at(text, at);
    let span = Span::new(file, at, at + found.len().max(if at < text.len() { 1 } else { 0 }));
    let found_desc = if found.is_empty() { "end of file".to_string() } else { format!("`{found}`") };
    let expected = match &e.variant {
        pest::error::ErrorVariant::ParsingError { positives, .. } => describe_expected(positives),
        pest::error::ErrorVariant::CustomError { message } => message.clone(),
    };
    let mut d = Diagnostic::error("E0101", format!("syntax error: unexpected {found_desc}"))
        .at(span, if expected.is_empty() { "unexpected here".to_string() } else { format!("expected {expected}") });
    if found == "=" && expected.contains("`;`") {
        d = d.hint("a modifier or binding may be missing its name, or an equation its left side");
    } else if found.is_empty() {
        d = d.hint("a class may be missing its `end Name;`");
    } else if expected.contains("`;`") && starts_line(text, at) {
        d = d.hint("is a `;` missing at the end of the previous line?");
    }
    d
}

/// Is `at` the first non-blank character of its line?
fn starts_line(text: &str, at: usize) -> bool {
    let line_start = text[..at].rfind('\n').map_or(0, |i| i + 1);
    text[line_start..at].trim().is_empty()
}

/// The token starting at `at`, for messages.
fn token_at(text: &str, at: usize) -> &str {
    let rest = &text[at..];
    let mut chars = rest.char_indices();
    let Some((_, c)) = chars.next() else { return "" };
    let end = if c.is_alphanumeric() || c == '_' {
        rest.find(|ch: char| !(ch.is_alphanumeric() || ch == '_' || ch == '.')).unwrap_or(rest.len())
    } else {
        c.len_utf8()
    };
    let tok = &rest[..end];
    if tok.len() > 40 {
        &tok[..tok.char_indices().nth(40).map_or(tok.len(), |(i, _)| i)]
    } else {
        tok
    }
}

/// A readable list of what the parser expected.
fn describe_expected(rules: &[Rule]) -> String {
    let mut items: Vec<&'static str> = Vec::new();
    for r in rules {
        let d = describe_rule(*r);
        if !d.is_empty() && !items.contains(&d) {
            items.push(d);
        }
    }
    match items.len() {
        0 => String::new(),
        1 => items[0].to_string(),
        n if n <= 6 => format!("{} or {}", items[..n - 1].join(", "), items[n - 1]),
        _ => format!("{}, …", items[..6].join(", ")),
    }
}

fn describe_rule(r: Rule) -> &'static str {
    use Rule::*;
    match r {
        IDENT | name | type_specifier => "a name",
        kw_end => "`end`",
        semi => "`;`",
        equals => "`=`",
        UNSIGNED_NUMBER => "a number",
        STRING | string_comment => "a string",
        expression
        | simple_expression
        | primary
        | arithmetic_expression
        | term
        | factor
        | relation
        | logical_expression
        | logical_term
        | logical_factor
        | ref_or_call
        | keyword_call
        | end_expression
        | paren_expression
        | array_constructor
        | matrix_constructor
        | function_argument
        | function_arguments
        | named_argument
        | output_expression_list
        | output_slot
        | modification_expression
        | component_reference => "an expression",
        rel_op | add_op | mul_op | pow_op | op_and | op_or => "an operator",
        equation | simple_equation | connect_clause | for_equation | if_equation | when_equation => "an equation",
        statement | assign_or_call | tuple_assignment | if_statement | for_statement | while_statement
        | when_statement => "a statement",
        element | component_clause | import_clause | extends_clause | class_definition | replaceable_element => {
            "a declaration"
        }
        class_prefix | top_class => "a class definition (`model`, `package`, …)",
        modification | class_modification | extends_modification | argument | extends_argument => "a modifier",
        function_call_args => "`(`",
        assign => "`:=`",
        for_clause | kw_for => "`for`",
        condition_attribute => "`if`",
        external_clause | kw_external => "`external`",
        algorithm_section | initial_algorithm_section | kw_algorithm => "`algorithm`",
        equation_section | initial_equation_section => "`equation`",
        public_section | kw_public => "`public`",
        protected_section | kw_protected => "`protected`",
        array_subscripts => "`[`",
        kw_loop => "`loop`",
        kw_then => "`then`",
        kw_else => "`else`",
        kw_in => "`in`",
        kw_equation => "`equation`",
        annotation | kw_annotation => "`annotation`",
        EOI => "end of file",
        _ => "",
    }
}

#[cfg(test)]
mod tests;

/// A parsed file as bytes (postcard), for the standard library, which
/// `build.rs` parses with this very module and embeds: decoding its trees
/// takes about a tenth of the time parsing their text did. The spans are
/// written with whatever file the tree was parsed as; [`decode`] gives
/// them the file it is loaded as.
pub fn encode(def: &StoredDefinition) -> Vec<u8> {
    postcard::to_allocvec(def).expect("an AST serializes: it holds only strings, numbers and enums")
}

/// The tree [`encode`] wrote, with every span in `file`; `None` if the
/// bytes are not such a tree (the caller parses the text instead).
pub fn decode(bytes: &[u8], file: FileId) -> Option<StoredDefinition> {
    crate::diagnostic::in_file(file, || postcard::from_bytes(bytes).ok())
}

/// Parses one expression standing alone, the whole of `text` (a
/// command-line expression such as a sweep's metric `max(abs(m[3].s))`),
/// with spans in `file`. `None` when it does not parse: the syntax error
/// (E0101, pointing at the token where the parse failed) or the nesting
/// error (E0104) is in `diags`, as are the builder's (a number out of
/// range, E0106).
pub fn parse_expression(file: FileId, text: &str, diags: &mut Vec<Diagnostic>) -> Option<ast::Expr> {
    if let Some(d) = prescan(file, text) {
        diags.push(d);
        return None;
    }
    match VibParser::parse(Rule::set_value, text) {
        Ok(mut pairs) => {
            let expr = pairs.next()?.into_inner().next()?;
            let trivia = trivia_runs(text);
            Some(build::Builder { file, base: 0, diags, trivia: &trivia }.expression_pub(expr))
        }
        Err(e) => {
            diags.push(syntax_error(file, text, 0, e));
            None
        }
    }
}

/// Parses the value of a `--set name=value` override; `base` is where the
/// value starts in its (pseudo-)file.
pub fn parse_set_value(
    file: FileId,
    text: &str,
    base: usize,
    end: usize,
    diags: &mut Vec<Diagnostic>,
) -> Option<ast::Expr> {
    let slice = &text[base..end];
    match VibParser::parse(Rule::set_value, slice) {
        Ok(mut pairs) => {
            let pair = pairs.next()?;
            let expr = pair.into_inner().next()?;
            let trivia = trivia_runs(text);
            Some(build::Builder { file, base, diags, trivia: &trivia }.expression_pub(expr))
        }
        Err(e) => {
            let mut d = syntax_error(file, text, base, e);
            d.code = "E0309";
            d.message = format!("--set: the value is not an expression ({})", d.message);
            d.hint = Some(
                "write the value as a .vib expression, e.g. `--set spring.c=2e3` or `--set src.f=8.16/(2*pi)`".into(),
            );
            diags.push(d);
            None
        }
    }
}

/// Parses the dotted name of a `--set name=value` override.
pub fn parse_set_name(
    file: FileId,
    text: &str,
    base: usize,
    end: usize,
    diags: &mut Vec<Diagnostic>,
) -> Option<ast::Name> {
    let slice = &text[base..end];
    match VibParser::parse(Rule::set_name, slice) {
        Ok(mut pairs) => {
            let pair = pairs.next()?;
            let name = pair.into_inner().next()?;
            let trivia = trivia_runs(text);
            Some(build::Builder { file, base, diags, trivia: &trivia }.name_pub(name))
        }
        Err(e) => {
            let mut d = syntax_error(file, text, base, e);
            d.code = "E0309";
            d.message = "--set: expected `name=value`, with a dotted parameter name such as `spring.c`".into();
            diags.push(d);
            None
        }
    }
}
