//! A campaign kept as sums (`runtime sim --seeds … --sums-only`): no
//! per-seed values, only what merges exactly in any order. RMSE sums and
//! sums of squares are exact (`crate::exact`), so a shard's memory and its
//! file stay the same size for 10³ or 10⁸ flights, and any sharding merges
//! to the same bits. Detection latencies are multiples of the tick, so a
//! count per value is small and gives the per-seed mode's quantiles, max
//! and mean exactly.

use crate::args::Usage;
use crate::exact::ExactSum;
use crate::stats::t975;
use crate::summary::{DetectionSummary, LatencyStats, Provenance};
use anyhow::Result;
use clap::ValueEnum;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::PaperRmse;
use hoverguard_services::sim::FlightResult;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// `kind` of a sums file, so that a merge never mixes it with per-seed ones.
pub const KIND: &str = "campaign-sums";

/// One law's sums over the seeds folded in.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LawSums {
    pub seeds: u64,
    pub rmse: ExactSum,
    pub rmse_sq: ExactSum,
    /// Seeds whose RMSE is below PD's (for PD itself, 0).
    pub wins_over_pd: u64,
    /// Onset-to-alarm latency [s] of detected bursts: (value, count),
    /// ascending.
    #[serde(with = "counts")]
    pub latency_s: BTreeMap<u64, u64>,
    pub coverage: ExactSum,
    pub coverage_flights: u64,
    pub bursts: u64,
    pub false_alarm_episodes: u64,
    pub false_alarm_episodes_startup: u64,
    pub alarm_episodes: u64,
    pub rejected_readings: u64,
    pub rejected_shared_ticks: u64,
}

/// An f64 as a key whose order is `f64::total_cmp`'s.
fn key(x: f64) -> u64 {
    let b = x.to_bits();
    if b >> 63 == 1 {
        !b
    } else {
        b | 1 << 63
    }
}

fn unkey(k: u64) -> f64 {
    f64::from_bits(if k >> 63 == 1 { k & !(1 << 63) } else { !k })
}

mod counts {
    use super::{key, unkey};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use std::collections::BTreeMap;

    pub fn serialize<S: Serializer>(m: &BTreeMap<u64, u64>, s: S) -> Result<S::Ok, S::Error> {
        let v: Vec<(f64, u64)> = m.iter().map(|(&k, &n)| (unkey(k), n)).collect();
        v.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<BTreeMap<u64, u64>, D::Error> {
        let v: Vec<(f64, u64)> = Vec::deserialize(d)?;
        let mut m = BTreeMap::new();
        for (x, n) in v {
            *m.entry(key(x)).or_insert(0) += n;
        }
        Ok(m)
    }
}

impl LawSums {
    /// Folds in one seed's flight of this law, with PD's RMSE of that seed
    /// when this law is not PD.
    pub fn fold(&mut self, f: &FlightResult, pd_rmse: Option<f64>) {
        self.seeds += 1;
        self.rmse.add(f.rmse);
        self.rmse_sq.add_square(f.rmse);
        if pd_rmse.is_some_and(|p| f.rmse < p) {
            self.wins_over_pd += 1;
        }
        let d = &f.detection;
        for l in d.latency_s.iter().flatten() {
            *self.latency_s.entry(key(*l)).or_insert(0) += 1;
        }
        if d.coverage.is_finite() {
            self.coverage.add(d.coverage);
            self.coverage_flights += 1;
        }
        self.bursts += d.bursts as u64;
        self.false_alarm_episodes += d.false_alarm_episodes as u64;
        self.false_alarm_episodes_startup += d.false_alarm_episodes_startup as u64;
        self.alarm_episodes += d.alarm_episodes as u64;
        self.rejected_readings += d.rejected_readings;
        self.rejected_shared_ticks += d.rejected_shared_ticks;
    }

    pub fn merge(&mut self, o: &LawSums) {
        self.seeds += o.seeds;
        self.rmse.merge(&o.rmse);
        self.rmse_sq.merge(&o.rmse_sq);
        self.wins_over_pd += o.wins_over_pd;
        for (&k, &n) in &o.latency_s {
            *self.latency_s.entry(k).or_insert(0) += n;
        }
        self.coverage.merge(&o.coverage);
        self.coverage_flights += o.coverage_flights;
        self.bursts += o.bursts;
        self.false_alarm_episodes += o.false_alarm_episodes;
        self.false_alarm_episodes_startup += o.false_alarm_episodes_startup;
        self.alarm_episodes += o.alarm_episodes;
        self.rejected_readings += o.rejected_readings;
        self.rejected_shared_ticks += o.rejected_shared_ticks;
    }

    /// The latency value at sorted position `i`.
    fn latency_at(&self, mut i: u64) -> f64 {
        for (&k, &n) in &self.latency_s {
            if i < n {
                return unkey(k);
            }
            i -= n;
        }
        f64::NAN
    }

    /// The one quantile (`hist::quantile_of`) of the sorted latencies, from
    /// their counts.
    fn latency_quantile(&self, n: u64, q: f64) -> f64 {
        hoverguard_runtime::hist::quantile_of(n, q, |i| self.latency_at(i))
    }

    pub fn detection(&self) -> DetectionSummary {
        let detected: u64 = self.latency_s.values().sum();
        // ascending, one term per burst: the per-seed mode's sum of its sorted list
        let mut total = 0.0;
        for (&k, &n) in &self.latency_s {
            let x = unkey(k);
            for _ in 0..n {
                total += x;
            }
        }
        let flights = self.seeds.max(1) as f64;
        DetectionSummary {
            bursts: self.bursts as usize,
            detected: detected as usize,
            detection_rate: if self.bursts > 0 {
                detected as f64 / self.bursts as f64
            } else {
                f64::NAN
            },
            latency_s: LatencyStats {
                mean: if detected > 0 {
                    total / detected as f64
                } else {
                    f64::NAN
                },
                p50: self.latency_quantile(detected, 0.5),
                p95: self.latency_quantile(detected, 0.95),
                max: self
                    .latency_s
                    .keys()
                    .next_back()
                    .map_or(f64::NAN, |&k| unkey(k)),
            },
            coverage_mean: if self.coverage_flights > 0 {
                self.coverage.value() / self.coverage_flights as f64
            } else {
                f64::NAN
            },
            false_alarm_episodes_total: self.false_alarm_episodes as usize,
            false_alarm_episodes_per_flight: self.false_alarm_episodes as f64 / flights,
            false_alarm_episodes_startup_per_flight: self.false_alarm_episodes_startup as f64
                / flights,
            alarm_episodes_per_flight: self.alarm_episodes as f64 / flights,
            rejected_readings_total: self.rejected_readings,
            rejected_shared_ticks_total: self.rejected_shared_ticks,
        }
    }

    /// Mean, sample standard deviation and Student-t 95 % interval. The
    /// mean is the exact sum rounded once, over n; the variance is
    /// (Σx² − (Σx)·mean)/(n − 1) from the two exact sums.
    pub fn rmse_stats(&self) -> RmseSums {
        let n = self.seeds;
        let s1 = self.rmse.value();
        let mean = if n > 0 { s1 / n as f64 } else { f64::NAN };
        let std = if n < 2 {
            0.0
        } else {
            let v = (self.rmse_sq.value() - s1 * mean) / (n - 1) as f64;
            if v.is_nan() {
                v
            } else {
                v.max(0.0).sqrt()
            }
        };
        let half = if n > 1 {
            t975((n - 1) as usize) * std / (n as f64).sqrt()
        } else {
            0.0
        };
        RmseSums {
            mean,
            std,
            ci95: [mean - half, mean + half],
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct RmseSums {
    pub mean: f64,
    pub std: f64,
    pub ci95: [f64; 2],
}

#[derive(Clone, Debug, Serialize)]
pub struct LawSummary {
    pub rmse: RmseSums,
    pub detection: DetectionSummary,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub improvement_over_pd: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beats_pd: Option<f64>,
    /// What a merge adds up.
    pub sums: LawSums,
}

/// A campaign's summary from its sums: a whole run's, a shard's or a merge's.
#[derive(Clone, Debug, Serialize)]
pub struct SumsSummary {
    pub kind: String,
    pub scenario: String,
    pub rng: RngKind,
    /// The seeds flown, as ranges A..B (B excluded), ascending.
    pub seed_ranges: Vec<[u64; 2]>,
    pub rmse_window_s: [f64; 2],
    #[serde(serialize_with = "ordered")]
    pub controllers: Vec<(Law, LawSummary)>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper: Option<PaperRmse>,
    pub flights: u64,
    pub provenance: Provenance,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shard: Option<crate::summary::ShardInfo>,
    pub threads: usize,
    pub elapsed_s: f64,
}

fn ordered<S: serde::Serializer>(v: &[(Law, LawSummary)], ser: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let mut m = ser.serialize_map(Some(v.len()))?;
    for (k, c) in v {
        m.serialize_entry(k.name(), c)?;
    }
    m.end()
}

/// Each law's sums, in the campaign's law order; PD's RMSE pairs the rest.
#[derive(Clone, Debug)]
pub struct CampaignSums {
    pub laws: Vec<Law>,
    pub sums: Vec<LawSums>,
}

impl CampaignSums {
    pub fn new(laws: &[Law]) -> Self {
        Self {
            laws: laws.to_vec(),
            sums: vec![LawSums::default(); laws.len()],
        }
    }

    /// Folds in one seed's flights, one per law in `laws` order.
    pub fn fold_seed(&mut self, row: &[FlightResult]) {
        let pd = self.laws.iter().position(|l| *l == Law::Pd);
        for (l, f) in row.iter().enumerate() {
            let pd_rmse = pd.filter(|&p| p != l).map(|p| row[p].rmse);
            self.sums[l].fold(f, pd_rmse);
        }
    }

    pub fn summary(
        &self,
        meta: &crate::summary::Meta,
        rng: RngKind,
        seeds: Vec<[u64; 2]>,
    ) -> SumsSummary {
        let pd = self.laws.iter().position(|l| *l == Law::Pd);
        let pd_mean = pd.map(|p| self.sums[p].rmse_stats().mean);
        let controllers = self
            .laws
            .iter()
            .zip(&self.sums)
            .enumerate()
            .map(|(l, (law, s))| {
                let rmse = s.rmse_stats();
                let vs_pd = pd.filter(|&p| p != l).and(pd_mean);
                (
                    *law,
                    LawSummary {
                        improvement_over_pd: vs_pd.map(|m| m / rmse.mean - 1.0),
                        beats_pd: vs_pd.map(|_| s.wins_over_pd as f64 / s.seeds as f64),
                        rmse,
                        detection: s.detection(),
                        sums: s.clone(),
                    },
                )
            })
            .collect();
        let flights = self.sums.iter().map(|s| s.seeds).sum();
        SumsSummary {
            kind: KIND.into(),
            scenario: meta.scenario.clone(),
            rng,
            seed_ranges: seeds,
            rmse_window_s: meta.rmse_window_s,
            controllers,
            paper: meta.paper.clone(),
            flights,
            provenance: meta.provenance.clone(),
            shard: None,
            threads: 1,
            elapsed_s: 0.0,
        }
    }
}

// ---- reading sums files back ----

#[derive(Deserialize)]
struct LawFile {
    sums: LawSums,
}

#[derive(Deserialize)]
pub struct SumsFile {
    kind: String,
    scenario: String,
    rng: RngKind,
    pub seed_ranges: Vec<[u64; 2]>,
    rmse_window_s: [f64; 2],
    controllers: BTreeMap<String, LawFile>,
    paper: Option<PaperRmse>,
    pub provenance: Provenance,
}

pub fn read_sums(path: &Path) -> Result<SumsFile> {
    let what = "a campaign's sums (`runtime sim --seeds … --sums-only --json`)";
    let f: SumsFile = crate::shard::read_result(path, what)?;
    crate::shard::check_kind(path, what, &f.kind, KIND)?;
    for law in &f.provenance.laws {
        let Some(c) = f.controllers.get(law) else {
            return Err(Usage(format!(
                "{}: controllers has no `{law}`, which provenance.laws names",
                path.display()
            ))
            .into());
        };
        let n: u64 = f
            .seed_ranges
            .iter()
            .map(|[a, b]| b.saturating_sub(*a))
            .sum();
        if c.sums.seeds != n {
            return Err(Usage(format!(
                "{}: controllers.{law}.sums.seeds is {}, but seed_ranges hold {n} seeds",
                path.display(),
                c.sums.seeds
            ))
            .into());
        }
    }
    Ok(f)
}

/// Ranges A..B, ascending and apart, from sorted non-empty ones that touch.
pub fn coalesce(mut r: Vec<[u64; 2]>) -> Vec<[u64; 2]> {
    r.retain(|[a, b]| a < b);
    r.sort_unstable();
    let mut out: Vec<[u64; 2]> = Vec::new();
    for x in r {
        match out.last_mut() {
            Some(l) if l[1] == x[0] => l[1] = x[1],
            _ => out.push(x),
        }
    }
    out
}

/// The merged sums of `paths`, shards of one campaign that cover its seeds
/// exactly once: equal, bit for bit, to the unsharded `--sums-only` run's
/// but for `threads`, `elapsed_s` and `shard`.
pub fn merge(paths: &[PathBuf]) -> Result<SumsSummary> {
    let t0 = std::time::Instant::now();
    let files: Vec<SumsFile> = paths.iter().map(|p| read_sums(p)).collect::<Result<_>>()?;
    let provs: Vec<&Provenance> = files.iter().map(|f| &f.provenance).collect();
    crate::shard::same_campaign(paths, &provs, "campaign")?;
    let first = &files[0];
    let [a, b] = first.provenance.campaign_seeds;
    // each file's ranges, checked against the others' and the campaign's
    let mut spans: Vec<(u64, u64, usize)> = files
        .iter()
        .enumerate()
        .flat_map(|(f, x)| x.seed_ranges.iter().map(move |&[s, e]| (s, e, f)))
        .filter(|(s, e, _)| s < e)
        .collect();
    spans.sort_unstable();
    let name = |f: usize| paths[f].display().to_string();
    let mut missing = Vec::new();
    let mut at = a;
    let mut last: Option<(u64, usize)> = None;
    for &(s, e, f) in &spans {
        if s < a || e > b {
            return Err(Usage(format!(
                "merge: {} holds seeds {s}..{e}, outside the campaign's {a}..{b}",
                name(f)
            ))
            .into());
        }
        if let Some((end, g)) = last.filter(|&(end, _)| s < end) {
            return Err(Usage(format!(
                "merge: seeds {s}..{} of the campaign are in both {} and {}",
                e.min(end),
                name(g),
                name(f)
            ))
            .into());
        }
        if s > at {
            missing.push(format!("{at}..{s}"));
        }
        at = e;
        last = Some((e, f));
    }
    if at < b {
        missing.push(format!("{at}..{b}"));
    }
    if !missing.is_empty() {
        return Err(Usage(format!(
            "merge: seeds {} of the campaign's {a}..{b} are in no file",
            missing.join(", ")
        ))
        .into());
    }
    let laws: Vec<Law> = first
        .provenance
        .laws
        .iter()
        .map(|n| {
            Law::from_str(n, false)
                .map_err(|_| Usage(format!("{}: provenance.laws: `{n}` is not a law", name(0))))
        })
        .collect::<Result<_, _>>()?;
    let mut all = CampaignSums::new(&laws);
    for f in &files {
        for (l, law) in laws.iter().enumerate() {
            all.sums[l].merge(&f.controllers[law.name()].sums);
        }
    }
    let meta = crate::summary::Meta {
        scenario: first.scenario.clone(),
        rmse_window_s: first.rmse_window_s,
        paper: first.paper.clone(),
        provenance: first.provenance.clone(),
    };
    let ranges = coalesce(files.iter().flat_map(|f| f.seed_ranges.clone()).collect());
    let mut s = all.summary(&meta, first.rng, ranges);
    s.elapsed_s = t0.elapsed().as_secs_f64();
    Ok(s)
}

/// A sums shard already in `--out`: reused when it is of this campaign and
/// these seeds, refused when it is of another.
pub fn existing(path: &Path, want: &Provenance, seeds: &[[u64; 2]]) -> Result<Option<String>> {
    if !path.exists() {
        return Ok(None);
    }
    let f = read_sums(path)?;
    if &f.provenance != want || coalesce(f.seed_ranges.clone()) != seeds {
        return Err(Usage(format!(
            "{}: a shard of another campaign (scenario hash {}); remove it or choose another --out",
            path.display(),
            f.provenance.scenario_hash,
        ))
        .into());
    }
    Ok(Some(std::fs::read_to_string(path).map_err(|e| {
        Usage(format!("{}: cannot read: {e}", path.display()))
    })?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_order_as_total_cmp() {
        let xs = [
            -f64::INFINITY,
            -2.5,
            -0.0,
            0.0,
            1e-300,
            0.07,
            3.0,
            f64::INFINITY,
        ];
        for w in xs.windows(2) {
            assert!(key(w[0]) < key(w[1]), "{} {}", w[0], w[1]);
        }
        for x in xs {
            assert_eq!(unkey(key(x)).to_bits(), x.to_bits());
        }
    }

    #[test]
    fn quantiles_from_counts_are_the_sorted_lists() {
        let lists: [&[f64]; 4] = [
            &[0.3],
            &[0.1, 0.1, 0.4],
            &[0.5, 0.2, 0.2, 0.9, 0.2, 0.01],
            &[],
        ];
        for list in lists {
            let mut s = LawSums::default();
            for &x in list {
                *s.latency_s.entry(key(x)).or_insert(0) += 1;
            }
            let mut sorted = list.to_vec();
            sorted.sort_by(f64::total_cmp);
            let n = sorted.len() as u64;
            for q in [0.0, 0.5, 0.95, 1.0] {
                let (a, b) = (
                    s.latency_quantile(n, q),
                    hoverguard_runtime::hist::quantile(&sorted, q),
                );
                assert!(
                    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                    "{list:?} q {q}"
                );
            }
        }
    }

    #[test]
    fn coalesced_ranges_are_apart_and_ascending() {
        assert_eq!(
            coalesce(vec![[5, 9], [0, 3], [3, 5], [9, 9], [12, 20]]),
            vec![[0, 9], [12, 20]]
        );
    }
}
