//! `runtime doctor`: what real time needs on this machine, line by line, with
//! the fix for each. Its exit status predicts `runtime launch --rt`: 0 when
//! every setting the launch requires would be granted, 1 otherwise. The
//! required lines use the very probe the launcher runs (`rt::probe`).

use crate::launch::GroupProbe;
use hoverguard_runtime::errors::chain;
use hoverguard_runtime::rt::{self, MemlockLimit, Setting, MEMLOCK_NEEDED_BYTES};
use hoverguard_runtime::space::{self, RootSource};
use hoverguard_services::scenario::Scenario;
use serde::Serialize;
use std::os::unix::fs::MetadataExt;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    Ok,
    /// Works, but costs wake-up lateness.
    Warn,
    /// A setting `--rt` requires is refused.
    Fail,
    Info,
}

#[derive(Clone, Debug, Serialize)]
pub struct Check {
    pub check: String,
    pub value: String,
    pub verdict: Verdict,
    /// `runtime launch --rt` refuses to start without it.
    pub required: bool,
    pub fix: String,
}

#[derive(Serialize)]
pub struct Report {
    pub user: String,
    pub uid: u32,
    pub scenario: String,
    /// `runtime launch --rt` would get every setting.
    pub rt_ready: bool,
    pub checks: Vec<Check>,
}

fn read(p: &str) -> Option<String> {
    std::fs::read_to_string(p)
        .ok()
        .map(|s| s.trim().to_string())
}

/// A row that is `Ok` when `ok`; else a failure when `required`, a warning
/// when not, with its `fix`.
fn judged(check: &str, value: String, ok: bool, required: bool, fix: &str) -> Check {
    let verdict = match (ok, required) {
        (true, _) => Verdict::Ok,
        (false, true) => Verdict::Fail,
        (false, false) => Verdict::Warn,
    };
    row(check, value, verdict, required, if ok { "" } else { fix })
}

fn row(check: &str, value: String, verdict: Verdict, required: bool, fix: &str) -> Check {
    Check {
        check: check.into(),
        value,
        verdict,
        required,
        fix: fix.into(),
    }
}

/// The name of id `id` in `file` (`/etc/passwd`, `/etc/group`: the third
/// field), or `what id`.
fn name_in(file: &str, id: u32, what: &str) -> String {
    read(file)
        .and_then(|t| {
            t.lines()
                .find(|l| l.split(':').nth(2) == Some(&id.to_string()))
                .map(|l| l.split(':').next().unwrap_or("").to_string())
        })
        .unwrap_or_else(|| format!("{what} {id}"))
}

fn user_name(uid: u32) -> String {
    name_in("/etc/passwd", uid, "uid")
}

fn group_name(gid: u32) -> String {
    name_in("/etc/group", gid, "gid")
}

/// Parses a CPU list such as `1,3-5` (sysfs format).
fn cpu_list(s: &str) -> Vec<usize> {
    let mut v = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
                    v.extend(a..=b);
                }
            }
            None => v.extend(part.parse::<usize>().ok()),
        }
    }
    v
}

pub fn run(s: &Scenario) -> Report {
    let uid = rustix::process::geteuid().as_raw();
    let t = &s.timing;
    let cpu = t.pin_cpu();
    let g = hoverguard_services::flight::flight_graph();
    let prio = g
        .nodes
        .iter()
        .map(|n| g.priority(s, n))
        .max()
        .unwrap_or(t.fifo_priority_fast);
    let group = crate::launch::probe_group(s, &hoverguard_services::flight::graph_of(s));
    let mut c = Vec::new();
    kernel(&mut c);
    real_time(&mut c, &group, prio);
    cpus(&mut c, cpu, group.report.cpu_dma_latency_zero);
    shared_memory(&mut c);
    mavlink(&mut c, s);
    let rt_ready = c
        .iter()
        .all(|x| !(x.required && x.verdict == Verdict::Fail));
    Report {
        user: user_name(uid),
        uid,
        scenario: s.name.clone(),
        rt_ready,
        checks: c,
    }
}

/// The MAVLink endpoint: who can reach it, and whether they must sign.
fn mavlink(c: &mut Vec<Check>, s: &Scenario) {
    let m = &s.mavlink;
    if !m.enabled {
        c.push(row(
            "MAVLink endpoint",
            "off (mavlink.enabled = false)".into(),
            Verdict::Info,
            false,
            "",
        ));
        return;
    }
    let loopback = m
        .bind
        .parse::<std::net::SocketAddr>()
        .is_ok_and(|a| a.ip().is_loopback());
    c.push(judged(
        "MAVLink endpoint",
        format!("bind {}, ground station {}", m.bind, m.gcs),
        loopback,
        false,
        "it binds beyond loopback (mavlink.allow_remote): every machine that reaches it may command the vehicle; set mavlink.key_file",
    ));
    c.push(judged(
        "MAVLink signing",
        if m.key_file.is_empty() {
            "no key: unsigned commands are taken".into()
        } else {
            format!("key in {}", m.key_file)
        },
        !m.key_file.is_empty(),
        false,
        "write a 64-hex-digit key to a 0600 file and name it in mavlink.key_file",
    ));
}

/// The kernel: PREEMPT_RT and the preemption mode.
fn kernel(c: &mut Vec<Check>) {
    let version = read("/proc/sys/kernel/osrelease").unwrap_or_default();
    let build = read("/proc/sys/kernel/version").unwrap_or_default();
    let is_rt =
        read("/sys/kernel/realtime").as_deref() == Some("1") || build.contains("PREEMPT_RT");
    c.push(judged(
        "kernel",
        format!(
            "{version}, {}",
            if is_rt {
                "PREEMPT_RT"
            } else {
                "not PREEMPT_RT"
            }
        ),
        is_rt,
        false,
        "boot a PREEMPT_RT kernel (Debian: linux-image-rt-amd64) for bounded wake-up lateness",
    ));
    let cmdline = read("/proc/cmdline").unwrap_or_default();
    let preempt = read("/sys/kernel/debug/sched/preempt")
        .and_then(|m| {
            m.split_whitespace()
                .find(|w| w.starts_with('('))
                .map(|w| w.trim_matches(|ch| ch == '(' || ch == ')').to_string())
        })
        .or_else(|| {
            cmdline
                .split_whitespace()
                .find_map(|w| w.strip_prefix("preempt="))
                .map(str::to_string)
        });
    let (pv, pverdict) = match (&preempt, is_rt) {
        (_, true) => ("rt".to_string(), Verdict::Ok),
        (Some(m), _) if m == "full" => (m.clone(), Verdict::Ok),
        (Some(m), _) => (m.clone(), Verdict::Warn),
        (None, _) if build.contains("PREEMPT_DYNAMIC") => (
            "dynamic; mode not readable (debugfs not mounted)".into(),
            Verdict::Warn,
        ),
        (None, _) if build.contains("PREEMPT ") => ("full (built in)".into(), Verdict::Ok),
        (None, _) => ("voluntary or none".into(), Verdict::Warn),
    };
    c.push(row(
        "preempt mode",
        pv,
        pverdict,
        false,
        if pverdict == Verdict::Ok {
            ""
        } else {
            "boot with preempt=full"
        },
    ));
}

/// Scheduling and memory: what `--rt` requires, as the launcher's probe of
/// every service found it.
fn real_time(c: &mut Vec<Check>, group: &GroupProbe, prio: i32) {
    let refused = |setting: Setting| group.line(setting).unwrap_or_default();
    let probe = &group.report;
    let rtprio = rt::rtprio_limit().map_or("unlimited".to_string(), |l| l.to_string());
    c.push(judged(
        &format!("SCHED_FIFO {prio}"),
        match probe.sched_fifo {
            Some(_) => format!("granted to every service (rtprio limit {rtprio})"),
            None => refused(Setting::Fifo),
        },
        probe.sched_fifo.is_some(),
        true,
        "sudo scripts/setup.sh --rt $USER (limits.d: rtprio 95 for group realtime; log in again), or sudo setcap cap_sys_nice,cap_ipc_lock+ep on each service binary (five; six with slam.source = tracked, whose camera is one)",
    ));
    let rt_runtime = read("/proc/sys/kernel/sched_rt_runtime_us").unwrap_or_default();
    let rt_period = read("/proc/sys/kernel/sched_rt_period_us").unwrap_or_default();
    c.push(row(
        "RT throttling",
        if rt_runtime == "-1" {
            "off".into()
        } else {
            format!("{rt_runtime} of {rt_period} µs")
        },
        Verdict::Info,
        false,
        "",
    ));
    let lim = MemlockLimit::current();
    c.push(judged(
        "memory lock",
        if probe.mlockall {
            format!("granted to every service (memlock limit {}; a service may lock up to {} MiB)", lim.describe(), MEMLOCK_NEEDED_BYTES >> 20)
        } else {
            refused(Setting::MemoryLock)
        },
        probe.mlockall,
        true,
        "sudo scripts/setup.sh --rt $USER (limits.d: memlock unlimited for group realtime; log in again), or sudo setcap cap_sys_nice,cap_ipc_lock+ep on each service binary (five; six with slam.source = tracked, whose camera is one)",
    ));
    for (name, bit) in [
        ("CAP_SYS_NICE", rt::CAP_SYS_NICE),
        ("CAP_IPC_LOCK", rt::CAP_IPC_LOCK),
    ] {
        let v = format!("{} in `runtime doctor` (file capabilities from setcap are per binary; the lines above asked each service)", yes(rt::has_capability(bit)));
        c.push(row(name, v, Verdict::Info, false, ""));
    }
    let dma = std::fs::metadata("/dev/cpu_dma_latency")
        .map(|m| {
            format!(
                "{}:{} {:o}",
                user_name(m.uid()),
                group_name(m.gid()),
                m.mode() & 0o777
            )
        })
        .unwrap_or_else(|_| "absent".into());
    c.push(judged(
        "/dev/cpu_dma_latency",
        if probe.cpu_dma_latency_zero { format!("writable ({dma})") } else { format!("{} ({dma})", refused(Setting::CpuDmaLatency)) },
        probe.cpu_dma_latency_zero,
        true,
        "sudo scripts/setup.sh --rt $USER (udev rule: group realtime, mode 0660); it keeps idle CPUs out of deep sleep, the largest cut in lateness on a VM",
    ));
    c.push(row(
        "CPU pinning",
        match probe.cpu {
            Some(n) => format!("CPU {n} of {}", rt::cpu_count()),
            None => refused(Setting::Pin),
        },
        if probe.cpu.is_some() {
            Verdict::Ok
        } else {
            Verdict::Fail
        },
        true,
        if probe.cpu.is_some() {
            ""
        } else {
            "set timing.cpu to a CPU this process may use"
        },
    ));
}

/// The CPUs: frequency, idle states, SMT, isolation, interrupts.
fn cpus(c: &mut Vec<Check>, cpu: usize, dma_held: bool) {
    let gov: Vec<String> = (0..rt::cpu_count())
        .filter_map(|i| {
            read(&format!(
                "/sys/devices/system/cpu/cpu{i}/cpufreq/scaling_governor"
            ))
        })
        .collect();
    let (gv, gverdict) = if gov.is_empty() {
        ("not exposed (no cpufreq driver)".to_string(), Verdict::Info)
    } else if gov.iter().all(|g| g == "performance") {
        ("performance".into(), Verdict::Ok)
    } else {
        (gov.join(", "), Verdict::Warn)
    };
    c.push(row(
        "CPU frequency governor",
        gv,
        gverdict,
        false,
        if gverdict == Verdict::Warn {
            "sudo cpupower frequency-set -g performance"
        } else {
            ""
        },
    ));
    let driver = read("/sys/devices/system/cpu/cpuidle/current_driver");
    let mut states = Vec::new();
    for i in 0..16 {
        let (Some(n), Some(l)) = (
            read(&format!(
                "/sys/devices/system/cpu/cpu{cpu}/cpuidle/state{i}/name"
            )),
            read(&format!(
                "/sys/devices/system/cpu/cpu{cpu}/cpuidle/state{i}/latency"
            )),
        ) else {
            break;
        };
        states.push(format!("{n} {l} µs"));
    }
    c.push(judged(
        "idle states",
        format!(
            "{}; {}",
            match (&driver, states.is_empty()) {
                (_, false) => format!(
                    "{} on CPU {cpu}: {}",
                    driver.clone().unwrap_or_default(),
                    states.join(", ")
                ),
                (Some(d), true) => format!("cpuidle driver {d}, no states: an idle vCPU halts"),
                (None, true) => "no cpuidle driver: an idle vCPU halts".into(),
            },
            if dma_held {
                "the launcher holds cpu_dma_latency at 0 µs"
            } else {
                "nothing keeps idle CPUs awake"
            }
        ),
        dma_held,
        false,
        "let the launcher hold /dev/cpu_dma_latency (see that line), or boot with idle=poll",
    ));
    let smt = read("/sys/devices/system/cpu/smt/control").unwrap_or_else(|| "not exposed".into());
    let smt_on = read("/sys/devices/system/cpu/smt/active").as_deref() == Some("1");
    c.push(judged(
        "SMT",
        format!("{smt}{}", if smt_on { ", active" } else { "" }),
        !smt_on,
        false,
        "echo off | sudo tee /sys/devices/system/cpu/smt/control (a sibling thread shares the RT core)",
    ));
    isolation(c, cpu);
}

/// Whether the control CPU is kept apart: isolated, tickless, spared
/// interrupts.
fn isolation(c: &mut Vec<Check>, cpu: usize) {
    let isolated = cpu_list(&read("/sys/devices/system/cpu/isolated").unwrap_or_default());
    let nohz = cpu_list(&read("/sys/devices/system/cpu/nohz_full").unwrap_or_default());
    let iso_fix = format!("boot with isolcpus={cpu} nohz_full={cpu} rcu_nocbs={cpu} (the loops run on CPU {cpu}: timing.cpu)");
    // a CPU list of the kernel's that should hold the control CPU
    let holds = |name: &str, list: &[usize]| {
        let found = if list.is_empty() {
            "none".into()
        } else {
            format!("{list:?}")
        };
        judged(name, found, list.contains(&cpu), false, &iso_fix)
    };
    c.push(holds("isolated CPUs", &isolated));
    c.push(holds("nohz_full", &nohz));
    let mask = read("/proc/irq/default_smp_affinity").unwrap_or_default();
    let mask_bits = u128::from_str_radix(&mask.replace(',', ""), 16).unwrap_or(0);
    let irq_on_cpu = mask_bits & (1u128 << cpu.min(127)) != 0;
    let irq_fix = format!("keep interrupts off CPU {cpu}: write a mask without it to /proc/irq/default_smp_affinity and /proc/irq/*/smp_affinity (or irqbalance --banirq)");
    c.push(judged(
        "IRQ affinity",
        format!(
            "default mask {mask}{}",
            if irq_on_cpu {
                format!(", includes CPU {cpu}")
            } else {
                format!(", CPU {cpu} spared")
            }
        ),
        !irq_on_cpu,
        false,
        &irq_fix,
    ));
}

/// Shared memory: the iceoryx2 root and /dev/shm.
fn shared_memory(c: &mut Vec<Check>) {
    let (root, source) = space::user_root();
    let src = match source {
        RootSource::XdgRuntimeDir => "$XDG_RUNTIME_DIR",
        RootSource::TmpPerUid => "per-uid fallback ($XDG_RUNTIME_DIR unset)",
    };
    let (rv, rverdict) = match std::fs::symlink_metadata(&root) {
        _ if space::check_root_room(&root).is_err() => (
            space::check_root_room(&root)
                .err()
                .map(|e| chain(&e))
                .unwrap_or_default(),
            Verdict::Fail,
        ),
        Err(_) => (
            format!(
                "{} ({src}), made mode 700 at the first launch",
                root.display()
            ),
            Verdict::Ok,
        ),
        Ok(m) => match space::check_owned_dir(&root) {
            Ok(()) => {
                let runs = space::runs();
                let live = runs.iter().filter(|r| r.1).count();
                (
                    format!(
                        "{} ({src}), owner {} mode {:o}, {live} live run(s), {} left by dead runs",
                        root.display(),
                        user_name(m.uid()),
                        m.mode() & 0o777,
                        runs.len() - live
                    ),
                    Verdict::Ok,
                )
            }
            Err(e) => (chain(&e), Verdict::Fail),
        },
    };
    c.push(row(
        "iceoryx2 root",
        rv,
        rverdict,
        true,
        match (rverdict, space::check_root_room(&root).is_err()) {
            (Verdict::Ok, _) => "",
            (_, true) => "set XDG_RUNTIME_DIR to a shorter folder of this user, or unset it for /tmp/hoverguard-<uid>",
            _ => "remove that folder (it is not this user's), or set XDG_RUNTIME_DIR to a folder of this user",
        },
    ));
    let shm = statvfs("/dev/shm");
    let (sv, sverdict) = match shm {
        Some((total, free)) => (
            format!(
                "{:.1} GiB, {:.1} GiB free",
                total as f64 / 1073741824.0,
                free as f64 / 1073741824.0
            ),
            if free >= 256 << 20 {
                Verdict::Ok
            } else {
                Verdict::Warn
            },
        ),
        None => ("not mounted".into(), Verdict::Warn),
    };
    c.push(row(
        "/dev/shm",
        sv,
        sverdict,
        false,
        if sverdict == Verdict::Ok {
            ""
        } else {
            "sudo mount -o remount,size=1G /dev/shm"
        },
    ));
}

fn yes(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no"
    }
}

fn statvfs(p: &str) -> Option<(u64, u64)> {
    let st = rustix::fs::statvfs(p).ok()?;
    Some((st.f_blocks * st.f_frsize, st.f_bavail * st.f_frsize))
}

pub fn table(r: &Report) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let _ = writeln!(
        o,
        "runtime doctor · user {} (uid {}) · scenario {}",
        r.user, r.uid, r.scenario
    );
    let w = r
        .checks
        .iter()
        .map(|c| c.check.chars().count())
        .max()
        .unwrap_or(10)
        .max(5)
        + 2;
    let _ = writeln!(o, "{:<w$}{:<6}value / fix", "check", "");
    for c in &r.checks {
        let v = match c.verdict {
            Verdict::Ok => "ok",
            Verdict::Warn => "warn",
            Verdict::Fail => "FAIL",
            Verdict::Info => "·",
        };
        let _ = writeln!(
            o,
            "{:<w$}{:<6}{}{}",
            c.check,
            v,
            c.value,
            if c.required {
                "  [required by --rt]"
            } else {
                ""
            }
        );
        if !c.fix.is_empty() {
            let _ = writeln!(o, "{:<w$}{:<6}fix: {}", "", "", c.fix);
        }
    }
    let _ = writeln!(
        o,
        "\n{}",
        if r.rt_ready {
            "verdict: `runtime launch --rt` gets every real-time setting (exit 0)"
        } else {
            "verdict: `runtime launch --rt` would refuse to start (exit 2); plain `runtime launch` flies with the settings marked ok (exit 1 here)"
        }
    );
    o
}
