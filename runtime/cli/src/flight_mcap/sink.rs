//! A launch's `flight.mcap` as the monitor feeds it: a write that fails
//! (a full disk) ends the file, never the flight. The file keeps what was
//! flushed before, `trace.csv` goes on, and the summary says why.

use super::events::EventTail;
use super::writer::{FlightMcap, McapFileError};
use hoverguard_schemas::Sample;
use std::path::{Path, PathBuf};

/// `flight.mcap` being written, with `events.jsonl` followed into it.
pub struct Sink {
    file: Option<FlightMcap>,
    tail: EventTail,
    /// Why the file ended before the flight, if it did.
    failed: Option<String>,
}

impl Sink {
    /// `file` (none under `--no-mcap`), following `events`.
    pub fn new(file: Option<FlightMcap>, events: &Path) -> Self {
        Self {
            file,
            tail: EventTail::new(events),
            failed: None,
        }
    }

    fn stop(&mut self, e: McapFileError) {
        let why = hoverguard_runtime::errors::chain(&e);
        eprintln!("warning: {why}; the flight goes on without it (trace.csv is whole)");
        self.failed = Some(why);
        self.file = None;
    }

    fn run(
        &mut self,
        f: impl FnOnce(&mut FlightMcap, &mut EventTail) -> Result<(), McapFileError>,
    ) {
        if let Some(m) = &mut self.file {
            if let Err(e) = f(m, &mut self.tail) {
                self.stop(e);
            }
        }
    }

    /// Each of `vs` as published, at its `publish_ns`.
    pub fn samples<T: Sample + serde::Serialize + Default>(&mut self, vs: &[T]) {
        self.run(|m, _| {
            vs.iter()
                .try_for_each(|v| m.sample(v, v.header().publish_ns))
        });
    }

    /// Once a second: the events logged since, and the chunk written out
    /// (the monitor polls far more often; `events.jsonl` is read then only).
    pub fn events_and_flush(&mut self) {
        self.run(|m, t| {
            if !m.flush_due() {
                return Ok(());
            }
            t.follow(m)?;
            m.flush()
        });
    }

    /// Why the file ended early, if it did.
    pub fn failed(&self) -> Option<&str> {
        self.failed.as_deref()
    }

    /// The rest of the events, `files` attached (named under `out`), the
    /// indexes and the summary: the file's size, if one was written whole.
    pub fn close(&mut self, out: &Path, files: &[PathBuf]) -> Option<u64> {
        let mut m = self.file.take()?;
        let now = hoverguard_runtime::clock::monotonic_ns();
        match self
            .tail
            .follow(&mut m)
            .and_then(|()| m.finish(out, files, now))
        {
            Ok(n) => Some(n),
            Err(e) => {
                self.stop(e);
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hoverguard_schemas::PlantTruth;
    use std::io::{Cursor, Seek, SeekFrom, Write};

    struct Filling(Cursor<Vec<u8>>);
    impl Write for Filling {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            if self.0.position() + b.len() as u64 > 20_000 {
                return Err(std::io::ErrorKind::StorageFull.into());
            }
            self.0.write(b)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    impl Seek for Filling {
        fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
            self.0.seek(to)
        }
    }

    #[test]
    fn a_write_that_fails_ends_the_file_not_the_flight() {
        // a disk that fills after the file's first 20 KB
        let out = Box::new(Filling(std::io::Cursor::new(Vec::new())));
        let m = FlightMcap::over(out, None, Path::new("full.mcap"), &[]).unwrap();
        let mut s = Sink::new(Some(m), Path::new("/nonexistent/events.jsonl"));
        let t = PlantTruth::default();
        s.samples(&[t; 100]);
        assert!(s.failed().is_none(), "nothing written out yet");
        s.file.as_mut().unwrap().flushed -= super::super::writer::FLUSH_EVERY;
        s.events_and_flush();
        let why = s.failed().expect("the flush fails").to_string();
        assert!(
            why.contains("full.mcap") && why.contains("no storage space"),
            "{why}"
        );
        // the rest is a no-op, and no file is closed
        s.samples(&[t]);
        s.events_and_flush();
        assert_eq!(s.close(Path::new("/"), &[]), None);
        assert_eq!(s.failed(), Some(why.as_str()));
    }
}
