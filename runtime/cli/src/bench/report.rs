//! The ratios and goals of a benchmark run, and bench.md.

use super::transport::{words, Bulk};
use hoverguard_schemas::{Header, Sample};
use serde_json::{json, Value};
use std::fmt::Write;

/// A sample type as large as the depth image, checked over every byte: what
/// the full checksum would cost a frame (the bulk types check their header).
#[derive(Clone, Copy, Debug, Default)]
#[repr(transparent)]
struct Full(Bulk<{ words(1_228_800) }>);
// SAFETY: a transparent wrapper of a Pod type.
unsafe impl bytemuck::Zeroable for Full {}
// SAFETY: as above.
unsafe impl bytemuck::Pod for Full {}
// SAFETY: plain data.
unsafe impl iceoryx2::prelude::ZeroCopySend for Full {}
impl Sample for Full {
    const NAME: &'static str = "bulk/full";
    fn header(&self) -> &Header {
        &self.0.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.0.header
    }
    fn validate(&self) -> Result<(), &'static str> {
        Ok(())
    }
}

/// ns of one checksum over 1.2 MiB, every byte, and over its header only.
pub fn checksum_cost() -> Value {
    let mut b: Box<Full> = bytemuck::zeroed_box();
    for (i, w) in b.0.data.iter_mut().enumerate() {
        *w = i as u64;
    }
    let time = |f: &dyn Fn() -> u64| {
        let mut best = u64::MAX;
        for _ in 0..20 {
            let t0 = hoverguard_runtime::clock::monotonic_ns();
            std::hint::black_box(f());
            best = best.min(hoverguard_runtime::clock::monotonic_ns() - t0);
        }
        best
    };
    let full = time(&|| hoverguard_schemas::checksum(&*b));
    let head = time(&|| hoverguard_schemas::checksum(&b.0));
    json!({"every_byte_ns": full, "header_only_ns": head})
}

fn rows(r: &Value) -> Vec<&Value> {
    r["transport"]["rows"]
        .as_array()
        .map(|v| v.iter().collect())
        .unwrap_or_default()
}

fn find<'a>(rows: &[&'a Value], t: &str, bytes: u64, mode: &str) -> Option<&'a Value> {
    rows.iter()
        .copied()
        .find(|x| x["transport"] == t && x["payload_bytes"] == bytes && x["mode"] == mode)
}

fn ratio(value: Option<f64>, goal: f64, at_most: bool, extra: Value) -> Value {
    let met = value.map(|v| if at_most { v <= goal } else { v >= goal });
    let mut o = json!({
        "value": value,
        "goal": goal,
        "met": met.unwrap_or(false),
        "goal_is": if at_most { "at most" } else { "at least" },
    });
    if let (Some(m), Value::Object(e)) = (o.as_object_mut(), extra) {
        m.extend(e);
    }
    o
}

/// The worst (largest) of `f` over the rows of `t`, with where it was.
fn worst(rows: &[&Value], f: &dyn Fn(&Value) -> Option<f64>) -> (Option<f64>, String) {
    let mut best: Option<(f64, String)> = None;
    for x in rows {
        if let Some(v) = f(x) {
            if best.as_ref().is_none_or(|b| v > b.0) {
                best = Some((
                    v,
                    format!(
                        "{} B {}",
                        x["payload_bytes"],
                        x["mode"].as_str().unwrap_or("")
                    ),
                ));
            }
        }
    }
    match best {
        Some((v, w)) => (Some(v), w),
        None => (None, String::new()),
    }
}

pub fn ratios(r: &Value) -> Value {
    let rows = rows(r);
    let raw: Vec<&Value> = rows
        .iter()
        .copied()
        .filter(|x| x["transport"] == "iceoryx2")
        .collect();
    let p = |x: &Value, k: &str| x[k].as_f64();
    let rows_ref = &rows;
    let layer_vs = |k: &'static str| {
        move |x: &Value| {
            let rows = rows_ref;
            let l = find(
                rows,
                "layer",
                x["payload_bytes"].as_u64()?,
                x["mode"].as_str()?,
            )?;
            Some(p(l, k)? / p(x, k)?.max(1.0))
        }
    };
    let (l50, w50) = worst(&raw, &layer_vs("p50_ns"));
    // the layer against raw iceoryx2 that reads the header first, as the
    // layer must: what the layer's checks cost beyond that read
    let header: Vec<&Value> = rows
        .iter()
        .copied()
        .filter(|x| x["transport"] == "iceoryx2-header")
        .collect();
    let (lh50, wh50) = worst(&header, &layer_vs("p50_ns"));
    let (l99, w99) = worst(&raw, &layer_vs("p99_ns"));
    // the Unix socket over iceoryx2 at 1.2 MiB: the least of the modes
    let big = 1_228_800u64;
    let uds: Vec<f64> = raw
        .iter()
        .filter(|x| x["payload_bytes"] == big)
        .filter_map(|x| {
            let u = find(&rows, "uds", big, x["mode"].as_str()?)?;
            Some(p(u, "p50_ns")? / p(x, "p50_ns")?.max(1.0))
        })
        .collect();
    let uds_min = uds.iter().copied().reduce(f64::min);
    let (flat, wflat) = worst(
        &raw.iter()
            .copied()
            .filter(|x| x["payload_bytes"] == big)
            .collect::<Vec<_>>(),
        &|x| {
            let small = find(&rows, "iceoryx2", 64, x["mode"].as_str()?)?;
            Some(p(x, "p50_ns")? / p(small, "p50_ns")?.max(1.0))
        },
    );
    // a camera frame and a depth image through hoverguard's layer, as the
    // flight sends them, against a 64 B sample in the same mode
    let frame_flat = |bytes: u64| {
        worst(
            &rows
                .iter()
                .copied()
                .filter(|x| x["transport"] == "layer" && x["payload_bytes"] == bytes)
                .collect::<Vec<_>>(),
            &|x| {
                let small = find(&rows, "layer", 64, x["mode"].as_str()?)?;
                Some(p(x, "p50_ns")? / p(small, "p50_ns")?.max(1.0))
            },
        )
    };
    let (fr300, wfr300) = frame_flat(307_200);
    let (fr1p2, wfr1p2) = frame_flat(big);
    let rate100 = r["periodic"]["rates"]
        .as_array()
        .and_then(|v| v.iter().find(|x| x["rate_hz"] == 100.0));
    let lone = rate100.and_then(|x| x["median_ratio_p99"].as_f64());
    let ci = rate100.map(|x| x["ci"].clone()).unwrap_or(Value::Null);
    // the chain's inner loop, default layout, against cyclictest's 100 Hz p99
    let cyc = r["causes"]["threshold_rule"]
        .as_str()
        .is_some_and(|s| s.starts_with("cyclictest"))
        .then(|| r["causes"]["threshold_ns"].as_f64())
        .flatten();
    let inner = r["chain"]["flight"]["loops"]
        .as_array()
        .and_then(|v| v.iter().find(|x| x["loop"] == "inner").cloned());
    let inner_p99 = inner
        .as_ref()
        .and_then(|x| x["lateness"]["p99_ns"].as_f64());
    let queued = inner
        .as_ref()
        .and_then(|x| x["traced"]["queued_share"].as_f64());
    json!({
        "layer_vs_raw_p50": ratio(l50, 1.1, true, json!({"worst_at": w50, "poll_vs_header_read": lh50, "poll_vs_header_read_worst_at": wh50})),
        "layer_vs_raw_p99": ratio(l99, 1.3, true, json!({"worst_at": w99})),
        "layer_paired_p50": super::paired::ratio(r, "p50", 1.1),
        "layer_paired_p99": super::paired::ratio(r, "p99", 1.3),
        "iceoryx2_vs_uds_1p2mib_p50": ratio(uds_min, 20.0, false, json!({"per_mode": uds})),
        "iceoryx2_flatness_64b_to_1p2mib": ratio(flat, 1.5, true, json!({"worst_at": wflat})),
        "layer_frame_300kib_vs_64b_p50": ratio(fr300, 1.5, true, json!({"worst_at": wfr300})),
        "layer_depth_1p2mib_vs_64b_p50": ratio(fr1p2, 1.5, true, json!({"worst_at": wfr1p2})),
        "lone_periodic_vs_cyclictest_p99": ratio(lone, 1.2, true, json!({"ci": ci, "rate_hz": 100})),
        "chain_inner_vs_cyclictest_p99": ratio(
            inner_p99.zip(cyc).map(|(a, b)| a / b.max(1.0)),
            1.2,
            true,
            json!({"inner_p99_ns": inner_p99, "cyclictest_p99_ns": cyc, "queued_share": queued}),
        ),
    })
}

/// A ratio measured in this run and missed.
fn missed(ratios: &Value, k: &str) -> bool {
    ratios[k]["met"] == false && !ratios[k]["value"].is_null()
}

/// Each missed goal's `why`, in this run's own measurements.
pub fn explain(r: &mut Value) {
    let rows = rows(r);
    let at = |w: &Value| -> Option<(u64, String)> {
        let (b, m) = w.as_str()?.split_once(" B ")?;
        Some((b.parse().ok()?, m.to_string()))
    };
    let ns = |t: &str, b: u64, m: &str, k: &str| {
        find(&rows, t, b, m)
            .and_then(|x| x[k].as_u64())
            .map_or("–".to_string(), |v| format!("{v} ns"))
    };
    let mut why: Vec<(&str, String)> = Vec::new();
    let ratio = &r["ratios"];
    // raw iceoryx2's own spread of `k` over the payloads of mode `m`
    let spread = |m: &str, k: &str| {
        let v: Vec<u64> = rows
            .iter()
            .filter(|x| x["transport"] == "iceoryx2" && x["mode"] == m)
            .filter_map(|x| x[k].as_u64())
            .collect();
        (
            v.iter().min().copied().unwrap_or(0),
            v.iter().max().copied().unwrap_or(0),
        )
    };
    if missed(ratio, "layer_vs_raw_p50") {
        if let Some((b, m)) = at(&ratio["layer_vs_raw_p50"]["worst_at"]) {
            let head = format!(
                "worst at {b} B {m}: raw iceoryx2 {}, the layer {}",
                ns("iceoryx2", b, &m, "p50_ns"),
                ns("layer", b, &m, "p50_ns")
            );
            let w = if m.starts_with("poll") {
                format!(
                    "{head}, raw iceoryx2 that reads the header first {}; the layer must read the header (a cache line the sender has just written on the other core) before it acts, and against that row it is {} at worst",
                    ns("iceoryx2-header", b, &m, "p50_ns"),
                    num(&ratio["layer_vs_raw_p50"]["poll_vs_header_read"], 2)
                )
            } else {
                let (lo, hi) = spread(&m, "p50_ns");
                format!(
                    "{head}; in an event mode the median is a wake-up, and raw iceoryx2's own median over that mode's payloads spans {lo}–{hi} ns"
                )
            };
            why.push(("layer_vs_raw_p50", w));
        }
    }
    if missed(ratio, "layer_vs_raw_p99") {
        if let Some((b, m)) = at(&ratio["layer_vs_raw_p99"]["worst_at"]) {
            let (lo, hi) = spread(&m, "p99_ns");
            why.push(("layer_vs_raw_p99", format!(
                "worst at {b} B {m}: raw iceoryx2 {}, the layer {}; raw iceoryx2's own p99 over the payloads of that mode spans {lo}–{hi} ns: a row's p99 moves between rows a few seconds apart by about as much as the layer costs",
                ns("iceoryx2", b, &m, "p99_ns"), ns("layer", b, &m, "p99_ns"))));
        }
    }
    if missed(ratio, "iceoryx2_vs_uds_1p2mib_p50") {
        let m = "event_other_cpu";
        let big = 1_228_800;
        why.push(("iceoryx2_vs_uds_1p2mib_p50", format!(
            "least across CPUs, where iceoryx2's latency is its wake-up: {} at 1.2 MiB against {} at 64 B, while the socket's copy of 1.2 MiB took {}",
            ns("iceoryx2", big, m, "p50_ns"), ns("iceoryx2", 64, m, "p50_ns"), ns("uds", big, m, "p50_ns"))));
    }
    if missed(ratio, "iceoryx2_flatness_64b_to_1p2mib") {
        if let Some((b, m)) = at(&ratio["iceoryx2_flatness_64b_to_1p2mib"]["worst_at"]) {
            why.push(("iceoryx2_flatness_64b_to_1p2mib", format!(
                "worst at {m}: iceoryx2 {} at {b} B against {} at 64 B (a cross-CPU wake-up's median, or a polling receive whose lines left the cache behind a megabyte)",
                ns("iceoryx2", b, &m, "p50_ns"), ns("iceoryx2", 64, &m, "p50_ns"))));
        }
    }
    if missed(ratio, "lone_periodic_vs_cyclictest_p99") {
        why.push((
            "lone_periodic_vs_cyclictest_p99",
            format!(
                "the interval over the rounds is [{}, {}]",
                num(&ratio["lone_periodic_vs_cyclictest_p99"]["ci"]["low"], 2),
                num(&ratio["lone_periodic_vs_cyclictest_p99"]["ci"]["high"], 2)
            ),
        ));
    }
    if missed(ratio, "chain_inner_vs_cyclictest_p99") {
        why.push(("chain_inner_vs_cyclictest_p99", format!(
            "the inner loop spent {} of its lateness queued behind the flight's other threads on its CPU",
            ratio["chain_inner_vs_cyclictest_p99"]["queued_share"]
                .as_f64()
                .map_or("–".into(), |q| format!("{:.0} %", q * 100.0)))));
    }
    for (k, w) in why {
        r["ratios"][k]["why"] = json!(w);
    }
    let e = &r["end_to_end"];
    let thrust = e["hops"]
        .as_array()
        .and_then(|v| v.iter().find(|h| h["stream"] == "thrust").cloned())
        .unwrap_or(Value::Null);
    let e2e_why = format!(
        "the default layout's floor is {} by design (the inner loop's phase); the thrust hop took {} at p50 and {} at p99; the inner loop's lateness p99 was {} in that flight",
        us(&e["floor_ns"]) + " µs",
        us(&thrust["transport_p50_ns"]) + " µs",
        us(&thrust["transport_p99_ns"]) + " µs",
        us(&r["ratios"]["chain_inner_vs_cyclictest_p99"]["inner_p99_ns"]) + " µs"
    );
    let misses = r["deadline_misses"]["list"].clone();
    if let Some(goals) = r["goals"].as_array_mut() {
        for g in goals {
            if g["met"] == true || g["value"].is_null() {
                continue;
            }
            if g["name"] == "end_to_end_p99_ns" {
                g["why"] = json!(e2e_why);
            } else if g["name"] == "deadline_misses_not_host_stalls" {
                g["why"] = json!(format!("the misses and their causes: {misses}"));
            }
        }
    }
}

pub fn goals(r: &Value) -> Value {
    let e2e = r["end_to_end"]["p99_ns"].as_f64();
    let misses = r["deadline_misses"]["not_host_stall"].as_f64();
    json!([
        {"name": "end_to_end_p99_ns", "value": e2e, "goal": 250_000, "goal_is": "below", "met": e2e.is_some_and(|v| v < 250_000.0)},
        {"name": "deadline_misses_not_host_stalls", "value": misses, "goal": 0, "goal_is": "equal", "met": misses == Some(0.0),
         "flight_s": r["deadline_misses"]["flight_s"]},
    ])
}

fn us(v: &Value) -> String {
    v.as_f64()
        .map_or("–".into(), |x| format!("{:.1}", x / 1000.0))
}

fn num(v: &Value, digits: usize) -> String {
    v.as_f64().map_or("–".into(), |x| format!("{x:.digits$}"))
}

/// What each ratio means, in one sentence.
const MEANING: [(&str, &str); 8] = [
    ("layer_vs_raw_p50", "what hoverguard's typed layer (header, checksum, sequence and staleness checks) adds to raw iceoryx2 at the median, worst row"),
    ("layer_vs_raw_p99", "the same at p99"),
    ("iceoryx2_vs_uds_1p2mib_p50", "how many times faster iceoryx2 moves a 1.2 MiB depth image than a Unix socket, least over the modes"),
    ("iceoryx2_flatness_64b_to_1p2mib", "iceoryx2's median at 1.2 MiB over its median at 64 B: zero copy means the size costs nothing"),
    ("layer_frame_300kib_vs_64b_p50", "hoverguard's layer: a 300 KiB camera frame's median over a 64 B sample's, worst over the modes (the issue's goal: within 1.5×)"),
    ("layer_depth_1p2mib_vs_64b_p50", "hoverguard's layer: a 1.2 MiB depth image's median over a 64 B sample's, worst over the modes"),
    ("lone_periodic_vs_cyclictest_p99", "a lone hoverguard loop's p99 wake-up lateness over cyclictest's, median of interleaved rounds: the runtime's own overhead"),
    ("chain_inner_vs_cyclictest_p99", "the inner loop's p99 lateness in a real flight over cyclictest's: overhead plus queueing behind the flight's other threads"),
];

pub fn markdown(r: &Value) -> String {
    let mut s = String::new();
    md_machine(&mut s, r);
    md_transport(&mut s, r);
    md_periodic(&mut s, r);
    md_chain(&mut s, r);
    md_causes(&mut s, r);
    md_end_to_end(&mut s, r);
    md_misses(&mut s, r);
    md_writer(&mut s, r);
    md_compute(&mut s, r);
    super::paired::markdown(&mut s, r);
    md_ratios(&mut s, r);
    s
}

/// The machine and the real time in force.
fn md_machine(s: &mut String, r: &Value) {
    let m = &r["machine"];
    let _ = writeln!(
        s,
        "# runtime bench ({})\n",
        r["mode"].as_str().unwrap_or("")
    );
    let _ = writeln!(
        s,
        "- machine: {}, {} cores, kernel {} ({}PREEMPT_RT)",
        m["cpu_model"].as_str().unwrap_or(""),
        m["cores"],
        m["kernel"].as_str().unwrap_or(""),
        if m["preempt_rt"] == true { "" } else { "not " }
    );
    let rt = &m["realtime"];
    let _ = writeln!(
        s,
        "- real time in force: SCHED_FIFO {}, mlockall {}, pinning {}, /dev/cpu_dma_latency 0: {}, sched_rt_runtime_us {}",
        rt["sched_fifo"], rt["mlockall"], rt["pinned_cpu"], rt["cpu_dma_latency_zero"], rt["sched_rt_runtime_us"].as_str().unwrap_or("")
    );
    let _ = writeln!(
        s,
        "- cyclictest: {}",
        m["cyclictest"].as_str().unwrap_or("")
    );
    let _ = writeln!(s, "- commit: {}\n", m["commit"].as_str().unwrap_or(""));
}

/// One way between two processes.
fn md_transport(s: &mut String, r: &Value) {
    let t = &r["transport"];
    if let Some(rows) = t["rows"].as_array() {
        let _ = writeln!(s, "## Transport, one way between two processes [µs]\n");
        let _ = writeln!(
            s,
            "{} samples a row ({} a socket's of 300 KiB or more) after {} of warm-up.\n",
            t["samples_per_row"], t["samples_socket_large"], t["warmup"]
        );
        let head = "| transport | payload | mode | p50 | p99 | p99.9 | max | pattern |";
        let _ = writeln!(s, "{head}\n|---|---:|---|---:|---:|---:|---:|---|");
        for x in rows {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} |",
                x["transport"].as_str().unwrap_or(""),
                x["payload_bytes"],
                x["mode"].as_str().unwrap_or(""),
                us(&x["p50_ns"]),
                us(&x["p99_ns"]),
                us(&x["p999_ns"]),
                us(&x["max_ns"]),
                if x["pattern_verified"] == true {
                    "ok"
                } else {
                    "FAILED"
                }
            );
        }
        for x in t["skipped"].as_array().into_iter().flatten() {
            let _ = writeln!(
                s,
                "\nNot measured: {} {} B {}: {}.",
                x["transport"].as_str().unwrap_or(""),
                x["payload_bytes"],
                x["mode"].as_str().unwrap_or(""),
                x["why"].as_str().unwrap_or("")
            );
        }
        s.push('\n');
    }
}

/// The lone periodic thread against cyclictest.
fn md_periodic(s: &mut String, r: &Value) {
    if let Some(rates) = r["periodic"]["rates"].as_array() {
        let _ = writeln!(s, "## The lone periodic thread against cyclictest [µs]\n");
        let _ = writeln!(s, "| rate | round | hoverguard p50 | p99 | max | cyclictest p50 | p99 | max | p99 ratio |");
        let _ = writeln!(s, "|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
        for x in rates {
            for rd in x["rounds"].as_array().into_iter().flatten() {
                let (h, c) = (&rd["hoverguard"], &rd["cyclictest"]);
                let _ = writeln!(
                    s,
                    "| {} Hz | {} | {} | {} | {} | {} | {} | {} | {} |",
                    x["rate_hz"],
                    rd["round"],
                    us(&h["p50_ns"]),
                    us(&h["p99_ns"]),
                    us(&h["max_ns"]),
                    us(&c["p50_ns"]),
                    us(&c["p99_ns"]),
                    us(&c["max_ns"]),
                    num(&rd["ratio_p99"], 2)
                );
            }
            let _ = writeln!(
                s,
                "| {} Hz | median | | | | | | | **{}** [{}, {}] ({}% CI) |",
                x["rate_hz"],
                num(&x["median_ratio_p99"], 2),
                num(&x["ci"]["low"], 2),
                num(&x["ci"]["high"], 2),
                num(&json!(x["ci"]["coverage"].as_f64().map(|c| c * 100.0)), 0)
            );
        }
        s.push('\n');
    }
}

/// The five services in a real launch, and the layouts.
fn md_chain(s: &mut String, r: &Value) {
    if let Some(ls) = r["chain"]["layouts"].as_array() {
        let _ = writeln!(s, "## The chain: the five services in a real launch [µs]\n");
        let l = &r["chain"]["flight"];
        let _ = writeln!(
            s,
            "**{}** ({}), {} s:\n",
            l["layout"].as_str().unwrap_or(""),
            l["about"].as_str().unwrap_or(""),
            l["flight_s"]
        );
        let _ = writeln!(
            s,
            "| loop | CPU | lateness p50 | p99 | max | misses | queued share | tails | causes |"
        );
        let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|---|");
        for x in l["loops"].as_array().into_iter().flatten() {
            let t = &x["traced"];
            let causes = t["tail_causes"]
                .as_object()
                .map(|o| {
                    o.iter()
                        .map(|(k, v)| format!("{k} {v}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                })
                .unwrap_or_default();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                x["loop"].as_str().unwrap_or(""),
                t["cpu"],
                us(&x["lateness"]["p50_ns"]),
                us(&x["lateness"]["p99_ns"]),
                us(&x["lateness"]["max_ns"]),
                x["deadline_misses"],
                t["queued_share"]
                    .as_f64()
                    .map_or("–".into(), |q| format!("{:.0} %", q * 100.0)),
                t["tails"],
                causes
            );
        }
        let _ = writeln!(
            s,
            "\nThe layouts, {} round(s) each, in turns (medians) [µs]:\n",
            ls.first()
                .and_then(|l| l["rounds"].as_array())
                .map_or(0, |v| v.len())
        );
        let _ = writeln!(s, "| layout | inner p99 | inner queued | worst loop p99 | end to end: ticks | p50 | p99 | floor |\n|---|---:|---:|---:|---:|---:|---:|---:|");
        for l in ls {
            let _ = writeln!(
                s,
                "| {} ({}) | {} | {} | {} | {} | {} | {} | {} |",
                l["layout"].as_str().unwrap_or(""),
                l["about"].as_str().unwrap_or(""),
                us(&l["median_inner_p99_ns"]),
                l["median_inner_queued_share"]
                    .as_f64()
                    .map_or("–".into(), |q| format!("{:.0} %", q * 100.0)),
                us(&l["median_worst_loop_p99_ns"]),
                l["logical_ticks"],
                us(&l["median_end_to_end_p50_ns"]),
                us(&l["median_end_to_end_p99_ns"]),
                us(&l["median_floor_ns"])
            );
        }
        // what wakes each loop that waits on its inputs, from the trace
        for l in ls {
            let Some(r0) = l["rounds"].as_array().and_then(|v| v.first()) else {
                continue;
            };
            let _ = writeln!(
                s,
                "\nWake-ups by an input in the {} layout (sched_waking to running; first round) [µs]:\n",
                l["layout"].as_str().unwrap_or("")
            );
            let _ = writeln!(s, "| loop | wakes | p50 | p99 | queued | of it, the waker | causes | woken most by |\n|---|---:|---:|---:|---:|---:|---|---|");
            for x in r0["loops"].as_array().into_iter().flatten() {
                let w = &x["traced"]["input_wakes"];
                if !w.is_object() {
                    continue;
                }
                let join = |v: &Value| {
                    let mut kv: Vec<(String, u64)> = v
                        .as_object()
                        .into_iter()
                        .flatten()
                        .map(|(k, n)| (k.clone(), n.as_u64().unwrap_or(0)))
                        .collect();
                    kv.sort_by_key(|x| std::cmp::Reverse(x.1));
                    kv.iter()
                        .take(3)
                        .map(|(k, n)| format!("{k} {n}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                };
                let pct = |v: &Value| {
                    v.as_f64()
                        .map_or("–".into(), |q| format!("{:.0} %", q * 100.0))
                };
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {} | {} | {} |",
                    x["loop"].as_str().unwrap_or(""),
                    w["count"],
                    us(&w["p50_ns"]),
                    us(&w["p99_ns"]),
                    pct(&w["queued_share"]),
                    pct(&w["waker_share"]),
                    join(&w["causes"]),
                    join(&w["wakers"])
                );
            }
        }
        s.push('\n');
    }
}

/// The causes of the tails.
fn md_causes(s: &mut String, r: &Value) {
    let c = &r["causes"];
    if c.is_object() {
        let _ = writeln!(s, "## Causes of the tails\n");
        if c["available"] == true {
            let _ = writeln!(
                s,
                "Wake-ups later than {} µs ({}) in the {} layout: {}.\n",
                us(&c["threshold_ns"]),
                c["threshold_rule"].as_str().unwrap_or(""),
                c["layout"].as_str().unwrap_or(""),
                c["tails"]
            );
            let _ = writeln!(s, "| cause | tails | share |\n|---|---:|---:|");
            for (k, v) in c["counts"].as_object().into_iter().flatten() {
                let _ = writeln!(
                    s,
                    "| {k} | {v} | {} % |",
                    num(&json!(c["shares"][k].as_f64().map(|x| x * 100.0)), 0)
                );
            }
            if let Some(x) = c["idle_exit_before_timer_irq_median_share"].as_f64() {
                let _ = writeln!(s, "\nOf an idle-exit tail, the median share that passed before the timer's interrupt ran at all: {:.0} %.", x * 100.0);
            }
            let ck = &c["check"];
            let _ = writeln!(
                s,
                "\nThe rule's check: a thread of ours spinning {} ms delayed {} wake-ups, classified as ours: {}.\n",
                ck["overrun_ms"], ck["delayed_wakes"].as_array().map_or(0, |v| v.len()), ck["classified_as_ours"]
            );
        } else {
            let _ = writeln!(s, "Not measured: {}.\n", c["why"].as_str().unwrap_or(""));
        }
    }
}

/// truth(k) to thrust(k), hop by hop.
fn md_end_to_end(s: &mut String, r: &Value) {
    let e = &r["end_to_end"];
    if e.is_object() {
        let _ = writeln!(s, "## The control loop end to end [µs]\n");
        let _ = writeln!(s, "truth(k) → thrust(k) at the plant: p50 {} p99 {} p99.9 {} max {}; the floor of the time-triggered chain is {} ({}).\n", us(&e["p50_ns"]), us(&e["p99_ns"]), us(&e["p999_ns"]), us(&e["max_ns"]), us(&e["floor_ns"]), e["floor_rule"].as_str().unwrap_or(""));
        let _ = writeln!(s, "| stream | consumer | transport p50 | p99 | wait p50 | p99 |\n|---|---|---:|---:|---:|---:|");
        for h in e["hops"].as_array().into_iter().flatten() {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                h["stream"].as_str().unwrap_or(""),
                h["consumer"].as_str().unwrap_or(""),
                us(&h["transport_p50_ns"]),
                us(&h["transport_p99_ns"]),
                us(&h["wait_p50_ns"]),
                us(&h["wait_p99_ns"])
            );
        }
        s.push('\n');
    }
}

/// Each deadline miss.
/// The flight's MCAP writer: the misses with it and without, its size.
fn md_writer(s: &mut String, r: &Value) {
    let w = &r["chain"]["mcap_writer"];
    if w.is_null() {
        return;
    }
    let _ = writeln!(
        s,
        "## flight.mcap\n\nDeadline misses of the default layout by round, with the writer: {}; without it (`--no-mcap`), flown in turns: {}. The default's last file: {} bytes for {} s of flight ({:.0} bytes a second).\n",
        w["misses_with_mcap"],
        w["misses_without_mcap"],
        w["mcap_bytes"],
        w["mcap_flight_s"],
        w["mcap_bytes_per_flight_s"].as_f64().unwrap_or(0.0)
    );
}

fn md_misses(s: &mut String, r: &Value) {
    let d = &r["deadline_misses"];
    if d.is_object() {
        let _ = writeln!(
            s,
            "## Deadline misses\n\n{} in the {} s flight ({} not host stalls).\n",
            d["misses"], d["flight_s"], d["not_host_stall"]
        );
        for x in d["list"].as_array().into_iter().flatten() {
            let _ = writeln!(
                s,
                "- {} tick {}: lateness {} µs, cause {}",
                x["loop"].as_str().unwrap_or(""),
                x["tick"],
                us(&x["lateness_ns"]),
                x["cause"].as_str().unwrap_or("")
            );
        }
        s.push('\n');
    }
}

/// The steps' and the campaigns' compute.
fn md_compute(s: &mut String, r: &Value) {
    let k = &r["compute"];
    if k.is_object() {
        let _ = writeln!(s, "## Compute\n\n| step | ns |\n|---|---:|");
        for x in k["step_ns"].as_array().into_iter().flatten() {
            let _ = writeln!(
                s,
                "| {} | {} |",
                x["node"].as_str().unwrap_or(""),
                num(&x["ns_per_step"], 0)
            );
        }
        let c = &k["campaign"];
        let _ = writeln!(
            s,
            "\nLockstep: {} flights/s on one core ({} ns per flight-tick). A campaign of {} flights took {} s on {} threads; its floor ({}) is {} s: {}× the floor. One f64 division: {} ns. A checksum over every byte of 1.2 MiB: {} µs (a bulk sample checks its header: {} ns).\n",
            num(&k["lockstep"]["flights_per_s_one_core"], 0), num(&k["lockstep"]["ns_per_flight_tick"], 1),
            c["flights"], num(&c["elapsed_s"], 3), c["threads"], c["floor_rule"].as_str().unwrap_or(""), num(&c["floor_s"], 3), num(&c["vs_floor"], 1),
            num(&k["division_ns"], 2), us(&k["checksum_1p2mib_ns"]["every_byte_ns"]), k["checksum_1p2mib_ns"]["header_only_ns"]
        );
        let v = &k["vision_frame"];
        if v.is_object() {
            let ms = |x: &Value| num(&json!(x.as_f64().map(|n| n / 1e6)), 2);
            let _ = writeln!(
                s,
                "Vision, one {}×{} frame on one core (best of {}): rendering the ground {} ms, the depth of eq. 12 {} ms in f32, {} ms in u16.\n",
                v["width"], v["height"], v["frames"], ms(&v["render_ns"]), ms(&v["depth_f32_ns"]), ms(&v["depth_u16_ns"])
            );
        }
        let t = &k["tracked_frame"];
        if t.is_object() {
            let ms = |x: &Value| num(&json!(x.as_f64().map(|n| n / 1e6)), 2);
            let _ = writeln!(
                s,
                "A `tracked` flight of {} s in lockstep ({} frames), per frame: the camera's step (rendering into the frame) {} ms, the tracker's {} ms.\n",
                t["duration_s"], t["frames"], ms(&t["camera_ns_per_frame"]), ms(&t["tracker_ns_per_frame"])
            );
        }
    }
}

/// The ratios against their goals, and why a missed one was missed.
fn md_ratios(s: &mut String, r: &Value) {
    let _ = writeln!(
        s,
        "## Ratios\n\n| ratio | value | goal | met | meaning |\n|---|---:|---:|---|---|"
    );
    for &(name, meaning) in MEANING.iter().chain(&super::paired::MEANING) {
        let x = &r["ratios"][name];
        let _ = writeln!(
            s,
            "| `{name}` | {} | {} {} | {} | {meaning} |",
            num(&x["value"], 2),
            x["goal_is"].as_str().unwrap_or(""),
            x["goal"],
            if x["met"] == true { "yes" } else { "**no**" }
        );
    }
    for g in r["goals"].as_array().into_iter().flatten() {
        let _ = writeln!(
            s,
            "| `{}` | {} | {} {} | {} | |",
            g["name"].as_str().unwrap_or(""),
            num(&g["value"], 0),
            g["goal_is"].as_str().unwrap_or(""),
            g["goal"],
            if g["met"] == true { "yes" } else { "**no**" }
        );
    }
    let mut missed = String::new();
    for &(name, _) in MEANING.iter().chain(&super::paired::MEANING) {
        if let Some(w) = r["ratios"][name]["why"].as_str() {
            let _ = writeln!(missed, "- `{name}`: {w}.");
        }
    }
    for g in r["goals"].as_array().into_iter().flatten() {
        if let Some(w) = g["why"].as_str() {
            let _ = writeln!(missed, "- `{}`: {w}.", g["name"].as_str().unwrap_or(""));
        }
    }
    if !missed.is_empty() {
        let _ = writeln!(
            s,
            "\nWhy each missed goal was missed, from this run:\n\n{missed}"
        );
    }
}
