//! Why a stream could not be opened, written or read.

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
