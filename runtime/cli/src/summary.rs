//! A campaign's summary as data: per law the RMSE over seeds, the
//! detection statistics, the provenance that keys a merge, and a shard's
//! place in its campaign. What the campaign, shard, sums and report files
//! share; it runs no flight.

use crate::stats::{mean, rmse_stats, RmseStats};
use hoverguard_runtime::hist::quantile;
use hoverguard_runtime::lanes::Lanes;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::{PaperRmse, Scenario};
use hoverguard_services::sim::{Detection, FlightResult};
use serde::{Deserialize, Serialize};

/// Which shard this is, and where its index came from.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardInfo {
    pub index: u64,
    pub count: u64,
    /// `flag`, `slurm`, `kubernetes` or `aws-batch`.
    pub from: String,
}

#[derive(Clone, Debug, Serialize)]
pub struct LatencyStats {
    pub mean: f64,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct DetectionSummary {
    /// Fault bursts over all seeds, and how many raised an alarm.
    pub bursts: usize,
    pub detected: usize,
    pub detection_rate: f64,
    /// Onset-to-alarm latency of detected bursts [s].
    pub latency_s: LatencyStats,
    /// Mean share of faulty ticks with the alarm on.
    pub coverage_mean: f64,
    pub false_alarm_episodes_total: usize,
    pub false_alarm_episodes_per_flight: f64,
    /// False alarms of the start-up transient (before `metric.startup_s`), apart.
    pub false_alarm_episodes_startup_per_flight: f64,
    pub alarm_episodes_per_flight: f64,
    /// Non-finite sensor samples rejected by their consumers, over all
    /// seeds: range readings (ticks), shared samples (ticks in force).
    pub rejected_readings_total: u64,
    pub rejected_shared_ticks_total: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ControllerSummary {
    pub rmse: RmseStats,
    pub detection: DetectionSummary,
    /// Per seed, in the order of `seeds`: what the detection statistics are
    /// made of, so that shards merge to exactly this summary.
    pub per_seed_detection: Vec<Detection>,
    /// PD/FTC − 1 on mean RMSE (the paper's convention); absent for PD.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub improvement_over_pd: Option<f64>,
    /// Share of seeds in which this law's RMSE is below PD's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beats_pd: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub rng: RngKind,
    pub seeds: Vec<u64>,
    pub rmse_window_s: [f64; 2],
    /// In the order pd, ftc1, ftc2 (a JSON object keyed by law).
    #[serde(serialize_with = "ordered_map")]
    pub controllers: Vec<(Law, ControllerSummary)>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper: Option<PaperRmse>,
    pub flights: usize,
    /// What the flights were: a shard's merge refuses any other.
    pub provenance: Provenance,
    /// Set when this is one shard of a campaign (`--shard i/n`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shard: Option<crate::summary::ShardInfo>,
    pub threads: usize,
    pub elapsed_s: f64,
    /// The SIMD level the batches flew at: how, not what (every level
    /// gives the same flights), so not in the JSON.
    #[serde(skip)]
    pub lanes: Option<Lanes>,
}

/// What a campaign's flights depend on, besides their seeds.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    /// FNV-1a 64 of the resolved scenario's TOML (after every `--set`).
    pub scenario_hash: String,
    pub laws: Vec<String>,
    /// The fault generator.
    pub generator: RngKind,
    /// The commit the binary was built from.
    pub commit: String,
    /// The whole campaign's seeds, A..B (B excluded); a shard flies part of them.
    pub campaign_seeds: [u64; 2],
}

impl Provenance {
    /// Of a campaign over `seeds` (A..B).
    pub fn of(s: &Scenario, laws: &[Law], seeds: std::ops::Range<u64>, rng: RngKind) -> Self {
        Self {
            scenario_hash: scenario_hash(s),
            laws: laws.iter().map(|l| l.name().to_string()).collect(),
            generator: rng,
            commit: env!("HOVERGUARD_COMMIT").to_string(),
            campaign_seeds: [seeds.start, seeds.end],
        }
    }
}

/// The range A..B that a campaign's seeds (a range, or one seed) span.
pub fn span(seeds: &[u64]) -> std::ops::Range<u64> {
    match (seeds.first(), seeds.last()) {
        (Some(&a), Some(&b)) => a..b + 1,
        _ => 0..0,
    }
}

/// FNV-1a 64 over the scenario as TOML: a stable name for "the same flights".
pub fn scenario_hash(s: &Scenario) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.to_toml().bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// What a summary says of its scenario, apart from the flights.
#[derive(Clone, Debug)]
pub struct Meta {
    pub scenario: String,
    pub rmse_window_s: [f64; 2],
    pub paper: Option<PaperRmse>,
    pub provenance: Provenance,
}

impl Meta {
    pub fn of(s: &Scenario, laws: &[Law], seeds: &[u64], rng: RngKind) -> Self {
        Self::of_range(s, laws, span(seeds), rng)
    }

    /// Of a campaign over the seeds A..B.
    pub fn of_range(s: &Scenario, laws: &[Law], seeds: std::ops::Range<u64>, rng: RngKind) -> Self {
        Self {
            scenario: s.name.clone(),
            rmse_window_s: [s.metric.rmse_from_s, s.metric.rmse_to_s],
            paper: s.paper_rmse.clone(),
            provenance: Provenance::of(s, laws, seeds, rng),
        }
    }
}

/// The summary of flights `results[seed][law]` of the scenario `meta` names:
/// what a merge of shards calls, with no scenario at hand.
pub fn summarise_meta(
    meta: &Meta,
    laws: &[Law],
    seeds: &[u64],
    rng: RngKind,
    results: Vec<Vec<FlightResult>>,
) -> Summary {
    let pd_index = laws.iter().position(|l| *l == Law::Pd);
    let mut controllers = Vec::new();
    for (l, law) in laws.iter().enumerate() {
        let per_seed: Vec<f64> = results.iter().map(|row| row[l].rmse).collect();
        let rmse = rmse_stats(per_seed);
        let (improvement_over_pd, beats_pd) = match pd_index {
            Some(p) if p != l => {
                let pd: Vec<f64> = results.iter().map(|row| row[p].rmse).collect();
                let wins = results
                    .iter()
                    .filter(|row| row[l].rmse < row[p].rmse)
                    .count();
                (
                    Some(mean(&pd) / rmse.mean - 1.0),
                    Some(wins as f64 / seeds.len() as f64),
                )
            }
            _ => (None, None),
        };
        let detection = summarise_detection(results.iter().map(|row| &row[l]));
        controllers.push((
            *law,
            ControllerSummary {
                rmse,
                detection,
                per_seed_detection: results.iter().map(|row| row[l].detection.clone()).collect(),
                improvement_over_pd,
                beats_pd,
            },
        ));
    }
    Summary {
        scenario: meta.scenario.clone(),
        rng,
        seeds: seeds.to_vec(),
        rmse_window_s: meta.rmse_window_s,
        controllers,
        paper: meta.paper.clone(),
        flights: seeds.len() * laws.len(),
        provenance: meta.provenance.clone(),
        shard: None,
        lanes: None,
        threads: 1,
        elapsed_s: 0.0,
    }
}

fn summarise_detection<'a>(flights: impl Iterator<Item = &'a FlightResult>) -> DetectionSummary {
    let (mut bursts, mut lat, mut cov, mut fa, mut eps, mut n) =
        (0, Vec::new(), Vec::new(), 0, 0, 0usize);
    let (mut rej_r, mut rej_s, mut fa0) = (0, 0, 0);
    for f in flights {
        n += 1;
        rej_r += f.detection.rejected_readings;
        fa0 += f.detection.false_alarm_episodes_startup;
        rej_s += f.detection.rejected_shared_ticks;
        bursts += f.detection.bursts;
        lat.extend(f.detection.latency_s.iter().flatten().copied());
        if f.detection.coverage.is_finite() {
            cov.push(f.detection.coverage);
        }
        fa += f.detection.false_alarm_episodes;
        eps += f.detection.alarm_episodes;
    }
    lat.sort_by(f64::total_cmp);
    DetectionSummary {
        bursts,
        detected: lat.len(),
        detection_rate: if bursts > 0 {
            lat.len() as f64 / bursts as f64
        } else {
            f64::NAN
        },
        latency_s: LatencyStats {
            mean: mean(&lat),
            p50: quantile(&lat, 0.5),
            p95: quantile(&lat, 0.95),
            max: lat.last().copied().unwrap_or(f64::NAN),
        },
        coverage_mean: mean(&cov),
        false_alarm_episodes_total: fa,
        false_alarm_episodes_per_flight: fa as f64 / n.max(1) as f64,
        false_alarm_episodes_startup_per_flight: fa0 as f64 / n.max(1) as f64,
        alarm_episodes_per_flight: eps as f64 / n.max(1) as f64,
        rejected_readings_total: rej_r,
        rejected_shared_ticks_total: rej_s,
    }
}

fn ordered_map<S: serde::Serializer>(
    v: &[(Law, ControllerSummary)],
    ser: S,
) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let mut m = ser.serialize_map(Some(v.len()))?;
    for (k, c) in v {
        m.serialize_entry(k.name(), c)?;
    }
    m.end()
}
