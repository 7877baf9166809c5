//! What a sample carries (its sequence number's pattern, its send time)
//! and how a row tallies it; the helpers both sides of a pair share.

use super::spec::*;
use anyhow::{anyhow, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::hist::LatencyHist;
use hoverguard_runtime::rt;
use hoverguard_schemas::{Header, Sample};
use iceoryx2::prelude::*;
use std::os::unix::net::UnixDatagram;

pub(super) fn pattern(seq: u64, j: usize) -> u64 {
    seq.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ j as u64
}

/// Fills the pattern words of a payload (everything after the header).
pub(super) fn fill(words: &mut [u64], seq: u64) {
    for (j, w) in words.iter_mut().enumerate() {
        *w = pattern(seq, j);
    }
}

/// A copied payload of sample `seq`: the pattern, then the header's tick,
/// the send time last.
pub(super) fn stamp_copy(buf: &mut [u64], seq: u64) {
    fill(&mut buf[HEADER_WORDS..], seq);
    buf[0] = seq;
    buf[1] = monotonic_ns();
}

/// Checks the pattern: every word of one sample in 64, else one word per
/// 4 KiB page and the last word. Returns whether it held.
pub(super) fn check(words: &[u64], seq: u64) -> bool {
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
    hoverguard_schemas::header_field!();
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
pub(super) use by_size;

/// What the receiver collects.
pub(super) struct Tally {
    pub(super) hist: LatencyHist,
    pub(super) checked: u64,
    pub(super) errors: u64,
}

impl Tally {
    pub(super) fn new() -> Self {
        Self {
            hist: LatencyHist::new(),
            checked: 0,
            errors: 0,
        }
    }
    pub(super) fn take(&mut self, seq: u64, warmup: u64, sent_ns: u64, got_ns: u64, ok: bool) {
        if seq >= warmup {
            self.hist.record(got_ns.saturating_sub(sent_ns));
        }
        self.checked += 1;
        self.errors += !ok as u64;
    }
}

pub(super) fn real_time(cpu: usize) -> bool {
    let fifo = rt::set_fifo(FIFO).is_ok();
    let _ = rt::pin(cpu);
    fifo
}

pub(super) fn expired(t0: u64) -> bool {
    monotonic_ns() - t0 > PATIENCE.as_nanos() as u64
}

/// Spins `GAP_NS`: the receiver goes back to its wait meanwhile. Spinning
/// costs it nothing, on its own CPU or (waiting) on ours, and a sleep would
/// add a timer's wake-up to every sample's cycle.
pub(super) fn gap() {
    let end = monotonic_ns() + GAP_NS;
    while monotonic_ns() < end {
        std::hint::spin_loop();
    }
}

/// Waits for the receiver's answer, then the gap.
pub(super) fn answered(answer: &UnixDatagram) -> Result<()> {
    let mut b = [0u8; 1];
    answer
        .recv(&mut b)
        .map_err(|e| anyhow!("no answer from the receiver: {e}"))?;
    gap();
    Ok(())
}
