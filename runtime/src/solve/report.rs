//! Run-time diagnostics: why a run stopped, and what it warns about.
//!
//! In: what the simulation found (a solver failure, a value that is not
//! finite, a bound left, an interruption, a motion too small for the
//! tolerances). Out: [`RunError`] (a failure: the time and a
//! [`Diagnostic`]) and warnings as plain [`Diagnostic`]s, with the stable
//! codes of `docs/language.md` §10 (E05xx, W05xx) and, where the problem
//! has a place in the model, a label on the equation or declaration.
//!
//! Must not: render anything (the command line renders diagnostics with
//! the compilation's source map; the C API and FMUs use the message).

use crate::ida::IdaError;
pub use vib_compiler::diagnostic::Severity;
use vib_compiler::diagnostic::{Label, Span};
pub use vib_compiler::Diagnostic;

/// A variable became NaN or ±Inf.
pub const NOT_FINITE: &str = "E0501";
/// The initialization failed at an equation that is singular or not finite.
pub const SINGULAR_START: &str = "E0502";
/// A bound was left, and `--strict-bounds` makes that an error.
pub const BOUND_ERROR: &str = "E0503";
/// The run was interrupted (SIGINT/SIGTERM, or the caller's token).
pub const INTERRUPTED: &str = "E0504";
/// The solver failed.
pub const SOLVER: &str = "E0505";
/// The model's external C code could not be built or loaded, or an
/// external object's constructor failed.
pub const EXTERNAL: &str = "E0510";
/// A bound was left (a warning).
pub const BOUND_WARNING: &str = "W0503";
/// A state's motion was too small for the absolute tolerance.
pub const SMALL_MOTION: &str = "W0502";
/// Values at some output points could not be made consistent.
pub const INTERPOLATED: &str = "W0506";

/// Why a run stopped before its stop time: when, and a diagnostic.
#[derive(Clone, Debug)]
pub struct RunError {
    pub time: f64,
    /// Boxed: errors travel in `Result`s through every step of a run.
    pub diagnostic: Box<Diagnostic>,
}

impl RunError {
    /// A failure with this code and message at time `t`.
    pub fn new(code: &'static str, time: f64, message: impl Into<String>) -> RunError {
        RunError { time, diagnostic: Box::new(Diagnostic::error(code, message)) }
    }

    /// Points at `span` (an equation or declaration) with a label.
    pub fn at(mut self, span: Option<Span>, label: impl Into<String>) -> RunError {
        if let Some(span) = span {
            self.diagnostic.labels.push(Label { span, message: label.into(), primary: true });
        }
        self
    }

    /// Adds a secondary label.
    pub fn also(mut self, span: Span, label: impl Into<String>) -> RunError {
        self.diagnostic.labels.push(Label { span, message: label.into(), primary: false });
        self
    }

    /// Points at an equation's place (see [`crate::solve::watch`]), if known.
    pub(crate) fn at_place(self, place: Option<&crate::solve::watch::Place>, what: &str) -> RunError {
        match place {
            Some(p) => {
                let label = p.label(what);
                self.at(Some(p.span), label)
            }
            None => self,
        }
    }

    pub fn note(mut self, note: impl Into<String>) -> RunError {
        self.diagnostic.notes.push(note.into());
        self
    }

    pub fn hint(mut self, hint: impl Into<String>) -> RunError {
        self.diagnostic.hint = Some(hint.into());
        self
    }

    /// The stable code (`E0505` for a solver failure, …).
    pub fn code(&self) -> &'static str {
        self.diagnostic.code
    }

    /// Was the run interrupted (rather than failing)?
    pub fn is_interrupt(&self) -> bool {
        self.code() == INTERRUPTED
    }
}

impl std::fmt::Display for RunError {
    /// The code, the message, then the notes: one paragraph for the C API,
    /// FMU loggers and sweep tables.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.diagnostic.code, self.diagnostic.message)?;
        for n in &self.diagnostic.notes {
            write!(f, "; {n}")?;
        }
        Ok(())
    }
}

impl std::error::Error for RunError {}

impl From<IdaError> for RunError {
    fn from(e: IdaError) -> RunError {
        RunError::new(SOLVER, e.time, e.to_string())
    }
}

/// A warning as one line (`W0502: …; note; hint: …`), for the C API, FMU
/// loggers and sweep tables.
pub fn one_line(d: &Diagnostic) -> String {
    let mut s = format!("{}: {}", d.code, d.message);
    for n in &d.notes {
        s += &format!("; {n}");
    }
    if let Some(h) = &d.hint {
        s += &format!("; hint: {h}");
    }
    s
}

/// A list of names for a message: the first few, then how many more.
pub fn name_list(names: &[String], shown: usize) -> String {
    let mut s = names.iter().take(shown).map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ");
    if names.len() > shown {
        s += &format!(" and {} more", names.len() - shown);
    }
    s
}
