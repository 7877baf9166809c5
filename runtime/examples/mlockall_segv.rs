//! Minimal reproduction of the SIGSEGV that iceoryx2 0.10 raises when a heap
//! allocation fails, as it does for every mapping past the memlock limit
//! once `mlockall(MCL_CURRENT | MCL_FUTURE)` is in force.
//!
//! `iceoryx2_bb_elementary::owning_pointer::OwningPointer::new_with_alloc`
//! calls `alloc` and never checks for null; `SlotMap::new` (from
//! `Subscriber::new`) then writes through it: "segfault at 9b0 … error 6".
//! hoverguard works around it by locking memory only when the limit covers
//! the whole run (`hoverguard_runtime::rt::lock_memory_for_run`).
//!
//! Run it as a normal user (root's CAP_IPC_LOCK lifts the limit):
//! `ulimit -l 8192; target/release/examples/mlockall_segv` dies by SIGSEGV.
//! With `--no-lock` it prints "subscriber created" and exits 0. A crashed run
//! leaves `/dev/shm/segv<pid>_*` and `/tmp/mlockall-segv-<pid>/` behind.

use iceoryx2::prelude::*;
use rustix::mm::{mlockall, mmap_anonymous, MapFlags, MlockAllFlags, ProtFlags};
use rustix::process::{getrlimit, Resource};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    set_log_level(LogLevel::Error);
    let mut config = Config::default();
    let root = format!("/tmp/mlockall-segv-{}/", std::process::id());
    config.global.set_root_path(&Path::new(root.as_bytes())?);
    config.global.prefix = FileName::new(format!("segv{}_", std::process::id()).as_bytes())?;
    if std::env::args().nth(1).as_deref() != Some("--no-lock") {
        // as a service did at its start: the current pages fit, so this succeeds
        let r = mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE);
        println!(
            "mlockall: {}",
            match r {
                Ok(()) => "ok".to_string(),
                Err(e) => e.to_string(),
            }
        );
        // stand in for a service's stacks and histograms: take the limit
        // down to 256 KiB, outside malloc's heap
        let lim = getrlimit(Resource::Memlock).current;
        let status = std::fs::read_to_string("/proc/self/status")?;
        let locked_kib: u64 = status
            .lines()
            .find_map(|l| l.strip_prefix("VmLck:"))
            .and_then(|v| v.trim().trim_end_matches(" kB").trim().parse().ok())
            .unwrap_or(0);
        let ballast = lim.map_or(0, |l| l.saturating_sub(locked_kib * 1024 + (256 << 10)));
        if ballast > 0 {
            // SAFETY: an anonymous private mapping, never unmapped before exit.
            let p = unsafe {
                mmap_anonymous(
                    std::ptr::null_mut(),
                    ballast as usize,
                    ProtFlags::READ | ProtFlags::WRITE,
                    MapFlags::PRIVATE,
                )
            };
            println!(
                "ballast of {} KiB: {}",
                ballast / 1024,
                if p.is_err() { "refused" } else { "locked" }
            );
        }
    }
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()?;
    let service = node
        .service_builder(&"mlockall-segv".try_into()?)
        .publish_subscribe::<[u64; 8]>()
        .open_or_create()?;
    // a subscriber allocates its connection slots on the heap: past the
    // limit, malloc returns null and iceoryx2 writes through it
    let subscriber = service.subscriber_builder().create()?;
    println!("subscriber created");
    drop(subscriber);
    drop(service);
    drop(node);
    let _ = std::fs::remove_dir_all(root);
    for e in std::fs::read_dir("/dev/shm")?.flatten() {
        if e.file_name()
            .to_string_lossy()
            .starts_with(&format!("segv{}_", std::process::id()))
        {
            let _ = std::fs::remove_file(e.path());
        }
    }
    Ok(())
}
