//! `runtime bench --only spin`: the event-triggered chain against the same
//! chain with spin windows (`timing.spin_us`), flown in turns round by
//! round so that they meet the same minutes, traced where tracefs is.
//!
//! Per layout: end to end (truth(k) published → thrust(k) at the plant)
//! from every round's histogram merged, p99.9 from over 10 000 ticks in
//! the full plan; the same split by tick (the outer loop's 15 Hz ticks,
//! where the inner loop waits for the cascade's `v_ref`, and the others),
//! from the keeper's spool; and per cross-CPU hop how its waits were woken,
//! how many of those wake-ups were a halted vCPU's exit from idle (the
//! trace), and the CPU the polling cost.

use super::chain::{self, ChainRun, Layout, SPIN_LAYOUTS};
use anyhow::{Context, Result};
use hoverguard_runtime::hist::LatencyHist;
use serde_json::{json, Value};
use std::collections::BTreeSet;
use std::fmt::Write;
use std::path::Path;

/// Rounds of every layout and each flight's length.
pub struct SpinPlan {
    pub rounds: usize,
    pub secs: f64,
}

/// The hops that may spin: (stream, consuming loop, producing loop).
const HOPS: [(&str, &str, &str); 2] = [("truth", "sensors", "plant"), ("thrust", "plant", "inner")];

/// What one flight of one layout gave.
struct Flight {
    e2e: LatencyHist,
    p99_ns: f64,
    /// Each cascade stream's publish(k) − truth(k) [ns], by tick: the outer
    /// loop's, the rest (the last, thrust, is end to end at its publish).
    stages: Vec<(Vec<f64>, Vec<f64>)>,
    hops: Vec<Value>,
    misses: u64,
}

/// Flies every layout `plan.rounds` times, in turns.
pub fn part(plan: &SpinPlan, out: &Path, b: &indicatif::ProgressBar) -> Result<Value> {
    let tracing = super::trace::unavailable();
    let rt = hoverguard_runtime::rt::probe(None, super::periodic::FIFO)
        .refused
        .is_empty();
    let dir = out.join("spin");
    let n = SPIN_LAYOUTS.len();
    let mut flights: Vec<Vec<Flight>> = (0..n).map(|_| Vec::new()).collect();
    for round in 0..plan.rounds {
        for j in 0..n {
            let i = (j + round) % n;
            let l = &SPIN_LAYOUTS[i];
            b.set_message(format!("{} round {}", l.name, round + 1));
            let run = chain::fly(l, plan.secs, &dir, rt, tracing.is_none(), 100_000)?;
            flights[i].push(flight(&run, &dir.join(format!("launch-{}", l.name)))?);
            b.inc(1);
        }
    }
    let rows: Vec<Value> = SPIN_LAYOUTS
        .iter()
        .zip(&flights)
        .map(|(l, f)| layout_row(l, f, plan))
        .collect();
    // each round's p99 over the event chain's of the same round
    let paired = |i: usize| -> Vec<f64> {
        (flights[i].iter().zip(&flights[0]))
            .map(|(a, e)| a.p99_ns / e.p99_ns)
            .collect()
    };
    let ratio = |i: usize, q: &str| {
        rows[i]["end_to_end"][q].as_f64().unwrap_or(f64::NAN)
            / rows[0]["end_to_end"][q].as_f64().unwrap_or(f64::NAN)
    };
    let ratios: Vec<Value> = (1..n)
        .map(|i| {
            let p = paired(i);
            let (med, lo, hi, cov) = super::periodic::median_ci(&p);
            json!({
                "layout": SPIN_LAYOUTS[i].name,
                "p99_ratio": ratio(i, "p99_ns"),
                "p999_ratio": ratio(i, "p999_ns"),
                "p50_ratio": ratio(i, "p50_ns"),
                "rounds_p99_ratio": p,
                "rounds_p99_ratio_median": med,
                "rounds_p99_ratio_ci": [lo, hi, cov],
            })
        })
        .collect();
    Ok(json!({
        "rule": "end to end: truth(k) published → thrust(k) received by the plant, every round's histogram merged; by tick: truth(k) → thrust(k) publish from the keeper's spool; a spun hop's wake-ups: every wait but those whose sample came while the queue was polled",
        "rounds": plan.rounds,
        "flight_s": plan.secs,
        "realtime": rt,
        "traced": tracing.is_none(),
        "untraced_why": tracing,
        "spin_us": chain::SPIN_US,
        "layouts": rows,
        "ratios": ratios,
        "not_spun": [{"loop": "inner", "why": "its altimeter comes from the sensors, on its own CPU: a FIFO spinner would hold that producer off"}],
    }))
}

/// One flight's figures, read from its summary, its timing folder and spool.
fn flight(run: &ChainRun, dir: &Path) -> Result<Flight> {
    let mut e2e = LatencyHist::new();
    for f in std::fs::read_dir(dir.join("timing"))
        .with_context(|| format!("{}: no timing folder", dir.display()))?
    {
        let p = f?.path();
        if p.to_string_lossy().ends_with(".end_to_end.counts") {
            let text = std::fs::read_to_string(&p)?;
            e2e.add_counts(&text)
                .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
        }
    }
    let stages = by_tick(&dir.join("spool"))?;
    let streams: Vec<&Value> = (run.summary["timing"].as_array().into_iter().flatten())
        .flat_map(|t| t["streams"].as_array().into_iter().flatten())
        .collect();
    let mut hops = Vec::new();
    for (stream, consumer, producer) in HOPS {
        let st = streams.iter().find(|x| {
            x["stream"] == stream
                && (x["consumer"].as_str()).is_some_and(|c| c.ends_with(&format!(".{consumer}")))
        });
        let wakes = (run.traced.as_ref())
            .and_then(|t| t.loops.iter().find(|x| x["loop"] == consumer))
            .map(|x| x["input_wakes"].clone());
        hops.push(json!({
            "stream": stream,
            "consumer": consumer,
            "waits": st.map(|x| x["wait"]["count"].clone()),
            "transport_p50_ns": st.map(|x| x["transport"]["p50_ns"].clone()),
            "transport_p99_ns": st.map(|x| x["transport"]["p99_ns"].clone()),
            "spin": st.and_then(|x| x.get("spin").cloned()),
            // the wake-ups by the producer's thread: the hop's own
            "input_wakes": wakes.as_ref().map(|w| w["wakers"][producer].as_u64().unwrap_or(0)),
            "idle_exits": wakes.as_ref().map(|w| w["idle_exits_by_waker"][producer].as_u64().unwrap_or(0)),
        }));
    }
    let misses = (run.summary["timing"].as_array().into_iter().flatten())
        .flat_map(|t| t["loops"].as_array().into_iter().flatten())
        .filter_map(|x| x["deadline_misses"].as_u64())
        .sum();
    Ok(Flight {
        p99_ns: e2e.quantile_ns(0.99) as f64,
        e2e,
        stages,
        hops,
        misses,
    })
}

/// (tick, publish_ns) of every sample a stream's spool holds.
fn spooled(path: &Path, record: usize) -> Result<Vec<(u64, u64)>> {
    let b = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let u = |c: &[u8]| u64::from_le_bytes(c.try_into().expect("8 bytes"));
    Ok(b.chunks_exact(record)
        .map(|c| (u(&c[0..8]), u(&c[8..16])))
        .collect())
}

/// The streams of the cascade, in its order, with their sample sizes.
fn cascade() -> [(&'static str, usize); 5] {
    use hoverguard_schemas::*;
    [
        ("altimeter", size_of::<AltimeterSample>()),
        ("pose", size_of::<VisionPose>()),
        ("fault_status", size_of::<FaultStatusSample>()),
        ("v_ref", size_of::<VelocityReference>()),
        ("thrust", size_of::<ThrustCommand>()),
    ]
}

/// Publish(k) − truth(k) publish [ns] of each cascade stream (the last is
/// thrust: end to end at its publish), on the outer loop's ticks (those
/// with a `v_ref` sample) and on the others.
fn by_tick(spool: &Path) -> Result<Vec<(Vec<f64>, Vec<f64>)>> {
    use hoverguard_schemas::{PlantTruth, VelocityReference};
    let truth: std::collections::BTreeMap<u64, u64> =
        spooled(&spool.join("truth.bin"), size_of::<PlantTruth>())?
            .into_iter()
            .collect();
    let outer: BTreeSet<u64> = spooled(&spool.join("v_ref.bin"), size_of::<VelocityReference>())?
        .into_iter()
        .map(|x| x.0)
        .collect();
    let mut stages = Vec::new();
    for (stream, size) in cascade() {
        let (mut o, mut r) = (Vec::new(), Vec::new());
        for (k, p) in spooled(&spool.join(format!("{stream}.bin")), size)? {
            if let Some(&t) = truth.get(&k) {
                let d = p as f64 - t as f64;
                if outer.contains(&k) { &mut o } else { &mut r }.push(d);
            }
        }
        stages.push((o, r));
    }
    Ok(stages)
}

fn q(v: &[f64], p: f64) -> Value {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    json!(hoverguard_runtime::hist::quantile(&s, p).round())
}

/// A layout's rounds summed: end to end merged, by tick, per hop.
fn layout_row(l: &Layout, fs: &[Flight], plan: &SpinPlan) -> Value {
    let mut e2e = LatencyHist::new();
    let n = cascade().len();
    let (mut outer, mut other) = (vec![Vec::new(); n], vec![Vec::new(); n]);
    for f in fs {
        e2e.add(&f.e2e);
        for (i, (o, r)) in f.stages.iter().enumerate() {
            outer[i].extend(o);
            other[i].extend(r);
        }
    }
    // the cascade's timeline: each stream's publish after truth(k)
    let stages: Vec<Value> = (cascade().iter().enumerate())
        .map(|(i, (stream, _))| {
            json!({"stream": stream,
                "outer_ticks": {"count": outer[i].len(), "p50_ns": q(&outer[i], 0.5), "p99_ns": q(&outer[i], 0.99)},
                "other_ticks": {"count": other[i].len(), "p50_ns": q(&other[i], 0.5), "p99_ns": q(&other[i], 0.99)}})
        })
        .collect();
    let (outer, other) = (&outer[n - 1], &other[n - 1]);
    let s = e2e.summary();
    let hops: Vec<Value> = (0..HOPS.len()).map(|h| hop_sum(fs, h, plan)).collect();
    json!({
        "layout": l.name,
        "about": l.about,
        "sets": l.sets(),
        "end_to_end": {"count": s.count, "p50_ns": s.p50_ns, "p99_ns": s.p99_ns, "p999_ns": s.p999_ns, "max_ns": s.max_ns},
        "rounds_p99_ns": fs.iter().map(|f| f.p99_ns).collect::<Vec<_>>(),
        "by_tick": {
            "outer_ticks": {"count": outer.len(), "p50_ns": q(outer, 0.5), "p99_ns": q(outer, 0.99)},
            "other_ticks": {"count": other.len(), "p50_ns": q(other, 0.5), "p99_ns": q(other, 0.99)},
            "stages": stages,
        },
        "hops": hops,
        "deadline_misses": fs.iter().map(|f| f.misses).sum::<u64>(),
    })
}

/// One hop over a layout's rounds: its waits, their wake-ups, the idle
/// exits among them and the CPU spent polling.
fn hop_sum(fs: &[Flight], h: usize, plan: &SpinPlan) -> Value {
    let get = |f: &Flight, k: &str| f.hops[h][k].as_u64().unwrap_or(0);
    let sum = |k: &str| fs.iter().map(|f| get(f, k)).sum::<u64>();
    let spin = |k: &str| {
        (fs.iter())
            .map(|f| f.hops[h]["spin"][k].as_u64().unwrap_or(0))
            .sum::<u64>()
    };
    let spun = fs.iter().any(|f| f.hops[h]["spin"].is_object());
    let traced = fs.iter().all(|f| !f.hops[h]["input_wakes"].is_null());
    let waits = if spun {
        spin("waits")
    } else {
        sum("input_wakes")
    };
    // a spun wait's wake-ups: the event's (traced as input wakes) and the
    // sleeps to the window that ended after the sample came (each counted
    // as an idle exit: the bound from above)
    let idle = sum("idle_exits") + if spun { spin("at_start") } else { 0 };
    let share = |x: u64| (waits > 0).then(|| x as f64 / waits as f64);
    let mut v = json!({
        "stream": HOPS[h].0,
        "consumer": HOPS[h].1,
        "spun": spun,
        "waits": waits,
        "transport_p50_ns_median": med(fs.iter().filter_map(|f| f.hops[h]["transport_p50_ns"].as_f64())),
        "idle_exits": traced.then_some(idle),
        "idle_exit_share": if traced { json!(share(idle)) } else { Value::Null },
    });
    if spun {
        let secs = plan.secs * fs.len() as f64;
        v["spin"] = json!({
            "hits": spin("hits"), "at_start": spin("at_start"), "early": spin("early"),
            "fallback": spin("fallback"), "learning": spin("learning"), "over_budget": spin("over_budget"),
            "woken_share": share(spin("waits") - spin("hits")),
            // once a window is learnt: every wake-up on a sample's path,
            // idle exit or not (so a bound from above, without the trace)
            "woken_once_learnt_share": (spin("waits") > spin("learning")).then(|| {
                (spin("waits") - spin("hits") - spin("learning")) as f64
                    / (spin("waits") - spin("learning")) as f64
            }),
            "cpu_share": spin("spun_ns") as f64 / (secs * 1e9),
        });
    }
    v
}

fn med(v: impl Iterator<Item = f64>) -> Value {
    let v: Vec<f64> = v.collect();
    if v.is_empty() {
        Value::Null
    } else {
        json!(hoverguard_runtime::hist::median(&v))
    }
}

/// The part's section of `bench.md`.
pub fn markdown(s: &mut String, r: &Value) {
    let Some(sp) = r.get("spin") else { return };
    let us = |v: &Value| {
        v.as_f64()
            .map_or("—".into(), |x| format!("{:.0} µs", x / 1000.0))
    };
    let pc = |v: &Value| {
        v.as_f64()
            .map_or("—".into(), |x| format!("{:.1} %", x * 100.0))
    };
    let _ = writeln!(s, "\n## The spin chain (`--only spin`)\n");
    let _ = writeln!(s, "{} rounds of {} s flights of each layout in turns; traced: {}. Idle exits: the trace's, by the hop's producer, plus the waits whose sample came during the sleep to the window; woken once learnt: every wake-up on a sample's path once its window was known (a bound from above).\n", sp["rounds"], sp["flight_s"], sp["traced"]);
    let _ = writeln!(s, "| layout | ticks | end to end p50 | p99 | p99.9 | max | outer ticks p50, p99 | other ticks p50, p99 | misses |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for l in sp["layouts"].as_array().into_iter().flatten() {
        let e = &l["end_to_end"];
        let (o, t) = (&l["by_tick"]["outer_ticks"], &l["by_tick"]["other_ticks"]);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {}, {} | {}, {} | {} |",
            l["layout"].as_str().unwrap_or(""),
            e["count"],
            us(&e["p50_ns"]),
            us(&e["p99_ns"]),
            us(&e["p999_ns"]),
            us(&e["max_ns"]),
            us(&o["p50_ns"]),
            us(&o["p99_ns"]),
            us(&t["p50_ns"]),
            us(&t["p99_ns"]),
            l["deadline_misses"]
        );
    }
    let _ = writeln!(s, "\nThe cascade on the outer loop's ticks: each stream published after truth(k), p50 (p99).\n");
    let _ = writeln!(s, "| layout | altimeter | pose | fault_status | v_ref | thrust |\n|---|---:|---:|---:|---:|---:|");
    for l in sp["layouts"].as_array().into_iter().flatten() {
        let st: Vec<String> = (l["by_tick"]["stages"].as_array().into_iter().flatten())
            .map(|x| {
                format!(
                    "{} ({})",
                    us(&x["outer_ticks"]["p50_ns"]),
                    us(&x["outer_ticks"]["p99_ns"])
                )
            })
            .collect();
        let _ = writeln!(
            s,
            "| {} | {} |",
            l["layout"].as_str().unwrap_or(""),
            st.join(" | ")
        );
    }
    let _ = writeln!(s, "\n| against event_triggered | p50 | p99 | p99.9 | p99 by round (median, range) |\n|---|---:|---:|---:|---:|");
    for x in sp["ratios"].as_array().into_iter().flatten() {
        let v: Vec<f64> = x["rounds_p99_ratio"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(Value::as_f64)
            .collect();
        let (lo, hi) = v
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| {
                (a.min(y), b.max(y))
            });
        let f = |k: &str| x[k].as_f64().map_or("—".into(), |y| format!("{y:.2}"));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} ({lo:.2}–{hi:.2}) |",
            x["layout"].as_str().unwrap_or(""),
            f("p50_ratio"),
            f("p99_ratio"),
            f("p999_ratio"),
            f("rounds_p99_ratio_median")
        );
    }
    let _ = writeln!(s, "\n| layout | hop | waits | transport p50 | idle exits | woken once learnt | polled hits | CPU polling |\n|---|---|---:|---:|---:|---:|---:|---:|");
    for l in sp["layouts"].as_array().into_iter().flatten() {
        for h in l["hops"].as_array().into_iter().flatten() {
            let hits = h["spin"]["hits"]
                .as_f64()
                .zip(h["waits"].as_f64().filter(|&w| w > 0.0))
                .map(|(a, w)| a / w);
            let _ = writeln!(
                s,
                "| {} | {} → {} | {} | {} | {} | {} | {} | {} |",
                l["layout"].as_str().unwrap_or(""),
                h["stream"].as_str().unwrap_or(""),
                h["consumer"].as_str().unwrap_or(""),
                h["waits"],
                us(&h["transport_p50_ns_median"]),
                pc(&h["idle_exit_share"]),
                pc(&h["spin"]["woken_once_learnt_share"]),
                hits.map_or("—".into(), |x| format!("{:.1} %", x * 100.0)),
                pc(&h["spin"]["cpu_share"])
            );
        }
    }
}
