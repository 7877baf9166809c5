//! Result files that are never seen half-written.

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `<path>.tmp` and renames it over `path`: a reader, or
/// a process that dies half-way, never sees half a file. (No fsync: a restart
/// waits on this, and only a power cut could tear it.)
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    let r = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        std::fs::rename(&tmp, path)
    })();
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}
