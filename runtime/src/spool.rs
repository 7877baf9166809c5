//! A stream's spool: its samples as raw bytes appended to
//! `<out>/spool/<stream>.bin`, one `size_of::<T>()` record each, in the
//! order received. The keeper writes it without looking inside; a
//! supervisor reads it back with a subscriber's checks. So a flight's data
//! outlives whichever supervisor reads it, and a new one reads it all.

use crate::transport::{Subscriber, Transport, TransportError};
use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, LoopStats, PlantTruth, Sample, ThrustCommand,
    VelocityReference, VisionPose, LIMITS,
};
use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum SpoolError {
    #[error("spool {path}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("spool of `{0}`: not a stream the keeper spools (truth, altimeter, pose, fault_status, v_ref, thrust, loop_stats)")]
    Unknown(String),
    #[error("spool of `{stream}`")]
    Transport {
        stream: String,
        source: TransportError,
    },
}

/// Where stream `stream`'s spool of the flight in `out` is.
pub fn spool_path(out: &Path, stream: &str) -> PathBuf {
    out.join("spool")
        .join(format!("{}.bin", stream.replace('/', "~")))
}

/// One spooled stream, its sample type erased: the keeper holds a list.
pub trait Spooled {
    /// Appends what arrived since the last call; how many samples.
    fn drain(&mut self) -> Result<usize, SpoolError>;
}

struct Writer<T: Sample> {
    sub: Subscriber<T>,
    file: File,
    path: PathBuf,
    buf: Vec<u8>,
}

impl<T: Sample> Spooled for Writer<T> {
    fn drain(&mut self) -> Result<usize, SpoolError> {
        self.buf.clear();
        let buf = &mut self.buf;
        let n = self
            .sub
            .drain_raw(|s| buf.extend_from_slice(bytemuck::bytes_of(s)))
            .map_err(|source| SpoolError::Transport {
                stream: T::NAME.to_string(),
                source,
            })?;
        if !self.buf.is_empty() {
            // one write a drain: a reader sees whole records or a tail it waits out
            self.file
                .write_all(&self.buf)
                .map_err(|source| SpoolError::Io {
                    path: self.path.display().to_string(),
                    source,
                })?;
        }
        Ok(n)
    }
}

fn writer<T: Sample>(t: &Transport, out: &Path) -> Result<Box<dyn Spooled>, SpoolError> {
    let path = spool_path(out, T::NAME);
    let io = |source| SpoolError::Io {
        path: path.display().to_string(),
        source,
    };
    std::fs::create_dir_all(path.parent().expect("in spool/")).map_err(io)?;
    let file = File::create(&path).map_err(io)?;
    let sub = t
        .subscriber::<T>(LIMITS.monitor_buffer)
        .map_err(|source| SpoolError::Transport {
            stream: T::NAME.to_string(),
            source,
        })?;
    Ok(Box::new(Writer {
        sub,
        file,
        path,
        buf: Vec::new(),
    }))
}

/// The spool of stream `stream`, created empty, and its subscriber.
pub fn spool(t: &Transport, out: &Path, stream: &str) -> Result<Box<dyn Spooled>, SpoolError> {
    match stream {
        PlantTruth::NAME => writer::<PlantTruth>(t, out),
        AltimeterSample::NAME => writer::<AltimeterSample>(t, out),
        VisionPose::NAME => writer::<VisionPose>(t, out),
        FaultStatusSample::NAME => writer::<FaultStatusSample>(t, out),
        VelocityReference::NAME => writer::<VelocityReference>(t, out),
        ThrustCommand::NAME => writer::<ThrustCommand>(t, out),
        LoopStats::NAME => writer::<LoopStats>(t, out),
        _ => Err(SpoolError::Unknown(stream.to_string())),
    }
}

/// A reader of one spool from its start, with the checks a subscriber
/// makes: a sample whose checksum fails is dropped and counted, one of
/// another schema version is an error.
pub struct SpoolReader<T: Sample> {
    path: PathBuf,
    file: Option<File>,
    /// Bytes read past the last whole record.
    tail: Vec<u8>,
    version: u32,
    /// Samples whose checksum failed: dropped, never acted on.
    pub corrupt: u64,
    _t: std::marker::PhantomData<T>,
}

impl<T: Sample> SpoolReader<T> {
    pub fn new(out: &Path, version: u32) -> Self {
        Self {
            path: spool_path(out, T::NAME),
            file: None,
            tail: Vec::new(),
            version,
            corrupt: 0,
            _t: std::marker::PhantomData,
        }
    }

    /// Appends every whole sample written since the last call to `out`.
    pub fn drain(&mut self, out: &mut Vec<T>) -> Result<(), SpoolError> {
        let io = |source| SpoolError::Io {
            path: self.path.display().to_string(),
            source,
        };
        if self.file.is_none() {
            match File::open(&self.path) {
                Ok(f) => self.file = Some(f),
                // the keeper creates it at its start: nothing spooled yet
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
                Err(e) => return Err(io(e)),
            }
        }
        let f = self.file.as_mut().expect("opened");
        f.read_to_end(&mut self.tail).map_err(io)?;
        let size = std::mem::size_of::<T>();
        let whole = self.tail.len() / size * size;
        for rec in self.tail[..whole].chunks_exact(size) {
            let v: T = bytemuck::pod_read_unaligned(rec);
            let h = *v.header();
            if h.schema_version != self.version {
                return Err(SpoolError::Transport {
                    stream: T::NAME.to_string(),
                    source: TransportError::SampleVersion {
                        stream: T::NAME,
                        tick: h.tick,
                        got: h.schema_version,
                        want: self.version,
                    },
                });
            }
            if h.checksum != hoverguard_schemas::checksum(&v) {
                self.corrupt += 1;
                continue;
            }
            out.push(v);
        }
        self.tail.drain(..whole);
        Ok(())
    }
}
