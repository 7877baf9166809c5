//! A stream's spool: its samples as raw bytes appended to
//! `<out>/spool/<stream>.bin`, one `size_of::<T>()` record each, in the
//! order received. The keeper writes it without looking inside; a
//! supervisor reads it back with a subscriber's checks. So a flight's data
//! outlives whichever supervisor reads it, and a new one reads it all.

use crate::transport::{Subscriber, Transport, TransportError};
use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, ImuSample, LoopStats, PlantTruth, Sample, ThrustCommand,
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
    #[error("spool of `{0}`: not a stream the keeper spools (truth, altimeter, imu, pose, fault_status, v_ref, thrust, loop_stats)")]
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
        ImuSample::NAME => writer::<ImuSample>(t, out),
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
        let mut taken = 0;
        let mut refused = None;
        for rec in self.tail[..whole].chunks_exact(size) {
            taken += size;
            let v: T = bytemuck::pod_read_unaligned(rec);
            let h = *v.header();
            if h.schema_version != self.version {
                refused = Some(TransportError::SampleVersion {
                    stream: T::NAME,
                    tick: h.tick,
                    got: h.schema_version,
                    want: self.version,
                });
                break;
            }
            if h.checksum != hoverguard_schemas::checksum(&v) {
                self.corrupt += 1;
                continue;
            }
            out.push(v);
        }
        // each record is read once, the refused one too
        self.tail.drain(..taken);
        match refused {
            Some(source) => Err(SpoolError::Transport {
                stream: T::NAME.to_string(),
                source,
            }),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hoverguard_schemas::{checksum, SCHEMA_VERSION};

    fn truth(tick: u64, version: u32) -> PlantTruth {
        let mut v = PlantTruth {
            z: tick as f64 / 100.0,
            ..Default::default()
        };
        v.header.tick = tick;
        v.header.schema_version = version;
        v.header.checksum = checksum(&v);
        v
    }

    #[test]
    fn a_reader_takes_whole_records_drops_corrupt_ones_and_refuses_another_version() {
        let dir = tempfile::tempdir().unwrap();
        let path = spool_path(dir.path(), PlantTruth::NAME);
        assert!(path.ends_with("spool/truth.bin"));
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let mut corrupt = truth(1, SCHEMA_VERSION);
        corrupt.z += 1.0;
        let mut bytes = Vec::new();
        for v in [truth(0, SCHEMA_VERSION), corrupt, truth(2, SCHEMA_VERSION)] {
            bytes.extend_from_slice(bytemuck::bytes_of(&v));
        }
        let cut = bytemuck::bytes_of(&truth(3, SCHEMA_VERSION)).to_vec();
        // the next record half written: it waits for its other half
        bytes.extend_from_slice(&cut[..20]);
        std::fs::write(&path, &bytes).unwrap();
        let mut r = SpoolReader::<PlantTruth>::new(dir.path(), SCHEMA_VERSION);
        let mut got = Vec::new();
        r.drain(&mut got).unwrap();
        assert_eq!(
            got.iter().map(|v| v.header.tick).collect::<Vec<_>>(),
            [0, 2]
        );
        assert_eq!(r.corrupt, 1);
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        f.write_all(&cut[20..]).unwrap();
        f.write_all(bytemuck::bytes_of(&truth(4, SCHEMA_VERSION + 1)))
            .unwrap();
        got.clear();
        let e = r.drain(&mut got).unwrap_err();
        assert_eq!(got.iter().map(|v| v.header.tick).collect::<Vec<_>>(), [3]);
        assert!(
            format!("{:?}", e).contains("SampleVersion"),
            "another version is refused: {e:?}"
        );
    }

    #[test]
    fn a_spool_not_yet_made_reads_as_empty_and_an_unknown_stream_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = SpoolReader::<PlantTruth>::new(dir.path(), SCHEMA_VERSION);
        let mut got = Vec::new();
        r.drain(&mut got).unwrap();
        assert!(got.is_empty());
        let e = SpoolError::Unknown("bulk/frame".into()).to_string();
        assert!(e.contains("`bulk/frame`"), "{e}");
    }
}
