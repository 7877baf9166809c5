//! Real-time settings: SCHED_FIFO, mlockall, CPU pinning and the
//! /dev/cpu_dma_latency request. Each is applied where the system permits it;
//! what was in force is reported, and what was refused says why.

use rustix::mm::{mlockall, MlockAllFlags};
use rustix::process::{getrlimit, Resource};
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
    /// Every setting that was asked for and refused.
    pub refused: Vec<Refusal>,
}

/// A real-time setting the system refused, and why.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[serde(tag = "setting", rename_all = "snake_case")]
pub enum Refusal {
    #[error("SCHED_FIFO {priority}: {reason} (rtprio limit {rtprio_limit}; needs CAP_SYS_NICE or an rtprio limit of at least {priority})")]
    Fifo {
        priority: i32,
        reason: String,
        rtprio_limit: String,
    },
    #[error("pin to CPU {cpu}: {reason}")]
    Pin { cpu: usize, reason: String },
    /// The limit does not cover what a service may lock (`need_bytes`).
    #[error("mlockall: {need} over the memlock limit of {limit} (hard {hard}) and no CAP_IPC_LOCK", need = mib_text(*need_bytes, *mapped_bytes), limit = limit.describe(), hard = limit.hard_bytes.map_or("unlimited".to_string(), |b| format!("{} KiB", b / 1024)))]
    MemoryLimit {
        need_bytes: u64,
        mapped_bytes: Option<u64>,
        limit: MemlockLimit,
    },
    #[error("mlockall: {reason}")]
    MemoryLock { reason: String },
    #[error("/dev/cpu_dma_latency: {reason}")]
    CpuDmaLatency { reason: String },
    /// A binary could not be asked what it may do (`--probe-rt`).
    #[error("cannot ask {binary} what it may do: {reason}")]
    Probe { binary: String, reason: String },
}

fn mib_text(need: u64, mapped: Option<u64>) -> String {
    match mapped {
        Some(m) => format!(
            "the process maps {:.1} MiB and may lock {:.1} MiB in all,",
            m as f64 / 1048576.0,
            need as f64 / 1048576.0
        ),
        None => format!("a service may lock up to {} MiB,", need >> 20),
    }
}

/// The setting a [`Refusal`] is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Setting {
    Fifo,
    Pin,
    MemoryLock,
    CpuDmaLatency,
}

impl Refusal {
    /// The setting refused; `None` when nothing could be asked (a failed probe
    /// refuses every setting).
    pub fn setting(&self) -> Option<Setting> {
        match self {
            Refusal::Fifo { .. } => Some(Setting::Fifo),
            Refusal::Pin { .. } => Some(Setting::Pin),
            Refusal::MemoryLimit { .. } | Refusal::MemoryLock { .. } => Some(Setting::MemoryLock),
            Refusal::CpuDmaLatency { .. } => Some(Setting::CpuDmaLatency),
            Refusal::Probe { .. } => None,
        }
    }

    /// Whether this refusal denies `s`.
    pub fn denies(&self, s: Setting) -> bool {
        self.setting().is_none_or(|x| x == s)
    }
}

/// Memory a service may lock beyond what it maps once set up, for a peer's
/// restart (its segments are mapped anew) and heap growth.
pub const LOCK_RESERVE_BYTES: u64 = 8 << 20;

/// The memlock limit that `--rt` asks of a user without CAP_IPC_LOCK. The
/// services map 13–28 MiB each once set up (measured: plant 13, slam_bridge
/// 13, sensors 14, fault_detection 16, ftc_control 28 with one malloc arena);
/// the lock needs that, the same again for segments mapped when a peer
/// restarts, and [`LOCK_RESERVE_BYTES`]. With `slam.source = "tracked"`,
/// slam_bridge maps 65.5 MiB once flying, 35.9 of them shared (the frame
/// segment twice, with six frames kept for a restarted tracker; the depth
/// segment; the tracker's bulk snapshots), and may lock 109 MiB in all.
/// 128 MiB covers the largest. (96 MiB did before the tracker's snapshot
/// held its map: 48 mapped, 79 in all.)
pub const MEMLOCK_NEEDED_BYTES: u64 = 128 << 20;

/// Thread stacks are sized, not left to the default, so that the footprint
/// the lock must cover is known.
pub const THREAD_STACK_BYTES: usize = 1 << 20;

/// What this process may lock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MemlockLimit {
    /// The soft RLIMIT_MEMLOCK in bytes; `None` when unlimited.
    pub limit_bytes: Option<u64>,
    /// The hard limit, which only CAP_SYS_RESOURCE may raise (pam_limits
    /// applies limits.d through it).
    pub hard_bytes: Option<u64>,
    /// CAP_IPC_LOCK (root has it) lifts the limit.
    pub cap_ipc_lock: bool,
}

impl MemlockLimit {
    pub fn current() -> Self {
        // None is RLIM_INFINITY
        let r = getrlimit(Resource::Memlock);
        Self {
            limit_bytes: r.current,
            hard_bytes: r.maximum,
            cap_ipc_lock: has_capability(CAP_IPC_LOCK),
        }
    }

    /// Whether `bytes` may be locked.
    pub fn covers(&self, bytes: u64) -> bool {
        self.cap_ipc_lock || self.limit_bytes.is_none_or(|l| l >= bytes)
    }

    pub fn describe(&self) -> String {
        match (self.cap_ipc_lock, self.limit_bytes) {
            (true, _) => "lifted by CAP_IPC_LOCK".into(),
            (false, None) => "unlimited".into(),
            (false, Some(b)) => format!("{} KiB", b / 1024),
        }
    }
}

pub const CAP_SYS_NICE: u32 = 23;
pub const CAP_IPC_LOCK: u32 = 14;

/// Whether the effective capability set holds `bit` (capget).
pub fn has_capability(bit: u32) -> bool {
    rustix::thread::capabilities(None).is_ok_and(|c| {
        c.effective
            .contains(rustix::thread::CapabilitySet::from_bits_retain(1 << bit))
    })
}

/// The soft RLIMIT_RTPRIO: the highest SCHED_FIFO priority a process without
/// CAP_SYS_NICE may take (`None`: unlimited).
pub fn rtprio_limit() -> Option<u64> {
    getrlimit(Resource::Rtprio).current
}

/// The process's mappings now: (start, end, path) of each line of
/// /proc/self/maps (an empty path for anonymous memory).
fn maps() -> Vec<(u64, u64, String)> {
    let Ok(text) = std::fs::read_to_string("/proc/self/maps") else {
        return Vec::new();
    };
    text.lines()
        .filter_map(|l| {
            let mut it = l.split_whitespace();
            let (a, b) = it.next()?.split_once('-')?;
            let (a, b) = (
                u64::from_str_radix(a, 16).ok()?,
                u64::from_str_radix(b, 16).ok()?,
            );
            Some((a, b, it.nth(4).unwrap_or("").to_string()))
        })
        .collect()
}

/// The address ranges mapped now, to tell later mappings by.
pub fn mapped_ranges() -> Vec<(u64, u64)> {
    maps().into_iter().map(|(a, b, _)| (a, b)).collect()
}

/// Faults in and locks the ranges mapped since `before` ([`mapped_ranges`]):
/// what a port's first connection maps after the memory lock, whose later
/// mappings lock only as their pages are touched. Only those ranges, not
/// every mapping again (`mlockall(MCL_CURRENT)` walks the whole process,
/// milliseconds for the tracker's). Returns the bytes locked.
pub fn lock_mapped_since(before: &[(u64, u64)]) -> u64 {
    let old: std::collections::HashSet<(u64, u64)> = before.iter().copied().collect();
    let mut locked = 0;
    for (a, b) in mapped_ranges().into_iter().filter(|r| !old.contains(r)) {
        // SAFETY: mlock only faults in and pins pages of a live mapping; a
        // range unmapped meanwhile is an error (ENOMEM), not undefined.
        if unsafe { rustix::mm::mlock(a as *mut _, (b - a) as usize) }.is_ok() {
            locked += b - a;
        }
    }
    locked
}

/// What the process maps now: all of it, and the part that is shared memory
/// whose name starts with `shm_prefix`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Footprint {
    pub mapped_bytes: u64,
    pub shm_bytes: u64,
}

impl Footprint {
    pub fn now(shm_prefix: &str) -> Self {
        let mut f = Footprint::default();
        let shm = format!("/dev/shm/{shm_prefix}");
        for (a, b, path) in maps() {
            f.mapped_bytes += b.saturating_sub(a);
            if path.starts_with(&shm) {
                f.shm_bytes += b.saturating_sub(a);
            }
        }
        f
    }

    /// What a lock of current and future pages must be allowed for the run:
    /// all mapped now, the shared segments again (a restarted peer maps new
    /// ones), and a reserve.
    pub fn lock_need(&self) -> u64 {
        self.mapped_bytes + self.shm_bytes + LOCK_RESERVE_BYTES
    }
}

/// Locks current and future pages, but only where the limit covers the whole
/// run's footprint. `mlockall(MCL_FUTURE)` under a small limit succeeds, and
/// then every later mapping past it fails with EAGAIN: thread stacks, iceoryx2
/// segments and heap pages. iceoryx2 0.10 does not check its heap allocations
/// (`OwningPointer::new_with_alloc` writes through a null pointer), so such a
/// failure is a SIGSEGV in `Subscriber::new`; see `examples/mlockall_segv.rs`.
/// Call this once the process has set up its ports and threads, with what
/// it maps then.
pub fn lock_memory_for_run(fp: &Footprint) -> Result<(), Refusal> {
    let limit = MemlockLimit::current();
    if !limit.covers(fp.lock_need()) {
        return Err(Refusal::MemoryLimit {
            need_bytes: fp.lock_need(),
            mapped_bytes: Some(fp.mapped_bytes),
            limit,
        });
    }
    if let Err(e) = mlockall(MlockAllFlags::CURRENT) {
        return Err(Refusal::MemoryLock {
            reason: e.to_string(),
        });
    }
    // Later mappings (a restarted peer's segments) are locked as their pages
    // are touched, not populated whole at mmap: MCL_FUTURE alone made a
    // subscriber's first receive from a replacement publisher fault in the
    // whole segment, 0.7-1.2 ms inside the real-time job (measured in
    // `cargo bench --bench restart`). Without MCL_CURRENT this call keeps the
    // current locks (mm/mlock.c, apply_mlockall_flags).
    // A kernel before 4.4 has no MCL_ONFAULT (EINVAL).
    mlockall(MlockAllFlags::FUTURE | MlockAllFlags::ONFAULT)
        .or_else(|_| mlockall(MlockAllFlags::FUTURE))
        .map_err(|e| Refusal::MemoryLock {
            reason: e.to_string(),
        })
}

pub use crate::sys::{grow_heap, single_malloc_arena};

/// Puts the calling thread under SCHED_FIFO at `priority`.
pub fn set_fifo(priority: i32) -> Result<(), Refusal> {
    crate::sys::set_thread_class(Some(priority)).map_err(|e| Refusal::Fifo {
        priority,
        reason: e.to_string(),
        rtprio_limit: rtprio_limit().map_or("unlimited".to_string(), |l| l.to_string()),
    })
}

/// Returns the calling thread to SCHED_OTHER, e.g. before it tears down, so
/// that file writing and cleanup never delay the loops still running.
pub fn set_other() {
    // SCHED_OTHER at priority 0 is always allowed
    let _ = crate::sys::set_thread_class(None);
}

/// The CPUs this process was started on, read once: a restarted service
/// narrows its own mask while it sets up, and its threads must still find
/// the CPUs of the graph.
fn process_cpus() -> &'static [usize] {
    static CPUS: std::sync::OnceLock<Vec<usize>> = std::sync::OnceLock::new();
    CPUS.get_or_init(|| {
        core_affinity::get_core_ids()
            .unwrap_or_default()
            .into_iter()
            .map(|c| c.id)
            .collect()
    })
}

/// Pins the calling thread to `cpu`.
pub fn pin(cpu: usize) -> Result<(), Refusal> {
    let reason = if !process_cpus().contains(&cpu) {
        "no such CPU for this process"
    } else if core_affinity::set_for_current(core_affinity::CoreId { id: cpu }) {
        return Ok(());
    } else {
        "refused by the system"
    };
    Err(Refusal::Pin {
        cpu,
        reason: reason.into(),
    })
}

/// Keeps the calling thread (and the threads it starts) off `busy`, when
/// another CPU exists: a restarted service sets up there, away from the
/// real-time chain, before its threads take their own CPUs. Returns the CPU
/// used, if any.
pub fn avoid_cpus(busy: &[usize]) -> Option<usize> {
    let free = *process_cpus().iter().find(|c| !busy.contains(c))?;
    core_affinity::set_for_current(core_affinity::CoreId { id: free }).then_some(free)
}

/// Number of CPUs this process may run on (as started).
/// Each CPU's steal time so far [USER_HZ ticks], from `/proc/stat`: the
/// time a guest's CPU was runnable but the host ran something else.
pub fn steal_ticks() -> Vec<u64> {
    let text = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    text.lines()
        .filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit))
        .map(|l| {
            l.split_whitespace()
                .nth(8)
                .and_then(|v| v.parse().ok())
                .unwrap_or(0)
        })
        .collect()
}

/// The calling thread's page faults so far, minor and major
/// (`/proc/thread-self/stat`, fields 10 and 12); 0 where unreadable.
pub fn thread_page_faults() -> u64 {
    let text = std::fs::read_to_string("/proc/thread-self/stat").unwrap_or_default();
    // the fields after the command name, which may hold spaces: field 3 on
    let fields: Vec<&str> = text
        .rsplit_once(')')
        .map_or(vec![], |(_, r)| r.split_whitespace().collect());
    let field = |n: usize| fields.get(n - 3).and_then(|v| v.parse::<u64>().ok());
    field(10).unwrap_or(0) + field(12).unwrap_or(0)
}

pub fn cpu_count() -> usize {
    process_cpus().len().max(1)
}

/// Applies a thread's request; returns what was in force.
pub fn apply_thread(req: &RtRequest) -> RtReport {
    let mut rep = RtReport::default();
    if !req.enabled {
        return rep;
    }
    // priority 0: a thread of no deadline (SCHED_OTHER), pinned all the same
    if req.fifo_priority == 0 {
        set_other();
    } else {
        match set_fifo(req.fifo_priority) {
            Ok(()) => rep.sched_fifo = Some(req.fifo_priority),
            Err(e) => rep.refused.push(e),
        }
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
    pub fn hold_zero() -> Result<Self, Refusal> {
        let refused = |e: std::io::Error| Refusal::CpuDmaLatency {
            reason: e.to_string(),
        };
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .map_err(refused)?;
        f.write_all(&0i32.to_ne_bytes()).map_err(refused)?;
        Ok(Self { _file: f })
    }
}

/// Tries every setting once, in a throw-away thread for the per-thread ones,
/// so that a launcher can warn once, before it starts a group, about what
/// the system refuses. `priority` is the highest SCHED_FIFO priority the run
/// uses; the memory lock is judged against [`MEMLOCK_NEEDED_BYTES`].
pub fn probe(cpu: Option<usize>, priority: i32) -> RtReport {
    let mut rep = std::thread::spawn(move || {
        let r = apply_thread(&RtRequest {
            enabled: true,
            fifo_priority: priority,
            cpu,
        });
        set_other();
        r
    })
    .join()
    .unwrap_or_default();
    let limit = MemlockLimit::current();
    rep.mlockall = limit.covers(MEMLOCK_NEEDED_BYTES);
    if !rep.mlockall {
        rep.refused.push(Refusal::MemoryLimit {
            need_bytes: MEMLOCK_NEEDED_BYTES,
            mapped_bytes: None,
            limit,
        });
    }
    match DmaLatencyGuard::hold_zero() {
        Ok(_) => rep.cpu_dma_latency_zero = true,
        Err(e) => rep.refused.push(e),
    }
    rep
}
