//! Rendering of diagnostics (with codespan-reporting) and summaries. The
//! only place where compiler data becomes terminal text.

use codespan_reporting::term::termcolor;
use std::io::IsTerminal;
use vib_compiler::flatten::flat::Summary;
use vib_compiler::{Compilation, Diagnostic, FlatModel, SourceMap};

/// Writes every diagnostic of a compilation to standard error, then the
/// count of errors.
pub fn diagnostics(c: &Compilation) {
    if c.diagnostics.is_empty() {
        return;
    }
    write(&c.sources, &c.diagnostics);
    let errors = c.diagnostics.iter().filter(|d| d.is_error()).count();
    let warnings = c.diagnostics.len() - errors;
    if errors > 0 {
        let mut msg = format!("{errors} error{}", if errors == 1 { "" } else { "s" });
        if warnings > 0 {
            msg.push_str(&format!(", {warnings} warning{}", if warnings == 1 { "" } else { "s" }));
        }
        eprintln!("vibc: {msg}");
    }
}

/// Writes diagnostics from a run (E05xx, W05xx, and E0308 for values set
/// at run time) to standard error, with the model's source where they
/// point into it.
pub fn run_diagnostics(sources: &SourceMap, diags: &[Diagnostic]) {
    if !diags.is_empty() {
        write(sources, diags);
    }
}

fn write(sources: &SourceMap, diags: &[Diagnostic]) {
    let color = if std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none() {
        termcolor::ColorChoice::Auto
    } else {
        termcolor::ColorChoice::Never
    };
    let writer = termcolor::StandardStream::stderr(color);
    crate::diagnostics_text::emit_all(&mut writer.lock(), sources, diags);
}

/// The diagnostics as the command line prints them without colour: what
/// `vibc serve` shows on the page, the same text as on a terminal.
pub use crate::diagnostics_text::to_text;

/// The one-paragraph summary printed by `vibc check`.
pub fn summary_paragraph(model: &FlatModel, file: &str, s: &Summary, balanced: bool) -> String {
    let plural = |n: usize, w: &str| format!("{n} {w}{}", if n == 1 { "" } else { "s" });
    let mut parts = vec![plural(s.unknowns, "unknown")];
    parts.push(plural(s.parameters, "parameter"));
    if s.constants > 0 {
        parts.push(plural(s.constants, "constant"));
    }
    if s.inputs > 0 {
        parts.push(plural(s.inputs, "top-level input"));
    }
    format!(
        "Model `{}` ({file}): {} ({}); {} for {}, {}; {} differentiated.{}",
        model.name,
        plural(s.variables, "scalar variable"),
        parts.join(", "),
        plural(s.equations, "equation"),
        plural(s.unknowns, "unknown"),
        match s.initial_equations {
            0 => "no initial equations".to_string(),
            1 => "1 initial equation".to_string(),
            n => format!("{n} initial equations"),
        },
        match s.differentiated {
            1 => "1 variable appears".to_string(),
            n => format!("{n} variables appear"),
        },
        if balanced { " The model is balanced." } else { "" },
    )
}
