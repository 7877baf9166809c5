//! A node's ports in a process. An input is borrowed from the sample in
//! shared memory (or, from a node of the same service, copied out of the
//! in-process tick handoff); an output is the loan itself, written in place
//! by the node's step and then stamped and sent.

use super::error::ProcessError;
use super::host::{sample_words, Host, StreamReport};
use crate::link::{link_faults, LinkFault, LinkKind};
use crate::rng::draw;
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::handoff::{CellReader, CellWriter, Handoff};
use hoverguard_runtime::hist::LatencyHist;
use hoverguard_runtime::periodic::Release;
use hoverguard_runtime::record::NO_SAMPLE;
use hoverguard_runtime::transport::{
    LatePolicy, Loan, Publisher, Subscriber, Transport, TransportError,
};
use hoverguard_runtime::LoopId;
use hoverguard_schemas::{Sample, LIMITS};

fn to_words<T: Sample>(v: &T, words: &mut [u64]) {
    let b = bytemuck::bytes_of(v);
    bytemuck::cast_slice_mut::<u64, u8>(words)[..b.len()].copy_from_slice(b);
}

/// Overwrites `v` in place (a megabyte sample never crosses the stack).
fn from_words<T: Sample>(words: &[u64], v: &mut T) {
    bytemuck::bytes_of_mut(v)
        .copy_from_slice(&bytemuck::cast_slice::<u64, u8>(words)[..size_of::<T>()]);
}

/// Makes the ports of one node thread.
pub struct PortMaker<'a> {
    pub(crate) host: &'a Host,
    pub(crate) transport: &'a Transport,
    pub(crate) node: &'static str,
}

impl PortMaker<'_> {
    pub fn input<T: Sample>(&self) -> Result<InPort<T>, ProcessError> {
        let producer = self
            .host
            .stream_facts(T::NAME)
            .ok_or(ProcessError::NoProducer(T::NAME))?;
        let src = match self.host.cells.reader(T::NAME, self.node) {
            Some(rx) => {
                rx.register();
                Src::Local(Box::new(Local {
                    rx,
                    words: vec![0; sample_words(size_of::<T>())],
                    // SAFETY: a Sample is Pod: all-zero bytes are a valid
                    // one; zeroed on the heap, as a bulk sample would not
                    // fit the thread's stack
                    value: unsafe { Box::<T>::new_zeroed().assume_init() },
                    tick: None,
                    waited: LatencyHist::new(),
                    transport: LatencyHist::new(),
                }))
            }
            None => {
                let mut sub = self.transport.subscriber::<T>(LIMITS.control_buffer)?;
                sub.verify = self.host.scenario.mitigation.verify_checksum;
                if let Some(l) = self.host.loop_facts(self.node) {
                    sub.spin_up_to(l.spin_ns, l.spin_share_ppm);
                }
                Src::Shm(Box::new(sub))
            }
        };
        Ok(InPort {
            src,
            consumer: self.node,
            producer: self.host.schedule.id(producer.producer)?,
            lead: producer.lead,
            age: LatencyHist::new(),
            late: 0,
            held: 0,
            used: SeqLog::new(
                self.host,
                format!(
                    "{}.{}.{}.used",
                    self.host.service,
                    self.node,
                    hoverguard_schemas::file_stem(T::NAME)
                ),
            )?,
        })
    }

    pub fn output<T: Sample>(&self) -> Result<OutPort<T>, ProcessError> {
        let faults = link_faults(&self.host.scenario, T::NAME);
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
            seed: self.host.seed,
            last_tick: None,
            delayed: Default::default(),
            tick_ns: self.host.scenario.tick_ns,
            held_back: None,
            injected: [0; 6],
            corrupted: SeqLog::new(
                self.host,
                format!("{}.corrupted", hoverguard_schemas::file_stem(T::NAME)),
            )?,
            stale: SeqLog::new(
                self.host,
                format!("{}.stale", hoverguard_schemas::file_stem(T::NAME)),
            )?,
            record: self.host.record.clone().map(|r| (r, self.node)),
            faults,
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
    value: Box<T>,
    tick: Option<u64>,
    waited: LatencyHist,
    transport: LatencyHist,
}

/// One input of a node: tick-addressed waits under the scenario's policy,
/// with misses and data age recorded.
pub struct InPort<T: Sample> {
    src: Src<T>,
    /// The node that reads it.
    consumer: &'static str,
    producer: LoopId,
    lead: u64,
    /// Publish → use.
    pub age: LatencyHist,
    /// Samples that came after the consumer's deadline.
    pub late: u64,
    /// Ticks on which an older sample was used instead (policy `hold`).
    pub held: u64,
    /// Every sample a wait took from shared memory (the in-process handoff
    /// carries no corrupt, stale or duplicated sample), and its step's verdict.
    used: SeqLog,
}

/// A sample that did not come in time: under `hold` the value in force is
/// kept (counted late and held), under `wait` the flight ends with `e()`,
/// built only then.
fn missed(
    policy: LatePolicy,
    e: impl FnOnce() -> ProcessError,
    (late, held): (&mut u64, &mut u64),
) -> Result<(), ProcessError> {
    match policy {
        LatePolicy::Hold => {
            *late += 1;
            *held += 1;
            Ok(())
        }
        LatePolicy::Wait { .. } => Err(e()),
    }
}

impl<T: Sample> InPort<T> {
    /// Connects to its publishers now (shared memory only).
    pub fn update_connections(&self) {
        if let Src::Shm(sub) = &self.src {
            sub.update_connections();
        }
    }

    /// Waits for the sample in force at tick `k`; `between` runs between
    /// waits (heartbeat, connection updates) and returns true to stop.
    pub fn wait(
        &mut self,
        h: &Host,
        r: &Release,
        k: u64,
        between: &mut dyn FnMut() -> bool,
    ) -> Result<(), ProcessError> {
        let want = hoverguard_runtime::tick_in_force(&h.schedule, self.producer, self.lead, k);
        let policy = h.policy(r);
        // under `hold` a wait ends a tenth of a tick before the deadline, so
        // that the release still makes it with the held value
        let by = match policy {
            // under LET no later than the producer's LET's end and a margin
            // of a tenth of a tick: a sample not made by then is absent
            // (its producer sends none), and waiting past it would carry
            // the overrun on
            LatePolicy::Hold => {
                let tenth = h.schedule.base_ns() / 10;
                let let_by = h.let_end_ns(self.producer, self.lead, want);
                r.deadline_ns
                    .saturating_sub(tenth)
                    .min(let_by.saturating_add(tenth))
                    .max(r.woke_ns)
            }
            LatePolicy::Wait { .. } => r.deadline_ns,
        };
        let publish_ns = match &mut self.src {
            Src::Shm(sub) => {
                // the tick's class only for a spinning port: off the plain wait
                let release = sub.spins().then(|| (r.wake_ns, h.schedule.due_mask(k)));
                let got = sub.wait_tick_after(want, release, by, policy, between)?;
                self.late += got.late as u64;
                self.held += got.held as u64;
                if got.fresh {
                    self.used.took(got.value.header())?;
                }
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
                            from_words(words, &mut **value);
                            *tick = Some(want);
                            self.late += (now > r.deadline_ns) as u64;
                            waited.record(now - t0);
                            transport.record(now.saturating_sub(value.header().publish_ns));
                        }
                        Handoff::Stopped => {
                            return Err(TransportError::Stopped { stream: T::NAME }.into())
                        }
                        Handoff::Lost { oldest } => {
                            let lost = || ProcessError::Overwritten {
                                stream: T::NAME,
                                tick: want,
                                oldest,
                            };
                            missed(policy, lost, (&mut self.late, &mut self.held))?
                        }
                        Handoff::TimedOut => {
                            let silent = || {
                                TransportError::Silent {
                                    stream: T::NAME,
                                    tick: want,
                                    waited_ms: (monotonic_ns() - r.woke_ns) / 1_000_000,
                                }
                                .into()
                            };
                            missed(policy, silent, (&mut self.late, &mut self.held))?
                        }
                    }
                }
                value.header().publish_ns
            }
        };
        self.age.record(monotonic_ns().saturating_sub(publish_ns));
        self.record_hold(h, k, want);
        Ok(())
    }

    /// Tells the flight's record when release `k` uses another sample than
    /// the one in force, `want` (policy `hold`), or none yet.
    fn record_hold(&self, h: &Host, k: u64, want: u64) {
        let Some(rec) = &h.record else { return };
        let used = match &self.src {
            Src::Shm(sub) if sub.has_sample() => sub.current().header().tick,
            Src::Shm(_) => NO_SAMPLE,
            Src::Local(l) => l.tick.unwrap_or(NO_SAMPLE),
        };
        if used != want {
            rec.held(self.consumer, T::NAME, k, want, used);
        }
    }

    /// Logs this release's take, if any, with the step's verdict.
    pub fn stepped(&mut self, flagged: bool) -> Result<(), ProcessError> {
        self.used.stepped(flagged)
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
    /// Records this input's timing with its host, as `consumer`'s.
    pub fn record(&self, h: &Host, consumer: &str) -> Result<(), ProcessError> {
        let (transport, wait) = self.hists();
        let report = StreamReport {
            stream: T::NAME.to_string(),
            consumer: format!("{}.{consumer}", h.service),
            transport: transport.summary(),
            wait: wait.summary(),
            age: self.age.summary(),
            late: self.late,
            held: self.held,
            producer_restarts: self.restarts_and_gaps().0,
            seq_gaps: self.restarts_and_gaps().1,
            corrupt_rejected: self.rejected().0,
            stale_rejected: self.rejected().1,
            spin: match &self.src {
                Src::Shm(sub) => sub.spin_stats(),
                Src::Local(_) => None,
            },
        };
        h.record_stream(
            consumer,
            [("transport", transport), ("wait", wait), ("age", &self.age)],
            report,
        )
    }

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
    seed: u64,
    /// The tick last sent, which a `stale` fault repeats.
    last_tick: Option<u64>,
    /// Samples a `delay` holds, stamped, in order: (due tick, sample,
    /// corrupt), due as in the lockstep run ([`LinkFault::due_tick`]).
    delayed: std::collections::VecDeque<(u64, T, bool)>,
    tick_ns: u64,
    /// The sample a `reorder` holds back until the next one is sent.
    held_back: Option<T>,
    /// Samples dropped, corrupted, sent stale, duplicated, delayed and
    /// reordered so far, in [`LINK_KINDS`]' order.
    pub injected: [u64; 6],
    /// Every corrupted sample (`seqs/<stream>.corrupted`), and every one
    /// sent stale (`seqs/<stream>.stale`).
    corrupted: SeqLog,
    stale: SeqLog,
    /// The flight's record, and the publishing node: each fault that acts
    /// is told to it at its sample's tick.
    record: Option<(hoverguard_runtime::record::Recorder, &'static str)>,
}

/// The names of [`OutPort::injected`]'s counters.
const LINK_KINDS: [&str; 6] = ["drop", "corrupt", "stale", "duplicate", "delay", "reorder"];

/// The (incarnation, seq, tick) of samples one port sent or took, for the
/// harness's judge of what a consumer acted on (`docs/harness.md`). Each
/// line is appended as it happens, so that a SIGKILLed process's lines
/// survive; a restarted port appends to its predecessor's file. Kept only
/// when the scenario injects faults, whose flights the judge reads.
pub(crate) struct SeqLog {
    file: Option<(std::fs::File, std::path::PathBuf)>,
    /// The logging process's incarnation: a restarted consumer takes again
    /// what its predecessor took and did not finish, which is no duplicate.
    own: u32,
    /// A take waiting for its step's verdict (`used` logs only).
    pending: Option<(u32, u64, u64)>,
    /// The line being written, kept: no allocation a line on the loop's thread.
    line: String,
}

impl SeqLog {
    fn new(h: &Host, file: String) -> Result<Self, ProcessError> {
        let file = if h.scenario.faults.is_empty() {
            None
        } else {
            let dir = h.out.join("seqs");
            let path = dir.join(file);
            let open = std::fs::create_dir_all(&dir).and_then(|_| {
                std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&path)
            });
            match open {
                Ok(f) => Some((f, path)),
                Err(source) => return Err(ProcessError::Create { path, source }),
            }
        };
        Ok(Self {
            file,
            own: h.incarnation,
            pending: None,
            line: String::new(),
        })
    }

    /// Appends `line` in one write (O_APPEND: whole lines, even across a restart).
    fn append(&mut self, line: std::fmt::Arguments<'_>) -> Result<(), ProcessError> {
        let Some((f, path)) = &mut self.file else {
            return Ok(());
        };
        use std::fmt::Write as _;
        use std::io::Write as _;
        self.line.clear();
        // a String's fmt::Write cannot fail
        let _ = self.line.write_fmt(line);
        f.write_all(self.line.as_bytes())
            .map_err(|source| ProcessError::Write {
                path: path.clone(),
                source,
            })
    }

    /// A sample sent: `incarnation seq tick`.
    fn sent(&mut self, h: &hoverguard_schemas::Header) -> Result<(), ProcessError> {
        self.append(format_args!("{} {} {}\n", h.incarnation, h.seq, h.tick))
    }

    /// A sample taken by a wait, written once the step says whether it used
    /// a flagged reading of it ([`SeqLog::stepped`]).
    fn took(&mut self, h: &hoverguard_schemas::Header) -> Result<(), ProcessError> {
        self.stepped(false)?;
        if self.file.is_some() {
            self.pending = Some((h.incarnation, h.seq, h.tick));
        }
        Ok(())
    }

    /// `incarnation seq tick flagged own` of the take in wait, if any:
    /// `flagged` is 1 when the step used a reading its producer flagged
    /// invalid, `own` the consumer's incarnation.
    fn stepped(&mut self, flagged: bool) -> Result<(), ProcessError> {
        let own = self.own;
        match self.pending.take() {
            Some((i, q, t)) => self.append(format_args!("{i} {q} {t} {} {own}\n", flagged as u8)),
            None => Ok(()),
        }
    }
}

impl<T: Sample> Drop for OutPort<T> {
    fn drop(&mut self) {
        // what a delay still holds leaves now, late, rather than never
        if let Err(e) = self.release_delayed(0, true) {
            eprintln!("cannot send the delayed samples of `{}`: {e}", T::NAME);
        }
        if !self.faults.is_empty() {
            let n: Vec<String> = LINK_KINDS
                .iter()
                .zip(self.injected)
                .map(|(k, n)| format!("{k} {n}"))
                .collect();
            eprintln!("`{}`: transport faults injected: {}", T::NAME, n.join(", "));
        }
    }
}

impl<T: Sample> OutPort<T> {
    pub fn loan(&mut self) -> Result<Loan<T>, TransportError> {
        if T::NAME.starts_with(hoverguard_schemas::BULK_PREFIX) {
            // an image is rendered over its chunk: no pass writing defaults first
            self.publisher.loan_in_place()
        } else {
            self.publisher.loan()
        }
    }

    /// Delivers history to subscribers that connected since the last send.
    pub fn update_connections(&self) {
        self.publisher.update_connections();
    }

    /// The transport faults acting on the sample of `tick`, measurement `key`.
    fn faults_at(&self, tick: u64, key: u64) -> impl Iterator<Item = &LinkFault> + '_ {
        let seed = self.seed;
        self.faults.iter().filter(move |f| f.hits(seed, tick, key))
    }

    /// Stamps and sends a written loan as the sample of `tick`, with the
    /// stream's transport faults.
    pub fn send(&mut self, tick: u64, mut loan: Loan<T>) -> Result<u64, ProcessError> {
        if self.faults.is_empty() {
            let now = self.publisher.stamp(tick, &mut loan)?;
            self.deliver(loan, false)?;
            return Ok(now);
        }
        let (mut dropped, mut stale, mut dup, mut flip) = (false, false, false, None);
        let (mut delay, mut reorder) = (None, false);
        let key = loan.link_key(tick);
        for f in self.faults_at(tick, key) {
            if let Some((rec, node)) = &self.record {
                rec.fault(node, f.kind.name(), tick);
            }
            match f.kind {
                LinkKind::Drop => dropped = true,
                LinkKind::Stale => stale = true,
                LinkKind::Duplicate => dup = true,
                LinkKind::Corrupt(bits) => flip = Some((bits, f.index)),
                LinkKind::Delay(..) => {
                    let ns = f.delay_ns(self.seed, key);
                    delay = Some(delay.unwrap_or(0).max(ns));
                }
                LinkKind::Reorder => reorder = true,
            }
        }
        if dropped {
            // lost on the way: its sequence number is spent, so the
            // consumers see the gap
            self.injected[0] += 1;
            self.last_tick = Some(tick);
            let now = self.publisher.stamp(tick, &mut loan)?;
            self.release_delayed(tick, false)?;
            return Ok(now);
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
        if t == tick {
            self.last_tick = Some(tick);
        } else {
            self.stale.sent(loan.header())?;
        }
        let corrupt = flip.is_some();
        if let Some((bits, index)) = flip {
            // after the checksum: bits of the payload, past the header
            let head = size_of::<hoverguard_schemas::Header>();
            let bytes = bytemuck::bytes_of_mut(&mut *loan);
            let n = (bytes.len() - head) * 8;
            for b in 0..bits as u64 {
                let i = ((draw(self.seed, index, tick, 1 + b) * n as f64) as usize).min(n - 1);
                bytes[head + i / 8] ^= 1 << (i % 8);
            }
            self.injected[1] += 1;
            self.corrupted.sent(loan.header())?;
        }
        let copy = *loan;
        if let Some(d) = delay {
            // in order: never due before what is already held
            self.injected[4] += 1;
            let after = self.delayed.back().map_or(0, |x| x.0);
            let due = LinkFault::due_tick(d, self.tick_ns, tick, after);
            self.delayed.push_back((due, copy, corrupt));
            drop(loan);
            self.release_delayed(tick, false)?;
            return Ok(now);
        }
        // what was delayed and is due goes first
        self.release_delayed(tick, false)?;
        if reorder && self.held_back.is_none() {
            self.injected[5] += 1;
            self.held_back = Some(copy);
            return Ok(now);
        }
        self.deliver(loan, corrupt)?;
        if dup {
            let mut again = self.publisher.loan()?;
            *again = copy;
            self.publisher.transmit(again)?;
            self.injected[3] += 1;
        }
        if let Some(late) = self.held_back.take() {
            // after the newer one: stale on arrival
            let mut l = self.publisher.loan()?;
            *l = late;
            self.publisher.transmit(l)?;
        }
        Ok(now)
    }

    /// Sends a stamped sample, and to the in-process handoff unless corrupt
    /// (the handoff has no checksum).
    fn deliver(&mut self, loan: Loan<T>, corrupt: bool) -> Result<(), TransportError> {
        if !corrupt {
            if let Some((w, words)) = &mut self.local {
                to_words(&*loan, words);
                w.publish(loan.header().tick, words);
            }
        }
        self.publisher.transmit(loan)
    }

    /// Sends the delayed samples due by `tick` (all of them with `all`).
    fn release_delayed(&mut self, tick: u64, all: bool) -> Result<(), TransportError> {
        while self.delayed.front().is_some_and(|x| all || x.0 <= tick) {
            let Some((_, s, corrupt)) = self.delayed.pop_front() else {
                break;
            };
            let mut l = self.publisher.loan()?;
            *l = s;
            self.deliver(l, corrupt)?;
        }
        Ok(())
    }
}
