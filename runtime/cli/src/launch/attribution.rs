//! Each deadline miss of a launch and its cause, by the bench's rule
//! (`bench::trace`): with `--trace`, from the kernel's tracepoints; without,
//! from the steal time alone, which can tell a host stall and nothing else.
//! A miss the rule gives to the host is the host's in the budget's verdict.
//!
//! A job that waited for an input (released on time, or still in the last
//! job, and run for less than half its window; or its CPU idle; or
//! untraced and nothing found) and
//! missed while a producer's job missed in an overlapping window has that
//! miss's cause, `via` its loop: under `wait` a late truth makes every
//! consumer of the tick late, whatever its own CPU did meanwhile.

use super::inject::HOG_THREAD;
use crate::args::Usage;
use crate::bench::trace::{self, Cause, StealSample, StealSampler, Timeline, Tracer};
use anyhow::Result;
use hoverguard_runtime::schedule::Schedule;
use hoverguard_services::process::host::ServiceTiming;
use serde::Serialize;
use std::collections::{BTreeMap, HashSet};

/// What watches a flight for the attribution: a tracer (which samples the
/// steal time too), or a steal sampler alone.
pub enum Watch {
    Trace(Tracer),
    Steal(StealSampler),
}

/// One deadline miss and its cause.
#[derive(Clone, Debug, Serialize)]
pub struct Miss {
    /// `service.loop`.
    pub looped: String,
    pub tick: u64,
    /// Its release, in flight seconds.
    pub t_s: f64,
    pub cpu: Option<usize>,
    pub cause: &'static str,
    /// The traced wake-up lateness of the release, where the trace has it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lateness_ns: Option<u64>,
    /// What its CPU's steal counter rose by within 10 ms of its window [ms].
    pub steal_ms: u64,
    /// The loop whose miss this one waited on, when it has that miss's cause.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub via: Option<String>,
    /// Traced: the threads that ran longest on its CPU in its window, so
    /// that a cause can be checked and named.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub ran: Vec<trace::Ran>,
    /// [release, deadline] in CLOCK_MONOTONIC ns.
    #[serde(skip)]
    window: Option<(u64, u64)>,
    /// Traced: when its job ended (its thread's next sleep), past the
    /// deadline for a job that overran several releases.
    #[serde(skip)]
    ended_ns: Option<u64>,
    /// Traced: released on time (or still in its last job), and its thread
    /// ran less than half the window.
    #[serde(skip)]
    blocked: bool,
}

/// Whether the job waited on something, not on its own CPU.
fn waited(m: &Miss) -> bool {
    m.blocked || m.cause == Cause::IdleExit.name() || m.cause == Cause::Unattributed.name()
}

/// Gives each miss that waited the cause of the earliest miss with a cause
/// of its own in an overlapping window of another loop (that miss's window
/// running on to the end of its job).
fn propagate(misses: &mut [Miss]) {
    let roots: Vec<(u64, u64, &'static str, String)> = misses
        .iter()
        .filter(|m| !waited(m))
        .filter_map(|m| {
            let (a, b) = m.window?;
            Some((a, b.max(m.ended_ns.unwrap_or(0)), m.cause, m.looped.clone()))
        })
        .collect();
    for m in misses.iter_mut().filter(|m| waited(m)) {
        let Some((a, b)) = m.window else { continue };
        let root = roots
            .iter()
            .filter(|r| r.3 != m.looped && r.0 < b && a < r.1)
            .min_by_key(|r| r.0);
        if let Some(r) = root {
            m.cause = r.2;
            m.via = Some(r.3.clone());
        }
    }
}

/// Every listed miss, attributed.
#[derive(Clone, Debug, Serialize)]
pub struct Attribution {
    /// `trace` (the whole rule) or `steal time` (a host stall or unattributed).
    pub method: &'static str,
    pub misses: Vec<Miss>,
    /// Misses past the 32 a loop lists: never the host's.
    pub unlisted: u64,
    /// The trace's ring buffer overwrote its oldest events.
    pub lost_events: bool,
    /// Misses by cause.
    pub causes: BTreeMap<&'static str, u64>,
    /// Traced: each loop's wake-ups later than 1 ms, by cause.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub tails: Vec<Tails>,
}

/// A loop's late wake-ups (over [`TAIL_NS`]) in the trace, by cause.
#[derive(Clone, Debug, Serialize)]
pub struct Tails {
    pub looped: String,
    pub wakes: u64,
    pub late: u64,
    pub max_ns: u64,
    pub causes: BTreeMap<&'static str, u64>,
}

/// Whether thread `pid` is the flight's own: of a service or of the
/// launcher, but not an injected CPU hog, which stands for another load.
fn flight_thread(tl: &Timeline, pids: &HashSet<u32>, pid: u32) -> bool {
    tl.tgid(pid).is_some_and(|g| pids.contains(&g)) && tl.comm(pid) != Some(HOG_THREAD)
}

/// A wake-up later than this is a tail [ns].
pub const TAIL_NS: u64 = 1_000_000;

/// Each loop's traced wake-ups later than [`TAIL_NS`], attributed.
fn tails(
    tl: &Timeline,
    steal: &[StealSample],
    pids: &HashSet<u32>,
    timing: &[ServiceTiming],
) -> Vec<Tails> {
    let ours = |pid: u32| flight_thread(tl, pids, pid);
    let mut out = Vec::new();
    for t in timing {
        for l in &t.loops {
            let mine = tl
                .wakes
                .iter()
                .filter(|w| w.comm == l.name && tl.tgid(w.pid) == Some(t.pid));
            let mut row = Tails {
                looped: format!("{}.{}", t.service, l.name),
                wakes: 0,
                late: 0,
                max_ns: 0,
                causes: BTreeMap::new(),
            };
            for w in mine {
                row.wakes += 1;
                row.max_ns = row.max_ns.max(w.lateness_ns());
                if w.lateness_ns() > TAIL_NS {
                    let (c, _) = trace::attribute(
                        tl,
                        steal,
                        w.cpu,
                        w.expires_ns,
                        w.running_ns,
                        w.pid,
                        &ours,
                    );
                    row.late += 1;
                    *row.causes.entry(c.name()).or_default() += 1;
                }
            }
            out.push(row);
        }
    }
    out
}

impl Attribution {
    /// Misses of loops of period `period_ns` that the rule gives the host.
    pub fn host_misses(&self, timing: &[ServiceTiming], period_ns: u64) -> u64 {
        let of_period: HashSet<String> = timing
            .iter()
            .flat_map(|t| {
                t.loops
                    .iter()
                    .filter(|l| l.period_ns == period_ns)
                    .map(move |l| format!("{}.{}", t.service, l.name))
            })
            .collect();
        self.misses
            .iter()
            .filter(|m| {
                let host = [Cause::HostStall.name(), Cause::MachineStall.name()];
                host.contains(&m.cause) && of_period.contains(&m.looped)
            })
            .count() as u64
    }
}

impl Watch {
    /// Starts watching; `trace` asks for the tracepoints (root and tracefs).
    pub fn start(trace: bool, duration_s: f64) -> Result<Self> {
        if !trace {
            return Ok(Self::Steal(StealSampler::start(None)));
        }
        if let Some(why) = trace::unavailable() {
            return Err(Usage(format!("--trace: {why}")).into());
        }
        // about 1 MiB a CPU and second of a flight's events
        let kb = ((duration_s + 3.0) as u64 * 1024).clamp(8192, 98304);
        // a tracefs that this user may not write to is refused as input
        let tracer = Tracer::start("launch", kb).map_err(|e| Usage(format!("--trace: {e:#}")))?;
        Ok(Self::Trace(tracer))
    }

    /// Stops watching and attributes every miss of `timing`.
    pub fn finish(self, flight: &Flown, timing: &[ServiceTiming]) -> Result<Attribution> {
        // the flight's services and the launcher, which receives every
        // sample (its injected hogs apart: `flight_thread`)
        let mut pids: HashSet<u32> = timing.iter().map(|t| t.pid).collect();
        pids.insert(std::process::id());
        let (tl, steal, lost, method) = match self {
            Self::Trace(t) => {
                let (events, steal, lost) = t.finish()?;
                let ours = |_, tgid: Option<u32>| tgid.is_some_and(|t| pids.contains(&t));
                (Some(Timeline::build(&events, &ours)), steal, lost, "trace")
            }
            Self::Steal(s) => (None, s.finish(), false, "steal time"),
        };
        let tails = tl
            .as_ref()
            .map_or(Vec::new(), |tl| tails(tl, &steal, &pids, timing));
        let mut a = attribute_all(flight, (tl.as_ref(), &steal, &pids), timing, method);
        (a.lost_events, a.tails) = (lost, tails);
        Ok(a)
    }
}

impl Attribution {
    /// A supervisor that attached watched nothing before: each miss from
    /// the loops' own records alone (a machine stall or unattributed).
    pub fn of_records(flight: &Flown, timing: &[ServiceTiming]) -> Attribution {
        let pids: HashSet<u32> = timing.iter().map(|t| t.pid).collect();
        attribute_all(flight, (None, &[], &pids), timing, "loop records")
    }
}

/// Every listed miss of `timing`, attributed from what was watched.
fn attribute_all(
    flight: &Flown,
    (tl, steal, pids): (Option<&Timeline>, &[StealSample], &HashSet<u32>),
    timing: &[ServiceTiming],
    method: &'static str,
) -> Attribution {
    let mut a = Attribution {
        method,
        misses: Vec::new(),
        unlisted: 0,
        lost_events: false,
        causes: BTreeMap::new(),
        tails: Vec::new(),
    };
    let cpu_of = |t: &ServiceTiming, name: &str| {
        (t.threads.iter().find(|(n, _)| *n == name)).and_then(|(_, r)| r.cpu)
    };
    let mut cpus = std::collections::BTreeSet::new();
    for t in timing {
        for l in &t.loops {
            a.unlisted += l.deadline_misses.saturating_sub(l.miss_ticks.len() as u64);
            let cpu = cpu_of(t, &l.name);
            cpus.extend(cpu);
            for (j, &tick) in l.miss_ticks.iter().enumerate() {
                let mut m = flight.attribute(tl, steal, pids, (t, &l.name), cpu, tick);
                // untraced, the loop's own record of its wake-up
                m.lateness_ns = m.lateness_ns.or(l.miss_lateness_ns.get(j).copied());
                a.misses.push(m);
            }
        }
    }
    machine_stalls(&mut a.misses, &cpus);
    propagate(&mut a.misses);
    for m in &a.misses {
        *a.causes.entry(m.cause).or_default() += 1;
    }
    a
}

/// An unattributed miss whose wake-up was late while a loop on every other
/// CPU of the flight woke late too, in an overlapping window: every CPU's
/// loops stopped at once. A VM paused without steal time (this Firecracker
/// guest's counter did not rise over a 96 ms stall) shows so, as would a
/// stop of the whole group; the flight's own threads would have to hold
/// every CPU at once, which a trace tells.
fn machine_stalls(misses: &mut [Miss], cpus: &std::collections::BTreeSet<usize>) {
    if cpus.len() < 2 {
        return;
    }
    let late: Vec<(usize, u64, u64)> = misses
        .iter()
        .filter(|m| m.lateness_ns.is_some_and(|l| l > TAIL_NS))
        .filter_map(|m| Some((m.cpu?, m.window?.0, m.window?.1)))
        .collect();
    for m in misses.iter_mut() {
        let (Some((a, b)), Some(l)) = (m.window, m.lateness_ns) else {
            continue;
        };
        let every = cpus
            .iter()
            .all(|c| late.iter().any(|x| x.0 == *c && x.1 < b && a < x.2));
        if m.cause == Cause::Unattributed.name() && l > TAIL_NS && every {
            m.cause = Cause::MachineStall.name();
        }
    }
}

/// The flight's clock and schedule: where each release lies in real time.
pub struct Flown<'a> {
    pub schedule: &'a Schedule,
    pub epoch_ns: u64,
    pub time_scale: u64,
}

impl<'a> Flown<'a> {
    pub fn new(schedule: &'a Schedule, epoch_ns: u64, time_scale: u64) -> Self {
        Self {
            schedule,
            epoch_ns,
            time_scale,
        }
    }

    /// Release `tick` of loop `name` and its deadline, in CLOCK_MONOTONIC ns.
    fn window(&self, name: &str, tick: u64) -> Option<(u64, u64)> {
        let id = self.schedule.id(name).ok()?;
        let period = self.schedule.spec(id).period_ns;
        let at = |ns: u64| self.epoch_ns + ns / self.time_scale;
        let release = self.schedule.wake_ns(id, tick);
        Some((at(release), at(release + period)))
    }

    fn attribute(
        &self,
        tl: Option<&Timeline>,
        steal: &[StealSample],
        pids: &HashSet<u32>,
        (t, name): (&ServiceTiming, &str),
        cpu: Option<usize>,
        tick: u64,
    ) -> Miss {
        let mut m = Miss {
            looped: format!("{}.{name}", t.service),
            tick,
            t_s: self.schedule.tick_s(tick),
            cpu,
            cause: Cause::Unattributed.name(),
            lateness_ns: None,
            steal_ms: 0,
            via: None,
            ran: Vec::new(),
            window: self.window(name, tick),
            ended_ns: None,
            blocked: false,
        };
        let (Some((from, to)), Some(cpu)) = (m.window, cpu) else {
            return m;
        };
        m.steal_ms = trace::stolen_ns(steal, cpu, from, to) / 1_000_000;
        let Some(tl) = tl else {
            if trace::stole(steal, cpu, from, to) {
                m.cause = Cause::HostStall.name();
            }
            return m;
        };
        // the loop's own thread, by its name; the wake of this release, if
        // it slept until it (a job still waiting from the last has none)
        let mine = |w: &&trace::Wake| w.comm == name && tl.tgid(w.pid) == Some(t.pid);
        let wake = tl.wakes.iter().filter(mine).find(|w| w.expires_ns == from);
        let me = wake
            .or_else(|| tl.wakes.iter().find(mine))
            .map_or(0, |w| w.pid);
        m.lateness_ns = wake.map(|w| w.lateness_ns());
        m.ended_ns = tl
            .wakes
            .iter()
            .filter(mine)
            .find(|w| w.armed_ns > from)
            .map(|w| w.armed_ns);
        // on time (or still waiting) and hardly run: it waited on an input
        m.blocked = me != 0
            && wake.is_none_or(|w| w.lateness_ns() < TAIL_NS)
            && 2 * tl.ran(cpu, from, to, me) < to - from;
        let ours = |pid: u32| flight_thread(tl, pids, pid);
        m.cause = trace::attribute(tl, steal, cpu, from, to, me, &ours)
            .0
            .name();
        m.ran = tl.busiest(cpu, from, to, 4);
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn miss(looped: &str, cause: Cause, window: (u64, u64)) -> Miss {
        Miss {
            looped: looped.into(),
            tick: 0,
            t_s: 0.0,
            cpu: Some(0),
            cause: cause.name(),
            lateness_ns: None,
            steal_ms: 0,
            via: None,
            ran: Vec::new(),
            window: Some(window),
            ended_ns: None,
            blocked: false,
        }
    }

    #[test]
    fn loops_late_on_every_cpu_at_once_are_a_machine_stall() {
        let late = |looped: &str, cpu: usize, window: (u64, u64), ns: u64| Miss {
            cpu: Some(cpu),
            lateness_ns: Some(ns),
            ..miss(looped, Cause::Unattributed, window)
        };
        let ms = 1_000_000;
        let mut m = vec![
            // a CI run's: both CPUs' loops woke 96 ms late, 10 s in
            late("plant.plant", 0, (100 * ms, 110 * ms), 96 * ms),
            late("ftc_control.inner", 1, (100 * ms, 110 * ms), 95 * ms),
            // later, on one CPU alone: not the machine's
            late("plant.plant", 0, (300 * ms, 310 * ms), 20 * ms),
            // on time, though it missed (it waited on an input)
            late("sensors.sensors", 1, (100 * ms, 110 * ms), ms / 10),
        ];
        let cpus = [0, 1].into_iter().collect();
        machine_stalls(&mut m, &cpus);
        let got: Vec<&str> = m.iter().map(|x| x.cause).collect();
        assert_eq!(
            got,
            [
                "machine_stall",
                "machine_stall",
                "unattributed",
                "unattributed"
            ]
        );
        // the flight on one CPU: no machine to tell from a loop
        let mut one = vec![late("plant.plant", 0, (0, 10 * ms), 50 * ms)];
        machine_stalls(&mut one, &[0].into_iter().collect());
        assert_eq!(one[0].cause, "unattributed");
    }

    #[test]
    fn a_job_that_overran_is_the_cause_of_misses_to_its_end() {
        // the inner loop's job of release 100 ran to 300 (a hog's doing):
        // the plant, waiting for its thrust at 250, missed by it
        let mut m = vec![
            Miss {
                ended_ns: Some(300),
                ..miss("ftc_control.inner", Cause::OtherProcess, (100, 110))
            },
            miss("plant.plant", Cause::IdleExit, (250, 260)),
            // after that job's end: nothing beside it
            miss("sensors.sensors", Cause::IdleExit, (310, 320)),
        ];
        propagate(&mut m);
        assert_eq!(
            (m[1].cause, m[1].via.as_deref()),
            ("other_process", Some("ftc_control.inner"))
        );
        assert_eq!((m[2].cause, m[2].via.as_deref()), ("idle_exit", None));
    }

    #[test]
    fn a_miss_that_waited_has_the_cause_of_the_producer_s_miss_beside_it() {
        let mut m = vec![
            miss("plant.plant", Cause::HostStall, (100, 200)),
            // waited on the plant's truth, in its window: the host's
            miss("sensors.sensors", Cause::IdleExit, (150, 250)),
            // its own cause stays
            miss("ftc_control.inner", Cause::FlightThread, (150, 250)),
            // later, nothing beside it: unattributed stays
            miss("ftc_control.outer", Cause::Unattributed, (300, 400)),
            // a miss of the same loop is never its own cause
            miss("plant.plant", Cause::IdleExit, (180, 280)),
            // blocked on its input while other processes ran on its CPU
            Miss {
                blocked: true,
                ..miss("sensors.sensors", Cause::OtherProcess, (120, 220))
            },
        ];
        propagate(&mut m);
        let got: Vec<(&str, Option<&str>)> =
            m.iter().map(|x| (x.cause, x.via.as_deref())).collect();
        assert_eq!(
            got,
            vec![
                ("host_stall", None),
                ("host_stall", Some("plant.plant")),
                ("flight_thread", None),
                ("unattributed", None),
                // the earliest root beside it that is not its own loop
                ("flight_thread", Some("ftc_control.inner")),
                ("host_stall", Some("plant.plant")),
            ]
        );
    }
}
