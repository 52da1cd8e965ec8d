//! `CliError`: why a command of `vibc` stopped, and its exit code.
//!
//! In: what went wrong, from the command functions (`?` on their
//! `Result`s). Out: one line (or none, when the diagnostics were rendered
//! already) on standard error, printed by `main`, and the exit code of
//! [`crate::EXIT_CODES`].
//!
//! Must not: render compiler diagnostics (that is `render`'s job, done
//! before a `CliError::reported` is returned) or write to standard output.

use std::fmt::Display;

/// Why a command stopped: the line to print on standard error (empty when
/// everything was said already) and the exit code.
#[derive(Debug)]
pub struct CliError {
    message: String,
    exit_code: u8,
}

/// What every command returns.
pub type CliResult = Result<(), CliError>;

impl CliError {
    /// A bad command line (exit 2): `error: WHAT`.
    pub fn usage(what: impl Display) -> CliError {
        CliError { message: format!("error: {what}"), exit_code: 2 }
    }

    /// An error in the model or the request, or a failed run (exit 1):
    /// `error: WHAT`.
    pub fn failed(what: impl Display) -> CliError {
        CliError { message: format!("error: {what}"), exit_code: 1 }
    }

    /// A file vibc could not write or draw, or a resource it could not get
    /// (exit 1): `vibc: WHAT`.
    pub fn io(what: impl Display) -> CliError {
        CliError { message: format!("vibc: {what}"), exit_code: 1 }
    }

    /// An output path that cannot be written, found before any work
    /// (exit 2): `error[E0506]: WHAT`.
    pub fn bad_path(what: impl Display) -> CliError {
        CliError { message: format!("error[E0506]: {what}"), exit_code: 2 }
    }

    /// The reason was printed already (diagnostics, or a run's error with
    /// what it wrote): only the exit code is left.
    pub fn reported(exit_code: u8) -> CliError {
        CliError { message: String::new(), exit_code }
    }

    /// The exit code.
    pub fn exit_code(&self) -> u8 {
        self.exit_code
    }

    /// Prints the message, if there is one, on standard error.
    pub fn print(&self) {
        if !self.message.is_empty() {
            eprintln!("{}", self.message);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::CliError;

    #[test]
    fn each_kind_has_its_prefix_and_exit_code() {
        let cases = [
            (CliError::usage("x"), "error: x", 2),
            (CliError::failed("x"), "error: x", 1),
            (CliError::io("x"), "vibc: x", 1),
            (CliError::bad_path("x"), "error[E0506]: x", 2),
            (CliError::reported(130), "", 130),
        ];
        for (e, message, code) in cases {
            assert_eq!((e.message.as_str(), e.exit_code()), (message, code));
        }
    }
}
