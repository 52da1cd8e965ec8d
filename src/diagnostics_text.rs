//! Diagnostics as text, the way `vibc` prints them (codespan-reporting:
//! `error[CODE]: message`, the file:line:column, the source line with its
//! labels, the notes and `= help:` hint). One file shared by the two edges
//! that render: the command line (`src/render.rs`, which adds colour on a
//! terminal) and the Python package (`python/src/lib.rs` includes this
//! file by path), so that both print the same text.
//!
//! In: a compilation's sources and diagnostics. Out: the rendered text, or
//! the rendering written to a `WriteColor`.
//!
//! Must not: decide anything about the diagnostics (they are the
//! compiler's data), or print.

use codespan_reporting::diagnostic::{Diagnostic as CsDiagnostic, Label as CsLabel, Severity as CsSeverity};
use codespan_reporting::files::SimpleFiles;
use codespan_reporting::term::{self, termcolor};
use vib_compiler::diagnostic::Severity;
use vib_compiler::{Diagnostic, SourceMap};

/// The diagnostics as text, without colour.
pub fn to_text(sources: &SourceMap, diags: &[Diagnostic]) -> String {
    let mut out = termcolor::NoColor::new(Vec::new());
    emit_all(&mut out, sources, diags);
    String::from_utf8_lossy(&out.into_inner()).into_owned()
}

/// Writes every diagnostic to `out`, in order.
pub fn emit_all(out: &mut dyn termcolor::WriteColor, sources: &SourceMap, diags: &[Diagnostic]) {
    let mut files = SimpleFiles::new();
    for (_, f) in sources.files() {
        files.add(f.name.clone(), f.text.clone());
    }
    let config = term::Config::default();
    for d in diags {
        let severity = match d.severity {
            Severity::Error => CsSeverity::Error,
            Severity::Warning => CsSeverity::Warning,
        };
        let labels = d
            .labels
            .iter()
            .map(|l| {
                let range = l.span.start as usize..l.span.end as usize;
                let label = if l.primary {
                    CsLabel::primary(l.span.file.0 as usize, range)
                } else {
                    CsLabel::secondary(l.span.file.0 as usize, range)
                };
                label.with_message(l.message.clone())
            })
            .collect();
        let mut notes = d.notes.clone();
        if let Some(h) = &d.hint {
            notes.push(format!("help: {h}"));
        }
        let cs = CsDiagnostic::new(severity)
            .with_code(d.code)
            .with_message(d.message.clone())
            .with_labels(labels)
            .with_notes(notes);
        let _ = term::emit(out, &config, &files, &cs);
    }
}
