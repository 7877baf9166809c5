//! The names of a run's services and files: every stream's, by rule.

/// The service name of stream `name` in run `run`.
pub fn service_name(run: &str, name: &str) -> String {
    format!("hoverguard/{run}/{name}")
}

/// The event service that pairs with stream `name` and wakes its subscribers.
pub fn event_name(run: &str, name: &str) -> String {
    format!("hoverguard/{run}/{name}/notify")
}

/// Stream `stream`'s name as a part of a file name: `/` (of `bulk/` and
/// `state/`) becomes `+`.
pub fn file_stem(stream: &str) -> String {
    stream.replace('/', "+")
}

/// The stream on which node `node` publishes its snapshot every tick.
pub fn state_stream(node: &str) -> String {
    format!("state/{node}")
}

/// The stream of node `node`'s snapshots when they are `BulkSnapshot`s:
/// a `bulk/` stream, whose few chunks keep its segment small.
pub fn bulk_state_stream(node: &str) -> String {
    format!("{BULK_STATE_PREFIX}{node}")
}

/// The prefix of [`bulk_state_stream`]s.
pub const BULK_STATE_PREFIX: &str = "bulk/state/";

/// Streams of bulk samples (images, the benchmark's payloads) are named
/// under this prefix: one publisher, two subscribers, no history.
pub const BULK_PREFIX: &str = "bulk/";
