//! Ten chaos flights, the table `docs/harness.md` gives: `runtime chaos
//! --seed S --duration 120` for seeds 1..=10, one after another, each
//! judged by `runtime chaos` itself (ground contacts, unrecovered services,
//! corrupt, stale, duplicated and flagged samples acted on by (stream, seq),
//! leaked files). Prints the table as markdown and writes it, with every
//! report, to target/bench-chaos.md and target/bench-chaos.json. It asserts
//! nothing; a failing seed's shrunk case is named in its row.
//!
//! `cargo bench --bench chaos`; `HOVERGUARD_CHAOS_SEEDS` (10) and
//! `HOVERGUARD_CHAOS_S` (120) change the count and the length.

use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn env_u64(k: &str, d: u64) -> u64 {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

/// Faults injected, by level, from a report's `faults_injected`.
fn levels(r: &Value) -> [u64; 4] {
    let mut by = [0u64; 4];
    for (k, n) in r["faults_injected"].as_object().into_iter().flatten() {
        let level = match k.as_str() {
            "drop" | "corrupt" | "stale" | "duplicate" | "delay" | "reorder" => 1,
            "kill" | "exit" | "hang" | "stall" => 2,
            "cpu_hog" => 3,
            _ => 0,
        };
        by[level] += n.as_u64().unwrap_or(0);
    }
    by
}

/// `k n, …` of a map of counts, or `0`.
fn kinds(v: &Value) -> String {
    let parts: Vec<String> = v
        .as_object()
        .into_iter()
        .flatten()
        .filter(|(_, n)| n.as_u64() != Some(0))
        .map(|(k, n)| format!("{k} {n}"))
        .collect();
    if parts.is_empty() {
        "0".into()
    } else {
        parts.join(", ")
    }
}

fn row(seed: u64, r: &Value) -> String {
    let [sensor, transport, process, cpu] = levels(r);
    let wrong: u64 = r["wrong_readings_after_detection"]
        .as_object()
        .into_iter()
        .flatten()
        .filter_map(|(_, n)| n.as_u64())
        .sum();
    format!(
        "| {seed} | {} | {sensor} | {transport} | {process} | {cpu} | {} / {} | {} | {:.3} | {} | {} | {} | {wrong} | {} | {} |",
        r["faults_injected_total"],
        r["failures"],
        r["recoveries"],
        r["alarms_raised"],
        r["worst_z"].as_f64().unwrap_or(f64::NAN),
        r["ground_contacts"],
        r["unrecovered_services"].as_array().map_or(0, |v| v.len()),
        kinds(&r["bad_samples_by_kind"]),
        r["leaked_files"].as_array().map_or(0, |v| v.len()),
        match r["passed"].as_bool() {
            Some(true) => "pass".to_string(),
            _ => format!("FAIL ({})", r["shrunk_case"].as_str().unwrap_or("no case")),
        }
    )
}

fn main() {
    let seeds = env_u64("HOVERGUARD_CHAOS_SEEDS", 10);
    let secs = env_u64("HOVERGUARD_CHAOS_S", 120);
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_runtime"));
    let base = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-chaos");
    let _ = std::fs::remove_dir_all(&base);
    let bar = indicatif::ProgressBar::new(seeds);
    bar.set_message(format!("chaos flights of {secs} s"));
    let mut lines = vec![
        format!("{seeds} seeds of `runtime chaos --seed S --duration {secs}` (rate 1), one after another, one build (`cargo bench --bench chaos`):"),
        String::new(),
        "| seed | faults | sensor | transport | process | CPU hogs | failures / recoveries | alarms | worst z [m] | ground contacts | unrecovered | bad samples acted on | wrong readings past detection | leaked files | verdict |".into(),
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|".into(),
    ];
    let mut reports = BTreeMap::new();
    for seed in 1..=seeds {
        let out = base.join(format!("seed-{seed}"));
        let o = Command::new(&bin)
            .args(["chaos", "--seed", &seed.to_string()])
            .args(["--duration", &secs.to_string(), "--json", "--out"])
            .arg(&out)
            .current_dir(base.parent().expect("target dir"))
            .output()
            .expect("runtime chaos");
        let r: Value = std::fs::read_to_string(out.join("chaos.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_else(|| {
                eprintln!(
                    "seed {seed}: no chaos.json (exit {:?}): {}",
                    o.status.code(),
                    String::from_utf8_lossy(&o.stderr)
                );
                Value::Null
            });
        lines.push(row(seed, &r));
        reports.insert(seed.to_string(), r);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let table = lines.join("\n");
    println!("{table}");
    let target = Path::new(env!("CARGO_TARGET_TMPDIR")).join("..");
    let _ = std::fs::write(target.join("bench-chaos.md"), format!("{table}\n"));
    let _ = std::fs::write(
        target.join("bench-chaos.json"),
        serde_json::to_string_pretty(&reports).unwrap_or_default(),
    );
}
