//! The layer measured paired: raw iceoryx2, raw iceoryx2 that reads the
//! header, header plus checksum, header plus checksum plus validation, and
//! hoverguard's layer, in turns between one sender and one receiver
//! process. Each round sends `per_round` samples through each in an order
//! rotated by one each round, so that every variant meets the same minutes
//! of the host and a round's ratio compares neighbours, not rows seconds apart.

use super::iox::*;
use super::receive::{layer_sample, raw_sample, Peer};
use super::sample::*;
use super::spec::*;
use anyhow::{anyhow, Context, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::hist::LatencyHist;
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::transport::is_stale;
use hoverguard_schemas::{checksum, Sample, SCHEMA_VERSION};
use iceoryx2::prelude::*;
use serde::Serialize;
use std::os::unix::net::UnixDatagram;

/// What the receiver does between holding a sample and taking the time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Variant {
    /// Nothing: raw iceoryx2.
    Raw,
    /// Reads the header's tick (the cross-core line the sender wrote).
    Header,
    /// And checks the checksum the sender sealed.
    Checksum,
    /// And the schema version, `validate` and the staleness check.
    Validate,
    /// hoverguard's typed subscriber, as a node calls it.
    Layer,
}

impl Variant {
    pub const ALL: [Variant; 5] = [
        Variant::Raw,
        Variant::Header,
        Variant::Checksum,
        Variant::Validate,
        Variant::Layer,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Variant::Raw => "iceoryx2",
            Variant::Header => "iceoryx2-header",
            Variant::Checksum => "header+checksum",
            Variant::Validate => "header+checksum+validate",
            Variant::Layer => "layer",
        }
    }
    fn sealed(self) -> bool {
        matches!(self, Variant::Checksum | Variant::Validate)
    }
}

/// The round of sample `i` (0 is the warm-up) and its variant: each round
/// is `per_round` samples of every variant, in an order rotated by one a round.
pub fn schedule(i: u64, per_round: u64) -> (u64, Variant) {
    let v = Variant::ALL.len() as u64;
    let round = i / (v * per_round);
    let slot = (i / per_round) % v;
    (round, Variant::ALL[((slot + round) % v) as usize])
}

/// Samples of `rounds` measured rounds and the warm-up.
pub fn total(rounds: u64, per_round: u64) -> u64 {
    (rounds + 1) * Variant::ALL.len() as u64 * per_round
}

/// One payload and mode, measured paired: each variant's p50 and p99 per round.
#[derive(Clone, Debug, Serialize)]
pub struct PairedCell {
    pub payload_bytes: usize,
    pub mode: &'static str,
    pub per_round: u64,
    /// `[variant][round]`, in `Variant::ALL`'s order.
    pub p50_ns: Vec<Vec<u64>>,
    pub p99_ns: Vec<Vec<u64>>,
    pub pattern_checked: u64,
    pub pattern_errors: u64,
    pub sched_fifo: bool,
}

/// Measures one cell: `rounds` rounds of `per_round` samples a variant.
pub fn measure_paired(bytes: usize, mode: Mode, rounds: u64, per_round: u64) -> Result<PairedCell> {
    let (tx_cpu, rx_cpu) = cpus(mode).ok_or_else(|| anyhow!("one CPU: no other CPU"))?;
    let t = std::thread::Builder::new()
        .name("bench-paired".into())
        .stack_size(64 << 20)
        .spawn(move || -> Result<(Rounds, bool)> {
            let fifo = real_time(rx_cpu);
            let r = by_size!(bytes, receive_paired(mode, rounds, per_round, tx_cpu));
            hoverguard_runtime::rt::set_other();
            Ok((r?, fifo))
        })?;
    let (r, fifo) = t
        .join()
        .map_err(|_| anyhow!("the receiver thread panicked"))??;
    let q = |f: fn(&hoverguard_runtime::hist::HistSummary) -> u64| -> Vec<Vec<u64>> {
        (r.hists.iter())
            .map(|v| v.iter().map(|h| f(&h.summary())).collect())
            .collect()
    };
    Ok(PairedCell {
        payload_bytes: bytes,
        mode: mode.name(),
        per_round,
        p50_ns: q(|s| s.p50_ns),
        p99_ns: q(|s| s.p99_ns),
        pattern_checked: r.checked,
        pattern_errors: r.errors,
        sched_fifo: fifo,
    })
}

/// `[variant][round]` histograms and the pattern's tally.
struct Rounds {
    hists: Vec<Vec<LatencyHist>>,
    checked: u64,
    errors: u64,
}

/// The receiver's ports: raw iceoryx2's service and the layer's stream.
struct Ports<const W: usize> {
    sub: iceoryx2::port::subscriber::Subscriber<ipc::Service, Bulk<W>, ()>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    layer: hoverguard_runtime::transport::Subscriber<Bulk<W>>,
    current: Option<(u64, u32)>,
}

fn receive_paired<const W: usize>(
    mode: Mode,
    rounds: u64,
    per_round: u64,
    tx_cpu: usize,
) -> Result<Rounds> {
    let bytes = core::mem::size_of::<Bulk<W>>();
    let run = format!("bench-{}", std::process::id());
    let space = RunSpace::open(&run)?;
    let (node, stream) = iox_node(&space, Kind::Iceoryx2, bytes, mode)?;
    let ps = iox_service::<W>(&node, &stream)?;
    let t = layer_transport("rx", Kind::Layer, &space)?;
    let mut p = Ports {
        sub: ps
            .subscriber_builder()
            .buffer_size(2)
            .create()
            .context("subscriber")?,
        listener: (iox_event(&node, &stream)?.listener_builder().create()).context("listener")?,
        layer: t.subscriber_at::<Bulk<W>>(stream_name(Kind::Layer, bytes, mode), 2)?,
        current: None,
    };
    let count = total(rounds, per_round);
    let extra = ["--paired-round".to_string(), per_round.to_string()];
    let peer = Peer::spawn(Kind::Layer, bytes, mode, count, tx_cpu, &run, &extra)?;
    let mut r = Rounds {
        hists: vec![vec![LatencyHist::new(); rounds as usize]; Variant::ALL.len()],
        checked: 0,
        errors: 0,
    };
    for i in 0..count {
        let (round, v) = schedule(i, per_round);
        let (sent, got, ok) = match v {
            Variant::Layer => layer_sample(&mut p.layer, mode, i)?,
            _ => p.raw_take(mode, v, i)?,
        };
        if round > 0 {
            r.hists[v as usize][round as usize - 1].record(got.saturating_sub(sent));
        }
        r.checked += 1;
        r.errors += !ok as u64;
        peer.answer()?;
    }
    peer.finish()?;
    Ok(r)
}

impl<const W: usize> Ports<W> {
    /// Raw iceoryx2, with what `v` checks before the time is taken.
    fn raw_take(&mut self, mode: Mode, v: Variant, i: u64) -> Result<(u64, u64, bool)> {
        let s = raw_sample(&self.sub, &self.listener, mode, i)?;
        let x = s.payload();
        let h = &x.header;
        let fine = match v {
            Variant::Raw => true,
            Variant::Header => std::hint::black_box(h.tick) == i,
            Variant::Checksum => h.tick == i && checksum(x) == h.checksum,
            _ => {
                h.tick == i
                    && h.schema_version == SCHEMA_VERSION
                    && checksum(x) == h.checksum
                    && x.validate().is_ok()
                    && !is_stale(self.current, h)
            }
        };
        let got = monotonic_ns();
        if v == Variant::Validate {
            self.current = Some((h.tick, h.incarnation));
        }
        Ok((h.publish_ns, got, fine && h.tick == i && check(&x.data, i)))
    }
}

/// `runtime bench-peer --paired-round N`: the sender of a paired cell, in
/// run `run`: `count` samples.
pub(super) fn send_paired<const W: usize>(
    (run, mode, count): (&str, Mode, u64),
    per_round: u64,
    answer: &UnixDatagram,
) -> Result<()> {
    let bytes = core::mem::size_of::<Bulk<W>>();
    let space = RunSpace::open(run)?;
    let (node, stream) = iox_node(&space, Kind::Iceoryx2, bytes, mode)?;
    let ps = iox_service::<W>(&node, &stream)?;
    let raw = ps.publisher_builder().create().context("publisher")?;
    let notifier = (iox_event(&node, &stream)?.notifier_builder().create()).context("notifier")?;
    let t = layer_transport("tx", Kind::Layer, &space)?;
    let mut layer = t.publisher_at::<Bulk<W>>(stream_name(Kind::Layer, bytes, mode))?;
    answer.send(&[0]).context("cannot say ready")?;
    for i in 0..count {
        match schedule(i, per_round).1 {
            Variant::Layer => {
                let mut l = layer.loan_in_place()?;
                fill(&mut l.data, i);
                layer.send(i, l)?;
            }
            v => {
                send_raw(&raw, i, v.sealed())?;
                if !mode.polls() {
                    notifier.notify().context("notify")?;
                }
            }
        }
        answered(answer)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_round_has_every_variant_once_its_order_rotated() {
        let n = 3;
        let rounds: Vec<Vec<Variant>> = (0..4)
            .map(|r| {
                (0..5)
                    .map(|slot| schedule(r * 5 * n + slot * n, n).1)
                    .collect()
            })
            .collect();
        for (r, order) in rounds.iter().enumerate() {
            let mut seen = order.clone();
            seen.sort_by_key(|v| *v as usize);
            assert_eq!(seen, Variant::ALL, "round {r}");
            // blocks of n, one variant each
            for slot in 0..5 {
                let i = r as u64 * 5 * n + slot * n;
                assert!((i..i + n).all(|j| schedule(j, n) == (r as u64, order[slot as usize])));
            }
        }
        assert_eq!(rounds[0][0], Variant::Raw);
        assert_eq!(rounds[1][0], Variant::Header);
        assert_eq!(rounds[1][4], Variant::Raw);
        assert_eq!(total(10, n), 11 * 5 * n);
    }
}
