//! SIGINT/SIGTERM as a flag that loops poll; the process decides how to stop.

use crate::sys;
use rustix::process::{Pid, Signal};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: i32) {
    SIGNAL.store(sig, Ordering::SeqCst);
    STOP.store(true, Ordering::SeqCst);
}

/// Installs handlers for SIGINT and SIGTERM that set the stop flag.
pub fn install() {
    // the handler only stores to atomics, which is async-signal-safe
    sys::on_signals(&[Signal::INT, Signal::TERM], on_signal);
}

static HANGUP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_hangup(_sig: i32) {
    HANGUP.store(true, Ordering::SeqCst);
}

/// SIGHUP (a closed terminal) as a flag of its own: a supervisor leaves the
/// flight flying.
pub fn install_hangup() {
    sys::on_signals(&[Signal::HUP], on_hangup);
}

/// True once SIGHUP arrived after [`install_hangup`].
pub fn hangup() -> bool {
    HANGUP.load(Ordering::Relaxed)
}

/// SIGHUP is not this process's end (the keeper).
pub fn ignore_hangup() {
    sys::ignore_signals(&[Signal::HUP]);
}

/// True once SIGINT or SIGTERM arrived (or [`request_stop`] was called).
#[inline]
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// The signal that asked to stop, if any.
pub fn stop_signal() -> Option<i32> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// Asks every loop of this process to stop.
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}

/// Makes the kernel send SIGTERM to this process when its parent dies, so a
/// killed launcher never leaves its group running.
pub fn die_with_parent() {
    // PR_SET_PDEATHSIG with a valid signal cannot fail
    let _ = rustix::process::set_parent_process_death_signal(Some(Signal::TERM));
    // the parent may have died before prctl took effect
    if rustix::process::getppid().is_some_and(Pid::is_init) {
        request_stop();
    }
}

/// A process fault a test harness asks a service to act out on itself
/// (`SIGUSR1` with a value, see [`inject`]): exit with a code, or hang.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Injected {
    Exit(i32),
    Hang,
}

/// 0 nothing; 1..=255 exit with that code; −1 hang.
static INJECTED: AtomicI32 = AtomicI32::new(0);

/// Lets the launcher inject `exit` and `hang` faults into this process.
pub fn install_injection() {
    sys::store_values_of(Signal::USR1, &INJECTED);
}

/// The fault injected into this process, if any.
#[inline]
pub fn injected() -> Option<Injected> {
    match INJECTED.load(Ordering::Relaxed) {
        0 => None,
        -1 => Some(Injected::Hang),
        c => Some(Injected::Exit(c)),
    }
}

/// Sends fault `f` to process `pid` (which called [`install_injection`]).
pub fn inject(pid: u32, f: Injected) -> std::io::Result<()> {
    let v: i32 = match f {
        Injected::Exit(c) => c.clamp(1, 255),
        Injected::Hang => -1,
    };
    sys::queue(pid, Signal::USR1, v)
}
