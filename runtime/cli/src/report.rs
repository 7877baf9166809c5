//! Tables for people, files for scripts.

use crate::summary::Summary;
use anyhow::{Context, Result};
use hoverguard_runtime::hist::HistSummary;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::process::host::{RtMode, ServiceTiming};
use hoverguard_services::sim::TraceRow;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

fn pct(x: f64) -> String {
    if x.is_finite() {
        format!("{:+.1} %", 100.0 * x)
    } else {
        "—".into()
    }
}

fn num(x: f64, digits: usize) -> String {
    if x.is_finite() {
        format!("{x:.digits$}")
    } else {
        "—".into()
    }
}

/// Table 1 shape: RMSE and improvement per law, the paper's numbers beside.
pub fn single_seed_table(s: &Summary) -> String {
    let mut o = String::new();
    let laws: Vec<&(Law, crate::summary::ControllerSummary)> = s.controllers.iter().collect();
    let _ = writeln!(
        o,
        "{} · seed {} · {:?} generator · RMSE of z_ref − z over [{}, {}] s",
        s.scenario, s.seeds[0], s.rng, s.rmse_window_s[0], s.rmse_window_s[1]
    );
    let _ = write!(o, "{:<22}", "");
    for l in &laws {
        let _ = write!(o, "{:>12}", l.0.name().to_uppercase());
    }
    let _ = writeln!(o);
    let _ = write!(o, "{:<22}", "RMSE [m]");
    for l in &laws {
        let _ = write!(o, "{:>12}", num(l.1.rmse.mean, 5));
    }
    let _ = writeln!(o);
    let _ = write!(o, "{:<22}", "improvement PD/FTC−1");
    for l in &laws {
        let _ = write!(o, "{:>12}", l.1.improvement_over_pd.map_or("—".into(), pct));
    }
    let _ = writeln!(o);
    if let Some(p) = &s.paper {
        let _ = write!(o, "{:<22}", format!("paper ({})", p.source));
        for l in &laws {
            let v = p.get(l.0);
            let _ = write!(o, "{:>12}", num(v, 4));
        }
        let _ = writeln!(o);
        let _ = write!(o, "{:<22}", "paper improvement");
        for l in &laws {
            let v = match l.0 {
                Law::Pd => f64::NAN,
                law => p.pd / p.get(law) - 1.0,
            };
            let _ = write!(o, "{:>12}", pct(v));
        }
        let _ = writeln!(o);
        let _ = write!(o, "{:<22}", "ours vs paper");
        for l in &laws {
            let v = l.1.rmse.mean / p.get(l.0) - 1.0;
            let _ = write!(o, "{:>12}", pct(v));
        }
        let _ = writeln!(o);
    }
    let _ = writeln!(o);
    let _ = writeln!(
        o,
        "{:<8}{:>10}{:>16}{:>11}{:>14}",
        "law", "detected", "latency [s]", "coverage", "false alarms"
    );
    for l in &laws {
        let d = &l.1.detection;
        let _ = writeln!(
            o,
            "{:<8}{:>10}{:>16}{:>11}{:>14}",
            l.0.name(),
            format!("{}/{}", d.detected, d.bursts),
            format!(
                "{} (max {})",
                num(d.latency_s.mean, 2),
                num(d.latency_s.max, 2)
            ),
            pct(d.coverage_mean).trim_start_matches('+').to_string(),
            d.false_alarm_episodes_total
        );
    }
    o
}

/// Monte-Carlo table: mean, std, 95 % CI, share beating PD, detection.
pub fn campaign_table(s: &Summary) -> String {
    let (a, b) = (
        s.seeds.first().copied().unwrap_or(0),
        s.seeds.last().copied().unwrap_or(0) + 1,
    );
    let head = format!(
        "{} · seeds {a}..{b} ({} seeds) · {:?} generator · {} flights in {:.2} s on {} threads{}",
        s.scenario,
        s.seeds.len(),
        s.rng,
        s.flights,
        s.elapsed_s,
        s.threads,
        s.lanes.map_or(String::new(), |l| format!(", {l} lanes"))
    );
    let rows = s.controllers.iter().map(|(l, c)| {
        let r = [c.rmse.mean, c.rmse.std, c.rmse.ci95[0], c.rmse.ci95[1]];
        LawRow::of(*l, r, [c.improvement_over_pd, c.beats_pd], &c.detection)
    });
    law_table(&head, rows)
}

/// The table of a campaign kept as sums (`--sums-only`).
pub fn sums_table(s: &crate::sums::SumsSummary) -> String {
    let seeds: Vec<String> = s
        .seed_ranges
        .iter()
        .map(|[a, b]| format!("{a}..{b}"))
        .collect();
    let n: u64 = s.seed_ranges.iter().map(|[a, b]| b - a).sum();
    let head = format!(
        "{} · seeds {} ({n} seeds, as sums) · {:?} generator · {} flights in {:.2} s on {} threads",
        s.scenario,
        seeds.join(", "),
        s.rng,
        s.flights,
        s.elapsed_s,
        s.threads,
    );
    let rows = s.controllers.iter().map(|(l, c)| {
        let r = [c.rmse.mean, c.rmse.std, c.rmse.ci95[0], c.rmse.ci95[1]];
        LawRow::of(*l, r, [c.improvement_over_pd, c.beats_pd], &c.detection)
    });
    law_table(&head, rows)
}

/// One law's line of a campaign's table.
struct LawRow<'a> {
    law: &'a str,
    /// Mean, std and the 95 % CI of the RMSE.
    rmse: [f64; 4],
    /// The improvement over PD, and the share of seeds beating it.
    vs_pd: [Option<f64>; 2],
    detection: &'a crate::summary::DetectionSummary,
}

impl<'a> LawRow<'a> {
    fn of(
        law: hoverguard_services::ftc_control::Law,
        rmse: [f64; 4],
        vs_pd: [Option<f64>; 2],
        detection: &'a crate::summary::DetectionSummary,
    ) -> Self {
        Self {
            law: law.name(),
            rmse,
            vs_pd,
            detection,
        }
    }
}

fn law_table<'a>(head: &str, rows: impl Iterator<Item = LawRow<'a>>) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "{head}");
    let _ = writeln!(
        o,
        "{:<6}{:>10}{:>10}{:>22}{:>10}{:>10}{:>10}{:>17}{:>10}{:>9}",
        "law",
        "RMSE",
        "std",
        "95 % CI",
        "impr.",
        "beats PD",
        "detected",
        "latency mean/p95",
        "coverage",
        "FA/flt"
    );
    for r in rows {
        let d = r.detection;
        let _ = writeln!(
            o,
            "{:<6}{:>10}{:>10}{:>22}{:>10}{:>10}{:>10}{:>17}{:>10}{:>9}",
            r.law,
            num(r.rmse[0], 5),
            num(r.rmse[1], 5),
            format!("[{}, {}]", num(r.rmse[2], 5), num(r.rmse[3], 5)),
            r.vs_pd[0].map_or("—".into(), pct),
            r.vs_pd[1].map_or("—".into(), |x| format!("{:.1} %", 100.0 * x)),
            format!("{:.1} %", 100.0 * d.detection_rate),
            format!(
                "{} / {} s",
                num(d.latency_s.mean, 2),
                num(d.latency_s.p95, 2)
            ),
            format!("{:.1} %", 100.0 * d.coverage_mean),
            num(d.false_alarm_episodes_per_flight, 2),
        );
    }
    o
}

pub fn write_trace(path: &Path, rows: &[TraceRow]) -> Result<()> {
    let bytes = hoverguard_services::sim::trace_bytes(rows)?;
    hoverguard_runtime::files::write_atomic(path, &bytes)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// A flight's vision source as TUM trajectories of the vehicle, for
/// `runtime trajectory`: the estimate (0, 0, y_v) at the capture time of
/// each new tracked frame, and the truth (0, 0, z) at every tick. Level
/// attitudes: the plant is one-dimensional.
pub fn vision_tum(rows: &[TraceRow], tick_s: f64) -> (String, String) {
    use hoverguard_services::vision::tum::{write, StampedPose};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    let at = |t: f64, z: f64| StampedPose {
        t,
        pose: Isometry3::from_parts(Translation3::new(0.0, 0.0, z), UnitQuaternion::identity()),
    };
    let mut last = None;
    let estimate: Vec<StampedPose> = rows
        .iter()
        .filter(|r| r.tracking == hoverguard_schemas::TRACKING_OK)
        .filter(|r| last.replace(r.capture_tick) != Some(r.capture_tick))
        .map(|r| at(r.capture_tick as f64 * tick_s, r.y_v))
        .collect();
    let truth: Vec<StampedPose> = rows.iter().map(|r| at(r.t, r.z)).collect();
    (
        write(&estimate, "hoverguard: y_v at each tracked frame's capture"),
        write(&truth, "hoverguard: the truth z at every tick"),
    )
}

/// Writes `vision<suffix>.tum` and `groundtruth<suffix>.tum` ([`vision_tum`])
/// into `dir`: a lockstep flight's and a launched one's alike.
pub fn write_tum(dir: &Path, suffix: &str, rows: &[TraceRow], tick_s: f64) -> Result<()> {
    let (vision, truth) = vision_tum(rows, tick_s);
    for (file, text) in [("vision", vision), ("groundtruth", truth)] {
        let f = dir.join(format!("{file}{suffix}.tum"));
        hoverguard_runtime::files::write_atomic(&f, text.as_bytes())
            .with_context(|| format!("cannot write {}", f.display()))?;
    }
    Ok(())
}

pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    // a temporary name, then a rename: a crash never leaves half a result
    let text = serde_json::to_string_pretty(value)? + "\n";
    hoverguard_runtime::files::write_atomic(path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

// ---- the launch's timing: verdicts per rate and the table ----

#[derive(Serialize, Clone)]
pub struct RealtimeSummary {
    pub mode: RtMode,
    pub cpu_dma_latency_zero: bool,
    pub warnings: Vec<String>,
}

#[derive(Serialize, Clone)]
pub struct Verdict {
    pub budget: String,
    pub period_ns: u64,
    pub loops: Vec<String>,
    pub jobs: u64,
    pub deadline_misses: u64,
    /// Misses the attribution gives to the host (a stall of the VM).
    pub host_misses: u64,
    pub worst_lateness_ns: u64,
    pub worst_lateness_plus_exec_ns: u64,
    pub pass: bool,
}

/// A verdict per rate; `host(period_ns)` counts the rate's misses that are
/// the host's, which do not fail it. The loops of `outside` (the MAVLink
/// endpoint, SCHED_OTHER) have no deadline of the flight: left out.
pub fn verdicts(
    timing: &[ServiceTiming],
    host: &dyn Fn(u64) -> u64,
    outside: &[&str],
) -> Vec<Verdict> {
    let mut by_period: BTreeMap<u64, Verdict> = BTreeMap::new();
    for t in timing {
        for l in t
            .loops
            .iter()
            .filter(|l| !outside.contains(&l.name.as_str()))
        {
            let v = by_period.entry(l.period_ns).or_insert_with(|| Verdict {
                budget: format!("{:.0} Hz", 1e9 / l.period_ns as f64),
                period_ns: l.period_ns,
                loops: Vec::new(),
                jobs: 0,
                deadline_misses: 0,
                host_misses: 0,
                worst_lateness_ns: 0,
                worst_lateness_plus_exec_ns: 0,
                pass: true,
            });
            v.loops.push(format!("{}.{}", t.service, l.name));
            v.jobs += l.jobs;
            v.deadline_misses += l.deadline_misses;
            v.worst_lateness_ns = v.worst_lateness_ns.max(l.lateness.max_ns);
            v.worst_lateness_plus_exec_ns = v
                .worst_lateness_plus_exec_ns
                .max(l.lateness.max_ns + l.exec.max_ns);
        }
    }
    let mut out: Vec<Verdict> = by_period.into_values().collect();
    for v in &mut out {
        // every job of the rate ended within its tick, but for the host's
        v.host_misses = host(v.period_ns).min(v.deadline_misses);
        v.pass = v.deadline_misses == v.host_misses;
    }
    out
}

fn us(ns: u64) -> String {
    if ns >= 10_000_000 {
        format!("{:.1}ms", ns as f64 / 1e6)
    } else {
        format!("{:.1}", ns as f64 / 1e3)
    }
}

fn dur(ns: u64) -> String {
    if ns >= 1_000_000 {
        format!("{:.2} ms", ns as f64 / 1e6)
    } else {
        format!("{:.1} µs", ns as f64 / 1e3)
    }
}

fn row(o: &mut String, w: usize, name: &str, what: &str, h: &HistSummary, extra: &str) {
    use std::fmt::Write;
    let _ = writeln!(
        o,
        "{:<w$}{:<11}{:>9}{:>9}{:>9}{:>10}{:>9}  {}",
        name,
        what,
        us(h.p50_ns),
        us(h.p99_ns),
        us(h.p999_ns),
        us(h.max_ns),
        h.count,
        extra
    );
}

pub fn timing_table(timing: &[ServiceTiming], verdict: &[Verdict], rt: &RealtimeSummary) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let _ = writeln!(o, "timing (µs unless marked ms)");
    // the name column fits the longest loop or stream label
    let w = 2 + timing
        .iter()
        .flat_map(|t| {
            t.loops
                .iter()
                .map(move |l| t.service.chars().count() + l.name.chars().count() + 10)
                .chain(
                    t.streams
                        .iter()
                        .map(|st| st.stream.chars().count() + st.consumer.chars().count() + 3),
                )
        })
        .chain([34])
        .max()
        .unwrap_or(34);
    let _ = writeln!(
        o,
        "{:<w$}{:<11}{:>9}{:>9}{:>9}{:>10}{:>9}",
        "loop / stream", "measure", "p50", "p99", "p99.9", "max", "count"
    );
    for t in timing {
        for l in &t.loops {
            let name = format!(
                "{}.{} ({:.0} Hz)",
                t.service,
                l.name,
                1e9 / l.period_ns as f64
            );
            row(&mut o, w, &name, "period", &l.period, "");
            row(&mut o, w, "", "lateness", &l.lateness, "");
            row(
                &mut o,
                w,
                "",
                "exec",
                &l.exec,
                &format!("deadline misses {}", l.deadline_misses),
            );
        }
    }
    for t in timing {
        for st in &t.streams {
            if st.age.count == 0 {
                continue;
            }
            let name = format!("{} → {}", st.stream, st.consumer);
            row(
                &mut o,
                w,
                &name,
                "age at use",
                &st.age,
                &format!("late {} held {}", st.late, st.held),
            );
            if st.transport.count > 0 {
                row(
                    &mut o,
                    w,
                    "",
                    "transport",
                    &st.transport,
                    "(samples that woke a waiting consumer)",
                );
            }
        }
        if let Some(e) = &t.end_to_end {
            row(
                &mut o,
                w,
                "end to end: truth(k) → thrust(k)",
                "at plant",
                e,
                "",
            );
        }
    }
    let _ = writeln!(o);
    for v in verdict {
        let _ = writeln!(
            o,
            "{:>6} budget {:>6.2} ms: {} — {} jobs, {} deadline misses{}, worst wake-up lateness {}, worst lateness + worst exec {} ({})",
            v.budget,
            v.period_ns as f64 / 1e6,
            if v.pass { "PASS" } else { "FAIL" },
            v.jobs,
            v.deadline_misses,
            if v.host_misses > 0 {
                format!(
                    " ({} the host's: its steal time rose, or every CPU stopped at once)",
                    v.host_misses
                )
            } else {
                String::new()
            },
            dur(v.worst_lateness_ns),
            dur(v.worst_lateness_plus_exec_ns),
            v.loops.join(", ")
        );
    }
    real_time_line(&mut o, timing, rt);
    o
}

/// The real-time settings in force: classes, memory lock, the CPUs.
fn real_time_line(o: &mut String, timing: &[ServiceTiming], rt: &RealtimeSummary) {
    use std::fmt::Write;
    let fifo: Vec<String> = timing
        .iter()
        .flat_map(|t| {
            t.threads.iter().map(move |(n, r)| {
                format!(
                    "{}.{n}: {}",
                    t.service,
                    r.sched_fifo
                        .map_or("SCHED_OTHER".into(), |p| format!("FIFO {p}"))
                )
            })
        })
        .collect();
    // the control CPU, and any thread placed elsewhere (the plant)
    let cpus: Vec<(String, usize)> = timing
        .iter()
        .flat_map(|t| {
            t.threads
                .iter()
                .filter_map(move |(n, r)| r.cpu.map(|c| (format!("{}.{n}", t.service), c)))
        })
        .collect();
    let control = cpus
        .iter()
        .map(|x| x.1)
        .max_by_key(|c| cpus.iter().filter(|x| x.1 == *c).count());
    let elsewhere: Vec<String> = cpus
        .iter()
        .filter(|x| Some(x.1) != control)
        .map(|(n, c)| format!("{n} on CPU {c}"))
        .collect();
    let pinned = control.map(|c| {
        if elsewhere.is_empty() {
            c.to_string()
        } else {
            format!("{c} ({})", elsewhere.join(", "))
        }
    });
    let mlock = timing.iter().all(|t| t.mlockall);
    let _ = writeln!(
        o,
        "real-time settings: {:?}; mlockall {}; pinned to CPU {}; cpu_dma_latency=0 {}; {}",
        rt.mode,
        if mlock { "on" } else { "off" },
        pinned.unwrap_or_else(|| "none".into()),
        if rt.cpu_dma_latency_zero {
            "held"
        } else {
            "not held"
        },
        fifo.join(", ")
    );
}

/// A sweep: per law, the mean RMSE and its 95 % CI at each value.
pub fn sweep_table(key: &str, points: &[(String, Summary)]) -> String {
    let mut s = format!("mean RMSE [m] (95 % CI) over {key}\n");
    let n = points.first().map_or(0, |p| p.1.seeds.len());
    s.push_str(&format!("{:<6}", "law"));
    for (v, _) in points {
        s.push_str(&format!(
            "  {:>28}",
            format!("{key} = {v}")
                .chars()
                .rev()
                .take(28)
                .collect::<String>()
                .chars()
                .rev()
                .collect::<String>()
        ));
    }
    s.push('\n');
    let laws: Vec<_> = points.first().map_or(Vec::new(), |p| {
        p.1.controllers.iter().map(|c| c.0).collect()
    });
    for law in laws {
        s.push_str(&format!("{:<6}", law.name()));
        for (_, sm) in points {
            let cell =
                sm.controllers
                    .iter()
                    .find(|c| c.0 == law)
                    .map_or("—".to_string(), |(_, c)| {
                        format!(
                            "{:.5} [{:.5}, {:.5}]",
                            c.rmse.mean, c.rmse.ci95[0], c.rmse.ci95[1]
                        )
                    });
            s.push_str(&format!("  {cell:>28}"));
        }
        s.push('\n');
    }
    s.push_str(&format!("{n} seeds per point\n"));
    s
}

/// `sim --out DIR`: the summary; a campaign's figure, or each flight's
/// trace, TUM files, figures and (unless `--no-mcap`) `flight.mcap`.
pub fn write_sim_out(
    dir: &std::path::Path,
    s: &hoverguard_services::scenario::Scenario,
    out: &crate::campaign::Outcome,
    campaign: bool,
    mcap: bool,
) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create --out {}", dir.display()))?;
    write_json(&dir.join("summary.json"), &out.summary)?;
    if campaign {
        let per: Vec<(&str, &[f64])> = out
            .summary
            .controllers
            .iter()
            .map(|(k, c)| (k.name(), c.rmse.per_seed.as_slice()))
            .collect();
        crate::plots::write_campaign_figure(dir, &per)?;
    } else {
        let flights: Vec<(&str, &[hoverguard_services::sim::TraceRow])> = out
            .first_seed
            .iter()
            .map(|f| {
                (
                    f.law.name(),
                    f.trace.as_deref().expect("trace recorded with --out"),
                )
            })
            .collect();
        for (law, rows) in &flights {
            let name = if flights.len() == 1 {
                "trace.csv".to_string()
            } else {
                format!("trace-{law}.csv")
            };
            write_trace(&dir.join(name), rows)?;
            let suffix = if flights.len() == 1 {
                String::new()
            } else {
                format!("-{law}")
            };
            write_tum(dir, &suffix, rows, s.tick_s())?;
        }
        crate::plots::write_figures(dir, &flights, s.detector.j_th)?;
        if mcap {
            crate::flight_mcap::write_sims(dir, s, &out.first_seed)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use hoverguard_runtime::periodic::LoopReport;

    fn timing(misses: [u64; 2]) -> Vec<ServiceTiming> {
        let l = |name: &str, period_ns: u64, deadline_misses: u64| LoopReport {
            name: name.into(),
            period_ns,
            jobs: 100,
            deadline_misses,
            ..LoopReport::default()
        };
        vec![ServiceTiming {
            service: "ftc_control".into(),
            loops: vec![
                l("inner", 10_000_000, misses[0]),
                l("outer", 66_666_667, misses[1]),
            ],
            ..ServiceTiming::default()
        }]
    }

    #[test]
    fn a_rate_passes_when_each_of_its_misses_is_the_host_s() {
        let t = timing([3, 1]);
        // the host's: every miss of the fast rate, none of the slow one
        let v = verdicts(&t, &|p| if p == 10_000_000 { 3 } else { 0 }, &[]);
        assert_eq!(
            (v[0].deadline_misses, v[0].host_misses, v[0].pass),
            (3, 3, true)
        );
        assert_eq!(
            (v[1].deadline_misses, v[1].host_misses, v[1].pass),
            (1, 0, false)
        );
        // one of ours among the host's: it fails; never more host's than misses
        let v = verdicts(&t, &|p| if p == 10_000_000 { 2 } else { 5 }, &[]);
        assert!(!v[0].pass);
        assert_eq!((v[1].host_misses, v[1].pass), (1, true));
        // no misses: a pass, with or without an attribution
        let v = verdicts(&timing([0, 0]), &|_| 0, &[]);
        assert!(v.iter().all(|v| v.pass && v.host_misses == 0));
        // a loop of the outside (the MAVLink endpoint) has no deadline here
        let v = verdicts(&t, &|_| 0, &["outer"]);
        assert_eq!(v.len(), 1);
        assert_eq!(
            (v[0].loops.clone(), v[0].deadline_misses),
            (vec!["ftc_control.inner".to_string()], 3)
        );
    }
}
