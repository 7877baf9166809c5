//! `flight.mcap`: a flight as the field's viewers open it (Foxglove, the
//! `mcap` tools), beside `trace.csv`, never instead of it. One channel per
//! control stream, every sample as it was published, in JSON with a JSON
//! schema; the events as `foxglove.Log`; the scenario as metadata; the
//! `.hgrm` files as attachments; chunk indexes and a summary at the end.
//! Chunks are flushed as the flight goes, so a file cut by a crash keeps
//! every chunk before the cut (`mcap recover`).

mod events;
mod json;
#[cfg(test)]
mod layout_tests;
mod sink;

pub use events::EventTail;
use hoverguard_schemas::Sample;
pub use sink::Sink;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What went wrong with a flight's MCAP: the file, and the writer's error.
#[derive(Debug, thiserror::Error)]
pub enum McapFileError {
    #[error("cannot create {path}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("cannot read {file} for {path}")]
    Read {
        path: PathBuf,
        file: PathBuf,
        source: std::io::Error,
    },
}

/// The channel of every event: `foxglove.Log` messages.
pub const EVENTS_TOPIC: &str = "/events";

/// A stream's topic: its name under `/` (`/truth`, `/fault_status`).
pub fn topic(stream: &str) -> String {
    format!("/{stream}")
}

/// How often the chunk in progress is written out, at most: what a crash
/// can lose.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// Where the bytes go: a file, or what a test makes fail.
trait Out: std::io::Write + std::io::Seek + Send {}
impl<T: std::io::Write + std::io::Seek + Send> Out for T {}

/// A flight's MCAP, being written.
pub struct FlightMcap {
    w: mcap::Writer<Box<dyn Out>>,
    /// The file, to sync and size once whole.
    file: Option<File>,
    path: PathBuf,
    /// Channel id and next sequence of each stream, by name.
    channels: BTreeMap<&'static str, (u16, u32)>,
    log: (u16, u32),
    buf: Vec<u8>,
    flushed: Instant,
}

impl FlightMcap {
    /// A new file at `path` (truncating what was there), its metadata
    /// written first: each (name, fields).
    pub fn create(
        path: &Path,
        metadata: &[(&str, BTreeMap<String, String>)],
    ) -> Result<Self, McapFileError> {
        let create = |source| McapFileError::Create {
            path: path.to_path_buf(),
            source,
        };
        let f = File::create(path).map_err(create)?;
        let file = f.try_clone().map_err(create)?;
        Self::over(Box::new(BufWriter::new(f)), Some(file), path, metadata)
    }

    /// As [`FlightMcap::create`], into `out`; `path` names it in errors.
    fn over(
        out: Box<dyn Out>,
        file: Option<File>,
        path: &Path,
        metadata: &[(&str, BTreeMap<String, String>)],
    ) -> Result<Self, McapFileError> {
        let opts = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(concat!("hoverguard ", env!("CARGO_PKG_VERSION")));
        let err = |source| McapFileError::Write {
            path: path.to_path_buf(),
            source,
        };
        let mut w = opts.create(out).map_err(err)?;
        for (name, fields) in metadata {
            w.write_metadata(&mcap::records::Metadata {
                name: name.to_string(),
                metadata: fields.clone(),
            })
            .map_err(err)?;
        }
        let schema = json::foxglove_log_schema();
        let sid = w
            .add_schema("foxglove.Log", "jsonschema", schema.as_bytes())
            .map_err(err)?;
        let log = w
            .add_channel(sid, EVENTS_TOPIC, "json", &BTreeMap::new())
            .map_err(err)?;
        Ok(Self {
            w,
            file,
            path: path.to_path_buf(),
            channels: BTreeMap::new(),
            log: (log, 0),
            buf: Vec::with_capacity(512),
            flushed: Instant::now(),
        })
    }

    fn err(&self, source: mcap::McapError) -> McapFileError {
        McapFileError::Write {
            path: self.path.clone(),
            source,
        }
    }

    /// The channel of `T`'s stream, added with its schema at its first sample.
    fn channel<T: Sample + serde::Serialize + Default>(
        &mut self,
    ) -> Result<(u16, u32), McapFileError> {
        if let Some(&c) = self.channels.get(T::NAME) {
            return Ok(c);
        }
        let (name, schema) = json::schema_of::<T>();
        let sid = self
            .w
            .add_schema(&name, "jsonschema", schema.as_bytes())
            .map_err(|e| self.err(e))?;
        let meta = BTreeMap::from([("stream".to_string(), T::NAME.to_string())]);
        let id = self
            .w
            .add_channel(sid, &topic(T::NAME), "json", &meta)
            .map_err(|e| self.err(e))?;
        self.channels.insert(T::NAME, (id, 0));
        Ok((id, 0))
    }

    /// One sample of its stream, logged at `log_time` [ns]: a launch's
    /// `publish_ns`, a lockstep flight's logical time of its tick.
    pub fn sample<T: Sample + serde::Serialize + Default>(
        &mut self,
        v: &T,
        log_time: u64,
    ) -> Result<(), McapFileError> {
        let (id, seq) = self.channel::<T>()?;
        self.buf.clear();
        json::write_sample(&mut self.buf, v);
        let h = mcap::records::MessageHeader {
            channel_id: id,
            sequence: seq,
            log_time,
            publish_time: log_time,
        };
        self.w
            .write_to_known_channel(&h, &self.buf)
            .map_err(|e| self.err(e))?;
        self.channels.insert(T::NAME, (id, seq.wrapping_add(1)));
        Ok(())
    }

    /// One event of `events.jsonl` (line `no` from 1, as read), as a
    /// `foxglove.Log`; a line that is no event is left out.
    pub fn event(&mut self, line: &str, no: u32) -> Result<(), McapFileError> {
        let Some((t_ns, msg)) = json::log_message(line, no) else {
            return Ok(());
        };
        let (id, seq) = self.log;
        let h = mcap::records::MessageHeader {
            channel_id: id,
            sequence: seq,
            log_time: t_ns,
            publish_time: t_ns,
        };
        self.w
            .write_to_known_channel(&h, msg.as_bytes())
            .map_err(|e| self.err(e))?;
        self.log.1 = seq.wrapping_add(1);
        Ok(())
    }

    /// Writes the chunk in progress out, once a second at most: a file cut
    /// after this keeps all before it.
    pub fn flush_now_and_then(&mut self) -> Result<(), McapFileError> {
        if self.flushed.elapsed() >= FLUSH_EVERY {
            self.w.flush().map_err(|e| self.err(e))?;
            self.flushed = Instant::now();
        }
        Ok(())
    }

    /// Attaches each file (named by its path under `base`), then writes
    /// the indexes and the summary, and syncs the file.
    pub fn finish(
        mut self,
        base: &Path,
        files: &[PathBuf],
        log_time: u64,
    ) -> Result<u64, McapFileError> {
        for f in files {
            let data = std::fs::read(f).map_err(|source| McapFileError::Read {
                path: self.path.clone(),
                file: f.clone(),
                source,
            })?;
            let name = f.strip_prefix(base).unwrap_or(f).display().to_string();
            let media_type = match f.extension().and_then(|e| e.to_str()) {
                Some("json") => "application/json",
                Some("toml") => "application/toml",
                _ => "text/plain",
            };
            let a = mcap::Attachment {
                log_time,
                create_time: log_time,
                name,
                media_type: media_type.to_string(),
                data: data.into(),
            };
            self.w.attach(&a).map_err(|e| self.err(e))?;
        }
        self.w.finish().map_err(|e| self.err(e))?;
        let create = |source| McapFileError::Create {
            path: self.path.clone(),
            source,
        };
        self.w.into_inner().flush().map_err(create)?;
        match self.file.take() {
            Some(f) => f
                .sync_all()
                .and_then(|()| f.metadata())
                .map(|m| m.len())
                .map_err(create),
            None => Ok(0),
        }
    }
}

/// A flight's metadata records: `scenario` (its name and whole TOML, as
/// `scenario.toml` holds it) and `flight` (`fields`, with the schema version
/// and this build).
pub fn metadata(
    s: &hoverguard_services::scenario::Scenario,
    fields: &[(&str, String)],
) -> Vec<(&'static str, BTreeMap<String, String>)> {
    let scenario = BTreeMap::from([
        ("name".to_string(), s.name.clone()),
        ("toml".to_string(), s.to_toml()),
    ]);
    let mut flight: BTreeMap<String, String> = fields
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    flight.insert(
        "schema_version".into(),
        hoverguard_schemas::SCHEMA_VERSION.to_string(),
    );
    flight.insert("hoverguard".into(), env!("CARGO_PKG_VERSION").into());
    vec![("scenario", scenario), ("flight", flight)]
}

/// A lockstep flight's MCAP at `path`: every sample its recorder saw
/// published, logged at its tick's logical time (k × the base period), and
/// `files` attached. Its size in bytes.
pub fn write_sim(
    path: &Path,
    s: &hoverguard_services::scenario::Scenario,
    f: &hoverguard_services::sim::FlightResult,
    files: &[PathBuf],
) -> Result<u64, McapFileError> {
    let flight = [
        ("source", "sim".to_string()),
        ("controller", f.law.name().to_string()),
        ("seed", f.seed.to_string()),
        ("rng", format!("{:?}", s.rng).to_lowercase()),
        (
            "log_time",
            "the tick's logical time, k × the base period".to_string(),
        ),
    ];
    let mut m = FlightMcap::create(path, &metadata(s, &flight))?;
    let tick_ns = (s.tick_s() * 1e9).round() as u64;
    if let Some(p) = &f.published {
        fn all<T: Sample + serde::Serialize + Default>(
            m: &mut FlightMcap,
            vs: &[T],
            tick_ns: u64,
        ) -> Result<(), McapFileError> {
            vs.iter()
                .try_for_each(|v| m.sample(v, v.header().tick * tick_ns))
        }
        all(&mut m, &p.truth, tick_ns)?;
        all(&mut m, &p.altimeter, tick_ns)?;
        all(&mut m, &p.pose, tick_ns)?;
        all(&mut m, &p.fault_status, tick_ns)?;
        all(&mut m, &p.v_ref, tick_ns)?;
        all(&mut m, &p.thrust, tick_ns)?;
    }
    let base = path.parent().unwrap_or(Path::new("."));
    m.finish(base, files, 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hoverguard_schemas::{FaultStatusSample, PlantTruth};

    fn truth(k: u64) -> PlantTruth {
        let mut t = PlantTruth {
            z: k as f64 * 0.01,
            ..Default::default()
        };
        t.header.tick = k;
        t.header.publish_ns = 1_000 + k * 10_000_000;
        t
    }

    fn open(dir: &Path) -> FlightMcap {
        let meta = [(
            "flight",
            BTreeMap::from([("seed".to_string(), "3".to_string())]),
        )];
        FlightMcap::create(&dir.join("flight.mcap"), &meta).unwrap()
    }

    #[test]
    fn a_finished_file_has_every_message_its_indexes_and_attachments() {
        let d = tempfile::tempdir().unwrap();
        let mut m = open(d.path());
        for k in 0..300 {
            m.sample(&truth(k), truth(k).header.publish_ns).unwrap();
            if k % 7 == 0 {
                let mut f = FaultStatusSample::default();
                f.header.tick = k;
                m.sample(&f, k).unwrap();
            }
        }
        std::fs::write(
            d.path().join("events.jsonl"),
            "{\"event\":\"launch\",\"t_ns\":5}\n{\"event\":\"cut",
        )
        .unwrap();
        let mut tail = EventTail::new(&d.path().join("events.jsonl"));
        tail.follow(&mut m).unwrap();
        std::fs::write(d.path().join("a.hgrm"), "p50 1\n").unwrap();
        let n = m.finish(d.path(), &[d.path().join("a.hgrm")], 9).unwrap();
        let bytes = std::fs::read(d.path().join("flight.mcap")).unwrap();
        assert_eq!(n, bytes.len() as u64);
        let sum = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        assert!(!sum.chunk_indexes.is_empty(), "chunk indexes for seeking");
        assert_eq!(sum.attachment_indexes.len(), 1);
        assert_eq!(sum.attachment_indexes[0].name, "a.hgrm");
        assert_eq!(sum.metadata_indexes[0].name, "flight");
        let st = sum.stats.unwrap();
        assert_eq!(st.message_count, 300 + 43 + 1, "the cut event line waits");
        let mut by: BTreeMap<String, u64> = BTreeMap::new();
        for msg in mcap::MessageStream::new(&bytes).unwrap() {
            let msg = msg.unwrap();
            *by.entry(msg.channel.topic.clone()).or_default() += 1;
            if msg.channel.topic == "/truth" {
                let v: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
                let k = v["header"]["tick"].as_u64().unwrap();
                assert_eq!(msg.log_time, truth(k).header.publish_ns);
                assert_eq!(v["z"].as_f64(), Some(k as f64 * 0.01));
            }
        }
        assert_eq!(by["/truth"], 300);
        assert_eq!(by["/fault_status"], 43);
        assert_eq!(by[EVENTS_TOPIC], 1);
    }

    #[test]
    fn a_file_cut_after_a_flush_keeps_every_message_before_it() {
        let d = tempfile::tempdir().unwrap();
        let mut m = open(d.path());
        for k in 0..100 {
            m.sample(&truth(k), k).unwrap();
        }
        m.flushed -= FLUSH_EVERY;
        m.flush_now_and_then().unwrap();
        for k in 100..150 {
            m.sample(&truth(k), k).unwrap();
        }
        // cut while a chunk is half written: part of it may be on disk
        let cut = std::fs::read(d.path().join("flight.mcap")).unwrap();
        drop(m);
        let opts = mcap::read::Options::IgnoreEndMagic.into();
        let mut ticks = Vec::new();
        for msg in mcap::MessageStream::new_with_options(&cut, opts).unwrap() {
            match msg {
                Ok(msg) => ticks.push(msg.log_time),
                Err(_) => break,
            }
        }
        assert_eq!(ticks, (0..100).collect::<Vec<u64>>());
    }
}
