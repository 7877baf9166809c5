//! Typed publish/subscribe over iceoryx2 shared memory.
//!
//! Each stream is a publish-subscribe service paired with an event service:
//! the publisher loans a sample, writes it in place and sends it (no copy of
//! the payload), then notifies; a subscriber sleeps on its listener until the
//! sample of the tick it needs arrives. Every service is opened through one
//! builder with the limits of `hoverguard_schemas::LIMITS` and carries the
//! schema version as an attribute, so that a mismatch is refused at connection.

use crate::clock::monotonic_ns;
use crate::hist::LatencyHist;
use crate::space::RunSpace;
use hoverguard_schemas::{limits_of, Sample, LIMITS, SCHEMA_ATTRIBUTE};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::SemanticStringError;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue, AttributeVerifier};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use std::time::Duration;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum TransportError {
    #[error("cannot create iceoryx2 node `{node}` (this run's files are in {dir})")]
    Node {
        node: String,
        dir: String,
        source: Source,
    },
    #[error("stream `{stream}`: invalid service name `{name}`")]
    Name { stream: &'static str, name: String },
    #[error("stream `{stream}`: schema version {ours} here, but the service was created with version {theirs}; rebuild every process from the same source")]
    SchemaMismatch {
        stream: &'static str,
        ours: u32,
        theirs: String,
    },
    #[error("stream `{stream}`: the sample type does not match the existing service (layout or type name differs; schema version {ours} here)")]
    TypeMismatch { stream: &'static str, ours: u32 },
    #[error("stream `{stream}`: cannot open")]
    Open {
        stream: &'static str,
        source: Source,
    },
    #[error("stream `{stream}`: it allows {allowed} publisher(s) and has them; a control stream takes no second publisher while its owner lives")]
    PublisherTaken {
        stream: &'static str,
        allowed: usize,
    },
    #[error("stream `{stream}`: cannot create a {port}")]
    Port {
        stream: &'static str,
        port: &'static str,
        source: Source,
    },
    #[error("stream `{stream}`: cannot {what}")]
    Send {
        stream: &'static str,
        what: &'static str,
        source: Source,
    },
    #[error("stream `{stream}`: cannot {what}")]
    Receive {
        stream: &'static str,
        what: &'static str,
        source: Source,
    },
    #[error("stream `{stream}`: sample of tick {tick} has a non-finite `{field}`")]
    NonFinite {
        stream: &'static str,
        tick: u64,
        field: &'static str,
    },
    #[error(
        "stream `{stream}`: sample of tick {tick} carries schema version {got}, expected {want}"
    )]
    SampleVersion {
        stream: &'static str,
        tick: u64,
        got: u32,
        want: u32,
    },
    #[error("stream `{stream}`: the sample of tick {wanted} was lost (next received: tick {got}); the subscriber fell behind its buffer")]
    Lost {
        stream: &'static str,
        wanted: u64,
        got: u64,
    },
    #[error("stream `{stream}`: no sample for tick {tick} within {waited_ms} ms; is its producer alive?")]
    Silent {
        stream: &'static str,
        tick: u64,
        waited_ms: u64,
    },
    #[error("stopped while waiting on stream `{stream}`")]
    Stopped { stream: &'static str },
}

/// An iceoryx2 error, kept as the source of a [`TransportError`]: the
/// messages leave it out, and `{:#}` (anyhow) prints the chain.
pub type Source = Box<dyn std::error::Error + Send + Sync + 'static>;

/// One iceoryx2 node of a run: the factory of its ports.
pub struct Transport {
    node: Node<ipc::Service>,
    run: String,
    schema_version: u32,
    incarnation: u32,
}

impl Transport {
    /// `node_name` names this process in `iox2 node list`; `run` scopes every
    /// service name so that runs never meet.
    pub fn new(
        node_name: &str,
        space: &RunSpace,
        schema_version: u32,
    ) -> Result<Self, TransportError> {
        set_log_level(LogLevel::Error);

        let err = |source: Source| TransportError::Node {
            node: node_name.to_string(),
            dir: space.dir().display().to_string(),
            source,
        };
        let name: NodeName = node_name
            .try_into()
            .map_err(|e: SemanticStringError| err(e.into()))?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .config(space.config())
            .create::<ipc::Service>()
            .map_err(|e| err(e.into()))?;
        // the first node of a run made iceoryx2's world-writable counter segment
        space.restrict_segments();
        Ok(Self {
            node,
            run: space.run().to_string(),
            schema_version,
            incarnation: 0,
        })
    }

    /// Stamps `n` as the incarnation of every sample this node's publishers send.
    pub fn with_incarnation(mut self, n: u32) -> Self {
        self.incarnation = n;
        self
    }

    pub fn run(&self) -> &str {
        &self.run
    }

    pub fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn version_verifier(&self, stream: &'static str) -> Result<AttributeVerifier, TransportError> {
        let bad = |source: Source| TransportError::Open { stream, source };
        let key = AttributeKey::try_from(SCHEMA_ATTRIBUTE).map_err(|e| bad(e.into()))?;
        let value = AttributeValue::try_from(self.schema_version.to_string().as_str())
            .map_err(|e| bad(e.into()))?;
        AttributeVerifier::new()
            .require(&key, &value)
            .map_err(|e| bad(e.into()))
    }

    /// The schema version an existing service was created with.
    fn existing_version(&self, service: &ServiceName) -> String {
        let Ok(Some(d)) = ipc::Service::details(
            service,
            self.node.config(),
            MessagingPattern::PublishSubscribe,
        ) else {
            return "unknown".into();
        };
        let Ok(key) = AttributeKey::try_from(SCHEMA_ATTRIBUTE) else {
            return "unknown".into();
        };
        d.static_details
            .attributes()
            .key_value(&key, 0)
            .map(|v| v.to_string())
            .unwrap_or_else(|| "none".into())
    }

    fn open_pubsub<T: Sample>(
        &self,
        stream: &'static str,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        TransportError,
    > {
        let sname = hoverguard_schemas::service_name(&self.run, stream);
        let service: ServiceName = sname
            .as_str()
            .try_into()
            .map_err(|_| TransportError::Name {
                stream,
                name: sname.clone(),
            })?;
        let verifier = self.version_verifier(stream)?;
        let lim = limits_of(stream);

        let mut last = None;
        for _ in 0..50 {
            let r = self
                .node
                .service_builder(&service)
                .publish_subscribe::<T>()
                .max_publishers(lim.max_publishers)
                .max_subscribers(lim.max_subscribers)
                .max_nodes(LIMITS.max_nodes)
                .subscriber_max_buffer_size(lim.subscriber_max_buffer)
                .history_size(lim.history)
                .subscriber_max_borrowed_samples(lim.max_borrowed)
                .enable_safe_overflow(true)
                .open_or_create_with_attributes(&verifier);
            match r {
                Ok(f) => return Ok(f),
                Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                    PublishSubscribeOpenError::IncompatibleAttributes,
                )) => {
                    return Err(TransportError::SchemaMismatch {
                        stream,
                        ours: self.schema_version,
                        theirs: self.existing_version(&service),
                    })
                }
                Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                    PublishSubscribeOpenError::IncompatibleTypes,
                )) => {
                    return Err(TransportError::TypeMismatch {
                        stream,
                        ours: self.schema_version,
                    })
                }
                // another process is creating or removing the service right now
                Err(e) => {
                    last = Some(Source::from(e));
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
        Err(TransportError::Open {
            stream,
            source: last.unwrap_or_else(|| "no attempt was made".into()),
        })
    }

    fn open_event(
        &self,
        stream: &'static str,
        name: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, TransportError>
    {
        let service: ServiceName = name.try_into().map_err(|_| TransportError::Name {
            stream,
            name: name.to_string(),
        })?;
        let mut last = None;
        for _ in 0..50 {
            match self
                .node
                .service_builder(&service)
                .event()
                .max_listeners(LIMITS.max_listeners)
                .max_notifiers(LIMITS.max_notifiers)
                .max_nodes(LIMITS.max_nodes)
                .open_or_create()
            {
                Ok(f) => return Ok(f),
                Err(e) => {
                    last = Some(Source::from(e));
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
        Err(TransportError::Open {
            stream,
            source: last.unwrap_or_else(|| "no attempt was made".into()),
        })
    }

    pub fn publisher<T: Sample>(&self) -> Result<Publisher<T>, TransportError> {
        self.publisher_at(T::NAME)
    }

    /// A publisher of `T` samples on stream `stream` (a node's state stream,
    /// whose name is the node's).
    pub fn publisher_at<T: Sample>(
        &self,
        stream: &'static str,
    ) -> Result<Publisher<T>, TransportError> {
        let ps = self.open_pubsub::<T>(stream)?;
        let ev = self.open_event(stream, &hoverguard_schemas::event_name(&self.run, stream))?;
        let port = |port: &'static str| {
            move |source: Source| TransportError::Port {
                stream,
                port,
                source,
            }
        };
        // a restarted node may find its dead predecessor's slot still taken
        // for a moment: the launcher frees it while this process sets up
        let patience_ns = if self.incarnation > 0 {
            1_000_000_000
        } else {
            0
        };
        let t0 = monotonic_ns();
        let publisher = loop {
            match ps.publisher_builder().create() {
                Ok(p) => break p,
                Err(PublisherCreateError::ExceedsMaxSupportedPublishers)
                    if monotonic_ns() - t0 < patience_ns =>
                {
                    std::thread::sleep(Duration::from_millis(2));
                }
                Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                    return Err(TransportError::PublisherTaken {
                        stream,
                        allowed: limits_of(stream).max_publishers,
                    })
                }
                Err(e) => return Err(port("publisher")(e.into())),
            }
        };
        let notifier = ev
            .notifier_builder()
            .create()
            .map_err(|e| port("notifier")(e.into()))?;
        Ok(Publisher {
            publisher,
            notifier,
            seq: 0,
            version: self.schema_version,
            incarnation: self.incarnation,
            stream,
        })
    }

    /// A subscriber that buffers up to `buffer` samples (see `LIMITS`).
    pub fn subscriber<T: Sample>(&self, buffer: usize) -> Result<Subscriber<T>, TransportError> {
        self.subscriber_at(T::NAME, buffer)
    }

    /// A subscriber of `T` samples on stream `stream`.
    pub fn subscriber_at<T: Sample>(
        &self,
        stream: &'static str,
        buffer: usize,
    ) -> Result<Subscriber<T>, TransportError> {
        let ps = self.open_pubsub::<T>(stream)?;
        let ev = self.open_event(stream, &hoverguard_schemas::event_name(&self.run, stream))?;
        let port = |port: &'static str| {
            move |source: Source| TransportError::Port {
                stream,
                port,
                source,
            }
        };
        let subscriber = ps
            .subscriber_builder()
            .buffer_size(buffer.min(limits_of(stream).subscriber_max_buffer))
            .create()
            .map_err(|e| port("subscriber")(e.into()))?;
        let listener = ev
            .listener_builder()
            .create()
            .map_err(|e| port("listener")(e.into()))?;
        Ok(Subscriber {
            subscriber,
            listener,
            last: None,
            ahead: None,
            retired: None,
            current: None,
            // on the heap, zeroed in place: a sample may be megabytes
            // SAFETY: `T: Pod`, so all-zero bytes are a valid `T`
            fallback: unsafe { Box::<T>::new_zeroed().assume_init() },
            version: self.schema_version,
            stream,
            origin: None,
            restarts_seen: 0,
            gaps: 0,
            corrupt: 0,
            verify: true,
            stale: 0,
            waited: false,
            transport: LatencyHist::new(),
            wait: LatencyHist::new(),
        })
    }
}

pub struct Publisher<T: Sample> {
    publisher: IoxPublisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    seq: u64,
    version: u32,
    incarnation: u32,
    stream: &'static str,
}

/// A sample loaned from shared memory, written in place and then sent with
/// [`Publisher::send`]; dropping it unsent returns it.
pub struct Loan<T: Sample>(iceoryx2::sample_mut::SampleMut<ipc::Service, T, ()>);

impl<T: Sample> std::ops::Deref for Loan<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.0.payload()
    }
}

impl<T: Sample> std::ops::DerefMut for Loan<T> {
    fn deref_mut(&mut self) -> &mut T {
        self.0.payload_mut()
    }
}

impl<T: Sample> Publisher<T> {
    /// A sample in shared memory, set to `T::default()`, for the caller to
    /// write in place.
    pub fn loan(&mut self) -> Result<Loan<T>, TransportError> {
        self.publisher
            .loan()
            .map(Loan)
            .map_err(|e| TransportError::Send {
                stream: self.stream,
                what: "loan a sample",
                source: e.into(),
            })
    }

    /// A sample in shared memory holding whatever bytes its chunk last held,
    /// for a writer that overwrites all of it (an image): `loan` would write
    /// `T::default()` first, a second pass over a megabyte.
    pub fn loan_in_place(&mut self) -> Result<Loan<T>, TransportError> {
        let uninit = self
            .publisher
            .loan_uninit()
            .map_err(|e| TransportError::Send {
                stream: self.stream,
                what: "loan a sample",
                source: e.into(),
            })?;
        // SAFETY: T is Pod, so every bit pattern is a valid T, and the chunk
        // is mapped shared memory, zero-filled when created and since then
        // only ever written with whole T values.
        Ok(Loan(unsafe { uninit.assume_init() }))
    }

    /// Stamps the header of a written loan and sends it: validate → send →
    /// notify. Returns the publish time written into the header.
    pub fn send(&mut self, tick: u64, mut loan: Loan<T>) -> Result<u64, TransportError> {
        let now = self.stamp(tick, &mut loan)?;
        self.transmit(loan)?;
        Ok(now)
    }

    /// Validates a written loan and stamps its header for tick `tick`;
    /// returns the publish time written.
    pub fn stamp(&mut self, tick: u64, loan: &mut Loan<T>) -> Result<u64, TransportError> {
        if let Err(field) = loan.validate() {
            return Err(TransportError::NonFinite {
                stream: self.stream,
                tick,
                field,
            });
        }
        let now = monotonic_ns();
        *loan.header_mut() = hoverguard_schemas::Header {
            tick,
            publish_ns: now,
            seq: self.seq,
            schema_version: self.version,
            incarnation: self.incarnation,
            checksum: 0,
        };
        // last: over everything the consumer will read
        loan.header_mut().checksum = hoverguard_schemas::checksum(&**loan);
        self.seq += 1;
        Ok(now)
    }

    /// Delivers history to subscribers that connected since the last send:
    /// a node that waits calls it, so that a restarted consumer gets the
    /// samples it must redo while nothing is being sent.
    pub fn update_connections(&self) {
        let _ = self.publisher.update_connections();
    }

    pub fn stream(&self) -> &'static str {
        self.stream
    }

    /// Sends a stamped loan and wakes the subscribers.
    pub fn transmit(&mut self, loan: Loan<T>) -> Result<(), TransportError> {
        let stream = self.stream;
        loan.0.send().map_err(|e| TransportError::Send {
            stream,
            what: "send",
            source: e.into(),
        })?;
        self.notifier.notify().map_err(|e| TransportError::Send {
            stream,
            what: "notify",
            source: e.into(),
        })?;
        Ok(())
    }

    /// Loans, writes `value` and sends (for small samples built elsewhere).
    pub fn publish(&mut self, tick: u64, value: T) -> Result<u64, TransportError> {
        let mut loan = self.loan()?;
        *loan = value;
        self.send(tick, loan)
    }
}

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

pub struct Subscriber<T: Sample> {
    subscriber: IoxSubscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    /// The sample in use, still in shared memory.
    last: Option<IoxSample<T>>,
    /// A sample of a later tick than the one waited for, kept for its tick.
    ahead: Option<IoxSample<T>>,
    /// The sample that was current before `last`: released at the start of
    /// the next wait, not while a new sample is being taken (off the
    /// receive path; iceoryx2's release is an atomic queue push).
    retired: Option<IoxSample<T>>,
    /// (tick, incarnation) of `last`, kept here: reading them from the
    /// sample would fetch a shared-memory line on every receive.
    current: Option<(u64, u32)>,
    /// What a consumer holds before any sample came.
    fallback: Box<T>,
    version: u32,
    stream: &'static str,
    /// (incarnation, seq) of the last sample taken.
    origin: Option<(u32, u64)>,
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
    waited: bool,
    /// How long each wait for a tick lasted.
    pub wait: LatencyHist,
}

impl<T: Sample> Subscriber<T> {
    /// The sample in use: the last one received, borrowed.
    pub fn current(&self) -> &T {
        self.last.as_ref().map_or(&self.fallback, |s| s.payload())
    }

    /// The next received sample, if any, still in shared memory.
    fn receive_one(&mut self) -> Result<Option<IoxSample<T>>, TransportError> {
        loop {
            let Some(s) = self
                .subscriber
                .receive()
                .map_err(|e| TransportError::Receive {
                    stream: self.stream,
                    what: "receive",
                    source: e.into(),
                })?
            else {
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
        let stream = self.stream;
        self.retired = None;
        let t0 = monotonic_ns();
        self.waited = false;
        if self.current_tick() == Some(tick) {
            self.wait.record(1);
            return Ok(self.received(false, false));
        }
        loop {
            match self.drain_until(tick)? {
                Drained::Found => {
                    let now = monotonic_ns();
                    self.wait.record(now - t0);
                    return Ok(self.received(now > deadline_ns, false));
                }
                Drained::Ahead { got } => {
                    return match (policy, self.last.is_some()) {
                        (LatePolicy::Hold, true) => Ok(self.received(true, true)),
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
                    LatePolicy::Hold => Ok(self.received(true, true)),
                    LatePolicy::Wait { .. } => Err(TransportError::Silent {
                        stream,
                        tick,
                        waited_ms: (now - t0) / 1_000_000,
                    }),
                };
            }
            // sleep on the event until a notification, at most 10 ms at a time
            let slice = (limit - now).min(10_000_000);
            self.sleep_on_listener(slice)?;
            self.waited = true;
        }
    }

    /// Sleeps until the listener is notified or `slice_ns` passed, to the
    /// microsecond. Not iceoryx2's `timed_wait`: that is a socket receive
    /// time-out, which the kernel rounds up to whole jiffies (up to 4 ms late
    /// at HZ=250), so a `hold` wait meant to end before its deadline ended
    /// past it. `ppoll` sleeps on an hrtimer.
    fn sleep_on_listener(&self, slice_ns: u64) -> Result<(), TransportError> {
        let stream = self.stream;
        // SAFETY: the descriptor lives as long as the listener and is only polled
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let mut p = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: (slice_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (slice_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change
        let r = unsafe { libc::ppoll(&mut p, 1, &ts, std::ptr::null()) };
        if r < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(TransportError::Receive {
                    stream,
                    what: "poll the listener",
                    source: e.into(),
                });
            }
        }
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
        Ok(())
    }

    fn current_tick(&self) -> Option<u64> {
        self.current.map(|c| c.0)
    }

    /// A tick no newer than the one in use, from the same incarnation, is
    /// stale (a duplicate, a repeated header): counted, never acted on.
    fn drop_if_stale(&mut self, s: &IoxSample<T>) -> bool {
        let h = s.payload().header();
        let stale = self
            .current
            .is_some_and(|(tick, inc)| h.tick <= tick && h.incarnation == inc);
        self.stale += stale as u64;
        stale
    }

    fn received(&self, late: bool, held: bool) -> Received<'_, T> {
        Received {
            value: self.current(),
            late,
            held,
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
