//! Real-time goals of `runtime launch`, measured side by side in one run on
//! this machine:
//!
//! 1. wake-up lateness p99 of the 100 Hz loops against cyclictest's p99 under
//!    the same settings (SCHED_FIFO 80, mlockall, pinned to the same CPU,
//!    /dev/cpu_dma_latency held at 0); goal: within 1.2×;
//! 2. deadline misses in a 60 s flight with `--rt`; goal: none;
//! 3. end-to-end latency plant truth(k) → thrust(k) at the plant; goal: p99 < 1 ms.
//!
//! `./scripts/setup.sh --bench && cargo bench --bench latency` (needs root for
//! the real-time settings). HOVERGUARD_BENCH_S sets the flight length (60 s).
//! It prints the figures and writes target/bench-latency.json; it asserts nothing.

use serde_json::{json, Value};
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
            max = rest.split_whitespace().next().and_then(|v| v.parse().ok()).unwrap_or(0);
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
    let line = text.lines().filter(|l| l.starts_with("# Min") || l.starts_with("# Avg") || l.starts_with("# Max Lat")).collect::<Vec<_>>().join(" ");
    Some((quantile_from_hist(&h, 0.5), quantile_from_hist(&h, 0.99), quantile_from_hist(&h, 0.999), max, line))
}

fn main() {
    let secs: f64 = std::env::var("HOVERGUARD_BENCH_S").ok().and_then(|v| v.parse().ok()).unwrap_or(60.0);
    let cpu = std::thread::available_parallelism().map_or(1, |n| n.get()) - 1;
    let loops = (secs * 100.0) as u64;
    println!("latency benchmark: {secs} s at 100 Hz, pinned to CPU {cpu}");

    let ct = cyclictest(cpu, loops);
    match &ct {
        Some((p50, p99, p999, max, raw)) => println!("cyclictest -m -p80 -i 10000 -a{cpu}: p50 {p50} µs, p99 {p99} µs, p99.9 {p999} µs, max {max} µs   [{raw}]"),
        None => println!("cyclictest: not found or no histogram (run ./scripts/setup.sh --bench as root)"),
    }

    let out_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/bench-launch");
    let out = Command::new(env!("CARGO_BIN_EXE_runtime"))
        .args(["launch", "--rt", "--json", "--duration", &secs.to_string(), "--out", out_dir.to_str().unwrap()])
        .output()
        .expect("run runtime launch");
    if !out.status.success() {
        println!("runtime launch --rt failed:\n{}", String::from_utf8_lossy(&out.stderr));
        return;
    }
    let s: Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    let mut report = json!({ "seconds": secs, "cpu": cpu });
    let mut misses = 0;
    println!("{:<28}{:>9}{:>9}{:>9}{:>10}{:>8}", "runtime launch --rt", "p50 µs", "p99 µs", "p99.9 µs", "max µs", "misses");
    for t in s["timing"].as_array().unwrap() {
        for l in t["loops"].as_array().unwrap() {
            let lat = &l["lateness"];
            let name = format!("{}.{}", t["service"].as_str().unwrap(), l["name"].as_str().unwrap());
            let m = l["deadline_misses"].as_u64().unwrap();
            misses += m;
            let f = |k: &str| lat[k].as_u64().unwrap_or(0) as f64 / 1000.0;
            println!("{:<28}{:>9.1}{:>9.1}{:>9.1}{:>10.1}{:>8}", format!("{name} lateness"), f("p50_ns"), f("p99_ns"), f("p999_ns"), f("max_ns"), m);
            report[format!("{name}.lateness_p99_us")] = json!(f("p99_ns"));
            if let (Some((_, ct99, ..)), 10_000_000) = (&ct, l["period_ns"].as_u64().unwrap()) {
                let ratio = f("p99_ns") / (*ct99).max(1) as f64;
                println!("{:<28}  p99 ratio to cyclictest: {ratio:.2} (goal ≤ 1.2)", "");
                report[format!("{name}.p99_ratio_to_cyclictest")] = json!(ratio);
            }
        }
    }
    let e2e = s["timing"].as_array().unwrap().iter().find_map(|t| t.get("end_to_end").cloned()).unwrap_or(Value::Null);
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
    if let Some((p50, p99, p999, max, _)) = ct {
        report["cyclictest"] = json!({"p50_us": p50, "p99_us": p99, "p999_us": p999, "max_us": max});
    }
    let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/bench-latency.json");
    std::fs::write(&f, serde_json::to_string_pretty(&report).unwrap()).ok();
    println!("wrote {}", f.display());
}
