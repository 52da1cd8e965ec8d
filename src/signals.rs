//! SIGINT and SIGTERM during a run or a sweep: the first stops the
//! integration through the run's [`CancelToken`] (what was computed is
//! written, marked incomplete), a second one ends the process at once.
//!
//! In: nothing (the process's signals). Out: a token to give the run, and
//! the exit code an interruption gets (130 for SIGINT, 143 for SIGTERM, as
//! shells report them). Must not: do anything in the handler but store
//! into atomics (signal-hook's `flag` actions).

use signal_hook::consts::{SIGINT, SIGTERM};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use vib_runtime::CancelToken;

/// A token that SIGINT and SIGTERM cancel, with the signal's number as
/// the reason. If the handlers cannot be installed, the token is still
/// valid (the signals then keep their default action).
pub fn cancel_on_signals() -> CancelToken {
    let token = CancelToken::new();
    let armed = Arc::new(AtomicBool::new(false));
    for (signal, code) in [(SIGINT, 130), (SIGTERM, 143)] {
        // The order matters: the shutdown checks the flag before the
        // first signal sets it, so only a second signal exits at once.
        let _ = signal_hook::flag::register_conditional_shutdown(signal, code, armed.clone());
        let _ = signal_hook::flag::register(signal, armed.clone());
        let _ = signal_hook::flag::register_usize(signal, token.flag(), signal as usize);
    }
    token
}

/// The exit code of a run stopped by `token`'s signal.
pub fn exit_code(token: &CancelToken) -> u8 {
    match token.reason() {
        r if r == SIGTERM as usize => 143,
        _ => 130,
    }
}
