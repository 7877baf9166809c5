//! Crossbeam rows: two threads of this process.

use super::sample::*;
use super::spec::*;
use anyhow::{anyhow, bail, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::rt;

/// Two threads of this process; the buffer goes back as the answer.
pub(super) fn crossbeam_pair(leg: Leg) -> Result<(Tally, bool)> {
    let (to_rx, rx) = crossbeam::channel::bounded::<Box<[u64]>>(1);
    let (to_tx, back) = crossbeam::channel::bounded::<Box<[u64]>>(1);
    let tx = std::thread::Builder::new()
        .name("bench-tx".into())
        .spawn(move || -> Result<()> {
            real_time(leg.tx_cpu);
            let mut buf = vec![0u64; leg.bytes / 8].into_boxed_slice();
            for seq in 0..leg.count {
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
    let fifo = real_time(leg.rx_cpu);
    let mut tally = Tally::new();
    for seq in 0..leg.count {
        let t0 = monotonic_ns();
        let buf = if leg.mode.polls() {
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
        tally.take(seq, leg.warmup, buf[1], got, ok);
        to_tx
            .send(buf)
            .map_err(|_| anyhow!("crossbeam: the sender is gone"))?;
    }
    tx.join()
        .map_err(|_| anyhow!("the sender thread panicked"))??;
    Ok((tally, fifo))
}
