//! Typed publish/subscribe over iceoryx2 shared memory.
//!
//! Each stream is a publish-subscribe service paired with an event service:
//! the publisher loans a sample, writes it in place and sends it (no copy of
//! the payload), then notifies; a subscriber sleeps on its listener until the
//! sample of the tick it needs arrives. Every service is opened through one
//! builder with the limits of `hoverguard_schemas::LIMITS` and carries the
//! schema version as an attribute, so that a mismatch is refused at connection.

mod error;
mod publisher;
mod spin;
mod subscriber;

pub use error::{Source, TransportError};
pub use publisher::{Loan, Publisher};
pub use spin::{SpinBudget, SpinLearner, SpinStats};
pub use subscriber::{is_stale, LatePolicy, Received, Subscriber};

use crate::clock::monotonic_ns;
use crate::hist::LatencyHist;
use crate::space::RunSpace;
use hoverguard_schemas::{limits_of, Sample, LIMITS, SCHEMA_ATTRIBUTE};
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::prelude::SemanticStringError;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue, AttributeVerifier};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use std::time::Duration;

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

        open_retrying(stream, || {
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
                Ok(f) => Ok(f),
                Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                    PublishSubscribeOpenError::IncompatibleAttributes,
                )) => Err(Retry::No(TransportError::SchemaMismatch {
                    stream,
                    ours: self.schema_version,
                    theirs: self.existing_version(&service),
                })),
                Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                    PublishSubscribeOpenError::IncompatibleTypes,
                )) => Err(Retry::No(TransportError::TypeMismatch {
                    stream,
                    ours: self.schema_version,
                })),
                Err(e) => Err(Retry::Again(e.into())),
            }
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
        open_retrying(stream, || {
            self.node
                .service_builder(&service)
                .event()
                .max_listeners(LIMITS.max_listeners)
                .max_notifiers(LIMITS.max_notifiers)
                .max_nodes(LIMITS.max_nodes)
                .open_or_create()
                .map_err(|e| Retry::Again(e.into()))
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
        let port = |port: &'static str| port_error(stream, port);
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
        let port = |port: &'static str| port_error(stream, port);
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
            takes: 0,
            transport: LatencyHist::new(),
            wait: LatencyHist::new(),
            spin: None,
        })
    }
}

/// Why an open failed: worth another try, or not.
enum Retry {
    /// Another process is creating or removing the service right now.
    Again(Source),
    No(TransportError),
}

/// `open`, tried 50 times 10 ms apart while it says [`Retry::Again`].
fn open_retrying<T>(
    stream: &'static str,
    mut open: impl FnMut() -> Result<T, Retry>,
) -> Result<T, TransportError> {
    let mut last = None;
    for _ in 0..50 {
        match open() {
            Ok(f) => return Ok(f),
            Err(Retry::No(e)) => return Err(e),
            Err(Retry::Again(e)) => {
                last = Some(e);
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    Err(TransportError::Open {
        stream,
        source: last.unwrap_or_else(|| "no attempt was made".into()),
    })
}

/// The error of making port `port` of `stream`, of its source.
fn port_error(stream: &'static str, port: &'static str) -> impl Fn(Source) -> TransportError {
    move |source| TransportError::Port {
        stream,
        port,
        source,
    }
}
