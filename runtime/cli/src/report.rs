//! Tables for people, files for scripts.

use crate::campaign::Summary;
use anyhow::{Context, Result};
use hoverguard_services::ftc_control::Law;
use hoverguard_services::sim::{TraceRow, TRACE_HEADER};
use std::fmt::Write as _;
use std::io::Write;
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
    let laws: Vec<&(Law, crate::campaign::ControllerSummary)> = s.controllers.iter().collect();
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
    let mut o = String::new();
    let (a, b) = (
        s.seeds.first().copied().unwrap_or(0),
        s.seeds.last().copied().unwrap_or(0) + 1,
    );
    let _ = writeln!(
        o,
        "{} · seeds {a}..{b} ({} seeds) · {:?} generator · {} flights in {:.2} s on {} threads",
        s.scenario,
        s.seeds.len(),
        s.rng,
        s.flights,
        s.elapsed_s,
        s.threads
    );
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
    for (l, c) in s.controllers.iter().map(|(l, c)| (l, c)) {
        let d = &c.detection;
        let _ = writeln!(
            o,
            "{:<6}{:>10}{:>10}{:>22}{:>10}{:>10}{:>10}{:>17}{:>10}{:>9}",
            l.name(),
            num(c.rmse.mean, 5),
            num(c.rmse.std, 5),
            format!("[{}, {}]", num(c.rmse.ci95[0], 5), num(c.rmse.ci95[1], 5)),
            c.improvement_over_pd.map_or("—".into(), pct),
            c.beats_pd
                .map_or("—".into(), |x| format!("{:.1} %", 100.0 * x)),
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
    let f =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(w, "{TRACE_HEADER}")?;
    for r in rows {
        writeln!(w, "{}", r.csv())?;
    }
    w.flush()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}
