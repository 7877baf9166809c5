//! Real-time goals of `runtime launch`, measured side by side in one run on
//! this machine:
//!
//! 1. wake-up lateness p99 of the 100 Hz loops against cyclictest's p99 under
//!    the same settings (SCHED_FIFO 80, mlockall, pinned to the same CPU,
//!    /dev/cpu_dma_latency held at 0); goal: within 1.2×;
//! 2. deadline misses in a 60 s flight with `--rt`; goal: none;
//! 3. end-to-end latency plant truth(k) → thrust(k) at the plant; goal: p99 < 1 ms.
//!
//! The ratio is taken round by round (cyclictest, then a flight, three times)
//! so that both see the same minutes of host noise; the median is reported.
//!
//! `./scripts/setup.sh --bench && cargo bench --bench latency` (needs root for
//! the real-time settings). HOVERGUARD_BENCH_S sets the long flight (60 s) and
//! the total of the rounds; HOVERGUARD_BENCH_ROUNDS the rounds (3). It prints
//! the figures and writes target/bench-latency.json; it asserts nothing.

use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

fn quantile_from_hist(h: &[(u64, u64)], q: f64) -> u64 {
    let total: u64 = h.iter().map(|x| x.1).sum();
    let want = (q * total as f64).ceil() as u64;
    let mut acc = 0;
    for &(v, c) in h {
        acc += c;
        if acc >= want {
            return v;
        }
    }
    h.last().map_or(0, |x| x.0)
}

/// cyclictest at 100 Hz for `loops` cycles; returns (p50, p99, p99.9, max) in µs.
fn cyclictest(cpu: usize, loops: u64) -> Option<(u64, u64, u64, u64, String)> {
    let out = Command::new("cyclictest")
        .args(["-m", "-p80", "-i", "10000", "-t1", "-q", "-h", "20000"])
        .arg(format!("-a{cpu}"))
        .arg(format!("-l{loops}"))
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let mut h = Vec::new();
    let mut max = 0;
    for l in text.lines() {
        if let Some(rest) = l.strip_prefix("# Max Latencies:") {
            max = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
        }
        if l.starts_with('#') {
            continue;
        }
        let mut it = l.split_whitespace();
        if let (Some(a), Some(b)) = (it.next(), it.next()) {
            if let (Ok(v), Ok(c)) = (a.parse::<u64>(), b.parse::<u64>()) {
                if c > 0 {
                    h.push((v, c));
                }
            }
        }
    }
    if h.is_empty() {
        return None;
    }
    let line = text
        .lines()
        .filter(|l| l.starts_with("# Min") || l.starts_with("# Avg") || l.starts_with("# Max Lat"))
        .collect::<Vec<_>>()
        .join(" ");
    Some((
        quantile_from_hist(&h, 0.5),
        quantile_from_hist(&h, 0.99),
        quantile_from_hist(&h, 0.999),
        max,
        line,
    ))
}

fn launch(secs: f64, out_dir: &Path) -> Option<Value> {
    let out = Command::new(env!("CARGO_BIN_EXE_runtime"))
        .args([
            "launch",
            "--rt",
            "--json",
            "--duration",
            &secs.to_string(),
            "--out",
            out_dir.to_str().unwrap(),
        ])
        .output()
        .expect("run runtime launch");
    if !out.status.success() {
        println!(
            "runtime launch --rt failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    Some(serde_json::from_slice(&out.stdout).expect("summary JSON"))
}

/// Lateness p99 [µs] of every 100 Hz loop of a launch summary.
fn p99s(s: &Value) -> Vec<(String, f64)> {
    let mut v = Vec::new();
    for t in s["timing"].as_array().unwrap() {
        for l in t["loops"].as_array().unwrap() {
            if l["period_ns"].as_u64() == Some(10_000_000) {
                let name = format!(
                    "{}.{}",
                    t["service"].as_str().unwrap(),
                    l["name"].as_str().unwrap()
                );
                v.push((
                    name,
                    l["lateness"]["p99_ns"].as_u64().unwrap_or(0) as f64 / 1000.0,
                ));
            }
        }
    }
    v
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn main() {
    let secs: f64 = std::env::var("HOVERGUARD_BENCH_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(60.0);
    let rounds: usize = std::env::var("HOVERGUARD_BENCH_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let cpu = std::thread::available_parallelism().map_or(1, |n| n.get()) - 1;
    let out_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/bench-launch");
    let round_s = (secs / rounds as f64).max(5.0);
    println!("latency benchmark on CPU {cpu}: {rounds} rounds of cyclictest {round_s} s then runtime launch --rt {round_s} s, then one {secs} s flight");
    // 1. the p99 ratio, round by round, so that both see the same minutes of host noise
    let mut report = json!({ "seconds": secs, "rounds": rounds, "cpu": cpu });
    let mut ratios: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut rows = Vec::new();
    for round in 0..rounds {
        let Some((c50, c99, c999, cmax, _)) = cyclictest(cpu, (round_s * 100.0) as u64) else {
            println!(
                "cyclictest: not found or no histogram (run ./scripts/setup.sh --bench as root)"
            );
            break;
        };
        let Some(s) = launch(round_s, &out_dir) else {
            return;
        };
        let mut line =
            format!("round {round}: cyclictest p50/p99/p99.9/max {c50}/{c99}/{c999}/{cmax} µs;");
        for (name, p99) in p99s(&s) {
            let r = p99 / c99.max(1) as f64;
            line += &format!(" {name} p99 {p99:.0} µs ({r:.2}×)");
            ratios.entry(name).or_default().push(r);
        }
        println!("{line}");
        rows.push(line);
    }
    for (name, r) in &ratios {
        let m = median(r.clone());
        println!(
            "{name:<24} p99 ratio to cyclictest: median {m:.2}, rounds {:?} (goal ≤ 1.2)",
            r.iter()
                .map(|x| (x * 100.0).round() / 100.0)
                .collect::<Vec<_>>()
        );
        report[format!("{name}.p99_ratio_median")] = json!(m);
    }
    report["rounds_detail"] = json!(rows);
    // 2. and 3. one long flight: deadline misses and end-to-end latency
    let Some(s) = launch(secs, &out_dir) else {
        return;
    };
    let mut misses = 0;
    println!(
        "{:<28}{:>9}{:>9}{:>9}{:>10}{:>8}",
        format!("runtime launch --rt, {secs} s"),
        "p50 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "misses"
    );
    for t in s["timing"].as_array().unwrap() {
        for l in t["loops"].as_array().unwrap() {
            let lat = &l["lateness"];
            let name = format!(
                "{}.{}",
                t["service"].as_str().unwrap(),
                l["name"].as_str().unwrap()
            );
            let m = l["deadline_misses"].as_u64().unwrap();
            misses += m;
            let f = |k: &str| lat[k].as_u64().unwrap_or(0) as f64 / 1000.0;
            println!(
                "{:<28}{:>9.1}{:>9.1}{:>9.1}{:>10.1}{:>8}",
                format!("{name} lateness"),
                f("p50_ns"),
                f("p99_ns"),
                f("p999_ns"),
                f("max_ns"),
                m
            );
        }
    }
    let e2e = s["timing"]
        .as_array()
        .unwrap()
        .iter()
        .find_map(|t| t.get("end_to_end").cloned())
        .unwrap_or(Value::Null);
    let e99 = e2e["p99_ns"].as_u64().unwrap_or(0) as f64 / 1000.0;
    println!("deadline misses in the {secs} s flight: {misses} (goal 0)");
    println!(
        "end to end truth(k) → thrust(k): p50 {:.1} µs, p99 {e99:.1} µs, max {:.1} µs (goal p99 < 1000 µs)",
        e2e["p50_ns"].as_u64().unwrap_or(0) as f64 / 1000.0,
        e2e["max_ns"].as_u64().unwrap_or(0) as f64 / 1000.0
    );
    println!("real-time settings: {}", s["realtime"]);
    report["deadline_misses"] = json!(misses);
    report["end_to_end_p99_us"] = json!(e99);
    let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/bench-latency.json");
    std::fs::write(&f, serde_json::to_string_pretty(&report).unwrap()).ok();
    println!("wrote {}", f.display());
}
