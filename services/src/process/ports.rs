//! A node's ports in a process. An input is borrowed from the sample in
//! shared memory (or, from a node of the same service, copied out of the
//! in-process tick handoff); an output is the loan itself, written in place
//! by the node's step and then stamped and sent.

use super::Host;
use crate::faults::{FaultSpec, Target};
use crate::graph::Graph;
use anyhow::{anyhow, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::handoff::{tick_cell, CellReader, CellWriter, Handoff};
use hoverguard_runtime::hist::LatencyHist;
use hoverguard_runtime::periodic::Release;
use hoverguard_runtime::transport::{
    LatePolicy, Loan, Publisher, Subscriber, Transport, TransportError,
};
use hoverguard_runtime::LoopId;
use hoverguard_schemas::{Sample, LIMITS};
use std::sync::Mutex;

/// The handoffs between nodes of one service, made before their threads
/// start and taken by the ports that use them.
#[derive(Default)]
pub(crate) struct Cells {
    writers: Mutex<Vec<(&'static str, CellWriter)>>,
    readers: Mutex<Vec<(&'static str, &'static str, CellReader)>>,
}

impl Cells {
    /// One handoff per stream whose producer and consumer share `service`
    /// (the first such consumer; others read shared memory).
    pub(crate) fn for_service(g: &Graph, service: &str) -> Self {
        let c = Cells::default();
        for e in g.edges() {
            let (p, k) = (&g.nodes[e.producer], &g.nodes[e.consumer]);
            if p.service != service || k.service != service {
                continue;
            }
            let mut w = c.writers.lock().expect("cells");
            if w.iter().any(|(s, _)| *s == e.stream) {
                continue;
            }
            let (tx, rx) = tick_cell(sample_words(stream_size(g, e.stream)));
            w.push((e.stream, tx));
            c.readers
                .lock()
                .expect("cells")
                .push((e.stream, k.name, rx));
        }
        c
    }

    fn writer(&self, stream: &str) -> Option<CellWriter> {
        let mut w = self.writers.lock().expect("cells");
        let i = w.iter().position(|(s, _)| *s == stream)?;
        Some(w.swap_remove(i).1)
    }

    fn reader(&self, stream: &str, consumer: &str) -> Option<CellReader> {
        let mut r = self.readers.lock().expect("cells");
        let i = r
            .iter()
            .position(|(s, c, _)| *s == stream && *c == consumer)?;
        Some(r.swap_remove(i).2)
    }
}

fn stream_size(g: &Graph, stream: &str) -> usize {
    g.producer(stream)
        .and_then(|p| g.nodes[p].kind.output_size(stream))
        .unwrap_or(0)
}

fn sample_words(bytes: usize) -> usize {
    bytes.div_ceil(8)
}

fn to_words<T: Sample>(v: &T, words: &mut [u64]) {
    let b = bytemuck::bytes_of(v);
    bytemuck::cast_slice_mut::<u64, u8>(words)[..b.len()].copy_from_slice(b);
}

fn from_words<T: Sample>(words: &[u64]) -> T {
    bytemuck::pod_read_unaligned(&bytemuck::cast_slice::<u64, u8>(words)[..size_of::<T>()])
}

/// Makes the ports of one node thread.
pub struct PortMaker<'a> {
    pub(crate) host: &'a Host,
    pub(crate) transport: &'a Transport,
    pub(crate) node: &'static str,
}

impl PortMaker<'_> {
    pub fn input<T: Sample>(&self) -> Result<InPort<T>> {
        let g = &self.host.graph;
        let p = g
            .producer(T::NAME)
            .ok_or_else(|| anyhow!("stream `{}` has no producer in the graph", T::NAME))?;
        let producer = &g.nodes[p];
        let src = match self.host.cells.reader(T::NAME, self.node) {
            Some(rx) => {
                rx.register();
                Src::Local(Box::new(Local {
                    rx,
                    words: vec![0; sample_words(size_of::<T>())],
                    value: T::default(),
                    tick: None,
                    waited: LatencyHist::new(),
                    transport: LatencyHist::new(),
                }))
            }
            None => Src::Shm(Box::new(
                self.transport.subscriber::<T>(LIMITS.control_buffer)?,
            )),
        };
        Ok(InPort {
            src,
            producer: self.host.schedule.id(producer.name)?,
            lead: producer.kind.lead(),
            age: LatencyHist::new(),
            late: 0,
            held: 0,
        })
    }

    pub fn output<T: Sample>(&self) -> Result<OutPort<T>> {
        let faults = link_faults(self.host, T::NAME);
        for f in &faults {
            eprintln!(
                "{}: transport fault {:?} on `{}`, ticks {}..={}, probability {}",
                self.node,
                f.kind,
                T::NAME,
                f.first,
                f.last,
                f.probability
            );
        }
        Ok(OutPort {
            publisher: self.transport.publisher::<T>()?,
            local: self
                .host
                .cells
                .writer(T::NAME)
                .map(|w| (w, vec![0; sample_words(size_of::<T>())])),
            faults,
            last_tick: None,
            injected: [0; 4],
        })
    }
}

enum Src<T: Sample> {
    Shm(Box<Subscriber<T>>),
    Local(Box<Local<T>>),
}

/// An input from a node of the same service, through the tick handoff.
struct Local<T> {
    rx: CellReader,
    words: Vec<u64>,
    value: T,
    tick: Option<u64>,
    waited: LatencyHist,
    transport: LatencyHist,
}

/// One input of a node: tick-addressed waits under the scenario's policy,
/// with misses and data age recorded.
pub struct InPort<T: Sample> {
    src: Src<T>,
    producer: LoopId,
    lead: u64,
    /// Publish → use.
    pub age: LatencyHist,
    /// Samples that came after the consumer's deadline.
    pub late: u64,
    /// Ticks on which an older sample was used instead (policy `hold`).
    pub held: u64,
}

impl<T: Sample> InPort<T> {
    /// Waits for the sample in force at tick `k`; `between` runs between
    /// waits (heartbeat, connection updates) and returns true to stop.
    pub fn wait(
        &mut self,
        h: &Host,
        r: &Release,
        k: u64,
        between: &mut dyn FnMut() -> bool,
    ) -> Result<()> {
        let want = crate::graph::tick_in_force(&h.schedule, self.producer, self.lead, k);
        let policy = h.policy(r);
        // under `hold` a wait ends a tenth of a tick before the deadline, so
        // that the release still makes it with the held value
        let by = match policy {
            LatePolicy::Hold => r
                .deadline_ns
                .saturating_sub(h.schedule.base_ns() / 10)
                .max(r.woke_ns),
            LatePolicy::Wait { .. } => r.deadline_ns,
        };
        let publish_ns = match &mut self.src {
            Src::Shm(sub) => {
                let got = sub.wait_tick(want, by, policy, between)?;
                self.late += got.late as u64;
                self.held += got.held as u64;
                got.value.header().publish_ns
            }
            Src::Local(l) => {
                let Local {
                    rx,
                    words,
                    value,
                    tick,
                    waited,
                    transport,
                } = &mut **l;
                if *tick != Some(want) {
                    let t0 = monotonic_ns();
                    let limit = match policy {
                        LatePolicy::Hold => by,
                        LatePolicy::Wait { give_up_ns } => give_up_ns,
                    };
                    match rx.wait_for(want, limit, between, words) {
                        Handoff::Ready => {
                            let now = monotonic_ns();
                            *value = from_words(words);
                            *tick = Some(want);
                            self.late += (now > r.deadline_ns) as u64;
                            waited.record(now - t0);
                            transport.record(now.saturating_sub(value.header().publish_ns));
                        }
                        Handoff::Stopped => {
                            return Err(TransportError::Stopped { stream: T::NAME }.into())
                        }
                        Handoff::Lost { oldest } => match policy {
                            LatePolicy::Hold => {
                                self.late += 1;
                                self.held += 1;
                            }
                            LatePolicy::Wait { .. } => {
                                return Err(anyhow!(
                                    "`{}` of tick {want} was overwritten in the in-process handoff (oldest held: tick {oldest})",
                                    T::NAME
                                ))
                            }
                        },
                        Handoff::TimedOut => match policy {
                            // keep the value in force and go on
                            LatePolicy::Hold => {
                                self.late += 1;
                                self.held += 1;
                            }
                            LatePolicy::Wait { .. } => {
                                return Err(TransportError::Silent {
                                    stream: T::NAME,
                                    tick: want,
                                    waited_ms: (monotonic_ns() - r.woke_ns) / 1_000_000,
                                }
                                .into())
                            }
                        },
                    }
                }
                value.header().publish_ns
            }
        };
        self.age.record(monotonic_ns().saturating_sub(publish_ns));
        Ok(())
    }

    /// The sample in use, borrowed.
    pub fn get(&self) -> &T {
        match &self.src {
            Src::Shm(sub) => sub.current(),
            Src::Local(l) => &l.value,
        }
    }

    /// (samples from a new incarnation of the producer, seq gaps within one).
    pub fn restarts_and_gaps(&self) -> (u64, u64) {
        match &self.src {
            Src::Shm(sub) => (sub.restarts_seen, sub.gaps),
            Src::Local(_) => (0, 0),
        }
    }

    /// Samples whose checksum failed, and stale ones, dropped unused.
    pub fn rejected(&self) -> (u64, u64) {
        match &self.src {
            Src::Shm(sub) => (sub.corrupt, sub.stale),
            Src::Local(_) => (0, 0),
        }
    }

    /// (publish → receive, wait) histograms.
    pub fn hists(&self) -> (&LatencyHist, &LatencyHist) {
        match &self.src {
            Src::Shm(sub) => (&sub.transport, &sub.wait),
            Src::Local(l) => (&l.transport, &l.waited),
        }
    }
}

/// One output of a node: loans from shared memory; a copy goes to the
/// in-process handoff when a node of the same service reads it. The
/// scenario's transport faults on its stream are injected here, so that no
/// node knows of them.
pub struct OutPort<T: Sample> {
    publisher: Publisher<T>,
    local: Option<(CellWriter, Vec<u64>)>,
    faults: Vec<LinkFault>,
    /// The tick last sent, which a `stale` fault repeats.
    last_tick: Option<u64>,
    /// Samples dropped, corrupted, sent stale and duplicated so far.
    pub injected: [u64; 4],
}

/// A transport fault on one stream: its window in ticks, its probability
/// and its kind.
#[derive(Clone, Debug)]
struct LinkFault {
    index: u64,
    seed: u64,
    first: u64,
    last: u64,
    probability: f64,
    kind: LinkKind,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum LinkKind {
    Drop,
    Corrupt(u32),
    Stale,
    Duplicate,
}

/// A uniform draw in [0, 1) from (seed, fault, tick, lane) alone, so that a
/// restarted publisher draws what the first one would have (SplitMix64).
fn draw(seed: u64, fault: u64, tick: u64, lane: u64) -> f64 {
    let mut z = seed
        ^ fault.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ tick.wrapping_mul(0xBF58_476D_1CE4_E5B9)
        ^ lane.wrapping_mul(0x94D0_49BB_1331_11EB);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The transport faults of `stream` in the scenario.
fn link_faults(h: &Host, stream: &str) -> Vec<LinkFault> {
    let tick_s = h.scenario.tick_s();
    let t = |x: f64| (x / tick_s).round().max(0.0) as u64;
    h.scenario
        .faults
        .iter()
        .enumerate()
        .filter(|(_, f)| f.target == Target::Stream(stream.to_string()))
        .filter_map(|(i, f)| {
            let (start, end, kind) = match f.spec {
                FaultSpec::Drop { start, end } => (start, end, LinkKind::Drop),
                FaultSpec::Corrupt { start, end, bits } => (start, end, LinkKind::Corrupt(bits)),
                FaultSpec::Stale { start, end } => (start, end, LinkKind::Stale),
                FaultSpec::Duplicate { start, end } => (start, end, LinkKind::Duplicate),
                _ => return None,
            };
            Some(LinkFault {
                index: i as u64,
                seed: h.seed,
                first: t(start),
                last: t(end),
                probability: f.probability.unwrap_or(1.0),
                kind,
            })
        })
        .collect()
}

impl<T: Sample> OutPort<T> {
    pub fn loan(&mut self) -> Result<Loan<T>, TransportError> {
        self.publisher.loan()
    }

    /// Delivers history to subscribers that connected since the last send.
    pub fn update_connections(&self) {
        self.publisher.update_connections();
    }

    /// The transport faults acting on the sample of `tick`.
    fn faults_at(&self, tick: u64) -> impl Iterator<Item = &LinkFault> + '_ {
        self.faults.iter().filter(move |f| {
            (f.first..=f.last).contains(&tick)
                && (f.probability >= 1.0 || draw(f.seed, f.index, tick, 0) < f.probability)
        })
    }

    /// Stamps and sends a written loan as the sample of `tick`, with the
    /// stream's transport faults.
    pub fn send(&mut self, tick: u64, mut loan: Loan<T>) -> Result<u64, TransportError> {
        if self.faults.is_empty() {
            let now = self.publisher.stamp(tick, &mut loan)?;
            if let Some((w, words)) = &mut self.local {
                to_words(&*loan, words);
                w.publish(tick, words);
            }
            self.publisher.transmit(loan)?;
            return Ok(now);
        }
        let (mut dropped, mut stale, mut dup, mut flip) = (false, false, false, None);
        for f in self.faults_at(tick) {
            match f.kind {
                LinkKind::Drop => dropped = true,
                LinkKind::Stale => stale = true,
                LinkKind::Duplicate => dup = true,
                LinkKind::Corrupt(bits) => flip = Some((bits, f.seed, f.index)),
            }
        }
        if dropped {
            // lost on the way: its sequence number is spent, so the
            // consumers see the gap
            self.injected[0] += 1;
            self.last_tick = Some(tick);
            return self.publisher.stamp(tick, &mut loan);
        }
        // stale: the previous tick's header again, which no consumer takes
        let t = match (stale, self.last_tick) {
            (true, Some(prev)) => {
                self.injected[2] += 1;
                prev
            }
            _ => tick,
        };
        let now = self.publisher.stamp(t, &mut loan)?;
        if let Some((bits, seed, index)) = flip {
            // after the checksum: bits of the payload, past the header
            let head = size_of::<hoverguard_schemas::Header>();
            let bytes = bytemuck::bytes_of_mut(&mut *loan);
            let n = (bytes.len() - head) * 8;
            for b in 0..bits as u64 {
                let i = ((draw(seed, index, tick, 1 + b) * n as f64) as usize).min(n - 1);
                bytes[head + i / 8] ^= 1 << (i % 8);
            }
            self.injected[1] += 1;
        } else if let Some((w, words)) = &mut self.local {
            // the in-process handoff has no checksum: a corrupt sample skips it
            to_words(&*loan, words);
            w.publish(t, words);
        }
        let copy = *loan;
        self.publisher.transmit(loan)?;
        if dup {
            let mut again = self.publisher.loan()?;
            *again = copy;
            self.publisher.transmit(again)?;
            self.injected[3] += 1;
        }
        if t == tick {
            self.last_tick = Some(tick);
        }
        Ok(now)
    }
}
