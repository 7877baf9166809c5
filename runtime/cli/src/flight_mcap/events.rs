//! `events.jsonl` followed as it grows: the supervisor and the keeper both
//! append to it, so the file, not either writer, is where every event is.

use super::writer::{FlightMcap, McapFileError};
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// Where the next whole line of `events.jsonl` starts.
pub struct EventTail {
    path: PathBuf,
    offset: u64,
    lines: u32,
    buf: Vec<u8>,
}

impl EventTail {
    /// From the start of the file (an adopted flight's events included).
    pub fn new(path: &Path) -> Self {
        Self {
            path: path.to_path_buf(),
            offset: 0,
            lines: 0,
            buf: Vec::new(),
        }
    }

    /// Writes each whole line appended since the last call; a line still
    /// being written waits for its newline. No file yet: nothing.
    pub fn follow(&mut self, to: &mut FlightMcap) -> Result<(), McapFileError> {
        let err = |source| McapFileError::Read {
            path: to.path().to_path_buf(),
            file: self.path.clone(),
            source,
        };
        let mut f = match std::fs::File::open(&self.path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(e) => return Err(err(e)),
        };
        self.buf.clear();
        f.seek(SeekFrom::Start(self.offset)).map_err(err)?;
        f.read_to_end(&mut self.buf).map_err(err)?;
        let Some(end) = self.buf.iter().rposition(|&b| b == b'\n') else {
            return Ok(());
        };
        for line in self.buf[..end].split(|&b| b == b'\n') {
            self.lines += 1;
            to.event(&String::from_utf8_lossy(line), self.lines)?;
        }
        self.offset += end as u64 + 1;
        Ok(())
    }
}
