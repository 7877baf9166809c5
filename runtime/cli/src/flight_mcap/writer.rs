//! The MCAP writer of a flight: channels added at their first sample,
//! messages in chunks, written out once a second, the summary at the end.

use super::json;
use hoverguard_schemas::Sample;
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
pub(super) const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// Where the bytes go: a file, or what a test makes fail.
pub(super) trait Out: std::io::Write + std::io::Seek + Send {}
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
    pub(super) flushed: Instant,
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
    pub(super) fn over(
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

    /// The file's path, as errors name it.
    pub fn path(&self) -> &Path {
        &self.path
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

    /// A second since the chunk in progress was last written out.
    pub fn flush_due(&self) -> bool {
        self.flushed.elapsed() >= FLUSH_EVERY
    }

    /// Writes the chunk in progress out: a file cut after this keeps all
    /// before it.
    pub fn flush(&mut self) -> Result<(), McapFileError> {
        self.w.flush().map_err(|e| self.err(e))?;
        self.flushed = Instant::now();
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
