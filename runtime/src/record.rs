//! A flight's record: what entered a service's run from outside its seed,
//! written by the service itself as it flies, so that the lockstep run can
//! fly it again exactly (`runtime replay`).
//!
//! One file per service incarnation, `<out>/records/<service>.<incarnation>`:
//! a header, then entries `[kind u8][len u32][payload]`, every number
//! little-endian, every string `[len u8][utf-8]` (see `docs/replay.md` for
//! a reader in another language). An incarnation that ended on its own
//! closes its file with an `End` entry: the count of entries before it,
//! the entries its loops could not hand over, and an FNV-1a hash of their
//! bytes. Loops hand entries to a writer thread through a bounded channel,
//! so no real-time thread waits on a file; the writer appends each at
//! once (O_APPEND), so that the record outlives any other process's death.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::Arc;
use thiserror::Error;

/// The first bytes of a record file.
pub const MAGIC: &[u8; 8] = b"HGRECORD";
/// The format's version: a reader refuses any other.
pub const VERSION: u32 = 1;
/// Entries a writer's channel holds before a loop counts a loss.
const CHANNEL: usize = 4096;

/// `used` of a [`Entry::Held`] when the input had no sample yet.
pub const NO_SAMPLE: u64 = u64::MAX;

#[derive(Debug, Error)]
pub enum RecordError {
    #[error("record {path}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("record {path}: not a flight record (no `HGRECORD` header)")]
    NotARecord { path: PathBuf },
    #[error("record {path}: version {found}, this build reads version {VERSION}")]
    Version { path: PathBuf, found: u32 },
    #[error("record {path}: cut short at byte {at}: {what}")]
    Truncated {
        path: PathBuf,
        at: usize,
        what: &'static str,
    },
    #[error("record {path}: its end entry counts {counted} entries and hash {hash:016x}, the file holds {found} with hash {found_hash:016x}")]
    Mismatch {
        path: PathBuf,
        counted: u64,
        found: u64,
        hash: u64,
        found_hash: u64,
    },
}

/// `node` began from its snapshot of resume tick `resume` (its bytes),
/// its first release `first`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Restart {
    pub node: String,
    pub resume: u64,
    pub first: u64,
    pub state: Vec<u8>,
}

/// One entry of a record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Entry {
    /// Release `release` of `node` took from `stream` the sample of tick
    /// `used` ([`NO_SAMPLE`]: none yet), not the one in force, `want`.
    Held {
        node: String,
        stream: String,
        release: u64,
        want: u64,
        used: u64,
    },
    /// A node began again from its snapshot.
    Restart(Restart),
    /// An outside datagram that `node` took before its release `tick`.
    Ingress {
        node: String,
        tick: u64,
        bytes: Vec<u8>,
    },
    /// A fault acted out at `tick`: a process fault by `node` itself (exit,
    /// hang) at its release; a transport fault by the publishing node on
    /// its sample of `tick`; a launcher's (kill, stall, stall_end,
    /// cpu_hog, cpu_hog_end; `node` its target) at the flight's tick then.
    Fault {
        node: String,
        kind: String,
        tick: u64,
    },
    /// Under LET, `node`'s job of release `tick` ended `by_ns` past its
    /// LET's end: its outputs were not sent (its consumers held).
    LetOverrun { node: String, tick: u64, by_ns: u64 },
    /// Under LET, `node` skipped its release `release` (no step, no
    /// output), after an overrun, by its `on_overrun = "skip"`.
    Skipped { node: String, release: u64 },
    /// The incarnation's end: entries before it, entries lost, their hash.
    End { entries: u64, lost: u64, hash: u64 },
}

const HELD: u8 = 1;
const RESTART: u8 = 2;
const INGRESS: u8 = 3;
const FAULT: u8 = 4;
const LET_OVERRUN: u8 = 5;
const SKIPPED: u8 = 6;
const END: u8 = 255;

impl Entry {
    /// The entry's bytes as the file holds them.
    pub fn encode(&self) -> Vec<u8> {
        let mut p = Vec::with_capacity(64);
        let kind = match self {
            Entry::Held {
                node,
                stream,
                release,
                want,
                used,
            } => return held_bytes(node, stream, [*release, *want, *used]),
            Entry::Restart(r) => {
                put_str(&mut p, &r.node);
                put_u64s(&mut p, &[r.resume, r.first]);
                p.extend_from_slice(&r.state);
                RESTART
            }
            Entry::Ingress { node, tick, bytes } => {
                put_str(&mut p, node);
                put_u64s(&mut p, &[*tick]);
                p.extend_from_slice(bytes);
                INGRESS
            }
            Entry::Fault { node, kind, tick } => return fault_bytes(node, kind, *tick),
            Entry::LetOverrun { node, tick, by_ns } => {
                put_str(&mut p, node);
                put_u64s(&mut p, &[*tick, *by_ns]);
                LET_OVERRUN
            }
            Entry::Skipped { node, release } => {
                put_str(&mut p, node);
                put_u64s(&mut p, &[*release]);
                SKIPPED
            }
            Entry::End {
                entries,
                lost,
                hash,
            } => {
                put_u64s(&mut p, &[*entries, *lost, *hash]);
                END
            }
        };
        framed(kind, &p)
    }
}

/// An entry's bytes: its kind, its payload's length, the payload.
fn framed(kind: u8, p: &[u8]) -> Vec<u8> {
    let mut e = Vec::with_capacity(5 + p.len());
    e.push(kind);
    e.extend_from_slice(&(p.len() as u32).to_le_bytes());
    e.extend_from_slice(p);
    e
}

/// A hold's bytes: `[release, want, used]`.
fn held_bytes(node: &str, stream: &str, ticks: [u64; 3]) -> Vec<u8> {
    let mut p = Vec::with_capacity(2 + node.len() + stream.len() + 24);
    put_str(&mut p, node);
    put_str(&mut p, stream);
    put_u64s(&mut p, &ticks);
    framed(HELD, &p)
}

/// A fault's bytes.
fn fault_bytes(node: &str, kind: &str, tick: u64) -> Vec<u8> {
    let mut p = Vec::with_capacity(2 + node.len() + kind.len() + 8);
    put_str(&mut p, node);
    put_str(&mut p, kind);
    put_u64s(&mut p, &[tick]);
    framed(FAULT, &p)
}

/// What a loop hands the writer: a hold or a fault as names and ticks (no
/// allocation on a real-time thread), any other entry as its bytes.
enum Put {
    Held {
        node: &'static str,
        stream: &'static str,
        ticks: [u64; 3],
    },
    Fault {
        node: &'static str,
        kind: &'static str,
        tick: u64,
    },
    Bytes(Vec<u8>),
}

fn put_str(p: &mut Vec<u8>, s: &str) {
    // names are short: a longer one is cut at a character boundary
    let mut n = s.len().min(255);
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    p.push(n as u8);
    p.extend_from_slice(&s.as_bytes()[..n]);
}

fn put_u64s(p: &mut Vec<u8>, xs: &[u64]) {
    for x in xs {
        p.extend_from_slice(&x.to_le_bytes());
    }
}

/// FNV-1a over `bytes`, from `h` ([`FNV_START`] for a fresh hash): the
/// record's hash of its entries, and the one string hash of the tree.
pub fn fnv1a(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    h
}
/// FNV-1a's offset basis.
pub const FNV_START: u64 = 0xcbf2_9ce4_8422_2325;

/// The service name of a launcher's record (`launcher.<pid>`): the faults
/// it injected, informational, kept even if cut short.
pub const LAUNCHER: &str = "launcher";

/// Where incarnation `incarnation` of `service` records the flight in `out`.
pub fn record_path(out: &Path, service: &str, incarnation: u32) -> PathBuf {
    out.join("records").join(format!("{service}.{incarnation}"))
}

/// A service's record as it flies: [`Recorder`]s for its loops, a writer
/// thread that appends what they hand over.
pub struct RecordWriter {
    tx: Option<SyncSender<Put>>,
    lost: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<Result<(), RecordError>>>,
}

/// What a loop holds of its service's record: entries handed over, never
/// waited on.
#[derive(Clone)]
pub struct Recorder {
    tx: SyncSender<Put>,
    lost: Arc<AtomicU64>,
}

impl Recorder {
    /// Hands `e` to the writer; a full channel counts it lost.
    pub fn put(&self, e: &Entry) {
        self.send(Put::Bytes(e.encode()));
    }

    /// Hands over a hold: release `release` of `node` took from `stream`
    /// the sample of tick `used`, not `want` (see [`Entry::Held`]).
    pub fn held(
        &self,
        node: &'static str,
        stream: &'static str,
        release: u64,
        want: u64,
        used: u64,
    ) {
        self.send(Put::Held {
            node,
            stream,
            ticks: [release, want, used],
        });
    }

    /// Hands over a fault that `node` acted out at its release `tick`
    /// (see [`Entry::Fault`]).
    pub fn fault(&self, node: &'static str, kind: &'static str, tick: u64) {
        self.send(Put::Fault { node, kind, tick });
    }

    fn send(&self, p: Put) {
        match self.tx.try_send(p) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.lost.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

impl RecordWriter {
    /// Creates `path` (a new incarnation's file: any old one is replaced)
    /// with its header, and starts the writer thread.
    pub fn create(path: &Path, service: &str, incarnation: u32) -> Result<Self, RecordError> {
        let io = |source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Some(d) = path.parent() {
            std::fs::create_dir_all(d).map_err(io)?;
        }
        let mut f = File::create(path).map_err(io)?;
        let mut head = MAGIC.to_vec();
        head.extend_from_slice(&VERSION.to_le_bytes());
        head.extend_from_slice(&incarnation.to_le_bytes());
        put_str(&mut head, service);
        f.write_all(&head).map_err(io)?;
        let (tx, rx) = sync_channel::<Put>(CHANNEL);
        let lost = Arc::new(AtomicU64::new(0));
        let (path, lost2) = (path.to_path_buf(), lost.clone());
        let thread = std::thread::Builder::new()
            .name("record".into())
            .spawn(move || -> Result<(), RecordError> {
                let io = |source| RecordError::Io {
                    path: path.clone(),
                    source,
                };
                let (mut n, mut hash) = (0u64, FNV_START);
                for put in rx {
                    let e = match put {
                        Put::Held {
                            node,
                            stream,
                            ticks,
                        } => held_bytes(node, stream, ticks),
                        Put::Fault { node, kind, tick } => fault_bytes(node, kind, tick),
                        Put::Bytes(e) => e,
                    };
                    f.write_all(&e).map_err(io)?;
                    n += 1;
                    hash = fnv1a(hash, &e);
                }
                let end = Entry::End {
                    entries: n,
                    lost: lost2.load(Ordering::Relaxed),
                    hash,
                };
                f.write_all(&end.encode()).map_err(io)?;
                f.sync_all().map_err(io)
            })
            .map_err(io)?;
        Ok(Self {
            tx: Some(tx),
            lost,
            thread: Some(thread),
        })
    }

    pub fn recorder(&self) -> Option<Recorder> {
        self.tx.as_ref().map(|tx| Recorder {
            tx: tx.clone(),
            lost: self.lost.clone(),
        })
    }

    /// Writes `e` and waits until it is handed over (set-up, not a loop).
    pub fn put_now(&self, e: &Entry) {
        if let Some(tx) = &self.tx {
            if tx.send(Put::Bytes(e.encode())).is_err() {
                self.lost.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Closes the record with its end entry, once every [`Recorder`] is
    /// dropped.
    pub fn finish(mut self) -> Result<(), RecordError> {
        self.tx.take();
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Ok(()),
            None => Ok(()),
        }
    }
}

/// A record read back.
#[derive(Clone, Debug)]
pub struct Record {
    pub service: String,
    pub incarnation: u32,
    /// Every entry before the end, in order.
    pub entries: Vec<Entry>,
    /// (entries lost) when the incarnation closed its record; None when it
    /// did not (it died, or the file was cut).
    pub end: Option<u64>,
}

impl Record {
    /// Reads and checks a record file: its header, whole entries, and the
    /// end entry's count and hash where there is one.
    pub fn read(path: &Path) -> Result<Self, RecordError> {
        let b = std::fs::read(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut r = Reader { b: &b, at: 0, path };
        if b.len() < 8 || &b[..8] != MAGIC {
            return Err(RecordError::NotARecord {
                path: path.to_path_buf(),
            });
        }
        r.at = 8;
        let found = r.u32("the header's version")?;
        if found != VERSION {
            return Err(RecordError::Version {
                path: path.to_path_buf(),
                found,
            });
        }
        let incarnation = r.u32("the header's incarnation")?;
        let service = r.str("the header's service")?;
        let (mut entries, mut hash) = (Vec::new(), FNV_START);
        while r.at < b.len() {
            let start = r.at;
            let (kind, payload) = r.entry()?;
            if kind == END {
                let mut p = Reader {
                    b: payload,
                    at: 0,
                    path,
                };
                let (counted, lost, h) = (p.u64("end")?, p.u64("end")?, p.u64("end")?);
                if counted != entries.len() as u64 || h != hash {
                    return Err(RecordError::Mismatch {
                        path: path.to_path_buf(),
                        counted,
                        found: entries.len() as u64,
                        hash: h,
                        found_hash: hash,
                    });
                }
                return Ok(Self {
                    service,
                    incarnation,
                    entries,
                    end: Some(lost),
                });
            }
            hash = fnv1a(hash, &b[start..r.at]);
            entries.push(decode(kind, payload, path)?);
        }
        Ok(Self {
            service,
            incarnation,
            entries,
            end: None,
        })
    }
}

fn decode(kind: u8, payload: &[u8], path: &Path) -> Result<Entry, RecordError> {
    let mut p = Reader {
        b: payload,
        at: 0,
        path,
    };
    Ok(match kind {
        HELD => Entry::Held {
            node: p.str("a hold's node")?,
            stream: p.str("a hold's stream")?,
            release: p.u64("a hold's release")?,
            want: p.u64("a hold's tick in force")?,
            used: p.u64("a hold's tick used")?,
        },
        RESTART => Entry::Restart(Restart {
            node: p.str("a restart's node")?,
            resume: p.u64("a restart's resume tick")?,
            first: p.u64("a restart's first release")?,
            state: p.rest(),
        }),
        INGRESS => Entry::Ingress {
            node: p.str("a datagram's node")?,
            tick: p.u64("a datagram's tick")?,
            bytes: p.rest(),
        },
        FAULT => Entry::Fault {
            node: p.str("a fault's node")?,
            kind: p.str("a fault's kind")?,
            tick: p.u64("a fault's tick")?,
        },
        LET_OVERRUN => Entry::LetOverrun {
            node: p.str("an overrun's node")?,
            tick: p.u64("an overrun's release")?,
            by_ns: p.u64("an overrun's lateness")?,
        },
        SKIPPED => Entry::Skipped {
            node: p.str("a skip's node")?,
            release: p.u64("a skip's release")?,
        },
        _ => {
            return Err(RecordError::Truncated {
                path: path.to_path_buf(),
                at: 0,
                what: "an entry of an unknown kind",
            })
        }
    })
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
    path: &'a Path,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], RecordError> {
        let s = self
            .b
            .get(self.at..self.at + n)
            .ok_or_else(|| RecordError::Truncated {
                path: self.path.to_path_buf(),
                at: self.at,
                what,
            })?;
        self.at += n;
        Ok(s)
    }

    fn u32(&mut self, what: &'static str) -> Result<u32, RecordError> {
        let s = self.take(4, what)?;
        Ok(u32::from_le_bytes(s.try_into().expect("4 bytes")))
    }

    fn u64(&mut self, what: &'static str) -> Result<u64, RecordError> {
        let s = self.take(8, what)?;
        Ok(u64::from_le_bytes(s.try_into().expect("8 bytes")))
    }

    fn str(&mut self, what: &'static str) -> Result<String, RecordError> {
        let n = self.take(1, what)?[0] as usize;
        let s = self.take(n, what)?;
        String::from_utf8(s.to_vec()).map_err(|_| RecordError::Truncated {
            path: self.path.to_path_buf(),
            at: self.at,
            what,
        })
    }

    fn rest(&mut self) -> Vec<u8> {
        let s = self.b[self.at..].to_vec();
        self.at = self.b.len();
        s
    }

    /// One entry: its kind and payload.
    fn entry(&mut self) -> Result<(u8, &'a [u8]), RecordError> {
        let kind = self.take(1, "an entry's kind")?[0];
        let n = self.u32("an entry's length")? as usize;
        Ok((kind, self.take(n, "an entry's payload")?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries() -> Vec<Entry> {
        vec![
            Entry::Held {
                node: "plant".into(),
                stream: "thrust".into(),
                release: 412,
                want: 412,
                used: 409,
            },
            Entry::Held {
                node: "outer".into(),
                stream: "pose".into(),
                release: 3,
                want: 0,
                used: NO_SAMPLE,
            },
            Entry::Restart(Restart {
                node: "inner".into(),
                resume: 400,
                first: 415,
                state: vec![1, 2, 3, 250],
            }),
            Entry::Ingress {
                node: "slam".into(),
                tick: 77,
                bytes: b"0.5 0 0 0.42\n".to_vec(),
            },
            Entry::Fault {
                node: "sensors".into(),
                kind: "exit".into(),
                tick: 201,
            },
            Entry::LetOverrun {
                node: "detector".into(),
                tick: 305,
                by_ns: 1_234_567,
            },
            Entry::Skipped {
                node: "detector".into(),
                release: 310,
            },
        ]
    }

    #[test]
    fn a_record_reads_back_as_written_and_a_cut_or_foreign_one_is_refused_naming_why() {
        let dir = tempfile::tempdir().unwrap();
        let path = record_path(dir.path(), "ftc_control", 2);
        let w = RecordWriter::create(&path, "ftc_control", 2).unwrap();
        let rec = w.recorder().unwrap();
        // the first hold and the fault as a loop hands them over (names
        // and ticks), the rest as entries: one file either way
        rec.held("plant", "thrust", 412, 412, 409);
        for e in &entries()[1..4] {
            rec.put(e);
        }
        rec.fault("sensors", "exit", 201);
        for e in &entries()[5..] {
            rec.put(e);
        }
        drop(rec);
        w.finish().unwrap();
        let r = Record::read(&path).unwrap();
        assert_eq!((r.service.as_str(), r.incarnation), ("ftc_control", 2));
        assert_eq!(r.entries, entries());
        assert_eq!(r.end, Some(0));
        // cut inside its end entry: the entries before it, and no end
        let b = std::fs::read(&path).unwrap();
        let cut = dir.path().join("cut");
        std::fs::write(&cut, &b[..b.len() - 30]).unwrap();
        let e = Record::read(&cut).unwrap_err().to_string();
        assert!(e.contains("cut short"), "{e}");
        // cut at an entry's end: read, with no end entry
        let whole = b.len()
            - Entry::End {
                entries: 0,
                lost: 0,
                hash: 0,
            }
            .encode()
            .len();
        std::fs::write(&cut, &b[..whole]).unwrap();
        let r = Record::read(&cut).unwrap();
        assert_eq!((r.entries.len(), r.end), (entries().len(), None));
        // an entry changed under its end's hash
        let mut bad = b.clone();
        bad[whole - 1] ^= 1;
        std::fs::write(&cut, &bad).unwrap();
        let e = Record::read(&cut).unwrap_err().to_string();
        assert!(e.contains("hash"), "{e}");
        let mut other = b.clone();
        other[8] = 9;
        std::fs::write(&cut, &other).unwrap();
        let e = Record::read(&cut).unwrap_err().to_string();
        assert!(e.contains("version 9"), "{e}");
        std::fs::write(&cut, b"not a record").unwrap();
        let e = Record::read(&cut).unwrap_err().to_string();
        assert!(e.contains("not a flight record"), "{e}");
    }
}
