//! SIGINT/SIGTERM as a flag that loops poll; the process decides how to stop.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNAL.store(sig, Ordering::SeqCst);
    STOP.store(true, Ordering::SeqCst);
}

/// Installs handlers for SIGINT and SIGTERM that set the stop flag.
pub fn install() {
    // SAFETY: the handler only stores to atomics, which is async-signal-safe.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_signal as *const () as usize;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGINT, &sa, std::ptr::null_mut());
        libc::sigaction(libc::SIGTERM, &sa, std::ptr::null_mut());
    }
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
    // SAFETY: prctl with constant arguments.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
    // the parent may have died before prctl took effect
    // SAFETY: getppid has no preconditions.
    if unsafe { libc::getppid() } == 1 {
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

extern "C" fn on_inject(_sig: libc::c_int, info: *mut libc::siginfo_t, _ctx: *mut libc::c_void) {
    // SAFETY: the kernel passes a valid siginfo to an SA_SIGINFO handler;
    // reading it and storing to an atomic is async-signal-safe.
    let v = unsafe { (*info).si_value().sival_ptr as isize as i32 };
    INJECTED.store(v, Ordering::SeqCst);
}

/// Lets the launcher inject `exit` and `hang` faults into this process.
pub fn install_injection() {
    // SAFETY: as in `install`, with SA_SIGINFO for the value.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_inject as *const () as usize;
        sa.sa_flags = libc::SA_SIGINFO;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGUSR1, &sa, std::ptr::null_mut());
    }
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
    let val = libc::sigval {
        sival_ptr: v as isize as *mut libc::c_void,
    };
    // SAFETY: sigqueue with a plain value; the pid is the caller's child.
    if unsafe { libc::sigqueue(pid as libc::pid_t, libc::SIGUSR1, val) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}
