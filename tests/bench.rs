//! `runtime bench` in its tiny mode: bench.json is well formed and sane.
//! No timing is asserted: a benchmark reports, its test checks the report.

use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;
mod common;

/// Each bench pins its loops to the control CPU and some spin there under
/// SCHED_FIFO: one at a time (a spinner's starved SCHED_OTHER tasks, run by
/// the kernel's fair server over the tracer check's victim, were once its
/// delay's cause).
use common::one_at_a_time;

fn runtime() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_runtime"))
}

fn quantiles_ordered(x: &Value, what: &str) {
    let g = |k: &str| {
        x[k].as_u64()
            .unwrap_or_else(|| panic!("{what}: no {k} in {x}"))
    };
    let (p50, p99, p999, max) = (g("p50_ns"), g("p99_ns"), g("p999_ns"), g("max_ns"));
    assert!(
        p50 <= p99 && p99 <= p999 && p999 <= max,
        "{what}: p50 {p50} p99 {p99} p99.9 {p999} max {max}"
    );
}

fn proc_first(key: &str) -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .unwrap()
        .lines()
        .find_map(|l| {
            l.strip_prefix(key)
                .map(|r| r.trim_start_matches([' ', '\t', ':']).to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

#[test]
fn a_tiny_bench_writes_a_well_formed_sane_report() {
    let _one = one_at_a_time();
    let out = std::env::temp_dir().join(format!("hoverguard-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let o = common::ran(
        Command::new(runtime())
            .args(["bench", "--tiny", "--json", "--out"])
            .arg(&out),
        "runtime bench --tiny",
    );
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    let stdout: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(stdout["ratios"], r["ratios"], "--json prints bench.json");
    for k in [
        "machine",
        "transport",
        "periodic",
        "chain",
        "causes",
        "end_to_end",
        "compute",
        "ratios",
    ] {
        assert!(
            r.get(k).is_some_and(|v| !v.is_null()),
            "no `{k}` in bench.json"
        );
    }
    // the machine's facts are those of /proc
    let m = &r["machine"];
    assert_eq!(m["cpu_model"].as_str().unwrap(), proc_first("model name"));
    let cores = std::fs::read_to_string("/proc/cpuinfo")
        .unwrap()
        .lines()
        .filter(|l| l.starts_with("processor"))
        .count();
    assert_eq!(m["cores"].as_u64().unwrap() as usize, cores);
    assert_eq!(
        m["kernel"].as_str().unwrap(),
        std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .unwrap()
            .trim()
    );
    assert!(m["preempt_rt"].is_boolean() && m["commit"].is_string());
    // every transport row: the requested samples, its pattern checked,
    // ordered quantiles, and its .hgrm
    let t = &r["transport"];
    let want = t["samples_per_row"].as_u64().unwrap();
    let rows = t["rows"].as_array().unwrap();
    // Zenoh's rows exist only in a build with the `zenoh` feature
    let kinds: std::collections::BTreeSet<&str> = rows
        .iter()
        .map(|x| x["transport"].as_str().unwrap())
        .filter(|k| *k != "zenoh")
        .collect();
    assert_eq!(
        kinds.into_iter().collect::<Vec<_>>(),
        [
            "crossbeam",
            "iceoryx2",
            "iceoryx2-header",
            "layer",
            "udp",
            "uds"
        ]
    );
    for x in rows {
        let what = format!("{} {} {}", x["transport"], x["payload_bytes"], x["mode"]);
        assert_eq!(x["samples"].as_u64(), Some(want), "{what}");
        assert_eq!(x["pattern_verified"], true, "{what}");
        assert_eq!(x["pattern_errors"], 0, "{what}");
        assert!(x["pattern_checked"].as_u64().unwrap() >= want, "{what}");
        quantiles_ordered(x, &what);
        assert!(out.join(x["hgrm"].as_str().unwrap()).is_file(), "{what}");
    }
    // five payloads for the iceoryx2 rows, UDP only where a datagram holds it
    for x in rows.iter().filter(|x| x["transport"] == "udp") {
        assert!(x["payload_bytes"].as_u64().unwrap() <= 65_507);
    }
    let sizes: std::collections::BTreeSet<u64> = rows
        .iter()
        .filter(|x| x["transport"] == "iceoryx2")
        .map(|x| x["payload_bytes"].as_u64().unwrap())
        .collect();
    assert_eq!(
        sizes.into_iter().collect::<Vec<_>>(),
        [64, 4096, 65536, 307_200, 1_228_800]
    );
    // the periodic rounds: ordered quantiles on both sides
    for rate in r["periodic"]["rates"].as_array().unwrap() {
        for rd in rate["rounds"].as_array().unwrap() {
            quantiles_ordered(&rd["hoverguard"], "hoverguard periodic");
            if !rd["cyclictest"].is_null() {
                quantiles_ordered(&rd["cyclictest"], "cyclictest");
            }
        }
    }
    // the chain: every loop of the flight, with ordered lateness
    let layouts = r["chain"]["layouts"].as_array().unwrap();
    assert!(layouts.len() >= 2);
    let flights = layouts
        .iter()
        .flat_map(|l| l["rounds"].as_array().unwrap())
        .chain([&r["chain"]["flight"]]);
    for f in flights {
        let loops = f["loops"].as_array().unwrap();
        assert_eq!(loops.len(), 6, "six loops in {}", f["layout"]);
        for x in loops {
            quantiles_ordered(&x["lateness"], x["loop"].as_str().unwrap());
            assert_eq!(x["lateness"]["count"], x["jobs"], "{}", x["loop"]);
        }
    }
    quantiles_ordered(&r["end_to_end"], "end to end");
    // each layout's floor: the designed phase when time-triggered, the sum
    // of its critical path's three hops when event-triggered
    let floor_of = |name: &str| {
        let l = layouts.iter().find(|l| l["layout"] == name).unwrap();
        l["rounds"][0]["floor"].clone()
    };
    assert_eq!(floor_of("plant_off_chain")["floor_ns"], 200_000);
    assert_eq!(floor_of("tight_phases")["floor_ns"], 100_000);
    let ev = floor_of("event_triggered");
    let hops = ev["hops"].as_array().unwrap();
    assert_eq!(hops.len(), 3, "{ev}");
    let sum: u64 = hops.iter().map(|h| h["hop_p50_ns"].as_u64().unwrap()).sum();
    assert!(sum > 0 && ev["floor_ns"] == sum, "{ev}");
    // what flight.mcap costs: the default's misses with it, beside its pair's without
    let w = &r["chain"]["mcap_writer"];
    let rounds = |k: &str| w[k].as_array().map(Vec::len);
    assert_eq!(rounds("misses_with_mcap"), Some(1), "{w}");
    assert_eq!(rounds("misses_without_mcap"), Some(1), "{w}");
    let no_mcap = layouts
        .iter()
        .find(|l| l["layout"] == "plant_off_chain_no_mcap");
    assert!(no_mcap.is_some(), "the writer's pair is a layout");
    assert!(w["mcap_bytes"].as_u64().unwrap() > 10_000, "{w}");
    // what each part took
    for k in ["transport", "periodic", "chain", "compute"] {
        assert!(r["parts_s"][k].as_f64().unwrap() > 0.0, "parts_s.{k}");
    }
    // the causes: shares of the tails add up to one, when traced
    let c = &r["causes"];
    if c["available"] == true && c["tails"].as_u64().unwrap() > 0 {
        let sum: f64 = c["shares"]
            .as_object()
            .unwrap()
            .values()
            .map(|v| v.as_f64().unwrap())
            .sum();
        assert!((sum - 1.0).abs() < 1e-9, "shares sum to {sum}");
    }
    // the rule's own check, where there is a tracer: a synthetic 15 ms
    // overrun of a thread of ours on the control CPU must be named the cause
    // of the wake-ups it delayed, not the host
    if c["available"] == true {
        let ck = &c["check"];
        let delayed = ck["delayed_wakes"].as_array().map_or(0, |d| d.len());
        assert!(delayed > 0, "the overrun delayed a wake-up: {ck}");
        assert_eq!(ck["classified_as_ours"], true, "{ck}");
    }
    // the named ratios, each {value, goal, met}
    for k in [
        "layer_vs_raw_p50",
        "layer_vs_raw_p99",
        "iceoryx2_vs_uds_1p2mib_p50",
        "iceoryx2_flatness_64b_to_1p2mib",
        "lone_periodic_vs_cyclictest_p99",
        "chain_inner_vs_cyclictest_p99",
    ] {
        let x = &r["ratios"][k];
        assert!(x["goal"].is_number() && x["met"].is_boolean(), "{k}: {x}");
        assert!(x.get("value").is_some(), "{k}: {x}");
        // a goal measured and missed says why, from the run
        if x["met"] == false && !x["value"].is_null() {
            assert!(x["why"].as_str().is_some_and(|w| !w.is_empty()), "{k}: {x}");
        }
    }
    for g in r["goals"].as_array().unwrap() {
        if g["met"] == false && !g["value"].is_null() {
            assert!(g["why"].as_str().is_some_and(|w| !w.is_empty()), "{g}");
        }
    }
    // compute: a cost for every node of the flight graph
    let steps = r["compute"]["step_ns"].as_array().unwrap();
    for n in ["plant", "sensors", "slam", "detector", "outer", "inner"] {
        assert!(
            steps
                .iter()
                .any(|s| s["node"] == n && s["steps"].as_u64().unwrap() > 0),
            "no step cost of {n}"
        );
    }
    assert!(out.join("bench.md").is_file());
    assert!(out.join("latency_vs_payload.png").is_file());
    assert!(out.join("latency_vs_payload.svg").is_file());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_paired_layer_rows_give_each_cell_ten_rounds_and_intervals() {
    let _one = one_at_a_time();
    let out = std::env::temp_dir().join(format!("hoverguard-paired-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    common::ran(
        Command::new(runtime())
            .args(["bench", "--tiny", "--only", "paired", "--out"])
            .arg(&out),
        "runtime bench --tiny --only paired",
    );
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    let p = &r["paired"];
    assert_eq!(p["rounds"], 10);
    let cells = p["cells"].as_array().unwrap();
    // five payloads × the modes this machine has CPUs for
    assert_eq!(cells.len() % 5, 0, "{}", cells.len());
    for c in cells {
        let what = format!("{} {}", c["payload_bytes"], c["mode"]);
        assert_eq!(c["pattern_verified"], true, "{what}");
        let base = if c["mode"] == "poll_other_cpu" {
            "iceoryx2-header"
        } else {
            "iceoryx2"
        };
        assert_eq!(c["base"], base, "{what}");
        // each variant measured in every round, its p99 over its p50
        for (p50, p99) in
            (c["p50_ns"].as_array().unwrap().iter()).zip(c["p99_ns"].as_array().unwrap())
        {
            assert_eq!(p50.as_array().unwrap().len(), 10, "{what}");
            for (a, b) in p50.as_array().unwrap().iter().zip(p99.as_array().unwrap()) {
                assert!(
                    a.as_u64().unwrap() > 0 && a.as_u64() <= b.as_u64(),
                    "{what}"
                );
            }
        }
        for k in ["layer_vs_base_p50", "layer_vs_base_p99", "layer_vs_raw_p50"] {
            let x = &c[k];
            let (lo, m, hi) = (
                x["low"].as_f64().unwrap(),
                x["median"].as_f64().unwrap(),
                x["high"].as_f64().unwrap(),
            );
            assert!(lo <= m && m <= hi && lo > 0.0, "{what} {k}: {x}");
            assert!(x["coverage"].as_f64().unwrap() >= 0.95, "{what} {k}");
            assert_eq!(x["per_round"].as_array().unwrap().len(), 10);
        }
        // the parts are the differences of the medians' rounds: they sum to the gap, round by round
        let parts = &c["parts_p50_ns"];
        let round = |k: &str, i: usize| parts[k]["per_round"][i].as_f64().unwrap();
        for i in 0..10 {
            let named = ["checksum", "validation", "layer_rest"]
                .iter()
                .map(|k| round(k, i))
                .sum::<f64>()
                + if base == "iceoryx2" {
                    round("header_read", i)
                } else {
                    0.0
                };
            assert!((named - round("gap", i)).abs() < 1e-6, "{what} round {i}");
        }
    }
    for k in ["layer_paired_p50", "layer_paired_p99"] {
        assert!(r["ratios"][k]["value"].as_f64().is_some(), "{k}");
    }
    let md = std::fs::read_to_string(out.join("bench.md")).unwrap();
    assert!(md.contains("## The layer, paired with raw iceoryx2"));
}

/// The spin part in its tiny mode: every layout flown, its end to end
/// merged from the flight's buckets, its ticks split by class, and each
/// spun hop's waits counted once. No timing is asserted.
#[test]
fn the_spin_part_flies_each_layout_and_counts_each_spun_wait_once() {
    let _one = one_at_a_time();
    let out = std::env::temp_dir().join(format!("hoverguard-spin-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    common::ran(
        Command::new(runtime())
            .args(["bench", "--tiny", "--only", "spin", "--out"])
            .arg(&out),
        "runtime bench --tiny --only spin",
    );
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    let sp = &r["spin"];
    let names: Vec<&str> = (sp["layouts"].as_array().unwrap().iter())
        .map(|l| l["layout"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["event_triggered", "event_spin", "event_spin_inner_first"]
    );
    for l in sp["layouts"].as_array().unwrap() {
        let what = l["layout"].as_str().unwrap();
        let e = &l["end_to_end"];
        // 1.5 s at 100 Hz: one sample a tick, ordered quantiles
        assert_eq!(e["count"], 150, "{what}");
        let q = |k: &str| e[k].as_u64().unwrap();
        assert!(
            q("p50_ns") > 0 && q("p50_ns") <= q("p99_ns") && q("p999_ns") <= q("max_ns"),
            "{what}"
        );
        let bt = &l["by_tick"];
        let n = bt["outer_ticks"]["count"].as_u64().unwrap()
            + bt["other_ticks"]["count"].as_u64().unwrap();
        // thrust(0..=150), each tick in one class
        assert_eq!(n, 151, "{what}");
        // the outer loop's 15 Hz ticks among them: 0, 7, 14, 21, 27, … 147
        assert_eq!(bt["outer_ticks"]["count"], 23, "{what}");
        for h in l["hops"].as_array().unwrap() {
            assert_eq!(h["spun"], what != "event_triggered", "{what} {h}");
            if let Some(x) = h.get("spin") {
                let c = |k: &str| x[k].as_u64().unwrap();
                let parts = c("hits")
                    + c("at_start")
                    + c("early")
                    + c("fallback")
                    + c("learning")
                    + c("over_budget");
                assert_eq!(parts, h["waits"].as_u64().unwrap(), "{what} {h}");
                let cpu = x["cpu_share"].as_f64().unwrap();
                assert!(cpu > 0.0 && cpu < 1.0, "{what} {h}");
            }
        }
    }
    assert_eq!(sp["ratios"].as_array().unwrap().len(), 2);
    let md = std::fs::read_to_string(out.join("bench.md")).unwrap();
    assert!(md.contains("## The spin chain"));
    let _ = std::fs::remove_dir_all(&out);
}
