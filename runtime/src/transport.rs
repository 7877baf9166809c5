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
use hoverguard_schemas::{Sample, LIMITS, SCHEMA_ATTRIBUTE};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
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
        Ok(Self {
            node,
            run: space.run().to_string(),
            schema_version,
        })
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
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        TransportError,
    > {
        let stream = T::STREAM.name();
        let sname = T::STREAM.service_name(&self.run);
        let service: ServiceName = sname
            .as_str()
            .try_into()
            .map_err(|_| TransportError::Name {
                stream,
                name: sname.clone(),
            })?;
        let verifier = self.version_verifier(stream)?;
        let mut last = None;
        for _ in 0..50 {
            let r = self
                .node
                .service_builder(&service)
                .publish_subscribe::<T>()
                .max_publishers(LIMITS.max_publishers)
                .max_subscribers(LIMITS.max_subscribers)
                .max_nodes(LIMITS.max_nodes)
                .subscriber_max_buffer_size(LIMITS.subscriber_max_buffer)
                .history_size(LIMITS.history)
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
        let stream = T::STREAM.name();
        let ps = self.open_pubsub::<T>()?;
        let ev = self.open_event(stream, &T::STREAM.event_name(&self.run))?;
        let port = |port: &'static str| {
            move |source: Source| TransportError::Port {
                stream,
                port,
                source,
            }
        };
        let publisher = ps
            .publisher_builder()
            .create()
            .map_err(|e| port("publisher")(e.into()))?;
        let notifier = ev
            .notifier_builder()
            .create()
            .map_err(|e| port("notifier")(e.into()))?;
        Ok(Publisher {
            publisher,
            notifier,
            seq: 0,
            version: self.schema_version,
        })
    }

    /// A subscriber that buffers up to `buffer` samples (see `LIMITS`).
    pub fn subscriber<T: Sample>(&self, buffer: usize) -> Result<Subscriber<T>, TransportError> {
        let stream = T::STREAM.name();
        let ps = self.open_pubsub::<T>()?;
        let ev = self.open_event(stream, &T::STREAM.event_name(&self.run))?;
        let port = |port: &'static str| {
            move |source: Source| TransportError::Port {
                stream,
                port,
                source,
            }
        };
        let subscriber = ps
            .subscriber_builder()
            .buffer_size(buffer.min(LIMITS.subscriber_max_buffer))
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
            version: self.schema_version,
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
}

impl<T: Sample> Publisher<T> {
    /// Stamps the header and sends: loan → write in place → send → notify.
    /// Returns the publish time written into the header.
    pub fn publish(&mut self, tick: u64, mut value: T) -> Result<u64, TransportError> {
        let stream = T::STREAM.name();
        if let Some(field) = value.non_finite_field() {
            return Err(TransportError::NonFinite {
                stream,
                tick,
                field,
            });
        }
        let h = value.header_mut();
        h.tick = tick;
        h.seq = self.seq;
        h.schema_version = self.version;
        let now = monotonic_ns();
        h.publish_ns = now;
        self.seq += 1;
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| TransportError::Send {
                stream,
                what: "loan a sample",
                source: e.into(),
            })?;
        let sample = sample.write_payload(value);
        sample.send().map_err(|e| TransportError::Send {
            stream,
            what: "send",
            source: e.into(),
        })?;
        self.notifier.notify().map_err(|e| TransportError::Send {
            stream,
            what: "notify",
            source: e.into(),
        })?;
        Ok(now)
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

/// The outcome of waiting for one tick.
#[derive(Clone, Copy, Debug)]
pub struct Received<T> {
    pub value: T,
    /// The sample came after the deadline (a deadline miss).
    pub late: bool,
    /// `value` is an older sample held because the wanted one did not come.
    pub held: bool,
}

enum Drained<T> {
    Found(T),
    Ahead { got: u64, prev: Option<T> },
    Empty,
}

pub struct Subscriber<T: Sample> {
    subscriber: IoxSubscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    last: Option<T>,
    version: u32,
    /// Publish → receive latency of samples that woke a waiting consumer
    /// (a sample already waiting when the consumer looks has an age, not a transport time).
    pub transport: LatencyHist,
    waited: bool,
    /// How long each wait for a tick lasted.
    pub wait: LatencyHist,
}

impl<T: Sample> Subscriber<T> {
    /// Drains received samples up to `tick`.
    fn drain_until(&mut self, tick: u64) -> Result<Drained<T>, TransportError> {
        let stream = T::STREAM.name();
        loop {
            let s = self
                .subscriber
                .receive()
                .map_err(|e| TransportError::Receive {
                    stream,
                    what: "receive",
                    source: e.into(),
                })?;
            let Some(s) = s else {
                return Ok(Drained::Empty);
            };
            let v = *s.payload();
            drop(s);
            let h = *v.header();
            if self.waited {
                // it arrived while we slept on the listener: publish → receive
                self.transport
                    .record(monotonic_ns().saturating_sub(h.publish_ns));
            }
            if h.schema_version != self.version {
                return Err(TransportError::SampleVersion {
                    stream,
                    tick: h.tick,
                    got: h.schema_version,
                    want: self.version,
                });
            }
            if let Some(field) = v.non_finite_field() {
                return Err(TransportError::NonFinite {
                    stream,
                    tick: h.tick,
                    field,
                });
            }
            let prev = self.last.replace(v);
            if h.tick == tick {
                return Ok(Drained::Found(v));
            }
            if h.tick > tick {
                // a later tick came first: the wanted one was overwritten or never sent
                return Ok(Drained::Ahead { got: h.tick, prev });
            }
        }
    }

    /// Waits for the sample of `tick`. Past `deadline_ns` (CLOCK_MONOTONIC) the
    /// sample is a deadline miss, handled by `policy`. `stop` is polled so that
    /// a stop request never leaves the caller hanging.
    pub fn wait_tick(
        &mut self,
        tick: u64,
        deadline_ns: u64,
        policy: LatePolicy,
        stop: &dyn Fn() -> bool,
    ) -> Result<Received<T>, TransportError> {
        let stream = T::STREAM.name();
        let t0 = monotonic_ns();
        self.waited = false;
        if let Some(l) = self.last {
            if l.header().tick == tick {
                self.wait.record(1);
                return Ok(Received {
                    value: l,
                    late: false,
                    held: false,
                });
            }
        }
        loop {
            match self.drain_until(tick)? {
                Drained::Found(v) => {
                    let now = monotonic_ns();
                    self.wait.record(now - t0);
                    return Ok(Received {
                        value: v,
                        late: now > deadline_ns,
                        held: false,
                    });
                }
                Drained::Ahead { got, prev } => {
                    return match (policy, prev) {
                        (LatePolicy::Hold, Some(p)) => Ok(Received {
                            value: p,
                            late: true,
                            held: true,
                        }),
                        _ => Err(TransportError::Lost {
                            stream,
                            wanted: tick,
                            got,
                        }),
                    };
                }
                Drained::Empty => {}
            }
            let now = monotonic_ns();
            if stop() {
                return Err(TransportError::Stopped { stream });
            }
            let limit = match policy {
                LatePolicy::Hold => deadline_ns,
                LatePolicy::Wait { give_up_ns } => give_up_ns.max(deadline_ns),
            };
            if now >= limit {
                self.wait.record(now - t0);
                return match (policy, self.last) {
                    (LatePolicy::Hold, Some(v)) => Ok(Received {
                        value: v,
                        late: true,
                        held: true,
                    }),
                    (LatePolicy::Hold, None) => Ok(Received {
                        value: T::default(),
                        late: true,
                        held: true,
                    }),
                    (LatePolicy::Wait { .. }, _) => Err(TransportError::Silent {
                        stream,
                        tick,
                        waited_ms: (now - t0) / 1_000_000,
                    }),
                };
            }
            // sleep on the event until a notification, at most 10 ms at a time
            let slice = (limit - now).min(10_000_000);
            self.listener
                .timed_wait(|_| {}, Duration::from_nanos(slice))
                .map_err(|e| TransportError::Receive {
                    stream,
                    what: "wait on the listener",
                    source: e.into(),
                })?;
            self.waited = true;
        }
    }

    /// Every sample received since the last call (for monitors).
    pub fn drain(&mut self, out: &mut Vec<T>) -> Result<(), TransportError> {
        let stream = T::STREAM.name();
        let _ = self.listener.try_wait(|_| {});
        while let Some(s) = self
            .subscriber
            .receive()
            .map_err(|e| TransportError::Receive {
                stream,
                what: "receive",
                source: e.into(),
            })?
        {
            let v = *s.payload();
            drop(s);
            if v.header().schema_version != self.version {
                return Err(TransportError::SampleVersion {
                    stream,
                    tick: v.header().tick,
                    got: v.header().schema_version,
                    want: self.version,
                });
            }
            self.last = Some(v);
            out.push(v);
        }
        Ok(())
    }

    /// The last sample received.
    pub fn last(&self) -> Option<T> {
        self.last
    }
}
