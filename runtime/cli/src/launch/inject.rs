//! Process and CPU faults of a scenario (`kill`, `stall`, `exit`, `hang`,
//! `cpu_hog`), injected by the launcher at their flight times. Sensor and
//! transport faults are the services' own (`services::faults`,
//! `services::link`); the launcher only names their windows. Each injection
//! and each end is an event.

use super::supervise::EventLog;
use hoverguard_runtime::group::Signal;
use hoverguard_runtime::keeper::KeeperClient;
use hoverguard_runtime::record::{record_path, Entry, RecordWriter, LAUNCHER};
use hoverguard_runtime::rt;
use hoverguard_runtime::signals::{self, Injected};
use hoverguard_services::faults::{CpuFault, FaultSpec, ProcessFault, Target};
use hoverguard_services::scenario::Scenario;
use serde_json::json;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

/// A stall's end due this soon after a poll is waited for in it [s].
const SHORT_S: f64 = 0.010;

#[derive(Debug)]
enum What {
    Kill(String),
    Stop(String),
    Cont(String),
    Exit(String, i32),
    Hang(String),
    HogStart {
        cpu: usize,
        priority: Option<i32>,
    },
    HogEnd,
    /// A sensor or transport fault's window opens (true) or closes: the
    /// services inject it; the launcher only names it in the event log.
    Window(bool, &'static str, String),
}

#[derive(Debug)]
struct Action {
    t_s: f64,
    /// The fault's index in the scenario's list.
    fault: usize,
    what: What,
}

/// The name of an injected hog's thread, by which a trace leaves it out
/// of the flight's own threads.
pub const HOG_THREAD: &str = "cpu-hog";

struct Hog {
    fault: usize,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<()>,
}

/// The launcher's schedule of process and CPU faults.
pub struct Injector {
    actions: VecDeque<Action>,
    hogs: Vec<Hog>,
    /// Services stopped by a `stall`, with the pid that was stopped.
    stopped: Vec<(String, u32)>,
    /// The flight's record of what this launcher injected
    /// (`records/launcher.<pid>`), and the tick's length [s].
    record: Option<(RecordWriter, f64)>,
}

impl Drop for Injector {
    fn drop(&mut self) {
        if let Some((w, _)) = self.record.take() {
            if let Err(e) = w.finish() {
                eprintln!("warning: the launcher's record: {e}");
            }
        }
    }
}

impl Injector {
    /// `control_cpu`: where a `cpu_hog` without a `cpu` competes.
    pub fn new(s: &Scenario, control_cpu: usize) -> Self {
        let mut actions = Vec::new();
        for (i, f) in s.faults.iter().enumerate() {
            let svc = || f.target.name().to_string();
            let mut at = |t_s: f64, what: What| {
                actions.push(Action {
                    t_s,
                    fault: i,
                    what,
                })
            };
            match (&f.target, &f.spec) {
                (Target::Service(_), FaultSpec::Process(p)) => match *p {
                    ProcessFault::Kill { at: t } => at(t, What::Kill(svc())),
                    ProcessFault::Stall { start, end } => {
                        at(start, What::Stop(svc()));
                        at(end, What::Cont(svc()));
                    }
                    ProcessFault::Exit { at: t, code } => at(t, What::Exit(svc(), code)),
                    ProcessFault::Hang { at: t } => at(t, What::Hang(svc())),
                    // the service slows its own jobs (`process::runner`)
                    ProcessFault::JobDelay { .. } => {}
                },
                (
                    Target::Cpu,
                    FaultSpec::Cpu(CpuFault::CpuHog {
                        start,
                        end,
                        cpu,
                        priority,
                    }),
                ) => {
                    at(
                        *start,
                        What::HogStart {
                            cpu: cpu.unwrap_or(control_cpu),
                            priority: *priority,
                        },
                    );
                    at(*end, What::HogEnd);
                }
                (t, spec) if t.is_sensor() || spec.is_transport() => {
                    for [a, b] in spec.intervals() {
                        at(a, What::Window(true, spec.kind(), t.name().to_string()));
                        at(b, What::Window(false, spec.kind(), t.name().to_string()));
                    }
                }
                _ => {}
            }
        }
        // stable: a stall's end before a later start at the same time
        actions.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        Self {
            actions: actions.into(),
            hogs: Vec::new(),
            stopped: Vec::new(),
            record: None,
        }
    }

    /// Tells the flight's record in `out` each process and CPU fault as it
    /// is injected, at the flight's tick then (`tick_s` long); none when
    /// the scenario has none.
    pub fn recording(mut self, out: &std::path::Path, tick_s: f64) -> Self {
        if self
            .actions
            .iter()
            .all(|a| matches!(a.what, What::Window(..)))
        {
            return self;
        }
        let path = record_path(out, LAUNCHER, std::process::id());
        match RecordWriter::create(&path, LAUNCHER, std::process::id()) {
            Ok(w) => self.record = Some((w, tick_s)),
            Err(e) => eprintln!("warning: the launcher records no faults: {e}"),
        }
        self
    }

    /// The record's entry of an action done at flight time `flight_s`.
    fn record(&self, what: &What, flight_s: f64) {
        let Some((w, tick_s)) = &self.record else {
            return;
        };
        let (kind, node) = match what {
            What::Kill(n) => ("kill", n.as_str()),
            What::Stop(n) => ("stall", n.as_str()),
            What::Cont(n) => ("stall_end", n.as_str()),
            What::Exit(n, _) => ("exit", n.as_str()),
            What::Hang(n) => ("hang", n.as_str()),
            What::HogStart { .. } => ("cpu_hog", "cpu"),
            What::HogEnd => ("cpu_hog_end", "cpu"),
            What::Window(..) => return,
        };
        w.put_now(&Entry::Fault {
            node: node.to_string(),
            kind: kind.to_string(),
            tick: (flight_s.max(0.0) / tick_s) as u64,
        });
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Injects what is due at flight time `flight_s`. A stall lasts as long
    /// as its window, from the SIGSTOP as sent (a poll round, 5 ms or more,
    /// may delay it); an end due within [`SHORT_S`] is waited for here, so
    /// that a stall of a few milliseconds is one.
    pub fn poll(&mut self, flight_s: f64, group: &mut KeeperClient, ev: &mut EventLog) {
        let entered = std::time::Instant::now();
        let now = || flight_s + entered.elapsed().as_secs_f64();
        while let Some(next) = self.actions.front() {
            let wait = next.t_s - now();
            if wait > 0.0 {
                if !(matches!(next.what, What::Cont(_)) && wait < SHORT_S) {
                    break;
                }
                std::thread::sleep(std::time::Duration::from_secs_f64(wait));
            }
            let Some(a) = self.actions.pop_front() else {
                break;
            };
            if self.act(&a, group, ev) {
                self.record(&a.what, now());
            }
            // timed from the SIGSTOP as sent and logged
            if matches!(a.what, What::Stop(_)) {
                self.retime_end(a.fault, a.t_s, now());
            }
        }
    }

    /// Does action `a` and logs it: whether it was done.
    fn act(&mut self, a: &Action, group: &mut KeeperClient, ev: &mut EventLog) -> bool {
        let fault = a.fault;
        let mut note = |kind: &str, name: &str, target: &str, ok: Result<(), String>| {
            let mut v = json!({"fault": fault, "kind": name, "target": target});
            let done = ok.is_ok();
            if let Err(e) = ok {
                v["not_done"] = e.into();
            }
            ev.emit(kind, v);
            done
        };
        match &a.what {
            What::Kill(n) => {
                let r = running_pid(group, n).map(|_| {
                    group.signal_from_outside(n, Signal::KILL);
                });
                note("fault_injected", "kill", n, r)
            }
            What::Stop(n) => {
                let r = running_pid(group, n).map(|pid| {
                    group.signal_from_outside(n, Signal::STOP);
                    self.stopped.push((n.clone(), pid));
                });
                note("fault_injected", "stall", n, r)
            }
            What::Cont(n) => {
                let r = self.resume(n, group);
                note("fault_cleared", "stall", n, r)
            }
            What::Exit(n, code) => {
                let r = running_pid(group, n).and_then(|pid| {
                    signals::inject(pid, Injected::Exit(*code)).map_err(|e| e.to_string())
                });
                note("fault_injected", "exit", n, r)
            }
            What::Hang(n) => {
                let r = running_pid(group, n).and_then(|pid| {
                    signals::inject(pid, Injected::Hang).map_err(|e| e.to_string())
                });
                note("fault_injected", "hang", n, r)
            }
            What::HogStart { cpu, priority } => {
                let mut v = json!({"fault": fault, "kind": "cpu_hog", "target": format!("cpu {cpu}"),
                    "priority": priority});
                let done = match self.start_hog(fault, *cpu, *priority) {
                    Ok(None) => true,
                    Ok(Some(refused)) => {
                        v["refused"] = refused.into();
                        false
                    }
                    Err(e) => {
                        v["not_done"] = e.into();
                        false
                    }
                };
                ev.emit("fault_injected", v);
                done
            }
            What::HogEnd => {
                let r = self.end_hog(fault);
                note("fault_cleared", "cpu_hog", "cpu", r)
            }
            What::Window(open, kind, target) => note(
                if *open {
                    "fault_injected"
                } else {
                    "fault_cleared"
                },
                kind,
                target,
                Ok(()),
            ),
        }
    }

    /// The end of the stall of fault `fault`, due `t_s` but begun at
    /// `begun_s`, moved by as much.
    fn retime_end(&mut self, fault: usize, t_s: f64, begun_s: f64) {
        let mut v: Vec<Action> = std::mem::take(&mut self.actions).into();
        if let Some(c) = v
            .iter_mut()
            .find(|x| x.fault == fault && matches!(x.what, What::Cont(_)))
        {
            c.t_s += (begun_s - t_s).max(0.0);
        }
        v.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        self.actions = v.into();
    }

    /// A supervisor that adopts a flight at `flight_s`: what was due while
    /// none was attached is not injected late. What an earlier supervisor
    /// logged (`logged`, events.jsonl) stays as it is; a window is named
    /// late, a process or CPU fault is logged as skipped.
    pub fn skip_past(&mut self, flight_s: f64, logged: &[serde_json::Value], ev: &mut EventLog) {
        let done = |kind: &str, fault: usize| {
            logged.iter().any(|v| {
                v["event"].as_str() == Some(kind) && v["fault"].as_u64() == Some(fault as u64)
            })
        };
        while self.actions.front().is_some_and(|a| a.t_s <= flight_s) {
            let Some(a) = self.actions.pop_front() else {
                break;
            };
            let opens = !matches!(
                a.what,
                What::Cont(_) | What::HogEnd | What::Window(false, ..)
            );
            let kind = if opens {
                "fault_injected"
            } else {
                "fault_cleared"
            };
            if done(kind, a.fault) {
                continue;
            }
            match &a.what {
                What::Window(_, name, target) => ev.emit(
                    kind,
                    json!({"fault": a.fault, "kind": name, "target": target, "due_s": a.t_s,
                           "named_late": "due while no supervisor was attached"}),
                ),
                w => ev.emit(
                    "fault_skipped",
                    json!({"fault": a.fault, "action": format!("{w:?}"), "due_s": a.t_s,
                           "why": "due while no supervisor was attached"}),
                ),
            }
        }
    }

    /// SIGCONT to the pid a stall stopped, if it is still that service's
    /// process (the stall detector may have replaced it meanwhile).
    fn resume(&mut self, n: &str, group: &mut KeeperClient) -> Result<(), String> {
        let Some(i) = self.stopped.iter().position(|(s, _)| s == n) else {
            return Err(format!("`{n}` was not stopped"));
        };
        let (_, pid) = self.stopped.remove(i);
        if group.pid_of(n) == Some(pid) {
            group.signal_from_outside(n, Signal::CONT);
            Ok(())
        } else {
            Err(format!(
                "pid {pid} of `{n}` is gone (replaced after a stall)"
            ))
        }
    }

    /// Starts a busy thread ([`HOG_THREAD`]) on `cpu`. Ok(None) when it runs as asked,
    /// Ok(Some(why)) when it runs under SCHED_OTHER because the FIFO priority
    /// was refused (a normal user without RLIMIT_RTPRIO).
    fn start_hog(
        &mut self,
        fault: usize,
        cpu: usize,
        priority: Option<i32>,
    ) -> Result<Option<String>, String> {
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = stop.clone();
        let (tx, rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name(HOG_THREAD.into())
            .spawn(move || {
                let placed = rt::pin(cpu).map_err(|e| e.to_string()).map(|()| {
                    priority.and_then(|p| {
                        rt::set_fifo(p)
                            .err()
                            .map(|e| format!("SCHED_FIFO {p} refused ({e}); SCHED_OTHER"))
                    })
                });
                let ok = placed.is_ok();
                let _ = tx.send(placed);
                // a competing load: spin until told to stop
                while ok && !s2.load(Ordering::Relaxed) {
                    std::hint::spin_loop();
                }
                rt::set_other();
            })
            .map_err(|e| e.to_string())?;
        let placed = rx
            .recv()
            .unwrap_or_else(|_| Err("the hog thread died".into()));
        self.hogs.push(Hog {
            fault,
            stop,
            thread,
        });
        placed
    }

    fn end_hog(&mut self, fault: usize) -> Result<(), String> {
        let Some(i) = self.hogs.iter().position(|h| h.fault == fault) else {
            return Err("no hog of this fault runs".into());
        };
        let h = self.hogs.remove(i);
        h.stop.store(true, Ordering::Relaxed);
        h.thread
            .join()
            .map_err(|_| "the hog thread panicked".to_string())
    }

    /// Ends every fault still in force: hogs stop, stopped services resume
    /// (so that they can be stopped in order and leave nothing behind).
    pub fn finish(&mut self, group: &mut KeeperClient) {
        for h in self.hogs.drain(..) {
            h.stop.store(true, Ordering::Relaxed);
            let _ = h.thread.join();
        }
        for (n, pid) in std::mem::take(&mut self.stopped) {
            if group.pid_of(&n) == Some(pid) {
                group.signal_from_outside(&n, Signal::CONT);
            }
        }
    }
}

/// The pid of the running service `n`, or why there is none.
fn running_pid(group: &mut KeeperClient, n: &str) -> Result<u32, String> {
    group.pid_of(n).ok_or(format!("`{n}` is not running"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use hoverguard_services::faults::Fault;

    /// The recipe for a fault kind, its launcher step (see
    /// `services/tests/fault_kinds.rs`): every kind of the library's
    /// examples has its actions, at its times.
    #[test]
    fn the_launcher_acts_on_every_process_and_cpu_kind_and_names_the_others() {
        #[derive(serde::Deserialize)]
        struct List {
            faults: Vec<Fault>,
        }
        let l: List =
            toml::from_str(include_str!("../../../../services/tests/fault_kinds.toml")).unwrap();
        for f in l.faults {
            let k = f.spec.kind();
            let mut s = Scenario::load("paper-sim").unwrap();
            s.faults = vec![f.clone()];
            let got: Vec<(f64, String)> = Injector::new(&s, 1)
                .actions
                .iter()
                .map(|a| (a.t_s, format!("{:?}", a.what)))
                .collect();
            let svc = f.target.name();
            let want: Vec<(f64, String)> = match &f.spec {
                FaultSpec::Process(ProcessFault::Kill { at }) => {
                    vec![(*at, format!("Kill({svc:?})"))]
                }
                FaultSpec::Process(ProcessFault::Hang { at }) => {
                    vec![(*at, format!("Hang({svc:?})"))]
                }
                FaultSpec::Process(ProcessFault::Exit { at, code }) => {
                    vec![(*at, format!("Exit({svc:?}, {code})"))]
                }
                FaultSpec::Process(ProcessFault::JobDelay { .. }) => vec![],
                FaultSpec::Process(ProcessFault::Stall { start, end }) => vec![
                    (*start, format!("Stop({svc:?})")),
                    (*end, format!("Cont({svc:?})")),
                ],
                FaultSpec::Cpu(CpuFault::CpuHog {
                    start,
                    end,
                    priority,
                    ..
                }) => vec![
                    (
                        *start,
                        format!("HogStart {{ cpu: 1, priority: {priority:?} }}"),
                    ),
                    (*end, "HogEnd".to_string()),
                ],
                FaultSpec::Sensor(_) | FaultSpec::Transport(_) => vec![
                    (1.0, format!("Window(true, {k:?}, {svc:?})")),
                    (2.0, format!("Window(false, {k:?}, {svc:?})")),
                ],
            };
            assert_eq!(got, want, "`{k}`");
        }
    }

    #[test]
    fn an_adopting_supervisor_skips_what_fell_due_while_none_was_attached() {
        #[derive(serde::Deserialize)]
        struct List {
            faults: Vec<Fault>,
        }
        let l: List = toml::from_str(
            r#"
[[faults]]
target = "ftc_control"
kind = "kill"
at = 2.0

[[faults]]
target = "plant"
kind = "kill"
at = 4.0

[[faults]]
target = "sensors"
kind = "kill"
at = 9.0
"#,
        )
        .unwrap();
        let mut s = Scenario::load("bebop-hover").unwrap();
        s.faults = l.faults;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        let clock = hoverguard_runtime::events::FlightClock {
            epoch_ns: 0,
            scale: 1,
        };
        let mut ev = EventLog::create(&path, clock).unwrap();
        let mut inj = Injector::new(&s, 0);
        // the earlier supervisor injected the first; the second fell due detached
        let logged = [json!({"event": "fault_injected", "fault": 0, "kind": "kill"})];
        inj.skip_past(5.0, &logged, &mut ev);
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 1, "{text}");
        assert_eq!(
            (lines[0]["event"].as_str(), lines[0]["fault"].as_u64()),
            (Some("fault_skipped"), Some(1))
        );
        // the one still ahead stays to be injected
        assert_eq!(inj.actions.len(), 1);
        assert_eq!(inj.actions[0].t_s, 9.0);
    }
}
