//! A flight's clock and its `events.jsonl`: one JSON object per line,
//! appended and flushed as it happens, by the supervisor and by the keeper
//! alike (each opens it for appending, so their lines never overwrite).

use crate::clock::monotonic_ns;
use serde_json::{json, Value};
use std::io::Write;
use std::path::Path;

/// The flight's time from the wall clock: since the epoch, times the
/// time scale (`launch --time-scale`; 1 in real time).
#[derive(Clone, Copy, Debug)]
pub struct FlightClock {
    pub epoch_ns: u64,
    pub scale: u64,
}

impl FlightClock {
    /// Flight time [s] at CLOCK_MONOTONIC `now_ns` (negative before the epoch).
    pub fn flight_s(&self, now_ns: u64) -> f64 {
        (now_ns as i128 - self.epoch_ns as i128) as f64 * self.scale as f64 / 1e9
    }
}

pub struct EventLog {
    file: std::fs::File,
    clock: FlightClock,
}

impl EventLog {
    /// A new, empty log at `path`.
    pub fn create(path: &Path, clock: FlightClock) -> std::io::Result<Self> {
        std::fs::File::create(path)?;
        Self::append(path, clock)
    }

    /// The log at `path`, written on after what it holds.
    pub fn append(path: &Path, clock: FlightClock) -> std::io::Result<Self> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        Ok(Self { file, clock })
    }

    pub fn clock(&self) -> FlightClock {
        self.clock
    }

    /// Appends `{"event": kind, "t_ns": …, "flight_s": …, …fields}` in one
    /// write. An I/O error is reported once on stderr and never ends the flight.
    pub fn emit(&mut self, kind: &str, fields: Value) {
        let now = monotonic_ns();
        let mut m = serde_json::Map::new();
        m.insert("event".into(), kind.into());
        m.insert("t_ns".into(), now.into());
        let flight_s = self.clock.flight_s(now);
        m.insert("flight_s".into(), json!((flight_s * 1e3).round() / 1e3));
        if let Value::Object(f) = fields {
            m.extend(f);
        }
        let line = Value::Object(m).to_string() + "\n";
        if let Err(e) = self.file.write_all(line.as_bytes()) {
            eprintln!("warning: cannot append to events.jsonl: {e}");
        }
    }
}
