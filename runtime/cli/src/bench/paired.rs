//! `runtime bench --only paired`: the layer against raw iceoryx2 in
//! alternating rounds (`transport::paired`), each ratio paired by round
//! with its interval, and the gap split into its named parts.
//!
//! In poll rows the cross-core read of the header the sender just wrote is
//! a floor every checking layer pays, so there the layer is compared with
//! `iceoryx2-header`; in event rows with raw iceoryx2.

use super::periodic::median_ci;
use super::transport::{cpus, measure_paired, Mode, PairedCell, Variant, PAYLOADS};
use anyhow::{Context, Result};
use serde_json::{json, Value};
use std::fmt::Write;

/// What the paired ratios mean, for `bench.md`'s table of ratios.
pub const MEANING: [(&str, &str); 2] = [
    ("layer_paired_p50", "the layer over raw iceoryx2 (event rows) or `iceoryx2-header` (poll rows), paired by round, median over rounds, worst cell (`--only paired`)"),
    ("layer_paired_p99", "the same at p99"),
];

/// Rounds measured (after one warm-up round) and samples a variant a round.
pub struct PairedPlan {
    pub rounds: u64,
    pub per_round: u64,
}

/// The cells this machine can measure: every payload × mode with its CPUs.
pub fn cells() -> Vec<(usize, Mode)> {
    (PAYLOADS.iter())
        .flat_map(|&b| Mode::ALL.iter().map(move |&m| (b, m)))
        .filter(|&(_, m)| cpus(m).is_some())
        .collect()
}

/// Measures every cell, `b` showing the progress.
pub fn part(plan: &PairedPlan, b: &indicatif::ProgressBar) -> Result<Value> {
    let mut out = Vec::new();
    for (bytes, mode) in cells() {
        b.set_message(format!("{bytes} B {}", mode.name()));
        let c = measure_paired(bytes, mode, plan.rounds, plan.per_round)
            .with_context(|| format!("paired {bytes} B {}", mode.name()))?;
        out.push(analyse(&c));
        b.inc(1);
    }
    Ok(json!({
        "rounds": plan.rounds,
        "samples_per_variant_per_round": plan.per_round,
        "variants": Variant::ALL.map(Variant::name),
        "method": "one sender and one receiver process hold every variant's ports; each round sends its samples through each variant in turn, the order rotated by one each round, after one warm-up round; a ratio is taken per round between neighbours and reported as the median over rounds with a distribution-free interval (order statistics, coverage given)",
        "cells": out,
    }))
}

/// The median over rounds of `f(round)`, with its interval.
fn over_rounds(rounds: usize, f: impl Fn(usize) -> f64) -> Value {
    let v: Vec<f64> = (0..rounds).map(f).collect();
    let (median, low, high, coverage) = median_ci(&v);
    json!({"median": median, "low": low, "high": high, "coverage": coverage, "per_round": v})
}

fn analyse(c: &PairedCell) -> Value {
    use Variant::*;
    let rounds = c.p50_ns[0].len();
    let q = |x: &[Vec<u64>], v: Variant, r: usize| x[v as usize][r] as f64;
    let base = if c.mode == Mode::PollOtherCpu.name() {
        Header
    } else {
        Raw
    };
    let (p50, p99): (&[Vec<u64>], &[Vec<u64>]) = (&c.p50_ns, &c.p99_ns);
    let ratio50 = |a, b| over_rounds(rounds, |r| q(p50, a, r) / q(p50, b, r).max(1.0));
    let ratio99 = |a, b| over_rounds(rounds, |r| q(p99, a, r) / q(p99, b, r).max(1.0));
    let part = |a, b| over_rounds(rounds, |r| q(p50, a, r) - q(p50, b, r));
    // the layer's own cost beyond the named parts: 0 within its interval
    // means header read, checksum and validation sum to the gap
    let rest = part(Layer, Validate);
    let explained = rest["low"].as_f64() <= Some(0.0) && rest["high"].as_f64() >= Some(0.0);
    let medians = |x: &[Vec<u64>]| -> Value {
        (Variant::ALL.iter())
            .map(|&v| {
                let (m, ..) =
                    median_ci(&x[v as usize].iter().map(|&n| n as f64).collect::<Vec<_>>());
                (v.name().to_string(), json!(m))
            })
            .collect::<serde_json::Map<_, _>>()
            .into()
    };
    json!({
        "payload_bytes": c.payload_bytes,
        "mode": c.mode,
        "base": base.name(),
        "sched_fifo": c.sched_fifo,
        "pattern_verified": c.pattern_errors == 0,
        "p50_ns_median": medians(p50),
        "p99_ns_median": medians(p99),
        "layer_vs_base_p50": ratio50(Layer, base),
        "layer_vs_base_p99": ratio99(Layer, base),
        "layer_vs_raw_p50": ratio50(Layer, Raw),
        "parts_p50_ns": {
            "header_read": part(Header, Raw),
            "checksum": part(Checksum, Header),
            "validation": part(Validate, Checksum),
            "layer_rest": rest,
            "gap": part(Layer, base),
        },
        "parts_explain_gap": explained,
        "p50_ns": c.p50_ns,
        "p99_ns": c.p99_ns,
    })
}

/// The worst cell's paired ratio at `q` ("p50", "p99") against `goal`:
/// met, or explained by the named parts in that cell.
pub fn ratio(r: &Value, q: &str, goal: f64) -> Value {
    let key = format!("layer_vs_base_{q}");
    let worst = (r["paired"]["cells"].as_array().into_iter().flatten())
        .filter_map(|c| Some((c[&key]["median"].as_f64()?, c)))
        .max_by(|a, b| a.0.total_cmp(&b.0));
    let Some((v, c)) = worst else {
        return json!({"value": null, "goal": goal, "goal_is": "at most", "met": false});
    };
    json!({
        "value": v,
        "goal": goal,
        "goal_is": "at most",
        "met": v <= goal,
        "interval": [c[&key]["low"], c[&key]["high"]],
        "coverage": c[&key]["coverage"],
        "worst_at": format!("{} B {} (against {})", c["payload_bytes"], c["mode"].as_str().unwrap_or(""), c["base"].as_str().unwrap_or("")),
        "parts_explain_gap_there": c["parts_explain_gap"],
    })
}

/// `median [low, high]` of an interval, to `digits` decimals.
fn ci(v: &Value, digits: usize) -> String {
    match (v["median"].as_f64(), v["low"].as_f64(), v["high"].as_f64()) {
        (Some(m), Some(l), Some(h)) => format!("{m:.digits$} [{l:.digits$}, {h:.digits$}]"),
        _ => "–".into(),
    }
}

pub fn markdown(s: &mut String, r: &Value) {
    let p = &r["paired"];
    let Some(cells) = p["cells"].as_array() else {
        return;
    };
    let _ = writeln!(
        s,
        "## The layer, paired with raw iceoryx2\n\n{} rounds of {} samples a variant after a warm-up round, the order rotated each round; \
         each figure is the median over rounds of a per-round p50 or p99, [its interval] (coverage {}). \
         Parts are p50 differences [ns]: the header read (`iceoryx2-header` − raw), the checksum, the validation, \
         and the layer's rest (layer − all three); the gap is layer − the row's base.\n\n\
         | payload | mode | base | layer/base p50 | layer/base p99 | header read | checksum | validation | layer's rest | gap | parts explain it |\n\
         |---:|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
        p["rounds"],
        p["samples_per_variant_per_round"],
        cells
            .first()
            .and_then(|c| c["layer_vs_base_p50"]["coverage"].as_f64())
            .map_or("–".into(), |c| format!("{:.1} %", 100.0 * c)),
    );
    for c in cells {
        let parts = &c["parts_p50_ns"];
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            c["payload_bytes"],
            c["mode"].as_str().unwrap_or(""),
            c["base"].as_str().unwrap_or(""),
            ci(&c["layer_vs_base_p50"], 2),
            ci(&c["layer_vs_base_p99"], 2),
            ci(&parts["header_read"], 0),
            ci(&parts["checksum"], 0),
            ci(&parts["validation"], 0),
            ci(&parts["layer_rest"], 0),
            ci(&parts["gap"], 0),
            if c["parts_explain_gap"] == true {
                "yes"
            } else {
                "no"
            },
        );
    }
    let _ = writeln!(s);
}
