//! Result files that are never seen half-written: each is written to a
//! temporary file beside it and renamed over it, so a reader, or a process
//! that dies half-way, sees the old file or the new one, whole.

use std::io::Write;
use std::path::Path;

/// Writes a result file: atomically, and synced (the file, then its
/// folder's entry), so that a power cut after it returns cannot tear it.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write(path, bytes, true)
}

/// As [`write_atomic`], without the syncs: for the restore file a restart
/// waits on, where an fsync would add to the restart's latency and only a
/// power cut, which ends the flight too, could tear it.
pub fn write_atomic_unsynced(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write(path, bytes, false)
}

fn write(path: &Path, bytes: &[u8], sync: bool) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    // removed on any error before the rename
    let mut tmp = tempfile::NamedTempFile::new_in(dir)?;
    // a temporary file is the owner's alone; a result is readable by all,
    // as `File::create` under the usual umask makes it
    use std::os::unix::fs::PermissionsExt;
    tmp.as_file()
        .set_permissions(std::fs::Permissions::from_mode(0o644))?;
    tmp.write_all(bytes)?;
    if sync {
        tmp.as_file().sync_all()?;
    }
    tmp.persist(path).map_err(|e| e.error)?;
    if sync {
        std::fs::File::open(dir)?.sync_all()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_is_replaced_whole_and_no_temporary_is_left() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("summary.json");
        write_atomic(&p, b"first").unwrap();
        write_atomic_unsynced(&p, b"second, longer").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second, longer");
        let names: Vec<_> = std::fs::read_dir(d.path()).unwrap().flatten().collect();
        assert_eq!(names.len(), 1, "only the file itself");
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o644);
        // a folder that does not exist: an error, nothing written
        assert!(write_atomic(&d.path().join("no/such.json"), b"x").is_err());
    }
}
