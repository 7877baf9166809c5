//! The receiving side of a process pair, and the sender process it
//! starts.

use super::iox::*;
use super::sample::*;
use super::spec::*;
use anyhow::{anyhow, bail, Context, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::sys;
use hoverguard_runtime::transport::LatePolicy;
use rustix::thread::{sched_setaffinity, CpuSet};
use std::io::Read;
use std::os::fd::AsRawFd;
use std::os::unix::net::{UnixDatagram, UnixListener, UnixStream};
use std::os::unix::process::CommandExt;
use std::process::{Child, Command};
use std::time::Duration;

/// The sender process, with the answer socket as its fd 3; killed if it
/// outlives its row.
pub(super) struct Peer {
    child: Child,
    answer: UnixDatagram,
}

impl Peer {
    /// The sender of a row (`extra`: more `bench-peer` flags).
    pub(super) fn spawn(
        kind: Kind,
        bytes: usize,
        mode: Mode,
        count: u64,
        cpu: usize,
        to: &str,
        extra: &[String],
    ) -> Result<Self> {
        let (mine, theirs) = UnixDatagram::pair()?;
        let fd = theirs.as_raw_fd();
        let exe = std::env::current_exe()?;
        let mut cmd = Command::new(exe);
        cmd.args([
            "bench-peer",
            "--transport",
            kind.name(),
            "--bytes",
            &bytes.to_string(),
            "--mode",
            &mode.name().replace('_', "-"),
            "--count",
            &count.to_string(),
            "--cpu",
            &cpu.to_string(),
            "--to",
            to,
        ]);
        cmd.args(extra);
        // the child would inherit this thread's FIFO class and single CPU,
        // and its own pinning could not leave that CPU: it starts plain
        let mut all = CpuSet::new();
        for c in 0..CpuSet::MAX_CPU {
            all.set(c);
        }
        // SAFETY: dup2, sched_setaffinity and sched_setscheduler are plain
        // system calls, safe between fork and exec; fd 3 becomes the socket.
        unsafe {
            cmd.pre_exec(move || {
                sys::dup_onto(fd, 3)?;
                let _ = sched_setaffinity(None, &all);
                let _ = sys::set_process_class_other();
                Ok(())
            });
        }
        let child = cmd.spawn().context("cannot start the sender process")?;
        drop(theirs);
        mine.set_read_timeout(Some(PATIENCE))?;
        let mut p = Self {
            child,
            answer: mine,
        };
        let mut b = [0u8; 1];
        p.answer
            .recv(&mut b)
            .map_err(|e| anyhow!("the sender never got ready: {e}"))?;
        if let Ok(Some(st)) = p.child.try_wait() {
            bail!("the sender exited at start: {st}");
        }
        Ok(p)
    }
    pub(super) fn answer(&self) -> Result<()> {
        self.answer
            .send(&[1])
            .map(|_| ())
            .map_err(|e| anyhow!("the sender is gone: {e}"))
    }
    pub(super) fn finish(mut self) -> Result<()> {
        let t0 = monotonic_ns();
        loop {
            if let Some(st) = self.child.try_wait()? {
                return if st.success() {
                    Ok(())
                } else {
                    Err(anyhow!("the sender failed: {st}"))
                };
            }
            if monotonic_ns() - t0 > 5_000_000_000 {
                bail!("the sender did not exit");
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The receiving side of a process pair.
pub(super) fn receive<const W: usize>(
    kind: Kind,
    mode: Mode,
    count: u64,
    warmup: u64,
    tx_cpu: usize,
) -> Result<Tally> {
    let mut r = Rx {
        kind,
        mode,
        count,
        warmup,
        tx_cpu,
        run: format!("bench-{}", std::process::id()),
        tally: Tally::new(),
    };
    match kind {
        Kind::Iceoryx2 | Kind::Iceoryx2Header => r.iox::<W>()?,
        Kind::Layer => r.layer::<W>()?,
        Kind::Uds => r.uds::<W>()?,
        Kind::Udp => r.udp::<W>()?,
        Kind::Zenoh => bail!("built without the zenoh feature"),
        Kind::Crossbeam => unreachable!("in-process"),
    }
    Ok(r.tally)
}

/// One row's receiving side: what it measures, and its tally.
struct Rx {
    kind: Kind,
    mode: Mode,
    count: u64,
    warmup: u64,
    tx_cpu: usize,
    run: String,
    tally: Tally,
}

impl Rx {
    /// Starts this row's sender, to send to `to`.
    fn peer(&self, bytes: usize, to: &str) -> Result<Peer> {
        Peer::spawn(
            self.kind,
            bytes,
            self.mode,
            self.count,
            self.tx_cpu,
            to,
            &[],
        )
    }

    /// Raw iceoryx2, with or without a look at the header first.
    fn iox<const W: usize>(&mut self) -> Result<()> {
        let bytes = core::mem::size_of::<Bulk<W>>();
        let space = RunSpace::open(&self.run)?;
        let (node, stream) = iox_node(&space, self.kind, bytes, self.mode)?;
        let ps = iox_service::<W>(&node, &stream)?;
        let sub = ps
            .subscriber_builder()
            .buffer_size(2)
            .create()
            .context("subscriber")?;
        let ev = iox_event(&node, &stream)?;
        let listener = ev.listener_builder().create().context("listener")?;
        let peer = self.peer(bytes, &self.run)?;
        for seq in 0..self.count {
            let s = raw_sample(&sub, &listener, self.mode, seq)?;
            let p = s.payload();
            let early = self.kind == Kind::Iceoryx2Header
                && std::hint::black_box(p.header.tick) != std::hint::black_box(seq);
            let got = monotonic_ns();
            let ok = !early && p.header.tick == seq && check(&p.data, seq);
            self.tally
                .take(seq, self.warmup, p.header.publish_ns, got, ok);
            drop(s);
            peer.answer()?;
        }
        peer.finish()?;
        Ok(())
    }

    /// Hoverguard's typed layer.
    fn layer<const W: usize>(&mut self) -> Result<()> {
        let bytes = core::mem::size_of::<Bulk<W>>();
        let space = RunSpace::open(&self.run)?;
        let t = layer_transport("rx", self.kind, &space)?;
        let stream = stream_name(self.kind, bytes, self.mode);
        let mut sub = t.subscriber_at::<Bulk<W>>(stream, 2)?;
        let peer = self.peer(bytes, &self.run)?;
        for seq in 0..self.count {
            let (sent, got, ok) = layer_sample(&mut sub, self.mode, seq)?;
            self.tally.take(seq, self.warmup, sent, got, ok);
            peer.answer()?;
        }
        peer.finish()?;
        Ok(())
    }

    /// A Unix domain stream socket.
    fn uds<const W: usize>(&mut self) -> Result<()> {
        let bytes = core::mem::size_of::<Bulk<W>>();
        let path = std::env::temp_dir().join(format!("hoverguard-bench-{}.sock", self.run));
        let _ = std::fs::remove_file(&path);
        let listener = UnixListener::bind(&path)?;
        listener.set_nonblocking(true)?;
        let peer = self.peer(bytes, &path.to_string_lossy())?;
        let t0 = monotonic_ns();
        let mut sock = loop {
            match listener.accept() {
                Ok((s, _)) => break s,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock && !expired(t0) => {
                    std::thread::sleep(Duration::from_millis(1))
                }
                Err(e) => {
                    let _ = std::fs::remove_file(&path);
                    bail!("uds: no connection: {e}");
                }
            }
        };
        let _ = std::fs::remove_file(&path);
        sock.set_nonblocking(self.mode.polls())?;
        sock.set_read_timeout(Some(PATIENCE))?;
        let mut buf = vec![0u64; bytes / 8];
        for seq in 0..self.count {
            read_all(&mut sock, bytemuck::cast_slice_mut(&mut buf))?;
            let got = monotonic_ns();
            let ok = buf[0] == seq && check(&buf[HEADER_WORDS..], seq);
            self.tally.take(seq, self.warmup, buf[1], got, ok);
            peer.answer()?;
        }
        peer.finish()?;
        Ok(())
    }

    /// UDP on loopback.
    fn udp<const W: usize>(&mut self) -> Result<()> {
        let bytes = core::mem::size_of::<Bulk<W>>();
        let sock = std::net::UdpSocket::bind("127.0.0.1:0")?;
        let port = sock.local_addr()?.port();
        sock.set_nonblocking(self.mode.polls())?;
        sock.set_read_timeout(Some(PATIENCE))?;
        let peer = self.peer(bytes, &port.to_string())?;
        let mut buf = vec![0u64; bytes / 8];
        for seq in 0..self.count {
            let t0 = monotonic_ns();
            let n = loop {
                match sock.recv(bytemuck::cast_slice_mut(&mut buf)) {
                    Ok(n) => break n,
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock && !expired(t0) => {}
                    Err(e) => bail!("udp: sample {seq}: {e}"),
                }
            };
            let got = monotonic_ns();
            let ok = n == bytes && buf[0] == seq && check(&buf[HEADER_WORDS..], seq);
            self.tally.take(seq, self.warmup, buf[1], got, ok);
            peer.answer()?;
        }
        peer.finish()?;
        Ok(())
    }
}

/// Raw iceoryx2's sample `seq`: spun for (poll) or slept for on the
/// listener (event), an error after `PATIENCE`.
pub(super) fn raw_sample<const W: usize>(
    sub: &iceoryx2::port::subscriber::Subscriber<iceoryx2::service::ipc::Service, Bulk<W>, ()>,
    listener: &iceoryx2::port::listener::Listener<iceoryx2::service::ipc::Service>,
    mode: Mode,
    seq: u64,
) -> Result<iceoryx2::sample::Sample<iceoryx2::service::ipc::Service, Bulk<W>, ()>> {
    let t0 = monotonic_ns();
    loop {
        if let Some(s) = sub.receive().context("receive")? {
            return Ok(s);
        }
        if expired(t0) {
            bail!("iceoryx2: sample {seq} never came");
        }
        if !mode.polls() {
            listener
                .timed_wait(|_| {}, Duration::from_millis(100))
                .context("listener")?;
        }
    }
}

/// The layer's sample `seq` as a node takes it (`try_tick` polled, else
/// `wait_tick`): its send time, the time it was held, whether its pattern held.
pub(super) fn layer_sample<const W: usize>(
    sub: &mut hoverguard_runtime::transport::Subscriber<Bulk<W>>,
    mode: Mode,
    seq: u64,
) -> Result<(u64, u64, bool)> {
    let t0 = monotonic_ns();
    let r = if mode.polls() {
        loop {
            if let Some(p) = sub.try_tick(seq)? {
                let got = monotonic_ns();
                break (p.header.publish_ns, got, check(&p.data, seq));
            }
            if expired(t0) {
                bail!("layer: sample {seq} never came");
            }
        }
    } else {
        let limit = t0 + PATIENCE.as_nanos() as u64;
        let w = sub.wait_tick(
            seq,
            limit,
            LatePolicy::Wait { give_up_ns: limit },
            &mut || false,
        )?;
        let got = monotonic_ns();
        (w.value.header.publish_ns, got, check(&w.value.data, seq))
    };
    if mode.polls() {
        // off the timed path: the wake-ups a poller never slept on
        sub.clear_notifications()?;
    }
    Ok(r)
}

pub(super) fn read_all(sock: &mut UnixStream, buf: &mut [u8]) -> Result<()> {
    let t0 = monotonic_ns();
    let mut at = 0;
    while at < buf.len() {
        match sock.read(&mut buf[at..]) {
            Ok(0) => bail!("uds: the sender closed"),
            Ok(n) => at += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock && !expired(t0) => {}
            Err(e) => bail!("uds: {e}"),
        }
    }
    Ok(())
}
