//! The loops' deadlines while the flight has no launcher, side by side with
//! an unbroken flight of the same build: per round, one default flight
//! (`bebop-hover`, FTC1, real-time settings where permitted) flown whole, and
//! one whose launcher is SIGKILLed `HOVERGUARD_DETACH_AT_S` (7) s into it, so
//! that its keeper flies on alone, and which `runtime attach` adopts
//! `HOVERGUARD_DETACH_FOR_S` (5.5) s later. `HOVERGUARD_DETACH_S` (20) s
//! flights, `HOVERGUARD_DETACH_ROUNDS` (3) rounds, the two kinds alternating.
//!
//! For each flight it reads every service's own `timing/<service>.json`
//! (the services write their timing themselves, so it covers a detached
//! flight whole): deadline misses, those at or after the detach, the worst
//! wake-up lateness and the inner loop's p99; the guest's steal time over
//! the flight (`/proc/stat`, each CPU), the host's share of the tails; and,
//! for an adopted flight, attach's exit and whether its `trace.csv` is the
//! unbroken flight's byte for byte. Prints a row per flight and writes
//! target/bench-detach.json. It asserts nothing.
//!
//! `cargo bench --bench detach`.

use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn env_f64(k: &str, d: f64) -> f64 {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

/// The registry of the flight writing to `out`, from `runtime ps --json`.
fn registry(bin: &Path, out: &Path) -> Option<Value> {
    let o = Command::new(bin).args(["ps", "--json"]).output().ok()?;
    let all: Value = serde_json::from_slice(&o.stdout).ok()?;
    let abs = out.canonicalize().ok()?.display().to_string();
    all.as_array()?
        .iter()
        .find(|f| f["out"] == abs.as_str())
        .cloned()
}

/// Steal time of each CPU so far [ms] (USER_HZ is 100 on Linux).
fn steal_ms() -> Vec<f64> {
    (hoverguard_runtime::rt::steal_ticks().into_iter())
        .map(|t| t as f64 * 10.0)
        .collect()
}

/// One flight; with `detach`, (at, for): its launcher is SIGKILLed at
/// flight time `at`, and `runtime attach` adopts it `for` seconds later.
fn fly(bin: &Path, out: &Path, duration_s: f64, detach: Option<(f64, f64)>) -> Value {
    let steal0 = steal_ms();
    let mut v = fly_once(bin, out, duration_s, detach);
    let stolen: Vec<f64> = steal_ms().iter().zip(&steal0).map(|(a, b)| a - b).collect();
    v["steal_ms"] = json!(stolen);
    v
}

fn fly_once(bin: &Path, out: &Path, duration_s: f64, detach: Option<(f64, f64)>) -> Value {
    let _ = std::fs::remove_dir_all(out);
    std::fs::create_dir_all(out).expect("out");
    let duration = duration_s.to_string();
    let flight = [
        "launch",
        "--scenario",
        "bebop-hover",
        "--controller",
        "ftc1",
    ];
    let mut child = Command::new(bin)
        .args(
            flight
                .iter()
                .chain(&["--duration", duration.as_str(), "--out"]),
        )
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("runtime launch");
    let Some((at, alone_s)) = detach else {
        let _ = child.wait();
        return timing(out, None);
    };
    let t0 = Instant::now();
    let (keeper, run) = loop {
        match registry(bin, out) {
            Some(f) if f["flight_s"].as_f64().is_some_and(|t| t >= at) => {
                break (
                    f["keeper_pid"].as_u64().unwrap_or(0) as u32,
                    f["run"].as_str().unwrap_or("").to_string(),
                )
            }
            _ if t0.elapsed() > Duration::from_secs_f64(at + 10.0) => {
                let _ = child.kill();
                return json!({"error": "the flight never reached the detach"});
            }
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
    };
    let _ = child.kill();
    let _ = child.wait();
    std::thread::sleep(Duration::from_secs_f64(alone_s));
    let attach = Command::new(bin)
        .args(["attach", &run, "--json"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .ok()
        .and_then(|s| s.code());
    while Path::new(&format!("/proc/{keeper}")).exists()
        && t0.elapsed() < Duration::from_secs_f64(duration_s + 20.0)
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut v = timing(out, Some(at));
    v["attach_exit"] = json!(attach);
    v["detached_s"] = json!(alone_s);
    v
}

/// Misses (all, and at or after `from_s`), worst lateness, inner p99.
fn timing(out: &Path, from_s: Option<f64>) -> Value {
    let tick_s = hoverguard_services::scenario::Scenario::load("bebop-hover")
        .expect("built in")
        .tick_s();
    let (mut misses, mut after, mut worst, mut inner_p99, mut unlisted) = (0, 0, 0u64, 0u64, 0);
    let mut listed = Vec::new();
    for f in std::fs::read_dir(out.join("timing"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let p = f.path();
        if p.extension().is_none_or(|e| e != "json") {
            continue;
        }
        let Ok(t) = serde_json::from_str::<Value>(&std::fs::read_to_string(&p).unwrap_or_default())
        else {
            continue;
        };
        for l in t["loops"].as_array().into_iter().flatten() {
            let n = l["deadline_misses"].as_u64().unwrap_or(0);
            misses += n;
            let ticks: Vec<u64> = l["miss_ticks"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(Value::as_u64)
                .collect();
            // the first 32 are listed by tick; the rest are counted only
            unlisted += n.saturating_sub(ticks.len() as u64);
            after += ticks
                .iter()
                .filter(|k| from_s.is_some_and(|s| **k as f64 * tick_s >= s))
                .count() as u64;
            let name = l["name"].as_str().unwrap_or("?");
            listed.extend(ticks.iter().map(|k| format!("{name}@{k}")));
            worst = worst.max(l["lateness"]["max_ns"].as_u64().unwrap_or(0));
            if l["name"] == "inner" {
                inner_p99 = l["lateness"]["p99_ns"].as_u64().unwrap_or(0);
            }
        }
    }
    json!({
        "detach_at_s": from_s,
        "misses": misses,
        "misses_at_or_after_detach": from_s.map(|_| after),
        "misses_not_listed_by_tick": unlisted,
        "miss_ticks": listed,
        "worst_lateness_us": worst as f64 / 1e3,
        "inner_p99_us": inner_p99 as f64 / 1e3,
    })
}

fn main() {
    let rounds = env_f64("HOVERGUARD_DETACH_ROUNDS", 3.0) as u64;
    let duration = env_f64("HOVERGUARD_DETACH_S", 20.0);
    let at = env_f64("HOVERGUARD_DETACH_AT_S", 7.0);
    let alone = env_f64("HOVERGUARD_DETACH_FOR_S", 5.5);
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_runtime"));
    let base = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-detach");
    let bar = indicatif::ProgressBar::new(rounds * 2);
    let mut rows = Vec::new();
    let mut whole_trace = Vec::new();
    for r in 0..rounds {
        for detach in [None, Some((at, alone))] {
            bar.set_message(match detach {
                None => "an unbroken flight",
                Some(_) => "a flight whose launcher is SIGKILLed, then attached",
            });
            let out = base.join(format!(
                "round-{r}-{}",
                detach.map_or("whole", |_| "detached")
            ));
            let mut v = fly(&bin, &out, duration, detach);
            v["round"] = r.into();
            let trace = std::fs::read(out.join("trace.csv")).unwrap_or_default();
            match detach {
                None => whole_trace = trace,
                Some(_) => {
                    v["trace_equals_whole"] = json!(!trace.is_empty() && trace == whole_trace)
                }
            }
            rows.push(v);
            let _ = std::fs::remove_dir_all(&out);
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    println!("deadlines with and without a launcher: {rounds} rounds of {duration} s flights, the launcher SIGKILLed at {at} s in the second of each, attached {alone} s later");
    println!(
        "  {:<5} {:<10} {:>7} {:>16} {:>14} {:>12} {:>10} {:>8} {:>12}",
        "round",
        "flight",
        "misses",
        "after detach",
        "worst late µs",
        "inner p99 µs",
        "steal ms",
        "attach",
        "trace = whole"
    );
    for v in &rows {
        let steal: f64 = (v["steal_ms"].as_array().into_iter().flatten())
            .filter_map(Value::as_f64)
            .sum();
        println!(
            "  {:<5} {:<10} {:>7} {:>16} {:>14.1} {:>12.1} {:>10.0} {:>8} {:>12}",
            v["round"],
            if v["detach_at_s"].is_null() {
                "whole"
            } else {
                "detached"
            },
            v["misses"],
            v["misses_at_or_after_detach"]
                .as_u64()
                .map_or("—".into(), |n| n.to_string()),
            v["worst_lateness_us"].as_f64().unwrap_or(f64::NAN),
            v["inner_p99_us"].as_f64().unwrap_or(f64::NAN),
            steal,
            v["attach_exit"]
                .as_i64()
                .map_or("—".into(), |c| format!("exit {c}")),
            v["trace_equals_whole"]
                .as_bool()
                .map_or("—", |b| if b { "yes" } else { "NO" }),
        );
    }
    let report = json!({"rounds": rounds, "duration_s": duration, "detach_at_s": at,
        "detached_s": alone, "flights": rows});
    let f = Path::new(env!("CARGO_TARGET_TMPDIR")).join("../bench-detach.json");
    let _ = std::fs::write(&f, serde_json::to_string_pretty(&report).unwrap());
}
