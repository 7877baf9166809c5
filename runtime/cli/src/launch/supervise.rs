//! The launcher as the flight's watchdog: it classifies how each service
//! ended or hung, restarts it under its policy with the state its nodes last
//! published, and logs every step to `events.jsonl` as it happens.

use super::monitor::Monitor;
use anyhow::Result;
use hoverguard_runtime::clock::monotonic_ns;
pub use hoverguard_runtime::events::{EventLog, FlightClock};
use hoverguard_runtime::group::{self, Exit, EXIT_LET_STOP};
use hoverguard_runtime::tick_in_force;
use hoverguard_runtime::Schedule;
use hoverguard_services::graph::Graph;
use hoverguard_services::scenario::{OnTimeout, RestartPolicy, Scenario, SupervisionConfig};
use serde::Serialize;
use serde_json::{json, Value};
use std::collections::{BTreeMap, VecDeque};

/// How a service ended or hung.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Class {
    /// Exit 0 after its last release: no failure.
    Completed,
    /// Exit 0 before the flight's end.
    EarlyExit,
    /// Exit with a status other than 0.
    Error,
    /// Exit with [`EXIT_LET_STOP`]: a node's LET overrun stopped the flight
    /// by its `timing.on_overrun`, deliberately; never restarted.
    LetStop,
    /// Killed by a signal the launcher did not send.
    Signal,
    /// No heartbeat for `stall_ms`: killed by the launcher.
    Stall,
    /// Ended by the launcher's own shutdown.
    Stopped,
}

impl Class {
    fn label(self) -> &'static str {
        match self {
            Class::Completed => "completed",
            Class::EarlyExit => "early_exit",
            Class::Error => "error",
            Class::LetStop => "let_stop",
            Class::Signal => "signal",
            Class::Stall => "stall",
            Class::Stopped => "stopped",
        }
    }
}

/// The resume ticks of the snapshots the keeper keeps, per node, oldest first.
pub type KeptTicks = BTreeMap<String, Vec<u64>>;

/// The latest kept snapshot of `node` that resumes at or before `tick`.
fn at_or_before(kept: &KeptTicks, node: &str, tick: u64) -> Option<u64> {
    kept.get(node)?.iter().rev().find(|r| **r <= tick).copied()
}

/// What each node of `service` restores: (node, resume tick). Under `hold`
/// the last snapshot. Under `wait` the one before it, so that the
/// replacement redoes the last release: its samples may have died unread
/// with the process. Then every node in the service goes back far enough
/// to make again the sample in force at its in-service consumers' resume
/// ticks (under LET, to the release that made it).
pub fn choose(
    kept: &KeptTicks,
    g: &Graph,
    sched: &Schedule,
    s: &Scenario,
    service: &str,
) -> Vec<(String, u64)> {
    let nodes: Vec<usize> = (0..g.nodes.len())
        .filter(|&i| g.nodes[i].service == service)
        .collect();
    let mut resume: BTreeMap<usize, Option<u64>> = BTreeMap::new();
    for &i in &nodes {
        let q = kept.get(g.nodes[i].name).filter(|q| !q.is_empty());
        // the outside's node (the MAVLink endpoint) makes no flight sample
        // to redo, and its datagrams cannot be had again: its last snapshot
        let last = s.timing.on_timeout == OnTimeout::Hold || g.nodes[i].outside;
        let pick = match (last, q) {
            (_, None) => None,
            (true, Some(q)) => q.last().copied(),
            (false, Some(q)) => q.iter().rev().nth(1).or(q.last()).copied(),
        };
        resume.insert(i, pick);
    }
    if s.timing.on_timeout == OnTimeout::Wait {
        loop {
            let mut changed = false;
            for e in g.edges() {
                if !(nodes.contains(&e.producer) && nodes.contains(&e.consumer)) {
                    continue;
                }
                let p = &g.nodes[e.producer];
                let Ok(id) = sched.id(p.name) else { continue };
                let c_resume = resume[&e.consumer].unwrap_or(0);
                let need = tick_in_force(sched, id, p.lead_ticks, c_resume);
                // under LET a restarted node writes no first outputs: the
                // sample of tick T is made again by its release T − LET
                let need = if p.under_let {
                    need.saturating_sub(p.lead_ticks)
                } else {
                    need
                };
                if let Some(r) = resume[&e.producer] {
                    if r > need {
                        resume.insert(e.producer, at_or_before(kept, p.name, need));
                        changed = true;
                    }
                }
            }
            if !changed {
                break;
            }
        }
    }
    nodes
        .iter()
        .filter_map(|&i| {
            let name = g.nodes[i].name;
            Some((name.to_string(), resume[&i]?))
        })
        .collect()
}

/// Where one service stands.
#[derive(Clone, Debug)]
enum Phase {
    Running,
    /// Ended; restarted at `at_ns`.
    Down {
        died_ns: u64,
        at_ns: u64,
    },
    /// Restarted; not yet published.
    Joining {
        died_ns: u64,
    },
    Completed,
    GivenUp,
}

struct Svc {
    name: &'static str,
    nodes: Vec<&'static str>,
    /// Each node's last release tick in the flight.
    last_release: Vec<u64>,
    streams: Vec<&'static str>,
    incarnation: u32,
    spawned_ns: u64,
    restarts: VecDeque<u64>,
    phase: Phase,
    stall_killed: bool,
}

/// What the supervision counted, dora-style.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Counts {
    pub failures: u64,
    pub restarts: u64,
    pub stalls_killed: u64,
    pub recoveries: u64,
    pub given_up: u64,
    /// Death → the replacement's first release sent, per restart [ms].
    pub restart_ms: Vec<f64>,
}

/// Why the group must stop.
pub struct GiveUp {
    pub why: String,
    /// The exit status the launcher returns.
    pub code: i32,
}

pub struct Supervisor {
    cfg: SupervisionConfig,
    /// The flight's folder: the services' records.
    out: std::path::PathBuf,
    epoch_ns: u64,
    svcs: Vec<Svc>,
    pub counts: Counts,
    pub events: EventLog,
    last_check_ns: u64,
}

/// A restart the launcher is to make now.
pub struct Restart {
    pub service: &'static str,
    pub incarnation: u32,
}

impl Supervisor {
    pub fn new(
        g: &Graph,
        s: &Scenario,
        (epoch_ns, out): (u64, &std::path::Path),
        events: EventLog,
    ) -> Self {
        let sched = g.schedule(s);
        let last = s.last_tick();
        let svcs = g
            .stop_order(s)
            .into_iter()
            .rev()
            .map(|name| {
                let nodes: Vec<_> = g.nodes.iter().filter(|n| n.service == name).collect();
                Svc {
                    name,
                    last_release: nodes
                        .iter()
                        .map(|n| {
                            sched
                                .id(n.name)
                                .map_or(last, |id| sched.last_release_at_or_before(id, last))
                        })
                        .collect(),
                    streams: nodes.iter().flat_map(|n| n.outputs()).collect(),
                    nodes: nodes.iter().map(|n| n.name).collect(),
                    incarnation: 0,
                    spawned_ns: monotonic_ns(),
                    restarts: VecDeque::new(),
                    phase: Phase::Running,
                    stall_killed: false,
                }
            })
            .collect();
        Self {
            cfg: s.supervision.clone(),
            out: out.to_path_buf(),
            epoch_ns,
            svcs,
            counts: Counts::default(),
            events,
            last_check_ns: monotonic_ns(),
        }
    }

    /// Takes up a flight an earlier supervisor left: the counts, each
    /// service's incarnation, restarts within the window and phase, from
    /// the events it logged; `taken`: the exits it took, a clean one a
    /// service that completed unless it runs again (`running`).
    pub fn adopt(&mut self, logged: &[Value], taken: &[Exit], running: &[String]) {
        let now = monotonic_ns();
        for v in logged {
            let at = v["t_ns"].as_u64().unwrap_or(now);
            let Some(i) =
                (v["service"].as_str()).and_then(|n| self.svcs.iter().position(|s| s.name == n))
            else {
                continue;
            };
            let c = &mut self.counts;
            let svc = &mut self.svcs[i];
            match v["event"].as_str().unwrap_or("") {
                "failure" => {
                    c.failures += 1;
                    // due at once if its restart was not made
                    svc.phase = Phase::Down {
                        died_ns: at,
                        at_ns: now,
                    };
                }
                "restart" => {
                    c.restarts += 1;
                    svc.incarnation = v["incarnation"].as_u64().unwrap_or(0) as u32;
                    svc.restarts.push_back(at);
                    svc.spawned_ns = now;
                    let died_ns = match svc.phase {
                        Phase::Down { died_ns, .. } => died_ns,
                        _ => at,
                    };
                    svc.phase = Phase::Joining { died_ns };
                }
                "rejoined" => {
                    c.recoveries += 1;
                    c.restart_ms.extend(v["restart_ms"].as_f64());
                    svc.phase = Phase::Running;
                }
                "stall" => c.stalls_killed += 1,
                "gave_up" => {
                    c.given_up += 1;
                    svc.phase = Phase::GivenUp;
                }
                _ => {}
            }
        }
        for svc in &mut self.svcs {
            let last = taken.iter().rev().find(|e| e.name == svc.name);
            let ended_clean = last.is_some_and(|e| e.code() == Some(0));
            let runs = running.iter().any(|r| r == svc.name);
            if ended_clean && !runs && matches!(svc.phase, Phase::Running) {
                svc.phase = Phase::Completed;
            }
        }
    }

    /// Every service has completed its flight.
    pub fn all_completed(&self) -> bool {
        self.svcs
            .iter()
            .all(|s| matches!(s.phase, Phase::Completed))
    }

    /// A restart is pending or under way.
    pub fn restarting(&self) -> bool {
        self.svcs
            .iter()
            .any(|s| matches!(s.phase, Phase::Down { .. } | Phase::Joining { .. }))
    }

    fn classify(&self, svc: &Svc, e: &Exit, mon: &Monitor) -> Class {
        if svc.stall_killed {
            return Class::Stall;
        }
        match (e.code(), e.signal()) {
            (Some(0), _) => {
                let done = svc.nodes.iter().zip(&svc.last_release).all(|(n, last)| {
                    mon.beats.get(*n).is_some_and(|b| {
                        b.incarnation == svc.incarnation && b.stats.last_tick >= *last
                    })
                });
                if done {
                    Class::Completed
                } else {
                    Class::EarlyExit
                }
            }
            (Some(c), _) if c == i32::from(EXIT_LET_STOP) => Class::LetStop,
            (Some(_), _) => Class::Error,
            (None, Some(s)) if e.sent == Some(s) => Class::Stopped,
            _ => Class::Signal,
        }
    }

    /// Handles one member's end; an error when the group must stop.
    pub fn on_exit(&mut self, e: &Exit, mon: &Monitor) -> Result<(), GiveUp> {
        let now = monotonic_ns();
        let died = e.reaped_ns.min(now);
        let Some(i) = self.svcs.iter().position(|s| s.name == e.name) else {
            return Ok(());
        };
        let class = self.classify(&self.svcs[i], e, mon);
        let cfg = self.cfg.clone();
        let svc = &mut self.svcs[i];
        svc.stall_killed = false;
        if class == Class::Completed {
            if let Phase::Joining { died_ns } = svc.phase {
                // its replacement came up after the flight's last tick: it
                // rejoined with nothing left to fly
                let ms = now.saturating_sub(died_ns) as f64 / 1e6;
                self.counts.recoveries += 1;
                self.counts.restart_ms.push(ms);
                self.events.emit(
                    "rejoined",
                    json!({
                        "service": svc.name,
                        "incarnation": svc.incarnation,
                        "restart_ms": ms,
                        "died_ns": died_ns,
                        "after_last_tick": true,
                    }),
                );
            }
            self.svcs[i].phase = Phase::Completed;
            return Ok(());
        }
        if class == Class::Stopped {
            return Ok(());
        }
        if class == Class::LetStop {
            return Err(self.let_stop(i, e, now));
        }
        let last_beat = svc
            .nodes
            .iter()
            .filter_map(|n| mon.beats.get(*n))
            .filter(|b| b.incarnation == svc.incarnation)
            .map(|b| b.sent_ns)
            .max();
        self.counts.failures += 1;
        let (name, inc, streams) = (svc.name, svc.incarnation, svc.streams.clone());
        self.events.emit(
            "failure",
            json!({
                "service": name,
                "class": class.label(),
                "pid": e.pid,
                "incarnation": inc,
                "code": e.code(),
                "signal": e.signal(),
                "exit": e.describe(),
                // the last sign of life → detection: an upper bound of the detection latency
                "detection_latency_ms": last_beat.map(|b| died.saturating_sub(b) as f64 / 1e6),
                // reaped by the keeper, before this supervisor saw it if detached
                "reaped_ms_before": now.saturating_sub(died) as f64 / 1e6,
            }),
        );
        for s in &streams {
            self.events
                .emit("stream_missing", json!({"stream": s, "producer": name}));
        }
        let policy = cfg.policy(name);
        let code = if e.code() == Some(2) { 2 } else { 1 };
        if !Self::restarts(policy, class, e) {
            return Err(self.give_up(
                i,
                format!(
                    "service {} at CLOCK_MONOTONIC {now} ns ({}; restart policy {})",
                    e.describe(),
                    class.label(),
                    policy.label()
                ),
                code,
            ));
        }
        let svc = &mut self.svcs[i];
        let window_ns = (cfg.restart_window_s * 1e9) as u64;
        while svc
            .restarts
            .front()
            .is_some_and(|t| now.saturating_sub(*t) > window_ns)
        {
            svc.restarts.pop_front();
        }
        if svc.restarts.len() as u32 >= cfg.max_restarts {
            let n = svc.restarts.len();
            return Err(self.give_up(
                i,
                format!(
                    "service {} ({}), after {n} restarts within {} s (max_restarts {})",
                    e.describe(),
                    class.label(),
                    cfg.restart_window_s,
                    cfg.max_restarts
                ),
                1,
            ));
        }
        let delay_ms = cfg.backoff_ms(svc.restarts.len() as u32 + 1);
        // the back-off counts from the death: one seen late is due sooner
        svc.phase = Phase::Down {
            died_ns: died,
            at_ns: died + delay_ms * 1_000_000,
        };
        let inc = svc.incarnation + 1;
        self.events.emit(
            "restart_scheduled",
            json!({"service": name, "incarnation": inc, "delay_ms": delay_ms}),
        );
        Ok(())
    }

    /// Whether `policy` restarts a service that ended as `class` (`e`): bad
    /// input (exit 2) is never restarted under `on-failure`.
    fn restarts(policy: RestartPolicy, class: Class, e: &Exit) -> bool {
        match (policy, class) {
            (RestartPolicy::Never, _) => false,
            (RestartPolicy::Always, _) => true,
            (RestartPolicy::OnFailure, Class::EarlyExit) => false,
            (RestartPolicy::OnFailure, Class::Error) => e.code() != Some(2),
            (RestartPolicy::OnFailure, _) => true,
        }
    }

    /// The flight's stop by a LET overrun: the final event, with the node,
    /// its release and how late it was from the service's record, then the
    /// group stops and the launcher exits with the service's status.
    fn let_stop(&mut self, i: usize, e: &Exit, now: u64) -> GiveUp {
        use hoverguard_runtime::record::{record_path, Entry, Record};
        let (name, inc) = (self.svcs[i].name, self.svcs[i].incarnation);
        let rec = Record::read(&record_path(&self.out, name, inc));
        let last = rec.ok().and_then(|r| {
            r.entries.into_iter().rev().find_map(|x| match x {
                Entry::LetOverrun { node, tick, by_ns } => Some((node, tick, by_ns)),
                _ => None,
            })
        });
        let (node, release, by_ns) =
            last.map_or((None, None, None), |(n, t, b)| (Some(n), Some(t), Some(b)));
        self.events.emit(
            "let_stop",
            json!({
                "service": name,
                "incarnation": inc,
                "pid": e.pid,
                "code": e.code(),
                "node": node,
                "release": release,
                "by_ns": by_ns,
                "rule": "a node's job ended past its LET's end, and its timing.on_overrun is `stop`",
                "terminal": true,
            }),
        );
        let what = node.map_or("a node".to_string(), |n| {
            format!(
                "node `{n}` (release {}, {} ns late)",
                release.unwrap_or(0),
                by_ns.unwrap_or(0)
            )
        });
        let why = format!(
            "service {} at CLOCK_MONOTONIC {now} ns: a LET overrun of {what} stopped the flight (timing.on_overrun = \"stop\")",
            e.describe()
        );
        self.give_up(i, why, i32::from(EXIT_LET_STOP))
    }

    fn give_up(&mut self, i: usize, why: String, code: i32) -> GiveUp {
        let svc = &mut self.svcs[i];
        svc.phase = Phase::GivenUp;
        self.counts.given_up += 1;
        let name = svc.name;
        self.events.emit(
            "gave_up",
            json!({"service": name, "why": why, "terminal": true}),
        );
        GiveUp { why, code }
    }

    /// Kills every service with a node silent for `stall_ms`; returns them.
    pub fn check_stalls(&mut self, mon: &Monitor, kill: &mut dyn FnMut(&str) -> bool) {
        let now = monotonic_ns();
        let gap = now.saturating_sub(self.last_check_ns);
        self.last_check_ns = now;
        let stall_ns = self.cfg.stall_ms * 1_000_000;
        // the launcher itself was held up: its view of the heartbeats is old
        if gap > stall_ns / 2 || now < self.epoch_ns + stall_ns {
            return;
        }
        for i in 0..self.svcs.len() {
            let svc = &self.svcs[i];
            if !matches!(svc.phase, Phase::Running | Phase::Joining { .. }) || svc.stall_killed {
                continue;
            }
            // a restarted service has its start-up to show a heartbeat
            let since = svc.spawned_ns.max(self.epoch_ns);
            let silent = svc
                .nodes
                .iter()
                .zip(&svc.last_release)
                .find_map(|(n, last)| {
                    let b = mon
                        .beats
                        .get(*n)
                        .filter(|b| b.incarnation == svc.incarnation);
                    if b.is_some_and(|b| b.stats.last_tick >= *last && b.stats.waiting == 0) {
                        return None; // done with its releases
                    }
                    let from = b.map_or(since, |b| b.sent_ns.max(since));
                    let quiet = now.saturating_sub(from);
                    // not even set up yet: twice the threshold
                    let limit = if b.is_none() { 2 * stall_ns } else { stall_ns };
                    (quiet > limit).then_some((*n, quiet))
                });
            if let Some((node, quiet)) = silent {
                let name = svc.name;
                if kill(name) {
                    self.svcs[i].stall_killed = true;
                    self.counts.stalls_killed += 1;
                    self.events.emit(
                        "stall",
                        json!({
                            "service": name,
                            "node": node,
                            "silent_ms": quiet as f64 / 1e6,
                            "stall_ms": self.cfg.stall_ms,
                            "action": "SIGKILL, then restart by policy",
                        }),
                    );
                }
            }
        }
    }

    /// Restarts that are due now.
    pub fn due(&mut self) -> Vec<Restart> {
        let now = monotonic_ns();
        let mut v = Vec::new();
        for svc in &mut self.svcs {
            if let Phase::Down { died_ns, at_ns } = svc.phase {
                if now >= at_ns {
                    svc.incarnation += 1;
                    svc.restarts.push_back(now);
                    svc.spawned_ns = now;
                    svc.phase = Phase::Joining { died_ns };
                    v.push(Restart {
                        service: svc.name,
                        incarnation: svc.incarnation,
                    });
                }
            }
        }
        v
    }

    /// A restart was made: logged with what it restores.
    pub fn restarted(
        &mut self,
        r: &Restart,
        pid: u32,
        restore: &[(String, u64, usize)],
        cleaned: usize,
        (clean_ms, prep_ms): (f64, f64),
    ) {
        self.counts.restarts += 1;
        // the stall clock starts after the launcher's clean-up (once 1.5 s in
        // CI): that time is not the replacement's silence
        if let Some(svc) = self.svcs.iter_mut().find(|s| s.name == r.service) {
            svc.spawned_ns = monotonic_ns();
        }
        let nodes: Vec<Value> = restore
            .iter()
            .map(|(node, tick, bytes)| json!({"node": node, "resume_tick": tick, "bytes": bytes}))
            .collect();
        self.events.emit(
            "restart",
            json!({
                "service": r.service,
                "incarnation": r.incarnation,
                "pid": pid,
                "dead_nodes_cleaned": cleaned,
                // snapshot choice, restore file and spawn; then the dead nodes' clean-up
                "spawn_ms": prep_ms,
                "clean_ms": clean_ms,
                "restore": nodes,
            }),
        );
    }

    /// A restart that could not be made ends the group.
    pub fn restart_failed(&mut self, r: &Restart, why: String) -> GiveUp {
        let i = self
            .svcs
            .iter()
            .position(|s| s.name == r.service)
            .unwrap_or(0);
        self.give_up(i, format!("cannot restart `{}`: {why}", r.service), 1)
    }

    /// Services whose replacement has run a release: they rejoined.
    pub fn check_rejoins(&mut self, mon: &Monitor) {
        for i in 0..self.svcs.len() {
            let svc = &self.svcs[i];
            let Phase::Joining { died_ns } = svc.phase else {
                continue;
            };
            let beats: Vec<_> = svc
                .nodes
                .iter()
                .filter_map(|n| mon.beats.get(*n))
                .filter(|b| b.incarnation == svc.incarnation && b.stats.jobs >= 1)
                .collect();
            if beats.len() < svc.nodes.len() {
                continue;
            }
            // death → the first sample it published again (or its first beat)
            let first = mon
                .first_sample(&svc.streams, svc.incarnation)
                .or_else(|| beats.iter().map(|b| b.sent_ns).min())
                .unwrap_or(died_ns);
            let ms = first.saturating_sub(died_ns) as f64 / 1e6;
            let (name, inc, streams) = (svc.name, svc.incarnation, svc.streams.clone());
            let ticks: Vec<Value> = beats
                .iter()
                .map(|b| json!({"node": b.stats.name_str(), "tick": b.stats.last_tick}))
                .collect();
            self.svcs[i].phase = Phase::Running;
            self.counts.recoveries += 1;
            self.counts.restart_ms.push(ms);
            self.events.emit(
                "rejoined",
                json!({
                    "service": name,
                    "incarnation": inc,
                    "restart_ms": ms,
                    // CLOCK_MONOTONIC: the death as detected, the first sample's publish_ns
                    "died_ns": died_ns,
                    "first_sample_ns": first,
                    "at": ticks,
                    "terminal": true,
                }),
            );
            for s in &streams {
                self.events
                    .emit("stream_recovered", json!({"stream": s, "producer": name}));
            }
        }
    }

    /// The group is stopping: every restart still open gets its terminal event.
    pub fn close(&mut self, why: &str) {
        for i in 0..self.svcs.len() {
            if matches!(
                self.svcs[i].phase,
                Phase::Down { .. } | Phase::Joining { .. }
            ) {
                let _ = self.give_up(i, format!("the group stopped: {why}"), 1);
            }
        }
    }
}

/// Cleans what the dead nodes of `service` left, so its port slots are free.
pub fn clean_dead(space: &hoverguard_runtime::space::RunSpace, service: &str) -> usize {
    group::remove_dead_nodes_named(space.config(), &format!("hoverguard.{service}."))
}

#[cfg(test)]
mod tests {
    use super::*;
    use hoverguard_services::flight::graph_of;
    use std::os::unix::process::ExitStatusExt;

    fn supervisor(dir: &std::path::Path) -> Supervisor {
        let s = Scenario::load("bebop-hover").unwrap();
        let clock = FlightClock {
            epoch_ns: 0,
            scale: 1,
        };
        let events = EventLog::create(&dir.join("events.jsonl"), clock).unwrap();
        Supervisor::new(&graph_of(&s), &s, (0, dir), events)
    }

    fn exit(name: &str, raw: i32) -> Exit {
        Exit {
            name: name.into(),
            pid: 7,
            status: std::process::ExitStatus::from_raw(raw),
            sent: None,
            reaped_ns: 1,
        }
    }

    /// Under `wait` the inner loop redoes its last release; the outer loop
    /// goes back to the release that made the v_ref in force there: its own
    /// release under synchronous semantics, one LET earlier under LET.
    #[test]
    fn under_wait_a_restart_goes_back_to_the_release_that_made_each_sample_in_force() {
        let kept: KeptTicks = [
            ("outer".to_string(), vec![140, 145, 150]),
            ("inner".to_string(), vec![148, 149, 150]),
        ]
        .into_iter()
        .collect();
        let wait = Scenario::load("paper-sim").unwrap();
        for (sets, outer) in [
            (vec![], 145),
            (vec!["timing.semantics=let".to_string()], 140),
        ] {
            let s = wait.clone().with_sets(&sets).unwrap();
            let g = graph_of(&s);
            let got = choose(&kept, &g, &g.schedule(&s), &s, "ftc_control");
            let want = vec![("outer".to_string(), outer), ("inner".to_string(), 149)];
            assert_eq!(got, want, "{sets:?}");
        }
    }

    #[test]
    fn an_adopting_supervisor_takes_up_counts_incarnations_and_phases_from_the_events() {
        let dir = tempfile::tempdir().unwrap();
        let mut sup = supervisor(dir.path());
        let ev = |v: Value| v;
        let logged = [
            ev(json!({"event": "failure", "service": "ftc_control", "t_ns": 10})),
            ev(json!({"event": "restart", "service": "ftc_control", "incarnation": 1, "t_ns": 20})),
            ev(json!({"event": "rejoined", "service": "ftc_control", "restart_ms": 80.5})),
            // its restart not yet made when the supervisor left
            ev(json!({"event": "failure", "service": "sensors", "t_ns": 30})),
            ev(json!({"event": "alarm", "tick": 5})),
        ];
        // the plant ended cleanly and is not running again
        let running =
            ["ftc_control", "sensors", "slam_bridge", "fault_detection"].map(String::from);
        sup.adopt(&logged, &[exit("plant", 0)], &running);
        let c = &sup.counts;
        assert_eq!((c.failures, c.restarts, c.recoveries), (2, 1, 1));
        assert_eq!(c.restart_ms, [80.5]);
        let svc = |n: &str| sup.svcs.iter().find(|s| s.name == n).unwrap();
        assert_eq!(svc("ftc_control").incarnation, 1);
        assert_eq!(svc("ftc_control").restarts.len(), 1);
        assert!(matches!(svc("ftc_control").phase, Phase::Running));
        assert!(matches!(
            svc("sensors").phase,
            Phase::Down { died_ns: 30, .. }
        ));
        assert!(matches!(svc("plant").phase, Phase::Completed));
        assert!(matches!(svc("slam_bridge").phase, Phase::Running));
        assert!(sup.restarting());
        // the restart left undone is due at once
        assert_eq!(
            sup.due().iter().map(|r| r.service).collect::<Vec<_>>(),
            ["sensors"]
        );
    }
}
