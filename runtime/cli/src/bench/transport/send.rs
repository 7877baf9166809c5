//! `runtime bench-peer`: the sending process of one row.

use super::iox::*;
use super::paired::send_paired;
use super::sample::*;
use super::spec::*;
use anyhow::{anyhow, bail, Context, Result};
use hoverguard_runtime::space::RunSpace;
use std::io::Write;
use std::os::fd::FromRawFd;
use std::os::unix::net::{UnixDatagram, UnixStream};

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
    /// A paired cell's sender (`transport::paired`): samples a variant a round.
    #[arg(long)]
    pub paired_round: Option<u64>,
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
    if let Some(n) = a.paired_round {
        return by_size!(a.bytes, send_paired((&a.to, a.mode, a.count), n, &answer));
    }
    by_size!(a.bytes, send(&a, &answer))
}

/// `count` stamped copies of a `bytes` buffer through a socket's `write`,
/// each answered before the next.
fn copies(
    count: u64,
    bytes: usize,
    answer: &UnixDatagram,
    mut write: impl FnMut(&[u8]) -> std::io::Result<()>,
) -> Result<()> {
    let mut buf = vec![0u64; bytes / 8];
    for seq in 0..count {
        stamp_copy(&mut buf, seq);
        write(bytemuck::cast_slice(&buf))?;
        answered(answer)?;
    }
    Ok(())
}

pub(super) fn send<const W: usize>(a: &PeerArgs, answer: &UnixDatagram) -> Result<()> {
    let bytes = core::mem::size_of::<Bulk<W>>();
    let ready = || answer.send(&[0]).map(|_| ()).context("cannot say ready");
    match a.transport {
        Kind::Iceoryx2 | Kind::Iceoryx2Header => {
            let space = RunSpace::open(&a.to)?;
            let (node, stream) = iox_node(&space, a.transport, bytes, a.mode)?;
            let ps = iox_service::<W>(&node, &stream)?;
            let publisher = ps.publisher_builder().create().context("publisher")?;
            let ev = iox_event(&node, &stream)?;
            let notifier = ev.notifier_builder().create().context("notifier")?;
            ready()?;
            for seq in 0..a.count {
                send_raw(&publisher, seq, false)?;
                if !a.mode.polls() {
                    notifier.notify().context("notify")?;
                }
                answered(answer)?;
            }
        }
        Kind::Layer => {
            let space = RunSpace::open(&a.to)?;
            let t = layer_transport("tx", a.transport, &space)?;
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
            copies(a.count, bytes, answer, |b| sock.write_all(b))?;
        }
        Kind::Udp => {
            let sock = std::net::UdpSocket::bind("127.0.0.1:0")?;
            sock.connect(format!("127.0.0.1:{}", a.to))?;
            ready()?;
            copies(a.count, bytes, answer, |b| sock.send(b).map(|_| ()))?;
        }
        Kind::Zenoh => {
            #[cfg(feature = "zenoh")]
            super::zenoh_rows::send(a, bytes, answer)?;
            #[cfg(not(feature = "zenoh"))]
            bail!("built without the zenoh feature");
        }
        Kind::Crossbeam => bail!("crossbeam runs in one process"),
    }
    Ok(())
}
