//! What a launch writes and reads back: the `--out` lock and the stale
//! results it clears, `summary.json`'s shapes, the services' timing files.

use crate::report::{RealtimeSummary, Verdict};
use crate::summary::Summary;
use anyhow::{Context, Result};
use hoverguard_services::process::host::ServiceTiming;
use hoverguard_services::rng::RngKind;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::path::Path;

#[derive(Serialize)]
pub(super) struct ServiceEntry {
    pub(super) name: String,
    pub(super) pid: u32,
    pub(super) exit: String,
    /// Exit status, when it exited.
    pub(super) code: Option<i32>,
    /// The signal that ended it, when one did.
    pub(super) signal: Option<i32>,
    /// The launcher sent that signal itself (its shutdown), so it is no failure.
    pub(super) signal_sent_by_launcher: bool,
    pub(super) log: String,
}

/// What `summary.json` holds when the group did not fly to the end.
#[derive(Serialize)]
pub(super) struct EndedSummary<'a> {
    pub(super) scenario: &'a str,
    pub(super) controller: &'a str,
    // what `runtime replay` needs to fly the part that was flown
    pub(super) seed: u64,
    pub(super) rng: RngKind,
    pub(super) schema_version: u32,
    pub(super) run: &'a str,
    pub(super) outcome: String,
    pub(super) iceoryx2_root: String,
    pub(super) services: &'a [ServiceEntry],
    pub(super) realtime: RealtimeSummary,
    pub(super) supervision: &'a SupervisionSummary,
}

pub(super) fn is_real_time(scale: &u64) -> bool {
    *scale == 1
}

#[derive(Serialize)]
pub(super) struct LaunchSummary<'a> {
    pub(super) scenario: &'a str,
    pub(super) controller: &'a str,
    pub(super) seed: u64,
    pub(super) rng: RngKind,
    pub(super) duration_s: f64,
    pub(super) run: &'a str,
    pub(super) epoch_ns: u64,
    pub(super) schema_version: u32,
    /// The flight's clock against real time, when not 1 (`--time-scale`):
    /// its periods, deadlines and latencies are then not the vehicle's.
    #[serde(skip_serializing_if = "is_real_time")]
    pub(super) time_scale: u64,
    pub(super) iceoryx2_root: String,
    pub(super) services: Vec<ServiceEntry>,
    pub(super) realtime: RealtimeSummary,
    pub(super) supervision: SupervisionSummary,
    pub(super) timing: Vec<ServiceTiming>,
    pub(super) verdict: Vec<Verdict>,
    /// Each deadline miss and its cause (`--trace`: the bench's rule;
    /// else a host stall by the steal time, or unattributed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) misses: Option<super::attribution::Attribution>,
    /// Samples the supervisor's monitor received of each stream it logs:
    /// the messages of each channel of `flight.mcap`.
    pub(super) received: std::collections::BTreeMap<&'static str, u64>,
    /// `flight.mcap`, unless `--no-mcap`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) mcap: Option<&'static str>,
    /// Why `flight.mcap` ended before the flight (a write failed): it
    /// holds what was flushed before.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) mcap_failed: Option<String>,
    pub(super) flight: &'a Summary,
}

/// The files `flight.mcap` takes as attachments once the flight is over:
/// every `.hgrm` of `timing/`, and `summary.json`.
pub(super) fn mcap_attachments(out: &Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<std::path::PathBuf> = std::fs::read_dir(out.join("timing"))
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "hgrm"))
        .collect();
    v.sort();
    v.push(out.join("summary.json"));
    v.retain(|p| p.is_file());
    v
}

/// Files of a finished run that a new run into the same `--out` replaces.
pub(super) const RESULT_FILES: &[&str] = &[
    "summary.json",
    "trace.csv",
    "flight.mcap",
    "events.jsonl",
    "scenario.toml",
    "fig7_detection.png",
    "fig7_detection.svg",
    "fig8_control.png",
    "fig8_control.svg",
    "vision.tum",
    "groundtruth.tum",
];

/// An exclusive `flock` on `<out>/.launch.lock`, held for the whole launch:
/// a second launch into the same `--out` is refused and the first undisturbed.
pub(super) struct OutLock(std::fs::File);

impl OutLock {
    /// Its descriptor, for the keeper to inherit (the lock then lasts as
    /// long as either holds it).
    pub(super) fn raw_fd(&self) -> std::os::fd::RawFd {
        use std::os::fd::AsRawFd;
        self.0.as_raw_fd()
    }

    pub(super) fn take(out: &Path) -> Result<Self> {
        let p = out.join(".launch.lock");
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&p)
            .with_context(|| format!("cannot open {}", p.display()))?;
        let ok =
            rustix::fs::flock(&f, rustix::fs::FlockOperation::NonBlockingLockExclusive).is_ok();
        if !ok {
            let holder = std::fs::read_to_string(&p).unwrap_or_default();
            return Err(crate::args::Usage(format!(
                "--out {}: another launch is writing there ({}); give another --out or wait for it",
                out.display(),
                holder.trim()
            ))
            .into());
        }
        use std::io::Write;
        let mut w = &f;
        let _ = f.set_len(0);
        let _ = writeln!(w, "pid {}", std::process::id());
        Ok(Self(f))
    }
}

/// Removes what an earlier run left in `out`, so that no stale result
/// survives a failed run: its result files, and the files of `timing/`,
/// `logs/` and `restore/` (nothing else in `out` is touched).
pub(super) fn clear_results(out: &Path) -> Result<()> {
    for f in RESULT_FILES {
        let p = out.join(f);
        match std::fs::remove_file(&p) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e).with_context(|| format!("cannot remove {}", p.display())),
        }
    }
    for d in ["timing", "logs", "restore", "spool"] {
        let dir = out.join(d);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        for e in std::fs::read_dir(&dir)?.flatten() {
            if e.file_type().is_ok_and(|t| t.is_file()) {
                std::fs::remove_file(e.path())
                    .with_context(|| format!("cannot remove {}", e.path().display()))?;
            }
        }
    }
    Ok(())
}

/// The supervision's counts in `summary.json`.
#[derive(Serialize, Clone, Debug, Default)]
pub(super) struct SupervisionSummary {
    pub failures: u64,
    pub restarts: u64,
    pub stalls_killed: u64,
    pub recoveries: u64,
    pub given_up: u64,
    /// Ticks on which a consumer held an older sample (its input timed out).
    pub input_timeouts: u64,
    /// Death → the replacement's first release sent [ms], per restart.
    pub restart_ms: Vec<f64>,
}

impl SupervisionSummary {
    pub(super) fn of(c: &super::supervise::Counts, timing: &[ServiceTiming]) -> Self {
        Self {
            failures: c.failures,
            restarts: c.restarts,
            stalls_killed: c.stalls_killed,
            recoveries: c.recoveries,
            given_up: c.given_up,
            input_timeouts: timing.iter().flat_map(|t| &t.streams).map(|s| s.held).sum(),
            restart_ms: c.restart_ms.clone(),
        }
    }
}

pub(super) fn log_tail(p: &Path) -> Option<String> {
    let t = std::fs::read_to_string(p).ok()?;
    let lines: Vec<&str> = t.lines().collect();
    Some(
        lines[lines.len().saturating_sub(6)..]
            .iter()
            .map(|l| format!("    {l}"))
            .collect::<Vec<_>>()
            .join("\n"),
    )
}

pub(super) fn read_timing(out: &Path, services: &[&str]) -> Result<Vec<ServiceTiming>> {
    let mut v = Vec::new();
    for n in services.iter().rev() {
        let f = out.join("timing").join(format!("{n}.json"));
        let text = std::fs::read_to_string(&f)
            .with_context(|| format!("service `{n}` left no timing report at {}", f.display()))?;
        v.push(
            serde_json::from_str(&text)
                .with_context(|| format!("{}: not a timing report", f.display()))?,
        );
    }
    Ok(v)
}

/// The timing table, the flight's result and the supervision's counts.
pub(super) fn print_results(
    time_scale: u64,
    out: &Path,
    l: &LaunchSummary<'_>,
    verdict: &[crate::report::Verdict],
    summary: &crate::summary::Summary,
) {
    print!(
        "{}",
        crate::report::timing_table(&l.timing, verdict, &l.realtime)
    );
    if time_scale > 1 {
        println!(
            "time scale {}: the flight's clock ran {} times faster than real time; the periods and deadlines above are the schedule's over {}",
            time_scale, time_scale, time_scale
        );
    }
    println!();
    print!("{}", crate::report::single_seed_table(summary));
    let sv = &l.supervision;
    if sv.restarts > 0 || sv.failures > 0 {
        println!(
            "\nsupervision: {} failures, {} restarts ({} after a stall), {} rejoined; restart time {}",
            sv.failures,
            sv.restarts,
            sv.stalls_killed,
            sv.recoveries,
            sv.restart_ms
                .iter()
                .map(|m| format!("{m:.0} ms"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    eprintln!("wrote {}", out.display());
}

/// The launch's progress bar (hidden under `--json`).
pub(super) fn progress_bar(hidden: bool, len: u64) -> ProgressBar {
    let bar = if hidden {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len)
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    bar.set_prefix("flying");
    bar
}
