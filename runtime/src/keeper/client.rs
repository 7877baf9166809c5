//! A supervisor's side of its keeper: the keeper started in a session of
//! its own, and the process group's calls made over its socket.

use super::error::{socket_path, KeeperError};
use super::proto::{KeeperConfig, Reply, Request};
use crate::group::{ChildSpec, Exit, Signal};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::os::fd::RawFd;
use std::os::unix::net::UnixStream;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// A reply that takes longer than this means the keeper is wedged or gone.
const REPLY_WITHIN: Duration = Duration::from_secs(30);

pub struct KeeperClient {
    stream: UnixStream,
    reader: BufReader<UnixStream>,
    keeper_pid: u32,
    /// The keeper, when this process started it: waited for after `done`.
    child: Option<Child>,
    /// Services running as of the last exits taken, plus those spawned since.
    running: usize,
}

impl KeeperClient {
    /// Starts `program keep --config …` (the `runtime` binary) in a session
    /// of its own, its stderr to `log`, with `lock_fd` left open for it, and
    /// connects once it says it is ready.
    pub fn start(
        program: &Path,
        cfg: &KeeperConfig,
        log: &Path,
        lock_fd: Option<RawFd>,
    ) -> Result<Self, KeeperError> {
        let start = |source| KeeperError::Start {
            path: program.display().to_string(),
            source,
        };
        let log = std::fs::File::create(log).map_err(start)?;
        let json = serde_json::to_string(cfg).map_err(|e| start(std::io::Error::other(e)))?;
        let mut cmd = Command::new(program);
        cmd.arg("keep")
            .arg("--config")
            .arg(json)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log);
        // SAFETY: setsid and fcntl are async-signal-safe and touch no memory
        // of the parent.
        unsafe {
            cmd.pre_exec(move || {
                rustix::process::setsid()?;
                if let Some(fd) = lock_fd {
                    let f = std::os::fd::BorrowedFd::borrow_raw(fd);
                    rustix::io::fcntl_setfd(f, rustix::io::FdFlags::empty())?;
                }
                Ok(())
            });
        }
        let mut child = cmd.spawn().map_err(start)?;
        let mut ready = String::new();
        let out = child.stdout.take().expect("piped");
        let _ = BufReader::new(out).read_line(&mut ready);
        let Some(pid) = ready
            .strip_prefix("ready ")
            .and_then(|p| p.trim().parse::<u32>().ok())
        else {
            let _ = child.wait();
            return Err(KeeperError::NotReady(ready.trim().to_string()));
        };
        let mut c = Self::connect(&cfg.run, pid)?;
        c.child = Some(child);
        Ok(c)
    }

    /// Connects to the keeper of run `run`, whose pid is `keeper_pid`.
    pub fn connect(run: &str, keeper_pid: u32) -> Result<Self, KeeperError> {
        let path = socket_path(run);
        let socket = |source| KeeperError::Socket {
            path: path.display().to_string(),
            source,
        };
        let stream = UnixStream::connect(&path).map_err(socket)?;
        stream
            .set_read_timeout(Some(REPLY_WITHIN))
            .map_err(socket)?;
        let reader = BufReader::new(stream.try_clone().map_err(socket)?);
        Ok(Self {
            stream,
            reader,
            keeper_pid,
            child: None,
            running: 0,
        })
    }

    pub fn keeper_pid(&self) -> u32 {
        self.keeper_pid
    }

    fn call(&mut self, r: &Request) -> Result<Reply, KeeperError> {
        let mut line = serde_json::to_vec(r).map_err(|e| KeeperError::Protocol(e.to_string()))?;
        line.push(b'\n');
        self.stream.write_all(&line).map_err(KeeperError::Lost)?;
        let mut back = String::new();
        match self.reader.read_line(&mut back) {
            Ok(0) => Err(KeeperError::Lost(std::io::ErrorKind::UnexpectedEof.into())),
            Ok(_) => match serde_json::from_str(&back) {
                Ok(Reply::Refused(why)) => Err(KeeperError::Refused(why)),
                Ok(r) => Ok(r),
                Err(e) => Err(KeeperError::Protocol(format!("{e}: {}", back.trim()))),
            },
            Err(e) => Err(KeeperError::Lost(e)),
        }
    }

    fn unexpected(r: Reply) -> KeeperError {
        KeeperError::Protocol(format!("unexpected reply {r:?}"))
    }

    /// Starts (or starts again) a service; its pid.
    pub fn spawn(&mut self, spec: ChildSpec) -> Result<u32, KeeperError> {
        match self.call(&Request::Spawn(spec))? {
            Reply::Pid(p) => {
                self.running += 1;
                Ok(p)
            }
            Reply::Failed(why) => Err(KeeperError::Spawn(why)),
            r => Err(Self::unexpected(r)),
        }
    }

    fn signal_as(&mut self, name: &str, sig: Signal, outside: bool) -> bool {
        let r = Request::Signal {
            name: name.to_string(),
            sig: sig.as_raw(),
            outside,
        };
        matches!(self.call(&r), Ok(Reply::Sent(true)))
    }

    /// As [`crate::group::ProcessGroup::signal`].
    pub fn signal(&mut self, name: &str, sig: Signal) -> bool {
        self.signal_as(name, sig, false)
    }

    /// As [`crate::group::ProcessGroup::signal_from_outside`].
    pub fn signal_from_outside(&mut self, name: &str, sig: Signal) -> bool {
        self.signal_as(name, sig, true)
    }

    fn exits(&mut self, r: &Request) -> Result<Vec<Exit>, KeeperError> {
        match self.call(r)? {
            Reply::Exits { exits, running } => {
                self.running = running;
                Ok(exits.into_iter().map(Exit::from).collect())
            }
            r => Err(Self::unexpected(r)),
        }
    }

    /// The services that ended since the last call.
    pub fn poll(&mut self) -> Result<Vec<Exit>, KeeperError> {
        self.exits(&Request::Poll)
    }

    /// (name, pid, running) of every service started.
    pub fn pids(&mut self) -> Result<Vec<(String, u32, bool)>, KeeperError> {
        match self.call(&Request::Pids)? {
            Reply::Pids(v) => Ok(v),
            r => Err(Self::unexpected(r)),
        }
    }

    /// The pid of the running service `name`.
    pub fn pid_of(&mut self, name: &str) -> Option<u32> {
        let pids = self.pids().ok()?;
        pids.into_iter()
            .find(|(n, _, running)| n == name && *running)
            .map(|(_, p, _)| p)
    }

    /// The exits earlier supervisors took, for one that adopts the flight.
    pub fn taken(&mut self) -> Result<Vec<Exit>, KeeperError> {
        self.exits(&Request::Taken)
    }

    /// The resume ticks of the snapshots the keeper keeps of `nodes`.
    pub fn kept(&mut self, nodes: &[&str]) -> Result<BTreeMap<String, Vec<u64>>, KeeperError> {
        let nodes = nodes.iter().map(|n| n.to_string()).collect();
        match self.call(&Request::Kept { nodes })? {
            Reply::Kept(m) => Ok(m),
            r => Err(Self::unexpected(r)),
        }
    }

    /// Has the keeper write restore file `path` of the picked (node,
    /// resume tick) snapshots; (node, resume tick, bytes) of each written.
    pub fn restore(
        &mut self,
        path: &Path,
        service: &str,
        incarnation: u32,
        picks: Vec<(String, u64)>,
    ) -> Result<Vec<(String, u64, usize)>, KeeperError> {
        let r = Request::Restore {
            path: path.to_path_buf(),
            service: service.to_string(),
            incarnation,
            picks,
        };
        match self.call(&r)? {
            Reply::Restored(v) => Ok(v),
            Reply::Failed(why) => Err(KeeperError::Spawn(why)),
            r => Err(Self::unexpected(r)),
        }
    }

    /// How many services run, as of the last exits taken (no request).
    pub fn running(&self) -> usize {
        self.running
    }

    pub fn stop_in_order(
        &mut self,
        order: &[&str],
        grace: Duration,
    ) -> Result<Vec<Exit>, KeeperError> {
        self.exits(&Request::StopInOrder {
            order: order.iter().map(|s| s.to_string()).collect(),
            grace_ms: grace.as_millis() as u64,
        })
    }

    pub fn wait_all(&mut self, timeout: Duration) -> Result<Vec<Exit>, KeeperError> {
        self.exits(&Request::WaitAll {
            timeout_ms: timeout.as_millis() as u64,
        })
    }

    /// Tells the keeper what `runtime ps` shows (an object).
    pub fn status(&mut self, v: serde_json::Value) -> Result<(), KeeperError> {
        self.call(&Request::Status(v)).map(|_| ())
    }

    /// Leaves the flight flying (the keeper, if ours, is reaped by init
    /// once this process ends).
    pub fn detach(mut self) -> Result<(), KeeperError> {
        self.call(&Request::Detach).map(|_| ())
    }

    /// The supervisor is done: the keeper ends once every service has, and
    /// is waited for (up to 5 s) if this process started it.
    pub fn done(mut self) -> Result<(), KeeperError> {
        let r = self.call(&Request::Done).map(|_| ());
        if let Some(mut c) = self.child.take() {
            let t0 = std::time::Instant::now();
            while matches!(c.try_wait(), Ok(None)) && t0.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        r
    }
}
