//! `runtime bench [--quick] [--out DIR]`: the latency benchmarks, all in one
//! run on this machine, each figure beside what it is compared with.
//!
//! 1. transport: one-way latency between two processes, raw iceoryx2 and
//!    hoverguard's layer against a Unix socket, UDP and a crossbeam channel;
//! 2. periodic: a lone hoverguard loop against cyclictest, interleaved;
//! 3. chain: the five services in a real launch, traced, per CPU layout;
//!    each tail's cause, the loop end to end, the deadline misses;
//! 4. compute: each step's cost, lockstep throughput, a campaign against
//!    its floor;
//! 5. paired (full runs, or `--only paired`): the layer against raw
//!    iceoryx2 in alternating rounds, each ratio with its interval.
//!
//! It writes bench.json, bench.md, the .hgrm files and a figure, and asserts
//! nothing: it reports.

mod chain;
mod compute;
mod paired;
mod periodic;
mod report;
mod spin;
pub(crate) mod trace;
pub mod transport;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rustix::mm::{mlockall, MlockAllFlags};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Part {
    Transport,
    Periodic,
    Chain,
    Compute,
    /// The layer against raw iceoryx2 in alternating rounds: in full runs,
    /// else only when named.
    Paired,
    /// The event chain against the spin chain, in turns: in full runs,
    /// else only when named.
    Spin,
}

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// Under 3 minutes: 15 000 samples a transport row (3000 for a socket's
    /// of 300 KiB or more), 3 periodic rounds, 6 s flights. Without it, the
    /// full run: 100 000 samples, 10 rounds, a 60 s flight, the paired layer
    /// and the spin chain (about 26 minutes).
    #[arg(long)]
    pub quick: bool,
    /// Test only: a few hundred samples, one short round.
    #[arg(long, hide = true)]
    pub tiny: bool,
    /// Output folder: bench.json, bench.md, transport/*.hgrm, figures.
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// Run only these parts (repeatable).
    #[arg(long, value_enum)]
    pub only: Vec<Part>,
    /// Measure only these transports (repeatable; default: all).
    #[arg(long, value_enum)]
    pub transport: Vec<transport::Kind>,
    /// Print bench.json on stdout.
    #[arg(long)]
    pub json: bool,
    /// Measure nothing: draw the latency-vs-payload figure of a saved
    /// bench.json into --out.
    #[arg(long, value_name = "BENCH_JSON")]
    pub plot_from: Option<PathBuf>,
}

/// How much of everything a mode measures.
struct Plan {
    mode: &'static str,
    /// Samples a transport row, and a socket's row of 300 KiB or more.
    samples: (u64, u64),
    warmup: u64,
    rounds: usize,
    /// Seconds of each periodic rate per round: 1 kHz, 100 Hz, 15 Hz.
    periodic_s: [f64; 3],
    /// The default layout's long flight (0: its first round serves).
    chain_s: f64,
    /// Rounds of every layout, one after the other, and their length.
    layout_rounds: usize,
    layout_s: f64,
    campaign_seeds: u64,
    step_flights: u64,
    paired: paired::PairedPlan,
    spin: spin::SpinPlan,
}

impl Plan {
    fn of(a: &BenchArgs) -> Self {
        if a.tiny {
            Plan {
                mode: "tiny",
                samples: (400, 400),
                warmup: 100,
                rounds: 1,
                periodic_s: [0.2, 0.3, 0.5],
                chain_s: 0.0,
                layout_rounds: 1,
                layout_s: 1.5,
                campaign_seeds: 20,
                step_flights: 3,
                paired: paired::PairedPlan {
                    rounds: 10,
                    per_round: 20,
                },
                spin: spin::SpinPlan {
                    rounds: 1,
                    secs: 1.5,
                },
            }
        } else if a.quick {
            Plan {
                mode: "quick",
                samples: (15_000, 3000),
                warmup: 1000,
                rounds: 3,
                periodic_s: [2.0, 2.5, 2.0],
                chain_s: 0.0,
                layout_rounds: 1,
                layout_s: 6.0,
                campaign_seeds: 300,
                step_flights: 30,
                paired: paired::PairedPlan {
                    rounds: 10,
                    per_round: 1000,
                },
                // 10 400 ticks a layout: p99.9 from over 10 000
                spin: spin::SpinPlan {
                    rounds: 4,
                    secs: 26.0,
                },
            }
        } else {
            Plan {
                mode: "full",
                samples: (100_000, 100_000),
                warmup: 2000,
                rounds: 10,
                periodic_s: [4.0, 8.0, 10.0],
                chain_s: 60.0,
                layout_rounds: 3,
                layout_s: 15.0,
                campaign_seeds: 1000,
                step_flights: 200,
                paired: paired::PairedPlan {
                    rounds: 12,
                    per_round: 2000,
                },
                spin: spin::SpinPlan {
                    rounds: 4,
                    secs: 26.0,
                },
            }
        }
    }
}

const RATES: [(f64, u64); 3] = [(1000.0, 1_000_000), (100.0, 10_000_000), (15.0, 66_666_667)];

fn read(p: &str) -> String {
    std::fs::read_to_string(p)
        .unwrap_or_default()
        .trim()
        .to_string()
}

/// The machine's facts, read from /proc and /sys.
fn machine(cyclictest: &Option<String>) -> Value {
    let cpuinfo = read("/proc/cpuinfo");
    let model = cpuinfo
        .lines()
        .find_map(|l| {
            l.strip_prefix("model name")
                .map(|r| r.trim_start_matches([' ', '\t', ':']).to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let cores = cpuinfo
        .lines()
        .filter(|l| l.starts_with("processor"))
        .count();
    let version = read("/proc/sys/kernel/version");
    let preempt_rt = read("/sys/kernel/realtime") == "1" || version.contains("PREEMPT_RT");
    let cpu = hoverguard_runtime::rt::cpu_count() - 1;
    let rt = hoverguard_runtime::rt::probe(Some(cpu), periodic::FIFO);
    let commit = std::process::Command::new("git")
        .args([
            "-C",
            env!("CARGO_MANIFEST_DIR"),
            "describe",
            "--always",
            "--dirty",
        ])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    json!({
        "cpu_model": model,
        "cores": cores,
        "kernel": read("/proc/sys/kernel/osrelease"),
        "kernel_version": version,
        "preempt_rt": preempt_rt,
        "realtime": {
            "sched_fifo": rt.sched_fifo,
            "mlockall": rt.mlockall,
            "pinned_cpu": rt.cpu,
            "cpu_dma_latency_zero": rt.cpu_dma_latency_zero,
            "refused": rt.refused.iter().map(|r| r.to_string()).collect::<Vec<_>>(),
            "sched_rt_runtime_us": read("/proc/sys/kernel/sched_rt_runtime_us"),
            "control_cpu": cpu,
        },
        "cyclictest": cyclictest.clone().unwrap_or_else(|| "not installed".into()),
        "commit": commit,
    })
}

fn bar(show: bool, len: u64, prefix: &'static str) -> ProgressBar {
    let b = if show {
        ProgressBar::new(len)
    } else {
        ProgressBar::hidden()
    };
    b.set_style(
        ProgressStyle::with_template("{prefix:>10} [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b.set_prefix(prefix);
    b
}

pub fn run(a: &BenchArgs) -> Result<Value> {
    let plan = Plan::of(a);
    let t0 = Instant::now();
    let out = &a.out;
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create --out {}", out.display()))?;
    if let Some(f) = &a.plot_from {
        let text = std::fs::read_to_string(f).map_err(|e| {
            crate::args::Usage(format!("--plot-from {}: cannot read it: {e}", f.display()))
        })?;
        let r: Value = serde_json::from_str(&text).map_err(|e| {
            crate::args::Usage(format!("--plot-from {}: not JSON: {e}", f.display()))
        })?;
        if !r["transport"]["rows"].is_array() {
            return Err(crate::args::Usage(format!(
                "--plot-from {}: no field `transport.rows`",
                f.display()
            ))
            .into());
        }
        crate::plots::write_bench_figure(out, &r["transport"]["rows"])?;
        return Ok(r);
    }
    let want = |p: Part| a.only.is_empty() || a.only.contains(&p);
    let show = !a.json;
    let cyc = periodic::cyclictest_version();
    let mut r = json!({
        "machine": machine(&cyc),
        "mode": plan.mode,
    });
    // how long each part took: what a mode's budget is spent on
    let mut parts_s = serde_json::Map::new();
    let mut lap = Instant::now();
    let mut took = |name: &str| {
        parts_s.insert(name.into(), json!(lap.elapsed().as_secs_f64()));
        lap = Instant::now();
    };
    if want(Part::Transport) {
        r["transport"] = transport_part(&plan, &a.transport, out, show)?;
        took("transport");
    }
    let mut cyclic_p99_100hz = None;
    if want(Part::Periodic) {
        let (v, c) = periodic_part(&plan, cyc.is_some(), show)?;
        r["periodic"] = v;
        cyclic_p99_100hz = c;
        took("periodic");
    }
    if want(Part::Chain) {
        chain_part(&plan, out, show, cyclic_p99_100hz, &mut r)?;
        took("chain");
    }
    if want(Part::Compute) {
        let b = bar(show, 4, "compute");
        let div = compute::division_ns();
        b.inc(1);
        let steps = compute::step_costs("bebop-hover", plan.step_flights)?;
        b.inc(1);
        let (fps, ns_tick) = compute::lockstep_throughput("paper-sim", plan.step_flights.max(10))?;
        b.inc(1);
        let camp = compute::campaign(plan.campaign_seeds, div)?;
        b.finish_and_clear();
        r["compute"] = json!({
            "step_ns": steps,
            "division_ns": div,
            "lockstep": {"scenario": "paper-sim", "flights_per_s_one_core": fps, "ns_per_flight_tick": ns_tick},
            "campaign": camp,
            "checksum_1p2mib_ns": report::checksum_cost(),
            "vision_frame": compute::vision_frame_ns(if plan.mode == "tiny" { 2 } else { 15 }),
            "tracked_frame": compute::tracked_frame_ns(if plan.mode == "tiny" { 2.0 } else { 30.0 })?,
        });
        took("compute");
    }
    // its own mode in quick runs, which stay under 3 minutes without it
    if a.only.contains(&Part::Paired) || (a.only.is_empty() && plan.mode == "full") {
        let b = bar(show, paired::cells().len() as u64, "paired");
        r["paired"] = paired::part(&plan.paired, &b)?;
        b.finish_and_clear();
        took("paired");
    }
    if a.only.contains(&Part::Spin) || (a.only.is_empty() && plan.mode == "full") {
        let n = plan.spin.rounds * chain::SPIN_LAYOUTS.len();
        let b = bar(show, n as u64, "spin");
        r["spin"] = spin::part(&plan.spin, out, &b)?;
        b.finish_and_clear();
        took("spin");
    }
    r["parts_s"] = json!(parts_s);
    r["ratios"] = report::ratios(&r);
    r["goals"] = report::goals(&r);
    report::explain(&mut r);
    r["elapsed_s"] = json!(t0.elapsed().as_secs_f64());
    let text = serde_json::to_string_pretty(&r)?;
    hoverguard_runtime::files::write_atomic(&out.join("bench.json"), text.as_bytes())
        .with_context(|| format!("cannot write {}", out.join("bench.json").display()))?;
    let mut md = report::markdown(&r);
    spin::markdown(&mut md, &r);
    hoverguard_runtime::files::write_atomic(&out.join("bench.md"), md.as_bytes())?;
    if r.get("transport").is_some() {
        crate::plots::write_bench_figure(out, &r["transport"]["rows"])?;
    }
    Ok(r)
}

fn transport_part(plan: &Plan, only: &[transport::Kind], out: &Path, show: bool) -> Result<Value> {
    use transport::{Kind, Mode, PAYLOADS, UDP_MAX};
    let mut todo = Vec::new();
    let mut skipped = Vec::new();
    // the transports of one payload and mode side by side, raw iceoryx2
    // and the layer next to each other: they meet the same minute
    for bytes in PAYLOADS {
        for mode in Mode::ALL {
            for kind in Kind::ALL {
                if !only.is_empty() && !only.contains(&kind) {
                    continue;
                }
                if kind == Kind::Iceoryx2Header && mode != Mode::PollOtherCpu {
                    // the header read matters only where nothing else costs more
                    continue;
                }
                if kind == Kind::Zenoh && !cfg!(feature = "zenoh") {
                    skipped.push(transport::Skipped {
                        transport: kind.name(),
                        payload_bytes: bytes,
                        mode: mode.name(),
                        why: "built without the zenoh feature (cargo build --release --workspace --features hoverguard-cli/zenoh)".into(),
                    });
                } else if kind == Kind::Udp && bytes > UDP_MAX {
                    skipped.push(transport::Skipped {
                        transport: kind.name(),
                        payload_bytes: bytes,
                        mode: mode.name(),
                        why: format!("{bytes} B is over UDP's {UDP_MAX} B datagram"),
                    });
                } else if transport::cpus(mode).is_none() {
                    skipped.push(transport::Skipped {
                        transport: kind.name(),
                        payload_bytes: bytes,
                        mode: mode.name(),
                        why: "one CPU: there is no other CPU".into(),
                    });
                } else {
                    todo.push((kind, bytes, mode));
                }
            }
        }
    }
    let b = bar(show, todo.len() as u64, "transport");
    let mut rows = Vec::new();
    for (kind, bytes, mode) in todo {
        b.set_message(format!("{} {} B {}", kind.name(), bytes, mode.name()));
        let t = Instant::now();
        let mut row = transport::measure(
            kind,
            bytes,
            mode,
            transport::row_samples(plan.samples, kind, bytes),
            plan.warmup,
            &out.join("transport"),
        )
        .with_context(|| format!("transport {} {bytes} B {}", kind.name(), mode.name()))?;
        row.elapsed_s = t.elapsed().as_secs_f64();
        rows.push(row);
        b.inc(1);
    }
    b.finish_and_clear();
    Ok(json!({
        "samples_per_row": plan.samples.0,
        "samples_socket_large": plan.samples.1,
        "warmup": plan.warmup,
        "method": "one way, from the send time written into the payload to the receiver holding the sample; the sender writes every byte of the payload each send and waits for the receiver's answer plus 20 µs (spinning) before the next",
        "rows": rows,
        "skipped": skipped,
    }))
}

/// Returns the section, and cyclictest's median p99 at 100 Hz.
fn periodic_part(plan: &Plan, have_cyclictest: bool, show: bool) -> Result<(Value, Option<u64>)> {
    let cpu = hoverguard_runtime::rt::cpu_count() - 1;
    // the memory lock and the C-state request, as cyclictest -m and its default
    let locked = mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE).is_ok();
    let dma = hoverguard_runtime::rt::DmaLatencyGuard::hold_zero().ok();
    let b = bar(show, (plan.rounds * RATES.len()) as u64, "periodic");
    let mut rates = Vec::new();
    let mut cyc100 = None;
    for (i, &(hz, period)) in RATES.iter().enumerate() {
        let cycles = ((plan.periodic_s[i] * hz) as u64).max(5);
        let mut rounds = Vec::new();
        let mut ratios = Vec::new();
        let mut cyc_p99 = Vec::new();
        let mut fifo_all = true;
        for round in 0..plan.rounds {
            b.set_message(format!("{hz} Hz round {}", round + 1));
            // alternate who goes first, so that neither always meets the same minute
            let ours_first = round % 2 == 1;
            let mut ours = None;
            if ours_first {
                ours = Some(periodic::lone(period, cycles, cpu)?);
            }
            let cyc = if have_cyclictest {
                Some(periodic::cyclictest(period, cycles, cpu)?)
            } else {
                None
            };
            if !ours_first {
                ours = Some(periodic::lone(period, cycles, cpu)?);
            }
            let (ours, fifo) = ours.expect("measured");
            fifo_all &= fifo;
            let ratio = cyc
                .as_ref()
                .map(|c| ours.p99_ns as f64 / c.p99_ns.max(1) as f64);
            if let Some(x) = ratio {
                ratios.push(x);
            }
            if let Some(c) = &cyc {
                cyc_p99.push(c.p99_ns as f64);
            }
            rounds.push(
                json!({"round": round, "hoverguard": ours, "cyclictest": cyc, "ratio_p99": ratio}),
            );
            b.inc(1);
        }
        let (med, lo, hi, cov) = periodic::median_ci(&ratios);
        if hz == 100.0 && !cyc_p99.is_empty() {
            cyc100 = Some(periodic::median_ci(&cyc_p99).0 as u64);
        }
        rates.push(json!({
            "rate_hz": hz,
            "period_ns": period,
            "cycles_per_round": cycles,
            "rounds": rounds,
            "sched_fifo": fifo_all,
            "median_ratio_p99": if ratios.is_empty() { Value::Null } else { json!(med) },
            "ci": if ratios.is_empty() { Value::Null } else { json!({"low": lo, "high": hi, "coverage": cov}) },
        }));
    }
    b.finish_and_clear();
    drop(dma);
    if locked {
        let _ = rustix::mm::munlockall();
    }
    Ok((
        json!({
            "cpu": cpu,
            "fifo_priority": periodic::FIFO,
            "mlockall": locked,
            "method": "a lone runtime Periodic loop with an empty job and cyclictest -m -p80 -t1 -i <period> -a <cpu>, one after the other in each round (who goes first alternates), /dev/cpu_dma_latency held at 0",
            "rates": rates,
        }),
        cyc100,
    ))
}

fn chain_part(
    plan: &Plan,
    out: &Path,
    show: bool,
    cyc100: Option<u64>,
    r: &mut Value,
) -> Result<()> {
    let tracing = trace::unavailable();
    let rt = hoverguard_runtime::rt::probe(None, periodic::FIFO)
        .refused
        .is_empty();
    // the tail threshold: cyclictest's p99 at 100 Hz; else 100 µs
    let (threshold, rule) = match cyc100 {
        Some(c) => (c, "cyclictest's median p99 at 100 Hz, this run"),
        None => (100_000, "100 µs (no cyclictest figure in this run)"),
    };
    let flights = plan.layout_rounds * chain::LAYOUTS.len() + (plan.chain_s > 0.0) as usize + 1;
    let b = bar(show, flights as u64, "chain");
    // the layouts round by round, in turns, so that they meet the same minutes
    let mut per_layout: Vec<Vec<Value>> = vec![Vec::new(); chain::LAYOUTS.len()];
    let mut default_run = None;
    for round in 0..plan.layout_rounds {
        for j in 0..chain::LAYOUTS.len() {
            let i = (j + round) % chain::LAYOUTS.len();
            let l = &chain::LAYOUTS[i];
            b.set_message(format!("{} round {}", l.name, round + 1));
            let run = chain::fly(l, plan.layout_s, out, rt, tracing.is_none(), threshold)?;
            per_layout[i].push(layout_row(l, plan.layout_s, &run)?);
            if i == 0 && default_run.is_none() && plan.chain_s == 0.0 {
                default_run = Some(run);
            }
            b.inc(1);
        }
    }
    if plan.chain_s > 0.0 {
        let l = &chain::LAYOUTS[0];
        b.set_message(format!("{} {} s", l.name, plan.chain_s));
        default_run = Some(chain::fly(
            l,
            plan.chain_s,
            out,
            rt,
            tracing.is_none(),
            threshold,
        )?);
        b.inc(1);
    }
    let flight_s = if plan.chain_s > 0.0 {
        plan.chain_s
    } else {
        plan.layout_s
    };
    let layouts: Vec<Value> = chain::LAYOUTS
        .iter()
        .zip(&per_layout)
        .map(|(l, rounds)| layout_summary(l, rounds))
        .collect();
    b.set_message("the rule's check");
    let check = match &tracing {
        None => chain::overrun_check(hoverguard_runtime::rt::cpu_count() - 1)?,
        Some(why) => json!({"available": false, "why": why}),
    };
    b.finish_and_clear();
    let run = default_run.expect("the default layout flew");
    r["chain"] = json!({
        "default_layout": chain::LAYOUTS[0].name,
        "flight_s": flight_s,
        "flight": layout_row(&chain::LAYOUTS[0], flight_s, &run)?,
        "realtime": rt,
        "layouts": layouts,
        "mcap_writer": writer_cost(&per_layout, &out.join(format!("launch-{}", chain::LAYOUTS[0].name)), flight_s),
    });
    let (shares, counts, tails, lost) = match &run.traced {
        Some(t) => {
            let n = t.tails.max(1) as f64;
            let mut shares = serde_json::Map::new();
            let mut counts = serde_json::Map::new();
            for c in trace::Cause::ALL {
                let k = t.causes.get(&c).copied().unwrap_or(0);
                shares.insert(c.name().into(), json!(k as f64 / n));
                counts.insert(c.name().into(), json!(k));
            }
            (json!(shares), json!(counts), t.tails, t.lost_events)
        }
        None => (Value::Null, Value::Null, 0, false),
    };
    r["causes"] = json!({
        "available": tracing.is_none(),
        "why": tracing,
        "layout": run.layout,
        "threshold_ns": threshold,
        "threshold_rule": rule,
        "rule": "the activity that takes most of [timer expiry, thread running] on the thread's CPU: another flight thread, another process, an interrupt; the CPU idle is a host stall when that CPU's steal counter rose within 10 ms, else an idle exit; whatever ran, a host stall when that counter rose by half the interval or more (the host took the vCPU from the thread that had it); SCHED_OTHER tasks run over a real-time thread are the kernel's real-time bandwidth control (rt_bandwidth)",
        "tails": tails,
        "shares": shares,
        "counts": counts,
        "trace_lost_events": lost,
        // an idle CPU's tail: how much of it passed before the timer's
        // interrupt ran at all (a halted vCPU waiting for its host)
        "idle_exit_before_timer_irq_median_share": run.traced.as_ref().and_then(|t| {
            (!t.idle_irq_share.is_empty()).then(|| periodic::median_ci(&t.idle_irq_share).0)
        }),
        "check": check,
    });
    r["end_to_end"] = chain::end_to_end(&run.summary, &chain::LAYOUTS[0].sets())?;
    r["deadline_misses"] = deadline_misses(&run, flight_s, rt);
    Ok(())
}

/// The default layout's deadline misses, each with its cause where the
/// trace saw it.
fn deadline_misses(run: &chain::ChainRun, flight_s: f64, rt: bool) -> Value {
    let misses: Vec<Value> = run
        .traced
        .as_ref()
        .map(|t| t.misses.clone())
        .unwrap_or_default();
    let total: u64 = run.summary["timing"]
        .as_array()
        .into_iter()
        .flatten()
        .flat_map(|t| t["loops"].as_array().into_iter().flatten())
        .map(|l| l["deadline_misses"].as_u64().unwrap_or(0))
        .sum();
    let not_host = misses.iter().filter(|m| m["cause"] != "host_stall").count() as u64
        + total.saturating_sub(misses.len() as u64);
    json!({
        "layout": run.layout,
        "flight_s": flight_s,
        "rt": rt,
        "misses": total,
        "attributed": misses.len(),
        "not_host_stall": not_host,
        "list": misses,
    })
}

/// A layout over its rounds: each round's row, and the medians of what
/// decides between layouts.
/// What `flight.mcap` costs the flight: the deadline misses of the default
/// layout's rounds (the writer on) beside those of its pair without it,
/// flown in turns, and the size of the default's last file.
fn writer_cost(per_layout: &[Vec<Value>], default_dir: &Path, flight_s: f64) -> Value {
    let misses = |rounds: &[Value]| -> Vec<u64> {
        let loops = |r: &Value| r["loops"].as_array().cloned().unwrap_or_default();
        let sum = |r: &Value| {
            loops(r)
                .iter()
                .filter_map(|l| l["deadline_misses"].as_u64())
                .sum()
        };
        rounds.iter().map(sum).collect()
    };
    let off = chain::LAYOUTS.iter().position(|l| l.name == chain::NO_MCAP);
    let bytes = std::fs::metadata(default_dir.join("flight.mcap"))
        .map(|m| m.len())
        .ok();
    let per_s = bytes.map(|b| b as f64 / flight_s);
    json!({
        "misses_with_mcap": misses(&per_layout[0]),
        "misses_without_mcap": off.map(|i| misses(&per_layout[i])),
        "mcap_bytes": bytes,
        "mcap_flight_s": flight_s,
        "mcap_bytes_per_flight_s": per_s,
    })
}

fn layout_summary(l: &chain::Layout, rounds: &[Value]) -> Value {
    let med = |f: &dyn Fn(&Value) -> Option<f64>| {
        let v: Vec<f64> = rounds.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| periodic::median_ci(&v).0)
    };
    let inner = |r: &Value| {
        r["loops"]
            .as_array()?
            .iter()
            .find(|x| x["loop"] == "inner")
            .cloned()
    };
    json!({
        "layout": l.name,
        "about": l.about,
        "sets": l.sets(),
        "rounds": rounds,
        "median_inner_p99_ns": med(&|r| inner(r)?["lateness"]["p99_ns"].as_f64()),
        "median_inner_queued_share": med(&|r| inner(r)?["traced"]["queued_share"].as_f64()),
        "median_end_to_end_p99_ns": med(&|r| r["end_to_end"]["p99_ns"].as_f64()),
        "median_end_to_end_p50_ns": med(&|r| r["end_to_end"]["p50_ns"].as_f64()),
        "median_floor_ns": med(&|r| r["floor"]["floor_ns"].as_f64()),
        "logical_ticks": rounds.first().map(|r| r["logical_ticks"].clone()),
        "median_worst_loop_p99_ns": med(&|r| {
            r["loops"].as_array()?.iter().filter_map(|x| x["lateness"]["p99_ns"].as_f64()).reduce(f64::max)
        }),
    })
}

/// The hops of the critical path, truth(k) → thrust(k) at the plant:
/// (stream, consuming loop).
const CRITICAL_PATH: [(&str, &str); 3] = [
    ("truth", "sensors"),
    ("altimeter", "inner"),
    ("thrust", "plant"),
];

/// A layout's floor end to end. Time-triggered: the inner loop's designed
/// phase after the plant's. Event-triggered: the sum of the critical path's
/// hops, each at its median (publish to receive), and of that the kernel's
/// part (sched_waking to running, from the trace).
fn floor(l: &chain::Layout, run: &chain::ChainRun) -> Result<Value> {
    let sets = l.sets();
    let s = hoverguard_services::scenario::Scenario::load("bebop-hover")?.with_sets(&sets)?;
    if let Some(d) = logical_ticks(l)?.filter(|d| *d > 0) {
        return Ok(json!({
            "rule": "LET: truth(k) leaves the plant at its release k − 1 (its lead), and thrust(k + the path's LETs) is taken at its release k + those: that many ticks and one",
            "floor_ns": (d + 1) * s.tick_ns,
        }));
    }
    if s.timing.trigger == hoverguard_services::scenario::Trigger::Time {
        let g = hoverguard_services::flight::flight_graph();
        let ph = |n: &str| g.node(n).map_or(0, |d| g.phase_ns(&s, d));
        return Ok(json!({
            "rule": "the inner loop's designed phase after the plant's",
            "floor_ns": ph("inner").saturating_sub(ph("plant")),
        }));
    }
    let mut hops = Vec::new();
    let (mut sum, mut kernel) = (0u64, 0u64);
    for (stream, consumer) in CRITICAL_PATH {
        let hop = run.summary["timing"]
            .as_array()
            .into_iter()
            .flatten()
            .flat_map(|t| t["streams"].as_array().into_iter().flatten())
            .find(|x| {
                x["stream"] == stream
                    && x["consumer"]
                        .as_str()
                        .is_some_and(|c| c.ends_with(&format!(".{consumer}")))
            })
            .and_then(|x| x["transport"]["p50_ns"].as_u64())
            .unwrap_or(0);
        let wake = run
            .traced
            .as_ref()
            .and_then(|t| t.loops.iter().find(|x| x["loop"] == consumer))
            .and_then(|x| x["input_wakes"]["p50_ns"].as_u64())
            .unwrap_or(0);
        sum += hop;
        kernel += wake;
        hops.push(json!({"stream": stream, "consumer": consumer, "hop_p50_ns": hop, "kernel_wake_p50_ns": wake}));
    }
    Ok(json!({
        "rule": "the sum of the critical path's hops (truth → sensors, altimeter → inner, thrust → plant) at their medians",
        "floor_ns": sum,
        "kernel_wake_ns": kernel,
        "hops": hops,
    }))
}

/// The ticks from the plant's truth(k) to the thrust that answers it on
/// every path of its rate, in layout `l` ([`Graph::answer_ticks`]).
///
/// [`Graph::answer_ticks`]: hoverguard_services::graph::Graph::answer_ticks
fn logical_ticks(l: &chain::Layout) -> Result<Option<u64>> {
    let s = hoverguard_services::scenario::Scenario::load("bebop-hover")?.with_sets(&l.sets())?;
    Ok(hoverguard_services::flight::graph_of(&s).answer_ticks("plant"))
}

fn layout_row(l: &chain::Layout, secs: f64, run: &chain::ChainRun) -> Result<Value> {
    let mut loops = Vec::new();
    for t in run.summary["timing"].as_array().into_iter().flatten() {
        for lp in t["loops"].as_array().into_iter().flatten() {
            let name = lp["name"].as_str().unwrap_or("");
            let traced = run
                .traced
                .as_ref()
                .and_then(|tr| tr.loops.iter().find(|x| x["loop"] == name).cloned());
            loops.push(json!({
                "loop": name,
                "service": t["service"],
                "period_ns": lp["period_ns"],
                "jobs": lp["jobs"],
                "deadline_misses": lp["deadline_misses"],
                "lateness": lp["lateness"],
                "exec": lp["exec"],
                "traced": traced,
            }));
        }
    }
    let e2e = run.summary["timing"]
        .as_array()
        .into_iter()
        .flatten()
        .find_map(|t| t.get("end_to_end").cloned())
        .unwrap_or(Value::Null);
    Ok(json!({
        "layout": l.name,
        "about": l.about,
        "sets": l.sets(),
        "flight_s": secs,
        "loops": loops,
        "end_to_end": e2e,
        "logical_ticks": logical_ticks(l)?,
        "floor": floor(l, run)?,
        "realtime": run.summary["realtime"],
    }))
}
