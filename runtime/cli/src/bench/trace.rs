//! Tail attribution from the kernel's tracepoints (tracefs, an instance of
//! our own) and the guest's steal time.
//!
//! A timer wake-up of a thread is the `hrtimer_start` of its
//! `hrtimer_wakeup` timer (its expiry E), then the `sched_switch` that runs
//! the thread (S). Its lateness is S − E, what cyclictest measures. What the
//! thread's CPU did in [E, S] is read off the switches and the interrupt
//! entries and exits, microsecond by microsecond.
//!
//! The rule, fixed before measuring: the cause of a late wake-up is the
//! activity that takes most of [E, S]:
//! - another thread of the flight (ours: queueing);
//! - another process (kernel threads included);
//! - an interrupt (hard or soft);
//! - the CPU idle: a host stall when the steal counter of that CPU rose
//!   within 10 ms of the interval, else the exit from an idle state;
//! - whatever ran, a host stall when that steal counter rose by half the
//!   interval or more: the host took the vCPU from the thread that had it,
//!   which the guest sees run on;
//! - SCHED_OTHER tasks run over a runnable real-time thread: the kernel's
//!   real-time bandwidth control (`sched_rt_runtime_us` throttling, or the
//!   fair server that gives starved tasks 50 ms a second), since nothing
//!   else lets them ahead of it;
//! - unattributed when nothing was traced there.
//!
//! A wake-up by another thread (an input's notification) runs from the
//! `sched_waking` of the thread, in its waker's context, to the switch that
//! runs it, and is attributed by the same rule.

use anyhow::{Context, Result};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

const ROOT: &str = "/sys/kernel/tracing";
const EVENTS: [&str; 9] = [
    "sched/sched_switch",
    "sched/sched_wakeup",
    "sched/sched_waking",
    "timer/hrtimer_start",
    "timer/hrtimer_expire_entry",
    "irq/irq_handler_entry",
    "irq/irq_handler_exit",
    "irq/softirq_entry",
    "irq/softirq_exit",
];

/// Why tracing is not possible here, if it is not.
pub fn unavailable() -> Option<String> {
    let root = PathBuf::from(ROOT);
    if !root.join("instances").is_dir() {
        // tracefs may exist but not be mounted
        let _ = std::process::Command::new("mount")
            .args(["-t", "tracefs", "nodev", ROOT])
            .output();
    }
    if !root.join("instances").is_dir() {
        return Some(format!("{ROOT} is not mounted (tracefs needs root)"));
    }
    for e in EVENTS {
        if !root.join("events").join(e).is_dir() {
            return Some(format!("the kernel has no tracepoint {e}"));
        }
    }
    None
}

/// A tracefs instance recording our events, and a steal-time sampler.
pub struct Tracer {
    dir: PathBuf,
    steal: Option<StealSampler>,
}

/// Every CPU's steal time, sampled every 10 ms by a thread at normal
/// priority: what tells a host stall. Only the samples around a change are
/// kept, so that a long flight's samples stay few.
pub struct StealSampler {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Vec<StealSample>>>,
}

impl StealSampler {
    /// Samples on `cpu` (any, if `None`).
    pub fn start(cpu: Option<usize>) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = stop.clone();
        let thread = std::thread::Builder::new()
            .name("steal-time".into())
            .spawn(move || {
                if let Some(c) = cpu {
                    let _ = hoverguard_runtime::rt::pin(c);
                }
                let (mut v, mut held) = (Vec::new(), None);
                while !s2.load(Ordering::Relaxed) {
                    let s = StealSample {
                        t_ns: hoverguard_runtime::clock::monotonic_ns(),
                        steal: hoverguard_runtime::rt::steal_ticks(),
                    };
                    keep(&mut v, &mut held, s);
                    std::thread::sleep(std::time::Duration::from_millis(10));
                }
                v.extend(held);
                v
            })
            .ok();
        Self { stop, thread }
    }

    /// Stops sampling; the samples so far.
    pub fn finish(mut self) -> Vec<StealSample> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default()
    }
}

/// Adds sample `s` to `kept`: a sample whose counters equal the last kept
/// one's is held back, and kept only if a change follows it. Between two
/// kept samples the counters are then flat or step once, so a lookup by
/// time ([`stolen_ns`]) reads the same values as in every sample.
fn keep(kept: &mut Vec<StealSample>, held: &mut Option<StealSample>, s: StealSample) {
    if kept.last().is_some_and(|k| k.steal == s.steal) {
        *held = Some(s);
    } else {
        kept.extend(held.take());
        kept.push(s);
    }
}

impl Drop for StealSampler {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Steal time per CPU [USER_HZ ticks] at a CLOCK_MONOTONIC time.
#[derive(Clone, Debug)]
pub struct StealSample {
    pub t_ns: u64,
    pub steal: Vec<u64>,
}

impl Tracer {
    pub fn start(tag: &str, buffer_kb: u64) -> Result<Self> {
        let dir = PathBuf::from(ROOT)
            .join("instances")
            .join(format!("hoverguard-{tag}-{}", std::process::id()));
        if dir.exists() {
            let _ = std::fs::remove_dir(&dir);
        }
        std::fs::create_dir(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let w = |f: &str, v: &str| {
            std::fs::write(dir.join(f), v)
                .with_context(|| format!("cannot write {f} in {}", dir.display()))
        };
        w("buffer_size_kb", &buffer_kb.to_string())?;
        w("trace_clock", "mono")?;
        w("options/record-tgid", "1")?;
        for e in EVENTS {
            w(&format!("events/{e}/enable"), "1")?;
        }
        w("tracing_on", "1")?;
        Ok(Self {
            dir,
            steal: Some(StealSampler::start(Some(0))),
        })
    }

    /// Stops recording; returns the parsed trace and the steal samples.
    pub fn finish(mut self) -> Result<(Vec<Event>, Vec<StealSample>, bool)> {
        let _ = std::fs::write(self.dir.join("tracing_on"), "0");
        let steal = self
            .steal
            .take()
            .map(StealSampler::finish)
            .unwrap_or_default();
        let text = std::fs::read_to_string(self.dir.join("trace"))
            .with_context(|| format!("cannot read {}/trace", self.dir.display()))?;
        // a full ring buffer overwrote its oldest events
        let lost = text
            .lines()
            .take(8)
            .find_map(|l| l.split_once("entries-in-buffer/entries-written:"))
            .and_then(|(_, r)| {
                r.split_whitespace()
                    .next()?
                    .split_once('/')
                    .map(|(a, b)| a != b)
            })
            .unwrap_or(false);
        let events = text.lines().filter_map(parse_line).collect();
        Ok((events, steal, lost))
    }
}

impl Drop for Tracer {
    fn drop(&mut self) {
        let _ = std::fs::write(self.dir.join("tracing_on"), "0");
        for e in EVENTS {
            let _ = std::fs::write(self.dir.join(format!("events/{e}/enable")), "0");
        }
        let _ = std::fs::remove_dir(&self.dir);
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum Kind {
    Switch {
        prev_pid: u32,
        /// The thread switched out went to sleep (its state is not R).
        prev_sleeps: bool,
        next_pid: u32,
        next_comm: String,
        /// The kernel's priority of the thread switched in: below 100 real
        /// time (99 − its FIFO priority), 100 and above SCHED_OTHER.
        next_prio: i32,
    },
    TimerStart {
        timer: String,
        expires_ns: u64,
    },
    TimerExpire {
        timer: String,
        now_ns: u64,
    },
    /// `sched_waking` of thread `pid`: the start of its wake-up, in the
    /// waker's context (`sched_wakeup` of a thread on another CPU comes
    /// later, from that CPU's interrupt, after its exit from idle).
    Wakeup {
        pid: u32,
    },
    IrqEntry,
    IrqExit,
    Other,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Event {
    pub ts_ns: u64,
    pub cpu: usize,
    pub pid: u32,
    pub tgid: Option<u32>,
    pub kind: Kind,
}

fn field<'a>(fields: &'a str, key: &str) -> Option<&'a str> {
    let i = fields.find(key)?;
    // a key at the start or after a space, not inside another key
    if i > 0 && !fields.as_bytes()[i - 1].is_ascii_whitespace() {
        return field(&fields[i + key.len()..], key);
    }
    let v = &fields[i + key.len()..];
    Some(v.split_whitespace().next().unwrap_or(""))
}

/// One line of tracefs text with record-tgid:
/// `comm-pid (tgid) [cpu] flags secs.micros: event: fields`.
pub fn parse_line(l: &str) -> Option<Event> {
    let i = l.find(") [")?;
    let left = &l[..i];
    let open = left.rfind('(')?;
    let tgid = left[open + 1..].trim().parse().ok();
    let head = left[..open].trim_end();
    let pid = head.rsplit_once('-')?.1.parse().ok()?;
    let right = &l[i + 3..];
    let close = right.find(']')?;
    let cpu = right[..close].trim().parse().ok()?;
    let mut it = right[close + 1..].split_whitespace();
    let _flags = it.next()?;
    let ts = it.next()?.trim_end_matches(':');
    let (s, us) = ts.split_once('.')?;
    let ts_ns = s.parse::<u64>().ok()? * 1_000_000_000 + us.parse::<u64>().ok()? * 1000;
    let name = it.next()?.trim_end_matches(':');
    let at = l.find(&format!(" {name}: "))? + name.len() + 3;
    let fields = &l[at..];
    let kind = match name {
        "sched_switch" => Kind::Switch {
            prev_pid: field(fields, "prev_pid=")?.parse().ok()?,
            prev_sleeps: !field(fields, "prev_state=")?.starts_with('R'),
            next_pid: field(fields, "next_pid=")?.parse().ok()?,
            next_comm: field(fields, "next_comm=")?.to_string(),
            next_prio: field(fields, "next_prio=")?.parse().ok()?,
        },
        "hrtimer_start" if field(fields, "function=") == Some("hrtimer_wakeup") => {
            Kind::TimerStart {
                timer: field(fields, "hrtimer=")?.to_string(),
                expires_ns: field(fields, "softexpires=")?.parse().ok()?,
            }
        }
        "hrtimer_expire_entry" if field(fields, "function=") == Some("hrtimer_wakeup") => {
            Kind::TimerExpire {
                timer: field(fields, "hrtimer=")?.to_string(),
                now_ns: field(fields, "now=")?.parse().ok()?,
            }
        }
        "sched_waking" => Kind::Wakeup {
            pid: field(fields, "pid=")?.parse().ok()?,
        },
        "irq_handler_entry" | "softirq_entry" => Kind::IrqEntry,
        "irq_handler_exit" | "softirq_exit" => Kind::IrqExit,
        _ => Kind::Other,
    };
    Some(Event {
        ts_ns,
        cpu,
        pid,
        tgid,
        kind,
    })
}

/// One timer wake-up of a thread.
#[derive(Clone, Debug, Serialize)]
pub struct Wake {
    pub pid: u32,
    pub comm: String,
    pub cpu: usize,
    pub expires_ns: u64,
    /// When the thread armed the timer: the end of its job before.
    pub armed_ns: u64,
    /// When the timer's interrupt ran its callback.
    pub expired_ns: Option<u64>,
    pub running_ns: u64,
}

impl Wake {
    pub fn lateness_ns(&self) -> u64 {
        self.running_ns.saturating_sub(self.expires_ns)
    }
}

/// One wake-up of a thread by another thread (an input's notification, a
/// futex), not by its own timer: `sched_waking` to the switch that runs it.
#[derive(Clone, Debug, Serialize)]
pub struct InputWake {
    pub pid: u32,
    pub comm: String,
    pub cpu: usize,
    pub woken_ns: u64,
    pub running_ns: u64,
    /// The thread that woke it (0: an interrupt or the idle task).
    pub waker: u32,
}

impl InputWake {
    pub fn latency_ns(&self) -> u64 {
        self.running_ns.saturating_sub(self.woken_ns)
    }
}

/// What a CPU did, as intervals: (start, end, pid, priority) of tasks
/// (priority −1: not traced), (start, end) of interrupts.
#[derive(Default)]
struct Cpu {
    runs: Vec<(u64, u64, u32, i32)>,
    irqs: Vec<(u64, u64)>,
}

/// The timeline of every CPU and the timer wake-ups of the threads `want`
/// asks for (by pid).
pub struct Timeline {
    cpus: Vec<Cpu>,
    tgid_of: HashMap<u32, u32>,
    comm_of: HashMap<u32, String>,
    prio_of: HashMap<u32, i32>,
    pub wakes: Vec<Wake>,
    pub input_wakes: Vec<InputWake>,
    first_ns: u64,
    last_ns: u64,
}

impl Timeline {
    pub fn build(events: &[Event], want: &dyn Fn(u32, Option<u32>) -> bool) -> Self {
        let ncpu = events.iter().map(|e| e.cpu + 1).max().unwrap_or(0);
        let mut cpus: Vec<Cpu> = (0..ncpu).map(|_| Cpu::default()).collect();
        let mut current: Vec<Option<(u64, u32, i32)>> = vec![None; ncpu];
        let mut irq_open: Vec<Option<u64>> = vec![None; ncpu];
        let mut tgid_of = HashMap::new();
        let mut pending: HashMap<u32, (String, u64, Option<u64>, u64)> = HashMap::new();
        let mut by_timer: HashMap<String, u32> = HashMap::new();
        let mut wakes = Vec::new();
        let mut woken: HashMap<u32, (u64, u32)> = HashMap::new();
        let mut input_wakes = Vec::new();
        let mut comm_of = HashMap::new();
        let mut prio_of = HashMap::new();
        let mut ev: Vec<&Event> = events.iter().collect();
        ev.sort_by_key(|e| e.ts_ns);
        for e in &ev {
            if let Some(t) = e.tgid {
                tgid_of.insert(e.pid, t);
            }
            match &e.kind {
                Kind::Switch {
                    prev_pid,
                    prev_sleeps,
                    next_pid,
                    next_comm,
                    next_prio,
                } => {
                    // a wake-up while it still ran is not one it waits for
                    if *prev_sleeps {
                        woken.remove(prev_pid);
                    }
                    if let Some((from, pid, prio)) = current[e.cpu].take() {
                        cpus[e.cpu].runs.push((from, e.ts_ns, pid, prio));
                    } else if let Some(first) = ev.first() {
                        cpus[e.cpu].runs.push((first.ts_ns, e.ts_ns, *prev_pid, -1));
                    }
                    current[e.cpu] = Some((e.ts_ns, *next_pid, *next_prio));
                    prio_of.insert(*next_pid, *next_prio);
                    // the last name: a new thread runs first under its parent's
                    if comm_of.get(next_pid) != Some(next_comm) {
                        comm_of.insert(*next_pid, next_comm.clone());
                    }
                    let by_input = woken.remove(next_pid);
                    let mut timed = false;
                    if let Some((timer, exp, expired, armed)) = pending.remove(next_pid) {
                        by_timer.remove(&timer);
                        if e.ts_ns >= exp {
                            timed = true;
                            wakes.push(Wake {
                                pid: *next_pid,
                                comm: next_comm.clone(),
                                cpu: e.cpu,
                                expires_ns: exp,
                                armed_ns: armed,
                                expired_ns: expired,
                                running_ns: e.ts_ns,
                            });
                        }
                    }
                    // woken before its timer (or with none): by another thread
                    if let (false, Some((at, waker))) = (timed, by_input) {
                        input_wakes.push(InputWake {
                            pid: *next_pid,
                            comm: next_comm.clone(),
                            cpu: e.cpu,
                            woken_ns: at,
                            running_ns: e.ts_ns,
                            waker,
                        });
                    }
                }
                // the first wake-up since it slept; a timer's comes from
                // its interrupt, on no thread of a flight
                Kind::Wakeup { pid } => {
                    woken.entry(*pid).or_insert((e.ts_ns, e.pid));
                }
                Kind::TimerStart { timer, expires_ns } if want(e.pid, e.tgid) => {
                    pending.insert(e.pid, (timer.clone(), *expires_ns, None, e.ts_ns));
                    by_timer.insert(timer.clone(), e.pid);
                }
                Kind::TimerExpire { timer, now_ns } => {
                    if let Some(pid) = by_timer.get(timer) {
                        if let Some(p) = pending.get_mut(pid) {
                            p.2 = Some(*now_ns);
                        }
                    }
                }
                Kind::IrqEntry => irq_open[e.cpu] = Some(e.ts_ns),
                Kind::IrqExit => {
                    if let Some(t) = irq_open[e.cpu].take() {
                        cpus[e.cpu].irqs.push((t, e.ts_ns));
                    }
                }
                _ => {}
            }
        }
        let last_ns = ev.last().map_or(0, |e| e.ts_ns);
        for (c, cur) in current.iter().enumerate() {
            if let Some((from, pid, prio)) = cur {
                cpus[c].runs.push((*from, last_ns, *pid, *prio));
            }
        }
        Self {
            cpus,
            tgid_of,
            comm_of,
            prio_of,
            wakes,
            input_wakes,
            first_ns: ev.first().map_or(0, |e| e.ts_ns),
            last_ns,
        }
    }

    pub fn tgid(&self, pid: u32) -> Option<u32> {
        self.tgid_of.get(&pid).copied()
    }

    /// The name a thread ran under, as the trace saw it.
    pub fn comm(&self, pid: u32) -> Option<&str> {
        self.comm_of.get(&pid).map(String::as_str)
    }

    /// Whether thread `pid` ran under a real-time class when last switched in.
    pub fn real_time(&self, pid: u32) -> bool {
        self.prio_of.get(&pid).is_some_and(|p| (0..100).contains(p))
    }

    /// Time [ns] of [from, to] on `cpu` spent: in interrupts, in each other
    /// pid, idle, and in SCHED_OTHER tasks. The thread `me` is left out.
    fn split(&self, cpu: usize, from: u64, to: u64, me: u32) -> Split {
        let Some(c) = self.cpus.get(cpu) else {
            return Split::default();
        };
        let ov = |a: u64, b: u64| b.min(to).saturating_sub(a.max(from));
        let irq: u64 = c.irqs.iter().map(|&(a, b)| ov(a, b)).sum();
        let mut s = Split {
            irq,
            ..Split::default()
        };
        // runs are in time order: start from the first that may overlap
        let start = c.runs.partition_point(|r| r.1 < from);
        for &(a, b, pid, prio) in &c.runs[start..] {
            if a > to {
                break;
            }
            let t = ov(a, b);
            if pid == 0 {
                s.idle += t;
            } else if pid != me {
                *s.tasks.entry(pid).or_insert(0) += t;
                if prio >= 100 {
                    s.other_class += t;
                }
            }
        }
        // interrupts interrupt the task or the idle loop: not counted twice
        s.idle = s.idle.saturating_sub(irq);
        s
    }

    /// Time [ns] that thread `pid` ran on `cpu` within [from, to].
    pub fn ran(&self, cpu: usize, from: u64, to: u64, pid: u32) -> u64 {
        self.split(cpu, from, to, 0)
            .tasks
            .get(&pid)
            .copied()
            .unwrap_or(0)
    }

    pub fn covers(&self, from: u64, to: u64) -> bool {
        from >= self.first_ns && to <= self.last_ns
    }

    /// The threads that ran longest on `cpu` within [from, to] (a
    /// microsecond or more; idle time is no thread's), at most `n`, longest
    /// first: the evidence behind a cause.
    pub fn busiest(&self, cpu: usize, from: u64, to: u64, n: usize) -> Vec<Ran> {
        let mut v: Vec<Ran> = self
            .split(cpu, from, to, 0)
            .tasks
            .into_iter()
            .filter(|&(_, ns)| ns >= 1000)
            .map(|(pid, ns)| Ran {
                comm: self.comm(pid).unwrap_or("?").to_string(),
                pid,
                real_time: self.real_time(pid),
                ran_us: ns / 1000,
            })
            .collect();
        v.sort_by(|a, b| b.ran_us.cmp(&a.ran_us).then(a.pid.cmp(&b.pid)));
        v.truncate(n);
        v
    }
}

/// A thread that ran in an interval: its name, pid, class and time.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Ran {
    pub comm: String,
    pub pid: u32,
    pub real_time: bool,
    pub ran_us: u64,
}

/// What a CPU did in an interval [ns].
#[derive(Default)]
struct Split {
    irq: u64,
    tasks: BTreeMap<u32, u64>,
    idle: u64,
    /// The part of `tasks` that ran under SCHED_OTHER.
    other_class: u64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Cause {
    FlightThread,
    OtherProcess,
    Interrupt,
    IdleExit,
    HostStall,
    /// Every CPU stopped at once (a launch's rule, from the loops' records).
    MachineStall,
    RtBandwidth,
    Unattributed,
}

impl Cause {
    pub const ALL: [Cause; 8] = [
        Cause::FlightThread,
        Cause::OtherProcess,
        Cause::Interrupt,
        Cause::IdleExit,
        Cause::HostStall,
        Cause::MachineStall,
        Cause::RtBandwidth,
        Cause::Unattributed,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Cause::FlightThread => "flight_thread",
            Cause::OtherProcess => "other_process",
            Cause::Interrupt => "interrupt",
            Cause::IdleExit => "idle_exit",
            Cause::HostStall => "host_stall",
            Cause::MachineStall => "machine_stall",
            Cause::RtBandwidth => "rt_bandwidth",
            Cause::Unattributed => "unattributed",
        }
    }
}

/// Did the steal counter of `cpu` rise within 10 ms of [from, to]?
pub fn stole(steal: &[StealSample], cpu: usize, from: u64, to: u64) -> bool {
    stolen_ns(steal, cpu, from, to) > 0
}

/// How far the steal counter of `cpu` rose within 10 ms of [from, to] [ns]:
/// its USER_HZ ticks of 10 ms.
pub fn stolen_ns(steal: &[StealSample], cpu: usize, from: u64, to: u64) -> u64 {
    let margin = 10_000_000;
    let before = steal
        .iter()
        .rev()
        .find(|s| s.t_ns <= from.saturating_sub(margin));
    let after = steal.iter().find(|s| s.t_ns >= to + margin);
    match (before, after) {
        (Some(a), Some(b)) => {
            let at = |s: &StealSample| s.steal.get(cpu).copied().unwrap_or(0);
            at(b).saturating_sub(at(a)) * 10_000_000
        }
        _ => 0,
    }
}

/// The cause of [from, to] on `cpu` for thread `me`, by the rule above;
/// `ours(pid)` tells the flight's threads. Also returns the share of the
/// interval that other flight threads ran (queueing).
pub fn attribute(
    tl: &Timeline,
    steal: &[StealSample],
    cpu: usize,
    from: u64,
    to: u64,
    me: u32,
    ours: &dyn Fn(u32) -> bool,
) -> (Cause, u64) {
    if to <= from || !tl.covers(from, to) {
        return (Cause::Unattributed, 0);
    }
    let s = tl.split(cpu, from, to, me);
    let flight: u64 = s.tasks.iter().filter(|(p, _)| ours(**p)).map(|x| x.1).sum();
    let other: u64 = s
        .tasks
        .iter()
        .filter(|(p, _)| !ours(**p))
        .map(|x| x.1)
        .sum();
    // over a real-time thread, SCHED_OTHER time is the bandwidth control's
    let bandwidth = if tl.real_time(me) { s.other_class } else { 0 };
    let best = [
        (flight, Cause::FlightThread),
        (other, Cause::OtherProcess),
        (bandwidth, Cause::RtBandwidth),
        (s.irq, Cause::Interrupt),
        (s.idle, Cause::IdleExit),
    ]
    .into_iter()
    .max_by_key(|x| x.0)
    .expect("five");
    let cause = match best {
        (0, _) => Cause::Unattributed,
        (_, Cause::IdleExit) if stole(steal, cpu, from, to) => Cause::HostStall,
        // the host took the vCPU while a thread had it: the guest sees that
        // thread run on, and the steal counter rise by half the interval
        (_, _) if 2 * stolen_ns(steal, cpu, from, to) >= to - from => Cause::HostStall,
        (_, c) => c,
    };
    (cause, flight)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracefs_lines_parse() {
        let l = "           inner-4242    (   4240) [001] d..2. 23527.233339: sched_switch: prev_comm=swapper/1 prev_pid=0 prev_prio=120 prev_state=R ==> next_comm=inner next_pid=4242 next_prio=19";
        let e = parse_line(l).unwrap();
        assert_eq!(
            (e.pid, e.tgid, e.cpu, e.ts_ns),
            (4242, Some(4240), 1, 23_527_233_339_000)
        );
        assert_eq!(
            e.kind,
            Kind::Switch {
                prev_pid: 0,
                prev_sleeps: false,
                next_pid: 4242,
                next_comm: "inner".into(),
                next_prio: 19,
            }
        );
        let l = "          <idle>-0       (-------) [000] d.h1. 23527.236015: hrtimer_expire_entry: hrtimer=00000000ab26fac1 function=hrtimer_wakeup now=23527236013991";
        let e = parse_line(l).unwrap();
        assert_eq!(e.tgid, None);
        assert!(matches!(
            e.kind,
            Kind::TimerExpire {
                now_ns: 23527236013991,
                ..
            }
        ));
        let l = " kworker/1:1-34 (34) [001] d..1. 1.000001: hrtimer_start: hrtimer=ab function=hrtimer_wakeup expires=2000 softexpires=1990 mode=ABS was_armed=0";
        let e = parse_line(l).unwrap();
        assert_eq!(e.pid, 34);
        assert!(matches!(
            e.kind,
            Kind::TimerStart {
                expires_ns: 1990,
                ..
            }
        ));
    }

    fn ev(ts_us: u64, cpu: usize, pid: u32, kind: Kind) -> Event {
        Event {
            ts_ns: ts_us * 1000,
            cpu,
            pid,
            tgid: Some(if pid == 0 { 0 } else { 100 + pid / 10 }),
            kind,
        }
    }

    /// Timer `a` armed to expire at `expires_ns`.
    fn arm(expires_ns: u64) -> Kind {
        Kind::TimerStart {
            timer: "a".into(),
            expires_ns,
        }
    }

    /// Timer `a` expired at `now_ns`.
    fn fire(now_ns: u64) -> Kind {
        Kind::TimerExpire {
            timer: "a".into(),
            now_ns,
        }
    }

    /// Thread 11 (switched in at priority `prio`) sleeps until 1000 µs;
    /// `other` runs 990..1500 on its CPU; 11 runs at 1500.
    fn behind(other: u32, prio: i32) -> Vec<Event> {
        let at = |prev: u32, next: u32| sw_at(prev, next, if next == 11 { prio } else { 120 });
        vec![
            ev(0, 1, 0, at(0, 11)),
            ev(10, 1, 11, arm(1_000_000)),
            ev(11, 1, 11, at(11, 0)),
            ev(990, 1, 0, at(0, other)),
            ev(1000, 1, other, fire(1_000_500)),
            ev(1500, 1, other, at(other, 11)),
        ]
    }

    /// CPU 1's steal counter up one tick (10 ms) between 0 and `by_ns`.
    fn one_steal_tick(by_ns: u64) -> Vec<StealSample> {
        [(0, 5), (by_ns, 6)]
            .map(|(t_ns, s)| StealSample {
                t_ns,
                steal: vec![0, s],
            })
            .to_vec()
    }

    fn sw(prev: u32, next: u32) -> Kind {
        sw_at(prev, next, 120)
    }

    /// `next` switched in at kernel priority `prio` (below 100: real time).
    fn sw_at(prev: u32, next: u32, prio: i32) -> Kind {
        Kind::Switch {
            prev_pid: prev,
            prev_sleeps: true,
            next_pid: next,
            next_comm: format!("t{next}"),
            next_prio: prio,
        }
    }

    #[test]
    fn the_steal_samples_kept_read_as_every_sample_does() {
        // CPU 0's counter: flat, a step, flat, two steps in a row, flat
        let counts = [3, 3, 3, 4, 4, 4, 4, 6, 7, 7, 7, 7];
        let all: Vec<StealSample> = counts
            .iter()
            .enumerate()
            .map(|(i, &c)| StealSample {
                t_ns: i as u64 * 10_000_000,
                steal: vec![c],
            })
            .collect();
        let (mut kept, mut held) = (Vec::new(), None);
        for s in all.iter().cloned() {
            keep(&mut kept, &mut held, s);
        }
        kept.extend(held);
        assert!(kept.len() < all.len(), "{} of {}", kept.len(), all.len());
        for from in (0..120).step_by(5) {
            for to in (from..130).step_by(5) {
                let (a, b) = (from * 1_000_000, to * 1_000_000);
                assert_eq!(
                    stolen_ns(&kept, 0, a, b),
                    stolen_ns(&all, 0, a, b),
                    "{from}..{to} ms"
                );
            }
        }
    }

    #[test]
    fn a_wake_by_another_thread_runs_from_its_wakeup_and_not_from_an_older_one() {
        let e = vec![
            ev(0, 1, 0, sw(0, 11)),
            // 12 wakes 11 while 11 still runs: no wake-up 11 waits for
            ev(5, 0, 12, Kind::Wakeup { pid: 11 }),
            ev(10, 1, 11, sw(11, 12)),
            // 11 asleep; 12 wakes it at 100 µs and runs on until 160
            ev(100, 1, 12, Kind::Wakeup { pid: 11 }),
            ev(160, 1, 12, sw(12, 11)),
            ev(200, 1, 11, sw(11, 0)),
        ];
        let tl = Timeline::build(&e, &|_, _| true);
        assert!(tl.wakes.is_empty());
        // 12's run came from no wake-up in the trace; 11's second from 12's
        assert_eq!(tl.input_wakes.len(), 1, "{:?}", tl.input_wakes);
        let w = &tl.input_wakes[0];
        assert_eq!((w.woken_ns, w.latency_ns(), w.waker), (100_000, 60_000, 12));
        assert_eq!(tl.comm(12), Some("t12"));
        let ours = |p: u32| (11..20).contains(&p);
        let (c, q) = attribute(&tl, &[], w.cpu, w.woken_ns, w.running_ns, w.pid, &ours);
        assert_eq!((c, q), (Cause::FlightThread, 60_000));
    }

    #[test]
    fn a_wake_behind_another_flight_thread_is_queueing_and_one_on_an_idle_cpu_is_not() {
        // thread 11 sleeps until 1000 µs; thread 12 (the same flight) runs
        // 990..1500; 11 runs at 1500
        let mut e = behind(12, 120);
        // then a wake on an idle CPU, 40 µs late, nothing else running
        e.extend([
            ev(1510, 1, 11, arm(3_000_000)),
            ev(1511, 1, 11, sw(11, 0)),
            ev(3040, 1, 0, sw(0, 11)),
            ev(4000, 1, 11, sw(11, 0)),
        ]);
        let tl = Timeline::build(&e, &|pid, _| pid == 11);
        assert_eq!(tl.wakes.len(), 2);
        let w = &tl.wakes[0];
        assert_eq!(w.lateness_ns(), 500_000);
        let ours = |p: u32| (11..20).contains(&p);
        let (c, q) = attribute(&tl, &[], w.cpu, w.expires_ns, w.running_ns, w.pid, &ours);
        assert_eq!((c, q), (Cause::FlightThread, 500_000));
        let w = &tl.wakes[1];
        let (c, _) = attribute(&tl, &[], w.cpu, w.expires_ns, w.running_ns, w.pid, &ours);
        assert_eq!(c, Cause::IdleExit);
        // the same idle interval with the steal counter rising: the host
        let steal = one_steal_tick(20_000_000);
        let (c, _) = attribute(&tl, &steal, w.cpu, w.expires_ns, w.running_ns, w.pid, &ours);
        assert_eq!(c, Cause::HostStall);
        // the flight thread's 500 µs with a steal tick (10 ms) beside it:
        // the host took the vCPU from the thread that seemed to run
        let w0 = &tl.wakes[0];
        let (c, _) = attribute(
            &tl,
            &steal,
            w0.cpu,
            w0.expires_ns,
            w0.running_ns,
            w0.pid,
            &ours,
        );
        assert_eq!(c, Cause::HostStall);
        // 12 ran 50 ms over 11's wake, one steal tick beside: less than
        // half, its cause stays
        let e: Vec<Event> = [
            (0, 0, sw(0, 11)),
            (10, 11, arm(1_000_000)),
            (11, 11, sw(11, 12)),
            (51_000, 12, sw(12, 11)),
            (52_000, 11, sw(11, 0)),
        ]
        .into_iter()
        .map(|(us, pid, kind)| ev(us, 1, pid, kind))
        .collect();
        let tl = Timeline::build(&e, &|pid, _| pid == 11);
        let w = &tl.wakes[0];
        assert_eq!(w.lateness_ns(), 50_000_000);
        let steal = one_steal_tick(70_000_000);
        let (c, _) = attribute(&tl, &steal, w.cpu, w.expires_ns, w.running_ns, w.pid, &ours);
        assert_eq!(c, Cause::FlightThread);
        // another process instead of a flight thread
        let (c, _) = attribute(&tl, &[], 1, 990_000, 1_500_000, 11, &|p| p == 11);
        assert_eq!(c, Cause::OtherProcess);
    }

    #[test]
    fn a_sched_other_task_run_over_a_real_time_thread_is_the_bandwidth_control() {
        // FIFO thread 11 is due at 1000 µs; SCHED_OTHER 31 (another
        // process) runs 990..1500 all the same: only the kernel lets it
        let e = behind(31, 19);
        let tl = Timeline::build(&e, &|pid, _| pid == 11);
        let w = &tl.wakes[0];
        let ours = |p: u32| (11..20).contains(&p);
        let (c, _) = attribute(&tl, &[], w.cpu, w.expires_ns, w.running_ns, w.pid, &ours);
        assert_eq!(c, Cause::RtBandwidth);
        // a thread that is not real time waits its turn: another process
        let tl = Timeline::build(&behind(31, 120), &|pid, _| pid == 11);
        let w = &tl.wakes[0];
        let (c, _) = attribute(&tl, &[], w.cpu, w.expires_ns, w.running_ns, w.pid, &ours);
        assert_eq!(c, Cause::OtherProcess);
        // the evidence: who ran in the window, longest first
        let ran = tl.busiest(1, 900_000, 1_500_000, 4);
        let ran: Vec<(u32, u64, bool)> =
            ran.iter().map(|r| (r.pid, r.ran_us, r.real_time)).collect();
        assert_eq!(ran, [(31, 510, false)]);
    }
}
