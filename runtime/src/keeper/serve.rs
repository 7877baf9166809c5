//! The keeper: the process that holds a flight for whichever supervisor is
//! attached. It spawns every service from its main thread (a child's
//! parent-death signal fires when the spawning *thread* ends), reaps them,
//! keeps their exits and who signalled them, holds the `--out` lock, the
//! `/dev/cpu_dma_latency` request and the run's shared-memory space, and
//! writes the registry that `runtime ps` reads. It holds no policy: a
//! supervisor decides; without one, the flight flies on and the keeper ends
//! when its last service has.

use super::error::{registry_path, socket_path, KeeperError};
use super::kept::Kept;
use super::proto::{ExitRecord, KeeperConfig, Reply, Request};
use crate::clock::monotonic_ns;
use crate::events::{EventLog, FlightClock};
use crate::group::{self, Exit, ProcessGroup, Signal};
use crate::rt::DmaLatencyGuard;
use crate::signals;
use crate::space::RunSpace;
use crate::spool::{spool, Spooled};
use crate::transport::Transport;
use rustix::event::{poll, PollFd, PollFlags};
use serde_json::{json, Map, Value};
use std::io::{Read, Write};
use std::os::fd::FromRawFd;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A keeper that no supervisor reached within this time ends.
const FIRST_ATTACH: Duration = Duration::from_secs(10);
/// How often the registry's flight time is brought up to date.
const REGISTRY_EVERY_NS: u64 = 500_000_000;

struct Attached {
    stream: UnixStream,
    buf: Vec<u8>,
}

struct Keeper {
    cfg: KeeperConfig,
    group: ProcessGroup,
    client: Option<Attached>,
    /// Exits not yet taken by a supervisor's `Poll`, kept across a detach.
    pending: Vec<Exit>,
    /// Exits supervisors took, for one that adopts the flight.
    taken: Vec<ExitRecord>,
    /// The streams drained raw to `<out>/spool/`, and whether each failed.
    spool: Vec<(String, Box<dyn Spooled>, bool)>,
    /// Every node's last snapshots.
    kept: Kept,
    kept_failed: bool,
    /// What the supervisor last said of the flight (`Status`), for `ps`.
    info: Map<String, Value>,
    ever_attached: bool,
    done: bool,
    /// When a service failed while detached (CLOCK_MONOTONIC ns).
    held_since: Option<u64>,
    /// The flight was stopped by the keeper itself (signal, or give-up).
    stopping: bool,
    events: Option<EventLog>,
    registry: PathBuf,
    registry_ns: u64,
    started_ns: u64,
}

/// Runs the keeper of `cfg.run` until its flight is over; its exit code.
pub fn serve(cfg: KeeperConfig) -> Result<i32, KeeperError> {
    signals::install();
    signals::ignore_hangup();
    let _lock = cfg.lock_fd.and_then(adopt_fd).inspect(|f| {
        // a launch refused by the lock names its holder from the file
        use std::os::unix::fs::FileExt;
        let who = format!(
            "the keeper, pid {}, of run {}\n",
            std::process::id(),
            cfg.run
        );
        let _ = f
            .set_len(0)
            .and_then(|()| f.write_all_at(who.as_bytes(), 0));
    });
    let _dma = cfg
        .hold_dma
        .then(DmaLatencyGuard::hold_zero)
        .and_then(Result::ok);
    let space = RunSpace::open(&cfg.run).map_err(KeeperError::Space)?;
    let sock = socket_path(&cfg.run);
    let _ = std::fs::remove_file(&sock);
    let listener = UnixListener::bind(&sock).map_err(|source| KeeperError::Socket {
        path: sock.display().to_string(),
        source,
    })?;
    use std::os::unix::fs::PermissionsExt;
    let _ = std::fs::set_permissions(&sock, std::fs::Permissions::from_mode(0o600));
    // the spool's subscribers exist before any service publishes
    let transport = Transport::new(
        "hoverguard.keeper",
        &space,
        hoverguard_schemas::SCHEMA_VERSION,
    )
    .map_err(KeeperError::Transport)?;
    let mut spooled = Vec::new();
    for stream in &cfg.spool {
        spooled.push((stream.clone(), spool(&transport, &cfg.out, stream)?, false));
    }
    let kept = Kept::new(&transport, &cfg.snapshots).map_err(KeeperError::Transport)?;
    let group = ProcessGroup::spawn(Vec::new(), space.config()).map_err(KeeperError::Group)?;
    let mut k = Keeper {
        registry: registry_path(&cfg.run),
        cfg,
        group,
        client: None,
        pending: Vec::new(),
        taken: Vec::new(),
        spool: spooled,
        kept,
        kept_failed: false,
        info: Map::new(),
        ever_attached: false,
        done: false,
        held_since: None,
        stopping: false,
        events: None,
        registry_ns: 0,
        started_ns: monotonic_ns(),
    };
    k.write_registry();
    // the launcher waits for this line before it connects
    println!("ready {}", std::process::id());
    let _ = std::io::stdout().flush();
    k.run(&listener);
    k.drain();
    drop(k.spool.drain(..));
    let cleaned = group::remove_dead_nodes(space.config());
    if !k.done {
        // no supervisor saw the end: the keeper's line is the flight's last
        k.event("keeper_end", json!({"dead_nodes_cleaned": cleaned}));
    }
    eprintln!("keeper: flight over; {cleaned} dead nodes cleaned");
    let _ = std::fs::remove_file(&k.registry);
    let _ = std::fs::remove_file(&sock);
    Ok(0)
}

/// The inherited `fd`, kept open for the keeper's life and not passed on.
fn adopt_fd(fd: i32) -> Option<std::fs::File> {
    // SAFETY: the launcher left this descriptor open across exec for the
    // keeper alone; nothing else in this process owns it.
    let f = unsafe { std::fs::File::from_raw_fd(fd) };
    rustix::io::fcntl_setfd(&f, rustix::io::FdFlags::CLOEXEC).ok()?;
    Some(f)
}

impl Keeper {
    fn run(&mut self, listener: &UnixListener) {
        loop {
            let (accept, read) = self.wait(listener);
            if accept {
                self.accept(listener);
            }
            if read {
                self.read();
            }
            self.drain();
            self.reap();
            if signals::stop_requested() && !self.stopping {
                self.stop("stopped by signal");
            }
            self.check_held();
            if self.over() {
                self.write_registry();
                return;
            }
            if monotonic_ns() >= self.registry_ns + REGISTRY_EVERY_NS {
                self.write_registry();
            }
        }
    }

    /// Waits up to 10 ms for a connection or a request (a supervisor's
    /// `Poll` reaps at once; alone, exits wait at most this long).
    fn wait(&self, listener: &UnixListener) -> (bool, bool) {
        let mut fds = vec![PollFd::new(listener, PollFlags::IN)];
        if let Some(c) = &self.client {
            fds.push(PollFd::new(&c.stream, PollFlags::IN));
        }
        let timeout = rustix::event::Timespec {
            tv_sec: 0,
            tv_nsec: 10_000_000,
        };
        if poll(&mut fds, Some(&timeout)).is_err() {
            return (false, false);
        }
        let ready = |f: &PollFd| !f.revents().is_empty();
        (ready(&fds[0]), fds.get(1).is_some_and(ready))
    }

    fn accept(&mut self, listener: &UnixListener) {
        let Ok((mut stream, _)) = listener.accept() else {
            return;
        };
        if self.client.is_some() {
            let holder = self
                .info
                .get("supervisor_pid")
                .cloned()
                .unwrap_or(Value::Null);
            let why = format!("the flight is attached to supervisor pid {holder}");
            let _ = send(&mut stream, &Reply::Refused(why));
            return;
        }
        // who connected, from the kernel: `ps` and a refusal name it at once
        let peer = rustix::net::sockopt::socket_peercred(&stream).ok();
        match peer {
            Some(c) => self
                .info
                .insert("supervisor_pid".into(), c.pid.as_raw_nonzero().get().into()),
            None => self.info.remove("supervisor_pid"),
        };
        self.client = Some(Attached {
            stream,
            buf: Vec::new(),
        });
        self.ever_attached = true;
        // a failure held for the next supervisor is now its to judge
        self.held_since = None;
        self.registry_ns = 0;
    }

    /// Reads what the supervisor sent and answers each whole line.
    fn read(&mut self) {
        let Some(c) = self.client.as_mut() else {
            return;
        };
        let mut chunk = [0u8; 65536];
        match c.stream.read(&mut chunk) {
            Ok(0) | Err(_) => return self.detached("connection closed"),
            Ok(n) => c.buf.extend_from_slice(&chunk[..n]),
        }
        while let Some(c) = self.client.as_mut() {
            let Some(end) = c.buf.iter().position(|&b| b == b'\n') else {
                break;
            };
            let line: Vec<u8> = c.buf.drain(..=end).collect();
            let reply = match serde_json::from_slice::<Request>(&line) {
                Ok(r) => self.handle(r),
                Err(e) => Reply::Refused(format!("not a keeper request: {e}")),
            };
            let Some(c) = self.client.as_mut() else {
                break;
            };
            if send(&mut c.stream, &reply).is_err() {
                self.detached("reply not delivered");
            }
        }
    }

    fn handle(&mut self, r: Request) -> Reply {
        match r {
            Request::Spawn(spec) => {
                self.registry_ns = 0;
                match self.group.respawn(spec) {
                    Ok(pid) => Reply::Pid(pid),
                    Err(e) => Reply::Failed(crate::errors::chain(&e)),
                }
            }
            Request::Signal { name, sig, outside } => {
                let Some(s) = Signal::from_named_raw(sig) else {
                    return Reply::Sent(false);
                };
                Reply::Sent(match outside {
                    true => self.group.signal_from_outside(&name, s),
                    false => self.group.signal(&name, s),
                })
            }
            Request::Poll => {
                self.reap();
                self.take_with_pending(Vec::new())
            }
            Request::Pids => Reply::Pids(self.services()),
            Request::Taken => Reply::Exits {
                exits: self.taken.clone(),
                running: self.group.running(),
            },
            Request::Kept { nodes } => {
                self.drain();
                Reply::Kept(self.kept.ticks(&nodes))
            }
            Request::Restore {
                path,
                service,
                incarnation,
                picks,
            } => match self
                .kept
                .write_restore(&path, &service, incarnation, &picks)
            {
                Ok(v) => Reply::Restored(v),
                Err(e) => Reply::Failed(crate::errors::chain(&e)),
            },
            Request::StopInOrder { order, grace_ms } => {
                let order: Vec<&str> = order.iter().map(String::as_str).collect();
                let v = self
                    .group
                    .stop_in_order(&order, Duration::from_millis(grace_ms));
                self.take_with_pending(v)
            }
            Request::WaitAll { timeout_ms } => {
                let v = self.group.wait_all(Duration::from_millis(timeout_ms));
                self.take_with_pending(v)
            }
            Request::Status(Value::Object(m)) => {
                // who flies what is in `ps` at once; progress every 0.5 s
                if m.contains_key("supervisor_pid") {
                    self.registry_ns = 0;
                }
                self.info.extend(m);
                Reply::Ok
            }
            Request::Status(v) => Reply::Refused(format!("a status is an object, not {v}")),
            Request::Detach => {
                self.detached("launch --detach");
                Reply::Ok
            }
            Request::Done => {
                self.done = true;
                Reply::Ok
            }
        }
    }

    fn services(&self) -> Vec<(String, u32, bool)> {
        let g = &self.group;
        g.pids()
            .into_iter()
            .map(|(n, p)| {
                let running = g.pid_of(&n) == Some(p);
                (n, p, running)
            })
            .collect()
    }

    /// The exits not yet taken, after a drain: what a service sent before
    /// its exit is spooled before the exit is told (a drain before the reap
    /// would miss a last beat sent between the two).
    fn take_with_pending(&mut self, v: Vec<Exit>) -> Reply {
        self.drain();
        self.pending.extend(v);
        let exits: Vec<ExitRecord> = self.pending.drain(..).map(|e| (&e).into()).collect();
        self.taken.extend(exits.iter().cloned());
        Reply::Exits {
            exits,
            running: self.group.running(),
        }
    }

    /// Spools what every stream brought and keeps the new snapshots. A
    /// failure is logged once per stream; the flight flies on.
    fn drain(&mut self) {
        let mut failed = Vec::new();
        for (stream, s, told) in &mut self.spool {
            if let Err(e) = s.drain() {
                if !*told {
                    *told = true;
                    failed.push((stream.clone(), crate::errors::chain(&e)));
                }
            }
        }
        if let Err(e) = self.kept.poll() {
            if !self.kept_failed {
                self.kept_failed = true;
                failed.push(("snapshots".into(), crate::errors::chain(&e)));
            }
        }
        for (stream, why) in failed {
            self.event("spool_failed", json!({"stream": stream, "why": why}));
        }
    }

    /// The supervisor is gone: the flight flies on without it.
    fn detached(&mut self, how: &str) {
        if self.client.take().is_none() {
            return;
        }
        let pid = self.info.get("supervisor_pid").cloned();
        self.event("detached", json!({"how": how, "supervisor_pid": pid}));
        self.info.remove("supervisor_pid");
        self.registry_ns = 0;
        // what it had not taken yet waits for the next supervisor
        let exits = self.pending.clone();
        for e in &exits {
            self.exit_while_detached(e);
        }
    }

    fn reap(&mut self) {
        let exits = self.group.poll();
        if exits.is_empty() {
            return;
        }
        self.registry_ns = 0;
        if self.client.is_none() {
            exits.iter().for_each(|e| self.exit_while_detached(e));
        }
        self.pending.extend(exits);
    }

    /// Logs an exit no supervisor saw; a failure is held for `give_up_ms`.
    fn exit_while_detached(&mut self, e: &Exit) {
        let rec = ExitRecord::from(e);
        self.event(
            "exit_while_detached",
            json!({"service": rec.name, "pid": rec.pid, "code": e.code(),
                   "signal": e.signal(), "describe": e.describe()}),
        );
        if !e.ok() && !self.stopping && self.held_since.is_none() {
            self.held_since = Some(monotonic_ns());
            self.event(
                "held",
                json!({"service": rec.name, "give_up_ms": self.cfg.give_up_ms}),
            );
        }
    }

    /// A failure held past `give_up_ms` with no supervisor: the flight stops.
    fn check_held(&mut self) {
        let Some(t) = self.held_since else {
            return;
        };
        if self.client.is_some() || self.stopping {
            return;
        }
        if monotonic_ns() >= t + self.cfg.give_up_ms * 1_000_000 {
            self.stop("a service failed while detached and no supervisor came");
        }
    }

    /// Ends the flight as a launcher's stop does: SIGTERM in order, then SIGKILL.
    fn stop(&mut self, why: &str) {
        self.stopping = true;
        self.event("keeper_stop", json!({"why": why}));
        let order: Vec<&str> = self.cfg.stop_order.iter().map(String::as_str).collect();
        let v = self
            .group
            .stop_in_order(&order, Duration::from_millis(self.cfg.grace_ms));
        if self.client.is_none() {
            v.iter().for_each(|e| self.exit_while_detached(e));
        }
        self.pending.extend(v);
    }

    fn over(&self) -> bool {
        let idle = self.group.running() == 0;
        if self.done {
            return idle;
        }
        match &self.client {
            // the supervisor ends it with `Done`; it may restart what ended
            Some(_) => false,
            None if self.ever_attached => idle,
            None => monotonic_ns() >= self.started_ns + FIRST_ATTACH.as_nanos() as u64 && idle,
        }
    }

    fn clock(&self) -> Option<FlightClock> {
        Some(FlightClock {
            epoch_ns: self.info.get("epoch_ns")?.as_u64()?,
            scale: self.info.get("time_scale")?.as_u64()?,
        })
    }

    /// Appends to the flight's `events.jsonl` (opened at the first event).
    fn event(&mut self, kind: &str, fields: Value) {
        if self.events.is_none() {
            let Some(clock) = self.clock() else {
                return eprintln!("keeper: {kind} {fields} (before the flight's clock)");
            };
            let path = self.cfg.out.join("events.jsonl");
            match EventLog::append(&path, clock) {
                Ok(l) => self.events = Some(l),
                Err(e) => return eprintln!("keeper: cannot append to {}: {e}", path.display()),
            }
        }
        eprintln!("keeper: {kind} {fields}");
        if let Some(l) = self.events.as_mut() {
            l.emit(kind, fields);
        }
    }

    /// `flight.json` in the run's folder: what `runtime ps` shows.
    fn write_registry(&mut self) {
        self.registry_ns = monotonic_ns();
        let mut m = self.info.clone();
        let flight_s = self.clock().map(|c| c.flight_s(self.registry_ns));
        let services: Vec<Value> = self
            .services()
            .into_iter()
            .map(|(n, p, running)| json!({"name": n, "pid": p, "running": running}))
            .collect();
        m.insert("run".into(), self.cfg.run.clone().into());
        m.insert("out".into(), self.cfg.out.display().to_string().into());
        m.insert("keeper_pid".into(), std::process::id().into());
        m.insert("attached".into(), self.client.is_some().into());
        m.insert(
            "flight_s".into(),
            json!(flight_s.map(|s| (s * 10.0).round() / 10.0)),
        );
        m.insert("services".into(), services.into());
        m.insert("held".into(), self.held_since.is_some().into());
        let text = Value::Object(m).to_string() + "\n";
        if let Err(e) = crate::files::write_atomic_unsynced(&self.registry, text.as_bytes()) {
            eprintln!("keeper: cannot write {}: {e}", self.registry.display());
        }
    }
}

/// One reply line.
fn send(s: &mut UnixStream, r: &Reply) -> std::io::Result<()> {
    let mut line = serde_json::to_vec(r).map_err(std::io::Error::other)?;
    line.push(b'\n');
    s.write_all(&line)
}

/// The registry at `path`, if its keeper is alive: the pid it names is a
/// process whose command line is a keeper's of that run (not a reused pid).
pub fn read_registry(path: &Path) -> Option<Value> {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    let pid = v.get("keeper_pid")?.as_u64()? as u32;
    let run = v.get("run")?.as_str()?;
    is_keeper(pid, Some(run)).then_some(v)
}

/// Whether `pid` is a live keeper (of run `run`, if given): its command
/// line is checked, so a reused pid does not count.
pub fn is_keeper(pid: u32, run: Option<&str>) -> bool {
    let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
        return false;
    };
    let cmdline = String::from_utf8_lossy(&cmdline);
    let of_run = run.is_none_or(|r| cmdline.contains(&format!("\"run\":\"{r}\"")));
    cmdline.contains("\0keep\0") && of_run && crate::group::alive(pid)
}
