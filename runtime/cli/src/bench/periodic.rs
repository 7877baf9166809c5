//! The lone periodic thread against cyclictest: the same interval, FIFO
//! priority, CPU, memory lock and /dev/cpu_dma_latency, round by round so
//! that both see the same minutes of host noise.

use anyhow::{anyhow, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::hist::LatencyHist;
use hoverguard_runtime::periodic::Periodic;
use hoverguard_runtime::rt;
use hoverguard_runtime::schedule::{LoopSpec, Schedule};
use serde::Serialize;
use std::process::Command;

pub const FIFO: i32 = 80;

/// Wake-up lateness of one run [ns].
#[derive(Clone, Debug, Serialize)]
pub struct Lateness {
    pub samples: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
}

impl Lateness {
    fn of(h: &LatencyHist) -> Self {
        let s = h.summary();
        Self {
            samples: s.count,
            p50_ns: s.p50_ns,
            p99_ns: s.p99_ns,
            p999_ns: s.p999_ns,
            max_ns: s.max_ns,
        }
    }
}

/// The lone hoverguard loop: one release per period on the runtime's own
/// [`Periodic`], the job empty.
pub fn lone(period_ns: u64, cycles: u64, cpu: usize) -> Result<(Lateness, bool)> {
    std::thread::Builder::new()
        .name("bench-periodic".into())
        .spawn(move || -> Result<(Lateness, bool)> {
            let fifo = rt::set_fifo(FIFO).is_ok();
            let _ = rt::pin(cpu);
            let sched = Schedule::new(
                period_ns,
                vec![LoopSpec {
                    name: "lone".into(),
                    period_ns,
                    phase_ns: 0,
                }],
            )
            .map_err(|e| anyhow!("{e}"))?;
            let id = sched.id("lone").map_err(|e| anyhow!("{e}"))?;
            // first release one period from now, as cyclictest's
            let mut p = Periodic::new(&sched, id, monotonic_ns() + period_ns, cycles - 1);
            while let Some(r) = p.next_release() {
                p.done(&r);
            }
            rt::set_other();
            Ok((Lateness::of(&p.timing.lateness), fifo))
        })?
        .join()
        .map_err(|_| anyhow!("the periodic thread panicked"))?
}

/// cyclictest's version line, or None when it is not installed.
pub fn cyclictest_version() -> Option<String> {
    let o = Command::new("cyclictest").arg("--help").output().ok()?;
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    text.lines()
        .find(|l| l.contains("cyclictest V") || l.to_lowercase().contains("version"))
        .map(|l| l.trim().to_string())
        .or_else(|| Some("unknown version".into()))
}

/// cyclictest with one thread: `-m -pFIFO -i interval -a cpu -l cycles -h`,
/// its histogram read in µs.
pub fn cyclictest(period_ns: u64, cycles: u64, cpu: usize) -> Result<Lateness> {
    let interval_us = (period_ns / 1000).max(1);
    let out = Command::new("cyclictest")
        .args(["-m", &format!("-p{FIFO}"), "-t1", "-q"])
        .arg(format!("-i{interval_us}"))
        .arg(format!("-a{cpu}"))
        .arg(format!("-l{cycles}"))
        .arg("-h20000")
        .output()
        .map_err(|e| anyhow!("cyclictest: {e} (scripts/setup.sh installs rt-tests)"))?;
    if !out.status.success() {
        return Err(anyhow!(
            "cyclictest failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let mut h = LatencyHist::new();
    let mut max_us = 0;
    let mut overflow = 0u64;
    for l in text.lines() {
        // a summary line's first number
        let first = |r: &str| {
            r.split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0)
        };
        if let Some(r) = l.strip_prefix("# Max Latencies:") {
            max_us = first(r);
        }
        if let Some(r) = l.strip_prefix("# Histogram Overflows:") {
            overflow = first(r);
        }
        if l.starts_with('#') {
            continue;
        }
        let mut it = l.split_whitespace();
        if let (Some(a), Some(b)) = (it.next(), it.next()) {
            if let (Ok(us), Ok(n)) = (a.parse::<u64>(), b.parse::<u64>()) {
                for _ in 0..n {
                    // bucket i holds [i, i + 1) µs: its lower edge, so
                    // that no quantile passes the exact maximum
                    h.record(us * 1000);
                }
            }
        }
    }
    for _ in 0..overflow {
        h.record(max_us * 1000);
    }
    if h.is_empty() {
        return Err(anyhow!("cyclictest printed no histogram"));
    }
    let mut l = Lateness::of(&h);
    l.max_ns = l.max_ns.max(max_us * 1000);
    Ok(l)
}

/// The median of `v` and a distribution-free confidence interval for it
/// from order statistics: (median, low, high, coverage).
pub fn median_ci(v: &[f64]) -> (f64, f64, f64, f64) {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, f64::NAN, 0.0);
    }
    let med = hoverguard_runtime::hist::quantile(&s, 0.5);
    // P(B ≤ j) for B ~ Binomial(n, 1/2)
    let cdf = |j: usize| -> f64 {
        let mut c = 1.0f64;
        let mut acc = 0.0;
        for i in 0..=j {
            if i > 0 {
                c = c * (n - i + 1) as f64 / i as f64;
            }
            acc += c;
        }
        acc / 2f64.powi(n as i32)
    };
    // the widest k with coverage ≥ 95 %, else the full range
    let mut k = 1;
    while k < n / 2 && 1.0 - 2.0 * cdf(k) >= 0.95 {
        k += 1;
    }
    let coverage = 1.0 - 2.0 * cdf(k - 1);
    (med, s[k - 1], s[n - k], coverage)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_interval_widens_to_the_range_for_few_rounds() {
        let (m, lo, hi, c) = median_ci(&[3.0, 1.0, 2.0]);
        assert_eq!((m, lo, hi), (2.0, 1.0, 3.0));
        assert!((c - 0.75).abs() < 1e-12, "{c}");
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        let (m, lo, hi, c) = median_ci(&v);
        assert_eq!((m, lo, hi), (5.5, 2.0, 9.0));
        assert!(c > 0.95 && c < 0.99, "{c}");
    }
}
