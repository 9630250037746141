//! SIGINT and SIGTERM as a request to stop at the next safe point.
//!
//! A run that receives SIGINT (Ctrl-C) or SIGTERM (what Slurm and most schedulers send before
//! a kill) does not die in the middle of a write: [`install`]'s handler only records the
//! signal, each running unit sees it at the next point where it could checkpoint
//! ([`runloop::Unit::interrupted`](crate::run::runloop::Unit::interrupted)), writes its checkpoint
//! there and returns, units not yet started are not started, and the command ends with
//! [`Error::Interrupted`](crate::error::Error::Interrupted) — exit status 128 + the signal's
//! number (130 for SIGINT, 143 for SIGTERM), the shell's convention for "killed by". `cascade
//! resume` continues bit-identically, as after any checkpoint. A second signal while the first
//! is being honoured ends the process at once (the default action), as users expect of a
//! second Ctrl-C; the run directory is then as after a SIGKILL, which resume also handles.

use std::sync::atomic::{AtomicI32, Ordering};

/// The signal received (0: none).
static REQUESTED: AtomicI32 = AtomicI32::new(0);

/// The signal that asked this process to stop, if one has.
pub fn requested() -> Option<i32> {
    match REQUESTED.load(Ordering::Relaxed) {
        0 => None,
        s => Some(s),
    }
}

/// The name of a signal number, for messages.
pub fn name(signal: i32) -> &'static str {
    match signal {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        _ => "a signal",
    }
}

extern "C" fn on_signal(signal: libc::c_int) {
    // Only async-signal-safe calls: an atomic swap, and for a second signal signal(2) and
    // raise(3) to die of it.
    if REQUESTED.swap(signal, Ordering::Relaxed) != 0 {
        // SAFETY: restoring the default action and re-raising are async-signal-safe.
        unsafe {
            libc::signal(signal, libc::SIG_DFL);
            libc::raise(signal);
        }
    }
}

/// Install the handler for SIGINT and SIGTERM. Call once, before the work starts.
pub fn install() {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: `on_signal` only touches an atomic and async-signal-safe libc calls.
        unsafe {
            libc::signal(signal, handler);
        }
    }
}
