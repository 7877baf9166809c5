//! The five services' loops in a real `runtime launch`, traced: each loop's
//! wake-up lateness, the part of it spent queued behind another thread of
//! the flight, the causes of its tails, the control loop end to end and the
//! deadline misses, per CPU layout.

use super::trace::{self, Cause, StealSample, Timeline, Tracer};
use anyhow::{anyhow, Context, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_services::flight::flight_graph;
use hoverguard_services::scenario::Scenario;
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use std::process::Command;

/// A CPU layout: its name, what it means and the scenario overrides.
pub struct Layout {
    pub name: &'static str,
    pub about: &'static str,
    sets: fn() -> Vec<String>,
    /// `runtime launch`'s own arguments beyond the scenario's.
    pub args: &'static [&'static str],
}

impl Layout {
    /// The scenario overrides that make the layout on this machine.
    pub fn sets(&self) -> Vec<String> {
        (self.sets)()
    }
}

fn control_cpu() -> usize {
    hoverguard_runtime::rt::cpu_count() - 1
}

pub const LAYOUTS: [Layout; 6] = [
    Layout {
        name: "plant_off_chain",
        about: "the default: the plant (the vehicle's side) on CPU 0, the 100 Hz chain's other loops on the control CPU",
        sets: Vec::new,
        args: &[],
    },
    Layout {
        name: "one_cpu",
        about: "every loop on the control CPU",
        sets: || vec![format!("timing.cpu_of.plant={}", control_cpu())],
        args: &[],
    },
    Layout {
        name: "tight_phases",
        about: "as the default, with the phases halved (sensors and SLAM 25 µs, detector 50, outer 75, inner 100): half the designed floor; a consumer woken before its input waits for it",
        sets: || {
            [("sensors", 25), ("slam", 25), ("detector", 50), ("outer", 75), ("inner", 100)]
                .iter()
                .map(|(n, us)| format!("timing.phase_us.{n}={us}"))
                .collect()
        },
        args: &[],
    },
    Layout {
        name: "event_triggered",
        about: "as the default, but only the plant wakes on its timer; every other loop wakes on its inputs of the tick (its lateness is then mostly 0: compare end to end)",
        sets: || vec!["timing.trigger=event".to_string()],
        args: &[],
    },
    Layout {
        name: "let",
        about: "as the default, under Logical Execution Time (`timing.semantics = \"let\"`): each node's outputs are the samples of its release plus its LET; end to end pairs truth(k) with thrust(k + the path's LETs)",
        sets: || vec!["timing.semantics=let".to_string()],
        args: &[],
    },
    Layout {
        name: NO_MCAP,
        about: "as the default, without flight.mcap (`--no-mcap`): the default's deadlines without the writer and with it, flown in turns",
        sets: Vec::new,
        args: &["--no-mcap"],
    },
];

/// The spin chain's comparison (`--only spin`): the event chain, the same
/// with spin windows, with them and the inner loop one priority above the
/// sensors (so that the altimeter's wake-up preempts its producer).
pub const SPIN_LAYOUTS: [Layout; 3] = [
    Layout {
        name: "event_triggered",
        about: "every loop but the plant wakes on its inputs' events",
        sets: || vec!["timing.trigger=event".to_string()],
        args: &[],
    },
    Layout {
        name: "event_spin",
        about: "as event_triggered, with spin windows of up to 600 µs, polling at most 2 % of a CPU, on the inputs of the loops whose every input comes from another CPU (sensors on truth, the plant on thrust)",
        sets: || vec!["timing.trigger=event".to_string(), format!("timing.spin_us={SPIN_US}")],
        args: &[],
    },
    Layout {
        name: "event_spin_inner_first",
        about: "as event_spin, with the inner loop at FIFO 81 over the sensors' 80: the altimeter's notification preempts the sensors' rest of release",
        sets: || {
            vec![
                "timing.trigger=event".to_string(),
                format!("timing.spin_us={SPIN_US}"),
                "timing.priority.inner=81".to_string(),
            ]
        },
        args: &[],
    },
];

/// The spin layouts' window bound [µs]: the thrust's arrivals at the plant
/// spread over 400–600 µs (the chain's same-CPU hops); the 2 % budget, not
/// the window, bounds the CPU.
pub const SPIN_US: u64 = 600;

/// The layout that writes no MCAP: the default's pair.
pub const NO_MCAP: &str = "plant_off_chain_no_mcap";

/// Flies one `runtime launch` of `secs` with `sets`, traced when `tracer` is
/// given; returns the summary.
pub fn launch(secs: f64, l: &Layout, out: &Path, rt: bool) -> Result<Value> {
    let exe = std::env::current_exe()?;
    let mut cmd = Command::new(exe);
    cmd.args(["launch", "--json", "--duration", &secs.to_string(), "--out"])
        .arg(out)
        .args(l.args);
    if rt {
        cmd.arg("--rt");
    }
    for s in l.sets() {
        cmd.arg("--set").arg(s);
    }
    let o = cmd.output().context("cannot run runtime launch")?;
    if !o.status.success() {
        return Err(anyhow!(
            "runtime launch failed ({}): {}",
            o.status,
            String::from_utf8_lossy(&o.stderr).trim()
        ));
    }
    serde_json::from_slice(&o.stdout).context("launch --json printed no summary")
}

/// The loops of the scenario: name → (service, period, phase, cpu).
fn loops(sets: &[String]) -> Result<BTreeMap<String, (String, u64, u64, usize)>> {
    let s = Scenario::load("bebop-hover")?.with_sets(sets)?;
    let g = flight_graph();
    let sched = g.schedule(&s);
    let mut m = BTreeMap::new();
    for n in &g.nodes {
        let spec = sched.spec(sched.id(n.name).map_err(|e| anyhow!("{e}"))?);
        let cpu = g.cpu(&s, n);
        m.insert(
            n.name.to_string(),
            (n.service.to_string(), spec.period_ns, spec.phase_ns, cpu),
        );
    }
    Ok(m)
}

/// The one quantile (`hist::quantile`, R-7) of lateness samples [ns],
/// rounded to a ns; 0 for none.
fn q(v: &[u64], p: f64) -> u64 {
    if v.is_empty() {
        return 0;
    }
    let mut s: Vec<f64> = v.iter().map(|&x| x as f64).collect();
    s.sort_by(f64::total_cmp);
    hoverguard_runtime::hist::quantile(&s, p).round() as u64
}

pub struct ChainRun {
    pub layout: &'static str,
    pub summary: Value,
    pub traced: Option<Traced>,
}

/// What the trace of a flight shows.
pub struct Traced {
    pub loops: Vec<Value>,
    pub causes: BTreeMap<Cause, u64>,
    pub tails: u64,
    pub misses: Vec<Value>,
    pub lost_events: bool,
    /// For each tail on an idle CPU: the share of its lateness before the
    /// timer's interrupt ran (the vCPU woken from its halt) and after.
    pub idle_irq_share: Vec<f64>,
}

/// Flies `layout` for `secs`; traces it when tracefs is there.
pub fn fly(
    layout: &Layout,
    secs: f64,
    out: &Path,
    rt: bool,
    trace_it: bool,
    threshold_ns: u64,
) -> Result<ChainRun> {
    let dir = out.join(format!("launch-{}", layout.name));
    let tracer = if trace_it {
        Some(Tracer::start(
            layout.name,
            (secs as u64 * 1024).clamp(8192, 98304),
        )?)
    } else {
        None
    };
    let summary = launch(secs, layout, &dir, rt)?;
    let traced = match tracer {
        Some(t) => {
            let (events, steal, lost) = t.finish()?;
            Some(analyse(
                &summary,
                layout,
                &events,
                &steal,
                lost,
                threshold_ns,
            )?)
        }
        None => None,
    };
    Ok(ChainRun {
        layout: layout.name,
        summary,
        traced,
    })
}

fn analyse(
    summary: &Value,
    layout: &Layout,
    events: &[trace::Event],
    steal: &[StealSample],
    lost: bool,
    threshold_ns: u64,
) -> Result<Traced> {
    let loops = loops(&layout.sets())?;
    let epoch = summary["epoch_ns"].as_u64().unwrap_or(0);
    let base = 10_000_000u64;
    let pids: HashSet<u32> = summary["timing"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|t| t["pid"].as_u64().map(|p| p as u32))
        .collect();
    let tl = Timeline::build(events, &|_, tgid| tgid.is_some_and(|t| pids.contains(&t)));
    let ours = |pid: u32| tl.tgid(pid).is_some_and(|t| pids.contains(&t));
    let mut by_loop: BTreeMap<&str, Vec<&trace::Wake>> = BTreeMap::new();
    for w in &tl.wakes {
        let Some((name, (_, _, phase, _))) = loops.get_key_value(&w.comm) else {
            continue;
        };
        // a periodic release sits on the base grid plus the loop's phase
        // (a listener's time-out does not)
        if w.expires_ns >= epoch + phase && (w.expires_ns - epoch - phase).is_multiple_of(base) {
            by_loop.entry(name).or_default().push(w);
        }
    }
    // wake-ups by another thread: an input's notification (the event
    // trigger's, or a wait under `wait`), from sched_waking to running
    let mut by_input: BTreeMap<&str, Vec<&trace::InputWake>> = BTreeMap::new();
    for w in &tl.input_wakes {
        if let Some(name) = loops.get_key_value(&w.comm).map(|x| x.0) {
            if ours(w.pid) {
                by_input.entry(name).or_default().push(w);
            }
        }
    }
    let mut causes: BTreeMap<Cause, u64> = BTreeMap::new();
    let mut idle_irq_share = Vec::new();
    let mut tails = 0;
    let mut rows = Vec::new();
    for (name, (service, period, phase, cpu)) in &loops {
        let ws = by_loop.get(name.as_str()).cloned().unwrap_or_default();
        let late: Vec<u64> = ws.iter().map(|w| w.lateness_ns()).collect();
        let (mut queued, mut total) = (0u64, 0u64);
        let mut mine: BTreeMap<Cause, u64> = BTreeMap::new();
        for w in &ws {
            let (c, flight) =
                trace::attribute(&tl, steal, w.cpu, w.expires_ns, w.running_ns, w.pid, &ours);
            queued += flight;
            total += w.lateness_ns();
            if w.lateness_ns() > threshold_ns {
                if c == Cause::IdleExit {
                    if let Some(x) = w.expired_ns {
                        idle_irq_share
                            .push(x.saturating_sub(w.expires_ns) as f64 / w.lateness_ns() as f64);
                    }
                }
                *mine.entry(c).or_default() += 1;
                *causes.entry(c).or_default() += 1;
                tails += 1;
            }
        }
        let iw = by_input.get(name.as_str()).cloned().unwrap_or_default();
        let input_wakes = input_wakes(&tl, steal, &iw, &ours);
        rows.push(json!({
            "loop": name,
            "input_wakes": input_wakes,
            "service": service,
            "cpu": cpu,
            "period_ns": period,
            "phase_ns": phase,
            "traced_wakes": ws.len(),
            "trace_p50_ns": q(&late, 0.5),
            "trace_p99_ns": q(&late, 0.99),
            "trace_max_ns": late.iter().max().copied().unwrap_or(0),
            "queued_share": if total > 0 { queued as f64 / total as f64 } else { 0.0 },
            "tails": mine.values().sum::<u64>(),
            "tail_causes": mine.iter().map(|(c, n)| (c.name().to_string(), json!(n))).collect::<serde_json::Map<_, _>>(),
        }));
    }
    let misses = misses(summary, &loops, &by_loop, &tl, steal, &ours);
    Ok(Traced {
        loops: rows,
        causes,
        tails,
        misses,
        lost_events: lost,
        idle_irq_share,
    })
}

/// The wake-ups of one loop by its inputs: their latency, the share spent
/// queued and behind the waker, their causes and who woke it.
fn input_wakes(
    tl: &Timeline,
    steal: &[StealSample],
    iw: &[&trace::InputWake],
    ours: &dyn Fn(u32) -> bool,
) -> Value {
    let lat: Vec<u64> = iw.iter().map(|w| w.latency_ns()).collect();
    let (mut iq, mut itotal, mut by_waker) = (0u64, 0u64, 0u64);
    let mut icauses: BTreeMap<Cause, u64> = BTreeMap::new();
    let mut wakers: BTreeMap<String, u64> = BTreeMap::new();
    let mut idle_by: BTreeMap<String, u64> = BTreeMap::new();
    for w in iw {
        let (c, flight) = trace::attribute(tl, steal, w.cpu, w.woken_ns, w.running_ns, w.pid, ours);
        iq += flight;
        itotal += w.latency_ns();
        // a producer on the same CPU at the same priority runs on after
        // its notification: the consumer waits for it to block
        if w.waker != 0 {
            by_waker += tl.ran(w.cpu, w.woken_ns, w.running_ns, w.waker);
        }
        *icauses.entry(c).or_default() += 1;
        let who = match w.waker {
            0 => "an interrupt".to_string(),
            p => tl.comm(p).unwrap_or("unknown").to_string(),
        };
        if c == Cause::IdleExit {
            *idle_by.entry(who.clone()).or_default() += 1;
        }
        *wakers.entry(who).or_default() += 1;
    }
    json!({
        "count": iw.len(),
        "p50_ns": q(&lat, 0.5),
        "p99_ns": q(&lat, 0.99),
        "max_ns": lat.iter().max().copied().unwrap_or(0),
        "queued_share": if itotal > 0 { iq as f64 / itotal as f64 } else { 0.0 },
        "waker_share": if itotal > 0 { by_waker as f64 / itotal as f64 } else { 0.0 },
        "causes": icauses.iter().map(|(c, n)| (c.name().to_string(), json!(n))).collect::<serde_json::Map<_, _>>(),
        "wakers": wakers,
        "idle_exits_by_waker": idle_by,
    })
}

/// Each deadline miss: the wake of its tick, and what its CPU did then.
fn misses(
    summary: &Value,
    loops: &BTreeMap<String, (String, u64, u64, usize)>,
    by_loop: &BTreeMap<&str, Vec<&trace::Wake>>,
    tl: &Timeline,
    steal: &[StealSample],
    ours: &dyn Fn(u32) -> bool,
) -> Vec<Value> {
    let epoch = summary["epoch_ns"].as_u64().unwrap_or(0);
    let base = 10_000_000u64;
    let mut misses = Vec::new();
    for t in summary["timing"].as_array().into_iter().flatten() {
        for l in t["loops"].as_array().into_iter().flatten() {
            let name = l["name"].as_str().unwrap_or("");
            let Some((_, _, phase, cpu)) = loops.get(name) else {
                continue;
            };
            for tick in l["miss_ticks"].as_array().into_iter().flatten() {
                let tick = tick.as_u64().unwrap_or(0);
                let e = epoch + tick * base + phase;
                let w = by_loop
                    .get(name)
                    .and_then(|v| v.iter().find(|w| w.expires_ns == e));
                let me = w.map_or(0, |w| w.pid);
                let (cause, _) = trace::attribute(tl, steal, *cpu, e, e + base - phase, me, ours);
                misses.push(json!({
                    "loop": name,
                    "tick": tick,
                    "lateness_ns": w.map(|w| w.lateness_ns()),
                    "cause": cause.name(),
                }));
            }
        }
    }
    misses
}

/// The check of the rule: a thread of ours that overruns 15 ms on the
/// control CPU must be the cause of the wake-ups it delays.
pub fn overrun_check(cpu: usize) -> Result<Value> {
    const OVERRUN_NS: u64 = 15_000_000;
    let tracer = Tracer::start("check", 8192)?;
    let t0 = monotonic_ns() + 20_000_000;
    let victim = std::thread::Builder::new()
        .name("bench-victim".into())
        .spawn(move || {
            let _ = hoverguard_runtime::rt::set_fifo(80);
            let _ = hoverguard_runtime::rt::pin(cpu);
            for k in 1..=60u64 {
                hoverguard_runtime::clock::sleep_until(t0 + k * 10_000_000);
            }
            hoverguard_runtime::rt::set_other();
        })?;
    let hog = std::thread::Builder::new()
        .name("bench-overrun".into())
        .spawn(move || {
            let _ = hoverguard_runtime::rt::set_fifo(81);
            let _ = hoverguard_runtime::rt::pin(cpu);
            hoverguard_runtime::clock::sleep_until(t0 + 305_000_000);
            let end = monotonic_ns() + OVERRUN_NS;
            while monotonic_ns() < end {
                std::hint::spin_loop();
            }
            hoverguard_runtime::rt::set_other();
        })?;
    let _ = victim.join();
    let _ = hog.join();
    let (events, steal, _) = tracer.finish()?;
    let me = std::process::id();
    let tl = Timeline::build(&events, &|_, tgid| tgid == Some(me));
    let ours = |pid: u32| tl.tgid(pid) == Some(me);
    let mut delayed = Vec::new();
    for w in tl.wakes.iter().filter(|w| w.comm == "bench-victim") {
        if w.lateness_ns() > 1_000_000 {
            let (c, _) =
                trace::attribute(&tl, &steal, w.cpu, w.expires_ns, w.running_ns, w.pid, &ours);
            // the evidence: who had the CPU while the victim waited
            let ran = tl.busiest(w.cpu, w.expires_ns, w.running_ns, 4);
            delayed.push((w.lateness_ns(), c, ran));
        }
    }
    let met = !delayed.is_empty() && delayed.iter().all(|d| d.1 == Cause::FlightThread);
    Ok(json!({
        "rule": "a wake-up late by more than 1 ms while a thread of ours spins 15 ms on its CPU",
        "overrun_ms": OVERRUN_NS / 1_000_000,
        "delayed_wakes": delayed.iter().map(|d| json!({"lateness_ns": d.0, "cause": d.1.name(), "ran": d.2})).collect::<Vec<_>>(),
        "classified_as_ours": met,
    }))
}

/// End to end and its hops, from a flight's summary.
pub fn end_to_end(summary: &Value, sets: &[String]) -> Result<Value> {
    let loops = loops(sets)?;
    let mut e2e = Value::Null;
    let mut hops = Vec::new();
    for t in summary["timing"].as_array().into_iter().flatten() {
        if let Some(e) = t.get("end_to_end") {
            e2e = e.clone();
        }
        for s in t["streams"].as_array().into_iter().flatten() {
            // a transport time exists only for samples that woke a sleeping consumer
            let woke = s["transport"]["count"].as_u64().unwrap_or(0) > 0;
            let tr = |k: &str| {
                if woke {
                    s["transport"][k].clone()
                } else {
                    Value::Null
                }
            };
            hops.push(json!({
                "stream": s["stream"],
                "consumer": s["consumer"],
                "woke_consumer": s["transport"]["count"],
                "transport_p50_ns": tr("p50_ns"),
                "transport_p99_ns": tr("p99_ns"),
                "wait_p50_ns": s["wait"]["p50_ns"],
                "wait_p99_ns": s["wait"]["p99_ns"],
            }));
        }
    }
    // truth(k) leaves the plant at its phase; thrust(k) leaves the inner
    // loop at its phase: that offset is the time-triggered chain's floor
    let phase = |n: &str| loops.get(n).map_or(0, |l| l.2);
    let floor = phase("inner").saturating_sub(phase("plant"));
    Ok(json!({
        "p50_ns": e2e["p50_ns"],
        "p99_ns": e2e["p99_ns"],
        "p999_ns": e2e["p999_ns"],
        "max_ns": e2e["max_ns"],
        "samples": e2e["count"],
        "floor_ns": floor,
        "floor_rule": "the designed phase of the inner loop after the plant's: truth(k) is read at the inner loop's release, thrust(k) sent at its end",
        "hops": hops,
    }))
}
