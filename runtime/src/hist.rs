//! Latency histograms (hdrhistogram), written as `.hgrm` percentile files.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

/// A histogram of nanosecond values from 1 ns to 100 s, 3 significant digits.
#[derive(Clone, Debug)]
pub struct LatencyHist {
    h: Histogram<u64>,
    /// Values above the range, counted rather than dropped.
    overflow: u64,
}

/// The summary of one histogram that `summary.json` carries.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HistSummary {
    pub count: u64,
    pub min_ns: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
    pub mean_ns: f64,
}

impl Default for LatencyHist {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHist {
    pub fn new() -> Self {
        Self {
            h: Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid bounds"),
            overflow: 0,
        }
    }

    #[inline]
    pub fn record(&mut self, ns: u64) {
        if self.h.record(ns.max(1)).is_err() {
            self.overflow += 1;
        }
    }

    pub fn len(&self) -> u64 {
        self.h.len() + self.overflow
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The largest value recorded (0 when empty), without the quantile walks
    /// of [`LatencyHist::summary`]: a periodic loop asks for it often.
    pub fn max_ns(&self) -> u64 {
        self.h.max()
    }

    /// The value at quantile `q` (0 when empty): one walk of the buckets.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        match self.h.is_empty() {
            true => 0,
            false => self.h.value_at_quantile(q),
        }
    }

    pub fn summary(&self) -> HistSummary {
        if self.h.is_empty() {
            return HistSummary::default();
        }
        HistSummary {
            count: self.len(),
            min_ns: self.h.min(),
            p50_ns: self.h.value_at_quantile(0.5),
            p99_ns: self.h.value_at_quantile(0.99),
            p999_ns: self.h.value_at_quantile(0.999),
            max_ns: self.h.max(),
            mean_ns: self.h.mean(),
        }
    }

    /// Writes the classic HdrHistogram percentile distribution (values in µs).
    pub fn write_hgrm(&self, path: &Path) -> std::io::Result<()> {
        let mut f: Vec<u8> = Vec::new();
        writeln!(
            f,
            "{:>12} {:>14} {:>10} {:>14}\n",
            "Value(us)", "Percentile", "TotalCount", "1/(1-Percentile)"
        )?;
        let mut total = 0u64;
        for v in self.h.iter_quantiles(5) {
            total += v.count_since_last_iteration();
            let q = v.quantile_iterated_to();
            let inv = if q < 1.0 {
                format!("{:14.2}", 1.0 / (1.0 - q))
            } else {
                String::new()
            };
            writeln!(
                f,
                "{:12.3} {:14.12} {:10} {}",
                v.value_iterated_to() as f64 / 1000.0,
                q,
                total,
                inv
            )?;
        }
        let s = self.summary();
        writeln!(
            f,
            "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]\n#[Max     = {:12.3}, Total count    = {:12}]\n#[Buckets = {:12}, SubBuckets     = {:12}]",
            s.mean_ns / 1000.0,
            self.h.stdev() / 1000.0,
            s.max_ns as f64 / 1000.0,
            self.len(),
            self.h.buckets(),
            self.h.distinct_values()
        )?;
        if self.overflow > 0 {
            writeln!(f, "#[Overflow = {} values above 100 s]", self.overflow)?;
        }
        crate::files::write_atomic(path, &f)
    }
}

/// The first line of a histogram's counts file.
const COUNTS_HEAD: &str = "# hoverguard histogram counts v1: value_ns count";

impl LatencyHist {
    /// Writes every recorded bucket as `value_ns count` lines: lossless at
    /// the histogram's precision, so that flights' histograms merge
    /// (`.hgrm` is a percentile table, which does not).
    pub fn write_counts(&self, path: &Path) -> std::io::Result<()> {
        let mut f: Vec<u8> = Vec::new();
        writeln!(f, "{COUNTS_HEAD}")?;
        for v in self.h.iter_recorded() {
            writeln!(f, "{} {}", v.value_iterated_to(), v.count_at_value())?;
        }
        if self.overflow > 0 {
            writeln!(f, "overflow {}", self.overflow)?;
        }
        crate::files::write_atomic(path, &f)
    }

    /// Adds every value of `o`.
    pub fn add(&mut self, o: &LatencyHist) {
        // the same bounds: an add never fails
        let _ = self.h.add(&o.h);
        self.overflow += o.overflow;
    }

    /// Adds the counts of a file [`LatencyHist::write_counts`] wrote; the
    /// error names the line that is wrong.
    pub fn add_counts(&mut self, text: &str) -> Result<(), String> {
        let mut lines = text.lines();
        if lines.next() != Some(COUNTS_HEAD) {
            return Err(format!(
                "not a counts file (its first line is not `{COUNTS_HEAD}`)"
            ));
        }
        for (i, l) in lines.enumerate() {
            let bad = || format!("line {}: expected `value_ns count`, got `{l}`", i + 2);
            let (v, n) = l.split_once(' ').ok_or_else(bad)?;
            let n: u64 = n.parse().map_err(|_| bad())?;
            if v == "overflow" {
                self.overflow += n;
                continue;
            }
            let v: u64 = v.parse().map_err(|_| bad())?;
            if self.h.record_n(v.max(1), n).is_err() {
                self.overflow += n;
            }
        }
        Ok(())
    }
}

/// The quantile `q` of sorted samples by R-7 (Hyndman and Fan's type 7,
/// numpy's and R's default): the one definition for samples outside a
/// histogram; every campaign's JSON depends on its bits. NaN when empty.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    quantile_of(sorted.len() as u64, q, |i| sorted[i as usize])
}

/// [`quantile`] of `n` sorted samples that `at(i)` gives by rank, for a
/// sample held as counts (a campaign's exact sums).
pub fn quantile_of(n: u64, q: f64, at: impl Fn(u64) -> f64) -> f64 {
    if n == 0 {
        return f64::NAN;
    }
    let pos = q * (n - 1) as f64;
    let (i, f) = (pos.floor() as u64, pos.fract());
    if i + 1 < n {
        at(i) * (1.0 - f) + at(i + 1) * f
    } else {
        at(i)
    }
}

/// [`quantile`] 0.5 of unsorted samples: the midpoint of the middle two
/// for an even count, bit for bit.
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    quantile(&s, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn r7_quantiles_by_hand_and_the_median_is_the_midpoint() {
        assert_eq!(quantile(&[1.0, 2.0, 3.0], 0.5), 2.0);
        assert_eq!(quantile(&[1.0, 3.0], 0.25), 1.5);
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.95), 3.8499999999999996);
        assert!(quantile(&[], 0.5).is_nan());
        // the midpoint 0.5·(a + b) of the old medians, bit for bit
        for (a, b) in [(0.1, 0.7), (1e-300, 3.0), (-2.5, 1e17), (0.3, 0.3)] {
            assert_eq!(median(&[b, a]).to_bits(), (0.5 * (a + b)).to_bits());
        }
    }

    #[test]
    fn percentiles_and_file() {
        let mut h = LatencyHist::new();
        for v in 1..=1000u64 {
            h.record(v * 1000);
        }
        let s = h.summary();
        assert_eq!(s.count, 1000);
        assert!((s.p50_ns as f64 - 500_000.0).abs() < 1000.0, "{s:?}");
        assert!((s.p99_ns as f64 - 990_000.0).abs() < 1500.0, "{s:?}");
        assert!(s.max_ns >= 999_000);
        let p = std::env::temp_dir().join(format!("hg-{}.hgrm", std::process::id()));
        h.write_hgrm(&p).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.contains("Percentile") && text.contains("Total count"));
        let last: Vec<&str> = text
            .lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
            .collect();
        assert!(last.last().unwrap().contains("1000"));
        std::fs::remove_file(p).ok();
    }

    #[test]
    fn counts_files_merge_into_the_histogram_of_all_values() {
        let (mut a, mut b, mut all) = (LatencyHist::new(), LatencyHist::new(), LatencyHist::new());
        for v in 1..=5000u64 {
            let x = v * 37 % 100_003 + 1;
            [&mut a, &mut b][(v % 2) as usize].record(x);
            all.record(x);
        }
        a.record(200_000_000_000);
        all.record(200_000_000_000);
        let dir = std::env::temp_dir().join(format!("hg-counts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut merged = LatencyHist::new();
        for (h, n) in [(&a, "a"), (&b, "b")] {
            let p = dir.join(n);
            h.write_counts(&p).unwrap();
            merged
                .add_counts(&std::fs::read_to_string(&p).unwrap())
                .unwrap();
        }
        assert_eq!(merged.summary(), all.summary());
        assert_eq!(merged.len(), 5001);
        let e = merged
            .add_counts("# hoverguard histogram counts v1: value_ns count\n12 x")
            .unwrap_err();
        assert!(e.contains("line 2"), "{e}");
        assert!(merged.add_counts("12 3").is_err());
        std::fs::remove_dir_all(dir).ok();
    }
}
