//! Zenoh rows: a peer session that listens on loopback (the receiver) and
//! one that connects to it (the sender), no scouting. Only in a build with
//! `--features zenoh`.

use super::sample::*;
use super::spec::*;
use anyhow::{anyhow, bail, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::rt;
use std::os::unix::net::UnixDatagram;
use std::time::Duration;
use zenoh::Wait;

pub(super) fn session(endpoint: &str, listen: bool) -> Result<zenoh::Session> {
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

pub(super) const KEY: &str = "hoverguard/bench";

pub fn receive(leg: Leg) -> Result<(Tally, bool)> {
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
    let peer = Peer::spawn(
        Kind::Zenoh,
        leg.bytes,
        leg.mode,
        leg.count,
        leg.tx_cpu,
        &endpoint,
    )?;
    let fifo = real_time(leg.rx_cpu);
    let mut buf = vec![0u64; leg.bytes / 8];
    let mut seq = 0;
    while seq < leg.count {
        let t0 = monotonic_ns();
        let sample = if leg.mode.polls() {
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
        let n = p.len().min(leg.bytes);
        bytemuck::cast_slice_mut::<u64, u8>(&mut buf)[..n].copy_from_slice(&p[..n]);
        // the sender repeats sample 0 until the route exists: repeats are dropped
        if buf[0] < seq {
            continue;
        }
        let ok = n == leg.bytes && buf[0] == seq && check(&buf[HEADER_WORDS..], seq);
        tally.take(seq, leg.warmup, buf[1], got, ok);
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
