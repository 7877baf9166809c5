//! Real-time settings: SCHED_FIFO, mlockall, CPU pinning and the
//! /dev/cpu_dma_latency request. Each is applied where the system permits it;
//! what was in force is reported, and what was refused says why.

use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::Write;

/// What a process or thread asked for.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtRequest {
    pub enabled: bool,
    /// SCHED_FIFO priority (1–99).
    pub fifo_priority: i32,
    /// CPU to pin to, if any.
    pub cpu: Option<usize>,
}

/// What was in force, setting by setting.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtReport {
    pub sched_fifo: Option<i32>,
    pub mlockall: bool,
    pub cpu: Option<usize>,
    pub cpu_dma_latency_zero: bool,
    /// One line per setting that was asked for and refused.
    pub refused: Vec<String>,
}

fn errno_str() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Locks current and future pages in memory.
pub fn lock_memory() -> Result<(), String> {
    // SAFETY: plain syscall with constant flags.
    let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if r == 0 {
        Ok(())
    } else {
        Err(format!("mlockall: {} (memlock ulimit; run as root or raise `ulimit -l`)", errno_str()))
    }
}

/// Puts the calling thread under SCHED_FIFO at `priority`.
pub fn set_fifo(priority: i32) -> Result<(), String> {
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: pthread_self is always valid; param is initialised.
    let r = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if r == 0 {
        Ok(())
    } else {
        Err(format!("SCHED_FIFO {priority}: {} (needs root or CAP_SYS_NICE)", std::io::Error::from_raw_os_error(r)))
    }
}

/// Returns the calling thread to SCHED_OTHER, e.g. before it tears down, so
/// that file writing and cleanup never delay the loops still running.
pub fn set_other() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pthread_self is always valid; param is initialised.
    unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
}

/// Pins the calling thread to `cpu`.
pub fn pin(cpu: usize) -> Result<(), String> {
    let ids = core_affinity::get_core_ids().unwrap_or_default();
    match ids.into_iter().find(|c| c.id == cpu) {
        Some(id) if core_affinity::set_for_current(id) => Ok(()),
        Some(_) => Err(format!("pin to CPU {cpu}: refused by the system")),
        None => Err(format!("pin to CPU {cpu}: no such CPU")),
    }
}

/// Number of CPUs this process may run on.
pub fn cpu_count() -> usize {
    core_affinity::get_core_ids().map_or(1, |v| v.len().max(1))
}

/// Applies a thread's request; returns what was in force.
pub fn apply_thread(req: &RtRequest) -> RtReport {
    let mut rep = RtReport::default();
    if !req.enabled {
        return rep;
    }
    match set_fifo(req.fifo_priority) {
        Ok(()) => rep.sched_fifo = Some(req.fifo_priority),
        Err(e) => rep.refused.push(e),
    }
    if let Some(c) = req.cpu {
        match pin(c) {
            Ok(()) => rep.cpu = Some(c),
            Err(e) => rep.refused.push(e),
        }
    }
    rep
}

/// Holds `/dev/cpu_dma_latency` at 0 µs while alive, as cyclictest does: it
/// keeps idle CPUs out of deep sleep states, which on a virtual machine is
/// what cuts wake-up lateness the most.
pub struct DmaLatencyGuard {
    _file: File,
}

impl DmaLatencyGuard {
    pub fn hold_zero() -> Result<Self, String> {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
        f.write_all(&0i32.to_ne_bytes()).map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
        Ok(Self { _file: f })
    }
}

/// Tries every setting once in a throw-away thread, so that a launcher can
/// warn once, before it starts a group, about what the system refuses.
pub fn probe(cpu: Option<usize>) -> RtReport {
    let mut rep = std::thread::spawn(move || apply_thread(&RtRequest { enabled: true, fifo_priority: 1, cpu }))
        .join()
        .unwrap_or_default();
    // mlockall is per process; try it in a child that exits at once
    match std::process::Command::new("/bin/sh").arg("-c").arg("ulimit -l").output() {
        Ok(o) => {
            let s = String::from_utf8_lossy(&o.stdout).trim().to_string();
            // SAFETY: geteuid has no preconditions.
            let root = unsafe { libc::geteuid() } == 0;
            rep.mlockall = root || s == "unlimited";
            if !rep.mlockall {
                rep.refused.push(format!("mlockall: memlock ulimit is {s} KiB and not root"));
            }
        }
        Err(e) => rep.refused.push(format!("mlockall: cannot check the memlock ulimit: {e}")),
    }
    match std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency") {
        Ok(_) => rep.cpu_dma_latency_zero = true,
        Err(e) => rep.refused.push(format!("/dev/cpu_dma_latency: {e}")),
    }
    rep
}
