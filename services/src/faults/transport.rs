//! Faults of the transport: a stream's publisher injects them into the
//! samples it sends (`runtime launch` only), so no node knows of them.

use crate::check::{Check, ScenarioError};
use serde::{Deserialize, Serialize};

/// A fault of one stream on its window, `[start, end]` in seconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TransportFault {
    /// A sample of the target stream is not sent, with the fault's
    /// `probability`, on the window.
    Drop { start: f64, end: f64 },
    /// `bits` random bits of the payload flip after the checksum is
    /// written; the consumers reject the sample.
    Corrupt {
        start: f64,
        end: f64,
        #[serde(default = "one_bit")]
        bits: u32,
    },
    /// The sample goes out again under the previous tick's header.
    Stale { start: f64, end: f64 },
    /// The sample is sent twice.
    Duplicate { start: f64, end: f64 },
    /// `SIM_BARO_DELAY`, Toxiproxy `latency`: the sample leaves `delay_ms`
    /// ± `jitter_ms` (uniform) late, in order, at the first send of its
    /// publisher at or after that time.
    Delay {
        start: f64,
        end: f64,
        delay_ms: f64,
        #[serde(default)]
        jitter_ms: f64,
    },
    /// The sample is held back and sent after the next one, which makes it
    /// stale on arrival.
    Reorder { start: f64, end: f64 },
}

/// The names a scenario may write for a transport fault.
pub const KINDS: &[&str] = &["drop", "corrupt", "stale", "duplicate", "delay", "reorder"];

fn one_bit() -> u32 {
    1
}

impl TransportFault {
    pub fn kind(&self) -> &'static str {
        match self {
            TransportFault::Drop { .. } => "drop",
            TransportFault::Corrupt { .. } => "corrupt",
            TransportFault::Stale { .. } => "stale",
            TransportFault::Duplicate { .. } => "duplicate",
            TransportFault::Delay { .. } => "delay",
            TransportFault::Reorder { .. } => "reorder",
        }
    }

    /// Its window, [start, end] in seconds.
    pub fn window(&self) -> [f64; 2] {
        match self {
            TransportFault::Drop { start, end }
            | TransportFault::Corrupt { start, end, .. }
            | TransportFault::Stale { start, end }
            | TransportFault::Duplicate { start, end }
            | TransportFault::Delay { start, end, .. }
            | TransportFault::Reorder { start, end } => [*start, *end],
        }
    }

    /// `drop` acts by its probability alone.
    pub fn validate_probability(&self, p: Option<f64>, c: &Check) -> Result<(), ScenarioError> {
        if matches!(self, TransportFault::Drop { .. }) && p.is_none() {
            return Err(c.bad(
                "probability",
                "`drop` needs the probability of a sample being dropped",
            ));
        }
        Ok(())
    }

    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        let [start, end] = self.window();
        c.window(start, end)?;
        match self {
            TransportFault::Delay {
                delay_ms,
                jitter_ms,
                ..
            } => {
                if !(delay_ms.is_finite() && (0.0..=10_000.0).contains(delay_ms)) {
                    return Err(c.bad(
                        "delay_ms",
                        format!("must be in [0, 10000] ms, got {delay_ms}"),
                    ));
                }
                if !(jitter_ms.is_finite() && (0.0..=*delay_ms).contains(jitter_ms)) {
                    return Err(c.bad(
                        "jitter_ms",
                        format!("must be in [0, delay_ms = {delay_ms}] ms, got {jitter_ms}"),
                    ));
                }
                Ok(())
            }
            TransportFault::Corrupt { bits, .. } if !(1..=64).contains(bits) => {
                Err(c.bad("bits", format!("flips 1..=64 bits, got {bits}")))
            }
            _ => Ok(()),
        }
    }
}
