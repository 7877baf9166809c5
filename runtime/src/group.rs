//! A supervised group of service processes.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
/// The signals a group's members are sent (and `rustix`'s own type).
pub use rustix::process::Signal;
use rustix::process::{kill_process, set_parent_process_death_signal, Pid};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum GroupError {
    #[error(
        "service `{name}`: no executable at {path} (build the workspace: cargo build --release)"
    )]
    Missing { name: String, path: String },
    #[error("service `{name}`: cannot start {path}")]
    Spawn {
        name: String,
        path: String,
        source: std::io::Error,
    },
    #[error("service `{name}`: cannot open its log {path}")]
    Log {
        name: String,
        path: String,
        source: std::io::Error,
    },
}

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct ChildSpec {
    pub name: String,
    pub program: PathBuf,
    pub args: Vec<String>,
    /// stdout and stderr go here.
    pub log: PathBuf,
    /// Append to the log (a restarted member) instead of truncating it.
    pub append: bool,
}

struct Member {
    name: String,
    child: Child,
    status: Option<ExitStatus>,
    /// The last signal the group itself sent (SIGTERM to stop, SIGKILL after the grace).
    sent: Option<i32>,
}

impl Member {
    /// Its end: kept, and reported with the signal the group last sent it.
    fn ended(&mut self, st: ExitStatus) -> Exit {
        self.status = Some(st);
        Exit {
            name: self.name.clone(),
            pid: self.child.id(),
            status: st,
            sent: self.sent,
            reaped_ns: crate::clock::monotonic_ns(),
        }
    }
}

/// A member's exit status when a node's LET overrun stopped the flight by
/// its own rule (`timing.on_overrun.<node> = "stop"`): the launcher
/// restarts nothing, logs `let_stop` and exits with it.
pub const EXIT_LET_STOP: u8 = 3;

/// How a member ended.
#[derive(Clone, Debug)]
pub struct Exit {
    pub name: String,
    pub pid: u32,
    pub status: ExitStatus,
    /// The signal the group sent this member before it ended, if any: a death
    /// by that signal is the group's own shutdown, not a failure of the member.
    pub sent: Option<i32>,
    /// When the group reaped it (CLOCK_MONOTONIC): its death as seen
    /// first, also while no supervisor was attached.
    pub reaped_ns: u64,
}

impl Exit {
    pub fn describe(&self) -> String {
        match (self.status.code(), self.status.signal()) {
            (Some(c), _) => format!("`{}` (pid {}) exited with status {c}", self.name, self.pid),
            (None, Some(s)) if self.sent == Some(s) => {
                format!(
                    "`{}` (pid {}) was stopped by the launcher's {}",
                    self.name,
                    self.pid,
                    signal_name(s)
                )
            }
            (None, Some(s)) => format!(
                "`{}` (pid {}) was killed by signal {s} ({})",
                self.name,
                self.pid,
                signal_name(s)
            ),
            _ => format!("`{}` (pid {}) ended: {}", self.name, self.pid, self.status),
        }
    }
    pub fn ok(&self) -> bool {
        self.status.success()
    }
    /// The signal that ended the member, if one did.
    pub fn signal(&self) -> Option<i32> {
        self.status.signal()
    }
    pub fn code(&self) -> Option<i32> {
        self.status.code()
    }
}

pub fn signal_name(s: i32) -> &'static str {
    match Signal::from_named_raw(s) {
        Some(Signal::KILL) => "SIGKILL",
        Some(Signal::TERM) => "SIGTERM",
        Some(Signal::INT) => "SIGINT",
        Some(Signal::SEGV) => "SIGSEGV",
        Some(Signal::ABORT) => "SIGABRT",
        Some(Signal::BUS) => "SIGBUS",
        Some(Signal::FPE) => "SIGFPE",
        _ => "signal",
    }
}

/// Sends `sig` to process `pid`; a pid that is gone (or 0) is no error of
/// the caller's, as its exit is seen by its parent.
pub fn kill(pid: u32, sig: Signal) {
    if let Some(p) = Pid::from_raw(pid as i32) {
        let _ = kill_process(p, sig);
    }
}

/// Whether `pid` is a live process (not gone, not a zombie), from /proc/<pid>/stat.
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            s.rfind(')')
                .and_then(|i| s.get(i + 2..i + 3))
                .map(|st| st != "Z")
        })
        .unwrap_or(false)
}

/// (pid, name, state) of the processes whose parent is `ppid`, from
/// /proc/*/stat: a group as a test or a bench sees it from outside.
pub fn children_of(ppid: u32) -> Vec<(u32, String, char)> {
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        let (Some(a), Some(b)) = (stat.find('('), stat.rfind(')')) else {
            continue;
        };
        let name = stat.get(a + 1..b).unwrap_or("").to_string();
        let rest: Vec<&str> = stat.get(b + 2..).unwrap_or("").split(' ').collect();
        let state = rest.first().and_then(|s| s.chars().next()).unwrap_or('?');
        if rest.get(1).and_then(|p| p.parse::<u32>().ok()) == Some(ppid) {
            v.push((pid, name, state));
        }
    }
    v
}

/// Why a pid is not the process a supervisor was told.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum NotIdentified {
    #[error("pid {0} is no process")]
    NoProcess(u32),
    #[error("pid {pid}: {source}")]
    Pidfd {
        pid: u32,
        #[source]
        source: rustix::io::Errno,
    },
    #[error("pid {pid} is not a child of {parent} (parent {ppid:?})")]
    NotAChild {
        pid: u32,
        parent: u32,
        ppid: Option<u32>,
    },
    #[error("pid {pid}'s command line has no `{arg}`")]
    NoArgument { pid: u32, arg: String },
    #[error("pid {0} ended while it was checked")]
    Ended(u32),
}

/// Checks that `pid` is the process a supervisor was told: a live child of
/// `parent` whose command line holds each of `args` as one argument. Held
/// by a pidfd across the check, so a pid reused meanwhile cannot pass.
pub fn identify(pid: u32, parent: u32, args: &[&str]) -> Result<(), NotIdentified> {
    use rustix::process::{pidfd_open, PidfdFlags};
    let p = Pid::from_raw(pid as i32).ok_or(NotIdentified::NoProcess(pid))?;
    let fd = pidfd_open(p, PidfdFlags::empty())
        .map_err(|source| NotIdentified::Pidfd { pid, source })?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let ppid = stat
        .rfind(')')
        .and_then(|b| stat.get(b + 2..))
        .and_then(|rest| rest.split(' ').nth(1))
        .and_then(|p| p.parse::<u32>().ok());
    if ppid != Some(parent) {
        return Err(NotIdentified::NotAChild { pid, parent, ppid });
    }
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let argv: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
    for a in args {
        if !argv
            .iter()
            .any(|x| *x == a.as_bytes() || x.ends_with(format!("/{a}").as_bytes()))
        {
            return Err(NotIdentified::NoArgument {
                pid,
                arg: a.to_string(),
            });
        }
    }
    // a pidfd turns readable when its process ends: still the same one
    let mut fds = [rustix::event::PollFd::new(
        &fd,
        rustix::event::PollFlags::IN,
    )];
    let zero = rustix::event::Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    match rustix::event::poll(&mut fds, Some(&zero)) {
        Ok(0) => Ok(()),
        _ => Err(NotIdentified::Ended(pid)),
    }
}

/// The keeper of launcher `launcher` (its one live `runtime` child), whose
/// children are the flight's services.
pub fn keeper_of(launcher: u32) -> Option<u32> {
    children_of(launcher)
        .into_iter()
        .find(|(_, n, state)| n == "runtime" && *state != 'Z')
        .map(|(pid, _, _)| pid)
}

/// The services of launcher `launcher`, through its keeper.
pub fn services_of(launcher: u32) -> Vec<(u32, String, char)> {
    keeper_of(launcher).map(children_of).unwrap_or_default()
}

pub struct ProcessGroup {
    members: Vec<Member>,
    /// The iceoryx2 config of the group's run, to clean what its dead nodes left.
    config: Config,
}

impl ProcessGroup {
    /// Starts every child in its own process group (so that a terminal's
    /// Ctrl-C reaches only the launcher, which stops them in order), with
    /// SIGTERM as its parent-death signal (so that none outlives a killed launcher).
    pub fn spawn(specs: Vec<ChildSpec>, config: &Config) -> Result<Self, GroupError> {
        let mut g = ProcessGroup {
            members: Vec::new(),
            config: config.clone(),
        };
        for s in specs {
            if let Err(e) = g.start(s) {
                g.kill_all();
                return Err(e);
            }
        }
        Ok(g)
    }

    /// Starts a member again under `s.name` once its last process has ended.
    pub fn respawn(&mut self, s: ChildSpec) -> Result<u32, GroupError> {
        if let Some(i) = self
            .members
            .iter()
            .position(|m| m.name == s.name && m.status.is_some())
        {
            self.members.remove(i);
        }
        self.start(s)?;
        Ok(self.members.last().map_or(0, |m| m.child.id()))
    }

    fn start(&mut self, s: ChildSpec) -> Result<(), GroupError> {
        {
            if !s.program.is_file() {
                return Err(GroupError::Missing {
                    name: s.name,
                    path: s.program.display().to_string(),
                });
            }
            let log = std::fs::OpenOptions::new()
                .create(true)
                .write(true)
                .append(s.append)
                .truncate(!s.append)
                .open(&s.log)
                .map_err(|source| GroupError::Log {
                    name: s.name.clone(),
                    path: s.log.display().to_string(),
                    source,
                })?;
            let log2 = log.try_clone().map_err(|source| GroupError::Log {
                name: s.name.clone(),
                path: s.log.display().to_string(),
                source,
            })?;
            let mut cmd = Command::new(&s.program);
            cmd.args(&s.args)
                .stdin(Stdio::null())
                .stdout(log)
                .stderr(log2)
                .process_group(0);
            // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
            unsafe {
                cmd.pre_exec(|| {
                    let _ = set_parent_process_death_signal(Some(Signal::TERM));
                    Ok(())
                });
            }
            match cmd.spawn() {
                Ok(child) => self.members.push(Member {
                    name: s.name,
                    child,
                    status: None,
                    sent: None,
                }),
                Err(source) => {
                    return Err(GroupError::Spawn {
                        name: s.name,
                        path: s.program.display().to_string(),
                        source,
                    });
                }
            }
        }
        Ok(())
    }

    /// The pid of the running member `name`.
    pub fn pid_of(&self, name: &str) -> Option<u32> {
        self.members
            .iter()
            .find(|m| m.name == name && m.status.is_none())
            .map(|m| m.child.id())
    }

    /// Sends `sig` to the running member `name` (SIGKILL of a stalled one);
    /// its exit then reports the signal as the group's own.
    pub fn signal(&mut self, name: &str, sig: Signal) -> bool {
        let Some(m) = self
            .members
            .iter_mut()
            .find(|m| m.name == name && m.status.is_none())
        else {
            return false;
        };
        // a pid we spawned and have not reaped
        kill(m.child.id(), sig);
        m.sent = Some(sig.as_raw());
        true
    }

    /// Sends `sig` to the running member `name` as an outside fault would
    /// (a fault-injection harness): its exit is not the group's own doing.
    pub fn signal_from_outside(&mut self, name: &str, sig: Signal) -> bool {
        let Some(pid) = self.pid_of(name) else {
            return false;
        };
        kill(pid, sig);
        true
    }

    pub fn pids(&self) -> Vec<(String, u32)> {
        self.members
            .iter()
            .map(|m| (m.name.clone(), m.child.id()))
            .collect()
    }

    /// Members that ended since the last call.
    pub fn poll(&mut self) -> Vec<Exit> {
        let mut out = Vec::new();
        for m in &mut self.members {
            if m.status.is_none() {
                if let Ok(Some(st)) = m.child.try_wait() {
                    out.push(m.ended(st));
                }
            }
        }
        out
    }

    pub fn running(&self) -> usize {
        self.members.iter().filter(|m| m.status.is_none()).count()
    }

    /// Waits up to `timeout` for every member to end by itself.
    pub fn wait_all(&mut self, timeout: Duration) -> Vec<Exit> {
        let t0 = Instant::now();
        let mut out = Vec::new();
        while self.running() > 0 && t0.elapsed() < timeout {
            out.extend(self.poll());
            std::thread::sleep(Duration::from_millis(2));
        }
        out.extend(self.poll());
        out
    }

    /// Sends SIGTERM to the members in `order` (then any others), waiting up to
    /// `grace` for each; whatever is still alive then gets SIGKILL.
    pub fn stop_in_order(&mut self, order: &[&str], grace: Duration) -> Vec<Exit> {
        let mut out = self.poll();
        let mut idx: Vec<usize> = order
            .iter()
            .filter_map(|n| self.members.iter().position(|m| m.name == *n))
            .collect();
        for i in 0..self.members.len() {
            if !idx.contains(&i) {
                idx.push(i);
            }
        }
        for i in idx {
            if self.members[i].status.is_some() {
                continue;
            }
            let pid = self.members[i].child.id();
            kill(pid, Signal::TERM);
            self.members[i].sent = Some(Signal::TERM.as_raw());
            let t0 = Instant::now();
            while t0.elapsed() < grace {
                if let Ok(Some(st)) = self.members[i].child.try_wait() {
                    out.push(self.members[i].ended(st));
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        self.kill_all_into(&mut out);
        out
    }

    fn kill_all_into(&mut self, out: &mut Vec<Exit>) {
        for m in &mut self.members {
            if m.status.is_none() {
                let _ = m.child.kill();
                m.sent = Some(Signal::KILL.as_raw());
                if let Ok(st) = m.child.wait() {
                    out.push(m.ended(st));
                }
            }
        }
    }

    pub fn kill_all(&mut self) {
        let mut v = Vec::new();
        self.kill_all_into(&mut v);
    }
}

impl Drop for ProcessGroup {
    /// A group dropped on an error path is killed, and what its nodes left in
    /// shared memory is removed, so an error never leaves processes or memory behind.
    fn drop(&mut self) {
        if self.running() > 0 {
            self.kill_all();
            remove_dead_nodes(&self.config);
        }
    }
}

/// Removes what dead iceoryx2 nodes under `config`'s root left in shared
/// memory; returns how many dead nodes were cleaned.
pub fn remove_dead_nodes(config: &Config) -> usize {
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    let n = dead.len();
    for d in dead {
        let _ = d.try_remove_stale_resources();
    }
    n
}

/// Removes what the dead iceoryx2 nodes named `<prefix>…` under `config`'s
/// root left, so that their port slots are free for a replacement; nodes of
/// other services and of other runs are not touched. Returns how many it cleaned.
pub fn remove_dead_nodes_named(config: &Config, prefix: &str) -> usize {
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            let ours = view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str().starts_with(prefix));
            if ours {
                dead.push(view);
            }
        }
        CallbackProgression::Continue
    });
    let mut n = 0;
    for d in dead {
        n += d.try_remove_stale_resources().is_ok() as usize;
    }
    n
}

/// Names of the live iceoryx2 nodes under `config`'s root.
pub fn live_node_names(config: &Config) -> Vec<String> {
    let mut v = Vec::new();
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(view) = state {
            if let Some(d) = view.details() {
                v.push(d.name().as_str().to_string());
            }
        }
        CallbackProgression::Continue
    });
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_process_is_identified_by_parent_and_arguments() {
        let mut c = Command::new("sleep").arg("5").spawn().unwrap();
        let me = std::process::id();
        // a child just spawned may not have exec'd yet: its command line is ours
        let t0 = std::time::Instant::now();
        let mut ok = identify(c.id(), me, &["sleep", "5"]);
        while ok.is_err() && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(5));
            ok = identify(c.id(), me, &["sleep", "5"]);
        }
        let wrong_arg = identify(c.id(), me, &["sleep", "6"]);
        let wrong_parent = identify(c.id(), 1, &["sleep"]);
        let _ = c.kill();
        let _ = c.wait();
        let gone = identify(c.id(), me, &["sleep"]);
        assert_eq!(ok, Ok(()));
        assert!(wrong_arg.is_err_and(|e| e.to_string().contains("`6`")));
        assert!(wrong_parent.is_err_and(|e| e.to_string().contains("not a child of 1")));
        assert!(gone.is_err());
    }

    #[test]
    fn a_child_is_seen_from_outside_by_name_and_state() {
        let mut c = Command::new("sleep").arg("5").spawn().unwrap();
        let me = std::process::id();
        let seen = children_of(me);
        let _ = c.kill();
        let _ = c.wait();
        assert!(
            seen.iter()
                .any(|(pid, name, state)| *pid == c.id() && name == "sleep" && *state != 'Z'),
            "{seen:?}"
        );
        assert_eq!(signal_name(Signal::KILL.as_raw()), "SIGKILL");
        assert_eq!(signal_name(Signal::ABORT.as_raw()), "SIGABRT");
        assert_eq!(signal_name(Signal::USR2.as_raw()), "signal");
    }
}
