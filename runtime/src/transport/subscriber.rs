//! A stream's subscriber: it sleeps on its listener until the sample of
//! the tick it needs arrives, under the late policy.

use crate::clock::monotonic_ns;
use crate::hist::LatencyHist;
use hoverguard_schemas::Sample;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use rustix::event::{PollFd, PollFlags, Timespec};
use rustix::io::Errno;
use std::os::fd::BorrowedFd;

use super::error::*;
use super::spin::{SpinBudget, SpinLearner, SpinStats};

/// What to do when the sample of a tick is late.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LatePolicy {
    /// Keep waiting (the result stays deterministic); give up only after `give_up_ns`.
    Wait { give_up_ns: u64 },
    /// Use the last sample received and go on, as a flight must.
    Hold,
}

/// The outcome of waiting for one tick: the sample, borrowed from shared
/// memory (or the subscriber's default when nothing ever came).
#[derive(Clone, Copy, Debug)]
pub struct Received<'a, T> {
    pub value: &'a T,
    /// The sample came after the deadline (a deadline miss).
    pub late: bool,
    /// `value` is an older sample held because the wanted one did not come.
    pub held: bool,
    /// `value` was taken from the queue by this wait, not kept from an
    /// earlier one: what the harness logs as used, once per take.
    pub fresh: bool,
}

/// How a spinning consumer's wait went so far (see [`SpinStats`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum How {
    /// Not yet slept: the sample was there at the first look.
    There,
    Learning,
    /// Asleep to the window's start.
    ToWindow,
    Early,
    AtStart,
    Hit,
    Fallback,
    OverBudget,
}

enum Drained {
    Found,
    /// A later tick came first: the wanted one was overwritten or never sent.
    Ahead {
        got: u64,
    },
    Empty,
}

type IoxSample<T> = iceoryx2::sample::Sample<ipc::Service, T, ()>;

/// Whether a sample of header `h` is stale beside the one in use,
/// `current` (its tick and incarnation): of the same incarnation of its
/// publisher and no newer (a transport fault's stale copy, a duplicate, a
/// delayed one overtaken). Every consumer refuses it; a new incarnation's
/// sample never is.
pub fn is_stale(current: Option<(u64, u32)>, h: &hoverguard_schemas::Header) -> bool {
    current.is_some_and(|(tick, inc)| h.tick <= tick && h.incarnation == inc)
}

pub struct Subscriber<T: Sample> {
    pub(super) subscriber: IoxSubscriber<ipc::Service, T, ()>,
    pub(super) listener: Listener<ipc::Service>,
    /// The sample in use, still in shared memory.
    pub(super) last: Option<IoxSample<T>>,
    /// A sample of a later tick than the one waited for, kept for its tick.
    pub(super) ahead: Option<IoxSample<T>>,
    /// The sample that was current before `last`: released at the start of
    /// the next wait, not while a new sample is being taken (off the
    /// receive path; iceoryx2's release is an atomic queue push).
    pub(super) retired: Option<IoxSample<T>>,
    /// (tick, incarnation) of `last`, kept here: reading them from the
    /// sample would fetch a shared-memory line on every receive.
    pub(super) current: Option<(u64, u32)>,
    /// What a consumer holds before any sample came.
    pub(super) fallback: Box<T>,
    pub(super) version: u32,
    pub(super) stream: &'static str,
    /// (incarnation, seq) of the last sample taken.
    pub(super) origin: Option<(u32, u64)>,
    /// Samples that came from a new incarnation of their publisher.
    pub restarts_seen: u64,
    /// Samples whose seq skipped within one incarnation.
    pub gaps: u64,
    /// Samples whose checksum failed: dropped, never acted on.
    pub corrupt: u64,
    /// Whether checksums are checked; off only for a fault-injection
    /// harness's twin that shows what the check prevents.
    pub verify: bool,
    /// Samples of a tick no newer than the one in use, from the same
    /// incarnation: dropped, never acted on.
    pub stale: u64,
    /// Publish → receive latency of samples that woke a waiting consumer
    /// (a sample already waiting when the consumer looks has an age, not a transport time).
    pub transport: LatencyHist,
    pub(super) waited: bool,
    /// Samples made current so far (a take of a duplicate counts again).
    pub(super) takes: u64,
    /// How long each wait for a tick lasted.
    pub wait: LatencyHist,
    /// The spin windows' learners and their counts, when spinning is on.
    pub(super) spin: Option<Box<Spin>>,
}

/// A spinning subscriber's learners, one per class of tick, and its counts.
pub(super) struct Spin {
    max_ns: u64,
    classes: Vec<(u64, SpinLearner)>,
    budget: SpinBudget,
    stats: SpinStats,
}

/// Classes of tick learnt at most (a flight graph has a handful).
const MAX_CLASSES: usize = 16;

impl<T: Sample> Subscriber<T> {
    /// Whether any sample came yet (else [`Subscriber::current`] is zeroed).
    pub fn has_sample(&self) -> bool {
        self.last.is_some()
    }

    /// The sample in use: the last one received, borrowed.
    pub fn current(&self) -> &T {
        self.last.as_ref().map_or(&self.fallback, |s| s.payload())
    }

    /// Connects to the publishers that came since the last receive, so that
    /// the first receive maps no segment (done before the epoch).
    pub fn update_connections(&self) {
        let _ = self.subscriber.update_connections();
    }

    /// The next sample in the queue, unchecked.
    fn receive_raw(&mut self) -> Result<Option<IoxSample<T>>, TransportError> {
        self.subscriber
            .receive()
            .map_err(|e| TransportError::Receive {
                stream: self.stream,
                what: "receive",
                source: e.into(),
            })
    }

    /// The next received sample, if any, still in shared memory.
    fn receive_one(&mut self) -> Result<Option<IoxSample<T>>, TransportError> {
        loop {
            let Some(s) = self.receive_raw()? else {
                return Ok(None);
            };
            let h = *s.payload().header();
            // another schema version has another layout: refused, not "corrupt"
            if self.verify
                && h.schema_version == self.version
                && h.checksum != hoverguard_schemas::checksum(s.payload())
            {
                // released before the next is taken: a run of corrupt
                // samples never holds more than one borrow
                drop(s);
                self.corrupt += 1;
                continue;
            }
            match self.origin {
                Some((inc, _)) if inc != h.incarnation => self.restarts_seen += 1,
                Some((_, seq)) if h.seq != seq + 1 => self.gaps += 1,
                _ => {}
            }
            self.origin = Some((h.incarnation, h.seq));
            return Ok(Some(s));
        }
    }

    pub fn stream(&self) -> &'static str {
        self.stream
    }

    /// A sample of another schema version is refused, naming both.
    fn check_version(&self, s: &IoxSample<T>) -> Result<(), TransportError> {
        let h = s.payload().header();
        if h.schema_version != self.version {
            return Err(TransportError::SampleVersion {
                stream: self.stream,
                tick: h.tick,
                got: h.schema_version,
                want: self.version,
            });
        }
        Ok(())
    }

    /// Version, then the fields a consumer reads.
    fn check(&self, s: &IoxSample<T>) -> Result<(), TransportError> {
        self.check_version(s)?;
        let v = s.payload();
        let h = v.header();
        v.validate().map_err(|field| TransportError::NonFinite {
            stream: self.stream,
            tick: h.tick,
            field,
        })
    }

    /// Takes received samples up to `tick`, each checked; the one of `tick`
    /// becomes current. A later one is kept aside, and the current one stays.
    fn drain_until(&mut self, tick: u64) -> Result<Drained, TransportError> {
        loop {
            let s = match self.ahead.take() {
                Some(s) => s,
                None => {
                    let Some(s) = self.receive_one()? else {
                        return Ok(Drained::Empty);
                    };
                    if self.waited {
                        // it arrived while we slept on the listener: publish → receive
                        self.transport
                            .record(monotonic_ns().saturating_sub(s.payload().header().publish_ns));
                    }
                    self.check(&s)?;
                    s
                }
            };
            let t = s.payload().header().tick;
            if t > tick {
                self.ahead = Some(s);
                return Ok(Drained::Ahead { got: t });
            }
            if self.drop_if_stale(&s) {
                continue;
            }
            let h = s.payload().header();
            self.current = Some((h.tick, h.incarnation));
            self.takes += 1;
            self.retired = self.last.replace(s);
            if t == tick {
                return Ok(Drained::Found);
            }
        }
    }

    /// The sample of `tick` if it has come, without sleeping: a busy-polling
    /// consumer on a CPU of its own calls it in a loop.
    pub fn try_tick(&mut self, tick: u64) -> Result<Option<&T>, TransportError> {
        self.waited = false;
        self.retired = None;
        if self.current_tick() != Some(tick) {
            match self.drain_until(tick)? {
                Drained::Found => {}
                Drained::Ahead { got } => {
                    return Err(TransportError::Lost {
                        stream: self.stream,
                        wanted: tick,
                        got,
                    })
                }
                Drained::Empty => return Ok(None),
            }
        }
        Ok(Some(self.current()))
    }

    /// Consumes the wake-ups waiting on the listener: a busy-polling
    /// consumer, which never sleeps on it, calls it off its timed path.
    pub fn clear_notifications(&self) -> Result<(), TransportError> {
        self.listener
            .try_wait(|_| {})
            .map(|_| ())
            .map_err(|e| TransportError::Receive {
                stream: self.stream,
                what: "clear the listener",
                source: e.into(),
            })
    }

    /// Waits for the sample of `tick`. Past `deadline_ns` (CLOCK_MONOTONIC) the
    /// sample is a deadline miss, handled by `policy`. `between` runs before
    /// each sleep of at most 10 ms (heartbeats, connection updates) and
    /// returns true to stop, so that a stop request never leaves the caller hanging.
    pub fn wait_tick(
        &mut self,
        tick: u64,
        deadline_ns: u64,
        policy: LatePolicy,
        between: &mut dyn FnMut() -> bool,
    ) -> Result<Received<'_, T>, TransportError> {
        self.wait_tick_after(tick, None, deadline_ns, policy, between)
    }

    /// As [`Subscriber::wait_tick`], for a consumer released at `release`'s
    /// time (its planned wake-up), on a tick of its class (the slower loops
    /// due then, [`crate::Schedule::due_mask`]): with spinning on
    /// ([`Subscriber::spin_up_to`]), it sleeps to the window learnt for that
    /// class, polls the queue inside it, and past it sleeps on the event.
    pub fn wait_tick_after(
        &mut self,
        tick: u64,
        release: Option<(u64, u64)>,
        deadline_ns: u64,
        policy: LatePolicy,
        between: &mut dyn FnMut() -> bool,
    ) -> Result<Received<'_, T>, TransportError> {
        let stream = self.stream;
        self.retired = None;
        let t0 = monotonic_ns();
        self.waited = false;
        let before = self.takes;
        if self.current_tick() == Some(tick) {
            self.wait.record(1);
            return Ok(self.received(false, false, before));
        }
        let mut window = self.window_at(release);
        let mut how = How::There;
        loop {
            let spin_end = window.filter(|&(s, e)| (s..e).contains(&monotonic_ns()));
            let found = match spin_end {
                Some((_, end)) => self.spin_until(tick, end.min(deadline_ns), &mut how)?,
                None => self.drain_until(tick)?,
            };
            if how == How::OverBudget {
                // the rest of this wait sleeps on the event
                window = None;
            }
            match found {
                Drained::Found => {
                    let now = monotonic_ns();
                    self.wait.record(now - t0);
                    self.learn(release, how);
                    return Ok(self.received(now > deadline_ns, false, before));
                }
                Drained::Ahead { got } => {
                    return match (policy, self.last.is_some()) {
                        (LatePolicy::Hold, true) => Ok(self.received(true, true, before)),
                        _ => Err(TransportError::Lost {
                            stream,
                            wanted: tick,
                            got,
                        }),
                    };
                }
                Drained::Empty => {}
            }
            if between() {
                return Err(TransportError::Stopped { stream });
            }
            // after `between`, which may take a connection update's time
            let now = monotonic_ns();
            let limit = match policy {
                LatePolicy::Hold => deadline_ns,
                LatePolicy::Wait { give_up_ns } => give_up_ns.max(deadline_ns),
            };
            if now >= limit {
                self.wait.record(now - t0);
                return match policy {
                    // the last sample, or the default before any came
                    LatePolicy::Hold => Ok(self.received(true, true, before)),
                    LatePolicy::Wait { .. } => Err(TransportError::Silent {
                        stream,
                        tick,
                        waited_ms: (now - t0) / 1_000_000,
                    }),
                };
            }
            // sleep on the event until a notification, at most 10 ms at a
            // time, and no later than the window's start
            let mut slice = (limit - now).min(10_000_000);
            let start = window.map(|w| w.0).filter(|&s| now < s);
            how = match (window, start) {
                (None, _) if how == How::OverBudget => How::OverBudget,
                (None, _) => How::Learning,
                (_, Some(s)) => {
                    slice = slice.min(s - now);
                    How::ToWindow
                }
                (Some(_), None) => How::Fallback,
            };
            let notified = self.sleep_on_listener(slice)?;
            self.waited = true;
            match (start, notified) {
                (Some(_), true) => how = How::Early,
                (Some(s), false) => self.woke_to_window(s),
                _ => {}
            }
        }
    }

    /// Spin windows of at most `max_ns` (0: never spin), learnt from this
    /// stream's arrivals, polling at most `share_ppm` millionths of the time
    /// ([`SpinBudget`], saved up to one window): for a consumer on another
    /// CPU than its producer.
    pub fn spin_up_to(&mut self, max_ns: u64, share_ppm: u64) {
        let stats = SpinStats {
            max_window_ns: max_ns,
            ..SpinStats::default()
        };
        self.spin = (max_ns > 0).then(|| {
            Box::new(Spin {
                max_ns,
                classes: Vec::new(),
                budget: SpinBudget::new(share_ppm, max_ns),
                stats,
            })
        });
    }

    /// Whether spinning is on ([`Subscriber::spin_up_to`]).
    pub fn spins(&self) -> bool {
        self.spin.is_some()
    }

    /// What the spinning did so far (`None`: it is off).
    pub fn spin_stats(&self) -> Option<SpinStats> {
        self.spin.as_ref().map(|b| b.stats)
    }

    /// The learnt window of a release at `release` (time, class), absolute.
    fn window_at(&self, release: Option<(u64, u64)>) -> Option<(u64, u64)> {
        let (r, class) = release?;
        let spin = self.spin.as_ref()?;
        let learner = spin.classes.iter().find(|c| c.0 == class)?;
        let (s, e) = learner.1.window()?;
        Some((r.saturating_add_signed(s), r.saturating_add_signed(e)))
    }

    /// Polls the queue until the sample of `tick` or something else came,
    /// or `end_ns` passed; its time counts as spun.
    fn spin_until(
        &mut self,
        tick: u64,
        end_ns: u64,
        how: &mut How,
    ) -> Result<Drained, TransportError> {
        let t0 = monotonic_ns();
        let want = end_ns.saturating_sub(t0);
        let granted = self.spin.as_mut().map_or(0, |b| b.budget.grant(t0, want));
        let end_ns = t0 + granted;
        // it arrives while we wait: its publish → receive is a transport time
        self.waited = true;
        let mut first = true;
        let r = loop {
            let d = self.drain_until(tick)?;
            if !matches!(d, Drained::Empty) || monotonic_ns() >= end_ns {
                break d;
            }
            first = false;
            std::hint::spin_loop();
        };
        if let Some(b) = &mut self.spin {
            let spun = monotonic_ns() - t0;
            b.stats.spun_ns += spun;
            b.budget.spent(spun);
        }
        *how = match (&r, first, *how) {
            (Drained::Empty, ..) if granted < want => How::OverBudget,
            (Drained::Empty, ..) => How::Fallback,
            (_, true, How::ToWindow | How::There) => How::AtStart,
            (_, true, h) => h,
            (_, false, _) => How::Hit,
        };
        Ok(r)
    }

    /// A sleep to the window starting at `start_ns` has ended: how late
    /// (not one cut short by the 10 ms slice or a signal). One lateness
    /// for every class: it is the CPU's, not the tick's.
    fn woke_to_window(&mut self, start_ns: u64) {
        let now = monotonic_ns();
        if let (Some(b), true) = (&mut self.spin, now >= start_ns) {
            b.classes
                .iter_mut()
                .for_each(|c| c.1.observe_wake(now - start_ns));
        }
    }

    /// Counts how the wait that found its sample went, and learns its arrival.
    fn learn(&mut self, release: Option<(u64, u64)>, how: How) {
        if self.spin.is_none() {
            return;
        }
        let publish = self.current().header().publish_ns;
        let Some(b) = &mut self.spin else { return };
        let Spin {
            max_ns,
            classes,
            stats: st,
            ..
        } = &mut **b;
        if let Some((r, class)) = release {
            let i = match classes.iter().position(|c| c.0 == class) {
                Some(i) => Some(i),
                None if classes.len() < MAX_CLASSES => {
                    classes.push((class, SpinLearner::new(*max_ns)));
                    Some(classes.len() - 1)
                }
                // more kinds of tick than kept: those never spin
                None => None,
            };
            if let Some(i) = i {
                classes[i].1.observe(publish as i64 - r as i64);
            }
        }
        let n = match how {
            How::There => return,
            How::Hit => &mut st.hits,
            How::AtStart => &mut st.at_start,
            How::Early | How::ToWindow => &mut st.early,
            How::Fallback => &mut st.fallback,
            How::Learning => &mut st.learning,
            How::OverBudget => &mut st.over_budget,
        };
        *n += 1;
        st.waits += 1;
    }

    /// Sleeps until the listener is notified or `slice_ns` passed, to the
    /// microsecond. Not iceoryx2's `timed_wait`: that is a socket receive
    /// time-out, which the kernel rounds up to whole jiffies (up to 4 ms late
    /// at HZ=250), so a `hold` wait meant to end before its deadline ended
    /// past it. `ppoll` sleeps on an hrtimer.
    fn sleep_on_listener(&self, slice_ns: u64) -> Result<bool, TransportError> {
        let stream = self.stream;
        // SAFETY: the descriptor lives as long as the listener and is only polled
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        // SAFETY: as above, borrowed only for this poll
        let fd = unsafe { BorrowedFd::borrow_raw(fd) };
        let mut p = [PollFd::from_borrowed_fd(fd, PollFlags::IN)];
        let ts = Timespec {
            tv_sec: (slice_ns / 1_000_000_000) as i64,
            tv_nsec: (slice_ns % 1_000_000_000) as i64,
        };
        // rustix polls with ppoll and the timespec as given
        let r = match rustix::event::poll(&mut p, Some(&ts)) {
            Ok(n) => n,
            Err(Errno::INTR) => 0,
            Err(e) => {
                return Err(TransportError::Receive {
                    stream,
                    what: "poll the listener",
                    source: std::io::Error::from(e).into(),
                });
            }
        };
        if r > 0 {
            // consume the notifications; the samples are taken by the caller
            self.listener
                .try_wait(|_| {})
                .map_err(|e| TransportError::Receive {
                    stream,
                    what: "wait on the listener",
                    source: e.into(),
                })?;
        }
        Ok(r > 0)
    }

    fn current_tick(&self) -> Option<u64> {
        self.current.map(|c| c.0)
    }

    /// A tick no newer than the one in use, from the same incarnation, is
    /// stale (a duplicate, a repeated header): counted, never acted on.
    fn drop_if_stale(&mut self, s: &IoxSample<T>) -> bool {
        let stale = is_stale(self.current, s.payload().header());
        self.stale += stale as u64;
        stale
    }

    fn received(&self, late: bool, held: bool, takes_before: u64) -> Received<'_, T> {
        Received {
            value: self.current(),
            late,
            held,
            fresh: self.takes != takes_before,
        }
    }

    /// Hands every sample received since the last call to `f`, borrowed in
    /// place (a monitor of megabyte images copies nothing); the last one
    /// stays current. Returns how many.
    pub fn drain_with(&mut self, mut f: impl FnMut(&T)) -> Result<usize, TransportError> {
        let _ = self.listener.try_wait(|_| {});
        let mut n = 0;
        if let Some(s) = self.ahead.take() {
            f(s.payload());
            n += 1;
            let h = s.payload().header();
            self.current = Some((h.tick, h.incarnation));
            self.last = Some(s);
        }
        while let Some(s) = self.receive_one()? {
            self.check_version(&s)?;
            f(s.payload());
            n += 1;
            let h = s.payload().header();
            self.current = Some((h.tick, h.incarnation));
            // the one before is released here: at most two held
            self.last = Some(s);
        }
        Ok(n)
    }

    /// Hands every received sample to `f` unchecked and releases it at once:
    /// the keeper's spool copies the bytes, and its reader judges them.
    pub fn drain_raw(&mut self, mut f: impl FnMut(&T)) -> Result<usize, TransportError> {
        let _ = self.listener.try_wait(|_| {});
        let mut n = 0;
        while let Some(s) = self.receive_raw()? {
            f(s.payload());
            n += 1;
        }
        Ok(n)
    }

    /// Copies of every sample received since the last call (for monitors,
    /// which keep a log); the last one stays current.
    pub fn drain(&mut self, out: &mut Vec<T>) -> Result<(), TransportError> {
        let _ = self.listener.try_wait(|_| {});
        if let Some(s) = self.ahead.take() {
            out.push(*s.payload());
            let h = s.payload().header();
            self.current = Some((h.tick, h.incarnation));
            self.last = Some(s);
        }
        while let Some(s) = self.receive_one()? {
            self.check_version(&s)?;
            out.push(*s.payload());
            let h = s.payload().header();
            self.current = Some((h.tick, h.incarnation));
            self.last = Some(s);
        }
        Ok(())
    }
}
