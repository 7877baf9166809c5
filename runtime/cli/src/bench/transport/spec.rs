//! What a row is: the transports, the modes, the payloads and what a
//! row records.

use hoverguard_runtime::rt;
use hoverguard_schemas::Header;
use iceoryx2::prelude::*;
use serde::Serialize;
use std::time::Duration;

/// Total sample sizes [bytes]: a small sample, a page, 64 KiB and a 640×480
/// f32 depth image.
/// The payloads: a control sample, a page, 64 KiB, a camera frame
/// (640×480 u8, 300 KiB) and a depth image (640×480 f32, 1.2 MiB).
pub const PAYLOADS: [usize; 5] = [64, 4096, 65536, 307_200, 1_228_800];
/// The largest UDP datagram on IPv4 loopback.
pub const UDP_MAX: usize = 65_507;
pub(super) const HEADER_WORDS: usize = core::mem::size_of::<Header>() / 8;
/// Between the answer and the next send: the receiver is back asleep.
pub(super) const GAP_NS: u64 = 20_000;
/// A sample that does not come within this is an error, never a hang.
pub(super) const PATIENCE: Duration = Duration::from_secs(5);
pub(super) const FIFO: i32 = 80;

/// A row's samples, of (every row's, a socket row's of a camera frame or
/// more): quick mode takes fewer of the latter, whose copies took 18 s of
/// the part's 100, a baseline read at p50.
pub fn row_samples((all, large_socket): (u64, u64), kind: Kind, bytes: usize) -> u64 {
    let socket = matches!(kind, Kind::Uds | Kind::Udp);
    if socket && bytes >= PAYLOADS[3] {
        large_socket
    } else {
        all
    }
}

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
    pub(super) fn polls(self) -> bool {
        self == Mode::PollOtherCpu
    }
    pub(super) fn placement(self) -> &'static str {
        match self {
            Mode::EventSameCpu => "same_cpu",
            _ => "other_cpu",
        }
    }
}

/// One row's run as its receiver sees it.
#[derive(Clone, Copy, Debug)]
pub(super) struct Leg {
    /// The payload [B].
    pub bytes: usize,
    pub mode: Mode,
    /// Samples sent, the warm-up's first.
    pub count: u64,
    /// Samples sent before the first one measured.
    pub warmup: u64,
    /// The sender's CPU, then the receiver's.
    pub tx_cpu: usize,
    pub rx_cpu: usize,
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

/// Stream names are `'static`: a few per benchmark run.
pub(super) fn stream_name(kind: Kind, bytes: usize, mode: Mode) -> &'static str {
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

pub(super) type IoxNode = iceoryx2::node::Node<ipc::Service>;
