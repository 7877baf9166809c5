//! Restart time of each supervised service as a user meets it: from the
//! SIGKILL to the replacement's first published sample, under the default
//! supervision (back-off 10 ms, 5 restarts in 60 s).
//!
//! A fresh `runtime launch` under `hold` per round (so that each kill is the
//! first of its service in its restart window): once the group is up, each
//! of the five services is SIGKILLed in turn, `HOVERGUARD_RESTART_EVERY_MS`
//! (1500) apart, for `HOVERGUARD_RESTART_ROUNDS` (20) rounds. The bench reads
//! CLOCK_MONOTONIC just before each `kill()`; the launcher's `rejoined`
//! event gives the death as the keeper reaped it (`died_ns`) and the
//! replacement's first sample (`first_sample_ns`, its `publish_ns`), on the
//! same clock. Prints
//! p50, p95 and max per service, and the detection part apart; writes
//! target/bench-restart.json. It asserts nothing.
//!
//! `cargo bench --bench restart` (the real-time settings where permitted).

use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::hist::quantile;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The default flight graph's services, plant first (from the graph itself).
fn services() -> Vec<&'static str> {
    let s = hoverguard_services::scenario::Scenario::load("bebop-hover").expect("built in");
    let mut v = hoverguard_services::flight::flight_graph().stop_order(&s);
    v.reverse();
    v
}

fn env_u64(k: &str, d: u64) -> u64 {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

/// The live service named `name` (past its exec) of launcher `ppid`.
fn child_named(ppid: u32, name: &str) -> Option<u32> {
    hoverguard_runtime::group::services_of(ppid)
        .into_iter()
        .find(|(_, n, state)| n == name && *state != 'Z')
        .map(|(pid, _, _)| pid)
}

/// One restart: (kill → death detected, kill → first sample) in ms.
type Restart = (f64, f64);

/// One flight that kills each service once; its restarts by service.
fn round(bin: &Path, out: &Path, every_ms: u64) -> BTreeMap<&'static str, Restart> {
    let services = services();
    let duration = (services.len() as u64 * every_ms) as f64 / 1e3 + 4.0;
    let mut child = Command::new(bin)
        .args([
            "launch",
            "--scenario",
            "bebop-hover",
            "--controller",
            "ftc1",
        ])
        .args(["--duration", &format!("{duration}")])
        .args(["--set", "timing.on_timeout=hold"])
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("runtime launch");
    let launcher = child.id();
    // the group up: every service past its exec
    let t0 = Instant::now();
    while services.iter().any(|s| child_named(launcher, s).is_none())
        && t0.elapsed() < Duration::from_secs(10)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(2000));
    let mut kills = Vec::new();
    for &s in &services {
        if let Some(p) = child_named(launcher, s) {
            let at = monotonic_ns();
            hoverguard_runtime::group::kill(p, hoverguard_runtime::group::Signal::KILL);
            kills.push((s, at));
        }
        std::thread::sleep(Duration::from_millis(every_ms));
    }
    let _ = child.wait();
    let events: Vec<Value> = std::fs::read_to_string(out.join("events.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let mut got = BTreeMap::new();
    for (s, at) in kills {
        let rejoined = events
            .iter()
            .find(|e| e["event"] == "rejoined" && e["service"] == s && e["incarnation"] == 1);
        let ns = |k: &str| rejoined.and_then(|e| e[k].as_u64());
        if let (Some(died), Some(first)) = (ns("died_ns"), ns("first_sample_ns")) {
            let ms = |t: u64| t.saturating_sub(at) as f64 / 1e6;
            got.insert(s, (ms(died), ms(first)));
        }
    }
    got
}

fn main() {
    let rounds = env_u64("HOVERGUARD_RESTART_ROUNDS", 20);
    let every = env_u64("HOVERGUARD_RESTART_EVERY_MS", 1500);
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_runtime"));
    let base = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-restart");
    let bar = indicatif::ProgressBar::new(rounds);
    bar.set_message("rounds: each service killed once");
    let mut by: BTreeMap<&str, Vec<Restart>> = BTreeMap::new();
    for r in 0..rounds {
        let out = base.join(format!("round-{r}"));
        let _ = std::fs::remove_dir_all(&out);
        for (s, x) in round(&bin, &out, every) {
            by.entry(s).or_default().push(x);
        }
        let _ = std::fs::remove_dir_all(&out);
        bar.inc(1);
    }
    bar.finish_and_clear();
    println!(
        "restart time, SIGKILL → the replacement's first published sample, default supervision ({rounds} rounds)"
    );
    println!(
        "  {:<16} {:>5} {:>8} {:>8} {:>8}   {:>14}",
        "service", "n", "p50", "p95", "max", "detection p50"
    );
    let mut rows = Vec::new();
    for s in services() {
        let v = by.get(s).cloned().unwrap_or_default();
        let mut total: Vec<f64> = v.iter().map(|x| x.1).collect();
        let mut detect: Vec<f64> = v.iter().map(|x| x.0).collect();
        total.sort_by(f64::total_cmp);
        detect.sort_by(f64::total_cmp);
        let max = total.last().copied().unwrap_or(f64::NAN);
        println!(
            "  {s:<16} {:>5} {:>5.0} ms {:>5.0} ms {:>5.0} ms   {:>11.1} ms",
            total.len(),
            quantile(&total, 0.5),
            quantile(&total, 0.95),
            max,
            quantile(&detect, 0.5)
        );
        rows.push(json!({
            "service": s,
            "restarts": total.len(),
            "p50_ms": quantile(&total, 0.5),
            "p95_ms": quantile(&total, 0.95),
            "max_ms": max,
            "detection_p50_ms": quantile(&detect, 0.5),
            "detection_max_ms": detect.last(),
            "from_kill_ms": total,
        }));
    }
    let report = json!({"rounds": rounds, "every_ms": every, "services": rows});
    let f = Path::new(env!("CARGO_TARGET_TMPDIR")).join("../bench-restart.json");
    let _ = std::fs::write(&f, serde_json::to_string_pretty(&report).unwrap());
}
