//! Where a run's iceoryx2 files live: one root per user, one folder and one
//! shared-memory prefix per run.
//!
//! - The user's root is `$XDG_RUNTIME_DIR/hoverguard`, or `/tmp/hoverguard-<uid>`
//!   where that variable is unset (as under `su` or `runuser`). It is made
//!   mode 0700 and must belong to the user, so one user's files never block
//!   another's (iceoryx2's default `/tmp/iceoryx2` is made 0750 by whoever
//!   comes first).
//! - A run keeps its iceoryx2 files in `<root>/<run>/` and names its
//!   `/dev/shm` segments `hg<hash of uid and run>_…`, so runs stay apart by run id and
//!   everything a run made can be found and removed by name, even a segment
//!   that iceoryx2 left half-made after a failed creation.
//! - Each process of a run holds a shared `flock` on `<root>/<run>/.lock`.
//!   The last one out removes the run's files; a run whose processes all died
//!   is removed by the next [`RunSpace::open`] of that user.
//! - `<root>/<run>/config/iceoryx2.toml` is the run's iceoryx2 config, so the
//!   `iox2` CLI sees the run when started in `<root>/<run>`.

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, Path as IoxPath, SemanticString};
use rustix::fs::{flock, FlockOperation};
use std::fs::File;
use std::os::unix::fs::{DirBuilderExt, MetadataExt};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The run's iceoryx2 config, under its folder (`RunSpace::config_file`).
pub const CONFIG_FILE: &str = "config/iceoryx2.toml";

#[derive(Debug, Error)]
pub enum SpaceError {
    #[error("run id `{0}`: use 1 to 40 letters, digits, `-` or `_`")]
    RunId(String),
    #[error("iceoryx2 root {path}: {reason}")]
    Root { path: String, reason: String },
    #[error("iceoryx2 root {path}: not usable as an iceoryx2 {what}")]
    Name {
        path: String,
        what: &'static str,
        source: iceoryx2::prelude::SemanticStringError,
    },
    #[error("iceoryx2 root {path}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

fn euid() -> u32 {
    rustix::process::geteuid().as_raw()
}

/// Where the root comes from, for `runtime doctor`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RootSource {
    XdgRuntimeDir,
    TmpPerUid,
}

/// The user's iceoryx2 root (not created).
pub fn user_root() -> (PathBuf, RootSource) {
    if let Some(x) = std::env::var_os("XDG_RUNTIME_DIR") {
        let p = PathBuf::from(x);
        // only a folder of this user's own is a runtime dir for this process
        if p.is_absolute() && std::fs::metadata(&p).is_ok_and(|m| m.is_dir() && m.uid() == euid()) {
            return (p.join("hoverguard"), RootSource::XdgRuntimeDir);
        }
    }
    (
        PathBuf::from(format!("/tmp/hoverguard-{}", euid())),
        RootSource::TmpPerUid,
    )
}

/// Checks that `p` is a real folder of this user that nobody else may write.
pub fn check_owned_dir(p: &Path) -> Result<(), SpaceError> {
    let path = p.display().to_string();
    let m = std::fs::symlink_metadata(p).map_err(|source| SpaceError::Io {
        path: path.clone(),
        source,
    })?;
    if m.file_type().is_symlink() || !m.is_dir() {
        return Err(SpaceError::Root {
            path,
            reason: "is not a folder (a symbolic link or a file is refused)".into(),
        });
    }
    if m.uid() != euid() {
        return Err(SpaceError::Root {
            path,
            reason: format!(
                "belongs to uid {}, not to this user (uid {}); remove it or set XDG_RUNTIME_DIR",
                m.uid(),
                euid()
            ),
        });
    }
    if m.mode() & 0o022 != 0 {
        return Err(SpaceError::Root {
            path,
            reason: format!(
                "mode {:o} lets others write; chmod 700 it",
                m.mode() & 0o777
            ),
        });
    }
    Ok(())
}

/// Creates (mode 0700) or checks the user's root.
pub fn ensure_user_root() -> Result<PathBuf, SpaceError> {
    let (root, _) = user_root();
    if std::fs::symlink_metadata(&root).is_err() {
        match std::fs::DirBuilder::new().mode(0o700).create(&root) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(source) => {
                return Err(SpaceError::Io {
                    path: root.display().to_string(),
                    source,
                })
            }
        }
    }
    check_owned_dir(&root)?;
    Ok(root)
}

/// The longest path of a unix socket (`sun_path` holds 108 bytes with its NUL).
const SOCKET_PATH_MAX: usize = 107;

/// iceoryx2 puts each event's unix datagram socket in the root as
/// `<prefix><u128 id>.event`: the root must leave room for the longest.
fn check_socket_room(dir: &Path, run: &str) -> Result<(), SpaceError> {
    let longest = dir.as_os_str().len() + 1 + shm_prefix(run).len() + 39 + ".event".len();
    if longest > SOCKET_PATH_MAX {
        return Err(SpaceError::Root {
            path: dir.display().to_string(),
            reason: format!(
                "too long: iceoryx2's event sockets in it would need {longest} bytes, over the {SOCKET_PATH_MAX} of a unix socket path; set XDG_RUNTIME_DIR to a shorter folder, or use a shorter --run"
            ),
        });
    }
    Ok(())
}

/// Whether runs of the launcher fit under `root` (its longest run id).
pub fn check_root_room(root: &Path) -> Result<(), SpaceError> {
    // PID_MAX_LIMIT: 2^22 on 64-bit Linux
    let run = new_run_id(1 << 22, u64::MAX);
    check_socket_room(&root.join(&run), &run)
}

/// A run id of 10 characters or so, unique on this machine: the launcher's
/// pid and the time, in base 36 (short ids keep socket paths short).
pub fn new_run_id(pid: u32, now_ns: u64) -> String {
    fn b36(mut n: u64) -> String {
        let digits = b"0123456789abcdefghijklmnopqrstuvwxyz";
        let mut v = Vec::new();
        loop {
            v.push(digits[(n % 36) as usize]);
            n /= 36;
            if n == 0 {
                break;
            }
        }
        v.reverse();
        String::from_utf8(v).expect("ascii digits")
    }
    format!("{}-{}", b36(pid as u64), b36(now_ns % 36u64.pow(6)))
}

pub fn check_run_id(run: &str) -> Result<(), SpaceError> {
    let ok = !run.is_empty()
        && run.len() <= 40
        && run
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if ok {
        Ok(())
    } else {
        Err(SpaceError::RunId(run.to_string()))
    }
}

/// The `/dev/shm` name prefix of a run of this user.
/// `hg` and ten base-36 digits of a hash of the uid and the run id: unique to
/// the run, and short, because iceoryx2 also names each event's unix socket
/// (at most 107 bytes of path) with it.
pub fn shm_prefix(run: &str) -> String {
    let h = format!("{}:{run}", euid())
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
        });
    let mut n = h % 36u64.pow(10);
    let mut digits = [b'0'; 10];
    for d in digits.iter_mut().rev() {
        *d = b"0123456789abcdefghijklmnopqrstuvwxyz"[(n % 36) as usize];
        n /= 36;
    }
    format!("hg{}_", std::str::from_utf8(&digits).expect("ascii digits"))
}

/// One run's share of the user's root, held while a process takes part in it.
pub struct RunSpace {
    run: String,
    dir: PathBuf,
    config: Config,
    lock: Option<File>,
}

/// Whether this process may take the run's lock alone: no other holds it.
fn alone(lock: &File) -> bool {
    flock(lock, FlockOperation::NonBlockingLockExclusive).is_ok()
}

impl RunSpace {
    /// Joins run `run` (creating its folder if this process is the first) and
    /// removes what dead runs of this user left behind.
    pub fn open(run: &str) -> Result<Self, SpaceError> {
        check_run_id(run)?;
        let root = ensure_user_root()?;
        sweep_dead_runs(&root, run);
        let dir = root.join(run);
        check_socket_room(&dir, run)?;
        let io = |source| SpaceError::Io {
            path: dir.display().to_string(),
            source,
        };
        match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => check_owned_dir(&dir)?,
            Err(e) => return Err(io(e)),
        }
        let lock = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(dir.join(".lock"))
            .map_err(io)?;
        // rustix calls the kernel directly: its error is returned, not in errno
        flock(&lock, FlockOperation::LockShared).map_err(|e| io(e.into()))?;
        let config = run_config(&dir, run)?;
        // the iox2 CLI reads ./config/iceoryx2.toml: a copy lets it see the run
        let _ = std::fs::DirBuilder::new()
            .mode(0o700)
            .create(dir.join("config"));
        if let Ok(text) = toml::to_string(&config) {
            // every process of the run joins here: written whole, by rename,
            // and only when it differs, or a client reading it while another
            // service starts would parse half a file (and iceoryx2's defaults
            // for the rest: another root, where no service is found)
            let path = dir.join(CONFIG_FILE);
            if std::fs::read(&path).ok().as_deref() != Some(text.as_bytes()) {
                let _ = crate::files::write_atomic_unsynced(&path, text.as_bytes());
            }
        }
        Ok(Self {
            run: run.to_string(),
            dir,
            config,
            lock: Some(lock),
        })
    }

    pub fn run(&self) -> &str {
        &self.run
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The `/dev/shm` name prefix of the run.
    pub fn shm_prefix(&self) -> String {
        shm_prefix(&self.run)
    }

    /// Makes the run's segments in /dev/shm its owner's alone. iceoryx2 makes
    /// its global management segment (a node counter) world-writable on
    /// purpose, for a domain shared by users; a run is one user's.
    pub fn restrict_segments(&self) {
        use std::os::unix::fs::PermissionsExt;
        let prefix = self.shm_prefix();
        for e in std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
        {
            let n = e.file_name();
            let n = n.to_string_lossy();
            if !n.starts_with(&prefix) {
                continue;
            }
            if let Ok(m) = e.metadata() {
                if m.is_file() && m.uid() == euid() && m.permissions().mode() & 0o077 != 0 {
                    let _ = std::fs::set_permissions(
                        e.path(),
                        std::fs::Permissions::from_mode(m.permissions().mode() & 0o700),
                    );
                }
            }
        }
    }

    /// The iceoryx2 config of every node of the run.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The copy of the run's iceoryx2 config that outside clients (the
    /// iox2 CLI, a node in Python or C++) open the run's services with.
    pub fn config_file(&self) -> PathBuf {
        self.dir.join(CONFIG_FILE)
    }

    /// The run's files that exist now: its `/dev/shm` segments and the files
    /// iceoryx2 keeps in its folder (not the lock or the CLI's config copy).
    pub fn files(&self) -> Vec<PathBuf> {
        let mut v = shm_files(&shm_prefix(&self.run));
        let mut stack = vec![self.dir.clone()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
                let p = e.path();
                if p.is_dir() {
                    if p != self.dir.join("config") {
                        stack.push(p);
                    }
                } else if p != self.dir.join(".lock") {
                    v.push(p);
                }
            }
        }
        v.sort();
        v
    }
}

impl Drop for RunSpace {
    /// The last process of a run removes its files.
    fn drop(&mut self) {
        if let Some(lock) = self.lock.take() {
            if alone(&lock) {
                remove_run(&self.dir, &self.run);
            }
        }
    }
}

fn run_config(dir: &Path, run: &str) -> Result<Config, SpaceError> {
    let mut c = Config::default();
    // iceoryx2 joins entries to the root with its separator: keep the trailing one
    let root = format!("{}/", dir.display());
    let root = IoxPath::new(root.as_bytes()).map_err(|source| SpaceError::Name {
        path: dir.display().to_string(),
        what: "path",
        source,
    })?;
    c.global.set_root_path(&root);
    c.global.prefix =
        FileName::new(shm_prefix(run).as_bytes()).map_err(|source| SpaceError::Name {
            path: dir.display().to_string(),
            what: "file prefix",
            source,
        })?;
    Ok(c)
}

fn shm_files(prefix: &str) -> Vec<PathBuf> {
    std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .map(|e| e.path())
        .collect()
}

fn remove_run(dir: &Path, run: &str) {
    for f in shm_files(&shm_prefix(run)) {
        let _ = std::fs::remove_file(f);
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// A run folder younger than this is never swept.
const SWEEP_AFTER: std::time::Duration = std::time::Duration::from_secs(5);

/// Removes the runs of this user that no live process holds.
fn sweep_dead_runs(root: &Path, except: &str) {
    for e in std::fs::read_dir(root).into_iter().flatten().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name == except || check_run_id(&name).is_err() {
            continue;
        }
        let dir = e.path();
        // a run being created right now may not hold its lock yet
        let age = std::fs::metadata(&dir)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok());
        if age.is_none_or(|a| a < SWEEP_AFTER) {
            continue;
        }
        let free = match File::options().write(true).open(dir.join(".lock")) {
            Ok(lock) => alone(&lock),
            Err(_) => true,
        };
        if free {
            remove_run(&dir, &name);
        }
    }
}

/// Runs of this user now in the root, with whether a live process holds each.
pub fn runs() -> Vec<(String, bool)> {
    let (root, _) = user_root();
    let mut v = Vec::new();
    for e in std::fs::read_dir(&root).into_iter().flatten().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let held = File::options()
            .write(true)
            .open(e.path().join(".lock"))
            .is_ok_and(|f| {
                let free = alone(&f);
                !free
            });
        v.push((name, held));
    }
    v.sort();
    v
}

/// The permission bits of `p`.
#[cfg(test)]
fn mode_of(p: &Path) -> Option<u32> {
    std::fs::metadata(p).ok().map(|m| m.mode() & 0o777)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_are_short_and_a_root_too_long_for_sockets_is_refused() {
        let id = new_run_id(4_194_304, u64::MAX);
        assert!(check_run_id(&id).is_ok() && id.len() <= 12, "{id}");
        let long = PathBuf::from(format!("/tmp/{}", "d".repeat(60)));
        let e = check_socket_room(&long, &id).unwrap_err();
        assert!(e.to_string().contains("unix socket path"), "{e}");
        assert!(check_socket_room(Path::new("/run/user/1000/hoverguard/x"), &id).is_ok());
    }

    #[test]
    fn run_ids_are_checked() {
        assert!(check_run_id("1234-56789").is_ok());
        assert!(check_run_id("a_b-C9").is_ok());
        for bad in ["", "a/b", "a b", "..", &"x".repeat(41)] {
            assert!(
                matches!(check_run_id(bad), Err(SpaceError::RunId(_))),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn a_run_has_its_own_folder_and_prefix_and_the_last_one_out_removes_it() {
        let run = format!("unit-{}", std::process::id());
        let a = RunSpace::open(&run).unwrap();
        assert_eq!(mode_of(a.dir()), Some(0o700));
        assert_eq!(mode_of(a.dir().parent().unwrap()), Some(0o700));
        assert_eq!(
            a.config().global.prefix.as_bytes(),
            shm_prefix(&run).as_bytes()
        );
        assert_eq!(shm_prefix(&run).len(), 13);
        assert_ne!(shm_prefix(&run), shm_prefix("another"));
        assert!(a.config_file().is_file(), "a config for the iox2 CLI");
        let inode = |p: &Path| std::fs::metadata(p).unwrap().ino();
        let before = inode(&a.config_file());
        let b = RunSpace::open(&run).unwrap();
        // a process joining leaves a client's config whole: not rewritten
        // when it is right, and replaced by a rename (a new file, never a
        // truncated one a reader could catch half written) when it is not
        assert_eq!(inode(&b.config_file()), before);
        std::fs::write(b.config_file(), "# stale\n").unwrap();
        let c = RunSpace::open(&run).unwrap();
        assert_ne!(inode(&c.config_file()), before);
        let text = std::fs::read_to_string(c.config_file()).unwrap();
        assert_eq!(text, toml::to_string(c.config()).unwrap());
        drop(c);
        // a stand-in for a segment that iceoryx2 left half-made
        let seg = PathBuf::from(format!("/dev/shm/{}half.data", shm_prefix(&run)));
        std::fs::write(&seg, b"x").unwrap();
        assert_eq!(a.files(), vec![seg.clone()]);
        drop(a);
        assert!(
            seg.exists() && b.dir().exists(),
            "another process still holds the run"
        );
        let dir = b.dir().to_path_buf();
        drop(b);
        assert!(
            !seg.exists() && !dir.exists(),
            "the last one out removed the run"
        );
    }

    #[test]
    fn a_run_left_by_dead_processes_is_swept() {
        let dead = format!("dead-{}", std::process::id());
        let a = RunSpace::open(&dead).unwrap();
        let dir = a.dir().to_path_buf();
        // leak the lock as a killed process would, then let the kernel drop it
        let seg = PathBuf::from(format!("/dev/shm/{}x.data", shm_prefix(&dead)));
        std::fs::write(&seg, b"x").unwrap();
        let mut a = std::mem::ManuallyDrop::new(a);
        drop(a.lock.take());
        assert!(dir.exists());
        // older than the sweep's grace for runs being created
        let old = std::time::UNIX_EPOCH + std::time::Duration::from_secs(1_000_000_000);
        let times = std::fs::FileTimes::new()
            .set_accessed(old)
            .set_modified(old);
        File::open(&dir).unwrap().set_times(times).unwrap();
        let other = RunSpace::open(&format!("live-{}", std::process::id())).unwrap();
        assert!(
            !dir.exists() && !seg.exists(),
            "the next open swept the dead run"
        );
        drop(other);
    }
}
