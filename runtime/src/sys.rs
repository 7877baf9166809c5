//! The one module that calls libc, for what rustix leaves out: signal
//! handlers, `sigqueue`, the scheduling class and malloc's arenas. Each
//! unsafe block says why it is sound; the rest of the tree uses rustix or
//! std (a test in `tests/layers.rs` keeps `libc::` here alone).

use rustix::process::Signal;
use std::io;
use std::sync::atomic::{AtomicI32, AtomicPtr, Ordering};

/// Runs `handler` (which must be async-signal-safe) on each of `signals`,
/// with an empty mask and no flags.
pub fn on_signals(signals: &[Signal], handler: extern "C" fn(i32)) {
    // SAFETY: a zeroed sigaction is valid; the handler's signature is the
    // plain one that flags without SA_SIGINFO call.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = handler as *const () as usize;
        libc::sigemptyset(&mut sa.sa_mask);
        for s in signals {
            libc::sigaction(s.as_raw(), &sa, std::ptr::null_mut());
        }
    }
}

/// Sets `signals` to be ignored (SIG_IGN).
pub fn ignore_signals(signals: &[Signal]) {
    // SAFETY: SIG_IGN is a valid disposition for any catchable signal.
    unsafe {
        for s in signals {
            libc::signal(s.as_raw(), libc::SIG_IGN);
        }
    }
}

/// Where the value of the last `sig` of [`store_values_of`] goes.
static VALUE_SLOT: AtomicPtr<AtomicI32> = AtomicPtr::new(std::ptr::null_mut());

extern "C" fn store_value(_sig: i32, info: *mut libc::siginfo_t, _ctx: *mut libc::c_void) {
    // SAFETY: the kernel passes a valid siginfo to an SA_SIGINFO handler;
    // the slot is 'static. Loads and stores of atomics are async-signal-safe.
    unsafe {
        let v = (*info).si_value().sival_ptr as isize as i32;
        if let Some(slot) = VALUE_SLOT.load(Ordering::SeqCst).as_ref() {
            slot.store(v, Ordering::SeqCst);
        }
    }
}

/// Stores the value that [`queue`] sends with `sig` into `slot`, one signal
/// per process (the launcher's fault injection uses SIGUSR1).
pub fn store_values_of(sig: Signal, slot: &'static AtomicI32) {
    VALUE_SLOT.store(slot as *const AtomicI32 as *mut AtomicI32, Ordering::SeqCst);
    // SAFETY: as in `on_signals`, with SA_SIGINFO for the three-argument
    // handler above.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = store_value as *const () as usize;
        sa.sa_flags = libc::SA_SIGINFO;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(sig.as_raw(), &sa, std::ptr::null_mut());
    }
}

/// Sends `sig` with `value` to process `pid` (`sigqueue`).
pub fn queue(pid: u32, sig: Signal, value: i32) -> io::Result<()> {
    let val = libc::sigval {
        sival_ptr: value as isize as *mut libc::c_void,
    };
    // SAFETY: sigqueue with a plain value; no memory is shared.
    if unsafe { libc::sigqueue(pid as libc::pid_t, sig.as_raw(), val) } == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Puts the calling thread under SCHED_FIFO at `priority`, or back under
/// SCHED_OTHER for `None`.
pub fn set_thread_class(fifo_priority: Option<i32>) -> io::Result<()> {
    let (policy, priority) = match fifo_priority {
        Some(p) => (libc::SCHED_FIFO, p),
        None => (libc::SCHED_OTHER, 0),
    };
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self is always valid; param is initialised.
    match unsafe { libc::pthread_setschedparam(libc::pthread_self(), policy, &param) } {
        0 => Ok(()),
        r => Err(io::Error::from_raw_os_error(r)),
    }
}

/// Puts the whole calling process under SCHED_OTHER. A plain system call,
/// safe between fork and exec.
pub fn set_process_class_other() -> io::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: param is initialised; pid 0 is the caller.
    match unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } {
        0 => Ok(()),
        _ => Err(io::Error::last_os_error()),
    }
}

/// Makes descriptor `target` a copy of `fd` (`dup2`), e.g. to hand a child
/// its socket at a fixed number. Safe between fork and exec.
pub fn dup_onto(fd: i32, target: i32) -> io::Result<()> {
    // SAFETY: dup2 touches only the descriptor table.
    if unsafe { libc::dup2(fd, target) } < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(())
    }
}

/// One malloc arena for all threads: glibc otherwise reserves 64 MiB of
/// address space per thread arena, which a memory lock would have to cover.
/// Blocks of up to 64 MiB come from that heap, and freed memory stays in
/// it: a job's buffers freed and made again (a frame's pyramid) reuse
/// pages already faulted in and locked, where glibc would unmap them and
/// fault them in again each time (2 700 faults a 30 s flight in the
/// tracker, measured).
pub fn single_malloc_arena() {
    // SAFETY: mallopt with constant parameters, before other threads exist.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

/// Grows the malloc heap by at least `bytes` and leaves it free: under
/// [`single_malloc_arena`] the heap is never trimmed, so a later
/// `mlockall(MCL_CURRENT)` faults these pages in and the blocks a job makes
/// come from them. Taken in 1 MiB blocks, under the mmap threshold, so that
/// each comes from the heap and not from a mapping of its own.
pub fn grow_heap(bytes: usize) {
    const BLOCK: usize = 1 << 20;
    let blocks: Vec<Vec<u8>> = (0..bytes.div_ceil(BLOCK))
        .map(|_| std::hint::black_box(Vec::with_capacity(BLOCK)))
        .collect();
    drop(std::hint::black_box(blocks));
}

#[cfg(test)]
mod tests {
    use super::*;

    static GOT: AtomicI32 = AtomicI32::new(0);

    #[test]
    fn a_queued_value_reaches_its_slot() {
        store_values_of(Signal::USR2, &GOT);
        queue(std::process::id(), Signal::USR2, 42).unwrap();
        // sigqueue to oneself is delivered before it returns to a thread
        // that has the signal unblocked; allow another thread to take it
        let t0 = std::time::Instant::now();
        while GOT.load(Ordering::SeqCst) != 42 && t0.elapsed().as_secs() < 5 {
            std::thread::yield_now();
        }
        assert_eq!(GOT.load(Ordering::SeqCst), 42);
    }
}
