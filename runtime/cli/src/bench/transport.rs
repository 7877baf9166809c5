//! One-way transport latency between two processes (crossbeam: two threads).
//!
//! The sender fills the whole payload with a pattern of its sequence number,
//! writes the send time into the payload and sends; the receiver takes the
//! time as soon as it holds the sample, then checks the pattern and answers
//! on a side channel (a datagram socket pair). The sender waits for that
//! answer and a short gap before the next send, so that each sample meets a
//! receiver that is asleep (event modes) or spinning (poll mode), never a
//! queue. The answer's own wake-up is outside the measured interval.

use anyhow::{anyhow, bail, Context, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::hist::{HistSummary, LatencyHist};
use hoverguard_runtime::rt;
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::transport::{LatePolicy, Transport};
use hoverguard_schemas::{Header, Sample};
use iceoryx2::prelude::*;
use serde::Serialize;
use std::io::{Read, Write};
use std::os::fd::{AsRawFd, FromRawFd};
use std::os::unix::net::{UnixDatagram, UnixListener, UnixStream};
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command};
use std::time::Duration;

/// Total sample sizes [bytes]: a small sample, a page, 64 KiB and a 640×480
/// f32 depth image.
/// The payloads: a control sample, a page, 64 KiB, a camera frame
/// (640×480 u8, 300 KiB) and a depth image (640×480 f32, 1.2 MiB).
pub const PAYLOADS: [usize; 5] = [64, 4096, 65536, 307_200, 1_228_800];
/// The largest UDP datagram on IPv4 loopback.
pub const UDP_MAX: usize = 65_507;
const HEADER_WORDS: usize = core::mem::size_of::<Header>() / 8;
/// Between the answer and the next send: the receiver is back asleep.
const GAP_NS: u64 = 20_000;
/// A sample that does not come within this is an error, never a hang.
const PATIENCE: Duration = Duration::from_secs(5);
const FIFO: i32 = 80;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// iceoryx2 written directly against its API.
    Iceoryx2,
    /// Raw iceoryx2 that reads the sample's header before it takes the
    /// time, as the layer must: what reading a line the sender just wrote costs.
    Iceoryx2Header,
    /// hoverguard's typed layer over iceoryx2.
    Layer,
    /// A Unix domain stream socket.
    Uds,
    /// UDP on loopback.
    Udp,
    /// A crossbeam channel between two threads of one process.
    Crossbeam,
    /// Zenoh in peer mode over TCP on loopback (dora-rs's data plane); only
    /// in a build with `--features zenoh`.
    Zenoh,
}

impl Kind {
    pub const ALL: [Kind; 7] = [
        Kind::Iceoryx2,
        Kind::Iceoryx2Header,
        Kind::Layer,
        Kind::Uds,
        Kind::Udp,
        Kind::Crossbeam,
        Kind::Zenoh,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Kind::Iceoryx2 => "iceoryx2",
            Kind::Iceoryx2Header => "iceoryx2-header",
            Kind::Layer => "layer",
            Kind::Uds => "uds",
            Kind::Udp => "udp",
            Kind::Crossbeam => "crossbeam",
            Kind::Zenoh => "zenoh",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[allow(clippy::enum_variant_names)] // the placement is half of each name
pub enum Mode {
    /// The receiver sleeps until woken, both on one CPU.
    EventSameCpu,
    /// The receiver sleeps until woken, on another CPU than the sender.
    EventOtherCpu,
    /// The receiver spins on another CPU (on one CPU under SCHED_FIFO it
    /// would starve the sender).
    PollOtherCpu,
}

impl Mode {
    pub const ALL: [Mode; 3] = [Mode::EventSameCpu, Mode::EventOtherCpu, Mode::PollOtherCpu];
    pub fn name(self) -> &'static str {
        match self {
            Mode::EventSameCpu => "event_same_cpu",
            Mode::EventOtherCpu => "event_other_cpu",
            Mode::PollOtherCpu => "poll_other_cpu",
        }
    }
    fn polls(self) -> bool {
        self == Mode::PollOtherCpu
    }
    fn placement(self) -> &'static str {
        match self {
            Mode::EventSameCpu => "same_cpu",
            _ => "other_cpu",
        }
    }
}

/// One measured row.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub transport: &'static str,
    pub payload_bytes: usize,
    pub mode: &'static str,
    pub placement: &'static str,
    pub wake: &'static str,
    pub samples: u64,
    pub warmup: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
    pub min_ns: u64,
    /// Samples whose pattern was checked (every word of one in 64, one word
    /// per page and the last of the others) and how many failed.
    pub pattern_checked: u64,
    pub pattern_errors: u64,
    pub pattern_verified: bool,
    pub sender_cpu: usize,
    pub receiver_cpu: usize,
    pub sched_fifo: bool,
    pub hgrm: String,
    /// Wall time of the row, its processes' start included [s].
    pub elapsed_s: f64,
}

/// A row that was not measured, and why.
#[derive(Clone, Debug, Serialize)]
pub struct Skipped {
    pub transport: &'static str,
    pub payload_bytes: usize,
    pub mode: &'static str,
    pub why: String,
}

/// The CPUs of a mode: (sender, receiver). The receiver takes the control
/// CPU (the last), as the 100 Hz chain does.
pub fn cpus(mode: Mode) -> Option<(usize, usize)> {
    let n = rt::cpu_count();
    let rx = n - 1;
    match mode {
        Mode::EventSameCpu => Some((rx, rx)),
        _ if n < 2 => None,
        _ => Some((0, rx)),
    }
}

fn pattern(seq: u64, j: usize) -> u64 {
    seq.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ j as u64
}

/// Fills the pattern words of a payload (everything after the header).
fn fill(words: &mut [u64], seq: u64) {
    for (j, w) in words.iter_mut().enumerate() {
        *w = pattern(seq, j);
    }
}

/// A copied payload of sample `seq`: the pattern, then the header's tick,
/// the send time last.
fn stamp_copy(buf: &mut [u64], seq: u64) {
    fill(&mut buf[HEADER_WORDS..], seq);
    buf[0] = seq;
    buf[1] = monotonic_ns();
}

/// Checks the pattern: every word of one sample in 64, else one word per
/// 4 KiB page and the last word. Returns whether it held.
fn check(words: &[u64], seq: u64) -> bool {
    let step = if seq.is_multiple_of(64) { 1 } else { 512 };
    let n = words.len();
    (0..n).step_by(step).all(|j| words[j] == pattern(seq, j))
        && (n == 0 || words[n - 1] == pattern(seq, n - 1))
}

/// A payload of `W` pattern words behind a header: 40 + 8·W bytes.
#[derive(Clone, Copy, Debug)]
#[repr(C)]
pub struct Bulk<const W: usize> {
    pub header: Header,
    pub data: [u64; W],
}

// SAFETY: repr(C), a Pod header of 40 bytes then u64s: no padding, any bits valid.
unsafe impl<const W: usize> bytemuck::Zeroable for Bulk<W> {}
// SAFETY: as above.
unsafe impl<const W: usize> bytemuck::Pod for Bulk<W> {}
// SAFETY: plain data with no pointers, the same layout in every process.
unsafe impl<const W: usize> ZeroCopySend for Bulk<W> {}

impl<const W: usize> Default for Bulk<W> {
    fn default() -> Self {
        bytemuck::Zeroable::zeroed()
    }
}

impl<const W: usize> Sample for Bulk<W> {
    const NAME: &'static str = "bulk/bench";
    const CHECKED_BYTES: usize = core::mem::size_of::<Header>();
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn validate(&self) -> Result<(), &'static str> {
        Ok(())
    }
}

pub const fn words(bytes: usize) -> usize {
    (bytes - core::mem::size_of::<Header>()) / 8
}

/// Runs `f::<W>` for the W of a payload size.
macro_rules! by_size {
    ($bytes:expr, $f:ident ( $($a:expr),* )) => {
        match $bytes {
            64 => $f::<{ words(64) }>($($a),*),
            4096 => $f::<{ words(4096) }>($($a),*),
            65536 => $f::<{ words(65536) }>($($a),*),
            307_200 => $f::<{ words(307_200) }>($($a),*),
            1_228_800 => $f::<{ words(1_228_800) }>($($a),*),
            b => Err(anyhow!("payload of {b} bytes: not one of {PAYLOADS:?}")),
        }
    };
}

/// What the receiver collects.
struct Tally {
    hist: LatencyHist,
    checked: u64,
    errors: u64,
}

impl Tally {
    fn new() -> Self {
        Self {
            hist: LatencyHist::new(),
            checked: 0,
            errors: 0,
        }
    }
    fn take(&mut self, seq: u64, warmup: u64, sent_ns: u64, got_ns: u64, ok: bool) {
        if seq >= warmup {
            self.hist.record(got_ns.saturating_sub(sent_ns));
        }
        self.checked += 1;
        self.errors += !ok as u64;
    }
}

fn real_time(cpu: usize) -> bool {
    let fifo = rt::set_fifo(FIFO).is_ok();
    let _ = rt::pin(cpu);
    fifo
}

/// What the peer process is told.
#[derive(clap::Args, Debug, Clone)]
pub struct PeerArgs {
    #[arg(long, value_enum)]
    pub transport: Kind,
    #[arg(long)]
    pub bytes: usize,
    #[arg(long, value_enum)]
    pub mode: Mode,
    /// Samples to send, warm-up included.
    #[arg(long)]
    pub count: u64,
    #[arg(long)]
    pub cpu: usize,
    /// iceoryx2: the run; uds: the socket path; udp: the port.
    #[arg(long)]
    pub to: String,
}

/// Measures one row: `samples` after `warmup`.
pub fn measure(
    kind: Kind,
    bytes: usize,
    mode: Mode,
    samples: u64,
    warmup: u64,
    dir: &Path,
) -> Result<Row> {
    let (tx_cpu, rx_cpu) = cpus(mode).ok_or_else(|| anyhow!("one CPU: no other CPU"))?;
    let count = samples + warmup;
    // a receiver thread with room for a megabyte value on its stack
    let t = std::thread::Builder::new()
        .name("bench-rx".into())
        .stack_size(64 << 20)
        .spawn(move || -> Result<(Tally, bool)> {
            // crossbeam's sender thread starts first: started from a FIFO
            // thread spinning on its CPU it would never run
            let (tally, fifo) = match kind {
                Kind::Crossbeam => crossbeam_pair(bytes, mode, count, warmup, (tx_cpu, rx_cpu))?,
                // zenoh's runtime threads start with its session, and would
                // inherit a real-time thread's class and CPU: it goes first
                #[cfg(feature = "zenoh")]
                Kind::Zenoh => zenoh_rx::receive(bytes, mode, count, warmup, (tx_cpu, rx_cpu))?,
                _ => {
                    let fifo = real_time(rx_cpu);
                    (
                        by_size!(bytes, receive(kind, mode, count, warmup, tx_cpu))?,
                        fifo,
                    )
                }
            };
            rt::set_other();
            Ok((tally, fifo))
        })?;
    let (tally, fifo) = t
        .join()
        .map_err(|_| anyhow!("the receiver thread panicked"))??;
    let s: HistSummary = tally.hist.summary();
    let name = format!("{}-{}-{}.hgrm", kind.name(), bytes, mode.name());
    std::fs::create_dir_all(dir)?;
    tally
        .hist
        .write_hgrm(&dir.join(&name))
        .with_context(|| format!("cannot write {}", dir.join(&name).display()))?;
    Ok(Row {
        transport: kind.name(),
        payload_bytes: bytes,
        mode: mode.name(),
        placement: mode.placement(),
        wake: if mode.polls() { "busy_poll" } else { "event" },
        samples: s.count,
        warmup,
        p50_ns: s.p50_ns,
        p99_ns: s.p99_ns,
        p999_ns: s.p999_ns,
        max_ns: s.max_ns,
        min_ns: s.min_ns,
        pattern_checked: tally.checked,
        pattern_errors: tally.errors,
        pattern_verified: tally.errors == 0 && tally.checked == count,
        sender_cpu: tx_cpu,
        receiver_cpu: rx_cpu,
        sched_fifo: fifo,
        hgrm: format!("transport/{name}"),
        elapsed_s: 0.0,
    })
}

/// The sender process, with the answer socket as its fd 3; killed if it
/// outlives its row.
struct Peer {
    child: Child,
    answer: UnixDatagram,
}

impl Peer {
    fn spawn(
        kind: Kind,
        bytes: usize,
        mode: Mode,
        count: u64,
        cpu: usize,
        to: &str,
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
        // the child would inherit this thread's FIFO class and single CPU,
        // and its own pinning could not leave that CPU: it starts plain
        let mut all: libc::cpu_set_t = unsafe { core::mem::zeroed() };
        for c in 0..rt::cpu_count()
            .max(libc::CPU_SETSIZE as usize)
            .min(libc::CPU_SETSIZE as usize)
        {
            // SAFETY: c is below CPU_SETSIZE
            unsafe { libc::CPU_SET(c, &mut all) };
        }
        // SAFETY: dup2, sched_setaffinity and sched_setscheduler are plain
        // system calls, safe between fork and exec; fd 3 becomes the socket.
        unsafe {
            cmd.pre_exec(move || {
                if libc::dup2(fd, 3) < 0 {
                    return Err(std::io::Error::last_os_error());
                }
                libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &all);
                let p = libc::sched_param { sched_priority: 0 };
                libc::sched_setscheduler(0, libc::SCHED_OTHER, &p);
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
    fn answer(&self) -> Result<()> {
        self.answer
            .send(&[1])
            .map(|_| ())
            .map_err(|e| anyhow!("the sender is gone: {e}"))
    }
    fn finish(mut self) -> Result<()> {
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

fn expired(t0: u64) -> bool {
    monotonic_ns() - t0 > PATIENCE.as_nanos() as u64
}

/// The receiving side of a process pair.
fn receive<const W: usize>(
    kind: Kind,
    mode: Mode,
    count: u64,
    warmup: u64,
    tx_cpu: usize,
) -> Result<Tally> {
    let bytes = core::mem::size_of::<Bulk<W>>();
    let mut tally = Tally::new();
    let run = format!("bench-{}", std::process::id());
    match kind {
        Kind::Iceoryx2 | Kind::Iceoryx2Header => {
            let space = RunSpace::open(&run)?;
            let (node, stream) = iox_node(&space, kind, bytes, mode)?;
            let ps = iox_service::<W>(&node, &stream)?;
            let sub = ps
                .subscriber_builder()
                .buffer_size(2)
                .create()
                .map_err(|e| anyhow!("subscriber: {e:?}"))?;
            let ev = iox_event(&node, &stream)?;
            let listener = ev
                .listener_builder()
                .create()
                .map_err(|e| anyhow!("listener: {e:?}"))?;
            let peer = Peer::spawn(kind, bytes, mode, count, tx_cpu, &run)?;
            for seq in 0..count {
                let t0 = monotonic_ns();
                let s = loop {
                    if let Some(s) = sub.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                        break s;
                    }
                    if expired(t0) {
                        bail!("iceoryx2: sample {seq} never came");
                    }
                    if !mode.polls() {
                        listener
                            .timed_wait(|_| {}, Duration::from_millis(100))
                            .map_err(|e| anyhow!("listener: {e:?}"))?;
                    }
                };
                let p = s.payload();
                let early = kind == Kind::Iceoryx2Header
                    && std::hint::black_box(p.header.tick) != std::hint::black_box(seq);
                let got = monotonic_ns();
                let ok = !early && p.header.tick == seq && check(&p.data, seq);
                tally.take(seq, warmup, p.header.publish_ns, got, ok);
                drop(s);
                peer.answer()?;
            }
            peer.finish()?;
        }
        Kind::Layer => {
            let space = RunSpace::open(&run)?;
            let t = Transport::new(
                &format!("bench-rx-{}", kind.name()),
                &space,
                hoverguard_schemas::SCHEMA_VERSION,
            )?;
            let stream = stream_name(kind, bytes, mode);
            let mut sub = t.subscriber_at::<Bulk<W>>(stream, 2)?;
            let peer = Peer::spawn(kind, bytes, mode, count, tx_cpu, &run)?;
            for seq in 0..count {
                let t0 = monotonic_ns();
                let (got, sent, ok) = if mode.polls() {
                    loop {
                        if let Some(p) = sub.try_tick(seq)? {
                            let got = monotonic_ns();
                            break (got, p.header.publish_ns, check(&p.data, seq));
                        }
                        if expired(t0) {
                            bail!("layer: sample {seq} never came");
                        }
                    }
                } else {
                    let limit = t0 + PATIENCE.as_nanos() as u64;
                    let r = sub.wait_tick(
                        seq,
                        limit,
                        LatePolicy::Wait { give_up_ns: limit },
                        &mut || false,
                    )?;
                    let got = monotonic_ns();
                    (got, r.value.header.publish_ns, check(&r.value.data, seq))
                };
                tally.take(seq, warmup, sent, got, ok);
                if mode.polls() {
                    sub.clear_notifications()?;
                }
                peer.answer()?;
            }
            peer.finish()?;
        }
        Kind::Uds => {
            let path = std::env::temp_dir().join(format!("hoverguard-bench-{run}.sock"));
            let _ = std::fs::remove_file(&path);
            let listener = UnixListener::bind(&path)?;
            listener.set_nonblocking(true)?;
            let peer = Peer::spawn(kind, bytes, mode, count, tx_cpu, &path.to_string_lossy())?;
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
            sock.set_nonblocking(mode.polls())?;
            sock.set_read_timeout(Some(PATIENCE))?;
            let mut buf = vec![0u64; bytes / 8];
            for seq in 0..count {
                read_all(&mut sock, bytemuck::cast_slice_mut(&mut buf))?;
                let got = monotonic_ns();
                let ok = buf[0] == seq && check(&buf[HEADER_WORDS..], seq);
                tally.take(seq, warmup, buf[1], got, ok);
                peer.answer()?;
            }
            peer.finish()?;
        }
        Kind::Udp => {
            let sock = std::net::UdpSocket::bind("127.0.0.1:0")?;
            let port = sock.local_addr()?.port();
            sock.set_nonblocking(mode.polls())?;
            sock.set_read_timeout(Some(PATIENCE))?;
            let peer = Peer::spawn(kind, bytes, mode, count, tx_cpu, &port.to_string())?;
            let mut buf = vec![0u64; bytes / 8];
            for seq in 0..count {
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
                tally.take(seq, warmup, buf[1], got, ok);
                peer.answer()?;
            }
            peer.finish()?;
        }
        Kind::Zenoh => bail!("built without the zenoh feature"),
        Kind::Crossbeam => unreachable!("in-process"),
    }
    Ok(tally)
}

fn read_all(sock: &mut UnixStream, buf: &mut [u8]) -> Result<()> {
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

/// Stream names are `'static`: a few per benchmark run.
fn stream_name(kind: Kind, bytes: usize, mode: Mode) -> &'static str {
    Box::leak(
        format!(
            "{}{}-{}-{}",
            hoverguard_schemas::BULK_PREFIX,
            kind.name(),
            bytes,
            mode.name()
        )
        .into_boxed_str(),
    )
}

type IoxNode = iceoryx2::node::Node<ipc::Service>;

fn iox_node(space: &RunSpace, kind: Kind, bytes: usize, mode: Mode) -> Result<(IoxNode, String)> {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .config(space.config())
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("iceoryx2 node: {e:?}"))?;
    let stream = hoverguard_schemas::service_name(space.run(), stream_name(kind, bytes, mode));
    Ok((node, stream))
}

/// The raw service: the same limits the layer gives a bulk stream.
fn iox_service<const W: usize>(
    node: &IoxNode,
    stream: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, Bulk<W>, ()>,
> {
    let lim = hoverguard_schemas::limits_of(hoverguard_schemas::BULK_PREFIX);
    let name: ServiceName = stream.try_into().map_err(|e| anyhow!("{stream}: {e:?}"))?;
    node.service_builder(&name)
        .publish_subscribe::<Bulk<W>>()
        .max_publishers(lim.max_publishers)
        .max_subscribers(lim.max_subscribers)
        .subscriber_max_buffer_size(lim.subscriber_max_buffer)
        .history_size(lim.history)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| anyhow!("iceoryx2 service {stream}: {e:?}"))
}

fn iox_event(
    node: &IoxNode,
    stream: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
    let e = format!("{stream}/notify");
    let name: ServiceName = e.as_str().try_into().map_err(|x| anyhow!("{e}: {x:?}"))?;
    node.service_builder(&name)
        .event()
        .open_or_create()
        .map_err(|x| anyhow!("iceoryx2 event {e}: {x:?}"))
}

/// `runtime bench-peer`: the sending process of one row.
pub fn peer(a: PeerArgs) -> Result<()> {
    // SAFETY: the parent made fd 3 our end of the answer socket pair
    let answer = unsafe { UnixDatagram::from_raw_fd(3) };
    answer.set_read_timeout(Some(PATIENCE))?;
    // zenoh goes real time once its session (and its threads) exist
    if a.transport != Kind::Zenoh {
        real_time(a.cpu);
    }
    by_size!(a.bytes, send(&a, &answer))
}

/// Spins `GAP_NS`: the receiver goes back to its wait meanwhile. Spinning
/// costs it nothing, on its own CPU or (waiting) on ours, and a sleep would
/// add a timer's wake-up to every sample's cycle.
fn gap() {
    let end = monotonic_ns() + GAP_NS;
    while monotonic_ns() < end {
        std::hint::spin_loop();
    }
}

/// Waits for the receiver's answer, then the gap.
fn answered(answer: &UnixDatagram) -> Result<()> {
    let mut b = [0u8; 1];
    answer
        .recv(&mut b)
        .map_err(|e| anyhow!("no answer from the receiver: {e}"))?;
    gap();
    Ok(())
}

fn send<const W: usize>(a: &PeerArgs, answer: &UnixDatagram) -> Result<()> {
    let bytes = core::mem::size_of::<Bulk<W>>();
    let ready = || answer.send(&[0]).map(|_| ()).context("cannot say ready");
    match a.transport {
        Kind::Iceoryx2 | Kind::Iceoryx2Header => {
            let space = RunSpace::open(&a.to)?;
            let (node, stream) = iox_node(&space, a.transport, bytes, a.mode)?;
            let ps = iox_service::<W>(&node, &stream)?;
            let publisher = ps
                .publisher_builder()
                .create()
                .map_err(|e| anyhow!("publisher: {e:?}"))?;
            let ev = iox_event(&node, &stream)?;
            let notifier = ev
                .notifier_builder()
                .create()
                .map_err(|e| anyhow!("notifier: {e:?}"))?;
            ready()?;
            for seq in 0..a.count {
                let mut s = publisher
                    .loan_uninit()
                    .map_err(|e| anyhow!("loan: {e:?}"))?;
                let p = s.payload_mut().as_mut_ptr();
                // SAFETY: the chunk is mapped shared memory of size_of::<Bulk<W>>();
                // every word is written here before the sample is sent.
                let s = unsafe {
                    let data = core::ptr::addr_of_mut!((*p).data) as *mut u64;
                    for j in 0..W {
                        data.add(j).write(pattern(seq, j));
                    }
                    core::ptr::addr_of_mut!((*p).header).write(Header {
                        tick: seq,
                        publish_ns: monotonic_ns(),
                        seq,
                        ..Header::default()
                    });
                    s.assume_init()
                };
                s.send().map_err(|e| anyhow!("send: {e:?}"))?;
                if !a.mode.polls() {
                    notifier.notify().map_err(|e| anyhow!("notify: {e:?}"))?;
                }
                answered(answer)?;
            }
        }
        Kind::Layer => {
            let space = RunSpace::open(&a.to)?;
            let t = Transport::new(
                &format!("bench-tx-{}", a.transport.name()),
                &space,
                hoverguard_schemas::SCHEMA_VERSION,
            )?;
            let mut publisher =
                t.publisher_at::<Bulk<W>>(stream_name(a.transport, bytes, a.mode))?;
            ready()?;
            for seq in 0..a.count {
                let mut l = publisher.loan_in_place()?;
                fill(&mut l.data, seq);
                publisher.send(seq, l)?;
                answered(answer)?;
            }
        }
        Kind::Uds => {
            let mut sock =
                UnixStream::connect(&a.to).with_context(|| format!("connect {}", a.to))?;
            ready()?;
            let mut buf = vec![0u64; bytes / 8];
            for seq in 0..a.count {
                stamp_copy(&mut buf, seq);
                sock.write_all(bytemuck::cast_slice(&buf))?;
                answered(answer)?;
            }
        }
        Kind::Udp => {
            let sock = std::net::UdpSocket::bind("127.0.0.1:0")?;
            sock.connect(format!("127.0.0.1:{}", a.to))?;
            ready()?;
            let mut buf = vec![0u64; bytes / 8];
            for seq in 0..a.count {
                stamp_copy(&mut buf, seq);
                sock.send(bytemuck::cast_slice(&buf))?;
                answered(answer)?;
            }
        }
        Kind::Zenoh => {
            #[cfg(feature = "zenoh")]
            zenoh_rx::send(a, bytes, answer)?;
            #[cfg(not(feature = "zenoh"))]
            bail!("built without the zenoh feature");
        }
        Kind::Crossbeam => bail!("crossbeam runs in one process"),
    }
    Ok(())
}

/// Two threads of this process; the buffer goes back as the answer.
fn crossbeam_pair(
    bytes: usize,
    mode: Mode,
    count: u64,
    warmup: u64,
    (tx_cpu, rx_cpu): (usize, usize),
) -> Result<(Tally, bool)> {
    let (to_rx, rx) = crossbeam::channel::bounded::<Box<[u64]>>(1);
    let (to_tx, back) = crossbeam::channel::bounded::<Box<[u64]>>(1);
    let tx = std::thread::Builder::new()
        .name("bench-tx".into())
        .spawn(move || -> Result<()> {
            real_time(tx_cpu);
            let mut buf = vec![0u64; bytes / 8].into_boxed_slice();
            for seq in 0..count {
                stamp_copy(&mut buf, seq);
                to_rx
                    .send(buf)
                    .map_err(|_| anyhow!("the receiver is gone"))?;
                buf = back
                    .recv_timeout(PATIENCE)
                    .map_err(|_| anyhow!("no answer from the receiver"))?;
                gap();
            }
            rt::set_other();
            Ok(())
        })?;
    let fifo = real_time(rx_cpu);
    let mut tally = Tally::new();
    for seq in 0..count {
        let t0 = monotonic_ns();
        let buf = if mode.polls() {
            loop {
                match rx.try_recv() {
                    Ok(b) => break b,
                    Err(crossbeam::channel::TryRecvError::Empty) if !expired(t0) => {}
                    Err(_) => bail!("crossbeam: sample {seq} never came"),
                }
            }
        } else {
            rx.recv_timeout(PATIENCE)
                .map_err(|_| anyhow!("crossbeam: sample {seq} never came"))?
        };
        let got = monotonic_ns();
        let ok = buf[0] == seq && check(&buf[HEADER_WORDS..], seq);
        tally.take(seq, warmup, buf[1], got, ok);
        to_tx
            .send(buf)
            .map_err(|_| anyhow!("crossbeam: the sender is gone"))?;
    }
    tx.join()
        .map_err(|_| anyhow!("the sender thread panicked"))??;
    Ok((tally, fifo))
}

/// Zenoh rows: a peer session that listens on loopback (the receiver) and
/// one that connects to it (the sender), no scouting.
#[cfg(feature = "zenoh")]
mod zenoh_rx {
    use super::*;
    use zenoh::Wait;

    fn session(endpoint: &str, listen: bool) -> Result<zenoh::Session> {
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, k: &str, v: &str| {
            c.insert_json5(k, v)
                .map_err(|e| anyhow!("zenoh config {k}: {e}"))
        };
        set(&mut c, "mode", "\"peer\"")?;
        set(&mut c, "scouting/multicast/enabled", "false")?;
        let ep = format!("[\"{endpoint}\"]");
        if listen {
            set(&mut c, "listen/endpoints", &ep)?;
        } else {
            set(&mut c, "connect/endpoints", &ep)?;
        }
        zenoh::open(c)
            .wait()
            .map_err(|e| anyhow!("zenoh open: {e}"))
    }

    const KEY: &str = "hoverguard/bench";

    pub fn receive(
        bytes: usize,
        mode: Mode,
        count: u64,
        warmup: u64,
        (tx_cpu, rx_cpu): (usize, usize),
    ) -> Result<(Tally, bool)> {
        let mut tally = Tally::new();
        // a free port: taken, then given back for zenoh to listen on
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let s = session(&endpoint, true)?;
        let sub = s
            .declare_subscriber(KEY)
            .wait()
            .map_err(|e| anyhow!("zenoh subscriber: {e}"))?;
        let peer = Peer::spawn(Kind::Zenoh, bytes, mode, count, tx_cpu, &endpoint)?;
        let fifo = real_time(rx_cpu);
        let mut buf = vec![0u64; bytes / 8];
        let mut seq = 0;
        while seq < count {
            let t0 = monotonic_ns();
            let sample = if mode.polls() {
                loop {
                    match sub.try_recv() {
                        Ok(Some(x)) => break x,
                        Ok(None) if !expired(t0) => {}
                        _ => bail!("zenoh: sample {seq} never came"),
                    }
                }
            } else {
                match sub.recv_timeout(PATIENCE) {
                    Ok(Some(x)) => x,
                    _ => bail!("zenoh: sample {seq} never came"),
                }
            };
            let got = monotonic_ns();
            let p = sample.payload().to_bytes();
            let n = p.len().min(bytes);
            bytemuck::cast_slice_mut::<u64, u8>(&mut buf)[..n].copy_from_slice(&p[..n]);
            // the sender repeats sample 0 until the route exists: repeats are dropped
            if buf[0] < seq {
                continue;
            }
            let ok = n == bytes && buf[0] == seq && check(&buf[HEADER_WORDS..], seq);
            tally.take(seq, warmup, buf[1], got, ok);
            peer.answer()?;
            seq += 1;
        }
        rt::set_other();
        peer.finish()?;
        drop(sub);
        let _ = s.close().wait();
        Ok((tally, fifo))
    }

    pub fn send(a: &PeerArgs, bytes: usize, answer: &UnixDatagram) -> Result<()> {
        let s = session(&a.to, false)?;
        // reliable (a full queue blocks instead of dropping the sample) and
        // express (sent at once, not batched): its lowest-latency settings
        let publisher = s
            .declare_publisher(KEY)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| anyhow!("zenoh publisher: {e}"))?;
        real_time(a.cpu);
        answer.send(&[0]).context("cannot say ready")?;
        answer.set_read_timeout(Some(Duration::from_millis(20)))?;
        for seq in 0..a.count {
            let mut tries = 0;
            loop {
                // zenoh takes an owned buffer: a new one each put, written
                // whole, the send time last (as `stamp_copy`), then moved in
                let mut v = vec![0u8; bytes];
                for (j, w) in v[HEADER_WORDS * 8..].chunks_exact_mut(8).enumerate() {
                    w.copy_from_slice(&pattern(seq, j).to_le_bytes());
                }
                v[..8].copy_from_slice(&seq.to_le_bytes());
                v[8..16].copy_from_slice(&monotonic_ns().to_le_bytes());
                publisher
                    .put(v)
                    .wait()
                    .map_err(|e| anyhow!("zenoh put: {e}"))?;
                let mut b = [0u8; 1];
                match answer.recv(&mut b) {
                    Ok(_) => break,
                    // until the route to the subscriber exists, a put goes nowhere
                    Err(_) if seq == 0 && tries < 500 => tries += 1,
                    Err(e) => bail!("no answer from the receiver: {e}"),
                }
            }
            if seq == 0 {
                answer.set_read_timeout(Some(PATIENCE))?;
            }
            gap();
        }
        let _ = s.close().wait();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pattern_check_sees_a_wrong_word_and_a_wrong_seq() {
        let mut w = vec![0u64; words(65536)];
        fill(&mut w, 64);
        assert!(check(&w, 64));
        assert!(!check(&w, 65), "another sample's pattern");
        w[1000] ^= 1;
        assert!(
            !check(&w, 64),
            "one word flipped, in a fully checked sample"
        );
        assert_eq!(
            core::mem::size_of::<Bulk<{ words(1_228_800) }>>(),
            1_228_800
        );
        assert_eq!(core::mem::size_of::<Bulk<{ words(64) }>>(), 64);
    }
}
