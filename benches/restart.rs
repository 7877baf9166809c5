//! Restart time of a supervised service: death → the replacement's first
//! published sample, over 20 restarts in one flight, with the deadline
//! misses of the loops that survive them.
//!
//! One `runtime launch` under `hold` (the flight goes on while the service
//! is down): `ftc_control` is SIGKILLed every `HOVERGUARD_RESTART_EVERY_MS`
//! (1500) once it has rejoined, 20 times (`HOVERGUARD_RESTARTS`). The
//! launcher measures each restart (`events.jsonl`, `rejoined.restart_ms`),
//! with the phases of the first: spawn, clean-up of the dead nodes, and the
//! replacement's set-up (its log). Prints the distribution and writes
//! target/bench-restart.json; it asserts nothing.
//!
//! `cargo bench --bench restart` (the real-time settings where permitted).

use hoverguard_runtime::hist::quantile;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn env_u64(k: &str, d: u64) -> u64 {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

/// The live children of `ppid` named `name`.
fn children_named(ppid: u32, name: &str) -> Vec<u32> {
    hoverguard_runtime::group::children_of(ppid)
        .into_iter()
        .filter(|(_, n, state)| n == name && *state != 'Z')
        .map(|(pid, _, _)| pid)
        .collect()
}

fn main() {
    let restarts = env_u64("HOVERGUARD_RESTARTS", 20);
    let every = env_u64("HOVERGUARD_RESTART_EVERY_MS", 1500);
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_runtime"));
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-restart");
    let _ = std::fs::remove_dir_all(&out);
    let duration = (restarts * every) as f64 / 1e3 + 6.0;
    let child = Command::new(&bin)
        .args([
            "launch",
            "--scenario",
            "bebop-hover",
            "--controller",
            "ftc1",
        ])
        .args(["--duration", &format!("{duration}")])
        .args(["--set", "timing.on_timeout=hold"])
        .args([
            "--set",
            &format!("supervision.max_restarts={}", restarts + 1),
        ])
        .args(["--set", "supervision.restart_window_s=3600"])
        // no back-off: the figure is the restart itself, not the policy's delay
        .args(["--set", "supervision.backoff_initial_ms=0"])
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("runtime launch");
    let launcher = child.id();
    let bar = indicatif::ProgressBar::new(restarts);
    bar.set_message("restarts of ftc_control");
    std::thread::sleep(Duration::from_millis(3000));
    let mut killed = 0;
    let mut last_pid = 0;
    let t0 = Instant::now();
    while killed < restarts && t0.elapsed() < Duration::from_secs(duration as u64) {
        let pids = children_named(launcher, "ftc_control");
        match pids.first() {
            Some(&p) if p != last_pid => {
                // a child of the launch this bench started
                hoverguard_runtime::group::kill(p, hoverguard_runtime::group::Signal::KILL);
                last_pid = p;
                killed += 1;
                bar.inc(1);
                std::thread::sleep(Duration::from_millis(every));
            }
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    bar.finish_and_clear();
    let o = child.wait_with_output().expect("launcher");
    let events: Vec<Value> = std::fs::read_to_string(out.join("events.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let mut ms: Vec<f64> = events
        .iter()
        .filter(|e| e["event"] == "rejoined")
        .filter_map(|e| e["restart_ms"].as_f64())
        .collect();
    ms.sort_by(f64::total_cmp);
    let phases: Vec<(f64, f64)> = events
        .iter()
        .filter(|e| e["event"] == "restart")
        .map(|e| {
            (
                e["spawn_ms"].as_f64().unwrap_or(f64::NAN),
                e["clean_ms"].as_f64().unwrap_or(f64::NAN),
            )
        })
        .collect();
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        quantile(&v, 0.5)
    };
    let log = std::fs::read_to_string(out.join("logs/ftc_control.log")).unwrap_or_default();
    let setup: Vec<f64> = log
        .lines()
        .filter(|l| l.contains("rejoins at tick"))
        .filter_map(|l| {
            l.split(", ")
                .last()?
                .split(" ms")
                .next()?
                .parse::<f64>()
                .ok()
        })
        .collect();
    let summary: Value = std::fs::read_to_string(out.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    let survivors: Vec<Value> = summary["timing"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|t| t["service"] != "ftc_control")
        .flat_map(|t| t["loops"].as_array().cloned().unwrap_or_default())
        .map(|l| json!({"loop": l["name"], "jobs": l["jobs"], "deadline_misses": l["deadline_misses"]}))
        .collect();
    println!("restart time of ftc_control, death → first sample published again ({} restarts, launcher exit {:?})", ms.len(), o.status.code());
    println!(
        "  p50 {:.0} ms  p95 {:.0} ms  max {:.0} ms  min {:.0} ms",
        quantile(&ms, 0.5),
        quantile(&ms, 0.95),
        ms.last().copied().unwrap_or(f64::NAN),
        ms.first().copied().unwrap_or(f64::NAN)
    );
    println!(
        "  medians of the parts: snapshot choice + restore file + spawn {:.1} ms, dead nodes' clean-up (meanwhile) {:.1} ms, process start → rejoin {:.1} ms",
        med(phases.iter().map(|p| p.0).collect()),
        med(phases.iter().map(|p| p.1).collect()),
        med(setup.clone())
    );
    println!(
        "  all: {}",
        ms.iter()
            .map(|m| format!("{m:.0}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!("surviving loops during the restarts:");
    for s in &survivors {
        println!(
            "  {:<12} {} jobs, {} deadline misses",
            s["loop"].as_str().unwrap_or("?"),
            s["jobs"],
            s["deadline_misses"]
        );
    }
    let report = json!({
        "restarts": ms.len(),
        "restart_ms": ms,
        "p50_ms": quantile(&ms, 0.5),
        "p95_ms": quantile(&ms, 0.95),
        "spawn_ms": phases.iter().map(|p| p.0).collect::<Vec<_>>(),
        "clean_ms": phases.iter().map(|p| p.1).collect::<Vec<_>>(),
        "process_start_to_rejoin_ms": setup,
        "survivors": survivors,
        "launcher_exit": o.status.code(),
    });
    let f = Path::new(env!("CARGO_TARGET_TMPDIR")).join("../bench-restart.json");
    let _ = std::fs::write(&f, serde_json::to_string_pretty(&report).unwrap());
    if !o.status.success() {
        eprintln!("{}", String::from_utf8_lossy(&o.stderr));
    }
}
