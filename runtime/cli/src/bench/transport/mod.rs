//! One-way transport latency between two processes (crossbeam: two threads).
//!
//! The sender fills the whole payload with a pattern of its sequence number,
//! writes the send time into the payload and sends; the receiver takes the
//! time as soon as it holds the sample, then checks the pattern and answers
//! on a side channel (a datagram socket pair). The sender waits for that
//! answer and a short gap before the next send, so that each sample meets a
//! receiver that is asleep (event modes) or spinning (poll mode), never a
//! queue. The answer's own wake-up is outside the measured interval.

mod crossbeam;
mod iox;
mod paired;
mod receive;
mod sample;
mod send;
mod spec;
#[cfg(feature = "zenoh")]
mod zenoh_rows;

pub use paired::{measure_paired, PairedCell, Variant};
pub use sample::{words, Bulk};
pub use send::{peer, PeerArgs};
pub use spec::{cpus, row_samples, Kind, Mode, Row, Skipped, PAYLOADS, UDP_MAX};

use anyhow::{anyhow, Context, Result};
use crossbeam::crossbeam_pair;
use hoverguard_runtime::hist::HistSummary;
use hoverguard_runtime::rt;
use receive::receive;
use sample::*;
use spec::Leg;
use std::path::Path;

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
    let leg = Leg {
        bytes,
        mode,
        count,
        warmup,
        tx_cpu,
        rx_cpu,
    };
    // a receiver thread with room for a megabyte value on its stack
    let t = std::thread::Builder::new()
        .name("bench-rx".into())
        .stack_size(64 << 20)
        .spawn(move || -> Result<(Tally, bool)> {
            // crossbeam's sender thread starts first: started from a FIFO
            // thread spinning on its CPU it would never run
            let (tally, fifo) = match kind {
                Kind::Crossbeam => crossbeam_pair(leg)?,
                // zenoh's runtime threads start with its session, and would
                // inherit a real-time thread's class and CPU: it goes first
                #[cfg(feature = "zenoh")]
                Kind::Zenoh => zenoh_rows::receive(leg)?,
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
